"""Pick a bundle's keypoint decoder on TRAINING frames (never the validation split).

    python benchmarks/decoder_choice.py BUNDLE [--frames 1800:2400] [--every 2] [--json OUT]

Runs the tracker top-down (each frame cropped from its labelled box, so tracking drift does
not mix in) on labelled frames of the bundle's training split, once per decoder in
``steptrack.encoding.KP_DECODERS``, and reports pooled PDJ@0.05 and the median keypoint
error of each. The frame graph runs once per frame; only the decoding differs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import steptrack
from steptrack.analysis.metrics import keypoint_distances, pdj_hits
from steptrack.encoding import KP_DECODERS, decode
from steptrack.geometry import box_from_keypoints, warp_crop, xyxy_to_xywh
from steptrack.io.atomic import write_text
from steptrack.io.labels import read_labels
from steptrack.step import plan_crop
from steptrack.tracker import Tracker

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "flies"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bundle")
    p.add_argument("--video", default=str(DATA / "20190128_113421.120s.mp4"))
    p.add_argument("--labels", default=str(DATA / "20190128_113421.120s.predictions.slp"))
    p.add_argument("--frames", default="1800:2400", help="training frames A:B")
    p.add_argument("--every", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    lo, hi = (int(v) for v in a.frames.split(":"))
    bundle = steptrack.load(a.bundle)
    data = read_labels(a.labels)
    by_frame = {lf.frame_index: lf for lf in data.frames}
    cap = cv2.VideoCapture(a.video)
    cap.set(cv2.CAP_PROP_POS_FRAMES, lo)
    hits = {d: [0, 0] for d in KP_DECODERS}
    errs: dict[str, list[np.ndarray]] = {d: [] for d in KP_DECODERS}
    tracker = None
    g = bundle.spec.geometry
    for t in range(lo, hi):
        ok, frame = cap.read()
        if not ok:
            break
        lf = by_frame.get(t)
        if lf is None or (t - lo) % a.every or len(lf.instances) == 0:
            continue
        gts = np.stack([np.asarray(i.keypoints, float)[:, :2] for i in lf.instances])
        boxes = np.stack([box_from_keypoints(k) for k in gts])
        if tracker is None or len(tracker.states) != len(boxes):
            tracker = Tracker(bundle, threads=2)
            tracker.init(frame, np.stack([xyxy_to_xywh(b) for b in boxes]))
        else:
            tracker.step(frame, boxes_xywh=np.stack([xyxy_to_xywh(b) for b in boxes]))
        # Decode the same frame-graph outputs with every decoder (crops from the label boxes).
        crops = [plan_crop(st, b, g, tracker.config) for st, b in zip(tracker.states, boxes)]
        batch = np.stack([warp_crop(frame, c, tracker._border) for c in crops])
        out = tracker.runner.frame(batch, tracker.cache)
        for dec in KP_DECODERS:
            pred = []
            for i, c in enumerate(crops):
                d = decode(out["bgm"][i], out["ltrb"][i], out["kgm"][i], out["kom"][i],
                           g.stride, g.crop_size, dec)
                pred.append(c.to_image(d.keypoints[:, :2]))
            pred = np.stack(pred)
            h, n = pdj_hits(pred, gts, boxes, 0.05)
            hits[dec][0] += h
            hits[dec][1] += n
            errs[dec].append(keypoint_distances(pred, gts).ravel())
    cap.release()
    res = {"bundle": str(bundle.path), "frames": a.frames, "every": a.every, "decoders": {}}
    for dec in KP_DECODERS:
        e = np.concatenate(errs[dec])
        e = e[np.isfinite(e)]
        res["decoders"][dec] = {"pdj@0.05": hits[dec][0] / max(hits[dec][1], 1),
                                "median_px": float(np.median(e)), "mean_px": float(e.mean()),
                                "keypoints": int(hits[dec][1])}
        print(f"{dec:7s} PDJ@0.05 {res['decoders'][dec]['pdj@0.05']:.4f}  "
              f"median {np.median(e):.2f} px  mean {e.mean():.2f} px  ({hits[dec][1]} keypoints)")
    if a.json:
        write_text(Path(a.json), json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

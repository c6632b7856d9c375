"""Pick a bundle's keypoint decoder on TRAINING frames (never the validation split).

    python benchmarks/decoder_choice.py BUNDLE [--frames 1800:2400] [--every 2] [--json OUT]

Runs the tracker top-down (each frame cropped from its labelled box, so tracking drift does
not mix in) on labelled frames of the bundle's training split, once per decoder in
``steptrack.encoding.KP_DECODERS`` (the bundle with only ``geometry.kp_decoder`` changed),
and reports pooled PDJ@0.05 and the median keypoint error of each. Top-down, the decoder
changes only where keypoints are read, never the crops, boxes or memory updates, so the
trackers see the same frame-graph outputs.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import steptrack
from _common import FLY_SLP, FLY_VIDEO, parser, write_json
from steptrack.analysis.metrics import keypoint_distances, pdj_hits
from steptrack.encoding import KP_DECODERS
from steptrack.geometry import box_from_keypoints, xyxy_to_xywh
from steptrack.labels.readers import read_labels
from steptrack.model.bundle import Bundle
from steptrack.tracking.tracker import Tracker


def with_decoder(bundle: Bundle, kp_decoder: str) -> Bundle:
    """The bundle with its model.json ``geometry.kp_decoder`` replaced (same graphs)."""
    geometry = dataclasses.replace(bundle.spec.geometry, kp_decoder=kp_decoder)
    return dataclasses.replace(bundle, spec=dataclasses.replace(bundle.spec, geometry=geometry))


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__)
    p.add_argument("bundle")
    p.add_argument("--video", default=str(FLY_VIDEO))
    p.add_argument("--labels", default=str(FLY_SLP))
    p.add_argument("--frames", default="1800:2400", help="training frames A:B")
    p.add_argument("--every", type=int, default=2)
    a = p.parse_args(argv)
    lo, hi = (int(v) for v in a.frames.split(":"))
    bundle = steptrack.load(a.bundle)
    trackers = {d: Tracker(with_decoder(bundle, d), threads=2) for d in KP_DECODERS}
    by_frame = {lf.frame_index: lf for lf in read_labels(a.labels).frames}
    cap = cv2.VideoCapture(a.video)
    cap.set(cv2.CAP_PROP_POS_FRAMES, lo)
    hits = {d: [0, 0] for d in KP_DECODERS}
    errs: dict[str, list[np.ndarray]] = {d: [] for d in KP_DECODERS}
    for t in range(lo, hi):
        ok, frame = cap.read()
        if not ok:
            break
        lf = by_frame.get(t)
        if lf is None or (t - lo) % a.every or len(lf.instances) == 0:
            continue
        gts = np.stack([np.asarray(i.keypoints, float)[:, :2] for i in lf.instances])
        boxes = np.stack([box_from_keypoints(k) for k in gts])
        xywh = np.stack([xyxy_to_xywh(b) for b in boxes])
        for dec, tracker in trackers.items():
            if len(tracker.states) != len(boxes):
                result = tracker.init(frame, xywh)
            else:
                result = tracker.step(frame, boxes_xywh=xywh)
            pred = np.stack([r.keypoints[:, :2] for r in result])
            h, n = pdj_hits(pred, gts, boxes, 0.05)
            hits[dec][0] += h
            hits[dec][1] += n
            errs[dec].append(keypoint_distances(pred, gts).ravel())
    cap.release()
    res = {"bundle": str(bundle.path), "frames": a.frames, "every": a.every, "decoders": {}}
    for dec in KP_DECODERS:
        e = np.concatenate(errs[dec])
        e = e[np.isfinite(e)]
        res["decoders"][dec] = {
            "pdj@0.05": hits[dec][0] / max(hits[dec][1], 1),
            "median_px": float(np.median(e)),
            "mean_px": float(e.mean()),
            "keypoints": int(hits[dec][1]),
        }
        print(
            f"{dec:7s} PDJ@0.05 {res['decoders'][dec]['pdj@0.05']:.4f}  "
            f"median {np.median(e):.2f} px  mean {e.mean():.2f} px  ({hits[dec][1]} keypoints)"
        )
    write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

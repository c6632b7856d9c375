"""What the change test saves and costs: reuse on against off, stepped side by side.

    python benchmarks/reuse.py [--clips demo frozen train] [--threshold K] [--max-reuses N]
                               [--survey] [--json benchmarks/results/reuse_flies.json]

Two trackers of the shipped flies bundle, one with ``TrackerConfig.reuse`` on (a still
target reuses its last computed outputs, steptrack.tracking.change) and one with it off,
step through the same frames side by side, which goes first alternating frame by frame, so
a shared machine's load hits both alike. Per clip: the fraction of target-frames reused,
each tracker's frames/s over its own step time and their ratio (on / off), and how far the
reused keypoints lie from the off tracker's on the same frames (px; the off tracker
recomputes every frame). Clips:

- ``demo``: the shipped demo clip (runtime/data/demo_flies.mp4, 150 frames, both flies
  walk), from its boxes file;
- ``train``: the shared fly video's training frames 0-2399 (never the validation frames
  2400-2999), both flies from their label boxes on frame 0, with STEP PDJ@0.05, the
  leg-tip mean and swap frames of each tracker against the labels (``steptrack eval``'s
  scoring): the accuracy cost;
- ``frozen``: the demo clip's first frame held for 100 frames (nothing moves: the upper
  bound of what reuse saves, as for animals at rest).

``--threshold`` / ``--max-reuses`` set ``reuse_threshold`` / ``reuse_max`` (default: the
config's). ``--survey`` first fixes the default threshold on the training frames: one
tracker that never reuses (threshold 1e-6) but keeps every target's reference; on each
target-frame with one, the change test's statistic (the largest cell change in units of the
noise level) and how far the reference's keypoints lie from the keypoints computed on this
frame. For each candidate K: the share of those target-frames at or under it and their mean
and p95 keypoint error; the default is the largest K whose mean stays <= 0.5 px and whose
p95 (of the per-frame mean over keypoints) <= 1 px. The load average is recorded before and after each clip: the machine is shared.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import steptrack
from _common import FLY_SLP, FLY_VIDEO, ROOT, machine, parser, write_json
from steptrack.geometry import box_from_keypoints, xyxy_to_xywh
from steptrack.io.tracks import TracksWriter
from steptrack.model.session import load_runner
from steptrack.tracking.tracker import Tracker

LEG_TIPS = ("forelegL4", "forelegR4", "midlegL4", "midlegR4", "hindlegL4", "hindlegR4")
DATA = Path(steptrack.__file__).parent / "data"
TRAIN = (0, 2400)  # the shared video's training frames (2400-2999 validate: never here)


def read(path: Path, start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
    """Frames ``start <= i < stop`` of a video, one at a time (2400 frames do not fit)."""
    cap = cv2.VideoCapture(str(path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    try:
        for i in range(start, stop):
            ok, f = cap.read()
            if not ok:
                return
            yield i, f
    finally:
        cap.release()


def label_boxes(bundle, frame: int) -> tuple[list[str], np.ndarray]:
    """The label tracks and their boxes (xywh, the bundle's box rule) on ``frame``."""
    from steptrack.labels.readers import read_labels

    data = read_labels(FLY_SLP)
    tracks = sorted({i.track for lf in data.frames for i in lf.instances if i.track})
    lf = next(lf for lf in data.frames if lf.frame_index == frame)
    kp = np.full((len(tracks), len(data.keypoint_names), 2), np.nan)
    for inst in lf.instances:
        kp[tracks.index(inst.track)] = inst.keypoints
    rule = bundle.spec.box_rule
    return tracks, np.stack(
        [xyxy_to_xywh(box_from_keypoints(k, rule.pad_frac, rule.min_pad_px)) for k in kp]
    )


def side_by_side(
    runner, spec, frames, ids, boxes, settings: dict[str, Any], csv_dir: Path | None
) -> dict[str, Any]:
    """Reuse on and off over the same frames, alternating which steps first."""
    trs = {on: Tracker(runner, reuse=on, **settings) for on in (True, False)}
    spent = {True: 0.0, False: 0.0}
    writers = (
        {
            on: TracksWriter(csv_dir / f"reuse_{'on' if on else 'off'}.csv", spec.keypoints)
            for on in trs
        }  # fmt: skip
        if csv_dir is not None
        else {}
    )
    errors: list[float] = []
    steps = 0
    for k, (fi, f) in enumerate(frames):
        if k == 0:
            res = {on: tr.init(f, boxes, ids) for on, tr in trs.items()}
        else:
            res = {}
            for on in (True, False) if k % 2 else (False, True):
                t = time.perf_counter()
                res[on] = trs[on].step(f)
                spent[on] += time.perf_counter() - t
            steps += 1
            for a, b in zip(res[True], res[False]):
                if a.reused:
                    errors += np.linalg.norm(
                        a.keypoints[:, :2] - b.keypoints[:, :2], axis=1
                    ).tolist()
        for on, w in writers.items():
            w.write(fi, res[on], ids)
    for w in writers.values():
        w.close()
    st = trs[True].stats
    err = np.array(errors)
    fps = {on: steps / max(spent[on], 1e-9) for on in trs}
    return {
        "frames": steps,
        "targets": len(ids),
        "reused_fraction": st.reused / max(1, st.target_frames),
        "fps_on": fps[True],
        "fps_off": fps[False],
        "on_over_off": fps[True] / fps[False],
        "memory_update_fraction_on": st.memory_target_updates / max(1, st.target_frames),
        "reused_keypoint_px_vs_off": {
            "mean": float(np.nanmean(err)) if err.size else None,
            "median": float(np.nanmedian(err)) if err.size else None,
            "p95": float(np.nanpercentile(err, 95)) if err.size else None,
            "count": int(np.isfinite(err).sum()),
        },
        "noise_level": trs[True].snapshot().noise,
    }


CANDIDATES = (1, 2, 3, 4, 6, 8, 12, 16, 24)
MEAN_PX, P95_PX = 0.5, 1.0  # the survey's bounds on reused vs recomputed keypoints


def survey(bundle, runner) -> dict[str, Any]:
    """The change statistic against the keypoint error of reusing, on the training frames."""
    from steptrack.tracking.change import (
        NOISE_FLOOR,
        change_level,
        crop_thumbnail,
        difference,
    )
    from steptrack.tracking.step import decode_target

    ids, boxes = label_boxes(bundle, TRAIN[0])
    tr = Tracker(runner, reuse=True, reuse_threshold=1e-6)
    ratio, err = [], []
    for k, (_, f) in enumerate(read(FLY_VIDEO, *TRAIN)):
        if k == 0:
            tr.init(f, boxes, ids)
            continue
        refs, noise = [st.reference for st in tr.states], tr.snapshot().noise
        res = tr.step(f)
        for ref, t in zip(refs, res):
            if ref is None or noise is None:
                continue
            d = difference(crop_thumbnail(f, ref.crop, tr.snapshot().border), ref.thumb)
            rows = {key: v[None] for key, v in ref.outputs.items()}
            kp = decode_target(rows, 0, ref.crop, bundle.spec.geometry).keypoints
            ratio.append(change_level(d) / max(noise, NOISE_FLOOR))
            err.append(float(np.nanmean(np.linalg.norm(kp[:, :2] - t.keypoints[:, :2], axis=1))))
    r, e = np.array(ratio), np.array(err)
    table = []
    for c in CANDIDATES:
        m = r <= c
        table.append({
            "threshold": c, "share": float(m.mean()) if m.size else 0.0, "count": int(m.sum()),
            "mean_px": float(e[m].mean()) if m.any() else None,
            "p95_px": float(np.percentile(e[m], 95)) if m.any() else None,
        })  # fmt: skip
    ok = [t["threshold"] for t in table
          if t["count"] and t["mean_px"] <= MEAN_PX and t["p95_px"] <= P95_PX]  # fmt: skip
    return {
        "target_frames_with_reference": int(r.size),
        "noise_level_end": tr.snapshot().noise,
        "bounds_px": {"mean": MEAN_PX, "p95": P95_PX},
        "candidates": table,
        "chosen": max(ok) if ok else None,
    }


def accuracy(csv: Path, ids: list[str], model: str, frames: tuple[int, int]) -> dict[str, Any]:
    """STEP PDJ@0.05, the leg-tip mean and swap frames of one tracks CSV on the labels."""
    from steptrack.analysis.eval_files import evaluate_files

    ev = evaluate_files(csv, FLY_SLP, targets={t: t for t in ids}, model=model, frames=frames)
    o = ev["overall"]
    per = o["per_keypoint"]
    return {
        "pdj@0.05": o["pdj@0.05"],
        "leg_tip_mean_pdj@0.05": sum(per[k]["pdj@0.05"] for k in LEG_TIPS) / len(LEG_TIPS),
        "swap_frames": o["swap_frames"],
        "lost_frames": o["lost_frames"],
    }


def run_clip(name: str, bundle, runner, settings: dict[str, Any]) -> dict[str, Any]:
    spec = bundle.spec
    load0 = os.getloadavg()
    if name in ("demo", "frozen"):
        boxes_doc = json.loads((DATA / "demo_flies_boxes.json").read_text())
        ids = [b["id"] for b in boxes_doc]
        boxes = np.array([b["box"] for b in boxes_doc], np.float64)
        clip = DATA / "demo_flies.mp4"
        if name == "demo":
            frames: Any = list(read(clip, 0, 150))
        else:
            first = next(read(clip, 0, 1))[1]
            frames = [(i, first) for i in range(100)]
        out = side_by_side(runner, spec, frames, ids, boxes, settings, None)
        out["clip"] = str(clip.relative_to(DATA.parent.parent))
    else:
        ids, boxes = label_boxes(bundle, TRAIN[0])
        with tempfile.TemporaryDirectory() as tmp:
            out = side_by_side(
                runner, spec, read(FLY_VIDEO, *TRAIN), ids, boxes, settings, Path(tmp)
            )
            for on in ("on", "off"):
                csv = Path(tmp) / f"reuse_{on}.csv"
                out[f"accuracy_{on}"] = accuracy(csv, ids, str(bundle.path), TRAIN)
        out["clip"] = f"{FLY_VIDEO.name} frames {TRAIN[0]}-{TRAIN[1] - 1} (training)"
    out["load_average_before"] = [round(v, 2) for v in load0]
    out["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    return out


def line(name: str, r: dict[str, Any]) -> str:
    e = r["reused_keypoint_px_vs_off"]
    text = (
        f"{name}: {r['frames']} frames x {r['targets']} targets, reused "
        f"{100 * r['reused_fraction']:.1f}% of target-frames; on {r['fps_on']:.1f} FPS, off "
        f"{r['fps_off']:.1f} FPS: on/off {r['on_over_off']:.3f}x; reused keypoints vs off "
        + (f"mean {e['mean']:.2f} px, p95 {e['p95']:.2f} px" if e["count"] else "(none)")
    )
    if "accuracy_on" in r:
        a, b = r["accuracy_on"], r["accuracy_off"]
        text += (
            f"; PDJ@0.05 on {a['pdj@0.05']:.4f} / off {b['pdj@0.05']:.4f}, leg tips "
            f"{a['leg_tip_mean_pdj@0.05']:.4f} / {b['leg_tip_mean_pdj@0.05']:.4f}, swap frames "
            f"{a['swap_frames']} / {b['swap_frames']}"
        )
    return text + f"; load {r['load_average_before'][0]:.1f} -> {r['load_average_after'][0]:.1f}"


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--clips", nargs="+", default=["demo", "frozen", "train"],
                   choices=["demo", "frozen", "train"])  # fmt: skip
    p.add_argument("--threshold", type=float, default=None, help="reuse_threshold K")
    p.add_argument("--max-reuses", type=int, default=None, help="reuse_max N")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--survey", action="store_true", help="first, the threshold survey")
    a = p.parse_args(argv)
    bundle = steptrack.load("flies")
    runner = load_runner(bundle, threads=a.threads)
    found = None
    if a.survey:
        found = survey(bundle, runner)
        for t in found["candidates"]:
            print(
                f"K {t['threshold']:g}: {100 * t['share']:.1f}% of {found['target_frames_with_reference']}"
                f" target-frames, keypoints vs recomputed mean {t['mean_px']} px, p95 {t['p95_px']} px",
                flush=True,
            )
        print(f"chosen K {found['chosen']}", flush=True)
    settings = {
        k: v
        for k, v in (("reuse_threshold", a.threshold), ("reuse_max", a.max_reuses))
        if v is not None
    }
    cfg = Tracker(runner, reuse=True, **settings).config
    report: dict[str, Any] = {
        **machine(),
        "model": os.path.relpath(bundle.path, ROOT),
        "threads": a.threads,
        "reuse_threshold": cfg.reuse_threshold,
        "reuse_max": cfg.reuse_max,
        "survey": found,
        "clips": {},
    }
    for name in a.clips:
        r = report["clips"][name] = run_clip(name, bundle, runner, settings)
        print(line(name, r), flush=True)
    write_json(a.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

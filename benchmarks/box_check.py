"""The first-frame box check of ``steptrack live`` on the flies training frames.

    python benchmarks/box_check.py [--every 60] [--json OUT]

On every ``--every``-th training frame (0-2399: never the validation frames) each label box
(the training box rule over the shared labels), the same box shrunk to 0.6x, grown to 1.5x
and moved by 20% of its size (as boxes drawn by hand are), and two boxes of each label box's
size placed away from both flies (centre more than 1.5 box sides from each fly's) are given
to the tracker one at a time; :func:`steptrack.live.startcheck.empty_boxes` says which hold
no animal at the tracker's ``lost_threshold``. Prints and writes the pass rates and the box
scores of each kind (docs/live.md quotes them).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import steptrack
from steptrack.geometry import xywh_to_xyxy
from steptrack.labels.label_boxes import label_boxes
from steptrack.labels.readers import read_labels
from steptrack.live.startcheck import empty_boxes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import FLY_SLP, FLY_VIDEO, parser, write_json  # noqa: E402

TRAIN_FRAMES = 2400  # frames 0-2399 train the shipped bundles; 2400-2999 validate them
KINDS = ("label", "tight", "loose", "shifted", "empty")


def cases(boxes: list[np.ndarray], w: int, h: int, rng: np.random.Generator):
    """(kind, xywh box) of one frame: each label box, its three variants, and empty boxes."""
    for b in boxes:
        c, s = b[:2] + b[2:] / 2, b[2:]
        yield "label", b
        yield "tight", np.r_[c - 0.3 * s, 0.6 * s]
        yield "loose", np.r_[c - 0.75 * s, 1.5 * s]
        yield "shifted", np.r_[c + rng.choice([-1, 1], 2) * 0.2 * s - s / 2, s]
    placed = 0
    while placed < 2 * len(boxes):
        bw, bh = boxes[placed % len(boxes)][2:]
        x, y = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
        c = np.array([x + bw / 2, y + bh / 2])
        if all(np.linalg.norm(c - (b[:2] + b[2:] / 2)) > 1.5 * max(b[2:]) for b in boxes):
            placed += 1
            yield "empty", np.array([x, y, bw, bh])


def main(argv=None) -> int:
    import cv2

    p = parser(__doc__)
    p.add_argument("--every", type=int, default=60, help="every N-th training frame (60)")
    p.add_argument("--model", default="flies")
    a = p.parse_args(argv)
    bundle = steptrack.load(a.model)
    tracker = steptrack.Tracker(bundle)
    threshold = tracker.config.lost_threshold
    pose = read_labels(str(FLY_SLP))
    rng = np.random.default_rng(0)
    video = cv2.VideoCapture(str(FLY_VIDEO))
    scores: dict[str, list[float]] = {k: [] for k in KINDS}
    passed: dict[str, list[bool]] = {k: [] for k in KINDS}
    for f in range(0, TRAIN_FRAMES, a.every):
        video.set(cv2.CAP_PROP_POS_FRAMES, f)
        ok, frame = video.read()
        assert ok, f
        boxes = [np.asarray(b.box_xywh, float) for b in label_boxes(pose, frame=f,
                                                                    rule=bundle.spec.box_rule)]  # fmt: skip
        for kind, box in cases(boxes, frame.shape[1], frame.shape[0], rng):
            tracker.init(frame, box[None])
            bad = empty_boxes(["t"], xywh_to_xyxy(box[None]), tracker.init_scores,
                              tracker.init_boxes, threshold)  # fmt: skip
            scores[kind].append(float(tracker.init_scores[0]))
            passed[kind].append(not bad)
    out = {"model": bundle.name, "frames": f"0-{TRAIN_FRAMES - 1} every {a.every}",
           "threshold": threshold, "kinds": {}}  # fmt: skip
    for kind in KINDS:
        s, ok = np.array(scores[kind]), np.array(passed[kind])
        out["kinds"][kind] = {"boxes": len(s), "passed": int(ok.sum()),
                              "score_min": round(float(s.min()), 3),
                              "score_median": round(float(np.median(s)), 3),
                              "score_max": round(float(s.max()), 3)}  # fmt: skip
        print(f"{kind:8s} {int(ok.sum()):4d} of {len(s):4d} pass; box score "
              f"{s.min():.2f}-{s.max():.2f} (median {np.median(s):.2f})")  # fmt: skip
    write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

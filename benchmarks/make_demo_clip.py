"""Regenerate the sample clip of ``steptrack demo`` (runtime/data/) from the shared fly data.

    python benchmarks/make_demo_clip.py [--start 0] [--frames 150] [--margin 32]

Cuts ``--frames`` frames from ``--start`` out of the SLEAP two-fly recording, cropped to
the smallest rectangle (sides multiples of 16) that holds both flies' keypoint boxes on
every one of those frames plus ``--margin`` pixels, at full resolution (the flies keep the
size the bundle was trained on). Writes ``demo_flies.mp4`` (mp4v, 25 fps), the flies' boxes
on the clip's first frame (``demo_flies_boxes.json``, the bundle's box rule applied to the
labels) and ``README.md`` (provenance and licence) into ``--out``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import steptrack
from _common import FLY_SLP, FLY_VIDEO, ROOT, parser
from steptrack.files.atomic import write_text
from steptrack.geometry import box_from_keypoints, xyxy_to_xywh
from steptrack.labels.readers import read_labels

CLIP, BOXES = "demo_flies.mp4", "demo_flies_boxes.json"

README = """# Sample clip for `steptrack demo`

`{clip}`: frames {a}-{b} ({n} frames, {fps:g} fps) of the SLEAP two-fly example
recording `20190128_113421.120s.mp4` (1024x1024), cropped to x {x0}-{x1}, y {y0}-{y1}
({w}x{h} px, full resolution) and re-encoded as mp4v.

`{boxes}`: both flies' boxes (x, y, w, h on the clip's first frame) from the
recording's SLEAP labels (`track_0` -> `fly0`, `track_1` -> `fly1`), padded by the default
bundle's box rule.

Source: the SLEAP project (github.com/talmolab/sleap, docs/notebooks/analysis_example/),
Clear BSD License (see the LICENSE file of that repository).

Regenerate with `python benchmarks/make_demo_clip.py --start {a} --frames {n} --margin {m}`
(needs the shared data in `../shared/data/flies`).
"""


def crop_rect(boxes: np.ndarray, margin: int, width: int, height: int) -> tuple[int, ...]:
    """x0, y0, x1, y1 holding every xyxy box plus ``margin``, sides multiples of 16."""
    lo = np.floor(np.nanmin(boxes[:, :2], axis=0)) - margin
    hi = np.ceil(np.nanmax(boxes[:, 2:], axis=0)) + margin
    size = np.ceil((hi - lo) / 16) * 16
    lo = np.clip(np.round((lo + hi - size) / 2), 0, np.array([width, height]) - size)
    x0, y0 = (int(v) for v in lo)
    return x0, y0, x0 + int(size[0]), y0 + int(size[1])


def main() -> None:
    p = parser(__doc__, json_out=False)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--margin", type=int, default=32)
    p.add_argument("--out", type=Path, default=ROOT / "runtime" / "data")
    a = p.parse_args()
    rule = steptrack.load().spec.box_rule
    pose = read_labels(FLY_SLP)
    by_frame = {lf.frame_index: lf for lf in pose.frames}
    span = range(a.start, a.start + a.frames)
    boxes = {}  # frame -> {track: xyxy}
    for f in span:
        boxes[f] = {
            i.track: box_from_keypoints(i.keypoints, rule.pad_frac, rule.min_pad_px)
            for i in by_frame[f].instances
        }
    tracks = sorted(boxes[a.start])
    cap = cv2.VideoCapture(str(FLY_VIDEO))
    fps = cap.get(cv2.CAP_PROP_FPS)
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    all_boxes = np.array([b for f in span for b in boxes[f].values()])
    x0, y0, x1, y1 = crop_rect(all_boxes, a.margin, width, height)
    a.out.mkdir(parents=True, exist_ok=True)
    tmp = a.out / f".{CLIP}.tmp.mp4"
    w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (x1 - x0, y1 - y0))
    cap.set(cv2.CAP_PROP_POS_FRAMES, a.start)
    for _ in span:
        ok, frame = cap.read()
        if not ok:
            raise SystemExit(f"{FLY_VIDEO}: cannot read frame {a.start + _}")
        w.write(np.ascontiguousarray(frame[y0:y1, x0:x1]))
    w.release()
    cap.release()
    os.replace(tmp, a.out / CLIP)
    shift = np.array([x0, y0, 0, 0], dtype=np.float64)
    entries = [
        {
            "id": f"fly{i}",
            "box": [round(float(v), 1) for v in xyxy_to_xywh(boxes[a.start][t]) - shift],
        }
        for i, t in enumerate(tracks)
    ]
    write_text(a.out / BOXES, json.dumps(entries) + "\n")
    write_text(
        a.out / "README.md",
        README.format(
            clip=CLIP, boxes=BOXES, a=a.start, b=a.start + a.frames - 1, n=a.frames, fps=fps,
            x0=x0, x1=x1 - 1, y0=y0, y1=y1 - 1, w=x1 - x0, h=y1 - y0, m=a.margin,
        ),
    )  # fmt: skip
    size = (a.out / CLIP).stat().st_size
    print(f"wrote {a.out / CLIP} ({x1 - x0}x{y1 - y0}, {a.frames} frames, {size / 1e6:.2f} MB)")
    print(f"boxes: {entries}")


if __name__ == "__main__":
    main()

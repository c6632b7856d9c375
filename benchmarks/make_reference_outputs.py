"""Reference outputs of the PyTorch tracker, for the ONNX parity test (tests/test_parity.py).

    python benchmarks/make_reference_outputs.py [--checkpoint tests/assets/flies_reference.pt]
        [--start 2400] [--frames 100] [--threads 2] [--out tests/assets/flies_reference_outputs.npz]

Runs the Tracker loop driven by the PyTorch network (``TorchRunner`` over the checkpoint the
shipped ``flies`` bundle was exported from) on frames START.. of the shared fly video, both
flies initialised from their labelled boxes on frame START, and stores for every frame and
target: box (x1, y1, x2, y2), box score, keypoints (x, y, score), memory-update and lost
flags, plus what produced them (checkpoint hash, torch version, threads, init boxes).

The parity test runs the ONNX tracker against this file instead of re-running PyTorch over
the whole sequence, and re-runs the first frames through :func:`track` with a
:func:`torch_runner` to check that the file still matches the PyTorch path. Rerun this script
whenever the network, the checkpoint or the tracking loop changes on purpose.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import FLY_SLP, FLY_VIDEO, ROOT, parser  # noqa: E402

CHECKPOINT = ROOT / "tests" / "assets" / "flies_reference.pt"
OUT = ROOT / "tests" / "assets" / "flies_reference_outputs.npz"
IDS = ("fly0", "fly1")
KEYS = ("boxes", "box_scores", "keypoints", "memory_updated", "lost")


def read_sequence(start: int, n: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames start..start+n-1 of the fly video and both flies' labelled boxes (x, y, w, h)
    on frame ``start`` by the bundle's keypoint-extent rule."""
    import cv2
    import sleap_io as sio
    from steptrack.geometry import box_from_keypoints, xyxy_to_xywh

    labels = sio.load_slp(str(FLY_SLP)).numpy()
    boxes = np.stack([xyxy_to_xywh(box_from_keypoints(labels[start, t])) for t in range(2)])
    cap = cv2.VideoCapture(str(FLY_VIDEO))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    frames = []
    for _ in range(n):
        ok, f = cap.read()
        if not ok:
            raise RuntimeError(f"{FLY_VIDEO}: cannot read frame {start + len(frames)}")
        frames.append(f)
    cap.release()
    return frames, boxes


def torch_runner(checkpoint: Path = CHECKPOINT, threads: int = 2) -> Any:
    """The PyTorch runner over ``checkpoint`` with the shipped flies bundle's spec."""
    import steptrack
    import torch
    from steptrack.export.checkpoint import net_from_checkpoint
    from steptrack.export.reference import TorchRunner

    torch.set_num_threads(threads)
    net, _ = net_from_checkpoint(torch.load(checkpoint, map_location="cpu", weights_only=True))
    return TorchRunner(net, steptrack.load("flies").spec)


def track(
    tracker: Any, frames: Sequence[np.ndarray], boxes: np.ndarray, ids: Sequence[str] = IDS
) -> dict[str, np.ndarray]:
    """Init on frames[0], step through the rest; the per-frame outputs as arrays (T, N, ...)."""
    res = [tracker.init(frames[0], boxes, ids=list(ids))]
    res += [tracker.step(f) for f in frames[1:]]
    return {
        "boxes": np.array([[t.box_xyxy for t in r] for r in res]),
        "box_scores": np.array([[t.box_score for t in r] for r in res]),
        "keypoints": np.array([[t.keypoints for t in r] for r in res]),
        "memory_updated": np.array([[t.memory_updated for t in r] for r in res]),
        "lost": np.array([[t.lost for t in r] for r in res]),
    }


def sha256_16(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def load_reference(path: Path = OUT) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The stored arrays and their metadata."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return arrays, meta


def main(argv: Sequence[str] | None = None) -> int:
    p = parser(__doc__, json_out=False)
    p.add_argument("--checkpoint", type=Path, default=CHECKPOINT)
    p.add_argument("--start", type=int, default=2400)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=OUT)
    a = p.parse_args(argv)
    import torch
    from steptrack.tracking.tracker import Tracker

    frames, boxes = read_sequence(a.start, a.frames)
    out = track(Tracker(runner=torch_runner(a.checkpoint, a.threads)), frames, boxes)
    meta = {
        "video": FLY_VIDEO.name,
        "start": a.start,
        "frames": a.frames,
        "ids": list(IDS),
        "init_boxes_xywh": boxes.tolist(),
        "bundle": "flies",
        "checkpoint": a.checkpoint.name,
        "checkpoint_sha256_16": sha256_16(a.checkpoint),
        "torch": torch.__version__,
        "threads": a.threads,
        "command": "python benchmarks/make_reference_outputs.py " + " ".join(sys.argv[1:]),
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, meta=np.array(json.dumps(meta)), **out)
    upd = out["memory_updated"][1:]
    print(
        f"wrote {a.out}: {a.frames} frames x {len(IDS)} targets, "
        f"{int(upd.sum())} memory updates, {int(out['lost'].sum())} lost target-frames"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

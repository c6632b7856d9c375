"""Lost runs and same-fly frames of a two-fly tracks CSV against the shared pseudo-labels.

    python benchmarks/lost_runs.py TRACKS.csv [--labels SLP] [--json OUT]

- every run of consecutive ``lost`` frames per target (first, last, length), and whether
  the labels show that fly in view on it (the shared labels have both flies on every frame);
- same-fly frames: frames on which neither target is lost and both targets' thorax
  keypoints are nearest the same labelled thorax (both targets on one fly).

For the acceptance of re-acquisition (issue 10): track the whole shared video from
``examples/flies_boxes.json`` and run this on the CSV.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from steptrack.io.tracks_read import read_tracks

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import FLY_SLP, parser, true_runs, write_json  # noqa: E402
from stress_clips import load_keypoints  # noqa: E402


def lost_runs(lost: np.ndarray, frames: np.ndarray) -> list[tuple[int, int, int]]:
    """(first frame, last frame, length) of each run of lost frames."""
    return [(int(frames[a]), int(frames[b - 1]), int(b - a)) for a, b in true_runs(lost)]


def same_fly_frames(t, kp: np.ndarray, thorax: int = 1) -> list[int]:
    """Frames where neither target is lost and both thoraxes are nearest one labelled fly."""
    pred = t.keypoints[:, :, thorax, :2]  # (F, T, 2)
    lab = kp[t.frames][:, :, thorax]  # (F, G, 2)
    near = np.argmin(np.linalg.norm(pred[:, :, None] - lab[:, None], axis=-1), axis=2)
    same = (near[:, 0] == near[:, 1]) & ~t.lost.any(axis=1)
    return [int(f) for f in t.frames[same]]


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("tracks")
    p.add_argument("--labels", default=str(FLY_SLP))
    a = p.parse_args(argv)
    t = read_tracks(a.tracks)
    kp = load_keypoints(Path(a.labels))
    in_view = np.all(np.isfinite(kp[t.frames][..., 0]).any(axis=2), axis=1)  # (F,) both seen
    report = {"tracks": a.tracks, "frames": len(t.frames), "lost_runs": {}, "same_fly": []}
    for j, tid in enumerate(t.target_ids):
        runs = lost_runs(t.lost[:, j], t.frames)
        report["lost_runs"][tid] = runs
        shown = ", ".join(f"{s}-{e} ({n})" for s, e, n in runs) or "none"
        print(f"{tid}: {int(t.lost[:, j].sum())} lost frames; runs: {shown}")
    report["longest_run_in_view"] = max(
        (
            n
            for runs in report["lost_runs"].values()
            for s, e, n in runs
            if in_view[np.searchsorted(t.frames, s)]
        ),
        default=0,
    )
    report["same_fly"] = same_fly_frames(t, kp)
    report["reacquired"] = {
        tid: [int(f) for f in t.frames[t.reacquired[:, j]]] for j, tid in enumerate(t.target_ids)
    }
    print(f"longest lost run with the fly in view: {report['longest_run_in_view']} frames")
    print(f"same-fly frames: {len(report['same_fly'])} {report['same_fly']}")
    print(f"re-acquired on: {report['reacquired']}")
    write_json(a.json, report, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What the rig benchmark's swap frames are: lost rows, or tracked boxes spanning two animals.

    python benchmarks/rigs.py --split train --renderings x0.375_blur_jpeg25 ... --tracks DIR
    python benchmarks/swap_kinds.py DIR [DIR ...] [--json OUT]

Reads the ``.npz`` files ``rigs.py --tracks`` saves (boxes, lost flags and label boxes of
each rendering) and splits each rendering's swap frames (``identity_swaps``: a track's box
overlapping the other animal's label box more than its own's) into those on a *lost* row
(the row of a target the tracker has lost: its low-score guess or its last confident box)
and those on a *tracked* row; a tracked swap is *merged* when the box's long side exceeds
1.3 times its own animal's label box (1.3: no fly's label box long side in the training
frames exceeded 1.3 times its median over the 30 frames before, so a box that much longer
than its animal covers more than one). Also the frames on which a target's box is merged
while another target is lost (the inflated box then masks the lost one's animal: lost
targets are denied every holder's box, steptrack.tracking.contact.contact_claims). With
the box scores, what they still say under each rendering
(:func:`steptrack.analysis.evaluation.box_score_reliability`: the share of rows whose box
overlaps its own animal's label box by IoU >= 0.5, for box scores of at least 0.7 and under
0.4, and the score's AUROC as a detector of such rows); with the keypoints (``rigs.py
--tracks`` saves them since this script reads them), the same for keypoint scores against
PDJ@0.05 (:func:`steptrack.analysis.evaluation.score_reliability`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parser, write_json  # noqa: E402
from steptrack.analysis.evaluation import box_score_reliability, score_reliability  # noqa: E402
from steptrack.analysis.metrics import identity_swaps  # noqa: E402

MERGED = 1.3  # long side over the animal's own label box: more than one animal in the box
SURE, UNSURE = 0.7, 0.4  # box scores whose rows' hit shares are reported


def hit_share(rel: dict, lo: float, hi: float) -> tuple[int, float]:
    """(rows, share of hits) of the score bins of ``rel`` inside [lo, hi]."""
    bins = [b for b in rel["bins"] if b["lo"] >= lo - 1e-9 and b["hi"] <= hi + 1e-9]
    n = sum(b["count"] for b in bins)
    hits = sum(b["count"] * b["hit_share"] for b in bins if b["count"])
    return n, (hits / n if n else float("nan"))


def long_side(xyxy: np.ndarray) -> np.ndarray:
    """The longer side of each box (a rotating elongated animal's box keeps it, about)."""
    return np.maximum(xyxy[..., 2] - xyxy[..., 0], xyxy[..., 3] - xyxy[..., 1])


def kinds(
    boxes: np.ndarray,
    lost: np.ndarray,
    gt: np.ndarray,
    updated: np.ndarray | None = None,
    scores: np.ndarray | None = None,
    keypoints: np.ndarray | None = None,
    gt_keypoints: np.ndarray | None = None,
) -> dict[str, float]:
    """Swap frames by kind for one rendering (module doc); all arrays (F, T, ...). With the
    memory updates and box scores: the updates made from merged rows, and the median box
    score of merged and of other tracked rows."""
    t = boxes.shape[1]
    swaps = identity_swaps(boxes, gt, list(range(t)))
    tracked = ~lost
    merged = tracked & (long_side(boxes) > MERGED * long_side(gt))  # tracked rows only
    others_lost = np.stack([np.delete(lost, i, axis=1).any(axis=1) for i in range(t)], 1)
    out: dict[str, float] = {
        "swap_frames": int(swaps.any(axis=1).sum()),
        "swap_rows": int(swaps.sum()),
        "on_lost_rows": int((swaps & lost).sum()),
        "on_tracked_rows": int((swaps & tracked).sum()),
        "tracked_and_merged": int((swaps & merged).sum()),
        "merged_rows": int(merged.sum()),
        "merged_while_another_is_lost": int((merged & others_lost).sum()),
        "lost_rows": int(lost.sum()),
    }
    if updated is not None and scores is not None:

        def median(rows: np.ndarray) -> float:
            return float(np.median(scores[rows])) if rows.any() else float("nan")

        out["memory_updates_from_merged"] = int((updated & merged).sum())
        out["memory_updates"] = int(updated.sum())
        out["median_score_merged"] = median(merged)
        out["median_score_other_tracked"] = median(tracked & ~merged)
    if scores is not None:
        labelled = np.all(np.isfinite(gt), axis=-1)
        rel = box_score_reliability(scores[labelled], boxes[labelled], gt[labelled])
        out["box_score_auroc"] = rel["auroc"]
        out["rows_sure"], out["hits_sure"] = hit_share(rel, SURE, 1.0)
        out["rows_unsure"], out["hits_unsure"] = hit_share(rel, 0.0, UNSURE)
    if keypoints is not None and gt_keypoints is not None:
        labelled = np.all(np.isfinite(gt), axis=-1)
        rel = score_reliability(keypoints[labelled][..., 2], keypoints[labelled][..., :2],
                                gt_keypoints[labelled], gt[labelled])  # fmt: skip
        out["kp_score_auroc"] = rel["auroc"]
        out["kp_sure"], out["kp_hits_sure"] = hit_share(rel, SURE, 1.0)
        out["kp_unsure"], out["kp_hits_unsure"] = hit_share(rel, 0.0, UNSURE)
    return out


def main() -> int:
    p = parser(__doc__)
    p.add_argument("folders", nargs="+", help="--tracks folders of benchmarks/rigs.py")
    p.add_argument("--model", default=None, help="the bundle the tracks came from (recorded)")
    a = p.parse_args()
    files = sorted(f for d in a.folders for f in Path(d).glob("*.npz"))
    if not files:
        p.error(f"no .npz files in {' '.join(a.folders)} (benchmarks/rigs.py --tracks DIR)")
    out = {}
    for f in files:
        z = np.load(f)
        extra = (z["updated"].astype(bool), z["scores"]) if "updated" in z.files else (None, None)
        kps = (z["keypoints"], z["gt_keypoints"]) if "keypoints" in z.files else (None, None)
        out[f.stem] = k = kinds(z["boxes"], z["lost"].astype(bool), z["gt_boxes"], *extra, *kps)
        print(
            f"{f.stem}: {k['swap_rows']} swap rows ({k['on_lost_rows']} lost, "
            f"{k['on_tracked_rows']} tracked, {k['tracked_and_merged']} of them merged); "
            f"merged boxes on {k['merged_rows']} tracked rows, "
            f"{k['merged_while_another_is_lost']} while another target is lost"
            + (
                f"; memory updates from merged rows {k['memory_updates_from_merged']} of "
                f"{k['memory_updates']}; median box score merged "
                f"{k['median_score_merged']:.2f}, other tracked "
                f"{k['median_score_other_tracked']:.2f}"
                if "memory_updates" in k
                else ""
            )
            + (
                f"; box score >= {SURE}: {k['hits_sure']:.3f} of {k['rows_sure']} rows right, "
                f"< {UNSURE}: {k['hits_unsure']:.3f} of {k['rows_unsure']}"
                if "hits_sure" in k
                else ""
            )
            + (
                f"; keypoint score >= {SURE}: {k['kp_hits_sure']:.3f} of {k['kp_sure']} hits, "
                f"< {UNSURE}: {k['kp_hits_unsure']:.3f} of {k['kp_unsure']}"
                if "kp_hits_sure" in k
                else ""
            )
        )
    if a.json:
        write_json(a.json, {"model": a.model, "merged_ratio": MERGED, "renderings": out})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

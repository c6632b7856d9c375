"""Close contact between targets, as pure functions: who claims which cells on a frame, the
decoding again with the claims masked, the tracker's two-pass contact step, and the rows of
lost targets (never on a tracked target's animal).

A holder is a target on an animal (not lost, box score at least ``lost_threshold``). Two
holders whose boxes touch split the overlap; a lost target is denied every holder's box.
:func:`close_contact` runs it for one frame, between the batched decoding and
:func:`~steptrack.tracking.step.resolve_collisions`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ..geometry import Crop, box_iou, center_size_to_xyxy
from ..model.spec import CropGeometry
from ..results import TargetResult
from ..tracker_config import TrackerConfig
from .reacquire import found_where_lost, lost_report
from .step import Claim, Estimate, TargetState, decode_target


def contact_claims(
    boxes_xyxy: np.ndarray, holders: Sequence[bool], searching: Sequence[bool], cfg: TrackerConfig
) -> list[list[Claim]]:
    """Per target, the claims of the others to mask from its score maps on this frame.

    Only holders (targets on an animal: not lost, not searching) claim. Two holders whose
    boxes touch (0 < IoU <= ``cfg.overlap_block_iou``: close contact, not yet a collapse,
    which :func:`resolve_collisions` settles) split the overlap: each loses the cells of the
    other's box nearer the other's centre, so a keypoint or box peak on the neighbour's body
    is not taken. A searching (lost) target, whose box here is its last confident one, is
    denied every holder's whole box (it must not take an animal another holds), split the
    same way where the two touch (it was lost in close contact, beside its neighbour).
    Without ``cfg.claims``: no claims.
    """
    n = len(boxes_xyxy)
    claims: list[list[Claim]] = [[] for _ in range(n)]
    if not cfg.claims or n < 2:
        return claims
    ious = box_iou(boxes_xyxy[:, None], boxes_xyxy[None])
    centers = (boxes_xyxy[:, :2] + boxes_xyxy[:, 2:]) / 2
    for i in range(n):
        for j in range(n):
            if i == j or not holders[j]:
                continue
            if searching[i]:
                claims[i].append(Claim(boxes_xyxy[j], centers[j] if ious[i, j] > 0 else None))
            elif holders[i] and 0.0 < ious[i, j] <= cfg.overlap_block_iou:
                claims[i].append(Claim(boxes_xyxy[j], centers[j]))
    return claims


def resolve_claims(
    estimates: Sequence[Estimate],
    claims: Sequence[Sequence[Claim]],
    out: Mapping[str, np.ndarray],
    crops: Sequence[Crop],
    geometry: CropGeometry,
    top_down: bool = False,
    centers: np.ndarray | None = None,
) -> list[Estimate]:
    """Decode again every target that has claims (:func:`contact_claims`) with them masked.

    Its own centre (for split claims) is ``centers[i]``, by default that of its first
    decoding (top-down: of its given box, which it keeps as its anchor).
    """
    resolved = []
    for i, (est, cl) in enumerate(zip(estimates, claims)):
        if cl:
            own = (est.anchor_xyxy[:2] + est.anchor_xyxy[2:]) / 2 if centers is None else centers[i]
            est = decode_target(
                out,
                i,
                crops[i],
                geometry,
                claims=cl,
                own_center=own,
                anchor=est.anchor_xyxy if top_down else None,
            )
        resolved.append(est)
    return resolved


def close_contact(
    states: Sequence[TargetState],
    estimates: list[Estimate],
    searching: Sequence[int],
    out: Mapping[str, np.ndarray],
    crops: Sequence[Crop],
    geometry: CropGeometry,
    cfg: TrackerConfig,
    top_down: bool,
) -> tuple[list[Estimate], np.ndarray]:
    """Close contact (:func:`contact_claims`) on one frame, in two passes.

    First the lost targets (``searching``) are decoded again without the holders' cells
    (their own centre: their last confident one); those found again where they were lost
    then hold too, and the holders are decoded again without the cells of every holder
    they touch. Returns the estimates and the boxes of the holders that were not lost.
    """
    n = len(estimates)
    lost = [i in searching for i in range(n)]
    holders = [not lost[i] and e.box_score >= cfg.lost_threshold for i, e in enumerate(estimates)]
    held = np.array([e.box_xyxy for e, h in zip(estimates, holders) if h]).reshape(-1, 4)
    boxes = np.stack(
        [
            center_size_to_xyxy(st.last_good_center, st.last_good_size)
            if lost[i]
            else e.anchor_xyxy
            for i, (st, e) in enumerate(zip(states, estimates))
        ]
    )
    if searching:
        claims = contact_claims(boxes, holders, lost, cfg)
        estimates = resolve_claims(
            estimates,
            [c if s else [] for c, s in zip(claims, lost)],
            out,
            crops,
            geometry,
            top_down,
            (boxes[:, :2] + boxes[:, 2:]) / 2,
        )
        for i in found_where_lost(states, list(searching), estimates, held, cfg):
            holders[i], boxes[i] = True, estimates[i].anchor_xyxy
    claims = contact_claims(boxes, holders, [False] * n, cfg)
    estimates = resolve_claims(
        estimates, [[] if s else c for c, s in zip(claims, lost)], out, crops, geometry, top_down
    )
    kept = [e.box_xyxy for e, h, s in zip(estimates, holders, lost) if h and not s]
    return estimates, np.array(kept).reshape(-1, 4)


def report_lost(results: list[TargetResult], states: Sequence[TargetState]) -> list[TargetResult]:
    """Lost targets' rows, never on a tracked target's animal (:func:`lost_report`)."""
    holders = np.array([r.box_xyxy for r in results if not r.lost]).reshape(-1, 4)
    if not len(holders) or not any(r.lost for r in results):
        return results
    out = []
    for r, st in zip(results, states):
        if r.lost:
            good = center_size_to_xyxy(st.last_good_center, st.last_good_size)
            box, kps = lost_report(r.box_xyxy, r.keypoints, good, holders)
            r = dataclasses.replace(r, box_xyxy=box, keypoints=kps)
        out.append(r)
    return out

"""A tracked target never slides onto an animal another target holds (pure functions).

Two rules already keep targets apart: touching holders split the overlap of their boxes
(:func:`steptrack.tracking.contact.contact_claims`), and of two targets collapsed onto one animal the
one that moved further holds still (:func:`steptrack.tracking.step.resolve_collisions`). Neither
catches a target whose decoding slides toward its neighbour while the boxes still overlap
little -- on a small or blurred animal the target model scores the neighbour nearly as high
as its own (:mod:`steptrack.tracking.reacquire`), and a crop holding both lets its peak wander.

The rule here is geometric and scale-free. On each frame, two holders *slid together* when
the distance between their decoded centres is less than half the distance between their
previous centres; the one that moved further slid onto the other's animal. Animals in
contact close their gap gradually, so a gap halved in one frame is a decoding that jumped
onto the neighbour (a pair moving fast side by side keeps its gap and is not touched). The
target is decoded again with its own model on its own side only (every cell nearer the
neighbour's decoding than its own previous centre masked): its score there against the
neighbour's side it had. A sighting there (at least the lost threshold) is taken; otherwise
the target holds its last position, not lost (its animal is likely hidden by the touching
neighbour), reported there with no keypoints. Either way the frame is *contested*: no
memory update, and the result says so (``TargetResult.contested``), instead of following
the wrong animal. Targets that overlap beyond the collision threshold are settled first by
the collision rule (the one held there is not checked here).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ..geometry import Crop
from ..model.spec import CropGeometry
from .step import Claim, Estimate, TrackerConfig, decode_target


def slid_onto(
    new_centers: np.ndarray, prev_centers: np.ndarray, holders: Sequence[bool]
) -> list[int]:
    """Per target, the holder whose animal its decoding slid onto (module doc), else -1.

    Args:
        new_centers: (N, 2) decoded centres on this frame.
        prev_centers: (N, 2) centres on the previous frame.
        holders: which targets hold an animal (tracked, not lost); others are neither
            checked nor checked against.

    Two holders slid together when the distance between their centres fell below half of
    what it was; the one that moved further did the sliding (none on a tie). Of several
    such neighbours the nearest decoding is named.
    """
    new = np.asarray(new_centers, dtype=np.float64).reshape(-1, 2)
    prev = np.asarray(prev_centers, dtype=np.float64).reshape(-1, 2)
    n = len(new)
    moved = np.linalg.norm(new - prev, axis=1)
    gap_new = np.linalg.norm(new[:, None] - new[None], axis=-1)
    gap_prev = np.linalg.norm(prev[:, None] - prev[None], axis=-1)
    onto = [-1] * n
    for i in range(n):
        best = np.inf
        for j in range(n):
            if (
                i != j
                and holders[i]
                and holders[j]
                and gap_new[i, j] < 0.5 * gap_prev[i, j]
                and moved[i] > moved[j]
                and gap_new[i, j] < best
            ):
                onto[i], best = j, gap_new[i, j]
    return onto


def own_side_claim(crop: Crop, neighbour_center: np.ndarray) -> Claim:
    """A claim on every cell of ``crop`` nearer ``neighbour_center`` than the target's own."""
    whole = crop.box_to_image(np.array([0.0, 0.0, crop.size, crop.size]))
    return Claim(whole, np.asarray(neighbour_center, dtype=np.float64))


def held_still(est: Estimate, center: np.ndarray, decoded_xyxy: np.ndarray) -> Estimate:
    """``est`` holding at ``center`` (the decoded box's size there), without keypoints."""
    half = (np.asarray(decoded_xyxy, np.float64)[2:] - decoded_xyxy[:2]) / 2
    box = np.concatenate([center - half, center + half])
    none = np.full_like(est.keypoints, np.nan)
    none[:, 2] = 0.0
    return dataclasses.replace(est, box_xyxy=box, keypoints=none, anchor_xyxy=box, hold=True)


def refuse_drift(
    estimates: Sequence[Estimate],
    prev_centers: np.ndarray,
    holders: Sequence[bool],
    out: Mapping[str, np.ndarray],
    crops: Sequence[Crop],
    geometry: CropGeometry,
    cfg: TrackerConfig,
) -> list[Estimate]:
    """The estimates with every target that slid onto a holder's animal decoded again on its
    own side, ``contested`` and blocked, holding still when nothing is sighted there."""
    if not cfg.refuse_drift or len(estimates) < 2:
        return list(estimates)
    prev = np.asarray(prev_centers, dtype=np.float64)
    new = np.stack([(e.anchor_xyxy[:2] + e.anchor_xyxy[2:]) / 2 for e in estimates])
    resolved = []
    for i, (est, j) in enumerate(zip(estimates, slid_onto(new, prev, holders))):
        if j >= 0:  # keep the cells nearer where it was than where the neighbour is now
            again = decode_target(
                out,
                i,
                crops[i],
                geometry,
                claims=[own_side_claim(crops[i], new[j])],
                own_center=prev[i],
            )
            est = dataclasses.replace(again, contested=True, blocked=True)
            if again.box_score < cfg.lost_threshold:
                est = held_still(est, prev[i], estimates[i].box_xyxy)
        resolved.append(est)
    return resolved

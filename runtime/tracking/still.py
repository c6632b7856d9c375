"""Which targets are still on a frame, and what a computed frame keeps for them to reuse:
the tracker's side of the change test of :mod:`steptrack.tracking.change` (its rules, its
difference against the reference's thumbnail, the noise level it learns on the video).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..geometry import Crop
from ..tracker_config import TrackerConfig
from .change import (
    Reference,
    background_level,
    change_level,
    crop_box,
    crop_thumbnail,
    crops_overlap,
    difference,
    may_reuse,
    still,
    update_noise,
)
from .step import Estimate, TargetState, should_update_memory


def still_targets(
    frame: np.ndarray,
    states: Sequence[TargetState],
    crops: Sequence[Crop],
    cfg: TrackerConfig,
    noise: float | None,
    border: float | tuple[float, ...],
) -> tuple[dict[int, Reference], float | None]:
    """The targets that reuse their reference on this frame, by the rules (:func:`may_reuse`)
    and the change test, and the noise level updated with this frame's background.

    A target is tested where the rules allow a reuse; before the first noise sample, any
    tracked target's difference gives one (its background level), so the test has a noise
    level to compare against from the next frame on.
    """
    refs = [st.reference for st in states]
    overlaps = crops_overlap(
        [[crop_box(c), *([crop_box(r.crop)] if r else [])] for c, r in zip(crops, refs)]
    )
    chosen, samples = {}, []
    for i, (st, r) in enumerate(zip(states, refs)):
        if r is None:
            continue
        due = should_update_memory(
            r.box_score, r.kp_scores, cfg.tau, st.frames_since_update + 1,
            cfg.min_update_interval,
        )  # fmt: skip
        rules = may_reuse(
            has_reference=True,
            reuses=r.reuses,
            max_reuses=cfg.reuse_max,
            lost=st.lost,
            overlaps=overlaps[i],
            update_due=due,
        )
        if rules or (noise is None and not st.lost):  # the test (or a first noise sample)
            d = difference(crop_thumbnail(frame, r.crop, border), r.thumb)
            samples.append(background_level(d))
            if rules and still(change_level(d), noise, cfg.reuse_threshold):
                chosen[i] = r
    if samples:
        noise = update_noise(noise, float(np.median(samples)))
    return chosen, noise


def reference_of(
    frame: np.ndarray,
    crop: Crop,
    out: Mapping[str, np.ndarray],
    row: int,
    est: Estimate,
    border: float | tuple[float, ...],
) -> Reference:
    """This frame's crop and outputs of one target (row ``row``), for still frames to reuse."""
    return Reference(
        crop,
        crop_thumbnail(frame, crop, border),
        {k: v[row].copy() for k, v in out.items()},
        float(est.box_score),
        est.keypoints[:, 2].copy(),
    )

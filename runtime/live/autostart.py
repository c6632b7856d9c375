"""``--init auto`` on a live source: watch the scene a few seconds, then box the animals.

A static camera starts itself: frames spread over ``seconds`` of the source are the sample
:mod:`steptrack.autoinit` learns the scene from (polarity and a background robust to
animals that rest), and the ``n`` largest foreground blobs of the last one become the
first boxes, padded by the model's box rule like training labels. The frames watched come
before the run: its rows start with the next frame.
"""

from __future__ import annotations

import logging

import numpy as np

from ..autoinit.blobs import blob_to_box
from ..autoinit.targets import blobs_in_frame, scene_from_frames
from ..errors import InputError
from ..geometry import xyxy_to_xywh
from ..model.spec import BoxRule
from .capture import Capture

log = logging.getLogger(__name__)


def watch(capture: Capture, seconds: float, samples: int = 40) -> list[np.ndarray]:
    """About ``samples`` frames spread over ``seconds`` of the (started) capture; the last
    one is the newest frame when the time is up."""
    frames: list[np.ndarray] = []
    clock = capture.clock  # the capture's: its stamps and this window are on one clock
    t0 = clock.monotonic()
    next_at = t0
    while True:
        item = capture.get()
        if item is None:
            break
        stamp, frame = item
        if stamp.mono >= next_at:
            frames.append(frame)
            next_at += seconds / samples
        if clock.monotonic() - t0 >= seconds:
            frames.append(frame)
            break
    return frames


def auto_boxes(
    capture: Capture, n_targets: int, box_rule: BoxRule | None, seconds: float = 10.0
) -> np.ndarray:
    """``(n, 4)`` xywh boxes of the animals on the newest frame after watching ``seconds``.

    Raises:
        InputError: the source gave too few frames, or fewer than ``n`` animals were found.
    """
    frames = watch(capture, seconds)
    if len(frames) < 5:
        raise InputError(f"{capture.source}: only {len(frames)} frame(s) in {seconds:g} s; "
                         "auto-init needs a running source")  # fmt: skip
    scene = scene_from_frames(frames)
    blobs = blobs_in_frame(scene, frames[-1], n_targets)
    if len(blobs) < n_targets:
        raise InputError(f"auto-init found {len(blobs)} animal(s), not {n_targets}: give "
                         "--boxes, or watch longer (--init-seconds)")  # fmt: skip
    log.info("auto-init: %d animal(s) found after watching %d frames", n_targets, len(frames))
    return xyxy_to_xywh(np.stack([blob_to_box(b.box_xyxy, box_rule) for b in blobs[:n_targets]]))

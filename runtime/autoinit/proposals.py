"""Static-camera proposals for re-acquisition: foreground blobs of the auto-init background.

On a static camera the background model of ``--init auto`` (:mod:`steptrack.autoinit`) shows
where the animals are on any frame; a lost target then scores a few crops on the blobs no
other target holds instead of sweeping the whole frame (:mod:`steptrack.tracking.reacquire`).

    proposer = BlobProposer.from_video("video.mp4")     # InputError on a moving camera
    tracker = Tracker(bundle, proposer=proposer)

Blobs are only computed on frames where a target is lost.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import InputError
from .background import foreground_mask
from .targets import Scene, blobs_in_frame, learn_scene

log = logging.getLogger(__name__)

#: A static camera leaves the animals as the only foreground: at most this fraction of a
#: sampled frame differs from the background (median over the samples). Animals covering a
#: tenth of the view are beyond what auto-init accepts as one animal's blob already (a
#: quarter of the frame), while a panning camera differs almost everywhere.
MAX_FOREGROUND_FRACTION: float = 0.1


def foreground_fraction(scene: Scene) -> float:
    """Median over the scene's sampled frames of the fraction of foreground pixels."""
    return float(
        np.median(
            [foreground_mask(img, scene.background, scene.polarity).mean() for img in scene.stack]
        )
    )


class BlobProposer:
    """Foreground blob boxes (xyxy, image pixels) of a frame, from a learned scene."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    @classmethod
    def from_video(
        cls, video_path: str | Path, start_frame: int = 0, sample_frames: int = 60
    ) -> BlobProposer:
        """Learn the background of a video (frames sampled across it) and check it is static.

        Raises:
            InputError: unreadable video, or one whose camera does not look static.
        """
        scene = learn_scene(video_path, start_frame, sample_frames)
        frac = foreground_fraction(scene)
        if frac > MAX_FOREGROUND_FRACTION:
            raise InputError(
                f"{Path(video_path).name}: the camera does not look static ({100 * frac:.0f}% "
                f"of a frame differs from the background, more than "
                f"{100 * MAX_FOREGROUND_FRACTION:.0f}%)"
            )
        log.info("static camera: %.2f%% of a frame is foreground", 100 * frac)
        return cls(scene)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """(M, 4) xyxy boxes of the plausible blobs of ``frame`` (BGR or gray), largest first."""
        blobs = blobs_in_frame(self.scene, frame, 0)
        if not blobs:
            return np.zeros((0, 4))
        return np.stack([b.box_xyxy for b in blobs])

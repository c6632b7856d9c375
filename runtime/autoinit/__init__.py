"""Static-camera auto-initialisation: the scene, its blobs, first-frame boxes, proposals.

:mod:`.background` (polarity and background), :mod:`.blobs` (animal blobs of a
foreground mask), :mod:`.targets` (the scene of a video and the first-frame boxes in it),
:mod:`.proposals` (``BlobProposer``: boxes for lost targets).
"""

from .targets import (
    Scene,
    blobs_in_frame,
    detect_blobs,
    find_targets,
    learn_scene,
    measure_blob_scale,
)

__all__ = [
    "Scene",
    "blobs_in_frame",
    "detect_blobs",
    "find_targets",
    "learn_scene",
    "measure_blob_scale",
]

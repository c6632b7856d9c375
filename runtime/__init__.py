"""steptrack: track animals and estimate their keypoints from one first-frame box (STEP).

The runtime needs only NumPy, onnxruntime and OpenCV; it never imports torch.
"""

from __future__ import annotations

from .release import __version__, keep_old_paths

keep_old_paths()  # the paths issue 31 moved import for one release

from .errors import BundleError, ConfigError, InputError, StepError  # noqa: E402
from .results import FrameResult, TargetResult  # noqa: E402

__all__ = [
    "__version__",
    "StepError",
    "InputError",
    "BundleError",
    "ConfigError",
    "FrameResult",
    "TargetResult",
]

from .job import RunSummary, TrackJob, run, track  # noqa: E402
from .model.bundle import DEFAULT_MODEL, Bundle, list_bundles, load  # noqa: E402
from .tracking.tracker import Tracker, TrackerConfig  # noqa: E402

__all__ += [
    "DEFAULT_MODEL",
    "Bundle",
    "list_bundles",
    "load",
    "Tracker",
    "TrackerConfig",
    "RunSummary",
    "TrackJob",
    "run",
    "track",
]


def __getattr__(name: str) -> object:
    """The modules issue 31 moved, as attributes of the package, for one release."""
    from .release import old_module

    return old_module(__name__, name)

"""steptrack: track animals and estimate their keypoints from one first-frame box (STEP).

The runtime needs only NumPy, onnxruntime and OpenCV; it never imports torch.
"""

from __future__ import annotations

__version__ = "0.1.0"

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

from .bundle import DEFAULT_MODEL, Bundle, list_bundles, load  # noqa: E402
from .job import RunSummary, TrackJob, run, track  # noqa: E402
from .tracker import Tracker, TrackerConfig  # noqa: E402

__all__ += ["DEFAULT_MODEL", "Bundle", "list_bundles", "load", "Tracker", "TrackerConfig",
            "RunSummary", "TrackJob", "run", "track"]

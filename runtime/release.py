"""This release: its version, and the import paths that issue 31 moved.

A leaf: it imports nothing of steptrack, so any module may ask it for ``__version__``.
The old paths keep working for one release: importing ``steptrack.bundle`` gives
``steptrack.model.bundle`` with a DeprecationWarning that names the new path
(:func:`keep_old_paths`, called by ``import steptrack``). Remove :data:`MOVED` and the
finder in the release after. :data:`MOVED_SETTINGS` names where a former tracker setting
went (``threads``: the runner's option).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

__version__ = "0.1.0"

#: old dotted path -> where the module is now (issue 31)
MOVED: dict[str, str] = {
    "steptrack.io.jsonsafe": "steptrack.jsonsafe",
    "steptrack.io.pose": "steptrack.labels.pose",
    "steptrack.io.labels": "steptrack.labels.readers",
    "steptrack.io.dlc_labels": "steptrack.labels.dlc_labels",
    "steptrack.io.label_boxes": "steptrack.labels.label_boxes",
    "steptrack.io.split": "steptrack.labels.split",
    "steptrack.io.atomic": "steptrack.files.atomic",
    "steptrack.io.outputs": "steptrack.files.outputs",
    "steptrack.bundle": "steptrack.model.bundle",
    "steptrack.spec": "steptrack.model.spec",
    "steptrack.manifest": "steptrack.model.manifest",
    "steptrack.session": "steptrack.model.session",
    "steptrack.background": "steptrack.autoinit.background",
    "steptrack.blobs": "steptrack.autoinit.blobs",
    "steptrack.proposals": "steptrack.autoinit.proposals",
    "steptrack.pipeline": "steptrack.tracking.pipeline",
    "steptrack.tracker": "steptrack.tracking.tracker",
    "steptrack.step": "steptrack.tracking.step",
    "steptrack.drift": "steptrack.tracking.drift",
    "steptrack.reacquire": "steptrack.tracking.reacquire",
    "steptrack.rescale": "steptrack.tracking.rescale",
    "steptrack.batch.manifest": "steptrack.batch.videos",
    "steptrack.live.record": "steptrack.live.recorder",
    "steptrack.live.job": "steptrack.live.run",
    "steptrack.job.outputs": "steptrack.job.extras",
    "steptrack.export.frames": "steptrack.export.frame_cache",
}


#: old TrackerConfig setting -> where it is now (issue 31): refused with this one line
MOVED_SETTINGS: dict[str, str] = {
    "threads": "an option of the runner, not a tracker setting: give it to the tracker or the "
    "job (Tracker(bundle, threads=N), TrackJob(threads=N), steptrack.track(..., threads=N), "
    "steptrack track --threads N)",
}


class _Moved(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old path as the module at its new place (the same module object)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        new = MOVED[spec.name]
        warnings.warn(
            f"{spec.name} moved to {new}; the old path goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module(new)

    def exec_module(self, module: ModuleType) -> None:
        pass  # the module at its new place is imported already


def old_module(package: str, name: str) -> ModuleType:
    """``steptrack.tracker`` and the like as attributes (a package's ``__getattr__``)."""
    if f"{package}.{name}" not in MOVED:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    return importlib.import_module(f"{package}.{name}")  # through the finder: it warns


def keep_old_paths() -> None:
    """Let the old import paths of :data:`MOVED` import (once per process)."""
    if not any(isinstance(f, _Moved) for f in sys.meta_path):
        sys.meta_path.insert(0, _Moved())  # before any path finder: no old file may answer

"""The steptrack error family: expected failures a user can fix, reported in one line."""

from __future__ import annotations


class StepError(Exception):
    """Base class of every expected steptrack failure (bad input, bad bundle, bad config)."""


class InputError(StepError):
    """A video, frame, box or boxes file that cannot be used."""


class BundleError(StepError):
    """A model bundle that is missing, malformed or incompatible."""


class ConfigError(StepError):
    """A configuration file or option that is invalid."""


class MissingDependencyError(StepError):
    """An optional dependency is needed for the requested feature."""

    def __init__(self, package: str, extra: str, feature: str) -> None:
        super().__init__(
            f"{feature} needs the '{package}' package: pip install 'steptrack[{extra}]'"
        )

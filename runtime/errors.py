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


class OutputError(StepError):
    """An output that cannot be written completely (full disk, read-only folder, a lock
    held by another run); nothing is left under the output's final name."""


class ProcessorError(StepError):
    """A ``--processor``'s ``process()`` or ``close()`` raised (the message names it)."""


class ParameterError(InputError):
    """A bad value of one named parameter of a library call.

    The message is a template in which ``{name}`` stands for the parameter: ``str()`` names
    the Python parameter, and a front end names its own option instead with :meth:`named`.

    Args:
        parameter: the keyword parameter whose value is wrong (e.g. ``"fps"``).
        template: the message, with ``{name}`` where the parameter is named.
    """

    def __init__(self, parameter: str, template: str) -> None:
        self.parameter = parameter
        self.template = template
        super().__init__(self.named(parameter))

    def named(self, name: str) -> str:
        """The message with ``name`` (e.g. a command-line option) for the parameter."""
        return self.template.replace("{name}", name)


class MissingDependencyError(StepError):
    """An optional dependency is needed for the requested feature."""

    def __init__(self, package: str, extra: str, feature: str) -> None:
        super().__init__(
            f"{feature} needs the '{package}' package: pip install 'steptrack[{extra}]'"
        )

"""What several commands share: library errors in option words, the training extra, --quiet,
--overwrite."""

from __future__ import annotations

import argparse
import importlib
import logging
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from types import ModuleType

from ..errors import InputError, ParameterError, StepError


@contextmanager
def option_names(names: Mapping[str, str]) -> Iterator[None]:
    """Report a library :class:`ParameterError` under the command's option for it.

    Args:
        names: library parameter -> option, e.g. ``{"fps": "--fps"}``.
    """
    try:
        yield
    except ParameterError as e:
        if e.parameter not in names:
            raise
        raise InputError(e.named(names[e.parameter])) from None


def import_train_side(module: str) -> ModuleType:
    """Import ``steptrack.export.<module>``; StepError with the pip hint when torch is missing."""
    try:
        return importlib.import_module(f"steptrack.export.{module}")
    except ModuleNotFoundError as e:
        if e.name and not e.name.startswith("steptrack"):
            raise StepError(
                f"this command needs the training extra ({e.name} is missing): "
                "pip install 'steptrack[train]'"
            ) from None
        raise


def add_overwrite(parser: argparse.ArgumentParser, what: str = "outputs") -> None:
    """The ``--overwrite`` option: replace existing steptrack outputs of the same kind."""
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help=f"replace existing {what} when they are steptrack outputs of the same kind "
        "(never anything else: see docs/reliability.md)",
    )


def log_level(quiet: bool) -> None:
    """The ``steptrack`` loggers at WARNING with ``--quiet``, else at INFO (progress lines)."""
    logging.getLogger("steptrack").setLevel(logging.WARNING if quiet else logging.INFO)

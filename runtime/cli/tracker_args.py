"""The tracker's options of every command that tracks (``track``, ``live``), made from the
:class:`~steptrack.TrackerConfig` declarations.

Every setting declared with ``cli=True`` is an option (``--`` + its name with dashes), with
the setting's help text: declaring one adds it to each command. :func:`settings_of` gives
the values given on the command line, the override mapping a
:class:`~steptrack.job.TrackJob` or :class:`~steptrack.live.LiveOptions` carries (the
bundle's settings stay under it: :meth:`~steptrack.TrackerConfig.from_spec`).
"""

from __future__ import annotations

import argparse
from collections.abc import Collection
from typing import Any

from ..tracker_config import settings

__all__ = ["add_settings", "option", "option_of_setting", "settings_of"]


def option(name: str) -> str:
    """The option of a library parameter: ``max_frames`` -> ``--max-frames``."""
    return "--" + name.replace("_", "-")


def add_settings(parser: argparse.ArgumentParser, skip: Collection[str] = ()) -> list[str]:
    """An option per command-line tracker setting (but those in ``skip``); their names,
    also kept in the parsed arguments for :func:`settings_of`."""
    names = []
    for name, s in settings().items():
        if not s.cli or name in skip:
            continue
        kw: dict[str, object] = {"help": s.help}
        if s.kind is bool:
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw.update(type=s.kind, metavar=s.metavar)
        parser.add_argument(option(name), dest=name, default=None, **kw)  # type: ignore[arg-type]
        names.append(name)
    parser.set_defaults(_settings=names)
    return names


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """The tracker settings given on the command line (those left out are not in it)."""
    return {name: getattr(args, name) for name in getattr(args, "_settings", ())
            if getattr(args, name) is not None}  # fmt: skip


def option_of_setting() -> dict[str, str]:
    """Tracker setting -> its option, for :func:`steptrack.cli.common.option_names`."""
    return {name: option(name) for name in settings()}

"""The tracker's settings: one frozen :class:`TrackerConfig`, each default and range once.

A setting is declared once, as a field here with its :class:`Setting` (range, help text,
whether ``steptrack track`` offers it as an option, whether a bundle may set it). Every
front end reads the declarations: the command line (``--tau``, made by
:func:`steptrack.cli.track_args.add_arguments`), the library (``steptrack.track(...,
tau=0.5)``, ``Tracker(bundle, tau=0.5)``), a bundle's ``tracker`` block in ``model.json``
(checked by :func:`check_block`) and the run record ``--resume`` compares.

Where a value comes from, later winning: the defaults here; the bundle (its older top-level
``tau`` / ``min_update_interval``, the pcutoff its training labels recorded, its
``tracker`` block); the caller's options (:meth:`TrackerConfig.from_spec`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

from .checks import is_int
from .errors import BundleError, ParameterError

__all__ = ["Setting", "TrackerConfig", "check_block", "recorded_pcutoff", "settings"]


@dataclass(frozen=True)
class Setting:
    """How one tracker setting is checked and offered.

    Attributes:
        kind: ``float``, ``int`` or ``bool``.
        low, high: the range (``high`` may be a function: a bound known at run time).
        low_open, high_open: the bound itself is excluded.
        optional: None is a value (it means "not set", e.g. no pcutoff).
        help: the option's help text (``steptrack track --help``).
        metavar: the option's value name.
        cli: ``steptrack track`` has an option for it (``--`` + the name with dashes).
        bundle: a bundle's ``tracker`` block may set it.
    """

    kind: type = float
    low: float | None = None
    high: float | Callable[[], float] | None = None
    low_open: bool = False
    high_open: bool = False
    optional: bool = False
    help: str = ""
    metavar: str = "X"
    cli: bool = False
    bundle: bool = True

    def check(self, name: str, value: Any) -> Any:
        """``value`` as this setting's type, else ParameterError naming ``{name}``."""
        if value is None and self.optional:
            return None
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ParameterError(name, f"{{name}} must be true or false, got {value!r}")
            return value
        if self.kind is int and not is_int(value):
            raise ParameterError(name, f"{{name}} must be an integer, got {value!r}")
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ParameterError(name, f"{{name}} must be a number, got {value!r}")
        v = self.kind(value)
        if not math.isfinite(v):
            raise ParameterError(name, f"{{name}} must be a finite number, got {value!r}")
        high = self.high() if callable(self.high) else self.high
        below = self.low is not None and (v <= self.low if self.low_open else v < self.low)
        above = high is not None and (v >= high if self.high_open else v > high)
        if below or above:
            raise ParameterError(name, f"{{name}} must be {self.range_text()}, got {value!r}")
        return v

    def range_text(self) -> str:
        """The range in words, e.g. "between 0 and 1 (exclusive)"."""
        high = self.high() if callable(self.high) else self.high
        lo, hi = (f"{b:g}" if b is not None else None for b in (self.low, high))
        if lo is not None and hi is not None:
            ends = {(True, True): " (exclusive)", (False, False): ""}.get(
                (self.low_open, self.high_open),
                f" ({'above' if self.low_open else 'from'} {lo}, "
                f"{'below' if self.high_open else 'up to'} {hi})",
            )
            return f"between {lo} and {hi}{ends}"
        if lo is not None:
            return f"{'>' if self.low_open else '>='} {lo}"
        return f"{'<' if self.high_open else '<='} {hi}" if hi is not None else "a number"


def setting(default: Any, **kw: Any) -> Any:
    """A :class:`TrackerConfig` field: its default and its :class:`Setting`."""
    return field(default=default, metadata={"setting": Setting(**kw)})


@dataclass(frozen=True)
class TrackerConfig:
    """Tracking-loop settings (all have the paper's or a measured default); checked on
    construction, so a TrackerConfig is always a usable one."""

    tau: float = setting(
        0.6,
        low=0.0,
        high=1.0,
        low_open=True,
        high_open=True,
        cli=True,
        metavar="T",
        help="memory-update threshold (default: the bundle's)",
    )
    min_update_interval: int = setting(
        1,
        kind=int,
        low=1,
        cli=True,
        metavar="N",
        help="at most one memory update every N frames (default: the bundle's)",
    )
    pcutoff: float | None = setting(
        None,
        low=0.0,
        high=1.0,
        optional=True,
        cli=True,
        metavar="P",
        help="write keypoints scoring below P as NaN (scores kept); default: the bundle's, "
        "e.g. the pcutoff recorded from its training labels (a DeepLabCut config.yaml)",
    )
    lost_threshold: float = setting(0.25, low=0.0, high=1.0)
    lost_search_scale: float = setting(1.25, low=1.0)
    size_smoothing: float = setting(0.5, low=0.0, high=1.0)  # weight of the new box size
    overlap_block_iou: float = setting(0.5, low=0.0, high=1.0)  # no update onto another target
    hold_on_overlap: bool = setting(True, kind=bool)  # of two overlapping, the jumper holds
    full_recompute: bool = setting(False, kind=bool)  # memory graph every frame (parity)
    snap_crops: bool = setting(True, kind=bool)  # region centre to pixels, side to a 1% grid
    claims: bool = setting(True, kind=bool)  # close contact: mask cells others hold
    reacquire: bool = setting(True, kind=bool)  # lost targets: whole-frame search
    search_budget: int = setting(8, kind=int, low=1)  # extra crops per frame, all lost targets
    search_stride: float = setting(0.6, low=0.0, high=1.0, low_open=True)  # in crop sides
    confirm_frames: int = setting(2, kind=int, low=1)  # confident frames before a take-back
    refuse_drift: bool = setting(True, kind=bool)  # a decoding past the midpoint to a holder
    min_size_ratio: float = setting(0.1, low=0.0, high=1.0, low_open=True)  # sides >= x search
    reuse: bool = setting(
        False,
        kind=bool,
        cli=True,
        help="a still target (nothing in its crop moved beyond the video's noise) reuses its "
        "last computed outputs instead of running the network: for animals that rest (off by "
        "default: the test costs time where they walk; docs/tracking.md)",
    )
    reuse_threshold: float = setting(
        8.0,
        low=0.0,
        high=1000.0,
        low_open=True,
        cli=True,
        metavar="K",
        help="still: no crop cell changed by more than K times the video's noise level",
    )
    reuse_max: int = setting(
        4,
        kind=int,
        low=1,
        high=1000,
        cli=True,
        metavar="N",
        help="recompute a still target at least every N+1 frames",
    )

    def __new__(cls, *args: Any, **kwargs: Any) -> TrackerConfig:
        _known(kwargs)  # a former setting (release.MOVED_SETTINGS): one line naming its place
        return super().__new__(cls)

    def __post_init__(self) -> None:
        for name, s in settings().items():
            object.__setattr__(self, name, s.check(name, getattr(self, name)))

    def replace(self, **overrides: Any) -> TrackerConfig:
        """This config with ``overrides`` (None values skipped; unknown names refused)."""
        given = _known(overrides)
        return dataclasses.replace(self, **given) if given else self

    def values(self) -> dict[str, Any]:
        """Every setting by name (the run record's ``tracker``)."""
        return {name: getattr(self, name) for name in settings()}

    @classmethod
    def from_spec(cls, spec: Any, **overrides: Any) -> TrackerConfig:
        """The bundle's settings, then ``overrides`` (None values are skipped).

        Example:
            >>> TrackerConfig.from_spec(bundle.spec, tau=0.5, full_recompute=True)
        """
        given = {k for k, v in overrides.items() if v is not None}
        return cls(**bundle_values(spec, given)).replace(**overrides)


def settings() -> dict[str, Setting]:
    """Every setting of :class:`TrackerConfig` by field name, in declaration order."""
    return {f.name: f.metadata["setting"] for f in dataclasses.fields(TrackerConfig)}


def _known(overrides: Mapping[str, Any]) -> dict[str, Any]:
    from .release import MOVED_SETTINGS

    known = settings()
    for k in overrides:
        if k in MOVED_SETTINGS:
            raise ParameterError(k, f"{{name}} is {MOVED_SETTINGS[k]}")
        if k not in known:
            raise ParameterError(
                k, f"unknown tracker setting {{name}} (settings: {', '.join(known)})"
            )
    return {k: v for k, v in overrides.items() if v is not None}


def check_block(block: Any, prefix: str = "model.json: tracker.") -> dict[str, Any]:
    """A bundle's ``tracker`` block, checked value by value; BundleError names the key
    (``prefix`` + its name)."""
    if not isinstance(block, Mapping):
        raise BundleError(f"{prefix.rstrip('.')} must be an object, got {block!r}")
    from .release import MOVED_SETTINGS

    known = settings()
    out = {}
    for k, v in block.items():
        s = known.get(k)
        if k in MOVED_SETTINGS:
            raise BundleError(f"{prefix}{k} is {MOVED_SETTINGS[k]}; delete it from the block")
        if s is None or not s.bundle:
            allowed = ", ".join(n for n, s in known.items() if s.bundle)
            raise BundleError(
                f"{prefix}{k} is not a tracker setting a bundle sets (settings: {allowed})"
            )
        try:
            out[k] = s.check(k, v)
        except ParameterError as e:
            raise BundleError(e.named(f"{prefix}{k}")) from None
    return out


def bundle_values(spec: Any, given: Collection[str] = ()) -> dict[str, Any]:
    """The settings a bundle sets: the old top-level keys, its recorded pcutoff (unless
    ``given`` overrides it: a bad recorded one is then no error), its block."""
    values: dict[str, Any] = {}
    for key in ("tau", "min_update_interval"):
        if getattr(spec, key, None) is not None:
            values[key] = getattr(spec, key)
    pcutoff = recorded_pcutoff(spec) if "pcutoff" not in given else None
    if pcutoff is not None:
        values["pcutoff"] = pcutoff
    values.update(
        check_block(
            getattr(spec, "tracker", None) or {}, f"model {spec.name!r}: model.json: tracker."
        )
    )
    return values


def recorded_pcutoff(spec: Any) -> float | None:
    """The pcutoff a bundle recorded from its training labels (a DLC ``config.yaml``), if any.

    Export writes it to ``provenance.pcutoff``; the training config it also records
    (``provenance.config.data.pcutoff``) is read when that is missing.

    Raises:
        BundleError: the recorded value is not a number between 0 and 1.
    """
    prov = spec.provenance or {}
    value = prov.get("pcutoff")
    if value is None:
        cfg = prov.get("config")
        data = cfg.get("data") if isinstance(cfg, Mapping) else None
        value = data.get("pcutoff") if isinstance(data, Mapping) else None
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise BundleError(
            f"model {spec.name!r}: recorded pcutoff {value!r} is not a number between 0 and 1"
        )
    return float(value)

"""A GenICam camera as the user names and sets it, with no Aravis: the ``genicam:`` source
syntax, :class:`CameraSettings` (options or a TOML file) and the pixel formats steptrack
converts to BGR. :mod:`steptrack.live.genicam` opens and reads the camera with them.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError

SCHEME = "genicam:"
TRIGGER_OFF = "off"
TRIGGER_SOFTWARE = "software"
# GenICam Bayer names give the first row's first two pixels; OpenCV's name the second row's
# second and third (tests/test_genicam.py checks each on a hand-built mosaic)
_CONVERSIONS = {"BayerRG8": "COLOR_BayerBG2BGR", "BayerBG8": "COLOR_BayerRG2BGR",
                "BayerGR8": "COLOR_BayerGB2BGR", "BayerGB8": "COLOR_BayerGR2BGR",
                "Mono8": "COLOR_GRAY2BGR", "RGB8": "COLOR_RGB2BGR", "BGR8": ""}  # fmt: skip
PIXEL_FORMATS = tuple(_CONVERSIONS)
_CHANNELS = {"RGB8": 3, "BGR8": 3}


def is_genicam(source: str) -> bool:
    """Whether ``source`` names a GenICam camera (``genicam:...``)."""
    return str(source).lower().startswith(SCHEME)


@dataclass(frozen=True)
class Selector:
    """Which camera a ``genicam:`` source names: a device id, a serial, or the only one."""

    device_id: str | None = None
    serial: str | None = None

    def describe(self) -> str:
        if self.serial is not None:
            return f"the GenICam camera with serial {self.serial}"
        return f"GenICam camera {self.device_id}" if self.device_id else "a GenICam camera"


def parse_source(source: str) -> Selector:
    """The :class:`Selector` of ``genicam:``, ``genicam:<id>`` or ``genicam:serial=<serial>``."""
    if not is_genicam(source):
        raise InputError(f"{source}: not a GenICam source (genicam:, genicam:ID or "
                         "genicam:serial=SERIAL)")  # fmt: skip
    rest = str(source)[len(SCHEME) :].strip()
    if rest.lower().startswith("serial="):
        serial = rest[len("serial=") :].strip()
        if not serial:
            raise InputError(f"{source}: genicam:serial= needs a serial number")
        return Selector(serial=serial)
    return Selector(device_id=rest or None)


@dataclass(frozen=True)
class CameraSettings:
    """What a GenICam camera is set to when it is opened (None: left as the camera has it).

    Attributes:
        frame_rate: frames per second (free-running; ``AcquisitionFrameRate``), and the
            rate software triggers are sent at.
        exposure_us: exposure time in microseconds (auto exposure turned off).
        gain: gain in the camera's units, usually dB (auto gain turned off).
        pixel_format: a GenICam name: Mono8, BayerRG8, BayerBG8, BayerGR8, BayerGB8, RGB8,
            BGR8 (frames reach the tracker as BGR).
        roi: x, y, width, height on the sensor.
        trigger: ``"off"`` (free-running), ``"software"`` (steptrack triggers each frame
            at ``frame_rate``) or a hardware line (``"Line0"``: the camera waits for it).
        trigger_activation: the line's edge, e.g. ``RisingEdge`` (None: the camera's).
        features: any other GenICam feature by name, set after the above (``{"Gamma": 1.0}``).
    """

    frame_rate: float | None = None
    exposure_us: float | None = None
    gain: float | None = None
    pixel_format: str | None = None
    roi: tuple[int, int, int, int] | None = None
    trigger: str = TRIGGER_OFF
    trigger_activation: str | None = None
    features: Mapping[str, bool | int | float | str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, v in (("frame_rate", self.frame_rate), ("exposure_us", self.exposure_us)):
            if v is not None and not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ConfigError(f"camera {name} must be a number > 0, got {v!r}")
        if self.gain is not None and not (isinstance(self.gain, int | float)
                                          and math.isfinite(self.gain)):  # fmt: skip
            raise ConfigError(f"camera gain must be a number, got {self.gain!r}")
        if self.pixel_format is not None:
            object.__setattr__(self, "pixel_format", _format_name(self.pixel_format))
        if self.roi is not None:
            roi = tuple(self.roi)
            if len(roi) != 4 or not all(isinstance(v, int) and v >= 0 for v in roi) \
                    or roi[2] < 1 or roi[3] < 1:  # fmt: skip
                raise ConfigError(f"camera roi must be x, y, width, height (whole numbers, "
                                  f"width and height >= 1), got {self.roi!r}")  # fmt: skip
            object.__setattr__(self, "roi", roi)
        trigger = str(self.trigger)
        if trigger.lower() in (TRIGGER_OFF, TRIGGER_SOFTWARE):
            trigger = trigger.lower()
        elif not trigger.strip():
            raise ConfigError("camera trigger must be off, software or a line name (Line0)")
        object.__setattr__(self, "trigger", trigger)
        if trigger == TRIGGER_SOFTWARE and self.frame_rate is None:
            raise ConfigError("camera trigger software needs a frame_rate (the rate "
                              "steptrack triggers at)")  # fmt: skip
        object.__setattr__(self, "features", dict(self.features))
        for k, value in self.features.items():
            if not isinstance(value, bool | int | float | str):
                raise ConfigError(f"camera feature {k}: a bool, number or string, got {value!r}")

    def replace(self, **changes: Any) -> CameraSettings:
        """These settings with ``changes`` over them (None values ignored)."""
        given = {k: v for k, v in changes.items() if v is not None}
        return CameraSettings(**{**{f.name: getattr(self, f.name) for f in fields(self)},
                                 **given})  # fmt: skip

    @property
    def given(self) -> bool:
        """Whether anything is set beyond the defaults."""
        return self != CameraSettings()


def _format_name(name: str) -> str:
    for known in PIXEL_FORMATS:
        if known.lower() == str(name).lower():
            return known
    raise ConfigError(f"camera pixel_format {name!r}: steptrack reads "
                      f"{', '.join(PIXEL_FORMATS)}")  # fmt: skip


def load_settings(path: str | Path) -> CameraSettings:
    """:class:`CameraSettings` from a TOML file (keys as its attributes; ``[features]``)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the camera settings ({e.strerror or e})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: not a TOML file ({e})") from None
    known = {f.name for f in fields(CameraSettings)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{p}: unknown camera setting(s) {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(known))})")  # fmt: skip
    if "roi" in data and isinstance(data["roi"], list):
        data["roi"] = tuple(data["roi"])
    if "features" in data and not isinstance(data["features"], dict):
        raise ConfigError(f"{p}: features must be a table ([features] Name = value)")
    try:
        return CameraSettings(**data)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None


def to_bgr(data: bytes, width: int, height: int, pixel_format: str) -> np.ndarray:
    """A BGR image of one buffer's pixels (Mono8, Bayer 8-bit, RGB8 or BGR8)."""
    import cv2

    channels = _CHANNELS.get(pixel_format, 1)
    need = width * height * channels
    if len(data) < need:
        raise ValueError(f"{pixel_format} {width}x{height}: {len(data)} bytes, {need} needed")
    img = np.frombuffer(data, np.uint8, need).reshape(height, width, channels)
    code = _CONVERSIONS[pixel_format]
    if not code:
        return img.copy()
    return cv2.cvtColor(img if channels == 3 else img[:, :, 0], getattr(cv2, code))

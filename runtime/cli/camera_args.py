"""The GenICam camera options of ``steptrack live`` (``--camera-config`` and its overrides)."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import ConfigError, InputError

# option -> CameraSettings attribute
_OPTIONS = {"--frame-rate": "frame_rate", "--exposure": "exposure_us", "--gain": "gain",
            "--pixel-format": "pixel_format", "--roi": "roi", "--trigger": "trigger",
            "--trigger-activation": "trigger_activation"}  # fmt: skip


def add_camera_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options that set a ``genicam:`` source's camera (docs/cameras.md)."""
    g = parser.add_argument_group("GenICam camera (genicam: sources; over --camera-config)")
    g.add_argument("--camera-config", metavar="FILE", help="camera settings (TOML)")
    g.add_argument("--frame-rate", type=float, metavar="FPS", help="AcquisitionFrameRate")
    g.add_argument("--exposure", type=float, metavar="US", help="ExposureTime (microseconds)")
    g.add_argument("--gain", type=float, metavar="G", help="Gain (the camera's units, often dB)")
    g.add_argument("--pixel-format", metavar="NAME", help="Mono8, BayerRG8 ... (read as BGR)")
    g.add_argument("--roi", metavar="X,Y,W,H", help="region of the sensor read")
    g.add_argument("--trigger", metavar="MODE",
                   help="off (free-running), software (at --frame-rate) or a line (Line0)")  # fmt: skip
    g.add_argument("--trigger-activation", metavar="EDGE", help="e.g. RisingEdge (a line)")


def _roi(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--roi {text}: expected X,Y,W,H (whole numbers)") from None


def camera_opener(args: argparse.Namespace, source: str) -> Any:
    """A :class:`~steptrack.live.genicam.GenicamOpener` of the options for a ``genicam:``
    source, None for another source (InputError if camera options were given for it)."""
    from ..live.camera_settings import CameraSettings, is_genicam, load_settings
    from ..live.genicam import GenicamOpener

    given = {opt: getattr(args, opt[2:].replace("-", "_"), None) for opt in _OPTIONS}
    given = {k: v for k, v in given.items() if v is not None}
    if args.camera_config is not None:
        given["--camera-config"] = args.camera_config
    if not is_genicam(source):
        if given:
            raise InputError(f"{', '.join(given)}: for genicam: sources only, not {source}")
        return None
    settings = load_settings(args.camera_config) if args.camera_config else CameraSettings()
    over: dict[str, Any] = {_OPTIONS[k]: v for k, v in given.items() if k in _OPTIONS}
    if "roi" in over:
        over["roi"] = _roi(over["roi"])
    try:
        return GenicamOpener(settings.replace(**over))
    except ConfigError as e:
        raise ConfigError(f"camera options: {e}") from None

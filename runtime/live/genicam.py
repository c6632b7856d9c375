"""GenICam cameras (GigE Vision, USB3 Vision) through Aravis, as a live source.

A source ``genicam:`` is the one camera found, ``genicam:<id>`` the camera Aravis knows by
that device id, physical id or address (``genicam:Basler-21987654``,
``genicam:192.168.1.20``) and ``genicam:serial=<serial>`` the camera with that serial
number. :class:`GenicamOpener` opens one with :class:`CameraSettings` (frame rate, exposure,
gain, pixel format, ROI, trigger, any other feature) as a :class:`GenicamCapture`: the
``read()`` / ``get()`` / ``release()`` of a ``cv2.VideoCapture`` that
:class:`~steptrack.live.capture.Capture` reads, frames as BGR, the camera's own timestamp as
the position and, in :attr:`GenicamCapture.lost`, how many frame ids the camera or the
network lost before the frame just read (they become ``dropped`` rows).

Aravis is reached through PyGObject (``pip install 'steptrack[genicam]'`` and Debian's
``gir1.2-aravis-0.8``), imported only when a GenICam camera is used.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, MissingDependencyError
from .camera_settings import (
    PIXEL_FORMATS,
    SCHEME,
    TRIGGER_OFF,
    TRIGGER_SOFTWARE,
    CameraSettings,
    Selector,
    parse_source,
    to_bgr,
)

log = logging.getLogger(__name__)

GEV_CCP = 0x0A00  # GigE Vision's control channel privilege register (0: no controller)
BLOCK_ID_MAX = 0xFFFF  # GigE Vision 1.x frame ids are 16 bits and go 65535 -> 1
N_BUFFERS = 8  # frames the stream may hold before they are read
POLL_S = 0.2  # one read waits this long at most (the reader checks its stop event between)


def aravis() -> Any:
    """The Aravis module through PyGObject (MissingDependencyError naming the extra)."""
    try:
        import gi
    except ImportError:
        raise MissingDependencyError("pygobject", "genicam", "a GenICam camera") from None
    try:
        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ImportError, ValueError):
        raise InputError("a GenICam camera needs Aravis 0.8's introspection data: apt-get "
                         "install gir1.2-aravis-0.8 (docs/cameras.md)") from None  # fmt: skip
    return Aravis


@dataclass(frozen=True)
class DeviceInfo:
    """One GenICam device Aravis found."""

    device_id: str
    vendor: str
    model: str
    serial: str
    address: str
    protocol: str

    @property
    def source(self) -> str:
        """The ``steptrack live`` source that opens it."""
        return f"{SCHEME}{self.device_id}"


def list_devices() -> list[DeviceInfo]:
    """The GenICam devices on every interface Aravis has (a discovery: about a second)."""
    arv = aravis()
    arv.update_device_list()
    return [DeviceInfo(arv.get_device_id(i) or "", arv.get_device_vendor(i) or "",
                       arv.get_device_model(i) or "", arv.get_device_serial_nbr(i) or "",
                       arv.get_device_address(i) or "", arv.get_device_protocol(i) or "")
            for i in range(arv.get_n_devices())]  # fmt: skip


def _device_id(selector: Selector) -> str | None:
    """The Aravis id to open for ``selector``; None when no such camera answers now."""
    if selector.device_id is not None:
        return selector.device_id
    devices = list_devices()
    if selector.serial is not None:
        found = [d for d in devices if d.serial == selector.serial]
        return found[0].device_id if found else None
    if len(devices) > 1:
        raise InputError("genicam: several GenICam cameras found; name one: "
                         + ", ".join(d.source for d in devices))  # fmt: skip
    return devices[0].device_id if devices else None


def lost_between(previous: int, frame_id: int) -> int:
    """Frame ids missing between two frames' ids (16-bit GigE Vision ids wrap to 1)."""
    if frame_id > previous:
        return frame_id - previous - 1
    if 0 < frame_id and previous <= BLOCK_ID_MAX:
        return (BLOCK_ID_MAX - previous) + (frame_id - 1)
    return 0  # the camera's counter was reset


def _bounded(name: str, value: float, bounds: Any, unit: str = "") -> None:
    lo, hi = float(bounds.min), float(bounds.max)
    if not lo <= value <= hi:
        raise InputError(f"genicam: {name} {value:g}{unit} is outside the camera's range "
                         f"{lo:g}..{hi:g}{unit}")  # fmt: skip


def _call(feature: str, value: object, fn: Any, *args: Any) -> Any:
    """``fn(*args)``; an Aravis error becomes one line naming the feature."""
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - GLib.Error and friends, one line
        msg = getattr(e, "message", None) or str(e)
        raise InputError(f"genicam: cannot set {feature} to {value}: {msg}") from None


def apply_settings(camera: Any, s: CameraSettings) -> None:
    """Set ``s`` on an opened camera, checking each value against what it offers."""
    arv = aravis()
    if s.pixel_format is not None:
        offered = list(camera.dup_available_pixel_formats_as_strings() or [])
        if s.pixel_format not in offered:
            raise InputError(f"genicam: PixelFormat {s.pixel_format} is not offered by this "
                             f"camera ({', '.join(offered)})")  # fmt: skip
        _call("PixelFormat", s.pixel_format, camera.set_pixel_format_from_string, s.pixel_format)
    if s.roi is not None:
        x, y, w, h = s.roi
        width, height = camera.get_sensor_size()
        if x + w > width or y + h > height:
            raise InputError(f"genicam: ROI {x},{y},{w},{h} does not fit the sensor's "
                             f"{width}x{height}")  # fmt: skip
        _call("ROI (OffsetX, OffsetY, Width, Height)", s.roi, camera.set_region, x, y, w, h)
        got = tuple(camera.get_region())
        if got != (x, y, w, h):
            raise InputError(f"genicam: ROI {x},{y},{w},{h} is not possible on this camera "
                             f"(it took {','.join(map(str, got))}: see its increments)")  # fmt: skip
    if s.frame_rate is not None:
        _bounded("AcquisitionFrameRate", s.frame_rate, camera.get_frame_rate_bounds(), " fps")
        _call("AcquisitionFrameRate", s.frame_rate, camera.set_frame_rate, float(s.frame_rate))
    if s.exposure_us is not None:
        if camera.is_exposure_auto_available():
            _call("ExposureAuto", "Off", camera.set_exposure_time_auto, arv.Auto.OFF)
        _bounded("ExposureTime", s.exposure_us, camera.get_exposure_time_bounds(), " us")
        _call("ExposureTime", s.exposure_us, camera.set_exposure_time, float(s.exposure_us))
    if s.gain is not None:
        if camera.is_gain_auto_available():
            _call("GainAuto", "Off", camera.set_gain_auto, arv.Auto.OFF)
        _bounded("Gain", s.gain, camera.get_gain_bounds())
        _call("Gain", s.gain, camera.set_gain, float(s.gain))
    if s.trigger == TRIGGER_OFF:
        _call("TriggerMode", "Off", camera.clear_triggers)
    else:
        source = "Software" if s.trigger == TRIGGER_SOFTWARE else s.trigger
        offered = list(camera.dup_available_trigger_sources() or [])
        if source not in offered:
            raise InputError(f"genicam: TriggerSource {source} is not offered by this camera "
                             f"({', '.join(offered) or 'none'})")  # fmt: skip
        _call("TriggerSource", source, camera.set_trigger, source)
        if s.trigger_activation is not None:
            _call("TriggerActivation", s.trigger_activation, camera.set_string,
                  "TriggerActivation", s.trigger_activation)  # fmt: skip
    for name, value in s.features.items():
        setter = (camera.set_boolean if isinstance(value, bool) else
                  camera.set_integer if isinstance(value, int) else
                  camera.set_float if isinstance(value, float) else camera.set_string)  # fmt: skip
        _call(name, value, setter, name, value)


class GenicamCapture:
    """An opened, acquiring camera read like a ``cv2.VideoCapture`` (module doc).

    ``read()`` gives ``(True, frame)``, ``(True, None)`` when no frame came within
    :data:`POLL_S` but the camera is there (a triggered camera waiting for its trigger), or
    ``(False, None)`` when it is gone: it stopped answering, or a free-running one has
    sent nothing for ``timeout_s`` while answering.
    """

    def __init__(self, camera: Any, settings: CameraSettings, timeout_s: float,
                 name: str) -> None:  # fmt: skip
        self.camera, self.settings, self.timeout_s, self.name = camera, settings, timeout_s, name
        self.device = camera.get_device()
        self.gv = bool(camera.is_gv_device())
        self.pixel_format = camera.get_pixel_format_as_string()
        if self.pixel_format not in PIXEL_FORMATS:
            raise InputError(f"genicam: PixelFormat {self.pixel_format} of {name} is not read "
                             f"by steptrack; set pixel_format to one of "
                             f"{', '.join(PIXEL_FORMATS)}")  # fmt: skip
        self.free_running = settings.trigger == TRIGGER_OFF
        # the rate frames come at: the camera's, the software triggers', or a line's (unknown)
        self.fps = (float(camera.get_frame_rate()) if self.free_running
                    else float(settings.frame_rate or 0.0))  # fmt: skip
        self.stream = camera.create_stream(None, None)
        payload = camera.get_payload()
        arv = aravis()
        for _ in range(N_BUFFERS):
            self.stream.push_buffer(arv.Buffer.new_allocate(payload))
        self.description = describe(camera)  # what it is set to, read back (status, live.json)
        self.lost = 0  # frame ids missing before the frame read last
        self.incomplete = 0  # frames that came with packets missing (their ids are lost)
        self.pts_ms = math.nan
        self._last_id: int | None = None
        self._last_ts = 0
        self._last_frame = self._last_ping = time.monotonic()
        self._next_trigger = time.monotonic()
        self._dead = False
        camera.start_acquisition()

    def isOpened(self) -> bool:  # noqa: N802 - cv2.VideoCapture's name
        return not self._dead

    def get(self, prop: int) -> float:
        """``CAP_PROP_FPS`` (the camera's rate; 0 when triggered by a line) and
        ``CAP_PROP_POS_MSEC`` (the camera's timestamp of the frame read last)."""
        import cv2

        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.pts_ms
        return 0.0

    def _alive(self) -> bool:
        """Whether the camera answers a register read (a few seconds when it is gone) and,
        a GigE Vision one, still has us as its controller (a restarted camera has none)."""
        self._last_ping = time.monotonic()
        try:
            if self.gv:
                return bool(self.device.read_register(GEV_CCP) & 0x3)
            self.device.read_register(0)
        except Exception:  # noqa: BLE001 - any failure: gone
            return False
        return True

    def _trigger(self) -> None:
        now = time.monotonic()
        if now < self._next_trigger:
            time.sleep(self._next_trigger - now)
        self._next_trigger = max(now, self._next_trigger) + 1.0 / float(self.settings.frame_rate
                                                                        or 1.0)  # fmt: skip
        self.camera.software_trigger()

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self._dead:
            return False, None
        arv = aravis()
        try:
            if self.settings.trigger == TRIGGER_SOFTWARE:
                self._trigger()
            deadline = time.monotonic() + POLL_S
            while True:
                left = deadline - time.monotonic()
                buf = self.stream.timeout_pop_buffer(max(1, int(left * 1e6))) if left > 0 else None
                if buf is None:
                    return self._silence()
                if buf.get_status() == arv.BufferStatus.SUCCESS:
                    break
                self.incomplete += 1  # missing packets, a timeout...: its id will be a gap
                self.stream.push_buffer(buf)
        except Exception as e:  # noqa: BLE001 - a GLib.Error: the camera is gone
            log.warning("%s: %s", self.name, getattr(e, "message", None) or e)
            self._dead = True
            return False, None
        try:
            frame = to_bgr(buf.get_data(), buf.get_image_width(), buf.get_image_height(),
                           self.pixel_format)  # fmt: skip
            frame_id, ts = int(buf.get_frame_id()), int(buf.get_timestamp())
        finally:
            self.stream.push_buffer(buf)
        self.lost = 0 if self._last_id is None else lost_between(self._last_id, frame_id)
        if self.lost and self.fps > 0 and self._last_ts and ts > self._last_ts:
            expected = (ts - self._last_ts) * 1e-9 * self.fps
            if self.lost > 2 * expected + 2:  # not a wrap: the counter was reset
                self.lost = 0
        self._last_id, self._last_ts = frame_id, ts
        self.pts_ms = ts / 1e6 if ts else math.nan
        self._last_frame = time.monotonic()
        return True, frame

    def _silence(self) -> tuple[bool, None]:
        """No frame within a poll: gone, or waiting (module doc of :class:`GenicamCapture`)."""
        now = time.monotonic()
        quiet = now - self._last_frame
        period = 1.0 / self.fps if self.fps > 0 else 0.0
        if quiet < max(1.0, 10 * period) or now - self._last_ping < 1.0:
            return True, None
        if not self._alive():
            log.warning("%s: the camera does not answer", self.name)
            self._dead = True
            return False, None
        if self.free_running and quiet > max(self.timeout_s, 10 * period):
            log.warning("%s: no frame for %.1f s", self.name, quiet)
            self._dead = True
            return False, None
        return True, None

    def release(self) -> None:
        """Stop acquiring and let the camera go. A camera that is gone costs Aravis a few
        seconds of unanswered writes here; that is waited for, as reopening the camera
        before this connection is closed would have it close the new one's control."""
        camera, self.camera, self.stream, self.device = self.camera, None, None, None
        if camera is None:
            return
        try:
            if not self._dead:
                camera.stop_acquisition()
        except Exception:  # noqa: BLE001 - going anyway
            pass
        self._dead = True
        del camera  # the last reference: Aravis gives up control of the camera now


def describe(camera: Any) -> str:
    """One line of what an opened camera is set to (read back from it)."""
    x, y, w, h = camera.get_region()
    parts = [f"{camera.get_vendor_name()} {camera.get_model_name()}",
             f"serial {camera.get_device_serial_number()}",
             f"{camera.get_pixel_format_as_string()} {w}x{h}+{x}+{y}",
             f"{camera.get_frame_rate():g} fps", f"exposure {camera.get_exposure_time():g} us",
             f"gain {camera.get_gain():g}"]  # fmt: skip
    return ", ".join(parts)


class GenicamOpener:
    """An :data:`~steptrack.live.sources.Opener` of ``genicam:`` sources with these settings:
    None when the camera does not answer now (the capture tries again), InputError for a
    value the camera refuses (not worth waiting for)."""

    def __init__(self, settings: CameraSettings | None = None) -> None:
        self.settings = settings or CameraSettings()
        self.opened = False  # once it has, a failure to set the camera is its state, not a value

    def __call__(self, source: str, timeout_s: float) -> GenicamCapture | None:
        arv = aravis()
        selector = parse_source(source)
        device_id = _device_id(selector)
        if device_id is None:
            return None
        try:
            camera = arv.Camera.new(device_id)
        except Exception as e:  # noqa: BLE001 - a GLib.Error: not there (now)
            log.debug("%s: %s", source, getattr(e, "message", None) or e)
            return None
        try:
            apply_settings(camera, self.settings)
            cap = GenicamCapture(camera, self.settings, timeout_s, source)
            log.info("%s: %s", source, cap.description)
        except Exception as e:
            if isinstance(e, InputError) and not self.opened:
                raise
            log.warning("%s: %s", source, getattr(e, "message", None) or e)
            return None
        self.opened = True
        return cap


def open_genicam(source: str, timeout_s: float) -> GenicamCapture | None:
    """Open a ``genicam:`` source as the camera has it set (no settings)."""
    return GenicamOpener()(source, timeout_s)

"""Closed loop: a Processor hook and a UDP JSON publisher, both sinks of a live run.

A *processor* is any object with ``process(result, frame)`` and ``close()`` (the hook of
DeepLabCut-Live): it sees every tracked frame, in order, right after its pose, with the
source's frame number in ``result.frame_index``. ``--processor module:Class`` (or
``path/to/file.py:Class``, or the name of a ``steptrack.processors`` entry point) builds one
with no arguments. :class:`UdpPublisher` sends one JSON datagram per frame (stdlib only):
``{"frame", "capture_utc", "capture_mono", "pts", "dropped", "gap", "pose_ms",
"publish_ms", "targets": [{"id", "box": [x1, y1, x2, y2], "box_score", "keypoints":
[[x, y, score], ...], "state": "tracked" | "lost" | "reacquired", "reused"}]}``
(``reused``: true where the change test gave the target its last computed frame's outputs);
``publish_ms`` is the capture -> send time of that datagram.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import logging
import math
import socket
import time
from pathlib import Path
from typing import Any, Protocol, runtime_checkable
from urllib.parse import urlsplit

import numpy as np

from ..errors import InputError, ProcessorError
from ..results import FrameResult, TargetResult
from .timing import FrameClock, with_index

log = logging.getLogger(__name__)

ENTRY_POINTS = "steptrack.processors"
MAX_DATAGRAM = 65507


@runtime_checkable
class Processor(Protocol):
    """A closed-loop hook: called on every tracked frame, in order."""

    def process(self, result: FrameResult, frame: np.ndarray) -> Any: ...

    def close(self) -> Any: ...


def load_processor(spec: str) -> Processor:
    """Build the processor named ``module:Class``, ``file.py:Class`` or an entry point.

    Raises:
        InputError: it cannot be found, built, or lacks ``process`` / ``close``.
    """
    module, _, name = spec.rpartition(":")
    try:
        if not module:
            from importlib.metadata import entry_points

            found = [e for e in entry_points(group=ENTRY_POINTS) if e.name == spec]
            if not found:
                raise InputError(f"--processor {spec}: not module:Class, and no "
                                 f"'{ENTRY_POINTS}' entry point has that name")  # fmt: skip
            cls = found[0].load()
        elif module.endswith(".py"):
            loc = importlib.util.spec_from_file_location(Path(module).stem, module)
            if loc is None or loc.loader is None or not Path(module).is_file():
                raise InputError(f"--processor {spec}: no such file {module}")
            mod = importlib.util.module_from_spec(loc)
            loc.loader.exec_module(mod)
            cls = getattr(mod, name)
        else:
            cls = getattr(importlib.import_module(module), name)
        proc = cls()
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's code: any failure is reported in one line
        raise InputError(f"--processor {spec}: {type(e).__name__}: {e}") from None
    if not isinstance(proc, Processor):
        raise InputError(f"--processor {spec}: the object has no process(result, frame) and "
                         "close() methods")  # fmt: skip
    return proc


class ProcessorSink:
    """Hands every tracked frame to a :class:`Processor`; closes it at the end.

    An exception in the processor's ``process()`` or ``close()`` becomes a one-line
    :class:`~steptrack.errors.ProcessorError` naming the processor (``name``).
    """

    def __init__(self, processor: Processor, name: str | None = None) -> None:
        self.processor = processor
        self.name = name or type(processor).__name__
        self.closed = False

    def _failed(self, what: str, e: Exception) -> ProcessorError:
        text = str(e).strip().splitlines()
        why = f"{type(e).__name__}: {text[0]}" if text else type(e).__name__
        return ProcessorError(f"--processor {self.name}: {what} raised {why}")

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        res = with_index(result, frame_index)
        if res is not None and frame is not None:
            try:
                self.processor.process(res, frame)
            except Exception as e:  # noqa: BLE001 - the user's code: one line, the run ends
                raise self._failed(f"process() on frame {frame_index}", e) from None

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.processor.close()
        except Exception as e:  # noqa: BLE001 - the user's code
            raise self._failed("close()", e) from None

    def abort(self) -> None:
        try:
            self.close()
        except ProcessorError as e:  # the run's own failure is the one to report
            log.warning("%s", e)


def parse_udp(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); InputError naming the problem."""
    u = urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "udp" or not u.hostname or port is None or not 0 < port < 65536:
        raise InputError(f"--publish {url}: expected udp://HOST:PORT")
    return u.hostname, port


def resolve_udp(url: str) -> tuple[int, tuple[Any, ...]]:
    """``udp://HOST:PORT`` -> (address family, socket address); IPv6 literals as
    ``udp://[::1]:PORT``. InputError (one line) for a host that does not resolve."""
    host, port = parse_udp(url)
    try:
        found = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        why = e.strerror if isinstance(e, socket.gaierror) and e.strerror else str(e)
        raise InputError(f"--publish {url}: cannot resolve {host} ({why})") from None
    if not found:  # pragma: no cover - getaddrinfo raises instead
        raise InputError(f"--publish {url}: cannot resolve {host}")
    family, _, _, _, address = found[0]
    return family, address


def state_of(t: TargetResult) -> str:
    """``tracked``, ``lost`` or ``reacquired`` (on the frame it came back)."""
    return "reacquired" if t.reacquired else "lost" if t.lost else "tracked"


def _num(v: float) -> float | None:
    return round(float(v), 3) if math.isfinite(v) else None


def message(clock: FrameClock, frame_index: int, result: FrameResult | None) -> dict[str, Any]:
    """The datagram of one frame (module doc), ``publish_ms`` still unset."""
    st = clock.stamp
    targets = [] if result is None else [
        {"id": t.target_id, "box": [_num(v) for v in t.box_xyxy], "box_score": _num(t.box_score),
         "keypoints": [[_num(v) for v in kp] for kp in np.asarray(t.keypoints)],
         "state": state_of(t), "reused": bool(getattr(t, "reused", False))}
        for t in result.targets
    ]  # fmt: skip
    return {"frame": frame_index, "capture_utc": round(st.utc, 6), "capture_mono": round(st.mono, 6),
            "pts": _num(st.pts), "dropped": st.dropped, "gap": st.gap,
            "pose_ms": _num(clock.pose_ms), "publish_ms": None, "targets": targets}  # fmt: skip


class UdpPublisher:
    """One JSON datagram per frame to ``udp://HOST:PORT`` (module doc)."""

    def __init__(self, url: str, clock: FrameClock) -> None:
        self.url = url
        family, self.address = resolve_udp(url)
        self.clock = clock
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        if family == socket.AF_INET:  # 255.255.255.255 and subnet broadcasts need it
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.sent = self.failed = 0

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        msg = message(self.clock, frame_index, result)
        msg["publish_ms"] = round((time.monotonic() - self.clock.stamp.mono) * 1000.0, 3)
        data = json.dumps(msg, separators=(",", ":")).encode()
        if len(data) > MAX_DATAGRAM:
            self.failed += 1
            if self.failed == 1:
                log.warning("frame %d: message of %d bytes is too large for one datagram; "
                            "not sent", frame_index, len(data))  # fmt: skip
            return
        try:
            self.sock.sendto(data, self.address)
        except OSError as e:  # the run goes on; the first failure is said, all are counted
            self.failed += 1
            if self.failed == 1:
                log.warning("--publish %s: frame %d not sent (%s); further failures are "
                            "counted, not shown", self.url, frame_index,
                            e.strerror or e)  # fmt: skip
            return
        self.sent += 1
        self.clock.published()

    def close(self) -> None:
        self.sock.close()
        if self.failed:
            log.warning("--publish %s: %d of %d datagram(s) not sent", self.url, self.failed,
                        self.failed + self.sent)  # fmt: skip

    def abort(self) -> None:
        self.sock.close()

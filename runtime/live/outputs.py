"""Where a trigger's firing goes: a serial port, a ZeroMQ PUB socket, a Lab Streaming Layer outlet.

Each output is one ``[outputs.NAME]`` table of the rules file (:mod:`steptrack.live.rules`)
and sends synchronously in the tracking thread (a few microseconds to a millisecond: no
queue to add latency); a failed send raises, and the trigger sink counts it.

- ``serial = "/dev/ttyACM0"`` (``baud`` 115200, ``write_timeout_s`` 0.05): the rule's
  payload bytes, written and drained (``tcdrain``) to the port. Needs ``steptrack[serial]``
  (pyserial).
- ``zmq = "tcp://127.0.0.1:5556"`` (``connect`` false: bind; ``topic`` "steptrack";
  ``wait_s`` 0): a two-part message, the topic then JSON ``{"rule", "frame",
  "capture_utc", "capture_mono", "targets", "payload"}`` (payload as text). With
  ``wait_s`` (a bound socket), start-up waits that long for a first subscriber (a PUB
  socket drops what it sends before one has joined). Needs ``steptrack[zmq]`` (pyzmq).
- ``lsl = "steptrack"`` (the stream name; ``stream_type`` "Markers", ``source_id``
  "steptrack-NAME", ``wait_s`` 0): an irregular-rate string marker stream, one sample
  per firing (the payload as text), stamped with the frame's capture time on LSL's clock.
  Needs ``steptrack[lsl]`` (pylsl, which ships liblsl in its wheel). liblsl logs INFO
  lines to stderr by default; unless the station has an ``lsl_api.cfg`` of its own
  (:data:`LSL_CONFIGS`), which then decides, it is told to log warnings and errors only.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ..errors import InputError, MissingDependencyError
from .rules import OutputSpec, Rules

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Firing:
    """One rule that fired on one frame: what every output is handed."""

    rule: str
    frame: int
    capture_utc: float
    capture_mono: float
    targets: tuple[str, ...]
    payload: bytes
    age_s: float = 0.0  # capture -> now, when the firing was made (LSL's timestamp)

    def text(self) -> str:
        """The payload as text (bytes that are not UTF-8 replaced)."""
        return self.payload.decode("utf-8", "replace")

    def json(self) -> bytes:
        """The JSON of the ZeroMQ message (module doc)."""
        return json.dumps({"rule": self.rule, "frame": self.frame,
                           "capture_utc": round(self.capture_utc, 6),
                           "capture_mono": round(self.capture_mono, 6),
                           "targets": list(self.targets), "payload": self.text()},
                          separators=(",", ":")).encode()  # fmt: skip


class Output(Protocol):
    """An opened output: ``send`` raises on failure (counted by the trigger sink)."""

    def send(self, firing: Firing) -> None: ...

    def close(self) -> None: ...


def _where(spec: OutputSpec) -> str:
    return f"--triggers outputs.{spec.name}"


class SerialOutput:
    """The payload bytes on a serial port (module doc)."""

    def __init__(self, spec: OutputSpec) -> None:
        try:
            import serial
        except ImportError:
            raise MissingDependencyError("pyserial", "serial", f"{_where(spec)} (serial)") from None
        s = spec.settings
        try:
            self.port = serial.Serial(spec.address, int(s.get("baud", 115200)), timeout=0,
                                      write_timeout=float(s.get("write_timeout_s", 0.05)))  # fmt: skip
        except (serial.SerialException, ValueError, OSError) as e:
            raise InputError(f"{_where(spec)}: cannot open serial port {spec.address} "
                             f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None  # fmt: skip

    def send(self, firing: Firing) -> None:
        """Write the payload and wait until it has left (raises on a write timeout)."""
        self.port.write(firing.payload)
        self.port.flush()

    def close(self) -> None:
        self.port.close()


class ZmqOutput:
    """A ZeroMQ PUB socket (an XPUB, so start-up can wait for a subscriber; module doc)."""

    def __init__(self, spec: OutputSpec) -> None:
        try:
            import zmq
        except ImportError:
            raise MissingDependencyError("pyzmq", "zmq", f"{_where(spec)} (ZeroMQ)") from None
        s = spec.settings
        self.topic = str(s.get("topic", "steptrack")).encode()
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.XPUB)
        self.sock.setsockopt(zmq.LINGER, 1000)  # what is queued at close still leaves
        try:
            if s.get("connect", False):
                self.sock.connect(spec.address)
            else:
                self.sock.bind(spec.address)
        except zmq.ZMQError as e:
            self.close()
            raise InputError(f"{_where(spec)}: cannot {'connect to' if s.get('connect') else 'bind'} "
                             f"{spec.address} ({e})") from None  # fmt: skip
        wait = float(s.get("wait_s", 0.0))
        if wait > 0 and not self.sock.poll(int(wait * 1000), zmq.POLLIN):
            log.warning("%s: no subscriber within %g s; publishing anyway", _where(spec), wait)

    def send(self, firing: Firing) -> None:
        """One message, topic then JSON (never blocks: a PUB socket drops at its limit)."""
        import zmq

        self.sock.send_multipart([self.topic, firing.json()], flags=zmq.NOBLOCK)

    def close(self) -> None:
        self.sock.close()
        self.ctx.term()


#: where liblsl looks for its configuration (after $LSLAPICFG): a station's own file wins
LSL_CONFIGS = ("lsl_api.cfg", "~/lsl_api/lsl_api.cfg", "/etc/lsl_api/lsl_api.cfg")
LSL_QUIET = "[log]\nlevel = -1\n"  # liblsl's levels: -2 errors, -1 warnings, 0 info


def lsl_config_file() -> Path | None:
    """The configuration file liblsl will read ($LSLAPICFG, then :data:`LSL_CONFIGS`), if any."""
    named = os.environ.get("LSLAPICFG")
    paths = [Path(named)] if named else []
    paths += [Path(p).expanduser().absolute() for p in LSL_CONFIGS]
    return next((p for p in paths if p.is_file()), None)


def quiet_liblsl(pylsl: Any) -> bool:
    """Ask liblsl for warnings and errors only, where no configuration file of the station's
    says otherwise; True if asked. It takes effect only before liblsl's first use."""
    if lsl_config_file() is not None or not hasattr(pylsl, "set_config_content"):
        return False
    pylsl.set_config_content(LSL_QUIET)
    return True


class LslOutput:
    """A Lab Streaming Layer string marker outlet (module doc)."""

    def __init__(self, spec: OutputSpec) -> None:
        try:
            import pylsl
        except ImportError:
            raise MissingDependencyError("pylsl", "lsl", f"{_where(spec)} (LSL)") from None
        except RuntimeError as e:  # the wheel's liblsl does not load on this machine
            raise InputError(f"{_where(spec)}: pylsl cannot load liblsl ({e})") from None
        quiet_liblsl(pylsl)
        s = spec.settings
        self.clock = pylsl.local_clock
        info = pylsl.StreamInfo(spec.address, str(s.get("stream_type", "Markers")), 1,
                                pylsl.IRREGULAR_RATE, "string",
                                str(s.get("source_id", f"steptrack-{spec.name}")))  # fmt: skip
        self.outlet = pylsl.StreamOutlet(info)
        wait = float(s.get("wait_s", 0.0))
        if wait > 0 and not self.outlet.wait_for_consumers(wait):
            log.warning("%s: no LSL inlet within %g s; streaming anyway", _where(spec), wait)

    def send(self, firing: Firing) -> None:
        """One sample, stamped with the capture time on LSL's clock."""
        self.outlet.push_sample([firing.text()], self.clock() - firing.age_s)

    def close(self) -> None:
        del self.outlet


KINDS: Mapping[str, Any] = {"serial": SerialOutput, "zmq": ZmqOutput, "lsl": LslOutput}


def check_outputs(rules: Rules) -> None:
    """Each output's package imports (a missing extra is one line, before anything starts)."""
    need = {"serial": ("serial", "pyserial"), "zmq": ("zmq", "pyzmq"), "lsl": ("pylsl", "pylsl")}
    for spec in rules.outputs:
        module, package = need[spec.kind]
        try:
            __import__(module)
        except ImportError:
            raise MissingDependencyError(
                package, spec.kind, f"{_where(spec)} ({spec.kind})"
            ) from None
        except RuntimeError as e:
            raise InputError(f"{_where(spec)}: {package} does not load ({e})") from None


def open_outputs(rules: Rules) -> dict[str, Output]:
    """Open every output of the rules file; on a failure the ones opened are closed.

    Raises:
        MissingDependencyError: an output's package is not installed (names the extra).
        InputError: a port that does not open, an address that does not bind.
    """
    opened: dict[str, Output] = {}
    try:
        for spec in rules.outputs:
            opened[spec.name] = KINDS[spec.kind](spec)
    except BaseException:
        for out in opened.values():
            out.close()
        raise
    return opened

"""Issue 30 item 10: the UDP publisher reaches IPv6 literals and broadcast addresses, refuses
an unresolvable host at start in one line, and warns once when sends fail."""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
from steptrack.errors import InputError
from steptrack.live.capture import Stamp
from steptrack.live.publish import UdpPublisher

from .live_support import BOXES, CLIP, ROOT


def clock() -> SimpleNamespace:
    """The parts of a FrameClock the publisher reads."""
    return SimpleNamespace(
        stamp=Stamp(0, time.monotonic(), time.time()), pose_ms=1.0, published=lambda: None
    )


def receive(sock: socket.socket) -> dict:
    sock.settimeout(5)
    return json.loads(sock.recv(65536))


def test_ipv6_literal_gets_the_datagram():
    if not socket.has_ipv6:
        pytest.skip("no IPv6")
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as rx:
        try:
            rx.bind(("::1", 0))
        except OSError:
            pytest.skip("no ::1 here")
        pub = UdpPublisher(f"udp://[::1]:{rx.getsockname()[1]}", clock())
        pub.write(7, None, None)
        pub.close()
        assert receive(rx)["frame"] == 7
        assert pub.sent == 1 and pub.failed == 0


def test_broadcast_address_is_sent_to():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("", 0))
        pub = UdpPublisher(f"udp://255.255.255.255:{rx.getsockname()[1]}", clock())
        pub.write(3, None, None)
        pub.close()
        assert pub.failed == 0 and pub.sent == 1
        assert receive(rx)["frame"] == 3


def test_unresolvable_host_is_one_line_at_start(tmp_path):
    with pytest.raises(InputError, match="nohost.invalid"):
        UdpPublisher("udp://nohost.invalid:9999", clock())
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--boxes", str(BOXES),
           "--out", str(tmp_path / "run"), "--quiet", "--publish", "udp://nohost.invalid:9999",
           "--duration", "1s"]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "nohost.invalid" in lines[0] and "resolve" in lines[0], lines
    assert not list((tmp_path / "run").glob("*.tracks.csv"))


def test_send_failures_are_counted_and_warned_once(caplog):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        pub = UdpPublisher(f"udp://127.0.0.1:{rx.getsockname()[1]}", clock())

        class Failing:
            def sendto(self, data, address):
                raise OSError(101, "Network is unreachable")

            def close(self):
                pass

        pub.sock = Failing()  # type: ignore[assignment]
        with caplog.at_level(logging.WARNING, logger="steptrack"):
            for i in range(5):
                pub.write(i, None, None)
        assert pub.failed == 5 and pub.sent == 0
        warned = [r for r in caplog.records if "not sent" in r.getMessage()]
        assert len(warned) == 1, [r.getMessage() for r in caplog.records]
        assert "unreachable" in warned[0].getMessage()

"""``steptrack cameras``: the cameras ``steptrack live`` can open, with the SOURCE for each.

OpenCV cameras are the /dev/video* devices (elsewhere: indices 0-9) that open, each tried
in a thread for at most ``--timeout`` so a stuck driver cannot hang the listing; GenICam
cameras are the ones Aravis discovers (needs ``steptrack[genicam]``, docs/cameras.md).
"""

from __future__ import annotations

import argparse
import functools
import glob
import sys
import threading
from collections.abc import Callable
from typing import Any

from ..errors import StepError

MAX_INDEX = 10  # indices tried where there is no /dev/video*


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``cameras`` arguments."""
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--opencv", action="store_true", help="OpenCV cameras only")
    which.add_argument("--genicam", action="store_true", help="GenICam cameras only")
    parser.add_argument("--timeout", type=float, default=3.0, metavar="S",
                        help="how long one OpenCV camera may take to open (3)")  # fmt: skip


def _within(fn: Callable[[], Any], timeout_s: float) -> tuple[bool, Any]:
    """``(True, fn())`` if it returns within ``timeout_s`` (in a daemon thread), else
    ``(False, None)``: a driver that never answers is left behind, not waited for."""
    out: list[Any] = []
    t = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    t.start()
    t.join(timeout_s)
    return (True, out[0]) if out else (False, None)


def _probe(source: str | int) -> str | None:
    """``"WxH"`` of an OpenCV camera that opens, else None."""
    import cv2

    cap = cv2.VideoCapture(source)
    try:
        if not cap.isOpened():
            return None
        return f"{int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))}x{int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))}"
    finally:
        cap.release()


def opencv_cameras(timeout_s: float) -> list[str]:
    """One line per OpenCV camera that opens (or does not answer in time)."""
    found = sorted(glob.glob("/dev/video*"), key=lambda p: (len(p), p))
    devices: list[str | int] = list(found)
    if not devices and not sys.platform.startswith("linux"):
        devices = list(range(MAX_INDEX))
    lines = []
    for dev in devices:
        done, size = _within(functools.partial(_probe, dev), timeout_s)
        index = str(dev).removeprefix("/dev/video")
        if not done:
            lines.append(f"{dev}  (did not answer within {timeout_s:g} s: busy or stuck)")
        elif size is not None:
            lines.append(f"{index}  {dev}  {size}" if isinstance(dev, str) else f"{dev}  {size}")
    return lines


def genicam_cameras() -> list[str]:
    """One line per GenICam camera Aravis finds: SOURCE, vendor and model, serial, address."""
    from ..live.genicam import list_devices

    return [f"{d.source}  {d.vendor} {d.model}  serial {d.serial or '-'}  "
            f"{d.address} ({d.protocol})" for d in list_devices()]  # fmt: skip


def _section(title: str, lines: list[str], none: str) -> None:
    sys.stdout.write(f"{title}:\n")
    for line in lines or [none]:
        sys.stdout.write(f"  {line}\n")


def run(args: argparse.Namespace) -> int:
    """List the cameras; 0 also when there are none (a line says so)."""
    if not args.genicam:
        _section("OpenCV cameras (SOURCE  device  size)", opencv_cameras(args.timeout),
                 "none found")  # fmt: skip
    if not args.opencv:
        title = "GenICam cameras (SOURCE  model  serial  address)"
        try:
            lines = genicam_cameras()
        except StepError as e:
            if args.genicam:  # asked for: a missing extra is the answer's error
                raise
            _section(title, [], f"not looked for: {e}")
            return 0
        _section(title, lines, "none found")
    return 0

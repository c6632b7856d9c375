"""Helpers of the reliability tests: a fake bundle and tracker, clips whose frames say their
own number, a demuxer-level packet dropper, a small tmpfs, and a child ``steptrack`` process.

The child (``python -m tests.reliability_support [--kill-at N] [--sleep S] [--flush N]
[--gate FILE] -- track ...``) runs the real command with the fake tracker, so fault-injection tests can
SIGKILL a real process at a chosen frame without loading a network.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KEYPOINTS = ("a", "b", "c")
CLIP_SIZE = (128, 96)  # width, height
BAR = 16  # barcode block width and height in pixels


# -- clips whose frames carry their number ------------------------------------------------


def barcode_frame(i: int, size: tuple[int, int] = CLIP_SIZE) -> np.ndarray:
    """A BGR frame whose top row of 8 blocks spells ``i`` in binary, over a moving texture."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    img = ((xx * 3 + yy * 5 + 7 * i) % 200 + 30).astype(np.uint8)
    f = np.repeat(img[:, :, None], 3, axis=2)
    f[:BAR] = 0
    for b in range(8):
        if (i >> b) & 1:
            f[:BAR, b * BAR : (b + 1) * BAR] = 255
    return f


def barcode(frame: np.ndarray) -> int:
    """The number a :func:`barcode_frame` spells (robust to compression)."""
    c = BAR // 4
    return sum(
        1 << b for b in range(8) if frame[c : BAR - c, b * BAR + c : (b + 1) * BAR - c].mean() > 128
    )


def write_clip(path: Path, n: int, fourcc: str = "MJPG", fps: float = 25.0) -> Path:
    """An OpenCV-written clip of ``n`` barcode frames (MJPG: one packet per frame)."""
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, CLIP_SIZE)
    assert w.isOpened(), f"cannot write {path} with {fourcc}"
    for i in range(n):
        w.write(barcode_frame(i))
    w.release()
    return path


def write_h264_mkv(path: Path, n: int, fps: float = 25.0) -> Path:
    """An h264 .mkv (all intra, so a dropped packet loses exactly its frame) via imageio-ffmpeg."""
    import imageio_ffmpeg

    raw = b"".join(barcode_frame(i).tobytes() for i in range(n))
    w, h = CLIP_SIZE
    subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo",
         "-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-c:v", "libx264",
         "-g", "1", "-pix_fmt", "yuv420p", str(path)],
        input=raw, check=True,
    )  # fmt: skip
    return path


def _ebml_id(d: bytes, i: int) -> tuple[int, int]:
    m, n = 0x80, 1
    while not d[i] & m:
        m, n = m >> 1, n + 1
    return int.from_bytes(d[i : i + n], "big"), n


def _ebml_size(d: bytes, i: int) -> tuple[int, int]:
    m, n = 0x80, 1
    while n <= 8 and not d[i] & m:
        m, n = m >> 1, n + 1
    v = d[i] & (m - 1)
    for k in range(1, n):
        v = (v << 8) | d[i + k]
    return v, n


def mkv_blocks(data: bytes) -> list[int]:
    """Byte offsets of every SimpleBlock (one video packet each) of a Matroska file."""
    out: list[int] = []

    def walk(start: int, end: int) -> None:
        i = start
        while i < end:
            eid, a = _ebml_id(data, i)
            size, b = _ebml_size(data, i + a)
            body = i + a + b
            if eid in (0x18538067, 0x1F43B675):  # Segment, Cluster
                walk(body, min(end, body + size))
            elif eid == 0xA3:  # SimpleBlock
                out.append(i)
            i = body + size

    walk(0, len(data))
    return out


def drop_packets(src: Path, dst: Path, frames: list[int]) -> Path:
    """Copy an .mkv with the packets of ``frames`` corrupted so the demuxer skips them.

    Each packet's element id is overwritten with Matroska's Void id (one byte per packet),
    which is what a damaged cluster looks like to the demuxer: the packet is never
    delivered, no read fails, and every later frame arrives one slot early.
    """
    data = bytearray(src.read_bytes())
    offsets = mkv_blocks(bytes(data))
    for f in frames:
        data[offsets[f]] = 0xEC
    dst.write_bytes(bytes(data))
    return dst


# -- a fake bundle and tracker ----------------------------------------------------------------


def fake_bundle(folder: Path, name: str = "fake", weights: bytes = b"w1"):
    """A Bundle with three keypoints, fp32 and int8 'graphs' (placeholder files)."""
    import steptrack.model.bundle
    from steptrack.model.spec import ModelSpec

    folder.mkdir(parents=True, exist_ok=True)
    files = {
        "fp32": {"memory": "memory.onnx", "frame": "frame.onnx"},
        "int8": {"memory": "memory.onnx", "frame": "frame_int8.onnx"},
    }
    for f in ("memory.onnx", "frame.onnx", "frame_int8.onnx"):
        if not (folder / f).exists():
            (folder / f).write_bytes(weights + f.encode())
    spec = ModelSpec(name=name, keypoints=KEYPOINTS, skeleton=((0, 1), (1, 2)), files=files)
    return steptrack.model.bundle.Bundle(path=folder.resolve(), spec=spec)


class FakeTracker:
    """Deterministic and stateful (a wrong replay shows); keypoint a's x is the frame's barcode.

    ``sleep`` slows every step; ``kill_at`` SIGKILLs the process on that step (no cleanup at
    all, as a power cut or the OOM killer would); ``gate`` holds every step after the first
    until that file exists, so a test decides when the run may go on (no race with the clock).
    """

    sleep = 0.0
    kill_at: int | None = None
    gate: Path | None = None

    def __init__(self, job) -> None:
        self.job = job
        self.k = len(job.bundle.spec.keypoints)
        self.calls: list[tuple[str, int]] = []

    def _result(self, frame):
        from steptrack.results import FrameResult, TargetResult

        code = barcode(frame) if frame.shape[1] >= 8 * BAR else -1
        out = []
        for i, tid in enumerate(self.ids):
            b = self.boxes[i]
            kp = np.array(
                [[b[0] + j, b[1] + 2 * j, 0.1 + 0.8 * ((self.n + j + i) % 5) / 4]
                 for j in range(self.k)]
            )  # fmt: skip
            kp[0, 0] = code
            out.append(
                TargetResult(
                    tid, b.copy(), 0.5 + 0.05 * (self.n % 10), kp, self.n % 3 == 0, self.n % 7 == 6
                )
            )
        return FrameResult(self.n, tuple(out))

    def init(self, frame, boxes, ids=None):
        from steptrack.geometry import xywh_to_xyxy

        self.ids = list(ids)
        self.boxes = xywh_to_xyxy(np.asarray(boxes, float))
        self.n = 0
        self.calls.append(("init", barcode(frame)))
        return self._result(frame)

    def step(self, frame):
        self.n += 1
        if self.kill_at is not None and self.n >= self.kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.sleep:
            time.sleep(self.sleep)
        while self.n > 1 and self.gate is not None and not self.gate.exists():
            time.sleep(0.005)
        self.boxes = self.boxes + frame.mean() / 100.0 + 0.01 * self.n
        self.calls.append(("step", barcode(frame) if frame.shape[1] >= 8 * BAR else -1))
        return self._result(frame)

    def rescale(self, width, height):
        self.calls.append(("rescale", (width, height)))

    def reinit(self, frame, boxes):
        from steptrack.geometry import xywh_to_xyxy

        for tid, b in boxes.items():
            self.boxes[self.ids.index(tid)] = xywh_to_xyxy(np.asarray(b, float))
        self.calls.append(("reinit", barcode(frame)))


def install_fakes(setattr_, bundle_root: Path) -> list[FakeTracker]:
    """Put the fake bundles ('fake', 'fake2') and tracker in; returns the trackers made.

    ``setattr_`` is ``monkeypatch.setattr`` in tests and ``setattr`` in the child process.
    """
    import steptrack.job.execute
    import steptrack.model.bundle
    from steptrack.errors import BundleError

    made: list[FakeTracker] = []

    def load(name):
        if str(name) not in ("fake", "fake2"):
            raise BundleError(f"unknown model {str(name)!r}")
        return fake_bundle(bundle_root / str(name), str(name))

    def make_tracker(plan, runners=None):
        made.append(FakeTracker(plan))
        return made[-1]

    setattr_(steptrack.model.bundle, "load", load)
    setattr_(steptrack.job.execute, "make_tracker", make_tracker)
    return made


def child_command(
    *track_args: object,
    kill_at: int | None = None,
    sleep: float = 0.0,
    flush: int | None = None,
    bundles: Path | None = None,
    gate: Path | None = None,
) -> list[str]:
    """The argv of a child ``steptrack track`` run with the fake tracker."""
    cmd = [sys.executable, "-m", "tests.reliability_support"]
    if kill_at is not None:
        cmd += ["--kill-at", str(kill_at)]
    if sleep:
        cmd += ["--sleep", str(sleep)]
    if flush is not None:
        cmd += ["--flush", str(flush)]
    if bundles is not None:
        cmd += ["--bundles", str(bundles)]
    if gate is not None:
        cmd += ["--gate", str(gate)]
    return cmd + ["--", "track", *map(str, track_args)]


def child_env() -> dict[str, str]:
    """The environment of a child: this checkout importable as ``tests``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_child(
    *track_args: object, cwd: Path, timeout: float = 120, **kw
) -> subprocess.CompletedProcess:
    """Run a child to completion (see :func:`child_command`)."""
    return subprocess.run(
        child_command(*track_args, **kw),
        cwd=cwd,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _child_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--kill-at", type=int)
    p.add_argument("--sleep", type=float, default=0.0)
    p.add_argument("--flush", type=int)
    p.add_argument("--bundles", type=Path)
    p.add_argument("--gate", type=Path)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    rest = a.rest[1:] if a.rest[:1] == ["--"] else a.rest
    from steptrack import cli

    install_fakes(setattr, a.bundles or Path.cwd() / ".fake-bundles")
    FakeTracker.sleep, FakeTracker.kill_at, FakeTracker.gate = a.sleep, a.kill_at, a.gate
    if a.flush is not None:
        import steptrack.io.tracks as tracks

        init = tracks.TracksWriter.__init__

        def patched(self, *args, **kwargs):
            kwargs["flush_every"] = a.flush
            init(self, *args, **kwargs)

        tracks.TracksWriter.__init__ = patched  # type: ignore[method-assign]
    return cli.main(rest)


# -- a scheduler that answers heartbeats late ----------------------------------------------


def slow_heartbeats(delay: float) -> None:
    """Make every Dask scheduler created from now on answer a worker's heartbeat ``delay`` s late.

    With a delay longer than the heartbeat interval (0.5 s on a small cluster) a heartbeat is
    nearly always in flight, so the shutdown race of issue 23, defect 15 (a worker closing
    with a heartbeat on the wire logs a CommClosedError traceback) happens on most runs
    instead of about one in fifteen.
    """
    import asyncio

    import distributed.scheduler

    init = distributed.scheduler.Scheduler.__init__

    def patched(self, *args, **kwargs):
        init(self, *args, **kwargs)
        answer = self.handlers["heartbeat_worker"]

        async def late(*a, **kw):
            await asyncio.sleep(delay)
            return answer(*a, **kw)

        self.handlers["heartbeat_worker"] = late

    distributed.scheduler.Scheduler.__init__ = patched  # type: ignore[method-assign]


# -- a bound on hangs ------------------------------------------------------------------------


@contextmanager
def alarm_after(seconds: int) -> Iterator[None]:
    """Raise TimeoutError in the main thread after ``seconds`` (a hang fails, not blocks;
    SIGALRM also interrupts a blocking open() of a FIFO)."""

    def boom(*_: object) -> None:
        raise TimeoutError(f"hung for more than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# -- a small disk ---------------------------------------------------------------------------


def mount_tmpfs(folder: Path, size: str) -> str | None:
    """Mount a tmpfs of ``size`` on ``folder``; the reason when that is not permitted."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError) as e:
        return f"mounting a tmpfs is not permitted here ({e})"
    if r.returncode:
        return f"mounting a tmpfs is not permitted here ({(r.stderr or r.stdout).strip()})"
    return None


def unmount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], capture_output=True, timeout=30)


def fill_disk(folder: Path, leave: int) -> Path:
    """Fill the filesystem of ``folder`` up, then free about ``leave`` bytes."""
    filler = folder / "filler.bin"
    chunk = b"\0" * 65536
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    try:
        while True:
            try:
                if os.write(fd, chunk) == 0:
                    break
            except OSError:
                break
        size = os.fstat(fd).st_size
        os.ftruncate(fd, max(0, size - leave))
    finally:
        os.close(fd)
    return filler


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))

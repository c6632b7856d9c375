"""Processors the live tests load by ``--processor tests/live_processors.py:Recorder``."""

from __future__ import annotations

from typing import ClassVar


class Recorder:
    """Keeps (frame number, ids, frame shape) of every call; instances are kept for the test."""

    instances: ClassVar[list[Recorder]] = []

    def __init__(self) -> None:
        self.calls: list[tuple[int, tuple[str, ...], tuple[int, ...]]] = []
        self.closed = 0
        Recorder.instances.append(self)

    def process(self, result, frame) -> None:
        self.calls.append((result.frame_index, tuple(t.target_id for t in result), frame.shape))

    def close(self) -> None:
        self.closed += 1


class NoClose:
    """Not a processor: no close()."""

    def process(self, result, frame) -> None:
        pass


class Hasher:
    """Keeps (frame number, md5 of the frame's pixels) of every call."""

    instances: ClassVar[list[Hasher]] = []

    def __init__(self) -> None:
        self.calls: list[tuple[int, str]] = []
        Hasher.instances.append(self)

    def process(self, result, frame) -> None:
        import hashlib

        self.calls.append((result.frame_index, hashlib.md5(frame.tobytes()).hexdigest()))

    def close(self) -> None:
        pass


class HashLog:
    """Appends "frame md5" lines for every call to the file named by $STEPTRACK_TEST_HASHES
    (for runs in a subprocess)."""

    def __init__(self) -> None:
        import os

        self.f = open(os.environ["STEPTRACK_TEST_HASHES"], "a")

    def process(self, result, frame) -> None:
        import hashlib

        self.f.write(f"{result.frame_index} {hashlib.md5(frame.tobytes()).hexdigest()}\n")
        self.f.flush()

    def close(self) -> None:
        self.f.close()


class FailAt:
    """Raises on its 20th frame: a run that fails mid-segment (its sinks are aborted)."""

    def __init__(self) -> None:
        self.n = 0

    def process(self, result, frame) -> None:
        self.n += 1
        if self.n == 20:
            raise RuntimeError("processor failed on purpose")

    def close(self) -> None:
        pass


class FailClose:
    """Its close() raises: a run that fails as it ends."""

    def process(self, result, frame) -> None:
        pass

    def close(self) -> None:
        raise ValueError("close failed on purpose")


class InterruptAt:
    """Raises KeyboardInterrupt on its 20th frame (a second Ctrl-C): the run is aborted
    mid-segment, its .partial files left for --resume."""

    def __init__(self) -> None:
        self.n = 0

    def process(self, result, frame) -> None:
        self.n += 1
        if self.n == 20:
            raise KeyboardInterrupt

    def close(self) -> None:
        pass


class Poses:
    """Keeps (frame number, keypoints per target) of every call (``--predict`` tests)."""

    instances: ClassVar[list[Poses]] = []

    def __init__(self) -> None:
        self.calls: list[tuple[int, list]] = []
        Poses.instances.append(self)

    def process(self, result, frame) -> None:
        self.calls.append((result.frame_index, [t.keypoints.copy() for t in result]))

    def close(self) -> None:
        pass

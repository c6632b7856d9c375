"""The DLC / SLEAP files of a live run's finished segments (``--dlc``, ``--slp``).

:class:`Extras` is a worker thread that the run hands each finished segment to; it
writes the segment's missing files with the one writer of track, batch and live
(:func:`steptrack.job.extras.write_extras`), each in a fresh child process, so a slow or
crashing writer never holds up tracking (the segment's CSV is safe either way).
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path

from ..model.bundle import Bundle
from .options import LiveOptions

log = logging.getLogger(__name__)


class Extras:
    """DLC / SLEAP files of finished segments, written by one worker thread (each file in a
    fresh child process: :func:`steptrack.files.isolated.isolated`)."""

    def __init__(self, bundle: Bundle, options: LiveOptions, video: str) -> None:
        self.bundle, self.options, self.video = bundle, options, video
        self.jobs: queue.Queue[Path | None] = queue.Queue()
        self.thread = threading.Thread(target=self._work, daemon=True, name="steptrack-extras")
        self.thread.start()

    def _work(self) -> None:
        while (path := self.jobs.get()) is not None:
            try:
                self.write(path)
            except Exception as e:  # noqa: BLE001 - the CSV is safe; say what is missing
                log.error("%s: DLC/SLEAP files not written (%s)", path, e)

    def missing(self, path: Path) -> list[Path]:
        """The DLC / SLEAP files of the segment ``path`` that are not there (yet)."""
        o, stem = self.options, path.name[: -len(".tracks.csv")]
        want = [path.with_name(f"{stem}.dlc.{o.dlc}")] if o.dlc else []
        want += [path.with_name(f"{stem}.slp")] if o.slp else []
        return [p for p in want if not p.exists()]

    def write(self, path: Path) -> None:
        """Write the segment's missing extras with the one writer of track, batch and live."""
        from ..job.checks import Outputs
        from ..job.extras import write_extras

        todo = self.missing(path)
        if not todo:
            return
        dlc = next((p for p in todo if p.suffix != ".slp"), None)
        slp = next((p for p in todo if p.suffix == ".slp"), None)
        write_extras(Outputs(path, dlc=dlc, slp=slp), self.bundle, Path(self.video))

    def close(self) -> None:
        """Write what is queued, then end the worker (interrupted: :meth:`stop`)."""
        self.jobs.put(None)
        try:
            self.thread.join()
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Drop what is queued, kill and reap the writer child, end the worker."""
        from ..files.isolated import stop_children

        with self.jobs.mutex:
            self.jobs.queue.clear()
        self.jobs.put(None)
        stop_children()
        self.thread.join(10)

"""Schedule a batch on Dask: a ``LocalCluster`` of worker processes or an existing scheduler.

:func:`run_batch` is the library behind ``steptrack batch``: it decides what ``resume``
skips, submits one :func:`~steptrack.batch.worker.run_task` per remaining video (``retries``
times again when a task raises; a task whose worker dies is rescheduled up to ``retries``
times on the local cluster, by the scheduler's ``allowed-failures`` elsewhere), shows one
progress bar over videos, and rewrites ``summary.csv`` atomically after every video. A local
cluster is closed in order and quietly (:func:`_settle`: no heartbeat left in flight). Dask
is imported here only, when a batch starts.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

from ..errors import InputError, MissingDependencyError, OutputError
from ..files.locks import OutputLock
from ..files.outputs import SUMMARY, claim_container, claim_output, claim_tracks_outputs
from ..files.records import partial_path, run_record_path
from ..tracking.pipeline import sigterm_as_interrupt
from .tasks import (
    STATE_DIR,
    SUMMARY_NAME,
    Formats,
    Task,
    complete,
    make_tasks,
    summary_row,
    write_summary,
)
from .videos import Entry

log = logging.getLogger(__name__)


def require_distributed() -> ModuleType:
    """Import ``distributed``; MissingDependencyError with the pip hint when it is missing."""
    try:
        import dask  # noqa: F401
        import distributed
    except ImportError:
        raise MissingDependencyError("dask[distributed]", "batch", "steptrack batch") from None
    return distributed


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs.

    Attributes:
        out_dir: the output folder (created when missing).
        workers: worker processes of the local cluster (ignored with ``scheduler``).
        threads_per_worker: onnxruntime threads of each worker's tracker.
        scheduler: address of an existing Dask scheduler, or None for a local cluster.
        resume: skip videos whose outputs are complete and whose record matches.
        retries: how many more times a video is tried after its task failed.
        formats: the outputs besides the tracks CSV.
        static_camera: every video's camera is still (lost targets on background blobs).
        quiet: no progress bar.
        overwrite: replace existing outputs that are steptrack outputs of the same kind
            (:mod:`steptrack.files.outputs`); without it an existing output is refused.
    """

    out_dir: Path
    workers: int = 1
    threads_per_worker: int = 1
    scheduler: str | None = None
    resume: bool = False
    retries: int = 2
    formats: Formats = field(default_factory=Formats)
    static_camera: bool = False
    quiet: bool = False
    overwrite: bool = False


@dataclass
class BatchResult:
    """The summary rows (one per video, batch order) and where they were written."""

    rows: list[dict[str, Any]]
    summary: Path
    seconds: float = 0.0

    def count(self, status: str) -> int:
        """How many videos ended with ``status``."""
        return sum(1 for r in self.rows if r["status"] == status)


@contextmanager
def connect(options: BatchOptions) -> Iterator[Any]:
    """A ``distributed.Client`` of the scheduler, or of a local cluster made and closed here."""
    distributed = require_distributed()
    import dask

    level = logging.ERROR if options.quiet else logging.WARNING
    with _log_level("distributed", level), _client(distributed, dask, options, level) as client:
        yield client


@contextmanager
def _log_level(name: str, level: int) -> Iterator[None]:
    """Dask's INFO chatter (cluster start and stop) off while the batch runs."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(old)


@contextmanager
def _client(
    distributed: ModuleType, dask: ModuleType, options: BatchOptions, level: int
) -> Iterator[Any]:
    """The client; closed in order (workers settled, client, then our cluster), quietly."""
    shutdown_level = logging.CRITICAL if options.quiet else level  # comm-closed noise off
    if options.scheduler:
        probe_scheduler(options.scheduler)
        try:
            client = distributed.Client(options.scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(
                f"cannot reach the Dask scheduler at {options.scheduler} ({e})"
            ) from None
        try:
            yield client
        finally:  # the workers are the scheduler's: they stay up
            with _log_level("distributed", shutdown_level), _shutdown_errors("the Dask client"):
                client.close()
        return
    config = {"distributed.scheduler.allowed-failures": options.retries}
    with dask.config.set(config):
        cluster = distributed.LocalCluster(
            n_workers=options.workers,
            threads_per_worker=1,  # one video at a time per process; its tracker has T threads
            processes=True,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": ":0"},  # its HTTP server on a free port
            silence_logs=level,
        )
    try:
        client = distributed.Client(cluster)
        try:
            yield client
        finally:
            with _log_level("distributed", shutdown_level), _shutdown_errors("the Dask client"):
                _settle_workers(client, options.quiet)
                client.close()
    finally:
        with _log_level("distributed", shutdown_level), _shutdown_errors("the local Dask cluster"):
            cluster.close()  # retires the workers (they exit), then stops the scheduler


@contextmanager
def _shutdown_errors(what: str) -> Iterator[None]:
    """A failure while closing is one warning line; the batch's own outcome stands."""
    try:
        yield
    except Exception as e:
        log.warning("closing %s: %s", what, _error_text(e))


#: Seconds a worker waits at shutdown for a heartbeat already on its way to the scheduler.
HEARTBEAT_SETTLE_S = 10.0


async def _settle(dask_worker: Any, quiet: bool, wait_s: float = HEARTBEAT_SETTLE_S) -> None:
    """On a worker: stop its heartbeats and wait for one in flight; under quiet, no more logs.

    A worker closing while its heartbeat is on the wire aborts that connection itself and logs
    "Failed to communicate with scheduler during heartbeat" with a CommClosedError traceback
    (issue 23, defect 15): the batch had succeeded. With no heartbeat left, it closes quietly.
    """
    import asyncio

    pc = dask_worker.periodic_callbacks.get("heartbeat")
    if pc is not None:
        pc.stop()
    if quiet:  # every result is in: what the worker says while it exits is not the batch's
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
    pool, addr = dask_worker.rpc, getattr(dask_worker.scheduler, "addr", None)

    def busy() -> bool:  # a connection of this worker's to the scheduler in use or opening
        return bool(getattr(pool, "occupied", {}).get(addr)
                    or getattr(pool, "_connecting", {}).get(addr))  # fmt: skip

    deadline = time.monotonic() + wait_s
    while busy() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)


def _settle_workers(client: Any, quiet: bool) -> None:
    """Run :func:`_settle` on every worker of our own cluster before it is closed."""
    client.run(_settle, quiet=quiet, on_error="ignore")  # a worker gone (Ctrl-C) is skipped


#: Seconds to wait for a scheduler's first handshake bytes, and the largest handshake read.
HANDSHAKE_TIMEOUT_S = 10.0
HANDSHAKE_MAX_BYTES = 1 << 20


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Check that a ``tcp://`` address speaks Dask before ``distributed.Client`` meets it.

    A Dask scheduler sends its handshake as soon as a connection opens: an 8-byte length,
    then that many bytes. Anything else (an HTTP server waiting for a request, a server
    replying text, whose first bytes would read as an exabyte length) is refused in one
    line within ``timeout`` seconds (default :data:`HANDSHAKE_TIMEOUT_S`), before any allocation. Other schemes (tls://, ws://)
    are left to ``distributed``.

    Raises:
        InputError: unreachable, silent, or not a Dask scheduler.
    """
    import socket
    import struct

    timeout = HANDSHAKE_TIMEOUT_S if timeout is None else timeout
    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "tcp"):
        return
    host, _, port = rest.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise InputError(f"--scheduler {address}: expected tcp://HOST:PORT") from None
    host = host.strip("[]") or "127.0.0.1"

    def read(sock: socket.socket, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = sock.recv(min(n - len(buf), 65536))
            if not chunk:
                break
            buf += chunk
        return buf

    try:
        with socket.create_connection((host, port_n), timeout=timeout) as sock:
            sock.settimeout(timeout)
            head = read(sock, 8)
            if len(head) < 8:
                raise InputError(
                    f"--scheduler {address}: not a Dask scheduler (it closed the "
                    "connection without a handshake)"
                )
            (size,) = struct.unpack("<Q", head)
            if not 0 < size <= HANDSHAKE_MAX_BYTES:
                shown = head.decode("ascii", "replace").strip()
                raise InputError(
                    f"--scheduler {address}: not a Dask scheduler (it sent "
                    f"{shown!r}..., not a Dask handshake)"
                )
            if len(read(sock, size)) < size:
                raise InputError(
                    f"--scheduler {address}: not a Dask scheduler (its handshake was cut short)"
                )
    except TimeoutError:
        raise InputError(
            f"--scheduler {address}: not a Dask scheduler (no handshake within {timeout:g} s)"
        ) from None
    except OSError as e:
        raise InputError(
            f"cannot reach the Dask scheduler at {address} ({e.strerror or e})"
        ) from None


def _error_text(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return "its worker died while tracking it, on every try (KilledWorker)"
    text = str(exc).strip().splitlines()
    return f"{name}: {text[0]}" if text else name


def plan(tasks: Sequence[Task], resume: bool) -> tuple[dict[int, dict[str, Any]], list[Task]]:
    """The rows of the videos ``resume`` skips, and the tasks still to run (nothing written)."""
    rows: dict[int, dict[str, Any]] = {}
    todo = []
    for t in tasks:
        rec = complete(t) if resume else None
        if rec is not None:
            rows[t.index] = summary_row(t, "skipped", rec.get("frames"), rec.get("targets"),
                                        rec.get("seconds"))  # fmt: skip
            continue
        if resume and partial_path(t.tracks).exists():
            t = replace(t, resume=True)
        rows[t.index] = summary_row(t, "pending")
        todo.append(t)
    return rows, todo


def run_batch(entries: Sequence[Entry], options: BatchOptions) -> BatchResult:
    """Track every entry on a Dask cluster; one failed video fails only its own row.

    Raises:
        MissingDependencyError: Dask is not installed (before anything is written).
        InputError: the scheduler cannot be reached. OutputError: the output folder cannot
            be made. KeyboardInterrupt: Ctrl-C or SIGTERM, after the summary marks the unfinished
            videos (their ``.partial`` files are left for ``resume``).
    """
    require_distributed()
    from .worker import run_task

    out = claim_container(options.out_dir)
    summary = out / SUMMARY_NAME
    with OutputLock(summary):  # one batch per output folder at a time
        return _run_locked(entries, options, out, summary, run_task)


def _claim(
    tasks: Sequence[Task],
    todo: Sequence[Task],
    entries: Sequence[Entry],
    summary: Path,
    options: BatchOptions,
) -> None:
    """No output is an input; existing outputs only as --resume / --overwrite allow."""
    inputs = {os.path.abspath(e.video): e.video for e in entries}
    for t in tasks:
        for p in t.outputs():
            if os.path.abspath(p) in inputs:
                raise InputError(
                    f"{p}: the output of {t.video} would overwrite the input "
                    f"video {p}; give another --out"
                )
    try:
        claim_output(summary, SUMMARY, options.overwrite or options.resume, "batch summary")
    except OutputError as e:
        if "pass --overwrite" not in str(e):
            raise
        raise OutputError(
            f"{summary.parent} holds an earlier batch: pass --resume to continue "
            "it or --overwrite to track it again, or give another --out"
        ) from None
    for t in todo:
        extras = [("output", p) for p in t.outputs()[1:]]
        if t.formats.overlay:
            extras.append(("overlay video (.avi fallback)", t.path(".overlay.avi")))
        claim_tracks_outputs(
            t.tracks,
            extras,
            partial_path(t.tracks),
            run_record_path(t.tracks),
            options.overwrite,
            t.resume,
        )


def _run_locked(
    entries: Sequence[Entry], options: BatchOptions, out: Path, summary: Path, run_task: Any
) -> BatchResult:
    from tqdm import tqdm

    tasks = make_tasks(
        entries, out, options.formats, options.threads_per_worker, options.static_camera
    )
    rows, todo = plan(tasks, options.resume)
    _claim(tasks, todo, entries, summary, options)  # before anything is written
    try:
        (out / STATE_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{out}: cannot make the output folder ({e.strerror})") from None
    for t in todo:  # only now that every output is claimed: a refused batch changes nothing
        t.attempts_log.unlink(missing_ok=True)
        rows[t.index] = summary_row(t, "pending")
    # Every output was claimed above, under this batch's lock: each try of a task may
    # replace what this batch made (a killed worker's .partial), never anything else (the
    # track run's own claim still refuses a file that is not a steptrack output).
    todo = [
        replace(t, job=replace(t.job, overwrite=True)) if t.job is not None else t for t in todo
    ]
    t0 = time.perf_counter()

    def save() -> None:
        write_summary(summary, [rows[i] for i in sorted(rows)])

    if not todo:
        save()
        return BatchResult([rows[i] for i in sorted(rows)], summary, 0.0)
    frames = 0
    with sigterm_as_interrupt(), connect(options) as client, tqdm(
        total=len(todo), unit="video", desc="videos", disable=options.quiet, file=sys.stderr,
        dynamic_ncols=True, mininterval=0.5,
    ) as bar:  # fmt: skip
        save()  # once the cluster is up: "pending" rows
        distributed = require_distributed()
        token = uuid.uuid4().hex[:8]
        futures = {
            client.submit(
                run_task,
                t,
                retries=options.retries,
                pure=False,
                key=f"steptrack-track-{t.name}-{token}",
            ): t  # fmt: skip
            for t in todo
        }
        try:
            for fut in distributed.as_completed(list(futures)):
                t = futures[fut]
                exc = fut.exception()
                if exc is not None:
                    rows[t.index] = summary_row(t, "failed", error=_error_text(exc))
                else:
                    r = fut.result()
                    rows[t.index] = summary_row(t, r["status"], r.get("frames"), r.get("targets"),
                                                r.get("seconds"), r.get("error", ""))  # fmt: skip
                    frames += int(r.get("frames") or 0)
                fut.release()
                save()
                bar.update(1)
                elapsed = time.perf_counter() - t0
                bar.set_postfix_str(f"{frames / elapsed:.1f} frames/s", refresh=False)
        except BaseException:
            for t in todo:
                if rows[t.index]["status"] != "pending":
                    continue
                rec = complete(t)  # finished (its record written) before the interrupt
                rows[t.index] = (
                    summary_row(
                        t, "done", rec.get("frames"), rec.get("targets"), rec.get("seconds")
                    )
                    if rec is not None
                    else summary_row(t, "failed", error="the batch was interrupted")
                )
            save()
            raise
    return BatchResult([rows[i] for i in sorted(rows)], summary, time.perf_counter() - t0)

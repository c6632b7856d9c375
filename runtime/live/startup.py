"""Where a live run starts: its model and tracker, its record, targets and first frame.

:func:`starting_point` resumes the folder's run (:func:`_resumed`: from its snapshot, its
``.partial`` segments and video temps recovered) or starts a fresh one (:func:`_fresh`,
taking over the record of a run that never tracked a frame); :func:`open_capture_at` opens
the source from that first frame, and without boxes the targets are found there
(:func:`find_targets`, ``--init auto``) or drawn on the status page (:func:`pick_on_page`,
``--init page``); :func:`start_extras` starts the DLC / SLEAP worker. Nothing here writes
``live.json``: :func:`steptrack.live.run.build` puts these parts together and
:func:`steptrack.live.run.run_live` writes the record once everything started.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..files.outputs import read_live_record
from ..files.records import LIVE_RECORD as RECORD
from ..io.redact import redact
from ..model.bundle import Bundle
from ..release import __version__
from ..tracking.pipeline import SteppingTracker
from ..tracking.tracker import Tracker
from .capture import Capture
from .extras import Extras
from .options import LiveOptions
from .recorder import KEEP_DROPPED, check_codec, recover_videos
from .segments import last_row, recover_partials
from .snapshot import STATE_FILE, ResumedTracker, load_state
from .status import StatusServer, parse_serve

log = logging.getLogger(__name__)


def last_frame_of(paths: Sequence[Path]) -> int:
    """The last frame number in these segments (-1: no row)."""
    found = last_row(paths)
    return found[0] if found is not None else -1


def _open_segments(record: dict[str, Any]) -> list[str]:
    """The segments a run record lists as open (their ``.partial`` is the run's own)."""
    names = record.get("open", [])
    return [n for n in names if isinstance(n, str)] if isinstance(names, list) else []


def load_tracker(o: LiveOptions, out: Path) -> tuple[Bundle, Tracker]:
    """The bundle and a fresh tracker (``--record-video``: the video codec checked first)."""
    from ..model import bundle as bundles

    if o.record_video:
        check_codec(out)
    bundle = bundles.load(o.model or bundles.DEFAULT_MODEL)
    tracker = Tracker(bundle, threads=o.threads, precision=o.precision, split=o.split, **o.settings)
    return bundle, tracker


@dataclass
class Start:
    """Where a run starts: its record, targets and first frame, fresh or resumed."""

    record: dict[str, Any]
    ids: list[str]
    boxes: np.ndarray  # (T, 4) x, y, w, h on the first frame (a snapshot: unused zeros)
    first: int  # the first frame number of this run
    resuming: bool
    tracker: SteppingTracker  # the tracker, or a ResumedTracker over it
    after: tuple[int, float] | None = None  # a resumed run's last row: its gap starts there
    video_size: tuple[int, int] | None = None  # a resumed run's frame size (its videos')


def starting_point(o: LiveOptions, out: Path, bundle: Bundle, tracker: Tracker) -> Start:
    """Resume the folder's run or start a fresh one (``--record-video``: the record lists
    its videos).

    A record without a snapshot is a run that never tracked a frame (its start failed or
    was killed before its first snapshot): a fresh start takes it over, ``--resume``
    starts it again from its boxes. ``--resume`` with boxes or ``--init auto`` starts
    afresh when there is no run.
    """
    old = read_live_record(out)  # checked by claim_live_folder: a live run's, or none
    started = old is not None and (out / STATE_FILE).exists()
    if o.resume and (old is not None or not (o.boxes or o.auto_targets or o.page)):
        start = _resumed(out, old, started, tracker)
    else:
        start = _fresh(o, out, old, started, bundle, tracker)
    if o.record_video:
        start.record.setdefault("videos", [])
    return start


def _resumed(out: Path, old: dict[str, Any] | None, started: bool, tracker: Tracker) -> Start:
    """A resumed run: from its snapshot (or its boxes, when it never tracked a frame); its
    ``.partial`` segments and video temps recovered, a new entry in its ``runs``.

    Raises:
        InputError: no run to resume, or one with neither a snapshot nor boxes.
    """
    if old is None:
        raise InputError(f"{out}: no {RECORD} of an earlier live run to resume")
    record = old
    stepping: SteppingTracker = tracker
    video_size: tuple[int, int] | None = None
    if not started:  # killed before its first snapshot: from its boxes again
        if not record.get("ids") or not record.get("boxes"):
            raise InputError(f"{out}: its live run never tracked a frame (no {STATE_FILE} "
                             "to resume from, no boxes): start it with --boxes, --box or "
                             "--init auto")  # fmt: skip
        meta: dict[str, Any] = {"frame": -1}
        ids, boxes = list(record["ids"]), np.asarray(record["boxes"], float).reshape(-1, 4)
    else:
        meta, states = load_state(out / STATE_FILE)
        stepping = ResumedTracker(tracker, meta, states)
        ids = [s.target_id for s in states]
        boxes = np.zeros((len(ids), 4))
        video_size = (int(meta["width"]), int(meta["height"]))
    opened = _open_segments(record)  # listed before their .partial was made: ours only
    recovered = recover_partials(out, len(ids), opened)
    # a segment finished (renamed into place) but killed before the record listed it as
    # finished is still listed as open: its rows count, or their numbers come twice
    done_open = [n for n in opened if (out / n).is_file()]
    record["segments"] = sorted(
        {*record.get("segments", []), *(p.name for p in recovered), *done_open}
    )
    record["open"] = []  # recovered, or gone
    # (no row at all: the numbers from 0 up to the snapshot's are gaps)
    after = last_row([out / n for n in record["segments"]]) or (-1, math.nan)
    first = max(int(meta["frame"]), after[0], int(record.get("last_frame", -1))) + 1
    record.setdefault("runs", []).append(
        {"started_utc": time.time(), "first_frame": first, "tracker": tracker.config.values()}
    )
    videos = recover_videos(out)  # a killed run's video temps (--record-video)
    if videos or "videos" in record:
        record["videos"] = [*record.get("videos", []), *videos]
    log.info("resuming %s from frame %d with targets %s", out, first, ", ".join(ids))
    return Start(record, ids, boxes, first, True, stepping, after, video_size)


def _fresh(
    o: LiveOptions,
    out: Path,
    old: dict[str, Any] | None,
    started: bool,
    bundle: Bundle,
    tracker: Tracker,
) -> Start:
    """A fresh run's record and targets; an unstarted run's record is taken over (its
    segments kept, the numbering going on after them).

    Raises:
        InputError: the folder holds a started run, or no targets were given.
    """
    if started:
        raise InputError(f"{out} holds a live run already: --resume to continue it, or "
                         "choose another --out")  # fmt: skip
    if not o.boxes and not o.auto_targets and not o.page:
        raise InputError("live needs --boxes (or --box) for the first frame, --init auto "
                         "--targets N, --init page, or --resume")  # fmt: skip
    ids, first = [b.target_id for b in o.boxes], 0
    boxes = np.stack([b.box for b in o.boxes]) if o.boxes else np.zeros((0, 4))
    kept: list[str] = []
    if old is not None:  # an unstarted run's record: taken over, its segments kept
        kept = sorted(
            {
                *old.get("segments", []),
                *(
                    q.name
                    for q in recover_partials(out, len(old.get("ids", [])), _open_segments(old))
                ),
            }
        )
        first = last_frame_of([out / n for n in kept if (out / n).is_file()]) + 1
        log.info("%s: taking over a live run that never tracked a frame", out)
    record = {"record": 1, "steptrack": __version__, "source": redact(o.source),
              "model": {"name": bundle.name, "path": str(bundle.path)},
              "ids": ids, "boxes": boxes.tolist(), "segment_s": o.segment_s,
              "runs": [{"started_utc": time.time(), "first_frame": first,
                        "tracker": tracker.config.values()}],
              "segments": kept}  # fmt: skip
    return Start(record, ids, boxes, first, False, tracker)


def open_capture_at(o: LiveOptions, start: Start) -> Capture:
    """The capture from the run's first frame, opened: a source that does not open fails
    before anything is written (``--record-video``: dropped frames' images kept)."""
    cfg = o.capture
    if o.record_video and not cfg.keep_dropped:  # dropped frames' images go to the video
        cfg = dataclasses.replace(cfg, keep_dropped=KEEP_DROPPED)
    capture = Capture(o.source, cfg, opener=o.opener, first_index=start.first, clock=o.clock,
                      resume_after=start.after)  # fmt: skip
    capture.open()
    return capture


def find_targets(capture: Capture, o: LiveOptions, bundle: Bundle, start: Start) -> None:
    """``--init auto``: start the capture, watch the scene, box the animals; the boxes and
    ids go to ``start`` and its record (the capture is joined when this fails)."""
    from .autostart import auto_boxes

    capture.start()
    try:
        boxes = auto_boxes(capture, int(o.auto_targets or 0), bundle.spec.box_rule,
                           o.auto_seconds)  # fmt: skip
    except BaseException:
        capture.join()
        raise
    start.ids = [str(i) for i in range(len(boxes))]
    start.boxes = boxes
    start.record.update(ids=start.ids, boxes=boxes.tolist(), init="auto")


def pick_on_page(capture: Capture, o: LiveOptions, start: Start, tracker: Tracker) -> StatusServer:
    """``--init page``: serve the page, print its address and token, wait for the boxes
    drawn there (:mod:`steptrack.live.picker`; checked on their frame by ``tracker``, as
    the first frame's boxes are); they go to ``start`` and its record, and the server,
    still up, is the run's (the capture is joined and the server stopped when this fails)."""
    from .picker import BoxPicker, pick_boxes
    from .startcheck import holds_no_animal

    def check(frame: np.ndarray, boxes: np.ndarray) -> str | None:
        return holds_no_animal(tracker, frame, boxes)  # (the run initialises it again)

    picker = BoxPicker(o.source, o.page_targets, clock=o.clock,
                       check=check if o.check_boxes else None)  # fmt: skip
    server = StatusServer(picker, *parse_serve(o.serve or ""))
    host, port = str(server.address[0]), int(server.address[1])
    url = f"http://{f'[{host}]' if ':' in host else host}:{port}/"
    log.warning("draw the boxes on %s#token=%s (the page asks for token %s)", url,
                picker.token, picker.token)  # fmt: skip
    try:
        capture.start()
        stamp, _, boxes = pick_boxes(capture, picker)
    except BaseException:
        capture.join()
        server.stop()
        raise
    start.ids = [str(i) for i in range(len(boxes))]
    start.boxes = boxes
    start.record.update(ids=start.ids, boxes=boxes.tolist(), init="page",
                        init_frame=stamp.index)  # fmt: skip
    return server


def start_extras(o: LiveOptions, out: Path, bundle: Bundle, start: Start) -> Extras | None:
    """The DLC / SLEAP worker (``--dlc``, ``--slp``); resumed, it is given the finished
    segments whose extras a stop cut short."""
    if not (o.dlc or o.slp):
        return None
    extras = Extras(bundle, o, redact(o.source))
    if start.resuming:
        for name in start.record["segments"]:
            if (out / name).is_file() and extras.missing(out / name):
                extras.jobs.put(out / name)
    return extras

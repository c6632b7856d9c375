"""``steptrack track``: track targets through a video from first-frame boxes.

Everything the run needs is checked before any output file is created: the video opens,
the boxes parse and lie on the start frame, the model loads and every output folder is
writable. Rows stream to ``<out>.partial``, renamed to ``<out>`` when the run completes; an
interrupted run leaves the ``.partial`` for ``--resume``.

``--resume`` replays the frames already in the ``.partial`` through the tracker without
writing them (this costs as much as tracking them again, but rebuilds the tracker's memory
exactly), then appends the rest, so the final CSV equals an uninterrupted run's.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .bundle import DEFAULT_MODEL
from .errors import InputError
from .results import FrameResult

log = logging.getLogger(__name__)

VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov", ".m4v", ".mkv")
OVERLAY_PCUTOFF = 0.5  # keypoints below this are drawn hollow when --pcutoff is not given


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``track`` arguments."""
    parser.add_argument("video", metavar="VIDEO", help="video file or folder of images")
    init = parser.add_argument_group("targets (one of)")
    init.add_argument(
        "--box",
        action="append",
        metavar="X,Y,W,H",
        help="a target's box on the start frame (repeat for more targets; ids 0, 1, ...); "
        "write --box=-5,10,40,40 when x is negative",
    )
    init.add_argument(
        "--boxes",
        metavar="FILE",
        help='JSON [{"id": "male", "box": [x, y, w, h], "frame": F}] or CSV id,x,y,w,h',
    )
    init.add_argument(
        "--init", choices=["auto"], help="find the animals on the start frame automatically"
    )
    init.add_argument("--targets", type=int, metavar="N", help="number of animals (--init auto)")
    init.add_argument(
        "--init-frame", type=int, metavar="F", help="frame to auto-initialise on (default: start)"
    )
    parser.add_argument(
        "--model",
        metavar="NAME|DIR",
        help=f"shipped model name or bundle folder (default: {DEFAULT_MODEL})",
    )
    parser.add_argument("--precision", metavar="P", help="graph precision, e.g. fp32 or int8")
    out = parser.add_argument_group("outputs")
    out.add_argument(
        "--out", metavar="CSV", help="tidy tracks CSV (default: ./<video stem>.tracks.csv)"
    )
    out.add_argument("--dlc", metavar="FILE", help="also write DeepLabCut .h5 or .csv")
    out.add_argument("--slp", metavar="FILE", help="also write a SLEAP .slp")
    out.add_argument(
        "--video-out",
        metavar="FILE",
        help=f"also write an overlay video (keypoints under --pcutoff, default {OVERLAY_PCUTOFF}, hollow)",
    )
    parser.add_argument("--start-frame", type=int, metavar="N", help="first frame (default 0)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="track at most N frames")
    parser.add_argument(
        "--pcutoff",
        type=float,
        metavar="P",
        help="write keypoints scoring below P as NaN (scores kept)",
    )
    parser.add_argument("--threads", type=int, metavar="N", help="onnxruntime threads")
    parser.add_argument("--tau", type=float, metavar="T", help="memory-update threshold")
    parser.add_argument(
        "--min-update-interval",
        type=int,
        metavar="N",
        help="at most one memory update every N frames (default: the bundle's)",
    )
    parser.add_argument(
        "--reinit",
        metavar="FILE",
        help='JSON [{"id": ..., "frame": F, "box": [x, y, w, h]}]: restart targets there',
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from <out>.partial (replays finished frames)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


# -- parsing -------------------------------------------------------------------------------


@dataclass
class BoxSpec:
    """A target box as given by the user."""

    target_id: str
    box: np.ndarray  # (4,) xywh
    frame: int | None = None


def _floats(values: Any, what: str) -> np.ndarray:
    try:
        arr = np.array([float(v) for v in values], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected 4 numbers x,y,w,h, got {values!r}") from None
    if arr.shape != (4,):
        raise InputError(f"{what}: expected 4 numbers x,y,w,h, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: box values must be finite numbers")
    return arr


def parse_box_arg(text: str) -> np.ndarray:
    """``'x,y,w,h'`` -> (4,) float array."""
    return _floats(text.replace(" ", "").split(","), f"--box {text!r}")


def _frame_value(value: Any, where: str) -> int | None:
    if value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: frame must be an integer, got {value!r}") from None
    if not f.is_integer() or f < 0:
        raise InputError(f"{where}: frame must be a non-negative integer, got {value!r}")
    return int(f)


def _read_json_list(path: Path, what: str) -> list:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read {what} file ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(data, list) or not data:
        raise InputError(f"{path}: expected a non-empty JSON list of {what} entries")
    return data


def load_boxes_file(path: str | Path) -> list[BoxSpec]:
    """Read ``--boxes``: a JSON list of ``{"id", "box", "frame"?}`` or a CSV ``id,x,y,w,h``.

    Raises:
        InputError: missing file or any malformed entry (one line naming the file).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such boxes file")
    specs: list[BoxSpec] = []
    if p.suffix.lower() == ".csv":
        try:
            with open(p, encoding="utf-8", newline="") as f:
                rows = list(csv.reader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as e:
            raise InputError(f"{p}: cannot read boxes CSV ({e})") from None
        rows = [r for r in rows if any(c.strip() for c in r)]
        if not rows:
            raise InputError(f"{p}: empty boxes CSV (expected header id,x,y,w,h)")
        head = [c.strip().lower() for c in rows[0]]
        need = ["id", "x", "y", "w", "h"]
        if any(c not in head for c in need):
            raise InputError(
                f"{p}: boxes CSV header must be id,x,y,w,h[,frame], got {','.join(head)}"
            )
        if len(rows) < 2:
            raise InputError(f"{p}: boxes CSV has no boxes")
        col = {c: head.index(c) for c in head}
        for n, r in enumerate(rows[1:], start=2):
            where = f"{p}:{n}"
            if len(r) != len(head):
                raise InputError(f"{where}: expected {len(head)} fields, got {len(r)}")
            box = _floats([r[col[c]] for c in "xywh"], where)
            frame = r[col["frame"]].strip() if "frame" in col else ""
            specs.append(BoxSpec(r[col["id"]].strip(), box, _frame_value(frame or None, where)))
    else:
        for n, item in enumerate(_read_json_list(p, "boxes")):
            where = f"{p}: entry {n}"
            if isinstance(item, dict):
                if "box" not in item:
                    raise InputError(f'{where}: missing "box": [x, y, w, h]')
                box = _floats(
                    item["box"] if isinstance(item["box"], list) else [item["box"]], where
                )
                tid = str(item.get("id", n))
                frame = _frame_value(item.get("frame"), where)
            elif isinstance(item, list):
                box, tid, frame = _floats(item, where), str(n), None
            else:
                raise InputError(f'{where}: expected {{"id": ..., "box": [x, y, w, h]}}')
            specs.append(BoxSpec(tid, box, frame))
    ids = [s.target_id for s in specs]
    if any(not i for i in ids):
        raise InputError(f"{p}: every box needs a non-empty id")
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise InputError(f"{p}: duplicate target id(s) {', '.join(dup)}")
    return specs


def load_reinit_file(path: str | Path) -> dict[int, dict[str, np.ndarray]]:
    """Read ``--reinit``: JSON ``[{"id", "frame", "box"}]`` -> {frame: {id: xywh}}."""
    p = Path(path)
    out: dict[int, dict[str, np.ndarray]] = {}
    for n, item in enumerate(_read_json_list(p, "reinit")):
        where = f"{p}: entry {n}"
        if not isinstance(item, dict) or not {"id", "frame", "box"} <= set(item):
            raise InputError(f'{where}: expected {{"id": ..., "frame": F, "box": [x, y, w, h]}}')
        box = _floats(item["box"] if isinstance(item["box"], list) else [item["box"]], where)
        frame = _frame_value(item["frame"], where)
        assert frame is not None
        out.setdefault(frame, {})[str(item["id"])] = box
    return out


def check_box(spec: BoxSpec, width: int, height: int, frame: int) -> None:
    """A positive-size box that overlaps the frame, else InputError naming the target."""
    x, y, w, h = spec.box
    name = f"box of target {spec.target_id!r} ({x:g},{y:g},{w:g},{h:g})"
    if w <= 0 or h <= 0:
        raise InputError(f"{name} must have a positive width and height")
    if x >= width or y >= height or x + w <= 0 or y + h <= 0:
        raise InputError(f"{name} lies outside the {width}x{height} start frame {frame}")


def check_writable(path: Path, what: str) -> None:
    """The output's folder exists and accepts a new file; nothing is left behind."""
    if path.is_dir():
        raise InputError(f"{path}: {what} path is a folder")
    parent = path.parent
    if not parent.is_dir():
        raise InputError(f"{path}: {what} folder {parent} does not exist")
    try:
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".steptrack-check-"):
            pass
    except OSError as e:
        raise InputError(f"{path}: cannot write the {what} there ({e.strerror})") from None


def default_out(video: Path) -> Path:
    """``./<video stem>.tracks.csv`` in the current folder."""
    stem = video.name if video.is_dir() else video.stem
    return Path.cwd() / f"{stem}.tracks.csv"


# -- the plan: everything validated, nothing written --------------------------------------


@dataclass
class Plan:
    """A fully validated run."""

    reader: Any
    bundle: Any
    tracker: Any
    ids: list[str]
    boxes: np.ndarray  # (T, 4) xywh
    start: int
    out: Path
    dlc: Path | None
    slp: Path | None
    video_out: Path | None
    pcutoff: float | None
    reinit: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    resume_after: int | None = None  # last frame already in the .partial
    quiet: bool = False


def _validate_numbers(args: argparse.Namespace) -> None:
    if args.start_frame is not None and args.start_frame < 0:
        raise InputError(f"--start-frame must be >= 0, got {args.start_frame}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.pcutoff is not None and not 0.0 <= args.pcutoff <= 1.0:
        raise InputError(f"--pcutoff must be between 0 and 1, got {args.pcutoff}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be >= 1, got {args.threads}")
    if args.tau is not None and not 0.0 <= args.tau <= 1.0:
        raise InputError(f"--tau must be between 0 and 1, got {args.tau}")
    given = [
        n for n, v in (("--box", args.box), ("--boxes", args.boxes), ("--init", args.init)) if v
    ]
    if len(given) != 1:
        raise InputError(
            "give the targets with exactly one of --box, --boxes or --init auto"
            + (f" (got {' and '.join(given)})" if given else "")
        )
    if args.init and (args.targets is None or args.targets < 1):
        raise InputError("--init auto needs --targets N (N >= 1)")
    if not args.init and (args.targets is not None or args.init_frame is not None):
        raise InputError("--targets and --init-frame go with --init auto")


def prepare(args: argparse.Namespace) -> Plan:
    """Validate every input and output; raises InputError/BundleError, creates no file."""
    from . import bundle as bundles
    from .io.video import VideoReader

    _validate_numbers(args)
    video = Path(args.video)

    specs: list[BoxSpec] | None = None
    if args.box:
        specs = [BoxSpec(str(i), parse_box_arg(b)) for i, b in enumerate(args.box)]
    elif args.boxes:
        specs = load_boxes_file(args.boxes)

    start = args.start_frame
    if specs is not None:
        frames = {s.frame for s in specs if s.frame is not None}
        if len(frames) > 1:
            raise InputError(f"{args.boxes}: boxes are for different frames {sorted(frames)}")
        if frames:
            (bf,) = frames
            if start is None:
                start = bf
            elif bf != start:
                raise InputError(
                    f"{args.boxes}: boxes are for frame {bf} but --start-frame is {start}"
                )
    if args.init and args.init_frame is not None:
        if start is not None and start != args.init_frame:
            raise InputError(f"--init-frame {args.init_frame} and --start-frame {start} differ")
        start = args.init_frame
    start = 0 if start is None else int(start)

    reader = VideoReader(video, start_frame=start, max_frames=args.max_frames)
    try:
        if specs is not None:
            for s in specs:
                check_box(s, reader.width, reader.height, start)
        out = Path(args.out) if args.out else default_out(video)
        dlc = Path(args.dlc) if args.dlc else None
        slp = Path(args.slp) if args.slp else None
        video_out = Path(args.video_out) if args.video_out else None
        _check_outputs(video, out, dlc, slp, video_out)

        bundle = bundles.load(args.model or bundles.DEFAULT_MODEL)
        precision = args.precision or bundle.spec.default_precision
        if precision not in bundle.spec.files:
            raise InputError(
                f"model {bundle.name!r} has no {precision!r} precision "
                f"(has: {', '.join(bundle.spec.files)})"
            )
        if specs is None:
            from .autoinit import find_targets

            boxes = np.asarray(
                find_targets(
                    str(video), int(args.targets), init_frame=start, box_rule=bundle.spec.box_rule
                ),
                dtype=np.float64,
            ).reshape(-1, 4)
            specs = [BoxSpec(str(i), b) for i, b in enumerate(boxes)]
            for s in specs:
                check_box(s, reader.width, reader.height, start)
        ids = [s.target_id for s in specs]

        reinit: dict[int, dict[str, np.ndarray]] = {}
        if args.reinit:
            reinit = load_reinit_file(args.reinit)
            for frame, boxes_at in reinit.items():
                if frame <= start:
                    raise InputError(
                        f"{args.reinit}: reinit frame {frame} is not after the start frame {start}"
                    )
                for tid, b in boxes_at.items():
                    if tid not in ids:
                        raise InputError(
                            f"{args.reinit}: unknown target id {tid!r} (targets: {', '.join(ids)})"
                        )
                    check_box(BoxSpec(tid, b), reader.width, reader.height, frame)

        from .io.tracks import partial_path

        resume_after = None
        part = partial_path(out)
        if args.resume:
            if part.exists():
                resume_after = _check_partial(part, ids, bundle.spec.keypoints, start, reader)
            else:
                log.debug("no %s to resume; starting from the beginning", part)

        from .tracker import Tracker

        tracker = Tracker(bundle, threads=args.threads, tau=args.tau, precision=precision,
                          min_update_interval=args.min_update_interval)
    except BaseException:
        reader.close()
        raise
    return Plan(
        reader=reader,
        bundle=bundle,
        tracker=tracker,
        ids=ids,
        boxes=np.stack([s.box for s in specs]),
        start=start,
        out=out,
        dlc=dlc,
        slp=slp,
        video_out=video_out,
        pcutoff=args.pcutoff,
        reinit=reinit,
        resume_after=resume_after,
        quiet=bool(args.quiet),
    )


def _check_outputs(
    video: Path, out: Path, dlc: Path | None, slp: Path | None, video_out: Path | None
) -> None:
    from .io.dlc import check_dlc_path
    from .io.slp import check_slp_path

    if out.suffix.lower() != ".csv":
        raise InputError(f"{out}: the tracks output must end in .csv")
    named = [
        ("tracks CSV", out),
        ("DeepLabCut output", dlc),
        ("SLEAP output", slp),
        ("overlay video", video_out),
    ]
    seen: dict[Path, str] = {video.resolve(): "input video"}
    for what, p in named:
        if p is None:
            continue
        key = p.resolve()
        if key in seen:
            raise InputError(f"{p}: the {what} would overwrite the {seen[key]}")
        seen[key] = what
    if dlc is not None:
        check_dlc_path(dlc)
    if slp is not None:
        check_slp_path(slp)
    if video_out is not None and video_out.suffix.lower() not in VIDEO_OUT_SUFFIXES:
        raise InputError(f"{video_out}: overlay video must end in {', '.join(VIDEO_OUT_SUFFIXES)}")
    for what, p in named:
        if p is not None:
            check_writable(p, what)


def _check_partial(part: Path, ids: list[str], keypoints, start: int, reader) -> int | None:
    """Truncate a ``.partial`` to whole frames and check it belongs to this run."""
    from .io.tracks import header, last_complete_frame, read_tracks

    with open(part, encoding="utf-8", newline="") as f:
        first = f.readline()
    if first.rstrip("\r\n") != ",".join(header(keypoints)):
        raise InputError(f"{part}: written with other keypoints; delete it or drop --resume")
    last = last_complete_frame(part, len(ids))
    if last is None:
        return None
    t = read_tracks(part)
    if t.target_ids != ids:
        raise InputError(
            f"{part}: has targets {', '.join(t.target_ids)}, this run {', '.join(ids)}; "
            "delete it or drop --resume"
        )
    if int(t.frames[0]) != start:
        raise InputError(
            f"{part}: starts at frame {int(t.frames[0])}, this run at {start}; "
            "pass the same --start-frame or drop --resume"
        )
    expected = reader.expected_frames
    if expected is not None and last >= start + expected:
        raise InputError(f"{part}: has frames up to {last}, past this run's last frame")
    return last


# -- the run -----------------------------------------------------------------------------


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt so a killed run still flushes its .partial."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@dataclass
class Summary:
    """Counters for the closing log line."""

    frames: int = 0
    tracked: int = 0
    failed: int = 0
    target_frames: int = 0
    updates: int = 0
    lost: int = 0
    seconds: float = 0.0

    def add(self, res: FrameResult | None) -> None:
        self.frames += 1
        if res is None:
            self.failed += 1
            return
        self.tracked += 1
        for t in res.targets:
            self.target_frames += 1
            self.updates += int(bool(t.memory_updated))
            self.lost += int(bool(t.lost))


def execute(plan: Plan) -> int:
    """Run the validated plan; returns the exit status."""
    from tqdm import tqdm

    from .io.tracks import TracksWriter, partial_path
    from .overlay import OverlayWriter, draw_frame, placeholder_frame

    logging.getLogger("steptrack").setLevel(logging.WARNING if plan.quiet else logging.INFO)
    reader, tracker = plan.reader, plan.tracker
    spec = plan.bundle.spec
    resume_after = plan.resume_after
    if resume_after is not None:
        log.info(
            "resuming after frame %d: replaying %d finished frame(s) without writing",
            resume_after,
            resume_after - plan.start + 1,
        )
    overlay = None
    if plan.video_out is not None:
        try:
            overlay = OverlayWriter(plan.video_out, reader.fps, (reader.width, reader.height))
        except BaseException:
            reader.close()
            raise
    try:
        writer = TracksWriter(
            plan.out, spec.keypoints, resume=resume_after is not None, pcutoff=plan.pcutoff
        )
    except BaseException:
        reader.close()
        if overlay is not None:
            overlay.close(success=False)
        raise
    success = False
    stats = Summary()
    pending: dict[str, np.ndarray] = {}
    reinit = dict(plan.reinit)
    draw_cut = plan.pcutoff if plan.pcutoff is not None else OVERLAY_PCUTOFF
    bar = tqdm(
        total=reader.expected_frames,
        disable=plan.quiet,
        unit="frame",
        file=sys.stderr,
        mininterval=0.5,
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    last_index = None
    try:
        with _sigterm_as_interrupt():
            for index, frame in reader:
                last_index = index
                for f in [f for f in reinit if f <= index]:
                    pending.update(reinit.pop(f))
                if index == plan.start:
                    if frame is None:
                        raise InputError(f"{reader.path}: start frame {index} failed to decode")
                    res: FrameResult | None = tracker.init(frame, plan.boxes, ids=plan.ids)
                elif frame is None:
                    res = None  # flagged rows; the tracker is not stepped
                else:
                    if pending:
                        tracker.reinit(frame, pending)
                        pending = {}
                    res = tracker.step(frame)
                if resume_after is None or index > resume_after:
                    writer.write(index, res, plan.ids)
                if overlay is not None:
                    img = (
                        placeholder_frame(reader.width, reader.height, index)
                        if frame is None
                        else draw_frame(frame, res, index, spec.skeleton, draw_cut)
                    )
                    overlay.write(img)
                stats.add(res)
                bar.update(1)
        if resume_after is not None and (last_index is None or last_index < resume_after):
            raise InputError(f"{reader.path}: ended before frame {resume_after} of the .partial")
        success = True
    finally:
        bar.close()
        reader.close()
        if overlay is not None:
            overlay.close(success=success)
        writer.close(success=success)
        if not success:
            log.warning(
                "stopped; %s keeps the finished frames: rerun with --resume to continue",
                partial_path(plan.out),
            )
    stats.seconds = time.perf_counter() - t0
    for f in sorted(reinit):
        log.warning("reinit at frame %d was never reached", f)
    if pending:
        log.warning("reinit of %s never applied (no decodable frame followed)", ", ".join(pending))
    outputs = [str(plan.out)]
    if plan.dlc is not None or plan.slp is not None:
        outputs += _write_extras(plan)
    if overlay is not None:
        outputs.append(str(overlay.path))
    _log_summary(plan, stats, outputs)
    return 0


def _write_extras(plan: Plan) -> list[str]:
    """DLC / SLEAP files, made from the finished tracks CSV (so --resume needs no state)."""
    from .io.tracks import read_tracks

    t = read_tracks(plan.out)
    done = []
    if plan.dlc is not None:
        from .io.dlc import scorer_name, write_dlc

        write_dlc(
            plan.dlc,
            t.frames,
            t.keypoints,
            t.target_ids,
            t.keypoint_names,
            scorer_name(plan.bundle.name),
        )
        done.append(str(plan.dlc))
    if plan.slp is not None:
        from .io.slp import write_slp

        write_slp(
            plan.slp,
            t.frames,
            t.keypoints,
            t.box_score,
            t.target_ids,
            t.keypoint_names,
            plan.bundle.spec.skeleton,
            plan.reader.path,
            skeleton_name=plan.bundle.name,
        )
        done.append(str(plan.slp))
    return done


def _log_summary(plan: Plan, s: Summary, outputs: list[str]) -> None:
    fps = s.frames / s.seconds if s.seconds > 0 else math.nan
    rate = s.updates / s.target_frames if s.target_frames else 0.0
    log.info(
        "%d frames x %d targets in %.1f s (%.1f FPS); memory updates %.1f%%; "
        "lost %d target-frames; %d frame(s) failed to decode",
        s.frames,
        len(plan.ids),
        s.seconds,
        fps,
        100.0 * rate,
        s.lost,
        s.failed,
    )
    log.info("wrote %s", ", ".join(outputs))


def run(args: argparse.Namespace) -> int:
    """Entry point of ``steptrack track``."""
    plan = prepare(args)
    return execute(plan)

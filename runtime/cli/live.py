"""``steptrack live SOURCE --boxes FILE --out DIR``: track a camera or stream as it runs.

SOURCE is a camera index or device (``0``, ``/dev/video0``), a GenICam camera
(``genicam:``, ``genicam:ID``, ``genicam:serial=SERIAL``: docs/cameras.md), a stream URL (rtsp://,
http://, udp://, tcp://) or a video file (``--realtime`` paces it at its frame rate). Rows go
to ``DIR/<UTC start>.tracks.csv`` segments; Ctrl-C, SIGTERM or SIGHUP ends the run after the
frame in hand, with the open segment finished (exit 0). See :mod:`steptrack.live`.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from ..errors import InputError
from .camera_args import add_camera_arguments, camera_opener
from .common import log_level, option_names
from .tracker_args import add_settings, option_of_setting, settings_of

_UNITS = {"": 1.0, "s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(text: str, option: str) -> float:
    """``90``, ``90s``, ``5m``, ``1.5h``, ``2d`` -> seconds (> 0); InputError otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(s|m|min|h|d|)\s*", str(text))
    if not m or float(m.group(1)) <= 0:
        raise InputError(f"{option} {text}: expected a time like 90s, 5m or 1h")
    return float(m.group(1)) * _UNITS[m.group(2)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``live`` arguments."""
    parser.add_argument(
        "source",
        metavar="SOURCE",
        help="camera index or device, genicam:[ID|serial=SERIAL], stream URL, or video "
        "file (--realtime)",
    )
    init = parser.add_argument_group("targets (one of)")
    init.add_argument(
        "--box",
        action="append",
        metavar="X,Y,W,H",
        help="a target's box on the first frame (repeat; ids 0, 1, ...)",
    )
    init.add_argument("--boxes", metavar="FILE", help="boxes JSON or CSV (as steptrack track)")
    init.add_argument(
        "--init",
        choices=["auto", "page"],
        help="auto: watch a static camera --init-seconds, then box the animals; page: draw "
        "the boxes on the live frame on the status page (--serve; a token is printed)",
    )
    init.add_argument(
        "--targets", type=int, metavar="N", help="number of animals (--init auto; --init page)"
    )
    init.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its snapshot (same ids); with "
        "boxes or --init auto, start with those when there is none (one command "
        "line for a service that restarts)",
    )
    parser.add_argument("--out", metavar="DIR", required=True, help="folder for the segments")
    parser.add_argument("--model", metavar="NAME|DIR", help="model bundle (default: flies)")
    parser.add_argument("--precision", metavar="P", help="graph precision, e.g. fp32 or int8")
    parser.add_argument("--threads", type=int, metavar="N", help="onnxruntime threads")
    add_settings(parser, skip=("threads",))  # the tracker's options, as steptrack track's
    parser.add_argument(
        "--segment", default="1h", metavar="T", help="segment length (1h; at least 1s)"
    )
    parser.add_argument("--duration", metavar="T", help="stop after T of capture (e.g. 60s)")
    parser.add_argument("--realtime", action="store_true", help="pace a video file at its fps")
    parser.add_argument("--wait-for-source", action="store_true",
                        help="a camera or stream down at start is retried until it opens "
                             "(always with --resume)")  # fmt: skip
    parser.add_argument("--loop", action="store_true", help="start a video file again at its end")
    parser.add_argument(
        "--queue",
        type=int,
        default=2,
        metavar="N",
        help="frames waiting for the tracker at most (2; 1 to 64)",
    )
    parser.add_argument(
        "--drop",
        choices=["oldest", "newest", "none"],
        default="oldest",
        help="which frame to drop when the queue is full (oldest); none: the "
        "reader waits (files, TCP streams: every frame tracked, late)",
    )
    parser.add_argument(
        "--publish",
        action="append",
        metavar="udp://HOST:PORT",
        default=[],
        help="send one JSON datagram per frame there (repeatable)",
    )
    parser.add_argument(
        "--processor",
        action="append",
        metavar="MODULE:CLASS",
        default=[],
        help="call CLASS().process(result, frame) on every frame (repeatable)",
    )
    parser.add_argument(
        "--triggers",
        metavar="RULES.toml",
        help="rules on the pose that fire serial / ZeroMQ / LSL outputs (docs/closed-loop.md)",
    )
    predict = parser.add_mutually_exclusive_group()
    predict.add_argument(
        "--predict-ms",
        type=float,
        metavar="N",
        help="triggers, publishers and processors see the pose predicted N ms past capture",
    )
    predict.add_argument(
        "--predict",
        choices=["auto"],
        help="auto: predicted to the moment of sending (each frame's capture -> pose time)",
    )
    parser.add_argument(
        "--predict-model",
        choices=["velocity", "kalman"],
        default="kalman",
        help="a constant-velocity Kalman filter per keypoint, or the last two poses' "
        "velocity (kalman)",
    )
    parser.add_argument(
        "--serve", metavar="[HOST:]PORT", help="status page (binds 127.0.0.1 unless HOST is given)"
    )
    parser.add_argument("--dlc", choices=["h5", "csv"], help="a DeepLabCut file per segment")
    parser.add_argument("--slp", action="store_true", help="a SLEAP file per finished segment")
    parser.add_argument(
        "--record-video",
        action="store_true",
        help="an MP4 (mp4v) beside each segment: its frame k is the row frame "
        "k (dropped frames too; gap rows black)",
    )
    parser.add_argument(
        "--init-seconds",
        default="10s",
        metavar="T",
        help="how long --init auto watches the scene (10s)",
    )
    parser.add_argument(
        "--snapshot-every",
        default="5s",
        metavar="T",
        help="how often the targets are snapshotted for --resume (5s)",
    )
    parser.add_argument(
        "--no-box-check",
        action="store_true",
        help="start even when a given box holds no animal on the first frame (refused by "
        "default: stale boxes)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    add_camera_arguments(parser)


def options_from(args: argparse.Namespace) -> object:
    """The checked :class:`~steptrack.live.LiveOptions` of the arguments."""
    from ..io.boxes import BoxSpec, load_boxes_file, parse_box
    from ..live import CaptureConfig, LiveOptions

    given = sum(bool(v) for v in (args.box, args.boxes, args.init))
    if given > 1 or (given == 0 and not args.resume):
        raise InputError("give one of --box, --boxes or --init auto|page (with --resume: used "
                         "when there is no run to resume), or --resume alone")  # fmt: skip
    if args.init == "auto" and (args.targets is None or args.targets < 1):
        raise InputError("--init auto needs --targets N (N >= 1)")
    if args.init == "page" and args.serve is None:
        raise InputError("--init page needs --serve [HOST:]PORT (the page the boxes are "
                         "drawn on)")  # fmt: skip
    if args.init == "page" and args.targets is not None and args.targets < 1:
        raise InputError("--init page --targets N: N >= 1")
    boxes: list[BoxSpec] = []
    if args.boxes:
        boxes = load_boxes_file(args.boxes)
    elif args.box:
        boxes = [
            BoxSpec(str(i), parse_box(b.split(","), f"--box {b}")) for i, b in enumerate(args.box)
        ]
    from ..checks import check_target_count
    from ..live.options import MAX_QUEUE, MIN_SEGMENT_S

    check_target_count(len(boxes), args.boxes or "--box")
    if args.init and args.targets is not None:
        check_target_count(args.targets, "--targets")
    if not 1 <= args.queue <= MAX_QUEUE:
        raise InputError(f"--queue must be between 1 and {MAX_QUEUE} frames, got {args.queue}")
    segment_s = parse_duration(args.segment, "--segment")
    if segment_s < MIN_SEGMENT_S:
        raise InputError(
            f"--segment {args.segment}: segments are at least {MIN_SEGMENT_S:g} s "
            "long (each is a file, and finishing one rewrites live.json)"
        )
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be >= 1, got {args.threads}")
    if args.realtime and not Path(args.source).is_file():
        raise InputError(f"--realtime paces a video file; {args.source} is not one")
    duration = parse_duration(args.duration, "--duration") if args.duration is not None else None
    capture = CaptureConfig(queue_size=args.queue, drop=args.drop, realtime=args.realtime,
                            loop=args.loop, duration_s=duration)  # fmt: skip
    if args.serve is not None:
        from ..live.status import parse_serve

        parse_serve(args.serve)
    if args.dlc:  # a missing optional dependency fails now, not at the first segment
        from ..io.dlc import check_dlc_path

        check_dlc_path(f"segment.{args.dlc}")
    if args.slp:
        from ..io.slp import check_slp_path

        check_slp_path("segment.slp")
    if args.publish:
        from ..live.publish import parse_udp

        for url in args.publish:
            parse_udp(url)
    triggers = None
    if args.triggers:  # a bad rule or a missing extra fails now, before the model loads
        from ..live.outputs import check_outputs
        from ..live.rules import load_rules

        check_outputs(load_rules(args.triggers))
        triggers = Path(args.triggers)
    predict = None
    if args.predict_ms is not None or args.predict:
        from ..live.predict import PredictConfig

        if not (triggers or args.publish or args.processor):
            raise InputError("--predict-ms / --predict moves the pose that --triggers, "
                             "--publish and --processor see (the rows keep the measured "
                             "one): give one of them")  # fmt: skip
        predict = PredictConfig(args.predict_ms, args.predict_model)
    opener = camera_opener(args, args.source)  # a genicam: source's settings
    auto_seconds = parse_duration(args.init_seconds, "--init-seconds")
    snapshot_s = parse_duration(args.snapshot_every, "--snapshot-every")
    with option_names(option_of_setting()):  # a bad tracker setting is named as its option
        return LiveOptions(
            source=args.source, out_dir=Path(args.out), boxes=tuple(boxes), model=args.model,
            precision=args.precision, threads=args.threads, capture=capture,
            segment_s=segment_s, publish=tuple(args.publish),
            processors=tuple(args.processor), serve=args.serve, dlc=args.dlc, slp=args.slp,
            resume=args.resume, auto_targets=args.targets if args.init == "auto" else None,
            page=args.init == "page", page_targets=args.targets if args.init == "page" else None,
            check_boxes=not args.no_box_check,
            auto_seconds=auto_seconds, snapshot_s=snapshot_s, quiet=args.quiet,
            record_video=args.record_video, wait_for_source=args.wait_for_source,
            settings=settings_of(args), triggers=triggers, predict=predict,
            **({"opener": opener} if opener else {}),
        )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Entry point of ``steptrack live``; 0 when the run ended (time up, stopped, source ended)."""
    from ..live import run_live

    log_level(bool(args.quiet))
    options = options_from(args)
    run_live(options)  # type: ignore[arg-type]
    return 0

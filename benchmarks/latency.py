"""Latency of ``steptrack live``: capture -> pose and -> publish p50/p95/p99, drops, CPU.

A video file paced at 25 and 30 fps stands in for a camera (``CaptureConfig(realtime=True,
pace_fps=...)``, looping), with 1, 2 and 4 targets: the demo fly clip (784 x 800, two
flies; 1 target = fly0 only) and, for 4, the clip side by side with itself 75 frames later
(1568 x 800, four flies; the right half's boxes come from tracking the clip to frame 75).
``--loop bounce`` (default) plays the clip forward then backward, so the loop never makes
the flies jump, as a camera would not; ``--loop restart`` plays it forward only, and every
6 s both flies jump back to their first positions and are re-acquired (the worst case of a
re-acquisition every 150 frames). ``lost %``: tracked frames with a target lost.
Each run publishes every frame over UDP to a local socket. With ``--serial``, each run also
has a ``--triggers`` rule that holds on every tracked frame (any target's box inside the
image, ``fire = "hold"``) writing 2 bytes to a serial port: one end of a pseudo-terminal
pair, whose other end a reader thread here stamps as the bytes arrive; ``serial ms`` is
that arrival minus the frame's capture time (the same monotonic clock), matched in order
to the rows whose ``trigger`` column names the rule. The first ``--warmup`` seconds
(model start, first frames) are left out of the numbers. CPU is this process's user +
system time over the wall time, in cores. The load average before and after each run is
recorded: the machine is shared. ``--reuse on|off``: the change test (``TrackerConfig.reuse``:
a still target reuses its last computed outputs) on or off (default: the bundle's setting);
``reused %`` is the share of tracked target-frames that reused. ``--split on|off``: several
targets as slices at once (``LiveOptions.split``, runtime/model/session.py SplitGraph; the
default, as ``steptrack live`` runs) or one call for all; ``both`` alternates them.
``--repeat N`` runs every row N times (with ``both``: off then on, on then off, ...), a
series in which this shared machine's drift shows.

``--clip groups``: 4 and 8 targets on the four-fly clip of the validation frames
(benchmarks/groups_clip.py, 1024 x 1024, 600 frames, boxes from its labels): 4 = the clip,
8 = the clip beside itself rotated by 180 degrees (2048 x 1024). The clip plays forward
only (24 s: a run of up to 24 s, warm-up included, never wraps).

``--soak``: one looping run of ``--frames`` frames paced at ``--soak-fps`` (25; 0:
unpaced), drop-oldest queue (``--soak-drop none``: every frame tracked), 5 min segments,
UDP on, ``--soak-targets`` flies; RSS sampled every ``--sample-s`` seconds; growth after
warm-up (the first 10% of the run).

    python benchmarks/latency.py --json benchmarks/results/latency.json \
        --md benchmarks/results/latency.md
    python benchmarks/latency.py --clip groups --targets 4 8 --json OUT --md OUT
    python benchmarks/latency.py --soak --frames 100000 --json benchmarks/results/latency_soak.json
    python benchmarks/latency.py --fps 25 --targets 1 2 --serial \
        --json benchmarks/results/latency_serial.json --md benchmarks/results/latency_serial.md
"""

from __future__ import annotations

import csv
import json
import os
import resource
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import steptrack
from _common import machine, parser, write_json
from steptrack.io.boxes import BoxSpec, load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live

DATA = Path(steptrack.__file__).parent / "data"
CLIP, BOXES = DATA / "demo_flies.mp4", DATA / "demo_flies_boxes.json"


def loop_clips(
    folder: Path,
    four: bool,
    bounce: bool = True,
) -> dict[int, tuple[Path, list[BoxSpec]]]:
    """The looped clip by target count, with its first-frame boxes (1 target: fly0 only).

    ``bounce``: played forward then backward, a seamless loop (a camera stand-in whose
    animals never jump); else forward only, so every 6 s both flies jump back to where the
    clip starts and are re-acquired. With ``four``, the loop beside itself 75 frames later
    (4 flies)."""
    import cv2
    from steptrack.geometry import xyxy_to_xywh
    from steptrack.io.video import VideoReader

    with VideoReader(CLIP) as reader:
        frames = [f for _, f in reader if f is not None]
    seq = frames + frames[-2:0:-1] if bounce else frames  # bounce: 149, 148, ..., 1, 0: no jump
    specs = load_boxes_file(BOXES)
    w = frames[0].shape[1]

    def write(name: str, images) -> Path:
        path = folder / name
        out = cv2.VideoWriter(
            str(path),
            cv2.VideoWriter_fourcc(*"mp4v"),
            25.0,
            (images[0].shape[1], images[0].shape[0]),
        )
        for im in images:
            out.write(im)
        out.release()
        return path

    two = write("loop.mp4", seq)
    clips = {1: (two, specs[:1]), 2: (two, specs)}
    if four:
        tr = steptrack.Tracker(steptrack.load("flies"))
        res = tr.init(seq[0], np.stack([s.box for s in specs]), ids=["fly0", "fly1"])
        for f in seq[1:76]:
            res = tr.step(f)
        right = [
            BoxSpec(f"fly{2 + i}", xyxy_to_xywh(t.box_xyxy) + [w, 0, 0, 0])
            for i, t in enumerate(res.targets)
        ]
        n = len(seq)
        clips[4] = (
            write("four_flies.mp4", [np.hstack([seq[i], seq[(i + 75) % n]]) for i in range(n)]),
            [*specs, *right],
        )
    return clips


def group_clips(folder: Path) -> dict[int, tuple[Path, list[BoxSpec]]]:
    """The four-fly clip (4 targets) and it beside itself rotated (8), with first-frame boxes."""
    import cv2
    import groups_clip as G
    from steptrack.geometry import xyxy_to_xywh
    from steptrack.io.video import VideoReader

    split = G.SPLITS["val"]
    four = G.write(split) / "clip.mp4"
    first = G.boxes(G.keypoints(split))[0]
    w, h = 1024, 1024
    rot = np.stack([w - 1 - first[:, 2], h - 1 - first[:, 3], w - 1 - first[:, 0],
                    h - 1 - first[:, 1]], axis=1) + [w, 0, w, 0]  # fmt: skip
    specs = [BoxSpec(f"fly{i}", xyxy_to_xywh(b)) for i, b in enumerate([*first, *rot])]
    eight = folder / "eight_flies.mp4"
    out = cv2.VideoWriter(str(eight), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (2 * w, h))
    with VideoReader(four) as reader:
        for _, f in reader:
            if f is not None:
                out.write(np.hstack([f, cv2.rotate(f, cv2.ROTATE_180)]))
    out.release()
    return {4: (four, specs[:4]), 8: (eight, specs)}


class Listener:
    """A UDP socket on 127.0.0.1 that counts the datagrams it receives."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.received = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.sock.getsockname()[1]}"

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.sock.recv(65536)
                self.received += 1
            except TimeoutError:
                continue

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sock.close()


SERIAL_RULES = """
[outputs.port]
serial = "{tty}"

[[rules]]
name = "every"
point = "box"
inside = {{ rect = [-100000, -100000, 100000, 100000] }}
fire = "hold"
outputs = ["port"]
payload = "T\\n"
"""


class PtyReader:
    """The far end of a pseudo-terminal pair: stamps each payload (a line) as it arrives."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.arrived: list[float] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def tty(self) -> str:
        return os.ttyname(self.slave)

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if not ready:
                continue
            data = os.read(self.master, 4096)
            now = time.monotonic()
            self.arrived += [now] * data.count(b"\n")

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def pct(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "p99": None}
    return {f"p{q}": round(float(np.percentile(values, q)), 1) for q in (50, 95, 99)}


def measure(
    clip: Path,
    boxes: list[BoxSpec],
    fps: float,
    seconds: float,
    warmup: float,
    serial: bool = False,
    settings: dict[str, Any] | None = None,
    split: bool = True,
) -> dict[str, Any]:
    """One paced run (``settings``: tracker settings); latencies and drops from its rows
    after the warm-up."""
    with tempfile.TemporaryDirectory() as tmp:
        udp = Listener()
        pty = rules = None
        if serial:
            pty = PtyReader()
            rules = Path(tmp) / "rules.toml"
            rules.write_text(SERIAL_RULES.format(tty=pty.tty))
        opts = LiveOptions(
            source=str(clip), out_dir=Path(tmp) / "run", boxes=tuple(boxes), quiet=True,
            capture=CaptureConfig(realtime=True, loop=True, pace_fps=fps, queue_size=2,
                                  duration_s=seconds + warmup),
            publish=(udp.url,), segment_s=3600.0, triggers=rules,
            settings=dict(settings or {}), split=split,
        )  # fmt: skip
        load0 = os.getloadavg()[0]
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        summary = run_live(opts)
        r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        udp.close()
        all_rows: list[dict[str, str]] = []  # one per frame and target
        for p in sorted((Path(tmp) / "run").glob("*.tracks.csv")):
            with open(p, newline="") as f:
                all_rows += list(csv.DictReader(f))
        rows = all_rows[:: len(boxes)]  # one row per frame
        record = json.loads((Path(tmp) / "run" / "live.json").read_text())
    start = float(rows[0]["capture_s"]) + warmup
    kept = [r for r in rows if float(r["capture_s"]) >= start]
    tracked = [r for r in kept if r["dropped"] == "0" and r["gap"] == "0"]
    lost = {
        r["frame"]
        for r in all_rows
        if r["lost"] == "1" and float(r["capture_s"]) >= start and r["dropped"] == "0"
    }
    cpu = (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / (t1 - t0)
    frame_set = {r["frame"] for r in tracked}
    target_rows = [r for r in all_rows if r["frame"] in frame_set]
    reused = sum(r.get("reused") == "1" for r in target_rows)
    extra: dict[str, Any] = {}
    if pty is not None:
        fired = [r for r in rows if r.get("trigger")]
        deadline = time.monotonic() + 10.0  # the last bytes may still be on their way
        while len(pty.arrived) < len(fired) and time.monotonic() < deadline:
            time.sleep(0.05)
        pty.close()
        late = [(a - float(r["capture_s"])) * 1000.0 for a, r in zip(pty.arrived, fired)
                if float(r["capture_s"]) >= start]  # fmt: skip
        out = record["runs"][-1]["triggers"]["outputs"]["port"]
        extra = {"serial_ms": pct(late), "serial_writes": len(pty.arrived),
                 "serial_expected": len(fired), "serial_errors": out["errors"],
                 "serial_sent_ms_sink": {"p50": out["sent_p50_ms"], "p95": out["sent_p95_ms"]}}  # fmt: skip
    return {**extra,
        "fps": fps, "targets": len(boxes), "frames": len(kept), "tracked": len(tracked),
        "dropped_pct": round(100.0 * (len(kept) - len(tracked)) / max(1, len(kept)), 2),
        "dropped_pct_all": round(100.0 * summary.dropped / max(1, summary.captured), 2),
        "lost_pct": round(100.0 * len(lost) / max(1, len(tracked)), 2),
        "reused_pct": round(100.0 * reused / max(1, len(target_rows)), 2),
        "pose_ms": pct([float(r["pose_ms"]) for r in tracked]),
        "publish_ms": pct([float(r["publish_ms"]) for r in tracked]),
        "datagrams": udp.received, "datagrams_expected": summary.stats.frames,
        "cpu_cores": round(cpu, 2), "loadavg_before": round(load0, 2),
        "loadavg_after": round(os.getloadavg()[0], 2),
    }  # fmt: skip


def table(results: list[dict[str, Any]]) -> str:
    serial = any("serial_ms" in r for r in results)
    series = any("run" in r for r in results)  # --repeat / --split both: which run
    head = (("| run | split " if series else "")
            + "| fps | targets | frames | dropped % | lost % | pose p50 / p95 / p99 ms | "
            "publish p50 / p95 / p99 ms | " + ("serial p50 / p95 / p99 ms | " if serial else "")
            + "CPU cores | load avg |\n" + ("|---|---" if series else "")
            + "|---|---|---|---|---|---|---|"
            + ("---|" if serial else "") + "---|---|\n")  # fmt: skip
    lines = []
    for r in results:
        p, q = r["pose_ms"], r["publish_ms"]
        s = r.get("serial_ms")
        cell = f"{s['p50']} / {s['p95']} / {s['p99']} | " if s else ""
        lines.append((f"| {r['run']} | {r['split']} " if series else "")
                     + f"| {r['fps']:g} | {r['targets']} | {r['frames']} | {r['dropped_pct']} | "
                     f"{r.get('lost_pct', '-')} | "
                     f"{p['p50']} / {p['p95']} / {p['p99']} | {q['p50']} / {q['p95']} / "
                     f"{q['p99']} | {cell}{r['cpu_cores']} | {r['loadavg_before']} -> "
                     f"{r['loadavg_after']} |")  # fmt: skip
    return head + "\n".join(lines) + "\n"


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(
    clip: Path,
    boxes: list[BoxSpec],
    frames: int,
    sample_s: float,
    fps: float | None,
    drop: str = "oldest",
    seconds: float | None = None,
) -> dict[str, Any]:
    """One long looping run of ``clip`` (paced at ``fps``, None: unpaced; at most
    ``seconds``); RSS over time."""
    samples: list[tuple[float, float]] = []
    stop = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        while not stop.wait(sample_s):
            samples.append((round(time.monotonic() - t0, 1), round(rss_mb(), 1)))

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    with tempfile.TemporaryDirectory() as tmp:
        udp = Listener()
        opts = LiveOptions(
            source=str(clip), out_dir=Path(tmp) / "run", boxes=tuple(boxes),
            capture=CaptureConfig(loop=True, queue_size=2, max_frames=frames, drop=drop,
                                  realtime=fps is not None, pace_fps=fps, duration_s=seconds),
            publish=(udp.url,), segment_s=300.0, quiet=True,
        )  # fmt: skip
        summary = run_live(opts)
        udp.close()
        segments = len(summary.segments)
    stop.set()
    th.join(2)
    wall = time.monotonic() - t0
    warm = [s for s in samples if s[0] >= 0.1 * wall] or samples
    rss = [s[1] for s in warm]
    return {
        "frames": summary.stats.frames, "tracked": summary.stats.tracked, "paced_fps": fps,
        "drop": drop, "seconds_limit": seconds,
        "dropped": summary.dropped, "segments": segments, "seconds": round(wall, 1),
        "rss_mb_after_warmup": rss[0] if rss else None, "rss_mb_end": rss[-1] if rss else None,
        "rss_mb_max": max(rss) if rss else None,
        "rss_growth_mb": round(rss[-1] - rss[0], 1) if rss else None,
        "pose_ms": summary.latency, "samples": samples,
    }  # fmt: skip


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--fps", type=float, nargs="+", default=[25.0, 30.0])
    p.add_argument("--targets", type=int, nargs="+", default=None, choices=[1, 2, 4, 8])
    p.add_argument(
        "--clip",
        choices=["demo", "groups"],
        default="demo",
        help="the demo clip (1, 2, 4 targets) or the four-fly clip (4, 8 targets)",
    )
    p.add_argument("--seconds", type=float, default=20.0, help="measured seconds per run")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds left out at the start")
    p.add_argument("--md", metavar="OUT", help="also write the table as Markdown")
    p.add_argument(
        "--loop",
        choices=["bounce", "restart"],
        default="bounce",
        help="forward then backward (no jump), or forward only (a jump every 6 s)",
    )
    p.add_argument("--serial", action="store_true",
                   help="a trigger on every frame to a pty: capture -> serial written")  # fmt: skip
    p.add_argument(
        "--reuse",
        choices=["on", "off"],
        default=None,
        help="the change test (a still target reuses its last outputs); default: the bundle's",
    )
    p.add_argument(
        "--split",
        choices=["on", "off", "both"],
        default="on",
        help="several targets as slices at once (default, as steptrack live runs), or one "
        "call for all; both: alternate them",
    )
    p.add_argument("--repeat", type=int, default=1, help="runs of every row (a series)")
    p.add_argument("--soak", action="store_true", help="one long looping run, RSS over time")
    p.add_argument("--frames", type=int, default=100_000, help="frames of the soak run")
    p.add_argument("--sample-s", type=float, default=10.0, help="RSS sampling period (soak)")
    p.add_argument(
        "--soak-fps",
        type=float,
        default=25.0,
        help="pace of the soak's source (0: unpaced, as fast as it decodes)",
    )
    p.add_argument(
        "--soak-drop",
        choices=["oldest", "newest", "none"],
        default="oldest",
        help="the soak's drop policy (none: every frame tracked)",
    )
    p.add_argument("--soak-seconds", type=float, help="stop the soak after this long")
    p.add_argument("--soak-targets", type=int, choices=[1, 2], default=2)
    a = p.parse_args()
    if a.soak:
        with tempfile.TemporaryDirectory() as tmp:
            clip, boxes = loop_clips(Path(tmp), False, bounce=a.loop == "bounce")[a.soak_targets]
            run = soak(
                clip, boxes, a.frames, a.sample_s, a.soak_fps or None, a.soak_drop, a.soak_seconds
            )
        out: dict[str, Any] = {"machine": machine(), "loop": a.loop, "soak": run}
        write_json(a.json, out)
        s = out["soak"]
        print(
            f"{s['frames']} frames ({s['tracked']} tracked) in {s['seconds']} s; RSS "
            f"{s['rss_mb_after_warmup']} -> {s['rss_mb_end']} MB (max {s['rss_mb_max']})"
        )
        return 0
    counts = {"demo": [1, 2, 4], "groups": [4, 8]}[a.clip]
    targets = a.targets or counts
    if any(n not in counts for n in targets):
        p.error(f"--clip {a.clip} has {', '.join(map(str, counts))} targets")
    settings = {} if a.reuse is None else {"reuse": a.reuse == "on"}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        clips = (
            group_clips(Path(tmp))
            if a.clip == "groups"
            else loop_clips(Path(tmp), 4 in targets, bounce=a.loop == "bounce")
        )
        splits = ["off", "on"] if a.split == "both" else [a.split]
        for fps in a.fps:
            for n in targets:
                clip, boxes = clips[n]
                for k in range(a.repeat):
                    for split in splits if k % 2 == 0 else splits[::-1]:
                        r = measure(
                            clip, boxes, fps, a.seconds, a.warmup, a.serial, settings,
                            split == "on",
                        )  # fmt: skip
                        if a.repeat > 1 or len(splits) > 1:
                            r = {**r, "split": split, "run": k + 1}
                        results.append(r)
                        print(
                            f"{fps:g} fps, {n} target(s), split {split}: dropped "
                            f"{r['dropped_pct']}%, pose p95 {r['pose_ms']['p95']} ms, CPU "
                            f"{r['cpu_cores']}, reused {r['reused_pct']}%",
                            file=sys.stderr,
                        )
    out = {
        "machine": machine(),
        "seconds": a.seconds,
        "warmup": a.warmup,
        "loop": a.loop if a.clip == "demo" else "forward (24 s clip)",
        "clip": a.clip,
        "serial": a.serial,
        "reuse": a.reuse or "bundle",
        "split": a.split,
        "repeat": a.repeat,
        "results": results,
    }
    write_json(a.json, out)
    md = table(results)
    if a.md:
        from steptrack.files.atomic import write_text

        write_text(a.md, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

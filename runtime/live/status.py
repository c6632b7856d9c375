"""The status page of a live run (``--serve [HOST:]PORT``), stdlib ``http.server`` only.

``/`` is a small page for the person at the station (or behind an SSH tunnel) that polls
``/status`` (JSON: FPS, capture -> pose and -> publish p50/p95/p99, dropped and gap frames,
each target's state, disk free, uptime, the open segment, the video recorder's queue and
repeated frames) and shows ``/frame.jpg``, the latest overlay frame (redrawn at most twice a
second). It binds 127.0.0.1 unless a host is given.
"""

from __future__ import annotations

import json
import logging
import shutil
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io.overlay import draw_frame
from ..results import FrameResult
from .publish import state_of
from .timing import FrameClock

log = logging.getLogger(__name__)

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>steptrack live</title>
<style>body{font-family:sans-serif;margin:1em;background:#111;color:#eee}
img{max-width:60vw;border:1px solid #444}td{padding:2px 10px}
.lost{color:#f66}.tracked{color:#6f6}.reacquired{color:#fc6}</style></head>
<body><h2>steptrack live: <span id="source"></span></h2>
<div style="display:flex;gap:2em"><img id="frame" src="/frame.jpg" alt="latest frame">
<div><table id="stats"></table><h3>targets</h3><table id="targets"></table></div></div>
<script>
const rows=[["fps","FPS"],["pose_p50_ms","capture-pose p50 ms"],["pose_p95_ms","p95 ms"],
["pose_p99_ms","p99 ms"],["publish_p95_ms","capture-publish p95 ms"],["frames","frames"],
["dropped","dropped"],["dropped_pct","dropped %"],["gap_frames","gap frames"],["reconnects","reconnects"],
["video_queue","video queued"],["video_repeated","video repeated"],["disk_free_gb","disk free GB"],["uptime_s","uptime s"],["segment","segment"]];
async function tick(){try{const s=await (await fetch('/status')).json();
document.getElementById('source').textContent=s.source;
document.getElementById('stats').innerHTML=rows.map(([k,n])=>`<tr><td>${n}</td><td id="v-${k}">${s[k]??'-'}</td></tr>`).join('');
document.getElementById('targets').innerHTML=s.targets.map(t=>`<tr><td>${t.id}</td><td class="${t.state}">${t.state}</td><td>${t.box_score??'-'}</td></tr>`).join('');
document.getElementById('frame').src='/frame.jpg?t='+Date.now();}catch(e){}}
tick();setInterval(tick,1000);
</script></body></html>
"""


def parse_serve(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port), host 127.0.0.1 unless given; InputError if bad."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise InputError(f"--serve {text}: expected [HOST:]PORT")
    return host.strip("[]") or "127.0.0.1", int(port)


class StatusBoard:
    """What the page shows, updated by :meth:`write` (a sink) and read by the server."""

    def __init__(self, clock: FrameClock, source: Any, out_dir: Path,
                 skeleton: Any = (), image_every_s: float = 0.5) -> None:
        self.clock, self.source, self.out_dir = clock, source, Path(out_dir)
        self.skeleton, self.image_every_s = tuple(skeleton), image_every_s
        self.started = time.monotonic()
        self.jpeg: bytes = b""
        self.targets: list[dict[str, Any]] = []
        self.segments: Any = None  # the run's SegmentedTracks (its open segment is shown)
        self.recorder: Any = None  # the run's VideoRecorder (--record-video)
        self._drawn = 0.0
        self._lock = threading.Lock()

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        if result is None:
            return
        targets = [{"id": t.target_id, "state": state_of(t),
                    "box_score": round(float(t.box_score), 3)} for t in result.targets]
        now = time.monotonic()
        jpeg = None
        if frame is not None and now - self._drawn >= self.image_every_s:
            import cv2

            img = draw_frame(frame, result, frame_index, self.skeleton, 0.5)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 70])
            jpeg = buf.tobytes() if ok else None
            self._drawn = now
        with self._lock:
            self.targets = targets
            if jpeg is not None:
                self.jpeg = jpeg

    def close(self) -> None:
        """Nothing to finish (the server is stopped by its owner)."""

    def abort(self) -> None:
        """Nothing to undo."""

    def status(self) -> dict[str, Any]:
        """The ``/status`` JSON."""
        out: dict[str, Any] = {"source": str(getattr(self.source, "path", self.source))}
        out.update(self.clock.latencies.summary())
        frames = out.get("frames") or 0
        out["dropped_pct"] = round(100.0 * (out.get("dropped") or 0) / frames, 2) if frames else 0.0
        cap = getattr(self.source, "capture", None)
        out["reconnects"] = getattr(cap, "reconnects", 0)
        out["captured"] = getattr(cap, "captured", 0)
        out["disk_free_gb"] = round(shutil.disk_usage(self.out_dir).free / 1e9, 2)
        out["uptime_s"] = round(time.monotonic() - self.started, 1)
        with self._lock:
            out["targets"] = list(self.targets)
        seg = getattr(self.segments, "path", None)
        out["segment"] = seg.name if seg is not None else None
        out["segments_finished"] = len(getattr(self.segments, "finished", ()))
        if self.recorder is not None:
            out.update(self.recorder.status())
        return out


class StatusServer:
    """The HTTP server thread of a :class:`StatusBoard` (``stop`` shuts it down)."""

    def __init__(self, board: StatusBoard, host: str, port: int) -> None:
        board_ = board

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - the http.server name
                path = self.path.split("?", 1)[0]
                if path == "/status":
                    body, kind = json.dumps(board_.status()).encode(), "application/json"
                elif path == "/frame.jpg" and board_.jpeg:
                    body, kind = board_.jpeg, "image/jpeg"
                elif path in ("/", "/index.html"):
                    body, kind = PAGE.encode(), "text/html; charset=utf-8"
                else:
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                log.debug("status page: " + format, *args)

        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as e:
            raise InputError(f"--serve {host}:{port}: cannot listen there ({e.strerror})") from None
        self.httpd.daemon_threads = True
        self.address = self.httpd.server_address[:2]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True,
                                       name="steptrack-status")  # fmt: skip
        self.thread.start()
        log.info("status page on http://%s:%d/", *self.address)

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

"""The status page of a live run (``--serve [HOST:]PORT``), stdlib ``http.server`` only.

``/`` is a small page for the person at the station (or behind an SSH tunnel) that polls
``/status`` (JSON: FPS, capture -> pose and -> publish p50/p95/p99, dropped and gap frames,
each target's state, disk free, uptime, the open segment, the video recorder's queue and
repeated frames, a GenICam camera's lost frame ids and settings, the trigger rules' and
outputs' counters) and shows ``/frame.jpg``, the latest overlay frame (redrawn at most twice a
second). It binds 127.0.0.1 unless a host is given.

With ``--init page`` the same page first shows the source's frames for drawing the boxes
(:mod:`steptrack.live.picker`: the board is a :class:`~steptrack.live.picker.BoxPicker`
until they are POSTed, then the run's :class:`StatusBoard`; the server stays up between).
"""

from __future__ import annotations

import json
import logging
import shutil
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..io.overlay import draw_frame
from ..io.redact import redact
from ..results import FrameResult
from .publish import state_of
from .timing import FrameClock

if TYPE_CHECKING:
    from .picker import BoxPicker

log = logging.getLogger(__name__)

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>steptrack live</title>
<style>body{font-family:sans-serif;margin:1em;background:#111;color:#eee}
img{max-width:60vw;border:1px solid #444;display:block}td{padding:2px 10px}
#stage{position:relative;align-self:flex-start}#draw{position:absolute;left:0;top:0;cursor:crosshair}
.lost{color:#f66}.tracked{color:#6f6}.reacquired{color:#fc6}.warn{color:#f66}
.reconnecting,.stalled,.ended{color:#f66}.open{color:#6f6}</style></head>
<body><h2>steptrack live: <span id="source"></span>
<span id="source_state"></span> <span id="age"></span></h2>
<div id="pick" hidden><p>Drag a box around each animal on the frame (it stops refreshing
while you draw), then start tracking. <span id="want"></span></p>
<label>token <input id="token" size="28" autocomplete="off"></label>
<button id="undo">undo</button> <button id="clear">clear</button>
<button id="go">start tracking</button> <span id="pickmsg" class="warn"></span></div>
<div style="display:flex;gap:2em"><div id="stage"><img id="frame" src="/frame.jpg" alt="latest frame">
<canvas id="draw" hidden></canvas></div>
<div><ol id="drawn"></ol><table id="stats"></table><h3>targets</h3><table id="targets"></table>
<div id="trig" hidden><h3>triggers</h3><table id="rules"></table><table id="outputs"></table></div></div></div>
<script>
const rows=[["source_state","source"],["last_frame_age_s","last frame s ago"],["fps","FPS"],
["pose_p50_ms","capture-pose p50 ms"],["pose_p95_ms","p95 ms"],
["pose_p99_ms","p99 ms"],["publish_p95_ms","capture-publish p95 ms"],["frames","frames"],
["dropped","dropped"],["dropped_pct","dropped %"],["gap_frames","gap frames"],["reconnects","reconnects"],
["camera_lost","camera lost frames"],["camera","camera"],
["recent_dropped_pct","dropped % (last 250 frames)"],["tracking_ms","tracking ms a frame"],
["video_queue","video queued"],["video_repeated","video repeated"],["disk_free_gb","disk free GB"],["uptime_s","uptime s"],["segment","segment"]];
const $=id=>document.getElementById(id),img=$('frame'),cv=$('draw');
let picking=false,frozen=false,shown=null,boxes=[],drag=null;
$('token').value=new URLSearchParams(location.hash.slice(1)).get('token')||'';
function cell(tr,text,cls,id){const td=document.createElement('td');td.textContent=String(text??'-');
if(cls)td.className=cls;if(id)td.id=id;tr.appendChild(td);}
function table(id,items,fill){const t=$(id);t.replaceChildren();
for(const it of items){const tr=document.createElement('tr');fill(tr,it);t.appendChild(tr);}}
function scale(){return img.clientWidth?img.naturalWidth/img.clientWidth:1;}
function at(e){const r=cv.getBoundingClientRect(),k=scale();
return [Math.round((e.clientX-r.left)*k),Math.round((e.clientY-r.top)*k)];}
function redraw(){cv.width=img.clientWidth;cv.height=img.clientHeight;const g=cv.getContext('2d'),k=scale();
g.lineWidth=2;g.font='14px sans-serif';const all=drag?[...boxes,drag.box]:boxes;
all.forEach((b,i)=>{g.strokeStyle=g.fillStyle=i<boxes.length?'#6f6':'#fc6';
g.strokeRect(b[0]/k,b[1]/k,b[2]/k,b[3]/k);if(i<boxes.length)g.fillText(String(i),b[0]/k+3,b[1]/k+15);});
const ol=$('drawn');ol.replaceChildren();ol.start=0;for(const b of boxes){const li=document.createElement('li');
li.textContent=b.join(', ');ol.appendChild(li);}}
cv.addEventListener('mousedown',e=>{if(!picking)return;e.preventDefault();frozen=true;
const p=at(e);drag={p,box:[p[0],p[1],0,0]};redraw();});
window.addEventListener('mousemove',e=>{if(!drag)return;const q=at(e),p=drag.p;
drag.box=[Math.min(p[0],q[0]),Math.min(p[1],q[1]),Math.abs(q[0]-p[0]),Math.abs(q[1]-p[1])];redraw();});
window.addEventListener('mouseup',e=>{if(!drag)return;const b=drag.box;drag=null;
if(b[2]>=2&&b[3]>=2)boxes.push(b);redraw();});
$('undo').onclick=()=>{boxes.pop();redraw();};
$('clear').onclick=()=>{boxes=[];frozen=false;$('pickmsg').textContent='';redraw();};
$('go').onclick=async()=>{const r=await fetch('/boxes',{method:'POST',headers:{'Content-Type':'application/json'},
body:JSON.stringify({token:$('token').value.trim(),frame:shown,boxes})});const a=await r.json();
if(r.ok){picking=false;$('pickmsg').textContent='';$('pick').hidden=true;cv.hidden=true;return;}
$('pickmsg').textContent=a.error;if(r.status===409)frozen=false;};
async function preview(){const r=await fetch('/frame.jpg?t='+Date.now());if(!r.ok)return;
const n=Number(r.headers.get('X-Frame')),url=URL.createObjectURL(await r.blob());
await new Promise(ok=>{img.onload=img.onerror=ok;img.src=url;});shown=n;redraw();}
async function tick(){try{const s=await (await fetch('/status')).json();
$('source').textContent=s.source;
const st=$('source_state');st.textContent='('+s.source_state+')';st.className=s.source_state;
$('age').textContent=s.last_frame_age_s==null?'':'last frame '+s.last_frame_age_s+' s ago';
table('stats',rows.filter(([k])=>k!=='camera'||s.camera),(tr,[k,n])=>{cell(tr,n);
cell(tr,s[k],k==='source_state'?s[k]:'','v-'+k);});const tg=s.triggers;$('trig').hidden=!tg;
if(tg){table('rules',Object.entries(tg.rules),(tr,[n,c])=>{cell(tr,n);cell(tr,'fired '+c.fired,'','r-'+n);
cell(tr,'suppressed '+c.suppressed);});table('outputs',Object.entries(tg.outputs),(tr,[n,c])=>{
cell(tr,n);cell(tr,'sent '+c.sent,'','o-'+n);cell(tr,'errors '+c.errors,c.errors?'warn':'');
cell(tr,'capture-sent p95 '+(c.sent_p95_ms??'-')+' ms');});}
table('targets',s.targets,(tr,t)=>{cell(tr,t.id);cell(tr,t.state,t.state);cell(tr,t.box_score);
cell(tr,t.lost_at_start?'lost at start: check its identity':'',t.lost_at_start?'warn':'');});
picking=!!s.picking;$('pick').hidden=!picking;cv.hidden=!picking;
if(picking){$('want').textContent=s.targets_wanted?s.targets_wanted+' box(es) wanted.':'';
if(!frozen&&s.shown_frame!==shown)await preview();}
else img.src='/frame.jpg?t='+Date.now();}catch(e){}}
tick();setInterval(tick,1000);
</script></body></html>
"""

STALL_S = 2.0  # no frame for this long (and at least 5 frame times): the source is "reconnecting"
TIMEOUT_S = 10.0  # a connection idle this long is closed
MAX_CONNECTIONS = 16  # connections served at once; more are closed at once
MAX_REQUEST = 16384  # bytes of request line, headers and body; more: 431
MAX_BODY = 8192  # bytes of a POST body (the boxes of --init page); more: 413
LOCAL_NAMES = ("localhost", "127.0.0.1", "::1", "localhost.localdomain", "ip6-localhost")


def parse_serve(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port), host 127.0.0.1 unless given; InputError if bad."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise InputError(f"--serve {text}: expected [HOST:]PORT")
    return host.strip("[]") or "127.0.0.1", int(port)


class StatusBoard:
    """What the page shows, updated by :meth:`write` (a sink) and read by the server."""

    def __init__(
        self,
        clock: FrameClock,
        source: Any,
        out_dir: Path,
        skeleton: Any = (),
        image_every_s: float = 0.5,
        label: str | None = None,
        start: Any = None,
    ) -> None:
        self.clock, self.source, self.out_dir = clock, source, Path(out_dir)
        # what the page names the source: as given, credentials redacted
        self.label = redact(label if label is not None else getattr(source, "path", source))
        self.start = start  # the run's StartCheck (targets lost at start), if any
        self.last_frame: float | None = None  # monotonic time of the latest frame
        self.skeleton, self.image_every_s = tuple(skeleton), image_every_s
        self.started = time.monotonic()
        self.jpeg: bytes = b""
        self.targets: list[dict[str, Any]] = []
        self.segments: Any = None  # the run's SegmentedTracks (its open segment is shown)
        self.recorder: Any = None  # the run's VideoRecorder (--record-video)
        self.triggers: Any = None  # the run's TriggerSink (--triggers): its counters are shown
        self.keepup: Any = None  # the run's KeepUpCheck: the last window's drops and ms a frame
        self._drawn = 0.0
        self._lock = threading.Lock()

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        now = time.monotonic()
        if frame is not None:
            self.last_frame = now
        if result is None:
            return
        flagged = getattr(self.start, "lost_at_start", {})
        targets = [
            {
                "id": t.target_id,
                "state": state_of(t),
                "box_score": round(float(t.box_score), 3),
                "lost_at_start": t.target_id in flagged,
            }
            for t in result.targets
        ]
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

    def source_state(self) -> dict[str, Any]:
        """``source_state`` (open, reconnecting: no frame for a while, ended) and
        ``last_frame_age_s`` (seconds since the latest frame; None before the first)."""
        cap = getattr(self.source, "capture", None)
        age = None if self.last_frame is None else time.monotonic() - self.last_frame
        fps = float(getattr(self.source, "fps", 0) or 0)
        stall = max(STALL_S, 5.0 / fps) if fps > 0 else STALL_S
        state = getattr(cap, "state", None)  # a capture that says so itself wins
        if not isinstance(state, str):
            if getattr(cap, "_done", False) or getattr(self.source, "stopped_by", None):
                state = "ended"
            elif self.last_frame is None:
                state = "opening"
            elif age is not None and age > stall:
                state = "reconnecting"
            else:
                state = "open"
        return {"source_state": state, "last_frame_age_s": None if age is None else round(age, 1)}

    def status(self) -> dict[str, Any]:
        """The ``/status`` JSON."""
        out: dict[str, Any] = {"source": self.label}
        out.update(self.source_state())
        out.update(self.clock.latencies.summary())
        frames = out.get("frames") or 0
        out["dropped_pct"] = round(100.0 * (out.get("dropped") or 0) / frames, 2) if frames else 0.0
        cap = getattr(self.source, "capture", None)
        out["reconnects"] = getattr(cap, "reconnects", 0)
        out["captured"] = getattr(cap, "captured", 0)
        out["camera_lost"] = getattr(cap, "lost", 0)  # frame ids a GenICam camera lost
        out["camera"] = getattr(cap, "camera", None)  # its settings, read back
        out["disk_free_gb"] = round(shutil.disk_usage(self.out_dir).free / 1e9, 2)
        out["uptime_s"] = round(time.monotonic() - self.started, 1)
        with self._lock:
            out["targets"] = list(self.targets)
        seg = getattr(self.segments, "path", None)
        out["segment"] = seg.name if seg is not None else None
        out["segments_finished"] = len(getattr(self.segments, "finished", ()))
        if self.recorder is not None:
            out.update(self.recorder.status())
        if self.triggers is not None:
            out["triggers"] = self.triggers.status()
        if self.keepup is not None:
            out.update(self.keepup.status())
        return out


class _TooLarge(Exception):
    """A request over :data:`MAX_REQUEST` bytes."""


class _Limited:
    """A request's input stream that refuses to read past ``limit`` bytes."""

    def __init__(self, raw: Any, limit: int) -> None:
        self.raw, self.left = raw, limit

    def readline(self, size: int = -1) -> bytes:
        line = self.raw.readline(self.left + 1 if size < 0 else min(size, self.left + 1))
        self.left -= len(line)
        if self.left < 0:
            raise _TooLarge
        return line

    def read(self, size: int = -1) -> bytes:
        if size < 0:
            return b""  # a body is read by its Content-Length only
        data = self.raw.read(min(size, self.left + 1))
        self.left -= len(data)
        if self.left < 0:
            raise _TooLarge
        return data

    def close(self) -> None:
        self.raw.close()


def allowed_hosts(host: str) -> set[str]:
    """The Host header names the server answers (DNS rebinding: any other name is refused)."""
    import socket

    names = {*LOCAL_NAMES, host.lower()}
    try:
        names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
    except OSError:  # pragma: no cover
        pass
    return names


def host_ok(header: str | None, names: set[str]) -> bool:
    """Whether a Host header (``name[:port]``, ``[v6]:port``) names this server: an IP
    literal or one of ``names``."""
    import ipaddress

    if not header:
        return False
    h = header.strip().lower()
    if h.startswith("["):
        h = h[1:].split("]", 1)[0]
    elif h.count(":") == 1:
        h = h.split(":", 1)[0]
    try:
        ipaddress.ip_address(h)
        return True
    except ValueError:
        return h.rstrip(".") in names


class _Server(ThreadingHTTPServer):
    """At most :data:`MAX_CONNECTIONS` connections at once; errors of a client (a reset, a
    timeout) are logged at debug level, never printed as a traceback."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler: Any, max_connections: int) -> None:
        import socket

        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        self.slots = threading.BoundedSemaphore(max_connections)
        super().__init__(address, handler)

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self.slots.acquire(blocking=False):
            log.debug("status page: %s refused (%s)", client_address, "too many connections")
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self.slots.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.slots.release()

    def handle_error(self, request: Any, client_address: Any) -> None:
        import sys

        log.debug("status page: %s: %s", client_address, sys.exc_info()[1])


class StatusServer:
    """The HTTP server thread of a :class:`StatusBoard` (``stop`` shuts it down)."""

    def __init__(
        self,
        board: StatusBoard | BoxPicker,
        host: str,
        port: int,
        timeout: float = TIMEOUT_S,
        max_connections: int = MAX_CONNECTIONS,
    ) -> None:
        self.board: StatusBoard | BoxPicker = (
            board  # what is served: a StatusBoard, or a picker (module doc)
        )
        owner, names, idle_s = self, allowed_hosts(host), timeout

        class Handler(BaseHTTPRequestHandler):
            timeout = idle_s  # the socket's: an idle client is dropped

            def setup(self) -> None:
                super().setup()
                self.rfile = _Limited(self.rfile, MAX_REQUEST)  # type: ignore[assignment]

            def handle_one_request(self) -> None:
                try:
                    super().handle_one_request()
                except _TooLarge:
                    self.requestline, self.request_version = "", "HTTP/1.0"
                    self.send_error(431)
                    self.close_connection = True

            def do_GET(self) -> None:  # noqa: N802 - the http.server name
                if not host_ok(self.headers.get("Host"), names):
                    self.send_error(421, "Misdirected Request: unknown Host")
                    return
                board_, path = owner.board, self.path.split("?", 1)[0]
                extra: dict[str, str] = {}
                if path == "/status":
                    body, kind = json.dumps(board_.status()).encode(), "application/json"
                elif path == "/frame.jpg" and board_.jpeg:
                    body, kind = board_.jpeg, "image/jpeg"
                    shown = getattr(board_, "jpeg_frame", None)  # the picker's: its number
                    if shown is not None:
                        extra["X-Frame"] = str(shown)
                elif path in ("/", "/index.html"):
                    body, kind = PAGE.encode(), "text/html; charset=utf-8"
                else:
                    self.send_error(404)
                    return
                self._send(200, body, kind, extra)

            def do_POST(self) -> None:  # noqa: N802 - the http.server name
                """``POST /boxes`` while a picker waits for them; 404 otherwise."""
                if not host_ok(self.headers.get("Host"), names):
                    self.send_error(421, "Misdirected Request: unknown Host")
                    return
                length = self.headers.get("Content-Length", "")
                if not length.isdigit() or int(length) > MAX_BODY:
                    self.send_error(411 if not length.isdigit() else 413)
                    return
                body = self.rfile.read(int(length))
                post = getattr(owner.board, "post", None)
                if post is None:
                    code, answer = (
                        404,
                        {
                            "error": "not waiting for boxes (live was not started "
                            "with --init page, or its run has started)"
                        },
                    )
                else:
                    code, answer = post(self.path.split("?", 1)[0], body)
                self._send(code, json.dumps(answer).encode(), "application/json")

            def _send(self, code: int, body: bytes, kind: str, extra: Any = None) -> None:
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                for k, v in (extra or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                log.debug("status page: " + format, *args)

        try:
            self.httpd = _Server((host, port), Handler, max_connections)
        except OSError as e:
            raise InputError(f"--serve {host}:{port}: cannot listen there ({e.strerror})") from None
        self.address = self.httpd.server_address[:2]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True,
                                       name="steptrack-status")  # fmt: skip
        self.thread.start()
        log.info("status page on http://%s:%d/", *self.address)

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

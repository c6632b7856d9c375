"""``steptrack live --init page``: the boxes are drawn with a real mouse on the status page in
a headless chromium (chromedriver: trusted mouse events on the page's own canvas), started
with the page's button and the printed token; the run's rows equal those of ``steptrack
live --boxes`` with the same boxes on the same file (``--drop none``: every frame tracked,
in order, however loaded the machine). The POST is refused without the token (403), and
where no run waits for boxes (404). Skipped without chromium / chromedriver, except in CI
(``.ci/install-system-deps`` installs both there)."""

from __future__ import annotations

import csv
import json
import os
import queue
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from .browser import CHROMEDRIVER, CHROMIUM, Browser, free_port
from .live_support import BOXES, CLIP, ROOT

# every column but the times (UTC, capture clock, latencies), which differ between runs
TIMES = {"utc", "capture_s", "pose_ms", "publish_ms"}
EMPTY = [150, 330, 128, 84]  # a box on the clip's empty floor


def live(out: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--out", str(out),
           "--quiet", "--drop", "none", *args]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)


def lines_of(p: subprocess.Popen) -> queue.Queue:
    """The child's stderr lines, read by a thread (None at its end)."""
    q: queue.Queue = queue.Queue()

    def read() -> None:
        for line in p.stderr:
            q.put(line)
        q.put(None)

    threading.Thread(target=read, daemon=True).start()
    return q


def page_url(q: queue.Queue, err: list[str]) -> str:
    """The address (with the token) live prints for drawing the boxes."""
    while (line := q.get(timeout=120)) is not None:
        err.append(line)
        if "draw the boxes on " in line:
            return line.split("draw the boxes on ")[1].split()[0]
    raise AssertionError("".join(err))


def rows(out: Path) -> list[dict[str, str]]:
    (seg,) = sorted(out.glob("*.tracks.csv"))
    with open(seg, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMES} for r in csv.DictReader(f)]


def post(url: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.mark.skipif(
    (CHROMIUM is None or CHROMEDRIVER is None) and not os.environ.get("CI"),  # CI: fail there
    reason="no chromium / chromedriver (.ci/install-system-deps)",
)
def test_boxes_drawn_on_the_page_start_the_run_boxes_would(tmp_path):
    port = free_port()
    p = live(tmp_path / "page", "--init", "page", "--targets", "2", "--serve", str(port))
    q, err = lines_of(p), []
    try:
        url = page_url(q, err)
        base, token = url.split("#token=")
        want = np.round([b["box"] for b in json.loads(BOXES.read_text())])  # the clip's flies
        code, answer = post(base + "boxes", {"frame": 0, "boxes": want.tolist()})
        assert code == 403, answer  # no token
        code, answer = post(base + "boxes", {"token": token + "x", "frame": 0,
                                             "boxes": want.tolist()})  # fmt: skip
        assert code == 403, answer
        with Browser() as b:
            b.get(url)
            b.wait("return !document.getElementById('pick').hidden && "
                   "document.getElementById('frame').naturalWidth > 0")  # fmt: skip
            left, top, k = b.run(
                "const r=document.getElementById('draw').getBoundingClientRect(),"
                "i=document.getElementById('frame');return [r.left,r.top,i.naturalWidth/i.clientWidth]"
            )

            def draw(boxes) -> None:
                for x, y, w, h in boxes:  # image pixels -> the page's
                    b.drag((left + x / k, top + y / k), (left + (x + w) / k, top + (y + h) / k))

            draw([want[0], EMPTY])  # fly1's box on empty floor: refused, drawn again
            b.click("#go")
            msg = b.wait("return document.getElementById('pickmsg').textContent")
            assert "box(es) 1 (box score 0." in msg and "hold no animal" in msg, msg
            b.click("#clear")
            draw(want)
            drawn = b.run("return document.getElementById('drawn').children.length")
            assert drawn == 2
            b.click("#go")
            b.wait("return document.getElementById('pick').hidden")
        p.wait(300)
        err += [line for line in iter(q.get, None)]
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0, "".join(err)
    record = json.loads((tmp_path / "page" / "live.json").read_text())
    assert record["init"] == "page" and record["init_frame"] == 0
    got = np.array(record["boxes"])
    assert np.abs(got - want).max() <= max(1.0, k), (got, want)  # drawn where the flies are
    # the same boxes on the command line
    (tmp_path / "b.json").write_text(json.dumps([{"id": str(i), "box": b}
                                                 for i, b in enumerate(record["boxes"])]))  # fmt: skip
    ref = live(tmp_path / "boxes", "--boxes", str(tmp_path / "b.json"))
    _, ref_err = ref.communicate(timeout=300)
    assert ref.returncode == 0, ref_err
    page, boxes = rows(tmp_path / "page"), rows(tmp_path / "boxes")
    assert len(page) == 2 * 150 and page == boxes


def test_post_is_refused_where_no_run_waits_for_boxes(tmp_path):
    """A run started with --boxes serves no POST: 404, the token notwithstanding."""
    from steptrack.live.status import StatusBoard, StatusServer

    class Clock:
        class latencies:  # noqa: N801 - a stand-in attribute
            summary = staticmethod(dict)

    board = StatusBoard(Clock(), None, tmp_path)  # type: ignore[arg-type]
    srv = StatusServer(board, "127.0.0.1", 0)
    try:
        code, answer = post(f"http://127.0.0.1:{srv.address[1]}/boxes",
                            {"token": "x", "frame": 0, "boxes": [[1, 2, 30, 40]]})  # fmt: skip
    finally:
        srv.stop()
    assert code == 404 and "not waiting for boxes" in answer["error"]

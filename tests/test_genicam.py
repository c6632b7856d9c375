"""GenICam cameras end to end against Aravis's simulated GigE Vision camera on 127.0.0.1.

``arv-fake-gv-camera-0.8`` (Debian aravis-tools) is started per test; the camera's frame
ids, timestamps and settings are its own, so they are the independent reference. CI installs
Aravis and PyGObject (.ci/install-system-deps, the dev extra): there a missing one fails.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from steptrack.errors import ConfigError, InputError
from steptrack.live.camera_settings import (
    CameraSettings,
    Selector,
    load_settings,
    parse_source,
    to_bgr,
)
from steptrack.live.genicam import lost_between

from .support import ROOT

FAKE = shutil.which("arv-fake-gv-camera-0.8")
BOX = "40,30,50,40"
#: the fake camera's test pattern holds no animal: the first-frame box check would refuse it
TARGET = ("--box", BOX, "--no-box-check")


def _aravis_missing() -> str | None:
    if FAKE is None:
        return "no arv-fake-gv-camera-0.8 (apt-get install aravis-tools)"
    try:
        from steptrack.live.genicam import aravis

        aravis()
    except Exception as e:  # noqa: BLE001 - the reason, reported
        return str(e)
    return None


MISSING = _aravis_missing()


@pytest.fixture
def need_aravis():
    if MISSING is not None:
        if os.environ.get("CI"):  # CI installs them: fail there
            pytest.fail(f"GenICam tests need Aravis and PyGObject: {MISSING}")
        pytest.skip(MISSING)


class FakeCamera:
    """The simulated camera as a child process (output to a file: no pipe held open)."""

    def __init__(self, serial: str, log: Path, lost_per_mille: int = 0) -> None:
        self.serial, self.log, self.lost = serial, log, lost_per_mille
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        cmd = [str(FAKE), "-i", "127.0.0.1", "-s", self.serial]
        if self.lost:
            cmd += ["-r", str(self.lost)]
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        from steptrack.live.genicam import list_devices

        deadline = time.monotonic() + 30
        while not any(d.serial == self.serial for d in list_devices()):
            assert self.proc.poll() is None, self.log.read_text()
            assert time.monotonic() < deadline, "the fake camera was not discovered in 30 s"

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def read_back(self) -> tuple[float, float, tuple[int, ...]]:
        """Frame rate, exposure and ROI as the camera has them now (a fresh connection)."""
        from steptrack.live.genicam import aravis

        cam = aravis().Camera.new(f"Aravis-Fake-{self.serial}")
        return cam.get_frame_rate(), cam.get_exposure_time(), tuple(cam.get_region())


#: GigE Vision's control port (3956) on 127.0.0.1 holds one fake camera at a time: test runs
#: on one machine (two CI checkouts side by side) take turns through this lock.
CAMERA_LOCK = Path(tempfile.gettempdir()) / "steptrack-fake-gv-camera.lock"


def _take_camera_lock(request, timeout: float = 600.0) -> None:
    fd = os.open(CAMERA_LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    deadline = time.monotonic() + timeout
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() > deadline:
                os.close(fd)
                pytest.fail(f"another test run held {CAMERA_LOCK} for {timeout:.0f} s")
            time.sleep(0.2)
    request.addfinalizer(lambda: os.close(fd))  # closing releases the lock


def fake_camera(request, tmp_path, lost_per_mille: int = 0):
    _take_camera_lock(request)
    cam = FakeCamera(f"ST{os.getpid() % 10000}", tmp_path / "fake.log", lost_per_mille)
    request.addfinalizer(cam.kill)  # finalizers run last-in first-out: killed, then unlocked
    cam.start()
    return cam


def steptrack(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "steptrack.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def rows_of(out: Path, pattern: str = "*.tracks.csv") -> list[dict[str, str]]:
    rows: list[dict[str, str]] = []
    for p in sorted(out.glob(pattern)):
        rows += list(csv.DictReader(io.StringIO(p.read_text())))
    return rows


# -- without a camera -------------------------------------------------------------------


@pytest.mark.parametrize("name,first", [("BayerRG8", "R"), ("BayerBG8", "B"),
                                        ("BayerGR8", "GR"), ("BayerGB8", "GB")])  # fmt: skip
def test_bayer_to_bgr_on_a_hand_built_mosaic(name, first):
    # a flat colour (B, G, R) = (30, 120, 220) sampled by the pattern GenICam's name says
    b, g, r = 30, 120, 220
    layout = {"R": [[r, g], [g, b]], "B": [[b, g], [g, r]],
              "GR": [[g, r], [b, g]], "GB": [[g, b], [r, g]]}[first]  # fmt: skip
    mosaic = np.tile(np.array(layout, np.uint8), (8, 8))
    bgr = to_bgr(mosaic.tobytes(), 16, 16, name)
    assert bgr.shape == (16, 16, 3)
    assert tuple(int(v) for v in bgr[8, 8]) == (b, g, r)


def test_mono_and_rgb_to_bgr():
    mono = np.arange(12, dtype=np.uint8).reshape(3, 4)
    out = to_bgr(mono.tobytes(), 4, 3, "Mono8")
    assert (out == mono[:, :, None]).all()
    rgb = np.array([[[1, 2, 3]]], np.uint8)
    assert to_bgr(rgb.tobytes(), 1, 1, "RGB8")[0, 0].tolist() == [3, 2, 1]


def test_frame_id_gaps_and_the_16_bit_wrap():
    assert lost_between(10, 11) == 0
    assert lost_between(10, 14) == 3
    assert lost_between(65535, 1) == 0  # GigE Vision 1 ids skip 0
    assert lost_between(65534, 2) == 2  # 65535 and 1 lost
    assert lost_between(70000, 5) == 0  # a 64-bit counter going back: a reset


def test_sources_and_settings(tmp_path):
    assert parse_source("genicam:") == Selector()
    assert parse_source("genicam:Basler-123") == Selector(device_id="Basler-123")
    assert parse_source("GenICam:serial=AB12") == Selector(serial="AB12")
    with pytest.raises(InputError):
        parse_source("genicam:serial=")
    f = tmp_path / "cam.toml"
    f.write_text('frame_rate = 30\nexposure_us = 2000\npixel_format = "bayerrg8"\n'
                 'roi = [0, 0, 64, 48]\ntrigger = "Line0"\n[features]\nGamma = 1.5\n')  # fmt: skip
    s = load_settings(f)
    assert (s.frame_rate, s.pixel_format, s.roi, s.trigger) == (30, "BayerRG8", (0, 0, 64, 48),
                                                                "Line0")  # fmt: skip
    assert s.features == {"Gamma": 1.5}
    f.write_text("exposure = 20\n")
    with pytest.raises(ConfigError, match="unknown camera setting.*exposure"):
        load_settings(f)
    with pytest.raises(ConfigError, match="trigger software needs a frame_rate"):
        CameraSettings(trigger="software")
    with pytest.raises(ConfigError, match="pixel_format"):
        CameraSettings(pixel_format="Mono12p")


def test_camera_options_on_another_source_are_one_line(tmp_path):
    r = steptrack("live", "0", *TARGET, "--out", str(tmp_path / "o"), "--exposure", "5")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "--exposure: for genicam: sources only" in r.stderr


# -- against the simulated camera -------------------------------------------------------


def test_cameras_lists_the_fake_camera(need_aravis, request, tmp_path):
    cam = fake_camera(request, tmp_path)
    r = steptrack("cameras")
    assert r.returncode == 0, r.stderr
    assert "OpenCV cameras" in r.stdout
    line = next(x for x in r.stdout.splitlines() if f"serial {cam.serial}" in x)
    assert f"genicam:Aravis-Fake-{cam.serial}" in line and "Fake" in line and "127.0.0.1" in line


def test_live_with_rate_exposure_and_roi(need_aravis, request, tmp_path):
    cam = fake_camera(request, tmp_path)
    out = tmp_path / "run"
    r = steptrack("live", f"genicam:serial={cam.serial}", *TARGET, "--out", str(out),
                  "--frame-rate", "40", "--exposure", "2000", "--roi", "0,0,128,96",
                  "--duration", "3s", "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert cam.read_back() == (40.0, 2000.0, (0, 0, 128, 96))
    # what the camera was set to, read back from it, is in the run record
    camera = json.loads((out / "live.json").read_text())["runs"][-1]["camera"]
    for part in (f"serial {cam.serial}", "128x96+0+0", "40 fps", "exposure 2000 us"):
        assert part in camera, camera
    rows = rows_of(out)
    assert [int(x["frame"]) for x in rows] == list(range(len(rows)))  # one row per frame
    pts = np.array([float(x["pts_s"]) for x in rows if x["pts_s"] not in ("", "nan")])
    assert len(pts) >= 20 and (np.diff(pts) > 0).all()
    # the camera's clock, at its rate: 25 ms apart (the fake camera's jitter aside)
    assert 0.020 <= float(np.median(np.diff(pts))) <= 0.030
    # the fake camera stamps with its host's clock: the same seconds as the rows' UTC
    utc = [x["utc"] for x in rows if x["pts_s"] not in ("", "nan")]
    assert abs(pts[0] - _epoch(utc[0])) < 2.0
    # a refused value: one line naming the feature, nothing written
    bad = steptrack("live", f"genicam:serial={cam.serial}", *TARGET, "--out",
                    str(tmp_path / "bad"), "--exposure", "1e12", "--quiet")  # fmt: skip
    assert bad.returncode == 2 and "ExposureTime" in bad.stderr, bad.stderr
    assert bad.stderr.strip().count("\n") == 0 and not (tmp_path / "bad").exists()


def _epoch(utc: str) -> float:
    from datetime import datetime

    return datetime.fromisoformat(utc.replace("Z", "+00:00")).timestamp()


def test_lost_frame_ids_are_dropped_rows(need_aravis, request, tmp_path):
    # 11 packets a frame at 128x96: 3% of packets lost loses about a quarter of the frames
    cam = fake_camera(request, tmp_path, lost_per_mille=30)
    out = tmp_path / "run"
    r = steptrack("live", f"genicam:serial={cam.serial}", *TARGET, "--out", str(out),
                  "--frame-rate", "25", "--roi", "0,0,128,96", "--duration", "3s")  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = rows_of(out)
    assert [int(x["frame"]) for x in rows] == list(range(len(rows)))
    lost = [x for x in rows if x["dropped"] == "1" and x["pts_s"] in ("", "nan")]
    assert len(lost) >= 3, f"{len(lost)} lost of {len(rows)}"
    # between two frames the camera delivered, as many lost rows as its clock says
    # frames went by (ids and timestamps agree; the fake camera's jitter aside)
    have = [(i, float(x["pts_s"])) for i, x in enumerate(rows) if x["pts_s"] not in ("", "nan")]
    agree = sum(round((t1 - t0) / 0.04) == i1 - i0 for (i0, t0), (i1, t1) in zip(have, have[1:]))
    assert agree >= 0.7 * (len(have) - 1), (agree, len(have))


def test_camera_restart_gives_gap_rows_and_tracking_goes_on(need_aravis, request, tmp_path):
    cam = fake_camera(request, tmp_path)
    out, err = tmp_path / "run", tmp_path / "live.err"
    cmd = [sys.executable, "-m", "steptrack.cli", "live", f"genicam:serial={cam.serial}",
           *TARGET, "--out", str(out), "--frame-rate", "25", "--roi", "0,0,128,96"]  # fmt: skip
    with open(err, "w") as e:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=e)
    request.addfinalizer(lambda: p.poll() is None and p.kill())

    def wait_for(done, what: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert p.poll() is None, err.read_text()
            assert time.monotonic() < deadline, f"{what}: {err.read_text()}"
            time.sleep(0.1)

    def tracked_after_gap() -> int:
        rows = rows_of(out, "*.partial")
        gaps = [i for i, x in enumerate(rows) if x["gap"] == "1"]
        if not gaps:
            return 0
        return sum(x["gap"] == "0" and x["dropped"] == "0" for x in rows[gaps[-1] + 1 :])

    wait_for(lambda: len(rows_of(out, "*.partial")) >= 10, "10 rows before the restart")
    cam.kill()
    cam.start()
    wait_for(lambda: "reopened after" in err.read_text(), "the camera reopened")
    wait_for(lambda: tracked_after_gap() >= 10, "10 tracked rows after the gap")
    p.send_signal(signal.SIGTERM)
    assert p.wait(60) == 0, err.read_text()
    rows = rows_of(out)
    assert [int(x["frame"]) for x in rows] == list(range(len(rows)))
    gaps = [x for x in rows if x["gap"] == "1"]
    assert gaps and all(x["pts_s"] in ("", "nan") for x in gaps)
    after = rows[int(gaps[-1]["frame"]) + 1 :]
    assert sum(not math.isnan(float(x["x1"])) for x in after) >= 10  # boxes, not nan


def test_software_and_line_triggers(need_aravis, request, tmp_path):
    from steptrack.live.genicam import GenicamOpener

    cam = fake_camera(request, tmp_path)
    source = f"genicam:Aravis-Fake-{cam.serial}"
    sw = GenicamOpener(CameraSettings(frame_rate=20.0, trigger="software", roi=(0, 0, 64, 48)))
    cap = sw(source, 5.0)
    try:
        assert (cap.camera.get_string("TriggerMode"), cap.camera.get_string("TriggerSource")) \
            == ("On", "Software")  # fmt: skip
        frames = []
        while len(frames) < 5:  # each read triggers one frame
            ok, f = cap.read()
            assert ok
            if f is not None:
                frames.append(cap.pts_ms)
        assert np.all(np.diff(frames) > 0)
    finally:
        cap.release()
    line = GenicamOpener(CameraSettings(trigger="Line0", roi=(0, 0, 64, 48)))(source, 5.0)
    try:
        assert line.camera.get_string("TriggerSource") == "Line0"
        # no pulse on the line: reads come back empty, the camera still counted as there
        assert [line.read() for _ in range(3)] == [(True, None)] * 3
    finally:
        line.release()
    with pytest.raises(InputError, match="TriggerSource Line7 is not offered"):
        GenicamOpener(CameraSettings(trigger="Line7"))(source, 5.0)

"""Image folders of mixed sizes (issue 12): each image tracked in its own pixels (the tracker
is rescaled on a change of size) and drawn on the overlay at its own scale without
stretching; a video frame of another size stays a decode failure."""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.io.overlay import letterbox
from steptrack.tracking.rescale import rescale_box, rescale_points, rescale_state, size_ratio
from steptrack.tracking.step import Candidate, MemorySlot, Search, TargetState

M4S1 = Path("/work/shared/data/openfield/labeled-data/m4s1")


# -- the pure mapping -------------------------------------------------------------------------


def _state(search: Search | None = None) -> TargetState:
    slot = MemorySlot(np.ones((2, 3, 3)), np.zeros((4, 3, 3)), np.zeros((3, 3)))
    return TargetState("a", np.array([99.5, 49.5]), np.array([40.0, 20.0]),
                       np.array([9.5, 19.5]), np.array([8.0, 4.0]), (slot, slot),
                       lost=search is not None, updates=3, search=search)  # fmt: skip


def test_size_ratio_and_points_by_hand():
    r = size_ratio((640, 480), (800, 600))
    np.testing.assert_allclose(r, [1.25, 1.25])
    # Pixel centres: (x + 0.5) * 1.25 - 0.5; the image's edges -0.5 and 639.5 map to its edges.
    np.testing.assert_allclose(rescale_points([[0.0, 0.0], [-0.5, 479.5], [99.5, 49.5]], r),
                               [[0.125, 0.125], [-0.5, 599.5], [124.5, 62.0]])  # fmt: skip
    np.testing.assert_allclose(
        rescale_box([-0.5, 9.5, 39.5, 19.5], size_ratio((4, 2), (2, 4))), [-0.5, 19.5, 19.5, 39.5]
    )  # per axis: x halves, y doubles
    with pytest.raises(ValueError, match="positive"):
        size_ratio((640, 0), (800, 600))


def test_rescale_state_by_hand():
    cand = Candidate(np.array([-0.5, -0.5, 9.5, 19.5]), 0.7, hits=2)
    st = _state(Search(frames=4, cursor=5, sweeps=1, candidate=cand))
    out = rescale_state(st, size_ratio((640, 480), (320, 960)))  # x 0.5, y 2
    np.testing.assert_allclose(out.center, [49.5, 99.5])  # (100 * .5 - .5, 50 * 2 - .5)
    np.testing.assert_allclose(out.size, [20.0, 40.0])
    np.testing.assert_allclose(out.last_good_center, [4.5, 39.5])
    np.testing.assert_allclose(out.last_good_size, [4.0, 8.0])
    assert out.search is not None and out.search.candidate is not None
    np.testing.assert_allclose(out.search.candidate.box_xyxy, [-0.5, -0.5, 4.5, 39.5])
    assert (out.search.frames, out.search.cursor, out.search.sweeps) == (4, 5, 1)
    assert out.search.candidate.hits == 2 and out.search.candidate.score == 0.7
    assert out.memory is st.memory and out.lost and out.updates == 3  # crop features kept
    np.testing.assert_allclose(st.center, [99.5, 49.5])  # the input is untouched
    back = rescale_state(out, size_ratio((320, 960), (640, 480)))
    np.testing.assert_allclose(back.center, st.center)  # a round trip
    assert rescale_state(_state(), [2.0, 2.0]).search is None


# -- the tracker ------------------------------------------------------------------------------


def test_tracker_rescale_then_step_on_the_new_size():
    from steptrack.tracking.tracker import Tracker

    from .scripted import ScriptedRunner

    tr = Tracker(runner=ScriptedRunner())
    with pytest.raises(InputError, match="before init"):
        tr.rescale(200, 150)
    frame = np.full((120, 160, 3), 90, np.uint8)
    tr.init(frame, [[40, 40, 40, 40]])
    big = np.full((150, 200, 3), 90, np.uint8)
    with pytest.raises(InputError, match="frame is 200x150, but tracking started on 160x120"):
        tr.step(big)  # the video contract: another size only after rescale()
    before = tr.states[0]
    tr.rescale(200, 150)
    np.testing.assert_allclose(tr.states[0].center, rescale_points(before.center, [1.25, 1.25]))
    np.testing.assert_allclose(tr.states[0].size, before.size * 1.25)
    assert len(tr.step(big).targets) == 1
    with pytest.raises(InputError, match="frame is 160x120, but tracking started on 200x150"):
        tr.step(frame)
    with pytest.raises(InputError, match="positive"):
        tr.rescale(0, 150)


# -- the overlay canvas -----------------------------------------------------------------------


def test_letterbox_pads_smaller_and_downscales_larger_frames():
    small = np.full((30, 40, 3), 200, np.uint8)
    out = letterbox(small, (100, 60))  # drawn at its own scale, centred, on black
    assert out.shape == (60, 100, 3)
    assert np.array_equal(out[15:45, 30:70], small) and out.sum() == small.sum()
    wide = np.full((100, 400, 3), 200, np.uint8)
    out = letterbox(wide, (200, 200))  # larger: downscaled by 0.5 with its aspect ratio
    rows = np.nonzero(out[:, 100, 0])[0]
    assert len(rows) == 50 and rows[0] == 75 and (out[75:125] == 200).all()
    same = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    assert np.array_equal(letterbox(same, (4, 2)), same)


# -- a video frame of another size is corrupt -------------------------------------------------


class _OtherSizeAt:
    """A capture whose ``at``-th read returns a frame of half the size."""

    def __init__(self, cap: cv2.VideoCapture, at: int) -> None:
        self.cap, self.at, self.n = cap, at, 0

    def read(self):
        ok, f = self.cap.read()
        self.n += 1
        if ok and self.n == self.at:
            f = cv2.resize(f, (f.shape[1] // 2, f.shape[0] // 2))
        return ok, f

    def get(self, prop):
        return self.cap.get(prop)

    def release(self):
        self.cap.release()


def test_video_frame_of_another_size_is_still_a_decode_failure(tmp_path, caplog):
    from steptrack.io.video import VideoReader

    from .reliability_support import write_clip

    clip = write_clip(tmp_path / "c.avi", 8)
    with VideoReader(clip, prefetch=0) as r:
        assert r._cap is not None
        r._cap = _OtherSizeAt(r._cap, 3)  # type: ignore[assignment]
        with caplog.at_level(logging.WARNING, logger="steptrack"):
            got = [(i, f is None) for i, f in r]
    assert got == [(i, i == 3) for i in range(8)] and r.failed_frames == [3]
    assert "frames of another size are marked as decode failures" in caplog.text


def test_folder_frames_keep_their_own_size(tmp_path):
    from steptrack.io.video import VideoReader

    for i, (w, h) in enumerate([(40, 30), (50, 40), (40, 30)]):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), np.full((h, w, 3), 10 * i, np.uint8))
    with VideoReader(tmp_path, prefetch=0) as r:
        shapes = [f.shape[:2] for _, f in r]
    assert shapes == [(30, 40), (40, 50), (30, 40)] and r.failed_frames == []
    assert (r.width, r.height) == (40, 30)  # the first frame's size


# -- end to end on real DeepLabCut frames -----------------------------------------------------

SIZES = {1: (800, 600), 3: (800, 600), 4: (480, 360)}  # image index -> (w, h); others 640x480


def _cli(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "steptrack.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def _overlay_frames(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    """The same six openfield images tracked as they are and with three resized."""
    tmp = tmp_path_factory.mktemp("mixed")
    r = _cli("boxes", M4S1.parents[1], "--image", "img0000.png", "--model", "openfield",
             "--out", tmp / "b.json", cwd=tmp)  # fmt: skip
    assert r.returncode == 0, r.stderr
    boxes = [{"id": b["id"], "box": b["box"]} for b in json.loads((tmp / "b.json").read_text())]
    (tmp / "boxes.json").write_text(json.dumps(boxes))
    same, mixed = tmp / "same", tmp / "mixed"
    same.mkdir()
    mixed.mkdir()
    images = []
    for i in range(6):
        name = f"img{i:04d}.png"
        shutil.copy(M4S1 / name, same / name)
        img = cv2.imread(str(M4S1 / name))
        if i in SIZES:
            img = cv2.resize(img, SIZES[i], interpolation=cv2.INTER_AREA if SIZES[i][0] < 640
                             else cv2.INTER_LINEAR)  # fmt: skip
        cv2.imwrite(str(mixed / name), img)
        images.append(img)
    for folder in (same, mixed):
        r = _cli("track", folder, "--model", "openfield", "--boxes", tmp / "boxes.json",
                 "--out", tmp / f"{folder.name}.csv", "--video-out", tmp / f"{folder.name}.mp4",
                 "--threads", "2", cwd=tmp)  # fmt: skip
        assert r.returncode == 0, r.stderr
        if folder is mixed:
            log = r.stderr
    return tmp, images, log


@pytest.mark.usefixtures("shared_data")
def test_mixed_folder_is_tracked_in_each_images_pixels(mixed_run):
    from steptrack.io.tracks_read import read_tracks

    tmp, _, log = mixed_run
    same, mixed = read_tracks(tmp / "same.csv"), read_tracks(tmp / "mixed.csv")
    assert mixed.frames.tolist() == list(range(6)) and not mixed.decode_failed.any()
    assert "img0001.png: 800x600 after 640x480: targets rescaled" in log
    assert "img0002.png: 640x480 after 800x600: targets rescaled" in log
    assert "img0004.png: 480x360 after 800x600: targets rescaled" in log
    assert log.count("targets rescaled") == 5  # once per change of size
    for i in range(6):
        r = size_ratio((640, 480), SIZES.get(i, (640, 480)))
        want = rescale_box(same.boxes[i], r)  # the box on the same-size copy, scaled
        np.testing.assert_allclose(mixed.boxes[i], want, atol=4.0 * float(r.max()),
                                   err_msg=f"frame {i}")  # fmt: skip


@pytest.mark.usefixtures("shared_data")
def test_mixed_folder_overlay_is_letterboxed_not_stretched(mixed_run):
    tmp, images, _ = mixed_run
    frames = _overlay_frames(tmp / "mixed.mp4")
    assert len(frames) == 6 and all(f.shape == (480, 640, 3) for f in frames)

    def diff(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a.astype(float) - b.astype(float)).mean())

    # 480x360: its own scale, centred, black around it; not stretched to the canvas.
    small = frames[4]
    assert small[:56].max() < 30 and small[-56:].max() < 30
    assert small[:, :76].max() < 30 and small[:, -76:].max() < 30
    centred = np.zeros((480, 640, 3), np.uint8)
    centred[60:420, 80:560] = images[4]
    stretched = cv2.resize(images[4], (640, 480))
    assert diff(small, centred) < 6.0 < diff(small, stretched)
    # 800x600: downscaled to the canvas (same aspect ratio), not cut to its top-left corner.
    big = frames[1]
    scaled = cv2.resize(images[1], (640, 480), interpolation=cv2.INTER_AREA)
    assert diff(big, scaled) < 6.0 < diff(big, images[1][:480, :640])

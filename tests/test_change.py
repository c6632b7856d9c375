"""Still targets reuse their last computed outputs (steptrack.tracking.change): the pure
change test on hand-made arrays, then the Tracker over the scripted runner (which rule
stops a reuse, what the batched call holds, snapshot/restore) and over the real fly bundle
(a still clip reuses, the walking demo clip hardly does)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from steptrack.errors import ParameterError
from steptrack.geometry import Crop
from steptrack.tracking.change import (
    NOISE_FLOOR,
    background_level,
    change_level,
    crop_box,
    crops_overlap,
    difference,
    may_reuse,
    splice,
    still,
    thumbnail,
    update_noise,
)
from steptrack.tracking.tracker import Tracker, TrackerConfig

from .scripted import CONFIDENT, LOST, Look, ScriptedRunner

# ------------------------------------------------------------------ pure pieces


def test_thumbnail_is_the_grey_block_mean():
    px = np.zeros((8, 8, 3), np.float32)
    px[:4, :4] = 60.0  # grey 60 in the top-left block
    px[4:, 4:, 0] = 100.0  # blue 100 in the bottom-right block: grey 11.4 (BGR weights)
    px[4:6, 4:6, 1] = 100.0  # and a quarter of it green 100: + 58.7 / 4
    np.testing.assert_allclose(
        thumbnail(px, side=2), [[60.0, 0.0], [0.0, 11.4 + 58.7 / 4]], rtol=1e-5
    )
    assert thumbnail(np.full((6, 6), 7, np.uint8), side=3).tolist() == [[7.0] * 3] * 3


def test_change_is_the_largest_cell_and_background_the_median():
    ref = np.zeros((3, 3), np.float32)
    now = np.array([[1, 0, 2], [0, 50, 0], [0, 1, 0]], np.float32)  # a leg moved in one cell
    d = difference(now, ref)
    assert change_level(d) == 50.0
    assert background_level(d) == 0.0  # 5 of 9 cells unchanged
    assert difference(ref, now).tolist() == d.tolist()  # absolute


def test_noise_starts_at_the_first_sample_and_follows_slowly_within_twice_its_level():
    assert update_noise(None, 2.0) == 2.0
    assert update_noise(None, 0.0) == NOISE_FLOOR  # a clean video: the floor
    assert update_noise(2.0, 3.0, rate=0.1) == pytest.approx(2.1)
    assert update_noise(2.0, 1000.0, rate=0.1) == pytest.approx(2.2)  # counts as 4.0
    assert update_noise(4.0, 0.0, rate=0.5) == pytest.approx(2.0)
    assert update_noise(NOISE_FLOOR + 0.1, 0.0, rate=1.0) == NOISE_FLOOR


@pytest.mark.parametrize(
    "change,noise,threshold,expected",
    [
        (8.0, 1.0, 8.0, True),  # at the threshold
        (8.01, 1.0, 8.0, False),
        (0.0, None, 8.0, False),  # no noise measured yet
        (7.9, 0.0, 8.0, True),  # the floor: 8 x 1 grey level
        (8.1, 0.5, 8.0, False),
        (0.0, 1.0, 0.0, False),  # threshold 0: never
    ],
)
def test_still(change, noise, threshold, expected):
    assert still(change, noise, threshold) is expected


def test_may_reuse_needs_every_rule():
    ok = dict(has_reference=True, reuses=0, max_reuses=2, lost=False, overlaps=False)
    assert may_reuse(**ok, update_due=False)
    assert not may_reuse(**ok, update_due=True)
    assert not may_reuse(**(ok | {"has_reference": False}), update_due=False)
    assert not may_reuse(**(ok | {"lost": True}), update_due=False)
    assert not may_reuse(**(ok | {"overlaps": True}), update_due=False)
    assert may_reuse(**(ok | {"reuses": 1}), update_due=False)
    assert not may_reuse(**(ok | {"reuses": 2}), update_due=False)  # the cap


def test_crop_box_and_overlaps():
    c = Crop(origin=(10.0, 20.0), scale=2.0, size=40)  # 20 image pixels
    assert crop_box(c).tolist() == [10.0, 20.0, 30.0, 40.0]
    a, b, far = [0, 0, 10, 10], [9, 9, 19, 19], [50, 50, 60, 60]
    boxes = [[np.array(a, float)], [np.array(b, float)], [np.array(far, float)]]
    assert crops_overlap(boxes) == [True, True, False]
    touching = [[np.array(a, float)], [np.array([10, 0, 20, 10], float)]]  # share an edge only
    assert crops_overlap(touching) == [False, False]
    # a target's own two crops never count; another's second one does
    assert crops_overlap([[np.array(a, float), np.array(a, float)]]) == [False]
    two = [[np.array(a, float)], [np.array(far, float), np.array(b, float)]]
    assert crops_overlap(two) == [True, True]


def test_splice_puts_computed_reused_and_search_rows_in_place():
    out = {"x": np.array([[1.0], [3.0], [9.0]])}  # targets 1 and 3, then one search row
    got = splice(out, [1, 3], {0: {"x": np.array([0.5])}, 2: {"x": np.array([2.5])}}, 4)
    assert got["x"][:, 0].tolist() == [0.5, 1.0, 2.5, 3.0, 9.0]
    only = splice({}, [], {0: {"x": np.array([4.0])}}, 1)  # the graph did not run
    assert only["x"].tolist() == [[4.0]]
    with pytest.raises(ValueError):
        splice(out, [1, 3], {}, 4)


def test_settings_are_checked_in_one_line():
    for bad in ({"reuse_threshold": 0.0}, {"reuse_threshold": -1}, {"reuse_max": 0}):
        with pytest.raises(ParameterError) as e:
            TrackerConfig(**bad)
        assert "\n" not in str(e.value) and next(iter(bad)) in str(e.value)
    with pytest.raises(ParameterError, match="true or false"):
        TrackerConfig(reuse=1)


# ------------------------------------------------------- tracker over the scripted runner

FAR = np.array([[40.0, 40.0, 20.0, 20.0], [220.0, 150.0, 20.0, 20.0]])  # xywh, crops apart
RNG = np.random.default_rng(0)
BACKGROUND = RNG.integers(90, 110, size=(240, 320, 3)).astype(np.uint8)


def _frame(shift: int = 0, noise: int = 0, seed: int = 0) -> np.ndarray:
    """The background with an 'animal' (a dark square) at x 45 + shift, and +-noise grey."""
    f = BACKGROUND.astype(np.int16)
    if noise:
        f += np.random.default_rng(seed).integers(-noise, noise + 1, size=f.shape, dtype=np.int16)
    f[45:55, 45 + shift : 55 + shift] = 10
    f[155:165, 225:235] = 10
    return np.clip(f, 0, 255).astype(np.uint8)


def _tracker(boxes=FAR, **kw) -> tuple[Tracker, ScriptedRunner]:
    r = ScriptedRunner()
    settings = {"reuse": True, "reuse_threshold": 8.0, "reuse_max": 100} | kw
    settings.setdefault("min_update_interval", 1000)  # no memory updates unless a test asks
    tr = Tracker(runner=r, **settings)
    tr.init(_frame(), boxes)
    return tr, r


def _batch_sizes(r: ScriptedRunner, since: int) -> list[int]:
    """Rows of each frame-graph call from call ``since`` on."""
    return [len(c["weights"]) for c in r.frame_caches[since:]]


def test_a_still_clip_reuses_and_the_graph_runs_only_for_the_others():
    tr, r = _tracker()
    first = tr.step(_frame(noise=2, seed=1))  # computed: the reference
    second = tr.step(_frame(noise=2, seed=2))  # the first noise sample: computed
    calls = r.frame_calls
    res = [tr.step(_frame(noise=2, seed=s)) for s in range(3, 8)]
    assert [[t.reused for t in x] for x in (first, second, *res)] == [[False] * 2] * 2 + [
        [True, True]
    ] * 5
    assert r.frame_calls == calls  # nothing moved: no frame-graph call at all
    for x in res:  # exactly the last computed frame's outputs
        for t, t0 in zip(x, second):
            np.testing.assert_array_equal(t.box_xyxy, t0.box_xyxy)
            np.testing.assert_array_equal(t.keypoints, t0.keypoints)
            assert (t.box_score, t.memory_updated, t.lost) == (t0.box_score, False, False)
    assert tr.stats.reused == 10 and tr.stats.target_frames == 7 * 2
    # target 0's animal moves: it alone goes into the batch, target 1 still reuses
    r.show(Look(cell=(3, 2)))
    moved = tr.step(_frame(shift=4))
    assert [t.reused for t in moved] == [False, True]
    assert _batch_sizes(r, calls) == [1]
    assert not np.array_equal(moved[0].box_xyxy, second[0].box_xyxy)  # its own new outputs


def test_a_moving_animal_is_computed_every_frame():
    tr, r = _tracker()
    res = [tr.step(_frame(shift=s)) for s in range(1, 8)]
    assert [t.reused for x in res for t in x][::2] == [False] * 7  # target 0 walks
    assert [t.reused for t in res[-1]] == [False, True]  # target 1 sits


def test_off_by_default_setting_and_threshold_stop_reuse():
    for kw in ({"reuse": False}, {"reuse_threshold": 1e-6}):
        tr, r = _tracker(**kw)
        res = [tr.step(_frame(noise=2, seed=s)) for s in range(6)]
        assert not any(t.reused for x in res for t in x) and tr.stats.reused == 0
        assert r.frame_calls == 2 + 6


def test_never_across_a_memory_update():
    tr, r = _tracker(min_update_interval=4)
    flags = []
    for s in range(10):
        res = tr.step(_frame(noise=1, seed=s))
        flags.append([(t.reused, t.memory_updated) for t in res][0])
    # update every 4th frame; the frame after it is computed (new cache); one reuse between
    assert flags == [
        (False, False),  # reference
        (False, False),  # first noise sample
        (True, False),
        (False, True),  # update due: computed, no reference
        (False, False),  # computed with the new memory: the reference
        (True, False),
        (True, False),
        (False, True),
        (False, False),
        (True, False),
    ]


def test_reuses_are_capped():
    tr, r = _tracker(reuse_max=2)
    flags = [tr.step(_frame()).targets[0].reused for _ in range(9)]
    assert flags == [False, False, True, True, False, True, True, False, True]


def test_a_lost_target_and_the_frames_after_it_are_computed():
    tr, r = _tracker(reacquire=False)
    for _ in range(3):
        tr.step(_frame())
    calls = r.frame_calls
    assert [t.reused for t in tr.step(_frame())] == [True, True]
    r.show(LOST)  # the graph runs for target 0 only: its animal changed and it is lost
    res = tr.step(_frame(shift=2))
    assert [(t.reused, t.lost) for t in res] == [(False, True), (True, False)]
    assert tr.states[0].reference is None
    assert _batch_sizes(r, calls)[0] == 1  # target 0 (and its search crops) only
    res = tr.step(_frame(shift=2))  # found again on a computed frame
    assert [(t.reused, t.lost) for t in res][0] == (False, False)


def test_a_reacquired_target_is_not_a_reference():
    tr, r = _tracker(reacquire=True)
    for _ in range(3):
        tr.step(_frame())
    r.show(LOST)  # target 0 lost (its animal moved: computed); target 1 reused throughout
    assert [(t.lost, t.reused) for t in tr.step(_frame(shift=2))] == [(True, False), (False, True)]
    budget = tr.config.search_budget
    r.show(LOST, CONFIDENT, *[LOST] * (budget - 1))  # seen on the first search crop
    res = tr.step(_frame(shift=2))
    assert res[0].lost and res[1].reused
    assert _batch_sizes(r, r.frame_calls - 1) == [1 + budget]  # target 1 is not in it
    r.show(LOST, CONFIDENT, *[LOST] * (budget - 1))  # confirmed: taken back
    res = tr.step(_frame(shift=2))
    assert res[0].reacquired and not res[0].reused and res[1].reused
    assert tr.states[0].reference is None  # a re-acquired frame is no reference
    res = tr.step(_frame(shift=2))
    assert not res[0].reused and tr.states[0].reference is not None


def test_targets_whose_crops_overlap_are_never_reused():
    near = np.array([[40.0, 40.0, 20.0, 20.0], [75.0, 40.0, 20.0, 20.0]])  # crops 40 px wide
    tr, r = _tracker(boxes=near)
    res = [tr.step(_frame()) for _ in range(5)]
    assert not any(t.reused for x in res for t in x)
    assert all(st.reference is None for st in tr.states)


def test_top_down_and_full_recompute_never_reuse():
    tr, _ = _tracker()
    assert not any(t.reused for _ in range(5) for t in tr.step(_frame(), boxes_xywh=FAR))
    tr, _ = _tracker(full_recompute=True)
    assert not any(t.reused for _ in range(5) for t in tr.step(_frame()))


def test_snapshot_restore_carries_references_and_noise():
    tr, r = _tracker(reuse_max=3)
    for s in range(3):
        tr.step(_frame(noise=1, seed=s))
    state = tr.snapshot()
    assert state.noise is not None and all(t.reference is not None for t in state.targets)
    fresh = Tracker(runner=ScriptedRunner(), reuse=True, reuse_max=3, min_update_interval=1000)
    fresh.restore(state)
    for s in range(3, 9):
        a, b = tr.step(_frame(noise=1, seed=s)), fresh.step(_frame(noise=1, seed=s))
        assert [t.reused for t in a] == [t.reused for t in b]
        for ta, tb in zip(a, b):
            np.testing.assert_array_equal(ta.keypoints, tb.keypoints)
    assert tr.stats.reused > 0 and fresh.stats.reused == tr.stats.reused - 2


def test_reinit_and_rescale_drop_the_reference():
    tr, _ = _tracker()
    for _ in range(3):
        tr.step(_frame())
    tr.reinit(_frame(), {"0": FAR[0]})
    assert tr.states[0].reference is None and tr.states[1].reference is not None
    tr.rescale(320, 240)  # same size: still dropped (its crop is in the old pixels)
    assert all(st.reference is None for st in tr.states)
    assert not any(t.reused for t in tr.step(_frame()))


def test_the_settings_reach_the_command_line_and_the_run_record(tmp_path, monkeypatch, capsys):
    import steptrack.model.bundle
    from steptrack import cli

    from .reliability_support import fake_bundle, install_fakes, write_clip

    made = install_fakes(monkeypatch.setattr, tmp_path / ".bundles")
    bundle = fake_bundle(tmp_path / ".bundles" / "blk", "blk")
    monkeypatch.setattr(steptrack.model.bundle, "load", lambda name: bundle)
    monkeypatch.chdir(tmp_path)
    clip = write_clip(tmp_path / "c.avi", 6)
    common = ["track", str(clip), "--model", "blk", "--box", "10,10,30,20", "--max-frames", "4"]
    common.append("--quiet")
    assert cli.main([*common, "--reuse-threshold", "0", "--out", "bad.csv"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--reuse-threshold must be between 0 and 1000" in err
    assert not (tmp_path / "bad.csv").exists()
    assert cli.main([*common, "--no-reuse", "--reuse-max", "3", "--out", "t.csv"]) == 0
    job = made[-1].job
    assert (job.config.reuse, job.config.reuse_max) == (False, 3)
    assert job.record["tracker"]["reuse"] is False and job.record["tracker"]["reuse_max"] == 3
    assert cli.main([*common, "--out", "u.csv"]) == 0
    assert made[-1].job.record["tracker"]["reuse"] is TrackerConfig().reuse


def test_a_job_counts_its_reused_target_frames(tmp_path):
    """``steptrack.track`` on the demo clip's first frame held (nothing moves): the summary's
    ``reused`` is the tracks CSV's reused rows, and there are some."""
    import csv

    import cv2
    import steptrack
    from steptrack.io.boxes import load_boxes_file

    data = Path(steptrack.__file__).parent / "data"
    ok, first = cv2.VideoCapture(str(data / "demo_flies.mp4")).read()
    assert ok
    video = tmp_path / "frozen.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, first.shape[1::-1])
    for _ in range(12):
        w.write(first)
    w.release()
    boxes = {s.target_id: s.box for s in load_boxes_file(data / "demo_flies_boxes.json")}
    out = tmp_path / "frozen.csv"
    summary = steptrack.track(video, boxes, out=out, reuse=True, threads=1)
    with open(out, newline="") as f:
        rows = [r for r in csv.DictReader(r for r in f if not r.startswith("#"))]
    assert summary.reused == sum(r["reused"] == "1" for r in rows) > 0

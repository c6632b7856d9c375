"""Predicted poses: constant velocity and the Kalman filter on hand-made tracks, and a live
run whose processor sees each pose moved ahead by the velocity of its rows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.io.boxes import load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live
from steptrack.live.capture import Stamp
from steptrack.live.predict import PredictConfig, PredictingSinks, Predictor
from steptrack.results import FrameResult, TargetResult

from .live_clock import FakeClock
from .live_processors import Poses
from .live_support import BOXES, CLIP, read_rows


def frame(i, xy, score=1.0, lost=False, tid="a"):
    kp = np.array([[xy[0], xy[1], score], [50.0, 50.0, 1.0]])
    box = np.array([xy[0] - 5, xy[1] - 5, xy[0] + 5, xy[1] + 5], float)
    return FrameResult(i, (TargetResult(tid, box, 1.0, kp, False, lost),))


def test_constant_velocity_by_hand():
    p = Predictor(PredictConfig(20.0, "velocity"), pcutoff=0.5)
    p.update(0.0, frame(0, (10.0, 20.0)))
    p.update(0.04, frame(1, (14.0, 18.0)))  # 100 px/s right, 50 px/s up
    out = p.predict(frame(1, (14.0, 18.0)), 0.02)
    np.testing.assert_allclose(out[0].keypoints[0], [16.0, 17.0, 1.0])
    np.testing.assert_allclose(out[0].keypoints[1], [50.0, 50.0, 1.0])  # it did not move
    np.testing.assert_allclose(out[0].box_xyxy, [11.0, 12.0, 21.0, 22.0])
    low = frame(2, (18.0, 16.0), score=0.3)  # under pcutoff: never moved
    p.update(0.08, low)
    assert p.predict(low, 0.02)[0].keypoints[0, 0] == 18.0
    gone = frame(3, (22.0, 14.0), lost=True)
    p.update(0.12, gone)
    assert p.predict(gone, 0.02)[0] is gone[0]


def test_no_velocity_across_a_gap_longer_than_max_gap():
    p = Predictor(PredictConfig(20.0, "velocity", max_gap_s=0.1), pcutoff=None)
    p.update(0.0, frame(0, (10.0, 20.0)))
    p.update(0.5, frame(1, (60.0, 20.0)))
    assert p.predict(frame(1, (60.0, 20.0)), 0.05)[0].keypoints[0, 0] == 60.0


def test_the_kalman_filter_learns_a_steady_motion():
    p = Predictor(PredictConfig(50.0, "kalman", q=1e3, r=1.0), pcutoff=None)
    for i in range(60):  # 200 px/s along x
        p.update(i * 0.04, frame(i, (8.0 * i, 5.0)))
    out = p.predict(frame(59, (8.0 * 59, 5.0)), 0.05)
    assert out[0].keypoints[0, 0] == pytest.approx(8.0 * 59 + 10.0, abs=0.2)
    assert out[0].keypoints[0, 1] == pytest.approx(5.0, abs=0.05)


def test_bad_settings_are_one_line():
    with pytest.raises(InputError, match="--predict-model"):
        PredictConfig(10.0, "spline")
    with pytest.raises(InputError, match="--predict-ms"):
        PredictConfig(-5.0)


def test_auto_predicts_to_the_moment_of_sending():
    clock = FakeClock(mono=1000.0)
    seen = []
    inner = SimpleNamespace(write=lambda i, f, r: seen.append(r), close=lambda: None,
                            abort=lambda: None)  # fmt: skip
    fc = SimpleNamespace(clock=clock, stamp=Stamp(0, 1000.0, 1.8e9))
    sink = PredictingSinks([inner], Predictor(PredictConfig(None, "velocity"), None), fc)  # type: ignore[arg-type]
    sink.write(0, None, frame(0, (0.0, 0.0)))
    fc.stamp = Stamp(1, 1000.04, 1.8e9)
    clock.advance(0.07)  # the pose is ready 30 ms after its capture
    assert sink.horizon_s() == pytest.approx(0.03)
    sink.write(1, None, frame(1, (4.0, 0.0)))  # 100 px/s
    assert seen[-1][0].keypoints[0, 0] == pytest.approx(7.0)


def test_a_live_run_hands_processors_the_pose_moved_by_its_rows_velocity(tmp_path):
    Poses.instances.clear()
    out = tmp_path / "run"
    opts = LiveOptions(
        source=str(CLIP), out_dir=out, boxes=tuple(load_boxes_file(BOXES)), quiet=True,
        capture=CaptureConfig(drop="none", max_frames=12, realtime=True),  # ~40 ms apart
        predict=PredictConfig(40.0, "velocity"),
        processors=("tests.live_processors:Poses",),
    )  # fmt: skip
    run_live(opts)
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    (rec,) = Poses.instances
    assert [c[0] for c in rec.calls] == list(range(12))
    by = {(int(r["frame"]), r["target"]): r for r in rows}
    for f, kps in rec.calls[1:]:
        for j, tid in enumerate(("fly0", "fly1")):
            now, before = by[(f, tid)], by[(f - 1, tid)]
            dt = float(now["capture_s"]) - float(before["capture_s"])
            for k in ("head", "thorax"):
                x, x0 = float(now[f"{k}_x"]), float(before[f"{k}_x"])
                want = x + (x - x0) / dt * 0.04 if 0 < dt <= 0.25 else x
                assert kps[j][("head", "thorax").index(k), 0] == pytest.approx(want, abs=0.05)

"""Tracks CSV, DeepLabCut and SLEAP writers: round trips, masking, partial files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.io.dlc import scorer_name, write_dlc
from steptrack.io.tracks import (
    TracksWriter,
    header,
    last_complete_frame,
    partial_path,
    rows_for,
)
from steptrack.io.tracks_read import read_tracks
from steptrack.results import FrameResult, TargetResult

KP = ("head", "thorax", "tail")
IDS = ("male", "female")


def _result(frame: int, rng: np.random.Generator) -> FrameResult:
    targets = []
    for j, tid in enumerate(IDS):
        x, y = 100.0 * j + frame, 50.0 + frame
        kp = np.column_stack(
            [x + rng.uniform(0, 20, 3), y + rng.uniform(0, 20, 3), rng.uniform(0, 1, 3)]
        )
        kp[2, 2] = 0.05  # always below the cutoff
        targets.append(
            TargetResult(
                tid,
                np.array([x, y, x + 30.5, y + 20.25]),
                0.9 - 0.01 * frame,
                kp,
                frame % 2 == 0,
                frame == 3,
            )
        )
    return FrameResult(frame, tuple(targets))


def _write(path, frames, pcutoff=None, failed=()):
    rng = np.random.default_rng(0)
    results = {}
    with TracksWriter(path, KP, pcutoff=pcutoff, flush_every=2) as w:
        for f in frames:
            res = None if f in failed else _result(f, rng)
            results[f] = res
            w.write(f, res, IDS)
    return results


def test_rows_for_failed_frame_and_pcutoff():
    rows = rows_for(7, None, IDS, len(KP))
    assert [r.target for r in rows] == list(IDS)
    assert all(r.decode_failed and np.isnan(r.keypoints).all() for r in rows)
    res = _result(1, np.random.default_rng(1))
    rows = rows_for(1, res, IDS, len(KP), pcutoff=0.1)
    assert np.isnan(rows[0].keypoints[2, :2]).all()
    assert rows[0].keypoints[2, 2] == pytest.approx(0.05)  # score kept
    assert rows[0].box_score == pytest.approx(0.89) and not rows[0].decode_failed


def test_csv_round_trip(tmp_path):
    out = tmp_path / "t.tracks.csv"
    results = _write(out, range(6), pcutoff=0.1, failed={4})
    assert out.exists() and not partial_path(out).exists()
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(header(KP))
    assert lines[0].startswith(
        "frame,target,x1,y1,x2,y2,box_score,lost,memory_update,decode_failed,reacquired,contested,"
        "reused,head_x,head_y,head_score"
    )
    assert len(lines) == 1 + 6 * 2
    t = read_tracks(out)
    assert t.frames.tolist() == list(range(6))
    assert t.target_ids == list(IDS) and t.keypoint_names == KP
    assert t.keypoints.shape == (6, 2, 3, 3) and t.boxes.shape == (6, 2, 4)
    r = results[2].targets[1]
    np.testing.assert_allclose(t.boxes[2, 1], r.box_xyxy, atol=1e-3)
    np.testing.assert_allclose(t.keypoints[2, 1, :2], r.keypoints[:2], atol=1e-3)
    np.testing.assert_allclose(t.box_score[2, 1], r.box_score, atol=1e-4)
    assert np.isnan(t.keypoints[:, :, 2, :2][[0, 1, 2, 3, 5]]).all()  # masked, score kept
    assert np.isfinite(t.keypoints[[0, 1, 2, 3, 5], :, 2, 2]).all()
    assert t.decode_failed[4].all() and not t.decode_failed[[0, 1, 2, 3, 5]].any()
    assert np.isnan(t.boxes[4]).all() and np.isnan(t.keypoints[4]).all()
    assert t.lost[3].all() and not t.lost[[0, 1, 2]].any()
    assert t.memory_update[0].all() and not t.memory_update[1].any()


def test_reader_accepts_empty_nan_and_no_decode_column(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text(
        "frame,target,x1,y1,x2,y2,box_score,lost,memory_update,a_x,a_y,a_score\n"
        "0,m,1,2,3,4,0.5,0,1,,NaN,0.1\n"
        "1,m,1,2,3,4,0.5,1,0,5,6,0.9\n"
    )
    t = read_tracks(p)
    assert np.isnan(t.keypoints[0, 0, 0, :2]).all() and t.keypoints[1, 0, 0, 0] == 5
    assert t.lost.tolist() == [[False], [True]] and not t.decode_failed.any()
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError):
        read_tracks(bad)


def test_reacquired_and_contested_flags_round_trip_and_older_files_read_as_zero(tmp_path):
    import dataclasses

    out = tmp_path / "t.csv"
    with TracksWriter(out, KP) as w:
        for f in range(3):
            res = _result(f, np.random.default_rng(f))
            a, b = res.targets
            res = FrameResult(
                f,
                (
                    dataclasses.replace(a, reacquired=f == 1),
                    dataclasses.replace(b, contested=f == 2),
                ),
            )
            w.write(f, res, IDS)
    t = read_tracks(out)
    assert t.reacquired.tolist() == [[False, False], [True, False], [False, False]]
    assert t.contested.tolist() == [[False, False], [False, False], [False, True]]
    # a file of the version before ``contested``: the column is absent, the flags read 0
    lines = out.read_text().splitlines()
    cut = lines[0].split(",").index("contested")
    old = tmp_path / "old.csv"
    old.write_text(
        "\n".join(",".join(v for i, v in enumerate(line.split(",")) if i != cut) for line in lines)
        + "\n"
    )
    t_old = read_tracks(old)
    assert not t_old.contested.any() and t_old.reacquired.tolist() == t.reacquired.tolist()
    np.testing.assert_array_equal(t_old.keypoints, t.keypoints)


def test_failure_leaves_only_partial(tmp_path):
    out = tmp_path / "t.csv"
    with pytest.raises(RuntimeError):
        with TracksWriter(out, KP, flush_every=1) as w:
            w.write(0, _result(0, np.random.default_rng(0)), IDS)
            raise RuntimeError("killed")
    assert not out.exists()
    assert partial_path(out).exists()


def test_last_complete_frame_truncates_and_resume_matches(tmp_path):
    full = tmp_path / "full.csv"
    _write(full, range(8))
    text = full.read_text()
    lines = text.splitlines(keepends=True)
    # Killed mid-frame 5: frame 5's first row complete, second torn in half.
    part_path = partial_path(tmp_path / "resumed.csv")
    part_path.write_text("".join(lines[: 1 + 5 * 2 + 1]) + lines[1 + 11][:17])
    assert last_complete_frame(part_path, n_targets=2) == 4
    assert part_path.read_text() == "".join(lines[: 1 + 5 * 2])
    rng = np.random.default_rng(0)
    replay = {f: _result(f, rng) for f in range(8)}
    with TracksWriter(tmp_path / "resumed.csv", KP, resume=True) as w:
        for f in range(5, 8):
            w.write(f, replay[f], IDS)
    assert (tmp_path / "resumed.csv").read_text() == text
    # header only -> None; wrong header -> InputError on resume
    only = tmp_path / "h.csv.partial"
    only.write_text(lines[0])
    assert last_complete_frame(only, 2) is None
    with pytest.raises(InputError):
        TracksWriter(tmp_path / "h.csv", ("other",), resume=True)


@pytest.fixture()
def tracks(tmp_path):
    out = tmp_path / "t.csv"
    _write(out, range(5), pcutoff=0.1, failed={2})
    return read_tracks(out)


def test_dlc_csv_and_h5(tmp_path, tracks):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("tables")
    scorer = scorer_name("flies")
    csv_path = write_dlc(
        tmp_path / "o.csv",
        tracks.frames,
        tracks.keypoints,
        tracks.target_ids,
        tracks.keypoint_names,
        scorer,
    )
    h5_path = write_dlc(
        tmp_path / "o.h5",
        tracks.frames,
        tracks.keypoints,
        tracks.target_ids,
        tracks.keypoint_names,
        scorer,
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.csv", "o.h5", "t.csv"]
    a = pd.read_csv(csv_path, header=[0, 1, 2, 3], index_col=0)
    b = pd.read_hdf(h5_path, key="df_with_missing")
    assert list(b.columns.names) == ["scorer", "individuals", "bodyparts", "coords"]
    assert list(a.columns) == list(b.columns)
    assert b.columns[0] == (scorer, "male", "head", "x")
    assert b.columns[-1] == (scorer, "female", "tail", "likelihood")
    assert a.index.tolist() == b.index.tolist() == list(range(5))
    np.testing.assert_allclose(a.to_numpy(), b.to_numpy(), atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(b.to_numpy(), tracks.keypoints.reshape(5, -1), equal_nan=True)
    assert b.loc[2].isna().all()
    with pytest.raises(InputError):
        write_dlc(
            tmp_path / "o.txt",
            tracks.frames,
            tracks.keypoints,
            tracks.target_ids,
            tracks.keypoint_names,
            scorer,
        )


def test_slp(tmp_path, tracks):
    sio = pytest.importorskip("sleap_io")
    import cv2
    from steptrack.io.slp import write_slp

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (320, 240))
    for _ in range(5):
        w.write(np.zeros((240, 320, 3), np.uint8) + 50)
    w.release()
    out = write_slp(
        tmp_path / "o.slp",
        tracks.frames,
        tracks.keypoints,
        tracks.box_score,
        tracks.target_ids,
        tracks.keypoint_names,
        [(0, 1), (1, 2)],
        video,
    )
    assert not (tmp_path / "o.partial.slp").exists()
    labels = sio.load_slp(str(out))
    assert labels.skeleton.node_names == list(KP)
    assert labels.skeleton.edge_inds == [(0, 1), (1, 2)]
    assert [t.name for t in labels.tracks] == list(IDS)
    assert labels.videos[0].filename == str(video.resolve())
    by_frame = {lf.frame_idx: lf for lf in labels.labeled_frames}
    assert sorted(by_frame) == [0, 1, 3, 4]  # frame 2 failed to decode: no instances
    for fi, frame in enumerate(tracks.frames.tolist()):
        if frame == 2:
            continue
        for inst in by_frame[frame].instances:
            ti = tracks.target_ids.index(inst.track.name)
            pts = inst.numpy(scores=True)
            np.testing.assert_allclose(pts, tracks.keypoints[fi, ti], equal_nan=True, atol=1e-4)
            assert math.isclose(inst.score, tracks.box_score[fi, ti], abs_tol=1e-5)


# -- the same writers as pipeline sinks ----------------------------------------------------


def test_tracks_sink_close_abort_and_resume(tmp_path):
    from steptrack.io.sinks import TracksSink

    rng = np.random.default_rng(0)
    results = [_result(f, rng) for f in range(6)]
    full = tmp_path / "full.csv"
    sink = TracksSink(full, KP, IDS)
    for f, r in enumerate(results):
        sink.write(f, None, r)
    sink.close()
    assert full.exists() and not partial_path(full).exists()

    out = tmp_path / "t.csv"
    sink = TracksSink(out, KP, IDS)
    for f in range(3):
        sink.write(f, None, results[f])
    sink.abort()  # interrupted: the .partial stays, nothing final
    assert not out.exists() and last_complete_frame(partial_path(out), len(IDS)) == 2
    sink = TracksSink(out, KP, IDS, resume_after=2)  # replayed frames are not written again
    for f, r in enumerate(results):
        sink.write(f, None, r)
    sink.close()
    assert out.read_text() == full.read_text()


def test_overlay_sink_draws_failed_frames_and_abort_removes(tmp_path):
    import cv2
    from steptrack.io.sinks import OverlaySink

    frame = np.full((60, 80, 3), 30, np.uint8)
    res = _result(0, np.random.default_rng(0))
    sink = OverlaySink(tmp_path / "o.avi", 10, (80, 60), [(0, 1)], 0.5)
    sink.write(0, frame, res)
    sink.write(1, None, None)  # decode failure: a placeholder frame
    sink.close()
    cap = cv2.VideoCapture(str(sink.path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    cap.release()
    sink = OverlaySink(tmp_path / "p.avi", 10, (80, 60), [], 0.5)
    sink.write(0, frame, res)
    sink.abort()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("p")) == []


def test_reused_flag_round_trips_and_files_before_it_read_as_zero(tmp_path):
    import dataclasses

    out = tmp_path / "t.csv"
    with TracksWriter(out, KP) as w:
        for f in range(3):
            a, b = _result(f, np.random.default_rng(f)).targets
            w.write(f, FrameResult(f, (a, dataclasses.replace(b, reused=f > 0))), IDS)
    lines = out.read_text().splitlines()
    assert [line.split(",")[12] for line in lines] == ["reused", "0", "0", "0", "1", "0", "1"]
    t = read_tracks(out)
    assert t.reused.tolist() == [[False, False], [False, True], [False, True]]
    # a file of the version before ``reused`` (it ended at ``contested``): read as 0
    cut = lines[0].split(",").index("reused")
    old = tmp_path / "old.csv"
    old.write_text(
        "\n".join(",".join(v for i, v in enumerate(line.split(",")) if i != cut) for line in lines)
        + "\n"
    )
    t_old = read_tracks(old)
    assert not t_old.reused.any() and t_old.contested.tolist() == t.contested.tolist()
    np.testing.assert_array_equal(t_old.keypoints, t.keypoints)

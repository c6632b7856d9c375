"""Identity metrics (steptrack.analysis.identity): hand-computed cases and py-motmetrics."""

from __future__ import annotations

import math

import motmetrics as mm
import numpy as np
import pytest
from steptrack.analysis import identity as I

NAN = np.nan
A = [0.0, 0.0, 10.0, 10.0]  # two animals far apart
B = [100.0, 0.0, 110.0, 10.0]


def _gt(frames: int = 10) -> np.ndarray:
    gb = np.zeros((frames, 2, 4))
    gb[:, 0], gb[:, 1] = A, B
    return gb


def test_perfect_track():
    gb = _gt()
    r = I.identity_metrics(gb.copy(), gb, fps=30.0)
    assert r["idf1"] == 1.0 and r["idp"] == 1.0 and r["idr"] == 1.0
    assert (r["idtp"], r["idfp"], r["idfn"], r["id_switches"]) == (20, 0, 0, 0)
    assert r["switches_per_hour"] == 0.0
    assert [t["longest_run"] for t in r["per_target"]] == [10, 10]
    assert r["min_longest_run"] == 10 and r["id_assignment"] == [0, 1]


def test_swap_in_the_middle():
    gb = _gt()
    pb = gb.copy()
    pb[5:] = gb[5:, ::-1]  # target 0 follows animal 0 on frames 0-4, animal 1 on 5-9
    r = I.identity_metrics(pb, gb, fps=25.0)
    assert r["idf1"] == pytest.approx(0.5)
    assert (r["idtp"], r["idfp"], r["idfn"]) == (10, 10, 10)
    assert r["id_switches"] == 2 and [g["switches"] for g in r["per_gt"]] == [1, 1]
    assert r["hours"] == pytest.approx(10 / 25 / 3600)
    assert r["switches_per_hour"] == pytest.approx(2 / (10 / 25 / 3600))
    assert [t["longest_run"] for t in r["per_target"]] == [5, 5]
    assert r["min_longest_run"] == 5


def test_lost_for_three_frames():
    gb = _gt()[:, :1]
    pb = gb.copy()
    lost = np.zeros((10, 1), bool)
    lost[4:7] = True  # the box is still written but a lost target is no prediction
    r = I.identity_metrics(pb, gb, lost)
    assert (r["idtp"], r["idfp"], r["idfn"]) == (7, 0, 3)
    assert r["idf1"] == pytest.approx(14 / 17)
    assert r["idp"] == 1.0 and r["idr"] == pytest.approx(0.7)
    assert r["id_switches"] == 0  # re-found by the same target: no switch
    assert r["per_target"][0]["longest_run"] == 4
    assert math.isnan(r["switches_per_hour"])  # no fps
    # a NaN box is no prediction either
    pb[4:7] = NAN
    assert I.identity_metrics(pb, gb)["idtp"] == 7


def test_extra_false_track():
    gb = _gt()[:, :1]
    pb = np.concatenate([gb, np.tile(np.array([[[300.0, 300, 320, 320]]]), (10, 1, 1))], axis=1)
    r = I.identity_metrics(pb, gb)
    assert (r["idtp"], r["idfp"], r["idfn"]) == (10, 10, 0)
    assert r["idf1"] == pytest.approx(20 / 30)
    assert r["id_assignment"] == [0]
    assert [t["longest_run"] for t in r["per_target"]] == [10, 0]
    assert r["min_longest_run"] == 10  # over targets that hold an animal
    assert r["id_switches"] == 0


def test_switch_to_a_new_track_and_back():
    gb = _gt(6)[:, :1]
    pb = np.full((6, 2, 4), NAN)
    pb[:2, 0] = A
    pb[2:4, 1] = A  # a new target takes over (1 switch), then the first one again (1 more)
    pb[4:, 0] = A
    r = I.identity_metrics(pb, gb)
    assert r["id_switches"] == 2
    assert (r["idtp"], r["idfp"], r["idfn"]) == (4, 2, 2)
    assert r["per_target"][0]["longest_run"] == 2


def test_overlap_threshold():
    gb = _gt(2)[:, :1]
    pb = gb.copy()
    pb[0, 0] = [0, 0, 10, 5]  # IoU 0.5: a match
    pb[1, 0] = [0, 0, 10, 4.9]  # below 0.5: none
    r = I.identity_metrics(pb, gb)
    assert (r["idtp"], r["idfp"], r["idfn"]) == (1, 1, 1)


def test_empty_cases():
    r = I.identity_metrics(np.zeros((0, 0, 4)), np.zeros((0, 0, 4)), fps=30.0)
    assert math.isnan(r["idf1"]) and r["id_switches"] == 0 and math.isnan(r["hours"])
    assert r["per_gt"] == [] and r["per_target"] == [] and r["min_longest_run"] == 0
    gb = _gt(3)
    r = I.identity_metrics(np.full((3, 1, 4), NAN), gb)  # nothing predicted
    assert (r["idf1"], r["idtp"], r["idfp"], r["idfn"]) == (0.0, 0, 0, 6)
    assert r["id_assignment"] == [-1, -1] and math.isnan(r["idp"]) and r["idr"] == 0.0
    r = I.identity_metrics(gb, np.full((3, 2, 4), NAN))  # nothing labelled
    assert (r["idf1"], r["idtp"], r["idfp"], r["idfn"]) == (0.0, 0, 6, 0)
    assert I.linear_assignment(np.zeros((0, 3))) == []


def test_bad_input():
    with pytest.raises(ValueError, match="frames"):
        I.identity_metrics(np.zeros((2, 1, 4)), np.zeros((3, 1, 4)))
    with pytest.raises(ValueError, match="lost"):
        I.identity_metrics(np.zeros((2, 1, 4)), np.zeros((2, 1, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="fps"):
        I.identity_metrics(np.zeros((2, 1, 4)), np.zeros((2, 1, 4)), fps=0)


def test_linear_assignment_is_optimal():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n, m = (int(x) for x in rng.integers(1, 6, 2))
        c = np.round(rng.random((n, m)) * 4)
        pairs = I.linear_assignment(c)
        assert len(pairs) == min(n, m)
        best = min(sum(c[i, j] for i, j in zip(rows, cols)) for rows, cols in _all_matchings(n, m))
        assert sum(c[i, j] for i, j in pairs) == pytest.approx(best)


def _all_matchings(n: int, m: int):
    import itertools

    if n <= m:
        for cols in itertools.permutations(range(m), n):
            yield range(n), cols
    else:
        for rows in itertools.permutations(range(n), m):
            yield rows, range(m)


def _random_sequence(rng: np.random.Generator, F: int, G: int, T: int):
    """Animals walking at random; targets follow them with noise, swaps, drop-outs, extras."""
    pos = rng.uniform(0, 200, (G, 2))
    size = rng.uniform(15, 30, (G, 1))
    follow = rng.permutation(max(G, T))[:T]  # animal each target follows (>= G: a stray)
    stray = rng.uniform(0, 200, (T, 2))
    gb = np.full((F, G, 4), NAN)
    pb = np.full((F, T, 4), NAN)
    lost = rng.random((F, T)) < 0.1
    for f in range(F):
        pos += rng.normal(0, 6, pos.shape)
        stray += rng.normal(0, 6, stray.shape)
        gb[f] = np.concatenate([pos - size / 2, pos + size / 2], axis=1)
        gb[f][rng.random(G) < 0.1] = NAN  # unlabelled
        if rng.random() < 0.1 and T >= 2:  # two targets exchange animals
            a, b = rng.choice(T, 2, replace=False)
            follow[a], follow[b] = follow[b], follow[a]
        for t in range(T):
            g = follow[t]
            c = pos[g] if g < G else stray[t]
            s = size[g] if g < G else size[0]
            c = c + rng.normal(0, s[0] * 0.15, 2)
            pb[f, t] = np.concatenate([c - s / 2, c + s / 2])
        pb[f][rng.random(T) < 0.05] = NAN
    return pb, gb, lost


def _iou_distance(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    """1 - IoU of xyxy boxes, NaN below IoU 0.5 (motmetrics 1.4's iou_matrix needs numpy < 2)."""
    lt = np.maximum(g[:, None, :2], h[None, :, :2])
    rb = np.minimum(g[:, None, 2:], h[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=-1)
    area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])  # noqa: E731
    d = 1.0 - inter / (area(g)[:, None] + area(h)[None, :] - inter)
    return np.where(d <= 0.5, d, np.nan)


def _motmetrics(pb: np.ndarray, gb: np.ndarray, lost: np.ndarray) -> dict:
    acc = mm.MOTAccumulator(auto_id=True)
    for f in range(len(gb)):
        gi = np.flatnonzero(np.all(np.isfinite(gb[f]), axis=-1))
        ti = np.flatnonzero(np.all(np.isfinite(pb[f]), axis=-1) & ~lost[f])
        acc.update(list(gi), list(ti), _iou_distance(gb[f, gi], pb[f, ti]))
    s = mm.metrics.create().compute(
        acc, metrics=["idf1", "idtp", "idfp", "idfn", "num_switches"], name="x"
    )
    return {k: float(s[k].iloc[0]) for k in s.columns}


@pytest.mark.parametrize("seed", range(12))
def test_against_motmetrics(seed: int):
    rng = np.random.default_rng(seed)
    G = int(rng.integers(1, 5))
    T = int(rng.integers(1, 6))
    pb, gb, lost = _random_sequence(rng, int(rng.integers(20, 80)), G, T)
    ours = I.identity_metrics(pb, gb, lost)
    ref = _motmetrics(pb, gb, lost)
    assert (ours["idtp"], ours["idfp"], ours["idfn"]) == (ref["idtp"], ref["idfp"], ref["idfn"])
    assert ours["idf1"] == pytest.approx(ref["idf1"])
    assert ours["id_switches"] == ref["num_switches"]


def test_evaluate_arrays_rows_carry_their_animals_identity_numbers():
    from steptrack.analysis.evaluation import evaluate_arrays

    gb = _gt()
    pb = gb.copy()
    pb[5:] = gb[5:, ::-1]
    kp = np.zeros((10, 2, 1, 2))
    res = evaluate_arrays(pb, kp, gb, kp, assignment=[0, 1], fps=25.0, gt_ids=["a", "b"])
    assert [d["idf1"] for d in res["targets"]] == [0.5, 0.5]
    assert [d["id_switches"] for d in res["targets"]] == [1, 1]
    ov = res["overall"]
    assert (ov["idf1"], ov["id_switches"]) == (0.5, 2)
    assert ov["switches_per_hour"] == pytest.approx(18000.0)
    assert res["identity"]["per_target"]["0"]["longest_run"] == 5
    assert set(res["identity"]["matching"]) == {"a", "b"}


@pytest.mark.usefixtures("shared_data")
def test_eval_cli_on_the_fly_labels(tmp_path, capsys):
    """Tracks made from the real fly labels, identities exchanged half way, one lost frame."""
    import json
    from pathlib import Path

    from steptrack.cli import main
    from steptrack.geometry import box_from_keypoints
    from steptrack.labels.readers import read_slp

    from .test_evaluate import SLP, _write_tracks

    pose = read_slp(SLP)
    lab = {lf.frame_index: lf for lf in pose.frames}
    rows = []
    for f in range(2400, 2410):
        by = {i.track: i.keypoints for i in lab[f].instances}
        pairs = (("track_0", "track_0"), ("track_1", "track_1"))
        if f >= 2405:
            pairs = (("track_0", "track_1"), ("track_1", "track_0"))
        for tid, g in pairs:
            kp = by[g] + 0.5
            rows.append((f, tid, box_from_keypoints(kp), int(f == 2402 and tid == "track_0"), kp))
    tr = _write_tracks(tmp_path / "t.csv", list(pose.keypoint_names), rows)
    out = Path(tmp_path / "eval.json")
    assert main(["eval", str(tr), str(SLP), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "IDF1%" in text and "IDsw" in text and "swaps" in text and "PDJ.05%" in text
    assert "identity switches: 2, 1.8e+04 per hour at 25 fps" in text
    res = json.loads(out.read_text())
    ident = res["identity"]
    # track_0 on fly 0 for 4 frames (lost on one), then on fly 1 for 5; track_1 the other
    # way round for 5 + 5: the best pairing for the clip takes the swapped halves, 5 + 5
    assert ident["matching"] == {"track_0": "track_1", "track_1": "track_0"}
    assert (ident["idtp"], ident["idfp"], ident["idfn"]) == (10, 9, 10)
    assert ident["idf1"] == pytest.approx(20 / 39)
    assert ident["fps"] == 25.0 and ident["id_switches"] == 2
    assert res["overall"]["idf1"] == pytest.approx(20 / 39)
    assert res["overall"]["switches_per_hour"] == pytest.approx(2 / (10 / 25 / 3600))
    assert [d["longest_run"] for d in ident["per_target"].values()] == [5, 5]
    assert ident["min_longest_run"] == 5
    # --fps overrides the video's header; a bad one is a one-line error
    assert main(["eval", str(tr), str(SLP), "--fps", "50"]) == 0
    assert "per hour at 50 fps" in capsys.readouterr().out
    assert main(["eval", str(tr), str(SLP), "--fps", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("steptrack: error: --fps must be > 0") and len(err.splitlines()) == 1


def test_identity_lines_from_a_json_result_without_frame_rate(tmp_path):
    import json

    from steptrack.analysis.evaluation import evaluate_arrays
    from steptrack.analysis.report import format_table, identity_lines, write_json

    gb = _gt(4)[:, :1]
    pb = np.full((4, 1, 4), NAN)  # nothing tracked: IDP is NaN, written as null
    kp = np.zeros((4, 1, 1, 2))
    res = evaluate_arrays(pb, kp, gb, kp, assignment=[0])
    back = json.loads(write_json(res, tmp_path / "e.json").read_text())
    assert back["identity"]["idp"] is None and back["identity"]["fps"] is None
    lines = identity_lines(back["identity"])
    assert "IDF1 0.0% (IDP -, IDR 0.0%)" in lines[0]
    assert lines[1] == "identity switches: 0, per hour: no frame rate known"
    assert lines[2].endswith("no track holds an animal")
    assert "IDF1%" in format_table(res)

"""benchmarks/fps.py works out of the box and writes the documented JSON (speed not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys

from .support import ROOT


def _fps(tmp_path, *extra: str, frames: str = "6"):
    out = tmp_path / "fps.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "fps.py"),
            "--frames",
            frames,
            "--repeats",
            "1",
            "--precision",
            "fp32",
            "--json",
            str(out),
            *extra,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(out.read_text()), r.stdout.splitlines()


def test_fps_default_run_tracks_the_demo_clip(tmp_path):
    """Without flags: the demo clip (real flies), 1, 2 and 4 targets (4: the clip twice side
    by side), cached and full in each section, nobody lost, the memory graph running."""
    d, lines = _fps(tmp_path, frames="20")
    assert lines[0].startswith("machine: ") and "cores, load average" in lines[0]
    assert "demo_flies.mp4 with runtime/data/demo_flies_boxes.json" in lines[0]
    assert [ln.split(":")[0] for ln in lines[2:5]] == [
        "[fp32] 1 target",
        "[fp32] 2 targets",
        "[fp32] 4 targets (1568x800, side by side)",
    ]
    assert all(
        "cached/full" in ln and "lost" in ln and "memory updates on" in ln for ln in lines[2:5]
    )
    assert "GFLOP/call" in lines[5] and lines[-1].startswith("cpu:")
    assert d["synthetic"] is False and d["video"].endswith("demo_flies.mp4")
    assert d["frames"] == 20 and d["targets"] == [1, 2, 4] and d["frame_size"] == [784, 800]
    p = d["precision"]["fp32"]
    assert set(p["sections"]) == {"1", "2", "4"}
    for n, s in p["sections"].items():
        assert s["targets"] == int(n) and s["side_by_side"] == (n == "4")
        assert s["cached_over_full"] > 0 and s["cached_over_full_cpu"] > 0
        assert s["load_average"] >= 0
        for v in ("cached", "full"):
            r = s[v]
            assert r["fps"] > 0 and abs(r["target_frames_per_s"] - r["fps"] * int(n)) < 1e-6
            assert abs(r["ms_per_frame"] * r["fps"] - 1000) < 1e-6
            assert r["lost_fraction"] < 0.05  # real flies: tracked, not re-acquired
            assert 0 < r["memory_update_fraction"] <= 1
    assert p["sections"]["4"]["frame_size"] == [1568, 800]
    assert {"cached", "full", "batched_per_target"} == set(d["fps"]) and d["full"] is False
    assert not {"reacquire", "sequential"} & set(p) and d["t100_s"] > 0


def test_fps_synthetic_behind_its_flag(tmp_path):
    d, lines = _fps(tmp_path, "--synthetic", "--targets", "1", "2")
    assert "synthetic 1024x1024 frames" in lines[0] and d["synthetic"] is True
    assert d["video"] == "synthetic" and d["frame_size"] == [1024, 1024]
    assert set(d["precision"]["fp32"]["sections"]) == {"1", "2"}
    assert lines[2].startswith("[fp32] 1 target: cached")


def test_fps_side_by_side_boxes():
    """4 targets: the clip twice side by side, the right half's boxes shifted by its width."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from fps import sections_frames

    frames = [np.zeros((8, 10, 3), np.uint8)] * 3
    boxes = np.array([[1.0, 2, 3, 4], [5, 1, 2, 2]])
    s = sections_frames(frames, boxes, [1, 2, 4, 5], copies=True)
    assert list(s) == [1, 2, 4] and s[1][1].tolist() == [[1, 2, 3, 4]] and not s[2][2]
    wide, b, side = s[4]
    assert side and wide[0].shape == (8, 20, 3)
    assert b.tolist() == [[1, 2, 3, 4], [5, 1, 2, 2], [11, 2, 3, 4], [15, 1, 2, 2]]


def test_fps_json_fields(tmp_path):
    d, lines = _fps(tmp_path, "--full", "--targets", "1", "2")
    assert {"cached", "full", "batched_per_target"} <= set(d["fps"])
    assert d["t100_s"] > 0 and d["threads"] == 2 and d["cpu"]
    p = d["precision"]["fp32"]
    assert set(p["stages_ms_per_frame"]) == {"crop", "frame_graph", "memory_graph", "postprocess"}
    assert p["gflop_per_call"]["frame"] > 0.1 and p["sequential"] > 0
    ra = p["reacquire"]  # on vs off where nobody is lost, then one target hidden
    assert ra["on_over_off"] > 0 and ra["lost_frames"] > 0 and ra["ms_per_lost_frame"] > 0
    assert ra["full_sweep_frames"] >= 1 and ra["search_budget"] >= 1
    assert not ra["lost_on_clip"] and p["reader_thread_speedup"] > 0
    assert any(ln.startswith("[fp32] decode + track:") for ln in lines)


def test_flops_counts_a_known_conv(tmp_path):
    """A single 3x3 conv 8->16 on 10x10 (same padding): 2 * 16*10*10 * 8*3*3 FLOPs."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from flops import graph_flops

    w = numpy_helper.from_array(np.zeros((16, 8, 3, 3), np.float32), "w")
    node = helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])
    g = helper.make_graph(
        [node],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 8, 10, 10])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        [w],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    p = tmp_path / "conv.onnx"
    onnx.save(m, str(p))
    f = graph_flops(p, targets=2)
    assert f["Conv"] == 2 * 2 * 16 * 10 * 10 * 8 * 3 * 3


def test_common_helpers(tmp_path):
    """benchmarks/_common.py: runs of True, --box parsing, JSON written only when asked."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _common import parse_boxes, true_runs, write_json

    assert true_runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)) == [(0, 2), (3, 4), (6, 7)]
    assert true_runs(np.zeros(3, bool)) == []
    assert parse_boxes(["1,2,3,4", "5,6,7.5,8"]).tolist() == [[1, 2, 3, 4], [5, 6, 7.5, 8]]
    write_json(None, {"a": 1})
    out = tmp_path / "r.json"
    write_json(out, {"a": 1})
    assert out.read_text() == '{\n  "a": 1\n}\n'


def test_decoder_choice_bundle_differs_only_in_its_decoder():
    import dataclasses

    import steptrack

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from decoder_choice import with_decoder

    bundle = steptrack.load("flies")
    for dec in ("offset", "vote"):
        b = with_decoder(bundle, dec)
        assert b.path == bundle.path and b.spec.geometry.kp_decoder == dec
        same = dataclasses.replace(b.spec.geometry, kp_decoder=bundle.spec.geometry.kp_decoder)
        assert dataclasses.replace(b.spec, geometry=same) == bundle.spec


def test_fps_reuse_switch_reports_the_reused_fraction(tmp_path):
    d, lines = _fps(tmp_path, "--reuse", "on", "--targets", "1")
    assert d["reuse"] == "on" and "reused" in lines[2] and "% of target-frames" in lines[2]
    s = d["precision"]["fp32"]["sections"]["1"]
    assert 0 <= s["cached"]["reused_fraction"] <= 1 and s["full"]["reused_fraction"] == 0
    d, lines = _fps(tmp_path, "--reuse", "off", "--targets", "1")
    assert (
        d["reuse"] == "off"
        and d["precision"]["fp32"]["sections"]["1"]["cached"]["reused_fraction"] == 0
    )


def test_reuse_benchmark_on_the_frozen_clip(tmp_path):
    """The demo clip's first frame held: most target-frames reuse, the reused keypoints are
    the on tracker's own, and the JSON says what was measured."""
    out = tmp_path / "reuse.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "reuse.py"), "--clips", "frozen",
         "--json", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(out.read_text())
    c = d["clips"]["frozen"]
    assert c["frames"] == 99 and c["targets"] == 2 and d["survey"] is None
    # memory updates every 5th frame: the frame after one is computed, the 3 between reuse
    assert 0.5 < c["reused_fraction"] < 0.7
    assert c["fps_on"] > 0 and c["fps_off"] > 0 and c["reused_keypoint_px_vs_off"]["count"] > 0
    assert r.stdout.startswith("frozen: 99 frames x 2 targets, reused ")


def test_split_cost_compares_like_with_like(tmp_path):
    """Split on and off track the same bits (checked by the script) and the JSON says so."""
    out = tmp_path / "split.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "split_cost.py"), "--targets", "2",
         "--repeats", "1", "--frames", "21", "--json", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    row = json.loads(out.read_text())["targets"]["2"]
    assert row["same_outputs"] is True and row["fps_split"] > 0 and row["fps_whole"] > 0
    assert len(row["ratios_per_pair"]) == 1
    assert r.stdout.startswith("2 targets: split ") and "same outputs: True" in r.stdout


def test_swap_kinds_on_a_hand_made_case():
    """benchmarks/swap_kinds.py: a lost row's swap, a merged tracked box's swap, and the
    memory updates and scores of merged rows, counted by hand."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from swap_kinds import kinds

    gt = np.array([[[0, 0, 10, 10], [20, 0, 30, 10]]] * 3, float)  # two animals, 3 frames
    boxes = gt.copy()
    boxes[1, 0] = [12, 0, 30, 10]  # frame 1: track 0 on animal 1 (long side 18 > 13): merged
    boxes[2, 1] = [0, 0, 10, 10]  # frame 2: track 1 on animal 0, lost
    lost = np.zeros((3, 2), bool)
    lost[2, 1] = True
    updated = np.zeros((3, 2), bool)
    updated[0] = True
    scores = np.array([[0.9, 0.8], [0.5, 0.7], [0.6, 0.1]])
    k = kinds(boxes, lost, gt, updated, scores)
    assert (k["swap_frames"], k["swap_rows"], k["on_lost_rows"], k["on_tracked_rows"]) == (
        2,
        2,
        1,
        1,
    )
    assert (k["tracked_and_merged"], k["merged_rows"], k["merged_while_another_is_lost"]) == (
        1,
        1,
        0,
    )
    assert (k["memory_updates_from_merged"], k["memory_updates"], k["lost_rows"]) == (0, 2, 1)
    # other tracked rows: 0.9, 0.8 (frame 0), 0.7 (frame 1), 0.6 (frame 2)
    assert k["median_score_merged"] == 0.5 and k["median_score_other_tracked"] == 0.75
    # on their own animal (IoU >= 0.5): 0.9, 0.8, 0.7, 0.6; off it: 0.5 (merged), 0.1 (lost)
    assert (k["rows_sure"], k["hits_sure"], k["rows_unsure"], k["hits_unsure"]) == (3, 1.0, 1, 0.0)
    assert k["box_score_auroc"] == 1.0
    # one keypoint an animal, at its box centre; the tracks' keypoints on it (a hit) or 5 px
    # off (a miss: PDJ@0.05 of a 14.1 px diagonal is 0.7 px), with their scores
    gt_kp = ((gt[..., :2] + gt[..., 2:]) / 2)[:, :, None]
    kp = np.concatenate([gt_kp.copy(), np.zeros((3, 2, 1, 1))], -1)
    kp[..., 2] = np.array([[0.9, 0.8], [0.3, 0.75], [0.2, 0.95]])[..., None]
    kp[1, 0, 0, 0] += 5  # score 0.3: a miss
    kp[2, 1, 0, 0] += 5  # score 0.95: a miss
    k = kinds(boxes, lost, gt, updated, scores, kp, gt_kp)
    assert (k["kp_sure"], k["kp_hits_sure"]) == (4, 0.75)  # 0.9, 0.8, 0.75 hit; 0.95 missed
    assert (k["kp_unsure"], k["kp_hits_unsure"]) == (2, 0.5)  # 0.2 hit; 0.3 missed


def test_lean_variants_start_from_the_shipped_architecture():
    """``variants.py --base shipped``: its base is the shipped bundle's NetConfig and every
    lean variant changes real NetConfig fields (a typo would time the shipped graph twice)."""
    import dataclasses

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import variants
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    from steptrack.export.network import NetConfig

    manifest = json.loads((ROOT / "models" / "flies" / "model.json").read_text())
    model = manifest["provenance"]["config"]["model"]
    base = variants.shipped_config()
    assert (base.crop_size, base.kp_stride, base.num_layers) == (
        model["crop_size"],
        model["kp_stride"],
        model["num_layers"],
    )
    names = {f.name for f in dataclasses.fields(NetConfig)}
    for change in variants.LEAN.values():
        assert set(change) <= names
        assert all(getattr(base, k) != v for k, v in change.items())

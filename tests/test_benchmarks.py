"""benchmarks/fps.py works out of the box and writes the documented JSON (speed not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys

from .support import ROOT


def _fps(tmp_path, *extra: str):
    out = tmp_path / "fps.json"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "fps.py"), "--frames", "6",
                        "--repeats", "1", "--targets", "2", "--precision", "fp32",
                        "--json", str(out), *extra], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(out.read_text()), r.stdout.splitlines()


def test_fps_default_run_is_the_short_one(tmp_path):
    """Without --full: cached, batched and GFLOP lines in that order, no long sections."""
    d, lines = _fps(tmp_path)
    assert lines[1].startswith("[fp32] 1 target: cached") and "batched" in lines[2]
    assert "GFLOP/call" in lines[3] and lines[-1].startswith("cpu:")
    p = d["precision"]["fp32"]
    assert {"cached", "batched_per_target"} == set(d["fps"]) and d["full"] is False
    assert not {"full", "reacquire", "sequential"} & set(p) and p["cached"] > 0


def test_fps_json_fields(tmp_path):
    d, _ = _fps(tmp_path, "--full")
    assert {"cached", "full", "batched_per_target"} <= set(d["fps"])
    assert d["t100_s"] > 0 and d["threads"] == 2 and d["cpu"]
    p = d["precision"]["fp32"]
    assert set(p["stages_ms_per_frame"]) == {"crop", "frame_graph", "memory_graph", "postprocess"}
    assert p["gflop_per_call"]["frame"] > 0.1
    ra = p["reacquire"]  # on vs off where nobody is lost, then one target hidden
    assert ra["on_over_off"] > 0 and ra["lost_frames"] > 0 and ra["ms_per_lost_frame"] > 0
    assert ra["full_sweep_frames"] >= 1 and ra["search_budget"] >= 1


def test_flops_counts_a_known_conv(tmp_path):
    """A single 3x3 conv 8->16 on 10x10 (same padding): 2 * 16*10*10 * 8*3*3 FLOPs."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from flops import graph_flops

    w = numpy_helper.from_array(np.zeros((16, 8, 3, 3), np.float32), "w")
    node = helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])
    g = helper.make_graph([node], "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                      ["n", 8, 10, 10])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], [w])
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

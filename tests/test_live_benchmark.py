"""benchmarks/latency.py runs and writes the documented JSON and table (speed not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys

from .support import ROOT


def test_latency_json_fields(tmp_path):
    out, md = tmp_path / "latency.json", tmp_path / "latency.md"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "latency.py"), "--fps", "25",
                        "--targets", "2", "--seconds", "1.5", "--warmup", "0.5", "--serial",
                        "--json", str(out), "--md", str(md)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(out.read_text())
    (res,) = d["results"]
    assert res["fps"] == 25 and res["targets"] == 2 and res["frames"] >= 30
    assert 0 <= res["dropped_pct"] <= 100 and res["cpu_cores"] > 0
    assert res["tracked"] >= 1 and res["pose_ms"]["p50"] > 0
    assert res["publish_ms"]["p95"] >= res["pose_ms"]["p50"] > 0
    assert res["datagrams"] == res["datagrams_expected"] > 0  # every frame reached the socket
    assert "| 25 | 2 |" in md.read_text()
    # --serial: every tracked frame fired the rule; every write reached the pty's far end
    assert res["serial_writes"] == res["serial_expected"] > 0 and res["serial_errors"] == 0
    assert res["serial_ms"]["p50"] >= res["pose_ms"]["p50"] * 0.5 > 0


def test_groups_clip_has_four_and_eight_targets_only():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "latency.py"), "--clip",
                        "groups", "--targets", "2"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "--clip groups has 4, 8 targets" in r.stderr


def test_soak_samples_rss(tmp_path):
    out = tmp_path / "soak.json"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "latency.py"), "--soak",
                        "--frames", "60", "--sample-s", "0.2", "--json", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(out.read_text())["soak"]
    assert s["frames"] == 60 and s["samples"] and s["rss_mb_max"] >= s["rss_mb_after_warmup"] > 0


def test_the_closed_loop_tables_are_the_results_files():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "closed-loop.md").read_text(encoding="utf-8")
    for name in ("latency_serial.md", "predict_flies.md"):
        table = page.split(f"<!-- {name} -->\n", 1)[1].split(f"\n<!-- /{name} -->")[0]
        results = (root / "benchmarks" / "results" / name).read_text(encoding="utf-8")
        assert table.strip() == results.strip(), name


def test_the_docs_latency_table_is_the_results_file():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "live.md").read_text(encoding="utf-8")
    for name in (
        "latency_quiet.md",
        "latency_quiet_4flies_series.md",
        "latency_quiet_4flies_series_b.md",
        "latency_quiet_4flies_series_c.md",
        "latency_quiet_2flies_series.md",
    ):
        table = page.split(f"<!-- {name} -->\n", 1)[1].split(f"\n<!-- /{name} -->")[0]
        results = (root / "benchmarks" / "results" / name).read_text(encoding="utf-8")
        assert table.strip() == results.strip(), name

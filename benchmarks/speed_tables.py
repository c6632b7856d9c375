"""The speed tables of docs/benchmarks.md, generated from the JSON in benchmarks/results.

    python benchmarks/speed_tables.py [--results benchmarks/results] [--doc docs/benchmarks.md]

Rewrites only the part of the page between the ``<!-- speed-tables:start -->`` and
``<!-- speed-tables:end -->`` markers (the prose around them is kept), from:
``compare_*.json`` (benchmarks/compare_bundles.py), ``roofline_*.json``
(benchmarks/roofline.py) and ``graph_profile_*.json`` (benchmarks/graph_profile.py).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from _common import ROOT, parser
from steptrack.io.atomic import write_text

START, END = "<!-- speed-tables:start -->", "<!-- speed-tables:end -->"


def _load(paths) -> list[tuple[str, dict]]:
    return [(p.stem, json.loads(p.read_text())) for p in sorted(paths)]


def compare_table(rows: list[tuple[str, dict]]) -> list[str]:
    out = ["| comparison | targets | old FPS | new FPS | new/old (wall) | new/old (CPU time) "
           "| load avg |", "|---|---|---|---|---|---|---|"]
    for stem, d in rows:
        load = d.get("loadavg_start")
        for n, t in d["targets"].items():
            cpu = t.get("cpu_ratio_new_over_old")
            out.append(f"| `{stem}`: {Path(d['old']).name} -> {Path(d['new']).name} | {n} | "
                       f"{t['fps_old']:.1f} | {t['fps_new']:.1f} | {t['ratio_new_over_old']:.3f} | "
                       + (f"{cpu:.3f}" if cpu else "-") + " | "
                       + (f"{load[0]:.1f}" if load else "-") + " |")
    return out


def roofline_table(rows: list[tuple[str, dict]]) -> list[str]:
    out = []
    for stem, d in rows:
        out += [f"`{stem}` ({d['model']}): {d['cores']} cores x {d['clock_mhz']:.0f} MHz x "
                f"{d['flops_per_cycle_per_core']} FLOP/cycle = **{d['peak_gflops']:.0f} GFLOP/s** "
                f"fp32 peak; NumPy sgemm reached {d['numpy_sgemm_gflops']:.0f} GFLOP/s.", "",
                "| graph | targets | GFLOP/call | ms/call | GFLOP/s | share of peak |",
                "|---|---|---|---|---|---|"]
        for r in d["graphs"]:
            share = r.get("share_of_peak")
            out.append(f"| {r['graph']} | {r['targets']} | {r['gflop_per_call']:.3f} | "
                       f"{r['ms_per_call']:.2f} | {r['gflops_per_s']:.1f} | "
                       + (f"{100 * share:.0f}%" if share else "-") + " |")
        out.append("")
    return out


def profile_table(rows: list[tuple[str, dict]]) -> list[str]:
    out = []
    for stem, d in rows:
        prof = d["profile"]
        out += [f"`{stem}` ({d['model']}, {d['targets']} target, {d['threads']} threads): "
                f"{prof['node_ms_per_call']:.2f} ms of node time per call.", "",
                "| op | ms/call | share |", "|---|---|---|"]
        out += [f"| {op} | {r['ms']:.2f} | {100 * r['share']:.1f}% |"
                for op, r in list(prof["by_op"].items())[:8]]
        out += ["", "| session options | ms/call | x shipped |", "|---|---|---|"]
        out += [f"| {k} | {r['ms']:.2f} | {r['ratio']:.3f} |"
                for k, r in d["session_options"].items()]
        out.append("")
    return out


def tables(results: Path) -> str:
    parts = ["### Bundle against bundle (benchmarks/compare_bundles.py)", "",
             *compare_table(_load(results.glob("compare_*.json"))), "",
             "### Roofline (benchmarks/roofline.py)", "",
             *roofline_table(_load(results.glob("roofline_*.json"))),
             "### Frame graph op profile and session options (benchmarks/graph_profile.py)", "",
             *profile_table(_load(results.glob("graph_profile_*.json")))]
    return "\n".join(parts).rstrip() + "\n"


def main(argv=None) -> int:
    p = parser(__doc__, json_out=False)
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--doc", default=str(ROOT / "docs" / "benchmarks.md"))
    a = p.parse_args(argv)
    doc = Path(a.doc)
    text = doc.read_text()
    if START not in text or END not in text:
        sys.exit(f"speed_tables.py: {doc} has no {START} ... {END} markers")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    write_text(doc, head + START + "\n" + tables(Path(a.results)) + END + tail)
    return 0


if __name__ == "__main__":
    sys.exit(main())

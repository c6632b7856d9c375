"""Write the figures of README.md and docs/*.md from the JSON in benchmarks/results.

    python benchmarks/render_tables.py [--check] [--results DIR] [FILE ...]

Each figure taken from a measurement lives in a marked block of a page,
``<!-- table:NAME -->`` ... ``<!-- /table -->``, whose body this script generates from the
results (and the shipped bundles' model.json). Without ``--check`` the blocks are rewritten
in place; with it nothing is written and the exit status is 1 when a block is out of date
(tests/test_docs_numbers.py runs the check). To add a table, write a function below taking
the results folder and returning Markdown, and name it in :func:`tables`.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from steptrack.files.atomic import write_text

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
BLOCK = re.compile(r"(<!-- table:([\w-]+) -->\n)(.*?)(<!-- /table -->)", re.S)
#: Where each shipped bundle's training data comes from (the licence is the data's).
DATA = {
    "flies": "SLEAP two-fly example video (Clear BSD)",
    "openfield": "DeepLabCut openfield mouse labels (LGPL-3.0)",
}
LEG_TIPS = ("forelegL4", "forelegR4", "midlegL4", "midlegR4", "hindlegL4", "hindlegR4")
#: The shipped flies bundle (v6.1: v6's weights, the faster export of issue 22) and the file of
#: its timing against v5 (benchmarks/compare_bundles.py).
SHIPPED = "v7"
#: the speed table's bundle: v6.1, whose graph (and speed) the shipped v7 has with other weights
SPEED_BUNDLE = "v6.1"
SPEED_RESULT = "fps_flies_v5_vs_v6_1.json"


def _load(results: Path, name: str) -> Any:
    return json.loads((results / name).read_text(encoding="utf-8"))


def _f(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _summary(results: Path, bundle: str, precision: str = "fp32") -> dict[str, dict]:
    return _load(results, f"{bundle}_summary.json")["results"][precision]


def models_table(results: Path) -> str:
    """The shipped bundles in one table (README): data, keypoints, precisions, accuracy."""
    rows = []
    for name in sorted(DATA):
        spec = json.loads((ROOT / "models" / name / "model.json").read_text(encoding="utf-8"))
        res = _summary(results, name)
        rows.append(
            [
                f"`{name}`",
                DATA[name],
                str(len(spec["keypoints"])),
                ", ".join(spec["files"]),
                _f(res["step"]["pdj@0.05"]),
                _f(res["step_star"]["pdj@0.05"]),
            ]
        )
    return _table(
        ["bundle", "trained on", "keypoints", "precisions", "STEP PDJ@0.05", "STEP* PDJ@0.05"], rows
    )


def accuracy_table(results: Path) -> str:
    """Accuracy of the shipped bundles on their validation splits (benchmarks/report.py).

    IDF1 and identity-switch columns appear once a summary holds them (results written
    before identity metrics existed have none, and none are made up for them).
    """
    found = []
    for name, what in (
        ("flies", "flies (frames 2400-2999, 2 flies)"),
        ("openfield", "openfield (12 synthetic sequences)"),
    ):
        for precision, res in _load(results, f"{name}_summary.json")["results"].items():
            for setting, label in (
                ("step", "STEP (first-frame boxes)"),
                ("step_star", "STEP* (per-frame boxes)"),
            ):
                found.append(([what, precision, label], res[setting]))
    identity = any("idf1" in r for _, r in found)
    rows = []
    for head, r in found:
        swaps = r.get("swap_frames")
        row = head + [
            _f(r["pdj@0.05"]),
            _f(r["pdj@0.08"]),
            _f(r["oks"]),
            _f(r["mean_iou"]),
            "-" if swaps is None else str(swaps),
        ]
        if identity:
            sw = r.get("id_switches")
            row += [_f(r.get("idf1")), "-" if sw is None else str(sw)]
        rows.append(row + [str(r["lost_frames"])])
    return _table(
        ["bundle", "precision", "setting", "PDJ@0.05", "PDJ@0.08", "OKS", "mean IoU", "swap frames"]
        + (["IDF1", "ID switches"] if identity else [])
        + ["lost frames"],
        rows,
    )


def speed_table(results: Path) -> str:
    """The shipped flies bundle against v5 (issue 22's baseline), timed in one run
    (compare_bundles.py)."""
    d = _load(results, SPEED_RESULT)
    t = d["targets"]
    rows = [
        [
            f"`flies` {SPEED_BUNDLE} (the graph of the shipped {SHIPPED})",
            _f(t["1"]["fps_new"], 1),
            _f(t["2"]["fps_new"], 1),
        ],
        ["`flies` v5", _f(t["1"]["fps_old"], 1), _f(t["2"]["fps_old"], 1)],
        [
            f"{SPEED_BUNDLE} / v5",
            _f(t["1"]["ratio_new_over_old"], 3),
            _f(t["2"]["ratio_new_over_old"], 3),
        ],
    ]
    runs = d.get("runs", [d])
    note = (
        f"{d['cpu']}, {d['cpu_count']} cores, {d['threads']} onnxruntime threads, fp32, "
        f"{d['frames']} fly frames, median of {d['repeats']} alternating runs (FPS)"
    )
    if len(runs) > 1:
        per = "; ".join(
            ", ".join(_f(r["targets"][n]["ratio_new_over_old"], 3) for r in runs)
            + f" ({n} target{'s' if n != '1' else ''})"
            for n in ("1", "2")
        )
        note += (
            f", then the median over {len(runs)} such runs one after another "
            f"(ratios per run: {per})"
        )
    note += ":\n\n"
    return note + _table(["bundle", "1 target", "2 flies batched"], rows)


def keypoints_table(results: Path) -> str:
    """Per-keypoint STEP PDJ@0.05 on the flies validation frames, v5 and the shipped bundle."""
    v5 = _load(results, "flies_v5_step_fp32.json")["overall"]["per_keypoint"]
    v6 = _load(results, "flies_step_fp32.json")["overall"]["per_keypoint"]
    rows = [
        [f"`{k}`", _f(v5[k]["pdj@0.05"]), _f(v["pdj@0.05"]), _f(v["median_px"], 1)]
        for k, v in v6.items()
    ]
    tips = [sum(x[k]["pdj@0.05"] for k in LEG_TIPS) / len(LEG_TIPS) for x in (v5, v6)]
    rows.append(["leg-tip mean", _f(tips[0]), _f(tips[1]), ""])
    return _table(["keypoint", "v5", f"{SHIPPED} (shipped)", f"{SHIPPED} median error (px)"], rows)


def history_table(results: Path) -> str:
    """The flies candidates behind v5 and v6, then the shipped bundle (validation frames
    2400-2999, STEP and STEP*)."""
    v4 = _load(results, "flies_v4_candidate.json")
    v5 = _load(results, "flies_v5_candidates.json")
    rows = [["v2", "-", _f(v5["v2_leg_tip_mean_pdj@0.05"]), "-", "-"]]
    runs = [
        ("v3", v4["step"]["v3"], v4["step_star"]["v3"]),
        ("v4 (not shipped)", v4["step"]["v4"], v4["step_star"]["v4"]),
    ]
    runs += [
        (name.split(" (")[0], c["step"], c["step_star"])
        for name, c in v5["candidates"].items()
        if not name.startswith("v3")
    ]
    v6 = _load(results, "flies_v6_candidates.json")["candidates"]
    runs += [
        (name.split(":")[0].split(" (")[0], c["step"], c["step_star"])
        for name, c in v6.items()
        if name.startswith("v6")
    ]
    shipped = _load(results, "flies_step_fp32.json")["overall"]
    tips = sum(shipped["per_keypoint"][k]["pdj@0.05"] for k in LEG_TIPS) / len(LEG_TIPS)
    shipped_star = _load(results, "flies_step_star_fp32.json")["overall"]
    runs.append(
        (
            f"{SHIPPED} shipped",
            {**shipped, "leg_tip_mean_pdj@0.05": tips},
            shipped_star,
        )
    )
    for name, step, star in runs:
        rows.append(
            [
                name,
                _f(step["pdj@0.05"]),
                _f(step["leg_tip_mean_pdj@0.05"]),
                str(step["swap_frames"]),
                _f(star["pdj@0.05"]),
            ]
        )
    return _table(
        ["candidate", "STEP PDJ@0.05", "leg-tip mean", "swap frames", "STEP* PDJ@0.05"], rows
    )


def _stems(results: Path, pattern: str) -> list[tuple[str, dict]]:
    """(file stem, JSON) of every result file matching ``pattern``, by name."""
    return [(p.stem, json.loads(p.read_text())) for p in sorted(results.glob(pattern))]


def compare_table(results: Path) -> str:
    """Bundle against bundle: every compare_*.json of benchmarks/compare_bundles.py."""
    rows = _stems(results, "compare_*.json")
    out = [
        "| comparison | targets | old FPS | new FPS | new/old (wall) | new/old (CPU time) "
        "| load avg |",
        "|---|---|---|---|---|---|---|",
    ]
    for stem, d in rows:
        load = d.get("loadavg_start")
        for n, t in d["targets"].items():
            cpu = t.get("cpu_ratio_new_over_old")
            out.append(
                f"| `{stem}`: {Path(d['old']).name} -> {Path(d['new']).name} | {n} | "
                f"{t['fps_old']:.1f} | {t['fps_new']:.1f} | {t['ratio_new_over_old']:.3f} | "
                + (f"{cpu:.3f}" if cpu else "-")
                + " | "
                + (f"{load[0]:.1f}" if load else "-")
                + " |"
            )
    return "\n".join(out).rstrip() + "\n"


def roofline_table(results: Path) -> str:
    """FLOPs per call, achieved GFLOP/s and the CPU's peak: roofline_*.json."""
    out: list[str] = []
    rows = _stems(results, "roofline_*.json")
    for stem, d in rows:
        out += [
            f"`{stem}` ({d['model']}): {d['cores']} cores x {d['clock_mhz']:.0f} MHz x "
            f"{d['flops_per_cycle_per_core']} FLOP/cycle = **{d['peak_gflops']:.0f} GFLOP/s** "
            f"fp32 peak; NumPy sgemm reached {d['numpy_sgemm_gflops']:.0f} GFLOP/s.",
            "",
            "| graph | targets | GFLOP/call | ms/call | GFLOP/s | share of peak |",
            "|---|---|---|---|---|---|",
        ]
        for r in d["graphs"]:
            share = r.get("share_of_peak")
            out.append(
                f"| {r['graph']} | {r['targets']} | {r['gflop_per_call']:.3f} | "
                f"{r['ms_per_call']:.2f} | {r['gflops_per_s']:.1f} | "
                + (f"{100 * share:.0f}%" if share else "-")
                + " |"
            )
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def profile_table(results: Path) -> str:
    """Frame-graph time by op and session options: graph_profile_*.json."""
    out: list[str] = []
    rows = _stems(results, "graph_profile_*.json")
    for stem, d in rows:
        prof = d["profile"]
        out += [
            f"`{stem}` ({d['model']}, {d['targets']} target, {d['threads']} threads): "
            f"{prof['node_ms_per_call']:.2f} ms of node time per call.",
            "",
            "| op | ms/call | share |",
            "|---|---|---|",
        ]
        out += [
            f"| {op} | {r['ms']:.2f} | {100 * r['share']:.1f}% |"
            for op, r in list(prof["by_op"].items())[:8]
        ]
        out += ["", "| session options | ms/call | x shipped |", "|---|---|---|"]
        out += [
            f"| {k} | {r['ms']:.2f} | {r['ratio']:.3f} |" for k, r in d["session_options"].items()
        ]
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def groups_table(results: Path) -> str:
    """The shipped flies on the four-fly clip, per animal: flies4_step*_fp32.json."""
    step = _load(results, "flies4_step_fp32.json")
    star = {t["gt"]: t for t in _load(results, "flies4_step_star_fp32.json")["targets"]}
    star["all"] = _load(results, "flies4_step_star_fp32.json")["overall"]
    rows = []
    for t in [*step["targets"], step["overall"]]:
        rows.append(
            [
                f"`{t['gt']}`",
                _f(t["pdj@0.05"]),
                _f(_leg_mean(t)),
                str(t["swap_frames"]),
                str(t["lost_frames"]),
                str(t["id_switches"]),
                _f(star[t["gt"]]["pdj@0.05"]),
            ]
        )
    return _table(
        [
            "animal",
            "STEP PDJ@0.05",
            "leg tips",
            "swap frames",
            "lost frames",
            "ID switches",
            "STEP* PDJ@0.05",
        ],
        rows,
    )


def _leg_mean(t: dict) -> float:
    return sum(t["per_keypoint"][k]["pdj@0.05"] for k in LEG_TIPS) / len(LEG_TIPS)


def target_cost_table(results: Path) -> str:
    """ms per frame by target count, before and after: target_cost_flies.json."""
    d = _load(results, "target_cost_flies.json")
    old, new = d["summary"]["old"], d["summary"]["new"]
    rows = []
    for n, r in d["ratio_new_over_old"].items():
        a, b = old["ms_per_frame"][n], new["ms_per_frame"][n]
        rows.append(
            [
                n,
                f"{a['total']:.1f} -> {b['total']:.1f}",
                f"{a['frame_graph']:.1f} -> {b['frame_graph']:.1f}",
                f"{a['memory_graph']:.1f} -> {b['memory_graph']:.1f}",
                f"{a['crop']:.2f} -> {b['crop']:.2f}",
                f"{a['postprocess']:.2f} -> {b['postprocess']:.2f}",
                f"{a['python']:.2f} -> {b['python']:.2f}",
                f"{r['total']:.3f}",
                f"{r['cpu']:.3f}",
                f"{r['python']:.3f}",
            ]
        )
    mo, mn = old["marginal_ms_per_target"], new["marginal_ms_per_target"]
    rows.append(
        [
            "marginal",
            f"{mo['total']:.1f} -> {mn['total']:.1f}",
            f"{mo['frame_graph']:.1f} -> {mn['frame_graph']:.1f}",
            f"{mo['memory_graph']:.1f} -> {mn['memory_graph']:.1f}",
            f"{mo['crop']:.2f} -> {mn['crop']:.2f}",
            f"{mo['postprocess']:.2f} -> {mn['postprocess']:.2f}",
            f"{mo['python']:.2f} -> {mn['python']:.2f}",
            "",
            "",
            "",
        ]
    )
    lo, hi = d["loadavg_before"][0], d["loadavg_after"][0]
    head = [
        "targets",
        "ms/frame",
        "frame graph",
        "memory graph",
        "crop",
        "postprocess",
        "python",
        "after/before (wall)",
        "(CPU time)",
        "(python)",
    ]
    note = (
        f"`target_cost_flies.json`: before = `{d['baseline']}`, after = this tree; "
        f"{d['pairs']} process pairs, alternating; medians; load average {lo:.1f} -> {hi:.1f}.\n\n"
    )
    return note + _table(head, rows)


def target_stages_table(results: Path) -> str:
    """Old vs new decoding and crop sampling, one process: target_cost_flies_stages.json."""
    d = _load(results, "target_cost_flies_stages.json")
    rows = []
    for n, r in d["stages"].items():
        rows.append(
            [n]
            + [
                f"{r[k]['old_ms']:.2f} -> {r[k]['new_ms']:.2f} ({r[k]['ratio_new_over_old']:.2f}x)"
                for k in ("decode", "crop")
            ]
        )
    lo, hi = d["loadavg_before"][0], d["loadavg_after"][0]
    note = f"`target_cost_flies_stages.json`, load average {lo:.1f} -> {hi:.1f}:\n\n"
    return note + _table(["targets", "decoding ms/frame", "crop sampling ms/frame"], rows)


def frame_calls_table(results: Path) -> str:
    """The frame graph on N crops in one call vs calls of fewer: target_cost_flies_chunks.json."""
    d = _load(results, "target_cost_flies_chunks.json")
    rows = [
        [n, c, f"{v['ms']:.1f}", f"{v['ratio_to_one_call']:.3f}"]
        for n, r in d["chunks"].items()
        for c, v in r.items()
    ]
    lo, hi = d["loadavg_before"][0], d["loadavg_after"][0]
    note = f"`target_cost_flies_chunks.json`, load average {lo:.1f} -> {hi:.1f}:\n\n"
    return note + _table(["crops", "crops per call", "ms", "x one call"], rows)


def split_cost_table(results: Path) -> str:
    """Targets as slices at once vs one call, alternating passes: split_cost_flies.json."""
    d = _load(results, "split_cost_flies.json")
    g = _load(results, "split_cost_graph_flies.json")
    rows = [
        [
            n,
            _f(g["crops"][n]["whole_over_split"]) if n in g["crops"] else "-",
            f"{r['fps_split']:.1f}",
            f"{r['fps_whole']:.1f}",
            f"{r['ratio_split_whole']:.3f}",
            f"{min(r['ratios_per_pair']):.2f}-{max(r['ratios_per_pair']):.2f}",
            f"{r['cpu_ratio_split_whole']:.3f}",
            "yes" if r["same_outputs"] else "**no**",
        ]
        for n, r in d["targets"].items()
    ]
    lo, hi = d["load_before"][0], d["load_after"][0]
    glo, ghi = g["load_before"][0], g["load_after"][0]
    note = (
        f"`split_cost_flies.json`: {d['frames']} frames, {d['threads']} threads, "
        f"load average {lo:.1f} -> {hi:.1f}; the graph alone: `split_cost_graph_flies.json`, "
        f"{g['calls']} calls each, load average {glo:.1f} -> {ghi:.1f}:\n\n"
    )
    head = ["targets", "graph alone: one call / split", "split FPS", "one call FPS"]
    head += ["split / one call", "per pass"]
    return note + _table([*head, "CPU ratio", "same outputs"], rows)


def swap_kinds_table(results: Path) -> str:
    """The rig renderings' swap frames by kind and the memory rule on merged boxes:
    swap_kinds_flies.json (benchmarks/swap_kinds.py)."""
    d = _load(results, "swap_kinds_flies.json")
    rows = []
    for stem, k in d["renderings"].items():
        name, frames = stem.rsplit("_", 1)
        rows.append(
            [
                name,
                frames,
                str(k["swap_rows"]),
                str(k["on_lost_rows"]),
                f"{k['on_tracked_rows']} ({k['tracked_and_merged']})",
                str(k["merged_rows"]),
                str(k["merged_while_another_is_lost"]),
                f"{k['memory_updates_from_merged']} of {k['memory_updates']}",
                f"{k['median_score_merged']:.2f} / {k['median_score_other_tracked']:.2f}",
                f"{100 * k['hits_sure']:.1f} ({k['rows_sure']}) / "
                f"{100 * k['hits_unsure']:.1f} ({k['rows_unsure']})",
                f"{100 * k['kp_hits_sure']:.1f} ({k['kp_sure']}) / "
                f"{100 * k['kp_hits_unsure']:.1f} ({k['kp_unsure']})",
            ]
        )
    head = ["rendering", "frames", "swap rows", "on lost rows", "on tracked rows (merged)"]
    head += ["merged rows", "... another lost", "memory updates from merged", "box score"]
    head += ["right boxes %: score >= 0.7 / < 0.4 (rows)"]
    head += ["PDJ@0.05 keypoints %: score >= 0.7 / < 0.4 (keypoints)"]
    note = (
        f"`swap_kinds_flies.json` ({d['model']}; merged: long side > {d['merged_ratio']} x "
        "the label box's):\n\n"
    )
    return note + _table(head, rows)


def lean_variants_table(results: Path) -> str:
    """Frame-graph ceilings of leaner students, random weights: variants_lean_flies.json."""
    d = _load(results, "variants_lean_flies.json")
    rows = [
        [
            name,
            f"{r['ms']:.1f}",
            f"{r['baseline_ms']:.1f}",
            f"{r['ratio']:.2f}",
            f"{1 / r['ratio']:.2f}x",
            f"{r['gflop']:.2f}",
        ]  # fmt: skip
        for name, r in d["rows"].items()
        if r["change"]
    ]
    note = (
        f"`variants_lean_flies.json`: {d['targets']} targets a call, {d['threads']} threads, "
        f"load average {d['load_before'][0]:.1f} -> {d['load_after'][0]:.1f}:\n\n"
    )
    head = ["variant of the shipped architecture", "ms a call", "shipped, same run", "ratio"]
    return note + _table([*head, "frame graph speed-up", "GFLOP a target"], rows)


def score_reliability_table(results: Path) -> str:
    """What the shipped flies scores say: flies_score_reliability.json (steptrack eval)."""
    d = _load(results, "flies_score_reliability.json")
    rel = d["overall"]["score_reliability"]
    rows = [
        [
            f"{b['lo']:.1f}-{b['hi']:.1f}",
            str(b["count"]),
            "-" if b["hit_share"] is None else f"{100 * b['hit_share']:.1f}",
        ]  # fmt: skip
        for b in rel["bins"]
    ]
    note = (
        f"`flies_score_reliability.json`: {rel['keypoints']} scored keypoints of "
        f"{d['frames_evaluated']} validation frames (both flies), AUROC {rel['auroc']:.3f}:\n\n"
    )
    return note + _table(["keypoint score", "keypoints", f"PDJ@{rel['pdj']:.2f} hits %"], rows)


def tables() -> dict[str, Callable[[Path], str]]:
    """Every table a page can hold, by the name in its marker."""
    return {
        "models": models_table,
        "accuracy": accuracy_table,
        "speed": speed_table,
        "keypoints": keypoints_table,
        "flies-history": history_table,
        "compare": compare_table,
        "roofline": roofline_table,
        "graph-profile": profile_table,
        "groups": groups_table,
        "target-cost": target_cost_table,
        "target-stages": target_stages_table,
        "frame-calls": frame_calls_table,
        "split-cost": split_cost_table,
        "lean-variants": lean_variants_table,
        "score-reliability": score_reliability_table,
        "swap-kinds": swap_kinds_table,
    }


def render(text: str, results: Path = RESULTS) -> str:
    """``text`` with the body of each marked block generated afresh.

    Raises:
        KeyError: a block names a table :func:`tables` does not have.
    """
    known = tables()

    def body(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in known:
            raise KeyError(f"unknown table {name!r} (known: {', '.join(sorted(known))})")
        return m.group(1) + known[name](results) + m.group(4)

    return BLOCK.sub(body, text)


def pages(root: Path = ROOT) -> list[Path]:
    """README.md and the documentation pages."""
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="*", type=Path, help="pages (default: README.md, docs/)")
    p.add_argument("--check", action="store_true", help="write nothing; 1 if out of date")
    p.add_argument("--results", type=Path, default=RESULTS)
    a = p.parse_args(argv)
    stale = []
    for page in a.files or pages():
        text = page.read_text(encoding="utf-8")
        try:
            new = render(text, a.results)
        except (KeyError, FileNotFoundError) as e:
            print(f"{page}: {e}", file=sys.stderr)
            return 2
        if new != text:
            stale.append(page)
            if not a.check:
                write_text(page, new)
    for page in stale:
        print(f"{page}: {'out of date' if a.check else 'rewritten'}")
    return 1 if a.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())

"""Evaluation results as a readable text table and as JSON (NaN written as null)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..files.atomic import write_text


def _json_clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json_clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _json_clean(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(result: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``result`` as JSON (NaN -> null) atomically: a temp file renamed into place."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return write_text(p, json.dumps(_json_clean(dict(result)), indent=2) + "\n")


def _fmt(v: Any, pct: bool = False) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{100 * v:.1f}" if pct else f"{v:.3g}" if abs(v) >= 1000 else f"{v:.2f}"
    return str(v)


def keypoint_table(pk: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Lines of a per-keypoint table: mean / median / RMSE px, PDJ@0.05 %, counts."""
    nw = max([len(n) for n in pk] + [8])
    out = [
        f"{'keypoint'.ljust(nw)}  {'mean':>7}  {'median':>7}  {'RMSE':>7}  {'PDJ.05%':>7}  "
        f"{'scored':>6}  {'missed':>6}"
    ]
    for name, d in pk.items():
        out.append(
            f"{name.ljust(nw)}  {_fmt(d['mean_px']):>7}  {_fmt(d['median_px']):>7}  "
            f"{_fmt(d.get('rmse_px', float('nan'))):>7}  "
            f"{_fmt(d.get('pdj@0.05', float('nan')), pct=True):>7}  "
            f"{d['count']:>6}  {d['missing']:>6}"
        )
    return out


def format_table(result: Mapping[str, Any]) -> str:
    """A readable text report of a :func:`steptrack.analysis.evaluation.evaluate_arrays` result."""
    cols = [
        ("target", "target", False),
        ("gt", "gt", False),
        ("frames", "frames", False),
        ("MSE px2", "mse", False),
        ("OKS", "oks", False),
        ("PDJ.05%", "pdj@0.05", True),
        ("PDJ.08%", "pdj@0.08", True),
        ("mIoU", "mean_iou", False),
        ("AUC", "op_auc", False),
        ("OP.5%", "op@0.50", True),
        ("OP.75%", "op@0.75", True),
        ("swaps", "swap_frames", False),
        ("IDF1%", "idf1", True),
        ("IDsw", "id_switches", False),
        ("lost", "lost_frames", False),
    ]
    rows = [[h for h, _, _ in cols]]
    for d in [*result["targets"], result["overall"]]:
        rows.append([_fmt(d.get(k, float("nan")), pct) for _, k, pct in cols])
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    lines = [
        "  ".join(c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
        for r in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    lines.insert(len(lines) - 1, "-" * len(lines[0]))
    out = [
        f"frames {result['first_frame']}..{result['last_frame']}: "
        f"{result['frames_evaluated']} labelled frames evaluated",
        *lines,
    ]
    if result.get("identity"):
        out += ["", *identity_lines(result["identity"])]
    out += ["", "per-keypoint error, all targets (px):"]
    pk = result["overall"]["per_keypoint"]
    out += keypoint_table(pk)
    if result["overall"].get("score_reliability"):
        out += ["", *reliability_lines(result["overall"]["score_reliability"])]
    if result["overall"].get("box_score_reliability"):
        out += ["", *reliability_lines(result["overall"]["box_score_reliability"])]
    um = [t for t, g in result["matching"].items() if g is None]
    if um:
        out.append(f"tracks without ground truth (not scored): {', '.join(um)}")
    if result.get("unmatched_gt"):
        out.append(f"ground-truth tracks without a track: {', '.join(result['unmatched_gt'])}")
    return "\n".join(out)


def reliability_lines(rel: Mapping[str, Any]) -> list[str]:
    """Lines on what the keypoint or box scores say (``evaluation.score_reliability``,
    ``evaluation.box_score_reliability``)."""
    auroc = _fmt(float("nan") if rel["auroc"] is None else float(rel["auroc"]))
    if "iou" in rel:
        head = f"box score against IoU >= {rel['iou']:g} hits, all targets: AUROC {auroc} "
        head += f"over {rel['boxes']} labelled boxes"
    else:
        head = f"keypoint score against PDJ@{rel['pdj']:.2f} hits, all targets: AUROC {auroc} "
        head += f"over {rel['keypoints']} scored keypoints"
    what = "boxes" if "iou" in rel else "keypoints"
    out = [head, f"{'score':<9}  {what:>9}  {'hit %':>6}"]
    for b in rel["bins"]:
        share = float("nan") if b["hit_share"] is None else float(b["hit_share"])
        out.append(f"{b['lo']:.1f}-{b['hi']:.1f}".ljust(9) + f"  {b['count']:>9}  "
                   f"{_fmt(share, pct=True):>6}")  # fmt: skip
    return out


def identity_lines(ident: Mapping[str, Any]) -> list[str]:
    """Lines on IDF1, identity switches per hour and the longest runs (see ``identity``)."""

    def num(v: Any) -> float:
        return float("nan") if v is None else float(v)

    def pc(v: Any) -> str:
        t = _fmt(num(v), pct=True)
        return t if t == "-" else t + "%"

    fps = ident.get("fps")
    rate = (
        f"{_fmt(num(ident['switches_per_hour']))} per hour at {fps:g} fps"
        if fps
        else "per hour: no frame rate known"
    )
    runs = ", ".join(
        f"{t}: {d['longest_run']}"
        for t, d in ident["per_target"].items()
        if ident["matching"] and t in ident["matching"].values()
    )
    thr = ident.get("iou_threshold", 0.5)
    return [
        f"identity (one track per animal for the whole clip, box IoU >= {thr:g}): "
        f"IDF1 {pc(ident['idf1'])} "
        f"(IDP {pc(ident['idp'])}, "
        f"IDR {pc(ident['idr'])})",
        f"identity switches: {ident['id_switches']}, {rate}",
        "longest run on the right animal (labelled frames): "
        + (f"{runs}; min {ident['min_longest_run']}" if runs else "no track holds an animal"),
    ]


def format_label_table(result: Mapping[str, Any]) -> str:
    """A readable report of :func:`steptrack.analysis.label_eval.evaluate_labels`."""
    sp = result.get("split")
    head = f"model {result['model']} ({result['model_path']}) on {result['labels']}"
    if sp:
        head += (
            f"\nsplit: {sp['rule']}"
            + (f", fraction {sp['fraction']:g}" if sp.get("fraction") else "")
            + f", seed {sp['seed']} (from {sp['from']})"
        )
    cols = [
        ("split", None, False),
        ("setting", None, False),
        ("frames", None, False),
        ("inst", "instances", False),
        ("MSE px2", "mse", False),
        ("OKS", "oks", False),
        ("PDJ.05%", "pdj@0.05", True),
        ("PDJ.08%", "pdj@0.08", True),
        ("mIoU", "mean_iou", False),
        ("lost", "lost_frames", False),
    ]
    rows = [[c for c, _, _ in cols]]
    for side, r in result["results"].items():
        for setting, label in (("top_down", "top-down"), ("step", "STEP seq")):
            if setting not in r:
                continue
            d = r[setting]
            frames = str(r["frames"])
            if setting == "step" and d.get("sequence_frames"):
                frames = f"{r['frames']}x{d['sequence_frames'] - 1}"
            rows.append([side, label, frames] + [_fmt(d[k], pct) for _, k, pct in cols[3:]])
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    lines = [
        "  ".join(c.rjust(w) if i > 2 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
        for r in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    out = [head, *lines]
    for side, r in result["results"].items():
        for setting, label in (("top_down", "top-down"), ("step", "STEP sequences")):
            if setting in r and r[setting].get("per_keypoint"):
                out += [
                    "",
                    f"per-keypoint error, {side}, {label} (px):",
                    *keypoint_table(r[setting]["per_keypoint"]),
                ]
            if setting in r and r[setting].get("score_reliability"):
                out += [
                    "",
                    f"{side}, {label}:",
                    *reliability_lines(r[setting]["score_reliability"]),
                ]
    return "\n".join(out)

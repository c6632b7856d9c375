"""Rig benchmark: STEP on the fly validation frames re-rendered as other rigs would film them.

    python benchmarks/rigs.py [--model NAME|DIR] [--renderings clean x0.5_jpeg50 ...]
                              [--split validation|train] [--frames N] [--cache DIR]
                              [--no-drift-rule] [--doc docs/rigs.md] [--json OUT] [--quiet]
    python benchmarks/rigs.py --merge A.json B.json ... [--json OUT] [--doc docs/rigs.md]

Each rendering (``rigs_render.py``: downscaled 0.5x / 0.375x with area resampling, blurred,
contrast change, noise, JPEG 50 / 25, H.264; alone and combined) of validation frames
2400-2999 of the shared recording is tracked from the label boxes on its first frame (the
same boxes as ``benchmarks/report.py flies``, mapped into the rendering), and scored against
the labels mapped the same way with ``steptrack.analysis.evaluation.evaluate_arrays``:
PDJ@0.05, OKS and swap frames (a track overlapping the other fly's box more than its own),
IDF1 (``steptrack.analysis.identity``; with its identity switches in the JSON), lost frames, and ``one_animal`` frames: both targets' box centres nearest the same fly's
label box centre. PDJ and OKS are relative to the label boxes, so a rendering's numbers
compare with the clean one directly. Rendered frames are cached under ``.cache/rigs``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import steptrack
from steptrack.analysis.evaluation import evaluate_arrays
from steptrack.files.atomic import write_text
from steptrack.geometry import xyxy_to_xywh
from steptrack.tracking.rescale import rescale_box, rescale_points
from steptrack.tracking.tracker import Tracker, TrackerConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import FLY_VIDEO, ROOT, machine, parser, write_json  # noqa: E402
from report import rule_boxes  # noqa: E402
from rigs_render import (  # noqa: E402
    DEFAULT_CACHE,
    RENDERINGS,
    Rendering,
    by_name,
    frames_of,
)
from stress_clips import load_keypoints  # noqa: E402

SPLITS = {"validation": (2400, 3000), "train": (0, 2400)}  # frames of the shared recording
DEFAULT_JSON = ROOT / "benchmarks" / "results" / "rigs_flies.json"
COLUMNS = (
    "pdj@0.05",
    "oks",
    "swap_frames",
    "idf1",
    "one_animal",
    "lost_frames",
    "contested_frames",
)
#: columns a results file written before they existed may lack: left out of its table
OPTIONAL = ("idf1",)


def one_animal_frames(boxes: np.ndarray, gt_boxes: np.ndarray) -> int:
    """Frames on which every target's box centre is nearest the same animal's label centre.

    Only frames with every target boxed and every animal labelled count (2+ targets).
    """
    c = (boxes[..., :2] + boxes[..., 2:]) / 2  # (F, T, 2)
    g = (gt_boxes[..., :2] + gt_boxes[..., 2:]) / 2  # (F, G, 2)
    ok = np.all(np.isfinite(c), axis=(1, 2)) & np.all(np.isfinite(g), axis=(1, 2))
    if boxes.shape[1] < 2 or not ok.any():
        return 0
    d = np.linalg.norm(c[ok][:, :, None] - g[ok][:, None], axis=-1)  # (F', T, G)
    nearest = d.argmin(axis=2)
    return int(np.sum(np.all(nearest == nearest[:, :1], axis=1)))


def track(
    bundle,
    frames,
    boxes0_xyxy: np.ndarray,
    ids: list[str],
    threads: int,
    quiet: bool,
    cfg: TrackerConfig | None = None,
) -> dict:
    """Boxes (F, T, 4), keypoints (F, T, K, 3) and lost flags of STEP from first-frame boxes."""
    tr = Tracker(bundle, threads=threads, config=cfg)
    it = iter(frames)
    res = [tr.init(next(it), xyxy_to_xywh(boxes0_xyxy), ids=ids)]
    t0 = time.perf_counter()
    for k, f in enumerate(it, start=1):
        res.append(tr.step(f))
        if not quiet and k % 100 == 0:
            print(f"  frame {k}", file=sys.stderr, flush=True)
    dt = (time.perf_counter() - t0) / max(1, len(res) - 1)
    return {
        "boxes": np.stack([[t.box_xyxy for t in r.targets] for r in res]),
        "keypoints": np.stack([[t.keypoints for t in r.targets] for r in res]),
        "lost": np.array([[t.lost for t in r.targets] for r in res]),
        "contested": np.array([[t.contested for t in r.targets] for r in res]),
        "updated": np.array([[t.memory_updated for t in r.targets] for r in res]),
        "scores": np.array([[t.box_score for t in r.targets] for r in res]),
        "ms_per_frame": 1000 * dt,
        "reacquired": tr.stats.reacquired,
    }


def run_rendering(
    bundle,
    r: Rendering,
    kp: np.ndarray,
    ids: list[str],
    frames: range,
    threads: int,
    cache: Path,
    quiet: bool,
    keep: Path | None = None,
    cfg: TrackerConfig | None = None,
) -> dict:
    """One row of the table: track rendering ``r`` and score it against the mapped labels."""
    import cv2

    cap = cv2.VideoCapture(str(FLY_VIDEO))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    cap.release()
    ow, oh = r.size(w, h)
    s = np.array([ow / w, oh / h])
    gt_kp = kp[frames.start : frames.stop]  # (F, G, K, 2) source pixels
    gt_boxes = np.stack([rule_boxes(k, bundle.spec.box_rule) for k in gt_kp])  # xywh
    gt_xyxy = gt_boxes.copy()
    gt_xyxy[..., 2:] += gt_xyxy[..., :2]
    gt_xyxy, gt_kp = rescale_box(gt_xyxy, s), rescale_points(gt_kp, s)
    if not quiet:
        print(f"{r.name}: {r.describe()} ({ow}x{oh})", file=sys.stderr, flush=True)
    t = track(bundle, frames_of(r, FLY_VIDEO, frames, cache), gt_xyxy[0], ids, threads, quiet, cfg)
    ev = evaluate_arrays(
        t["boxes"],
        t["keypoints"],
        gt_xyxy,
        gt_kp,
        assignment=list(range(len(ids))),
        lost=t["lost"],
        sigmas=bundle.spec.oks_sigmas or None,
        keypoint_names=bundle.spec.keypoints,
        target_ids=ids,
        gt_ids=ids,
        frames=list(frames),
        fps=fps,
    )
    o = ev["overall"]
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            keep / f"{r.name}_{frames.start}-{frames.stop}.npz",
            boxes=t["boxes"],
            lost=t["lost"],
            gt_boxes=gt_xyxy,
            contested=t["contested"],
            updated=t["updated"],
            scores=t["scores"],
            keypoints=t["keypoints"],
            gt_keypoints=gt_kp,
            frames=np.arange(frames.start, frames.stop),
        )
    body = np.nanmedian(np.linalg.norm(gt_kp[:, :, 0] - gt_kp[:, :, 2], axis=-1))
    return {
        "rendering": r.name,
        "description": r.describe(),
        "size": [ow, oh],
        "fly_length_px": float(body),
        "frames": len(t["boxes"]),
        **{
            k: o[k]
            for k in (
                "pdj@0.05",
                "pdj@0.08",
                "oks",
                "mean_iou",
                "swap_frames",
                "idf1",
                "id_switches",
                "switches_per_hour",
                "lost_frames",
            )
        },
        "one_animal": one_animal_frames(t["boxes"], gt_xyxy),
        "per_target": {
            d["target"]: {k: d[k] for k in ("pdj@0.05", "oks", "swap_frames")}
            for d in ev["targets"]
        },
        "contested_frames": int(t["contested"].sum()),
        "reacquired": t["reacquired"],
        "ms_per_frame": t["ms_per_frame"],
    }


def table(rows: list[dict]) -> str:
    """Markdown table, each rendering beside the clean one (delta PDJ when clean was run)."""
    clean = next((r for r in rows if r["rendering"] == "clean"), None)
    cols = [k for k in COLUMNS if k not in OPTIONAL or any(k in r for r in rows)]
    head = ["rendering", "size", "fly px", *cols] + (["PDJ - clean"] if clean else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            f"{r['rendering']} ({r['description']})",
            f"{r['size'][0]}x{r['size'][1]}",
            f"{r['fly_length_px']:.0f}",
        ]
        cells += [
            "-"
            if r.get(k) is None or r[k] != r[k]
            else f"{r[k]:.3f}"
            if isinstance(r[k], float)
            else str(r[k])
            for k in cols
        ]  # NaN: "-"
        if clean:
            cells.append(f"{r['pdj@0.05'] - clean['pdj@0.05']:+.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


DOC_BEGIN, DOC_END = "<!-- rigs table: benchmarks/rigs.py --doc -->", "<!-- end rigs table -->"


def write_doc_table(doc: Path, text: str) -> None:
    """Replace the table between the page's markers (ValueError when they are missing)."""
    page = doc.read_text()
    a, b = page.find(DOC_BEGIN), page.find(DOC_END)
    if a < 0 or b < a:
        raise ValueError(f"{doc}: no {DOC_BEGIN!r} ... {DOC_END!r} markers")
    write_text(doc, page[: a + len(DOC_BEGIN)] + "\n" + text + "\n" + page[b:])


def merge(paths: list[str]) -> dict:
    """One results dict from runs of single renderings (e.g. run in parallel), in table
    order; the runs must agree on model, split, frames and drift rule (ValueError)."""
    runs = [json.loads(Path(q).read_text()) for q in paths]
    keys = ("model", "split", "frames", "drift_rule")
    for q, run in zip(paths[1:], runs[1:]):
        diff = [k for k in keys if run.get(k) != runs[0].get(k)]
        if diff:
            raise ValueError(f"{q}: another {diff[0]} than {paths[0]}")
    order = [r.name for r in RENDERINGS]
    rows = sorted(
        (row for run in runs for row in run["results"]),
        key=lambda row: order.index(row["rendering"]),
    )
    return {
        **{k: runs[0].get(k) for k in keys},
        "machine": runs[0].get("machine"),
        "merged_from": len(runs),
        "results": rows,
    }


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--model", default="flies", help="bundle name or folder (default: flies)")
    p.add_argument(
        "--renderings",
        nargs="+",
        default=[r.name for r in RENDERINGS],
        help="which renderings (default: all, in table order)",
    )
    p.add_argument(
        "--split",
        choices=list(SPLITS),
        default="validation",
        help="validation: frames 2400-2999 (the table); train: 0-2399 (for fixing thresholds)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=None,
        help="only the first N frames of the split (default: all)",
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cache", default=str(DEFAULT_CACHE), help="rendered frames (reused)")
    p.add_argument(
        "--tracks",
        default=None,
        metavar="DIR",
        help="also save each rendering's boxes, keypoints, lost flags, memory updates, box "
        "scores and labels (.npz; benchmarks/swap_kinds.py reads them)",
    )
    p.add_argument(
        "--doc",
        default=None,
        metavar="PAGE",
        help="also write the table into this Markdown page (docs/rigs.md)",
    )
    p.add_argument(
        "--no-drift-rule",
        action="store_true",
        help="track without the drift rule (steptrack.tracking.drift), for comparison",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument(
        "--merge",
        nargs="+",
        default=None,
        metavar="JSON",
        help="track nothing: join these runs' JSON files into --json (and --doc)",
    )
    a = p.parse_args(argv)
    if a.merge:
        try:
            merged = merge(a.merge)
        except (OSError, ValueError, KeyError) as e:
            p.error(str(e))
        write_json(a.json or DEFAULT_JSON, merged)
        print(table(merged["results"]))
        if a.doc:
            write_doc_table(Path(a.doc), table(merged["results"]))
        return 0
    try:
        chosen = by_name(a.renderings)
    except ValueError as e:
        p.error(str(e))
    start, stop = SPLITS[a.split]
    if a.frames is not None and not 1 <= a.frames <= stop - start:
        p.error(f"--frames must be 1..{stop - start}, got {a.frames}")
    frames = range(start, stop if a.frames is None else start + a.frames)
    bundle = steptrack.load(a.model)
    kp = load_keypoints()
    ids = [str(i) for i in range(kp.shape[1])]
    tracks = Path(a.tracks) if a.tracks else None
    cfg = TrackerConfig.from_spec(bundle.spec, refuse_drift=False if a.no_drift_rule else None)
    out = a.json or (
        DEFAULT_JSON
        if a.split == "validation"
        else DEFAULT_JSON.with_name(f"rigs_flies_{a.split}.json")
    )
    rows: list[dict] = []
    for r in chosen:  # the JSON is rewritten after each rendering (a long run keeps its rows)
        rows.append(
            run_rendering(
                bundle, r, kp, ids, frames, a.threads, Path(a.cache), a.quiet, tracks, cfg
            )
        )
        if not a.quiet:
            print(table(rows).splitlines()[-1], file=sys.stderr, flush=True)
        write_json(
            out,
            {
                "model": str(bundle.path),
                "split": a.split,
                "frames": [frames.start, frames.stop],
                "drift_rule": cfg.refuse_drift,
                "machine": machine(),
                "results": rows,
            },
        )
    print(table(rows))
    if a.doc:
        write_doc_table(Path(a.doc), table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

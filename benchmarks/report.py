"""Evaluation report of a shipped bundle on its validation split, STEP and STEP*.

    python benchmarks/report.py flies     [--precision fp32 int8] [--out benchmarks/results]
    python benchmarks/report.py openfield [--precision fp32 int8] [--out benchmarks/results]
    python benchmarks/report.py flies4    [--precision fp32 int8] [--out benchmarks/results]

STEP: every target initialised from its labelled box on the first validation frame only,
then tracked to the end. STEP*: the same network top-down, cropping from each frame's
labelled box (the paper's setting with per-frame boxes). Boxes follow the bundle's
keypoint-extent rule. Tracks are written as tidy CSVs and scored with the same code as
``steptrack eval``; the OP_T curves go into a PNG. Openfield validation sequences are
rendered from the held-out images (every 10th) with a fixed seed under --work.
``flies4`` scores the ``flies`` bundle on the four-fly clip of the validation frames
(benchmarks/groups_clip.py: each frame blended with the split's time-reversed frames
rotated by 180 degrees), its SLEAP labels written under ``.cache/groups``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import steptrack
from steptrack.analysis.eval_files import evaluate_files
from steptrack.analysis.report import format_table, write_json
from steptrack.files.atomic import write_text
from steptrack.geometry import box_from_keypoints, xyxy_to_xywh
from steptrack.io.tracks import TracksWriter
from steptrack.labels.readers import PoseData, read_labels
from steptrack.tracking.tracker import Tracker

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FLY_VIDEO = DATA / "flies" / "20190128_113421.120s.mp4"
FLY_SLP = DATA / "flies" / "20190128_113421.120s.predictions.slp"
OPENFIELD_CSV = DATA / "openfield" / "labeled-data" / "m4s1" / "CollectedData_Pranav.csv"


def track_sequence(bundle, frames, init_boxes, ids, gt_boxes, precision, csv_path, topdown):
    """Track one sequence (an iterable of (frame number, frame)) and write its CSV; returns
    seconds per frame and the tracker's stats."""
    tr = Tracker(bundle, threads=2, precision=precision)
    names = bundle.spec.keypoints
    frames = iter(frames)
    with TracksWriter(csv_path, names) as w:
        fi0, f0 = next(frames)
        res = tr.init(f0, init_boxes, ids=ids)
        w.write(fi0, res, ids)
        t0 = time.perf_counter()
        last = np.asarray(init_boxes, dtype=np.float64)
        k = 0
        for k, (fi, f) in enumerate(frames, start=1):
            if topdown:
                g = gt_boxes[k]
                ok = np.all(np.isfinite(g), axis=1)
                last = np.where(ok[:, None], g, last)  # unlabelled: keep the last labelled box
                res = tr.step(f, boxes_xywh=last)
            else:
                res = tr.step(f)
            w.write(fi, res, ids)
        dt = (time.perf_counter() - t0) / max(1, k)
    return dt, tr.stats


def rule_boxes(kps: np.ndarray, rule) -> np.ndarray:
    """(T, K, 2) keypoints -> (T, 4) xywh boxes by the bundle's keypoint-extent rule."""
    return np.stack(
        [xyxy_to_xywh(box_from_keypoints(k, rule.pad_frac, rule.min_pad_px)) for k in kps]
    )


def flies(bundle, precision: str, out: Path) -> dict:
    data = read_labels(FLY_SLP)
    by_frame = {lf.frame_index: lf for lf in data.frames}
    tracks = sorted({i.track for lf in data.frames for i in lf.instances if i.track})
    start, stop = 2400, 3000
    cap = cv2.VideoCapture(str(FLY_VIDEO))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    frames = []
    for fi in range(start, stop):
        ok, f = cap.read()
        if not ok:
            break
        frames.append((fi, f))
    cap.release()
    gt = []
    for fi, _ in frames:
        lf = by_frame.get(fi)
        kp = np.full((len(tracks), len(data.keypoint_names), 2), np.nan)
        if lf:
            for inst in lf.instances:
                kp[tracks.index(inst.track)] = inst.keypoints
        gt.append(rule_boxes(kp, bundle.spec.box_rule))
    return score_clip(
        bundle, lambda: frames, gt, tracks, FLY_SLP, (start, stop), "flies", precision, out
    )


def score_clip(bundle, frames, gt, tracks, labels, span, name, precision, out: Path) -> dict:
    """STEP and STEP* on one labelled clip (``frames()`` gives its (number, frame) pairs):
    tracks CSVs and scores written as ``<name>_<mode>_<precision>.*`` under ``out``."""
    result = {}
    for mode in ("step", "step_star"):
        csv = out / f"{name}_{mode}_{precision}.csv"
        dt, st = track_sequence(
            bundle, frames(), gt[0], tracks, gt, precision, csv, topdown=(mode == "step_star")
        )
        ev = evaluate_files(
            csv,
            labels,
            targets={t: t for t in tracks},
            model=str(bundle.path),
            frames=span,
        )
        ev["speed"] = {
            f"ms_per_frame_{len(tracks)}_targets": 1000 * dt,
            "memory_update_rate": st.memory_target_updates / max(1, st.target_frames),
        }
        write_json(ev, out / f"{name}_{mode}_{precision}.json")
        result[mode] = ev
    return result


def flies4(bundle, precision: str, out: Path) -> dict:
    """The four-fly clip of the validation frames (benchmarks/groups_clip.py)."""
    import groups_clip as G

    split = G.SPLITS["val"]
    folder = G.write(split)
    kp = G.keypoints(split)
    gt = [rule_boxes(k, bundle.spec.box_rule) for k in kp]
    return score_clip(
        bundle,
        lambda: enumerate(G.frames(split)),
        gt,
        list(G.TRACKS),
        folder / "labels.slp",
        (0, len(split)),
        "flies4",
        precision,
        out,
    )


def openfield(bundle, precision: str, out: Path, work: Path) -> dict:
    from steptrack.export.frame_cache import FrameStore
    from steptrack.export.synthetic import write_synthetic_sequences

    data = read_labels(OPENFIELD_CSV)
    val = [lf for i, lf in enumerate(data.frames) if i % 10 == 0]  # the training split's rule
    seq_root = work / "openfield_val_seq"
    if not (seq_root / "done").exists():
        sub = PoseData(data.keypoint_names, data.skeleton, val, data.is_video)
        write_synthetic_sequences(sub, FrameStore(), seq_root, n_frames=15, seed=0)
        (seq_root / "done").write_text("seed 0, 15 frames, held-out images i % 10 == 0\n")
    seqs = sorted(p for p in seq_root.iterdir() if p.is_dir())
    result = {}
    for mode in ("step", "step_star"):
        per, times = [], []
        for sq in seqs:
            imgs = sorted(sq.glob("img*.png"))
            frames = [(i, cv2.imread(str(p))) for i, p in enumerate(imgs)]
            labels = read_labels(next(sq.glob("CollectedData_*.csv")))
            kps = [np.stack([inst.keypoints for inst in lf.instances]) for lf in labels.frames]
            gt = [rule_boxes(k, bundle.spec.box_rule) for k in kps]
            init = np.array([json.loads((sq / "box.json").read_text())["box"]])
            csv = out / "openfield_csv" / f"{sq.name}_{mode}_{precision}.csv"
            csv.parent.mkdir(parents=True, exist_ok=True)
            dt, _ = track_sequence(
                bundle, frames, init, ["mouse"], gt, precision, csv, topdown=(mode == "step_star")
            )
            times.append(dt)
            per.append(
                evaluate_files(csv, next(sq.glob("CollectedData_*.csv")), model=str(bundle.path))
            )
        w = np.array([p["overall"]["visible_keypoints"] for p in per], dtype=np.float64)
        keys = ["mse", "oks", "pdj@0.05", "pdj@0.08", "mean_iou", "op_auc"]
        pooled = {
            k: float(np.nansum([p["overall"][k] * wi for p, wi in zip(per, w)]) / w.sum())
            for k in keys
        }
        curve = np.mean([p["overall"]["op_curve"] for p in per], axis=0).tolist()
        pooled.update(
            {
                "sequences": len(seqs),
                "frames": int(sum(p["overall"]["frames"] for p in per)),
                "lost_frames": int(sum(p["overall"]["lost_frames"] for p in per)),
                **pooled_identity(per),
                "op_curve": curve,
                "ms_per_frame": 1000 * float(np.median(times)),
            }
        )
        res = {
            "overall": pooled,
            "per_sequence": [p["overall"] for p in per],
            "op_thresholds": per[0]["op_thresholds"],
            "weighting": "visible keypoints",
        }
        write_json(res, out / f"openfield_{mode}_{precision}.json")
        result[mode] = res
    return result


def pooled_identity(per: list[dict]) -> dict:
    """IDF1 from the IDTP / IDFP / IDFN summed over sequences, and their identity switches."""
    ids = [p["identity"] for p in per]
    tp, fp, fn = (sum(int(i[k]) for i in ids) for k in ("idtp", "idfp", "idfn"))
    return {
        "idf1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan"),
        "id_switches": sum(int(i["id_switches"]) for i in ids),
    }


def plot_op(results: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for label, r in results.items():
        ov = r["overall"]
        thr = r.get("op_thresholds") or np.arange(1, 101) / 100
        ax.plot(thr, ov["op_curve"], label=f"{label} (AUC {ov['op_auc']:.3f})")
    ax.set_xlabel("IoU threshold T")
    ax.set_ylabel("OP_T (fraction of frames with IoU > T)")
    ax.set_title(title)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bundle", choices=["flies", "openfield", "flies4"], help="which validation set")
    p.add_argument(
        "--model",
        default=None,
        help="bundle name or folder to evaluate (default: the shipped one of that name)",
    )
    p.add_argument("--precision", nargs="+", default=["fp32"])
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--work", default=str(ROOT / "runs"))
    p.add_argument(
        "--write-metrics", action="store_true", help="record the results in the bundle's model.json"
    )
    a = p.parse_args(argv)
    if a.write_metrics and a.bundle == "flies4":
        p.error("--write-metrics records the flies validation, not flies4")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bundle = steptrack.load(a.model or ("flies" if a.bundle == "flies4" else a.bundle))
    curves = {}
    summary = {
        "bundle": a.bundle,
        "machine": platform.processor() or platform.machine(),
        "results": {},
    }
    for prec in a.precision:
        if a.bundle == "openfield":
            r = openfield(bundle, prec, out, Path(a.work))
        else:
            r = (flies if a.bundle == "flies" else flies4)(bundle, prec, out)
        summary["results"][prec] = {
            m: r[m]["overall"] | ({"speed": r[m].get("speed")} if "speed" in r[m] else {})
            for m in r
        }
        for m in r:
            curves[f"{'STEP' if m == 'step' else 'STEP*'} {prec}"] = r[m]
            if "targets" in r[m]:
                print(f"== {a.bundle} {m} {prec}")
                print(format_table(r[m]))
            else:
                o = r[m]["overall"]
                print(
                    f"== {a.bundle} {m} {prec}: "
                    + ", ".join(
                        f"{k} {o[k]:.3f}"
                        for k in ("pdj@0.05", "pdj@0.08", "oks", "mean_iou", "idf1")
                    )
                    + f", id_switches {o['id_switches']}"
                )
    plot_op(curves, out / f"{a.bundle}_op_curve.png", f"{a.bundle}: OP_T on validation")
    write_json(summary, out / f"{a.bundle}_summary.json")
    if a.write_metrics:
        record_metrics(bundle.path / "model.json", summary)
    return 0


def record_metrics(manifest: Path, summary: dict) -> None:
    """Copy the headline validation numbers into the bundle's model.json (metrics.tracking)."""
    keys = (
        "pdj@0.05",
        "pdj@0.08",
        "oks",
        "mse",
        "mean_iou",
        "op_auc",
        "swap_frames",
        "idf1",
        "id_switches",
        "switches_per_hour",
        "lost_frames",
        "frames",
    )
    d = json.loads(manifest.read_text())
    d.setdefault("metrics", {})["tracking"] = {
        prec: {mode: {k: r[mode].get(k) for k in keys if k in r[mode]} for mode in r}
        for prec, r in summary["results"].items()
    }
    d["metrics"]["tracking_command"] = f"python benchmarks/report.py {summary['bundle']}"
    write_text(manifest, json.dumps(d, indent=2))


if __name__ == "__main__":
    raise SystemExit(main())

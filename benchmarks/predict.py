"""Error of ``--predict`` (px): each keypoint predicted N ms ahead against the real pose then.

On the fly clip's labels (``shared/data/flies``: 25 fps, two flies, 13 nodes; SLEAP model
predictions with consistent tracks), each frame's pose is handed to the live predictor
(:class:`steptrack.live.predict.Predictor`, fed every earlier frame at its capture time
f / 25 s) and moved ``+H`` ms ahead; the error is the distance to the labelled point at
f + H. At +40 and +80 ms that point is a labelled frame; at +20 and +50 ms it falls between
two frames and the truth is the straight line between them (which favours the
constant-velocity model a little: say so beside the numbers). ``none`` is no prediction
(the pose as measured, H ms late). The Kalman filter's ``q`` and ``r`` are picked on the
training frames (0-2399) from a small grid; every number is on the validation frames
(2400-2999): every labelled point (``all``) and the thorax on the frames where it moves
over 3 px / frame (``moving``, a walking fly).

    python benchmarks/predict.py --json benchmarks/results/predict_flies.json \
        --md benchmarks/results/predict_flies.md
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from _common import FLY_SLP, parser, write_json
from steptrack.live.predict import PredictConfig, Predictor
from steptrack.results import FrameResult, TargetResult

FPS = 25.0
HORIZONS_MS = (20.0, 40.0, 50.0, 80.0)
TRAIN, VAL = (0, 2400), (2400, 3000)
Q_GRID = (1e2, 1e3, 1e4, 1e5)
R_GRID = (4.0, 16.0, 64.0)
THORAX = 1  # the node whose speed splits off the moving frames


def load_points() -> np.ndarray:
    """(F, 2, K, 2) labelled points by frame and track (NaN where missing)."""
    import sleap_io as sio

    labels = sio.load_slp(str(FLY_SLP))
    tracks = sorted({i.track.name for lf in labels for i in lf.instances if i.track})
    n_nodes = len(labels.skeletons[0].nodes)
    f_n = 1 + max(lf.frame_idx for lf in labels)
    pts = np.full((f_n, len(tracks), n_nodes, 2), np.nan)
    for lf in labels:
        for inst in lf.instances:
            if inst.track is not None:
                pts[lf.frame_idx, tracks.index(inst.track.name)] = inst.numpy()[:, :2]
    return pts


def result_of(frame: int, pts: np.ndarray) -> FrameResult:
    """The labelled pose of one frame as a tracker result (score 1 where labelled)."""
    targets = []
    for j, p in enumerate(pts):
        ok = np.isfinite(p).all(axis=1)
        kp = np.c_[p, np.where(ok, 1.0, 0.0)]
        box = np.r_[np.nanmin(p, 0), np.nanmax(p, 0)] if ok.any() else np.full(4, np.nan)
        targets.append(TargetResult(f"fly{j}", box, 1.0, kp, False, not ok.any()))
    return FrameResult(frame, tuple(targets))


def truth_at(pts: np.ndarray, frame: int, ms: float) -> np.ndarray | None:
    """The labelled points ``ms`` after ``frame`` (between two frames: the line between)."""
    pos = frame + ms / 1000.0 * FPS
    lo = int(math.floor(pos))
    if lo + 1 >= len(pts):
        return None
    w = pos - lo
    return pts[lo] if w == 0 else (1 - w) * pts[lo] + w * pts[lo + 1]


def errors(
    pts: np.ndarray,
    span: tuple[int, int],
    config: PredictConfig | None,
    horizons: tuple[float, ...] = HORIZONS_MS,
) -> dict[str, dict[float, np.ndarray]]:
    """Errors (px) at each horizon over the frames ``span``: of every labelled point
    (``all``), and of the thorax on frames where it moves over 3 px / frame (``moving``)."""
    pred = Predictor(config or PredictConfig(0.0), pcutoff=0.5)
    out: dict[str, dict[float, list[np.ndarray]]] = {
        k: {h: [] for h in horizons} for k in ("all", "moving")
    }
    for f in range(span[0], span[1]):
        res = result_of(f, pts[f])
        pred.update(f / FPS, res)
        if f == span[0] or f + 3 >= span[1]:  # +80 ms needs frames f + 2 and f + 3
            continue
        speed = np.linalg.norm(pts[f, :, THORAX] - pts[f - 1, :, THORAX], axis=-1)
        for h in horizons:
            truth = truth_at(pts, f, h)
            assert truth is not None
            moved = res if config is None else pred.predict(res, h / 1000.0)
            assert moved is not None
            got = np.stack([t.keypoints[:, :2] for t in moved.targets])
            d = np.linalg.norm(got - truth, axis=-1)  # (targets, nodes)
            out["all"][h].append(d[np.isfinite(d)])
            fast = d[speed > 3.0, THORAX]
            out["moving"][h].append(fast[np.isfinite(fast)])
    return {k: {h: np.concatenate(v) for h, v in hs.items()} for k, hs in out.items()}


def summary(d: np.ndarray) -> dict[str, float]:
    return {"mean": round(float(d.mean()), 2), "median": round(float(np.median(d)), 2),
            "p95": round(float(np.percentile(d, 95)), 2), "points": int(d.size)}  # fmt: skip


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--md", metavar="OUT", help="also write the table as Markdown")
    a = p.parse_args()
    pts = load_points()
    tune = {
        (q, r): float(errors(pts, TRAIN, PredictConfig(0.0, "kalman", q=q, r=r), (40.0,))
                      ["all"][40.0].mean())
        for q in Q_GRID for r in R_GRID
    }  # fmt: skip
    q, r = min(tune, key=lambda k: tune[k])
    models: dict[str, PredictConfig | None] = {
        "none": None,
        "velocity": PredictConfig(0.0, "velocity"),
        "kalman": PredictConfig(0.0, "kalman", q=q, r=r),
    }
    results: dict[str, Any] = {}
    for name, cfg in models.items():
        errs = errors(pts, VAL, cfg)
        results[name] = {k: {f"+{h:g}ms": summary(e[h]) for h in HORIZONS_MS}
                         for k, e in errs.items()}  # fmt: skip
    out = {"data": "flies labels (SLEAP predictions), validation frames 2400-2999, 25 fps",
           "truth": "+20/+50 ms: linear interpolation between the labelled frames; +40/+80 ms: "
                    "labelled frames",
           "subsets": {"all": "every labelled point", "moving": "the thorax, on frames where "
                       "it moved over 3 px since the last"},
           "kalman": {"q": q, "r": r, "picked_by": "the least mean error at +40 ms on the "
                      "training frames 0-2399"},
           "kalman_tuning_mean_px_at_40ms": {f"q={k[0]:g},r={k[1]:g}": round(v, 3)
                                             for k, v in tune.items()},
           "errors_px": results}  # fmt: skip
    write_json(a.json, out)
    lines = ["| points | model | " + " | ".join(f"+{h:g} ms mean / p95" for h in HORIZONS_MS)
             + " |", "|---" * (len(HORIZONS_MS) + 2) + "|"]  # fmt: skip
    for k in ("all", "moving"):
        for name, res in results.items():
            cells = [f"{res[k][f'+{h:g}ms']['mean']} / {res[k][f'+{h:g}ms']['p95']}"
                     for h in HORIZONS_MS]  # fmt: skip
            lines.append(f"| {k} | {name} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    if a.md:
        from steptrack.files.atomic import write_text

        write_text(a.md, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Labelled images rendered as short synthetic evaluation sequences (DeepLabCut layout).

Each labelled image moves along a smooth random similarity path
(:func:`steptrack.trajectory.evaluation_trajectory`, the training sampler's motion range)
and is written as PNG frames with the moved labels, so a tracker can be started from the
first-frame box and scored on the rest (``benchmarks/report.py``).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from steptrack.errors import InputError
from steptrack.geometry import box_from_keypoints, xyxy_center_size, xyxy_to_xywh
from steptrack.labels.readers import PoseData
from steptrack.trajectory import affine_points, evaluation_trajectory, points_inside

from .frame_cache import FrameStore
from .sampler import SamplerConfig

log = logging.getLogger(__name__)

__all__ = ["sequence_affines", "write_synthetic_sequences"]


def sequence_affines(
    keypoints: np.ndarray,
    shape: tuple[int, ...],
    n_frames: int,
    seed: int,
    index: int,
    cfg: SamplerConfig,
) -> np.ndarray:
    """(T, 3, 3) affines of the sequence of labelled image ``index`` (keypoints (N, K, 2),
    image shape (H, W, ...)): the motion is about the animals' union box, and frame 0 keeps
    every labelled keypoint inside the image."""
    boxes = np.stack([box_from_keypoints(k, cfg.pad_frac, cfg.min_pad_px) for k in keypoints])
    union = np.concatenate([boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)])
    c, s = xyxy_center_size(union)
    return evaluation_trajectory(
        (int(seed), int(index)), n_frames, c, s, keypoints, shape, cfg.motion
    )


def _dlc_csv(path: Path, names: Sequence[str], images: list[str], kps: np.ndarray, ids: list[str]):
    """Write a DeepLabCut CollectedData CSV: kps (T, N, K, 2); one individual per N."""
    multi = kps.shape[1] > 1
    ncol = kps.shape[1] * len(names) * 2
    rows = [["scorer"] + ["synthetic"] * ncol]
    if multi:
        rows.append(["individuals"] + [i for i in ids for _ in range(2 * len(names))])
    rows.append(["bodyparts"] + [n for _ in ids for n in names for _ in range(2)])
    rows.append(["coords"] + ["x", "y"] * (ncol // 2))
    for img, k in zip(images, kps):
        flat = k.reshape(-1)
        rows.append([img] + ["" if not np.isfinite(v) else repr(float(v)) for v in flat])
    path.write_text("\n".join(",".join(r) for r in rows) + "\n", encoding="utf-8")


def write_synthetic_sequences(
    data: PoseData,
    frames: FrameStore,
    out_dir: str | os.PathLike,
    n_frames: int = 15,
    seed: int = 0,
    cfg: SamplerConfig | None = None,
) -> list[Path]:
    """Render each labelled image as a smooth synthetic sequence with DeepLabCut labels.

    Writes ``out_dir/seqNNN/img0000.png ...``, ``CollectedData_synthetic.csv`` and
    ``box.json`` (first-frame xywh box of the first instance); returns the sequence folders.
    The path of the ``i``-th labelled image is :func:`sequence_affines` with ``(seed, i)``:
    frame 0 keeps every labelled keypoint in the image, the same seed writes the same files.
    """
    cfg = cfg or SamplerConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for i, lf in enumerate(data.frames):
        insts = [
            inst
            for inst in lf.instances
            if int(np.all(np.isfinite(inst.keypoints), axis=1).sum()) >= cfg.min_visible
        ]
        if not insts:
            log.info(
                "skipping %s: no instance with %d visible keypoints", lf.source, cfg.min_visible
            )
            continue
        raw = frames.get(lf.source, lf.frame_index)
        hgt, wid = raw.shape[:2]
        border = frames.mean_color(lf.source, lf.frame_index)
        kps = np.stack([np.asarray(inst.keypoints, np.float64) for inst in insts])  # (N, K, 2)
        mats = sequence_affines(kps, raw.shape, n_frames, seed, i, cfg)
        seq = out / f"seq{len(written):03d}"
        seq.mkdir(parents=True, exist_ok=True)
        names, all_k = [], []
        for t, m in enumerate(mats):
            img = cv2.warpAffine(
                raw,
                m[:2],
                (wid, hgt),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=border,
            )
            name = f"img{t:04d}.png"
            if not cv2.imwrite(str(seq / name), img):
                raise InputError(f"cannot write {seq / name}")
            k = affine_points(m, kps)
            all_k.append(np.where(points_inside(k, raw.shape)[..., None], k, np.nan))
            names.append(name)
        ids = [inst.track or f"animal{j}" for j, inst in enumerate(insts)]
        if len(set(ids)) != len(ids):
            ids = [f"animal{j}" for j in range(len(insts))]
        _dlc_csv(
            seq / "CollectedData_synthetic.csv", data.keypoint_names, names, np.stack(all_k), ids
        )
        b0 = box_from_keypoints(all_k[0][0], cfg.pad_frac, cfg.min_pad_px)
        meta = {"box": [float(v) for v in xyxy_to_xywh(b0)], "source": lf.source}
        (seq / "box.json").write_text(json.dumps(meta), encoding="utf-8")
        written.append(seq)
    log.info("wrote %d synthetic sequences to %s", len(written), out)
    return written

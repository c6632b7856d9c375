"""A bundle scored on labelled frames: what ``steptrack eval LABELS --model BUNDLE`` runs.

The model runs on the labelled frames itself, so nothing depends on how a folder was
ordered or tracked: frames are matched to the train/test split by *source name*
(:mod:`steptrack.labels.split`; the split the bundle recorded at export, or a split.json).

Two settings per split side, as in the paper:

* ``top_down`` (STEP*): every labelled frame on its own, the tracker started on the frame
  from the label boxes (the training box rule) and run top-down on it with those boxes:
  keypoints and box from the label box alone;
* ``step`` (STEP, first-frame box): image labels become short synthetic sequences
  (:func:`steptrack.analysis.label_views.synthetic_sequence`) tracked from the frame-0
  boxes; video labels are tracked through each run of consecutive labelled frames from
  the first frame's boxes. Frames after the first are scored.

Scores per side and setting are :func:`steptrack.analysis.evaluation.evaluate_arrays`
(MSE, OKS, PDJ@0.05/0.08, IoU, ...) with a per-keypoint table (mean, median, RMSE px,
PDJ@x) keyed by keypoint name, like DeepLabCut's evaluate_network for train and test.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BundleError, InputError, ParameterError
from ..geometry import box_from_keypoints, xyxy_to_xywh
from ..io.images import is_image
from ..labels.readers import LabeledFrame, PoseData
from ..labels.split import Split, SplitIndex, read_split, source_names
from . import metrics as M
from .evaluation import evaluate_arrays

log = logging.getLogger(__name__)

SIDES = ("train", "test", "all")
#: Frames of each synthetic sequence in the ``step`` setting (the first is the init frame).
SEQUENCE_FRAMES = 8


@dataclass
class _Pool:
    """Predictions and ground truth of one side and setting, one row per instance."""

    pb: list[np.ndarray]
    pk: list[np.ndarray]
    gb: list[np.ndarray]
    gk: list[np.ndarray]
    lost: list[bool]

    @classmethod
    def new(cls) -> _Pool:
        return cls([], [], [], [], [])

    def add(self, pb, pk, gb, gk, lost=False) -> None:
        self.pb.append(np.asarray(pb, np.float64))
        self.pk.append(np.asarray(pk, np.float64)[:, :3])  # x, y and the score
        self.gb.append(np.asarray(gb, np.float64))
        self.gk.append(np.asarray(gk, np.float64))
        self.lost.append(bool(lost))

    def __len__(self) -> int:
        return len(self.gb)


def bundle_split(spec) -> Split | None:
    """The split a bundle recorded at export (``provenance.split``), or None."""
    d = (spec.provenance or {}).get("split")
    return Split.from_dict(d, "model.json provenance.split") if isinstance(d, dict) else None


def select_frames(pose: PoseData, split: Split | None, which: str) -> dict[str, list[LabeledFrame]]:
    """Labelled frames per side: ``train``/``test`` of the split, or ``all`` (both sides
    when there is a split, else every labelled frame under ``all``)."""
    if which not in SIDES:
        raise ParameterError("split", f"{{name}} must be one of {', '.join(SIDES)}, not {which!r}")
    frames = [lf for lf in pose.frames if lf.instances]
    if split is None:
        if which != "all":
            raise ParameterError(
                "split",
                "the model records no train/test split: use {name} all "
                "or give the run's split.json",
            )
        names = source_names(lf.source for lf in pose.frames)
        return {"all": sorted(frames, key=lambda lf: (names[lf.source], lf.frame_index))}
    idx = SplitIndex(split)
    sides: dict[str, list[LabeledFrame]] = {"train": [], "test": []}
    unnamed = 0
    for lf in frames:
        s = idx.side(lf.source, lf.frame_index)
        if s is None:
            unnamed += 1
        else:
            sides[s].append(lf)
    if unnamed:
        log.info("%d labelled frames are not in the split (not evaluated)", unnamed)
    if which != "all":
        sides = {which: sides[which]}
    names = source_names(lf.source for lf in pose.frames)
    for v in sides.values():  # one order whatever the labels' row order
        v.sort(key=lambda lf: (names[lf.source], lf.frame_index))
    if not any(sides.values()):
        raise InputError(
            "no labelled frame matches the split by source name: are these the "
            "labels the model was trained on?"
        )
    return {k: v for k, v in sides.items() if v}


class _Reader:
    """Frames of labelled sources: images from disk, video frames through one reader."""

    def get(self, lf: LabeledFrame) -> np.ndarray:
        from ..io.video import read_frame

        if is_image(lf.source):
            import cv2

            img = cv2.imdecode(np.fromfile(lf.source, dtype=np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f"cannot read the labelled image {lf.source}")
            return img
        return read_frame(lf.source, lf.frame_index)


class LabelEvaluator:
    """Runs one bundle on labelled frames (see the module docstring).

    Args:
        bundle: the model. pose: the labels. threads: onnxruntime threads.
        sequence_frames: frames per synthetic sequence (``step`` setting on images).
        draw: called as ``draw(side, name, image, result, gt_keypoints)`` for each
            top-down frame (``--images``).
    """

    def __init__(
        self,
        bundle,
        pose: PoseData,
        threads: int | None = None,
        sequence_frames: int = SEQUENCE_FRAMES,
        draw: Callable[..., None] | None = None,
    ) -> None:
        from ..tracking.tracker import Tracker

        self.bundle, self.spec, self.pose = bundle, bundle.spec, pose
        self.tracker = Tracker(bundle, threads=threads)
        self.rule = self.spec.box_rule
        self.n_seq = max(2, int(sequence_frames))
        self.draw = draw
        common = [n for n in self.spec.keypoints if n in pose.keypoint_names]
        if not common:
            raise InputError(
                f"no keypoint names in common: model {list(self.spec.keypoints)[:6]}, "
                f"labels {list(pose.keypoint_names)[:6]}"
            )
        missing = [n for n in self.spec.keypoints if n not in common]
        if missing:
            log.warning(
                "keypoints of the model not in the labels, not scored: %s", ", ".join(missing)
            )
        self.names = common
        self._pi = [self.spec.keypoints.index(n) for n in common]
        self._gi = [pose.keypoint_names.index(n) for n in common]
        self.src_names = source_names(lf.source for lf in pose.frames)
        self.reader = _Reader()

    # -- ground truth of one frame
    def _targets(self, lf: LabeledFrame, width: int, height: int):
        """(ids, xyxy boxes (N, 4), own boxes or None, keypoints (N, K', 2)) of usable
        instances (a finite box overlapping the image)."""
        ids, boxes, own, kps = [], [], [], []
        tracked = any(i.track is not None for i in lf.instances)
        for n, inst in enumerate(lf.instances):
            kp = np.asarray(inst.keypoints, np.float64)[:, :2]
            b = (
                inst.box_xyxy
                if inst.box_xyxy is not None and np.all(np.isfinite(inst.box_xyxy))
                else None
            )
            box = (
                b
                if b is not None
                else box_from_keypoints(kp, self.rule.pad_frac, self.rule.min_pad_px)
            )
            if not np.all(np.isfinite(box)):
                continue
            c = np.clip(box, [0, 0, 0, 0], [width, height, width, height])
            if c[2] - c[0] < 1 or c[3] - c[1] < 1:
                continue
            ids.append(inst.track if tracked and inst.track is not None else str(n))
            boxes.append(np.asarray(box, np.float64))
            own.append(None if b is None else np.asarray(b, np.float64))
            kps.append(kp[self._gi])
        if len(set(ids)) != len(ids):
            ids = [str(i) for i in range(len(ids))]
        return ids, np.array(boxes).reshape(-1, 4), own, np.array(kps).reshape(-1, len(self._gi), 2)

    @staticmethod
    def _init_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
        c = np.clip(boxes, 0, [width, height, width, height])
        return xyxy_to_xywh(c)

    def _pred(self, t) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(t.box_xyxy, np.float64), np.asarray(t.keypoints, np.float64)[self._pi]

    # -- the two settings
    def top_down(
        self, side: str, frames: Sequence[LabeledFrame], pool: _Pool, per_image: list[dict]
    ) -> None:
        for lf in frames:
            img = self.reader.get(lf)
            h, w = img.shape[:2]
            ids, boxes, _, kps = self._targets(lf, w, h)
            if not ids:
                continue
            xywh = self._init_boxes(boxes, w, h)
            self.tracker.init(img, xywh, ids=ids)
            res = self.tracker.step(img, boxes_xywh=xywh)
            rows = []
            for t, gb, gk in zip(res.targets, boxes, kps):
                pb, pk = self._pred(t)
                pool.add(pb, pk, gb, gk, t.lost)
                rows.append(M.keypoint_distances(pk[:, :2], gk))
            d = np.concatenate(rows)
            name = self.src_names[lf.source]
            pred = np.stack([self._pred(t)[1][:, :2] for t in res.targets])
            per_image.append(
                {
                    "source": name,
                    "frame": int(lf.frame_index),
                    "instances": len(ids),
                    "mean_px": float(np.nanmean(d)) if np.isfinite(d).any() else None,
                    "pdj@0.05": M.pdj(pred, kps, boxes, 0.05),
                }
            )
            if self.draw is not None:
                full = np.full((len(kps), self.spec.num_keypoints, 2), np.nan)
                full[:, self._pi] = kps
                self.draw(side, name, lf.frame_index, img, res, full)

    def step_images(self, frames: Sequence[LabeledFrame], pool: _Pool, seed: int = 0) -> None:
        from .label_views import synthetic_sequence

        for lf in frames:
            img = self.reader.get(lf)
            h, w = img.shape[:2]
            ids, _, own, kps = self._targets(lf, w, h)
            if not ids:
                continue
            seq, skp, sbx = synthetic_sequence(
                img, kps, own, self.src_names[lf.source], self.n_seq, self.rule, seed
            )
            ok0 = np.all(np.isfinite(sbx[0]), axis=1)
            if not ok0.all():
                continue
            self.tracker.init(seq[0], self._init_boxes(sbx[0], w, h), ids=ids)
            for t in range(1, len(seq)):
                res = self.tracker.step(seq[t])
                for i, tr in enumerate(res.targets):
                    if np.all(np.isfinite(sbx[t, i])):
                        pb, pk = self._pred(tr)
                        pool.add(pb, pk, sbx[t, i], skp[t, i], tr.lost)

    def step_video(self, frames: Sequence[LabeledFrame], pool: _Pool) -> None:
        from ..io.video import VideoReader

        by_video: dict[str, list[LabeledFrame]] = {}
        for lf in frames:
            by_video.setdefault(lf.source, []).append(lf)
        for src, lfs in by_video.items():
            lfs.sort(key=lambda f: f.frame_index)
            runs, cur = [], [lfs[0]]
            for a, b in zip(lfs, lfs[1:]):
                if b.frame_index == a.frame_index + 1:
                    cur.append(b)
                else:
                    runs.append(cur)
                    cur = [b]
            runs.append(cur)
            for run in runs:
                if len(run) < 2:
                    continue
                by_index = {lf.frame_index: lf for lf in run}
                with VideoReader(src, start_frame=run[0].frame_index, max_frames=len(run)) as r:
                    ids0 = None
                    for fi, img in r:
                        if img is None:
                            continue
                        h, w = img.shape[:2]
                        ids, boxes, _, kps = self._targets(by_index[fi], w, h)
                        if ids0 is None:
                            if not ids:
                                break
                            ids0 = ids
                            self.tracker.init(img, self._init_boxes(boxes, w, h), ids=ids)
                            continue
                        res = self.tracker.step(img)
                        gt = {t: (b, k) for t, b, k in zip(ids, boxes, kps)}
                        for tr in res.targets:
                            if tr.target_id in gt:
                                pb, pk = self._pred(tr)
                                gb, gk = gt[tr.target_id]
                                pool.add(pb, pk, gb, gk, tr.lost)


def _score(pool: _Pool, names: Sequence[str], sigmas: np.ndarray) -> dict[str, Any]:
    k = len(names)
    if not len(pool):
        empty = np.zeros((0, 1, 4))
        res = evaluate_arrays(
            empty,
            np.zeros((0, 1, k, 2)),
            empty,
            np.zeros((0, 1, k, 2)),
            assignment=[0],
            sigmas=sigmas,
            keypoint_names=names,
        )
    else:
        res = evaluate_arrays(
            np.stack(pool.pb)[:, None],
            np.stack(pool.pk)[:, None],
            np.stack(pool.gb)[:, None],
            np.stack(pool.gk)[:, None],
            assignment=[0],
            lost=np.array(pool.lost)[:, None],
            sigmas=sigmas,
            keypoint_names=names,
        )
    o = dict(res["overall"])
    # pooled instances are no sequence: no swap or identity numbers
    for key in (
        "target",
        "gt",
        "swap_frames",
        "op_curve",
        "idf1",
        "id_switches",
        "switches_per_hour",
    ):
        o.pop(key, None)
    o["instances"] = o.pop("frames")
    return o


def evaluate_labels(
    labels: str | os.PathLike,
    model: str | os.PathLike,
    *,
    split: str = "test",
    split_file: str | os.PathLike | None = None,
    images_dir: str | os.PathLike | None = None,
    threads: int | None = None,
    sequence_frames: int = SEQUENCE_FRAMES,
    step_mode: bool = True,
) -> dict[str, Any]:
    """Run ``model`` on the labelled frames of ``split`` and score them (module docstring).

    Args:
        labels: anything :func:`steptrack.labels.readers.read_labels` reads.
        model: bundle name or folder.
        split: ``test``, ``train`` or ``all``.
        split_file: a split.json (default: the split the bundle recorded).
        images_dir: write each evaluated test image (``all`` without a split: every image)
            with labels and top-down predictions drawn.
        step_mode: also run the ``step`` setting (synthetic / real sequences).

    Returns:
        ``{"model", "labels", "split", "keypoints", "results": {side: {"frames",
        "top_down", "step", "images"}}}``; every setting has the metrics of
        :func:`evaluate_arrays` and ``per_keypoint`` keyed by keypoint name.

    Raises:
        ParameterError: ``split`` unknown or not recorded. InputError: unreadable inputs,
        nothing matching the split.
    """
    from ..labels.readers import read_labels
    from ..model import bundle as bundles
    from .eval_files import load_spec

    try:
        bundle = bundles.load(str(model))
    except BundleError:
        load_spec(str(model))  # the clearer error for a folder that is not a bundle
        raise
    pose = read_labels(labels)
    sp = read_split(split_file) if split_file else bundle_split(bundle.spec)
    sides = select_frames(pose, sp, split)
    draw = None
    if images_dir is not None:
        from .label_views import image_writer

        draw = image_writer(Path(images_dir), bundle.spec, set(sides) & {"test", "all"})
    ev = LabelEvaluator(bundle, pose, threads=threads, sequence_frames=sequence_frames, draw=draw)
    spec = bundle.spec
    sig = np.full(len(ev.names), M.DEFAULT_OKS_SIGMA)
    if spec.oks_sigmas:
        sig = np.array([spec.oks_sigmas[spec.keypoints.index(n)] for n in ev.names])
    results: dict[str, Any] = {}
    for side, frames in sides.items():
        td, steps = _Pool.new(), _Pool.new()
        per_image: list[dict[str, Any]] = []
        ev.top_down(side, frames, td, per_image)
        out: dict[str, Any] = {"frames": len(frames), "top_down": _score(td, ev.names, sig)}
        if step_mode:
            imgs = [lf for lf in frames if is_image(lf.source)]
            vids = [lf for lf in frames if not is_image(lf.source)]
            if imgs:
                ev.step_images(imgs, steps)
            if vids:
                ev.step_video(vids, steps)
            out["step"] = _score(steps, ev.names, sig)
            out["step"]["sequence_frames"] = ev.n_seq if imgs else None
        out["images"] = per_image
        results[side] = out
    return {
        "model": spec.name,
        "model_path": str(bundle.path),
        "labels": str(labels),
        "split": (
            {
                "rule": sp.rule,
                "seed": sp.seed,
                "fraction": sp.fraction,
                "from": str(split_file) if split_file else "model.json",
            }
            if sp
            else None
        ),
        "requested": split,
        "keypoints": list(ev.names),
        "sigmas": sig.tolist(),
        "results": results,
    }

"""A whole training config from labels alone: what ``steptrack train LABELS`` infers.

From the labels (a DeepLabCut project folder or CollectedData CSV/H5, a SLEAP ``.slp``, a
COCO keypoint JSON):

* keypoints, skeleton and ``num_keypoints`` from the labels (a DLC project's bodyparts);
* mode: ``natural`` (samples from real video frames of each track) when the labels are on
  video frames with track identities, else ``synthetic`` (one image moved by smooth random
  affine motion);
* crop geometry (search area factor, crop size, keypoint stride) by
  :func:`steptrack.export.geometry_probe.probe_geometry`;
* left/right flips when the keypoint names have left/right pairs;
* the train/test split (:mod:`steptrack.labels.split`): DeepLabCut's ``TrainingFraction`` when
  the project's ``config.yaml`` has one; per video by frame range (first 80% of the
  labelled frames train) for video labels; else a seeded 90/10 shuffle by image;
* the DLC ``pcutoff`` (recorded in the exported bundle).

Everything else takes the defaults of the config dataclasses, with the optimiser settings
of the shipped configs. Any value can be overridden by a TOML file of the same layout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from steptrack.errors import ConfigError
from steptrack.labels.dlc_labels import DlcProject, find_dlc_config, read_dlc_project
from steptrack.labels.readers import PoseData, read_labels
from steptrack.labels.split import IMAGE_FRACTION, VIDEO_FRACTION, Split, make_split, source_names

from .augment import infer_flip_pairs
from .config import TrainConfig, _spread_geometry, config_from_dict, merge_dicts
from .geometry_probe import GeometryProbe, probe_geometry

log = logging.getLogger(__name__)

#: Optimiser settings of inferred configs (those of the shipped configs).
OPTIM_DEFAULTS: dict[str, Any] = {
    "lr": 3e-4,
    "lr_backbone": 5e-5,
    "val_every": 200,
    "val_samples": 64,
}
#: Steps of an inferred run: synthetic sequences from images, natural video samples.
MAX_STEPS = {"synthetic": 1200, "natural": 2000}


@dataclass(frozen=True)
class Inferred:
    """An inferred config with what it was inferred from."""

    config: TrainConfig
    data: PoseData
    split: Split
    probe: GeometryProbe
    project: DlcProject | None
    summary: tuple[str, ...]  # one line per inferred fact, for the log


def _is_dlc(path: Path) -> bool:
    return path.is_dir() or path.suffix.lower() in (".csv", ".h5", ".hdf5")


def frame_keys(data: PoseData) -> list[tuple[str, int]]:
    """(source name, frame) of every labelled frame, names as :func:`source_names` gives."""
    names = source_names(lf.source for lf in data.frames)
    return [(names[lf.source], int(lf.frame_index)) for lf in data.frames]


def infer_split(data: PoseData, mode: str, seed: int, project: DlcProject | None = None) -> Split:
    """The default split of the labels (module docstring)."""
    keys = frame_keys(data)
    if project is not None and project.training_fraction is not None:
        return make_split(
            keys, rule="dlc_training_fraction", fraction=project.training_fraction, seed=seed
        )
    if mode == "natural":
        return make_split(keys, rule="frame_range", fraction=VIDEO_FRACTION, seed=seed)
    return make_split(keys, rule="by_image", fraction=IMAGE_FRACTION, seed=seed)


def split_from_rules(cfg: TrainConfig, data: PoseData, seed: int = 0) -> Split | None:
    """The split a config's own rules give (``val_every`` or frame ranges), or None."""
    d = cfg.data
    keys = frame_keys(data)
    if d.val_every:
        train = tuple(k for i, k in enumerate(keys) if i % d.val_every)
        test = tuple(k for i, k in enumerate(keys) if not i % d.val_every)
        return Split(train, test, "every_nth", seed, None, {"val_every": d.val_every})
    if d.train_frames is not None and d.val_frames is not None:
        (a, b), (c, e) = d.train_frames, d.val_frames
        train = tuple(k for k in keys if a <= k[1] < b)
        test = tuple(k for k in keys if c <= k[1] < e)
        return Split(
            train, test, "frame_range", seed, None, {"train_frames": [a, b], "val_frames": [c, e]}
        )
    return None


def infer_config(
    labels: str | Path, overrides: dict[str, Any] | None = None, seed: int = 0
) -> Inferred:
    """Infer a training config and split from ``labels``; ``overrides`` (a config dict,
    paths already absolute) replaces any inferred value.

    Raises:
        InputError: unreadable labels. ConfigError: overrides that do not fit.
    """
    path = Path(labels).expanduser().resolve()
    data = read_labels(path)
    if not data.frames:
        raise ConfigError(f"{path}: no labelled frames")
    project = None
    if _is_dlc(path):
        cfg_yaml = find_dlc_config(path)
        if cfg_yaml is not None:
            project = read_dlc_project(cfg_yaml)
            if project.bodyparts and set(project.bodyparts) != set(data.keypoint_names):
                log.warning(
                    "%s: bodyparts %s differ from the labels' %s",
                    cfg_yaml,
                    list(project.bodyparts),
                    list(data.keypoint_names),
                )
    mode = "natural" if data.is_video and data.tracks else "synthetic"
    probe = probe_geometry(data)
    pairs = infer_flip_pairs(data.keypoint_names)
    d: dict[str, Any] = {
        "name": path.stem if path.is_file() else path.name,
        "geometry": {
            "crop_size": probe.crop_size,
            "stride": 16,
            "kp_stride": probe.kp_stride,
            "search_area_factor": probe.search_area_factor,
        },
        "model": {"num_keypoints": data.num_keypoints},
        "data": {"labels": str(path), "mode": mode},
        "sampler": {"flip_prob": 0.5 if pairs else 0.0},
        "optim": {**OPTIM_DEFAULTS, "max_steps": MAX_STEPS[mode]},
    }
    if project is not None:
        if project.pcutoff is not None:
            d["data"]["pcutoff"] = project.pcutoff
        d["name"] = project.root.name
    if overrides:
        d = merge_dicts(_spread_geometry(d), _spread_geometry(overrides))
    cfg = config_from_dict(d)
    if cfg.model.num_keypoints != data.num_keypoints:
        raise ConfigError(
            f"[model] num_keypoints = {cfg.model.num_keypoints} but the labels "
            f"have {data.num_keypoints} keypoints"
        )
    split = split_from_rules(cfg, data, seed) or infer_split(data, cfg.data.mode, seed, project)
    lines = [
        f"labels: {path} ({len(data.frames)} labelled frames, "
        f"{sum(len(f.instances) for f in data.frames)} instances, "
        f"{data.num_keypoints} keypoints: {', '.join(data.keypoint_names)})",
        f"mode: {cfg.data.mode} ({'tracked video labels' if mode == 'natural' else 'single images'})",
        f"geometry: crop {cfg.model.crop_size}, search area x{cfg.sampler.search_area_factor:g}, "
        f"keypoint stride {cfg.model.kp_stride} (animal ~{probe.box_side_px:.0f} px, "
        f"nearest keypoints ~{probe.nearest_kp_px:.0f} px, motion p99 {probe.motion_p99_px:.0f} px)",
        f"split: {split.rule} (train {len(split.train)}, test {len(split.test)}"
        + (f", fraction {split.fraction:g}" if split.fraction is not None else "")
        + f", seed {split.seed})",
    ]
    if pairs:
        lines.append(
            "flips: "
            + ", ".join(f"{data.keypoint_names[a]}/{data.keypoint_names[b]}" for a, b in pairs)
        )
    if cfg.data.pcutoff is not None:
        lines.append(
            f"pcutoff: {cfg.data.pcutoff:g} (from {project.config if project else 'config'})"
        )
    return Inferred(cfg, data, split, probe, project, tuple(lines))

"""Training samples for STEP: two memory crops and one test crop with their label maps.

Pure NumPy + OpenCV. :class:`SequenceSampler` draws either natural samples (video frames
of one track) or synthetic ones (one image moved by a smooth random similarity path,
:func:`steptrack.trajectory.similarity_trajectory`), with pytracking-style centre/scale
jitter of the crops; frames come from a :class:`~steptrack.export.frame_cache.FrameStore`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from steptrack.encoding import (
    box_ltrb_map,
    gaussian_map,
    keypoint_gaussian_maps,
    keypoint_offset_map,
)
from steptrack.errors import ConfigError, InputError
from steptrack.geometry import box_from_keypoints, search_crop, xyxy_center_size
from steptrack.io.images import is_image
from steptrack.labels.readers import Instance, LabeledFrame, PoseData
from steptrack.trajectory import DEFAULT_MOTION, Motion, affine_points, similarity_trajectory

from .augment import (
    draw_combined_rig,
    draw_flip_rotation,
    draw_rig,
    flip_permutation,
    flip_rotation_affine,
    infer_flip_pairs,
    label_spikes,
    render_rig,
    warp_box,
)
from .frame_cache import FrameStore

log = logging.getLogger(__name__)

__all__ = ["SamplerConfig", "SequenceSampler", "View", "instance_box"]


@dataclass
class SamplerConfig:
    """Crop, label-map, jitter and synthetic-motion settings of the sampler."""

    crop_size: int = 224
    stride: int = 16
    search_area_factor: float = 2.0
    sigma_cells: float = 0.7
    gmsp_upsample: int = 2
    kp_stride: int = 0  # grid of the keypoint maps/offsets; 0: the feature stride
    flip_prob: float = 0.0  # mirror whole samples left-right, swapping paired keypoints
    rotate_deg: float = 0.0  # natural samples: rotate all three views by U(-r, r) degrees
    spike_frac: float = 0.0  # >0: drop one-frame label excursions > frac x box diagonal
    rig_prob: float = 0.0  # film a sample as another rig (augment.draw_rig) this often
    rig_min_scale: float = 0.3  # the lowest rig resolution, relative to the training video
    rig_combined: bool = False  # draw degradations together (augment.draw_combined_rig)
    mem_center_jitter: float = 0.4
    mem_scale_jitter: float = 0.1
    test_center_jitter: float = 0.8
    test_scale_jitter: float = 0.25
    max_gap: int = 200
    recent_gap: int = 8
    pad_frac: float = 0.1
    min_pad_px: float = 8.0
    min_visible: int = 3
    synthetic_frames: int = 15
    synth_max_rotation_deg: float = DEFAULT_MOTION.max_rotation_deg
    synth_scale_range: tuple[float, float] = DEFAULT_MOTION.scale_range
    synth_max_translation: float = DEFAULT_MOTION.max_translation

    @property
    def feature_size(self) -> int:
        """H = W of the feature grid."""
        return self.crop_size // self.stride

    @property
    def kp_grid_stride(self) -> int:
        return self.kp_stride or self.stride

    @property
    def kp_size(self) -> int:
        """Side of the keypoint score/offset target maps."""
        return self.crop_size // self.kp_grid_stride

    @property
    def gmsp_size(self) -> int:
        """G, the side of the upsampled keypoint maps."""
        return self.feature_size * self.gmsp_upsample

    @property
    def motion(self) -> Motion:
        """The synthetic motion range (``synth_*``)."""
        lo, hi = self.synth_scale_range
        return Motion(self.synth_max_rotation_deg, (lo, hi), self.synth_max_translation)


def instance_box(inst: Instance, cfg: SamplerConfig) -> np.ndarray:
    """Target box (xyxy) of an instance: its own box, else the padded keypoint box."""
    if inst.box_xyxy is not None and np.all(np.isfinite(inst.box_xyxy)):
        return np.asarray(inst.box_xyxy, dtype=np.float64)
    return box_from_keypoints(inst.keypoints, cfg.pad_frac, cfg.min_pad_px)


@dataclass
class _Frame:
    source: str
    frame_index: int
    kps: np.ndarray  # (N, K, 2)
    boxes: np.ndarray  # (N, 4)
    tracks: tuple[str | None, ...]
    has_box: tuple[bool, ...]


@dataclass(frozen=True, eq=False)
class View:
    """One view of a sample: instance ``inst`` of ``frame``, its image moved by ``m_img``
    (3, 3); ``box`` (xyxy) and ``kps`` (all instances, (N, K, 2)) in moved-image
    coordinates."""

    frame: _Frame
    inst: int
    m_img: np.ndarray
    box: np.ndarray
    kps: np.ndarray


class SequenceSampler:
    """Draws STEP training samples (2 memory crops + 1 test crop) from labelled data.

    Args:
        data: the labels. frames: where the images come from. cfg: sampler settings.
        frame_filter: keep only frames for which this returns True (e.g. a train split).
        mode: 'natural' (video tracks), 'synthetic' (affine motion of one image) or 'auto'.
    """

    def __init__(
        self,
        data: PoseData,
        frames: FrameStore,
        cfg: SamplerConfig | None = None,
        frame_filter: Callable[[LabeledFrame], bool] | None = None,
        mode: str = "auto",
    ) -> None:
        self.data = data
        self.store = frames
        self.cfg = cfg or SamplerConfig()
        if mode == "auto":
            mode = "natural" if data.is_video and data.tracks else "synthetic"
        if mode not in ("natural", "synthetic"):
            raise ConfigError(f"unknown sampler mode {mode!r}")
        if mode == "natural" and not data.tracks:
            raise ConfigError("natural sampling needs tracked video labels")
        self.mode = mode
        k = data.num_keypoints
        self.flip_pairs = infer_flip_pairs(data.keypoint_names)
        self._flip_perm = flip_permutation(k, self.flip_pairs)
        self.spike_count = 0
        self._frames: list[_Frame] = []
        ent_f, ent_i = [], []
        for lf in data.frames:
            if frame_filter is not None and not frame_filter(lf):
                continue
            kps = (
                np.stack([np.asarray(i.keypoints, np.float64) for i in lf.instances])
                if lf.instances
                else np.zeros((0, k, 2))
            )
            boxes = (
                np.stack([instance_box(i, self.cfg) for i in lf.instances])
                if lf.instances
                else np.zeros((0, 4))
            )
            fi = len(self._frames)
            tracks = tuple(i.track for i in lf.instances)
            has_box = tuple(
                i.box_xyxy is not None and bool(np.all(np.isfinite(i.box_xyxy)))
                for i in lf.instances
            )
            self._frames.append(_Frame(lf.source, lf.frame_index, kps, boxes, tracks, has_box))
            nvis = np.all(np.isfinite(kps), axis=-1).sum(axis=-1)
            for ii, inst in enumerate(lf.instances):
                ok = nvis[ii] >= self.cfg.min_visible and np.all(np.isfinite(boxes[ii]))
                if ok and (mode == "synthetic" or inst.track is not None):
                    ent_f.append(fi)
                    ent_i.append(ii)
        if not ent_f:
            raise InputError(
                f"no instance with >= {self.cfg.min_visible} visible keypoints to sample from"
            )
        self._ent_f = np.asarray(ent_f)
        self._ent_i = np.asarray(ent_i)
        if mode == "natural":
            self._build_tracks()
            if self.cfg.spike_frac > 0:
                self._mask_spikes()
        log.info("%s sampler over %d targets in %d frames", mode, len(ent_f), len(self._frames))

    def __len__(self) -> int:
        """Number of (frame, instance) targets a test frame is drawn from."""
        return len(self._ent_f)

    def _build_tracks(self) -> None:
        """Group targets by (video, track), sorted by frame number."""
        groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
        for e, (fi, ii) in enumerate(zip(self._ent_f, self._ent_i)):
            fr = self._frames[fi]
            # a video stored as image files: its frames share a folder
            seq = os.path.dirname(fr.source) if is_image(fr.source) else fr.source
            groups.setdefault((seq, str(fr.tracks[ii])), []).append((fr.frame_index, e))
        self._group_frames: list[np.ndarray] = []
        self._group_ents: list[np.ndarray] = []
        self._ent_group = np.zeros(len(self._ent_f), dtype=np.int64)
        self._ent_pos = np.zeros(len(self._ent_f), dtype=np.int64)
        for g, members in enumerate(groups.values()):
            members.sort()
            self._group_frames.append(np.array([m[0] for m in members], dtype=np.int64))
            ents = np.array([m[1] for m in members], dtype=np.int64)
            self._group_ents.append(ents)
            self._ent_group[ents] = g
            self._ent_pos[ents] = np.arange(len(ents))

    def _mask_spikes(self) -> None:
        """Mark one-frame label excursions invisible (NaN) so no loss is taken on them."""
        for ents in self._group_ents:
            fis = self._ent_f[ents]
            iis = self._ent_i[ents]
            kps = np.stack([self._frames[f].kps[i] for f, i in zip(fis, iis)])
            box = np.stack([self._frames[f].boxes[i] for f, i in zip(fis, iis)])
            diag = np.hypot(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
            spikes = label_spikes(kps, diag, self.cfg.spike_frac)
            for t in np.nonzero(spikes.any(axis=1))[0]:
                fr = self._frames[int(fis[t])]
                fr.kps = fr.kps.copy()
                fr.kps[int(iis[t]), spikes[t]] = np.nan
            self.spike_count += int(spikes.sum())

    def _augment(self, views: list[View], rng: np.random.Generator) -> list[View]:
        """Mirror (swapping paired keypoints) and/or rotate all views of a sample alike."""
        cfg = self.cfg
        rot = cfg.rotate_deg if self.mode == "natural" else 0.0
        flip, ang = draw_flip_rotation(rng, cfg.flip_prob, rot)
        if not flip and ang == 0.0:
            return views
        m = flip_rotation_affine(xyxy_center_size(views[2].box)[0], ang, flip)
        out = []
        for v in views:
            kps2 = affine_points(m, v.kps)
            if flip:
                kps2 = kps2[:, self._flip_perm]
            if v.frame.has_box[v.inst]:
                box2 = warp_box(v.box, m, np.deg2rad(ang), 1.0)
            else:
                box2 = box_from_keypoints(kps2[v.inst], cfg.pad_frac, cfg.min_pad_px)
            out.append(View(v.frame, v.inst, m @ v.m_img, box2, kps2))
        return out

    # -- jitter and rendering
    def _jittered_crop(self, box: np.ndarray, cj: float, sj: float, rng: np.random.Generator):
        c, s = xyxy_center_size(box)
        js = s * np.exp(rng.standard_normal(2) * sj)
        off = (rng.random(2) - 0.5) * cj * np.sqrt(max(js[0] * js[1], 1e-12))
        return search_crop(c + off, js, self.cfg.search_area_factor, self.cfg.crop_size)

    def _render(
        self,
        raw: np.ndarray,
        border: tuple[float, float, float],
        m_img: np.ndarray,
        box: np.ndarray,
        cj: float,
        sj: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Crop ``raw`` moved by ``m_img`` around jittered ``box`` (moved-image coordinates).

        Returns the crop (S, S, 3), the crop-space box and the moved-image -> crop affine.
        """
        crop = self._jittered_crop(box, cj, sj, rng)
        m = np.vstack([crop.matrix, [0.0, 0.0, 1.0]]) @ m_img
        s = self.cfg.crop_size
        img = cv2.warpAffine(
            raw,
            m[:2],
            (s, s),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return img, crop.box_to_crop(box), crop.matrix

    def _box_maps(self, box_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        h = c.feature_size
        bom = box_ltrb_map(box_c, h, c.stride, c.crop_size)
        center = (box_c[:2] + box_c[2:]) / 2.0
        bgm = gaussian_map(center[None], h, c.stride, c.sigma_cells)
        return bom, bgm

    def _gmsp(self, kps_c: np.ndarray) -> np.ndarray:
        c = self.cfg
        if len(kps_c) == 0:
            return np.zeros((self.data.num_keypoints, c.gmsp_size, c.gmsp_size), np.float32)
        return keypoint_gaussian_maps(
            kps_c, c.gmsp_size, c.stride // c.gmsp_upsample, c.sigma_cells * c.gmsp_upsample
        )

    # -- choosing frames
    def _pick_near(self, g: int, p: int, gap: int, rng: np.random.Generator) -> int:
        """A position in group ``g`` within ``gap`` frames of position ``p``, not ``p`` itself."""
        fr = self._group_frames[g]
        t = fr[p]
        lo = int(np.searchsorted(fr, t - gap, side="left"))
        hi = int(np.searchsorted(fr, t + gap, side="right"))
        n = hi - lo - 1
        if n <= 0:
            return p
        r = lo + int(rng.integers(n))
        return r + 1 if r >= p else r

    def _natural_views(self, rng: np.random.Generator) -> list[View]:
        e = int(rng.integers(len(self._ent_f)))
        g, p = int(self._ent_group[e]), int(self._ent_pos[e])
        p0 = self._pick_near(g, p, self.cfg.max_gap, rng)
        p1 = self._pick_near(g, p, self.cfg.recent_gap, rng)
        if p1 == p:  # nothing recent: the nearest other frame within max_gap
            fr = self._group_frames[g]
            nb = [q for q in (p - 1, p + 1) if 0 <= q < len(fr)]
            nb = [q for q in nb if abs(fr[q] - fr[p]) <= self.cfg.max_gap]
            if nb:
                p1 = min(nb, key=lambda q: abs(fr[q] - fr[p]))
        ents = self._group_ents[g]
        views = []
        for q in (p0, p1, p):
            ee = int(ents[q])
            f, ii = self._frames[int(self._ent_f[ee])], int(self._ent_i[ee])
            views.append(View(f, ii, np.eye(3), f.boxes[ii], f.kps))
        return views

    def _synthetic_views(self, rng: np.random.Generator) -> list[View]:
        e = int(rng.integers(len(self._ent_f)))
        f = self._frames[int(self._ent_f[e])]
        ii = int(self._ent_i[e])
        box0 = f.boxes[ii]
        c, s = xyxy_center_size(box0)
        t = max(self.cfg.synthetic_frames, 3)
        mats, ang, sc = similarity_trajectory(rng, t, c, s, self.cfg.motion)
        idx = np.sort(rng.choice(t, size=3, replace=False))
        if rng.random() < 0.5:
            idx = idx[::-1]
        has_box = f.has_box[ii]
        views = []
        for j in idx:
            m = mats[j]
            kps = affine_points(m, f.kps)
            if has_box:
                box = warp_box(box0, m, ang[j], sc[j])
            else:
                box = box_from_keypoints(kps[ii], self.cfg.pad_frac, self.cfg.min_pad_px)
            views.append(View(f, ii, m, box, kps))
        return views

    # -- public
    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One sample: memory crops/boxes/maps and the test crop with its targets."""
        cfg = self.cfg
        views = self._natural_views(rng) if self.mode == "natural" else self._synthetic_views(rng)
        views = self._augment(views, rng)
        draw = draw_combined_rig if cfg.rig_combined else draw_rig
        rig = draw(rng, cfg.rig_prob, cfg.rig_min_scale)
        out_mem: dict[str, list[np.ndarray]] = {
            "crops": [],
            "box": [],
            "bom": [],
            "bgm": [],
            "kgmsp": [],
        }
        for n, v in enumerate(views):
            raw = self.store.get_raw(v.frame.source, v.frame.frame_index)
            border = self.store.mean_color(v.frame.source, v.frame.frame_index)
            is_test = n == 2
            cj = cfg.test_center_jitter if is_test else cfg.mem_center_jitter
            sj = cfg.test_scale_jitter if is_test else cfg.mem_scale_jitter
            # box and kps are in moved-image coordinates; the image is moved by m_img
            img, box_c, crop_m = self._render(raw, border, v.m_img, v.box, cj, sj, rng)
            if rig is not None:
                img = render_rig(img, rig, rng)
            kps_c = affine_points(crop_m, v.kps)
            bom, bgm = self._box_maps(box_c)
            gmsp = self._gmsp(kps_c)
            if not is_test:
                out_mem["crops"].append(img)
                out_mem["box"].append(box_c)
                out_mem["bom"].append(bom)
                out_mem["bgm"].append(bgm)
                out_mem["kgmsp"].append(gmsp)
                continue
            tk = kps_c[v.inst]
            s = cfg.crop_size
            vis = np.all(np.isfinite(tk), axis=1) & np.all((tk >= 0) & (tk < s), axis=1)
            tk = np.where(vis[:, None], tk, np.nan)
            ks = cfg.kp_grid_stride
            test = {
                "test_crop": img,
                "test_box": box_c.astype(np.float32),
                "test_bom": bom,
                "test_bgm": bgm,
                "test_kgm": keypoint_gaussian_maps(
                    tk, cfg.kp_size, ks, cfg.sigma_cells * cfg.stride / ks
                ),
                "test_kom": keypoint_offset_map(tk, cfg.kp_size, ks, s),
                "test_kps": tk.astype(np.float32),
                "test_vis": vis,
                "test_kgmsp": gmsp,
            }
        out = {
            "mem_crops": np.stack(out_mem["crops"]),
            "mem_box": np.stack(out_mem["box"]).astype(np.float32),
            "mem_bom": np.stack(out_mem["bom"]),
            "mem_bgm": np.stack(out_mem["bgm"]),
            "mem_kgmsp": np.stack(out_mem["kgmsp"]),
        }
        out.update(test)
        return out

    def sample_batch(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """``n`` samples stacked along a new axis 0."""
        samples = [self.sample(rng) for _ in range(n)]
        return {k: np.stack([s[k] for s in samples]) for k in samples[0]}

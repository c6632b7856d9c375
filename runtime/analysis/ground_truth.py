"""Ground truth as arrays aligned on frame numbers, from any labels ``read_labels`` reads.

Frame numbers of a tracks CSV are matched to labelled frames like this:

* a label on a video: the CSV frame is the video frame index;
* a label on an image: the CSV frame is the frame the run recorded for that file name
  (``image_frames``, from :mod:`steptrack.io.frame_record`), else the image's position
  (0-based) in its folder, in the natural sort order that
  :class:`steptrack.io.video.VideoReader` reads a folder in.

Ground-truth boxes are the labels' boxes where present, else the keypoint boxes of the
model's box rule (10% of the extent per side, at least 8 px).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError, ParameterError
from ..geometry import box_from_keypoints
from ..io.images import is_image
from ..model.spec import BoxRule

if TYPE_CHECKING:
    from ..labels.readers import PoseData

log = logging.getLogger(__name__)


def _image_position(source: Path, cache: dict[Path, dict[str, int]]) -> int | None:
    from ..io.video import list_images

    folder = source.parent
    if folder not in cache:
        try:
            cache[folder] = {p.name: i for i, p in enumerate(list_images(folder))}
        except OSError:
            cache[folder] = {}
    return cache[folder].get(source.name)


def ground_truth_arrays(
    pose: PoseData,
    source: str | None = None,
    box_rule: BoxRule | None = None,
    image_frames: dict[str, int] | None = None,
) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
    """Ground truth of one video or image folder as arrays.

    Args:
        pose: the labels.
        source: pick the video / image folder whose path contains this text (needed when
            the labels cover several).
        box_rule: keypoint-box rule for instances without a box.
        image_frames: image file name -> frame number of the tracked run; labelled images
            not in it are left out. None: images are numbered by their folder position.

    Returns:
        ``(frames (F,), gt_ids (G,), boxes (F, G, 4), keypoints (F, G, K, 2))``, frames
        sorted, NaN where a target is not labelled.

    Raises:
        ParameterError: ``source`` matches no sequence, or is needed and not given.
        InputError: no labels, or untracked instances with more than one animal per frame.
    """
    rule = box_rule or BoxRule()

    def seq_of(lf) -> str:
        return str(Path(lf.source).parent) if is_image(lf.source) else lf.source

    seqs: dict[str, list] = {}
    for lf in pose.frames:
        seqs.setdefault(seq_of(lf), []).append(lf)
    if source is not None:
        seqs = {k: v for k, v in seqs.items() if source in k}
        if not seqs:
            raise ParameterError(
                "source", f"no labelled video or image folder matches {{name}} {source!r}"
            )
    if not seqs:
        raise InputError("the ground truth has no labelled frames")
    if len(seqs) > 1 and image_frames is not None and source is None:
        hits = {k: sum(Path(lf.source).name in image_frames for lf in v) for k, v in seqs.items()}
        best = max(hits.values())
        if best and list(hits.values()).count(best) == 1:
            seqs = {k: v for k, v in seqs.items() if hits[k] == best}
    if len(seqs) > 1:
        names = ", ".join(sorted(Path(s).name for s in seqs)[:5])
        raise ParameterError(
            "source",
            f"the ground truth covers {len(seqs)} videos/folders ({names}...): "
            "pick one with {name}",
        )
    ((seq, lfs),) = seqs.items()
    cache: dict[Path, dict[str, int]] = {}
    by_frame: dict[int, Any] = {}
    unplaced = []
    skipped = 0
    for lf in lfs:
        if is_image(lf.source) and image_frames is not None:
            pos = image_frames.get(Path(lf.source).name)
            if pos is None:
                skipped += 1
                continue
        elif is_image(lf.source):
            pos = _image_position(Path(lf.source), cache)
            if pos is None:
                unplaced.append(lf)
                continue
        else:
            pos = int(lf.frame_index)
        if pos in by_frame:
            by_frame[pos] = type(lf)(
                lf.source, lf.frame_index, by_frame[pos].instances + lf.instances
            )
        else:
            by_frame[pos] = lf
    if skipped:
        log.warning(
            "%d labelled images of %s were not tracked (not in the run's frame record)",
            skipped,
            seq,
        )
    if not by_frame and not unplaced:
        raise InputError(f"none of the labelled images of {seq} was tracked")
    if unplaced:  # images not found on disk: fall back to their order among the labels
        from ..io.images import natural_key as _natural_key

        if by_frame:
            raise InputError(f"{len(unplaced)} labelled images of {seq} are not on disk")
        log.warning("images of %s not found: numbering labelled images in name order", seq)
        for i, lf in enumerate(sorted(unplaced, key=lambda f: _natural_key(Path(f.source).name))):
            by_frame[i] = lf
    frames = np.array(sorted(by_frame), dtype=np.int64)
    tracked = any(inst.track is not None for f in frames for inst in by_frame[int(f)].instances)
    if tracked:
        gids: list[str] = []
        for f in frames:
            for inst in by_frame[int(f)].instances:
                if inst.track is not None and inst.track not in gids:
                    gids.append(inst.track)
    else:
        most = max(len(by_frame[int(f)].instances) for f in frames)
        if most > 1:
            raise InputError(
                f"the ground truth has up to {most} untracked animals per frame: "
                "eval needs labels with track identities"
            )
        gids = ["animal"]
    K = len(pose.keypoint_names)
    boxes = np.full((len(frames), len(gids), 4), np.nan)
    kps = np.full((len(frames), len(gids), K, 2), np.nan)
    gpos = {g: i for i, g in enumerate(gids)}
    for i, f in enumerate(frames):
        for inst in by_frame[int(f)].instances:
            g = gpos.get(inst.track, 0) if tracked else 0
            if tracked and inst.track is None:
                continue
            kp = np.asarray(inst.keypoints, dtype=np.float64)[:, :2]
            if inst.box_xyxy is not None:
                box = np.asarray(inst.box_xyxy, dtype=np.float64)
            else:
                box = box_from_keypoints(kp, rule.pad_frac, rule.min_pad_px)
            if not np.all(np.isfinite(box)):
                continue
            boxes[i, g] = box
            kps[i, g] = kp
    return frames, gids, boxes, kps

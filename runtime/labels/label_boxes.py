"""Target boxes from labels, by the training box rule: what ``steptrack boxes`` prints.

A labelled instance's box is its own (COCO ``bbox``) when it has one, else its keypoint
extent padded by the bundle's box rule (10% of the extent per side, at least 8 px) -- the
boxes the network was trained on. Boxes are clipped to the image (with a warning). The
frame number is the one ``steptrack track`` gives that frame: the video frame, or the
image's position in its folder in natural order, so the output works as ``--boxes``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, ParameterError
from ..geometry import box_from_keypoints, xyxy_to_xywh
from ..io.images import is_image
from ..model.spec import BoxRule
from .readers import LabeledFrame, PoseData
from .split import names_match

log = logging.getLogger(__name__)

__all__ = ["LabelBox", "label_boxes"]


@dataclass(frozen=True)
class LabelBox:
    """One target's box (xywh, image pixels) on one frame, as a boxes-file entry."""

    target_id: str
    box_xywh: np.ndarray
    frame: int
    source: str

    def to_json(self) -> dict:
        return {
            "id": self.target_id,
            "box": [round(float(v), 2) for v in self.box_xywh],
            "frame": int(self.frame),
            "source": self.source,
        }


def _frame_size(lf: LabeledFrame) -> tuple[int, int]:
    """(width, height) of a labelled frame's image."""
    from ..io.video import VideoReader

    src = Path(lf.source)
    if is_image(lf.source):
        import cv2

        try:
            img = cv2.imdecode(np.fromfile(str(src), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except OSError:
            img = None
        if img is None:
            raise InputError(f"cannot read the labelled image {src}")
        return int(img.shape[1]), int(img.shape[0])
    with VideoReader(src, prefetch=0) as r:
        return int(r.width), int(r.height)


def _track_frame(lf: LabeledFrame) -> int:
    """The frame number ``steptrack track`` gives this labelled frame."""
    if not is_image(lf.source):
        return int(lf.frame_index)
    from ..io.video import list_images

    names = [p.name for p in list_images(Path(lf.source).parent)]
    name = Path(lf.source).name
    if name not in names:
        raise InputError(f"labelled image {lf.source} is not on disk")
    return names.index(name)


def _pick(pose: PoseData, image: str | None, frame: int | None, source: str | None) -> LabeledFrame:
    frames = [lf for lf in pose.frames if lf.instances]
    if source is not None:
        frames = [lf for lf in frames if source in lf.source]
        if not frames:
            raise ParameterError("source", f"no labelled frame's path contains {{name}} {source!r}")
    if not frames:
        raise InputError("the labels have no labelled instance")
    if image is not None:
        hits = [lf for lf in frames if names_match(image, Path(lf.source).as_posix())]
        if not hits:
            raise ParameterError("image", f"no labelled image matches {{name}} {image!r}")
        if len({lf.source for lf in hits}) > 1:
            raise ParameterError(
                "image",
                f"{{name}} {image!r} matches several images: "
                + ", ".join(sorted({lf.source for lf in hits})[:3]),
            )
        return hits[0]
    seqs = {str(Path(lf.source).parent) if is_image(lf.source) else lf.source for lf in frames}
    if len(seqs) > 1:
        raise ParameterError(
            "source",
            f"the labels cover {len(seqs)} videos/folders: pick one with {{name}} (or an image)",
        )
    if frame is None:
        return min(frames, key=_track_frame)
    hit = [lf for lf in frames if _track_frame(lf) == frame]
    if not hit:
        raise ParameterError("frame", f"no labelled frame {{name}} {frame}")
    return hit[0]


def label_boxes(
    pose: PoseData,
    *,
    image: str | None = None,
    frame: int | None = None,
    source: str | None = None,
    rule: BoxRule | None = None,
) -> list[LabelBox]:
    """The boxes of the instances on one labelled frame (default: the first one).

    Args:
        pose: the labels.
        image: a labelled image by name (``img0005.png`` or ``m4s1/img0005.png``).
        frame: a frame number as ``steptrack track`` counts them (video frame, or position
            of the image in its folder).
        source: text selecting one of several videos / folders.
        rule: the bundle's box rule (default 10%, at least 8 px).

    Raises:
        ParameterError: nothing matches ``image``/``frame``/``source``.
        InputError: unreadable image or video; no instance with a box inside the image.
    """
    rule = rule or BoxRule()
    lf = _pick(pose, image, frame, source)
    width, height = _frame_size(lf)
    tf = _track_frame(lf)
    tracked = any(i.track is not None for i in lf.instances)
    out = []
    for n, inst in enumerate(lf.instances):
        tid = inst.track if tracked and inst.track is not None else str(n)
        if inst.box_xyxy is not None and np.all(np.isfinite(inst.box_xyxy)):
            box = np.asarray(inst.box_xyxy, dtype=np.float64)
        else:
            box = box_from_keypoints(inst.keypoints, rule.pad_frac, rule.min_pad_px)
        if not np.all(np.isfinite(box)):
            log.warning("%s: instance %s has no visible keypoint: no box", lf.source, tid)
            continue
        clipped = np.array(
            [
                max(box[0], 0.0),
                max(box[1], 0.0),
                min(box[2], float(width)),
                min(box[3], float(height)),
            ]
        )
        if clipped[2] <= clipped[0] or clipped[3] <= clipped[1]:
            log.warning(
                "%s: the box of %s lies outside the %dx%d image: left out",
                lf.source,
                tid,
                width,
                height,
            )
            continue
        if not np.allclose(clipped, box):
            x, y, w, h = xyxy_to_xywh(box)
            log.warning(
                "%s: the box of %s (%.1f,%.1f,%.1f,%.1f) was clipped to the %dx%d image",
                Path(lf.source).name,
                tid,
                x,
                y,
                w,
                h,
                width,
                height,
            )
        out.append(LabelBox(tid, xyxy_to_xywh(clipped), tf, Path(lf.source).name))
    if not out:
        raise InputError(f"{lf.source}: no labelled instance with a box inside the image")
    return out

"""SLEAP ``.slp`` output via sleap-io (optional: ``pip install 'steptrack[sleap]'``).

One ``Track`` per target and one ``PredictedInstance`` per target and frame, with point
scores and the box score as instance score; NaN points stay NaN (SLEAP's "not visible").
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependencyError
from ..files.atomic import atomic_output
from ..files.isolated import isolated

log = logging.getLogger(__name__)


def _require_sleap_io():
    try:
        import sleap_io as sio
    except ImportError:
        raise MissingDependencyError("sleap-io", "sleap", "SLEAP .slp output") from None
    return sio


def check_slp_path(path: str | Path) -> None:
    """Fail early on a wrong suffix or a missing sleap-io.

    Raises:
        InputError: the path does not end in ``.slp``.
        MissingDependencyError: sleap-io is not installed.
    """
    if Path(path).suffix.lower() != ".slp":
        raise InputError(f"{path}: SLEAP output must end in .slp")
    _require_sleap_io()


def _video(sio, video_path: str | Path):
    """A sleap-io Video for a file or an image folder; no decoding needed to save."""
    vp = Path(video_path).resolve()
    if vp.is_dir():
        from .video import list_images

        filename: str | list[str] = [str(p) for p in list_images(vp)]
    else:
        filename = str(vp)
    try:
        return sio.Video.from_filename(filename, keep_open=False)
    except Exception as e:  # noqa: BLE001 - any backend failure: store the path only
        log.debug("sleap-io cannot open %s (%s); storing the path only", vp, e)
        return sio.Video(filename=filename, open_backend=False)


def _save_slp(
    tmp: Path,
    frames: np.ndarray,
    kp: np.ndarray,
    scores: np.ndarray,
    target_ids: list[str],
    keypoint_names: list[str],
    edges: list[tuple[int, int]],
    video_path: str,
    skeleton_name: str | None,
) -> None:
    """Build the labels, save them to ``tmp`` and read them back (the :func:`isolated` child:
    sleap-io's video backend, and its threads, live only there)."""
    sio = _require_sleap_io()
    names = list(keypoint_names)
    skeleton = sio.Skeleton(
        nodes=names, edges=[(names[a], names[b]) for a, b in edges], name=skeleton_name
    )
    tracks = [sio.Track(name=t) for t in target_ids]
    video = _video(sio, video_path)
    lfs = []
    for fi, frame in enumerate(frames):
        instances = []
        for ti, track in enumerate(tracks):
            pts = kp[fi, ti]
            if not np.isfinite(pts[:, :2]).any():
                continue
            s = float(scores[fi, ti])
            instances.append(
                sio.PredictedInstance.from_numpy(
                    pts[:, :2].copy(),
                    skeleton=skeleton,
                    point_scores=np.nan_to_num(pts[:, 2], nan=0.0),
                    score=s if np.isfinite(s) else 0.0,
                    track=track,
                    tracking_score=s if np.isfinite(s) else 0.0,
                )
            )
        if instances:
            lfs.append(sio.LabeledFrame(video=video, frame_idx=int(frame), instances=instances))
    labels = sio.Labels(labeled_frames=lfs, videos=[video], skeletons=[skeleton], tracks=tracks)
    labels.provenance["source"] = "steptrack"
    sio.save_slp(labels, str(tmp), verbose=False)
    back = sio.load_slp(str(tmp))
    if len(back.labeled_frames) != len(lfs):
        raise OSError(
            f"the written file reads back {len(back.labeled_frames)} of {len(lfs)} frames"
        )


def write_slp(
    path: str | Path,
    frames: np.ndarray,
    keypoints: np.ndarray,
    instance_scores: np.ndarray,
    target_ids: Sequence[str],
    keypoint_names: Sequence[str],
    edges: Sequence[tuple[int, int]],
    video_path: str | Path,
    skeleton_name: str | None = None,
    reserved: Collection[Path] = (),
) -> Path:
    """Write predictions as a SLEAP labels file.

    Args:
        path: output ``.slp`` file.
        frames: (F,) frame indices.
        keypoints: (F, T, K, 3) x, y, score; NaN x, y where missing.
        instance_scores: (F, T) instance scores (the box score).
        target_ids: T track names.
        keypoint_names: K node names.
        edges: skeleton edges as keypoint index pairs.
        video_path: the tracked video (or image folder).
        skeleton_name: name stored with the skeleton.
        reserved: the run's inputs and other outputs (never used as the temp name).

    Returns:
        The written path. Instances whose points are all NaN (e.g. frames that failed to
        decode) are left out. The file is written and read back in a child process under a
        temporary name (HDF5 can crash the process on a full disk) and renamed only when
        it is complete.

    Raises:
        OutputError: the file could not be written completely.
    """
    p = Path(path)
    check_slp_path(p)
    kp = np.asarray(keypoints, dtype=np.float64)
    scores = np.asarray(instance_scores, dtype=np.float64)
    with atomic_output(p, reserved) as tmp:  # built, saved and read back in the child
        isolated(_save_slp, p, (tmp, np.asarray(frames), kp, scores, [str(t) for t in target_ids],
                               list(keypoint_names), [tuple(e) for e in edges], str(video_path),
                               skeleton_name))  # fmt: skip
    log.debug("wrote SLEAP predictions to %s", p)
    return p

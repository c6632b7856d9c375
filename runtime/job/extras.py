"""The files a tracking job writes once the tracks CSV is complete, not streamed.

The frame record (:mod:`steptrack.io.frame_record`, image folders only) is written just
before the CSV is renamed into place, so a finished CSV never lacks it; the DeepLabCut and
SLEAP files are made from the finished CSV, so ``--resume`` needs no state for them.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

from ..errors import OutputError
from ..io.video import VideoReader
from ..model.bundle import Bundle
from .checks import Outputs


def write_sources(out: Outputs, reader: VideoReader) -> Path | None:
    """Write the frame record of an image-folder run (which file each frame is); its path.

    Raises:
        OutputError: the record cannot be written.
    """
    if out.frames is None:
        return None
    from ..io.frame_record import write_frame_record

    return write_frame_record(out.tracks, reader.path, reader.files)


def write_extras(
    out: Outputs, bundle: Bundle, video: Path, reserved: Collection[Path] = ()
) -> list[Path]:
    """DLC / SLEAP files, made from the finished tracks CSV (so --resume needs no state).

    Raises:
        OutputError: one could not be written; the CSV is complete and the run record
            stays, so ``--resume`` writes the rest.
    """
    from ..io.tracks_read import read_tracks

    t = read_tracks(out.tracks)
    done: list[Path] = []
    try:
        if out.dlc is not None:
            from ..io.dlc import scorer_name, write_dlc

            write_dlc(
                out.dlc, t.frames, t.keypoints, t.target_ids, t.keypoint_names,
                scorer_name(bundle.name), reserved=reserved,
            )  # fmt: skip
            done.append(out.dlc)
        if out.slp is not None:
            from ..io.slp import write_slp

            write_slp(
                out.slp, t.frames, t.keypoints, t.box_score, t.target_ids, t.keypoint_names,
                bundle.spec.skeleton, video, skeleton_name=bundle.name, reserved=reserved,
            )  # fmt: skip
            done.append(out.slp)
    except OutputError as e:
        raise OutputError(
            f"{e}; {out.tracks} is complete: rerun with --resume to write the rest"
        ) from None
    return done

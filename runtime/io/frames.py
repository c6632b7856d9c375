"""Chosen frames of a video or image folder, numbered as tracking numbers them.

:func:`read_frames` is how auto-initialisation, the background model and blob-scale
measurement read frames: through :class:`~steptrack.io.video.VideoReader`, so frame ``F``
is the frame ``steptrack track --start-frame F`` starts on (a video's frames are numbered
by timestamp; OpenCV's own seek counts decoded frames and lands elsewhere after frames the
demuxer dropped).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..errors import InputError
from .video import VideoReader

#: Read forward from one wanted frame to the next when they are at most this far apart;
#: farther, seek again (decoding forward then costs more than a seek).
READ_ON = 150


def read_frames(path: str | Path, indices: Iterable[int]) -> dict[int, np.ndarray]:
    """The frames ``indices`` of ``path`` (BGR) by frame number; frames that are missing
    from the stream, fail to decode or lie past the end are left out.

    Raises:
        InputError: the path cannot be opened as a video or image folder.
    """
    wanted = sorted({int(i) for i in indices if int(i) >= 0})
    out: dict[int, np.ndarray] = {}
    k = 0
    while k < len(wanted):
        run = [wanted[k]]
        while k + len(run) < len(wanted) and wanted[k + len(run)] - run[-1] <= READ_ON:
            run.append(wanted[k + len(run)])
        k += len(run)
        try:
            reader = VideoReader(path, start_frame=run[0], max_frames=run[-1] - run[0] + 1,
                                 prefetch=0)  # fmt: skip
        except InputError:
            VideoReader(path, prefetch=0).close()  # raises when the path is not readable
            k -= len(run) - 1  # its first frame is past the end or missing: the rest
            continue
        with reader:
            keep = set(run)
            for index, frame in reader:
                if index in keep and frame is not None:
                    out[index] = frame
    return out

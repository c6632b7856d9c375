"""``steptrack grab SOURCE frame.png``: one frame of a live source, to see it or draw boxes on.

The source is opened as ``steptrack live`` opens it (:func:`steptrack.live.sources.open_capture`:
a camera index or device, a stream URL, a video file), ``skip`` frames are read and
dropped (a camera's first frames are often dark while its exposure settles), and the next
one is written as a PNG, atomically. The PNG carries ``Software`` (``steptrack grab``) and
``Source`` (credentials redacted) text chunks: an existing PNG is replaced only with
``--overwrite`` and only when it carries them (:data:`GRAB_PNG`), as steptrack treats every
output it did not make.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files.atomic import atomic_output
from ..files.outputs import OutputKind, claim_output
from ..io.cvlog import quiet_opencv
from ..io.redact import redact
from ..release import __version__
from .sources import Opener, open_capture, source_kind

SOFTWARE = b"steptrack grab"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_with_text(png: bytes, text: dict[str, str]) -> bytes:
    """``png`` with ``tEXt`` chunks right after its header chunk (Latin-1 text)."""
    end = 8 + 8 + struct.unpack(">I", png[8:12])[0] + 4  # magic, IHDR (length, type, crc)
    chunks = b"".join(
        _chunk(b"tEXt", k.encode("latin-1") + b"\0" + v.encode("latin-1", "replace"))
        for k, v in text.items()
    )
    return png[:end] + chunks + png[end:]


def _grab_proof(path: Path) -> bool:
    """A PNG whose first text chunk says steptrack grab wrote it."""
    try:
        with open(path, "rb") as f:
            head = f.read(33 + 8 + len(b"Software\0") + len(SOFTWARE))
    except OSError:
        return False
    return head.startswith(PNG_MAGIC) and head[37:].startswith(b"tEXtSoftware\0" + SOFTWARE)


GRAB_PNG = OutputKind("grabbed frame (a PNG from steptrack grab)", False, _grab_proof)


def grab_frame(
    source: str, skip: int = 0, timeout_s: float = 5.0, opener: Opener = open_capture
) -> np.ndarray:
    """Frame ``skip`` (0: the first one read) of ``source``.

    Raises:
        InputError: the source does not open, or gives no frame.
    """

    kind = source_kind(source)
    with quiet_opencv():  # OpenCV's own lines off: ours say what failed
        cap = opener(source, timeout_s)
    if cap is None:
        raise InputError(f"{redact(source)}: cannot open this {kind}")
    try:
        for i in range(skip + 1):
            ok, frame = cap.read()
            if not ok or frame is None:
                if i == 0:
                    raise InputError(f"{redact(source)}: the {kind} opened but gave no frame")
                raise InputError(f"{redact(source)}: the {kind} gave {i} frame(s), fewer "
                                 f"than --skip {skip} + 1")  # fmt: skip
    finally:
        cap.release()
    return np.asarray(frame)


def write_png(path: str | Path, frame: np.ndarray, source: str, overwrite: bool = False) -> Path:
    """Write ``frame`` (BGR) to ``path`` as a PNG marked as steptrack's, atomically.

    Raises:
        OutputError: ``path`` exists (without ``overwrite``, or not steptrack's grab).
    """
    import cv2

    p = Path(path)
    claim_output(p, GRAB_PNG, overwrite, "output PNG")
    ok, buf = cv2.imencode(".png", frame)
    if not ok:  # pragma: no cover - a frame OpenCV read cannot be encoded
        raise InputError(f"{redact(source)}: the frame could not be encoded as PNG")
    text = {"Software": f"{SOFTWARE.decode()} {__version__}", "Source": redact(source)}
    with atomic_output(p) as tmp:
        tmp.write_bytes(png_with_text(buf.tobytes(), text))
    return p

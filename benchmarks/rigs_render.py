"""The fly validation frames as other rigs would film them: smaller, blurred, compressed.

A :class:`Rendering` is a recipe applied to each source frame in a fixed order: area
downscale (``cv2.INTER_AREA``), Gaussian blur (sigma in output pixels), a contrast change
about the frame's mean, Gaussian noise (seeded by the frame index), then lossy encoding:
JPEG at a quality, or the whole clip through H.264 (ffmpeg from ``imageio-ffmpeg``, libx264
at a constant rate factor). The encoded files are what such a rig would record, so they are
the cache: ``<cache>/<name>_<first>-<stop>/`` holds ``recipe.json`` and the frames as JPEG (JPEG renderings),
one ``clip.mp4`` (H.264) or lossless PNG (the rest). A cache whose recipe or source differs
is rendered again; the clean rendering is read from the source video itself.

Labels follow the frames: a point x in source pixels is ``(x + 0.5) * s - 0.5`` in a
rendering of scale ``s`` (pixel centres of an area resize), boxes likewise
(:func:`steptrack.tracking.rescale.rescale_points` / ``rescale_box``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from _common import ROOT

DEFAULT_CACHE = ROOT / ".cache" / "rigs"
FPS = 25  # the source recording's rate (H.264 rate control depends on it)


@dataclass(frozen=True)
class Rendering:
    """One rig: what is done to every source frame (module doc), in that order."""

    name: str
    scale: float = 1.0
    blur: float = 0.0  # Gaussian sigma, output pixels (0: none)
    contrast: float = 1.0  # gain about the frame mean (1: unchanged)
    noise: float = 0.0  # Gaussian noise sigma, grey levels (0: none)
    jpeg: int | None = None  # JPEG quality
    h264_crf: int | None = None  # libx264 constant rate factor (higher = worse)

    def __post_init__(self) -> None:
        if not 0 < self.scale <= 1:
            raise ValueError(f"{self.name}: scale must be in (0, 1], got {self.scale}")
        if self.jpeg is not None and self.h264_crf is not None:
            raise ValueError(f"{self.name}: JPEG or H.264, not both")

    @property
    def clean(self) -> bool:
        """Nothing is done: the source frames themselves."""
        return self == Rendering(self.name)

    def size(self, width: int, height: int) -> tuple[int, int]:
        """Output (width, height) for a source of ``width`` x ``height`` (even, for H.264)."""
        return (
            max(2, 2 * round(width * self.scale / 2)),
            max(2, 2 * round(height * self.scale / 2)),
        )

    def describe(self) -> str:
        """A short human description, e.g. ``0.375x, blur 1.0, JPEG 25``."""
        parts = [] if self.scale == 1 else [f"{self.scale:g}x"]
        parts += [f"blur {self.blur:g}"] if self.blur else []
        parts += [f"contrast {self.contrast:g}"] if self.contrast != 1 else []
        parts += [f"noise {self.noise:g}"] if self.noise else []
        parts += [f"JPEG {self.jpeg}"] if self.jpeg is not None else []
        parts += [f"H.264 crf {self.h264_crf}"] if self.h264_crf is not None else []
        return ", ".join(parts) or "source frames"


#: The default table: each change alone at full size, the two scales, and combinations
#: (the issue's acceptance renderings are ``x0.5_jpeg50``, ``x0.375`` and ``x0.375_blur_jpeg25``).
RENDERINGS: tuple[Rendering, ...] = (
    Rendering("clean"),
    Rendering("blur", blur=1.5),
    Rendering("contrast", contrast=0.5),
    Rendering("noise", noise=8.0),
    Rendering("jpeg50", jpeg=50),
    Rendering("jpeg25", jpeg=25),
    Rendering("h264", h264_crf=35),
    Rendering("x0.5", scale=0.5),
    Rendering("x0.5_jpeg50", scale=0.5, jpeg=50),
    Rendering("x0.375", scale=0.375),
    Rendering("x0.375_blur_jpeg25", scale=0.375, blur=1.0, jpeg=25),
    Rendering("x0.375_all", scale=0.375, blur=1.0, contrast=0.6, noise=6.0, h264_crf=32),
)


def by_name(names: list[str]) -> list[Rendering]:
    """The renderings called ``names`` (ValueError naming an unknown one)."""
    known = {r.name: r for r in RENDERINGS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown rendering {unknown[0]!r} (have {', '.join(known)})")
    return [known[n] for n in names]


def degrade(frame: np.ndarray, r: Rendering, index: int) -> np.ndarray:
    """Everything but the encoding, on one BGR uint8 frame (``index`` seeds the noise)."""
    h, w = frame.shape[:2]
    img = frame
    if r.scale != 1:
        img = cv2.resize(img, r.size(w, h), interpolation=cv2.INTER_AREA)
    out = img.astype(np.float32)
    if r.blur:
        out = cv2.GaussianBlur(out, (0, 0), r.blur)
    if r.contrast != 1:
        out = out.mean() + r.contrast * (out - out.mean())
    if r.noise:
        rng = np.random.default_rng(index)
        grey = rng.normal(0.0, r.noise, out.shape[:2]).astype(np.float32)
        out = out + grey[..., None]  # one value per pixel: the source is grey
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _recipe(r: Rendering, video: Path, frames: range) -> dict:
    st = video.stat()
    return {
        "rendering": asdict(r),
        "video": str(video),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "frames": [frames.start, frames.stop],
    }


def source_frames(video: Path, frames: range) -> Iterator[np.ndarray]:
    """A video's ``frames`` (a contiguous range), read in one pass."""
    cap = cv2.VideoCapture(str(video))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, frames.start)
        for f in frames:
            ok, img = cap.read()
            if not ok:
                raise RuntimeError(f"{video}: cannot read frame {f}")
            yield img
    finally:
        cap.release()


def _encode_h264(frames: Iterator[np.ndarray], size: tuple[int, int], crf: int, path: Path) -> None:
    import imageio_ffmpeg

    w, h = size
    cmd = [
        imageio_ffmpeg.get_ffmpeg_exe(),
        "-loglevel",
        "error",
        "-y",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "bgr24",
        "-s",
        f"{w}x{h}",
        "-r",
        str(FPS),
        "-i",
        "-",
        "-c:v",
        "libx264",
        "-preset",
        "medium",
        "-crf",
        str(crf),
        "-pix_fmt",
        "yuv420p",
        str(path),
    ]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        assert proc.stdin is not None and proc.stderr is not None
        for f in frames:
            proc.stdin.write(f.tobytes())
        proc.stdin.close()
        err = proc.stderr.read()
        code = proc.wait(timeout=600)
    if code != 0:
        raise RuntimeError(f"ffmpeg failed: {err.decode(errors='replace')[-300:]}")


def render(r: Rendering, video: Path, frames: range, cache: Path = DEFAULT_CACHE) -> Path:
    """Render ``frames`` of ``video`` as ``r`` into ``cache/<name>`` (kept if up to date)."""
    folder = cache / f"{r.name}_{frames.start}-{frames.stop}"
    recipe = _recipe(r, video, frames)
    rec = folder / "recipe.json"
    if rec.is_file() and json.loads(rec.read_text()) == recipe:
        return folder
    tmp = cache / f".{folder.name}.{os.getpid()}.partial"  # one per process: runs may overlap
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    done = (degrade(img, r, f) for f, img in zip(frames, source_frames(video, frames)))
    if r.h264_crf is not None:
        cap = cv2.VideoCapture(str(video))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        cap.release()
        _encode_h264(done, r.size(w, h), r.h264_crf, tmp / "clip.mp4")
    else:
        ext, params = (
            (".jpg", [cv2.IMWRITE_JPEG_QUALITY, r.jpeg])
            if r.jpeg is not None
            else (".png", [cv2.IMWRITE_PNG_COMPRESSION, 1])
        )
        for f, img in zip(frames, done):
            if not cv2.imwrite(str(tmp / f"{f:06d}{ext}"), img, params):
                raise RuntimeError(f"cannot write {tmp / f'{f:06d}{ext}'}")
    (tmp / "recipe.json").write_text(json.dumps(recipe, indent=2) + "\n")
    if rec.is_file():
        shutil.rmtree(folder)  # a cache folder this script made (its recipe), out of date
    try:
        tmp.rename(folder)
    except OSError:  # another run finished the same rendering meanwhile: keep its copy
        shutil.rmtree(tmp)
    return folder


def frames_of(
    r: Rendering, video: Path, frames: range, cache: Path = DEFAULT_CACHE
) -> Iterator[np.ndarray]:
    """The rendered frames in order (rendered into the cache first when needed)."""
    if r.clean:
        yield from source_frames(video, frames)
        return
    folder = render(r, video, frames, cache)
    clip = folder / "clip.mp4"
    if clip.is_file():
        yield from source_frames(clip, range(len(frames)))
        return
    for f in frames:
        path = next(folder.glob(f"{f:06d}.*"))
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise RuntimeError(f"cannot read {path}")
        yield img

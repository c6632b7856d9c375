"""Stress clips for re-acquisition, made from the shared two-fly recording and its labels.

A clip is a recipe over the source video, so the tracker sees the source pixels exactly (no
re-encoding): which source frames, in order; which fly is painted out on which of them; and
which window of the frame is kept. Recipes and the fly-free background are written to a
cache folder (never to the repository); frames are rendered from the video on demand.

Events, each chosen by a fixed rule over the pseudo-labels (frames are never hand-picked):

- ``jump``: ``gap`` frames (20-60) are cut where one fly's thorax moves >= 120 px while the
  other moves < 30 px and the flies are > 200 px apart, so the fly jumps out of its
  search region from one frame to the next.
- ``occlusion``: one fly is painted with the background for 30 frames while the other stays
  at least 100 px away (thorax to thorax), and walks >= 100 px while hidden (it comes back
  outside the search region it vanished from); the background is learned with every fly
  masked out (label hulls, dilated), so nothing of the painted fly is left.
- ``exit``: the frame is cropped on one side so that one fly walks out of view for
  30-150 frames and comes back while the other stays in view throughout.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from _common import FLY_SLP, FLY_VIDEO, ROOT, true_runs

DEFAULT_WORK = ROOT / ".cache" / "stress"
PRE, POST = 40, 60  # frames tracked before an event and after it
MASK_PAD = 12  # px the keypoint hull of a fly is dilated by (legs, wing edges)


@dataclass
class Clip:
    """One stress event as a recipe over the source video (see module doc)."""

    name: str
    kind: str  # jump | occlusion | exit
    fly: int  # the label track the event happens to (0 or 1)
    frames: list[int]  # source frame of each clip frame
    event: int  # clip frame the fly is back (first after the cut / paint / exit)
    hidden: list[int] = field(default_factory=list)  # clip frames the fly is out of view
    crop: list[int] | None = None  # x0, y0, x1, y1 kept of the source frame (exit)

    def boxes(self, kp: np.ndarray, pad_frac: float = 0.1, min_pad: float = 8.0) -> np.ndarray:
        """(F, 2, 4) label boxes (xyxy, clip pixels) of both flies on the clip's frames."""
        k = kp[self.frames]
        lo, hi = np.nanmin(k, axis=2), np.nanmax(k, axis=2)
        pad = np.maximum(pad_frac * (hi - lo), min_pad)
        b = np.concatenate([lo - pad, hi + pad], axis=-1)
        if self.crop is not None:
            b -= np.array(self.crop[:2] * 2, dtype=np.float64)
        return b


def load_keypoints(slp: Path = FLY_SLP) -> np.ndarray:
    """(F, 2, K, 2) label keypoints of the two flies, tracks in sorted order."""
    from steptrack.labels.readers import read_labels

    data = read_labels(slp)
    tracks = sorted({i.track for lf in data.frames for i in lf.instances if i.track})
    n = max(lf.frame_index for lf in data.frames) + 1
    kp = np.full((n, len(tracks), len(data.keypoint_names), 2), np.nan)
    for lf in data.frames:
        for inst in lf.instances:
            kp[lf.frame_index, tracks.index(inst.track)] = inst.keypoints
    return kp


def fly_mask(kp_fly: np.ndarray, shape: tuple[int, int], pad: int = MASK_PAD) -> np.ndarray:
    """uint8 mask of one fly: the convex hull of its keypoints, dilated by ``pad`` px."""
    m = np.zeros(shape, np.uint8)
    pts = kp_fly[np.all(np.isfinite(kp_fly), axis=1)]
    if len(pts) >= 3:
        cv2.fillConvexPoly(m, cv2.convexHull(pts.astype(np.int32)), 1)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
    return cv2.dilate(m, k)


def read_frames(video: Path, frames: list[int]) -> dict[int, np.ndarray]:
    """Source frames by index (sequential reads between seeks)."""
    cap = cv2.VideoCapture(str(video))
    out: dict[int, np.ndarray] = {}
    pos = -1
    try:
        for f in sorted(set(frames)):
            if f != pos:
                cap.set(cv2.CAP_PROP_POS_FRAMES, f)
            ok, img = cap.read()
            if not ok:
                raise RuntimeError(f"{video}: cannot read frame {f}")
            out[f], pos = img, f + 1
    finally:
        cap.release()
    return out


def learn_background(video: Path, kp: np.ndarray, every: int = 25) -> tuple[np.ndarray, float]:
    """Per-pixel median of frames sampled every ``every``, flies masked out.

    Returns the BGR background and the fraction of pixels never seen fly-free (filled with
    the median of all samples there; 0 on this recording).
    """
    idx = list(range(0, len(kp), every))
    imgs = read_frames(video, idx)
    stack = np.stack([imgs[f] for f in idx]).astype(np.float32)
    shape = stack.shape[1:3]
    for s, f in enumerate(idx):
        for fly in range(kp.shape[1]):
            stack[s][fly_mask(kp[f, fly], shape) > 0] = np.nan
    seen = np.isfinite(stack[..., 0]).any(axis=0)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            bg = np.nanmedian(stack, axis=0)
    full = np.median(np.stack([imgs[f] for f in idx]), axis=0)
    bg = np.where(seen[..., None], bg, full)
    return np.clip(np.round(bg), 0, 255).astype(np.uint8), float(1.0 - seen.mean())


# ------------------------------------------------------------------ event rules


def _thorax(kp: np.ndarray) -> np.ndarray:
    return kp[:, :, 1]  # the flies skeleton: head, thorax, ...


def jump_events(kp: np.ndarray, per_fly: int = 3, spacing: int = 200) -> list[Clip]:
    """Cuts where one fly moves >= 120 px over 20-60 frames (module doc), per fly in order."""
    th = _thorax(kp)
    dist = np.linalg.norm(th[:, 0] - th[:, 1], axis=1)
    clips = []
    for fly in range(th.shape[1]):
        last = -(10**9)
        for s in range(PRE, len(kp) - 60 - POST, 10):
            if s - last < spacing or sum(c.fly == fly for c in clips) >= per_fly:
                continue
            for gap in (20, 30, 40, 60):
                e = s + gap
                moved = np.linalg.norm(th[e, fly] - th[s, fly])
                other = np.linalg.norm(th[e, 1 - fly] - th[s, 1 - fly])
                if moved >= 120 and other < 30 and dist[s] > 200 and dist[e] > 200:
                    frames = list(range(s - PRE, s + 1)) + list(range(e + 1, e + 1 + POST))
                    clips.append(Clip(f"jump_f{fly}_{s}", "jump", fly, frames, PRE + 1))
                    last = s
                    break
    return clips


def occlusion_events(
    kp: np.ndarray, per_fly: int = 3, hide: int = 30, move: float = 100.0, spacing: int = 200
) -> list[Clip]:
    """30 painted frames of one fly, which walks >= ``move`` px meanwhile, while the other
    stays >= 100 px away (module doc)."""
    th = _thorax(kp)
    dist = np.linalg.norm(th[:, 0] - th[:, 1], axis=1)
    clips = []
    for fly in range(th.shape[1]):
        last = -(10**9)
        for s in range(PRE, len(kp) - hide - POST, 10):
            if s - last < spacing or sum(c.fly == fly for c in clips) >= per_fly:
                continue
            # the other fly stays away while hidden and around the reveal
            walked = np.linalg.norm(th[s + hide, fly] - th[s, fly])
            if dist[s - 5 : s + hide + 10].min() >= 100 and walked >= move:
                frames = list(range(s - PRE, s + hide + POST))
                clips.append(
                    Clip(
                        f"occlusion_f{fly}_{s}",
                        "occlusion",
                        fly,
                        frames,
                        PRE + hide,
                        list(range(PRE, PRE + hide)),
                    )
                )
                last = s
    return clips


def exit_events(kp: np.ndarray, size: tuple[int, int], per_fly: int = 2) -> list[Clip]:
    """A crop of one side that one fly leaves for 30-150 frames and re-enters (module doc)."""
    w, h = size
    b = Clip("", "", 0, list(range(len(kp))), 0).boxes(kp)  # (F, 2, 4) source pixels
    clips: list[Clip] = []
    for side in ("left", "right", "top", "bottom"):
        ax = 0 if side in ("left", "right") else 1
        for cut in range(150, (w if ax == 0 else h) - 150, 10):
            if side in ("left", "top"):
                inside, out = b[:, :, ax] >= cut, b[:, :, ax + 2] < cut
            else:
                inside, out = b[:, :, ax + 2] < cut, b[:, :, ax] >= cut
            for fly in range(2):
                if sum(c.fly == fly for c in clips) >= per_fly:
                    continue
                runs = true_runs(out[:, fly])
                for s, e in runs:
                    if not 30 <= e - s <= 150:
                        continue
                    pre = s
                    while pre > 0 and not inside[pre - 1, fly]:
                        pre -= 1
                    post = e
                    while post < len(kp) and not inside[post, fly]:
                        post += 1
                    a, z = pre - PRE, post + POST
                    if a < 0 or z > len(kp) or not inside[a:pre, fly].all():
                        continue
                    if not inside[post:z, fly].all() or not inside[a:z, 1 - fly].all():
                        continue
                    if any(c.fly == fly and abs(c.frames[0] - a) < 300 for c in clips):
                        continue
                    crop = {
                        "left": [cut, 0, w, h],
                        "right": [0, 0, cut, h],
                        "top": [0, cut, w, h],
                        "bottom": [0, 0, w, cut],
                    }[side]
                    clips.append(
                        Clip(
                            f"exit_f{fly}_{s}_{side}",
                            "exit",
                            fly,
                            list(range(a, z)),
                            post - a,
                            list(range(s - a, e - a)),
                            crop,
                        )
                    )
                    break
    return clips


# ------------------------------------------------------------------ build and render


def build(
    work: Path = DEFAULT_WORK,
    video: Path = FLY_VIDEO,
    slp: Path = FLY_SLP,
    kinds: tuple[str, ...] = ("jump", "occlusion", "exit"),
) -> list[Clip]:
    """Write ``work``/clips.json and background.png (reused when present); the clips."""
    work.mkdir(parents=True, exist_ok=True)
    kp = load_keypoints(slp)
    bg_path = work / "background.png"
    if not bg_path.exists():
        bg, unseen = learn_background(video, kp)
        cv2.imwrite(str(bg_path), bg)
        (work / "background.json").write_text(json.dumps({"never_fly_free": unseen}))
    cap = cv2.VideoCapture(str(video))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    clips: list[Clip] = []
    if "jump" in kinds:
        clips += jump_events(kp)
    if "occlusion" in kinds:
        clips += occlusion_events(kp)
    if "exit" in kinds:
        clips += exit_events(kp, size)
    (work / "clips.json").write_text(json.dumps([asdict(c) for c in clips], indent=1))
    return clips


def render(
    clip: Clip, kp: np.ndarray, background: np.ndarray, video: Path = FLY_VIDEO
) -> list[np.ndarray]:
    """The clip's frames: source frames, the fly painted out where hidden, cropped."""
    src = read_frames(video, clip.frames)
    hidden = set(clip.hidden) if clip.kind == "occlusion" else set()
    out = []
    for k, f in enumerate(clip.frames):
        img = src[f].copy()
        if k in hidden:
            m = fly_mask(kp[f, clip.fly], img.shape[:2])
            m[fly_mask(kp[f, 1 - clip.fly], img.shape[:2], 2) > 0] = 0  # never the other fly
            img[m > 0] = background[m > 0]
        if clip.crop is not None:
            x0, y0, x1, y1 = clip.crop
            img = np.ascontiguousarray(img[y0:y1, x0:x1])
        out.append(img)
    return out

"""A scripted Runner: the frame graph answers with maps a test describes, no network.

Each frame-graph call takes the next queued list of :class:`Look` (one per crop in the
batch; a missing entry is the default confident look). A look puts the box peak at a feature
cell with a box of a given size around it and every keypoint peak at a cell, so the decoded
box and keypoints land where the test wants them in crop space. Features and cache rows are
tagged with call counters, so a test can tell which frame a memory slot came from.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from steptrack.model.spec import CropGeometry, ModelSpec

K = 4
GEOMETRY = CropGeometry(crop_size=80, stride=16, search_area_factor=2.0, sigma_cells=0.7)
SPEC = ModelSpec(
    name="scripted",
    keypoints=tuple(f"kp{i}" for i in range(K)),
    geometry=GEOMETRY,
    tau=0.6,
    min_update_interval=1,
    num_memory=2,
)
CENTER_CELL = (2, 2)  # (ix, iy): the 5x5 grid's centre cell, at the crop centre (40, 40)


@dataclass(frozen=True)
class Look:
    """What the network "sees" in one crop.

    Attributes:
        box_score: the box map's peak value.
        kp_scores: the keypoint maps' peak values (one for all, or one per keypoint).
        cell: (ix, iy) of the box peak on the box grid.
        half: box half-width and half-height in crop pixels, around the peak cell's centre.
        kp_cell: (ix, iy) of every keypoint peak on the keypoint grid (default: ``cell``
            scaled to that grid).
        second: optional (ix, iy, value): a second, lower box and keypoint peak.
    """

    box_score: float = 0.9
    kp_scores: float | Sequence[float] = 0.9
    cell: tuple[int, int] = CENTER_CELL
    half: tuple[float, float] = (20.0, 20.0)
    kp_cell: tuple[int, int] | None = None
    second: tuple[int, int, float] | None = None


CONFIDENT = Look()
UNSURE_BOX = Look(box_score=0.5)  # box score <= tau: no update, not lost
UNSURE_KPS = Look(kp_scores=(0.9, 0.3, 0.3, 0.3))  # 1/4 keypoints > tau: no update
LOST = Look(box_score=0.1, kp_scores=0.1)  # below the lost threshold 0.25


@dataclass
class ScriptedRunner:
    """Implements the Tracker's Runner protocol from queued looks (see module docstring)."""

    spec: ModelSpec = SPEC
    kp_grid: int | None = None  # side of the keypoint maps (default: the box grid)
    channels: int = 3
    queue: list[list[Look]] = field(default_factory=list)
    frame_calls: int = 0
    memory_inputs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    frame_caches: list[dict[str, np.ndarray]] = field(default_factory=list)

    def show(self, *looks: Look) -> None:
        """Queue the looks of the next frame-graph call (one per target)."""
        self.queue.append(list(looks))

    def memory(self, mem_feat, mem_bom, mem_bgm) -> dict[str, np.ndarray]:
        self.memory_inputs.append((mem_feat.copy(), mem_bom.copy(), mem_bgm.copy()))
        tag = float(len(self.memory_inputs))
        # Row r of this call: (call number, the tag of every memory slot's features).
        slots = mem_feat[:, :, 0, 0, 0]
        return {
            "weights": np.concatenate(
                [np.full((len(mem_feat), 1), tag, np.float32), slots.astype(np.float32)], axis=1
            )
        }

    def zero_cache(self, n: int) -> dict[str, np.ndarray]:
        return {"weights": np.zeros((n, 1 + self.spec.num_memory), np.float32)}

    def frame(self, crops: np.ndarray, cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.frame_calls += 1
        self.frame_caches.append({k: v.copy() for k, v in cache.items()})
        looks = self.queue.pop(0) if self.queue else []
        n = len(crops)
        rows = [self._maps(looks[j] if j < len(looks) else CONFIDENT) for j in range(n)]
        out = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
        # Features tagged with the frame-call number (and the row, in tenths).
        out["feat"] = (self.frame_calls + 0.1 * np.arange(n, dtype=np.float32))[
            :, None, None, None
        ] * np.ones((1, self.channels, *out["bgm"].shape[1:]), np.float32)
        return out

    def _maps(self, look: Look) -> dict[str, np.ndarray]:
        g = self.spec.geometry
        h = g.feature_size
        h2 = self.kp_grid or g.kp_feature_size
        bgm = np.zeros((h, h), np.float32)
        bgm[look.cell[1], look.cell[0]] = look.box_score
        ltrb = np.empty((4, h, h), np.float32)
        for c, v in enumerate((*look.half, *look.half)):
            ltrb[c] = v / g.crop_size
        f = h2 // h
        kc = look.kp_cell or (look.cell[0] * f + f // 2, look.cell[1] * f + f // 2)
        kgm = np.zeros((K, h2, h2), np.float32)
        kgm[:, kc[1], kc[0]] = look.kp_scores
        if look.second is not None:
            sx, sy, v = look.second
            bgm[sy, sx] = v
            kgm[:, sy * f + f // 2, sx * f + f // 2] = v
        return {"bgm": bgm, "ltrb": ltrb, "kgm": kgm, "kom": np.zeros((2 * K, h2, h2), np.float32)}

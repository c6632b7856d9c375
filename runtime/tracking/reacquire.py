"""Re-acquisition of lost targets (docs/architecture.md §3, step 2) as pure functions.

While a target is lost, every frame adds search crops to the frame graph's one batched call,
each scored by the lost target's own cached model (its cache row, repeated). In order:

1. checks: where a lost target has a candidate, scored by it and by every other lost
   target, so that when several compete for one animal the assignment can compare their
   own scores on it;
2. proposals (static camera): foreground blobs of the background model that no target holds,
   nearest first (:class:`steptrack.autoinit.proposals.BlobProposer`);
3. the sweep: crops at the target's last confident scale tiled over the whole frame
   (``cfg.search_stride`` crop sides apart) and visited nearest-first from its last
   confident position, so the search widens frame by frame to the whole frame, then starts
   over (:func:`sweep_centers`).

All lost targets share one budget of ``cfg.search_budget`` crops per frame, so the cost of
a lost frame is bounded and a sweep is spread over frames (:func:`sweep_frames`). A frame
with nobody lost plans nothing.

Every search crop is decoded with every holder's box masked (:func:`steptrack.tracking.contact.
contact_claims`): an animal another target holds is never taken. A decoding scoring at
least the lost threshold is a *sighting*; the sightings of all lost targets are grouped by
animal and assigned one animal per target by their own scores (:func:`assign`). The assigned
sighting becomes the target's candidate: the next frame checks it with a crop centred on
it, and it is followed while it is sighted (the sweep goes on meanwhile, and a better
sighting replaces it). The target leaves the lost state (``reacquired``) once the
memory-update rule has held on ``cfg.confirm_frames`` consecutive frames on the same animal.
Until then it stays lost, reports what its main crop sees at its last confident position
(as without re-acquisition), and its memory is untouched (s0 stays; the recent slot is
refreshed by the rule on the frame it is taken back).

Settings (``TrackerConfig``), measured on training frames of the shared fly recording (every
150th of 150-2250, both flies, crops offset 0-130 px in 8 directions, shipped bundle): a
crop still *sights* its fly (score >= 0.25, IoU >= 0.5) 90% of the time 90 px (0.43 crop
sides) from its centre, but the rule holds only up to ~50 px; so sweep tiles are
``search_stride`` = 0.6 crop sides apart (no point is farther than 0.42 sides from a tile
centre) and a sighting is looked at again, centred, before the rule is asked. The target
model scores the other fly about as high as its own (0.73 vs 0.82 of crops on either pass
the rule at the centre), which is why a held animal is masked rather than out-scored.
``search_budget`` = 8 crops a frame: on a 1024 x 1024 frame with ~105 px flies the sweep
has 81 tiles, one whole sweep takes 11 frames (0.44 s at 25 fps) for one lost target, and
a lost frame costs 8 extra crops in the one batched call.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..geometry import Crop, box_iou, xyxy_center_size
from ..model.spec import CropGeometry
from .crops import region_crop
from .step import (
    Candidate,
    Claim,
    Estimate,
    Search,
    TargetState,
    TrackerConfig,
    decode_target,
    should_update_memory,
)

SAME_ANIMAL_IOU = 0.3  # two decodings on one animal (candidate kept, sightings grouped)


@dataclass(frozen=True, eq=False)
class SearchPlan:
    """The extra crops of one frame: crop k is scored with target ``owners[k]``'s cache."""

    crops: tuple[Crop, ...] = ()
    owners: tuple[int, ...] = ()
    searches: Mapping[int, Search] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Outcome:
    """What the search made of a lost target on one frame.

    ``found``: it leaves the lost state with ``estimate`` (decoded from frame-graph ``row``
    on ``crop``; ``reacquired`` when by the wide search). Otherwise it stays lost with
    ``search``, and ``estimate`` is what it reports: its main crop's decoding.
    """

    estimate: Estimate
    row: int
    crop: Crop
    found: bool = False
    reacquired: bool = False
    search: Search | None = None


def tile_side(size: np.ndarray, geometry: CropGeometry) -> float:
    """Side (image pixels) of a search crop for a target of ``size`` (w, h)."""
    w, h = (max(float(v), 1e-6) for v in size)
    return geometry.search_area_factor * math.sqrt(w * h)


#: Most tiles of one whole-frame sweep (the grid's step grows to stay under it).
MAX_SWEEP_TILES = 4096


def sweep_centers(
    center: np.ndarray,
    size: np.ndarray,
    frame_wh: tuple[int, int],
    geometry: CropGeometry,
    cfg: TrackerConfig,
) -> np.ndarray:
    """(T, 2) centres of the whole-frame sweep, nearest to ``center`` first.

    A grid ``cfg.search_stride`` crop sides apart, centred on the frame, with enough tiles
    to cover it (at least one per axis). Ties keep grid order, so the order is
    deterministic.
    """
    step = float(cfg.search_stride * tile_side(size, geometry))
    # Bound the grid before it is allocated: a target shrunk to a speck would otherwise
    # ask for billions of tiles (issue 23); normal targets are far below the bound.
    floor = math.sqrt(frame_wh[0] * frame_wh[1] / MAX_SWEEP_TILES)
    step = step if math.isfinite(step) and step >= floor else floor
    axes = []
    for extent in frame_wh:
        n = max(1, math.ceil(extent / step))
        axes.append((extent - (n - 1) * step) / 2 + step * np.arange(n))
    xs, ys = np.meshgrid(*axes)
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
    order = np.argsort(np.linalg.norm(grid - np.asarray(center, np.float64), axis=1), kind="stable")
    return grid[order]


def sweep_frames(
    size: np.ndarray,
    frame_wh: tuple[int, int],
    geometry: CropGeometry,
    cfg: TrackerConfig,
    lost_targets: int = 1,
) -> int:
    """Frames one lost target needs to sweep the whole frame (no proposals, no checks)."""
    tiles = len(sweep_centers(np.zeros(2), size, frame_wh, geometry, cfg))
    per_frame = max(1, cfg.search_budget // max(1, lost_targets))
    return math.ceil(tiles / per_frame)


def _inside_any(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(P,) bool: points inside any of the xyxy boxes."""
    if len(points) == 0 or len(boxes) == 0:
        return np.zeros(len(points), dtype=bool)
    p, b = points[:, None], boxes[None]
    inside = (
        (p[..., 0] >= b[..., 0])
        & (p[..., 0] <= b[..., 2])
        & (p[..., 1] >= b[..., 1])
        & (p[..., 1] <= b[..., 3])
    )
    return np.asarray(inside.any(axis=1), dtype=bool)


def free_blobs(blobs_xyxy: np.ndarray | None, held_xyxy: np.ndarray) -> np.ndarray:
    """(M, 2) centres of the blobs whose centre no holder's box contains."""
    if blobs_xyxy is None or len(blobs_xyxy) == 0:
        return np.zeros((0, 2))
    c = (np.asarray(blobs_xyxy)[:, :2] + np.asarray(blobs_xyxy)[:, 2:]) / 2
    return c[~_inside_any(c, np.asarray(held_xyxy).reshape(-1, 4))]


def plan_search(
    states: Sequence[TargetState],
    searching: Sequence[int],
    frame_wh: tuple[int, int],
    geometry: CropGeometry,
    cfg: TrackerConfig,
    blobs_xyxy: np.ndarray | None = None,
    held_xyxy: np.ndarray | None = None,
    turn: int = 0,
) -> SearchPlan:
    """The search crops of one frame for the lost targets ``searching`` (module doc).

    Args:
        states: every target's state; ``searching`` indexes the lost ones (with a Search).
        frame_wh: frame width and height.
        blobs_xyxy: foreground blobs (static camera), or None.
        held_xyxy: boxes of the targets that hold an animal (blobs there are not proposed).
        turn: rotates which lost target gets the budget's remainder (e.g. the frame index).
    """
    crops: list[Crop] = []
    owners: list[int] = []
    budget = cfg.search_budget
    for j, i in itertools.product(searching, searching):  # j's candidate, i's model
        other = states[j].search
        cand = other.candidate if other is not None else None
        if cand is not None and budget > 0:
            crops.append(
                region_crop(
                    xyxy_center_size(cand.box_xyxy)[0], states[i].last_good_size, geometry, cfg
                )
            )
            owners.append(i)
            budget -= 1
    k = len(searching)
    shift = turn % k if k else 0
    order = list(searching[shift:]) + list(searching[:shift])
    share = {i: budget // k + (1 if r < budget % k else 0) for r, i in enumerate(order)}
    held = np.zeros((0, 4)) if held_xyxy is None else np.asarray(held_xyxy).reshape(-1, 4)
    blobs = free_blobs(blobs_xyxy, held)
    searches: dict[int, Search] = {}
    for i in searching:
        st, n = states[i], share[i]
        search = st.search or Search()
        near = blobs[
            np.argsort(np.linalg.norm(blobs - st.last_good_center, axis=1), kind="stable")
        ][:n]
        for c in near:
            crops.append(region_crop(c, st.last_good_size, geometry, cfg))
            owners.append(i)
        n -= len(near)
        tiles = sweep_centers(st.last_good_center, st.last_good_size, frame_wh, geometry, cfg)
        take = min(n, len(tiles))
        for t in (search.cursor + np.arange(take)) % len(tiles):
            crops.append(region_crop(tiles[t], st.last_good_size, geometry, cfg))
            owners.append(i)
        end = search.cursor % len(tiles) + take
        searches[i] = dataclasses.replace(
            search, cursor=end % len(tiles), sweeps=search.sweeps + end // len(tiles)
        )
    return SearchPlan(tuple(crops), tuple(owners), searches)


def confident(est: Estimate, cfg: TrackerConfig) -> bool:
    """The memory-update rule on one decoding (no spacing, no blocking)."""
    return should_update_memory(est.box_score, est.keypoints[:, 2], cfg.tau, 1, 1)


def assign(scores: np.ndarray) -> list[int]:
    """One animal per target maximising the summed scores; -1 where a target gets none.

    ``scores`` (T, A) is each target's own score on each animal (0: no sighting there).
    Exhaustive for up to 6 targets, else greedy by the highest score.
    """
    t, a = scores.shape
    best: list[int] = [-1] * t
    if t == 0 or a == 0:
        return best
    if t > 6:
        taken: set[int] = set()
        for flat in np.argsort(-scores, axis=None, kind="stable"):
            i, j = divmod(int(flat), a)
            if scores[i, j] > 0 and best[i] < 0 and j not in taken:
                best[i] = j
                taken.add(j)
        return best
    top = -1.0
    for choice in itertools.product(range(-1, a), repeat=t):
        used = [j for j in choice if j >= 0]
        if len(used) != len(set(used)) or any(
            scores[i, j] <= 0 for i, j in enumerate(choice) if j >= 0
        ):
            continue
        total = sum(scores[i, j] for i, j in enumerate(choice) if j >= 0)
        if total > top + 1e-12:
            top, best = total, list(choice)
    return best


def _same_animal(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> bool:
    return float(box_iou(a_xyxy, b_xyxy)) >= SAME_ANIMAL_IOU


def group_animals(boxes_xyxy: Sequence[np.ndarray], order: Sequence[int]) -> list[int]:
    """Animal index of each box: boxes taken in ``order`` join the first animal they share
    (IoU >= ``SAME_ANIMAL_IOU`` with its first box), else start a new one."""
    heads: list[np.ndarray] = []
    label = [-1] * len(boxes_xyxy)
    for k in order:
        for a, h in enumerate(heads):
            if _same_animal(boxes_xyxy[k], h):
                label[k] = a
                break
        else:
            label[k] = len(heads)
            heads.append(boxes_xyxy[k])
    return label


def _sighted(est: Estimate, held: np.ndarray, cfg: TrackerConfig) -> bool:
    """Scores at least the lost threshold, on no animal a holder holds (IoU above the
    collapse threshold with a held box)."""
    return est.box_score >= cfg.lost_threshold and not (
        len(held) and np.max(box_iou(est.box_xyxy[None], held)) > cfg.overlap_block_iou
    )


def found_where_lost(
    states: Sequence[TargetState],
    searching: Sequence[int],
    main: Sequence[Estimate],
    held_xyxy: np.ndarray,
    cfg: TrackerConfig,
) -> list[int]:
    """The lost targets found again by their main crop at their last confident position
    (no candidate pending, sighted there): the local search, not a re-acquisition."""
    held = np.asarray(held_xyxy, dtype=np.float64).reshape(-1, 4)
    found: list[int] = []
    for i in searching:
        search = states[i].search or Search()
        if search.candidate is None and _sighted(main[i], held, cfg):
            found.append(i)
            held = np.vstack([held, main[i].box_xyxy[None]])
    return found


def settle(
    states: Sequence[TargetState],
    searching: Sequence[int],
    main: Sequence[Estimate],
    crops: Sequence[Crop],
    plan: SearchPlan,
    out: Mapping[str, np.ndarray],
    held_xyxy: np.ndarray,
    geometry: CropGeometry,
    cfg: TrackerConfig,
) -> dict[int, Outcome]:
    """Decide, for each lost target, whether it is found on this frame (module doc).

    Args:
        states: every target's state (``searching`` index the lost ones).
        main: every target's estimate from its main crop (the lost ones decoded with the
            holders' boxes masked); crops: those crops (row i of ``out`` is target i's).
        plan: this frame's search crops, rows ``len(states) + k`` of ``out``.
        held_xyxy: boxes of the targets (not lost) that hold an animal on this frame.
    """
    n = len(states)
    held = np.asarray(held_xyxy, dtype=np.float64).reshape(-1, 4)
    claims = [Claim(b) for b in held]
    outcomes: dict[int, Outcome] = {}
    for i in found_where_lost(states, searching, main, held, cfg):
        outcomes[i] = Outcome(main[i], i, crops[i], found=True)
        held = np.vstack([held, main[i].box_xyxy[None]])
    looks: list[tuple[int, Estimate, int, Crop]] = [  # (target, estimate, row, crop)
        (i, main[i], i, crops[i]) for i in searching if i not in outcomes
    ]
    for k, (owner, crop) in enumerate(zip(plan.owners, plan.crops)):
        if owner not in outcomes:
            looks.append(
                (owner, decode_target(out, n + k, crop, geometry, claims=claims), n + k, crop)
            )
    sightings = [lk for lk in looks if _sighted(lk[1], held, cfg)]
    rank = [s[1].box_score + float(confident(s[1], cfg)) for s in sightings]
    animal = group_animals(
        [s[1].box_xyxy for s in sightings],  # ties: main crop first
        np.argsort(-np.array(rank), kind="stable").tolist(),
    )
    lost = [i for i in searching if i not in outcomes]
    scores = np.zeros((len(lost), max(animal, default=-1) + 1))
    pick: dict[tuple[int, int], int] = {}
    for s, (lk, r) in enumerate(zip(sightings, rank)):
        row = lost.index(lk[0])
        if r > scores[row, animal[s]]:
            scores[row, animal[s]] = r
            pick[(row, animal[s])] = s
    for row, a in enumerate(assign(scores)):
        i = lost[row]
        base = plan.searches.get(i) or states[i].search or Search()
        search = dataclasses.replace(base, frames=base.frames + 1)
        if a < 0:
            outcomes[i] = Outcome(
                main[i], i, crops[i], search=dataclasses.replace(search, candidate=None)
            )
            continue
        _, est, r, crop = sightings[pick[(row, a)]]
        prev = search.candidate
        same = prev is not None and _same_animal(prev.box_xyxy, est.box_xyxy)
        hits = 0  # consecutive frames the rule held on this animal, this one included
        if confident(est, cfg):
            hits = 1 + (prev.hits if same and prev is not None else 0)
        if hits >= cfg.confirm_frames:
            outcomes[i] = Outcome(est, r, crop, found=True, reacquired=True)
        else:
            outcomes[i] = Outcome(
                main[i],
                i,
                crops[i],
                search=dataclasses.replace(
                    search, candidate=Candidate(est.box_xyxy, est.box_score, hits)
                ),
            )
    return outcomes


def stay_lost(state: TargetState, search: Search | None) -> TargetState:
    """A lost target after a frame it was not found on: only its search moves on."""
    return dataclasses.replace(
        state,
        lost=True,
        search=search or Search(),
        frames_since_update=state.frames_since_update + 1,
    )


def lost_report(
    box_xyxy: np.ndarray,
    keypoints: np.ndarray,
    last_good_xyxy: np.ndarray,
    holders_xyxy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """What a lost target reports: its decoding, unless that lies on a tracked target.

    A lost target's box is its best guess at a low score. When that box overlaps a target
    being tracked on this frame more than it overlaps the lost target's own last confident
    box, it has drifted onto the neighbour's animal: the row then gives the last confident
    box and no keypoints (NaN, score 0), so a lost target is never reported on another.
    """
    holders = np.asarray(holders_xyxy, dtype=np.float64).reshape(-1, 4)
    if not len(holders):
        return box_xyxy, keypoints
    own = float(box_iou(box_xyxy, last_good_xyxy))
    if float(box_iou(box_xyxy[None], holders).max()) <= own:
        return box_xyxy, keypoints
    none = np.full_like(keypoints, np.nan)
    none[:, 2] = 0.0
    return np.asarray(last_good_xyxy, dtype=np.float64).copy(), none

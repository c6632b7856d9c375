"""The model bundle manifest (``model.json``) as typed dataclasses.

The crop geometry (crop size, strides, search area, label sigma, box rule) is one
:class:`CropGeometry`, stored in ``model.json`` as a ``"geometry"`` object. Manifests written
before it existed carry the same values as flat top-level keys (``crop_size``, ``stride``,
``search_area_factor``, ``sigma_cells``, ``box_rule``); they still load.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..encoding import KP_DECODERS
from ..errors import BundleError

FORMAT_VERSION = 2  # 2: a "geometry" object, flip_pairs; 1: flat geometry keys
SUPPORTED_VERSIONS = (1, 2)


@dataclass(frozen=True)
class BoxRule:
    """How a target box is made from keypoints (training labels, evaluation, auto-init)."""

    pad_frac: float = 0.1
    min_pad_px: float = 8.0


@dataclass(frozen=True)
class CropGeometry:
    """Where the network looks and on which grids it answers; one place for all of it.

    Attributes:
        crop_size: side S of the square search crop fed to the network (pixels).
        stride: feature stride; box maps and the memory encoding are (S / stride) square.
        search_area_factor: crop side = factor * sqrt(w * h) of the target box.
        sigma_cells: Gaussian label sigma in feature cells.
        gmsp_upsample: GMSP soft maps are predicted at this multiple of the feature grid.
        pad_frac: box rule: keypoint extent padded by this fraction of its size per side...
        min_pad_px: ... and by at least this many pixels.
        kp_stride: stride of the keypoint score/offset maps; 0 (the default) means
            ``stride``, and is resolved to it on construction.
        kp_decoder: how keypoints are read from their maps (``steptrack.encoding``'s
            ``KP_DECODERS``: ``offset`` at the maximum, or the 3 x 3 ``vote``).
    """

    crop_size: int = 224
    stride: int = 16
    search_area_factor: float = 2.0
    sigma_cells: float = 0.7
    gmsp_upsample: int = 2
    pad_frac: float = 0.1
    min_pad_px: float = 8.0
    kp_stride: int = 0
    kp_decoder: str = "offset"

    def __post_init__(self) -> None:
        if not self.kp_stride:
            object.__setattr__(self, "kp_stride", self.stride)
        for name in ("crop_size", "stride", "kp_stride", "gmsp_upsample"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"crop geometry: {name} must be a positive integer, got {v!r}")
        if self.crop_size % self.stride:
            raise ValueError(
                f"crop geometry: crop_size {self.crop_size} is not a multiple "
                f"of stride {self.stride}"
            )
        if self.kp_stride > self.stride or self.stride % self.kp_stride:
            raise ValueError(
                f"crop geometry: kp_stride {self.kp_stride} must divide stride {self.stride}"
            )
        if self.kp_decoder not in KP_DECODERS:
            raise ValueError(
                f"crop geometry: kp_decoder must be one of {KP_DECODERS}, got {self.kp_decoder!r}"
            )
        if self.search_area_factor <= 0 or self.sigma_cells <= 0:
            raise ValueError(
                "crop geometry: search_area_factor and sigma_cells must be positive, "
                f"got {self.search_area_factor!r} and {self.sigma_cells!r}"
            )

    @property
    def feature_size(self) -> int:
        """Side of the feature (box) grid."""
        return self.crop_size // self.stride

    @property
    def kp_feature_size(self) -> int:
        """Side of the keypoint score/offset grid (finer than the feature grid or equal)."""
        return self.crop_size // self.kp_stride

    @property
    def box_rule(self) -> BoxRule:
        return BoxRule(self.pad_frac, self.min_pad_px)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CropGeometry:
        """From a ``"geometry"`` object; unknown keys and bad values raise BundleError."""
        unknown = set(d) - set(GEOMETRY_KEYS)
        if unknown:
            raise BundleError(f"model.json geometry has unknown keys: {sorted(unknown)}")
        try:
            return cls(**d)
        except ValueError as e:
            raise BundleError(f"model.json: {e}") from None


#: The fields of :class:`CropGeometry`; old manifests carry them as flat top-level keys.
GEOMETRY_KEYS = tuple(f.name for f in dataclasses.fields(CropGeometry))


def _merge_geometry(geometry: CropGeometry | None, flat: Mapping[str, Any]) -> CropGeometry:
    """``geometry`` (or the defaults) with the flat geometry keys in ``flat`` replacing fields.

    ``flat`` may hold any :data:`GEOMETRY_KEYS` and ``box_rule`` (a BoxRule or a dict).
    """
    flat = dict(flat)
    rule = flat.pop("box_rule", None)
    if rule is not None:
        r = rule if isinstance(rule, BoxRule) else BoxRule(**rule)
        flat.setdefault("pad_frac", r.pad_frac)
        flat.setdefault("min_pad_px", r.min_pad_px)
    if geometry is None:
        return CropGeometry(**flat)
    return dataclasses.replace(geometry, **flat) if flat else geometry


@dataclass(frozen=True)
class ModelSpec:
    """Everything the runtime needs to know about a bundle; stored as ``model.json``.

    The crop geometry lives in ``geometry``; ``crop_size``, ``stride``, ``box_rule`` and the
    other geometry names read through to it. The tracker's settings a bundle chooses are its
    ``tracker`` block (:mod:`steptrack.tracker_config`; ``tau`` and ``min_update_interval``
    are their older top-level places, None when the manifest has none). Sequences given as
    lists are stored as tuples.
    """

    name: str
    keypoints: tuple[str, ...]
    skeleton: tuple[tuple[int, int], ...] = ()
    oks_sigmas: tuple[float, ...] = ()
    geometry: CropGeometry = field(default_factory=CropGeometry)
    flip_pairs: tuple[tuple[int, int], ...] = ()  # left/right keypoints (training flips)
    norm_mean: float = 127.0
    norm_std: float = 128.0
    tau: float | None = None  # older manifests: tracker.tau
    min_update_interval: int | None = None  # older manifests: tracker.min_update_interval
    num_memory: int = 2
    d_model: int = 128
    encoder: str = "masked"
    files: dict[str, dict[str, str]] = field(
        default_factory=lambda: {"fp32": {"memory": "memory.onnx", "frame": "frame.onnx"}}
    )
    default_precision: str = "fp32"
    format_version: int = FORMAT_VERSION
    tracker: dict[str, Any] = field(default_factory=dict)  # TrackerConfig settings
    provenance: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    export_check: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        norm = {
            "keypoints": tuple(self.keypoints),
            "skeleton": tuple(tuple(int(i) for i in e) for e in self.skeleton),
            "oks_sigmas": tuple(self.oks_sigmas),
            "flip_pairs": tuple((int(a), int(b)) for a, b in self.flip_pairs),
        }
        for k, v in norm.items():
            object.__setattr__(self, k, v)

    # Geometry read-through (one fact, one place: the values live in ``geometry``).
    @property
    def crop_size(self) -> int:
        return self.geometry.crop_size

    @property
    def stride(self) -> int:
        return self.geometry.stride

    @property
    def kp_stride(self) -> int:
        return self.geometry.kp_stride

    @property
    def search_area_factor(self) -> float:
        return self.geometry.search_area_factor

    @property
    def sigma_cells(self) -> float:
        return self.geometry.sigma_cells

    @property
    def gmsp_upsample(self) -> int:
        return self.geometry.gmsp_upsample

    @property
    def box_rule(self) -> BoxRule:
        return self.geometry.box_rule

    @property
    def feature_size(self) -> int:
        return self.geometry.feature_size

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints)

    def to_json(self) -> str:
        """The manifest text (the older top-level tracker keys only when set)."""
        d = dataclasses.asdict(self)
        for key in ("tau", "min_update_interval"):
            if d[key] is None:
                del d[key]
        return json.dumps(d, indent=2)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ModelSpec:
        """From a parsed manifest: ``"geometry"`` or the older flat geometry keys (not both
        with different values); unknown keys and missing fields raise BundleError."""
        known = {f.name for f in dataclasses.fields(cls)}
        legacy = set(GEOMETRY_KEYS) | {"box_rule"}
        unknown = set(d) - known - legacy
        if unknown:
            raise BundleError(f"model.json has unknown keys: {sorted(unknown)}")
        d = dict(d)
        flat = {k: d.pop(k) for k in legacy & set(d)}
        geo = d.pop("geometry", None)
        if isinstance(geo, Mapping):
            geo = CropGeometry.from_dict(geo)
        elif geo is not None and not isinstance(geo, CropGeometry):
            raise BundleError(f"model.json geometry must be an object, got {geo!r}")
        try:
            geometry = _merge_geometry(geo, flat)
        except (TypeError, ValueError) as e:
            raise BundleError(f"model.json: bad crop geometry: {e}") from None
        if geo is not None and geometry != geo:
            raise BundleError(
                "model.json: the flat geometry keys "
                f'{sorted(flat)} disagree with its "geometry" object'
            )
        if "tracker" in d:
            from ..tracker_config import check_block

            d["tracker"] = check_block(d["tracker"])
        try:
            spec = cls(**d, geometry=geometry)
        except TypeError as e:
            raise BundleError(f"model.json is missing fields: {e}") from None
        if spec.format_version not in SUPPORTED_VERSIONS:
            raise BundleError(
                f"bundle format version {spec.format_version} is not supported "
                f"(this steptrack reads versions {', '.join(map(str, SUPPORTED_VERSIONS))})"
            )
        if spec.oks_sigmas and len(spec.oks_sigmas) != spec.num_keypoints:
            raise BundleError("model.json: oks_sigmas and keypoints differ in length")
        return spec

    @classmethod
    def load(cls, path: str | Path) -> ModelSpec:
        """A ``model.json`` on its own, through the one validation path of a bundle's
        manifest (:mod:`.manifest`), its graph files left to :func:`steptrack.load`."""
        from .manifest import read_manifest, validate_manifest

        d = read_manifest(Path(path))
        validate_manifest(d, None)
        return cls.from_dict(d)

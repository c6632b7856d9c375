"""Checks of a bundle's ``model.json`` before it is trusted: types, ranges, files, graphs.

:func:`validate_manifest` checks the parsed JSON value by value (so a malformed manifest is
a one-line :class:`BundleError` naming the key, never a traceback from deep inside the
tracker) and keeps every graph file inside the bundle folder. :func:`check_graphs` checks
the two ONNX graphs' input and output shapes against the manifest: keypoint count, crop
size, feature grid and memory size, and that the frame graph's cache inputs are what the
memory graph produces. Keys this module does not know are left to
:class:`steptrack.model.spec.ModelSpec`, which rejects unknown ones.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from .. import jsonsafe
from ..checks import is_int, is_number
from ..errors import BundleError

GRAPH_KINDS = ("memory", "frame")

# geometry field -> (kind, minimum, minimum allowed?) ; kinds: "int" or "number"
_GEOMETRY_RULES: dict[str, tuple[str, float, bool]] = {
    "crop_size": ("int", 1, True),
    "stride": ("int", 1, True),
    "kp_stride": ("int", 0, True),  # 0: the same as stride
    "gmsp_upsample": ("int", 1, True),
    "search_area_factor": ("number", 0, False),
    "sigma_cells": ("number", 0, False),
    "pad_frac": ("number", 0, True),
    "min_pad_px": ("number", 0, True),
}


def _where(path: str) -> str:
    return f"model.json: {path}"


def _check_int(v: Any, path: str, minimum: int = 1) -> None:
    if not is_int(v) or v < minimum:
        raise BundleError(f"{_where(path)} must be an integer >= {minimum}, got {v!r}")


def _check_number(
    v: Any,
    path: str,
    low: float | None = None,
    low_ok: bool = True,
    high: float | None = None,
    high_ok: bool = True,
) -> None:
    ok = is_number(v)
    if ok and low is not None:
        ok = v >= low if low_ok else v > low
    if ok and high is not None:
        ok = v <= high if high_ok else v < high
    if not ok:
        rng = ""
        if low is not None and high is not None:
            rng = f" in {'[' if low_ok else '('}{low:g}, {high:g}{']' if high_ok else ')'}"
        elif low is not None:
            rng = f" {'>=' if low_ok else '>'} {low:g}"
        raise BundleError(f"{_where(path)} must be a finite number{rng}, got {v!r}")


def _check_str(v: Any, path: str) -> None:
    if not isinstance(v, str) or not v.strip():
        raise BundleError(f"{_where(path)} must be a non-empty string, got {v!r}")


def _check_pairs(v: Any, path: str, k: int) -> None:
    if not isinstance(v, list):
        raise BundleError(
            f"{_where(path)} must be a list of [a, b] keypoint index pairs, got {v!r}"
        )
    for n, e in enumerate(v):
        if (
            not isinstance(e, list)
            or len(e) != 2
            or not all(is_int(i) for i in e)
            or not all(0 <= i < k for i in e)
        ):
            raise BundleError(
                f"{_where(path)}[{n}] must be two keypoint indices in 0..{k - 1}, got {e!r}"
            )


def _check_geometry(g: Mapping[str, Any], path: str) -> None:
    for key, (kind, low, low_ok) in _GEOMETRY_RULES.items():
        if key not in g:
            continue
        if kind == "int":
            _check_int(g[key], f"{path}{key}", int(low))
        else:
            _check_number(g[key], f"{path}{key}", low, low_ok)
    if "kp_decoder" in g:
        _check_str(g["kp_decoder"], f"{path}kp_decoder")
    crop: Any = g.get("crop_size")
    stride: Any = g.get("stride")
    if is_int(crop) and is_int(stride) and crop % stride:
        raise BundleError(
            f"{_where(path + 'crop_size')} {crop} is not a multiple of stride {stride}"
        )


def check_bundle_file(name: Any, bundle_dir: Path, path: str) -> Path:
    """The file a manifest entry names, which must lie inside ``bundle_dir``.

    Raises:
        BundleError: not a relative path, or it (or a link on the way) leads outside the
            bundle folder, or no such file.
    """
    if not isinstance(name, str) or not name.strip():
        raise BundleError(f"{_where(path)} must be a file name, got {name!r}")
    p = Path(name)
    if p.is_absolute() or p.drive or ".." in p.parts:
        raise BundleError(f"{_where(path)} {name!r} is not a file inside the bundle folder")
    root = bundle_dir.resolve()
    full = (root / p).resolve()
    if full != root and root not in full.parents:
        raise BundleError(f"{_where(path)} {name!r} leads outside the bundle folder (to {full})")
    if not full.is_file():
        raise BundleError(f"{bundle_dir} is not a complete bundle: {name} is missing")
    return full


def validate_manifest(d: Mapping[str, Any], bundle_dir: Path | None) -> None:
    """Check a parsed ``model.json`` value by value; every graph file inside ``bundle_dir``.

    Args:
        d: the parsed manifest.
        bundle_dir: the bundle folder its file names are relative to; None for a manifest
            read on its own (:meth:`~steptrack.model.spec.ModelSpec.load`): its graph files
            are the bundle's to check (:func:`steptrack.load`).

    Raises:
        BundleError: the first bad value, in one line naming its key.
    """
    if not isinstance(d, Mapping):
        raise BundleError(f"{bundle_dir or '.'}/model.json is not a model manifest (not an object)")
    if "name" in d:
        _check_str(d["name"], "name")
    kps = d.get("keypoints")
    if not isinstance(kps, list) or not kps:
        raise BundleError(f"{_where('keypoints')} must be a non-empty list of names, got {kps!r}")
    for n, k in enumerate(kps):
        _check_str(k, f"keypoints[{n}]")
    if len(set(kps)) != len(kps):
        dup = sorted({k for k in kps if kps.count(k) > 1})
        raise BundleError(f"{_where('keypoints')} has duplicate names {dup}")
    n_kp = len(kps)
    for key in ("skeleton", "flip_pairs"):
        if key in d:
            _check_pairs(d[key], key, n_kp)
    if "oks_sigmas" in d:
        s = d["oks_sigmas"]
        if not isinstance(s, list) or (s and len(s) != n_kp):
            raise BundleError(
                f"{_where('oks_sigmas')} must list one sigma per keypoint ({n_kp}), got {s!r}"
            )
        for n, v in enumerate(s):
            _check_number(v, f"oks_sigmas[{n}]", 0, False)
    geo = d.get("geometry")
    if geo is not None:
        if not isinstance(geo, Mapping):
            raise BundleError(f"{_where('geometry')} must be an object, got {geo!r}")
        _check_geometry(geo, "geometry.")
    _check_geometry(d, "")  # the flat keys of older manifests
    rule = d.get("box_rule")
    if rule is not None:
        if not isinstance(rule, Mapping):
            raise BundleError(f"{_where('box_rule')} must be an object, got {rule!r}")
        _check_geometry(rule, "box_rule.")
    if "norm_mean" in d:
        _check_number(d["norm_mean"], "norm_mean")
    if "norm_std" in d:
        _check_number(d["norm_std"], "norm_std", 0, False)
    from ..tracker_config import check_block

    old = {k: d[k] for k in ("tau", "min_update_interval") if k in d}  # older manifests
    check_block(old, "model.json: ")
    if "tracker" in d:
        check_block(d["tracker"])
    for key in ("num_memory", "d_model"):
        if key in d:
            _check_int(d[key], key)
    if "format_version" in d:
        _check_int(d["format_version"], "format_version")
    for key in ("encoder", "default_precision"):
        if key in d:
            _check_str(d[key], key)
    for key in ("provenance", "metrics", "export_check"):
        if key in d and not isinstance(d[key], Mapping):
            raise BundleError(f"{_where(key)} must be an object, got {type(d[key]).__name__}")
    if bundle_dir is not None:
        _check_files(d, bundle_dir)


def _check_files(d: Mapping[str, Any], bundle_dir: Path) -> None:
    files = d.get("files", {"fp32": {"memory": "memory.onnx", "frame": "frame.onnx"}})
    if not isinstance(files, Mapping) or not files:
        raise BundleError(f"{_where('files')} must map precisions to their graphs, got {files!r}")
    for prec, graphs in files.items():
        _check_str(prec, "files")
        if not isinstance(graphs, Mapping):
            raise BundleError(
                f"{_where('files.' + prec)} must be an object "
                f'{{"memory": FILE, "frame": FILE}}, got {graphs!r}'
            )
        for kind in GRAPH_KINDS:
            if kind not in graphs:
                raise BundleError(f"{_where('files.' + prec)} lists no {kind} graph")
            check_bundle_file(graphs[kind], bundle_dir, f"files.{prec}.{kind}")
    default = d.get("default_precision", "fp32")
    if default not in files:
        raise BundleError(
            f"{_where('default_precision')} {default!r} is not one of files' "
            f"precisions ({', '.join(map(str, files))})"
        )


def read_manifest(path: Path) -> dict[str, Any]:
    """Parse ``model.json``; BundleError when it is missing, unreadable or not an object."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BundleError(f"{path.parent} is not a model bundle (no model.json)") from None
    except IsADirectoryError:
        raise BundleError(f"{path} is a folder, not a model manifest") from None
    except (OSError, UnicodeDecodeError) as e:
        raise BundleError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        d = jsonsafe.loads(text)
    except json.JSONDecodeError as e:
        raise BundleError(f"{path} is not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(d, dict):
        raise BundleError(f"{path} is not a model manifest (not an object)")
    return d


# -- the graphs against the manifest -------------------------------------------------------


class _NodeArg(Protocol):
    name: str
    shape: Sequence[Any]


class GraphIO(Protocol):
    """What :func:`check_graphs` needs of a graph: an ``onnxruntime.InferenceSession``."""

    def get_inputs(self) -> Sequence[_NodeArg]: ...
    def get_outputs(self) -> Sequence[_NodeArg]: ...


def _shapes(nodes: Sequence[_NodeArg]) -> dict[str, list[int | None]]:
    return {n.name: [d if is_int(d) else None for d in (n.shape or [])] for n in nodes}


def check_graphs(spec: Any, memory: GraphIO, frame: GraphIO, where: str = "bundle") -> None:
    """The graphs' input and output shapes agree with the manifest and with each other.

    Args:
        spec: the bundle's :class:`~steptrack.model.spec.ModelSpec`.
        memory: the memory graph's session; frame: the frame graph's session.
        where: names the bundle in the message.

    Raises:
        BundleError: a missing input or output, or a dimension that differs (symbolic
            dimensions are not checked).
    """
    m_in, m_out = _shapes(memory.get_inputs()), _shapes(memory.get_outputs())
    f_in, f_out = _shapes(frame.get_inputs()), _shapes(frame.get_outputs())
    need = (
        ("memory graph input", m_in, ("mem_feat", "mem_bom", "mem_bgm")),
        ("frame graph input", f_in, ("crop",)),
        ("frame graph output", f_out, ("feat", "bgm", "ltrb", "kgm", "kom")),
    )
    for what, have, names in need:
        for n in names:
            if n not in have:
                raise BundleError(f"{where}: the {what} {n!r} is missing")
    k, s = spec.num_keypoints, spec.crop_size
    h, h2 = s // spec.stride, s // spec.kp_stride
    m = spec.num_memory
    expect: list[tuple[str, dict[str, list[int | None]], str, list[int | None], str]] = [
        ("frame graph input", f_in, "crop", [None, s, s, 3], f"crop_size {s}"),
        (
            "memory graph input",
            m_in,
            "mem_feat",
            [None, m, None, h, h],
            f"num_memory {m}, a {h}x{h} feature grid",
        ),
        ("memory graph input", m_in, "mem_bom", [None, m, 4, h, h], f"num_memory {m}"),
        ("memory graph input", m_in, "mem_bgm", [None, m, h, h], f"num_memory {m}"),
        ("frame graph output", f_out, "bgm", [None, h, h], f"a {h}x{h} feature grid"),
        ("frame graph output", f_out, "ltrb", [None, 4, h, h], f"a {h}x{h} feature grid"),
        (
            "frame graph output",
            f_out,
            "feat",
            [None, m_in["mem_feat"][2] if len(m_in["mem_feat"]) > 2 else None, h, h],
            "the memory graph's feature channels",
        ),
        ("frame graph output", f_out, "kgm", [None, k, h2, h2], f"{k} keypoints"),
        (
            "frame graph output",
            f_out,
            "kom",
            [None, 2 * k, h2, h2],
            f"{k} keypoints (2 x {k} offset maps)",
        ),
    ]
    for what, have, name, want, because in expect:
        got = have[name]
        if len(got) != len(want) or any(
            a is not None and b is not None and a != b for a, b in zip(got, want)
        ):
            raise BundleError(
                f"{where}: the {what} {name!r} has shape {_fmt(got)}, model.json "
                f"({because}) needs {_fmt(want)}"
            )
    for name, shape in f_in.items():
        if name == "crop":
            continue
        if name not in m_out:
            raise BundleError(
                f"{where}: the frame graph needs {name!r}, which the memory graph does not produce"
            )
        other = m_out[name]
        if len(other) != len(shape) or any(
            a is not None and b is not None and a != b for a, b in zip(other, shape)
        ):
            raise BundleError(
                f"{where}: the memory graph's {name!r} has shape {_fmt(other)}, "
                f"the frame graph takes {_fmt(shape)}"
            )


def _fmt(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("?" if d is None else str(d) for d in shape) + ")"

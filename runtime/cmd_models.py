"""``steptrack models`` (list shipped bundles) and ``steptrack info BUNDLE`` (describe one)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    """Add the arguments of ``models`` or ``info`` (``name``)."""
    if name == "info":
        parser.add_argument("bundle", metavar="BUNDLE", help="shipped model name or bundle folder")
        parser.add_argument("--json", action="store_true", help="print model.json as JSON")
    else:
        parser.add_argument("--names", action="store_true", help="print names only")


def _out(line: str = "") -> None:
    sys.stdout.write(line + "\n")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict | list | tuple):
        return json.dumps(value, default=str)
    return str(value)


def run(args: argparse.Namespace) -> int:
    """Print the list of bundles or one bundle's description; returns 0."""
    from . import bundle as bundles
    from .errors import BundleError

    if args.command == "info":
        return _info(bundles.load(args.bundle), as_json=args.json)
    names = bundles.list_bundles()
    if getattr(args, "names", False):
        for n in names:
            _out(n)
        return 0
    if not names:
        _out("no shipped model bundles")
        return 0
    for n in names:
        try:
            b = bundles.load(n)
        except BundleError as e:
            _out(f"{n}  (broken: {e})")
            continue
        default = " (default)" if n == bundles.DEFAULT_MODEL else ""
        s = b.spec
        _out(
            f"{n}{default}  {s.num_keypoints} keypoints, crop {s.crop_size}px, "
            f"precisions: {', '.join(s.files)}"
        )
    return 0


def _info(b, as_json: bool = False) -> int:
    s = b.spec
    if as_json:
        _out(s.to_json())
        return 0
    _out(f"bundle:        {s.name}")
    _out(f"path:          {b.path}")
    _out(f"keypoints:     {s.num_keypoints}: {', '.join(s.keypoints)}")
    if s.skeleton:
        edges = ", ".join(f"{s.keypoints[a]}-{s.keypoints[c]}" for a, c in s.skeleton)
        _out(f"skeleton:      {edges}")
    _out(
        f"crop size:     {s.crop_size} px (stride {s.stride}, {s.feature_size}x{s.feature_size} cells)"
    )
    _out(f"search area:   {s.search_area_factor:g} x box size")
    _out(f"memory:        {s.num_memory} frames, update threshold tau {s.tau:g}")
    _out(
        f"box rule:      pad {s.box_rule.pad_frac:g} of extent, at least {s.box_rule.min_pad_px:g} px"
    )
    precs = [p + (" (default)" if p == s.default_precision else "") for p in s.files]
    _out(f"precisions:    {', '.join(precs)}")
    for title, section in (
        ("provenance", s.provenance),
        ("metrics", s.metrics),
        ("export check", s.export_check),
    ):
        if not section:
            _out(f"{title + ':':<15}none recorded")
            continue
        _out(f"{title}:")
        for k, v in section.items():
            _out(f"  {k}: {_fmt(v)}")
    return 0

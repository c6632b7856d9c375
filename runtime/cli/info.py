"""``steptrack info BUNDLE``: describe one model bundle (or print its model.json)."""

from __future__ import annotations

import argparse
import json
import sys

from ..model.bundle import Bundle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``info`` arguments."""
    parser.add_argument("bundle", metavar="BUNDLE", help="shipped model name or bundle folder")
    parser.add_argument("--json", action="store_true", help="print model.json as JSON")


def run(args: argparse.Namespace) -> int:
    """Print the bundle's description; returns 0."""
    from ..model import bundle as bundles

    b = bundles.load(args.bundle)
    if args.json:
        sys.stdout.write(b.spec.to_json() + "\n")
    else:
        sys.stdout.write("".join(line + "\n" for line in describe(b)))
    return 0


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict | list | tuple):
        return json.dumps(value, default=str)
    return str(value)


def describe(b: Bundle) -> list[str]:
    """The lines of ``steptrack info``: keypoints, geometry, precisions, provenance, metrics."""
    s = b.spec
    lines = [
        f"bundle:        {s.name}",
        f"path:          {b.path}",
        f"keypoints:     {s.num_keypoints}: {', '.join(s.keypoints)}",
    ]
    if s.skeleton:
        edges = ", ".join(f"{s.keypoints[a]}-{s.keypoints[c]}" for a, c in s.skeleton)
        lines.append(f"skeleton:      {edges}")
    precs = [p + (" (default)" if p == s.default_precision else "") for p in s.files]
    from ..tracker_config import TrackerConfig

    cfg = TrackerConfig.from_spec(s)
    cut = "none" if cfg.pcutoff is None else f"{cfg.pcutoff:g}"
    lines += [
        f"crop size:     {s.crop_size} px (stride {s.stride}, "
        f"{s.feature_size}x{s.feature_size} cells)",
        f"search area:   {s.search_area_factor:g} x box size",
        f"memory:        {s.num_memory} frames, update threshold tau {cfg.tau:g}, at most "
        f"every {cfg.min_update_interval} frame(s)",
        f"pcutoff:       {cut}",
        f"box rule:      pad {s.box_rule.pad_frac:g} of extent, "
        f"at least {s.box_rule.min_pad_px:g} px",
        f"precisions:    {', '.join(precs)}",
    ]
    for title, section in (
        ("provenance", s.provenance),
        ("metrics", s.metrics),
        ("export check", s.export_check),
    ):
        if not section:
            lines.append(f"{title + ':':<15}none recorded")
            continue
        lines.append(f"{title}:")
        lines += [f"  {k}: {_fmt(v)}" for k, v in section.items()]
    return lines

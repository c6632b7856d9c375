"""The ``steptrack`` command: a thin dispatcher over one module per subcommand.

Every subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``; only
the chosen subcommand's module is imported, so ``steptrack track`` never imports torch.
Expected failures (:class:`StepError`) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from ..errors import StepError
from ..io.redact import RedactFilter, redact
from ..release import __version__

# subcommand -> (module in steptrack.cli, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "track": ("track", "track targets through a video from first-frame boxes"),
    "live": ("live", "track a camera or network stream as it runs (segments, UDP, status page)"),
    "grab": ("grab", "write one frame of a camera, stream or video file as a PNG"),
    "batch": ("batch", "track many videos on a Dask cluster (needs steptrack[batch])"),
    "demo": ("demo", "track the bundled sample clip (writes a tracks CSV and an overlay)"),
    "models": ("models", "list the shipped model bundles"),
    "cameras": ("cameras", "list the cameras steptrack live can open (OpenCV, GenICam)"),
    "info": ("info", "describe a model bundle"),
    "eval": ("eval", "score a model on labelled frames, or a tracks CSV against ground truth"),
    "boxes": ("boxes", "boxes JSON for --boxes from labelled frames (the training box rule)"),
    "analyze": ("analyze", "speeds, distances and plots from a tracks CSV"),
    "train": ("train", "train STEP on labelled data (needs steptrack[train])"),
    "export": ("export", "export a checkpoint to a model bundle"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser, with the arguments of the subcommand named in ``argv`` (if any)."""
    parser = argparse.ArgumentParser(prog="steptrack", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"steptrack {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(f"{__name__}.{module}")
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``steptrack`` with ``argv`` (default: the process's); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING, format="steptrack: %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, RedactFilter) for f in handler.filters):
            handler.addFilter(RedactFilter())
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        if not getattr(args, "_run", None):
            parser.print_help()
            return 2
        return int(args._run(args) or 0)
    except StepError as e:
        print(f"steptrack: error: {redact(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("steptrack: interrupted", file=sys.stderr)
        return 130

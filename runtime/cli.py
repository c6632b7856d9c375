"""The ``steptrack`` command: a thin dispatcher over modules that each add one subcommand.

Every subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``; modules
are imported only when their subcommand runs, so ``steptrack track`` never imports torch.
Expected failures (:class:`StepError`) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from . import __version__
from .errors import StepError

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "track": ("steptrack.cmd_track", "track targets through a video from first-frame boxes"),
    "models": ("steptrack.cmd_models", "list the shipped model bundles"),
    "info": ("steptrack.cmd_models", "describe a model bundle"),
    "eval": ("steptrack.evaluate", "score a tracks CSV against ground truth"),
    "analyze": ("steptrack.analyze", "speeds, distances and plots from a tracks CSV"),
    "train": ("steptrack.export.train", "train STEP on labelled data (needs steptrack[train])"),
    "export": ("steptrack.export.onnx_export", "export a checkpoint to a model bundle"),
}


def _load(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if module.startswith("steptrack.export") and e.name and not e.name.startswith("steptrack"):
            raise StepError(
                f"this command needs the training extra ({e.name} is missing): "
                "pip install 'steptrack[train]'"
            ) from None
        raise


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="steptrack", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"steptrack {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Only the chosen subcommand's module is imported (argv[0] when it names one).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = _load(module)
            mod.add_arguments(p, name) if _takes_name(mod) else mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def _takes_name(mod) -> bool:
    import inspect

    return len(inspect.signature(mod.add_arguments).parameters) == 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING, format="steptrack: %(message)s")
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        if not getattr(args, "_run", None):
            parser.print_help()
            return 2
        return int(args._run(args) or 0)
    except StepError as e:
        print(f"steptrack: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("steptrack: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

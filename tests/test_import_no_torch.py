"""The runtime never imports torch: import it in a subprocess where torch cannot be found."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCKER = textwrap.dedent(
    """
    import sys

    class _NoTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, _NoTorch())
    for m in [m for m in sys.modules if m == "torch" or m.startswith("torch.")]:
        del sys.modules[m]
    """
)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", BLOCKER + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_blocker_blocks_torch():
    r = _run(
        """
        try:
            import torch
        except ImportError:
            print("BLOCKED")
        """
    )
    assert r.returncode == 0, r.stderr
    assert "BLOCKED" in r.stdout


def test_runtime_imports_without_torch():
    r = _run(
        """
        import steptrack
        import steptrack.tracking.tracker, steptrack.model.session, steptrack.cli, steptrack.tracking.pipeline
        import steptrack.geometry, steptrack.encoding, steptrack.model.bundle, steptrack.model.spec
        import steptrack.cli.track, steptrack.cli.demo, steptrack.cli.eval, steptrack.cli.analyze
        import steptrack.cli.train, steptrack.cli.export, steptrack.cli.models, steptrack.cli.info
        import steptrack.analysis.evaluation, steptrack.analysis.behaviour
        import steptrack.io.sinks, steptrack.io.boxes, steptrack.io.overlay
        assert hasattr(steptrack, "Tracker") and hasattr(steptrack, "load")
        bad = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
        assert not bad, bad
        print("OK")
        """
    )
    assert r.returncode == 0, r.stderr
    assert "OK" in r.stdout


def test_export_says_which_extra_is_needed():
    r = _run(
        """
        try:
            import steptrack.export
        except ImportError as e:
            print("MSG:", e)
        """
    )
    assert r.returncode == 0, r.stderr
    assert "steptrack[train]" in r.stdout


def test_train_and_export_commands_parse_without_torch_and_say_which_extra():
    r = _run(
        """
        import contextlib, io
        from steptrack import cli
        for cmd in (["train", "--help"], ["export", "--help"]):
            with contextlib.redirect_stdout(io.StringIO()) as out:
                try:
                    cli.main(cmd)
                except SystemExit as e:
                    assert e.code == 0, (cmd, e.code)
            assert "usage: steptrack " + cmd[0] in out.getvalue(), out.getvalue()
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = cli.main(["train", "nope.toml", "--out", "runs/x"])
        print("RC", rc, "ERR", err.getvalue().strip())
        """
    )
    assert r.returncode == 0, r.stderr
    assert "RC 2 ERR steptrack: error: this command needs the training extra" in r.stdout
    assert "pip install 'steptrack[train]'" in r.stdout

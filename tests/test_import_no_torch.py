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
        capture_output=True, text=True, timeout=120,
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
        import steptrack.tracker, steptrack.session, steptrack.cli
        import steptrack.geometry, steptrack.encoding, steptrack.bundle, steptrack.spec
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

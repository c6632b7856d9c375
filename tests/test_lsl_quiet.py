"""liblsl's INFO lines stay off a live run's stderr unless the station's own ``lsl_api.cfg``
asks for them: a real LSL outlet opened in a fresh process (liblsl reads its configuration
once), with and without such a file."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from steptrack.live.outputs import LSL_CONFIGS, lsl_config_file

OPEN = (
    "from steptrack.live.outputs import LslOutput\n"
    "from steptrack.live.rules import OutputSpec\n"
    "out = LslOutput(OutputSpec('marks', 'lsl', 'steptrack-quiet', {'source_id': 'q%d'}))\n"
    "out.close()\n"
    "print('opened')\n"
)


def _open_outlet(cwd, home) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "LSLAPICFG"}
    env["HOME"] = str(home)
    code = OPEN % os.getpid()
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


@pytest.mark.skipif(any(os.path.isfile(p) for p in LSL_CONFIGS[2:]), reason="a system lsl_api.cfg")
def test_no_info_lines_without_a_config_of_the_stations(tmp_path):
    r = _open_outlet(tmp_path, tmp_path)
    assert r.returncode == 0 and "opened" in r.stdout, r.stderr
    assert "INFO|" not in r.stderr, r.stderr


def test_the_stations_own_config_decides(tmp_path):
    (tmp_path / "lsl_api.cfg").write_text("[log]\nlevel = 0\n")
    r = _open_outlet(tmp_path, tmp_path)
    assert r.returncode == 0 and "opened" in r.stdout, r.stderr
    assert "INFO|" in r.stderr  # liblsl read the station's file, which asks for INFO


def test_which_config_file_liblsl_reads(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("LSLAPICFG", raising=False)
    system = next((p for p in LSL_CONFIGS[2:] if os.path.isfile(p)), None)
    assert lsl_config_file() == (None if system is None else Path(system))
    (tmp_path / "lsl_api").mkdir()
    (tmp_path / "lsl_api" / "lsl_api.cfg").write_text("[log]\nlevel = 0\n")
    assert lsl_config_file() == tmp_path / "lsl_api" / "lsl_api.cfg"
    (tmp_path / "lsl_api.cfg").write_text("")
    assert lsl_config_file() == tmp_path / "lsl_api.cfg"  # the working directory's first
    named = tmp_path / "station.cfg"
    named.write_text("")
    monkeypatch.setenv("LSLAPICFG", str(named))
    assert lsl_config_file() == named

"""The record files are named in one module (issue 31): steptrack.files.records."""

from __future__ import annotations

import re
from pathlib import Path

from steptrack.files import records

ROOT = Path(__file__).resolve().parents[1] / "runtime"


def test_every_record_path_comes_from_records():
    from steptrack.batch.tasks import Formats, Task
    from steptrack.files import outputs
    from steptrack.io import frame_record, tracks
    from steptrack.job import record
    from steptrack.live import snapshot

    out = Path("/d/a.tracks.csv")
    assert record.record_path(out) == Path("/d/a.tracks.csv.partial.json")
    assert tracks.partial_path(out) == Path("/d/a.tracks.csv.partial")
    assert outputs.done_record_path(out) == Path("/d/a.tracks.csv.run.json")
    assert frame_record.record_path(out) == Path("/d/a.tracks.frames.json")
    task = Task(0, "/v/a.mp4", "a", "/d", None, Formats())
    assert (task.record, task.attempts_log) == (
        Path("/d/.batch/a.json"),
        Path("/d/.batch/a.attempts"),
    )
    assert (snapshot.STATE_FILE, records.live_record_path("/d")) == (
        "state.npz",
        Path("/d/live.json"),
    )


def test_no_other_module_spells_a_record_name():
    """The literal names live in files/records.py alone (docs and messages may mention them)."""
    spelled = re.compile(
        r"""["'](\.partial\.json|\.run\.json|\.frames\.json|\.batch|live\.json|"""
        r"""state\.npz|\.partial)["']"""
    )
    hits = [
        f"{p.relative_to(ROOT)}: {m.group(0)}"
        for p in ROOT.rglob("*.py")
        if p.name != "records.py"
        for m in spelled.finditer(p.read_text(encoding="utf-8"))
    ]
    assert hits == []

"""Issue 23, the output rule over every command (property-style).

Every command's output path is made to already hold a user file, a user folder, a symbolic
link to a user file, a FIFO or a null device (``mknod``, where permitted). Each time the
command must exit 2 with one line naming that path, and leave it exactly as it was (type,
bytes, link target, listing). With ``--overwrite`` a steptrack output of the same kind is
replaced (track, boxes, analyze here; eval in test_evaluate.py; train and export in
test_reliability_r3.py). Refusals come before any work, so the inputs are tiny; a FIFO that
a broken command would open blocks, so every case runs under an alarm (conftest).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import steptrack.model.bundle
from steptrack import cli

from .reliability_support import write_clip
from .support import FLY_SLP

CASES = ["user_file", "user_folder", "symlink", "fifo", "device"]
USER = b"the user's own bytes\n"
REAL_LOAD = steptrack.model.bundle.load  # demo tracks with the shipped model
pytestmark = pytest.mark.usefixtures("alarm")  # a FIFO opened for writing blocks


def make_case(path: Path, case: str, folder_output: bool, inner: str = "speed.csv") -> None:
    """Put a user's thing at ``path`` (``inner``: a file name a folder output would write)."""
    if case == "user_file":
        path.write_bytes(USER)
    elif case == "user_folder":
        path.mkdir()
        (path / inner).write_bytes(USER)
        (path / "notes.txt").write_bytes(USER)
    elif case == "symlink":
        target = path.with_name(path.name + ".target")
        if folder_output:
            target.mkdir()
            (target / inner).write_bytes(USER)
        else:
            target.write_bytes(USER)
        path.symlink_to(target)
    elif case == "fifo":
        os.mkfifo(path)
    elif case == "device":
        try:
            os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # like /dev/null
        except (PermissionError, OSError) as e:
            pytest.skip(f"cannot make a device node here ({e})")


def snapshot(path: Path) -> object:
    """Everything a command must not change at ``path``."""
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        target = Path(os.readlink(path))
        target = target if target.is_absolute() else path.parent / target
        return ("link", os.readlink(path), snapshot(target))
    if stat.S_ISDIR(st.st_mode):
        return ("dir", st.st_ino, sorted((p.name, snapshot(p)) for p in path.iterdir()))
    if stat.S_ISREG(st.st_mode):
        return ("file", st.st_ino, path.read_bytes())
    return ("special", stat.S_IFMT(st.st_mode), st.st_ino, st.st_rdev)


def refused(capsys, rc: int, path: Path) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), err
    assert "Traceback" not in err and path.name in lines[0], err
    return lines[0]


def _tracks_csv(tmp_path: Path, clip: Path) -> Path:
    out = tmp_path / "in.tracks.csv"
    assert (
        cli.main(
            [
                "track",
                str(clip),
                "--model",
                "fake",
                "--box",
                "10,20,30,24",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    return out


# command -> (is the output a folder, the inner file name, argv for an output path)
def _argv(command: str, out: Path, tmp_path: Path, clip: Path) -> list[str]:
    if command == "track":
        return [
            "track",
            str(clip),
            "--model",
            "fake",
            "--box",
            "10,20,30,24",
            "--out",
            str(out),
            "--quiet",
        ]
    if command == "track-video-out":
        return [
            "track",
            str(clip),
            "--model",
            "fake",
            "--box",
            "10,20,30,24",
            "--out",
            str(tmp_path / "t.csv"),
            "--video-out",
            str(out),
            "--quiet",
        ]
    if command == "grab":
        return ["grab", str(clip), str(out)]
    if command == "eval":
        return ["eval", str(tmp_path / "no.csv"), str(tmp_path / "no.slp"), "--json", str(out)]
    if command == "boxes":
        return ["boxes", str(FLY_SLP), "--frame", "2400", "--out", str(out)]
    if command == "analyze":
        return ["analyze", str(_tracks_csv(tmp_path, clip)), "--fps", "25", "--out", str(out)]
    if command == "train":
        return ["train", str(tmp_path / "no.slp"), "--out", str(out), "--quiet"]
    if command == "export":
        return ["export", str(tmp_path / "no-run"), str(out), "--quiet"]
    if command == "demo":
        return ["demo", "--out", str(out), "--quiet"]
    if command == "batch":
        videos = tmp_path / "videos"
        videos.mkdir(exist_ok=True)
        write_clip(videos / "v.avi", 4)
        boxes = tmp_path / "b.json"
        boxes.write_text('[{"id": "0", "box": [10, 20, 30, 24]}]')
        return ["batch", str(videos), "--boxes", str(boxes), "--out", str(out), "--quiet"]
    raise AssertionError(command)


FILE_COMMANDS = {"track": "x.csv", "track-video-out": "x.mp4", "eval": "x.json", "boxes": "x.json",
                 "grab": "x.png"}  # fmt: skip
FOLDER_COMMANDS = {
    "analyze": "speed.csv",
    "train": "config.toml",
    "export": "model.txt",
    "demo": "demo.tracks.csv",
    "batch": "v.tracks.csv",
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("command", [*FILE_COMMANDS, *FOLDER_COMMANDS])
def test_an_existing_output_is_refused_and_untouched(
    command, case, fake, clip, tmp_path, capsys, monkeypatch
):
    if command == "batch":
        pytest.importorskip("distributed")
    if command == "demo":
        monkeypatch.setattr(steptrack.model.bundle, "load", REAL_LOAD)
    folder = command in FOLDER_COMMANDS
    out = tmp_path / (FILE_COMMANDS.get(command) or "outdir")
    inner = FOLDER_COMMANDS.get(command, "x")
    argv = _argv(command, out, tmp_path, clip)
    capsys.readouterr()
    make_case(out, case, folder, inner)
    before = snapshot(out)
    rc = cli.main(argv)
    # Commands that write files into a folder claim those files: in a user's folder the
    # line names the one that exists; train and export claim the folder itself.
    inside = case == "user_folder" and command in ("analyze", "demo", "batch")
    line = refused(capsys, rc, out / inner if inside else out)
    assert snapshot(out) == before, line
    if case in ("symlink", "fifo", "device"):
        assert {"symlink": "symbolic link", "fifo": "FIFO", "device": "device"}[case] in line


def test_track_overwrite_replaces_only_its_own_output(fake, clip, tmp_path, capsys):
    out = tmp_path / "t.csv"
    base = [
        "track",
        str(clip),
        "--model",
        "fake",
        "--box",
        "10,20,30,24",
        "--out",
        str(out),
        "--quiet",
    ]
    assert cli.main([*base, "--max-frames", "5"]) == 0
    first = out.read_bytes()
    capsys.readouterr()
    assert cli.main(base) == 2  # exists: refused without --overwrite
    assert "pass --overwrite" in capsys.readouterr().err and out.read_bytes() == first
    assert cli.main([*base, "--overwrite"]) == 0
    assert out.read_bytes() != first and len(out.read_text().splitlines()) == 31  # 30 frames
    # A CSV without its run record is not provably ours: --overwrite refuses it too.
    (tmp_path / "t.csv.run.json").unlink()
    kept = out.read_bytes()
    assert cli.main([*base, "--overwrite"]) == 2
    assert "is not a steptrack tracks CSV" in capsys.readouterr().err
    assert out.read_bytes() == kept


def test_boxes_overwrite_replaces_a_boxes_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    base = ["boxes", str(FLY_SLP), "--out", str(out)]
    assert cli.main([*base, "--frame", "2400"]) == 0
    text = out.read_text()
    assert cli.main([*base, "--frame", "2401"]) == 2
    assert "pass --overwrite" in capsys.readouterr().err and out.read_text() == text
    assert cli.main([*base, "--frame", "2401", "--overwrite"]) == 0
    assert out.read_text() != text and "2401" in out.read_text()


def test_analyze_overwrite_replaces_its_files_and_keeps_the_users(fake, clip, tmp_path, capsys):
    tracks = _tracks_csv(tmp_path, clip)
    out = tmp_path / "an"
    out.mkdir()
    (out / "mine.txt").write_bytes(USER)  # a user file beside: never touched
    argv = ["analyze", str(tracks), "--fps", "25", "--out", str(out)]
    assert cli.main(argv) == 0
    speed = (out / "speed.csv").read_bytes()
    assert cli.main([*argv, "--fps", "50"]) == 2
    assert (out / "speed.csv").read_bytes() == speed
    assert cli.main([*argv, "--fps", "50", "--overwrite"]) == 0
    assert (out / "speed.csv").read_bytes() != speed
    assert (out / "mine.txt").read_bytes() == USER


def test_demo_passes_overwrite_and_resume_to_track(monkeypatch, tmp_path):
    import steptrack.job

    seen = []  # the TrackJob demo runs
    monkeypatch.setattr(steptrack.job, "run", lambda job: seen.append(job))
    assert cli.main(["demo", "--out", str(tmp_path), "--overwrite", "--resume"]) == 0
    assert seen[0].overwrite and seen[0].resume
    assert cli.main(["demo", "--out", str(tmp_path)]) == 0
    assert not seen[1].overwrite and not seen[1].resume

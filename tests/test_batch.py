"""``steptrack batch`` (issue 14): many videos on a real Dask ``LocalCluster``.

Three 24-frame clips are cut at half resolution from the shared fly video into a tmp folder
(MJPG .avi), with both flies' boxes from the labels; a fourth manifest row names a file
that does not exist. The batch outputs are compared byte for byte with single
``steptrack track`` runs of the same clips (the same ``--threads 1``). The fault test starts
its own cluster, kills one of its worker processes by PID while it tracks a clip, and
checks the batch still finishes with identical outputs and the retry in the summary.
Without Dask the command is a one-line error naming ``steptrack[batch]``.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import cv2
import pytest
import steptrack
from steptrack import cli
from steptrack.batch.tasks import Formats, complete, make_tasks, output_stems
from steptrack.batch.videos import Entry, load_entries
from steptrack.errors import InputError
from steptrack.io.tracks import partial_path

from .support import FLY_VIDEO, fly_boxes_xywh

FRAMES = 24
STARTS = (0, 600, 1200)
NAMES = [f"clip{s}" for s in STARTS]


@pytest.fixture(scope="module")
def clips(tmp_path_factory, fly_labels) -> Path:
    """clip<start>.avi + clip<start>.boxes.json per start; manifest.csv with a missing row."""
    d = tmp_path_factory.mktemp("batch_clips")
    cap = cv2.VideoCapture(str(FLY_VIDEO))
    for s in STARTS:
        cap.set(cv2.CAP_PROP_POS_FRAMES, s)
        writer = None
        for _ in range(FRAMES):
            ok, frame = cap.read()
            assert ok
            frame = cv2.resize(frame, (frame.shape[1] // 2, frame.shape[0] // 2),
                               interpolation=cv2.INTER_AREA)  # fmt: skip
            if writer is None:
                writer = cv2.VideoWriter(str(d / f"clip{s}.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                                         25.0, (frame.shape[1], frame.shape[0]))  # fmt: skip
            writer.write(frame)
        writer.release()
        boxes = fly_boxes_xywh(fly_labels, s) / 2
        (d / f"clip{s}.boxes.json").write_text(json.dumps(
            [{"id": f"fly{t}", "box": [round(float(v), 2) for v in b]} for t, b in enumerate(boxes)]
        ))  # fmt: skip
    cap.release()
    rows = [f"clip{s}.avi,clip{s}.boxes.json" for s in STARTS]
    (d / "good.csv").write_text("video,boxes\n" + "\n".join(rows) + "\n")
    (d / "manifest.csv").write_text(
        "video,boxes\n" + "\n".join(rows[:2] + ["missing.avi,clip0.boxes.json"] + rows[2:]) + "\n"
    )
    return d


@pytest.fixture(scope="module")
def reference(clips, tmp_path_factory) -> dict[str, bytes]:
    """The tracks CSV of a single ``steptrack track`` run per clip."""
    d = tmp_path_factory.mktemp("batch_reference")
    out = {}
    for name in NAMES:
        rc = cli.main(["track", str(clips / f"{name}.avi"), "--boxes", str(clips / f"{name}.boxes.json"),
                       "--out", str(d / f"{name}.tracks.csv"), "--threads", "1", "--quiet"])  # fmt: skip
        assert rc == 0
        out[name] = (d / f"{name}.tracks.csv").read_bytes()
    return out


def read_summary(out: Path) -> dict[str, dict[str, str]]:
    with open(out / "summary.csv", newline="", encoding="utf-8") as f:
        return {Path(r["video"]).stem: r for r in csv.DictReader(f)}


def snapshot(out: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p.relative_to(out)): (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(out.rglob("*")) if p.is_file()}  # fmt: skip


@pytest.fixture(scope="module")
def batch(clips, tmp_path_factory):
    """One batch over the manifest on a 2-process LocalCluster: (rc, out, files then)."""
    out = tmp_path_factory.mktemp("batch_out") / "out"
    t0 = time.perf_counter()
    rc = cli.main(["batch", str(clips / "manifest.csv"), "--out", str(out), "--workers", "2",
                   "--threads-per-worker", "1", "--quiet"])  # fmt: skip
    print(f"batch of 4 on 2 workers: {time.perf_counter() - t0:.1f} s")
    return rc, out, snapshot(out)


def test_batch_outputs_equal_single_track_runs_and_the_missing_one_fails(batch, reference):
    rc, out, files = batch
    assert rc == 1  # one video failed
    for name in NAMES:
        assert files[f"{name}.tracks.csv"][1] == reference[name], name
    rows = read_summary(out)
    assert list(rows) == ["clip0", "clip600", "missing", "clip1200"]  # manifest order
    for name in NAMES:
        r = rows[name]
        assert (r["status"], r["frames"], r["targets"], r["attempts"], r["error"]) == (
            "done",
            str(FRAMES),
            "2",
            "1",
            "",
        )
        assert float(r["seconds"]) > 0 and float(r["fps"]) > 0
    miss = rows["missing"]
    assert miss["status"] == "failed" and miss["frames"] == ""
    assert "missing.avi" in miss["error"] and "no such file" in miss["error"], miss["error"]
    left = {n for n in files if not n.startswith(".batch/")}
    assert left == {f"{n}.tracks.csv{s}" for n in NAMES for s in ("", ".run.json")} | {
        "summary.csv"
    }  # no .partial, no lock; each CSV keeps its run record (issue 23)


def test_resume_redoes_nothing(batch, clips):
    _, out, _ = batch
    before = snapshot(out)
    rc = cli.main(["batch", str(clips / "manifest.csv"), "--out", str(out), "--workers", "1",
                   "--resume", "--quiet"])  # fmt: skip
    assert rc == 1  # the missing video is tried again, and fails again
    after = snapshot(out)
    for name in NAMES:  # outputs, records and attempt logs untouched
        for f in (f"{name}.tracks.csv", f".batch/{name}.json", f".batch/{name}.attempts"):
            assert after[f] == before[f], f
    rows = read_summary(out)
    assert [rows[n]["status"] for n in NAMES] == ["skipped"] * 3
    assert all(rows[n]["frames"] == str(FRAMES) for n in NAMES)
    assert rows["missing"]["status"] == "failed"


def test_the_record_resume_compares_names_the_inputs(clips, tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"video,boxes,max_frames\n{clips / 'clip600.avi'},"
                        f"{clips / 'clip600.boxes.json'},10\n")  # fmt: skip
    rc = cli.main(["batch", str(manifest), "--out", str(tmp_path / "o"), "--workers", "1",
                   "--threads-per-worker", "1", "--quiet"])  # fmt: skip
    assert rc == 0
    (entry,) = load_entries(manifest)
    (task,) = make_tasks([entry], tmp_path / "o", Formats(), 1)
    assert complete(task) is not None
    (longer,) = make_tasks([replace(entry, max_frames=12)], tmp_path / "o", Formats(), 1)
    assert complete(longer) is None  # another frame range: not the same run
    (dlc,) = make_tasks([entry], tmp_path / "o", Formats(dlc="csv"), 1)
    assert complete(dlc) is None  # an output this batch asks for is missing


def test_resume_tracks_again_when_a_graph_file_changed(clips, tmp_path):
    """Issue 31: batch --resume compares the model as the job's run record names it (its
    manifest and graphs hashed), not model.json alone: a bundle whose frame.onnx changed is
    another model, so its video is not skipped: ``--resume`` alone refuses its stale output
    (the output rule), ``--resume --overwrite`` tracks it again."""
    import shutil

    from steptrack.model.bundle import load as load_bundle

    shipped = load_bundle("flies").path
    bundle = tmp_path / "flies_copy"
    shutil.copytree(shipped, bundle)
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"video,boxes,model,max_frames\n{clips / 'clip600.avi'},"
                        f"{clips / 'clip600.boxes.json'},{bundle},3\n")  # fmt: skip
    out = tmp_path / "o"
    args = ["batch", str(manifest), "--out", str(out), "--workers", "1",
            "--threads-per-worker", "1", "--quiet"]  # fmt: skip
    assert cli.main(args) == 0
    assert cli.main([*args, "--resume"]) == 0
    assert read_summary(out)["clip600"]["status"] == "skipped"  # nothing changed
    # An unknown protobuf field (number 1000, 1 byte long) at the end of the ModelProto:
    # other graph bytes, the same graph to onnxruntime; model.json is untouched.
    with open(bundle / "frame.onnx", "ab") as f:
        f.write(bytes([0xC2, 0x3E, 0x01]) + b"x")
    before = (out / "clip600.tracks.csv").stat().st_mtime_ns
    assert cli.main([*args, "--resume"]) == 2  # not skipped: its output is refused as stale
    assert read_summary(out)["clip600"]["status"] == "skipped"  # (the batch changed nothing)
    assert cli.main([*args, "--resume", "--overwrite"]) == 0  # current ones skipped, it redone
    assert (out / "clip600.tracks.csv").stat().st_mtime_ns != before
    row = read_summary(out)["clip600"]
    assert (row["status"], row["frames"], row["attempts"]) == ("done", "3", "1"), row
    run_record = json.loads((out / "clip600.tracks.csv.run.json").read_text())
    fingerprint = json.loads(
        json.loads((out / ".batch" / "clip600.json").read_text())["fingerprint"]
    )
    assert fingerprint["model"] == run_record["model"]  # one identity of the model


def test_one_process_loads_the_model_once_and_reuse_changes_nothing(clips, reference, tmp_path):
    from steptrack.batch import worker
    from steptrack.model.session import RunnerCache

    entries = load_entries(clips / "good.csv")
    (tmp_path / ".batch").mkdir()
    tasks = make_tasks(entries, tmp_path, Formats(), 1)
    assert all(isinstance(t.job, steptrack.TrackJob) for t in tasks)  # no argv round trip
    runners = RunnerCache()
    results = [worker.run_task(t, runners) for t in tasks]
    assert [r["status"] for r in results] == ["done"] * 3
    assert [r["model_loaded"] for r in results] == [True, False, False]
    for name in NAMES:
        assert (tmp_path / f"{name}.tracks.csv").read_bytes() == reference[name], name


def test_a_killed_worker_is_retried_and_the_outputs_are_identical(clips, reference, tmp_path):
    import dask
    import distributed

    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 2}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=50,
                                           scheduler_kwargs={"dashboard_address": ":0"})  # fmt: skip
    with cluster, distributed.Client(cluster) as client:
        pids = set(client.run(os.getpid).values())
        assert len(pids) == 2
        proc = subprocess.Popen(
            [sys.executable, "-m", "steptrack.cli", "batch", str(clips / "good.csv"), "--out",
             str(out), "--scheduler", cluster.scheduler_address, "--threads-per-worker", "1",
             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        killed = None
        deadline = time.time() + 120
        while killed is None and time.time() < deadline and proc.poll() is None:
            for pid in pids:  # stopped while we look: what we see is still so at the kill
                os.kill(pid, signal.SIGSTOP)
            for name in NAMES:
                log = out / ".batch" / f"{name}.attempts"
                lines = log.read_text().split() if log.is_file() else []
                part = partial_path(out / f"{name}.tracks.csv")
                if (
                    lines
                    and int(lines[0]) in pids
                    and part.exists()
                    and not (out / ".batch" / f"{name}.json").exists()
                ):  # rows streaming
                    killed = (name, int(lines[0]))
                    os.kill(killed[1], signal.SIGKILL)
                    break
            for pid in pids:
                if killed is None or pid != killed[1]:
                    os.kill(pid, signal.SIGCONT)
            time.sleep(0.005)
        stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, stderr
    assert proc.returncode == 0, stderr
    name, pid = killed
    for n in NAMES:
        assert (out / f"{n}.tracks.csv").read_bytes() == reference[n], n
    rows = read_summary(out)
    assert rows[name]["status"] == "done" and rows[name]["attempts"] == "2", rows[name]
    tries = (out / ".batch" / f"{name}.attempts").read_text().split("\n")
    assert int(tries[0].split()[0]) == pid and int(tries[1].split()[0]) != pid
    assert all(rows[n]["attempts"] == "1" for n in NAMES if n != name)
    left = {p.name for p in out.iterdir() if p.is_file()}
    assert left == {f"{n}.tracks.csv{s}" for n in NAMES for s in ("", ".run.json")} | {
        "summary.csv"
    }  # no .partial, no lock; each CSV keeps its run record (issue 23)


# -- without the extra; import cost ------------------------------------------------------------

BLOCK_DASK = textwrap.dedent(
    """
    import sys

    class _NoDask:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("dask", "distributed"):
                raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, _NoDask())
    """
)


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=cwd)  # fmt: skip


def test_batch_without_the_extra_is_a_one_line_error(clips, tmp_path):
    r = _python(BLOCK_DASK + textwrap.dedent(
        f"""
        import contextlib, io
        from steptrack import cli
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                cli.main(["batch", "--help"])
            except SystemExit as e:
                assert e.code == 0
        sys.exit(cli.main(["batch", {str(clips / "manifest.csv")!r}, "--out", "o"]))
        """
    ), tmp_path)  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), r.stderr
    assert "pip install 'steptrack[batch]'" in lines[0]
    assert not (tmp_path / "o").exists()


def test_import_steptrack_imports_no_dask(tmp_path):
    r = _python(textwrap.dedent(
        """
        import sys
        import steptrack, steptrack.cli, steptrack.cli.batch, steptrack.cli.track
        import steptrack.batch, steptrack.batch.videos, steptrack.batch.tasks
        import steptrack.batch.worker
        bad = sorted(m for m in sys.modules if m.split(".")[0] in ("dask", "distributed"))
        print("DASK", bad)
        """
    ), tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "DASK []" in r.stdout


# -- the manifest --------------------------------------------------------------------------------


def test_manifest_paths_defaults_and_errors(tmp_path):
    (tmp_path / "v").mkdir()
    for n in ("a.mp4", "b.avi", "notes.txt"):
        (tmp_path / "v" / n).write_bytes(b"")
    m = tmp_path / "v" / "m.csv"
    m.write_text("video,boxes,init,targets,max_frames\na.mp4,a.json,,,\nsub/b.avi,,auto,3,50\n"
                 "c.mp4,,,,\n")  # fmt: skip
    a, b, c = load_entries(m, Entry(Path(), init="auto", targets=2, max_frames=9))
    assert a.video == tmp_path / "v" / "a.mp4" and a.boxes == tmp_path / "v" / "a.json"
    assert (a.init, a.targets, a.max_frames) == (None, None, 9)
    assert b.video == tmp_path / "v" / "sub" / "b.avi" and (b.init, b.targets, b.max_frames) == (
        "auto",
        3,
        50,
    )
    assert (c.init, c.targets, c.boxes) == ("auto", 2, None)
    folder = load_entries(tmp_path / "v", Entry(Path(), init="auto", targets=1))
    assert [e.video.name for e in folder] == ["a.mp4", "b.avi"]
    pattern = load_entries(str(tmp_path / "v" / "*.mp4"), Entry(Path(), init="auto", targets=1))
    assert [e.video.name for e in pattern] == ["a.mp4"]
    bad = {
        "video,colour\na.mp4,red\n": "unknown column 'colour'",
        "file\na.mp4\n": "needs a header with a 'video' column",
        "video,init\na.mp4,manual\n": "init must be 'auto'",
        "video,max_frames\na.mp4,0\n": "max_frames must be >= 1",
        "video\na.mp4\n": "no targets",
        "video,init\na.mp4,auto\n": "init=auto needs targets",
        "video,boxes,init,targets\na.mp4,b.json,auto,2\n": "not both",
    }
    for text, words in bad.items():
        m.write_text(text)
        with pytest.raises(InputError, match=words):
            load_entries(m)
    assert output_stems([Path("/x/a.mp4"), Path("/y/a.avi"), Path("/z/a-2.mp4"), Path("/w/a.mp4")]
                        ) == ["a", "a-2", "a-2-2", "a-3"]  # fmt: skip

"""``steptrack live`` options: bad input is one line and exit status 2, before any output."""

from __future__ import annotations

import pytest
from steptrack.cli import main
from steptrack.cli.live import parse_duration
from steptrack.errors import InputError
from steptrack.live.status import parse_serve

from .live_support import BOXES, CLIP


def test_durations_and_serve_addresses():
    assert parse_duration("90", "--duration") == 90.0
    assert parse_duration("1.5h", "--segment") == 5400.0
    assert parse_duration("5m", "--segment") == 300.0
    for bad in ("0s", "-1h", "soon", "5 parsecs"):
        with pytest.raises(InputError, match="--segment"):
            parse_duration(bad, "--segment")
    assert parse_serve("8080") == ("127.0.0.1", 8080)  # local unless a host is given
    assert parse_serve("0.0.0.0:8080") == ("0.0.0.0", 8080)
    assert parse_serve("[::1]:8080") == ("::1", 8080)
    with pytest.raises(InputError):
        parse_serve("localhost:http")


@pytest.mark.parametrize("args, message", [
    ([str(CLIP), "--out", "{out}"], "give one of --box, --boxes or --init auto"),
    ([str(CLIP), "--boxes", str(BOXES), "--out", "{out}", "--publish", "tcp://1.2.3.4:5"],
     "udp://HOST:PORT"),
    ([str(CLIP), "--boxes", str(BOXES), "--out", "{out}", "--segment", "never"], "--segment"),
    (["rtsp://127.0.0.1:9/none", "--boxes", str(BOXES), "--out", "{out}", "--realtime"],
     "--realtime paces a video file"),
    ([str(CLIP), "--resume", "--out", "{out}"], "no live.json"),
    (["/no/such/clip.mp4", "--boxes", str(BOXES), "--out", "{out}"], "cannot open"),
    ([str(CLIP), "--boxes", str(BOXES), "--out", "{out}", "--processor", "nope:X"],
     "--processor nope:X"),
])  # fmt: skip
def test_bad_input_is_one_line_and_status_2(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    rc = main(["live", *[a.replace("{out}", str(out)) for a in args], "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert not list(out.glob("*.tracks.csv*"))


def test_a_second_run_on_the_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "live.json").write_text('{"record": 1, "ids": ["0"], "segments": []}')
    (out / "state.npz").write_bytes(b"a snapshot")  # a run that tracked: not taken over
    rc = main(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(out), "--quiet"])
    assert rc == 2 and "--resume to continue it" in capsys.readouterr().err
    (out / "live.json").write_text("{}")  # not a live run record: a user's file, refused
    rc = main(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(out), "--quiet"])
    assert rc == 2 and "not a steptrack live run record" in capsys.readouterr().err
    assert (out / "live.json").read_text() == "{}"


def test_boxes_off_the_frame_fail_without_leaving_a_run(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["live", str(CLIP), "--box", "5000,5000,10,10", "--out", str(out), "--quiet"])
    assert rc == 2 and "outside" in capsys.readouterr().err
    assert not (out / "live.json").exists() and not list(out.glob("*.tracks.csv*"))


def test_live_imports_without_torch():
    from .test_import_no_torch import _run

    r = _run("""
        import steptrack.live, steptrack.live.run, steptrack.live.status, steptrack.cli.live
        bad = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
        assert not bad, bad
        print("OK")
        """)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr


def test_one_command_line_starts_then_resumes(tmp_path, capsys):
    """``--resume --boxes``: boxes when the folder has no run, the snapshot when it has one
    (a service manager restarts the same command)."""
    from steptrack.io.tracks_read import read_tracks

    out = tmp_path / "run"
    cmd = ["live", str(CLIP), "--realtime", "--boxes", str(BOXES), "--resume", "--out",
           str(out), "--duration", "1.5s", "--quiet"]  # fmt: skip
    assert main(cmd) == 0
    first = sorted(out.glob("*.tracks.csv"))
    assert len(first) == 1 and "resuming" not in capsys.readouterr().err
    assert main(cmd) == 0
    segs = sorted(out.glob("*.tracks.csv"))
    assert len(segs) == 2
    a, b = read_tracks(segs[0]), read_tracks(segs[1])
    assert a.target_ids == b.target_ids == ["fly0", "fly1"]
    assert int(b.frames[0]) == int(a.frames[-1]) + 1  # numbers go on


def test_tracker_options_are_track_s_and_reach_the_tracker(tmp_path):
    """``steptrack live`` takes the tracker options ``steptrack track`` takes (the same
    declarations), and they reach the built tracker's config and the segments."""
    from steptrack.cli import build_parser
    from steptrack.cli.live import options_from
    from steptrack.live.run import _discard, build
    from steptrack.tracker_config import TrackerConfig, settings

    parser = build_parser(["live"])
    live = next(a for a in parser._actions if a.dest == "command").choices["live"]
    opts = {a.dest: a for a in live._actions}
    for name, s in settings().items():
        if s.cli and name != "threads":  # (live's --threads is its own: the runner's)
            assert opts[name].help == s.help, name
            flag = "--" + name.replace("_", "-")
            negated = ["--no-" + flag[2:]] if s.kind is bool else []  # a switch: both ways
            assert opts[name].option_strings == [flag, *negated]
    out = tmp_path / "run"
    out.mkdir()
    args = parser.parse_args(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(out),
                              "--tau", "0.45", "--min-update-interval", "3", "--pcutoff",
                              "0.2", "--quiet"])  # fmt: skip
    options = options_from(args)
    assert options.settings == {"tau": 0.45, "min_update_interval": 3, "pcutoff": 0.2}
    built = build(options)
    try:
        cfg = built.tracker.config
        assert (cfg.tau, cfg.min_update_interval, cfg.pcutoff) == (0.45, 3, 0.2)
        assert built.segments.pcutoff == 0.2
    finally:
        _discard(built)
    plain = build(
        options_from(
            parser.parse_args(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(out)])
        )
    )
    try:  # none given: the bundle's
        assert plain.tracker.config == TrackerConfig.from_spec(plain.bundle.spec)
    finally:
        _discard(plain)


def test_a_bad_tracker_option_is_named_as_the_option(tmp_path, capsys):
    from steptrack.live import LiveOptions

    out = tmp_path / "run"
    rc = main(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(out), "--tau", "2"])
    assert rc == 2
    assert "--tau must be between 0 and 1 (exclusive), got 2.0" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(InputError, match="unknown tracker setting bogus"):
        LiveOptions(source=str(CLIP), out_dir=out, settings={"bogus": 1})
    with pytest.raises(InputError, match="LiveOptions.threads"):
        LiveOptions(source=str(CLIP), out_dir=out, settings={"threads": 1})

"""benchmarks/rigs_render.py and rigs.py: renderings map the labels with the pixels, are
deterministic and cached; the one-animal count; the benchmark runs end to end on a few frames."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from steptrack.tracking.rescale import rescale_points

from .support import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from rigs import one_animal_frames  # noqa: E402
from rigs_render import Rendering, by_name, degrade, frames_of, render  # noqa: E402

W, H = 160, 120


def _dot_frame(x: int, y: int) -> np.ndarray:
    img = np.full((H, W, 3), 30, np.uint8)
    cv2.circle(img, (x, y), 6, (220, 220, 220), -1)
    return img


def _centroid(img: np.ndarray) -> np.ndarray:
    g = np.clip(img[..., 0].astype(np.float64) - 60.0, 0.0, None)  # the dot, not the noise
    yy, xx = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    return np.array([(g * xx).sum(), (g * yy).sum()]) / g.sum()


@pytest.mark.parametrize("scale", [0.5, 0.375])
def test_a_downscaled_point_lands_where_the_labels_are_mapped(scale):
    r = Rendering("s", scale=scale)
    out = degrade(_dot_frame(70, 50), r, 0)
    assert out.shape[:2] == (round(H * scale / 2) * 2, round(W * scale / 2) * 2)
    ratio = np.array([out.shape[1] / W, out.shape[0] / H])
    want = rescale_points(_centroid(_dot_frame(70, 50)), ratio)
    np.testing.assert_allclose(_centroid(out), want, atol=0.05)


def test_degradations_are_deterministic_and_do_what_they_say():
    f = _dot_frame(70, 50)
    noisy = Rendering("n", noise=8.0)
    a, b = degrade(f, noisy, 3), degrade(f, noisy, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, degrade(f, noisy, 4))  # seeded by the frame index
    assert 6.0 < float(np.std(a[:20, :20].astype(float) - 30)) < 10.0
    assert (a[..., 0] == a[..., 2]).all()  # grey stays grey
    low = degrade(f, Rendering("c", contrast=0.5), 0).astype(float)
    assert low.std() == pytest.approx(0.5 * f.astype(float).std(), rel=0.02)
    assert low.mean() == pytest.approx(f.astype(float).mean(), abs=1.0)
    blurred = degrade(f, Rendering("b", blur=1.5), 0)

    def edge(img):
        return np.abs(np.diff(img[..., 0].astype(float), axis=1)).max()

    assert edge(blurred) < 0.6 * edge(f) and float(blurred.sum()) == pytest.approx(
        float(f.sum()), rel=0.01
    )


def test_rendering_names_and_checks():
    assert [r.name for r in by_name(["clean", "x0.5_jpeg50"])] == ["clean", "x0.5_jpeg50"]
    with pytest.raises(ValueError, match="unknown rendering 'x9'"):
        by_name(["x9"])
    with pytest.raises(ValueError, match="not both"):
        Rendering("bad", jpeg=50, h264_crf=30)
    assert Rendering("clean").clean and not Rendering("j", jpeg=50).clean
    assert Rendering("x", scale=0.375, blur=1.0, jpeg=25).describe() == "0.375x, blur 1, JPEG 25"


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "dots.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    if not vw.isOpened():
        pytest.skip("no MJPG video writer")
    for i in range(8):
        vw.write(_dot_frame(40 + 5 * i, 50))
    vw.release()
    return path


@pytest.mark.parametrize(
    "r",
    [
        Rendering("j", scale=0.5, jpeg=25),
        Rendering("h", scale=0.5, h264_crf=35),
        Rendering("p", noise=4.0),
    ],
)
def test_render_caches_the_encoded_frames_and_reads_them_back(tmp_path, video, r):
    frames = range(2, 7)
    folder = render(r, video, frames, tmp_path / "cache")
    stamp = (folder / "recipe.json").stat().st_mtime_ns
    got = list(frames_of(r, video, frames, tmp_path / "cache"))
    assert (folder / "recipe.json").stat().st_mtime_ns == stamp  # reused, not rendered again
    assert len(got) == 5 and got[0].shape == (*reversed(r.size(W, H)), 3)
    # the dot moves 5 source pixels a frame: the rendered dot follows, scaled
    xs = [_centroid(g)[0] for g in got]
    np.testing.assert_allclose(np.diff(xs), 5 * r.scale, atol=0.5)
    # another frame range is another cache entry
    assert render(r, video, range(0, 3), tmp_path / "cache") != folder


def test_one_animal_frames_counts_both_targets_nearest_one_fly():
    gt = np.array([[[0, 0, 10, 10], [50, 0, 60, 10]]] * 3, dtype=float)  # (F, G, 4)
    ok = gt.copy()
    both = gt.copy()
    both[1, 1] = [2, 0, 12, 10]  # frame 1: target 1 sits on fly 0
    both[2, 0] = np.nan  # frame 2: target 0 has no box, not counted
    assert one_animal_frames(ok, gt) == 0
    assert one_animal_frames(both, gt) == 1


def test_rigs_benchmark_runs_and_writes_its_table(tmp_path):
    out = tmp_path / "rigs.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "rigs.py"),
            "--renderings",
            "clean",
            "x0.5_jpeg50",
            "--frames",
            "4",
            "--quiet",
            "--cache",
            str(tmp_path / "cache"),
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(out.read_text())
    rows = {row["rendering"]: row for row in d["results"]}
    assert rows["x0.5_jpeg50"]["size"] == [512, 512] and d["frames"] == [2400, 2404]
    assert rows["x0.5_jpeg50"]["fly_length_px"] == pytest.approx(
        rows["clean"]["fly_length_px"] / 2, rel=0.02
    )
    assert 0 <= rows["clean"]["pdj@0.05"] <= 1 and "| x0.5_jpeg50" in r.stdout
    assert 0 <= rows["clean"]["idf1"] <= 1 and rows["clean"]["id_switches"] >= 0
    assert "| idf1 |" in r.stdout.splitlines()[0]


def test_a_table_of_results_without_idf1_has_no_idf1_column():
    from rigs import table

    old = {
        "rendering": "clean",
        "description": "source frames",
        "size": [4, 4],
        "fly_length_px": 7.0,
        "pdj@0.05": 0.5,
        "oks": 0.5,
        "swap_frames": 0,
        "one_animal": 0,
        "lost_frames": 0,
        "contested_frames": 0,
    }
    assert "idf1" not in table([old])
    new = {**old, "rendering": "blur", "idf1": 0.75}
    lines = table([old, new]).splitlines()
    assert "| idf1 |" in lines[0] and "| 0 | - | 0 |" in lines[2] and "| 0.750 |" in lines[3]


def test_merge_joins_single_rendering_runs_in_table_order(tmp_path):
    from rigs import merge

    def run(name, **kw):
        d = {
            "model": "m",
            "split": "validation",
            "frames": [2400, 3000],
            "drift_rule": True,
            "results": [{"rendering": name}],
            **kw,
        }
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(d))
        return str(path)

    m = merge([run("x0.375"), run("clean"), run("x0.5_jpeg50")])
    assert [r["rendering"] for r in m["results"]] == ["clean", "x0.5_jpeg50", "x0.375"]
    with pytest.raises(ValueError, match="another drift_rule"):
        merge([run("clean"), run("x0.375", drift_rule=False)])


def test_the_docs_table_is_the_results_files():
    from rigs import DEFAULT_JSON, DOC_BEGIN, DOC_END, table

    rows = json.loads(DEFAULT_JSON.read_text())["results"]
    page = (ROOT / "docs" / "rigs.md").read_text()
    assert page[page.index(DOC_BEGIN) + len(DOC_BEGIN) : page.index(DOC_END)].strip() == table(rows)

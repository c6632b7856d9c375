"""Train/test splits by source name, and what a DeepLabCut config.yaml says (no torch)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from steptrack.labels.dlc_labels import find_dlc_config, read_dlc_project
from steptrack.labels.readers import read_labels
from steptrack.labels.split import (
    Split,
    SplitIndex,
    make_split,
    names_match,
    read_split,
    source_names,
    write_split,
)

from .support import OPENFIELD


def test_dlc_fraction_split_is_seeded_disjoint_and_complete():
    keys = [(f"img{i:04d}.png", 0) for i in range(116)]
    a = make_split(keys, rule="dlc_training_fraction", fraction=0.95, seed=0)
    assert (len(a.train), len(a.test)) == (110, 6)
    assert not set(a.train) & set(a.test) and set(a.train) | set(a.test) == set(keys)
    assert make_split(keys, rule="dlc_training_fraction", fraction=0.95, seed=0) == a
    assert make_split(keys, rule="dlc_training_fraction", fraction=0.95, seed=1).test != a.test
    one_each = make_split(keys[:2], rule="by_image", fraction=0.99)
    assert len(one_each.train) == len(one_each.test) == 1


def test_frame_range_split_keeps_test_frames_after_train_frames():
    keys = [("v.mp4", f) for f in range(100)] + [("w.mp4", f) for f in range(10, 20)]
    s = make_split(keys, rule="frame_range", fraction=0.8)
    for src in ("v.mp4", "w.mp4"):
        tr = [f for s_, f in s.train if s_ == src]
        te = [f for s_, f in s.test if s_ == src]
        assert max(tr) < min(te)
    assert s.extra["ranges"]["v.mp4"] == {"train": [0, 80], "test": [80, 100]}
    compact = Split.from_dict(json.loads(json.dumps(s.to_dict(compact=True))))
    assert set(compact.train) == set(s.train) and set(compact.test) == set(s.test)


def test_names_match_by_trailing_components(tmp_path):
    assert names_match("m4s1/img0003.png", "/data/copy/m4s1/img0003.png")
    assert names_match("img0003.png", "/x/m4s1/img0003.png")
    assert not names_match("m4s2/img0003.png", "/x/m4s1/img0003.png")
    names = source_names(["/d/a/x.png", "/d/b/x.png"])
    assert names == {"/d/a/x.png": "a/x.png", "/d/b/x.png": "b/x.png"}
    s = Split((("a/x.png", 0),), (("b/x.png", 0),))
    idx = SplitIndex(s)
    assert idx.side("/else/a/x.png", 0) == "train" and idx.side("/else/b/x.png", 0) == "test"
    assert idx.side("/else/c/x.png", 0) is None
    write_split(s, tmp_path / "split.json")
    assert read_split(tmp_path / "split.json") == s


@pytest.mark.usefixtures("shared_data")
def test_dlc_project_config():
    cfg = find_dlc_config(OPENFIELD / "labeled-data" / "m4s1" / "CollectedData_Pranav.csv")
    assert cfg == (OPENFIELD / "config.yaml").resolve()
    assert find_dlc_config(OPENFIELD) == cfg
    p = read_dlc_project(cfg)
    assert p.bodyparts == ("snout", "leftear", "rightear", "tailbase")
    assert p.training_fraction == 0.95 and p.pcutoff == 0.4 and not p.multianimal
    data = read_labels(OPENFIELD)
    assert len(data.frames) == 116 and data.keypoint_names == p.bodyparts
    names = source_names(lf.source for lf in data.frames)
    assert sorted(names.values())[:2] == ["img0000.png", "img0001.png"]
    assert np.isfinite(data.frames[0].instances[0].keypoints).all()

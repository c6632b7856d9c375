"""model.json: one CropGeometry, written as a "geometry" object; old flat manifests load."""

from __future__ import annotations

import dataclasses
import json

import pytest
from steptrack.errors import BundleError
from steptrack.model.spec import BoxRule, CropGeometry, ModelSpec

from .support import ROOT

FLIES = ROOT / "models" / "flies" / "model.json"


OLD_FLIES = ROOT / "tests" / "assets" / "flies_v2_model.json"  # format 1, flat keys


def test_old_flat_manifest_loads_into_geometry():
    d = json.loads(OLD_FLIES.read_text())
    assert "geometry" not in d and "crop_size" in d and d["format_version"] == 1
    spec = ModelSpec.load(OLD_FLIES)
    g = spec.geometry
    assert (g.crop_size, g.stride, g.search_area_factor, g.sigma_cells) == (
        d["crop_size"],
        d["stride"],
        d["search_area_factor"],
        d["sigma_cells"],
    )
    assert (g.pad_frac, g.min_pad_px) == (d["box_rule"]["pad_frac"], d["box_rule"]["min_pad_px"])
    assert g.kp_stride == g.stride and g.gmsp_upsample == 2  # defaults for old manifests
    # the flat names still read through
    assert (spec.crop_size, spec.stride, spec.feature_size) == (224, 16, 14)
    assert spec.box_rule == BoxRule(d["box_rule"]["pad_frac"], d["box_rule"]["min_pad_px"])


def test_manifest_round_trip_writes_one_geometry_object():
    spec = ModelSpec.load(FLIES)
    spec = dataclasses.replace(spec, geometry=dataclasses.replace(spec.geometry, kp_stride=8))
    d = json.loads(spec.to_json())
    assert d["geometry"]["kp_stride"] == 8 and d["geometry"]["pad_frac"] == 0.1
    assert not {"crop_size", "stride", "box_rule", "sigma_cells"} & set(d)
    again = ModelSpec.from_dict(d)
    assert again == spec
    assert again.geometry.kp_feature_size == spec.geometry.crop_size // 8 and again.kp_stride == 8


def test_constructor_takes_the_geometry_and_the_v1_manifest_keys_still_read():
    geo = CropGeometry(192, 16, 2.5, 0.8, 2, 0.2, 4.0, 16)
    spec = ModelSpec(name="m", keypoints=["a", "b"], skeleton=[[0, 1]], geometry=geo)
    assert spec.keypoints == ("a", "b") and spec.skeleton == ((0, 1),)  # lists -> tuples
    with pytest.raises(TypeError):
        ModelSpec(name="m", keypoints=("a",), crop_size=192)  # the flat path is gone
    # a format-1 manifest carries the geometry as flat keys and a box_rule object
    d = {k: v for k, v in json.loads(spec.to_json()).items() if k != "geometry"}
    flat = {
        "crop_size": 192,
        "stride": 16,
        "search_area_factor": 2.5,
        "sigma_cells": 0.8,
        "gmsp_upsample": 2,
        "kp_stride": 16,
        "box_rule": {"pad_frac": 0.2, "min_pad_px": 4.0},
    }
    again = ModelSpec.from_dict({**d, **flat, "format_version": 1})
    assert again.geometry == geo and again.box_rule == BoxRule(0.2, 4.0)
    assert dataclasses.replace(spec, min_update_interval=3).geometry == spec.geometry


def test_geometry_and_flat_keys_must_agree():
    d = json.loads(ModelSpec.load(FLIES).to_json())
    ModelSpec.from_dict({**d, "crop_size": d["geometry"]["crop_size"]})  # same value: fine
    with pytest.raises(BundleError, match="disagree"):
        ModelSpec.from_dict({**d, "crop_size": d["geometry"]["crop_size"] + 32})
    with pytest.raises(BundleError, match="disagree"):
        ModelSpec.from_dict({**d, "box_rule": {"pad_frac": 0.3, "min_pad_px": 8.0}})


@pytest.mark.parametrize(
    "geometry,words",
    [
        ({"crop": 224}, "unknown keys"),
        ({"crop_size": 224, "stride": 15}, "multiple of stride"),
        ({"kp_stride": 32}, "kp_stride 32 must divide stride 16"),
        ({"kp_stride": 6}, "kp_stride 6"),
        ({"stride": 0}, "positive integer"),
        ({"search_area_factor": -1.0}, "positive"),
    ],
)
def test_bad_geometry_is_a_bundle_error(geometry, words):
    d = json.loads(ModelSpec.load(FLIES).to_json())
    with pytest.raises(BundleError, match=words):
        ModelSpec.from_dict({**d, "geometry": geometry})


def test_other_unknown_keys_still_rejected():
    d = json.loads(FLIES.read_text())
    with pytest.raises(BundleError, match="unknown keys"):
        ModelSpec.from_dict({**d, "crop_sise": 224})
    with pytest.raises(BundleError, match="bad crop geometry"):
        ModelSpec.from_dict({**d, "box_rule": {"pad": 0.1}})

"""NetConfig.trained_crop: the same weights at a smaller crop keep their pixel meaning (issue 22).

With trained_crop = T at crop S (same pixel scale), the graph rescales LTRB and keypoint
offsets (normalised by the crop size) by T / S, reads memory box maps divided by it, and
gives the cells the positions of the centre cells of the T-crop grid.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from steptrack.errors import ConfigError
from steptrack.export.config import config_from_dict
from steptrack.export.network import NetConfig, StepNet
from steptrack.export.transformer import sine_position_encoding

SMALL = NetConfig(
    num_keypoints=3,
    crop_size=48,
    stride=16,
    d_model=32,
    num_heads=4,
    num_layers=1,
    ffn_dim=64,
    tower_width=16,
    omra_map_width=8,
    gmsp_width=16,
    kp_stride=8,
    backbone="lite0",
)


def test_positions_are_the_centre_cells_of_the_trained_grid():
    big = sine_position_encoding(32, 5, 5).reshape(5, 5, 32)
    centre = sine_position_encoding(32, 3, 3, grid=5).reshape(3, 3, 32)
    torch.testing.assert_close(centre, big[1:4, 1:4], rtol=0, atol=1e-6)
    torch.testing.assert_close(
        sine_position_encoding(32, 3, 3, grid=3), sine_position_encoding(32, 3, 3)
    )


def test_ltrb_and_offsets_rescaled_and_memory_boxes_read_back():
    torch.manual_seed(0)
    adapted = StepNet(dataclasses.replace(SMALL, trained_crop=80), pretrained=False).eval()
    plain = StepNet(SMALL, pretrained=False).eval()
    plain.load_state_dict(adapted.state_dict())
    plain.pos = adapted.pos.clone()  # positions compared in the test above
    r = 80 / 48
    g = torch.Generator().manual_seed(1)
    mem = torch.randint(0, 256, (2, 2, 48, 48, 3), generator=g, dtype=torch.uint8)
    test = torch.randint(0, 256, (2, 48, 48, 3), generator=g, dtype=torch.uint8)
    bom = torch.rand(2, 2, 4, 3, 3, generator=g) * 0.5
    bgm = torch.rand(2, 2, 3, 3, generator=g)
    with torch.no_grad():
        a = adapted(mem, bom, bgm, test)
        b = plain(mem, bom / r, bgm, test)
    for k in ("bgm", "kgm"):
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a["ltrb"], b["ltrb"] * r, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a["kom"], b["kom"] * r, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("bad", [32, 200])
def test_trained_crop_checked(bad):
    with pytest.raises(ConfigError, match="trained_crop"):
        config_from_dict(
            {"model": {"crop_size": 192, "trained_crop": bad}, "sampler": {"crop_size": 192}}
        )

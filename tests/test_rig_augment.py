"""Other-rig renderings (issue 24): what each degradation does, and that it stays optional."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from steptrack.export.augment import RigRendering, draw_combined_rig, draw_rig, render_rig
from steptrack.export.frame_cache import FrameStore
from steptrack.export.sampler import SamplerConfig, SequenceSampler

from .test_data import dot_data


def _crop(seed=0, s=96):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 256, (s, s, 3), dtype=np.uint8), (0, 0), 1.0)
    cv2.circle(img, (40, 50), 9, (250, 250, 250), -1)
    return img


def test_identity_rig_keeps_the_crop():
    c = _crop()
    assert np.array_equal(render_rig(c, RigRendering(), np.random.default_rng(0)), c)


def test_low_resolution_is_area_down_then_bilinear_up():
    c = _crop()
    got = render_rig(c, RigRendering(scale=0.375), np.random.default_rng(0))
    small = cv2.resize(c, (36, 36), interpolation=cv2.INTER_AREA)
    want = cv2.resize(small, (96, 96), interpolation=cv2.INTER_LINEAR)
    assert np.array_equal(got, want)
    # fine detail is gone: the high-frequency energy of the crop drops
    lap = lambda x: np.abs(cv2.Laplacian(x.astype(np.float32), cv2.CV_32F)).mean()  # noqa: E731
    assert lap(got) < 0.5 * lap(c)


def test_contrast_noise_and_jpeg():
    c = _crop(1)
    rng = np.random.default_rng(0)
    flat = render_rig(c, RigRendering(contrast=0.5), rng).astype(np.float64)
    assert abs(flat.std() - 0.5 * c.std()) < 0.02 * c.std()
    noisy = render_rig(c, RigRendering(noise_sigma=6.0), rng).astype(np.float64)
    assert 4.5 < (noisy - c).std() < 7.0
    ok, buf = cv2.imencode(".jpg", c, [cv2.IMWRITE_JPEG_QUALITY, 20])
    assert ok and np.array_equal(
        render_rig(c, RigRendering(jpeg_quality=20), rng), cv2.imdecode(buf, cv2.IMREAD_COLOR)
    )


def test_draw_rig_off_draws_nothing_and_on_stays_in_range():
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert draw_rig(rng, 0.0, 0.3) is None and rng.bit_generator.state == state
    rigs = [draw_rig(rng, 1.0, 0.3) for _ in range(400)]
    sc = np.array([r.scale for r in rigs])
    assert sc.min() >= 0.3 and sc.max() <= 1.0 and sc.min() < 0.35
    assert 0.4 < np.mean([r.jpeg_quality > 0 for r in rigs]) < 0.8
    assert all(15 <= r.jpeg_quality < 80 for r in rigs if r.jpeg_quality)


def test_combined_rigs_draw_several_degradations_together_over_the_users_range():
    rng = np.random.default_rng(4)
    state = rng.bit_generator.state
    assert draw_combined_rig(rng, 0.0, 0.3) is None and rng.bit_generator.state == state
    rigs = [draw_combined_rig(rng, 1.0, 0.3) for _ in range(600)]
    on = np.array([[r.scale < 1, r.blur_sigma > 0, r.jpeg_quality > 0, r.noise_sigma > 0,
                    r.contrast < 1, r.light_ramp > 0] for r in rigs])  # fmt: skip
    assert 0.6 < on.mean() < 0.8  # each on 70% of the time, independently
    assert np.mean(on.sum(axis=1) >= 3) > 0.8  # most rigs combine three or more
    assert min(r.scale for r in rigs) >= 0.3 and min(r.contrast for r in rigs) >= 0.4
    assert all(20 <= r.jpeg_quality <= 95 for r in rigs if r.jpeg_quality)
    assert max(r.noise_sigma for r in rigs) <= 10 and max(r.blur_sigma for r in rigs) <= 1.5


def test_grey_noise_and_uneven_light():
    c = np.full((64, 64, 3), 128, np.uint8)
    grey = render_rig(
        c, RigRendering(noise_sigma=6.0, grey_noise=True), np.random.default_rng(0)
    ).astype(np.int16)
    assert np.array_equal(grey[..., 0], grey[..., 1]) and np.array_equal(grey[..., 0], grey[..., 2])
    assert 4.5 < grey.std() < 7.0
    lit = render_rig(
        c, RigRendering(light_ramp=0.4, light_angle=0.0), np.random.default_rng(0)
    ).astype(np.float64)
    # gain 1 - 0.4/sqrt2 at the left edge, 1 + 0.4/sqrt2 at the right, even down a column
    assert abs(lit[:, 0].mean() - 128 * (1 - 0.4 / np.sqrt(2))) < 1.0
    assert abs(lit[:, -1].mean() - 128 * (1 + 0.4 / np.sqrt(2))) < 1.0
    assert np.ptp(lit[:, 10, 0]) == 0


def test_sampler_without_rigs_is_unchanged_and_with_rigs_degrades_all_views(tmp_path: Path):
    data, _ = dot_data(tmp_path)
    store = FrameStore(tmp_path / "c")
    base = SamplerConfig(min_visible=4)
    a = SequenceSampler(data, store, base).sample(np.random.default_rng(5))
    b = SequenceSampler(data, store, SamplerConfig(min_visible=4, rig_prob=0.0)).sample(
        np.random.default_rng(5)
    )
    assert all(np.array_equal(a[k], b[k]) for k in a)
    lowres = SamplerConfig(min_visible=4, rig_prob=1.0, rig_min_scale=0.3)
    x = SequenceSampler(data, store, lowres).sample(np.random.default_rng(5))
    lap = lambda im: np.abs(cv2.Laplacian(im.astype(np.float32), cv2.CV_32F)).mean()  # noqa: E731
    crops = [*x["mem_crops"], x["test_crop"]]
    assert x["test_kps"].shape == a["test_kps"].shape
    assert np.mean([lap(c) for c in crops]) < np.mean(
        [lap(c) for c in [*a["mem_crops"], a["test_crop"]]]
    )

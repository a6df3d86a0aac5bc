"""Stage lightmap: dilation, encodings, and denoising chart by chart."""

import numpy as np
import pytest

from lightbake.core import colour as col
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io import images
from lightbake.run.bake import bake
from lightbake.stages import lightmap


def test_dilate_fills_every_texel_and_keeps_covered_ones():
    rng = np.random.default_rng(0)
    img = rng.random((32, 40, 3)).astype(np.float32)
    cov = np.zeros((32, 40), bool)
    cov[5:12, 3:20] = True
    cov[20:30, 25:38] = True
    out = images.dilate(img * cov[..., None], cov)
    np.testing.assert_array_equal(out[cov], (img * cov[..., None])[cov])
    assert (out[~cov].min(1) > 0).all()  # no black texel left beside a chart


@pytest.mark.parametrize("channels", [1, 4, 5])
def test_dilate_fills_any_channel_count_in_one_pass_as_each_channel_alone(channels):
    """Push-pull of a (H, W, C) image in one OpenImageIO pass (coverage its alpha, channel C, not
    OpenImageIO's default channel 3): every channel filled exactly as that channel alone, which in
    turn is what the three-channel path gives with the channel in all three (bit for bit)."""
    rng = np.random.default_rng(channels)
    img = rng.random((29, 37, channels)).astype(np.float32)
    cov = rng.random((29, 37)) > 0.6
    out = images.dilate(img, cov)
    for k in range(channels):
        alone = images.dilate(img[..., k:k + 1], cov)
        np.testing.assert_array_equal(out[..., k:k + 1], alone)
        np.testing.assert_array_equal(alone[..., 0], images.dilate(np.repeat(img[..., k:k + 1], 3, 2), cov)[..., 0])


def test_png_encoding_round_trips_within_quantisation():
    from io import BytesIO

    from PIL import Image
    v = np.linspace(0, 3.0, 64 * 3, dtype=np.float32).reshape(8, 8, 3)
    png = np.asarray(Image.open(BytesIO(images.encode_png(v, 3.0)))) / 255.0
    back = col.srgb_to_linear(png) * 3.0
    # Half a code step times the largest slope of the sRGB decoding curve (about 2.3 at 1).
    assert np.abs(back - v).max() <= 3.0 * 2.3 * 0.5 / 255


def test_denoising_lowers_the_error_of_a_noisy_furnace(tmp_path):
    p = analytic.closed_box(tmp_path / "f.glb", 0.5, 1.0)
    errs = {}
    for dn in (False, True):
        res = bake(p, tmp_path / f"o{dn}.glb", Settings(quality="medium", resolution=64, gather_rays=16,
                                                        emitter_samples=4, denoise=dn))
        img, cov = res.lightmaps.images[0], res.lightmaps.coverage[0]
        errs[dn] = np.sqrt(((img[cov] - 2.0) ** 2).mean()) / 2.0
    assert errs[True] < 0.5 * errs[False], errs


def test_denoising_moves_no_light_across_charts(tmp_path):
    # The dark room's charts sit beside the lit room's in the atlas; after denoising they stay black.
    p = analytic.two_rooms(tmp_path / "rooms.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="medium", resolution=128, denoise=True))
    tx = res.texels
    x = np.nanmean(tx.sample_position, 1)[:, 0]
    dark = tx.valid & (x > 1.01)
    img = res.lightmaps.images[0]
    assert (img[tx.y[dark], tx.x[dark]] == 0).all()
    lit = tx.valid & (x < 1)
    assert img[tx.y[lit], tx.x[lit]].mean() > 1.0
    assert res.report["denoised"] is True


def test_denoise_defaults_follow_quality():
    assert Settings(quality="medium").denoise_on and Settings(quality="high").denoise_on
    assert not Settings(quality="draft").denoise_on
    assert not Settings(quality="medium", denoise=False).denoise_on


def test_rgbm_round_trips_within_its_quantisation():
    from io import BytesIO

    from PIL import Image
    rng = np.random.default_rng(2)
    v = (rng.random((16, 16, 3)) ** 3 * 5.0).astype(np.float32)
    rgba = np.asarray(Image.open(BytesIO(images.encode_rgbm(v, 5.0))))
    back = images.decode_rgbm(rgba, 5.0)
    # Each channel is rgb/255 of a multiplier m >= max/range: half a step of m x range.
    m = rgba[..., 3:4] / 255.0
    assert (np.abs(back - v) <= 0.5 / 255 * m * 5.0 + 1e-6).all()


def test_denoise_canvases_place_every_crop_once_without_overlap():
    rng = np.random.default_rng(0)
    for _ in range(200):
        side = int(rng.integers(16, 200))
        shapes = [(int(rng.integers(1, side * 1.3)), int(rng.integers(1, side * 1.3)))
                  for _ in range(int(rng.integers(1, 80)))]
        canvases = lightmap._pack(shapes, side)
        assert sorted(k for _, placed in canvases for k, _, _ in placed) == list(range(len(shapes)))
        for (H, W), placed in canvases:
            used = np.zeros((H, W), int)
            for k, y, x in placed:
                h, w = shapes[k]
                used[y:y + h, x:x + w] += 1
                assert y + h <= H and x + w <= W
            assert used.max() == 1
            assert len(placed) == 1 or (H <= side and W <= side)  # only a crop larger than side is alone


def test_packed_denoising_keeps_a_region_as_good_as_alone():
    # Two regions packed into one canvas, one 50 times brighter: each crop is scaled to unit mean,
    # so the bright one does not swamp the dim one. The dim region's result, beside it and alone,
    # differs by a quarter of the error the denoiser leaves (OIDN's output also moves that much
    # with the canvas's size alone); its error is not worse for the company.
    rng = np.random.default_rng(3)
    img = np.zeros((64, 128, 3), np.float32)
    cov = np.zeros((64, 128), bool)
    charts = np.full((64, 128), -1, np.int32)
    cov[4:28, 4:28], charts[4:28, 4:28] = True, 0
    cov[4:28, 60:100], charts[4:28, 60:100] = True, 1
    img[4:28, 4:28] = 1.0 + 0.3 * rng.standard_normal((24, 24, 3))
    img[4:28, 60:100] = 50.0 * (1.0 + 0.3 * rng.standard_normal((24, 40, 3)))
    img = np.maximum(img, 0)
    assert len(lightmap._pack([(36, 36), (36, 56)], lightmap.CANVAS)) == 1  # one canvas for both
    both = lightmap.denoise(img, cov, charts)[4:28, 4:28]
    dim = cov & (charts == 0)
    alone = lightmap.denoise(img * dim[..., None], dim, np.where(dim, charts, -1))[4:28, 4:28]
    def rms(x):
        return float(np.sqrt((x ** 2).mean()))
    noise, err_both, err_alone = rms(img[4:28, 4:28] - 1.0), rms(both - 1.0), rms(alone - 1.0)
    assert err_both < 0.3 * noise  # it denoised
    assert err_both < 1.1 * err_alone
    assert rms(both - alone) < 0.4 * err_alone


def test_regions_under_the_least_size_are_left_as_they_are():
    """Regions of fewer than MIN_REGION_TEXELS texels (a baluster's side, a step's end) are not
    filtered: their texels keep their noisy values bit for bit, while a larger region beside them
    in the same image is denoised (its error against the truth falls)."""
    rng = np.random.default_rng(5)
    img = np.zeros((48, 64, 3), np.float32)
    cov = np.zeros((48, 64), bool)
    charts = np.full((48, 64), -1, np.int32)
    side = int(np.ceil(np.sqrt(lightmap.MIN_REGION_TEXELS))) - 1  # side * side < MIN_REGION_TEXELS
    cov[4:4 + side, 4:4 + side], charts[4:4 + side, 4:4 + side] = True, 0
    cov[4:36, 20:52], charts[4:36, 20:52] = True, 1
    cov[40:41, 4:4 + lightmap.MIN_REGION_TEXELS], charts[40:41, 4:4 + lightmap.MIN_REGION_TEXELS] = True, 2
    img[cov] = np.maximum(1.0 + 0.3 * rng.standard_normal((int(cov.sum()), 3)), 0)
    out = lightmap.denoise(img, cov, charts)
    small = charts == 0
    assert np.array_equal(out[small], img[small])
    big = charts == 1
    assert np.abs(out[big] - 1.0).mean() < 0.5 * np.abs(img[big] - 1.0).mean()
    strip = charts == 2  # exactly the least size: filtered
    assert not np.array_equal(out[strip], img[strip])


def test_the_noise_band_is_students_t_and_none_without_an_estimate():
    from scipy.stats import t
    assert lightmap.noise_band(1) is None and lightmap.noise_band(0) is None
    assert lightmap.CONFIDENCE == 0.80
    assert lightmap.noise_band(4) == pytest.approx(1.638, abs=1e-3)  # t(0.9, 3)
    assert lightmap.noise_band(64) == pytest.approx(t.ppf(0.9, 63))
    assert lightmap.noise_band(16) > lightmap.noise_band(64) > 1.2815  # the normal's 90% quantile


def test_denoising_moves_each_texel_within_its_noise_band_at_most():
    """lightmap.denoise with the texels' standard errors: no covered texel moves further than the
    band of them, one without noise (sigma 0) keeps its value, and the band binds somewhere
    (unbounded, OIDN moves some texels further)."""
    rng = np.random.default_rng(4)
    truth = np.repeat(np.linspace(0.2, 1.0, 24, dtype=np.float32)[None, :, None], 24, 0).repeat(3, 2)
    sigma = np.full(truth.shape, 0.02, np.float32)
    sigma[:, :6] = 0.0  # a deterministic strip (punctual light only, say)
    img = (truth + sigma * rng.standard_normal(truth.shape)).astype(np.float32)
    cov = np.ones(truth.shape[:2], bool)
    charts = np.zeros(truth.shape[:2], np.int32)
    band = lightmap.noise_band(64)
    bounded = lightmap.denoise(img, cov, charts, sigma, band)
    free = lightmap.denoise(img, cov, charts)
    assert np.array_equal(lightmap.denoise(img, cov, charts, sigma, None), free)  # no estimate: no bound
    assert np.all(np.abs(bounded - img) <= band * sigma + 1e-6)
    assert np.array_equal(bounded[:, :6], img[:, :6])
    assert (np.abs(free - img) > band * sigma + 1e-6).any()
    assert np.abs(bounded[:, 6:] - truth[:, 6:]).mean() < np.abs(img[:, 6:] - truth[:, 6:]).mean()  # still denoises


@pytest.mark.slow
def test_bounded_denoising_does_not_trade_light_for_noise_on_small_charts(tmp_path):
    """A small city of box buildings (fixtures/city.py) has many small charts, where OIDN
    unbounded made the lightmap further from a converged bake than the noisy one (0.0204 against
    0.0170 relative RMS at 128 texels); bounded by the noise (a 95% interval), it is nearer than both.
    (--resolution 176: the density xatlas alone gave for 128, before atlases were held to N a side.)"""
    from lightbake.fixtures.city import city
    city(tmp_path / "city.glb", 16, 4)
    s = Settings(quality="medium", resolution=176, denoise=False)
    noisy = bake(tmp_path / "city.glb", tmp_path / "n.glb", s)
    ref = bake(tmp_path / "city.glb", tmp_path / "r.glb", s.replace(gather_rays=1024, emitter_samples=256))
    region = noisy.patches.texel_region
    imgs, cov, charts = lightmap.images(noisy.texels, noisy.atlas, noisy.gathered.value, region)
    sigmas = lightmap.images(noisy.texels, noisy.atlas, noisy.gathered.std_error, region)[0]
    refs = lightmap.images(ref.texels, ref.atlas, ref.gathered.value, region)[0]

    def err(images):
        num = sum(float(((x[c] - r[c]) ** 2).sum()) for x, r, c in zip(images, refs, cov))
        return np.sqrt(num / sum(float((r[c] ** 2).sum()) for r, c in zip(refs, cov)))
    from lightbake.run.bake import noise_samples
    band = lightmap.noise_band(noise_samples(noisy.scene, s))
    bounded = err([lightmap.denoise(i, c, ch, sg, band) for i, c, ch, sg in zip(imgs, cov, charts, sigmas)])
    free = err([lightmap.denoise(i, c, ch) for i, c, ch in zip(imgs, cov, charts)])
    assert bounded < err(imgs) and bounded < free, (err(imgs), bounded, free)

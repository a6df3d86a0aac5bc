"""The texels' 95% half-widths against closed forms (issue 30): the share of texels whose error is
within its half-width (report error.texel_half_width_total, BakeResult.half_width_total) is what
a 95% interval gives, within the binomial band the texel count allows, and the furnace's mean has
no bias left.

Counts and bands. A texel's coverage is a Bernoulli draw, but not an independent one: its patch's
texels share their pooled variance estimate (gather.pool_variance) and the radiosity error of the
patches their rays meet. So the band is binomial for the number of patches among the texels (the
smaller, honest count), at probability 0.999 two-sided: for n patches, [binom.ppf(0.0005, n, 0.95),
binom.ppf(0.9995, n, 0.95)] / n; 2,501 patches at resolution 256 give 0.936-0.964. The values are
the gather's (before denoising and seam stitching, which move texels by less than their error and
correlate them further). In a stiff furnace (albedo 0.99, 0.999) most of the error is one shift of
the whole room, one draw per bake whatever the texel count: coverage there is a property of seeds,
not texels, and is tested over seeds (the last test). A point light over a plane and a uniform sky
over an open floor are exact (shadow rays to a point light; cosine rays sample a uniform sky
perfectly): error and half-width are both 0 there, which the last-but-one test asserts.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, chi2

from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake
from lightbake.stages import adaptive


def band(n: int) -> tuple[float, float]:
    """The coverage band a true 0.95 leaves with probability 0.999 for n independent draws."""
    return binom.ppf(0.0005, n, 0.95) / n, binom.ppf(0.9995, n, 0.95) / n


def coverage(res, reference: np.ndarray, where: np.ndarray) -> tuple[float, int]:
    """Share of texels in `where` whose luminance error against reference (t,) is within their
    total 95% half-width (relative to max(Y, FLOOR x the mean), as the report measures it), and
    the number of patches among them."""
    y = res.gathered.value @ LUMINANCE
    floor = adaptive.FLOOR * y[where].mean()
    half = res.half_width_total * np.maximum(y, floor)
    inside = np.abs(y - reference)[where] <= half[where]
    return float(inside.mean()), len(np.unique(res.patches.texel_patch[where]))


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_furnace_texels_are_within_their_half_width_95_percent_of_the_time(tmp_path, rho):
    """Albedo 0.5 and 0.9, where a texel's own Monte Carlo error dominates the room's shift.
    Measured: 0.956 at both; 0.892 and 0.989 with the half-widths scaled by 0.8 and 1.25; 0.915
    with each texel's own variance estimate instead of its patch's pooled one. With the gather
    rays' strata differences taken out over each patch (gather_rays.PairSums): 0.948-0.949 at
    both, seeds 0-2 (mean squared error over mean variance 1.01-1.02)."""
    p = analytic.closed_box(tmp_path / "f.glb", rho, 1.0, size=2.0, cells=8)
    res = bake(p, tmp_path / "o.glb", Settings(resolution=256))
    shown = res.texels.shown
    share, n = coverage(res, np.full(len(shown), 1 / (1 - rho)), shown)
    lo, hi = band(n)
    assert n > 2000 and lo <= share <= hi, (share, lo, hi)


def test_emitting_disk_texels_are_within_their_half_width_95_percent_of_the_time(tmp_path):
    """The floor under a coaxial emitting disk (Howell's differential-area-to-disk factor,
    averaged over each texel's sub-samples): next-event samples and gather rays, MIS-combined.
    The gather rays that meet the disk's edge step across their strata, which plain collapsed
    strata count as variance: 0.972 (variances 1.5-1.7x the squared errors, 2.7x under the disk);
    with the steps taken out over each patch (gather_rays.PairSums) 0.954-0.956 at seeds 0-2,
    the variances 1.11x the squared errors overall and within 2% in every band of radius."""
    radius, h, Le = 0.3, 0.5, 2.0
    p = analytic.plane_under_disk(tmp_path / "disk.glb", radius, h, Le)
    res = bake(p, tmp_path / "o.glb", Settings(resolution=256))
    tx = res.texels
    live = tx.sample_triangle >= 0
    q = np.nan_to_num(tx.sample_position)
    ref = np.where(live, Le * analytic.disk_reference(radius, h, np.hypot(q[..., 0], q[..., 1])), 0).sum(1) / live.sum(1)
    floor = (res.scene.instance[tx.triangle] == 0) & tx.shown
    share, n = coverage(res, ref, floor)
    lo, hi = band(n)
    assert n > 2000 and lo <= share <= hi, (share, lo, hi)


def test_the_report_says_what_no_half_width_covers(tmp_path):
    """Draft interpolates its indirect light from the patches: its report says so (and the CLI's
    summary line does not print a tight figure for it); a medium bake says nothing of the kind."""
    p = analytic.closed_box(tmp_path / "f.glb", 0.9, 1.0, size=2.0, cells=2)
    draft = bake(p, tmp_path / "d.glb", Settings(resolution=64, quality="draft")).report["error"]
    medium = bake(p, tmp_path / "m.glb", Settings(resolution=64)).report["error"]
    assert "interpolation" in draft["not_monte_carlo"] and "interpolation" not in medium["not_monte_carlo"]
    assert draft["propagated"]["probes"] == medium["propagated"]["probes"] > 0
    for e in (draft, medium):
        assert e["texel_half_width_total"]["p95"] >= e["propagated"]["p95"] > 0


@pytest.mark.parametrize("sky", [None, (0.5, 0.5, 0.5)])
def test_exact_light_has_no_error_and_claims_none(tmp_path, sky):
    """A point light over a black plane, and with a uniform sky over it (an open floor): shadow
    rays are exact, and cosine rays sample a uniform sky perfectly (each brings L, the mean L);
    the half-width is 0 and so is the error against I h / (h^2 + d^2)^(3/2) / pi (+ L) averaged
    over each texel's sub-samples."""
    h, intensity = 1.5, 40.0
    p = analytic.plane_with_point_light(tmp_path / "pt.glb", h, intensity)
    res = bake(p, tmp_path / "o.glb", Settings(resolution=64, sky=sky))
    tx = res.texels
    live = tx.sample_triangle >= 0
    q = np.nan_to_num(tx.sample_position)
    e = intensity * h / (h * h + q[..., 0] ** 2 + q[..., 1] ** 2) ** 1.5 / np.pi
    ref = np.where(live, e, 0).sum(1) / live.sum(1) + (0.0 if sky is None else sky[0])
    shown = tx.shown
    np.testing.assert_allclose(res.gathered.value[shown, 0], ref[shown], rtol=1e-9)
    assert (res.half_width_total[shown] == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("rho", [0.99, 0.999])
def test_stiff_furnace_mean_errors_match_the_propagated_error_over_seeds(tmp_path, rho):
    """In a stiff furnace the error is one shift of the room a bake, which the propagated error
    alone sizes (the texels' own errors are 10 to 100 times smaller): over 10 seeds, the shifts
    divided by the area-weighted mean of the texels' standard errors (gather and propagated) are
    standard normal draws, so their mean square lies within chi-square(10) / 10's 0.999 band,
    0.148-3.13 (a sizing off by 2x in either way fails it with probability about 0.5; the
    issue's 13-16 standard errors always). Each bake's mean is also within 4 of them: no bias."""
    p = analytic.closed_box(tmp_path / "f.glb", rho, 1.0, size=2.0, cells=8)
    ref = 1 / (1 - rho)
    z = []
    for seed in range(10):
        res = bake(p, tmp_path / "o.glb", Settings(resolution=64, seed=seed))
        tx = res.texels
        w = tx.area * tx.shown
        y = res.gathered.value @ LUMINANCE
        sd = np.sqrt((res.gathered.std_error @ LUMINANCE) ** 2 + res.propagated_error ** 2)
        z.append(((w @ y) / w.sum() - ref) / ((w @ sd) / w.sum()))
    z = np.array(z)
    assert np.abs(z).max() < 4, z
    assert chi2.ppf(0.0005, 10) / 10 <= np.mean(z ** 2) <= chi2.ppf(0.9995, 10) / 10, z


def test_the_summary_line_never_prints_a_tight_zero():
    """cli.main's texel error: two significant digits, '<0.01%' below that, and no figure where
    the error is not a Monte Carlo error (draft)."""
    from lightbake.cli.main import _texel_error
    base = {"texel_error_p95": 4.2e-4, "texel_error_p95_total": 4.98e-4, "texel_error_not_covered": []}
    assert _texel_error(base) == "95% of texels within +-0.05%"
    assert _texel_error({**base, "texel_error_p95_total": 6.1e-5}) == "95% of texels within <0.01%"
    assert _texel_error({**base, "texel_error_p95_total": 0.0821}) == "95% of texels within +-8.2%"
    assert _texel_error({**base, "texel_error_not_covered": ["contact_texels"]}).endswith("(contact texels not covered)")
    draft = _texel_error({**base, "texel_error_p95": None, "texel_error_not_covered": ["interpolation"]})
    assert "not estimated" in draft and "%" not in draft

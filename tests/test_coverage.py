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
not texels, and is tested over seeds
(test_stiff_furnace_mean_errors_match_the_propagated_error_over_seeds). A point light over a plane
and a uniform sky over an open floor are exact (shadow rays to a point light; cosine rays sample a uniform sky
perfectly): error and half-width are both 0 there (test_exact_light_has_no_error_and_claims_none).
The issue's own scene, the smooth-shaded closed box, has no bias left at 64 and 256 gather rays
and in draft: each bake's mean within 4 of its standard error of the mean, and over seeds the
weighted mean of the shifts 0 within its own (test_the_issues_smooth_box_has_no_bias_left, and
test_the_smooth_box_s_mean_over_seeds_is_unbiased).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.stats import binom, chi2

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import FormFactors
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake
from lightbake.stages import adaptive, solve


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
    0.126-3.14 (a sizing off by 2x in either way fails it with probability about 0.5; the
    issue's 13-16 standard errors always). Each bake's mean is also within 4 of them: no bias.
    The room's shift is sized by solve.propagated_probes' exact slow mode: with 16 plain probes
    its standard error was itself a 16-degree-of-freedom estimate (off by up to 43% on these
    seeds), and seeds 0-9 read 3.3 at 0.999; now 2.29, and 2.31 by the exact first-order
    standard error (a high draw, probability 0.011; over 100 seeds 0.96: benchmarks/coverage.py
    stiff0.999 --seeds 0-99 --resolution 64). At 0.99 the gather's part, which averages out over
    the room, adds to the denominator in quadrature (1.11x the exact): seeds 0-9 read 1.89."""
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


SMOOTH_SETTINGS = {"64 gather rays": {}, "256 gather rays": {"gather_rays": 256}, "draft": {"quality": "draft"}}
INTERPOLATION = 1e-5  # draft's interpolation error of the mean, relative: measured at most 1.4e-6 (below)


def mean_shift(res, rho: float) -> dict:
    """The smooth box's area-weighted lightmap mean against 1 / (1 - rho), relative, with its
    standard error (test_gather.test_white_furnace derives it: the gather's independent errors'
    sqrt(sum w^2 se^2) / sum w, plus the propagated part's area-weighted mean, which is one shift
    of the room and does not average down), and the same mean less the patches' area-weighted
    incident light (B - E) / rho: what the texels add to the radiosity's mean, interpolation in
    draft (the radiosity's own Monte Carlo error is in both and cancels)."""
    ref = 1 / (1 - rho)
    tx, pt = res.texels, res.patches
    shown = tx.shown
    w = tx.area[shown]
    y = (w @ (res.gathered.value[shown] @ LUMINANCE)) / w.sum()
    se = res.gathered.std_error[shown] @ LUMINANCE
    sigma = np.sqrt((w ** 2) @ (se ** 2)) / w.sum() + (w @ res.propagated_error[shown]) / w.sum()
    incident = (res.solution.radiosity - pt.emission) @ LUMINANCE / rho
    return {"shift": y / ref - 1, "sigma": sigma / ref,
            "over_patches": (y - (pt.area @ incident) / pt.area.sum()) / ref}


@pytest.mark.parametrize("setting", list(SMOOTH_SETTINGS))
@pytest.mark.parametrize("rho", [0.5, 0.9, 0.99, 0.999])
def test_the_issues_smooth_box_has_no_bias_left(tmp_path, rho, setting):
    """The issue's scene: the closed 2 m box as one smooth-shaded mesh (analytic.smooth_closed_box,
    768 triangles, every face emitting 1: the lightmap, incident light / pi, is 1 / (1 - rho)
    everywhere), resolution 256 (39,366 texels), seed 1. Its area-weighted mean is within 4 of its
    own standard error of the mean (mean_shift): before the shading-normal fix, -0.478% at 64
    gather rays, -0.147% at 256, -1.11% in draft at albedo 0.99 and 0.999; the tolerance here,
    4 sigma, is under 0.1% (64 and 256 rays) and 1% (draft), so those fail. Measured, seed 1, at
    albedo 0.5 / 0.9 / 0.99 / 0.999: 64 rays -0.009% at each (4 sigma 0.078 / 0.042 / 0.036 /
    0.036%), 256 rays -0.003% (0.014 / 0.010 / 0.009 / 0.009%), draft -0.075% (0.77 / 0.37 /
    0.29 / 0.29%): one shift whatever rho, the patches' direct light's Monte Carlo error.

    Seed 1, not 0: at seed 0 one form-factor ray of patch 1,567 (of 256) met no patch front in this
    closed box (row sum 0.996; docs/benchmarks.md, issue 30), a loss of light that at 0.999 is a
    -0.195% shift, which the propagated error sizes as a miss probability's variance (sigma 0.17%
    against 0.009% at other seeds): within its error, but a 4-sigma tolerance of 0.7% there would
    pass the issue's bias. The mean over seeds is test_the_smooth_box_s_mean_over_seeds_is_unbiased.

    Draft interpolates its indirect light from the patches: an error no half-width covers (the
    report's not_monte_carlo). Its part of the mean is measured directly: the texels' mean less
    the patches' area-weighted incident light (whose own Monte Carlo error both share), at most
    1.4e-6 of the answer at albedo 0.5 and 6e-9 at 0.999 over seeds 0-3 (1.3e-6, 5e-7, 6e-8,
    6e-9 at seed 1); bound INTERPOLATION,
    1e-5, which draft's mean is allowed on top of its 4 sigma (it is 0.1% of the tolerance)."""
    p = analytic.smooth_closed_box(tmp_path / "s.glb", rho, 1.0, size=2.0, cells=8)
    res = bake(p, tmp_path / "o.glb", Settings(resolution=256, seed=1, **SMOOTH_SETTINGS[setting]))
    m = mean_shift(res, rho)
    draft = setting == "draft"
    assert ("interpolation" in res.report["error"]["not_monte_carlo"]) == draft
    interpolation = INTERPOLATION if draft else 0.0
    assert abs(m["shift"]) < 4 * m["sigma"] + interpolation, m
    assert 4 * m["sigma"] < (0.01 if draft else 0.001), m  # the issue's biases fail
    if draft:
        assert abs(m["over_patches"]) < INTERPOLATION, m


@pytest.mark.slow
@pytest.mark.parametrize("rho", [0.99, 0.999])
def test_the_smooth_box_s_mean_over_seeds_is_unbiased(tmp_path, rho):
    """No bias, tested directly: over seeds 0-7 (64 gather rays, and draft), each bake's shift s_k
    of the area-weighted mean is within 4 of its own standard error sigma_k (mean_shift), and their
    inverse-variance weighted mean, sum(s_k / sigma_k^2) / sum(1 / sigma_k^2), is 0 within 4 of
    its standard error, 1 / sqrt(sum 1 / sigma_k^2) (the bakes are independent). Weighted, because
    seed 0's sigma is 19 times the others' (one form-factor ray lost, see the test above): an
    unweighted mean's standard error would be seed 0's / 8. Measured at 64 rays, 0.999: shifts
    -0.195%, -0.009%, +0.015%, +0.008%, -0.021%, +0.003%, +0.002%, +0.015% (sigma 0.17%, then
    0.009%), weighted mean +0.0016% +- 0.0034% (plain: -0.023% +- 0.025%); at 0.99 +0.0005% +-
    0.0034%. 4 standard errors are 0.014% of the answer, so a bias of 0.05% (the issue's aim)
    fails. Draft (sigma 0.07%, its interpolation's part of the mean at most INTERPOLATION added):
    +0.073%, -0.074%, +0.112%, -0.053%, +0.012%, -0.092%, +0.044%, -0.043% at 0.999, weighted mean
    -0.0025% +- 0.025% at 0.99 and 0.999 (4 standard errors 0.10%)."""
    p = analytic.smooth_closed_box(tmp_path / "s.glb", rho, 1.0, size=2.0, cells=8)
    for setting in ("64 gather rays", "draft"):
        interpolation = INTERPOLATION if setting == "draft" else 0.0
        shifts, sigmas = [], []
        for seed in range(8):
            res = bake(p, tmp_path / "o.glb", Settings(resolution=256, seed=seed, **SMOOTH_SETTINGS[setting]))
            m = mean_shift(res, rho)
            assert abs(m["shift"]) < 4 * m["sigma"] + interpolation, (setting, seed, m)
            shifts.append(m["shift"])
            sigmas.append(m["sigma"])
        weight = 1 / np.array(sigmas) ** 2
        mean, standard_error = (weight @ np.array(shifts)) / weight.sum(), 1 / np.sqrt(weight.sum())
        assert abs(mean) < 4 * standard_error + interpolation, (setting, mean, standard_error, shifts, sigmas)
        assert 4 * standard_error < (0.005 if setting == "draft" else 5e-4), (setting, standard_error)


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


@pytest.mark.parametrize("rho", [0.9, 0.999])
def test_probes_size_each_rooms_shift_exactly(rho):
    """solve.propagated_probes takes each room's slow mode out of its random probes and puts it back
    exactly: the mean square of a room's sum over its patches, sum_i X_ki, is the dense
    1^T G diag(sigma^2) G^T 1 (G = (I - rho F)^-1) with 4 probes, in each of two rooms that
    exchange no light, their source variances 10^4 apart. The random part's room sum is 0 but for
    GMRES's residual r (PROBE_RTOL 1e-3 of each room's right-hand side, scaled apart: unscaled,
    the dim room's residual was the bright room's 1e-3, 3% of its own error): 1^T G r over the
    room sum's standard deviation is about 1e-3 sqrt(2 q) = 0.9%, doubled by the cross term with
    the exact part, so rtol 2% (measured at most 0.7% over 50 such systems). Four plain probes'
    mean square is a chi-square(4)/4 draw, within 2% of its mean with probability 0.02: the
    un-deflated estimator failed this on 50 systems of 50, and the stiff furnace's 10-seed test."""
    rng = np.random.default_rng(7)
    rooms, q, rays = [], 40, 256
    for _ in range(2):
        F = rng.random((q, q)) * (rng.random((q, q)) < 0.3)
        np.fill_diagonal(F, 0.0)
        rooms.append(F / F.sum(1, keepdims=True))  # closed rooms: rows of 1
    m = sp.block_diag([sp.csr_matrix(F.astype(np.float32)) for F in rooms], format="csr")
    ff = FormFactors(matrix=m, row_sums=np.asarray(m.astype(np.float64).sum(1)).ravel(), rays=2 * q * rays, method="test")
    albedo = np.full((2 * q, 3), rho)
    reflected = rng.random((2 * q, 3)) + 1.0
    source_variance = np.concatenate([rng.random(q) * 1e-2, rng.random(q) * 1e-6])  # rooms 10^4 apart in variance
    X, var_f = solve.propagated_probes(ff, albedo, source_variance, reflected, rays, rng, probes=4)
    sigma = rho * np.sqrt(source_variance + var_f)
    G = np.linalg.inv(np.eye(2 * q) - rho * m.toarray().astype(np.float64))
    for room in (slice(0, q), slice(q, 2 * q)):
        one = np.zeros(2 * q)
        one[room] = 1.0
        exact = ((one @ G) ** 2) @ sigma ** 2
        np.testing.assert_allclose(((X @ one) ** 2).mean(), exact, rtol=0.02)


def test_the_error_map_holds_the_total_half_width(tmp_path):
    """--error-map writes each texel's total half-width, the report's texel_half_width_total (the
    gather's and the propagated error), not the gather's alone: in a furnace at albedo 0.99 the
    propagated part is about as large as the gather's (docs/benchmarks.md: p95 2.5e-4 against
    3.3e-4), so the map's shown texels stand above the gather's half-width by far more than
    float32's 1e-6."""
    from lightbake.io.images import read_exr
    p = analytic.closed_box(tmp_path / "f.glb", 0.99, 1.0, size=2.0, cells=2)
    res = bake(p, tmp_path / "o.glb", Settings(resolution=64, error_map=True))
    assert res.report["lightmaps"][0]["error_map"] == "o_error0.exr"
    img = read_exr(str(tmp_path / "o_error0.exr"))
    tx = res.texels
    rows = np.flatnonzero(adaptive.seen(tx) & (tx.atlas == 0))
    np.testing.assert_allclose(img[tx.y[rows], tx.x[rows], 0], res.half_width_total[rows], rtol=1e-6)
    gather_alone = adaptive.half_width(res.gathered, adaptive.seen(tx))[rows]
    assert np.median(res.half_width_total[rows] / gather_alone) > 1.1

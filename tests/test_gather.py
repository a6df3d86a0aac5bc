"""Stage gather: direct light against closed forms, white furnaces end to end.

Punctual lights are deterministic: the texel value is the closed form averaged over the texel's
sub-samples, compared at float64 precision. Emitters and the final gather are Monte Carlo: each
texel's error is compared with its own estimated standard error.
"""

import numpy as np
import pytest
import stages

from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake
from lightbake.stages import direct, gather_rays


def _sample_mean(tx, f):
    """Mean of f(positions (..., 3)) over each texel's live sub-samples."""
    live = tx.sample_triangle >= 0
    vals = f(np.nan_to_num(tx.sample_position))
    return np.where(live, vals, 0).sum(1) / live.sum(1)


def test_point_light_over_plane_matches_closed_form(tmp_path):
    h, I = 1.5, 40.0
    p = analytic.plane_with_point_light(tmp_path / "pt.glb", h, I)
    r = stages.run(p, Settings(resolution=128))
    value, rays = direct.punctual(r.scene, r.texels, r.tracer)
    d2 = lambda q: q[..., 0] ** 2 + q[..., 1] ** 2  # noqa: E731
    ref = _sample_mean(r.texels, lambda q: I * h / (h * h + d2(q)) ** 1.5 / np.pi)
    np.testing.assert_allclose(value[:, 0], ref, rtol=1e-6)
    assert rays == (r.texels.sample_triangle >= 0).sum()


def test_spot_light_cone_falloff(tmp_path):
    h, I, inner, outer = 1.0, 10.0, 0.3, 0.6
    p = analytic.plane_with_point_light(tmp_path / "spot.glb", h, I, kind="spot",
                                      spot={"innerConeAngle": inner, "outerConeAngle": outer})
    r = stages.run(p, Settings(resolution=128))
    value, _ = direct.punctual(r.scene, r.texels, r.tracer)

    def spot(q):
        d2 = q[..., 0] ** 2 + q[..., 1] ** 2
        cos = h / np.sqrt(h * h + d2)
        t = np.clip((cos - np.cos(outer)) / (np.cos(inner) - np.cos(outer)), 0, 1) ** 2
        return I * h / (h * h + d2) ** 1.5 / np.pi * t
    np.testing.assert_allclose(value[:, 0], _sample_mean(r.texels, spot), rtol=1e-6, atol=1e-12)
    pos = np.nanmean(r.texels.sample_position, 1)
    radius = np.hypot(pos[:, 0], pos[:, 1])
    inside = radius < h * np.tan(inner) * 0.9
    outside = radius > h * np.tan(outer) * 1.1
    assert inside.sum() > 20 and outside.sum() > 20
    # Inside the inner cone it is the point light; beyond the outer cone nothing.
    assert (value[outside] == 0).all()


def test_directional_light_cosine(tmp_path):
    theta = np.radians(35)
    q = [np.sin(theta / 2), 0, 0, np.cos(theta / 2)]  # -Z turned by theta about +x
    p = analytic.plane_with_point_light(tmp_path / "sun.glb", 5.0, 3.0, kind="directional", direction=q)
    r = stages.run(p, Settings(resolution=64))
    value, _ = direct.punctual(r.scene, r.texels, r.tracer)
    np.testing.assert_allclose(value[r.texels.valid, 0], 3.0 * np.cos(theta) / np.pi, rtol=1e-9)


def test_emitting_disk_matches_view_factor_within_monte_carlo_error(tmp_path):
    radius, h, Le = 0.3, 0.5, 2.0
    p = analytic.plane_under_disk(tmp_path / "disk.glb", radius, h, Le)
    res = bake(p, tmp_path / "o.glb", Settings(quality="medium", resolution=128, emitter_samples=64))
    tx, g = res.texels, res.gathered
    on_plane = (res.scene.instance[tx.triangle] == 0) & tx.valid
    ref = _sample_mean(tx, lambda q: Le * analytic.disk_reference(radius, h, np.hypot(q[..., 0], q[..., 1])))
    err = (g.value[:, 0] - ref)[on_plane]
    se = g.std_error[on_plane, 0]
    # The mean error over the plane, against the standard error of that mean.
    assert abs(err.mean()) < 4 * np.sqrt((se ** 2).sum()) / len(se)
    # Texel by texel: the estimated standard error is honest (stratification makes it an over-estimate).
    assert np.mean(np.abs(err) < 3 * se) > 0.99
    # Near the axis the closed form tends to Le r^2 / (r^2 + h^2) (5 cm off it, 1% less): the
    # texels there match it within their error.
    axis = on_plane & (np.hypot(*np.nanmean(tx.sample_position, 1)[:, :2].T) < 0.05)
    assert axis.sum() >= 4
    np.testing.assert_allclose(ref[axis].mean(), Le * radius ** 2 / (radius ** 2 + h ** 2), rtol=0.015)
    assert abs(g.value[axis, 0].mean() - ref[axis].mean()) < 4 * np.sqrt((g.std_error[axis, 0] ** 2).sum()) / axis.sum()


@pytest.mark.parametrize("rho", [0.5, 0.9, 0.99, 0.999])
def test_white_furnace(tmp_path, rho):
    """The area-weighted mean and each texel against 1 / (1 - rho), within the bake's own errors.

    A texel's value is the answer plus g_i, the gather's own Monte Carlo error (its emitter samples
    and gather rays: independent from texel to texel, standard error se_i), plus p_i, the
    radiosity's error its rays look up (propagated_error, p_i its standard deviation: shared with
    every texel that sees the same patches, and in a closed room nearly one shift of the whole
    room). With weights w_i (the texels' areas), the mean's error is sum w g / sum w + sum w p /
    sum w. The first part's standard error is sqrt(sum w^2 se^2) / sum w (independent terms); the
    second's is at most sum w p_i / sum w (a sum's standard deviation is at most the sum of its
    terms', equal when they are perfectly correlated: the one shift), and the two together at most
    the sum of the two (the same inequality). Four of that: a normal draw passes with probability
    0.99994. Before, the mean of the texels' total standard errors was the mean's tolerance, which
    leaves the gather's part undivided by the root of the texel count: 3.6% of the answer at albedo
    0.5.

    Relative to the answer, seed 0 (2,400 texels): 4 x (gather part + propagated part) = 4 x
    (1.9e-4 + 3.4e-4) = 2.1e-3 at 0.5, 4 x (3.8e-5 + 3.7e-4) = 1.6e-3 at 0.9, 4 x (3.8e-6 +
    3.8e-4) = 1.5e-3 at 0.99 and 0.999 (before: 3.6e-2, 7.4e-3, 1.7e-3, 1.5e-3). Measured:
    +8.1e-4, +8.2e-4, +8.3e-4, +8.3e-4 (1.5 to 2.2 of the standard error): the same shift at every
    albedo, the patches' direct light's Monte Carlo error (the same random numbers at each albedo:
    the source rho D, D's area-weighted error 8.0e-4, carried to a relative 8.0e-4 of the incident
    light whatever rho). Seeds 0-35 at 0.99: the shifts over this standard error -2.80 to +2.18,
    mean square 1.21 (seeds 0-11 alone 2.2, 12-35 0.71), so it sizes the shift, being nearly all
    the propagated part's one shift (its bound is then tight). The patches' area-weighted radiosity has the same shift times rho
    (their emission is exact): the same tolerance, plus the solver's bound."""
    Le = 1.0
    p = analytic.closed_box(tmp_path / "furnace.glb", rho, Le, size=2.0, cells=4)
    res = bake(p, tmp_path / "o.glb", Settings(quality="medium", resolution=64))
    ref = Le / (1 - rho)
    tx = res.texels
    shown = tx.shown
    w = tx.area[shown]
    y = res.gathered.value[shown] @ LUMINANCE
    se = res.gathered.std_error[shown] @ LUMINANCE  # adaptive.luminance_error: the channels share their rays
    propagated = res.propagated_error[shown]
    standard_error = np.sqrt((w ** 2) @ (se ** 2)) / w.sum() + (w @ propagated) / w.sum()
    assert abs((w @ y) / w.sum() - ref) < 4 * standard_error, ((w @ y) / w.sum() / ref - 1, standard_error / ref)
    assert 4 * standard_error / ref < {0.5: 2.5e-3, 0.9: 2e-3, 0.99: 2e-3, 0.999: 2e-3}[rho]  # a test that can fail
    B = res.solution.radiosity @ LUMINANCE
    bound = res.solution.error_bound * ref
    assert abs((res.patches.area @ B) / res.patches.area.sum() - ref) < 4 * standard_error + bound
    assert res.solution.error_bound < res.report["solver"]["tolerance"]
    # Texel by texel, within 4 of its total standard errors: at most a normal tail's share (6e-5)
    # and a few texels of heavy-tailed next-event samples near the edges, 0.1% of them.
    sd = np.hypot(se, propagated)
    assert np.mean(np.abs(y - ref) < 4 * sd) > 0.999


def _pair_variance(c, per, step):
    """The slow reference of estimates.mean_and_pair_var: mean of each run of `per` rows of c and
    sum over pairs (k, k + step), k in the even blocks of `step`, of the squared difference / per^2."""
    runs = c.reshape(-1, per, 3)
    k = np.arange(per)
    first = k[(k // step) % 2 == 0]
    d = runs[:, first + step] - runs[:, first]
    return runs.mean(1), (d ** 2).sum(1) / per ** 2


def test_grouped_means_are_each_groups_mean_with_the_others_at_zero():
    """The compiled means and collapsed-strata variances equal the slow reference: next-event
    samples (mean_var: 16 a texel, a 4 x 4 grid, paired along u2: step 4) and the gather rays'
    groups (consecutive pairs, each group's rows with the others' at 0); an odd count falls back
    to the i.i.d. formula."""
    from lightbake.rays import estimates
    from lightbake.stages.gather_rays import mean_var
    rng = np.random.default_rng(4)
    per, b, groups = 16, 50, 5
    c = rng.random((b * per, 3))
    of = rng.integers(0, groups, b * per)
    mean, var = np.empty((groups, b, 3)), np.empty((groups, b, 3))
    estimates.grouped_mean_and_var(c, of, per, mean, var)
    for g in range(groups):
        masked = np.where((of == g)[:, None], c, 0.0)
        m, v = _pair_variance(masked, per, 1)
        np.testing.assert_allclose(mean[g], m, rtol=1e-12)
        np.testing.assert_allclose(var[g], v, rtol=1e-12)
    m, v = mean_var(c, per)
    m_ref, v_ref = _pair_variance(c, per, 4)
    np.testing.assert_allclose(m, m_ref, rtol=1e-12)
    np.testing.assert_allclose(v, v_ref, rtol=1e-12)
    m, v = mean_var(c[:9 * b], 9)  # 3 x 3: odd, the i.i.d. formula
    runs = c[:9 * b].reshape(b, 9, 3)
    np.testing.assert_allclose(v, runs.var(1, ddof=1) / 9, rtol=1e-12)


@pytest.mark.parametrize("name", ["fence.glb", "tinted_glass.glb"])
def test_working_a_block_in_pieces_changes_no_result(tmp_path, monkeypatch, name):
    """gather_rays.PIECE_RAYS splits each block's work, not its random numbers: a block drawn whole
    and worked on in pieces of 16 texels gives the bytes of one worked on whole, with see-through
    surfaces too (MASK, BLEND), whose random choices follow each ray's place in its block's
    stream (Tracer.intersect's first)."""
    from lightbake import fixtures
    from lightbake.rays.tracer import Tracer
    src = fixtures.HERE / "materials" / name
    settings = Settings(quality="medium", resolution=64, denoise=False, seed=3)
    for piece in (1 << 30, 1 << 10):
        monkeypatch.setattr(gather_rays, "PIECE_RAYS", piece)
        calls = []
        intersect = Tracer.intersect
        monkeypatch.setattr(Tracer, "intersect",
                            lambda self, *a, **k: calls.append(k.get("first", 0)) or intersect(self, *a, **k))
        out = tmp_path / str(piece) / "o.glb"
        bake(src, out, settings)
        assert (max(calls) > 0) == (piece < 1 << 20)  # small pieces: casts that start inside a block
        monkeypatch.setattr(Tracer, "intersect", intersect)
    exrs = [sorted((tmp_path / str(p)).glob("*.exr")) for p in (1 << 30, 1 << 10)]
    assert exrs[0] and [e.read_bytes() for e in exrs[0]] == [e.read_bytes() for e in exrs[1]]


def test_smooth_normals_do_not_bias_the_direct_light_by_its_sample_counts(tmp_path):
    """A closed furnace as one smooth-shaded mesh (shading normals up to 55 degrees off the
    geometric ones along its edges), every face emitting 1: the direct light is 1 everywhere.
    Next-event samples once weighed by the shading cosine alone while the cosine rays, mirrored
    above the geometric surface, have another density: the MIS-combined mean was 1 - 1.04% at 4
    samples and 4 rays, 1 - 0.48% at 16 and 64 (issue 30's furnace deficit). Now each texel's
    estimate is unbiased: the area mean over 4 seeds is within 4 of its standard error, the
    texels' own (independent across texels and seeds), 0.18% here; the old code's mean, 1 - 1.23%,
    is 6.7 of them."""
    p = analytic.smooth_closed_box(tmp_path / "smooth.glb", 0.9, 1.0)
    r = stages.run(p, Settings(resolution=64))
    tx = r.texels
    v = np.flatnonzero(tx.valid)
    w = tx.area[v] / tx.area[v].sum()
    lights = direct.EmitterSampler(r.scene)
    means, variances = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        m, var, _ = direct.emitters(r.scene, tx, r.tracer, lights, 4, 4, rng)
        gm, gv, _, _, _ = gather_rays.gather_rays_cast(r.scene, tx, r.patches, r.atlas, r.tracer, lights, 4, 4, rng,
                                                       second=False)
        means.append(w @ (m + gm[0])[v, 0])
        variances.append(w ** 2 @ (var + gv[0])[v, 0])
    se = np.sqrt(np.sum(variances)) / len(means)
    assert abs(np.mean(means) - 1.0) < 4 * se, (np.mean(means), se)
    assert se < 0.003


def test_pair_sums_take_the_strata_steps_out_of_the_variance():
    """gather_rays.PairSums on synthetic texels: 2,000 patches of 16 texels (random areas), 64
    stratified samples each whose pairs' means step by 2 (an emitter's edge between two strata,
    the same for a patch's texels) under N(0, 0.3^2) noise. The variance of a texel's mean is
    0.3^2 / 64; plain collapsed strata give (2^2 + 2 x 0.3^2) / 128, 23x more. PairSums' estimate,
    averaged over the patches, has a relative standard error of about sqrt(2 / (2,000 x 15 x 32))
    = 0.0014 (chi-square with the patches' degrees of freedom): within 1% (7 of them)."""
    import types

    from lightbake.stages.gather_rays import PairSums
    rng = np.random.default_rng(5)
    q, per, n, sigma = 2000, 16, 64, 0.3
    t = q * per
    class Sized(types.SimpleNamespace):
        def __len__(self):
            return self.size

    patches = Sized(texel_patch=np.repeat(np.arange(q), per), size=q)
    texels = Sized(valid=np.ones(t, bool), area=rng.uniform(0.2, 1.0, t), size=t)
    mean_step = np.where(np.arange(n) % 2, 2.0, 0.0)
    x = mean_step + sigma * rng.standard_normal((t, n))
    samples = np.repeat(x[..., None], 3, 2)
    d = samples[:, 1::2] - samples[:, 0::2]
    own = (d ** 2).sum(1) / n ** 2  # collapsed strata (estimates.mean_and_pair_var)
    sums = PairSums(patches, texels, n)
    sums.add(np.arange(t), d)
    v = sums.variance(own)
    truth = sigma ** 2 / n
    assert own[:, 0].mean() > 20 * truth
    assert abs(v[:, 0].mean() / truth - 1) < 0.01, v[:, 0].mean() / truth


def test_the_propagated_errors_lookups_are_the_gathers_means_in_one_pass():
    """estimates.lookup_means (every probe of the propagated error looked up in one pass over the
    hits) gives lookup_mean_and_var's means bit for bit, three columns at a time as that kernel
    takes them, and for a second bounce's rows of patches numpy's masked mean bit for bit. Hits
    include misses (-2), nothing (-1) and rows past the table, which count 0."""
    from lightbake.rays import estimates
    rng = np.random.default_rng(11)
    q, K = 500, 7
    table = rng.random((q, K))
    hits = rng.integers(-2, q + 3, (300, 64)).astype(np.int32)
    means = np.empty((len(hits), K))
    estimates.lookup_means(hits, table, means)
    for a in range(0, K, 3):
        part = np.zeros((q, 3))
        part[:, :min(3, K - a)] = table[:, a:a + 3]
        mean, var = np.empty((len(hits), 3)), np.empty((len(hits), 3))
        estimates.lookup_mean_and_var(hits, part, mean, var)
        assert np.array_equal(means[:, a:a + 3], mean[:, :min(3, K - a)])
    patch = rng.integers(-1, q, (200, 16)).astype(np.int64)
    arriving = np.empty((len(patch), K))
    estimates.lookup_means(patch, table, arriving)
    expected = np.where((patch >= 0)[..., None], table[np.maximum(patch, 0)], 0.0).mean(1)
    assert np.array_equal(arriving, expected)

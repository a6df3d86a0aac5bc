"""Adaptive sampling (issue 18): samples go where a texel's estimate is not there yet, the bake
stops when each texel's relative 95% half-width is under --target-error, and that half-width
means what it says against a converged bake."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lightbake import Settings, bake
from lightbake.core.colour import LUMINANCE
from lightbake.io.images import read_exr
from lightbake.stages import adaptive

CORNELL = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "cornell.glb"
S = Settings(resolution=64, denoise=False, seed=4)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    d = tmp_path_factory.mktemp("adaptive")
    return {
        "fixed": bake(CORNELL, d / "fixed.glb", S.replace(target_error=0)),
        "adaptive": bake(CORNELL, d / "adaptive.glb", S.replace(target_error=0.08, error_map=True)),
        "converged": bake(CORNELL, d / "ref.glb", S.replace(target_error=0, gather_rays=4096, emitter_samples=1024,
                                                            seed=99)),
        "folder": d,
    }


P = Settings(resolution=48, denoise=False, seed=3)


@pytest.fixture(scope="module")
def penumbra(tmp_path_factory):
    """A scene where adaptive sampling pays (_penumbra): the noise is in a few texels."""
    d = tmp_path_factory.mktemp("penumbra")
    scene = _penumbra(d / "penumbra.glb")
    return {"scene": scene, "folder": d,
            "fixed": bake(scene, d / "fixed.glb", P.replace(target_error=0)),
            "adaptive": bake(scene, d / "adaptive.glb", P.replace(target_error=0.02))}


def test_the_rounds_say_what_they_cost_and_why_they_stopped(penumbra):
    fixed, r = penumbra["fixed"], penumbra["adaptive"]
    a = r.report["adaptive"]
    assert a["target_error"] == 0.02 and len(a["rounds"]) >= 2
    counts = [x["texels"] for x in a["rounds"]]
    assert counts == sorted(counts, reverse=True)  # a texel that stops never comes back
    assert [x["samples"] for x in a["rounds"]] == [64 * 2 ** k for k in range(len(a["rounds"]))]
    assert a["rays"] == sum(x["rays"] for x in a["rounds"]) > 0
    assert r.report["rays"]["total"] == fixed.report["rays"]["total"] + a["rays"]
    assert "skipped" in fixed.report["adaptive"]
    # Every texel one sees (and casts rays from) stopped for one reason; the last of them ended the rounds.
    stops = a["texels_stopped"]
    assert set(stops) == set(adaptive.REASONS) and a["stopped"] in adaptive.REASONS
    assert sum(stops.values()) == int((adaptive.seen(r.texels) & r.texels.valid).sum())
    assert stops["not_paying"] > 0 and stops[a["stopped"]] > 0
    # The default budget (ADAPTIVE_SHARE of the rays before the rounds) was not what stopped them here.
    assert a["max_rays"] == int(0.5 * fixed.report["rays"]["total"]) and a["rays"] <= a["max_rays"]
    assert a["half_width"]["median"] <= fixed.report["adaptive"]["half_width"]["median"]


def test_samples_go_where_the_estimate_was_not_there_yet_and_more_pays(penumbra):
    """The first round's texels, from the same first pass (same seed): over the target, and whose
    round buys PAYING times the squared error per ray of the mean texel's (no denoiser here: reach 1)."""
    fixed, r = penumbra["fixed"], penumbra["adaptive"]
    g = fixed.gathered
    seen = adaptive.seen(r.texels)
    h0 = adaptive.half_width(g, seen)
    lum_var = adaptive.luminance_error(g.std_error) ** 2
    lit = seen & (g.value.max(1) > 0)
    over = seen & r.texels.valid & (h0 > 0.02)
    pays = lum_var / 64 >= adaptive.PAYING * np.mean(lum_var[lit] / 64)
    assert r.report["adaptive"]["rounds"][0]["texels"] == int((over & pays).sum()) > 0
    # those over the target that do not pay stop before it (others may stop so after a round)
    assert r.report["adaptive"]["texels_stopped"]["not_paying"] >= int((over & ~pays).sum()) > 0


def test_the_budget_bounds_the_rounds(penumbra):
    """--max-rays: the bake's rays stay within it, the rounds take what it leaves, and say so."""
    before = penumbra["fixed"].report["rays"]["total"]
    unbounded = penumbra["adaptive"].report["adaptive"]["rays"]  # what the rounds cast within the default budget
    assert unbounded > 3000
    for extra in (0, unbounded // 3, 2 * unbounded // 3):
        r = bake(penumbra["scene"], penumbra["folder"] / f"budget{extra}.glb",
                 P.replace(target_error=0.02, max_rays=before + extra))
        a = r.report["adaptive"]
        assert r.report["rays"]["total"] <= before + extra and a["max_rays"] == extra
        assert a["stopped"] == "budget" and a["texels_stopped"]["budget"] > 0
        # the budget is spent texel by texel, at the last batch's rays a texel-sample with a margin of
        # MARGIN: the rounds use most of what they are left, not a little of it
        assert (a["rays"] == 0) if extra == 0 else (a["rays"] > 0.5 * extra)


def test_a_huge_target_needs_no_round(bakes):
    r = bake(CORNELL, bakes["folder"] / "huge.glb", S.replace(target_error=5.0))
    a = r.report["adaptive"]
    assert a["rounds"] == [] and a["rays"] == 0 and a["stopped"] == "target_met"
    assert a["texels_stopped"]["target_met"] == sum(a["texels_stopped"].values()) > 0


def _covered(bakes, scale: float = 1.0) -> np.ndarray:
    """Whether each texel one sees (and the reference lights) has |Y - Y_ref| within the two bakes'
    total 95% half-widths combined, both scaled by `scale`: (texels,) bool."""
    r, ref = bakes["adaptive"], bakes["converged"]
    seen = adaptive.seen(r.texels) & (ref.gathered.value.max(1) > 0)
    y, y_ref = r.gathered.value @ LUMINANCE, ref.gathered.value @ LUMINANCE
    a = r.half_width_total * np.maximum(y, adaptive.FLOOR * y[seen].mean())
    a_ref = ref.half_width_total * np.maximum(y_ref, adaptive.FLOOR * y_ref[seen].mean())
    return (np.abs(y - y_ref) <= scale * np.hypot(a, a_ref))[seen]


def test_the_half_width_covers_the_converged_value_as_a_95_percent_interval_would(bakes):
    """Against a bake with 64 times the gather rays (another seed): the difference of the two is
    within the two bakes' total 95% half-widths combined, sqrt(a^2 + a_ref^2) (absolute: the
    relative half-width times max(Y, FLOOR x the mean), report error.texel_half_width_total: the
    gather's Monte Carlo error and the radiosity's propagated error, which the reference has as
    much of as the bake, its form factors and patches being as many), 95% of the time.

    The count is the texels (1,305; 1,306 at other seeds). Over seeds 0-11 (reference seed + 100)
    the coverage read 0.959-0.973 (0.971, 0.969, 0.962, 0.969, 0.963, 0.973, 0.959, 0.964, 0.965,
    0.965, 0.970, 0.972): standard deviation 0.0044, the binomial one for 1,306 independent draws
    at 0.967 being 0.0050, so the texels' coverages are as good as independent here (the
    patches, 150, were the count before: band 0.880-0.993, which passed half-widths scaled by 0.8
    and 1.25). Their mean, 0.967 +- 0.0013, is above 0.95: the half-widths are conservative here
    by about 9% (mean squared error over the stated variance 0.78-0.87; the gather's alone
    0.83-0.93: collapsed strata over-state a stratified estimate's variance, and the form-factor
    rows' multinomial variance, which leaves out their rays' stratification, adds 5-6% of the
    variance). So the band tells a true 95% interval from one 0.8 or 1.25 times it, each side at
    probability 0.999 (binomial, n texels): its floor is the 0.0005 quantile for 0.95 (0.929; a
    half-width 0.8 times a true one covers 0.883 and reads under 0.911 with probability 0.9995),
    its ceiling the 0.0005 quantile for what 1.25 times a true half-width covers, 0.986 (0.974).
    The binomial band for 0.95 alone, 0.929-0.969, fails 5 of those 12 seeds for the
    conservatism above, not for a wrong half-width; this band fails none. Measured here (seed 4,
    reference 99): 0.966; with both half-widths scaled by 0.8, 0.919, by 1.25, 0.991: both
    fail, and the test asserts that they do."""
    from scipy.stats import binom, norm
    covered = _covered(bakes)
    n = len(covered)
    wide = 2 * norm.cdf(1.25 * adaptive.Z95) - 1  # what 1.25 times a true 95% half-width covers
    lo, hi = binom.ppf(0.0005, n, 0.95) / n, binom.ppf(0.0005, n, wide) / n
    assert binom.ppf(0.9995, n, 2 * norm.cdf(0.8 * adaptive.Z95) - 1) / n < lo < 0.95 < binom.ppf(0.9995, n, 0.95) / n < hi
    assert n > 1000 and lo <= covered.mean() <= hi, (covered.mean(), lo, hi, n)
    for scale in (0.8, 1.25):
        assert not lo <= _covered(bakes, scale).mean() <= hi, (scale, _covered(bakes, scale).mean(), lo, hi)


def test_the_error_map_holds_each_texel_s_half_width(bakes):
    """The total half-width (the gather's and the propagated error: report texel_half_width_total)."""
    r, d = bakes["adaptive"], bakes["folder"]
    assert r.report["lightmaps"][0]["error_map"] == "adaptive_error0.exr"
    img = read_exr(str(d / "adaptive_error0.exr"))
    tx = r.texels
    seen = adaptive.seen(tx)
    want = r.half_width_total
    rows = np.flatnonzero(seen & (tx.atlas == 0))
    np.testing.assert_allclose(img[tx.y[rows], tx.x[rows], 0], want[rows], rtol=1e-6)
    assert np.percentile(want[seen & (r.gathered.value.max(1) > 0)], 95) == pytest.approx(
        r.report["error"]["texel_half_width_total"]["p95"])


def _penumbra(path: Path) -> Path:
    """A grey floor (4 m square) under a small bright emitter (0.5 m square, 2 m up, facing down)
    and a double-sided board 1 m up covering the floor's half x < 0: a penumbra 0.5 m wide along
    x = 0 (the emitter's width, the board half-way), where next-event samples are partly blocked."""
    from lightbake.fixtures.analytic import add_quad, write
    from lightbake.io import gltfdoc

    def build(doc, blob):
        grey = gltfdoc.add_material(doc, "floor", (0.5, 0.5, 0.5, 1))
        board = gltfdoc.add_material(doc, "board", (0.5, 0.5, 0.5, 1), double_sided=True)
        lamp = gltfdoc.add_material(doc, "lamp", (0.5, 0.5, 0.5, 1), emissive=(1, 1, 1), emissive_strength=50.0)
        add_quad(doc, blob, "floor", [(-2, 0, 2), (2, 0, 2), (2, 0, -2), (-2, 0, -2)], grey)
        add_quad(doc, blob, "board", [(-2.5, 1, 2.5), (0, 1, 2.5), (0, 1, -2.5), (-2.5, 1, -2.5)], board)
        add_quad(doc, blob, "lamp", [(-0.25, 2, -0.25), (0.25, 2, -0.25), (0.25, 2, 0.25), (-0.25, 2, 0.25)], lamp)
    return write(build, path)


def test_where_it_pays_adaptive_sampling_beats_more_samples_everywhere(penumbra, tmp_path):
    """On a small emitter's penumbra the noise is in a few texels: the rounds spend their rays there
    and reach a smaller error against a converged bake than a bake of twice the samples everywhere,
    with fewer rays (about 170,000 against 257,000). The margin: the error is RMS over about 1,400
    texels, and the reference (1,024 samples) has about a quarter of the bake's noise; over seeds 3
    and 4 the ratio was 0.87 and 0.60 (0.76 and 0.54 with PAYING 1, 1.00 and 0.75 with 4), so 0.95
    holds the seed's spread while failing a sampler that pays no better than sampling everywhere."""
    scene, on = penumbra["scene"], penumbra["adaptive"]
    ref = bake(scene, tmp_path / "ref.glb", P.replace(target_error=0, gather_rays=1024, emitter_samples=1024, seed=17))
    twice = bake(scene, tmp_path / "twice.glb", P.replace(target_error=0, gather_rays=128, emitter_samples=32))
    seen = adaptive.seen(ref.texels) & ref.texels.valid

    def err(r):
        d = (r.gathered.value - ref.gathered.value)[seen]
        return float(np.sqrt((d ** 2).sum() / (ref.gathered.value[seen] ** 2).sum()))
    a = on.report["adaptive"]
    assert a["rays"] > 0 and a["texels_stopped"]["not_paying"] > 0
    assert on.report["rays"]["total"] < twice.report["rays"]["total"]
    assert err(on) < 0.95 * err(twice), (err(on), err(twice))


def test_max_rays_from_the_command_line_and_a_settings_file(tmp_path, capsys):
    """--max-rays as a flag and as a --settings key (the flag wins); a negative budget is refused."""
    from lightbake.cli.main import main
    toml = tmp_path / "s.toml"
    toml.write_text("max-rays = 1\nresolution = 32\n")
    assert main(["bake", str(CORNELL), "-o", str(tmp_path / "a.glb"), "--settings", str(toml), "--json"]) == 0
    rep = json.loads((tmp_path / "a.report.json").read_text())
    assert rep["settings"]["max_rays"] == 1 and rep["adaptive"]["rays"] == 0 and rep["adaptive"]["stopped"] == "budget"
    before = rep["rays"]["total"]
    assert main(["bake", str(CORNELL), "-o", str(tmp_path / "b.glb"), "--settings", str(toml), "--json",
                 "--max-rays", str(before + 5000)]) == 0
    rep = json.loads((tmp_path / "b.report.json").read_text())
    assert rep["settings"]["max_rays"] == before + 5000 and 0 < rep["adaptive"]["rays"] <= 5000
    assert rep["rays"]["total"] <= before + 5000
    capsys.readouterr()
    assert main(["bake", str(CORNELL), "-o", str(tmp_path / "c.glb"), "--max-rays", "-3"]) == 2
    assert "max rays must be a whole number >= 0" in capsys.readouterr().err


def _cells(points: np.ndarray, gx: int, gy: int) -> np.ndarray:
    """(m, n) the row-major cell of a gx x gy grid on [0,1)^2 that each point (m, n, 2) lies in."""
    c = np.floor(points * np.array([gx, gy])).astype(np.int64)
    return c[..., 1] * gx + c[..., 0]


def test_a_round_s_directions_refine_the_first_pass_s_strata():
    """gather_rays.Strata, on the real points (u1, u2) of 500 texels' 64 first-pass rays, jittered in
    an 8 x 8 grid as kernels._strata does: after each of the 4 rounds (MAX_FACTOR 16) the union of
    the texel's passes has exactly one point in each cell of the doubled grid, 8 x 8 -> 16 x 8 ->
    16 x 16 -> 32 x 16 -> 32 x 32 (an exact count: an independent second pass would leave cells
    empty), each point's code says which 1/16 of its cell it lies in, and a round's point is in
    either half of its coarse cell equally often (over the first pass's randomness it is uniform
    there, so the pass alone is unbiased): 500 x 64 points, binomial standard deviation
    sqrt(n / 4) = 89, so a band of 5 of them (445) cannot fail by chance."""
    from lightbake.stages.gather_rays import SUB, Strata, first_codes
    rng = np.random.default_rng(5)
    m, side = 500, 8
    jitter = rng.random((m * side * side, 2))
    k = np.arange(side * side)
    base = np.stack([k % side, k // side], 1)
    points = ((base[None] + jitter.reshape(m, -1, 2)) / side)  # (m, 64, 2), ray k in cell k
    rows = np.arange(10, 10 + m)
    strata = Strata.first(rows, first_codes(jitter).reshape(m, -1))
    assert (_cells(points, 8, 8) == k).all()
    for grid in ((16, 8), (16, 16), (32, 16), (32, 32)):
        n, (gx0, gy0) = strata.rays, (strata.gx, strata.gy)
        new, codes = strata.complement(rows, rng.random((m * n, 2)))
        new = new.reshape(m, n, 2)
        assert (_cells(new, gx0, gy0) == np.arange(n)).all()  # ray k of a round in cell k of the union so far
        axis = 0 if gx0 == gy0 else 1
        left = (np.floor(new[..., axis] * 2 * (gx0, gy0)[axis]) % 2 == 0).sum()
        assert abs(left - m * n / 2) < 5 * np.sqrt(m * n / 4), left
        strata = strata.refined(rows, codes)
        points = np.concatenate([points, new], 1)
        assert (strata.gx, strata.gy) == grid and strata.rays == 2 * n
        cell = _cells(points, *grid)
        assert (np.sort(cell, 1) == np.arange(2 * n)).all()  # one point in each cell of the finer grid
        # the codes: each cell's point's place in it, to 1/SUB a side
        order = np.argsort(cell, 1)
        p = np.take_along_axis(points, order[..., None], 1)
        kk = np.arange(2 * n)
        frac = p * np.array(grid) - np.stack([kk % grid[0], kk // grid[0]], 1)
        q = strata.codes.astype(np.int64)
        for a, bits in ((0, q & (SUB - 1)), (1, q >> 4)):
            # a coordinate's code has one bit fewer of it for each halving of that axis (low bits zero)
            halvings = int(np.log2(grid[a] // side))
            keep = SUB >> halvings
            assert (bits // (SUB // keep) == np.floor(frac[..., a] * keep)).all()

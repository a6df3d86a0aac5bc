"""Adaptive sampling (the gather's last part): more samples where a texel's estimate is not there
yet and where more samples pay, in rounds, until every texel is done or the ray budget is spent.

After the first pass and the final gather, each texel's relative 95% half-width is h = z se /
max(Y, floor): luminance, z = 1.96, se the standard error of the texel's value, and floor FLOOR
of the mean lightmap luminance, so that a texel in the dark is measured against the light one sees
around it (`relative_half_width`). The rounds are driven by the gather's own Monte Carlo standard
error alone (the variance of its samples, which falls as 1/samples): `half_width` is what the
report and the error maps give, and whatever else it may come to hold (an error propagated from
the radiosity) neither starts nor stops a round, and is carried through the rounds unchanged.

A texel gets a round (as many samples again as it has, emitter samples and gather rays alike, so
that its total doubles) while all of these hold; the first that fails is its reason to stop:
- target_met: its half-width is over --target-error;
- denoiser: the denoiser would not bring it under the target anyway. In a region the denoiser
  filters (stages.lightmap: a chart's connected texels, MIN_REGION_TEXELS or more) a texel whose
  m 8-neighbours of its region agree with it within their noise (two standard errors of the
  difference) is taken at h / sqrt(1 + m): the filter averages at least those;
- not_falling: its half-width fell as 1/sqrt(samples) in its last round (within FALLING): where
  it does not, the variance estimate is dominated by rare samples and more of them buy little;
- not_paying: a round buys, per ray, at least PAYING times the reduction of the squared error
  after denoising that a round of the first pass's mean texel would: se^2 / (m' samples) >=
  PAYING x the mean over the lit texels of se_0^2 / (m'_0 samples_0), absolute luminance, m' =
  1 + m where the denoiser reaches. The error one measures a bake by, the relative RMS over the
  texels, is absolute: a dark texel's large relative half-width is a small error there. PAYING is
  measured so that a ray of the rounds is not worse spent than a ray of a uniformly denser bake;
- budget: the rounds stop before they would pass --max-rays (the bake's rays for its light in
  all; by default ADAPTIVE_SHARE of the rays before the rounds); within a round the texels that
  gain most per ray go first;
- max_samples: MAX_FACTOR times the quality's samples.
A pass is an unbiased estimate of the texel's Monte Carlo part (emitters, the environment, the
gather rays and the indirect light they bring; punctual lights are exact), and passes combine in
proportion to their samples. The solve keeps the first pass's direct light as its source: a patch
averages it over many texels.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import Gathered
from lightbake.core.half_width import FLOOR, Z95, luminance_error, relative_half_width  # noqa: F401 (adaptive.FLOOR, ...)
from lightbake.stages import gather as gather_stage
from lightbake.stages import gather_rays as gather_rays_module
from lightbake.stages.direct import EmitterSampler, emitters, environment
from lightbake.stages.gather_rays import PairSums, gather_rays_cast
from lightbake.stages.lightmap import MIN_REGION_TEXELS

STAGE = "gather"
MAX_FACTOR = 16  # at most this many times the quality's samples a texel
BATCH_RAYS = 1 << 24  # gather rays a batch of a round's texels (their hits: 64 MB)
# A round doubles the samples, so the half-width should fall by 1/sqrt(2); it is said not to fall
# when it falls by less than FALLING / sqrt(2) (0.85). The ratio's own noise: with n samples the
# pooled estimate's standard error over the old one is sqrt((1 + F) / 4), F the ratio of the two
# halves' sample variances, F(n-1, n-1): its standard deviation about 0.25 at n = 64, so the ratio's
# about 0.06 / 0.71 = 9%; 1.2 is two of those above the expected, more where the variance is real.
FALLING = 1.2
# A round pays when it buys at least PAYING times the squared error per ray that a round of the
# first pass's mean texel would. A uniformly denser bake buys more than 1/samples would say: its
# gather rays are stratified on a finer grid as they grow (rays.sampling.stratified), while a round
# is a pass of its own. Measured (benchmarks/adaptive.py), the decimated interior at target 0.1:
# the rays the rounds cast, and the error after denoising against what a uniform bake of as many
# rays reaches: PAYING 0.25: 4.7 M, 0.0152 against 0.0142; 1: 1.8 M, 0.0171 against 0.0169; 2:
# 0.9 M, 0.0173 against 0.0181; 4: 0.5 M, 0.0181 against 0.0186. On a small emitter's penumbra
# (tests/test_adaptive.py, seeds 3 and 4) the error over that of twice the samples everywhere:
# 0.76 and 0.54 at 1, 0.87 and 0.60 at 2, 1.00 and 0.75 at 4.
PAYING = 2.0
AGREE = 2.0  # standard errors of the difference within which two neighbouring texels agree
MARGIN = 1.25  # a batch's rays are estimated at this much more than the last batch's rate, for the budget
REASONS = ("target_met", "denoiser", "not_falling", "not_paying", "budget", "max_samples")


@dataclass(frozen=True)
class Refined:
    """gathered: the lightmap values after the rounds; samples: (t,) int64 gather rays each texel
    has (the quality's, times a power of two); rounds: [{samples, texels, rays}] per round;
    half_width: (t,) the relative 95% half-width after (half_width); seconds: what the rounds
    took; stopped: why the rounds ended (one of REASONS, or None without a round to run);
    reasons: (t,) int8 index into REASONS of why each texel one sees got no more rounds (-1: not
    seen); budget: the rays the rounds could cast."""

    gathered: Gathered
    samples: np.ndarray
    rounds: list
    half_width: np.ndarray
    seconds: float
    stopped: str | None = None
    reasons: np.ndarray | None = None
    budget: int = 0


def seen(texels) -> np.ndarray:
    """(t,) bool: the texels one can see: shown in the images, and not in a gap (Texels.covered)."""
    return texels.shown if texels.covered is None else texels.shown & ~texels.covered


def half_width(gathered: Gathered, shown: np.ndarray) -> np.ndarray:
    """(t,) the reported relative 95% half-width of each texel's value (the report, --error-map)."""
    return relative_half_width(gathered.value, gathered.std_error, shown)


def neighbours_agreeing(texels, atlas, region: np.ndarray, value: np.ndarray, std_error: np.ndarray,
                        shown: np.ndarray) -> np.ndarray:
    """(t,) int: how many of each shown texel's 8 atlas neighbours are in its region, shown, and
    within AGREE standard errors of the difference of its luminance; 0 for a texel in a region the
    denoiser leaves alone (fewer than MIN_REGION_TEXELS shown texels) or not shown."""
    y = value @ LUMINANCE
    var = luminance_error(std_error) ** 2
    count = np.zeros(len(y), np.int64)
    size = np.bincount(region[shown], minlength=int(region.max(initial=-1)) + 1) if shown.any() else np.zeros(0, int)
    for k, (w, h) in enumerate(atlas.sizes):
        rows = np.flatnonzero(shown & (texels.atlas == k))
        if len(rows) == 0:
            continue
        grid = np.full((int(h) + 2, int(w) + 2), -1, np.int64)  # a border of -1: no wrap at the edges
        ty, tx = texels.y[rows].astype(np.int64) + 1, texels.x[rows].astype(np.int64) + 1
        grid[ty, tx] = rows
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == 0 and dx == 0:
                    continue
                other = grid[ty + dy, tx + dx]
                ok = other >= 0
                j = np.where(ok, other, 0)
                ok &= region[j] == region[rows]
                ok &= np.abs(y[j] - y[rows]) <= AGREE * np.sqrt(var[j] + var[rows])
                count[rows] += ok
    big = np.zeros(len(y), bool)
    big[shown] = size[region[shown]] >= MIN_REGION_TEXELS
    return np.where(big, count, 0)


def refine(scene, texels, patches, atlas, tracer, surface, gathered: Gathered, punctual: np.ndarray,
           direct_variance: np.ndarray, reflected: np.ndarray, target: float, emitter_samples: int, gather_rays: int,
           rng: np.random.Generator, budget: int | None = None, denoise: bool = True,
           cells: np.ndarray | None = None) -> Refined:
    """Rounds of more samples for the texels whose half-width is over target, while they pay and
    the budget lasts (see the module). punctual: (t, 3) the exact part of the direct light;
    direct_variance: (t, 3) the variance of the first pass's direct light; reflected: (q, 3) the
    patches' reflected radiosity, which the new gather rays' hits take; budget: the most rays the
    rounds may cast (None: no bound); denoise: whether the lightmap stage denoises (the first
    pass's indirect variance is gathered.std_error^2 less direct_variance: the gather's,
    gather.indirect_mean_and_variance, which each round's pass takes too, over the round's texels
    of each patch, and its direct light's pooled as run.bake pools the first's);
    cells: (t, gather_rays) uint8 where each of the first pass's gather rays lies in its stratum
    (gather_rays_cast's cells_out; a square count): each round's gather rays then refine the
    strata of the texel's rays so far (gather_rays.Strata), else a round is a pass of its own."""
    t0 = time.perf_counter()
    shown = seen(texels)
    samples = np.where(texels.valid, gather_rays, 0).astype(np.int64)
    stoch_d = gathered.direct - punctual
    var_d = np.array(direct_variance, np.float64)
    var_i = np.maximum(gathered.std_error ** 2 - var_d, 0.0)  # the gather's indirect part (stages.gather)
    ind = gathered.indirect.copy()
    region = patches.texel_region
    budget = None if budget is None else max(int(budget), 0)
    spent = 0
    # rays a texel-sample costs: from the first pass (punctual shadow rays included: an overestimate), then measured
    rate = max((gathered.rays["direct"] + gathered.rays["gather"]) / max(int(texels.valid.sum()) * max(gather_rays, 1), 1),
               1.0)

    def state(var):
        se = np.sqrt(var)
        value = ind + stoch_d + punctual
        h = relative_half_width(value, se, shown)
        m = neighbours_agreeing(texels, atlas, region, value, se, shown) if denoise else np.zeros(len(shown), np.int64)
        return h, 1 + m, luminance_error(se) ** 2

    h, reach, lum_var = state(var_d + var_i)
    lit = shown & ((ind + stoch_d + punctual).max(1) > 0)
    # a uniformly denser first pass's gain per ray: the mean over the lit texels of se^2 / (reach samples)
    bar = PAYING * float(np.mean(lum_var[lit] / (reach[lit] * np.maximum(samples[lit], 1)))) if lit.any() else 0.0
    reasons = np.full(len(texels), -1, np.int8)
    active = shown & texels.valid & (samples > 0)
    last_h = np.full(len(texels), np.nan)  # each texel's half-width before its last round
    rounds, stopped, added = [], None, [0, 0]
    factor = 1
    lights = EmitterSampler(scene, surface) if gather_rays > 0 else None
    strata = None
    if cells is not None and gather_rays_module.is_square(gather_rays) and cells.shape[1] == gather_rays:
        first = np.flatnonzero(active)
        strata = gather_rays_module.Strata.first(first, cells[first])
    while gather_rays > 0 and active.any():
        was = active.copy()
        _stop_done(active, reasons, h, reach, last_h, lum_var, samples, bar, target)
        need = np.flatnonzero(active)
        if len(need) == 0:  # the reason the last of them stopped for ends the rounds
            last = reasons[was & ~active]
            stopped = REASONS[int(np.bincount(last, minlength=len(REASONS)).argmax())] if len(last) else None
            break
        if factor >= MAX_FACTOR:
            reasons[need] = REASONS.index("max_samples")
            stopped = "max_samples"
            break
        ne, ng = emitter_samples * factor, gather_rays * factor
        gain = lum_var[need] / (reach[need] * samples[need])
        need = need[np.argsort(-gain, kind="stable")]  # the most gain per ray first, for the budget
        if budget is not None:
            need, cut = _within_budget(need, budget - spent, rate * MARGIN * ng, reasons, active)
            stopped = "budget" if cut else stopped
        order = np.sort(need)
        cast = [0, 0]
        # this round's pass, kept apart until its variances are estimated over the round's texels
        new_d, new_var_d, new_i, own_i = (np.zeros((len(texels), 3)) for _ in range(4))
        pair_sums = PairSums(patches, texels, ng) if ng % 2 == 0 else None  # the texels the batches add
        round_strata = None if strata is None else strata.select(order)
        done_codes = []  # (rows, codes) of the batches, for the strata of the next round
        for rows in np.array_split(order, max(-(-len(order) * ng // BATCH_RAYS), 1)):  # bounded memory: hits are 4 bytes a ray
            if len(rows) == 0:
                continue
            if budget is not None:  # the rate measured on the last batch may have risen
                rows, cut = _within_budget(rows, budget - spent - sum(cast), rate * MARGIN * ng, reasons, active)
                stopped = "budget" if cut else stopped
                if len(rows) == 0:
                    continue
            mask = np.zeros(len(texels), bool)
            mask[rows] = True
            sub = dataclasses.replace(texels, valid=mask)
            codes = None if round_strata is None else np.zeros((len(rows), ng), np.uint8)
            d_rays, g_rays = _batch_pass(scene, sub, patches, atlas, tracer, lights, ne, ng, rng, reflected, rows, pair_sums,
                                         (new_d, new_var_d, new_i, own_i), round_strata, codes)
            if codes is not None:
                done_codes.append((rows, codes))
            samples[rows] += ng
            rate = max((d_rays + g_rays) / (len(rows) * ng), 1e-9)
            cast[0] += d_rays
            cast[1] += g_rays
        refined = order[samples[order] == 2 * ng]
        _combine_round(patches, texels, refined, samples, ng, (new_d, new_var_d, new_i, own_i),
                       (stoch_d, var_d, ind, var_i), pair_sums)
        last_h[refined] = h[refined]
        if round_strata is not None and done_codes:
            rows_done = np.concatenate([r for r, _ in done_codes])
            strata = round_strata.refined(rows_done, np.concatenate([c for _, c in done_codes]))
        spent += sum(cast)
        added[0] += cast[0]
        added[1] += cast[1]
        if len(refined):
            rounds.append({"samples": int(ng), "texels": int(len(refined)), "rays": int(sum(cast))})
        h, reach, lum_var = state(var_d + var_i)
        factor *= 2
        if stopped == "budget":
            break
    direct = punctual + stoch_d
    gathered = Gathered(value=direct + ind, direct=direct, indirect=ind, std_error=np.sqrt(var_d + var_i),
                        rays={"direct": gathered.rays["direct"] + added[0], "gather": gathered.rays["gather"] + added[1]})
    return Refined(gathered=gathered, samples=samples, rounds=rounds, half_width=half_width(gathered, shown),
                   seconds=time.perf_counter() - t0, stopped=stopped, reasons=reasons,
                   budget=-1 if budget is None else budget)


def _within_budget(rows: np.ndarray, left: float, per_texel: float, reasons: np.ndarray, active: np.ndarray) -> tuple:
    """(rows cut to those `left` rays pay for at per_texel rays each, whether any was cut); the cut
    ones stop for the budget (their reasons and active set in place)."""
    keep = int(max(left, 0) // per_texel)
    if keep >= len(rows):
        return rows, False
    reasons[rows[keep:]] = REASONS.index("budget")
    active[rows[keep:]] = False
    return rows[:keep], True


def _stop_done(active, reasons, h, reach, last_h, lum_var, samples, bar: float, target: float) -> None:
    """The active texels that are done stop (in place), each for the first of the module's reasons
    target_met, denoiser, not_falling and not_paying that holds (their codes 0 to 3)."""
    for code, done in ((0, h <= target), (1, h / np.sqrt(reach) <= target),
                       (2, np.isfinite(last_h) & (h > FALLING * last_h / np.sqrt(2))),
                       (3, lum_var / (reach * np.maximum(samples, 1)) < bar)):
        reasons[active & done] = code
        active &= ~done


def _batch_pass(scene, sub, patches, atlas, tracer, lights, ne: int, ng: int, rng, reflected: np.ndarray, rows: np.ndarray,
                pair_sums, out: tuple, strata=None, codes: np.ndarray | None = None) -> tuple[int, int]:
    """One pass of ne emitter samples and ng gather rays over the texels rows (sub: the texels with
    only those valid), written into out's rows: (direct light, its variance, indirect light, its
    own variances), (t, 3) each. strata: the texels' gather directions so far, which the pass's
    refine (gather_rays.Strata.complement; None: a pass of its own), codes (len(rows), ng) then
    filled with the new rays' (rows sorted). Returns the rays cast for the direct light and by the gather."""
    new_d, new_var_d, new_i, own_i = out
    e, e_var, e_rays = emitters(scene, sub, tracer, lights, ne, ng, rng)
    s, s_var, s_rays = environment(scene, sub, tracer, scene.environment, ne, ng, rng)
    gm, gv, hits_new, g_rays, more = gather_rays_cast(scene, sub, patches, atlas, tracer, lights, ne, ng, rng, compact=True,
                                                      strata=strata, cells_out=codes)
    table = reflected if more is None else np.concatenate([reflected, more.reflected(reflected)])
    i2, v2 = gather_stage.indirect_mean_and_variance(patches, sub, hits_new, table, rows, sums=pair_sums)
    new_d[rows] = (e + s + gm[0])[rows]
    new_var_d[rows] = (e_var + s_var + gv[0])[rows]
    new_i[rows], own_i[rows] = i2[rows], v2[rows]
    return int(e_rays + s_rays), int(g_rays)


def _combine_round(patches, texels, done_rows: np.ndarray, samples: np.ndarray, ng: int, new: tuple, running: tuple,
                   pair_sums) -> None:
    """Fold a round's pass into the running estimates (in place) of the texels done_rows that it
    brought to samples = 2 ng: passes combine in proportion to their samples. new: the pass's
    direct light, its variance, its indirect light and that's own variances, (t, 3) each; running:
    the direct light, its variance, the indirect light and its variance. One variance estimator
    with the first pass (stages.gather): the direct light's pooled over the round's texels of each
    patch, the indirect's strata differences taken out there."""
    new_d, new_var_d, new_i, own_i = new
    stoch_d, var_d, ind, var_i = running
    if not len(done_rows):
        return
    round_texels = dataclasses.replace(texels, valid=np.isin(np.arange(len(texels)), done_rows))
    new_var_d = gather_stage.pool_variance(patches, round_texels, new_var_d)
    new_var_i = (pair_sums.variance(own_i) if pair_sums is not None
                 else gather_stage.pool_variance(patches, round_texels, own_i))
    rows = done_rows
    w_old = (samples[rows, None] - ng).astype(np.float64) / samples[rows, None]
    w_new = 1.0 - w_old
    stoch_d[rows] = w_old * stoch_d[rows] + w_new * new_d[rows]
    var_d[rows] = w_old ** 2 * var_d[rows] + w_new ** 2 * new_var_d[rows]
    ind[rows] = w_old * ind[rows] + w_new * new_i[rows]
    var_i[rows] = w_old ** 2 * var_i[rows] + w_new ** 2 * new_var_i[rows]


def summary(refined: Refined, texels, target: float) -> dict:
    """The report's adaptive entry: the target, the rounds, what they cost, the half-widths
    reached (median, 95th percentile, worst, over the texels one sees with any light), why the
    rounds stopped (stopped: one of REASONS) and how many texels one sees stopped for each
    (texels_stopped), and the rays they could cast (max_rays; -1: no bound)."""
    h = refined.half_width[seen(texels) & (refined.gathered.value.max(1) > 0)]
    reasons = refined.reasons if refined.reasons is not None else np.zeros(0, np.int8)
    counts = np.bincount(reasons[reasons >= 0], minlength=len(REASONS))
    return {"target_error": target, "rounds": refined.rounds,
            "seconds": refined.seconds,
            "rays": int(sum(r["rays"] for r in refined.rounds)),
            "max_samples": int(refined.samples.max(initial=0)),
            "half_width": {"median": float(np.median(h)) if len(h) else 0.0,
                           "p95": float(np.percentile(h, 95)) if len(h) else 0.0,
                           "worst": float(h.max(initial=0.0)),
                           "over_target": float((h > target).mean()) if len(h) else 0.0},
            "stopped": refined.stopped, "texels_stopped": {name: int(c) for name, c in zip(REASONS, counts)},
            "max_rays": int(refined.budget)}

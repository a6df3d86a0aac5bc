"""Stage gather: the lightmap value of every texel, incident irradiance / pi (emission units).

value = direct + indirect, each an average over the texel's sub-samples. Direct light (punctual
lights, emitters, the sky) and the gather rays were cast before the solve (stages.direct,
stages.gather_rays), each ray's hit patch kept; after the solve the indirect term is a lookup:
a ray that met a patch front takes the patch's reflected radiosity R = B - Le. In draft quality
there is no final gather: each texel interpolates the indirect irradiance (F R)_i of its chart's
patches bilinearly over the patch grid. The standard error of the Monte Carlo parts comes from
each texel's sample variance.
"""

from __future__ import annotations

import logging

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import Gathered, Patches, Texels
from lightbake.rays import estimates
from lightbake.stages.direct import Direct

log = logging.getLogger(__name__)
STAGE = "gather"


def patch_average(patches: Patches, texels: Texels, per_texel: np.ndarray) -> np.ndarray:
    """Area-weighted mean over each patch's valid texels of a (t, 3) texel quantity."""
    w = np.where(texels.valid, texels.area, 0.0)
    q = len(patches)
    s = np.bincount(patches.texel_patch, weights=w, minlength=q)
    out = np.stack([np.bincount(patches.texel_patch, weights=w * per_texel[:, c], minlength=q) for c in range(3)], 1)
    return out / np.where(s > 0, s, 1.0)[:, None]


def gather(texels: Texels, patches: Patches, dl: Direct, reflected: np.ndarray, sky: np.ndarray,
           patch_irradiance: np.ndarray, patch_texels: int) -> Gathered:
    """Lightmap = direct + indirect. reflected: (q, 3) patch reflected radiosity B - Le;
    patch_irradiance: (q, 3) indirect irradiance / pi of each patch, (F R)_i, for draft."""
    t = len(texels)
    if dl.hits.shape[1] == 0:
        indirect = interpolate(patches, texels, patch_irradiance, patch_texels)
        ind_var = np.zeros((t, 3))
    else:
        # A miss (MISS) took the sky as direct light already (gather_rays_cast): it adds nothing.
        # A first hit in a gap takes its second bounce's light (rows q.. of the table).
        table = reflected if dl.second is None else np.concatenate([reflected, dl.second.reflected(reflected)])
        indirect, ind_var = indirect_mean_and_variance(patches, texels, dl.hits, table)
    # dl.variance pooled by the caller (pool_variance: run.bake replaces the Direct's before this)
    return Gathered(value=dl.value + indirect, direct=dl.value, indirect=indirect,
                    std_error=np.sqrt(dl.variance + ind_var),
                    rays={"direct": dl.shadow_rays, "gather": dl.gather_rays})


LOOKUP_ROWS = 1 << 14  # texels a chunk of indirect_mean_and_variance's pair differences (64 rays: 25 MB)


def indirect_mean_and_variance(patches: Patches, texels: Texels, hits: np.ndarray, table: np.ndarray,
                               rows: np.ndarray | None = None, sums=None) -> tuple[np.ndarray, np.ndarray]:
    """The indirect light the gather rays' hits (b, n) bring, table (q', 3) the light a hit takes
    (reflected radiosity, then the second bounces' rows): each texel's mean (the mean over its
    rays, a miss 0) and the variance of that mean, (t, 3) each, the one estimator of it the gather
    and the adaptive rounds share: collapsed strata with the pairs' mean differences taken out
    over each patch's texels (gather_rays.PairSums, as for the gather rays' emission), pooled
    over the patch. rows: the texel of each row of hits (None: every texel, hits (t, n)); only
    the texels valid in `texels` count in the patches' figures. Texels not in rows get 0. sums:
    a PairSums the caller finishes (its `variance` of the raw figures returned) over the hits of
    more than one call (the adaptive rounds' batches); the raw collapsed-strata variances then."""
    from lightbake.stages.gather_rays import PairSums
    t, n = len(texels), hits.shape[1]
    rows = np.arange(t) if rows is None else np.asarray(rows, np.int64)
    table = np.ascontiguousarray(table, np.float64)
    mean, own = np.zeros((t, 3)), np.zeros((t, 3))
    m, v = np.empty((len(rows), 3)), np.empty((len(rows), 3))
    estimates.lookup_mean_and_var(np.ascontiguousarray(hits), table, m, v)
    mean[rows], own[rows] = m, v
    if n == 0 or n % 2:
        return mean, (own if sums is not None else pool_variance(patches, texels, own))
    finish = sums is None
    sums = PairSums(patches, texels, n) if finish else sums
    padded = np.concatenate([table, np.zeros((1, 3))])  # a miss or nothing: the last row, 0
    for a in range(0, len(rows), LOOKUP_ROWS):
        h = hits[a:a + LOOKUP_ROWS]
        x = padded[np.where((h >= 0) & (h < len(table)), h, len(table))]
        sums.add(rows[a:a + LOOKUP_ROWS], x[:, 1::2] - x[:, 0::2])
    return mean, (sums.variance(own) if finish else own)


def pool_variance(patches: Patches, texels: Texels, variance: np.ndarray) -> np.ndarray:
    """(t, 3) each valid texel's estimated variance replaced by the area-weighted mean of its
    patch's (4 x 4 texels at the default patch size): a texel's own estimate rests on a handful
    of sample pairs (next-event estimation's 16 samples are 8 pairs, mean_and_pair_var) of a
    heavy-tailed contribution, so it is usually too small and now and then far too large; its
    texels' true variances are nearly equal where the light is smooth over a patch, and pooled,
    the estimate has the degrees of freedom of the patch's pairs. Measured on a furnace (24
    seeds, tests/test_coverage.py): next-event estimation's own 95% intervals covered 79-86% of
    texels, pooled 95%. Where the variance changes within a patch (a shadow edge across it) the
    pooled figure spreads it over the patch's texels."""
    pooled = patch_average(patches, texels, variance)[patches.texel_patch]
    return np.where(texels.valid[:, None], pooled, variance)


def interpolate(patches: Patches, texels: Texels, patch_value: np.ndarray, patch_texels: int) -> np.ndarray:
    """(t, 3) bilinear interpolation of patch values (q, 3) over each atlas's patch grid (cells of
    patch_texels texels), using only the patches of the texel's own chart, with the weights
    renormalised over the cells present; a texel with no neighbour cell takes its own patch."""
    k = patch_texels
    q = len(patches)
    cells = int(max(patches.grid_x.max(initial=0), patches.grid_y.max(initial=0))) + 3
    # Neighbours of the texel's own visibility region (patches.texel_region), not just its chart:
    # a floor chart that runs under a thin wall must not interpolate across it.
    if patches.texel_region is not None:
        first = np.full(q, 0, np.int64)
        first[patches.texel_patch[::-1]] = np.arange(len(texels))[::-1]
        patch_group = patches.texel_region[first].astype(np.int64)
        texel_group = patches.texel_region.astype(np.int64)
    else:
        patch_group, texel_group = patches.chart.astype(np.int64), texels.chart.astype(np.int64)
    pkey = (patch_group * cells + patches.grid_y) * cells + patches.grid_x
    order = np.argsort(pkey)
    sorted_keys = pkey[order]
    fx = (texels.x + 0.5) / k - 0.5  # texel centre in patch-cell units, cell centres at integers
    fy = (texels.y + 0.5) / k - 0.5
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = fx - x0, fy - y0
    acc = np.zeros((len(texels), 3))
    wsum = np.zeros(len(texels))
    chart = texel_group
    for dx, dy, w in ((0, 0, (1 - ax) * (1 - ay)), (1, 0, ax * (1 - ay)), (0, 1, (1 - ax) * ay), (1, 1, ax * ay)):
        cx, cy = x0 + dx, y0 + dy
        key = (chart * cells + np.maximum(cy, 0)) * cells + np.maximum(cx, 0)
        pos = np.minimum(np.searchsorted(sorted_keys, key), q - 1)
        found = (cx >= 0) & (cy >= 0) & (sorted_keys[pos] == key)
        acc[found] += w[found, None] * patch_value[order[pos[found]]]
        wsum[found] += w[found]
    none = wsum <= 1e-12
    acc[none] = patch_value[patches.texel_patch[none]]
    wsum[none] = 1.0
    return acc / wsum[:, None]


def patch_variance(patches: Patches, texels: Texels, per_texel: np.ndarray) -> np.ndarray:
    """(q,) variance of patch_average of a quantity whose texels' errors are independent, with
    variances per_texel (t,): sum_k w_k^2 var_k / (sum_k w_k)^2."""
    w = np.where(texels.valid, texels.area, 0.0)
    q = len(patches)
    s = np.bincount(patches.texel_patch, weights=w, minlength=q)
    v = np.bincount(patches.texel_patch, weights=w * w * per_texel, minlength=q)
    return v / np.where(s > 0, s * s, 1.0)


def propagated_error(texels: Texels, patches: Patches, dl: Direct, probes: np.ndarray, var_f: np.ndarray,
                     patch_texels: int) -> np.ndarray:
    """(t,) the standard error (luminance) that the radiosity's own error (stages.solve's
    propagated_probes: X (K, q) samples of the reflected radiosity's error) leaves in each texel's
    indirect light: each probe looked up as the texel's gather rays look R up (their mean over
    the rays' hits; a second bounce's row takes its patches' mean times its albedo), or in draft
    interpolated as the irradiance is, (F x)_i, plus the patch's own form-factor row's variance
    var_f; the root mean square over the probes. Separate from the gather's Monte Carlo error
    (Gathered.std_error), which adaptive sampling drives down: more gather rays do not shrink it."""
    t = len(texels)
    K = len(probes)
    if K == 0:
        return np.zeros(t)
    table = np.ascontiguousarray(probes.T, np.float64)  # (q, K): every probe looked up in one pass
    if dl.second is not None:  # a second bounce's row: the mean of its rays' patches, times its albedo
        arriving = np.empty((len(dl.second.patch), K))
        estimates.lookup_means(np.ascontiguousarray(dl.second.patch), table, arriving)
        table = np.ascontiguousarray(np.concatenate([table, (dl.second.albedo @ LUMINANCE)[:, None] * arriving]))
    mean = np.empty((t, K))
    estimates.lookup_means(dl.hits, table, mean)
    sq = np.zeros(t)
    for a in range(0, K, 3):  # summed three probes at a time, as the sums were always made
        sq += (mean[:, a:a + 3] ** 2).sum(1)
    return np.sqrt(sq / K)


def draft_propagated_error(texels: Texels, patches: Patches, F, probes: np.ndarray, var_f: np.ndarray,
                           patch_texels: int) -> np.ndarray:
    """propagated_error for draft, whose indirect light interpolates each patch's (F R)_i: the
    probes through F, interpolated, and the patch rows' own variance var_f interpolated."""
    K = len(probes)
    if K == 0:
        return np.zeros(len(texels))
    through = np.asarray(F @ probes.T)  # (q, K)
    sq = np.zeros(len(texels))
    for a in range(0, K, 3):
        cols = through[:, a:a + 3]
        v = np.zeros((len(patches), 3))
        v[:, :cols.shape[1]] = cols
        sq += (interpolate(patches, texels, v, patch_texels)[:, :cols.shape[1]] ** 2).sum(1)
    own = interpolate(patches, texels, np.repeat(var_f[:, None], 3, 1), patch_texels)[:, 0]
    return np.sqrt(sq / K + np.maximum(own, 0.0))


def total_half_width(gathered: Gathered, propagated: np.ndarray, probes: int, shown: np.ndarray,
                     gather_error: bool = True) -> np.ndarray:
    """(t,) each texel's relative 95% half-width (luminance) with the radiosity's propagated error:
    z sqrt(se^2 + (t_k / z)^2 p^2) / max(Y, FLOOR x the mean shown Y), as stages.adaptive measures
    the gather's alone (its Z95 and FLOOR), se the gather's standard error, p the propagated
    (propagated_error) estimated from k probes, so that a 95% interval takes Student's t with k
    degrees of freedom for it, folded into its variance. A texel's channels come from the same
    rays: their errors add (se = adaptive.luminance_error, derived there; exact for white light,
    the quadrature sum would be 25% short there). gather_error False: the propagated part alone. 0 where not
    shown."""
    from scipy.special import stdtrit  # Student's t quantile: scipy.stats costs a second to import

    from lightbake.core.half_width import FLOOR, Z95, luminance_error
    y = gathered.value @ LUMINANCE
    lit = shown & (gathered.value.max(1) > 0)
    floor = max(FLOOR * float(y[lit].mean()) if lit.any() else 0.0, 1e-300)
    se = luminance_error(gathered.std_error) if gather_error else 0.0
    inflate = (float(stdtrit(probes, 0.975)) / Z95) ** 2 if probes else 1.0
    out = Z95 * np.sqrt(se ** 2 + inflate * propagated ** 2) / np.maximum(y, floor)
    return np.where(shown, out, 0.0)

"""Compiled means and variances of Monte Carlo estimates (numba, as rays.kernels: one pass, nogil,
cached on disk): the i.i.d. formula, collapsed strata (pairs of neighbouring strata), per row, per
group of rows and per lookup of a table of means. The gather and the adaptive rounds take their
texels' variances from here."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lightbake.rays.kernels import _OPTS


@njit(inline="always", **_OPTS)
def mean_and_var(s, s2, n):
    """Mean of n samples from their sum s and sum of squares s2, and the variance of that mean,
    (s2 - n m^2) / (n (n - 1)) (0 for one sample): for independent samples. The ray stages'
    samples are stratified: mean_and_pair_var."""
    m = s / n
    return m, (max(s2 - n * m * m, 0.0) / (n * (n - 1)) if n > 1 else 0.0)


@njit(inline="always", **_OPTS)
def mean_and_pair_var(s, s2, sd, n):
    """Mean of n stratified samples (one a stratum, samples 2k and 2k + 1 in neighbouring strata:
    cosine_rays', emitter_samples' and sampling.stratified's order) from their sum s, and the
    variance of that mean by collapsed strata (Cochran, Sampling Techniques, 5A.12): sd the sum
    over the pairs of (x_2k - x_2k+1)^2, whose expectation is the sum of the strata's variances
    plus that of the pairs' squared mean differences, so sd / n^2 over-estimates the stratified
    mean's variance by those differences alone (small where the integrand is smooth over two
    strata). The i.i.d. formula (mean_and_var) ignores the strata and over-estimates it by the
    whole spread of the strata's means: a furnace's texels were within their 95% half-width 99%
    of the time. For an odd n, mean_and_var (s2 the sum of squares)."""
    m = s / n
    if n % 2 or n < 2:
        return mean_and_var(s, s2, n)
    return m, sd / (n * n)


@njit(**_OPTS)
def mean_and_var_of_mean(c, per, mean, var):
    """Mean of each run of `per` consecutive rows of c (b * per, 3), next-event samples in
    emitter_samples' or sampling.stratified's strata, and the variance of that mean
    (mean_and_pair_var), the pairs in neighbouring u2 strata of one u1 column where per is a
    square of an even side (k and k + side, k in the even rows): u1 chooses the emitter triangle
    along the power cdf, whose neighbouring intervals may be other faces, u2 only the point in
    it; else samples 2k and 2k + 1. Outputs (b, 3)."""
    b = c.shape[0] // per
    side = int(round(math.sqrt(per)))
    step = side if (side * side == per and side % 2 == 0) else 1
    for r in range(b):
        base = r * per
        for k in range(3):
            s = 0.0
            s2 = 0.0
            sd = 0.0
            for j in range(base, base + per):
                x = c[j, k]
                s += x
                s2 += x * x
                if ((j - base) // step) % 2:
                    y = c[j - step, k]
                    sd += (x - y) * (x - y)
            mean[r, k], var[r, k] = mean_and_pair_var(s, s2, sd, per)


@njit(**_OPTS)
def grouped_mean_and_var(c, group, per, mean, var):
    """mean_and_var_of_mean of c (b * per, 3) split by group (b * per,) in [0, G): for each group
    g, the rows of the other groups count 0; outputs (G, b, 3). One pass over c, whatever G."""
    groups, b = mean.shape[0], c.shape[0] // per
    s = np.zeros((groups, 3))
    s2 = np.zeros((groups, 3))
    sd = np.zeros((groups, 3))
    for r in range(b):
        s[:] = 0.0
        s2[:] = 0.0
        sd[:] = 0.0
        for j in range(r * per, (r + 1) * per):
            g = group[j]
            for k in range(3):
                x = c[j, k]
                s[g, k] += x
                s2[g, k] += x * x
            if (j - r * per) % 2:  # the pair (j - 1, j): each group's difference, the other's rows at 0
                a = group[j - 1]
                for k in range(3):
                    if a == g:
                        sd[g, k] += (c[j, k] - c[j - 1, k]) ** 2
                    else:
                        sd[g, k] += c[j, k] * c[j, k]
                        sd[a, k] += c[j - 1, k] * c[j - 1, k]
        for g in range(groups):
            for k in range(3):
                mean[g, r, k], var[g, r, k] = mean_and_pair_var(s[g, k], s2[g, k], sd[g, k], per)


@njit(**_OPTS)
def lookup_means(hits, table, mean):
    """For each row of hits (b, G) (as lookup_mean_and_var's), the mean of each of table's K
    columns (q, K) over the row's entries, into mean (b, K): the same sums in the same order as
    lookup_mean_and_var's means, all columns in one pass over the hits. A second bounce's rows of
    patches (negative: none met) are looked up alike: np.where(patch >= 0, table[patch], 0).mean(1)."""
    b, n = hits.shape
    q, columns = table.shape
    sums = np.zeros(columns)
    for r in range(b):
        sums[:] = 0.0
        for j in range(n):
            h = hits[r, j]
            if h >= 0 and h < q:
                for k in range(columns):
                    sums[k] += table[h, k]
            else:
                for k in range(columns):
                    sums[k] += 0.0
        for k in range(columns):
            mean[r, k] = sums[k] / n


@njit(**_OPTS)
def lookup_mean_and_var(hits, table, mean, var):
    """For each row of hits (b, G) (patch indices; -2 = miss, other negatives = nothing), the mean
    of table (q, 3) over the row's entries (a miss or nothing counts 0: the sky was direct light)
    and the variance of that mean (mean_and_pair_var: a row's entries are its rays in stratum
    order); outputs (b, 3)."""
    b, n = hits.shape
    q = table.shape[0]
    for r in range(b):
        for k in range(3):
            s = 0.0
            s2 = 0.0
            sd = 0.0
            prev = 0.0
            for j in range(n):
                h = hits[r, j]
                x = table[h, k] if (h >= 0 and h < q) else 0.0
                s += x
                s2 += x * x
                if j % 2:
                    sd += (x - prev) * (x - prev)
                prev = x
            mean[r, k], var[r, k] = mean_and_pair_var(s, s2, sd, n)

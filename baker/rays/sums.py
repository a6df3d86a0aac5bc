"""Compiled sums over each texel's rays for the maps baked after the gather (numba, as
rays.kernels: one pass, nogil, cached on disk): the directional lightmaps' response sums."""

from __future__ import annotations

import numpy as np
from numba import njit

from lightbake.rays.kernels import _OPTS, _unit


@njit(**_OPTS)
def directional_sums(light, ns, d, per, table, whole, b, l0, var):
    """For rays (m,) in groups of `per` a texel (ray i: texel i // per), light (m, 3) each one's
    contribution to its texel's E/pi times per, ns and d (m, 3) the shading normal and unit
    direction: adds into b (n, 3, 3) the mean over the group of light x the ray's response vector,
    into l0 (n, 3) the mean of light, and into var (n,) the variance of the luminance part's mean.
    The response (stages.directional): whole, d / (d . n); else the cone fit's table (BINS, 2)
    row at cos^2 x BINS: beta_z n + beta_x t, t = d's direction along the surface; 0 where d is
    under n."""
    bins = table.shape[0]
    groups = light.shape[0] // per
    for g in range(groups):
        s = np.zeros((3, 3))
        sl = np.zeros(3)
        s1 = np.zeros(3)
        s2 = 0.0
        for i in range(g * per, (g + 1) * per):
            nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
            dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
            c = nx * dx + ny * dy + nz * dz
            for ch in range(3):
                sl[ch] += light[i, ch]
            if c <= 0.0:
                continue
            if whole:
                inv = 1.0 / max(c, 1e-9)
                rx, ry, rz = dx * inv, dy * inv, dz * inv
            else:
                k = min(int(c * c * bins), bins - 1)
                tx, ty, tz = _unit(dx - c * nx, dy - c * ny, dz - c * nz)
                bz, bx = table[k, 0], table[k, 1]
                rx, ry, rz = bz * nx + bx * tx, bz * ny + bx * ty, bz * nz + bx * tz
            lum = 0.2126 * light[i, 0] + 0.7152 * light[i, 1] + 0.0722 * light[i, 2]
            for ch in range(3):
                s[ch, 0] += light[i, ch] * rx
                s[ch, 1] += light[i, ch] * ry
                s[ch, 2] += light[i, ch] * rz
            s1[0] += lum * rx
            s1[1] += lum * ry
            s1[2] += lum * rz
            s2 += lum * lum * (rx * rx + ry * ry + rz * rz)
        for ch in range(3):
            l0[g, ch] += sl[ch] / per
            for x in range(3):
                b[g, ch, x] += s[ch, x] / per
        mean2 = (s1[0] * s1[0] + s1[1] * s1[1] + s1[2] * s1[2]) / (per * per)
        var[g] += max(s2 / per - mean2, 0.0) / max(per - 1, 1)

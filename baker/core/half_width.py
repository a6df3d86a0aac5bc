"""The relative 95% half-width of a texel's value, as the report, --error-map, the adaptive rounds
and the gather's total with the propagated error all measure it: in luminance, z = Z95, against
FLOOR of the mean shown luminance where a texel is darker (a texel in the dark is measured against
the light one sees around it)."""

from __future__ import annotations

import numpy as np

from lightbake.core.colour import LUMINANCE

Z95 = 1.959964
FLOOR = 0.05  # of the mean lightmap luminance: darker texels are measured against it


def luminance_error(std_error: np.ndarray) -> np.ndarray:
    """(t,) the standard error of a texel's luminance from its channels' (t, 3). Y = sum_c L_c x_c,
    so var(Y) = sum_cd L_c L_d cov(x_c, x_d) = sum_c L_c^2 se_c^2 + sum_{c != d} L_c L_d r_cd se_c se_d:
    between the quadrature sum (r = 0, independent channels) and sum_c L_c se_c (r = 1, by
    Cauchy-Schwarz its upper bound). A texel's channels are estimated from the same rays, and each
    ray brings them in the ratio of the colour it meets: for white light (every closed form here,
    and most light) r = 1 exactly and sum_c L_c se_c is the error, the quadrature sum 0.75 of it
    (Y's coverage 0.86 for 95%: tests/test_coverage.py); with coloured light r < 1 and it is an
    upper bound. The gather's total (gather.total_half_width) and the rounds take this one."""
    return np.asarray(std_error, np.float64) @ LUMINANCE


def relative_half_width(value: np.ndarray, std_error: np.ndarray, shown: np.ndarray) -> np.ndarray:
    """(t,) relative 95% half-width of each texel's value (t, 3) given its standard error (t, 3),
    in luminance (luminance_error), against FLOOR of the mean shown luminance at least; 0 where
    not shown."""
    y = value @ LUMINANCE
    se = luminance_error(std_error)
    mean = float(y[shown].mean()) if shown.any() else 0.0
    out = Z95 * se / np.maximum(y, max(FLOOR * mean, 1e-300))
    return np.where(shown, out, 0.0)

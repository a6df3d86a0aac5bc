"""The bake's steps that estimate its texels' errors beyond the gather's own: the radiosity's
propagated Monte Carlo error (solve.propagated_probes, looked up by gather.propagated_error) and the
summary of half-widths the report gives. b is run.bake's state of one bake."""

from __future__ import annotations

import time

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.stages import gather, solve


def propagated(b) -> None:
    """The radiosity's own Monte Carlo error carried into each texel (gather.propagated_error),
    apart from the gather's standard error: the report adds it to the texels' half-widths."""
    t0 = time.perf_counter()
    b.propagated = np.zeros(len(b.tx))
    if b.ff.method == "none" or not b.ff.matrix.nnz:
        return
    source_var = gather.patch_variance(b.pt, b.tx, (np.sqrt(b.dl.variance) @ LUMINANCE) ** 2)  # channels correlated
    rng = np.random.default_rng(np.random.SeedSequence([b.settings.seed, 30]))
    probes, var_f = solve.propagated_probes(b.ff, b.pt.albedo, source_var, b.reflected, b.settings.rays("ff_rays"), rng)
    if b.dl.hits.shape[1] == 0:
        b.propagated = gather.draft_propagated_error(b.tx, b.pt, b.ff.matrix.astype(np.float64), probes, var_f,
                                                     b.settings.patch_texels)
    else:
        b.propagated = gather.propagated_error(b.tx, b.pt, b.dl, probes, var_f, b.settings.patch_texels)
    b.propagated_seconds = time.perf_counter() - t0
    b.propagated_probes = len(probes)


def half_width_summary(h: np.ndarray, shown: np.ndarray) -> dict:
    """The median, 95th percentile and worst of the half-widths h (t,) of the shown texels."""
    h = h[shown]
    return {"median": float(np.median(h)) if len(h) else 0.0, "p95": float(np.percentile(h, 95)) if len(h) else 0.0,
            "worst": float(h.max(initial=0.0))}

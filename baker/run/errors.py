"""The bake's steps that estimate its texels' errors beyond the gather's own: the radiosity's
propagated Monte Carlo error (solve.propagated_probes, looked up by gather.propagated_error) and the
summary of half-widths the report gives."""

from __future__ import annotations

import time

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.run.state import PropagatedError
from lightbake.stages import gather, solve


def propagated(settings, texels, patches, direct_light, form_factors, reflected: np.ndarray) -> PropagatedError:
    """The radiosity's own Monte Carlo error carried into each texel (gather.propagated_error),
    apart from the gather's standard error: the report adds it to the texels' half-widths.
    direct_light: the Direct with its patch-pooled variance; reflected: (q, 3) the solved B - Le."""
    t0 = time.perf_counter()
    ff = form_factors
    if ff.method == "none" or not ff.matrix.nnz:
        return PropagatedError(per_texel=np.zeros(len(texels)))
    source_var = gather.patch_variance(patches, texels, (np.sqrt(direct_light.variance) @ LUMINANCE) ** 2)  # channels correlated
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 30]))
    probes, var_f = solve.propagated_probes(ff, patches.albedo, source_var, reflected, settings.rays("ff_rays"), rng)
    if direct_light.hits.shape[1] == 0:
        per_texel = gather.draft_propagated_error(texels, patches, ff.matrix.astype(np.float64), probes, var_f,
                                                  settings.patch_texels)
    else:
        per_texel = gather.propagated_error(texels, patches, direct_light, probes, var_f, settings.patch_texels)
    return PropagatedError(per_texel=per_texel, probes=len(probes), seconds=time.perf_counter() - t0)


def half_width_summary(h: np.ndarray, shown: np.ndarray) -> dict:
    """The median, 95th percentile and worst of the half-widths h (t,) of the shown texels."""
    h = h[shown]
    return {"median": float(np.median(h)) if len(h) else 0.0, "p95": float(np.percentile(h, 95)) if len(h) else 0.0,
            "worst": float(h.max(initial=0.0))}

"""Adaptive sampling (the gather's last part): more samples where a texel's estimate is not there
yet, until its relative 95% half-width is under --target-error or its samples reach MAX_FACTOR
times the quality's.

After the first pass and the final gather, each texel's half-width is h = z se / max(Y, floor):
luminance, z = 1.96, se the Monte Carlo standard error of the texel's value, and floor FLOOR of
the mean lightmap luminance, so that a texel in the dark is measured against the light one sees
around it. Texels with h over the target get a pass of as many samples again as they have
(emitter samples and gather rays alike, so that the total doubles), in rounds. A pass is an
unbiased estimate of the texel's Monte Carlo part (emitters, the environment, the gather rays and
the indirect light they bring; punctual lights are exact), and passes combine in proportion to
their samples. The solve keeps the first pass's direct light as its source: a patch averages it
over many texels.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import Gathered
from lightbake.rays import kernels
from lightbake.stages.direct import EmitterSampler, emitters, environment
from lightbake.stages.gather_rays import gather_rays_cast

STAGE = "gather"
Z95 = 1.959964
FLOOR = 0.05  # of the mean lightmap luminance: darker texels are measured against it
MAX_FACTOR = 16  # at most this many times the quality's samples a texel
BATCH_RAYS = 1 << 24  # gather rays a batch of a round's texels (their hits: 64 MB)


@dataclass(frozen=True)
class Refined:
    """gathered: the lightmap values after the rounds; samples: (t,) int64 gather rays each texel
    has (the quality's, times a power of two); rounds: [{samples, texels, rays}] per round;
    half_width: (t,) the relative 95% half-width after; seconds: what the rounds took."""

    gathered: Gathered
    samples: np.ndarray
    rounds: list
    half_width: np.ndarray
    seconds: float


def seen(texels) -> np.ndarray:
    """(t,) bool: the texels one can see: shown in the images, and not in a gap (Texels.covered)."""
    return texels.shown if texels.covered is None else texels.shown & ~texels.covered


def half_width(gathered: Gathered, shown: np.ndarray) -> np.ndarray:
    """(t,) relative 95% half-width of each texel's value (luminance), against FLOOR of the mean
    shown luminance at least; 0 where not shown."""
    y = gathered.value @ LUMINANCE
    se = np.sqrt((gathered.std_error ** 2) @ (LUMINANCE ** 2))
    mean = float(y[shown].mean()) if shown.any() else 0.0
    out = Z95 * se / np.maximum(y, max(FLOOR * mean, 1e-300))
    return np.where(shown, out, 0.0)


def refine(scene, texels, patches, atlas, tracer, surface, gathered: Gathered, punctual: np.ndarray,
           direct_variance: np.ndarray, reflected: np.ndarray, target: float, emitter_samples: int, gather_rays: int,
           rng: np.random.Generator) -> Refined:
    """Rounds of more samples for the texels whose half-width is over target (see the module).
    punctual: (t, 3) the exact part of the direct light; direct_variance: (t, 3) the variance of
    the first pass's direct light (the rest of the std error is the indirect's); reflected: (q, 3)
    the patches' reflected radiosity, which the new gather rays' hits take."""
    t0 = time.perf_counter()
    shown = seen(texels)
    samples = np.where(texels.valid, gather_rays, 0).astype(np.int64)
    stoch_d = gathered.direct - punctual
    var_d = np.array(direct_variance, np.float64)
    ind, var_i = gathered.indirect.copy(), np.maximum(gathered.std_error ** 2 - direct_variance, 0.0)
    rounds = []
    h = half_width(gathered, shown)
    factor = 1
    lights = EmitterSampler(scene, surface)
    while factor < MAX_FACTOR and gather_rays > 0:
        need = np.flatnonzero(shown & (h > target))
        if len(need) == 0:
            break
        ne, ng = emitter_samples * factor, gather_rays * factor
        cast = [0, 0]
        for rows in np.array_split(need, -(-len(need) * ng // BATCH_RAYS)):  # bounded memory: hits are 4 bytes a ray
            mask = np.zeros(len(texels), bool)
            mask[rows] = True
            sub = dataclasses.replace(texels, valid=mask)
            e, e_var, e_rays = emitters(scene, sub, tracer, lights, ne, ng, rng)
            s, s_var, s_rays = environment(scene, sub, tracer, scene.environment, ne, ng, rng)
            gm, gv, hits, g_rays, second = gather_rays_cast(scene, sub, patches, atlas, tracer, lights, ne, ng, rng,
                                                            compact=True)
            table = reflected if second is None else np.concatenate([reflected, second.reflected(reflected)])
            i2, v2 = np.empty((len(rows), 3)), np.empty((len(rows), 3))
            kernels.lookup_mean_and_var(hits, np.ascontiguousarray(table, np.float64), i2, v2)
            n_old, n_new = samples[rows, None].astype(np.float64), float(ng)
            w_old, w_new = n_old / (n_old + n_new), n_new / (n_old + n_new)
            stoch_d[rows] = w_old * stoch_d[rows] + w_new * (e + s + gm[0])[rows]
            var_d[rows] = w_old ** 2 * var_d[rows] + w_new ** 2 * (e_var + s_var + gv[0])[rows]
            ind[rows] = w_old * ind[rows] + w_new * i2
            var_i[rows] = w_old ** 2 * var_i[rows] + w_new ** 2 * v2
            samples[rows] += ng
            cast[0] += e_rays + s_rays
            cast[1] += g_rays
        direct = punctual + stoch_d
        gathered = Gathered(value=direct + ind, direct=direct, indirect=ind, std_error=np.sqrt(var_d + var_i),
                            rays={"direct": gathered.rays["direct"] + cast[0], "gather": gathered.rays["gather"] + cast[1]})
        rounds.append({"samples": int(ng), "texels": int(len(need)), "rays": int(sum(cast))})
        h = half_width(gathered, shown)
        factor *= 2
    return Refined(gathered=gathered, samples=samples, rounds=rounds, half_width=h, seconds=time.perf_counter() - t0)


def summary(refined: Refined, texels, target: float) -> dict:
    """The report's adaptive entry: the target, the rounds, what they cost, and the half-widths
    reached (median, 95th percentile, worst, over the texels one sees with any light)."""
    h = refined.half_width[seen(texels) & (refined.gathered.value.max(1) > 0)]
    return {"target_error": target, "rounds": refined.rounds, "seconds": refined.seconds,
            "rays": int(sum(r["rays"] for r in refined.rounds)),
            "max_samples": int(refined.samples.max(initial=0)),
            "half_width": {"median": float(np.median(h)) if len(h) else 0.0,
                           "p95": float(np.percentile(h, 95)) if len(h) else 0.0,
                           "worst": float(h.max(initial=0.0)),
                           "over_target": float((h > target).mean()) if len(h) else 0.0}}

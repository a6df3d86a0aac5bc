"""Stage relight (`--relightable`): each punctual light's and each emissive material's lightmap
kept apart, so that a `--cache` bake which changes only light colours or intensities (punctual
colour x intensity, emissiveFactor x emissive strength) recombines them: no ray, no solve, no
denoising.

Light transport is linear in the emission, channel by channel. With the direct light of punctual
light k at unit white intensity d_k, of emissive material m at unit emission (white, or its
emissive texture alone: direct.emissive_bases; its emitters sampled by area x the texture's mean,
so that no emission value shapes the samples) d_m, and of everything else (sky, environment) d_0,
a bake with light colours x intensities I_k and emissions E_m (emissiveFactor x strength:
direct.emission_weights) has direct light d_0 + sum_k I_k d_k + sum_m E_m d_m, and its indirect
light splits the same way: each basis b is solved on its own (B_b, the reflected radiosity) and
B = B_0 + sum_k I_k B_k + sum_m E_m B_m. The denoiser is not linear, so each basis's lightmap is
denoised on its own and the lightmap image is the same sum of the denoised bases. A first bake
and a relit one make the same sums in the same order (`combine`), from the same stored bases, so
they give the same bits. A material whose emission becomes zero, or becomes non-zero, changes
which bases there are: that bake misses the cache and bakes anew.

The first bake pays one solve, one final gather and one denoising pass per basis more than a plain
bake (one solve fewer: the total is the bases' sum), and each emissive material kept apart its own
next-event samples (emitter samples a texel each). Bases are (q, 3) radiosities and,
when denoising, (H, W, 3) float32 images per atlas, per basis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightbake.core.data import Solution
from lightbake.stages import gather, lightmap, solve
from lightbake.stages.direct import Direct, DirectParts

STAGE = "relight"


@dataclass(frozen=True)
class Bases:
    """radiosity: [(q, 3)] reflected radiosity per basis (the rest first, then each punctual light
    at unit white intensity, then each emissive material at unit white emission); images: per
    basis, the denoised lightmap images (one (H, W, 3) per atlas), or None without denoising;
    solutions: per basis, what its solve reported (method, iterations, seconds, residual,
    error_bound, unshot, peak = max |B_b|)."""

    radiosity: list
    images: list | None
    solutions: list


def direct_bases(parts: DirectParts) -> list:
    """Direct light (t, 3) of each basis from a Direct's parts (direct.direct with keep_parts and
    emissive_apart): the rest, each punctual light at unit white intensity, each emissive material
    kept apart at unit white emission."""
    live = np.maximum(parts.n_live, 1)[:, None]
    rest = parts.emitted + parts.environment + parts.gathered
    return [rest] + [unit / live for unit in parts.punctual_unit] + list(parts.emissive)


def lightmap_bases(direct: list, in_lightmap: np.ndarray) -> list:
    """The bases' direct light (direct_bases' order) as the lightmap's texels take it: each punctual
    light outside in_lightmap ((k,) bool: run.modes' indirect and shadowmask lights) without its
    own direct term (zeros), so that its basis's lightmap is its bounce alone; its radiosity is
    still solved from its whole direct light. The same list where every light is in."""
    in_lightmap = np.asarray(in_lightmap, bool)
    if in_lightmap.all():
        return direct
    k = len(in_lightmap)
    return [direct[0]] + [d if keep else np.zeros_like(d) for d, keep in zip(direct[1:1 + k], in_lightmap)] \
        + list(direct[1 + k:])


def direct_variances(dl) -> list:
    """Variance of the mean (t, 3) of each basis's direct light (direct_bases' order), for the
    denoiser's bound: the rest's Monte Carlo parts, none for punctual lights (their shadow rays
    go to fixed points: no noise), each emissive material's next-event samples."""
    parts = dl.parts
    rest = dl.variance if parts.variance_rest is None else parts.variance_rest
    zero = np.zeros_like(rest)
    return [rest] + [zero] * len(parts.punctual_unit) + list(parts.emissive_variance)


def weights(intensity: np.ndarray, parts: DirectParts, emission: np.ndarray) -> list:
    """The bases' weights (3,): 1 for the rest, each punctual light's colour x intensity (k, 3),
    each emissive material's emission (materials' (n, 3), emissiveFactor x strength)."""
    return ([np.ones(3)] + [np.asarray(intensity[k], np.float64) for k in range(len(intensity))]
            + [np.asarray(emission[m], np.float64) for m in parts.emissive_materials])


def combine(w: list, arrays: list) -> np.ndarray:
    """sum_b w_b x arrays_b over the last axis (colour), always in basis order."""
    out = np.zeros(np.shape(arrays[0]), np.float64)
    for wb, a in zip(w, arrays):
        out += np.asarray(a, np.float64) * wb
    return out


def solve_bases(ff, patches, texels, direct: list, tolerance: float, max_seconds: float) -> tuple[list, list]:
    """Each basis's reflected radiosity B_b, from its source albedo x (patch mean of d_b), each to
    tolerance / (the number of bases): their weighted sum's bound (`solution`) adds theirs up."""
    radiosity, summaries = [], []
    tolerance = tolerance / max(len(direct), 1)
    for d in direct:
        source = patches.albedo * gather.patch_average(patches, texels, d)
        if not (source > 0).any():  # unlit, or nothing reflects: no radiosity (and no form factors needed)
            b = np.zeros_like(source)
            summaries.append({"method": "none", "iterations": 0, "seconds": 0.0, "residual": 0.0,
                              "error_bound": 0.0, "unshot": 0.0, "peak": 0.0, "history": []})
        else:
            s = solve.solve(ff, patches.albedo, source, patches.area, tolerance, max_seconds)
            b = s.radiosity
            summaries.append({"method": s.method, "iterations": s.iterations, "seconds": s.seconds,
                              "residual": s.residual, "error_bound": s.error_bound,
                              "unshot": s.history[-1]["unshot"], "peak": float(np.abs(b).max()),
                              "history": s.history})
        radiosity.append(b)
    return radiosity, summaries


def solution(bases: Bases, w: list, source: np.ndarray, from_cache: bool) -> Solution:
    """The relit bake's Solution: B = combine(w, B_b); source (q, 3) is the bake's whole source
    (albedo x the patch mean of its direct light), reported, not solved. Its error bound is the
    bases' absolute bounds summed with the weights, over max |B|; its history lists each basis's
    solve in turn (seconds running on), or, taken from the cache, one entry at 0 s."""
    B = combine(w, bases.radiosity)
    peak = float(np.abs(B).max()) or 1.0
    absolute = sum(float(np.abs(wb).max()) * s["error_bound"] * s["peak"] for wb, s in zip(w, bases.solutions))
    worst = max(bases.solutions, key=lambda s: s["error_bound"])
    if from_cache:
        history = [{"seconds": 0.0, "residual": worst["residual"], "unshot": worst["unshot"]}]
        seconds, iterations = 0.0, 0
        method = f"per light ({len(w)} bases), from the cache"
    else:
        history, seconds = [], 0.0
        for s in bases.solutions:
            history += [dict(h, seconds=seconds + h["seconds"]) for h in s["history"]]
            seconds += s["seconds"]
        iterations = sum(s["iterations"] for s in bases.solutions)
        method = f"per light ({len(w)} bases): " + ", ".join(s["method"] for s in bases.solutions)
    if not history:
        history = [{"seconds": 0.0, "residual": 0.0, "unshot": 0.0}]
    return Solution(radiosity=B, source=source, method=method, iterations=iterations, history=history,
                    residual=worst["residual"], error_bound=absolute / peak, seconds=seconds)


def basis_gathers(texels, patches, dl, ff, direct: list, radiosity: list, sky: np.ndarray, patch_texels: int,
                  variances: list | None = None):
    """Per basis, its lightmap's texel values before denoising: direct (its direct light, (t, 3))
    plus its own final gather of its radiosity, as core.data.Gathered (a generator, one basis at a
    time: value (t, 3), std_error with the direct light's variances (direct_variances; None: the
    gather's alone)). Linear in the bases: their sum with the weights is the bake's gather, to
    rounding."""
    interpolated = dl.hits.shape[1] == 0  # draft: texels interpolate their patches' irradiance F B
    F = ff.matrix.astype(np.float64) if interpolated else None
    punctual = len(direct) - 1 - len(dl.parts.emissive_materials)
    for k, (d, b) in enumerate(zip(direct, radiosity)):
        second = None if dl.second is None else dl.second.basis(k, punctual)
        var = np.zeros_like(d) if variances is None else variances[k]
        part = Direct(value=d, variance=var, hits=dl.hits, shadow_rays=0, gather_rays=0, second=second)
        indirect = np.asarray(F @ b) if F is not None else np.zeros_like(b)
        yield gather.gather(texels, patches, part, b, sky, indirect, patch_texels)


def denoised_images(texels, patches, atlas, gathers, samples: int) -> list:
    """Per basis, its lightmap as images, denoised within its own standard errors. gathers: each
    basis's core.data.Gathered in basis order (basis_gathers with direct_variances, so that each
    std_error holds the direct light's noise too; an iterable: a basis at a time); samples: the
    fewest samples a texel they were estimated from (lightmap.noise_band)."""
    out = []
    band = lightmap.noise_band(samples)
    for g in gathers:
        imgs, cov, charts = lightmap.images(texels, atlas, g.value, patches.texel_region)
        sigmas = lightmap.images(texels, atlas, g.std_error, patches.texel_region)[0]
        out.append([lightmap.denoise(i, c, ch, sg, band) for i, c, ch, sg in zip(imgs, cov, charts, sigmas)])
    return out


def combine_images(w: list, images: list) -> list:
    """The lightmap images of the relit bake: per atlas, combine(w, the bases' denoised images)."""
    return [combine(w, [basis[a] for basis in images]).astype(np.float32) for a in range(len(images[0]))]

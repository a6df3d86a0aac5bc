"""The bake's `--relightable` steps (stages.relight): each punctual light and emissive material
solved apart, the bases' weights for this bake's intensities, and with --cache the bases of the
same lighting. b is run.bake's state of one bake (run.state.BakeState)."""

from __future__ import annotations

import dataclasses

from lightbake.run import cache as cache_mod
from lightbake.stages import relight as relight_stage


def plan(b) -> None:
    """--relightable: the bases' weights for this bake's intensities, and with --cache the bases
    themselves of the same lighting, solver and denoising settings."""
    if not b.lighting.relightable:
        return
    weights = relight_stage.weights(b.scene.lights.intensity, b.direct.direct_light.parts, b.lighting.emission_weights)
    cache = b.cache
    if cache.store:
        key = cache_mod.relight_key(cache.lighting_key, b.settings)
        b.cache = dataclasses.replace(cache, relight_key=key, relight=cache.store.get("relight", key))
    b.solved = dataclasses.replace(b.solved, weights=weights, bases=b.cache.relight,
                                   bases_from_cache=b.cache.relight is not None)


def solve_bases(b) -> None:
    """Each light and emissive material solved (and later denoised) apart: stages.relight."""
    bases = relight_stage.direct_bases(b.direct.direct_light.parts)
    radiosity, summaries = relight_stage.solve_bases(b.form_factors, b.patches, b.texels, bases,
                                                     b.settings.solver_tolerance, b.settings.solver_max_seconds)
    b.solved = dataclasses.replace(b.solved, direct_bases=bases,
                                   bases=relight_stage.Bases(radiosity=radiosity, images=None, solutions=summaries))


def solution(b) -> None:
    """--relightable: the bases (solved, or from the cache) summed for this bake's lights."""
    if not b.lighting.relightable:
        return
    if b.solved.bases is None:  # no bounce: each basis's radiosity is zero
        solve_bases(b)
    sv = b.solved
    b.solved = dataclasses.replace(sv, solution=relight_stage.solution(sv.bases, sv.weights, b.direct.source,
                                                                       sv.bases_from_cache))

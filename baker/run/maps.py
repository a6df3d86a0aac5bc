"""The bake's steps that make the maps beyond the lightmap, after the gather: ambient occlusion
(--ao), light probes (--probes), directional lightmaps (--directional); each with the reason it is
skipped when not asked for. b is run.bake's state of one bake
(run.state.BakeState); each step puts its map on b.maps."""

from __future__ import annotations

import dataclasses

import numpy as np

from lightbake.run import modes
from lightbake.stages import ao as ao_stage
from lightbake.stages import directional as directional_stage
from lightbake.stages import probes as probes_stage


def ao_skip(b) -> str | None:
    if b.settings.ao is None:
        return "not asked for (--ao DISTANCE bakes it into the occlusionTexture)"
    if not b.texels.valid.any():
        return "no texel to bake"
    return None


def ao(b) -> None:
    """Ambient occlusion within --ao metres, for the occlusionTexture (stages.ao)."""
    occlusion = ao_stage.occlusion(b.texels, b.atlas, b.tracer, b.settings.ao, ao_stage.RAYS[b.settings.quality],
                                   b.inputs.seeds.ao)
    b.maps = dataclasses.replace(b.maps, ao=occlusion)


def probes_skip(b) -> str | None:
    if b.settings.probes is None:
        return "not asked for (--probes SPACING|auto bakes an irradiance volume)"
    return None


def probes(b) -> None:
    """Light probes lit by the gathered light, every kept light's direct light in (stages.probes)."""
    spacing = None if b.settings.probes == "auto" else float(b.settings.probes)
    probes = probes_stage.probes(b.scene, b.texels, b.patches, b.atlas, b.tracer, b.gathered.surface_value(), spacing,
                                 probes_stage.RAYS[b.settings.quality], b.inputs.seeds.probes)
    b.maps = dataclasses.replace(b.maps, probes=probes)


def directional_skip(b) -> str | None:
    if not b.settings.directional:
        return "not asked for (--directional bakes an L1 vector per texel for normal maps)"
    return None if b.texels.valid.any() else "no texel to bake"


def directional(b) -> None:
    """Each texel's L1 vector for normal maps (stages.directional): the punctual lights whose direct
    light the lightmap holds (not the indirect and shadowmask ones: run.modes), the bounce off
    surfaces as they are lit whole."""
    q = b.settings.quality
    scene = b.scene
    in_lightmap = b.loaded.light_modes.direct_in_lightmap()
    if not in_lightmap.all():
        scene = dataclasses.replace(scene, lights=scene.lights.subset(in_lightmap))
    kept = b.direct.direct_light.kept_shadow_rays  # the direct light's same rays (none from the cache)
    taken = None if kept is None else kept.select(np.flatnonzero(in_lightmap))
    vectors = directional_stage.directional(scene, b.texels, b.patches, b.atlas, b.tracer, b.gathered.surface_value(),
                                            directional_stage.RAYS[q], directional_stage.EMITTER_SAMPLES[q],
                                            b.inputs.seeds.directional, taken)
    b.maps = dataclasses.replace(b.maps, directional=vectors)
    if kept is not None and modes.shadowmask_skip(b) is not None:  # no later stage takes them
        modes.drop_kept_shadow_rays(b)

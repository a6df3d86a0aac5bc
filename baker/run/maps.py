"""The bake's steps that make the maps beyond the lightmap, after the gather: ambient occlusion
(--ao), light probes (--probes), directional lightmaps (--directional); each with the reason it is
skipped when not asked for. b is run.bake's state of one bake."""

from __future__ import annotations

from lightbake.stages import ao as ao_stage
from lightbake.stages import directional as directional_stage
from lightbake.stages import probes as probes_stage


def ao_skip(b) -> str | None:
    if b.settings.ao is None:
        return "not asked for (--ao DISTANCE bakes it into the occlusionTexture)"
    if not b.tx.valid.any():
        return "no texel to bake"
    return None


def ao(b) -> None:
    """Ambient occlusion within --ao metres, for the occlusionTexture (stages.ao)."""
    b.ao = ao_stage.occlusion(b.tx, b.atlas, b.tracer, b.settings.ao, ao_stage.RAYS[b.settings.quality],
                            b.seeds.ao)


def probes_skip(b) -> str | None:
    if b.settings.probes is None:
        return "not asked for (--probes SPACING|auto bakes an irradiance volume)"
    return None


def probes(b) -> None:
    """Light probes lit by the gathered lightmap (stages.probes)."""
    spacing = None if b.settings.probes == "auto" else float(b.settings.probes)
    b.probes = probes_stage.probes(b.scene, b.tx, b.pt, b.atlas, b.tracer, b.gathered.value, spacing,
                                   probes_stage.RAYS[b.settings.quality], b.seeds.probes)


def directional_skip(b) -> str | None:
    if not b.settings.directional:
        return "not asked for (--directional bakes an L1 vector per texel for normal maps)"
    return None if b.tx.valid.any() else "no texel to bake"


def directional(b) -> None:
    """Each texel's L1 vector for normal maps, lit by the gathered lightmap (stages.directional)."""
    q = b.settings.quality
    b.directional = directional_stage.directional(b.scene, b.tx, b.pt, b.atlas, b.tracer, b.gathered.value,
                                                  directional_stage.RAYS[q], directional_stage.EMITTER_SAMPLES[q],
                                                  b.seeds.directional)

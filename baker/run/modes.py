"""Per-light bake modes (issue 29, part 1) as the orchestrator applies them: which punctual lights
a bake leaves out (realtime), bakes whole (baked), or bakes for their bounce only (indirect, and
shadowmask, which is indirect plus a visibility texture), and what the report and the output say
of each. core.lighting_settings names the modes; io.gltf_settings reads them from the extras.

How a light's bounce is baked without its direct light: one solve with every kept light's direct
light in the patches' source (so its bounce is in the radiosity), and the texels' final sum
without the indirect lights' own direct term (`lightmap_direct`): a texel gets the direct light of
the baked lights, emitters and sky, plus the final gather of the radiosity. The rays, the solve and
the gather are those of the same bake with the light baked, so indirect + the light's direct =
baked, to rounding where the samples are the same (no adaptive sampling, no denoising) and within
the Monte Carlo error otherwise (adaptive sampling picks its texels by their value). The
relightable bases (stages.relight) would give the same split at one solve and one final gather per
light: docs/design.md compares the two. A realtime light is taken out of the scene the ray stages
see (`without_realtime`): no shadow ray, no bounce. Emissive materials are always baked.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lightbake.core.lighting_settings import BAKED, LIGHT_MODES, REALTIME, SHADOWMASK

# What the report says of a shadowmask light until the shadowmask stage is part of the bake.
NO_SHADOWMASK_STAGE = "no shadowmask texture in this build: baked as indirect (its bounce only, no visibility)"


@dataclass(frozen=True)
class LightModes:
    """The mode of each punctual light of the loaded scene (k lights, in Scene.lights' order).

    names: k strings; mode: (k,) int8 an index into LIGHT_MODES; mode_from: k strings, where the
    mode came from ('settings', 'light', 'node' or 'default': core.lighting_settings.LightSettings);
    light: (k,) int32 the KHR_lights_punctual light; node: (k,) int32 the glTF node placing it."""

    names: list
    mode: np.ndarray
    mode_from: list
    light: np.ndarray
    node: np.ndarray

    def __len__(self):
        return len(self.mode)

    @property
    def kept(self) -> np.ndarray:
        """(k,) bool: the lights the bake keeps (all but realtime)."""
        return self.mode != REALTIME

    @property
    def all_baked(self) -> bool:
        return bool((self.mode == BAKED).all())

    def direct_in_lightmap(self) -> np.ndarray:
        """(k',) bool over the kept lights (without_realtime's order): whose direct light the
        lightmap's texels take (baked ones); the others give their bounce only."""
        return self.mode[self.kept] == BAKED

    def shadowmask_lights(self) -> np.ndarray:
        """(s,) int64 rows of the kept lights (without_realtime's order) in shadowmask mode."""
        return np.flatnonzero(self.mode[self.kept] == SHADOWMASK)

    def report(self) -> list:
        """The report's `lights`: per light {name, mode, mode_from, channel, fallback}; channel is
        the shadowmask channel (None: none yet), fallback why the light did not get its mode
        (None: it did)."""
        return [{"name": n, "mode": LIGHT_MODES[m], "mode_from": f, "channel": None,
                 "fallback": NO_SHADOWMASK_STAGE if m == SHADOWMASK else None}
                for n, m, f in zip(self.names, self.mode, self.mode_from)]


def read_light_settings(scene, settings) -> tuple:
    """(core.lighting_settings.LightSettings, warnings) of the scene's lights: the one place a bake
    takes its lights' modes. io.load read them with the scene (Scene.lighting: the extras, the
    --settings rules and --light-mode for a light that says nothing) and put its warnings in
    Scene.warnings, so there are none here; a Scene made without them (lighting None) is read
    from its document with settings.light_mode."""
    if scene.lighting is not None:
        return scene.lighting.lights, []
    from lightbake.io.gltf_nodes import walk_nodes
    from lightbake.io.gltf_settings import read_lighting_settings
    nodes = list(walk_nodes(scene.document, Path(scene.path)))
    found, warnings = read_lighting_settings(scene.document, Path(scene.path), nodes, (), settings.light_mode)
    return found.lights, warnings


def plan(scene, lights) -> LightModes:
    """The LightModes of the scene's lights from their LightSettings (read_light_settings)."""
    if len(lights) != len(scene.lights) or list(lights.names) != list(scene.lights.names):
        raise RuntimeError(f"modes: the lighting settings list {len(lights)} lights {lights.names}, the scene "
                           f"{len(scene.lights)} {scene.lights.names}")
    return LightModes(names=list(lights.names), mode=np.asarray(lights.mode, np.int8), mode_from=list(lights.mode_from),
                      light=np.asarray(lights.light, np.int32), node=np.asarray(lights.node, np.int32))


def subset_lights(lights, keep: np.ndarray):
    """core.data.Lights with only the rows keep (k,) bool."""
    keep = np.asarray(keep, bool)
    return dataclasses.replace(
        lights, names=[n for n, k in zip(lights.names, keep) if k], kind=lights.kind[keep],
        position=lights.position[keep], direction=lights.direction[keep], intensity=lights.intensity[keep],
        range=lights.range[keep], inner_cone=lights.inner_cone[keep], outer_cone=lights.outer_cone[keep],
        spot_model=None if lights.spot_model is None else lights.spot_model[keep])


def without_realtime(scene, modes: LightModes):
    """The scene the bake's stages see: its realtime lights left out (the same Scene where none is)."""
    if modes.kept.all():
        return scene
    return dataclasses.replace(scene, lights=subset_lights(scene.lights, modes.kept))


def lightmap_direct(direct_light, intensity: np.ndarray, in_lightmap: np.ndarray, emission: np.ndarray):
    """The direct light the lightmap's texels take: direct_light (stages.direct.Direct, with its
    parts) without the punctual lights outside in_lightmap ((k,) bool), summed as direct.relight
    sums it; the same Direct where every light is in. intensity: (k, 3) the lights' colour x
    intensity; emission: the materials' (n, 3) weights (direct.emission_weights)."""
    from lightbake.stages import direct
    in_lightmap = np.asarray(in_lightmap, bool)
    if in_lightmap.all():
        return direct_light
    parts = direct_light.parts
    kept = np.asarray(intensity, np.float64) * in_lightmap[:, None]
    punctual = np.zeros_like(parts.emitted)
    for k in range(len(parts.punctual_unit)):
        punctual += parts.punctual_unit[k] * kept[k][None, :]
    punctual = punctual / np.maximum(parts.n_live, 1)[:, None]
    return dataclasses.replace(direct_light, value=direct.relight(parts, kept, emission),
                               punctual=None if direct_light.punctual is None else punctual)


def shadowmask(texels, tracer, scene, lights: np.ndarray):
    """THE HOOK of the shadowmask stage (issue 29's shadowmask texture, written apart): each texel's
    visibility of the shadowmask lights (rows of scene.lights) from its samples, cast with the
    bake's tracer. Until that stage lands nothing is computed here (None) and a shadowmask light is
    baked as indirect."""
    return None


def shadowmask_skip(b) -> str | None:
    return None if len(b.loaded.light_modes.shadowmask_lights()) else "no shadowmask light"


def shadowmask_step(b) -> None:
    """The bake's step that calls the shadowmask stage's hook (`shadowmask`) with the texels, the
    tracer (still open: before the gather's end) and the shadowmask lights; b is run.bake's state."""
    visibility = shadowmask(b.texels, b.tracer, b.scene, b.loaded.light_modes.shadowmask_lights())
    b.maps = dataclasses.replace(b.maps, shadowmask=visibility)


def with_light_modes(document, modes: LightModes):
    """A copy of the output's source document in which every light whose mode is not baked says
    it: `extras.lightbake.mode` on its KHR_lights_punctual light (merged into the extras it has), or,
    where two nodes place one light with different modes, on each of those nodes. The same
    document where every light is baked."""
    if modes.all_baked:
        return document
    from lightbake.io import gltfdoc
    doc = gltfdoc.copy_document(document)
    doc.set_binary_blob(document.binary_blob())
    defs = doc.extensions["KHR_lights_punctual"]["lights"]
    by_light: dict = {}
    for li, node, m in zip(modes.light, modes.node, modes.mode):
        by_light.setdefault(int(li), []).append((int(node), int(m)))
    for li, placed in by_light.items():
        if len({m for _, m in placed}) == 1:
            if placed[0][1] != BAKED:
                defs[li]["extras"] = _with_mode(defs[li].get("extras"), placed[0][1])
            continue
        for node, m in placed:
            if m != BAKED:
                doc.nodes[node].extras = _with_mode(doc.nodes[node].extras, m)
    return doc


def _with_mode(extras, mode: int) -> dict:
    extras = dict(extras) if isinstance(extras, dict) else {}
    own = extras.get("lightbake")
    extras["lightbake"] = {**(own if isinstance(own, dict) else {}), "mode": LIGHT_MODES[mode]}
    return extras

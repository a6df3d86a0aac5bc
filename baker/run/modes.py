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

Shadowmask lights get their channels (stages.shadowmask_channels) in `assign_step`, before the
direct light's sum for the texels is made: a light left without one (a fifth overlapping
shadowmask light) is baked whole, its direct light back in the lightmap, with a warning naming it.
After the gather, `shadowmask_step` casts the visibility (stages.shadowmask) and the probes'
occlusion; the export writes the texture (`export_argument`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lightbake.core.lighting_settings import BAKED, LIGHT_MODES, REALTIME, SHADOWMASK

# What the report says of a shadowmask light left without a channel.
NO_CHANNEL = ("no shadowmask channel free: the shadowmask lights whose reach overlaps its own hold all four; "
              "baked whole (its direct light in the lightmap)")


@dataclass(frozen=True)
class LightModes:
    """The mode of each punctual light of the loaded scene (k lights, in Scene.lights' order).

    names: k strings; mode: (k,) int8 an index into LIGHT_MODES, the mode asked for; mode_from: k
    strings, where the mode came from ('settings', 'light', 'node' or 'default':
    core.lighting_settings.LightSettings); light: (k,) int32 the KHR_lights_punctual light; node:
    (k,) int32 the glTF node placing it; channel: (k,) int8 each shadowmask light's channel (0-3;
    -1: none free, the light is baked whole; -1 for the other modes), None until assigned
    (`with_channels`: a bake without shadowmask lights never assigns them)."""

    names: list
    mode: np.ndarray
    mode_from: list
    light: np.ndarray
    node: np.ndarray
    channel: np.ndarray | None = None

    def __len__(self):
        return len(self.mode)

    @property
    def kept(self) -> np.ndarray:
        """(k,) bool: the lights the bake keeps (all but realtime)."""
        return self.mode != REALTIME

    @property
    def all_baked(self) -> bool:
        return bool((self.mode == BAKED).all())

    @property
    def fell_back(self) -> np.ndarray:
        """(k,) bool: the shadowmask lights left without a channel (baked whole)."""
        if self.channel is None:
            return np.zeros(len(self), bool)
        return (self.mode == SHADOWMASK) & (self.channel < 0)

    @property
    def effective(self) -> np.ndarray:
        """(k,) int8 the mode each light got: the one asked for, but baked for a shadowmask light
        without a channel."""
        return np.where(self.fell_back, BAKED, self.mode).astype(np.int8)

    def direct_in_lightmap(self) -> np.ndarray:
        """(k',) bool over the kept lights (without_realtime's order): whose direct light the
        lightmap's texels take (baked ones, and shadowmask ones without a channel); the others
        give their bounce only."""
        return self.effective[self.kept] == BAKED

    def shadowmask_lights(self) -> np.ndarray:
        """(s,) int64 rows of the kept lights (without_realtime's order) in shadowmask mode, a
        channel or not."""
        return np.flatnonzero(self.mode[self.kept] == SHADOWMASK)

    def with_channels(self, channel: np.ndarray) -> "LightModes":
        """The same modes with the shadowmask lights' channels: channel (s,) int8, one per row of
        shadowmask_lights (assign_channels' order), -1 where none was free."""
        full = np.full(len(self), -1, np.int8)
        full[np.flatnonzero(self.kept)[self.shadowmask_lights()]] = np.asarray(channel, np.int8)
        return dataclasses.replace(self, channel=full)

    def masked(self) -> np.ndarray:
        """(s,) bool over shadowmask_lights' rows: those with a channel (in the texture)."""
        if self.channel is None:
            return np.zeros(len(self.shadowmask_lights()), bool)
        return self.channel[self.kept][self.shadowmask_lights()] >= 0

    def report(self) -> list:
        """The report's `lights`: per light {name, mode, mode_from, channel, fallback}; mode is the
        mode asked for, channel the shadowmask channel (None: none), fallback why the light did not
        get its mode (None: it did; a shadowmask light without a channel is baked whole)."""
        channel = self.channel if self.channel is not None else np.full(len(self), -1, np.int8)
        return [{"name": n, "mode": LIGHT_MODES[m], "mode_from": f, "channel": int(c) if c >= 0 else None,
                 "fallback": NO_CHANNEL if back else None}
                for n, m, f, c, back in zip(self.names, self.mode, self.mode_from, channel, self.fell_back)]


def plan(scene) -> LightModes:
    """The LightModes of the scene's lights, from the LightSettings io.load read with the scene
    (Scene.lighting: the extras, the --settings rules and --light-mode for a light that says
    nothing; its warnings are in Scene.warnings): the one place a bake takes its lights' modes."""
    lights = scene.lighting.lights
    if len(lights) != len(scene.lights) or list(lights.names) != list(scene.lights.names):
        raise RuntimeError(f"modes: the lighting settings list {len(lights)} lights {lights.names}, the scene "
                           f"{len(scene.lights)} {scene.lights.names}")
    return LightModes(names=list(lights.names), mode=np.asarray(lights.mode, np.int8), mode_from=list(lights.mode_from),
                      light=np.asarray(lights.light, np.int32), node=np.asarray(lights.node, np.int32))


def without_realtime(scene, modes: LightModes):
    """The scene the bake's stages see: its realtime lights left out (the same Scene where none is)."""
    if modes.kept.all():
        return scene
    return dataclasses.replace(scene, lights=scene.lights.subset(modes.kept))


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


def assign(scene, light_modes: LightModes, tracer) -> tuple:
    """(light_modes with the shadowmask lights' channels, warnings): stages.shadowmask_channels on
    the shadowmask lights of scene (the scene the stages see: realtime lights left out), each one's
    reach the farthest surface its rays meet first (farthest_lit_distance through tracer, the
    scene's). warnings: one a light left without a channel, naming it."""
    from lightbake.stages import shadowmask_channels
    lights = scene.lights.subset(_rows_mask(scene, light_modes))
    farthest = shadowmask_channels.farthest_lit_distance(lights, tracer, scene.diagonal)
    channels, warnings = shadowmask_channels.assign_channels(lights, tuple(scene.bounds), farthest)
    return light_modes.with_channels(channels.channel), warnings


def assign_skip(b) -> str | None:
    return None if len(b.loaded.light_modes.shadowmask_lights()) else "no shadowmask light"


def assign_step(b) -> None:
    """The shadowmask lights' channels, before the direct light's sum for the texels (run.bake's
    _direct) is made: a light without a channel is baked whole. b is run.bake's state."""
    light_modes, warnings = assign(b.scene, b.loaded.light_modes, b.tracer)
    b.warnings.extend(warnings)  # assign_channels logged them
    b.loaded = dataclasses.replace(b.loaded, light_modes=light_modes)


def shadowmask(texels, tracer, scene, light_modes: LightModes, kept_shadow_rays=None):
    """THE HOOK of the shadowmask stage: each texel's visibility of the shadowmask lights that got
    a channel (stages.shadowmask.Shadowmask, over the shadowmask lights in shadowmask_lights'
    order, -1 channels skipped) from the texel's own samples, cast with the bake's tracer.
    kept_shadow_rays: the direct light's rays toward them (stages.direct.KeptShadowRays, over the
    same texels and tracer; `rays_kept_for`), taken where it cast them; None: all cast here."""
    from lightbake.stages import shadowmask as shadowmask_stage
    lights = scene.lights.subset(_rows_mask(scene, light_modes))
    channel = light_modes.channel[light_modes.kept][light_modes.shadowmask_lights()]
    before = None if kept_shadow_rays is None else kept_shadow_rays.select(light_modes.shadowmask_lights())
    return shadowmask_stage.shadowmask(texels, tracer, lights, channel, before), lights, channel


def rays_kept_for(light_modes: LightModes) -> np.ndarray:
    """(n,) int64 rows of the kept lights (without_realtime's order) whose shadow rays the direct
    light keeps for the shadowmask stage (stages.direct's keep_rays_of): the shadowmask lights with
    a channel, the ones the stage casts toward."""
    rows = light_modes.shadowmask_lights()
    return rows[light_modes.masked()] if light_modes.channel is not None else rows[:0]


def _rows_mask(scene, light_modes: LightModes) -> np.ndarray:
    """(k',) bool over scene.lights (the kept lights): the shadowmask ones."""
    keep = np.zeros(len(scene.lights), bool)
    keep[light_modes.shadowmask_lights()] = True
    return keep


def shadowmask_skip(b) -> str | None:
    light_modes = b.loaded.light_modes
    if not len(light_modes.shadowmask_lights()):
        return "no shadowmask light"
    if not light_modes.masked().any():
        return "every shadowmask light was left without a channel: baked whole"
    return None


def shadowmask_step(b) -> None:
    """The bake's step that calls the hook (`shadowmask`) with the texels, the tracer (still
    open: before the gather's end) and the shadow rays the direct light kept for it (none where
    the direct light came from the cache), and with --probes each probe's occlusion of the same
    lights in the same channels (stages.probes.occlusion); b is run.bake's state."""
    from lightbake.stages import probes as probes_stage
    full = b.direct.direct_light
    mask, lights, channel = shadowmask(b.texels, b.tracer, b.scene, b.loaded.light_modes, full.kept_shadow_rays)
    drop_kept_shadow_rays(b)  # taken: the rest of the bake does not hold them
    probes = b.maps.probes
    if probes is not None:
        probes = dataclasses.replace(probes, occlusion=probes_stage.occlusion(probes.position, probes.valid, b.tracer,
                                                                              lights, channel))
    b.maps = dataclasses.replace(b.maps, shadowmask=mask, probes=probes)


def drop_kept_shadow_rays(b) -> None:
    """The direct light's kept shadow rays (stages.direct.KeptShadowRays) let go, once the stages
    that take them (--directional's, the shadowmask's) have."""
    full, texel = b.direct.direct_light, b.direct.lightmap_direct
    if full.kept_shadow_rays is None:
        return
    dl = dataclasses.replace(full, kept_shadow_rays=None)
    b.direct = dataclasses.replace(b.direct, direct_light=dl, lightmap_direct=dl if texel is full else
                                   dataclasses.replace(texel, kept_shadow_rays=None))


def export_argument(b) -> dict | None:
    """io.export's shadowmask argument ({"images": per atlas (H, W, 4), "lights": [(glTF light,
    glTF node, channel)]}) of a bake's shadowmask, None without one; the images are those of the
    atlas before any KTX2 padding (export grows them)."""
    mask = b.maps.shadowmask
    if mask is None:
        return None
    from lightbake.stages import shadowmask as shadowmask_stage
    light_modes = b.loaded.light_modes
    every = np.flatnonzero(light_modes.kept)[light_modes.shadowmask_lights()]  # rows of LightModes
    lights = [(int(light_modes.light[i]), int(light_modes.node[i]), int(light_modes.channel[i]))
              for i in every if light_modes.channel[i] >= 0]
    return {"images": shadowmask_stage.images(b.texels, b.atlas, mask.visibility, b.patches.texel_region),
            "lights": lights}


def report(b) -> dict | None:
    """The report's `shadowmask`: {paths, lights: per shadowmask light with a channel {name,
    channel, rays (the stage's own casts), rays_reused (taken from the direct light's), seconds,
    mean_visibility, lit_fraction, shadowed_fraction}, probes_occlusion}, None without a
    shadowmask texture."""
    mask = b.maps.shadowmask
    if mask is None:
        return None
    light_modes = b.loaded.light_modes
    names = [b.scene.lights.names[i] for i in light_modes.shadowmask_lights()]
    return {"lights": [x for x in mask.stats(names) if x["channel"] >= 0],
            "probes_occlusion": b.maps.probes is not None and b.maps.probes.occlusion is not None}


def with_light_modes(document, modes: LightModes, light_units: str = "auto", ranges=None):
    """A copy of the output's source document in which every light whose mode is not baked says
    it: `extras.lightbake.mode` on its KHR_lights_punctual light (merged into the extras it has), or,
    where two nodes place one light with different modes, on each of those nodes. The same
    document where every light is baked.

    An engine draws those lights itself, against the lightmap, so each also says how the bake
    read it where that is not the file's glTF reading (light_units: Settings.light_units; the
    convention from io.gltf_lights.light_convention): `extras.lightbake.intensity_scale`, the
    factor from the file's intensity to the one the bake used (Scene.lights.intensity over the
    file's: 1/683 in blender-spec, 1/(4 pi) for a point or spot in blender-raw; not written where
    it is 1), and, for a spot of a Blender file, `spot_model: "blender"`: the bake drew its cone as
    Cycles does (stages.direct.spot_falloff's SPOT_BLENDER), not KHR_lights_punctual's ramp.
    ranges: (k,) metres, the lights' `range` settings (LightSettings.range; inf: none): a light
    the engine draws gets it as its KHR_lights_punctual `range`, so the engine bounds it as the
    bake did (the smallest, where nodes placing one light give it different ranges)."""
    if modes.all_baked:
        return document
    got = modes.effective  # a shadowmask light without a channel says baked: it is baked whole
    from lightbake.io import gltfdoc
    doc = gltfdoc.copy_document(document)
    doc.set_binary_blob(document.binary_blob())
    defs = doc.extensions["KHR_lights_punctual"]["lights"]
    by_light: dict = {}
    ranges = np.full(len(modes), np.inf) if ranges is None else np.asarray(ranges, np.float64)
    for li, node, m, back, r in zip(modes.light, modes.node, got, modes.fell_back, ranges):
        by_light.setdefault(int(li), []).append((int(node), int(m), bool(back), float(r)))
    convention = _light_convention(document, light_units)
    for li, placed in by_light.items():
        if any(m != BAKED for _, m, _, _ in placed):
            defs[li]["extras"] = _with_units(defs[li].get("extras"), defs[li].get("type"), convention)
            given = min(r for _, _, _, r in placed)
            if np.isfinite(given) and defs[li].get("type") != "directional":
                defs[li]["range"] = given
        if len({m for _, m, _, _ in placed}) == 1:
            if placed[0][1] != BAKED or any(back for _, _, back, _ in placed):
                defs[li]["extras"] = _with_mode(defs[li].get("extras"), placed[0][1])
            continue
        for node, m, back, _ in placed:
            if m != BAKED or back:
                doc.nodes[node].extras = _with_mode(doc.nodes[node].extras, m)
    return doc


def _light_convention(document, light_units: str) -> str:
    from lightbake.io.gltf_lights import light_convention
    return light_convention(document, light_units)


def bake_reading(kind: str, convention: str) -> tuple:
    """(intensity scale, spot_blender) of a light of glTF type kind ('point', 'spot',
    'directional') read in convention as io.gltf_lights.read_lights reads it: the factor from the
    file's intensity to the bake's, and whether a spot's cone is Cycles' (SPOT_BLENDER)."""
    from lightbake.io.gltf_lights import _BLENDER_FACTORS  # the one table of the conventions' factors
    if convention not in _BLENDER_FACTORS:
        return 1.0, False
    local, sun = _BLENDER_FACTORS[convention]
    return float(sun if kind == "directional" else local), kind == "spot"


def _with_units(extras, kind, convention: str):
    scale, spot_blender = bake_reading(kind, convention)
    if scale == 1.0 and not spot_blender:
        return extras
    extras = dict(extras) if isinstance(extras, dict) else {}
    own = extras.get("lightbake")
    extras["lightbake"] = {**(own if isinstance(own, dict) else {}),
                           **({"intensity_scale": scale} if scale != 1.0 else {}),
                           **({"spot_model": "blender"} if spot_blender else {})}
    return extras


def _with_mode(extras, mode: int) -> dict:
    extras = dict(extras) if isinstance(extras, dict) else {}
    if extras.get("lightbake_mode", LIGHT_MODES[mode]) != LIGHT_MODES[mode]:
        del extras["lightbake_mode"]  # a fallen-back light's flat "shadowmask" would contradict the nested mode
    own = extras.get("lightbake")
    extras["lightbake"] = {**(own if isinstance(own, dict) else {}), "mode": LIGHT_MODES[mode]}
    return extras

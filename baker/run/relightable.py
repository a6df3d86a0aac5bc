"""The bake's `--relightable` steps (stages.relight): each punctual light and emissive material
solved apart, the bases' weights for this bake's intensities, and with --cache the bases of the
same lighting; and `--layers`' lightmaps, the same bases summed per light layer. b is run.bake's
state of one bake (run.state.BakeState)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lightbake.core.lighting_settings import DEFAULT_LAYER
from lightbake.run import cache as cache_mod
from lightbake.stages import lightmap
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


@dataclass(frozen=True)
class Layers:
    """One lightmap per light layer (--layers, issue 29 part 3), m layers in the order of
    LightingSettings.layers (those holding anything).

    names: m layer names; lights: per layer the names of the punctual lights in it (the kept ones:
    a realtime light is in none; an indirect or shadowmask light gives its bounce only);
    materials: per layer the names of the emissive materials kept apart in it; other: per layer
    whether it holds the rest (sky, environment, emission not kept apart: the default layer);
    value: per layer (t, 3) float64 texel values before denoising (the bases' gathers summed with
    their weights: the layers sum to the bake's gathered value, to rounding); images: per layer
    per atlas (H, W, 3) float32, made as the lightmap's (denoised per basis and summed where the
    bake denoises, dilated), before seam stitching."""

    names: list
    lights: list
    materials: list
    other: list
    value: list
    images: list

    def export_argument(self) -> dict:
        """io.export's layers argument."""
        return {"names": list(self.names), "images": self.images}

    def report(self, files: list, base) -> list:
        """The report's `layers`: per layer {name, lights, materials, other, files}; files: the
        export's EXRs (layer by layer, an atlas each) as paths relative to base (a function)."""
        per = len(files) // max(len(self.names), 1)
        return [{"name": n, "lights": li, "materials": m, "other": o, "files": [base(p) for p in files[i * per:(i + 1) * per]]}
                for i, (n, li, m, o) in enumerate(zip(self.names, self.lights, self.materials, self.other))]


def basis_layers(b) -> np.ndarray:
    """(1 + k + e,) int32 each basis's layer (stages.relight's order: the rest, the k kept punctual
    lights, the e emissive materials kept apart), an index into LightingSettings.layers (0: the
    default layer; a Scene without lighting settings: every basis there)."""
    lighting, parts = b.scene.lighting, b.direct.direct_light.parts
    materials = np.asarray(parts.emissive_materials, np.int64)
    count = 1 + len(b.scene.lights) + len(materials)
    if lighting is None:
        return np.zeros(count, np.int32)
    light_layer = np.asarray(lighting.lights.layer, np.int32)[b.loaded.light_modes.kept]
    source = b.scene.materials.source[materials]
    material_layer = np.where(source >= 0, lighting.material_layer[np.maximum(source, 0)], 0)
    return np.concatenate([[0], light_layer, material_layer]).astype(np.int32)


class LayerSums:
    """Per light layer (t, 3) float64, the bases' gathered texel values summed with their weights
    (the layers' values before denoising), filled as the bases' gathers pass through `tally`, so
    that one pass of relight.basis_gathers serves both the bases' denoising and the layers.
    layer_of: basis_layers' (1 + k + e,) layer of each basis; weights: the bases' weights."""

    def __init__(self, layer_of: np.ndarray, weights: list, texels: int, layers: int):
        self.layer_of, self.weights = layer_of, weights
        self.value = [np.zeros((texels, 3)) for _ in range(layers)]

    def tally(self, gathers):
        """The gathers (an iterable of each basis's Gathered, in basis order) passed on unchanged,
        each added to its layer's sum with its weight on the way."""
        for layer, w, g in zip(self.layer_of, self.weights, gathers):
            self.value[layer] += g.value * np.asarray(w, np.float64)
            yield g


def layer_sums(b) -> LayerSums:
    """An empty LayerSums for the bake's bases and layers (--layers with bases)."""
    names = b.scene.lighting.layers if b.scene.lighting is not None else (DEFAULT_LAYER,)
    return LayerSums(basis_layers(b), b.solved.weights, len(b.texels), len(names))


def basis_gathers(b, variances: list | None = None):
    """relight.basis_gathers of the bake's bases: each basis's direct light in the lightmap (the
    light modes' direct_in_lightmap) plus its own final gather, one basis at a time."""
    dl = b.direct.direct_light
    direct = relight_stage.lightmap_bases(relight_stage.direct_bases(dl.parts),
                                          b.loaded.light_modes.direct_in_lightmap())
    return relight_stage.basis_gathers(b.texels, b.patches, dl, b.form_factors, direct, b.solved.bases.radiosity,
                                       b.scene.sky, b.settings.patch_texels, variances)


def layers(b, sums: LayerSums | None = None) -> Layers:
    """The bake's light layers (--layers): per layer, relight.combine of the bases in it (their
    texel values: sums, where the bases' denoising tallied every basis, else one pass of
    basis_gathers here; their images from the bases' denoised images where the bake denoised them
    apart), run after the lightmap step. Without bases (nothing to keep apart) the one default
    layer is the bake's lightmap."""
    scene, sv = b.scene, b.solved
    names = scene.lighting.layers if scene.lighting is not None else (DEFAULT_LAYER,)
    if sv.bases is None:
        value = b.gathered.texel_light.value
        return Layers(names=[names[0]], lights=[[]], materials=[[]], other=[True], value=[value],
                      images=[list(b.outputs.lightmaps.images)])
    dl = b.direct.direct_light
    rest_lit = bool(np.any(relight_stage.direct_bases(dl.parts)[0])) or bool(np.any(sv.bases.radiosity[0]))
    _warn_emission_left_in_the_rest(b, names)
    if sums is None:
        sums = layer_sums(b)
        for _ in sums.tally(basis_gathers(b)):
            pass
    layer_of, value = sums.layer_of, sums.value
    light_names = list(scene.lights.names)
    materials = [scene.materials.names[m] for m in dl.parts.emissive_materials]
    k = len(light_names)
    region = b.patches.texel_region
    rows = []  # (name, lights, materials, other, value, images) of each layer holding anything
    for i, name in enumerate(names):
        members = np.flatnonzero(layer_of == i)
        lights = [light_names[j - 1] for j in members if 1 <= j <= k]
        mats = [materials[j - 1 - k] for j in members if j > k]
        rest = i == 0 and rest_lit
        if not (lights or mats or rest):
            continue  # a layer no kept light or material is in (a realtime light's), or an unlit rest
        filtered = None
        if sv.bases.images is not None:
            filtered = relight_stage.combine_images([sv.weights[j] for j in members],
                                                    [sv.bases.images[j] for j in members])
        maps = lightmap.lightmaps(b.texels, b.atlas, value[i], None, False, region, filtered)
        rows.append((name, lights, mats, i == 0, value[i], maps.images))
    return Layers(*(list(column) for column in zip(*rows))) if rows else Layers([], [], [], [], [], [])


def _warn_emission_left_in_the_rest(b, names) -> None:
    """A warning for each emissive material of a layer other than the default that was not kept
    apart (direct.MAX_EMISSIVE_BASES): its light is in the default layer."""
    lighting = b.scene.lighting
    if lighting is None:
        return
    from lightbake.stages import direct
    apart = set(np.asarray(b.lighting.emissive_apart).tolist())
    for m in direct.emitting_materials(b.scene)[0]:
        source = int(b.scene.materials.source[m])
        layer = int(lighting.material_layer[source]) if source >= 0 else 0
        if layer != 0 and int(m) not in apart:
            b.warnings.append(f"layers: emissive material {b.scene.materials.names[m]!r} of layer {names[layer]!r} is "
                              f"not kept apart (at most {direct.MAX_EMISSIVE_BASES}): its light is in the "
                              f"{names[0]!r} layer")

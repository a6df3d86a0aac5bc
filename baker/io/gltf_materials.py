"""glTF materials as core.data.Materials: albedo is the diffuse reflectance glTF's
metallic-roughness model gives, baseColorFactor x baseColorTexture (decoded from sRGB) x
(1 - metallicFactor x metallicRoughnessTexture.b), averaged over texture space (over the base
texture's pixels; with a metallic texture, over a grid both are sampled on); emission is
emissiveFactor x KHR_materials_emissive_strength x mean(emissiveTexture). MaterialMaps keep the
factors and textures for the per-point values of stages.surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core import tolerances
from lightbake.core.data import Materials
from lightbake.core.materials import BLEND, MASK, OPAQUE, MaterialMaps
from lightbake.io.gltf_textures import texture_mean, texture_ref


def material_maps(doc, m, path, cache):
    pbr = m.pbrMetallicRoughness
    base = np.asarray(pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1], np.float64)
    metallic = 1.0 if pbr is None or pbr.metallicFactor is None else float(pbr.metallicFactor)
    strength = ((m.extensions or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
    mode = {"MASK": MASK, "BLEND": BLEND}.get(m.alphaMode or "OPAQUE", OPAQUE)
    transmission = ((m.extensions or {}).get("KHR_materials_transmission") or {}).get("transmissionFactor", 0.0)
    if transmission and mode == OPAQUE:
        # Transmission lets light through like a BLEND surface of alpha 1 - transmission: what a
        # diffuse light bake can use of it (no refraction).
        mode, base = BLEND, np.concatenate([base[:3], [base[3] * (1 - float(transmission))]])
    return MaterialMaps(
        base_factor=base, emissive_factor=np.asarray(m.emissiveFactor or [0, 0, 0], np.float64) * float(strength),
        metallic=metallic,
        base=texture_ref(doc, pbr.baseColorTexture if pbr else None, path, cache, True),
        emissive=texture_ref(doc, m.emissiveTexture, path, cache, True),
        metallic_roughness=texture_ref(doc, pbr.metallicRoughnessTexture if pbr else None, path, cache, False),
        alpha_mode=mode, alpha_cutoff=0.5 if m.alphaCutoff is None else float(m.alphaCutoff))


MEAN_GRID = 512  # at most this many samples a side for the mean of base x (1 - metallic)


def _mean_albedo(mm: MaterialMaps) -> np.ndarray:
    """Mean of baseColor.rgb x (1 - metallic) over texture space [0, 1]^2 (the textures sampled as
    stages.surface samples them), for a material whose metallic comes from a texture."""
    images = [t.image.shape[:2] for t in (mm.base, mm.metallic_roughness) if t is not None]
    n = int(min(MEAN_GRID, max(max(h, w) for h, w in images)))
    g = (np.arange(n) + 0.5) / n
    uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    base = np.broadcast_to(mm.base_factor[:3], (len(uv), 3))
    if mm.base is not None:
        base = base * mm.base.sample(uv)[:, :3]
    metallic = np.clip(mm.metallic * mm.metallic_roughness.sample(uv)[:, 2], 0.0, 1.0)
    return (base * (1.0 - metallic)[:, None]).mean(0)


def read_materials(doc: gl.GLTF2, path: Path, used: list) -> tuple[Materials, list]:
    """Materials for the glTF material indices in `used` (None: the default material)."""
    names, albedo, emission, double, source, notes, maps = [], [], [], [], [], [], []
    cache = {}  # decoded images, shared by the texture means and the TextureRefs
    for m_index in used:
        if m_index is None:
            names.append("default"), albedo.append([1.0, 1.0, 1.0]), emission.append([0.0] * 3)
            double.append(False), source.append(-1)
            maps.append(MaterialMaps(base_factor=np.array([tolerances.ALBEDO_MAX] * 3 + [1.0]),
                                     emissive_factor=np.zeros(3)))
            continue
        m = doc.materials[m_index]
        maps.append(material_maps(doc, m, path, cache))
        pbr = m.pbrMetallicRoughness
        base = np.asarray((pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1])[:3], np.float64)
        metallic = 1.0 if pbr is None or pbr.metallicFactor is None else float(pbr.metallicFactor)
        tex = texture_mean(doc, pbr.baseColorTexture if pbr else None, path, cache)
        if tex is not None:
            base = base * tex
        a = base * (1.0 - np.clip(metallic, 0.0, 1.0))
        if maps[-1].metallic_roughness is not None and metallic > 0:
            a = _mean_albedo(maps[-1])
        e = np.asarray(m.emissiveFactor or [0, 0, 0], np.float64)
        strength = ((m.extensions or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
        e = e * float(strength)
        etex = texture_mean(doc, m.emissiveTexture, path, cache)
        if etex is not None:
            e = e * etex
        if np.any(a > tolerances.ALBEDO_MAX):
            notes.append({"what": f"material '{m.name or m_index}'",
                          "reason": f"albedo {a.round(4).tolist()} clamped to {tolerances.ALBEDO_MAX}: a closed "
                                    "scene with albedo 1 has no finite radiosity"})
        names.append(m.name or f"material{m_index}")
        albedo.append(np.clip(a, 0.0, tolerances.ALBEDO_MAX))
        emission.append(np.maximum(e, 0.0))
        double.append(bool(m.doubleSided))
        source.append(m_index)
    if any(x is None for x in used):
        notes.append({"what": "default material", "reason": "glTF's default material (white, metallic 1 per the "
                      "spec) taken as white diffuse albedo " + str(tolerances.ALBEDO_MAX)})
        albedo[used.index(None)] = [tolerances.ALBEDO_MAX] * 3
    mats = Materials(names=names, albedo=np.asarray(albedo, np.float64).reshape(-1, 3),
                     emission=np.asarray(emission, np.float64).reshape(-1, 3),
                     double_sided=np.asarray(double, bool), source=np.asarray(source, np.int32), maps=maps)
    return mats, notes


UNLIT = "unlit material (KHR_materials_unlit): it shows its base colour, light does not change it"
EMISSIVE = "purely emissive material (no diffuse albedo): it glows and reflects nothing"


def no_lightmap_reason(doc: gl.GLTF2, mats: Materials, m: int) -> str | None:
    """Why a material needs no lightmap (UNLIT, EMISSIVE), or None."""
    src = int(mats.source[m])
    if src >= 0 and "KHR_materials_unlit" in (doc.materials[src].extensions or {}):
        return UNLIT
    if mats.emission[m].max() > 0 and mats.albedo[m].max() == 0:
        return EMISSIVE
    return None


def zero_albedo_warnings(mats: Materials, used: np.ndarray) -> list:
    """A warning per material in use (used: slots) whose diffuse albedo is zero everywhere: its
    lightmap is black (metal reflects no diffuse light), though it still blocks light."""
    out = []
    for k in np.unique(used):
        if mats.albedo[k].max() <= 0 and mats.emission[k].max() <= 0:
            mm = mats.maps[k] if mats.maps else None
            why = "metallic 1" if mm is not None and mm.metallic >= 1 and mm.metallic_roughness is None else "a black base colour"
            out.append(f"material '{mats.names[k]}': diffuse albedo 0 everywhere ({why}): its lightmap is black; "
                       "it still blocks light")
    return out

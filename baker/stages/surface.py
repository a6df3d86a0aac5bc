"""Stage surface: what the surface is at a point: albedo, emission and opacity from the material's
factors, its textures and the vertex colours.

glTF's metallic-roughness material, at a point with texture coordinates uv:
- albedo = baseColorFactor.rgb x baseColorTexture(uv).rgb (decoded from sRGB) x COLOR_0.rgb x
  (1 - metallicFactor x metallicRoughnessTexture(uv).b), clamped to tolerances.ALBEDO_MAX;
- emission = emissiveFactor x emissiveStrength x emissiveTexture(uv).rgb (sRGB);
- alpha = baseColorFactor.a x baseColorTexture(uv).a x COLOR_0.a: with alphaMode MASK the point
  is solid where alpha >= alphaCutoff (default 0.5) and absent elsewhere; with BLEND it lets
  1 - alpha of the light through, tinted by its colour; OPAQUE is solid everywhere.
Textures are sampled bilinearly with the sampler's wrap modes (REPEAT, CLAMP_TO_EDGE,
MIRRORED_REPEAT) and KHR_texture_transform (offset, rotation, scale, texCoord) applied to uv.

`texel_surface` averages these over each texel's sub-samples, so that a patch's albedo is the
texture averaged over its footprint (a red carpet bleeds red) and an emissive texture emits texel
by texel. `Surface.at` evaluates them at ray hits, for emitters met by rays and for transparency.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightbake.core import tolerances
from lightbake.core.data import Scene, Texels
from lightbake.core.materials import BLEND, MASK, OPAQUE

STAGE = "surface"


class Surface:
    """Evaluates a scene's materials at points given as (triangle, barycentrics)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.maps = scene.materials.maps or []
        self.has_colour = scene.color0 is not None
        mats = self.maps
        self.varies = self.has_colour or any(m.varies for m in mats)
        self.alpha_mode = np.array([m.alpha_mode for m in mats] or [OPAQUE], np.int8)
        # Triangles whose rays may pass: MASK and BLEND materials.
        self.see_through = (self.alpha_mode[scene.material] != OPAQUE) if mats else np.zeros(scene.triangle_count, bool)

    def emissive_texture(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(m, 3) the emissive texture's linear colour at points tri (m,), bary (m, 3) (1 for a
        material without one): the emission without emissiveFactor x strength."""
        tri = np.asarray(tri, np.int64)
        out = np.ones((len(tri), 3))
        mats = self.scene.material[tri]
        for k in np.unique(mats):
            mm = self.maps[k] if k < len(self.maps) else None
            if mm is None or mm.emissive is None:
                continue
            sel = np.flatnonzero(mats == k)
            out[sel] = np.maximum(mm.emissive.sample(self._uv(tri[sel], bary[sel], mm.emissive.tex_coord))[:, :3], 0.0)
        return out

    def at(self, tri: np.ndarray, bary: np.ndarray):
        """albedo (m, 3), emission (m, 3) and alpha (m,) at points tri (m,) int, bary (m, 3)."""
        sc = self.scene
        tri = np.asarray(tri, np.int64)
        m = len(tri)
        mats = sc.material[tri]
        albedo = sc.materials.albedo[mats].copy()
        emission = sc.materials.emission[mats].copy()
        alpha = np.ones(m)
        if not self.maps:
            return albedo, emission, alpha
        colour = None
        if self.has_colour:
            colour = np.einsum("ik,ikj->ij", bary, sc.color0[tri].astype(np.float64))
        for k in np.unique(mats):
            mm = self.maps[k]
            if not mm.varies and colour is None and mm.alpha_mode == OPAQUE:
                continue
            sel = np.flatnonzero(mats == k)
            base = np.broadcast_to(mm.base_factor, (len(sel), 4)).copy()
            if mm.base is not None:
                base *= mm.base.sample(self._uv(tri[sel], bary[sel], mm.base.tex_coord))
            if colour is not None:
                base *= colour[sel]
            metallic = np.full(len(sel), mm.metallic)
            if mm.metallic_roughness is not None:
                metallic *= mm.metallic_roughness.sample(self._uv(tri[sel], bary[sel], mm.metallic_roughness.tex_coord))[:, 2]
            albedo[sel] = np.clip(base[:, :3] * (1 - np.clip(metallic, 0, 1))[:, None], 0, tolerances.ALBEDO_MAX)
            e = np.broadcast_to(mm.emissive_factor, (len(sel), 3)).copy()
            if mm.emissive is not None:
                e *= mm.emissive.sample(self._uv(tri[sel], bary[sel], mm.emissive.tex_coord))[:, :3]
            emission[sel] = np.maximum(e, 0)
            if mm.alpha_mode == MASK:
                alpha[sel] = (base[:, 3] >= mm.alpha_cutoff).astype(np.float64)
            elif mm.alpha_mode == BLEND:
                alpha[sel] = np.clip(base[:, 3], 0, 1)
        return albedo, emission, alpha

    def _uv(self, tri, bary, tex_coord):
        uv = self.scene.uv1 if tex_coord == 1 else self.scene.uv0
        out = np.einsum("ik,ikj->ij", bary, uv[tri].astype(np.float64))
        return np.nan_to_num(out)


def sample_barycentrics(scene: Scene, texels: Texels):
    """(t, S, 3) barycentrics of every texel sub-sample in its triangle (0 for empty slots)."""
    tri = np.maximum(texels.sample_triangle, 0)
    p = scene.positions[tri]  # (t, S, 3, 3)
    e1, e2 = p[..., 1, :] - p[..., 0, :], p[..., 2, :] - p[..., 0, :]
    d = texels.sample_position - p[..., 0, :]
    d11, d12, d22 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
    b1, b2 = (d * e1).sum(-1), (d * e2).sum(-1)
    det = d11 * d22 - d12 * d12
    safe = np.where(np.abs(det) > 0, det, 1.0)
    v = (d22 * b1 - d12 * b2) / safe
    w = (d11 * b2 - d12 * b1) / safe
    out = np.stack([1 - v - w, v, w], -1)
    return np.where((texels.sample_triangle >= 0)[..., None], np.clip(out, 0, 1), 0.0)


@dataclass(frozen=True)
class TexelSurface:
    """Per texel, averaged over its live sub-samples: albedo (t, 3), emission (t, 3),
    coverage (t,) the solid fraction (1 for opaque materials)."""

    albedo: np.ndarray
    emission: np.ndarray
    coverage: np.ndarray


def texel_surface(scene: Scene, texels: Texels, surface: Surface) -> TexelSurface | None:
    """The texels' surface, or None when every material is uniform (then the material table is
    exact and the stage is skipped)."""
    if not surface.varies and not (surface.alpha_mode != OPAQUE).any():
        return None
    live = texels.sample_triangle >= 0
    ti, si = np.nonzero(live)
    bary = sample_barycentrics(scene, texels)[ti, si]
    albedo, emission, alpha = surface.at(texels.sample_triangle[ti, si], bary)
    t = len(texels)
    n = np.maximum(live.sum(1), 1).astype(np.float64)
    cov = np.bincount(ti, alpha, t) / n
    solid = np.maximum(np.bincount(ti, alpha, t), 1e-300)
    # Albedo of the solid part (the rays that meet a cut-out texel meet only its solid part);
    # emission over the whole texel.
    a = np.stack([np.bincount(ti, alpha * albedo[:, c], t) for c in range(3)], 1) / solid[:, None]
    a = np.where((cov > 0)[:, None], a, 0.0)
    e = np.stack([np.bincount(ti, emission[:, c], t) for c in range(3)], 1) / n[:, None]
    return TexelSurface(albedo=a, emission=e, coverage=cov)

"""Stage patches: Texels + Scene -> Patches (the finite elements of the radiosity system).

A patch is the set of covered texels of one chart inside one cell of a grid of
patch_texels x patch_texels texels over the atlas. Every covered texel is in exactly one patch.
Patch quantities are area-weighted over its texels: centre, normal, albedo and emission.
A ray hit (triangle, barycentrics) finds its patch in constant time: the hit's lightmap uv names a
texel, the texel names its patch (`patch_of_hits`).
"""

from __future__ import annotations

import numpy as np

from .data import Atlas, Patches, Scene, Texels

STAGE = "patches"


def patches(texels: Texels, scene: Scene, atlas: Atlas, patch_texels: int) -> Patches:
    k = patch_texels
    gx, gy = texels.x // k, texels.y // k
    # Key by (atlas, chart, cell); charts are unique over atlases, cells are bounded by the size.
    cells = (atlas.sizes.max() // k + 1).astype(np.int64)
    key = (texels.chart.astype(np.int64) * cells + gy) * cells + gx
    _, first, texel_patch = np.unique(key, return_index=True, return_inverse=True)
    texel_patch = texel_patch.astype(np.int32)
    q = len(first)
    w = texels.area
    wsum = np.bincount(texel_patch, weights=w, minlength=q)
    safe = np.where(wsum > 0, wsum, 1.0)
    live = texels.sample_triangle >= 0
    mean_pos = np.nansum(np.where(live[..., None], texels.sample_position, 0.0), 1) / np.maximum(live.sum(1), 1)[:, None]
    centre = np.stack([np.bincount(texel_patch, weights=w * mean_pos[:, j], minlength=q) for j in range(3)], 1) / safe[:, None]
    geo = scene.geometric_normals[texels.triangle].astype(np.float64)
    normal = np.stack([np.bincount(texel_patch, weights=w * geo[:, j], minlength=q) for j in range(3)], 1)
    nn = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(nn > 0, normal / np.maximum(nn, 1e-300), geo[first])
    mat = scene.material[texels.triangle]
    albedo = _weighted(texel_patch, w, scene.materials.albedo[mat], q, safe)
    emission = _weighted(texel_patch, w, scene.materials.emission[mat], q, safe)
    # The patch of each triangle's centroid, for hits that land on no covered texel.
    tri_patch = np.full(scene.triangle_count, -1, np.int32)
    centroid_uv = atlas.uv.astype(np.float64).mean(1)
    idx = texel_index(texels, atlas, np.arange(scene.triangle_count), centroid_uv)
    tri_patch[idx >= 0] = texel_patch[idx[idx >= 0]]
    owned = np.full(scene.triangle_count, -1, np.int32)
    owned[texels.triangle] = texel_patch  # a triangle whose centroid texel belongs to another
    tri_patch = np.where(tri_patch >= 0, tri_patch, owned)
    return Patches(texel_patch=texel_patch, triangle_patch=tri_patch, centre=centre, normal=normal, area=wsum,
                   albedo=albedo, emission=emission, atlas=texels.atlas[first].astype(np.int32),
                   chart=texels.chart[first].astype(np.int32), grid_x=gx[first].astype(np.int32),
                   grid_y=gy[first].astype(np.int32))


def _weighted(index, w, values, q, wsum):
    return np.stack([np.bincount(index, weights=w * values[:, j], minlength=q) for j in range(values.shape[1])], 1) / wsum[:, None]


def texel_index(texels: Texels, atlas: Atlas, tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(m,) int64 texel row at lightmap uv (m, 2) in triangle tri's atlas, -1 where uncovered or
    where the texel belongs to another chart than the triangle."""
    a = atlas.atlas[tri]
    size = atlas.sizes[a].astype(np.int64)
    x = np.clip(np.floor(uv[:, 0] * size[:, 0]).astype(np.int64), 0, size[:, 0] - 1)
    y = np.clip(np.floor(uv[:, 1] * size[:, 1]).astype(np.int64), 0, size[:, 1] - 1)
    idx = texels.lookup[texels.offset[a] + y * size[:, 0] + x].astype(np.int64)
    ok = idx >= 0
    ok[ok] = texels.chart[idx[ok]] == atlas.chart[tri[ok]]
    return np.where(ok, idx, -1)


def patch_of_hits(patches: Patches, texels: Texels, atlas: Atlas, tri: np.ndarray, u: np.ndarray,
                  v: np.ndarray) -> np.ndarray:
    """(m,) int32 patch hit by rays that met triangles tri (m,) at barycentrics (u, v); -1 for a
    miss (tri < 0)."""
    out = np.full(len(tri), -1, np.int32)
    hit = tri >= 0
    t = tri[hit]
    uvs = atlas.uv[t].astype(np.float64)
    u_, v_ = u[hit].astype(np.float64)[:, None], v[hit].astype(np.float64)[:, None]
    uv = (1 - u_ - v_) * uvs[:, 0] + u_ * uvs[:, 1] + v_ * uvs[:, 2]
    idx = texel_index(texels, atlas, t, uv)
    p = np.where(idx >= 0, patches.texel_patch[np.maximum(idx, 0)], patches.triangle_patch[t])
    out[hit] = p
    return out

"""The unwrap stage's first choice: the scene's own TEXCOORD_1 as the lightmap atlas, where every
lightmapped instance has one that lies in [0, 1], has no zero-area triangle, and covers no texel
centre twice (stages.unwrap calls it unless `force_unwrap`). Its charts are the triangles joined
through shared uv corners; one atlas, `resolution` a side, or at `texel_size` the side its uv
density gives (at most `max_size`)."""

from __future__ import annotations

import numpy as np

from lightbake.core import tolerances
from lightbake.core.data import Atlas, Scene
from lightbake.core.settings import Settings
from lightbake.rays import raster
from lightbake.rays.raster import cross2 as _cross2


def atlas(scene: Scene, settings: Settings, baked: np.ndarray):
    """An Atlas from the existing TEXCOORD_1 of the lightmapped instances (baked: (p,) bool), or
    (None, why not)."""
    rows = np.concatenate([np.arange(scene.instances.first_triangle[i], scene.instances.first_triangle[i]
                                     + scene.instances.triangle_count[i]) for i in np.flatnonzero(baked)])
    uv = scene.uv1[rows].astype(np.float64)
    if np.isnan(uv).any():
        return None, "not every primitive has a TEXCOORD_1"
    eps = 1e-6
    if uv.min() < -eps or uv.max() > 1 + eps:
        return None, "the existing TEXCOORD_1 leaves [0, 1]"
    live = scene.areas[rows] > 0
    uv_area = 0.5 * np.abs(_cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))
    if (uv_area[live] <= 0).any():
        return None, "the existing TEXCOORD_1 has zero-area triangles"
    if settings.texel_size is not None:
        density = np.sqrt(scene.areas[rows][live].sum() / uv_area[live].sum()) / settings.texel_size
        size = int(min(settings.max_size, max(16, np.ceil(density / 4) * 4)))
    else:
        size = settings.resolution
    if overlap_fraction(uv[live], size, size) > tolerances.UV_OVERLAP_FRACTION:
        return None, "the existing TEXCOORD_1 has overlapping triangles"
    # Charts: triangles connected through shared uv corners.
    chart = np.full(scene.triangle_count, -1, np.int32)
    chart[rows] = _uv_charts(uv)
    tri_atlas = np.full(scene.triangle_count, -1, np.int32)
    tri_atlas[rows] = 0
    inst = scene.instances
    vmaps, idxs, vuvs = [None] * len(inst), [None] * len(inst), [None] * len(inst)
    for i in np.flatnonzero(baked):
        s, c = inst.first_triangle[i], inst.triangle_count[i]
        faces = scene.corner_vertex[s:s + c]
        vuv = np.zeros((inst.vertex_count[i], 2), np.float32)
        vuv[faces.reshape(-1)] = scene.uv1[s:s + c].reshape(-1, 2)
        vmaps[i] = np.arange(inst.vertex_count[i], dtype=np.int32)
        idxs[i] = faces.astype(np.int32)
        vuvs[i] = vuv
    return Atlas(uv=np.nan_to_num(scene.uv1), atlas=tri_atlas, chart=chart, patch_group=chart,
                 sizes=np.array([[size, size]], np.int32), vertex_map=vmaps, indices=idxs, vertex_uv=vuvs,
                 reused=baked.copy(),
                 texels_per_metre=float(size * np.sqrt(uv_area[live].sum() / max(scene.areas[rows][live].sum(), 1e-300)))), ""


def overlap_fraction(uv: np.ndarray, width: int, height: int) -> float:
    """Fraction of covered texel centres that lie strictly inside two or more triangles.

    uv: (n, 3, 2) in [0, 1]."""
    px = uv * np.array([width, height], np.float64)
    tri, x, y = raster.candidates(px, width, height)
    centre = np.stack([x + 0.5, y + 0.5], 1)
    bary = raster.barycentric(px[tri], centre)
    inside = (bary > tolerances.INSIDE_EPS).all(1)
    flat = (y[inside].astype(np.int64) * width + x[inside])
    if len(flat) == 0:
        return 0.0
    counts = np.bincount(flat, minlength=width * height)
    return float((counts > 1).sum() / max((counts > 0).sum(), 1))


def _uv_charts(uv: np.ndarray) -> np.ndarray:
    """(n,) int32 connected components of triangles that share a uv corner (exact match)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n = len(uv)
    key = np.round(uv.reshape(-1, 2) * (1 << 20)).astype(np.int64)
    _, corner_id = np.unique(key, axis=0, return_inverse=True)
    corner_id = corner_id.reshape(-1)
    tri = np.repeat(np.arange(n), 3)
    m = coo_matrix((np.ones(3 * n), (tri, corner_id + n)), shape=(n + corner_id.max() + 1,) * 2)
    _, labels = connected_components(m, directed=False)
    _, chart = np.unique(labels[:n], return_inverse=True)
    return chart.astype(np.int32)

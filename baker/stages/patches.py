"""Stage patches: Texels + Scene -> Patches (the finite elements of the radiosity system).

A patch is the set of covered texels of one chart's piece (Atlas.patch_group: the chart, or
the xatlas chart that stages.nets joined into it, so that no patch spans a joined crease) inside
one cell of a grid of
patch_texels x patch_texels texels over the atlas, split where its texels cannot see each other:
a floor that runs under a thin wall must not average the light of both rooms into one element
(the classic radiosity leak). From an anchor texel (the patch's largest), an occlusion ray runs
to every other texel of the patch, both points lifted half a texel off the surface (so that a
gently curved chart, whose chords dip under the surface by L^2 / 8R, is not split); the texels it
cannot reach form a new patch, and so on for SPLIT_ROUNDS rounds. Texels in a gap (Texels.covered:
under a lamp plane, behind a cabinet) and open ones never share a patch or a denoising region, so
light trapped in the gap reaches the room only by the rays that leave the gap. Every covered
texel is in exactly one patch.
Patch quantities are area-weighted over its texels: centre, normal, albedo and emission.
A ray hit (triangle, barycentrics) finds its patch in constant time: the hit's lightmap uv names a
texel, the texel names its patch (`patch_of_hits`).
"""

from __future__ import annotations

import numpy as np

from lightbake.core.data import Atlas, Patches, Scene, Texels
from lightbake.rays import kernels
from lightbake.rays.raster import cross2
from lightbake.stages.texels import COVER_REACH, in_gap

STAGE = "patches"
SPLIT_ROUNDS = 3


def patches(texels: Texels, scene: Scene, atlas: Atlas, patch_texels: int, tracer=None, surface=None) -> Patches:
    """tracer: a raycast.Tracer to split patches by visibility (None: grid cells only);
    surface: a surface.TexelSurface (textured albedo and emission per texel), or None to take
    the material table."""
    k = patch_texels
    gx, gy = texels.x // k, texels.y // k
    # Key by (atlas, piece, cell); pieces are unique over atlases, cells are bounded by the size.
    # A gap's texels are patches of one texel: the light trapped in a gap falls off within a gap's
    # height of its opening, and what leaves the gap is the light there.
    kind = _kind(texels)
    fine = (kind == 1) | (texels.mixed if texels.mixed is not None else False)
    cx, cy = np.where(fine, texels.x, gx), np.where(fine, texels.y, gy)
    cells = (atlas.sizes.max() + 1).astype(np.int64)
    piece = atlas.patch_group[texels.triangle].astype(np.int64)
    # fine texels are keyed by their texel, the rest by their cell: a flag keeps a mixed texel at
    # (x, y) out of the cell numbered (x, y) (they were one patch: a carpet texel 1.5 m from its cell)
    key = (((piece * cells + cy) * cells + cx) * 2 + fine) * 2 + kind
    live = texels.sample_triangle >= 0
    mean_pos = np.nansum(np.where(live[..., None], texels.sample_position, 0.0), 1) / np.maximum(live.sum(1), 1)[:, None]
    _, cell = np.unique(key, return_inverse=True)
    region = piece.astype(np.int32)
    if tracer is not None and len(cell):
        lifted = _lifted(texels, scene, atlas, mean_pos, tracer)
        group = _split_by_visibility(cell.astype(np.int64), texels, lifted, tracer)
        key = cell.astype(np.int64) * (SPLIT_ROUNDS + 2) + group
        region = _regions(texels, atlas, piece, lifted, tracer)
    _, first, texel_patch = np.unique(key, return_index=True, return_inverse=True)
    texel_patch = texel_patch.astype(np.int32)
    q = len(first)
    w = texels.area
    wsum = np.bincount(texel_patch, weights=w, minlength=q)
    safe = np.where(wsum > 0, wsum, 1.0)
    centre = np.stack([np.bincount(texel_patch, weights=w * mean_pos[:, j], minlength=q) for j in range(3)], 1) / safe[:, None]
    geo = scene.geometric_normals[texels.triangle].astype(np.float64)
    normal = np.stack([np.bincount(texel_patch, weights=w * geo[:, j], minlength=q) for j in range(3)], 1)
    nn = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(nn > 0, normal / np.maximum(nn, 1e-300), geo[first])
    mat = scene.material[texels.triangle]
    if surface is None:
        albedo = _weighted(texel_patch, w, scene.materials.albedo[mat], q, safe)
    else:  # albedo over the solid part of the footprint, emission over all of it
        ws = w * surface.coverage
        solid = np.bincount(texel_patch, weights=ws, minlength=q)
        albedo = _weighted(texel_patch, ws, surface.albedo, q, np.where(solid > 0, solid, 1.0))
    emission = patch_emission(texel_patch, texels, scene, q, surface)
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
                   grid_y=gy[first].astype(np.int32), texel_region=region)


def _kind(texels: Texels) -> np.ndarray:
    """(t,) int64 1 for texels in a gap, 0 for open ones."""
    return np.zeros(len(texels), np.int64) if texels.covered is None else texels.covered.astype(np.int64)


def _lifted(texels, scene, atlas, point, tracer):
    """Each texel's point lifted half a texel off its surface, for visibility between texels."""
    normal = scene.geometric_normals[texels.triangle].astype(np.float64)
    size = atlas.sizes[atlas.atlas[texels.triangle]].astype(np.float64)
    uv_area = 0.5 * np.abs(cross2(atlas.uv[texels.triangle, 1] - atlas.uv[texels.triangle, 0],
                                  atlas.uv[texels.triangle, 2] - atlas.uv[texels.triangle, 0]))
    mpt = np.sqrt(scene.areas[texels.triangle] / np.maximum(uv_area * size[:, 0] * size[:, 1], 1e-300))
    return point + normal * np.maximum(0.5 * mpt, 2 * tracer.offset)[:, None]


def _visible(tracer, a, b):
    """(m,) bool: nothing lies between lifted points a and b (m, 3)."""
    d = b - a
    dist = np.linalg.norm(d, axis=1)
    seen = np.ones(len(a), bool)
    far = dist > 4 * tracer.offset
    if far.any():
        seen[far] = ~tracer.occluded(a[far], d[far], dist[far] - 2 * tracer.offset)
    return seen


def _regions(texels, atlas, piece, lifted, tracer):
    """(t,) int32 connected components of texels joined to their right and lower neighbours of the
    same piece of a chart (piece (t,): Atlas.patch_group) when those see each other."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    t = len(texels)
    kind = _kind(texels)
    rows, cols = [], []
    w = atlas.sizes[texels.atlas, 0].astype(np.int64)
    h = atlas.sizes[texels.atlas, 1].astype(np.int64)
    for dx, dy in ((1, 0), (0, 1)):
        nx, ny = texels.x + dx, texels.y + dy
        inside = (nx < w) & (ny < h)
        nb = np.full(t, -1, np.int64)
        nb[inside] = texels.lookup[texels.offset[texels.atlas[inside]] + ny[inside] * w[inside] + nx[inside]]
        ok = (nb >= 0)
        ok[ok] = piece[nb[ok]] == piece[ok]
        ok[ok] = kind[nb[ok]] == kind[ok]  # a gap's texels and the room's are regions apart
        i = np.flatnonzero(ok)
        j = nb[i]
        seen = _visible(tracer, lifted[i], lifted[j])
        rows.append(i[seen])
        cols.append(j[seen])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(r)), (r, c)), shape=(t, t))
    _, labels = connected_components(g, directed=False)
    return labels.astype(np.int32)


def _split_by_visibility(cell, texels, lifted, tracer):
    """(t,) int64 sub-group of each texel inside its cell: 0 for those the cell's anchor sees, then
    1, 2 ... for those each later anchor sees; texels left after SPLIT_ROUNDS share the last."""
    t = len(cell)
    group = np.zeros(t, np.int64)
    pending = np.ones(t, bool)
    for round_ in range(SPLIT_ROUNDS + 1):
        idx = np.flatnonzero(pending)
        if len(idx) == 0:
            break
        group[idx] = round_
        if round_ == SPLIT_ROUNDS:
            break
        # Anchor of each cell's pending texels: the largest (then the first).
        order = idx[np.lexsort((idx, -texels.area[idx], cell[idx]))]
        starts = np.r_[True, cell[order][1:] != cell[order][:-1]]
        anchor_of_cell = np.full(cell.max() + 1, -1, np.int64)
        anchor_of_cell[cell[order[starts]]] = order[starts]
        anchor = anchor_of_cell[cell[idx]]
        test = idx[anchor != idx]
        a = anchor_of_cell[cell[test]]
        seen = _visible(tracer, lifted[a], lifted[test])
        pending[:] = False
        pending[test[~seen]] = True
    return group


def patch_emission(texel_patch: np.ndarray, texels: Texels, scene: Scene, q: int, surface=None) -> np.ndarray:
    """(q, 3) emitted radiance of each patch: the area-weighted mean over its texels of the
    material's emission, or of surface.emission (a surface.TexelSurface). Also made anew for
    patches taken from the cache (the geometry key leaves emission out)."""
    w = texels.area
    wsum = np.bincount(texel_patch, weights=w, minlength=q)
    values = scene.materials.emission[scene.material[texels.triangle]] if surface is None else surface.emission
    return _weighted(texel_patch, w, values, q, np.where(wsum > 0, wsum, 1.0))


def _weighted(index, w, values, q, wsum):
    return np.stack([np.bincount(index, weights=w * values[:, j], minlength=q) for j in range(values.shape[1])], 1) / wsum[:, None]


def texel_index(texels: Texels, atlas: Atlas, tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(m,) int64 texel row at lightmap uv (m, 2) in triangle tri's atlas, -1 where uncovered or
    where the texel belongs to another chart than the triangle."""
    a = atlas.atlas[tri]
    none = a < 0  # not lightmapped: no texel
    a = np.maximum(a, 0)
    size = atlas.sizes[a].astype(np.int64)
    x = np.clip(np.floor(uv[:, 0] * size[:, 0]).astype(np.int64), 0, size[:, 0] - 1)
    y = np.clip(np.floor(uv[:, 1] * size[:, 1]).astype(np.int64), 0, size[:, 1] - 1)
    idx = texels.lookup[texels.offset[a] + y * size[:, 0] + x].astype(np.int64)
    ok = (idx >= 0) & ~none
    ok[ok] = texels.chart[idx[ok]] == atlas.chart[tri[ok]]
    return np.where(ok, idx, -1)


def hit_table(patches: Patches, texels: Texels, near: bool = True) -> np.ndarray:
    """(sum of W*H, 4) int32, one record for each atlas pixel: its texel row (-1: uncovered), the
    texel's chart, its patch, and whether a hit there needs a check (0 when near is False): it lies
    near other geometry, or straddles a gap's edge (kernels.patch_of_hits)."""
    lut = texels.lookup.astype(np.int64)
    covered = lut >= 0
    table = np.full((len(lut), 4), -1, np.int32)
    table[:, 3] = 0
    t = lut[covered]
    table[covered, 0] = t
    table[covered, 1] = texels.chart[t]
    table[covered, 2] = patches.texel_patch[t]
    if near and texels.near_geometry is not None:
        table[covered, 3] = texels.near_geometry[t]
    if near and texels.mixed is not None:
        table[covered, 3] |= texels.mixed[t]
    if near and texels.across is not None:
        table[covered, 3] |= texels.across[t] >= 0
    return table


SIGHT_BACK = 2.0  # tracer offsets back along the ray that a hit's sight line starts (patch_of_hits)


def sight_blocked(texels: Texels, tracer, points: np.ndarray, texel: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(k,) bool: from hit points (k, 3) on triangles tri, on texels near other geometry, the
    texel's nearest sub-sample cannot be seen (so the hit meets no patch: light that would leak
    through a thin wall is dropped)."""
    k = len(points)
    start, way, length = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    kernels.sight_lines(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(texel, np.int64),
                        np.ascontiguousarray(tri, np.int32), texels.sample_triangle, texels.sample_position,
                        tracer.geometric_normals, float(tracer.offset), start, way, length)
    blocked = np.zeros(k, bool)
    far = np.flatnonzero(length > 2 * tracer.offset)
    if len(far):
        blocked[far] = tracer.occluded(start[far], way[far], length[far] - 2 * tracer.offset)
    return blocked


def patch_of_hits(patches: Patches, texels: Texels, atlas: Atlas, tri: np.ndarray, u: np.ndarray,
                  v: np.ndarray, tracer=None, rays: tuple | None = None, pixels: np.ndarray | None = None) -> np.ndarray:
    """(m,) int32 patch hit by rays that met triangles tri (m,) at barycentrics (u, v); -1 for a
    miss (tri < 0). With tracer and rays = (origins (m, 3), directions (m, 3) unit, hit distances
    (m,)): a hit on a texel near other geometry (one that may straddle a thin wall, its samples on
    one side) takes the texel's patch only if it sees the texel's nearest sample; otherwise it
    meets no patch (-1), and light that would leak through the wall is dropped. pixels: the
    hit_table, made once by callers that ask for many blocks of rays."""
    tri = np.ascontiguousarray(tri, np.int32)
    out = np.empty(len(tri), np.int32)
    check = np.empty(len(tri), np.int64)
    with_sight = tracer is not None and rays is not None
    if pixels is None or not with_sight:
        pixels = hit_table(patches, texels, near=with_sight)
    kernels.patch_of_hits(tri, np.ascontiguousarray(u, np.float32), np.ascontiguousarray(v, np.float32), atlas.uv,
                          atlas.atlas, atlas.sizes, texels.offset, pixels, atlas.chart, patches.triangle_patch, out,
                          check)
    checked = np.flatnonzero(check >= 0)
    if len(checked):
        origins, directions, distances = rays
        points = origins[checked] + directions[checked] * distances[checked, None]
        texel = check[checked]
        near = texels.near_geometry[texel] if texels.near_geometry is not None else np.zeros(len(texel), bool)
        if texels.mixed is not None:  # a hit on a texel across a gap's edge: the row of its side
            edge = texels.mixed[texel]
            if texels.across is not None:  # or beside it: the neighbour's, where the hit is on its side
                edge = edge | (texels.across[texel] >= 0)
            m = np.flatnonzero(edge)
            if len(m):
                gap = in_gap(tracer, points[m], tracer.geometric_normals[tri[checked][m]],
                             COVER_REACH * texels.metres[texel[m]], np.zeros(len(m)))
                other = m[gap != texels.covered[texel[m]]]
                texel[other] = np.where(texels.twin[texel[other]] >= 0, texels.twin[texel[other]],
                                        texels.across[texel[other]] if texels.across is not None else -1)
                out[checked[other]] = patches.texel_patch[texel[other]]
        blocked = np.zeros(len(checked), bool)
        if near.any():
            # The sight line starts a little back along the ray, where the ray has been: a hit on
            # an edge where two faces meet (a closed box's corner) would start it behind the other
            # face, lifted off its own one alone, and see that face block it (one form-factor ray
            # in 10^7, -0.2% in a furnace of albedo 0.999). A hit beyond a thin wall from the
            # texel's samples keeps the wall between: the ray came from its side.
            back = points[near] - directions[checked][near] * (SIGHT_BACK * tracer.offset)
            blocked[near] = sight_blocked(texels, tracer, back, texel[near], tri[checked][near])
        out[checked[blocked]] = -1
    return out

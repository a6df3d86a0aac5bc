"""Stage form factors: Patches + Embree -> FormFactors (sparse F, CSR float32 / int32).

F[i, j] is the fraction of the energy leaving patch i that reaches the front of patch j.
Both methods cast rays from origins spread over patch i's valid texels (area-stratified) and add
each ray's weight to F[i, j] for the patch j it meets, so a row sums to the weighted fraction of
rays that meet a patch front, and energy is conserved by construction.

- montecarlo (default): N cosine-weighted directions about the surface normal, stratified on a
  sqrt(N) x sqrt(N) grid, weight 1/N each. Error per entry sigma = sqrt(F (1 - F) / N).
- hemicube (Cohen & Greenberg 1985): the pixel centres of a hemicube of resolution R
  (R^2 top pixels, 4 R^2/2 side pixels, R = sqrt(N / 3)), weighted by their delta form factors
  (normalised to sum to 1), the cube turned about the normal at random per patch.

Rays are cast in blocks of patches so that memory stays bounded; the sparse matrix holds only the
pairs that some ray joined.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp

from lightbake.core.data import Atlas, FormFactors, Patches, Scene, Texels
from lightbake.rays import kernels
from lightbake.rays.sampling import tangent_frames
from lightbake.rays.tracer import Tracer, block_streams, items_per_block
from lightbake.stages.patches import hit_table, patch_of_hits

log = logging.getLogger(__name__)
STAGE = "form_factors"
BLOCK_RAYS = 1 << 19  # rays in one block of patches (one block a thread at a time)


def form_factors(patches: Patches, texels: Texels, scene: Scene, atlas: Atlas, tracer: Tracer, rays: int,
                 method: str, rng: np.random.Generator) -> FormFactors:
    if method == "hemicube":
        local_dirs, weights = hemicube_directions(max(1, int(round(np.sqrt(rays / 3.0)))))
    else:
        local_dirs, weights = None, None
    n_rays = len(weights) if weights is not None else rays
    q = len(patches)
    origin_index = OriginSampler(patches, texels, tracer.geometric_normals, tracer.offset)
    per_block = patches_per_block(q, n_rays)
    pixels = hit_table(patches, texels)
    blocks = [np.arange(s, min(q, s + per_block)) for s in range(0, q, per_block)]
    blocks = [b[origin_index.has_origins[b]] for b in blocks]
    items = [(b, stream) for b, stream in block_streams(blocks, rng) if len(b)]

    def block_rows(item):
        """The block's rows of F, summed over rays, as CSR parts: (its patches, indptr, indices,
        data) and the rays cast."""
        block, rng = item
        start, geo = origin_index.sample(block, n_rays, rng)
        if weights is None:
            dirs = np.empty_like(geo)
            kernels.cosine_rays(geo, geo, rng.random((len(geo), 2)), n_rays, dirs)
            w = np.full(len(dirs), 1.0 / n_rays)
        else:
            dirs = _rotate_hemicube(local_dirs, geo, len(block), n_rays, rng)
            w = np.tile(weights, len(block))  # origins are already in random stratum order
        tri, u_, v_, dist, front = tracer.intersect(start, dirs, stream=rng.integers(1 << 62))
        j = patch_of_hits(patches, texels, atlas, tri, u_, v_, tracer, (start, dirs, dist), pixels)
        ok = front & (j >= 0)
        indptr, indices, data = np.empty(len(block) + 1, np.int64), np.empty(len(dirs), np.int32), np.empty(len(dirs))
        nnz = kernels.accumulate_rows(len(block), n_rays, j, np.ascontiguousarray(w, np.float64), ok, q, indptr,
                                      indices, data)  # sums in float64, in ray order
        return block, indptr, indices[:nnz].copy(), data[:nnz].copy(), len(dirs)

    counts = np.zeros(q, np.int64)
    cols, vals = [], []
    cast = 0
    for block, indptr, c_, v_, n in tracer.map_blocks(block_rows, items, [len(b) * n_rays for b, _ in items]):
        counts[block] = np.diff(indptr)  # blocks hold ascending patches: the rows come in order
        cols.append(c_)
        vals.append(v_)
        cast += n
    c = np.concatenate(cols) if cols else np.zeros(0, np.int32)
    v = np.concatenate(vals) if vals else np.zeros(0)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    row_sums = np.bincount(np.repeat(np.arange(q), counts), weights=v, minlength=q)  # float64, before the cast
    m = sp.csr_matrix((v.astype(np.float32), c.astype(np.int32), indptr.astype(np.int32)), shape=(q, q))
    log.info("form factors: %d patches, %d rays, %d non-zeros", q, cast, m.nnz)
    return FormFactors(matrix=m, row_sums=row_sums, rays=cast, method=method)


def patches_per_block(q: int, n_rays: int) -> int:
    """Patches in one block of form-factor rays (raycast.items_per_block)."""
    return items_per_block(q, n_rays, BLOCK_RAYS, 64)


class OriginSampler:
    """Ray origins spread over each patch's valid texels in proportion to their area."""

    def __init__(self, patches: Patches, texels: Texels, geometric_normals: np.ndarray, offset: float):
        self.texels = texels
        self.geo = np.ascontiguousarray(geometric_normals, np.float64)
        self.offset = float(offset)
        q = len(patches)
        area = np.where(texels.valid, texels.area, 0.0)
        order = np.argsort(patches.texel_patch, kind="stable")
        self.order = order
        self.cum = np.cumsum(area[order])
        first = np.searchsorted(patches.texel_patch[order], np.arange(q), side="left")
        last = np.searchsorted(patches.texel_patch[order], np.arange(q), side="right")
        self.lo = np.where(first > 0, self.cum[np.maximum(first - 1, 0)], 0.0)
        self.lo[first == 0] = 0.0
        self.hi = np.where(last > 0, self.cum[np.maximum(last - 1, 0)], 0.0)
        self.first, self.last = first, last
        self.has_origins = (self.hi - self.lo) > 0

    def sample(self, block: np.ndarray, per: int, rng: np.random.Generator):
        """Lifted world origins (m, 3) and geometric normals (m, 3) of `per` rays from each patch
        of block (patches with origins), m = len(block) * per: texels by area, stratified over
        the patch's area with the strata in a random order (paired by index, origin strata,
        ordered by texel position, and direction strata would correlate position with direction
        and bias F), then one of the texel's live slots (kernels.patch_origins)."""
        m = len(block) * per
        origin, ng = np.empty((m, 3)), np.empty((m, 3))
        kernels.patch_origins(np.ascontiguousarray(block, np.int64), per, rng.random((len(block), per)),
                              rng.random(m), rng.random(m), self.lo, self.hi, self.first, self.last, self.cum,
                              self.order, self.texels.sample_triangle, self.texels.sample_position, self.geo,
                              self.offset, origin, ng)
        return origin, ng


def hemicube_directions(res: int):
    """Directions (3 R^2, 3) of a hemicube's pixel centres in the frame z = normal, and their delta
    form factors normalised to sum to 1 (Cohen & Greenberg 1985). R is rounded up to even.
    The exact deltas sum to 1 - O(1/R^2); normalising keeps energy conserved by construction."""
    res = max(2, res + (res % 2))  # even, so the side faces have res/2 whole rows
    c = (np.arange(res) + 0.5) / res * 2 - 1  # top face pixel centres in [-1, 1]
    x, y = np.meshgrid(c, c, indexing="ij")
    top = np.stack([x.ravel(), y.ravel(), np.ones(res * res)], 1)
    area = (2.0 / res) ** 2  # every pixel, top or side, is (2/res)^2 on the cube of half-side 1
    d_top = area / (np.pi * (x.ravel() ** 2 + y.ravel() ** 2 + 1) ** 2)
    zc = (np.arange(res // 2) + 0.5) / (res // 2)  # side faces: z in (0, 1)
    sy, sz = np.meshgrid(c, zc, indexing="ij")
    sy, sz = sy.ravel(), sz.ravel()
    d_side = area * sz / (np.pi * (sy ** 2 + sz ** 2 + 1) ** 2)
    sides = [np.stack([np.ones_like(sy), sy, sz], 1), np.stack([-np.ones_like(sy), sy, sz], 1),
             np.stack([sy, np.ones_like(sy), sz], 1), np.stack([sy, -np.ones_like(sy), sz], 1)]
    dirs = np.concatenate([top] + sides)
    w = np.concatenate([d_top] + [d_side] * 4)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True), w / w.sum()


def _rotate_hemicube(local_dirs, normals, n_patches, n_rays, rng):
    t1, t2 = tangent_frames(normals)
    ang = np.repeat(rng.random(n_patches) * 2 * np.pi, n_rays)
    c, s = np.cos(ang), np.sin(ang)
    ld = np.tile(local_dirs, (n_patches, 1))
    x = ld[:, 0] * c - ld[:, 1] * s
    y = ld[:, 0] * s + ld[:, 1] * c
    return t1 * x[:, None] + t2 * y[:, None] + normals * ld[:, 2:3]

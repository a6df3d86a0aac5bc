"""Texel-space rasterisation helpers shared by unwrap (overlap checks) and texels.

Coordinates are in texels: a uv of (u, v) in an atlas of W x H texels is (u W, v H), texel
(x, y) spans [x, x+1) x [y, y+1) and its centre is (x + 0.5, y + 0.5).
"""

from __future__ import annotations

import numpy as np

from lightbake.rays import raster_kernels


def candidates(tri_px: np.ndarray, width: int, height: int, max_pairs: int = 1 << 27):
    """Every (triangle, texel) pair whose texel lies in the triangle's bounding box.

    tri_px: (n, 3, 2) float64 texel coordinates. Returns (tri (m,) int64, x (m,) int32, y (m,) int32),
    triangles in order. Texels outside [0, W) x [0, H) are dropped."""
    lo, hi, total = _boxes(tri_px, width, height, max_pairs)
    nx = hi[:, 0] - lo[:, 0] + 1
    ny = hi[:, 1] - lo[:, 1] + 1
    counts = nx * ny
    tri = np.repeat(np.arange(len(tri_px)), counts)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(total) - np.repeat(start, counts)
    x = lo[tri, 0] + local % nx[tri]
    y = lo[tri, 1] + local // nx[tri]
    return tri, x.astype(np.int32), y.astype(np.int32)


def _boxes(tri_px, width, height, max_pairs):
    """Each triangle's texel box, lo and hi (n, 2) int64 inclusive, inside the atlas, and the
    boxes' texels in all."""
    lo = np.clip(np.floor(tri_px.min(1)).astype(np.int64), 0, [width - 1, height - 1])
    hi = np.clip(np.floor(tri_px.max(1)).astype(np.int64), 0, [width - 1, height - 1])
    total = int(((hi[:, 0] - lo[:, 0] + 1) * (hi[:, 1] - lo[:, 1] + 1)).sum())
    if total > max_pairs:
        raise MemoryError(f"{total} triangle-texel pairs exceed {max_pairs}")
    return lo, hi, total


def covering(tri_px: np.ndarray, width: int, height: int, max_pairs: int = 1 << 27):
    """The candidates (triangle, texel) that overlaps_box keeps, the same pairs in the same order,
    in one compiled pass that makes no array of the boxes' pairs (raster_kernels.covering_pairs).
    Returns (tri (m,) int64, x (m,) int32, y (m,) int32)."""
    tri_px = np.ascontiguousarray(tri_px, np.float64)
    lo, hi, total = _boxes(tri_px, width, height, max_pairs)
    tri, x, y = np.empty(total, np.int64), np.empty(total, np.int32), np.empty(total, np.int32)
    m = raster_kernels.covering_pairs(tri_px, lo, hi, tri, x, y)
    return tri[:m], x[:m], y[:m]


def barycentric(tri_px: np.ndarray, points: np.ndarray):
    """Barycentric coordinates of points (m, ..., 2) in triangles tri_px (m, 3, 2).

    Returns (m, ..., 3) float64; degenerate (zero-area in texel space) triangles give NaN.
    One compiled pass (raster_kernels.barycentric)."""
    tri_px = np.ascontiguousarray(tri_px, np.float64)
    pts = np.ascontiguousarray(np.broadcast_to(points, (len(tri_px),) + np.shape(points)[1:]), np.float64)
    flat = pts.reshape(len(tri_px), -1, 2)
    out = np.empty(flat.shape[:2] + (3,))
    raster_kernels.barycentric(tri_px, flat, out)
    return out.reshape(pts.shape[:-1] + (3,))


def overlaps_box(tri_px: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Conservative coverage: does triangle tri_px[i] (m, 3, 2) touch texel square (x[i], y[i])?

    Separating-axis test on the two box axes and the three edge normals (Akenine-Moller's
    triangle/box overlap in 2D), in one compiled pass (raster_kernels.overlaps_box). Returns (m,) bool."""
    out = np.empty(len(x), bool)
    raster_kernels.overlaps_box(np.ascontiguousarray(tri_px, np.float64), np.ascontiguousarray(x), np.ascontiguousarray(y), out)
    return out


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the cross product of 2D vectors (..., 2): twice the signed triangle area."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

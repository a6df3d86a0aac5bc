"""Texel-space rasterisation helpers shared by unwrap (overlap checks) and texels.

Coordinates are in texels: a uv of (u, v) in an atlas of W x H texels is (u W, v H), texel
(x, y) spans [x, x+1) x [y, y+1) and its centre is (x + 0.5, y + 0.5).
"""

from __future__ import annotations

import numpy as np


def candidates(tri_px: np.ndarray, width: int, height: int, max_pairs: int = 1 << 27):
    """Every (triangle, texel) pair whose texel lies in the triangle's bounding box.

    tri_px: (n, 3, 2) float64 texel coordinates. Returns (tri (m,) int64, x (m,) int32, y (m,) int32),
    triangles in order. Texels outside [0, W) x [0, H) are dropped."""
    lo = np.floor(tri_px.min(1)).astype(np.int64)
    hi = np.floor(tri_px.max(1)).astype(np.int64)
    lo = np.clip(lo, 0, [width - 1, height - 1])
    hi = np.clip(hi, 0, [width - 1, height - 1])
    nx = hi[:, 0] - lo[:, 0] + 1
    ny = hi[:, 1] - lo[:, 1] + 1
    counts = nx * ny
    total = int(counts.sum())
    if total > max_pairs:
        raise MemoryError(f"{total} triangle-texel pairs exceed {max_pairs}")
    tri = np.repeat(np.arange(len(tri_px)), counts)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(total) - np.repeat(start, counts)
    x = lo[tri, 0] + local % nx[tri]
    y = lo[tri, 1] + local // nx[tri]
    return tri, x.astype(np.int32), y.astype(np.int32)


def barycentric(tri_px: np.ndarray, points: np.ndarray):
    """Barycentric coordinates of points (m, ..., 2) in triangles tri_px (m, 3, 2).

    Returns (m, ..., 3) float64; degenerate (zero-area in texel space) triangles give NaN."""
    a, b, c = tri_px[:, 0], tri_px[:, 1], tri_px[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    extra = points.ndim - 2
    shape = (-1,) + (1,) * extra
    d = points - a.reshape((-1,) + (1,) * extra + (2,))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(det != 0, 1.0 / det, np.nan).reshape(shape)
        l1 = (d[..., 0] * e2[:, 1].reshape(shape) - d[..., 1] * e2[:, 0].reshape(shape)) * inv
        l2 = (e1[:, 0].reshape(shape) * d[..., 1] - e1[:, 1].reshape(shape) * d[..., 0]) * inv
    return np.stack([1.0 - l1 - l2, l1, l2], axis=-1)


def overlaps_box(tri_px: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Conservative coverage: does triangle tri_px[i] (m, 3, 2) touch texel square (x[i], y[i])?

    Separating-axis test on the two box axes and the three edge normals (Akenine-Moller's
    triangle/box overlap in 2D). Returns (m,) bool."""
    box_lo = np.stack([x, y], 1).astype(np.float64)
    box_hi = box_lo + 1.0
    hit = (tri_px.max(1) >= box_lo).all(1) & (tri_px.min(1) <= box_hi).all(1)
    corners = np.stack([box_lo, np.stack([box_hi[:, 0], box_lo[:, 1]], 1), box_hi,
                        np.stack([box_lo[:, 0], box_hi[:, 1]], 1)], 1)  # (m, 4, 2)
    for k in range(3):
        a, b = tri_px[:, k], tri_px[:, (k + 1) % 3]
        c = tri_px[:, (k + 2) % 3]
        n = np.stack([b[:, 1] - a[:, 1], a[:, 0] - b[:, 0]], 1)
        side = np.einsum("ij,ij->i", c - a, n)
        proj = np.einsum("ikj,ij->ik", corners - a[:, None], n)
        # The box is separated when all its corners lie strictly on the far side of the edge.
        sep = np.where(side >= 0, (proj < 0).all(1), (proj > 0).all(1))
        sep &= side != 0  # a degenerate triangle has no separating edge normal of its own
        hit &= ~sep
    return hit


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the cross product of 2D vectors (..., 2): twice the signed triangle area."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

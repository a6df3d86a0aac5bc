"""Directions and points for the ray stages: tangent frames, cosine-weighted directions,
stratified jitter."""

from __future__ import annotations

import numpy as np


def tangent_frames(n: np.ndarray):
    """Two unit tangents (m, 3) each, orthogonal to unit normals n (m, 3) (Duff et al. 2017)."""
    s = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + s * n[:, 0] ** 2 * a, s * b, -s * n[:, 0]], 1)
    t2 = np.stack([b, s + n[:, 1] ** 2 * a, -n[:, 1]], 1)
    return t1, t2


def cosine_directions(normals: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Cosine-weighted directions about unit normals (m, 3) from uniform numbers in [0, 1)
    (Malley's method: uniform on the disk, projected up)."""
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    x, y = r * np.cos(phi), r * np.sin(phi)
    z = np.sqrt(np.maximum(0.0, 1.0 - u1))
    t1, t2 = tangent_frames(normals)
    return t1 * x[:, None] + t2 * y[:, None] + normals * z[:, None]


def stratified(count: int, per: int, rng: np.random.Generator):
    """(count * per, 2) jittered points in [0,1)^2: `per` strata per group (a sqrt(per) grid when
    per is a square, else 1D strata in u1 with random u2), a fresh jitter for every group."""
    side = int(round(np.sqrt(per)))
    if side * side == per:
        k = np.arange(per)
        gx, gy = k % side, k // side
        j = rng.random((count, per, 2))
        u1 = (gx[None, :] + j[..., 0]) / side
        u2 = (gy[None, :] + j[..., 1]) / side
    else:
        j = rng.random((count, per, 2))
        u1 = (np.arange(per)[None, :] + j[..., 0]) / per
        u2 = j[..., 1]
    return np.stack([u1.reshape(-1), u2.reshape(-1)], 1)

"""Transforms of the glTF node graph, named by direction (parent_from_node)."""

from __future__ import annotations

import numpy as np


def rotation_from_quaternion(q) -> np.ndarray:
    """(3, 3) float64 rotation of a quaternion (x, y, z, w), normalised first (glTF's order)."""
    x, y, z, w = q
    n = np.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def parent_from_node(node) -> np.ndarray:
    """(4, 4) float64: a glTF node's local transform (its matrix, else T * R * S), which maps the
    node's frame to its parent's. node: anything with glTF's matrix, translation, rotation and
    scale (a pygltflib.Node). ValueError for a matrix that is not 16 numbers."""
    if node.matrix is not None:
        m = np.asarray(node.matrix, np.float64)
        if m.shape != (16,):
            raise ValueError("matrix must have 16 numbers")
        return m.reshape(4, 4).T  # glTF stores column-major
    t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], np.float64)
    s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], np.float64)
    r = rotation_from_quaternion(node.rotation if node.rotation is not None else [0, 0, 0, 1])
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m

"""Matching Blender's loops to the vertices a bake wrote (issue 27): each loop of a Blender mesh
became one vertex of the exported glTF, and lightbake keeps every vertex's position, normal and
TEXCOORD_0 while it splits primitives per atlas and adds back faces.

A vertex alone is not enough: where a lightmap chart boundary runs through a vertex the exporter
wrote once (same position, normal and UV0 on both sides), lightbake splits it into one vertex per
chart, alike in all three. So triangles are matched first: each of Blender's loop triangles (the
exporter writes those) to the output triangle of the same three positions whose corners' normals
and UV0 fit, corner by corner; a loop takes the vertex its triangle's match gives it. Loops no
triangle placed (a triangulation that differs) fall back to the vertex of the same position
(exact float32, or within a millionth of the mesh's size) whose normal and UV0 are nearest.
Pure numpy: no bpy."""

from __future__ import annotations

import numpy as np

# A loop whose nearest candidate differs by more than this (squared normal difference plus
# squared UV0 difference) is left unmatched: the exporter writes unit normals in float32 and the
# same UVs, so a true match differs by ~1e-12; a flat cube's corner has three candidates whose
# normals differ by 2 (orthogonal unit vectors), far above it.
MATCH_TOLERANCE = 1e-6


def gltf_from_blender(co: np.ndarray) -> np.ndarray:
    """(n, 3) Blender (Z up) to glTF (+Y up) as Blender's exporter converts: (x, z, -y)."""
    co = np.asarray(co, np.float32)
    return np.stack([co[:, 0], co[:, 2], -co[:, 1]], axis=1) + np.float32(0.0)  # -0.0 becomes 0.0


def _keys(positions: np.ndarray, quantum: float | None) -> list:
    p = np.asarray(positions, np.float32) + np.float32(0.0)
    if quantum is None:
        return [r.tobytes() for r in p]
    return [r.tobytes() for r in np.round(p.astype(np.float64) / quantum).astype(np.int64)]


def match_loops(loop_position, loop_normal, loop_uv0, positions, normals, uv0):
    """Index of the output vertex each loop became, -1 where none fits.

    loop_position, loop_normal: (l, 3) float32 in glTF's axes; loop_uv0: (l, 2) in glTF's uv
    convention, or None (the mesh has no UV map: match on position and normal). positions,
    normals: (n, 3) float32 of the candidate output vertices; uv0: (n, 2) or None. Returns
    (l,) int64."""
    loop_position = np.asarray(loop_position, np.float32)
    size = float(np.abs(positions).max()) if len(positions) else 1.0
    result = np.full(len(loop_position), -1, np.int64)
    if len(positions) == 0 or len(loop_position) == 0:
        return result
    for quantum in (None, max(size, 1e-9) * 1e-6):
        todo = np.flatnonzero(result < 0)
        if len(todo) == 0:
            break
        table: dict = {}
        for i, k in enumerate(_keys(positions, quantum)):
            table.setdefault(k, []).append(i)
        loop_keys = _keys(loop_position[todo], quantum)
        for j, k in zip(todo, loop_keys):
            cands = table.get(k)
            if cands:
                result[j] = _fits(normals, uv0, loop_normal, loop_uv0, cands, j)
    return result


def _fits(normals, uv0, loop_normal, loop_uv0, candidates, j):
    """Of the candidate output vertices, the one whose normal and UV0 are nearest loop j's, or -1."""
    c = np.asarray(candidates)
    score = np.zeros(len(c))
    if normals is not None and loop_normal is not None:
        score += ((normals[c] - loop_normal[j]) ** 2).sum(axis=1)
    if uv0 is not None and loop_uv0 is not None:
        score += ((uv0[c] - loop_uv0[j]) ** 2).sum(axis=1)
    best = int(np.argmin(score))
    return int(c[best]) if score[best] <= MATCH_TOLERANCE else -1


def match_corners(loop_position, loop_normal, loop_uv0, loop_triangles, positions, normals, uv0, triangles):
    """Index of the output vertex each loop became, -1 where none fits: triangles first, then
    vertices (module docstring). loop_triangles: (t, 3) loop indices (Blender's loop_triangles);
    triangles: (m, 3) indices into positions (the output's front-side triangles); the rest as
    match_loops. Returns (l,) int64."""
    loop_position = np.asarray(loop_position, np.float32)
    result = np.full(len(loop_position), -1, np.int64)
    if len(positions) == 0 or len(loop_position) == 0:
        return result
    out_keys = _keys(positions, None)
    table: dict = {}
    for t, tri in enumerate(np.asarray(triangles, np.int64)):
        table.setdefault(tuple(sorted(out_keys[v] for v in tri)), []).append(t)
    loop_keys = _keys(loop_position, None)
    triangles = np.asarray(triangles, np.int64)
    for tri in np.asarray(loop_triangles, np.int64):
        for t in table.get(tuple(sorted(loop_keys[j] for j in tri)), ()):
            verts = triangles[t]
            chosen = [_fits(normals, uv0, loop_normal, loop_uv0, [v for v in verts if out_keys[v] == loop_keys[j]], j)
                      for j in tri]
            if min(chosen) >= 0:
                for j, v in zip(tri, chosen):
                    if result[j] < 0:
                        result[j] = v
                break
    left = np.flatnonzero(result < 0)
    if len(left):
        result[left] = match_loops(loop_position[left], None if loop_normal is None else loop_normal[left],
                                   None if loop_uv0 is None else loop_uv0[left], positions, normals, uv0)
    return result

"""Stage sides: a back face, with lightmap space of its own, for double-sided surfaces whose back
can be seen.

glTF's doubleSided material is lit on both faces. A lightmap texel holds one value, so a sheet
lit from above and dark below needs two texels at each point: one per side. For each lightmapped
primitive with a doubleSided material, rays leave the back of some of its triangles (up to
PROBE_TRIANGLES, PROBE_RAYS each, cosine-distributed about the back normal); if any escapes the
scene or meets a front face, the back can be seen and the primitive gets a back copy: its
triangles with the winding turned and the normals negated, appended after every front triangle
as an instance of its own (`Instances.back_of` names its front), unwrapped, lit and exported as a
second primitive. A closed mesh (Blender exports every material doubleSided) shows no back: each
edge of it joins two of its faces (`closed`), and it is left single without a probe (probes from
inside a box on a floor may meet the floor, in the plane of the box's bottom).

The ray scene stays the front triangles only (the copies lie in the same plane): a ray that meets
the back of a triangle that has a copy is reported as meeting the copy's front
(`Tracer.set_twins`). Single-sided faces are lit on their front and block light from both sides.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lightbake.core.data import Scene
from lightbake.rays.sampling import cosine_directions
from lightbake.rays.tracer import Tracer

STAGE = "sides"
PROBE_TRIANGLES = 64
PROBE_RAYS = 8


def closed(scene: Scene) -> np.ndarray:
    """(p,) bool: the instance is a closed surface: each of its edges (by world position: vertices
    split by normals or uvs still meet) is shared by exactly two of its triangles, running opposite
    ways. Its back faces look into it alone, whatever touches it from outside (a box resting on a
    floor: its bottom lies in the floor's plane, where a probe from inside may meet the floor)."""
    inst = scene.instances
    out = np.zeros(len(inst), bool)
    step = 1e-7 * scene.diagonal
    lo = scene.bounds[0]
    for i in range(len(inst)):
        s, c = int(inst.first_triangle[i]), int(inst.triangle_count[i])
        if c < 4:
            continue
        p = scene.positions[s:s + c][scene.areas[s:s + c] > 0]
        key = np.round((p.reshape(-1, 3) - lo) / step).astype(np.int64)
        _, vid = np.unique(key, axis=0, return_inverse=True)
        v = vid.reshape(-1, 3)
        a = np.concatenate([v[:, 0], v[:, 1], v[:, 2]])
        b = np.concatenate([v[:, 1], v[:, 2], v[:, 0]])
        forward = np.unique(np.stack([a, b], 1), axis=0, return_counts=True)
        backward = np.unique(np.stack([b, a], 1), axis=0)
        out[i] = (len(forward[0]) == len(a) and len(backward) == len(forward[0])
                  and bool((np.sort(forward[0].view([("", np.int64)] * 2).ravel())
                            == np.sort(backward.view([("", np.int64)] * 2).ravel())).all()))
    return out


def back_visible(scene: Scene, tracer: Tracer, rng: np.random.Generator) -> np.ndarray:
    """(p,) bool: the instance is lightmapped, double-sided, not closed, and rays from its back see
    a front face or the sky. One cast for every probe of every instance."""
    inst = scene.instances
    lit = np.ones(len(inst), bool) if inst.lightmapped is None else inst.lightmapped
    lit = lit & ~closed(scene)
    tri = np.flatnonzero(lit[scene.instance] & scene.materials.double_sided[scene.material] & (scene.areas > 0))
    if len(tri) == 0:
        return np.zeros(len(inst), bool)
    # Up to PROBE_TRIANGLES random triangles of each instance: sort by (instance, random key).
    owner = scene.instance[tri]
    order = np.lexsort((rng.random(len(tri)), owner))
    tri, owner = tri[order], owner[order]
    first = np.searchsorted(owner, owner)  # where each instance's run starts
    keep = np.arange(len(tri)) - first < PROBE_TRIANGLES
    tri, owner = tri[keep], owner[keep]
    n = -scene.geometric_normals[tri].astype(np.float64)
    t = np.repeat(np.arange(len(tri)), PROBE_RAYS)
    u = rng.random((len(t), 2))
    d = cosine_directions(n[t], u[:, 0], u[:, 1])
    hit, _, _, _, front = tracer.intersect(tracer.lift(scene.positions[tri].mean(1)[t], n[t]), d)
    seen = (hit < 0) | front
    return np.bincount(owner[t], weights=seen.astype(np.float64), minlength=len(inst)) > 0


def add_back_faces(scene: Scene, which: np.ndarray) -> tuple[Scene, np.ndarray]:
    """The scene with back copies of the instances in `which` appended, and twin: (n_front,)
    int32, the copy of each front triangle (-1: none)."""
    inst = scene.instances
    n0 = scene.triangle_count
    twin = np.full(n0, -1, np.int32)
    rows, new = [], {k: [] for k in ("names", "node", "mesh", "primitive", "first", "count", "vcount", "world", "back")}
    first = n0
    for i in np.flatnonzero(which):
        s, c = int(inst.first_triangle[i]), int(inst.triangle_count[i])
        r = np.arange(s, s + c)
        rows.append(r)
        twin[r] = np.arange(first, first + c)
        for k, v in (("names", f"{inst.names[i]} (back)"), ("node", inst.node[i]), ("mesh", inst.mesh[i]),
                     ("primitive", inst.primitive[i]), ("first", first), ("count", c),
                     ("vcount", inst.vertex_count[i]), ("world", inst.world_from_object[i]), ("back", i)):
            new[k].append(v)
        first += c
    if not rows:
        return scene, twin
    r = np.concatenate(rows)
    flip = [0, 2, 1]
    back_of = np.concatenate([inst.back_of if inst.back_of is not None else np.full(len(inst), -1, np.int32),
                              np.asarray(new["back"], np.int32)])
    instances = dataclasses.replace(
        inst, names=list(inst.names) + new["names"],
        node=np.concatenate([inst.node, np.asarray(new["node"], np.int32)]),
        mesh=np.concatenate([inst.mesh, np.asarray(new["mesh"], np.int32)]),
        primitive=np.concatenate([inst.primitive, np.asarray(new["primitive"], np.int32)]),
        first_triangle=np.concatenate([inst.first_triangle, np.asarray(new["first"], np.int32)]),
        triangle_count=np.concatenate([inst.triangle_count, np.asarray(new["count"], np.int32)]),
        vertex_count=np.concatenate([inst.vertex_count, np.asarray(new["vcount"], np.int32)]),
        world_from_object=np.concatenate([inst.world_from_object, np.asarray(new["world"]).reshape(-1, 4, 4)]),
        lightmapped=np.concatenate([inst.lightmapped if inst.lightmapped is not None else np.ones(len(inst), bool),
                                    np.ones(len(new["node"]), bool)]),
        back_of=back_of)
    nan_uv1 = np.full((len(r), 3, 2), np.nan, np.float32)  # a back face needs lightmap space of its own
    uv1 = scene.uv1.copy()
    uv1[r] = np.nan  # and so does its front: a reused TEXCOORD_1 cannot hold both sides
    out = dataclasses.replace(
        scene,
        positions=np.concatenate([scene.positions, scene.positions[r][:, flip]]),
        normals=np.concatenate([scene.normals, -scene.normals[r][:, flip]]),
        geometric_normals=np.concatenate([scene.geometric_normals, -scene.geometric_normals[r]]),
        areas=np.concatenate([scene.areas, scene.areas[r]]),
        material=np.concatenate([scene.material, scene.material[r]]),
        instance=np.concatenate([scene.instance, len(inst) + np.repeat(np.arange(len(new["node"])), new["count"])]).astype(np.int32),
        corner_vertex=np.concatenate([scene.corner_vertex, scene.corner_vertex[r][:, flip]]),
        uv1=np.concatenate([uv1, nan_uv1]),
        uv0=np.concatenate([scene.uv0, scene.uv0[r][:, flip]]),
        color0=None if scene.color0 is None else np.concatenate([scene.color0, scene.color0[r][:, flip]]),
        instances=instances, front_triangles=n0,
        twin=np.concatenate([twin, r.astype(np.int32)]))
    return out, twin

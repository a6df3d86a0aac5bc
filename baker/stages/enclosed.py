"""Punctual lights shut in by a mesh, found before any light is cast: a light exported with its
fixture (a spot inside its closed lamp-shade model, a bulb inside a glass mesh that is opaque to
the bake) lights nothing but that mesh, and the bake would otherwise say nothing of it.

From each point and spot light, rays go out over its cone (a point light's sphere) in a
Fibonacci spiral. The light is shut in when nearly every ray is stopped (ENCLOSED), most of them
on the back of the surfaces they meet (BACK: the light is inside a closed mesh), and either those
surfaces are single-sided (the light reaches no lit side at all) or they belong to a fixture: they
are close (within NEAR of the scene's size), or the mesh that stops most of them is small beside
the scene (its bounding box's diagonal under FIXTURE of the scene's), so that there is a scene
beyond it to light; not a building whose double-sided walls the light lights from inside. A room
round a light stops every ray too, but on the front of its walls.

The rays start START of the scene's size out along their directions, not at the light itself: a
light placed exactly on a vertex or face of its fixture (a spot on the tip of its closed lamp
cone) would otherwise meet the faces through that point at distance 0, on whichever side the
rounding gives, and the rays would seem to stop on the outside. So short a start leaves a light
that is near a surface (a ceiling spot 1 cm under its ceiling) as it was.
"""

from __future__ import annotations

import re

import numpy as np

from lightbake.core.data import DIRECTIONAL, SPOT, Scene

STAGE = "rays"
RAYS = 512  # rays per light within its cone
MAX_SPHERE = 1 << 15  # directions over the sphere at most (a narrow spot keeps fewer than RAYS)
ENCLOSED = 0.99  # fraction of the rays stopped
BACK = 0.5  # fraction of the stopped rays that meet a back face
NEAR = 0.05  # of the scene's bounding-box diagonal
FIXTURE = 0.25  # of the diagonal: a mesh smaller than this round a light is its fixture
START = 1e-4  # of the diagonal: where the rays begin along their directions (0.5 mm in a 5 m room)
STREAM = 0xE7C105ED  # the tracer's see-through choices for these rays, apart from every stage's


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit directions spread evenly over the sphere."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = k * np.pi * (3 - np.sqrt(5))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def cone_directions(lights, i: int, rays: int, at_most: int) -> np.ndarray:
    """(n, 3) unit directions over light i's cone (a point light's sphere): `rays` of a Fibonacci
    spiral for the sphere, a spot's the spiral's directions within its outer cone from a spiral
    of rays / the cone's share of the sphere (at most at_most directions; a narrow cone keeps
    fewer than rays, maybe none)."""
    if lights.kind[i] != SPOT:
        return fibonacci_sphere(rays)
    share = (1 - np.cos(min(float(lights.outer_cone[i]), np.pi))) / 2
    d = fibonacci_sphere(int(min(at_most, np.ceil(rays / max(share, 1e-9)))))
    return d[d @ lights.direction[i] >= np.cos(lights.outer_cone[i])]


def _extent(scene: Scene, node: int) -> float:
    """The diagonal (metres) of the bounding box of the triangles of a node's primitives."""
    corners = scene.positions[scene.instances.node[scene.instance] == node].reshape(-1, 3)
    return float(np.linalg.norm(corners.max(0) - corners.min(0)))


def enclosed_lights(scene: Scene, tracer) -> list:
    """A warning (str) per point or spot light that a mesh shuts in."""
    lights = scene.lights
    if len(lights) == 0 or scene.triangle_count == 0:
        return []
    lo, hi = scene.positions.reshape(-1, 3).min(0), scene.positions.reshape(-1, 3).max(0)
    diagonal = float(np.linalg.norm(hi - lo)) or 1.0
    node = scene.instances.node  # a mesh's primitives are one fixture: count hits by node
    label = {int(n): re.sub(r" primitive \d+", "", scene.instances.names[k]) for k, n in reversed(list(enumerate(node)))}
    out = []
    for i in range(len(lights)):
        if lights.kind[i] == DIRECTIONAL or not np.any(lights.intensity[i] > 0):
            continue
        d = cone_directions(lights, i, RAYS, MAX_SPHERE)
        if len(d) == 0:
            continue
        start = START * diagonal
        o = lights.position[i] + start * d
        tri, _, _, t, front = tracer.intersect(o, d, stream=STREAM + i)
        t = t + start
        hit = tri >= 0
        if hit.mean() < ENCLOSED:
            continue
        back = ~front[hit]
        if back.mean() < BACK:
            continue
        single = float((~scene.materials.double_sided[scene.material[tri[hit][back]]]).mean())
        near = float(np.percentile(t[hit], 95))
        by = node[scene.instance[tri[hit]]]
        top = int(np.bincount(by).argmax())
        if single < 0.5 and near >= NEAR * diagonal and _extent(scene, top) >= FIXTURE * diagonal:
            continue
        out.append(f"light '{lights.names[i]}' is shut in by {label[top]}: {100 * hit.mean():.0f}% of its rays stop, "
                   f"{100 * back.mean():.0f}% on the inside of a closed mesh ({100 * (by == top).mean():.0f}% on that one) "
                   f"within {near:.3g} m; it lights nothing beyond it. Leave the mesh out of the export, move the light "
                   "out of it, or make it see-through (alphaMode MASK or BLEND)")
    return out

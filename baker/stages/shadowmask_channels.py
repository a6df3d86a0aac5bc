"""Shadowmask channel assignment (issue 29): which of a shadowmask texture's four channels (RGBA)
each shadowmask light's visibility goes into, so that no two lights whose light can reach the
same point share one. A pure function of the lights, their reaches and the scene's bounds; the
reaches take RAYS rays a light (farthest_lit_distance).

Reach. A light's reach is a ball round it (a spot's: the part of the ball within its outer
cone) holding every surface point it lights:
- a directional light reaches everything;
- a point or spot light reaches as far as the farthest surface its light meets first: rays from
  the light over its cone (RAYS, a Fibonacci spiral, as stages.enclosed casts them) stop on the
  walls round it, so a lamp in a closed room reaches that room and no further, a lamp shut in by
  its fixture reaches the fixture, and light that escapes the scene lands nowhere (farthest_lit_distance);
- the glTF `range` caps it (KHR_lights_punctual: no light beyond it);
- a zero-intensity light reaches nothing;
- every reach is clipped to the scene's bounds: a light whose reach misses the scene's box (grown
  by a millionth of its diagonal) overlaps nothing.
The reach is conservative, never where a light's light is merely dim: sharing a channel is safe
only where the other light adds nothing at all, and a light's brightest point says nothing of
that (a bulb 1 cm under its ceiling, or in its lamp shade, is brightest there, yet lights the
whole room). Lights in one open space all overlap: give them a range (glTF's `range`, or the
lighting setting `range`, Blender's lightbake_range) to let far ones share.

Overlap. Two lights overlap where their reaches may share a point inside the bounds; the test is
conservative (it may say two lights overlap that do not, never the reverse): a ball against a
ball exactly; a sector against a ball by the distance from the ball's centre to the sector; a
sector against a sector by each sector against the other's bounding ball (both must pass);
directional lights overlap every light that reaches into the bounds.

Colouring. Greedy (Welsh and Powell): lights in order of overlap degree (most first), then
intensity (brightest channel, largest first), then index; each takes the lowest channel none of
its already coloured neighbours has. A light none of the CHANNELS is free for gets channel -1:
it falls back to `baked` (direct light in the lightmap), with a warning naming it. The order is
a pure function of the input, so the result is deterministic.

Sharing. Lights whose reaches do not overlap may share a channel (Unity's Shadowmask does the
same). A point's value in a shared channel is the visibility of the light that lights it most,
unshadowed (`owners`: intensity's luminance x distance falloff x range window x spot cone x the
cosine at a surface): inside one light's reach that light, since no other light of the channel
reaches there; outside every reach none of them lights the point (it is beyond the farthest
surface each meets, or its range), so the engine adds nothing whichever the channel holds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import DIRECTIONAL, SPOT, Lights

log = logging.getLogger(__name__)
STAGE = "shadowmask"

CHANNELS = 4  # RGBA of one 8-bit texture
BOUNDS_SLACK = 1e-6  # of the diagonal: the box a reach must touch
RAYS = 4096  # rays a light over its cone for farthest_lit_distance
MAX_SPHERE = 1 << 18  # a narrow spot's spiral over the sphere at most (enclosed.cone_directions)
STREAM = 0x5AD0C4A7  # the tracer's see-through choices for those rays, apart from every stage's


@dataclass(frozen=True)
class ShadowmaskChannels:
    """k lights' channels.

    channel: (k,) int8, 0-3 (R, G, B, A) or -1 (none free: the light falls back to baked);
    reach: (k,) float64 metres, the reach radius r (inf: unbounded, every directional light);
    in_bounds: (k,) bool, the reach touches the scene's bounds; overlaps: (k, k) bool, symmetric,
    False on the diagonal; degree: (k,) int32 the overlap count; order: (k,) int32 the order the
    lights were coloured in.
    """

    channel: np.ndarray
    reach: np.ndarray
    in_bounds: np.ndarray
    overlaps: np.ndarray
    degree: np.ndarray
    order: np.ndarray

    @property
    def fell_back(self) -> np.ndarray:
        return self.channel < 0


def reach_radius(lights: Lights, farthest: np.ndarray | None) -> np.ndarray:
    """(k,) float64 metres: min(range, farthest) for point and spot lights, inf for directional
    ones, 0 for a light of zero intensity. farthest: (k,) metres (farthest_lit_distance) or None
    (the range alone, unbounded without one)."""
    k = len(lights)
    r = np.asarray(lights.range, np.float64).copy()
    r[~(r > 0)] = np.inf  # a range of 0 or none is no range (read_lights keeps inf for none)
    if farthest is not None:
        r = np.minimum(r, np.maximum(np.asarray(farthest, np.float64), 0.0))
    r[np.asarray(lights.kind) == DIRECTIONAL] = np.inf
    dark = np.asarray(lights.intensity, np.float64).reshape(k, -1).max(1) <= 0
    r[dark] = 0.0
    return r


def _box_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(k,) distance from each point (k, 3) to the box [lo, hi] (0 inside)."""
    return np.linalg.norm(np.maximum(lo - points, 0) + np.maximum(points - hi, 0), axis=-1)


def _sector_distance(q: np.ndarray, apex: np.ndarray, axis: np.ndarray, angle: float, radius: float) -> float:
    """Distance from point q (3,) to the spherical sector {x: |x - apex| <= radius, angle(x - apex,
    axis) <= angle} (0 inside). In the plane of q and the axis: the sector is the disc sector
    between the axis and the ray at `angle`; outside it the nearest point is on the arc (q within
    the angle) or on the segment from the apex to the rim (q beyond it)."""
    v = q - apex
    a = float(v @ axis)
    b = float(np.linalg.norm(v - a * axis))
    length = float(np.hypot(a, b))
    phi = float(np.arctan2(b, a))
    if phi <= angle:
        return max(length - radius, 0.0)
    edge = np.array([np.cos(angle), np.sin(angle)])  # the cone's edge, unit, from the apex
    t = min(max(float(np.array([a, b]) @ edge), 0.0), radius)  # the nearest point along it, clamped to the rim
    return float(np.linalg.norm(np.array([a, b]) - t * edge))


def _bounding_ball(apex: np.ndarray, axis: np.ndarray, angle: float, radius: float) -> tuple:
    """(centre (3,), radius) of a ball holding the spherical sector: its smallest for a cone of
    half-angle up to 90 degrees (<= 45: apex and rim on the ball, centre radius / (2 cos) along
    the axis; 45 to 90: the rim circle's ball), the whole ball of the sphere beyond."""
    if angle <= np.pi / 4:
        t = radius / (2 * np.cos(angle))
        return apex + t * axis, t
    if angle < np.pi / 2:
        return apex + radius * np.cos(angle) * axis, radius * np.sin(angle)
    return apex, radius


def overlap_graph(lights: Lights, reach: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """(overlaps (k, k) bool, in_bounds (k,) bool) of lights with reach radii (k,); see the
    module docstring."""
    k = len(lights)
    kind = np.asarray(lights.kind)
    pos = np.asarray(lights.position, np.float64).reshape(k, 3)
    axis = np.asarray(lights.direction, np.float64).reshape(k, 3)
    outer = np.asarray(lights.outer_cone, np.float64)
    slack = BOUNDS_SLACK * max(float(np.linalg.norm(hi - lo)), 1e-300)
    lo, hi = lo - slack, hi + slack
    spot = (kind == SPOT) & (outer < np.pi)
    balls = []
    for i in range(k):
        balls.append(_bounding_ball(pos[i], axis[i], outer[i], reach[i]) if spot[i] and np.isfinite(reach[i])
                     else (pos[i], reach[i]))
    centre = np.array([b[0] for b in balls]).reshape(k, 3)
    radius = np.array([b[1] for b in balls], np.float64)
    in_bounds = (kind == DIRECTIONAL) | ((reach > 0) & (_box_distance(centre, lo, hi) <= radius))

    def reaches(i: int, j: int) -> bool:
        """Sector or ball i touches the bounding ball of j (conservative; exact for two balls)."""
        if spot[i]:
            if not np.isfinite(radius[j]):
                return True
            # an unbounded spot is still a cone: _sector_distance takes an infinite radius

            return _sector_distance(centre[j], pos[i], axis[i], outer[i], reach[i]) <= radius[j]
        if not (np.isfinite(radius[j]) and np.isfinite(reach[i])):
            return True
        return float(np.linalg.norm(pos[i] - centre[j])) <= reach[i] + radius[j]

    overlaps = np.zeros((k, k), bool)
    for i in range(k):
        for j in range(i + 1, k):
            if not (in_bounds[i] and in_bounds[j]):
                continue
            if kind[i] == DIRECTIONAL or kind[j] == DIRECTIONAL:
                overlaps[i, j] = True
            else:
                overlaps[i, j] = reaches(i, j) and reaches(j, i)
    overlaps |= overlaps.T
    return overlaps, in_bounds


def assign_channels(lights: Lights, bounds: tuple, farthest: np.ndarray | None = None) -> tuple:
    """(ShadowmaskChannels, warnings) for the k shadowmask lights (a Lights of those alone), in
    a scene of bounds (lo (3,), hi (3,)) metres. farthest: (k,) metres, farthest_lit_distance's
    (None: each light's range, or unbounded); see the module docstring.
    warnings: one string per light left without a channel, naming it and what it overlaps."""
    k = len(lights)
    lo, hi = (np.asarray(b, np.float64).reshape(3) for b in bounds)
    reach = reach_radius(lights, farthest)
    overlaps, in_bounds = overlap_graph(lights, reach, lo, hi)
    degree = overlaps.sum(1).astype(np.int32)
    brightness = np.asarray(lights.intensity, np.float64).reshape(k, -1).max(1) if k else np.zeros(0)
    order = np.lexsort((np.arange(k), -brightness, -degree)).astype(np.int32)  # last key first
    channel = np.full(k, -1, np.int8)
    warnings = []
    for i in order:
        taken = set(channel[overlaps[i] & (channel >= 0)].tolist())
        free = [c for c in range(CHANNELS) if c not in taken]
        if free:
            channel[i] = free[0]
            continue
        others = ", ".join(repr(lights.names[j]) for j in np.flatnonzero(overlaps[i] & (channel >= 0)))
        warnings.append(f"{STAGE}: light {lights.names[i]!r} falls back to baked (its direct light in the lightmap): "
                        f"the shadowmask lights whose reach overlaps its own ({others}) hold all {CHANNELS} channels "
                        "(a light's reach is as far as its light meets a surface: give far lights a range, glTF's "
                        "`range` or the setting lightbake_range, to let them share)")
        log.warning(warnings[-1])
    return ShadowmaskChannels(channel=channel, reach=reach, in_bounds=in_bounds, overlaps=overlaps, degree=degree,
                              order=order), warnings


def farthest_lit_distance(lights: Lights, tracer, diagonal: float) -> np.ndarray:
    """(k,) metres: for each point and spot light, the farthest first hit of RAYS rays from it
    over its cone (stages.enclosed's Fibonacci spiral, starting enclosed.START of the diagonal
    out: a light on its fixture's vertex meets the fixture, not the faces through that point),
    the hit's side either way (a back face stops the light too); 0 where no ray meets anything
    (its light leaves the scene), inf for directional lights (no position)."""
    from lightbake.stages.enclosed import START, cone_directions
    out = np.zeros(len(lights))
    start = START * (float(diagonal) or 1.0)
    for i in range(len(lights)):
        if lights.kind[i] == DIRECTIONAL:
            out[i] = np.inf
            continue
        d = cone_directions(lights, i, RAYS, MAX_SPHERE)
        if len(d) == 0:
            continue
        tri, _, _, t, _ = tracer.intersect(np.asarray(lights.position[i], np.float64) + start * d, d,
                                           stream=STREAM + i)
        hit = tri >= 0
        out[i] = float(t[hit].max()) + start if hit.any() else 0.0
    return out


def unshadowed_light(lights: Lights, k: int, p: np.ndarray, ng: np.ndarray | None = None) -> np.ndarray:
    """(m,) float64 the luminance of light k's illuminance at points p (m, 3) without shadows: its
    intensity's luminance, the inverse square of the distance (directional: 1), the range window
    and the spot cone as stages.direct.punctual_light weighs them, times the cosine to the light
    at surfaces of geometric normals ng (m, 3; 0 facing away), none for points in space (None)."""
    from lightbake.stages.direct import toward_light
    p = np.asarray(p, np.float64).reshape(-1, 3)
    L, _, falloff = toward_light(lights, k, p)
    light = float(np.asarray(lights.intensity[k], np.float64) @ LUMINANCE) * falloff
    if ng is not None:
        light = light * np.maximum(np.einsum("ij,ij->i", np.asarray(ng, np.float64), L), 0.0)
    return light


def owners(light: np.ndarray) -> np.ndarray:
    """(m,) int64 for light (n, m), n lights' unshadowed light at m points (unshadowed_light, or
    its mean over a texel's samples): the row of the light that lights each point most (the first
    of equals: a point none lights gets the first light)."""
    return np.argmax(np.asarray(light, np.float64), axis=0)


def owned(values: list, light: list) -> np.ndarray:
    """(m,) what a shared channel holds at m points: of n lights' values (n arrays (m,), e.g.
    their visibilities), each point's owner's (owners of the lights' unshadowed light, n arrays (m,))."""
    return np.stack(values)[owners(np.stack(light)), np.arange(len(values[0]))]

"""Shadowmask channel assignment (issue 29): which of a shadowmask texture's four channels (RGBA)
each shadowmask light's visibility goes into, so that no two lights whose light can reach the
same point share one. A pure function of the lights and the scene's bounds; no rays.

Reach. A light's reach is the region beyond which its light is negligible:
- a directional light reaches everything;
- a point light reaches a ball round it of radius r, a spot light the part of that ball within
  its outer cone (a spherical sector: |x - p| <= r and the angle between x - p and the spot's
  direction <= outerConeAngle);
- r is the light's glTF `range` where it has one (KHR_lights_punctual: no light beyond it), and
  never more than where its light falls under 1/256 of its peak (one step of an 8-bit channel):
  a point or spot light of intensity I (candela) gives a surface at distance d at most the
  illuminance I / d^2 (facing it, on the spot's axis). Its peak is on the brightest texel it can
  light, the nearest surface it lights, at distance d_near: I / d_near^2. Its light is under
  1/256 of that beyond d = 16 d_near, whatever I is:
      r = min(range, 16 d_near).
  d_near is an input (`nearest`): the distance from the light to the nearest surface it lights
  (nearest_lit_distance computes it from triangles; where the per-light direct light per texel is
  known, sqrt(I / E_max) with E_max that light's brightest texel illuminance is the same
  definition, shadows included). Without it (None) a light's reach is its range, or unbounded.
  A zero-intensity light reaches nothing.
- every reach is clipped to the scene's bounds: a light whose reach misses the scene's box (grown
  by a millionth of its diagonal) overlaps nothing.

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
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lightbake.core.data import DIRECTIONAL, SPOT, Lights

log = logging.getLogger(__name__)
STAGE = "shadowmask"

CHANNELS = 4  # RGBA of one 8-bit texture
THRESHOLD = 1.0 / 256.0  # a light's reach ends where its light falls under this fraction of its peak
REACH_FACTOR = float(np.sqrt(1.0 / THRESHOLD))  # r = 16 d_near: I / r^2 = THRESHOLD * I / d_near^2
BOUNDS_SLACK = 1e-6  # of the diagonal: the box a reach must touch
CHUNK_TRIANGLES = 1 << 14  # nearest_lit_distance's triangles at a time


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


def reach_radius(lights: Lights, nearest: np.ndarray | None) -> np.ndarray:
    """(k,) float64 metres: min(range, 16 nearest) for point and spot lights, inf for
    directional ones, 0 for a light of zero intensity. nearest: (k,) metres or None."""
    k = len(lights)
    r = np.asarray(lights.range, np.float64).copy()
    r[~(r > 0)] = np.inf  # a range of 0 or none is no range (read_lights keeps inf for none)
    if nearest is not None:
        falloff = REACH_FACTOR * np.maximum(np.asarray(nearest, np.float64), 0.0)
        r = np.minimum(r, falloff)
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


def assign_channels(lights: Lights, bounds: tuple, nearest: np.ndarray | None = None) -> tuple:
    """(ShadowmaskChannels, warnings) for the k shadowmask lights (a Lights of those alone), in
    a scene of bounds (lo (3,), hi (3,)) metres. nearest: (k,) metres, see the module docstring.
    warnings: one string per light left without a channel, naming it and what it overlaps."""
    k = len(lights)
    lo, hi = (np.asarray(b, np.float64).reshape(3) for b in bounds)
    reach = reach_radius(lights, nearest)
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
                        f"the shadowmask lights whose reach overlaps its own ({others}) hold all {CHANNELS} channels")
        log.warning(warnings[-1])
    return ShadowmaskChannels(channel=channel, reach=reach, in_bounds=in_bounds, overlaps=overlaps, degree=degree,
                              order=order), warnings


def nearest_lit_distance(lights: Lights, triangles: np.ndarray) -> np.ndarray:
    """(k,) metres: for each light, the distance to the nearest point of the triangles (n, 3, 3)
    metres; for a spot light only points within its outer cone count (a triangle's nearest
    point outside the cone is not looked past: a larger distance, a larger reach, conservative).
    inf where no triangle qualifies (and for directional lights, which have no distance).

    Triangles are visited nearest first by a lower bound, the distance to each one's bounding
    ball (centroid, farthest vertex), CHUNK_TRIANGLES at a time (the nearest chunk by a partition,
    the rest sorted only if needed), until the next bound exceeds the best distance found: the
    same minimum as visiting them all."""
    k = len(lights)
    out = np.full(k, np.inf)
    tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    if len(tri) == 0:
        return out
    centre = tri.mean(1)
    offset = tri - centre[:, None]
    ball = np.sqrt(np.einsum("nij,nij->ni", offset, offset).max(1))
    for i in range(k):
        if lights.kind[i] == DIRECTIONAL:
            continue
        p = np.asarray(lights.position[i], np.float64)
        to_centre = centre - p
        bound = np.sqrt(np.einsum("ni,ni->n", to_centre, to_centre)) - ball
        if len(tri) > CHUNK_TRIANGLES:  # the nearest chunk first, unsorted (a full sort costs 0.5 s a million)
            part = np.argpartition(bound, CHUNK_TRIANGLES)
            chunks, rest, next_bound = [part[:CHUNK_TRIANGLES]], part[CHUNK_TRIANGLES:], bound[part[CHUNK_TRIANGLES]]
        else:
            chunks, rest, next_bound = [np.arange(len(tri))], np.zeros(0, np.int64), np.inf
        while chunks:
            pick = chunks.pop(0)
            if bound[pick].min() > out[i]:
                break
            v = _closest_points(p, tri[pick]) - p
            d = np.linalg.norm(v, axis=1)
            if lights.kind[i] == SPOT:
                cos = (v @ np.asarray(lights.direction[i], np.float64)) / np.maximum(d, 1e-300)
                d = np.where((cos >= np.cos(lights.outer_cone[i])) | (d == 0), d, np.inf)
            out[i] = min(out[i], float(d.min()))
            if not chunks and len(rest) and next_bound <= out[i]:  # the rest, nearest first
                rest = rest[np.argsort(bound[rest], kind="stable")]
                chunks = [rest[s:s + CHUNK_TRIANGLES] for s in range(0, len(rest), CHUNK_TRIANGLES)]
                rest = rest[:0]
    return out


def _closest_points(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n, 3) the point of each triangle (n, 3, 3) nearest p (3,) (Ericson, Real-Time Collision
    Detection, 5.1.5, by regions, whole arrays at once)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # inside the face
        # edges (checked in reverse of priority so that vertices win, as the regions are disjoint)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        out = np.where(on_bc[:, None], b + (c - b) * t_bc[:, None], out)
        t_ac = d2 / (d2 - d6)
        on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(on_ac[:, None], a + ac * t_ac[:, None], out)
        t_ab = d1 / (d1 - d3)
        on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(on_ab[:, None], a + ab * t_ab[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    bad = ~np.isfinite(out).all(1)  # degenerate triangles: their nearest vertex
    if bad.any():
        verts = tri[bad]
        out[bad] = verts[np.arange(len(verts)), np.linalg.norm(verts - p, axis=2).argmin(1)]
    return out

"""Stage texels: Scene + Atlas -> Texels (the covered lightmap texels and their sample points).

Coverage is conservative: every texel a triangle touches is covered (separating-axis
triangle/box test). Each texel has S = 4 sub-samples at the centres of its 2 x 2 quadrants; a
sub-sample belongs to the first triangle of the texel's chart that contains it. A texel that a
triangle only grazes, with no sub-sample inside, gets one sample at the triangle point nearest its
centre (the barycentrics of the centre clamped to the triangle), so samples are always on the
surface, never extrapolated off it.

Each triangle's world area is shared between the texels it touches in proportion to its
texel-space area inside each (the triangle clipped to the texel square), so a texel's area is the
world area of the surface inside it and the texels' areas add up to the surface area exactly.

Samples inside geometry: 8 probe rays along the tangent plane (tilted 10 degrees up), first from
one sample per texel, then, for texels whose probe met a back face within twice the push radius
(near other geometry), from every sample. A probe that meets a back face within
PROBE_RADIUS_TEXELS texels means the sample sits just under another surface: it moves past the
nearest such hit. A sample none of whose probes found such a way out, but most of whose probes
meet back faces at any distance, lies inside geometry; a texel all of whose samples do is flagged
invalid (and filled by dilation), and a texel some of whose samples do keeps the others. Texels
near other geometry are flagged (`near_geometry`): one
may straddle a thin wall, its samples all on one side, so a ray that meets its other side must
not take its light (patches.patch_of_hits checks those hits).

Samples in a gap: a sample whose normal ray, and COVER_BLOCKED of COVER_RAYS rays tilted
COVER_TILT from it, meet geometry within COVER_REACH texels lies in a gap narrower than about a
texel (a lamp plane under a ceiling, a cabinet against a wall, the top of a sheet on a table): it
is covered. A room corner is not (its normal ray is free), nor the floor under a table. Light in
a gap stays there but for what leaves through its edges, so covered and open samples must not
share a texel row or a patch: a texel keeps the samples of its majority (ties: open, the side that
is seen), the others go to a second row of the same pixel (its `twin`, not shown in the images),
each taking its share of the area; patches never join covered and open rows, and a ray that
meets a mixed texel finds the row of its side (patches.patch_of_hits). Without this, a patch across a lamp's edge spread the light
trapped between lamp and ceiling over the part the room sees (issue 18: walls 16% too bright).
"""

from __future__ import annotations

import logging

import numpy as np

from lightbake.core import tolerances
from lightbake.core.data import Atlas, Scene, Texels
from lightbake.rays import raster, raster_kernels
from lightbake.rays.raster import cross2 as _cross2
from lightbake.rays.tracer import Tracer

log = logging.getLogger(__name__)
STAGE = "texels"
SUB = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])  # sub-sample offsets in a texel
S = len(SUB)
PROBES = 8
PROBE_TILT = np.radians(10.0)
COVER_REACH = 2.0  # texels: geometry this near along the normal and around it makes a gap
COVER_RAYS = 8
COVER_TILT = np.radians(60.0)
COVER_BLOCKED = 0  # of the COVER_RAYS tilted rays
PUSH_PARALLEL_COS = np.cos(np.radians(30.0))  # back faces within 30 degrees of a sample's plane push no sample


def texels(scene: Scene, atlas: Atlas, tracer: Tracer | None, rng: np.random.Generator) -> Texels:
    parts = []
    lookups, offsets = [], [0]
    base = 0
    for k, (w, h) in enumerate(atlas.sizes):
        tris = np.flatnonzero((atlas.atlas == k) & (scene.areas > 0))
        part = _rasterise(scene, atlas, tris, int(w), int(h), k)
        lookup = np.full(int(w) * int(h), -1, np.int32)
        lookup[part["y"].astype(np.int64) * w + part["x"]] = base + np.arange(len(part["x"]), dtype=np.int32)
        base += len(part["x"])
        parts.append(part)
        lookups.append(lookup)
        offsets.append(offsets[-1] + int(w) * int(h))
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    pos, nrm = _sample_points(scene, cat["sample_triangle"], cat["sample_bary"])
    valid = np.ones(len(cat["x"]), bool)
    pushed = 0
    near = np.zeros(len(valid), bool)
    covered, mixed, twin = np.zeros(len(valid), bool), np.zeros(len(valid), bool), np.full(len(valid), -1, np.int32)
    across = np.full(len(valid), -1, np.int32)
    if tracer is not None and len(pos):
        pos, bad, pushed, near = _push_out(scene, tracer, pos, cat["sample_triangle"], cat["metres_per_texel"], rng)
        # A sample inside geometry shows nothing: a texel keeps the others (a floor texel across
        # the foot of a box: its samples under the box were dark dots along the box's base).
        live = cat["sample_triangle"] >= 0
        valid = (live & ~bad).any(1)
        cat["sample_triangle"] = np.where(bad & valid[:, None], -1, cat["sample_triangle"])
        cat["sample_triangle"] = _one_side(scene, tracer, pos, cat["sample_triangle"], near)
        in_gap = _in_gap(scene, tracer, pos, cat["sample_triangle"], cat["metres_per_texel"], rng)
        cat, pos, nrm, valid, near, covered, twin = _split_kinds(cat, pos, nrm, valid, near, in_gap)
        mixed = twin >= 0
        across = _across(cat, covered, valid, twin, np.concatenate(lookups), offsets, atlas.sizes)
    log.info("texels: %d covered, %d invalid, %d samples pushed out of geometry, %d in gaps (%d straddling a gap's "
             "edge)", len(valid), int((~valid).sum()), pushed, int(covered.sum()), int(mixed.sum()) // 2)
    return Texels(atlas=cat["atlas"], x=cat["x"], y=cat["y"], triangle=cat["triangle"], chart=cat["chart"],
                  area=cat["area"], sample_position=pos, sample_normal=nrm.astype(np.float32),
                  sample_triangle=cat["sample_triangle"], valid=valid, lookup=np.concatenate(lookups),
                  offset=np.asarray(offsets, np.int64), pushed=pushed, near_geometry=near, covered=covered,
                  mixed=mixed, metres=cat["metres_per_texel"], twin=twin, across=across)


def _rasterise(scene, atlas, tris, w, h, k):
    px = atlas.uv[tris].astype(np.float64) * np.array([w, h], np.float64)
    cand_local, x, y = raster.covering(px, w, h)
    tri = tris[cand_local]
    m = len(x)
    bary, inside, count = np.empty((m, S, 3)), np.empty((m, S), bool), np.empty(m, np.int64)
    raster_kernels.sub_samples(px, cand_local, x.astype(np.float64), y.astype(np.float64), SUB, tolerances.INSIDE_EPS,
                        bary, inside, count)
    key = y.astype(np.int64) * w + x
    # Owner: the pair with most sub-samples in the texel, then the lowest triangle.
    order = _pair_order(key, count, tri, w * h, scene.triangle_count)
    key_s = key[order]
    first = np.r_[True, key_s[1:] != key_s[:-1]]
    owner_pair = order[first]
    texel_keys = key_s[first]
    t = len(texel_keys)
    texel_of_pair = np.empty(len(key), np.int64)
    texel_of_pair[order] = np.cumsum(first) - 1
    owner_tri = tri[owner_pair]
    owner_chart = atlas.chart[owner_tri]
    same_chart = atlas.chart[tri] == owner_chart[texel_of_pair]
    # Slots: sub-sample s of a texel goes to the first same-chart pair (in owner order) holding it.
    slot_tri = np.full((t, S), -1, np.int32)
    slot_bary = np.zeros((t, S, 3), np.float64)
    raster_kernels.assign_slots(order, texel_of_pair, inside, same_chart, tri.astype(np.int32), bary, slot_tri, slot_bary)
    empty = (slot_tri < 0).all(1)
    if empty.any():  # grazed texels: the centre of the owner triangle's part inside the texel
        e = np.flatnonzero(empty)
        op = owner_pair[e]
        # (the triangle's point nearest the texel centre lay on its edge: a wall's last row at a
        # room's corner, a sliver into its texels, was black)
        centre = np.empty((len(op), 2))
        raster_kernels.clipped_centroids(px, cand_local[op].astype(np.int64), x[op].astype(np.float64),
                                         y[op].astype(np.float64), centre)
        b = raster.barycentric(px[cand_local[op]], centre)
        b = np.nan_to_num(b, nan=1.0 / 3.0)
        b = _clamp_to_triangle(px[cand_local[op]], centre, b)
        slot_tri[e, 0] = owner_tri[e]
        slot_bary[e, 0] = b
    # Area: each triangle's world area shared over its texels by its texel-space area inside each
    # (the triangle clipped to the texel square). Shares by sub-sample count gave a texel on a
    # quad's diagonal 1.5 texels' area: its two sub-samples on the diagonal were inside both
    # triangles. A triangle of no texel-space area inside the atlas shares by sub-sample count.
    clipped = np.empty(m)
    raster_kernels.clipped_areas(px, cand_local, x.astype(np.float64), y.astype(np.float64), clipped)
    per_tri = np.bincount(tri, weights=clipped, minlength=scene.triangle_count)
    weight = np.where(count > 0, count, 0.25).astype(np.float64)
    per_tri_count = np.bincount(tri, weights=weight, minlength=scene.triangle_count)
    flat = per_tri[tri] <= 1e-12 * np.maximum(per_tri_count[tri], 1.0)
    pair_area = scene.areas[tri] * np.where(flat, weight / per_tri_count[tri], clipped / np.where(flat, 1.0, per_tri[tri]))
    area = np.bincount(texel_of_pair, weights=pair_area, minlength=t)
    # World metres per texel, from each triangle's world and texel-space areas.
    uv_area = 0.5 * np.abs(_cross2(px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]))
    mpt_tri = np.sqrt(scene.areas[tris] / np.maximum(uv_area, 1e-30))
    mpt = np.zeros(scene.triangle_count)
    mpt[tris] = mpt_tri
    return {"atlas": np.full(t, k, np.int32), "x": (texel_keys % w).astype(np.int32),
            "y": (texel_keys // w).astype(np.int32), "triangle": owner_tri.astype(np.int32),
            "chart": owner_chart.astype(np.int32), "area": area, "sample_triangle": slot_tri,
            "sample_bary": slot_bary, "metres_per_texel": mpt[owner_tri]}


def _pair_order(key, count, tri, texels, triangles):
    """np.lexsort((tri, -count, key)): pairs by texel, the most sub-samples first, then the lowest
    triangle. A texel holds a triangle once, so the three fold into one distinct int64 and one
    argsort (a fifth of lexsort's time); lexsort where the product would not fit."""
    if texels * (S + 1) * max(triangles, 1) >= 1 << 62:
        return np.lexsort((tri, -count, key))
    return np.argsort((key * (S + 1) + (S - count)) * triangles + tri)


def _clamp_to_triangle(tri_px, p, bary):
    """Nearest point of each triangle to p, as barycentrics: inside, keep; outside, the nearest
    point over the three edges."""
    inside = (bary >= 0).all(1)
    out = bary.copy()
    if inside.all():
        return out
    best = np.full(len(p), np.inf)
    for i in range(3):
        a, b = tri_px[:, i], tri_px[:, (i + 1) % 3]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30), 0, 1)
        q = a + ab * t[:, None]
        d = np.einsum("ij,ij->i", p - q, p - q)
        better = (d < best) & ~inside
        best = np.where(better, d, best)
        cand = np.zeros_like(bary)
        cand[:, i] = 1 - t
        cand[:, (i + 1) % 3] = t
        out[better] = cand[better]
    return out


def _sample_points(scene, slot_tri, slot_bary):
    """World positions (t, S, 3) float64 and unit shading normals (t, S, 3) of the slots
    (raster_kernels.sample_points)."""
    pos, nrm = np.empty(slot_bary.shape), np.empty(slot_bary.shape)
    raster_kernels.sample_points(np.ascontiguousarray(slot_tri, np.int32), np.ascontiguousarray(slot_bary, np.float64),
                          scene.positions, scene.normals, scene.geometric_normals, pos, nrm)
    return pos, nrm


def _probe(tracer, p, n, radius, rng):
    """8 tangent probes (tilted up) from points p (m, 3) with normals n: their directions
    (m, 8, 3), hit distances (m, 8), whether each met a back face (m, 8) and the triangle met
    (m, 8) (-1: none)."""
    rot = rng.random(len(p)) * 2 * np.pi
    dirs = np.empty((len(p), PROBES, 3))
    raster_kernels.probe_directions(np.ascontiguousarray(n, np.float64), rot, PROBES, float(PROBE_TILT), dirs)
    orig = np.repeat(tracer.lift(p, n), PROBES, 0)
    tri, _, _, dist, front = tracer.intersect(orig, dirs.reshape(-1, 3))
    return dirs, dist.reshape(-1, PROBES), ((tri >= 0) & ~front).reshape(-1, PROBES), tri.reshape(-1, PROBES)


def _one_side(scene, tracer, pos, slot_tri, near):
    """Texels whose samples lie on both sides of something (a floor texel across the foot of a
    wall thinner than a texel) keep the samples of one side only: those the first live sample
    sees, or the others where they are more. A texel then holds the light of one room, and a ray
    that meets the texel from the other side finds no sample it can see (patches.patch_of_hits)."""
    live = slot_tri >= 0
    rows = np.flatnonzero(near & (live.sum(1) > 1))
    if len(rows) == 0:
        return slot_tri
    first = np.argmax(live[rows], axis=1)
    seen = np.zeros((len(rows), S), bool)
    seen[np.arange(len(rows)), first] = True
    a_pos = pos[rows, first]
    a_n = tracer.geometric_normals[slot_tri[rows, first]]
    for s in range(S):
        r = np.flatnonzero(live[rows, s] & (first != s))
        if len(r) == 0:
            continue
        a = tracer.lift(a_pos[r], a_n[r])
        b = tracer.lift(pos[rows[r], s], tracer.geometric_normals[slot_tri[rows[r], s]])
        w = b - a
        dist = np.linalg.norm(w, axis=1)
        ok = dist <= 2 * tracer.offset
        far = np.flatnonzero(~ok)
        if len(far):
            ok[far] = ~tracer.occluded(a[far], w[far], dist[far] - 2 * tracer.offset)
        seen[r, s] = ok
    other = live[rows] & ~seen
    keep_other = other.sum(1) > seen.sum(1)
    drop = np.where(keep_other[:, None], seen, other)
    out = slot_tri.copy()
    sub = out[rows]
    sub[drop] = -1
    out[rows] = sub
    split = int(drop.any(1).sum())
    if split:
        log.info("texels: %d texels straddle an occluder; each keeps the samples of one side", split)
    return out


def in_gap(tracer, points: np.ndarray, normals: np.ndarray, reach: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """(m,) bool: points (m, 3) on surfaces with unit geometric normals (m, 3) lie in a gap: their
    normal ray meets geometry within reach (m,) metres, and so do COVER_BLOCKED of COVER_RAYS rays
    tilted COVER_TILT off it (at evenly spaced azimuths, the first `turn` (m,) radians round).
    See-through surfaces count as their transmittance (under a half, they block)."""
    m = len(points)
    out = np.zeros(m, bool)
    if m == 0:
        return out
    origin = tracer.lift(points, normals)
    up = _blocked(tracer, origin, normals, reach)
    idx = np.flatnonzero(up)
    if len(idx) == 0:
        return out
    dirs = np.empty((len(idx), COVER_RAYS, 3))
    raster_kernels.probe_directions(np.ascontiguousarray(normals[idx], np.float64), np.asarray(turn, np.float64)[idx],
                                    COVER_RAYS, float(np.pi / 2 - COVER_TILT), dirs)
    around = _blocked(tracer, np.repeat(origin[idx], COVER_RAYS, 0), dirs.reshape(-1, 3), np.repeat(reach[idx], COVER_RAYS))
    out[idx] = around.reshape(-1, COVER_RAYS).sum(1) >= COVER_BLOCKED
    return out


def _blocked(tracer, origin, directions, reach):
    if tracer.surface is None:
        return tracer.occluded(origin, directions, reach)
    return tracer.transmittance(origin, directions, reach).mean(1) < 0.5


def _in_gap(scene, tracer, pos, slot_tri, mpt, rng):
    """(t, S) bool: the live samples that lie in a gap (in_gap, reach COVER_REACH texels)."""
    live = slot_tri >= 0
    ti, si = np.nonzero(live)
    out = np.zeros(live.shape, bool)
    reach = np.maximum(COVER_REACH * mpt[ti], 8 * tracer.offset)
    out[ti, si] = in_gap(tracer, pos[ti, si], scene.geometric_normals[slot_tri[ti, si]].astype(np.float64), reach,
                         rng.random(len(ti)) * 2 * np.pi)
    return out


def _split_kinds(cat, pos, nrm, valid, near, gap):
    """A texel whose live samples are of both kinds, in a gap and open (gap: (t, S) bool), becomes
    two rows of the same pixel: the first keeps its majority's samples (ties: open, the side that
    is seen) and is the one `lookup` names and the images show; a row appended after every texel
    holds the others, its twin. Each takes its share of the texel's area by sample count. Returns
    the arrays with the rows added, and covered (t,) bool, twin (t,) int32 (-1: none)."""
    slot = cat["sample_triangle"]
    live = slot >= 0
    n_gap = (gap & live).sum(1)
    covered = n_gap * 2 > live.sum(1)
    other = live & (gap != covered[:, None])
    rows = np.flatnonzero(other.any(1) & valid)
    t = len(slot)
    twin = np.full(t + len(rows), -1, np.int32)
    if len(rows) == 0:
        return cat, pos, nrm, valid, near, covered, twin[:t]
    twin[rows] = t + np.arange(len(rows), dtype=np.int32)
    twin[t:] = rows
    share = other[rows].sum(1) / live[rows].sum(1)
    extra = {k: v[rows].copy() for k, v in cat.items()}
    extra["sample_triangle"] = np.where(other[rows], slot[rows], -1).astype(slot.dtype)
    extra["area"] = cat["area"][rows] * share
    extra["triangle"] = extra["sample_triangle"][np.arange(len(rows)), np.argmax(other[rows], 1)]
    kept = cat["sample_triangle"].copy()
    kept[rows] = np.where(other[rows], -1, slot[rows])
    out = {k: np.concatenate([v, extra[k]]) for k, v in cat.items()}
    out["sample_triangle"] = np.concatenate([kept, extra["sample_triangle"]])
    out["area"][rows] = cat["area"][rows] * (1 - share)
    return (out, np.concatenate([pos, pos[rows]]), np.concatenate([nrm, nrm[rows]]),
            np.concatenate([valid, valid[rows]]), np.concatenate([near, near[rows]]),
            np.concatenate([covered, ~covered[rows]]), twin)


# The 8 neighbours of a pixel, the 4 sharing an edge first.
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1))


def _across(cat, covered, valid, twin, lookup, offsets, sizes) -> np.ndarray:
    """(t,) int32: for a texel without a twin beside one of the other kind (in a gap, or open) in
    its chart, that neighbour's row (edge neighbours first), else -1. Such a texel's footprint may
    cross the gap's edge though its samples all lie on one side (four sub-samples miss an edge
    within a quarter texel of the footprint's border): a ray meeting it on the side its samples
    are not takes the neighbour's light (patches.patch_of_hits), or the strip along a lamp's edge
    let the light in the gap out (3-6% of a room's light, at some packings)."""
    t = len(covered)
    out = np.full(t, -1, np.int32)
    rows = np.flatnonzero(valid & (twin < 0))
    if not covered[rows].any():
        return out
    x, y, k = cat["x"][rows].astype(np.int64), cat["y"][rows].astype(np.int64), cat["atlas"][rows].astype(np.int64)
    w, h = sizes[k, 0].astype(np.int64), sizes[k, 1].astype(np.int64)
    base = np.asarray(offsets, np.int64)[k]
    for dx, dy in _NEIGHBOURS:
        nx, ny = x + dx, y + dy
        inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h) & (out[rows] < 0)
        n = np.full(len(rows), -1, np.int64)
        n[inside] = lookup[base[inside] + ny[inside] * w[inside] + nx[inside]]
        ok = n >= 0
        ok[ok] = (valid[n[ok]] & (covered[n[ok]] != covered[rows[ok]]) & (cat["chart"][n[ok]] == cat["chart"][rows[ok]])
                  & (cat["atlas"][n[ok]] == k[ok]))
        out[rows[ok]] = n[ok]
    return out


def _parallel(scene, hit, n):
    """(m, PROBES) bool: probes whose hit triangle hit (m, PROBES) (-1: none) lies within 30
    degrees of parallel to the sample's surface (normals n (m, 3)): the back of a sheet over or
    under the sample, which it is not inside of (a lamp panel under a ceiling)."""
    hit_n = scene.geometric_normals[np.maximum(hit, 0)].astype(np.float64)
    return (hit >= 0) & (np.abs(np.einsum("ikj,ij->ik", hit_n, n)) > PUSH_PARALLEL_COS)


def _push_out(scene, tracer, pos, slot_tri, mpt, rng):
    """Probes adaptively: first one sample per texel; only texels whose probe meets a back face
    within twice the push radius (near other geometry), or any face within the texel's reach
    (touching), probe all their samples."""
    t = len(pos)
    live = slot_tri >= 0
    first = np.argmax(live, axis=1)
    rows = np.arange(t)
    radius_t = np.maximum(tolerances.PROBE_RADIUS_TEXELS * mpt, 4 * tracer.offset)
    p0 = pos[rows, first]
    n0 = scene.geometric_normals[slot_tri[rows, first]].astype(np.float64)
    _, dist0, back0, hit0 = _probe(tracer, p0, n0, radius_t, rng)
    sheet0 = _parallel(scene, hit0, n0)
    near = (back0 & (dist0 <= 2 * radius_t[:, None])).any(1)
    # Any surface, front or back, closer than the texel's far corner can be from this sample (a
    # quadrant centre: 1.06 texels): the texel may straddle it (a thin wall on a floor).
    touching = (dist0 <= np.maximum(1.1 * mpt, 4 * tracer.offset)[:, None]).any(1)
    bad = np.zeros((t, S), bool)
    # A texel touching a surface may have samples on both sides of it (a floor texel across the
    # foot of a box, its first sample outside): all its samples are probed, as near ones are.
    near = near | touching
    # Far from other geometry: no sample moves; inside-ness is the first sample's, for all.
    far_inside = ~near & ((back0 & ~sheet0).mean(1) > tolerances.INSIDE_BACKFACE_FRACTION)
    bad[far_inside] = True
    out = pos.copy()
    moved = 0
    ti, si = np.nonzero(live & near[:, None])
    if len(ti):
        p = pos[ti, si]
        n = scene.geometric_normals[slot_tri[ti, si]].astype(np.float64)
        radius = radius_t[ti]
        dirs, dist, back_any, hit = _probe(tracer, p, n, radius, rng)
        # The back of a sheet parallel to the sample's surface (a lamp panel 1 mm under a ceiling)
        # is no way out: moving past it put the ceiling's samples under the lamp, in the room, and
        # off the gap (_in_gap), 2.8x Cycles' light at --resolution 128, where the radius reached
        # it. Such a sample stays; the gap test sees it is in a gap.
        parallel = _parallel(scene, hit, n)
        back = back_any & (dist <= radius[:, None]) & ~parallel
        nearest = np.where(back, dist, np.inf).argmin(1)
        move = back.any(1)
        r = np.flatnonzero(move)
        step = dist[r, nearest[r]] + 2 * tracer.offset
        p_new = p.copy()
        p_new[r] = p[r] + dirs[r, nearest[r]] * step[:, None]
        out[ti, si] = p_new
        # Inside geometry: most probes, at any distance, meet back faces, and no nearby one offered a
        # way out.
        bad[ti, si] = ((back_any & ~parallel).mean(1) > tolerances.INSIDE_BACKFACE_FRACTION) & ~move
        moved = int(move.sum())
    return out, bad & live, moved, touching


def used_share(tx: Texels, sizes: np.ndarray) -> list:
    """Each atlas's used share: its pixels that a lightmapped triangle touches (the covered
    texels, a pixel with a twin row counted once) over its width x height, in [0, 1]."""
    return [float((tx.lookup[tx.offset[k]:tx.offset[k + 1]] >= 0).sum() / max(int(w) * int(h), 1))
            for k, (w, h) in enumerate(sizes)]


def texel_density(scene: Scene, atlas: Atlas) -> dict:
    """The lightmap's world density in texels per metre, per triangle, weighted by world area:
    sqrt(texel-space area / world area) of each lightmapped triangle of non-zero area, and the
    area-weighted median, 5th and 95th percentiles of it (half the surface is lit at the median's
    density or finer). The viewer's uv-density mode shows the same figure triangle by triangle."""
    rows = np.flatnonzero((atlas.atlas >= 0) & (scene.areas > 0))
    if len(rows) == 0:
        return {"median": 0.0, "p05": 0.0, "p95": 0.0, "units": "texels per metre"}
    px = atlas.uv[rows].astype(np.float64) * atlas.sizes[atlas.atlas[rows]][:, None, :].astype(np.float64)
    uv_area = 0.5 * np.abs(_cross2(px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]))
    density = np.sqrt(uv_area / scene.areas[rows])
    q = weighted_quantiles(density, scene.areas[rows], (0.05, 0.5, 0.95))
    return {"median": float(q[1]), "p05": float(q[0]), "p95": float(q[2]), "units": "texels per metre"}


def weighted_quantiles(values: np.ndarray, weights: np.ndarray, q) -> np.ndarray:
    """Quantiles q of values (n,) weighted by weights (n,) >= 0: the value at which the cumulative
    weight (each value's weight centred on it) reaches q of the whole, linearly interpolated."""
    order = np.argsort(values, kind="stable")
    v, w = np.asarray(values, np.float64)[order], np.asarray(weights, np.float64)[order]
    c = np.cumsum(w) - 0.5 * w
    return np.interp(np.asarray(q, np.float64) * w.sum(), c, v)

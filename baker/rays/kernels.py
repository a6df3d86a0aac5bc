"""Compiled per-ray loops (numba) for the stages that cast rays: texels, form factors, gather.

Each kernel is one pass over a chunk of rays that numpy would make in several (a temporary array
per operation), and it releases the GIL (nogil), so that a ray stage's worker threads run these
loops and Embree's casts side by side. Every output element depends on its own inputs alone:
results do not depend on how rays are split into chunks or threads.

Compiled functions are cached on disk (numba's cache: beside this file, or the user's cache
directory when the package folder is read-only); the first bake after an install compiles them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_OPTS = dict(nogil=True, cache=True, error_model="numpy")


@njit(inline="always", **_OPTS)
def _unit(dx, dy, dz):
    """(dx, dy, dz) over its length; a zero vector stays zero."""
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    n = 1.0 / n if n > 1e-300 else 0.0
    return dx * n, dy * n, dz * n


@njit(**_OPTS)
def to_local(origins, directions, centre, scale, o_out, d_out):
    """World rays (m, 3) float64 -> Embree's frame, float32: origins recentred and scaled by the
    scene's diagonal, directions normalised (a zero direction stays zero)."""
    inv = 1.0 / scale
    for i in range(origins.shape[0]):
        d_out[i, 0], d_out[i, 1], d_out[i, 2] = _unit(directions[i, 0], directions[i, 1], directions[i, 2])
        for k in range(3):
            o_out[i, k] = (origins[i, k] - centre[k]) * inv


@njit(**_OPTS)
def scale_distances(dist, scale, out):
    """Ray lengths in metres (m,) -> Embree's frame, float32, capped at 1e30."""
    inv = 1.0 / scale
    for i in range(dist.shape[0]):
        out[i] = min(dist[i] * inv, 1e30)


@njit(**_OPTS)
def hits(prim, geom, hu, hv, tfar, d_local, scale, normals, twin, tri, u, v, t, front):
    """Embree's output for a chunk -> triangle (-1 for a miss), barycentrics, distance in metres
    (inf for a miss) and whether the ray met the front. twin: (n,) int32 back copy of each
    triangle (stages.sides) or an empty array: the back of a twinned triangle is its copy's front
    (the copy's corners are 0, 2, 1, so u and v swap)."""
    has_twin = twin.shape[0] > 0
    for i in range(prim.shape[0]):
        if geom[i] < 0:
            tri[i] = -1
            u[i], v[i] = 0.0, 0.0
            t[i] = np.inf
            front[i] = False
            continue
        p = prim[i]
        c = (normals[p, 0] * d_local[i, 0] + normals[p, 1] * d_local[i, 1] + normals[p, 2] * d_local[i, 2])
        f = c < 0
        t[i] = tfar[i] * scale
        if not f and has_twin and twin[p] >= 0:
            tri[i] = twin[p]
            u[i], v[i] = hv[i], hu[i]
            front[i] = True
        else:
            tri[i] = p
            u[i], v[i] = hu[i], hv[i]
            front[i] = f


@njit(**_OPTS)
def shuffle(rank, keys):
    """rank (n,) := a random permutation of 0..n-1, by Fisher-Yates from uniform keys (n,).
    Called once a texel or patch, not a ray (numba counts references to the arrays passed)."""
    n = rank.shape[0]
    for j in range(n):
        rank[j] = j
    for j in range(n - 1, 0, -1):
        k = min(int(keys[j] * (j + 1)), j)
        rank[j], rank[k] = rank[k], rank[j]


@njit(**_OPTS)
def slots(sample_triangle, row, live, slot_of):
    """slot_of (per,) := the sub-sample slot of a texel's ray of each rank: its live slots (those
    with a triangle; slot 0 where none is) in turn, rank j taking live[j % n_live], walked without
    integer division. live: scratch, one entry a slot. Called once a texel."""
    n_live = 0
    for s in range(sample_triangle.shape[1]):
        if sample_triangle[row, s] >= 0:
            live[n_live] = s
            n_live += 1
    if n_live == 0:
        live[0] = 0
        n_live = 1
    w = 0
    for j in range(slot_of.shape[0]):
        slot_of[j] = live[w]
        w = w + 1 if w + 1 < n_live else 0


@njit(**_OPTS)
def ray_origins(rows, per, keys, sample_triangle, sample_position, sample_normal, normals, offset,
                texel, origin, ns, ng):
    """`per` ray origins for each texel in rows: each live sub-sample slot takes an equal share
    of the rays, in an order shuffled by keys (len(rows), per) uniform numbers (Fisher-Yates), so
    that slot and direction stratum are independent. Origins are lifted off the surface by
    `offset` along the geometric normal. Outputs (len(rows) * per,): texel, origin, ns, ng."""
    live = np.empty(sample_triangle.shape[1], np.int64)
    rank = np.empty(per, np.int64)
    slot_of = np.empty(per, np.int64)
    for r in range(rows.shape[0]):
        row = rows[r]
        slots(sample_triangle, row, live, slot_of)
        shuffle(rank, keys[r])
        for j in range(per):
            i = r * per + j
            s = slot_of[rank[j]]
            tr = sample_triangle[row, s]
            texel[i] = row
            for c in range(3):
                g = normals[tr, c] if tr >= 0 else 0.0
                ng[i, c] = g
                ns[i, c] = sample_normal[row, s, c]
                origin[i, c] = sample_position[row, s, c] + g * offset


@njit(inline="always", **_OPTS)
def _stratum(k, per, side, j0, j1):
    """Point k of `per` strata of [0,1)^2 (a side x side grid when side * side == per, else 1D
    strata in u1), jittered by j0, j1."""
    if side * side == per:
        gy = k // side
        return (k - gy * side + j0) / side, (gy + j1) / side
    return (k + j0) / per, j1


_OCTANT_COS = np.cos(np.arange(8) * np.pi / 4)
_OCTANT_SIN = np.sin(np.arange(8) * np.pi / 4)


@njit(inline="always", **_OPTS)
def _cos_sin_turn(u):
    """(cos, sin) of 2 pi u for u in [0, 1): the octant's exact values, then the angle d inside it
    (0 <= d < pi/4) by its Taylor series to d^10 (error under 2e-9), by the angle-sum formulas.
    A third of libm's float64 cos and sin, and more accurate than their float32 versions."""
    t = u * 8.0
    k = min(int(t), 7)
    d = (t - k) * (math.pi / 4)
    d2 = d * d
    sd = d * (1.0 + d2 * (-1.0 / 6 + d2 * (1.0 / 120 + d2 * (-1.0 / 5040 + d2 * (1.0 / 362880)))))
    cd = 1.0 + d2 * (-0.5 + d2 * (1.0 / 24 + d2 * (-1.0 / 720 + d2 * (1.0 / 40320 + d2 * (-1.0 / 3628800)))))
    c0, s0 = _OCTANT_COS[k], _OCTANT_SIN[k]
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@njit(inline="always", **_OPTS)
def cosine_dir(nx, ny, nz, gx, gy, gz, u1, u2):
    """A cosine-weighted direction about the unit shading normal n from (u1, u2) in [0,1)^2
    (Malley's method; Duff et al.'s tangent frame), mirrored above the geometric normal g where
    the shading normal tilted it under the surface."""
    rr = math.sqrt(u1)
    c, s_ = _cos_sin_turn(u2)
    x, y = rr * c, rr * s_
    z = math.sqrt(max(0.0, 1.0 - u1))
    s = 1.0 if nz >= 0 else -1.0
    a = -1.0 / (s + nz)
    b = nx * ny * a
    dx = (1.0 + s * nx * nx * a) * x + b * y + nx * z
    dy = (s * b) * x + (s + ny * ny * a) * y + ny * z
    dz = (-s * nx) * x + (-ny) * y + nz * z
    c = dx * gx + dy * gy + dz * gz
    if c <= 0:
        dx -= 2 * c * gx
        dy -= 2 * c * gy
        dz -= 2 * c * gz
    return dx, dy, dz


@njit(inline="always", **_OPTS)
def mirrored_cosine(nx, ny, nz, gx, gy, gz, dx, dy, dz):
    """pi x the density in solid angle of cosine_dir's directions at the unit direction d, about the
    shading normal n, mirrored above the geometric normal g: a direction above g is drawn straight
    (n . d > 0) or as the mirror image M d = d - 2 (g . d) g of one drawn under g (n . M d > 0), so
    the density is (max(n . d, 0) + max(n . M d, 0)) / pi, and 0 under g. Where n = g it is the
    cosine n . d. Both estimators of the light a texel receives (the cosine rays and next-event
    samples) weigh it by this, not by n . d: the rays bring the radiance of the directions they are
    drawn in, so that their mean is the integral of L x this density; next-event samples with
    n . d alone estimate a different integral (the mirrored share is missing), and their MIS
    weight, larger with fewer rays, made the texel's mean depend on its sample counts."""
    cg = gx * dx + gy * dy + gz * dz
    if cg <= 0.0:
        return 0.0
    cs = nx * dx + ny * dy + nz * dz
    cm = cs - 2.0 * cg * (nx * gx + ny * gy + nz * gz)
    return max(cs, 0.0) + max(cm, 0.0)


@njit(**_OPTS)
def mirrored_cosines(ns, ng, d, out):
    """out (m,) := mirrored_cosine of each ray (m, 3) arrays."""
    for i in range(d.shape[0]):
        out[i] = mirrored_cosine(ns[i, 0], ns[i, 1], ns[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], d[i, 0], d[i, 1], d[i, 2])


@njit(**_OPTS)
def cosine_rays(ns, ng, jitter, per, out):
    """Cosine-weighted directions (cosine_dir) about unit shading normals ns (m, 3), m a multiple
    of per, ray i taking stratum i % per (_strata) with jitter (m, 2) uniform numbers."""
    b1, b2, s1, s2 = _strata(per)
    a = np.empty((8, per))
    x, y, z = np.empty(per), np.empty(per), np.empty(per)
    for r in range(ns.shape[0] // per):
        base = r * per
        for j in range(per):
            i = base + j
            for c in range(3):
                a[c, j], a[3 + c, j] = ns[i, c], ng[i, c]
        _directions(jitter, base, b1, b2, s1, s2, a, x, y, z)
        for j in range(per):
            out[base + j, 0], out[base + j, 1], out[base + j, 2] = x[j], y[j], z[j]


@njit(**_OPTS)
def _directions(jitter, base, b1, b2, s1, s2, a, x, y, z):
    """x, y, z (per,) := the cosine-weighted directions of one texel's or patch's rays base.. from
    their shading and geometric normals a[0:3], a[3:6] (per,) each, stratum j of ray base + j
    (_strata) jittered by jitter[base + j]. The normals come in rows of a small array and the
    directions go out in three, so that the loop has no branch and no strided load: LLVM compiles
    it to SIMD, at about half the time of a loop over (m, 3) arrays a ray. Called once a texel."""
    per = x.shape[0]
    for j in range(per):
        a[6, j], a[7, j] = (b1[j] + jitter[base + j, 0]) * s1, (b2[j] + jitter[base + j, 1]) * s2
    for j in range(per):
        x[j], y[j], z[j] = cosine_dir(a[0, j], a[1, j], a[2, j], a[3, j], a[4, j], a[5, j], a[6, j], a[7, j])


@njit(**_OPTS)
def _strata(per):
    """The strata of cosine_rays as offsets and scales: ray k of a texel takes
    u1 = (b1[k] + j0) * s1, u2 = (b2[k] + j1) * s2, the same numbers _stratum's walk gives
    (k % side, k // side and 1 / side on a square grid, else k, 0, 1 / per and 1)."""
    side = int(round(math.sqrt(per)))
    square = side * side == per
    b1, b2 = np.empty(per), np.empty(per)
    for k in range(per):
        if square:
            b1[k], b2[k] = k % side, k // side
        else:
            b1[k], b2[k] = k, 0.0
    return b1, b2, (1.0 / side if square else 1.0 / per), (1.0 / side if square else 1.0)


@njit(**_OPTS)
def gather_rays(rows, per, keys, jitter, sample_triangle, sample_position, sample_normal, normals, offset, centre,
                scale, origin, ns, d, o_local, d_local):
    """gather_rays_with_normals without the geometric normals' output."""
    ng = np.empty_like(ns)
    gather_rays_with_normals(rows, per, keys, jitter, sample_triangle, sample_position, sample_normal, normals, offset,
                             centre, scale, origin, ns, ng, d, o_local, d_local)


@njit(**_OPTS)
def gather_rays_with_normals(rows, per, keys, jitter, sample_triangle, sample_position, sample_normal, normals, offset,
                             centre, scale, origin, ns, ng, d, o_local, d_local):
    """ray_origins, cosine_rays and to_local in one pass, the same numbers bit for bit: `per`
    cosine-weighted rays from each texel in rows, with keys (len(rows), per) and jitter
    (len(rows) * per, 2) uniform numbers used as those kernels use them. Outputs
    (len(rows) * per, 3): origin (lifted), ns, d (world, float64) and Embree's frame (o_local,
    d_local, float32), as to_local makes them; no array of texels or geometric normals, and no
    pass of its own for the frame."""
    live = np.empty(sample_triangle.shape[1], np.int64)
    rank = np.empty(per, np.int64)
    slot_of = np.empty(per, np.int64)
    b1, b2, s1, s2 = _strata(per)
    a = np.empty((8, per))
    x, y, z = np.empty(per), np.empty(per), np.empty(per)
    inv = 1.0 / scale
    for r in range(rows.shape[0]):
        row = rows[r]
        slots(sample_triangle, row, live, slot_of)
        shuffle(rank, keys[r])
        base = r * per
        for j in range(per):
            i = base + j
            s = slot_of[rank[j]]
            tr = sample_triangle[row, s]
            for c in range(3):
                g = normals[tr, c] if tr >= 0 else 0.0
                n = sample_normal[row, s, c]
                o = sample_position[row, s, c] + g * offset
                ns[i, c], ng[i, c], origin[i, c] = n, g, o
                a[c, j], a[3 + c, j] = n, g
                o_local[i, c] = (o - centre[c]) * inv
        _directions(jitter, base, b1, b2, s1, s2, a, x, y, z)
        for j in range(per):
            i = base + j
            d[i, 0], d[i, 1], d[i, 2] = x[j], y[j], z[j]
            d_local[i, 0], d_local[i, 1], d_local[i, 2] = _unit(x[j], y[j], z[j])  # to_local's


@njit(inline="always", **_OPTS)
def pixel(hu, hv, x0, y0, x1, y1, x2, y2, w, h):
    """(x, y) of the atlas pixel (w x h) under barycentrics (hu, hv) of a triangle with lightmap
    uvs (x0, y0), (x1, y1), (x2, y2). Scalars only: numba counts references to every array passed
    to a function, even an inlined one, which in a per-ray loop costs more than the work."""
    b1, b2 = np.float64(hu), np.float64(hv)
    b0 = 1.0 - b1 - b2
    px = b0 * x0 + b1 * x1 + b2 * x2
    py = b0 * y0 + b1 * y1 + b2 * y2
    return min(max(int(math.floor(px * w)), 0), w - 1), min(max(int(math.floor(py * h)), 0), h - 1)


@njit(**_OPTS)
def patch_of_hits(tri, u, v, atlas_uv, atlas_of, sizes, offset, pixels, tri_chart, triangle_patch, patch, check):
    """Patch met by each ray (-1 for a miss): the patch of the texel under the hit's lightmap uv
    when that texel is covered and of the triangle's chart, else the patch holding
    the triangle's centroid. check: the texel index where that texel lies near other geometry
    (the caller then tests that the hit sees the texel's samples), else -1."""
    for i in range(tri.shape[0]):
        check[i] = -1
        tr = tri[i]
        if tr < 0:
            patch[i] = -1
            continue
        # The record (patches.hit_table) of the covered texel of tr's chart under the hit.
        k = -1
        a = atlas_of[tr]
        if a >= 0:
            w = sizes[a, 0]
            x, y = pixel(u[i], v[i], atlas_uv[tr, 0, 0], atlas_uv[tr, 0, 1], atlas_uv[tr, 1, 0], atlas_uv[tr, 1, 1],
                          atlas_uv[tr, 2, 0], atlas_uv[tr, 2, 1], w, sizes[a, 1])
            k = offset[a] + y * w + x
            if pixels[k, 0] < 0 or pixels[k, 1] != tri_chart[tr]:
                k = -1
        if k >= 0:
            patch[i] = pixels[k, 2]
            if pixels[k, 3]:
                check[i] = pixels[k, 0]
        else:
            patch[i] = triangle_patch[tr]


@njit(**_OPTS)
def patch_origins(block, per, keys, jitter, pick, lo, hi, first, last, cum, order, sample_triangle,
                  sample_position, normals, offset, origin, ng):
    """`per` ray origins for each patch in block, spread over the patch's texels in proportion to
    their area: ray j of a patch takes area stratum rank[j] (a Fisher-Yates shuffle from keys
    (len(block), per), so that origin and direction strata are independent), jittered inside it,
    then one of the chosen texel's live sub-samples by pick (m,). cum: running texel area in the
    order `order` (texels sorted by patch); a patch's texels are order[first:last], its area
    interval [lo, hi). Origins are lifted by `offset` along the geometric normal."""
    slots = sample_triangle.shape[1]
    rank = np.empty(per, np.int64)
    for r in range(block.shape[0]):
        p = block[r]
        shuffle(rank, keys[r])
        f, l = first[p], last[p]
        for j in range(per):
            i = r * per + j
            target = lo[p] + (rank[j] + jitter[i]) / per * (hi[p] - lo[p])
            a, b = f, l  # first index in [f, l) with cum > target (searchsorted, side right)
            while a < b:
                mid = (a + b) // 2
                if cum[mid] > target:
                    b = mid
                else:
                    a = mid + 1
            texel = order[min(max(a, f), l - 1)]
            n_live = 0
            for s in range(slots):
                if sample_triangle[texel, s] >= 0:
                    n_live += 1
            want = min(int(pick[i] * n_live), n_live - 1)
            slot = 0
            for s in range(slots):
                if sample_triangle[texel, s] >= 0:
                    if want == 0:
                        slot = s
                        break
                    want -= 1
            tr = sample_triangle[texel, slot]
            for c in range(3):
                g = normals[tr, c]
                ng[i, c] = g
                origin[i, c] = sample_position[texel, slot, c] + g * offset


@njit(inline="always", **_OPTS)
def emitter_hit_weight(nx, ny, nz, dx, dy, dz, dist, ex, ey, ez, power, area, total, rays, samples):
    """emitter_hit_weight_shaded where the shading normal is the geometric one."""
    return emitter_hit_weight_shaded(nx, ny, nz, nx, ny, nz, dx, dy, dz, dist, ex, ey, ez, power, area, total, rays,
                                     samples)


@njit(inline="always", **_OPTS)
def emitter_hit_weight_shaded(nx, ny, nz, gx, gy, gz, dx, dy, dz, dist, ex, ey, ez, power, area, total, rays, samples):
    """Balance-heuristic MIS weight of a cosine gather ray (`rays` a texel, about the shading
    normal n, mirrored above the geometric normal g: density mirrored_cosine / pi) that met an
    emitter at distance dist, against `samples` next-event samples (emitters chosen by power, a
    point uniform in the triangle: pdf power / total / area in area measure)."""
    cos_r = max(mirrored_cosine(nx, ny, nz, gx, gy, gz, dx, dy, dz), 1e-12)
    cos_e = abs(ex * dx + ey * dy + ez * dz)
    p_solid = power / total / max(area, 1e-300) * dist * dist / max(cos_e, 1e-12)
    a = rays * cos_r / math.pi
    s = samples * p_solid
    return a / (a + s) if a + s > 0 else 0.0


@njit(**_OPTS)
def gather_hits(tri, front, dist, patch, ns, d, base, power, double_sided, areas, total, normals, le, rays,
                samples, sky, miss, kept, weight, contrib):
    """gather_hits_shaded for rays whose shading normal is the geometric one (ng = ns)."""
    gather_hits_shaded(tri, front, dist, patch, ns, ns, d, base, power, double_sided, areas, total, normals, le, rays,
                       samples, sky, miss, kept, weight, contrib)


@njit(**_OPTS)
def gather_hits_shaded(tri, front, dist, patch, ns, ng, d, base, power, double_sided, areas, total, normals, le, rays,
                       samples, sky, miss, kept, weight, contrib):
    """What each cosine gather ray brings back, given its hit (tri, front, dist) and the patch
    there (patch_of_hits):
    kept: the patch front met (the indirect light after the solve), `miss` for a ray that escaped,
    -1 for anything else (a back face, no patch);
    weight: for a ray that met an emitter's lit side, its balance-heuristic MIS weight (the ray's
    density mirrored_cosine / pi, from its shading and geometric normals ns, ng) against
    `samples` next-event samples a texel (emitters chosen by power, a point uniform in the
    triangle: pdf power / total / area in area measure), else 0;
    contrib (m, 3): weight x the emitter's mean radiance le[tri], or the uniform sky's radiance for
    a ray that escaped (cosine-weighted rays sample a uniform sky perfectly)."""
    for i in range(tri.shape[0]):
        tr = tri[i]
        weight[i] = 0.0
        if tr < 0:
            kept[i] = miss
            for c in range(3):
                contrib[i, c] = sky[c]
            continue
        kept[i] = patch[i] if (front[i] and patch[i] >= 0) else -1
        for c in range(3):
            contrib[i, c] = 0.0
        if total <= 0:
            continue
        b = base[tr]
        if power[b] <= 0 or not (front[i] or double_sided[b]):
            continue
        w = emitter_hit_weight_shaded(ns[i, 0], ns[i, 1], ns[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], d[i, 0], d[i, 1],
                                       d[i, 2], dist[i], normals[tr, 0], normals[tr, 1], normals[tr, 2], power[b], areas[b],
                                       total, rays, samples)
        weight[i] = w
        for c in range(3):
            contrib[i, c] = le[tr, c] * w


@njit(**_OPTS)
def emitter_samples(origin, ns, ng, jitter, per, cdf, positions, normals, double_sided, power, total, areas,
                    offset, rays, direction, dist, bary, tri, factor):
    """Next-event samples toward emitters, `per` a texel (ray i in stratum i % per of a sqrt(per)
    grid when per is a square, else 1D strata in u1), jitter (m, 2) uniform numbers: u1 picks an
    emissive triangle by power (cdf (n,)), its position inside the triangle's cdf interval and u2
    a point uniform in it. Outputs: direction (m, 3) unit and dist (m,) to the point, bary (m, 3)
    and tri (m,) of the point, and factor (m,) = MIS weight x c / (pi p_solid) (balance
    heuristic against `rays` cosine gather rays), c the cosine rays' mirrored_cosine (the shading
    cosine where ns = ng), 0 where the point is behind the receiver or the
    emitter, or closer than 4 offsets; the caller multiplies by the light that arrives."""
    side = int(round(math.sqrt(per)))
    n = cdf.shape[0]
    for i in range(origin.shape[0]):
        u1, u2 = _stratum(i % per, per, side, jitter[i, 0], jitter[i, 1])
        a, b = 0, n  # first cdf entry > u1 (searchsorted, side right)
        while a < b:
            mid = (a + b) // 2
            if cdf[mid] > u1:
                b = mid
            else:
                a = mid + 1
        t = min(a, n - 1)
        lo = cdf[t - 1] if t > 0 else 0.0
        s = min(max((u1 - lo) / max(cdf[t] - lo, 1e-300), 0.0), 1.0)
        sa = math.sqrt(s)
        b0, b1, b2 = 1.0 - sa, sa * (1.0 - u2), sa * u2
        tri[i] = t
        bary[i, 0], bary[i, 1], bary[i, 2] = b0, b1, b2
        wx = b0 * positions[t, 0, 0] + b1 * positions[t, 1, 0] + b2 * positions[t, 2, 0] - origin[i, 0]
        wy = b0 * positions[t, 0, 1] + b1 * positions[t, 1, 1] + b2 * positions[t, 2, 1] - origin[i, 1]
        wz = b0 * positions[t, 0, 2] + b1 * positions[t, 1, 2] + b2 * positions[t, 2, 2] - origin[i, 2]
        d2 = wx * wx + wy * wy + wz * wz
        d = math.sqrt(d2)
        inv = 1.0 / max(d, 1e-300)
        lx, ly, lz = wx * inv, wy * inv, wz * inv
        direction[i, 0], direction[i, 1], direction[i, 2] = lx, ly, lz
        dist[i] = d
        cos_r = ns[i, 0] * lx + ns[i, 1] * ly + ns[i, 2] * lz
        cos_e = -(normals[t, 0] * lx + normals[t, 1] * ly + normals[t, 2] * lz)
        if double_sided[t]:
            cos_e = abs(cos_e)
        cos_g = ng[i, 0] * lx + ng[i, 1] * ly + ng[i, 2] * lz
        if cos_g > 0:  # the cosine rays' density (mirrored_cosine): the integrand both estimators share
            cos_r = max(cos_r, 0.0) + max(cos_r - 2.0 * cos_g * (ns[i, 0] * ng[i, 0] + ns[i, 1] * ng[i, 1]
                                                                  + ns[i, 2] * ng[i, 2]), 0.0)
        if cos_r <= 0 or cos_e <= 0 or cos_g <= 0 or d <= 4 * offset:
            factor[i] = 0.0
            continue
        p_solid = power[t] / total / max(areas[t], 1e-300) * d2 / cos_e
        x = per * p_solid
        y = rays * cos_r / math.pi
        w = x / (x + y) if x + y > 0 else 0.0
        factor[i] = w * cos_r / (math.pi * p_solid)


@njit(**_OPTS)
def sight_lines(points, texel, tri, sample_triangle, sample_position, normals, offset, start, way, length):
    """For hit points (k, 3) on triangles tri (k,), on texels texel (k,) near other geometry: the
    segment from the point (lifted off its triangle) to the texel's nearest live sub-sample
    (lifted off its own triangle). Outputs (k, 3) start and way (the segment's vector) and (k,)
    length."""
    slots = sample_triangle.shape[1]
    for j in range(points.shape[0]):
        tx = texel[j]
        h0, h1, h2 = points[j, 0], points[j, 1], points[j, 2]
        best, best_d2 = 0, np.inf
        for s in range(slots):
            if sample_triangle[tx, s] < 0:
                continue
            e0 = sample_position[tx, s, 0] - h0
            e1 = sample_position[tx, s, 1] - h1
            e2 = sample_position[tx, s, 2] - h2
            d2 = e0 * e0 + e1 * e1 + e2 * e2
            if d2 < best_d2:
                best, best_d2 = s, d2
        st = sample_triangle[tx, best]
        ht = tri[j]
        a0 = h0 + normals[ht, 0] * offset
        a1 = h1 + normals[ht, 1] * offset
        a2 = h2 + normals[ht, 2] * offset
        w0 = sample_position[tx, best, 0] + normals[st, 0] * offset - a0
        w1 = sample_position[tx, best, 1] + normals[st, 1] * offset - a1
        w2 = sample_position[tx, best, 2] + normals[st, 2] * offset - a2
        start[j, 0], start[j, 1], start[j, 2] = a0, a1, a2
        way[j, 0], way[j, 1], way[j, 2] = w0, w1, w2
        length[j] = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


@njit(**_OPTS)
def accumulate_rows(rows, per, col, weight, ok, q, indptr, indices, data):
    """Rows of a sparse matrix from `per` consecutive rays a row: the weights of a row's rays that
    are ok, summed per column (in ray order), columns sorted. Outputs CSR parts: indptr
    (rows + 1,), indices and data (at least the rays' count); returns the non-zeros."""
    acc = np.zeros(q)
    seen = np.full(q, -1, np.int64)
    touched = np.empty(per, np.int64)
    nnz = 0
    indptr[0] = 0
    for r in range(rows):
        k = 0
        for i in range(r * per, (r + 1) * per):
            if not ok[i]:
                continue
            c = col[i]
            if seen[c] != r:
                seen[c] = r
                acc[c] = 0.0
                touched[k] = c
                k += 1
            acc[c] += weight[i]
        cols = np.sort(touched[:k])
        for c in cols:
            indices[nnz] = c
            data[nnz] = acc[c]
            nnz += 1
        indptr[r + 1] = nnz
    return nnz


"""Compiled texel-space loops (numba) for rasterisation and the texel stage: conservative
coverage (triangle/box overlap), barycentrics, sub-sample slots, sample points and probe
directions. Coordinates are in texels (rays.raster). Like rays.kernels, each releases the GIL
and is cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lightbake.rays.kernels import _OPTS


@njit(inline="always", **_OPTS)
def _touches(t0x, t0y, t1x, t1y, t2x, t2y, lo0, lo1):
    """Does the triangle (t0, t1, t2) touch the texel square [lo0, lo0+1) x [lo1, lo1+1)? The
    separating-axis test of raster.overlaps_box (meets_box). Scalars only (see pixel)."""
    return meets_box(t0x, t0y, t1x, t1y, t2x, t2y, lo0, lo1, lo0 + 1.0, lo1 + 1.0)


@njit(inline="always", **_OPTS)
def meets_box(t0x, t0y, t1x, t1y, t2x, t2y, lo0, lo1, hi0, hi1):
    """Does the triangle (t0, t1, t2) meet the closed box [lo0, hi0] x [lo1, hi1]? The
    separating-axis test: the two box axes, then the three edge normals (a degenerate triangle
    has no separating edge normal of its own). Scalars only."""
    if not (max(t0x, t1x, t2x) >= lo0 and max(t0y, t1y, t2y) >= lo1
            and min(t0x, t1x, t2x) <= hi0 and min(t0y, t1y, t2y) <= hi1):
        return False
    for k in range(3):
        if k == 0:
            ax, ay, bx, by, cx, cy = t0x, t0y, t1x, t1y, t2x, t2y
        elif k == 1:
            ax, ay, bx, by, cx, cy = t1x, t1y, t2x, t2y, t0x, t0y
        else:
            ax, ay, bx, by, cx, cy = t2x, t2y, t0x, t0y, t1x, t1y
        nx, ny = by - ay, ax - bx
        side = (cx - ax) * nx + (cy - ay) * ny
        if side == 0:
            continue
        p0 = (lo0 - ax) * nx + (lo1 - ay) * ny
        p1 = (hi0 - ax) * nx + (lo1 - ay) * ny
        p2 = (hi0 - ax) * nx + (hi1 - ay) * ny
        p3 = (lo0 - ax) * nx + (hi1 - ay) * ny
        if side >= 0:
            sep = p0 < 0 and p1 < 0 and p2 < 0 and p3 < 0
        else:
            sep = p0 > 0 and p1 > 0 and p2 > 0 and p3 > 0
        if sep:
            return False
    return True


@njit(**_OPTS)
def overlaps_box(tri_px, x, y, out):
    """Conservative coverage: does triangle tri_px[i] (m, 3, 2) touch the texel square [x, x+1) x
    [y, y+1)? (_touches)."""
    for i in range(tri_px.shape[0]):
        out[i] = _touches(tri_px[i, 0, 0], tri_px[i, 0, 1], tri_px[i, 1, 0], tri_px[i, 1, 1], tri_px[i, 2, 0],
                          tri_px[i, 2, 1], np.float64(x[i]), np.float64(y[i]))


@njit(**_OPTS)
def covering_pairs(tri_px, lo, hi, tri_out, x_out, y_out):
    """The (triangle, texel) pairs of raster.candidates that pass _touches, in the same order
    (triangles in turn, each box row by row): tri_px (n, 3, 2), each triangle's texel box lo, hi
    (n, 2) inclusive; outputs at least as long as the boxes' texels. Returns the pairs kept."""
    m = 0
    for i in range(tri_px.shape[0]):
        t0x, t0y, t1x, t1y = tri_px[i, 0, 0], tri_px[i, 0, 1], tri_px[i, 1, 0], tri_px[i, 1, 1]
        t2x, t2y = tri_px[i, 2, 0], tri_px[i, 2, 1]
        for yy in range(lo[i, 1], hi[i, 1] + 1):
            for xx in range(lo[i, 0], hi[i, 0] + 1):
                if _touches(t0x, t0y, t1x, t1y, t2x, t2y, np.float64(xx), np.float64(yy)):
                    tri_out[m], x_out[m], y_out[m] = i, xx, yy
                    m += 1
    return m


@njit(inline="always", **_OPTS)
def _edges(ax, ay, bx, by, cx, cy):
    """A 2D triangle's edge vectors from corner a and 1 / their determinant (NaN for zero area)."""
    e1x, e1y = bx - ax, by - ay
    e2x, e2y = cx - ax, cy - ay
    det = e1x * e2y - e1y * e2x
    return e1x, e1y, e2x, e2y, (1.0 / det if det != 0 else np.nan)


@njit(inline="always", **_OPTS)
def _bary(px, py, ax, ay, e1x, e1y, e2x, e2y, inv):
    """Barycentric coordinates of point p in the triangle of corner a and edges e1, e2 (_edges)."""
    dx, dy = px - ax, py - ay
    l1 = (dx * e2y - dy * e2x) * inv
    l2 = (e1x * dy - e1y * dx) * inv
    return 1.0 - l1 - l2, l1, l2


@njit(**_OPTS)
def barycentric(tri_px, points, out):
    """Barycentric coordinates out (m, k, 3) of points (m, k, 2) in triangles tri_px (m, 3, 2)
    (raster.barycentric): NaN for a triangle of zero area."""
    for i in range(tri_px.shape[0]):
        ax, ay = tri_px[i, 0, 0], tri_px[i, 0, 1]
        e1x, e1y, e2x, e2y, inv = _edges(ax, ay, tri_px[i, 1, 0], tri_px[i, 1, 1], tri_px[i, 2, 0], tri_px[i, 2, 1])
        for j in range(points.shape[1]):
            out[i, j, 0], out[i, j, 1], out[i, j, 2] = _bary(points[i, j, 0], points[i, j, 1], ax, ay, e1x, e1y,
                                                             e2x, e2y, inv)


@njit(**_OPTS)
def probe_directions(n, rot, count, tilt, out):
    """count directions (m, count, 3) about unit normals n (m, 3): evenly spaced in azimuth from
    rot (m,) radians in Duff et al.'s tangent frame, tilted up from the tangent plane by tilt
    radians. Two trig calls a point: the azimuth steps by a fixed rotation."""
    ct, st = math.cos(tilt), math.sin(tilt)
    cs, ss = math.cos(2 * math.pi / count), math.sin(2 * math.pi / count)
    for i in range(n.shape[0]):
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        s = 1.0 if nz >= 0 else -1.0
        a = -1.0 / (s + nz)
        b = nx * ny * a
        t1x, t1y, t1z = 1.0 + s * nx * nx * a, s * b, -s * nx
        t2x, t2y, t2z = b, s + ny * ny * a, -ny
        c, sn = math.cos(rot[i]), math.sin(rot[i])
        for k in range(count):
            out[i, k, 0] = (c * t1x + sn * t2x) * ct + nx * st
            out[i, k, 1] = (c * t1y + sn * t2y) * ct + ny * st
            out[i, k, 2] = (c * t1z + sn * t2z) * ct + nz * st
            c, sn = c * cs - sn * ss, sn * cs + c * ss


@njit(**_OPTS)
def sub_samples(tri_px, which, x, y, sub, eps, bary, inside, count):
    """For (triangle, texel) pairs: the barycentrics (m, S, 3) of the texel's sub-samples
    (x, y) + sub (S, 2) in the triangle tri_px[which] (tri_px (n, 3, 2), which (m,)) (raster.barycentric's
    arithmetic: NaN for a triangle of zero area), whether each lies inside (every coordinate >= -eps,
    finite), and how many do (m,)."""
    for i in range(which.shape[0]):
        w = which[i]
        ax, ay = tri_px[w, 0, 0], tri_px[w, 0, 1]
        e1x, e1y, e2x, e2y, inv = _edges(ax, ay, tri_px[w, 1, 0], tri_px[w, 1, 1], tri_px[w, 2, 0], tri_px[w, 2, 1])
        n = 0
        for j in range(sub.shape[0]):
            l0, l1, l2 = _bary(x[i] + sub[j, 0], y[i] + sub[j, 1], ax, ay, e1x, e1y, e2x, e2y, inv)
            bary[i, j, 0], bary[i, j, 1], bary[i, j, 2] = l0, l1, l2
            ok = l0 >= -eps and l1 >= -eps and l2 >= -eps  # False for NaN
            inside[i, j] = ok
            n += ok
        count[i] = n


@njit(**_OPTS)
def assign_slots(order, texel_of_pair, inside, same_chart, tri, bary, slot_tri, slot_bary):
    """Sub-sample s of a texel goes to the first pair, in `order`, of the texel's owner chart whose
    triangle holds it. slot_tri (t, S) starts at -1."""
    for p in order:
        if not same_chart[p]:
            continue
        t = texel_of_pair[p]
        for s in range(inside.shape[1]):
            if inside[p, s] and slot_tri[t, s] < 0:
                slot_tri[t, s] = tri[p]
                for c in range(3):
                    slot_bary[t, s, c] = bary[p, s, c]


@njit(**_OPTS)
def sample_points(slot_tri, slot_bary, positions, normals, geometric_normals, pos, nrm):
    """World positions (t, S, 3) and unit shading normals (t, S, 3) of texel sub-samples at
    barycentrics slot_bary of triangles slot_tri (t, S) (-1: empty slot, NaN position and zero
    normal); a shading normal that interpolates to (near) zero falls back to the geometric one."""
    for i in range(slot_tri.shape[0]):
        for j in range(slot_tri.shape[1]):
            tr = slot_tri[i, j]
            if tr < 0:
                for c in range(3):
                    pos[i, j, c] = np.nan
                    nrm[i, j, c] = 0.0
                continue
            b0, b1, b2 = slot_bary[i, j, 0], slot_bary[i, j, 1], slot_bary[i, j, 2]
            for c in range(3):
                pos[i, j, c] = b0 * positions[tr, 0, c] + b1 * positions[tr, 1, c] + b2 * positions[tr, 2, c]
            n0 = b0 * np.float64(normals[tr, 0, 0]) + b1 * np.float64(normals[tr, 1, 0]) + b2 * np.float64(normals[tr, 2, 0])
            n1 = b0 * np.float64(normals[tr, 0, 1]) + b1 * np.float64(normals[tr, 1, 1]) + b2 * np.float64(normals[tr, 2, 1])
            n2 = b0 * np.float64(normals[tr, 0, 2]) + b1 * np.float64(normals[tr, 1, 2]) + b2 * np.float64(normals[tr, 2, 2])
            n = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if n > 1e-9:
                nrm[i, j, 0], nrm[i, j, 1], nrm[i, j, 2] = n0 / n, n1 / n, n2 / n
            else:
                for c in range(3):
                    nrm[i, j, c] = np.float64(geometric_normals[tr, c])


@njit(inline="always", **_OPTS)
def _clip(tri_px, w, x0, y0, a, b):
    """Triangle tri_px[w] clipped to the texel square [x0, x0+1] x [y0, y0+1] (Sutherland-Hodgman,
    the square's four sides in turn; a convex polygon clipped by four half-planes has at most 7
    corners): its corners into a, how many returned."""
    n = 3
    for k in range(3):
        a[k, 0], a[k, 1] = tri_px[w, k, 0], tri_px[w, k, 1]
    for side in range(4):
        axis = side // 2
        bound = (x0 if axis == 0 else y0) + (side % 2)
        sign = 1.0 if side % 2 == 0 else -1.0  # keep sign * (p[axis] - bound) >= 0
        m = 0
        for k in range(n):
            px, py = a[k, 0], a[k, 1]
            qx, qy = a[(k + 1) % n, 0], a[(k + 1) % n, 1]
            dp = sign * ((px if axis == 0 else py) - bound)
            dq = sign * ((qx if axis == 0 else qy) - bound)
            if dp >= 0:
                b[m, 0], b[m, 1] = px, py
                m += 1
            if (dp >= 0) != (dq >= 0):
                t = dp / (dp - dq)
                b[m, 0], b[m, 1] = px + t * (qx - px), py + t * (qy - py)
                m += 1
        n = m
        for k in range(n):
            a[k, 0], a[k, 1] = b[k, 0], b[k, 1]
        if n == 0:
            break
    return n


@njit(**_OPTS)
def clipped_areas(tri_px, which, x, y, out):
    """For (triangle, texel) pairs: the area (m,) in texels^2 of triangle tri_px[which] (tri_px
    (n, 3, 2), which (m,)) inside the texel square [x, x+1] x [y, y+1] (x, y (m,) float64): the
    triangle clipped to the square (_clip), then the shoelace formula."""
    a = np.empty((10, 2))
    b = np.empty((10, 2))
    for i in range(which.shape[0]):
        n = _clip(tri_px, which[i], x[i], y[i], a, b)
        s = 0.0
        for k in range(n):
            s += a[k, 0] * a[(k + 1) % n, 1] - a[(k + 1) % n, 0] * a[k, 1]
        out[i] = 0.5 * abs(s)


@njit(**_OPTS)
def clipped_centroids(tri_px, which, x, y, out):
    """For (triangle, texel) pairs: the centroid (m, 2) of triangle tri_px[which] inside the
    texel square [x, x+1] x [y, y+1] (_clip); the mean of the clipped corners where that has no
    area (a contact along an edge or at a corner), the square's centre where nothing is left."""
    a = np.empty((10, 2))
    b = np.empty((10, 2))
    for i in range(which.shape[0]):
        n = _clip(tri_px, which[i], x[i], y[i], a, b)
        s, cx, cy, mx, my = 0.0, 0.0, 0.0, 0.0, 0.0
        for k in range(n):
            c = a[k, 0] * a[(k + 1) % n, 1] - a[(k + 1) % n, 0] * a[k, 1]
            s += c
            cx += (a[k, 0] + a[(k + 1) % n, 0]) * c
            cy += (a[k, 1] + a[(k + 1) % n, 1]) * c
            mx += a[k, 0]
            my += a[k, 1]
        if abs(s) > 1e-12:
            out[i, 0], out[i, 1] = cx / (3.0 * s), cy / (3.0 * s)
        elif n > 0:
            out[i, 0], out[i, 1] = mx / n, my / n
        else:
            out[i, 0], out[i, 1] = x[i] + 0.5, y[i] + 0.5

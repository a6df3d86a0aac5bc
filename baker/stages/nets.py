"""Nets: xatlas's charts of one mesh joined along shared edges by rigid unfolding (part of the
unwrap stage, issue 26).

xatlas grows no chart across a hard edge, so a box comes out as six charts and a capped cylinder
as three, each paying its own ring of bilinear footprint and padding. Joining two charts along an
edge they share in 3D, the second turned (or mirrored) rigidly about the first so that the edge's
two copies coincide, costs no stretch at all: every triangle keeps its uv area and shape (the
edge's two copies must have the same length within `LENGTH_TOLERANCE`). A box's six faces
become a net (a cross or a strip), a cylinder's caps hang off its side. The join is refused where
it would make the chart overlap itself, or bring two of its triangles that share no point in 3D
closer in uv than `clearance` (bilinear filtering would read one's light into the other).

Joined edges are no longer seams; the texels beside a joined crease read both faces' light
within half a texel of it (docs/design.md, "Packing").
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

from lightbake.core.rows import unique_rows

log = logging.getLogger(__name__)
LENGTH_TOLERANCE = 0.02  # relative difference of an edge's two uv lengths up to which charts are joined
PAIRS_AT_MOST = 4_000_000  # triangle pairs compared for one join at most (two big charts stay apart)
CLEARANCE = 3.0 * np.sqrt(2.0)  # texels between parts of one net that share no 3D point (merge; docs/design.md)
MARGIN = 3.0  # texels a packed chart takes beyond its box (texel alignment and padding 1 a side); -1: no footprint test
NEAR = True  # parts of a net as near in 3D as in uv, facing the same way, need no clearance (merge)
SAVING = 0.05  # share of the two nets' footprints apart a join must save (with margin >= 0; docs/design.md)
GROWTH_MARGIN = 1.25  # the fit's density may fall this far under its model's first estimate of it (the clearance's floor)
REFITS = 2  # nets made again, with a lower floor, at most this often when the unwrap's fit falls under it
_OPTS = dict(nogil=True, cache=True, error_model="numpy")


def charts_of(atlas, inputs: list, density: float, for_merge: bool = True) -> list:
    """xatlas's charts of each mesh of atlas (inputs: (add_mesh, unwrap.chart_input's arguments)
    in the order of its meshes), for merge: (uv (v, 2) in texels of this packing, faces (t, 3),
    chart (t,), weld (v,), positions (v, 3) in the same texels) per mesh. for_merge False: the uv
    and faces alone (the rest None), for join without nets."""
    size = np.array([atlas.width, atlas.height], np.float64)
    out = []
    for m, (_, args) in enumerate(inputs):
        vmap, faces, uvs = atlas[m]
        if not for_merge:
            out.append((uvs.astype(np.float64) * size, faces.astype(np.int64), None, None, None))
            continue
        _, chart_of_vertex = atlas.get_mesh_vertex_assignment(m)
        faces = faces.astype(np.int64)
        vmap = vmap.astype(np.int64)
        chart = chart_of_vertex.astype(np.int64)
        chart = np.where(chart == 0xFFFFFFFF, -1, chart)[faces[:, 0]] if len(faces) else np.zeros(0, np.int64)
        positions = np.asarray(args[0], np.float64)[vmap] * density
        out.append((uvs.astype(np.float64) * size, faces, chart, weld_ids(args[0])[vmap], positions))
    return out


def join(inputs: list, charted: list, density: float, floor: float | None) -> bool:
    """inputs (the unwrap's, one per mesh) replaced by charts_of's charts as UV meshes in units of
    the scene's diagonal, joined into nets (merge, with CLEARANCE and MARGIN texels at `floor`
    times density, the least density the packing will be fitted to; None: as they are). Returns
    True (the inputs are UV meshes)."""
    inputs.clear()
    stats = np.zeros(6, np.int64)
    clearance = CLEARANCE / floor if floor else 0.0
    for uv, faces, chart, weld, positions in charted:
        if floor is not None:
            uv, faces, _, counts = merge(uv, faces, chart, weld, clearance, positions if NEAR else None,
                                         MARGIN / floor if MARGIN >= 0 else -1.0)
            stats += counts
        inputs.append(("add_uv_mesh", (np.ascontiguousarray(uv / density, np.float32),
                                       np.ascontiguousarray(faces, np.uint32))))
    if floor is not None:
        log.info("unwrap: %d joins of xatlas's charts into nets (clearance %.3g texels of the first packing; refused: "
                 "%d footprint, %d lengths, %d overlaps, %d clearance)", stats[5], clearance, stats[0], stats[1],
                 stats[3], stats[4])
    return True


def patch_groups(chart: np.ndarray, before: np.ndarray) -> np.ndarray:
    """(n,) int32 Atlas.patch_group: each triangle's chart (n,) where that chart holds one chart of
    before (n,) (each triangle's xatlas chart before the joins, numbered per mesh, -1: none; a chart
    lies in one mesh), else an id per chart it held, numbered from above every chart id (a net's
    pieces, which the patches keep apart: a patch never spans a joined crease); -1 where chart is -1."""
    group = np.asarray(chart, np.int32).copy()
    live = np.flatnonzero(group >= 0)
    if len(live) == 0:
        return group
    pairs, inverse = np.unique(np.stack([group[live], np.asarray(before)[live]], 1).astype(np.int64), axis=0,
                               return_inverse=True)
    joined = np.bincount(pairs[:, 0])[pairs[:, 0]] > 1
    ids = np.where(joined, int(group.max()) + np.cumsum(joined), pairs[:, 0])
    group[live] = ids[inverse.reshape(-1)].astype(np.int32)
    return group


def weld_ids(positions: np.ndarray) -> np.ndarray:
    """(v,) int64 an id per distinct 3D position of positions (v, 3): positions within 2^-22 of the
    mesh's diagonal are one (unwrap.chart_input's hard-angle normals and the nets' shared edges)."""
    v = np.asarray(positions, np.float64)
    if len(v) == 0:
        return np.zeros(0, np.int64)
    lo, hi = v.min(0), v.max(0)
    d = float(np.linalg.norm(hi - lo)) or 1.0
    _, weld = unique_rows(np.round((v - lo) / d * (1 << 22)).astype(np.int64), return_inverse=True)
    return weld.reshape(-1).astype(np.int64)


def merge(uv: np.ndarray, faces: np.ndarray, chart: np.ndarray, weld: np.ndarray, clearance: float,
          positions: np.ndarray | None = None, margin: float = -1.0):
    """Charts of one mesh joined into nets.

    uv: (v, 2) float64, every chart at the same density (texels of a packing); faces: (t, 3) int
    into uv; chart: (t,) int, each face's chart (-1: none, left alone); weld: (v,) int, an id of
    each vertex's 3D position (vertices at one position share it); clearance: uv distance (same
    units) that two triangles of one net keep between them unless they share a 3D position or,
    with positions (v, 3) float64 given in the units of uv (the mesh at the packing's density),
    are as close in 3D (a vertex of each within clearance) and face the same way (normals at most
    90 degrees apart): bilinear filtering then mixes light of points no further apart on the
    surface than it does inside any chart, and never that of a thin part's two sides. margin >= 0
    (uv units): a join is made only where the net's bounding box grown by margin is smaller by
    SAVING than the two nets' so grown, apart (what a packer of boxes with a ring of margin
    spends; joining big charts saves little ring and leaves the packer coarser pieces).
    Returns (uv (v', 2) float64, faces (t, 3) int64, chart (t,) int64 renumbered 0..c'-1 with -1
    kept, (6,) int64 counts of the candidate edges refused for: too many triangle pairs or a
    larger footprint, lengths,
    a degenerate face, overlap, clearance; and of the joins made): the faces in the same order;
    the vertices of a joined edge's two copies are one vertex."""
    uv = np.array(uv, np.float64)
    faces = np.asarray(faces, np.int64)
    chart = np.asarray(chart, np.int64)
    weld = np.asarray(weld, np.int64)
    t = len(faces)
    live = chart >= 0
    if t == 0 or live.sum() == 0:
        return uv, faces.copy(), chart.copy(), np.zeros(6, np.int64)
    # Each vertex must lie in one chart (xatlas's output does): else nothing is joined.
    vchart = np.full(len(uv), -1, np.int64)
    vchart[faces[live].reshape(-1)] = np.repeat(chart[live], 3)
    if (vchart[faces[live].reshape(-1)] != np.repeat(chart[live], 3)).any():
        return uv, faces.copy(), chart.copy(), np.zeros(6, np.int64)
    _, dense = np.unique(chart[live], return_inverse=True)
    chart = chart.copy()
    chart[live] = dense.reshape(-1)
    candidates = _candidates(uv, faces, chart, weld)
    if len(candidates) == 0:
        return uv, faces.copy(), chart.copy(), np.zeros(6, np.int64)
    n_charts = int(chart.max()) + 1
    near = positions is not None
    pos = np.ascontiguousarray(positions, np.float64) if near else np.zeros((len(uv), 3))
    remap, group, stats = _join(uv, faces, chart, weld, candidates, n_charts, float(clearance), LENGTH_TOLERANCE,
                                PAIRS_AT_MOST, pos, near, float(margin), SAVING)
    out_faces = remap[faces]
    out_chart = np.where(live, group[np.maximum(chart, 0)], -1)
    _, renumbered = np.unique(out_chart[live], return_inverse=True)
    out_chart[live] = renumbered.reshape(-1)
    _lay_apart(uv, out_faces, out_chart)
    return uv, out_faces, out_chart, stats


def _lay_apart(uv, faces, chart):
    """Translate each chart (in place) into a cell of its own, twice its size, on shelves.
    xatlas's UV-mesh charting joins faces that meet in uv whatever their indices, so a moved
    part left lying over another chart would be packed with it as one (measured: the helmet
    stand-in's 664 nets came back as 649 charts, and bilinear lookups read texels 61 texels away
    in 3D)."""
    live = chart >= 0
    if not live.any():
        return
    n = int(chart.max()) + 1
    corner_chart = np.repeat(chart[live], 3)
    corners = faces[live].reshape(-1)
    lo = np.full((n, 2), np.inf)
    hi = np.full((n, 2), -np.inf)
    np.minimum.at(lo, corner_chart, uv[corners])
    np.maximum.at(hi, corner_chart, uv[corners])
    cell = np.maximum(hi - lo, 0.0) * 2.0 + 1.0
    width = float(np.sqrt((cell[:, 0] * cell[:, 1]).sum())) + float(cell[:, 0].max())
    start = np.zeros((n, 2))
    x = y = row = 0.0
    for c in range(n):  # shelves of at most `width`: coordinates stay near the charts' own scale
        if x + cell[c, 0] > width:
            x, y, row = 0.0, y + row, 0.0
        start[c] = x, y
        x += cell[c, 0]
        row = max(row, cell[c, 1])
    offset = start - lo
    vertex_chart = np.full(len(uv), -1, np.int64)
    vertex_chart[corners] = corner_chart
    moved = vertex_chart >= 0
    uv[moved] += offset[vertex_chart[moved]]


def _candidates(uv, faces, chart, weld) -> np.ndarray:
    """(k, 6) int64 rows (face 1, face 2, vertex of face 1 at edge end a, at b, vertex of face 2 at
    a, at b) for each manifold edge between two charts, the longest (in uv) first."""
    t = len(faces)
    va = faces[:, [0, 1, 2]].reshape(-1)
    vb = faces[:, [1, 2, 0]].reshape(-1)
    face = np.repeat(np.arange(t), 3)
    wa, wb = weld[va], weld[vb]
    lo, hi = np.minimum(wa, wb), np.maximum(wa, wb)
    keep = (chart[face] >= 0) & (lo != hi)
    lo, hi, va, vb, face, wa = lo[keep], hi[keep], va[keep], vb[keep], face[keep], wa[keep]
    order = np.lexsort((hi, lo))
    lo, hi, va, vb, face, wa = lo[order], hi[order], va[order], vb[order], face[order], wa[order]
    same = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    start = np.r_[True, ~same]
    run = np.cumsum(start) - 1
    count = np.bincount(run)
    first = np.flatnonzero(start)
    pair = first[count == 2]  # edges of exactly two faces (manifold)
    i, j = pair, pair + 1
    across = chart[face[i]] != chart[face[j]]
    i, j = i[across], j[across]
    # vertices of face j in the order of face i's edge ends (a = the lower weld of the two)
    ja = np.where(wa[j] == wa[i], va[j], vb[j])
    jb = np.where(wa[j] == wa[i], vb[j], va[j])
    rows = np.stack([face[i], face[j], va[i], vb[i], ja, jb], 1).astype(np.int64)
    length = np.linalg.norm(uv[rows[:, 3]] - uv[rows[:, 2]], axis=1)
    return rows[np.argsort(-length, kind="stable")]


@njit(**_OPTS)
def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@njit(**_OPTS)
def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


@njit(**_OPTS)
def _segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    s = 0.0
    if dd > 0:
        s = ((px - ax) * dx + (py - ay) * dy) / dd
        s = min(max(s, 0.0), 1.0)
    ex, ey = px - (ax + s * dx), py - (ay + s * dy)
    return np.sqrt(ex * ex + ey * ey)


@njit(**_OPTS)
def _separated(a, b, eps):
    """Whether triangles a, b (3, 2) have disjoint interiors (some edge's normal separates them,
    touching within eps allowed)."""
    for k in range(6):
        t = a if k < 3 else b
        i = k % 3
        j = (i + 1) % 3
        nx, ny = t[i, 1] - t[j, 1], t[j, 0] - t[i, 0]
        norm = np.sqrt(nx * nx + ny * ny)
        if norm <= 0:
            continue
        nx /= norm
        ny /= norm
        amin, amax, bmin, bmax = np.inf, -np.inf, np.inf, -np.inf
        for m in range(3):
            pa = a[m, 0] * nx + a[m, 1] * ny
            pb = b[m, 0] * nx + b[m, 1] * ny
            amin, amax = min(amin, pa), max(amax, pa)
            bmin, bmax = min(bmin, pb), max(bmax, pb)
        if amax <= bmin + eps or bmax <= amin + eps:
            return True
    return False


@njit(**_OPTS)
def _distance(a, b):
    """Least distance between triangles a, b (3, 2) that do not overlap."""
    d = np.inf
    for m in range(3):
        for k in range(3):
            k2 = (k + 1) % 3
            d = min(d, _segment_distance(a[m, 0], a[m, 1], b[k, 0], b[k, 1], b[k2, 0], b[k2, 1]))
            d = min(d, _segment_distance(b[m, 0], b[m, 1], a[k, 0], a[k, 1], a[k2, 0], a[k2, 1]))
    return d


@njit(**_OPTS)
def _near_in_3d(pos, fa, fb, clearance):
    """Whether faces fa, fb (3,) over pos (v, 3) have a vertex each within clearance and normals
    at most 90 degrees apart."""
    na = np.cross(pos[fa[1]] - pos[fa[0]], pos[fa[2]] - pos[fa[0]])
    nb = np.cross(pos[fb[1]] - pos[fb[0]], pos[fb[2]] - pos[fb[0]])
    if na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2] < 0:
        return False
    c2 = clearance * clearance
    for i in range(3):
        for j in range(3):
            d = pos[fa[i]] - pos[fb[j]]
            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= c2:
                return True
    return False


@njit(**_OPTS)
def _chart_lists(uv, faces, chart, n_charts):
    """Linked lists of each chart's faces (head, tail, next, count) and vertices (head, tail,
    next), and each chart's uv bounding box (n_charts, 4): lo x, lo y, hi x, hi y."""
    nv = uv.shape[0]
    t = faces.shape[0]
    fhead = np.full(n_charts, -1, np.int64)
    ftail = np.full(n_charts, -1, np.int64)
    fnext = np.full(t, -1, np.int64)
    fcount = np.zeros(n_charts, np.int64)
    for f in range(t - 1, -1, -1):
        c = chart[f]
        if c < 0:
            continue
        if fhead[c] < 0:
            ftail[c] = f
        fnext[f] = fhead[c]
        fhead[c] = f
        fcount[c] += 1
    vhead = np.full(n_charts, -1, np.int64)
    vtail = np.full(n_charts, -1, np.int64)
    vnext = np.full(nv, -1, np.int64)
    seen = np.zeros(nv, np.bool_)
    box = np.empty((n_charts, 4))  # each net's uv bounding box (lo x, lo y, hi x, hi y) in its frame
    box[:, 0] = np.inf
    box[:, 1] = np.inf
    box[:, 2] = -np.inf
    box[:, 3] = -np.inf
    for f in range(t):
        c = chart[f]
        if c < 0:
            continue
        for m in range(3):
            v = faces[f, m]
            box[c, 0], box[c, 1] = min(box[c, 0], uv[v, 0]), min(box[c, 1], uv[v, 1])
            box[c, 2], box[c, 3] = max(box[c, 2], uv[v, 0]), max(box[c, 3], uv[v, 1])
            if seen[v]:
                continue
            seen[v] = True
            if vhead[c] < 0:
                vhead[c] = v
            else:
                vnext[vtail[c]] = v
            vtail[c] = v
    return fhead, ftail, fnext, fcount, vhead, vtail, vnext, box


@njit(**_OPTS)
def _unfold(uv, moved, faces, remap, vhead, vnext, g2, f1, f2, p0, p1, q0, q1, L, M):
    """Net g2 (vertices from vhead, vnext) turned rigidly, and mirrored where its face f2 would
    land on face f1's side, so that its copy q0 q1 (length M) of an edge lies on p0 p1 (length L)
    of face f1: its new uv in moved. Returns (whether f1 and f2 have a third corner off the edge
    on either side, and the moved net's box lo x, lo y, hi x, hi y)."""
    ax, ay, bx, by = uv[p0, 0], uv[p0, 1], uv[p1, 0], uv[p1, 1]
    cx, cy, dx, dy = uv[q0, 0], uv[q0, 1], uv[q1, 0], uv[q1, 1]
    wx, wy = (bx - ax) / L, (by - ay) / L
    ux, uy = (dx - cx) / M, (dy - cy) / M
    cos, sin = ux * wx + uy * wy, _cross(ux, uy, wx, wy)
    max_, may_ = (ax + bx) / 2, (ay + by) / 2
    mcx, mcy = (cx + dx) / 2, (cy + dy) / 2
    # the third corners: the moved face must land across the edge from the fixed one
    r1 = -1
    r2 = -1
    for m in range(3):
        if _find(remap, faces[f1, m]) != p0 and _find(remap, faces[f1, m]) != p1:
            r1 = _find(remap, faces[f1, m])
        if _find(remap, faces[f2, m]) != q0 and _find(remap, faces[f2, m]) != q1:
            r2 = _find(remap, faces[f2, m])
    if r1 < 0 or r2 < 0:
        return False, 0.0, 0.0, 0.0, 0.0
    ex, ey = uv[r2, 0] - mcx, uv[r2, 1] - mcy
    r2x, r2y = cos * ex - sin * ey + max_, sin * ex + cos * ey + may_
    s1 = _cross(wx, wy, uv[r1, 0] - ax, uv[r1, 1] - ay)
    s2 = _cross(wx, wy, r2x - ax, r2y - ay)
    if s1 == 0 or s2 == 0:
        return False, 0.0, 0.0, 0.0, 0.0
    mirror = s1 * s2 > 0
    lox, loy, hix, hiy = np.inf, np.inf, -np.inf, -np.inf
    v = vhead[g2]
    while v >= 0:
        ex, ey = uv[v, 0] - mcx, uv[v, 1] - mcy
        x, y = cos * ex - sin * ey + max_, sin * ex + cos * ey + may_
        if mirror:  # reflect across the edge's line
            ex, ey = x - max_, y - may_
            along = ex * wx + ey * wy
            x, y = max_ + 2 * along * wx - ex, may_ + 2 * along * wy - ey
        moved[v, 0], moved[v, 1] = x, y
        lox, loy, hix, hiy = min(lox, x), min(loy, y), max(hix, x), max(hiy, y)
        v = vnext[v]
    return True, lox, loy, hix, hiy


@njit(**_OPTS)
def _triangle_box(coords, faces, remap, f, tri):
    """Face f's corners (through remap) from coords (n, 2) into tri (3, 2); returns their box
    (lox, loy, hix, hiy)."""
    for m in range(3):
        w = _find(remap, faces[f, m])
        tri[m, 0], tri[m, 1] = coords[w, 0], coords[w, 1]
    return (min(tri[0, 0], tri[1, 0], tri[2, 0]), min(tri[0, 1], tri[1, 1], tri[2, 1]),
            max(tri[0, 0], tri[1, 0], tri[2, 0]), max(tri[0, 1], tri[1, 1], tri[2, 1]))


@njit(**_OPTS)
def _clash(uv, moved, faces, remap, weld, fhead, fnext, g1, g2, lox, loy, hix, hiy, clearance, snap, pos, near):
    """Why net g2, moved to `moved` (its box lox, loy, hix, hiy), may not join net g1: 3 where a
    triangle of each overlap, 4 where two that share no 3D point (nor are near in 3D, with near)
    come closer than clearance; 0 where it may."""
    a_tri = np.zeros((3, 2))
    b_tri = np.zeros((3, 2))
    fa = fhead[g1]
    while fa >= 0:
        alox, aloy, ahix, ahiy = _triangle_box(uv, faces, remap, fa, a_tri)
        if alox - clearance < hix and lox < ahix + clearance and aloy - clearance < hiy and loy < ahiy + clearance:
            fb = fhead[g2]
            while fb >= 0:
                blox, bloy, bhix, bhiy = _triangle_box(moved, faces, remap, fb, b_tri)
                if alox - clearance < bhix and blox < ahix + clearance and aloy - clearance < bhiy \
                        and bloy < ahiy + clearance:
                    share = False
                    for i in range(3):
                        for j in range(3):
                            if weld[faces[fa, i]] == weld[faces[fb, j]]:
                                share = True
                    if not _separated(a_tri, b_tri, snap):
                        return 3
                    if not share and near:
                        share = _near_in_3d(pos, faces[fa], faces[fb], clearance)
                    if not share and _distance(a_tri, b_tri) < clearance:
                        return 4
                fb = fnext[fb]
        fa = fnext[fa]
    return 0


@njit(**_OPTS)
def _join(uv, faces, chart, weld, candidates, n_charts, clearance, tolerance, pairs_at_most, pos, near, margin, saving):
    """The greedy joining (see merge); uv is changed in place. Returns (vertex remap (v,), each
    chart's group (n_charts,), stats: the refusals by reason and the joins made)."""
    nv = uv.shape[0]
    parent = np.arange(n_charts)
    remap = np.arange(nv)
    fhead, ftail, fnext, fcount, vhead, vtail, vnext, box = _chart_lists(uv, faces, chart, n_charts)
    moved = np.zeros((nv, 2))
    snap = 1e-6 * max(clearance, 1e-30) + 1e-9
    stats = np.zeros(6, np.int64)  # refused for: pair count, length, no third corner, overlap, clearance; joined
    for r in range(candidates.shape[0]):
        f1, f2 = candidates[r, 0], candidates[r, 1]
        g1, g2 = _find(parent, chart[f1]), _find(parent, chart[f2])
        p0, p1 = _find(remap, candidates[r, 2]), _find(remap, candidates[r, 3])
        q0, q1 = _find(remap, candidates[r, 4]), _find(remap, candidates[r, 5])
        if g1 == g2:
            # two copies of an edge already in one net: one vertex each where they coincide
            if p0 != q0 and abs(uv[p0, 0] - uv[q0, 0]) + abs(uv[p0, 1] - uv[q0, 1]) <= snap \
                    and abs(uv[p1, 0] - uv[q1, 0]) + abs(uv[p1, 1] - uv[q1, 1]) <= snap:
                remap[q0] = p0
                remap[q1] = p1
            continue
        if fcount[g1] < fcount[g2]:  # the smaller net moves
            g1, g2, f1, f2, p0, p1, q0, q1 = g2, g1, f2, f1, q0, q1, p0, p1
        if fcount[g1] * fcount[g2] > pairs_at_most:
            stats[0] += 1
            continue
        ax, ay, bx, by = uv[p0, 0], uv[p0, 1], uv[p1, 0], uv[p1, 1]
        cx, cy, dx, dy = uv[q0, 0], uv[q0, 1], uv[q1, 0], uv[q1, 1]
        L = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        M = np.sqrt((dx - cx) ** 2 + (dy - cy) ** 2)
        if L <= 0 or M <= 0 or abs(L - M) > tolerance * max(L, M):
            stats[1] += 1
            continue
        ok, lox, loy, hix, hiy = _unfold(uv, moved, faces, remap, vhead, vnext, g2, f1, f2, p0, p1, q0, q1, L, M)
        if not ok:
            stats[2] += 1
            continue
        if margin >= 0:
            # a join that makes the packing's footprint larger (bounding boxes with their margin)
            # than the two nets' apart does not pay: long L shapes, big nets of big faces
            ux0, uy0 = min(box[g1, 0], lox), min(box[g1, 1], loy)
            ux1, uy1 = max(box[g1, 2], hix), max(box[g1, 3], hiy)
            whole = (ux1 - ux0 + margin) * (uy1 - uy0 + margin)
            apart = (box[g1, 2] - box[g1, 0] + margin) * (box[g1, 3] - box[g1, 1] + margin) \
                + (hix - lox + margin) * (hiy - loy + margin)
            if whole > (1.0 - saving) * apart:
                stats[0] += 1
                continue
        why = _clash(uv, moved, faces, remap, weld, fhead, fnext, g1, g2, lox, loy, hix, hiy, clearance, snap,
                     pos, near)
        if why:
            stats[why] += 1
            continue
        v = vhead[g2]
        while v >= 0:
            uv[v, 0], uv[v, 1] = moved[v, 0], moved[v, 1]
            v = vnext[v]
        uv[q0, 0], uv[q0, 1] = uv[p0, 0], uv[p0, 1]
        uv[q1, 0], uv[q1, 1] = uv[p1, 0], uv[p1, 1]
        remap[q0] = p0
        remap[q1] = p1
        parent[g2] = g1
        box[g1, 0], box[g1, 1] = min(box[g1, 0], lox), min(box[g1, 1], loy)
        box[g1, 2], box[g1, 3] = max(box[g1, 2], hix), max(box[g1, 3], hiy)
        fnext[ftail[g1]] = fhead[g2]
        ftail[g1] = ftail[g2]
        vnext[vtail[g1]] = vhead[g2]
        vtail[g1] = vtail[g2]
        fcount[g1] += fcount[g2]
        stats[5] += 1
    for v in range(nv):
        remap[v] = _find(remap, v)
    group = np.empty(n_charts, np.int64)
    for c in range(n_charts):
        group[c] = _find(parent, c)
    return remap, group, stats

"""Charts packed into one atlas by their bilinear footprints, after xatlas has charted them.

A chart's footprint is every texel that bilinear filtering reads somewhere on the chart: the
texels whose centres lie within one texel, in each axis, of one of its triangles (a little more:
FOOTPRINT_REACH). No two footprints may overlap, or a chart's edge shows its neighbour's light
(the lightmap's ring fill gives each footprint texel its own chart's light, io.images.own_ring).
xatlas reserves each chart the texels its triangles touch grown by a texel on every side
(unwrap.xatlas_padding): for charts a few texels across, most of an atlas. A chart 0.3 of a texel
across takes 9 texels or 16 there, and its footprint, placed well, 4; on the helmet stand-in at
256 the footprints of xatlas's charts fill 58% of the atlas where xatlas's reservations fill 84%.

Here each chart keeps xatlas's shape, scaled by one factor for the whole atlas, and is shifted by
the sub-texel offset (an odd 32nd of a texel in each axis) whose footprint is the fewest texels
across, its ends as deep in their texels as that allows (_offsets); the footprints are placed first fit in
scan order, the largest first, each as it is or turned by 90 degrees, whichever fits first; and
the factor is the highest at which every chart fits one atlas of --resolution a side (a bisection
over packings: `fit`). --padding p keeps footprints p texels apart (each grown by ceil(p / 2)).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from lightbake.core.data import Atlas
from lightbake.rays.kernels import _OPTS
from lightbake.rays.raster_kernels import meets_box

FOOTPRINT_REACH = 1.0 + 1e-3  # texels: a centre this close to a chart (each axis) is read (1 and float32's rounding of the uvs)
OFFSETS = 16  # sub-texel offsets tried in each axis: the odd 32nds
SEARCH_STEPS = 4  # bisection steps of the fit, after its bracket
STEP = 1.15  # the bracket's steps of scale
FILL = 0.85  # the first guess: footprints filling this share of the atlas


@dataclasses.dataclass
class Charts:
    """The charts to pack, each as xatlas shaped it: triangles (m, 3, 2) float64 in texel units
    of xatlas's atlas, relative to the chart's lower corner, grouped by chart (start (c + 1,)
    int64 into triangles); the unit id of each group (c,) int64 (`units`), its lower corner
    (c, 2) float64 in xatlas's atlas, and the factor (c,) its triangles were shrunk by (to the
    atlas's density, from xatlas's minimum chart size: charts_of)."""

    triangles: np.ndarray
    start: np.ndarray
    ids: np.ndarray
    corner: np.ndarray
    shrink: np.ndarray

    @property
    def count(self) -> int:
        return len(self.ids)


@dataclasses.dataclass
class Placement:
    """Where each chart went at scale (texels per xatlas texel): position (c, 2) int64 x, y of its
    footprint's corner in the atlas, turned (c,) bool (by 90 degrees), shift (c, 2) float64 from
    the chart's scaled local coordinates to its footprint's (the sub-texel offset and the ring),
    size (c, 2) int64 the footprint's width and height before it is turned; width and height of
    the atlas (the placed footprints' extent)."""

    scale: float
    position: np.ndarray
    turned: np.ndarray
    shift: np.ndarray
    size: np.ndarray
    width: int
    height: int


def units(atlas: Atlas, first_triangle: np.ndarray) -> np.ndarray:
    """(n,) int64 the packing unit of each triangle (-1: not charted): its chart, joined with every
    chart it shares an export vertex with (xatlas gives the triangles it leaves out of every
    chart, degenerate in its float32 frame, vertices of their own at uv 0, shared between such
    triangles), so that a vertex's uv moves with all its triangles."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    chart = atlas.chart.astype(np.int64)
    n_charts = int(chart.max()) + 1 if len(chart) else 0
    pairs, base = [], 0
    for i, indices in enumerate(atlas.indices):
        if indices is None:
            continue
        rows = np.arange(first_triangle[i], first_triangle[i] + len(indices))
        pairs.append(np.stack([indices.reshape(-1).astype(np.int64) + base, np.repeat(chart[rows], 3)], 1))
        base += int(indices.max()) + 1 if len(indices) else 0
    unit = np.where(chart >= 0, chart, -1)
    if not pairs or n_charts == 0:
        return unit
    pairs = np.concatenate(pairs)
    pairs = pairs[pairs[:, 1] >= 0]
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    joined = (pairs[1:, 0] == pairs[:-1, 0]) & (pairs[1:, 1] != pairs[:-1, 1])
    if not joined.any():
        return unit
    a, b = pairs[:-1, 1][joined], pairs[1:, 1][joined]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_charts, n_charts))
    _, label = connected_components(graph, directed=False)
    return np.where(chart >= 0, label[np.maximum(chart, 0)], -1).astype(np.int64)


def charts_of(atlas: Atlas, unit: np.ndarray, areas: np.ndarray,
              density: np.ndarray | None = None) -> tuple[Charts, np.ndarray]:
    """The packing units (unit (n,) per triangle) of an atlas xatlas packed (every atlas at one
    density), as Charts, and the triangles (n,) bool that belong to them: charted triangles in
    units of some world area (a unit of zero-area triangles gets no texels, stages.texels, and
    needs no footprint). density (n,): each triangle's factor on the atlas's density (repacked)."""
    px = atlas.uv.astype(np.float64) * atlas.sizes[np.maximum(atlas.atlas, 0)][:, None, :].astype(np.float64)
    live = np.zeros(len(unit), bool)
    charted = np.flatnonzero((unit >= 0) & (atlas.atlas >= 0))
    has_area = np.zeros(int(unit.max()) + 1 if len(charted) else 0, bool)
    np.logical_or.at(has_area, unit[charted], areas[charted] > 0)
    rows = charted[has_area[unit[charted]]]
    live[rows] = True
    rows = rows[np.argsort(unit[rows], kind="stable")]
    ids = unit[rows]
    first = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(rows) else np.zeros(0, np.int64)
    start = np.r_[first, len(rows)].astype(np.int64)
    tris = px[rows]
    lo = np.minimum.reduceat(tris.min(1), first, axis=0) if len(rows) else np.zeros((0, 2))
    tris = tris - np.repeat(lo, np.diff(start), axis=0)[:, None, :]
    # each chart at the atlas's density: xatlas grows charts under a texel or two to a minimum
    # size (at the helmet stand-in's first packing the 95th percentile of its triangles' density
    # is 1.5 times the median), which packing by footprints does not need
    edge1, edge2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    uv_area = 0.5 * np.abs(edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0])
    if len(rows):
        chart_uv = np.add.reduceat(uv_area, first)
        asked = np.ones(len(rows)) if density is None else np.asarray(density, np.float64)[rows] ** 2
        chart_world = np.add.reduceat(areas[rows] * asked, first)  # grown by the density the node asks for
        grown = np.sqrt(chart_uv / np.maximum(chart_world, 1e-300)) / max(float(atlas.texels_per_metre), 1e-300)
        shrink = np.where((chart_uv > 0) & (chart_world > 0) & (grown > 1.0), 1.0 / np.maximum(grown, 1e-300), 1.0)
        tris = tris * np.repeat(shrink, np.diff(start))[:, None, None]
    else:
        shrink = np.ones(0)
    return Charts(np.ascontiguousarray(tris), start, ids[first], lo, shrink), live


def _offsets(extent: np.ndarray) -> np.ndarray:
    """(c, 2) the sub-texel offset per axis whose footprint spans fewest texel centres (a chart
    spanning [o, o + e] reads the centres k + 0.5 in [o - R, o + e + R]), and of those the one
    whose shallower end lies deepest into its texel (fewer texels grazed by a sliver)."""
    o = (np.arange(OFFSETS) + 0.5) / OFFSETS  # never a whole texel
    lo, hi = o[None, None, :] - FOOTPRINT_REACH, extent[..., None] + o[None, None, :] + FOOTPRINT_REACH
    count = np.floor(hi - 0.5) - np.ceil(lo - 0.5)
    end = extent[..., None] + o[None, None, :]
    depth = np.minimum(1.0 - o[None, None, :], end - np.floor(end))  # of the shallower end in its texel
    return o[np.argmin(count - 0.1 * depth, axis=2)]


@njit(inline="always", **_OPTS)
def _mark_footprint(grid, empty, value, ax, ay, bx, by, cx, cy, reach):
    """Set to value the cells of grid still equal to empty whose centre's box of half-side reach
    meets the triangle (a, b, c) in the grid's cell coordinates (meets_box): its footprint."""
    h, w = grid.shape
    x0 = max(int(math.floor(min(ax, bx, cx) - reach - 0.5)), 0)
    x1 = min(int(math.ceil(max(ax, bx, cx) + reach)), w - 1)
    y0 = max(int(math.floor(min(ay, by, cy) - reach - 0.5)), 0)
    y1 = min(int(math.ceil(max(ay, by, cy) + reach)), h - 1)
    for yy in range(y0, y1 + 1):
        for xx in range(x0, x1 + 1):
            if grid[yy, xx] == empty and meets_box(ax, ay, bx, by, cx, cy, xx + 0.5 - reach, yy + 0.5 - reach,
                                                   xx + 0.5 + reach, yy + 0.5 + reach):
                grid[yy, xx] = value


@njit(**_OPTS)
def _footprints(tris, start, scale, offset, grow, dims, origin, masks, mask_start, reach):
    """Rasterise each chart's footprint at scale: the cells whose centre's box of half-side reach
    meets a triangle (meets_box), the chart's local coordinates times scale plus offset (c, 2)
    plus a margin of reach + 1 + grow; then grown by grow cells (padding) and cropped. Writes the
    cropped masks into masks at mask_start (c + 1,) (filled here), their width and height dims
    (c, 2) and the crop's corner origin (c, 2) in the uncropped grid. Returns the cells used."""
    pos = 0
    margin = int(math.ceil(reach)) + 1 + grow
    for c in range(start.shape[0] - 1):
        ex = 0.0
        ey = 0.0
        for t in range(start[c], start[c + 1]):
            for k in range(3):
                ex = max(ex, tris[t, k, 0])
                ey = max(ey, tris[t, k, 1])
        sx = offset[c, 0] + margin
        sy = offset[c, 1] + margin
        w = int(math.ceil(ex * scale + offset[c, 0])) + 2 * margin + 1
        h = int(math.ceil(ey * scale + offset[c, 1])) + 2 * margin + 1
        grid = np.zeros((h, w), np.uint8)
        for t in range(start[c], start[c + 1]):
            _mark_footprint(grid, 0, 1, tris[t, 0, 0] * scale + sx, tris[t, 0, 1] * scale + sy,
                            tris[t, 1, 0] * scale + sx, tris[t, 1, 1] * scale + sy,
                            tris[t, 2, 0] * scale + sx, tris[t, 2, 1] * scale + sy, reach)
        if grow > 0:
            grown = np.zeros((h, w), np.uint8)
            for yy in range(h):
                for xx in range(w):
                    if grid[yy, xx]:
                        for y2 in range(max(yy - grow, 0), min(yy + grow + 1, h)):
                            for x2 in range(max(xx - grow, 0), min(xx + grow + 1, w)):
                                grown[y2, x2] = 1
            grid = grown
        r0, r1, c0, c1 = h, -1, w, -1
        for yy in range(h):
            for xx in range(w):
                if grid[yy, xx]:
                    r0, r1, c0, c1 = min(r0, yy), max(r1, yy), min(c0, xx), max(c1, xx)
        if r1 < 0:  # no cell (cannot happen: every triangle meets its own centre's box)
            r0, r1, c0, c1 = 0, 0, 0, 0
            grid[0, 0] = 1
        dims[c, 0], dims[c, 1] = c1 - c0 + 1, r1 - r0 + 1
        origin[c, 0], origin[c, 1] = c0 - sx, r0 - sy
        mask_start[c] = pos
        need = pos + dims[c, 0] * dims[c, 1]
        if need > masks.shape[0]:
            return -1  # the caller grows the buffer and calls again
        for yy in range(r0, r1 + 1):
            for xx in range(c0, c1 + 1):
                masks[pos] = grid[yy, xx]
                pos += 1
    mask_start[start.shape[0] - 1] = pos
    return pos


@njit(**_OPTS)
def _mask_sums(masks, mask_start, area, signature):
    """Each mask's cells (area) and a signature of its pattern (a weighted sum of its set cells'
    positions, which tells apart the masks of one size that differ)."""
    for c in range(mask_start.shape[0] - 1):
        n, sig = 0, 0
        for k in range(mask_start[c], mask_start[c + 1]):
            if masks[k]:
                n += 1
                j = k - mask_start[c]
                sig = (sig * 1000003 + j + 1) % 2305843009213693951
        area[c], signature[c] = n, sig


@njit(inline="always", **_OPTS)
def _cell(masks, base, w, h, turned, r, col):
    """The mask's cell at row r, column col as placed: turned by 90 degrees, the placed mask is
    (w rows, h columns) and its cell (r, col) is the mask's (col, w - 1 - r)."""
    if turned:
        return masks[base + col * w + (w - 1 - r)]
    return masks[base + r * w + col]


@njit(**_OPTS)
def _runs(masks, base, w, h, turned, run_row, run_a, run_b):
    """The mask's runs of set cells as placed (turned or not): row, first and last column of each,
    into run_row, run_a, run_b. Returns how many."""
    rows, cols = (w, h) if turned else (h, w)
    n = 0
    for r in range(rows):
        col = 0
        while col < cols:
            if _cell(masks, base, w, h, turned, r, col):
                end = col
                while end + 1 < cols and _cell(masks, base, w, h, turned, r, end + 1):
                    end += 1
                run_row[n], run_a[n], run_b[n] = r, col, end
                n += 1
                col = end + 1
            else:
                col += 1
    return n


@njit(**_OPTS)
def _first_fit(free, taken, widest, side, rows, cols, run_row, run_a, run_b, n_runs, need, start_row, stop_row):
    """The first (row, column) in scan order, rows before stop_row, where every run of the mask
    (rows x cols) lies on free cells; (-1, -1) if none. free[y, x] and taken[y, x]: the first free
    and the first taken column at or after x in row y (side if none), which test a run at once
    and let the scan jump past what is taken; widest[y] the row's longest free run and need[r]
    the mask row's longest run, which skip rows that cannot hold it. Rows before start_row are
    known not to hold it (the same mask was searched there before, and the grid only fills)."""
    for y in range(start_row, min(side - rows + 1, stop_row)):
        room = True
        for r in range(rows):
            if widest[y + r] < need[r]:
                room = False
                break
        if not room:
            continue
        x = 0
        while x <= side - cols:
            fits = True
            for k in range(n_runs):
                row, a, b = y + run_row[k], x + run_a[k], x + run_b[k]
                f = free[row, a]
                if f != a:  # the run's first cell is taken: its next free cell
                    x = f - run_a[k]
                    fits = False
                    break
                t = taken[row, a]
                if t <= b:  # taken inside the run: start past it
                    x = t + 1 - run_a[k]
                    fits = False
                    break
            if fits:
                return y, x
    return -1, -1


@njit(**_OPTS)
def _place_all(masks, mask_start, dims, signature, order, side, position, turned_out):
    """Every chart in order, first fit (as it is or turned, whichever comes first in scan order)
    into a side x side grid; a chart whose mask is the one before's (signature (c,) and dims the
    same: order puts them together) is searched from where that one was placed. Returns the number
    placed before one did not fit (all: len(order)), and the used width and height."""
    grid = np.zeros((side, side), np.uint8)
    free = np.empty((side, side + 1), np.int32)
    taken = np.full((side, side + 1), side, np.int32)
    for y in range(side):
        for x in range(side + 1):
            free[y, x] = x if x < side else side
    longest = 1
    for c in range(dims.shape[0]):
        longest = max(longest, dims[c, 0] * dims[c, 1])
    run_row, run_a, run_b = np.empty(longest, np.int64), np.empty(longest, np.int64), np.empty(longest, np.int64)
    widest = np.full(side, side, np.int64)
    need = np.zeros(longest, np.int64)
    used_w, used_h = 0, 0
    searched = np.zeros(2, np.int64)  # per turn, the rows known not to hold the last chart's mask
    for i in range(order.shape[0]):
        c = order[i]
        w, h, base = dims[c, 0], dims[c, 1], mask_start[c]
        if i == 0 or signature[c] != signature[order[i - 1]] or w != dims[order[i - 1], 0] or h != dims[order[i - 1], 1]:
            searched[:] = 0  # another mask: search from the top
        best_y, best_x, best_t = -1, -1, False
        for t in range(2):
            turned = t == 1
            rows, cols = (w, h) if turned else (h, w)
            if rows > side or cols > side:
                continue
            n_runs = _runs(masks, base, w, h, turned, run_row, run_a, run_b)
            for r in range(rows):
                need[r] = 0
            for k in range(n_runs):
                need[run_row[k]] = max(need[run_row[k]], run_b[k] - run_a[k] + 1)
            stop = side if best_y < 0 else best_y + 1
            y, x = _first_fit(free, taken, widest, side, rows, cols, run_row, run_a, run_b, n_runs, need, searched[t],
                              stop)
            searched[t] = y if y >= 0 else max(searched[t], min(stop, side))
            if y >= 0 and (best_y < 0 or y < best_y or (y == best_y and x < best_x)):
                best_y, best_x, best_t = y, x, turned
        if best_y < 0:
            return i, used_w, used_h
        rows, cols = (w, h) if best_t else (h, w)
        for r in range(rows):
            row = best_y + r
            for col in range(cols):
                if _cell(masks, base, w, h, best_t, r, col):
                    grid[row, best_x + col] = 1
            next_free, next_taken = side, side
            run, longest_run = 0, 0
            for x in range(side - 1, -1, -1):
                if grid[row, x] == 0:
                    next_free = x
                    run += 1
                    longest_run = max(longest_run, run)
                else:
                    next_taken = x
                    run = 0
                free[row, x], taken[row, x] = next_free, next_taken
            widest[row] = longest_run
        position[c, 0], position[c, 1], turned_out[c] = best_x, best_y, best_t
        used_w, used_h = max(used_w, best_x + cols), max(used_h, best_y + rows)
    return order.shape[0], used_w, used_h


def pack(charts: Charts, scale: float, side: int, padding: int = 0) -> Placement | None:
    """The charts at scale packed into one side x side atlas, or None where they do not fit."""
    c = charts.count
    extent = _extents(charts)
    offset = _offsets(extent * scale)
    grow = int(math.ceil(max(int(padding), 0) / 2))
    dims, origin = np.zeros((c, 2), np.int64), np.zeros((c, 2), np.float64)
    mask_start = np.zeros(c + 1, np.int64)
    size = int(((extent * scale + 2 * (FOOTPRINT_REACH + 2 + grow)).prod(1)).sum()) + 16
    while True:
        masks = np.zeros(size, np.uint8)
        used = _footprints(charts.triangles, charts.start, float(scale), offset, grow, dims, origin, masks, mask_start,
                           FOOTPRINT_REACH)
        if used >= 0:
            break
        size *= 2
    if (dims > side).any():
        return None
    area, signature = np.zeros(c, np.int64), np.zeros(c, np.int64)
    _mask_sums(masks, mask_start, area, signature)
    if area.sum() > side * side:
        return None
    order = np.lexsort((signature, dims[:, 1], dims[:, 0], -dims.max(1), -area)).astype(np.int64)
    position, turned = np.zeros((c, 2), np.int64), np.zeros(c, bool)
    placed, width, height = _place_all(masks, mask_start, dims, signature, order, int(side), position, turned)
    if placed < c:
        return None
    return Placement(float(scale), position, turned, -origin, dims, int(max(width, 1)), int(max(height, 1)))


def fit(charts: Charts, side: int, padding: int = 0, floor: float = 0.0) -> Placement | None:
    """The placement at the highest scale at which every chart fits one side x side atlas (its
    bracket found in steps of STEP from a guess, then bisected SEARCH_STEPS times); None where no
    scale at or over floor fits."""
    if charts.count == 0:
        return None
    extent = _extents(charts)
    # a chart of extents e at scale s has a footprint of about (e_x s + m)(e_y s + m) texels, m = 2
    # and the padding's growth each side, and at least m^2: the scale at which they would fill FILL
    margin = 2.0 + 2.0 * math.ceil(max(int(padding), 0) / 2)
    a, b = float((extent[:, 0] * extent[:, 1]).sum()), float(margin * extent.sum())
    if a <= 0 or margin * margin * charts.count >= side * side:
        return None
    cc = margin * margin * charts.count - FILL * side * side
    if cc >= 0:
        cc = margin * margin * charts.count - side * side * 0.999
    guess = max((-b + math.sqrt(b * b - 4 * a * cc)) / (2 * a), floor)
    best = pack(charts, guess, side, padding)
    lo, hi = (guess, None) if best is not None else (None, guess)
    while lo is None:
        s = hi / STEP
        if s < floor or hi < 1e-12:
            return None
        best = pack(charts, s, side, padding)
        lo, hi = (s, hi) if best is not None else (None, s)
    while hi is None:
        placed = pack(charts, lo * STEP, side, padding)
        if placed is None:
            hi = lo * STEP
        else:
            best, lo = placed, lo * STEP
    for _ in range(SEARCH_STEPS):
        mid = math.sqrt(lo * hi)
        placed = pack(charts, mid, side, padding)
        if placed is not None:
            best, lo = placed, mid
        else:
            hi = mid
    return best


def _extents(charts: Charts) -> np.ndarray:
    """(c, 2) each chart's extent in xatlas's texels."""
    extent = np.zeros((charts.count, 2))
    if charts.count:
        np.maximum.at(extent, np.repeat(np.arange(charts.count), np.diff(charts.start)), charts.triangles.max(1))
    return extent


def local_points(charts: Charts, chart_of: np.ndarray, points: np.ndarray, placement: Placement) -> np.ndarray:
    """Points (m, 2) in xatlas's texels of their chart's triangles' frame (the chart's lower
    corner at 0; chart_of (m,) index into charts), placed: texel coordinates in the new atlas."""
    p = points * placement.scale + placement.shift[chart_of]  # in the footprint's mask, before it is turned
    w = placement.size[chart_of, 0]  # turned by 90 degrees, the mask's (x, y) goes to (y, w - x)
    turned = placement.turned[chart_of]
    x = np.where(turned, p[:, 1], p[:, 0])
    y = np.where(turned, w - p[:, 0], p[:, 1])
    return np.stack([x, y], 1) + placement.position[chart_of]


def repacked(atlas: Atlas, areas: np.ndarray, first_triangle: np.ndarray, side: int, padding: int = 0,
             floor: float = 0.0, density: np.ndarray | None = None) -> Atlas | None:
    """The atlas's charts (xatlas's, at one density over all its atlases) packed by their
    footprints into one atlas of at most side x side at the highest density that fits (`fit`);
    None where none at or over floor times xatlas's density does. Each unit (`units`) moves as
    one, so an export vertex's uv (vertex_uv) is its triangles' (uv). Triangles of units of no
    world area (no texels: stages.texels) go to the first texel's centre. density (n,): the
    factor on the atlas's density each triangle asks for (unwrap.density_scale of its instance's
    node, which xatlas's input was grown by; default 1). first_triangle (p,): each instance's
    first triangle (the export's vertices follow their triangles)."""
    unit = units(atlas, first_triangle)
    charts, live = charts_of(atlas, unit, areas, density)
    placement = fit(charts, side, padding, floor)
    if placement is None:
        return None
    width, height = placement.width, placement.height
    index_of = np.full(int(unit.max()) + 1 if len(unit) else 0, -1, np.int64)
    index_of[charts.ids] = np.arange(charts.count)
    old_px = atlas.uv.astype(np.float64) * atlas.sizes[np.maximum(atlas.atlas, 0)][:, None, :].astype(np.float64)
    scale = np.array([width, height], np.float64)
    centre = np.array([0.5 / width, 0.5 / height])

    def place(points_px, chart_ids):
        k = index_of[np.maximum(chart_ids, 0)]
        ok = (chart_ids >= 0) & (k >= 0)
        out = np.tile(centre, (len(points_px), 1))
        if ok.any():
            local = (points_px[ok] - charts.corner[k[ok]]) * charts.shrink[k[ok], None]
            out[ok] = local_points(charts, k[ok], local, placement) / scale
        return out

    uv = np.zeros_like(atlas.uv)
    lit = atlas.atlas >= 0
    unit_live = np.where(live, unit, -1)
    uv[lit] = place(old_px[lit].reshape(-1, 2), np.repeat(unit_live[lit], 3)).reshape(-1, 3, 2).astype(np.float32)
    vertex_uv = list(atlas.vertex_uv)
    for i, (indices, vuv) in enumerate(zip(atlas.indices, atlas.vertex_uv)):
        if indices is None or vuv is None:
            continue
        rows_i = np.arange(first_triangle[i], first_triangle[i] + len(indices))
        new = np.zeros_like(vuv)
        dead = ~live[rows_i]
        new[indices[dead].reshape(-1)] = uv[rows_i[dead]].reshape(-1, 2)
        new[indices[~dead].reshape(-1)] = uv[rows_i[~dead]].reshape(-1, 2)
        uv[rows_i] = new[indices]
        vertex_uv[i] = new
    atlas_index = np.where(lit, 0, -1).astype(np.int32)
    return dataclasses.replace(atlas, uv=uv, atlas=atlas_index, sizes=np.array([[width, height]], np.int32),
                               vertex_uv=vertex_uv, texels_per_metre=atlas.texels_per_metre * placement.scale,
                               footprints=True)


@njit(**_OPTS)
def _owners(tri_px, chart, out, reach):
    """out (H, W) int32: for each texel still -1, the chart of the first triangle (tri_px (m, 3, 2)
    texel coordinates, chart (m,)) whose footprint holds it (its centre's box of half-side reach
    meets the triangle)."""
    for t in range(tri_px.shape[0]):
        _mark_footprint(out, -1, chart[t], tri_px[t, 0, 0], tri_px[t, 0, 1], tri_px[t, 1, 0], tri_px[t, 1, 1],
                        tri_px[t, 2, 0], tri_px[t, 2, 1], reach)


def footprint_owners(tri_px: np.ndarray, chart: np.ndarray, known: np.ndarray) -> np.ndarray:
    """known (H, W) int32 (the chart of each covered texel, -1 elsewhere) with each -1 texel given
    the chart whose footprint holds it (-1: none), from the triangles tri_px (m, 3, 2) in texel
    coordinates of charts chart (m,). Footprints packed here never overlap; where xatlas packed
    them (touching: --padding 0) neither do they; where two would, the first triangle's chart is
    taken."""
    out = np.array(known, np.int32)
    _owners(np.ascontiguousarray(tri_px, np.float64), np.ascontiguousarray(chart, np.int32), out, FOOTPRINT_REACH)
    return out

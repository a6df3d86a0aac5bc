"""Stage seams: the lightmap made continuous where a smooth surface crosses from one chart to
another, within a mesh (a sphere's charts) and across meshes (floor tiles meeting edge to edge).

A GPU shows the lightmap bilinearly at each side's own uv, so two charts that meet along an edge
show a step there unless the texels either side agree. `find` lists the seam edges: pairs of
triangle edges with the same world endpoints whose lightmap uvs differ (another chart, atlas or
place), where the shading normals agree at both ends (smooth: a cube's edge is not a seam) and the
faces look the same way (not a wall's two sides). Along each, points two a texel are sampled from
both sides. `stitch` then changes the texels under those points as little as it can so that the
two sides agree: a sparse least-squares problem (after Liu, Ferguson, Jacobson and Gingold 2017,
"Seamless: seam erasure and seam-aware decoupling of shape from mesh resolution"), minimising
sum over points (bilinear_a - bilinear_b)^2 + sum over texels w (x - x0)^2, w = DATA_WEIGHT for
covered texels and PADDING_WEIGHT for the padding around charts (which no triangle shows but
bilinear filtering reads at a chart's edge), one solve per colour channel, in scipy.sparse,
subject to each covered texel moving at most BOUND = 3 of its own standard errors (issue 30): the
stitch takes out the step the noise explains and leaves the rest (see BOUND). It runs on the
final images, after denoising (whose per-region filtering makes steps of its own) and dilation.
`measure` gives the steps before and after, and the lighting's own change one texel into each
side, as the report's `seams`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import Atlas, Scene, Texels
from lightbake.core.rows import unique_rows

STAGE = "seams"
SMOOTH_COS = 0.98  # shading normals this close (11 degrees) at both ends: one smooth surface
POINTS_PER_TEXEL = 2
DATA_WEIGHT = 0.05  # a covered texel's pull back to its baked value, against a seam point's 1
PADDING_WEIGHT = 1e-3  # padding texels (no triangle shows them) are nearly free
# How far stitching may move a covered texel, in its own standard errors. Where the two sides of a
# seam differ by their noise alone (each within its se of the truth), making them agree moves
# each texel by about half their difference, whose spread is se / sqrt(2) (less: DATA_WEIGHT holds
# it back), so 3 se is over 4 of its standard deviations and bounds 2e-5 of such moves: the stitch
# removes what the noise explains and leaves the rest: a real step (a denoiser's per-region
# filtering, a side's wrong value), which stitching would otherwise hide and spread over the
# texels around it (it moved them up to 7 se, 20% of the texel, on the curved Blender scene), and
# the lighting's own change between the two sides' texel centres, which no se covers (see stitch;
# docs/benchmarks.md: the steps left are 2 to 8 times the unbounded stitch's, under the change
# one texel in).
BOUND = 3.0
BOUND_ITERATIONS = 3  # re-solves after the unbounded solve (_bounded)
FLOOR = 0.05  # of the mean lightmap luminance: steps between darker values are measured against it


@dataclass(frozen=True)
class Seams:
    """m points along `edges` seam edges, each seen from both sides (a and b).

    triangle_a, triangle_b, atlas_a, atlas_b: (m,) int32; uv_a, uv_b: (m, 2) float64 lightmap uv
    (glTF convention, texel (x, y) centred at ((x + 0.5) / W, (y + 0.5) / H)); inner_a, inner_b:
    (m, 2, 2) the uvs one and two texels into each side's own triangle, square to the edge."""

    edges: int
    triangle_a: np.ndarray
    triangle_b: np.ndarray
    atlas_a: np.ndarray
    atlas_b: np.ndarray
    uv_a: np.ndarray
    uv_b: np.ndarray
    inner_a: np.ndarray
    inner_b: np.ndarray

    def __len__(self):
        return len(self.atlas_a)


def find(scene: Scene, atlas: Atlas) -> Seams:
    """The seam edges of the lightmapped triangles, and points along them (see the module)."""
    tri = np.flatnonzero((atlas.atlas >= 0) & (scene.areas > 0))
    if len(tri) == 0:
        return _empty()
    corner = np.array([[0, 1], [1, 2], [2, 0]])
    t = np.repeat(tri, 3)
    c0, c1 = np.tile(corner[:, 0], len(tri)), np.tile(corner[:, 1], len(tri))
    lo = scene.bounds[0]
    step = 1e-6 * scene.diagonal
    key0 = np.round((scene.positions[t, c0] - lo) / step).astype(np.int64)
    key1 = np.round((scene.positions[t, c1] - lo) / step).astype(np.int64)
    flip = _lexless(key1, key0)
    edge_key = np.where(flip[:, None], np.concatenate([key1, key0], 1), np.concatenate([key0, key1], 1))
    _, group, count = unique_rows(edge_key, return_inverse=True, return_counts=True)
    ea, eb = _pairs(group.reshape(-1), count, scene.geometric_normals[t])
    same = flip[ea] == flip[eb]  # b's endpoints in a's order: swapped where the two run the same way
    ta, tb = t[ea], t[eb]
    a0, a1 = c0[ea], c1[ea]
    b0 = np.where(same, c0[eb], c1[eb])
    b1 = np.where(same, c1[eb], c0[eb])
    uv = atlas.uv.astype(np.float64)
    ua0, ua1, ub0, ub1 = uv[ta, a0], uv[ta, a1], uv[tb, b0], uv[tb, b1]
    n = scene.normals.astype(np.float64)
    smooth = ((np.einsum("ij,ij->i", n[ta, a0], n[tb, b0]) > SMOOTH_COS)
              & (np.einsum("ij,ij->i", n[ta, a1], n[tb, b1]) > SMOOTH_COS))
    size = atlas.sizes.astype(np.float64)
    sa, sb = size[atlas.atlas[ta]], size[atlas.atlas[tb]]
    apart = ((atlas.atlas[ta] != atlas.atlas[tb]) | (np.abs((ua0 - ub0) * sa).max(1) > 1e-3)
             | (np.abs((ua1 - ub1) * sa).max(1) > 1e-3))
    keep = np.flatnonzero(smooth & apart)
    if len(keep) == 0:
        return _empty()
    ta, tb, a0, a1, b0, b1 = ta[keep], tb[keep], a0[keep], a1[keep], b0[keep], b1[keep]
    ua0, ua1, ub0, ub1, sa, sb = ua0[keep], ua1[keep], ub0[keep], ub1[keep], sa[keep], sb[keep]
    length = np.maximum(np.linalg.norm((ua1 - ua0) * sa, axis=1), np.linalg.norm((ub1 - ub0) * sb, axis=1))
    per = np.maximum(np.ceil(POINTS_PER_TEXEL * length).astype(np.int64), 2)
    edge = np.repeat(np.arange(len(keep)), per)
    s = (np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per) + 0.5) / per[edge]
    pa = ua0[edge] + s[:, None] * (ua1 - ua0)[edge]
    pb = ub0[edge] + s[:, None] * (ub1 - ub0)[edge]
    inner_a = _inward(pa, ua0[edge], ua1[edge], uv[ta, 3 - a0 - a1][edge], sa[edge])
    inner_b = _inward(pb, ub0[edge], ub1[edge], uv[tb, 3 - b0 - b1][edge], sb[edge])
    return Seams(edges=len(keep), triangle_a=ta[edge].astype(np.int32), triangle_b=tb[edge].astype(np.int32),
                 atlas_a=atlas.atlas[ta][edge].astype(np.int32),
                 atlas_b=atlas.atlas[tb][edge].astype(np.int32), uv_a=pa, uv_b=pb, inner_a=inner_a, inner_b=inner_b)


def _pairs(group: np.ndarray, count: np.ndarray, normal: np.ndarray):
    """Edges (indices into the edge list) two at a time that share their endpoints (group) and
    face the same way: a mesh's two sides of a chart boundary, two tiles' touching edges, a
    double-sided plane's back copies' between them. Groups of up to four edges are looked at (a
    double-sided surface's edge: its two faces on either side); an edge in more than one such
    pair (a fan of coplanar faces) is left out."""
    order = np.argsort(group, kind="stable")
    start = np.r_[0, np.cumsum(count)[:-1]]
    pa, pb = [], []
    for k in (2, 3, 4):
        first = start[count == k]
        for i in range(k):
            for j in range(i + 1, k):
                pa.append(order[first + i])
                pb.append(order[first + j])
    if not pa:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ea, eb = np.concatenate(pa), np.concatenate(pb)
    facing = np.einsum("ij,ij->i", normal[ea], normal[eb]) > 0.5
    ea, eb = ea[facing], eb[facing]
    used = np.bincount(np.concatenate([ea, eb]), minlength=len(group))
    alone = (used[ea] == 1) & (used[eb] == 1)
    return ea[alone], eb[alone]


def _empty() -> Seams:
    z, i = np.zeros((0, 2)), np.zeros(0, np.int32)
    return Seams(edges=0, triangle_a=i, triangle_b=i, atlas_a=i, atlas_b=i, uv_a=z, uv_b=z, inner_a=np.zeros((0, 2, 2)),
                 inner_b=np.zeros((0, 2, 2)))


def _lexless(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) bool: row a < row b lexicographically, for (m, 3) int64."""
    out = np.zeros(len(a), bool)
    undecided = np.ones(len(a), bool)
    for k in range(a.shape[1]):
        out |= undecided & (a[:, k] < b[:, k])
        undecided &= a[:, k] == b[:, k]
    return out


def _inward(p, e0, e1, opposite, size):
    """(m, 2, 2) p moved one and two texels square to the edge e0-e1, toward the triangle's
    opposite corner (uv)."""
    e = (e1 - e0) * size
    normal = np.stack([-e[:, 1], e[:, 0]], 1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    towards = np.einsum("ij,ij->i", normal, (opposite - e0) * size)
    normal *= np.where(towards < 0, -1.0, 1.0)[:, None]
    return np.stack([p + normal / size, p + 2 * normal / size], 1)


def _taps(uv: np.ndarray, atlas_of: np.ndarray, sizes: np.ndarray, offset: np.ndarray):
    """Bilinear taps at uv (m, 2) in atlases atlas_of (m,), as a GPU reads them (texel centres at
    (x + 0.5) / W, the edge clamped): (m, 4) global pixel index (offset[atlas] + y W + x) and
    (m, 4) weight."""
    w = sizes[atlas_of, 0].astype(np.int64)
    h = sizes[atlas_of, 1].astype(np.int64)
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    idx, wt = [], []
    for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi = np.clip(x0 + dx, 0, w - 1)
        yi = np.clip(y0 + dy, 0, h - 1)
        idx.append(offset[atlas_of] + yi * w + xi)
        wt.append(weight)
    return np.stack(idx, 1), np.stack(wt, 1)


def _flat(images: list):
    """The images' pixels as one (N, C) float64 array, and each atlas's offset (a + 1,)."""
    offset = np.cumsum([0] + [i.shape[0] * i.shape[1] for i in images])
    return np.concatenate([i.reshape(-1, i.shape[-1]) for i in images]).astype(np.float64), offset


def _sample(flat, idx, wt):
    return np.einsum("mk,mkc->mc", wt, flat[idx])


def _on_covered(coverage: list, seams: Seams, atlas: Atlas, which: tuple) -> np.ndarray:
    """(m,) bool: the points `which` ((uv (m, 2), atlas (m,)) pairs) all lie on covered texels:
    a seam point inside geometry (under a cylinder standing on a floor) shows nothing, and an
    inner point past its chart (a triangle thinner than two texels) is not inside the surface."""
    cov = np.concatenate([c.reshape(-1) for c in coverage])
    offset = np.cumsum([0] + [c.size for c in coverage])
    sizes = atlas.sizes.astype(np.int64)
    ok = np.ones(len(seams), bool)
    for uv, a in which:
        w, h = sizes[a, 0], sizes[a, 1]
        x = np.clip(np.floor(uv[:, 0] * w).astype(np.int64), 0, w - 1)
        y = np.clip(np.floor(uv[:, 1] * h).astype(np.int64), 0, h - 1)
        ok &= cov[offset[a] + y * w + x]
    return ok


def live(seams: Seams, coverage: list, atlas: Atlas, texels: Texels | None = None) -> Seams:
    """The seam points whose texel is covered on both sides, and, with texels, on the same side of
    a gap's edge on both: both open, or both in a gap (the underside of a torus resting on a
    floor, within a texel of it: dark, but seen at a grazing angle). A point with one side in a
    gap and the other open is left out: stitching it would pull the open side, which the room
    sees, toward the gap's dark value. Gap points were all left out once: on Blender's curved room
    they were 153 of 1,677 points, and over all of them the 95th percentile step after stitching
    was 0.54 (0.011 with them stitched; 0.37 one texel in)."""
    which = ((seams.uv_a, seams.atlas_a), (seams.uv_b, seams.atlas_b))
    keep = _on_covered(coverage, seams, atlas, which)
    if texels is not None and texels.covered is not None:
        sizes = atlas.sizes.astype(np.int64)
        in_gap = []
        for uv, a in which:
            w, h = sizes[a, 0], sizes[a, 1]
            x = np.clip(np.floor(uv[:, 0] * w).astype(np.int64), 0, w - 1)
            y = np.clip(np.floor(uv[:, 1] * h).astype(np.int64), 0, h - 1)
            row = texels.lookup[texels.offset[a] + y * w + x]
            in_gap.append((row >= 0) & texels.covered[np.maximum(row, 0)])
        keep &= in_gap[0] == in_gap[1]
    return Seams(edges=seams.edges, **{f: getattr(seams, f)[keep] for f in
                                       ("triangle_a", "triangle_b", "atlas_a", "atlas_b", "uv_a", "uv_b", "inner_a",
                                        "inner_b")})


def measure(images: list, seams: Seams, atlas: Atlas, coverage: list | None = None) -> dict:
    """Relative luminance steps across the seams as bilinear filtering shows them, |Y_a - Y_b| over
    their mean, and the lighting's own change over a texel inside the surfaces, between the
    points one and two texels in (the mean of both sides, over the same: points where either lands
    off its chart, a triangle thinner than two texels, are left out of it); below FLOOR of the
    mean lightmap luminance a value counts as that floor (a step in the dark is not seen). Mean and 95th percentile of
    each, over the seam points."""
    if len(seams) == 0:
        return {"points": 0, "mean_step": 0.0, "p95_step": 0.0, "mean_inside": 0.0, "p95_inside": 0.0}
    flat, offset = _flat(images)
    sizes = atlas.sizes.astype(np.int64)
    y = {}
    for name, uv, a in (("a", seams.uv_a, seams.atlas_a), ("b", seams.uv_b, seams.atlas_b),
                        ("a1", seams.inner_a[:, 0], seams.atlas_a), ("b1", seams.inner_b[:, 0], seams.atlas_b),
                        ("a2", seams.inner_a[:, 1], seams.atlas_a), ("b2", seams.inner_b[:, 1], seams.atlas_b)):
        y[name] = _sample(flat, *_taps(uv, a, sizes, offset)) @ LUMINANCE
    floor = FLOOR * max(float((flat @ LUMINANCE).mean()), 1e-12)
    scale = np.maximum(0.5 * (y["a"] + y["b"]), floor)
    step = np.abs(y["a"] - y["b"]) / scale
    inside = 0.5 * (np.abs(y["a1"] - y["a2"]) + np.abs(y["b1"] - y["b2"])) / scale
    if coverage is not None:
        inside = inside[_on_covered(coverage, seams, atlas, ((seams.inner_a[:, 1], seams.atlas_a),
                                                            (seams.inner_b[:, 1], seams.atlas_b)))]
    return {"points": int(len(seams)), "mean_step": float(step.mean()), "p95_step": float(np.percentile(step, 95)),
            "mean_inside": float(inside.mean()) if len(inside) else 0.0,
            "p95_inside": float(np.percentile(inside, 95)) if len(inside) else 0.0}


def vector_steps(images: list, seams: Seams, atlas: Atlas) -> dict:
    """For images of signed vectors (the directional lightmaps' u): the largest absolute
    difference of a channel across each seam point as bilinear filtering shows it, mean and 95th
    percentile over the points."""
    if len(seams) == 0:
        return {"mean": 0.0, "p95": 0.0}
    flat, offset = _flat(images)
    sizes = atlas.sizes.astype(np.int64)
    a = _sample(flat, *_taps(seams.uv_a, seams.atlas_a, sizes, offset))
    b = _sample(flat, *_taps(seams.uv_b, seams.atlas_b, sizes, offset))
    step = np.abs(a - b).max(1)
    return {"mean": float(step.mean()), "p95": float(np.percentile(step, 95))}


def stitch(images: list, coverage: list, seams: Seams, atlas: Atlas, non_negative: bool = True,
           std_error: list | None = None) -> list:
    """The images (any channel count) with the texels under the seam points changed as little as
    makes both sides agree (see the module), non-negative unless told (signed vectors);
    unchanged where there is no seam.

    std_error: per atlas, (H, W, C) or (H, W, 1) each texel's standard error in the images' units
    (the gather's for the lightmap, directional.std_error for the vectors). With it, each covered
    texel's move is bounded by BOUND of its se, per channel (a box-constrained least squares:
    _bounded); a channel whose se is 0 is not bounded (no rays cast for the texel, or none with
    noise in that colour: on Blender's materials a texel lit by a point light, exact, and by red
    walls, noisy in red alone). Bounding those at 0 moved no texel past 3 se there, but took that
    scene's 95th percentile step after stitching from 0.117 to 0.163, over the lighting's own
    change one texel in (0.148): the two sides' texel centres are a texel apart, so even exact
    values differ across a seam by the lighting's change between them, which no se covers.
    The pull back stays DATA_WEIGHT for every covered texel: weighting it by 1 / se^2 as well (the
    noisier side moving further) left larger steps (95th percentile after, seams bounded either
    way: curved 0.047 against 0.032, Blender's materials 0.162 against 0.117, hierarchy_yup 0.213
    both): the bound alone already lets the noisier side take what the quieter cannot."""
    if len(seams) == 0:
        return images
    flat, offset = _flat(images)
    sizes = atlas.sizes.astype(np.int64)
    ia, wa = _taps(seams.uv_a, seams.atlas_a, sizes, offset)
    ib, wb = _taps(seams.uv_b, seams.atlas_b, sizes, offset)
    m = len(seams)
    cols = np.concatenate([ia, ib], 1)
    vals = np.concatenate([wa, -wb], 1)
    unknown, local = np.unique(cols, return_inverse=True)
    local = local.reshape(cols.shape)
    c = sp.csr_matrix((vals.ravel(), (np.repeat(np.arange(m), 8), local.ravel())), shape=(m, len(unknown)))
    covered = np.concatenate([cv.reshape(-1) for cv in coverage])[unknown]
    x0 = flat[unknown]
    weight = np.where(covered, DATA_WEIGHT, PADDING_WEIGHT)
    system = (c.T @ c + sp.diags(weight)).tocsc()
    x = np.asarray(spsolve(system, weight[:, None] * x0)).reshape(x0.shape)
    if std_error is not None:
        se = np.broadcast_to(_flat(std_error)[0][unknown], x0.shape)
        bounded = covered[:, None] & (se > 0)
        limit = np.full(x0.shape, np.inf)
        limit[bounded] = BOUND * se[bounded]
        system = system.tocsr()
        for k in range(x0.shape[1]):
            x[:, k] = _bounded(system, weight * x0[:, k], x0[:, k], x[:, k], limit[:, k])
    flat[unknown] = np.maximum(x, 0.0) if non_negative else x
    out = []
    for k, img in enumerate(images):
        out.append(flat[offset[k]:offset[k + 1]].reshape(img.shape).astype(np.float32))
    return out


def _bounded(system, rhs: np.ndarray, x0: np.ndarray, x: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """One channel's stitch with each texel's move within its limit (BOUND of its se, inf where
    unbounded; see stitch): minimise x' system x / 2 - rhs' x over the box |x - x0| <= limit,
    from x, the unbounded solution, by an active set that only grows: fix every texel past its
    bound at the bound; solve again for the rest with those fixed (so that its neighbours take up
    what it cannot); up to BOUND_ITERATIONS times, then clamp whatever is still past its bound. A
    texel once fixed is not freed again (an exact box solver would free one whose pull turns
    inward): close enough here, and each pass only grows."""
    x = x.copy()
    fixed = np.zeros(len(x0), bool)
    for _ in range(BOUND_ITERATIONS):
        over = ~fixed & (np.abs(x - x0) > limit)
        if not over.any():
            break
        fixed |= over
        x[over] = x0[over] + np.clip(x[over] - x0[over], -limit[over], limit[over])
        free, held = np.flatnonzero(~fixed), np.flatnonzero(fixed)
        if len(free) == 0:
            break
        x[free] = spsolve(system[free][:, free].tocsc(), rhs[free] - system[free][:, held] @ x[held])
    past = np.abs(x - x0) > limit
    x[past] = x0[past] + np.clip(x[past] - x0[past], -limit[past], limit[past])
    return x

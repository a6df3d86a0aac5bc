"""Stage texels: conservative coverage, sub-samples on the surface, areas, inside-geometry test."""

import numpy as np
import stages

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io import load
from lightbake.rays import raster
from lightbake.stages import texels, unwrap


def test_conservative_coverage_reference():
    # The fast separating-axis test against a slow, obviously right one: dense point sampling of
    # each texel square's interior and edges plus the triangle's own corners and edges.
    rng = np.random.default_rng(3)
    tri = rng.random((300, 3, 2)) * 6
    t, x, y = raster.candidates(tri, 8, 8)
    fast = raster.overlaps_box(tri[t], x, y)
    g = np.linspace(0, 1, 41)
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    slow = np.zeros(len(t), bool)
    for k in range(len(t)):
        box = pts + [x[k], y[k]]
        b = raster.barycentric(tri[t[k]][None], box[None])[0]
        inside_box = (b >= -1e-12).all(1).any()
        e = np.linspace(0, 1, 201)[:, None]
        edge_pts = np.concatenate([tri[t[k], i] + e * (tri[t[k], (i + 1) % 3] - tri[t[k], i]) for i in range(3)])
        on_box = ((edge_pts >= [x[k], y[k]]) & (edge_pts <= [x[k] + 1, y[k] + 1])).all(1).any()
        slow[k] = inside_box or on_box
    # The slow test can only miss contacts thinner than its sampling; never report extra ones.
    assert not (slow & ~fast).any()
    assert (fast & ~slow).sum() <= 0.01 * len(t)


def test_covering_pairs_are_the_candidates_overlaps_box_keeps():
    # The one-pass rasteriser against the two steps it replaces: the same pairs in the same order,
    # with triangles that stick out of the atlas, lie outside it, are degenerate or are one texel.
    rng = np.random.default_rng(5)
    tri = rng.random((400, 3, 2)) * 14 - 3
    tri[:20, 2] = tri[:20, 0] + 0.5 * (tri[:20, 1] - tri[:20, 0])  # zero area
    tri[20:40] = tri[20:40, :1] + rng.random((20, 3, 2)) * 0.1  # inside one texel
    tri[40:50] += 30  # outside
    t, x, y = raster.candidates(tri, 9, 7)
    keep = raster.overlaps_box(tri[t], x, y)
    t2, x2, y2 = raster.covering(tri, 9, 7)
    assert 0 < len(t2) < len(t)
    for a, b in ((t[keep], t2), (x[keep], x2), (y[keep], y2)):
        np.testing.assert_array_equal(a, b)


def test_pair_order_is_lexsorts():
    rng = np.random.default_rng(6)
    for n in (1, 50, 5000):
        key = rng.integers(0, 40, n)
        tri = rng.permutation(n)  # a texel holds a triangle once
        count = rng.integers(0, texels.S + 1, n)
        np.testing.assert_array_equal(texels._pair_order(key, count, tri, 40, n), np.lexsort((tri, -count, key)))


def test_every_texel_a_triangle_touches_is_covered_and_areas_add_up():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(resolution=128))
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    w, h = a.sizes[0]
    px = a.uv.astype(np.float64) * [w, h]
    t, x, y = raster.candidates(px, int(w), int(h))
    touch = raster.overlaps_box(px[t], x, y) & (s.areas[t] > 0)
    covered = tx.lookup[y[touch].astype(np.int64) * w + x[touch]] >= 0
    assert covered.all()
    np.testing.assert_allclose(tx.area.sum(), s.areas.sum(), rtol=1e-12)


def _clip_polygon(poly, clip):
    """Sutherland-Hodgman: the convex polygon poly (list of (x, y)) clipped by the convex,
    counter-clockwise polygon clip, edge by edge (inside: left of the edge, by the cross product)."""
    out = list(poly)
    for i in range(len(clip)):
        (ax, ay), (bx, by) = clip[i], clip[(i + 1) % len(clip)]

        def side(p):
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)
        src, out = out, []
        for j in range(len(src)):
            p, q = src[j], src[(j + 1) % len(src)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        if not out:
            return []
    return out


def _shoelace(poly):
    return 0.5 * abs(sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly, poly[1:] + poly[:1])))


def test_each_texels_area_is_the_surface_inside_it():
    # Texels.area of every texel against the world area of the triangles inside its square,
    # computed apart: each covering triangle clipped to the square (Sutherland-Hodgman in plain
    # Python, above), times its m^2 per texel^2. Both are exact up to rounding (1e-9 relative).
    # Before, shares by sub-sample count gave the texels on a quad's diagonal 1.5 texels' area
    # (the two sub-samples on the diagonal were inside both triangles).
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(resolution=64))
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    w, h = (int(v) for v in a.sizes[0])
    px = a.uv.astype(np.float64) * [w, h]
    t, x, y = raster.candidates(px, w, h)
    keep = raster.overlaps_box(px[t], x, y) & (s.areas[t] > 0)
    t, x, y = t[keep], x[keep], y[keep]
    expect = np.zeros(w * h)
    for tri, xi, yi in zip(t, x, y):
        poly = [tuple(v) for v in px[tri]]
        if _shoelace(poly) <= 0:
            continue
        if (px[tri, 1, 0] - px[tri, 0, 0]) * (px[tri, 2, 1] - px[tri, 0, 1]) < (px[tri, 1, 1] - px[tri, 0, 1]) * (
                px[tri, 2, 0] - px[tri, 0, 0]):
            poly = poly[::-1]  # counter-clockwise, as the clip square is
        square = [(xi, yi), (xi + 1, yi), (xi + 1, yi + 1), (xi, yi + 1)]
        expect[yi * w + xi] += _shoelace(_clip_polygon(poly, square)) * s.areas[tri] / _shoelace([tuple(v) for v in px[tri]])
    got = np.zeros(w * h)
    np.add.at(got, tx.y.astype(np.int64) * w + tx.x, tx.area)
    np.testing.assert_allclose(got, expect, rtol=1e-9, atol=1e-12 * s.areas.sum())
    # No texel of a planar chart holds more than a texel's worth of surface (the diagonal's did).
    full = (tx.metres.astype(np.float64)) ** 2
    assert (tx.area <= full * (1 + 1e-6)).all()


def test_samples_lie_on_their_triangles():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(resolution=128))
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    live = tx.sample_triangle >= 0
    p = tx.sample_position[live]
    tri = s.positions[tx.sample_triangle[live]]
    n = s.geometric_normals[tx.sample_triangle[live]].astype(np.float64)
    dist_to_plane = np.abs(np.einsum("ij,ij->i", p - tri[:, 0], n))
    assert dist_to_plane.max() < 1e-9
    # Inside: the barycentrics with respect to the triangle are all >= 0 (up to rounding).
    e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    g = np.stack([np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e1, e2), np.einsum("ij,ij->i", e2, e2)], 1)
    r = np.stack([np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)], 1)
    det = g[:, 0] * g[:, 2] - g[:, 1] ** 2
    b1 = (g[:, 2] * r[:, 0] - g[:, 1] * r[:, 1]) / det
    b2 = (g[:, 0] * r[:, 1] - g[:, 1] * r[:, 0]) / det
    assert min(b1.min(), b2.min(), (1 - b1 - b2).min()) > -1e-6


def test_samples_under_a_block_are_pushed_out_and_hidden_texels_flagged(tmp_path):
    # A box standing on a floor, overlapping it: floor texels under the box lie inside geometry.
    def build(doc, blob):
        m = analytic.gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
        analytic.add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], m)
        from lightbake.fixtures import make_cornell as mc
        p, n, uv, i = mc.box((0.5, 0.5, 0.5))
        analytic.gltfdoc.add_node(doc, "box", analytic.gltfdoc.add_mesh(blob, "box", p - [0, 0.1, 0], i, m, n, uv))
    path = analytic.write(build, tmp_path / "block.glb")
    r = stages.run(path, Settings(resolution=128))
    on_floor = r.scene.instance[r.texels.triangle] == 0
    pos = np.nanmean(r.texels.sample_position, 1)
    inside = on_floor & (np.abs(pos[:, 0]) < 0.2) & (np.abs(pos[:, 2]) < 0.2)
    # Deep under the box: every probe meets the box's inner faces, so the texel is invalid.
    assert inside.sum() > 10 and not r.texels.valid[inside].any()
    # Open floor far from the box is valid.
    far = on_floor & (np.abs(pos[:, 0]) > 0.5)
    assert r.texels.valid[far].all()


def test_no_dark_dots_along_a_box_resting_on_a_floor(tmp_path):
    """Blender's Cornell box: its boxes stand on the floor. A floor texel across a box's foot used
    to keep its samples under the box (black) when its first sample lay outside, and the closed
    boxes got back copies through their bottoms, in the floor's plane: dark dots along both
    boxes' bases. Now no texel one sees is black where its neighbours are lit, and the boxes are
    single-sided."""
    from pathlib import Path

    from lightbake import bake
    from lightbake.core.colour import LUMINANCE
    from lightbake.stages import adaptive
    src = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "cornell.glb"
    r = bake(src, tmp_path / "o.glb", Settings(resolution=256, denoise=False, target_error=0))
    assert not any(n.endswith("(back)") and ("'Short'" in n or "'Tall'" in n) for n in r.scene.instances.names)
    tx = r.texels
    img = r.lightmaps.images[0] @ LUMINANCE
    # the median of each texel's 3 x 3 neighbours of its own chart: packed by footprints, another
    # chart's texels may touch it (a box's dark bottom face beside a lit one)
    chart = np.full(img.shape, -1)
    chart[tx.y[tx.atlas == 0], tx.x[tx.atlas == 0]] = tx.chart[tx.atlas == 0]
    chart = np.where(r.lightmaps.coverage[0], chart, -1)
    pad_v, pad_c = np.pad(img, 1), np.pad(chart, 1, constant_values=-2)
    h, w = img.shape
    nb = np.stack([pad_v[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    same = np.stack([pad_c[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] == chart for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nan_to_num(np.nanmedian(np.where(same, nb, np.nan), axis=0))
    rows = np.flatnonzero(adaptive.seen(tx) & (tx.atlas == 0))
    v, m = img[tx.y[rows], tx.x[rows]], med[tx.y[rows], tx.x[rows]]
    lit = m > 0.05 * img[r.lightmaps.coverage[0]].mean()
    assert not (lit & (v == 0)).any()
    assert (lit & (v < 0.4 * m)).sum() <= 2  # a contact shadow's corner may be that dark


def test_the_ceiling_behind_the_cornell_lamp_is_in_a_gap_at_128():
    # The lamp hangs 1 mm under the ceiling. At --resolution 128 (13 mm texels) the probes of the
    # ceiling's samples behind it met the lamp's back within their push radius (0.75 texel; the
    # probes tilted 10 degrees meet it 5.8 mm away) and moved the samples through it, under the
    # lamp into the room: none was in a gap, and they took the open ceiling's light. At 256 the
    # radius fell short of the lamp and they were. Now the back of a sheet parallel to the sample's
    # surface pushes no sample, at any resolution: the ceiling's texels wholly behind the lamp (their
    # squares inside its outline, pulled in by a texel's diagonal) are all in the gap, valid, and
    # their samples stay on the ceiling.
    from lightbake.rays.tracer import Tracer
    s = load.load(fixtures.CORNELL_BOX)
    gn, cy = s.geometric_normals, s.positions[:, :, 1].mean(1)
    top = cy.max()
    lamp = np.flatnonzero((gn[:, 1] < -0.99) & (cy < top - 1e-4) & (cy > top - 0.01))
    ceiling = np.flatnonzero((gn[:, 1] < -0.99) & (cy > top - 1e-5))
    lo, hi = s.positions[lamp].reshape(-1, 3).min(0), s.positions[lamp].reshape(-1, 3).max(0)
    for n in (128, 256):
        a = unwrap.unwrap(s, Settings(resolution=n))
        tr = Tracer(s, 1)
        try:
            tx = texels.texels(s, a, tr, np.random.default_rng(0))
        finally:
            tr.close()
        live = tx.sample_triangle >= 0
        p = np.where(live[..., None], tx.sample_position, np.nan)
        margin = 1.5 * tx.metres
        inside = ((np.nanmin(p[..., 0], 1) > lo[0] + margin) & (np.nanmax(p[..., 0], 1) < hi[0] - margin)
                  & (np.nanmin(p[..., 2], 1) > lo[2] + margin) & (np.nanmax(p[..., 2], 1) < hi[2] - margin))
        behind = np.isin(tx.triangle, ceiling) & inside
        m = float(np.median(tx.metres[behind]))  # at least half the texels the pulled-in outline holds
        assert behind.sum() >= 0.5 * (hi[0] - lo[0] - 3 * m) * (hi[2] - lo[2] - 3 * m) / m ** 2
        assert tx.covered[behind].all() and tx.valid[behind].all()
        assert np.nanmax(np.abs(p[behind][..., 1] - top)) < 1e-6

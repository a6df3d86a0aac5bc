"""Packing (issue 26): the report's used share against an independent coverage, real assets'
atlases at least 60% used, and the --resolution contract (every atlas at most that a side, one
atlas at the highest density that fits)."""

import json
from pathlib import Path

import numpy as np
import pytest

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import standins
from lightbake.io import load
from lightbake.run import info
from lightbake.run.bake import bake
from lightbake.stages import texels, unwrap

ASSETS = Path(__file__).resolve().parents[1] / "fixtures" / "assets"
WATER_BOTTLE = ASSETS / "WaterBottle" / "WaterBottle.gltf"
LOW_POLY = ASSETS / "LowPoly" / "low-poly.gltf"
USED = 0.6  # issue 26: at least 60% of every atlas inside charts


def _clip_area(tri, x0, y0):
    """Area of triangle tri (3, 2) inside the closed square [x0, x0+1] x [y0, y0+1]: Sutherland-
    Hodgman clipping against the square's four half-planes, then the shoelace formula (another
    method than the separating-axis test the texels stage uses)."""
    poly = [tuple(p) for p in tri]
    for axis, bound, keep_below in ((0, x0, False), (0, x0 + 1, True), (1, y0, False), (1, y0 + 1, True)):
        out = []
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            ina = a[axis] <= bound if keep_below else a[axis] >= bound
            inb = b[axis] <= bound if keep_below else b[axis] >= bound
            if ina:
                out.append(a)
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        poly = out
        if not poly:
            return -1.0  # no point of the closed square: not touched
    xs, ys = np.array([p[0] for p in poly]), np.array([p[1] for p in poly])
    return 0.5 * abs(float(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1))))


def _independent_coverage(uv, w, h):
    """Texels touched by the triangles uv (n, 3, 2) in glTF uv: (positive-area overlaps, touches
    including zero-area contacts), each a set of (x, y)."""
    px = uv.astype(np.float64) * [w, h]
    inside, touched = set(), set()
    for tri in px:
        lo = np.clip(np.floor(tri.min(0)).astype(int), 0, [w - 1, h - 1])
        hi = np.clip(np.floor(tri.max(0)).astype(int), 0, [w - 1, h - 1])
        for y in range(lo[1], hi[1] + 1):
            for x in range(lo[0], hi[0] + 1):
                a = _clip_area(tri, x, y)
                if a >= 0:
                    touched.add((x, y))
                if a > 1e-9:
                    inside.add((x, y))
    return inside, touched


def test_the_reports_used_share_is_the_charts_rasterised_coverage(tmp_path):
    """A draft bake's report gives each atlas's used share; the texels the output's TEXCOORD_1
    triangles touch, found by clipping each triangle against each texel square, give the same
    share: at least the positive-area overlaps, at most those plus the texels a triangle only
    touches along an edge or at a corner (which a conservative rasteriser may count or not:
    bounds that differ by a few texels of thousands, so the check is exact where they agree)."""
    out = tmp_path / "o.glb"
    bake(fixtures.CORNELL_BOX, out, Settings(quality="draft", resolution=64, denoise=False),
         report_path=tmp_path / "report.json")
    report = json.loads((tmp_path / "report.json").read_text())
    (entry,) = report["lightmaps"]
    w, h = entry["width"], entry["height"]
    baked = load.load(out)
    rows = np.flatnonzero(baked.areas > 0)
    inside, touched = _independent_coverage(baked.uv1[rows], w, h)
    lo, hi = len(inside) / (w * h), len(touched) / (w * h)
    assert lo <= entry["used"] + 1e-12 and entry["used"] <= hi + 1e-12
    assert hi - lo < 0.02  # the bounds are tight: the check means something
    assert entry["used"] > 0.5  # a handful of big boxes' charts fill most of the atlas
    d = report["texel_density"]
    assert d["units"] == "texels per metre" and d["p05"] <= d["median"] <= d["p95"]
    # the median against the atlas's own scale: sqrt(uv area in texels / world area) over the surface
    uv = baked.uv1[rows].astype(np.float64) * [w, h]
    uv_area = 0.5 * np.abs((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                           - (uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0]))
    overall = np.sqrt(uv_area.sum() / baked.areas[rows].sum())
    assert d["p05"] <= overall <= d["p95"]


def test_weighted_quantiles_of_two_values():
    # weights 1 and 3 centred on 0 and 10: cumulative 0.5 at 0, 2.5 at 10; the median (2.0) lies
    # 3/4 of the way
    q = texels.weighted_quantiles(np.array([10.0, 0.0]), np.array([3.0, 1.0]), (0.5, 0.0, 1.0))
    assert q == pytest.approx([7.5, 0.0, 10.0])


@pytest.mark.parametrize("path", [WATER_BOTTLE, LOW_POLY], ids=["WaterBottle", "LowPoly"])
def test_fast_assets_use_most_of_their_atlas_at_the_default(path):
    """At the default --resolution 256 each atlas of the bake's geometry (lightbake info runs the
    bake's sides, unwrap and texels) is one, at most 256 a side, and at least 60% inside charts:
    LowPoly 84.4% and WaterBottle 66.9% packed by footprints (stages.packing), 49.4% and 64.9%
    with --packing xatlas, whose ring of a texel round each of LowPoly's 880 charts of 5 to 30
    texels held it near 50% (docs/benchmarks.md, "Packed by footprints")."""
    f = info.describe(path, Settings(resolution=256))
    assert len(f["atlases"]) == 1 and max(f["atlases"][0]) <= 256
    assert min(f["used"]) >= USED


def test_resolution_contract_many_small_charts(tmp_path):
    """The helmet stand-in (1,300 charts, most a few texels): one atlas at most --resolution a
    side, at 256 and 512, whose side is within 15% of it: the fit packs the charts at a density a
    model predicts and corrects it once, and xatlas's packer varies its side by several percent
    from one density to the next (0.89 to 0.99 of --resolution measured on the assets of
    benchmarks/unwrap.py --assets); at 64 the charts cannot fit one and several of 64 x 64 are made."""
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    s = load.load(path)
    for n in (256, 512):
        a = unwrap.unwrap(s, Settings(resolution=n))
        assert a.count == 1 and a.sizes.max() <= n and a.sizes.max() >= 0.85 * n
    notes = []
    a = unwrap.unwrap(s, Settings(resolution=64), notes)
    assert a.count > 1 and (a.sizes == 64).all()
    assert any("do not fit one at any density" in n for n in notes)


def _bilinear_reads(a, tris, w, h, steps=12):
    """(texel index, chart) pairs that bilinear lookups at points of the triangles read: points on
    a barycentric grid of `steps` a side on each triangle, each reading the 2 x 2 texels round it."""
    g = np.linspace(0, 1, steps)
    u, v = np.meshgrid(g, g)
    keep = (u + v) <= 1
    bary = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], 1)
    px = a.uv[tris].astype(np.float64) * [w, h]
    pts = np.einsum("pk,tkd->tpd", bary, px).reshape(-1, 2)
    chart = np.repeat(a.chart[tris], len(bary))
    x0, y0 = np.floor(pts[:, 0] - 0.5).astype(np.int64), np.floor(pts[:, 1] - 0.5).astype(np.int64)
    reads = [np.stack([np.clip(y0 + dy, 0, h - 1) * w + np.clip(x0 + dx, 0, w - 1), chart], 1)
             for dx in (0, 1) for dy in (0, 1)]
    return np.unique(np.concatenate(reads), axis=0)


def test_no_chart_reads_another_charts_texels(tmp_path):
    """Bilinear filtering anywhere on a chart reads only texels of that chart or texels no other
    chart covers or reads (its own footprint): on the helmet stand-in at 256, 1,272 charts packed by
    their footprints (the default), which touch. (xatlas's own bilinear option at padding 0 let
    8,317 texels be read by two charts here.)"""
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    s = load.load(path)
    a = unwrap.unwrap(s, Settings())
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    w, h = (int(x) for x in a.sizes[0])
    reads = _bilinear_reads(a, np.flatnonzero((a.atlas == 0) & (s.areas > 0)), w, h)
    _, readers = np.unique(reads[:, 0], return_counts=True)
    assert (readers == 1).all()
    lookup = tx.lookup[:w * h]
    owner = np.full(w * h, -1)
    owner[lookup >= 0] = tx.chart[lookup[lookup >= 0]]
    assert ((owner[reads[:, 0]] < 0) | (owner[reads[:, 0]] == reads[:, 1])).all()


def test_padding_keeps_its_meaning_of_texels_between_footprints():
    """--padding p: xatlas pads each chart by 1 + ceil(p / 2) on every side (1 holds the bilinear
    footprint), so footprints are at least p apart; 0 lets them touch."""
    assert [unwrap.xatlas_padding(p) for p in (0, 1, 2, 3, 4)] == [1, 2, 2, 3, 3]


@pytest.mark.slow
@pytest.mark.parametrize("name, resolution", [(n, r) for n in ("truck", "WaterBottle", "helmet", "LowPoly")
                                              for r in (256, 512, 1024)])
def test_assets_use_most_of_their_atlas(tmp_path, name, resolution):
    """Issue 26's 60% on every asset at 256, 512 and 1024 (docs/benchmarks.md, "Packed by
    footprints": 65% to 89%; with --packing xatlas the helmet and LowPoly at 256 were not)."""
    path = {"WaterBottle": WATER_BOTTLE, "LowPoly": LOW_POLY}.get(name)
    if path is None:
        path = tmp_path / f"{name}.glb"
        getattr(standins, name)(path)
    f = info.describe(path, Settings(resolution=resolution))
    assert len(f["atlases"]) == 1 and max(f["atlases"][0]) <= resolution
    assert min(f["used"]) >= USED


@pytest.mark.slow
@pytest.mark.parametrize("decimated", [False, True], ids=["interior", "decimated"])
@pytest.mark.parametrize("resolution", [256, 1024])
def test_a_sponza_size_interior_fits_one_atlas(tmp_path, decimated, resolution):
    """One atlas at most --resolution a side, at least 60% used, also at 256, where xatlas's
    packing took 4 atlases for its 4,086 charts (6 before issue 26): 74.5% and 82.7% at 256,
    95.4% and 96.1% at 1024 measured."""
    from lightbake.fixtures import interior
    path = tmp_path / "interior.glb"
    (standins.decimated_interior if decimated else interior.interior)(path)
    s = load.load(path)
    a = unwrap.unwrap(s, Settings(resolution=resolution))
    assert a.count == 1 and a.sizes.max() <= resolution
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    assert min(texels.used_share(tx, a.sizes)) >= USED


def test_the_viewers_density_scale_is_centred_on_the_reports_median(tmp_path):
    """The viewer's uv-density mode colours triangles about the area-weighted median of texels
    per metre it computes from the file (TEXCOORD_1, positions, the lightmap's size); the report's
    texel_density median is the same figure from the bake's own arrays: they agree to float32
    rounding of the written uvs and positions (1e-4 relative)."""
    from lightbake.viewer import render
    from lightbake.viewer import scene as vscene
    out = tmp_path / "o.glb"
    bake(LOW_POLY, out, Settings(quality="draft", denoise=False), report_path=tmp_path / "report.json")
    median = json.loads((tmp_path / "report.json").read_text())["texel_density"]["median"]
    ctx = render.headless_context()
    try:
        r = render.Renderer(ctx, vscene.read(out))
        assert r.density_mid == pytest.approx(median, rel=1e-4)
    finally:
        ctx.release()


def _placed_footprints(charts, placement):
    """Each chart's footprint as placed, rasterised on its own: a list of sets of texel indices."""
    from lightbake.stages import packing
    out = []
    for k in range(charts.count):
        tris = charts.triangles[charts.start[k]:charts.start[k + 1]]  # already shrunk (charts_of)
        px = packing.local_points(charts, np.full(tris.size // 2, k), tris.reshape(-1, 2), placement).reshape(-1, 3, 2)
        own = packing.footprint_owners(px, np.zeros(len(px), np.int32),
                                       np.full((placement.height, placement.width), -1, np.int32))
        out.append(set(np.flatnonzero(own.reshape(-1) >= 0).tolist()))
    return out


def _charts(triangles_per_chart):
    from lightbake.stages import packing
    tris = np.concatenate(triangles_per_chart).astype(np.float64)
    start = np.r_[0, np.cumsum([len(t) for t in triangles_per_chart])].astype(np.int64)
    n = len(triangles_per_chart)
    return packing.Charts(tris, start, np.arange(n), np.zeros((n, 2)), np.ones(n))


def test_a_tiny_chart_s_footprint_is_two_by_two_texels():
    """A chart 0.3 texels across, at its best sub-texel offset, is read by bilinear filtering on
    2 x 2 texels (xatlas reserved the texel it touches grown by one on every side: 9, or 16 where
    it straddles two); a chart of 3.4 x 0.6 texels on 5 x 2. A footprint holds the texel centres
    in [o - R, o + e + R] along each axis (R just over one texel): at the best offset o, the whole
    part of e + 2R."""
    from lightbake.stages import packing
    tiny = _charts([np.array([[[0, 0], [0.3, 0], [0, 0.3]]])])
    placed = packing.pack(tiny, 1.0, 8)
    assert [len(f) for f in _placed_footprints(tiny, placed)] == [4]
    bar = _charts([np.array([[[0, 0], [3.4, 0], [3.4, 0.6]], [[0, 0], [3.4, 0.6], [0, 0.6]]])])
    placed = packing.pack(bar, 1.0, 16)
    assert [len(f) for f in _placed_footprints(bar, placed)] == [10]


def test_footprints_never_overlap_and_fill_the_atlas():
    """300 random charts of 1 to 4 triangles, 0.2 to 6 texels across, fitted into 64 x 64: no
    texel lies in two placed footprints, each footprint inside the atlas, the atlas at most 64 a
    side, and the footprints fill at least 70% of it (first fit, largest first: 80-90% measured
    on such sets); a scale 1.15 times the fit's (its bracket's step) does not fit."""
    from lightbake.stages import packing
    rng = np.random.default_rng(5)
    shapes = []
    for _ in range(300):
        size = rng.uniform(0.2, 6.0)
        shapes.append(rng.uniform(0, size, (rng.integers(1, 5), 3, 2)))
    charts = _charts(shapes)
    placement = packing.fit(charts, 64)
    assert placement is not None and max(placement.width, placement.height) <= 64
    feet = _placed_footprints(charts, placement)
    every = [t for f in feet for t in f]
    assert len(every) == len(set(every))
    assert len(every) >= 0.7 * placement.width * placement.height
    assert packing.pack(charts, placement.scale * packing.STEP ** 2, 64) is None
    # --padding 2: each footprint grown by a texel all round is still apart from every other (in
    # 128 x 128: 300 footprints of at least 4 x 4 do not fit 64 x 64)
    assert packing.fit(charts, 64, padding=2) is None
    padded = packing.fit(charts, 128, padding=2)
    grown = []
    for f in _placed_footprints(charts, padded):
        cells = {(t // padded.width + dy, t % padded.width + dx) for t in f for dy in (-1, 0, 1) for dx in (-1, 0, 1)}
        grown.append(cells)
    every = [c for g in grown for c in g]
    assert len(every) == len(set(every)) and max(padded.width, padded.height) <= 128


def test_charts_sharing_export_vertices_move_as_one_unit():
    """xatlas gives the triangles it leaves out of every chart vertices at uv 0, shared among
    them; packing keeps each export vertex's uv its triangles' uv by moving such charts as one."""
    from lightbake.core.data import Atlas
    from lightbake.stages import packing
    uv = np.zeros((3, 3, 2), np.float32)
    indices = [np.array([[0, 1, 2], [3, 4, 5], [5, 6, 7]])]
    atlas = Atlas(uv=uv, atlas=np.zeros(3, np.int32), chart=np.array([0, 1, 2], np.int32),
                  sizes=np.array([[8, 8]], np.int32), vertex_map=[None], indices=indices,
                  vertex_uv=[np.zeros((8, 2), np.float32)], reused=np.zeros(1, bool), texels_per_metre=1.0,
                  patch_group=np.array([0, 1, 2], np.int32))
    assert packing.units(atlas, np.array([0])).tolist() == [0, 1, 1]


def test_a_ring_texel_takes_the_light_of_the_chart_whose_footprint_holds_it():
    """Texel (1, 0) is uncovered; chart 7 covers (0, 0) and (0, 1) beside it (more weight), chart 3
    covers (2, 0); the footprint of chart 3 holds (1, 0): it gets chart 3's light, where the ring
    fill without owners gives it chart 7's."""
    from lightbake.io.images import own_ring
    image = np.zeros((2, 3, 1), np.float32)
    coverage = np.zeros((2, 3), bool)
    charts = np.full((2, 3), -1, np.int32)
    for (y, x), c, v in (((0, 0), 7, 1.0), ((1, 0), 7, 1.0), ((1, 1), 7, 1.0), ((0, 2), 3, 5.0)):
        image[y, x], coverage[y, x], charts[y, x] = v, True, c
    owner = np.where(coverage, charts, -1)
    owner[0, 1] = 3
    ring, value = own_ring(image, coverage, charts, owner)
    assert ring[0, 1] and value[0, 1, 0] == pytest.approx(5.0)
    ring, value = own_ring(image, coverage, charts)
    assert ring[0, 1] and value[0, 1, 0] == pytest.approx(1.0)


def test_either_packing_on_the_helmet_stand_in(tmp_path):
    """The helmet stand-in at 256: packed by footprints (the default) over 60% used and marked so
    (Atlas.footprints, which the ring fill asks), with --packing xatlas under 50% (44.4% measured)
    and not marked; at 64, where the charts cannot fit one atlas at any density, xatlas's several."""
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    s = load.load(path)
    for packing, low, high in (("footprints", USED, 1.0), ("xatlas", 0.0, 0.5)):
        a = unwrap.unwrap(s, Settings(resolution=256, packing=packing))
        assert a.footprints == (packing == "footprints") and a.count == 1 and a.sizes.max() <= 256
        used = min(texels.used_share(texels.texels(s, a, None, np.random.default_rng(0)), a.sizes))
        assert low <= used < high
    small = unwrap.unwrap(s, Settings(resolution=64))
    assert small.count > 1 and not small.footprints

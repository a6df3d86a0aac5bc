"""stages.nets: xatlas's charts joined along shared edges by rigid unfolding (issue 26)."""

import json

import numpy as np
import pytest

from lightbake.core.settings import Settings
from lightbake.fixtures import standins
from lightbake.io import load
from lightbake.stages import nets, texels, unwrap

# A unit cube's six faces, each a quad (4 corners, counter-clockwise from outside).
CUBE = np.array([[[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], [[1, 0, 0], [0, 0, 0], [0, 1, 0], [1, 1, 0]],
                 [[1, 0, 1], [1, 0, 0], [1, 1, 0], [1, 1, 1]], [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]],
                 [[0, 1, 1], [1, 1, 1], [1, 1, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]]], float)


def _cube_charts(scale=None, seed=3):
    """The cube as six charts, each face a unit square in uv at its own random rotation and place
    (face 0 scaled by `scale` if given): uv (24, 2), faces (12, 3), chart (12,), weld (24,), positions (24, 3)."""
    rng = np.random.default_rng(seed)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    uv = []
    for k in range(6):
        a = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        uv.append((square * (scale if (scale and k == 0) else 1.0)) @ rot.T + rng.uniform(-20, 20, 2))
    uv = np.concatenate(uv)
    faces = np.concatenate([[[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]] for k in range(6)])
    positions = CUBE.reshape(-1, 3)
    _, weld = np.unique(positions, axis=0, return_inverse=True)
    return uv, faces, np.repeat(np.arange(6), 2), weld.reshape(-1), positions


def _area(uv, faces):
    t = uv[faces]
    return 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))


def _segment_distance(p, a, b):
    d = b - a
    s = np.clip(((p - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + s[..., None] * d), axis=-1)


def _triangle_distance(a, b):
    """Least distance between two non-overlapping uv triangles (3, 2): the slow reference."""
    return min(_segment_distance(p, t[k], t[(k + 1) % 3]) for s, t in ((a, b), (b, a)) for p in s for k in range(3))


def _covered_twice(uv, faces, step=0.01):
    """Sample points of a fine grid over the charts inside two or more triangles (strictly)."""
    lo, hi = uv.min(0), uv.max(0)
    g = np.stack(np.meshgrid(np.arange(lo[0], hi[0], step) + step / 3, np.arange(lo[1], hi[1], step) + step / 7), -1).reshape(-1, 2)
    count = np.zeros(len(g), int)
    for f in faces:
        t = uv[f]
        e = [t[(k + 1) % 3] - t[k] for k in range(3)]
        s = [e[k][0] * (g[:, 1] - t[k][1]) - e[k][1] * (g[:, 0] - t[k][0]) for k in range(3)]
        count += ((s[0] > 1e-9) & (s[1] > 1e-9) & (s[2] > 1e-9)) | ((s[0] < -1e-9) & (s[1] < -1e-9) & (s[2] < -1e-9))
    return int((count > 1).sum())


def test_a_cube_unfolds_into_one_net_without_stretch_or_overlap():
    """Six charts of a cube join into one net: 5 joins (a tree over the 6 faces), so 24 - 2 x 5 =
    14 distinct vertices, as every net of a cube has; each triangle keeps its uv area (rigid
    moves: 0.5 to float64 rounding); no point of the net lies in two triangles."""
    uv, faces, chart, weld, _ = _cube_charts()
    out_uv, out_faces, out_chart, stats = nets.merge(uv, faces, chart, weld, clearance=0.0)
    assert stats[5] == 5 and (out_chart == 0).all()
    assert len(np.unique(out_faces)) == 14
    assert _area(out_uv, out_faces) == pytest.approx(np.full(12, 0.5), abs=1e-9)
    assert _covered_twice(out_uv, out_faces) == 0


@pytest.mark.parametrize("clearance", [1.5, 0.5])
def test_parts_of_a_net_that_share_no_point_keep_the_clearance(clearance):
    """Every pair of triangles of one net that share no 3D position is at least `clearance` apart
    in uv (checked by the slow reference distance). At 1.5 (more than a face) a cube's opposite
    faces cannot both be in one net: the cube stays in 4 nets, whose triangles all share a point
    with each other (no pair to check); at 0.5 one net holds pairs that share none, and each is
    checked."""
    uv, faces, chart, weld, _ = _cube_charts()
    out_uv, out_faces, out_chart, stats = nets.merge(uv, faces, chart, weld, clearance=clearance)
    checked = 0
    for i in range(12):
        for j in range(i + 1, 12):
            if out_chart[i] == out_chart[j] and not set(weld[faces[i]]) & set(weld[faces[j]]):
                assert _triangle_distance(out_uv[out_faces[i]], out_uv[out_faces[j]]) >= clearance - 1e-9
                checked += 1
    if clearance > 1:
        assert len(np.unique(out_chart)) == 4
    else:
        assert checked > 0
    assert _covered_twice(out_uv, out_faces) == 0


def test_near_parts_facing_the_same_way_need_no_clearance_but_opposite_sides_do():
    """With positions, two parts within the clearance in 3D that face the same way may be near in
    uv; a cube's opposite faces (normals opposed, 1 apart in 3D) still may not: at clearance 1.5
    the cube stays in two nets or more, while adjacent-facing parts are joined as before."""
    uv, faces, chart, weld, positions = _cube_charts()
    _, _, out_chart, _ = nets.merge(uv, faces, chart, weld, 1.5, positions)
    _, _, apart, _ = nets.merge(uv, faces, chart, weld, 1.5)
    # with positions: two nets of six triangles; without, the clearance keeps four
    assert len(np.unique(out_chart)) == 2 < len(np.unique(apart)) == 4
    for i in range(12):
        for j in range(12):
            normal = [np.cross(*(positions[faces[k]][1:] - positions[faces[k]][0])) for k in (i, j)]
            if out_chart[i] == out_chart[j] and np.dot(*normal) < 0:
                pytest.fail("opposite faces in one net")


@pytest.mark.parametrize("scale, joined", [(1.05, False), (1.01, True)])
def test_edges_of_unequal_length_are_not_joined(scale, joined):
    """A chart whose copy of an edge is 5% longer than its neighbour's is not joined to it (the
    join would stretch the triangles beside the edge); 1% is within LENGTH_TOLERANCE (2%)."""
    uv, faces, chart, weld, _ = _cube_charts(scale=scale)
    _, _, out_chart, _ = nets.merge(uv, faces, chart, weld, clearance=0.0)
    assert (out_chart[0] == out_chart[2:]).any() == joined


def test_nets_on_the_helmet_stand_in(tmp_path, monkeypatch):
    """The helmet stand-in at 256 (its 150 panels are boxes, its bolts and hoses capped
    cylinders): nets leave at most 60% of xatlas's charts (1,272 -> 649 measured). Each of
    xatlas's charts keeps its shape: the ratio of a triangle's density with and without nets is
    one figure over each of xatlas's charts, to 1.5% (a join snaps an edge whose two copies differ
    by up to 2% in length, which moves its ends by up to 1% of it); the spread of density over the
    surface (texels.texel_density, p95 over p05) is no wider than without nets (xatlas packs
    some small charts larger than their area asks: nets have fewer of them). And no bilinear
    lookup reads a texel whose surface is more than 6 texels from the point looked up, or faces
    away from it (a leak between parts of a net; within a chart a lookup reads texels within 1.5
    texels in uv, more with xatlas's stretch and its enlarged small charts, and a ring texel
    holds its covered neighbours', 1.5 further: 6 bounds it with a margin, while the parts of a
    net kept apart are at least nets.CLEARANCE, 4.2 texels, apart in uv and anywhere in 3D)."""
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    s = load.load(path)
    settings = Settings(resolution=256, packing="xatlas")  # the nets as xatlas packs them (its enlarged small charts)
    monkeypatch.setattr(unwrap, "NETS", True)  # off by default (unwrap.NETS says why)
    a = unwrap.unwrap(s, settings)
    monkeypatch.setattr(unwrap, "NETS", False)
    plain = unwrap.unwrap(s, settings)
    assert a.count == 1 and a.sizes.max() <= 256
    assert len(np.unique(a.chart)) <= 0.6 * len(np.unique(plain.chart))
    live = s.areas > 0
    corners = np.arange(3 * len(s.areas)).reshape(-1, 3)
    density = np.sqrt(_area(a.uv.reshape(-1, 2).astype(np.float64) * a.sizes[0], corners) / s.areas.clip(1e-300))
    base = np.sqrt(_area(plain.uv.reshape(-1, 2).astype(np.float64) * plain.sizes[0], corners) / s.areas.clip(1e-300))
    big = live & (base ** 2 * s.areas > 1.0)  # triangles of a texel or more: float32 uvs hold their area to 1e-4
    ratio = density[big] / base[big]
    chart = plain.chart[big]
    order = np.argsort(chart, kind="stable")
    first = np.r_[0, np.flatnonzero(np.diff(chart[order])) + 1]
    per_chart = np.repeat(ratio[order][first], np.diff(np.r_[first, len(order)]))
    assert ratio[order] / per_chart == pytest.approx(np.ones(big.sum()), abs=0.015)
    spread, spread_plain = (texels.texel_density(s, x) for x in (a, plain))
    assert spread["p95"] / spread["p05"] <= 1.02 * spread_plain["p95"] / spread_plain["p05"]
    worst, away = _leaks(s, a)
    assert worst <= 6.0 and away == 0
    # Atlas.patch_group: xatlas's charts as they were before the joins (the same partition of the
    # triangles as without nets), each inside one net; without nets, the charts themselves.
    pieces = len(np.unique(plain.chart))
    assert len(np.unique(np.stack([a.patch_group, plain.chart], 1), axis=0)) == pieces == len(np.unique(a.patch_group))
    assert len(np.unique(np.stack([a.patch_group, a.chart], 1), axis=0)) == pieces
    assert (plain.patch_group == plain.chart).all()


def test_patch_groups_number_the_pieces_of_a_net_apart_and_leave_other_charts_alone():
    """Charts 0 (three pieces joined), 1 (one), 2 (two) and -1 (not lightmapped): chart 1 keeps
    its id, the five pieces of 0 and 2 get 3, 4, 5 (in chart 0) and 6, 7 (in chart 2)."""
    chart = np.array([0, 0, 0, 0, 1, 1, 2, 2, -1])
    before = np.array([4, 4, 7, 9, 2, 2, 0, 3, -1])
    group = nets.patch_groups(chart, before)
    assert group.dtype == np.int32
    assert group.tolist() == [3, 3, 4, 5, 1, 1, 6, 7, -1]
    assert nets.patch_groups(chart, chart).tolist() == chart.tolist()


def _leaks(s, a):
    live = s.areas > 0
    tx = texels.texels(s, a, None, np.random.default_rng(0))
    w, h = (int(x) for x in a.sizes[0])
    has = tx.sample_triangle >= 0
    where = np.where(has[..., None], tx.sample_position, 0.0).sum(1) / np.maximum(has.sum(1), 1)[:, None]
    texel_metres = 1.0 / a.texels_per_metre
    rows = np.flatnonzero(live)
    g = np.linspace(0, 1, 8)
    u, v = np.meshgrid(g, g)
    keep = (u + v) <= 1
    bary = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], 1)
    px = np.einsum("pk,tkd->tpd", bary, a.uv[rows].astype(np.float64) * [w, h]).reshape(-1, 2)
    world = np.einsum("pk,tkd->tpd", bary, s.positions[rows].astype(np.float64)).reshape(-1, 3)
    tri = np.repeat(rows, len(bary))
    n = np.cross(s.positions[:, 1] - s.positions[:, 0], s.positions[:, 2] - s.positions[:, 0]).astype(np.float64)
    n /= np.linalg.norm(n, axis=1).clip(1e-300)[:, None]
    x0, y0 = np.floor(px[:, 0] - 0.5).astype(int), np.floor(px[:, 1] - 0.5).astype(int)
    worst, away = 0.0, 0
    for dx in (-1, 0, 1, 2):  # the 2 x 2 read, and the covered neighbours a read ring texel holds
        for dy in (-1, 0, 1, 2):
            x, y = np.clip(x0 + dx, 0, w - 1), np.clip(y0 + dy, 0, h - 1)
            k = tx.lookup[y * w + x]
            ok = (k >= 0) & (tx.chart[np.maximum(k, 0)] == a.chart[tri])
            kk = k[ok]
            worst = max(worst, float((np.linalg.norm(where[kk] - world[ok], axis=1) / texel_metres).max()))
            away += int(((n[tx.triangle[kk]] * n[tri[ok]]).sum(1) < -0.5).sum())
    return worst, away


def _three_squares(k):
    """Squares A, B, C of side k on three faces of a cube's corner (A at z = 0, B at x = k, C at
    y = k; each pair shares an edge), each its own chart at a random place: uv, faces, chart, weld."""
    quads = np.array([[[0, 0, 0], [k, 0, 0], [k, k, 0], [0, k, 0]],
                      [[k, 0, 0], [k, 0, k], [k, k, k], [k, k, 0]],
                      [[0, k, 0], [k, k, 0], [k, k, k], [0, k, k]]], float)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * k
    rng = np.random.default_rng(5)
    uv = np.concatenate([square + rng.uniform(-100, 100, 2) for _ in range(3)])
    faces = np.concatenate([[[4 * q, 4 * q + 1, 4 * q + 2], [4 * q, 4 * q + 2, 4 * q + 3]] for q in range(3)])
    _, weld = np.unique(quads.reshape(-1, 3), axis=0, return_inverse=True)
    return uv, faces, np.repeat(np.arange(3), 2), weld.reshape(-1)


@pytest.mark.parametrize("k, margin, nets_left", [(10.0, 3.0, 2), (10.0, -1.0, 1), (2.0, 3.0, 1), (20.0, 3.0, 2),
                                                  (40.0, 3.0, 3)])
def test_a_join_is_made_only_where_the_footprint_does_not_grow(k, margin, nets_left):
    """Three k x k squares, each with a margin c: two in a strip take (2k + c)(k + c), less than
    2 (k + c)^2 apart by c (k + c), a share c / (2 (k + c)) of it, which must be SAVING (5%) or
    more: so for k < 27 at c = 3 (k = 20: 6.5%, joined; k = 40: 3.5%, all three stay apart). The
    third as an L makes a 2k x 2k box, (2k + c)^2, against (2k + c)(k + c) + (k + c)^2 apart:
    larger for k > (1 + sqrt 5) c / 2 = 4.9 at c = 3. So at k = 10 the third stays apart (2 nets;
    1 without the footprint test) and at k = 2 all three join.
    (Three faces round a cube's corner unfold only into an L: the third square joins either end
    of the strip along the edge it shares with it, at a right angle.)"""
    uv, faces, chart, weld = _three_squares(k)
    _, _, out_chart, _ = nets.merge(uv, faces, chart, weld, clearance=0.0, margin=margin)
    assert len(np.unique(out_chart)) == nets_left


def test_where_the_fit_keeps_landing_under_the_nets_floor_the_charts_stay_as_xatlas_made_them(tmp_path, monkeypatch):
    """nets.GROWTH_MARGIN 0.5 puts the nets' floor at twice the fit model's estimate, so the fit
    lands under it every time: after nets.REFITS nets made again, the unwrap packs xatlas's charts
    as they are: the same charts (the same partition of the triangles) as without nets, in one
    atlas of at most 256 a side (fitted from another first packing, so not the same layout)."""
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    s = load.load(path)
    settings = Settings(resolution=256)
    monkeypatch.setattr(nets, "GROWTH_MARGIN", 0.5)
    monkeypatch.setattr(unwrap, "NETS", True)
    fell_back = unwrap.unwrap(s, settings)
    monkeypatch.setattr(unwrap, "NETS", False)
    plain = unwrap.unwrap(s, settings)
    assert fell_back.count == 1 and fell_back.sizes.max() <= 256
    pairs = len(np.unique(np.stack([fell_back.chart, plain.chart], 1), axis=0))
    assert pairs == len(np.unique(plain.chart)) == len(np.unique(fell_back.chart))
    assert len(np.unique(plain.chart)) > 1000  # the helmet's 1,272 charts: none joined
    assert (fell_back.patch_group == fell_back.chart).all()


def test_join_creases_turns_the_nets_on_for_one_bake(tmp_path, capsys):
    """`--join-creases` (Settings.join_creases; unwrap.NETS stays off): the helmet stand-in at 256
    goes from 44.4% of its atlas inside charts to 57.7% (28,777 -> 37,151 texels, measured: the
    packer is deterministic), in `lightbake info` and in a bake's report alike; the report's
    settings say so, and the cache keys the geometry by it (a bake with nets is not a bake
    without). The bounds sit between the two figures, so that a flag that did nothing fails. With
    xatlas's packing (--packing xatlas), whose rings the nets save."""
    from lightbake.cli.main import main
    from lightbake.run import cache
    path = tmp_path / "helmet.glb"
    standins.helmet(path)
    reports = {}
    for flags in ([], ["--join-creases"]):
        out = tmp_path / ("joined" if flags else "plain") / "helmet.glb"
        assert main(["bake", str(path), "-o", str(out), "--resolution", "256", "--quality", "draft", "--packing", "xatlas",
                     *flags]) == 0
        reports[bool(flags)] = json.loads(out.with_suffix(".report.json").read_text())
    plain, joined = reports[False], reports[True]
    assert joined["settings"]["join_creases"] is True and plain["settings"]["join_creases"] is False
    assert len(joined["lightmaps"]) == len(plain["lightmaps"]) == 1
    assert plain["lightmaps"][0]["used"] < 0.5 < 0.55 < joined["lightmaps"][0]["used"]
    assert joined["texels"] >= 1.2 * plain["texels"]
    capsys.readouterr()
    assert main(["info", str(path), "--resolution", "256", "--join-creases", "--packing", "xatlas"]) == 0
    assert f"{100 * joined['lightmaps'][0]['used']:.1f}%" in capsys.readouterr().out
    s = load.load(path)
    assert cache.geometry_key(s, Settings()) != cache.geometry_key(s, Settings(join_creases=True))


def test_join_creases_says_where_it_cannot_apply(tmp_path, monkeypatch):
    """Where the unwrap cannot join charts it says so in the bake's warnings: a scene whose own
    TEXCOORD_1 is reused (no charts are made), and one charted in two steps (--cache on a scene
    of unwrap.TWO_STEP_TRIANGLES or more: charts without 3D edges); without the flag, no note."""
    from lightbake import fixtures
    from lightbake.run.bake import bake
    lit = tmp_path / "lit" / "cornell.glb"
    bake(fixtures.CORNELL_BOX, lit, Settings(quality="draft", resolution=32))
    notes = []
    unwrap.unwrap(load.load(lit), Settings(resolution=32, join_creases=True), notes)
    assert any("--join-creases is not applied" in n and "TEXCOORD_1 is reused" in n for n in notes)
    monkeypatch.setattr(unwrap, "TWO_STEP_TRIANGLES", 1)
    scene = load.load(fixtures.CORNELL_BOX)
    for flag in (True, False):
        notes = []
        unwrap.unwrap(scene, Settings(resolution=32, join_creases=flag, cache=str(tmp_path / "cache")), notes)
        assert any("--join-creases is not applied" in n and "--cache" in n for n in notes) == flag

"""Numerical stability on stiff and extreme cases (issue 4, item 5)."""

import numpy as np
import pygltflib as gl
import pytest
import stages

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.fixtures.analytic import add_quad, box_faces
from lightbake.io import gltfdoc, load
from lightbake.io.images import read_exr
from lightbake.rays.tracer import Tracer
from lightbake.run.bake import bake


def _lamp(doc, intensity, at):
    doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": intensity}]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    gltfdoc.add_node(doc, "lamp", translation=at, extensions={"KHR_lights_punctual": {"light": 0}})


@pytest.fixture(scope="module")
def cornell_with_bulb(tmp_path_factory):
    """The Cornell box plus a point light, so both light kinds are checked for scale."""
    path = tmp_path_factory.mktemp("scale") / "base.glb"
    doc = gl.GLTF2().load(str(fixtures.CORNELL_BOX))
    doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 0.2}]}}
    doc.extensionsUsed.append("KHR_lights_punctual")
    doc.nodes.append(gl.Node(name="bulb", translation=[0.1, 0.4, 0.1], extensions={"KHR_lights_punctual": {"light": 0}}))
    doc.scenes[0].nodes.append(len(doc.nodes) - 1)
    doc.save_binary(str(path))
    res = bake(path, path.with_name("ref.glb"), Settings(quality="medium", resolution=128))
    return path, read_exr(str(path.with_name("ref_lightmap0.exr"))), res.lightmaps.coverage[0]


@pytest.mark.parametrize("scale,offset", [(1e-3, 0.0), (1e4, 0.0), (1.0, 1e5)])
def test_same_lightmap_at_any_scale_and_far_from_the_origin(tmp_path, cornell_with_bulb, scale, offset):
    base, ref, cov = cornell_with_bulb
    p = analytic.transformed(base, tmp_path / "moved.glb", scale, (offset, 0, 0))
    bake(p, tmp_path / "o.glb", Settings(quality="medium", resolution=128))
    img = read_exr(str(tmp_path / "o_lightmap0.exr"))
    # Same seed, same relative geometry: the same rays up to float rounding of the input.
    rel = np.sqrt(((img[cov] - ref[cov]) ** 2).mean()) / ref[cov].mean()
    assert rel < 1e-5


def test_float32_positions_far_from_the_origin_leak_unless_recentred(tmp_path):
    # Why Scene keeps float64 positions and the tracer recentres before casting to float32: at
    # 100 km, float32's spacing is 8 mm. Rays from inside a closed 1 m room must all meet a wall.
    p = analytic.closed_box(tmp_path / "far.glb", 0.5, 1.0, offset=(1e5, 0, 0))
    s = load.load(p)
    tri, pts, n, d = stages.rays_from_surfaces(s, 20000)
    ours = Tracer(s)
    hit, *_ , front = ours.intersect(ours.lift(pts, n), d)
    assert front.all()
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene
    naive = EmbreeScene()
    TriangleMesh(naive, s.positions.astype(np.float32))
    o = (pts + n * 1e-5).astype(np.float32)
    r = naive.run(o, d.astype(np.float32), output=1)
    own = r["primID"] == tri
    miss = r["geomID"] < 0
    assert (own | miss).mean() > 0.01  # self-hits and escapes: float32 world coordinates are not safe here


def test_float64_residual_needed_to_certify_a_stiff_solve(tmp_path):
    # At albedo 0.999 the error bound is |r| / (1 - 0.999): certifying a 1e-5 bound needs the
    # residual to 1e-8 of B. A closed room lit by its floor alone, solved in float64 to 1e-9:
    # float64 arithmetic confirms it, float32 arithmetic alone makes the same B look 1e-4 off.
    from lightbake.stages import solve
    r = stages.run(analytic.closed_box(tmp_path / "box.glb", 0.999, 1.0), Settings(resolution=32), ff_rays=64)
    q = len(r.patches)
    rho = np.full((q, 3), 0.999)
    E = np.zeros((q, 3))
    E[r.patches.centre[:, 1] < 1e-3] = 1.0
    sol = solve.solve(r.ff, rho, E, r.patches.area, 1e-9)
    B = sol.radiosity[:, 0]
    gap = 1 - 0.999 * r.ff.row_sums.max()
    F64 = r.ff.matrix.astype(np.float64)
    bound64 = np.abs(E[:, 0] + 0.999 * (F64 @ B) - B).max() / gap / B.max()
    F32, B32, E32 = r.ff.matrix.astype(np.float32), B.astype(np.float32), E[:, 0].astype(np.float32)
    bound32 = np.abs(E32 + np.float32(0.999) * (F32 @ B32) - B32).max() / gap / B.max()
    assert bound64 < 1e-8
    assert bound32 > 1e-5  # float32 cannot tell this converged solve from one off by the tolerance


def test_stiff_furnace_converges_without_an_iteration_cap(tmp_path):
    p = analytic.closed_box(tmp_path / "box.glb", 0.999, 1.0)
    # 96: a 95 x 63 atlas (atlases are at most --resolution a side; xatlas's own packing for 64
    # was 86 x 58), whose Monte Carlo source lands within 0.26% of the closed form for seeds 0-3
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=96, solver_tolerance=1e-7))
    sol, pt = res.solution, res.patches
    assert sol.error_bound < 1e-7 and sol.iterations > 0
    # The solver is exact for its own system: against a dense float64 solve of the same F and source.
    from lightbake.stages import solve
    dense = solve.dense_reference(res.form_factors.matrix.toarray().astype(np.float64), pt.albedo, sol.source)
    assert np.abs(sol.radiosity - pt.emission - dense).max() <= 1e-7 * np.abs(dense).max() * 1.01
    # And the bake meets the furnace's closed form to the 0.5% (the source is Monte Carlo).
    np.testing.assert_allclose(sol.radiosity, 1000.0, rtol=0.005)
    assert np.isfinite(res.gathered.value).all()


def test_emitter_a_million_times_brighter_than_another(tmp_path):
    # Two closed furnaces, one 10^6 brighter: power-proportional emitter sampling almost never
    # picks the dim one, so its room is lit through the gather rays' share of the MIS estimate.
    def build(doc, blob):
        for i, (le, x0) in enumerate([(1e6, 0.0), (1.0, 3.0)]):
            m = gltfdoc.add_material(doc, f"wall{i}", (0.5, 0.5, 0.5, 1), emissive=(1, 1, 1), emissive_strength=le)
            for name, c in box_faces((x0, 0, 0), (x0 + 1, 1, 1), inward=True).items():
                add_quad(doc, blob, f"r{i}{name}", c, m)
    res = bake(analytic.write(build, tmp_path / "bright.glb"), tmp_path / "o.glb", Settings(quality="medium", resolution=128))
    tx = res.texels
    x = np.nanmean(tx.sample_position, 1)[:, 0]
    v = res.gathered.value[:, 0]
    assert np.isfinite(v).all()
    for room, ref in ((tx.valid & (x < 2), 2e6), (tx.valid & (x > 2), 2.0)):
        w = tx.area[room]
        assert (w @ v[room]) / w.sum() == pytest.approx(ref, rel=0.005)


def test_emitter_smaller_than_a_texel(tmp_path):
    side, h, Le = 0.002, 0.5, 1e5

    def build(doc, blob):
        f = gltfdoc.add_material(doc, "floor", (0, 0, 0, 1))
        add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], f)
        e = gltfdoc.add_material(doc, "led", (0, 0, 0, 1), emissive=(1, 1, 1), emissive_strength=Le)
        s = side / 2
        add_quad(doc, blob, "led", [[-s, h, -s], [s, h, -s], [s, h, s], [-s, h, s]], e)
    res = bake(analytic.write(build, tmp_path / "led.glb"), tmp_path / "o.glb", Settings(quality="medium", resolution=128))
    tx = res.texels
    # A black emitter glows and reflects nothing: it needs no lightmap, still lights the floor.
    assert not res.scene.instances.lightmapped[1]
    assert any("purely emissive" in x["reason"] for x in res.report["left_out"])
    floor = tx.valid
    p = np.nanmean(tx.sample_position, 1)
    d2 = p[:, 0] ** 2 + p[:, 2] ** 2 + h * h
    ref = Le * side * side * (h * h / d2) / (np.pi * d2)  # a small emitter: cos cos A / (pi d^2)
    v, se = res.gathered.value[:, 0], res.gathered.std_error[:, 0]
    assert v[floor].sum() / ref[floor].sum() == pytest.approx(1.0, rel=1e-3)
    assert np.mean(np.abs(v - ref)[floor] < 3 * se[floor] + 1e-9 * ref.max()) > 0.99


def _point_lit(doc, blob, builder, I=10.0, h=1.0):
    builder(doc, blob)
    _lamp(doc, I, (0, 0, h))


def _point_reference(tx, I=10.0, h=1.0):
    live = tx.sample_triangle >= 0
    q = np.nan_to_num(tx.sample_position)
    return np.where(live, I * h / (h * h + q[..., 0] ** 2 + q[..., 1] ** 2) ** 1.5 / np.pi, 0).sum(1) / live.sum(1)


def test_sliver_and_zero_area_triangles(tmp_path):
    def floor(doc, blob):
        m = gltfdoc.add_material(doc, "floor", (0, 0, 0, 1))
        n = 200  # a fan of 200 slivers
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        pos = np.vstack([[0, 0, 0], np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1),
                         [[0.5, 0, 0], [0.5, 0, 0]], [[0.2, 0.2, 0], [0.3, 0.3, 0], [0.4, 0.4, 0]]])
        k = np.arange(n)
        faces = np.vstack([np.stack([np.zeros(n, int), 1 + k, 1 + (k + 1) % n], 1),
                           [[n + 1, n + 2, n + 1], [n + 3, n + 4, n + 5], [0, 0, 0]]])  # zero area, collinear
        gltfdoc.add_node(doc, "fan", gltfdoc.add_mesh(blob, "fan", pos, faces, m, np.tile([0, 0, 1.0], (len(pos), 1)),
                                                      np.zeros((len(pos), 2))))
    p = analytic.write(lambda d, b: _point_lit(d, b, floor), tmp_path / "sliver.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=256))
    tx = res.texels
    assert np.isfinite(res.gathered.value).all()
    np.testing.assert_allclose(res.gathered.value[tx.valid, 0], _point_reference(tx)[tx.valid], rtol=1e-9)
    assert any(x["what"] == "3 triangles" and "zero area" in x["reason"] for x in res.report["left_out"])
    out = gl.GLTF2().load(str(tmp_path / "o.glb"))
    assert sum(out.accessors[p.indices].count for m in out.meshes for p in m.primitives) == 3 * 203


def test_coplanar_overlapping_faces(tmp_path):
    def floor(doc, blob):
        m = gltfdoc.add_material(doc, "floor", (0, 0, 0, 1))
        add_quad(doc, blob, "a", [[-1, -1, 0], [0.5, -1, 0], [0.5, 1, 0], [-1, 1, 0]], m)
        add_quad(doc, blob, "b", [[-0.5, -1, 0], [1, -1, 0], [1, 1, 0], [-0.5, 1, 0]], m)
    p = analytic.write(lambda d, b: _point_lit(d, b, floor), tmp_path / "coplanar.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=256))
    tx = res.texels
    # Neither face shadows the other (no acne), and neither is flagged as inside geometry.
    assert tx.valid.all()
    np.testing.assert_allclose(res.gathered.value[:, 0], _point_reference(tx), rtol=1e-9)


def test_thin_wall_keeps_the_dark_room_dark(tmp_path):
    p = analytic.two_rooms(tmp_path / "rooms.glb", wall=0.01)
    res = bake(p, tmp_path / "o.glb", Settings(quality="medium", resolution=256))
    tx = res.texels
    x = np.nanmean(tx.sample_position, 1)[:, 0]
    lum = res.gathered.value @ [0.2126, 0.7152, 0.0722]
    lit, dark = tx.valid & (x < 1), tx.valid & (x > 1.01)
    mean = lambda m: (tx.area[m] @ lum[m]) / tx.area[m].sum()  # noqa: E731
    assert mean(lit) > 1.0
    assert mean(dark) < 1e-3 * mean(lit)
    assert lum[dark].max() < 1e-3 * mean(lit)


@pytest.mark.parametrize("quality", ["draft", "medium"])
def test_no_leak_under_a_thin_wall_wherever_it_falls_on_the_texel_grid(tmp_path, quality):
    # A 5 mm wall, thinner than a texel (3 cm here), slid over 7 positions so that its foot falls
    # everywhere on the floor's texel grid. Floor texels across its foot keep one side's samples
    # (texels._one_side), a ray that meets such a texel from the other side takes no light, and
    # draft interpolates within visibility regions only. Without these, 14 of 21 positions leaked
    # up to 10% of the lit room's light (medium) and all 21 did in draft.
    for at in np.linspace(0.9, 1.1, 7):
        p = analytic.two_rooms(tmp_path / "r.glb", wall=0.005, at=float(at))
        r = bake(p, tmp_path / "o.glb", Settings(quality=quality, resolution=96, denoise=False))
        live = r.texels.sample_triangle >= 0
        x = np.nanmean(np.where(live, r.texels.sample_position[..., 0], np.nan), 1)
        dark = r.texels.valid & (x > at + 0.005 + 1e-3)
        lit = r.texels.valid & (x < at - 1e-3)
        assert dark.sum() > 100 and r.gathered.value[lit].max() > 1.0
        assert r.gathered.value[dark].max() == 0.0, (at, r.gathered.value[dark].max())

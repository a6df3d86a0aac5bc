"""Ray casting: offsets scaled to the scene, no re-intersection, scale and translation invariance."""

import numpy as np
import pytest
import stages

from lightbake.fixtures import analytic
from lightbake.io import load
from lightbake.rays.tracer import Tracer


@pytest.mark.parametrize("size,offset", [(1e-3, 0.0), (1.0, 0.0), (1e4, 0.0), (1.0, 1e5)])
def test_rays_leaving_a_surface_never_hit_it_again(tmp_path, size, offset):
    p = analytic.closed_box(tmp_path / "b.glb", 0.5, 1.0, size=size, offset=(offset, 0, 0))
    s = load.load(p)
    tr = Tracer(s, threads=2)
    tri, pts, n, d = stages.rays_from_surfaces(s, 20000)
    hit, _, _, dist, front = tr.intersect(tr.lift(pts, n), d)
    # Every ray from inside a closed box meets a front face of another wall, never its own.
    assert (hit >= 0).all() and front.all()
    plane = s.geometric_normals[hit].astype(np.float64)
    own_plane = np.abs(np.einsum("ij,ij->i", plane, n) - 1) < 1e-6
    assert not own_plane.any()


def test_occluded_respects_distance(tmp_path):
    p = analytic.two_squares(tmp_path / "s.glb", "parallel", 1.0)
    tr = Tracer(load.load(p))
    o = np.array([[0.5, 0.5, 0.5]] * 2)
    d = np.array([[0, 0, 1.0]] * 2)
    assert tr.occluded(o, d, np.array([0.4, 0.6])).tolist() == [False, True]
    assert tr.rays == 2


def test_thread_count_does_not_change_results(tmp_path):
    p = analytic.closed_box(tmp_path / "b.glb", 0.5, 1.0)
    s = load.load(p)
    rng = np.random.default_rng(1)
    o = rng.random((300000, 3)) * 0.8 + 0.1
    d = rng.normal(size=(300000, 3))
    a = Tracer(s, threads=1, chunk=4096).intersect(o, d)
    b = Tracer(s, threads=2, chunk=4096).intersect(o, d)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.fixture
def embreex_only(monkeypatch):
    """Tracers built while this is active cast through embreex's batch call (the fallback)."""
    from lightbake.rays import rtcore
    monkeypatch.setattr(rtcore, "_checked", False)


def _random_rays(scene, m, seed):
    rng = np.random.default_rng(seed)
    lo, hi = scene.bounds
    o = lo + rng.random((m, 3)) * (hi - lo)
    d = rng.normal(size=(m, 3))
    return o, d / np.linalg.norm(d, axis=1, keepdims=True), rng.random(m) * scene.diagonal * 0.3


def test_direct_embree_calls_give_embreex_hits_bit_for_bit(request):
    """The compiled loops calling Embree's C API (rays.rtcore) against embreex's batch call on a
    Blender-exported scene: the same triangles, distances, barycentrics and occlusions."""
    from lightbake import fixtures
    from lightbake.rays import rtcore
    assert rtcore.available(), "the direct Embree path should work with the embreex wheel this project pins"
    s = load.load(fixtures.CORNELL_BOX.parent / "blender" / "materials.glb")
    direct = Tracer(s, threads=2)
    assert isinstance(direct._embree, rtcore.Scene)
    o, d, lengths = _random_rays(s, 200000, 4)
    a = direct.intersect(o, d)
    a_occ = direct.occluded(o, d, lengths)
    a_lim = direct.intersect(o, d, lengths)
    request.getfixturevalue("embreex_only")
    via_embreex = Tracer(s, threads=2)
    assert not isinstance(via_embreex._embree, rtcore.Scene)
    b = via_embreex.intersect(o, d)
    assert 0.2 < (a[0] >= 0).mean() < 0.9  # hits and misses both
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a_occ, via_embreex.occluded(o, d, lengths))
    assert 0.05 < a_occ.mean() < 0.95
    for x, y in zip(a_lim, via_embreex.intersect(o, d, lengths)):
        np.testing.assert_array_equal(x, y)


def test_a_bake_through_embreex_alone_gives_the_same_bytes(tmp_path, monkeypatch):
    """The fallback path (no direct Embree calls) bakes the same files."""
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.rays import rtcore
    from lightbake.run.bake import bake
    settings = Settings(quality="medium", resolution=64, seed=2, threads=2, denoise=False)
    bake(fixtures.CORNELL_BOX, tmp_path / "direct" / "c.glb", settings)
    monkeypatch.setattr(rtcore, "_checked", False)
    bake(fixtures.CORNELL_BOX, tmp_path / "embreex" / "c.glb", settings)
    for name in ("c.glb", "c_lightmap0.exr"):
        assert (tmp_path / "direct" / name).read_bytes() == (tmp_path / "embreex" / name).read_bytes(), name


def test_direct_embree_scene_known_hits_and_an_empty_scene():
    from lightbake.rays import rtcore
    m = 4
    prim, u, v, t = np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)
    up = np.tile(np.float32([0, 0, 1]), (m, 1))
    origins = np.float32([[0.2, 0.3, 0], [0.7, 0.7, 0], [0.1, 0.1, 2], [0.25, 0.25, -1]])
    rtcore.Scene(np.zeros((0, 3, 3), np.float32)).intersect(origins, up, np.zeros(0, np.float32), prim, u, v, t)
    assert (prim == -1).all() and np.isinf(t).all()
    s = rtcore.Scene(np.float32([[[0, 0, 1], [1, 0, 1], [0, 1, 1]]]))
    s.intersect(origins, up, np.zeros(0, np.float32), prim, u, v, t)
    # Inside the triangle below it: hit at distance 1 with barycentrics (x, y); outside, or above: miss.
    assert prim.tolist() == [0, -1, -1, 0]
    np.testing.assert_allclose(t[[0, 3]], [1, 2], rtol=1e-6)
    np.testing.assert_allclose(np.stack([u, v], 1)[[0, 3]], [[0.2, 0.3], [0.25, 0.25]], atol=1e-6)
    occ = np.empty(m, bool)
    s.occluded(origins, up, np.float32([0.5, 5, 5, 5]), occ)
    assert occ.tolist() == [False, False, False, True]

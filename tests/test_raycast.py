"""Ray casting: offsets scaled to the scene, no re-intersection, scale and translation invariance."""

import numpy as np
import pytest

from baker import load
from baker.raycast import Tracer

import scenes


@pytest.mark.parametrize("size,offset", [(1e-3, 0.0), (1.0, 0.0), (1e4, 0.0), (1.0, 1e5)])
def test_rays_leaving_a_surface_never_hit_it_again(tmp_path, size, offset):
    p = scenes.closed_box(tmp_path / "b.glb", 0.5, 1.0, size=size, offset=(offset, 0, 0))
    s = load.load(p)
    tr = Tracer(s, threads=2)
    tri, pts, n, d = scenes.rays_from_surfaces(s, 20000)
    hit, _, _, dist, front = tr.intersect(tr.lift(pts, n), d)
    # Every ray from inside a closed box meets a front face of another wall, never its own.
    assert (hit >= 0).all() and front.all()
    plane = s.geometric_normals[hit].astype(np.float64)
    own_plane = np.abs(np.einsum("ij,ij->i", plane, n) - 1) < 1e-6
    assert not own_plane.any()


def test_occluded_respects_distance(tmp_path):
    p = scenes.two_squares(tmp_path / "s.glb", "parallel", 1.0)
    tr = Tracer(load.load(p))
    o = np.array([[0.5, 0.5, 0.5]] * 2)
    d = np.array([[0, 0, 1.0]] * 2)
    assert tr.occluded(o, d, np.array([0.4, 0.6])).tolist() == [False, True]
    assert tr.rays == 2


def test_thread_count_does_not_change_results(tmp_path):
    p = scenes.closed_box(tmp_path / "b.glb", 0.5, 1.0)
    s = load.load(p)
    rng = np.random.default_rng(1)
    o = rng.random((300000, 3)) * 0.8 + 0.1
    d = rng.normal(size=(300000, 3))
    a = Tracer(s, threads=1, chunk=4096).intersect(o, d)
    b = Tracer(s, threads=2, chunk=4096).intersect(o, d)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)

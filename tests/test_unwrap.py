"""Stage unwrap: xatlas charts, texel density, several atlases, reuse of a valid TEXCOORD_1."""

import numpy as np
import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io import load
from lightbake.rays import raster
from lightbake.stages import unwrap


def _uv_area(uv):
    return 0.5 * np.abs(raster.cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))


def test_xatlas_unwrap_covers_every_triangle_without_overlap():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(resolution=256))
    assert a.count == 1 and not a.reused.any()
    assert 0 <= a.uv.min() and a.uv.max() <= 1
    assert (_uv_area(a.uv.astype(np.float64)) > 0).all()
    w, h = a.sizes[0]
    assert unwrap.overlap_fraction(a.uv.astype(np.float64), int(w), int(h)) == 0.0


def test_texel_size_sets_world_density():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(texel_size=0.01))
    assert a.texels_per_metre == pytest.approx(100.0)
    # Each chart keeps the density: uv area in texels over world area is about 1 / texel_size^2.
    w, h = a.sizes[0]
    ratio = (_uv_area(a.uv.astype(np.float64)) * w * h).sum() / s.areas.sum()
    assert ratio == pytest.approx(1e4, rel=0.05)


def test_max_size_makes_several_atlases():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(texel_size=0.005, max_size=64))
    assert a.count > 1
    assert (a.sizes <= 64).all()
    assert set(np.unique(a.atlas)) == set(range(a.count))


def test_linked_duplicates_get_their_own_lightmap_space(tmp_path):
    # One mesh placed by two nodes: each placement is lit differently, so each needs its own texels.
    def build(doc, blob):
        mat = analytic.gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
        node = analytic.add_quad(doc, blob, "a", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], mat)
        analytic.gltfdoc.add_node(doc, "b", doc.nodes[node].mesh, translation=(3, 0, 0))
    p = analytic.write(build, tmp_path / "dup.glb")
    s = load.load(p)
    a = unwrap.unwrap(s, Settings(resolution=64))
    assert len(s.instances) == 2
    first, second = a.uv[:2].reshape(-1, 2), a.uv[2:].reshape(-1, 2)
    # The two instances' charts are disjoint in the atlas.
    assert first[:, 0].max() < second[:, 0].min() or second[:, 0].max() < first[:, 0].min() or \
        first[:, 1].max() < second[:, 1].min() or second[:, 1].max() < first[:, 1].min()


def _with_uv1(src, dst, uv1_of_vertex):
    doc = gl.GLTF2().load(str(src))
    blob = analytic.gltfdoc.Blob(doc)
    for mesh in doc.meshes:
        for prim in mesh.primitives:
            n = doc.accessors[prim.attributes.POSITION].count
            prim.attributes.TEXCOORD_1 = blob.add_accessor(uv1_of_vertex(mesh.name, n), gl.ARRAY_BUFFER)
    blob.finish().save_binary(str(dst))
    return dst


def test_valid_texcoord1_is_reused_and_unwrap_forces_new(tmp_path):
    src = analytic.two_squares(tmp_path / "s.glb", "parallel")
    quad = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32) * 0.45 + 0.02

    def uv1(name, n):
        return quad + (np.float32([0.5, 0]) if name == "S2" else 0)
    p = _with_uv1(src, tmp_path / "uv1.glb", uv1)
    s = load.load(p)
    a = unwrap.unwrap(s, Settings(resolution=64))
    assert a.reused.all()
    np.testing.assert_array_equal(a.uv, s.uv1)
    b = unwrap.unwrap(s, Settings(resolution=64, force_unwrap=True))
    assert not b.reused.any()


def test_overlapping_texcoord1_is_not_reused(tmp_path):
    src = analytic.two_squares(tmp_path / "s.glb", "parallel")
    quad = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32) * 0.9 + 0.05
    p = _with_uv1(src, tmp_path / "overlap.glb", lambda name, n: quad)  # both squares on the same texels
    s = load.load(p)
    a = unwrap.unwrap(s, Settings(resolution=64))
    assert not a.reused.any()

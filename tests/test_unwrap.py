"""Stage unwrap: xatlas charts, texel density, several atlases, reuse of a valid TEXCOORD_1."""

import numpy as np
import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io import load
from lightbake.rays import raster
from lightbake.stages import existing_uvs, unwrap


def _uv_area(uv):
    return 0.5 * np.abs(raster.cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))


def test_xatlas_unwrap_covers_every_triangle_without_overlap():
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(resolution=256))
    assert a.count == 1 and not a.reused.any()
    assert 0 <= a.uv.min() and a.uv.max() <= 1
    assert (_uv_area(a.uv.astype(np.float64)) > 0).all()
    w, h = a.sizes[0]
    assert existing_uvs.overlap_fraction(a.uv.astype(np.float64), int(w), int(h)) == 0.0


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


def _flat_sphere(seg=12, rings=7):
    """A flat-shaded UV sphere of radius 0.5 at the origin: every triangle with corners of its own
    and its face normal (creases of 30 and 26 degrees between facets); (positions (3t, 3), normals)."""
    th, ph = np.linspace(0, np.pi, rings + 1), np.linspace(0, 2 * np.pi, seg + 1)

    def p(i, j):
        return 0.5 * np.array([np.sin(th[i]) * np.cos(ph[j]), np.cos(th[i]), np.sin(th[i]) * np.sin(ph[j])])
    tris = []
    for i in range(rings):
        for j in range(seg):
            a, b, c, d = p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1)
            if i > 0:
                tris.append((a, c, d))
            if i < rings - 1:
                tris.append((a, b, c))
    t = np.array(tris)
    e = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = np.einsum("ij,ij->i", e, t.mean(1)) < 0
    t[flip] = t[flip][:, ::-1]
    e = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return t.reshape(-1, 3), np.repeat(e / np.linalg.norm(e, axis=1)[:, None], 3, 0)


def test_chart_input_is_smooth_under_the_hard_angle_and_split_over_it():
    # A flat-shaded sphere (creases of 26-30 degrees) and a flat-shaded cube (90 degrees), corners
    # unshared: at 88 degrees every position of the sphere gets one normal, and every cube corner
    # keeps its three faces' normals; the faces keep their order and their corners' positions.
    sphere, _ = _flat_sphere()
    cube = []
    for axis in range(3):
        for s in (-1.0, 1.0):
            o = [(axis + 1) % 3, (axis + 2) % 3]
            q = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = np.zeros(3)
                v[axis], v[o[0]], v[o[1]] = s, a, b
                q.append(v + [3.0, 0, 0])
            cube += [q[0], q[1], q[2], q[0], q[2], q[3]]
    verts = np.concatenate([sphere, np.array(cube)])
    faces = np.arange(len(verts)).reshape(-1, 3)
    pos, f, nrm = unwrap.chart_input(verts, faces, 88.0)
    np.testing.assert_allclose(pos[f.astype(np.int64)], verts[faces], atol=1e-6)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-5)
    key = np.round(pos * 1e5).astype(np.int64)
    on_sphere = np.linalg.norm(pos, axis=1) < 1
    _, where = np.unique(key, axis=0, return_inverse=True)
    where = where.reshape(-1)
    for group, expect in ((on_sphere, 1), (~on_sphere, 3)):
        ids = where[group]
        normals = np.round(nrm[group] * 1e3).astype(np.int64)
        counts = [len(np.unique(normals[ids == k], axis=0)) for k in np.unique(ids)]
        assert set(counts) == {expect}
    # At 3 degrees (the fans at the poles meet at 6.7), the creases stay: the faces at a vertex are coplanar (a facet's two
    # triangles), the vertex's normal theirs.
    pos, f, nrm = unwrap.chart_input(sphere, np.arange(len(sphere)).reshape(-1, 3), 3.0)
    t = sphere.reshape(-1, 3, 3)
    e = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    e /= np.linalg.norm(e, axis=1)[:, None]
    np.testing.assert_allclose(nrm[f.astype(np.int64)], np.repeat(e[:, None], 3, 1), atol=1e-5)


def test_flat_shaded_low_poly_is_charted_as_connected_surfaces(tmp_path, monkeypatch):
    # The flat-shaded sphere charted at the hard angle 88 against 1 (each facet's creases kept, as
    # the input's normals had them): 6 charts against 16, held to half; the export's vertices map each
    # face's corners to the source's and carry the same uvs as Atlas.uv.
    from lightbake.io import gltfdoc
    pos, nrm = _flat_sphere()
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    m = gltfdoc.add_material(doc, "m", (0.7, 0.7, 0.7, 1))
    gltfdoc.add_node(doc, "s", gltfdoc.add_mesh(blob, "s", pos.astype(np.float32), np.arange(len(pos)).reshape(-1, 3), m,
                                                normals=nrm.astype(np.float32)))
    blob.finish().save_binary(str(tmp_path / "s.glb"))
    s = load.load(tmp_path / "s.glb")
    counts = {}
    for hard in (1.0, 88.0):
        monkeypatch.setattr(unwrap, "HARD_ANGLE", hard)
        a = unwrap.unwrap(s, Settings(resolution=128, force_unwrap=True))
        counts[hard] = len(np.unique(a.chart))
        np.testing.assert_array_equal(a.vertex_map[0][a.indices[0]], s.corner_vertex)
        np.testing.assert_array_equal(a.vertex_uv[0][a.indices[0]], a.uv)
    assert counts[88.0] * 2 <= counts[1.0], counts

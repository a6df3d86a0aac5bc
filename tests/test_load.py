"""Stage load: glTF node hierarchy, primitives, component types, materials, lights; OBJ and PLY."""

import json
import shutil
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.core.data import SPOT
from lightbake.core.errors import InputError
from lightbake.fixtures import analytic
from lightbake.io import gltfdoc, load

# The OBJ corpus lives in the repository, not in the installed package (it is tests' data).
ASSETS = Path(__file__).resolve().parents[1] / "fixtures" / "assets" / "tinyobjloader"


def _one_triangle_doc(node_kw, positions=((0, 0, 0), (1, 0, 0), (0, 1, 0)), normals=None, mode=None, indices=(0, 1, 2)):
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    m = gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
    mesh = gltfdoc.add_mesh(blob, "t", np.asarray(positions, np.float64), np.asarray(indices).reshape(-1, 3) if mode is None
                            else np.asarray(indices), m, normals)
    if mode is not None:
        doc.meshes[mesh].primitives[0].mode = mode
    gltfdoc.add_node(doc, "n", mesh, **node_kw)
    return blob.finish()


def _load_doc(doc, tmp_path, name="s.glb"):
    p = tmp_path / name
    doc.save_binary(str(p))
    return load.load(p)


def test_cornell_fixture_loads_with_materials_and_camera():
    s = load.load(fixtures.CORNELL_BOX)
    assert s.triangle_count == 36
    assert s.materials.names == ["White", "Red", "Green", "Light"]
    np.testing.assert_allclose(s.materials.emission[3], [17, 12, 4])
    np.testing.assert_allclose(s.materials.albedo[1], [0.63, 0.065, 0.05])
    assert s.cameras and s.cameras[0]["name"] == "Camera"
    np.testing.assert_allclose(s.bounds, [[-0.278, 0, -0.278], [0.278, 0.549, 0.278]], atol=1e-6)


def test_trs_transform_and_normals_by_inverse_transpose(tmp_path):
    # Non-uniform scale (2, 1, 1) then 90 degrees about +z: the normal of a sloped face must be
    # transformed by the inverse transpose, not by the matrix itself.
    pos = [(0, 0, 0), (1, 0, 0), (0, 1, 1)]
    n = np.cross(np.subtract(pos[1], pos[0]), np.subtract(pos[2], pos[0])).astype(float)
    n /= np.linalg.norm(n)
    q = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    doc = _one_triangle_doc(dict(translation=(1, 2, 3), rotation=q, scale=(2, 1, 1)), pos, np.tile(n, (3, 1)))
    s = _load_doc(doc, tmp_path)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    M = R @ np.diag([2, 1, 1.0])
    expect = np.asarray(pos) @ M.T + [1, 2, 3]
    np.testing.assert_allclose(s.positions[0], expect, atol=1e-12)
    # The shading normal equals the true normal of the transformed face.
    true_n = np.cross(expect[1] - expect[0], expect[2] - expect[0])
    true_n /= np.linalg.norm(true_n)
    np.testing.assert_allclose(s.normals[0, 0], true_n, atol=1e-6)
    np.testing.assert_allclose(s.geometric_normals[0], true_n, atol=1e-6)


def test_matrix_transform_and_hierarchy(tmp_path):
    doc = _one_triangle_doc({})
    child = doc.scenes[0].nodes.pop()
    m = np.eye(4)
    m[:3, 3] = [5, 0, 0]
    parent = gltfdoc.add_node(doc, "parent", matrix=m)
    doc.nodes[parent].children = [child]
    doc.nodes[child].translation = [0, 1, 0]
    s = _load_doc(doc, tmp_path)
    np.testing.assert_allclose(s.positions[0, 0], [5, 1, 0])


def test_negative_scale_flips_winding_so_front_stays_front(tmp_path):
    doc = _one_triangle_doc(dict(scale=(-1, 1, 1)))
    s = _load_doc(doc, tmp_path)
    # Mirrored in x, the triangle's front still faces +z: glTF flips winding under det < 0.
    np.testing.assert_allclose(s.geometric_normals[0], [0, 0, 1], atol=1e-7)
    assert np.linalg.det(s.instances.world_from_object[0][:3, :3]) < 0


@pytest.mark.parametrize("mode,indices,expect", [
    (gl.TRIANGLE_STRIP, [0, 1, 2, 3], [[0, 1, 2], [1, 3, 2]]),
    (gl.TRIANGLE_FAN, [0, 1, 2, 3], [[1, 2, 0], [2, 3, 0]]),
])
def test_strips_and_fans_become_triangles_with_consistent_winding(tmp_path, mode, indices, expect):
    pos = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)] if mode == gl.TRIANGLE_STRIP else \
        [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
    doc = _one_triangle_doc({}, pos, mode=mode, indices=indices)
    s = _load_doc(doc, tmp_path)
    assert s.corner_vertex.tolist() == expect
    np.testing.assert_allclose(s.geometric_normals, [[0, 0, 1], [0, 0, 1]], atol=1e-7)


def test_normalized_and_integer_component_types(tmp_path):
    # KHR_mesh_quantization-style positions as normalized unsigned shorts, uv as normalized bytes.
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    pos = np.array([[0, 0, 0], [65535, 0, 0], [0, 65535, 0]], np.uint16)
    # VEC3 of u16 is 6 bytes: glTF needs 4-byte aligned vertex strides, so pad to VEC4 rows.
    pos4 = np.concatenate([pos, np.zeros((3, 1), np.uint16)], 1)
    view = blob.add_view(pos4.tobytes(), gl.ARRAY_BUFFER, stride=8)
    doc.accessors.append(gl.Accessor(bufferView=view, componentType=gl.UNSIGNED_SHORT, normalized=True, count=3,
                                     type=gl.VEC3, min=[0, 0, 0], max=[65535, 65535, 0]))
    acc_pos = len(doc.accessors) - 1
    idx = blob.add_accessor(np.array([0, 1, 2], np.uint8), gl.ELEMENT_ARRAY_BUFFER)
    doc.meshes.append(gl.Mesh(primitives=[gl.Primitive(attributes=gl.Attributes(POSITION=acc_pos), indices=idx)]))
    gltfdoc.add_node(doc, "q", 0, scale=(2, 2, 2))
    gltfdoc.use_extension(doc, "KHR_mesh_quantization", required=True)
    s = _load_doc(blob.finish(), tmp_path)
    np.testing.assert_allclose(s.positions[0], [[0, 0, 0], [2, 0, 0], [0, 2, 0]], atol=1e-12)


def test_punctual_lights_with_units_cones_and_range(tmp_path):
    p = analytic.plane_with_point_light(tmp_path / "l.glb", 2.0, 10.0, kind="spot",
                                      spot={"innerConeAngle": 0.2, "outerConeAngle": 0.5})
    s = load.load(p)
    L = s.lights
    assert len(L) == 1 and L.kind[0] == SPOT
    np.testing.assert_allclose(L.position[0], [0, 0, 2])
    np.testing.assert_allclose(L.direction[0], [0, 0, -1])
    np.testing.assert_allclose(L.intensity[0], [10, 10, 10])
    assert (L.inner_cone[0], L.outer_cone[0]) == (0.2, 0.5)
    assert np.isinf(L.range[0])


def test_emissive_strength_multiplies_emissive_factor(tmp_path):
    p = analytic.two_squares(tmp_path / "e.glb", "parallel", emit=7.5)
    s = load.load(p)
    np.testing.assert_allclose(s.materials.emission[0], [7.5, 7.5, 7.5])


def test_points_and_lines_are_reported_and_left_out(tmp_path):
    doc = _one_triangle_doc({})
    prim = doc.meshes[0].primitives[0]
    doc.meshes[0].primitives.append(gl.Primitive(attributes=gl.Attributes(POSITION=prim.attributes.POSITION), mode=gl.LINES))
    s = _load_doc(doc, tmp_path)
    assert s.triangle_count == 1
    assert any("lines" in x["reason"] for x in s.skipped)


def test_unsupported_required_extension_is_a_clear_error(tmp_path):
    doc = _one_triangle_doc({})
    gltfdoc.use_extension(doc, "KHR_texture_basisu", required=True)
    with pytest.raises(InputError, match="extensionsRequired.*KHR_texture_basisu"):
        _load_doc(doc, tmp_path)


def test_unknown_optional_extension_is_reported_and_ignored(tmp_path):
    doc = _one_triangle_doc({})
    gltfdoc.use_extension(doc, "EXT_made_up")
    s = _load_doc(doc, tmp_path)
    assert any(x["what"] == "extension EXT_made_up" for x in s.skipped)


def _crates(path, gpu: bool, rotation=None):
    """Three 0.4 m crates on a floor under a point light: one node with EXT_mesh_gpu_instancing
    (gpu), or a node with the same three placements as child nodes."""
    from lightbake.fixtures.make_materials import add_quad, floor

    def build(doc, blob):
        grey = gltfdoc.add_material(doc, "grey", (0.6, 0.6, 0.6, 1))
        add_quad(doc, blob, "floor", floor(4.0), grey)
        box = [analytic.quad_mesh(c) for c in analytic.box_faces((-0.2, 0, -0.2), (0.2, 0.4, 0.2), inward=False).values()]
        pos = np.concatenate([b[0] for b in box])
        idx = np.concatenate([b[3] + 4 * k for k, b in enumerate(box)])
        mesh = gltfdoc.add_mesh(blob, "crate", pos, idx, grey)
        t = np.array([[-1.0, 0, 0], [0, 0, 0.5], [1.0, 0, 0]], np.float32)
        r = np.array([rotation or (0, 0, 0, 1)] * 3, np.float32)
        if gpu:
            node = gltfdoc.add_node(doc, "crates", mesh)
            doc.nodes[node].extensions = {"EXT_mesh_gpu_instancing": {"attributes": {
                "TRANSLATION": blob.add_accessor(t), "ROTATION": blob.add_accessor(r)}}}
            gltfdoc.use_extension(doc, "EXT_mesh_gpu_instancing")
        else:
            kids = [gltfdoc.add_node(doc, f"crates instance {k}", mesh, translation=[float(x) for x in t[k]],
                                     rotation=[float(x) for x in r[k] / np.linalg.norm(r[k].astype(np.float64))])
                    for k in range(3)]
            parent = gltfdoc.add_node(doc, "crates")
            doc.nodes[parent].children = kids
            doc.scenes[0].nodes = [n for n in doc.scenes[0].nodes if n not in kids]
        doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 6.0}]}}
        gltfdoc.use_extension(doc, "KHR_lights_punctual")
        gltfdoc.add_node(doc, "lamp", translation=[0.3, 2.0, 0.2], extensions={"KHR_lights_punctual": {"light": 0}})
    return analytic.write(build, path)


def test_gpu_instances_bake_like_the_same_placements_as_nodes(tmp_path):
    # EXT_mesh_gpu_instancing (written by Babylon.js, three.js exporters and glTF-Transform; Blender 3.4's
    # exporter has no such option): each instance becomes a
    # node of its own, so every copy casts its shadow and gets its own lightmap space.
    import json

    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    s = Settings(quality="draft", resolution=64, seed=3)
    gpu = load.load(_crates(tmp_path / "gpu.glb", True, rotation=(0, 0.3826834, 0, 0.9238795)))
    nodes = load.load(_crates(tmp_path / "nodes.glb", False, rotation=(0, 0.3826834, 0, 0.9238795)))
    np.testing.assert_array_equal(gpu.positions, nodes.positions)
    a = bake(tmp_path / "gpu.glb", tmp_path / "a" / "o.gltf", s)
    b = bake(tmp_path / "nodes.glb", tmp_path / "b" / "o.gltf", s)
    np.testing.assert_array_equal(a.gathered.value, b.gathered.value)
    assert (tmp_path / "a" / "o_lightmap0.exr").read_bytes() == (tmp_path / "b" / "o_lightmap0.exr").read_bytes()
    out = json.loads((tmp_path / "a" / "o.gltf").read_text())
    assert "EXT_mesh_gpu_instancing" not in out.get("extensionsUsed", [])
    crates = [n for n in out["nodes"] if n.get("name", "").startswith("crates instance")]
    assert len(crates) == 3 and len({n["mesh"] for n in crates}) == 3  # a mesh, so a TEXCOORD_1, per crate
    from test_bake import _validate
    for r in _validate([tmp_path / "gpu.glb", tmp_path / "a" / "o.gltf"]):
        assert r["numErrors"] == 0, r["messages"]


def test_bad_gpu_instancing_data_is_a_clear_error(tmp_path):
    doc = _one_triangle_doc({})
    blob = gltfdoc.Blob(doc)
    t = blob.add_accessor(np.zeros((3, 3), np.float32))
    sc = blob.add_accessor(np.ones((2, 3), np.float32))
    zero = blob.add_accessor(np.zeros((3, 4), np.float32))
    doc = blob.finish()
    doc.nodes[0].extensions = {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": t, "SCALE": sc}}}
    gltfdoc.use_extension(doc, "EXT_mesh_gpu_instancing")
    with pytest.raises(InputError, match="EXT_mesh_gpu_instancing.*as many elements"):
        _load_doc(doc, tmp_path)
    for bad, why in (("0", "not an accessor index"), (99, "names accessor 99"), (sc, "must be finite VEC4"),
                     (zero, "zero quaternion")):
        doc.nodes[0].extensions = {"EXT_mesh_gpu_instancing": {"attributes": {"ROTATION": bad}}}
        with pytest.raises(InputError, match=why):
            _load_doc(doc, tmp_path)


def test_gltf_with_external_buffer_and_data_uri(tmp_path):
    src = tmp_path / "ext.glb"
    analytic.two_squares(src, "parallel")
    doc = gl.GLTF2().load(str(src))
    blob = doc.binary_blob()
    (tmp_path / "ext.bin").write_bytes(blob)
    doc.buffers[0].uri = "ext.bin"
    doc._glb_data = None
    doc.save_json(str(tmp_path / "ext.gltf"))
    s1 = load.load(tmp_path / "ext.gltf")
    import base64
    doc.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    doc.save_json(str(tmp_path / "uri.gltf"))
    s2 = load.load(tmp_path / "uri.gltf")
    np.testing.assert_array_equal(s1.positions, s2.positions)
    assert s1.triangle_count == 4


def test_buffer_uri_outside_the_asset_folder_is_refused(tmp_path):
    src = tmp_path / "a.glb"
    analytic.two_squares(src, "parallel")
    doc = gl.GLTF2().load(str(src))
    (tmp_path / "secret.bin").write_bytes(doc.binary_blob())
    sub = tmp_path / "sub"
    sub.mkdir()
    doc.buffers[0].uri = "../secret.bin"
    doc._glb_data = None
    doc.save_json(str(sub / "a.gltf"))
    with pytest.raises(InputError, match="leaves the asset's folder"):
        load.load(sub / "a.gltf")


def test_accessor_past_the_end_of_its_view_is_refused(tmp_path):
    doc = _one_triangle_doc({})
    doc.accessors[doc.meshes[0].primitives[0].attributes.POSITION].count = 1000
    with pytest.raises(InputError, match=r"/accessors/0: needs .* bytes"):
        _load_doc(doc, tmp_path)


def test_obj_with_mtl_through_trimesh():
    s = load.load(ASSETS / "cornell_box.obj")
    assert s.triangle_count == 36
    red = s.materials.names.index("red")
    # Kd 1 0 0 is clamped below 1 (a closed scene of albedo 1 has no finite radiosity) and said.
    np.testing.assert_allclose(s.materials.albedo[red], [0.999, 0, 0])
    assert any("clamped" in x["reason"] for x in s.skipped)


def test_obj_with_ke_emits(tmp_path):
    obj = tmp_path / "lamp.obj"
    obj.write_text("mtllib lamp.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl lamp\nf 1 2 3\n")
    (tmp_path / "lamp.mtl").write_text("newmtl lamp\nKd 0.5 0.5 0.5\nKe 4 2 1\n")
    s = load.load(obj)
    np.testing.assert_allclose(s.materials.emission[0], [4, 2, 1])
    np.testing.assert_allclose(s.materials.albedo[0], [0.5, 0.5, 0.5])


def test_ply_through_trimesh(tmp_path):
    import trimesh
    m = trimesh.creation.box((1, 2, 3))
    m.export(tmp_path / "box.ply")
    s = load.load(tmp_path / "box.ply")
    assert s.triangle_count == 12
    np.testing.assert_allclose(s.areas.sum(), 2 * (2 + 3 + 6))


def test_points_only_obj_is_a_clear_error(tmp_path):
    obj = tmp_path / "pts.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\np 1 2 3\n")
    with pytest.raises(InputError, match="no triangle meshes read"):
        load.load(obj)


def test_tinyobjloader_corpus_is_in_the_repository():
    assert len(list(ASSETS.glob("*.obj"))) == 46 and (ASSETS / "LICENSE").is_file()


@pytest.mark.parametrize("name", sorted(p.name for p in ASSETS.glob("*.obj")))
def test_tinyobjloader_corpus_loads_or_fails_cleanly(name, tmp_path):
    # Copy beside its MTL files so relative lookups behave as for a user.
    for f in ASSETS.iterdir():
        shutil.copy(f, tmp_path / f.name)
    try:
        s = load.load(tmp_path / name)
    except InputError as e:
        assert str(e).startswith("load: ") and name in str(e)
        return
    assert s.triangle_count > 0
    assert np.isfinite(s.positions).all()


def _webp_instead_of_png(src: Path, dst: Path, keep_fallback: bool = False) -> Path:
    """src with every image re-encoded as lossless WebP (exact: transparent pixels keep their RGB)
    behind EXT_texture_webp, required, and no PNG left (or, keep_fallback, the PNG as `source`)."""
    import io

    from PIL import Image
    doc = gl.GLTF2().load(str(src))
    blob = gltfdoc.Blob(doc)
    first_webp = len(doc.images)
    for i, img in enumerate(list(doc.images)):
        v = doc.bufferViews[img.bufferView]
        png = doc.binary_blob()[v.byteOffset or 0:(v.byteOffset or 0) + v.byteLength]
        out = io.BytesIO()
        with Image.open(io.BytesIO(png)) as im:
            im.save(out, "WEBP", lossless=True, exact=True)
        doc.images.append(gl.Image(bufferView=blob.add_view(out.getvalue()), mimeType="image/webp", name=f"webp{i}"))
    for t in doc.textures:
        t.extensions = {**(t.extensions or {}), "EXT_texture_webp": {"source": first_webp + t.source}}
        if not keep_fallback:
            t.source = None
    gltfdoc.use_extension(doc, "EXT_texture_webp", required=not keep_fallback)
    blob.finish().save_binary(str(dst))
    return dst


@pytest.mark.parametrize("keep_fallback", [False, True])
def test_webp_textures_read_like_the_pngs_they_replace(tmp_path, keep_fallback):
    src = fixtures.HERE / "blender" / "materials.glb"
    webp = load.load(_webp_instead_of_png(src, tmp_path / "w.glb", keep_fallback), "blender-spec")
    png = load.load(src, "blender-spec")
    assert np.array_equal(webp.materials.albedo, png.materials.albedo)
    textured = 0
    for a, b in zip(webp.materials.maps, png.materials.maps):
        for name in ("base", "emissive", "metallic_roughness"):
            ta, tb = getattr(a, name), getattr(b, name)
            assert (ta is None) == (tb is None)
            if ta is not None:
                assert np.array_equal(ta.image, tb.image)
                textured += 1
    assert textured >= 2  # the carpet's colours and the grille's alpha


def test_a_bad_webp_source_is_a_clear_error(tmp_path):
    p = _webp_instead_of_png(fixtures.HERE / "blender" / "materials.glb", tmp_path / "w.glb")
    doc = gl.GLTF2().load(str(p))
    doc.textures[0].extensions["EXT_texture_webp"]["source"] = 99
    doc.save_binary(str(tmp_path / "bad.glb"))
    with pytest.raises(InputError, match=r"bad\.glb.*/textures/0/extensions/EXT_texture_webp/source is 99"):
        load.load(tmp_path / "bad.glb")


def test_gltf_transform_optimize_output_bakes_and_drops_the_draco_streams(tmp_path):
    """fixtures/gltf_transform/materials_optimized.glb: `gltf-transform optimize --compress draco
    --texture-compress webp` of Blender's materials.glb (lossy WebP; welded, joined, Draco)."""
    from test_bake import _validate

    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    src = load.load(fixtures.HERE / "blender" / "materials.glb", "blender-spec")
    opt = load.load(fixtures.HERE / "gltf_transform" / "materials_optimized.glb", "blender-spec")
    assert opt.materials.names == src.materials.names
    assert opt.areas.sum() == pytest.approx(src.areas.sum(), rel=1e-3)
    assert all(x["what"] != "extension EXT_texture_webp" for x in opt.skipped)
    out = tmp_path / "o.glb"
    bake(fixtures.HERE / "gltf_transform" / "materials_optimized.glb", out,
         Settings(quality="draft", resolution=64, light_units="blender-spec"))
    r = _validate([out])[0]
    assert r["numErrors"] == 0 and r["numWarnings"] == 0
    assert not [m for m in r["messages"] if m["code"] == "UNUSED_OBJECT" and m["pointer"].startswith("/bufferViews")]
    doc = gl.GLTF2().load(str(out))
    assert "EXT_texture_webp" in doc.extensionsRequired and "KHR_draco_mesh_compression" not in doc.extensionsUsed


def _morph_doc(weights, targets=((0, 0, 1), (1, 0, 0)), normals=((0, 0, 1),) * 3, normal_delta=(0, 1, 0)):
    """One triangle with a morph target per entry of targets (each moves every vertex by that
    vector; the first also moves the normals by normal_delta), mesh weights `weights`."""
    doc = _one_triangle_doc({}, normals=np.asarray(normals, np.float64))
    blob = gltfdoc.Blob(doc)
    prim = doc.meshes[0].primitives[0]
    prim.targets = []
    for t, move in enumerate(targets):
        target = {"POSITION": blob.add_accessor(np.tile(np.asarray(move, np.float32), (3, 1)), gl.ARRAY_BUFFER,
                                                minmax=True)}
        if t == 0:
            target["NORMAL"] = blob.add_accessor(np.tile(np.asarray(normal_delta, np.float32), (3, 1)), gl.ARRAY_BUFFER)
        prim.targets.append(target)
    doc.meshes[0].weights = None if weights is None else list(weights)
    return blob.finish()


def test_morph_targets_no_animation_moves_are_applied_at_their_default_weights(tmp_path):
    s = _load_doc(_morph_doc([0.5, -2.0]), tmp_path)
    base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    np.testing.assert_allclose(s.positions[0], base + 0.5 * np.array([0, 0, 1]) - 2.0 * np.array([1, 0, 0]), atol=1e-7)
    np.testing.assert_allclose(s.normals[0], np.tile(np.array([0, 0.5, 1]) / np.hypot(0.5, 1), (3, 1)), atol=1e-6)
    assert any("default weights [0.5, -2.0]" in x["reason"] for x in s.skipped)
    plain = _load_doc(_morph_doc(None), tmp_path, "none.glb")  # no weights: all 0, the base shape
    np.testing.assert_allclose(plain.positions[0], base, atol=1e-12)
    assert not any(x["what"].startswith("morph targets") for x in plain.skipped)


def test_bad_morph_weights_are_a_clear_error_and_a_nodes_own_weights_win(tmp_path):
    with pytest.raises(InputError, match=r"/meshes/0/weights has 1 entries for 2 morph targets"):
        _load_doc(_morph_doc([0.5]), tmp_path)
    p = tmp_path / "n.glb"
    _morph_doc([0.5, 0.0]).save_binary(str(p))
    # A node's own weights override its mesh's (glTF 3.7.2.2). pygltflib drops them on reading;
    # lightbake reads the JSON itself (gltfdoc.document_from_json), bakes that shape and keeps them.
    raw = p.read_bytes()
    n = int.from_bytes(raw[12:16], "little")
    js = json.loads(raw[20:20 + n])
    js["nodes"][0]["weights"] = [1, 1]
    text = json.dumps(js).encode()
    text += b" " * (-len(text) % 4)
    body = raw[20 + n:]
    p.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + 8 + len(text) + len(body)).to_bytes(4, "little")
                  + len(text).to_bytes(4, "little") + b"JSON" + text + body)
    s = load.load(p)
    base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    np.testing.assert_allclose(s.positions[0], base + [0, 0, 1] + [1, 0, 0], atol=1e-7)
    assert any("default weights [1.0, 1.0]" in x["reason"] for x in s.skipped)
    from lightbake.io import export
    out = tmp_path / "o.glb"
    export._write_document(s.document, out)  # the document as export writes it
    assert gl.GLTF2().load(str(out)) is not None
    written = json.loads(out.read_bytes()[20:20 + int.from_bytes(out.read_bytes()[12:16], "little")])
    assert written["nodes"][0]["weights"] == [1.0, 1.0]
    js["nodes"][0]["weights"] = [1]
    bad = tmp_path / "bad.gltf"
    js["buffers"][0]["uri"] = "data:application/octet-stream;base64," + __import__("base64").b64encode(body[8:]).decode()
    bad.write_text(json.dumps(js))
    with pytest.raises(InputError, match=r"/nodes/0/weights has 1 entries for 2 morph targets"):
        load.load(bad)

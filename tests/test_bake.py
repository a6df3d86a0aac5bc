"""The whole bake: round trip through the files a user gets, the Cornell box, the report contract."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pygltflib as gl
import pytest
from PIL import Image

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake

VALIDATOR = Path(__file__).resolve().parent / "validator"


@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    out = tmp_path_factory.mktemp("cornell")
    # No denoising: the round trip checks the EXR against the gather's values bit for bit.
    res = bake(fixtures.CORNELL_BOX, out / "cornell.glb", Settings(quality="medium", resolution=128, denoise=False),
               out / "report.json")
    return res, out


# --- reading the output as a user would: pygltflib, numpy and OpenImageIO, not baker's loader ---

_DT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_N = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def read_accessor(doc, blob, i):
    a = doc.accessors[i]
    v = doc.bufferViews[a.bufferView]
    dt = np.dtype(_DT[a.componentType])
    k = _N[a.type]
    stride = v.byteStride or dt.itemsize * k
    start = (v.byteOffset or 0) + (a.byteOffset or 0)
    return np.ndarray((a.count, k), dt, blob, start, (stride, dt.itemsize)).copy()


def node_world(doc):
    """World matrix of every node of the default scene (the viewer's TRS code: it reads files
    independently of baker)."""
    from lightbake.viewer.scene import _local
    out = {}

    def walk(i, parent):
        out[i] = parent @ _local(doc.nodes[i])
        for c in doc.nodes[i].children or []:
            walk(c, out[i])
    for r in doc.scenes[doc.scene or 0].nodes:
        walk(r, np.eye(4))
    return out


def read_exr(path):
    inp = oiio.ImageInput.open(str(path))
    data = inp.read_image(oiio.FLOAT)
    inp.close()
    return np.asarray(data)


def test_round_trip_glb_exr_png(cornell):
    res, out = cornell
    rep = json.loads((out / "report.json").read_text())
    doc = gl.GLTF2().load(str(out / rep["output"]))
    blob = doc.binary_blob()
    world = node_world(doc)
    exr = [read_exr(out / lm["path"]) for lm in rep["lightmaps"]]
    assert [e.shape[:2] for e in exr] == [(lm["height"], lm["width"]) for lm in rep["lightmaps"]]
    tx, g = res.texels, res.gathered
    checked = 0
    for ni, n in world.items():
        node = doc.nodes[ni]
        if node.mesh is None:
            continue
        for prim in doc.meshes[node.mesh].primitives:
            k = prim.extras["lightbake"]["atlas"]
            pos = read_accessor(doc, blob, prim.attributes.POSITION).astype(np.float64) @ n[:3, :3].T + n[:3, 3]
            uv1 = read_accessor(doc, blob, prim.attributes.TEXCOORD_1).astype(np.float64)
            assert prim.attributes.TEXCOORD_0 is not None
            idx = read_accessor(doc, blob, prim.indices)[:, 0].reshape(-1, 3)
            H, W = exr[k].shape[:2]
            # Triangle centroids: the texel under the centroid's TEXCOORD_1 is the baked texel
            # whose samples lie at the centroid's world position.
            c_uv = uv1[idx].mean(1)
            c_pos = pos[idx].mean(1)
            x = np.floor(c_uv[:, 0] * W).astype(int)
            y = np.floor(c_uv[:, 1] * H).astype(int)
            rows = tx.lookup[tx.offset[k] + y * W + x]
            assert (rows >= 0).all()
            texel_pos = np.nanmean(tx.sample_position[rows], 1)
            mpt = 1.0 / res.atlas.texels_per_metre
            assert np.linalg.norm(texel_pos - c_pos, axis=1).max() < 2 * mpt
            # The EXR holds exactly what the gather computed, at (x, y) with y from the top row.
            valid = tx.valid[rows]
            np.testing.assert_array_equal(exr[k][y[valid], x[valid]], g.value[rows[valid]].astype(np.float32))
            checked += valid.sum()
    assert checked > 20
    # The 8-bit PNG behind MOZ_lightmap decodes (sRGB, times intensity) to the EXR within
    # quantisation: half a code step times the largest slope of the sRGB decoding curve (2.3).
    mat = next(m for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions)
    ext = mat.extensions["MOZ_lightmap"]
    assert ext["texCoord"] == 1 and ext["intensity"] == pytest.approx(rep["intensity"])
    img = doc.images[doc.textures[ext["index"]].source]
    v = doc.bufferViews[img.bufferView]
    import io
    png = np.asarray(Image.open(io.BytesIO(blob[v.byteOffset:v.byteOffset + v.byteLength])).convert("RGB")) / 255.0
    lin = np.where(png <= 0.04045, png / 12.92, ((png + 0.055) / 1.055) ** 2.4) * ext["intensity"]
    assert np.abs(lin - exr[0]).max() <= 2.3 * 0.5 / 255 * ext["intensity"] * 1.001


def test_every_texel_beside_a_chart_is_filled(cornell):
    res, out = cornell
    rep = json.loads((out / "report.json").read_text())
    img = read_exr(out / rep["lightmaps"][0]["path"])
    cov = res.lightmaps.coverage[0]
    from scipy.ndimage import binary_dilation
    ring = binary_dilation(cov, iterations=2) & ~cov
    lum = img @ [0.2126, 0.7152, 0.0722]
    # Dilated texels take their neighbours' light: none is black where its chart beside it is lit.
    # A texel of a chart's footprint (stages.packing; lightmap.owners) takes that chart's light
    # alone (io.images.own_ring): a black chart's ring (a block's face on the floor) is black though
    # a lit chart's texels touch it, so "beside" is a lit texel of the owner, within one texel.
    from lightbake.stages import lightmap
    owner = lightmap.owners(res.texels, res.atlas)[0]
    assert owner is not None  # packed by footprints, the default
    lit = cov & (lum > 1e-3)
    h, w = cov.shape
    pad_lit, pad_owner = np.pad(lit, 1), np.pad(owner, 1, constant_values=-2)
    own_lit = np.zeros_like(cov)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            nb_lit = pad_lit[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            own_lit |= nb_lit & (pad_owner[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] == owner)
    in_footprint = ring & (owner >= 0) & own_lit
    assert in_footprint.sum() > 100
    assert (lum[in_footprint] > 0).all()
    # a texel of no footprint beside a lit texel is push-pull's, from the lit texels round it
    lit_neighbour = binary_dilation(lit, iterations=1)
    assert (lum[ring & (owner < 0) & lit_neighbour] > 0).all()


def test_cornell_box_bleeds_colour_onto_the_floor(cornell):
    res, _ = cornell
    tx, s = res.texels, res.scene
    floor = s.instances.names.index("mesh 'Floor' primitive 0 (node 'Floor')")
    on_floor = (s.instance[tx.triangle] == floor) & tx.valid
    pos = np.nanmean(tx.sample_position, 1)
    v = res.gathered.value
    near_red = on_floor & (pos[:, 0] < -0.22) & (pos[:, 2] > 0.0)
    near_green = on_floor & (pos[:, 0] > 0.22) & (pos[:, 2] > 0.0)
    assert near_red.sum() > 50 and near_green.sum() > 50
    redness = lambda m: v[m, 0].mean() / v[m, 1].mean()  # noqa: E731
    greenness = lambda m: v[m, 1].mean() / v[m, 0].mean()  # noqa: E731
    # The light is (17, 12, 4): white walls alone give R/G = 17/12 everywhere; bounces off the
    # red wall raise it near that wall, the green wall lowers it near the other.
    assert redness(near_red) > 1.1 * redness(near_green)
    assert greenness(near_green) > 1.1 * greenness(near_red)


def test_report_contract(cornell):
    res, out = cornell
    rep = json.loads((out / "report.json").read_text())
    for key in ("lightmaps", "stages", "solver", "rays", "patches", "texels", "seconds_total"):
        assert key in rep
    assert [s["name"] for s in rep["stages"]] == ["load", "sides", "unwrap", "texels", "surface", "patches", "form_factors",
                                                  "solve", "gather", "ao", "probes", "directional", "shadowmask", "lightmap", "seams",
                                                  "export"]
    for s in rep["stages"]:
        assert set(s) >= {"name", "seconds", "skipped", "reason"} and s["seconds"] >= 0
    assert rep["solver"]["method"] and rep["solver"]["iterations"] > 0
    h = rep["solver"]["history"]
    assert all(set(e) == {"seconds", "residual", "unshot"} for e in h)
    assert h[-1]["residual"] < h[0]["residual"]
    r = rep["rays"]
    assert r["total"] >= r["form_factors"] + r["gather"] + r["direct"] > 0
    assert rep["patches"] == len(res.patches) and rep["texels"] == len(res.texels)
    assert sum(s["seconds"] for s in rep["stages"]) <= rep["seconds_total"]
    for lm in rep["lightmaps"]:
        assert (out / lm["path"]).is_file() and not os.path.isabs(lm["path"])


def test_stage_with_nothing_to_do_is_skipped_with_reason(tmp_path):
    # Albedo 0 everywhere: no bounce, so no form factors and no solve.
    p = analytic.plane_with_point_light(tmp_path / "pt.glb", 1.0, 5.0)
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    st = {s["name"]: s for s in res.report["stages"]}
    assert st["form_factors"]["skipped"] and "albedo 0" in st["form_factors"]["reason"]
    assert st["solve"]["skipped"] and not st["gather"]["skipped"]
    assert res.report["rays"]["form_factors"] == 0


def test_scene_without_light_bakes_black_with_a_warning(tmp_path):
    p = analytic.closed_box(tmp_path / "dark.glb", 0.5, 0.0)
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    assert res.report["warnings"] and "no light" in res.report["warnings"][0]
    assert not res.gathered.value.any()
    assert (tmp_path / "o.glb").is_file()


def test_same_seed_same_bytes_any_thread_count(tmp_path):
    outs = []
    for i, threads in enumerate((1, 2, 2)):
        d = tmp_path / f"run{i}"
        d.mkdir()
        bake(fixtures.CORNELL_BOX, d / "c.glb", Settings(quality="draft", resolution=64, threads=threads), d / "r.json")
        outs.append(((d / "c.glb").read_bytes(), (d / "c_lightmap0.exr").read_bytes()))
    assert outs[0] == outs[1] == outs[2]
    d = tmp_path / "other"
    d.mkdir()
    bake(fixtures.CORNELL_BOX, d / "c.glb", Settings(quality="draft", resolution=64, seed=1), d / "r.json")
    assert (d / "c_lightmap0.exr").read_bytes() != outs[0][1]


def test_several_atlases_and_instanced_meshes_export(tmp_path):
    def build(doc, blob):
        m = analytic.gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1), emissive=(1, 1, 1), emissive_strength=0.5)
        node = analytic.add_quad(doc, blob, "a", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], m)
        analytic.gltfdoc.add_node(doc, "b", doc.nodes[node].mesh, translation=(0, 0, 1), rotation=(1, 0, 0, 0))
    p = analytic.write(build, tmp_path / "inst.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", texel_size=0.02, max_size=32))
    doc = gl.GLTF2().load(str(tmp_path / "o.glb"))
    assert res.atlas.count > 1 and len(res.report["lightmaps"]) == res.atlas.count
    # Two nodes, two meshes now: each placement has its own TEXCOORD_1.
    assert doc.nodes[0].mesh != doc.nodes[1].mesh
    atlases = {p.extras["lightbake"]["atlas"] for m in doc.meshes for p in m.primitives}
    assert atlases == set(range(res.atlas.count))
    lm = {m.extensions["MOZ_lightmap"]["index"] for m in doc.materials}
    assert len(lm) == res.atlas.count


def _validate(paths):
    if not (VALIDATOR / "node_modules" / "gltf-validator").is_dir() or shutil.which("node") is None:
        if os.environ.get("CI"):
            pytest.fail("gltf-validator is not installed (npm ci in tests/validator)")
        pytest.skip("gltf-validator not installed: run npm ci in tests/validator")
    outp = subprocess.run(["node", str(VALIDATOR / "validate.mjs"), *map(str, paths)], capture_output=True, text=True,
                          check=True)
    return json.loads(outp.stdout)


def test_output_passes_khronos_validator(cornell, tmp_path):
    res, out = cornell
    gltf = tmp_path / "c.gltf"
    bake(fixtures.CORNELL_BOX, gltf, Settings(quality="draft", resolution=64))
    for r in _validate([out / "cornell.glb", gltf]):
        errors = [m for m in r["messages"] if m["severity"] <= 1]
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, errors


def _quantized_floor(doc, blob):
    """A floor and a lamp whose POSITION and NORMAL are KHR_mesh_quantization's normalised SHORT
    VEC3 (6-byte elements: padded to 8 in the file), scaled by the node."""
    from lightbake.io import gltfdoc
    floor = gltfdoc.add_material(doc, "floor", (0.6, 0.6, 0.6, 1))
    lamp = gltfdoc.add_material(doc, "lamp", (0, 0, 0, 1), emissive=(1, 1, 1), emissive_strength=5.0)
    for name, z, mat, sign in (("floor", 0, floor, 1), ("lamp", 32767, lamp, -1)):
        pos = np.array([[-32767, -32767, z], [32767, -32767, z], [32767, 32767, z], [-32767, 32767, z]], np.int16)
        nrm = np.tile(np.array([0, 0, 32767 * sign], np.int16), (4, 1))
        acc = []
        for a in (pos, nrm):
            data, stride = gltfdoc.vertex_layout(a)
            view = blob.add_view(data, gl.ARRAY_BUFFER, stride=stride)
            doc.accessors.append(gl.Accessor(bufferView=view, componentType=gl.SHORT, normalized=True, count=4,
                                             type=gl.VEC3, min=a.min(0).tolist(), max=a.max(0).tolist()))
            acc.append(len(doc.accessors) - 1)
        faces = np.array([0, 1, 2, 0, 2, 3] if sign > 0 else [0, 2, 1, 0, 3, 2], np.uint16)
        idx = blob.add_accessor(faces, gl.ELEMENT_ARRAY_BUFFER, minmax=True)
        doc.meshes.append(gl.Mesh(name=name, primitives=[gl.Primitive(
            attributes=gl.Attributes(POSITION=acc[0], NORMAL=acc[1]), indices=idx, material=mat)]))
        gltfdoc.add_node(doc, name, len(doc.meshes) - 1, scale=(1, 1, 0.5))
    gltfdoc.use_extension(doc, "KHR_mesh_quantization", required=True)


@pytest.mark.parametrize("source", ["quantized floor", "draco"])
def test_quantized_vertex_attributes_stay_4_byte_aligned_in_the_output(tmp_path, source):
    """Export rewrites every lightmapped primitive's attributes; SHORT VEC3 ones were written
    tightly packed (6-byte elements), which the Khronos validator rejects
    (MESH_PRIMITIVE_ACCESSOR_UNALIGNED). "draco": gltf-transform's quantize, then draco, of
    Blender's materials.glb (tests/test_draco.py)."""
    p = analytic.write(_quantized_floor, tmp_path / "q.glb") if source != "draco" else \
        fixtures.HERE / "gltf_transform" / "materials_quantized_draco.glb"
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    doc = gl.GLTF2().load(str(tmp_path / "o.glb"))
    shorts = [doc.accessors[p.attributes.POSITION] for m in doc.meshes for p in m.primitives]
    assert all(a.componentType == gl.SHORT and doc.bufferViews[a.bufferView].byteStride == 8 for a in shorts)
    for r in _validate([tmp_path / "o.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]
    if source != "draco":
        from lightbake.io import load
        back = load.load(tmp_path / "o.glb")
        assert np.allclose(np.sort(back.positions.reshape(-1, 3), 0), np.sort(res.scene.positions.reshape(-1, 3), 0))


def test_a_replaced_texcoord_1_is_kept_where_its_textures_read_it(tmp_path):
    """A material whose occlusion texture reads TEXCOORD_1 (Blender's exporter writes a second UV
    map as TEXCOORD_1, and an AO map on it), on a mesh beside one without TEXCOORD_1: the unwrap
    cannot reuse it, and the export used to drop it, so the AO map read the lightmap UVs. It is now
    TEXCOORD_2, the textures that read set 1 read set 2, and the lightmap keeps set 1. A custom
    attribute (_BATCH) is kept too (the export dropped attributes starting with '_')."""
    from lightbake.fixtures import make_materials as mm
    from lightbake.io import gltfdoc
    uv1 = np.array([[0.1, 0.2], [0.3, 0.2], [0.3, 0.4], [0.1, 0.4]], np.float32)

    def build(doc, blob):
        ao = mm.add_texture(blob, np.full((4, 4, 4), 200, np.uint8), "ao")
        detail = mm.add_texture(blob, np.full((4, 4, 4), 255, np.uint8), "detail")
        m = gltfdoc.add_material(doc, "ao_on_uv2", (0.6, 0.6, 0.6, 1))
        doc.materials[m].occlusionTexture = gl.OcclusionTextureInfo(index=ao, texCoord=1)
        doc.materials[m].emissiveTexture = gl.TextureInfo(index=detail, texCoord=0, extensions={
            "KHR_texture_transform": {"texCoord": 1, "scale": [2, 2]}})
        gltfdoc.use_extension(doc, "KHR_texture_transform")
        plain = gltfdoc.add_material(doc, "plain", (0.5, 0.5, 0.5, 1))
        node = analytic.add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], m)
        attrs = doc.meshes[doc.nodes[node].mesh].primitives[0].attributes
        attrs.TEXCOORD_1 = blob.add_accessor(uv1, gl.ARRAY_BUFFER)
        attrs._BATCH = blob.add_accessor(np.arange(4, dtype=np.float32), gl.ARRAY_BUFFER)
        analytic.add_quad(doc, blob, "wall", [[-1, 0, -1], [1, 0, -1], [1, 1, -1], [-1, 1, -1]], plain)
        mm.add_lights(doc, [({"type": "point", "intensity": 3.0}, {"translation": [0, 1, 0]})])
    src = analytic.write(build, tmp_path / "ao.glb")
    bake(src, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    doc = gl.GLTF2().load(str(tmp_path / "o.glb"))
    floor = next(m for m in doc.meshes if m.name == "floor").primitives
    blob = doc.binary_blob()

    def values(acc):
        a, v = doc.accessors[acc], doc.bufferViews[doc.accessors[acc].bufferView]
        k = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[a.type]
        return np.frombuffer(blob, np.float32, a.count * k, (v.byteOffset or 0) + (a.byteOffset or 0)).reshape(-1, k)
    for prim in floor:
        kept, pos = values(prim.attributes.TEXCOORD_2), values(prim.attributes.POSITION)
        # Each vertex keeps its own old uv: the quad's corners (x, z) = (+-1, +-1) map to uv1's.
        corner = ((pos[:, 0] > 0).astype(int) + 2 * (pos[:, 2] < 0)).astype(int)
        assert np.allclose(kept, uv1[[0, 1, 3, 2]][corner])
        assert set(values(getattr(prim.attributes, "_BATCH"))[:, 0]) <= {0, 1, 2, 3}
        assert not np.allclose(values(prim.attributes.TEXCOORD_1), kept)  # the lightmap's own set
        mat = doc.materials[prim.material]
        assert mat.occlusionTexture.texCoord == 2 and (mat.emissiveTexture.texCoord or 0) == 0
        assert mat.emissiveTexture.extensions["KHR_texture_transform"]["texCoord"] == 2
        assert mat.extensions["MOZ_lightmap"]["texCoord"] == 1
    r = _validate([tmp_path / "o.glb"])[0]
    assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]


def test_meshes_that_need_no_lightmap_are_left_out_and_kept(tmp_path):
    def build(doc, blob):
        lit = analytic.gltfdoc.add_material(doc, "lit", (0.5, 0.5, 0.5, 1))
        unlit = analytic.gltfdoc.add_material(doc, "unlit", (0.2, 0.8, 0.2, 1))
        doc.materials[unlit].extensions = {"KHR_materials_unlit": {}}
        analytic.gltfdoc.use_extension(doc, "KHR_materials_unlit")
        glow = analytic.gltfdoc.add_material(doc, "glow", (0, 0, 0, 1), emissive=(1, 1, 1), emissive_strength=3.0)
        analytic.add_quad(doc, blob, "floor", [[-2, 0, 2], [2, 0, 2], [2, 0, -2], [-2, 0, -2]], lit)
        analytic.add_quad(doc, blob, "sign", [[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, 1.0, 0], [-0.5, 1.0, 0]], unlit)
        analytic.add_quad(doc, blob, "panel", [[-0.3, 1.5, -0.3], [0.3, 1.5, -0.3], [0.3, 1.5, 0.3], [-0.3, 1.5, 0.3]], glow)
        hidden = analytic.add_quad(doc, blob, "ghost", [[1, 0.2, 1], [1.5, 0.2, 1], [1.5, 0.7, 1], [1, 0.7, 1]], lit)
        doc.nodes[hidden].extensions = {"KHR_node_visibility": {"visible": False}}
        morph = analytic.add_quad(doc, blob, "flag", [[-1.5, 0.2, 1], [-1, 0.2, 1], [-1, 0.7, 1], [-1.5, 0.7, 1]], lit)
        prim = doc.meshes[doc.nodes[morph].mesh].primitives[0]
        prim.targets = [{"POSITION": blob.add_accessor(np.zeros((4, 3), np.float32), gl.ARRAY_BUFFER, minmax=True)}]
        times = blob.add_accessor(np.array([0.0, 1.0], np.float32), minmax=True)
        weights = blob.add_accessor(np.array([0.0, 1.0], np.float32))
        doc.animations.append(gl.Animation(samplers=[gl.AnimationSampler(input=times, output=weights)],
                                           channels=[gl.AnimationChannel(sampler=0, target=gl.AnimationChannelTarget(
                                               node=morph, path="weights"))]))
    p = analytic.write(build, tmp_path / "mixed.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=64))
    reasons = " | ".join(f"{x['what']}: {x['reason']}" for x in res.report["left_out"])
    assert "unlit material" in reasons and "purely emissive" in reasons
    assert "hidden" in reasons and "morph-animated" in reasons
    lm = dict(zip([n.split("'")[1] for n in res.scene.instances.names], res.scene.instances.lightmapped))
    assert lm == {"floor": True, "sign": False, "panel": False}
    src, out = gl.GLTF2().load(str(p)), gl.GLTF2().load(str(tmp_path / "o.glb"))
    names = {n.name: n for n in out.nodes}
    for kept in ("sign", "panel", "ghost", "flag"):  # as they were: no TEXCOORD_1, same data
        prim = out.meshes[names[kept].mesh].primitives[0]
        assert prim.attributes.TEXCOORD_1 is None and "lightbake" not in (prim.extras or {})
        s_prim = src.meshes[[n.name for n in src.nodes].index(kept)].primitives[0]
        a, b = out.accessors[prim.attributes.POSITION], src.accessors[s_prim.attributes.POSITION]
        ablob, bblob = out.binary_blob(), src.binary_blob()
        va, vb = out.bufferViews[a.bufferView], src.bufferViews[b.bufferView]
        assert ablob[va.byteOffset:va.byteOffset + va.byteLength] == bblob[vb.byteOffset:vb.byteOffset + vb.byteLength]
        # Its material is the source's: the ghost and the flag share `lit` with the floor, whose
        # copy gets MOZ_lightmap on a TEXCOORD_1 they do not have (engines would read set 1 anyway).
        assert "MOZ_lightmap" not in (out.materials[prim.material].extensions or {}), kept
        assert out.materials[prim.material].name == src.materials[s_prim.material].name
    floor = out.meshes[names["floor"].mesh].primitives[0]
    assert floor.attributes.TEXCOORD_1 is not None and "MOZ_lightmap" in out.materials[floor.material].extensions
    # The glowing panel (facing down) still lights the floor under it ...
    tx = res.texels
    pos = np.nanmean(tx.sample_position, 1)
    under = tx.valid & (np.abs(pos[:, 0]) < 0.2) & (np.abs(pos[:, 2] - 0.5) < 0.2)
    assert res.gathered.value[under, 0].mean() > 0.05
    # ... and the unlit sign is still in the ray scene: it blocks light.
    from lightbake.rays.tracer import Tracer
    hit, *_ = Tracer(res.scene).intersect(np.array([[0.0, 0.75, 0.5]]), np.array([[0.0, 0.0, -1.0]]))
    assert res.scene.instance[hit[0]] == 1


def test_skinned_mesh_is_left_out_of_the_bake_and_kept(tmp_path):
    def build(doc, blob):
        m = analytic.gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1), emissive=(1, 1, 1), emissive_strength=1.0)
        analytic.add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], m)
        arm = analytic.add_quad(doc, blob, "arm", [[0, 0.5, 0], [0.2, 0.5, 0], [0.2, 0.9, 0], [0, 0.9, 0]], m)
        prim = doc.meshes[doc.nodes[arm].mesh].primitives[0]
        prim.attributes.JOINTS_0 = blob.add_accessor(np.zeros((4, 4), np.uint8), gl.ARRAY_BUFFER)
        prim.attributes.WEIGHTS_0 = blob.add_accessor(np.tile(np.float32([1, 0, 0, 0]), (4, 1)), gl.ARRAY_BUFFER)
        joint = analytic.gltfdoc.add_node(doc, "bone", root=False)
        doc.nodes[arm].children = [joint]
        ibm = blob.add_accessor(np.eye(4, dtype=np.float32).reshape(1, 16), None)
        doc.skins.append(gl.Skin(joints=[joint], inverseBindMatrices=ibm))
        doc.nodes[arm].skin = 0
    p = analytic.write(build, tmp_path / "skinned.glb")
    res = bake(p, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    assert any("skinned" in x["reason"] for x in res.report["left_out"])
    assert len(res.scene.instances) == 1  # only the floor is baked
    out = gl.GLTF2().load(str(tmp_path / "o.glb"))
    arm = next(n for n in out.nodes if n.name == "arm")
    prim = out.meshes[arm.mesh].primitives[0]
    assert prim.attributes.JOINTS_0 is not None and prim.attributes.TEXCOORD_1 is None and arm.skin == 0
    for r in _validate([tmp_path / "o.glb"]):
        assert r["numErrors"] == 0, r["messages"][:5]


def test_report_counts_the_work_left_out(tmp_path):
    # Two squares: the receiver is black, so its patches are never shot.
    res = bake(analytic.two_squares(tmp_path / "s.glb", "parallel"), tmp_path / "o.glb",
               Settings(quality="draft", resolution=32))
    w = res.report["work_left_out"]
    black = int((res.patches.albedo.max(1) <= 0).sum())
    assert black > 0 and w["patches_zero_albedo"]["count"] == black
    assert w["stages_skipped"]["count"] == sum(s["skipped"] for s in res.report["stages"])
    assert w["texels_inside_geometry"]["count"] == int((~res.texels.valid).sum())

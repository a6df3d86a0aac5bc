"""Per-object lighting settings (issue 29, part 2) through whole bakes: lightmap, static,
cast_shadows and scale, from a node's extras and from a --settings file's [[objects]] tables.

The scene: a floor (a 4 x 0.1 x 4 m slab, top at y = 0) and a block (1 x 0.5 x 1 m, x and z in
[-0.5, 0.5], y in [0.5, 1]) floating over it, lit by a sun travelling along (1, -1, 0) / sqrt(2),
so that it shines on the block's top and its -x face. Nothing else is there, which gives three
regions of the floor's top with exact expectations:
- the shadow: a floor point (x, 0, z) sees the sun along (-1, 1, 0); that line is inside the
  block for x - y in [-0.5, 0.5] at some y in [0.5, 1], so for x in [0, 1.5], |z| < 0.5. Texels
  with x in [0.3, 1.2], |z| < 0.3 are inside it with a margin of more than a texel (32-texel atlas
  over about 50 m^2 of surface: about 0.2 m a texel).
- the open floor (x < -1.6 or x > 1.8, any z): sunlit, E cos 45 / pi, nothing between it and the
  sun.
- beside the lit -x face (x in [-1.4, -0.7], |z| < 0.3): lit by the sun and by what that face
  reflects. The floor is flat and nothing else stands on it, so the block is the only surface
  that can send the floor's top any indirect light: indirect light there means the block bounces.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake.cli.main import main
from lightbake.core.lighting_settings import NodeSettings
from lightbake.core.settings import Settings
from lightbake.io import gltfdoc
from lightbake.io.images import read_exr
from lightbake.io.load import load
from lightbake.run.bake import bake

SUN_LUX = 3.0
SETTINGS = dict(quality="draft", gather_rays=8, resolution=32, denoise=False, threads=1)


def _box(lo, hi):
    import trimesh
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _scene(path: Path, block_extras=None, floor_extras=None) -> Path:
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    grey = gltfdoc.add_material(doc, "grey", (0.6, 0.6, 0.6, 1))
    for name, (lo, hi), extras in (("Floor", ((-2, -0.1, -2), (2, 0, 2)), floor_extras),
                                   ("Block", ((-0.5, 0.5, -0.5), (0.5, 1.0, 0.5)), block_extras)):
        m = _box(lo, hi)
        tri = m.vertices[m.faces]
        n = np.repeat(m.face_normals, 3, 0)
        mesh = gltfdoc.add_mesh(blob, name, tri.reshape(-1, 3), np.arange(len(tri) * 3).reshape(-1, 3), grey,
                                normals=n)
        node = gltfdoc.add_node(doc, name, mesh)
        if extras is not None:
            doc.nodes[node].extras = extras
    doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": SUN_LUX, "name": "Sun"}]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    # A directional light travels along its node's -Z: the node turns -Z onto (1, -1, 0) / sqrt(2).
    gltfdoc.add_node(doc, "Sun", rotation=_rotation_to((1.0, -1.0, 0.0)),
                     extensions={"KHR_lights_punctual": {"light": 0}})
    blob.finish().save_binary(str(path))
    return path


def _rotation_to(direction) -> list:
    """The glTF quaternion (x, y, z, w) turning -Z onto `direction` (the shortest arc)."""
    a = np.array([0.0, 0.0, -1.0])
    b = np.asarray(direction, float) / np.linalg.norm(direction)
    axis = np.cross(a, b)
    q = np.array([*axis, 1.0 + a @ b])
    q /= np.linalg.norm(q)
    return [float(v) for v in q]


def _bake(tmp: Path, name: str, **extras):
    src = _scene(tmp / f"{name}.glb", **extras)
    out = tmp / "out" / f"{name}.glb"
    return bake(src, out, Settings(**SETTINGS)), out


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("objects")
    return {
        "default": _bake(tmp, "default"),
        "lightmap": _bake(tmp, "lightmap", block_extras={"lightbake": {"lightmap": False}}),
        "static": _bake(tmp, "static", block_extras={"lightbake_static": 0}),  # Blender's boolean: 0
        "cast_shadows": _bake(tmp, "cast_shadows", block_extras={"lightbake": {"cast_shadows": False}}),
        "scale": _bake(tmp, "scale", floor_extras={"lightbake_scale": 2.0}),
        "tmp": tmp,
    }


def _instance_of(res, node_name: str) -> int:
    return _instance_in(res.scene, node_name)


def _instance_in(scene, node_name: str) -> int:
    names = [scene.document.nodes[int(n)].name for n in scene.instances.node]
    return names.index(node_name)


def _floor_regions(res):
    """Texel rows of the floor's top in the shadow, the open floor and beside the block's lit face."""
    tx, scene = res.texels, res.scene
    floor = _instance_of(res, "Floor")
    tri = tx.triangle
    top = (scene.instance[tri] == floor) & (scene.geometric_normals[tri][:, 1] > 0.9) & tx.valid
    p = tx.sample_position[:, 0]
    x, z = p[:, 0], p[:, 2]
    shadow = top & (x > 0.3) & (x < 1.2) & (np.abs(z) < 0.3)
    open_ = top & ((x < -1.6) | (x > 1.8))
    beside = top & (x > -1.4) & (x < -0.7) & (np.abs(z) < 0.3)
    assert shadow.sum() >= 4 and open_.sum() >= 10 and beside.sum() >= 4, (shadow.sum(), open_.sum(), beside.sum())
    return shadow, open_, beside


def _texcoord1(out: Path) -> dict:
    doc = gl.GLTF2().load(str(out))
    return {n.name: [p.attributes.TEXCOORD_1 is not None for p in doc.meshes[n.mesh].primitives]
            for n in doc.nodes if n.mesh is not None}


# Direct light from a directional light is exact (one shadow ray, no randomness): a lit floor texel
# has E cos(45 deg) / pi = SUN_LUX x 0.7071 / pi, a shadowed one 0 from the sun.
LIT = SUN_LUX * np.sqrt(0.5) / np.pi


def test_default_bake_has_the_shadow_and_the_bounce(bakes):
    """The reference the other tests compare with: the block's shadow has no direct sun, the open
    floor has exactly E cos / pi, and the floor beside the lit face has indirect light (from the
    block: nothing else can send the floor's top any)."""
    res, _ = bakes["default"]
    shadow, open_, beside = _floor_regions(res)
    d = res.gathered.direct.mean(1)
    assert np.allclose(d[open_], LIT, rtol=1e-4)
    assert d[shadow].max() < 1e-6 * LIT
    assert res.gathered.indirect.mean(1)[beside].mean() > 0.005 * LIT


def test_lightmap_false_still_casts_its_shadow_and_bounces_but_gets_no_lightmap(bakes):
    """lightmap = false: the floor under the block is as dark as in the default bake and the floor
    beside it gets the same bounce from it: the lighting is the default bake's texel for texel,
    the same bits (the block keeps its charts, texels and patches, which the export does not
    show); the block's primitive has no TEXCOORD_1 and its material no lightmap."""
    res, out = bakes["lightmap"]
    ref, _ = bakes["default"]
    shadow, open_, beside = _floor_regions(res)
    assert res.gathered.direct.mean(1)[shadow].max() < 1e-6 * LIT
    assert res.gathered.indirect.mean(1)[beside].mean() > 0.005 * LIT
    assert np.array_equal(res.gathered.value, ref.gathered.value)
    assert _texcoord1(out) == {"Floor": [True], "Block": [False]}
    doc = gl.GLTF2().load(str(out))
    block = next(n for n in doc.nodes if n.name == "Block")
    material = doc.materials[doc.meshes[block.mesh].primitives[0].material]
    assert "MOZ_lightmap" not in (material.extensions or {})
    report = json.loads(res.report_path.read_text())
    assert report["objects"] == [{"node": "Block", "index": 1, "lightmap": False}]


def test_static_false_is_out_of_the_bake_and_kept_unchanged(bakes):
    """static = false (Blender's 0): no shadow, no bounce (the floor's shadow region gets the open
    floor's direct light; beside the block the floor has no indirect light at all: nothing is
    left to send it any), no texel on the block; the block is in the output as the source had
    it, without TEXCOORD_1, and the report's left_out and objects name it."""
    res, out = bakes["static"]
    shadow, open_, beside = _floor_regions(res)
    d = res.gathered.direct.mean(1)
    assert np.allclose(d[shadow], LIT, rtol=1e-4)
    assert np.abs(res.gathered.indirect[beside]).max() == 0.0
    assert "Block" not in [res.scene.document.nodes[int(n)].name for n in res.scene.instances.node]
    assert _texcoord1(out) == {"Floor": [True], "Block": [False]}
    src = gl.GLTF2().load(str(bakes["tmp"] / "static.glb"))
    baked = gl.GLTF2().load(str(out))
    s_block = next(n for n in src.nodes if n.name == "Block")
    b_block = next(n for n in baked.nodes if n.name == "Block")
    s_acc = src.accessors[src.meshes[s_block.mesh].primitives[0].attributes.POSITION]
    b_acc = baked.accessors[baked.meshes[b_block.mesh].primitives[0].attributes.POSITION]
    assert (s_acc.count, s_acc.min, s_acc.max) == (b_acc.count, b_acc.min, b_acc.max)
    report = json.loads(res.report_path.read_text())
    assert any("static = false" in x["reason"] and "Block" in x["what"] for x in report["left_out"])
    assert report["objects"] == [{"node": "Block", "index": 1, "static": False}]


def test_cast_shadows_false_blocks_no_light_but_still_receives(bakes):
    """cast_shadows = false: the shadow region gets the open floor's direct light exactly (shadow
    rays pass through the block), and the floor beside it no indirect light (the form-factor and
    gather rays pass through it too: nothing reflects onto the floor). The block is still
    lightmapped: it has the default bake's texels, its top gets the sun's full E / pi x cos 45
    (its texels are lit: the sun meets its top at 45 degrees), and its underside the floor's
    bounce (its own gather rays meet the floor)."""
    res, out = bakes["cast_shadows"]
    ref, _ = bakes["default"]
    shadow, open_, beside = _floor_regions(res)
    d = res.gathered.direct.mean(1)
    assert np.allclose(d[shadow], LIT, rtol=1e-4)
    assert np.abs(res.gathered.indirect[beside]).max() == 0.0
    block = _instance_of(res, "Block")
    tri = res.texels.triangle
    mine = (res.scene.instance[tri] == block) & res.texels.valid
    ref_block = (ref.scene.instance[ref.texels.triangle] == _instance_of(ref, "Block")) & ref.texels.valid
    assert mine.sum() == ref_block.sum() > 0
    up = mine & (res.scene.geometric_normals[tri][:, 1] > 0.9)
    down = mine & (res.scene.geometric_normals[tri][:, 1] < -0.9)
    assert np.allclose(d[up], LIT, rtol=1e-4)
    assert res.gathered.indirect.mean(1)[down].mean() > 0.01 * LIT
    assert _texcoord1(out) == {"Floor": [True], "Block": [True]}


def _density(scene, atlas, node: str) -> float:
    """sqrt(texel-space area / world area) over one node's triangles: texels per metre."""
    i = _instance_in(scene, node)
    inst = scene.instances
    rows = np.arange(inst.first_triangle[i], inst.first_triangle[i] + inst.triangle_count[i])
    px = atlas.uv[rows].astype(np.float64) * atlas.sizes[atlas.atlas[rows]][:, None, :]
    e1, e2 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    return float(np.sqrt(uv_area / scene.areas[rows].sum()))


def test_scale_two_gives_the_floor_twice_the_density(bakes):
    """scale = 2 on the floor: its texels per metre over the block's is twice the default bake's
    ratio within 15% (the issue's bound). Why that is enough: xatlas packs every chart at one
    texels-per-unit, the floor's charts from positions grown 2 x, so a chart's density is exactly
    2 x unless the parameterisation stretches it; these charts are flat rectangles, which xatlas
    maps without stretch, so the ratio is 2 up to float32 uvs (measured 1.9999994), and the
    atlas-wide density fit (the resolution) scales both meshes alike and cancels. (The floor's
    density over the block's is 0.91, not 1, in the default bake at this resolution: what the
    packing does to single charts, the same in both bakes, so it cancels in the ratio of ratios.) 15% would still hold for
    curved charts, whose area-weighted stretch xatlas keeps to a few per cent. The floor's share
    of the atlas grows by scale^2 = 4: the atlas is still filled to the resolution."""
    res, out = bakes["scale"]
    ref, _ = bakes["default"]
    ratio = _density(res.scene, res.atlas, "Floor") / _density(res.scene, res.atlas, "Block")
    ref_ratio = _density(ref.scene, ref.atlas, "Floor") / _density(ref.scene, ref.atlas, "Block")
    assert abs(ratio / ref_ratio - 2.0) < 1e-3 * 2.0, (ratio, ref_ratio)  # float32 uvs: measured 1.9999994
    assert max(res.atlas.sizes[0]) <= SETTINGS["resolution"]
    # The floor held most of the atlas already (33.6 of 37.6 m^2): the block is what gives way, its
    # share going from 4 / 37.6 to 4 / (4 x 33.6 + 4) of the atlas, about a quarter as many texels.
    block_texels = np.sum(res.scene.instance[res.texels.triangle] == _instance_of(res, "Block"))
    ref_block = np.sum(ref.scene.instance[ref.texels.triangle] == _instance_of(ref, "Block"))
    print("density ratio", ratio / ref_ratio, "block texels", block_texels, ref_block)
    assert block_texels < 0.5 * ref_block
    report = json.loads(res.report_path.read_text())
    assert report["objects"] == [{"node": "Floor", "index": 0, "scale": 2.0}]
    assert report["texel_density"]["p95"] / report["texel_density"]["p05"] > 1.7  # floor and block differ


def test_toml_objects_give_the_same_bake_as_the_extras_and_a_glob_matching_nothing_warns(bakes, tmp_path, capsys):
    """`[[objects]] match = "Bl*"` with lightmap = false through the CLI gives the extras' bake,
    the same lightmap bytes; a second table whose glob matches no node is a warning, in the report
    and nothing else (the bake is the same). `lightbake info` with the same file lists the object."""
    src = _scene(tmp_path / "plain.glb")
    toml = tmp_path / "objects.toml"
    toml.write_text('[[objects]]\nmatch = "Bl*"\nlightmap = false\n\n[[objects]]\nmatch = "Lamp*"\nscale = 3.0\n')
    out = tmp_path / "out" / "plain.glb"
    argv = ["bake", str(src), "-o", str(out), "--settings", str(toml), "--quality", "draft", "--gather-rays", "8",
            "--resolution", "32", "--no-denoise", "--threads", "1"]
    assert main(argv) == 0
    ref_res, ref_out = bakes["lightmap"]
    got = read_exr(str(out.with_name("plain_lightmap0.exr")))
    want = read_exr(str(ref_out.with_name("lightmap_lightmap0.exr")))
    assert np.array_equal(got, want)
    assert _texcoord1(out) == {"Floor": [True], "Block": [False]}
    report = json.loads(out.with_name("plain.report.json").read_text())
    assert report["objects"] == [{"node": "Block", "index": 1, "lightmap": False}]
    assert any("[[objects]] 2 match 'Lamp*' matches no node" in w for w in report["warnings"]), report["warnings"]
    assert report["settings"]["object_rules"][0] == {"match": "Bl*", "table": 1, "source": str(toml), "lightmap": False}
    capsys.readouterr()
    assert main(["info", str(src), "--settings", str(toml), "--resolution", "32"]) == 0
    assert "object 'Block': lightmap = false" in capsys.readouterr().out


def test_bakes_with_object_settings_pass_the_khronos_validator(bakes):
    from test_bake import _validate
    paths = [bakes[k][1] for k in ("lightmap", "static", "cast_shadows", "scale")]
    for r in _validate(paths):
        errors = [m for m in r["messages"] if m["severity"] <= 1]
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, (r.get("uri"), errors)


# --- bad input, end to end: exit 2 and one line naming the object and the key -----------------


def _light_scene(path: Path, light_extras=None, node_extras=None) -> Path:
    _scene(path, block_extras=node_extras)
    doc = gl.GLTF2().load(str(path))
    if light_extras is not None:
        doc.extensions["KHR_lights_punctual"]["lights"][0]["extras"] = light_extras
    doc.save_binary(str(path))
    return path


@pytest.mark.parametrize("light, node, toml, says", [
    ({"lightbake": {"mode": "sometimes"}}, None, None,
     ["/extensions/KHR_lights_punctual/lights/0 'Sun'", "extras.lightbake.mode", "'sometimes'", "not a light mode"]),
    ({"lightbake_layer": 3}, None, None,
     ["/extensions/KHR_lights_punctual/lights/0 'Sun'", "extras.lightbake_layer", "not a string"]),
    (None, {"lightbake": {"scale": 0}}, None, ["/nodes/1 'Block'", "extras.lightbake.scale", "is 0,", "> 0"]),
    (None, {"lightbake_scale": -2.0}, None, ["/nodes/1 'Block'", "extras.lightbake_scale", "is -2.0", "> 0"]),
    (None, None, '[[objects]]\nmatch = "Block"\nscale = nan\n',
     ["objects.toml: [[objects]] 1 (match 'Block')", "scale is nan", "> 0"]),
    (None, None, '[[objects]]\nmatch = "Floor"\nscale = -1\n', ["[[objects]] 1 (match 'Floor')", "scale is -1"]),
    (None, None, '[[objects]]\nmatch = "Sun"\nmode = "bright"\n', ["[[objects]] 1 (match 'Sun')", "mode is 'bright'"]),
    (None, None, '[[objects]]\nmatch = "Sun"\nlayer = 7\n', ["[[objects]] 1 (match 'Sun')", "layer is 7", "not a string"]),
])
def test_bad_settings_exit_2_with_one_line_naming_the_object_and_key(tmp_path, capsys, light, node, toml, says):
    src = _light_scene(tmp_path / "bad.glb", light, node)
    argv = ["bake", str(src), "-o", str(tmp_path / "out" / "bad.glb"), "--quality", "draft", "--threads", "1"]
    if toml is not None:
        (tmp_path / "objects.toml").write_text(toml)
        argv += ["--settings", str(tmp_path / "objects.toml")]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for s in says:
        assert s in err, (s, err)
    assert not (tmp_path / "out" / "bad.glb").exists()


def test_load_puts_the_settings_on_the_scene_and_the_rules_win(tmp_path):
    """Scene.lighting holds the reader's LightingSettings; a rule overrides a node's extras and
    node_settings gives them per primitive instance."""
    from lightbake.io.gltf_settings import object_rules
    src = _scene(tmp_path / "s.glb", block_extras={"lightbake": {"cast_shadows": False}})
    scene = load(src)
    assert isinstance(scene.lighting.nodes, NodeSettings)
    assert scene.lighting.lights.names == ["Sun"]
    per = scene.node_settings()
    assert per.cast_shadows.tolist() == [True, False]
    rules = object_rules({"objects": [{"match": "Block", "cast_shadows": True, "scale": 0.5}]}, "x.toml")
    per = load(src, object_rules=tuple(rules)).node_settings()
    assert per.cast_shadows.tolist() == [True, True] and per.scale.tolist() == [1.0, 0.5]


def test_every_key_the_export_writes_into_a_material_reads_back(tmp_path):
    """Load now reads the settings of every file, a baked one too: the keys lightbake's export
    writes into a material's extras.lightbake (every lightmap format's) must not be refused as
    unknown settings. ktx2-hdr's two were missing from OUTPUT_KEYS."""
    from lightbake.io import export
    src = Path(export.__file__).read_text()
    import re
    written = set()
    for block in re.findall(r'merge_lightbake\([^,]+, \{([^}]*)\}', src):  # every key export writes goes through it
        written |= set(re.findall(r'"(\w+)":', block))
    assert {"lightmap", "encoding", "rgbm_range", "ktx2_hdr", "ktx2_hdr_encoding"} <= written
    doc = gl.GLTF2().load(str(_scene(tmp_path / "s.glb")))
    doc.materials[0].extras = {"lightbake": {k: "x" for k in written - {"probes", "atlas", "side"}}}
    doc.save_binary(str(tmp_path / "baked.glb"))
    assert load(tmp_path / "baked.glb").lighting.nodes.lightmap.all()


def test_the_blender_fixtures_settings_reach_load_the_ray_scene_and_the_unwrap():
    """modes.glb (Blender's exporter, custom properties): Character (static = 0) is left out at
    load; Chair and its child Chair back (inherited) keep their triangles but get no export
    vertices; Curtain's triangles are out of the ray scene and only its; Floor (scale 2) gets
    twice the walls' texels per metre (the same 15% as above: flat charts, one xatlas density)."""
    from lightbake.core.seeds import Seeds
    from lightbake.rays.tracer import Tracer
    from lightbake.stages import unwrap
    fixture = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "modes.glb"
    scene = load(fixture)
    names = [scene.document.nodes[int(n)].name for n in scene.instances.node]
    assert "Character" not in names and {"Chair", "Chair back", "Curtain", "Floor"} <= set(names)
    assert any("static = false" in x["reason"] and "'Character'" in x["what"] for x in scene.skipped)
    tracer = Tracer(scene, 1, seed=Seeds.of(0).tracer)
    try:
        curtain = np.isin(scene.instance, [i for i, n in enumerate(names) if n == "Curtain"])
        assert np.array_equal(tracer.occluders, ~curtain)
        assert np.isnan(tracer.local_positions[curtain]).all() and np.isfinite(tracer.local_positions[~curtain]).all()
    finally:
        tracer.close()
    atlas = unwrap.unwrap(scene, Settings(resolution=64, threads=1))
    for i, n in enumerate(names):
        assert (atlas.vertex_map[i] is None) == (n in ("Chair", "Chair back")), n
        assert (atlas.atlas[scene.instance == i] >= 0).all(), n  # every instance keeps its charts
    # flat charts, one-pass unwrap: exact but for float32 uvs (measured 1.99999983)
    assert abs(_density(scene, atlas, "Floor") / _density(scene, atlas, "Back") - 2.0) < 1e-3 * 2.0


def test_scale_holds_in_the_two_step_unwrap(tmp_path, monkeypatch):
    """With --cache, big scenes are charted mesh by mesh and the charts packed after
    (unwrap.TWO_STEP_TRIANGLES; lowered here to take that path on the small scene): the floor's
    charts are grown by its scale there, so its density over the block's is twice what it is
    without, within the same 15%. This path is less exact than the one-pass unwrap (where the
    ratio is 2 to 1e-6): xatlas packs the premade charts (add_uv_mesh) with per-chart rounding
    that a small chart feels most; measured 1.88 at resolution 128, 1.76 at 32 (the block's
    faces then span 2 texels), so the test runs at 128, where the block's faces span 8."""
    from lightbake.stages import unwrap
    monkeypatch.setattr(unwrap, "TWO_STEP_TRIANGLES", 0)
    ratios = {}
    for scale in (1.0, 2.0):
        scene = load(_scene(tmp_path / f"s{scale}.glb", floor_extras={"lightbake_scale": scale}))
        atlas = unwrap.unwrap(scene, Settings(resolution=128, threads=1, cache=str(tmp_path / "cache")))
        ratios[scale] = _density(scene, atlas, "Floor") / _density(scene, atlas, "Block")
    assert abs(ratios[2.0] / ratios[1.0] - 2.0) < 0.15 * 2.0, ratios

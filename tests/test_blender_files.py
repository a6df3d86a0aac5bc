"""Scenes Blender wrote (fixtures/blender, made by fixtures/blender/scenes.py with Blender 3.4.1):
read as Blender itself says they are, baked, and the output read back by Blender."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.run.bake import bake

HERE = Path(__file__).resolve().parents[1] / "fixtures" / "blender"


def _by_node(scene):
    out = {}
    for i, name in enumerate(scene.instances.names):
        node = re.search(r"\(node '(.*)'\)$", name).group(1)
        s, c = scene.instances.first_triangle[i], scene.instances.triangle_count[i]
        out.setdefault(node, []).append(slice(s, s + c))
    return out


@pytest.mark.parametrize("name", ["cornell", "hierarchy_yup", "hierarchy_zup", "materials"])
def test_geometry_is_what_blender_evaluated(name):
    truth = json.loads((HERE / f"{name}.json").read_text())["meshes"]
    scene = load.load(HERE / f"{name}.glb")
    nodes = _by_node(scene)
    assert set(nodes) == set(truth)
    for node, t in truth.items():
        rows = np.concatenate([np.arange(s.start, s.stop) for s in nodes[node]])
        pts = scene.positions[rows].reshape(-1, 3)
        assert len(rows) == t["triangles"], node
        np.testing.assert_allclose(scene.areas[rows].sum(), t["area"], rtol=1e-4, err_msg=node)
        np.testing.assert_allclose(pts.min(0), t["min"], atol=1e-5, err_msg=node)
        np.testing.assert_allclose(pts.max(0), t["max"], atol=1e-5, err_msg=node)


def test_mirrored_child_keeps_its_faces_outward():
    scene = load.load(HERE / "hierarchy_yup.glb")
    rows = np.concatenate([np.arange(s.start, s.stop) for s in _by_node(scene)["MirroredSmooth"]])
    centre = scene.positions[rows].reshape(-1, 3).mean(0)
    out = scene.positions[rows].mean(1) - centre
    live = scene.areas[rows] > 0
    assert (np.einsum("ij,ij->i", scene.geometric_normals[rows][live], out[live]) > 0).all()
    # Smooth shading: the shading normals vary over each face, unlike the flat sphere's.
    assert np.abs(scene.normals[rows][:, 0] - scene.normals[rows][:, 1]).max() > 1e-3


def test_lights_emission_and_camera_as_blender_set_them():
    c = load.load(HERE / "cornell.glb")
    np.testing.assert_allclose(c.lights.intensity[0], 20 / (4 * np.pi), rtol=1e-5)  # 20 W, SPEC read back
    lamp = c.materials.names.index("Lamp")
    np.testing.assert_allclose(c.materials.emission[lamp], 15.0, rtol=1e-6)
    assert [x["name"] for x in c.cameras] == ["Camera"]
    h = load.load(HERE / "hierarchy_yup.glb")
    kinds = dict(zip(h.lights.names, h.lights.kind))
    sun = h.lights.names.index("Sun")
    np.testing.assert_allclose(h.lights.intensity[sun], 3.0, rtol=1e-5)
    spot = h.lights.names.index("Spot")
    np.testing.assert_allclose(h.lights.intensity[spot], 300 / (4 * np.pi), rtol=1e-5)
    assert len(kinds) == 2


def test_baked_blender_scene_keeps_uvs_and_splits_linked_duplicates(tmp_path):
    res = bake(HERE / "hierarchy_yup.glb", tmp_path / "o.glb", Settings(quality="draft", resolution=128))
    src = gl.GLTF2().load(str(HERE / "hierarchy_yup.glb"))
    out = gl.GLTF2().load(str(tmp_path / "o.glb"))
    linked = [i for i, n in enumerate(src.nodes) if n.name and n.name.startswith("Linked")]
    assert len({src.nodes[i].mesh for i in linked}) == 1  # Blender wrote one mesh for three objects
    assert len({out.nodes[i].mesh for i in linked}) == 3  # each placement now has its own lightmap space
    for m in out.meshes:
        for p in m.primitives:
            assert p.attributes.TEXCOORD_0 is not None and p.attributes.TEXCOORD_1 is not None
    assert np.isfinite(res.gathered.value).all() and res.gathered.value.max() > 0


BLENDER_CHECK = """
import sys, json, numpy
numpy.bool = bool
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[sys.argv.index('--') + 1])
print('RESULT ' + json.dumps({o.name: {'uv': [u.name for u in o.data.uv_layers],
                                      'materials': [m.name for m in o.data.materials]}
                              for o in bpy.data.objects if o.type == 'MESH'}))
"""


def _baked_into_blender(tmp_path, source: str, script: str) -> dict:
    """Bake fixtures/blender/<source> (draft, 64), import the output into Blender (Debian's, in
    the background) with `script`, and return what its RESULT line says."""
    blender = shutil.which("blender")
    if blender is None:
        if os.environ.get("CI"):
            pytest.fail("blender is not installed (Debian: blender python3-numpy)")
        pytest.skip("blender not installed")
    bake(HERE / source, tmp_path / "o.glb", Settings(quality="draft", resolution=64))
    (tmp_path / "check.py").write_text(script)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p)
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(tmp_path / "check.py"), "--",
                        str(tmp_path / "o.glb")], capture_output=True, text=True, timeout=300, env=env)
    line = next((x for x in r.stdout.splitlines() if x.startswith("RESULT ")), None)
    assert line, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads(line[len("RESULT "):])


@pytest.mark.slow
def test_output_imports_back_into_blender(tmp_path):
    objs = _baked_into_blender(tmp_path, "cornell.glb", BLENDER_CHECK)
    truth = json.loads((HERE / "cornell.json").read_text())["meshes"]
    assert set(objs) == set(truth)
    for name, o in objs.items():
        assert len(o["uv"]) == 2, name  # TEXCOORD_1 became a second UV map
    src = gl.GLTF2().load(str(HERE / "cornell.glb"))
    # Each material comes back by its name; one that both a two-sided plane (its sides made
    # single-sided materials) and a closed box use has a copy, NAME_lightmapK.
    names = {m for o in objs.values() for m in o["materials"]}
    assert {n.split("_lightmap")[0] for n in names} == {m.name for m in src.materials}


BLENDER_SHAPES = """
import sys, json, numpy
numpy.bool = bool
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[sys.argv.index('--') + 1])
deps = bpy.context.evaluated_depsgraph_get()
out = {}
for o in bpy.data.objects:
    if o.type != 'MESH':
        continue
    keys = o.data.shape_keys
    ev = o.evaluated_get(deps)
    zs = [(o.matrix_world @ v.co).z for v in ev.to_mesh().vertices]
    out[o.name] = {'uv': len(o.data.uv_layers), 'top': max(zs),
                   'keys': {k.name: k.value for k in keys.key_blocks} if keys else {},
                   'animated': bool(keys and keys.animation_data and keys.animation_data.action)}
print('RESULT ' + json.dumps(out))
"""


@pytest.mark.slow
def test_a_baked_shape_key_scene_imports_back_into_blender_with_its_shape_keys(tmp_path):
    """shape_keys.glb baked: Blender's importer gives the crate back its shape key at 0.6 (and so
    its squashed top at 0.7 m), a second UV map (the lightmap's), and the blob its animated key."""
    objs = _baked_into_blender(tmp_path, "shape_keys.glb", BLENDER_SHAPES)
    crate = objs["Crate"]
    assert crate["keys"].get("Squash") == pytest.approx(0.6) and crate["top"] == pytest.approx(0.7, abs=1e-5)
    assert crate["uv"] == 2 and objs["Floor"]["uv"] == 2
    assert objs["Blob"]["animated"] and "Bulge" in objs["Blob"]["keys"] and objs["Blob"]["uv"] == 1


def test_blender_materials_texture_alpha_clip_and_sides():
    """materials.glb: Blender's image texture, Alpha Clip grille and double-sided planes."""
    from lightbake.core import materials
    r = bake(HERE / "materials.glb", Path(os.environ.get("TMPDIR", "/tmp")) / "lightbake_blender_materials.glb",
             Settings(quality="draft", resolution=160, denoise=False))
    sc, tx, pt = r.scene, r.texels, r.patches
    names = sc.materials.names
    grille = sc.materials.maps[names.index("Grille")]
    assert grille.alpha_mode == materials.MASK and grille.alpha_cutoff == 0.5
    front = tx.triangle < (sc.front_triangles or len(sc.material))
    mat = sc.material[tx.triangle]
    floor = np.flatnonzero((mat == names.index("Carpet")) & front & tx.valid)
    p = tx.sample_position[floor, 0]
    # The carpet: red for x < 0, white for x > 0, away from the colour edges (a texture pixel is
    # 0.25 m; the sampler repeats, so the floor's ends at x = -2 and 2 blend red and white too).
    per_texel_g = pt.albedo[pt.texel_patch[floor], 1]
    x = p[:, 0]
    assert (per_texel_g[(x < -0.6) & (x > -1.6)] < 1e-3).all() and (per_texel_g[(x > 0.6) & (x < 1.6)] > 0.7).all()
    # The sun straight down (Blender's default sun points along -Z): the grille's shadow on the
    # floor, half the area lit, dark under its bars.
    d = r.gathered.direct[floor, 1]
    lit = np.median(d[(np.abs(p[:, 0]) > 1.2) & (np.abs(p[:, 2]) > 1.2)])
    under = (np.abs(p[:, 0]) < 0.9) & (np.abs(p[:, 2]) < 0.9)
    assert abs(d[under].mean() / lit - 0.5) < 0.08
    # The planes show their backs (each gets a back copy); the closed sphere and torus do not.
    backs = {re.search(r"\(node '(.*)'\)", n).group(1) for n in sc.instances.names if n.endswith("(back)")}
    assert {"Floor", "Grille", "Sheet"} <= backs and not backs & {"Sphere", "Torus"}


def test_a_static_shape_key_bakes_in_the_shape_blender_shows_and_an_animated_one_stays_out(tmp_path):
    """shape_keys.glb: the crate's shape key "Squash" is at 0.6 with no animation (the exporter
    writes a morph target and mesh weights [0.6]); the blob's is keyframed. Before, both were left
    out as morph-animated: the crate cast no shadow and had no lightmap."""
    truth = json.loads((HERE / "shape_keys.json").read_text())["meshes"]
    scene = load.load(HERE / "shape_keys.glb")
    nodes = _by_node(scene)
    assert set(nodes) == {"Floor", "Crate"}
    for node in nodes:
        rows = np.concatenate([np.arange(s.start, s.stop) for s in nodes[node]])
        pts = scene.positions[rows].reshape(-1, 3)
        assert len(rows) == truth[node]["triangles"], node
        np.testing.assert_allclose(scene.areas[rows].sum(), truth[node]["area"], rtol=1e-4, err_msg=node)
        np.testing.assert_allclose(pts.min(0), truth[node]["min"], atol=1e-5, err_msg=node)
        np.testing.assert_allclose(pts.max(0), truth[node]["max"], atol=1e-5, err_msg=node)
    reasons = {x["what"]: x["reason"] for x in scene.skipped}
    assert "morph-animated" in reasons["mesh 'Cube.001' (node 'Blob')"]
    assert "[0.6]" in reasons["morph targets of mesh 'Cube' (node 'Crate')"]
    # The morphed normals: the squashed crate's top still faces up, its sides out.
    crate = np.concatenate([np.arange(s.start, s.stop) for s in nodes["Crate"]])
    top = crate[scene.positions[crate][:, :, 1].min(1) > 0.69]
    assert len(top) == 2 and np.allclose(scene.normals[top], [0, 1, 0], atol=1e-6)
    bake(HERE / "shape_keys.glb", tmp_path / "o.glb", Settings(quality="draft", resolution=64))
    out = gl.GLTF2().load(str(tmp_path / "o.glb"))
    cube = next(m for m in out.meshes if m.name == "Cube")
    assert cube.weights == pytest.approx([0.6]) and all(len(p.targets) == 1 for p in cube.primitives)
    assert all(p.attributes.TEXCOORD_1 is not None for p in cube.primitives)
    for p in cube.primitives:  # the targets follow the unwrap's vertex map
        n = out.accessors[p.attributes.POSITION].count
        assert all(out.accessors[a].count == n for a in p.targets[0].values())
    from test_bake import _validate
    r = _validate([tmp_path / "o.glb"])[0]
    assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]

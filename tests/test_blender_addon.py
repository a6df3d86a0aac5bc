"""The Blender add-on (issue 27, integrations/blender/).

Fast: the zip one command builds (integrations/blender/build_zip.py), and the loop matcher the
add-on uses (its match.py, pure numpy) on a chart seam. Slow: tests/blender/addon_check.py run
by Blender (`blender -b --factory-startup`) with a fresh user config; it installs the zip, builds
a scene, sets lightbake's settings through the panels, bakes with bpy.ops.lightbake.bake(),
cancels a bake, exports, removes the bake and bakes again. The checks here read the files
themselves (pygltflib, OpenImageIO, lightbake's own settings reader), never through the add-on's
code."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

try:
    import tomllib
except ImportError:  # Python 3.10: the project depends on tomli there
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
ADDON = ROOT / "integrations" / "blender"
MESHES = ("Floor", "Wall", "Box", "Bare", "Panel")


# --- the zip --------------------------------------------------------------------------------

def _build(out: Path) -> Path:
    # -S -I: no site-packages, so the script cannot import lightbake (it must not need it)
    r = subprocess.run([sys.executable, "-S", "-I", str(ADDON / "build_zip.py"), "-o", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return Path(r.stdout.strip())


def test_build_zip_makes_one_installable_reproducible_zip(tmp_path):
    first, second = _build(tmp_path / "a"), _build(tmp_path / "b")
    assert first.read_bytes() == second.read_bytes()  # sorted entries, fixed dates
    names = zipfile.ZipFile(first).namelist()
    package = sorted(p.relative_to(ADDON).as_posix() for p in (ADDON / "lightbake_blender").glob("*")
                     if p.suffix in (".py", ".toml"))
    assert sorted(names) == package  # every source, one top folder, no __pycache__
    z = zipfile.ZipFile(first)
    init = ast.parse(z.read("lightbake_blender/__init__.py"))
    bl_info = next(ast.literal_eval(n.value) for n in init.body if isinstance(n, ast.Assign)
                   and getattr(n.targets[0], "id", None) == "bl_info")
    manifest = tomllib.loads(z.read("lightbake_blender/blender_manifest.toml").decode())
    assert bl_info["blender"] == (3, 4, 0) and bl_info["category"] == "Render"
    assert manifest["schema_version"] == "1.0.0" and manifest["type"] == "add-on"
    assert manifest["id"] == "lightbake_blender" and manifest["blender_version_min"] == "4.2.0"
    assert manifest["version"] == ".".join(map(str, bl_info["version"]))  # one version, said twice
    assert first.name == f"lightbake_blender-{manifest['version']}.zip"


# --- the matcher, outside Blender ---------------------------------------------------------------

def _match_module():
    spec = importlib.util.spec_from_file_location("lightbake_blender_match", ADDON / "lightbake_blender" / "match.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_matching_by_triangles_finds_the_chart_each_corner_is_in():
    """Two triangles of a flat quad share the corners 1 and 2, one vertex each in the export (same
    position, normal, UV0); lightbake put the triangles in two charts and split those vertices.
    Matching corners by vertex alone cannot tell the copies apart; by triangle it must."""
    m = _match_module()
    quad = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]], np.float32)
    up = np.tile(np.float32([0, 1, 0]), (6, 1))
    loop_pos = quad[[0, 1, 2, 1, 3, 2]]  # Blender's loops: two triangles, six corners
    loop_uv0 = loop_pos[:, [0, 2]].copy()
    # the output: chart A (triangle 0 1 2) at u < 0.5, chart B (1 3 2) at u > 0.5; B's copies first
    out_pos = np.concatenate([quad[[1, 2]], quad[[0, 1, 2, 3]]])
    out_uv1 = np.float32([[0.9, 0.1], [0.6, 0.4], [0.1, 0.1], [0.4, 0.1], [0.1, 0.4], [0.9, 0.4]])
    out_tris = np.array([[2, 3, 4], [0, 5, 1]])
    out_nor, out_uv0 = np.tile(np.float32([0, 1, 0]), (6, 1)), out_pos[:, [0, 2]].copy()
    idx = m.match_corners(loop_pos, up, loop_uv0, np.array([[0, 1, 2], [3, 4, 5]]), out_pos, out_nor, out_uv0, out_tris)
    assert idx.tolist() == [2, 3, 4, 0, 5, 1]
    assert (out_uv1[idx[:3], 0] < 0.5).all() and (out_uv1[idx[3:], 0] > 0.5).all()
    by_vertex = m.match_loops(loop_pos, up, loop_uv0, out_pos, out_nor, out_uv0)
    assert (out_uv1[by_vertex[:3], 0] > 0.5).any()  # the vertex-only match takes chart B's copy for A
    # a loop whose normal differs from every candidate's by more than the tolerance is not matched
    turned = up.copy()
    turned[0] = [0, -1, 0]
    assert m.match_corners(loop_pos, turned, loop_uv0, np.array([[0, 1, 2]]), out_pos, out_nor, out_uv0,
                           out_tris)[0] == -1
    # Blender (Z up) to glTF (+Y up), with no negative zero (the positions are hashed as bytes)
    g = m.gltf_from_blender(np.float32([[1, 0, 2]]))
    assert g.tolist() == [[1, 2, 0]] and not np.signbit(g).any()


# --- the command and its flags, outside Blender -------------------------------------------------

def _command_module():
    spec = importlib.util.spec_from_file_location("lightbake_blender_command", ADDON / "lightbake_blender" / "command.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_command_check_names_what_is_missing_or_too_old(tmp_path):
    c = _command_module()
    found, message = c.check(str(tmp_path / "nowhere" / "lightbake"))
    assert found is None and "is not a file" in message and "pip install" in message
    old = tmp_path / "old-lightbake"  # a lightbake from before --progress json
    old.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'lightbake 0.0.9'; else echo 'usage: bake [--json]'; fi\n")
    old.chmod(0o755)
    found, message = c.check(str(old))
    assert found is None and "lightbake 0.0.9" in message and "too old" in message and "pip install" in message
    other = tmp_path / "other"  # some other program of that name
    other.write_text("#!/bin/sh\necho 'something 1.0'\n")
    other.chmod(0o755)
    assert c.check(str(other))[0] is None and "is not lightbake" in c.check(str(other))[1]
    real = shutil.which("lightbake", path=str(Path(sys.executable).parent))
    if real:
        found, message = c.check(real)
        assert found == real and message.startswith("lightbake ")


def test_the_panel_settings_become_the_flags_lightbake_parses():
    """The scene panel's settings, through the add-on's bake_arguments, parsed by lightbake's own
    command-line parser: the bake gets what the panel says."""
    from lightbake.cli.main import _settings, build_parser
    c = _command_module()
    panel = {"size_mode": "RESOLUTION", "resolution": 128, "texel_size": 0.05, "join_creases": True, "quality": "high",
             "directional": True, "ao": True, "ao_distance": 0.25, "probes": "SPACING", "probe_spacing": 1.5, "seed": 7,
             "extra_arguments": "--lightmap-format rgbm"}
    a = build_parser().parse_args(["bake", "x.glb"] + c.bake_arguments(panel))
    s = _settings(a)
    assert (s.resolution, s.quality, s.directional, s.ao, s.probes, s.seed) == (128, "high", True, 0.25, 1.5, 7)
    assert s.lightmap_format == "rgbm" and s.join_creases and s.packing == "footprints"
    panel.update(size_mode="TEXEL_SIZE", join_creases=False, directional=False, ao=False, probes="AUTO",
                 extra_arguments="", packing="XATLAS")
    s = _settings(build_parser().parse_args(["bake", "x.glb"] + c.bake_arguments(panel)))
    assert (s.texel_size, s.join_creases, s.directional, s.ao, s.probes) == (0.05, False, False, None, "auto")
    assert s.packing == "xatlas"


# --- Blender, end to end --------------------------------------------------------------------------

def _blender_environment() -> dict:
    """This environment without what would point Blender's embedded Python at another Python: the
    PYTHON* variables, pyenv, and any venv's bin folder on PATH (Python looks for its home along
    PATH, so with a venv first Blender would load the venv's numpy, not the one it was built with).
    The add-on is given the lightbake command by its full path, so it needs no PATH entry."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if p and ".pyenv" not in p and not (Path(p).parent / "pyvenv.cfg").is_file())
    return env

@pytest.fixture(scope="module")
def blender_run(tmp_path_factory):
    blender = shutil.which("blender")
    if blender is None:
        if os.environ.get("CI"):
            pytest.fail("blender is not installed (Debian: blender python3-numpy)")
        pytest.skip("blender not installed")
    lightbake = shutil.which("lightbake", path=str(Path(sys.executable).parent)) or shutil.which("lightbake")
    assert lightbake, "the lightbake command is not installed beside this Python"
    work = tmp_path_factory.mktemp("blender_addon")
    zip_path = _build(work / "dist")
    env = _blender_environment()
    env["BLENDER_USER_CONFIG"], env["BLENDER_USER_SCRIPTS"] = str(work / "config"), str(work / "scripts")
    result = work / "result.json"
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(ROOT / "tests" / "blender" / "addon_check.py"),
                        "--", str(zip_path), lightbake, str(work), str(result)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert result.is_file(), r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(result.read_text())
    assert out["ok"], out.get("error")
    return work, out, lightbake


def _accessor(doc, blob, index):
    acc = doc.accessors[index]
    view = doc.bufferViews[acc.bufferView]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[acc.type]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc.componentType]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    stride = view.byteStride or np.dtype(dtype).itemsize * width
    rows = [np.frombuffer(blob, dtype, width, start + i * stride) for i in range(acc.count)]
    return np.array(rows).reshape(acc.count, width)


def _front_triangles(path: Path, node_name: str):
    """Corner attributes of the front-side triangles the output GLB gives node `node_name`:
    (t, 3, 3) positions, (t, 3, 3) normals, (t, 3, 2) TEXCOORD_0, (t, 3, 2) TEXCOORD_1, (t,) atlas."""
    doc = gl.GLTF2().load(str(path))
    blob = doc.binary_blob()
    node = next(n for n in doc.nodes if n.name == node_name)
    parts = []
    for prim in doc.meshes[node.mesh].primitives:
        if ((prim.extras or {}).get("lightbake") or {}).get("side") == "back":
            continue
        a = prim.attributes
        tri = _accessor(doc, blob, prim.indices).reshape(-1, 3).astype(np.int64)
        atlas = np.full(len(tri), ((prim.extras or {}).get("lightbake") or {}).get("atlas", 0))
        parts.append([_accessor(doc, blob, i)[tri] for i in (a.POSITION, a.NORMAL, a.TEXCOORD_0, a.TEXCOORD_1)] + [atlas])
    return [np.concatenate(x) for x in zip(*parts)]


def _check_lightmap_uvs(loops_path: str, glb: Path, name: str) -> list:
    """Every Blender triangle of `name` has an output triangle whose corners have its positions,
    normals and UV0 (the dump holds UV0 in glTF's convention; within 1e-4: float32 rounding of unit
    normals is ~1e-7) and whose TEXCOORD_1 is
    the Lightmap UV Blender shows (v flipped; within 1e-6, float32's spacing near 1 being 1.2e-7:
    1 - (1 - v) in float32 is off by at most one step). Returns, per Blender triangle, (its
    material's name, its face's lightbake_atlas attribute (nan: none), the atlas of the output
    triangle it matched)."""
    from scipy.spatial import cKDTree
    d = np.load(loops_path)
    tris = d["triangles"]
    pos, nor, uv0, lm = (d["positions"][tris], d["normals"][tris], d["uv0"][tris], d["lightmap"][tris])
    opos, onor, ouv0, ouv1, oatlas = _front_triangles(glb, name)

    def canonical(p):  # corners sorted by position, so the same triangle gives the same 9 numbers
        return np.argsort(p[:, :, 0] * 1e6 + p[:, :, 1] * 1e3 + p[:, :, 2], axis=1, kind="stable")
    oc, bc = canonical(opos), canonical(pos)
    take = lambda a, c: np.take_along_axis(a, c[:, :, None], axis=1)  # noqa: E731
    tree = cKDTree(take(opos, oc).reshape(len(opos), -1))
    seen = []
    for t in range(len(tris)):
        key = take(pos[t:t + 1], bc[t:t + 1]).reshape(-1)
        found = False
        for j in tree.query_ball_point(key, 1e-5):
            o = oc[j]
            b = bc[t]
            if np.abs(onor[j][o] - nor[t][b]).max() > 1e-4 or np.abs(ouv0[j][o] - uv0[t][b]).max() > 1e-4:
                continue
            blender_uv = lm[t][b].copy()
            blender_uv[:, 1] = 1 - blender_uv[:, 1]
            diff = float(np.abs(ouv1[j][o] - blender_uv).max())
            if diff <= 1e-6:
                found = True
                seen.append((str(d["material"][t]), float(d["face_atlas"][t]), int(oatlas[j])))
                break
        assert found, f"{name}: Blender triangle {t} has no output triangle with its corners and lightmap UVs"
    return seen


@pytest.mark.slow
def test_the_addon_installs_from_the_zip_and_bakes_in_the_background(blender_run):
    work, out, _ = blender_run
    assert out["addon_file"].startswith(str(work / "scripts"))  # the zip's copy, in the fresh user config
    assert out["bake1"] == ["FINISHED"] and out["bake2"] == ["FINISHED"]
    assert "baked 5 objects, 1 lightmaps" in out["bake1_message"]
    assert out["command1"]["argv"][:8] == ["lightbake", "bake", "scene.glb", "-o", "out/Scene.glb", "--progress", "json",
                                          "--json"]
    assert out["folder_after_bake1"] == [".lightbake"]  # the bake alone writes only its own folder
    # jobs.listeners: every progress event of bake 1, from lightbake's first stage to its last, with
    # the status line's text; a listener that raised was called for each event all the same, and
    # each of its errors was printed with its traceback, the bake going on to its end
    heard = out["listeners"]["heard"]
    assert heard[0][0] == "load" and heard[0][1].startswith("Lightbake: load (") and heard[-1][0] == "export", heard
    assert out["listeners"]["failing"] == [stage for stage, _ in heard]
    console = out["listeners"]["console"]
    assert console.count("Lightbake: the progress listener 'main.<locals>.fails' failed:") == len(heard), console
    assert console.count("ValueError: a script's mistake") == console.count("Traceback") == len(heard), console


@pytest.mark.slow
@pytest.mark.parametrize("which", ["1", "2"])
def test_every_mesh_has_a_lightmap_uv_equal_to_the_output_texcoord_1(blender_run, which):
    work, out, _ = blender_run
    glb = work / f"output{which}.glb"
    meshes = out[f"result{which}"]["meshes"]
    assert set(meshes) == set(MESHES)
    for name in MESHES:
        assert meshes[name]["uv_layers"] == ["UVMap", "Lightmap"]  # Lightmap second: the exporter's TEXCOORD_1
        _check_lightmap_uvs(meshes[name]["loops"], glb, name)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["2", "3"])  # one atlas; several (each image Blender shows)
def test_the_images_equal_the_command_lines_exr_for_the_same_export(blender_run, tmp_path, which):
    import OpenImageIO as oiio
    work, out, lightbake = blender_run
    argv = out[f"command{which}"]["argv"]
    cli_out = tmp_path / "cli" / "Scene.glb"
    r = subprocess.run([lightbake, "bake", str(work / f"export{which}.glb"), "-o", str(cli_out)] + argv[5:],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    images = out[f"result{which}"]["images"]
    if which == "2":
        assert list(images) == ["Lightbake lightmap 0"]
    else:
        assert len(images) >= 3
    for name, image in images.items():
        assert image["packed"] and image["is_float"]
        cli = oiio.ImageBuf(str(tmp_path / "cli" / f"Scene_lightmap{name.split()[-1]}.exr")).get_pixels(oiio.FLOAT)[:, :, :3]
        shown = np.load(image["path"])[:, :, :3]
        assert shown.shape == cli.shape, name
        # 1% of the brightest texel (issue 27's bound); the same export, settings and seed should
        # give the same bytes, so the difference is in fact 0 unless Blender's EXR reader rounds
        assert np.abs(shown - cli).max() <= 0.01 * cli.max(), name
        assert cli.max() > 0.05, name  # a lit atlas, not an empty map equal to another


@pytest.mark.slow
def test_the_materials_read_the_image_on_the_lightmap_uv_map(blender_run):
    _, out, _ = blender_run
    colours = {"Grey": (0.7, 0.7, 0.7), "Red": (0.8, 0.2, 0.1), "Glow": (0.8, 0.8, 0.8)}
    for which in ("1", "2"):
        materials = out[f"result{which}"]["materials"]
        for name, colour in colours.items():
            m = materials[name]
            assert m["surface_from"] == ["ShaderNodeGroup", "Lightbake Lightmap"], (name, m)
            assert m["lightmap_from"] == "ShaderNodeTexImage" and m["image"] == "Lightbake lightmap 0"
            assert m["uv_node"] == ["ShaderNodeUVMap", "Lightmap"]
            assert np.allclose(m["base_colour"][:3], colour, atol=1e-6)
        assert materials["Glow"]["emission_strength"] == pytest.approx(4.0)


@pytest.mark.slow
def test_cancelling_mid_bake_leaves_the_scene_and_the_folder_as_they_were(blender_run):
    _, out, _ = blender_run
    c = out["cancel"]
    assert c["result"] == ["CANCELLED"] and "cancelled" in c["message"]
    assert "unwrap" in c["stages_seen"] and c["stages_seen"][-1] not in ("lightmap", "seams", "export")  # mid-bake
    assert c["scene_same"] and c["folder_same"]
    assert c["folder_before"] and not any(".lightbake-bake-" in k for k in c["folder_after"])


@pytest.mark.slow
def test_a_refused_bake_and_a_first_cancelled_one_leave_nothing(blender_run):
    _, out, _ = blender_run
    refused = out["refused"]  # lightbake's exit 2 and its one line reach the artist; no folder is made
    assert refused["result"] == ["CANCELLED"] and refused["scene_same"] and refused["folder"] is None
    assert refused["message"].startswith("Lightbake failed: lightbake:") and "no_such_sky.exr" in refused["message"]
    assert refused["message"] in refused["raised"]  # a script calling the operator gets it as a RuntimeError
    first = out["first_cancel"]  # the output folder did not exist before the bake: it does not after
    assert first["result"] == ["CANCELLED"] and first["stages_seen"] and first["folder"] is None
    assert first["scene_same"]


@pytest.mark.slow
def test_panel_properties_reach_the_exported_extras_where_lightbake_reads_them(blender_run):
    from lightbake.io.gltf_settings import read_lighting_settings
    work, out, _ = blender_run
    path = work / "export2.glb"  # what Blender's exporter wrote for the second bake
    doc = gl.GLTF2().load(str(path))
    settings, warnings = read_lighting_settings(doc, path)
    names = [n.name for n in doc.nodes]
    nodes = settings.nodes
    assert nodes.scale[names.index("Floor")] == 2.0 and nodes.given[names.index("Floor")]
    assert not nodes.cast_shadows[names.index("Bare")] and nodes.lightmap[names.index("Bare")]
    assert nodes.static[names.index("Box")] and nodes.given[names.index("Box")]
    assert nodes.scale[names.index("Box")] == 1.5  # the panel's value, which the flat key was made equal to
    assert not nodes.given[names.index("Wall")] and nodes.cast_shadows[names.index("Wall")]
    lights = settings.lights
    assert lights.mode_names() == ["indirect"] and lights.mode_from == ["light"]  # the light's data block
    assert settings.light_layer_names() == ["night"] and list(lights.range) == [12.5]
    glow = next(i for i, m in enumerate(doc.materials) if m.name == "Glow")
    assert settings.layers[settings.material_layer[glow]] == "night"
    assert warnings == []
    # stored as Blender stores them: a nested dict, the boolean as 0 or 1
    assert out["custom_properties"]["Bare"] == {"cast_shadows": 0}
    assert out["custom_properties"]["Lamp"] == {"mode": "indirect", "layer": "night", "range": 12.5}
    assert out["panel_reads"] == [2.0, False, "INDIRECT", "night", "night", 12.5]
    # flat lightbake_KEY properties set by hand: read by the panels, then kept equal to what they wrote
    assert out["flat_reads"] == [0.5, "BAKED"]
    assert out["flat_after"] == {"Box": [1.5, {"static": 1, "scale": 1.5}],
                                 "Lamp": ["indirect", {"mode": "indirect", "layer": "night", "range": 12.5}]}
    box = doc.nodes[names.index("Box")].extras
    assert box["lightbake_scale"] == 1.5 and box["lightbake"]["scale"] == 1.5  # both forms reached the export
    lamp = doc.extensions["KHR_lights_punctual"]["lights"][0]["extras"]
    assert lamp["lightbake_mode"] == "indirect" and lamp["lightbake"]["mode"] == "indirect"


@pytest.mark.slow
def test_remove_bake_restores_the_materials_and_a_second_bake_keeps_the_layout(blender_run):
    work, out, _ = blender_run
    rm = out["remove"]
    assert rm["result"] == ["FINISHED"] and rm["materials_restored"]
    assert rm["images"] == [] and rm["node_groups"] == []
    assert all(rm["uv_layers"][m] == ["UVMap", "Lightmap"] for m in MESHES)
    # the second bake reused the Lightmap UVs the export carried as TEXCOORD_1
    for name in MESHES:
        a = np.load(out["result1"]["meshes"][name]["loops"])["lightmap"]
        b = np.load(out["result2"]["meshes"][name]["loops"])["lightmap"]
        assert np.abs(a - b).max() <= 1e-6, name
    assert out["export"]["result"] == ["FINISHED"]
    assert out["export"]["files"] == ["Scene.glb", "Scene.report.json", "Scene_lightmap0.exr"]
    assert (work / "out" / "Scene.glb").read_bytes() == (work / "output1.glb").read_bytes()  # bake 1's, as written


@pytest.mark.slow
def test_a_bake_in_several_atlases_shows_each_face_its_own_atlas(blender_run):
    """Texel size 5 cm, atlases at most 64 texels a side: lightbake puts the meshes' charts in several
    atlases, one material's faces in more than one. Following the node links from each material's
    lightmap input, each Blender triangle must read exactly one image, the one of the atlas its
    output triangle is in, on the Lightmap UV map; the artist's materials and slots stay as they
    were, and Remove Bake takes the attribute, the images and the nodes away."""
    work, out, _ = blender_run
    assert out["bake3"] == ["FINISHED"], out["bake3_message"]
    images = out["result3"]["images"]
    assert len(images) >= 3
    materials = out["result3"]["materials"]
    assert sorted(materials) == ["Glow", "Grey", "Red"]  # no copies
    spans = {}
    for name in MESHES:
        for material, face_atlas, atlas in _check_lightmap_uvs(out["result3"]["meshes"][name]["loops"],
                                                                work / "output3.glb", name):
            reads = materials[material]["reads"]
            # a face reads an image when it is ungated, or when Blender's COMPARE |v - K| <= eps holds
            shown = [(image, uv) for gate, image, uv in reads
                     if gate is None or (not np.isnan(face_atlas) and abs(face_atlas - gate[0]) <= gate[1])]
            assert shown == [(f"Lightbake lightmap {atlas}", "Lightmap")], (name, material, face_atlas, atlas, reads)
            spans.setdefault(material, set()).add(atlas)
    assert max(len(a) for a in spans.values()) >= 2  # some material did span atlases: the per-face choice was needed
    assert out["atlas_attribute"] and all(v == ["FACE", "FLOAT"] for v in out["atlas_attribute"].values())
    # a bake made while faces carried the attribute: the export had only the artist's materials,
    # and not the attribute (the exporter would name it _LIGHTBAKE_ATLAS)
    export4 = gl.GLTF2().load(str(work / "export4.glb"))
    assert sorted(m.name for m in export4.materials) == ["Glow", "Grey", "Red"]
    assert b"_LIGHTBAKE_ATLAS" not in (work / "export4.glb").read_bytes()
    assert out["bake4"] == ["FINISHED"]
    rm = out["remove3"]
    assert rm["result"] == ["FINISHED"] and rm["materials_restored"] and rm["material_names"] == ["Glow", "Grey", "Red"]
    assert rm["slots"] == {"Floor": ["Grey"], "Wall": ["Grey"], "Box": ["Red"], "Bare": ["Grey"], "Panel": ["Glow"]}
    assert rm["attributes"] == [] and rm["images"] == []


@pytest.mark.slow
def test_the_bake_button_runs_modal_shows_progress_and_esc_cancels(tmp_path):
    """Blender with a window (Xvfb): the Bake button's operator (INVOKE_DEFAULT) returns at once,
    running modal; Blender's event loop keeps turning while lightbake runs (an app timer fires);
    the status line shows lightbake's progress; a simulated Esc stops a bake half-way, and the
    scene and the folder are as they were. ui_check.py records every progress update through the
    add-on's listeners (not by sampling the status on a timer, which under load saw one update of
    a whole bake, or none), and pauses lightbake mid-bake until the Esc has been handled, so no
    assertion here depends on how fast Blender's event loop turns."""
    blender, xvfb = shutil.which("blender"), shutil.which("xvfb-run")
    if blender is None or xvfb is None:
        if os.environ.get("CI"):
            pytest.fail("blender or xvfb-run is not installed (Debian: blender python3-numpy xvfb xauth)")
        pytest.skip("blender or xvfb-run not installed")
    lightbake = shutil.which("lightbake", path=str(Path(sys.executable).parent)) or shutil.which("lightbake")
    zip_path = _build(tmp_path / "dist")
    env = _blender_environment()
    env["BLENDER_USER_CONFIG"], env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "config"), str(tmp_path / "scripts")
    env["TMPDIR"] = str(tmp_path)  # Blender's quit.blend goes there
    result = tmp_path / "result.json"
    r = subprocess.run([xvfb, "-a", "-s", "-screen 0 1280x800x24", blender, "--factory-startup", "--enable-event-simulate",
                        "--python", str(ROOT / "tests" / "blender" / "ui_check.py"), "--", str(zip_path), lightbake,
                        str(tmp_path), str(result)], capture_output=True, text=True, timeout=600, env=env)
    assert result.is_file(), r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(result.read_text())
    assert out["ok"], out["error"]
    assert out["invoke"] == ["RUNNING_MODAL"]  # returned to Blender while lightbake runs
    # the event loop turned during the bake (an app timer fired while lightbake's process was alive,
    # and the Esc went through it to the modal operator): the UI is not frozen
    assert out["ticks_during_bake"] >= 1 and not out.get("resumed_by_watchdog")
    # progress from the JSON stream: every update of the first bake, from lightbake's first stage to
    # its last, each giving the status line the stage and the fraction lightbake said
    updates = out["updates"]["bake"]
    assert updates and updates[0][0] == "load" and updates[-1][0] == "export", updates
    for stage, done, total, status, _ in updates:
        assert status.startswith(f"Lightbake: {stage.replace('_', ' ')}") and status.endswith(" s)"), (stage, status)
        if done is not None and total:
            assert f" {100 * done / total:.0f}%" in status, (done, total, status)
    assert any("%" in u[3] for u in updates), updates
    assert "baked 5 objects" in out["message1"] and out["images_after_bake"] == ["Lightbake lightmap 0"]
    # Esc reached a running bake half-way: after its unwrap, and lightbake stopped there on the
    # add-on's SIGINT (exit 130, its own message) without reaching its maps
    assert out.get("esc_at") in ("texels", "surface", "patches", "form_factors", "solve", "gather"), out.get("cancel_missed")
    stages = [u[0] for u in out["updates"]["cancel"]]
    assert "unwrap" in stages and not {"lightmap", "seams", "export"} & set(stages), stages
    assert out["cancel_exit"] == 130 and "lightbake: interrupted; nothing was written" in out["cancel_said"], (
        out["cancel_exit"], out["cancel_said"])
    assert "cancelled" in out["cancel_message"]
    assert out["cancel_scene_same"] and out["cancel_folder_same"]
    # the scene, object, light and material panels were drawn without a Python error
    assert out["panels_drawn"] == ["RENDER", "OBJECT", "DATA", "MATERIAL"]
    said = r.stdout + r.stderr  # Blender prints a draw's exception, or a widget naming no property, on either
    assert "Traceback" not in said and "property not found" not in said, said[-3000:]


@pytest.mark.slow
def test_eevee_shows_a_bake_in_several_atlases_on_every_face(tmp_path):
    """The per-face atlas choice as Eevee renders it (the node links alone cannot show that Eevee
    reads the face attribute): the scene baked in one atlas and in several, rendered from its camera.
    A face whose attribute Eevee did not read, or whose gate matched no atlas, would render black
    (its lightmap term 0) where the one-atlas picture is lit; a face reading another atlas's image
    would show that atlas's texels, which the mean would not hide for long. The two bakes estimate
    the same light at different texel sizes (the lamp baked in full): their pictures' means agree
    to 1.4% here (the several-atlas one at 5 cm texels is noisier near the panel), so 5% leaves
    room for the noise."""
    import OpenImageIO as oiio
    blender, xvfb = shutil.which("blender"), shutil.which("xvfb-run")
    if blender is None or xvfb is None:
        if os.environ.get("CI"):
            pytest.fail("blender or xvfb-run is not installed (Debian: blender python3-numpy xvfb xauth)")
        pytest.skip("blender or xvfb-run not installed")
    lightbake = shutil.which("lightbake", path=str(Path(sys.executable).parent)) or shutil.which("lightbake")
    zip_path = _build(tmp_path / "dist")
    env = _blender_environment()
    env["BLENDER_USER_CONFIG"], env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "config"), str(tmp_path / "scripts")
    result = tmp_path / "result.json"
    r = subprocess.run([xvfb, "-a", "-s", "-screen 0 1280x800x24", blender, "-b", "--factory-startup", "--python",
                        str(ROOT / "tests" / "blender" / "eevee_check.py"), "--", str(zip_path), lightbake, str(tmp_path),
                        str(result)], capture_output=True, text=True, timeout=600, env=env)
    assert result.is_file(), r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(result.read_text())
    assert out["ok"], out["error"]
    assert "1 lightmaps" in out["messages"]["one"]
    assert out["bake_several"] == ["FINISHED"] and " 1 lightmaps" not in out["messages"]["several"]

    def linear(path):  # the PNG's sRGB back to linear, averaged over the channels
        x = oiio.ImageBuf(path).get_pixels(oiio.FLOAT)[:, :, :3]
        return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).mean(axis=2)
    one, several = linear(out["renders"]["one"]), linear(out["renders"]["several"])
    lit = one > 0.02
    assert lit.sum() > 0.3 * lit.size  # the surfaces fill the picture
    assert int((several[lit] < 0.005).sum()) == 0  # no lit surface renders black
    assert several.mean() == pytest.approx(one.mean(), rel=0.05)

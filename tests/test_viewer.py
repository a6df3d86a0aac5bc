"""The viewer: real pixels of the baked Cornell box, headless through EGL, and the window under Xvfb."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import viewer_refs
from PIL import Image

from lightbake.cli.main import main
from lightbake.viewer import scene as vscene
from lightbake.viewer.render import camera_for, perspective, screenshot

SIZE = viewer_refs.SIZE


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    return viewer_refs.bake_cornell(tmp_path_factory.mktemp("view"))


@pytest.fixture(scope="module")
def lit(baked):
    return screenshot(baked, None, SIZE)


def _pixel(glb, world_points, size=SIZE):
    """Pixel (x, y from the top) of world points through the file's first camera."""
    view = vscene.read(glb)
    m, yfov, zn, zf = camera_for(view, None, size[0] / size[1])
    clip = perspective(yfov, size[0] / size[1], zn, zf) @ np.linalg.inv(m)
    p = np.c_[np.asarray(world_points, float), np.ones(len(world_points))] @ clip.T
    ndc = p[:, :2] / p[:, 3:]
    return np.stack([(ndc[:, 0] + 1) / 2 * size[0], (1 - ndc[:, 1]) / 2 * size[1]], 1).astype(int)


def _patch(img, xy, r=3):
    """Mean linear RGB of a (2r+1)^2 block of an 8-bit sRGB image."""
    x, y = xy
    c = img[y - r:y + r + 1, x - r:x + r + 1].reshape(-1, 3).astype(float) / 255
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).mean(0)


@pytest.mark.parametrize("mode", viewer_refs.MODES)
def test_screenshot_matches_reference(baked, tmp_path, mode):
    img = screenshot(baked, None, SIZE, None, 0.0, mode)
    ref = np.asarray(Image.open(viewer_refs.REFERENCE / f"cornell_{mode}.png").convert("RGB"))
    d = viewer_refs.distance(img, ref)
    if d > viewer_refs.THRESHOLD:
        out = Path(os.environ.get("LIGHTBAKE_TEST_OUTPUT", tmp_path))
        out.mkdir(parents=True, exist_ok=True)
        diff = np.clip(np.abs(img.astype(int) - ref.astype(int)) * 4, 0, 255).astype(np.uint8)
        Image.fromarray(img).save(out / f"cornell_{mode}_actual.png")
        Image.fromarray(diff).save(out / f"cornell_{mode}_diff.png")
        pytest.fail(f"{mode}: block RMSE {d:.2f} levels > {viewer_refs.THRESHOLD}; actual and 4x diff in {out}")


def test_walls_are_red_left_and_green_right(baked, lit):
    left, right = _pixel(baked, [[-0.278, 0.3, -0.05], [0.278, 0.3, -0.05]])
    r = _patch(lit, left)
    g = _patch(lit, right)
    # Under the (17, 12, 4) light, direct light alone gives the red wall R/G = 0.63*17 / (0.065*12)
    # = 13.7 and the green wall G/R = 0.45*12 / (0.14*17) = 2.3 (bounces off white lower both).
    assert r[0] > 4 * r[1] and r[0] > 4 * r[2]
    assert g[1] > 1.5 * g[0] and g[1] > 1.5 * g[2]


def test_floor_is_tinted_beside_each_wall(baked, lit):
    near_red, near_green = _pixel(baked, [[-0.24, 0.0, 0.2], [0.24, 0.0, 0.2]])
    a, b = _patch(lit, near_red), _patch(lit, near_green)
    assert a[0] / a[1] > 1.1 * (b[0] / b[1])
    assert b[1] / b[0] > 1.1 * (a[1] / a[0])


def test_floor_beside_short_block_is_darker_on_its_shadowed_side(baked, lit):
    # The light hangs over the room's centre: the block's far side from it (+x) is in its shadow.
    shadowed, open_side = _pixel(baked, [[0.23, 0.0, 0.075], [-0.04, 0.0, 0.075]])
    assert _patch(lit, shadowed, 2).mean() < 0.6 * _patch(lit, open_side, 2).mean()


def test_no_black_or_nan_where_there_is_lit_geometry(baked, lit):
    albedo = screenshot(baked, None, SIZE, None, 0.0, "albedo")
    geometry = albedo.max(2) > 0
    assert geometry.mean() > 0.3 and np.isfinite(lit).all()
    # Every pixel that shows geometry shows some light.
    assert (lit[geometry].max(1) > 0).all()


def test_debug_modes_show_charts_and_density(baked):
    charts = screenshot(baked, None, SIZE, None, 0.0, "charts")
    colours = np.unique(charts.reshape(-1, 3) // 8, axis=0)
    assert len(colours) >= 10
    density = screenshot(baked, None, SIZE, None, 0.0, "uv-density").reshape(-1, 3).astype(int)
    seen = density[density.max(1) > 0]
    # xatlas packs every chart at one density: the whole scene shows the median's colour (green).
    assert (np.abs(seen - np.median(seen, 0)).max(1) < 40).mean() > 0.95


def test_exposure_doubles_light_per_stop(baked):
    a = screenshot(baked, None, SIZE, None, -2.0, "lightmap").astype(float)
    b = screenshot(baked, None, SIZE, None, -1.0, "lightmap").astype(float)
    lin = lambda c: np.where(c <= 10.31, c / 255 / 12.92, ((c / 255 + 0.055) / 1.055) ** 2.4)  # noqa: E731
    m = (b > 30) & (b < 220)
    ratio = np.median(lin(b[m]) / np.maximum(lin(a[m]), 1e-9))
    assert ratio == pytest.approx(2.0, rel=0.05)


def test_auto_camera_frames_the_scene(baked):
    img = screenshot(baked, None, SIZE, "auto")
    geometry = img.max(2) > 0
    ys, xs = np.nonzero(geometry)
    # Framed: geometry reaches near the middle of each border region but is not cut off badly.
    assert geometry.mean() > 0.1 and xs.min() > 0 and xs.max() < SIZE[0] - 1


def test_cli_screenshot_and_bad_file(baked, tmp_path, capsys):
    out = tmp_path / "s.png"
    assert main(["view", str(baked), "--screenshot", str(out), "--size", "160x90", "--mode", "lightmap"]) == 0
    assert Image.open(out).size == (160, 90)
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\x10\x00\x00\x00nope")
    assert main(["view", str(bad), "--screenshot", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "bad.glb" in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()
    assert main(["view", str(baked), "--camera", "Nope", "--screenshot", str(tmp_path / "y.png")]) == 2


def test_window_under_xvfb_shows_what_the_headless_renderer_shows(baked, tmp_path):
    if shutil.which("xvfb-run") is None:
        if os.environ.get("CI"):
            pytest.fail("xvfb-run is not installed (Debian: xvfb)")
        pytest.skip("xvfb-run not installed")
    out = tmp_path / "window.png"
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable, "-m", "lightbake", "view", str(baked),
           "--frames", "3", "--screenshot", str(out), "--size", f"{SIZE[0]}x{SIZE[1]}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    win = np.asarray(Image.open(out).convert("RGB"))
    assert win.shape == (SIZE[1], SIZE[0], 3)
    assert viewer_refs.distance(win, screenshot(baked, None, SIZE)) < 1.0


@pytest.mark.parametrize("name, source", [("cornell_draco.glb", "cornell.glb"), ("materials_draco.glb", "materials.glb"),
                                          ("materials_quantized_draco.glb", "materials.glb"),
                                          ("materials_optimized.glb", "materials.glb")])
def test_a_draco_compressed_source_renders_like_its_uncompressed_source(name, source):
    """fixtures/gltf_transform: Blender's files compressed by gltf-transform (tests/test_draco.py). The
    viewer decodes them itself (it imports nothing from baker); before, it drew their accessors,
    which have no buffer view, as zeros: a black image. materials_optimized.glb's textures are
    lossy WebP (EXT_texture_webp), which the viewer showed as untextured before."""
    from lightbake import fixtures
    compressed = screenshot(fixtures.HERE / "gltf_transform" / name, None, SIZE, None, 0.0, "lit")
    plain = screenshot(fixtures.HERE / "blender" / source, None, SIZE, None, 0.0, "lit")
    assert plain.mean() > 20
    assert viewer_refs.distance(compressed, plain) <= viewer_refs.THRESHOLD


@pytest.mark.parametrize("path, source", [("gltfpack/cornell.glb", "cornell.glb"), ("gltfpack/materials.glb", "materials.glb"),
                                          ("gltfpack/materials_float.glb", "materials.glb"),
                                          ("gltf_transform/materials_meshopt.glb", "materials.glb")])
def test_a_meshopt_compressed_source_renders_like_its_uncompressed_source(path, source):
    """Blender's files compressed by gltfpack and gltf-transform (tests/test_meshopt.py), decoded by
    the viewer itself. gltfpack's texture coordinates are quantised and put back by a
    KHR_texture_transform, which the viewer did not apply before: the floor's textures were drawn
    16 times too small."""
    from lightbake import fixtures
    compressed = screenshot(fixtures.HERE / path, None, SIZE, None, 0.0, "lit")
    plain = screenshot(fixtures.HERE / "blender" / source, None, SIZE, None, 0.0, "lit")
    assert plain.mean() > 20
    assert viewer_refs.distance(compressed, plain) <= viewer_refs.THRESHOLD


def test_a_required_extension_the_viewer_does_not_read_is_a_clear_error(tmp_path, capsys):
    import pygltflib as gl

    from lightbake import fixtures
    doc = gl.GLTF2().load(str(fixtures.HERE / "blender" / "cornell.glb"))
    doc.extensionsUsed = list(doc.extensionsUsed or []) + ["KHR_texture_basisu"]
    doc.extensionsRequired = list(doc.extensionsRequired or []) + ["KHR_texture_basisu"]
    doc.save_binary(str(tmp_path / "k.glb"))
    assert main(["view", str(tmp_path / "k.glb"), "--screenshot", str(tmp_path / "k.png")]) == 2
    err = capsys.readouterr().err
    assert "k.glb" in err and "KHR_texture_basisu" in err and "Traceback" not in err
    assert not (tmp_path / "k.png").exists()


def test_a_malformed_meshopt_buffer_marker_is_not_an_internal_error(tmp_path, capsys):
    """A buffer whose EXT_meshopt_compression entry is not an object was an internal error
    (AttributeError). It is not a fallback then: the viewer reads it as the GLB's chunk, which no
    view of this file reads (they are all compressed), and draws the file."""
    import json
    import struct

    from lightbake import fixtures
    data = (fixtures.HERE / "gltfpack" / "cornell.glb").read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    js = json.loads(data[20:20 + n])
    js["buffers"][1]["extensions"]["EXT_meshopt_compression"] = 5
    text = json.dumps(js).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + n:]
    (tmp_path / "m.glb").write_bytes(struct.pack("<III", 0x46546C67, 2, 20 + len(text) + len(rest))
                                     + struct.pack("<II", len(text), 0x4E4F534A) + text + rest)
    assert main(["view", str(tmp_path / "m.glb"), "--screenshot", str(tmp_path / "m.png")]) == 0
    assert "internal error" not in capsys.readouterr().err
    assert (tmp_path / "m.png").exists()


def test_a_corrupt_compressed_stream_is_a_clear_error(tmp_path, capsys):
    import json
    import struct

    import pygltflib as gl

    from lightbake import fixtures
    data = bytearray((fixtures.HERE / "gltfpack" / "cornell.glb").read_bytes())
    n = struct.unpack_from("<I", data, 12)[0]
    views = json.loads(bytes(data[20:20 + n]))["bufferViews"]
    ext = next(v["extensions"]["EXT_meshopt_compression"] for v in views if v.get("extensions"))
    data[28 + n + ext.get("byteOffset", 0)] = 0  # the stream's header (codec version) made unknown
    (tmp_path / "m.glb").write_bytes(bytes(data))
    assert main(["view", str(tmp_path / "m.glb"), "--screenshot", str(tmp_path / "m.png")]) == 2
    err = capsys.readouterr().err
    assert "m.glb" in err and "EXT_meshopt_compression" in err and "cannot be decoded" in err
    assert "Traceback" not in err
    assert not (tmp_path / "m.png").exists()
    d = gl.GLTF2().load(str(fixtures.HERE / "gltf_transform" / "cornell_draco.glb"))
    view = d.bufferViews[d.meshes[0].primitives[0].extensions["KHR_draco_mesh_compression"]["bufferView"]]
    blob = bytearray(d.binary_blob())
    blob[view.byteOffset:view.byteOffset + view.byteLength] = bytes(view.byteLength)
    d.set_binary_blob(bytes(blob))
    d.save_binary(str(tmp_path / "c.glb"))
    assert main(["view", str(tmp_path / "c.glb"), "--screenshot", str(tmp_path / "c.png")]) == 2
    err = capsys.readouterr().err
    assert "c.glb" in err and "cannot be decoded" in err and "Traceback" not in err
    assert not (tmp_path / "c.png").exists()


def test_morph_targets_are_drawn_at_the_meshs_default_weights(tmp_path):
    """Blender's shape_keys.glb: the crate's shape key at 0.6 lowers its top from 1.0 to 0.7 m, and
    the bake lights that shape; an engine draws it, so the viewer must too (it drew the base)."""
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    out = tmp_path / "o.glb"
    bake(fixtures.HERE / "blender" / "shape_keys.glb", out, Settings(quality="draft", resolution=64))
    img = screenshot(out, None, SIZE).astype(int)
    morphed, base = _pixel(out, [(-1, 0.7, -0.5), (-1, 1.0, -0.5)])  # the crate's top back edge, centre
    assert morphed[1] - base[1] >= 4  # the two heights are pixels apart in this view
    column = img[:, morphed[0]]
    crate = np.flatnonzero(column[:, 0] > column[:, 2] + 25)  # the wood is red over blue; floor and sky are not
    assert abs(crate.min() - morphed[1]) <= 1.5, (crate.min(), morphed[1], base[1])


def test_the_viewer_reads_the_json_itself_with_glTFs_defaults(tmp_path, capsys):
    """The viewer reads the file's JSON itself (pygltflib's reader took 21 s for 3,000 meshes:
    benchmarks/nodes.py): properties a file leaves out take glTF's defaults (no scenes: every
    node; no mode: triangles; no material: white), and a top-level property that is not an
    array is a clear error. (The reference screenshots check the rest of what it reads.)"""
    import json
    src = tmp_path / "src.gltf"
    minimal = {"asset": {"version": "2.0"}, "nodes": [{"mesh": 0}],
               "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
               "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                              "min": [0, 0, 0], "max": [1, 1, 0]}],
               "bufferViews": [{"buffer": 0, "byteLength": 36}],
               "buffers": [{"byteLength": 36, "uri": "data:application/octet-stream;base64,"
                            + __import__("base64").b64encode(np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], np.float32)
                                                             .tobytes()).decode()}]}
    src.write_text(json.dumps(minimal))
    view = vscene.read(src)
    assert len(view.draws) == 1 and len(view.draws[0].indices) == 1
    assert np.allclose(view.draws[0].base_color, 1) and view.draws[0].lightmap == -1
    bad = dict(minimal, meshes={"0": minimal["meshes"][0]})
    (tmp_path / "bad.gltf").write_text(json.dumps(bad))
    assert main(["view", str(tmp_path / "bad.gltf"), "--screenshot", str(tmp_path / "b.png")]) == 2
    err = capsys.readouterr().err
    assert "bad.gltf" in err and "/meshes is not an array" in err and "Traceback" not in err


def test_charts_labelled_together_are_each_draws_charts_alone(baked):
    """viewer.scene._charts labels all draws in one graph; each draw must get the labels it gets
    alone (0 for its first triangle's chart, in order), and a chart is a connected piece."""
    import copy
    view = vscene.read(baked)
    assert len(view.draws) > 3
    for d in view.draws:
        alone = copy.copy(d)
        vscene._charts([alone])
        assert np.array_equal(alone.chart, d.chart) and d.chart[0] == 0
    many = max(view.draws, key=lambda d: d.chart.max())
    assert many.chart.max() >= 1  # a draw with several charts: the test can tell labellings apart

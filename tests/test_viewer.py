"""The viewer: real pixels of the baked Cornell box, headless through EGL, and the window under Xvfb."""

import importlib.util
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
def baked_result(tmp_path_factory):
    return viewer_refs.bake_cornell(tmp_path_factory.mktemp("view"), with_result=True)


@pytest.fixture(scope="module")
def baked(baked_result):
    return baked_result[0]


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
    d, tile = viewer_refs.distance(img, ref), viewer_refs.worst_tile(img, ref)
    if not viewer_refs.matches(img, ref):
        out = Path(os.environ.get("LIGHTBAKE_TEST_OUTPUT", tmp_path))
        out.mkdir(parents=True, exist_ok=True)
        diff = np.clip(np.abs(img.astype(int) - ref.astype(int)) * 4, 0, 255).astype(np.uint8)
        Image.fromarray(img).save(out / f"cornell_{mode}_actual.png")
        Image.fromarray(diff).save(out / f"cornell_{mode}_diff.png")
        pytest.fail(f"{mode}: block RMSE {d:.2f} levels (at most {viewer_refs.THRESHOLD}), worst tile {tile:.2f} (at most "
                    f"{viewer_refs.TILE_THRESHOLD}); actual and 4x diff in {out}; if the change is meant: "
                    "python tests/viewer_refs.py --update")


def _reference(mode):
    return np.asarray(Image.open(viewer_refs.REFERENCE / f"cornell_{mode}.png").convert("RGB"))


def _brightened(img, factor):
    """img (8-bit sRGB) times factor in linear light, encoded again."""
    from lightbake.core.colour import linear_to_srgb, srgb_to_linear
    return np.round(linear_to_srgb(np.clip(srgb_to_linear(img / 255.0) * factor, 0, 1)) * 255).astype(np.uint8)


@pytest.mark.parametrize("mode", viewer_refs.MODES)
def test_the_metric_fails_a_brightened_shifted_or_blurred_copy(mode):
    """The reference against copies of itself: brightened 15% in linear light fails the whole
    image's figure (3.7 levels lit, 4.8 lightmap, against 1.5); a 32-pixel square over the
    blocks' feet shifted 3 pixels sideways, or box-blurred over 13 pixels, fails the worst
    tile's (9-12 and 6-7 levels against 4) though the whole image's stays under 1.5. And the
    metric is not so tight that noise fails it: the reference with every pixel moved by up to
    +-2 levels at random (more than a bake's per-pixel noise survives 4 x 4 blocks) matches."""
    from scipy.ndimage import uniform_filter
    ref = _reference(mode)
    bright = _brightened(ref, 1.15)
    assert viewer_refs.distance(bright, ref) > viewer_refs.THRESHOLD and not viewer_refs.matches(bright, ref)
    y0, x0 = 100, 100
    shifted = ref.copy()
    shifted[y0:y0 + 32, x0:x0 + 32] = ref[y0:y0 + 32, x0 + 3:x0 + 35]
    blurred = ref.copy()
    blurred[y0:y0 + 32, x0:x0 + 32] = np.round(uniform_filter(ref.astype(float), (13, 13, 1)))[y0:y0 + 32, x0:x0 + 32]
    for local in (shifted, blurred):
        assert viewer_refs.distance(local, ref) <= viewer_refs.THRESHOLD  # the whole image's figure alone would pass it
        assert viewer_refs.worst_tile(local, ref) > viewer_refs.TILE_THRESHOLD and not viewer_refs.matches(local, ref)
    noisy = np.clip(ref.astype(int) + np.random.default_rng(0).integers(-2, 3, ref.shape), 0, 255).astype(np.uint8)
    assert viewer_refs.matches(noisy, ref)


# World points of five surfaces, each in a smooth part of the picture and in sight of the camera
# (the test checks that the albedo picture shows that surface's albedo there).
ANCHORS = {"Floor": (-0.1, 0.0, 0.15), "BackWall": (0.1, 0.2, -0.2795), "LeftWall": (-0.2795, 0.4, 0.0),
           "RightWall": (0.2795, 0.4, 0.05), "Ceiling": (0.15, 0.5488, 0.1)}


def test_references_show_the_exr_times_the_albedo(baked_result):
    """The references are anchored to something the viewer did not make: at five surface points,
    the reference picture's 7 x 7 pixels (lit, exposure 0: albedo x E/pi, sRGB-encoded) are the
    float lightmap EXR the bake wrote, over its texels within 2.5 cm of the point, times the
    surface's albedo (measured: 0.97 to 1.03). Within 5%: each side is a mean of some 9 texels
    (1.5 cm at --resolution 128) a few % noisy each, and the reference was baked once, with
    another noise pattern if the packing changed since (4 standard errors: about 4%), plus the
    8-bit lightmap and screenshot (0.5% at these levels), plus the light's change between a disc
    of texels and a square of pixels (under 1% on these smooth parts). A reference regenerated
    by a viewer that lost the albedo (x 1.4 on the white walls), its sRGB decoding, or that
    brightened it by 15% fails."""
    from lightbake.io.images import read_exr
    glb, res = baked_result
    exr = read_exr(str(glb.parent / res.report["lightmaps"][0]["path"]))
    tx, scene = res.texels, res.scene
    centre = np.nanmean(tx.sample_position, 1)
    inst = scene.instance[tx.triangle]
    ref = _reference("lit")
    albedo_picture = screenshot(glb, None, SIZE, None, 0.0, "albedo")
    for name, point in ANCHORS.items():
        surface = np.array([f"'{name}'" in n for n in scene.instances.names])[inst] & tx.shown
        near = surface & (np.linalg.norm(centre - point, axis=1) < 0.025)
        assert near.sum() >= 6, name
        albedo = scene.materials.albedo[scene.material[tx.triangle[near]]]
        xy = _pixel(glb, [point])[0]
        assert _patch(albedo_picture, xy, 3) == pytest.approx(albedo.mean(0), abs=0.01), name  # the point is in sight
        want = (exr[tx.y[near], tx.x[near], :3] * albedo).mean(0)
        got = _patch(ref, xy, 3)
        assert got == pytest.approx(want, rel=0.05), (name, got, want)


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
    assert viewer_refs.distance(win, screenshot(baked, None, SIZE, exposure="auto")) < 1.0  # both meter alike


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
    assert plain.mean() > 15  # not black (19 since the Grille's MASK is cut out, 21 drawn opaque)
    # Lossless: the same picture but for quantised positions (measured 0.00-0.01 levels). The
    # WebP file's textures are lossy: their own error shows (measured 1.82 levels, 10.4 in the
    # worst tile, the floor's textured tiles), which is not the viewer's.
    if name == "materials_optimized.glb":
        assert viewer_refs.distance(compressed, plain) <= 3.0
    else:
        assert viewer_refs.distance(compressed, plain) <= 0.5 and viewer_refs.worst_tile(compressed, plain) <= 1.0


@pytest.mark.parametrize("path, source", [("gltfpack/cornell.glb", "cornell.glb"), ("gltfpack/materials.glb", "materials.glb"),
                                          ("gltfpack/materials_float.glb", "materials.glb"),
                                          ("gltf_transform/materials_meshopt.glb", "materials.glb")])
@pytest.mark.skipif(sys.version_info < (3, 11) and importlib.util.find_spec("meshopt") is None,
                    reason="meshopt has no wheel for Python 3.10")
def test_a_meshopt_compressed_source_renders_like_its_uncompressed_source(path, source):
    """Blender's files compressed by gltfpack and gltf-transform (tests/test_meshopt.py), decoded by
    the viewer itself. gltfpack's texture coordinates are quantised and put back by a
    KHR_texture_transform, which the viewer did not apply before: the floor's textures were drawn
    16 times too small."""
    from lightbake import fixtures
    compressed = screenshot(fixtures.HERE / path, None, SIZE, None, 0.0, "lit")
    plain = screenshot(fixtures.HERE / "blender" / source, None, SIZE, None, 0.0, "lit")
    assert plain.mean() > 15  # not black (19 since the Grille's MASK is cut out, 21 drawn opaque)
    # Lossless but for quantised positions and texture coordinates: measured 0.00-0.03 levels,
    # 0.2 in the worst tile.
    assert viewer_refs.distance(compressed, plain) <= 0.5 and viewer_refs.worst_tile(compressed, plain) <= 1.0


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


@pytest.mark.skipif(sys.version_info < (3, 11) and importlib.util.find_spec("meshopt") is None,
                    reason="meshopt has no wheel for Python 3.10")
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


@pytest.mark.skipif(sys.version_info < (3, 11) and importlib.util.find_spec("meshopt") is None,
                    reason="meshopt has no wheel for Python 3.10")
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


# -- alphaMode, auto exposure, a camera placed by points (issue 19, item 6) ------------------------

def _srgb_to_linear(c):
    c = np.asarray(c, float) / 255
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def test_mask_cuts_the_grille_out_where_its_alpha_is_below_the_cutoff(tmp_path):
    """The fence fixture: a grey grille of 8 bars and 8 gaps (texture alpha 255 or 0, MASK at 0.5)
    half a metre over a lit floor. Seen from above, half of the grille's square shows the floor
    through the gaps, in 16 runs across; drawn opaque (as before), none."""
    from lightbake.fixtures import make_materials as mm
    src = mm.fence(tmp_path / "fence.glb")
    top = dict(look_from=(0, 3, 0.001), look_at=(0, 0, 0))
    img = screenshot(src, None, (200, 200), exposure=0.0, **top).astype(int)
    gl_opaque = tmp_path / "opaque.glb"
    _with_materials(src, gl_opaque, lambda m: m.update(alphaMode="OPAQUE"))
    opaque = screenshot(gl_opaque, None, (200, 200), exposure=0.0, **top).astype(int)
    # The fence spans x, z in [-1, 1] at y 0.5: 2 m at 2.5 m under a 45 degree field, 2 / (2 x 2.5 x
    # tan 22.5) of the 200 pixels; rows within its middle half.
    half = int(100 * 1.0 / (2.5 * np.tan(np.radians(22.5))))
    rows = img[100 - half // 2:100 + half // 2, 100 - half + 3:100 + half - 3, 0]
    floor = rows > (rows.min() + rows.max()) / 2  # the unlit-grey floor (0.5) is lighter than the bars (0.3)
    runs = np.count_nonzero(np.diff(floor.astype(int), axis=1), axis=1) + 1
    assert 0.4 < floor.mean() < 0.6
    assert np.median(runs) in (15, 16, 17)
    assert len(np.unique(opaque[100 - half // 2:100 + half // 2, 100 - half + 3:100 + half - 3, 0])) <= 2


def _edit_glb(src, dst, edit):
    """A copy of the GLB src with edit(json) applied to its JSON chunk (the binary chunk as it is)."""
    import json
    import struct
    data = Path(src).read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    js = json.loads(data[20:20 + n])
    edit(js)
    text = json.dumps(js).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + n:]
    Path(dst).write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + len(rest))
                          + struct.pack("<II", len(text), 0x4E4F534A) + text + rest)
    return dst


def _with_materials(src, dst, edit):
    """A copy of src with edit(material dict) applied to every material."""
    return _edit_glb(src, dst, lambda js: [edit(m) for m in js.get("materials", [])])


def _panes(path, one_mesh: bool, mode="BLEND"):
    """A white unlit backdrop (emission 1) behind a blue pane (alpha 0.5, z = 0.5) and a nearer red
    one (alpha 0.5, z = 1), the nearer written first in the file (in one primitive or two)."""
    from lightbake.fixtures import make_materials as mm
    from lightbake.io import gltfdoc

    def build(doc, blob):
        back = gltfdoc.add_material(doc, "backdrop", (0, 0, 0, 1), emissive=(1, 1, 1))
        mm.add_quad(doc, blob, "backdrop", [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], back)
        red = gltfdoc.add_material(doc, "red", (1, 0, 0, 0.5), double_sided=True)
        blue = gltfdoc.add_material(doc, "blue", (0, 0, 1, 0.5), double_sided=True)
        for m in (red, blue):
            doc.materials[m].alphaMode = mode
        near = [[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]
        far = [[-1, -1, 0.5], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, 0.5]]
        if one_mesh:  # one primitive: its colours from a two-texel texture, the nearer pane's triangles first
            tex = mm.add_texture(blob, np.array([[[255, 0, 0, 128], [0, 0, 255, 128]]], np.uint8), "rb", nearest=True)
            both = gltfdoc.add_material(doc, "panes", (1, 1, 1, 1), double_sided=True, base_color_texture=tex)
            doc.materials[both].alphaMode = mode
            uv = np.array([[0.25, 0.5]] * 4 + [[0.75, 0.5]] * 4, float)
            faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
            gltfdoc.add_node(doc, "panes", gltfdoc.add_mesh(blob, "panes", np.array(near + far, float), faces, both,
                                                            uv0=uv))
        else:
            mm.add_quad(doc, blob, "near", near, red)
            mm.add_quad(doc, blob, "far", far, blue)

    return mm.write(build, path)


@pytest.mark.parametrize("one_mesh", [False, True], ids=["two-meshes", "one-mesh"])
def test_blend_composes_panes_back_to_front(tmp_path, one_mesh):
    """Over white: blue at 0.5 then red at 0.5 gives (0.75, 0.25, 0.5) in linear light; the order
    the file lists them in (red first) would give (0.5, 0.25, 0.75). Opaque, the red pane alone."""
    path = _panes(tmp_path / "panes.glb", one_mesh)
    front = dict(look_from=(0, 0, 4), look_at=(0, 0, 0))
    img = screenshot(path, None, (64, 64), exposure=0.0, **front)
    centre = _srgb_to_linear(img[28:36, 28:36].reshape(-1, 3)).mean(0)
    assert centre == pytest.approx([0.75, 0.25, 0.5], abs=0.02)
    opaque = screenshot(_panes(tmp_path / "opaque.glb", one_mesh, "OPAQUE"), None, (64, 64), exposure=0.0, **front)
    assert _srgb_to_linear(opaque[28:36, 28:36].reshape(-1, 3)).mean(0) == pytest.approx([1, 0, 0], abs=0.02)


def _scaled_copy(src, dst, light=1.0, size=1.0):
    """A copy of a baked GLB with its light (lightmap intensity, emission) times `light` and its
    geometry times `size` (a root node's scale)."""
    def edit(js):
        for m in js.get("materials", []):
            ext = m.setdefault("extensions", {})
            if "MOZ_lightmap" in ext:
                ext["MOZ_lightmap"]["intensity"] = ext["MOZ_lightmap"].get("intensity", 1.0) * light
            if any(m.get("emissiveFactor", [0, 0, 0])):
                strength = ext.get("KHR_materials_emissive_strength", {}).get("emissiveStrength", 1.0)
                ext["KHR_materials_emissive_strength"] = {"emissiveStrength": strength * light}
        scene = js["scenes"][js.get("scene", 0)]
        js["nodes"].append({"name": "scaled", "scale": [size] * 3, "children": scene["nodes"]})
        scene["nodes"] = [len(js["nodes"]) - 1]
        js.setdefault("extensionsUsed", []).append("KHR_materials_emissive_strength")
    return _edit_glb(src, dst, edit)


@pytest.mark.parametrize("light, size", [(1 / 683, 1.0), (683.0, 1.0), (1e-4, 1.0), (1.0, 1e-3), (1.0, 1e3)],
                         ids=["blender-w-dark", "683x-bright", "1e-4", "1mm-scale", "1km-scale"])
def test_auto_exposure_shows_the_scene_alike_in_any_units_and_at_any_scale(baked, tmp_path, light, size):
    """--exposure auto (the command line's default) meters the image itself: the Cornell box with
    its light 683x too dark (Blender's watts read as lux) or too bright, or 1,000 times smaller or
    larger, shows as the box at its own units does; there, neither black nor white (median of the
    box between 0.2 and 0.8 of white, under 3% of it clipped), and at a fixed exposure the dark one
    is black."""
    base = screenshot(baked, None, SIZE, "auto", exposure="auto")  # the framing camera, at any scale
    box = base.max(2) > 0
    v = base[box].max(1) / 255
    assert 0.2 < np.median(v) < 0.8 and (base[box] == 255).all(1).mean() < 0.03
    other = screenshot(_scaled_copy(baked, tmp_path / "x.glb", light, size), None, SIZE, "auto", exposure="auto")
    assert viewer_refs.distance(other, base) < 1.0
    if light < 1:
        assert np.median(screenshot(tmp_path / "x.glb", None, SIZE, "auto", exposure=0.0)[box].max(1)) < 25


def test_cli_exposure_defaults_to_auto_and_refuses_a_word(baked, tmp_path, capsys):
    out = tmp_path / "a.png"
    assert main(["view", str(baked), "--screenshot", str(out), "--size", f"{SIZE[0]}x{SIZE[1]}"]) == 0
    assert viewer_refs.distance(np.asarray(Image.open(out).convert("RGB")),
                                screenshot(baked, None, SIZE, exposure="auto")) < 0.5
    assert main(["view", str(baked), "--screenshot", str(out), "--exposure", "bright"]) == 2
    assert "exposure must be a number of stops or 'auto'" in capsys.readouterr().err


def test_look_from_inside_the_box_sees_walls_all_round(baked):
    """--look-from and --look-at put the camera inside: from just inside the open front, above the
    blocks, towards the back wall, every pixel is a wall (no background), the red wall on the left
    and the green on the right; the framing camera sees the box from outside, background round it."""
    view = vscene.read(baked)
    lo, hi = view.bounds
    size = hi - lo
    eye = lo + size * [0.5, 0.8, 0.98]
    target = lo + size * [0.5, 0.8, 0.0]
    img = screenshot(baked, None, SIZE, exposure="auto", look_from=tuple(eye), look_at=tuple(target))
    assert (img.max(2) > 0).mean() > 0.99
    left, right = _srgb_to_linear(img[SIZE[1] // 2, :8].reshape(-1, 3)).mean(0), \
        _srgb_to_linear(img[SIZE[1] // 2, -8:].reshape(-1, 3)).mean(0)
    assert left[0] > 2 * left[1] and right[1] > 2 * right[0]
    outside = screenshot(baked, None, SIZE, "auto", exposure="auto")
    assert (outside.max(2) == 0).mean() > 0.2
    with pytest.raises(vscene.ViewerError, match="two ways to place the camera"):
        screenshot(baked, None, SIZE, "Nope", look_from=tuple(eye))


def test_cli_look_from_takes_negative_coordinates(baked, tmp_path):
    """`--look-from -X,Y,-Z` (a point with a minus first, as most points are) is the option's
    value, not a second option: the CLI's picture is the API's from the same point."""
    view = vscene.read(baked)
    lo, hi = view.bounds
    eye = (lo + hi) / 2 - [2 * (hi - lo)[0], 0, 0]
    assert eye[0] < 0
    out = tmp_path / "a.png"
    words = ["view", str(baked), "--screenshot", str(out), "--size", f"{SIZE[0]}x{SIZE[1]}",
             "--look-from", ",".join(f"{v:.4f}" for v in eye), "--look-at", "0,-0.0,0"]
    assert main(words) == 0
    api = screenshot(baked, None, SIZE, exposure="auto", look_from=tuple(float(f"{v:.4f}") for v in eye),
                     look_at=(0.0, 0.0, 0.0))
    assert viewer_refs.distance(np.asarray(Image.open(out).convert("RGB")), api) < 0.5

"""--lightmap-format png|rgbm|exr and --fallback unlit: valid glTF that shows the same lighting."""

import pygltflib as gl
import pytest
import viewer_refs
from test_bake import _validate

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.run.bake import bake
from lightbake.viewer.render import screenshot


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("formats")
    for fmt in ("png", "rgbm", "exr"):
        bake(fixtures.CORNELL_BOX, d / f"{fmt}.glb",
             Settings(quality="draft", resolution=96, lightmap_format=fmt, fallback_unlit=fmt == "png"))
    return d


def test_every_format_is_valid_gltf(outputs):
    files = [outputs / f for f in ("png.glb", "rgbm.glb", "exr.glb", "png_unlit.glb")]
    for r in _validate(files):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, (r["file"], r["messages"][:5])


def test_formats_carry_the_lightmap_as_documented(outputs):
    rgbm = gl.GLTF2().load(str(outputs / "rgbm.glb"))
    m = next(m for m in rgbm.materials if m.extensions and "MOZ_lightmap" in m.extensions)
    assert m.extras["lightbake"]["encoding"] == "rgbm" and m.extras["lightbake"]["rgbm_range"] > 0
    exr = gl.GLTF2().load(str(outputs / "exr.glb"))
    assert not exr.images and "MOZ_lightmap" not in exr.extensionsUsed
    assert all(m.extras["lightbake"]["lightmap"] == "exr_lightmap0.exr" for m in exr.materials if m.extras)
    unlit = gl.GLTF2().load(str(outputs / "png_unlit.glb"))
    lit = [m for m in unlit.materials if m.extensions and "KHR_materials_unlit" in m.extensions]
    assert lit and all(m.pbrMetallicRoughness.baseColorTexture.texCoord == 1 for m in lit)
    assert "MOZ_lightmap" not in unlit.extensionsUsed


@pytest.mark.parametrize("name", ["rgbm", "exr", "png_unlit"])
def test_every_format_shows_the_same_lighting(outputs, name):
    ref = screenshot(outputs / "png.glb", None, viewer_refs.SIZE)
    img = screenshot(outputs / f"{name}.glb", None, viewer_refs.SIZE)
    # Quantisation differs (sRGB, RGBM, float; the fallback clips above 1): a level or so.
    assert viewer_refs.distance(img, ref) < 1.5


def test_a_gltf_output_whose_name_is_no_uri_gets_a_percent_encoded_buffer_uri(tmp_path):
    """"my scene #1.gltf": its buffer is "my scene #1.bin", whose URI was written as that name,
    which is not a URI (the validator's NON_RELATIVE_URI; a browser cuts it at '#'). It is now
    my%20scene%20%231.bin, and lightbake's loader and viewer decode it."""
    from lightbake.io import load
    out = tmp_path / "my scene #1.gltf"
    glb = tmp_path / "plain.glb"
    settings = Settings(quality="draft", resolution=32)
    bake(fixtures.CORNELL_BOX, out, settings)
    bake(fixtures.CORNELL_BOX, glb, settings)
    doc = gl.GLTF2().load(str(out))
    assert doc.buffers[0].uri == "my%20scene%20%231.bin" and (tmp_path / "my scene #1.bin").is_file()
    r = _validate([out])[0]
    assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]
    assert load.load(out).triangle_count == load.load(glb).triangle_count
    assert viewer_refs.distance(screenshot(out, None, (160, 90)), screenshot(glb, None, (160, 90))) < 0.5


@pytest.mark.parametrize("fmt", ["exr", "rgbm"])
def test_a_materials_own_lightbake_extras_survive_every_format(tmp_path, fmt):
    """A material's own extras.lightbake (the input's settings, here a layer) stays beside the keys
    the output adds in every format: exr and rgbm replaced the whole dict, png kept it."""
    doc = gl.GLTF2().load(str(fixtures.CORNELL_BOX))
    for m in doc.materials:
        m.extras = {"lightbake": {"layer": "day"}, "artist": "kept"}
    src = tmp_path / "in.glb"
    doc.save_binary(str(src))
    bake(src, tmp_path / "out.glb", Settings(quality="draft", resolution=32, lightmap_format=fmt))
    out = gl.GLTF2().load(str(tmp_path / "out.glb"))
    lit = [m for m in out.materials if m.extras and "encoding" in m.extras.get("lightbake", {})]
    assert lit
    for m in lit:
        assert m.extras["lightbake"]["layer"] == "day" and m.extras["artist"] == "kept"
        assert m.extras["lightbake"]["encoding"] == ("linear float EXR" if fmt == "exr" else "rgbm")

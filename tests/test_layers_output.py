"""Light layers in the output (issue 29, part 3; io.gltf_modes through io.export): per atlas and
layer OUT_lightmapK_LAYER.exr and an 8-bit sRGB texture, each lightmapped material's
extras.lightbake.layers, on a real bake re-exported with a split of its lightmap."""

import io
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from PIL import Image

from lightbake import fixtures
from lightbake.core.colour import linear_to_srgb
from lightbake.core.settings import Settings
from lightbake.io.export import export
from lightbake.io.gltf_settings import read_lighting_settings
from lightbake.io.images import read_exr
from lightbake.run.bake import bake

SHARES = {"day": 0.25, "night": 0.75}


@pytest.fixture(scope="module")
def layered(tmp_path_factory):
    d = tmp_path_factory.mktemp("layers_out")
    res = bake(fixtures.CORNELL_BOX, d / "cornell.glb", Settings(quality="draft", resolution=64))
    # Not a linear split alone: night also takes a ramp along x, so the two layers differ in shape.
    images = res.lightmaps.images
    ramp = [np.linspace(0.0, 1.0, img.shape[1], dtype=np.float32)[None, :, None] for img in images]
    layers = {"names": list(SHARES), "images": [[SHARES["day"] * img for img in images],
                                                [SHARES["night"] * img * r for img, r in zip(images, ramp)]]}
    out = d / "layered" / "cornell.glb"
    out.parent.mkdir()
    paths = export(res.scene, res.atlas, res.lightmaps, out, layers=layers)
    return res, layers, out, paths


def test_each_layer_has_its_exr_and_8_bit_texture(layered):
    """OUT_lightmap0_day.exr and _night.exr hold the layer's float32 values bit for bit; each
    material's extras.lightbake.layers names, per layer in order, a texture whose sRGB bytes are
    round(255 srgb(value / intensity)) (the MOZ_lightmap encoding), intensity the layer's peak,
    and the EXR beside the file."""
    res, layers, out, paths = layered
    assert [Path(p).name for p in paths["layers"]] == ["cornell_lightmap0_day.exr", "cornell_lightmap0_night.exr"]
    for p, imgs in zip(paths["layers"], layers["images"]):
        assert np.array_equal(read_exr(p), imgs[0])
    doc = gl.GLTF2.load(str(out))
    blob = doc.binary_blob()
    lit = [m for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions]
    assert lit
    for m in lit:
        entries = m.extras["lightbake"]["layers"]
        assert [e["name"] for e in entries] == list(SHARES)
        for e, imgs in zip(entries, layers["images"]):
            assert e["exr"] == f"cornell_lightmap0_{e['name']}.exr"
            assert e["intensity"] == pytest.approx(float(imgs[0].max()), rel=1e-7)
            view = doc.bufferViews[doc.images[doc.textures[e["index"]].source].bufferView]
            px = np.asarray(Image.open(io.BytesIO(blob[view.byteOffset:view.byteOffset + view.byteLength])).convert("RGB"))
            want = np.round(linear_to_srgb(imgs[0] / e["intensity"]) * 255)
            assert np.array_equal(px, want.astype(np.uint8))


def test_the_layered_file_is_valid_and_reads_back(layered):
    """The Khronos validator reports nothing; the file reads back as a bake input (layers is one
    of the OUTPUT_KEYS a baked file's extras may carry)."""
    _, _, out, _ = layered
    from test_bake import _validate
    for r in _validate([out]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]
    read_lighting_settings(gl.GLTF2.load(str(out)), out)

"""Light layers in the output (issue 29, part 3; io.gltf_modes through io.export): per atlas and
layer OUT_lightmapK_LAYER.exr and an 8-bit sRGB texture, each lightmapped material's
extras.lightbake.layers, on a real bake re-exported with a split of its lightmap."""

import dataclasses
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


# --- through the bake: --layers (run.relightable.layers) -------------------------------------

MODES = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "modes.glb"  # modes.json: night and day
# Small and quick; no denoising and no seam stitching, so that the EXRs are the texels' values
# scattered and dilated (both linear), and the layers' files can be summed against the lightmap's.
LAYERS = Settings(quality="medium", resolution=32, ff_rays=64, gather_rays=16, emitter_samples=4, denoise=False,
                  seams=False, threads=2, layers=True)


@pytest.fixture(scope="module")
def modes_layers(tmp_path_factory):
    d = tmp_path_factory.mktemp("modes_layers")
    return bake(MODES, d / "out" / "modes.glb", LAYERS), d / "out"


def test_the_layers_sum_to_the_full_bake_at_every_texel(modes_layers):
    """modes.glb's two layers (night: the ceiling and desk lamps and the bulb's glow; day: the
    window sun; no sky, so no default layer): their texel values sum to the bake's at every texel,
    to float64 rounding of a sum of 5 bases (measured 2.8e-16 of the peak), and each matters; their
    EXRs sum to the lightmap's EXR at every pixel, to float32 rounding (measured 1.5e-7); the
    report lists each layer's members and files."""
    r, out = modes_layers
    layers = {x["name"]: x for x in r.report["layers"]}
    assert list(layers) == ["night", "day"]
    assert layers["night"]["lights"] == ["Ceiling lamp", "Desk lamp"] and layers["night"]["materials"] == ["Bulb glow"]
    assert layers["day"]["lights"] == ["Window sun"] and layers["day"]["materials"] == []
    assert [x["files"] for x in r.report["layers"]] == [["modes_lightmap0_night.exr"], ["modes_lightmap0_day.exr"]]
    value = r.gathered.value
    total = sum(r.layers.value)
    assert np.abs(total - value).max() <= 1e-12 * value.max()
    valid = r.texels.valid
    for v in r.layers.value:
        assert v[valid].mean() > 0.05 * value[valid].mean()
    full = read_exr(str(out / "modes_lightmap0.exr"))
    summed = sum(read_exr(str(out / f)) for x in r.report["layers"] for f in x["files"])
    assert np.abs(summed - full).max() <= 1e-6 * full.max()
    doc = gl.GLTF2.load(str(out / "modes.glb"))
    lit = [m for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions]
    assert lit and all([e["name"] for e in m.extras["lightbake"]["layers"]] == ["night", "day"] for m in lit)
    assert r.report["adaptive"]["skipped"].startswith("--layers")


def test_an_indirect_lights_layer_holds_its_bounce_and_a_realtime_light_is_in_none(modes_layers, tmp_path):
    """Against the same file with every light baked: the day layer (the sun, baked in both) is
    the same, and the night layer plus the indirect and shadowmask lamps' own direct light is the
    all-baked night layer (the same rays and solves: to float64 rounding). With the sun realtime,
    the day layer is gone and no layer names it."""
    from test_light_modes import _own_direct, _strip_modes
    r, _ = modes_layers
    all_baked = bake(_strip_modes(MODES, tmp_path / "all_baked.glb"), tmp_path / "baked" / "o.glb", LAYERS)
    night, day = r.layers.value
    baked_night, baked_day = all_baked.layers.value
    peak = all_baked.gathered.value.max()
    assert np.abs(day - baked_day).max() <= 1e-12 * peak
    own = _own_direct(r, {"Ceiling lamp", "Desk lamp"})
    assert own.mean() > 0.2 * baked_night.mean()  # the lamps' direct light matters
    assert np.abs(night + own - baked_night).max() <= 1e-9 * peak
    doc = gl.GLTF2.load(str(MODES))
    sun = next(d for d in doc.extensions["KHR_lights_punctual"]["lights"] if d["name"] == "Window sun")
    sun["extras"]["lightbake_mode"] = "realtime"
    doc.save_binary(str(tmp_path / "sun_realtime.glb"))
    realtime = bake(tmp_path / "sun_realtime.glb", tmp_path / "rt" / "o.glb", LAYERS)
    assert [x["name"] for x in realtime.report["layers"]] == ["night"]
    assert not any("Window sun" in x["lights"] for x in realtime.report["layers"])
    assert sorted(p.name for p in (tmp_path / "rt").glob("*_lightmap0_*.exr")) == ["o_lightmap0_night.exr"]


def test_a_modes_and_layers_output_passes_the_validator(modes_layers):
    """The shadowmask texture, the layers' textures and their extras: the Khronos validator
    reports no error and no warning; the file reads back as a bake input."""
    r, out = modes_layers
    assert (out / "modes_shadowmask0.png").is_file()
    from test_bake import _validate
    for v in _validate([out / "modes.glb"]):
        assert v["numErrors"] == 0 and v["numWarnings"] == 0, [m for m in v["messages"] if m["severity"] <= 1]
    read_lighting_settings(gl.GLTF2.load(str(out / "modes.glb")), out / "modes.glb")


def test_a_layer_name_that_is_not_a_string_is_exit_2_naming_the_light_and_key(tmp_path, capsys):
    from lightbake.cli.main import main
    doc = gl.GLTF2.load(str(MODES))
    lamp = next(d for d in doc.extensions["KHR_lights_punctual"]["lights"] if d["name"] == "Ceiling lamp")
    lamp["extras"]["lightbake"]["layer"] = 3
    doc.save_binary(str(tmp_path / "bad.glb"))
    out = tmp_path / "out"
    assert main(["bake", str(tmp_path / "bad.glb"), "-o", str(out / "o.glb"), "--layers", "--quality", "draft"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'Ceiling lamp'" in err[0] and "extras.lightbake.layer" in err[0], err
    assert "not a string" in err[0]
    assert not out.exists() or list(out.iterdir()) == []


def test_a_denoised_layers_bake_gathers_each_basis_once(tmp_path, monkeypatch):
    """With denoising, the bases' gathers serve both their denoising and the layers' sums: one
    pass of relight.basis_gathers, each basis once (there were two), and the layers still sum to
    the bake's gathered value as in the undenoised test above (the same bound)."""
    from lightbake.stages import relight
    passes, bases = [], []
    original = relight.basis_gathers

    def counted(*args, **kwargs):
        passes.append(1)
        for g in original(*args, **kwargs):
            bases.append(1)
            yield g

    monkeypatch.setattr(relight, "basis_gathers", counted)
    r = bake(MODES, tmp_path / "o.glb", dataclasses.replace(LAYERS, denoise=True))
    assert r.report["denoised"] and [x["name"] for x in r.report["layers"]] == ["night", "day"]
    assert len(passes) == 1 and len(bases) == 1 + 3 + 1  # the rest, 3 kept lights, the bulb's glow
    value = r.gathered.value
    assert np.abs(sum(r.layers.value) - value).max() <= 1e-12 * value.max()

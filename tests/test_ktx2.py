"""KTX2 lightmaps (issue 28, part 4): --lightmap-format ktx2 (UASTC LDR 4x4 + Zstandard under
KHR_texture_basisu, the PNG its fallback) and ktx2-hdr (UASTC HDR 4x4 + Zstandard beside the EXR).

The files are read back through real decoders: alktx2's transcoder for the LDR file, Basis
Universal's transcoder (the WebAssembly ktx2-encoder carries) for the HDR one. Bounds, from what
the codecs are and what was measured on these bakes (python -m pytest tests/test_ktx2.py -s
prints the figures):
- UASTC LDR is ASTC 4x4 / BC7-class at 8 bits per texel: Basis Universal's own figures are 43-48
  dB PSNR on photographs, i.e. 1 to 2 levels RMS. Measured on the draft Cornell box at 64 texels:
  0.93 levels RMS, 99th percentile 3 levels. Held to 2 levels RMS and a 99th percentile of 6.
- UASTC HDR 4x4 is ASTC HDR 4x4 (8 bits per texel for half floats): a block's two endpoints are
  shared by 16 texels, so a dark texel beside a bright one inherits the bright one's absolute
  error. Error per texel relative to its largest channel, measured: mean 1.3%, 95th percentile
  4.6%. Held to a mean of 3% and a 95th percentile of 10%.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.cli.main import main
from lightbake.io import ktx2
from lightbake.io.images import read_exr

HERE = Path(__file__).resolve().parent
VALIDATOR = HERE / "validator"
ENCODER_PREFIX = HERE / "ktx2"
DRAFT = ["--quality", "draft", "--resolution", "64"]


def _need(ok: bool, what: str):
    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"{what} is not installed (see .ci/run)")
        pytest.skip(f"{what} is not installed")


@pytest.fixture(scope="module")
def ldr(tmp_path_factory):
    _need(_has_alktx2(), "alktx2 (pip install '.[ktx2]')")
    out = tmp_path_factory.mktemp("ktx2") / "k.glb"
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(out), "--lightmap-format", "ktx2", *DRAFT]) == 0
    return out


@pytest.fixture(scope="module")
def hdr(tmp_path_factory):
    _need(shutil.which("node") is not None and (ENCODER_PREFIX / "node_modules" / "ktx2-encoder").is_dir(),
          "node and ktx2-encoder (npm ci --prefix tests/ktx2)")
    out = tmp_path_factory.mktemp("ktx2hdr") / "h.glb"
    old = os.environ.get(ktx2.ENCODER_ENV)
    os.environ[ktx2.ENCODER_ENV] = str(ENCODER_PREFIX)
    try:
        assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(out), "--lightmap-format", "ktx2-hdr", *DRAFT]) == 0
        yield out
    finally:
        if old is None:
            os.environ.pop(ktx2.ENCODER_ENV, None)
        else:
            os.environ[ktx2.ENCODER_ENV] = old


def _has_alktx2() -> bool:
    try:
        import alktx2  # noqa: F401
    except ImportError:
        return False
    return True


def _image_bytes(doc: gl.GLTF2, index: int) -> bytes:
    view = doc.bufferViews[doc.images[index].bufferView]
    start = view.byteOffset or 0
    return doc.binary_blob()[start:start + view.byteLength]


def _lightmap_texture(doc: gl.GLTF2) -> gl.Texture:
    indices = {m.extensions["MOZ_lightmap"]["index"] for m in doc.materials if "MOZ_lightmap" in (m.extensions or {})}
    assert len(indices) == 1  # the Cornell box is one atlas
    return doc.textures[indices.pop()]


def test_ktx2_is_uastc_with_zstd_under_khr_texture_basisu_with_the_png_as_fallback(ldr):
    doc = gl.GLTF2().load(str(ldr))
    assert "KHR_texture_basisu" in doc.extensionsUsed and "KHR_texture_basisu" not in (doc.extensionsRequired or [])
    tex = _lightmap_texture(doc)
    png, basisu = doc.images[tex.source], doc.images[tex.extensions["KHR_texture_basisu"]["source"]]
    assert png.mimeType == "image/png" and basisu.mimeType == "image/ktx2"
    data = _image_bytes(doc, tex.extensions["KHR_texture_basisu"]["source"])
    h = ktx2.header(data)
    assert data[:12] == ktx2.IDENTIFIER
    assert h["vk_format"] == ktx2.VK_FORMAT_UNDEFINED  # what KHR_texture_basisu requires of Basis payloads
    assert h["supercompression"] == ktx2.SUPERCOMPRESSION_ZSTD
    assert h["color_model"] == ktx2.COLOR_MODEL_UASTC
    assert (h["color_primaries"], h["transfer"]) == (1, 2)  # BT.709, sRGB: colour data, as the spec says
    assert h["levels"] == 1 and h["width"] % 4 == 0 and h["height"] % 4 == 0
    from PIL import Image
    assert Image.open(io.BytesIO(_image_bytes(doc, tex.source))).size == (h["width"], h["height"])


def test_ktx2_decodes_to_its_fallback_png_within_uastcs_error(ldr):
    from PIL import Image
    doc = gl.GLTF2().load(str(ldr))
    tex = _lightmap_texture(doc)
    png = np.array(Image.open(io.BytesIO(_image_bytes(doc, tex.source))).convert("RGB")).astype(np.float64)
    decoded = ktx2.decode_ldr(_image_bytes(doc, tex.extensions["KHR_texture_basisu"]["source"]))
    err = np.abs(decoded[..., :3].astype(np.float64) - png)
    rms, p99 = float(np.sqrt((err ** 2).mean())), float(np.percentile(err, 99))
    print(f"UASTC LDR against the PNG: {rms:.2f} levels RMS, p99 {p99:.1f}, max {err.max():.0f}")
    assert rms <= 2.0 and p99 <= 6.0


def test_the_khronos_validator_finds_no_error_in_the_ktx2_file(ldr):
    _need((VALIDATOR / "node_modules" / "gltf-validator").is_dir() and shutil.which("node") is not None,
          "gltf-validator (npm ci in tests/validator)")
    report = json.loads(subprocess.run(["node", str(VALIDATOR / "validate.mjs"), str(ldr)], capture_output=True,
                                       text=True, check=True).stdout)[0]
    assert report["numErrors"] == 0, report["messages"]
    # The validator (2.0.0-dev.3.10) does not know KHR_texture_basisu: it warns that image/ktx2 is
    # not png or jpeg and that it cannot read the image. Nothing else may be warned of.
    doc = gl.GLTF2().load(str(ldr))
    ktx2_image = _lightmap_texture(doc).extensions["KHR_texture_basisu"]["source"]
    warned = {(m["code"], m["pointer"]) for m in report["messages"] if m["severity"] == 1}
    assert warned <= {("VALUE_NOT_IN_LIST", f"/images/{ktx2_image}/mimeType"),
                      ("IMAGE_UNRECOGNIZED_FORMAT", f"/images/{ktx2_image}")}, warned


def test_an_atlas_not_a_multiple_of_4_grows_and_draws_as_the_png_bake(tmp_path):
    """At --resolution 50 the png atlas is at most 50 texels a side (49 x 46 as packed now with
    stages.nets; 50 x 48 without), a side not a multiple of 4 (the case under test); the ktx2 bake's atlas is each side rounded up to
    the next multiple of 4 (edge texels repeated, uvs scaled by old/new size), which the viewer draws
    as the png bake: the only difference is float rounding of the scaled uvs (measured 0.002
    levels RMS; held to 0.1)."""
    _need(_has_alktx2(), "alktx2 (pip install '.[ktx2]')")
    from lightbake.viewer.render import screenshot
    shots, sizes = {}, {}
    for fmt in ("png", "ktx2"):
        out = tmp_path / f"{fmt}.glb"
        args = ["bake", str(fixtures.CORNELL_BOX), "-o", str(out), "--lightmap-format", fmt, "--quality", "draft",
                "--resolution", "50"]
        assert main(args) == 0
        shots[fmt] = screenshot(out, None, (320, 180), None, 0.0, "lit", lightmap_filter="bilinear").astype(float)
        report = json.loads(out.with_suffix(".report.json").read_text())
        size = (report["lightmaps"][0]["width"], report["lightmaps"][0]["height"])
        assert read_exr(str(tmp_path / f"{fmt}_lightmap0.exr")).shape[:2] == size[::-1]
        sizes[fmt] = size
    assert max(sizes["png"]) <= 50 and any(n % 4 for n in sizes["png"]), sizes  # the case under test
    assert sizes["ktx2"] == tuple(-(-n // 4) * 4 for n in sizes["png"]) != sizes["png"], sizes
    assert np.sqrt(((shots["png"] - shots["ktx2"]) ** 2).mean()) < 0.1


def test_the_shadowmask_and_the_layers_grow_with_a_ktx2_atlas(tmp_path):
    """modes.glb (a shadowmask lamp, two light layers) at --resolution 50 with --layers: in the
    ktx2 bake the shadowmask PNG and every layer's PNG and EXR are the padded atlas's size, and
    over the png bake's texels they hold the png bake's values (the same rays: the padding only
    repeats edge texels at the right and bottom)."""
    _need(_has_alktx2(), "alktx2 (pip install '.[ktx2]')")
    from PIL import Image
    modes = HERE.parent / "fixtures" / "blender" / "modes.glb"
    sizes = {}
    for fmt in ("png", "ktx2"):
        out = tmp_path / fmt / "modes.glb"
        args = ["bake", str(modes), "-o", str(out), "--lightmap-format", fmt, "--quality", "draft",
                "--resolution", "50", "--layers"]
        assert main(args) == 0
        report = json.loads(out.with_suffix(".report.json").read_text())
        sizes[fmt] = (report["lightmaps"][0]["width"], report["lightmaps"][0]["height"])
    (w, h), (pw, ph) = sizes["png"], sizes["ktx2"]
    assert (w % 4 or h % 4) and (pw, ph) == (-(-w // 4) * 4, -(-h // 4) * 4)
    for name in ("modes_shadowmask0.png", "modes_lightmap0_night.exr", "modes_lightmap0_day.exr"):
        read = (lambda p: np.asarray(Image.open(p))) if name.endswith(".png") else (lambda p: read_exr(str(p)))
        plain, padded = read(tmp_path / "png" / name), read(tmp_path / "ktx2" / name)
        assert plain.shape[:2] == (h, w) and padded.shape[:2] == (ph, pw), name
        assert np.array_equal(padded[:h, :w], plain), name
        assert np.array_equal(padded[h:, :w], np.repeat(plain[-1:], ph - h, 0)), name
    doc = gl.GLTF2().load(str(tmp_path / "ktx2" / "modes.glb"))
    blob, checked = doc.binary_blob(), []
    for image in doc.images:
        if image.name and ("shadowmask" in image.name or image.name.endswith(("_night", "_day"))):
            view = doc.bufferViews[image.bufferView]
            png = Image.open(io.BytesIO(blob[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]))
            assert png.size == (pw, ph), image.name
            checked.append(image.name)
    assert sorted(checked) == ["lightmap0_day", "lightmap0_night", "shadowmask0"]


def test_the_same_png_encodes_to_the_same_ktx2_bytes(ldr):
    doc = gl.GLTF2().load(str(ldr))
    png = _image_bytes(doc, _lightmap_texture(doc).source)
    assert ktx2.encode_ldr(png) == ktx2.encode_ldr(png)


def test_ktx2_hdr_is_uastc_hdr_with_zstd_beside_the_exr(hdr):
    doc = gl.GLTF2().load(str(hdr))
    names = {m.extras["lightbake"]["ktx2_hdr"] for m in doc.materials if "MOZ_lightmap" in (m.extensions or {})}
    assert names == {"h_lightmap0.ktx2"}
    assert (hdr.parent / "h_lightmap0.exr").is_file()  # kept: UASTC HDR is outside KHR_texture_basisu
    assert "KHR_texture_basisu" not in doc.extensionsUsed
    data = (hdr.parent / "h_lightmap0.ktx2").read_bytes()
    h = ktx2.header(data)
    assert data[:12] == ktx2.IDENTIFIER
    assert h["vk_format"] == ktx2.VK_FORMAT_UASTC_HDR_4x4 and h["color_model"] == ktx2.COLOR_MODEL_UASTC_HDR
    assert h["supercompression"] == ktx2.SUPERCOMPRESSION_ZSTD and h["transfer"] == 1  # linear
    report = json.loads(hdr.with_suffix(".report.json").read_text())
    assert report["lightmaps"][0]["ktx2"] == "h_lightmap0.ktx2"


def test_ktx2_hdr_decodes_to_the_exr_within_astc_hdrs_error(hdr):
    exr = read_exr(str(hdr.parent / "h_lightmap0.exr"))
    old = os.environ.get(ktx2.ENCODER_ENV)
    os.environ[ktx2.ENCODER_ENV] = str(ENCODER_PREFIX)
    try:
        decoded = ktx2.decode_hdr([hdr.parent / "h_lightmap0.ktx2"])[0]
    finally:
        os.environ.pop(ktx2.ENCODER_ENV) if old is None else os.environ.__setitem__(ktx2.ENCODER_ENV, old)
    assert decoded.shape == exr.shape
    scale = np.maximum(exr.max(2, keepdims=True), 1e-3 * exr.max())
    rel = np.abs(decoded - exr) / scale
    print(f"UASTC HDR against the EXR: mean {rel.mean():.4f}, p95 {np.percentile(rel, 95):.4f}, max {rel.max():.3f}")
    assert rel.mean() <= 0.03 and np.percentile(rel, 95) <= 0.10


def _refused(capsys, args, tmp_path):
    out = tmp_path / "r.glb"
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(out), *args, "--quality", "draft",
                 "--resolution", "16"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not list(tmp_path.iterdir())  # no partial output, not even the report
    return err


def test_ktx2_without_alktx2_is_refused_with_the_pip_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "alktx2", None)  # import alktx2 now raises ImportError
    err = _refused(capsys, ["--lightmap-format", "ktx2"], tmp_path)
    assert "pip install 'lightbake[ktx2]'" in err


def test_ktx2_hdr_without_ktx2_encoder_or_node_is_refused(tmp_path, capsys, monkeypatch):
    empty = tmp_path / "prefix"
    empty.mkdir()
    monkeypatch.setenv(ktx2.ENCODER_ENV, str(empty))
    out = tmp_path / "out"
    out.mkdir()
    err = _refused(capsys, ["--lightmap-format", "ktx2-hdr"], out)
    assert "ktx2-encoder" in err and "npm install" in err and str(empty) in err
    monkeypatch.setenv("PATH", str(empty))  # no node on it
    assert "Node.js" in _refused(capsys, ["--lightmap-format", "ktx2-hdr"], out)


def test_a_lightmap_beyond_half_floats_range_is_refused_for_ktx2_hdr(tmp_path):
    """UASTC HDR holds half floats (at most 65504): a brighter lightmap (here the Cornell box's
    times 10^6, about 1.4 x 10^6) is refused before anything is written, not clipped."""
    import dataclasses

    from lightbake import Settings, bake
    from lightbake.core.errors import OutputError
    from lightbake.io import export
    res = bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", Settings(quality="draft", resolution=16))
    bright = dataclasses.replace(res.lightmaps, images=[m * 1e6 for m in res.lightmaps.images])
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(OutputError, match="beyond what UASTC HDR holds"):
        export.export(res.scene, res.atlas, bright, out / "b.glb", "ktx2-hdr")
    assert not list(out.iterdir())


@pytest.mark.slow
def test_threejs_ktx2loader_reads_the_ktx2_as_a_compressed_texture_of_the_png(ldr, tmp_path):
    """three.js 0.170 (tests/threejs) in headless Chromium: GLTFLoader with KTX2Loader takes the
    KHR_texture_basisu source, transcodes it (SwiftShader offers ASTC) and its texels, drawn one a
    pixel, are the PNG's within the UASTC bound above (measured 0.4 levels RMS from alktx2's decode
    of the same file). The canvas shows the image upside down: glTF's textures are not flipped, and
    a plane's v runs up."""
    from PIL import Image
    threejs = HERE / "threejs" / "node_modules"
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    _need((threejs / "three").is_dir() and (threejs / "playwright-core").is_dir() and Path(chromium).exists(),
          "three.js and chromium (npm ci --prefix tests/threejs)")
    shot = tmp_path / "three.png"
    r = subprocess.run(["node", str(ENCODER_PREFIX / "three_ktx2.mjs"), str(ldr), str(shot), chromium],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["compressed"]  # the KTX2 was used, not the PNG fallback
    doc = gl.GLTF2().load(str(ldr))
    png = np.array(Image.open(io.BytesIO(_image_bytes(doc, _lightmap_texture(doc).source))).convert("RGB"))
    three = np.array(Image.open(shot).convert("RGB"))[::-1]
    assert three.shape == png.shape
    err = np.abs(three.astype(float) - png)
    print(f"three.js's KTX2 against the PNG: {np.sqrt((err ** 2).mean()):.2f} levels RMS")
    assert np.sqrt((err ** 2).mean()) <= 2.0 and np.percentile(err, 99) <= 6.0

"""EXT_meshopt_compression (io.meshopt_views): meshopt-compressed files load like their sources,
bake, and come out as valid uncompressed glTF; bad compressed views are a clear error.

The fixtures are fixtures/blender/*.glb (Blender 3.4 exports) rewritten by two third-party encoders:
- fixtures/gltf_transform/{cornell,materials}_meshopt.glb: gltf-transform 4.5.1, `meshopt IN OUT`
  (its defaults: KHR_mesh_quantization, positions on a 14-bit grid over each mesh, texture
  coordinates on 12 bits, OCTAHEDRAL normals in 4 bytes);
- fixtures/gltfpack/{cornell,materials}.glb: gltfpack 1.3, `-cc` (positions on a 14-bit grid over the
  whole scene, 8-bit OCTAHEDRAL normals, 12-bit texture coordinates; meshes merged, unused UVs dropped);
- fixtures/gltfpack/materials_float.glb: gltfpack 1.3, `-cc -vpf -vnf -vtf` (floats kept through
  the EXPONENTIAL filter).
Each has a fallback buffer with no data: without the decoder the file cannot be read.
"""

import importlib.util
import json
import struct
import subprocess
import sys

import numpy as np
import pygltflib as gl
import pytest
from scipy.spatial import cKDTree
from test_bake import _validate

from lightbake import fixtures
from lightbake.core.errors import InputError
from lightbake.core.settings import Settings
from lightbake.io import gltf_file, load, meshopt_views
from lightbake.run.bake import bake
from lightbake.stages import surface

# meshopt's wheels start at Python 3.11 (pyproject): on 3.10 these files are refused with a clear
# error, and these tests skip; from 3.11 a missing meshopt is a broken install, and they fail.
pytestmark = pytest.mark.skipif(sys.version_info < (3, 11) and importlib.util.find_spec("meshopt") is None,
                                reason="meshopt has no wheel for Python 3.10")

SOURCE = fixtures.HERE / "blender"
FILES = [(fixtures.HERE / "gltf_transform" / "cornell_meshopt.glb", "cornell.glb"),
         (fixtures.HERE / "gltf_transform" / "materials_meshopt.glb", "materials.glb"),
         (fixtures.HERE / "gltfpack" / "cornell.glb", "cornell.glb"),
         (fixtures.HERE / "gltfpack" / "materials.glb", "materials.glb"),
         (fixtures.HERE / "gltfpack" / "materials_float.glb", "materials.glb")]


def _paired(dec, src):
    """Each decoded triangle's source triangle (nearest centroid) and the corner rotation that
    lines their corners up (the encoders reorder vertices and triangles, and keep the winding)."""
    _, match = cKDTree(src.positions.mean(1)).query(dec.positions.mean(1))
    errs = np.array([np.abs(np.roll(dec.positions, r, axis=1) - src.positions[match]).max(axis=(1, 2))
                     for r in range(3)])
    best = errs.argmin(0)
    return match, (np.arange(3)[None, :] - best[:, None]) % 3, errs[best, np.arange(len(best))]


@pytest.mark.parametrize("path, source", FILES, ids=[f"{p.parent.name}/{p.name}" for p, _ in FILES])
def test_meshopt_files_load_like_their_uncompressed_sources(path, source):
    src = load.load(SOURCE / source, "blender-spec")
    dec = load.load(path, "blender-spec")
    assert len(dec.positions) == len(src.positions)
    match, corners, err = _paired(dec, src)
    assert len(set(match)) == len(match)
    # Positions lie on a 14-bit grid, over a mesh (gltf-transform) or the whole scene (gltfpack),
    # whose dequantisation (a node's scale and offset, or an accessor's) is stored in float32:
    # off by half a step, and by up to one with that rounding. The scene's extent bounds both grids.
    step = float(np.ptp(src.positions.reshape(-1, 3), 0).max()) / (2 ** 14 - 1)
    assert err.max() <= step * 1.0001, (err.max(), step)
    # The same surface on every triangle (gltfpack merges materials and meshes, so no names, and
    # writes the factors as float32).
    assert np.allclose(dec.materials.albedo[dec.material], src.materials.albedo[src.material[match]], atol=1e-6)
    assert np.allclose(dec.materials.emission[dec.material], src.materials.emission[src.material[match]], rtol=1e-6)
    assert np.allclose(dec.lights.intensity, src.lights.intensity, rtol=1e-6)
    assert np.allclose(dec.lights.position, src.lights.position, atol=1e-6)
    # Normals: 8-bit octahedral at worst, whose cells are under a degree wide.
    n_dec = np.take_along_axis(dec.normals, corners[:, :, None], axis=1)
    unit = lambda n: n / np.linalg.norm(n, axis=2, keepdims=True)  # noqa: E731
    assert np.einsum("ijk,ijk->ij", unit(n_dec), unit(src.normals[match])).min() > np.cos(np.radians(1.0))
    # Texture coordinates, through the textures: gltfpack stores them quantised with a
    # KHR_texture_transform that undoes the quantisation, so the albedo the bake reads at each
    # triangle's centroid is compared: within a level of the 8-bit textures (a 12-bit coordinate
    # step is a 64th of a texel of these textures, 16 and 64 texels wide; measured: under 1e-9).
    centre = np.full((len(match), 3), 1 / 3)
    a_dec = surface.Surface(dec).at(np.arange(len(match)), centre)[0]
    a_src = surface.Surface(src).at(match, centre)[0]
    assert np.abs(a_dec - a_src).max() <= 1 / 255
    note = [x for x in dec.skipped if x["what"].startswith("meshopt compression")]
    assert note and "uncompressed" in note[0]["reason"]
    for name in meshopt_views.EXTENSIONS:
        assert name not in (dec.document.extensionsUsed or []) + (dec.document.extensionsRequired or [])
    assert all(not (v.extensions or {}) for v in dec.document.bufferViews)


def test_a_meshopt_scene_bakes_to_valid_uncompressed_gltf(tmp_path):
    settings = Settings(quality="draft", resolution=64, light_units="blender-spec")
    res = bake(fixtures.HERE / "gltfpack" / "materials.glb", tmp_path / "m.glb", settings)
    ref = bake(SOURCE / "materials.glb", tmp_path / "s.glb", settings)
    assert res.report["triangles"] == ref.report["triangles"]  # gltfpack merged meshes: other charts
    doc = gl.GLTF2().load(str(tmp_path / "m.glb"))
    for name in meshopt_views.EXTENSIONS:
        assert name not in (doc.extensionsUsed or []) + (doc.extensionsRequired or [])
    assert len(doc.buffers) == 1 and not doc.buffers[0].extensions
    assert all(not (v.extensions or {}) for v in doc.bufferViews)
    assert all(p.attributes.TEXCOORD_1 is not None for m in doc.meshes for p in m.primitives)
    for r in _validate([tmp_path / "m.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, r["messages"][:5]
    assert any(x["what"].startswith("meshopt compression") for x in res.report["left_out"])


def _mutated(tmp_path, change) -> str:
    """gltfpack's Cornell box with change(json, bin) made to its chunks (pygltflib's writer would
    drop the fallback buffer, which has no bytes)."""
    data = (fixtures.HERE / "gltfpack" / "cornell.glb").read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    js = json.loads(data[20:20 + n])
    blob = bytearray(data[28 + n:])
    change(js, blob)
    text = json.dumps(js).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    out = (struct.pack("<III", 0x46546C67, 2, 28 + len(text) + len(blob)) + struct.pack("<II", len(text), 0x4E4F534A)
           + text + struct.pack("<II", len(blob), 0x004E4942) + bytes(blob))
    p = tmp_path / "bad.glb"
    p.write_bytes(out)
    return str(p)


def _compressed(js, mode="ATTRIBUTES"):
    """The extension object of the first view compressed in `mode`."""
    return next(v["extensions"]["EXT_meshopt_compression"] for v in js["bufferViews"]
                if v.get("extensions") and v["extensions"]["EXT_meshopt_compression"]["mode"] == mode)


def _corrupt_header(js, blob):
    """The first compressed vertex stream's header byte (its codec version) made unknown."""
    blob[_compressed(js).get("byteOffset", 0)] = 0x00


def _plain_view_on_fallback(js, blob):
    view = next(v for v in js["bufferViews"] if v.get("extensions"))
    del view["extensions"]


def _set(which="ATTRIBUTES", **values):
    """A change: `values` set in the extension of the first view compressed in mode `which`."""
    return lambda js, blob: _compressed(js, which).update(values)


BAD = {
    "buffer out of range": (_set(buffer=9), "/extensions/EXT_meshopt_compression/buffer is 9"),
    "fallback as source": (_set(buffer=1), "a fallback buffer with no data"),
    "range outside buffer": (_set(byteLength=10 ** 6), "lie outside /buffers/0"),
    "unknown mode": (_set(mode="POINTS"), "/mode is 'POINTS'"),
    "unknown filter": (_set(filter="COLOR"), "/filter is 'COLOR'"),
    "vertex stride": (_set(byteStride=6), "/byteStride is 6"),
    "index stride": (_set("TRIANGLES", byteStride=8), "/byteStride is 8"),
    "partial triangle": (_set("TRIANGLES", count=4), "/count is 4"),
    "count over the view": (_set(count=10 ** 5), "do not fit the view's byteLength"),
    "view far longer than its data": (lambda js, blob: next(v for v in js["bufferViews"] if v.get("extensions"))
                                      .update(byteLength=10 ** 12), "but its compressed data decode to"),
    "negative count": (_set(count=-1), "/count is -1"),
    "corrupt header": (_corrupt_header, "cannot be decoded"),
    "truncated stream": (_set(byteLength=5), "cannot be decoded"),
    "plain view on the fallback": (_plain_view_on_fallback, "a meshopt fallback buffer with no data"),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_meshopt_data_is_a_clear_error(tmp_path, case):
    change, words = BAD[case]
    p = _mutated(tmp_path, change)
    with pytest.raises(InputError) as e:
        load.load(p)
    assert p in str(e.value) and words in str(e.value), str(e.value)


def test_the_cli_refuses_a_corrupt_meshopt_stream_with_status_2_and_no_output(tmp_path):
    p = _mutated(tmp_path, _corrupt_header)
    out = tmp_path / "out" / "o.glb"
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", p, "-o", str(out)], capture_output=True, text=True,
                       cwd=fixtures.HERE.parent)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and p in r.stderr and "cannot be decoded" in r.stderr
    assert not out.exists() and not list(tmp_path.glob("out/*"))


def test_a_file_without_meshopt_reads_as_before():
    doc, views = gltf_file.read_gltf(SOURCE / "materials.glb")
    assert views == 0 and not meshopt_views.fallback_buffers(doc)
    assert not any(x["what"].startswith("meshopt") for x in load.load(SOURCE / "materials.glb").skipped)

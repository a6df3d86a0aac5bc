"""KHR_draco_mesh_compression (io.draco): Draco-compressed files load like their sources, bake,
and come out as valid uncompressed glTF; bad Draco data is a clear error.

fixtures/gltf_transform/*_draco.glb are fixtures/blender/*.glb (Blender 3.4 exports) compressed by a
third-party encoder, gltf-transform 4.5.1 (`gltf-transform draco IN OUT`, its defaults: edgebreaker, POSITION
quantised to 14 bits over each mesh's bounds, NORMAL to 10, TEXCOORD to 12);
materials_quantized_draco.glb went through `gltf-transform quantize` first (KHR_mesh_quantization: the
same 14 bits, stored as normalised integers, which Draco then keeps losslessly).
"""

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
from lightbake.io import draco, load
from lightbake.run.bake import bake

MADE = fixtures.HERE / "gltf_transform"
SOURCE = fixtures.HERE / "blender"
POSITION_BITS = 14


def _mesh_extents(doc: gl.GLTF2) -> np.ndarray:
    """Largest per-axis extent of each mesh's POSITION accessor (its quantisation volume)."""
    return np.array([max(np.subtract(doc.accessors[p.attributes.POSITION].max, doc.accessors[p.attributes.POSITION].min))
                     for m in doc.meshes for p in m.primitives])


@pytest.mark.parametrize("name, source", [("cornell_draco.glb", "cornell.glb"), ("materials_draco.glb", "materials.glb"),
                                          ("materials_quantized_draco.glb", "materials.glb")])
def test_draco_files_load_like_their_uncompressed_sources(name, source):
    src = load.load(SOURCE / source, "blender-spec")
    dec = load.load(MADE / name, "blender-spec")
    assert len(dec.positions) == len(src.positions)
    assert np.array_equal(np.bincount(dec.material, minlength=len(dec.materials.names)),
                          np.bincount(src.material, minlength=len(src.materials.names)))
    assert dec.materials.names == src.materials.names
    assert np.array_equal(dec.materials.albedo, src.materials.albedo)
    assert np.array_equal(dec.materials.emission, src.materials.emission)
    assert np.array_equal(dec.lights.intensity, src.lights.intensity)
    # Each coordinate is rounded to one of 2^14 levels over its mesh's extent: off by at most
    # half a level, times the node's scale (none above 1 in these files: the world extent bounds it).
    extents = _mesh_extents(gl.GLTF2().load(str(SOURCE / source)))
    step = extents.max() / (2 ** POSITION_BITS - 1)
    scale = max(1.0, float(np.ptp(src.positions.reshape(-1, 3), 0).max()) / extents.max())
    tol = 0.5 * step * scale * 1.0001
    # Draco reorders vertices and triangles: pair each decoded triangle with the source triangle
    # of the nearest centroid, then its corners under the best cyclic rotation (winding is kept).
    tree = cKDTree(src.positions.mean(1))
    dist, match = tree.query(dec.positions.mean(1))
    assert len(set(match)) == len(match)
    ref = src.positions[match]
    errs = np.array([np.abs(np.roll(dec.positions, r, axis=1) - ref).max(axis=(1, 2)) for r in range(3)])
    best = errs.argmin(0)
    err = errs[best, np.arange(len(best))]
    assert err.max() <= tol, (err.max(), tol)
    assert np.array_equal(dec.material, src.material[match])
    # Normals, on the same corners: 10-bit octahedral, under a degree from the source's.
    corners = (np.arange(3)[None, :] - best[:, None]) % 3
    n_dec = np.take_along_axis(dec.normals, corners[:, :, None], axis=1)
    unit = lambda n: n / np.linalg.norm(n, axis=2, keepdims=True)  # noqa: E731
    cos = np.einsum("ijk,ijk->ij", unit(n_dec), unit(src.normals[match]))
    assert cos.min() > np.cos(np.radians(1.0))
    note = [x for x in dec.skipped if x["what"].startswith("Draco compression")]
    assert note and "uncompressed" in note[0]["reason"]
    assert draco.EXTENSION not in (dec.document.extensionsUsed or [])
    assert draco.EXTENSION not in (dec.document.extensionsRequired or [])


def test_a_draco_scene_bakes_to_valid_uncompressed_gltf(tmp_path):
    settings = Settings(quality="draft", resolution=64, light_units="blender-spec")
    res = bake(MADE / "cornell_draco.glb", tmp_path / "d.glb", settings)
    ref = bake(SOURCE / "cornell.glb", tmp_path / "s.glb", settings)
    # Emitted power is emission x area: the same within the quantised areas (relative change of
    # an area at most ~ 2 x 2^-14 over each extent).
    assert res.report["energy"]["emitted"] == pytest.approx(ref.report["energy"]["emitted"], rel=4 * 2 ** -POSITION_BITS)
    assert res.report["lightmap_mean_luminance"] > 0 and np.isfinite(res.report["lightmap_mean_luminance"])
    doc = gl.GLTF2().load(str(tmp_path / "d.glb"))
    assert draco.EXTENSION not in (doc.extensionsUsed or []) and draco.EXTENSION not in (doc.extensionsRequired or [])
    for mesh in doc.meshes:
        for prim in mesh.primitives:
            assert draco.EXTENSION not in (prim.extensions or {})
            assert prim.attributes.TEXCOORD_1 is not None
            assert doc.accessors[prim.attributes.POSITION].bufferView is not None
    for r in _validate([tmp_path / "d.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]
    # The compressed streams are not carried into the output.
    assert (tmp_path / "d.glb").stat().st_size <= (tmp_path / "s.glb").stat().st_size * 1.05


def _mutated(tmp_path, change) -> str:
    doc = gl.GLTF2().load(str(MADE / "cornell_draco.glb"))
    change(doc)
    p = tmp_path / "bad.glb"
    doc.save_binary(str(p))
    return str(p)


def _ext(doc, mesh=0):
    return doc.meshes[mesh].primitives[0].extensions[draco.EXTENSION]


def _corrupt_stream(doc):
    view = doc.bufferViews[_ext(doc)["bufferView"]]
    blob = bytearray(doc.binary_blob())
    start = view.byteOffset or 0
    n = view.byteLength
    blob[start:start + n] = (bytes(range(7, 256)) * (n // 249 + 1))[:n]  # no Draco header, no stream
    doc.set_binary_blob(bytes(blob))


BAD = {
    "view out of range": (lambda d: _ext(d).update(bufferView=999), "/meshes/0/primitives/0/extensions/"
                          "KHR_draco_mesh_compression/bufferView is 999"),
    "attributes not a map": (lambda d: _ext(d).update(attributes=[0, 1]), "/attributes must map"),
    "no such Draco attribute": (lambda d: _ext(d)["attributes"].update(NORMAL=7), "no attribute with id 7"),
    "attribute the primitive lacks": (lambda d: _ext(d)["attributes"].update(COLOR_0=2),
                                      "the primitive has no COLOR_0 attribute"),
    "count that does not match": (lambda d: setattr(d.accessors[d.meshes[0].primitives[0].attributes.POSITION],
                                                    "count", 5), "the Draco data hold 4"),
    "corrupt stream": (_corrupt_stream, "cannot be decoded"),
    "lines": (lambda d: setattr(d.meshes[0].primitives[0], "mode", gl.LINES), "only triangles are compressed"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_draco_data_is_a_clear_error(tmp_path, case):
    change, message = BAD[case]
    p = _mutated(tmp_path, change)
    with pytest.raises(InputError) as e:
        load.load(p)
    assert str(p) in str(e.value) and message in str(e.value), str(e.value)


def test_the_cli_refuses_a_corrupt_draco_stream_with_status_2_and_no_output(tmp_path):
    p = _mutated(tmp_path, _corrupt_stream)
    out = tmp_path / "out" / "o.glb"
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", p, "-o", str(out), "--quality", "draft"],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and p in r.stderr and "cannot be decoded" in r.stderr
    assert not out.exists() and not list(tmp_path.glob("out/*"))


def test_a_file_without_draco_is_left_as_it_was():
    doc = gl.GLTF2().load(str(SOURCE / "cornell.glb"))
    before = doc.to_json(sort_keys=True)
    assert draco.decode(doc, SOURCE / "cornell.glb") == 0
    assert doc.to_json(sort_keys=True) == before


def test_a_blender_export_rewritten_by_another_tool_says_how_its_lights_were_read():
    """gltf-transform replaced the generator, so `auto` cannot know Blender wrote the numbers:
    the report says so, and how to read them as Blender's."""
    auto = load.load(MADE / "cornell_draco.glb")
    note = [x["reason"] for x in auto.skipped if x["what"] == "light units"]
    assert note and "glTF-Transform" in note[0] and "--light-units blender-spec" in note[0]
    assert "Blender's exporter v3.4.50 wrote the file" in [x["reason"] for x in load.load(SOURCE / "cornell.glb").skipped
                                                   if x["what"] == "light units"][0]
    chosen = load.load(MADE / "cornell_draco.glb", "blender-spec")
    assert "--light-units blender-spec" in [x["reason"] for x in chosen.skipped if x["what"] == "light units"][0]
    assert np.allclose(auto.lights.intensity, chosen.lights.intensity * 683.0)


def test_primitives_that_share_an_accessor_each_get_their_own_decoded_data(tmp_path):
    """Two Draco primitives naming the same POSITION and indices accessors (their declarations
    match): the second must not overwrite the first's decoded data."""
    doc = gl.GLTF2().load(str(MADE / "materials_draco.glb"))
    a, b = doc.meshes[0].primitives[0], doc.meshes[1].primitives[0]  # the 4 m floor, the 2 m grille
    assert doc.accessors[a.attributes.POSITION].count == doc.accessors[b.attributes.POSITION].count
    assert doc.accessors[a.attributes.POSITION].max != doc.accessors[b.attributes.POSITION].max
    b.attributes.POSITION, b.indices = a.attributes.POSITION, a.indices
    doc.save_binary(str(tmp_path / "shared.glb"))
    shared = load.load(tmp_path / "shared.glb", "blender-spec")
    plain = load.load(MADE / "materials_draco.glb", "blender-spec")
    np.testing.assert_array_equal(shared.positions, plain.positions)

"""gltfdoc's reader, copier and writers give what pygltflib's own give (GLTF2.from_json with
infer_missing, copy.deepcopy, gltf_to_json, save_to_bytes), object for object and byte for byte,
on every glTF file the tests have and on a document of awkward values, but for nodes' morph
weights, which pygltflib drops and gltfdoc keeps."""

import copy
import json
from pathlib import Path

import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.io import gltfdoc

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted(p for p in (ROOT / "fixtures").rglob("*") if p.suffix in (".glb", ".gltf"))

AWKWARD = {
    "asset": {"version": "2.0", "copyright": 7},  # no generator: pygltflib fills its own in
    "extensionsUsed": ["KHR_texture_transform", "X_unknown"],
    "extras": {"nested": {"empty": {}, "list": [], "none": None}, "n": 1},
    "scene": 0.0,
    "scenes": [{"nodes": [0, 1]}, {}],
    "nodes": [{"mesh": 0, "translation": [1, 2, 3], "weights": [0.5], "unknown": True, "name": ""},
              {"camera": 0, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "children": []}],
    "cameras": [{"type": "perspective", "perspective": {"yfov": 1, "znear": 0.1}}, {"type": "orthographic",
                 "orthographic": {"xmag": 1, "ymag": 1, "znear": 0, "zfar": 10}}],
    "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_2": 1, "_CUSTOM": 1, "NORMAL": None},
                                "targets": [{"POSITION": 1}], "mode": 4.0, "extras": None},
                               {"attributes": {"POSITION": 0}, "material": 0}],
                "weights": [1], "name": None}],
    "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1, 0.5, 0, True], "baseColorTexture":
                   {"index": 0, "extensions": {"KHR_texture_transform": {"scale": [2, 2]}}}}, "doubleSided": 1,
                   "emissiveFactor": [0, 0, 0], "alphaCutoff": 0}],
    "textures": [{"source": 0, "sampler": 0}], "samplers": [{"wrapS": 33071}],
    "images": [{"bufferView": 2, "mimeType": "image/png"}],
    "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3.0, "type": "VEC3", "min": [0, 0, 0],
                   "max": [1, 1, 0]},
                  {"componentType": 5126, "count": 3, "type": "VEC3", "sparse": {"count": 1, "indices":
                   {"bufferView": 1, "componentType": 5123}, "values": {"bufferView": 0}}}],
    "bufferViews": [{"buffer": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 2},
                    {"buffer": 0, "byteOffset": 40, "byteLength": 4, "extensions": {}}],
    "buffers": [{"byteLength": 44}],
    "animations": [{"channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
                    "samplers": [{"input": 0, "output": 0, "interpolation": "STEP"}]}],
    "skins": [{"joints": [1], "skeleton": 1}],
}


def _pygltflib(path: Path) -> gl.GLTF2:
    data = path.read_bytes()
    return gl.GLTF2.load_from_bytes(data) if data[:4] == b"glTF" else gl.GLTF2.gltf_from_json(data.decode())


def _json_of(path: Path) -> tuple[dict, bytes | None]:
    data = path.read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data), None
    n = int.from_bytes(data[12:16], "little")
    return json.loads(data[20:20 + n]), _pygltflib(path).binary_blob()


def _tree(doc) -> str:
    """Every object, field and value, types included (1 and 1.0 differ)."""
    return json.dumps(gl.gltf_asdict(doc), default=lambda o: f"<{type(o).__name__} {o!r}>", sort_keys=False)


def _same(a, b):
    assert _tree(a) == _tree(b)
    for ma, mb in zip(a.meshes, b.meshes):
        for pa, pb in zip(ma.primitives, mb.primitives):
            assert type(pa.attributes) is type(pb.attributes) and vars(pa.attributes) == vars(pb.attributes)
            assert [type(t) for t in pa.targets or []] == [type(t) for t in pb.targets or []]
    assert a.binary_blob() == b.binary_blob()


def _awkward_doc():
    doc = gl.GLTF2.from_json(json.dumps(AWKWARD), infer_missing=True)
    doc.set_binary_blob(bytes(range(44)))
    return doc


def test_the_files_are_there():
    assert len(FILES) >= 10


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_reading_copying_and_writing_match_pygltflib(path):
    ref = _pygltflib(path)
    js, blob = _json_of(path)
    doc = gltfdoc.document_from_json(js, blob)
    _same(doc, ref)
    _same(gltfdoc.copy_document(ref), copy.deepcopy(ref))
    assert gltfdoc.document_json(doc) == ref.gltf_to_json()
    assert gltfdoc.document_json(doc, compact=True) == ref.gltf_to_json(separators=(",", ":"), indent=None)
    assert gltfdoc.glb_bytes(doc) == b"".join(ref.save_to_bytes())


def test_awkward_values_are_coerced_and_dropped_as_pygltflib_does():
    ref = _awkward_doc()
    doc = gltfdoc.document_from_json(json.loads(json.dumps(AWKWARD)), bytes(range(44)))
    _same(doc, ref)
    assert doc.asset.generator == ref.asset.generator and doc.accessors[0].min == [0.0, 0.0, 0.0]
    assert doc.accessors[0].count == 3 and type(doc.accessors[0].count) is int and doc.scene == 0
    assert doc.meshes[0].primitives[0].attributes._CUSTOM == 1
    # Where it parts from pygltflib on purpose: a node's morph weights are kept (pygltflib drops
    # them, and an engine would then show the mesh's weights), as floats, and written back.
    assert doc.nodes[0].weights == [0.5] and not hasattr(ref.nodes[0], "weights")
    ours, theirs = json.loads(gltfdoc.document_json(doc)), json.loads(ref.gltf_to_json())
    assert ours["nodes"][0].pop("weights") == [0.5] and ours == theirs
    del doc.nodes[0].weights  # otherwise the same file, to the byte
    assert gltfdoc.document_json(doc) == ref.gltf_to_json()
    assert gltfdoc.glb_bytes(doc) == b"".join(ref.save_to_bytes())
    copied = gltfdoc.copy_document(ref)
    _same(copied, copy.deepcopy(ref))
    copied.meshes[0].primitives[0].attributes.POSITION = 99  # a copy, not a view
    copied.extras["nested"]["n2"] = 1
    assert ref.meshes[0].primitives[0].attributes.POSITION == 0 and "n2" not in ref.extras["nested"]


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_a_bake_writes_the_bytes_pygltflib_would(tmp_path, monkeypatch, suffix):
    """The export's own document, written by gltfdoc and, in a second bake, by pygltflib."""
    from lightbake.core.settings import Settings
    from lightbake.io import export
    from lightbake.run.bake import bake
    settings = Settings(quality="draft", resolution=32)
    src = fixtures.HERE / "blender" / "materials.glb"
    bake(src, tmp_path / "ours" / f"o{suffix}", settings)
    monkeypatch.setattr(export.gltfdoc, "glb_bytes", lambda doc: b"".join(doc.save_to_bytes()))
    monkeypatch.setattr(export.gltfdoc, "document_json", lambda doc, compact=False: doc.gltf_to_json())
    bake(src, tmp_path / "theirs" / f"o{suffix}", settings)
    names = sorted(p.name for p in (tmp_path / "ours").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "theirs").iterdir()) and f"o{suffix}" in names
    for name in names:
        if not name.endswith(".report.json"):  # the reports hold timings
            assert (tmp_path / "ours" / name).read_bytes() == (tmp_path / "theirs" / name).read_bytes(), name

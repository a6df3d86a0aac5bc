"""Writes a corpus of malformed and unsafe scene files, each with the words its error must contain.

    python tests/make_corpus.py OUT_DIR      # or used by tests/test_corpus.py

Every file is a small valid scene broken in one way. corpus(dir) returns
[(path, words the one-line error must contain)].
"""

from __future__ import annotations

import json
import os
import struct
import sys
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.fixtures import analytic


def _valid(path: Path) -> gl.GLTF2:
    analytic.two_squares(path, "parallel")
    return gl.GLTF2().load(str(path))


def _glb_parts(data: bytes):
    jlen = struct.unpack_from("<I", data, 12)[0]
    js = json.loads(data[20:20 + jlen])
    bin_chunk = data[20 + jlen + 8:]
    return js, bin_chunk


def _glb(js: dict, bin_chunk: bytes) -> bytes:
    j = json.dumps(js).encode()
    j += b" " * ((-len(j)) % 4)
    b = bin_chunk + b"\0" * ((-len(bin_chunk)) % 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j + struct.pack("<II", len(b), 0x004E4942) + b
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def corpus(d: Path) -> list:
    d.mkdir(parents=True, exist_ok=True)
    good = d / "_good.glb"
    _valid(good)
    raw = good.read_bytes()
    js, binc = _glb_parts(raw)
    out = []

    def glb(name, js_, bin_=binc, words=()):
        (d / name).write_bytes(_glb(js_, bin_))
        out.append((d / name, words))

    def edited(fn):
        j = json.loads(json.dumps(js))
        fn(j)
        return j

    (d / "empty.glb").write_bytes(b"")
    out.append((d / "empty.glb", ("empty file",)))
    (d / "truncated.glb").write_bytes(raw[: len(raw) // 2])
    out.append((d / "truncated.glb", ("GLB header says",)))
    (d / "bad_magic.glb").write_bytes(b"gLTF" + raw[4:])
    out.append((d / "bad_magic.glb", ("magic",)))
    (d / "bad_version.glb").write_bytes(raw[:4] + struct.pack("<I", 1) + raw[8:])
    out.append((d / "bad_version.glb", ("version 1",)))
    bad_chunk = bytearray(raw)
    struct.pack_into("<I", bad_chunk, 12, 10 ** 7)
    (d / "bad_chunk_length.glb").write_bytes(bytes(bad_chunk))
    out.append((d / "bad_chunk_length.glb", ("chunk",)))
    (d / "json_syntax.gltf").write_text('{"asset": {"version": "2.0"}, "meshes": [')
    out.append((d / "json_syntax.gltf", ("not valid JSON",)))
    glb("required_extension.glb", edited(lambda j: j.update(extensionsRequired=["KHR_texture_basisu"],
                                                            extensionsUsed=["KHR_texture_basisu"])),
        words=("/extensionsRequired", "KHR_texture_basisu"))
    glb("accessor_past_end.glb", edited(lambda j: j["accessors"][0].update(count=100000)),
        words=("/accessors/0",))
    glb("misaligned_offset.glb", edited(lambda j: j["accessors"][0].update(byteOffset=2)),
        words=("/accessors/0", "multiple"))
    glb("misaligned_stride.glb", edited(lambda j: j["bufferViews"][j["accessors"][0]["bufferView"]].update(byteStride=14)),
        words=("/accessors/0",))
    # indices out of range: point the first index accessor at a view holding large numbers
    big = np.full(6, 60000, np.uint16).tobytes()
    j = json.loads(json.dumps(js))
    j["bufferViews"].append({"buffer": 0, "byteOffset": len(binc), "byteLength": len(big)})
    idx = j["meshes"][0]["primitives"][0]["indices"]
    j["accessors"][idx].update(bufferView=len(j["bufferViews"]) - 1, byteOffset=0, count=6)
    j["buffers"][0]["byteLength"] = len(binc) + len(big)
    glb("index_out_of_range.glb", j, binc + big, ("/indices", "60000"))
    for name, value in (("nan_position.glb", np.nan), ("inf_position.glb", np.inf)):
        pos = js["accessors"][js["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
        view = js["bufferViews"][pos["bufferView"]]
        b = bytearray(binc)
        struct.pack_into("<f", b, view.get("byteOffset", 0) + pos.get("byteOffset", 0), value)
        glb(name, js, bytes(b), ("POSITION", "not finite"))
    glb("zero_triangles.glb", edited(lambda j: [p.update(mode=4) or j["accessors"][p["indices"]].update(count=0)
                                                for m in j["meshes"] for p in m["primitives"]]),
        words=("no triangles",))
    glb("no_meshes.glb", edited(lambda j: [n.pop("mesh", None) for n in j["nodes"]]), words=("no triangles",))
    glb("node_two_parents.glb", edited(lambda j: j["nodes"].extend([{"children": [0]}, {"children": [0]}])),
        words=("/nodes/0", "more than one node"))
    def short_uv(j):  # a second attribute with fewer elements than POSITION (found by tests/fuzz.py)
        prim = j["meshes"][0]["primitives"][0]
        acc = dict(j["accessors"][prim["attributes"]["POSITION"]], type="VEC2", count=1)
        acc.pop("min", None), acc.pop("max", None)
        j["accessors"].append(acc)
        prim["attributes"]["TEXCOORD_0"] = len(j["accessors"]) - 1
    glb("attribute_count.glb", edited(short_uv), words=("TEXCOORD_0", "1 elements", "POSITION has"))
    glb("empty_attributes.glb", edited(lambda j: j["meshes"][0]["primitives"][0].update(attributes={})),
        words=("/meshes/0/primitives/0/attributes", "empty"))  # found by tests/fuzz.py
    glb("huge_count.glb", edited(lambda j: j["accessors"][0].update(count=2 ** 31)), words=("count", "2147483648"))
    # an image that does not decode, used as a base colour texture
    junk = b"\x89PNG\r\n\x1a\n" + b"not really a png" * 4
    j = json.loads(json.dumps(js))
    j["bufferViews"].append({"buffer": 0, "byteOffset": len(binc), "byteLength": len(junk)})
    j["buffers"][0]["byteLength"] = len(binc) + len(junk) + ((-len(junk)) % 4)
    j["images"] = [{"bufferView": len(j["bufferViews"]) - 1, "mimeType": "image/png"}]
    j["textures"] = [{"source": 0}]
    j["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    glb("bad_image.glb", j, binc + junk, ("/images/0", "decode"))
    # Untrusted URIs, as .gltf with an external buffer
    sub = d / "asset"
    sub.mkdir(exist_ok=True)
    (d / "outside.bin").write_bytes(binc)
    (sub / "inside.bin").write_bytes(binc)
    for name, uri, words in (("uri_parent.gltf", "../outside.bin", ("leaves the asset's folder",)),
                             ("uri_absolute.gltf", str((d / "outside.bin").resolve()), ("absolute",)),
                             ("uri_network.gltf", "https://example.com/x.bin", ("https",)),
                             ("uri_link.gltf", "link.bin", ("leaves the asset's folder",))):
        jj = json.loads(json.dumps(js))
        jj["buffers"][0]["uri"] = uri
        (sub / name).write_text(json.dumps(jj))
        out.append((sub / name, words))
    link = sub / "link.bin"
    if not link.exists():
        os.symlink(d / "outside.bin", link)
    # OBJ: the error names the line
    square = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
    for name, text, words in (
            ("obj_bad_number.obj", "v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", (":2:", "'zero'")),
            ("obj_nan.obj", square + "v nan 0 0\nf 1 2 5\n", (":5:", "finite")),
            ("obj_short_vertex.obj", "v 0 0\n", (":1:", "needs 3")),
            ("obj_face_too_small.obj", square + "f 1 2 3\nf 1 2\n", (":6:", "3 corners")),
            ("obj_index_zero.obj", square + "f 0 1 2\n", (":5:", "index 0")),
            ("obj_index_past_end.obj", square + "f 1 2 9\n", (":5:", "index 9", "4 are defined")),
            ("obj_relative_past_start.obj", square + "f -1 -2 -5\n", (":5:", "index -5")),
            ("obj_index_not_int.obj", square + "f 1 2 3.5\n", (":5:", "'3.5'")),
            ("obj_binary.obj", "v 0 0 0\n\0\0\0", ("NUL",)),
            ("obj_mtllib_outside.obj", "mtllib ../outside.mtl\n" + square + "f 1 2 3\n", (":1:", "leaves")),
            ("obj_mtllib_absolute.obj", "mtllib /etc/passwd\n" + square + "f 1 2 3\n", (":1:", "absolute"))):
        (sub / name).write_text(text)
        out.append((sub / name, words))
    (sub / "maps.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd -s 1 1 1 ../../secret.png\n")
    (sub / "obj_texture_outside.obj").write_text("mtllib maps.mtl\n" + square + "usemtl m\nf 1 2 3\n")
    out.append((sub / "obj_texture_outside.obj", ("maps.mtl:3:", "leaves")))
    good.unlink()
    return out


if __name__ == "__main__":
    for p, words in corpus(Path(sys.argv[1])):
        print(p, words)

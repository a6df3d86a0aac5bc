"""Reading a GLB's JSON and its accessors into numpy arrays: only what the add-on needs to put a
bake's result back on Blender's objects (POSITION, NORMAL, TEXCOORD_n of triangle primitives in
the GLB's one binary buffer, as lightbake writes them). Pure Python and numpy: no bpy."""

from __future__ import annotations

import json
import struct

import numpy as np

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class GlbError(ValueError):
    """The file is not a GLB this reader can read; the message names the file."""


class Glb:
    """A GLB file: `doc` its JSON (a dict), `accessor(i)` an accessor as an (n, width) array."""

    def __init__(self, path):
        self.path = str(path)
        with open(path, "rb") as f:
            data = f.read()
        if len(data) < 20 or data[:4] != b"glTF":
            raise GlbError(f"{self.path}: not a GLB file")
        length = struct.unpack_from("<I", data, 12)[0]
        self.doc = json.loads(data[20:20 + length].decode("utf-8"))
        self.bin = b""
        at = 20 + length
        if at + 8 <= len(data):
            size, kind = struct.unpack_from("<II", data, at)
            if kind == 0x004E4942:  # "BIN\0"
                self.bin = data[at + 8:at + 8 + size]

    def accessor(self, index: int) -> np.ndarray:
        """(count, width) array of accessor `index` (normalised integers are scaled to [0, 1])."""
        acc = self.doc["accessors"][index]
        width = _WIDTH[acc["type"]]
        dtype = np.dtype(_COMPONENTS[acc["componentType"]])
        count = acc["count"]
        if "bufferView" not in acc:
            return np.zeros((count, width), dtype)
        view = self.doc["bufferViews"][acc["bufferView"]]
        if view.get("buffer", 0) != 0:
            raise GlbError(f"{self.path}: accessor {index} is not in the GLB's own buffer")
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride") or dtype.itemsize * width
        raw = np.frombuffer(self.bin, np.uint8, count=(count - 1) * stride + dtype.itemsize * width if count else 0,
                            offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, dtype.itemsize * width), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
        if acc.get("normalized") and dtype.kind in "iu":
            out = out.astype(np.float32) / np.iinfo(dtype).max
        return out

    def node_by_name(self) -> dict:
        """{node name: node index} of the nodes that place a mesh."""
        return {n.get("name"): i for i, n in enumerate(self.doc.get("nodes", [])) if "mesh" in n}

    def primitives(self, node: int) -> list:
        """The primitives of the mesh node `node` places, as dicts: position (n, 3), normal (n, 3)
        or None, uv0 (n, 2) or None, uv1 (n, 2) or None (float32, glTF's conventions: +Y up, uv
        origin at the top left), atlas (int, extras.lightbake.atlas, 0 if absent) and side ("front"
        unless extras.lightbake.side says "back")."""
        mesh = self.doc["meshes"][self.doc["nodes"][node]["mesh"]]
        out = []
        for prim in mesh.get("primitives", []):
            att = prim.get("attributes", {})
            lb = (prim.get("extras") or {}).get("lightbake") or {}

            def get(name):
                return self.accessor(att[name]).astype(np.float32) if name in att else None
            position = get("POSITION")
            if prim.get("mode", 4) != 4:  # not triangles: nothing to match
                continue
            indices = self.accessor(prim["indices"]).astype(np.int64).reshape(-1, 3) if "indices" in prim else \
                np.arange(len(position), dtype=np.int64).reshape(-1, 3)
            out.append({"position": position, "triangles": indices, "normal": get("NORMAL"), "uv0": get("TEXCOORD_0"),
                        "uv1": get("TEXCOORD_1"), "atlas": int(lb.get("atlas", 0)), "side": lb.get("side", "front"),
                        "material": prim.get("material")})
        return out

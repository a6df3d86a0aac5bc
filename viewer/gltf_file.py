"""The glTF file as the viewer reads it, its own way: the container (GLB chunks or a .gltf's text)
and the JSON read by attribute. Like viewer.scene, it imports nothing of the baker."""

from __future__ import annotations

from pathlib import Path


class GltfJson:
    """A glTF JSON object read by attribute, as the viewer reads the file: a property the file
    leaves out is None (the viewer applies glTF's defaults where it reads them); objects and
    arrays of objects are wrapped as they are reached; extensions, extras and morph targets stay
    the plain dicts they are in the file. pygltflib's reader (dataclasses_json) took 14 s for a
    file of 3,000 meshes."""

    __slots__ = ("_d", "_seen")
    _RAW = frozenset(("extensions", "extras", "targets"))

    def __init__(self, d: dict):
        self._d, self._seen = d, {}

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        seen = self._seen
        if name not in seen:
            v = self._d.get(name)
            seen[name] = v if name in self._RAW else wrap(v)
        return seen[name]

    def get(self, name, default=None):
        return self._d.get(name, default)


def wrap(v):
    if isinstance(v, dict):
        return GltfJson(v)
    if isinstance(v, list):
        return [wrap(x) for x in v]
    return v


def parse(path: Path) -> tuple[GltfJson, bytes | None]:
    """The file's JSON (wrapped) and its GLB binary chunk."""
    import json
    import struct
    data = path.read_bytes()
    blob = None
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise ValueError("truncated GLB header")
        offset, text = 12, None
        while offset + 8 <= len(data):
            n, kind = struct.unpack_from("<II", data, offset)
            chunk = data[offset + 8:offset + 8 + n]
            if kind == 0x4E4F534A and text is None:
                text = chunk
            elif kind == 0x004E4942:
                blob = chunk
            offset += 8 + n
        if text is None:
            raise ValueError("no JSON chunk")
    else:
        text = data
    js = json.loads(text.decode("utf-8"))
    if not isinstance(js, dict):
        raise ValueError("the JSON is not an object")
    for name in ARRAYS:  # glTF's top-level arrays default to empty
        js.setdefault(name, [])
    return GltfJson(js), blob


ARRAYS = ("accessors", "animations", "bufferViews", "buffers", "cameras", "extensionsRequired", "extensionsUsed",
           "images", "materials", "meshes", "nodes", "samplers", "scenes", "skins", "textures")

"""Appending data to a pygltflib document held as one binary blob.

The load stage turns OBJ/PLY into such a document, the export stage appends lightmap UVs,
images and materials to the source document, and fixtures/ builds its scenes with it: one
place writes accessors, so their alignment and min/max are right everywhere (glTF 2.0 spec,
3.6.2: min/max must match the data as written, in its component type).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import struct
import typing

import numpy as np
import pygltflib as gl

_COMPONENT = {
    np.dtype(np.int8): gl.BYTE,
    np.dtype(np.uint8): gl.UNSIGNED_BYTE,
    np.dtype(np.int16): gl.SHORT,
    np.dtype(np.uint16): gl.UNSIGNED_SHORT,
    np.dtype(np.uint32): gl.UNSIGNED_INT,
    np.dtype(np.float32): gl.FLOAT,
}
_TYPE = {1: gl.SCALAR, 2: gl.VEC2, 3: gl.VEC3, 4: gl.VEC4, 16: gl.MAT4}


def vertex_layout(a: np.ndarray) -> tuple[bytes, int | None]:
    """The bytes of vertex attribute values a (count, k) and the view's byteStride: tightly packed
    where an element is a multiple of 4 bytes (stride None), else each element padded to the next
    multiple of 4 (glTF 2.0, 3.6.2.4: vertex attribute elements start on 4-byte boundaries; e.g.
    KHR_mesh_quantization's SHORT VEC3 positions and normals)."""
    a = np.ascontiguousarray(a)
    elem = a.dtype.itemsize * a.shape[1]
    if elem % 4 == 0:
        return a.tobytes(), None
    stride = elem + (-elem % 4)
    padded = np.zeros((len(a), stride), np.uint8)
    padded[:, :elem] = a.view(np.uint8).reshape(len(a), elem)
    return padded.tobytes(), stride


class Blob:
    """The document's single binary buffer, grown by appending aligned views."""

    def __init__(self, doc: gl.GLTF2):
        self.doc = doc
        if not doc.buffers:
            doc.buffers.append(gl.Buffer(byteLength=0))
        if len(doc.buffers) != 1:
            raise ValueError("Blob needs a document with one buffer (convert_buffers first)")
        data = doc.binary_blob()
        self.parts = [bytes(data) if data else b""]
        self.size = len(self.parts[0])

    def add_view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        pad = (-self.size) % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        view = gl.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data), target=target,
                             byteStride=stride)
        self.parts.append(bytes(data))
        self.size += len(data)
        self.doc.bufferViews.append(view)
        return len(self.doc.bufferViews) - 1

    def add_accessor(self, array: np.ndarray, target: int | None = None, minmax: bool = False,
                     normalized: bool = False) -> int:
        """Append `array` ((count,) or (count, k), a glTF component dtype) as an accessor."""
        a = np.ascontiguousarray(array)
        if a.dtype not in _COMPONENT:
            raise TypeError(f"no glTF component type for {a.dtype}")
        k = 1 if a.ndim == 1 else a.shape[1]
        data, stride = vertex_layout(a.reshape(len(a), k)) if target == gl.ARRAY_BUFFER else (a.tobytes(), None)
        view = self.add_view(data, target=target, stride=stride)
        acc = gl.Accessor(bufferView=view, byteOffset=0, componentType=_COMPONENT[a.dtype],
                          count=int(a.shape[0]), type=_TYPE[k], normalized=True if normalized else None)
        if minmax and len(a):
            flat = a.reshape(len(a), k)
            cast = float if a.dtype == np.float32 else int
            acc.min = [cast(v) for v in flat.min(0)]
            acc.max = [cast(v) for v in flat.max(0)]
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1

    def finish(self) -> gl.GLTF2:
        blob = b"".join(self.parts)
        pad = (-len(blob)) % 4
        blob += b"\0" * pad
        self.doc.buffers[0].byteLength = len(blob)
        self.doc.buffers[0].uri = None
        self.doc.set_binary_blob(blob)
        return self.doc


def new_document() -> gl.GLTF2:
    doc = gl.GLTF2(asset=gl.Asset(version="2.0", generator="lightbake"))
    doc.scenes.append(gl.Scene(nodes=[]))
    doc.scene = 0
    return doc


def add_material(doc: gl.GLTF2, name: str, base_color=(0.8, 0.8, 0.8, 1.0), emissive=(0.0, 0.0, 0.0),
                 emissive_strength: float | None = None, double_sided: bool = False,
                 base_color_texture: int | None = None) -> int:
    """Append a metallic-roughness material (metallic 0, roughness 1: a diffuse surface)."""
    pbr = gl.PbrMetallicRoughness(baseColorFactor=[float(c) for c in base_color], metallicFactor=0.0,
                                  roughnessFactor=1.0)
    if base_color_texture is not None:
        pbr.baseColorTexture = gl.TextureInfo(index=base_color_texture)
    m = gl.Material(name=name, pbrMetallicRoughness=pbr, emissiveFactor=[float(c) for c in emissive],
                    doubleSided=double_sided, alphaCutoff=None)
    if emissive_strength is not None and emissive_strength != 1.0:
        m.extensions = {"KHR_materials_emissive_strength": {"emissiveStrength": float(emissive_strength)}}
        use_extension(doc, "KHR_materials_emissive_strength")
    doc.materials.append(m)
    return len(doc.materials) - 1


def add_mesh(blob: Blob, name: str, positions: np.ndarray, indices: np.ndarray, material: int | None,
             normals: np.ndarray | None = None, uv0: np.ndarray | None = None) -> int:
    """Append a one-primitive TRIANGLES mesh. positions (v, 3), indices (t, 3), normals (v, 3),
    uv0 (v, 2); stored float32 and uint16/uint32 indices."""
    doc = blob.doc
    attrs = gl.Attributes(POSITION=blob.add_accessor(np.asarray(positions, np.float32), gl.ARRAY_BUFFER, minmax=True))
    if normals is not None:
        n = np.asarray(normals, np.float64)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        attrs.NORMAL = blob.add_accessor(n.astype(np.float32), gl.ARRAY_BUFFER)
    if uv0 is not None:
        attrs.TEXCOORD_0 = blob.add_accessor(np.asarray(uv0, np.float32), gl.ARRAY_BUFFER)
    idx = np.asarray(indices).reshape(-1)
    idx = idx.astype(np.uint16 if len(positions) < 65535 else np.uint32)
    prim = gl.Primitive(attributes=attrs, indices=blob.add_accessor(idx, gl.ELEMENT_ARRAY_BUFFER, minmax=True),
                        material=material, mode=gl.TRIANGLES)
    doc.meshes.append(gl.Mesh(name=name, primitives=[prim]))
    return len(doc.meshes) - 1


def add_node(doc: gl.GLTF2, name: str, mesh: int | None = None, translation=None, rotation=None, scale=None,
             matrix=None, camera: int | None = None, extensions: dict | None = None, root: bool = True) -> int:
    node = gl.Node(name=name, mesh=mesh, camera=camera)
    if translation is not None:
        node.translation = [float(v) for v in translation]
    if rotation is not None:
        node.rotation = [float(v) for v in rotation]
    if scale is not None:
        node.scale = [float(v) for v in scale]
    if matrix is not None:
        node.matrix = [float(v) for v in np.asarray(matrix, np.float64).T.reshape(-1)]  # column-major
    if extensions:
        node.extensions = extensions
    doc.nodes.append(node)
    idx = len(doc.nodes) - 1
    if root:
        doc.scenes[doc.scene or 0].nodes.append(idx)
    return idx


def use_extension(doc: gl.GLTF2, name: str, required: bool = False) -> None:
    if name not in doc.extensionsUsed:
        doc.extensionsUsed.append(name)
    if required and name not in doc.extensionsRequired:
        doc.extensionsRequired.append(name)


def add_png_image(blob: Blob, png: bytes, name: str) -> int:
    """Append a PNG as an image in the binary buffer and a texture using it; returns the texture."""
    doc = blob.doc
    view = blob.add_view(png)
    doc.images.append(gl.Image(bufferView=view, mimeType="image/png", name=name))
    # A clamping sampler of our own: the source's samplers may repeat, a lightmap must clamp.
    clamp = dict(magFilter=gl.LINEAR, minFilter=gl.LINEAR, wrapS=gl.CLAMP_TO_EDGE, wrapT=gl.CLAMP_TO_EDGE)
    found = [i for i, s in enumerate(doc.samplers)
             if all(getattr(s, k) == v for k, v in clamp.items())]
    if found:
        sampler = found[0]
    else:
        doc.samplers.append(gl.Sampler(**clamp))
        sampler = len(doc.samplers) - 1
    doc.textures.append(gl.Texture(source=len(doc.images) - 1, sampler=sampler, name=name))
    return len(doc.textures) - 1


def quaternion_y(degrees: float) -> list:
    """Rotation about +Y as a glTF quaternion (x, y, z, w)."""
    h = np.radians(degrees) / 2
    return [0.0, float(np.sin(h)), 0.0, float(np.cos(h))]


# Extensions whose data live in buffer views that pruning cannot see: leave such files unpruned.
# (EXT_texture_webp is not one: its images are /images entries, whose views pruning keeps.)
_OPAQUE_VIEW_EXTENSIONS = {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "EXT_mesh_gpu_instancing",
                           "KHR_texture_basisu", "MSFT_texture_dds"}


def attribute_items(attrs):
    """(name, accessor) pairs of a primitive's attributes or morph target (object or dict)."""
    items = attrs.items() if isinstance(attrs, dict) else vars(attrs).items()
    return [(k, v) for k, v in items if isinstance(v, int) and not isinstance(v, bool)]


def prune(doc: gl.GLTF2) -> gl.GLTF2:
    """Drop accessors and buffer views that nothing uses and compact the binary blob.

    The document must hold one buffer as a binary blob. Files using extensions that reference
    buffer views in ways not walked here are returned unchanged."""
    if set(doc.extensionsUsed or []) & _OPAQUE_VIEW_EXTENSIONS:
        return doc
    used_acc = set()

    def use(a):
        if a is not None:
            used_acc.add(a)
    for mesh in doc.meshes:
        for prim in mesh.primitives:
            for _, a in attribute_items(prim.attributes):
                use(a)
            use(prim.indices)
            for target in prim.targets or []:
                for _, a in attribute_items(target):
                    use(a)
    for skin in doc.skins:
        use(skin.inverseBindMatrices)
    for anim in doc.animations:
        for s in anim.samplers:
            use(s.input), use(s.output)
    acc_map = {old: new for new, old in enumerate(sorted(used_acc))}
    used_views = set()
    for old in acc_map:
        acc = doc.accessors[old]
        if acc.bufferView is not None:
            used_views.add(acc.bufferView)
        if acc.sparse is not None:
            used_views.add(acc.sparse.indices.bufferView)
            used_views.add(acc.sparse.values.bufferView)
    for img in doc.images:
        if img.bufferView is not None:
            used_views.add(img.bufferView)
    view_map = {old: new for new, old in enumerate(sorted(used_views))}
    blob = doc.binary_blob() or b""
    parts, size, views = [], 0, []
    for old in sorted(used_views):
        v = doc.bufferViews[old]
        pad = (-size) % 4
        parts.append(b"\0" * pad)
        size += pad
        data = blob[(v.byteOffset or 0):(v.byteOffset or 0) + v.byteLength]
        parts.append(data)
        views.append(gl.BufferView(buffer=0, byteOffset=size, byteLength=v.byteLength, byteStride=v.byteStride,
                                   target=v.target, name=v.name, extensions=v.extensions, extras=v.extras))
        size += len(data)
    accessors = []
    for old in sorted(used_acc):
        acc = doc.accessors[old]
        if acc.bufferView is not None:
            acc.bufferView = view_map[acc.bufferView]
        if acc.sparse is not None:
            acc.sparse.indices.bufferView = view_map[acc.sparse.indices.bufferView]
            acc.sparse.values.bufferView = view_map[acc.sparse.values.bufferView]
        accessors.append(acc)
    for mesh in doc.meshes:
        for prim in mesh.primitives:
            _remap_attributes(prim.attributes, acc_map)
            if prim.indices is not None:
                prim.indices = acc_map[prim.indices]
            for target in prim.targets or []:
                _remap_attributes(target, acc_map)
    for skin in doc.skins:
        if skin.inverseBindMatrices is not None:
            skin.inverseBindMatrices = acc_map[skin.inverseBindMatrices]
    for anim in doc.animations:
        for s in anim.samplers:
            s.input, s.output = acc_map[s.input], acc_map[s.output]
    for img in doc.images:
        if img.bufferView is not None:
            img.bufferView = view_map[img.bufferView]
    doc.accessors, doc.bufferViews = accessors, views
    joined = b"".join(parts)
    joined += b"\0" * ((-len(joined)) % 4)
    doc.buffers = [gl.Buffer(byteLength=len(joined))] if joined else []
    doc.set_binary_blob(joined)
    return doc


def _remap_attributes(attrs, acc_map):
    for name, a in attribute_items(attrs):
        if isinstance(attrs, dict):
            attrs[name] = acc_map[a]
        else:
            setattr(attrs, name, acc_map[a])


# ---------------------------------------------------------------------------------------------
# pygltflib's documents, read, copied and written without dataclasses_json, which spends about a
# millisecond on each object (its type introspection runs per object): a scene of 3,000 small
# meshes took 14 s to read and 4 s to write. Each function gives what pygltflib's own does, to
# the object and the byte (tests/test_gltfdoc.py compares them on every file the tests have).

_PRIMITIVES = (int, float, str, bool)
_PLANS: dict = {}


def _plan(cls) -> tuple:
    """(field name, kind, type argument, default, default factory) of each init field of a
    pygltflib dataclass, from its type hints, once per class."""
    plan = _PLANS.get(cls)
    if plan is None:
        hints = typing.get_type_hints(cls)
        rows = []
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            t = hints[f.name]
            args = [a for a in typing.get_args(t) if a is not type(None)]
            base = args[0] if typing.get_origin(t) is typing.Union and len(args) == 1 else t
            origin = typing.get_origin(base)
            item = (typing.get_args(base) or (None,))[0]
            if dataclasses.is_dataclass(base):
                kind, arg = "object", base
            elif origin is list and dataclasses.is_dataclass(item):
                kind, arg = "objects", item
            elif origin is list and item in _PRIMITIVES:
                kind, arg = "values", item
            elif origin is list:
                kind, arg = "list", None  # Primitive.targets: dicts, as pygltflib leaves them
            elif origin is dict:
                kind, arg = "dict", None
            elif base in _PRIMITIVES:
                kind, arg = "value", base
            else:
                kind, arg = "as is", None  # Primitive.attributes (made Attributes below), Any
            rows.append((f.name, kind, arg, f.default, f.default_factory))
        plan = _PLANS[cls] = tuple(rows)
    return plan


def _decode(cls, kvs):
    """dataclasses_json's _decode_dataclass(cls, kvs, infer_missing=True) for pygltflib's types:
    missing fields take their defaults (else None), unknown keys are dropped, int, float, str and
    bool values are coerced to the field's type (1 in a float list becomes 1.0)."""
    if isinstance(kvs, cls):
        return kvs
    if kvs is None:
        kvs = {}
    init = {}
    for name, kind, arg, default, factory in _plan(cls):
        if name in kvs:
            v = kvs[name]
        elif default is not dataclasses.MISSING:
            v = default
        elif factory is not dataclasses.MISSING:
            v = factory()
        else:
            v = None
        if v is not None:
            if kind == "object":
                v = _decode(arg, v)
            elif kind == "value":
                v = v if isinstance(v, arg) else arg(v)
            elif kind == "values":
                v = [x if isinstance(x, arg) else arg(x) for x in v]
            elif kind == "objects":
                v = [_decode(arg, x) for x in v]
            elif kind == "dict":
                v = {str(k): x for k, x in v.items()}
            elif kind == "list":
                v = list(v)
        init[name] = v
    return cls(**init)


def document_from_json(js: dict, blob: bytes | None = None) -> gl.GLTF2:
    """GLTF2.from_json(text, infer_missing=True) of the parsed JSON js (what load_from_bytes and
    gltf_from_json make), with blob as its binary chunk, and nodes' morph weights kept."""
    doc = _decode(gl.GLTF2, js)
    for mesh in doc.meshes:
        for prim in mesh.primitives:
            if prim.attributes and isinstance(prim.attributes, dict):
                prim.attributes = gl.Attributes(**prim.attributes)
    # Where this parts from pygltflib: its Node has no `weights` (a node's morph weights, which
    # override its mesh's), and dropped them; they are kept, as a float list, and written back.
    for node, raw in zip(doc.nodes, js.get("nodes") or []):
        if isinstance(raw, dict) and isinstance(raw.get("weights"), list):
            node.weights = [float(w) for w in raw["weights"]]
    if blob is not None:
        doc.set_binary_blob(blob)
    return doc


_IMMUTABLE = (int, float, str, bool, bytes, type(None))


def copy_document(obj):
    """copy.deepcopy of a pygltflib document (or any part of one): every dataclass, Attributes,
    list and dict copied, scalars and the binary blob shared."""
    t = type(obj)
    if t in _IMMUTABLE:
        return obj
    if t is list:
        return [copy_document(x) for x in obj]
    if t is dict:
        return {k: copy_document(v) for k, v in obj.items()}
    if t is tuple:
        return tuple(copy_document(x) for x in obj)
    if t is gl.Attributes or dataclasses.is_dataclass(obj):
        new = object.__new__(t)
        new.__dict__.update({k: copy_document(v) for k, v in obj.__dict__.items()})
        return new
    return copy.deepcopy(obj)


_FIELD_NAMES: dict = {}


def _as_dict(obj):
    """pygltflib's gltf_asdict: dataclasses as dicts of all their fields in order, Attributes as
    their __dict__, containers copied."""
    t = type(obj)
    if t in _IMMUTABLE:
        return obj
    if t is gl.Attributes:
        return {k: _as_dict(v) for k, v in obj.__dict__.items()}
    names = _FIELD_NAMES.get(t)
    if names is None and dataclasses.is_dataclass(obj):
        names = _FIELD_NAMES[t] = tuple(f.name for f in dataclasses.fields(obj))
    if names is not None:
        out = {n: _as_dict(getattr(obj, n)) for n in names}
        if t is gl.Node and "weights" in obj.__dict__:  # kept by document_from_json
            out["weights"] = list(obj.__dict__["weights"])
        return out
    if t is list or t is tuple:
        return t(_as_dict(v) for v in obj)
    if t is dict:
        return {_as_dict(k): _as_dict(v) for k, v in obj.items()}
    return copy.deepcopy(obj)


def document_json(doc: gl.GLTF2, compact: bool = False) -> str:
    """doc.gltf_to_json(): indented as save_json writes it, or compact as in a GLB."""
    return _dumps(gl.delete_empty_keys(_as_dict(doc)), compact)


def _dumps(data, compact: bool) -> str:
    return json.dumps(data, default=gl.json_serial, allow_nan=False, skipkeys=True,
                      indent=None if compact else "  ", separators=(",", ":") if compact else None)


def glb_bytes(doc: gl.GLTF2) -> bytes:
    """The GLB that doc.save_binary writes, byte for byte, for a document whose buffers are its
    binary blob (every buffer without a uri): the buffer views' bytes packed in order, each padded
    to the chunk alignment, one buffer."""
    if any(b.uri is not None for b in doc.buffers):
        return b"".join(doc.save_to_bytes())
    align = doc.required_alignment()
    blob = doc.binary_blob() or b""
    data = _as_dict(doc)
    parts, offset = [], 0
    for view in data["bufferViews"]:
        start, length = view["byteOffset"] or 0, view["byteLength"]
        parts.append(blob[start:start + length])
        pad = -length % align
        parts.append(b"\0" * pad)
        view["byteOffset"], view["buffer"] = offset, 0
        offset += length + pad
    bin_chunk = b"".join(parts)
    data["buffers"] = [_as_dict(gl.Buffer(byteLength=len(bin_chunk)))]
    text = _dumps(gl.delete_empty_keys(data), True).encode("utf-8")
    text += b" " * (-(12 + len(text)) % align)
    return b"".join([b"glTF", struct.pack("<II", 2, 12 + 16 + len(text) + len(bin_chunk)),
                     struct.pack("<I", len(text)), b"JSON", text, struct.pack("<I", len(bin_chunk)), b"BIN\x00",
                     bin_chunk])

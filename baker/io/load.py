"""Stage load: a scene file -> Scene (world-space triangles, materials, lights, cameras).

glTF 2.0 (.gltf with external or data: buffers, .glb) is read through pygltflib, with every
accessor bounds-checked before it is viewed. OBJ (with MTL) and PLY are read by trimesh and turned
(OBJ after objcheck has checked it line by line) into an in-memory glTF document first, so that every later stage, the export included, sees one
kind of source.

Albedo is the diffuse reflectance glTF's metallic-roughness model gives:
baseColorFactor x mean(baseColorTexture, decoded from sRGB) x (1 - metallicFactor). The texture
is averaged over all its pixels (not per patch footprint). Emission is emissiveFactor x
KHR_materials_emissive_strength x mean(emissiveTexture). Punctual light intensities are read as
the file states them (candela, lux: the lightmap is then in the photometric units of emissive
strength, nits), except in files Blender's exporter wrote, whose lights are converted back to
Blender's units so that the bake is as bright as Cycles (light_convention, README "Units").
"""

from __future__ import annotations

import base64
import io
import json
import logging
import os
import struct
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core import tolerances
from lightbake.core.colour import levels, mean_rgb8
from lightbake.core.data import DIRECTIONAL, POINT, SPOT, SPOT_BLENDER, SPOT_GLTF, Instances, Lights, Materials, Scene
from lightbake.core.errors import InputError
from lightbake.core.transforms import parent_from_node
from lightbake.io import draco, gltfcheck, gltfdoc, meshopt_views, objcheck

log = logging.getLogger(__name__)
STAGE = "load"

SUPPORTED_EXTENSIONS = {
    "KHR_lights_punctual",
    "KHR_materials_emissive_strength",
    "KHR_mesh_quantization",  # only widens the component types, which are all read
    "KHR_materials_unlit",
    "KHR_node_visibility",
    "KHR_texture_transform",
    "EXT_lights_image_based",  # its irradiance coefficients light the bake; the cube maps are not read
    "KHR_materials_transmission",
    "MOZ_lightmap",
    "EXT_mesh_gpu_instancing",  # each instance made a node of its own (_expand_gpu_instances)
    "KHR_draco_mesh_compression",  # decoded into plain accessors (io.draco); the output is uncompressed
    "EXT_meshopt_compression",  # decoded into plain buffer views (io.meshopt_views); the output is uncompressed
    "KHR_meshopt_compression",
    "EXT_texture_webp",  # WebP images, decoded by Pillow (texture_image)
}
_COMPONENTS = {gl.BYTE: "<i1", gl.UNSIGNED_BYTE: "<u1", gl.SHORT: "<i2", gl.UNSIGNED_SHORT: "<u2",
               gl.UNSIGNED_INT: "<u4", gl.FLOAT: "<f4"}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE = {"<i1": lambda a: np.maximum(a / 127.0, -1.0), "<u1": lambda a: a / 255.0,
              "<i2": lambda a: np.maximum(a / 32767.0, -1.0), "<u2": lambda a: a / 65535.0,
              "<u4": lambda a: a / 4294967295.0}
MAX_COUNT = 1 << 28  # elements in one accessor; anything larger is refused before allocation


LIGHT_UNITS = ("auto", "gltf", "blender-spec", "blender-compat", "blender-raw")
BLENDER_GENERATOR = "Khronos glTF Blender I/O"
# What Blender 3.4's exporter does to a light of P watts (point, spot) or S W/m^2 (sun), measured
# against Cycles (benchmarks/light_units.py): Cycles shows a point light as radiant intensity
# P / (4 pi) and a sun as irradiance S, in the units of emission strength. The exporter writes
# SPEC: 683 P / (4 pi) cd, 683 S lx; COMPAT: P / (4 pi), S; RAW: P, S. Emission strength is
# exported unchanged in every mode. Factors from the file's number to Cycles' units:
_BLENDER_FACTORS = {  # mode: (point and spot, directional)
    "blender-spec": (1 / 683.0, 1 / 683.0),
    "blender-compat": (1.0, 1.0),
    "blender-raw": (1 / (4 * np.pi), 1.0),
}


def light_convention(doc: gl.GLTF2, light_units: str) -> str:
    """The convention to read lights with: 'auto' is blender-spec (the exporter's default) for a
    file Blender's exporter wrote, gltf (as stated: candela, lux, nits) otherwise."""
    if light_units not in LIGHT_UNITS:
        raise InputError(STAGE, f"light units must be one of {', '.join(LIGHT_UNITS)}, not {light_units!r}")
    if light_units != "auto":
        return light_units
    gen = (doc.asset.generator or "") if doc.asset else ""
    return "blender-spec" if gen.startswith(BLENDER_GENERATOR) else "gltf"


def load(path: str | os.PathLike, light_units: str = "auto") -> Scene:
    """Read a .glb, .gltf, .obj or .ply file into a Scene. light_units: see light_convention."""
    path = Path(path)
    if not path.is_file():
        raise InputError(STAGE, f"{path}: no such file")
    suffix = path.suffix.lower()
    views = 0
    if suffix in (".glb", ".gltf"):
        doc, views = _read_gltf(path)
    elif suffix in (".obj", ".ply"):
        if suffix == ".obj":
            objcheck.check_obj(path)
        doc = _document_from_trimesh(path)
    else:
        raise InputError(STAGE, f"{path}: unsupported file type {suffix!r} (use .glb, .gltf, .obj or .ply)")
    return scene_from_document(doc, path, light_units, meshopt_views=views)


# ---------------------------------------------------------------------------------------------
# glTF reading

def _read_gltf(path: Path) -> tuple[gl.GLTF2, int]:
    """The document, its buffers merged into one blob, and how many meshopt-compressed buffer
    views were decoded on the way."""
    data = path.read_bytes()
    if not data:
        raise InputError(STAGE, f"{path}: empty file")
    try:
        blob = None
        if data[:4] == b"glTF":
            text, blob = _check_glb_header(path, data)
        elif path.suffix.lower() == ".glb":
            raise InputError(STAGE, f"{path}: not a GLB file (magic {data[:4]!r}, expected b'glTF')")
        else:
            text = data
        try:
            js = json.loads(text.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as e:
            raise InputError(STAGE, f"{path}: not valid JSON ({e})") from None
        gltfcheck.check(js, path)
        doc = gltfdoc.document_from_json(js, blob)  # what pygltflib's loaders make, without their cost
    except InputError:
        raise
    except Exception as e:  # pygltflib raises bare exceptions of many kinds on malformed files
        raise InputError(STAGE, f"{path}: cannot parse glTF ({type(e).__name__}: {e})") from None
    if doc.asset is None or not str(doc.asset.version or "").startswith("2"):
        version = None if doc.asset is None else doc.asset.version
        raise InputError(STAGE, f"{path}: /asset/version is {version!r}, only glTF 2.0 is supported")
    unsupported = [e for e in (doc.extensionsRequired or []) if e not in SUPPORTED_EXTENSIONS]
    if unsupported:
        raise InputError(STAGE, f"{path}: /extensionsRequired lists {', '.join(unsupported)}, which lightbake "
                                "does not support")
    return doc, _resolve_buffers(doc, path, data)


def _check_glb_header(path: Path, data: bytes) -> tuple[bytes, bytes | None]:
    """Check the GLB framing; return the JSON chunk and the BIN chunk (the last one, as pygltflib
    takes it; None without one)."""
    if len(data) < 20:
        raise InputError(STAGE, f"{path}: truncated GLB ({len(data)} bytes, header needs 20)")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if version != 2:
        raise InputError(STAGE, f"{path}: GLB version {version}, only 2 is supported")
    if length != len(data):
        raise InputError(STAGE, f"{path}: GLB header says {length} bytes, file has {len(data)}")
    offset = 12
    json_chunk = bin_chunk = None
    while offset < len(data):
        if offset + 8 > len(data):
            raise InputError(STAGE, f"{path}: GLB chunk header at byte {offset} is truncated")
        clen, ctype = struct.unpack_from("<II", data, offset)
        if offset + 8 + clen > len(data):
            raise InputError(STAGE, f"{path}: GLB chunk at byte {offset} claims {clen} bytes, "
                                    f"only {len(data) - offset - 8} remain")
        if offset == 12:
            if ctype != 0x4E4F534A:
                raise InputError(STAGE, f"{path}: the first GLB chunk is of type {ctype:#x}, not JSON")
            json_chunk = data[20:20 + clen]
        elif ctype == 0x004E4942:  # BIN
            bin_chunk = data[offset + 8:offset + 8 + clen]
        offset += 8 + clen
    if json_chunk is None:
        raise InputError(STAGE, f"{path}: GLB has no JSON chunk")
    return json_chunk, bin_chunk


def _resolve_buffers(doc: gl.GLTF2, path: Path, data: bytes) -> int:
    """Give every buffer its bytes (GLB chunk, data: URI or a file beside the asset), decode
    meshopt-compressed buffer views (io.meshopt_views) and merge them into one binary blob, so
    that accessor reads and the export index one array. Returns how many views were decoded."""
    blobs = []
    glb = doc.binary_blob() if data[:4] == b"glTF" else None
    fallbacks = meshopt_views.fallback_buffers(doc)
    for i, buf in enumerate(doc.buffers):
        where = f"{path}: /buffers/{i}"
        if i in fallbacks:  # what a loader without the decoder would read: not needed, and seldom there
            blobs.append(b"")
            continue
        if buf.uri is None:
            if glb is None:
                raise InputError(STAGE, f"{where} has no uri and the file has no GLB binary chunk")
            raw = bytes(glb)
        else:
            raw = read_uri(buf.uri, path, where)
        if buf.byteLength is None or buf.byteLength > len(raw):
            raise InputError(STAGE, f"{where}: byteLength {buf.byteLength} but {len(raw)} bytes are there")
        blobs.append(raw[: buf.byteLength])
    decoded = meshopt_views.decode(doc, blobs, fallbacks, path)
    for i, img in enumerate(doc.images):  # external and data: images become buffer views
        if img.uri is not None:
            raw = read_uri(img.uri, path, f"{path}: /images/{i}")
            img.mimeType = img.mimeType or _mime_of(img.uri)
            blobs.append(raw)
            doc.bufferViews.append(gl.BufferView(buffer=len(blobs) - 1, byteOffset=0, byteLength=len(raw)))
            img.bufferView, img.uri = len(doc.bufferViews) - 1, None
    # Concatenate into buffer 0, 4-byte aligned, and shift every view.
    starts, merged, size = [], [], 0
    for raw in blobs:
        pad = (-size) % 8
        merged.append(b"\0" * pad)
        size += pad
        starts.append(size)
        merged.append(raw)
        size += len(raw)
    for j, view in enumerate(doc.bufferViews):
        if view.buffer is None or not (0 <= view.buffer < len(blobs)):
            raise InputError(STAGE, f"{path}: /bufferViews/{j}/buffer is {view.buffer}, there are {len(blobs)} buffers")
        off, length = view.byteOffset or 0, view.byteLength or 0
        if off < 0 or length < 0 or off + length > len(blobs[view.buffer]):
            raise InputError(STAGE, f"{path}: /bufferViews/{j} spans bytes {off}..{off + length} of a "
                                    f"{len(blobs[view.buffer])}-byte buffer")
        view.byteOffset = starts[view.buffer] + off
        view.buffer = 0
    doc.buffers = [gl.Buffer(byteLength=size)]
    doc.set_binary_blob(b"".join(merged))
    return decoded


def _mime_of(uri: str) -> str:
    u = uri.lower()
    if u.startswith("data:"):
        return u[5:].split(";")[0].split(",")[0]
    return "image/jpeg" if u.endswith((".jpg", ".jpeg")) else "image/png"


MAX_DATA_URI = 512 << 20


def read_uri(uri: str, asset: Path, where: str) -> bytes:
    """Bytes of a glTF URI: a data: URI, or a relative file inside the asset's folder.

    Refused: network URIs, absolute paths, anything that resolves outside the asset's folder
    (through '..' or links), and data: URIs over MAX_DATA_URI."""
    if uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        if len(payload) > MAX_DATA_URI * 4 // 3 + 4:
            raise InputError(STAGE, f"{where}: data: URI of {len(payload)} characters is over the limit")
        try:
            return base64.b64decode(payload, validate=True) if head.endswith(";base64") else payload.encode()
        except ValueError:
            raise InputError(STAGE, f"{where}: data: URI is not valid base64") from None
    from urllib.parse import unquote, urlparse
    parsed = urlparse(uri)
    if parsed.scheme and len(parsed.scheme) > 1:
        raise InputError(STAGE, f"{where}: URI {uri!r} is a {parsed.scheme}: URI; only files beside the asset "
                                "and data: URIs are read")
    rel = unquote(uri)
    if os.path.isabs(rel) or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        raise InputError(STAGE, f"{where}: URI {uri!r} is an absolute path; only relative paths are read")
    folder = asset.resolve().parent
    target = (folder / rel).resolve()
    if folder not in target.parents:
        raise InputError(STAGE, f"{where}: URI {uri!r} leaves the asset's folder {folder}")
    if not target.is_file():
        raise InputError(STAGE, f"{where}: URI {uri!r}: no such file {target}")
    return target.read_bytes()


class _Reader:
    """Reads accessors of a document whose buffers were merged by _resolve_buffers."""

    def __init__(self, doc: gl.GLTF2, path: Path):
        self.doc, self.path = doc, path
        self.blob = doc.binary_blob() or b""

    def accessor(self, index: int, what: str, raw: bool = False) -> np.ndarray:
        """(count, k) float64 (normalized and float types) or int64 (integer types); with raw,
        the stored component type, unconverted."""
        doc = self.doc
        if index is None or not (0 <= index < len(doc.accessors)):
            raise InputError(STAGE, f"{self.path}: {what} names accessor {index}, there are {len(doc.accessors)}")
        acc = doc.accessors[index]
        where = f"{self.path}: /accessors/{index}"
        if acc.componentType not in _COMPONENTS or acc.type not in _NCOMP:
            raise InputError(STAGE, f"{where}: componentType {acc.componentType} / type {acc.type!r} is not valid")
        count = acc.count
        if not isinstance(count, int) or count < 0 or count > MAX_COUNT:
            raise InputError(STAGE, f"{where}: count {count} is outside [0, {MAX_COUNT}]")
        dtype = np.dtype(_COMPONENTS[acc.componentType])
        k = _NCOMP[acc.type]
        if acc.bufferView is None:
            out = np.zeros((count, k), dtype)
        else:
            if not (0 <= acc.bufferView < len(doc.bufferViews)):
                raise InputError(STAGE, f"{where}/bufferView is {acc.bufferView}, there are {len(doc.bufferViews)}")
            view = doc.bufferViews[acc.bufferView]
            elem = dtype.itemsize * k
            stride = view.byteStride or elem
            off = acc.byteOffset or 0
            if off % dtype.itemsize or stride % dtype.itemsize or (view.byteOffset or 0) % dtype.itemsize:
                raise InputError(STAGE, f"{where}: byteOffset {off} / byteStride {stride} is not a multiple of "
                                        f"the component size {dtype.itemsize}")
            if stride < elem:
                raise InputError(STAGE, f"{where}: byteStride {stride} is less than the element size {elem}")
            need = off + (stride * (count - 1) + elem if count else 0)
            if off < 0 or need > (view.byteLength or 0):
                raise InputError(STAGE, f"{where}: needs {need} bytes of /bufferViews/{acc.bufferView}, which has "
                                        f"{view.byteLength}")
            base = (view.byteOffset or 0) + off
            out = np.ndarray((count, k), dtype, buffer=self.blob, offset=base, strides=(stride, dtype.itemsize)).copy()
        if acc.sparse is not None:
            out = self._sparse(acc, out, where).astype(dtype)
        if raw:
            return out.astype(dtype.newbyteorder("="))
        if dtype.kind == "f":
            out = out.astype(np.float64)
        elif acc.normalized:
            out = _NORMALIZE[dtype.str if dtype.str in _NORMALIZE else "<" + dtype.str[1:]](out.astype(np.float64))
        else:
            out = out.astype(np.int64)
        return out

    def _sparse(self, acc, out, where):
        sp = acc.sparse
        n = sp.count
        if not isinstance(n, int) or n < 0 or n > out.shape[0]:
            raise InputError(STAGE, f"{where}/sparse/count {n} is outside [0, {out.shape[0]}]")
        tmp_i = gl.Accessor(bufferView=sp.indices.bufferView, byteOffset=sp.indices.byteOffset,
                            componentType=sp.indices.componentType, count=n, type="SCALAR")
        tmp_v = gl.Accessor(bufferView=sp.values.bufferView, byteOffset=sp.values.byteOffset,
                            componentType=acc.componentType, count=n, type=acc.type)
        self.doc.accessors.extend([tmp_i, tmp_v])
        try:
            idx = self.accessor(len(self.doc.accessors) - 2, f"{where}/sparse/indices")[:, 0]
            val = self.accessor(len(self.doc.accessors) - 1, f"{where}/sparse/values")
        finally:
            del self.doc.accessors[-2:]
        if len(idx) and (idx.min() < 0 or idx.max() >= out.shape[0]):
            raise InputError(STAGE, f"{where}/sparse/indices reach {idx.max()}, count is {out.shape[0]}")
        out = out.astype(np.float64)
        out[idx] = val
        return out


# ---------------------------------------------------------------------------------------------
# Scene assembly


def _moving_reason(doc: gl.GLTF2, node_index: int, mesh) -> str | None:
    """Why a placed mesh must stay out of a static bake, or None."""
    node = doc.nodes[node_index]
    if node.skin is not None or any(getattr(p.attributes, "JOINTS_0", None) is not None for p in mesh.primitives):
        return "skinned (it moves at run time)"
    if any(p.targets for p in mesh.primitives) or mesh.weights:
        if any(c.target is not None and c.target.node == node_index and c.target.path == "weights"
               for a in doc.animations for c in a.channels or []):
            return "morph-animated (an animation changes its shape)"
    return None


def _morph_weights(doc: gl.GLTF2, path: Path, node_index: int) -> np.ndarray:
    """The default weights (k,) of the mesh a node places, whose k morph targets no animation
    moves: the node's `weights`, else the mesh's, 0 where neither has any; its static shape, as
    engines and Blender show it."""
    node = doc.nodes[node_index]
    mesh = doc.meshes[node.mesh]
    counts = {len(p.targets or []) for p in mesh.primitives}
    if len(counts) != 1:
        raise InputError(STAGE, f"{path}: /meshes/{node.mesh}: its primitives have {sorted(counts)} morph targets, "
                                "glTF needs the same number in each")
    k = counts.pop()
    own = getattr(node, "weights", None)
    weights, where = (own, f"/nodes/{node_index}/weights") if own is not None else \
        (mesh.weights, f"/meshes/{node.mesh}/weights")
    if not weights or k == 0:  # none (pygltflib reads none as []) is all 0; stray weights move nothing
        return np.zeros(k)
    if len(weights) != k:
        raise InputError(STAGE, f"{path}: {where} has {len(weights)} entries for {k} morph targets")
    return np.asarray(weights, np.float64)


def _morphed(reader, prim, weights: np.ndarray, name: str, values: np.ndarray, where: str) -> np.ndarray:
    """values (v, n) of attribute `name` plus each morph target's displacement of it times its
    weight (glTF 3.7.2.2); unchanged where no target moves it or every weight is 0."""
    out = values
    for t, target in enumerate(prim.targets or []):
        acc = dict(gltfdoc._attribute_items(target)).get(name)
        if acc is None or weights[t] == 0:
            continue
        d = reader.accessor(acc, f"{where}/targets/{t}/{name}")[:, :values.shape[1]]
        if not np.all(np.isfinite(d)):
            raise InputError(STAGE, f"{reader.path}: {where}/targets/{t}/{name} is not finite")
        out = out + weights[t] * d
    return out


def _hidden(node) -> bool:
    vis = (node.extensions or {}).get("KHR_node_visibility")
    return isinstance(vis, dict) and vis.get("visible", True) is False


def _walk_nodes(doc: gl.GLTF2, path: Path, skipped: list | None = None):
    """Yield (node index, world_from_object) for every visible node of the default scene, depth
    first; hidden subtrees (KHR_node_visibility) are noted in `skipped` and not entered."""
    parent_of: dict = {}
    for p, n in enumerate(doc.nodes):
        for c in n.children or []:
            if not isinstance(c, int) or isinstance(c, bool):
                raise InputError(STAGE, f"{path}: /nodes/{p}/children holds {c!r}, not a node index")
            if c in parent_of or c == p:
                # glTF nodes form disjoint trees; a node with two parents could make the walk
                # exponential (a chain of nodes each listing the next twice).
                raise InputError(STAGE, f"{path}: /nodes/{c} is a child of more than one node "
                                        f"(/nodes/{parent_of.get(c, p)} and /nodes/{p}); glTF nodes form trees")
            parent_of[c] = p
    if doc.scenes:
        scene = doc.scenes[doc.scene if doc.scene is not None and 0 <= doc.scene < len(doc.scenes) else 0]
        roots = list(scene.nodes or [])
    else:
        children = {c for n in doc.nodes for c in (n.children or [])}
        roots = [i for i in range(len(doc.nodes)) if i not in children]
    stack = [(r, np.eye(4), ()) for r in reversed(roots)]
    while stack:
        i, parent, seen = stack.pop()
        if not isinstance(i, int) or not (0 <= i < len(doc.nodes)):
            raise InputError(STAGE, f"{path}: node index {i} is out of range (there are {len(doc.nodes)} nodes)")
        if i in seen:
            raise InputError(STAGE, f"{path}: /nodes/{i} is its own ancestor (a cycle in the node hierarchy)")
        node = doc.nodes[i]
        if _hidden(node):
            if skipped is not None:
                skipped.append({"what": f"node '{node.name or i}' and its children", "reason": "hidden "
                                "(KHR_node_visibility): left out of the bake, kept in the output as it was"})
            continue
        try:
            world = parent @ parent_from_node(node)
        except (ValueError, TypeError) as e:
            raise InputError(STAGE, f"{path}: /nodes/{i} has an invalid transform ({e})") from None
        if not np.all(np.isfinite(world)):
            raise InputError(STAGE, f"{path}: /nodes/{i} has a non-finite transform")
        yield i, world
        for c in reversed(node.children or []):
            stack.append((c, world, seen + (i,)))


GPU_INSTANCING = "EXT_mesh_gpu_instancing"


def _expand_gpu_instances(doc: gl.GLTF2, path: Path, reader) -> None:
    """EXT_mesh_gpu_instancing: each instance of a node's mesh becomes a child node of its own
    (the instance's TRANSLATION, ROTATION and SCALE, applied in the node's frame, as the
    extension says), and the node keeps no mesh. Every copy is then baked, casts its shadows and
    gets lightmap space of its own, and the output, which needs a mesh (a TEXCOORD_1) per copy, has
    plain nodes. Changes doc in place; the extension is gone from it afterwards."""
    users = [i for i, n in enumerate(doc.nodes) if isinstance(n.extensions, dict) and GPU_INSTANCING in n.extensions]
    for i in users:
        node = doc.nodes[i]
        ext = node.extensions.pop(GPU_INSTANCING)
        where = f"{path}: /nodes/{i}/extensions/{GPU_INSTANCING}"
        attrs = ext.get("attributes") if isinstance(ext, dict) else None
        if not isinstance(attrs, dict):
            raise InputError(STAGE, f"{where} has no attributes")
        cols = {}
        for key, width in (("TRANSLATION", 3), ("ROTATION", 4), ("SCALE", 3)):
            if key in attrs:
                if not isinstance(attrs[key], int) or isinstance(attrs[key], bool):
                    raise InputError(STAGE, f"{where}/attributes/{key} is {attrs[key]!r}, not an accessor index")
                a = reader.accessor(attrs[key], f"/nodes/{i}/extensions/{GPU_INSTANCING}/attributes/{key}")
                if a.shape[1] != width or not np.all(np.isfinite(a)):
                    raise InputError(STAGE, f"{where}/attributes/{key} must be finite VEC{width} values")
                cols[key] = a.astype(np.float64)
        counts = sorted({len(v) for v in cols.values()})
        if not cols or len(counts) != 1:
            raise InputError(STAGE, f"{where}: TRANSLATION, ROTATION and SCALE must be given with as many elements "
                                    f"each (found {counts or 'none'})")
        if node.mesh is None:
            continue  # instances of nothing
        n = counts[0]
        rotation = cols.get("ROTATION")
        if rotation is not None:
            norm = np.linalg.norm(rotation, axis=1, keepdims=True)
            if (norm < 1e-12).any():
                raise InputError(STAGE, f"{where}/attributes/ROTATION holds a zero quaternion")
            rotation = rotation / norm
        first = len(doc.nodes)
        for k in range(n):
            doc.nodes.append(gl.Node(
                name=f"{node.name or i} instance {k}", mesh=node.mesh,
                translation=None if "TRANSLATION" not in cols else [float(x) for x in cols["TRANSLATION"][k]],
                rotation=None if rotation is None else [float(x) for x in rotation[k]],
                scale=None if "SCALE" not in cols else [float(x) for x in cols["SCALE"][k]]))
        node.children = list(node.children or []) + list(range(first, first + n))
        node.mesh = None
        log.info("load: %s: node %d's %d GPU instances made nodes of their own", path, i, n)
    if users:  # every node's use of it was taken out above
        doc.extensionsUsed = [e for e in doc.extensionsUsed or [] if e != GPU_INSTANCING]
        doc.extensionsRequired = [e for e in doc.extensionsRequired or [] if e != GPU_INSTANCING] or None


def _triangles(mode: int, idx: np.ndarray) -> np.ndarray:
    """Index list of a TRIANGLES / TRIANGLE_STRIP / TRIANGLE_FAN primitive -> (t, 3)."""
    if mode == gl.TRIANGLES:
        t = len(idx) // 3
        return idx[: 3 * t].reshape(t, 3)
    n = len(idx) - 2
    if n <= 0:
        return np.zeros((0, 3), np.int64)
    i = np.arange(n)
    if mode == gl.TRIANGLE_STRIP:  # glTF 2.0 spec 3.7.2.1: odd triangles swap their last two
        odd = i % 2
        return np.stack([idx[i], idx[i + 1 + odd], idx[i + 2 - odd]], axis=1)
    return np.stack([idx[i + 1], idx[i + 2], np.full(n, idx[0])], axis=1)  # fan


def decode_image_u8(doc: gl.GLTF2, image_index: int, path: Path) -> np.ndarray:
    """(H, W, 4) uint8 RGBA, as stored."""
    from PIL import Image
    where = f"{path}: /images/{image_index}"
    if not (0 <= image_index < len(doc.images)):
        raise InputError(STAGE, f"{path}: image {image_index} does not exist (there are {len(doc.images)})")
    img = doc.images[image_index]
    view = doc.bufferViews[img.bufferView] if img.bufferView is not None else None
    if view is None:
        raise InputError(STAGE, f"{where} has no data")
    raw = (doc.binary_blob() or b"")[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]
    try:
        with Image.open(io.BytesIO(raw)) as im:
            if im.width * im.height > 1 << 28:
                raise InputError(STAGE, f"{where}: {im.width}x{im.height} image is too large")
            return np.asarray(im.convert("RGBA"), np.uint8)
    except InputError:
        raise
    except Exception as e:
        raise InputError(STAGE, f"{where}: cannot decode image ({type(e).__name__}: {e})") from None


def _decoded(doc, src: int, path, cache: dict, colour: bool) -> dict:
    """An image decoded once per (image, colour space): {"image": (H, W, 4) uint8 as stored,
    "levels": (256, 4) float32, what its values mean (colour.levels: linear RGB for colour maps,
    alpha as stored), "mean": mean linear RGB over its pixels, float64}."""
    key = (src, colour)
    if key not in cache:
        rgba = decode_image_u8(doc, src, path)
        cache[key] = {"image": rgba, "levels": levels(colour), "mean": mean_rgb8(rgba, colour)}
    return cache[key]


WEBP = "EXT_texture_webp"


def texture_image(doc: gl.GLTF2, texture_index: int):
    """The image a texture shows (None for none): its `source`, or, where it has none, its
    EXT_texture_webp source (a texture that lists both keeps `source` as its fallback: the same
    picture; Pillow decodes either)."""
    tex = doc.textures[texture_index]
    if tex.source is not None:
        return tex.source
    return ((tex.extensions or {}).get(WEBP) or {}).get("source")


def _texture_mean(doc, info, path, cache) -> np.ndarray | None:
    """Mean linear RGB of the (colour) texture named by a textureInfo, or None."""
    if info is None or info.index is None:
        return None
    if not (0 <= info.index < len(doc.textures)):
        raise InputError(STAGE, f"{path}: texture {info.index} does not exist (there are {len(doc.textures)})")
    src = texture_image(doc, info.index)
    return None if src is None else _decoded(doc, src, path, cache, True)["mean"]


def _texture_ref(doc, info, path, cache, colour: bool):
    """A core.materials.TextureRef for a textureInfo (None without one): the image decoded once, from
    sRGB for colour maps; the sampler's wrap modes; KHR_texture_transform."""
    from lightbake.core.materials import TextureRef
    if info is None or info.index is None:
        return None
    tex = doc.textures[info.index]
    src = texture_image(doc, info.index)
    if src is None:
        return None
    decoded = _decoded(doc, src, path, cache, colour)
    sampler = doc.samplers[tex.sampler] if tex.sampler is not None else None
    tex_coord = info.texCoord or 0
    transform = None
    tt = (getattr(info, "extensions", None) or {}).get("KHR_texture_transform")
    if tt:
        ox, oy = tt.get("offset", [0.0, 0.0])
        r = float(tt.get("rotation", 0.0))
        sx, sy = tt.get("scale", [1.0, 1.0])
        c, s = np.cos(r), np.sin(r)
        # The extension's T * R * S, with R = [[c, s], [-s, c]]
        transform = np.array([[c * sx, s * sy, ox], [-s * sx, c * sy, oy]], np.float64)
        tex_coord = tt.get("texCoord", tex_coord)
    return TextureRef(image=decoded["image"], levels=decoded["levels"], wrap_s=getattr(sampler, "wrapS", None) or 10497,
                      wrap_t=getattr(sampler, "wrapT", None) or 10497, tex_coord=int(tex_coord), transform=transform)


def _material_maps(doc, m, path, cache):
    from lightbake.core.materials import BLEND, MASK, OPAQUE, MaterialMaps
    pbr = m.pbrMetallicRoughness
    base = np.asarray(pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1], np.float64)
    metallic = 1.0 if pbr is None or pbr.metallicFactor is None else float(pbr.metallicFactor)
    strength = ((m.extensions or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
    mode = {"MASK": MASK, "BLEND": BLEND}.get(m.alphaMode or "OPAQUE", OPAQUE)
    transmission = ((m.extensions or {}).get("KHR_materials_transmission") or {}).get("transmissionFactor", 0.0)
    if transmission and mode == OPAQUE:
        # Transmission lets light through like a BLEND surface of alpha 1 - transmission: what a
        # diffuse light bake can use of it (no refraction).
        mode, base = BLEND, np.concatenate([base[:3], [base[3] * (1 - float(transmission))]])
    return MaterialMaps(
        base_factor=base, emissive_factor=np.asarray(m.emissiveFactor or [0, 0, 0], np.float64) * float(strength),
        metallic=metallic,
        base=_texture_ref(doc, pbr.baseColorTexture if pbr else None, path, cache, True),
        emissive=_texture_ref(doc, m.emissiveTexture, path, cache, True),
        metallic_roughness=_texture_ref(doc, pbr.metallicRoughnessTexture if pbr else None, path, cache, False),
        alpha_mode=mode, alpha_cutoff=0.5 if m.alphaCutoff is None else float(m.alphaCutoff))


def _materials(doc: gl.GLTF2, path: Path, used: list) -> tuple[Materials, list]:
    """Materials for the glTF material indices in `used` (None: the default material)."""
    from lightbake.core.materials import MaterialMaps
    names, albedo, emission, double, source, notes, maps = [], [], [], [], [], [], []
    cache = {}  # decoded images, shared by the texture means and the TextureRefs
    for m_index in used:
        if m_index is None:
            names.append("default"), albedo.append([1.0, 1.0, 1.0]), emission.append([0.0] * 3)
            double.append(False), source.append(-1)
            maps.append(MaterialMaps(base_factor=np.array([tolerances.ALBEDO_MAX] * 3 + [1.0]),
                                     emissive_factor=np.zeros(3)))
            continue
        m = doc.materials[m_index]
        maps.append(_material_maps(doc, m, path, cache))
        pbr = m.pbrMetallicRoughness
        base = np.asarray((pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1])[:3], np.float64)
        metallic = 1.0 if pbr is None or pbr.metallicFactor is None else float(pbr.metallicFactor)
        tex = _texture_mean(doc, pbr.baseColorTexture if pbr else None, path, cache)
        if tex is not None:
            base = base * tex
        a = base * (1.0 - np.clip(metallic, 0.0, 1.0))
        e = np.asarray(m.emissiveFactor or [0, 0, 0], np.float64)
        strength = ((m.extensions or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
        e = e * float(strength)
        etex = _texture_mean(doc, m.emissiveTexture, path, cache)
        if etex is not None:
            e = e * etex
        if np.any(a > tolerances.ALBEDO_MAX):
            notes.append({"what": f"material '{m.name or m_index}'",
                          "reason": f"albedo {a.round(4).tolist()} clamped to {tolerances.ALBEDO_MAX}: a closed "
                                    "scene with albedo 1 has no finite radiosity"})
        names.append(m.name or f"material{m_index}")
        albedo.append(np.clip(a, 0.0, tolerances.ALBEDO_MAX))
        emission.append(np.maximum(e, 0.0))
        double.append(bool(m.doubleSided))
        source.append(m_index)
    if any(x is None for x in used):
        notes.append({"what": "default material", "reason": "glTF's default material (white, metallic 1 per the "
                      "spec) taken as white diffuse albedo " + str(tolerances.ALBEDO_MAX)})
        albedo[used.index(None)] = [tolerances.ALBEDO_MAX] * 3
    mats = Materials(names=names, albedo=np.asarray(albedo, np.float64).reshape(-1, 3),
                     emission=np.asarray(emission, np.float64).reshape(-1, 3),
                     double_sided=np.asarray(double, bool), source=np.asarray(source, np.int32), maps=maps)
    return mats, notes


def _no_lightmap_reason(doc: gl.GLTF2, mats: Materials, m: int) -> str | None:
    """Why a material needs no lightmap, or None."""
    src = int(mats.source[m])
    if src >= 0 and "KHR_materials_unlit" in (doc.materials[src].extensions or {}):
        return "unlit material (KHR_materials_unlit): it shows its base colour, light does not change it"
    if mats.emission[m].max() > 0 and mats.albedo[m].max() == 0:
        return "purely emissive material (no diffuse albedo): it glows and reflects nothing"
    return None


def _image_based_light(doc: gl.GLTF2, path: Path):
    """The scene's EXT_lights_image_based light as a sky.Environment, or None."""
    if not doc.scenes:
        return None
    scene = doc.scenes[doc.scene if doc.scene is not None and 0 <= doc.scene < len(doc.scenes) else 0]
    ref = (scene.extensions or {}).get("EXT_lights_image_based")
    if not ref:
        return None
    root = (doc.extensions or {}).get("EXT_lights_image_based") or {}
    lights = root.get("lights", root.get("ibls")) or []  # the README's text says lights, its example ibls
    k = ref.get("light") if isinstance(ref, dict) else None
    where = f"{path}: /extensions/EXT_lights_image_based"
    if not isinstance(k, int) or not (0 <= k < len(lights)) or not isinstance(lights[k], dict):
        raise InputError(STAGE, f"{where}: the scene names light {k!r}, there are {len(lights)}")
    light = lights[k]
    try:
        coeffs = np.asarray(light.get("irradianceCoefficients"), np.float64)
    except (TypeError, ValueError):
        coeffs = None
    if coeffs is None or coeffs.size != 27 or not np.isfinite(coeffs).all():
        raise InputError(STAGE, f"{where}/lights/{k}/irradianceCoefficients must be 9 x 3 finite numbers")
    intensity = light.get("intensity", 1.0)
    rotation = light.get("rotation")
    if not isinstance(intensity, (int, float)) or not np.isfinite(intensity) or intensity < 0:
        raise InputError(STAGE, f"{where}/lights/{k}/intensity must be a number >= 0")
    if rotation is not None and (np.asarray(rotation).shape != (4,) or not np.isfinite(np.asarray(rotation, float)).all()):
        raise InputError(STAGE, f"{where}/lights/{k}/rotation must be a quaternion of 4 numbers")
    from lightbake.core.sky import from_irradiance_sh
    return from_irradiance_sh(coeffs, float(intensity), rotation)


def _lights(doc: gl.GLTF2, nodes: list, path: Path, convention: str = "gltf") -> Lights:
    defs = ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights") or []
    rows = []
    for i, world in nodes:
        ext = (doc.nodes[i].extensions or {}).get("KHR_lights_punctual")
        if not ext:
            continue
        li = ext.get("light")
        if not isinstance(li, int) or not (0 <= li < len(defs)):
            raise InputError(STAGE, f"{path}: /nodes/{i}/extensions/KHR_lights_punctual/light is {li!r}, "
                                    f"there are {len(defs)} lights")
        d = defs[li]
        kind = {"point": POINT, "spot": SPOT, "directional": DIRECTIONAL}.get(d.get("type"))
        if kind is None:
            raise InputError(STAGE, f"{path}: /extensions/KHR_lights_punctual/lights/{li}/type is {d.get('type')!r}")
        colour = np.asarray(d.get("color", [1, 1, 1]), np.float64)[:3]
        intensity = float(d.get("intensity", 1.0))
        direction = world[:3, :3] @ np.array([0.0, 0.0, -1.0])
        direction /= max(np.linalg.norm(direction), 1e-300)
        spot = d.get("spot") or {}
        rng = d.get("range")
        rows.append((d.get("name") or doc.nodes[i].name or f"light{li}", kind, world[:3, 3].copy(), direction,
                     colour * intensity, float(rng) if rng else np.inf, float(spot.get("innerConeAngle", 0.0)),
                     float(spot.get("outerConeAngle", np.pi / 4))))
    cols = list(zip(*rows)) if rows else [[]] * 8
    kind = np.asarray(cols[1], np.int8)
    intensity = np.asarray(cols[4], np.float64).reshape(-1, 3)
    if convention in _BLENDER_FACTORS:
        local, sun = _BLENDER_FACTORS[convention]
        intensity = intensity * np.where(kind == DIRECTIONAL, sun, local)[:, None]
    model = np.full(len(kind), SPOT_BLENDER if convention in _BLENDER_FACTORS else SPOT_GLTF, np.int8)
    return Lights(names=list(cols[0]), kind=kind,
                  position=np.asarray(cols[2], np.float64).reshape(-1, 3),
                  direction=np.asarray(cols[3], np.float64).reshape(-1, 3),
                  intensity=intensity, range=np.asarray(cols[5], np.float64),
                  inner_cone=np.asarray(cols[6], np.float64), outer_cone=np.asarray(cols[7], np.float64),
                  spot_model=model)


def scene_from_document(doc: gl.GLTF2, path: Path, light_units: str = "auto", meshopt_views: int = 0) -> Scene:
    """Flatten a document (buffers merged into one blob) into world-space triangles. meshopt_views:
    how many compressed buffer views the reading decoded (for the report)."""
    convention = light_convention(doc, light_units)
    decoded = draco.decode(doc, path)
    reader = _Reader(doc, path)
    _expand_gpu_instances(doc, path, reader)
    notes = []
    if decoded:
        notes.append({"what": f"Draco compression ({decoded} primitives, {draco.EXTENSION})",
                      "reason": "decoded at load; the output is written uncompressed"})
    if meshopt_views:
        notes.append({"what": f"meshopt compression ({meshopt_views} buffer views)",
                      "reason": "decoded at load; the output is written uncompressed"})
    nodes = list(_walk_nodes(doc, path, notes))
    skipped = notes + [{"what": f"extension {e}", "reason": "not understood by lightbake and not required: "
                "ignored, kept in the output as it was"} for e in (doc.extensionsUsed or []) if e not in SUPPORTED_EXTENSIONS]
    tri_pos, tri_nor, tri_uv1, tri_uv0, tri_mat, tri_inst, tri_corner, tri_col = [], [], [], [], [], [], [], []
    inst = {k: [] for k in ("names", "node", "mesh", "primitive", "first", "count", "vcount", "world")}
    used_materials: list = []
    first = 0
    for node_index, world in nodes:
        node = doc.nodes[node_index]
        if node.mesh is None:
            continue
        if not (0 <= node.mesh < len(doc.meshes)):
            raise InputError(STAGE, f"{path}: /nodes/{node_index}/mesh is {node.mesh}, there are {len(doc.meshes)}")
        mesh = doc.meshes[node.mesh]
        moving = _moving_reason(doc, node_index, mesh)
        if moving:
            skipped.append({"what": f"mesh '{mesh.name or node.mesh}' (node '{node.name or node_index}')",
                            "reason": f"{moving}: left out of the bake (it neither casts nor receives baked light) "
                                      "and kept in the output as it was"})
            continue
        weights = _morph_weights(doc, path, node_index)
        if weights.any():
            skipped.append({"what": f"morph targets of mesh '{mesh.name or node.mesh}' (node '{node.name or node_index}')",
                            "reason": f"no animation moves them: baked in the shape of their default weights "
                                      f"{[round(float(w), 6) for w in weights]}, as engines show it"})
        for p_index, prim in enumerate(mesh.primitives):
            where = f"/meshes/{node.mesh}/primitives/{p_index}"
            label = f"mesh '{mesh.name or node.mesh}' primitive {p_index} (node '{node.name or node_index}')"
            mode = gl.TRIANGLES if prim.mode is None else prim.mode
            if mode not in (gl.TRIANGLES, gl.TRIANGLE_STRIP, gl.TRIANGLE_FAN):
                kind = {0: "points", 1: "lines", 2: "line loop", 3: "line strip"}.get(mode, f"mode {mode}")
                skipped.append({"what": label, "reason": f"{kind}: nothing to light"})
                continue
            if prim.attributes.POSITION is None:
                raise InputError(STAGE, f"{path}: {where} has no POSITION")
            pos = reader.accessor(prim.attributes.POSITION, f"{where}/attributes/POSITION")[:, :3]
            pos = _morphed(reader, prim, weights, "POSITION", pos, where)
            if not np.all(np.isfinite(pos)):
                bad = int(np.flatnonzero(~np.isfinite(pos).all(1))[0])
                raise InputError(STAGE, f"{path}: {where}/attributes/POSITION vertex {bad} is not finite")
            nv = len(pos)
            # Every attribute (and morph target) has one element per vertex (glTF 3.7.2.1); the
            # export copies them all through the unwrap's vertex map.
            named = list(gltfdoc._attribute_items(prim.attributes))
            for t_index, target in enumerate(prim.targets or []):
                named += [(f"targets/{t_index}/{k}", a) for k, a in gltfdoc._attribute_items(target)]
            for name, acc in named:
                count = doc.accessors[acc].count
                if count != nv:
                    raise InputError(STAGE, f"{path}: {where}/{'' if name.startswith('targets') else 'attributes/'}"
                                            f"{name} has {count} elements, POSITION has {nv}")
            if prim.indices is not None:
                idx = reader.accessor(prim.indices, f"{where}/indices")[:, 0]
                if len(idx) and (idx.min() < 0 or idx.max() >= nv):
                    raise InputError(STAGE, f"{path}: {where}/indices reach {int(idx.max())}, POSITION has {nv} vertices")
            else:
                idx = np.arange(nv)
            faces = _triangles(mode, idx)
            if len(faces) == 0:
                skipped.append({"what": label, "reason": "no triangles"})
                continue
            det = np.linalg.det(world[:3, :3])
            if abs(det) < 1e-300:
                skipped.append({"what": label, "reason": "node transform has zero scale"})
                continue
            if det < 0:  # a mirroring transform turns the winding around
                faces = faces[:, [0, 2, 1]]
            wp = pos @ world[:3, :3].T + world[:3, 3]
            normal_from_object = np.linalg.inv(world[:3, :3]).T
            if prim.attributes.NORMAL is not None:
                nrm = reader.accessor(prim.attributes.NORMAL, f"{where}/attributes/NORMAL")[:, :3]
                if len(nrm) != nv:
                    raise InputError(STAGE, f"{path}: {where}/attributes/NORMAL has {len(nrm)} vertices, POSITION {nv}")
                nrm = _morphed(reader, prim, weights, "NORMAL", nrm, where)  # normalised with the others below
                wn = nrm @ normal_from_object.T
                wn = wn[faces]
            else:
                wn = None
            if prim.attributes.TEXCOORD_1 is not None:
                uv1 = reader.accessor(prim.attributes.TEXCOORD_1, f"{where}/attributes/TEXCOORD_1")[:, :2]
                uv1 = uv1[faces] if len(uv1) == nv else np.full((len(faces), 3, 2), np.nan)
            else:
                uv1 = np.full((len(faces), 3, 2), np.nan)
            if prim.attributes.TEXCOORD_0 is not None:
                uv0 = reader.accessor(prim.attributes.TEXCOORD_0, f"{where}/attributes/TEXCOORD_0")[:, :2]
                uv0 = _morphed(reader, prim, weights, "TEXCOORD_0", uv0, where) if len(uv0) == nv else uv0
                uv0 = uv0[faces] if len(uv0) == nv else np.full((len(faces), 3, 2), np.nan)
            else:
                uv0 = np.full((len(faces), 3, 2), np.nan)
            tri_uv0.append(uv0)
            if prim.attributes.COLOR_0 is not None:
                col = reader.accessor(prim.attributes.COLOR_0, f"{where}/attributes/COLOR_0")
                if len(col) != nv:
                    raise InputError(STAGE, f"{path}: {where}/attributes/COLOR_0 has {len(col)} vertices, POSITION {nv}")
                if col.shape[1] == 3:
                    col = np.concatenate([col, np.ones((nv, 1))], 1)
                if not np.all(np.isfinite(col)):
                    raise InputError(STAGE, f"{path}: {where}/attributes/COLOR_0 is not finite")
                tri_col.append(np.clip(col, 0, None)[faces])
            else:
                tri_col.append(None)
            if prim.material is not None and not (0 <= prim.material < len(doc.materials)):
                raise InputError(STAGE, f"{path}: {where}/material is {prim.material}, there are {len(doc.materials)}")
            if prim.material not in used_materials:
                used_materials.append(prim.material)
            tri_pos.append(wp[faces])
            tri_nor.append(wn)
            tri_uv1.append(uv1)
            tri_mat.append(np.full(len(faces), used_materials.index(prim.material), np.int32))
            tri_inst.append(np.full(len(faces), len(inst["node"]), np.int32))
            tri_corner.append(faces.astype(np.int32))
            for k, v in (("names", label), ("node", node_index), ("mesh", node.mesh), ("primitive", p_index),
                         ("first", first), ("count", len(faces)), ("vcount", nv), ("world", world)):
                inst[k].append(v)
            first += len(faces)
    if first == 0:
        raise InputError(STAGE, f"{path}: the scene has no triangles to bake")
    positions = np.concatenate(tri_pos).astype(np.float64)
    cross = np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0])
    twice = np.linalg.norm(cross, axis=1)
    diag = float(np.linalg.norm(positions.reshape(-1, 3).max(0) - positions.reshape(-1, 3).min(0))) or 1.0
    degenerate = twice <= 2 * tolerances.DEGENERATE_AREA * diag * diag
    geo = np.where(degenerate[:, None], 0.0, cross / np.where(degenerate, 1.0, twice)[:, None])
    normals = np.concatenate([geo[s:s + c][:, None].repeat(3, 1) if n is None else n
                              for n, s, c in zip(tri_nor, inst["first"], inst["count"])])
    nlen = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.where(nlen > 1e-12, normals / np.maximum(nlen, 1e-300), geo[:, None, :])
    mats, notes = _materials(doc, path, used_materials)
    skipped.extend(notes)
    lightmapped = np.ones(len(inst["node"]), bool)
    for i, per_triangle in enumerate(tri_mat):  # one material per primitive
        reason = _no_lightmap_reason(doc, mats, int(per_triangle[0]))
        if reason:
            lightmapped[i] = False
            skipped.append({"what": inst["names"][i], "reason": f"{reason}: needs no lightmap; not unwrapped, kept as "
                            "it was (it still blocks and emits light)"})
    if not lightmapped.any():
        raise InputError(STAGE, f"{path}: no primitive needs a lightmap (every one is unlit or purely emissive)")
    if (doc.extensions or {}).get("KHR_lights_punctual"):
        if convention != "gltf":
            why = "Blender's exporter wrote the file" if light_units == "auto" else f"--light-units {convention}"
            skipped.append({"what": "light units", "reason": f"read as {convention} ({why}): the intensities are "
                            "converted back to Blender's units (as Cycles shows them; --light-units gltf reads them "
                            "as stated)"})
        elif light_units == "auto":
            generator = (doc.asset.generator or "") if doc.asset else ""
            skipped.append({"what": "light units", "reason": f"read as stated (glTF's candela and lux): the file's "
                            f"generator is {generator!r}, not Blender's exporter. A Blender export that another tool "
                            "rewrote keeps Blender's numbers: --light-units blender-spec reads them as Blender's"})
    if degenerate.any():
        skipped.append({"what": f"{int(degenerate.sum())} triangles", "reason": "zero area: kept in the output, "
                        "given no texels and no rays"})
    cameras = []
    for i, world in nodes:
        c = doc.nodes[i].camera
        if c is not None and 0 <= c < len(doc.cameras):
            cameras.append({"name": doc.cameras[c].name or doc.nodes[i].name or f"camera{c}", "node": i,
                            "world_from_camera": world})
    return Scene(
        positions=positions, normals=normals.astype(np.float32), geometric_normals=geo.astype(np.float32),
        areas=0.5 * twice, material=np.concatenate(tri_mat), instance=np.concatenate(tri_inst),
        corner_vertex=np.concatenate(tri_corner), uv1=np.concatenate(tri_uv1).astype(np.float32),
        uv0=np.concatenate(tri_uv0).astype(np.float32),
        materials=mats, lights=_lights(doc, nodes, path, convention),
        instances=Instances(names=inst["names"], node=np.asarray(inst["node"], np.int32),
                            mesh=np.asarray(inst["mesh"], np.int32), primitive=np.asarray(inst["primitive"], np.int32),
                            first_triangle=np.asarray(inst["first"], np.int32),
                            triangle_count=np.asarray(inst["count"], np.int32),
                            vertex_count=np.asarray(inst["vcount"], np.int32),
                            world_from_object=np.asarray(inst["world"], np.float64).reshape(-1, 4, 4),
                            lightmapped=lightmapped),
        sky=np.zeros(3), cameras=cameras, document=doc, path=str(path), skipped=skipped,
        environment=_image_based_light(doc, path),
        color0=None if all(c is None for c in tri_col) else np.concatenate(
            [np.ones((len(f), 3, 4)) if c is None else c for c, f in zip(tri_col, tri_pos)]).astype(np.float32))


# ---------------------------------------------------------------------------------------------
# OBJ / PLY through trimesh

def _document_from_trimesh(path: Path) -> gl.GLTF2:
    """An in-memory glTF document of an OBJ/PLY file: one mesh and node per geometry, Kd as base
    colour (and map_Kd), Ke as emission."""
    import trimesh
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:
        raise InputError(STAGE, f"{path}: cannot read ({type(e).__name__}: {e})") from None
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    mat_index = {}
    count = 0
    for node_name in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node_name]
        g = loaded.geometry[geom_name]
        if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(STAGE, f"{path}: geometry '{geom_name}': vertices read as shape {v.shape}, not x y z")
        if not np.all(np.isfinite(v)):
            raise InputError(STAGE, f"{path}: geometry '{geom_name}' has non-finite vertex positions")
        faces = np.asarray(g.faces, np.int64)
        if faces.min() < 0 or faces.max() >= len(v):
            raise InputError(STAGE, f"{path}: geometry '{geom_name}' has face indices outside its {len(v)} vertices")
        uv = getattr(g.visual, "uv", None)
        material = getattr(g.visual, "material", None)
        key = id(material)
        if key not in mat_index:
            mat_index[key] = _material_from_trimesh(doc, blob, material, path)
        try:
            normals = np.asarray(g.vertex_normals, np.float64) if len(v) else None
        except (ValueError, IndexError) as e:  # trimesh on geometry it parsed into odd shapes
            raise InputError(STAGE, f"{path}: geometry '{geom_name}': cannot compute normals ({e})") from None
        uv0 = None
        if uv is not None and len(uv) == len(v):
            uv = np.asarray(uv, np.float32).reshape(len(v), -1)
            uv0 = np.zeros((len(v), 2), np.float32)  # 'vt u' alone means v = 0
            uv0[:, :min(2, uv.shape[1])] = uv[:, :2]
            uv0[:, 1] = 1.0 - uv0[:, 1]  # OBJ's v points up, glTF's down
        mesh = gltfdoc.add_mesh(blob, str(geom_name), v, faces, mat_index[key], normals, uv0)
        gltfdoc.add_node(doc, str(node_name), mesh, matrix=np.asarray(transform, np.float64))
        count += 1
    if count == 0:
        raise InputError(STAGE, f"{path}: no triangle meshes read: the file has no valid faces (only points or lines, "
                                "or face indices that name no vertex)")
    return blob.finish()


def _material_from_trimesh(doc, blob, material, path) -> int:
    if material is None:
        return gltfdoc.add_material(doc, "default", (0.8, 0.8, 0.8, 1.0))
    kw = getattr(material, "kwargs", {}) or {}

    def colour(key, fallback):
        v = kw.get(key)
        try:
            v = np.asarray(v, np.float64).reshape(-1)[:3] if v is not None else None
        except (TypeError, ValueError):
            v = None
        return fallback if v is None or len(v) < 3 or not np.all(np.isfinite(v)) else v

    diffuse = colour("kd", np.asarray(getattr(material, "diffuse", [204, 204, 204, 255])[:3], np.float64) / 255.0)
    emission = np.maximum(colour("ke", np.zeros(3)), 0.0)
    strength = float(emission.max())
    tex = None
    image = getattr(material, "image", None)
    if image is not None:
        buf = io.BytesIO()
        image.convert("RGBA").save(buf, format="PNG")
        tex = gltfdoc.add_png_image(blob, buf.getvalue(), f"{getattr(material, 'name', 'texture')}")
    return gltfdoc.add_material(
        doc, str(getattr(material, "name", None) or "material"), (*np.clip(diffuse, 0, 1), 1.0),
        emissive=(emission / strength) if strength > 0 else (0, 0, 0),
        emissive_strength=strength if strength > 0 else None, base_color_texture=tex)

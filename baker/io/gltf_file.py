"""glTF files as documents: the GLB framing, the JSON (type-checked by io.gltfcheck, read by
io.gltfdoc), the buffers (GLB chunk, data: URIs or files beside the asset, meshopt-compressed
views decoded) merged into one binary blob, and the extensions a scene may require."""

from __future__ import annotations

import base64
import json
import os
import struct
from pathlib import Path

import pygltflib as gl

from lightbake.core.errors import InputError
from lightbake.io import gltfcheck, gltfdoc, meshopt_views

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
    "EXT_mesh_gpu_instancing",  # each instance made a node of its own (expand_gpu_instances)
    "KHR_draco_mesh_compression",  # decoded into plain accessors (io.draco); the output is uncompressed
    "EXT_meshopt_compression",  # decoded into plain buffer views (io.meshopt_views); the output is uncompressed
    "KHR_meshopt_compression",
    "EXT_texture_webp",  # WebP images, decoded by Pillow (texture_image)
}


def read_gltf(path: Path) -> tuple[gl.GLTF2, int]:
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

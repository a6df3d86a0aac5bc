"""EXT_meshopt_compression (and KHR_meshopt_compression): compressed buffer views decoded at load.

gltfpack (-c, -cc) and gltf-transform's `meshopt` write it. The extension works on buffer views:
each compressed view names a range of a buffer (its compressed bytes), its element count and
stride, a mode (ATTRIBUTES for vertex data, TRIANGLES and INDICES for index data) and a filter
(OCTAHEDRAL normals, QUATERNION rotations, EXPONENTIAL floats, COLOR), and the view's own buffer,
byteOffset and byteLength say where its plain bytes would be. Those usually lie in a fallback
buffer, one the extension marks `fallback: true` and that holds no bytes: the file is readable only
by a loader with the decoder.

The meshopt package (meshoptimizer's decoder, MIT) turns each compressed range back into the view's
plain bytes, which become a buffer of their own; the view then points at them and the extension
leaves the document. Every later stage, the export included, sees plain buffer views: the
lightmapped output is written uncompressed (a pipeline compresses its final assets after baking,
with the lightmap UVs among them). Malformed extension objects or streams are InputErrors naming
the file and the JSON pointer.
"""

from __future__ import annotations

from pathlib import Path

import pygltflib as gl

from lightbake.core.errors import InputError

STAGE = "load"
EXTENSIONS = ("EXT_meshopt_compression", "KHR_meshopt_compression")
MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = {"EXT_meshopt_compression": ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL"),
           "KHR_meshopt_compression": ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL", "COLOR")}
# Element sizes the bitstreams allow, by mode and filter (the extension's "Filters" and "Modes").
_FILTER_STRIDES = {"OCTAHEDRAL": (4, 8), "QUATERNION": (8,), "COLOR": (4, 8)}


def fallback_buffers(doc: gl.GLTF2) -> set:
    """Indices of the buffers the extension marks as fallbacks (bytes that need not be present)."""
    out = set()
    for i, buf in enumerate(doc.buffers or []):
        ext = buf.extensions if isinstance(buf.extensions, dict) else {}
        if any(isinstance(ext.get(e), dict) and ext[e].get("fallback") is True for e in EXTENSIONS):
            out.add(i)
    return out


def decode(doc: gl.GLTF2, blobs: list, fallbacks: set, path: Path) -> int:
    """Decode every compressed buffer view of doc in place: its plain bytes are appended to blobs
    (one bytes object a buffer, as gltf_file._resolve_buffers holds them before merging) and the view
    points at them. Returns how many views were decoded."""
    decoded = 0
    codec = None
    for j, view in enumerate(doc.bufferViews or []):
        exts = view.extensions if isinstance(view.extensions, dict) else {}
        name = next((e for e in EXTENSIONS if e in exts), None)
        if name is None:
            continue
        if codec is None:
            try:
                import meshopt as codec
            except ImportError:  # a dependency (pyproject) from Python 3.11, whose wheels start there
                raise InputError(STAGE, f"{path}: uses {name}, and the meshopt decoder (the meshopt package, "
                                        "Python 3.11 or newer) is not installed") from None
        where = f"{path}: /bufferViews/{j}/extensions/{name}"
        ext = exts.pop(name)
        data, count, stride, mode, filt = _stream(ext, blobs, fallbacks, where, name)
        size = count * stride
        if (view.byteLength or 0) < size:
            raise InputError(STAGE, f"{where}: {count} elements of {stride} bytes do not fit the view's byteLength "
                                    f"{view.byteLength}")
        if (view.byteLength or 0) > size + 3:  # the view holds the decoded data (padded to 4 bytes at most)
            raise InputError(STAGE, f"{path}: /bufferViews/{j}/byteLength is {view.byteLength}, but its compressed "
                                    f"data decode to {count} elements of {stride} bytes ({size})")
        if count == 0:
            plain = b""
        else:
            try:
                plain = codec.decode_gltf_buffer(data, count, stride, mode, filt).tobytes()
            except (ValueError, RuntimeError) as e:
                raise InputError(STAGE, f"{where}: the compressed data of /buffers/{ext.get('buffer')} cannot be "
                                        f"decoded ({e})") from None
        if len(plain) != size:
            raise InputError(STAGE, f"{where}: decoded {len(plain)} bytes, expected {size}")
        blobs.append(plain + b"\0" * ((view.byteLength or 0) - size))
        view.buffer, view.byteOffset = len(blobs) - 1, 0
        if not exts:
            view.extensions = None
        decoded += 1
    for i, view in enumerate(doc.bufferViews or []):
        if view.buffer in fallbacks:
            raise InputError(STAGE, f"{path}: /bufferViews/{i} reads /buffers/{view.buffer}, a meshopt fallback "
                                    "buffer with no data, and is not compressed")
    for buf in doc.buffers or []:
        if isinstance(buf.extensions, dict):
            for e in EXTENSIONS:
                buf.extensions.pop(e, None)
            if not buf.extensions:
                buf.extensions = None
    doc.extensionsUsed = [e for e in doc.extensionsUsed or [] if e not in EXTENSIONS]
    doc.extensionsRequired = [e for e in doc.extensionsRequired or [] if e not in EXTENSIONS]
    return decoded


def _stream(ext, blobs: list, fallbacks: set, where: str, name: str):
    """The compressed bytes and the decoder's arguments of one view's extension object, checked."""
    if not isinstance(ext, dict):
        raise InputError(STAGE, f"{where} is not an object")

    def integer(key, default=None, least=0):
        v = ext.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or v < least:
            raise InputError(STAGE, f"{where}/{key} is {v!r}, not an integer of at least {least}")
        return v
    buffer = integer("buffer")
    if buffer >= len(blobs):
        raise InputError(STAGE, f"{where}/buffer is {buffer}, there are {len(blobs)} buffers")
    if buffer in fallbacks:
        raise InputError(STAGE, f"{where}/buffer is {buffer}, a fallback buffer with no data")
    offset, length = integer("byteOffset", 0), integer("byteLength")
    if offset + length > len(blobs[buffer]):
        raise InputError(STAGE, f"{where}: bytes {offset}..{offset + length} lie outside /buffers/{buffer} "
                                f"({len(blobs[buffer])} bytes)")
    stride, count = integer("byteStride", least=1), integer("count")
    mode, filt = ext.get("mode"), ext.get("filter", "NONE")
    if mode not in MODES:
        raise InputError(STAGE, f"{where}/mode is {mode!r}, not one of {', '.join(MODES)}")
    if filt not in FILTERS[name]:
        raise InputError(STAGE, f"{where}/filter is {filt!r}, not one of {', '.join(FILTERS[name])}")
    if mode == "ATTRIBUTES" and (stride % 4 or stride > 256):
        raise InputError(STAGE, f"{where}/byteStride is {stride}: vertex data need a multiple of 4 up to 256")
    if mode != "ATTRIBUTES" and stride not in (2, 4):
        raise InputError(STAGE, f"{where}/byteStride is {stride}: {mode} data need 2 or 4")
    if mode != "ATTRIBUTES" and filt != "NONE":
        raise InputError(STAGE, f"{where}/filter is {filt}: filters apply to ATTRIBUTES only")
    if filt in _FILTER_STRIDES and stride not in _FILTER_STRIDES[filt]:
        raise InputError(STAGE, f"{where}/byteStride is {stride}: the {filt} filter needs "
                                f"{' or '.join(map(str, _FILTER_STRIDES[filt]))}")
    if filt == "EXPONENTIAL" and stride % 4:
        raise InputError(STAGE, f"{where}/byteStride is {stride}: the EXPONENTIAL filter needs a multiple of 4")
    if mode == "TRIANGLES" and count % 3:
        raise InputError(STAGE, f"{where}/count is {count}: TRIANGLES data hold whole triangles")
    return bytes(blobs[buffer][offset:offset + length]), count, stride, mode, None if filt == "NONE" else filt

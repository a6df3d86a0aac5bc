"""KHR_draco_mesh_compression: Draco-compressed primitives decoded into plain accessors.

Blender's glTF exporter (its "Compression" option), gltf-transform and gltfpack write it. Each
primitive that carries the extension has its compressed buffer view decoded (DracoPy, Google's
Draco decoder), and every attribute the extension maps (semantic -> Draco attribute id) and the
indices are appended to the document's blob as ordinary accessors, in the component type the
primitive's accessor declares (the extension's rule: the accessors describe the decoded data).
The extension then leaves the document, so that every later stage, the export included, sees an
uncompressed primitive: the lightmapped output is written uncompressed (a pipeline compresses
its final assets after baking, with the lightmap UVs among them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError
from lightbake.io import gltfdoc

STAGE = "load"
EXTENSION = "KHR_draco_mesh_compression"
_DTYPE = {gl.BYTE: np.int8, gl.UNSIGNED_BYTE: np.uint8, gl.SHORT: np.int16, gl.UNSIGNED_SHORT: np.uint16,
          gl.UNSIGNED_INT: np.uint32, gl.FLOAT: np.float32}
_NCOMP = {gl.SCALAR: 1, gl.VEC2: 2, gl.VEC3: 3, gl.VEC4: 4}
_INDEX_TYPES = {gl.UNSIGNED_BYTE, gl.UNSIGNED_SHORT, gl.UNSIGNED_INT}


def decode(doc: gl.GLTF2, path: Path) -> int:
    """Decode every primitive of doc (buffers merged into one blob) that uses the extension, in
    place; returns how many were decoded. A malformed extension or Draco stream, or decoded data
    that do not match the primitive's accessors, is an InputError naming the file and the field."""
    users = [(i, j, p) for i, m in enumerate(doc.meshes) for j, p in enumerate(m.primitives or [])
             if isinstance(p.extensions, dict) and EXTENSION in p.extensions]
    if not users:
        _drop_extension(doc)
        return 0
    try:
        import DracoPy
    except ImportError:  # a dependency (pyproject); a broken install still gets a clear message
        raise InputError(STAGE, f"{path}: uses {EXTENSION}, and the Draco decoder (the DracoPy package) "
                                "is not installed") from None
    blob = doc.binary_blob() or b""
    out = gltfdoc.Blob(doc)
    filled = set()  # accessors given decoded data: one another primitive also names gets a copy

    def own(index):
        if index in filled and _is_index(index) and index < len(doc.accessors):
            doc.accessors.append(gltfdoc.copy_document(doc.accessors[index]))
            index = len(doc.accessors) - 1
        filled.add(index)
        return index
    for i, j, prim in users:
        where = f"{path}: /meshes/{i}/primitives/{j}"
        ext = prim.extensions.pop(EXTENSION)
        w = f"{where}/extensions/{EXTENSION}"
        if not isinstance(ext, dict):
            raise InputError(STAGE, f"{w} is not an object")
        view_index, attrs = ext.get("bufferView"), ext.get("attributes")
        if not _is_index(view_index) or not view_index < len(doc.bufferViews):
            raise InputError(STAGE, f"{w}/bufferView is {view_index!r}, there are {len(doc.bufferViews)} buffer views")
        if not isinstance(attrs, dict) or not attrs or not all(_is_index(v) for v in attrs.values()):
            raise InputError(STAGE, f"{w}/attributes must map attribute names to Draco attribute ids")
        if (prim.mode if prim.mode is not None else gl.TRIANGLES) not in (gl.TRIANGLES, gl.TRIANGLE_STRIP):
            raise InputError(STAGE, f"{where}: mode {prim.mode} with {EXTENSION} (only triangles are compressed)")
        view = doc.bufferViews[view_index]
        start = view.byteOffset or 0
        data = bytes(blob[start:start + (view.byteLength or 0)])
        try:
            mesh = DracoPy.decode(data)
        except Exception as e:  # DracoPy raises ValueError, FileTypeException, ... on bad streams
            raise InputError(STAGE, f"{w}: the Draco data of /bufferViews/{view_index} cannot be decoded "
                                    f"({type(e).__name__}: {e})") from None
        if not hasattr(mesh, "faces"):
            raise InputError(STAGE, f"{w}: /bufferViews/{view_index} holds a Draco point cloud, not a mesh")
        if mesh.points is None or mesh.faces is None:  # DracoPy's answer to some corrupt streams
            raise InputError(STAGE, f"{w}: the Draco data of /bufferViews/{view_index} decode to no "
                                    f"{'points' if mesh.points is None else 'faces'}")
        points = len(mesh.points)
        for name, uid in attrs.items():
            acc_index = _attribute(prim, name)
            if acc_index is None:
                raise InputError(STAGE, f"{w}/attributes/{name}: the primitive has no {name} attribute")
            acc_index = own(acc_index)
            _set_attribute(prim, name, acc_index)
            values = _values(mesh, uid, f"{w}/attributes/{name}")
            _set_accessor(doc, out, acc_index, values, points, name == "POSITION", f"{path}: /accessors/{acc_index}",
                          gl.ARRAY_BUFFER)
        faces = np.asarray(mesh.faces, np.int64).reshape(-1)
        if len(faces) and (faces.min() < 0 or faces.max() >= points):
            raise InputError(STAGE, f"{w}: the decoded faces index vertex {faces.max()}, there are {points}")
        if prim.indices is None:
            prim.indices = len(doc.accessors)
            doc.accessors.append(gl.Accessor(componentType=gl.UNSIGNED_INT, count=len(faces), type=gl.SCALAR))
        if not _is_index(prim.indices) or not prim.indices < len(doc.accessors):
            raise InputError(STAGE, f"{where}/indices is {prim.indices!r}, there are {len(doc.accessors)} accessors")
        prim.indices = own(prim.indices)
        acc = doc.accessors[prim.indices]
        if acc.componentType not in _INDEX_TYPES or acc.type != gl.SCALAR:
            raise InputError(STAGE, f"{path}: /accessors/{prim.indices}: componentType {acc.componentType} / type "
                                    f"{acc.type!r} cannot hold indices")
        # The decoded faces, flattened, are the primitive's indices, read in its mode ("the mesh
        # data will be decoded accordingly": a strip's indices stay a strip's).
        _set_accessor(doc, out, prim.indices, faces.reshape(-1, 1), len(faces), False,
                      f"{path}: /accessors/{prim.indices}", gl.ELEMENT_ARRAY_BUFFER)
    out.finish()
    _drop_extension(doc)
    return len(users)


def _drop_extension(doc: gl.GLTF2) -> None:
    """Once no primitive uses it (decoded, or never used), the extension leaves the document."""
    if EXTENSION in (doc.extensionsUsed or []) or EXTENSION in (doc.extensionsRequired or []):
        doc.extensionsUsed = [e for e in doc.extensionsUsed or [] if e != EXTENSION]
        doc.extensionsRequired = [e for e in doc.extensionsRequired or [] if e != EXTENSION]


def _is_index(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _attribute(prim, name: str):
    attrs = prim.attributes
    return attrs.get(name) if isinstance(attrs, dict) else getattr(attrs, name, None)


def _set_attribute(prim, name: str, index: int) -> None:
    if isinstance(prim.attributes, dict):
        prim.attributes[name] = index
    else:
        setattr(prim.attributes, name, index)


_DRACO_INTEGER_TYPES = range(1, 9)  # Draco's DT_INT8 .. DT_UINT64 (9, 10: float32, float64)


def _values(mesh, uid: int, where: str) -> np.ndarray:
    """The decoded values (points, k) of Draco attribute `uid`, as integers where Draco stored
    integers (DracoPy hands some, the quantised positions and normals of KHR_mesh_quantization
    files, over as float32 holding the integer values)."""
    found = mesh.get_attribute_by_unique_id(uid)
    if found is None:
        raise InputError(STAGE, f"{where}: the Draco data have no attribute with id {uid}")
    values = np.asarray(found["data"])
    values = values.reshape(len(values), -1)
    if found.get("data_type") in _DRACO_INTEGER_TYPES and values.dtype.kind == "f":
        if not np.all(np.isfinite(values)) or not np.array_equal(values, np.round(values)):
            raise InputError(STAGE, f"{where}: the Draco attribute {uid} is of an integer type but holds fractions")
        values = values.astype(np.int64)
    return values


def _set_accessor(doc, out: gltfdoc.Blob, index: int, values: np.ndarray, count: int, minmax: bool, where: str,
                  target: int) -> None:
    """Point accessor `index` at values (count, k) appended to the blob, in its own component
    type (float data to an integer accessor: the accessor becomes FLOAT, not normalized)."""
    if not (0 <= index < len(doc.accessors)):
        raise InputError(STAGE, f"{where}: there are {len(doc.accessors)} accessors")
    acc = doc.accessors[index]
    k = _NCOMP.get(acc.type)
    if acc.componentType not in _DTYPE or k is None:
        raise InputError(STAGE, f"{where}: componentType {acc.componentType} / type {acc.type!r} is not valid")
    if values.shape != (count, k):
        raise InputError(STAGE, f"{where}: declares {acc.count} x {acc.type}, the Draco data hold "
                                f"{values.shape[0]} x {values.shape[1]} values")
    if acc.count != count:
        raise InputError(STAGE, f"{where}: count is {acc.count}, the Draco data hold {count}")
    dtype = np.dtype(_DTYPE[acc.componentType])
    if values.dtype.kind == "f" and dtype.kind != "f":
        acc.componentType, acc.normalized, dtype = gl.FLOAT, None, np.dtype(np.float32)
    if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
        raise InputError(STAGE, f"{where}: the Draco data hold values that are not finite")
    typed = values.astype(dtype)
    if dtype.kind != "f" and not np.array_equal(typed.astype(np.int64), values.astype(np.int64)):
        raise InputError(STAGE, f"{where}: the Draco data hold values outside its component type")
    data, stride = gltfdoc.vertex_layout(typed) if target == gl.ARRAY_BUFFER else (typed.tobytes(), None)
    acc.bufferView, acc.byteOffset, acc.sparse = out.add_view(data, target=target, stride=stride), 0, None
    if minmax or acc.min or acc.max:  # POSITION needs them; others keep them only if they had them
        acc.min = [float(x) if dtype.kind == "f" else int(x) for x in typed.min(0)] if count else None
        acc.max = [float(x) if dtype.kind == "f" else int(x) for x in typed.max(0)] if count else None

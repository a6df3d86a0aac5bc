"""glTF accessors as numpy arrays, every one bounds-checked before it is viewed (strides,
offsets, sparse substitution, normalized integers), and primitive modes as triangles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError

STAGE = "load"


_COMPONENTS = {gl.BYTE: "<i1", gl.UNSIGNED_BYTE: "<u1", gl.SHORT: "<i2", gl.UNSIGNED_SHORT: "<u2",
               gl.UNSIGNED_INT: "<u4", gl.FLOAT: "<f4"}


_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


_NORMALIZE = {"<i1": lambda a: np.maximum(a / 127.0, -1.0), "<u1": lambda a: a / 255.0,
              "<i2": lambda a: np.maximum(a / 32767.0, -1.0), "<u2": lambda a: a / 65535.0,
              "<u4": lambda a: a / 4294967295.0}


MAX_COUNT = 1 << 28  # elements in one accessor; anything larger is refused before allocation


class Reader:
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


def triangles(mode: int, idx: np.ndarray) -> np.ndarray:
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

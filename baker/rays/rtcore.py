"""Embree's C API (rtcIntersect1, rtcOccluded1) called from compiled loops.

embreex's batch call, EmbreeScene.run, spends about 60 ns a ray of its own here (it fills a ray
structure per ray from the arrays, then builds six output arrays), on top of about 110 ns of
Embree's traversal for a small scene. lightbake's ray stages call the same Embree library, the
libembree4 that embreex's wheel ships, from numba loops that release the GIL: the ray structure is
filled and read in place, with no array but the outputs.

The ray layout is Embree 4's RTCRayHit with one instance level (embreex's build): RTCRay (origin,
tnear, direction, time, tfar, mask, id, flags: 48 bytes) then RTCHit (Ng, u, v, primID, geomID,
instID...). Scenes are built watertight (RTC_SCENE_FLAG_ROBUST), as embreex builds them. The
layout is checked once a process against embreex on a fixed random scene (`available`): the
same triangles met, bit for bit the same distances and barycentrics, the same occlusions. If the
library cannot be found, or the check fails, `available()` is False and the Tracer casts through
embreex's batch call instead, with the same results.
"""

from __future__ import annotations

import ctypes
import glob
import logging
import os
import threading

import numpy as np
from numba import njit

log = logging.getLogger(__name__)

_P = ctypes.c_size_t  # pointers travel as integers (the same width and calling convention on x86-64)
_GEOMETRY_TRIANGLE = 0
_BUFFER_INDEX, _BUFFER_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
INVALID = 0xFFFFFFFF
_SCENE_FLAG_ROBUST = 1 << 2  # watertight traversal, as embreex builds its scenes: bit-identical hits
_lock = threading.Lock()
_api = None  # the bound functions, once found
_checked = None  # the result of the check against embreex, once made


class _Api:
    def __init__(self, lib):
        def fn(name, res, *args):
            f = getattr(lib, name)
            f.restype = res
            f.argtypes = list(args)
            return f
        self.new_device = fn("rtcNewDevice", _P, ctypes.c_char_p)
        self.device_error = fn("rtcGetDeviceError", ctypes.c_int, _P)
        self.new_scene = fn("rtcNewScene", _P, _P)
        self.scene_flags = fn("rtcSetSceneFlags", None, _P, ctypes.c_int)
        self.release_scene = fn("rtcReleaseScene", None, _P)
        self.new_geometry = fn("rtcNewGeometry", _P, _P, ctypes.c_int)
        self.new_buffer = fn("rtcSetNewGeometryBuffer", _P, _P, ctypes.c_int, ctypes.c_uint, ctypes.c_int,
                             ctypes.c_size_t, ctypes.c_size_t)
        self.commit_geometry = fn("rtcCommitGeometry", None, _P)
        self.attach_geometry = fn("rtcAttachGeometry", ctypes.c_uint, _P, _P)
        self.release_geometry = fn("rtcReleaseGeometry", None, _P)
        self.commit_scene = fn("rtcCommitScene", None, _P)
        self.intersect1 = fn("rtcIntersect1", None, _P, _P, _P)
        self.occluded1 = fn("rtcOccluded1", None, _P, _P, _P)
        self.device = self.new_device(None)
        if not self.device:
            raise OSError("rtcNewDevice failed")


def find_library():
    """The libembree4 embreex links (its wheel's embreex.libs folder), loaded by path."""
    import embreex
    root = os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__)))
    for pattern in ("embreex.libs/libembree4*.so*", "embreex/.dylibs/libembree4*.dylib", "embreex/embree4*.dll"):
        found = sorted(glob.glob(os.path.join(root, pattern)))
        if found:
            return ctypes.CDLL(found[0])
    return ctypes.CDLL("libembree4.so.4")


def api():
    global _api
    with _lock:
        if _api is None:
            _api = _Api(find_library())
        return _api


class Scene:
    """Embree's BVH over triangles (n, 3, 3) float32 (Embree's frame: rays.tracer recentres and
    scales them), released with the object."""

    def __init__(self, triangles: np.ndarray):
        fn = api()
        self._api = fn
        tri = np.ascontiguousarray(triangles, np.float32).reshape(-1, 3, 3)
        n = len(tri)
        self.ptr = fn.new_scene(fn.device)
        if not self.ptr:
            raise OSError(f"Embree could not allocate a scene (error {fn.device_error(fn.device)})")
        fn.scene_flags(self.ptr, _SCENE_FLAG_ROBUST)
        if n:  # an empty scene has no geometry: every ray misses
            geometry = fn.new_geometry(fn.device, _GEOMETRY_TRIANGLE)
            vertices = fn.new_buffer(geometry, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, 12, 3 * n) if geometry else 0
            indices = fn.new_buffer(geometry, _BUFFER_INDEX, 0, _FORMAT_UINT3, 12, n) if geometry else 0
            if not (geometry and vertices and indices):
                raise OSError(f"Embree could not allocate a scene of {n} triangles (error {fn.device_error(fn.device)})")
            corners = np.arange(3 * n, dtype=np.uint32)  # kept alive through the copies (ctypes.data is a bare address)
            ctypes.memmove(vertices, tri.ctypes.data, tri.nbytes)
            ctypes.memmove(indices, corners.ctypes.data, corners.nbytes)
            fn.commit_geometry(geometry)
            fn.attach_geometry(self.ptr, geometry)
            fn.release_geometry(geometry)
        fn.commit_scene(self.ptr)
        error = fn.device_error(fn.device)
        if error:
            raise OSError(f"Embree could not build a scene of {n} triangles (error {error})")

    def intersect(self, o, d, tmax, prim, u, v, tfar):
        """Closest hits of rays o, d (m, 3) float32 (d unit), up to tmax (m,) float32 or an empty
        array (no limit): prim (m,) int32 (-1: miss), u, v, tfar (m,) float32."""
        _intersect(self._api.intersect1, self.ptr, o, d, tmax, prim, u, v, tfar)

    def occluded(self, o, d, tmax, out):
        """out (m,) bool: something lies within tmax (m,) float32 along each ray."""
        _occluded(self._api.occluded1, self.ptr, o, d, tmax, out)

    def __del__(self):
        ptr, self.ptr = getattr(self, "ptr", 0), 0
        if ptr:
            self._api.release_scene(ptr)


_OPTS = dict(nogil=True, cache=True, error_model="numpy")


@njit(**_OPTS)
def ray_buffer():
    """A zeroed RTCRayHit buffer (32 words) at a 16-byte boundary, as Embree requires."""
    raw = np.zeros(40, np.float32)
    skip = ((16 - raw.ctypes.data % 16) % 16) // 4
    return raw[skip:skip + 32]


@njit(**_OPTS)
def _intersect(fn, scene, o, d, tmax, prim, u, v, tfar):
    """rtcIntersect1 for each ray, in one RTCRayHit buffer (its fields written in place: a helper
    taking the buffer would cost numba's reference counting per ray)."""
    ray = ray_buffer()
    word = ray.view(np.uint32)
    addr = ray.ctypes.data
    limited = tmax.shape[0] > 0
    for i in range(o.shape[0]):
        ray[0], ray[1], ray[2], ray[3] = o[i, 0], o[i, 1], o[i, 2], 0.0
        ray[4], ray[5], ray[6], ray[7] = d[i, 0], d[i, 1], d[i, 2], 0.0
        ray[8] = tmax[i] if limited else np.inf
        word[9], word[10], word[11] = np.uint32(INVALID), 0, 0  # mask, id, flags
        word[17], word[18], word[19] = np.uint32(INVALID), np.uint32(INVALID), np.uint32(INVALID)
        fn(scene, addr, 0)
        if word[18] == np.uint32(INVALID):  # geomID
            prim[i], u[i], v[i], tfar[i] = -1, 0.0, 0.0, np.inf
        else:
            prim[i], u[i], v[i], tfar[i] = np.int32(word[17]), ray[15], ray[16], ray[8]


@njit(**_OPTS)
def _occluded(fn, scene, o, d, tmax, out):
    ray = ray_buffer()
    word = ray.view(np.uint32)
    addr = ray.ctypes.data
    for i in range(o.shape[0]):
        ray[0], ray[1], ray[2], ray[3] = o[i, 0], o[i, 1], o[i, 2], 0.0
        ray[4], ray[5], ray[6], ray[7] = d[i, 0], d[i, 1], d[i, 2], 0.0
        ray[8] = tmax[i]
        word[9], word[10], word[11] = np.uint32(INVALID), 0, 0
        fn(scene, addr, 0)
        out[i] = ray[8] == -np.inf  # Embree marks an occluded ray with tfar = -inf


def available() -> bool:
    """Whether the direct calls can be used: the library found, and its results on a fixed random
    scene the same as embreex's (checked once a process)."""
    global _checked
    if _checked is None:
        try:
            _checked = _check()
        except (OSError, AttributeError, ImportError) as e:
            log.info("Embree's C API is not usable directly (%s): casting through embreex", e)
            _checked = False
    return _checked


def _check() -> bool:
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene
    rng = np.random.default_rng(12345)
    centres = rng.random((300, 1, 3))
    tri = (centres + 0.05 * rng.normal(size=(300, 3, 3))).astype(np.float32)
    m = 4096
    o = rng.random((m, 3)).astype(np.float32)
    d = rng.normal(size=(m, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    tmax = (rng.random(m) * 0.5).astype(np.float32)
    es = EmbreeScene()
    TriangleMesh(es, tri)
    ref = es.run(o, d, output=1)
    ref_occ = np.asarray(es.run(o, d, dists=tmax.copy(), query="OCCLUDED")) >= 0
    scene = Scene(tri)
    prim, u, v, tfar = np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)
    scene.intersect(o, d, np.zeros(0, np.float32), prim, u, v, tfar)
    occ = np.empty(m, bool)
    scene.occluded(o, d, tmax, occ)
    hit = ref["geomID"] >= 0
    ok = (hit.sum() > 100 and (~hit).sum() > 100 and np.array_equal(np.where(hit, ref["primID"], -1), prim)
          and np.array_equal(ref["tfar"][hit], tfar[hit]) and np.array_equal(ref["u"][hit], u[hit])
          and np.array_equal(ref["v"][hit], v[hit]) and np.array_equal(occ, ref_occ)
          and ref_occ.any() and (~ref_occ).any())
    if not ok:
        log.warning("Embree's C API gave other hits than embreex on the check scene: casting through embreex")
    return bool(ok)

"""Embree settings that could make a cast cheaper, timed on one thread (issue 7, item 1): the
scene as rays.rtcore builds it (watertight, default build quality), with a high and a low
quality build, without the watertight flag, and cast in packets of 8 (rtcIntersect8).

    python benchmarks/embree_options.py [SCENE] [--texels 16384] [--repeat 5]

Rays: 64 from each of `--texels` random surface points, uniform over the hemisphere of the
triangle's normal (like the gather's, grouped by texel). Median nanoseconds a ray, and whether
the hits are the same triangles as the default scene's. Not a setting lightbake uses is measured
to show what it would give; the watertight flag stays (without it rays leak through shared edges).
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

from lightbake import fixtures
from lightbake.io import load
from lightbake.rays import rtcore
from lightbake.rays.tracer import Tracer

ROOT = Path(__file__).resolve().parents[1]


_INVALID = np.uint32(0xFFFFFFFF)


@njit(nogil=True, cache=True)
def _intersect8(fn, scene, o, d, prim):
    """rtcIntersect8 over rays in groups of 8 (RTCRayHit8, structure of arrays: 12 ray fields then
    8 hit fields, 8 lanes each; primID is word 136 + lane, geomID 144 + lane)."""
    raw = np.zeros(240, np.float32)
    buf = raw[((64 - raw.ctypes.data % 64) % 64) // 4:][:168]
    word = buf.view(np.uint32)
    vraw = np.zeros(24, np.int32)
    valid = vraw[((32 - vraw.ctypes.data % 32) % 32) // 4:][:8]
    for s in range(0, o.shape[0], 8):
        k = min(8, o.shape[0] - s)
        for j in range(8):
            valid[j] = -1 if j < k else 0
            if j < k:
                i = s + j
                buf[j], buf[8 + j], buf[16 + j], buf[24 + j] = o[i, 0], o[i, 1], o[i, 2], 0.0
                buf[32 + j], buf[40 + j], buf[48 + j], buf[56 + j] = d[i, 0], d[i, 1], d[i, 2], 0.0
                buf[64 + j] = np.inf
                word[72 + j], word[80 + j], word[88 + j] = _INVALID, 0, 0
                word[136 + j], word[144 + j], word[152 + j] = _INVALID, _INVALID, _INVALID
        fn(valid.ctypes.data, scene, buf.ctypes.data, 0)
        for j in range(k):
            prim[s + j] = -1 if word[144 + j] == _INVALID else np.int32(word[136 + j])


def _scene(api, lib, tri, flags, quality):
    scene = rtcore.Scene.__new__(rtcore.Scene)
    scene._api = api
    scene.ptr = api.new_scene(api.device)
    api.scene_flags(scene.ptr, flags)
    n = len(tri)
    geometry = api.new_geometry(api.device, rtcore._GEOMETRY_TRIANGLE)
    if quality is not None:
        for name, target in (("rtcSetSceneBuildQuality", scene.ptr), ("rtcSetGeometryBuildQuality", geometry)):
            f = getattr(lib, name)
            f.restype, f.argtypes = None, [ctypes.c_size_t, ctypes.c_int]
            f(target, quality)
    vertices = api.new_buffer(geometry, rtcore._BUFFER_VERTEX, 0, rtcore._FORMAT_FLOAT3, 12, 3 * n)
    indices = api.new_buffer(geometry, rtcore._BUFFER_INDEX, 0, rtcore._FORMAT_UINT3, 12, n)
    corners = np.arange(3 * n, dtype=np.uint32)
    ctypes.memmove(vertices, tri.ctypes.data, tri.nbytes)
    ctypes.memmove(indices, corners.ctypes.data, corners.nbytes)
    api.commit_geometry(geometry)
    api.attach_geometry(scene.ptr, geometry)
    api.release_geometry(geometry)
    t = time.perf_counter()
    api.commit_scene(scene.ptr)
    return scene, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--texels", type=int, default=16384)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    if not rtcore.available():
        print("Embree's C API is not usable directly here", file=sys.stderr)
        return 2
    tracer = Tracer(load.load(a.scene), 1, 1 << 16)
    tri = np.ascontiguousarray(tracer.local_positions, np.float32)
    rng = np.random.default_rng(0)
    per = 64
    m = a.texels * per
    t = np.repeat(rng.integers(0, len(tri), a.texels), per)
    u, v = np.repeat(rng.random(a.texels), per), np.repeat(rng.random(a.texels), per)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p0, p1, p2 = (tri[t, k].astype(np.float64) for k in range(3))
    normal = np.cross(p1 - p0, p2 - p0)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-30
    o = (p0 + u[:, None] * (p1 - p0) + v[:, None] * (p2 - p0) + 1e-4 * normal).astype(np.float32)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[(d * normal).sum(1) < 0] *= -1
    d = d.astype(np.float32)
    api, lib = rtcore.api(), rtcore.find_library()
    f8 = lib.rtcIntersect8
    f8.restype, f8.argtypes = None, [ctypes.c_size_t] * 4
    none = np.zeros(0, np.float32)
    robust = rtcore._SCENE_FLAG_ROBUST
    ref = None
    print(f"scene {a.scene}: {len(tri)} triangles, {m} rays ({a.texels} points x {per}), one thread, median of {a.repeat}")
    for name, flags, quality, packets in [("watertight (lightbake's)", robust, None, False),
                                          ("watertight, high quality build", robust, 2, False),
                                          ("watertight, low quality build", robust, 0, False),
                                          ("not watertight", 0, None, False),
                                          ("watertight, packets of 8", robust, None, True)]:
        scene, build = _scene(api, lib, tri, flags, quality)
        prim = np.empty(m, np.int32)
        pu, pv, pt = np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)

        def cast():
            if packets:
                _intersect8(f8, scene.ptr, o, d, prim)
            else:
                scene.intersect(o, d, none, prim, pu, pv, pt)
        cast()
        ts = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            cast()
            ts.append(time.perf_counter() - t0)
        ref = prim.copy() if ref is None else ref
        print(f"{name:<34} build {build * 1e3:7.1f} ms  {statistics.median(ts) / m * 1e9:7.1f} ns a ray  "
              f"same triangles {np.mean(prim == ref):.6f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

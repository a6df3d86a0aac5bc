"""Bake benchmark: per-stage seconds, rays cast, and the ray stages' throughput beside embreex's.

    python benchmarks/bake.py [SCENE] [--quality medium] [--repeat 3] [--threads N]

For each of `repeat` bakes (after one warm-up) it records every stage's seconds and the rays each
ray stage cast; it prints medians. In the same run it measures embreex's raw throughput two ways,
with the same thread count and chunk size and no work around the casts:
- "replay": one more bake records every call the ray stages make to Embree (origins, directions,
  lengths, query), and bare embreex casts exactly those rays again. A stage's rays per second over
  this figure is the share of the stage's time that is Embree's own work; the rest is the Python
  and compiled code around the casts (issue 7's target: 80%, overhead under 20%).
- "incoherent": origins uniform in the scene's bounding box, uniform directions, first-hit
  queries. In an open scene most of these rays leave the box at once, so this figure says more
  about the scene's openness than about the stages' rays; it is printed for comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.run.bake import bake


def raw_embree(scene, threads: int, chunk: int, n: int, seed: int = 0) -> float:
    """Rays per second of bare embreex INTERSECT on the scene's triangles."""
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene
    centre, scale = scene.bounds.mean(0), scene.diagonal
    es = EmbreeScene()
    TriangleMesh(es, ((scene.positions - centre) / scale).astype(np.float32))
    rng = np.random.default_rng(seed)
    lo, hi = (scene.bounds - centre) / scale
    o = (lo + rng.random((n, 3)) * (hi - lo)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    bounds = [(s, min(n, s + chunk)) for s in range(0, n, chunk)]

    def run(b):
        es.run(o[b[0]:b[1]], d[b[0]:b[1]], output=1)
    run(bounds[0])  # warm-up: the BVH is built lazily on the first query
    t = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(run, bounds))
    return n / (time.perf_counter() - t)


class _Recorder:
    """Keeps a copy of every ray cast a Tracer makes (Embree's frame: float32 origins, directions,
    lengths) with the ray stage running (set by the stage functions STAGES wraps), whether the
    tracer calls Embree directly (rays.rtcore) or through embreex."""

    STAGES = {("texels", "texels"): "texels", ("formfactors", "form_factors"): "form_factors",
              ("direct", "direct"): "gather", ("adaptive", "refine"): "gather"}
    current = None
    calls = []  # (stage, tracer positions, "intersect" | "occluded", o, d, lengths or None)
    lock = threading.Lock()

    @classmethod
    def keep(cls, positions, kind, o, d, lengths):
        lengths = None if lengths is None or len(lengths) == 0 else np.array(lengths, np.float32)
        with cls.lock:
            cls.calls.append((cls.current, positions, kind, o.copy(), d.copy(), lengths))


class _EmbreexRecorder:
    """Stands in for a Tracer's embreex EmbreeScene (the fallback path)."""

    def __init__(self, scene, positions):
        self.scene, self.positions = scene, positions

    def run(self, o, d, dists=None, query="INTERSECT", output=None):
        _Recorder.keep(self.positions, "occluded" if query == "OCCLUDED" else "intersect", o, d, dists)
        kw = {"query": query, **({} if dists is None else {"dists": dists}), **({} if output is None else {"output": output})}
        return self.scene.run(o, d, **kw)


def replay(scene_file, settings, tmp) -> dict:
    """{stage: (rays, embreex seconds, direct seconds)}: one bake with its casts recorded, then
    each stage's casts again, on the same threads, by bare embreex (EmbreeScene.run on the same
    triangles) and by bare compiled loops calling Embree's C API (rays.rtcore), median of 3."""
    import importlib

    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    from lightbake.rays import rtcore
    from lightbake.rays.tracer import Tracer
    init = Tracer.__init__
    positions_of = {}

    def recording_init(self, *a, **k):
        init(self, *a, **k)
        if isinstance(self._embree, rtcore.Scene):
            positions_of[id(self._embree)] = self._positions
        else:
            self._embree = _EmbreexRecorder(self._embree, self._positions)

    def rec_intersect(self, o, d, tmax, prim, u, v, tfar):
        _Recorder.keep(positions_of.get(id(self)), "intersect", o, d, tmax)
        return intersect(self, o, d, tmax, prim, u, v, tfar)

    def rec_occluded(self, o, d, tmax, out):
        _Recorder.keep(positions_of.get(id(self)), "occluded", o, d, tmax)
        return occluded(self, o, d, tmax, out)

    def marking(fn, stage):
        def call(*a, **k):
            _Recorder.current = stage
            try:
                return fn(*a, **k)
            finally:
                _Recorder.current = None
        return call
    originals = {}
    for (module, name), stage in _Recorder.STAGES.items():
        m = importlib.import_module(f"lightbake.stages.{module}")
        originals[(m, name)] = getattr(m, name)
        setattr(m, name, marking(getattr(m, name), stage))
    intersect, occluded = rtcore.Scene.intersect, rtcore.Scene.occluded
    Tracer.__init__ = recording_init
    rtcore.Scene.intersect, rtcore.Scene.occluded = rec_intersect, rec_occluded
    _Recorder.calls = []
    try:
        bake(scene_file, Path(tmp) / "rec.glb", settings, Path(tmp) / "rec.json")
    finally:
        Tracer.__init__ = init
        rtcore.Scene.intersect, rtcore.Scene.occluded = intersect, occluded
        for (m, name), fn in originals.items():
            setattr(m, name, fn)
    scenes = {}
    for _, positions, *_ in _Recorder.calls:
        if id(positions) not in scenes:
            es = EmbreeScene()
            TriangleMesh(es, positions)
            es.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # builds the BVH
            scenes[id(positions)] = (es, rtcore.Scene(positions) if rtcore.available() else None)

    def by_embreex(call):
        _, positions, kind, o, d, lengths = call
        es = scenes[id(positions)][0]
        if kind == "occluded":
            es.run(o, d, dists=lengths, query="OCCLUDED")
        elif lengths is None:
            es.run(o, d, output=1)
        else:
            es.run(o, d, dists=lengths, output=1)

    def direct(call):
        _, positions, kind, o, d, lengths = call
        rs = scenes[id(positions)][1]
        m = len(o)
        if kind == "occluded":
            rs.occluded(o, d, lengths, np.empty(m, bool))
        else:
            rs.intersect(o, d, np.zeros(0, np.float32) if lengths is None else lengths, np.empty(m, np.int32),
                         np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32))

    def timed(fn, calls):
        times = []
        for _ in range(3):
            t = time.perf_counter()
            with ThreadPoolExecutor(settings.threads) as pool:
                list(pool.map(fn, calls))
            times.append(time.perf_counter() - t)
        return statistics.median(times)
    out = {}
    for stage in dict.fromkeys(_Recorder.STAGES.values()):
        calls = [c for c in _Recorder.calls if c[0] == stage]
        if calls:
            out[stage] = (sum(len(c[3]) for c in calls), timed(by_embreex, calls),
                          timed(direct, calls) if rtcore.available() else float("nan"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    settings = Settings(quality=a.quality, resolution=a.resolution, threads=a.threads)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeat + 1):
            res = bake(a.scene, Path(tmp) / "out.glb", settings, Path(tmp) / "r.json")
            if i:  # the first bake warms caches and imports
                runs.append(res.report)
        replayed = replay(a.scene, settings, tmp)
    scene = load.load(a.scene)
    raw = statistics.median(raw_embree(scene, a.threads, settings.chunk_rays, 2_000_000, s) for s in range(3))
    stages = [s["name"] for s in runs[0]["stages"]]
    sec = {n: statistics.median(next(s["seconds"] for s in r["stages"] if s["name"] == n) for r in runs) for n in stages}
    total = statistics.median(r["seconds_total"] for r in runs)
    rays = runs[0]["rays"]
    print(f"scene {a.scene}: {runs[0]['triangles']} triangles, {runs[0]['patches']} patches, {runs[0]['texels']} texels; "
          f"quality {a.quality}, {a.threads} threads, median of {a.repeat} bakes")
    print(f"{'stage':<14}{'seconds':>9}{'rays':>10}{'Mrays/s':>9}{'embreex':>9}{'of embreex':>11}{'direct':>8}"
          f"{'of direct':>10}{'of incoh.':>10}")
    figures = {"scene": a.scene, "threads": a.threads, "quality": a.quality, "raw_embree_rays_per_second": raw,
               "seconds_total": total, "stages": {}}
    for n in stages:
        if n not in replayed:
            print(f"{n:<14}{sec[n]:>10.3f}")
            continue
        r, embreex_sec, direct_sec = replayed[n]  # every ray the stage cast, as Embree saw it
        rate = r / sec[n] if sec[n] > 0 else 0.0
        bare, direct = r / embreex_sec, r / direct_sec
        figures["stages"][n] = {"seconds": sec[n], "rays": r, "rays_per_second": rate,
                                "embreex_replay_rays_per_second": bare, "share_of_embreex": rate / bare,
                                "direct_replay_rays_per_second": direct, "share_of_direct": rate / direct}
        print(f"{n:<14}{sec[n]:>9.3f}{r:>10d}{rate / 1e6:>9.2f}{bare / 1e6:>9.2f}{rate / bare:>11.0%}{direct / 1e6:>8.2f}"
              f"{rate / direct:>10.0%}{rate / raw:>10.0%}")
    print(f"{'total':<14}{total:>10.3f}{rays['total']:>12d}")
    print("rays: every ray the stage cast (the near-geometry sight lines included). The same rays cast again, same "
          "threads: embreex = bare EmbreeScene.run, direct = bare compiled loop calling Embree (rays.rtcore)")
    print(f"incoherent: bare embreex INTERSECT, origins in the bounding box, uniform directions: {raw / 1e6:.2f} Mrays/s")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

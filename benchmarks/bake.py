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
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fixtures  # noqa: E402
from baker import load  # noqa: E402
from baker.bake import bake  # noqa: E402
from baker.settings import Settings  # noqa: E402

RAY_STAGES = {"texels": "texels", "form_factors": "form_factors", "gather": ("direct", "gather")}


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
    """Stands in for a Tracer's EmbreeScene: casts through it and keeps a copy of every call with
    the ray stage running (set by the stage functions STAGES wraps)."""

    STAGES = {("texels", "texels"): "texels", ("formfactors", "form_factors"): "form_factors",
              ("gather", "direct"): "gather"}
    current = None

    def __init__(self, scene):
        self.scene = scene
        self.calls = []
        self._lock = threading.Lock()

    def run(self, o, d, dists=None, query="INTERSECT", output=None):
        stage = _Recorder.current
        kw = {"query": query}
        if dists is not None:
            kw["dists"] = dists
        if output is not None:
            kw["output"] = output
        with self._lock:
            self.calls.append((stage, o.copy(), d.copy(), kw if dists is None else {**kw, "dists": dists.copy()}))
        return self.scene.run(o, d, **kw)


def replay(scene_file, settings, tmp) -> dict:
    """{stage: (rays, seconds)}: one bake with its Embree calls recorded, then bare embreex casting
    each stage's calls again on the same BVH and threads (median of 3)."""
    import importlib
    from baker import raycast
    recorders = []
    init = raycast.Tracer.__init__

    def recording_init(self, *a, **k):
        init(self, *a, **k)
        self._embree = _Recorder(self._embree)
        recorders.append(self._embree)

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
        m = importlib.import_module(f"baker.{module}")
        originals[(m, name)] = getattr(m, name)
        setattr(m, name, marking(getattr(m, name), stage))
    raycast.Tracer.__init__ = recording_init
    try:
        bake(scene_file, Path(tmp) / "rec.glb", settings, Path(tmp) / "rec.json")
    finally:
        raycast.Tracer.__init__ = init
        for (m, name), fn in originals.items():
            setattr(m, name, fn)
    out = {}
    for stage in _Recorder.STAGES.values():
        calls = [(r.scene, c) for r in recorders for c in r.calls if c[0] == stage]
        if not calls:
            continue
        rays = sum(len(c[1]) for _, c in calls)

        def run(item):
            es, (_, o, d, kw) = item
            es.run(o, d, **kw)
        times = []
        for _ in range(3):
            t = time.perf_counter()
            with ThreadPoolExecutor(settings.threads) as pool:
                list(pool.map(run, calls))
            times.append(time.perf_counter() - t)
        out[stage] = (rays, statistics.median(times))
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
    print(f"{'stage':<14}{'seconds':>10}{'rays':>12}{'Mrays/s':>10}{'replay':>10}{'of replay':>11}{'of incoh.':>11}")
    figures = {"scene": a.scene, "threads": a.threads, "quality": a.quality, "raw_embree_rays_per_second": raw,
               "seconds_total": total, "stages": {}}
    for n in stages:
        if n not in replayed:
            print(f"{n:<14}{sec[n]:>10.3f}")
            continue
        r, replay_sec = replayed[n]  # every ray the stage cast, as Embree saw it
        rate = r / sec[n] if sec[n] > 0 else 0.0
        bare = r / replay_sec if replay_sec > 0 else 0.0
        figures["stages"][n] = {"seconds": sec[n], "rays": r, "rays_per_second": rate,
                                "replay_rays_per_second": bare, "share_of_replay": rate / bare if bare else 0.0}
        print(f"{n:<14}{sec[n]:>10.3f}{r:>12d}{rate / 1e6:>10.2f}{bare / 1e6:>10.2f}{rate / bare:>11.0%}{rate / raw:>11.0%}")
    print(f"{'total':<14}{total:>10.3f}{rays['total']:>12d}")
    print("rays: every ray the stage cast (Embree calls, the near-geometry sight lines included); replay: bare embreex "
          "casting the same rays, same threads")
    print(f"incoherent: bare embreex INTERSECT, origins in the bounding box, uniform directions: {raw / 1e6:.2f} Mrays/s")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

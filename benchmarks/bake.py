"""Bake benchmark: per-stage seconds, rays cast, and the ray stages' throughput beside embreex's.

    python benchmarks/bake.py [SCENE] [--quality medium] [--repeat 3] [--threads N]

For each of `repeat` bakes (after one warm-up) it records every stage's seconds and the rays each
ray stage cast; it prints medians. In the same run it measures embreex's raw throughput on the same
triangles: incoherent rays (origins uniform in the scene's bounding box, uniform directions),
first-hit queries, the same thread count and chunk size, with no work around the cast. The ratio
of a stage's rays per second to that figure is how close the stage gets to Embree's own limit
(issue 7's target is 80%).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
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
    scene = load.load(a.scene)
    raw = statistics.median(raw_embree(scene, a.threads, settings.chunk_rays, 2_000_000, s) for s in range(3))
    stages = [s["name"] for s in runs[0]["stages"]]
    sec = {n: statistics.median(next(s["seconds"] for s in r["stages"] if s["name"] == n) for r in runs) for n in stages}
    total = statistics.median(r["seconds_total"] for r in runs)
    rays = runs[0]["rays"]
    print(f"scene {a.scene}: {runs[0]['triangles']} triangles, {runs[0]['patches']} patches, {runs[0]['texels']} texels; "
          f"quality {a.quality}, {a.threads} threads, median of {a.repeat} bakes")
    print(f"{'stage':<14}{'seconds':>10}{'rays':>12}{'Mrays/s':>10}{'of raw':>8}")
    figures = {"scene": a.scene, "threads": a.threads, "quality": a.quality, "raw_embree_rays_per_second": raw,
               "seconds_total": total, "stages": {}}
    for n in stages:
        key = RAY_STAGES.get(n)
        r = sum(rays[k] for k in key) if isinstance(key, tuple) else rays.get(key, 0) if key else 0
        rate = r / sec[n] if r and sec[n] > 0 else 0.0
        figures["stages"][n] = {"seconds": sec[n], "rays": r, "rays_per_second": rate}
        print(f"{n:<14}{sec[n]:>10.3f}{r:>12d}{rate / 1e6:>10.2f}{(rate / raw if rate else 0):>8.0%}" if r else
              f"{n:<14}{sec[n]:>10.3f}{'':>12}{'':>10}{'':>8}")
    print(f"{'total':<14}{total:>10.3f}{rays['total']:>12d}")
    print(f"raw embreex INTERSECT, incoherent rays, same scene and threads: {raw / 1e6:.2f} Mrays/s")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

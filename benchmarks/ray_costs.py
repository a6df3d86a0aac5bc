"""Where a gather ray's time goes (issue 7, item 1): each step of a gather block, timed alone on one
thread, in nanoseconds a ray.

    python benchmarks/ray_costs.py [SCENE] [--texels 1024] [--repeat 10]

The steps are those of gather_rays.gather_rays_cast's block, in order: the random numbers, the rays
(kernels.gather_rays: origins, cosine directions and Embree's frame in one pass), Embree's cast
(rays.rtcore, or embreex where the direct path is not available), hits, the patch met (with the
near-geometry sight lines), the MIS weights and the per-texel mean and variance. Medians over the
repeats. The default, 1024 texels of 64 rays, is one of the stage's blocks (gather_rays.BLOCK_RAYS);
with --texels 4096, as before the stage's blocks were made smaller, the passes' arrays are fresh
memory each round and cost more a ray.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.rays import kernels
from lightbake.rays.tracer import Tracer
from lightbake.stages import direct, gather_rays, patches, surface, texels, unwrap


def arguments(description: str) -> argparse.ArgumentParser:
    """The options of the gather-block benchmarks (this one and one_pass_gather.py)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--texels", type=int, default=1024, help="texels in the block (1024: one of the stage's)")
    ap.add_argument("--rays", type=int, default=64, help="gather rays a texel")
    ap.add_argument("--repeat", type=int, default=10)
    return ap


def gather_setup(scene_path: str, resolution: int):
    """What a gather block works on, made by the stages before it on one thread, medium quality:
    (scene, atlas, tracer, texels, patches, emitter sampler, hit table)."""
    s = Settings(quality="medium", resolution=resolution, threads=1)
    scene = load.load(scene_path)
    atlas = unwrap.unwrap(scene, s)
    tracer = Tracer(scene, 1, s.chunk_rays)
    tx = texels.texels(scene, atlas, tracer, np.random.default_rng(0))
    pt = patches.patches(tx, scene, atlas, s.patch_texels, tracer,
                         surface.texel_surface(scene, tx, surface.Surface(scene)))
    return scene, atlas, tracer, tx, pt, direct.EmitterSampler(scene, None), patches.hit_table(pt, tx)


def main(argv=None) -> int:
    a = arguments(__doc__.split("\n\n")[0]).parse_args(argv)
    scene, atlas, tracer, tx, pt, lights, pixels = gather_setup(a.scene, a.resolution)
    per = a.rays
    rows = np.flatnonzero(tx.valid)[:a.texels]
    m = len(rows) * per
    rng = np.random.default_rng(1)
    times: dict[str, list] = {}

    def step(name, fn):
        t = time.perf_counter()
        out = fn()
        times.setdefault(name, []).append(time.perf_counter() - t)
        return out

    direct = tracer.embree.__class__.__name__ == "Scene"
    for it in range(a.repeat + 1):
        if it == 1:
            times.clear()  # the first round compiles or loads the kernels
        keys = step("random numbers (origins)", lambda: rng.random((len(rows), per)))
        jitter = step("random numbers (directions)", lambda: rng.random((m, 2)))
        origin, ns, d = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
        o32, d32 = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32)
        step("rays (origins, directions, frame)",
             lambda: kernels.gather_rays(rows, per, keys, jitter, tx.sample_triangle, tx.sample_position,
                                         tx.sample_normal, tracer.geometric_normals, float(tracer.offset),
                                         tracer.centre, float(tracer.scale), origin, ns, d, o32, d32))
        prim, u, v, tf = np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)
        if direct:
            step("Embree cast", lambda: tracer.embree.intersect(o32, d32, np.zeros(0, np.float32), prim, u, v, tf))
            geom = prim
        else:
            r = step("Embree cast", lambda: tracer.embree.run(o32, d32, output=1))
            prim, geom, u, v, tf = r["primID"], r["geomID"], r["u"], r["v"], r["tfar"]
        tri, t, front = np.empty(m, np.int32), np.empty(m), np.empty(m, bool)
        step("hits", lambda: kernels.hits(prim, geom, u, v, tf, d32, float(tracer.scale), tracer.geometric_normals,
                                          np.zeros(0, np.int32), tri, u, v, t, front))
        j = step("patch met (sight lines included)",
                 lambda: patches.patch_of_hits(pt, tx, atlas, tri, u, v, tracer, (origin, d, t), pixels))
        h, weight, contrib = np.empty(m, np.int32), np.empty(m), np.empty((m, 3))
        step("MIS weights", lambda: kernels.gather_hits(tri, front, t, j, ns, d, lights.base, lights.power,
                                                        lights.double_sided, lights.areas, lights.total,
                                                        tracer.geometric_normals, lights.le, per, 16, np.zeros(3),
                                                        gather_rays.MISS, h, weight, contrib))
        step("mean and variance", lambda: gather_rays.mean_var(contrib, per))
    med = {k: statistics.median(v) / m * 1e9 for k, v in times.items()}
    total = sum(med.values())
    print(f"scene {a.scene}: {len(rows)} texels x {per} gather rays, one thread, median of {a.repeat}; "
          f"{'direct Embree calls' if direct else 'embreex'}")
    for k, v in med.items():
        print(f"{k:<34}{v:8.1f} ns a ray {v / total:7.1%}")
    cast = med["Embree cast"]
    print(f"{'total':<34}{total:8.1f} ns a ray; Embree's cast {cast / total:.0%}, the rest {total - cast:.0f} ns")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

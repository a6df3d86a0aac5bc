"""Shadowmask channels (issue 29): the cost of finding each light's reach (the farthest surface
its rays meet first: stages.shadowmask_channels.farthest_lit_distance, 4,096 rays over its cone)
and of the channel assignment itself.

    python benchmarks/shadowmask_channels.py [--scene FILE] [--lights 8] [--repeat 3]

Lights (half points, half spots of 0.6 rad aimed down) at random in the middle of the scene's
box (default: lightbake.fixtures.interior, 217,132 triangles, generated in a temporary folder);
64 lights with ranges of 1 to 4 m for the assignment. Medians of --repeat runs.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake.core.data import POINT, SPOT, Lights
from lightbake.io import load
from lightbake.rays.tracer import Tracer
from lightbake.stages import surface
from lightbake.stages.shadowmask_channels import assign_channels, farthest_lit_distance


def lights(rng, k: int, lo, hi, ranges=None) -> Lights:
    middle, half = (lo + hi) / 2, (hi - lo) / 4
    return Lights(names=[f"light{i}" for i in range(k)], kind=np.array([POINT, SPOT] * (k // 2) + [POINT] * (k % 2), np.int8),
                  position=middle + rng.uniform(-1, 1, (k, 3)) * half, direction=np.tile([0, -1.0, 0], (k, 1)),
                  intensity=np.ones((k, 3)), range=np.full(k, np.inf) if ranges is None else ranges,
                  inner_cone=np.zeros(k), outer_cone=np.full(k, 0.6))


def median_seconds(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", help="a glTF or GLB (default: the generated interior)")
    ap.add_argument("--lights", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as folder:
        path = a.scene
        if path is None:
            from lightbake.fixtures import interior
            path = Path(folder) / "interior.glb"
            interior.interior(path)
        scene = load.load(path)
    lo, hi = scene.bounds
    tracer = Tracer(scene, 2, 1 << 16, surface.Surface(scene), 0)
    try:
        some = lights(rng, a.lights, lo, hi)
        far = farthest_lit_distance(some, tracer, scene.diagonal)
        seconds = median_seconds(lambda: farthest_lit_distance(some, tracer, scene.diagonal), a.repeat)
    finally:
        tracer.close()
    print(f"farthest_lit_distance, {a.lights} lights on {scene.triangle_count} triangles: {seconds * 1000:.0f} ms "
          f"(median reach {np.median(far):.2f} m)")
    many = lights(rng, 64, lo, hi, rng.uniform(1, 4, 64))
    box = (np.asarray(lo), np.asarray(hi))
    result, warnings = assign_channels(many, box)
    t_assign = median_seconds(lambda: assign_channels(many, box), a.repeat)
    print(f"assign_channels, 64 lights: {t_assign * 1000:.0f} ms, {int(result.overlaps.sum()) // 2} overlapping "
          f"pairs, {len(warnings)} fell back")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

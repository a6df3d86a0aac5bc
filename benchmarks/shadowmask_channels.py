"""Shadowmask channels (issue 29): the cost of finding each light's nearest lit surface
(stages.shadowmask_channels.nearest_lit_distance, pruned by bounding balls, against visiting every
triangle) and of the channel assignment itself.

    python benchmarks/shadowmask_channels.py [--triangles 1000000] [--lights 8] [--repeat 3]

Small triangles (0.1 m across) scattered through a 20 m box, half the lights points and half
spots (0.6 rad, pointing down), placed at random in the box's middle; 64 lights with ranges of
1 to 4 m for the assignment. Medians of --repeat runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lightbake.core.data import POINT, SPOT, Lights
from lightbake.stages import shadowmask_channels
from lightbake.stages.shadowmask_channels import assign_channels, nearest_lit_distance


def lights(rng, k: int, spread: float, ranges=None) -> Lights:
    return Lights(names=[f"light{i}" for i in range(k)], kind=np.array([POINT, SPOT] * (k // 2) + [POINT] * (k % 2), np.int8),
                  position=rng.uniform(-spread, spread, (k, 3)), direction=np.tile([0, 0, -1.0], (k, 1)),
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
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--lights", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    tri = rng.uniform(-10, 10, (a.triangles, 1, 3)) + rng.uniform(-0.05, 0.05, (a.triangles, 3, 3))
    some = lights(rng, a.lights, 5.0)
    pruned = nearest_lit_distance(some, tri)
    t_pruned = median_seconds(lambda: nearest_lit_distance(some, tri), a.repeat)
    chunk = shadowmask_channels.CHUNK_TRIANGLES
    shadowmask_channels.CHUNK_TRIANGLES = a.triangles + 1  # one chunk: every triangle visited
    try:
        whole = nearest_lit_distance(some, tri)
        t_whole = median_seconds(lambda: nearest_lit_distance(some, tri), a.repeat)
    finally:
        shadowmask_channels.CHUNK_TRIANGLES = chunk
    assert np.array_equal(pruned, whole)
    print(f"nearest_lit_distance, {a.lights} lights x {a.triangles} triangles: pruned {t_pruned:.2f} s, "
          f"every triangle {t_whole:.2f} s (x{t_whole / t_pruned:.1f}), same distances")
    many = lights(rng, 64, 10.0, rng.uniform(1, 4, 64))
    box = (np.full(3, -10.0), np.full(3, 10.0))
    result, warnings = assign_channels(many, box)
    t_assign = median_seconds(lambda: assign_channels(many, box), a.repeat)
    print(f"assign_channels, 64 lights: {t_assign * 1000:.0f} ms, {int(result.overlaps.sum()) // 2} overlapping "
          f"pairs, {len(warnings)} fell back")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

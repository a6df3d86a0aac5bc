"""The solve on a scene of many groups of patches that exchange no light (stages.solve solves
each group apart, those of at most DENSE_MAX patches densely): fixtures.pebbles' 400 pebbles.

    python benchmarks/solve_groups.py [--count 400] [--resolution 256] [--repeat 3]

Prints the patch and group counts, then per repeat the solve's seconds, method, iterations and
error bound (emission plus 0.3 x albedo as the source, tolerance 1e-5, 64 form factor rays).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import scipy.sparse.csgraph as csgraph

from lightbake.core.settings import Settings
from lightbake.fixtures import pebbles
from lightbake.stages import solve

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import stages  # noqa: E402  (the tests' stage runner)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=400)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        r = stages.run(pebbles.pebbles(Path(d) / "pebbles.glb", a.count), Settings(resolution=a.resolution), ff_rays=64)
    source = r.patches.emission + 0.3 * r.patches.albedo
    groups = csgraph.connected_components(r.ff.matrix, directed=False)[0]
    print(f"patches {len(r.patches.area)}, groups {groups}")
    for _ in range(a.repeat):
        t = time.perf_counter()
        s = solve.solve(r.ff, r.patches.albedo, source, r.patches.area, 1e-5)
        print(f"solve {time.perf_counter() - t:.3f} s, {s.method}, {s.iterations} iterations, error bound {s.error_bound:.2e}")


if __name__ == "__main__":
    main()

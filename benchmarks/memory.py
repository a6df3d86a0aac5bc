"""Memory: the estimate run.resources makes before the heavy stages, against the peak resident
memory the bake then reaches (each configuration in a fresh process; the peak watermark is reset
after the imports and a small warm-up bake, and measured from the resident size then, so numpy,
Embree, OIIO and the compiled kernels' own footprint is not the bake's). Before the reset, what
the warm-up freed is returned to the system (gc, then glibc's malloc_trim): kept, the bake's first
arrays reused it unseen, and the peak depended on whether the warm-up had compiled numba's kernels
(256, 64, 16: 77 MB with an empty cache, 89 MB with a warm one; trimmed 85 and 96).

    python benchmarks/memory.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [("medium", 128, 64, 16), ("medium", 256, 64, 16), ("medium", 512, 64, 16), ("medium", 256, 256, 64),
           ("medium", 256, 1024, 16), ("medium", 512, 16, 256)]

CHILD = r"""
import json, resource, sys, tempfile
from pathlib import Path
from lightbake import Settings, bake, fixtures
from lightbake.io import load
from lightbake.run import resources
from lightbake.stages import unwrap
q, res, ff, g = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
s = Settings(quality=q, resolution=res, ff_rays=ff, gather_rays=g, emitter_samples=max(g // 4, 1), denoise=False)
scene = load.load(fixtures.CORNELL_BOX)
est = resources.estimate(scene, unwrap.unwrap(scene, s), s)["bytes"]
with tempfile.TemporaryDirectory() as d:  # a small bake first: numba's compiled kernels are loaded (or
    bake(fixtures.CORNELL_BOX, Path(d) / "o.glb",  # compiled) before the watermark is reset
         Settings(quality=q, resolution=16, ff_rays=ff, gather_rays=g, emitter_samples=max(g // 4, 1), denoise=False))

import ctypes, gc
gc.collect()
try:
    ctypes.CDLL("libc.so.6").malloc_trim(0)
except (OSError, AttributeError):  # not glibc: the freed memory stays counted in the base
    pass
import peak as peak_memory  # benchmarks/peak.py: the peak watermark reset past the imports
before = peak_memory.reset()
with tempfile.TemporaryDirectory() as d:
    bake(fixtures.CORNELL_BOX, Path(d) / "o.glb", s)
peak = peak_memory.since(before)
print(json.dumps({"estimate": est, "peak": peak}))
"""


def measure(cfg) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "benchmarks")}  # for peak.py
    r = subprocess.run([sys.executable, "-c", CHILD, *map(str, cfg)], capture_output=True, text=True, env=env, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    print(f"{'quality':<8}{'res':>5}{'ff':>6}{'gather':>7}{'estimate MB':>13}{'peak MB':>9}{'ratio':>7}")
    for cfg in CONFIGS:
        m = measure(cfg)
        print(f"{cfg[0]:<8}{cfg[1]:>5}{cfg[2]:>6}{cfg[3]:>7}{m['estimate'] / 1e6:>13.0f}{m['peak'] / 1e6:>9.0f}"
              f"{m['estimate'] / m['peak']:>7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

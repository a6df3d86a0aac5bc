"""Large textures: the load stage's seconds and the bake's peak memory for a scene of N quads, each
with a base colour texture of SIZE x SIZE 8-bit RGBA pixels (game assets carry 4K textures).

    python benchmarks/textures.py [--count 4] [--size 4096] [--repeat 3]

Each bake runs in a fresh process (draft, resolution 64: the textures are the work); the peak is
measured from after the imports and a warm-up bake (benchmarks/peak.py). Prints medians, and the
memory a texture would take as float32 RGBA beside what it takes as stored (8-bit).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from lightbake.fixtures import make_materials as mm

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, tempfile
from pathlib import Path
from lightbake import Settings, bake, fixtures
with tempfile.TemporaryDirectory() as d:  # the compiled kernels are loaded before the watermark
    bake(fixtures.CORNELL_BOX, Path(d) / "w.glb", Settings(quality="draft", resolution=16))
import peak
before = peak.reset()
with tempfile.TemporaryDirectory() as d:
    r = bake(sys.argv[1], Path(d) / "o.glb", Settings(quality="draft", resolution=64))
load = next(s["seconds"] for s in r.report["stages"] if s["name"] == "load")
print(json.dumps({"load": load, "total": r.report["seconds_total"], "peak": peak.since(before)}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=4)
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        p = mm.textured_quads(Path(d) / "textures.glb", a.count, a.size)
        env = {**os.environ, "PYTHONPATH": str(ROOT / "benchmarks")}  # for peak.py
        runs = [json.loads(subprocess.run([sys.executable, "-c", CHILD, str(p)], capture_output=True, text=True,
                                          check=True, cwd=ROOT, env=env).stdout.splitlines()[-1])
                for _ in range(a.repeat)]
        size_mb = p.stat().st_size / 1e6
    med = {k: statistics.median(r[k] for r in runs) for k in ("load", "total", "peak")}
    float32 = a.count * a.size * a.size * 16 / 2 ** 30
    print(f"{a.count} textures of {a.size}x{a.size} RGBA ({size_mb:.1f} MB file), draft bake at 64, median of {a.repeat}")
    print(f"load {med['load']:.2f} s, bake {med['total']:.2f} s, peak {med['peak'] / 2 ** 30:.2f} GiB "
          f"(the textures as float32 RGBA: {float32:.2f} GiB; as stored, 8-bit: {float32 / 4:.2f} GiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Cost growth (issue 7, item 2): bake time per stage and peak memory at 1x, 4x, 16x and 64x the
texels and patches of one scene, with the log-log slope of each against the texel count.

    python benchmarks/scaling.py [--base 64] [--steps 4] [--quality medium]

The Cornell box at atlas resolution base x 2^k (texels x 4 per step, and patches x 4 at a fixed
patch size); rays per patch and per texel stay fixed, so a stage whose work is per texel or per
patch should show a slope near 1, and a quadratic stage 2. Each size runs in a fresh process;
peak memory is VmHWM after resetting the watermark past the imports (as benchmarks/memory.py),
set beside the form-factor matrix's non-zeros, which memory should follow.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, tempfile
from lightbake import Settings, bake, fixtures
quality, res = sys.argv[1], int(sys.argv[2])
import peak  # benchmarks/peak.py
base = peak.reset()
with tempfile.TemporaryDirectory() as d:
    r = bake(fixtures.CORNELL_BOX, d + "/o.glb", Settings(quality=quality, resolution=res, denoise=False, threads=2))
stages = {s["name"]: s["seconds"] for s in r.report["stages"]}
print(json.dumps({"resolution": res, "texels": r.report["texels"], "patches": r.report["patches"],
                  "nnz": int(r.form_factors.matrix.nnz), "stages": stages,
                  "total": r.report["seconds_total"], "peak": peak.since(base)}))
"""


def slope(x, y):
    x, y = np.log(np.asarray(x, float)), np.log(np.maximum(np.asarray(y, float), 1e-9))
    return float(np.polyfit(x, y, 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", type=int, default=64)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--quality", default="medium")
    a = ap.parse_args(argv)
    rows = []
    for k in range(a.steps):
        res = a.base * 2 ** k
        env = {**os.environ, "PYTHONPATH": str(ROOT / "benchmarks")}  # for peak.py
        out = subprocess.run([sys.executable, "-c", CHILD, a.quality, str(res)], cwd=ROOT, capture_output=True,
                             text=True, check=True, env=env)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"resolution {res:5d}: {r['texels']:8d} texels {r['patches']:7d} patches {r['nnz']:10d} nnz "
              f"{r['total']:7.2f} s  peak {r['peak'] / 2**20:7.1f} MiB", flush=True)
    texels = [r["texels"] for r in rows]
    print("\nlog-log slope against texels (1: linear, 2: quadratic)")
    for name in rows[0]["stages"]:
        t = [r["stages"][name] for r in rows]
        if max(t) < 0.05:
            continue
        print(f"  {name:13s} {slope(texels, t):5.2f}   seconds {' '.join(f'{v:7.2f}' for v in t)}")
    print(f"  {'total':13s} {slope(texels, [r['total'] for r in rows]):5.2f}")
    print(f"  {'peak memory':13s} {slope(texels, [r['peak'] for r in rows]):5.2f}")
    print(f"  {'F non-zeros':13s} {slope(texels, [r['nnz'] for r in rows]):5.2f}")
    per = " ".join(f"{r['peak'] / max(r['nnz'], 1):.0f}" for r in rows)
    print(f"  memory per non-zero: {per} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""White furnaces: a closed box, every wall albedo rho and emitting Le = 1, baked at medium
quality; the answer is Le / (1 - rho) everywhere (shared/docs/references.md).

    python benchmarks/furnace.py [--resolution 64]

Prints per albedo the solver's method, iterations and error bound, the relative error of the
area-weighted mean lightmap and of the mean patch radiosity, and the fraction of texels within
4 of their own standard errors plus 0.5%.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=64)
    a = ap.parse_args(argv)
    print(f"{'rho':<7}{'solver':<20}{'iters':>6}{'bound':>10}{'lightmap mean':>15}{'patch mean':>12}{'texels ok':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for rho in (0.5, 0.9, 0.99, 0.999):
            r = bake(analytic.closed_box(tmp / "f.glb", rho, 1.0), tmp / "o.glb",
                     Settings(quality="medium", resolution=a.resolution))
            ref = 1 / (1 - rho)
            tx = r.texels
            w = tx.area[tx.valid]
            mean = (w @ r.gathered.value[tx.valid, 0]) / w.sum()
            B = (r.patches.area @ r.solution.radiosity[:, 0]) / r.patches.area.sum()
            err = np.abs(r.gathered.value[tx.valid, 0] - ref)
            ok = np.mean(err < 4 * r.gathered.std_error[tx.valid, 0] + 0.005 * ref)
            print(f"{rho:<7}{r.solution.method:<20}{r.solution.iterations:>6}{r.solution.error_bound:>10.1e}"
                  f"{mean / ref - 1:>+15.2e}{B / ref - 1:>+12.2e}{ok:>11.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Coverage of the texels' 95% half-widths on closed forms, decomposed (issue 30, reconciled):

    python benchmarks/coverage.py disk|furnace0.5|furnace0.9 [--seeds 0,1,2] [--target-error X] [--gather-rays N]

Per seed, at resolution 256: the share of texels whose luminance error against the closed form is
within the report's total half-width (as tests/test_coverage.py counts it) and with the gather's
standard error alone; the mean squared error beside the mean stated variance (sum over channels,
adaptive.luminance_error, and the quadrature sum), the mean squared propagated error, and the
median of err^2 / var (0.455 for a normal error whose variance is right).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import t as student

from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake
from lightbake.stages import adaptive


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--target-error", type=float)
    ap.add_argument("--gather-rays", type=int)
    a = ap.parse_args()
    extra = {k: v for k, v in (("target_error", a.target_error), ("gather_rays", a.gather_rays)) if v is not None}
    tmp = Path(tempfile.mkdtemp())
    radius, h, Le = 0.3, 0.5, 2.0
    if a.scene == "disk":
        p = analytic.plane_under_disk(tmp / "disk.glb", radius, h, Le)
    else:
        rho = float(a.scene.removeprefix("furnace"))
        p = analytic.closed_box(tmp / "f.glb", rho, 1.0, size=2.0, cells=8)
    for seed in (int(s) for s in a.seeds.split(",")):
        res = bake(p, tmp / "o.glb", Settings(resolution=256, seed=seed, **extra))
        tx = res.texels
        if a.scene == "disk":
            live = tx.sample_triangle >= 0
            q = np.nan_to_num(tx.sample_position)
            ref = np.where(live, Le * analytic.disk_reference(radius, h, np.hypot(q[..., 0], q[..., 1])), 0).sum(1) / live.sum(1)
            where = (res.scene.instance[tx.triangle] == 0) & tx.shown
        else:
            ref, where = np.full(len(tx), 1 / (1 - rho)), tx.shown
        y = res.gathered.value @ LUMINANCE
        err = (y - ref)[where]
        se = adaptive.luminance_error(res.gathered.std_error)[where]
        quad = np.sqrt((res.gathered.std_error ** 2) @ (LUMINANCE ** 2))[where]
        prop = res.propagated_error[where]
        probes = int(res.report["error"].get("propagated", {}).get("probes", 0)) or 1
        inflate = (student.ppf(0.975, probes) / adaptive.Z95) ** 2
        half = (res.half_width_total * np.maximum(y, adaptive.FLOOR * y[where].mean()))[where]
        total = se ** 2 + inflate * prop ** 2
        rounds = [(r["samples"], r["texels"]) for r in res.report["adaptive"].get("rounds", [])]
        print(f"{a.scene} seed {seed}: {int(where.sum())} texels, {len(np.unique(res.patches.texel_patch[where]))} patches, "
              f"rounds {rounds}")
        print(f"  covered: total {np.mean(np.abs(err) <= half):.4f}, gather alone {np.mean(np.abs(err) <= adaptive.Z95 * se):.4f}, "
              f"gather in quadrature {np.mean(np.abs(err) <= adaptive.Z95 * quad):.4f}")
        print(f"  mean err^2 {np.mean(err ** 2):.4g}; mean var {np.mean(se ** 2):.4g} (quadrature {np.mean(quad ** 2):.4g}), "
              f"propagated {np.mean(prop ** 2):.4g}; median err^2/var {np.median(err ** 2 / np.maximum(total, 1e-300)):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Coverage of the texels' 95% half-widths on closed forms, decomposed (issue 30, reconciled):

    python benchmarks/coverage.py disk|furnace0.5|furnace0.9 [--seeds 0,1,2] [--target-error X] [--gather-rays N]
    python benchmarks/coverage.py stiff0.999 [--seeds 0-99] [--resolution 64]
    python benchmarks/coverage.py cost SCENE.glb [--seeds 0-4]

Per seed, at resolution 256: the share of texels whose luminance error against the closed form is
within the report's total half-width (as tests/test_coverage.py counts it) and with the gather's
standard error alone; the mean squared error beside the mean stated variance (sum over channels,
adaptive.luminance_error, and the quadrature sum), the mean squared propagated error, and the
median of err^2 / var (0.455 for a normal error whose variance is right).

stiffRHO: the stiff furnace of tests/test_coverage.py's seeds test (resolution 64 there), where the
error is one shift of the room a bake. Per seed: the shift (area-weighted mean error), the shift
that first-order propagation of the patches' actual direct-light errors predicts (the exact answer
is 1 everywhere: dD = D - 1 is known, solved through the bake's own F), the exact first-order
standard error of the shift for independent patch errors of the stated variances (one adjoint solve,
sqrt(sum_i (A^-T c)_i^2 rho^2 var_i)), and the test's (the area-weighted mean of the texels'
sqrt(gather^2 + propagated^2)); then the mean of z^2 by ten seeds and overall, for both.

cost SCENE: default bakes of a file (one a seed, in one process: the first compiles nothing if
numba's cache is warm), the propagated error's seconds (report error.propagated.seconds) against
the bake's (seconds_total): each, and the median share.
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
    ap.add_argument("file", nargs="?")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--target-error", type=float)
    ap.add_argument("--gather-rays", type=int)
    ap.add_argument("--resolution", type=int, default=256)
    a = ap.parse_args()
    if a.scene == "cost":
        return cost(Path(a.file), a.seeds)
    if a.scene.startswith("stiff"):
        return stiff(float(a.scene.removeprefix("stiff")), a.seeds, a.resolution)
    extra = {k: v for k, v in (("target_error", a.target_error), ("gather_rays", a.gather_rays)) if v is not None}
    tmp = Path(tempfile.mkdtemp())
    radius, h, Le = 0.3, 0.5, 2.0
    if a.scene == "disk":
        p = analytic.plane_under_disk(tmp / "disk.glb", radius, h, Le)
    else:
        rho = float(a.scene.removeprefix("furnace"))
        p = analytic.closed_box(tmp / "f.glb", rho, 1.0, size=2.0, cells=8)
    for seed in seed_list(a.seeds):
        res = bake(p, tmp / "o.glb", Settings(resolution=a.resolution, seed=seed, **extra))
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


def seed_list(text: str) -> list[int]:
    """'0,1,2' or '0-99'."""
    if "-" in text:
        lo, hi = map(int, text.split("-"))
        return list(range(lo, hi + 1))
    return [int(s) for s in text.split(",")]


def cost(path: Path, seeds: str) -> int:
    tmp = Path(tempfile.mkdtemp())
    shares = []
    for seed in seed_list(seeds):
        r = bake(path, tmp / "o.glb", Settings(seed=seed)).report
        p, t = r["error"]["propagated"]["seconds"], r["seconds_total"]
        shares.append(p / t)
        print(f"{path.name} seed {seed}: propagated {p:.3f} s of {t:.2f} s ({100 * p / t:.1f}%)", flush=True)
    print(f"{path.name}: median share {100 * np.median(shares):.1f}%")
    return 0


def stiff(rho: float, seeds: str, resolution: int) -> int:
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from lightbake.run import errors
    from lightbake.stages import gather
    state = {}
    step = errors.propagated

    def keep(b):  # the bake's state: its patches' direct light and F, which the result does not hold
        step(b)
        state["b"] = b
    errors.propagated = keep
    tmp = Path(tempfile.mkdtemp())
    p = analytic.closed_box(tmp / "f.glb", rho, 1.0, size=2.0, cells=8)
    ref = 1 / (1 - rho)
    rows = []
    for seed in seed_list(seeds):
        res = bake(p, tmp / "o.glb", Settings(resolution=resolution, seed=seed))
        b, tx = state["b"], res.texels
        w = tx.area * tx.shown
        y = res.gathered.value @ LUMINANCE
        stated = np.sqrt((res.gathered.std_error @ LUMINANCE) ** 2 + res.propagated_error ** 2)
        shift = (w @ y) / w.sum() - ref
        area = b.pt.area
        dD = gather.patch_average(b.pt, b.tx, b.dl.value) @ LUMINANCE - 1.0
        var = gather.patch_variance(b.pt, b.tx, (np.sqrt(b.dl.variance) @ LUMINANCE) ** 2)
        A = (sp.identity(len(area)) - rho * b.ff.matrix.astype(np.float64)).tocsc()
        predicted = area @ spla.spsolve(A, rho * dD) / area.sum()
        g = spla.spsolve(A.T.tocsc(), area / area.sum())
        exact = np.sqrt((g ** 2) @ (rho ** 2 * var))
        gather_sd = (w @ (res.gathered.std_error @ LUMINANCE)) / w.sum()
        rows.append((shift, predicted, exact, (w @ stated) / w.sum(), gather_sd))
        print(f"seed {seed}: shift {shift:+.4g}, predicted from dD {predicted:+.4g}; exact sd {exact:.4g}, "
              f"stated (test's) {rows[-1][3]:.4g} (ratio {rows[-1][3] / exact:.3f}, gather's part {gather_sd:.3g})", flush=True)
    shift, predicted, exact, stated, _ = np.array(rows).T
    for a in range(0, len(rows), 10):
        s = slice(a, a + 10)
        print(f"seeds {a}-{min(a + 10, len(rows)) - 1}: mean z^2 by the stated sd {np.mean((shift[s] / stated[s]) ** 2):.2f}, "
              f"by the exact {np.mean((shift[s] / exact[s]) ** 2):.2f}")
    print(f"all {len(rows)}: mean z^2 stated {np.mean((shift / stated) ** 2):.3f}, exact {np.mean((shift / exact) ** 2):.3f}; "
          f"rms(shift - predicted) / rms(shift) {np.sqrt(np.mean((shift - predicted) ** 2) / np.mean(shift ** 2)):.4f}; "
          f"stated / exact sd: median {np.median(stated / exact):.3f}, range {min(stated / exact):.3f}-{max(stated / exact):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""White furnaces: a closed box, every wall albedo rho and emitting Le = 1, 2 m, each face an 8 x 8
grid of quads (768 triangles); the answer is Le / (1 - rho) everywhere (shared/docs/references.md).

    python benchmarks/furnace.py [--resolution 256] [--seeds 1] [--smooth]

Prints per albedo and setting (the defaults, 64 and 256 gather rays, draft): the solver's method
and error bound, the relative error of the area-weighted mean lightmap, the p95 of the texels'
relative 95% half-widths (the gather's alone, the propagated error alone and both together:
report error.texel_half_width, error.propagated, error.texel_half_width_total), the share of
texels whose error against 1 / (1 - rho) is within their total half-width, and the propagated
error's seconds against the bake's. --smooth: the box as one mesh with shared, averaged vertex
normals at its edges (shading normals tilted off the geometric ones, as a smooth-shaded export).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake

SETTINGS = {"defaults": {}, "gather 256": {"gather_rays": 256}, "draft": {"quality": "draft"}}


def smooth_box(path: Path, rho: float, cells: int = 8) -> Path:
    return analytic.smooth_closed_box(path, rho, 1.0, cells=cells)


def one(path: Path, out: Path, rho: float, settings: Settings) -> dict:
    r = bake(path, out, settings)
    ref = 1 / (1 - rho)
    tx = r.texels
    seen = tx.shown
    w = tx.area[seen]
    y = r.gathered.value[seen] @ LUMINANCE
    e = r.report["error"]
    covered = np.abs(y - ref) <= r.half_width_total[seen] * np.maximum(y, 1e-300)
    return {"method": r.solution.method, "bound": r.solution.error_bound, "mean": (w @ y) / w.sum() / ref - 1,
            "gather": e["texel_half_width"]["p95"], "propagated": e["propagated"]["p95"],
            "total": e["texel_half_width_total"]["p95"], "covered": float(covered.mean()),
            "prop_seconds": e["propagated"]["seconds"], "seconds": r.report["seconds_total"],
            "not_mc": ",".join(e["not_monte_carlo"]) or "-"}


def direct_light(seeds: int = 8) -> int:
    """The direct light's area-weighted mean on the smooth-normal box (emission 1, closed: 1)."""
    from lightbake.io import load
    from lightbake.rays.tracer import Tracer
    from lightbake.stages import direct, gather_rays, patches, texels, unwrap
    with tempfile.TemporaryDirectory() as tmp:
        path = smooth_box(Path(tmp) / "f.glb", 0.99)
        settings = Settings(resolution=128)
        scene = load.load(path)
        atlas = unwrap.unwrap(scene, settings)
        tracer = Tracer(scene, settings.threads)
        tx = texels.texels(scene, atlas, tracer, np.random.default_rng(0))
        pt = patches.patches(tx, scene, atlas, settings.patch_texels, tracer)
        v = np.flatnonzero(tx.valid)
        w = tx.area[v]
        lights = direct.EmitterSampler(scene)
        for ne, ng in ((4, 4), (16, 64), (16, 256)):
            means = []
            for k in range(seeds):
                rng = np.random.default_rng(k)
                m, _, _ = direct.emitters(scene, tx, tracer, lights, ne, ng, rng)
                gm = gather_rays.gather_rays_cast(scene, tx, pt, atlas, tracer, lights, ne, ng, rng, second=False)[0]
                means.append((w @ (m + gm[0])[v, 0]) / w.sum())
            means = np.array(means)
            print(f"emitter samples {ne:>3}, rays {ng:>4}: direct light mean - 1 = {means.mean() - 1:+.2e} "
                  f"+- {means.std(ddof=1) / np.sqrt(seeds):.1e} ({seeds} seeds)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--smooth", action="store_true")
    ap.add_argument("--albedo", type=float, nargs="*", default=[0.5, 0.9, 0.99, 0.999])
    ap.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--direct-light", action="store_true",
                    help="the smooth box's direct light alone (next-event samples and MIS-weighted cosine rays), "
                         "mean over 8 seeds at (emitter samples, rays) = (4, 4), (16, 64), (16, 256); the answer is 1")
    a = ap.parse_args(argv)
    if a.direct_light:
        return direct_light()
    print(f"{'rho':<7}{'setting':<12}{'seed':>5}{'solver':>19}{'bound':>9}{'mean err':>11}{'gather p95':>11}"
          f"{'prop p95':>10}{'total p95':>10}{'covered':>9}{'prop s':>8}{'bake s':>8}  not MC")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for rho in a.albedo:
            src = (smooth_box(tmp / "f.glb", rho) if a.smooth
                   else analytic.closed_box(tmp / "f.glb", rho, 1.0, size=2.0, cells=8))
            for name in a.settings:
                for seed in range(a.seeds):
                    s = Settings(resolution=a.resolution, seed=seed, **SETTINGS[name])
                    x = one(src, tmp / "o.glb", rho, s)
                    print(f"{rho:<7}{name:<12}{seed:>5}{x['method']:>19}{x['bound']:>9.1e}{x['mean']:>+11.2e}"
                          f"{x['gather'] or float('nan'):>11.2e}{x['propagated']:>10.2e}{x['total']:>10.2e}{x['covered']:>9.3f}"
                          f"{x['prop_seconds']:>8.2f}{x['seconds']:>8.2f}  {x['not_mc']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

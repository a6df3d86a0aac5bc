"""Seams: the steps across chart boundaries on smooth surfaces, before and after stitching, and the
lighting's own change over a texel there (the report's `seams`), for the fixtures.

    python benchmarks/seams.py [--quality medium] [--resolution 256] [--bound 3] [--moves] [--directional]
        [--packing footprints|xatlas] [SCENE ...]

Relative luminance steps as bilinear filtering shows them at each side's uv (stages.seams.measure),
mean and 95th percentile over the seam points, and the seconds the seams stage took. --bound sets
stages.seams.BOUND, how many of its standard errors a texel may move (inf: unbounded, the stitch
before issue 30). --moves also bakes each scene unstitched and prints how far stitching moved the
texels it changed, in their own standard errors (the gather's, luminance: LUMINANCE . se): the
share within 3, the 99th percentile and the largest (texels with se 0 left out: no bound holds
them), and the stitch's seconds with the standard errors and without (median of 3, one process).
--directional bakes with directional lightmaps and prints the vectors' steps too (the
report's seams.directional: the largest channel's absolute step, mean and 95th percentile).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake import Settings, bake
from lightbake.core.colour import LUMINANCE
from lightbake.stages import lightmap, seams

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["fixtures/blender/curved.glb", "fixtures/blender/materials.glb", "fixtures/materials/sphere_torus.glb",
          "fixtures/blender/hierarchy_yup.glb", "fixtures/blender/cornell.glb"]


def _moves(stitched, plain) -> str:
    tx = stitched.texels
    rows = np.flatnonzero(tx.shown)

    def at(images):
        return np.stack([images[a][y, x] for a, y, x in zip(tx.atlas[rows], tx.y[rows], tx.x[rows])]).astype(np.float64)
    before = at(plain.lightmaps.images)
    change = np.abs((at(stitched.lightmaps.images) - before) @ LUMINANCE)
    se = stitched.gathered.std_error[rows] @ LUMINANCE
    moved = (change > 1e-6 * np.abs(before @ LUMINANCE).max()) & (se > 0)
    if not moved.any():
        return "  no texel moved"
    z = change[moved] / se[moved]
    found = seams.live(seams.find(plain.scene, plain.atlas), plain.lightmaps.coverage, plain.atlas, plain.texels)
    se_images = lightmap.images(plain.texels, plain.atlas, plain.gathered.std_error)[0]
    seconds = {}
    for name, kw in (("bounded", {"std_error": se_images}), ("unbounded", {})):
        times = []
        for _ in range(3):
            t = time.perf_counter()
            seams.stitch(plain.lightmaps.images, plain.lightmaps.coverage, found, plain.atlas, **kw)
            times.append(time.perf_counter() - t)
        seconds[name] = float(np.median(times))
    return (f"  moved {int(moved.sum())} texels: {(z <= 3 * (1 + 1e-5)).mean():.4f} within 3 se, "
            f"p99 {np.percentile(z, 99):.2f} se, largest {z.max():.2f} se; stitch {seconds['bounded']:.3f} s "
            f"(without std_error {seconds['unbounded']:.3f} s, median of 3, ratio {seconds['bounded'] / seconds['unbounded']:.1f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="*", default=SCENES)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--bound", type=float, default=seams.BOUND)
    ap.add_argument("--moves", action="store_true")
    ap.add_argument("--directional", action="store_true")
    ap.add_argument("--packing", default=Settings().packing, choices=("footprints", "xatlas"))
    a = ap.parse_args(argv)
    seams.BOUND = a.bound
    print(f"bound {a.bound} standard errors")
    print(f"{'scene':<40} {'edges':>6} {'points':>7} {'step before':>12} {'p95':>6} {'after':>8} {'p95':>7} "
          f"{'inside':>7} {'p95':>6} {'seconds':>8}")
    with tempfile.TemporaryDirectory() as d:
        for scene in a.scenes:
            path = Path(scene) if Path(scene).is_absolute() else ROOT / scene
            settings = Settings(quality=a.quality, resolution=a.resolution, directional=a.directional, packing=a.packing)
            r = bake(path, Path(d) / "o.glb", settings)
            s = r.report["seams"]
            seconds = next(x["seconds"] for x in r.report["stages"] if x["name"] == "seams")
            if s is None:
                print(f"{scene:<40} no seam")
                continue
            print(f"{scene:<40} {s['edges']:>6} {s['points']:>7} {s['mean_step_before']:>12.4f} {s['p95_before']:>6.3f} "
                  f"{s['mean_step_after']:>8.4f} {s['p95_after']:>7.4f} {s['mean_inside']:>7.4f} {s['p95_inside']:>6.3f} "
                  f"{seconds:>8.3f}")
            if a.directional and s.get("directional"):
                v = s["directional"]
                print(f"  vectors: step before {v['mean_step_before']:.4f} (p95 {v['p95_before']:.3f}), "
                      f"after {v['mean_step_after']:.4f} (p95 {v['p95_after']:.4f})")
            if a.moves:
                import dataclasses
                plain = bake(path, Path(d) / "plain" / "o.glb", dataclasses.replace(settings, seams=False))
                print(_moves(r, plain))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

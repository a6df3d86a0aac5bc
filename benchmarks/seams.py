"""Seams: the steps across chart boundaries on smooth surfaces, before and after stitching, and the
lighting's own change over a texel there (the report's `seams`), for the fixtures.

    python benchmarks/seams.py [--quality medium] [--resolution 256] [SCENE ...]

Relative luminance steps as bilinear filtering shows them at each side's uv (stages.seams.measure),
mean and 95th percentile over the seam points, and the seconds the seams stage took.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from lightbake import Settings, bake

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["fixtures/blender/curved.glb", "fixtures/blender/materials.glb", "fixtures/materials/sphere_torus.glb",
          "fixtures/blender/hierarchy_yup.glb", "fixtures/blender/cornell.glb"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="*", default=SCENES)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--resolution", type=int, default=256)
    a = ap.parse_args(argv)
    print(f"{'scene':<40} {'edges':>6} {'points':>7} {'step before':>12} {'p95':>6} {'after':>8} {'p95':>7} "
          f"{'inside':>7} {'p95':>6} {'seconds':>8}")
    with tempfile.TemporaryDirectory() as d:
        for scene in a.scenes:
            path = Path(scene) if Path(scene).is_absolute() else ROOT / scene
            r = bake(path, Path(d) / "o.glb", Settings(quality=a.quality, resolution=a.resolution))
            s = r.report["seams"]
            seconds = next(x["seconds"] for x in r.report["stages"] if x["name"] == "seams")
            if s is None:
                print(f"{scene:<40} no seam")
                continue
            print(f"{scene:<40} {s['edges']:>6} {s['points']:>7} {s['mean_step_before']:>12.4f} {s['p95_before']:>6.3f} "
                  f"{s['mean_step_after']:>8.4f} {s['p95_after']:>7.4f} {s['mean_inside']:>7.4f} {s['p95_inside']:>6.3f} "
                  f"{seconds:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

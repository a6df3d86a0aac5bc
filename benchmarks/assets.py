"""Real assets' sizes (issue 19, item 5): for each scene, the atlas xatlas alone makes for
--resolution N, the atlases lightbake makes (at most N a side), and `lightbake info`'s texel and
patch counts against the bake's, with the time each took.

    python benchmarks/assets.py [--resolution 256] [--pebbles 400]

Scenes: a ground with --pebbles small separate spheres (many small charts, as big assets have),
the Khronos WaterBottle and the Blender-exported LowPoly scene (fixtures/assets).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake import Settings, bake
from lightbake.fixtures.pebbles import pebbles
from lightbake.io import load
from lightbake.run import info
from lightbake.stages import unwrap

ASSETS = Path(__file__).resolve().parents[1] / "fixtures" / "assets"


def xatlas_alone(scene, resolution: int) -> int:
    """The side of the atlas xatlas makes for `resolution` by itself (its own density estimate)."""
    import xatlas
    atlas = xatlas.Atlas()
    for i in range(len(scene.instances)):
        v, f = unwrap._instance_vertices(scene, i)
        atlas.add_mesh(((v - scene.bounds.mean(0)) / scene.diagonal).astype(np.float32), f.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding, pack.bilinear, pack.blockAlign = resolution, 2, True, False
    atlas.generate(xatlas.ChartOptions(), pack)
    return max(atlas.width, atlas.height)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--pebbles", type=int, default=400)
    a = ap.parse_args()
    settings = Settings(quality="draft", resolution=a.resolution, denoise=False)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenes = {f"pebbles ({a.pebbles})": pebbles(tmp / "pebbles.glb", a.pebbles),
                  "WaterBottle": ASSETS / "WaterBottle" / "WaterBottle.gltf",
                  "LowPoly": ASSETS / "LowPoly" / "low-poly.gltf"}
        print(f"--resolution {a.resolution}, draft")
        print(f"{'scene':<16} {'triangles':>9} {'xatlas alone':>12}  {'lightbake atlases':<22} "
              f"{'info texels':>11} {'bake texels':>11} {'ratio':>6} {'info patches':>12} {'bake patches':>12} "
              f"{'ratio':>6} {'info s':>7} {'bake s':>7}")
        for name, path in scenes.items():
            scene = load.load(path)
            alone = xatlas_alone(scene, a.resolution)
            t = time.perf_counter()
            est = info.describe(path, settings)
            t_info = time.perf_counter() - t
            t = time.perf_counter()
            r = bake(path, tmp / "out.glb", settings)
            t_bake = time.perf_counter() - t
            sizes = ", ".join(f"{x['width']}x{x['height']}" for x in r.report["lightmaps"])
            print(f"{name:<16} {scene.triangle_count:>9} {alone:>12}  {sizes:<22} {est['texels_estimate']:>11} "
                  f"{r.report['texels']:>11} {est['texels_estimate'] / r.report['texels']:>6.3f} "
                  f"{est['patches_estimate']:>12} {r.report['patches']:>12} "
                  f"{est['patches_estimate'] / r.report['patches']:>6.3f} {t_info:>7.2f} {t_bake:>7.2f}", flush=True)


if __name__ == "__main__":
    main()

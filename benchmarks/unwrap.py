"""Unwrap of curved meshes (issue 7, item 3): xatlas in one pass against the two-step unwrap
(each mesh charted on its own in worker processes, cached by content), cold and warm.

    python benchmarks/unwrap.py [--tori 8] [--segments 64]

Tori of segments^2 x 2 triangles each, 0.02 m texels, 2 threads.

Packing of real assets (issue 26): per asset and --resolution, the atlases, the covered texels,
each atlas's used share (covered texels over its area, as the report's lightmaps[k].used) and the
unwrap's seconds, on the geometry the bake unwraps (double-sided sheets with their back copies).

    python benchmarks/unwrap.py --assets [NAME ...] [--resolutions 256 512 1024] [--unwrap FILE] [--nets | --no-nets]
        [--packing xatlas|footprints] [--json OUT]

NAME: WaterBottle, LowPoly, helmet, truck, interior, interior-decimated (default: all). --unwrap
FILE runs another version of baker/stages/unwrap.py in its place (the "before" figures:
`git show ac9e879:baker/stages/unwrap.py > /tmp/unwrap_before.py`). --nets sets unwrap.NETS
true (xatlas's charts joined into nets, stages.nets), --no-nets false (packed as they are); the
default is the tree's (off).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.fixtures.make_materials import torus
from lightbake.io import gltfdoc, load
from lightbake.stages import unwrap

ROOT = Path(__file__).resolve().parents[1]



ASSETS = ROOT / "fixtures" / "assets"


def asset(name: str, folder: Path) -> Path:
    """The file of a named asset, written into folder where it is generated."""
    from lightbake.fixtures import interior, standins
    if name == "WaterBottle":
        return ASSETS / "WaterBottle" / "WaterBottle.gltf"
    if name == "LowPoly":
        return ASSETS / "LowPoly" / "low-poly.gltf"
    path = folder / f"{name}.glb"
    {"helmet": standins.helmet, "truck": standins.truck, "interior": interior.interior,
     "interior-decimated": standins.decimated_interior}[name](path)
    return path


NAMES = ("WaterBottle", "LowPoly", "helmet", "truck", "interior", "interior-decimated")


def baked_geometry(path: Path, settings: Settings):
    """The scene as the bake unwraps it (double-sided sheets seen from behind get back copies)."""
    from lightbake.core.seeds import Seeds
    from lightbake.rays.tracer import Tracer
    from lightbake.stages import sides, surface
    scene = load.load(path)
    seeds = Seeds.of(settings.seed)
    tracer = Tracer(scene, settings.threads, settings.chunk_rays, surface.Surface(scene), seeds.tracer)
    try:
        if scene.materials.double_sided[scene.material].any():
            seen = sides.back_visible(scene, tracer, seeds.sides)
            if seen.any():
                scene, _ = sides.add_back_faces(scene, seen)
    finally:
        tracer.close()
    return scene


def packing(names, resolutions, unwrap_file: str | None, out: str | None, padding: int | None = None,
            nets: bool = True, packer: str = "xatlas") -> int:
    import importlib.util
    import json

    from lightbake.stages import texels
    module = unwrap
    if unwrap_file:
        spec = importlib.util.spec_from_file_location("unwrap_other", unwrap_file)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    if hasattr(module, "NETS"):
        module.NETS = nets
    rows = []
    print(f"unwrap: {unwrap_file or 'this tree'}{'' if nets else ', nets off'}")
    print(f"{'asset':<20} {'triangles':>9} {'res':>5} {'atlases':>12} {'texels':>8} {'used min':>8} {'used all':>8} "
          f"{'unwrap s':>8}")
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            path = asset(name, Path(d))
            for res in resolutions:
                settings = Settings(resolution=res, packing=packer, **({} if padding is None else {"padding": padding}))
                scene = baked_geometry(path, settings)
                t = time.perf_counter()
                atlas = module.unwrap(scene, settings)
                seconds = time.perf_counter() - t
                tx = texels.texels(scene, atlas, None, np.random.default_rng(0))
                used = texels.used_share(tx, atlas.sizes) if hasattr(texels, "used_share") else \
                    [float((tx.lookup[tx.offset[k]:tx.offset[k + 1]] >= 0).mean()) for k in range(len(atlas.sizes))]
                pixels = int((tx.lookup >= 0).sum())
                whole = pixels / float(np.prod(atlas.sizes, axis=1).sum())
                sizes = f"{len(atlas.sizes)} x {atlas.sizes[0][0]}x{atlas.sizes[0][1]}"
                rows.append({"asset": name, "triangles": scene.triangle_count, "resolution": res,
                             "atlases": atlas.sizes.tolist(), "texels": pixels, "used": [float(u) for u in used],
                             "used_all": whole, "unwrap_seconds": seconds})
                print(f"{name:<20} {scene.triangle_count:>9} {res:>5} {sizes:>12} {pixels:>8} {min(used):>8.3f} "
                      f"{whole:>8.3f} {seconds:>8.2f}", flush=True)
    if out:
        Path(out).write_text(json.dumps(rows, indent=1))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tori", type=int, default=8)
    ap.add_argument("--segments", type=int, default=64)
    ap.add_argument("--assets", nargs="*", default=None, help="packing of these assets (none named: all)")
    ap.add_argument("--resolutions", nargs="+", type=int, default=[256, 512, 1024])
    ap.add_argument("--unwrap", default=None, help="another baker/stages/unwrap.py to run in place of this tree's")
    ap.add_argument("--json", default=None)
    ap.add_argument("--padding", type=int, default=None, help="--padding of the bakes (default: the default)")
    ap.add_argument("--packing", default=Settings().packing, choices=("xatlas", "footprints"), help="--packing of the bakes")
    ap.add_argument("--nets", action=argparse.BooleanOptionalAction, default=unwrap.NETS,
                    help="unwrap.NETS: xatlas's charts joined into nets (default: the tree's, off)")
    a = ap.parse_args(argv)
    if a.assets is not None:
        return packing(a.assets or NAMES, a.resolutions, a.unwrap, a.json, a.padding, a.nets, a.packing)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        doc = gltfdoc.new_document()
        blob = gltfdoc.Blob(doc)
        m = gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
        for k in range(a.tori):
            p, n, uv, f = torus(1.0, 0.3, (3.0 * k, 0, 0), rings=a.segments, segments=a.segments)
            gltfdoc.add_node(doc, f"t{k}", gltfdoc.add_mesh(blob, f"t{k}", p, f, m, n, uv.astype(np.float32)))
        blob.finish().save_binary(str(d / "tori.glb"))
        s = load.load(d / "tori.glb")
        print(f"{a.tori} tori, {s.triangle_count} triangles")
        unwrap.TWO_STEP_TRIANGLES = 1
        runs = (("one pass (xatlas on all cores)", 2, None), ("two steps, 1 process, cache cold", 1, d / "c1"),
                ("two steps, 2 processes, cache cold", 2, d / "c2"), ("two steps, cache warm", 2, d / "c2"))
        for label, threads, cache in runs:
            t = time.perf_counter()
            atlas = unwrap.unwrap(s, Settings(texel_size=0.02, threads=threads, cache=str(cache) if cache else None))
            print(f"{label:36s} {time.perf_counter() - t:6.2f} s  atlas {atlas.sizes.tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

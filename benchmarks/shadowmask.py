"""Shadowmask (issue 29): what stages.shadowmask adds to a bake of the Cornell box at the default
settings with one point light under its ceiling lamp: the shadow rays, the stage's time against
stages.direct.punctual's for the same light (same samples, one ray each, plus its shading), the
images' dilation and the PNG encoding.

    python benchmarks/shadowmask.py [--repeat 5] [--threads N]

Medians of --repeat runs, after one warm-up (Embree's scene and numpy's first calls).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import gltfdoc, load
from lightbake.io.images import encode_shadowmask
from lightbake.rays.tracer import Tracer
from lightbake.stages import texels as texels_stage
from lightbake.stages import unwrap
from lightbake.stages.direct import punctual
from lightbake.stages.shadowmask import images, shadowmask

LAMP = (0.0, 0.5, 0.0)  # metres: under the Cornell box's ceiling lamp (y = 0.548)


def cornell_with_lamp(folder: Path) -> Path:
    doc = gl.GLTF2.load(str(fixtures.CORNELL_BOX))
    doc.extensions = {**(doc.extensions or {}), "KHR_lights_punctual": {"lights": [
        {"type": "point", "intensity": 0.2, "name": "lamp"}]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    doc.nodes.append(gl.Node(name="lamp", translation=list(LAMP), extensions={"KHR_lights_punctual": {"light": 0}}))
    doc.scenes[doc.scene or 0].nodes.append(len(doc.nodes) - 1)
    out = folder / "cornell_lamp.glb"
    doc.save_binary(str(out))
    return out


def median_seconds(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    settings = Settings() if args.threads is None else Settings(threads=args.threads)
    with tempfile.TemporaryDirectory() as d:
        scene = load.load(cornell_with_lamp(Path(d)))
        atlas = unwrap.unwrap(scene, settings)
        tracer = Tracer(scene, settings.threads)
        tx = texels_stage.texels(scene, atlas, tracer, np.random.default_rng(0))
        channel = np.array([0], np.int8)
        sm = shadowmask(tx, tracer, scene.lights, channel)
        live = int((tx.sample_triangle >= 0).sum())
        t_mask = median_seconds(lambda: shadowmask(tx, tracer, scene.lights, channel), args.repeat)
        t_direct = median_seconds(lambda: punctual(scene, tx, tracer), args.repeat)
        _, direct_rays = punctual(scene, tx, tracer)
        t_images = median_seconds(lambda: images(tx, atlas, sm.visibility), args.repeat)
        imgs = images(tx, atlas, sm.visibility)
        t_png = median_seconds(lambda: [encode_shadowmask(i) for i in imgs], args.repeat)
        tracer.close()
    print(f"Cornell box, default settings (threads {settings.threads}), one point light at {LAMP}: "
          f"{len(tx)} texels, {live} live samples, atlas {' '.join(f'{w}x{h}' for w, h in atlas.sizes)}")
    print(f"shadowmask stage: {int(sm.rays[0])} shadow rays, {t_mask * 1e3:.1f} ms (median of {args.repeat}); "
          f"mean visibility {sm.mean[0]:.3f}, lit {sm.lit[0]:.3f}, shadowed {sm.shadowed[0]:.3f} of the area")
    print(f"direct.punctual for the same light: {direct_rays} shadow rays, {t_direct * 1e3:.1f} ms; "
          f"ratio shadowmask / punctual {t_mask / t_direct:.2f}")
    print(f"images (scatter + dilation, {len(imgs)} atlas): {t_images * 1e3:.1f} ms; PNG encoding {t_png * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Shadowmask (issue 29): what stages.shadowmask adds to a bake of the Cornell box at the default
settings with one point light under its ceiling lamp: the shadow rays, the stage's time against
stages.direct.punctual's for the same light (same samples, one ray each, plus its shading), the
stage again taking the direct light's rays (direct.punctual_keeping: as a bake runs it), the
images' dilation and the PNG encoding. --spot makes the lamp a spot pointing down (outer cone
--cone radians): the stage then casts the facing samples outside the cone itself.

    python benchmarks/shadowmask.py [--repeat 5] [--threads N] [--spot [--cone 0.5]]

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
from lightbake.stages.direct import punctual, punctual_keeping
from lightbake.stages.shadowmask import images, shadowmask

LAMP = (0.0, 0.5, 0.0)  # metres: under the Cornell box's ceiling lamp (y = 0.548)


def cornell_with_lamp(folder: Path, cone: float | None = None) -> Path:
    """The Cornell box with a point lamp at LAMP, or a spot there pointing down (outer cone `cone`
    radians, inner half of it)."""
    doc = gl.GLTF2.load(str(fixtures.CORNELL_BOX))
    lamp = {"type": "point", "intensity": 0.2, "name": "lamp"}
    if cone is not None:
        lamp.update(type="spot", spot={"innerConeAngle": cone / 2, "outerConeAngle": cone})
    doc.extensions = {**(doc.extensions or {}), "KHR_lights_punctual": {"lights": [lamp]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    down = [-0.5 ** 0.5, 0.0, 0.0, 0.5 ** 0.5]  # a spot's -z turned to -y
    doc.nodes.append(gl.Node(name="lamp", translation=list(LAMP), rotation=down if cone is not None else None,
                             extensions={"KHR_lights_punctual": {"light": 0}}))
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
    ap.add_argument("--spot", action="store_true", help="the lamp a spot pointing down")
    ap.add_argument("--cone", type=float, default=0.5, help="the spot's outer cone, radians")
    args = ap.parse_args(argv)
    settings = Settings() if args.threads is None else Settings(threads=args.threads)
    with tempfile.TemporaryDirectory() as d:
        scene = load.load(cornell_with_lamp(Path(d), args.cone if args.spot else None))
        atlas = unwrap.unwrap(scene, settings)
        tracer = Tracer(scene, settings.threads)
        tx = texels_stage.texels(scene, atlas, tracer, np.random.default_rng(0))
        channel = np.array([0], np.int8)
        sm = shadowmask(tx, tracer, scene.lights, channel)
        live = int((tx.sample_triangle >= 0).sum())
        t_mask = median_seconds(lambda: shadowmask(tx, tracer, scene.lights, channel), args.repeat)
        t_direct = median_seconds(lambda: punctual(scene, tx, tracer), args.repeat)
        _, direct_rays, kept = punctual_keeping(scene, tx, tracer, keep_rays_of=[0])
        taken = shadowmask(tx, tracer, scene.lights, channel, kept.select([0]))
        if not np.array_equal(taken.visibility, sm.visibility):
            raise SystemExit("shadowmask: the rays taken from the direct light gave another visibility")
        t_taken = median_seconds(lambda: shadowmask(tx, tracer, scene.lights, channel, kept.select([0])), args.repeat)
        t_images = median_seconds(lambda: images(tx, atlas, sm.visibility), args.repeat)
        imgs = images(tx, atlas, sm.visibility)
        t_png = median_seconds(lambda: [encode_shadowmask(i) for i in imgs], args.repeat)
        tracer.close()
    kind = f"a spot (outer cone {args.cone} rad) pointing down" if args.spot else "a point light"
    print(f"Cornell box, default settings (threads {settings.threads}), {kind} at {LAMP}: "
          f"{len(tx)} texels, {live} live samples, atlas {' '.join(f'{w}x{h}' for w, h in atlas.sizes)}")
    print(f"shadowmask stage: {int(sm.rays[0])} shadow rays, {t_mask * 1e3:.1f} ms (median of {args.repeat}); "
          f"mean visibility {sm.mean[0]:.3f}, lit {sm.lit[0]:.3f}, shadowed {sm.shadowed[0]:.3f} of the area")
    print(f"direct.punctual for the same light: {direct_rays} shadow rays, {t_direct * 1e3:.1f} ms; "
          f"ratio shadowmask / punctual {t_mask / t_direct:.2f}")
    print(f"shadowmask stage taking the direct light's rays (as a bake runs it): {int(taken.rays[0])} rays cast, "
          f"{int(taken.rays_reused[0])} taken, {t_taken * 1e3:.1f} ms; the same visibility bit for bit")
    print(f"images (scatter + dilation, {len(imgs)} atlas): {t_images * 1e3:.1f} ms; PNG encoding {t_png * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

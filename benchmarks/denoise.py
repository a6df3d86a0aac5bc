"""The denoiser (lightmap.denoise): its cost per pixel by image size, and what it does to a bake's
error against a converged bake of the same scene.

    python benchmarks/denoise.py [SCENE] [--resolution 256] [--repeat 3] [--ff-rays N --gather-rays N --emitter-samples N]

First, OIDN's RTLightmap filter on random images of a few sizes, median seconds over the
repeats, in microseconds a pixel (small images cost more a pixel). Then the scene is baked at
medium quality without denoising, and again converged (1,024 gather rays, 256 emitter samples):
lightmap.denoise runs on the noisy bake's images (timed, median of the repeats) and the relative
RMS error against the converged images is printed before and after, over the covered texels:
after denoising as the bake does, each texel within a 95% confidence interval of its own
estimate (lightmap.noise_band: Student's t quantile times its standard error), and after
denoising unbounded.

    python benchmarks/city.py --buildings 100 --subdivide 8 --write /tmp/city.glb
    python benchmarks/denoise.py /tmp/city.glb        (a city of small charts, where unbounded hurt)
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.run.bake import bake
from lightbake.stages import lightmap

ROOT = Path(__file__).resolve().parents[1]


SIZES = (24, 36, 80, 160, 320)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=str(ROOT / "fixtures" / "blender" / "cornell.glb"))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    for name in ("ff-rays", "gather-rays", "emitter-samples"):
        ap.add_argument(f"--{name}", type=int, help="the noisy bake's, instead of medium quality's")
    a = ap.parse_args(argv)
    import pyoidn
    rng = np.random.default_rng(0)
    print("OIDN RTLightmap on a random image:")
    for n in SIZES:
        img = rng.random((n, n, 3)).astype(np.float32)
        pyoidn.denoise(img, filter_type="RTLightmap")
        ts = []
        for _ in range(max(a.repeat, 3)):
            t = time.perf_counter()
            pyoidn.denoise(img, filter_type="RTLightmap")
            ts.append(time.perf_counter() - t)
        s = statistics.median(ts)
        print(f"  {n:4d} x {n:<4d} {s * 1e3:8.2f} ms {s / (n * n) * 1e6:6.2f} us a pixel")
    with tempfile.TemporaryDirectory() as d:
        s = Settings(quality="medium", resolution=a.resolution, denoise=False, ff_rays=a.ff_rays,
                     gather_rays=a.gather_rays, emitter_samples=a.emitter_samples)
        noisy = bake(a.scene, Path(d) / "noisy.glb", s)
        ref = bake(a.scene, Path(d) / "ref.glb", s.replace(gather_rays=1024, emitter_samples=256,
                                                           ff_rays=max(s.rays("ff_rays"), 256)))
    imgs, cov, charts = lightmap.images(noisy.texels, noisy.atlas, noisy.gathered.value, noisy.patches.texel_region)
    sigmas = lightmap.images(noisy.texels, noisy.atlas, noisy.gathered.std_error, noisy.patches.texel_region)[0]
    from lightbake.run.bake import noise_samples
    band = lightmap.noise_band(noise_samples(noisy.scene, s))
    refs, _, _ = lightmap.images(ref.texels, ref.atlas, ref.gathered.value, ref.patches.texel_region)
    ts, out = [], None
    for _ in range(a.repeat):
        t = time.perf_counter()
        out = [lightmap.denoise(i, c, ch, sg, band) for i, c, ch, sg in zip(imgs, cov, charts, sigmas)]
        ts.append(time.perf_counter() - t)
    unbounded = [lightmap.denoise(i, c, ch) for i, c, ch in zip(imgs, cov, charts)]

    def err(images):
        num = sum(float(((x[c] - r[c]) ** 2).sum()) for x, r, c in zip(images, refs, cov))
        den = sum(float((r[c] ** 2).sum()) for r, c in zip(refs, cov))
        return np.sqrt(num / den)
    pixels = sum(int(c.sum()) for c in cov)
    regions = len(np.unique(np.concatenate([ch[c] for ch, c in zip(charts, cov)])))
    print(f"scene {a.scene} at {a.resolution}: {pixels} covered texels, {regions} regions")
    print(f"  denoise {statistics.median(ts):.3f} s (median of {a.repeat})")
    print(f"  relative RMS error against the converged bake: noisy {err(imgs):.4f}, denoised {err(out):.4f} "
          f"({'unbounded: too few samples for an estimate of the noise' if band is None else f'within {band:.2f} standard errors'}, "
          f"as the bake does; unbounded {err(unbounded):.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

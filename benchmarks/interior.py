"""A Sponza-size interior (issue 20): the whole bake beside bare Embree's time for the same rays,
each stage's share, the denoised lightmap's error against a converged bake, and the log-log slope
of time and memory against the texel count.

    python benchmarks/interior.py [--detail 1.0] [--fine 0.1] [--threads 2] [--json FILE]
    python benchmarks/interior.py --write interior.glb      (the scene alone: about 217,000 triangles)
    python benchmarks/interior.py --decimated --fine 0.4 --no-error --no-slope   (its decimated copy)

The scene is lightbake.fixtures.interior (a courtyard open to the sky, two storeys of arcades,
aisles, stairs, thin railings, two lamp-lit rooms) under a white sky, baked at the default
settings and at --texel-size FINE metres. Each bake runs in a fresh process (its peak memory is
VmHWM after resetting the watermark past the imports, benchmarks/peak.py). In the same run, bare
embreex casts incoherent rays (origins uniform in the bounding box, uniform directions, first
hits) on the same triangles with the same threads and chunk size, 3 runs before the two bakes
and 3 after them, median of the 6 (the machine is shared: it varies by 20% between runs): the bake's rays
over that rate is what Embree alone would take, and the ratio is the whole bake over it. Stages
that cast no rays are held to 15% each of the bake.

The error: the default bake's lightmaps against a converged bake of the same atlas (4,096 gather
rays a texel and 256 emitter samples, no adaptive rounds, no denoising), relative RMS over the
covered texels, for the default bake denoised and, as a reference, not denoised; the converged
bake's own noise (the RMS of its standard errors over its values) is printed beside it.

The slope: bakes at texel sizes FINE x 4, x 2 and x 1 (about 1x, 4x and 16x the texels and
patches), each stage's seconds, the whole bake's, and peak memory, fitted log-log against the
texel count (1 is linear; the ray stages' rays grow with the texels too).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RAY_STAGES = ("texels", "form_factors", "gather")
BUDGET = 0.15  # the largest share of the bake a stage that casts no rays may take

CHILD = r"""
import json, sys
import numpy as np
import peak  # benchmarks/peak.py
from lightbake.core.settings import Settings
from lightbake.run.bake import bake
scene, out, kw, maps = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
base = peak.reset()
r = bake(scene, out, Settings(**kw))
rep = r.report
print(json.dumps({"texels": rep["texels"], "patches": rep["patches"], "atlases": len(r.atlas.sizes),
                  "rays": rep["rays"], "stages": {s["name"]: s["seconds"] for s in rep["stages"]},
                  "total": rep["seconds_total"], "peak": peak.since(base)}))
if maps != "-":
    arrays = {}
    for k, (img, cov) in enumerate(zip(r.lightmaps.images, r.lightmaps.coverage)):
        arrays[f"image{k}"], arrays[f"coverage{k}"] = img, cov
    if r.gathered.std_error is not None:
        from lightbake.stages import lightmap
        for k, s in enumerate(lightmap.images(r.texels, r.atlas, r.gathered.std_error)[0]):
            arrays[f"sigma{k}"] = s
    np.savez(maps, **arrays)
"""


def run_bake(scene: Path, tmp: Path, name: str, keep_maps: bool = False, **settings) -> dict:
    """One bake in a fresh process: its figures (and its lightmaps' file, if kept)."""
    maps = tmp / f"{name}.npz" if keep_maps else "-"
    cmd = [sys.executable, "-c", CHILD, str(scene), str(tmp / name / "out.glb"), json.dumps(settings), str(maps)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"bake {name} failed:\n{done.stderr[-3000:]}")
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    figures["maps"] = str(maps) if keep_maps else None
    return figures


def bare_rates(scene: Path, threads: int) -> list:
    """Bare embreex's incoherent rays a second on the scene's triangles, 3 runs of 4 M rays."""
    sys.path.insert(0, str(HERE))
    from bake import raw_embree  # benchmarks/bake.py

    from lightbake.core.settings import Settings
    from lightbake.io import load
    s = load.load(scene)
    return [raw_embree(s, threads, Settings().chunk_rays, 4_000_000, seed) for seed in range(3)]


def shares(fig: dict, rate: float, label: str) -> dict:
    total, rays = fig["total"], fig["rays"]["total"]
    bare = rays / rate
    print(f"\n{label}: {fig['texels']} texels, {fig['patches']} patches, {fig['atlases']} atlases, "
          f"{rays / 1e6:.1f} M rays, {total:.1f} s, peak {fig['peak'] / 2**30:.2f} GiB")
    print(f"  bare embreex for these rays: {bare:.1f} s; whole bake / bare = {total / bare:.2f} (target <= 2.5, issue 26)")
    worst = max((s for s in fig["stages"] if s not in RAY_STAGES), key=lambda s: fig["stages"][s])
    for name, sec in fig["stages"].items():
        if sec == 0:
            continue
        kind = "rays" if name in RAY_STAGES else ("OVER 15%" if sec / total > BUDGET else "")
        print(f"  {name:13s} {sec:7.2f} s {sec / total:6.1%}  {kind}")
    return {"seconds": total, "rays": rays, "bare_seconds": bare, "ratio": total / bare,
            "largest_other_stage": worst, "largest_other_share": fig["stages"][worst] / total,
            "shares": {k: v / total for k, v in fig["stages"].items()}, "texels": fig["texels"],
            "patches": fig["patches"], "peak": fig["peak"]}


def error(maps: str, reference: str, seen_in_both: bool = False) -> tuple:
    """Relative RMS of maps against reference over the reference's covered texels (seen_in_both:
    over the texels seen{k} in both, benchmarks/adaptive.py's); the reference's own noise."""
    a, r = np.load(maps), np.load(reference)
    num = den = noise = 0.0
    for k in range(sum(1 for n in r.files if n.startswith("image"))):
        c = r[f"seen{k}"] & a[f"seen{k}"] if seen_in_both else r[f"coverage{k}"]
        x, y = a[f"image{k}"][c].astype(np.float64), r[f"image{k}"][c].astype(np.float64)
        num += float(((x - y) ** 2).sum())
        den += float((y ** 2).sum())
        if f"sigma{k}" in r.files:
            noise += float((r[f"sigma{k}"][c].astype(np.float64) ** 2).sum())
    return float(np.sqrt(num / den)), float(np.sqrt(noise / den))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--detail", type=float, default=1.0, help="the interior's detail (1: about 217,000 triangles)")
    ap.add_argument("--fine", type=float, default=0.1, help="the finer bake's texel size, metres")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--no-error", action="store_true", help="skip the converged bake")
    ap.add_argument("--no-slope", action="store_true", help="skip the bakes at FINE x 4 and x 2")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--write", metavar="FILE", help="only write the scene to FILE (.glb)")
    ap.add_argument("--decimated", action="store_true",
                    help="the decimated copy (lightbake.fixtures.interior_decimated, 164,360 triangles) instead")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from scaling import slope  # benchmarks/scaling.py: log-log least squares

    from lightbake.fixtures.interior import interior
    if a.decimated:
        from lightbake.fixtures.interior_decimated import decimated

        def interior(path, detail):  # noqa: F811 (the scene this run bakes)
            return decimated(path, detail=detail)
    if a.write:
        print(f"interior: {interior(Path(a.write), a.detail)} triangles, written to {a.write}")
        return 0
    common = {"sky": [1.0, 1.0, 1.0], "threads": a.threads}
    out = {"threads": a.threads}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        scene = tmp / "interior.glb"
        out["triangles"] = interior(scene, a.detail)
        first = bare_rates(scene, a.threads)
        default = run_bake(scene, tmp, "default", keep_maps=not a.no_error, **common)
        fine = run_bake(scene, tmp, "fine", texel_size=a.fine, **common)
        last = bare_rates(scene, a.threads)  # the machine is shared: the rate before and after the bakes
        rate = statistics.median(first + last)
        out["bare_rays_per_second"] = {"median": rate, "before_the_bakes": first, "after_the_bakes": last}
        print(f"interior: {out['triangles']} triangles; bare embreex, incoherent rays, {a.threads} threads: "
              f"{rate / 1e6:.2f} Mrays/s (median of 6 runs of 4 M rays, 3 before the bakes and 3 after: "
              f"{', '.join(f'{r / 1e6:.2f}' for r in first + last)})")
        out["default"] = shares(default, rate, "default settings")
        out["fine"] = shares(fine, rate, f"--texel-size {a.fine}")
        if not a.no_error:
            conv = run_bake(scene, tmp, "converged", keep_maps=True, gather_rays=4096, emitter_samples=256,
                            target_error=0.0, denoise=False, **common)
            noisy = run_bake(scene, tmp, "noisy", keep_maps=True, denoise=False, **common)
            den_err, ref_noise = error(default["maps"], conv["maps"])
            raw_err, _ = error(noisy["maps"], conv["maps"])
            out["error"] = {"denoised": den_err, "not_denoised": raw_err, "reference_noise": ref_noise,
                            "reference_seconds": conv["total"]}
            print(f"\nrelative RMS error against a converged bake ({conv['rays']['total'] / 1e6:.0f} M rays, "
                  f"{conv['total']:.0f} s; its own noise {ref_noise:.4f}): default bake denoised {den_err:.4f}, "
                  f"not denoised {raw_err:.4f}")
        if not a.no_slope:
            runs = [run_bake(scene, tmp, f"x{m}", texel_size=a.fine * m, **common) for m in (4, 2)] + [fine]
            tex = [r["texels"] for r in runs]
            print(f"\nslopes, log-log against texels ({' / '.join(str(t) for t in tex)}; patches "
                  f"{' / '.join(str(r['patches']) for r in runs)}):")
            sl = {"texel_counts": tex, "patch_counts": [r["patches"] for r in runs], "stages": {}}
            for name in runs[0]["stages"]:
                ys = [r["stages"][name] for r in runs]
                if min(ys) > 0.05:
                    sl["stages"][name] = slope(tex, ys)
                    print(f"  {name:13s} {sl['stages'][name]:5.2f}   ({' / '.join(f'{y:.2f}' for y in ys)} s)")
            for name, ys in (("whole bake", [r["total"] for r in runs]),
                             ("rays", [r["rays"]["total"] for r in runs]),
                             ("non-ray time", [r["total"] - sum(r["stages"][s] for s in RAY_STAGES) for r in runs]),
                             ("peak memory", [r["peak"] for r in runs])):
                sl[name] = slope(tex, ys)
                print(f"  {name:13s} {sl[name]:5.2f}")
            sl["patches_against_texels"] = slope(tex, sl["patch_counts"])
            print(f"  (the texels span {tex[-1] / tex[0]:.1f}x, the patches {sl['patch_counts'][-1] / sl['patch_counts'][0]:.1f}x: "
                  f"small charts keep their minimum size)")
            out["slopes"] = sl
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

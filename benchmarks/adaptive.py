"""Does adaptive sampling pay for itself (issue 26, part 2)? Error after denoising against rays and
time, on the generated interior and a decimated copy of it, with adaptive sampling off (at several
gather-ray counts) and on (at several targets), against a converged bake.

    python benchmarks/adaptive.py [--texel-size 0.4] [--threads 2] [--scenes interior,decimated]
                                  [--store DIR] [--json FILE] [--plot FILE] [--before FILE]

Scenes: lightbake.fixtures.interior (217,132 triangles) and lightbake.fixtures.interior_decimated
(its vertex-clustered copy, 164,360 triangles, many small charts), under a white sky, at a FIXED
--texel-size so that the texel count does not move with the unwrap's packing; `cornell` (Blender's
Cornell box, fixtures/blender, no sky, the default resolution): what the defaults cost on a small scene.

Runs, each a bake in a fresh process (benchmarks/interior.py's run_bake), seed 0:
- off: --target-error 0 at gather rays 32, 64 (the default), 100, 128, 144 and 256, emitter
  samples a quarter of them (the medium quality's ratio): what the bake needs without adaptive
  sampling. The gather's directions are stratified on a sqrt(n) x sqrt(n) grid only where n is a
  square (rays.sampling.stratified; 1D strata otherwise), so 32 and 128 rays do worse than their
  neighbours: the rays "without adaptive sampling" needs for an error are interpolated (log-log)
  along the square counts 64, 100, 144 and 256, the best a uniform bake does;
- on: the default quality's 64 gather rays and adaptive rounds at targets 0.1, 0.05 (the
  default) and 0.025, with the default --max-rays;
- the converged bake: 1,024 gather rays (16x the default's) and 256 emitter samples,
  --target-error 0, --no-denoise, the same seed: a texel's sub-sample positions (and so its
  validity) are drawn from the seed, and with another seed a few hundred texels (half-covered by a
  wall, beside a lamp) change by more than all the noise does (measured: with seed 99 the ten
  worst texels were 30 to 57% of the squared error, equal in the bakes of 32 to 256 rays). Its
  gather rays are not the bakes' own: the streams are split by blocks of rays, which hold 16
  times fewer texels at 1,024 rays a texel.
The error is the relative RMS of the denoised lightmap against the converged one, over the texels
one sees in both (shown, valid, not in a gap), RGB: sqrt(sum (x - y)^2 / sum y^2). The converged
bake's own noise (RMS of its standard errors over its values) is printed beside it. For the
default-settings run of each scene the whole bake is set beside bare embreex's incoherent rays
on the same triangles, same threads (interior.py's bare_rates, 3 runs before the bakes and 3 after,
median), and each stage's share is printed.

--store DIR keeps each run's figures and lightmaps (a run found there is not baked again: delete
the folder after a code change); --before FILE overlays an earlier run's JSON in the plot (the
code before a change).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GATHER_OFF = (32, 64, 100, 128, 144, 256)
SQUARES = (64, 100, 144, 256)  # the gather's directions are a sqrt(n) x sqrt(n) grid of strata only at these
TARGETS = (0.1, 0.05, 0.025)
REFERENCE = {"gather_rays": 1024, "emitter_samples": 256, "target_error": 0.0, "denoise": False}

CHILD = r"""
import json, sys
import numpy as np
from lightbake.core.settings import Settings
from lightbake.run.bake import bake
from lightbake.stages import adaptive, lightmap
scene, out, kw, maps = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
if "_paying" in kw:  # a variant of adaptive.PAYING (not a setting): --paying
    adaptive.PAYING = kw.pop("_paying")
if "_share" in kw:  # a variant of settings.ADAPTIVE_SHARE, the default budget: --budgets
    import lightbake.core.settings as settings_module
    settings_module.ADAPTIVE_SHARE = kw.pop("_share")
r = bake(scene, out, Settings(**kw))
rep = r.report
print(json.dumps({"texels": rep["texels"], "patches": rep["patches"], "atlases": len(r.atlas.sizes),
                  "rays": rep["rays"], "stages": {s["name"]: s["seconds"] for s in rep["stages"]},
                  "total": rep["seconds_total"], "adaptive": rep.get("adaptive"), "peak": 0}))
tx = r.texels
visible = adaptive.seen(tx) & tx.valid
arrays = {}
seen_images = lightmap.images(tx, r.atlas, visible[:, None].astype(np.float32))[0]
sigma = lightmap.images(tx, r.atlas, r.gathered.std_error)[0] if r.gathered.std_error is not None else None
for k, img in enumerate(r.lightmaps.images):
    arrays[f"image{k}"] = img
    arrays[f"seen{k}"] = seen_images[k][..., 0] > 0.5
    if sigma is not None:
        arrays[f"sigma{k}"] = sigma[k]
np.savez(maps, **arrays)
"""


def bake_run(scene: Path, store: Path, name: str, **settings) -> dict:
    """One bake in a fresh process (kept in store/name.json and .npz, and taken from there if present)."""
    import subprocess
    fig_path, maps = store / f"{name}.json", store / f"{name}.npz"
    if fig_path.exists() and maps.exists():
        return json.loads(fig_path.read_text())
    cmd = [sys.executable, "-c", CHILD, str(scene), str(store / name / "out.glb"), json.dumps(settings), str(maps)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    if done.returncode:
        raise SystemExit(f"bake {name} failed:\n{done.stderr[-3000:]}")
    fig = json.loads(done.stdout.strip().splitlines()[-1])
    fig["maps"], fig["settings"] = str(maps), settings
    fig_path.write_text(json.dumps(fig))
    return fig


def error(maps: str, reference: str) -> tuple:
    """Relative RMS of maps against reference over the texels seen in both; the reference's own noise."""
    sys.path.insert(0, str(HERE))
    from interior import error as relative_error  # benchmarks/interior.py
    return relative_error(maps, reference, seen_in_both=True)


def runs_of(scene: Path, store: Path, texel_size: float, threads: int, paying=(), budgets=(), extra=()) -> dict:
    # the Cornell box (Blender's, closed, lamp-lit) at the default resolution: what the defaults cost on a small scene
    cornell = scene.name == "cornell.glb"
    common = {"threads": threads} if cornell else {"sky": [1.0, 1.0, 1.0], "threads": threads, "texel_size": texel_size}
    ref = bake_run(scene, store, "reference", **common, **REFERENCE)
    out = {"reference": {"rays": ref["rays"]["total"], "seconds": ref["total"], "texels": ref["texels"]}, "runs": []}
    todo = [(f"off_g{g}", "off", {"gather_rays": g, "emitter_samples": g // 4, "target_error": 0.0}) for g in GATHER_OFF]
    todo += [(f"on_t{t}", "on", {"target_error": t}) for t in TARGETS]
    todo += [(f"on_t0.05_p{p}", "variant", {"target_error": 0.05, "_paying": p}) for p in paying]
    todo += [(f"on_t0.05_r{f}", "variant", {"target_error": 0.05, "_share": f}) for f in budgets]
    todo += [(name, "variant", kw) for name, kw in extra]
    for name, kind, kw in todo:
        fig = bake_run(scene, store, name, **common, **kw)
        err, ref_noise = error(fig["maps"], ref["maps"])
        a = fig.get("adaptive") or {}
        row = {"name": name, "kind": kind, "settings": kw, "rays": fig["rays"]["total"], "seconds": fig["total"],
               "gather_seconds": fig["stages"].get("gather", 0.0), "error": err, "texels": fig["texels"],
               "adaptive_rays": a.get("rays", 0), "stopped": a.get("stopped"), "stages": fig["stages"]}
        out["runs"].append(row)
        out["reference"]["noise"] = ref_noise
        print(f"  {name:10s} {row['rays'] / 1e6:7.1f} M rays {row['seconds']:7.1f} s (gather {row['gather_seconds']:6.1f} s)"
              f"  error {err:.4f}" + (f"  adaptive {row['adaptive_rays'] / 1e6:.1f} M rays, stopped: {row['stopped']}"
                                      if kind != "off" else ""), flush=True)
    return out


def needed_without(runs: list, err: float) -> float:
    """Rays the bake without adaptive sampling needs for `err`: log-log interpolation along the
    'off' runs (inf beyond the most rays measured)."""
    off = sorted((r["rays"], r["error"]) for r in runs if r["kind"] == "off" and r["settings"]["gather_rays"] in SQUARES)
    rays, errs = np.log([x[0] for x in off]), np.log([x[1] for x in off])
    if err >= np.exp(errs[0]):
        return float(np.exp(rays[0]) * (np.exp(errs[0]) / err) ** 2)  # below the fewest: 1/sqrt(rays)
    for k in range(len(off) - 1):
        if np.exp(errs[k + 1]) <= err <= np.exp(errs[k]):
            t = (np.log(err) - errs[k]) / (errs[k + 1] - errs[k])
            return float(np.exp(rays[k] + t * (rays[k + 1] - rays[k])))
    return float("inf")


def plot(results: dict, path: Path, before: dict | None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = list(results["scenes"])
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.5 * len(scenes), 8), squeeze=False)
    for col, name in enumerate(scenes):
        for row, (key, label) in enumerate((("rays", "rays (M)"), ("seconds", "whole bake (s)"))):
            ax = axes[row][col]
            for data, style, tag in ((before, "--", " (before)"), (results, "-", "")):
                if data is None or name not in data["scenes"]:
                    continue
                runs = data["scenes"][name]["runs"]
                for kind, marker, colour in (("off", "o", "tab:blue"), ("on", "s", "tab:red")):
                    if tag and kind == "off":  # the same bakes: adaptive sampling's code is not run
                        continue
                    sel = sorted((r for r in runs if r["kind"] == kind), key=lambda r: r[key])
                    if not sel:
                        continue
                    xs = [r[key] / (1e6 if key == "rays" else 1) for r in sel]
                    line = [k for k, r in enumerate(sel) if kind == "on" or r["settings"]["gather_rays"] in SQUARES]
                    ax.plot([xs[k] for k in line], [sel[k]["error"] for k in line], style, marker=marker, color=colour,
                            alpha=0.5 if tag else 1,
                            label=("adaptive, targets" if kind == "on" else "no adaptive, gather rays (squares)") + tag)
                    apart = [k for k in range(len(sel)) if k not in line]  # 1D strata: not on the curve
                    if apart:
                        ax.plot([xs[k] for k in apart], [sel[k]["error"] for k in apart], "o", mfc="none", color=colour,
                                label="no adaptive, 1D strata (32, 128)")
                    for x, r in zip(xs, sel):
                        s = r["settings"]
                        ax.annotate(str(s.get("gather_rays") if kind == "off" else s["target_error"]), (x, r["error"]),
                                    fontsize=7, textcoords="offset points", xytext=(3, 3))
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(label)
            ax.set_ylabel("relative RMS error after denoising")
            ax.set_title(f"{name} ({results['scenes'][name]['runs'][0]['texels']:,} texels)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(f"error against a converged bake, --texel-size {results['texel_size']} "
                 "(seconds: each bake alone in a process, on a shared 2-core machine)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--texel-size", type=float, default=0.4)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scenes", default="interior,decimated")
    ap.add_argument("--store", default="lightbake-out/adaptive_runs", help="folder of the runs' figures and maps")
    ap.add_argument("--json", help="write the figures to this JSON file")
    ap.add_argument("--plot", help="write the plot to this PNG")
    ap.add_argument("--before", help="an earlier run's JSON, drawn dashed in the plot")
    ap.add_argument("--paying", default="", help="comma-separated adaptive.PAYING variants at target 0.05 (not plotted)")
    ap.add_argument("--budgets", default="", help="comma-separated ADAPTIVE_SHARE variants at target 0.05 (not plotted)")
    ap.add_argument("--extra", action="append", default=[],
                    help='NAME=JSON: a run of its own settings (and "_paying", "_share"), e.g. g100=\'{"gather_rays": 100}\'')
    a = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from interior import bare_rates, shares  # benchmarks/interior.py


    def make(name, path):
        if name == "cornell":
            import shutil
            return shutil.copy(HERE.parent / "fixtures" / "blender" / "cornell.glb", path)
        if name == "interior":
            from lightbake.fixtures.interior import interior
            return interior(path)
        from lightbake.fixtures.interior_decimated import decimated
        return decimated(path)
    results = {"texel_size": a.texel_size, "threads": a.threads, "scenes": {}}
    for name in a.scenes.split(","):
        store = Path(a.store) / (name if name == "cornell" else f"{name}_{a.texel_size}")
        store.mkdir(parents=True, exist_ok=True)
        scene = store / f"{name}.glb"
        if not scene.exists():
            make(name, scene)
        print(f"{name}, --texel-size {a.texel_size}:", flush=True)
        first = bare_rates(scene, a.threads)
        out = runs_of(scene, store, a.texel_size, a.threads, [float(x) for x in a.paying.split(",") if x],
                      [float(x) for x in a.budgets.split(",") if x],
                      [(e.split("=", 1)[0], json.loads(e.split("=", 1)[1])) for e in a.extra])
        last = bare_rates(scene, a.threads)
        rate = statistics.median(first + last)
        ref = out["reference"]
        print(f"  converged bake: {ref['rays'] / 1e6:.0f} M rays, {ref['seconds']:.0f} s, its own noise {ref['noise']:.4f}")
        default = next(r for r in out["runs"] if r["name"] == "on_t0.05")
        for r in out["runs"]:
            if r["kind"] != "off":
                need = needed_without(out["runs"], r["error"])
                r["rays_without_adaptive_for_its_error"] = need
                print(f"  {r['name']}: error {r['error']:.4f} with {r['rays'] / 1e6:.1f} M rays; "
                      f"without adaptive sampling that error needs {need / 1e6:.1f} M rays ({r['rays'] / need:.2f}x)")
        fig = {"total": default["seconds"], "rays": {"total": default["rays"]}, "stages": default["stages"],
               "texels": default["texels"], "patches": 0, "atlases": 0, "peak": 0}
        out["default"] = shares(fig, rate, f"{name}, default settings at --texel-size {a.texel_size}")
        out["bare_rays_per_second"] = {"median": rate, "runs": first + last}
        results["scenes"][name] = out
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    if a.plot:
        plot(results, Path(a.plot), json.loads(Path(a.before).read_text()) if a.before else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())

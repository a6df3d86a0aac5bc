"""lightbake against Cycles: error against run time on the same lightmap, on the same machine.

    python benchmarks/vs_cycles.py [--scene cornell curved] [--resolution 256] [--samples 16,64,256,1024]
                                   [--reference 4096]

1. lightbake bakes each scene (the Cornell box; fixtures/blender/curved.glb, a smooth sphere, torus
   and cylinder on a tiled floor under an emissive panel and a point light) at a ladder of
   settings (form factor rays, gather rays and emitter samples raised together; denoised and
   not; adaptive sampling off), and at its own defaults, every bake on the same unwrap.
2. Blender (Debian's, headless) imports lightbake's output and bakes Cycles DIFFUSE (direct and
   indirect, no colour) into the same TEXCOORD_1 at several sample counts
   (benchmarks/cycles_bake.py), and once more at --reference samples with another seed: the
   reference.
3. Error: relative RMSE of luminance over the interior texels (all four sub-samples on the
   surface) against the Cycles reference, for both bakers. The reference's own noise is
   estimated from Cycles' convergence (variance ~ 1/samples) and shown subtracted as well.
4. The ratio of times at equal error: for each lightbake bake, the time Cycles needs for the same
   error, interpolated on its log-log curve (extrapolated at slope -1/2 beyond it). The goal:
   ratio >= 10. The goal: lightbake's defaults reach Cycles' error at the top sample count in at
   most a tenth of Cycles' time for it. Also printed: the absolute agreement, lightbake's mean
   over Cycles' per surface. Texels inside gaps and back copies are left out (no one sees them).
Writes benchmarks/results/vs_cycles/<scene>/{vs_cycles.csv, vs_cycles.json, vs_cycles.png}.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from lightbake import fixtures
from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.io.images import read_exr
from lightbake.run.bake import bake

ROOT = Path(__file__).resolve().parents[1]


L = LUMINANCE
LADDER = [(16, 4, 1), (64, 16, 4), (256, 64, 16), (1024, 256, 64)]


def rel_rmse(img, ref, mask):
    mask = mask & np.isfinite(img).all(2) & np.isfinite(ref).all(2)  # Cycles bakes NaN on a UV sphere's poles
    a, b = img[mask] @ L, ref[mask] @ L
    return float(np.sqrt(((a - b) ** 2).mean()) / b.mean())


def time_at_error(curve, e):
    """Seconds a (seconds, error) curve needs for error e, log-log interpolation, slope -1/2 outside."""
    t = np.log([c[0] for c in curve])
    er = np.log([c[1] for c in curve])
    order = np.argsort(er)
    t, er = t[order], er[order]
    le = np.log(e)
    if le < er[0]:
        return float(np.exp(t[0] + 2 * (er[0] - le)))
    if le > er[-1]:
        return float(np.exp(t[-1] - 2 * (le - er[-1])))
    return float(np.exp(np.interp(le, er, t)))


SCENES = {"cornell": fixtures.CORNELL_BOX, "curved": fixtures.HERE / "blender" / "curved.glb"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", nargs="*", default=list(SCENES), help="cornell, curved, or .glb files")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", default="16,64,256,1024")
    ap.add_argument("--reference", type=int, default=4096)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "vs_cycles"))
    a = ap.parse_args(argv)
    blender = shutil.which("blender")
    if blender is None:
        print("blender not found (Debian: apt-get install blender python3-numpy)", file=sys.stderr)
        return 2
    for name in a.scene:
        src = Path(SCENES.get(name, name))
        out = Path(a.out) / (name if name in SCENES else src.stem)
        out.mkdir(parents=True, exist_ok=True)
        compare(blender, src, out, a)
    return 0


def compare(blender, src: Path, out: Path, a) -> None:
    """One scene: Cycles at a ladder of samples and a reference, lightbake at a ladder and at its
    defaults, on one unwrap; the tables, CSV, JSON and plot in out."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = bake(src, tmp / "layout.glb", Settings(quality="draft", resolution=a.resolution), tmp / "layout.json")
        tx = base.texels
        w, h = (int(v) for v in base.atlas.sizes[0])
        mask = np.zeros((h, w), bool)
        names = base.scene.instances.names
        back = np.array([n.endswith("(back)") for n in names])[base.scene.instance[tx.triangle]]
        # Interior texels (all four samples on the surface) one sees: not inside a gap, not a back
        # copy (the outsides of a room's walls face nothing).
        interior = tx.shown & (tx.sample_triangle >= 0).all(1) & ~back
        if tx.covered is not None:
            interior &= ~tx.covered
        mask[tx.y[interior], tx.x[interior]] = True
        inst = base.scene.instance[tx.triangle]

        def cycles(counts, seed):
            cmd = [blender, "-b", "--factory-startup", "--python", str(ROOT / "benchmarks" / "cycles_bake.py"), "--",
                   str(tmp / "layout.glb"), str(tmp), str(w), str(h), ",".join(map(str, counts)), "--seed", str(seed)]
            # Blender's embedded Python takes its home from the first python3 on PATH: keep this
            # interpreter's (pyenv) off it, or Blender loses Debian's numpy.
            env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV"))}
            env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p)
            run = subprocess.run(cmd, capture_output=True, text=True, env=env)
            result = tmp / f"cycles_seed{seed}.json"
            if run.returncode != 0 or not result.exists():  # Blender exits 0 even when the script fails
                raise RuntimeError(f"Cycles bake failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
            secs = json.loads(result.read_text())["seconds"]
            return {int(n): (read_exr(str(tmp / f"cycles_{n}_seed{seed}.exr")), secs[str(n)]) for n in counts}

        ref_img, ref_secs = cycles([a.reference], seed=1)[a.reference]
        runs = cycles([int(s) for s in a.samples.split(",")], seed=0)
        for n, (img, secs) in sorted(runs.items()):
            rows.append({"baker": "cycles", "setting": f"{n} samples", "seconds": secs, "rel_rmse": rel_rmse(img, ref_img, mask)})
        # Reference noise: Cycles' squared error ~ c / n + ref^2; the ref has c / N_ref.
        ns = np.array(sorted(runs))
        e2 = np.array([rel_rmse(runs[n][0], ref_img, mask) ** 2 for n in ns])
        c = np.polyfit(1.0 / ns, e2, 1)[0]
        ref_noise = float(np.sqrt(max(c / a.reference, 0.0)))
        ladder = [(f"ff {ff} gather {g} emit {e}" + (", denoised" if dn else ""),
                   Settings(quality="medium", resolution=a.resolution, ff_rays=ff, gather_rays=g, emitter_samples=e,
                            denoise=dn, target_error=0)) for dn in (False, True) for ff, g, e in LADDER]
        ladder.append(("defaults (medium)", Settings(resolution=a.resolution)))
        for setting, s in ladder:
            r = bake(src, tmp / "lb.glb", s, tmp / "lb.json")
            img = r.lightmaps.images[0]
            rows.append({"baker": "lightbake" + (" defaults" if setting.startswith("defaults") else " + denoise"
                                                  if "denoised" in setting else ""),
                         "setting": setting, "seconds": r.report["seconds_total"],
                         "rel_rmse": rel_rmse(img, ref_img, mask), "_img": img})
        best = rows[-1]["_img"]
        per_surface = {}
        for i, name in enumerate(names):
            m = interior & (inst == i)
            ours, theirs = best[tx.y[m], tx.x[m]] @ L, ref_img[tx.y[m], tx.x[m]] @ L
            ok = np.isfinite(theirs)
            if ok.any() and theirs[ok].mean() > 0:
                per_surface[name.split("'")[-2]] = float(ours[ok].mean() / theirs[ok].mean())
    cyc = [(r["seconds"], r["rel_rmse"]) for r in rows if r["baker"] == "cycles"]
    for r in rows:
        r.pop("_img", None)
        r["rel_rmse_minus_reference_noise"] = float(np.sqrt(max(r["rel_rmse"] ** 2 - ref_noise ** 2, 0.0)))
        if r["baker"] != "cycles":
            r["cycles_seconds_at_same_error"] = time_at_error(cyc, r["rel_rmse"])
            r["time_ratio"] = r["cycles_seconds_at_same_error"] / r["seconds"]
    with open(out / "vs_cycles.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        wr.writeheader()
        wr.writerows(rows)
    top = max(int(x) for x in a.samples.split(","))
    goal = next(r for r in rows if r["setting"] == f"{top} samples")
    default = rows[-1]
    summary = {"scene": str(src.name), "atlas": [w, h], "reference_samples": a.reference, "reference_seconds": ref_secs,
               "reference_noise_rel_rmse": ref_noise, "absolute_ratio_per_surface": per_surface, "rows": rows,
               "goal": {"cycles_samples": top, "cycles_error": goal["rel_rmse"], "cycles_seconds": goal["seconds"],
                        "lightbake_default_error": default["rel_rmse"], "lightbake_default_seconds": default["seconds"],
                        "met": bool(default["rel_rmse"] <= goal["rel_rmse"]
                                    and default["seconds"] <= goal["seconds"] / 10)}}
    (out / "vs_cycles.json").write_text(json.dumps(summary, indent=1))
    print(f"{src.name}, {w}x{h} lightmap; reference: Cycles {a.reference} samples, {ref_secs:.1f} s, "
          f"its own noise ~{100 * ref_noise:.2f}% relative RMSE")
    print(f"{'baker':<22}{'setting':<34}{'seconds':>9}{'rel RMSE':>10}{'Cycles s at same':>18}{'ratio':>8}")
    for r in rows:
        extra = f"{r['cycles_seconds_at_same_error']:>18.1f}{r['time_ratio']:>8.1f}" if "time_ratio" in r else ""
        print(f"{r['baker']:<22}{r['setting']:<34}{r['seconds']:>9.2f}{r['rel_rmse']:>10.4f}{extra}")
    g = summary["goal"]
    print(f"goal: Cycles at {top} samples, {g['cycles_error']:.4f} in {g['cycles_seconds']:.1f} s; lightbake's defaults "
          f"{g['lightbake_default_error']:.4f} in {g['lightbake_default_seconds']:.2f} s "
          f"({g['cycles_seconds'] / g['lightbake_default_seconds']:.1f}x faster): {'met' if g['met'] else 'not met'}")
    print("absolute agreement, lightbake's defaults / Cycles' reference per surface: " +
          ", ".join(f"{k} {v:.3f}" for k, v in per_surface.items()))
    plot(rows, out / "vs_cycles.png", ref_noise, src.name)


def plot(rows, path, ref_noise, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5), dpi=120)
    for baker in dict.fromkeys(r["baker"] for r in rows):
        pts = [r for r in rows if r["baker"] == baker]
        ax.loglog([r["seconds"] for r in pts], [r["rel_rmse"] for r in pts], "o-", label=baker)
    ax.axhline(ref_noise, color="grey", ls=":", label="reference's own noise (estimate)")
    ax.set_xlabel("seconds (same machine, same run)")
    ax.set_ylabel("relative RMSE vs Cycles reference")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title} lightmap: lightbake and Cycles, error against time", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())

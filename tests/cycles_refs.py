"""The Cornell box's per-surface means as Cycles bakes them: the reference tests/test_vs_cycles.py
holds lightbake to.

    python tests/cycles_refs.py [--samples 1024] [--resolution 256]   # rewrites tests/reference/cornell_cycles.json

1. lightbake bakes the Cornell box (draft, --resolution) only for a layout: a TEXCOORD_1 that
   Blender can bake into, and the texels that say which surface each texel is on and how much of
   it (m^2) lies inside the texel.
2. Blender (Debian's 3.4, headless) imports that output and bakes Cycles DIFFUSE (direct and
   indirect, no colour: E/pi; 128 bounces, no clamping, no denoising; benchmarks/cycles_bake.py)
   into the same TEXCOORD_1, twice, with seeds 0 and 1, --samples each.
3. Per surface (a glTF node of the source), the area-weighted mean of the bake's luminance over
   its interior texels (all of a texel's sub-samples on the surface; shown, not a back copy, not
   inside a gap), as benchmarks/vs_cycles.py measures it: the surface's mean E/pi but for a
   border a texel wide, which hardly depends on how the atlas is packed. Edge texels are left
   out because the two bakers mean different things there: Cycles bakes a texel's centre (under
   a block, for a floor texel at its foot: dark), lightbake the part of its footprint on the
   surface (at 128, the floor's edge texels are 27% brighter than Cycles', its interior 1.6%).
   The two seeds' means are averaged; their half difference is that mean's standard error (two
   independent halves).

Both bakers are compared by `surface_means`, so the test measures what this measured.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).resolve().parent / "reference" / "cornell_cycles.json"
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def surface_of(result) -> tuple[np.ndarray, list]:
    """(t,) int32 surface (index into the returned names) of each texel of a bake result, -1 for
    a texel left out (not interior, not shown, a back copy, inside a gap); names: the source
    nodes' names."""
    tx, scene = result.texels, result.scene
    names = scene.instances.names
    node = [n.split("'")[-2] if "'" in n else n for n in names]
    surfaces = sorted(set(node))
    inst = scene.instance[tx.triangle]
    back = np.array([n.endswith("(back)") for n in names])[inst]
    keep = tx.shown & ~back & (tx.sample_triangle >= 0).all(1)
    if tx.covered is not None:
        keep &= ~tx.covered
    which = np.array([surfaces.index(n) for n in node], np.int32)[inst]
    return np.where(keep, which, -1), surfaces


def surface_means(result, values: np.ndarray) -> dict:
    """Area-weighted mean luminance of `values` ((t, 3): one row per texel of `result`) on each
    surface: {name: mean}."""
    which, names = surface_of(result)
    a = np.where(which >= 0, result.texels.area, 0.0)
    lum = np.asarray(values, np.float64) @ LUMINANCE
    k = np.maximum(which, 0)
    area = np.bincount(k, a, len(names))
    total = np.bincount(k, a * lum, len(names))
    return {n: float(total[i] / area[i]) for i, n in enumerate(names) if area[i] > 0}


def layout(folder: Path, resolution: int):
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    return bake(fixtures.CORNELL_BOX, folder / "layout.glb", Settings(quality="draft", resolution=resolution),
                folder / "layout.json")


def cycles(blender: str, glb: Path, folder: Path, size, samples: int, seed: int) -> np.ndarray:
    from lightbake.io.images import read_exr
    cmd = [blender, "-b", "--factory-startup", "--python", str(ROOT / "benchmarks" / "cycles_bake.py"), "--",
           str(glb), str(folder), str(size[0]), str(size[1]), str(samples), "--seed", str(seed)]
    # Blender's embedded Python takes its home from the first python3 on PATH: keep this
    # interpreter's (a venv, pyenv) off it, or Blender loses Debian's numpy.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p and ".venv" not in p)
    run = subprocess.run(cmd, capture_output=True, text=True, env=env)
    exr = folder / f"cycles_{samples}_seed{seed}.exr"
    if run.returncode != 0 or not exr.exists():  # Blender exits 0 even when the script fails
        raise RuntimeError(f"Cycles bake failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
    return read_exr(str(exr))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=1024, help="Cycles samples per seed (two seeds)")
    ap.add_argument("--resolution", type=int, default=256, help="the layout's --resolution")
    ap.add_argument("--out", default=str(REFERENCE))
    a = ap.parse_args(argv)
    blender = shutil.which("blender")
    if blender is None:
        print("blender not found (Debian: apt-get install blender python3-numpy)", file=sys.stderr)
        return 2
    version = subprocess.run([blender, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        res = layout(tmp, a.resolution)
        if res.atlas.count != 1:
            raise SystemExit(f"the layout has {res.atlas.count} atlases; cycles_bake.py bakes one")
        w, h = (int(v) for v in res.atlas.sizes[0])
        tx = res.texels
        halves, seconds = [], []
        for seed in (0, 1):
            t = time.perf_counter()
            img = cycles(blender, tmp / "layout.glb", tmp, (w, h), a.samples, seed)
            seconds.append(time.perf_counter() - t)
            halves.append(surface_means(res, img[tx.y, tx.x, :3]))
    names = sorted(halves[0])
    doc = {
        "what": "Cycles' per-surface area-weighted mean luminance of E/pi (DIFFUSE, direct + indirect, no colour) "
                "on the Cornell box (fixtures/cornell_box.glb); tests/test_vs_cycles.py",
        "command": f"python tests/cycles_refs.py --samples {a.samples} --resolution {a.resolution}",
        "blender": version, "samples_per_seed": a.samples, "seeds": [0, 1], "atlas_resolution": a.resolution,
        "atlas": [w, h],
        "seconds_per_seed": [round(s, 1) for s in seconds],
        "means": {n: (halves[0][n] + halves[1][n]) / 2 for n in names},
        "standard_error": {n: abs(halves[0][n] - halves[1][n]) / 2 for n in names},
    }
    Path(a.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(Path(a.out))
    for n in names:
        print(f"{n:<12} {doc['means'][n]:.5f} +- {doc['standard_error'][n]:.5f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Each light type as Blender's glTF exporter writes it, baked by lightbake and by Cycles.

    python benchmarks/light_units.py [--fixtures DIR]

Runs fixtures/blender/light_units.py in Blender (Debian's, headless) unless --fixtures names a
folder it already wrote, then bakes every exported GLB with lightbake and prints, per light type
and exporter lighting mode, read as stated (gltf) and with that mode's conversion (blender-*),
lightbake's lightmap over Cycles' on the floor texels Cycles lights (median and 10-90% spread of
the per-texel ratio). A ratio of 1 means the file is as bright in lightbake as in Cycles.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.io.images import read_exr
from lightbake.run.bake import bake

ROOT = Path(__file__).resolve().parents[1]



def blender_env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p)
    return env


def make_fixtures(out: Path) -> None:
    cmd = [shutil.which("blender"), "-b", "--factory-startup", "--python",
           str(ROOT / "fixtures" / "blender" / "light_units.py"), "--", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=blender_env())
    if r.returncode != 0 or "Traceback" in r.stdout + r.stderr:
        raise RuntimeError(r.stdout[-3000:] + r.stderr[-3000:])


def compare(folder: Path, kind: str, mode: str, tmp: Path, units: str = "gltf"):
    cyc = read_exr(str(folder / f"{kind}_cycles.exr"))[..., 0]
    grid = json.loads((folder / f"{kind}_cycles.json").read_text())
    res = bake(folder / f"{kind}_{mode}.glb", tmp / "o.glb",
               Settings(quality="draft", resolution=256, emitter_samples=64, denoise=False, light_units=units))
    tx = res.texels
    floor_mat = res.scene.materials.names.index("Floor")
    floor = np.flatnonzero((res.scene.material[tx.triangle] == floor_mat) & tx.valid
                           & (tx.triangle < (res.scene.front_triangles or len(res.scene.material))))  # top side
    p = np.nanmean(tx.sample_position[floor], 1)  # glTF Y up: Blender (x, y, z) is (x, -z, y) here
    xs, ys = np.asarray(grid["x_of_column"]), np.asarray(grid["y_of_row_from_top"])
    col = np.abs(p[:, 0][:, None] - xs[None]).argmin(1)  # the Cycles texel whose centre is nearest
    row = np.abs(-p[:, 2][:, None] - ys[None]).argmin(1)  # Blender y = -glTF z
    c = cyc[row, col]
    ours = res.gathered.value[floor, 0]
    lit = c > 0.05 * c.max()
    r = ours[lit] / c[lit]
    return float(np.median(r)), float(np.percentile(r, 10)), float(np.percentile(r, 90)), res.scene.lights


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fixtures", help="a folder fixtures/blender/light_units.py wrote")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = Path(a.fixtures) if a.fixtures else tmp / "fx"
        if not a.fixtures:
            folder.mkdir()
            make_fixtures(folder)
        print(f"{'light':<9}{'mode':<8}{'read as':<16}{'lightbake / Cycles':>20}{'10-90%':>16}")
        for kind in ("point", "spot", "sun", "emitter"):
            for mode in ("spec", "compat", "raw"):
                for units in ("gltf", f"blender-{mode}"):
                    med, lo, hi, lights = compare(folder, kind, mode, tmp, units)
                    print(f"{kind:<9}{mode:<8}{units:<16}{med:>20.4f}{f'{lo:.3f}..{hi:.3f}':>16}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What per-light modes cost a bake (issue 29, part 1): modes.glb (a shadowmask lamp, an indirect
desk lamp, a baked sun) baked with its modes (one solve; the indirect lights' direct term left out
of the texels' sum, run.modes), with every light baked (modes stripped: today's bake), and with
--relightable (each light solved, gathered and denoised apart: what stages.relight's bases would
cost to split a light's bounce from its direct light). Medians of --runs whole bakes in this
process, after one warm-up bake (numba's kernels compiled).

    python benchmarks/light_modes.py [--runs 3] [--quality medium] [--resolution 64]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import pygltflib as gl

from lightbake.core.settings import Settings
from lightbake.run.bake import bake

ROOT = Path(__file__).resolve().parents[1]
MODES = ROOT / "fixtures" / "blender" / "modes.glb"


def strip_modes(src: Path, dst: Path) -> Path:
    doc = gl.GLTF2().load(str(src))
    for extras in [d.get("extras") for d in doc.extensions["KHR_lights_punctual"]["lights"]] + [n.extras for n in doc.nodes]:
        if isinstance(extras, dict):
            extras.pop("lightbake_mode", None)
            if isinstance(extras.get("lightbake"), dict):
                extras["lightbake"].pop("mode", None)
    doc.save_binary(str(dst))
    return dst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--resolution", type=int, default=64)
    a = ap.parse_args(argv)
    base = Settings(quality=a.quality, resolution=a.resolution)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        baked = strip_modes(MODES, tmp / "all_baked.glb")
        cases = [("every light baked (today)", baked, base), ("modes: one solve, direct left out", MODES, base),
                 ("every light baked, --relightable", baked, base.replace(relightable=True))]
        bake(MODES, tmp / "warm.glb", base)
        seconds = {name: [] for name, _, _ in cases}
        for _ in range(a.runs):
            for name, src, s in cases:  # interleaved: the machine's load shifts all cases alike
                t = time.perf_counter()
                r = bake(src, tmp / "o.glb", s)
                seconds[name].append(time.perf_counter() - t)
        ref = statistics.median(seconds[cases[0][0]])
        for name, _, _ in cases:
            m = statistics.median(seconds[name])
            print(f"{name:<40} median {m:7.2f} s  ({m / ref:.2f}x)  runs {', '.join(f'{x:.2f}' for x in seconds[name])}")
        print(f"({r.report['texels']} texels, {r.report['patches']} patches, quality {a.quality}, resolution {a.resolution})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

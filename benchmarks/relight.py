"""Relighting with --cache (issue 7, item 4): the first bake's seconds, a bake that changes only the
light colours and intensities (cache warm), and a cold bake of that same relit scene; the
warm/first ratio (target under 1/5) and whether warm and cold lightmaps are identical.

    python benchmarks/relight.py [--resolution 256] [--quality medium] [--repeat 3] [--no-denoise] [--relightable]
                                 [--change light|emission|both] [--cli]

The cold bake has no cache, so it would sample adaptively where a bake with --cache keeps the
quality's fixed samples: it runs with --target-error 0, the same samples, for the comparison of
bytes. --cli: each bake is a `lightbake bake` process and its seconds are the process's wall
time, start-up included (what a user relighting from a script waits), beside the report's.

Scene: fixtures/blender/cornell.glb (Blender's Cornell box: an emissive ceiling and a point light).
--change: what the relit scene changes: the point light's colour and intensity (default), the
ceiling's emissive colour and strength, or both.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.settings import Settings
from lightbake.run.bake import bake

ROOT = Path(__file__).resolve().parents[1]


SCENE = ROOT / "fixtures" / "blender" / "cornell.glb"


def relit(dst: Path, k: int, change: str = "light") -> Path:
    doc = gl.GLTF2().load(str(SCENE))
    if change in ("light", "both"):
        for light in doc.extensions["KHR_lights_punctual"]["lights"]:
            light["color"] = [1.0, 0.6 + 0.1 * k, 0.3]
            light["intensity"] = light.get("intensity", 1.0) * (2.0 + k)
    if change in ("emission", "both"):
        for m in doc.materials:
            if any(m.emissiveFactor or []):
                m.emissiveFactor = [0.3, 0.6 + 0.1 * k, 1.0]
                ext = (m.extensions or {}).setdefault("KHR_materials_emissive_strength", {"emissiveStrength": 1.0})
                ext["emissiveStrength"] = ext.get("emissiveStrength", 1.0) * (1.5 + k)
                m.extensions = {**(m.extensions or {}), "KHR_materials_emissive_strength": ext}
        if "KHR_materials_emissive_strength" not in (doc.extensionsUsed or []):
            doc.extensionsUsed = [*(doc.extensionsUsed or []), "KHR_materials_emissive_strength"]
    doc.save_binary(str(dst))
    return dst


def cli_bake(src: Path, out: Path, s: Settings, cache: Path | None) -> tuple[float, float]:
    """(wall seconds of a `lightbake bake` process, the seconds its report gives)."""
    cmd = [sys.executable, "-m", "lightbake", "bake", str(src), "-o", str(out), "--json", "--quality", s.quality,
           "--resolution", str(s.resolution), "--seed", str(s.seed)]
    cmd += [] if s.denoise is None else ["--denoise" if s.denoise else "--no-denoise"]
    cmd += ["--relightable"] if s.relightable else []
    cmd += ["--cache", str(cache)] if cache else []
    cmd += ["--target-error", str(s.target_error)] if s.target_error is not None else []
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t, json.loads(r.stdout.strip().splitlines()[-1])["seconds"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--denoise", action=argparse.BooleanOptionalAction, default=None,
                    help="force the denoiser on or off (default: the quality's)")
    ap.add_argument("--relightable", action="store_true",
                    help="bake with --relightable (each light solved and denoised apart)")
    ap.add_argument("--change", choices=("light", "emission", "both"), default="light",
                    help="what the relit scene changes (default: the point light)")
    ap.add_argument("--cli", action="store_true", help="bake in `lightbake bake` processes: wall time, start-up included")
    a = ap.parse_args(argv)
    if a.cli:
        return main_cli(a)
    first, warm, cold, same = [], [], [], []
    for k in range(a.repeat):
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            s = Settings(quality=a.quality, resolution=a.resolution, seed=k, denoise=a.denoise, relightable=a.relightable)
            r0 = bake(SCENE, d / "first.glb", s.replace(cache=str(d / "cache")))
            src = relit(d / "relit.glb", k, a.change)
            r1 = bake(src, d / "warm" / "relit.glb", s.replace(cache=str(d / "cache")))
            r2 = bake(src, d / "cold" / "relit.glb", s.replace(target_error=0.0))
            first.append(r0.report["seconds_total"])
            warm.append(r1.report["seconds_total"])
            cold.append(r2.report["seconds_total"])
            same.append(bool(np.array_equal(r1.gathered.value, r2.gathered.value))
                        and (d / "warm" / "relit_lightmap0.exr").read_bytes() == (d / "cold" / "relit_lightmap0.exr").read_bytes())
            stages = {x["name"]: round(x["seconds"], 3) for x in r1.report["stages"] if x["seconds"] > 0.005}
    f, w, c = statistics.median(first), statistics.median(warm), statistics.median(cold)
    print(f"first bake (cache cold)  {f:6.2f} s")
    print(f"relit bake (cache warm)  {w:6.2f} s   = {w / f:.3f} of the first (target < 0.2)")
    print(f"relit bake (no cache, fixed samples)  {c:6.2f} s")
    print(f"warm == cold, lightmap values and EXR bytes: {all(same)} ({sum(same)}/{len(same)})")
    print(f"warm bake's stages (last run): {stages}")
    return 0


def main_cli(a) -> int:
    rows = {"first": [], "warm": [], "cold": [], "cold, adaptive": []}
    for k in range(a.repeat):
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            s = Settings(quality=a.quality, resolution=a.resolution, seed=k, denoise=a.denoise, relightable=a.relightable)
            rows["first"].append(cli_bake(SCENE, d / "first.glb", s, d / "cache"))
            src = relit(d / "relit.glb", k, a.change)
            rows["warm"].append(cli_bake(src, d / "warm" / "relit.glb", s, d / "cache"))
            rows["cold"].append(cli_bake(src, d / "cold" / "relit.glb", s.replace(target_error=0.0), None))
            rows["cold, adaptive"].append(cli_bake(src, d / "adaptive" / "relit.glb", s, None))
            same = (d / "warm" / "relit_lightmap0.exr").read_bytes() == (d / "cold" / "relit_lightmap0.exr").read_bytes()
            print(f"run {k}: warm == cold (fixed samples), EXR bytes: {same}", flush=True)
    med = {name: (statistics.median(w for w, _ in v), statistics.median(r for _, r in v)) for name, v in rows.items()}
    for name, (w, r) in med.items():
        print(f"{name:<16} wall {w:6.2f} s  (report {r:6.2f} s; outside the stages {w - r:5.2f} s)")
    w, c, ca = med["warm"][0], med["cold"][0], med["cold, adaptive"][0]
    print(f"warm / first {w / med['first'][0]:.3f}, warm / cold (fixed samples) {w / c:.3f}, "
          f"warm / cold (adaptive) {w / ca:.3f} (target <= 0.2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

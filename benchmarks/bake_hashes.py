"""The bytes of about 25 bakes, hashed: a check that a change which should not change behaviour
does not.

    python benchmarks/bake_hashes.py --save before.json          # at the commit before the change
    python benchmarks/bake_hashes.py --compare before.json       # after it: lists every difference

Each bake runs the installed `lightbake` command in a fresh process (so it checks the package as
a user installs it), into a fresh folder; every file it writes except the report (which holds
timings) is hashed with SHA-256. The bakes cover the fixtures, every lightmap format, the unlit
fallback, a .gltf output, OBJ input, a sky, draft and hemicube settings, a cold and a warm cache,
--relightable, and a Dask LocalCluster (`--scheduler local:2`, needs `pip install ".[dask]"`).
Exit status 1 when --compare finds a difference.

    python benchmarks/bake_hashes.py --shadowmask --save before.json   # the shadowmask bakes instead

--shadowmask bakes SHADOWMASK_BAKES instead: shadowmask lights of every kind (point, spot, sun),
through see-through materials, with --layers and --relightable, and a cold and a warm cache (whose
direct light comes from the cache), for a change to the shadowmask's rays.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (name, input, output file name, extra arguments); inputs relative to the repository.
BAKES = [
    ("cornell_default", "fixtures/cornell_box.glb", "out.glb", []),
    ("cornell_rgbm", "fixtures/cornell_box.glb", "out.glb", ["--lightmap-format", "rgbm"]),
    ("cornell_exr", "fixtures/cornell_box.glb", "out.glb", ["--lightmap-format", "exr"]),
    ("cornell_unlit", "fixtures/cornell_box.glb", "out.glb", ["--fallback", "unlit"]),
    ("cornell_gltf", "fixtures/cornell_box.glb", "out.gltf", ["--resolution", "128"]),
    ("cornell_draft", "fixtures/cornell_box.glb", "out.glb", ["--quality", "draft"]),
    ("cornell_hemicube", "fixtures/cornell_box.glb", "out.glb", ["--form-factors", "hemicube", "--resolution", "128"]),
    ("cornell_sky", "fixtures/cornell_box.glb", "out.glb", ["--sky", "0.5,0.6,0.7", "--resolution", "128"]),
    ("cornell_threads1", "fixtures/cornell_box.glb", "out.glb", ["--threads", "1", "--seed", "7"]),
    ("blender_cornell", "fixtures/blender/cornell.glb", "out.glb", []),
    ("blender_materials", "fixtures/blender/materials.glb", "out.glb", ["--fallback", "unlit"]),
    ("blender_hierarchy_yup", "fixtures/blender/hierarchy_yup.glb", "out.glb", []),
    ("blender_hierarchy_zup", "fixtures/blender/hierarchy_zup.glb", "out.glb", ["--unwrap"]),
    ("blender_shape_keys", "fixtures/blender/shape_keys.glb", "out.glb", []),
    ("blender_spot_compat", "fixtures/blender/lights/spot_compat.glb", "out.glb", ["--light-units", "blender-compat"]),
    ("window_room", "fixtures/materials/window_room.glb", "out.glb", []),
    ("textured_floor", "fixtures/materials/textured_floor.glb", "out.glb", ["--fallback", "unlit"]),
    ("fence", "fixtures/materials/fence.glb", "out.glb", []),
    ("tinted_glass", "fixtures/materials/tinted_glass.glb", "out.glb", []),
    ("two_sided_sheet", "fixtures/materials/two_sided_sheet.glb", "out.glb", []),
    ("sphere_torus", "fixtures/materials/sphere_torus.glb", "out.glb", ["--texel-size", "0.05"]),
    ("draco", "fixtures/gltf_transform/materials_draco.glb", "out.glb", []),
    ("meshopt", "fixtures/gltf_transform/cornell_meshopt.glb", "out.glb", []),
    ("gltfpack", "fixtures/gltfpack/materials.glb", "out.glb", []),
    ("relightable", "fixtures/blender/cornell.glb", "out.glb", ["--relightable"]),
    ("cluster", "fixtures/cornell_box.glb", "out.glb", ["--scheduler", "local:2"]),
]
CACHED = ("fixtures/blender/cornell.glb", ["--relightable"])  # baked twice into one cache: cold, then warm
SM = ["--light-mode", "shadowmask"]  # lights that name no mode become shadowmask lights
SHADOWMASK_BAKES = [
    ("sm_modes", "fixtures/blender/modes.glb", "out.glb", []),
    ("sm_modes_layers", "fixtures/blender/modes.glb", "out.glb", ["--layers"]),
    ("sm_modes_relightable", "fixtures/blender/modes.glb", "out.glb", ["--relightable", "--quality", "draft"]),
    ("sm_modes_exr64", "fixtures/blender/modes.glb", "out.glb", ["--lightmap-format", "exr", "--resolution", "64"]),
    ("sm_modes_ktx2_probes", "fixtures/blender/modes.glb", "out.glb",
     ["--lightmap-format", "ktx2", "--probes", "auto", "--quality", "draft"]),
    ("sm_point", "fixtures/blender/lights/point_spec.glb", "out.glb", SM),
    ("sm_spot", "fixtures/blender/lights/spot_spec.glb", "out.glb", SM),
    ("sm_sun", "fixtures/blender/lights/sun_spec.glb", "out.glb", SM),
    ("sm_blocked_spot", "fixtures/blender/blocked_spot.glb", "out.glb", SM),
    ("sm_hierarchy", "fixtures/blender/hierarchy_yup.glb", "out.glb", SM),
    ("sm_fence", "fixtures/materials/fence.glb", "out.glb", SM),
    ("sm_tinted_glass", "fixtures/materials/tinted_glass.glb", "out.glb", SM),
    ("sm_cornell_draft", "fixtures/blender/cornell.glb", "out.glb", SM + ["--quality", "draft"]),
]
SHADOWMASK_CACHED = ("fixtures/blender/modes.glb", ["--quality", "draft"])


def lightbake() -> list[str]:
    exe = shutil.which("lightbake")
    if exe is None:
        raise SystemExit("bake_hashes: no `lightbake` command; pip install the repository first")
    return [exe]


def hashes(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and not p.name.endswith(".report.json")}


def run(name, src, out_name, args, work: Path, cache: Path | None = None) -> dict:
    out_dir = work / name
    out_dir.mkdir()
    cmd = lightbake() + ["bake", str(ROOT / src), "-o", str(out_dir / out_name), *args]
    if cache is not None:
        cmd += ["--cache", str(cache)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=work)
    if done.returncode != 0:
        return {"error": f"exit {done.returncode}: {done.stderr.strip()[-400:]}"}
    return hashes(out_dir)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--save", type=Path, help="write the hashes here as JSON")
    ap.add_argument("--compare", type=Path, help="compare with hashes saved before")
    ap.add_argument("--only", nargs="*", help="bake only these names")
    ap.add_argument("--shadowmask", action="store_true", help="bake SHADOWMASK_BAKES instead")
    a = ap.parse_args(argv)
    bakes, cached = (SHADOWMASK_BAKES, SHADOWMASK_CACHED) if a.shadowmask else (BAKES, CACHED)
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, src, out_name, args in bakes:
            if a.only and name not in a.only:
                continue
            result[name] = run(name, src, out_name, args, work)
            print(f"{name:<24} {len(result[name])} files", flush=True)
        if not a.only or "cache_cold" in a.only:
            cache = work / "cache"
            result["cache_cold"] = run("cache_cold", cached[0], "out.glb", cached[1], work, cache)
            result["cache_warm"] = run("cache_warm", cached[0], "out.glb", cached[1], work, cache)
            print(f"{'cache cold, warm':<24} {len(result['cache_cold'])}, {len(result['cache_warm'])} files")
    if a.save:
        a.save.write_text(json.dumps(result, indent=1, sort_keys=True))
    if not a.compare:
        return 0
    before = json.loads(a.compare.read_text())
    differ = [n for n in result if result[n] != before.get(n)]
    for n in differ:
        now = result[n].get("error") or sorted(k for k in result[n] if result[n][k] != (before.get(n) or {}).get(k))
        print(f"DIFFERENT {n}: {now}")
    files = sum(len(v) for v in result.values())
    print(f"{len(result) - len(differ)} of {len(result)} bakes ({files} files) have the bytes they had")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())

"""docs/blender_addon.png: the add-on's result in Eevee (left) next to lightbake's viewer (right),
the same bake from the same camera, and the figures comparing them.

    .venv/bin/python integrations/blender/docs_picture.py [-o docs/blender_addon.png]

Builds the zip, runs tests/blender/ui_check.py in Blender with a window under Xvfb (the Bake
button's modal bake at resolution 256, medium quality, the lamp baked in full: the add-on shows
baked light only, and the viewer would draw an indirect lamp's direct light itself; Eevee renders
it from the scene camera with the Standard view transform), runs `lightbake view` on the bake's output GLB from the exported
camera (exposure 0, clamp: the same radiance-to-sRGB as Blender's Standard), puts the two side by
side and prints the pictures' mean linear values and their per-pixel relative difference. Needs
blender, xvfb-run, lightbake and OpenImageIO (the venv's)."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def main(argv=None) -> int:
    import OpenImageIO as oiio
    p = argparse.ArgumentParser()
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "blender_addon.png"))
    a = p.parse_args(argv)
    lightbake = shutil.which("lightbake", path=str(Path(sys.executable).parent)) or shutil.which("lightbake")
    work = Path(tempfile.mkdtemp(prefix="lightbake-docs-"))
    zip_path = subprocess.run([sys.executable, str(HERE / "build_zip.py"), "-o", str(work / "dist")], check=True,
                              capture_output=True, text=True).stdout.strip()
    # Blender's embedded Python looks for its home along PATH: no venv or pyenv there, or it loads
    # their numpy instead of its own (lightbake is given by its full path)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if p and ".pyenv" not in p and not (Path(p).parent / "pyvenv.cfg").is_file())
    env.update(BLENDER_USER_CONFIG=str(work / "config"), BLENDER_USER_SCRIPTS=str(work / "scripts"), TMPDIR=str(work),
               LIGHTBAKE_UI_SETTINGS="256,medium,baked")
    subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", "blender", "--factory-startup",
                    "--enable-event-simulate", "--python", str(ROOT / "tests" / "blender" / "ui_check.py"), "--", zip_path,
                    lightbake, str(work), str(work / "result.json"), str(work / "eevee.png")], check=True, env=env,
                   capture_output=True, timeout=900)
    result = json.loads((work / "result.json").read_text())
    assert result["ok"], result["error"]
    glb = work / "out" / ".lightbake" / "out" / "Scene.glb"
    cameras = json.loads(subprocess.run([lightbake, "info", str(glb), "--json"], capture_output=True, text=True,
                                        check=True).stdout.splitlines()[-1]).get("cameras") or ["auto"]
    camera = cameras[0] if isinstance(cameras[0], str) else cameras[0].get("name", "auto")
    subprocess.run([lightbake, "view", str(glb), "--camera", camera, "--screenshot", str(work / "viewer.png"),
                    "--size", "480x360", "--exposure", "0", "--tone", "clamp"], check=True, capture_output=True)
    left = oiio.ImageBuf(str(work / "eevee.png")).get_pixels(oiio.FLOAT)[:, :, :3]
    right = oiio.ImageBuf(str(work / "viewer.png")).get_pixels(oiio.FLOAT)[:, :, :3]

    def linear(x):
        return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).mean(axis=2)
    la, lb = linear(left), linear(right)
    lit = (lb > 0.02) & (la < 0.99) & (lb < 0.99)  # lit and unclipped in both
    rel = np.abs(la - lb)[lit] / lb[lit]
    print(f"{result['message1']}")
    print(f"mean linear value: Eevee {la.mean():.4f}, viewer {lb.mean():.4f} (ratio {la.mean() / lb.mean():.3f}); "
          f"per pixel over {lit.sum()} lit unclipped pixels: median relative difference {np.median(rel):.3f}, "
          f"95th percentile {np.percentile(rel, 95):.3f}")
    side = np.concatenate([left, np.ones((left.shape[0], 8, 3), np.float32), right], axis=1)
    buf = oiio.ImageBuf(oiio.ImageSpec(side.shape[1], side.shape[0], 3, oiio.UINT8))
    buf.set_pixels(oiio.ROI(), side)
    buf.specmod().attribute("png:compressionLevel", 9)
    buf.write(a.output)
    print(f"wrote {a.output}")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

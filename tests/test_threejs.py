"""A second, real client: three.js in headless Chromium renders the same output, with its lightmap
on TEXCOORD_1, and shows what our viewer shows (same metric and threshold as the references)."""

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import viewer_refs
from PIL import Image

from lightbake.viewer.render import screenshot

HERE = Path(__file__).resolve().parent / "threejs"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.mark.slow
def test_threejs_renders_what_the_viewer_renders(tmp_path):
    if not (HERE / "node_modules" / "three").is_dir() or not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail("three.js or chromium missing (npm ci --prefix tests/threejs; Debian: chromium)")
        pytest.skip("three.js or chromium not installed")
    glb = viewer_refs.bake_cornell(tmp_path)
    out = tmp_path / "three.png"
    w, h = viewer_refs.SIZE
    r = subprocess.run(["node", str(HERE / "render.mjs"), str(glb), str(out), str(w), str(h), CHROMIUM],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    three = np.asarray(Image.open(out).convert("RGB"))
    ours = screenshot(glb, None, viewer_refs.SIZE)
    d = viewer_refs.distance(three, ours)
    if d > viewer_refs.THRESHOLD:
        Image.fromarray(np.concatenate([three, ours], 1)).save(tmp_path / "three_vs_moderngl.png")
    assert d <= viewer_refs.THRESHOLD, f"block RMSE {d:.2f} levels; side by side in {tmp_path}"
    # Not a blank canvas: the walls' colours are there in both.
    assert three.reshape(-1, 3).max(0).min() > 100

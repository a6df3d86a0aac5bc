"""A second, real client: three.js in headless Chromium renders the same output, with its lightmap
on TEXCOORD_1, and shows what our viewer shows (same metric and thresholds as the references,
tests/viewer_refs.py: the whole image's block RMSE, and its worst tile's within the threshold for
another renderer, which leaves room for outlines a fraction of a pixel apart). three.js is independent
of lightbake's viewer (its own glTF loader, shaders and texture decoding), which anchors the
reference screenshots: both draw the same file alike."""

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
    d, tile = viewer_refs.distance(three, ours), viewer_refs.worst_tile(three, ours)
    print(f"three.js against the viewer: block RMSE {d:.2f} levels, worst tile {tile:.2f}")
    if not viewer_refs.matches(three, ours, viewer_refs.OTHER_RENDERER_TILE_THRESHOLD):
        Image.fromarray(np.concatenate([three, ours], 1)).save(tmp_path / "three_vs_moderngl.png")
    assert d <= viewer_refs.THRESHOLD and tile <= viewer_refs.OTHER_RENDERER_TILE_THRESHOLD, \
        f"block RMSE {d:.2f} levels, worst tile {tile:.2f}; side by side in {tmp_path}"
    # Not a blank canvas: the walls' colours are there in both.
    assert three.reshape(-1, 3).max(0).min() > 100


@pytest.mark.slow
def test_threejs_light_probe_reproduces_the_viewers_probe_sphere(tmp_path):
    """The Cornell box baked with --probes: three.js's LightProbe, fed the probes' SH at a point as
    the README says (bands divided by 2/3 and 1/4), lights a Lambert sphere as `lightbake view
    --probe-sphere` lights its test sphere: the sphere's pixels (2 in from its outline) within 3
    levels RMS. (Only the sphere: a three.js LightProbe lights every material, the lightmapped
    walls too, which an engine would keep it off.)"""
    if not (HERE / "node_modules" / "three").is_dir() or not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail("three.js or chromium missing (npm ci --prefix tests/threejs; Debian: chromium)")
        pytest.skip("three.js or chromium not installed")
    import json

    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    from lightbake.viewer.render import probe_sh_at
    res = bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", Settings(quality="medium", resolution=96, probes="auto"))
    lo, hi = res.scene.bounds
    at = (lo + hi) / 2 + [0.05, 0.0, 0.05]
    eye = np.array([0.0, at[1], hi[2] + 0.5])
    doc = json.loads((tmp_path / "c_probes.json").read_text())
    sh = probe_sh_at(doc, at)
    radius = 0.35 * doc["spacing"]
    w, h = 480, 360
    near = float(np.linalg.norm(hi - lo)) * 1e-4
    query = (f"look={','.join(map(str, [*eye, *at]))}&near={near}&probe={','.join(map(str, at))}"
             f"&sh={','.join(map(str, sh.ravel()))}&radius={radius}")
    out = tmp_path / "three.png"
    r = subprocess.run(["node", str(HERE / "render.mjs"), str(tmp_path / "c.glb"), str(out), str(w), str(h), CHROMIUM,
                        query], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    three = np.asarray(Image.open(out).convert("RGB")).astype(float)
    ours = screenshot(tmp_path / "c.glb", None, (w, h), exposure=0.0, look_from=tuple(eye), look_at=tuple(at),
                      probe_sphere=tuple(at)).astype(float)
    bare = screenshot(tmp_path / "c.glb", None, (w, h), exposure=0.0, look_from=tuple(eye), look_at=tuple(at))
    ball = np.abs(ours - bare.astype(float)).sum(2) > 0  # the pixels the sphere covers in ours
    inner = ball & np.roll(ball, 2, 0) & np.roll(ball, -2, 0) & np.roll(ball, 2, 1) & np.roll(ball, -2, 1)
    assert inner.sum() > 300
    rms = float(np.sqrt(((three[inner] - ours[inner]) ** 2).mean()))
    if rms > 3:
        Image.fromarray(np.concatenate([three, ours], 1).astype(np.uint8)).save(tmp_path / "probe_three_vs_ours.png")
    assert rms <= 3, f"sphere RMS {rms:.2f} levels; side by side in {tmp_path}"
    print(f"three.js LightProbe sphere against the viewer's: {rms:.2f} levels RMS over {int(inner.sum())} pixels")


@pytest.mark.slow
def test_threejs_shader_patch_shows_the_directional_lightmaps_as_the_viewer_does(tmp_path):
    """The normal-mapped Blender scene baked with --directional: three.js's Lambert material, its
    lightmap term patched in onBeforeCompile with the README's formula (tests/threejs/index.html,
    ?directional=1), against lightbake's viewer, same camera: within the references' block RMSE
    threshold; and both far from the undirected picture."""
    if not (HERE / "node_modules" / "three").is_dir() or not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail("three.js or chromium missing (npm ci --prefix tests/threejs; Debian: chromium)")
        pytest.skip("three.js or chromium not installed")
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    src = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "normalmap.glb"
    glb = tmp_path / "nm.glb"
    bake(src, glb, Settings(quality="draft", texel_size=0.05, directional=True))
    eye, at = (1.6, 1.6, 3.2), (-0.3, 0.6, -1.0)
    w, h = 480, 360
    query = f"look={','.join(map(str, [*eye, *at]))}&near=0.001&directional=1"
    out = tmp_path / "three.png"
    r = subprocess.run(["node", str(HERE / "render.mjs"), str(glb), str(out), str(w), str(h), CHROMIUM, query],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    three = np.asarray(Image.open(out).convert("RGB"))
    ours = screenshot(glb, None, (w, h), exposure=0.0, look_from=eye, look_at=at)
    flat = screenshot(glb, None, (w, h), exposure=0.0, look_from=eye, look_at=at, directional=False)
    d, d_flat = viewer_refs.distance(three, ours), viewer_refs.distance(flat, ours)
    tile = viewer_refs.worst_tile(three, ours)
    print(f"three.js directional against the viewer's: block RMSE {d:.2f} levels, worst tile {tile:.2f}; "
          f"the undirected picture {d_flat:.2f}")
    if not viewer_refs.matches(three, ours, viewer_refs.OTHER_RENDERER_TILE_THRESHOLD):
        Image.fromarray(np.concatenate([three, ours], 1)).save(tmp_path / "directional_three_vs_ours.png")
    assert d <= viewer_refs.THRESHOLD and tile <= viewer_refs.OTHER_RENDERER_TILE_THRESHOLD, \
        f"block RMSE {d:.2f} levels, worst tile {tile:.2f}; side by side in {tmp_path}"
    assert d_flat > 4 * max(d, 1.0)

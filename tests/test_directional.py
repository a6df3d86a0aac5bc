"""Directional lightmaps (--directional, stages.directional): the fit's closed forms, the irradiance
at turned normals on an open floor under a white sky ((1 + cos t) / 2) and under a point light
(the cosine law), and the files: OUT_lightmapK_dir.exr, the 8-bit textures, the material's extras,
the report, the Khronos validator."""

import io
import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pygltflib as gl
import pytest
from PIL import Image

from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io.images import bilinear
from lightbake.run.bake import bake
from lightbake.stages import directional


def test_the_fit_is_exact_for_a_light_inside_the_cone_and_for_an_even_sky():
    """Light from within 90 - 45 degrees of the normal: max(0, w.n')/(w.n) is linear over the cone,
    the fit gives beta_z = 1, beta_x = tan(theta) (bin means: within the bin's spread of tan).
    An even sky over the hemisphere: E(n')/pi = (1 + cos t) / 2, the mean of beta_z over cosine
    weighted directions 1/2, of beta_x 0 by symmetry (the table's mean over its equal-probability
    bins)."""
    table = directional.fit_table()
    edges = np.sqrt(np.arange(directional.BINS + 1) / directional.BINS)
    inside = edges[:-1] > np.cos(np.radians(44.0))
    assert np.allclose(table[inside, 0], 1.0, atol=1e-9)
    tan_lo = np.sqrt(1 - edges[1:] ** 2) / edges[1:]
    tan_hi = np.sqrt(1 - edges[:-1] ** 2) / np.maximum(edges[:-1], 1e-300)
    assert np.all((table[inside, 1] >= tan_lo[inside] - 1e-9) & (table[inside, 1] <= tan_hi[inside] + 1e-9))
    assert abs(table[:, 0].mean() - 0.5) < 2e-3
    # and the compiled sums turn the table into world vectors: light straight above gives (0, 0, 1)
    # a colour, light from 30 degrees off the normal (inside the cone) w / (w . n), fitted or whole,
    # and light from under the surface nothing
    from lightbake.rays.sums import directional_sums
    w = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
    for d, want in (([0.0, 0.0, 1.0], [0, 0, 1]), (w, w / w[2]), ([0.0, 1.0, -0.1], [0, 0, 0])):
        for whole in (False, True):
            b, l0, var = np.zeros((1, 3, 3)), np.zeros((1, 3)), np.zeros(1)
            directional_sums(np.ones((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([d], float), 1, table, whole,
                             b, l0, var)
            # fitted: the bin's mean, within tan's spread over the bin (cos^2 in [0.75, 0.751) at
            # 30 degrees: tan 0.5774 to 0.5758)
            tol = 1e-9 if whole else 2e-3
            assert np.allclose(b[0], np.repeat(np.asarray(want, float)[None], 3, 0), atol=tol), (d, whole, b)


def _turned(n, tilt, phi):
    n = np.asarray(n, float)
    t = np.cross(n, [0.3, 0.5, 0.8])
    t /= np.linalg.norm(t)
    s = np.cross(n, t)
    return np.cos(tilt) * n + np.sin(tilt) * (np.cos(phi) * t + np.sin(phi) * s)


@pytest.fixture(scope="module")
def sky_floor(tmp_path_factory):
    """A black-free open floor (albedo 0: nothing bounces) under a white sky: E/pi = 1 at n, and at
    a normal turned by t the surface hides the sky below its own plane: (1 + cos t) / 2."""
    out = tmp_path_factory.mktemp("sky")
    src = analytic.plane_with_point_light(out / "plane.glb", height=1.0, intensity=0.0, size=2.0)
    res = bake(src, out / "o.glb", Settings(quality="medium", resolution=32, sky=(1.0, 1.0, 1.0), directional=True,
                                            denoise=False))
    return res, out


def test_under_a_white_sky_turned_normals_get_one_plus_cos_over_two(sky_floor):
    res, _ = sky_floor
    tx, dr = res.texels, res.directional
    sel = tx.valid & tx.shown
    assert np.allclose(res.gathered.value[sel], 1.0, atol=1e-9)  # every ray escapes: exact
    n = np.array([0.0, 0.0, 1.0])
    worst = 0.0
    for tilt in np.radians([15.0, 30.0, 45.0]):
        for phi in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            nt = _turned(n, tilt, phi)
            got = directional.shade(res.gathered.value[sel], dr.u[sel], np.repeat(n[None], sel.sum(), 0),
                                    np.repeat(nt[None], sel.sum(), 0))
            want = (1 + np.cos(tilt)) / 2
            # the per-texel noise of u (256 rays), times |n' - n|, 4 standard errors; the mean over
            # texels within 1%
            se = dr.std_error[sel] * np.linalg.norm(nt - n)
            assert np.all(np.abs(got - want) < 4 * se[:, None] + 0.01)
            worst = max(worst, float(np.abs(got.mean() - want)))
    assert worst < 0.01, worst


def test_under_a_point_light_turned_normals_follow_the_cosine_law(tmp_path):
    """A point light 1 m above a black 2 m floor: where it is within 45 degrees of the normal, a
    normal turned by up to 20 degrees gets I max(0, L.n') / (pi d^2), and the fit is exact there:
    the only error is the texel's sub-samples seeing the light from slightly different directions."""
    src = analytic.plane_with_point_light(tmp_path / "p.glb", height=1.0, intensity=10.0, size=2.0)
    res = bake(src, tmp_path / "o.glb", Settings(quality="medium", resolution=32, directional=True, denoise=False))
    tx, dr = res.texels, res.directional
    centre = (tx.sample_position * (tx.sample_triangle >= 0)[..., None]).sum(1) / np.maximum(
        (tx.sample_triangle >= 0).sum(1), 1)[:, None]
    to_light = np.array([0.0, 0.0, 1.0]) - centre
    d = np.linalg.norm(to_light, axis=1)
    L = to_light / d[:, None]
    sel = tx.valid & tx.shown & (L[:, 2] > np.cos(np.radians(40.0)))
    assert sel.sum() > 100
    n = np.array([0.0, 0.0, 1.0])
    for tilt in np.radians([10.0, 20.0]):
        for phi in np.linspace(0, 2 * np.pi, 4, endpoint=False):
            nt = _turned(n, tilt, phi)
            got = directional.shade(res.gathered.value[sel], dr.u[sel], np.repeat(n[None], sel.sum(), 0),
                                    np.repeat(nt[None], sel.sum(), 0))[:, 0]
            want = 10.0 * np.maximum(L[sel] @ nt, 0) / (np.pi * d[sel] ** 2)
            assert np.abs(got / want - 1).max() < 0.01


def test_the_punctual_lights_shadow_rays_are_taken_from_the_direct_light_not_cast_again(tmp_path, monkeypatch):
    """The directional stage's punctual pieces come from the same shadow rays the direct light
    cast (stages.direct.KeptShadowRays, kept with --directional for the lights the lightmap
    holds): the same vectors bit for bit as casting them again (the keeping switched off), the
    report's directional rays fewer by exactly the rays taken (`shadow_rays_reused`)."""
    from lightbake.run import bake as bake_module
    src = analytic.plane_with_point_light(tmp_path / "p.glb", height=1.0, intensity=10.0, size=2.0)
    s = Settings(quality="draft", resolution=32, directional=True)
    taken = bake(src, tmp_path / "taken" / "o.glb", s)
    monkeypatch.setattr(bake_module, "_rays_kept_for", lambda b: np.zeros(0, np.int64))
    cast = bake(src, tmp_path / "cast" / "o.glb", s)
    assert np.array_equal(taken.directional.u, cast.directional.u)
    assert all(np.array_equal(a, b) for a, b in zip(taken.directional.images, cast.directional.images))
    reused = taken.report["directional"]["shadow_rays_reused"]
    assert reused > 1000 and cast.report["directional"]["shadow_rays_reused"] == 0
    assert cast.report["rays"]["directional"] - taken.report["rays"]["directional"] == reused


def test_the_files_say_what_they_hold(sky_floor):
    """OUT_lightmap0_dir.exr holds u (R.x .. B.z, by name); each colour's 8-bit PNG decodes with
    the material's scale and bias within a step; the report names the EXR; the validator finds
    nothing wrong."""
    res, out = sky_floor
    tx, dr = res.texels, res.directional
    rep = json.loads(res.report_path.read_text())
    assert rep["lightmaps"][0]["directional"] == "o_lightmap0_dir.exr"
    assert rep["directional"]["encoding"] == "sh-l1" and rep["rays"]["directional"] == rep["directional"]["rays"] > 0
    assert next(s for s in rep["stages"] if s["name"] == "directional")["skipped"] is False
    buf = oiio.ImageBuf(str(out / "o_lightmap0_dir.exr"))
    names = list(buf.spec().channelnames)
    px = buf.get_pixels(oiio.FLOAT)
    sel = tx.valid & tx.shown & (tx.atlas == 0)
    for c, colour in enumerate("RGB"):
        for x, axis in enumerate("xyz"):
            ch = px[..., names.index(f"{colour}.{axis}")]
            assert np.allclose(ch[tx.y[sel], tx.x[sel]], dr.u[sel, c, x], atol=1e-6)
    doc = gl.GLTF2.load(str(out / "o.glb"))
    blob = doc.binary_blob()
    mat = next(m for m in doc.materials if m.extras and "directional" in m.extras.get("lightbake", {}))
    entry = mat.extras["lightbake"]["directional"]
    assert entry["texCoord"] == 1 and entry["exr"] == "o_lightmap0_dir.exr" and len(entry["textures"]) == 3
    for c, index in enumerate(entry["textures"]):
        view = doc.bufferViews[doc.images[doc.textures[index].source].bufferView]
        img = np.asarray(Image.open(io.BytesIO(blob[view.byteOffset:view.byteOffset + view.byteLength])).convert("RGB"))
        scale, bias = np.asarray(entry["scale"][c]), np.asarray(entry["bias"][c])
        decoded = img[tx.y[sel], tx.x[sel]] / 255.0 * scale + bias
        want = np.clip(dr.u[sel, c], bias, bias + scale * 254 / 255)
        assert np.abs(decoded - want).max() <= 0.5 / 255 * scale.max() + 1e-6
    from test_bake import _validate
    for r in _validate([out / "o.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]


def test_without_the_option_the_stage_is_skipped_and_says_why(tmp_path):
    src = analytic.plane_with_point_light(tmp_path / "p.glb", height=1.0, intensity=10.0, size=2.0)
    res = bake(src, tmp_path / "o.glb", Settings(quality="draft", resolution=16))
    rep = json.loads(res.report_path.read_text())
    stage = next(s for s in rep["stages"] if s["name"] == "directional")
    assert stage["skipped"] is True and "--directional" in stage["reason"]
    assert rep["directional"] is None and "directional" not in rep["lightmaps"][0]
    assert not list(Path(tmp_path).glob("*_dir.exr"))


# --- against Cycles: a normal-mapped floor and wall lit from one side (fixtures/blender/normalmap.py)

ROOT = Path(__file__).resolve().parents[1]
NORMALMAP = ROOT / "fixtures" / "blender" / "normalmap.glb"
CYCLES_SAMPLES = 256


def _png(doc, texture_index):
    blob = doc.binary_blob()
    view = doc.bufferViews[doc.images[doc.textures[texture_index].source].bufferView]
    return np.asarray(Image.open(io.BytesIO(blob[view.byteOffset:view.byteOffset + view.byteLength])).convert("RGB"),
                      np.float64)


def mapped_normals(res, doc):
    """Each texel's centre, its vertex normal n and its normal-mapped n' as glTF defines it:
    n' = normalize(T x + B y + N z), (x, y, z) = 2 texel - 1 of the material's normalTexture at the
    centre's TEXCOORD_0, T along +u, B = cross(N, T) w pointing up the image (toward -v)."""
    tx, sc = res.texels, res.scene
    live = tx.sample_triangle >= 0
    centre = (tx.sample_position * live[..., None]).sum(1) / np.maximum(live.sum(1), 1)[:, None]
    n = (tx.sample_normal * live[..., None]).sum(1)
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-30)[:, None]
    p, uv = sc.positions[tx.triangle], sc.uv0[tx.triangle].astype(np.float64)
    e1, e2, d = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], centre - p[:, 0]
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d1, d2 = (d * e1).sum(1), (d * e2).sum(1)
    den = d11 * d22 - d12 * d12
    b1, b2 = (d22 * d1 - d12 * d2) / den, (d11 * d2 - d12 * d1) / den
    at = (1 - b1 - b2)[:, None] * uv[:, 0] + b1[:, None] * uv[:, 1] + b2[:, None] * uv[:, 2]
    du1, du2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    r = 1.0 / (du1[:, 0] * du2[:, 1] - du2[:, 0] * du1[:, 1])
    t = (e1 * du2[:, 1:2] - e2 * du1[:, 1:2]) * r[:, None]
    dpdv = (e2 * du1[:, 0:1] - e1 * du2[:, 0:1]) * r[:, None]
    t -= (t * n).sum(1)[:, None] * n
    t /= np.linalg.norm(t, axis=1)[:, None]
    b = np.cross(n, t)
    b *= -np.sign((b * dpdv).sum(1))[:, None]
    mat = doc.materials[0]
    m = bilinear(_png(doc, mat.normalTexture.index) / 255.0 * 2 - 1, at, wrap=True)
    nm = t * m[:, 0:1] + b * m[:, 1:2] + n * m[:, 2:3]
    return centre, n, nm / np.linalg.norm(nm, axis=1)[:, None]


def _cycles(tmp_path, glb, size, seed):
    import os
    import shutil
    import subprocess
    blender = shutil.which("blender")
    if blender is None:
        if os.environ.get("CI"):
            pytest.fail("blender is not installed (Debian: blender python3-numpy)")
        pytest.skip("blender not installed")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p)
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(ROOT / "benchmarks" / "cycles_bake.py"),
                        "--", str(glb), str(tmp_path), str(size[0]), str(size[1]), str(CYCLES_SAMPLES),
                        "--normal-maps", "--seed", str(seed)], capture_output=True, text=True, timeout=600, env=env)
    out = tmp_path / f"cycles_{CYCLES_SAMPLES}_seed{seed}.exr"
    assert out.is_file(), r.stdout[-2000:] + r.stderr[-2000:]
    from lightbake.io.images import read_exr
    return read_exr(str(out))[..., :3].astype(np.float64)


@pytest.mark.slow
def test_normal_mapped_surfaces_lit_from_one_side_match_cycles(tmp_path):
    """lightbake's directional shading (what an engine computes: the lightmap EXR, the three 8-bit
    textures decoded with the material's scale and bias, the normal map at the texel) against
    Cycles' DIFFUSE bake (direct + indirect, no colour) of the same file with its normal map kept,
    texel by texel on the floor's and the wall's fronts.

    Cycles darkens light that grazes a normal-mapped diffuse surface (Chiang et al. 2019's shadow
    terminator term G(g), g = min(1, (Ng.w) / ((N'.w)(Ng.N'))), in Blender 3.4's diffuse BSDF),
    which glTF engines and lightbake do not: the comparison is over the texels where G = 1 for
    the lamp (61% of them). Measured (medium, 2.5 cm texels, 2 x 256 Cycles samples): mean
    |directional - Cycles| / mean Cycles 0.035 against Cycles' own noise 0.008 (half the mean
    |seed 1 - seed 2|); the flat lightmap 0.367: the undirected bake misses the relief by ten times
    as much. Stated bound: Cycles' noise + 0.04 (of the 0.035: lightbake's L0 is 2% above Cycles'
    where the normal map is flat, and one linear term cannot follow light that grazes)."""
    out = tmp_path / "nm.glb"
    res = bake(NORMALMAP, out, Settings(quality="medium", texel_size=0.025, directional=True))
    tx = res.texels
    doc = gl.GLTF2.load(str(out))
    w, h = (int(v) for v in res.atlas.sizes[0])
    c1, c2 = _cycles(tmp_path, out, (w, h), 1), _cycles(tmp_path, out, (w, h), 2)
    cycles, noise = (c1 + c2) / 2, np.abs(c1 - c2) / 2
    centre, n, nm = mapped_normals(res, doc)
    mat = next(m for m in doc.materials if m.extras and "directional" in m.extras.get("lightbake", {}))
    entry = mat.extras["lightbake"]["directional"]
    u = np.stack([_png(doc, i) / 255.0 * np.asarray(entry["scale"][c]) + np.asarray(entry["bias"][c])
                  for c, i in enumerate(entry["textures"])], 2)  # (H, W, 3 colours, 3 axes)
    from lightbake.io.images import read_exr
    lightmap = read_exr(str(tmp_path / "nm_lightmap0.exr")).astype(np.float64)
    front = tx.valid & tx.shown & (tx.atlas == 0) & ((n[:, 1] > 0.9) | (n[:, 2] > 0.9))  # glTF +Y: floor, +Z: wall
    lamp = res.scene.lights.position[0]
    to = lamp - centre
    to /= np.linalg.norm(to, axis=1)[:, None]
    g = np.minimum(1.0, (n * to).sum(1) / np.maximum((nm * to).sum(1) * (n * nm).sum(1), 1e-12))
    sel = front & (g >= 1.0)
    assert sel.sum() > 0.5 * front.sum()
    y, x = tx.y[sel], tx.x[sel]
    l0 = lightmap[y, x]
    got = directional.shade(l0, u[y, x], n[sel], nm[sel])
    ref, se = cycles[y, x], noise[y, x]
    err = np.abs(got - ref).mean() / ref.mean()
    flat = np.abs(l0 - ref).mean() / ref.mean()
    own = se.mean() / ref.mean()
    print(f"directional {err:.4f}, flat {flat:.4f}, Cycles' noise {own:.4f}, texels {sel.sum()} of {front.sum()}")
    assert err < own + 0.04, (err, own)
    assert flat > 5 * err, (flat, err)


def test_the_viewer_shades_with_the_normal_map_as_the_formula_says(tmp_path):
    """The viewer (headless, linear pixels before the tone curve, lightmap mode: the light
    alone) looking down at the normal-mapped floor: at the pixels where texel centres land, it
    shows L0 x max(0, 1 + u . (n' - n)) as computed here from the same file (the normal map at
    the centre's TEXCOORD_0, u from the 8-bit textures, L0 from the EXR); with --no-directional it
    shows L0 alone, which misses the relief."""
    from lightbake.io.images import read_exr
    from lightbake.viewer import scene as vscene
    from lightbake.viewer.render import Renderer, camera_for, headless_context, perspective
    out = tmp_path / "nm.glb"
    res = bake(NORMALMAP, out, Settings(quality="draft", texel_size=0.05, directional=True))
    tx = res.texels
    doc = gl.GLTF2.load(str(out))
    centre, n, nm = mapped_normals(res, doc)
    mat = next(m for m in doc.materials if m.extras and "directional" in m.extras.get("lightbake", {}))
    entry = mat.extras["lightbake"]["directional"]
    u = np.stack([_png(doc, i) / 255.0 * np.asarray(entry["scale"][c]) + np.asarray(entry["bias"][c])
                  for c, i in enumerate(entry["textures"])], 2)
    lightmap = read_exr(str(tmp_path / "nm_lightmap0.exr")).astype(np.float64)
    size = (512, 512)
    view = vscene.read(out)
    cam = camera_for(view, None, 1.0, look_from=(0.0, 3.0, 0.3), look_at=(0.0, 0.0, 0.0))
    ctx = headless_context()
    try:
        pixels = {on: Renderer(ctx, view, directional=on).hdr_pixels(size, *cam, mode="lightmap")[..., :3]
                  for on in (True, False)}
    finally:
        ctx.release()
    clip = perspective(cam[1], 1.0, cam[2], cam[3]) @ np.linalg.inv(cam[0])
    p = np.c_[centre, np.ones(len(centre))] @ clip.T
    ndc = p[:, :2] / p[:, 3:]
    at = np.stack([(ndc[:, 0] + 1) / 2 * size[0], (1 - ndc[:, 1]) / 2 * size[1]], 1)  # continuous pixel coordinates
    px = at.astype(int)
    floor = tx.valid & tx.shown & (tx.atlas == 0) & (n[:, 1] > 0.9) & np.all((px > 2) & (px < size[0] - 3), 1)

    def shown(img):  # the image bilinear at the points (pixel centres at i + 0.5)
        f = at[floor] - 0.5
        i = np.floor(f).astype(int)
        t = f - i
        return ((1 - t[:, 1:]) * ((1 - t[:, :1]) * img[i[:, 1], i[:, 0]] + t[:, :1] * img[i[:, 1], i[:, 0] + 1])
                + t[:, 1:] * ((1 - t[:, :1]) * img[i[:, 1] + 1, i[:, 0]] + t[:, :1] * img[i[:, 1] + 1, i[:, 0] + 1]))
    assert floor.sum() > 1000
    want = directional.shade(lightmap[tx.y[floor], tx.x[floor]], u[tx.y[floor], tx.x[floor]], n[floor], nm[floor])
    lum = np.array([0.2126, 0.7152, 0.0722])
    rel = {on: np.abs(shown(pixels[on]) @ lum - want @ lum) / np.maximum(want @ lum, 1e-6)
           for on in (True, False)}
    print({on: (float(np.median(r)), float(np.percentile(r, 90))) for on, r in rel.items()})
    # measured: median 0.66%, 90th percentile 2.4% (the sRGB 8-bit lightmap against the EXR, the
    # GPU's filtering); without the directional textures, median 42%
    assert np.median(rel[True]) < 0.015 and np.percentile(rel[True], 90) < 0.05
    assert np.median(rel[False]) > 5 * np.median(rel[True])


def test_the_8_bit_range_holds_the_light_not_the_dark_outliers():
    """signed_range weighted by light: a few dark texels with large vectors (lit only from their
    horizon) are clipped rather than setting the range for every texel."""
    from lightbake.io.images import signed_range
    img = np.zeros((10, 100, 3))
    img[..., 0] = 0.8
    img[0, :5, 0] = 50.0  # 0.5% of the texels, dark
    light = np.ones((10, 100))
    light[0, :5] = 0.001
    scale, bias = signed_range(img, light)
    assert bias[0] == pytest.approx(-0.8) and scale[0] == pytest.approx(0.8 * 255 / 127)
    scale, bias = signed_range(img)  # equal weights: the 99.5th percentile is still 0.8 (5 of 1000)
    assert bias[0] == pytest.approx(-0.8)
    img[0, :20, 0] = 50.0  # 2% of equal weight: the range takes them
    assert signed_range(img)[1][0] == pytest.approx(-50.0)


def test_the_vectors_are_stitched_across_seams_as_the_lightmap_is(tmp_path):
    """On the curved Blender scene (smooth sphere, torus, cylinder: charts meet on smooth
    surfaces) the vectors are made continuous across chart boundaries as the lightmap is: the
    report's seams.directional step falls (measured at draft: mean 3.5 -> 0.05 of u's largest
    channel, p95 29 -> 0.4; at medium 3.9 -> 0.06; the large ones are dark texels lit from their
    horizon), and the
    result's u is what the EXR holds at every texel."""
    out = tmp_path / "c.glb"
    res = bake(ROOT / "fixtures" / "blender" / "curved.glb", out, Settings(quality="draft", directional=True))
    rep = json.loads(res.report_path.read_text())
    step = rep["seams"]["directional"]
    assert step["mean_step_after"] < 0.1 * step["mean_step_before"] and step["p95_after"] < 0.1 * step["p95_before"]
    buf = oiio.ImageBuf(str(tmp_path / "c_lightmap0_dir.exr"))
    names = list(buf.spec().channelnames)
    px = buf.get_pixels(oiio.FLOAT)
    tx = res.texels
    sel = tx.shown & (tx.atlas == 0)
    for c, colour in enumerate("RGB"):
        for x, axis in enumerate("xyz"):
            assert np.array_equal(px[tx.y[sel], tx.x[sel], names.index(f"{colour}.{axis}")],
                                  res.directional.u[sel, c, x].astype(np.float32))


def test_a_small_sun_in_an_environment_map_gives_its_direction(tmp_path):
    """A black floor under an environment map that is black but for a sun of 3 x 3 pixels 40
    degrees from the zenith: each texel's light is the sun's, and u is w / (w . n) (inside the
    fit's cone: exact), to within the sun's own width; the map's next-event samples find it (the
    cosine rays alone meet a sun of 1/2,000 of the sky once in a few texels)."""
    import OpenImageIO as oiio
    h = 64
    img = np.zeros((h, 2 * h, 3), np.float32)
    y, x = int(h * 40 / 180), int(2 * h * 0.625)
    img[y - 1:y + 2, x - 1:x + 2] = 5000.0
    sky = tmp_path / "sun.exr"
    out = oiio.ImageOutput.create(str(sky))
    out.open(str(sky), oiio.ImageSpec(2 * h, h, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()
    def build(doc, blob):  # a 2 m floor facing +Y, the map's zenith
        m = analytic.gltfdoc.add_material(doc, "floor", (0.0, 0.0, 0.0, 1.0))
        analytic.add_quad(doc, blob, "floor", [[-1, 0, -1], [-1, 0, 1], [1, 0, 1], [1, 0, -1]], m)
    src = analytic.write(build, tmp_path / "floor.glb")
    res = bake(src, tmp_path / "o.glb", Settings(quality="medium", resolution=16, sky=str(sky), directional=True,
                                                 denoise=False))
    from lightbake.core.sky import Environment
    env = Environment(img.astype(np.float64))
    # the sun's mean direction, weighted by its light on the floor: from the map's own pixels
    d, _ = env.sample(*np.random.default_rng(0).random((2, 20000)))
    w = (d * np.maximum(d[:, 1:2], 0)).sum(0)
    w /= np.linalg.norm(w)
    tx = res.texels
    sel = tx.valid & tx.shown
    u = res.directional.u[sel, 1]  # green
    want = w / w[1]
    # measured: 0.0043 at worst; 0.089 with the cosine rays alone (the map's samples turned off)
    assert np.abs(u - want).max() < 0.03, (u.mean(0), want)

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
    # and beta() turns the table into world vectors: a light straight above gives (0, 0, 1)
    b = directional.beta(np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]))
    assert np.allclose(b, [[0, 0, 1]], atol=1e-9)
    assert not directional.beta(np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 1.0, -0.1]])).any()  # below: none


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

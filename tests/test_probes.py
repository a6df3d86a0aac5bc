"""Light probes (--probes SPACING|auto, stages.probes): the white furnace's closed form in every
direction, the Cornell box's irradiance against rays cast from the probe, probes moved out of
the blocks, and the files they are written to."""

import json
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake import fixtures
from lightbake.cli.main import main
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.io.images import dilate
from lightbake.rays.tracer import Tracer
from lightbake.run.bake import bake
from lightbake.stages import incoming, lightmap, probes

ROOT = Path(__file__).resolve().parents[1]
SIX = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def test_the_basis_is_three_js_order_and_orthonormal():
    d = probes.directions(200_000)
    y = probes.basis(d)
    gram = (4 * np.pi / len(d)) * y.T @ y
    assert np.allclose(gram, np.eye(9), atol=2e-3)
    assert np.allclose(probes.basis(np.array([[0.0, 1.0, 0.0]]))[0, :4], [0.282095, 0.488603, 0, 0])
    assert np.allclose(probes.basis(np.array([[0.0, 0.0, 1.0]]))[0, 6], 0.315392 * 2)


def test_every_probe_of_a_white_furnace_gives_the_closed_form_in_every_direction(tmp_path):
    """A closed box, albedo 0.5, emission 1: radiance everywhere 1 / (1 - 0.5) = 2, so E(n)/pi = 2
    at every probe in every direction: within 1% (measured 0.86% at worst: the emitters' next-
    event samples are the noise, the walls' light being the same everywhere)."""
    scene = analytic.closed_box(tmp_path / "box.glb", albedo=0.5, emission=1.0)
    res = bake(scene, tmp_path / "o" / "box.glb", Settings(quality="medium", resolution=64, probes=0.25))
    pr = res.probes
    assert pr.dims == (4, 4, 4) and pr.valid.all()
    n = probes.directions(64)
    for sh in pr.sh:
        e = probes.evaluate(sh, n)
        assert np.abs(e - 2.0).max() < 0.02, e
    doc = json.loads((tmp_path / "o" / "box_probes.json").read_text())
    assert doc["encoding"] == "sh9-irradiance" and doc["dims"] == [4, 4, 4] and len(doc["probes"]) == 64
    assert np.allclose(doc["probes"][0]["sh"], pr.sh[0]) and np.allclose(doc["origin"], pr.origin)


@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    d = tmp_path_factory.mktemp("probes")
    res = bake(fixtures.CORNELL_BOX, d / "c.glb", Settings(quality="medium", resolution=96, probes="auto"))
    return res, d


def _cosine_about(n, count, rng):
    u1, u2 = rng.random(count), rng.random(count)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], 1)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t = np.cross(n, a)
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:] * n


def test_cornell_probes_match_rays_cast_from_them(cornell):
    """At probes in the box's open middle, against 65,536 rays from the probe meeting the same
    lightmap: (1) the probe's coefficients are the L2 irradiance projection of what those rays
    bring, at six directions within 2% of the probe's largest value plus 4 standard errors of the
    reference (measured: 1.3% at worst);
    (2) against E(n)/pi of the cosine-weighted rays themselves, L2's truncation stays within 6%
    of that largest value (a small bright lamp overhead: L2 cannot do better; measured 4.7%)."""
    res, _ = cornell
    pr = res.probes
    tracer = Tracer(res.scene, 2)
    imgs, cov, _ = lightmap.images(res.texels, res.atlas, res.gathered.value)
    images = [dilate(i, c) for i, c in zip(imgs, cov)]
    lo, hi = res.scene.bounds
    middle = np.all((pr.position > lo + 0.3 * (hi - lo)) & (pr.position < hi - 0.3 * (hi - lo)), 1) & pr.valid
    assert middle.sum() >= 2
    d = probes.directions(65536)
    y = probes.basis(d)
    worst = 0.0
    for k in np.flatnonzero(middle)[:4]:
        at = np.repeat(pr.position[k][None], len(d), 0)
        radiance, back = incoming.radiance(res.scene, res.patches, res.atlas, tracer, images, at, d)
        assert back == 0
        ref = (4 * np.pi / len(d)) * (y.T @ radiance) * probes.BANDS[:, None]
        got, want = probes.evaluate(pr.sh[k], SIX), probes.evaluate(ref, SIX)
        peak = float(want.max())
        # the reference's standard error at each direction, from its 65,536 samples
        per_ray = (4 * np.pi) * (probes.basis(SIX) * probes.BANDS) @ y.T  # (6, rays)
        se = np.sqrt(((per_ray[:, :, None] * radiance[None]) ** 2).mean(1) / len(d))
        assert np.all(np.abs(got - want) < 0.02 * peak + 4 * se), (k, got, want, se)
        cosine = np.stack([(4 / len(d)) * (np.maximum(d @ n, 0)[:, None] * radiance).sum(0) for n in SIX])
        worst = max(worst, float(np.abs(want - cosine).max()) / peak)
    assert worst < 0.06, worst
    tracer.close()


def test_probes_inside_the_blocks_move_out_or_are_invalid(cornell, tmp_path):
    """Every valid probe sees backs on at most a quarter of its rays; at a spacing that puts grid
    points inside the blocks, some are moved (their position off the grid) or marked invalid."""
    res = bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", Settings(quality="draft", resolution=64, probes=0.08))
    pr = res.probes
    ix = np.stack(np.unravel_index(np.arange(len(pr.valid)), pr.dims, order="F"), 1)
    on_grid = np.all(np.isclose(pr.position, pr.origin + ix * pr.spacing), 1)
    assert (~on_grid | ~pr.valid).sum() > 0
    tracer = Tracer(res.scene, 2)
    d = probes.directions(256)
    imgs, cov, _ = lightmap.images(res.texels, res.atlas, res.gathered.value)
    for k in np.flatnonzero(pr.valid & ~on_grid)[:5]:
        _, back = incoming.radiance(res.scene, res.patches, res.atlas, tracer, imgs, np.repeat(pr.position[k][None], len(d), 0), d)
        assert back <= probes.INSIDE + 0.05
    tracer.close()
    assert not pr.sh[~pr.valid].any()


def test_probes_are_in_the_gltf_scene_extras_and_the_report(cornell):
    res, d = cornell
    doc = gl.GLTF2.load(str(d / "c.glb"))
    extras = doc.scenes[doc.scene or 0].extras["lightbake"]["probes"]
    on_disk = json.loads((d / "c_probes.json").read_text())
    assert extras == on_disk and extras["encoding"] == "sh9-irradiance"
    rep = json.loads(res.report_path.read_text())
    assert rep["probes"]["path"] == "c_probes.json" and rep["probes"]["count"] == len(on_disk["probes"])
    assert rep["rays"]["probes"] > 0
    from test_bake import _validate
    for r in _validate([d / "c.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0


@pytest.mark.parametrize("value", ["0", "-2", "near"])
def test_cli_refuses_a_spacing_that_is_not_one(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:  # argparse's exit: usage, the error, status 2
        main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "o.glb"), "--probes", value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--probes" in err and "Traceback" not in err


def test_the_viewer_lights_a_test_sphere_with_the_probes(cornell):
    """`lightbake view --probe-sphere X,Y,Z`: a sphere of albedo 0.8 at the box's centre, seen from
    the open front at exposure 0: the pixel facing the camera is 0.8 x E(n)/pi of the probes'
    trilinear SH there (the four pixels about the image's centre, within 3 of 255: the sRGB
    encoding of vertex colours interpolated over the sphere's triangles); its
    top, towards the lamp, is brighter than its bottom. A file without probes is refused."""
    from lightbake.viewer import render
    res, d = cornell
    lo, hi = res.scene.bounds
    centre = (lo + hi) / 2
    eye = np.array([centre[0], centre[1], hi[2] + 0.4])
    size = (480, 360)  # the sphere some 16 pixels across its radius
    img = render.screenshot(d / "c.glb", None, size, exposure=0.0, look_from=tuple(eye), look_at=tuple(centre),
                            probe_sphere=tuple(centre))
    doc = json.loads((d / "c_probes.json").read_text())
    e = 0.8 * probes.evaluate(render.probe_sh_at(doc, centre), np.array([[0.0, 0.0, 1.0]]))[0]
    from lightbake.core.colour import linear_to_srgb
    want = np.round(linear_to_srgb(np.clip(e, 0, 1)) * 255)
    from lightbake.core.colour import srgb_to_linear
    h, w = size[1] // 2, size[0] // 2  # the image's centre is the corner of these four pixels
    got = np.round(linear_to_srgb(srgb_to_linear(img[h - 1:h + 1, w - 1:w + 1] / 255.0).mean((0, 1))) * 255)
    assert np.abs(got - want).max() <= 3, (got, want)
    top, bottom = img[h - 8, w].astype(int).sum(), img[h + 8, w].astype(int).sum()
    assert top > bottom, (top, bottom)
    with pytest.raises(render.ViewerError, match="--probes"):
        render.screenshot(fixtures.CORNELL_BOX, None, size, probe_sphere=tuple(centre))


def test_a_spacing_asking_for_too_many_probes_is_refused(tmp_path, capsys):
    """Over MAX_ASKED probes (a centimetre over the Cornell box's half metre would be 56^3 = 175k:
    fine; a millimetre, 556^3: refused) is a clear error and exit status 2, no file left."""
    assert probes.grid(np.array([[0, 0, 0], [0.556, 0.556, 0.556]]), 0.01)[2] == (56, 56, 56)
    out = tmp_path / "o.glb"
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(out), "--quality", "draft", "--probes", "0.001"]) == 2
    err = capsys.readouterr().err
    assert "--probes 0.001" in err and "larger spacing" in err and "Traceback" not in err
    assert not out.exists() and not (tmp_path / "o_probes.json").exists()


def _black_floor(path, half=10.0, top=0.02):
    """A black floor (albedo 0), 2 x half metres square at y = 0 facing up, and a black 1 cm
    square `top` metres over its far corner: it only raises the scene's bounds, so that the one
    probe of a spacing as large as the floor stands top / 2 over the floor's centre."""
    from lightbake.io import gltfdoc

    def build(doc, blob):
        black = gltfdoc.add_material(doc, "black", (0, 0, 0, 1))
        h = half
        analytic.add_quad(doc, blob, "floor", [[-h, 0, h], [h, 0, h], [h, 0, -h], [-h, 0, -h]], black)
        a, b = h - 0.02, h - 0.01
        analytic.add_quad(doc, blob, "marker", [[a, top, b], [b, top, b], [b, top, a], [a, top, a]], black)
    return analytic.write(build, path)


def test_a_probe_over_a_black_floor_under_a_white_sky_gives_the_closed_form_at_every_normal(tmp_path):
    """Sky radiance 1 above the horizon, a black floor below: E(n)/pi = (1 + n_y) / 2, n_y the
    normal's up component. Checked through the SH the file stores, at up, down, four horizontal
    normals (+-x, +-z), and diagonals: an axis swapped (y for z) or a sign turned gives 1/2 or 0
    instead of 1 at n = up, an error of 10^2 tolerances.

    L2 truncation: none. The radiance is 1/2 + (H(y) - 1/2), the second term odd in y, so its SH
    coefficients vanish for every even band but l = 0 (band 2 included); the clamped cosine's
    convolution weights A_l vanish for odd l > 1, so E(n)/pi = 1/2 + (2/3) c Y_1(n) with
    c = integral of (H - 1/2) 0.488603 y over the sphere = 0.488603 pi; 0.488603^2 = 3 / (4 pi)
    gives exactly n_y / 2. The closed form lies in L1, and L2 reproduces it exactly.

    The tolerance, then: (1) the error of the stage's estimate: its coefficients are a sum over
    RAYS['medium'] directions of a spherical Fibonacci set turned at random. That estimator, fed
    the closed form's own radiance for 64 random turns here, gives each normal's RMS error
    (0.00014 up and down, 0.0005-0.0009 elsewhere: a quasi-random set, some 15x below
    independent rays' 0.011); 4 of them; (2) the floor's finite size: below the horizon, sky
    shows down to atan(h / R) (h the probe's height, R = 10 m the floor's half side), a band of
    solid angle at most 2 pi atan(h / R), cosine at most 1, so E/pi is at most 2 atan(h / R)
    above the closed form (0.002 here); the 1 cm marker, 14 m away, subtends 5e-7 sr. Measured:
    0.0013 at worst (horizontal), 0.0002 up and down, against 0.0025 to 0.0056."""
    src = _black_floor(tmp_path / "floor.glb")
    res = bake(src, tmp_path / "o" / "floor.glb", Settings(quality="medium", resolution=32, sky=(1.0, 1.0, 1.0),
                                                         probes=20.0))
    doc = json.loads((tmp_path / "o" / "floor_probes.json").read_text())
    assert len(doc["probes"]) == 1 and doc["probes"][0]["valid"]
    at = np.asarray(doc["probes"][0]["position"])
    assert np.allclose(at, [0, 0.01, 0], atol=1e-6)
    sh = np.asarray(doc["probes"][0]["sh"])
    s = np.sqrt(0.5)
    normals = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1],
                        [s, s, 0], [0, s, -s], [-s, -s, 0], [0, -s, s]], float)
    got = probes.evaluate(sh, normals)  # (m, 3): the sky is white, so every channel alike
    want = (1 + normals[:, 1]) / 2
    rng = np.random.default_rng(7)
    base = probes.directions(res.probes.rays_per_probe)
    errors = []
    for _ in range(64):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        d = base @ (q * np.sign(np.diag(r))).T
        coeff = (4 * np.pi / len(d)) * (probes.basis(d).T @ (d[:, 1] > 0).astype(float)) * probes.BANDS
        errors.append(probes.basis(normals) @ coeff - want)
    se = np.sqrt((np.asarray(errors) ** 2).mean(0))
    assert res.probes.rays_per_probe == probes.RAYS["medium"]
    horizon = 2 * np.arctan(at[1] / 10.0)
    assert np.all(np.abs(got - want[:, None]) <= 4 * se[:, None] + horizon), (got[:, 0], want, se)
    assert (4 * se + horizon).max() < 0.01  # 1/2 or 0 for 1 (up, an axis swapped or a sign turned) is 50 of these

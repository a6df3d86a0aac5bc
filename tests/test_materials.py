"""Materials as game assets use them (issue 8): textured albedo per patch footprint, texture
transforms, vertex colours, MASK and BLEND transparency, a uniform sky through a window, and the
sphere and torus fixture. Scenes from fixtures/make_materials.py."""

import numpy as np
import pytest

from lightbake.core import materials
from lightbake.core.colour import srgb_to_linear
from lightbake.core.settings import Settings
from lightbake.core.tolerances import ALBEDO_MAX
from lightbake.fixtures import analytic
from lightbake.fixtures import make_materials as mm
from lightbake.run.bake import bake

DRAFT = Settings(quality="draft", resolution=48, denoise=False)


def test_texture_sampling_wrap_modes_and_pixel_centres():
    img = np.arange(2 * 4 * 4, dtype=np.float32).reshape(2, 4, 4)
    for mode, u, expect_x in ((materials.REPEAT, 1.125, 0), (materials.MIRROR, 1.125, 3), (materials.CLAMP, 5.0, 3),
                              (materials.REPEAT, -0.125, 3), (materials.MIRROR, -0.125, 0)):
        ref = materials.TextureRef(image=img, wrap_s=mode, wrap_t=materials.CLAMP)
        got = ref.sample(np.array([[u, 0.25]]))[0]
        assert np.allclose(got, img[0, expect_x]), (mode, u, got)
    # Halfway between pixel centres: the mean of the two.
    ref = materials.TextureRef(image=img)
    assert np.allclose(ref.sample(np.array([[0.25, 0.25]]))[0], (img[0, 0] + img[0, 1]) / 2)


@pytest.mark.parametrize("colour", [True, False])
def test_8_bit_textures_read_through_their_levels_as_their_float_values(colour):
    """Textures stay 8-bit in memory (colour.levels reads them): a 4K texture was 256 MB of
    float32 (and seconds of float64 conversion) before. Samples and the mean must be what the
    float path gives, bit for bit, on every value and at fractional positions."""
    from lightbake.core import colour as col
    rng = np.random.default_rng(7)
    rgba = rng.integers(0, 256, (37, 53, 4), dtype=np.uint8)
    rgba[0, :4, 0] = [0, 10, 11, 255]  # either side of sRGB's linear segment (0.04045 = 10.3 / 255)
    rgb64 = (col.srgb_to_linear(rgba[..., :3] / 255.0) if colour else rgba[..., :3] / 255.0)
    as_float = np.concatenate([rgb64, rgba[..., 3:] / 255.0], -1).astype(np.float32)
    uv = rng.random((5000, 2)) * 3 - 1
    for wrap in (materials.REPEAT, materials.CLAMP, materials.MIRROR):
        a = materials.TextureRef(image=as_float, wrap_s=wrap, wrap_t=wrap).sample(uv)
        b = materials.TextureRef(image=rgba, levels=col.levels(colour), wrap_s=wrap, wrap_t=wrap).sample(uv)
        assert np.array_equal(a, b)
    assert np.array_equal(col.mean_rgb8(rgba, colour), rgb64.reshape(-1, 3).mean(0))


def test_texture_transform_is_offset_rotation_scale():
    img = np.zeros((4, 4, 4), np.float32)
    img[0, 3] = 1.0  # top-right pixel, centre (0.875, 0.125)
    # The extension's uv' = T R S uv with R = [[cos, sin], [-sin, cos]]: a rotation of 90 degrees
    # takes (u, v) to (v, -u), an offset of (0, 1) brings it back into the image.
    c, s = 0.0, 1.0
    ref = materials.TextureRef(image=img, wrap_s=materials.CLAMP, wrap_t=materials.CLAMP,
                             transform=np.array([[c, s, 0.0], [-s, c, 1.0]]))
    # (0.125, 0.125) -> (0.125, 0.875): column 0, row 3; (0.875, 0.875) -> (0.875, 0.125).
    assert np.allclose(ref.sample(np.array([[0.125, 0.125]]))[0], img[3, 0])
    assert np.allclose(ref.sample(np.array([[0.875, 0.875]]))[0], img[0, 3])


def test_patch_albedo_is_the_texture_over_its_footprint_and_the_carpet_bleeds_red(tmp_path):
    r = bake(mm.textured_floor(tmp_path / "t.glb"), tmp_path / "o.glb", DRAFT)
    pt = r.patches
    red = srgb_to_linear(np.array([1.0, 0.0, 0.0])).clip(0, ALBEDO_MAX)
    floor = r.patches_of("floor")
    x = pt.centre[floor, 0]
    # Away from the colour edge at x = 0 (bilinear blend over one texture pixel, 1/8 m, plus the
    # patch's own width): pure red, pure white.
    half = 0.125 + 4 * 2.0 / 48
    assert np.allclose(pt.albedo[floor[x < -half]], red, atol=1e-3)
    assert np.allclose(pt.albedo[floor[x > half]], ALBEDO_MAX, atol=1e-3)
    # The wall over the red half turns red: its red-to-green ratio against the other wall's.
    v = r.gathered.indirect  # the walls' direct light is the white point light's
    left, right = r.texels_of("left_wall"), r.texels_of("right_wall")
    ratio_left = v[left, 0].sum() / v[left, 1].sum()
    ratio_right = v[right, 0].sum() / v[right, 1].sum()
    assert ratio_left > 1.5 * ratio_right, (ratio_left, ratio_right)


@pytest.mark.parametrize("relightable", [False, True])
def test_an_emissive_texture_lights_the_floor_in_its_colours_with_its_mean_power(tmp_path, relightable):
    # A panel whose emissive texture is red on one half and blue on the other, over a floor:
    # under the red half the floor is lit red, under the blue half blue, and the floor's total
    # irradiance is that of a uniform panel of the texture's mean emission, within 4 standard
    # errors (the texels' estimates are independent; their errors from the bakes' own variances).
    s = Settings(quality="medium", resolution=64, denoise=False, relightable=relightable)
    t = bake(mm.emissive_panel(tmp_path / "t.glb"), tmp_path / "t" / "o.glb", s)
    u = bake(mm.emissive_panel(tmp_path / "u.glb", textured=False), tmp_path / "u" / "o.glb", s.replace(seed=9))
    k = t.texels_of("floor")
    x = np.nanmean(t.texels.sample_position[k, :, 0], 1)
    d = t.gathered.direct[k]
    left, right = k[x < -0.3], k[x > 0.3]
    red_l, blue_l = t.gathered.direct[left, 0].sum(), t.gathered.direct[left, 2].sum()
    red_r, blue_r = t.gathered.direct[right, 0].sum(), t.gathered.direct[right, 2].sum()
    assert red_l > 3 * blue_l and blue_r > 3 * red_r
    assert (d[:, 1] == 0).all()  # the texture has no green
    ku = u.texels_of("floor")
    np.testing.assert_array_equal(t.texels.x[k], u.texels.x[ku])
    a = t.texels.area[k]
    total_t, total_u = (a[:, None] * d).sum(0), (a[:, None] * u.gathered.direct[ku]).sum(0)
    se = np.sqrt((a[:, None] ** 2 * (t.gathered.std_error[k] ** 2 + u.gathered.std_error[ku] ** 2)).sum(0))
    assert (np.abs(total_t - total_u)[[0, 2]] < 4 * se[[0, 2]]).all(), (total_t, total_u, se)


def test_texture_transform_swaps_the_halves(tmp_path):
    # u' = 1 - u (scale -1, offset 1): the red half moves to x > 0.
    r = bake(mm.textured_floor(tmp_path / "t.glb", transform={"offset": [1.0, 0.0], "scale": [-1.0, 1.0]}),
             tmp_path / "o.glb", DRAFT)
    floor = r.patches_of("floor")
    x = r.patches.centre[floor, 0]
    half = 0.125 + 4 * 2.0 / 48
    assert (r.patches.albedo[floor[x > half], 1] < 1e-3).all()
    assert (r.patches.albedo[floor[x < -half], 1] > 0.99).all()


def test_vertex_colours_tint_the_albedo(tmp_path):
    r = bake(mm.sphere_torus(tmp_path / "s.glb"), tmp_path / "o.glb", DRAFT)
    floor = r.patches_of("floor")
    z = r.patches.centre[floor, 2]
    # COLOR_0 runs linearly from (0.6, 0.6, 1) at z = -2 to (1, 0.6, 0.6) at z = +2, times 0.8.
    s = (z + 2) / 4
    expect = 0.8 * (np.array([0.6, 0.6, 1.0]) + s[:, None] * np.array([0.4, 0.0, -0.4]))
    # A patch spans up to 4 texels of 4/48 m: the colour changes by 0.4 x 0.8 x 0.33 / 4 across it.
    assert np.abs(r.patches.albedo[floor] - expect).max() < 0.03


def test_sphere_and_torus_bake_with_a_shadow(tmp_path):
    # 80: about 9 texels a metre, the density xatlas alone gave for 48 (atlases are now at most
    # --resolution a side; at 48 the padding of the many small charts leaves 2.7 a metre)
    r = bake(mm.sphere_torus(tmp_path / "s.glb"), tmp_path / "o.glb", DRAFT.replace(resolution=80))
    v = r.gathered.value
    assert np.isfinite(v).all() and (v >= 0).all()
    floor = r.texels_of("floor")
    p = r.texels.sample_position[floor, 0]
    # Straight under the sphere's centre (-0.7, 0, 0) against the open floor at the same distance
    # from the light on the other side (x = +0.7 lies under the torus: use z instead).
    under = floor[np.hypot(p[:, 0] + 0.7, p[:, 2]) < 0.1]
    light = np.array([0, 2.5, 1.0])
    d_under = np.linalg.norm(np.array([-0.7, 0, 0]) - light)
    open_ = floor[(np.abs(np.linalg.norm(p - light, axis=1) - d_under) < 0.05) & (p[:, 2] > 1.2)]
    assert len(under) and len(open_)
    assert v[under, 1].mean() < 0.3 * v[open_, 1].mean()


def _sun_floor(r):
    floor = r.texels_of("floor")
    p = r.texels.sample_position[floor, 0]
    return floor, p


@pytest.mark.parametrize("mode", ["MASK", "OPAQUE"])
def test_a_fence_casts_a_fence_shaped_shadow(tmp_path, mode):
    r = bake(mm.fence(tmp_path / "f.glb", mode), tmp_path / "o.glb", DRAFT.replace(resolution=160))
    floor, p = _sun_floor(r)
    d = r.gathered.direct[floor, 1]
    lit = 1.0 / np.pi  # 1 lux straight down on a horizontal floor: E / pi
    outside = (np.abs(p[:, 0]) > 1.1) | (np.abs(p[:, 2]) > 1.1)
    assert np.allclose(d[outside], lit, rtol=1e-6)
    inside = (np.abs(p[:, 0]) < 0.9) & (np.abs(p[:, 2]) < 0.9)
    if mode == "OPAQUE":
        assert np.abs(d[inside]).max() == 0
        return
    # The bars: u = (x + 1) / 2 on the fence, 8 bars, each period 1/4 m, bar then gap. Texels
    # more than a texel (in phase of a period: 4 / texels per metre) inside a bar are dark,
    # inside a gap lit; half the area is lit.
    u = (p[inside, 0] + 1) / 2
    phase = (u * 8) % 1.0
    w = 4.0 / r.atlas.texels_per_metre
    assert w < 0.2
    in_bar = (phase > w) & (phase < 0.5 - w)
    in_gap = (phase > 0.5 + w) & (phase < 1 - w)
    assert in_bar.sum() > 20 and in_gap.sum() > 20
    assert d[inside][in_bar].max() < 0.05 * lit
    assert d[inside][in_gap].min() > 0.95 * lit
    assert abs(d[inside].mean() / lit - 0.5) < 0.08


def test_tinted_glass_passes_one_minus_alpha_tinted(tmp_path):
    r = bake(mm.fence(tmp_path / "g.glb", "BLEND", 0.5, (1.0, 0.2, 0.2)), tmp_path / "o.glb", DRAFT)
    floor, p = _sun_floor(r)
    inside = (np.abs(p[:, 0]) < 0.9) & (np.abs(p[:, 2]) < 0.9)
    expect = 0.5 * np.array([ALBEDO_MAX, 0.2, 0.2]) / np.pi
    assert np.allclose(r.gathered.direct[floor[inside]], expect, rtol=1e-6)


def test_sky_through_a_window_lights_the_floor_below_and_nothing_behind_the_wall(tmp_path):
    s = Settings(quality="medium", resolution=128, gather_rays=1024, denoise=False, sky=(2.0, 2.0, 2.0))
    r = bake(mm.window_room(tmp_path / "w.glb"), tmp_path / "o.glb", s)
    v, d, se = r.gathered.value, r.gathered.direct, r.gathered.std_error
    b = r.texels_of("b-y")  # the second room's floor
    assert len(b) and np.abs(v[b]).max() == 0.0
    a = r.texels_of("a-y")
    p = r.texels.sample_position[a, 0]
    centre = a[np.hypot(p[:, 0] - 1, p[:, 2] - 1) < 0.15]
    # Direct sky at the centre: L x F(point -> window). Over 0.15 m F changes by under 2%.
    F = analytic.window_view_factor(0.3, 2.0)
    got = d[centre, 1].mean()
    sigma = np.sqrt((se[centre, 1] ** 2).sum()) / len(centre)  # an upper bound: se includes indirect
    assert abs(got - 2.0 * F) < 4 * sigma + 0.02 * 2.0 * F, (got, 2.0 * F, sigma)
    # Light bounces: the walls of room A, which see no sky directly except through reflection
    # from the floor, are lit; the lightmap exceeds the direct part under the window.
    assert v[centre, 1].mean() > got


def test_material_fixtures_and_their_bakes_pass_the_khronos_validator(tmp_path):
    from test_bake import _validate
    paths = []
    for name, build in mm.ALL.items():
        src = build(tmp_path / name)
        out = tmp_path / "out" / name
        bake(src, out, DRAFT.replace(sky=(1.0, 1.0, 1.0)))
        paths += [src, out]
    for r in _validate(paths):
        errors = [m for m in r["messages"] if m["severity"] <= 1]
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, (r.get("uri"), errors)


def _write_exr(path, img):
    import OpenImageIO as oiio
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.FLOAT))
    out.write_image(np.ascontiguousarray(img, np.float32))
    out.close()
    return path


def _sun_and_sky(h=32):
    """An equirectangular map: 0.5 everywhere, and a 2 x 2 pixel sun of 2000 at 30 degrees from
    the zenith."""
    img = np.full((h, 2 * h, 3), 0.5)
    y, x = int(h * 30 / 180), int(2 * h * 0.625)
    img[y:y + 2, x:x + 2] = 2000.0
    return img


def test_environment_pdf_integrates_to_one_and_matches_its_samples():
    from lightbake.core.sky import Environment
    env = Environment(_sun_and_sky())
    rng = np.random.default_rng(1)
    d = rng.normal(size=(400000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert abs(env.pdf(d).mean() * 4 * np.pi - 1) < 0.05  # uniform directions: E[pdf] x 4 pi = 1
    s, p = env.sample(rng.random(1000), rng.random(1000))
    assert np.allclose(np.linalg.norm(s, axis=1), 1)
    assert np.allclose(p, env.pdf(s), rtol=1e-6)
    # Round trip of the mapping: a direction's pixel holds the radiance sampled there.
    row = np.minimum((np.arccos(s[:, 1]) / np.pi * 32).astype(int), 31)
    column = np.minimum(((0.5 + np.arctan2(s[:, 0], -s[:, 2]) / (2 * np.pi)) % 1 * 64).astype(int), 63)
    assert np.allclose(env.radiance(s)[:, 0], env.image[row, column, 0])


def _plane(tmp_path):
    from lightbake.fixtures import analytic
    def build(doc, blob):
        m = analytic.gltfdoc.add_material(doc, "ground", (0.5, 0.5, 0.5, 1))
        analytic.add_quad(doc, blob, "floor", mm.floor(2.0), m)
    return analytic.write(build, tmp_path / "plane.glb")


def test_environment_map_lights_an_open_plane_as_its_cosine_integral_without_fireflies(tmp_path):
    img = _sun_and_sky()
    sky = _write_exr(tmp_path / "sky.exr", img)
    h, w = img.shape[:2]
    # E / pi of an upward plane: (1 / pi) sum over pixels of L cos(theta) dOmega, by quadrature.
    th = (np.arange(h * 8) + 0.5) / (h * 8) * np.pi
    rows = np.repeat(np.arange(h), 8)
    up = th < np.pi / 2
    ring = (np.cos(th) * np.sin(th) * (np.pi / (h * 8)) * (2 * np.pi / w))[up]
    expect = (img[rows[up], :, 1].sum(1) * ring).sum() / np.pi
    s = Settings(quality="medium", resolution=16, gather_rays=16, emitter_samples=16, denoise=False, sky=str(sky),
                 target_error=0)  # the same samples with and without importance sampling
    r = bake(_plane(tmp_path), tmp_path / "o.glb", s)
    v, se = r.gathered.value[:, 1], r.gathered.std_error[:, 1]
    assert abs(v.mean() - expect) < 4 * np.sqrt((se ** 2).sum()) / len(v) + 1e-3 * expect, (v.mean(), expect)
    # Importance sampling against cosine rays alone: the small sun's fireflies.
    r0 = bake(_plane(tmp_path), tmp_path / "o0.glb", s.replace(emitter_samples=0))
    assert r0.gathered.std_error[:, 1].mean() > 5 * se.mean(), (r0.gathered.std_error[:, 1].mean(), se.mean())


def test_ext_lights_image_based_irradiance_lights_the_scene(tmp_path):
    import pygltflib as gl
    src = _plane(tmp_path)
    doc = gl.GLTF2().load(str(src))
    coeffs = [[3.0, 3.0, 3.0]] + [[0.0, 0.0, 0.0]] * 8  # constant irradiance E = 3 x 0.282095
    doc.extensions = {"EXT_lights_image_based": {"lights": [{"irradianceCoefficients": coeffs, "intensity": 2.0,
                                                             "specularImageSize": 1, "specularImages": []}]}}
    doc.extensionsUsed = (doc.extensionsUsed or []) + ["EXT_lights_image_based"]
    doc.scenes[0].extensions = {"EXT_lights_image_based": {"light": 0}}
    doc.save_binary(str(tmp_path / "ibl.glb"))
    r = bake(tmp_path / "ibl.glb", tmp_path / "o.glb", DRAFT)
    expect = 2.0 * 3.0 * 0.282095 / np.pi  # E / pi on an open plane
    assert abs(r.gathered.value[:, 1].mean() / expect - 1) < 0.01


def test_bad_sky_file_is_a_clean_error(tmp_path, capsys):
    from lightbake.cli.main import main
    (tmp_path / "sky.exr").write_bytes(b"not an exr")
    code = main(["bake", str(_plane(tmp_path)), "-o", str(tmp_path / "o" / "x.glb"), "--sky", str(tmp_path / "sky.exr")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "sky.exr" in err[0] and not (tmp_path / "o" / "x.glb").exists()


def test_a_double_sided_sheet_gets_a_texel_per_side(tmp_path):
    import pygltflib as gl
    r = bake(mm.two_sided_sheet(tmp_path / "s.glb"), tmp_path / "o.glb", DRAFT.replace(resolution=64))
    top, under = r.texels_of("sheet"), r.texels_of("sheet", "back")
    assert len(top) and len(under)
    d, v = r.gathered.direct, r.gathered.value
    assert np.allclose(d[top], 1 / np.pi, rtol=1e-6)  # 1 lux straight down
    assert np.abs(d[under]).max() == 0  # the sun does not reach the underside ...
    # ... the lit floor does: at the sheet's centre it sees the 4 m floor (radiance 0.8 / pi where
    # lit) less the 1 m shadow under it; over the sheet, and with the bounces, within 20%.
    expect = 0.8 / np.pi * (analytic.window_view_factor(2.0, 1.0) - analytic.window_view_factor(0.5, 1.0))
    assert abs(v[under, 1].mean() / expect - 1) < 0.2, (v[under, 1].mean(), expect)
    # The floor under the sheet is in its shadow.
    floor = r.texels_of("floor")
    p = r.texels.sample_position[floor, 0]
    assert np.abs(d[floor[(np.abs(p[:, 0]) < 0.4) & (np.abs(p[:, 2]) < 0.4)]]).max() == 0
    # The output: the sheet is two single-sided primitives, the back one with its normals turned.
    doc = gl.GLTF2().load(str(tmp_path / "o.glb"))
    sheet = [m for m in doc.meshes if m.name == "sheet"][0]
    assert len(sheet.primitives) == 2
    assert [p.extras["lightbake"].get("side") for p in sheet.primitives] == [None, "back"]
    assert all(doc.materials[p.material].doubleSided is False for p in sheet.primitives)
    from lightbake.viewer.scene import read
    view = read(tmp_path / "o.glb")  # the viewer reads both sides
    assert len(view.draws) >= 3


def test_single_sided_faces_are_lit_on_their_front_and_block_both_ways(tmp_path):
    r = bake(mm.two_sided_sheet(tmp_path / "s.glb", double_sided=False, facing_up=False), tmp_path / "o.glb",
             DRAFT.replace(resolution=64))
    front, back = r.texels_of("sheet"), r.texels_of("sheet", "back")
    assert len(back) == 0 and r.report["stages"][1]["skipped"]
    assert np.abs(r.gathered.direct[front]).max() == 0  # it faces down, away from the sun
    floor = r.texels_of("floor")
    p = r.texels.sample_position[floor, 0]
    assert np.abs(r.gathered.direct[floor[(np.abs(p[:, 0]) < 0.4) & (np.abs(p[:, 2]) < 0.4)]]).max() == 0


def test_a_closed_double_sided_mesh_stays_single(tmp_path):
    r = bake(mm.closed_box(tmp_path / "b.glb"), tmp_path / "o.glb", DRAFT)
    sides = [s for s in r.report["stages"] if s["name"] == "sides"][0]
    assert sides["skipped"] and "closed" in sides["reason"]
    assert r.scene.front_triangles is None


def test_the_viewer_shows_each_side_of_a_two_sided_sheet_with_its_own_lightmap(tmp_path):
    # The two sides are coplanar single-sided primitives: the viewer must cull back faces (as
    # engines do for doubleSided false), or the top's light would show from below too.
    import pygltflib as gl
    from PIL import Image

    from lightbake.cli.main import main
    from lightbake.core.colour import srgb_to_linear
    r = bake(mm.two_sided_sheet(tmp_path / "s.glb"), tmp_path / "o" / "s.glb", Settings(quality="medium", resolution=96))
    top, under = r.texels_of("sheet"), r.texels_of("sheet", "back")
    doc = gl.GLTF2().load(str(tmp_path / "o" / "s.glb"))
    s = float(np.sqrt(0.5))
    for name, y, q in (("below", 0.2, [s, 0, 0, s]), ("above", 2.2, [-s, 0, 0, s])):
        doc.cameras.append(gl.Camera(type="perspective", name=name,
                                     perspective=gl.Perspective(yfov=0.5, znear=0.01, aspectRatio=1.0)))
        doc.nodes.append(gl.Node(name=name, camera=len(doc.cameras) - 1, translation=[0.0, y, 0.0], rotation=q))
        doc.scenes[0].nodes.append(len(doc.nodes) - 1)
    doc.save_binary(str(tmp_path / "cams.glb"))
    seen = {}
    for name in ("below", "above"):
        png = tmp_path / f"{name}.png"
        assert main(["view", str(tmp_path / "cams.glb"), "--camera", name, "--screenshot", str(png),
                     "--size", "64x64", "--exposure", "0"]) == 0  # one exposure for both (auto meters each)
        seen[name] = srgb_to_linear(np.asarray(Image.open(png).convert("RGB"), float) / 255)[24:40, 24:40, 1].mean()
    expect = r.gathered.value[under, 1].mean() / r.gathered.value[top, 1].mean()
    assert abs(seen["below"] / seen["above"] / expect - 1) < 0.1, (seen, expect)

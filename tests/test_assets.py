"""Real assets as users bring them (issue 19): the Khronos WaterBottle (metal in a texture), the
Blender-exported LowPoly scene, and small files made in code that show one problem each."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lightbake import fixtures
from lightbake.core.colour import srgb_to_linear
from lightbake.core.settings import Settings
from lightbake.fixtures import make_materials as mm
from lightbake.io import load
from lightbake.run.bake import bake

# The sample assets live in the repository, not in the installed package (they are tests' data).
ASSETS = Path(__file__).resolve().parents[1] / "fixtures" / "assets"
WATER_BOTTLE = ASSETS / "WaterBottle" / "WaterBottle.gltf"
LOW_POLY = ASSETS / "LowPoly" / "low-poly.gltf"
DRAFT = Settings(quality="draft", resolution=48, denoise=False)


# -- 1. Metallic textures ------------------------------------------------------------------------

def test_water_bottle_albedo_takes_metal_from_the_texture_blue_channel():
    """metallicFactor is 1 (the default) and the metal is in the texture's blue channel: the
    material's diffuse albedo is mean(baseColor x (1 - metallic)) over the texture's pixels,
    computed here from the PNGs themselves, not 0."""
    base = srgb_to_linear(np.asarray(Image.open(WATER_BOTTLE.parent / "WaterBottle_baseColor.png"), np.float64) / 255)
    orm = np.asarray(Image.open(WATER_BOTTLE.parent / "WaterBottle_occlusionRoughnessMetallic.png"), np.float64) / 255
    expect = (base[..., :3] * (1 - orm[..., 2:3])).reshape(-1, 3).mean(0)
    s = load.load(WATER_BOTTLE)
    # The mean is taken on a 512 x 512 grid of bilinear samples of the 2048 x 2048 textures.
    np.testing.assert_allclose(s.materials.albedo[0], expect, rtol=0.02)
    assert s.instances.lightmapped.all() and not s.warnings


def test_water_bottle_bakes_with_metal_dark_and_the_rest_lit(tmp_path):
    r = bake(WATER_BOTTLE, tmp_path / "out.glb", DRAFT.replace(sky=(1.0, 1.0, 1.0)))
    pt = r.patches
    area = pt.area / pt.area.sum()
    metal = pt.albedo.max(1) < 0.01
    # A good part of the bottle is metal (about 41% of the texture), and the rest reflects.
    assert 0.1 < area[metal].sum() < 0.9
    assert (pt.albedo.max(1) > 0.2).any()
    # Under a uniform sky of radiance 1, irradiance is at most pi; the outside of the bottle sees
    # most of the sky, dielectric and metal alike.
    tx = r.texels_of("WaterBottle")
    value = r.gathered.value[tx] @ np.array([0.2126, 0.7152, 0.0722])
    assert np.median(value) > 0.3 and np.isfinite(value).all()


def _emissive_metal(path, with_floor):
    def build(doc, blob):
        panel = gltfdoc_material(doc, "chrome_light", metallic=1.0, emissive=(1, 1, 1))
        mm.add_quad(doc, blob, "panel", [[-0.5, 1, -0.5], [0.5, 1, -0.5], [0.5, 1, 0.5], [-0.5, 1, 0.5]], panel)
        if with_floor:
            steel = gltfdoc_material(doc, "steel", metallic=1.0)
            mm.add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], steel)
    return mm.write(build, path)


def gltfdoc_material(doc, name, metallic, emissive=(0, 0, 0)):
    from lightbake.io import gltfdoc
    k = gltfdoc.add_material(doc, name, (0.9, 0.9, 0.9, 1), emissive=emissive)
    doc.materials[k].pbrMetallicRoughness.metallicFactor = metallic
    return k


def test_a_scene_whose_every_surface_is_metal_is_baked_with_a_warning(tmp_path):
    """Every primitive has zero diffuse albedo (metal): it used to be refused ("no primitive needs
    a lightmap"); it is baked, and the warning says why its lightmap is black."""
    r = bake(_emissive_metal(tmp_path / "metal.glb", False), tmp_path / "out.glb", DRAFT)
    assert any("no diffuse albedo" in w for w in r.report["warnings"])
    assert r.scene.instances.lightmapped.all()


def test_a_metal_floor_is_baked_and_named_in_a_warning(tmp_path):
    r = bake(_emissive_metal(tmp_path / "metal.glb", True), tmp_path / "out.glb", DRAFT)
    floor = [w for w in r.report["warnings"] if "'steel'" in w]
    assert len(floor) == 1 and "metallic 1" in floor[0] and "blocks light" in floor[0]
    # The emissive panel has no diffuse albedo either, but something else is baked: it is left out.
    assert any("panel" in x["what"] and "purely emissive" in x["reason"] for x in r.report["left_out"])
    # The floor's lightmap holds the irradiance the panel gives it, though it reflects none of it.
    tx = r.texels_of("floor")
    assert len(tx) and (r.gathered.value[tx].max(1) > 0).mean() > 0.9


# -- 3. Animation ---------------------------------------------------------------------------------

ANIMATED = fixtures.path("blender/animated.glb")  # made by fixtures/blender/assets.py


def test_animated_nodes_are_named_with_the_pose_they_were_baked_at(tmp_path):
    r = bake(ANIMATED, tmp_path / "out.glb", DRAFT)
    moving = {x["what"]: x["reason"] for x in r.report["left_out"] if x["reason"].startswith("animated")}
    assert set(moving) == {"mesh 'Cube.001' (node 'Door')", "mesh 'Cube.002' (node 'Lift')",
                           "mesh 'Cube.003' (node 'Crate')"}
    assert "rotation of node 'Door' by animation 'DoorAction'" in moving["mesh 'Cube.001' (node 'Door')"]
    # The crate has no channel of its own: it rides on the lift.
    assert "translation of node 'Lift'" in moving["mesh 'Cube.003' (node 'Crate')"]
    assert all("baked at the pose the file's nodes store" in v for v in moving.values())
    assert int((r.scene.instances.back_of < 0).sum()) == 5  # every mesh baked, at that pose


def test_animated_skip_leaves_moving_nodes_out_and_keeps_them_in_the_output(tmp_path):
    import pygltflib as gl
    r = bake(ANIMATED, tmp_path / "out.glb", DRAFT.replace(animated="skip"))
    names = " ".join(r.scene.instances.names)
    assert "'Door'" not in names and "'Lift'" not in names and "'Crate'" not in names and "'Box'" in names
    assert all("--animated skip" in x["reason"] for x in r.report["left_out"] if x["reason"].startswith("animated"))
    out = gl.GLTF2().load(str(tmp_path / "out.glb"))
    assert len(out.animations) == 2  # the animations play in the engine as before
    door = next(n for n in out.nodes if n.name == "Door")
    assert out.meshes[door.mesh].primitives[0].attributes.TEXCOORD_1 is None
    # The moving meshes' triangles are not in the bake's scene (they cast no baked shadow).
    static = bake(ANIMATED, tmp_path / "static.glb", DRAFT)
    assert static.scene.triangle_count > r.scene.triangle_count


def _channel_doc(path, values, interpolation="LINEAR", on_light=False):
    """A floor and a box whose node carries one translation channel of these keyframe values."""
    from lightbake.io import gltfdoc

    def build(doc, blob):
        m = gltfdoc.add_material(doc, "grey", (0.5, 0.5, 0.5, 1))
        mm.add_quad(doc, blob, "floor", [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], m)
        mm.add_lights(doc, [({"type": "point", "intensity": 2.0}, {"translation": [0, 1.5, 0]})])
        target = len(doc.nodes) - 1 if on_light else mm.add_quad(doc, blob, "box", [[0, 0.5, 0], [0.2, 0.5, 0],
                                                                                     [0.2, 0.5, -0.2], [0, 0.5, -0.2]], m)
        doc.nodes[target].translation = [0.0, 0.25, 0.0]
        v = np.asarray(values, np.float32).reshape(-1, 3)
        times = np.arange(len(v) // (3 if interpolation == "CUBICSPLINE" else 1), dtype=np.float32)[:, None]
        import pygltflib as gl
        doc.animations.append(gl.Animation(name="A", samplers=[gl.AnimationSampler(
            input=blob.add_accessor(times, minmax=True), output=blob.add_accessor(v), interpolation=interpolation)],
            channels=[gl.AnimationChannel(sampler=0, target=gl.AnimationChannelTarget(node=target, path="translation"))]))
    return mm.write(build, path)


def test_constant_channels_move_nothing_and_moving_lights_are_named(tmp_path):
    """Exporters that sample every object write channels that hold the stored value: not motion."""
    still = load.load(_channel_doc(tmp_path / "still.glb", [[0, 0.25, 0]] * 4))
    assert not [x for x in still.skipped if x["reason"].startswith("animated")]
    cubic = load.load(_channel_doc(tmp_path / "cubic.glb", [[0, 0, 0], [0, 0.25, 0], [0, 0, 0]] * 3, "CUBICSPLINE"))
    assert not [x for x in cubic.skipped if x["reason"].startswith("animated")]
    moving = load.load(_channel_doc(tmp_path / "moving.glb", [[0, 0.25, 0], [0, 0.5, 0]]))
    assert [x["what"] for x in moving.skipped if x["reason"].startswith("animated")] == ["mesh 'box' (node 'box')"]
    light = _channel_doc(tmp_path / "light.glb", [[0, 0.25, 0], [1, 0.25, 0]], on_light=True)
    assert [x["what"] for x in load.load(light).skipped if x["reason"].startswith("animated")] == ["light node 'light0'"]
    assert len(load.load(light, animated="skip").lights) == 0


# -- 4. Blocked lights ---------------------------------------------------------------------------

def _enclosed_warnings(path):
    from test_enclosed import _warnings  # tests/test_enclosed.py: load, trace, enclosed_lights
    return _warnings(path)


def test_a_spot_inside_its_closed_lamp_shade_is_warned_of_by_name(tmp_path):
    """fixtures/blender/blocked_spot.glb (Blender): a spot inside a closed cone mesh, and a point
    light in the open. The bake warns of the spot, naming the shade, and of nothing else."""
    r = bake(fixtures.path("blender/blocked_spot.glb"), tmp_path / "out.glb", DRAFT)
    shut = [w for w in r.report["warnings"] if "shut in" in w]
    assert len(shut) == 1 and "light 'Spot'" in shut[0] and "node 'Lamp shade'" in shut[0]
    assert "'Fill'" not in " ".join(r.report["warnings"])


def test_the_low_poly_lantern_shuts_in_its_point_light():
    """LowPoly (a real Blender export): its one point light sits inside the lantern's closed
    emissive mesh, so it lights only the lantern's inside; the emissive surface lights the scene."""
    w = _enclosed_warnings(LOW_POLY)
    assert len(w) == 1 and "light 'Point.001'" in w[0] and "node 'Cube.036'" in w[0]


def test_lights_in_rooms_or_behind_glass_are_not_shut_in(tmp_path):
    from lightbake.fixtures import analytic
    from lightbake.io import gltfdoc
    # A closed room (walls facing in) round the light stops every ray, on the front of its walls.
    assert _enclosed_warnings(analytic.two_rooms(tmp_path / "rooms.glb")) == []
    assert _enclosed_warnings(fixtures.CORNELL_BOX) == []

    def bulb(doc, blob, blend):
        glass = gltfdoc.add_material(doc, "glass", (0.9, 0.9, 0.9, 0.1 if blend else 1.0))
        if blend:
            doc.materials[glass].alphaMode = "BLEND"
        for name, c in analytic.box_faces((-0.05, 0.95, -0.05), (0.05, 1.05, 0.05), inward=False).items():
            analytic.add_quad(doc, blob, f"bulb{name}", c, glass)
        grey = gltfdoc.add_material(doc, "grey", (0.5, 0.5, 0.5, 1))
        mm.add_quad(doc, blob, "floor", [[-2, 0, 2], [2, 0, 2], [2, 0, -2], [-2, 0, -2]], grey)
        mm.add_lights(doc, [({"type": "point", "intensity": 2.0}, {"translation": [0, 1, 0]})])
    opaque = mm.write(lambda d, b: bulb(d, b, False), tmp_path / "opaque.glb")
    glass = mm.write(lambda d, b: bulb(d, b, True), tmp_path / "glass.glb")
    assert len(_enclosed_warnings(opaque)) == 1  # the same bulb, opaque, shuts it in
    assert _enclosed_warnings(glass) == []  # a BLEND glass of alpha 0.1 lets 90% through


# -- 5. Sizes -------------------------------------------------------------------------------------

def _pebbles(path, count=400):
    from lightbake.fixtures.pebbles import pebbles
    return pebbles(path, count)


def test_resolution_is_the_most_any_atlas_has_a_side(tmp_path):
    """xatlas's own density for a resolution counts only the charts' area, and with many small
    charts its atlas came out larger than asked (612 x 612 for --resolution 256 on a 188k-triangle
    scene). Every atlas is now at most --resolution a side: one where the charts fit at some
    density, several of that size where they cannot."""
    import xatlas

    from lightbake.stages import unwrap
    s = load.load(_pebbles(tmp_path / "pebbles.glb"))
    alone = xatlas.Atlas()  # what xatlas makes of it for a resolution of 512 by itself
    for i in range(len(s.instances)):
        v, f = unwrap._instance_vertices(s, i)
        alone.add_mesh(((v - s.bounds.mean(0)) / s.diagonal).astype(np.float32), f.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding, pack.bilinear, pack.blockAlign = 512, 2, True, False
    alone.generate(xatlas.ChartOptions(), pack)
    assert max(alone.width, alone.height) > 512
    one = unwrap.unwrap(s, Settings(resolution=512))
    assert len(one.sizes) == 1 and one.sizes.max() <= 512 and one.sizes.max() > 0.9 * 512
    notes = []
    # (at 128 they fit one since charts' footprints may touch, issue 26; at 64 the charts' minimum
    # sizes alone exceed 64 x 64)
    several = unwrap.unwrap(s, Settings(resolution=64), notes)
    assert len(several.sizes) > 1 and (several.sizes == 64).all()
    assert any("do not fit one at any density" in n for n in notes)


@pytest.mark.parametrize("name", ["pebbles", "low_poly"])
def test_info_counts_the_texels_and_patches_the_bake_then_uses(tmp_path, name):
    """lightbake info runs the bake's geometry stages (sides, unwrap, texels, patches), so its
    counts are the bake's within 20% (they were 2.3x low on texels and 10x on patches)."""
    from lightbake.run import info
    path = _pebbles(tmp_path / "pebbles.glb", 150) if name == "pebbles" else LOW_POLY
    est = info.describe(path, DRAFT)
    r = bake(path, tmp_path / "out.glb", DRAFT)
    assert est["texels_estimate"] == pytest.approx(r.report["texels"], rel=0.2)
    assert est["patches_estimate"] == pytest.approx(r.report["patches"], rel=0.2)
    assert est["atlases"] == [[x["width"], x["height"]] for x in r.report["lightmaps"]]

"""Real assets as users bring them (issue 19): the Khronos WaterBottle (metal in a texture), the
Blender-exported LowPoly scene, and small files made in code that show one problem each."""

import numpy as np
from PIL import Image

from lightbake import fixtures
from lightbake.core.colour import srgb_to_linear
from lightbake.core.settings import Settings
from lightbake.fixtures import make_materials as mm
from lightbake.io import load
from lightbake.run.bake import bake

ASSETS = fixtures.path("assets")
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

"""Files Blender itself wrote (fixtures/blender/lights, made by fixtures/blender/light_units.py with
Debian's Blender 3.4.1) baked by lightbake, against the Cycles bakes Blender made of the same
scenes: every light type its exporter writes, in every lighting mode, as bright as in Cycles."""

import json
from pathlib import Path

import numpy as np
import pytest

from lightbake.core.data import SPOT_BLENDER, SPOT_GLTF
from lightbake.core.settings import Settings
from lightbake.io import gltf_file, gltf_lights, load
from lightbake.io.images import read_exr
from lightbake.run.bake import bake

LIGHTS = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "lights"


def _ratio(kind, mode, units, tmp_path):
    cyc = read_exr(str(LIGHTS / f"{kind}_cycles.exr"))[..., 0]
    grid = json.loads((LIGHTS / f"{kind}_cycles.json").read_text())
    res = bake(LIGHTS / f"{kind}_{mode}.glb", tmp_path / "o.glb",
               Settings(quality="draft", resolution=128, emitter_samples=64, denoise=False, light_units=units))
    tx = res.texels
    floor = np.flatnonzero((res.scene.material[tx.triangle] == res.scene.materials.names.index("Floor")) & tx.valid
                         & (tx.triangle < (res.scene.front_triangles or len(res.scene.material))))  # the floor's top side
    p = np.nanmean(tx.sample_position[floor], 1)  # glTF Y up: Blender's (x, y) is (x, -z) here
    col = np.abs(p[:, 0][:, None] - np.asarray(grid["x_of_column"])[None]).argmin(1)
    row = np.abs(-p[:, 2][:, None] - np.asarray(grid["y_of_row_from_top"])[None]).argmin(1)
    c = cyc[row, col]
    lit = c > 0.05 * c.max()
    return float(np.median(res.gathered.value[floor, 0][lit] / c[lit]))


@pytest.mark.parametrize("kind", ["point", "spot", "sun", "emitter"])
@pytest.mark.parametrize("mode", ["spec", "compat", "raw"])
def test_blender_exported_lights_are_as_bright_as_in_cycles(tmp_path, kind, mode):
    # The median ratio over the lit floor: comparing 128-texel lightbake texels with the 64-texel
    # Cycles bake's nearest texels leaves a spread, not a bias; 2% holds the bias.
    assert _ratio(kind, mode, f"blender-{mode}", tmp_path) == pytest.approx(1.0, abs=0.02)


def test_auto_reads_blender_files_in_the_exporters_default_mode(tmp_path):
    assert gltf_lights.light_convention(gltf_file.read_gltf(LIGHTS / "point_spec.glb")[0], "auto") == "blender-spec"
    s = load.load(LIGHTS / "spot_spec.glb")
    assert s.lights.spot_model[0] == SPOT_BLENDER
    # 100 W exported as 683 * 100 / (4 pi) cd comes back as 100 / (4 pi).
    np.testing.assert_allclose(load.load(LIGHTS / "point_spec.glb").lights.intensity[0], 100 / (4 * np.pi), rtol=1e-6)
    assert _ratio("point", "spec", "auto", tmp_path) == pytest.approx(1.0, abs=0.02)
    # Read as stated, the SPEC file is 683 times too bright for what Cycles showed.
    assert _ratio("point", "spec", "gltf", tmp_path) == pytest.approx(683, rel=0.02)


def test_other_files_keep_gltf_units(tmp_path):
    from lightbake.fixtures import analytic
    p = analytic.plane_with_point_light(tmp_path / "pt.glb", 1.0, 5.0, kind="spot",
                                      spot={"innerConeAngle": 0.2, "outerConeAngle": 0.4})
    s = load.load(p)
    assert s.lights.spot_model[0] == SPOT_GLTF
    np.testing.assert_allclose(s.lights.intensity[0], 5.0)

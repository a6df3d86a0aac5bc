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
    return _ratio_of(LIGHTS / f"{kind}_{mode}.glb", kind, units, tmp_path)


def _ratio_of(path, kind, units, tmp_path):
    """Median of lightbake's floor texels over the Cycles bake of the same scene (`kind`)."""
    cyc = read_exr(str(LIGHTS / f"{kind}_cycles.exr"))[..., 0]
    grid = json.loads((LIGHTS / f"{kind}_cycles.json").read_text())
    res = bake(path, tmp_path / "o.glb",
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


def _as_if_written_by(src: Path, generator: str, dst: Path) -> Path:
    import pygltflib as gl
    doc = gl.GLTF2().load(str(src))
    doc.asset.generator = generator
    doc.save_binary(str(dst))
    return dst


@pytest.mark.parametrize("kind", ["point", "sun"])
def test_exporters_before_3_4_wrote_blenders_numbers_and_auto_reads_them_so(tmp_path, kind):
    """Before its lighting modes (glTF-Blender-IO pull request 1760, v3.4), the exporter wrote a
    light's Blender strength unchanged: what RAW writes ("Blender lighting strengths with no
    conversion"). A RAW export labelled as v1.6.16 (Blender 2.93's exporter) is read so under
    auto, as bright as Cycles: read as SPEC it was 683 / (4 pi) = 54x (point) or 683x (sun) dark."""
    old = _as_if_written_by(LIGHTS / f"{kind}_raw.glb", "Khronos glTF Blender I/O v1.6.16", tmp_path / "old.glb")
    assert gltf_lights.light_convention(gltf_file.read_gltf(old)[0], "auto") == "blender-raw"
    assert _ratio_of(old, kind, "auto", tmp_path) == pytest.approx(1.0, abs=0.02)
    assert _ratio_of(old, kind, "blender-spec", tmp_path) == pytest.approx(1 / 683 * (4 * np.pi if kind == "point" else 1),
                                                                           rel=0.03)


def test_version_boundaries_of_blenders_exporter():
    import pygltflib as gl

    def convention(generator):
        return gltf_lights.light_convention(gl.GLTF2(asset=gl.Asset(generator=generator)), "auto")
    assert convention("Khronos glTF Blender I/O v1.6.16") == "blender-raw"
    assert convention("Khronos glTF Blender I/O v3.3.27") == "blender-raw"
    assert convention("Khronos glTF Blender I/O v3.4.50") == "blender-spec"
    assert convention("Khronos glTF Blender I/O v4.2.70") == "blender-spec"
    assert convention("Khronos glTF Blender I/O") == "blender-spec"  # no version: the current default
    assert convention("glTF-Transform v3") == "gltf"


def test_low_poly_a_real_v3_3_export_reads_its_point_light_as_blender_watts():
    s = load.load(Path(__file__).resolve().parents[1] / "fixtures" / "assets" / "LowPoly" / "low-poly.gltf")
    # The file says intensity 1 (Blender's 1 W): radiant intensity 1 / (4 pi) in Cycles' units.
    np.testing.assert_allclose(s.lights.intensity[0], np.array([1, 0.6293171048164368, 0.06530442088842392]) / (4 * np.pi))
    note = [x["reason"] for x in s.skipped if x["what"] == "light units"][0]
    assert "blender-raw" in note and "v3.3.27" in note

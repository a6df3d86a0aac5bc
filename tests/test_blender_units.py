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


def _totals(path, kind, units, tmp_path):
    """(lightbake's, Cycles') total of the floor's E/pi, m^2: the lightmap over the floor's top
    side, each texel times the floor's area inside it (Texels.area, clipped to the triangles: it
    agrees with an 8 x 8-point quadrature of each texel's square in the floor's uvs to 1e-7 in
    these totals); Cycles' 64 x 64 bake of the 4 x 4 m floor, each texel times (4 / 64)^2 m^2
    (it bakes each texel's centre)."""
    cyc = read_exr(str(LIGHTS / f"{kind}_cycles.exr"))[..., 0].astype(np.float64)
    grid = json.loads((LIGHTS / f"{kind}_cycles.json").read_text())
    side = len(grid["x_of_column"]) * (grid["x_of_column"][1] - grid["x_of_column"][0])  # 4 m
    res = bake(path, tmp_path / "o.glb",
               Settings(quality="draft", resolution=128, emitter_samples=64, denoise=False, light_units=units))
    tx = res.texels
    floor = np.flatnonzero((res.scene.material[tx.triangle] == res.scene.materials.names.index("Floor")) & tx.valid
                         & (tx.triangle < (res.scene.front_triangles or len(res.scene.material))))  # the floor's top side
    area = tx.area[floor].astype(np.float64)
    assert area.sum() == pytest.approx(side * side, rel=1e-3)
    return float(area @ res.gathered.value[floor, 0]), float(cyc.mean() * side * side)


def _ratio_of(path, kind, units, tmp_path):
    ours, cycles = _totals(path, kind, units, tmp_path)
    return ours / cycles


def _solid_angle(x0, x1, y0, y1, h):
    """Solid angle of the rectangle [x0, x1] x [y0, y1] seen from height h over the origin."""
    def corner(a, b):  # the rectangle from the foot of the point to the corner (a, b)
        return np.sign(a) * np.sign(b) * np.arctan(abs(a * b) / (h * np.sqrt(a * a + b * b + h * h)))
    return corner(x1, y1) - corner(x0, y1) - corner(x1, y0) + corner(x0, y0)


# Closed forms of the floor's total E/pi (m^2), from fixtures/blender/light_units.py's scenes: a
# 100 W point light 1 m over (0.3, -0.2) (radiant intensity 100 / (4 pi) W/sr in Cycles' units):
# E/pi integrates to I x (the floor's solid angle) / pi; a 3 W/m^2 sun 30 degrees from the zenith
# over the 4 x 4 m floor: 16 x 3 cos 30 / pi. (The spot's blended cone and the disk have none as
# short; for them Cycles' total is the reference, which matches these two within 0.01%.)
CLOSED = {"point": 100 / (4 * np.pi) * _solid_angle(-2.3, 1.7, -1.8, 2.2, 1.0) / np.pi,
          "sun": 16 * 3 * np.cos(np.radians(30)) / np.pi}


@pytest.mark.parametrize("kind", ["point", "spot", "sun", "emitter"])
@pytest.mark.parametrize("mode", ["spec", "compat", "raw"])
def test_blender_exported_lights_are_as_bright_as_in_cycles(tmp_path, kind, mode):
    """The floor's total light, lightbake's against Cycles' (and the closed form's where there is
    one), within 1.5%: a total keeps what a median of texel ratios hid, a spot's cone edge and
    any light missing at the floor's far parts. Measured 0.9993 to 1.0001 (spec). The tolerance: both
    totals' Monte Carlo errors are under 0.1% (lightbake's 64 emitter samples over some 3,700
    texels, point lights and the sun without noise; Cycles' 256 samples over 4,096), their
    quadratures (Cycles' texel centres on a 6.25 cm grid, lightbake's clipped texel areas)
    a few 0.01%; a light-unit factor (683, 4 pi, pi) or a cone's angle convention (a
    blend or a half angle taken for another) is far outside it."""
    ours, cycles = _totals(LIGHTS / f"{kind}_{mode}.glb", kind, f"blender-{mode}", tmp_path)
    assert ours == pytest.approx(cycles, rel=0.015)
    if kind in CLOSED:
        assert cycles == pytest.approx(CLOSED[kind], rel=0.002)  # the reference itself, against the closed form
        assert ours == pytest.approx(CLOSED[kind], rel=0.015)


def test_auto_reads_blender_files_in_the_exporters_default_mode(tmp_path):
    assert gltf_lights.light_convention(gltf_file.read_gltf(LIGHTS / "point_spec.glb")[0], "auto") == "blender-spec"
    s = load.load(LIGHTS / "spot_spec.glb")
    assert s.lights.spot_model[0] == SPOT_BLENDER
    # 100 W exported as 683 * 100 / (4 pi) cd comes back as 100 / (4 pi).
    np.testing.assert_allclose(load.load(LIGHTS / "point_spec.glb").lights.intensity[0], 100 / (4 * np.pi), rtol=1e-6)
    assert _ratio("point", "spec", "auto", tmp_path) == pytest.approx(1.0, rel=0.015)
    # Read as stated, the SPEC file is 683 times too bright for what Cycles showed.
    assert _ratio("point", "spec", "gltf", tmp_path) == pytest.approx(683, rel=0.015)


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
    assert _ratio_of(old, kind, "auto", tmp_path) == pytest.approx(1.0, rel=0.015)
    assert _ratio_of(old, kind, "blender-spec", tmp_path) == pytest.approx(1 / 683 * (4 * np.pi if kind == "point" else 1),
                                                                           rel=0.015)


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

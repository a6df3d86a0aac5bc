"""--cache (issue 7, item 4): a bake that changes only light colours or intensities takes the
geometry stages and the direct light from the cache, casts no ray, and gives the same bytes as
a cold bake; any change to the geometry or its settings misses."""

from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.settings import Settings
from lightbake.run.bake import bake

BLENDER_CORNELL = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "cornell.glb"
# target_error 0: bakes with --cache keep the quality's fixed samples (adaptive sampling would cast
# rays in a relit bake); the plain bakes they are compared with do the same.
S = Settings(quality="medium", resolution=64, ff_rays=64, gather_rays=16, emitter_samples=4, seed=2, target_error=0)


def _relit(src, dst, colour, intensity_scale):
    doc = gl.GLTF2().load(str(src))
    for light in doc.extensions["KHR_lights_punctual"]["lights"]:
        light["color"] = list(colour)
        light["intensity"] = light.get("intensity", 1.0) * intensity_scale
    doc.save_binary(str(dst))
    return dst


def _skipped(r):
    return {s["name"] for s in r.report["stages"] if s["skipped"]}


def test_relighting_reuses_the_cache_and_matches_a_cold_bake(tmp_path):
    cache = tmp_path / "cache"
    first = bake(BLENDER_CORNELL, tmp_path / "a" / "first.glb", S.replace(cache=str(cache)))
    assert first.report["rays"]["total"] > 0
    relit_src = _relit(BLENDER_CORNELL, tmp_path / "relit.glb", (1.0, 0.5, 0.2), 3.0)
    warm = bake(relit_src, tmp_path / "b" / "relit.glb", S.replace(cache=str(cache)))
    cold = bake(relit_src, tmp_path / "c" / "relit.glb", S)
    assert {"unwrap", "texels", "patches", "form_factors"} <= _skipped(warm)
    assert warm.report["rays"]["direct"] == 0 and warm.report["rays"]["gather"] == 0
    np.testing.assert_array_equal(warm.gathered.value, cold.gathered.value)
    assert (tmp_path / "b" / "relit_lightmap0.exr").read_bytes() == (tmp_path / "c" / "relit_lightmap0.exr").read_bytes()
    # The new light shows: redder than the first bake.
    v0, v1 = first.gathered.value.sum(0), warm.gathered.value.sum(0)
    assert v1[0] / v1[2] > 1.2 * v0[0] / v0[2]


def test_an_emission_change_takes_the_geometry_from_the_cache_and_this_bakes_emission(tmp_path):
    # The geometry key leaves emission out, and the cached patches carried the first bake's: the
    # report's energy balance (emitted, absorbed) was the first bake's after the emission changed.
    cornell = Path(__file__).resolve().parents[1] / "fixtures" / "cornell_box.glb"
    cache = tmp_path / "cache"
    bake(cornell, tmp_path / "a" / "o.glb", S.replace(cache=str(cache)))
    doc = gl.GLTF2().load(str(cornell))
    light = next(m for m in doc.materials if any(m.emissiveFactor))
    light.extensions["KHR_materials_emissive_strength"]["emissiveStrength"] *= 2
    doc.save_binary(str(tmp_path / "brighter.glb"))
    warm = bake(tmp_path / "brighter.glb", tmp_path / "b" / "o.glb", S.replace(cache=str(cache)))
    cold = bake(tmp_path / "brighter.glb", tmp_path / "c" / "o.glb", S)
    assert {"texels", "patches", "form_factors"} <= _skipped(warm)
    assert warm.report["energy"] == cold.report["energy"]
    np.testing.assert_array_equal(warm.solution.radiosity, cold.solution.radiosity)
    assert (tmp_path / "b" / "o_lightmap0.exr").read_bytes() == (tmp_path / "c" / "o_lightmap0.exr").read_bytes()


def test_a_geometry_change_misses_the_cache(tmp_path):
    cache = tmp_path / "cache"
    bake(BLENDER_CORNELL, tmp_path / "a" / "o.glb", S.replace(cache=str(cache)))
    doc = gl.GLTF2().load(str(BLENDER_CORNELL))
    node = next(n for n in doc.nodes if n.mesh is not None)
    node.translation = [v + 0.01 for v in (node.translation or [0, 0, 0])]
    doc.save_binary(str(tmp_path / "moved.glb"))
    r = bake(tmp_path / "moved.glb", tmp_path / "b" / "o.glb", S.replace(cache=str(cache)))
    assert not {"texels", "patches"} & _skipped(r) and r.report["rays"]["direct"] > 0
    # And a settings change that shapes the patches misses too.
    r = bake(BLENDER_CORNELL, tmp_path / "c" / "o.glb", S.replace(cache=str(cache), patch_texels=2))
    assert "patches" not in _skipped(r)


def test_a_damaged_cache_entry_is_ignored(tmp_path):
    cache = tmp_path / "cache"
    bake(BLENDER_CORNELL, tmp_path / "a" / "o.glb", S.replace(cache=str(cache)))
    for p in cache.rglob("*.pickle"):
        p.write_bytes(b"garbage")
    r = bake(BLENDER_CORNELL, tmp_path / "b" / "o.glb", S.replace(cache=str(cache)))
    assert "texels" not in _skipped(r)
    assert (tmp_path / "a" / "o_lightmap0.exr").read_bytes() == (tmp_path / "b" / "o_lightmap0.exr").read_bytes()


def test_a_relightable_relit_bake_sums_the_stored_lights_and_matches_a_cold_bake(tmp_path):
    # --relightable: each punctual light solved and denoised apart; the relit bake solves and
    # denoises nothing, and its bytes are those of a cold relightable bake of the relit scene.
    s = S.replace(relightable=True, denoise=True)
    cache = tmp_path / "cache"
    first = bake(BLENDER_CORNELL, tmp_path / "a" / "first.glb", s.replace(cache=str(cache)))
    assert first.report["relightable"] == {"bases": 3, "punctual_lights": 1, "emissive_materials": 1,
                                           "from_cache": False, "denoised_apart": True}
    relit_src = _relit(BLENDER_CORNELL, tmp_path / "relit.glb", (0.3, 0.5, 1.0), 2.0)
    warm = bake(relit_src, tmp_path / "b" / "relit.glb", s.replace(cache=str(cache)))
    cold = bake(relit_src, tmp_path / "c" / "relit.glb", s)
    assert warm.report["relightable"]["from_cache"] and "solve" in _skipped(warm)
    assert warm.report["rays"]["total"] == 0 and warm.report["solver"]["iterations"] == 0
    np.testing.assert_array_equal(warm.gathered.value, cold.gathered.value)
    for name in ("relit_lightmap0.exr", "relit.glb"):
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    # The sum of the lights' solutions is the solution of the sum, within the solver's tolerance:
    # each of the three solves (two bases, the plain bake's) is within tolerance x max |B| of the
    # exact radiosity, and both bases are at most max |B| (non-negative parts of it), so the two
    # results differ by at most 3 tolerances of max |B|, and max |B| <= max |lightmap| (B is albedo <= 1
    # times the irradiance the lightmap holds); 4 leaves rounding room.
    # Each light denoised apart lands within the denoiser's own error of the whole denoised at once.
    plain = bake(relit_src, tmp_path / "d" / "relit.glb", S.replace(denoise=True))
    v, p = cold.gathered.value, plain.gathered.value
    assert np.abs(v - p).max() <= 4 * S.solver_tolerance * np.abs(p).max()
    a, b, cov = cold.lightmaps.images[0], plain.lightmaps.images[0], plain.lightmaps.coverage[0]
    noise = np.sqrt((plain.gathered.std_error[plain.texels.valid] ** 2).mean())
    assert np.sqrt(((a[cov] - b[cov]) ** 2).mean()) < noise
    assert cold.report["solver"]["error_bound"] < S.solver_tolerance


def _emission(src, dst, strengths):
    """src with the emissive strength and colour of materials set: {name: (colour, strength)}."""
    doc = gl.GLTF2().load(str(src))
    for m in doc.materials:
        if m.name in strengths:
            m.emissiveFactor = list(strengths[m.name][0])
            m.extensions = {**(m.extensions or {}),
                            "KHR_materials_emissive_strength": {"emissiveStrength": strengths[m.name][1]}}
    doc.save_binary(str(dst))
    return dst


def test_relightable_emission_changes_sum_the_stored_materials_and_match_a_cold_bake(tmp_path):
    # An emissive material (Blender's area lights reach glTF as emissive meshes) is a basis too:
    # a bake that changes its colour and strength, and the point light's, casts and solves nothing.
    s = S.replace(relightable=True, denoise=True)
    cache = tmp_path / "cache"
    bake(BLENDER_CORNELL, tmp_path / "a" / "first.glb", s.replace(cache=str(cache)))
    relit_src = _emission(_relit(BLENDER_CORNELL, tmp_path / "light.glb", (0.3, 0.5, 1.0), 2.0),
                          tmp_path / "relit.glb", {"Lamp": ((1.0, 0.4, 0.1), 40.0)})
    warm = bake(relit_src, tmp_path / "b" / "relit.glb", s.replace(cache=str(cache)))
    cold = bake(relit_src, tmp_path / "c" / "relit.glb", s)
    assert warm.report["relightable"]["from_cache"] and "solve" in _skipped(warm)
    assert warm.report["rays"]["total"] == 0
    np.testing.assert_array_equal(warm.gathered.value, cold.gathered.value)
    np.testing.assert_array_equal(warm.gathered.std_error, cold.gathered.std_error)
    for name in ("relit_lightmap0.exr", "relit.glb"):
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    assert warm.report["energy"] == cold.report["energy"]
    # One emissive material: chosen by area alone or by power is the same choice, so the bases'
    # sum is the plain bake's within the solvers' tolerance (the bound of the test above).
    plain = bake(relit_src, tmp_path / "d" / "relit.glb", S)
    v, p = cold.gathered.value, plain.gathered.value
    assert np.abs(v - p).max() <= 4 * S.solver_tolerance * np.abs(p).max()


def test_relightable_textured_emitter_changes_sum_the_stored_texture_and_match_a_cold_bake(tmp_path):
    # A textured emitter's basis is its texture alone; its emissiveFactor x strength scales it.
    from lightbake.fixtures import make_materials as mm
    s = S.replace(relightable=True)
    cache = tmp_path / "cache"
    first = bake(mm.emissive_panel(tmp_path / "panel.glb"), tmp_path / "a" / "o.glb", s.replace(cache=str(cache)))
    assert first.report["relightable"]["emissive_materials"] == 1
    relit_src = _emission(tmp_path / "panel.glb", tmp_path / "relit.glb", {"panel": ((1.0, 0.5, 0.2), 9.0)})
    warm = bake(relit_src, tmp_path / "b" / "o.glb", s.replace(cache=str(cache)))
    bake(relit_src, tmp_path / "c" / "o.glb", s)
    assert warm.report["rays"]["total"] == 0 and warm.report["relightable"]["from_cache"]
    assert (tmp_path / "b" / "o_lightmap0.exr").read_bytes() == (tmp_path / "c" / "o_lightmap0.exr").read_bytes()
    # The light scales channel by channel: red by 9 / 4, blue by 9 x 0.2 / 4 (the panel was white x 4).
    # Only the panel emits, so each texel is its basis times the weight, rounded once; summing a
    # few thousand positive texels adds at most their count x 1.1e-16 of relative rounding.
    ratio = warm.gathered.direct.sum(0)[[0, 2]] / first.gathered.direct.sum(0)[[0, 2]]
    np.testing.assert_allclose(ratio, [9 / 4, 9 * 0.2 / 4], rtol=1e-12)


def _lamps(path, strengths):
    """A floor under len(strengths) small emissive squares, square k of side 0.05 (k + 1)."""
    from lightbake.fixtures import analytic
    from lightbake.io import gltfdoc

    def build(doc, blob):
        floor = gltfdoc.add_material(doc, "floor", (0.6, 0.6, 0.6, 1))
        analytic.add_quad(doc, blob, "floor", [[-2, 0, 2], [2, 0, 2], [2, 0, -2], [-2, 0, -2]], floor)
        for k, le in enumerate(strengths):
            m = gltfdoc.add_material(doc, f"lamp{k}", (0, 0, 0, 1), emissive=(1, 1, 1), emissive_strength=le)
            x, h = -1.9 + 0.19 * k, 0.025 * (k + 1)
            analytic.add_quad(doc, blob, f"lamp{k}", [[x - h, 1, -h], [x - h, 1, h], [x + h, 1, h], [x + h, 1, -h]], m)
    return analytic.write(build, path)


def test_relightable_keeps_the_largest_emitters_apart_and_says_so(tmp_path):
    from lightbake.stages import direct
    n = direct.MAX_EMISSIVE_BASES + 4
    s = Settings(quality="draft", resolution=32, relightable=True, seed=1)
    cache = tmp_path / "cache"
    first = bake(_lamps(tmp_path / "a.glb", [2.0] * n), tmp_path / "a" / "o.glb", s.replace(cache=str(cache)))
    assert first.report["relightable"]["emissive_materials"] == direct.MAX_EMISSIVE_BASES
    assert any(f"{n} emissive materials; the {direct.MAX_EMISSIVE_BASES} largest" in w for w in first.report["warnings"])
    # The biggest lamp's strength changed: kept apart, a relit bake from the cache.
    brighter = bake(_lamps(tmp_path / "b.glb", [2.0] * (n - 1) + [7.0]), tmp_path / "b" / "o.glb",
                    s.replace(cache=str(cache)))
    assert brighter.report["rays"]["total"] == 0
    # The smallest lamp's changed: not kept apart, so the cache misses and the bake casts anew.
    other = bake(_lamps(tmp_path / "c.glb", [7.0] + [2.0] * (n - 1)), tmp_path / "c" / "o.glb",
                 s.replace(cache=str(cache)))
    assert other.report["rays"]["total"] > 0 and not other.report["relightable"]["from_cache"]


def test_relightable_emitters_sampled_apart_agree_with_a_plain_bake_within_noise(tmp_path):
    # Two emissive materials 30 times apart, no punctual light: a plain bake chooses emitters by
    # power, a relightable one samples each material by area with samples of its own. Both are
    # unbiased: over the texels (independent estimates), the mean difference of their direct light
    # must lie within 4 standard errors of that mean, from the bakes' own variances (1% of the
    # mean here; a 5% error in the emitters' radiance or a 3-fold one in the gather rays' MIS pdf
    # is 4.6 and 5.7 standard errors).
    src = _emission(_no_punctual(tmp_path / "no_punctual.glb"), tmp_path / "two.glb",
                    {"Red": ((1.0, 0.2, 0.2), 0.5)})
    s = S.replace(resolution=128)
    plain = bake(src, tmp_path / "p" / "o.glb", s)
    apart = bake(src, tmp_path / "r" / "o.glb", s.replace(relightable=True, seed=7))
    assert apart.report["relightable"]["emissive_materials"] == 2
    ok = plain.texels.valid
    diff = (apart.gathered.direct - plain.gathered.direct)[ok]
    se = np.sqrt(((apart.gathered.std_error ** 2 + plain.gathered.std_error ** 2)[ok]).sum(0)) / ok.sum()
    assert (np.abs(diff.mean(0)) < 4 * se).all(), (diff.mean(0), se)
    assert (diff.mean(0) != 0).all()  # two different estimates, not one computed twice


def _no_punctual(dst):
    doc = gl.GLTF2().load(str(BLENDER_CORNELL))
    doc.extensions.pop("KHR_lights_punctual", None)
    for node in doc.nodes:
        (node.extensions or {}).pop("KHR_lights_punctual", None)
    doc.save_binary(str(dst))
    return dst


def test_relightable_without_lights_to_keep_apart_says_so(tmp_path):
    sky_only = _emission(_no_punctual(tmp_path / "no_punctual.glb"), tmp_path / "sky_only.glb",
                         {"Lamp": ((0, 0, 0), 1.0)})
    r = bake(sky_only, tmp_path / "o.glb", S.replace(relightable=True, sky=(0.5, 0.5, 0.5)))
    assert r.report["relightable"] is None
    assert any("nothing to keep apart" in w for w in r.report["warnings"])


def test_the_cli_takes_relightable(tmp_path):
    import json

    from lightbake.cli.main import main
    out = tmp_path / "o" / "c.glb"
    assert main(["bake", str(BLENDER_CORNELL), "-o", str(out), "--quality", "draft", "--resolution", "32",
                 "--relightable"]) == 0
    rep = json.loads(out.with_name("c.report.json").read_text())
    assert rep["relightable"]["bases"] == 3 and rep["settings"]["relightable"] is True


def test_a_cached_bake_keeps_the_quality_s_samples_and_says_so(tmp_path):
    """With --cache, adaptive sampling stays off (a relit bake must cast no ray), and the report
    says why; a plain bake of the same scene refines."""
    s = S.replace(target_error=0.05)
    cached = bake(BLENDER_CORNELL, tmp_path / "a" / "o.glb", s.replace(cache=str(tmp_path / "cache")))
    assert "--cache" in cached.report["adaptive"]["skipped"] and "rounds" not in cached.report["adaptive"]
    plain = bake(BLENDER_CORNELL, tmp_path / "b" / "o.glb", s)
    assert plain.report["adaptive"]["rounds"] and plain.report["rays"]["total"] > cached.report["rays"]["total"]

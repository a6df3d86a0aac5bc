"""Per-light bake modes through the bake (issue 29, part 1): `baked` (today), `indirect` and
`shadowmask` (only the light's bounce in the lightmap; shadowmask adds a texture: test_shadowmask), `realtime`
(left out); `--light-mode` for lights that say nothing; the report's `lights`; the output's
`extras.lightbake.mode`."""

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.cli.main import main
from lightbake.core.colour import LUMINANCE
from lightbake.core.settings import Settings
from lightbake.io.gltf_settings import read_lighting_settings
from lightbake.rays.tracer import Tracer
from lightbake.run.bake import bake
from lightbake.stages import direct, surface

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
MODES = FIXTURES / "blender" / "modes.glb"  # Ceiling lamp shadowmask, Desk lamp indirect, Window sun baked (modes.json)
CORNELL = FIXTURES / "blender" / "cornell.glb"  # a point light 'Bulb' and an emissive material 'Lamp'
# Small and quick; denoising off: the test compares the texels' gathered values, before the images.
S = Settings(quality="medium", resolution=32, ff_rays=64, gather_rays=16, emitter_samples=4, denoise=False, threads=2)


def _strip_modes(src, dst):
    """src with every light's and node's mode key removed: each light then takes --light-mode."""
    doc = gl.GLTF2().load(str(src))
    extras_of = [d.get("extras") for d in doc.extensions["KHR_lights_punctual"]["lights"]] + [n.extras for n in doc.nodes]
    for extras in extras_of:
        if isinstance(extras, dict):
            extras.pop("lightbake_mode", None)
            if isinstance(extras.get("lightbake"), dict):
                extras["lightbake"].pop("mode", None)
    doc.save_binary(str(dst))
    return dst


def _own_direct(result, names):
    """(t, 3) the direct light of the lights `names` at the result's texels, as the engine would
    draw it with shadows: stages.direct.punctual with only those lights, through a tracer of its own."""
    scene = result.scene
    keep = np.array([n in names for n in scene.lights.names])
    assert keep.sum() == len(names)
    only = dataclasses.replace(scene, lights=scene.lights.subset(keep))
    tracer = Tracer(scene, 2, 1 << 16, surface.Surface(scene), 0)
    try:
        value, _ = direct.punctual(only, result.texels, tracer)
    finally:
        tracer.close()
    return value


def _files(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in Path(folder).iterdir()
            if p.is_file() and not p.name.endswith(".report.json")}


def test_indirect_plus_its_own_direct_light_is_the_baked_bake_at_every_texel(tmp_path):
    all_baked = _strip_modes(MODES, tmp_path / "all_baked.glb")
    # Without adaptive sampling, then with it (at 48 texels a side the rounds may refine texels
    # differently in the two bakes: target_met is relative, so a texel's own direct light moves it).
    for target, resolution in ((0.0, 32), (0.02, 48)):
        s = S.replace(target_error=target, resolution=resolution, max_rays=2_000_000)
        modes = bake(MODES, tmp_path / f"modes{target}" / "o.glb", s)
        baked = bake(all_baked, tmp_path / f"baked{target}" / "o.glb", s)
        lights = {x["name"]: (x["mode"], x["mode_from"]) for x in modes.report["lights"]}
        assert lights == {"Ceiling lamp": ("shadowmask", "light"), "Desk lamp": ("indirect", "node"),
                          "Window sun": ("baked", "light")}
        assert {x["mode"] for x in baked.report["lights"]} == {"baked"}
        assert np.array_equal(modes.texels.sample_position, baked.texels.sample_position, equal_nan=True)  # same geometry
        own = _own_direct(modes, {"Ceiling lamp", "Desk lamp"})  # a shadowmask light with a channel: indirect
        valid = modes.texels.valid
        a = (modes.gathered.value + own)[valid]
        b = baked.gathered.value[valid]
        assert (own[valid] @ LUMINANCE).mean() > 0.2 * (b @ LUMINANCE).mean()  # the lamps' direct light matters
        if target == 0:
            # No adaptive sampling: both bakes cast the same rays, solve the same system (the lamps'
            # direct light is in both sources) and gather the same radiosity; only the texels' sum of
            # punctual lights differs in what it leaves out. Rounding of float64 sums over a few terms:
            # far below 1e-9 of the brightest texel.
            assert np.abs(a - b).max() <= 1e-9 * b.max()
        else:
            # Adaptive sampling picks its texels by their relative error, so the two bakes refine
            # different texels: each texel's estimate has its own Monte Carlo standard error (the
            # gather's, luminance; the radiosity's propagated error is the same draw in both bakes,
            # one solve of one system, and cancels). The difference of two estimates of one value has
            # variance se_a^2 + se_b^2 - 2 cov, cov >= 0 (they share their first samples): within
            # 4 sqrt(se_a^2 + se_b^2) but for a normal tail of 6e-5 a texel.
            se = np.hypot(modes.gathered.std_error[valid] @ LUMINANCE, baked.gathered.std_error[valid] @ LUMINANCE)
            diff = np.abs((a - b) @ LUMINANCE)
            assert (diff <= 4 * se + 1e-9 * (b @ LUMINANCE).max()).all(), (diff / np.maximum(se, 1e-300)).max()
            # the rounds did run in both bakes (a test of the adaptive path, not of a skipped one);
            # they mostly refine the same texels: not_paying ranks texels by their absolute gather
            # error, which a punctual light's exact direct term does not change (stages.adaptive)
            assert modes.report["adaptive"]["rays"] > 0 and baked.report["adaptive"]["rays"] > 0


def test_a_realtime_light_is_left_out_and_emission_is_still_baked(tmp_path):
    no_bulb = gl.GLTF2().load(str(CORNELL))
    no_bulb.extensions.pop("KHR_lights_punctual")
    for node in no_bulb.nodes:
        (node.extensions or {}).pop("KHR_lights_punctual", None)
    no_bulb.save_binary(str(tmp_path / "no_bulb.glb"))
    s = S.replace(target_error=0.0)
    realtime = bake(CORNELL, tmp_path / "realtime" / "o.glb", s.replace(light_mode="realtime"))
    reference = bake(tmp_path / "no_bulb.glb", tmp_path / "reference" / "o.glb", s)
    whole = bake(CORNELL, tmp_path / "whole" / "o.glb", s)
    assert realtime.report["lights"] == [{"name": "Bulb", "mode": "realtime", "mode_from": "default", "channel": None,
                                          "fallback": None}]
    valid = realtime.texels.valid
    lum = realtime.gathered.value[valid] @ LUMINANCE
    ref = reference.gathered.value[valid] @ LUMINANCE
    # Left out entirely: the same rays as the scene without the light (the light cast none and
    # bounced nothing), so the same values to rounding.
    assert np.abs(lum - ref).max() <= 1e-9 * ref.max()
    assert lum.mean() > 0 and lum.mean() < 0.8 * (whole.gathered.value[valid] @ LUMINANCE).mean()
    assert realtime.report["rays"]["direct"] < whole.report["rays"]["direct"]  # no shadow ray toward the bulb
    out = gl.GLTF2().load(str(tmp_path / "realtime" / "o.glb"))
    # a Blender file (blender-spec): the bake read the light at 1/683 of the file's candela
    assert out.extensions["KHR_lights_punctual"]["lights"][0]["extras"] == {"lightbake": {"mode": "realtime",
                                                                                         "intensity_scale": 1 / 683}}

    # Its emission gone too, a realtime-only scene bakes black (and says it has no light).
    dark = gl.GLTF2().load(str(CORNELL))
    for m in dark.materials:
        m.emissiveFactor = [0.0, 0.0, 0.0]
    dark.save_binary(str(tmp_path / "dark.glb"))
    black = bake(tmp_path / "dark.glb", tmp_path / "black" / "o.glb", s.replace(light_mode="realtime"))
    assert black.gathered.value.max() == 0
    assert any("no light" in w for w in black.report["warnings"])


def test_an_unknown_light_mode_is_exit_2_with_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bake", str(CORNELL), "-o", str(out / "o.glb"), "--light-mode", "dynamic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "light mode" in err[0] and "dynamic" in err[0] and "realtime" in err[0], err
    toml = tmp_path / "s.toml"
    toml.write_text('light-mode = "sometimes"\n')
    assert main(["bake", str(CORNELL), "-o", str(out / "o.glb"), "--settings", str(toml)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'sometimes'" in err[0], err
    assert not out.exists() or list(out.iterdir()) == []


def test_a_lights_own_mode_beats_light_mode_and_the_default_is_byte_identical(tmp_path):
    argv = ["--quality", "draft", "--resolution", "24", "--threads", "1"]
    # A file's light that says "baked" is baked whatever --light-mode says: the same bytes as the
    # default bake, which are the same as with --light-mode baked.
    said = gl.GLTF2().load(str(CORNELL))
    said.extensions["KHR_lights_punctual"]["lights"][0]["extras"] = {"lightbake_mode": "baked"}
    said.save_binary(str(tmp_path / "said.glb"))
    for name, src, extra in (("default", CORNELL, []), ("baked", CORNELL, ["--light-mode", "baked"]),
                             ("said", tmp_path / "said.glb", ["--light-mode", "realtime"])):
        assert main(["bake", str(src), "-o", str(tmp_path / name / "o.glb"), *argv, *extra]) == 0
    default, baked, said_files = (_files(tmp_path / n) for n in ("default", "baked", "said"))
    assert default == baked
    lm = [k for k in default if k.endswith(".exr")]
    assert lm and all(said_files[k] == default[k] for k in lm)  # the lightmaps (the GLB keeps the file's own extras)
    import json
    rep = json.loads((tmp_path / "said" / "o.report.json").read_text())
    assert rep["lights"] == [{"name": "Bulb", "mode": "baked", "mode_from": "light", "channel": None, "fallback": None}]
    assert rep["settings"]["light_mode"] == "realtime"
    # --light-mode realtime on the same file without its own key leaves the bulb out.
    assert main(["bake", str(CORNELL), "-o", str(tmp_path / "rt" / "o.glb"), *argv, "--light-mode", "realtime"]) == 0
    assert _files(tmp_path / "rt")[lm[0]] != default[lm[0]]


def test_the_output_says_each_lights_mode_and_reads_back(tmp_path, capsys):
    out = tmp_path / "o.glb"
    r = bake(MODES, out, S.replace(quality="draft", target_error=0.0))
    doc = gl.GLTF2().load(str(out))
    defs = {d["name"]: d for d in doc.extensions["KHR_lights_punctual"]["lights"]}
    assert defs["Ceiling lamp"]["extras"] == {"lightbake": {"mode": "shadowmask", "layer": "night", "intensity_scale": 1 / 683,
                                                            "shadowmask_channel": 0}}  # merged
    # its mode was on its node; Blender's units (1/683) and Cycles' spot cone, which an engine must draw
    assert defs["Desk lamp"]["extras"] == {"lightbake": {"mode": "indirect", "intensity_scale": 1 / 683, "spot_model": "blender"}}
    assert defs["Window sun"]["extras"] == {"lightbake_mode": "baked", "lightbake_layer": "day"}  # baked: untouched
    again, _ = read_lighting_settings(doc, out)
    assert again.lights.mode_names() == [x["mode"] for x in r.report["lights"]]
    shadowmask = next(x for x in r.report["lights"] if x["mode"] == "shadowmask")
    assert shadowmask["channel"] == 0 and shadowmask["fallback"] is None  # the only shadowmask light: channel R
    assert main(["info", str(MODES), "--resolution", "24", "--quality", "draft"]) == 0
    text = capsys.readouterr().out
    assert "Ceiling lamp: shadowmask (light), channel 0" in text
    assert "Desk lamp: indirect (node)" in text and "Window sun: baked (light)" in text


def test_relightable_bases_take_the_modes_and_the_modes_are_in_the_cache_key(tmp_path):
    """--relightable denoises each light's lightmap apart: an indirect light's basis image is its
    bounce alone (relight.lightmap_bases). The modes are in the lighting (and so the relight) cache
    key: the all-baked file after the modes one takes the geometry from the cache but bakes its
    own bases, the same bytes as a bake without the cache."""
    all_baked = _strip_modes(MODES, tmp_path / "all_baked.glb")
    s = S.replace(relightable=True, denoise=True, target_error=0.0)
    cache = str(tmp_path / "cache")
    relit = bake(MODES, tmp_path / "relit" / "o.glb", s.replace(cache=cache))
    plain = bake(MODES, tmp_path / "plain" / "o.glb", s.replace(relightable=False))
    warm = bake(all_baked, tmp_path / "warm" / "o.glb", s.replace(cache=cache))
    cold = bake(all_baked, tmp_path / "cold" / "o.glb", s)
    assert relit.report["relightable"]["denoised_apart"] and relit.report["relightable"]["punctual_lights"] == 3
    exr = [k for k in _files(tmp_path / "cold") if k.endswith(".exr")]
    assert exr and all(_files(tmp_path / "warm")[k] == _files(tmp_path / "cold")[k] for k in exr)
    assert any(s["name"] == "unwrap" and s["skipped"] for s in warm.report["stages"])  # the geometry was a hit

    def mean(r):
        return np.mean([img[c] @ LUMINANCE for img, c in zip(r.lightmaps.images, r.lightmaps.coverage)])
    # Denoised per basis or whole, the same light within the denoiser's own change (it moves a
    # texel by at most about its noise band, lightmap.noise_band; its mean, by far less: 2%);
    # the lamps' direct light is two thirds of the all-baked lightmap: far outside that.
    assert abs(mean(relit) - mean(plain)) < 0.02 * mean(plain)  # measured 0.1%
    assert mean(cold) > 1.5 * mean(relit)

"""The memory estimate against the measured peak, and --max-memory (issue 6, item 3)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from lightbake.cli.main import main

# Loaded by path: putting benchmarks/ on sys.path would let benchmarks/viewer.py shadow the viewer.
_spec = importlib.util.spec_from_file_location("bench_memory", Path(__file__).resolve().parents[1] / "benchmarks" / "memory.py")
memory = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(memory)


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [("medium", 256, 64, 16), ("medium", 512, 16, 256)])
def test_estimate_is_within_a_factor_of_the_measured_peak(cfg):
    """run.resources' estimate against the peak benchmarks/memory.py measures, both ways. The model
    is fitted to within 0.96-1.12 of these peaks; the factor 1.6 is the spread of the measurement
    itself, not padding of the fit: the same bake's peak was 77-96 MB over one day here (the
    allocator reuses what it kept, numba's cache cold or warm; 60 MB once in a full suite run),
    a ratio of 1.25 on either side of the middle, and another machine's allocator adds its own.
    (An earlier measurement from ru_maxrss, a lifetime maximum, read 0 when the imports had peaked
    higher than the bake: the watermark is now reset before the bake.) The two cases are the
    model's two regimes: few gather rays (adaptive sampling's pass is the largest) and many (the
    kept hits and the final gather's lookups are)."""
    m = memory.measure(cfg)
    assert m["peak"] > 0 and 1 / 1.6 < m["estimate"] / m["peak"] < 1.6, m


def test_max_memory_refuses_a_bake_that_would_not_fit(tmp_path, capsys):
    out = tmp_path / "o.glb"
    assert main(["bake", "-o", str(out), "--max-memory", "0.05"]) == 2
    err = capsys.readouterr().err
    assert "memory:" in err and "--max-memory 0.05 GiB" in err and "lower" in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_relightable_bases_are_counted_for_punctual_lights_and_emissive_materials():
    from lightbake.core.settings import Settings
    from lightbake.io import load
    from lightbake.run import resources
    from lightbake.stages import unwrap
    root = Path(__file__).resolve().parents[1] / "fixtures"
    s = Settings(quality="medium", resolution=128)
    lit = load.load(root / "blender" / "cornell.glb")  # a point light and an emissive lamp: three bases
    atlas = unwrap.unwrap(lit, s)
    plain = resources.estimate(lit, atlas, s)
    relit = resources.estimate(lit, atlas, s.replace(relightable=True))
    undenoised = resources.estimate(lit, atlas, s.replace(relightable=True, denoise=False))
    assert plain["terms"]["relight_bases"] == 0
    assert relit["bytes"] - plain["bytes"] == pytest.approx(relit["terms"]["relight_bases"])
    assert relit["terms"]["relight_bases"] > undenoised["terms"]["relight_bases"] > 0
    emitters = load.load(root / "cornell_box.glb")  # an emissive ceiling only: two bases
    ea = unwrap.unwrap(emitters, s)
    two = resources.estimate(emitters, ea, s.replace(relightable=True))["terms"]["relight_bases"]
    assert two > 0
    import dataclasses
    dark = dataclasses.replace(emitters, materials=dataclasses.replace(
        emitters.materials, emission=np.zeros_like(emitters.materials.emission)))  # nothing to keep apart
    assert resources.estimate(dark, ea, s.replace(relightable=True))["terms"]["relight_bases"] == 0


def test_textures_are_counted_and_a_scene_of_big_textures_is_refused_by_name(tmp_path, capsys):
    """The estimate counts the decoded textures (8-bit RGBA, each image once): four 2048^2
    textures are 64 MiB, most of this bake's 73 MiB, which --max-memory 0.05 refuses, naming them."""
    from lightbake.core.settings import Settings
    from lightbake.fixtures import make_materials
    from lightbake.io import load
    from lightbake.run import resources
    from lightbake.stages import unwrap
    p = make_materials.textured_quads(tmp_path / "t.glb", 4, 2048)
    scene = load.load(p)
    s = Settings(quality="draft", resolution=32)
    assert resources.estimate(scene, unwrap.unwrap(scene, s), s)["terms"]["textures"] == 4 * 2048 * 2048 * 4
    assert main(["bake", str(p), "-o", str(tmp_path / "out" / "o.glb"), "--quality", "draft", "--resolution", "32",
                 "--max-memory", "0.05"]) == 2
    err = capsys.readouterr().err
    assert "most goes to textures" in err and "8-bit RGBA" in err
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_the_kept_shadow_rays_are_counted_per_shadowmask_light():
    """The direct light keeps its shadow rays for the shadowmask stage (stages.direct.KeptShadowRays:
    a flag and a (3,) float64 transmittance a sample, 4 samples a texel) per shadowmask light: none
    in the Cornell box, one light in modes.glb (its sun realtime, its desk lamp indirect), and both
    of hierarchy_yup's lights with --light-mode shadowmask."""
    from lightbake.core.settings import Settings
    from lightbake.io import load
    from lightbake.run import resources
    from lightbake.stages import unwrap
    root = Path(__file__).resolve().parents[1] / "fixtures" / "blender"
    s = Settings(quality="draft", resolution=64)
    for name, mode, lights in (("cornell.glb", "baked", 0), ("modes.glb", "baked", 1), ("hierarchy_yup.glb", "shadowmask", 2)):
        scene = load.load(root / name, light_mode=mode)
        atlas = unwrap.unwrap(scene, s)
        got = resources.estimate(scene, atlas, s)["terms"]["kept_shadow_rays"]
        assert got == 25.0 * 4 * resources.texel_count(atlas) * lights, name

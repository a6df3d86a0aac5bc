"""The orchestrator: runs the stages in order, times each, skips what the scene does not need.

    result = bake("scene.glb", "lit.glb", Settings(quality="medium"), report_path="report.json")

Every stage is a function from plain data to plain data (the README's stage table); this module
only calls them, passes their outputs on and records what happened. The bake is the table
STEPS: each step names its stage (the clock times it under that name; None: untimed glue
between stages), says why it has nothing to do (a skip, recorded in the report with its
reason), and runs, keeping its outputs on the bake's working state (run.state.BakeState: one
frozen record per stage). Randomness comes from one SeedSequence(seed) (core.seeds), so the same
input and seed give the same bytes whatever the thread count.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

from lightbake.core import progress
from lightbake.core.data import FormFactors, Solution
from lightbake.core.errors import BakeError, OutputError
from lightbake.core.seeds import Seeds
from lightbake.core.settings import Settings
from lightbake.io import environment_map, ktx2, load
from lightbake.io import export as export_stage
from lightbake.io.images import write_exr
from lightbake.rays.tracer import Tracer
from lightbake.run import cache as cache_mod
from lightbake.run import errors, maps, modes, outputs, relightable, report, resources
from lightbake.run.result import BakeResult
from lightbake.run.state import (
    BakeState,
    CacheLookups,
    DirectOutput,
    GatherOutput,
    Inputs,
    LightingPlan,
    Loaded,
    Sampled,
    SolveOutput,
    Unwrapped,
)
from lightbake.stages import (
    adaptive,
    direct,
    directional,
    enclosed,
    formfactors,
    gather,
    lightmap,
    patches,
    seams,
    sides,
    solve,
    surface,
    texels,
    unwrap,
)
from lightbake.stages import relight as relight_stage

log = logging.getLogger(__name__)


def default_output(input_path: str | os.PathLike) -> Path:
    return Path("lightbake-out") / f"{Path(input_path).stem}.glb"


@dataclass(frozen=True)
class Step:
    """stage: the clock's name for it (None: untimed glue, not in the report); run(b) does the
    work and may return a reason it turned out to have nothing to do; skip(b), if given, returns
    why it is not run (None: it runs)."""

    stage: str | None
    run: Callable
    skip: Callable | None = None


def bake(input_path: str | os.PathLike, output: str | os.PathLike | None = None, settings: Settings | None = None,
         report_path: str | os.PathLike | None = None, clock: report.StageClock | None = None,
         cluster=None) -> "BakeResult":
    """Bake input_path into output (.glb/.gltf) and its EXR lightmaps; write and return the report.
    cluster: a dask.distributed Client; the form-factor and gather ray blocks then run on its
    workers (Tracer.map_blocks), with the same result as in this process."""
    settings = settings or Settings()
    output = Path(output) if output is not None else default_output(input_path)
    report_path = Path(report_path) if report_path is not None else outputs.report_path_for(output)
    outputs.refuse_overwriting([(input_path, output, report_path)])  # before anything is made or written
    ktx2.require(settings.lightmap_format)  # a missing KTX2 encoder, before anything is baked
    for p in (output, report_path):
        if not p.parent.exists():
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise OutputError("export", f"{p}: cannot create folder {p.parent} ({e.strerror})") from None
    b = BakeState(Inputs(input_path=input_path, output=output, settings=settings, clock=clock or report.StageClock(),
                         cluster=cluster, seeds=Seeds.of(settings.seed)))
    try:
        with progress.listen(b.inputs.clock.progress):
            for step in STEPS:
                _run(b, step)
        rep = report.assemble(b, report_path).as_dict()
        report.write(rep, report_path)
    except BaseException:
        # Interrupted (SIGINT, SIGTERM) or failed after the export: an output without its report is
        # a partial output too, so nothing of this bake stays.
        outputs.remove_written(b.outputs.written)
        raise
    finally:
        if b.tracer is not None:
            b.tracer.close()
    g, m = b.gathered, b.maps
    return BakeResult(report=rep, report_path=report_path, scene=b.scene, atlas=b.atlas, texels=b.texels,
                      patches=b.patches, form_factors=b.form_factors, solution=b.solved.solution,
                      gathered=g.texel_light, lightmaps=b.outputs.lightmaps, ao=m.ao, probes=m.probes,
                      directional=m.directional, half_width_total=g.half_width_total,
                      propagated_error=g.propagated.per_texel, shadowmask=m.shadowmask, layers=b.outputs.layers)


def _run(b: BakeState, step: Step) -> None:
    clock = b.inputs.clock
    reason = step.skip(b) if step.skip is not None else None
    if reason:
        if step.stage is not None:  # an untimed step skipped is not a stage of the report
            clock.skip(step.stage, reason)
        return
    if step.stage is None:
        step.run(b)
        return
    if b.tracer is not None:
        b.tracer.stage = step.stage
    with clock.stage(step.stage):
        after = step.run(b)
    if after:
        clock.skip(step.stage, after)


def _warn(b: BakeState, message: str, level=logging.WARNING) -> None:
    b.warnings.append(message)
    log.log(level, "bake: %s: %s", b.inputs.input_path, message)


# ---------------------------------------------------------------------------------------------
# The steps, in order


def _load(b: BakeState) -> None:
    """The scene, its lights' modes (run.modes: realtime lights are left out of the scene the
    stages see) and the sky settings."""
    settings = b.settings
    scene = load.load(b.inputs.input_path, settings.light_units, settings.animated, settings.object_rules,
                      settings.light_mode)
    for w in scene.warnings:
        _warn(b, w)
    light_modes = modes.plan(scene)
    scene = modes.without_realtime(scene, light_modes)
    if isinstance(settings.sky, (str, os.PathLike)):
        scene = dataclasses.replace(scene, environment=environment_map.read_environment(settings.sky))
    elif settings.sky is not None:
        scene = dataclasses.replace(scene, sky=np.asarray(settings.sky, np.float64), environment=None)
    b.loaded = Loaded(scene=scene, light_modes=light_modes)


def _rays(b: BakeState) -> None:
    """What lights the scene, and the tracer the ray stages share."""
    scene = b.scene
    has_emission = bool((scene.materials.emission[scene.material] > 0).any() and (scene.areas > 0).any())
    has_lights = (len(scene.lights) > 0 or has_emission or bool((scene.sky > 0).any())
                  or (scene.environment is not None and scene.environment.total > 0))
    if not has_lights:
        realtime = int((~b.loaded.light_modes.kept).sum())
        left_out = f"; its {realtime} realtime light{'s' * (realtime > 1)} left out" if realtime else ""
        _warn(b, f"the scene has no light (no punctual light, emissive surface or sky{left_out}): baking black",
              logging.INFO)
    surf = surface.Surface(scene)
    b.loaded = dataclasses.replace(b.loaded, scene=scene, surface=surf, has_lights=has_lights, has_emission=has_emission)
    b.tracer = Tracer(scene, b.settings.threads, b.settings.chunk_rays, surf, b.inputs.seeds.tracer)
    b.tracer.cluster = b.inputs.cluster
    for w in enclosed.enclosed_lights(scene, b.tracer):
        _warn(b, w)


def _no_double_sided(b: BakeState) -> str | None:
    if not b.scene.materials.double_sided[b.scene.material].any():
        return "no double-sided material: every face is lit on its front only"
    return None


def _sides(b: BakeState) -> str | None:
    seen = sides.back_visible(b.scene, b.tracer, b.inputs.seeds.sides)
    if not seen.any():
        return "no double-sided surface shows its back (closed meshes): one lightmap side each"
    scene, _ = sides.add_back_faces(b.scene, seen)
    b.loaded = dataclasses.replace(b.loaded, scene=scene, surface=surface.Surface(scene))
    b.tracer.set_scene(scene, b.loaded.surface)
    return None


def _geometry_from_cache(b: BakeState) -> None:
    """With --cache, the atlas, texels, patches and form factors of the same geometry, materials
    and settings; their emission is not part of the key, so the patches get this bake's."""
    settings = b.settings
    if not settings.cache:
        return
    key = cache_mod.geometry_key(b.scene, settings)
    store = cache_mod.Cache(settings.cache)
    entry = store.get("geometry", key)
    b.cache = CacheLookups(store=store, geometry_key=key, geometry=entry)
    if entry is None:
        return
    atlas, tx, pt = entry["atlas"], entry["texels"], entry["patches"]
    b.sampled = Sampled(texels=tx)
    b.patches = dataclasses.replace(pt, emission=patches.patch_emission(
        pt.texel_patch, tx, b.scene, len(pt), surface.texel_surface(b.scene, tx, b.loaded.surface))
        if b.loaded.has_emission else np.zeros_like(pt.emission))
    b.unwrapped = Unwrapped(atlas=atlas, memory=resources.check(b.scene, atlas, settings))


def _cached_geometry(b: BakeState) -> str | None:
    if b.cache.geometry is not None:
        return f"taken from the cache {b.settings.cache}: same geometry, materials and settings"
    return None


def _unwrap(b: BakeState) -> str | None:
    b.unwrapped = Unwrapped(atlas=unwrap.unwrap(b.scene, b.settings, b.warnings))
    if b.atlas.reused.all():
        return "every primitive has a valid TEXCOORD_1 without overlaps: reused (--unwrap forces a new one)"
    return None


def _memory(b: BakeState) -> None:
    """Refuse a bake that would not fit, before the heavy stages (run.resources)."""
    b.unwrapped = dataclasses.replace(b.unwrapped, memory=resources.check(b.scene, b.atlas, b.settings))


def _texels(b: BakeState) -> None:
    tx = texels.texels(b.scene, b.atlas, b.tracer, b.inputs.seeds.texels)
    b.sampled = Sampled(texels=tx, texel_rays=b.tracer.rays)


def _surface(b: BakeState) -> str | None:
    b.sampled = dataclasses.replace(b.sampled, texel_surface=surface.texel_surface(b.scene, b.texels, b.loaded.surface))
    if b.sampled.texel_surface is None:
        return "every material is uniform (no texture, vertex colour or alpha): albedo and emission come from the " \
               "material table"
    return None


def _patches(b: BakeState) -> None:
    b.patches = patches.patches(b.texels, b.scene, b.atlas, b.settings.patch_texels, b.tracer, b.sampled.texel_surface)


def _lighting_from_cache(b: BakeState) -> None:
    """--relightable's emissive materials kept apart (decided once a bake), and with --cache the
    direct light of the same lights' placement (a bake that changes only colours or intensities)."""
    scene, settings, cache = b.scene, b.settings, b.cache
    by_basis = settings.relightable or settings.layers  # --layers sums the bases per layer (run.relightable.layers)
    apart = direct.emissive_bases(scene) if by_basis else np.zeros(0, np.int64)
    relightable = by_basis and len(scene.lights) + len(apart) > 0
    emitting = len(direct.emitting_materials(scene)[0])
    if relightable and emitting > len(apart):
        b.warnings.append(f"--relightable: {emitting} emissive materials; the {len(apart)} largest are kept apart "
                          f"(direct.MAX_EMISSIVE_BASES), the others' strengths are part of the cache key")
    if settings.relightable and not relightable:
        b.warnings.append("--relightable: the scene has no punctual light and no emissive material, "
                          "so there is nothing to keep apart")
    if cache.store:
        # the modes the lights got: a shadowmask light left without a channel is baked whole
        key = cache_mod.lighting_key(scene, settings, cache.geometry_key, apart, b.loaded.light_modes.effective)
        b.cache = dataclasses.replace(cache, lighting_key=key, lighting=cache.store.get("lighting", key))
    b.lighting = LightingPlan(relightable=relightable, emissive_apart=apart,
                              emission_weights=direct.emission_weights(scene))  # what scales each material kept apart


def _direct(b: BakeState) -> None:
    """Direct light and the gather rays, before the solve: direct light is its source."""
    scene, settings, cache, plan = b.scene, b.settings, b.cache, b.lighting
    in_lightmap = b.loaded.light_modes.direct_in_lightmap()
    if cache.lighting is not None:  # only light colours or intensities changed: no ray to cast
        parts = cache.lighting
        emission = plan.emission_weights
        dl = direct.Direct(value=direct.relight(parts, scene.lights.intensity, emission),
                           variance=direct.relight_variance(parts, emission), hits=parts.hits, shadow_rays=0,
                           gather_rays=0, parts=parts,
                           second=None if parts.second is None else parts.second.relit(emission, plan.emissive_apart))
    else:
        dl = direct.direct(scene, b.texels, b.patches, b.atlas, b.tracer, settings.rays("emitter_samples"),
                           settings.rays("gather_rays"), b.inputs.seeds.gather, b.loaded.surface,
                           keep_parts=cache.store is not None or plan.relightable or not in_lightmap.all(),
                           emissive_apart=plan.emissive_apart,
                           keep_rays_of=_rays_kept_for(b))  # the shadowmask's and --directional's rays
        if cache.store:
            cache.store.put("lighting", cache.lighting_key, dataclasses.replace(dl.parts, variance=dl.variance,
                                                                                hits=dl.hits, second=dl.second))
    # The patches' source has every kept light's direct light (its bounce is baked); the texels
    # leave out the indirect and shadowmask lights' own (run.modes).
    b.direct = DirectOutput(direct_light=dl, source=b.patches.albedo * gather.patch_average(b.patches, b.texels, dl.value),
                            lightmap_direct=modes.lightmap_direct(dl, scene.lights.intensity, in_lightmap,
                                                                  plan.emission_weights))


def _form_factors_skip(b: BakeState) -> str | None:
    if not b.loaded.has_lights:
        return "no light in the scene"
    if not (bool((b.patches.albedo.max(1) > 0).any()) and bool((b.direct.source > 0).any())):
        return "no surface reflects light (albedo 0) or nothing is lit: no bounce to compute"
    if b.cache.geometry is not None and b.cache.geometry["form_factors"] is not None:
        b.form_factors = dataclasses.replace(b.cache.geometry["form_factors"], rays=0)
        return f"taken from the cache {b.settings.cache}"
    return None


def _form_factors(b: BakeState) -> None:
    b.form_factors = formfactors.form_factors(b.patches, b.texels, b.scene, b.atlas, b.tracer, b.settings.rays("ff_rays"),
                                              b.settings.form_factors, b.inputs.seeds.form_factors)


def _store_geometry(b: BakeState) -> None:
    """Keep the geometry stages in the cache (again once form factors exist for an entry without)."""
    cache = b.cache
    if cache.store and (cache.geometry is None or (cache.geometry["form_factors"] is None and b.form_factors is not None)):
        cache.store.put("geometry", cache.geometry_key, {"atlas": b.atlas, "texels": b.texels, "patches": b.patches,
                                                         "form_factors": b.form_factors})
    if b.form_factors is None:  # no bounce: an empty system, and nothing to solve
        q = len(b.patches)
        b.form_factors = FormFactors(matrix=sp.csr_matrix((q, q), dtype=np.float32), row_sums=np.zeros(q), rays=0,
                                     method="none")
        source = b.direct.source
        b.solved = SolveOutput(solution=Solution(
            radiosity=np.zeros_like(source), source=source, method="none", iterations=0,
            history=[{"seconds": 0.0, "residual": 0.0, "unshot": 0.0}], residual=0.0, error_bound=0.0, seconds=0.0))


def _solve_skip(b: BakeState) -> str | None:
    if b.form_factors.method == "none":
        return b.inputs.clock.stages["form_factors"]["reason"]
    if b.solved.bases_from_cache:
        return (f"--relightable: each light's solution taken from the cache {b.settings.cache} "
                "and recombined for the new intensities")
    return None


def _solve(b: BakeState) -> None:
    b.solved = dataclasses.replace(b.solved, started_at=b.inputs.clock.elapsed())
    if b.lighting.relightable:
        relightable.solve_bases(b)
    else:
        s = b.settings
        b.solved = dataclasses.replace(b.solved, solution=solve.solve(
            b.form_factors, b.patches.albedo, b.direct.source, b.patches.area, s.solver_tolerance, s.solver_max_seconds))


def _final_gather(b: BakeState) -> None:
    sol, settings = b.solved.solution, b.settings
    if sol.error_bound > settings.solver_tolerance:
        b.warnings.append(f"solver stopped at error bound {sol.error_bound:.2e}, above the tolerance "
                          f"{settings.solver_tolerance:.1e}")
    reflected = sol.radiosity  # the system carries reflected light; emission is added back here
    b.solved = dataclasses.replace(b.solved, solution=dataclasses.replace(sol, radiosity=reflected + b.patches.emission))
    patch_indirect = np.asarray(b.form_factors.matrix.astype(np.float64) @ reflected)
    full, texel = b.direct.direct_light, b.direct.lightmap_direct
    variance = gather.pool_variance(b.patches, b.texels, full.variance)  # punctual light adds none: one for both
    dl = dataclasses.replace(full, variance=variance)
    texel = dl if texel is full else dataclasses.replace(texel, variance=variance)
    b.direct = dataclasses.replace(b.direct, direct_light=dl, lightmap_direct=texel)
    texel_light = gather.gather(b.texels, b.patches, texel, reflected, b.scene.sky, patch_indirect, settings.patch_texels)
    b.gathered = GatherOutput(texel_light=texel_light, reflected=reflected, propagated=errors.propagated(
        settings, b.texels, b.patches, dl, b.form_factors, reflected),
        withheld=None if texel is dl else dl.value - texel.value)


def _adaptive(b: BakeState) -> None:
    """More samples where a texel's estimate is not there yet (stages.adaptive)."""
    s, g = b.settings, b.gathered
    reason = None
    if s.target <= 0:
        reason = "--target-error 0" if s.target_error is not None else f"{s.quality} quality casts no gather rays to refine"
    elif s.rays("gather_rays") == 0:
        reason = "no gather rays to refine"
    elif not b.loaded.has_lights:
        reason = "no light in the scene"
    elif b.settings.layers and b.lighting.relightable:
        reason = "--layers keeps the quality's fixed samples: the layers are the bases' sums, and sum to the bake"
    elif b.lighting.relightable or b.cache.store is not None:
        reason = ("--cache and --relightable keep the quality's fixed samples, so that a relit bake casts no ray "
                  "and sums its stored lights")
    if reason:
        seen = adaptive.seen(b.texels) & (g.texel_light.value.max(1) > 0)
        if s.rays("gather_rays") == 0 and b.loaded.has_lights:
            # Indirect light interpolated from the patches has no per-texel sample variance: the
            # texels' error is not estimated (a half-width of 0 would claim them exact).
            half = {"median": None, "p95": None, "worst": None,
                    "not_estimated": "no gather rays: indirect light is interpolated from the patches"}
        else:
            half = errors.half_width_summary(adaptive.half_width(g.texel_light, seen), seen)
        b.gathered = dataclasses.replace(g, adaptive={"target_error": s.target, "skipped": reason, "half_width": half})
        return
    dl = b.direct.lightmap_direct
    before = int(b.sampled.texel_rays + b.form_factors.rays + g.texel_light.rays["direct"]
                 + g.texel_light.rays["gather"])  # the report's
    budget = s.adaptive_budget(before)
    refined = adaptive.refine(b.scene, b.texels, b.patches, b.atlas, b.tracer, b.loaded.surface, g.texel_light,
                              dl.punctual, dl.variance, g.reflected, s.target, s.rays("emitter_samples"),
                              s.rays("gather_rays"), b.inputs.seeds.adaptive, budget=budget, denoise=s.denoise_on,
                              cells=dl.cells)
    b.gathered = dataclasses.replace(g, texel_light=refined.gathered, half_width=refined.half_width,
                                     adaptive=adaptive.summary(refined, b.texels, s.target))


def _rays_kept_for(b: BakeState) -> np.ndarray:
    """Rows of the bake's lights whose shadow rays the direct light keeps for a later stage that
    casts the same rays: the shadowmask lights with a channel (run.modes.rays_kept_for) and, with
    --directional, the lights whose direct light the lightmap holds (run.maps.directional's)."""
    rows = modes.rays_kept_for(b.loaded.light_modes)
    if b.settings.directional:
        rows = np.union1d(rows, np.flatnonzero(b.loaded.light_modes.direct_in_lightmap()))
    return rows


def _gather_done(b: BakeState) -> None:
    """The ray stages are done: their threads (and cluster data) go before the denoiser's buffers."""
    g = b.gathered
    # the texels' half-widths with the propagated error (the report's)
    total = gather.total_half_width(g.texel_light, g.propagated.per_texel, g.propagated.probes, adaptive.seen(b.texels))
    b.gathered = dataclasses.replace(g, done_at=b.inputs.clock.elapsed(), half_width_total=total)
    if not b.loaded.has_lights:
        b.inputs.clock.skip("gather", "no light in the scene: the lightmap is black")
    b.tracer.close()


def _lightmap(b: BakeState) -> None:
    settings, sv = b.settings, b.solved
    samples = noise_samples(b.scene, settings)
    filtered = None
    sums = None  # --layers: the bases' gathers summed per layer as their denoising below passes through them
    if sv.bases is not None and settings.denoise_on:  # the bases denoised apart, summed for these intensities
        if sv.bases.images is None:  # here, once the ray stages' data is gone: the denoiser's buffers are large
            sums = relightable.layer_sums(b) if settings.layers else None
            gathers = relightable.basis_gathers(b, relight_stage.direct_variances(b.direct.direct_light))
            images = relight_stage.denoised_images(b.texels, b.patches, b.atlas,
                                                   sums.tally(gathers) if sums else gathers, samples)
            sv = dataclasses.replace(sv, bases=dataclasses.replace(sv.bases, images=images))
            b.solved = sv
        filtered = relight_stage.combine_images(sv.weights, sv.bases.images)
    g = b.gathered.texel_light
    lightmaps = lightmap.lightmaps(b.texels, b.atlas, g.value, settings.lightmap_intensity, settings.denoise_on,
                                   b.patches.texel_region, filtered, g.std_error, samples)
    b.outputs = dataclasses.replace(b.outputs, lightmaps=lightmaps)
    if settings.layers:
        b.outputs = dataclasses.replace(b.outputs, layers=relightable.layers(b, sums))
    if b.cache.store and sv.bases is not None and not sv.bases_from_cache:
        b.cache.store.put("relight", b.cache.relight_key, sv.bases)


def _seams_skip(b: BakeState) -> str | None:
    return None if b.settings.seams else "--no-seams: charts are not stitched"


def _seams(b: BakeState) -> str | None:
    """The lightmap made continuous across chart boundaries on smooth surfaces (stages.seams).
    Finding them is the stage's work too (its clock holds it: 0.8 s on a 164,000-triangle scene)."""
    lm = b.outputs.lightmaps
    found = seams.live(seams.find(b.scene, b.atlas), lm.coverage, b.atlas, b.texels)
    b.outputs = dataclasses.replace(b.outputs, found_seams=found)
    if len(found) == 0:
        return "no chart boundary crosses a smooth surface: nothing to stitch"
    before = seams.measure(lm.images, found, b.atlas, lm.coverage)
    se = lightmap.images(b.texels, b.atlas, b.gathered.texel_light.std_error)[0]  # each texel's noise bounds its move
    images = seams.stitch(lm.images, lm.coverage, found, b.atlas, std_error=se)
    after = seams.measure(images, found, b.atlas, lm.coverage)
    summary = {"edges": found.edges, "points": before["points"], "mean_step_before": before["mean_step"],
               "p95_before": before["p95_step"], "mean_step_after": after["mean_step"], "p95_after": after["p95_step"],
               "mean_inside": before["mean_inside"], "p95_inside": before["p95_inside"]}
    dirs = b.maps.directional
    if dirs is not None:  # the directional vectors too, signed (stages.directional)
        u_before = seams.vector_steps(dirs.images, found, b.atlas)
        # their own noise bounds their moves: the standard error of the luminance's |u| (an upper
        # bound: before the 3 x 3 mean), for each of u's nine channels
        u_se = lightmap.images(b.texels, b.atlas, dirs.std_error[:, None])[0]
        u = seams.stitch(dirs.images, lm.coverage, found, b.atlas, non_negative=False, std_error=u_se)
        u_after = seams.vector_steps(u, found, b.atlas)
        b.maps = dataclasses.replace(b.maps, directional=directional.with_images(dirs, u, b.texels))
        summary["directional"] = {"mean_step_before": u_before["mean"], "p95_before": u_before["p95"],
                                  "mean_step_after": u_after["mean"], "p95_after": u_after["p95"]}
    b.outputs = dataclasses.replace(b.outputs, lightmaps=lightmap.with_images(images, lm.coverage,
                                                                              b.settings.lightmap_intensity),
                                    seams=summary)
    return None


def _export(b: BakeState) -> None:
    settings, m, lightmaps = b.settings, b.maps, b.outputs.lightmaps
    ao = None if m.ao is None else m.ao.images
    dirs = None if m.directional is None else {"images": m.directional.images, "encoding": directional.ENCODING,
                                               "channels": list(directional.CHANNELS), "formula": directional.FORMULA}
    mask = modes.export_argument(b)  # made on the atlas before KTX2's padding, grown with it
    layers = None if b.outputs.layers is None else b.outputs.layers.export_argument()
    if settings.lightmap_format == "ktx2":  # KTX2 sizes are multiples of 4: every atlas grows (report, error maps too)
        atlas, lightmaps, ao, dirs, mask, layers = export_stage.pad_to_blocks(b.scene, b.atlas, lightmaps, ao, dirs,
                                                                              mask, layers)
        b.unwrapped = dataclasses.replace(b.unwrapped, atlas=atlas)
        b.outputs = dataclasses.replace(b.outputs, lightmaps=lightmaps)
    output = b.inputs.output
    scene = b.scene  # the output's lights say their modes (run.modes.with_light_modes)
    scene = dataclasses.replace(scene, document=modes.with_light_modes(scene.document, b.loaded.light_modes,
                                                                          settings.light_units,
                                                                          scene.lighting.lights.range))
    written = export_stage.export(scene, b.atlas, lightmaps, output, settings.lightmap_format, b.texels,
                                  settings.fallback_unlit, ao, None if m.probes is None else m.probes.as_json(), dirs,
                                  shadowmask=mask, layers=layers)
    b.outputs = dataclasses.replace(b.outputs, written=written)
    written["error_maps"] = []
    if settings.error_map:  # each texel's relative 95% half-width, beside the lightmaps
        g = b.gathered
        h = g.half_width_total if g.half_width_total is not None else adaptive.half_width(g.texel_light, adaptive.seen(b.texels))
        images = lightmap.images(b.texels, b.atlas, np.repeat(h[:, None], 3, 1))[0]
        for k, img in enumerate(images):
            path = output.with_name(f"{output.stem}_error{k}.exr")
            written["error_maps"].append(path)  # before it is written: a failed write is removed too
            write_exr(str(path), img)


STEPS = (
    Step("load", _load),
    Step(None, _rays),
    Step("sides", _sides, skip=_no_double_sided),
    Step(None, _geometry_from_cache),
    Step("unwrap", _unwrap, skip=_cached_geometry),
    Step(None, _memory, skip=_cached_geometry),
    Step("texels", _texels, skip=_cached_geometry),
    Step("surface", _surface, skip=_cached_geometry),
    Step("patches", _patches, skip=_cached_geometry),
    Step(None, modes.assign_step, skip=modes.assign_skip),  # channels before the texels' direct sum
    Step(None, _lighting_from_cache),
    Step("gather", _direct),
    Step("form_factors", _form_factors, skip=_form_factors_skip),
    Step(None, _store_geometry),
    Step(None, relightable.plan),
    Step("solve", _solve, skip=_solve_skip),
    Step(None, relightable.solution),
    Step("gather", _final_gather),
    Step("gather", _adaptive),
    Step("ao", maps.ao, skip=maps.ao_skip),
    Step("probes", maps.probes, skip=maps.probes_skip),
    Step("directional", maps.directional, skip=maps.directional_skip),
    Step("shadowmask", modes.shadowmask_step, skip=modes.shadowmask_skip),
    Step(None, _gather_done),
    Step("lightmap", _lightmap),
    Step("seams", _seams, skip=_seams_skip),
    Step("export", _export),
)


def noise_samples(scene, settings: Settings) -> int:
    """The fewest samples a texel's standard error is estimated from (lightmap.noise_band): the
    gather rays, and the next-event samples where emitters or an environment map are sampled
    (punctual lights' shadow rays are not random)."""
    counts = [settings.rays("gather_rays")]
    if scene.environment is not None or bool((scene.materials.emission[scene.material] > 0).any()):
        counts.append(settings.rays("emitter_samples"))
    return min([n for n in counts if n > 0], default=0)


__all__ = ["bake", "default_output", "noise_samples", "BakeError", "BakeResult", "STEPS"]

"""The orchestrator: runs the stages in order, times each, skips what the scene does not need.

    result = bake("scene.glb", "lit.glb", Settings(quality="medium"), report_path="report.json")

Every stage is a function from plain data to plain data (the README's stage table); this module
only calls them, passes their outputs on and records what happened. The bake is the table
STEPS: each step names its stage (the clock times it under that name; None: untimed glue
between stages), says why it has nothing to do (a skip, recorded in the report with its
reason), and runs, keeping its outputs on the bake's working state (_Bake). Randomness comes from
one SeedSequence(seed) (core.seeds), so the same input and seed give the same bytes whatever the
thread count.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field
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
from lightbake.run import errors, maps, outputs, report, resources
from lightbake.run.result import BakeResult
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


@dataclass
class _Bake:
    """A bake's working state: its inputs, then what each step made (None until then)."""

    input_path: object
    output: Path
    settings: Settings
    clock: report.StageClock
    cluster: object
    seeds: Seeds
    warnings: list = field(default_factory=list)
    scene: object = None
    surf: object = None
    tracer: Tracer = None
    has_lights: bool = False
    has_emission: bool = False
    store: cache_mod.Cache = None  # --cache
    geometry_key: str = None
    cached: dict = None  # the geometry entry taken from the cache
    atlas: object = None
    memory: dict = None
    tx: object = None
    texel_rays: int = 0
    tsurf: object = None
    pt: object = None
    apart: np.ndarray = None  # emissive materials kept apart (--relightable)
    relightable: bool = False
    lighting_key: str = None
    parts: object = None  # direct light taken from the cache
    emission: np.ndarray = None
    dl: direct.Direct = None
    source: np.ndarray = None
    ff: FormFactors = None
    sol: Solution = None
    solve_started: float = 0.0
    bases: relight_stage.Bases = None
    bases_cached: bool = False
    direct_bases: list = None
    weights: list = None
    relight_key: str = None
    gathered: object = None
    gather_done: float = 0.0
    maps: object = None
    found_seams: object = None
    seams: dict = None  # the report's seams: before and after stitching
    reflected: np.ndarray = None  # (q, 3) the patches' reflected radiosity, B - Le
    adaptive: dict = None  # the report's adaptive sampling
    half_width: np.ndarray = None  # (t,) each texel's relative 95% half-width after adaptive sampling
    propagated: np.ndarray = None  # (t,) the radiosity's error carried into each texel (luminance standard error)
    propagated_seconds: float = 0.0
    propagated_probes: int = 0
    half_width_total: np.ndarray = None  # (t,) the gather's and the propagated half-width together (gather.total_half_width)
    written: dict = None
    ao: object = None  # stages.ao.Occlusion with --ao
    probes: object = None  # stages.probes.Probes with --probes
    directional: object = None  # stages.directional.Directional with --directional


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
    b = _Bake(input_path=input_path, output=output, settings=settings, clock=clock or report.StageClock(),
              cluster=cluster, seeds=Seeds.of(settings.seed))
    try:
        with progress.listen(b.clock.progress):
            for step in STEPS:
                _run(b, step)
        rep = report.assemble(b, report_path).as_dict()
        report.write(rep, report_path)
    except BaseException:
        # Interrupted (SIGINT, SIGTERM) or failed after the export: an output without its report is
        # a partial output too, so nothing of this bake stays.
        _remove_written(b.written)
        raise
    finally:
        if b.tracer is not None:
            b.tracer.close()
    return BakeResult(report=rep, report_path=report_path, scene=b.scene, atlas=b.atlas, texels=b.tx, patches=b.pt,
                      form_factors=b.ff, solution=b.sol, gathered=b.gathered, lightmaps=b.maps, ao=b.ao,
                      probes=b.probes, directional=b.directional, half_width_total=b.half_width_total,
                      propagated_error=b.propagated)


def _run(b: _Bake, step: Step) -> None:
    reason = step.skip(b) if step.skip is not None else None
    if reason:
        if step.stage is not None:  # an untimed step skipped is not a stage of the report
            b.clock.skip(step.stage, reason)
        return
    if step.stage is None:
        step.run(b)
        return
    if b.tracer is not None:
        b.tracer.stage = step.stage
    with b.clock.stage(step.stage):
        after = step.run(b)
    if after:
        b.clock.skip(step.stage, after)


# ---------------------------------------------------------------------------------------------
# The steps, in order


def _load(b: _Bake) -> None:
    settings = b.settings
    scene = load.load(b.input_path, settings.light_units, settings.animated)
    for w in scene.warnings:
        b.warnings.append(w)
        log.warning("bake: %s: %s", b.input_path, w)
    if isinstance(settings.sky, (str, os.PathLike)):
        scene = dataclasses.replace(scene, environment=environment_map.read_environment(settings.sky))
    elif settings.sky is not None:
        scene = dataclasses.replace(scene, sky=np.asarray(settings.sky, np.float64), environment=None)
    b.scene = scene


def _rays(b: _Bake) -> None:
    """What lights the scene, and the tracer the ray stages share."""
    scene = b.scene
    b.has_emission = bool((scene.materials.emission[scene.material] > 0).any() and (scene.areas > 0).any())
    b.has_lights = (len(scene.lights) > 0 or b.has_emission or bool((scene.sky > 0).any())
                    or (scene.environment is not None and scene.environment.total > 0))
    if not b.has_lights:
        b.warnings.append("the scene has no light (no punctual light, emissive surface or sky): baking black")
        log.info("bake: %s: %s", b.input_path, b.warnings[-1])
    b.surf = surface.Surface(scene)
    b.tracer = Tracer(scene, b.settings.threads, b.settings.chunk_rays, b.surf, b.seeds.tracer)
    b.tracer.cluster = b.cluster
    for w in enclosed.enclosed_lights(scene, b.tracer):
        b.warnings.append(w)
        log.warning("bake: %s: %s", b.input_path, w)


def _no_double_sided(b: _Bake) -> str | None:
    if not b.scene.materials.double_sided[b.scene.material].any():
        return "no double-sided material: every face is lit on its front only"
    return None


def _sides(b: _Bake) -> str | None:
    seen = sides.back_visible(b.scene, b.tracer, b.seeds.sides)
    if not seen.any():
        return "no double-sided surface shows its back (closed meshes): one lightmap side each"
    b.scene, _ = sides.add_back_faces(b.scene, seen)
    b.surf = surface.Surface(b.scene)
    b.tracer.set_scene(b.scene, b.surf)
    return None


def _geometry_from_cache(b: _Bake) -> None:
    """With --cache, the atlas, texels, patches and form factors of the same geometry, materials
    and settings; their emission is not part of the key, so the patches get this bake's."""
    settings = b.settings
    b.store = cache_mod.Cache(settings.cache) if settings.cache else None
    if b.store is None:
        return
    b.geometry_key = cache_mod.geometry_key(b.scene, settings)
    b.cached = b.store.get("geometry", b.geometry_key)
    if b.cached is None:
        return
    b.atlas, b.tx, pt = b.cached["atlas"], b.cached["texels"], b.cached["patches"]
    b.pt = dataclasses.replace(pt, emission=patches.patch_emission(
        pt.texel_patch, b.tx, b.scene, len(pt), surface.texel_surface(b.scene, b.tx, b.surf)) if b.has_emission
        else np.zeros_like(pt.emission))
    b.memory = resources.check(b.scene, b.atlas, settings)


def _cached_geometry(b: _Bake) -> str | None:
    if b.cached is not None:
        return f"taken from the cache {b.settings.cache}: same geometry, materials and settings"
    return None


def _unwrap(b: _Bake) -> str | None:
    b.atlas = unwrap.unwrap(b.scene, b.settings, b.warnings)
    if b.atlas.reused.all():
        return "every primitive has a valid TEXCOORD_1 without overlaps: reused (--unwrap forces a new one)"
    return None


def _memory(b: _Bake) -> None:
    """Refuse a bake that would not fit, before the heavy stages (run.resources)."""
    b.memory = resources.check(b.scene, b.atlas, b.settings)


def _texels(b: _Bake) -> None:
    b.tx = texels.texels(b.scene, b.atlas, b.tracer, b.seeds.texels)
    b.texel_rays = b.tracer.rays


def _surface(b: _Bake) -> str | None:
    b.tsurf = surface.texel_surface(b.scene, b.tx, b.surf)
    if b.tsurf is None:
        return "every material is uniform (no texture, vertex colour or alpha): albedo and emission come from the " \
               "material table"
    return None


def _patches(b: _Bake) -> None:
    b.pt = patches.patches(b.tx, b.scene, b.atlas, b.settings.patch_texels, b.tracer, b.tsurf)


def _lighting_from_cache(b: _Bake) -> None:
    """--relightable's emissive materials kept apart (decided once a bake), and with --cache the
    direct light of the same lights' placement (a bake that changes only colours or intensities)."""
    scene, settings = b.scene, b.settings
    b.apart = direct.emissive_bases(scene) if settings.relightable else np.zeros(0, np.int64)
    b.relightable = settings.relightable and len(scene.lights) + len(b.apart) > 0
    emitting = len(direct.emitting_materials(scene)[0])
    if b.relightable and emitting > len(b.apart):
        b.warnings.append(f"--relightable: {emitting} emissive materials; the {len(b.apart)} largest are kept apart "
                          f"(direct.MAX_EMISSIVE_BASES), the others' strengths are part of the cache key")
    if settings.relightable and not b.relightable:
        b.warnings.append("--relightable: the scene has no punctual light and no emissive material, "
                          "so there is nothing to keep apart")
    b.lighting_key = cache_mod.lighting_key(scene, settings, b.geometry_key, b.apart) if b.store else None
    b.parts = b.store.get("lighting", b.lighting_key) if b.store else None
    b.emission = direct.emission_weights(scene)  # what scales each emissive material kept apart


def _direct(b: _Bake) -> None:
    """Direct light and the gather rays, before the solve: direct light is its source."""
    scene, settings = b.scene, b.settings
    if b.parts is not None:  # only light colours or intensities changed: no ray to cast
        parts = b.parts
        b.dl = direct.Direct(value=direct.relight(parts, scene.lights.intensity, b.emission),
                             variance=direct.relight_variance(parts, b.emission), hits=parts.hits, shadow_rays=0,
                             gather_rays=0, parts=parts,
                             second=None if parts.second is None else parts.second.relit(b.emission, b.apart))
    else:
        b.dl = direct.direct(scene, b.tx, b.pt, b.atlas, b.tracer, settings.rays("emitter_samples"),
                             settings.rays("gather_rays"), b.seeds.gather, b.surf,
                             keep_parts=b.store is not None or b.relightable, emissive_apart=b.apart)
        if b.store:
            b.store.put("lighting", b.lighting_key, dataclasses.replace(b.dl.parts, variance=b.dl.variance,
                                                                        hits=b.dl.hits, second=b.dl.second))
    b.source = b.pt.albedo * gather.patch_average(b.pt, b.tx, b.dl.value)


def _form_factors_skip(b: _Bake) -> str | None:
    if not b.has_lights:
        return "no light in the scene"
    if not (bool((b.pt.albedo.max(1) > 0).any()) and bool((b.source > 0).any())):
        return "no surface reflects light (albedo 0) or nothing is lit: no bounce to compute"
    if b.cached is not None and b.cached["form_factors"] is not None:
        b.ff = dataclasses.replace(b.cached["form_factors"], rays=0)
        return f"taken from the cache {b.settings.cache}"
    return None


def _form_factors(b: _Bake) -> None:
    b.ff = formfactors.form_factors(b.pt, b.tx, b.scene, b.atlas, b.tracer, b.settings.rays("ff_rays"),
                                    b.settings.form_factors, b.seeds.form_factors)


def _store_geometry(b: _Bake) -> None:
    """Keep the geometry stages in the cache (again once form factors exist for an entry without)."""
    if b.store and (b.cached is None or (b.cached["form_factors"] is None and b.ff is not None)):
        b.store.put("geometry", b.geometry_key, {"atlas": b.atlas, "texels": b.tx, "patches": b.pt,
                                                 "form_factors": b.ff})
    if b.ff is None:  # no bounce: an empty system, and nothing to solve
        q = len(b.pt)
        b.ff = FormFactors(matrix=sp.csr_matrix((q, q), dtype=np.float32), row_sums=np.zeros(q), rays=0, method="none")
        b.sol = Solution(radiosity=np.zeros_like(b.source), source=b.source, method="none", iterations=0,
                         history=[{"seconds": 0.0, "residual": 0.0, "unshot": 0.0}], residual=0.0,
                         error_bound=0.0, seconds=0.0)


def _solve_skip(b: _Bake) -> str | None:
    if b.ff.method == "none":
        return b.clock.stages["form_factors"]["reason"]
    if b.relightable:
        b.weights = relight_stage.weights(b.scene.lights.intensity, b.dl.parts, b.emission)
        b.relight_key = cache_mod.relight_key(b.lighting_key, b.settings) if b.store else None
        b.bases = b.store.get("relight", b.relight_key) if b.store else None
        b.bases_cached = b.bases is not None
        if b.bases_cached:
            return (f"--relightable: each light's solution taken from the cache {b.settings.cache} "
                    "and recombined for the new intensities")
    return None


def _solve(b: _Bake) -> None:
    b.solve_started = b.clock.elapsed()
    if b.relightable:  # each light and emissive material solved (and later denoised) apart: stages.relight
        b.direct_bases = relight_stage.direct_bases(b.dl.parts)
        radiosity, summaries = relight_stage.solve_bases(b.ff, b.pt, b.tx, b.direct_bases, b.settings.solver_tolerance,
                                                         b.settings.solver_max_seconds)
        b.bases = relight_stage.Bases(radiosity=radiosity, images=None, solutions=summaries)
    else:
        b.sol = solve.solve(b.ff, b.pt.albedo, b.source, b.pt.area, b.settings.solver_tolerance,
                            b.settings.solver_max_seconds)


def _relight_solution(b: _Bake) -> None:
    """--relightable: the bases (solved, or from the cache) summed for this bake's lights."""
    if not b.relightable:
        return
    if b.weights is None:  # no bounce: each basis's radiosity is zero
        b.weights = relight_stage.weights(b.scene.lights.intensity, b.dl.parts, b.emission)
        b.relight_key = cache_mod.relight_key(b.lighting_key, b.settings) if b.store else None
        b.bases = b.store.get("relight", b.relight_key) if b.store else None
        b.bases_cached = b.bases is not None
    if b.bases is None:
        b.direct_bases = relight_stage.direct_bases(b.dl.parts)
        radiosity, summaries = relight_stage.solve_bases(b.ff, b.pt, b.tx, b.direct_bases, b.settings.solver_tolerance,
                                                         b.settings.solver_max_seconds)
        b.bases = relight_stage.Bases(radiosity=radiosity, images=None, solutions=summaries)
    b.sol = relight_stage.solution(b.bases, b.weights, b.source, b.bases_cached)


def _final_gather(b: _Bake) -> None:
    sol = b.sol
    if sol.error_bound > b.settings.solver_tolerance:
        b.warnings.append(f"solver stopped at error bound {sol.error_bound:.2e}, above the tolerance "
                          f"{b.settings.solver_tolerance:.1e}")
    reflected = sol.radiosity  # the system carries reflected light; emission is added back here
    b.sol = dataclasses.replace(sol, radiosity=reflected + b.pt.emission)
    patch_indirect = np.asarray(b.ff.matrix.astype(np.float64) @ reflected)
    b.dl = dataclasses.replace(b.dl, variance=gather.pool_variance(b.pt, b.tx, b.dl.variance))
    b.gathered = gather.gather(b.tx, b.pt, b.dl, reflected, b.scene.sky, patch_indirect, b.settings.patch_texels)
    b.reflected = reflected
    errors.propagated(b)


def _adaptive(b: _Bake) -> None:
    """More samples where a texel's estimate is not there yet (stages.adaptive)."""
    s = b.settings
    reason = None
    if s.target <= 0:
        reason = "--target-error 0" if s.target_error is not None else f"{s.quality} quality casts no gather rays to refine"
    elif s.rays("gather_rays") == 0:
        reason = "no gather rays to refine"
    elif not b.has_lights:
        reason = "no light in the scene"
    elif b.relightable or b.store is not None:
        reason = ("--cache and --relightable keep the quality's fixed samples, so that a relit bake casts no ray "
                  "and sums its stored lights")
    if reason:
        seen = adaptive.seen(b.tx) & (b.gathered.value.max(1) > 0)
        if s.rays("gather_rays") == 0 and b.has_lights:
            # Indirect light interpolated from the patches has no per-texel sample variance: the
            # texels' error is not estimated (a half-width of 0 would claim them exact).
            half = {"median": None, "p95": None, "worst": None,
                    "not_estimated": "no gather rays: indirect light is interpolated from the patches"}
        else:
            half = errors.half_width_summary(adaptive.half_width(b.gathered, seen), seen)
        b.adaptive = {"target_error": s.target, "skipped": reason, "half_width": half}
        return
    before = int(b.texel_rays + b.ff.rays + b.gathered.rays["direct"] + b.gathered.rays["gather"])  # the report's
    budget = s.adaptive_budget(before)
    refined = adaptive.refine(b.scene, b.tx, b.pt, b.atlas, b.tracer, b.surf, b.gathered, b.dl.punctual,
                              b.dl.variance, b.reflected, s.target, s.rays("emitter_samples"), s.rays("gather_rays"),
                              b.seeds.adaptive, budget=budget, denoise=s.denoise_on, hits=b.dl.hits, second=b.dl.second,
                              cells=b.dl.cells)
    b.gathered = refined.gathered
    b.half_width = refined.half_width
    b.adaptive = adaptive.summary(refined, b.tx, s.target)


def _gather_done(b: _Bake) -> None:
    """The ray stages are done: their threads (and cluster data) go before the denoiser's buffers."""
    b.gather_done = b.clock.elapsed()
    if b.propagated is not None:  # the texels' half-widths with the propagated error (the report's)
        b.half_width_total = gather.total_half_width(b.gathered, b.propagated, b.propagated_probes, adaptive.seen(b.tx))
    if not b.has_lights:
        b.clock.skip("gather", "no light in the scene: the lightmap is black")
    b.tracer.close()


def _lightmap(b: _Bake) -> None:
    settings = b.settings
    samples = noise_samples(b.scene, settings)
    filtered = None
    if b.bases is not None and settings.denoise_on:  # the bases denoised apart, summed for these intensities
        if b.bases.images is None:  # here, once the ray stages' data is gone: the denoiser's buffers are large
            b.bases = dataclasses.replace(b.bases, images=relight_stage.denoised_images(
                b.tx, b.pt, b.atlas, b.dl, b.ff, b.direct_bases, b.bases.radiosity, b.scene.sky, settings.patch_texels,
                relight_stage.direct_variances(b.dl), samples))
        filtered = relight_stage.combine_images(b.weights, b.bases.images)
    b.maps = lightmap.lightmaps(b.tx, b.atlas, b.gathered.value, settings.lightmap_intensity, settings.denoise_on,
                                b.pt.texel_region, filtered, b.gathered.std_error, samples)
    if b.store and b.bases is not None and not b.bases_cached:
        b.store.put("relight", b.relight_key, b.bases)


def _seams_skip(b: _Bake) -> str | None:
    if not b.settings.seams:
        return "--no-seams: charts are not stitched"
    b.found_seams = seams.live(seams.find(b.scene, b.atlas), b.maps.coverage, b.atlas, b.tx)
    if len(b.found_seams) == 0:
        return "no chart boundary crosses a smooth surface: nothing to stitch"
    return None


def _seams(b: _Bake) -> None:
    """The lightmap made continuous across chart boundaries on smooth surfaces (stages.seams)."""
    found, lm = b.found_seams, b.maps
    before = seams.measure(lm.images, found, b.atlas, lm.coverage)
    se = lightmap.images(b.tx, b.atlas, b.gathered.std_error)[0]  # each texel's noise bounds its move
    images = seams.stitch(lm.images, lm.coverage, found, b.atlas, std_error=se)
    after = seams.measure(images, found, b.atlas, lm.coverage)
    b.maps = lightmap.with_images(images, lm.coverage, b.settings.lightmap_intensity)
    b.seams = {"edges": found.edges, "points": before["points"], "mean_step_before": before["mean_step"],
               "p95_before": before["p95_step"], "mean_step_after": after["mean_step"], "p95_after": after["p95_step"],
               "mean_inside": before["mean_inside"], "p95_inside": before["p95_inside"]}
    if b.directional is not None:  # the directional vectors too, signed (stages.directional)
        u_before = seams.vector_steps(b.directional.images, found, b.atlas)
        # their own noise bounds their moves: the standard error of the luminance's |u| (an upper
        # bound: before the 3 x 3 mean), for each of u's nine channels
        u_se = lightmap.images(b.tx, b.atlas, b.directional.std_error[:, None])[0]
        u = seams.stitch(b.directional.images, lm.coverage, found, b.atlas, non_negative=False, std_error=u_se)
        u_after = seams.vector_steps(u, found, b.atlas)
        b.directional = directional.with_images(b.directional, u, b.tx)
        b.seams["directional"] = {"mean_step_before": u_before["mean"], "p95_before": u_before["p95"],
                                  "mean_step_after": u_after["mean"], "p95_after": u_after["p95"]}


def _export(b: _Bake) -> None:
    ao = None if b.ao is None else b.ao.images
    dirs = None if b.directional is None else {"images": b.directional.images, "encoding": directional.ENCODING,
                                               "channels": list(directional.CHANNELS), "formula": directional.FORMULA}
    if b.settings.lightmap_format == "ktx2":  # KTX2 sizes are multiples of 4: every atlas grows (report, error maps too)
        b.atlas, b.maps, ao, dirs = export_stage.pad_to_blocks(b.scene, b.atlas, b.maps, ao, dirs)
    b.written = export_stage.export(b.scene, b.atlas, b.maps, b.output, b.settings.lightmap_format, b.tx,
                                    b.settings.fallback_unlit, ao, None if b.probes is None else b.probes.as_json(), dirs)
    b.written["error_maps"] = []
    if b.settings.error_map:  # each texel's relative 95% half-width, beside the lightmaps
        h = b.half_width if b.half_width is not None else adaptive.half_width(b.gathered, adaptive.seen(b.tx))
        images = lightmap.images(b.tx, b.atlas, np.repeat(h[:, None], 3, 1))[0]
        for k, img in enumerate(images):
            path = b.output.with_name(f"{b.output.stem}_error{k}.exr")
            b.written["error_maps"].append(path)  # before it is written: a failed write is removed too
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
    Step(None, _lighting_from_cache),
    Step("gather", _direct),
    Step("form_factors", _form_factors, skip=_form_factors_skip),
    Step(None, _store_geometry),
    Step("solve", _solve, skip=_solve_skip),
    Step(None, _relight_solution),
    Step("gather", _final_gather),
    Step("gather", _adaptive),
    Step("ao", maps.ao, skip=maps.ao_skip),
    Step("probes", maps.probes, skip=maps.probes_skip),
    Step("directional", maps.directional, skip=maps.directional_skip),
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


def _remove_written(written: dict | None) -> None:
    """Every file the export wrote (the output, its .bin, the fallback, the probes, the EXRs)."""
    if written is None:
        return
    for p in [written["output"], written.get("fallback"), written.get("probes"), *written["exr"],
              *written.get("error_maps", []), *written.get("directional", []), *written.get("ktx2", [])]:
        if p:
            Path(p).unlink(missing_ok=True)
    if Path(written["output"]).suffix.lower() == ".gltf":
        Path(written["output"]).with_suffix(".bin").unlink(missing_ok=True)


__all__ = ["bake", "default_output", "noise_samples", "BakeError", "BakeResult", "STEPS"]

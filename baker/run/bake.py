"""The orchestrator: runs the stages in order, times each, skips what the scene does not need.

    report = bake("scene.glb", "lit.glb", Settings(quality="medium"), report_path="report.json")

Every stage is a function from plain data to plain data (see architecture.md); this module only
calls them, passes their outputs on and records what happened. Randomness comes from one
SeedSequence(seed), spawned into one stream per ray stage, so the same input and seed give the
same bytes whatever the thread count.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import FormFactors, Solution
from lightbake.core.errors import BakeError, OutputError
from lightbake.core.settings import Settings
from lightbake.io import environment_map, load
from lightbake.io import export as export_stage
from lightbake.rays.tracer import Tracer
from lightbake.run import cache as cache_mod
from lightbake.run import report, resources
from lightbake.stages import direct, formfactors, gather, lightmap, patches, sides, solve, surface, texels, unwrap
from lightbake.stages import relight as relight_stage

log = logging.getLogger(__name__)


def default_output(input_path: str | os.PathLike) -> Path:
    return Path("lightbake-out") / f"{Path(input_path).stem}.glb"


def bake(input_path: str | os.PathLike, output: str | os.PathLike | None = None, settings: Settings | None = None,
         report_path: str | os.PathLike | None = None, clock: report.StageClock | None = None,
         cluster=None) -> "BakeResult":
    """Bake input_path into output (.glb/.gltf) and its EXR lightmaps; write and return the report.
    cluster: a dask.distributed Client; the form-factor and gather ray blocks then run on its
    workers (Tracer.map_blocks), with the same result as in this process."""
    settings = settings or Settings()
    clock = clock or report.StageClock()
    output = Path(output) if output is not None else default_output(input_path)
    if report_path is None:
        report_path = output.with_name(f"{output.stem}.report.json")
    report_path = Path(report_path)
    for p in (output, report_path):
        if not p.parent.exists():
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise OutputError("export", f"{p}: cannot create folder {p.parent} ({e.strerror})") from None
    solve_started = 0.0
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(4)]
    rng_texels, rng_ff, rng_gather, _ = streams
    warnings = []

    with clock.stage("load"):
        scene = load.load(input_path, settings.light_units)
        if isinstance(settings.sky, (str, os.PathLike)):
            scene = dataclasses.replace(scene, environment=environment_map.read_environment(settings.sky))
        elif settings.sky is not None:
            scene = dataclasses.replace(scene, sky=np.asarray(settings.sky, np.float64), environment=None)
    has_emission = bool((scene.materials.emission[scene.material] > 0).any() and (scene.areas > 0).any())
    has_lights = (len(scene.lights) > 0 or has_emission or bool((scene.sky > 0).any())
                  or (scene.environment is not None and scene.environment.total > 0))
    if not has_lights:
        warnings.append("the scene has no light (no punctual light, emissive surface or sky): baking black")
        log.info("bake: %s: %s", input_path, warnings[-1])

    surf = surface.Surface(scene)
    tracer = Tracer(scene, settings.threads, settings.chunk_rays, surf, settings.seed)
    tracer.cluster = cluster
    try:
        backs = 0
        if scene.materials.double_sided[scene.material].any():
            with clock.stage("sides"):
                seen = sides.back_visible(scene, tracer, np.random.default_rng(settings.seed))
                if seen.any():
                    scene, _ = sides.add_back_faces(scene, seen)
                    surf = surface.Surface(scene)
                    tracer.set_scene(scene, surf)
                    backs = int(seen.sum())
            if backs == 0:
                clock.skip("sides", "no double-sided surface shows its back (closed meshes): one lightmap side each")
        else:
            clock.skip("sides", "no double-sided material: every face is lit on its front only")
        store = cache_mod.Cache(settings.cache) if settings.cache else None
        geometry_key = cache_mod.geometry_key(scene, settings) if store else None
        cached = store.get("geometry", geometry_key) if store else None
        if cached is not None:
            atlas, tx, pt = cached["atlas"], cached["texels"], cached["patches"]
            for name in ("unwrap", "texels", "surface", "patches"):
                clock.skip(name, f"taken from the cache {settings.cache}: same geometry, materials and settings")
            # Emission is not part of the geometry key: the patches' is this bake's, not the cached one.
            pt = dataclasses.replace(pt, emission=patches.patch_emission(
                pt.texel_patch, tx, scene, len(pt), surface.texel_surface(scene, tx, surf)) if has_emission
                else np.zeros_like(pt.emission))
            texel_rays = 0
            memory = resources.check(scene, atlas, settings)
        else:
            with clock.stage("unwrap"):
                atlas = unwrap.unwrap(scene, settings, warnings)
            if atlas.reused.all():
                clock.skip("unwrap", "every primitive has a valid TEXCOORD_1 without overlaps: reused (--unwrap forces a new one)")
            memory = resources.check(scene, atlas, settings)  # before the heavy stages
            with clock.stage("texels"):
                tx = texels.texels(scene, atlas, tracer, rng_texels)
            texel_rays = tracer.rays
            with clock.stage("surface"):
                tsurf = surface.texel_surface(scene, tx, surf)
            if tsurf is None:
                clock.skip("surface", "every material is uniform (no texture, vertex colour or alpha): "
                                      "albedo and emission come from the material table")
            with clock.stage("patches"):
                pt = patches.patches(tx, scene, atlas, settings.patch_texels, tracer, tsurf)

        # --relightable: the emissive materials kept apart (stages.relight), decided once a bake.
        apart = direct.emissive_bases(scene) if settings.relightable else np.zeros(0, np.int64)
        relightable = settings.relightable and len(scene.lights) + len(apart) > 0
        emitting = len(direct.emitting_materials(scene)[0])
        if relightable and emitting > len(apart):
            warnings.append(f"--relightable: {emitting} emissive materials; the {len(apart)} largest are kept apart "
                            f"(direct.MAX_EMISSIVE_BASES), the others' strengths are part of the cache key")
        if settings.relightable and not relightable:
            warnings.append("--relightable: the scene has no punctual light and no emissive material, "
                            "so there is nothing to keep apart")
        lighting_key = cache_mod.lighting_key(scene, settings, geometry_key, apart) if store else None
        parts = store.get("lighting", lighting_key) if store else None
        emission = direct.emission_weights(scene)  # what scales each emissive material kept apart
        with clock.stage("gather"):  # direct light and gather rays first: direct light is the solver's source
            if parts is not None:  # only light colours or intensities changed: no ray to cast
                dl = direct.Direct(value=direct.relight(parts, scene.lights.intensity, emission),
                                   variance=direct.relight_variance(parts, emission), hits=parts["hits"], shadow_rays=0,
                                   gather_rays=0, parts=parts)
            else:
                dl = direct.direct(scene, tx, pt, atlas, tracer, settings.rays("emitter_samples"),
                                   settings.rays("gather_rays"), rng_gather, surf,
                                   keep_parts=store is not None or relightable, emissive_apart=apart)
                if store:
                    store.put("lighting", lighting_key, {**dl.parts, "variance": dl.variance, "hits": dl.hits})
        source = pt.albedo * gather.patch_average(pt, tx, dl.value)
        bounces = bool((pt.albedo.max(1) > 0).any()) and bool((source > 0).any())
        ff = None
        if not has_lights:
            clock.skip("form_factors", "no light in the scene")
        elif not bounces:
            clock.skip("form_factors", "no surface reflects light (albedo 0) or nothing is lit: no bounce to compute")
        elif cached is not None and cached["form_factors"] is not None:
            ff = dataclasses.replace(cached["form_factors"], rays=0)
            clock.skip("form_factors", f"taken from the cache {settings.cache}")
        else:
            with clock.stage("form_factors"):
                ff = formfactors.form_factors(pt, tx, scene, atlas, tracer, settings.rays("ff_rays"),
                                              settings.form_factors, rng_ff)
        if store and (cached is None or (cached["form_factors"] is None and ff is not None)):
            store.put("geometry", geometry_key, {"atlas": atlas, "texels": tx, "patches": pt, "form_factors": ff})
        if ff is None:
            q = len(pt)
            ff = FormFactors(matrix=sp.csr_matrix((q, q), dtype=np.float32), row_sums=np.zeros(q), rays=0, method="none")
            clock.skip("solve", clock.stages["form_factors"]["reason"])
            sol = Solution(radiosity=np.zeros_like(source), source=source, method="none", iterations=0,
                           history=[{"seconds": 0.0, "residual": 0.0, "unshot": 0.0}], residual=0.0,
                           error_bound=0.0, seconds=0.0)
        elif not relightable:
            solve_started = clock.elapsed()
            with clock.stage("solve"):
                sol = solve.solve(ff, pt.albedo, source, pt.area, settings.solver_tolerance, settings.solver_max_seconds)
        bases, bases_cached, direct_bases = None, False, None
        if relightable:  # each light and emissive material solved (and later denoised) apart: stages.relight
            weights = relight_stage.weights(scene.lights.intensity, dl.parts, emission)
            relight_key = cache_mod.relight_key(lighting_key, settings) if store else None
            bases = store.get("relight", relight_key) if store else None
            bases_cached = bases is not None
            if bases is None:
                direct_bases = relight_stage.direct_bases(dl.parts)
                bouncing = ff.method != "none"  # else zero radiosity per basis, and the solve stays skipped
                if bouncing:
                    solve_started = clock.elapsed()
                with clock.stage("solve") if bouncing else contextlib.nullcontext():
                    radiosity, summaries = relight_stage.solve_bases(ff, pt, tx, direct_bases, settings.solver_tolerance,
                                                                     settings.solver_max_seconds)
                bases = relight_stage.Bases(radiosity=radiosity, images=None, solutions=summaries)
            elif ff.method != "none":
                clock.skip("solve", f"--relightable: each light's solution taken from the cache {settings.cache} "
                                    "and recombined for the new intensities")
            sol = relight_stage.solution(bases, weights, source, bases_cached)
        if sol.error_bound > settings.solver_tolerance:
            warnings.append(f"solver stopped at error bound {sol.error_bound:.2e}, above the tolerance "
                            f"{settings.solver_tolerance:.1e}")
        reflected = sol.radiosity  # the system carries reflected light; emission is added back below
        sol = dataclasses.replace(sol, radiosity=reflected + pt.emission)
        with clock.stage("gather"):
            patch_indirect = np.asarray(ff.matrix.astype(np.float64) @ reflected)
            gathered = gather.gather(tx, pt, dl, reflected, scene.sky, patch_indirect, settings.patch_texels)
        gather_done = clock.elapsed()
        if not has_lights:
            clock.skip("gather", "no light in the scene: the lightmap is black")
    finally:
        tracer.close()

    with clock.stage("lightmap"):
        noise_samples = _noise_samples(scene, settings)
        filtered = None
        if bases is not None and settings.denoise_on:  # the bases denoised apart, summed for these intensities
            if bases.images is None:  # here, once the ray stages' data is gone: the denoiser's buffers are large
                bases = dataclasses.replace(bases, images=relight_stage.denoised_images(
                    tx, pt, atlas, dl, ff, direct_bases, bases.radiosity, scene.sky, settings.patch_texels,
                    relight_stage.direct_variances(dl), noise_samples))
            filtered = relight_stage.combine_images(weights, bases.images)
        maps = lightmap.lightmaps(tx, atlas, gathered.value, settings.lightmap_intensity, settings.denoise_on,
                                  pt.texel_region, filtered, gathered.std_error, noise_samples)
    if store and bases is not None and not bases_cached:
        store.put("relight", relight_key, bases)
    written = None
    try:
        with clock.stage("export"):
            written = export_stage.export(scene, atlas, maps, output, settings.lightmap_format, tx,
                                          settings.fallback_unlit)
        rep = _report(scene, atlas, tx, pt, ff, sol, gathered, maps, written, settings, clock, warnings, texel_rays,
                      solve_started, gather_done, input_path, report_path, memory, tracer,
                      None if bases is None else {"bases": len(bases.radiosity), "punctual_lights": len(scene.lights),
                                                  "emissive_materials": len(apart),
                                                  "from_cache": bases_cached,
                                                  "denoised_apart": bases.images is not None})
    except BaseException:
        # Interrupted (SIGINT, SIGTERM) or failed after the export: an output without its report is
        # a partial output too, so nothing of this bake stays.
        if written is not None:
            for p in [written["output"], written.get("fallback"), *written["exr"]]:
                if p:
                    Path(p).unlink(missing_ok=True)
            bin_file = Path(written["output"]).with_suffix(".bin")
            if Path(written["output"]).suffix.lower() == ".gltf":
                bin_file.unlink(missing_ok=True)
        raise
    return BakeResult(report=rep, report_path=report_path, scene=scene, atlas=atlas, texels=tx, patches=pt,
                      form_factors=ff, solution=sol, gathered=gathered, lightmaps=maps)


def _cluster_info(tracer) -> dict | None:
    """Where the ray blocks ran: None for this process, else the scheduler, its workers, the
    blocks sent and the worker processes ("host:pid") that ran them."""
    if tracer is None or tracer.cluster is None:
        return None
    info = tracer.cluster.scheduler_info()
    return {"scheduler": info.get("address"), "workers": len(info.get("workers", {})),
            "stages": ["form_factors", "gather"], "blocks": tracer.cluster_blocks,
            "processes": sorted(tracer.cluster_processes)}


def _report(scene, atlas, tx, pt, ff, sol, gathered, maps, written, settings, clock, warnings, texel_rays,
            solve_started, gather_done, input_path, report_path, memory, tracer=None, relightable_info=None) -> dict:
    """Assemble the report and write it (atomically)."""

    base = report_path.parent
    value = gathered.value[tx.valid]
    lum = value @ LUMINANCE
    se = gathered.std_error[tx.valid] @ LUMINANCE
    w = tx.area[tx.valid]
    mean_lum = float((w * lum).sum() / max(w.sum(), 1e-300))
    rel_rms_se = float(np.sqrt((w * se ** 2).sum() / max(w.sum(), 1e-300)) / mean_lum) if mean_lum > 0 else 0.0
    emitted = float((pt.area[:, None] * pt.emission).sum(0) @ LUMINANCE) * np.pi
    absorbed = float((pt.area[:, None] * (1 - pt.albedo) * sol.radiosity).sum(0) @ LUMINANCE) * np.pi
    rays = {"form_factors": int(ff.rays), "gather": int(gathered.rays["gather"]),
            "direct": int(gathered.rays["direct"]), "texels": int(texel_rays)}
    rays["total"] = int(sum(rays.values()))
    rep = {
        "input": str(input_path),
        "cluster": _cluster_info(tracer),
        "output": report.relative(written["output"], base),
        "fallback": report.relative(written["fallback"], base) if written["fallback"] else None,
        "lightmap_format": settings.lightmap_format,
        "lightmaps": [{"path": report.relative(p, base), "width": int(atlas.sizes[k][0]), "height": int(atlas.sizes[k][1])}
                      for k, p in enumerate(written["exr"])],
        "intensity": maps.intensity,
        "stages": clock.table(),
        "solver": {"method": sol.method, "iterations": sol.iterations, "tolerance": settings.solver_tolerance,
                   "residual": sol.residual, "error_bound": sol.error_bound, "seconds": sol.seconds,
                   "history": sol.history},
        "error": {"solver_error_bound": sol.error_bound,
                  "solver_residual": sol.residual,
                  "solver_unshot_fraction": sol.history[-1]["unshot"],
                  "solver_reached_at": solve_started + sol.seconds,
                  "solver_started_at": solve_started,
                  "gather_relative_rms_std_error": rel_rms_se,
                  "gather_reached_at": gather_done,
                  "note": "seconds are since the bake started. solver_error_bound bounds max|B - B*| / max|B*|; "
                          "solver_residual is max|r| / max|E|; solver_unshot_fraction is the unshot power over the "
                          "emitted-and-reflected source power; gather_relative_rms_std_error is the area-weighted "
                          "RMS of the per-texel Monte Carlo standard error (luminance) over the mean lightmap "
                          "luminance"},
        "rays": rays,
        "patches": len(pt),
        "texels": int(len(tx)),
        "texels_invalid": int((~tx.valid).sum()),
        "texels_pushed": int(tx.pushed),
        "triangles": scene.triangle_count,
        "atlases": atlas.count,
        "texels_per_metre": atlas.texels_per_metre,
        "form_factors": {"method": ff.method, "nonzeros": int(ff.matrix.nnz),
                         "row_sum_mean": float(ff.row_sums.mean()) if len(ff.row_sums) else 0.0},
        "energy": {"emitted": emitted, "absorbed": absorbed,
                   "note": "luminous power in scene units (pi x area x radiance); equal only for a closed scene"},
        "lightmap_mean_luminance": mean_lum,
        "left_out": scene.skipped,
        "work_left_out": _work_left_out(tx, pt, ff, sol, clock),
        "warnings": warnings,
        "settings": {k: v for k, v in vars(settings).items()},
        "seed": settings.seed,
        "denoised": settings.denoise_on,
        "relightable": relightable_info,
        "memory_estimate": {"bytes": memory["bytes"], "limit": memory["limit"], "terms": memory["terms"]},
    }
    rep["seconds_total"] = clock.elapsed()
    report.write(rep, report_path)
    return rep


def _work_left_out(tx, pt, ff, sol, clock) -> dict:
    """What the bake did not compute because it could not matter, counted."""
    q = len(pt)
    live = tx.sample_triangle >= 0
    has_origin = np.bincount(pt.texel_patch, weights=(tx.valid & live.any(1)).astype(float), minlength=q) > 0
    reached = np.zeros(q, bool)
    if ff.matrix.nnz:
        reached = np.bincount(ff.matrix.indices, minlength=q)[:q] > 0
    unlit = (sol.source.max(1) <= 0) if len(sol.source) else np.zeros(q, bool)
    return {
        "texels_inside_geometry": {"count": int((~tx.valid).sum()), "what": "no rays: filled by dilation"},
        "patches_without_origin": {"count": int((~has_origin).sum()), "what": "all their texels inside geometry: "
                                   "no form-factor rays cast from them"},
        "patches_zero_albedo": {"count": int((pt.albedo.max(1) <= 0).sum()), "what": "they reflect nothing: "
                                "the solver never shoots them"},
        "patches_no_ray_reaches": {"count": int((~reached & unlit).sum()) if ff.method != "none" else 0,
                                   "what": "no form-factor ray meets them and no direct light: radiosity 0, "
                                           "never touched by the solver"},
        "stages_skipped": {"count": sum(1 for v in clock.stages.values() if v["skipped"]),
                           "what": "see stages[].reason"},
    }


def _noise_samples(scene, settings: Settings) -> int:
    """The fewest samples a texel's standard error is estimated from (lightmap.noise_band): the
    gather rays, and the next-event samples where emitters or an environment map are sampled
    (punctual lights' shadow rays are not random)."""
    counts = [settings.rays("gather_rays")]
    if scene.environment is not None or bool((scene.materials.emission[scene.material] > 0).any()):
        counts.append(settings.rays("emitter_samples"))
    return min([n for n in counts if n > 0], default=0)


@dataclass(frozen=True)
class BakeResult:
    """The report (as written) and every stage's output, for tests and tools."""

    report: dict
    report_path: Path
    scene: object
    atlas: object
    texels: object
    patches: object
    form_factors: object
    solution: object
    gathered: object
    lightmaps: object

    def _instances_of(self, node: str, side: str) -> list:
        """Instances placed by the node named `node`: its front primitives, or (side "back") the
        back copies stages.sides made of them."""
        names = self.scene.instances.names
        return [i for i, n in enumerate(names) if f"node '{node}'" in n and n.endswith("(back)") == (side == "back")]

    def texels_of(self, node: str, side: str = "front") -> np.ndarray:
        """(k,) int rows of the valid texels on the primitives node `node` places (its back
        copies' with side="back"; empty where there is none)."""
        inst, tri = self.scene.instances, self.texels.triangle
        keep = np.zeros(len(tri), bool)
        for i in self._instances_of(node, side):
            first = inst.first_triangle[i]
            keep |= (tri >= first) & (tri < first + inst.triangle_count[i])
        return np.flatnonzero(keep & self.texels.valid)

    def patches_of(self, node: str) -> np.ndarray:
        """(k,) int rows of the patches whose first texel lies on node `node`'s front primitives."""
        inst = self.scene.instances
        tri = self.texels.triangle[np.unique(self.patches.texel_patch, return_index=True)[1]]
        keep = np.zeros(len(tri), bool)
        for i in self._instances_of(node, "front"):
            first = inst.first_triangle[i]
            keep |= (tri >= first) & (tri < first + inst.triangle_count[i])
        return np.flatnonzero(keep)


__all__ = ["bake", "default_output", "BakeError", "BakeResult"]

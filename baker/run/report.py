"""Stage report: everything timed and counted -> the report JSON (written atomically).

Keys read by outside tools (keep them): lightmaps [{path, width, height}], stages [{name, seconds,
skipped, reason}], solver {method, iterations, history [{seconds, residual, unshot}]}, rays
{form_factors, gather, direct, total}, patches, texels, seconds_total. Paths are relative to the
report's folder.
"""

from __future__ import annotations

import dataclasses
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.errors import raise_pending

STAGE_NAMES = ("load", "sides", "unwrap", "texels", "surface", "patches", "form_factors", "solve", "gather", "ao",
               "probes", "directional", "shadowmask", "lightmap", "seams", "export")


@dataclass(frozen=True)
class Progress:
    """What a progress line shows: the stage, how much of it is done of the total known so far
    (None at its start), seconds left in its pass (None until there is a rate), what is counted
    ('rays', or None: a fraction of 1)."""

    stage: str
    done: float | None = None
    total: float | None = None
    seconds_left: float | None = None
    unit: str | None = None


class StageClock:
    """Times stages; a stage may run in more than one span (gather's direct light runs before the
    solve, its final gather after): its seconds add up, and `spans` lists each [start, end]
    in seconds since the bake started."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.stages = {name: {"name": name, "seconds": 0.0, "skipped": False, "reason": None, "spans": []}
                       for name in STAGE_NAMES}
        self.listeners = []  # f(Progress) at each stage's start and as its passes go
        self.current = None
        self._passes = {}  # stage -> [done in its earlier passes, this pass's total, its start, done, unit]
        self._told = 0.0

    @contextmanager
    def stage(self, name: str):
        raise_pending()
        self.current = name
        self._notify(Progress(name))
        t = time.perf_counter()
        try:
            yield
        finally:
            end = time.perf_counter()
            self.stages[name]["seconds"] += end - t
            self.stages[name]["spans"].append([t - self.t0, end - self.t0])
        raise_pending()  # a signal whose exception was swallowed where it landed ends the bake here

    def progress(self, done: float, total: float, unit: str | None = None) -> None:
        """core.progress's listener during a bake: done of total in the running stage's pass. The
        stage's count runs on over its passes (the direct light's, then each gather round's), so
        it never goes back; the time left is the pass's, from its rate so far."""
        now = time.perf_counter()
        name = self.current
        p = self._passes.setdefault(name, [0.0, total, now, 0.0, unit])
        if done == 0.0:  # a new pass of the stage (or its next span): what the last did is behind it
            p[0] += p[3]
            p[1], p[2], p[3], p[4] = total, now, 0.0, unit
        p[3] = max(p[3], done)
        if 0 < done < total and now - self._told < 0.1:
            return  # ten lines a second are enough
        self._told = now
        left = (now - p[2]) * (total - done) / done if done > 0 else None
        self._notify(Progress(name, p[0] + p[3], p[0] + p[1], left, p[4]))

    def _notify(self, event) -> None:
        for f in self.listeners:
            f(event)

    def skip(self, name: str, reason: str) -> None:
        self.stages[name]["skipped"] = True
        self.stages[name]["reason"] = reason

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def table(self) -> list:
        return [dict(self.stages[n]) for n in STAGE_NAMES]


@dataclass(frozen=True)
class Report:
    """The report of one bake, key by key as the JSON has them (paths relative to the report's
    folder; seconds since the bake started).

    input, output, fallback: the files (fallback: the unlit copy, or None); cluster: where the
    ray blocks ran (None: this process); lightmap_format; lightmaps: [{path, width, height}] the
    EXR per atlas; intensity: the MOZ_lightmap intensity; stages: [{name, seconds, skipped,
    reason, spans}]; solver: {method, iterations, tolerance, residual, error_bound, seconds,
    history [{seconds, residual, unshot}]}; error: the solver's and the gather's errors and when
    each was reached, and (issue 30) propagated {median, p95, worst, probes, seconds, method,
    degrees_of_freedom, tolerance}: the radiosity's Monte Carlo error carried into the texels, as
    relative 95% half-widths; texel_half_width_total {median, p95, worst}: the gather's and the
    propagated together; not_monte_carlo: errors no half-width covers (draft's interpolation,
    contact texels); coverage_basis: what the figures mean; rays: {form_factors, gather, direct,
    texels, ao, probes, total}; patches, texels,
    texels_invalid, texels_pushed, triangles, atlases, texels_per_metre; form_factors: {method,
    nonzeros, row_sum_mean}; energy: {emitted, absorbed}; lightmap_mean_luminance; left_out: what
    the load left out and why; work_left_out: what was not computed because it could not matter;
    warnings; settings, seed, denoised; relightable: {bases, punctual_lights, emissive_materials,
    from_cache, denoised_apart} or None; memory_estimate: {bytes, limit, terms}; seams: {edges,
    points, mean_step_before, p95_before, mean_step_after, p95_after, mean_inside, p95_inside}: the
    relative steps across chart boundaries on smooth surfaces as bilinear filtering shows them,
    before and after stitching, and the lighting's own change over a texel inside (stages.seams),
    with --directional also directional {mean_step_before, p95_before, mean_step_after, p95_after}
    (the vectors' largest channel's absolute step), or None when no seam was stitched; adaptive:
    {target_error, rounds [{samples, texels, rays}],
    seconds, rays, max_samples, half_width {median, p95, worst, over_target}, stopped (why the rounds
    ended: target_met, denoiser, not_falling, not_paying, budget, max_samples), texels_stopped
    {reason: texels}, max_rays (the rays the rounds could cast; -1: no bound)} (stages.adaptive), or
    {target_error, skipped, half_width} when it did not run; ao: {distance, rays_per_texel, rays,
    texels, mean_open, min_open, max_std_error, channel} (stages.ao) or None without --ao; probes:
    {path, count, valid, spacing, dims, rays_per_probe, encoding} (stages.probes) or None;
    seconds_total; directional: {encoding, formula, cone_degrees, rays_per_texel, emitter_samples,
    rays, shadow_rays_reused (the direct light's shadow rays taken instead of cast again), texels,
    mean_length, median_std_error, p95_std_error} (stages.directional) or None, and
    each lightmaps entry's directional: the OUT_lightmapK_dir.exr path; each lightmaps entry's used:
    the share of the atlas's texels its triangles touch (stages.texels.used_share); texel_density:
    {median, p05, p95, units "texels per metre"}, per lightmapped triangle weighted by its world
    area (stages.texels.texel_density); objects: the glTF nodes placing a mesh whose lighting
    settings (issue 29: lightmap, static, cast_shadows, scale) are not the defaults, {node, index,
    and each setting that differs} (io.load.changed_objects); lights: per punctual light {name, mode
    (baked, indirect, shadowmask, realtime), mode_from (settings, light, node, default), channel (its
    shadowmask channel, None), fallback (why it did not get its mode, None)} (run.modes); shadowmask:
    {paths (OUT_shadowmaskK.png), lights [{name, channel, rays (cast by the stage), rays_reused (the
    direct light's same rays, taken: rays + rays_reused is one a sample facing the light), seconds,
    mean_visibility, lit_fraction, shadowed_fraction}], probes_occlusion} (stages.shadowmask) or
    None; rays.shadowmask is the sum of the lights' rays; layers (--layers):
    per light layer {name, lights, materials, other (it holds the sky, environment and emission not
    kept apart), files (its OUT_lightmapK_LAYER.exr)} (run.relightable.Layers) or None."""

    input: str
    cluster: dict | None
    output: str
    fallback: str | None
    lightmap_format: str
    lightmaps: list
    intensity: float
    stages: list
    solver: dict
    error: dict
    rays: dict
    patches: int
    texels: int
    texels_invalid: int
    texels_pushed: int
    triangles: int
    atlases: int
    texels_per_metre: float
    form_factors: dict
    energy: dict
    lightmap_mean_luminance: float
    left_out: list
    work_left_out: dict
    warnings: list
    settings: dict
    seed: int
    denoised: bool
    relightable: dict | None
    memory_estimate: dict
    seams: dict | None
    adaptive: dict
    ao: dict | None
    probes: dict | None
    seconds_total: float
    directional: dict | None = None
    texel_density: dict | None = None
    objects: list | None = None
    lights: list | None = None
    shadowmask: dict | None = None
    layers: list | None = None

    def as_dict(self) -> dict:
        """The JSON's dict (shallow: the keys' values as they are)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def relative(path: str | os.PathLike, base: str | os.PathLike) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve()).replace(os.sep, "/")


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    return x


def write(report: Report | dict, path: str | os.PathLike) -> None:
    """The report as JSON at path, atomically (a temporary file renamed into place)."""
    from lightbake.io.export import write_json
    if isinstance(report, Report):
        report = report.as_dict()
    write_json(_clean(report), path, indent=1)


def plot(report: dict, out: str | os.PathLike) -> None:
    """Error against run time of one bake: the solver's residual and unshot power after every
    step, the final error bound and the gather's standard error where each was reached, over the
    stages as bands. Seconds since the bake started; log scale for errors."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    err = report.get("error", {})
    t0 = err.get("solver_started_at", 0.0) or 0.0
    hist = report.get("solver", {}).get("history", [])
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    t = 0.0
    colours = plt.get_cmap("tab10")
    for i, s in enumerate(report.get("stages", [])):
        for a, b in s.get("spans", []):
            ax.axvspan(a, b, color=colours(i % 10), alpha=0.12, lw=0)
            if b - a > 0.02 * report.get("seconds_total", 1.0):
                ax.text((a + b) / 2, 1.02, s["name"], transform=ax.get_xaxis_transform(), ha="center",
                        va="bottom", fontsize=7, rotation=30)
            t = max(t, b)
    if hist:
        xs = [t0 + h["seconds"] for h in hist]
        res = [max(h["residual"], 1e-16) for h in hist]
        uns = [max(h["unshot"], 1e-16) for h in hist]
        ax.plot(xs, res, "-", label="solver residual max|r| / max|E|")
        ax.plot(xs, uns, "--", label="solver unshot power fraction")
    if err.get("solver_error_bound") is not None:
        ax.plot([err.get("solver_reached_at", t0)], [max(err["solver_error_bound"], 1e-16)], "o",
                label=f"solver error bound {err['solver_error_bound']:.1e}")
    if err.get("gather_relative_rms_std_error"):
        ax.plot([err.get("gather_reached_at", t)], [err["gather_relative_rms_std_error"]], "s",
                label=f"gather relative RMS std error {err['gather_relative_rms_std_error']:.1e}")
    ax.set_yscale("log")
    ax.set_xlabel("seconds since the bake started")
    ax.set_ylabel("relative error")
    ax.set_xlim(0, max(t, report.get("seconds_total", t)))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"{Path(report.get('input', '')).name}: error against run time", fontsize=10, pad=28)
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(f".{out.stem}.tmp{os.getpid()}{out.suffix}")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, out)


def _cluster_info(tracer) -> dict | None:
    """Where the ray blocks ran: None for this process, else the scheduler, its workers, the
    blocks sent and the worker processes ("host:pid") that ran them."""
    if tracer is None or tracer.cluster is None:
        return None
    info = tracer.cluster.scheduler_info()
    return {"scheduler": info.get("address"), "workers": len(info.get("workers", {})),
            "stages": [s for s in STAGE_NAMES if s in tracer.cluster_stages], "blocks": tracer.cluster_blocks,
            "processes": sorted(tracer.cluster_processes)}


def assemble(b, report_path: Path) -> Report:
    """The report of a finished bake, from its working state b (run.state.BakeState), paths
    relative to report_path's folder."""
    base = report_path.parent
    tx, pt, ff, sol, settings = b.texels, b.patches, b.form_factors, b.solved.solution, b.settings
    gathered, written, maps, clock = b.gathered.texel_light, b.outputs.written, b.maps, b.inputs.clock
    seen = tx.shown if tx.covered is None else tx.shown & ~tx.covered  # what one sees: not a gap's inside
    value = gathered.value[seen]
    lum = value @ LUMINANCE
    se = gathered.std_error[seen] @ LUMINANCE
    w = tx.area[seen]
    mean_lum = float((w * lum).sum() / max(w.sum(), 1e-300))
    rel_rms_se = float(np.sqrt((w * se ** 2).sum() / max(w.sum(), 1e-300)) / mean_lum) if mean_lum > 0 else 0.0
    emitted = float((pt.area[:, None] * pt.emission).sum(0) @ LUMINANCE) * np.pi
    absorbed = float((pt.area[:, None] * (1 - pt.albedo) * sol.radiosity).sum(0) @ LUMINANCE) * np.pi
    rays = {"form_factors": int(ff.rays), "gather": int(gathered.rays["gather"]),
            "direct": int(gathered.rays["direct"]), "texels": int(b.sampled.texel_rays),
            "ao": int(maps.ao.rays) if maps.ao is not None else 0,
            "probes": int(maps.probes.rays) if maps.probes is not None else 0,
            "directional": int(maps.directional.rays) if maps.directional is not None else 0,
            "shadowmask": int(maps.shadowmask.rays.sum()) if maps.shadowmask is not None else 0}
    rays["total"] = int(sum(rays.values()))
    from lightbake.io import load  # here: the report's module imports no stage at start-up
    from lightbake.stages import texels
    used = texels.used_share(tx, b.atlas.sizes)
    bases = b.solved.bases
    relightable = None if bases is None else {
        "bases": len(bases.radiosity), "punctual_lights": len(b.scene.lights),
        "emissive_materials": len(b.lighting.emissive_apart), "from_cache": b.solved.bases_from_cache,
        "denoised_apart": bases.images is not None}
    return Report(
        input=str(b.inputs.input_path),
        cluster=_cluster_info(b.tracer),
        output=relative(written["output"], base),
        fallback=relative(written["fallback"], base) if written["fallback"] else None,
        lightmap_format=settings.lightmap_format,
        lightmaps=[{"path": relative(p, base), "width": int(b.atlas.sizes[k][0]),
                    **({"error_map": relative(written["error_maps"][k], base)} if written.get("error_maps") else {}),
                    **({"directional": relative(written["directional"][k], base)} if written.get("directional") else {}),
                    **({"ktx2": relative(written["ktx2"][k], base)} if written.get("ktx2") else {}),
                    "height": int(b.atlas.sizes[k][1]), "used": used[k]} for k, p in enumerate(written["exr"])],
        intensity=b.outputs.lightmaps.intensity,
        stages=clock.table(),
        solver={"method": sol.method, "iterations": sol.iterations, "tolerance": settings.solver_tolerance,
                "residual": sol.residual, "error_bound": sol.error_bound, "seconds": sol.seconds,
                "history": sol.history},
        error={"solver_error_bound": sol.error_bound,
               "solver_residual": sol.residual,
               "solver_unshot_fraction": sol.history[-1]["unshot"],
               "solver_reached_at": b.solved.started_at + sol.seconds,
               "solver_started_at": b.solved.started_at,
               "gather_relative_rms_std_error": rel_rms_se,
               "texel_half_width": b.gathered.adaptive["half_width"],
               "gather_reached_at": b.gathered.done_at,
               **_error_with_propagated(b, seen),
               "note": "seconds are since the bake started. solver_error_bound bounds max|B - B*| / max|B*|; "
                       "solver_residual is max|r| / max|E|; solver_unshot_fraction is the unshot power over the "
                       "emitted-and-reflected source power; gather_relative_rms_std_error is the area-weighted "
                       "RMS of the per-texel Monte Carlo standard error (luminance) over the mean lightmap "
                       "luminance; texel_half_width is the distribution of each texel's relative 95% half-width "
                       "(luminance, against 5% of the mean where darker), the error --target-error sets: 95% of "
                       "the time a texel's value is within that fraction of its converged value (before "
                       "denoising, which moves it no further); both over the texels one sees (not inside gaps)"},
        rays=rays,
        patches=len(pt),
        texels=int(len(tx)),
        texels_invalid=int((~tx.valid).sum()),
        texels_pushed=int(tx.pushed),
        triangles=b.scene.triangle_count,
        atlases=b.atlas.count,
        texels_per_metre=b.atlas.texels_per_metre,
        form_factors={"method": ff.method, "nonzeros": int(ff.matrix.nnz),
                      "row_sum_mean": float(ff.row_sums.mean()) if len(ff.row_sums) else 0.0},
        energy={"emitted": emitted, "absorbed": absorbed,
                "note": "luminous power in scene units (pi x area x radiance); equal only for a closed scene"},
        lightmap_mean_luminance=mean_lum,
        left_out=b.scene.skipped,
        work_left_out=_work_left_out(tx, pt, ff, sol, clock),
        warnings=b.warnings,
        settings={k: (load.rules_as_json(v) if k == "object_rules" else v) for k, v in vars(settings).items()},
        seed=settings.seed,
        denoised=settings.denoise_on,
        relightable=relightable,
        memory_estimate={k: b.unwrapped.memory[k] for k in ("bytes", "limit", "terms")},
        seams=b.outputs.seams,
        adaptive=b.gathered.adaptive,
        ao=maps.ao.summary(tx) if maps.ao is not None else None,
        probes=None if maps.probes is None else {
            "path": relative(written["probes"], base), "count": int(len(maps.probes.valid)),
            "valid": int(maps.probes.valid.sum()), "spacing": maps.probes.spacing, "dims": list(maps.probes.dims),
            "rays_per_probe": maps.probes.rays_per_probe, "encoding": "sh9-irradiance"},
        seconds_total=clock.elapsed(),
        directional=maps.directional.summary(tx) if maps.directional is not None else None,
        texel_density=texels.texel_density(b.scene, b.atlas),
        objects=load.changed_objects(b.scene),
        lights=b.loaded.light_modes.report(),
        shadowmask=_shadowmask(b, written, base),
        layers=None if b.outputs.layers is None else b.outputs.layers.report(written["layers"],
                                                                             lambda p: relative(p, base)),
    )


def _shadowmask(b, written, base) -> dict | None:
    from lightbake.run import modes
    found = modes.report(b)
    return None if found is None else {"paths": [relative(p, base) for p in written["shadowmask"]], **found}


def _quantiles(h) -> dict:
    return {"median": float(np.median(h)) if len(h) else 0.0, "p95": float(np.percentile(h, 95)) if len(h) else 0.0,
            "worst": float(h.max(initial=0.0))}


def _error_with_propagated(b, seen) -> dict:
    """The error keys issue 30 added: propagated (the radiosity's own Monte Carlo error carried
    into each texel, as a relative 95% half-width alone), texel_half_width_total (the gather's and
    the propagated together: what a texel's error against the converged value is within, 95% of
    the time), not_monte_carlo (errors no half-width covers) and coverage_basis (what they mean)."""
    from lightbake.stages import gather
    from lightbake.stages import solve as solve_stage
    tx, g = b.texels, b.gathered
    lit = seen & (g.texel_light.value.max(1) > 0)
    k, prop = g.propagated.probes, g.propagated.per_texel
    total = g.half_width_total
    if total is None:
        total = gather.total_half_width(g.texel_light, prop, k, seen)
    alone = gather.total_half_width(g.texel_light, prop, k, seen, gather_error=False)
    dl = b.direct.direct_light if b.direct is not None else None
    draft = dl is not None and dl.hits.shape[1] == 0
    not_mc = {}
    if draft:
        not_mc["interpolation"] = ("draft: indirect light is interpolated from the patches; its interpolation "
                                   "error is not a Monte Carlo error and no half-width here covers it")
    if tx.mixed is not None and bool((tx.mixed & lit).any()):
        not_mc["contact_texels"] = {"count": int((tx.mixed & lit).sum()),
                                    "what": "texels straddling a contact or a gap's edge: their value mixes two "
                                            "sides, an error of the texel's footprint, not of sampling"}
    return {"propagated": {**_quantiles(alone[lit]), "probes": k, "seconds": g.propagated.seconds,
                           "method": "first-order propagation: (I - rho F)^-1 applied to random probes of the "
                                     "patch sources' Monte Carlo errors (direct light and form-factor rows)",
                           "degrees_of_freedom": k, "tolerance": solve_stage.PROBE_RTOL},
            "texel_half_width_total": _quantiles(total[lit]),
            "not_monte_carlo": not_mc,
            "coverage_basis": "texel_half_width_total is z sqrt(se^2 + (t_k/z)^2 p^2) / max(Y, 5% of the mean), "
                              "luminance, before denoising and seam stitching: se the gather's Monte Carlo "
                              "standard error (collapsed strata: pairs of neighbouring strata; pooled over the "
                              "texel's patch), p the propagated error of the radiosity the texel's rays look up "
                              "(first-order, k random probes: Student's t with k degrees of freedom); "
                              "texel_half_width (adaptive sampling's) leaves p out. Texels share patches, so "
                              "their errors are correlated: in a stiff closed room most of p is one shift of the "
                              "whole room, one draw a bake, and coverage is a property of seeds there, not of "
                              "texels. Measured coverage: docs/benchmarks.md (issue 30). "
                              "Errors in not_monte_carlo are not covered."}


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

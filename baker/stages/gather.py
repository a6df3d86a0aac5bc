"""Stage gather: the lightmap value of every texel, incident irradiance / pi (emission units).

value = punctual + emitted + indirect, each an average over the texel's sub-samples.
- punctual: KHR_lights_punctual lights by one shadow ray per light and sample. A point light of
  intensity I at distance d gives E = I cos(theta) / d^2; spots use the extension's recommended
  cone falloff, range the spec's recommended window (1 - (d/range)^4)^2 / d^2; directional lights
  E = I cos(theta).
- emitted: emissive triangles, by two estimators combined with the balance heuristic (Veach's
  multiple importance sampling): next-event estimation toward a point on an emitter chosen in
  proportion to power (area x luminance), and the cosine-weighted gather rays that happen to hit
  an emitter. Next-event estimation alone has unbounded variance where an emitter meets the
  receiver at an edge (cos cos / d^2); the gather rays take over there.
- indirect: the same gather rays; a ray that meets a patch front takes the patch's reflected
  radiosity R = B - Le. A ray that escapes takes the sky's radiance (--sky), counted as direct
  light, so that the sky is part of the solver's source and bounces.
The gather rays are cast once, before the solve (their emitter hits feed the solver's source),
and each ray's hit patch is kept (4 bytes a ray) so that the indirect term after the solve is a
lookup, not a second cast. Direct light's patch averages, times albedo, are the source of the
radiosity system, which carries only reflected light. In draft quality there is no final gather:
each texel interpolates the indirect irradiance (F R)_i of its chart's patches bilinearly over the
patch grid; a few cosine rays (as many as emitter samples) still go out, for the MIS estimate of
emitted light alone.
The standard error of the Monte Carlo parts comes from each texel's sample variance.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lightbake.core.data import DIRECTIONAL, SPOT, SPOT_BLENDER, SPOT_GLTF, Atlas, Gathered, Patches, Scene, Texels
from lightbake.rays import kernels
from lightbake.rays.sampling import stratified
from lightbake.rays.tracer import Tracer, block_streams, items_per_block
from lightbake.stages.patches import hit_table, patch_of_hits

log = logging.getLogger(__name__)
STAGE = "gather"
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
BLOCK_RAYS = 1 << 18  # rays in one block of texels (one block a thread at a time, one random stream)
# A block is worked on in pieces of at most PIECE_RAYS rays, so that the passes' arrays (about 200
# bytes a ray) stay within the caches and the allocator's reused memory: a whole block's were
# fresh pages each time, 30,000 page faults and 0.1 s of system time in the Cornell box's gather
# on two threads. The random numbers are drawn for the whole block first, in the order a block in
# one piece draws them, so pieces change no result.
PIECE_RAYS = 1 << 16


def punctual(scene: Scene, texels: Texels, tracer: Tracer, per_light: list | None = None) -> tuple[np.ndarray, int]:
    """(t, 3) float64 direct irradiance / pi from punctual lights per texel, and rays cast.
    per_light: a list to receive each light's (t, 3) sum over samples at unit intensity, from
    which `relight` makes the same result for other intensities and colours."""
    lights = scene.lights
    t = len(texels)
    out = np.zeros((t, 3))
    if len(lights) == 0 or t == 0:
        return out, 0
    live = texels.sample_triangle >= 0
    ti, si = np.nonzero(live)
    n_live = live.sum(1).astype(np.float64)
    p = texels.sample_position[ti, si]
    ns = texels.sample_normal[ti, si].astype(np.float64)
    ng = tracer.geometric_normals[texels.sample_triangle[ti, si]]
    origin = tracer.lift(p, ng)
    cast = 0
    for k in range(len(lights)):
        if lights.kind[k] == DIRECTIONAL:
            L = np.broadcast_to(-lights.direction[k], p.shape)
            dist = np.full(len(p), 1e30)
            falloff = np.ones(len(p))
        else:
            w = lights.position[k] - p
            d2 = np.einsum("ij,ij->i", w, w)
            dist = np.sqrt(d2)
            L = w / np.maximum(dist, 1e-300)[:, None]
            falloff = 1.0 / np.maximum(d2, 1e-300)
            if np.isfinite(lights.range[k]):
                falloff *= np.clip(1.0 - (dist / lights.range[k]) ** 4, 0.0, 1.0) ** 2
            if lights.kind[k] == SPOT:
                model = SPOT_GLTF if lights.spot_model is None else lights.spot_model[k]
                falloff *= spot_falloff(-np.einsum("ij,j->i", L, lights.direction[k]),
                                        lights.inner_cone[k], lights.outer_cone[k], model)
        cos_s = np.einsum("ij,ij->i", ns, L)
        cos_g = np.einsum("ij,ij->i", ng, L)
        lit = (cos_s > 0) & (cos_g > 0) & (falloff > 0)
        idx = np.flatnonzero(lit)
        e = np.zeros((len(p), 3))
        if len(idx):
            passed = tracer.transmittance(origin[idx], L[idx], dist[idx] - 2 * tracer.offset)
            cast += len(idx)
            e[idx] = (cos_s[idx] * falloff[idx] / np.pi)[:, None] * passed
        unit = np.stack([np.bincount(ti, weights=e[:, c], minlength=t) for c in range(3)], 1)
        if per_light is not None:
            per_light.append(unit)
        out += unit * lights.intensity[k][None, :]
    return out / np.maximum(n_live, 1)[:, None], cast


def relight(parts: dict, intensity: np.ndarray, emission: np.ndarray | None = None) -> np.ndarray:
    """Direct light (t, 3) for new punctual intensities (k, 3) and, where emissive materials were
    kept apart (`direct` with emissive_apart), new material emissions (materials' (n, 3)) from a
    Direct's parts, computed in the same order as `direct`, so that it equals a bake from scratch
    bit for bit."""
    unit = parts["punctual_unit"]
    out = np.zeros_like(parts["emitted"])
    for k in range(len(unit)):
        out += unit[k] * intensity[k][None, :]
    p = out / np.maximum(parts["n_live"], 1)[:, None]
    value = p + parts["emitted"] + parts["environment"] + parts["gathered"]
    for m, e in zip(parts.get("emissive_materials", ()), parts.get("emissive", ())):
        value = value + e * emission[m][None, :]
    return value


def relight_variance(parts: dict, emission: np.ndarray | None = None) -> np.ndarray:
    """The variance (t, 3) of `relight`'s Monte Carlo mean: the rest's plus, per emissive material
    kept apart, its own times its emission squared. Its samples are disjoint from the others'
    (a sample meets one emitter), so the covariances left out are negative: an upper bound."""
    if "emissive" not in parts:
        return parts["variance"]
    out = parts["variance_rest"]
    for m, v in zip(parts["emissive_materials"], parts["emissive_variance"]):
        out = out + v * (emission[m] ** 2)[None, :]
    return out


def emissive_bases(scene: Scene) -> np.ndarray:
    """Materials whose emission `direct` keeps apart (--relightable): emissive ones on triangles
    with area, at most MAX_EMISSIVE_BASES of them, the largest emitting areas first (not the
    brightest: which are kept apart must not change when only strengths do); the others stay in
    the rest. A material's light is its emission_weights times a fixed distribution: white, or its
    emissive texture. In material order."""
    emissive, area = emitting_materials(scene)
    if len(emissive) > MAX_EMISSIVE_BASES:
        emissive = np.sort(emissive[np.argsort(-area[emissive], kind="stable")[:MAX_EMISSIVE_BASES]])
    return emissive


def emitting_materials(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The materials that emit on triangles with area, and every material's triangle area (n,)."""
    front = scene.areas > 0
    area = np.bincount(scene.material[front], weights=scene.areas[front], minlength=len(scene.materials.emission))
    return np.flatnonzero((area > 0) & (scene.materials.emission.max(1) > 0)), area


MAX_EMISSIVE_BASES = 16  # each is a solve, a final gather and a denoising pass more on the first bake


def spot_falloff(cos_angle: np.ndarray, inner: float, outer: float, model: int = SPOT_GLTF) -> np.ndarray:
    """Spot attenuation at cos(angle off the axis).

    SPOT_GLTF: KHR_lights_punctual's recommendation, linear in cos between the outer cone (0) and
    the inner cone (1), squared. SPOT_BLENDER: what Cycles does with the spot Blender's exporter
    described (outer = size / 2, inner = outer (1 - blend)): cos(angle) times
    smoothstep(0, (1 - cos outer) blend, cos - cos outer), measured against Cycles in
    benchmarks/light_units.py."""
    co, ci = np.cos(outer), np.cos(inner)
    if model == SPOT_BLENDER:
        blend = 1.0 - inner / outer if outer > 0 else 0.0
        spread = (1.0 - co) * blend
        t = cos_angle - co
        x = np.clip(t / spread, 0.0, 1.0) if spread > 0 else (t > 0).astype(float)
        return np.where(t > 0, cos_angle * x * x * (3 - 2 * x), 0.0)
    scale = 1.0 / max(ci - co, 1e-4)
    x = np.clip((cos_angle - co) * scale, 0.0, 1.0)
    return x * x


def patch_average(patches: Patches, texels: Texels, per_texel: np.ndarray) -> np.ndarray:
    """Area-weighted mean over each patch's valid texels of a (t, 3) texel quantity."""
    w = np.where(texels.valid, texels.area, 0.0)
    q = len(patches)
    s = np.bincount(patches.texel_patch, weights=w, minlength=q)
    out = np.stack([np.bincount(patches.texel_patch, weights=w * per_texel[:, c], minlength=q) for c in range(3)], 1)
    return out / np.where(s > 0, s, 1.0)[:, None]


@dataclass(frozen=True)
class Direct:
    """Direct light per texel and the gather rays' hits, computed before the solve.

    value: (t, 3) float64 irradiance / pi from punctual lights and emitters; variance: (t, 3) of
    its Monte Carlo mean; hits: (t, G) int32 patch front met by each gather ray, MISS for a miss
    (sky), -1 for anything else (back face, no patch); rays: shadow and gather rays cast."""

    value: np.ndarray
    variance: np.ndarray
    hits: np.ndarray
    shadow_rays: int
    gather_rays: int
    parts: dict = None  # with keep_parts: what `relight` needs (per light at unit intensity, the rest)


MISS = -2
_NO_SKY = np.zeros(3)


def direct(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer, emitter_samples: int,
           gather_rays: int, rng: np.random.Generator, surface=None, keep_parts: bool = False,
           emissive_apart=()) -> Direct:
    """With gather_rays 0 (draft) as many cosine rays as emitter samples still go out, for the
    MIS estimate of emitted light only; their hits are not kept (draft interpolates indirect).
    emissive_apart (--relightable): materials (emissive_bases) whose light, at unit emission, is
    kept apart in the parts (next-event samples of its own, its emitters chosen by area,
    independent of any emission value), so that `relight` rescales it exactly."""
    apart = np.asarray(emissive_apart, np.int64)
    keep_parts = keep_parts or len(apart) > 0
    per_light = [] if keep_parts else None
    p, p_rays = punctual(scene, texels, tracer, per_light)
    if len(apart):
        rest = EmitterSampler(scene, surface, exclude=apart)
        units = [EmitterSampler(scene, surface, only=int(m)) for m in apart]
        lights = EmitterSampler.merged(rest, units)  # for the gather rays that meet emitters
    else:
        rest, units = EmitterSampler(scene, surface), []
        lights = rest
    env = scene.environment
    sky_on = env is not None or bool((np.asarray(scene.sky) > 0).any())
    if gather_rays > 0:
        cosine_rays = gather_rays
    elif sky_on:  # draft: the sky needs rays of its own
        cosine_rays = max(emitter_samples, 16)
    else:
        cosine_rays = emitter_samples if lights.total > 0 else 0
    e, e_var, e_rays = emitters(scene, texels, tracer, rest, emitter_samples, cosine_rays, rng)
    unit_nee = [emitters(scene, texels, tracer, u, emitter_samples, cosine_rays, rng) for u in units]
    s, s_var, s_rays = environment(scene, texels, tracer, env, emitter_samples, cosine_rays, rng)
    group = lights.group if len(apart) else None
    gm, gv, hits, g_rays = gather_rays_cast(scene, texels, patches, atlas, tracer, lights, emitter_samples,
                                            cosine_rays, rng, group, 1 + len(apart))
    g, g_var = gm[0], gv[0]  # the rest's: the sky, and emitters not kept apart
    if gather_rays == 0:
        hits = hits[:, :0]
    parts = None
    if keep_parts:
        live = texels.sample_triangle >= 0
        parts = {"punctual_unit": per_light, "n_live": live.sum(1).astype(np.float64), "emitted": e,
                 "environment": s, "gathered": g}
    if len(apart):
        parts.update(emissive_materials=apart, emissive=[u[0] + m for u, m in zip(unit_nee, gm[1:])],
                     emissive_variance=[u[1] + v for u, v in zip(unit_nee, gv[1:])],
                     variance_rest=e_var + s_var + g_var)
        emission = emission_weights(scene)
        return Direct(value=relight(parts, scene.lights.intensity, emission), variance=relight_variance(parts, emission),
                      hits=hits, shadow_rays=p_rays + e_rays + s_rays + sum(u[2] for u in unit_nee), gather_rays=g_rays,
                      parts=parts)
    return Direct(value=p + e + s + g, variance=e_var + s_var + g_var, hits=hits,
                  shadow_rays=p_rays + e_rays + s_rays, gather_rays=g_rays, parts=parts)


def environment(scene: Scene, texels: Texels, tracer: Tracer, env, samples: int, gather_rays: int,
                rng: np.random.Generator):
    """Next-event estimation toward an environment map (sky.Environment), directions drawn in
    proportion to its luminance, MIS-weighted against `gather_rays` cosine rays: mean (t, 3),
    variance of the mean (t, 3), rays cast. Nothing for a uniform sky or none."""
    t = len(texels)
    mean, var = np.zeros((t, 3)), np.zeros((t, 3))
    if env is None or samples == 0 or env.total <= 0:
        return mean, var, 0

    def block(item):
        rows, rng = item
        _, origin, ns, ng = _ray_origins(texels, tracer, samples, rows, rng.random((len(rows), samples)))
        u = stratified(len(rows), samples, rng)
        d, pdf = env.sample(u[:, 0], u[:, 1])
        cos_r = np.einsum("ij,ij->i", ns, d)
        ok = (cos_r > 0) & (np.einsum("ij,ij->i", ng, d) > 0) & (pdf > 0)
        idx = np.flatnonzero(ok)
        passed = tracer.transmittance(origin[idx], d[idx], np.full(len(idx), 1e30))
        weight = _mis_weight(pdf[idx], samples, cos_r[idx] / np.pi, gather_rays)
        contrib = np.zeros((len(d), 3))
        contrib[idx] = env.radiance(d[idx]) * passed * (weight * cos_r[idx] / (np.pi * pdf[idx]))[:, None]
        return rows, *_mean_var(contrib, samples), len(idx)

    cast = 0
    for rows, m, v, n in tracer.map_blocks(block, _block_streams(texels, samples, rng)):
        mean[rows], var[rows] = m, v
        cast += n
    return mean, var, cast


def gather(texels: Texels, patches: Patches, dl: Direct, reflected: np.ndarray, sky: np.ndarray,
           patch_irradiance: np.ndarray, patch_texels: int) -> Gathered:
    """Lightmap = direct + indirect. reflected: (q, 3) patch reflected radiosity B - Le;
    patch_irradiance: (q, 3) indirect irradiance / pi of each patch, (F R)_i, for draft."""
    t = len(texels)
    if dl.hits.shape[1] == 0:
        indirect = interpolate(patches, texels, patch_irradiance, patch_texels)
        ind_var = np.zeros((t, 3))
    else:
        # A miss (MISS) took the sky as direct light already (gather_rays_cast): it adds nothing.
        indirect, ind_var = np.empty((t, 3)), np.empty((t, 3))
        kernels.lookup_mean_and_var(dl.hits, np.ascontiguousarray(reflected, np.float64), indirect, ind_var)
    return Gathered(value=dl.value + indirect, direct=dl.value, indirect=indirect,
                    std_error=np.sqrt(dl.variance + ind_var),
                    rays={"direct": dl.shadow_rays, "gather": dl.gather_rays})


class EmitterSampler:
    """Emissive triangles chosen in proportion to power (area x luminance of their mean Le), a
    point uniformly inside; with emissive textures Le is evaluated at the point (`emission`)."""

    def __init__(self, scene: Scene, surface=None, only: int | None = None, exclude=()):
        """only: one material's triangles alone emit, at unit emission: white, or its emissive
        texture without emissiveFactor x strength (an emissive basis of `direct`'s emissive_apart);
        exclude: materials whose triangles do not emit here."""
        mats = scene.material
        textured = _textured_per_material(scene)
        self.unit = only is not None
        if only is not None:
            mine = mats == only
            self.le = np.repeat(mine.astype(np.float64)[:, None], 3, 1)
            self.surface = surface if surface is not None and textured[only] else None
            means = np.flatnonzero(mine) if self.surface is not None else []
        else:
            self.le = scene.materials.emission[mats].copy()
            keep = ~np.isin(mats, exclude) if len(exclude) else np.ones(len(mats), bool)
            self.le[~keep] = 0.0
            self.surface = surface if surface is not None and textured.any() else None
            means = np.flatnonzero(textured[mats] & keep) if self.surface is not None else []
        if len(means):  # the mean over each textured triangle, from 16 points
            g = (np.arange(4) + 0.5) / 4
            a, b = np.meshgrid(g, g)
            sa = np.sqrt(a.ravel())
            bary = np.stack([1 - sa, sa * (1 - b.ravel()), sa * b.ravel()], 1)
            for s in range(0, len(means), 1 << 16):
                t = means[s:s + (1 << 16)]
                self.le[t] = self.emission(np.repeat(t, 16), np.tile(bary, (len(t), 1))).reshape(len(t), 16, 3).mean(1)
        self.power = scene.areas * (self.le @ LUMINANCE)
        # Back copies of double-sided surfaces (stages.sides) are not sampled: their front is, on
        # both sides; a ray meeting a copy counts as meeting its front (`base`).
        self.base = np.arange(scene.triangle_count)
        if scene.front_triangles is not None and scene.front_triangles < scene.triangle_count:
            n0 = scene.front_triangles
            self.power[n0:] = 0.0
            self.base[n0:] = scene.twin[n0:]
        self.total = float(self.power.sum())
        self.cdf = np.cumsum(self.power) / self.total if self.total > 0 else None
        self.areas = scene.areas
        self.double_sided = scene.materials.double_sided[scene.material]

    def emission(self, tri, bary):
        """(m, 3) emitted radiance at points (tri, bary (m, 3)) of emissive triangles (for a unit
        basis, its emissive texture alone)."""
        if self.surface is None:
            return self.le[tri]
        if self.unit:
            return self.surface.emissive_texture(tri, bary)
        return self.surface.at(tri, bary)[1]

    @classmethod
    def merged(cls, rest: "EmitterSampler", units: list) -> "EmitterSampler":
        """For gather rays that meet emitters sampled in groups (the rest, then each unit basis, by
        its own next-event estimation): each triangle's power over its group's total, with total
        1, so that power / total / area is still the pdf of the sampling that competes with the
        ray (the MIS weights); le and `emission`, each group's; group (n,) int32, 0 for the rest,
        1 + k for units[k]."""
        out = object.__new__(_Groups)
        out.__dict__.update(rest.__dict__)
        out.samplers = [rest] + list(units)
        out.surface = next((g.surface for g in out.samplers if g.surface is not None), None)
        out.group = np.zeros(len(rest.le), np.int32)
        out.le = rest.le.copy()
        out.power = np.zeros(len(rest.le))
        for k, g in enumerate(out.samplers):
            if g.total <= 0:
                continue
            mine = g.power > 0
            out.power[mine] = g.power[mine] / g.total
            if k:
                emits = g.le.max(1) > 0
                out.le[emits] = g.le[emits]
                out.group[emits] = k
        out.total = 1.0 if (out.power > 0).any() else 0.0
        out.cdf = None  # not for next-event estimation
        return out


class _Groups(EmitterSampler):
    """EmitterSampler.merged: emission evaluated by each triangle's own group's sampler."""

    def emission(self, tri, bary):
        out = np.empty((len(tri), 3))
        of = self.group[tri]
        for k, g in enumerate(self.samplers):
            sel = np.flatnonzero(of == k)
            if len(sel):
                out[sel] = g.emission(tri[sel], bary[sel])
        return out


def _textured_per_material(scene: Scene) -> np.ndarray:
    """(n materials,) bool: the material has an emissive texture."""
    textured = _textured_emission(scene)
    return textured if len(textured) == len(scene.materials.emission) else np.zeros(len(scene.materials.emission), bool)


def emission_weights(scene: Scene) -> np.ndarray:
    """(n materials, 3) what scales each emissive basis (`direct`'s emissive_apart): the emission,
    or for a textured one emissiveFactor x strength (its basis is the texture alone)."""
    w = scene.materials.emission.copy()
    for m, mm in enumerate(scene.materials.maps or []):
        if mm.emissive is not None:
            w[m] = np.maximum(mm.emissive_factor, 0.0)
    return w


def _textured_emission(scene: Scene) -> np.ndarray:
    """(m,) bool: the material's emission varies over its surface (emissive texture)."""
    maps = scene.materials.maps or []
    return np.array([mm.emissive is not None for mm in maps] or [False], bool)


def _mis_weight(p_this, n_this, p_other, n_other):
    """Balance heuristic weight of a sample from the strategy with pdf p_this, n_this samples."""
    a = n_this * p_this
    b = n_other * p_other
    return np.where(a + b > 0, a / np.maximum(a + b, 1e-300), 0.0)


def _pieces(n_rows: int, per_texel: int):
    """(first, last) texel ranges of a block, of at most PIECE_RAYS rays each (at least a texel)."""
    step = max(PIECE_RAYS // max(per_texel, 1), 1)
    return [(a, min(a + step, n_rows)) for a in range(0, n_rows, step)]


def _ray_origins(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray, keys: np.ndarray):
    """Origins for `per_texel` rays from each texel in rows: each live slot takes an equal share of
    the rays, in a random order (keys: (len(rows), per_texel) uniform numbers) so that slot and
    direction stratum are independent (kernels.ray_origins). Returns texel (m,), lifted origin,
    shading and geometric normals (m, 3)."""
    m = len(rows) * per_texel
    texel = np.empty(m, np.int64)
    origin, ns, ng = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    kernels.ray_origins(np.ascontiguousarray(rows, np.int64), per_texel, keys,
                        texels.sample_triangle, texels.sample_position, texels.sample_normal,
                        tracer.geometric_normals, float(tracer.offset), texel, origin, ns, ng)
    return texel, origin, ns, ng


def _gather_rays(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray, keys: np.ndarray,
                 jitter: np.ndarray):
    """Stratified cosine-weighted rays, `per_texel` strata a texel, from _ray_origins' origins,
    mirrored above the geometric surface where the shading normal tilts them under it, in one
    compiled pass (kernels.gather_rays): origin, ns, d (m, 3) float64, and the same rays in
    Embree's frame, (origins, directions) (m, 3) float32, for Tracer.intersect's `local`. keys
    (len(rows), per_texel) and jitter (m, 2): uniform numbers (_ray_origins' keys, the strata's
    jitter)."""
    m = len(rows) * per_texel
    origin, ns, d = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    o_local, d_local = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32)
    kernels.gather_rays(np.ascontiguousarray(rows, np.int64), per_texel, keys, jitter, texels.sample_triangle,
                        texels.sample_position, texels.sample_normal, tracer.geometric_normals, float(tracer.offset),
                        tracer.centre, float(tracer.scale), origin, ns, d, o_local, d_local)
    return origin, ns, d, (o_local, d_local)


def _blocks(texels: Texels, per_texel: int):
    """Runs of valid texels of at most BLOCK_RAYS rays, at least 1024 texels each, in at least 8
    blocks where there are that many texels (two threads finish within about a block of each
    other). The split depends on the texels and rays alone, not on the thread count."""
    rows = np.flatnonzero(texels.valid)
    step = texels_per_block(len(rows), per_texel)
    for s in range(0, len(rows), step):
        yield rows[s:s + step]


def texels_per_block(t: int, per_texel: int) -> int:
    """Texels in one block of `per_texel` rays each (see _blocks)."""
    return items_per_block(t, per_texel, BLOCK_RAYS, 1024)


def _block_streams(texels: Texels, per_texel: int, rng: np.random.Generator) -> list:
    """The valid texels in blocks (_blocks), each with a random stream of its own (block_streams)."""
    return block_streams(list(_blocks(texels, per_texel)), rng)


def emitters(scene: Scene, texels: Texels, tracer: Tracer, lights: EmitterSampler, samples: int, gather_rays: int,
             rng: np.random.Generator):
    """Next-event estimation toward emitters, MIS-weighted against `gather_rays` cosine rays:
    mean (t, 3), variance of the mean (t, 3), rays cast."""
    t = len(texels)
    mean = np.zeros((t, 3))
    var = np.zeros((t, 3))
    if samples == 0 or lights.total <= 0:
        return mean, var, 0
    cdf = lights.cdf

    def block(item):
        rows, rng = item
        keys = rng.random((len(rows), samples))
        jitter = rng.random((len(rows) * samples, 2))
        mean, var = np.empty((len(rows), 3)), np.empty((len(rows), 3))
        cast = 0
        for a, b in _pieces(len(rows), samples):
            _, origin, ns, ng = _ray_origins(texels, tracer, samples, rows[a:b], keys[a:b])
            m = len(origin)
            L, d, bary, tri, factor = (np.empty((m, 3)), np.empty(m), np.empty((m, 3)), np.empty(m, np.int64),
                                       np.empty(m))
            kernels.emitter_samples(origin, ns, ng, jitter[a * samples:b * samples], samples, cdf, scene.positions,
                                    tracer.geometric_normals, lights.double_sided, lights.power, lights.total,
                                    lights.areas, float(tracer.offset), gather_rays, L, d, bary, tri, factor)
            idx = np.flatnonzero(factor > 0)
            passed = tracer.transmittance(origin[idx], L[idx], d[idx] - 4 * tracer.offset)
            cast += len(idx)
            contrib = np.zeros((m, 3))
            contrib[idx] = lights.emission(tri[idx], bary[idx]) * passed * factor[idx, None]
            mean[a:b], var[a:b] = _mean_var(contrib, samples)
        return rows, mean, var, cast

    cast = 0
    for rows, m, v, n in tracer.map_blocks(block, _block_streams(texels, samples, rng)):
        mean[rows], var[rows] = m, v
        cast += n
    return mean, var, cast


def gather_rays_cast(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer,
                     lights: EmitterSampler, emitter_samples: int, rays: int, rng: np.random.Generator,
                     group: np.ndarray | None = None, groups: int = 1):
    """Cosine-weighted gather rays: the MIS-weighted emission they hit (mean, variance of the mean:
    lists over the `groups` groups of emitters, (t, 3) each) and the patch each one meets (t, rays)
    int32. group: (n,) int, the group of each emissive triangle (EmitterSampler.merged), None for
    one group; the sky and environment count in group 0."""
    t = len(texels)
    mean = [np.zeros((t, 3)) for _ in range(groups)]
    var = [np.zeros((t, 3)) for _ in range(groups)]
    hits = np.full((t, rays), -1, np.int32)
    sky = np.asarray(scene.sky, np.float64)
    env = scene.environment
    if rays == 0:
        return mean, var, hits, 0
    pixels = hit_table(patches, texels)

    def block(item):
        # A closure over the stage's arrays alone (Tracer._map_on_cluster sends each to a cluster's
        # workers once): the pieces are worked on inline.
        rows, rng = item
        keys = rng.random((len(rows), rays))
        jitter = rng.random((len(rows) * rays, 2))
        stream = rng.integers(1 << 62)
        gm, gv = np.empty((groups, len(rows), 3)), np.empty((groups, len(rows), 3))
        met = np.empty((len(rows), rays), np.int32)
        for a, b in _pieces(len(rows), rays):
            origin, ns, d, local = _gather_rays(texels, tracer, rays, rows[a:b], keys[a:b], jitter[a * rays:b * rays])
            tri, uu, vv, dist, front = tracer.intersect(origin, d, stream=stream, local=local, first=a * rays)
            j = patch_of_hits(patches, texels, atlas, tri, uu, vv, tracer, (origin, d, dist), pixels)
            m = len(d)
            h, weight, contrib = np.empty(m, np.int32), np.empty(m), np.empty((m, 3))
            kernels.gather_hits(tri, front, dist, j, ns, d, lights.base, lights.power, lights.double_sided,
                                lights.areas, lights.total, tracer.geometric_normals, lights.le, rays, emitter_samples,
                                sky if env is None else _NO_SKY, MISS, h, weight, contrib)
            if lights.surface is not None:  # textured emission: Le at the hit point, not the triangle's mean
                k = np.flatnonzero(weight > 0)
                hit_bary = np.stack([1 - uu[k] - vv[k], uu[k], vv[k]], 1).astype(np.float64)
                contrib[k] = lights.emission(tri[k], hit_bary) * weight[k, None]
            # The sky is direct light (it feeds the solver's source, so it bounces): a ray that
            # escapes takes its radiance; an environment map's radiance is MIS-weighted against its
            # next-event samples.
            miss = np.flatnonzero(tri < 0) if env is not None and env.total > 0 else ()
            if len(miss):
                cos_r = np.maximum(np.einsum("ij,ij->i", ns[miss], d[miss]), 1e-12)
                radiance, pdf = env.radiance_and_pdf(d[miss])
                contrib[miss] += radiance * _mis_weight(cos_r / np.pi, rays, pdf, emitter_samples)[:, None]
            if group is None:
                of = np.zeros(m, np.int64)
            else:  # a miss brought the sky: the rest's
                of = np.where(tri >= 0, group[np.maximum(tri, 0)], 0).astype(np.int64)
            pm, pv = np.empty((groups, b - a, 3)), np.empty((groups, b - a, 3))
            kernels.grouped_mean_and_var(np.ascontiguousarray(contrib, np.float64), of, rays, pm, pv)
            gm[:, a:b], gv[:, a:b], met[a:b] = pm, pv, h.reshape(b - a, rays)
        return rows, list(zip(gm, gv)), met

    cast = 0
    for rows, mv, h in tracer.map_blocks(block, _block_streams(texels, rays, rng)):
        for k, (m, v) in enumerate(mv):
            mean[k][rows], var[k][rows] = m, v
        hits[rows] = h
        cast += h.size
    return mean, var, hits, cast


def _mean_var(contrib, per):
    """Per-texel mean and variance of the mean of `per` consecutive samples (rows of contrib)."""
    b = len(contrib) // per
    mean, var = np.empty((b, 3)), np.empty((b, 3))
    kernels.mean_and_var_of_mean(np.ascontiguousarray(contrib, np.float64), per, mean, var)
    return mean, var


def interpolate(patches: Patches, texels: Texels, patch_value: np.ndarray, patch_texels: int) -> np.ndarray:
    """(t, 3) bilinear interpolation of patch values (q, 3) over each atlas's patch grid (cells of
    patch_texels texels), using only the patches of the texel's own chart, with the weights
    renormalised over the cells present; a texel with no neighbour cell takes its own patch."""
    k = patch_texels
    q = len(patches)
    cells = int(max(patches.grid_x.max(initial=0), patches.grid_y.max(initial=0))) + 3
    # Neighbours of the texel's own visibility region (patches.texel_region), not just its chart:
    # a floor chart that runs under a thin wall must not interpolate across it.
    if patches.texel_region is not None:
        first = np.full(q, 0, np.int64)
        first[patches.texel_patch[::-1]] = np.arange(len(texels))[::-1]
        patch_group = patches.texel_region[first].astype(np.int64)
        texel_group = patches.texel_region.astype(np.int64)
    else:
        patch_group, texel_group = patches.chart.astype(np.int64), texels.chart.astype(np.int64)
    pkey = (patch_group * cells + patches.grid_y) * cells + patches.grid_x
    order = np.argsort(pkey)
    sorted_keys = pkey[order]
    fx = (texels.x + 0.5) / k - 0.5  # texel centre in patch-cell units, cell centres at integers
    fy = (texels.y + 0.5) / k - 0.5
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = fx - x0, fy - y0
    acc = np.zeros((len(texels), 3))
    wsum = np.zeros(len(texels))
    chart = texel_group
    for dx, dy, w in ((0, 0, (1 - ax) * (1 - ay)), (1, 0, ax * (1 - ay)), (0, 1, (1 - ax) * ay), (1, 1, ax * ay)):
        cx, cy = x0 + dx, y0 + dy
        key = (chart * cells + np.maximum(cy, 0)) * cells + np.maximum(cx, 0)
        pos = np.minimum(np.searchsorted(sorted_keys, key), q - 1)
        found = (cx >= 0) & (cy >= 0) & (sorted_keys[pos] == key)
        acc[found] += w[found, None] * patch_value[order[pos[found]]]
        wsum[found] += w[found]
    none = wsum <= 1e-12
    acc[none] = patch_value[patches.texel_patch[none]]
    wsum[none] = 1.0
    return acc / wsum[:, None]

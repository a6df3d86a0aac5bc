"""Stage direct light (the first part of the gather): what reaches every texel straight from a
light, before the solve, whose source it is.

- punctual: KHR_lights_punctual lights by one shadow ray per light and sample. A point light of
  intensity I at distance d gives E = I cos(theta) / d^2; spots use the extension's recommended
  cone falloff (or Cycles' model, for Blender's files), range the spec's recommended window
  (1 - (d/range)^4)^2 / d^2; directional lights E = I cos(theta).
- emitted: emissive triangles, by two estimators combined with the balance heuristic (Veach's
  multiple importance sampling): next-event estimation toward a point on an emitter chosen in
  proportion to power (area x luminance), and the cosine-weighted gather rays that happen to hit
  an emitter (stages.gather_rays). Next-event estimation alone has unbounded variance where an
  emitter meets the receiver at an edge (cos cos / d^2); the gather rays take over there.
- the sky: a ray that escapes takes the sky's radiance (--sky), counted as direct light, so that
  the sky is part of the solver's source and bounces; an environment map is also sampled by
  next-event estimation, MIS-weighted against the gather rays.
Direct light's patch averages, times albedo, are the source of the radiosity system, which
carries only reflected light. With --relightable (or --cache) the parts are kept apart per
light at unit intensity (DirectParts), so that `relight` makes the same sum for new intensities.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import DIRECTIONAL, SPOT, SPOT_BLENDER, SPOT_GLTF, Atlas, Patches, Scene, Texels
from lightbake.rays import kernels
from lightbake.rays.sampling import stratified
from lightbake.rays.tracer import Tracer
from lightbake.stages.gather_rays import SecondBounce, gather_rays_cast, mean_var, mis_weight, pieces, ray_origins, texel_streams

STAGE = "gather"


def punctual(scene: Scene, texels: Texels, tracer: Tracer, per_light: list | None = None) -> tuple[np.ndarray, int]:
    """(t, 3) float64 direct irradiance / pi from punctual lights per texel, and rays cast.
    per_light: a list to receive each light's (t, 3) sum over samples at unit intensity, from
    which `relight` makes the same result for other intensities and colours."""
    out, cast, _ = punctual_keeping(scene, texels, tracer, per_light)
    return out, cast


def punctual_keeping(scene: Scene, texels: Texels, tracer: Tracer, per_light: list | None = None,
                     keep_rays_of=()) -> tuple[np.ndarray, int, "KeptShadowRays | None"]:
    """`punctual`, keeping the shadow rays it casts toward the lights keep_rays_of (rows of
    scene.lights) for a later stage that casts the same rays (stages.shadowmask): (t, 3)
    irradiance / pi, rays cast, KeptShadowRays (None where keep_rays_of is empty)."""
    lights = scene.lights
    t = len(texels)
    out = np.zeros((t, 3))
    keep = sorted({int(k) for k in keep_rays_of})
    if len(lights) == 0 or t == 0:
        return out, 0, None
    n_live = (texels.sample_triangle >= 0).sum(1).astype(np.float64)
    ti, _, p, ns, ng, origin = punctual_samples(scene, texels, tracer)
    cast = 0
    kept_cast, kept_transmittance = [], []
    for k in range(len(lights)):
        e, _, idx, passed = _punctual_light(scene, k, p, ns, ng, origin, tracer)
        cast += len(idx)
        if k in keep:
            mask = np.zeros(len(p), bool)
            mask[idx] = True
            kept_cast.append(mask)
            kept_transmittance.append(passed)
        unit = np.stack([np.bincount(ti, weights=e[:, c], minlength=t) for c in range(3)], 1)
        if per_light is not None:
            per_light.append(unit)
        out += unit * lights.intensity[k][None, :]
    kept = KeptShadowRays(np.asarray(keep, np.int64), kept_cast, kept_transmittance) if keep else None
    return out / np.maximum(n_live, 1)[:, None], cast, kept


@dataclass(frozen=True)
class KeptShadowRays:
    """The shadow rays `punctual_keeping` cast toward some lights, kept for a later stage that
    casts the same rays: stages.shadowmask's ray from a sample is punctual's (the same samples,
    normals and lifted origins, punctual_samples; the same direction and length), so it takes
    the transmittance kept here where punctual cast and casts only the rest (samples facing the
    light outside a spot's cone or range, or with cos_s <= 0). Handed on in Direct, not cached
    (run.cache keeps DirectParts): a direct light from the cache has none, and the stage casts all.

    lights: (n,) int64 rows of Scene.lights (the scene punctual lit), ascending; cast: n (m,) bool
    arrays over punctual_samples' m live sub-samples (in their order), the samples whose shadow ray
    toward that light was cast (cos_s > 0, cos_g > 0 and falloff > 0: punctual_light); transmittance:
    n (c, 3) float64 arrays, Tracer.transmittance of those rays in sample order (c = cast.sum())."""

    lights: np.ndarray
    cast: list
    transmittance: list

    def select(self, rows) -> list:
        """Per row of Scene.lights in rows (e.g. the lights of a Lights.subset, in its order) the
        (cast, transmittance) kept for it, None where its rays were not kept."""
        where = {int(k): i for i, k in enumerate(self.lights)}
        return [None if int(r) not in where else (self.cast[where[int(r)]], self.transmittance[where[int(r)]])
                for r in rows]


def punctual_samples(scene: Scene, texels: Texels, tracer: Tracer):
    """The texels' live sub-samples as punctual() lights them: (ti, si) the texel and slot of each,
    p, ns, ng (m, 3) position and normals, origin (m, 3) lifted off the surface."""
    live = texels.sample_triangle >= 0
    ti, si = np.nonzero(live)
    p = texels.sample_position[ti, si]
    ns = texels.sample_normal[ti, si].astype(np.float64)
    ng = tracer.geometric_normals[texels.sample_triangle[ti, si]]
    return ti, si, p, ns, ng, tracer.lift(p, ng)


def punctual_light(scene: Scene, k: int, p: np.ndarray, ns: np.ndarray, ng: np.ndarray, origin: np.ndarray,
                   tracer: Tracer, taken: tuple | None = None):
    """Light k at unit intensity on points p (m, 3) with shading and geometric normals ns, ng and
    lifted origins: e (m, 3) irradiance / pi (after the shadow ray), L (m, 3) the unit direction
    toward the light, and the shadow rays cast (0 where taken, an earlier cast's (cast,
    transmittance) of the same rays, is given: _punctual_light)."""
    e, L, idx, _ = _punctual_light(scene, k, p, ns, ng, origin, tracer, taken)
    return e, L, 0 if taken is not None else len(idx)


def _punctual_light(scene: Scene, k: int, p: np.ndarray, ns: np.ndarray, ng: np.ndarray, origin: np.ndarray,
                    tracer: Tracer, taken: tuple | None = None):
    """punctual_light's e and L, and idx (c,) int64 the samples whose shadow ray was cast, passed
    (c, 3) float64 their transmittance. taken: (cast (m,) bool, transmittance (c, 3)) the same
    rays' results kept by an earlier punctual_keeping over the same samples (KeptShadowRays.select):
    they are taken, no ray is cast (ValueError where they are not these samples' rays)."""
    L, dist, falloff = toward_light(scene.lights, k, p)
    cos_s = np.einsum("ij,ij->i", ns, L)
    cos_g = np.einsum("ij,ij->i", ng, L)
    lit = (cos_s > 0) & (cos_g > 0) & (falloff > 0)
    idx = np.flatnonzero(lit)
    e = np.zeros((len(p), 3))
    passed = np.zeros((0, 3))
    if taken is not None:
        cast, passed = taken
        if len(cast) != len(p) or not np.array_equal(np.flatnonzero(cast), idx) or len(passed) != len(idx):
            raise ValueError(f"direct: light {k}'s kept shadow rays are not those of these {len(p)} samples")
    elif len(idx):
        passed = tracer.transmittance(origin[idx], L[idx], dist[idx] - 2 * tracer.offset)
    if len(idx):
        e[idx] = (cos_s[idx] * falloff[idx] / np.pi)[:, None] * passed
    return e, L, idx, passed


def toward_light(lights, k: int, p: np.ndarray) -> tuple:
    """Light k (core.data.Lights) seen from points p (m, 3): L (m, 3) the unit direction toward it,
    dist (m,) metres (1e30 for a directional light) and falloff (m,) its unit intensity's share:
    the inverse square of the distance, KHR_lights_punctual's range window and a spot's cone
    (spot_falloff). The one reading of a punctual light's geometry: punctual_light lights by it,
    the shadowmask stage casts along it, shadowmask_channels weighs lights by it."""
    if lights.kind[k] == DIRECTIONAL:
        return np.broadcast_to(-lights.direction[k], p.shape), np.full(len(p), 1e30), np.ones(len(p))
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
    return L, dist, falloff


@dataclass(frozen=True)
class DirectParts:
    """Direct light split so that new light colours and intensities recombine it exactly
    (`relight`, in the order `direct` sums it: the same bits as a bake from scratch).

    punctual_unit: list of k (t, 3) float64, each punctual light's sum over a texel's live
    samples at unit white intensity; n_live: (t,) float64 live samples per texel; emitted,
    environment, gathered: (t, 3) float64 the means of the next-event samples of emitters, of
    the environment and of the gather rays (emitters and sky) not kept apart.
    With emissive materials kept apart (--relightable): emissive_materials (m,) int64 their
    material indices, emissive and emissive_variance lists of m (t, 3) each one's light at unit
    emission and its variance, variance_rest (t, 3) the variance of the rest.
    variance, hits, second: the Direct's own, where the parts are kept in the cache (run.cache)."""

    punctual_unit: list
    n_live: np.ndarray
    emitted: np.ndarray
    environment: np.ndarray
    gathered: np.ndarray
    emissive_materials: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    emissive: list = ()
    emissive_variance: list = ()
    variance_rest: np.ndarray | None = None
    variance: np.ndarray | None = None
    hits: np.ndarray | None = None
    second: SecondBounce | None = None


def relight(parts: DirectParts, intensity: np.ndarray, emission: np.ndarray | None = None) -> np.ndarray:
    """Direct light (t, 3) for new punctual intensities (k, 3) and, where emissive materials were
    kept apart (`direct` with emissive_apart), new material emissions (materials' (n, 3)) from a
    Direct's parts, computed in the same order as `direct`, so that it equals a bake from scratch
    bit for bit."""
    unit = parts.punctual_unit
    out = np.zeros_like(parts.emitted)
    for k in range(len(unit)):
        out += unit[k] * intensity[k][None, :]
    p = out / np.maximum(parts.n_live, 1)[:, None]
    value = p + parts.emitted + parts.environment + parts.gathered
    for m, e in zip(parts.emissive_materials, parts.emissive):
        value = value + e * emission[m][None, :]
    return value


def relight_variance(parts: DirectParts, emission: np.ndarray | None = None) -> np.ndarray:
    """The variance (t, 3) of `relight`'s Monte Carlo mean: the rest's plus, per emissive material
    kept apart, its own times its emission squared. Its samples are disjoint from the others'
    (a sample meets one emitter), so the covariances left out are negative: an upper bound."""
    if parts.variance_rest is None:
        return parts.variance
    out = parts.variance_rest
    for m, v in zip(parts.emissive_materials, parts.emissive_variance):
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


@dataclass(frozen=True)
class Direct:
    """Direct light per texel and the gather rays' hits, computed before the solve.

    value: (t, 3) float64 irradiance / pi from punctual lights and emitters; variance: (t, 3) of
    its Monte Carlo mean; hits: (t, G) int32 patch front met by each gather ray, MISS for a miss
    (sky), -1 for anything else (back face, no patch), q + k for a hit whose light is
    second.reflected's row k (gather_rays.SecondBounce; q patches); rays: shadow and gather rays
    cast."""

    value: np.ndarray
    variance: np.ndarray
    hits: np.ndarray
    shadow_rays: int
    gather_rays: int
    parts: DirectParts | None = None  # with keep_parts: what `relight` needs
    second: SecondBounce | None = None
    punctual: np.ndarray | None = None  # (t, 3) the punctual lights' part of value (exact: no variance)
    cells: np.ndarray | None = None  # (t, G) uint8 each gather ray's place in its stratum (square G; gather_rays.Strata)
    kept_shadow_rays: KeptShadowRays | None = None  # with keep_rays_of: punctual's rays toward those lights


def direct(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer, emitter_samples: int,
           gather_rays: int, rng: np.random.Generator, surface=None, keep_parts: bool = False,
           emissive_apart=(), keep_rays_of=()) -> Direct:
    """With gather_rays 0 (draft) as many cosine rays as emitter samples still go out, for the
    MIS estimate of emitted light only; their hits are not kept (draft interpolates indirect).
    emissive_apart (--relightable): materials (emissive_bases) whose light, at unit emission, is
    kept apart in the parts (next-event samples of its own, its emitters chosen by area,
    independent of any emission value), so that `relight` rescales it exactly. The gather rays'
    first hits in gaps take a second bounce's light (gather_rays.SecondBounce). keep_rays_of:
    rows of scene.lights whose shadow rays are kept (Direct.kept_shadow_rays) for the shadowmask
    stage, which casts the same rays."""
    apart = np.asarray(emissive_apart, np.int64)
    keep_parts = keep_parts or len(apart) > 0
    per_light = [] if keep_parts else None
    p, p_rays, kept = punctual_keeping(scene, texels, tracer, per_light, keep_rays_of)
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
    square = round(cosine_rays ** 0.5) ** 2 == cosine_rays  # the rays' strata a grid (adaptive refines them)
    cells = np.zeros((len(texels), cosine_rays), np.uint8) if gather_rays > 0 and square else None
    gm, gv, hits, g_rays, second = gather_rays_cast(scene, texels, patches, atlas, tracer, lights, emitter_samples,
                                                    cosine_rays, rng, group, 1 + len(apart),
                                                    second=gather_rays > 0, cells_out=cells)
    g, g_var = gm[0], gv[0]  # the rest's: the sky, and emitters not kept apart
    if gather_rays == 0:
        hits = hits[:, :0]
    parts = None
    if keep_parts:
        live = texels.sample_triangle >= 0
        parts = DirectParts(punctual_unit=per_light, n_live=live.sum(1).astype(np.float64), emitted=e,
                            environment=s, gathered=g)
    if len(apart):
        parts = dataclasses.replace(parts, emissive_materials=apart,
                                    emissive=[u[0] + m for u, m in zip(unit_nee, gm[1:])],
                                    emissive_variance=[u[1] + v for u, v in zip(unit_nee, gv[1:])],
                                    variance_rest=e_var + s_var + g_var)
        emission = emission_weights(scene)
        second = None if second is None else second.relit(emission, apart)
        return Direct(value=relight(parts, scene.lights.intensity, emission), variance=relight_variance(parts, emission),
                      hits=hits, shadow_rays=p_rays + e_rays + s_rays + sum(u[2] for u in unit_nee), gather_rays=g_rays,
                      parts=parts, second=second, punctual=p, kept_shadow_rays=kept)
    return Direct(value=p + e + s + g, variance=e_var + s_var + g_var, hits=hits,
                  shadow_rays=p_rays + e_rays + s_rays, gather_rays=g_rays, parts=parts, second=second, punctual=p,
                  cells=cells, kept_shadow_rays=kept)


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
        keys = rng.random((len(rows), samples))
        contrib, _, _, n = environment_next_event(texels, tracer, env, rows, keys, stratified(len(rows), samples, rng),
                                                  samples, gather_rays)
        return rows, *mean_var(contrib, samples), n

    cast = 0
    streams = texel_streams(texels, samples, rng)
    for rows, m, v, n in tracer.map_blocks(block, streams, [len(b) * samples for b, _ in streams]):
        mean[rows], var[rows] = m, v
        cast += n
    return mean, var, cast


def environment_next_event(texels: Texels, tracer: Tracer, env, rows: np.ndarray, keys: np.ndarray, u: np.ndarray,
                           samples: int, rays: int):
    """`samples` next-event directions toward an environment map from each texel in rows (the
    texels' origins by keys, the directions by the map's pdf at the uniform points u (m, 2)),
    MIS-weighted against `rays` cosine rays, a shadow ray each: contrib (m, 3) each sample's E/pi
    x samples, ns and d (m, 3) the shading normal and the direction, shadow rays cast."""
    _, origin, ns, ng = ray_origins(texels, tracer, samples, rows, keys)
    d, pdf = env.sample(u[:, 0], u[:, 1])
    cos_r = np.empty(len(d))  # the cosine rays' density x pi: the integrand both estimators share
    kernels.mirrored_cosines(ns, ng, d, cos_r)
    idx = np.flatnonzero((cos_r > 0) & (np.einsum("ij,ij->i", ng, d) > 0) & (pdf > 0))
    passed = tracer.transmittance(origin[idx], d[idx], np.full(len(idx), 1e30))
    weight = mis_weight(pdf[idx], samples, cos_r[idx] / np.pi, rays)
    contrib = np.zeros((len(d), 3))
    contrib[idx] = env.radiance(d[idx]) * passed * (weight * cos_r[idx] / (np.pi * pdf[idx]))[:, None]
    return contrib, ns, d, len(idx)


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


def next_event(scene: Scene, texels: Texels, tracer: Tracer, lights: EmitterSampler, rows: np.ndarray,
               keys: np.ndarray, jitter: np.ndarray, samples: int, rays: int):
    """`samples` next-event samples toward emitters from each texel in rows (the texels' origins
    by keys, the points by jitter), MIS-weighted against `rays` cosine rays, a shadow ray each:
    contrib (m, 3) each sample's E/pi x samples (0 where the point is hidden or behind), ns and
    L (m, 3) the shading normal and unit direction toward the point, shadow rays cast."""
    _, origin, ns, ng = ray_origins(texels, tracer, samples, rows, keys)
    m = len(origin)
    L, d, bary, tri, factor = (np.empty((m, 3)), np.empty(m), np.empty((m, 3)), np.empty(m, np.int64), np.empty(m))
    kernels.emitter_samples(origin, ns, ng, jitter, samples, lights.cdf, scene.positions, tracer.geometric_normals,
                            lights.double_sided, lights.power, lights.total, lights.areas, float(tracer.offset), rays,
                            L, d, bary, tri, factor)
    idx = np.flatnonzero(factor > 0)
    passed = tracer.transmittance(origin[idx], L[idx], d[idx] - 4 * tracer.offset)
    contrib = np.zeros((m, 3))
    contrib[idx] = lights.emission(tri[idx], bary[idx]) * passed * factor[idx, None]
    return contrib, ns, L, len(idx)


def emitters(scene: Scene, texels: Texels, tracer: Tracer, lights: EmitterSampler, samples: int, gather_rays: int,
             rng: np.random.Generator):
    """Next-event estimation toward emitters, MIS-weighted against `gather_rays` cosine rays:
    mean (t, 3), variance of the mean (t, 3), rays cast."""
    t = len(texels)
    mean = np.zeros((t, 3))
    var = np.zeros((t, 3))
    if samples == 0 or lights.total <= 0:
        return mean, var, 0

    def block(item):
        rows, rng = item
        keys = rng.random((len(rows), samples))
        jitter = rng.random((len(rows) * samples, 2))
        mean, var = np.empty((len(rows), 3)), np.empty((len(rows), 3))
        cast = 0
        for a, b in pieces(len(rows), samples):
            contrib, _, _, n = next_event(scene, texels, tracer, lights, rows[a:b], keys[a:b],
                                          jitter[a * samples:b * samples], samples, gather_rays)
            cast += n
            mean[a:b], var[a:b] = mean_var(contrib, samples)
        return rows, mean, var, cast

    cast = 0
    streams = texel_streams(texels, samples, rng)
    for rows, m, v, n in tracer.map_blocks(block, streams, [len(b) * samples for b, _ in streams]):
        mean[rows], var[rows] = m, v
        cast += n
    return mean, var, cast

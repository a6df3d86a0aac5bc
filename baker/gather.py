"""Stage gather: the lightmap value of every texel, incident irradiance / pi (emission units).

value = punctual + emitters + indirect, each an average over the texel's sub-samples:
- punctual: KHR_lights_punctual lights by one shadow ray per light and sample. A point light of
  intensity I at distance d gives E = I cos(theta) / d^2; spots add glTF's smooth cone falloff
  (KHR_lights_punctual: smoothstep-free linear interpolation in cos between outer and inner angle,
  squared), range windows by the spec's recommended (1 - (d/range)^4)^2 clamp; directional
  lights E = I cos(theta).
- emitters: next-event estimation toward emissive triangles, chosen in proportion to power
  (area x luminance), uniform points on them, one shadow ray each:
  E/pi ~ Le cos_r cos_e A / (pi d^2 p).
- indirect: a final gather of cosine-weighted rays; a ray that meets a patch front takes the
  patch's reflected radiosity B - Le (the emitted part came from the emitter estimate), a miss
  takes the sky radiance.
Direct light (punctual and emitters) is computed before the solve: its patch averages, times
albedo, are the source of the radiosity system, which then carries only reflected light
R = B - Le. In draft quality no gather rays are cast: each texel interpolates the indirect
irradiance (F R)_i of the patches around it bilinearly over the patch grid, within its chart.
The standard error of the Monte Carlo parts comes from the sample variance of each texel.
"""

from __future__ import annotations

import logging

import numpy as np

from .data import DIRECTIONAL, SPOT, Atlas, Gathered, Patches, Scene, Texels
from .patches import patch_of_hits
from .raycast import Tracer, cosine_directions, stratified

log = logging.getLogger(__name__)
STAGE = "gather"
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
BLOCK_RAYS = 1 << 20


def punctual(scene: Scene, texels: Texels, tracer: Tracer) -> tuple[np.ndarray, int]:
    """(t, 3) float64 direct irradiance / pi from punctual lights per texel, and rays cast."""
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
                falloff *= spot_falloff(-np.einsum("ij,j->i", L, lights.direction[k]),
                                        lights.inner_cone[k], lights.outer_cone[k])
        cos_s = np.einsum("ij,ij->i", ns, L)
        cos_g = np.einsum("ij,ij->i", ng, L)
        lit = (cos_s > 0) & (cos_g > 0) & (falloff > 0)
        idx = np.flatnonzero(lit)
        if len(idx):
            blocked = tracer.occluded(origin[idx], L[idx], dist[idx] - 2 * tracer.offset)
            cast += len(idx)
            idx = idx[~blocked]
        e = np.zeros(len(p))
        e[idx] = cos_s[idx] * falloff[idx] / np.pi
        out += np.bincount(ti, weights=e, minlength=t)[:, None] * lights.intensity[k][None, :]
    return out / np.maximum(n_live, 1)[:, None], cast


def spot_falloff(cos_angle: np.ndarray, inner: float, outer: float) -> np.ndarray:
    """KHR_lights_punctual's recommended spot attenuation: linear in cos between the outer cone
    (0) and the inner cone (1), squared for a smooth edge."""
    co, ci = np.cos(outer), np.cos(inner)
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


def direct(scene: Scene, texels: Texels, tracer: Tracer, emitter_samples: int, rng: np.random.Generator):
    """Direct light per texel, before the solve: punctual lights plus emitters by next-event
    estimation. Returns (value (t, 3), variance of the mean (t, 3), rays cast)."""
    p, p_rays = punctual(scene, texels, tracer)
    e, e_var, e_rays = emitters(scene, texels, tracer, emitter_samples, rng)
    return p + e, e_var, p_rays + e_rays


def gather(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, reflected: np.ndarray, direct_value: np.ndarray,
           direct_var: np.ndarray, direct_rays: int, patch_irradiance: np.ndarray, tracer: Tracer, gather_rays: int,
           rng: np.random.Generator, patch_texels: int) -> Gathered:
    """Lightmap = direct + indirect. reflected: (q, 3) patch reflected radiosity B - Le;
    patch_irradiance: (q, 3) indirect irradiance / pi of each patch, (F R)_i, used for draft."""
    t = len(texels)
    if gather_rays == 0:
        indirect = interpolate(patches, texels, patch_irradiance, patch_texels)
        ind_var = np.zeros((t, 3))
        g_rays = 0
    else:
        indirect, ind_var, g_rays = final_gather(scene, texels, patches, atlas, reflected, tracer, gather_rays, rng)
    return Gathered(value=direct_value + indirect, direct=direct_value, indirect=indirect,
                    std_error=np.sqrt(direct_var + ind_var), rays={"direct": direct_rays, "gather": g_rays})


def _ray_origins(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray):
    """Origins for `per_texel` rays from each texel in rows: the k-th ray uses live slot k mod n."""
    live = texels.sample_triangle[rows] >= 0
    n_live = live.sum(1)
    k = np.tile(np.arange(per_texel), len(rows))
    texel = np.repeat(rows, per_texel)
    pick = k % np.repeat(np.maximum(n_live, 1), per_texel)
    slot = np.argmax(np.cumsum(live, 1)[np.repeat(np.arange(len(rows)), per_texel)] > pick[:, None], axis=1)
    p = texels.sample_position[texel, slot]
    ns = texels.sample_normal[texel, slot].astype(np.float64)
    ng = tracer.geometric_normals[texels.sample_triangle[texel, slot]]
    return texel, tracer.lift(p, ng), ns, ng


def _blocks(texels: Texels, per_texel: int):
    rows = np.flatnonzero(texels.valid)
    step = max(1, BLOCK_RAYS // max(per_texel, 1))
    for s in range(0, len(rows), step):
        yield rows[s:s + step]


def emitters(scene: Scene, texels: Texels, tracer: Tracer, samples: int, rng: np.random.Generator):
    """Direct irradiance / pi from emissive triangles by next-event estimation: mean (t, 3),
    variance of the mean (t, 3), rays cast."""
    t = len(texels)
    mean = np.zeros((t, 3))
    var = np.zeros((t, 3))
    le = scene.materials.emission[scene.material]
    power = scene.areas * (le @ LUMINANCE)
    if samples == 0 or power.sum() <= 0:
        return mean, var, 0
    cdf = np.cumsum(power)
    cdf /= cdf[-1]
    cast = 0
    for rows in _blocks(texels, samples):
        texel, origin, ns, ng = _ray_origins(texels, tracer, samples, rows)
        u = stratified(len(rows), samples, rng)
        tri = np.minimum(np.searchsorted(cdf, u[:, 0], side="right"), len(cdf) - 1)
        # Reuse the stratum's position inside the chosen triangle's cdf interval as a fresh number.
        lo = np.where(tri > 0, cdf[np.maximum(tri - 1, 0)], 0.0)
        a = np.clip((u[:, 0] - lo) / np.maximum(cdf[tri] - lo, 1e-300), 0, 1)
        b = u[:, 1]
        sa = np.sqrt(a)
        bary = np.stack([1 - sa, sa * (1 - b), sa * b], 1)
        y = np.einsum("ik,ikj->ij", bary, scene.positions[tri])
        w = y - origin
        d2 = np.einsum("ij,ij->i", w, w)
        d = np.sqrt(d2)
        L = w / np.maximum(d, 1e-300)[:, None]
        cos_r = np.einsum("ij,ij->i", ns, L)
        cos_e = -np.einsum("ij,ij->i", tracer.geometric_normals[tri], L)
        ds = scene.materials.double_sided[scene.material[tri]]
        cos_e = np.where(ds, np.abs(cos_e), cos_e)
        ok = (cos_r > 0) & (cos_e > 0) & (np.einsum("ij,ij->i", ng, L) > 0) & (d > 4 * tracer.offset)
        idx = np.flatnonzero(ok)
        blocked = tracer.occluded(origin[idx], L[idx], d[idx] - 4 * tracer.offset)
        cast += len(idx)
        idx = idx[~blocked]
        pdf = power[tri[idx]] / power.sum() / scene.areas[tri[idx]]
        contrib = np.zeros((len(w), 3))
        contrib[idx] = le[tri[idx]] * (cos_r[idx] * cos_e[idx] / (np.pi * d2[idx] * pdf))[:, None]
        m, v = _mean_var(texel, contrib, rows, samples)
        mean[rows], var[rows] = m, v
    return mean, var, cast


def final_gather(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, reflected: np.ndarray, tracer: Tracer,
                 rays: int, rng: np.random.Generator):
    """Indirect irradiance / pi from the patches' reflected radiosity: mean, variance, rays."""
    t = len(texels)
    mean = np.zeros((t, 3))
    var = np.zeros((t, 3))
    if rays == 0:
        return mean, var, 0
    cast = 0
    for rows in _blocks(texels, rays):
        texel, origin, ns, ng = _ray_origins(texels, tracer, rays, rows)
        u = stratified(len(rows), rays, rng)
        d = cosine_directions(ns, u[:, 0], u[:, 1])
        below = np.einsum("ij,ij->i", d, ng) <= 0  # shading normal tilted the ray under the surface
        d[below] -= 2 * np.einsum("ij,ij->i", d[below], ng[below])[:, None] * ng[below]
        tri, uu, vv, _, front = tracer.intersect(origin, d)
        cast += len(d)
        j = patch_of_hits(patches, texels, atlas, tri, uu, vv)
        contrib = np.zeros((len(d), 3))
        hit = front & (j >= 0)
        contrib[hit] = reflected[j[hit]]
        contrib[tri < 0] = scene.sky
        m, v = _mean_var(texel, contrib, rows, rays)
        mean[rows], var[rows] = m, v
    return mean, var, cast


def _mean_var(texel, contrib, rows, per):
    """Per-texel mean and variance of the mean of `per` consecutive samples per row."""
    c = contrib.reshape(len(rows), per, 3)
    m = c.mean(1)
    v = c.var(1, ddof=1) / per if per > 1 else np.zeros_like(m)
    return m, v


def interpolate(patches: Patches, texels: Texels, patch_value: np.ndarray, patch_texels: int) -> np.ndarray:
    """(t, 3) bilinear interpolation of patch values (q, 3) over each atlas's patch grid (cells of
    patch_texels texels), using only the patches of the texel's own chart, with the weights
    renormalised over the cells present; a texel with no neighbour cell takes its own patch."""
    k = patch_texels
    q = len(patches)
    cells = int(max(patches.grid_x.max(initial=0), patches.grid_y.max(initial=0))) + 3
    pkey = (patches.chart.astype(np.int64) * cells + patches.grid_y) * cells + patches.grid_x
    order = np.argsort(pkey)
    sorted_keys = pkey[order]
    fx = (texels.x + 0.5) / k - 0.5  # texel centre in patch-cell units, cell centres at integers
    fy = (texels.y + 0.5) / k - 0.5
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = fx - x0, fy - y0
    acc = np.zeros((len(texels), 3))
    wsum = np.zeros(len(texels))
    chart = texels.chart.astype(np.int64)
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

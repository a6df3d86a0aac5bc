"""The light arriving along rays in a baked scene, for the stages that look at it after the
gather (probes, directional): the sky where a ray escapes, albedo x the gathered lightmap where
it meets a surface's front (bilinear in the lightmap image, which lights the hit with every
bounce the bake found), nothing where it meets a back. An emitter's own light counts in full, or
weighted by the balance heuristic against next-event samples toward emitters (the caller's, by
direct.EmitterSampler: the small bright lamps that rays alone miss).
"""

from __future__ import annotations

import numpy as np

from lightbake.core.data import Atlas, Patches, Scene
from lightbake.io.images import bilinear, dilate
from lightbake.rays.tracer import Tracer
from lightbake.stages import lightmap


def lit_images(texels, atlas: Atlas, value: np.ndarray) -> list:
    """Per atlas the (H, W, 3) lightmap image of `value` (t, 3), dilated, for `radiance`."""
    imgs, cov, _ = lightmap.images(texels, atlas, value)
    return [dilate(i, c) for i, c in zip(imgs, cov)]


def radiance(scene: Scene, patches: Patches, atlas: Atlas, tracer: Tracer, images: list, origin: np.ndarray,
             d: np.ndarray, lights=None, samples: int = 0, density=None, sky_samples: int = 0):
    """(m, 3) radiance arriving at origin (m, 3) from unit directions d (m, 3), and the share of
    the rays that met a back. With lights (a direct.EmitterSampler), the emitted light a ray meets
    is weighted by the balance heuristic: density (scalar or (m,)) is the rays' own count x pdf
    in solid angle, against `samples` next-event points' count x pdf; without, it counts in full.
    Likewise an environment map's light where a ray escapes, against `sky_samples` next-event
    directions drawn by the map's own pdf (0: in full)."""
    tri, u, v, dist, front = tracer.intersect(origin, d)
    out = np.zeros((len(d), 3))
    miss = tri < 0
    if miss.any():
        env = scene.environment
        if env is None:
            out[miss] = np.asarray(scene.sky, float)
        else:
            sky, pdf = env.radiance_and_pdf(d[miss])
            if sky_samples:
                own = density if np.ndim(density) == 0 else np.asarray(density)[miss]
                sky = sky * (own / np.maximum(own + sky_samples * pdf, 1e-300))[:, None]
            out[miss] = sky
    hit = np.flatnonzero(~miss & front)
    if len(hit):
        t = tri[hit]
        j = patches.triangle_patch[t]
        uv = ((1 - u[hit] - v[hit])[:, None] * atlas.uv[t, 0] + u[hit, None] * atlas.uv[t, 1]
              + v[hit, None] * atlas.uv[t, 2]).astype(np.float64)
        lit = np.zeros((len(hit), 3))
        for a in np.unique(atlas.atlas[t]):
            if a < 0:
                continue
            m = atlas.atlas[t] == a
            lit[m] = bilinear(images[a], uv[m])
        ok = j >= 0
        out[hit[ok]] = patches.albedo[j[ok]] * lit[ok]
        if lights is None:
            out[hit[ok]] += patches.emission[j[ok]]
        else:
            base = lights.base[t]
            emits = np.flatnonzero(lights.power[base] > 0)
            if len(emits):
                b = base[emits]
                cos_l = np.abs(np.einsum("ij,ij->i", tracer.geometric_normals[t[emits]], d[hit[emits]]))
                pdf = lights.power[b] / lights.total / lights.areas[b] * dist[hit[emits]] ** 2 / np.maximum(cos_l, 1e-12)
                own = density if np.ndim(density) == 0 else np.asarray(density)[hit[emits]]
                weight = own / (own + samples * pdf)
                out[hit[emits]] += lights.le[b] * weight[:, None]
    back = float((~miss & ~front).mean()) if len(d) else 0.0
    return out, back


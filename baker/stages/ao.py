"""Stage ao (`--ao DISTANCE`): each texel's ambient occlusion, the fraction of its cosine-weighted
hemisphere left open within DISTANCE metres, for the glTF's core occlusionTexture (io.export).

A texel casts RAYS[quality] stratified cosine-weighted rays from its sample points, the gather's
own (stages.gather_rays: the same origins, lifted off the surface, and directions mirrored above
the geometric surface where the shading normal tilts them under it), each as long as DISTANCE;
its value is the share that meet nothing (1: open; on an endless floor beside an endless wall,
1 - (arccos(a) - a sqrt(1 - a^2)) / pi at a = x / DISTANCE from the wall, 0.5 at its foot). Every
surface occludes, whatever its material (alpha cut-outs and BLEND glass included): occlusion is
geometry. The images are the atlases' (lightmap.images, dilated), values in [0, 1].

The lightmap already holds this occlusion for the baked lights (it is the gather's visibility);
the occlusionTexture is for what the lightmap does not light: an engine's own ambient and image
based light, and dynamic objects' contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightbake.core.data import Atlas, Texels
from lightbake.io.images import dilate
from lightbake.rays.tracer import Tracer
from lightbake.stages import lightmap
from lightbake.stages.gather_rays import cosine_rays, pieces, texel_streams

STAGE = "ao"
RAYS = {"draft": 64, "medium": 256, "high": 1024}  # rays a texel


@dataclass(frozen=True)
class Occlusion:
    """open: (t,) each texel's open fraction (1 where a texel casts no ray: invalid ones);
    std_error: (t,) its standard error (binomial, from the rays' hits); images: per atlas
    (H, W) float32 in [0, 1], dilated; distance in metres; rays a texel; rays cast."""

    open: np.ndarray
    std_error: np.ndarray
    images: list
    distance: float
    rays_per_texel: int
    rays: int

    def summary(self, texels: Texels) -> dict:
        """The report's ao entry."""
        shown = texels.shown & texels.valid
        v = self.open[shown]
        return {"distance": self.distance, "rays_per_texel": self.rays_per_texel, "rays": self.rays,
                "texels": int(shown.sum()), "mean_open": float(v.mean()) if len(v) else 1.0,
                "min_open": float(v.min()) if len(v) else 1.0,
                "max_std_error": float(self.std_error[shown].max()) if len(v) else 0.0,
                "channel": "R of each lightmapped material's occlusionTexture, on TEXCOORD_1 (G and B the same)"}


def occlusion(texels: Texels, atlas: Atlas, tracer: Tracer, distance: float, rays: int,
              rng: np.random.Generator) -> Occlusion:
    """Every valid texel's open fraction within `distance` metres, from `rays` rays each, in
    blocks with random streams of their own (the same numbers whatever the thread count)."""
    t = len(texels)
    open_ = np.ones(t)
    se = np.zeros(t)

    def block(item):
        rows, stream = item
        keys = stream.random((len(rows), rays))
        jitter = stream.random((len(rows) * rays, 2))
        free = np.empty(len(rows))
        for a, b in pieces(len(rows), rays):
            origin, _, d, _ = cosine_rays(texels, tracer, rays, rows[a:b], keys[a:b], jitter[a * rays:b * rays])
            hit = tracer.occluded(origin, d, np.full(len(d), float(distance)))
            free[a:b] = 1.0 - hit.reshape(b - a, rays).mean(1)
        return rows, free

    streams = texel_streams(texels, rays, rng)
    for rows, free in tracer.map_blocks(block, streams, [len(b) * rays for b, _ in streams]):
        open_[rows] = free
        se[rows] = np.sqrt(np.maximum(free * (1.0 - free), 0.0) / max(rays - 1, 1))
    cast = int(texels.valid.sum()) * rays
    imgs, cov, charts = lightmap.images(texels, atlas, np.repeat(open_[:, None], 3, 1))
    images = [np.clip(dilate(i, c, ch, ow)[..., 0], 0.0, 1.0).astype(np.float32)
              for i, c, ch, ow in zip(imgs, cov, charts, lightmap.owners(texels, atlas))]
    return Occlusion(open=open_, std_error=se, images=images, distance=float(distance), rays_per_texel=rays,
                     rays=cast)


"""Run the bake's stages one by one on a file, for tests that look at a stage's output."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.rays.tracer import Tracer
from lightbake.stages import formfactors, patches, texels, unwrap


@dataclass
class Run:
    scene: object
    atlas: object
    texels: object
    patches: object
    tracer: object
    ff: object = None

    def patch_instance(self):
        """(q,) instance of each patch (of its first texel's triangle)."""
        first = np.unique(self.patches.texel_patch, return_index=True)[1]
        return self.scene.instance[self.texels.triangle[first]]


def run(path, settings: Settings | None = None, ff_rays: int | None = None, method: str = "montecarlo", seed: int = 0):
    settings = settings or Settings()
    rng = np.random.default_rng(seed)
    scene = load.load(path)
    atlas = unwrap.unwrap(scene, settings)
    tracer = Tracer(scene, settings.threads)
    tx = texels.texels(scene, atlas, tracer, rng)
    pt = patches.patches(tx, scene, atlas, settings.patch_texels, tracer)
    r = Run(scene, atlas, tx, pt, tracer)
    if ff_rays:
        r.ff = formfactors.form_factors(pt, tx, scene, atlas, tracer, ff_rays, method, rng)
    return r


def rays_from_surfaces(scene, count: int, seed: int = 0):
    """count random points on a Scene's triangles (area-uniform per triangle pick), their geometric
    normals and cosine-weighted directions: (triangle, points, normals, directions)."""
    from lightbake.rays.sampling import cosine_directions
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, scene.triangle_count, count)
    b = rng.dirichlet([1, 1, 1], count)
    pts = np.einsum("ik,ikj->ij", b, scene.positions[tri])
    n = scene.geometric_normals[tri].astype(np.float64)
    return tri, pts, n, cosine_directions(n, rng.random(count), rng.random(count))

"""Run the bake's stages one by one on a file, for tests that look at a stage's output."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baker import formfactors, load, patches, texels, unwrap
from baker.raycast import Tracer
from baker.settings import Settings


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

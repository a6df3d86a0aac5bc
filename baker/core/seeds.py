"""Every random stream of a bake, from one numpy SeedSequence(seed), spawned once.

The root's children are the ray stages' streams (texels, form factors, gather), which each split
again into one stream per block of rays (rays.tracer.block_streams), so a block's numbers do not
depend on which thread or machine casts it. The sides stage draws from the root's own stream,
and the tracer's counter-based choices (a ray passing a BLEND surface) hash the root's entropy:
these are the numbers bakes have always drawn, so the same input and seed keep their bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Seeds:
    """sides, texels, form_factors, gather, adaptive, ao: the stages' generators; tracer: the
    32-bit key of the tracer's hash (rays.tracer._uniform). ao and probes are the root's fifth and
    sixth children, spawned after the first four, which they leave as they were; directional the
    seventh."""

    sides: np.random.Generator
    texels: np.random.Generator
    form_factors: np.random.Generator
    gather: np.random.Generator
    adaptive: np.random.Generator
    ao: np.random.Generator
    probes: np.random.Generator
    tracer: int
    directional: np.random.Generator = None

    @classmethod
    def of(cls, seed: int) -> "Seeds":
        root = np.random.SeedSequence(seed)
        texels, form_factors, gather, adaptive = (np.random.default_rng(s) for s in root.spawn(4))
        ao, probes = (np.random.default_rng(s) for s in root.spawn(2))
        directional = np.random.default_rng(root.spawn(1)[0])
        return cls(sides=np.random.default_rng(root), texels=texels, form_factors=form_factors, gather=gather,
                   adaptive=adaptive, ao=ao, probes=probes, tracer=int(root.entropy) & 0xFFFFFFFF,
                   directional=directional)

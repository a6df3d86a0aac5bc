"""What a bake gives back to its caller (run.bake.bake): the report and every stage's output."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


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
    ao: object = None  # stages.ao.Occlusion with --ao
    probes: object = None  # stages.probes.Probes with --probes
    directional: object = None  # stages.directional.Directional with --directional
    propagated_error: object = None  # (t,) the radiosity's error carried into each texel, luminance std error
    half_width_total: object = None  # (t,) each texel's relative 95% half-width with the propagated error (run.report)
    shadowmask: object = None  # stages.shadowmask.Shadowmask with shadowmask lights that got a channel
    layers: object = None  # run.relightable.Layers with --layers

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

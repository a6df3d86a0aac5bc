"""Stage gather: the lightmap value of every texel, incident irradiance / pi (emission units).

value = direct + indirect, each an average over the texel's sub-samples. Direct light (punctual
lights, emitters, the sky) and the gather rays were cast before the solve (stages.direct,
stages.gather_rays), each ray's hit patch kept; after the solve the indirect term is a lookup:
a ray that met a patch front takes the patch's reflected radiosity R = B - Le. In draft quality
there is no final gather: each texel interpolates the indirect irradiance (F R)_i of its chart's
patches bilinearly over the patch grid. The standard error of the Monte Carlo parts comes from
each texel's sample variance.
"""

from __future__ import annotations

import logging

import numpy as np

from lightbake.core.data import Gathered, Patches, Texels
from lightbake.rays import kernels
from lightbake.stages.direct import Direct

log = logging.getLogger(__name__)
STAGE = "gather"


def patch_average(patches: Patches, texels: Texels, per_texel: np.ndarray) -> np.ndarray:
    """Area-weighted mean over each patch's valid texels of a (t, 3) texel quantity."""
    w = np.where(texels.valid, texels.area, 0.0)
    q = len(patches)
    s = np.bincount(patches.texel_patch, weights=w, minlength=q)
    out = np.stack([np.bincount(patches.texel_patch, weights=w * per_texel[:, c], minlength=q) for c in range(3)], 1)
    return out / np.where(s > 0, s, 1.0)[:, None]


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
        # A first hit in a gap takes its second bounce's light (rows q.. of the table).
        table = reflected if dl.second is None else np.concatenate([reflected, dl.second.reflected(reflected)])
        indirect, ind_var = np.empty((t, 3)), np.empty((t, 3))
        kernels.lookup_mean_and_var(dl.hits, np.ascontiguousarray(table, np.float64), indirect, ind_var)
    return Gathered(value=dl.value + indirect, direct=dl.value, indirect=indirect,
                    std_error=np.sqrt(dl.variance + ind_var),
                    rays={"direct": dl.shadow_rays, "gather": dl.gather_rays})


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

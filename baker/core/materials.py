"""What a material is at a point: its factors and textures (MaterialMaps, TextureRef), as load
reads them from glTF's metallic-roughness model and stages.surface evaluates them.

Textures are sampled bilinearly with the sampler's wrap modes (REPEAT, CLAMP_TO_EDGE,
MIRRORED_REPEAT) and KHR_texture_transform (offset, rotation, scale, texCoord) applied to uv.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REPEAT, CLAMP, MIRROR = 10497, 33071, 33648  # glTF sampler wrap modes
OPAQUE, MASK, BLEND = 0, 1, 2  # glTF alpha modes, in MaterialMaps.alpha_mode


@dataclass(frozen=True)
class TextureRef:
    """One textureInfo: image (H, W, 4): float32 values (linear RGB for colour maps, alpha as
    stored), or, with levels, the file's 8-bit values, read through levels (256, 4) float32
    (colour.levels); wrap_s, wrap_t: sampler wrap modes; tex_coord: 0 or 1; transform: (2, 3)
    float64 applied to (u, v, 1), or None."""

    image: np.ndarray
    wrap_s: int = REPEAT
    wrap_t: int = REPEAT
    tex_coord: int = 0
    transform: np.ndarray | None = None
    levels: np.ndarray | None = None

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """(m, 4) bilinear samples at uv (m, 2), glTF convention ((0, 0): the image's top-left)."""
        uv = np.asarray(uv, np.float64)
        if self.transform is not None:
            uv = uv @ self.transform[:, :2].T + self.transform[:, 2]
        h, w = self.image.shape[:2]
        x = uv[:, 0] * w - 0.5
        y = uv[:, 1] * h - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        xs = [_wrap(x0, w, self.wrap_s), _wrap(x0 + 1, w, self.wrap_s)]
        ys = [_wrap(y0, h, self.wrap_t), _wrap(y0 + 1, h, self.wrap_t)]
        img, table = self.image, self.levels

        def at(y, x):
            v = img[y, x]
            return v if table is None else table[v, np.arange(v.shape[-1])]
        return ((1 - fy) * ((1 - fx) * at(ys[0], xs[0]) + fx * at(ys[0], xs[1]))
                + fy * ((1 - fx) * at(ys[1], xs[0]) + fx * at(ys[1], xs[1])))


def _wrap(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    i = np.nan_to_num(i, nan=0.0, posinf=0.0, neginf=0.0).astype(np.int64)
    if mode == CLAMP:
        return np.clip(i, 0, n - 1)
    if mode == MIRROR:
        period = np.mod(i, 2 * n)
        return np.where(period < n, period, 2 * n - 1 - period)
    return np.mod(i, n)


@dataclass(frozen=True)
class MaterialMaps:
    """The per-point description of one material: factors and optional TextureRefs."""

    base_factor: np.ndarray  # (4,) linear RGBA
    emissive_factor: np.ndarray  # (3,) emissiveFactor x emissiveStrength
    metallic: float = 0.0
    base: TextureRef | None = None
    emissive: TextureRef | None = None
    metallic_roughness: TextureRef | None = None
    alpha_mode: int = OPAQUE
    alpha_cutoff: float = 0.5

    @property
    def varies(self) -> bool:
        return any(t is not None for t in (self.base, self.emissive, self.metallic_roughness))

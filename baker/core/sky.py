"""The sky: radiance arriving from infinitely far away, by direction (--sky FILE, or a glTF's
EXT_lights_image_based).

An environment is an equirectangular image of linear radiance (emission units), glTF's +Y up:
a direction d (world space, after the environment's rotation) has polar angle
theta = acos(d.y) from +Y and azimuth phi = atan2(d.x, -d.z), so the image centre looks
down -Z (glTF's forward), u = 0.5 + phi / (2 pi) runs with +X to the right and v = theta / pi from
the top row (+Y) to the bottom (-Y), the convention of Blender's and three.js' equirectangular
maps. Pixels are sampled in proportion to luminance x sin(theta) (the solid angle of a pixel
row), uniformly inside the pixel, so the pdf over solid angle is
p_pixel x W H / (2 pi^2 sin theta).
A uniform sky (--sky R,G,B) needs none of this: the cosine-weighted gather rays sample it ideally.
"""

from __future__ import annotations

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.errors import InputError
from lightbake.core.sh import basis
from lightbake.core.transforms import rotation_from_quaternion

STAGE = "load"


class Environment:
    """image: (H, W, 3) float64 linear radiance; world_from_env: (3, 3) rotation (None: identity)."""

    def __init__(self, image: np.ndarray, world_from_env: np.ndarray | None = None, name: str = "environment"):
        img = np.asarray(image, np.float64)[..., :3]
        if img.ndim != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise InputError(STAGE, f"{name}: not an image")
        if not np.isfinite(img).all():
            raise InputError(STAGE, f"{name}: the environment has non-finite pixels")
        self.image = np.maximum(img, 0.0)
        self.name = name
        self.h, self.w = img.shape[:2]
        self.rotation = np.eye(3) if world_from_env is None else np.asarray(world_from_env, np.float64)
        theta = (np.arange(self.h) + 0.5) / self.h * np.pi
        weight = (self.image @ LUMINANCE) * np.sin(theta)[:, None]
        total = weight.sum()
        self.total = float(total)
        self.p_pixel = (weight / total).ravel() if total > 0 else np.zeros(self.h * self.w)
        self.cdf = np.cumsum(self.p_pixel)

    def _pixel(self, d: np.ndarray):
        """Flat pixel index (m,) and polar angle theta (m,) of unit directions d (m, 3)."""
        e = d @ self.rotation  # env from world is the transpose
        theta = np.arccos(np.clip(e[:, 1], -1.0, 1.0))
        u = (0.5 + np.arctan2(e[:, 0], -e[:, 2]) / (2 * np.pi)) % 1.0
        x = np.minimum((u * self.w).astype(np.int64), self.w - 1)
        y = np.minimum((theta / np.pi * self.h).astype(np.int64), self.h - 1)
        return y * self.w + x, theta

    def _pdf(self, k, theta):
        return self.p_pixel[k] * self.w * self.h / (2 * np.pi ** 2 * np.maximum(np.sin(theta), 1e-12))

    def radiance(self, d: np.ndarray) -> np.ndarray:
        """(m, 3) radiance arriving from unit directions d (m, 3) (nearest pixel)."""
        return self.image.reshape(-1, 3)[self._pixel(d)[0]]

    def pdf(self, d: np.ndarray) -> np.ndarray:
        """(m,) solid-angle pdf of `sample` at unit directions d."""
        return self._pdf(*self._pixel(d))

    def radiance_and_pdf(self, d: np.ndarray):
        """radiance (m, 3) and pdf (m,) at unit directions d, from one pixel lookup."""
        k, theta = self._pixel(d)
        return self.image.reshape(-1, 3)[k], self._pdf(k, theta)

    def sample(self, u1: np.ndarray, u2: np.ndarray):
        """Directions (m, 3) and their solid-angle pdf (m,) from uniform numbers u1, u2 (m,)."""
        k = np.minimum(np.searchsorted(self.cdf, u1 * self.cdf[-1], side="right"), len(self.cdf) - 1)
        lo = np.where(k > 0, self.cdf[np.maximum(k - 1, 0)], 0.0)
        fx = np.clip((u1 * self.cdf[-1] - lo) / np.maximum(self.cdf[k] - lo, 1e-300), 0, 1)
        y, x = np.divmod(k, self.w)
        u = (x + fx) / self.w
        v = (y + u2) / self.h
        theta, phi = v * np.pi, (u - 0.5) * 2 * np.pi
        e = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], 1)
        return e @ self.rotation.T, self._pdf(k, theta)


# The cosine lobe's convolution weights per SH coefficient (core.sh's basis; Ramamoorthi and
# Hanrahan 2001).
_A = (np.pi, 2 * np.pi / 3, 2 * np.pi / 3, 2 * np.pi / 3, np.pi / 4, np.pi / 4, np.pi / 4, np.pi / 4, np.pi / 4)


def from_irradiance_sh(coefficients, intensity: float = 1.0, rotation=None, width: int = 64) -> Environment:
    """An Environment from EXT_lights_image_based's irradianceCoefficients (9 x 3, the irradiance
    E(n) = sum c_i Y_i(n)): radiance coefficients are c_i / A_l (the cosine lobe's convolution
    weights), evaluated on a width x width/2 equirectangular grid and clamped at 0."""
    c = np.asarray(coefficients, np.float64).reshape(9, 3)
    radiance_c = c / np.asarray(_A)[:, None]
    h = width // 2
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(width) + 0.5) / width
    theta, phi = np.meshgrid(v * np.pi, (u - 0.5) * 2 * np.pi, indexing="ij")
    e = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1).reshape(-1, 3)
    img = np.maximum(basis(e) @ radiance_c, 0.0).reshape(h, width, 3) * float(intensity)
    world = None if rotation is None else rotation_from_quaternion([float(v) for v in rotation])
    return Environment(img, world, "EXT_lights_image_based")

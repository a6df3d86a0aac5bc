"""Real spherical harmonics to L2 in three.js SphericalHarmonics3's order and normalisation: the
basis of lightbake's light probes (stages.probes writes them, the viewer draws with them) and of
EXT_lights_image_based's irradiance coefficients (core.sky)."""

from __future__ import annotations

import numpy as np


def basis(d: np.ndarray) -> np.ndarray:
    """(m, 9) real SH basis at unit directions d (m, 3): 0.282095; 0.488603 y, z, x; 1.092548 xy,
    yz; 0.315392 (3z^2 - 1); 1.092548 xz; 0.546274 (x^2 - y^2)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.full(len(d), 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                     1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)

"""The sRGB transfer functions (IEC 61966-2-1), in one place: baker works in linear colour and
encodes only where an 8-bit file is written or decoded."""

import numpy as np
from numba import njit

# Rec. 709 / sRGB luminance of linear RGB (ITU-R BT.709): what "brightness" means wherever baker
# weighs colours by one number (emitter power, errors, the sky's importance, the report).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


# The 256 values of an 8-bit channel, as stored and decoded from sRGB: 8-bit images are converted
# by table lookup, which gives each pixel the float64 value the formula gives it.
LEVELS = np.arange(256, dtype=np.float64) / 255.0
LEVELS_LINEAR = srgb_to_linear(LEVELS)


def levels(colour: bool) -> np.ndarray:
    """(256, 4) float32: what each 8-bit value of an RGBA texel means, per channel: RGB linear (from
    sRGB for a colour map), alpha as stored. An 8-bit texture stays 8-bit in memory (a quarter of
    float32) and is read through this table."""
    table = np.empty((256, 4), np.float32)
    table[:, :3] = (LEVELS_LINEAR if colour else LEVELS)[:, None]
    table[:, 3] = LEVELS
    return table


def mean_rgb8(rgba: np.ndarray, colour: bool) -> np.ndarray:
    """(3,) float64 mean RGB (linear for a colour map) of (H, W, 4) uint8 pixels, in one compiled
    pass. Bit for bit numpy's `rgb.reshape(-1, 3).mean(0)` of the float64 values, which sums along
    its strided axis pixel by pixel in order, as the loop does; through numpy a 4K texture took
    seconds and gigabytes of float64 temporaries."""
    sums = np.zeros(3)
    _sum_rgb8(np.ascontiguousarray(rgba, np.uint8).reshape(-1, rgba.shape[-1]), LEVELS_LINEAR if colour else LEVELS,
              sums)
    return sums / max(rgba.shape[0] * rgba.shape[1], 1)


@njit(nogil=True, cache=True, error_model="numpy")
def _sum_rgb8(rgba, rgb_levels, sums):
    for i in range(rgba.shape[0]):
        for k in range(3):
            sums[k] += rgb_levels[rgba[i, k]]

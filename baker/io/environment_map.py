"""Reading an equirectangular sky image (--sky FILE.exr|.hdr) into a core.sky.Environment."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lightbake.core.errors import InputError
from lightbake.core.sky import STAGE, Environment

MAX_PIXELS = 1 << 24

def read_environment(path: str | Path, scale: float = 1.0) -> Environment:
    """An equirectangular .exr or .hdr (any OpenImageIO reads) as an Environment."""
    import OpenImageIO as oiio
    path = Path(path)
    if not path.is_file():
        raise InputError(STAGE, f"{path}: no such sky file")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(STAGE, f"{path}: cannot read the sky image ({oiio.geterror()})")
    try:
        spec = inp.spec()
        if spec.width * spec.height > MAX_PIXELS:
            raise InputError(STAGE, f"{path}: {spec.width}x{spec.height} sky image is over {MAX_PIXELS} pixels")
        if spec.width < 2 * spec.height - 2 or spec.width > 2 * spec.height + 2:
            raise InputError(STAGE, f"{path}: {spec.width}x{spec.height} is not an equirectangular (2:1) image")
        pixels = inp.read_image(0, 0, 0, min(spec.nchannels, 3), oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise InputError(STAGE, f"{path}: cannot decode the sky image ({oiio.geterror()})")
    px = np.asarray(pixels, np.float64).reshape(spec.height, spec.width, -1)
    if px.shape[2] == 1:
        px = np.repeat(px, 3, 2)
    return Environment(px * scale, name=str(path))

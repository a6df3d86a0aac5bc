"""Reference screenshots of the baked Cornell box, and the metric they are compared by.

    python tests/viewer_refs.py      # rewrites tests/reference/*.png (commit them with a reason)

Metric: RMSE, in 8-bit sRGB levels, between the two images each averaged over 4 x 4 pixel
blocks. Block averaging keeps the metric blind to the per-pixel pattern of Monte Carlo noise (which
may change with a numpy or Embree version) yet it sees any change of colour, light level or
geometry larger than a few levels. Threshold: THRESHOLD levels.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "reference"
SIZE = (320, 180)
MODES = ("lit", "lightmap")
THRESHOLD = 4.0
SETTINGS = dict(quality="medium", resolution=128, seed=0)


def blocks(img: np.ndarray, k: int = 4) -> np.ndarray:
    h, w = (img.shape[0] // k) * k, (img.shape[1] // k) * k
    return img[:h, :w].astype(np.float64).reshape(h // k, k, w // k, k, -1).mean((1, 3))


def distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(((blocks(a) - blocks(b)) ** 2).mean()))


def bake_cornell(folder: Path) -> Path:
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    out = folder / "cornell.glb"
    bake(fixtures.CORNELL_BOX, out, Settings(**SETTINGS), folder / "report.json")
    return out


def main() -> int:
    from PIL import Image

    from lightbake.viewer.render import screenshot
    REFERENCE.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        glb = bake_cornell(Path(tmp))
        for mode in MODES:
            img = screenshot(glb, None, SIZE, None, 0.0, mode)
            Image.fromarray(img).save(REFERENCE / f"cornell_{mode}.png")
            print(REFERENCE / f"cornell_{mode}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

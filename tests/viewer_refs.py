"""Reference screenshots of the baked Cornell box, and the metric they are compared by.

    python tests/viewer_refs.py            # bakes, renders, prints each distance to the references
    python tests/viewer_refs.py --update   # the same, then rewrites tests/reference/cornell_*.png

Regenerate (--update, and commit the PNGs with a reason) only when the pictures change on
purpose (an atlas's packing, a stage's bytes); tests/test_viewer.py then checks the new ones
against the lightmap EXR times the albedo (test_references_show_the_exr_times_the_albedo), so a
regenerated reference is not its own only witness.

Metric: RMSE, in 8-bit sRGB levels, between the two images each averaged over 4 x 4 pixel
blocks, over the whole image (distance, at most THRESHOLD) and over each tile of TILE x TILE
blocks (worst_tile, at most TILE_THRESHOLD). Block averaging keeps the metric blind to the
per-pixel pattern of Monte Carlo noise (which changes with the seed, the atlas's packing, a numpy
or Embree version); the whole-image figure sees a change of light level or colour, the tiles a
local one (a shifted chart, a moved edge, a blurred region), which a whole-image mean dilutes.

Thresholds, from what noise gives: the same box baked with seeds 0, 1, 2 and at resolution 120
instead of 128 (another packing) is 0.54-0.68 levels from the references over the image, and
1.6-2.2 levels in its worst tile. THRESHOLD 1.5 (2.2x the first) fails the image brightened by
15% in linear light (3.7 levels lit, 4.8 lightmap); TILE_THRESHOLD 4 (1.8x the second) fails a
32-pixel square shifted by 3 pixels (9-12 levels) or box-blurred over 13 pixels (6-7 levels)
(tests/test_viewer.py, test_the_metric_fails_a_brightened_shifted_or_blurred_copy).

Another renderer (three.js in Chromium, tests/test_threejs.py) against this viewer: the whole
image within THRESHOLD too (measured 1.32 levels on the Cornell box, 0.96 on the directional
scene), its worst tile within OTHER_RENDERER_TILE_THRESHOLD: two rasterisers put a high-contrast
outline (a wall's edge against the black background) a fraction of a pixel apart, and this
viewer resolves its multisampling in linear light before clipping while three.js clips first, so
the lamp's anti-aliased outline differs (measured 6.0 levels in the lamp's tile, 4.7 at a wall's
edge; 2.3 at worst elsewhere).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "reference"
SIZE = (320, 180)
MODES = ("lit", "lightmap")
THRESHOLD = 1.5
TILE = 8  # blocks: 32 x 32 pixels
TILE_THRESHOLD = 4.0
OTHER_RENDERER_TILE_THRESHOLD = 8.0
SETTINGS = dict(quality="medium", resolution=128, seed=0)


def blocks(img: np.ndarray, k: int = 4) -> np.ndarray:
    h, w = (img.shape[0] // k) * k, (img.shape[1] // k) * k
    return img[:h, :w].astype(np.float64).reshape(h // k, k, w // k, k, -1).mean((1, 3))


def distance(a: np.ndarray, b: np.ndarray) -> float:
    """Whole-image block RMSE, 8-bit levels."""
    return float(np.sqrt(((blocks(a) - blocks(b)) ** 2).mean()))


def tiles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Block RMSE of each tile of TILE x TILE blocks (the last row and column of tiles partial)."""
    e = ((blocks(a) - blocks(b)) ** 2).mean(2)
    h, w = e.shape
    return np.array([np.sqrt(e[y:y + TILE, x:x + TILE].mean()) for y in range(0, h, TILE) for x in range(0, w, TILE)])


def worst_tile(a: np.ndarray, b: np.ndarray) -> float:
    return float(tiles(a, b).max())


def matches(a: np.ndarray, b: np.ndarray, tile_threshold: float = TILE_THRESHOLD) -> bool:
    """Both figures within their thresholds."""
    return distance(a, b) <= THRESHOLD and worst_tile(a, b) <= tile_threshold


def bake_cornell(folder: Path, with_result: bool = False):
    """The Cornell box baked at SETTINGS into folder/cornell.glb: its path (and the bake's result)."""
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    out = folder / "cornell.glb"
    res = bake(fixtures.CORNELL_BOX, out, Settings(**SETTINGS), folder / "report.json")
    return (out, res) if with_result else out


def main(argv=None) -> int:
    from PIL import Image

    from lightbake.viewer.render import screenshot
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--update", action="store_true", help="rewrite tests/reference/cornell_*.png")
    a = ap.parse_args(argv)
    REFERENCE.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        glb = bake_cornell(Path(tmp))
        for mode in MODES:
            img = screenshot(glb, None, SIZE, None, 0.0, mode)
            path = REFERENCE / f"cornell_{mode}.png"
            if path.exists():
                ref = np.asarray(Image.open(path).convert("RGB"))
                print(f"{mode}: {distance(img, ref):.2f} levels over the image (at most {THRESHOLD}), "
                      f"{worst_tile(img, ref):.2f} in its worst tile (at most {TILE_THRESHOLD}) from {path}")
            if a.update:
                Image.fromarray(img).save(path)
                print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Bicubic (B-spline) against bilinear lightmap sampling in the viewer, and what each reads across
chart edges.

    python benchmarks/bicubic.py [--part error|leaks|speed|both] [--low 64[,128...]] [--high 512] [--quality medium]
                                 [--size 640x360] [--png docs/bicubic.png]

error: bakes the Cornell box at --low and at --high texels (same seed and quality), draws both in
the viewer from the file's camera at one exposure (auto-metered on the high bake) and prints, over
the pixels the scene covers, the error of the low bake drawn bilinear and drawn bicubic against
the high bake drawn bilinear, in 8-bit sRGB levels (RMS and 95th percentile of every channel of
every pixel). Two more rows give the floor: the high bake bicubic against bilinear (what the
filter alone changes at the reference's resolution), and a second high bake with another seed
(its Monte Carlo noise). The slope column is the RMS error of the luminance's gradient (levels
per pixel) away from silhouettes: the steps and creases bilinear shows. --png writes the three
pictures side by side (low bilinear, low bicubic, high), cropped about the scene.

leaks: bakes the thin-gap rooms of tests/test_gaps.py (fixtures/blender/gaps: an emissive plane
1 mm and 1 cm under a ceiling, so that the gap's texels are far brighter than the room's) in draft
quality at --padding 1 to 4 texels, and samples every lightmapped triangle at points inside it.
Each point's filter footprint (bilinear 2 x 2, B-spline 4 x 4 texels) is split into the texels
of the point's own chart (covered by it, or padding whose nearest covered texel is its) and the
others; the leak is how far the filtered value moves because of the others: |sRGB(all) -
sRGB(own only, weights renormalised)| of value / intensity, in 8-bit levels, max over channels.
It prints, per padding, the fewest uncovered texels between two charts' covered texels, and per
filter the share of points whose footprint reads a padding texel, the share whose footprint
reaches another chart, and the leak's 99.9th percentile and maximum.

speed: the viewer's milliseconds a frame with each filter (headless, 1280x720).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GAPS = ROOT / "fixtures" / "blender" / "gaps"


def _srgb8(x):
    x = np.clip(x, 0.0, 1.0)
    return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def error_part(args) -> None:
    from PIL import Image

    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    from lightbake.viewer import scene
    from lightbake.viewer.render import Renderer, camera_for, headless_context

    size = tuple(int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        lows = [int(v) for v in str(args.low).split(",")]
        for name, res, seed in [(f"low{r}", r, 0) for r in lows] + [("high", args.high, 0), ("high2", args.high, 1)]:
            paths[name] = Path(tmp) / f"{name}.glb"
            bake(fixtures.CORNELL_BOX, paths[name], Settings(quality=args.quality, resolution=res, seed=seed))
        ctx = headless_context()
        try:
            views = {k: scene.read(p) for k, p in paths.items()}
            cam = camera_for(views["high"], None, size[0] / size[1])
            ev = Renderer(ctx, views["high"], lightmap_filter="bilinear").auto_exposure(size, *cam)
            shots, covered = {}, None
            for name, view in views.items():
                for filt in ("bilinear", "bicubic"):
                    r = Renderer(ctx, view, lightmap_filter=filt)
                    shots[name, filt] = r.draw(size, *cam, exposure=ev).astype(np.float64)
                    if covered is None:
                        covered = r.hdr_pixels(size, *cam, exposure=ev)[..., 3] > 0.5
        finally:
            ctx.release()
    ref = shots["high", "bilinear"]
    rows = [row for r in lows for row in ((f"{r} bilinear vs {args.high} bilinear", shots[f"low{r}", "bilinear"]),
                                          (f"{r} bicubic vs {args.high} bilinear", shots[f"low{r}", "bicubic"]))]
    rows += [(f"{args.high} bicubic vs {args.high} bilinear (filter floor)", shots["high", "bicubic"]),
             (f"{args.high} seed 1 vs {args.high} seed 0 (noise floor)", shots["high2", "bilinear"])]
    # Steps and creases show in the image's slope: its error, per pixel, over the covered pixels
    # two pixels away from any silhouette (where both images step alike).
    from scipy import ndimage
    inner = ndimage.binary_erosion(covered, iterations=2)

    def slope(img):
        lum = img @ [0.2126, 0.7152, 0.0722]
        return np.stack(np.gradient(lum), -1)
    print(f"Cornell box, quality {args.quality}, {size[0]}x{size[1]}, exposure {ev:+.2f} EV, "
          f"{int(covered.sum())} covered pixels; error in 8-bit sRGB levels (slope: levels per pixel, luminance)")
    print(f"{'':58s} {'RMS':>6s} {'p95':>6s} {'slope RMS':>10s}")
    for label, img in rows:
        d = np.abs(img - ref)[covered]
        g = np.linalg.norm(slope(img) - slope(ref), axis=-1)[inner]
        print(f"{label:58s} {np.sqrt((d ** 2).mean()):6.2f} {np.percentile(d, 95):6.2f} {np.sqrt((g ** 2).mean()):10.3f}")
    if args.png:
        ys, xs = np.nonzero(covered)
        crop = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
        parts = [shots[f"low{lows[0]}", "bilinear"], shots[f"low{lows[0]}", "bicubic"], ref]
        gap = np.zeros((crop[0].stop - crop[0].start, 4, 3))
        strip = np.concatenate([x for p in parts for x in (p[crop], gap)][:-1], 1)
        Image.fromarray(strip.astype(np.uint8)).save(args.png)
        print(f"wrote {args.png}: {lows[0]} bilinear | {lows[0]} bicubic | {args.high} bilinear")


def _weights(f, bicubic):
    if bicubic:
        return np.stack([(1 - f) ** 3, 3 * f ** 3 - 6 * f ** 2 + 4, -3 * f ** 3 + 3 * f ** 2 + 3 * f + 1, f ** 3], -1) / 6
    return np.stack([1 - f, f], -1)


def chart_spacing(result) -> int:
    """The fewest uncovered texels between two charts' covered texels (x or y), over the atlases."""
    from scipy import ndimage
    atlas, tx = result.atlas, result.texels
    best = np.inf
    for k in range(atlas.count):
        w, h = (int(v) for v in atlas.sizes[k])
        lab = np.full((h, w), -1, np.int64)
        rows = tx.atlas == k
        lab[tx.y[rows], tx.x[rows]] = tx.chart[rows]
        for c in np.unique(tx.chart[rows]):
            d = ndimage.distance_transform_cdt(~((lab >= 0) & (lab != c)), metric="taxicab")
            best = min(best, float(d[lab == c].min()))
    return int(best) - 1


def leaks_of(result, points_per_triangle=48, seed=0) -> dict:
    """{filter: (share of points reading padding, share reaching another chart, p99.9 leak, max
    leak)} for one bake."""
    from scipy import ndimage
    atlas, tx, maps = result.atlas, result.texels, result.lightmaps
    rng = np.random.default_rng(seed)
    out = {}
    labels = []
    for k in range(atlas.count):
        w, h = (int(v) for v in atlas.sizes[k])
        lab = np.full((h, w), -1, np.int64)
        rows = tx.atlas == k
        lab[tx.y[rows], tx.x[rows]] = tx.chart[rows]
        _, (iy, ix) = ndimage.distance_transform_edt(lab < 0, return_indices=True)
        labels.append(lab[iy, ix])  # padding: the chart of its nearest covered texel
    for bicubic in (False, True):
        reach, leak, padded = [], [], []
        for k in range(atlas.count):
            tri = np.nonzero(atlas.atlas == k)[0]
            w, h = (int(v) for v in atlas.sizes[k])
            b = rng.dirichlet(np.ones(3), (len(tri), points_per_triangle))  # (n, m, 3) inside each triangle
            uv = np.einsum("nmc,ncd->nmd", b, atlas.uv[tri].astype(np.float64)).reshape(-1, 2)
            own = np.repeat(atlas.chart[tri], points_per_triangle)
            st = uv * [w, h] - 0.5
            i0 = np.floor(st).astype(np.int64)
            wts = _weights(st - i0, bicubic)  # (p, 2, taps)
            offs = np.arange(-1, 3) if bicubic else np.arange(0, 2)
            img = maps.images[k].astype(np.float64) / maps.intensity
            total = np.zeros((len(uv), 3))
            mine = np.zeros((len(uv), 3))
            mine_w = np.zeros(len(uv))
            pad = np.zeros(len(uv), bool)
            covered = np.zeros((h, w), bool)
            covered[tx.y[tx.atlas == k], tx.x[tx.atlas == k]] = True
            for a, ox in enumerate(offs):
                for c, oy in enumerate(offs):
                    x = np.clip(i0[:, 0] + ox, 0, w - 1)
                    y = np.clip(i0[:, 1] + oy, 0, h - 1)
                    wt = wts[:, 0, a] * wts[:, 1, c]
                    v = img[y, x]
                    total += wt[:, None] * v
                    same = labels[k][y, x] == own
                    mine += (wt * same)[:, None] * v
                    mine_w += wt * same
                    pad |= (wt > 0) & ~covered[y, x]
            other = mine_w < 1 - 1e-9
            own_only = mine / np.maximum(mine_w, 1e-12)[:, None]
            reach.append(other)
            padded.append(pad)
            leak.append(np.abs(_srgb8(total) - _srgb8(own_only)).max(1))
        reach, leak, padded = np.concatenate(reach), np.concatenate(leak), np.concatenate(padded)
        out["bicubic" if bicubic else "bilinear"] = (float(padded.mean()), float(reach.mean()),
                                                     float(np.percentile(leak, 99.9)), float(leak.max()))
    return out


def leaks_part(args) -> None:
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake

    print("Thin-gap rooms (tests/test_gaps.py), draft; leak in 8-bit sRGB levels of value / intensity")
    print(f"{'scene':18s} {'padding':>7s} {'between':>7s} {'filter':>9s} {'read padding':>12s} {'reach other':>12s} "
          f"{'p99.9':>6s} {'max':>6s}")
    with tempfile.TemporaryDirectory() as tmp:
        for label in ("1mm", "10mm"):
            for padding in (1, 2, 3, 4):
                res = bake(GAPS / f"gap_{label}_double.glb", Path(tmp) / f"{label}_{padding}.glb",
                           Settings(quality="draft", padding=padding))
                between = chart_spacing(res)
                for filt, (pad, reach, p999, top) in leaks_of(res).items():
                    print(f"gap_{label}_double{'':3s} {padding:7d} {between:7d} {filt:>9s} {100 * pad:11.2f}% "
                          f"{100 * reach:11.2f}% {p999:6.2f} {top:6.2f}")


def speed_part(args) -> None:
    """Milliseconds a frame (1280x720, 4x MSAA, headless), medians of 3 runs of 10 frames per filter,
    the filters alternating, on the Cornell box baked at --high."""
    import time

    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    from lightbake.viewer import scene
    from lightbake.viewer.render import Renderer, camera_for, headless_context
    with tempfile.TemporaryDirectory() as tmp:
        bake(fixtures.CORNELL_BOX, Path(tmp) / "c.glb", Settings(quality="draft", resolution=args.high))
        view = scene.read(Path(tmp) / "c.glb")
    ctx = headless_context()
    try:
        cam = camera_for(view, None, 16 / 9)
        times = {"bilinear": [], "bicubic": []}
        for _ in range(3):
            for filt in times:
                r = Renderer(ctx, view, lightmap_filter=filt)
                r.draw((1280, 720), *cam, exposure=0.0)  # warm: shaders compiled, targets made
                t = time.perf_counter()
                for _ in range(10):
                    r.draw((1280, 720), *cam, exposure=0.0)
                times[filt].append((time.perf_counter() - t) / 10)
    finally:
        ctx.release()
    print(f"viewer, 1280x720, Cornell box at {args.high} texels: " + ", ".join(
        f"{filt} {1000 * np.median(t):.1f} ms a frame" for filt, t in times.items()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("error", "leaks", "speed", "both"), default="both")
    ap.add_argument("--low", default="64", help="the low bakes' resolutions, e.g. 32,64,128 (the first in --png)")
    ap.add_argument("--high", type=int, default=512)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--png", default=None, help="write the side-by-side picture here (e.g. docs/bicubic.png)")
    args = ap.parse_args(argv)
    if args.part in ("error", "both"):
        error_part(args)
    if args.part in ("leaks", "both"):
        leaks_part(args)
    if args.part == "speed":
        speed_part(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())

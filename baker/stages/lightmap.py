"""Stage lightmap: texel values -> images per atlas, denoised and dilated (io.images writes and
encodes them).

Pure image functions: `images` scatters the texel values into (H, W, 3) float32 images with an
explicit coverage mask (a zero texel is a valid black, never 'not written'); `denoise` runs Open
Image Denoise's RTLightmap filter region by region, a region being the texels of one chart that
see their neighbours (so a floor running under a wall is two regions): each region's bounding box,
its outside filled from the region's own texels, so no light crosses a chart or a wall (the crops
are packed into shared canvases, one filter call each); `dilate` fills every uncovered texel from
its covered neighbours with OpenImageIO's push-pull hole filling (alpha = coverage), keeping
covered texels exactly.
"""

from __future__ import annotations

import numpy as np

from lightbake.core import progress
from lightbake.core.data import Atlas, Lightmaps, Texels
from lightbake.io.images import dilate

STAGE = "lightmap"


def images(texels: Texels, atlas: Atlas, value: np.ndarray, region: np.ndarray | None = None):
    """Per atlas: (H, W, C) float32 image of value (t, C), (H, W) bool coverage of valid texels and (H, W) int32
    region id (-1 where uncovered; region: (t,) per texel, default the chart)."""
    region = texels.chart if region is None else region
    out, cov, charts = [], [], []
    for k, (w, h) in enumerate(atlas.sizes):
        sel = (texels.atlas == k) & texels.shown
        img = np.zeros((int(h), int(w), value.shape[1]), np.float32)
        mask = np.zeros((int(h), int(w)), bool)
        chart = np.full((int(h), int(w)), -1, np.int32)
        img[texels.y[sel], texels.x[sel]] = value[sel].astype(np.float32)
        mask[texels.y[sel], texels.x[sel]] = True
        chart[texels.y[sel], texels.x[sel]] = region[sel]
        out.append(img)
        cov.append(mask)
        charts.append(chart)
    return out, cov, charts


def owners(texels: Texels, atlas: Atlas) -> list:
    """Per atlas (H, W) int32: the chart of each shown texel, and of every other texel the chart
    whose bilinear footprint holds it (stages.packing.footprint_owners; -1: none), which the ring
    fill (io.images.own_ring) gives that chart's light alone. None per atlas where xatlas packed
    the charts (Atlas.footprints false): its rings touch their own chart alone."""
    if not atlas.footprints:
        return [None] * atlas.count
    from lightbake.stages.packing import footprint_owners
    with_texels = np.zeros(int(max(atlas.chart.max(initial=-1), texels.chart.max(initial=-1))) + 1, bool)
    with_texels[texels.chart[texels.shown]] = True
    out = []
    for k, (w, h) in enumerate(atlas.sizes):
        known = np.full((int(h), int(w)), -1, np.int32)
        sel = (texels.atlas == k) & texels.shown
        known[texels.y[sel], texels.x[sel]] = texels.chart[sel]
        tris = np.flatnonzero((atlas.atlas == k) & (atlas.chart >= 0) & with_texels[np.maximum(atlas.chart, 0)])
        px = atlas.uv[tris].astype(np.float64) * np.array([w, h], np.float64)
        out.append(footprint_owners(px, atlas.chart[tris], known))
    return out


# Texels of a region's own dilated light around it, so the filter sees no edge. 4, not 8: the
# denoised error against a converged bake is the same (Cornell box, medium, resolution 256, 43,641
# texels: 0.01631 at 4, 0.01626 at 6, 0.01638 at 8, and 0.01638-0.01642 at 8 with the crops packed
# into canvases of 256 or 1024 instead: OIDN's result for a texel moves with what is packed beside
# its crop by as much as with the margin), for 45% of the filter's time on the interior
# (lightbake.fixtures.interior at --texel-size 0.4: 2.10 -> 1.19 s, 85,583 texels in 620 regions).
DENOISE_MARGIN = 4
# Regions of fewer texels are left as they are: on the interior of benchmarks/interior.py (7,287
# regions, 5,844 under 10 texels: balusters, rails, steps' ends) the filter took them from 0.0049
# to 0.0049 relative RMS against a converged bake (those of 8 to 16 texels) and 0.0030 to 0.0028
# (4 to 8), while their crops, a margin all round a few texels, were 80% of the pixels it ran on.
MIN_REGION_TEXELS = 16
CANVAS = 512  # side of the canvases the regions' crops are packed into (about 150 MB of OIDN's memory)
# The denoiser may move a texel within an 80% confidence interval of its own Monte Carlo estimate,
# no further: what it would remove beyond that is light (a shadow's edge, a corner), not noise.
# Unbounded, OIDN made the error against a converged bake worse on a city of small charts. Relative
# RMS error against a converged bake, noisy -> denoised within 95% / within 80% (benchmarks/denoise.py,
# medium, 256 texels; the interior: benchmarks/interior.py's default bake): the 84k-triangle city
# 0.0163 -> 0.0167 / 0.0159 (unbounded 0.0460); Blender's materials 0.0151 -> 0.0097 / 0.0095,
# Cornell box 0.0166 -> 0.0090 / 0.0091, curved 0.0119 -> 0.0089 / 0.0090; the interior 0.0124 ->
# 0.0109 / 0.0108.
CONFIDENCE = 0.80


def noise_band(samples: int) -> float | None:
    """How many of a texel's standard errors denoising may move it: Student's t quantile of a
    two-sided CONFIDENCE interval, for standard errors estimated from `samples` samples a texel
    (the fewest of its Monte Carlo estimates'); None below 2 samples (no estimate of the noise:
    no bound). 1.34 at 16 samples, 1.64 at 4, 1.29 at 64."""
    if samples < 2:
        return None
    from scipy.special import stdtrit  # the quantile itself: scipy.stats would cost a second of start-up
    return float(stdtrit(samples - 1, 0.5 + CONFIDENCE / 2))


def denoise(image: np.ndarray, coverage: np.ndarray, charts: np.ndarray, sigma: np.ndarray | None = None,
            band: float | None = None) -> np.ndarray:
    """OIDN RTLightmap on each region (charts: (H, W) int32 region ids, -1 uncovered) seen alone:
    its bounding box and a margin, outside the region filled from the region's own texels, scaled
    to unit mean (the filter's auto-exposure is unreliable far from 1, and maps black to grey), so
    no light crosses a chart or a wall. Regions of fewer than MIN_REGION_TEXELS texels are not
    filtered. The crops are packed side by side into canvases of at most
    CANVAS x CANVAS and each canvas is filtered in one call: OIDN takes about 5 us a pixel on a
    36 x 36 image and 3 us on a large one. Texels outside every region are left as they are; an
    all-black region stays black. sigma: (H, W, 3) the texels' standard errors, and band
    (noise_band): each denoised texel stays within band x sigma of its noisy value (a texel
    without noise, sigma 0, keeps its value); without either, no bound."""
    import pyoidn
    out = image.copy()
    crops = []
    for y0, x0, mask in _regions(coverage, charts):
        if np.count_nonzero(mask) < MIN_REGION_TEXELS:
            continue
        window = image[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]]
        scale = float(window[mask].mean())
        if scale > 0:
            crops.append((y0, x0, mask, scale, dilate(np.where(mask[..., None], window / scale, 0.0)
                                                      .astype(np.float32), mask)))
    packed = list(_pack([c[4].shape[:2] for c in crops], CANVAS))
    total, done = sum(h * w for (h, w), _ in packed), 0
    if packed:
        progress.tell(0, total, "texels")
    for (h, w), placed in packed:
        canvas = np.zeros((h, w, 3), np.float32)
        for k, y, x in placed:
            crop = crops[k][4]
            canvas[y:y + crop.shape[0], x:x + crop.shape[1]] = crop
        den = np.asarray(pyoidn.denoise(canvas, filter_type="RTLightmap"))
        for k, y, x in placed:
            y0, x0, mask, scale, _ = crops[k]
            window = out[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]]
            window[mask] = np.maximum(den[y:y + mask.shape[0], x:x + mask.shape[1]][mask], 0.0) * scale
        done += h * w
        progress.tell(done, total, "texels")
    if sigma is not None and band is not None:
        width = np.float32(band) * np.asarray(sigma, np.float32)
        out = np.where(coverage[..., None], np.clip(out, image - width, image + width), out).astype(np.float32)
    return out


def _regions(coverage: np.ndarray, charts: np.ndarray):
    """(y0, x0, mask) per region, in id order: its bounding box grown by DENOISE_MARGIN (clipped to
    the image) and, over that window, the region's covered texels."""
    ids = np.unique(charts[coverage])
    ys, xs = np.nonzero(coverage)
    order = np.argsort(charts[ys, xs], kind="stable")
    ys, xs = ys[order], xs[order]
    first = np.searchsorted(charts[ys, xs], ids, side="left")
    last = np.searchsorted(charts[ys, xs], ids, side="right")
    H, W = coverage.shape
    for cid, a, b in zip(ids, first, last):
        y0, y1 = max(ys[a:b].min() - DENOISE_MARGIN, 0), min(ys[a:b].max() + DENOISE_MARGIN + 1, H)
        x0, x1 = max(xs[a:b].min() - DENOISE_MARGIN, 0), min(xs[a:b].max() + DENOISE_MARGIN + 1, W)
        yield y0, x0, (charts[y0:y1, x0:x1] == cid) & coverage[y0:y1, x0:x1]


def _pack(shapes: list, side: int) -> list:
    """Shelf packing of rectangles (h, w) into canvases: [((H, W), [(index, y, x), ...]), ...].
    A rectangle larger than side x side has a canvas of its own. The others go tallest first, in
    shelves, into canvases as wide as a square of the area still to place (15% more, at least the
    widest rectangle, at most side) and at most side tall. Each rectangle is placed exactly once
    and none overlap."""
    order = sorted(range(len(shapes)), key=lambda k: (-shapes[k][0], -shapes[k][1], k))
    canvases = [(shapes[k], [(k, 0, 0)]) for k in order if shapes[k][0] > side or shapes[k][1] > side]
    order = [k for k in order if shapes[k][0] <= side and shapes[k][1] <= side]
    while order:
        area = sum(shapes[k][0] * shapes[k][1] for k in order)
        width = min(max(int(np.ceil(1.15 * np.sqrt(area))), max(shapes[k][1] for k in order)), side)
        placed, rest, x, y, shelf = [], [], 0, 0, 0
        for k in order:
            h, w = shapes[k]
            if x + w > width:  # a new shelf under the last
                x, y, shelf = 0, y + shelf, 0
            if y + h > side:  # the canvas is full for this one: the next canvas
                rest.append(k)
                continue
            placed.append((k, y, x))
            x, shelf = x + w, max(shelf, h)
        size = (max(y0 + shapes[k][0] for k, y0, _ in placed), max(x0 + shapes[k][1] for k, _, x0 in placed))
        canvases.append((size, placed))
        order = rest
    return canvases


def lightmaps(texels: Texels, atlas: Atlas, value: np.ndarray, intensity: float | None = None,
              denoised: bool = False, region: np.ndarray | None = None, filtered: list | None = None,
              std_error: np.ndarray | None = None, samples: int = 0) -> Lightmaps:
    """region: (t,) int32 denoising region per texel (Patches.texel_region), default the chart.
    filtered: images (one per atlas) already denoised elsewhere (stages.relight's sum of denoised
    bases, zero where uncovered as `images` leaves them), used instead of denoising value's.
    std_error: (t, 3) each texel's standard error, estimated from `samples` samples, which bounds
    what denoising changes (denoise, noise_band)."""
    imgs, cov, charts = images(texels, atlas, value, region)
    if filtered is not None:
        imgs = filtered
    elif denoised:
        sigmas = images(texels, atlas, std_error, region)[0] if std_error is not None else [None] * len(imgs)
        band = noise_band(samples)
        imgs = [denoise(i, c, ch, sg, band) for i, c, ch, sg in zip(imgs, cov, charts, sigmas)]
    imgs = [dilate(i, c, ch, ow) for i, c, ch, ow in zip(imgs, cov, charts, owners(texels, atlas))]
    return with_images(imgs, cov, intensity)


def with_images(images: list, coverage: list, intensity: float | None = None) -> Lightmaps:
    """Lightmaps of these images, the 8-bit encoding's intensity the largest covered value (or
    the one given)."""
    if intensity is None:
        peak = max((float(i[c].max()) for i, c in zip(images, coverage) if c.any()), default=0.0)
        intensity = peak if peak > 0 else 1.0
    return Lightmaps(images=images, coverage=coverage, intensity=float(intensity))



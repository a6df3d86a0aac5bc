"""Stage lightmap: texel values -> images per atlas, dilated, and their encodings.

Pure image functions: `images` scatters the texel values into (H, W, 3) float32 images with an
explicit coverage mask (a zero texel is a valid black, never 'not written'); `denoise` runs Open
Image Denoise's RTLightmap filter region by region, a region being the texels of one chart that
see their neighbours (so a floor running under a wall is two regions): each region's bounding box,
its outside filled from the region's own texels, so no light crosses a chart or a wall; `dilate`
fills every
uncovered texel from its covered neighbours with OpenImageIO's push-pull hole filling (alpha =
coverage), keeping covered texels exactly; `encode_png` writes sRGB-encoded 8-bit RGB of
value / intensity, the MOZ_lightmap convention; `encode_rgbm` writes RGBM (value = rgb x a x range,
linear) for engines that want more range from 8 bits; `write_exr` writes linear float32 RGB.
"""

from __future__ import annotations

import io
import os

import numpy as np
import OpenImageIO as oiio

from .colour import linear_to_srgb, srgb_to_linear  # noqa: F401  (srgb_to_linear: re-exported)
from .data import Atlas, Lightmaps, Texels
from .errors import OutputError

STAGE = "lightmap"


def images(texels: Texels, atlas: Atlas, value: np.ndarray, region: np.ndarray | None = None):
    """Per atlas: (H, W, 3) float32 image, (H, W) bool coverage of valid texels and (H, W) int32
    region id (-1 where uncovered; region: (t,) per texel, default the chart)."""
    region = texels.chart if region is None else region
    out, cov, charts = [], [], []
    for k, (w, h) in enumerate(atlas.sizes):
        sel = (texels.atlas == k) & texels.valid
        img = np.zeros((int(h), int(w), 3), np.float32)
        mask = np.zeros((int(h), int(w)), bool)
        chart = np.full((int(h), int(w)), -1, np.int32)
        img[texels.y[sel], texels.x[sel]] = value[sel].astype(np.float32)
        mask[texels.y[sel], texels.x[sel]] = True
        chart[texels.y[sel], texels.x[sel]] = region[sel]
        out.append(img)
        cov.append(mask)
        charts.append(chart)
    return out, cov, charts


DENOISE_MARGIN = 8  # texels of a chart's own dilated light around it, so the filter sees no edge


def denoise(image: np.ndarray, coverage: np.ndarray, charts: np.ndarray) -> np.ndarray:
    """OIDN RTLightmap on each region alone (charts: (H, W) int32 region ids, -1 uncovered), the
    region's surroundings filled from its own texels; texels outside every region are left as
    they are. Each region is scaled to unit mean for the filter and back (its auto-exposure is
    unreliable far from 1, and maps black to grey)."""
    import pyoidn
    out = image.copy()
    ids = np.unique(charts[coverage])
    ys, xs = np.nonzero(coverage)
    order = np.argsort(charts[ys, xs], kind="stable")
    ys, xs = ys[order], xs[order]
    bounds = np.searchsorted(charts[ys, xs], ids, side="left"), np.searchsorted(charts[ys, xs], ids, side="right")
    H, W = coverage.shape
    for cid, a, b in zip(ids, *bounds):
        y0, y1 = max(ys[a:b].min() - DENOISE_MARGIN, 0), min(ys[a:b].max() + DENOISE_MARGIN + 1, H)
        x0, x1 = max(xs[a:b].min() - DENOISE_MARGIN, 0), min(xs[a:b].max() + DENOISE_MARGIN + 1, W)
        mask = (charts[y0:y1, x0:x1] == cid) & coverage[y0:y1, x0:x1]
        values = image[y0:y1, x0:x1][mask]
        scale = float(values.mean())
        if not scale > 0:  # OIDN's auto-exposure turns an all-black image grey: black stays black
            continue
        crop = dilate(np.where(mask[..., None], image[y0:y1, x0:x1] / scale, 0.0).astype(np.float32), mask)
        den = pyoidn.denoise(np.ascontiguousarray(crop, np.float32), filter_type="RTLightmap")
        region = out[y0:y1, x0:x1]
        region[mask] = np.maximum(np.asarray(den)[mask], 0.0) * scale
    return out


def dilate(image: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Fill uncovered texels from covered ones (push-pull); covered texels are kept bit for bit."""
    if coverage.all() or not coverage.any():
        return image.copy()
    rgba = np.concatenate([image * coverage[..., None], coverage[..., None].astype(np.float32)], axis=2)
    filled = oiio.ImageBufAlgo.fillholes_pushpull(oiio.ImageBuf(np.ascontiguousarray(rgba, np.float32)))
    px = filled.get_pixels(oiio.FLOAT).reshape(image.shape[0], image.shape[1], 4)[..., :3]
    return np.where(coverage[..., None], image, px).astype(np.float32)


def lightmaps(texels: Texels, atlas: Atlas, value: np.ndarray, intensity: float | None = None,
              denoised: bool = False, region: np.ndarray | None = None) -> Lightmaps:
    """region: (t,) int32 denoising region per texel (Patches.texel_region), default the chart."""
    imgs, cov, charts = images(texels, atlas, value, region)
    if denoised:
        imgs = [denoise(i, c, ch) for i, c, ch in zip(imgs, cov, charts)]
    imgs = [dilate(i, c) for i, c in zip(imgs, cov)]
    if intensity is None:
        peak = max((float(i[c].max()) for i, c in zip(imgs, cov) if c.any()), default=0.0)
        intensity = peak if peak > 0 else 1.0
    return Lightmaps(images=imgs, coverage=cov, intensity=float(intensity))


def encode_png(image: np.ndarray, intensity: float) -> bytes:
    """8-bit sRGB PNG bytes of image / intensity."""
    from PIL import Image
    q = np.round(linear_to_srgb(image / intensity) * 255.0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(q, "RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


RGBM_LEVELS = 255.0


def encode_rgbm(image: np.ndarray, value_range: float) -> bytes:
    """RGBA PNG bytes of RGBM: value = rgb x a x value_range, all channels linear 8-bit. The
    multiplier a is rounded up so that rgb <= 1 and keeps the most precision."""
    from PIL import Image
    v = np.clip(image / value_range, 0.0, 1.0)
    m = np.clip(np.ceil(v.max(2) * RGBM_LEVELS) / RGBM_LEVELS, 1 / RGBM_LEVELS, 1.0)
    rgb = np.round(v / m[..., None] * RGBM_LEVELS).clip(0, 255).astype(np.uint8)
    a = np.round(m * RGBM_LEVELS).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.concatenate([rgb, a[..., None]], 2), "RGBA").save(buf, format="PNG")
    return buf.getvalue()


def decode_rgbm(rgba: np.ndarray, value_range: float) -> np.ndarray:
    """(H, W, 3) float linear values of an (H, W, 4) uint8 RGBM image."""
    x = rgba.astype(np.float64) / RGBM_LEVELS
    return x[..., :3] * x[..., 3:4] * value_range


def write_exr(path: str, image: np.ndarray) -> None:
    """Linear float32 RGB OpenEXR at path, atomically (a temporary file renamed into place)."""
    tmp = f"{path}.tmp{os.getpid()}.exr"
    spec = oiio.ImageSpec(image.shape[1], image.shape[0], 3, oiio.FLOAT)
    spec.attribute("compression", "zip")
    # OpenImageIO stamps the current time otherwise: the same bake must give the same bytes.
    spec.attribute("DateTime", _timestamp())
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise OutputError(STAGE, f"cannot write {path}: {oiio.geterror()}")
        ok = out.write_image(np.ascontiguousarray(image, np.float32))
        out.close()
        if not ok:
            raise OutputError(STAGE, f"cannot write {path}: {oiio.geterror()}")
        os.replace(tmp, path)
    finally:  # interrupted or failed: no temporary file stays behind
        _remove(tmp)


def _timestamp() -> str:
    """SOURCE_DATE_EPOCH (the reproducible-builds convention) if set, else the epoch, as EXIF
    DateTime."""
    import time
    try:
        t = int(os.environ.get("SOURCE_DATE_EPOCH", "0"))
    except ValueError:
        t = 0
    return time.strftime("%Y:%m:%d %H:%M:%S", time.gmtime(t))


def read_exr(path: str) -> np.ndarray:
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise OutputError(STAGE, f"cannot read {path}: {oiio.geterror()}")
    data = inp.read_image(oiio.FLOAT)
    inp.close()
    return np.asarray(data, np.float32)


def _remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass

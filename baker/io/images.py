"""Lightmap images as files and bytes: push-pull dilation (OpenImageIO), the 8-bit encodings
(sRGB PNG of value / intensity, the MOZ_lightmap convention; RGBM, value = rgb x a x range,
linear) and linear float32 RGB OpenEXR, written atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import io
import os
import shutil

import numpy as np
import OpenImageIO as oiio

from lightbake.core.colour import linear_to_srgb
from lightbake.core.errors import OutputError

STAGE = "lightmap"  # the stage that makes these images: errors name it, as they did before the move


def dilate(image: np.ndarray, coverage: np.ndarray, charts: np.ndarray | None = None,
           owner: np.ndarray | None = None) -> np.ndarray:
    """Fill uncovered texels from covered ones (push-pull); covered texels are kept bit for bit.
    charts: (H, W) int32 chart (or region) of each covered texel: the ring of uncovered texels
    beside covered ones first takes its own chart's light (own_ring), then push-pull fills the rest.
    owner: (H, W) int32 the chart of each covered texel and the chart whose footprint holds each
    uncovered one (-1: none; stages.lightmap.owners): the ring is then the footprints' texels, each
    filled from its owner's texels alone."""
    if coverage.all() or not coverage.any():
        return image.copy()
    if charts is not None:
        ring, ring_value = own_ring(image, coverage, charts, owner)
        image = np.where(ring[..., None], ring_value, image)
        filled = dilate(image, coverage | ring)
        return np.where(coverage[..., None], image, filled).astype(np.float32)
    c = image.shape[2]  # any channel count in one pass: coverage is the last channel, push-pull's alpha
    with_alpha = np.concatenate([image * coverage[..., None], coverage[..., None].astype(np.float32)], axis=2)
    buffer = oiio.ImageBuf(np.ascontiguousarray(with_alpha, np.float32))
    buffer.specmod().alpha_channel = c  # OpenImageIO takes channel 3 for alpha by default whatever the count
    filled = oiio.ImageBufAlgo.fillholes_pushpull(buffer)
    px = filled.get_pixels(oiio.FLOAT).reshape(image.shape[0], image.shape[1], c + 1)[..., :c]
    return np.where(coverage[..., None], image, px).astype(np.float32)


_RING = ((1, 0, 2.0), (-1, 0, 2.0), (0, 1, 2.0), (0, -1, 2.0), (1, 1, 1.0), (-1, 1, 1.0), (1, -1, 1.0), (-1, -1, 1.0))


def own_ring(image: np.ndarray, coverage: np.ndarray, charts: np.ndarray, owner: np.ndarray | None = None):
    """The uncovered texels with a covered 8-neighbour (ring: (H, W) bool), each given the weighted
    mean of its covered neighbours of one chart (value: (H, W, C)), the chart with most weight
    beside it (edge neighbours 2, corners 1). Where charts' footprints touch (--padding 0),
    push-pull alone mixes the neighbouring chart's light into the ring a chart's edge reads
    bilinearly (docs/benchmarks.md, "Packing real assets": the seam steps it leaves). With owner
    (dilate), only the neighbours of the chart whose footprint holds the texel count: packed by
    footprints (stages.packing), a ring texel may touch another chart's texels that never read it."""
    h, w = coverage.shape
    pad_c = np.pad(np.where(coverage, charts, -1), 1, constant_values=-1)
    pad_v = np.pad(image, ((1, 1), (1, 1), (0, 0)))
    nb_c = np.stack([pad_c[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dx, dy, _ in _RING])
    if owner is not None:
        pad_o = np.pad(np.where(coverage, owner, -1), 1, constant_values=-1)
        nb_o = np.stack([pad_o[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dx, dy, _ in _RING])
        nb_c = np.where((nb_o == owner[None]) & (owner[None] >= 0), nb_c, -1)
    nb_v = np.stack([pad_v[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dx, dy, _ in _RING])
    weight = np.array([r[2] for r in _RING], np.float32)[:, None, None]
    ring = ~coverage & (nb_c >= 0).any(0)
    best_score = np.zeros((h, w), np.float32)
    best = np.full((h, w), -1, np.int64)
    for k in range(len(_RING)):
        c = nb_c[k]
        score = (weight * ((nb_c == c[None]) & (c[None] >= 0))).sum(0)
        better = (c >= 0) & (score > best_score)
        best_score = np.where(better, score, best_score)
        best = np.where(better, c, best)
    mine = (nb_c == best[None]) & (best[None] >= 0)
    wsum = (weight * mine).sum(0)
    value = (nb_v * (weight * mine)[..., None]).sum(0) / np.maximum(wsum, 1e-30)[..., None]
    return ring, value.astype(np.float32)


def encode_png(image: np.ndarray, intensity: float) -> bytes:
    """8-bit sRGB PNG bytes of image / intensity."""
    from PIL import Image
    q = np.round(linear_to_srgb(image / intensity) * 255.0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(q, "RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def encode_occlusion(occlusion: np.ndarray) -> bytes:
    """8-bit linear RGB PNG bytes of an (H, W) occlusion in [0, 1], in every channel (glTF's
    occlusionTexture reads R; the others alike, for tools that show it)."""
    from PIL import Image
    q = np.round(np.clip(occlusion, 0.0, 1.0) * 255.0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.repeat(q[..., None], 3, 2), "RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def encode_shadowmask(image: np.ndarray) -> bytes:
    """8-bit linear RGBA PNG bytes of an (H, W, 4) shadowmask (stages.shadowmask: a light's
    visibility in [0, 1] per channel), byte = round(255 v): no sRGB curve, no gamma chunk."""
    from PIL import Image
    q = np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(q), "RGBA").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def bilinear(img: np.ndarray, uv: np.ndarray, wrap: bool = False) -> np.ndarray:
    """(m, C) bilinear lookups of img (H, W, C) at glTF uvs (m, 2) (v down the image, texel
    centres at (x + 0.5) / W): wrapping (glTF's default sampler, for a material's textures) or
    clamped at the edge (a lightmap, whose charts the padding surrounds)."""
    h, w = img.shape[:2]
    x, y = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
    if not wrap:
        x, y = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    tx, ty = (x - x0)[:, None], (y - y0)[:, None]
    if wrap:
        x0, x1, y0, y1 = x0 % w, (x0 + 1) % w, y0 % h, (y0 + 1) % h
    else:
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    return (1 - ty) * ((1 - tx) * img[y0, x0] + tx * img[y0, x1]) + ty * ((1 - tx) * img[y1, x0] + tx * img[y1, x1])


def signed_range(image: np.ndarray, weight: np.ndarray | None = None) -> tuple[list, list]:
    """(scale, bias) per channel for encode_signed: values in [-U, U], U the channel's magnitude
    that 99.5% of the pixels' weight (H, W) lies within (default: equal weights), at least 1e-3;
    0 on byte 127 exactly. The rarer larger values are clipped to U rather than allowed to coarsen
    every step (directional lightmaps: a few dark texels lit only from their horizon, weighted by
    their light)."""
    px = np.abs(image.reshape(-1, image.shape[-1]).astype(np.float64))
    w = np.ones(len(px)) if weight is None else np.maximum(weight.reshape(-1).astype(np.float64), 0.0)
    top = np.full(image.shape[-1], 1e-3)
    if len(px) and w.sum() > 0:
        for c in range(px.shape[1]):
            order = np.argsort(px[:, c], kind="stable")
            cum = np.cumsum(w[order])
            top[c] = max(px[order[min(np.searchsorted(cum, 0.995 * cum[-1]), len(order) - 1)], c], 1e-3)
    return [float(v * 255.0 / 127.0) for v in top], [float(-v) for v in top]


def encode_signed(image: np.ndarray, scale: list, bias: list) -> bytes:
    """8-bit linear RGB PNG bytes of an (H, W, 3) signed image: value = byte / 255 x scale + bias,
    bytes 0 to 254 (signed_range: -U to U; beyond, clipped)."""
    from PIL import Image
    q = np.round((image - np.asarray(bias)) / np.asarray(scale) * 255.0)
    buf = io.BytesIO()
    Image.fromarray(np.clip(q, 0, 254).astype(np.uint8), "RGB").save(buf, format="PNG", optimize=False)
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


def write_exr(path: str, image: np.ndarray, channels: list | None = None) -> None:
    """Linear float32 RGB OpenEXR at path, atomically (a temporary file renamed into place);
    with channels, image has that many named channels instead."""
    tmp = f"{path}.tmp{os.getpid()}.exr"
    spec = oiio.ImageSpec(image.shape[1], image.shape[0], 3 if channels is None else len(channels), oiio.FLOAT)
    if channels is not None:
        spec.channelnames = tuple(channels)
    spec.attribute("compression", "zip")
    # OpenImageIO stamps the current time otherwise: the same bake must give the same bytes.
    spec.attribute("DateTime", _timestamp())
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise OutputError(STAGE, f"cannot write {path}: {_write_error(out, tmp)}")
        ok = out.write_image(np.ascontiguousarray(image, np.float32))
        why = "" if ok else _write_error(out, tmp)  # read before close, which clears it
        if not out.close() and ok:
            ok, why = False, _write_error(out, tmp)
        if not ok:
            raise OutputError(STAGE, f"cannot write {path}: {why}")
        try:
            os.replace(tmp, path)
        except OSError as e:
            raise OutputError(STAGE, f"cannot write {path}: {e.strerror or e}") from None
    finally:  # interrupted or failed: no temporary file stays behind
        _remove(tmp)


def _write_error(out, path: str) -> str:
    """What OpenImageIO said about a failed write, and the free space where it wrote, which its
    messages leave out ("File output failed" is how a full disk looks)."""
    said = ((out.geterror() if out is not None else "") or oiio.geterror() or "OpenImageIO gave no reason").strip()
    try:
        free = shutil.disk_usage(os.path.dirname(os.path.abspath(path))).free
    except OSError:
        return said
    return f"{said} ({free / 1e6:.1f} MB free on its device)" if free < (64 << 20) else said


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

"""glTF textures: images decoded once (Pillow: PNG, JPEG, WebP), their means, and
core.materials.TextureRef for a textureInfo (sampler wrap modes, KHR_texture_transform)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pygltflib as gl
from PIL import Image

from lightbake.core.colour import levels, mean_rgb8
from lightbake.core.errors import InputError
from lightbake.core.materials import TextureRef

STAGE = "load"


def decode_image_u8(doc: gl.GLTF2, image_index: int, path: Path) -> np.ndarray:
    """(H, W, 4) uint8 RGBA, as stored."""
    where = f"{path}: /images/{image_index}"
    if not (0 <= image_index < len(doc.images)):
        raise InputError(STAGE, f"{path}: image {image_index} does not exist (there are {len(doc.images)})")
    img = doc.images[image_index]
    view = doc.bufferViews[img.bufferView] if img.bufferView is not None else None
    if view is None:
        raise InputError(STAGE, f"{where} has no data")
    raw = (doc.binary_blob() or b"")[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]
    try:
        with Image.open(io.BytesIO(raw)) as im:
            if im.width * im.height > 1 << 28:
                raise InputError(STAGE, f"{where}: {im.width}x{im.height} image is too large")
            return np.asarray(im.convert("RGBA"), np.uint8)
    except InputError:
        raise
    except Exception as e:
        raise InputError(STAGE, f"{where}: cannot decode image ({type(e).__name__}: {e})") from None


def decoded_image(doc, src: int, path, cache: dict, colour: bool) -> dict:
    """An image decoded once per (image, colour space): {"image": (H, W, 4) uint8 as stored,
    "levels": (256, 4) float32, what its values mean (colour.levels: linear RGB for colour maps,
    alpha as stored), "mean": mean linear RGB over its pixels, float64}."""
    key = (src, colour)
    if key not in cache:
        rgba = decode_image_u8(doc, src, path)
        cache[key] = {"image": rgba, "levels": levels(colour), "mean": mean_rgb8(rgba, colour)}
    return cache[key]


WEBP = "EXT_texture_webp"


def texture_image(doc: gl.GLTF2, texture_index: int):
    """The image a texture shows (None for none): its `source`, or, where it has none, its
    EXT_texture_webp source (a texture that lists both keeps `source` as its fallback: the same
    picture; Pillow decodes either)."""
    tex = doc.textures[texture_index]
    if tex.source is not None:
        return tex.source
    return ((tex.extensions or {}).get(WEBP) or {}).get("source")


def texture_mean(doc, info, path, cache) -> np.ndarray | None:
    """Mean linear RGB of the (colour) texture named by a textureInfo, or None."""
    if info is None or info.index is None:
        return None
    if not (0 <= info.index < len(doc.textures)):
        raise InputError(STAGE, f"{path}: texture {info.index} does not exist (there are {len(doc.textures)})")
    src = texture_image(doc, info.index)
    return None if src is None else decoded_image(doc, src, path, cache, True)["mean"]


def texture_ref(doc, info, path, cache, colour: bool):
    """A core.materials.TextureRef for a textureInfo (None without one): the image decoded once, from
    sRGB for colour maps; the sampler's wrap modes; KHR_texture_transform."""
    if info is None or info.index is None:
        return None
    tex = doc.textures[info.index]
    src = texture_image(doc, info.index)
    if src is None:
        return None
    decoded = decoded_image(doc, src, path, cache, colour)
    sampler = doc.samplers[tex.sampler] if tex.sampler is not None else None
    tex_coord = info.texCoord or 0
    transform = None
    tt = (getattr(info, "extensions", None) or {}).get("KHR_texture_transform")
    if tt:
        ox, oy = tt.get("offset", [0.0, 0.0])
        r = float(tt.get("rotation", 0.0))
        sx, sy = tt.get("scale", [1.0, 1.0])
        c, s = np.cos(r), np.sin(r)
        # The extension's T * R * S, with R = [[c, s], [-s, c]]
        transform = np.array([[c * sx, s * sy, ox], [-s * sx, c * sy, oy]], np.float64)
        tex_coord = tt.get("texCoord", tex_coord)
    return TextureRef(image=decoded["image"], levels=decoded["levels"], wrap_s=getattr(sampler, "wrapS", None) or 10497,
                      wrap_t=getattr(sampler, "wrapT", None) or 10497, tex_coord=int(tex_coord), transform=transform)

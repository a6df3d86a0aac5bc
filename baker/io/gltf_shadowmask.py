"""The shadowmask's place in the glTF output (issue 29; io.export calls these): the 8-bit linear
RGBA textures, each lightmapped material's extras.lightbake.shadowmask and each shadowmask
light's extras.lightbake.shadowmask_channel, merged into what extras already hold."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import OutputError
from lightbake.io import gltfdoc
from lightbake.io.images import encode_shadowmask

STAGE = "export"


def with_png(shadowmask: dict | None) -> dict | None:
    """The export's shadowmask argument ({"images": per atlas (H, W, 4) float32 in [0, 1],
    "lights": [(glTF light, glTF node, channel)]}) with "png": each atlas's encoded bytes."""
    if shadowmask is None or "png" in shadowmask:
        return shadowmask
    return {**shadowmask, "png": [encode_shadowmask(img) for img in shadowmask["images"]]}


def grow_to(shadowmask: dict | None, sizes, padded) -> dict | None:
    """The images grown from the atlases' sizes (a, 2) (width, height) to padded (a, 2) at the
    right and bottom, their edge texels repeated, as io.export.pad_to_blocks grows the lightmaps."""
    if shadowmask is None:
        return None
    grown = [np.pad(img, ((0, int(p[1] - o[1])), (0, int(p[0] - o[0])), (0, 0)), mode="edge")
             for img, o, p in zip(shadowmask["images"], np.asarray(sizes, np.int64), np.asarray(padded, np.int64))]
    return {**{k: v for k, v in shadowmask.items() if k != "png"}, "images": grown}  # bytes of the old size dropped


def add_shadowmask(blob: gltfdoc.Blob, shadowmask: dict) -> list:
    """Each atlas's shadowmask PNG added to the blob as image and texture `shadowmaskK` (the
    lightmaps' clamping sampler), and the lights' channels marked (mark_shadowmask_lights);
    returns the texture indices, for mark_material."""
    pngs = with_png(shadowmask)["png"]
    mark_shadowmask_lights(blob.doc, shadowmask["lights"])
    return [int(gltfdoc.add_png_image(blob, png, f"shadowmask{k}")) for k, png in enumerate(pngs)]


def merge_lightbake(obj, keys: dict) -> None:
    """Merge keys into obj's extras.lightbake (a pygltflib object, or a dict such as a
    KHR_lights_punctual light), keeping every other key of extras and of extras.lightbake."""
    extras = obj.get("extras") if isinstance(obj, dict) else obj.extras
    extras = dict(extras) if isinstance(extras, dict) else {}
    own = extras.get("lightbake")
    extras["lightbake"] = {**(own if isinstance(own, dict) else {}), **keys}
    if isinstance(obj, dict):
        obj["extras"] = extras
    else:
        obj.extras = extras


def mark_material(material: gl.Material, texture: int) -> None:
    """A lightmapped material's extras.lightbake.shadowmask = {"index": texture, "texCoord": 1}."""
    merge_lightbake(material, {"shadowmask": {"index": int(texture), "texCoord": 1}})


def mark_shadowmask_lights(doc: gl.GLTF2, lights) -> None:
    """Each shadowmask light's extras.lightbake.shadowmask_channel (0-3: R, G, B, A of the
    materials' extras.lightbake.shadowmask texture). lights: (glTF light index, glTF node index,
    channel) triples. Where one KHR_lights_punctual light is placed by several nodes that got
    different channels, the channel goes on each node's extras.lightbake instead (an engine reads
    the node's first, then the light's)."""
    defs = ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights") or []
    by_light = {}
    for light, node, channel in lights:
        by_light.setdefault(int(light), []).append((int(node), int(channel)))
    for light, placed in by_light.items():
        if not 0 <= light < len(defs):
            raise OutputError(STAGE, f"shadowmask: light {light} is not in KHR_lights_punctual's {len(defs)} lights")
        if len({c for _, c in placed}) == 1:
            merge_lightbake(defs[light], {"shadowmask_channel": placed[0][1]})
        else:
            for node, channel in placed:
                merge_lightbake(doc.nodes[node], {"shadowmask_channel": channel})


def write_bytes(data: bytes, path: str | os.PathLike) -> None:
    """Bytes at path, atomically (a temporary file renamed into place): the shadowmask PNGs."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()

"""Issue 29's outputs in the glTF (io.export calls these), merged into what extras already hold:
- the shadowmask: per atlas an 8-bit linear RGBA texture, each lightmapped material's
  extras.lightbake.shadowmask = {"index", "texCoord": 1}, each shadowmask light's
  extras.lightbake.shadowmask_channel;
- light layers: per atlas and layer an 8-bit sRGB texture of value / intensity (the MOZ_lightmap
  encoding, intensity the layer's largest value) and OUT_lightmapK_LAYER.exr, each lightmapped
  material's extras.lightbake.layers = [{"name", "index", "intensity", "exr"}] in the layers' order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import OutputError
from lightbake.io import gltfdoc
from lightbake.io.images import encode_png, encode_shadowmask

STAGE = "export"


def with_png(shadowmask: dict | None) -> dict | None:
    """The export's shadowmask argument ({"images": per atlas (H, W, 4) float32 in [0, 1],
    "lights": [(glTF light, glTF node, channel)]}) with "png": each atlas's encoded bytes."""
    if shadowmask is None or "png" in shadowmask:
        return shadowmask
    return {**shadowmask, "png": [encode_shadowmask(img) for img in shadowmask["images"]]}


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


def layer_intensity(images: list) -> float:
    """The 8-bit encoding's intensity of one layer (its images per atlas): its largest value, 1
    where it is black."""
    top = max((float(np.max(img)) for img in images), default=0.0)
    return top if top > 0 else 1.0


def with_layer_files(layers: dict | None, folder: Path, stem: str) -> tuple:
    """(layers with "exr": per layer per atlas the EXR's file name, the EXRs' paths in the same
    order, flat). layers: {"names": [layer names], "images": per layer per atlas (H, W, 3)
    float32, the lightmap's units}."""
    if layers is None:
        return None, []
    paths = [[folder / f"{stem}_lightmap{k}_{name}.exr" for k in range(len(row))]
             for name, row in zip(layers["names"], layers["images"])]
    return {**layers, "exr": [[p.name for p in row] for row in paths]}, [p for row in paths for p in row]


def add_layers(blob: gltfdoc.Blob, layers: dict) -> list:
    """Per atlas the materials' extras.lightbake.layers list, each layer's 8-bit sRGB PNG of
    value / intensity added to the blob as texture `lightmapK_LAYER`."""
    entries = [[] for _ in layers["images"][0]] if layers["images"] else []
    for name, row, exr in zip(layers["names"], layers["images"], layers["exr"]):
        intensity = layer_intensity(row)
        for k, img in enumerate(row):
            texture = int(gltfdoc.add_png_image(blob, encode_png(img, intensity), f"lightmap{k}_{name}"))
            entries[k].append({"name": name, "index": texture, "intensity": intensity, "exr": exr[k]})
    return entries


class ModeOutputs:
    """What build_document adds for a bake's shadowmask and layers (either may be None)."""

    def __init__(self, blob: gltfdoc.Blob, shadowmask: dict | None, layers: dict | None):
        self.mask = add_shadowmask(blob, shadowmask) if shadowmask is not None else None
        self.layers = add_layers(blob, layers) if layers is not None else None
        self.textures = list(self.mask or []) + [e["index"] for row in self.layers or [] for e in row]

    def mark(self, material: gl.Material, k: int) -> None:
        """Material of atlas k: its extras.lightbake.shadowmask and layers."""
        if self.mask is not None:
            mark_material(material, self.mask[k])
        if self.layers is not None:
            merge_lightbake(material, {"layers": self.layers[k]})

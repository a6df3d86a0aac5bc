"""Lighting settings as games mix them (issue 29): per light, a bake mode and a layer; per node,
whether it gets a lightmap, is baked at all, casts shadows, and its share of the texel density.

Where they come from (io.gltf_settings reads them): a glTF object's `extras`, as a nested
`{"lightbake": {"mode": "indirect"}}` or flat `lightbake_mode` keys (Blender's custom properties,
exported with Include > Custom Properties), and a `--settings` TOML file's `[[objects]]` tables.
This module holds the names, the defaults and the checks of single values, and the frozen
records the reader returns; nothing here reads a file.

Modes (LIGHT_MODES, their codes the index in it):
- baked: the light's direct and bounced light in the lightmap (what every bake did before).
- indirect: only its bounce in the lightmap; the engine draws its direct light in real time.
- shadowmask: as indirect, plus each texel's visibility of the light in a shadowmask channel.
- realtime: out of the bake entirely.

Range: a light's KHR_lights_punctual `range` in metres (a finite number > 0), for files whose
exporter writes none (Blender's): the bake windows the light by it as glTF says, the output's
light carries it (so an engine bounds the light alike), and shadowmask lights whose ranges keep
them apart may share a channel (stages.shadowmask_channels).

Layers: a light (or an emissive material) belongs to one named layer, "default" unless it says
otherwise; a layer name is a non-empty string of letters, digits, '_', '-' and '.', not starting
with '.' (it goes into file names, OUT_lightmapK_LAYER.exr), at most 64 characters.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

LIGHT_MODES = ("baked", "indirect", "shadowmask", "realtime")
BAKED, INDIRECT, SHADOWMASK, REALTIME = range(4)
DEFAULT_LIGHT_MODE = "baked"  # the future --light-mode's default: every bake before issue 29
DEFAULT_LAYER = "default"

# The keys each kind of object may carry, nested under "lightbake" or flat as "lightbake_KEY".
LIGHT_KEYS = ("mode", "layer", "range")
NODE_KEYS = ("lightmap", "static", "cast_shadows", "scale")
MATERIAL_KEYS = ("layer",)
# Keys lightbake itself writes into its outputs' extras.lightbake (io.export; issue 29's outputs
# to come: shadowmask, layers, shadowmask_channel): not settings, skipped when an output is read
# again, so that a baked file can be baked anew.
OUTPUT_KEYS = {"material": ("lightmap", "texCoord", "encoding", "rgbm_range", "decode", "directional", "shadowmask",
                            "layers", "ktx2_hdr", "ktx2_hdr_encoding"),
               "light": ("shadowmask_channel", "intensity_scale", "spot_model"), "node": ("shadowmask_channel",)}
# A node's defaults: lightmapped, baked, casting shadows, at the atlas's own density.
NODE_DEFAULTS = {"lightmap": True, "static": True, "cast_shadows": True, "scale": 1.0}
BOOLEAN_KEYS = ("lightmap", "static", "cast_shadows")

_LAYER_NAME = re.compile(r"\w[\w.\-]{0,63}")


class ValueProblem(ValueError):
    """A setting's value is wrong; the message says what it must be (the caller adds where)."""


def check_value(key: str, value, integer_booleans: bool = True):
    """The value of setting `key` as the records hold it, or ValueProblem. Booleans: True/False,
    and with integer_booleans (glTF extras) the integers 0 and 1, which Blender's exporter writes
    for a boolean custom property; no other number. scale: a finite number > 0. mode: one of
    LIGHT_MODES. layer: see the module docstring."""
    if key == "mode":
        if not isinstance(value, str) or value not in LIGHT_MODES:
            raise ValueProblem(f"is {value!r}, not a light mode (one of {', '.join(LIGHT_MODES)})")
        return value
    if key == "layer":
        if not isinstance(value, str):
            raise ValueProblem(f"is {value!r}, not a string (a layer's name)")
        if not _LAYER_NAME.fullmatch(value):
            raise ValueProblem(f"is {value!r}: a layer's name is 1 to 64 letters, digits, '_', '-' or '.', "
                               "not starting with '.'")
        return value
    if key == "range":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueProblem(f"is {value!r}, not a finite number > 0 (the light's range in metres)")
        return float(value)
    if key in BOOLEAN_KEYS:
        if isinstance(value, bool):
            return value
        if integer_booleans and isinstance(value, int) and value in (0, 1):
            return bool(value)
        also = " (or 0 or 1, as Blender writes a boolean)" if integer_booleans else ""
        raise ValueProblem(f"is {value!r}, not true or false{also}")
    if key == "scale":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueProblem(f"is {value!r}, not a finite number > 0 (the texel density's factor)")
        return float(value)
    raise ValueProblem("is not a lightbake setting")  # callers check the key first; kept for safety


@dataclass(frozen=True)
class ObjectRule:
    """One `[[objects]]` table of a --settings TOML file: `match`, a glob (fnmatch, case-sensitive)
    on node names, and the settings it gives the nodes it matches (a dict of checked values, of
    NODE_KEYS and LIGHT_KEYS; light keys apply to the light a matched node places). index: the
    table's position in the file (0-based); source: the file's path."""

    match: str
    values: dict
    index: int
    source: str


@dataclass(frozen=True)
class LightSettings:
    """k punctual lights, in the order io.gltf_lights.read_lights lists them (the default scene's
    visible light nodes, depth first).

    names: the lights' names as read_lights gives them; node: (k,) int32 the glTF node placing
    the light; light: (k,) int32 its index in KHR_lights_punctual's `lights`; mode: (k,) int8 an
    index into LIGHT_MODES; layer: (k,) int32 an index into LightingSettings.layers; mode_from: k
    strings, where the mode came from: 'settings' (an [[objects]] rule), 'light' (the
    KHR_lights_punctual light's extras), 'node' (the light node's extras) or 'default';
    range: (k,) float64 the `range` setting in metres, inf where none is given (the light's own
    glTF range then stands).
    """

    names: list
    node: np.ndarray
    light: np.ndarray
    mode: np.ndarray
    layer: np.ndarray
    mode_from: list
    range: np.ndarray

    def __len__(self):
        return len(self.node)

    def mode_names(self) -> list:
        return [LIGHT_MODES[m] for m in self.mode]


@dataclass(frozen=True)
class NodeSettings:
    """Per glTF node (n nodes of the document, every one, in the document's order), after
    inheritance: a node takes its parent's settings unless its own extras or an [[objects]] rule
    say otherwise (a rule wins over the node's extras, as the command line's settings win over
    the file's).

    lightmap, static, cast_shadows: (n,) bool; scale: (n,) float64, the factor on the atlas's
    texel density (1: the atlas's own); given: (n,) bool, the node's own extras or a rule set at
    least one key (for the report's list of objects that got anything but the default, use
    `changed`).
    """

    lightmap: np.ndarray
    static: np.ndarray
    cast_shadows: np.ndarray
    scale: np.ndarray
    given: np.ndarray

    def __len__(self):
        return len(self.lightmap)

    def changed(self) -> np.ndarray:
        """(n,) bool: the nodes whose settings differ from NODE_DEFAULTS (own or inherited)."""
        return ~(self.lightmap & self.static & self.cast_shadows & (self.scale == 1.0))

    def for_instances(self, instance_node: np.ndarray) -> "NodeSettings":
        """The same records per primitive instance: instance_node (p,) int32, Instances.node."""
        i = np.asarray(instance_node, np.int64)
        return NodeSettings(lightmap=self.lightmap[i], static=self.static[i], cast_shadows=self.cast_shadows[i],
                            scale=self.scale[i], given=self.given[i])


@dataclass(frozen=True)
class LightingSettings:
    """What io.gltf_settings.read_lighting_settings found.

    lights: LightSettings; nodes: NodeSettings (per glTF node; `nodes.for_instances(Instances.node)`
    per primitive instance); material_layer: (m,) int32 per glTF material, an index into layers
    (it matters for emissive materials only: their light is always baked, into that layer);
    layers: tuple of layer names, DEFAULT_LAYER first, then the others in order of first use
    (lights, then materials).
    """

    lights: LightSettings
    nodes: NodeSettings
    material_layer: np.ndarray
    layers: tuple

    def light_layer_names(self) -> list:
        return [self.layers[k] for k in self.lights.layer]

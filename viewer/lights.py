"""Punctual lights as the viewer draws them (issue 29's light modes) and light layers, read from the files alone.

Light modes (issue 29, the lights' extras.lightbake.mode): a `baked` light (and a light that says
nothing: every bake before the modes) is not drawn, its light being in the lightmap; `indirect`,
`shadowmask` and `realtime` lights are drawn as an engine draws punctual lights on a lightmapped
surface, per pixel: base colour x E / pi added to the lightmap's, E = I cos(theta) x falloff, the
falloff KHR_lights_punctual's inverse square with the range window and spot cone as stages.direct
bakes them (DIRECT_GLSL). A `shadowmask` light is multiplied by its channel
(extras.lightbake.shadowmask_channel) of the material's shadowmask texture (TEXCOORD_1, linear,
read bilinearly); `indirect` and `realtime` lights are drawn unshadowed (the viewer has no shadow
maps). A `shadowmask` light with no channel fell back to baked: not drawn. Only lightmapped
primitives take them (the others show their base colour unlit). At most MAX_LIGHTS.

A drawn light is drawn as the bake read it, so that its direct light joins its lightmap: its
intensity times extras.lightbake.intensity_scale (a Blender file's lights, read in Blender's units:
1/683 in blender-spec), and a spot with extras.lightbake.spot_model "blender" by Cycles' cone
(stages.direct.spot_falloff's SPOT_BLENDER: cos x smoothstep over (1 - cos outer) x blend).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

LIGHT_MODES = ("baked", "indirect", "shadowmask", "realtime")


@dataclass
class Light:
    """A KHR_lights_punctual light placed by a node, in world space, and how lightbake baked it.

    kind: 'point', 'spot' or 'directional'; position (3,); direction (3,) unit, the way the light
    travels (the node's -Z); rgb (3,) colour x intensity as the file states it (candela, lux);
    range metres (inf: none); inner, outer: cone angles (radians); mode: extras.lightbake.mode
    (baked when absent: every bake before issue 29); channel: extras.lightbake.shadowmask_channel
    (the node's, else the light's; -1: none); scale: extras.lightbake.intensity_scale (1 when
    absent), the factor from rgb to the intensity the bake used; spot_model: 'gltf'
    (KHR_lights_punctual's squared ramp) or 'blender' (extras.lightbake.spot_model: Cycles' cone)."""

    name: str
    kind: str
    position: np.ndarray
    direction: np.ndarray
    rgb: np.ndarray
    range: float
    inner: float
    outer: float
    mode: str = "baked"
    channel: int = -1
    scale: float = 1.0
    spot_model: str = "gltf"


def _lightbake_key(extras, key: str):
    """extras.lightbake.KEY, else the flat extras.lightbake_KEY, else None."""
    if not isinstance(extras, dict):
        return None
    nested = extras.get("lightbake")
    if isinstance(nested, dict) and key in nested:
        return nested[key]
    return extras.get(f"lightbake_{key}")


def read_light(doc, node, i: int, world: np.ndarray, notes: list) -> Light | None:
    """The light node i places (None for none or a broken reference, with a note)."""
    ext = (node.extensions or {}).get("KHR_lights_punctual")
    if not isinstance(ext, dict):
        return None
    defs = ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights") or []
    li = ext.get("light")
    if not isinstance(li, int) or not 0 <= li < len(defs) or not isinstance(defs[li], dict):
        notes.append(f"node {i}: KHR_lights_punctual light {li!r} is not in the file's {len(defs)} lights")
        return None
    d = defs[li]
    kind = d.get("type")
    if kind not in ("point", "spot", "directional"):
        notes.append(f"light {li}: type {kind!r} not drawn")
        return None
    name = d.get("name") or node.name or f"light{li}"
    mode = _lightbake_key(d.get("extras"), "mode")
    if mode is None:
        mode = _lightbake_key(node.extras, "mode")
    mode = "baked" if mode is None else mode
    if mode not in LIGHT_MODES:
        notes.append(f"light {name!r}: unknown extras.lightbake.mode {mode!r}, taken as baked")
        mode = "baked"
    channel = _lightbake_key(node.extras, "shadowmask_channel")
    if channel is None:
        channel = _lightbake_key(d.get("extras"), "shadowmask_channel")
    channel = channel if isinstance(channel, int) and not isinstance(channel, bool) and 0 <= channel < 4 else -1
    direction = world[:3, :3] @ np.array([0.0, 0.0, -1.0])
    direction /= max(float(np.linalg.norm(direction)), 1e-300)
    spot = d.get("spot") or {}
    rng = d.get("range")
    scale = _lightbake_key(d.get("extras"), "intensity_scale")
    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not np.isfinite(scale) or scale < 0:
        if scale is not None:
            notes.append(f"light {name!r}: extras.lightbake.intensity_scale {scale!r} is not a number >= 0, taken as 1")
        scale = 1.0
    spot_model = "blender" if _lightbake_key(d.get("extras"), "spot_model") == "blender" else "gltf"
    return Light(name, kind, world[:3, 3].copy(), direction,
                 np.asarray(d.get("color", [1.0, 1.0, 1.0]), float)[:3] * float(d.get("intensity", 1.0)),
                 float(rng) if isinstance(rng, (int, float)) and rng > 0 else np.inf,
                 float(spot.get("innerConeAngle", 0.0)), float(spot.get("outerConeAngle", np.pi / 4)), mode, channel,
                 float(scale), spot_model)


MAX_LIGHTS = 16  # punctual lights the viewer draws (indirect, shadowmask, realtime)
LIGHT_KINDS = ("point", "spot", "directional")
SPOT_SPREAD_MIN = 1e-4  # cos(inner) - cos(outer) at least this, as stages.direct.spot_falloff
# E / pi of the drawn lights at a world point with normal n: KHR_lights_punctual's I / d^2, its
# range window (clamp(1 - (d / range)^4, 0, 1))^2 (squared, as stages.direct bakes it and three.js
# draws it), its spot falloff clamp(cos x scale + offset, 0, 1)^2 (or, light_blender, Cycles' cos x
# smoothstep of the same clamp, its scale and offset from (1 - cos outer) x blend), times the
# shadowmask channel.
DIRECT_GLSL = """
#define MAX_LIGHTS """ + str(MAX_LIGHTS) + """
uniform int light_count; uniform int light_kind[MAX_LIGHTS]; uniform int light_channel[MAX_LIGHTS];
uniform vec3 light_pos[MAX_LIGHTS]; uniform vec3 light_dir[MAX_LIGHTS]; uniform vec3 light_rgb[MAX_LIGHTS];
uniform float light_range[MAX_LIGHTS];  // 0: none
uniform vec2 light_cone[MAX_LIGHTS];  // spot: scale, offset on cos(angle off the axis)
uniform int light_blender[MAX_LIGHTS];  // spot: 1 for Cycles' cone (extras.lightbake.spot_model)
uniform sampler2D shadowmask; uniform bool has_sm;
vec3 direct_light(vec3 p, vec3 n, vec2 uv1) {
    vec4 mask = has_sm ? texture(shadowmask, uv1) : vec4(1.0);
    vec3 sum = vec3(0.0);
    for (int i = 0; i < light_count; ++i) {
        vec3 l; float falloff = 1.0;
        if (light_kind[i] == 2) l = -light_dir[i];
        else {
            vec3 w = light_pos[i] - p;
            float d2 = max(dot(w, w), 1e-20), d = sqrt(d2);
            l = w / d;
            falloff = 1.0 / d2;
            if (light_range[i] > 0.0) {
                float r = d / light_range[i];
                float win = clamp(1.0 - r * r * r * r, 0.0, 1.0);
                falloff *= win * win;
            }
            if (light_kind[i] == 1) {
                float c = dot(light_dir[i], -l);
                float a = clamp(c * light_cone[i].x + light_cone[i].y, 0.0, 1.0);
                falloff *= light_blender[i] == 1 ? (c > 0.0 ? c * a * a * (3.0 - 2.0 * a) : 0.0) : a * a;
            }
        }
        float seen = (light_channel[i] >= 0 && has_sm) ? mask[light_channel[i]] : 1.0;
        sum += light_rgb[i] * (max(dot(n, l), 0.0) * falloff * seen);
    }
    return sum * 0.31830988618;  // / pi: the lightmap's units
}
"""


def light_uniforms(p, lights: list) -> None:
    """The drawn lights (drawn_lights) into program p's DIRECT_GLSL arrays, padded to MAX_LIGHTS."""
    kind, channel = np.zeros(MAX_LIGHTS, np.int32), np.full(MAX_LIGHTS, -1, np.int32)
    blender = np.zeros(MAX_LIGHTS, np.int32)
    pos, direction, rgb = (np.zeros((MAX_LIGHTS, 3), np.float32) for _ in range(3))
    rng, cone = np.zeros(MAX_LIGHTS, np.float32), np.zeros((MAX_LIGHTS, 2), np.float32)
    for i, light in enumerate(lights):
        kind[i] = LIGHT_KINDS.index(light.kind)
        channel[i] = light.channel if light.mode == "shadowmask" else -1
        pos[i], direction[i], rgb[i] = light.position, light.direction, light.rgb * light.scale
        rng[i] = light.range if np.isfinite(light.range) else 0.0
        if light.spot_model == "blender":  # stages.direct.spot_falloff: blend = 1 - inner / outer
            blend = 1.0 - light.inner / light.outer if light.outer > 0 else 0.0
            spread = (1.0 - np.cos(light.outer)) * blend
            blender[i] = 1
        else:
            spread = np.cos(light.inner) - np.cos(light.outer)
        scale = 1.0 / max(spread, SPOT_SPREAD_MIN)
        cone[i] = scale, -np.cos(light.outer) * scale
    p["light_count"].value = len(lights)
    for name, values in (("light_kind", kind), ("light_channel", channel), ("light_pos", pos),
                         ("light_dir", direction), ("light_rgb", rgb), ("light_range", rng), ("light_cone", cone),
                         ("light_blender", blender)):
        if name in p:
            p[name].write(values.tobytes())


def drawn_lights(view) -> list:
    """The lights of a scene.View the renderer draws (see the docstring above): indirect, realtime, and
    shadowmask ones with a channel, at most MAX_LIGHTS (the rest left out, with a warning)."""
    drawn = [light for light in view.lights if light.mode in ("indirect", "realtime")
             or (light.mode == "shadowmask" and light.channel >= 0)]
    for light in view.lights:
        if light.mode == "shadowmask" and light.channel < 0:
            log.warning("viewer: light %r is in shadowmask mode without extras.lightbake.shadowmask_channel: "
                        "taken as baked (not drawn)", light.name)
    if len(drawn) > MAX_LIGHTS:
        log.warning("viewer: %d lights to draw, the first %d drawn", len(drawn), MAX_LIGHTS)
    return drawn[:MAX_LIGHTS]


# Light layers (issue 29, part 3; lightbake --layers): a lightmapped material's
# extras.lightbake.layers [{"name", "index", "intensity", "exr"}], each an 8-bit sRGB texture of
# value / intensity on TEXCOORD_1. Given weights by name (--layer NAME=WEIGHT; a layer not named
# keeps weight 1, so no weights is the full bake, which the MOZ_lightmap texture already holds),
# the lightmap drawn is sum_k weight_k x intensity_k x texture_k, each read with the lightmap's
# filter (light_tap), at most MAX_LAYERS a material.
MAX_LAYERS = 8
LAYER_UNIT = 10  # texture units LAYER_UNIT .. LAYER_UNIT + MAX_LAYERS - 1
LAYERS_GLSL = ("uniform int layer_count; uniform float layer_scale[" + str(MAX_LAYERS) + "];\n"
               + "".join(f"uniform sampler2D layer{i};\n" for i in range(MAX_LAYERS))
               + "vec3 layer_light(vec2 uv) {\n    vec3 s = vec3(0.0);\n"
               + "".join(f"    if (layer_count > {i}) s += layer_scale[{i}] * light_tap(layer{i}, uv).rgb;\n"
                         for i in range(MAX_LAYERS))
               + "    return s;\n}\n")


def layer_uniforms(p, draw, textures: list, white, weights: dict | None) -> None:
    """A draw's layers into program p's LAYERS_GLSL (none unless weights were given)."""
    layers = draw.layers if weights else ()
    scale = np.zeros(MAX_LAYERS, np.float32)
    for i in range(MAX_LAYERS):
        if i < len(layers):
            name, texture, intensity = layers[i]
            scale[i] = weights.get(name, 1.0) * intensity
            textures[texture].use(LAYER_UNIT + i)
        else:
            white.use(LAYER_UNIT + i)
        if f"layer{i}" in p:
            p[f"layer{i}"].value = LAYER_UNIT + i
    p["layer_count"].value = len(layers)
    if "layer_scale" in p:
        p["layer_scale"].write(scale.tobytes())

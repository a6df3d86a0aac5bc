"""Lights of a glTF scene: KHR_lights_punctual, read in the file's stated units (candela, lux)
or, for files Blender's exporter wrote, converted back to Blender's own (light_convention,
README "Units"); and EXT_lights_image_based's irradiance as a core.sky.Environment."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.data import DIRECTIONAL, POINT, SPOT, SPOT_BLENDER, SPOT_GLTF, Lights
from lightbake.core.errors import InputError, SettingsError
from lightbake.core.settings import LIGHT_UNITS
from lightbake.core.sky import from_irradiance_sh

STAGE = "load"

BLENDER_GENERATOR = "Khronos glTF Blender I/O"

# What Blender 3.4's exporter does to a light of P watts (point, spot) or S W/m^2 (sun), measured
# against Cycles (benchmarks/light_units.py): Cycles shows a point light as radiant intensity
# P / (4 pi) and a sun as irradiance S, in the units of emission strength. The exporter writes
# SPEC: 683 P / (4 pi) cd, 683 S lx; COMPAT: P / (4 pi), S; RAW: P, S. Emission strength is
# exported unchanged in every mode. Factors from the file's number to Cycles' units:
_BLENDER_FACTORS = {  # mode: (point and spot, directional)
    "blender-spec": (1 / 683.0, 1 / 683.0),
    "blender-compat": (1.0, 1.0),
    "blender-raw": (1 / (4 * np.pi), 1.0),
}

# The exporter's history (KhronosGroup/glTF-Blender-IO): before its lighting modes (pull request
# 1760, first shipped as v3.4 with Blender 3.4) it wrote a light's Blender strength unchanged, P
# watts and S W/m^2, what the later RAW mode writes (its tooltip: "Blender lighting strengths with
# no conversion"; issue 1064 shows a 2.82 export of a 200 W point light as 200). From v3.4 the
# mode is a choice at export whose default is SPEC; the file does not record it.
LIGHTING_MODES_SINCE = (3, 4, 0)


def blender_exporter_version(doc: gl.GLTF2) -> tuple | None:
    """(major, minor, patch) of the Blender exporter that wrote doc, () for Blender's exporter of
    an unreadable version, None for another generator."""
    gen = (doc.asset.generator or "") if doc.asset else ""
    if not gen.startswith(BLENDER_GENERATOR):
        return None
    tail = gen[len(BLENDER_GENERATOR):].strip().lstrip("vV")
    parts = []
    for piece in tail.split(".")[:3]:
        digits = "".join(itertools.takewhile(str.isdigit, piece))
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts + [0] * (3 - len(parts))) if parts else ()


def light_convention(doc: gl.GLTF2, light_units: str) -> str:
    """The convention to read lights with: 'auto' is, for a file Blender's exporter wrote,
    blender-raw before v3.4 (it wrote Blender's numbers) and blender-spec (the default mode) from
    v3.4 on, or when the version cannot be read; gltf (as stated: candela, lux, nits) otherwise."""
    if light_units not in LIGHT_UNITS:
        raise SettingsError("settings", f"light units must be one of {', '.join(LIGHT_UNITS)}, not {light_units!r}")
    if light_units != "auto":
        return light_units
    version = blender_exporter_version(doc)
    if version is None:
        return "gltf"
    return "blender-raw" if version and version < LIGHTING_MODES_SINCE else "blender-spec"


def image_based_light(doc: gl.GLTF2, path: Path):
    """The scene's EXT_lights_image_based light as a sky.Environment, or None."""
    if not doc.scenes:
        return None
    scene = doc.scenes[doc.scene if doc.scene is not None and 0 <= doc.scene < len(doc.scenes) else 0]
    ref = (scene.extensions or {}).get("EXT_lights_image_based")
    if not ref:
        return None
    root = (doc.extensions or {}).get("EXT_lights_image_based") or {}
    lights = root.get("lights", root.get("ibls")) or []  # the README's text says lights, its example ibls
    k = ref.get("light") if isinstance(ref, dict) else None
    where = f"{path}: /extensions/EXT_lights_image_based"
    if not isinstance(k, int) or not (0 <= k < len(lights)) or not isinstance(lights[k], dict):
        raise InputError(STAGE, f"{where}: the scene names light {k!r}, there are {len(lights)}")
    light = lights[k]
    try:
        coeffs = np.asarray(light.get("irradianceCoefficients"), np.float64)
    except (TypeError, ValueError):
        coeffs = None
    if coeffs is None or coeffs.size != 27 or not np.isfinite(coeffs).all():
        raise InputError(STAGE, f"{where}/lights/{k}/irradianceCoefficients must be 9 x 3 finite numbers")
    intensity = light.get("intensity", 1.0)
    rotation = light.get("rotation")
    if not isinstance(intensity, (int, float)) or not np.isfinite(intensity) or intensity < 0:
        raise InputError(STAGE, f"{where}/lights/{k}/intensity must be a number >= 0")
    if rotation is not None and (np.asarray(rotation).shape != (4,) or not np.isfinite(np.asarray(rotation, float)).all()):
        raise InputError(STAGE, f"{where}/lights/{k}/rotation must be a quaternion of 4 numbers")
    return from_irradiance_sh(coeffs, float(intensity), rotation)


def read_lights(doc: gl.GLTF2, nodes: list, path: Path, convention: str = "gltf") -> Lights:
    defs = ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights") or []
    rows = []
    for i, world in nodes:
        ext = (doc.nodes[i].extensions or {}).get("KHR_lights_punctual")
        if not ext:
            continue
        li = ext.get("light")
        if not isinstance(li, int) or not (0 <= li < len(defs)):
            raise InputError(STAGE, f"{path}: /nodes/{i}/extensions/KHR_lights_punctual/light is {li!r}, "
                                    f"there are {len(defs)} lights")
        d = defs[li]
        kind = {"point": POINT, "spot": SPOT, "directional": DIRECTIONAL}.get(d.get("type"))
        if kind is None:
            raise InputError(STAGE, f"{path}: /extensions/KHR_lights_punctual/lights/{li}/type is {d.get('type')!r}")
        colour = np.asarray(d.get("color", [1, 1, 1]), np.float64)[:3]
        intensity = float(d.get("intensity", 1.0))
        direction = world[:3, :3] @ np.array([0.0, 0.0, -1.0])
        direction /= max(np.linalg.norm(direction), 1e-300)
        spot = d.get("spot") or {}
        rng = d.get("range")
        rows.append((d.get("name") or doc.nodes[i].name or f"light{li}", kind, world[:3, 3].copy(), direction,
                     colour * intensity, float(rng) if rng else np.inf, float(spot.get("innerConeAngle", 0.0)),
                     float(spot.get("outerConeAngle", np.pi / 4))))
    cols = list(zip(*rows)) if rows else [[]] * 8
    kind = np.asarray(cols[1], np.int8)
    intensity = np.asarray(cols[4], np.float64).reshape(-1, 3)
    if convention in _BLENDER_FACTORS:
        local, sun = _BLENDER_FACTORS[convention]
        intensity = intensity * np.where(kind == DIRECTIONAL, sun, local)[:, None]
    model = np.full(len(kind), SPOT_BLENDER if convention in _BLENDER_FACTORS else SPOT_GLTF, np.int8)
    return Lights(names=list(cols[0]), kind=kind,
                  position=np.asarray(cols[2], np.float64).reshape(-1, 3),
                  direction=np.asarray(cols[3], np.float64).reshape(-1, 3),
                  intensity=intensity, range=np.asarray(cols[5], np.float64),
                  inner_cone=np.asarray(cols[6], np.float64), outer_cone=np.asarray(cols[7], np.float64),
                  spot_model=model)

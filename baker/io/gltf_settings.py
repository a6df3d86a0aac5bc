"""Reading the lighting settings of issue 29 (core.lighting_settings) from a glTF document's
`extras` and from a --settings TOML file's `[[objects]]` tables.

Where each is read:
- a light's mode, layer and range: the KHR_lights_punctual light's `extras` (Blender: a custom property
  of the light's data block), then the extras of the node placing it (Blender: one of the light
  object); the light's own first. A light says nothing: the default mode (the future
  --light-mode, "baked") and layer "default". Light settings are not inherited from parent nodes.
- a node's lightmap, static, cast_shadows and scale: its `extras` (Blender: an object's custom
  property), inherited by its children unless they say otherwise.
- a material's layer (for emissive materials): the material's `extras`.
Either form, on any of them: nested, `{"lightbake": {"mode": "indirect", "layer": "night"}}`, or
flat, `{"lightbake_mode": "indirect"}`; an object giving a key both ways must give it the same
value. Blender stores a boolean custom property as the integer 0 or 1: 0 and 1 read as false and
true, other numbers are refused. Extras keys that do not start with `lightbake` are not ours and
are left alone; a `lightbake` key that is no setting of that kind of object is refused, except
the keys lightbake's own outputs carry (core.lighting_settings.OUTPUT_KEYS: a baked file can be
baked again).
- a --settings TOML file: `[[objects]]` tables, each with `match`, an fnmatch glob on node names
  (case-sensitive: `"Chair*"`), and any of the node keys and light keys (the light keys set the
  light that a matched node places). A rule wins over the file's extras (the command line's
  settings win over the asset's); of two rules giving a node the same key, the later one wins. A
  glob that matches no node is a warning, not an error.

Bad values raise InputError (extras: the file, the node, light or material by index and name, and
the key) or SettingsError (TOML: the file, the table and the key), one line each.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError, SettingsError
from lightbake.core.lighting_settings import (
    DEFAULT_LAYER,
    DEFAULT_LIGHT_MODE,
    LIGHT_KEYS,
    LIGHT_MODES,
    MATERIAL_KEYS,
    NODE_DEFAULTS,
    NODE_KEYS,
    OUTPUT_KEYS,
    LightingSettings,
    LightSettings,
    NodeSettings,
    ObjectRule,
    ValueProblem,
    check_value,
)

STAGE = "load"
PREFIX = "lightbake"


def extras_settings(extras, allowed: tuple, where: str, kind: str, other: dict | None = None) -> dict:
    """The checked lightbake settings {key: value} of one object's extras (nested and flat).
    allowed: the keys this object may carry; where: '{file}: /nodes/3 'Chair'' for messages;
    kind: 'node', 'light', 'material' (for messages); other: keys of another kind this object
    must not carry, with the reason {key: why}, e.g. a light's mode on a node placing no light."""
    if not isinstance(extras, dict):
        return {}
    given = []  # (key, value, spelling)
    nested = extras.get(PREFIX)
    if nested is not None:
        if not isinstance(nested, dict):
            raise InputError(STAGE, f"{where} extras.{PREFIX} is {nested!r}, not an object of settings "
                                    f"(e.g. {{\"{allowed[0]}\": ...}})")
        given += [(k, v, f"extras.{PREFIX}.{k}") for k, v in nested.items()]
    given += [(k[len(PREFIX) + 1:], v, f"extras.{k}") for k, v in extras.items() if k.startswith(PREFIX + "_")]
    out, spelt = {}, {}
    for key, value, spelling in given:
        if key not in allowed and key in OUTPUT_KEYS.get(kind, ()) and spelling.startswith(f"extras.{PREFIX}."):
            continue  # written by lightbake's export: not a setting
        if key not in allowed:
            why = (other or {}).get(key) or f"not a setting of a {kind} (its keys: {', '.join(allowed)})"
            raise InputError(STAGE, f"{where} {spelling}: {why}")
        try:
            value = check_value(key, value)
        except ValueProblem as e:
            raise InputError(STAGE, f"{where} {spelling} {e}") from None
        if key in out and out[key] != value:
            raise InputError(STAGE, f"{where} {spelt[key]} is {out[key]!r} and {spelling} is {value!r}: give one")
        out[key], spelt[key] = value, spelling
    return out


def object_rules(values: dict, source: str | Path) -> list:
    """The [[objects]] tables of a parsed --settings TOML document (its other keys are the CLI's
    and are not looked at) as ObjectRules, checked (SettingsError on a bad one)."""
    tables = values.get("objects")
    if tables is None:
        return []
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise SettingsError("settings", f"{source}: objects must be [[objects]] tables (match = \"Chair*\", "
                                        "lightmap = false ...)")
    rules = []
    allowed = NODE_KEYS + LIGHT_KEYS
    for index, table in enumerate(tables):
        match = table.get("match")
        where = f"{source}: [[objects]] {index + 1}"
        if not isinstance(match, str) or not match:
            raise SettingsError("settings", f"{where}: match is {match!r}, not a glob on node names (match = \"Chair*\")")
        where += f" (match {match!r})"
        checked = {}
        for key, value in table.items():
            if key == "match":
                continue
            if key.replace("-", "_") not in allowed:
                raise SettingsError("settings", f"{where}: unknown key {key!r} (keys: match, {', '.join(allowed)})")
            try:
                checked[key.replace("-", "_")] = check_value(key.replace("-", "_"), value, integer_booleans=False)
            except ValueProblem as e:
                raise SettingsError("settings", f"{where}: {key} {e}") from None
        rules.append(ObjectRule(match=match, values=checked, index=index, source=str(source)))
    return rules


def read_toml(path: str | Path) -> dict:
    """The values of a --settings TOML file (SettingsError "settings: PATH: ..." if it is missing or
    not TOML); the CLI's defaults and the object rules both read it so."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser, from PyPI
        import tomli as tomllib
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SettingsError("settings", f"{path}: no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SettingsError("settings", f"{path}: not valid TOML ({e})") from None


def read_object_rules(path: str | Path) -> list:
    """object_rules of a --settings TOML file (SettingsError if it cannot be read)."""
    path = Path(path)
    return object_rules(read_toml(path), path)


def _parents(doc: gl.GLTF2) -> dict:
    parent = {}
    for p, n in enumerate(doc.nodes):
        for c in n.children or []:
            if isinstance(c, int) and not isinstance(c, bool) and 0 <= c < len(doc.nodes) and c != p:
                parent.setdefault(c, p)  # walk_nodes refuses a node with two parents
    return parent


def _parent_first(doc: gl.GLTF2, parent: dict) -> list:
    """Every node index, each after its parent (nodes caught in a cycle, which walk_nodes refuses,
    come last, as roots)."""
    children: dict = {}
    for c, p in parent.items():
        children.setdefault(p, []).append(c)
    order, seen = [], set()
    for start in [i for i in range(len(doc.nodes)) if i not in parent] + list(range(len(doc.nodes))):
        if start in seen:
            continue
        stack = [start]
        while stack:
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            order.append(i)
            stack.extend(reversed(children.get(i, [])))
    return order


def _light_of(doc: gl.GLTF2, i: int):
    ext = (doc.nodes[i].extensions or {}).get("KHR_lights_punctual") if isinstance(doc.nodes[i].extensions, dict) else None
    return ext.get("light") if isinstance(ext, dict) else None


def _emissive(material) -> bool:
    return any(float(x) > 0 for x in (material.emissiveFactor or [])) or material.emissiveTexture is not None


def read_lighting_settings(doc: gl.GLTF2, path: str | Path, nodes: list | None = None, rules: list = (),
                           default_mode: str = DEFAULT_LIGHT_MODE) -> tuple:
    """(LightingSettings, warnings) of a document. nodes: the (node index, world_from_object)
    pairs of io.gltf_nodes.walk_nodes (the lights are listed in their order, as read_lights
    lists them; None: walked here); rules: ObjectRules (read_object_rules); default_mode: the mode
    of a light that says nothing. warnings: strings (a glob that matches no node, a rule's light
    keys that reach no light, a layer on a material that emits nothing)."""
    if default_mode not in LIGHT_MODES:
        raise SettingsError("settings", f"light mode must be one of {', '.join(LIGHT_MODES)}, not {default_mode!r}")
    if nodes is None:
        from lightbake.io.gltf_nodes import walk_nodes
        nodes = list(walk_nodes(doc, Path(path)))
    warnings = []
    names = [n.name for n in doc.nodes]
    matched = [[i for i, name in enumerate(names) if isinstance(name, str) and fnmatch.fnmatchcase(name, r.match)]
               for r in rules]
    for r, hits in zip(rules, matched):
        if not hits:
            warnings.append(f"settings: {r.source}: [[objects]] {r.index + 1} match {r.match!r} matches no node of {path}")
        elif any(k in r.values for k in LIGHT_KEYS) and all(_light_of(doc, i) is None for i in hits):
            warnings.append(f"settings: {r.source}: [[objects]] {r.index + 1} match {r.match!r} gives "
                            f"{', '.join(k for k in LIGHT_KEYS if k in r.values)} but matches no light's node")
    ruled: dict = {}  # node index -> {key: value} from rules, later rules winning
    for r, hits in zip(rules, matched):
        for i in hits:
            ruled.setdefault(i, {}).update(r.values)

    light_only = {k: "a light's setting, and this node places no light" for k in LIGHT_KEYS}
    own: list = []
    for i, node in enumerate(doc.nodes):
        is_light = _light_of(doc, i) is not None
        own.append(extras_settings(node.extras, NODE_KEYS + LIGHT_KEYS if is_light else NODE_KEYS,
                                   f"{path}: /nodes/{i} '{node.name or ''}'", "node", None if is_light else light_only))

    parent = _parents(doc)
    n = len(doc.nodes)
    columns = {k: np.full(n, v, np.float64 if k == "scale" else bool) for k, v in NODE_DEFAULTS.items()}
    given = np.zeros(n, bool)
    for i in _parent_first(doc, parent):
        p = parent.get(i)
        values = {k: v for k, v in {**own[i], **ruled.get(i, {})}.items() if k in NODE_KEYS}
        given[i] = bool(values)
        for k in NODE_KEYS:
            columns[k][i] = values[k] if k in values else (columns[k][p] if p is not None else NODE_DEFAULTS[k])
    node_settings = NodeSettings(lightmap=columns["lightmap"], static=columns["static"],
                                 cast_shadows=columns["cast_shadows"], scale=columns["scale"], given=given)

    layers = [DEFAULT_LAYER]

    def layer_index(name: str) -> int:
        if name not in layers:
            layers.append(name)
        return layers.index(name)

    defs = ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights") or []
    rows = []
    for i, _ in nodes:
        li = _light_of(doc, i)
        if li is None:
            continue
        if not isinstance(li, int) or isinstance(li, bool) or not (0 <= li < len(defs)) or not isinstance(defs[li], dict):
            raise InputError(STAGE, f"{path}: /nodes/{i}/extensions/KHR_lights_punctual/light is {li!r}, "
                                    f"there are {len(defs)} lights")
        name = defs[li].get("name") or doc.nodes[i].name or f"light{li}"
        mine = extras_settings(defs[li].get("extras"), LIGHT_KEYS,
                               f"{path}: /extensions/KHR_lights_punctual/lights/{li} '{name}'", "light")
        on_node = {k: v for k, v in own[i].items() if k in LIGHT_KEYS}
        from_rule = {k: v for k, v in ruled.get(i, {}).items() if k in LIGHT_KEYS}
        mode, mode_from = default_mode, "default"
        for source, values in (("node", on_node), ("light", mine), ("settings", from_rule)):  # last wins
            if "mode" in values:
                mode, mode_from = values["mode"], source
        merged = {**{"layer": DEFAULT_LAYER, "range": np.inf}, **on_node, **mine, **from_rule}
        rows.append((name, i, li, LIGHT_MODES.index(mode), layer_index(merged["layer"]), mode_from, merged["range"]))
    cols = list(zip(*rows)) if rows else [[]] * 7
    lights = LightSettings(names=list(cols[0]), node=np.asarray(cols[1], np.int32), light=np.asarray(cols[2], np.int32),
                           mode=np.asarray(cols[3], np.int8), layer=np.asarray(cols[4], np.int32),
                           mode_from=list(cols[5]), range=np.asarray(cols[6], np.float64))

    material_layer = np.zeros(len(doc.materials), np.int32)
    for m, material in enumerate(doc.materials):
        values = extras_settings(material.extras, MATERIAL_KEYS, f"{path}: /materials/{m} '{material.name or ''}'",
                                 "material")
        if "layer" in values:
            material_layer[m] = layer_index(values["layer"])
            if not _emissive(material):
                warnings.append(f"load: {path}: /materials/{m} '{material.name or ''}' gives layer "
                                f"{values['layer']!r} but emits no light: a layer holds lights and emissive materials")
    return LightingSettings(lights=lights, nodes=node_settings, material_layer=material_layer,
                            layers=tuple(layers)), warnings

"""The add-on's settings.

Per object, light and material: lightbake's own settings (issue 29), stored as custom properties
under exactly the keys lightbake reads (core.lighting_settings: objects' lightmap, static,
cast_shadows, scale; lights' mode, layer and range; materials' layer), nested as `ID["lightbake"] =
{key: value}`. A plain File > Export > glTF 2.0 with Include > Custom Properties carries them into
the extras lightbake reads, so the command line gives the same bake. The panels' widgets are
properties with get/set functions: they store nothing of their own (a stored add-on property
would be exported too, as an extras key lightbake refuses). A flat `lightbake_KEY` property the
artist set by hand is read, and kept equal when the panel writes the key.

Per scene: the bake's settings (`Scene.lightmap_bake`, a property group; not prefixed
`lightbake`, so nothing reads it as a setting of lightbake's)."""

from __future__ import annotations

import re

import bpy

LIGHT_MODES = ("baked", "indirect", "shadowmask", "realtime")  # core.lighting_settings.LIGHT_MODES
NODE_DEFAULTS = {"lightmap": True, "static": True, "cast_shadows": True, "scale": 1.0}
LAYER_NAME = re.compile(r"\w[\w.\-]{0,63}")
PREFIX = "lightbake"


def read_setting(owner, key, default):
    """owner's lightbake setting `key`: nested first, then flat, else default."""
    group = owner.get(PREFIX)
    if group is not None and hasattr(group, "get") and key in group:
        return group[key]
    return owner.get(f"{PREFIX}_{key}", default)


def write_setting(owner, key, value):
    """Store owner's lightbake setting `key` (None removes it) nested, and a flat copy's too."""
    group = owner.get(PREFIX)
    if group is None or not hasattr(group, "keys"):
        if value is None:
            owner.pop(f"{PREFIX}_{key}", None)
            return
        owner[PREFIX] = {}
        group = owner[PREFIX]
    if value is None:
        group.pop(key, None)
        owner.pop(f"{PREFIX}_{key}", None)
        if len(group.keys()) == 0:
            del owner[PREFIX]
        return
    group[key] = value
    if f"{PREFIX}_{key}" in owner:
        owner[f"{PREFIX}_{key}"] = value


def _bool(key):
    def get(self):
        return bool(read_setting(self, key, NODE_DEFAULTS[key]))

    def set_(self, value):
        write_setting(self, key, bool(value))  # Blender stores a bool as 0 or 1; lightbake reads both
    return get, set_


def _number(key, default, none_below=None):
    """A float setting's get and set; with none_below, a value at or under it removes the key
    (the panel's 0 for "none": lightbake refuses a range of 0)."""
    def get(self):
        try:
            return float(read_setting(self, key, default))
        except (TypeError, ValueError):
            return default

    def set_(self, value):
        write_setting(self, key, None if none_below is not None and value <= none_below else float(value))
    return get, set_


def _mode():
    def get(self):
        value = read_setting(self, "mode", "baked")
        return LIGHT_MODES.index(value) if value in LIGHT_MODES else 0

    def set_(self, value):
        write_setting(self, "mode", LIGHT_MODES[value])
    return get, set_


def _layer():
    def get(self):
        value = read_setting(self, "layer", "")
        return value if isinstance(value, str) else ""

    def set_(self, value):
        value = value.strip()
        if value == "" or value == "default":
            write_setting(self, "layer", None)
        elif LAYER_NAME.fullmatch(value):
            write_setting(self, "layer", value)
        # else: not a layer name (lightbake would refuse it): the field keeps its value
    return get, set_


def _props():
    g, s = _bool("lightmap")
    lightmap = bpy.props.BoolProperty(name="Lightmap", description="Give this object a lightmap (children inherit it)",
                                      get=g, set=s)
    g, s = _bool("static")
    static = bpy.props.BoolProperty(name="Static", description="Bake this object at all: off for what moves (a "
                                    "character): it neither receives nor casts baked light", get=g, set=s)
    g, s = _bool("cast_shadows")
    cast = bpy.props.BoolProperty(name="Cast shadows", description="Block baked light (off: light passes through it)",
                                  get=g, set=s)
    g, s = _number("scale", 1.0)
    scale = bpy.props.FloatProperty(name="Texel density", description="Factor on the atlas's texel density for this "
                                    "object (2: twice the texels a side)", min=0.01, soft_max=8.0, get=g, set=s)
    mode_items = [(m.upper(), m.capitalize(), d, i) for i, (m, d) in enumerate(zip(LIGHT_MODES, (
        "Direct and bounced light in the lightmap", "Only its bounce in the lightmap; the engine draws its direct light",
        "As indirect, plus a shadowmask channel of its visibility", "Not baked at all")))]
    g, s = _mode()
    mode = bpy.props.EnumProperty(name="Bake mode", items=mode_items, get=g, set=s)
    g, s = _layer()
    layer = bpy.props.StringProperty(name="Layer", description="Light layer (empty: default); letters, digits, "
                                     "'_', '-', '.'", get=g, set=s)
    g, s = _number("range", 0.0, none_below=0.0)
    light_range = bpy.props.FloatProperty(
        name="Range", description="The light's glTF range (0: none; Blender's exporter writes none): no light beyond "
        "it, in the bake and in the engine, and shadowmask lights whose ranges are apart share a channel",
        min=0.0, soft_max=100.0, unit="LENGTH", get=g, set=s)
    g, s = _layer()
    material_layer = bpy.props.StringProperty(name="Emission layer", description="Light layer of this material's "
                                              "emission (empty: default)", get=g, set=s)
    return {bpy.types.Object: {"lightmap_bake_lightmap": lightmap, "lightmap_bake_static": static,
                               "lightmap_bake_cast_shadows": cast, "lightmap_bake_scale": scale},
            bpy.types.Light: {"lightmap_bake_mode": mode, "lightmap_bake_layer": layer,
                              "lightmap_bake_range": light_range},
            bpy.types.Material: {"lightmap_bake_layer": material_layer}}


class LightmapBakeSettings(bpy.types.PropertyGroup):
    """The scene's bake settings: lightbake bake's flags (command.bake_arguments)."""

    size_mode: bpy.props.EnumProperty(name="Size", items=[
        ("RESOLUTION", "Resolution", "Every atlas at most this many texels a side"),
        ("TEXEL_SIZE", "Texel size", "Texel side in metres; as many atlases as it takes")], default="RESOLUTION")
    resolution: bpy.props.IntProperty(name="Resolution", default=256, min=8, soft_max=4096)
    texel_size: bpy.props.FloatProperty(name="Texel size", default=0.05, min=0.0005, soft_max=1.0, unit="LENGTH",
                                        precision=3)
    quality: bpy.props.EnumProperty(name="Quality", default="medium", items=[
        ("draft", "Draft", "Fast: patch light interpolated, no final gather"),
        ("medium", "Medium", "Final gather, adaptive to 5%"), ("high", "High", "More rays, adaptive to 2%")])
    join_creases: bpy.props.BoolProperty(
        name="Join creases", description="Charts joined across hard edges (a box unfolds as one chart): up to a "
        "third more texels at low resolutions on props of boxes and cylinders; a texel on a joined crease mixes both "
        "faces' light")
    packing: bpy.props.EnumProperty(name="Packing", default="FOOTPRINTS", items=[
        ("FOOTPRINTS", "Footprints", "Each chart packed by the texels bilinear filtering reads (the default)"),
        ("XATLAS", "xatlas", "xatlas's packing: a ring of a texel round every chart")])
    directional: bpy.props.BoolProperty(name="Directional", description="Directional lightmaps (normal maps keep relief)")
    ao: bpy.props.BoolProperty(name="Ambient occlusion", description="Bake AO into the materials' occlusion textures")
    ao_distance: bpy.props.FloatProperty(name="AO distance", default=0.5, min=0.001, unit="LENGTH")
    probes: bpy.props.EnumProperty(name="Probes", default="NONE", items=[
        ("NONE", "None", "No light probes"), ("AUTO", "Auto", "An irradiance volume at a spacing lightbake chooses"),
        ("SPACING", "Spacing", "An irradiance volume at this spacing")])
    probe_spacing: bpy.props.FloatProperty(name="Probe spacing", default=1.0, min=0.01, unit="LENGTH")
    seed: bpy.props.IntProperty(name="Seed", default=0, min=0)
    output_folder: bpy.props.StringProperty(name="Output folder", subtype="DIR_PATH", default="//lightbake/",
                                            description="Where Export for Engines writes the lit GLB; the last bake is "
                                                        "kept in its .lightbake folder (a relative path needs a saved "
                                                        ".blend)")
    extra_arguments: bpy.props.StringProperty(name="More options", description="Further lightbake bake options, as on "
                                              "the command line (e.g. --lightmap-format rgbm)")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("size_mode", "resolution", "texel_size", "join_creases", "packing", "quality",
                                              "directional", "ao", "ao_distance", "probes", "probe_spacing", "seed",
                                              "extra_arguments")}


class LightbakePreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    command: bpy.props.StringProperty(name="lightbake command", subtype="FILE_PATH",
                                      description="The lightbake program (e.g. a venv's bin/lightbake); empty: "
                                                  "lightbake on PATH")

    def draw(self, context):
        from . import command
        layout = self.layout
        layout.prop(self, "command")
        found, message = command.check(self.command)
        col = layout.column()
        col.label(text=message[:200], icon="CHECKMARK" if found else "ERROR")
        if not found:
            col.label(text=command.INSTALL_HINT[:200])


CLASSES = (LightmapBakeSettings, LightbakePreferences)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.lightmap_bake = bpy.props.PointerProperty(type=LightmapBakeSettings)
    for owner, props in _props().items():
        for name, prop in props.items():
            setattr(owner, name, prop)


def unregister():
    for owner, props in _props().items():
        for name in props:
            if hasattr(owner, name):
                delattr(owner, name)
    del bpy.types.Scene.lightmap_bake
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)


def preferences(context):
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None

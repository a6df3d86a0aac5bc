"""The panels: Render properties > Lightbake (the bake), and Lightbake panels in the object, light
and material properties (the settings lightbake reads from the exported extras)."""

from __future__ import annotations

import bpy

from . import jobs


def _layers(scene) -> list:
    """The light layers the visible scene's lights and materials name (default first)."""
    from .properties import read_setting
    found = ["default"]
    for ob in scene.objects:
        owners = [ob.data] if ob.type == "LIGHT" else [s.material for s in ob.material_slots if s.material]
        if ob.type == "LIGHT":
            owners.append(ob)
        for owner in owners:
            value = read_setting(owner, "layer", None)
            if isinstance(value, str) and value not in found:
                found.append(value)
    return found


class LIGHTBAKE_PT_scene(bpy.types.Panel):
    bl_label = "Lightbake"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw(self, context):
        layout = self.layout
        s = context.scene.lightmap_bake
        layout.use_property_split = True
        layout.prop(s, "size_mode")
        layout.prop(s, "resolution" if s.size_mode == "RESOLUTION" else "texel_size")
        if s.size_mode == "RESOLUTION":
            layout.prop(s, "packing")
        layout.prop(s, "join_creases")
        layout.prop(s, "quality")
        layout.prop(s, "directional")
        row = layout.row(heading="Ambient occlusion")
        row.prop(s, "ao", text="")
        sub = row.row()
        sub.active = s.ao
        sub.prop(s, "ao_distance", text="")
        layout.prop(s, "probes")
        if s.probes == "SPACING":
            layout.prop(s, "probe_spacing")
        layout.prop(s, "seed")
        layout.prop(s, "output_folder")
        layout.prop(s, "extra_arguments")
        layout.label(text="Light layers: " + ", ".join(_layers(context.scene)), icon="LIGHT")
        col = layout.column()
        col.use_property_split = False
        job = jobs.current()
        if job is not None and job.running():
            row = col.row()
            row.label(text=job.status, icon="TIME")
            row.operator("lightbake.cancel", text="Cancel", icon="CANCEL")
        else:
            col.operator("lightbake.bake", text="Bake", icon="RENDER_STILL")
            if jobs.last_message:
                col.label(text=jobs.last_message[:200])
        row = col.row()
        row.operator("lightbake.remove", text="Remove Bake", icon="TRASH")
        row.operator("lightbake.export", text="Export for Engines", icon="EXPORT")


class LIGHTBAKE_PT_object(bpy.types.Panel):
    bl_label = "Lightbake"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type in {"MESH", "EMPTY", "CURVE", "SURFACE", "FONT",
                                                                       "META"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        ob = context.object
        layout.prop(ob, "lightmap_bake_lightmap")
        layout.prop(ob, "lightmap_bake_static")
        layout.prop(ob, "lightmap_bake_cast_shadows")
        layout.prop(ob, "lightmap_bake_scale")


class LIGHTBAKE_PT_light(bpy.types.Panel):
    bl_label = "Lightbake"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return context.light is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(context.light, "lightmap_bake_mode")
        layout.prop(context.light, "lightmap_bake_layer")
        layout.prop(context.light, "lightmap_bake_range")
        if context.light.type == "AREA":
            layout.label(text="Area lights do not reach glTF: use an emissive plane", icon="ERROR")


class LIGHTBAKE_PT_material(bpy.types.Panel):
    bl_label = "Lightbake"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "material"

    @classmethod
    def poll(cls, context):
        return context.material is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(context.material, "lightmap_bake_layer")


CLASSES = (LIGHTBAKE_PT_scene, LIGHTBAKE_PT_object, LIGHTBAKE_PT_light, LIGHTBAKE_PT_material)

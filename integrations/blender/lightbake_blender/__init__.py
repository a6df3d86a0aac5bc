"""lightbake for Blender (issue 27): bake radiosity lightmaps with lightbake from inside Blender and
see them on the objects at once. Render properties > Lightbake; settings per object, light and
material in their properties. Installs from a zip as an add-on (Blender 3.4+: bl_info) or an
extension (4.2+: blender_manifest.toml)."""

bl_info = {
    "name": "Lightbake",
    "author": "lightbake",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "Properties > Render > Lightbake",
    "description": "Bake radiosity lightmaps with lightbake and show them in Material Preview and Eevee",
    "category": "Render",
}

if "bpy" in locals():  # F8 / script reload: take the modules anew
    import importlib

    for _name in ("glb", "match", "command", "properties", "result", "jobs", "panels", "operators"):
        if _name in locals():
            importlib.reload(locals()[_name])

import bpy  # noqa: E402

from . import command, glb, jobs, match, operators, panels, properties, result  # noqa: E402,F401


def register():
    properties.register()
    for c in operators.CLASSES + panels.CLASSES:
        bpy.utils.register_class(c)


def unregister():
    job = jobs.current()
    if job is not None:
        job.cancel()
        job.wait()
        job.finish(bpy.context)
    for c in reversed(operators.CLASSES + panels.CLASSES):
        bpy.utils.unregister_class(c)
    properties.unregister()

"""Eevee's picture of a bake in one atlas and of a bake in several, run by
tests/test_blender_addon.py under Xvfb (Eevee needs an OpenGL context, which `-b` alone lacks here):

    BLENDER_USER_CONFIG=... BLENDER_USER_SCRIPTS=... xvfb-run -a blender -b --factory-startup \
        --python tests/blender/eevee_check.py -- ZIP LIGHTBAKE WORK_DIR RESULT_JSON

addon_check.py's scene, baked at resolution 64 (one atlas), rendered from its camera with the
Standard view transform to WORK_DIR/one.png; baked again at 5 cm texels in atlases of at most 64
texels a side (several atlases, one material's faces in more than one: each face picks its atlas
through the lightbake_atlas attribute) and rendered to WORK_DIR/several.png. The lamp is baked
in full (mode "baked")."""

import json
import os
import sys
import traceback

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import addon_check  # noqa: E402  (its main() does not run: RUN is false for this script)
import bpy  # noqa: E402

WORK, RESULT = addon_check.WORK, addon_check.RESULT
out = {"renders": {}, "messages": {}}


def render(tag):
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_EEVEE"
    scene.view_settings.view_transform = "Standard"  # radiance to sRGB, no filmic curve
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 240, 180, 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = os.path.join(WORK, f"{tag}.png")
    bpy.ops.render.render(write_still=True)
    out["renders"][tag] = scene.render.filepath


def main():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon = addon_check.install()
    addon_check.build()
    # the lamp's direct light in the lightmap too (build() makes it indirect only): the pictures
    # are then lit mostly by the lamp's direct light, which the two bakes estimate with less noise
    bpy.data.lights["Lamp"].lightmap_bake_mode = "BAKED"
    settings = bpy.context.scene.lightmap_bake
    for tag in ("one", "several"):
        if tag == "several":
            settings.size_mode, settings.texel_size, settings.extra_arguments = "TEXEL_SIZE", 0.05, "--max-size 64 --unwrap"
        out[f"bake_{tag}"] = sorted(bpy.ops.lightbake.bake())
        out["messages"][tag] = addon.jobs.last_message
        render(tag)


try:
    main()
    out["ok"] = True
except Exception:
    out["ok"] = False
    out["error"] = traceback.format_exc()
with open(RESULT, "w") as f:
    json.dump(out, f, indent=1)

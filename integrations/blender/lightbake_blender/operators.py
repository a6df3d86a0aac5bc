"""The operators: Bake (modal, with a timer, so the UI does not freeze; in `blender -b` it runs to
the end before it returns), Cancel, Remove Bake and Export for Engines."""

from __future__ import annotations

import bpy

from . import command, jobs, properties, result


class LIGHTBAKE_OT_bake(bpy.types.Operator):
    """Export the visible scene, bake its lightmaps with lightbake and show them on the objects"""

    bl_idname = "lightbake.bake"
    bl_label = "Bake Lightmaps"
    bl_options = {"REGISTER"}

    _timer = None
    _job = None

    def execute(self, context):
        if jobs.current() is not None:
            self.report({"ERROR"}, "Lightbake: a bake is already running")
            return {"CANCELLED"}
        prefs = properties.preferences(context)
        found, message = command.check(prefs.command if prefs else "")
        if found is None:
            self.report({"ERROR"}, f"Lightbake: {message}")
            return {"CANCELLED"}
        try:
            job = jobs.Job(context, found)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, f"Lightbake: {e}")
            return {"CANCELLED"}
        try:
            job.start(context)
        except Exception as e:
            job.process = None
            job.cleanup()
            jobs._job = None
            self.report({"ERROR"}, f"Lightbake: could not start: {type(e).__name__}: {e}")
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:
            job.wait()
            return self._end(context, job)
        self._job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if job.poll():
            context.workspace.status_text_set(job.status + "  (Esc: cancel)")
            context.window_manager.progress_update(100 * job.fraction)
            for area in context.screen.areas:
                if area.type == "PROPERTIES":
                    area.tag_redraw()
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        for area in context.screen.areas:
            area.tag_redraw()
        return self._end(context, job)

    def _end(self, context, job):
        ok, message = job.finish(context)
        self.report({"INFO"} if ok else ({"WARNING"} if job.cancelled else {"ERROR"}), message)
        if bpy.app.background:
            jobs.log(message)
        return {"FINISHED"} if ok else {"CANCELLED"}


class LIGHTBAKE_OT_cancel(bpy.types.Operator):
    """Stop the running bake; nothing is changed"""

    bl_idname = "lightbake.cancel"
    bl_label = "Cancel Bake"

    def execute(self, context):
        job = jobs.current()
        if job is None:
            return {"CANCELLED"}
        job.cancel()
        return {"FINISHED"}


class LIGHTBAKE_OT_remove(bpy.types.Operator):
    """Restore the materials and remove the lightmap images (the Lightmap UV maps stay, so the next bake keeps
    their layout)"""

    bl_idname = "lightbake.remove"
    bl_label = "Remove Bake"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        done = result.remove(bpy.data)
        self.report({"INFO"}, f"Lightbake: restored {done['materials']} materials, removed {done['images']} images")
        return {"FINISHED"}


class LIGHTBAKE_OT_export(bpy.types.Operator):
    """Write the last bake's lit GLB (the engine-ready file), its EXR lightmaps and report to the output folder"""

    bl_idname = "lightbake.export"
    bl_label = "Export for Engines"

    def execute(self, context):
        try:
            written = jobs.export_for_engines(context.scene)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, f"Lightbake: {e}")
            return {"CANCELLED"}
        glb = next((w for w in written if w.endswith(".glb")), written[0] if written else "")
        self.report({"INFO"}, f"Lightbake: wrote {glb} and {len(written) - 1} more files")
        return {"FINISHED"}


CLASSES = (LIGHTBAKE_OT_bake, LIGHTBAKE_OT_cancel, LIGHTBAKE_OT_remove, LIGHTBAKE_OT_export)

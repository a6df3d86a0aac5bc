"""The add-on's interactive bake: Blender with a window (under Xvfb), run by
tests/test_blender_addon.py and by docs' screenshot recipe:

    xvfb-run -a -s "-screen 0 1280x800x24" blender --factory-startup --enable-event-simulate \
        --python tests/blender/ui_check.py -- ZIP LIGHTBAKE WORK_DIR RESULT_JSON [RENDER_PNG]

Installs the zip, builds addon_check.py's scene, starts a bake as the Bake button does
(INVOKE_DEFAULT: modal, with a timer) and records every progress update the add-on makes, with
the status line's text for it, through the add-on's progress listeners (jobs.listeners), so that
none is missed however slowly Blender's event loop turns (under load one turn can take seconds,
longer than this small bake). Then it starts a second, larger bake, and at the first update that
finds lightbake past its unwrap and still running, pauses lightbake (SIGSTOP) and presses Esc (a
simulated event); an app timer lets lightbake go on (SIGCONT) once the modal operator has taken
the Esc and sent its SIGINT, so the Esc always lands on a bake half-way, and the app timer that
resumes it is a turn of Blender's event loop while lightbake runs. Then, with RENDER_PNG, renders
the baked result with Eevee from the scene camera. Writes RESULT_JSON and quits."""

import json
import os
import signal
import sys
import threading
import traceback

import numpy

numpy.bool = bool  # Blender 3.4's glTF add-on still uses numpy.bool
import bpy  # noqa: E402

ARGS = sys.argv[sys.argv.index("--") + 1:]
ZIP, LIGHTBAKE, WORK, RESULT = ARGS[:4]
RENDER = ARGS[4] if len(ARGS) > 4 else None
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import addon_check  # noqa: E402  (its scene; its module-level run is guarded below)

MID_BAKE = ("texels", "surface", "patches", "form_factors", "solve", "gather")  # after unwrap, before the maps
WATCHDOG = 120.0  # s: if no event-loop turn has resumed a paused lightbake by then, the UI is frozen: resume it
out = {"ticks_during_bake": 0, "updates": {"bake": [], "cancel": []}, "steps": []}
state = {"phase": "start", "bake": None, "job": None, "paused": False}


def record(job, event):
    """A progress listener (jobs.listeners): each update as the add-on made it, with the status
    line's text, and whether lightbake was still running; in the bake Esc stops, the pause and
    the Esc at the first update past the unwrap."""
    import lightbake_blender
    if state["bake"] is None or lightbake_blender.jobs.current() is not job:
        return
    running = job.process.poll() is None
    out["updates"][state["bake"]].append([event.get("stage"), event.get("done"), event.get("total"), job.status,
                                          running])
    if state["bake"] == "cancel" and "esc_at" not in out and event.get("stage") in MID_BAKE and running:
        os.killpg(job.process.pid, signal.SIGSTOP)  # its own process group (the add-on starts a new session)
        state["paused"] = True
        timer = threading.Timer(WATCHDOG, watchdog, args=(job,))
        timer.daemon = True  # Blender's quit would otherwise wait for it
        timer.start()
        win = bpy.context.window_manager.windows[0]
        win.event_simulate(type="ESC", value="PRESS")
        win.event_simulate(type="ESC", value="RELEASE")
        out["esc_at"] = event.get("stage")


def resume(job):
    if state["paused"]:
        state["paused"] = False
        try:
            os.killpg(job.process.pid, signal.SIGCONT)
        except ProcessLookupError:  # killed meanwhile (a stopped process cannot exit by itself)
            pass


def watchdog(job):
    if state["paused"]:
        out["resumed_by_watchdog"] = True
        resume(job)


def finish(ok=True, error=None):
    if state["job"] is not None:
        resume(state["job"])  # never leave a stopped lightbake behind
    out["ok"], out["error"] = ok, error
    with open(RESULT, "w") as f:
        json.dump(out, f, indent=1)
    bpy.ops.wm.quit_blender()


def window_context():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D") if any(
        a.type == "VIEW_3D" for a in win.screen.areas) else win.screen.areas[0]
    return bpy.context.temp_override(window=win, area=area, screen=win.screen)


def tick():
    try:
        return _tick()
    except Exception:
        finish(False, traceback.format_exc())
        return None


def _tick():
    import lightbake_blender
    jobs = lightbake_blender.jobs
    phase = state["phase"]
    job = jobs.current()
    if job is not None and job.process is not None and job.process.poll() is None:
        out["ticks_during_bake"] += 1  # this timer runs only if Blender's event loop does
    if phase == "start":
        jobs.listeners.append(record)
        state["bake"] = "bake"
        with window_context():
            r = bpy.ops.lightbake.bake("INVOKE_DEFAULT")
        out["invoke"] = sorted(r)
        state["phase"] = "baking"
        return 0.1
    if phase == "baking":
        if job is not None:
            return 0.1
        out["message1"] = jobs.last_message
        out["images_after_bake"] = sorted(i.name for i in bpy.data.images if i.name.startswith("Lightbake"))
        out["steps"].append("baked")
        state["before_cancel"], state["folder_before"] = addon_check.scene_state(), addon_check.folder_state()
        settings = bpy.context.scene.lightmap_bake
        kept = settings.resolution, settings.quality
        # a bake whose stages after the unwrap last far longer than any turn of the event loop, so
        # that an update finds lightbake there; it is stopped there, so its size costs little
        settings.resolution, settings.quality = 512, "high"
        state["bake"] = "cancel"
        with window_context():
            bpy.ops.lightbake.bake("INVOKE_DEFAULT")
        settings.resolution, settings.quality = kept
        state["job"] = jobs.current()
        state["phase"] = "cancelling"
        return 0.1
    if phase == "cancelling":
        if job is not None:
            if job.cancelled:  # the modal operator took the Esc and sent SIGINT: let lightbake act on it
                resume(job)
            return 0.1
        jobs.listeners.remove(record)
        state["bake"] = None
        if "esc_at" not in out:
            out["cancel_missed"] = jobs.last_message
        out["cancel_exit"] = state["job"].process.returncode
        out["cancel_said"] = state["job"].messages
        out["cancel_message"] = jobs.last_message
        # the settings were put back before the Esc; the scene must be as it was before the bake
        out["cancel_scene_same"] = addon_check.scene_state() == state["before_cancel"]
        out["cancel_folder_same"] = addon_check.folder_state() == state["folder_before"]
        out["steps"].append("cancelled")
        state["phase"], state["panels"] = "panels", [("RENDER", "Floor"), ("OBJECT", "Floor"), ("DATA", "Lamp"),
                                                     ("MATERIAL", "Box")]
        return 0.1
    if phase == "panels":  # draw each of the add-on's panels in the Properties editor (a draw error prints a traceback)
        if not state["panels"]:
            state["phase"] = "render"
            return 0.1
        tab, name = state["panels"][0]
        win = bpy.context.window_manager.windows[0]
        if bpy.context.view_layer.objects.active != bpy.data.objects[name]:  # the editor's tabs follow after a redraw
            bpy.context.view_layer.objects.active = bpy.data.objects[name]
            for area in win.screen.areas:
                area.tag_redraw()
            return 0.5
        state["panels"].pop(0)
        for area in win.screen.areas:
            if area.type == "PROPERTIES":
                area.spaces[0].context = tab
                area.tag_redraw()
                out.setdefault("panels_drawn", []).append(tab)
        return 0.5
    if phase == "render":
        if RENDER:
            scene = bpy.context.scene
            scene.render.engine = "BLENDER_EEVEE"
            scene.view_settings.view_transform = "Standard"
            scene.render.filepath = RENDER
            scene.render.image_settings.file_format = "PNG"
            world = bpy.data.worlds.new("Black")
            world.color = (0, 0, 0)
            scene.world = world
            bpy.ops.render.render(write_still=True)
            out["render"] = RENDER
            out["steps"].append("rendered")
        finish()
        return None
    return None


def setup():
    try:
        for ob in list(bpy.data.objects):  # the factory startup's cube, light and camera
            bpy.data.objects.remove(ob)
        for m in list(bpy.data.materials):
            bpy.data.materials.remove(m)
        addon_check.install()
        with window_context():
            addon_check.build()
        bpy.context.scene.lightmap_bake.output_folder = os.path.join(WORK, "out")
        render = bpy.context.scene.render  # before the export: the glTF camera's yfov follows the aspect
        render.resolution_x, render.resolution_y, render.resolution_percentage = 480, 360, 100
        size = os.environ.get("LIGHTBAKE_UI_SETTINGS")  # "RESOLUTION,QUALITY[,LAMP_MODE]" for the docs' picture
        if size:
            given = size.split(",")
            bpy.context.scene.lightmap_bake.resolution = int(given[0])
            bpy.context.scene.lightmap_bake.quality = given[1]
            if len(given) > 2:
                bpy.data.lights["Lamp"].lightmap_bake_mode = given[2].upper()
        out["steps"].append("built")
        bpy.app.timers.register(tick, first_interval=0.5)
    except Exception:
        finish(False, traceback.format_exc())
    return None


bpy.app.timers.register(setup, first_interval=1.0)

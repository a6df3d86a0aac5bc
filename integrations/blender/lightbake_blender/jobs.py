"""A bake as a job: export the visible scene with Blender's glTF exporter, run `lightbake bake` on
it in a subprocess, read its progress stream (`--progress json`: one JSON line per update on
stderr), and when it ends put the result on the scene (result.apply).

Files: the job works in a new folder `.lightbake-bake-XXXX` inside the output folder: the export
`scene.glb`, lightbake's output in `out/` (NAME.glb, NAME_lightmapK.exr, NAME.report.json) and
`command.json` (the command, to run it again by hand). Only when lightbake has succeeded does the
folder become `.lightbake` (the last bake, which Export for Engines copies from), replacing the
one before. A cancelled or failed bake removes its folder (and the output folder, if the job made
it), and the scene is changed only after success: nothing is left half-written.

Listening to a bake: `listeners` holds callables f(job, event), called in Blender's thread for
every progress event lightbake writes, in its order, none dropped and none merged (the status bar,
redrawn on a timer, shows only the latest), with `job.status` (the status bar's text) and
`job.fraction` already updated from it. `event` is the JSON object of `--progress json`: stage,
done, total (None at a stage's start), unit, seconds_left, elapsed, input. A script appends its
function before `bpy.ops.lightbake.bake()` and removes it after; `job.cancel()` from a listener
stops the bake. A listener that raises is reported on the console (with its traceback) and the
bake goes on."""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback

import bpy

from . import command as command_mod
from . import result

LAST = ".lightbake"
STAGES = ("load", "sides", "unwrap", "texels", "surface", "patches", "form_factors", "solve", "gather", "ao",
          "probes", "directional", "shadowmask", "lightmap", "seams", "export")  # lightbake's STAGE_NAMES, for a progress figure

STREAM_GRACE = 10.0  # seconds the readers may lag behind lightbake's exit (see Job.running)
_job = None
last_message = ""
listeners = []  # f(job, event) for each progress event lightbake writes (see the module's docstring)


def current():
    return _job


def output_folder(scene) -> str:
    """The scene's output folder as an absolute path (ValueError if it cannot be one)."""
    folder = scene.lightmap_bake.output_folder.strip() or "//lightbake/"
    if folder.startswith("//") and not bpy.data.filepath:
        raise ValueError(f"the output folder {folder!r} is relative to the .blend file: save the file first, or "
                         "choose an absolute folder")
    return os.path.normpath(bpy.path.abspath(folder))


def exported_objects(context) -> list:
    """The mesh objects Blender's exporter writes with use_visible: visible in the view layer."""
    return [ob for ob in context.view_layer.objects if ob.type == "MESH" and ob.visible_get()]


class Job:
    def __init__(self, context, command: str):
        global _job
        scene = context.scene
        self.scene_name = scene.name
        self.folder = output_folder(scene)
        self.name = bpy.path.clean_name(os.path.splitext(os.path.basename(bpy.data.filepath))[0] or scene.name)
        self.made_folder = not os.path.isdir(self.folder)
        os.makedirs(self.folder, exist_ok=True)
        self.work = tempfile.mkdtemp(prefix=".lightbake-bake-", dir=self.folder)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.work, 0o777 & ~umask)  # mkdtemp's 0700 would make the kept bake private
        self.input = os.path.join(self.work, "scene.glb")
        self.output = os.path.join(self.work, "out", f"{self.name}.glb")
        self.argv = [command, "bake", self.input, "-o", self.output, "--progress", "json", "--json",
                     *command_mod.bake_arguments(scene.lightmap_bake.as_dict())]
        self.events = queue.Queue()
        self.progress = {}
        self.fraction = 0.0
        self.messages = []
        self.summary = None
        self.process = None
        self.open_streams = 0  # lightbake's stdout and stderr until the readers reach their ends
        self.exited_at = None
        self.cancelled = False
        self.started = time.monotonic()
        self.status = "Lightbake: exporting"
        _job = self

    # --- running ----------------------------------------------------------------------------
    def start(self, context) -> None:
        """Export and start lightbake (the export runs here, in Blender's thread)."""
        objects = exported_objects(context)
        materials = {s.material for ob in objects for s in ob.material_slots if s.material}
        with result.detached(materials):
            bpy.ops.export_scene.gltf(filepath=self.input, export_format="GLB", use_visible=True, export_extras=True,
                                      export_lights=True, export_cameras=True, export_apply=False,
                                      export_yup=True)
        rel = ["lightbake", "bake", "scene.glb", "-o", os.path.relpath(self.output, self.work), *self.argv[5:]]
        with open(os.path.join(self.work, "command.json"), "w") as f:
            json.dump({"argv": rel, "blender": bpy.app.version_string}, f, indent=1)
        kw = {}
        if os.name == "nt":
            kw["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP
        else:
            kw["start_new_session"] = True  # Blender's own Ctrl-C does not reach it: Cancel does
        self.process = subprocess.Popen(self.argv, cwd=self.work, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        stdin=subprocess.DEVNULL, text=True, env=command_mod.child_environment(), **kw)
        self.open_streams = 2
        for stream, name in ((self.process.stdout, "stdout"), (self.process.stderr, "stderr")):
            threading.Thread(target=self._read, args=(stream, name), daemon=True).start()
        self.status = "Lightbake: starting"

    def _read(self, stream, name) -> None:
        for line in stream:
            self.events.put((name, line.rstrip("\n")))
        self.events.put((name, None))

    def running(self) -> bool:
        """True until lightbake has exited and the readers have queued all it wrote (a process can
        exit before its last lines, the export's progress and the summary, are read). A forked
        child of lightbake's (its unwrap's) holding the pipes open after lightbake was killed is
        waited for at most STREAM_GRACE seconds."""
        if self.process is None or self.process.poll() is None:
            return True
        if self.exited_at is None:
            self.exited_at = time.monotonic()
        return self.open_streams > 0 and time.monotonic() - self.exited_at < STREAM_GRACE

    def poll(self) -> bool:
        """Read what lightbake said; True while it runs."""
        while True:
            try:
                name, line = self.events.get_nowait()
            except queue.Empty:
                break
            if line is None:
                self.open_streams -= 1
                continue
            if not line.strip():
                continue
            if line.startswith("{"):
                try:
                    event = json.loads(line)
                except ValueError:
                    self.messages.append(line)
                    continue
                if name == "stdout":
                    self.summary = event
                else:
                    self._progress(event)
            else:
                self.messages.append(line)
        return self.running()

    def _progress(self, event) -> None:
        self.progress = event
        stage = event.get("stage", "")
        done, total = event.get("done"), event.get("total")
        within = (done / total) if done is not None and total else 0.0
        at = STAGES.index(stage) if stage in STAGES else 0
        self.fraction = min(1.0, (at + within) / len(STAGES))
        text = f"Lightbake: {stage.replace('_', ' ')}"
        if done is not None and total:
            text += f" {100 * within:.0f}%"
            if event.get("seconds_left") is not None and done < total:
                text += f", {event['seconds_left']:.0f} s left"
        self.status = text + f" ({event.get('elapsed', 0):.0f} s)"
        for f in list(listeners):  # a listener may remove itself
            try:
                f(self, event)
            except Exception:  # a script's error must not leave the bake running with no one polling it
                log(f"Lightbake: the progress listener {getattr(f, '__qualname__', f)!r} failed:\n"
                    + traceback.format_exc().rstrip())

    def cancel(self) -> None:
        """Stop lightbake as Ctrl-C would (SIGINT): it removes what it was writing and exits 130."""
        self.cancelled = True
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.CTRL_BREAK_EVENT if os.name == "nt" else signal.SIGINT)

    def wait(self, timeout: float = 120.0) -> int:
        """Block until lightbake exits (killing it after `timeout` s once cancelled)."""
        end = time.monotonic() + timeout
        while self.poll():
            if self.cancelled and time.monotonic() > end:
                self.process.kill()
            time.sleep(0.05)
        self.poll()
        return self.process.returncode

    # --- ending ------------------------------------------------------------------------------
    def finish(self, context) -> tuple:
        """After lightbake exited: (ok, message). On success the folder becomes the last bake and
        the result goes on the scene; otherwise the folder is removed."""
        global _job, last_message
        _job = None
        self.poll()
        code = self.process.returncode if self.process is not None else None
        try:
            if self.cancelled or code != 0:
                self.cleanup()
                if self.cancelled:
                    message = "Lightbake: cancelled; nothing was changed"
                else:
                    said = [m for m in self.messages if m.startswith("lightbake:")] or self.messages or [f"exit {code}"]
                    message = f"Lightbake failed: {said[-1]}"
                last_message = message
                return False, message
            final = self._keep()
            out = os.path.join(final, "out", f"{self.name}.glb")
            report_path = os.path.join(final, "out", f"{self.name}.report.json")
            with open(report_path) as f:
                report = json.load(f)
            exrs = [os.path.join(os.path.dirname(report_path), m["path"]) for m in report.get("lightmaps", [])]
            scene = bpy.data.scenes.get(self.scene_name) or context.scene
            objects = [ob for ob in scene.objects if ob.type == "MESH"]
            done = result.apply(objects, out, exrs)
            seconds = self.summary.get("seconds") if self.summary else None
            message = (f"Lightbake: baked {done['objects']} objects, {done['images']} lightmaps"
                       + (f" in {seconds:.1f} s" if seconds is not None else ""))
            if done["warnings"]:
                message += "; " + "; ".join(done["warnings"])
            last_message = message
            return True, message
        except Exception as e:  # the scene is left as apply left it; say what went wrong
            self.cleanup()
            last_message = f"Lightbake failed: {type(e).__name__}: {e}"
            return False, last_message

    def _keep(self) -> str:
        final = os.path.join(self.folder, LAST)
        old = None
        if os.path.exists(final):
            old = tempfile.mkdtemp(prefix=".lightbake-old-", dir=self.folder)
            os.rmdir(old)
            os.replace(final, old)
        os.replace(self.work, final)
        if old:
            shutil.rmtree(old, ignore_errors=True)
        self.work = final
        return final

    def cleanup(self) -> None:
        if self.work and os.path.basename(self.work).startswith(".lightbake-bake-"):
            shutil.rmtree(self.work, ignore_errors=True)
        if self.made_folder:
            try:
                os.rmdir(self.folder)
            except OSError:
                pass


def export_for_engines(scene) -> list:
    """Copy the last bake's output (GLB, EXRs, report, any other file lightbake wrote) into the
    output folder, each through a temporary name; returns the paths written."""
    folder = output_folder(scene)
    source = os.path.join(folder, LAST, "out")
    if not os.path.isdir(source):
        raise ValueError(f"no bake to export in {folder}: bake first")
    written = []
    for name in sorted(os.listdir(source)):
        src = os.path.join(source, name)
        if not os.path.isfile(src):
            continue
        dst = os.path.join(folder, name)
        tmp = os.path.join(folder, f".{name}.tmp")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
        written.append(dst)
    return written


def log(message: str) -> None:
    """A line on Blender's console (in `blender -b` the terminal)."""
    sys.stdout.write(message + "\n")
    sys.stdout.flush()

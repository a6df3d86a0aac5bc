"""An interactive window (glfw): orbit with the left mouse button, pan with the right (or
shift + left), zoom with the wheel; keys 1-5 switch modes (lit, lightmap, albedo, charts,
uv-density), + and - change the exposure, C cycles the file's cameras, B switches the lightmap
filter (bicubic, bilinear), S writes a screenshot, Esc quits."""

from __future__ import annotations

import os

import numpy as np

from .render import MODES, Renderer, camera_for, look_at_matrix
from .scene import View, ViewerError


class Orbit:
    """A camera orbiting a target: yaw, pitch, distance, with pan moving the target."""

    def __init__(self, world_from_camera, target):
        eye = world_from_camera[:3, 3]
        self.target = np.asarray(target, float)
        off = eye - self.target
        self.distance = max(float(np.linalg.norm(off)), 1e-6)
        self.yaw = float(np.arctan2(off[0], off[2]))
        self.pitch = float(np.arcsin(np.clip(off[1] / self.distance, -1, 1)))

    def matrix(self):
        cp = np.cos(self.pitch)
        off = self.distance * np.array([cp * np.sin(self.yaw), np.sin(self.pitch), cp * np.cos(self.yaw)])
        return look_at_matrix(self.target + off, self.target)

    def rotate(self, dx, dy):
        self.yaw -= dx * 0.01
        self.pitch = float(np.clip(self.pitch + dy * 0.01, -1.5, 1.5))

    def pan(self, dx, dy):
        m = self.matrix()
        s = self.distance * 0.0015
        self.target += (-m[:3, 0] * dx + m[:3, 1] * dy) * s

    def zoom(self, steps):
        self.distance *= 0.9 ** steps


def run(path, view: View, size=(1280, 720), camera=None, exposure=0.0, mode="lit", tone="clamp", frames=0,
        capture=None, look_from=None, look_at=None, probe_sphere=None, directional=True,
        lightmap_filter="bicubic", layers=None) -> int:
    """Show the window until Esc, or for `frames` frames; `capture`: PNG of the last frame."""
    try:
        import glfw
    except ImportError:
        raise ViewerError("the window needs the glfw package (pip install glfw); or use --screenshot") from None
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise ViewerError("no display to open a window on (DISPLAY is not set); use --screenshot FILE.png")
    if not glfw.init():
        raise ViewerError("cannot initialise glfw (no display?); use --screenshot FILE.png")
    import moderngl
    try:
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        win = glfw.create_window(size[0], size[1], f"lightbake view: {path}", None, None)
        if not win:
            raise ViewerError("cannot open a window with an OpenGL 3.3 context; use --screenshot FILE.png")
        glfw.make_context_current(win)
        ctx = moderngl.create_context()
        screen = ctx.detect_framebuffer()  # the window's, taken before any offscreen pass binds another
        r = Renderer(ctx, view, probe_sphere=probe_sphere, directional=directional, lightmap_filter=lightmap_filter,
                     layers=layers)
        cam = list(camera_for(view, camera, size[0] / size[1], look_from, look_at))
        target = np.asarray(look_at, float) if look_at is not None else view.bounds.mean(0)
        orbit = Orbit(cam[0], target)
        if exposure == "auto":  # metered once on the first view; A meters again, +/- step from it
            fw, fh = glfw.get_framebuffer_size(win)
            exposure = r.auto_exposure((max(fw, 1), max(fh, 1)), orbit.matrix(), cam[1], cam[2], cam[3], mode)
        state = {"mode": mode, "exposure": exposure, "camera": -1, "last": None, "shots": 0}

        def on_key(w, key, sc, action, mods):
            if action != glfw.PRESS:
                return
            if key == glfw.KEY_ESCAPE:
                glfw.set_window_should_close(w, True)
            elif glfw.KEY_1 <= key <= glfw.KEY_5:
                state["mode"] = MODES[key - glfw.KEY_1]
            elif key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
                state["exposure"] += 0.5
            elif key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
                state["exposure"] -= 0.5
            elif key == glfw.KEY_A:
                fw, fh = glfw.get_framebuffer_size(w)
                state["exposure"] = r.auto_exposure((max(fw, 1), max(fh, 1)), orbit.matrix(), cam[1], cam[2], cam[3],
                                                    state["mode"])
            elif key == glfw.KEY_D:  # directional lightmaps and normal maps on and off
                r.directional = not r.directional
            elif key == glfw.KEY_B:  # lightmap filter: bicubic and bilinear
                r.lightmap_filter = "bilinear" if r.lightmap_filter == "bicubic" else "bicubic"
            elif key == glfw.KEY_C and view.cameras:
                state["camera"] = (state["camera"] + 1) % len(view.cameras)
                c = view.cameras[state["camera"]]
                cam[1:] = [c.yfov, c.znear, c.zfar]
                orbit.__init__(c.world_from_camera, view.bounds.mean(0))
            elif key == glfw.KEY_S:
                from PIL import Image
                fw, fh = glfw.get_framebuffer_size(w)
                img = r.draw((fw, fh), orbit.matrix(), cam[1], cam[2], cam[3], state["mode"], state["exposure"], tone)
                name = f"lightbake-shot{state['shots']}.png"
                Image.fromarray(img).save(name)
                state["shots"] += 1

        def on_scroll(w, dx, dy):
            orbit.zoom(dy)

        glfw.set_key_callback(win, on_key)
        glfw.set_scroll_callback(win, on_scroll)
        shown = 0
        while not glfw.window_should_close(win) and not (frames and shown >= frames):
            x, y = glfw.get_cursor_pos(win)
            if state["last"] is not None:
                dx, dy = x - state["last"][0], y - state["last"][1]
                left = glfw.get_mouse_button(win, glfw.MOUSE_BUTTON_LEFT) == glfw.PRESS
                right = glfw.get_mouse_button(win, glfw.MOUSE_BUTTON_RIGHT) == glfw.PRESS
                shift = glfw.get_key(win, glfw.KEY_LEFT_SHIFT) == glfw.PRESS
                if right or (left and shift):
                    orbit.pan(dx, dy)
                elif left:
                    orbit.rotate(dx, dy)
            state["last"] = (x, y)
            fw, fh = glfw.get_framebuffer_size(win)
            if fw > 0 and fh > 0:
                r.draw((fw, fh), orbit.matrix(), cam[1], cam[2], cam[3], state["mode"], state["exposure"], tone,
                       target=screen)
                shown += 1
            if capture and frames and shown >= frames:
                from PIL import Image
                data = screen.read(components=3)
                Image.fromarray(np.frombuffer(data, np.uint8).reshape(fh, fw, 3)[::-1]).save(capture)
            glfw.swap_buffers(win)
            glfw.poll_events()
        return 0
    finally:
        glfw.terminate()

"""`lightbake view`: the viewer's command line (added to lightbake's by cli/main.py)."""

from __future__ import annotations

import math

from .render import LIGHTMAP_FILTERS, MODES, TONES
from .scene import ViewerError


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size must be WIDTHxHEIGHT, not {text!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"size {w}x{h} is out of range")
    return w, h


def _exposure(text: str):
    if text == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"exposure must be a number of stops or 'auto', not {text!r}") from None


def _point(text: str):
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"a point is X,Y,Z in metres (e.g. 0,1.6,3), not {text!r}") from None
    return x, y, z


def add_parser(sub, parents=()):
    p = sub.add_parser("view", help="show a lightmapped glTF in a window, or render a screenshot", parents=list(parents),
                       description="Show a lightmapped glTF as a game engine would: base colour times the MOZ_lightmap "
                                   "lightmap (on TEXCOORD_1) plus emission. With --screenshot, render headless (EGL) "
                                   "into a PNG and exit. In the window: drag to orbit, right-drag to pan, wheel to "
                                   "zoom, keys 1-5 for the modes, +/- exposure, A auto exposure, C cameras, B bicubic/bilinear "
                                   "lightmap filter, S screenshot, Esc quit.")
    p.add_argument("input", help="the .glb or .gltf to show")
    p.add_argument("--screenshot", metavar="PNG", help="render headless into this PNG and exit")
    p.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT (default 1280x720)")
    p.add_argument("--camera", default=None, help="a camera name from the file, or 'auto' to frame the scene "
                                                  "(default: the file's first camera, else auto)")
    p.add_argument("--look-from", metavar="X,Y,Z", help="place the camera at this point (metres, the file's axes: "
                                                        "+Y up), e.g. inside a room")
    p.add_argument("--look-at", metavar="X,Y,Z", help="the point the camera looks at (default: the scene's centre)")
    p.add_argument("--probe-sphere", metavar="X,Y,Z", help="draw a test sphere here lit by the file's light probes "
                                                           "(a file baked with --probes), as an engine lights a "
                                                           "dynamic object")
    p.add_argument("--no-directional", action="store_true",
                   help="shade with the lightmap alone where the file also has directional lightmaps (lightbake "
                        "--directional): what an undirected bake shows of its normal maps")
    p.add_argument("--exposure", default="auto", help="exposure in stops (EV), or 'auto' (default): metered so that "
                                                      "the scene shows neither black nor white, in any units")
    p.add_argument("--mode", choices=MODES, default="lit", help="what to show (default lit)")
    p.add_argument("--lightmap-filter", choices=LIGHTMAP_FILTERS, default="bicubic",
                   help="how the lightmap and directional maps are sampled: bicubic (default: a cubic B-spline "
                        "from 4 bilinear taps, as Godot 4.3 samples lightmaps) or bilinear (one tap, as most engines)")
    p.add_argument("--layer", action="append", default=[], metavar="NAME=WEIGHT",
                   help="draw the file's light layers (lightbake --layers) weighted: this layer times WEIGHT, the "
                        "others not named at 1 (repeatable; none: the full bake)")
    p.add_argument("--tone", choices=TONES, default="clamp", help="tone curve (default clamp: linear, clipped at 1)")
    p.add_argument("--frames", type=int, default=0, help="open the window, close it after this many frames; with "
                                                          "--screenshot, save the window's last frame (scripted checks)")
    p.set_defaults(func=cmd_view)
    return p


def cmd_view(a) -> int:
    """Raises ViewerError on a file it cannot show (lightbake's CLI maps it to exit status 2)."""
    try:
        size = _size(a.size)
        exposure = _exposure(a.exposure)
        look_from = _point(a.look_from) if a.look_from else None
        look_at = _point(a.look_at) if a.look_at else None
        sphere = _point(a.probe_sphere) if a.probe_sphere else None
        layers = layer_weights(a.layer)
    except ValueError as e:
        raise ViewerError(str(e)) from None
    if a.screenshot and not a.frames:
        from .render import screenshot
        screenshot(a.input, a.screenshot, size, a.camera, exposure, a.mode, a.tone, look_from, look_at, sphere,
                   not a.no_directional, a.lightmap_filter, layers)
        print(f"wrote {a.screenshot}")
        return 0
    from . import scene, window
    return window.run(a.input, scene.read(a.input), size, a.camera, exposure, a.mode, a.tone, frames=a.frames,
                      capture=a.screenshot, look_from=look_from, look_at=look_at, probe_sphere=sphere,
                      directional=not a.no_directional, lightmap_filter=a.lightmap_filter, layers=layers)


def layer_weights(given: list) -> dict | None:
    """{name: weight} of --layer NAME=WEIGHT arguments (None for none); ValueError naming a bad one."""
    out = {}
    for item in given:
        name, sep, value = item.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = float("nan")
        if not sep or not name or not math.isfinite(weight):
            raise ValueError(f"--layer {item!r}: give NAME=WEIGHT, a layer's name and a finite number (e.g. night=0.5)")
        out[name] = weight
    return out or None

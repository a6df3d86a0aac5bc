"""Viewer benchmark: frames per second of the headless renderer (EGL, llvmpipe here).

    python benchmarks/viewer.py [--size 1280x720] [--frames 30]

Scenes: the baked Cornell box, and a generated one-million-triangle scene (a 708 x 708 grid of
quads, wavy, with TEXCOORD_1 and a MOZ_lightmap texture) written as a GLB: the viewer reads it
from the file like any other. Each frame draws into an offscreen target and waits for the GPU
(ctx.finish) so the time is the frame's; one warm-up frame is not counted; medians are printed.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import gltfdoc
from lightbake.run.bake import bake
from lightbake.viewer import scene as vscene
from lightbake.viewer.render import Renderer, camera_for, headless_context


def million_triangles(path: Path, n: int = 708) -> Path:
    import pygltflib as gl
    from PIL import Image
    g = np.linspace(0, 1, n + 1)
    u, v = np.meshgrid(g, g)
    pos = np.stack([(u - 0.5) * 20, 0.3 * np.sin(u * 40) * np.cos(v * 30), (v - 0.5) * 20], -1).reshape(-1, 3)
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3), np.stack([a, c, b], -1).reshape(-1, 3)])
    uv = np.stack([u, v], -1).reshape(-1, 2).astype(np.float32)
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    x, y = np.meshgrid(np.linspace(0, 1, 512), np.linspace(0, 1, 512))
    lm = (np.stack([0.5 + 0.5 * np.sin(x * 20), 0.5 + 0.5 * np.cos(y * 17), 0.5 * np.ones_like(x)], -1) * 255)
    buf = io.BytesIO()
    Image.fromarray(lm.astype(np.uint8)).save(buf, format="PNG")
    tex = gltfdoc.add_png_image(blob, buf.getvalue(), "lightmap")
    mat = gltfdoc.add_material(doc, "ground", (0.8, 0.8, 0.8, 1))
    doc.materials[mat].extensions = {"MOZ_lightmap": {"index": tex, "texCoord": 1, "intensity": 1.0}}
    gltfdoc.use_extension(doc, "MOZ_lightmap")
    mesh = gltfdoc.add_mesh(blob, "grid", pos, faces, mat, np.tile([0, 1.0, 0], (len(pos), 1)), uv)
    doc.meshes[mesh].primitives[0].attributes.TEXCOORD_1 = blob.add_accessor(uv, gl.ARRAY_BUFFER)
    gltfdoc.add_node(doc, "grid", mesh)
    blob.finish().save_binary(str(path))
    return path


def fps(path: Path, size, frames: int) -> tuple[float, int]:
    view = vscene.read(path)
    ctx = headless_context()
    try:
        r = Renderer(ctx, view)
        cam = camera_for(view, None, size[0] / size[1])
        target = ctx.framebuffer(color_attachments=[ctx.texture(size, 4)])
        times = []
        for i in range(frames + 1):
            t = time.perf_counter()
            r.draw(size, *cam, target=target)
            ctx.finish()
            if i:
                times.append(time.perf_counter() - t)
    finally:
        ctx.release()
    return 1.0 / statistics.median(times), sum(len(d.indices) for d in view.draws)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--frames", type=int, default=30)
    a = ap.parse_args(argv)
    size = tuple(int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cornell = tmp / "cornell.glb"
        bake(fixtures.CORNELL_BOX, cornell, Settings(quality="draft"), tmp / "r.json")
        big = million_triangles(tmp / "million.glb")
        import moderngl
        ctx = moderngl.create_standalone_context(backend="egl")
        renderer = ctx.info["GL_RENDERER"]
        ctx.release()
        print(f"headless viewer, {size[0]}x{size[1]}, 4x MSAA, {renderer}; median of {a.frames} frames")
        for name, p in (("cornell box", cornell), ("1M-triangle grid", big)):
            f, tris = fps(p, size, a.frames)
            print(f"{name:<18}{tris:>10d} triangles {f:>8.1f} fps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

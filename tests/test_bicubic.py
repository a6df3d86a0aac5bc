"""The viewer's B-spline bicubic lightmap fetch (issue 28, part 3): the GLSL of four bilinear taps
against a slow, obviously right reference (the 4 x 4 texels' cubic B-spline weights summed in
numpy), and the viewer's --lightmap-filter.

Tolerance of the GLSL against the reference: the four taps are the GPU's own bilinear filter,
whose weights are quantised to its sub-texel precision (8 bits on Mesa's llvmpipe, the least
OpenGL allows being 4): a tap's weight errs by at most 2^-8 per axis, so with texels in [0, 1] a
tap errs by at most 2 x 2^-8 x 1 and the four, weighted by g0 and g1 (which sum to 1 per axis),
by the same 2^-7 = 0.0078. Held to 0.01.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightbake.viewer.filters import BSPLINE_GLSL
from lightbake.viewer.render import Renderer, headless_context
from lightbake.viewer.scene import ViewerError

QUAD_VERTEX = """
#version 330
in vec2 in_xy; out vec2 v_uv;
uniform vec2 lo; uniform vec2 hi;
void main() { v_uv = lo + (hi - lo) * (in_xy * 0.5 + 0.5); gl_Position = vec4(in_xy, 0.0, 1.0); }
"""
QUAD_FRAGMENT = """
#version 330
uniform sampler2D tex; in vec2 v_uv; out vec4 f_color;
""" + BSPLINE_GLSL + """
void main() { f_color = bspline_tap(tex, v_uv); }
"""


def bspline_weights(f: np.ndarray) -> np.ndarray:
    """(..., 4) the uniform cubic B-spline's weights of texels -1, 0, 1, 2 at fraction f."""
    return np.stack([(1 - f) ** 3, 3 * f ** 3 - 6 * f ** 2 + 4, -3 * f ** 3 + 3 * f ** 2 + 3 * f + 1, f ** 3], -1) / 6


def bspline_reference(texels: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(len(t), len(s), C) the B-spline of texels (H, W, C) (row r at t = (r + 0.5) / H), its
    texel indices clamped to the image as CLAMP_TO_EDGE does, summed texel by texel."""
    h, w = texels.shape[:2]
    out = np.zeros((len(t), len(s), texels.shape[2]))
    xs, ys = s * w - 0.5, t * h - 0.5
    ix, iy = np.floor(xs).astype(int), np.floor(ys).astype(int)
    wx, wy = bspline_weights(xs - ix), bspline_weights(ys - iy)
    for a in range(4):
        for b in range(4):
            rows = np.clip(iy + b - 1, 0, h - 1)
            cols = np.clip(ix + a - 1, 0, w - 1)
            out += (wy[:, b][:, None] * wx[:, a][None, :])[..., None] * texels[rows][:, cols]
    return out


def test_bspline_weights_sum_to_one_and_reproduce_a_linear_ramp():
    f = np.linspace(0, 1, 11)
    w = bspline_weights(f)
    assert np.allclose(w.sum(-1), 1.0)
    # linear precision: the weights' centroid over texels -1, 0, 1, 2 is f itself
    assert np.allclose(w @ np.array([-1.0, 0.0, 1.0, 2.0]), f)


def test_the_glsl_four_tap_fetch_is_the_4x4_bspline():
    rng = np.random.default_rng(3)
    texels = rng.random((6, 8, 4)).astype(np.float32)
    size = (64, 48)
    lo, hi = np.array([-0.1, -0.1]), np.array([1.1, 1.1])  # past the edges: the clamping too
    ctx = headless_context()
    try:
        tex = ctx.texture((8, 6), 4, texels.tobytes(), dtype="f4")
        tex.filter = (ctx.LINEAR, ctx.LINEAR)
        tex.repeat_x = tex.repeat_y = False
        prog = ctx.program(vertex_shader=QUAD_VERTEX, fragment_shader=QUAD_FRAGMENT)
        prog["lo"].value, prog["hi"].value = tuple(lo), tuple(hi)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32)
        vao = ctx.vertex_array(prog, [(ctx.buffer(quad.tobytes()), "2f", "in_xy")])
        target = ctx.texture(size, 4, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[target])
        fbo.use()
        tex.use(0)
        prog["tex"].value = 0
        vao.render(mode=ctx.TRIANGLE_STRIP)
        got = np.frombuffer(target.read(), np.float32).reshape(size[1], size[0], 4)
    finally:
        ctx.release()
    s = lo[0] + (hi[0] - lo[0]) * (np.arange(size[0]) + 0.5) / size[0]  # pixel centres
    t = lo[1] + (hi[1] - lo[1]) * (np.arange(size[1]) + 0.5) / size[1]
    want = bspline_reference(texels.astype(np.float64), s, t)
    assert np.abs(got - want).max() < 0.01
    # and it is not bilinear: at a texel's centre the B-spline weighs it (4/6)^2, not 1
    assert np.abs(want - texels[np.clip(((t * 6) - 0.5).round().astype(int), 0, 5)][:, np.clip(
        ((s * 8) - 0.5).round().astype(int), 0, 7)]).max() > 0.1


@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    import viewer_refs
    return viewer_refs.bake_cornell(tmp_path_factory.mktemp("bicubic"))


def test_the_viewer_draws_bicubic_by_default_and_bilinear_on_request(cornell, tmp_path, capsys):
    from PIL import Image

    from lightbake.cli.main import main
    from lightbake.viewer.render import screenshot
    size = (320, 180)
    default = screenshot(cornell, None, size, None, 0.0, "lightmap").astype(float)
    bicubic = screenshot(cornell, None, size, None, 0.0, "lightmap", lightmap_filter="bicubic").astype(float)
    bilinear = screenshot(cornell, None, size, None, 0.0, "lightmap", lightmap_filter="bilinear").astype(float)
    assert np.array_equal(default, bicubic)
    d = np.abs(bicubic - bilinear)
    # A 128-texel lightmap seen at about a texel a pixel: the B-spline moves smooth areas by a
    # fraction of a level, and the steep ones (shadow edges) by more; never the whole image.
    assert 0.05 < d.mean() < 2.0 and d.max() > 2
    out = tmp_path / "b.png"
    assert main(["view", str(cornell), "--screenshot", str(out), "--size", "320x180", "--exposure", "0",
                 "--mode", "lightmap", "--lightmap-filter", "bilinear"]) == 0
    assert np.array_equal(np.asarray(Image.open(out)).astype(float), bilinear)
    with pytest.raises(SystemExit):
        main(["view", str(cornell), "--lightmap-filter", "trilinear"])
    assert "invalid choice" in capsys.readouterr().err


def test_an_unknown_filter_is_a_viewer_error():
    from lightbake.viewer import scene
    with pytest.raises(ViewerError, match="lightmap filter"):
        Renderer(None, scene.View.__new__(scene.View), lightmap_filter="nearest")

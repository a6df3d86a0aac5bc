"""Draws a View with moderngl, as a game engine would shade a lightmapped glTF.

Shading (mode 'lit'): base colour (factor x texture, the texture decoded from sRGB by the GPU)
times the lightmap (MOZ_lightmap texture, sRGB-decoded, times its intensity) times 2^exposure,
plus emission times 2^exposure, with issue 29's light modes and layers (lights.py). Primitives without
a lightmap show their base colour unlit. Other modes: 'lightmap' (lighting alone), 'albedo', 'charts' (a
colour per lightmap chart), 'uv-density' (lightmap texels per metre, triangle by triangle, blue sparse to red dense, on a
log scale over a factor of 16 about the area-weighted median: green is the median the bake's
report gives as texel_density, yellow twice it, cyan half it, grey no lightmap).

Lightmap filter: the lightmap and directional maps are read 'bicubic' (the default) or 'bilinear' (filters.py).

Alpha, as glTF's alphaMode says and engines draw it: OPAQUE ignores alpha (base colour factor
alpha times the texture's); MASK discards fragments whose alpha is below alphaCutoff (default
0.5); BLEND draws after everything opaque, without writing depth, blended over what is behind
(src x alpha + dst x (1 - alpha)), the BLEND primitives from the farthest to the nearest and each
one's triangles back to front, so that overlapping panes compose in the right order.

A test sphere lit by the file's light probes (`--probe-sphere X,Y,Z`, lightbake's --probes):
albedo PROBE_ALBEDO times E(n)/pi of the probes' SH, interpolated trilinearly at its centre,
evaluated at each vertex normal, times 2^exposure; drawn with the opaque primitives.

Exposure: a number of stops (EV: the image times 2^EV), or 'auto': metered on the image itself, so
that a scene in any units (Blender's watts, candela, a lightmap 683 times too bright) or at any
scale shows neither black nor white. The 90th percentile of the luminance of the pixels the scene
covers goes to 0.8 (highlights just below white; emitters and hot spots above it clip, as a
camera's do), raised where that leaves the median below 0.05 (a few bright pixels over a dark
scene), by at most 3 stops.

The scene is drawn in linear light into a 4x multisampled RGBA16F target, resolved, then a
full-screen pass applies the tone curve and encodes sRGB. Tone curves: 'clamp' (the default:
linear, clipped at 1, which is what three.js's NoToneMapping shows) or 'reinhard' (x / (1 + x)
per channel).
"""

from __future__ import annotations

import logging

import numpy as np

from .filters import BSPLINE_GLSL, LIGHTMAP_FILTERS
from .lights import DIRECT_GLSL, LAYERS_GLSL, drawn_lights, layer_uniforms, light_uniforms
from .scene import View, ViewerError, check_layer_weights

log = logging.getLogger(__name__)

MODES = ("lit", "lightmap", "albedo", "charts", "uv-density")
ALPHA_MODES = ("OPAQUE", "MASK", "BLEND")
AUTO_KEY = 0.8  # auto exposure: the 90th percentile of the covered pixels' luminance goes here
AUTO_FLOOR = 0.05  # ... raised (at most AUTO_LIFT stops) where that leaves the median below this
AUTO_LIFT = 3.0
LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear RGB
TONES = ("clamp", "reinhard")
_IDENTITY = np.eye(3)
GL_SRGB8_ALPHA8 = 0x8C43
GL_RGBA8 = 0x8058

VERTEX = """
#version 330
uniform mat4 clip_from_world;
in vec3 in_pos; in vec2 in_uv0; in vec2 in_uv1; in vec3 in_nrm; in vec4 in_tan;
out vec2 v_uv0; out vec2 v_uv1; out vec3 v_nrm; out vec4 v_tan; out vec3 v_pos;
void main() {
    gl_Position = clip_from_world * vec4(in_pos, 1.0);
    v_uv0 = in_uv0; v_uv1 = in_uv1; v_nrm = in_nrm; v_tan = in_tan; v_pos = in_pos;
}
"""

FRAGMENT = """
#version 330
uniform sampler2D base_tex; uniform sampler2D emis_tex; uniform sampler2D lightmap;
uniform usampler2D tri_chart; uniform sampler2D tri_texel;
uniform vec4 base_factor; uniform vec3 emission; uniform float lm_intensity; uniform float exposure;
uniform bool has_base; uniform bool has_emis; uniform bool has_lm; uniform int mode; uniform int tri_offset;
uniform bool base_on_uv1; uniform bool lm_rgbm;
uniform mat3 base_xf; uniform mat3 emis_xf;  // KHR_texture_transform, on glTF's uvs (v down)
uniform float density_mid; uniform int alpha_mode; uniform float alpha_cutoff;
// lightbake --directional: E_c(n')/pi = L0_c max(0, 1 + u_c . (n' - n)), u_c = texel * scale + bias
// (TEXCOORD_1), n the vertex normal, n' the normal-mapped one (the material's normalTexture)
uniform sampler2D normal_tex; uniform bool has_normal; uniform float normal_scale; uniform bool normal_on_uv1;
uniform mat3 normal_xf;
uniform sampler2D dir_r; uniform sampler2D dir_g; uniform sampler2D dir_b; uniform bool has_dir;
uniform vec3 dir_scale[3]; uniform vec3 dir_bias[3];
uniform bool lm_bicubic;  // the lightmap filter: cubic B-spline (4 bilinear taps) or bilinear
in vec2 v_uv0; in vec2 v_uv1; in vec3 v_nrm; in vec4 v_tan; in vec3 v_pos;
out vec4 f_color;
""" + DIRECT_GLSL + """vec3 hue(float h) { return clamp(abs(mod(h * 6.0 + vec3(0.0, 4.0, 2.0), 6.0) - 3.0) - 1.0, 0.0, 1.0); }
ivec2 tri_texel_of(int id) { int w = textureSize(tri_chart, 0).x; return ivec2(id % w, id / w); }
// The texture coordinates come with v flipped for OpenGL's image rows (1 - v): the transform is
// glTF's, so it applies between two flips.
vec2 moved(mat3 m, vec2 t) { vec3 g = m * vec3(t.x, 1.0 - t.y, 1.0); return vec2(g.x, 1.0 - g.y); }
""" + BSPLINE_GLSL + """vec4 light_tap(sampler2D tex, vec2 uv) { return lm_bicubic ? bspline_tap(tex, uv) : texture(tex, uv); }
""" + LAYERS_GLSL + """void main() {
    vec4 base = base_factor;
    if (has_base) base *= texture(base_tex, moved(base_xf, base_on_uv1 ? v_uv1 : v_uv0));
    float alpha = 1.0;  // OPAQUE
    if (alpha_mode == 1 && base.a < alpha_cutoff) discard;  // MASK
    if (alpha_mode == 2) alpha = clamp(base.a, 0.0, 1.0);  // BLEND
    vec3 emit = emission;
    if (has_emis) emit *= texture(emis_tex, moved(emis_xf, v_uv0)).rgb;
    vec4 lm_texel = light_tap(lightmap, v_uv1);
    vec3 light = has_lm ? (lm_rgbm ? lm_texel.rgb * lm_texel.a : lm_texel.rgb) * lm_intensity : vec3(1.0);
    if (has_lm && layer_count > 0) light = layer_light(v_uv1);  // lights.LAYERS_GLSL: the weighted layers
    vec3 n = normalize(v_nrm);
    if (!gl_FrontFacing) n = -n;
    vec3 nm = n;
    if (has_normal) {  // glTF: n' = T x + B y + N z, B = cross(N, T) w, xy scaled
        vec3 t = normalize(v_tan.xyz - n * dot(n, v_tan.xyz));
        vec3 b = cross(n, t) * (v_tan.w < 0.0 ? -1.0 : 1.0);
        vec3 m = texture(normal_tex, moved(normal_xf, normal_on_uv1 ? v_uv1 : v_uv0)).xyz * 2.0 - 1.0;
        m.xy *= normal_scale;
        nm = normalize(t * m.x + b * m.y + n * m.z);
    }
    if (has_lm && has_dir) {
        vec3 dn = nm - n;
        vec3 ur = light_tap(dir_r, v_uv1).rgb * dir_scale[0] + dir_bias[0];
        vec3 ug = light_tap(dir_g, v_uv1).rgb * dir_scale[1] + dir_bias[1];
        vec3 ub = light_tap(dir_b, v_uv1).rgb * dir_scale[2] + dir_bias[2];
        light *= max(vec3(0.0), 1.0 + vec3(dot(ur, dn), dot(ug, dn), dot(ub, dn)));
    }
    if (has_lm && light_count > 0) light += direct_light(v_pos, nm, v_uv1);
    float gain = exp2(exposure);
    vec3 c;
    int id = tri_offset + gl_PrimitiveID;
    if (mode == 0) c = (base.rgb * light + emit) * gain;
    else if (mode == 1) c = light * gain;
    else if (mode == 2) c = base.rgb;
    else if (mode == 3) {
        uint chart = texelFetch(tri_chart, tri_texel_of(id), 0).r;
        c = hue(fract(float(chart) * 0.61803398875)) * 0.85 + 0.15;
        c = c * c;  // the hues are picked in display space
    } else {
        float tpm = texelFetch(tri_texel, tri_texel_of(id), 0).r;
        float t = tpm > 0.0 ? clamp(0.5 + log2(tpm / density_mid) / 4.0, 0.0, 1.0) : 0.0;
        c = tpm > 0.0 ? hue(0.66 * (1.0 - t)) : vec3(0.3);
        c = c * c;
    }
    f_color = vec4(c, alpha);  // alpha also marks the pixels the scene covers (auto exposure)
}
"""

SPHERE_VERTEX = """
#version 330
uniform mat4 clip_from_world;
in vec3 in_pos; in vec3 in_col;
out vec3 v_col;
void main() { gl_Position = clip_from_world * vec4(in_pos, 1.0); v_col = in_col; }
"""

SPHERE_FRAGMENT = """
#version 330
uniform float exposure;
in vec3 v_col; out vec4 f_color;
void main() { f_color = vec4(v_col * exp2(exposure), 1.0); }
"""

PROBE_ALBEDO = 0.8  # the test sphere's diffuse albedo


def sh_basis(n: np.ndarray) -> np.ndarray:
    """(m, 9) the probes' SH basis at unit normals (m, 3): three.js SphericalHarmonics3's order, as
    lightbake.core.sh.basis (the viewer loads no baker module, so it has its own)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack([np.full(len(n), 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                     1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)


def probe_sh_at(probes: dict, point) -> np.ndarray:
    """(9, 3) the probes' SH at a point: trilinear between the 8 probes of its grid cell (clamped
    to the grid), over the valid ones (their weights renormalised); the nearest valid probe's
    where none of the 8 is valid."""
    origin, spacing = np.asarray(probes["origin"], float), float(probes["spacing"])
    dims = np.asarray(probes["dims"], int)
    sh = np.array([p["sh"] for p in probes["probes"]], float)
    valid = np.array([bool(p["valid"]) for p in probes["probes"]])
    if not valid.any():
        raise ViewerError("the file's light probes are all invalid (inside geometry)")
    f = np.clip((np.asarray(point, float) - origin) / spacing, 0, dims - 1)
    i0 = np.minimum(np.floor(f).astype(int), np.maximum(dims - 2, 0))
    t = f - i0
    acc, total = np.zeros((9, 3)), 0.0
    for corner in np.ndindex(2, 2, 2):
        idx = np.minimum(i0 + corner, dims - 1)
        k = int(idx[0] + dims[0] * (idx[1] + dims[1] * idx[2]))
        w = float(np.prod(np.where(corner, t, 1 - t)))
        if valid[k] and w > 0:
            acc += w * sh[k]
            total += w
    if total > 0:
        return acc / total
    pos = np.array([p["position"] for p in probes["probes"]], float)
    k = int(np.argmin(np.where(valid, np.linalg.norm(pos - point, axis=1), np.inf)))
    return sh[k]


def sphere_mesh(centre, radius, sh, rings=32, segments=64):
    """A UV sphere (positions, colours (albedo x E(n)/pi of the SH at each normal), indices)."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    col = np.maximum(PROBE_ALBEDO * (sh_basis(n) @ sh), 0.0)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = (i * (segments + 1) + j).ravel()
    b, c, d = a + segments + 1, a + segments + 2, a + 1
    idx = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])  # counter-clockwise from outside
    return np.asarray(centre, float) + radius * n, col, idx


RESOLVE_VERTEX = """
#version 330
in vec2 in_xy; out vec2 v_uv;
void main() { v_uv = in_xy * 0.5 + 0.5; gl_Position = vec4(in_xy, 0.0, 1.0); }
"""

RESOLVE_FRAGMENT = """
#version 330
uniform sampler2D hdr; uniform int tone;
in vec2 v_uv; out vec4 f_color;
vec3 srgb(vec3 x) { return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, x)); }
void main() {
    vec3 c = max(texture(hdr, v_uv).rgb, 0.0);
    if (tone == 1) c = c / (1.0 + c);
    f_color = vec4(srgb(clamp(c, 0.0, 1.0)), 1.0);
}
"""


def perspective(yfov, aspect, znear, zfar):
    f = 1.0 / np.tan(yfov / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    if zfar is None:
        m[2, 2], m[2, 3] = -1.0, -2 * znear
    else:
        m[2, 2], m[2, 3] = (zfar + znear) / (znear - zfar), 2 * zfar * znear / (znear - zfar)
    m[3, 2] = -1.0
    return m


def look_at_matrix(eye, target, up=(0.0, 1.0, 0.0)):
    """world_from_camera for a camera at eye looking at target (camera looks down its -Z)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = eye - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def auto_camera(bounds, yfov=np.radians(45), aspect=16 / 9):
    """Framed on the bounds: looking at the centre from the front (+Z), a little above."""
    centre = bounds.mean(0)
    radius = max(np.linalg.norm(bounds[1] - bounds[0]) / 2, 1e-6)
    fov = min(yfov, 2 * np.arctan(np.tan(yfov / 2) * aspect))
    dist = radius / np.sin(fov / 2)
    d = np.array([0.0, 0.35, 1.0])
    eye = centre + d / np.linalg.norm(d) * dist
    return look_at_matrix(eye, centre), yfov, dist * 0.01, dist * 4 + radius


class Renderer:
    """Holds the GPU resources of one View on one moderngl context."""

    def __init__(self, ctx, view: View, samples: int = 4, probe_sphere=None, directional: bool = True,
                 lightmap_filter: str = "bicubic", layers: dict | None = None):
        """probe_sphere: a point where a test sphere (albedo PROBE_ALBEDO) lit by the file's light
        probes is drawn, as a dynamic object in an engine would be. directional: shade with the
        file's directional lightmaps (lightbake --directional) and normal maps where it has them
        (False: the lightmap alone, as an undirected bake shows). lightmap_filter: 'bicubic' or
        'bilinear' (see the module's docstring); an attribute, so a window can switch it. layers: {name: weight}
        of the file's light layers (lights.LAYERS_GLSL), None: the lightmap (every layer at weight 1)."""
        if lightmap_filter not in LIGHTMAP_FILTERS:
            raise ViewerError(f"unknown lightmap filter {lightmap_filter!r}; one of {', '.join(LIGHTMAP_FILTERS)}")
        self.ctx, self.view, self.samples, self.directional = ctx, view, samples, directional
        self.lightmap_filter, self.layer_weights, self.lights = lightmap_filter, check_layer_weights(view, layers), drawn_lights(view)
        self.sphere = None
        if probe_sphere is not None:
            if view.probes is None:
                raise ViewerError("--probe-sphere: the file has no light probes (bake it with --probes)")
            sh = probe_sh_at(view.probes, probe_sphere)
            radius = 0.35 * float(view.probes["spacing"])
            pos, col, idx = sphere_mesh(probe_sphere, radius, sh)
            self.sphere_prog = ctx.program(vertex_shader=SPHERE_VERTEX, fragment_shader=SPHERE_FRAGMENT)
            vbo = ctx.buffer(np.concatenate([pos, col], 1).astype(np.float32).tobytes())
            ibo = ctx.buffer(idx.astype(np.uint32).tobytes())
            self.sphere = ctx.vertex_array(self.sphere_prog, [(vbo, "3f 3f", "in_pos", "in_col")], ibo, 4)
        self.prog = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
        self.resolve_prog = ctx.program(vertex_shader=RESOLVE_VERTEX, fragment_shader=RESOLVE_FRAGMENT)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32)
        self.quad = ctx.vertex_array(self.resolve_prog, [(ctx.buffer(quad.tobytes()), "2f", "in_xy")])
        self.textures = []
        for t in view.textures:
            h, w = t.pixels.shape[:2]
            if t.pixels.dtype == np.float32:  # an EXR lightmap: float RGB
                tex = ctx.texture((w, h), 3, np.ascontiguousarray(t.pixels[::-1]).tobytes(), dtype="f4")
            else:
                tex = ctx.texture((w, h), 4, np.ascontiguousarray(t.pixels[::-1]).tobytes(),
                                  internal_format=GL_SRGB8_ALPHA8 if t.srgb else GL_RGBA8)
            # The glTF sampler's filters and wraps, as an engine applies them (default: trilinear, repeat).
            mn = t.min_filter or ctx.LINEAR_MIPMAP_LINEAR
            if mn in (ctx.NEAREST_MIPMAP_NEAREST, ctx.LINEAR_MIPMAP_NEAREST, ctx.NEAREST_MIPMAP_LINEAR,
                      ctx.LINEAR_MIPMAP_LINEAR):
                tex.build_mipmaps()
            tex.filter = (mn, t.mag_filter or ctx.LINEAR)
            tex.repeat_x = t.wrap_s != 33071  # CLAMP_TO_EDGE; MIRRORED_REPEAT shows as repeat
            tex.repeat_y = t.wrap_t != 33071
            self.textures.append(tex)
        self.white = ctx.texture((1, 1), 4, bytes([255, 255, 255, 255]))
        self.vaos, self.ibos, self.tri_centres, self.centres = [], [], [], []
        charts, texel, areas, offsets, off = [], [], [], [], 0
        chart_base = 0
        for d in view.draws:
            # Flip v: glTF's uv origin is the image's top-left, the textures were uploaded bottom-up.
            tangents = d.tangents if d.tangents is not None else np.tile([1.0, 0.0, 0.0, 1.0], (len(d.positions), 1))
            data = np.concatenate([d.positions, d.uv0 * [1, -1] + [0, 1], d.uv1 * [1, -1] + [0, 1], d.normals,
                                   tangents], 1).astype(np.float32)
            vbo = ctx.buffer(data.tobytes())
            ibo = ctx.buffer(d.indices.astype(np.uint32).tobytes())
            names = ["in_pos", "in_uv0", "in_uv1", "in_nrm", "in_tan"]
            live = [n for n in names if n in self.prog]
            fmt = " ".join(f if n in live else f"{f[0]}x4" for n, f in zip(names, ("3f", "2f", "2f", "3f", "4f")))
            vao = ctx.vertex_array(self.prog, [(vbo, fmt, *live)], ibo, 4)
            self.vaos.append(vao)
            self.ibos.append(ibo)
            tri_centres = d.positions[d.indices.astype(np.int64)].mean(1).astype(np.float64) if len(d.indices) \
                else np.zeros((0, 3))
            self.tri_centres.append(tri_centres if d.alpha_mode == "BLEND" else None)
            self.centres.append(tri_centres.mean(0) if len(tri_centres) else np.zeros(3))
            charts.append(d.chart + chart_base + (d.lightmap + 1) * 100003)
            chart_base += int(d.chart.max(initial=0)) + 1
            if d.lightmap >= 0:  # texels per metre: sqrt(texel-space area / world area)
                h, w = view.textures[d.lightmap].pixels.shape[:2]
                texel.append(np.where(d.texel_size > 0, np.sqrt(w * h) / np.maximum(d.texel_size, 1e-30), 0.0))
            else:
                texel.append(np.zeros(len(d.indices), np.float32))
            p = d.positions[d.indices.astype(np.int64)].astype(np.float64)
            areas.append(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1))
            offsets.append(off)
            off += len(d.indices)
        self.offsets = offsets
        all_texel = np.concatenate(texel) if texel else np.zeros(1, np.float32)
        all_area = np.concatenate(areas) if areas else np.zeros(1)
        live = (all_texel > 0) & (all_area > 0)
        # the area-weighted median, as the report's texel_density (stages.texels.weighted_quantiles)
        self.density_mid = float(_weighted_median(all_texel[live], all_area[live])) if live.any() else 1.0
        log.info("viewer: uv-density about a median of %.4g lightmap texels per metre", self.density_mid)
        self.tri_chart = self._table(np.concatenate(charts).astype(np.uint32), "u4")
        self.tri_texel = self._table(all_texel.astype(np.float32), "f4")
        self.size = None

    def _table(self, values, dtype):
        w = 4096
        h = max(1, -(-len(values) // w))
        pad = np.zeros(w * h, values.dtype)
        pad[:len(values)] = values
        tex = self.ctx.texture((w, h), 1, pad.tobytes(), dtype=dtype)
        tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        return tex

    def _targets(self, size):
        if self.size == size:
            return
        ctx = self.ctx
        self.msaa = ctx.framebuffer(color_attachments=[ctx.renderbuffer(size, 4, samples=self.samples, dtype="f2")],
                                    depth_attachment=ctx.depth_renderbuffer(size, samples=self.samples))
        self.hdr_tex = ctx.texture(size, 4, dtype="f2")
        self.hdr = ctx.framebuffer(color_attachments=[self.hdr_tex])
        self.ldr = ctx.framebuffer(color_attachments=[ctx.texture(size, 4)])
        self.size = size

    def _scene(self, size, world_from_camera, yfov, znear, zfar, mode, exposure):
        """Draw the scene in linear light into self.hdr (resolved from the multisampled target)."""
        ctx = self.ctx
        self._targets(size)
        w, h = size
        camera_from_world = np.linalg.inv(world_from_camera)
        clip = perspective(yfov, w / h, znear, zfar) @ camera_from_world
        self.msaa.use()
        ctx.enable(ctx.DEPTH_TEST)
        ctx.front_face = "ccw"  # draws are in world space with mirrored nodes' winding turned (scene._draw)
        self.msaa.clear(0.0, 0.0, 0.0, 0.0)
        p = self.prog
        p["clip_from_world"].write(clip.T.astype("f4").tobytes())
        p["mode"].value = MODES.index(mode)
        p["exposure"].value = float(exposure)
        p["density_mid"].value = self.density_mid
        p["lm_bicubic"].value = self.lightmap_filter == "bicubic"
        for name, unit in (("base_tex", 0), ("emis_tex", 1), ("lightmap", 2), ("tri_chart", 3), ("tri_texel", 4),
                           ("normal_tex", 5), ("dir_r", 6), ("dir_g", 7), ("dir_b", 8), ("shadowmask", 9)):
            p[name].value = unit
        light_uniforms(p, self.lights)
        self.tri_chart.use(3)
        self.tri_texel.use(4)
        # Opaque and masked primitives first, writing depth; then the blended ones, farthest first,
        # each with its triangles sorted back to front, testing depth without writing it.
        view_z = camera_from_world[2, :3]  # camera space z of a world point, less the constant
        solid = [k for k, d in enumerate(self.view.draws) if d.alpha_mode != "BLEND"]
        blended = [k for k, d in enumerate(self.view.draws) if d.alpha_mode == "BLEND"]
        blended.sort(key=lambda k: float(self.centres[k] @ view_z))  # most negative z: farthest
        for k in solid:
            self._draw_one(k)
        if self.sphere is not None:
            ctx.enable(ctx.CULL_FACE)
            self.sphere_prog["clip_from_world"].write(clip.T.astype("f4").tobytes())
            self.sphere_prog["exposure"].value = float(exposure) if mode in ("lit", "lightmap") else 0.0
            self.sphere.render()
        if blended:
            self.msaa.depth_mask = False
            ctx.enable(ctx.BLEND)
            # colour: over; alpha: coverage, 1 - prod(1 - a)
            ctx.blend_func = ctx.SRC_ALPHA, ctx.ONE_MINUS_SRC_ALPHA, ctx.ONE, ctx.ONE_MINUS_SRC_ALPHA
            for k in blended:
                d = self.view.draws[k]
                z = self.tri_centres[k] @ view_z
                order = np.argsort(z, kind="stable")  # farthest (most negative z) first
                self.ibos[k].write(np.ascontiguousarray(d.indices[order]).astype(np.uint32).tobytes())
                self._draw_one(k)
            ctx.disable(ctx.BLEND)
            self.msaa.depth_mask = True
        ctx.copy_framebuffer(self.hdr, self.msaa)
        ctx.disable(ctx.CULL_FACE)
        ctx.disable(ctx.DEPTH_TEST)

    def _draw_one(self, k):
        ctx, p, d = self.ctx, self.prog, self.view.draws[k]
        p["base_factor"].value = tuple(float(x) for x in d.base_color)
        p["emission"].value = tuple(float(x) for x in d.emission)
        p["lm_intensity"].value = float(d.lightmap_intensity)
        p["tri_offset"].value = int(self.offsets[k])
        p["base_on_uv1"].value = d.base_uv == 1
        p["alpha_mode"].value = ALPHA_MODES.index(d.alpha_mode)
        p["alpha_cutoff"].value = float(d.alpha_cutoff)
        for name, xf in (("base_xf", d.base_uv_transform), ("emis_xf", d.emissive_uv_transform)):
            p[name].write((_IDENTITY if xf is None else xf).T.astype("f4").tobytes())  # GLSL: column-major
        p["lm_rgbm"].value = bool(d.lightmap_rgbm)
        # glTF: a single-sided material's back faces are culled (the two sides of a lightmapped
        # double-sided sheet are two single-sided primitives, each with its own lightmap).
        if d.double_sided:
            ctx.disable(ctx.CULL_FACE)
        else:
            ctx.enable(ctx.CULL_FACE)
        for flag, idx, unit in (("has_base", d.base_texture, 0), ("has_emis", d.emissive_texture, 1),
                                ("has_lm", d.lightmap, 2), ("has_normal", d.normal_texture, 5), ("has_sm", d.shadowmask, 9)):
            p[flag].value = idx >= 0
            (self.textures[idx] if idx >= 0 else self.white).use(unit)
        layer_uniforms(p, d, self.textures, self.white, self.layer_weights)
        p["normal_scale"].value = float(d.normal_scale)
        p["normal_on_uv1"].value = d.normal_uv == 1
        p["normal_xf"].write((_IDENTITY if d.normal_uv_transform is None else d.normal_uv_transform).T.astype("f4").tobytes())
        on = d.directional is not None and self.directional
        p["has_dir"].value = on
        for unit, idx in zip((6, 7, 8), d.directional if on else (-1, -1, -1)):
            (self.textures[idx] if idx >= 0 else self.white).use(unit)
        if on:
            p["dir_scale"].write(np.asarray(d.directional_scale, "f4").tobytes())
            p["dir_bias"].write(np.asarray(d.directional_bias, "f4").tobytes())
        self.vaos[k].render()

    def hdr_pixels(self, size, world_from_camera, yfov, znear, zfar, mode="lit", exposure=0.0) -> np.ndarray:
        """The linear image before the tone curve: (H, W, 4) float32, top row first, alpha the
        scene's coverage of each pixel (0: background)."""
        self._scene(size, world_from_camera, yfov, znear, zfar, mode, exposure)
        w, h = size
        return np.frombuffer(self.hdr_tex.read(), np.float16).reshape(h, w, 4)[::-1].astype(np.float32)

    def auto_exposure(self, size, world_from_camera, yfov, znear, zfar, mode="lit") -> float:
        """The exposure (EV) that puts the 90th percentile of the covered pixels' luminance at
        AUTO_KEY (see the module's docstring). Metered on the image at the last estimate until it
        moves by less than 0.05 EV, so that neither half-float overflow (a scene thousands of
        times too bright) nor underflow (too dark) skews it. 0 where nothing lit is in view and
        for the modes that have no exposure."""
        if mode not in ("lit", "lightmap"):
            return 0.0
        ev = 0.0
        for _ in range(6):
            img = self.hdr_pixels(size, world_from_camera, yfov, znear, zfar, mode, ev)
            covered = img[..., 3] > 0.5
            if not covered.any():
                return ev
            y = np.nan_to_num(img[covered][:, :3] @ LUMA, nan=0.0, posinf=np.inf)
            p90, median = np.percentile(y, 90), np.median(y)
            if not np.isfinite(p90):
                step = -10.0  # overflowed half floats: far too bright
            elif p90 <= 0:
                top = y.max()
                if top <= 0:
                    return ev  # black where the scene is: nothing to expose
                step = float(np.log2(AUTO_KEY / top))
            else:
                gain = AUTO_KEY / p90
                if 0 < median * gain < AUTO_FLOOR:
                    gain = min(AUTO_FLOOR / median, gain * 2 ** AUTO_LIFT)
                step = float(np.log2(gain))
            ev = float(np.clip(ev + step, -60.0, 60.0))
            if abs(step) < 0.05:
                break
        return ev

    def draw(self, size, world_from_camera, yfov, znear, zfar, mode="lit", exposure=0.0, tone="clamp",
             target=None):
        """Render into `target` (a framebuffer, e.g. a window's), or offscreen when None.
        exposure: stops (EV), or 'auto' (auto_exposure)."""
        if mode not in MODES:
            raise ViewerError(f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        if tone not in TONES:
            raise ViewerError(f"unknown tone curve {tone!r}; one of {', '.join(TONES)}")
        if exposure == "auto":
            exposure = self.auto_exposure(size, world_from_camera, yfov, znear, zfar, mode)
        ctx = self.ctx
        w, h = size
        self._scene(size, world_from_camera, yfov, znear, zfar, mode, exposure)
        out = target or self.ldr
        out.use()
        self.hdr_tex.use(0)
        self.resolve_prog["hdr"].value = 0
        self.resolve_prog["tone"].value = TONES.index(tone)
        self.quad.render(mode=ctx.TRIANGLE_STRIP)
        if target is None:
            data = self.ldr.read(components=3)
            return np.frombuffer(data, np.uint8).reshape(h, w, 3)[::-1].copy()
        return None


def camera_for(view: View, name: str | None, aspect: float, look_from=None, look_at=None):
    """(world_from_camera, yfov, znear, zfar) for a camera name, 'auto', or None (the file's first
    camera, else auto); or, given look_from (a point), a camera there looking at look_at (default:
    the scene's centre), for interiors, which a framing camera sees only from outside. look_at
    alone turns the framing camera towards that point."""
    if look_from is not None or look_at is not None:
        if name not in (None, "auto"):
            raise ViewerError("--camera NAME and --look-from/--look-at are two ways to place the camera: give one")
        yfov = np.radians(45)
        diag = float(np.linalg.norm(view.bounds[1] - view.bounds[0])) or 1.0
        target = np.asarray(look_at if look_at is not None else view.bounds.mean(0), float)
        if look_from is None:
            eye = auto_camera(view.bounds, aspect=aspect)[0][:3, 3]
        else:
            eye = np.asarray(look_from, float)
        if np.linalg.norm(eye - target) <= 1e-9 * diag:
            raise ViewerError(f"--look-from and --look-at are the same point {tuple(eye)}")
        # Inside a scene the nearest wall may be close: a near plane a 10,000th of the scene's size
        # and none far (an infinite projection) keep every surface in view.
        return look_at_matrix(eye, target), yfov, diag * 1e-4, None
    if name not in (None, "auto"):
        for c in view.cameras:
            if c.name == name:
                return c.world_from_camera, c.yfov, c.znear, c.zfar
        names = ", ".join(c.name for c in view.cameras) or "none"
        raise ViewerError(f"no camera named {name!r} in the file (cameras: {names}; or 'auto')")
    if name is None and view.cameras:
        c = view.cameras[0]
        return c.world_from_camera, c.yfov, c.znear, c.zfar
    return auto_camera(view.bounds, aspect=aspect)


def headless_context():
    import moderngl
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:
        raise ViewerError(f"cannot create a headless OpenGL context through EGL ({e}); install Mesa's EGL "
                          "(Debian: libegl1 libegl-mesa0 libgl1-mesa-dri)") from None


def screenshot(path_in, path_out, size=(1280, 720), camera=None, exposure=0.0, mode="lit", tone="clamp",
               look_from=None, look_at=None, probe_sphere=None, directional=True, lightmap_filter="bicubic", layers=None):
    """Render a file headless and write a PNG; returns the (H, W, 3) uint8 image. exposure: EV,
    or 'auto' (the command line's default); probe_sphere, directional, lightmap_filter, layers: see Renderer."""
    from PIL import Image

    from . import scene as scene_mod
    view = scene_mod.read(path_in)
    ctx = headless_context()
    try:
        r = Renderer(ctx, view, probe_sphere=probe_sphere, directional=directional, lightmap_filter=lightmap_filter, layers=layers)
        cam = camera_for(view, camera, size[0] / size[1], look_from, look_at)
        img = r.draw(size, *cam, mode=mode, exposure=exposure, tone=tone)
    finally:
        ctx.release()
    if path_out is not None:
        import os
        tmp = f"{path_out}.tmp{os.getpid()}.png"
        Image.fromarray(img).save(tmp)
        os.replace(tmp, path_out)
    return img


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The median of values weighted by weights, each weight centred on its value, interpolated
    (as stages.texels.weighted_quantiles; the viewer reads files, not lightbake's modules)."""
    order = np.argsort(values, kind="stable")
    v, w = np.asarray(values, np.float64)[order], np.asarray(weights, np.float64)[order]
    return float(np.interp(0.5 * w.sum(), np.cumsum(w) - 0.5 * w, v))

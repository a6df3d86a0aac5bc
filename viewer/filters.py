"""The viewer's lightmap filters (render.py): the lightmap (PNG, RGBM or EXR) and the directional
maps, on TEXCOORD_1, are read by one bilinear tap ('bilinear') or by a uniform cubic B-spline over
the 4 x 4 texels about the point ('bicubic', the default), as four bilinear taps placed to fold
its weights in (Sigg and Hadwiger, GPU Gems 2 ch. 20; as Godot 4.3 samples lightmaps). The
B-spline is smooth (C2) where bilinear shows diamond-shaped steps, but it approximates: it blurs,
and reads one texel further beyond a chart (docs/design.md).
"""

LIGHTMAP_FILTERS = ("bicubic", "bilinear")

BSPLINE_GLSL = """
// Cubic B-spline over 4x4 texels as 4 bilinear taps: per axis, the weights (w0, w1), (w2, w3) of
// two texel pairs become one tap each, at w1 / (w0 + w1) (w3 / (w2 + w3)) past the pair's first.
vec4 bspline_tap(sampler2D tex, vec2 uv) {
    vec2 size = vec2(textureSize(tex, 0));
    vec2 st = uv * size - 0.5;
    vec2 i = floor(st), f = st - i, f2 = f * f, f3 = f2 * f;
    vec2 w0 = (1.0 - 3.0 * f + 3.0 * f2 - f3) / 6.0;
    vec2 w1 = (4.0 - 6.0 * f2 + 3.0 * f3) / 6.0;
    vec2 w2 = (1.0 + 3.0 * f + 3.0 * f2 - 3.0 * f3) / 6.0;
    vec2 w3 = f3 / 6.0;
    vec2 g0 = w0 + w1, g1 = w2 + w3;
    vec2 p0 = (i - 0.5 + w1 / g0) / size, p1 = (i + 1.5 + w3 / g1) / size;  // texel k's centre: (k + 0.5) / size
    return g0.y * (g0.x * texture(tex, vec2(p0.x, p0.y)) + g1.x * texture(tex, vec2(p1.x, p0.y)))
         + g1.y * (g0.x * texture(tex, vec2(p0.x, p1.y)) + g1.x * texture(tex, vec2(p1.x, p1.y)));
}
"""

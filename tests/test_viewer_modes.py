"""The viewer's drawing of light modes (issue 29; viewer/render.py's DIRECT_GLSL): real headless
renders (EGL) of a baked Cornell box into which a point light is written with
extras.lightbake.mode and shadowmask_channel, against the light's closed-form direct term."""

import io
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from PIL import Image

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import gltfdoc
from lightbake.run.bake import bake
from lightbake.viewer import scene as vscene
from lightbake.viewer.render import Renderer, camera_for, headless_context, perspective

SIZE = (640, 360)
LAMP = np.array([-0.1, 0.3, 0.15])  # metres, inside the box, above the free floor in front of the tall block
INTENSITY = 0.05  # candela: the lamp's direct light on the floor below is about the lightmap's own
FLOOR_POINT = np.array([-0.15, 0.0, 0.2])  # on the floor, seen by the file's camera, lit by the lamp
FLOOR_ALBEDO = 0.73  # the Cornell box's white (fixtures/make_cornell.py), linear base colour


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    d = tmp_path_factory.mktemp("modes")
    bake(fixtures.CORNELL_BOX, d / "cornell.glb", Settings(quality="draft", resolution=64))
    return d / "cornell.glb"


def _with_light(src: Path, out: Path, mode: str | None, channel: int | None = None, light_range: float | None = None,
                mask_rgba=None) -> Path:
    """The baked file with the lamp added (KHR_lights_punctual, extras.lightbake.mode/_channel as
    given) and, with mask_rgba, a 4 x 4 shadowmask texture of that constant RGBA on every
    lightmapped material's extras.lightbake.shadowmask."""
    doc = gl.GLTF2.load(str(src))
    light = {"type": "point", "intensity": INTENSITY, "color": [1.0, 1.0, 1.0], "name": "lamp"}
    if light_range is not None:
        light["range"] = light_range
    keys = {k: v for k, v in (("mode", mode), ("shadowmask_channel", channel)) if v is not None}
    if keys:
        light["extras"] = {"lightbake": keys}
    doc.extensions = {**(doc.extensions or {}), "KHR_lights_punctual": {"lights": [light]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    doc.nodes.append(gl.Node(name="lamp", translation=[float(v) for v in LAMP],
                             extensions={"KHR_lights_punctual": {"light": 0}}))
    doc.scenes[doc.scene or 0].nodes.append(len(doc.nodes) - 1)
    if mask_rgba is not None:
        blob = gltfdoc.Blob(doc)
        buf = io.BytesIO()
        Image.fromarray(np.full((4, 4, 4), mask_rgba, np.uint8), "RGBA").save(buf, format="PNG")
        tex = gltfdoc.add_png_image(blob, buf.getvalue(), "shadowmask0")
        doc = blob.finish()
        for m in doc.materials:
            if m.extensions and "MOZ_lightmap" in m.extensions:
                m.extras = {**(m.extras or {}), "lightbake": {**(m.extras or {}).get("lightbake", {}),
                                                              "shadowmask": {"index": tex, "texCoord": 1}}}
    doc.save_binary(str(out))
    return out


@pytest.fixture(scope="module")
def ctx():
    c = headless_context()
    yield c
    c.release()


def _render(ctx, path: Path) -> np.ndarray:
    """The linear image (H, W, 3) float32 before the tone curve, exposure 0, the file's camera."""
    view = vscene.read(path)
    r = Renderer(ctx, view)
    return r.hdr_pixels(SIZE, *camera_for(view, None, SIZE[0] / SIZE[1]), mode="lit", exposure=0.0)[..., :3]


def _floor_pixel(path: Path):
    """The pixel (x, y from the top) showing FLOOR_POINT through the file's camera, and the floor
    point its centre shows (the camera ray through it meeting y = 0)."""
    view = vscene.read(path)
    m, yfov, zn, zf = camera_for(view, None, SIZE[0] / SIZE[1])
    clip = perspective(yfov, SIZE[0] / SIZE[1], zn, zf) @ np.linalg.inv(m)
    p = clip @ np.r_[FLOOR_POINT, 1.0]
    ndc = p[:2] / p[3]
    x, y = int((ndc[0] + 1) / 2 * SIZE[0]), int((1 - ndc[1]) / 2 * SIZE[1])
    centre = np.array([(x + 0.5) / SIZE[0] * 2 - 1, 1 - (y + 0.5) / SIZE[1] * 2])
    inv = np.linalg.inv(clip)
    a, b = (inv @ np.r_[centre, z, 1.0] for z in (-1.0, 1.0))
    a, b = a[:3] / a[3], b[:3] / b[3]
    t = a[1] / (a[1] - b[1])
    return (x, y), a + t * (b - a)


def _direct(point: np.ndarray, light_range: float | None = None) -> float:
    """The lamp's E / pi on the floor (normal +y) at point: I cos / (pi d^2), times the range
    window (clamp(1 - (d / range)^4, 0, 1))^2 where it has a range."""
    w = LAMP - point
    d = float(np.linalg.norm(w))
    e = INTENSITY * (w[1] / d) / (np.pi * d * d)
    if light_range is not None:
        e *= np.clip(1 - (d / light_range) ** 4, 0, 1) ** 2
    return e


def _tolerance(without: float, delta: float) -> float:
    """What a rendered difference may be off its closed form: 1% of it for the multisampled pixel
    (its 4 samples spread over about 0.005 m x 0.017 m of floor at 640 x 360, seen at about 17
    degrees; cos / d^2 varies there by |grad| / f ~ 3 / d ~ 10 per metre: a symmetric spread
    cancels to first order, leaving under (10 x 0.017)^2 / 8 ~ 0.4%), plus half-float rounding of
    both pixels (2^-11 of each) and the 8-bit lightmap's texel read, which is the same in both
    renders and cancels."""
    return 0.01 * delta + 2.0 ** -11 * (2 * without + delta) + 1e-6


def test_an_indirect_light_adds_its_closed_form_direct_term(baked, ctx, tmp_path):
    """An `indirect` lamp (unshadowed) on the floor: the pixel minus the same pixel with no lamp
    is the floor's albedo x the lamp's closed-form E / pi, in every channel (a white lamp); with a
    range, times the range window squared as stages.direct bakes it (the unsquared window of
    KHR_lights_punctual's text would be 6% more here: the test tells them apart)."""
    (x, y), point = _floor_pixel(baked)
    without = _render(ctx, baked)[y, x]
    for light_range in (None, 2.0 * float(np.linalg.norm(LAMP - point))):
        lit = _render(ctx, _with_light(baked, tmp_path / "indirect.glb", "indirect", light_range=light_range))[y, x]
        want = FLOOR_ALBEDO * _direct(point, light_range)
        assert want > 0.5 * without.mean()  # the lamp's term is of the lightmap's order: a real test
        got = lit - without
        assert np.all(np.abs(got - want) <= _tolerance(float(without.max()), want)), (got, want, light_range)


def test_a_shadowmask_light_is_times_its_channel(baked, ctx, tmp_path):
    """A `shadowmask` lamp on channel 1 of a constant mask (255, 128, 0, 255): the closed form
    times 128/255; on channel 2 (byte 0) nothing; a `realtime` lamp ignores the mask (drawn
    unshadowed, its channel unused); without its channel it is taken as baked, not drawn."""
    (x, y), point = _floor_pixel(baked)
    without = _render(ctx, baked)[y, x]
    full = FLOOR_ALBEDO * _direct(point)
    cases = (("shadowmask", 1, 128 / 255), ("shadowmask", 2, 0.0), ("realtime", 2, 1.0), ("shadowmask", None, 0.0))
    for mode, channel, share in cases:
        f = _with_light(baked, tmp_path / "mask.glb", mode, channel, mask_rgba=(255, 128, 0, 255))
        got = _render(ctx, f)[y, x] - without
        assert np.all(np.abs(got - share * full) <= _tolerance(float(without.max()), share * full)), (mode, channel, got)


def test_a_baked_light_is_not_drawn(baked, ctx, tmp_path):
    """A lamp marked `baked`, or with no mode (every bake before the modes), leaves every pixel as
    it was: its light is in the lightmap."""
    without = _render(ctx, baked)
    for mode in ("baked", None):
        assert np.array_equal(_render(ctx, _with_light(baked, tmp_path / "baked.glb", mode)), without)
    view = vscene.read(_with_light(baked, tmp_path / "read.glb", "shadowmask", 3))
    assert [(li.name, li.mode, li.channel) for li in view.lights] == [("lamp", "shadowmask", 3)]


@pytest.fixture(scope="module")
def layered(tmp_path_factory):
    """The Cornell box baked, then exported again with two light layers splitting its lightmap
    (day 0.3 of it, night 0.7: a linear split whose sum is the bake) by io.export."""
    from lightbake.io.export import export
    d = tmp_path_factory.mktemp("layers")
    res = bake(fixtures.CORNELL_BOX, d / "cornell.glb", Settings(quality="draft", resolution=64))
    out = d / "layered" / "cornell.glb"
    out.parent.mkdir()
    layers = {"names": ["day", "night"], "images": [[0.3 * img for img in res.lightmaps.images],
                                                     [0.7 * img for img in res.lightmaps.images]]}
    export(res.scene, res.atlas, res.lightmaps, out, layers=layers)
    return out


def _render_layers(ctx, path: Path, layers) -> np.ndarray:
    view = vscene.read(path)
    r = Renderer(ctx, view, layers=layers)
    return r.hdr_pixels(SIZE, *camera_for(view, None, SIZE[0] / SIZE[1]), mode="lit", exposure=0.0)[..., :3]


def test_layers_are_drawn_weighted(layered, ctx):
    """--layer weights: the image is linear in them (day + night = both at 1, day x 2 = twice
    day, within half-float rounding: each image's samples and its resolved copy are rounded to
    half floats, 2^-11 each, so the three terms' errors add to at most 2^-9 of the larger side),
    night / day is 0.7 / 0.3 and both at 1 is the plain lightmap, within the same half-float
    bound on the sums over the lit pixels: the layers are 0.3 and 0.7 of the lightmap and each
    8-bit texture is its layer over its own peak, so all three PNGs hold the same bytes and the
    8-bit rounding cancels (measured: the ratio off by 1.2e-7, the means equal); a weight for a
    layer the file lacks is refused."""
    plain = _render_layers(ctx, layered, None)
    day, night = _render_layers(ctx, layered, {"night": 0.0}), _render_layers(ctx, layered, {"day": 0.0})
    both = _render_layers(ctx, layered, {"day": 1.0, "night": 1.0})
    twice = _render_layers(ctx, layered, {"day": 2.0, "night": 0.0})
    lit = (plain.max(2) > 0.02) & (plain.max(2) < 0.9)  # the walls, off the lamp (emission is not weighted)
    assert lit.sum() > 5000
    assert np.all(np.abs(day[lit] + night[lit] - both[lit]) <= 2.0 ** -9 * both[lit] + 1e-6)
    assert np.all(np.abs(twice[lit] - 2 * day[lit]) <= 2.0 ** -9 * twice[lit] + 1e-6)
    ratio = night[lit].sum() / day[lit].sum()
    assert abs(ratio - 0.7 / 0.3) <= 2.0 ** -9 * 0.7 / 0.3, ratio
    assert abs(both[lit].mean() / plain[lit].mean() - 1) <= 2.0 ** -9
    with pytest.raises(vscene.ViewerError, match="no such light layer"):
        Renderer(ctx, vscene.read(layered), layers={"dusk": 1.0})


def test_the_cli_reads_layer_weights():
    """--layer NAME=WEIGHT, repeatable; a malformed one is refused with its text."""
    from lightbake.viewer.cli import layer_weights
    assert layer_weights(["night=0.5", "day=2"]) == {"night": 0.5, "day": 2.0} and layer_weights([]) is None
    for bad in ("night", "=1", "night=x", "night=nan"):
        with pytest.raises(ValueError, match="NAME=WEIGHT"):
            layer_weights([bad])

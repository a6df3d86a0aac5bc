"""The engine plugins in integrations/ (three.js, Babylon.js) draw lightbake's outputs, as shipped,
in headless Chromium (SwiftShader), and show what lightbake's viewer shows.

One module fixture per engine bakes the small scenes (Cornell box at 64 texels, medium; the
normal-mapped Blender scene, draft) and renders every picture in one browser process (the machine
is slow: one Chromium start per engine). Metric: tests/viewer_refs.py's block RMSE in 8-bit levels.
Threshold 1.5 levels: the same two GPUs' rasterisers differ by MSAA edge coverage and by the
8-bit sRGB texture path (three.js's own test page reaches 0.4 to 1.0 on these scenes); a wrong
intensity (pi or not), a wrong colour space, RGBM left encoded, the lightmap on the wrong UV or
the AO applied twice each move the picture by 10 levels or more.

The lighting-modes, shadowmask and layer part (issue 29) is tested twice: on a glTF this file
builds (a quad with a real lightbake lightmap and synthetic shadowmask and layer textures),
against an expectation computed here from the textures' own texels, which isolates each piece;
and on real bakes of Blender's modes room (fixtures/blender/modes.glb, --layers) against the
viewer's picture, lights drawn as the output says (mode, shadowmask channel, intensity_scale,
spot_model).
"""

from __future__ import annotations

import inspect
import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import viewer_refs
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "integrations" / "three"
BABYLON = ROOT / "integrations" / "babylon"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
SIZE = viewer_refs.SIZE
LEVELS = 1.5
LAMP_VIEW = dict(look_from=(0.0, 2.5, 3.5), look_at=(0.0, 0.0, 0.0))
LAMP_QUERY = "look=0,2.5,3.5,0,0,0&near=0.01"


def _need(folder: Path, package: str) -> None:
    if not (folder / "node_modules" / package).is_dir() or not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail(f"{package} or chromium missing (npm ci --prefix {folder.relative_to(ROOT)}; Debian: chromium)")
        pytest.skip(f"{package} or chromium not installed")


def _render(folder: Path, root: Path, jobs: list) -> None:
    spec = root / "jobs.json"
    spec.write_text(json.dumps({"root": str(root), "jobs": jobs}))
    r = subprocess.run(["node", str(folder / "test" / "render.mjs"), str(spec), CHROMIUM],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]


def _picture(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def _viewer_filter() -> dict:
    """The viewer's lightmap filter argument, where it has one (issue 28 part 3 adds it), so both
    sides sample the lightmap the same way; without it the viewer samples bilinearly."""
    from lightbake.viewer.render import screenshot
    return {"lightmap_filter": "bilinear"} if "lightmap_filter" in inspect.signature(screenshot).parameters else {}


def _bake(src, out: Path, **settings):
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    return bake(src, out, Settings(**settings), out.with_suffix(".report.json"))


def _cornell_bakes(root: Path) -> dict:
    """{name: glb} for the Cornell box (64 texels, medium) as png with --ao and --probes, rgbm, exr;
    Blender's point-lamp scene (draft, 64); and the normal-mapped Blender scene with --directional
    (draft)."""
    from lightbake import fixtures
    out = {}
    for name, extra in (("png", dict(ao=0.5, probes="auto")), ("rgbm", {}), ("exr", {})):
        (root / name).mkdir()
        glb = root / name / "c.glb"
        _bake(fixtures.CORNELL_BOX, glb, quality="medium", resolution=64, seed=0, lightmap_format=name, **extra)
        out[name] = glb
    # a real output with a punctual light (Blender's point lamp over a floor): baked, so not drawn
    (root / "lamp").mkdir()
    out["lamp"] = root / "lamp" / "lamp.glb"
    _bake(ROOT / "fixtures" / "blender" / "lights" / "point_spec.glb", out["lamp"], quality="draft", resolution=64)
    (root / "dir").mkdir()
    out["dir"] = root / "dir" / "nm.glb"
    _bake(ROOT / "fixtures" / "blender" / "normalmap.glb", out["dir"], quality="draft", texel_size=0.05, directional=True)
    return out


# The synthetic lighting-modes scene: a unit quad in z = 0 facing +z, seen by an orthographic
# camera that it fills exactly, so pixel (x, y)'s centre is uv ((x + 0.5) / W, (y + 0.5) / H).
MODES_SIZE = (192, 192)
ALBEDO = 0.8
# (name, mode, channel, intensity, direction the light shines along): directional lights.
MODE_LIGHTS = (("sun_masked", "shadowmask", 1, 0.8, (0.0, 0.0, -1.0)),
               ("lamp_baked", "baked", None, 50.0, (0.0, 0.0, -1.0)),
               ("fill_indirect", "indirect", None, 0.3, (0.0, -0.6, -0.8)),
               ("torch_realtime", "realtime", None, 0.4, (0.8660254, 0.0, -0.5)))


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, "PNG")
    return buf.getvalue()


def _srgb_to_linear(c):
    c = np.asarray(c, float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _quaternion_to(direction) -> list:
    """The rotation taking -z (a glTF light's direction) to `direction`, as [x, y, z, w]."""
    a, b = np.array([0.0, 0.0, -1.0]), np.asarray(direction, float) / np.linalg.norm(direction)
    axis, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(axis) < 1e-9:
        return [0.0, 0.0, 0.0, 1.0]
    q = np.append(axis, 1.0 + c)
    return list(q / np.linalg.norm(q))


def build_modes_scene(real_glb: Path, out: Path) -> dict:
    """A glTF with issue 29's extras on a quad: MOZ_lightmap the real bake's lightmap image (a real
    lightbake output), layers "day" (that image) and "night" (a synthetic gradient), a synthetic
    RGBA shadowmask (channel 1 a checker, the others a pattern no light reads), and the lights of
    MODE_LIGHTS. Returns the decoded textures the expectation is computed from."""
    import pygltflib
    real = pygltflib.GLTF2().load(str(real_glb))
    moz = real.materials[0].extensions["MOZ_lightmap"]
    view = real.bufferViews[real.images[real.textures[moz["index"]].source].bufferView]
    start = view.byteOffset or 0
    day_png = real.binary_blob()[start:start + view.byteLength]
    day = np.asarray(Image.open(io.BytesIO(day_png)).convert("RGB"))
    y, x = np.mgrid[0:32, 0:32]
    night = np.stack([40 + 6 * x, 60 + 4 * y, 200 - 3 * x], -1).astype(np.uint8)
    sy, sx = np.mgrid[0:16, 0:16]
    mask = np.zeros((16, 16, 4), np.uint8)
    mask[..., 0] = 255 - 15 * sx  # channel 0: no light of this file reads it
    mask[..., 1] = np.where(((sx // 4) + (sy // 4)) % 2 == 0, 255, 40)
    mask[..., 2] = 0
    mask[..., 3] = 255
    images = [_png(day), _png(night), _png(mask)]
    intensities = {"day": float(moz["intensity"]), "night": 0.45}
    blob = bytearray()
    views = []

    def add(data: bytes, target=None):
        while len(blob) % 4:
            blob.append(0)
        views.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(views) - 1

    pos = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float32)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    acc = []
    for arr, kind, ctype, target in ((pos, "VEC3", 5126, 34962), (nrm, "VEC3", 5126, 34962), (uv, "VEC2", 5126, 34962),
                                     (idx, "SCALAR", 5123, 34963)):
        v = add(arr.tobytes(), target)
        a = pygltflib.Accessor(bufferView=v, componentType=ctype, count=len(arr), type=kind)
        if arr is pos:
            a.min, a.max = pos.min(0).tolist(), pos.max(0).tolist()
        acc.append(a)
    image_views = [add(b) for b in images]
    lights = [{"type": "directional", "name": n, "intensity": i, "color": [1, 1, 1],
               "extras": {"lightbake": {"mode": m, **({"shadowmask_channel": c} if c is not None else {})}}}
              for n, m, c, i, _ in MODE_LIGHTS]
    nodes = [pygltflib.Node(mesh=0, name="quad"),
             pygltflib.Node(camera=0, translation=[0, 0, 1], name="camera")]
    nodes += [pygltflib.Node(name=n, rotation=_quaternion_to(d), extensions={"KHR_lights_punctual": {"light": k}})
              for k, (n, _, _, _, d) in enumerate(MODE_LIGHTS)]
    material = pygltflib.Material(
        name="lit", alphaCutoff=None,
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(baseColorFactor=[ALBEDO, ALBEDO, ALBEDO, 1], metallicFactor=0,
                                                            roughnessFactor=1),
        # specularFactor 0: no specular lobe, so a light shows albedo x E / pi exactly
        extensions={"MOZ_lightmap": {"index": 0, "texCoord": 1, "intensity": intensities["day"]},
                    "KHR_materials_specular": {"specularFactor": 0.0}},
        extras={"lightbake": {"shadowmask": {"index": 2, "texCoord": 1},
                              "layers": [{"name": "day", "index": 0, "intensity": intensities["day"], "exr": "none.exr"},
                                         {"name": "night", "index": 1, "intensity": intensities["night"],
                                          "exr": "none.exr"}]}})
    gltf = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="tests/test_integrations.py"),
        extensionsUsed=["MOZ_lightmap", "KHR_lights_punctual", "KHR_materials_specular"],
        extensions={"KHR_lights_punctual": {"lights": lights}},
        scene=0, scenes=[pygltflib.Scene(nodes=list(range(len(nodes))))], nodes=nodes,
        meshes=[pygltflib.Mesh(primitives=[pygltflib.Primitive(
            attributes=pygltflib.Attributes(POSITION=0, NORMAL=1, TEXCOORD_0=2, TEXCOORD_1=2), indices=3, material=0)])],
        materials=[material], accessors=acc, bufferViews=views, buffers=[pygltflib.Buffer(byteLength=0)],
        images=[pygltflib.Image(bufferView=v, mimeType="image/png") for v in image_views],
        samplers=[pygltflib.Sampler(magFilter=9729, minFilter=9729, wrapS=33071, wrapT=33071)],
        textures=[pygltflib.Texture(source=k, sampler=0) for k in range(3)],
        cameras=[pygltflib.Camera(type="orthographic", orthographic=pygltflib.Orthographic(xmag=0.5, ymag=0.5, znear=0.1,
                                                                                          zfar=10))])
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    gltf.save_binary(str(out))
    return {"day": _srgb_to_linear(day), "night": _srgb_to_linear(night), "mask": mask / 255.0,
            "intensity": intensities}


def _sample(tex: np.ndarray, size, cubic: bool) -> np.ndarray:
    """The texture sampled at the pixel centres of an image of `size` (w, h) whose uv spans [0, 1],
    clamped to edge: bilinear, or the cubic B-spline (weights (1-t)^3/6, (3t^3-6t^2+4)/6, ...) the
    plugins' 4-tap fetch computes."""
    w, h = size
    th, tw = tex.shape[:2]
    u = (np.arange(w) + 0.5) / w * tw - 0.5
    v = (np.arange(h) + 0.5) / h * th - 0.5
    out = np.zeros((h, w, tex.shape[2]))

    def weights(t):
        if not cubic:
            return [(0, 1 - t), (1, t)]
        return [(-1, (1 - t) ** 3 / 6), (0, (3 * t ** 3 - 6 * t ** 2 + 4) / 6), (1, (-3 * t ** 3 + 3 * t ** 2 + 3 * t + 1) / 6),
                (2, t ** 3 / 6)]
    x0, y0 = np.floor(u).astype(int), np.floor(v).astype(int)
    for dy, wy in weights(v - y0):
        for dx, wx in weights(u - x0):
            yy, xx = np.clip(y0 + dy, 0, th - 1), np.clip(x0 + dx, 0, tw - 1)
            out += (wy[:, None] * wx[None, :])[..., None] * tex[yy][:, xx]
    return out


def modes_expectation(textures: dict, weights: dict | None, cubic: bool) -> np.ndarray:
    """The quad's sRGB picture: albedo x (lightmap + sum over drawn lights of mask x E / pi), with
    E = intensity x cos(angle to the normal +z) for a directional light; `baked` lights are not
    drawn, the shadowmask light is multiplied by its channel, the others are plain."""
    if weights is None:
        light = _sample(textures["day"], MODES_SIZE, cubic) * textures["intensity"]["day"]
    else:
        light = sum(weights.get(k, 0.0) * _sample(textures[k], MODES_SIZE, cubic) * textures["intensity"][k]
                    for k in ("day", "night"))
    mask = _sample(textures["mask"], MODES_SIZE, False)  # the shadowmask is read bilinearly
    for _, mode, channel, intensity, direction in MODE_LIGHTS:
        if mode == "baked":
            continue
        cos = max(0.0, -float(np.asarray(direction) @ [0, 0, 1]) / float(np.linalg.norm(direction)))
        term = intensity * cos / np.pi
        light = light + (mask[..., channel:channel + 1] * term if mode == "shadowmask" else term)
    return _linear_to_srgb(ALBEDO * light)


def build_ktx2_copy(glb: Path, out: Path) -> None:
    """The bake `glb` with its lightmap also as KTX2 (UASTC LDR, Zstandard, sRGB transfer, mipmaps;
    made by ktx2-encoder through integrations/three/test/ktx2.mjs), under KHR_texture_basisu with
    the PNG kept as the fallback `source` (issue 28 part 4's layout; lightbake does not write it yet)."""
    import pygltflib
    g = pygltflib.GLTF2().load(str(glb))
    moz = g.materials[0].extensions["MOZ_lightmap"]
    texture = g.textures[moz["index"]]
    view = g.bufferViews[g.images[texture.source].bufferView]
    start = view.byteOffset or 0
    blob = bytearray(g.binary_blob())
    image = Image.open(io.BytesIO(bytes(blob[start:start + view.byteLength]))).convert("RGBA")
    raw = out.with_suffix(".rgba")
    raw.write_bytes(np.asarray(image).tobytes())
    r = subprocess.run(["node", str(THREE / "test" / "ktx2.mjs"), str(raw), str(image.width), str(image.height),
                        str(out.with_suffix(".ktx2")), "srgb"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    data = out.with_suffix(".ktx2").read_bytes()
    while len(blob) % 4:
        blob.append(0)
    g.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data)))
    blob.extend(data)
    g.images.append(pygltflib.Image(bufferView=len(g.bufferViews) - 1, mimeType="image/ktx2"))
    texture.extensions = {"KHR_texture_basisu": {"source": len(g.images) - 1}}
    g.extensionsUsed = [*g.extensionsUsed, "KHR_texture_basisu"]
    g.buffers[0].byteLength = len(blob)
    g.set_binary_blob(bytes(blob))
    g.save_binary(str(out))


def _probe_point(doc: dict) -> tuple:
    """A point in the probe grid (off its centre lines), a test sphere's radius there, and a page
    query that looks at it from half a metre outside the grid (45 degrees, as the viewer)."""
    lo = np.array(doc["origin"])
    hi = lo + doc["spacing"] * (np.array(doc["dims"]) - 1)
    at = (lo + hi) / 2 + [0.05, 0.0, 0.05]
    radius = 0.35 * doc["spacing"]
    eye = np.array([0.0, at[1], hi[2] + 0.5])
    query = f"look={','.join(map(str, [*eye, *at]))}&near=0.001&probe={','.join(map(str, at))}&radius={radius}"
    return at, radius, eye, query


PROBE_SIZE = (480, 360)


def _probe_viewer(glb, doc, f) -> dict:
    at, _, eye, _ = _probe_point(doc)
    kw = dict(exposure=0.0, look_from=tuple(eye), look_at=tuple(at), **f)
    return {"probe": screenshot_(glb, PROBE_SIZE, probe_sphere=tuple(at), **kw), "probe_bare": screenshot_(glb, PROBE_SIZE, **kw)}


def screenshot_(glb, size, **kw):
    from lightbake.viewer.render import screenshot
    return screenshot(glb, None, size, **kw)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    if not any((f / "node_modules").is_dir() for f in (THREE, BABYLON)) or not Path(CHROMIUM).exists():
        _need(THREE, "three")
    root = tmp_path_factory.mktemp("bakes")
    glbs = _cornell_bakes(root)
    modes = build_modes_scene(glbs["png"], root / "modes.glb")
    return dict(root=root, glbs=glbs, modes=modes)


@pytest.fixture(scope="module")
def three_pictures(bakes):
    _need(THREE, "three")
    from lightbake.viewer.render import screenshot
    root, glbs, modes = bakes["root"], bakes["glbs"], bakes["modes"]
    doc = json.loads((root / "png" / "c_probes.json").read_text())
    at, _, _, probe_query = _probe_point(doc)
    build_ktx2_copy(glbs["png"], root / "png" / "ktx2.glb")
    w, h = SIZE
    rel = lambda p: str(Path(p).relative_to(root))  # noqa: E731
    jobs = {
        "png": dict(file=rel(glbs["png"]), query="filter=bilinear"),
        "png_bicubic": dict(file=rel(glbs["png"]), query=""),
        "ktx2": dict(file="png/ktx2.glb", query="filter=bilinear&ktx2=1"),
        "ktx2_fallback": dict(file="png/ktx2.glb", query="filter=bilinear"),
        "rgbm": dict(file=rel(glbs["rgbm"]), query="filter=bilinear"),
        "exr": dict(file=rel(glbs["exr"]), query="filter=bilinear"),
        "lamp": dict(file=rel(glbs["lamp"]), query="filter=bilinear&" + LAMP_QUERY),
        "probe": dict(file=rel(glbs["png"]), query="filter=bilinear&" + probe_query, w=PROBE_SIZE[0], h=PROBE_SIZE[1]),
        "dir": dict(file=rel(glbs["dir"]), query="filter=bilinear&look=1.6,1.6,3.2,-0.3,0.6,-1.0&near=0.001", w=480, h=360),
        "modes": dict(file="modes.glb", query="filter=bilinear", w=MODES_SIZE[0], h=MODES_SIZE[1]),
        "modes_night": dict(file="modes.glb", query="filter=bilinear&layers=" + json.dumps({"night": 1, "day": 0}),
                            w=MODES_SIZE[0], h=MODES_SIZE[1]),
        "modes_mix": dict(file="modes.glb", query="layers=" + json.dumps({"night": 0.5, "day": 0.7}),
                          w=MODES_SIZE[0], h=MODES_SIZE[1]),
    }
    spec = [{"w": w, "h": h, **j, "out": str(root / f"three_{name}.png")} for name, j in jobs.items()]
    _render(THREE, root, spec)
    pictures = {}
    for name in jobs:
        pictures[name] = (_picture(root / f"three_{name}.png"), json.loads((root / f"three_{name}.png.json").read_text())["info"])
    f = _viewer_filter()
    viewer = {k: screenshot(glbs[k], None, SIZE, exposure=0.0, **f) for k in ("png", "rgbm", "exr")}
    viewer["lamp"] = screenshot(glbs["lamp"], None, SIZE, exposure=0.0, **LAMP_VIEW, **f)
    viewer.update(_probe_viewer(glbs["png"], doc, f))
    viewer["dir"] = screenshot(glbs["dir"], None, (480, 360), exposure=0.0, look_from=(1.6, 1.6, 3.2),
                               look_at=(-0.3, 0.6, -1.0), **f)
    viewer["dir_flat"] = screenshot(glbs["dir"], None, (480, 360), exposure=0.0, look_from=(1.6, 1.6, 3.2),
                                    look_at=(-0.3, 0.6, -1.0), directional=False, **f)
    return dict(root=root, pictures=pictures, viewer=viewer, modes=modes, glbs=glbs, engine="three.js")


def _compare(three_pictures, name: str, viewer_name: str | None = None, limit: float = LEVELS) -> float:
    ours = three_pictures["pictures"][name][0]
    ref = three_pictures["viewer"][viewer_name or name]
    d = viewer_refs.distance(ours, ref)
    print(f"{three_pictures['engine']} {name} against the viewer: block RMSE {d:.2f} levels")
    if d > limit:
        Image.fromarray(np.concatenate([ours, ref], 1)).save(three_pictures["root"] / f"{name}_engine_vs_viewer.png")
    assert d <= limit, f"{name}: block RMSE {d:.2f} levels; side by side in {three_pictures['root']}"
    assert ours.reshape(-1, 3).max(0).min() > 60  # not a blank canvas
    return d


@pytest.mark.slow
def test_three_srgb_lightmap_as_the_viewer(three_pictures):
    info = three_pictures["pictures"]["png"][1]
    assert all(m["lightMap"] and m["lightMapChannel"] == 1 for m in info["materials"])
    _compare(three_pictures, "png")


@pytest.mark.slow
def test_three_bicubic_is_close_to_bilinear_and_not_the_same(three_pictures):
    """Bicubic (the default) smooths the 64-texel lightmap: a picture within the threshold of the
    viewer's bilinear one at this magnification, but not identical to the plugin's bilinear one."""
    bicubic, bilinear = three_pictures["pictures"]["png_bicubic"][0], three_pictures["pictures"]["png"][0]
    assert np.abs(bicubic.astype(int) - bilinear).max() > 2
    _compare(three_pictures, "png_bicubic", "png", limit=3.0)


@pytest.mark.slow
def test_three_hides_the_baked_lights_of_a_real_output(three_pictures):
    """Blender's point lamp (5435 cd, 1 m over the floor) baked as lightbake bakes every light
    today: the plugin hides it (its light is in the lightmap), so the floor is the viewer's; drawn
    as well, it would white out the floor under it."""
    info = three_pictures["pictures"]["lamp"][1]
    assert [(m["mode"], m["visible"]) for m in info["lights"]] == [("baked", False)]
    _compare(three_pictures, "lamp")


@pytest.mark.slow
def test_three_ktx2_lightmap_as_the_viewer(three_pictures):
    """A KTX2 lightmap (KHR_texture_basisu, UASTC) is read through the loader's KTX2Loader (a
    compressed texture, not the PNG) and shows the viewer's picture of the PNG bake: UASTC LDR's
    error is about 1 level per texel at these values, under the threshold once block-averaged.
    Without a KTX2Loader the PNG fallback is drawn."""
    ktx2, fallback = three_pictures["pictures"]["ktx2"][1], three_pictures["pictures"]["ktx2_fallback"][1]
    assert {m["lightMapType"] for m in ktx2["materials"]} == {"CompressedTexture"}
    assert {m["lightMapType"] for m in fallback["materials"]} == {"Texture"}
    _compare(three_pictures, "ktx2", "png")
    _compare(three_pictures, "ktx2_fallback", "png")


@pytest.mark.slow
def test_three_rgbm_lightmap_as_the_viewer(three_pictures):
    _compare(three_pictures, "rgbm")


@pytest.mark.slow
def test_three_exr_lightmap_as_the_viewer(three_pictures):
    info = three_pictures["pictures"]["exr"][1]
    assert all(m["lightMap"] and m["lightMapType"] == "DataTexture" for m in info["materials"])
    _compare(three_pictures, "exr")


@pytest.mark.slow
def test_three_ao_is_the_aomap_and_leaves_the_lightmap_alone(three_pictures):
    """--ao: the occlusionTexture is three.js's aoMap on channel 1; it occludes the engine's own
    ambient light only (README), so the picture is still the viewer's (the png bake has --ao; an AO
    applied on top of the lightmap would darken every corner and contact shadow a second time)."""
    info = three_pictures["pictures"]["png"][1]
    lit = [m for m in info["materials"] if m["name"] != "Light"]
    assert lit and all(m["aoMap"] and m["aoMapChannel"] == 1 for m in lit)
    _compare(three_pictures, "png")


@pytest.mark.slow
def test_three_directional_lightmaps_as_the_viewer(three_pictures):
    d = _compare(three_pictures, "dir")
    flat = viewer_refs.distance(three_pictures["viewer"]["dir_flat"], three_pictures["viewer"]["dir"])
    assert flat > 4 * max(d, 1.0)  # the directional maps are really drawn


@pytest.mark.slow
def test_three_probes_light_a_sphere_as_the_viewers_probe_sphere(three_pictures):
    """probes.sample() at a point fills the LightProbe; the lightmapped walls ignore the probe, so
    the whole picture is the viewer's --probe-sphere one; the sample equals the README's
    trilinear interpolation (lightbake's viewer's probe_sh_at) divided by the bands' factors."""
    from lightbake.viewer.render import probe_sh_at
    _compare(three_pictures, "probe", limit=LEVELS)
    info = three_pictures["pictures"]["probe"][1]
    doc = json.loads((three_pictures["glbs"]["png"].parent / "c_probes.json").read_text())
    band = np.array([1, 2 / 3, 2 / 3, 2 / 3, 0.25, 0.25, 0.25, 0.25, 0.25])[:, None]
    ours = np.array(info["sh"])
    assert ours.shape == (9, 3)
    expect = probe_sh_at(doc, _probe_point(doc)[0]) / band
    np.testing.assert_allclose(ours, expect, rtol=1e-5, atol=1e-7)
    # the sphere alone, 2 pixels in from its outline, as tests/test_threejs.py checks it (3 levels:
    # the viewer shades the sphere per vertex, three.js per pixel)
    assert _sphere_rms(three_pictures, "probe") <= 3.0


def _sphere_rms(pictures, name) -> float:
    ours, ref = pictures["pictures"][name][0].astype(float), pictures["viewer"][name].astype(float)
    bare = pictures["viewer"][name + "_bare"].astype(float)
    ball = np.abs(ref - bare).sum(2) > 0
    inner = ball & np.roll(ball, 2, 0) & np.roll(ball, -2, 0) & np.roll(ball, 2, 1) & np.roll(ball, -2, 1)
    assert inner.sum() > 100
    rms = float(np.sqrt(((ours[inner] - ref[inner]) ** 2).mean()))
    print(f"{name}: the probe sphere's pixels within {rms:.2f} levels RMS of the viewer's ({int(inner.sum())} pixels)")
    return rms


def _modes_compare(three_pictures, name, weights, cubic):
    ours = three_pictures["pictures"][name][0]
    expect = modes_expectation(three_pictures["modes"], weights, cubic)
    d = viewer_refs.distance(ours, expect)
    print(f"{three_pictures['engine']} {name} against the Python expectation: block RMSE {d:.2f} levels")
    if d > LEVELS:
        Image.fromarray(np.concatenate([ours, expect.round().astype(np.uint8)], 1)).save(three_pictures["root"] / f"{name}_vs.png")
    assert d <= LEVELS, f"{name}: block RMSE {d:.2f} levels; side by side in {three_pictures['root']}"


@pytest.mark.slow
def test_three_light_modes_and_shadowmask(three_pictures):
    """Issue 29's modes on the synthetic quad: the `baked` light (50 lux, it would white out the
    picture) is hidden, the `indirect` and `realtime` lights are plain lights, the `shadowmask`
    light is multiplied by channel 1 of the material's shadowmask (a checker of 1 and 0.16)."""
    info = three_pictures["pictures"]["modes"][1]
    assert [(m["mode"], m["channel"], m["visible"]) for m in info["lights"]] == [
        (mode, channel, mode != "baked") for _, mode, channel, _, _ in MODE_LIGHTS]
    _modes_compare(three_pictures, "modes", None, cubic=False)
    # the checker shows: the shadowmask is read (a 0.8 lux light at 0.16 or 1 differs by ~40 levels)
    img = three_pictures["pictures"]["modes"][0].astype(float)
    assert abs(img[24, 24].mean() - img[24, 72].mean()) > 15


@pytest.mark.slow
def test_three_layer_weights(three_pictures):
    """setLayerWeights({night: 1, day: 0}) draws the night layer alone; {night: 0.5, day: 0.7}
    their weighted sum (here through the default bicubic fetch, against the exact B-spline)."""
    _modes_compare(three_pictures, "modes_night", {"night": 1.0, "day": 0.0}, cubic=False)
    _modes_compare(three_pictures, "modes_mix", {"night": 0.5, "day": 0.7}, cubic=True)


@pytest.fixture(scope="module")
def babylon_pictures(bakes):
    _need(BABYLON, "babylonjs")
    from lightbake.viewer.render import screenshot
    root, glbs = bakes["root"], bakes["glbs"]
    doc = json.loads((root / "png" / "c_probes.json").read_text())
    probe_query = _probe_point(doc)[3]
    rel = lambda p: str(Path(p).relative_to(root))  # noqa: E731
    jobs = {"png": dict(file=rel(glbs["png"]), query="filter=bilinear"),
            "png_bicubic": dict(file=rel(glbs["png"]), query=""),
            "rgbm": dict(file=rel(glbs["rgbm"]), query="filter=bilinear"),
            "exr": dict(file=rel(glbs["exr"]), query="filter=bilinear"),
            "lamp": dict(file=rel(glbs["lamp"]), query="filter=bilinear&" + LAMP_QUERY),
            "probe": dict(file=rel(glbs["png"]), query="filter=bilinear&" + probe_query, w=PROBE_SIZE[0], h=PROBE_SIZE[1]),
            "modes": dict(file="modes.glb", query="filter=bilinear", w=MODES_SIZE[0], h=MODES_SIZE[1]),
            "modes_night": dict(file="modes.glb", query="filter=bilinear&layers=" + json.dumps({"night": 1, "day": 0}),
                                w=MODES_SIZE[0], h=MODES_SIZE[1]),
            "modes_mix": dict(file="modes.glb", query="layers=" + json.dumps({"night": 0.5, "day": 0.7}),
                              w=MODES_SIZE[0], h=MODES_SIZE[1])}
    w, h = SIZE
    _render(BABYLON, root, [{"w": w, "h": h, **j, "out": str(root / f"babylon_{n}.png")} for n, j in jobs.items()])
    pictures = {n: (_picture(root / f"babylon_{n}.png"), json.loads((root / f"babylon_{n}.png.json").read_text())["info"])
                for n in jobs}
    f = _viewer_filter()
    viewer = {k: screenshot(glbs[k], None, SIZE, exposure=0.0, **f) for k in ("png", "rgbm", "exr")}
    viewer["lamp"] = screenshot(glbs["lamp"], None, SIZE, exposure=0.0, **LAMP_VIEW, **f)
    viewer.update(_probe_viewer(glbs["png"], doc, f))
    return dict(root=root, pictures=pictures, viewer=viewer, glbs=glbs, engine="Babylon.js", doc=doc, modes=bakes["modes"])


@pytest.mark.slow
def test_babylon_srgb_lightmap_as_the_viewer(babylon_pictures):
    info = babylon_pictures["pictures"]["png"][1]
    assert info["materials"] and all(m["lightmapUV"] == 1 and m["asShadowmap"] is False for m in info["materials"])
    _compare(babylon_pictures, "png")


@pytest.mark.slow
def test_babylon_bicubic_is_close_to_bilinear_and_not_the_same(babylon_pictures):
    bicubic, bilinear = babylon_pictures["pictures"]["png_bicubic"][0], babylon_pictures["pictures"]["png"][0]
    assert np.abs(bicubic.astype(int) - bilinear).max() > 2
    _compare(babylon_pictures, "png_bicubic", "png", limit=3.0)


@pytest.mark.slow
def test_babylon_rgbm_lightmap_as_the_viewer(babylon_pictures):
    _compare(babylon_pictures, "rgbm")


@pytest.mark.slow
def test_babylon_disables_the_baked_lights_of_a_real_output(babylon_pictures):
    info = babylon_pictures["pictures"]["lamp"][1]
    assert [(m["mode"], m["enabled"]) for m in info["lights"]] == [("baked", False)]
    _compare(babylon_pictures, "lamp")


@pytest.mark.slow
def test_babylon_exr_lightmap_as_the_viewer(babylon_pictures):
    """--lightmap-format exr (no MOZ_lightmap; extras.lightbake.lightmap names the EXR), through
    Babylon's EXR loader (its fflate served locally by the test page)."""
    assert babylon_pictures["pictures"]["exr"][1]["materials"]
    _compare(babylon_pictures, "exr")


@pytest.mark.slow
def test_babylon_ao_is_the_ambient_texture_and_leaves_the_lightmap_alone(babylon_pictures):
    """--ao: the occlusionTexture is the ambientTexture on UV2; it does not darken the lightmap
    (the png bake has --ao, and its picture is the viewer's)."""
    lit = [m for m in babylon_pictures["pictures"]["png"][1]["materials"] if m["name"] != "Light"]
    assert lit and all(m["ambientUV"] == 1 for m in lit)
    _compare(babylon_pictures, "png")


@pytest.mark.slow
def test_babylon_probes_light_a_sphere_as_the_viewers_probe_sphere(babylon_pictures):
    """probeHarmonics() at a point: the SH of the README (trilinear), x mirrored into
    Babylon's left-handed world and in Babylon's sign convention; a PBR sphere lit by it through a SphericalPolynomial shows the
    viewer's --probe-sphere (the sphere's pixels within 3 levels, as three.js's)."""
    from lightbake.viewer.render import probe_sh_at
    doc = babylon_pictures["doc"]
    # E/pi as the file has it (Babylon renders its SH as Lambertian radiance: no band factors); x
    # mirrored (x, xy, xz change sign) times Babylon's Condon-Shortley phase (-y, -x, -yz, -xz)
    sign = (np.array([1, 1, 1, -1, -1, 1, 1, -1, 1]) * np.array([1, -1, 1, -1, 1, -1, 1, -1, 1]))[:, None]
    expect = probe_sh_at(doc, _probe_point(doc)[0]) * sign
    np.testing.assert_allclose(np.array(babylon_pictures["pictures"]["probe"][1]["sh"]), expect, rtol=1e-5, atol=1e-7)
    assert _sphere_rms(babylon_pictures, "probe") <= 3.0
    _compare(babylon_pictures, "probe")


@pytest.mark.parametrize("folder, name, peer", [(THREE, "lightbake-three", "three"), (BABYLON, "lightbake-babylon", "babylonjs")])
def test_the_packages_pack_and_pin_their_engine(folder, name, peer):
    """`npm pack` makes each package (index.js, README, package.json; no test harness, no
    node_modules); the engine is a peer dependency, pinned in the package-lock for the tests; the
    module imports nothing but its engine (no build step to resolve anything else)."""
    if shutil.which("npm") is None:
        pytest.skip("npm not installed")
    r = subprocess.run(["npm", "pack", "--dry-run", "--json", str(folder)], capture_output=True, text=True, timeout=120,
                       cwd=folder)
    assert r.returncode == 0, r.stderr
    packed = json.loads(r.stdout)[0]
    assert packed["name"] == name
    assert sorted(f["path"] for f in packed["files"]) == ["README.md", "index.js", "package.json"]
    meta = json.loads((folder / "package.json").read_text())
    lock = json.loads((folder / "package-lock.json").read_text())
    assert peer in meta["peerDependencies"]
    assert lock["packages"][f"node_modules/{peer}"]["version"] == meta["devDependencies"][peer]
    imports = {line.split("from")[-1].strip(" ';\"") for line in (folder / "index.js").read_text().splitlines()
               if line.startswith("import ")}
    assert all(i == peer or i.startswith(peer + "/") for i in imports), imports
    if peer == "three":
        assert meta["peerDependencies"]["three"] == ">=0.170.0"


@pytest.mark.slow
def test_babylon_light_modes_and_shadowmask(babylon_pictures):
    """The synthetic quad in Babylon: the `baked` light disabled, `indirect` and `realtime` plain
    lights, the `shadowmask` light's colour times channel 1 of the shadowmask (a material plugin
    at Babylon's CUSTOM_LIGHT{X}_COLOR), against the same Python expectation as three.js's."""
    info = babylon_pictures["pictures"]["modes"][1]
    assert [(m["mode"], m["channel"], m["enabled"]) for m in info["lights"]] == [
        (mode, channel, mode != "baked") for _, mode, channel, _, _ in MODE_LIGHTS]
    _modes_compare(babylon_pictures, "modes", None, cubic=False)


@pytest.mark.slow
def test_babylon_layer_weights(babylon_pictures):
    _modes_compare(babylon_pictures, "modes_night", {"night": 1.0, "day": 0.0}, cubic=False)
    _modes_compare(babylon_pictures, "modes_mix", {"night": 0.5, "day": 0.7}, cubic=True)


# Real bakes of Blender's modes room (fixtures/blender/modes.glb, issue 29): its Ceiling lamp in
# shadowmask mode (channel 0), its Desk lamp (a spot) indirect, its Window sun baked; a copy of the
# input with the sun realtime; both with --layers (night: the lamps' bounce and the bulb; day: the
# sun and sky), 64 texels, medium, as the Cornell bakes. Drawn at -2 EV (the lamp's ceiling clips
# at 0 EV, where a difference would not show): the page's ?exposure, three.js's linear tone
# mapping and Babylon's image-processing exposure, both colour x 2^EV clamped, as the viewer's.
# The pictures leave out the nodes lightbake did not lightmap (Chair, its back: lightmap = false;
# Character: static = false): the viewer shows those in their base colour unlit, an engine lights
# them with its lights, which is no lightbake output.
# And Blender's spot over a floor baked indirect (256 texels, draft; black: no bounce), the whole
# picture the drawn spot, whose rim tells Cycles' cone from KHR_lights_punctual's ramp (in the
# viewer 5.6 levels apart at 320 x 240, in the room 0.5): the engines draw it within 0.03 levels.
REAL_VIEWS = {  # name: (bake, layer weights, filter, exposure, lamp view)
    "real_modes": ("modes", None, "bilinear", -2.0, False),
    "real_realtime": ("realtime", None, "bilinear", -2.0, False),
    "real_night": ("modes", {"night": 1.0, "day": 0.0}, "bilinear", -2.0, False),
    "real_mix": ("modes", {"night": 0.5, "day": 0.7}, "bicubic", -2.0, False),
    "real_spot": ("spot", None, "bilinear", -4.0, True),
}


def _lightmapped_only(glb: Path, out: Path) -> Path:
    """A copy of a bake whose scene leaves out the root nodes with a primitive lightbake did not
    lightmap (no extras.lightbake.atlas), their children with them."""
    import pygltflib
    g = pygltflib.GLTF2().load(str(glb))

    def lightmapped(i):
        node = g.nodes[i]
        own = node.mesh is None or all(isinstance(p.extras, dict) and "lightbake" in p.extras
                                       for p in g.meshes[node.mesh].primitives)
        return own and all(lightmapped(c) for c in node.children or [])
    scene = g.scenes[g.scene or 0]
    kept = [i for i in scene.nodes if lightmapped(i)]
    assert len(kept) < len(scene.nodes)  # the Chair and the Character were left out of the lightmaps
    scene.nodes = kept
    g.save_binary(str(out))
    return out


def _real_modes_bakes(root: Path) -> dict:
    """{name: glb}: the modes room as it is and with its sun realtime, baked, lightmapped nodes only."""
    import pygltflib
    src = ROOT / "fixtures" / "blender" / "modes.glb"
    g = pygltflib.GLTF2().load(str(src))
    sun = next(d for d in g.extensions["KHR_lights_punctual"]["lights"] if d["name"] == "Window sun")
    sun["extras"] = {**sun["extras"], "lightbake_mode": "realtime"}
    g.save_binary(str(root / "modes_realtime_in.glb"))
    out = {}
    for name, path in (("modes", src), ("realtime", root / "modes_realtime_in.glb")):
        (root / name).mkdir()
        glb = root / name / "m.glb"
        _bake(path, glb, quality="medium", resolution=64, seed=0, layers=True)
        out[name] = _lightmapped_only(glb, root / name / "m_lit.glb")
    (root / "spot").mkdir()
    out["spot"] = root / "spot" / "spot.glb"
    _bake(ROOT / "fixtures" / "blender" / "lights" / "spot_spec.glb", out["spot"], quality="draft", resolution=256, seed=0,
          light_mode="indirect")
    return out


def _real_jobs(root: Path, real: dict) -> dict:
    return {name: dict(file=str(real[bake].relative_to(root)),
                       query=f"filter={f}&exposure={ev}" + (f"&layers={json.dumps(w)}" if w else "")
                       + ("&" + LAMP_QUERY if lamp else ""))
            for name, (bake, w, f, ev, lamp) in REAL_VIEWS.items()}


def _real_viewer(real: dict) -> dict:
    return {name: screenshot_(real[bake], SIZE, exposure=ev, lightmap_filter=f, layers=w, **(LAMP_VIEW if lamp else {}))
            for name, (bake, w, f, ev, lamp) in REAL_VIEWS.items()}


@pytest.fixture(scope="module")
def real_modes(tmp_path_factory):
    _need(THREE, "three")
    root = tmp_path_factory.mktemp("real_modes")
    real = _real_modes_bakes(root)
    return dict(root=root, real=real, viewer=_real_viewer(real))


def _real_pictures(real_modes, folder: Path, engine: str) -> dict:
    root = real_modes["root"]
    jobs = _real_jobs(root, real_modes["real"])
    w, h = SIZE
    _render(folder, root, [{"w": w, "h": h, **j, "out": str(root / f"{engine}_{n}.png")} for n, j in jobs.items()])
    pictures = {n: (_picture(root / f"{engine}_{n}.png"), json.loads((root / f"{engine}_{n}.png.json").read_text())["info"])
                for n in jobs}
    return dict(root=root, pictures=pictures, viewer=real_modes["viewer"], engine=engine)


REAL_LIGHTS = [("shadowmask", 0), ("indirect", None), ("baked", None)]  # Ceiling lamp, Desk lamp, Window sun


@pytest.mark.slow
def test_three_real_modes_bake_as_the_viewer(real_modes):
    """The modes room as lightbake bakes it, in three.js against the viewer (1.5 levels): the
    baked sun hidden, the indirect spot a plain light and the shadowmask lamp times channel 0 of
    the bake's shadowmask, both at the bake's intensity (intensity_scale 1/683: drawn as the file
    says, they would white out the room) and the spot by Cycles' cone (spot_model), as the viewer
    draws them; and with the sun realtime, a plain (shadowless) directional light in both."""
    got = _real_pictures(real_modes, THREE, "three")
    assert [(m["mode"], m["channel"], m["visible"]) for m in got["pictures"]["real_modes"][1]["lights"]] == [
        (m, c, m != "baked") for m, c in REAL_LIGHTS]
    assert [m["mode"] for m in got["pictures"]["real_realtime"][1]["lights"]] == ["shadowmask", "indirect", "realtime"]
    real_modes["three"] = got
    _compare(got, "real_modes")
    _compare(got, "real_realtime")
    _compare(got, "real_spot")  # three.js's own cone (a smoothstep between the cones) is 2.2 levels off


@pytest.mark.slow
def test_three_real_layer_weights_as_the_viewer(real_modes):
    """setLayerWeights on the real bake's layers against `lightbake view --layer`: {night: 1, day: 0}
    (bilinear) and {night: 0.5, day: 0.7} (bicubic on both sides), the drawn lights on top."""
    got = real_modes.get("three") or _real_pictures(real_modes, THREE, "three")
    _compare(got, "real_night")
    _compare(got, "real_mix")
    # the weights change the picture (night alone has no sun through the window)
    assert viewer_refs.distance(got["viewer"]["real_night"], got["viewer"]["real_modes"]) > 4 * LEVELS


@pytest.mark.slow
def test_babylon_real_modes_bake_as_the_viewer(real_modes):
    """The same real bake in Babylon.js: the baked sun disabled, the lamps at the bake's intensity,
    the spot by Cycles' cone (lbSpotFalloff in place of Babylon's glTF falloff), the shadowmask
    lamp's colour times its channel; the realtime sun a plain directional light."""
    _need(BABYLON, "babylonjs")
    got = _real_pictures(real_modes, BABYLON, "babylon")
    assert [(m["mode"], m["channel"], m["enabled"]) for m in got["pictures"]["real_modes"][1]["lights"]] == [
        (m, c, m != "baked") for m, c in REAL_LIGHTS]
    real_modes["babylon"] = got
    _compare(got, "real_modes")
    _compare(got, "real_realtime")
    _compare(got, "real_spot")


@pytest.mark.slow
def test_babylon_real_layer_weights_as_the_viewer(real_modes):
    _need(BABYLON, "babylonjs")
    got = real_modes.get("babylon") or _real_pictures(real_modes, BABYLON, "babylon")
    _compare(got, "real_night")
    _compare(got, "real_mix")


@pytest.mark.slow
@pytest.mark.parametrize("name, exposure", [("point_spec", -1.0), ("spot_spec", -4.0)])
def test_the_viewers_indirect_light_joins_its_bake(tmp_path, name, exposure):
    """A Blender file's light (blender-spec: the bake reads 1/683 of the file's candela, a spot by
    Cycles' cone) baked indirect and drawn by the viewer shows what the same light baked shows: a
    light over a bare floor has no bounce, so the indirect bake's lightmap is black and the
    picture is the drawn light alone. 256 texels (draft): at 64 the spot's sharp rim is a
    texel-wide step in the lightmap (3.1 levels against the drawn one), at 256 it is 0.29 levels
    (the point lamp 0.24); bound 1 level. Without intensity_scale the drawn light is 683 times too
    bright (point 111, spot 47 levels), without spot_model the rim is KHR_lights_punctual's ramp
    (5.6 levels)."""
    import pygltflib
    src = ROOT / "fixtures" / "blender" / "lights" / f"{name}.glb"
    glbs = {}
    for mode in ("baked", "indirect"):
        glbs[mode] = tmp_path / mode / "l.glb"
        glbs[mode].parent.mkdir()
        _bake(src, glbs[mode], quality="draft", resolution=256, seed=0, light_mode=mode)
    shot = lambda glb: screenshot_(glb, (320, 240), exposure=exposure, lightmap_filter="bilinear", **LAMP_VIEW)  # noqa: E731
    baked, drawn = shot(glbs["baked"]), shot(glbs["indirect"])
    d = viewer_refs.distance(drawn, baked)
    print(f"{name}: the viewer's drawn indirect light against the baked one: block RMSE {d:.2f} levels")
    assert d <= 1.0
    assert baked.max() > 100  # a lit floor, not clipped to white everywhere
    g = pygltflib.GLTF2().load(str(glbs["indirect"]))
    extras = g.extensions["KHR_lights_punctual"]["lights"][0]["extras"]["lightbake"]
    assert extras["intensity_scale"] == pytest.approx(1 / 683)
    assert ("spot_model" in extras) == (name == "spot_spec")
    for key in ("intensity_scale", "spot_model"):
        if key in extras:
            changed = dict(extras)
            changed.pop(key)
            g.extensions["KHR_lights_punctual"]["lights"][0]["extras"]["lightbake"] = changed
            g.save_binary(str(tmp_path / f"without_{key}.glb"))
            off = viewer_refs.distance(shot(tmp_path / f"without_{key}.glb"), baked)
            print(f"{name}: without {key}: {off:.2f} levels")
            assert off > 5.0


@pytest.mark.slow
def test_the_viewers_modes_room_joins_its_all_baked_bake(tmp_path):
    """Blender's modes room as it is (shadowmask ceiling lamp, indirect desk spot) and with every
    light baked, the same samples (--layers: fixed samples, seed 0): the viewer's picture of the
    first, its lamps drawn at intensity_scale (1/683) and the spot by Cycles' cone, is the second's
    within 3 levels (measured 2.19 at -2 EV). Not closer, for two reasons the viewer cannot help:
    the indirect spot is drawn unshadowed, and lights the floor in front of the desk that the desk
    shadows in the bake; and the ceiling lamp's 1/d^2 peak 0.3 m over the ceiling, drawn per pixel,
    is averaged over 6 cm texels in the bake. Drawn as the file states (no intensity_scale), the
    lamps white the room out."""
    import pygltflib
    src = ROOT / "fixtures" / "blender" / "modes.glb"
    g = pygltflib.GLTF2().load(str(src))
    for owner in [*g.extensions["KHR_lights_punctual"]["lights"], *[n.__dict__ for n in g.nodes]]:
        extras = owner.get("extras")
        if isinstance(extras, dict):
            extras.pop("lightbake_mode", None)
            if isinstance(extras.get("lightbake"), dict):
                extras["lightbake"].pop("mode", None)
    g.save_binary(str(tmp_path / "all_baked_in.glb"))
    glbs = {"modes": tmp_path / "modes" / "m.glb", "baked": tmp_path / "baked" / "m.glb"}
    for name, path in (("modes", src), ("baked", tmp_path / "all_baked_in.glb")):
        glbs[name].parent.mkdir()
        _bake(path, glbs[name], quality="medium", resolution=64, seed=0, layers=True, light_mode="baked")
    shot = lambda glb: screenshot_(glb, SIZE, exposure=-2.0, lightmap_filter="bilinear")  # noqa: E731
    drawn, baked = shot(glbs["modes"]), shot(glbs["baked"])
    d = viewer_refs.distance(drawn, baked)
    print(f"modes room: drawn lamps against the all-baked bake: block RMSE {d:.2f} levels")
    assert d <= 3.0
    g = pygltflib.GLTF2().load(str(glbs["modes"]))
    for light in g.extensions["KHR_lights_punctual"]["lights"]:
        (light.get("extras") or {}).get("lightbake", {}).pop("intensity_scale", None)
    g.save_binary(str(tmp_path / "unscaled.glb"))
    off = viewer_refs.distance(shot(tmp_path / "unscaled.glb"), baked)
    print(f"modes room: without intensity_scale: {off:.2f} levels")
    assert off > 10 * d

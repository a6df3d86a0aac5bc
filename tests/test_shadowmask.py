"""The shadowmask (stages.shadowmask, issue 29): per texel the mean shadow-ray visibility of each
shadowmask light over the texel's own samples, against the closed form of a box's shadow under a
point light; the channels; the probes' occlusion; and the texture written beside a real bake's
output (8-bit linear RGBA, on TEXCOORD_1, the extras), through the Khronos validator."""

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from PIL import Image
from stages import run

from lightbake.core.data import SPOT, Lights
from lightbake.core.settings import Settings
from lightbake.fixtures.make_cornell import box
from lightbake.io import gltfdoc
from lightbake.io.export import export
from lightbake.rays.tracer import Tracer
from lightbake.run.bake import bake
from lightbake.stages import direct, surface
from lightbake.stages import probes as probes_stage
from lightbake.stages.shadowmask import images, shadowmask
from lightbake.stages.shadowmask_channels import CHANNELS, assign_channels

LIGHT = np.array([0.0, 2.0, 0.0])  # the point light, metres (Y up)
BOX_LO, BOX_HI = np.array([0.3, 0.0, -0.2]), np.array([0.7, 0.8, 0.2])  # the occluding box on the floor
FLOOR = 1.5  # the floor's half side: y = 0, x and z in [-1.5, 1.5], facing +y


def _scene(path: Path, lights=((LIGHT, 5.0),)) -> Path:
    """A grey floor, a grey box (outward faces) standing on it, and point lights (position,
    intensity) whose light extras carry a mode and a foreign key (kept by the export's merge)."""
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    grey = gltfdoc.add_material(doc, "grey", (0.5, 0.5, 0.5, 1))
    h = FLOOR
    from lightbake.fixtures.analytic import add_quad
    add_quad(doc, blob, "floor", [[-h, 0, h], [h, 0, h], [h, 0, -h], [-h, 0, -h]], grey)
    p, n, uv, i = box(BOX_HI - BOX_LO)
    centre = (BOX_LO + BOX_HI) / 2
    gltfdoc.add_node(doc, "box", gltfdoc.add_mesh(blob, "box", p, i, grey, n, uv),
                     translation=(float(centre[0]), 0.0, float(centre[2])))
    doc.extensions = {"KHR_lights_punctual": {"lights": [
        {"type": "point", "intensity": float(e), "name": f"lamp{k}",
         "extras": {"lightbake": {"mode": "shadowmask"}, "author": "test"}} for k, (_, e) in enumerate(lights)]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    for k, (at, _) in enumerate(lights):
        gltfdoc.add_node(doc, f"lamp{k}", translation=[float(v) for v in at],
                         extensions={"KHR_lights_punctual": {"light": k}})
    blob.finish().save_binary(str(path))
    return path


def blocked(origin: np.ndarray, target: np.ndarray, lo=BOX_LO, hi=BOX_HI) -> np.ndarray:
    """(m,) bool: the segment from each origin (m, 3) to target (3,) passes through the box [lo,
    hi] (the slab method, float64: the closed form the Embree rays are checked against)."""
    d = target - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - origin) / d, (hi - origin) / d
    near = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
    far = np.where(np.isnan(t1), np.inf, np.maximum(t0, t1))
    inside = (d == 0) & ((origin < lo) | (origin > hi))  # parallel to a slab and outside it: never
    enter, leave = near.max(1), far.min(1)
    return (enter <= leave) & (leave > 0) & (enter < 1) & ~inside.any(1)


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    path = _scene(tmp_path_factory.mktemp("shadowmask") / "plane.glb")
    r = run(path, Settings(resolution=128))
    return r


def _floor_texels(r, margin: float):
    """Rows of the floor's valid texels farther than `margin` metres from the box's footprint, and
    every texel's centre (mean of its live samples)."""
    tx, inst = r.texels, r.scene.instances
    i = next(k for k, n in enumerate(inst.names) if "'floor'" in n)
    first, count = int(inst.first_triangle[i]), int(inst.triangle_count[i])
    live = tx.sample_triangle >= 0
    centre = np.where(live[..., None], tx.sample_position, 0).sum(1) / np.maximum(live.sum(1), 1)[:, None]
    on_floor = (tx.triangle >= first) & (tx.triangle < first + count) & tx.valid & live.any(1)
    gap = np.maximum(np.maximum(BOX_LO[[0, 2]] - centre[:, [0, 2]], centre[:, [0, 2]] - BOX_HI[[0, 2]]), 0)
    return np.flatnonzero(on_floor & (np.linalg.norm(gap, axis=1) > margin)), centre


def test_visibility_is_the_closed_form_away_from_penumbrae(plane):
    """Floor texels whose whole neighbourhood (centre +- 1 texel in x and z, a 3 x 3 grid, and
    every sample) is on one side of the box's shadow: visibility exactly 1 where the segment to
    the light misses the box, exactly 0 where it crosses it (a point light's shadow is hard: each
    sample's ray is all or nothing, so no tolerance is needed), and both kinds are many."""
    r = plane
    sm = shadowmask(r.texels, r.tracer, r.scene.lights, np.array([0], np.int8))
    texel = float(np.median(np.sqrt(r.texels.area[r.texels.valid])))
    rows, centre = _floor_texels(r, 2 * texel)
    grid = np.array([[dx, 0.0, dz] for dx in (-texel, 0, texel) for dz in (-texel, 0, texel)])
    votes = np.stack([blocked(centre[rows] + g, LIGHT) for g in grid], 1)
    tx = r.texels
    live = tx.sample_triangle[rows] >= 0
    at_samples = blocked(tx.sample_position[rows].reshape(-1, 3), LIGHT).reshape(live.shape)
    shadowed = votes.all(1) & (at_samples | ~live).all(1)
    lit = ~votes.any(1) & ~(at_samples & live).any(1)
    got = sm.visibility[rows, 0]
    assert shadowed.sum() > 100 and lit.sum() > 1000
    assert np.all(got[shadowed] == 0.0) and np.all(got[lit] == 1.0)
    assert np.all(sm.visibility[:, 1:] == 0)  # unused channels
    assert sm.rays[0] > 0 and 0 < sm.shadowed[0] < sm.lit[0] < 1


def test_visibility_is_the_mean_over_the_texels_own_samples(plane):
    """At every floor texel, penumbrae included, the visibility is the fraction of its live
    samples whose lifted ray origin sees the light by the closed form: the mean over the same
    samples stages.direct lights, so shadow edges are antialiased. Exact but for samples within
    float32 rounding of the shadow's edge: at most 0.5% of the texels may differ, by at most one
    sample's share."""
    r = plane
    tx, tracer = r.texels, r.tracer
    sm = shadowmask(tx, tracer, r.scene.lights, np.array([2], np.int8))
    rows, _ = _floor_texels(r, 0.05)
    live = tx.sample_triangle[rows] >= 0
    n = live.sum(1)
    origin = tracer.lift(tx.sample_position[rows].reshape(-1, 3), np.array([0.0, 1.0, 0.0]))
    seen = ~blocked(origin, LIGHT).reshape(live.shape) & live
    want = seen.sum(1) / n
    got = sm.visibility[rows, 2]
    partial = (want > 0) & (want < 1)
    assert partial.sum() > 20  # the shadow's edges cross texels
    off = np.abs(got - want) > 1e-6
    assert off.mean() <= 0.005 and np.all(np.abs(got - want)[off] <= 1.0 / n[off] + 1e-6)
    assert np.all(sm.visibility[:, [0, 1, 3]] == 0)


def test_overlapping_lights_get_their_own_channels(tmp_path):
    """Two point lights a few centimetres apart overlap: assign_channels gives them two channels,
    and each channel holds its own light's visibility, the same as the light alone."""
    second = LIGHT + np.array([-0.3, 0.0, 0.1])
    r = run(_scene(tmp_path / "two.glb", ((LIGHT, 5.0), (second, 3.0))), Settings(resolution=64))
    lights = r.scene.lights
    channels, warnings = assign_channels(lights, r.scene.bounds)
    ch = channels.channel
    assert not warnings and channels.overlaps[0, 1] and ch[0] != ch[1] and (ch >= 0).all()
    both = shadowmask(r.texels, r.tracer, lights, ch)
    for j in range(2):
        alone = np.full(2, -1, np.int8)
        alone[j] = ch[j]
        one = shadowmask(r.texels, r.tracer, lights, alone)
        assert np.array_equal(one.visibility[:, ch[j]], both.visibility[:, ch[j]])
    other = [c for c in range(CHANNELS) if c not in ch]
    assert np.all(both.visibility[:, other] == 0)
    assert not np.array_equal(both.visibility[:, ch[0]], both.visibility[:, ch[1]])  # two shadows
    # Made to share a channel (as lights whose reaches are apart would), each texel takes the
    # visibility of the light that lights it most, unshadowed; a channel past 3 is refused.
    from lightbake.stages.direct import punctual_samples
    from lightbake.stages.shadowmask_channels import unshadowed_light
    shared = shadowmask(r.texels, r.tracer, lights, np.array([1, 1], np.int8))
    ti, _, p, _, ng, _ = punctual_samples(None, r.texels, r.tracer)
    light = np.stack([np.bincount(ti, weights=unshadowed_light(lights, j, p, ng), minlength=len(r.texels))
                      for j in range(2)])
    first = light[0] >= light[1]
    assert first.any() and (~first).any()  # each lamp owns some texels
    expected = np.where(first, both.visibility[:, ch[0]], both.visibility[:, ch[1]])
    assert np.array_equal(shared.visibility[:, 1], expected)
    # Each lamp made to light every texel it reaches most (10^4 times brighter): the shared channel
    # is that lamp's own visibility wherever it lights, where the two lamps' shadows differ too.
    differ = both.visibility[:, ch[0]] != both.visibility[:, ch[1]]
    for j in range(2):
        brighter = dataclasses.replace(lights, intensity=lights.intensity * np.where(np.arange(2) == j, 1e4, 1.0)[:, None])
        lit = light[j] > 0
        assert (lit & differ).sum() > 10
        mine = shadowmask(r.texels, r.tracer, brighter, np.array([1, 1], np.int8)).visibility[:, 1]
        assert np.array_equal(mine[lit], both.visibility[lit, ch[j]])
    assert np.all(shared.visibility[:, [0, 2, 3]] == 0) and list(shared.channel) == [1, 1]
    with pytest.raises(ValueError, match="0 to 3 or -1"):
        shadowmask(r.texels, r.tracer, lights, np.array([1, 4], np.int8))
    # The probes alike: a probe's shared channel is the visibility of the lamp lighting it most.
    from lightbake.stages import probes
    rng = np.random.default_rng(3)
    points = LIGHT + rng.uniform(-1.0, 1.0, (64, 3)) * np.array([1.0, 0.5, 1.0])
    points[:, 1] = np.maximum(points[:, 1], 0.05)
    # and low behind the box, where the lamps' shadows end apart (lamp0's at x 1.17, lamp1's at 1.37)
    points = np.concatenate([points, rng.uniform([0.75, 0.02, -0.2], [1.45, 0.3, 0.2], (400, 3))])
    valid = np.ones(len(points), bool)
    alone = [probes.occlusion(points, valid, r.tracer, lights, np.array(c, np.int8))[:, 1] for c in ([1, -1], [-1, 1])]
    assert (alone[0] != alone[1]).sum() > 10
    near_first = unshadowed_light(lights, 0, points) >= unshadowed_light(lights, 1, points)
    assert near_first.any() and (~near_first).any()
    got = probes.occlusion(points, valid, r.tracer, lights, np.array([1, 1], np.int8))[:, 1]
    assert np.array_equal(got, np.where(near_first, alone[0], alone[1]))
    for j in range(2):  # a lamp lighting every probe most: its own occlusion at each
        brighter = dataclasses.replace(lights, intensity=lights.intensity * np.where(np.arange(2) == j, 1e4, 1.0)[:, None])
        assert np.array_equal(probes.occlusion(points, valid, r.tracer, brighter, np.array([1, 1], np.int8))[:, 1],
                              alone[j])


def test_probe_occlusion_is_the_closed_form(plane):
    """Probes above, beside and behind the box: occlusion in the light's channel 1 where the
    segment to the light misses the box, 0 where it crosses it (one ray, all or nothing); an
    invalid probe and unused channels 0; the probes' JSON carries it per probe."""
    r = plane
    points = np.array([[-0.5, 0.5, 0.0], [0.8, 0.05, 0.0], [0.9, 0.2, 0.1], [0.0, 1.0, 0.0], [1.0, 0.1, -0.6],
                       [0.5, 0.6, 0.0]])
    valid = np.array([True, True, True, True, True, False])
    occ = probes_stage.occlusion(points, valid, r.tracer, r.scene.lights, np.array([1], np.int8))
    want = np.where(valid, ~blocked(points, LIGHT), False).astype(np.float32)
    assert want[:5].tolist() == [1, 0, 0, 1, 1]  # both cases are tested
    assert np.array_equal(occ[:, 1], want) and np.all(occ[:, [0, 2, 3]] == 0)
    p = probes_stage.Probes(origin=points[0], spacing=1.0, dims=(6, 1, 1), position=points, sh=np.zeros((6, 9, 3)),
                            valid=valid, rays_per_probe=0, rays=0, occlusion=occ)
    doc = p.as_json()
    assert [e["occlusion"] for e in doc["probes"]] == [[float(v) for v in o] for o in occ]
    assert "occlusion" not in probes_stage.Probes(**{**p.__dict__, "occlusion": None}).as_json()["probes"][0]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A real bake of the plane, then its shadowmask (the stage on the bake's texels) exported by
    io.export beside it as a new output."""
    d = tmp_path_factory.mktemp("shadowmask_out")
    src = _scene(d / "plane.glb")
    res = bake(src, d / "baked" / "plane.glb", Settings(quality="draft", resolution=64))
    tracer = Tracer(res.scene)
    try:
        lights: Lights = res.scene.lights
        channels, _ = assign_channels(lights, res.scene.bounds)
        sm = shadowmask(res.texels, tracer, lights, channels.channel)
    finally:
        tracer.close()
    imgs = images(res.texels, res.atlas, sm.visibility, res.patches.texel_region)
    node = next(i for i, n in enumerate(res.scene.document.nodes) if n.name == "lamp0")
    out = d / "sm" / "plane.glb"
    out.parent.mkdir()
    paths = export(res.scene, res.atlas, res.lightmaps, out,
                   shadowmask={"images": imgs, "lights": [(0, node, int(channels.channel[0]))]})
    return res, sm, imgs, out, paths, int(channels.channel[0])


def test_the_png_is_8_bit_linear_rgba_and_holds_the_visibility(written):
    """OUT_shadowmask0.png: RGBA, 8 bits, no sRGB or gamma chunk; at every covered texel each
    byte is round(255 v) of the stage's visibility (linear: a half-shadowed texel is about 128,
    not the 188 the sRGB curve gives); the padding dilated (not 0 next to a lit chart); the
    embedded image is the same bytes."""
    res, sm, imgs, out, paths, c = written
    assert [Path(p).name for p in paths["shadowmask"]] == ["plane_shadowmask0.png"]
    data = Path(paths["shadowmask"][0]).read_bytes()
    png = Image.open(io.BytesIO(data))
    assert png.mode == "RGBA" and not ({"gamma", "srgb", "icc_profile"} & set(png.info))
    px = np.asarray(png)
    tx = res.texels
    sel = tx.shown & (tx.atlas == 0)
    v = sm.visibility[sel]
    assert np.array_equal(px[tx.y[sel], tx.x[sel]], np.round(v * 255).astype(np.uint8))
    half = (v[:, c] > 0.3) & (v[:, c] < 0.7)
    assert half.sum() > 5  # penumbra texels, whose bytes tell linear from sRGB
    covered = np.zeros(px.shape[:2], bool)
    covered[tx.y[sel], tx.x[sel]] = True
    # below a fully lit texel, an uncovered texel of its chart's footprint (or of none): packed by
    # footprints (stages.packing), the texel below may be another chart's, shadowed
    from lightbake.stages import lightmap
    owner = lightmap.owners(tx, res.atlas)[0]
    if owner is None:
        owner = np.full(px.shape[:2], -1)
    same = (owner < 0) | (owner == np.roll(owner, 1, 0))
    ring = ~covered & np.roll(covered, 1, 0) & (np.roll(px[..., c], 1, 0) == 255) & same
    assert ring.any() and (px[ring, c] > 0).all()  # dilated into the padding
    doc = gl.GLTF2.load(str(out))
    blob = doc.binary_blob()
    tex = [t for t in doc.textures if t.name == "shadowmask0"]
    assert len(tex) == 1
    view = doc.bufferViews[doc.images[tex[0].source].bufferView]
    assert blob[view.byteOffset:view.byteOffset + view.byteLength] == data


def test_materials_and_lights_carry_the_extras_and_the_validator_is_clean(written):
    """Each lightmapped material: extras.lightbake.shadowmask {index: the shadowmask texture,
    texCoord 1} beside its other lightbake keys; the light: extras.lightbake.shadowmask_channel
    merged into its extras (its mode and foreign key kept); the Khronos validator reports
    nothing; the file reads back as a bake input (the written keys are OUTPUT_KEYS)."""
    res, sm, imgs, out, paths, c = written
    doc = gl.GLTF2.load(str(out))
    tex = next(i for i, t in enumerate(doc.textures) if t.name == "shadowmask0")
    lit = [m for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions]
    assert lit and all(m.extras["lightbake"]["shadowmask"] == {"index": tex, "texCoord": 1} for m in lit)
    light = doc.extensions["KHR_lights_punctual"]["lights"][0]
    assert light["extras"] == {"lightbake": {"mode": "shadowmask", "shadowmask_channel": c}, "author": "test"}
    from lightbake.io.gltf_settings import read_lighting_settings
    settings, _ = read_lighting_settings(doc, out)
    assert settings.lights.mode_names() == ["shadowmask"]
    from test_bake import _validate
    for r in _validate([out]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]
    assert json.loads(json.dumps(doc.extensions))  # plain JSON


def test_a_light_placed_twice_with_two_channels_marks_its_nodes(written, tmp_path):
    """One glTF light placed by two nodes that got different channels: each node's
    extras.lightbake.shadowmask_channel holds its own, the light's extras none."""
    from lightbake.io.gltf_modes import mark_shadowmask_lights
    res, *_ = written
    doc = gltfdoc.copy_document(res.scene.document)
    node = next(i for i, n in enumerate(doc.nodes) if n.name == "lamp0")
    mark_shadowmask_lights(doc, [(0, node, 2), (0, 0, 3)])
    assert doc.nodes[node].extras["lightbake"] == {"shadowmask_channel": 2}
    assert doc.nodes[0].extras["lightbake"] == {"shadowmask_channel": 3}
    assert "shadowmask_channel" not in doc.extensions["KHR_lights_punctual"]["lights"][0]["extras"]["lightbake"]


# --- through the bake (run.modes' hook) ------------------------------------------------------


def _with_mode(src: Path, dst: Path, mode: str) -> Path:
    """src with every light's extras.lightbake.mode set to mode."""
    doc = gl.GLTF2().load(str(src))
    for light in doc.extensions["KHR_lights_punctual"]["lights"]:
        light["extras"]["lightbake"]["mode"] = mode
    doc.save_binary(str(dst))
    return dst


@pytest.fixture(scope="module")
def baked_plane(tmp_path_factory):
    """A bake of the plane (its lamp in shadowmask mode) with probes."""
    d = tmp_path_factory.mktemp("shadowmask_bake")
    src = _scene(d / "plane.glb")
    r = bake(src, d / "out" / "plane.glb", Settings(quality="draft", resolution=64, probes=0.5, threads=2))
    return r, d / "out"


def test_the_bakes_shadowmask_is_shadow_ray_visibility_at_texel_centres(baked_plane):
    """Through a real bake: the lamp gets channel 0 (report and output), and at floor texels away
    from penumbrae (every sample and the 3 x 3 grid about the centre on one side of the box's
    shadow by the closed form) OUT_shadowmask0.png's channel is exactly 255 where the light is
    seen and 0 where the box hides it; at every shown texel the bytes are round(255 v) of the
    bake's visibility. The report names the file and counts the rays: the stage's own casts (none:
    for this point light the direct light cast every facing sample's ray) and those it took."""
    r, out = baked_plane
    assert r.report["lights"] == [{"name": "lamp0", "mode": "shadowmask", "mode_from": "light", "channel": 0,
                                   "fallback": None}]
    assert r.report["shadowmask"]["paths"] == ["plane_shadowmask0.png"]
    counted = r.report["shadowmask"]["lights"][0]
    assert r.report["rays"]["shadowmask"] == counted["rays"] == 0 and counted["rays_reused"] > 0
    tx = r.texels
    texel = float(np.median(np.sqrt(tx.area[tx.valid])))
    rows, centre = _floor_texels(r, 2 * texel)
    grid = np.array([[dx, 0.0, dz] for dx in (-texel, 0, texel) for dz in (-texel, 0, texel)])
    votes = np.stack([blocked(centre[rows] + g, LIGHT) for g in grid], 1)
    live = tx.sample_triangle[rows] >= 0
    at_samples = blocked(tx.sample_position[rows].reshape(-1, 3), LIGHT).reshape(live.shape)
    shadowed = votes.all(1) & (at_samples | ~live).all(1)
    lit = ~votes.any(1) & ~(at_samples & live).any(1)
    assert shadowed.sum() > 30 and lit.sum() > 300
    px = np.asarray(Image.open(out / "plane_shadowmask0.png"))
    got = px[tx.y[rows], tx.x[rows], 0]
    assert np.all(got[shadowed] == 0) and np.all(got[lit] == 255)
    sel = tx.shown & (tx.atlas == 0)
    assert np.array_equal(px[tx.y[sel], tx.x[sel]], np.round(r.shadowmask.visibility[sel] * 255).astype(np.uint8))
    light = gl.GLTF2.load(str(out / "plane.glb")).extensions["KHR_lights_punctual"]["lights"][0]
    assert light["extras"]["lightbake"] == {"mode": "shadowmask", "shadowmask_channel": 0}


def test_the_bakes_probes_carry_the_occlusion(baked_plane):
    """With --probes, each valid probe's occlusion in channel 0 is 1 where the segment to the lamp
    misses the box and 0 where it crosses it (one ray from the probe: all or nothing), in the
    probes' JSON too; both values occur."""
    r, out = baked_plane
    p = r.probes
    assert p.occlusion is not None and r.report["shadowmask"]["probes_occlusion"]
    want = (~blocked(p.position[p.valid], LIGHT)).astype(np.float32)
    assert 0 < want.sum() < len(want)
    assert np.array_equal(p.occlusion[p.valid, 0], want) and np.all(p.occlusion[:, 1:] == 0)
    written = json.loads((out / "plane_probes.json").read_text())
    assert [e["occlusion"] for e in written["probes"]] == [[float(v) for v in o] for o in p.occlusion]


def test_a_fifth_overlapping_light_is_baked_whole_with_a_warning(tmp_path):
    """Five shadowmask lamps a few decimetres apart all overlap: the four brightest get the four
    channels (no two share one), the fifth (the dimmest: assign_channels colours brightest first)
    none; a warning names it; the output says it is baked, with no channel; and its direct light
    is in the lightmap: the bake minus the same bake with every lamp indirect is that lamp's own
    direct light (stages.direct.punctual alone), to float64 rounding (the same rays and solve: only
    the texels' sum of punctual lights differs)."""
    from lightbake.io.gltf_settings import read_lighting_settings
    from lightbake.stages import direct, surface
    from lightbake.stages.shadowmask_channels import farthest_lit_distance
    offsets = [(0, 0, 0), (-0.3, 0, 0.1), (0.2, 0.1, -0.3), (-0.1, -0.2, -0.2), (0.3, 0.1, 0.3)]
    lamps = [(LIGHT + np.array(o), 5.0 - 0.5 * k) for k, o in enumerate(offsets)]
    src = _scene(tmp_path / "five.glb", lamps)
    s = Settings(quality="draft", resolution=32, threads=2)
    r = bake(src, tmp_path / "sm" / "five.glb", s)
    indirect = bake(_with_mode(src, tmp_path / "indirect.glb", "indirect"), tmp_path / "ind" / "five.glb", s)
    got = {x["name"]: x for x in r.report["lights"]}
    assert sorted(got[f"lamp{k}"]["channel"] for k in range(4)) == [0, 1, 2, 3]
    assert got["lamp4"]["channel"] is None and "baked whole" in got["lamp4"]["fallback"]
    lights = r.scene.lights
    tracer = Tracer(r.scene, 2, 1 << 16, surface.Surface(r.scene), 0)
    try:
        channels, _ = assign_channels(lights, r.scene.bounds, farthest_lit_distance(lights, tracer, r.scene.diagonal))
    finally:
        tracer.close()
    overlapping = channels.overlaps[:4, :4] | np.eye(4, dtype=bool)
    assert overlapping.all()  # every pair overlaps, so the four channels must all differ
    assert len({got[f"lamp{k}"]["channel"] for k in range(4)}) == 4
    warned = [w for w in r.report["warnings"] if "'lamp4'" in w]
    assert len(warned) == 1 and "falls back to baked" in warned[0]
    assert all(np.any(r.shadowmask.visibility[:, c] > 0) for c in range(CHANNELS))  # four shadows
    doc = gl.GLTF2.load(str(tmp_path / "sm" / "five.glb"))
    defs = {d["name"]: d["extras"]["lightbake"] for d in doc.extensions["KHR_lights_punctual"]["lights"]}
    assert defs["lamp4"] == {"mode": "baked"}
    assert sorted(defs[f"lamp{k}"]["shadowmask_channel"] for k in range(4)) == [0, 1, 2, 3]
    assert read_lighting_settings(doc, tmp_path / "sm" / "five.glb")[0].lights.mode_names()[4] == "baked"
    only = dataclasses.replace(r.scene, lights=lights.subset(np.arange(5) == 4))
    tracer = Tracer(r.scene, 2, 1 << 16, surface.Surface(r.scene), 0)
    try:
        own, _ = direct.punctual(only, r.texels, tracer)
    finally:
        tracer.close()
    valid = r.texels.valid
    added = (r.gathered.value - indirect.gathered.value)[valid]
    assert (own[valid] > 0).mean() > 0.3  # the fifth lamp lights much of the room
    assert np.abs(added - own[valid]).max() <= 1e-9 * r.gathered.value.max()


def _spot(at: np.ndarray, outer: float) -> Lights:
    """One glTF spot light at `at` pointing straight down, its outer cone `outer` radians."""
    return Lights(names=["spot"], kind=np.array([SPOT], np.int8), position=at[None, :].astype(np.float64),
                  direction=np.array([[0.0, -1.0, 0.0]]), intensity=np.full((1, 3), 5.0), range=np.array([np.inf]),
                  inner_cone=np.array([0.5 * outer]), outer_cone=np.array([outer]))


@pytest.mark.parametrize("light", ["point", "spot"])
def test_the_direct_lights_rays_taken_give_the_visibility_of_casting_every_ray(plane, light):
    """The shadow rays direct.punctual_keeping kept, handed to the stage: the visibility is the same
    bits as the stage casting every ray itself (the same rays), and the rays add up (cast here +
    taken = what the stage cast alone). For the point light every facing sample was cast by the
    direct light (floor and box tops face it with their shading normals too): nothing is cast
    again. The spot (outer cone 0.3 rad from 2 m up: a disc of 0.62 m on the floor) leaves most
    facing samples to the stage, and the box's shadow beyond its cone is still there: outside the
    cone, texels at 0 and at 1, as the closed form says."""
    r = plane
    lights = r.scene.lights if light == "point" else _spot(LIGHT, 0.3)
    scene = dataclasses.replace(r.scene, lights=lights)
    _, cast, kept = direct.punctual_keeping(scene, r.texels, r.tracer, keep_rays_of=[0])
    assert kept.lights.tolist() == [0] and int(kept.cast[0].sum()) == cast == len(kept.transmittance[0]) > 0
    channel = np.array([1], np.int8)
    every = shadowmask(r.texels, r.tracer, lights, channel)
    taken = shadowmask(r.texels, r.tracer, lights, channel, kept.select([0]))
    assert np.array_equal(taken.visibility, every.visibility) and every.rays_reused[0] == 0
    assert taken.rays[0] + taken.rays_reused[0] == every.rays[0] and taken.rays_reused[0] == cast
    if light == "point":
        assert taken.rays[0] == 0
        return
    assert taken.rays[0] > 2 * taken.rays_reused[0]  # the most of the floor is outside the cone
    rows, centre = _floor_texels(r, 0.05)
    tx = r.texels
    live = tx.sample_triangle[rows] >= 0
    away = np.where(live, np.hypot(tx.sample_position[rows, :, 0], tx.sample_position[rows, :, 2]), np.inf).min(1)
    outside = rows[away > 2.0 * np.tan(0.3) + 0.01]  # every live sample outside the cone
    origin = r.tracer.lift(tx.sample_position[outside].reshape(-1, 3), np.array([0.0, 1.0, 0.0]))
    seen = ~blocked(origin, LIGHT).reshape(len(outside), -1) & (tx.sample_triangle[outside] >= 0)
    want = seen.sum(1) / (tx.sample_triangle[outside] >= 0).sum(1)
    got = taken.visibility[outside, 1]
    assert (got == 0).sum() > 20 and (got == 1).sum() > 1000
    assert np.mean(np.abs(got - want) > 1e-6) <= 0.005  # float32 rounding at the shadow's edge, as above


def test_kept_rays_for_other_samples_are_refused(plane):
    """Rays kept over other samples than the stage's are the caller's mistake: refused, not used."""
    r = plane
    bad = (np.ones(3, bool), np.ones((3, 3)))
    with pytest.raises(ValueError, match="not the direct light's samples"):
        shadowmask(r.texels, r.tracer, r.scene.lights, np.array([0], np.int8), [bad])


def test_the_bake_takes_the_direct_lights_rays_and_casts_the_rest(tmp_path):
    """Through bakes of the plane with its lamp as a shadowmask spot (cone 0.3 rad): the report's
    rays are the stage's own casts and rays_reused those taken from the direct light, and they add
    up to what the stage casts alone over the bake's texels, whose visibility is the bake's, bit
    for bit; rays.shadowmask counts the casts. With --cache, the second bake's direct light comes
    from the cache: no ray to take, all cast, the same visibility. --relightable takes them too."""
    doc = gl.GLTF2.load(str(_scene(tmp_path / "plane.glb")))
    doc.extensions["KHR_lights_punctual"]["lights"][0].update(
        {"type": "spot", "spot": {"innerConeAngle": 0.15, "outerConeAngle": 0.3}})
    lamp = next(n for n in doc.nodes if n.name == "lamp0")
    lamp.rotation = [-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]  # the spot's -z turned to -y: straight down
    src = tmp_path / "spot.glb"
    doc.save_binary(str(src))
    s = Settings(quality="draft", resolution=48, threads=2)
    cold = bake(src, tmp_path / "cold" / "spot.glb", dataclasses.replace(s, cache=str(tmp_path / "cache")))
    warm = bake(src, tmp_path / "warm" / "spot.glb", dataclasses.replace(s, cache=str(tmp_path / "cache")))
    relit = bake(src, tmp_path / "relit" / "spot.glb", dataclasses.replace(s, relightable=True))
    tracer = Tracer(cold.scene, 2, 1 << 16, surface.Surface(cold.scene), 0)
    try:
        alone = shadowmask(cold.texels, tracer, cold.scene.lights, np.array([0], np.int8))
    finally:
        tracer.close()
    one = {name: r.report["shadowmask"]["lights"][0] for name, r in (("cold", cold), ("warm", warm), ("relit", relit))}
    assert 0 < one["cold"]["rays_reused"] < one["cold"]["rays"]  # the cone's disc, and the floor beyond
    assert one["relit"]["rays_reused"] == one["cold"]["rays_reused"] and one["warm"]["rays_reused"] == 0
    for name, r in (("cold", cold), ("warm", warm), ("relit", relit)):
        assert one[name]["rays"] + one[name]["rays_reused"] == alone.rays[0]
        assert r.report["rays"]["shadowmask"] == one[name]["rays"]
        assert np.array_equal(r.shadowmask.visibility, alone.visibility)
    assert warm.report["rays"]["direct"] == 0  # its direct light did come from the cache


def test_lights_apart_share_a_channel_through_the_bake(tmp_path):
    """fixtures/blender/apex_spot.glb with every light in shadowmask mode (the bake exited 1 on
    it, refusing the channel its lights share): the spot shut in its shade and the ceiling spot
    are apart and share channel 1, the bulb lighting the room has channel 0; the texture's
    channel 1 holds the ceiling spot's shadow on the floor (its visibility there, 0 or 1 per
    texel, not the shut-in spot's 0 everywhere)."""
    from lightbake.cli.main import main
    src = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "apex_spot.glb"
    out = tmp_path / "apex" / "out.glb"
    assert main(["bake", str(src), "-o", str(out), "--light-mode", "shadowmask", "--quality", "draft",
                 "--resolution", "64"]) == 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert [(x["name"], x["channel"]) for x in report["lights"]] == [("Apex spot", 1), ("Ceiling spot", 1),
                                                                      ("Ceiling bulb", 0)]
    mask = np.asarray(Image.open(out.parent / "out_shadowmask0.png"))
    assert mask[..., 1].max() == 255 and (mask[..., 1] == 0).any()

"""Ambient occlusion (--ao DISTANCE, stages.ao): the closed form beside a wall, the core glTF
occlusionTexture it is written to (through the Khronos validator), and what is refused."""

import json
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from PIL import Image

from lightbake.cli.main import main
from lightbake.core.settings import Settings
from lightbake.io import gltfdoc
from lightbake.run.bake import bake

ROOT = Path(__file__).resolve().parents[1]
D = 1.0  # the occlusion distance, metres


def closed_form(x: np.ndarray, distance: float) -> np.ndarray:
    """Open fraction at distance x from an endless wall on an endless floor, rays of `distance`:
    the cosine-weighted hemisphere is the unit disk seen from above, the wall within reach the
    segment u >= a (a = x / distance) of it: 1 - (arccos a - a sqrt(1 - a^2)) / pi."""
    a = np.clip(x / distance, 0.0, 1.0)
    return 1.0 - (np.arccos(a) - a * np.sqrt(1.0 - a * a)) / np.pi


def _box(lo, hi):
    import trimesh
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _wall_on_floor(path: Path) -> Path:
    """A floor 3 x 6 m (x in [-3, 0], z in [-3, 3], top at y = 0) against a wall 3 m tall whose
    face is the plane x = 0, and a sun so the bake has light."""
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    grey = gltfdoc.add_material(doc, "grey", (0.5, 0.5, 0.5, 1))
    for name, (lo, hi) in {"floor": ((-3, -0.2, -3), (0, 0, 3)), "wall": ((0, -0.2, -3), (0.3, 3, 3))}.items():
        m = _box(lo, hi)
        tri = m.vertices[m.faces]
        n = np.repeat(m.face_normals, 3, 0)
        gltfdoc.add_node(doc, name, gltfdoc.add_mesh(blob, name, tri.reshape(-1, 3), np.arange(len(tri) * 3).reshape(-1, 3),
                                                     grey, normals=n))
    doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": 2.0}]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    gltfdoc.add_node(doc, "sun", rotation=[-0.5, 0.3, 0.1, 0.8], extensions={"KHR_lights_punctual": {"light": 0}})
    blob.finish().save_binary(str(path))
    return path


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    d = tmp_path_factory.mktemp("ao")
    scene = _wall_on_floor(d / "wall.glb")
    res = bake(scene, d / "out" / "wall.glb", Settings(quality="draft", texel_size=0.05, ao=D))
    return res, d / "out"


def test_open_fraction_beside_a_wall_is_the_closed_form(wall):
    """Floor texels away from the wall's ends (|z| < 1.5 m, so the wall is endless within D): each
    texel's open fraction against the closed form averaged over its sample points (its rays are
    shared equally among them), per 0.1 m band of distance; the band's mean difference within 4
    binomial standard errors of its rays plus 0.003 (the texel ray origins are lifted off the
    floor by the scene's ray offset)."""
    res, _ = wall
    tx, occ = res.texels, res.ao
    assert occ is not None and occ.distance == D
    pos, tri = tx.sample_position, tx.sample_triangle
    live = tri >= 0
    # Facing up at every live sample (a sample off its chart has no normal: the first sample of a
    # texel at the wall's foot is off the floor where the packing turns the floor's chart so).
    floor = tx.valid & ((np.abs(tx.sample_normal[..., 1] - 1) < 1e-6) | ~live).all(1) & live.any(1)
    centre = np.where(live[..., None], pos, 0).sum(1) / np.maximum(live.sum(1), 1)[:, None]
    keep = floor & (np.abs(centre[:, 2]) < 1.5) & (centre[:, 0] < -0.01) & (centre[:, 1] > -1e-3)
    expect = np.where(live, closed_form(-pos[..., 0], D), 0).sum(1) / np.maximum(live.sum(1), 1)
    x = -centre[keep, 0]
    got, want = occ.open[keep], expect[keep]
    n = occ.rays_per_texel
    bands = np.floor(x / 0.1).astype(int)
    checked = 0
    for b in np.unique(bands[x < 1.3]):
        m = bands == b
        sigma = np.sqrt((want[m] * (1 - want[m])).sum() / n) / m.sum()
        assert abs((got[m] - want[m]).mean()) < 4 * sigma + 0.003, (b, got[m].mean(), want[m].mean(), sigma)
        checked += 1
    assert checked >= 12
    assert want[x < 0.05].mean() < 0.56 and got[x < 0.05].mean() < 0.58  # at the foot: about half open
    assert np.all(got[x > 1.05] == 1.0)  # beyond D nothing is in reach


def test_occlusion_is_the_materials_occlusion_texture_on_texcoord_1(wall):
    """Every lightmapped material carries occlusionTexture {texCoord 1} on an 8-bit PNG whose R
    channel holds the texels' open fractions (within 8-bit rounding); the report says what it is;
    the Khronos validator finds nothing wrong."""
    res, out = wall
    doc = gl.GLTF2.load(str(out / "wall.glb"))
    blob = doc.binary_blob()
    mats = [m for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions]
    assert mats and all(m.occlusionTexture is not None and m.occlusionTexture.texCoord == 1 for m in mats)
    tex = doc.textures[mats[0].occlusionTexture.index]
    view = doc.bufferViews[doc.images[tex.source].bufferView]
    import io
    img = np.asarray(Image.open(io.BytesIO(blob[view.byteOffset:view.byteOffset + view.byteLength])).convert("RGB"))
    tx = res.texels
    k = int(mats[0].extras.get("lightbake", {}).get("atlas", 0)) if mats[0].extras else 0
    sel = tx.valid & tx.shown & (tx.atlas == k)
    assert np.abs(img[tx.y[sel], tx.x[sel], 0] / 255.0 - res.ao.open[sel]).max() <= 0.5 / 255 + 1e-6
    assert np.array_equal(img[..., 0], img[..., 1])
    rep = json.loads(res.report_path.read_text())
    assert rep["ao"]["distance"] == D and rep["ao"]["rays_per_texel"] == res.ao.rays_per_texel
    assert rep["rays"]["ao"] == rep["ao"]["rays"] > 0
    assert next(s for s in rep["stages"] if s["name"] == "ao")["skipped"] is False
    from test_bake import _validate
    for r in _validate([out / "wall.glb"]):
        assert r["numErrors"] == 0 and r["numWarnings"] == 0, [m for m in r["messages"] if m["severity"] <= 1]


def test_a_material_with_its_own_occlusion_keeps_it(tmp_path):
    """WaterBottle (CC0) has an occlusionTexture on TEXCOORD_0: with --ao its material keeps that
    one; and a bake without --ao writes none and says why the stage was skipped."""
    src = ROOT / "fixtures" / "assets" / "WaterBottle" / "WaterBottle.gltf"
    before = gl.GLTF2.load(str(src)).materials[0].occlusionTexture
    assert before is not None
    res = bake(src, tmp_path / "a" / "w.glb", Settings(quality="draft", resolution=64, ao=0.05, sky=(1, 1, 1)))
    doc = gl.GLTF2.load(str(tmp_path / "a" / "w.glb"))
    occ = [m.occlusionTexture for m in doc.materials if m.extensions and "MOZ_lightmap" in m.extensions]
    assert occ and all(o is not None and (o.texCoord or 0) == 0 for o in occ)
    assert res.ao is not None
    plain = bake(src, tmp_path / "b" / "w.glb", Settings(quality="draft", resolution=64, sky=(1, 1, 1)))
    rep = json.loads(plain.report_path.read_text())
    assert rep["ao"] is None and rep["rays"]["ao"] == 0
    stage = next(s for s in rep["stages"] if s["name"] == "ao")
    assert stage["skipped"] and "--ao" in stage["reason"]


@pytest.mark.parametrize("value", ["0", "-1", "inf", "far"])
def test_cli_refuses_a_distance_that_is_not_one(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:  # argparse's exit: usage, the error, status 2
        main(["bake", str(ROOT / "fixtures" / "cornell_box.glb"), "-o", str(tmp_path / "o.glb"), "--ao", value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--ao" in err and "Traceback" not in err
    assert not (tmp_path / "o.glb").exists()

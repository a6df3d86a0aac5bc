"""Seams (issue 18): the lightmap shows no step where a smooth surface crosses from one chart to
another, within a mesh (a sphere, a torus, a cylinder) and across meshes (floor tiles), measured
as a GPU shows it: bilinear at each side's own uv."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lightbake import Settings, bake
from lightbake.core.colour import srgb_to_linear
from lightbake.fixtures import analytic
from lightbake.io import gltfdoc, load
from lightbake.stages import lightmap, seams, unwrap

CURVED = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "curved.glb"


@pytest.fixture(scope="module")
def curved(tmp_path_factory):
    out = tmp_path_factory.mktemp("seams")
    return bake(CURVED, out / "c.glb", Settings()), out


@pytest.fixture(scope="module")
def unstitched(curved):
    _, out = curved
    return bake(CURVED, out / "plain" / "c.glb", Settings(seams=False))


def test_stitching_leaves_steps_smaller_than_the_lighting_changes_over_a_texel(curved):
    r, _ = curved
    s = r.report["seams"]
    assert s["edges"] > 250 and s["points"] > 1000  # 301 seam edges; 297 with nets (stages.nets joins 4 of them)
    # Before: steps of the order of the lighting's own change over a texel (noise and all); after,
    # a tenth of it, and the 95th percentile under the mean change.
    assert s["mean_step_before"] > 0.03
    assert s["mean_step_after"] < 0.1 * s["mean_inside"] and s["p95_after"] < s["mean_inside"]
    assert s["mean_step_after"] < 0.2 * s["mean_step_before"]


def _tile_points(r):
    found = seams.live(seams.find(r.scene, r.atlas), r.lightmaps.coverage, r.atlas, r.texels)
    names = r.scene.instances.names
    tile = np.array(["Tile" in n and "(back)" not in n for n in names])
    a, b = r.scene.instance[found.triangle_a], r.scene.instance[found.triangle_b]
    keep = tile[a] & tile[b] & (a != b)
    return seams.Seams(edges=found.edges, **{f: getattr(found, f)[keep] for f in
                                             ("triangle_a", "triangle_b", "atlas_a", "atlas_b", "uv_a", "uv_b",
                                              "inner_a", "inner_b")})


def _subset(found, keep):
    return seams.Seams(edges=found.edges, **{f: getattr(found, f)[keep] for f in
                                             ("triangle_a", "triangle_b", "atlas_a", "atlas_b", "uv_a", "uv_b",
                                              "inner_a", "inner_b")})


def test_seams_in_a_contact_gap_are_stitched_and_the_tail_is_gone(curved, unstitched):
    """The torus rests on the floor: some seam points on its underside lie in the contact gap (56
    since the charts are welded under the hard angle, 153 before; more than 40 keeps the case there),
    the texels on both sides covered (in a gap under a texel high). Left out of the stitch, they
    kept steps of half their value (95th percentile 0.78 against 0.66 one texel in) and made the
    tail of the steps over all seam points (0.54 against 0.37). Now the points on the same side of
    a gap's edge on both sides are stitched: over them all the 95th percentile step is under the
    95th percentile change one texel in. Over the gap points alone the stitch closes what the
    texels' noise explains and no more (stages.seams.BOUND: each texel moves at most 3 of its
    standard errors, about 6% of the value there, so a step of more than about 2 x 3 x 6% = 36% is
    narrowed, not closed): their 95th percentile step is under half the unstitched bake's (0.20
    against 0.72 measured, seed 0: the half leaves a factor 1.8 for another seed's noise), and
    under half the change one texel in (0.20 against 0.61: a factor 1.5). Unbounded, the stitch
    took it to 0.07, by moving the gap's texels up to 7 of their standard errors."""
    r, _ = curved
    found = seams.live(seams.find(r.scene, r.atlas), r.lightmaps.coverage, r.atlas, r.texels)
    sizes = r.atlas.sizes.astype(np.int64)
    w, h = sizes[found.atlas_a, 0], sizes[found.atlas_a, 1]
    x = np.clip(np.floor(found.uv_a[:, 0] * w).astype(np.int64), 0, w - 1)
    y = np.clip(np.floor(found.uv_a[:, 1] * h).astype(np.int64), 0, h - 1)
    row = r.texels.lookup[r.texels.offset[found.atlas_a] + y * w + x]
    in_gap = (row >= 0) & r.texels.covered[np.maximum(row, 0)]
    assert in_gap.sum() > 40
    every = seams.measure(r.lightmaps.images, found, r.atlas, r.lightmaps.coverage)
    assert every["p95_step"] < every["p95_inside"]
    gap = seams.measure(r.lightmaps.images, _subset(found, in_gap), r.atlas, r.lightmaps.coverage)
    gap_before = seams.measure(unstitched.lightmaps.images, _subset(found, in_gap), r.atlas, r.lightmaps.coverage)
    assert gap["p95_step"] < 0.5 * gap_before["p95_step"] and gap["p95_step"] < 0.5 * gap["p95_inside"], (gap, gap_before)


def test_floor_tiles_meeting_edge_to_edge_are_stitched_in_the_written_lightmap(curved, unstitched):
    """Across meshes: four floor tiles, each a mesh of its own. Read back from the written 8-bit
    lightmap (sRGB x MOZ_lightmap intensity), the step along the tiles' shared edges is under a
    quarter of the lighting's change over a texel there."""
    r, out = curved
    tiles = _tile_points(r)
    assert len(tiles) > 200  # four shared edges, two points a texel
    png = next(out.glob("c_lightmap0.png"), None)
    if png is None:  # the PNG is embedded in the GLB: decode the image the glTF names
        doc = load.load(out / "c.glb").document
        img_index = doc.textures[doc.materials[0].extensions["MOZ_lightmap"]["index"]].source
        from lightbake.io.gltf_textures import decode_image_u8
        rgba = decode_image_u8(doc, img_index, out / "c.glb")
    else:
        rgba = np.asarray(Image.open(png).convert("RGBA"))
    written = [srgb_to_linear(rgba[..., :3] / 255.0) * r.lightmaps.intensity]
    after = seams.measure(written, tiles, r.atlas, r.lightmaps.coverage)
    assert after["mean_step"] < 0.25 * after["mean_inside"]
    assert "no-seams" in next(s["reason"] for s in unstitched.report["stages"] if s["name"] == "seams")
    before = seams.measure(unstitched.lightmaps.images, tiles, r.atlas, r.lightmaps.coverage)
    assert before["mean_step"] > 4 * after["mean_step"]


def test_stitching_moves_a_texel_by_no_more_than_its_noise(curved, unstitched):
    """How far stitching moves each texel, against that texel's standard error (the gather's,
    r.gathered.std_error): 99% of the texels it changes move by at most 3 standard errors (in
    luminance, the error's channels taken as fully correlated: Y's error is LUMINANCE . se).
    Why 3: where the two sides of a seam differ by their noise alone (each side's value within
    its standard error se of the truth), making them agree moves each texel by about half their
    difference, whose spread is se / sqrt(2) (less: DATA_WEIGHT holds each texel back), so 3 se
    is over 4 of its standard deviations, passed by all but 2e-5 of them; the 1% left over is for
    the texels the stitch does not bound (se 0: no rays cast; 1 of 1,921 here). A stitch that
    moves texels further is changing the lighting, not its noise: what it took out was a real
    step (a denoiser's per-region filtering, a side's wrong value), which stitching hides and
    spreads. stages.seams.stitch bounds each channel's move at BOUND = 3 se (which bounds the
    luminance's at 3 LUMINANCE . se): before it did, 95.5% were within 3, the 99th percentile 4.3
    and the largest 7.2 se. The unstitched bake is the stitched one's input: stitching its images
    again, with the gather's standard errors as the bake passes them, gives the stitched bake's
    bytes."""
    from lightbake.core.colour import LUMINANCE
    r, _ = curved
    found = seams.live(seams.find(r.scene, r.atlas), r.lightmaps.coverage, r.atlas, r.texels)
    se_images = lightmap.images(r.texels, r.atlas, r.gathered.std_error)[0]
    again = seams.stitch(unstitched.lightmaps.images, r.lightmaps.coverage, found, r.atlas, std_error=se_images)
    assert all(np.array_equal(a, b) for a, b in zip(again, r.lightmaps.images))
    tx = r.texels
    rows = np.flatnonzero(tx.shown)

    def at_texels(images):
        return np.stack([images[a][y, x] for a, y, x in zip(tx.atlas[rows], tx.y[rows], tx.x[rows])]).astype(np.float64)
    before, after = at_texels(unstitched.lightmaps.images), at_texels(r.lightmaps.images)
    change = (after - before) @ LUMINANCE
    se = r.gathered.std_error[rows].astype(np.float64) @ LUMINANCE
    moved = np.abs(change) > 1e-6 * np.abs(before @ LUMINANCE).max()
    assert moved.sum() > 1000  # the texels under the seams
    z = np.abs(change[moved]) / np.maximum(se[moved], 1e-30)
    # The stitch clamps each channel's move at exactly 3 se (BOUND), so many texels sit on the
    # bound: stored as float32 (the image and the se images the stitch reads), a move of 3 se reads
    # back as up to 3 (1 + 1e-6) at the relative se of 1e-3 or more these texels have (median 4%).
    within = z <= 3 * (1 + 1e-5)
    assert within.mean() >= 0.99, (f"{within.mean():.4f} of {moved.sum()} changed texels within 3 standard errors; "
                                     f"99th percentile {np.percentile(z, 99):.2f}, largest {z.max():.2f}")


def test_stitch_makes_two_charts_agree_and_leaves_the_rest(tmp_path):
    """Two quads sharing an edge, each its own chart: one lightmap of 1 on the left quad and 3 on
    the right. After stitching the two sides agree along the edge (the step is small against the
    3 to 1 jump), and texels three or more from the edge are untouched."""
    def build(doc, blob):
        m = gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
        analytic.add_quad(doc, blob, "left", [[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]], m)
        analytic.add_quad(doc, blob, "right", [[1, 0, 0], [2, 0, 0], [2, 0, -1], [1, 0, -1]], m)
    p = analytic.write(build, tmp_path / "two.glb")
    scene = load.load(p)
    atlas = unwrap.unwrap(scene, Settings(resolution=64))
    found = seams.find(scene, atlas)
    assert found.edges == 1
    w, h = atlas.sizes[0]
    img = np.zeros((h, w, 3), np.float32)
    cov = np.zeros((h, w), bool)
    for tri_rows, value in ((np.flatnonzero(scene.instance == 0), 1.0), (np.flatnonzero(scene.instance == 1), 3.0)):
        uv = atlas.uv[tri_rows].reshape(-1, 2) * [w, h]
        x0, y0 = np.floor(uv.min(0)).astype(int)
        x1, y1 = np.ceil(uv.max(0)).astype(int)
        img[y0:y1, x0:x1] = value
        cov[y0:y1, x0:x1] = True
    before = seams.measure([img], found, atlas, [cov])
    out = seams.stitch([img], [cov], found, atlas)
    after = seams.measure(out, found, atlas, [cov])
    assert before["mean_step"] > 0.5 and after["mean_step"] < 0.05
    far = cov.copy()
    for uv in (found.uv_a, found.uv_b):
        for x, y in np.floor(uv * [w, h]).astype(int):
            far[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4] = False
    assert far.any() and np.array_equal(out[0][far], img[far])


def test_hard_edges_and_a_sheet_s_two_faces_are_not_seams(tmp_path):
    """A cube's edges (its normals turn 90 degrees) are not stitched, nor is a double-sided
    sheet's front with its back copy; the copies' own seams pair among themselves."""
    from lightbake.fixtures import make_materials as mm
    cube = load.load(mm.closed_box(tmp_path / "box.glb"))
    assert seams.find(cube, unwrap.unwrap(cube, Settings(resolution=64))).edges == 0
    r = bake(CURVED, tmp_path / "c.glb", Settings(quality="draft", resolution=64))
    found = seams.find(r.scene, r.atlas)
    back = np.array([n.endswith("(back)") for n in r.scene.instances.names])
    a, b = back[r.scene.instance[found.triangle_a]], back[r.scene.instance[found.triangle_b]]
    assert (a == b).all() and a.any() and (~a).any()

"""Stage patches: every texel in one patch, areas, and the hit-to-patch lookup."""

import numpy as np
import stages

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.stages import patches, unwrap


def test_each_texel_in_exactly_one_patch_of_its_chart():
    r = stages.run(fixtures.CORNELL_BOX, Settings(resolution=128, patch_texels=4))
    tp = r.patches.texel_patch
    assert len(tp) == len(r.texels) and tp.min() == 0 and tp.max() == len(r.patches) - 1
    assert (r.patches.chart[tp] == r.texels.chart).all()
    # A patch spans at most patch_texels x patch_texels texels.
    for axis in (r.texels.x, r.texels.y):
        span = np.zeros(len(r.patches), np.int64)
        np.maximum.at(span, tp, axis)
        lo = np.full(len(r.patches), 1 << 30)
        np.minimum.at(lo, tp, axis)
        assert (span - lo).max() < 4
    np.testing.assert_allclose(r.patches.area.sum(), r.scene.areas.sum(), rtol=1e-12)


def test_with_nets_no_patch_spans_a_joined_crease(monkeypatch):
    """With nets (unwrap.NETS), the Cornell box's charts are joined across its 90-degree creases;
    patches keep to the pieces (Atlas.patch_group). Every patch's texels lie in one piece, and no
    texel's face is over 30 degrees from its patch's normal (the box's faces are flat and meet at
    90 degrees: measured 0 of 820 patches; keyed by the nets' charts, 5 of 820 did)."""
    monkeypatch.setattr(unwrap, "NETS", True)
    r = stages.run(fixtures.CORNELL_BOX, Settings(resolution=128))
    assert len(np.unique(r.atlas.chart)) < len(np.unique(r.atlas.patch_group))  # some charts were joined
    tp = r.patches.texel_patch
    piece = r.atlas.patch_group[r.texels.triangle]
    assert len(np.unique(np.stack([tp, piece], 1), axis=0)) == len(r.patches)
    face = r.scene.geometric_normals[r.texels.triangle].astype(np.float64)
    assert ((face * r.patches.normal[tp]).sum(1) >= np.cos(np.radians(30))).all()


def test_hit_lookup_finds_the_patch_of_the_texel_under_the_hit():
    r = stages.run(fixtures.CORNELL_BOX, Settings(resolution=128))
    tx = r.texels
    rng = np.random.default_rng(0)
    # Not the ceiling: its light hangs 1 mm below it, in the way of a ray cast back at it. Nor the
    # blocks' bottoms, which lie on the floor: a ray from under them meets the floor's back, in the
    # same plane (a tie Embree may break either way).
    ceiling = r.scene.instances.names.index("mesh 'Ceiling' primitive 0 (node 'Ceiling')")
    facing_down = r.scene.geometric_normals[tx.triangle][:, 1] < -0.5
    pool = np.flatnonzero(tx.valid & (r.scene.instance[tx.triangle] != ceiling) & ~facing_down)
    rows = rng.choice(pool, 500, replace=False)
    tri = tx.sample_triangle[rows, 0]
    ok = tri >= 0
    rows, tri = rows[ok], tri[ok]
    # Cast a ray straight at each texel's first sample and look up the patch of the hit.
    p = tx.sample_position[rows, 0]
    n = r.scene.geometric_normals[tri].astype(np.float64)
    hit_tri, u, v, _, front = r.tracer.intersect(p + n * 1e-4, -n)
    found = patches.patch_of_hits(r.patches, tx, r.atlas, hit_tri, u, v)
    assert (front & (hit_tri == tri)).mean() > 0.99
    same = hit_tri == tri
    assert (found[same] == r.patches.texel_patch[rows[same]]).mean() > 0.99

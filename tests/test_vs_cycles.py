"""The Cornell box against Cycles: each surface's mean as bright as Cycles bakes it.

tests/reference/cornell_cycles.json holds Cycles' per-surface means (made by
`python tests/cycles_refs.py --samples 1024 --resolution 256`, two 9-minute Cycles bakes here, which says
how); this bakes the box with lightbake's defaults at the same resolution and compares the same
means, measured the same way (cycles_refs.surface_means: interior texels, area-weighted)."""

import json

import cycles_refs
import pytest

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.run.bake import bake


@pytest.fixture(scope="module")
def reference():
    return json.loads(cycles_refs.REFERENCE.read_text())


def test_every_surface_of_the_cornell_box_is_as_bright_as_in_cycles(tmp_path, reference):
    """Per surface (floor, ceiling, three walls, the lamp, two blocks), lightbake's mean E/pi
    over Cycles' within 1.5%. Measured 0.994 (the short block) to 1.007 (the floor) with seeds 0
    and 1, as docs/benchmarks.md gives. The tolerance: the Monte Carlo error of a surface's mean
    is far under it on both sides (lightbake: a mean over thousands of texels a few % noisy each,
    under 0.1%, the two seeds within 0.25% of each other; Cycles: the stored standard error, two
    seeds of 1024 samples, under 0.03%, checked below), so 1.5% is what is left for the method's
    bias (constant-radiosity patches near contact edges, a texel's footprint against Cycles'
    point: the floor's +0.7%) with twice its measured size. A light level off by a unit
    convention, a lost bounce (about a quarter of these walls' light), a wrong albedo or the
    lamp's light leaking behind it is far outside it. (At --resolution 128 the ceiling was 5.7%
    over Cycles while its texels behind the lamp, 1 mm under it, were not marked as in a gap and
    got the open ceiling's light; since stages/texels.py's fix they are, and the ceiling is 1.0069
    at 128, every surface 0.991 to 1.010; at 256 0.994 to 1.003: docs/benchmarks.md.)"""
    # the reference was baked into the layout of xatlas's packing: a surface's mean is over its
    # interior texels, which weigh its faces by that layout (the tall block's bright top by 5%
    # less in the footprints' layout, 0.985 of Cycles there with every face's own mean within 0.6%)
    res = bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", Settings(resolution=reference["atlas_resolution"],
                                                                  packing="xatlas"))
    ours = cycles_refs.surface_means(res, res.gathered.value)
    theirs, se = reference["means"], reference["standard_error"]
    assert set(ours) == set(theirs)
    assert max(se[n] / theirs[n] for n in theirs) < 0.003  # the reference is converged enough to test 1.5%
    ratio = {n: ours[n] / theirs[n] for n in theirs}
    assert all(abs(r - 1) <= 0.015 for r in ratio.values()), ratio

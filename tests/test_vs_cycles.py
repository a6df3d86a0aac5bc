"""The Cornell box against Cycles: each surface's mean as bright as Cycles bakes it.

tests/reference/cornell_cycles.json holds Cycles' per-surface means (made by
`python tests/cycles_refs.py --samples 2048`, which says how); this bakes the box with lightbake's
defaults and compares the same means, measured the same way (cycles_refs.surface_means)."""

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
    """Per surface (floor, ceiling, three walls, the lamp, two blocks), lightbake's area-weighted
    mean E/pi over Cycles' within 1.5%. The tolerance: docs/benchmarks.md measures 0.994 to 1.007
    at --resolution 256, over interior texels; the Monte Carlo error of a surface's mean is far
    under that on both sides (lightbake: a mean over hundreds of texels, each a few % noisy, so
    0.1-0.3%; Cycles: the stored standard error, two seeds of 2048 samples, below 0.1%: checked
    here too), so 1.5% is what is left for the method's bias (constant-radiosity patches near
    contact edges, a texel's footprint against Cycles' point) and the atlas's edge texels; a light
    level off by a unit convention, a lost bounce (about 25% on these walls) or a wrong albedo
    is far outside it."""
    res = bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", Settings(resolution=reference["atlas_resolution"]))
    ours = cycles_refs.surface_means(res, res.gathered.value)
    theirs, se = reference["means"], reference["standard_error"]
    assert set(ours) == set(theirs)
    assert max(se[n] / theirs[n] for n in theirs) < 0.003  # the reference is converged enough to test 1.5%
    ratio = {n: ours[n] / theirs[n] for n in theirs}
    assert all(abs(r - 1) <= 0.015 for r in ratio.values()), ratio

"""Property tests on random small scenes (hypothesis): energy balance, radiosity at least the
emission, a finite non-negative lightmap. (Translation and rotation invariance on random scenes:
not yet; tests/test_stability.py checks scale and offset invariance on the Cornell box.)"""

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from baker.bake import bake
from baker.settings import Settings

import scenes

coord = st.floats(-1.0, 1.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)
normal = vec.filter(lambda v: np.linalg.norm(v) > 0.2)
quad = st.tuples(vec, normal, st.floats(0.3, 1.5), st.floats(0.0, 0.9))
scene_st = st.tuples(st.lists(quad, min_size=2, max_size=5), st.integers(0, 4),
                     st.one_of(st.none(), st.tuples(vec, st.floats(0.5, 20.0))))
# Medium, so that texels gather (their standard error then covers the indirect light); small.
SETTINGS = Settings(quality="medium", resolution=24, ff_rays=256, gather_rays=32, emitter_samples=8, denoise=False)
# derandomize: the same examples every run, so CI cannot fail by chance; random seeds still find
# cases worth a look (python -m pytest tests/test_properties.py --hypothesis-seed=N).
PROPS = settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _bake(spec, tmp, **transform):
    quads, emitter, light = spec
    p = scenes.random_quads(tmp / "s.glb", quads, emitter % len(quads), light)
    if transform:
        p = scenes.transformed(p, tmp / "t.glb", **transform)
    return bake(p, tmp / "o.glb", SETTINGS)


@PROPS
@given(scene_st)
def test_energy_balance_radiosity_and_lightmap(spec):
    with tempfile.TemporaryDirectory() as d:
        r = _bake(spec, Path(d))
    pt, sol, ff = r.patches, r.solution, r.form_factors
    B = sol.radiosity[:, 0]
    assert np.isfinite(r.gathered.value).all() and (r.gathered.value >= 0).all()
    assert (B >= pt.emission[:, 0] - 1e-12).all()  # radiosity is at least the emission
    if ff.method == "none":
        return
    # The patches' balance: direct light arriving (from emitters and lights, by next-event
    # estimation) = light absorbed + reflected light that leaves on rays meeting no patch front.
    # R = B - Le is what the solver carries; its Monte Carlo error is F's, from each patch's ray
    # variance Var((F R)_i) = (F R^2 - (F R)^2)_i / N and the binomial escape fraction.
    from baker.gather import patch_average
    F = ff.matrix.astype(np.float64)
    A, rho = pt.area, pt.albedo[:, 0]
    R = B - pt.emission[:, 0]
    assert (R >= -1e-12).all()
    D = patch_average(pt, r.texels, r.gathered.direct)[:, 0]
    FR = F @ R
    arriving = np.pi * A @ D
    absorbed = np.pi * (A * (1 - rho)) @ (D + FR)
    escaped = np.pi * (A * R) @ (1 - ff.row_sums)
    n = ff.rays / max(len(A), 1)
    var = np.maximum(F @ (R * R) - FR * FR, 0) / n
    sigma = np.pi * np.sqrt(((A * (1 - rho)) ** 2 * var).sum() + ((A * R) ** 2 * ff.row_sums * (1 - ff.row_sums) / n).sum())
    # Plus the solver's own stated error: R is solved to a relative bound sol.error_bound.
    assert abs(arriving - absorbed - escaped) <= 5 * sigma + 2 * sol.error_bound * arriving + 1e-12

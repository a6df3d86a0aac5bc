"""Property tests on small scenes of quads (hypothesis): energy balance, radiosity at least the
emission, a finite non-negative lightmap, and the same lightmap when the scene is translated
(to rounding) or rotated (within the Monte Carlo and discretisation errors).

What runs by default: fixed, lit scenes (`@example`s: an emissive quad (Le = 5) that faces the
others, a point light in most, every albedo above 0, so that every stage, form factors and the
solve included, has light to carry), and only those: hypothesis's own draws depend on the
modules the process imported before (Hypothesis 6.177 mixes the literal constants of every local
module it has seen into its draws, derandomized or not) and so on the tests' order. To explore
random scenes (the strategies below; a failure found there becomes an `@example`):

    LIGHTBAKE_PROPERTY_EXAMPLES=50 python -m pytest tests/test_properties.py [--hypothesis-seed=N]
"""

import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake

coord = st.floats(-1.0, 1.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)
normal = vec.filter(lambda v: np.linalg.norm(v) > 0.2)
quad = st.tuples(vec, normal, st.floats(0.3, 1.5), st.floats(0.0, 0.9))
scene_st = st.tuples(st.lists(quad, min_size=2, max_size=5), st.integers(0, 4),
                     st.one_of(st.none(), st.tuples(vec, st.floats(0.5, 20.0))))
# Medium, so that texels gather (their standard error then covers the indirect light); small
# (34: about the density xatlas alone gave for 24, before atlases were held to N a side).
SETTINGS = Settings(quality="medium", resolution=34, ff_rays=256, gather_rays=32, emitter_samples=8, denoise=False)
EXPLORE = int(os.environ.get("LIGHTBAKE_PROPERTY_EXAMPLES", "0"))
PROPS = settings(max_examples=max(EXPLORE, 1), deadline=None, database=None,
                 phases=[Phase.explicit] + ([Phase.generate] if EXPLORE else []),
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# The fixed scenes: (quads, emitter, light), a quad (centre, normal, size, albedo). Their quads'
# circumscribed spheres do not meet (`_apart`), and the point light is clear of every quad
# (`_light_clear_of_quads`), so they serve every property below.
FACING = ([((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.0, 0.5), ((0.0, 1.5, 0.0), (0.0, -1.0, 0.0), 1.0, 0.7)], 1, None)
ROOM_CORNER = ([((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.5, 0.8), ((1.8, 1.0, 0.0), (-1.0, 0.0, 0.0), 1.2, 0.6),
                ((0.0, 2.2, 0.0), (0.0, -1.0, 0.0), 1.0, 0.3)], 2, ((0.3, 1.0, 0.2), 5.0))
TILTED_RING = ([((-1.5, 0.0, 0.0), (1.0, 0.3, 0.0), 1.0, 0.9), ((1.5, 0.0, 0.0), (-1.0, 0.2, 0.1), 1.0, 0.5),
                ((0.0, 0.0, 1.6), (0.0, 0.1, -1.0), 0.8, 0.7), ((0.0, 0.0, -1.6), (0.2, 0.0, 1.0), 1.2, 0.2)],
               0, ((0.0, 0.5, 0.0), 10.0))
LIT_SCENES = (FACING, ROOM_CORNER, TILTED_RING)


def _lit_examples(test):
    for spec in LIT_SCENES:
        test = example(spec)(test)
    return test


def _bake(spec, tmp, **transform):
    quads, emitter, light = spec
    p = analytic.random_quads(tmp / "s.glb", quads, emitter % len(quads), light)
    if transform:
        p = analytic.transformed(p, tmp / "t.glb", **transform)
    return bake(p, tmp / "o.glb", SETTINGS)


@PROPS
@given(scene_st)
@_lit_examples
def test_radiosity_is_at_least_the_emission_and_the_lightmap_finite(spec):
    with tempfile.TemporaryDirectory() as d:
        r = _bake(spec, Path(d))
    B = r.solution.radiosity[:, 0]
    assert np.isfinite(r.gathered.value).all() and (r.gathered.value >= 0).all()
    assert (B >= r.patches.emission[:, 0] - 1e-12).all()


@PROPS
@given(st.deferred(lambda: apart_scene_st.filter(_apart)))
@_lit_examples
def test_energy_balance_radiosity_and_lightmap(spec):
    """On quads that do not cut each other. Where they do (hypothesis: three quads through one
    point), texels along the cut straddle both sides and the balance is off by about 1%, a
    discretisation error that the form factors' Monte Carlo error below does not cover."""
    with tempfile.TemporaryDirectory() as d:
        r = _bake(spec, Path(d))
    pt, sol, ff = r.patches, r.solution, r.form_factors
    B = sol.radiosity[:, 0]
    assert np.isfinite(r.gathered.value).all() and (r.gathered.value >= 0).all()
    assert (B >= pt.emission[:, 0] - 1e-12).all()  # radiosity is at least the emission
    if spec in LIT_SCENES:  # the fixed scenes have light to carry: the balance below is tested, not skipped
        assert ff.method != "none" and sol.source[:, 0].sum() > 0 and (pt.albedo[:, 0] > 0).all()
    if ff.method == "none":  # a drawn scene with no bounce (every albedo 0): nothing to balance
        return
    # The patches' balance: direct light arriving (from emitters and lights, by next-event
    # estimation) = light absorbed + reflected light that leaves on rays meeting no patch front.
    # R = B - Le is what the solver carries; its Monte Carlo error is F's, from each patch's ray
    # variance Var((F R)_i) = (F R^2 - (F R)^2)_i / N and the binomial escape fraction.
    # D is the direct light the solver was given (its source, albedo x direct, over the albedo):
    # adaptive sampling refines the texels' direct light after the solve (the lightmap's), which
    # then differs from it by its Monte Carlo error (6% on a patch, found by hypothesis).
    from lightbake.stages.gather import patch_average
    F = ff.matrix.astype(np.float64)
    A, rho = pt.area, pt.albedo[:, 0]
    R = B - pt.emission[:, 0]
    assert (R >= -1e-12).all()
    D = patch_average(pt, r.texels, r.gathered.direct)[:, 0]
    lit = rho > 0  # where the albedo is 0 the direct light is absorbed whatever it is: D cancels
    D[lit] = sol.source[lit, 0] / rho[lit]
    FR = F @ R
    arriving = np.pi * A @ D
    absorbed = np.pi * (A * (1 - rho)) @ (D + FR)
    escaped = np.pi * (A * R) @ (1 - ff.row_sums)
    n = ff.rays / max(len(A), 1)
    var = np.maximum(F @ (R * R) - FR * FR, 0) / n
    sigma = np.pi * np.sqrt(((A * (1 - rho)) ** 2 * var).sum() + ((A * R) ** 2 * ff.row_sums * (1 - ff.row_sums) / n).sum())
    # Plus the solver's own stated error: R is solved to a relative bound sol.error_bound. The
    # discretisation does not enter: this is the balance of the discrete system itself (patches,
    # F, the source), which holds exactly but for F's sampling and the solver's stopping. 5 sigma
    # (a normal error passes it but once in 1.7 million) is fixed in advance, not fitted: on the
    # fixed scenes the residual is 0.2-0.5 sigma (0.002 to 0.012 of 1.7 to 15 W arriving).
    assert abs(arriving - absorbed - escaped) <= 5 * sigma + 2 * sol.error_bound * arriving + 1e-12


def _per_instance(r):
    """Area-weighted mean lightmap value of each instance (quad), its gather standard error and
    the mean of its indirect part."""
    tx, inst_of = r.texels, r.scene.instances
    inst = np.searchsorted(inst_of.first_triangle, tx.triangle, side="right") - 1
    n = len(inst_of)
    a = tx.area * tx.valid
    A = np.maximum(np.bincount(inst, a, n), 1e-300)
    mean = np.bincount(inst, a * r.gathered.value[:, 0], n) / A
    se = np.sqrt(np.bincount(inst, (a * r.gathered.std_error[:, 0]) ** 2, n)) / A
    indirect = np.bincount(inst, a * r.gathered.indirect[:, 0], n) / A
    return mean, se, indirect


def _light_clear_of_quads(spec, clearance=0.1):
    """The point light (if any) is at least `clearance` from every quad. Closer, its irradiance
    peaks as 1/d^2 within a texel and no resolution resolves it: neither a rotated bake nor the
    resolution-doubling estimate of the discretisation error means anything there. Nor is it
    in (or within half the clearance of) a quad's plane: the light grazes it, its irradiance is
    rounding noise (hypothesis found 6e-10 against 0)."""
    quads, _, light = spec
    if light is None:
        return True
    p = np.asarray(light[0], float)
    for c, n, size, _ in quads:
        n = np.asarray(n, float) / np.linalg.norm(n)
        d = p - np.asarray(c, float)
        h = abs(d @ n)
        r = max(np.linalg.norm(d - (d @ n) * n) - size / np.sqrt(2), 0.0)  # beyond the square's circumcircle
        if np.hypot(h, r) < clearance or h < clearance / 2:  # near, or grazing its plane
            return False
    return True


def _apart(spec):
    """No two quads' circumscribed spheres meet, so no quad cuts another. Where one does, texels
    along the cut straddle both sides and the mean changes by a texel's share with the grid, a
    discretisation error that doubling the resolution does not estimate (found by hypothesis:
    three quads through one point, lit by a point light, rotated 180 degrees)."""
    quads = spec[0]
    for i in range(len(quads)):
        for j in range(i):
            gap = np.linalg.norm(np.subtract(quads[i][0], quads[j][0]))
            if gap <= (quads[i][2] + quads[j][2]) / np.sqrt(2):
                return False
    return True


apart_quad = st.tuples(st.tuples(*[st.floats(-3.0, 3.0)] * 3), normal, st.floats(0.3, 1.5), st.floats(0.0, 0.9))
apart_scene_st = st.tuples(st.lists(apart_quad, min_size=2, max_size=4), st.integers(0, 4),
                           st.one_of(st.none(), st.tuples(st.tuples(*[st.floats(-3.0, 3.0)] * 3), st.floats(0.5, 20.0))))


@PROPS
@given(apart_scene_st.filter(_apart).filter(_light_clear_of_quads),
       st.tuples(coord, coord, coord, coord).filter(lambda q: np.linalg.norm(q) > 0.1),
       st.tuples(*[st.floats(-50.0, 50.0)] * 3))
@example(spec=([((1.0, -1.0, 0.0), (-1.0, 0.0, 0.0), 1.0, 0.0), ((0.0, 2.0, 0.0), (0.0, 1.0, 0.0), 1.25, 0.0),
                ((0.5, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.5, 0.0), ((2.0, 0.0, 1.0), (0.0, 0.0, 1.0), 1.0, 0.0)],
               0, ((0.0, 0.0, 0.0), 1.0)),
         quaternion=(0.0, 0.0, 1.0, 0.5), translation=(0.0, 0.0, 0.0))
@example(spec=ROOM_CORNER, quaternion=(0.3, -0.5, 0.2, 0.8), translation=(3.0, -2.0, 7.0))
@example(spec=TILTED_RING, quaternion=(0.9, 0.1, -0.4, 0.2), translation=(-10.0, 4.0, 0.5))
def test_translation_and_rotation_leave_the_lightmap_unchanged(spec, quaternion, translation):
    import dataclasses
    q = np.asarray(quaternion) / np.linalg.norm(quaternion)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        m, se, ind = _per_instance(_bake(spec, d))
        # Translation: the tracer recentres in float64 and the unwrap sees normalised input, so a
        # moved scene bakes the same texels with the same rays: equal up to rounding.
        mt, _, _ = _per_instance(_bake(spec, d, translation=translation))
        assert np.allclose(mt, m, rtol=1e-9, atol=1e-9 * (max(m.max(), mt.max()) + 5.0 + (spec[2][1] if spec[2] else 0.0)))
        # Rotation: the charts, texel grid and ray directions all change, so the per-quad means
        # agree within their errors: 4 sigma of the gather (texels' standard errors), of the form
        # factors (a patch row of N rays has binomial error at most 0.5 / sqrt(N), carried by
        # the indirect part), plus twice each orientation's own discretisation error, estimated
        # as the change of its mean when the atlas resolution doubles (each grid meets the quads
        # at its own angle: one orientation's estimate does not bound the other's; hypothesis
        # found a quad 0.5 m from a point light, 0.58% apart, where the unrotated estimate alone
        # allowed 0.54%).
        mr, ser, indr = _per_instance(_bake(spec, d, rotation=q, translation=translation))
        fine = dataclasses.replace(SETTINGS, resolution=2 * SETTINGS.resolution)
        quads, emitter, light = spec
        p = analytic.random_quads(d / "fine.glb", quads, emitter % len(quads), light)
        m2, _, _ = _per_instance(bake(p, d / "fine_out.glb", fine))
        pr = analytic.transformed(p, d / "fine_t.glb", rotation=q, translation=translation)
        mr2, _, _ = _per_instance(bake(pr, d / "fine_t_out.glb", fine))
    ff_sigma = 0.5 / np.sqrt(SETTINGS.ff_rays) * np.maximum(ind, indr)
    # A floor of a thousandth of the brightest quad: below the 8-bit lightmap's step (1/255 of
    # its range), where grazing light (a point light in a quad's plane) is rounding noise.
    floor = 1e-3 * max(m.max(), mr.max()) + 1e-9 * (5.0 + (spec[2][1] if spec[2] else 0.0))
    tolerance = 4 * (np.sqrt(se ** 2 + ser ** 2) + ff_sigma) + 2 * (np.abs(m - m2) + np.abs(mr - mr2)) + floor
    assert (np.abs(mr - m) <= tolerance).all(), (m, mr, tolerance)

"""Stage form factors against Howell's catalogue, reciprocity and closed-box row sums.

Tolerances: a Monte Carlo estimate from N rays of a configuration factor F has standard deviation
sigma = sqrt(F (1 - F) / N) (stratification only lowers it); estimates must lie within 3 sigma.
The hemicube is a quadrature with random rotation and origins: its error is held to the same
3 sigma of the equivalent ray count.
"""

import numpy as np
import pytest
import stages

from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.stages.formfactors import hemicube_directions

RAYS = 256


def _square_factors(tmp_path, config, distance, method):
    p = analytic.two_squares(tmp_path / f"{config}{distance}.glb", config, distance)
    r = stages.run(p, Settings(resolution=128), ff_rays=RAYS, method=method)
    inst = r.patch_instance()
    F = r.ff.matrix.astype(np.float64).tocsr()
    A = r.patches.area
    one, two = inst == 0, inst == 1
    F12 = A[one] @ np.asarray(F[one][:, two].sum(1)).ravel() / A[one].sum()
    F21 = A[two] @ np.asarray(F[two][:, one].sum(1)).ravel() / A[two].sum()
    rays_per_patch = r.ff.rays / len(A)
    return F12, F21, A[one].sum(), A[two].sum(), one.sum() * rays_per_patch, two.sum() * rays_per_patch


CASES = [("parallel", 1.0, analytic.parallel_rectangles(1, 1, 1)),
         ("parallel", 0.5, analytic.parallel_rectangles(1, 1, 0.5)),
         ("parallel", 2.0, analytic.parallel_rectangles(1, 1, 2)),
         ("perpendicular", 1.0, analytic.perpendicular_rectangles(1, 1, 1))]


def test_catalogue_values_reproduced():
    # The closed forms in tests/analytic.py against the table in shared/docs/references.md.
    assert analytic.parallel_rectangles(1, 1, 1) == pytest.approx(0.19982, abs=1e-5)
    assert analytic.parallel_rectangles(1, 1, 0.5) == pytest.approx(0.41525, abs=1e-5)
    assert analytic.parallel_rectangles(1, 1, 2) == pytest.approx(0.06859, abs=1e-5)
    assert analytic.perpendicular_rectangles(1, 1, 1) == pytest.approx(0.20004, abs=1e-5)
    assert analytic.perpendicular_rectangles(1, 1, 2) == pytest.approx(0.23285, abs=1e-5)


@pytest.mark.parametrize("method", ["montecarlo", "hemicube"])
@pytest.mark.parametrize("config,distance,ref", CASES)
def test_square_form_factors_within_three_sigma(tmp_path, method, config, distance, ref):
    F12, F21, A1, A2, n1, n2 = _square_factors(tmp_path, config, distance, method)
    s1 = np.sqrt(ref * (1 - ref) / n1)
    s2 = np.sqrt(ref * (1 - ref) / n2)
    assert abs(F12 - ref) < 3 * s1, (F12, ref, s1)
    # Reciprocity A1 F12 = A2 F21 (both unit squares): the two estimates are independent.
    assert abs(A1 * F12 - A2 * F21) < 3 * np.hypot(A1 * s1, A2 * s2)


@pytest.mark.parametrize("method", ["montecarlo", "hemicube"])
def test_closed_box_rows_sum_to_one(tmp_path, method):
    p = analytic.closed_box(tmp_path / "box.glb", 0.5, 1.0)
    r = stages.run(p, Settings(resolution=64), ff_rays=64, method=method)
    # Every ray from inside a closed box meets a wall's front: energy is conserved exactly.
    np.testing.assert_allclose(r.ff.row_sums, 1.0, atol=1e-6)
    assert r.ff.matrix.dtype == np.float32 and r.ff.matrix.indices.dtype == np.int32


def test_hemicube_delta_form_factors():
    d, w = hemicube_directions(16)
    assert len(d) == 3 * 16 * 16
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert (d[:, 2] > 0).all() and w.sum() == pytest.approx(1.0)
    # The cosine-weighted mean of n.z over the hemisphere is 2/3; the delta weights reproduce it.
    assert (w * d[:, 2]).sum() == pytest.approx(2 / 3, rel=2e-3)

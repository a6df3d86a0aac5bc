"""Stage solve: against a dense float64 solve, and the stiff white furnace."""

import numpy as np
import pytest
import scipy.sparse as sp
import stages

from lightbake import fixtures
from lightbake.core.data import FormFactors
from lightbake.core.settings import Settings
from lightbake.stages import solve


def _random_system(q, rho_max, seed, closed=False):
    rng = np.random.default_rng(seed)
    F = rng.random((q, q)) * (rng.random((q, q)) < 0.2)
    np.fill_diagonal(F, 0)
    F /= F.sum(1, keepdims=True) * (1.0 if closed else rng.uniform(1.0, 1.5, (q, 1)))
    rho = rng.uniform(0.2, rho_max, (q, 3))
    E = np.where(rng.random((q, 3)) < 0.1, rng.random((q, 3)) * 10, 0.0)
    E[0] = 1.0
    m = sp.csr_matrix(F.astype(np.float32))
    ff = FormFactors(matrix=m, row_sums=np.asarray(m.astype(np.float64).sum(1)).ravel(), rays=0, method="test")
    return ff, m.toarray().astype(np.float64), rho, E, rng.uniform(0.5, 2, q)


@pytest.mark.parametrize("rho_max,closed", [(0.8, False), (0.99, False), (0.999, True)])
def test_sparse_solver_matches_dense_float64(rho_max, closed):
    ff, F, rho, E, area = _random_system(300, rho_max, seed=int(rho_max * 1000), closed=closed)
    tol = 1e-6
    sol = solve.solve(ff, rho, E, area, tol)
    ref = solve.dense_reference(F, rho, E)
    err = np.abs(sol.radiosity - ref).max() / np.abs(ref).max()
    assert sol.error_bound < tol
    assert err <= sol.error_bound  # the bound is a bound
    assert sol.history[-1]["residual"] < sol.history[0]["residual"]


def test_solver_on_real_form_factors_matches_dense():
    r = stages.run(fixtures.CORNELL_BOX, Settings(resolution=64, patch_texels=8), ff_rays=128)
    rho = r.patches.albedo
    E = rho * 0 + r.patches.emission
    sol = solve.solve(r.ff, rho, E, r.patches.area, 1e-7)
    ref = solve.dense_reference(r.ff.matrix.toarray().astype(np.float64), rho, E)
    assert np.abs(sol.radiosity - ref).max() / np.abs(ref).max() < 1e-7


def test_history_is_monotone_in_time_and_records_unshot_power():
    ff, F, rho, E, area = _random_system(200, 0.9, seed=5)
    sol = solve.solve(ff, rho, E, area, 1e-8)
    t = [h["seconds"] for h in sol.history]
    assert t == sorted(t) and len(t) > 2
    assert sol.history[0]["unshot"] == pytest.approx(1.0)
    assert sol.history[-1]["unshot"] < 1e-6


def test_no_emission_gives_zero_without_iterating():
    ff, F, rho, E, area = _random_system(50, 0.9, seed=1)
    sol = solve.solve(ff, rho, np.zeros_like(E), area, 1e-6)
    assert not sol.radiosity.any() and sol.iterations == 0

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


@pytest.mark.parametrize("rho", [0.5, 0.99])
def test_propagated_probes_have_the_dense_propagated_variance(rho):
    """solve.propagated_probes against the slow, obviously right reference on a small system:
    the error of R = (I - rho F)^-1 s for independent source errors of standard deviations sigma
    has variance diag(G diag(sigma^2) G^T), G dense. With 800 probes the probes' mean square
    estimates it with relative standard deviation sqrt(2 / 800) = 5% a patch: 5 of them, 25%,
    plus GMRES' 1e-3 (a probe sized by (I - rho F)^-1 of the wrong sigma, or with a missing term,
    is off by far more at rho 0.99, where the slow mode multiplies it by 100).
    sigma_i = rho_i sqrt(source_variance_i + var_f_i), var_f_i the form-factor row's multinomial
    variance of (F R)_i over ff_rays rays."""
    from lightbake.core.colour import LUMINANCE
    rng = np.random.default_rng(5)
    q, rays = 40, 256
    F = rng.random((q, q)) * (rng.random((q, q)) < 0.3)
    np.fill_diagonal(F, 0.0)
    F /= F.sum(1, keepdims=True)  # a closed room: rows of 1
    m = sp.csr_matrix(F.astype(np.float32))
    ff = FormFactors(matrix=m, row_sums=np.asarray(m.astype(np.float64).sum(1)).ravel(), rays=q * rays, method="test")
    albedo = np.full((q, 3), rho)
    reflected = rng.random((q, 3)) + 1.0
    source_variance = rng.random(q) * 1e-2
    X, var_f = solve.propagated_probes(ff, albedo, source_variance, reflected, rays, rng, probes=800)
    Fd = m.toarray().astype(np.float64)
    R = reflected @ LUMINANCE
    np.testing.assert_allclose(var_f, (Fd @ R ** 2 - (Fd @ R) ** 2) / rays, rtol=1e-9, atol=1e-15)
    sigma = rho * np.sqrt(source_variance + var_f)
    G = np.linalg.inv(np.eye(q) - rho * Fd)
    exact = (G ** 2) @ sigma ** 2
    np.testing.assert_allclose((X ** 2).mean(0), exact, rtol=0.25)


def test_rooms_that_exchange_no_light_are_each_solved_to_their_own_tolerance():
    """Two systems with no form factor between them, one's source 10^6 times the other's: each
    room's error within the tolerance of its own radiosity (one bound over both let the dim room
    stop at the bright room's scale: its error up to 10 times its light at tolerance 1e-5)."""
    a, Fa, rho_a, Ea, area_a = _random_system(150, 0.9, seed=11)
    b, Fb, rho_b, Eb, area_b = _random_system(120, 0.9, seed=12)
    m = sp.block_diag([a.matrix, b.matrix], format="csr").astype(np.float32)
    ff = FormFactors(matrix=m, row_sums=np.concatenate([a.row_sums, b.row_sums]), rays=0, method="test")
    rho, E, area = np.vstack([rho_a, rho_b]), np.vstack([Ea * 1e6, Eb]), np.concatenate([area_a, area_b])
    tol = 1e-5
    sol = solve.solve(ff, rho, E, area, tol)
    for rows, F, r, e in ((slice(0, 150), Fa, rho_a, Ea * 1e6), (slice(150, None), Fb, rho_b, Eb)):
        ref = solve.dense_reference(F, r, e)
        assert np.abs(sol.radiosity[rows] - ref).max() / np.abs(ref).max() <= sol.error_bound < tol

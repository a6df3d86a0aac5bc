"""Stage solve: radiosity B from B = E + rho (F B), per colour channel, on the sparse F.

The orchestrator passes E = rho x (direct irradiance / pi), so that B here is the reflected
radiosity; emission is added back after the solve (direct light from emitters is estimated by
next-event estimation per texel, far less noisy than through F).

Progressive refinement (Cohen, Chen, Wallace & Greenberg 1988) in its Southwell form: the
residual r = E + rho F B - B is the unshot radiosity; each step shoots the patches holding the
most unshot power A_i |r_i| (every patch within SHOOT_FRACTION of the largest, so a step is one
sparse product over a column block, not a Python loop per patch), over-relaxed by OMEGA:
B_S += w r_S, r += rho F[:, S] (w r_S) - w r_S. Over-relaxation overshoots on purpose and leaves
negative unshot radiosity, which later steps shoot back (Feda & Purgathofer 1992).

Stopping is on an error bound, never on a count: F >= 0, so with kappa = max_i rho_i sum_j F_ij < 1,
||B - B*||_inf <= ||r||_inf / (1 - kappa), and the solver stops when that bound is below
`tolerance` times ||B||_inf. Where the system is stiff (kappa near 1: albedo near 1 in a closed
room), shooting needs O(1/(1 - kappa)) sweeps; once shooting stalls (a sweep's worth of steps
shrinks the residual by less than STALL_RATIO), or after MAX_SHOTS steps (a point light can keep
shooting a few patches at a time for hundreds of slow steps), the solver hands its
estimate to GMRES on (I - rho F) B = E, which converges in O(sqrt(1/(1 - kappa))) products.
The history records (seconds, residual, unshot) after every step: residual is
||r||_inf / ||E||_inf, unshot is sum_i A_i |r_i| / sum_i A_i E_i (luminance-weighted).
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from lightbake.core import progress
from lightbake.core.colour import LUMINANCE
from lightbake.core.data import FormFactors, Solution

log = logging.getLogger(__name__)
STAGE = "solve"
OMEGA = 1.2
SHOOT_FRACTION = 0.25
MAX_SHOTS = 64  # progressive shots at most: past the first tens, GMRES gets there faster
STALL_RATIO = 0.5
DENSE_MAX = 128  # a group of patches that exchange no light with others, at most this many: solved densely


def solve(ff: FormFactors, albedo: np.ndarray, source: np.ndarray, area: np.ndarray, tolerance: float,
          max_seconds: float = 600.0) -> Solution:
    """albedo (q, 3), source E (q, 3) (emission + reflected direct light), area (q,) m^2.

    Groups of patches that exchange no light (closed rooms: F's connected components) are solved
    as separate systems, each to `tolerance` of its own ||B||_inf: one bound over the whole scene
    let a room 10^6 times dimmer than another stop with most of its light unshot (the bound of
    the bright room's scale is 10^6 times the dim room's radiosity; tests/test_stability.py)."""
    t0 = time.perf_counter()
    q = len(area)
    lit = np.abs(np.asarray(source, np.float64)).max(1) > 0 if q else np.zeros(0, bool)
    count, label = csgraph.connected_components(ff.matrix, directed=False) if q else (0, np.zeros(0, int))
    groups = [g for g in np.unique(label[lit])] if count > 1 else []
    if len(groups) <= 1:
        return _solve_one(ff, albedo, source, area, tolerance, max_seconds, t0, quiet=False)
    E = np.asarray(source, np.float64)
    B = np.zeros_like(E)
    parts = []
    progress.tell(0.0, 1.0)
    for k, g in enumerate(groups):
        idx = np.flatnonzero(label == g)
        sub = FormFactors(matrix=ff.matrix[idx][:, idx], row_sums=ff.row_sums[idx], rays=ff.rays, method=ff.method)
        if len(idx) <= DENSE_MAX:
            part = _solve_dense(sub, np.asarray(albedo, np.float64)[idx], E[idx])
        else:
            left = max(max_seconds - (time.perf_counter() - t0), 0.0)
            part = _solve_one(sub, np.asarray(albedo)[idx], E[idx], np.asarray(area)[idx], tolerance, left,
                              time.perf_counter(), quiet=True)
        B[idx] = part.radiosity
        parts.append((float(np.abs(E[idx]).max()), part))
        progress.tell((k + 1) / len(groups), 1.0)
    main_part = max(parts, key=lambda p: p[0])[1]  # the brightest group's history stands for the solve's
    e_max = float(np.abs(E).max())
    names = {m for _, p in parts for m in p.method.split("+")}
    return Solution(radiosity=B, source=E, method="+".join(m for m in ("progressive", "gmres", "dense") if m in names),
                    iterations=sum(p.iterations for _, p in parts), history=main_part.history,
                    residual=max(p.residual * m / e_max for m, p in parts),
                    error_bound=max(p.error_bound for _, p in parts), seconds=time.perf_counter() - t0)


def _solve_dense(ff: FormFactors, albedo: np.ndarray, source: np.ndarray) -> Solution:
    """A group of at most DENSE_MAX patches solved densely (a sparse solve's setup costs more), its
    error bound from its residual as the iterative solve's."""
    t0 = time.perf_counter()
    F = ff.matrix.astype(np.float64).toarray()
    B = dense_reference(F, albedo, source)
    r = source + albedo * (F @ B) - B
    gap = max(1.0 - float((albedo * ff.row_sums[:, None]).max()), 1e-12)
    e_max = float(np.abs(source).max())
    res = float(np.abs(r).max()) / e_max
    history = [{"seconds": time.perf_counter() - t0, "residual": res, "unshot": 0.0}]
    return Solution(radiosity=B, source=source, method="dense", iterations=1, history=history, residual=res,
                    error_bound=float(np.abs(r).max()) / gap / (float(np.abs(B).max()) or e_max),
                    seconds=time.perf_counter() - t0)


def _solve_one(ff: FormFactors, albedo: np.ndarray, source: np.ndarray, area: np.ndarray, tolerance: float,
               max_seconds: float, t0: float, quiet: bool) -> Solution:
    """One system (solve's docstring); quiet: tell no progress (solve tells it per group)."""
    q = len(area)
    E = np.asarray(source, np.float64)
    rho = np.asarray(albedo, np.float64)
    F = ff.matrix.astype(np.float64).tocsr()
    FT = F.T.tocsr()
    kappa = float((rho * ff.row_sums[:, None]).max()) if q else 0.0
    e_max = float(np.abs(E).max()) if q else 0.0
    history = []
    B = np.zeros_like(E)
    r = E.copy()
    if q == 0 or e_max == 0.0:
        history.append({"seconds": time.perf_counter() - t0, "residual": 0.0, "unshot": 0.0})
        return Solution(radiosity=B, source=E, method="none (no emission)", iterations=0, history=history,
                        residual=0.0, error_bound=0.0, seconds=time.perf_counter() - t0)
    weight = area[:, None] * LUMINANCE[None, :]
    power0 = float((weight * np.abs(E)).sum()) or 1.0
    gap = max(1.0 - kappa, 1e-12)

    def record():
        res = float(np.abs(r).max()) / e_max
        history.append({"seconds": time.perf_counter() - t0, "residual": res,
                        "unshot": float((weight * np.abs(r)).sum()) / power0})
        return res

    def bound():
        b_max = float(np.abs(B).max()) or e_max
        return float(np.abs(r).max()) / gap / b_max

    record()
    shots = 0
    method = "progressive"
    sweep_start_res, sweep_shot = history[-1]["residual"], 0
    first = bound()
    converged = first < tolerance
    # Progress: the error bound's way down to the tolerance, in log terms (the shots' rate).
    span = np.log(first / tolerance) if first > tolerance > 0 and np.isfinite(first) else 0.0
    if quiet:
        span = 0.0
    if span > 0:
        progress.tell(0.0, 1.0)
    while not converged and shots < MAX_SHOTS:
        power = (weight * np.abs(r)).sum(1)
        top = power.max()
        S = np.flatnonzero(power >= SHOOT_FRACTION * top)
        delta = OMEGA * r[S]
        B[S] += delta
        r[S] -= delta
        r += rho * (FT[S].T @ delta)
        shots += 1
        res = record()
        now = bound()
        converged = now < tolerance
        if span > 0 and shots % 16 == 0:
            progress.tell(min(max(np.log(first / now) / span, 0.0), 0.99) if now > 0 else 0.99, 1.0)
        sweep_shot += len(S)
        if sweep_shot >= q:  # a sweep's worth of shots: is shooting still paying?
            if res > STALL_RATIO * sweep_start_res:
                break
            sweep_start_res, sweep_shot = res, 0
        if time.perf_counter() - t0 > max_seconds:
            break
    iterations = shots
    if not converged and time.perf_counter() - t0 < max_seconds:
        method = "progressive+gmres" if shots else "gmres"
        for c in range(3):
            A = sp.identity(q, format="csr") - sp.diags(rho[:, c]) @ F
            b_max = max(float(np.abs(B[:, c]).max()), float(np.abs(E[:, c]).max()))
            if b_max == 0:
                continue
            atol = 0.25 * tolerance * gap * b_max
            counter = [0]

            def cb(_):
                counter[0] += 1
            for _ in range(5):  # GMRES' own test is in the 2-norm: check the max-norm bound, restart if short
                x, info = spla.gmres(A, E[:, c], x0=B[:, c], rtol=0.0, atol=atol, restart=60,
                                     maxiter=max(50, int(4 / np.sqrt(gap))), callback=cb, callback_type="pr_norm")
                B[:, c] = x
                rc = E[:, c] - A @ x
                if np.abs(rc).max() / gap <= tolerance * max(float(np.abs(x).max()), 1e-300):
                    break
                atol *= 0.1
            iterations += counter[0]
        r = E + rho * (F @ B) - B
        record()
        converged = bound() < tolerance
    err = bound()
    if span > 0:
        progress.tell(1.0, 1.0)
    if not converged:
        log.warning("solve: stopped after %.1f s with error bound %.2e above tolerance %.1e", time.perf_counter() - t0,
                    err, tolerance)
    return Solution(radiosity=B, source=E, method=method, iterations=iterations, history=history,
                    residual=history[-1]["residual"], error_bound=err, seconds=time.perf_counter() - t0)


def dense_reference(F: np.ndarray, albedo: np.ndarray, source: np.ndarray) -> np.ndarray:
    """B = (I - diag(rho) F)^-1 E solved densely in float64: the slow, obviously right reference
    for small systems (tests, and solve's groups of at most DENSE_MAX patches)."""
    q = F.shape[0]
    out = np.empty_like(source, dtype=np.float64)
    for c in range(source.shape[1]):
        out[:, c] = np.linalg.solve(np.eye(q) - albedo[:, c:c + 1] * F, source[:, c])
    return out


PROBES = 16  # random probes of the propagated error: its variance is estimated with this many degrees of freedom
PROBE_RTOL = 1e-3  # a probe's relative residual: its slow-mode part, amplified by 1 / (1 - kappa), stays small
SLOW_RTOL = 1e-6  # the slow modes' two solves (each room's shift, taken exactly): they carry most of a stiff room's error


def propagated_probes(ff: FormFactors, albedo: np.ndarray, source_variance: np.ndarray, reflected: np.ndarray,
                      ff_rays: int, rng: np.random.Generator, probes: int = PROBES) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the error the solve's Monte Carlo inputs leave in the reflected radiosity, by
    first-order propagation through the solver (luminance): the source of patch i is off by
    rho_i (dD_i + (dF R)_i), dD_i the error of its direct light's texel average (variance
    source_variance (q,)) and dF R the error of its form-factor row's estimate of (F R)_i, of
    variance (sum_j F_ij R_j^2 - (F R)_i^2) / ff_rays (N rays, weight 1/N each: a multinomial
    estimate; stratification makes this an upper bound). Patches' errors are independent (their
    rays are), so the error of R is M z, M = (I - rho F)^-1 diag(sigma), z standard normal:
    amplified most along the slow modes (in a stiff closed room, a shift of the whole room).
    Returns X (probes, q), whose mean square per patch estimates diag(M M^T), the variance of R's
    error (and of any linear lookup of it, l^T X_k), and var_f (q,) the form-factor rows'
    variance of (F R)_i (draft's interpolated irradiance carries it directly). rho and R
    luminance-weighted: one system, not three.

    The slow modes are taken out of the random probes and put back exactly (a deflated Hutchinson
    estimator): for each group of patches that exchange light (F's connected components), w_j =
    M^T 1_j / ||M^T 1_j|| is the direction of z that moves the group's mean most, and m_j = M w_j
    its response (two solves for all groups at once: F is block diagonal over them; each group's
    right-hand side scaled to norm 1, so that GMRES' relative residual is each group's own and a dim
    room's error is not the bright room's residual). Probe k is
    c_kj m_j + M (z_k - sum_j w_j (w_j . z_k)), c_kj = +-1 at random: the mean square of l^T X_k
    is (l^T m_j)^2 + the random part's, with expectation l^T M M^T l for any l (as plain probes),
    and variance 2 b^2 / K + 4 a b / K instead of 2 (a + b)^2 / K (a the slow part, b the rest).
    In a stiff room a is nearly all of it: with 16 plain probes, the room's shift's standard
    error was itself off by 18% (its 16 degrees of freedom), which made the stated error look
    1.8x short over 10 seeds at albedo 0.999 (docs/design.md, the propagated error)."""
    q = len(albedo)
    rho = np.asarray(albedo, np.float64) @ LUMINANCE
    F = ff.matrix.astype(np.float64).tocsr()
    R = np.asarray(reflected, np.float64) @ LUMINANCE
    var_f = np.maximum(F @ (R * R) - (F @ R) ** 2, 0.0) / max(int(ff_rays), 1)
    sigma = rho * np.sqrt(np.maximum(source_variance, 0.0) + var_f)
    X = np.zeros((probes, q))
    if q == 0 or not (sigma > 0).any():
        return X, var_f
    A = sp.identity(q, format="csr") - sp.diags(rho) @ F
    kappa = float((rho * ff.row_sums).max())
    maxiter = max(50, int(4 / np.sqrt(max(1.0 - kappa, 1e-12))))
    count, label = csgraph.connected_components(F, directed=False)

    def by_group(M, b, rtol):  # each group's right-hand side scaled to norm 1: GMRES' relative residual is then
        norm = np.sqrt(np.bincount(label, weights=b * b, minlength=count))  # each group's own, not the brightest's
        scale = np.where(norm > 0, norm, 1.0)[label]
        x, _ = spla.gmres(M, b / scale, rtol=rtol, atol=0.0, restart=60, maxiter=maxiter)
        return x * scale

    u = sigma * by_group(A.T.tocsr(), np.ones(q), SLOW_RTOL)  # M^T 1_j on group j
    norm = np.sqrt(np.bincount(label, weights=u * u, minlength=count))
    w = u / np.where(norm > 0, norm, 1.0)[label]
    m = by_group(A, sigma * w, SLOW_RTOL)
    signs = rng.choice([-1.0, 1.0], size=(probes, count))
    for k in range(probes):
        z = rng.standard_normal(q)
        z -= w * np.bincount(label, weights=w * z, minlength=count)[label]
        X[k] = by_group(A, sigma * z, PROBE_RTOL) + signs[k, label] * m
    return X, var_f

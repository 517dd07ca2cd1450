"""Tests of the global FPD design layer: fpd.dfpd, fpd.fpd_design, FPDDesign.

Reference results are computed independently of the package (control.dlqr, hand-written
numpy recursions, closed forms); the tolerance of each comparison is stated where it is made.
"""

import dataclasses
import os

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from strategies import design_problems, random_schur_stable, random_spd, random_stabilizable

import fpd_control as fpd

METHODS = [None, "slycot", "scipy"]


def sym_inv(M):
    """inv(M) symmetrised: the weights control.dlqr needs for FPD (docs/mathematics.rst)."""
    X = np.linalg.inv(M)
    return (X + X.T) / 2


def problem(seed, n=3, m=2, radius=None, cond=10.0):
    rng = np.random.default_rng(seed)
    A, B = random_stabilizable(rng, n, m, radius=radius)
    return A, B, random_spd(rng, n, cond), random_spd(rng, m, cond)


def assert_close(X, Y, rtol, what=""):
    """||X - Y||_F <= rtol * max(||Y||_F, 1e-300)."""
    X, Y = np.asarray(X), np.asarray(Y)
    assert X.shape == Y.shape, (what, X.shape, Y.shape)
    err = np.linalg.norm(X - Y)
    assert err <= rtol * max(np.linalg.norm(Y), 1e-300), (what, err, np.linalg.norm(Y))


def riccati_residual(A, B, Q, R, S):
    """||Q + A'SA - A'SB (R + B'SB)^-1 B'SA - S||_F / ||S||_F."""
    BSA = B.T @ S @ A
    res = Q + A.T @ S @ A - BSA.T @ np.linalg.solve(R + B.T @ S @ B, BSA) - S
    return np.linalg.norm(res) / np.linalg.norm(S)


def paper_recursion(A, B, Sigma, Gamma, tol=1e-14, maxiter=20000):
    """The paper's eqs (22)-(23) iterated in M from M = 0 until ||dM|| <= tol ||M||.

    Returns (C, M, iterations) with the paper's sign convention u = C x.
    """
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    M = np.zeros_like(A)
    for iterations in range(1, maxiter + 1):  # noqa: B007 - used after the loop
        W = B.T @ M @ B + B.T @ Si @ B + Gi  # (B'MB + B'Σ⁻¹B + Γ⁻¹)
        V = B.T @ M @ A + B.T @ Si @ A  # (B'MA + B'Σ⁻¹A)
        M_new = A.T @ Si @ A + A.T @ M @ A - V.T @ np.linalg.solve(W, V)  # eq (23)
        M_new = (M_new + M_new.T) / 2
        done = np.linalg.norm(M_new - M) <= tol * np.linalg.norm(M_new)
        M = M_new
        if done:
            break
    else:  # pragma: no cover - a test failure, not a code path
        raise AssertionError("paper recursion did not converge")
    W = B.T @ M @ B + B.T @ Si @ B + Gi
    C = -np.linalg.solve(W, B.T @ M @ A + B.T @ Si @ A)  # eq (22)
    return C, M, iterations


def hand_finite_horizon(A, B, Sigma, Gamma, x_r, u_r, H):
    """docs/mathematics.rst: backward recursion written out independently; lists indexed by t."""
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    n = A.shape[0]
    M, h = np.zeros((n, n)), np.zeros(n)
    K, k0, cov, P_list, M_list = [None] * H, [None] * H, [None] * H, [None] * H, [None] * H
    for t in reversed(range(H)):
        P = M + Si
        Hm = Gi + B.T @ P @ B
        g = Si @ x_r + h
        K[t] = np.linalg.solve(Hm, B.T @ P @ A)
        k0[t] = np.linalg.solve(Hm, Gi @ u_r + B.T @ g)
        cov[t] = np.linalg.inv(Hm)
        P_list[t], M_list[t] = P, M
        M = A.T @ P @ A - A.T @ P @ B @ K[t]
        h = A.T @ g - K[t].T @ (Gi @ u_r + B.T @ g)
    return K, k0, cov, P_list, M_list


def lattice_jacobian(L=5, a=3.0, eps=0.33):
    """Paper eq (39), built by hand: alpha * [(1-2 eps) diagonal, eps cyclic neighbours]."""
    alpha = 2.0 - a
    A = np.zeros((L, L))
    for j in range(L):
        A[j, j] = alpha * (1 - 2 * eps)
        A[j, (j - 1) % L] += alpha * eps
        A[j, (j + 1) % L] += alpha * eps
    return A


# ---------------------------------------------------------------------------------------------
# dfpd == control.dlqr with the augmented weights


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dfpd_equals_dlqr_matrices(method, seed):
    A, B, Sigma, Gamma = problem(seed, n=4, m=2)
    K, S, E = fpd.dfpd(A, B, Sigma, Gamma, method=method)
    K0, S0, E0 = control.dlqr(A, B, sym_inv(Sigma), sym_inv(Gamma), method=method)
    # Same solver on weights that differ by inversion round-off only: 1e-10 relative.
    assert_close(K, K0, 1e-10, "K")
    assert_close(S, S0, 1e-10, "S")
    assert_close(np.sort_complex(E), np.sort_complex(E0), 1e-10, "E")
    assert K.shape == (2, 4) and S.shape == (4, 4) and E.shape == (4,)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dt", [True, 0.1])
def test_dfpd_equals_dlqr_system_form(method, dt):
    A, B, Sigma, Gamma = problem(3, n=3, m=1)
    sys = control.ss(A, B, np.eye(3), np.zeros((3, 1)), dt)
    K, S, E = fpd.dfpd(sys, Sigma, Gamma, method=method)
    K0, S0, E0 = control.dlqr(sys, sym_inv(Sigma), sym_inv(Gamma), method=method)
    assert_close(K, K0, 1e-10, "K")
    assert_close(S, S0, 1e-10, "S")
    assert_close(np.sort_complex(E), np.sort_complex(E0), 1e-10, "E")
    # The two call forms agree exactly (same code path after parsing).
    K1, S1, E1 = fpd.dfpd(A, B, Sigma, Gamma, method=method)
    assert np.array_equal(K, K1) and np.array_equal(S, S1)
    d = fpd.fpd_design(sys, Sigma, Gamma, method=method)
    assert d.dt == sys.dt and (d.dt is True) == (sys.dt is True)
    assert d.method == method
    assert np.array_equal(d.K, K) and np.array_equal(d.S, S)
    d2 = fpd.fpd_design(sys, Sigma=Sigma, Gamma=Gamma, method=method)
    assert d2 == d


def test_methods_agree():
    A, B, Sigma, Gamma = problem(4, n=5, m=2)
    Ks = [fpd.dfpd(A, B, Sigma, Gamma, method=m)[0] for m in METHODS]
    for K in Ks[1:]:
        assert_close(K, Ks[0], 1e-9, "slycot vs scipy")


# ---------------------------------------------------------------------------------------------
# The paper's recursion (22)-(23)


@pytest.mark.parametrize("seed", [0, 5, 7])
def test_paper_recursion_gives_same_gain_and_M(seed):
    A, B, Sigma, Gamma = problem(seed, n=4, m=2)
    C, M, iterations = paper_recursion(A, B, Sigma, Gamma)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    # Fixed-point iteration stopped at 1e-14 relative; agreement to 1e-9 relative.
    assert_close(-d.K, C, 1e-9, "C = -K")
    assert_close(d.M, M, 1e-9, "M")
    assert_close(d.M, d.S - np.linalg.inv(Sigma), 1e-12, "M = S - inv(Sigma)")
    assert iterations > 2  # the recursion really iterated


# ---------------------------------------------------------------------------------------------
# LQR limits


def test_expensive_control_limit():
    """Gamma = g I, g -> 0: K = g B'P0 A + O(g^2) with P0 = inv(Sigma) + A'P0A (A Schur)."""
    rng = np.random.default_rng(11)
    n, m = 4, 2
    A = random_schur_stable(rng, n, 0.8)
    B = rng.standard_normal((n, m))
    Sigma = random_spd(rng, n, 5.0)
    P0 = scipy.linalg.solve_discrete_lyapunov(A.T, np.linalg.inv(Sigma))
    K1 = B.T @ P0 @ A  # first-order coefficient dK/dg at g = 0
    gs = [1e-2, 1e-3, 1e-4, 1e-5]
    norms, errors = [], []
    for g in gs:
        K, _, _ = fpd.dfpd(A, B, Sigma, g * np.eye(m))
        norms.append(np.linalg.norm(K))
        errors.append(np.linalg.norm(K / g - K1) / np.linalg.norm(K1))
    # K -> 0 linearly in g: ||K|| / g tends to ||B'P0A||, within 10 % at g <= 1e-3.
    for g, nK in zip(gs[1:], norms[1:], strict=True):
        assert abs(nK / g - np.linalg.norm(K1)) <= 0.1 * np.linalg.norm(K1)
    # The remainder is O(g): each tenfold decrease of g divides the error by 5..20.
    for e_big, e_small in zip(errors[:-1], errors[1:], strict=True):
        assert 5 <= e_big / e_small <= 20, errors
    assert errors[-1] <= 1e-3


@pytest.mark.parametrize("method", [None, "scipy"])
def test_cheap_control_deadbeat_limit(method):
    """Gamma = g I, g -> inf, B invertible: K -> inv(B) A (x' = noise), S -> inv(Sigma)."""
    rng = np.random.default_rng(12)
    n = 3
    A = random_schur_stable(rng, n, 1.4)  # unstable open loop
    U, _ = np.linalg.qr(rng.standard_normal((n, n)))
    B = U * np.array([1.0, 1.5, 2.0])  # invertible, condition number 2
    Sigma = random_spd(rng, n, 5.0)
    K_db = np.linalg.solve(B, A)
    gs = [1e4, 1e6, 1e8, 1e10]
    errors = []
    for g in gs:
        K, S, E = fpd.dfpd(A, B, Sigma, g * np.eye(n), method=method)
        err = np.linalg.norm(K - K_db) / np.linalg.norm(K_db)
        errors.append(err)
        # Stated tolerance: relative gain error <= 10 / g (observed 2.1 / g here),
        # closed-loop spectral radius <= 10 / g (1.6 / g), ||S - inv(Sigma)|| <= 10 / g
        # relative (1.2 / g). The constants grow with cond(B): ~2e4 / g at cond(B) = 240.
        assert err <= 10 / g
        assert np.max(np.abs(E)) <= 10 / g
        assert_close(S, np.linalg.inv(Sigma), 10 / g, "S -> inv(Sigma)")
    for e_big, e_small in zip(errors[:-1], errors[1:], strict=True):
        assert 50 <= e_big / e_small <= 200, errors  # O(1/g)


# ---------------------------------------------------------------------------------------------
# Properties of the stationary design


@pytest.mark.parametrize("seed", range(4))
def test_riccati_solution_properties(seed):
    A, B, Sigma, Gamma = problem(seed, n=5, m=2)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    Q, R = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    assert riccati_residual(A, B, Q, R, d.S) <= 1e-12
    assert np.linalg.norm(d.S - d.S.T) <= 1e-14 * np.linalg.norm(d.S)  # symmetric
    assert np.linalg.eigvalsh(d.S).min() > 0  # S >= inv(Sigma) > 0
    assert np.linalg.eigvalsh(d.M).min() >= -1e-12 * np.linalg.norm(d.S)  # M PSD
    assert np.max(np.abs(d.E)) < 1
    assert_close(np.sort_complex(d.E), np.sort_complex(np.linalg.eigvals(A - B @ d.K)), 1e-10)
    assert_close(d.K, np.linalg.solve(R + B.T @ d.S @ B, B.T @ d.S @ A), 1e-10, "K formula")


@pytest.mark.parametrize("seed", range(3))
def test_controller_cov(seed):
    A, B, Sigma, Gamma = problem(seed, n=4, m=2)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    ref = np.linalg.inv(np.linalg.inv(Gamma) + B.T @ d.S @ B)
    assert_close(d.controller_cov, ref, 1e-12, "controller_cov")
    assert np.array_equal(d.controller_cov, d.controller_cov.T)
    assert np.linalg.eigvalsh(d.controller_cov).min() > 0
    # Strictly below Gamma in the Loewner order (B full column rank, S > 0).
    assert np.linalg.eigvalsh(Gamma - d.controller_cov).min() > 1e-6 * np.linalg.norm(Gamma)


def test_noise_cov_changes_kl_rate_not_gain():
    A, B, Sigma, Gamma = problem(8, n=3, m=2)
    d0 = fpd.fpd_design(A, B, Sigma, Gamma)
    d1 = fpd.fpd_design(A, B, Sigma, Gamma, noise_cov=Sigma)
    d2 = fpd.fpd_design(A, B, Sigma, Gamma, noise_cov=3.0 * Sigma)
    assert d0 == d1  # default noise_cov is Sigma
    assert np.array_equal(d0.noise_cov, Sigma)
    assert np.array_equal(d2.K, d0.K) and np.array_equal(d2.controller_cov, d0.controller_cov)
    assert np.array_equal(d2.S, d0.S)
    assert d2.kl_rate > d0.kl_rate + 0.1  # more plant noise, further from the ideal
    assert np.array_equal(d2.noise_cov, 3.0 * Sigma)


def test_design_is_regulation_by_default():
    A, B, Sigma, Gamma = problem(9)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    assert np.array_equal(d.k0, np.zeros(2))
    assert np.array_equal(d.ideal_state, np.zeros(3)) and np.array_equal(d.ideal_input, [0, 0])
    assert d.horizon is None and d.stationary and d.nstates == 3 and d.ninputs == 2
    assert_close(d.M, d.S - np.linalg.inv(Sigma), 1e-12)
    assert "stationary" in repr(d)


# ---------------------------------------------------------------------------------------------
# Tracking (non-zero ideal means)


@pytest.mark.parametrize("seed", [0, 3])
def test_tracking_offset_matches_finite_horizon_limit(seed):
    A, B, Sigma, Gamma = problem(seed, n=3, m=2, radius=0.9)
    rng = np.random.default_rng(100 + seed)
    x_r, u_r = rng.standard_normal(3), rng.standard_normal(2)
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r)
    assert np.array_equal(d.ideal_state, x_r) and np.array_equal(d.ideal_input, u_r)
    assert np.linalg.norm(d.k0) > 1e-3  # the test has something to see
    # Independent: the hand-written time-varying recursion, run 400 steps back, has converged.
    K, k0, cov, _, _ = hand_finite_horizon(A, B, Sigma, Gamma, x_r, u_r, 400)
    assert_close(d.K, K[0], 1e-9, "K")
    assert_close(d.k0, k0[0], 1e-9, "k0")
    assert_close(d.controller_cov, cov[0], 1e-9, "controller_cov")
    # The package's own finite-horizon design converges to the same stationary offset.
    dH = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r, horizon=400)
    assert_close(dH.k0[0], d.k0, 1e-9, "k0 finite horizon")
    # Tracking does not change the gain, the Riccati solution or the covariance.
    d_reg = fpd.fpd_design(A, B, Sigma, Gamma)
    assert np.array_equal(d.K, d_reg.K) and np.array_equal(d.controller_cov, d_reg.controller_cov)


def test_tracking_kl_rate_matches_general_formula():
    A, B, Sigma, Gamma = problem(6, n=3, m=2, radius=0.9)
    rng = np.random.default_rng(7)
    x_r, u_r = rng.standard_normal(3), rng.standard_normal(2)
    Sn = random_spd(rng, 3, 4.0)
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r, noise_cov=Sn)
    D = fpd.kl_rate(
        A,
        B,
        d.K,
        d.controller_cov,
        Sigma=Sigma,
        Gamma=Gamma,
        noise_cov=Sn,
        k0=d.k0,
        ideal_state=x_r,
        ideal_input=u_r,
    )
    assert abs(D - d.kl_rate) <= 1e-10 * abs(D)
    # The regulation design evaluated against the tracking ideal is worse.
    D_reg = fpd.kl_rate(
        A,
        B,
        d.K,
        d.controller_cov,
        Sigma=Sigma,
        Gamma=Gamma,
        noise_cov=Sn,
        ideal_state=x_r,
        ideal_input=u_r,
    )
    assert D_reg > d.kl_rate + 1e-6


@pytest.mark.parametrize("seed", [1, 2])
def test_tracking_offset_minimises_kl_rate(seed):
    """k0 is the best constant offset: kl_rate(K, cov, k0 + delta) >= kl_rate(K, cov, k0)."""
    A, B, Sigma, Gamma = problem(seed, n=3, m=2, radius=0.9)
    rng = np.random.default_rng(seed)
    x_r, u_r = rng.standard_normal(3), rng.standard_normal(2)
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r)
    kw = dict(Sigma=Sigma, Gamma=Gamma, ideal_state=x_r, ideal_input=u_r)
    D0 = fpd.kl_rate(A, B, d.K, d.controller_cov, k0=d.k0, **kw)
    for size in [1e-4, 1e-2, 1.0]:
        for _ in range(10):
            delta = size * rng.standard_normal(2)
            D = fpd.kl_rate(A, B, d.K, d.controller_cov, k0=d.k0 + delta, **kw)
            assert D >= D0 - 1e-12 * abs(D0)
            if size >= 1e-2:
                assert D > D0  # strictly: the quadratic is non-degenerate


# ---------------------------------------------------------------------------------------------
# Finite horizon


def test_finite_horizon_matches_hand_recursion():
    A, B, Sigma, Gamma = problem(2, n=3, m=2)
    rng = np.random.default_rng(3)
    x_r, u_r = rng.standard_normal(3), rng.standard_normal(2)
    H = 6
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r, horizon=H)
    K, k0, cov, P, M = hand_finite_horizon(A, B, Sigma, Gamma, x_r, u_r, H)
    assert d.K.shape == (H, 2, 3) and d.k0.shape == (H, 2) and d.S.shape == (H, 3, 3)
    assert d.M.shape == (H, 3, 3) and d.E.shape == (H, 3) and d.controller_cov.shape == (H, 2, 2)
    assert d.horizon == H and not d.stationary and np.isnan(d.kl_rate)
    for t in range(H):
        assert_close(d.K[t], K[t], 1e-10, f"K[{t}]")
        assert_close(d.k0[t], k0[t], 1e-10, f"k0[{t}]")
        assert_close(d.controller_cov[t], cov[t], 1e-10, f"cov[{t}]")
        assert_close(d.S[t], P[t], 1e-10, f"S[{t}]")
        assert_close(d.S[t] - d.M[t], np.linalg.inv(Sigma), 1e-10, f"M[{t}]")
        assert_close(
            np.sort_complex(d.E[t]),
            np.sort_complex(np.linalg.eigvals(A - B @ K[t])),
            1e-9,
            f"E[{t}]",
        )
    assert np.array_equal(d.M[H - 1], np.zeros((3, 3)))
    assert not np.allclose(d.K[0], d.K[H - 1])  # genuinely time-varying


def test_finite_horizon_converges_to_stationary():
    A, B, Sigma, Gamma = problem(4, n=4, m=2, radius=1.2)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    dH = fpd.fpd_design(A, B, Sigma, Gamma, horizon=500)
    # Convergence is geometric at rate max|E|^2; after 500 steps: 1e-9 relative.
    assert np.max(np.abs(d.E)) ** 1000 < 1e-12
    assert_close(dH.K[0], d.K, 1e-9, "K")
    assert_close(dH.S[0], d.S, 1e-9, "S")
    assert_close(dH.M[0], d.M, 1e-9, "M")
    assert_close(dH.controller_cov[0], d.controller_cov, 1e-9, "controller_cov")
    # ... while a short horizon is visibly different.
    d3 = fpd.fpd_design(A, B, Sigma, Gamma, horizon=3)
    assert np.linalg.norm(d3.K[0] - d.K) > 1e-4 * np.linalg.norm(d.K)


def test_horizon_one_is_one_step_closed_form():
    """H = 1 minimises KL of one step: N(x_r, Sigma) for x' and N(u_r, Gamma) for u."""
    A, B, Sigma, Gamma = problem(5, n=3, m=2)
    rng = np.random.default_rng(5)
    x_r, u_r = rng.standard_normal(3), rng.standard_normal(2)
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_state=x_r, ideal_input=u_r, horizon=1)
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    W = Gi + B.T @ Si @ B
    assert_close(d.K[0], np.linalg.solve(W, B.T @ Si @ A), 1e-12, "K")
    assert_close(d.k0[0], np.linalg.solve(W, Gi @ u_r + B.T @ Si @ x_r), 1e-12, "k0")
    assert_close(d.controller_cov[0], np.linalg.inv(W), 1e-12, "cov")
    assert_close(d.S[0], Si, 1e-14, "S")
    assert np.array_equal(d.M[0], np.zeros((3, 3)))


# ---------------------------------------------------------------------------------------------
# The paper's L = 5 example (docs/mathematics.rst)


def test_paper_L5_example_gain():
    A = lattice_jacobian(5, a=3.0, eps=0.33)
    assert np.isclose(A[0, 0], -0.34) and np.isclose(A[0, 1], -0.33) and np.isclose(A[0, 4], -0.33)
    B = np.zeros((5, 2))
    B[0, 0] = B[4, 1] = 1.0
    printed = np.array(
        [
            [0.39672, 0.45474, 0.15075, 0.08997, 0.35023],
            [0.35023, 0.08997, 0.15075, 0.45474, 0.39672],
        ]
    )
    for method in METHODS:
        K, S, E = fpd.dfpd(A, B, 1e-3 * np.eye(5), 0.1 * np.eye(2), method=method)
        C = -K
        # "to 5 decimals": within half a unit of the 5th decimal.
        assert np.max(np.abs(C - printed)) <= 5e-6, C
        assert np.max(np.abs(E)) < 1


# ---------------------------------------------------------------------------------------------
# FPDDesign: immutability, save/load


def test_design_is_immutable():
    A, B, Sigma, Gamma = problem(1)
    A_user = A.copy()
    d = fpd.fpd_design(A_user, B, Sigma, Gamma)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.K = np.zeros((2, 3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.kl_rate = 0.0
    for name in (
        "A",
        "B",
        "Sigma",
        "Gamma",
        "noise_cov",
        "ideal_state",
        "ideal_input",
        "K",
        "k0",
        "S",
        "M",
        "E",
        "controller_cov",
        "ideal_gain",
    ):
        arr = getattr(d, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            arr[(0,) * arr.ndim] = 1.0
        with pytest.raises(ValueError):
            arr.flags.writeable = True  # cannot be switched back on
    A_user[0, 0] = 99.0  # the design holds its own copy
    assert d.A[0, 0] == A[0, 0]
    with pytest.raises(TypeError):
        hash(d)


def _design_variants():
    A, B, Sigma, Gamma = problem(10, n=3, m=2)
    sys = control.ss(A, B, np.eye(3), np.zeros((3, 2)), 0.25)
    x_r, u_r = np.array([0.5, -1.0, 2.0]), np.array([0.1, 0.2])
    return {
        "stationary": fpd.fpd_design(A, B, Sigma, Gamma),
        "method-scipy-dt": fpd.fpd_design(sys, Sigma, Gamma, method="scipy"),
        "tracking-noise": fpd.fpd_design(
            A,
            B,
            Sigma,
            Gamma,
            ideal_state=x_r,
            ideal_input=u_r,
            noise_cov=2 * Sigma,
            method="slycot",
        ),
        "horizon": fpd.fpd_design(sys, Sigma, Gamma, horizon=4, ideal_state=x_r),
        "horizon-1": fpd.fpd_design(A, B, Sigma, Gamma, horizon=1),
        "ideal-gain": fpd.fpd_design(
            A, B, Sigma, Gamma, ideal_gain=[[0.1, 0, 0], [0, 0.2, 0]], ideal_input=u_r
        ),
        "integral": fpd.fpd_design(sys, np.eye(4), Gamma, integral_action=[[1.0, 0, 0]]),
    }


@pytest.mark.parametrize("variant", list(_design_variants()))
def test_save_load_round_trip(tmp_path, variant):
    d = _design_variants()[variant]
    path = tmp_path / "design.npz"
    d.save(path)
    e = fpd.FPDDesign.load(path)
    assert e == d
    for f in dataclasses.fields(fpd.FPDDesign):
        a, b = getattr(d, f.name), getattr(e, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, f.name
            assert np.array_equal(a, b), f.name
            assert not b.flags.writeable, f.name
        elif isinstance(a, float) and np.isnan(a):
            assert isinstance(b, float) and np.isnan(b), f.name
        else:
            assert a == b and type(a) is type(b), (f.name, a, b)
    # str paths work too, and the file has no pickled content.
    d.save(str(tmp_path / "again.npz"))
    assert fpd.FPDDesign.load(str(tmp_path / "again.npz")) == d
    with np.load(path, allow_pickle=False) as f:
        assert all(f[k].dtype != object for k in f.files)


def test_save_path_without_extension(tmp_path):
    d = _design_variants()["stationary"]
    path = tmp_path / "design"
    d.save(path)
    assert fpd.FPDDesign.load(path) == d


def test_design_equality_detects_differences():
    v = _design_variants()
    assert v["stationary"] != v["tracking-noise"]
    assert v["stationary"] != v["method-scipy-dt"]  # differs in method and dt only
    assert v["horizon"] != v["horizon-1"]
    assert v["stationary"] != "not a design"


def test_load_missing_file(tmp_path):
    with pytest.raises(fpd.FPDValueError, match="not a readable FPDDesign file"):
        fpd.FPDDesign.load(tmp_path / "nope.npz")


def test_load_truncated_file(tmp_path):
    path = tmp_path / "design.npz"
    _design_variants()["stationary"].save(path)
    raw = path.read_bytes()
    for cut in (len(raw) // 2, 10, 0):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(raw[:cut])
        with pytest.raises(fpd.FPDValueError, match="FPDDesign file"):
            fpd.FPDDesign.load(bad)


def test_load_foreign_files(tmp_path):
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.ones(3))
    with pytest.raises(fpd.FPDValueError, match="not an FPDDesign file"):
        fpd.FPDDesign.load(foreign)
    text = tmp_path / "text.npz"
    text.write_text("hello, I am not an npz file\n")
    with pytest.raises(fpd.FPDValueError, match="FPDDesign file"):
        fpd.FPDDesign.load(text)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __tag__=np.array([{"a": 1}], dtype=object))
    with pytest.raises(fpd.FPDValueError, match="FPDDesign file"):
        fpd.FPDDesign.load(pickled)
    # Right tag, fields missing.
    good = tmp_path / "good.npz"
    _design_variants()["stationary"].save(good)
    with np.load(good) as f:
        data = {k: f[k] for k in f.files if k != "K"}
    partial = tmp_path / "partial.npz"
    np.savez(partial, **data)
    with pytest.raises(fpd.FPDValueError, match="lacks fields.*'K'"):
        fpd.FPDDesign.load(partial)
    # Right tag and fields, malformed scalar field.
    with np.load(good) as f:
        data = {k: f[k] for k in f.files}
    data["horizon"] = np.arange(3)
    broken = tmp_path / "broken.npz"
    np.savez(broken, **data)
    with pytest.raises(fpd.FPDValueError, match="FPDDesign file"):
        fpd.FPDDesign.load(broken)
    assert os.path.exists(good)


# ---------------------------------------------------------------------------------------------
# Properties over random stabilisable systems


@settings(max_examples=40, deadline=None)
@given(design_problems(max_n=5, max_m=3))
def test_property_dfpd_equals_dlqr(prob):
    A, B, Sigma, Gamma = prob
    K, S, E = fpd.dfpd(A, B, Sigma, Gamma)
    K0, S0, E0 = control.dlqr(A, B, sym_inv(Sigma), sym_inv(Gamma))
    assert_close(K, K0, 1e-8, "K")
    assert_close(S, S0, 1e-8, "S")


@settings(max_examples=40, deadline=None)
@given(design_problems(max_n=5, max_m=3))
def test_property_riccati_residual_and_stability(prob):
    A, B, Sigma, Gamma = prob
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    Q, R = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    assert riccati_residual(A, B, Q, R, d.S) <= 1e-9
    assert np.max(np.abs(np.linalg.eigvals(A - B @ d.K))) < 1
    assert np.max(np.abs(d.E)) < 1
    assert np.linalg.eigvalsh(d.S).min() > 0
    assert np.linalg.eigvalsh(d.Gamma - d.controller_cov).min() >= -1e-12 * np.linalg.norm(Gamma)
    assert np.isfinite(d.kl_rate) and d.kl_rate >= -1e-12


def test_benchmark_smoke(monkeypatch, capsys):
    """benchmarks/bench_design.py runs and its solvers agree (tiny size, one round)."""
    import importlib.util

    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
        monkeypatch.setenv(var, os.environ.get(var, "1"))  # restored after the test
    path = os.path.join(
        os.path.dirname(__file__), os.pardir, os.pardir, "benchmarks", "bench_design.py"
    )
    spec = importlib.util.spec_from_file_location("bench_design", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = bench.main(["--sizes", "10", "--repeats", "2"])
    assert len(rows) == 1 and rows[0]["n"] == 10
    assert rows[0]["max rel. gain difference"] < 1e-10
    assert "dfpd/dlqr" in capsys.readouterr().out


def test_controller_covariance_single_and_stacked():
    from fpd_control.design.fpd import controller_covariance

    rng = np.random.default_rng(7)
    problems = []
    for _ in range(4):
        A = rng.standard_normal((4, 4))
        B = rng.standard_normal((4, 2))
        d = fpd.fpd_design(A, B, Sigma=np.eye(4), Gamma=0.3 * np.eye(2))
        R = np.linalg.inv(d.Gamma)
        G = controller_covariance(R, B, d.S)
        expected = np.linalg.inv(R + B.T @ d.S @ B)
        np.testing.assert_allclose(G, expected, rtol=1e-12)
        np.testing.assert_array_equal(G, G.T)
        problems.append((R, B, d.S, G))
    R, B, P, G = (np.stack(x) for x in zip(*problems, strict=True))
    np.testing.assert_allclose(controller_covariance(R, B, P), G, rtol=1e-14)


# ---------------------------------------------------------------------------------------------
# dlqr's surface: keywords, the cross weight as an ideal gain, integral action (issue 10 item 1)


def test_sigma_and_gamma_by_keyword():
    A, B, Sigma, Gamma = problem(20)
    sys = control.ss(A, B, np.eye(3), 0, True)
    K0 = fpd.dfpd(A, B, Sigma, Gamma)[0]
    for K in (
        fpd.dfpd(A, B, Sigma=Sigma, Gamma=Gamma)[0],
        fpd.dfpd(sys, Sigma=Sigma, Gamma=Gamma)[0],
        fpd.dfpd(sys, Sigma, Gamma=Gamma)[0],
        fpd.dfpd(A, B, Sigma, Gamma=Gamma)[0],
    ):
        np.testing.assert_array_equal(K, K0)


def test_fpd_design_system_with_gamma_keyword():
    """U5: fpd_design(sys, Sigma, Gamma=G) said "B must not be given"."""
    A, B, Sigma, Gamma = problem(21)
    sys = control.ss(A, B, np.eye(3), 0, True)
    ref = fpd.fpd_design(sys, Sigma, Gamma)
    assert fpd.fpd_design(sys, Sigma, Gamma=Gamma) == ref
    assert fpd.fpd_design(sys, Sigma=Sigma, Gamma=Gamma) == ref


def _kl_rate_with_ideal_gain(A, B, K, G, Sigma, Gamma, F, noise_cov):
    """docs/mathematics.rst: with the ideal controller N(-F x, Gamma), written out
    independently: the control term is E KL(N(-Kx, G) || N(-Fx, Gamma)) = ½[tr(Γ⁻¹G) - m + ln|Γ|/|G|
    + tr(Γ⁻¹ (K - F) Px (K - F)')]."""
    n, m = B.shape
    Acl = A - B @ K
    Px = scipy.linalg.solve_discrete_lyapunov(Acl, B @ G @ B.T + noise_cov)
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    ld = lambda X: np.linalg.slogdet(X)[1]  # noqa: E731
    state = 0.5 * (
        np.trace(Si @ noise_cov) - n + ld(Sigma) - ld(noise_cov) + np.trace(Si @ (Px - noise_cov))
    )
    KF = K - F
    ctrl = 0.5 * (np.trace(Gi @ G) - m + ld(Gamma) - ld(G) + np.trace(Gi @ KF @ Px @ KF.T))
    return state + ctrl


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ideal_from_lqr_reproduces_dlqr_with_cross_weight(method, seed):
    rng = np.random.default_rng(100 + seed)
    n, m = 4, 2
    A, B = random_stabilizable(rng, n, m)
    R = random_spd(rng, m, 5.0)
    N = 0.3 * rng.standard_normal((n, m))
    Q = random_spd(rng, n, 5.0) + N @ np.linalg.solve(R, N.T)  # Q - N R^-1 N' > 0
    Q = (Q + Q.T) / 2
    Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R, N)
    np.testing.assert_allclose(
        np.linalg.inv(Sigma), Q - N @ np.linalg.solve(R, N.T), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(F, np.linalg.solve(R, N.T), rtol=1e-12)
    K, S, E = fpd.dfpd(A, B, Sigma, Gamma, ideal_gain=F, method=method)
    K0, S0, E0 = control.dlqr(A, B, Q, R, N, method=method)
    # different weights only by inversion round-off of well-conditioned matrices: 1e-9
    assert_close(K, K0, 1e-9, "K")
    assert_close(S, S0, 1e-9, "S")
    assert_close(np.sort_complex(E), np.sort_complex(E0), 1e-9, "E")
    # fpd_design carries the ideal gain: same K, S; its KL rate is the KL of its own
    # controller against the ideal N(x; 0, Sigma) N(u; -F x, Gamma)
    d = fpd.fpd_design(A, B, Sigma, Gamma, ideal_gain=F, method=method)
    np.testing.assert_array_equal(d.ideal_gain, F)
    assert_close(d.K, K0, 1e-9, "design K")
    D = _kl_rate_with_ideal_gain(A, B, d.K, d.controller_cov, Sigma, Gamma, F, Sigma)
    assert abs(D - d.kl_rate) <= 1e-9 * abs(D)
    # ... and it is the optimum: perturbing the gain or the covariance raises it
    for dK in (1e-3 * rng.standard_normal(d.K.shape), -1e-3 * rng.standard_normal(d.K.shape)):
        assert (
            _kl_rate_with_ideal_gain(A, B, d.K + dK, d.controller_cov, Sigma, Gamma, F, Sigma)
            > d.kl_rate
        )
    assert (
        _kl_rate_with_ideal_gain(A, B, d.K, 1.01 * d.controller_cov, Sigma, Gamma, F, Sigma)
        > d.kl_rate
    )
    # the evaluation module's kl_rate gives it in u + F x coordinates (plant A - B F)
    D_ev = fpd.kl_rate(A - B @ F, B, d.K - F, d.controller_cov, Sigma=Sigma, Gamma=Gamma)
    assert abs(D_ev - d.kl_rate) <= 1e-9 * abs(D)


def test_ideal_from_lqr_without_cross_weight_is_the_inverse():
    Q, R = np.diag([2.0, 4.0]), np.array([[0.5]])
    Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R)
    np.testing.assert_allclose(Sigma, np.diag([0.5, 0.25]), rtol=1e-15)
    np.testing.assert_allclose(Gamma, [[2.0]], rtol=1e-15)
    assert F.shape == (1, 2) and not F.any()
    Sigma0, Gamma0, F0 = fpd.ideal_from_lqr(Q, R, np.zeros((2, 1)))  # N = 0 is accepted
    np.testing.assert_array_equal(Sigma0, Sigma)
    assert not F0.any()


def test_finite_horizon_with_ideal_gain_matches_direct_recursion():
    """The ideal-gain design is computed in u + F x; check it against the recursion derived
    directly in u (fpd_design Notes): K_t = H^-1 (B'PA + Γ^-1 F), M_t = A'PA + F'Γ^-1 F
    - K'HK, h_t = A'g + F'Γ^-1 u_r - K'(Γ^-1 u_r + B'g)."""
    A, B, Sigma, Gamma = problem(30)
    rng = np.random.default_rng(30)
    F, x_r, u_r = 0.2 * rng.standard_normal((2, 3)), rng.standard_normal(3), np.array([0.3, -1])
    H = 6
    d = fpd.fpd_design(
        A, B, Sigma, Gamma, ideal_gain=F, ideal_state=x_r, ideal_input=u_r, horizon=H
    )
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    M, h = np.zeros((3, 3)), np.zeros(3)
    for t in reversed(range(H)):
        P = M + Si
        Hm = Gi + B.T @ P @ B
        g = Si @ x_r + h
        K = np.linalg.solve(Hm, B.T @ P @ A + Gi @ F)
        k0 = np.linalg.solve(Hm, Gi @ u_r + B.T @ g)
        np.testing.assert_allclose(d.K[t], K, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.k0[t], k0, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.M[t], M, rtol=1e-10, atol=1e-12)
        M = A.T @ P @ A + F.T @ Gi @ F - K.T @ Hm @ K
        h = A.T @ g + F.T @ Gi @ u_r - K.T @ (Gi @ u_r + B.T @ g)
    # and the long horizon converges to the stationary ideal-gain design
    long = fpd.fpd_design(
        A, B, Sigma, Gamma, ideal_gain=F, ideal_state=x_r, ideal_input=u_r, horizon=400
    )
    stat = fpd.fpd_design(A, B, Sigma, Gamma, ideal_gain=F, ideal_state=x_r, ideal_input=u_r)
    np.testing.assert_allclose(long.K[0], stat.K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(long.k0[0], stat.k0, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(
    "Q, R, N, match",
    [
        # python-control's testDLQR_warning case: [Q N; N' R] is not positive semi-definite
        (
            np.eye(3),
            np.eye(1),
            np.array([[1.0], [1.0], [2.0]]),
            r"Q - N R\^-1 N' must be positive definite, got smallest eigenvalue -5",
        ),
        # the silent wrong answer: Q of rank 2 in three states
        (np.diag([1.0, 1.0, 0.0]), np.eye(1), None, r"Q must be positive definite"),
        (np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.eye(1), None, r"Q "),
    ],
)
def test_ideal_from_lqr_refuses_weights_without_a_proper_ideal(Q, R, N, match):
    with pytest.raises(fpd.FPDValueError, match=match) as info:
        fpd.ideal_from_lqr(Q, R, N)
    assert "FPD needs a proper ideal state pdf" in str(info.value)


def test_ideal_from_lqr_argument_errors():
    with pytest.raises(fpd.NotSymmetricError, match="Q must be symmetric") as info:
        fpd.ideal_from_lqr([[1.0, 0.5], [0.0, 1.0]], [[1.0]])
    assert isinstance(info.value, control.ControlArgument)  # python-control's class
    with pytest.raises(fpd.FPDValueError, match="R must be positive definite"):
        fpd.ideal_from_lqr(np.eye(2), [[-1.0]])
    with pytest.raises(fpd.FPDDimensionError, match=r"N must be \(2, 1\), got \(1, 2\)"):
        fpd.ideal_from_lqr(np.eye(2), [[1.0]], [[1.0, 0.0]])


def test_inverse_of_a_singular_weight_is_refused_with_its_condition_number():
    """Issue 10: inv(Q) of a rank-2 3x3 Q has condition number ~1e17, passed the Cholesky
    test and gave a gain unrelated to dlqr's. It is refused, naming Sigma and the number."""
    rng = np.random.default_rng(0)
    V = rng.standard_normal((3, 2))
    Q = V @ V.T  # rank 2
    Sigma = np.linalg.inv(Q)
    Sigma = (Sigma + Sigma.T) / 2
    assert np.linalg.cond(Sigma) > 1e16
    np.linalg.cholesky(Sigma)  # it does pass Cholesky
    A, B = np.diag([1.2, 0.5, 0.3]), np.ones((3, 1))
    with pytest.raises(
        fpd.FPDValueError,
        match=r"Sigma is numerically singular: condition "
        r"number \d\.\d+e\+1[6-9] .* exceeds 1/eps = 4.5e\+15",
    ):
        fpd.dfpd(A, B, Sigma, [[1.0]])


@pytest.mark.parametrize("method", [None, "scipy"])
def test_integral_action_matches_dlqr(method):
    """As python-control's test_lqr_integral_discrete: dlqr's augmented problem."""
    rng = np.random.default_rng(40)
    sys = control.ss(
        0.9 * np.linalg.qr(rng.standard_normal((4, 4)))[0],
        rng.standard_normal((4, 2)),
        np.eye(4),
        0,
        dt=True,
    )
    C_int = np.eye(2, 4)
    Q, R = np.diag([1.0, 2.0, 3.0, 4.0, 0.5, 0.25]), np.diag([1.0, 3.0])
    K0, S0, E0 = control.dlqr(sys, Q, R, integral_action=C_int, method=method)
    K, S, E = fpd.dfpd(
        sys, np.linalg.inv(Q), np.linalg.inv(R), integral_action=C_int, method=method
    )
    assert K.shape == (2, 6)
    assert_close(K, K0, 1e-10, "K")
    assert_close(S, S0, 1e-10, "S")
    assert_close(np.sort_complex(E), np.sort_complex(E0), 1e-10, "E")
    d = fpd.fpd_design(sys, np.linalg.inv(Q), np.linalg.inv(R), integral_action=C_int)
    assert d.nintegrators == 2 and d.nstates == 6
    np.testing.assert_array_equal(d.integral_action, C_int)
    np.testing.assert_array_equal(d.A[4:, :4], C_int)
    np.testing.assert_array_equal(d.A[4:, 4:], np.eye(2))
    # a 1-D integral_action is one integrator
    K1, _, _ = fpd.dfpd(sys, 0.5, 1.0, integral_action=[1.0, 0, 0, 0])
    assert K1.shape == (2, 5)


def test_integral_action_errors():
    sys = control.ss(np.diag([0.5, 0.4, 0.3, 0.2]), np.ones((4, 2)), np.eye(4), 0, dt=True)
    with pytest.raises(
        control.ControlArgument, match="integral_action must be a 2-D array of real numbers"
    ):
        fpd.dfpd(sys, np.eye(4), np.eye(2), integral_action="invalid argument")
    with pytest.raises(fpd.GainShapeError, match=r"integral_action must be \(k, 4\)") as info:
        fpd.dfpd(sys, np.eye(6), np.eye(2), integral_action=np.eye(2, 3))
    assert isinstance(info.value, control.ControlArgument)
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"Sigma must be \(6, 6\), got \(4, 4\) "
        r"\(the 4 plant states and 2 integrator states\)",
    ):
        fpd.dfpd(sys, np.eye(4), np.eye(2), integral_action=np.eye(2, 4))
    with pytest.raises(fpd.NotStabilizableError, match="eigenvalue 1 of A"):
        # an integrator of a state no input reaches (first two rows of B zero)
        fpd.dfpd(
            np.diag([0.5, 0.4]), [[0.0], [1.0]], np.eye(3), [[1.0]], integral_action=[[1.0, 0.0]]
        )


# ---------------------------------------------------------------------------------------------
# Audit findings on files (U2, U3) and sizes (U6)


def test_load_refuses_npy_none_and_byte_flips(tmp_path):
    """U2: a .npy file, None and byte-flipped archives raised raw TypeError/
    NotImplementedError; each is an FPDFileError (a project error and an OSError) now."""
    npy = tmp_path / "array.npz"
    with open(npy, "wb") as f:
        np.save(f, np.ones(3))
    with pytest.raises(fpd.FPDFileError, match=r"single array \(.npy format\)"):
        fpd.FPDDesign.load(npy)
    for bad in (None, 123, 4.5):
        with pytest.raises(fpd.FPDArgumentError, match="needs path as a str"):
            fpd.FPDDesign.load(bad)
    good = tmp_path / "good.npz"
    d = _design_variants()["stationary"]
    d.save(good)
    blob = good.read_bytes()
    flipped = tmp_path / "flipped.npz"
    refused = 0
    for pos in range(0, len(blob), 7):  # every 7th byte of the archive
        b = bytearray(blob)
        b[pos] ^= 0xFF
        flipped.write_bytes(bytes(b))
        try:
            e = fpd.FPDDesign.load(flipped)
        except fpd.FPDFileError:
            refused += 1
            continue
        # a flip in a field zip does not check (a timestamp, say) loads the same design:
        # never a different one
        assert e == d, pos
    assert refused > len(blob) // 7 // 2


@pytest.mark.parametrize(
    "change, match",
    [
        ({"K": np.ones((5, 7))}, r"K must be \(2, 3\) for n = 3, m = 2"),
        ({"controller_cov": -np.eye(2)}, r"controller_cov must be positive definite"),
        ({"Sigma": -np.eye(3)}, r"Sigma must be positive definite"),
        ({"noise_cov": np.diag([1.0, 1.0, -1e-3])}, r"noise_cov must be positive definite"),
        ({"__version__": np.int64(99)}, r"unsupported file version"),
        ({"K": np.array([["a", "b"]])}, r"K has entries of type <U1"),
        ({"E": np.full(3, np.nan)}, r"E has NaN"),
        ({"horizon": np.int64(5)}, r"kl_rate .* does not fit horizon 5"),
        ({"method": np.str_("foo")}, r"method 'foo'"),
        ({"dt": np.float64(-5.0)}, r"dt must be positive"),
        ({"zzz": np.ones(1)}, r"unexpected fields \['zzz'\]"),
    ],
)
def test_load_refuses_forged_files(tmp_path, change, match):
    """U2: a forged file with the right tag but inconsistent shapes or a negative covariance
    loaded silently (and failed later with LinAlgError)."""
    good = tmp_path / "good.npz"
    _design_variants()["stationary"].save(good)
    with np.load(good) as f:
        data = {k: f[k] for k in f.files}
    data.update(change)
    forged = tmp_path / "forged.npz"
    np.savez(forged, **data)
    with pytest.raises(fpd.FPDFileError, match=f"FPDDesign file .* is inconsistent: .*{match}"):
        fpd.FPDDesign.load(forged)


def test_version_1_files_still_load(tmp_path):
    d = _design_variants()["tracking-noise"]
    path = tmp_path / "v2.npz"
    d.save(path)
    with np.load(path) as f:
        data = {k: f[k] for k in f.files if k not in ("ideal_gain", "integral_action")}
    data["__version__"] = np.int64(1)
    old = tmp_path / "v1.npz"
    np.savez(old, **data)
    assert fpd.FPDDesign.load(old) == d  # ideal_gain 0, no integrators


def test_save_refuses_directories_and_missing_folders(tmp_path):
    """U3: save to a directory or a missing folder raised IsADirectoryError /
    FileNotFoundError; now FPDFileError (still an OSError) with the path in the message."""
    d = _design_variants()["stationary"]
    with pytest.raises(fpd.FPDFileError, match="is a directory; give a file name") as info:
        d.save(tmp_path)
    assert isinstance(info.value, OSError)
    with pytest.raises(fpd.FPDFileError, match=r"the folder .*no.* does not exist"):
        d.save(tmp_path / "no" / "such" / "x.npz")
    with pytest.raises(fpd.FPDArgumentError, match="needs path as a str"):
        d.save(None)
    import io

    buf = io.BytesIO()
    d.save(buf)
    buf.seek(0)
    assert fpd.FPDDesign.load(buf) == d


def test_huge_horizon_is_refused_against_the_memory_budget():
    """U6: horizon=10**12 raised numpy's raw MemoryError (or ValueError)."""
    A, B, Sigma, Gamma = problem(50)
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"fpd_design\(horizon=1000000000000\) with "
        r"n = 3, m = 2 needs about .* GiB\), more than the memory budget of 4 GiB",
    ):
        fpd.fpd_design(A, B, Sigma, Gamma, horizon=10**12)
    with pytest.raises(fpd.SizeLimitError, match="budget of"):
        fpd.fpd_design(A, B, Sigma, Gamma, horizon=1000, memory_limit=10_000)
    assert fpd.fpd_design(A, B, Sigma, Gamma, horizon=3, memory_limit=10_000).horizon == 3

"""Tests of fpd.kl_rate: closed form vs general formula, optimality, Monte Carlo, errors."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import design_problems, random_spd, random_stabilizable

import fpd_control as fpd
from fpd_control.numerics.kl import stationary_covariance


def problem(seed, n=3, m=2, radius=None, cond=10.0):
    rng = np.random.default_rng(seed)
    A, B = random_stabilizable(rng, n, m, radius=radius)
    return A, B, random_spd(rng, n, cond), random_spd(rng, m, cond)


def spd_perturb(G, X, size):
    """L expm(size X) L' with G = L L': SPD for any symmetric X and size."""
    L = np.linalg.cholesky(G)
    return L @ scipy.linalg.expm(size * (X + X.T) / 2) @ L.T


# ---------------------------------------------------------------------------------------------
# Closed form at the optimum == general formula


@settings(max_examples=40, deadline=None)
@given(design_problems(max_n=5, max_m=3), st.integers(0, 2**32 - 1), st.booleans(), st.booleans())
def test_closed_form_equals_general_formula(prob, seed, other_noise, tracking):
    A, B, Sigma, Gamma = prob
    n, m = B.shape
    rng = np.random.default_rng(seed)
    kw = {}
    if other_noise:
        kw["noise_cov"] = random_spd(rng, n, 10.0)
    if tracking:
        kw["ideal_state"] = rng.standard_normal(n)
        kw["ideal_input"] = rng.standard_normal(m)
    d = fpd.fpd_design(A, B, Sigma, Gamma, **kw)
    D = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=Sigma, Gamma=Gamma, k0=d.k0, **kw)
    # Two routes (Riccati closed form vs Lyapunov solve): 1e-10 relative (|D| >= 1e-3 floor).
    assert abs(D - d.kl_rate) <= 1e-10 * max(abs(D), 1e-3), (D, d.kl_rate)
    assert D >= 0  # a KL divergence rate


def test_kl_rate_regulation_defaults():
    A, B, Sigma, Gamma = problem(0)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    D1 = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=Sigma, Gamma=Gamma)
    D2 = fpd.kl_rate(
        A,
        B,
        d.K,
        d.controller_cov,
        Sigma=Sigma,
        Gamma=Gamma,
        noise_cov=Sigma,
        k0=np.zeros(2),
        ideal_state=np.zeros(3),
        ideal_input=0.0,
    )
    assert isinstance(D1, float) and D1 == D2
    assert abs(D1 - d.kl_rate) <= 1e-10 * D1


def test_stationary_covariance_solves_lyapunov():
    rng = np.random.default_rng(1)
    A, B, Sigma, Gamma = problem(1, n=4)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    Acl = A - B @ d.K
    W = random_spd(rng, 4, 10.0)
    X = stationary_covariance(Acl, W)
    assert np.array_equal(X, X.T)
    assert np.linalg.norm(Acl @ X @ Acl.T + W - X) <= 1e-12 * np.linalg.norm(X)


def test_stationary_covariance_without_noise_or_without_states():
    """A noise-free loop stays at its mean: the stationary covariance is exactly 0 (W is
    scaled by max|W| before the solve only when that is positive, so there is no 0/0), and a
    loop without states has an empty covariance."""
    Acl = np.array([[0.5, 0.2], [0.0, -0.3]])
    X = stationary_covariance(Acl, np.zeros((2, 2)))
    assert X.shape == (2, 2) and np.all(X == 0)
    assert stationary_covariance(np.zeros((0, 0)), np.zeros((0, 0))).shape == (0, 0)


# ---------------------------------------------------------------------------------------------
# The optimum minimises the KL rate


@settings(max_examples=15, deadline=None)
@given(design_problems(max_n=4, max_m=2), st.integers(0, 2**32 - 1))
def test_optimum_minimises_kl_rate(prob, seed):
    A, B, Sigma, Gamma = prob
    n, m = B.shape
    rng = np.random.default_rng(seed)
    Sn = random_spd(rng, n, 10.0)  # the optimum does not depend on the plant noise
    d = fpd.fpd_design(A, B, Sigma, Gamma, noise_cov=Sn)
    kw = dict(Sigma=Sigma, Gamma=Gamma, noise_cov=Sn)
    D0 = fpd.kl_rate(A, B, d.K, d.controller_cov, **kw)
    # First-order optimality leaves only round-off at tiny steps: slack 1e-11 |D0|.
    slack = 1e-11 * max(abs(D0), 1.0)
    for size in (1e-5, 1e-3, 1e-1, 1.0):
        for _ in range(6):
            dK = rng.standard_normal((m, n))
            dK *= size * max(np.linalg.norm(d.K), 1.0) / np.linalg.norm(dK)
            X = rng.standard_normal((m, m))
            G = spd_perturb(d.controller_cov, X / np.linalg.norm(X), size)
            DK = fpd.kl_rate(A, B, d.K + dK, d.controller_cov, **kw)
            DG = fpd.kl_rate(A, B, d.K, G, **kw)
            DKG = fpd.kl_rate(A, B, d.K + dK, G, **kw)
            assert DK >= D0 - slack, ("K", size, DK - D0)
            assert DG >= D0 - slack, ("G", size, DG - D0)
            assert DKG >= D0 - slack, ("K and G", size, DKG - D0)
            if size >= 1e-1:
                assert DG > D0 and DK > D0  # strict for visible steps


def test_ideal_covariance_is_not_optimal():
    """docs/mathematics.rst: the paper's Gamma as the controller covariance raises the KL
    rate."""
    for seed in range(5):
        A, B, Sigma, Gamma = problem(seed, n=3, m=2)
        d = fpd.fpd_design(A, B, Sigma, Gamma)
        D_opt = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=Sigma, Gamma=Gamma)
        D_gamma = fpd.kl_rate(A, B, d.K, Gamma, Sigma=Sigma, Gamma=Gamma)
        assert D_gamma > D_opt * (1 + 1e-6), (seed, D_opt, D_gamma)


# ---------------------------------------------------------------------------------------------
# Monte Carlo


def _logpdf_factory(cov):
    """Vectorised log N(X; mean, cov) over the last axis, factorised once."""
    Linv = np.linalg.inv(np.linalg.cholesky(cov))
    const = -np.sum(np.log(np.diag(np.linalg.cholesky(cov)))) - 0.5 * len(cov) * np.log(2 * np.pi)

    def logpdf(X, mean):
        Z = (X - mean) @ Linv.T
        return const - 0.5 * np.sum(Z * Z, axis=-1)

    return logpdf


def monte_carlo_kl(A, B, K, G, Sigma, Gamma, Sn, k0, x_r, u_r, *, runs, steps, burn, seed):
    """Simulate the randomised closed loop (all runs at once) and estimate the KL rate twice.

    ``cond``: the conditional KL of one step given the sampled state x_t,
    ``KL(c(.|x) || I_c) + E_u KL(N(Ax + Bu, Sn) || N(x_r, Sigma))`` in closed form.
    ``ratio``: the raw log-likelihood ratio of the sampled (u_t, x_{t+1}) given x_t.
    Each run's time average is one batch (runs are independent); returns
    ``[(mean, standard error) of cond, (mean, standard error) of ratio]``.
    """
    rng = np.random.default_rng(seed)
    n, m = B.shape
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    LG, LS = np.linalg.cholesky(G), np.linalg.cholesky(Sn)
    # Closed loop, all runs at once; keep the states after burn-in: X[t] = x_t, (steps+1, runs, n).
    X = np.empty((steps + 1, runs, n))
    V = rng.standard_normal((burn + steps, runs, m)) @ LG.T  # controller noise
    W = rng.standard_normal((burn + steps, runs, n)) @ LS.T  # plant noise
    U = np.empty((steps, runs, m))
    x = np.zeros((runs, n))
    for t in range(burn + steps):
        if t >= burn:
            X[t - burn] = x
        u = x @ (-K.T) + k0 + V[t]
        if t >= burn:
            U[t - burn] = u
        x = x @ A.T + u @ B.T + W[t]
    X[steps] = x
    Xt, Xn = X[:-1], X[1:]
    mu_u = Xt @ (-K.T) + k0
    # Conditional KL given x_t.
    const_c = 0.5 * (np.trace(Gi @ G) - m + np.linalg.slogdet(Gamma)[1] - np.linalg.slogdet(G)[1])
    const_s = 0.5 * (
        np.trace(Si @ Sn)
        - n
        + np.linalg.slogdet(Sigma)[1]
        - np.linalg.slogdet(Sn)[1]
        + np.trace(Si @ B @ G @ B.T)
    )
    du = mu_u - u_r
    dx = Xt @ A.T + mu_u @ B.T - x_r
    cond = (
        const_c
        + const_s
        + 0.5 * np.sum((du @ Gi) * du, axis=-1)
        + 0.5 * np.sum((dx @ Si) * dx, axis=-1)
    )
    # Raw log-likelihood ratio of the samples.
    lc, lic = _logpdf_factory(G), _logpdf_factory(Gamma)
    ls, lis = _logpdf_factory(Sn), _logpdf_factory(Sigma)
    ratio = lc(U, mu_u) - lic(U, u_r) + ls(Xn, Xt @ A.T + U @ B.T) - lis(Xn, x_r)
    out = []
    for s in (cond, ratio):
        batch = s.mean(axis=0)  # per-run time averages
        out.append((batch.mean(), batch.std(ddof=1) / np.sqrt(runs)))
    return out


def test_kl_rate_agrees_with_monte_carlo_at_optimum():
    A, B, Sigma, Gamma = problem(21, n=3, m=2, radius=1.1)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    assert np.max(np.abs(d.E)) < 0.9  # burn-in of 200 steps is ample
    zeros = (np.zeros(2), np.zeros(3), np.zeros(2))
    (mc, se), (mc2, se2) = monte_carlo_kl(
        A,
        B,
        d.K,
        d.controller_cov,
        Sigma,
        Gamma,
        Sigma,
        *zeros,
        runs=400,
        steps=1000,
        burn=200,
        seed=1,
    )
    assert se < 0.01 * d.kl_rate and se2 < 0.02 * d.kl_rate  # the check has power
    assert abs(mc - d.kl_rate) <= 4 * se, (mc, se, d.kl_rate)
    assert abs(mc2 - d.kl_rate) <= 4 * se2, (mc2, se2, d.kl_rate)
    # Power: the paper's covariance Gamma gives a KL rate the estimate clearly rejects.
    D_gamma = fpd.kl_rate(A, B, d.K, Gamma, Sigma=Sigma, Gamma=Gamma)
    assert abs(mc - D_gamma) > 10 * se


def test_kl_rate_agrees_with_monte_carlo_general_controller():
    """A non-optimal controller, with tracking, offset and noise_cov != Sigma."""
    A, B, Sigma, Gamma = problem(22, n=3, m=2, radius=0.95)
    rng = np.random.default_rng(5)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    K = d.K + 0.05 * rng.standard_normal(d.K.shape)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 0.9
    G = random_spd(rng, 2, 3.0)
    Sn = random_spd(rng, 3, 3.0)
    k0, x_r, u_r = rng.standard_normal(2), rng.standard_normal(3), rng.standard_normal(2)
    D = fpd.kl_rate(
        A, B, K, G, Sigma=Sigma, Gamma=Gamma, noise_cov=Sn, k0=k0, ideal_state=x_r, ideal_input=u_r
    )
    (mc, se), (mc2, se2) = monte_carlo_kl(
        A, B, K, G, Sigma, Gamma, Sn, k0, x_r, u_r, runs=400, steps=1000, burn=200, seed=2
    )
    assert se < 0.01 * D and se2 < 0.02 * D
    assert abs(mc - D) <= 4 * se, (mc, se, D)
    assert abs(mc2 - D) <= 4 * se2, (mc2, se2, D)


# ---------------------------------------------------------------------------------------------
# Non-stabilising feedback, bad inputs


def test_inf_for_non_stabilising_gain():
    A, B, Sigma, Gamma = problem(3, n=3, m=2, radius=1.3)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    kw = dict(Sigma=Sigma, Gamma=Gamma)
    assert fpd.kl_rate(A, B, np.zeros((2, 3)), d.controller_cov, **kw) == float("inf")
    assert fpd.kl_rate(A, B, -d.K, d.controller_cov, **kw) == float("inf")
    # Marginally stable (eigenvalue exactly 1) is not stabilising either.
    D = fpd.kl_rate([[1.0]], [[1.0]], [[0.0]], [[1.0]], Sigma=[[1.0]], Gamma=[[1.0]])
    assert D == float("inf") and isinstance(D, float)
    # ... and a stable plant made unstable by the feedback.
    assert fpd.kl_rate([[0.5]], [[1.0]], [[-0.6]], 1.0, Sigma=1.0, Gamma=1.0) == float("inf")
    assert np.isfinite(fpd.kl_rate([[0.5]], [[1.0]], [[-0.4]], 1.0, Sigma=1.0, Gamma=1.0))


def _kl_args():
    A, B, Sigma, Gamma = problem(4, n=3, m=2)
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    return dict(A=A, B=B, K=d.K, controller_cov=d.controller_cov, Sigma=Sigma, Gamma=Gamma)


@pytest.mark.parametrize(
    "arg, value, exc, match",
    [
        ("A", np.ones((3, 2)), fpd.FPDDimensionError, r"A must be square"),
        ("A", np.full((3, 3), np.nan), fpd.FPDValueError, r"A must be finite"),
        ("B", np.ones((2, 2)), fpd.FPDDimensionError, r"B must be \(3, \?\), got \(2, 2\)"),
        ("K", np.ones((3, 2)), fpd.FPDDimensionError, r"K must be \(2, 3\), got \(3, 2\)"),
        ("K", np.ones(6), fpd.FPDDimensionError, r"K must be a 2-D array"),
        ("K", "gain", fpd.FPDArgumentError, r"K must be a 2-D array of real numbers"),
        (
            "controller_cov",
            np.ones((3, 3)),
            fpd.FPDDimensionError,
            r"controller_cov must be \(2, 2\), got \(3, 3\)",
        ),
        (
            "controller_cov",
            [[1.0, 0.5], [0.0, 1.0]],
            fpd.FPDValueError,
            r"controller_cov must be symmetric",
        ),
        (
            "controller_cov",
            [[1.0, 0.0], [0.0, -1.0]],
            fpd.FPDValueError,
            r"controller_cov must be positive definite, got smallest eigenvalue -1",
        ),
        (
            "controller_cov",
            np.zeros((2, 2)),
            fpd.FPDValueError,
            r"controller_cov must be positive definite",
        ),
        ("Sigma", np.eye(2), fpd.FPDDimensionError, r"Sigma must be \(3, 3\), got \(2, 2\)"),
        ("Sigma", -np.eye(3), fpd.FPDValueError, r"Sigma must be positive definite"),
        ("Gamma", [[1.0, np.inf], [np.inf, 1.0]], fpd.FPDValueError, r"Gamma must be finite"),
        ("Gamma", [[1.0, 2.0], [0.0, 1.0]], fpd.FPDValueError, r"Gamma must be symmetric"),
        ("Gamma", np.eye(3), fpd.FPDDimensionError, r"Gamma must be \(2, 2\), got \(3, 3\)"),
        (
            "noise_cov",
            np.diag([1.0, 1.0, -1.0]),
            fpd.FPDValueError,
            r"noise_cov must be positive definite",
        ),
        ("noise_cov", np.eye(2), fpd.FPDDimensionError, r"noise_cov must be \(3, 3\)"),
        ("k0", np.ones(3), fpd.FPDDimensionError, r"k0 must be \(2,\), got \(3,\)"),
        ("k0", [np.nan, 0.0], fpd.FPDValueError, r"k0 must be finite"),
        ("ideal_state", np.ones(2), fpd.FPDDimensionError, r"ideal_state must be \(3,\)"),
        ("ideal_input", "zero", fpd.FPDArgumentError, r"ideal_input must be a vector"),
    ],
)
def test_kl_rate_bad_inputs(arg, value, exc, match):
    kw = _kl_args()
    kw[arg] = value
    A, B, K, G = kw.pop("A"), kw.pop("B"), kw.pop("K"), kw.pop("controller_cov")
    with pytest.raises(exc, match=match):
        fpd.kl_rate(A, B, K, G, **kw)


def test_overflow_is_a_project_error_without_numpy_warnings():
    """An overflowing closed loop A - BK (here inf - inf), an overflowing noise B G B' + Σn
    (with a finite A - BK) and an overflowing stationary covariance are each reported as
    FPDValueError saying what overflowed, with no numpy RuntimeWarning on the way."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            fpd.FPDValueError,
            match=r"A - B K or B controller_cov B' \+ "
            r"noise_cov overflows: A, B, K or controller_cov is too large",
        ):
            fpd.kl_rate(
                [[0.5]], [[2.0, 2.0]], [[1e308], [-1e308]], np.eye(2), Sigma=1.0, Gamma=np.eye(2)
            )
        with pytest.raises(fpd.FPDValueError, match=r"B controller_cov B' \+ noise_cov"):
            fpd.kl_rate([[0.5]], [[1e200]], [[0.0]], 1.0, Sigma=1.0, Gamma=1.0)
        with pytest.raises(
            fpd.FPDValueError,
            match=r"the stationary state covariance "
            r"overflows: the closed loop A - B K is too close to instability",
        ):
            fpd.kl_rate([[0.999]], [[1.0]], [[0.0]], 1.0, Sigma=1.0, Gamma=1.0, noise_cov=1e307)
        # an overflowing noise whose entries are inf - inf (nan), not only inf
        with pytest.raises(fpd.FPDValueError, match=r"B controller_cov B' \+ noise_cov"):
            fpd.kl_rate(
                0.5 * np.eye(2),
                [[1e300, 1e300], [1e300, -1e300]],
                np.zeros((2, 2)),
                1e10 * np.eye(2),
                Sigma=np.eye(2),
                Gamma=np.eye(2),
            )


def test_sparse_closed_loop_errors_name_the_argument_and_the_overflow():
    """The sparse branch reports bad input and an overflowing A - B K in its own words, as
    the dense one does, without numpy warnings."""
    sp = scipy.sparse
    kw = dict(Sigma=1.0, Gamma=np.eye(1))
    with pytest.raises(fpd.FPDValueError, match=r"^A must be finite, got NaN or Inf entries"):
        fpd.kl_rate(sp.csr_matrix([[np.nan]]), sp.csr_matrix([[1.0]]), [[0.1]], 1.0, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            fpd.FPDValueError,
            match=r"^A - B K overflows: A, B or K is too "
            r"large$",
        ):
            fpd.kl_rate(
                sp.csr_matrix([[0.5]]),
                sp.csr_matrix([[2.0, 2.0]]),
                sp.csr_matrix([[1e308], [-1e308]]),
                np.eye(2),
                Sigma=1.0,
                Gamma=np.eye(2),
            )


@pytest.mark.parametrize("n", [3, 12])
def test_kl_rate_with_noise_near_the_float_maximum_is_exact_or_an_overflow_error(n):
    """A = a I, K = 0, G = Gamma = 1: Px = Σn / (1 - a²), so D = ½[tr Σn - n - ln|Σn|]
    + ½ tr Σn a² / (1 - a²). scipy's Lyapunov solver for n >= 10 returned a solution scaled
    down by LAPACK's overflow guard (D = 0.0 here); the rate must be exact while Px is finite,
    and an overflow error when it is not."""
    T = np.eye(n) - 0.4 * np.eye(n, k=1) - 0.4 * np.eye(n, k=-1)  # SPD
    B, K = np.zeros((n, 1)), np.zeros((1, n))
    for a, c in [(0.5, 1e300), (0.9, 1e306)]:
        S = c * T
        D_ref = 0.5 * (np.trace(S) - n - np.linalg.slogdet(S)[1]) + 0.5 * np.trace(S) * a**2 / (
            1 - a**2
        )
        D = fpd.kl_rate(a * np.eye(n), B, K, 1.0, Sigma=np.eye(n), Gamma=1.0, noise_cov=S)
        assert D == pytest.approx(D_ref, rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(fpd.FPDValueError, match=r"stationary state covariance overflows"):
            fpd.kl_rate(
                0.999 * np.eye(n), B, K, 1.0, Sigma=np.eye(n), Gamma=1.0, noise_cov=1e306 * T
            )


def _chain_trace(n, d, w):
    """``tr Px = sum_j ||A^j||_F^2`` of ``A = d I + w S`` (S the shift) with ``W = I``:
    ``A^j = sum_k C(j, k) d^(j-k) w^k S^k``, so ``||A^j||_F^2 = sum_k (n - k) (C(j, k)
    d^(j-k) w^k)^2``; summed term by term (positive terms) until they are below 1e-18."""
    import math

    total, j = 0.0, 0
    while True:
        t = sum(
            (n - k) * (math.comb(j, k) * d ** (j - k) * w**k) ** 2 for k in range(min(j, n - 1) + 1)
        )
        total += t
        if j > n and t < 1e-18 * total:
            return total
        j += 1


def test_kl_rate_of_non_normal_loops_and_of_eigenvalues_near_minus_one_is_accurate():
    """The dense rate of a Schur-stable loop is exact also where scipy's Lyapunov solver
    (bilinear method) is not: strongly non-normal chains d I + w S (scipy's trace was ten
    orders of magnitude too small for the 10-node chain 0.99 I + 10 S, 5e-6 off for
    0.5 I + 3 S on 20 nodes, and negative KL rates for larger w), and a symmetric loop with
    eigenvalues near -1 (scipy: 3.5e-5 off). A covariance that overflows is the documented
    FPDValueError, not a scipy ValueError or LinAlgError, and no warning is emitted."""
    zeros = dict(B=lambda n: np.zeros((n, 1)), K=lambda n: np.zeros((1, n)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for n, d, w in [(10, 0.99, 10.0), (20, 0.5, 3.0), (12, 0.5, 1e10)]:
            A = d * np.eye(n) + w * np.eye(n, k=1)
            D = fpd.kl_rate(A, zeros["B"](n), zeros["K"](n), 1.0, Sigma=np.eye(n), Gamma=1.0)
            assert D == pytest.approx(0.5 * (_chain_trace(n, d, w) - n), rel=1e-10), (n, d, w)
        n = 12
        lam = (1 - 1e-6) * np.linspace(-1.0, 1.0, n)
        Q = np.linalg.qr(np.random.default_rng(1).standard_normal((n, n)))[0]
        D = fpd.kl_rate(
            Q @ np.diag(lam) @ Q.T, zeros["B"](n), zeros["K"](n), 1.0, Sigma=np.eye(n), Gamma=1.0
        )
        assert D == pytest.approx(0.5 * (np.sum(1 / (1 - lam**2)) - n), rel=1e-9)
        for n, w in [(12, 1e15), (2, 1e155)]:  # Px ~ w^(2n-2): overflows
            with pytest.raises(
                fpd.FPDValueError,
                match=r"the stationary state covariance "
                r"overflows",
            ):
                fpd.kl_rate(
                    0.5 * np.eye(n) + w * np.eye(n, k=1),
                    zeros["B"](n),
                    zeros["K"](n),
                    1.0,
                    Sigma=np.eye(n),
                    Gamma=1.0,
                )


# ---------------------------------------------------------------------------------------------
# Noise sources many orders of magnitude apart


def _diagonal_loop_rate(a, W, Sigma, noise_cov, G, Gamma):
    """The rate of the decoupled loop x'_i = a_i x_i + noise (K = 0) in closed form:
    Px = diag(W_ii / (1 - a_i^2))."""
    n, m = len(a), G.shape[0]
    Px = np.diag(np.diag(W) / (1 - a * a))
    Si = np.linalg.inv(Sigma)
    ld = lambda M: np.linalg.slogdet(M)[1]  # noqa: E731
    state = 0.5 * (np.trace(Si @ noise_cov) - n + ld(Sigma) - ld(noise_cov))
    state += 0.5 * np.trace(Si @ (Px - noise_cov))
    return state + 0.5 * (np.trace(np.linalg.solve(Gamma, G)) - m + ld(Gamma) - ld(G))


def test_kl_rate_with_noise_sources_orders_of_magnitude_apart_is_exact():
    """Each covariance is well conditioned on its own (noise_cov spans 1e6, Sigma 1e15), but
    the loop's noise B G B' + noise_cov spans 18 orders: 1e12 on a fast node, 1e-6 on a slow
    one (pole 0.99995) that carries most of the rate. The doubling used to stop when the
    largest entry had converged, and the rate was 90 % low; now it is the closed form."""
    a = np.array([0.2, -0.6, 0.99995])
    B, K = np.eye(3, 1), np.zeros((1, 3))
    noise_cov, G = np.diag([1.0, 1e-3, 1e-6]), np.array([[1e12]])
    Sigma, Gamma = np.diag([1e9, 1e-3, 1e-6]), np.array([[1e12]])
    ref = _diagonal_loop_rate(a, B @ G @ B.T + noise_cov, Sigma, noise_cov, G, Gamma)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        D = fpd.kl_rate(np.diag(a), B, K, G, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov)
    assert D == pytest.approx(ref, rel=1e-12)


def test_output_feedback_evaluation_with_noise_orders_of_magnitude_apart_is_exact():
    """evaluate_output_feedback on A = diag(-0.3, 0.9999), one sensor on the fast state with
    noise RN = 1e20 fed back by the static controller u = -0.5 y + v: the loop's noise spans
    20 orders (QN = I). The slow state's variance 1/(1 - 0.9999^2) came out about 1 % of it
    and the rate far too low; now both are the closed form
    (x1' = (a1 - 0.5) x1 - 0.5 e + v + w1)."""
    import control

    A = np.diag([-0.3, 0.9999])
    plant = control.ss(A, [[1.0], [0.0]], [[1.0, 0.0]], 0, dt=1)
    ctrl = control.ss([], [], [], [[-0.5, 1.0]], dt=1)
    Sigma, Gamma = np.diag([1e12, 1.0]), np.array([[1e20]])
    QN, RN = np.eye(2), np.array([[1e20]])
    ev = fpd.evaluate_output_feedback(plant, ctrl, Sigma=Sigma, Gamma=Gamma, QN=QN, RN=RN)
    a = np.array([-0.8, 0.9999])  # closed-loop poles
    W = np.diag([1.0 + 0.25 * 1e20 + 1.0, 1.0])  # w, -0.5 e, v on x1; w on x2
    assert ev.state_cov[1, 1] == pytest.approx(1 / (1 - 0.9999**2), rel=1e-12)
    assert ev.state_cov[0, 0] == pytest.approx(W[0, 0] / (1 - 0.64), rel=1e-12)
    # mean control -0.5 (x1 + e): Pmu = 0.25 (Px_11 + RN); G = 1
    Pmu = 0.25 * (W[0, 0] / (1 - 0.64) + 1e20)
    G = np.eye(1)
    ref = _diagonal_loop_rate(a, W, Sigma, QN, G, Gamma) + 0.5 * Pmu / 1e20
    assert ev.kl_rate == pytest.approx(ref, rel=1e-12)

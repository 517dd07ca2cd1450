"""The stationary-covariance solvers (fpd_control.numerics.lyapunov): the dense doubling in a
balanced basis with its residual check, and the certificate of the sparse series."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from references import exact_lyapunov

import fpd_control as fpd
from fpd_control.numerics import lyapunov
from fpd_control.numerics.lyapunov import series_bound, stationary_covariance

# ---------------------------------------------------------------------------------------------
# Dense: noise sources many orders of magnitude apart


def test_coupled_loop_with_noise_18_orders_apart_equals_the_exact_solution():
    """A quiet slow node (noise 1e-6, pole 0.9999) drives a loud fast one (noise 1e12, pole
    0.1) through a third: X spans 17 orders of magnitude. The doubling used to stop when the
    largest entry had converged, long before the quiet node's variance (off by 99 %); now
    every entry equals the exact rational solution to 1e-12 of sqrt(X_ii X_jj)."""
    A = np.array([[0.9999, 0.0, 0.0], [0.3, -0.5, 0.0], [0.0, 0.5, 0.1]])
    W = np.diag([1e-6, 1.0, 1e12])
    exact = np.array([[float(v) for v in row] for row in exact_lyapunov(A, W)])
    X = stationary_covariance(A, W)
    scale = np.sqrt(np.outer(np.diag(exact), np.diag(exact)))
    assert np.max(np.abs(X - exact) / scale) <= 1e-12
    assert np.array_equal(X, X.T)


def test_noise_far_below_the_float_range_is_solved_in_its_own_scale():
    """Noise variances 1e-300 and 1e300 on decoupled nodes (poles 0.5 and 0.999): the balanced
    basis (powers of two) keeps both representable and exact, X_ii = W_ii / (1 - a_i^2)."""
    a = np.array([0.5, 0.999])
    W = np.diag([1e-300, 1e300])
    X = stationary_covariance(np.diag(a), W)
    np.testing.assert_allclose(np.diag(X), np.diag(W) / (1 - a * a), rtol=1e-13)
    assert X[0, 1] == 0


# ---------------------------------------------------------------------------------------------
# Dense: the residual check


def _rotated_non_normal(seed=9):
    """``Q T Q'``, ``T`` upper triangular with eigenvalues ``±(1 - 1e-7)``, ``±0.5`` and a
    coupling of 30: a Lyapunov equation double precision does not resolve."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.standard_normal((4, 4)))[0]
    T = np.diag([1 - 1e-7, -(1 - 1e-7), 0.5, -0.5]) + np.triu(rng.standard_normal((4, 4)), 1) * 30
    return Q @ T @ Q.T


def test_a_loop_double_precision_cannot_resolve_is_refused_by_the_residual_check():
    """On this rotated non-normal loop the doubling's trace is 38 % off the exact rational
    one (and was returned silently, as was scipy's): its relative residual is 0.08, far above
    1e-8, and the residual bounds the error only by far more than 100 %, so both
    stationary_covariance and kl_rate refuse, saying why."""
    A = _rotated_non_normal()
    assert max(abs(np.linalg.eigvals(A))) < 1 - 1e-8
    n = A.shape[0]
    exact = float(sum(exact_lyapunov(A, np.eye(n))[i][i] for i in range(n)))
    basis = lyapunov._balanced_basis(A, np.eye(n))
    unchecked = lyapunov._doubling(basis.A, basis.W)
    assert abs(np.trace(unchecked.X) / exact - 1) > 0.3  # why a check is needed
    match = (
        r"^the stationary covariance \(Lyapunov equation X = Acl X Acl' \+ W\) did not "
        r"converge to working accuracy in \d+ doublings: its relative residual is 0.0\d+ "
        r"\(above 1e-08\), and the residual bounds its error only by .* relative"
    )
    with pytest.raises(fpd.FPDValueError, match=match):
        stationary_covariance(A, np.eye(n))
    with pytest.raises(fpd.FPDValueError, match=match):
        fpd.kl_rate(A, np.zeros((n, 1)), np.zeros((1, n)), 1.0, Sigma=np.eye(n), Gamma=1.0)


def test_a_failed_check_with_a_useful_bound_warns_with_a_bound_that_holds():
    """A solution 1e-5 too large (X = (1 + 1e-5) X_exact, as a doubling stopped early would
    leave) has the residual 1e-5 W: its relative residual is above the limit, and the bound
    delta = ||L⁻¹ R L⁻ᵀ||_F = 1e-5 sqrt(n) covers the true relative error 1e-5: an
    FPDWarning gives it. At 10 times the exact solution the bound exceeds 1: refused."""
    A = np.array([[0.5, 0.2, 0.0], [0.0, -0.3, 0.1], [0.1, 0.0, 0.4]])
    W = np.diag([1.0, 2.0, 0.5])
    exact = np.array([[float(v) for v in row] for row in exact_lyapunov(A, W)])
    basis = lyapunov._Basis(A, W, np.ones(3))
    off = (1 + 1e-5) * exact
    doubled = lyapunov._Doubled(off, 7, lyapunov._relative_residual(A, off, W))
    assert doubled.residual > lyapunov.RESIDUAL_LIMIT
    with pytest.warns(fpd.FPDWarning, match=r"X is within a factor 1 \+- ([0-9.e-]+) of") as rec:
        lyapunov._check_residual(basis, doubled)
    bound = float(str(rec[0].message).split("factor 1 +- ")[1].split(" ")[0])
    assert 1e-5 <= bound <= 2e-5
    wrong = lyapunov._Doubled(10 * exact, 7, lyapunov._relative_residual(A, 10 * exact, W))
    with pytest.raises(fpd.FPDValueError, match=r"bounds its error only by"):
        lyapunov._check_residual(basis, wrong)


def test_converged_solutions_pass_the_check_silently():
    """Random well-conditioned loops, a symmetric loop with eigenvalues 1e-6 from +-1 and the
    non-normal chain 0.5 I + 1e10 S pass the residual check without a warning, and agree
    with scipy's solver where that is accurate (n < 10, well conditioned)."""
    rng = np.random.default_rng(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for n in (3, 6, 9):
            M = rng.standard_normal((n, n))
            A = 0.9 * M / max(abs(np.linalg.eigvals(M)))
            L = rng.standard_normal((n, n))
            W = L @ L.T + np.eye(n)
            X = stationary_covariance(A, W)
            np.testing.assert_allclose(
                X, scipy.linalg.solve_discrete_lyapunov(A, W), rtol=1e-9, atol=1e-12
            )
        Q = np.linalg.qr(rng.standard_normal((12, 12)))[0]
        lam = (1 - 1e-6) * np.linspace(-1.0, 1.0, 12)
        X = stationary_covariance(Q @ np.diag(lam) @ Q.T, np.eye(12))
        assert np.trace(X) == pytest.approx(np.sum(1 / (1 - lam**2)), rel=1e-9)
        stationary_covariance(0.5 * np.eye(12) + 1e10 * np.eye(12, k=1), np.eye(12))


# ---------------------------------------------------------------------------------------------
# Sparse: the certificate of the series


def _weighted_norm(Ap, d):
    """``||D^½ A^p D^-½||_2``, densely."""
    s = np.sqrt(d)
    return np.linalg.norm(s[:, None] * Ap / s[None, :], 2)


@pytest.mark.parametrize(
    "loop",
    ["contraction", "chain", "jordan", "nilpotent", "rotations"],
)
def test_series_bound_is_a_contraction_of_the_stated_power_in_the_stated_norm(loop):
    """series_bound's (p, c, d): ||D^½ Acl^p D^-½||_2 <= c < 1, checked densely (Euclidean
    when d is None), and sum_k ||Acl^k||_d^2 <= gain < inf. The loops:
    a contraction (Euclidean; p = 64 minimises c^(1/p)), the chain 0.99 I + S behind a fast
    node (weighted p = 1: its Euclidean powers grow to 4e5 by p = 64), a Jordan block
    [[0.6, 1e17], [0, 0.6]] (weighted), a nilpotent shift of 40 nodes (c = 0 at p = 64: the
    power vanishes) and a chain of rotations 1.386 [[1, 1], [-1, -0.5]] whose |Acl| has
    spectral radius 2.5 (weighted, p = 64)."""
    if loop == "contraction":
        A = np.diag(np.linspace(0.1, 0.8, 6)) + 0.1 * np.eye(6, k=1)
    elif loop == "chain":
        A = scipy.linalg.block_diag([[0.1]], 0.99 * np.eye(5) + np.eye(5, k=-1))
    elif loop == "jordan":
        A = scipy.linalg.block_diag(*[np.array([[0.6, 1e17], [0.0, 0.6]])] * 3)
    elif loop == "nilpotent":
        A = np.eye(40, k=1)
    else:
        A = scipy.linalg.block_diag(*[1.386 * np.array([[1.0, 1.0], [-1.0, -0.5]])] * 4)
        for i in range(1, 4):
            A[2 * i, 2 * i - 2] = 3.0
    b = series_bound(scipy.sparse.csr_matrix(A))
    expected = {"contraction": (64, None), "chain": (1, "w"), "jordan": (1, "w")}
    expected.update({"nilpotent": (64, None), "rotations": (64, "w")})
    p, kind = expected[loop]
    assert b.certified and b.p == p and (b.weights is None) == (kind is None)
    Ap = np.linalg.matrix_power(A, b.p)
    d = np.ones(A.shape[0]) if b.weights is None else b.weights
    assert _weighted_norm(Ap, d) <= b.c * (1 + 1e-12) < 1
    total, Ak, s = 0.0, np.eye(A.shape[0]), np.sqrt(d)
    for _ in range(3000):  # sum_k ||Acl^k||_d^2, which bounds what dropped entries can do
        total += np.linalg.norm(s[:, None] * Ak / s[None, :], 2) ** 2
        Ak = A @ Ak
    assert total <= b.gain < np.inf


def test_series_bound_without_a_certificate_says_why():
    """A loop with spectral radius 1 (a cyclic shift) has no contraction in any norm:
    certified is False, and the note names what was tried."""
    b = series_bound(scipy.sparse.csr_matrix(np.roll(np.eye(5), 1, axis=0)))
    assert not b.certified
    assert "no power Acl^p (p <= 64 within the fill budget) contracts" in b.note

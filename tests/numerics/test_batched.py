"""The stacked kernels of :mod:`fpd_control.numerics.batched` against scipy and against the
plain formulas they shortcut (the tail test of the Stein doubling, the one-input products)."""

import numpy as np
import pytest
import scipy.linalg
from strategies import random_spd, random_stabilizable

from fpd_control.numerics import batched, riccati


def _term_rule_doubling(A, W, tol=1e-14, max_iter=60):
    """Smith's doubling stopped only by the size of its last term (the rule before the tail
    test), one problem at a time: ``(X, converged)``."""
    X, Ak = W.astype(float), A.astype(float)
    for _ in range(max_iter):
        term = Ak.T @ X @ Ak
        X = X + term
        if not np.all(np.isfinite(X)):
            return None, False
        if np.linalg.norm(term) <= tol * np.linalg.norm(X):
            return (X + X.T) / 2, True
        Ak = Ak @ Ak
    return None, False


def _nonnormal_stack(rng, count, n, cond):
    """``count`` stable ``(n, n)`` matrices ``S D S^-1`` with ``cond(S) ~ cond`` and spectral
    radii uniform in [0.05, 0.99]."""
    out = []
    for rho in rng.uniform(0.05, 0.99, count):
        U, _ = np.linalg.qr(rng.standard_normal((n, n)))
        V, _ = np.linalg.qr(rng.standard_normal((n, n)))
        S = U @ np.diag(np.logspace(0, np.log10(cond), n)) @ V
        D = np.diag(rho * rng.uniform(-1, 1, n))
        D[0, 0] = rho
        out.append(S @ D @ np.linalg.inv(S))
    return np.stack(out)


@pytest.mark.parametrize("n, cond", [(1, 1.0), (2, 10.0), (4, 1e3), (6, 1e2)])
def test_stein_doubling_with_the_tail_test_matches_scipy_and_the_term_rule(n, cond):
    rng = np.random.default_rng(n)
    A = _nonnormal_stack(rng, 60, n, cond)
    W = np.stack([random_spd(rng, n) for _ in range(60)])
    d = np.logspace(-6, 0, n)
    W[:10] *= np.outer(d, d)  # ill-conditioned weights (cond ~ 1e12)
    W[10:20] = np.outer(*2 * [rng.standard_normal(n)])  # rank one
    X, ok = batched.stein_doubling(A, W)
    assert ok.all()
    for k in range(60):
        ref = scipy.linalg.solve_discrete_lyapunov(A[k].T, W[k])
        scale = np.abs(ref).max()
        np.testing.assert_allclose(X[k], ref, rtol=0, atol=1e-9 * cond**2 * scale)
        old, old_ok = _term_rule_doubling(A[k], W[k])
        assert old_ok
        np.testing.assert_allclose(X[k], old, rtol=0, atol=1e-13 * np.abs(old).max())


def test_stein_doubling_tail_test_never_certifies_an_unstable_matrix():
    rng = np.random.default_rng(1)
    A = _nonnormal_stack(rng, 20, 4, 1e2)
    A[::3] *= 1.02 / np.max(np.abs(np.linalg.eigvals(A[::3])), axis=1)[:, None, None]
    W = np.stack([random_spd(rng, 4) for _ in range(20)])
    with np.errstate(all="ignore"):
        X, ok = batched.stein_doubling(A, W)
    unstable = np.max(np.abs(np.linalg.eigvals(A)), axis=1) > 1
    assert unstable.sum() == 7
    assert ok.tolist() == (~unstable).tolist()
    assert np.all(np.isnan(X[unstable]))


def test_stein_doubling_tail_test_saves_a_doubling(monkeypatch):
    """At spectral radius 0.5 the powers fall below 1e-7 a doubling before the last term falls
    below 1e-14 of the sum: the result is the same to the rounding, one doubling fewer."""
    A = np.array([[[0.5, 0.3], [0.0, 0.4]]])
    W = np.eye(2)[None]
    steps, Hc = [], batched._Hc
    monkeypatch.setattr(batched, "_Hc", lambda M: steps.append(1) or Hc(M))  # once a doubling
    X, ok = batched.stein_doubling(A, W)
    old, _ = _term_rule_doubling(A[0], W[0])
    Ak, term_rule_steps = A[0], 1
    while np.linalg.norm(Ak.T @ Ak) > 1e-14 * np.linalg.norm(W[0]):  # the term rule's count
        Ak, term_rule_steps = Ak @ Ak, term_rule_steps + 1
    assert ok[0] and len(steps) == term_rule_steps - 1 == 5
    np.testing.assert_allclose(X[0], old, rtol=1e-15)
    ref = scipy.linalg.solve_discrete_lyapunov(A[0].T, W[0])
    np.testing.assert_allclose(X[0], ref, rtol=1e-14)


@pytest.mark.parametrize("m", [1, 2])
def test_thin_products_and_residual_shortcuts_equal_the_products(m):
    rng = np.random.default_rng(m)
    B, K = rng.standard_normal((50, 4, m)), rng.standard_normal((50, m, 4))
    np.testing.assert_array_equal(batched.thin_matmul(B, K), B @ K)
    np.testing.assert_array_equal(
        batched.thin_matmul(np.swapaxes(K, 1, 2), K[:, :, :m]), np.swapaxes(K, 1, 2) @ K[:, :, :m]
    )
    A = rng.standard_normal((50, 4, 4))
    Q = np.stack([random_spd(rng, 4) for _ in range(50)])
    R = np.stack([random_spd(rng, m) for _ in range(50)])
    P = np.stack([random_spd(rng, 4) for _ in range(50)])
    rel = batched.relative_residual(A, B, Q, R, P)
    for k in (0, 17, 49):
        BtP = B[k].T @ P[k]
        G = np.linalg.solve(R[k] + BtP @ B[k], BtP @ A[k])
        res = Q[k] + A[k].T @ P[k] @ A[k] - (BtP @ A[k]).T @ G - P[k]
        expected = np.abs(res).sum() / max(np.abs(P[k]).sum(), np.abs(Q[k]).sum())
        np.testing.assert_allclose(rel[k], expected, rtol=1e-10)


def test_conj_transpose_is_a_view_of_real_stacks_and_conjugates_complex_ones():
    M = np.arange(24.0).reshape(2, 3, 4)
    T = batched.conj_transpose(M)
    assert T.shape == (2, 4, 3) and np.shares_memory(T, M)
    np.testing.assert_array_equal(T, np.swapaxes(M, 1, 2))
    Z = M + 1j * M[::-1]
    np.testing.assert_array_equal(batched.conj_transpose(Z), np.conj(np.swapaxes(Z, 1, 2)))
    S = Z[:, :3, :3]
    np.testing.assert_array_equal(
        batched.hermitian_part(S), (S + np.conj(np.swapaxes(S, 1, 2))) / 2
    )


def test_newton_residuals_are_those_of_the_returned_solutions():
    """``residuals=True``: where a residual is reported it is the returned solution's (not a
    stale one of an earlier step), and the acceptance of a warm start uses it unchanged."""
    rng = np.random.default_rng(7)
    pairs = [random_stabilizable(rng, 4, 1) for _ in range(40)]
    A, B = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    Q = np.broadcast_to(np.eye(4), (40, 4, 4)).copy()
    R = np.ones((40, 1, 1))
    P_star = np.stack(
        [scipy.linalg.solve_discrete_are(a, b, np.eye(4), np.ones((1, 1))) for a, b in pairs]
    )
    # warm starts from near (one step, a residual check) to far (several steps)
    P0 = P_star * (1 + np.logspace(-9, -1, 40)[:, None, None])
    P, done, res = batched.newton_kleinman_batched(A, B, Q, R, P0, 1e-12, 8, residuals=True)
    assert done.all()
    have = np.flatnonzero(np.isfinite(res))
    assert 0 < have.size < 40  # some accepted by their residual, some by their change
    np.testing.assert_array_equal(res[have], batched.relative_residual(A, B, Q, R, P)[have])
    np.testing.assert_allclose(P, P_star, rtol=1e-10)
    P2, done2 = batched.newton_kleinman_batched(A, B, Q, R, P0, 1e-12, 8)
    np.testing.assert_array_equal(P2, P)
    K, Pb, _ = riccati.solve_riccati_batched(A, B, Q, R, P0=P0, eigenvalues=False)
    np.testing.assert_array_equal(Pb, P)


def test_positive_definite_by_cholesky_agrees_with_the_eigenvalues():
    rng = np.random.default_rng(11)
    M = np.stack([random_spd(rng, 4) for _ in range(30)])
    M[3] *= 1e-12  # tiny, still definite
    M[4] = np.diag([1.0, 1.0, 1.0, 1e-14])  # nearly singular, still definite
    assert riccati._positive_definite(M).all()
    assert np.all(np.linalg.eigvalsh(M)[:, 0] > 0)
    M[7] = np.diag([1.0, 2.0, -1e-9, 3.0])  # indefinite: the stack's factorisation fails
    M[9] = -M[9]
    pd = riccati._positive_definite(M)
    assert not pd[7] and not pd[9] and pd.sum() == 28
    np.testing.assert_array_equal(pd, np.linalg.eigvalsh(M)[:, 0] > 0)
    Z = M + 0.01j * (np.triu(M, 1) - np.swapaxes(np.triu(M, 1), 1, 2))  # Hermitian
    np.testing.assert_array_equal(riccati._positive_definite(Z), np.linalg.eigvalsh(Z)[:, 0] > 0)
    assert riccati._positive_definite(Z[:3]).all()


def test_stein_doubling_never_certifies_an_unstable_matrix_a_weight_cannot_see():
    """A weight blind to an unstable (or unit-modulus) mode makes every term of the series
    vanish there: the last-term test alone would call ``A`` stable."""
    A = np.stack([np.diag([0.5, 2.0]), [[0.0, -1.0], [1.0, 0.0]], 2 * np.eye(2), np.diag([1, 0.5])])
    W = np.stack([np.diag([1.0, 0.0]), np.zeros((2, 2)), np.zeros((2, 2)), np.diag([0.0, 1.0])])
    with np.errstate(all="ignore"):
        X, ok = batched.stein_doubling(A, W)
    assert not ok.any()
    assert np.all(np.isnan(X))
    X, ok = batched.stein_doubling(0.4 * A[:1], W[:1])  # the same weight, a stable matrix
    assert ok[0]
    np.testing.assert_allclose(X[0], scipy.linalg.solve_discrete_lyapunov(0.4 * A[0].T, W[0]))


def test_newton_steps_from_a_gain_blind_to_an_unstable_mode_are_not_a_stabilising_solution():
    """``Q = 0`` and ``P0 = 0``: the gain is zero, the Stein weight zero; the stacked solver must
    still return the stabilising solution (P = 3 for A = 2, B = Q + 1 = R = 1)."""
    A, B, R = np.full((1, 1, 1), 2.0), np.ones((1, 1, 1)), np.ones((1, 1, 1))
    K, P, _ = riccati.solve_riccati_batched(
        A, B, np.zeros((1, 1, 1)), R, P0=np.zeros((1, 1, 1)), eigenvalues=False
    )
    np.testing.assert_allclose(P[0], [[3.0]], rtol=1e-12)
    assert abs(A[0, 0, 0] - K[0, 0, 0]) < 1


def _solved_stack(rng, count):
    """``count`` stabilisable 3-state, 2-input problems (writable stacks) and scipy's P."""
    A, B = zip(*(random_stabilizable(rng, 3, 2) for _ in range(count)), strict=True)
    A, B = np.stack(A), np.stack(B)
    Q = np.broadcast_to(np.eye(3), (count, 3, 3)).copy()
    R = np.broadcast_to(np.eye(2), (count, 2, 2)).copy()
    P = np.stack([scipy.linalg.solve_discrete_are(*p) for p in zip(A, B, Q, R, strict=True)])
    return A, B, Q, R, P


def test_newton_steps_on_a_stack_survive_one_problem_with_a_singular_gain_system():
    """``R + B'PB`` exactly singular in one problem (``R`` and ``B'PB`` cancel) must leave
    that problem unsolved, not every problem of the stack."""
    A, B, Q, R, P0 = _solved_stack(np.random.default_rng(5), 6)
    B[0] = 0.0
    R[0] = np.diag([1.0, 0.0])  # R + B'P B = diag(1, 0)
    P, ok = batched.newton_kleinman_batched(A, B, Q, R, P0, None, 8)
    assert ok.tolist() == [False] + [True] * 5
    np.testing.assert_allclose(P[1:], P0[1:], rtol=1e-9, atol=0)


def test_relative_residual_of_a_stack_is_inf_only_for_the_problem_with_a_singular_system():
    A, B, Q, R, P = _solved_stack(np.random.default_rng(6), 4)
    B[2], R[2] = 0.0, np.diag([1.0, 0.0])  # R + B'PB singular
    rel = batched.relative_residual(A, B, Q, R, P)
    assert np.isinf(rel[2]) and np.all(rel[[0, 1, 3]] < 1e-12)

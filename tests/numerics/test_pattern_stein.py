"""Tests of the Stein equations on a sparsity pattern and their Loewner error bound."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse

from fpd_control.numerics.pattern_stein import (
    CongruenceOnPattern,
    distance_pattern,
    loewner_bound,
    residual_rounding,
    solve_on_pattern,
)


def ring_loop(n, rho=0.8, seed=0):
    """A random sparse Schur-stable loop on a ring (nearest and next-nearest neighbours)."""
    rng = np.random.default_rng(seed)
    rows, cols = [], []
    for k in (-2, -1, 0, 1, 2):
        rows.append(np.arange(n))
        cols.append((np.arange(n) + k) % n)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    M = scipy.sparse.csr_matrix((rng.standard_normal(rows.size), (rows, cols)), (n, n))
    M = M * (rho / max(abs(np.linalg.eigvals(M.toarray()))))
    M.sort_indices()
    return M.tocsr()


def test_the_distance_pattern_is_the_graph_distance():
    """Pairs within distance r of a ring are exactly |i - j| mod n <= r."""
    n = 30
    M = ring_loop(n)
    S = distance_pattern(M, 3).toarray() > 0
    d = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    d = np.minimum(d, n - d)
    assert np.array_equal(S, d <= 6)  # M reaches distance 2, so 3 steps reach 6


def test_the_congruence_on_the_pattern_is_the_restricted_product():
    """(M' X M)|_S from the two sparse operators equals the dense product restricted to S."""
    n = 40
    M = ring_loop(n, seed=1)
    S = distance_pattern(M, 2)
    op = CongruenceOnPattern(S, M)
    op.update(M.data)
    rng = np.random.default_rng(2)
    x = rng.standard_normal(S.nnz)
    X = op.matrix(x).toarray()
    ref = (M.T.toarray() @ X @ M.toarray()) * (S.toarray() > 0)
    np.testing.assert_allclose(op.matrix(op(x)).toarray(), ref, atol=1e-12)
    np.testing.assert_array_equal(op.values(op.matrix(x)), x)


@pytest.mark.parametrize("radius", [1, 2, 4, 8, 16])
def test_the_loewner_bound_is_never_below_the_true_error(radius):
    """With Q >= diag(1/w^2): -delta X <= Xt - X <= delta X for the pattern solution Xt and
    the exact X (dense Stein solve); a bound that forgot the residual's rounding or took the
    2-norm of a non-symmetric residual would fail at small radii where the error is large."""
    n = 60
    M = ring_loop(n, rho=0.9, seed=3)
    rng = np.random.default_rng(4)
    dq = rng.uniform(0.5, 2.0, n)
    Q = scipy.sparse.diags(dq).tocsr()
    X = scipy.linalg.solve_discrete_lyapunov(M.T.toarray(), Q.toarray())
    S = distance_pattern(M, radius, [Q])
    op = CongruenceOnPattern(S, M)
    op.update(M.data)
    x, res, _ = solve_on_pattern(op, op.values(Q))
    assert res < 1e-10
    Xt = op.matrix(x)
    R = (Xt - M.T @ Xt @ M - Q).tocsr()
    w = 1.0 / np.sqrt(dq)  # Q >= diag(1 / w^2)
    k = int(np.diff(M.indptr).max()) ** 2
    delta = loewner_bound(R, w, residual_rounding(abs(M), abs(Xt), abs(Q), w, k))
    E = Xt.toarray() - X
    # -delta X <= E <= delta X  <=>  the generalised eigenvalues of (E, X) lie in [-delta, delta]
    lam = scipy.linalg.eigh(0.5 * (E + E.T), X, eigvals_only=True)
    assert np.max(np.abs(lam)) <= delta
    assert delta <= 10 * np.max(np.abs(lam)) + 1e-12  # and not a vacuous one


def test_an_unstable_loop_has_no_solution_on_the_pattern():
    """For rho(M) > 1 the restricted equation has no usable solution: the residual says so."""
    n = 40
    M = ring_loop(n, rho=1.5, seed=5)
    S = distance_pattern(M, 2)
    op = CongruenceOnPattern(S, M)
    op.update(M.data)
    Q = scipy.sparse.identity(n, format="csr")
    x, res, _ = solve_on_pattern(op, op.values(Q), maxiter=300)
    if res <= 1e-9:  # a solution of the restricted equation may exist: it is then not PD
        lam = np.linalg.eigvalsh(op.matrix(x).toarray())
        R = op.matrix(x) - M.T @ op.matrix(x) @ M - Q
        w = np.ones(n)
        assert lam.min() <= 0 or loewner_bound(R, w) >= 1

"""Stein equations of large sparse loops on a sparsity pattern, with rigorous error bounds.

The solution of ``X = M' X M + Q`` for a Schur-stable sparse ``M`` (a network's closed loop)
is dense, but on local networks its entries decay with the graph distance. This module
computes an approximation ``Xt`` supported on a fixed symmetric pattern ``S`` (e.g. all
pairs of nodes within graph distance ``r``), by solving the equation restricted to ``S``
(:class:`CongruenceOnPattern`: the map ``X -> (M' X M)|_S`` as two sparse matrices built
once per pattern, so an application is two sparse matrix-vector products), and bounds what
the restriction costs from the residual of the full equation,
``R = Xt - M' Xt M - Q`` (:func:`loewner_bound`):

if ``-delta Q <= R <= delta Q`` in the positive semidefinite order, the error
``E = Xt - X = sum_j M'^j R M^j`` satisfies ``-delta X <= E <= delta X``. With ``Q >= D^-1``
for a positive diagonal ``D`` (e.g. ``Q = Sigma^-1 + K' Gamma^-1 K`` with a diagonal
``Sigma = D``), ``delta = || D^(1/2) |R| D^(1/2) ||_inf`` qualifies (a symmetric matrix's
2-norm is at most its inf-norm), plus the rounding of computing ``R``.

Two such solutions, of ``X = M' X M + Q`` and of its adjoint ``P = M P M' + W``, give a trace
``tr(X W) = tr(Q P)`` to second order: ``tr(X W) = tr(Xt W) - tr(R_X Pt) + e`` with
``|e| <= delta_X delta_P tr(X W)`` (the error of ``Pt`` is ``sum_j M^j R_P M'^j``).

The cost is about ``|S| d`` multiply-adds per application (``d`` the stored entries per row of
``M``) and 24 ``|S| d`` bytes of memory for the two operators of one equation.
"""

import time

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .definiteness import gamma
from .linalg import ragged_arange
from .validation import check_memory

__all__ = [
    "distance_pattern",
    "CongruenceOnPattern",
    "solve_on_pattern",
    "loewner_bound",
    "abs_congruence_bound",
    "residual_rounding",
]


def distance_pattern(G, radius, extra=()):
    """The symmetric pattern of node pairs within graph distance ``radius`` in ``G``.

    Parameters
    ----------
    G : (n, n) scipy.sparse matrix
        Its nonzeros (read as undirected edges) are the graph.
    radius : int
    extra : sequence of scipy.sparse matrices
        Patterns to include as well.

    Returns
    -------
    scipy.sparse.csr_matrix
        Ones on the pattern, canonical (sorted indices), symmetric, with the diagonal.
    """
    n = G.shape[0]
    adj = scipy.sparse.csr_matrix(G, dtype=bool)
    adj = (adj + adj.T + scipy.sparse.identity(n, dtype=bool, format="csr")).tocsr()
    S = scipy.sparse.identity(n, dtype=bool, format="csr")
    for _ in range(int(radius)):
        S = (S @ adj).tocsr()
    for E in extra:
        E = scipy.sparse.csr_matrix(E, dtype=bool)
        S = (S + E + E.T).tocsr()
    S = scipy.sparse.csr_matrix((np.ones(S.nnz), S.indices, S.indptr), shape=S.shape)
    S.sort_indices()
    return S


class CongruenceOnPattern:
    """The linear map ``X -> (M' X M)|_S`` on the values of ``X`` on the pattern ``S``.

    Built once for the patterns of ``S`` and ``M``: ``Y = X M`` (pattern of ``S M``) and
    ``Z = (M' Y)|_S`` are sparse matrices acting on the value vectors, whose entries are
    entries of ``M``; :meth:`update` sets them from ``M``'s values (same pattern).

    Parameters
    ----------
    S : (n, n) scipy.sparse.csr_matrix
        The pattern (canonical).
    M : (n, n) scipy.sparse.csr_matrix
        The pattern of ``M`` (canonical; its values are set by :meth:`update`).
    memory_limit : int, optional
        Budget in bytes of the two operators (default 4 GiB).
    """

    def __init__(self, S, M, memory_limit=None):
        n = S.shape[0]
        self.n = n
        self.S = S
        self.rows = np.repeat(np.arange(n), np.diff(S.indptr))
        self.cols = S.indices.astype(np.int64)
        self.keys = self.rows * n + self.cols
        m_count = np.diff(M.indptr)
        check_memory(
            48 * int(m_count[self.cols].sum()),
            f"the Stein operator on {S.nnz} pattern entries",
            memory_limit,
        )
        self.T1, self.index1, self.Yrows, self.Ycols = self._right_product(M, m_count)
        self.T2, self.index2 = self._left_product(M, m_count)

    def _right_product(self, M, m_count):
        """``Y = X M``: ``Y_kl = sum_p X_kp M_pl``, one term per entry ``(k, p)`` of ``S``
        and entry ``(p, l)`` of ``M``."""
        n = self.n
        counts = m_count[self.cols]
        e = np.repeat(np.arange(self.cols.size), counts)
        a = M.indptr[self.cols][e] + ragged_arange(counts)
        key = self.rows[e] * n + M.indices[a]
        uniq, inv = np.unique(key, return_inverse=True)
        del key
        order = np.argsort(inv, kind="stable")
        indptr = np.concatenate([[0], np.cumsum(np.bincount(inv, minlength=uniq.size))])
        T1 = scipy.sparse.csr_matrix(
            (np.zeros(order.size), e[order], indptr), shape=(uniq.size, self.cols.size)
        )
        return T1, a[order], uniq // n, uniq % n

    def _left_product(self, M, m_count):
        """``Z = (M' Y)|_S``: ``Z_kl = sum_p M_pk Y_pl``, one term per entry ``(p, l)`` of
        ``Y`` and entry ``(p, k)`` of ``M``, kept where ``(k, l)`` is in ``S``."""
        n = self.n
        counts = m_count[self.Yrows]
        f = np.repeat(np.arange(self.Yrows.size), counts)
        a = M.indptr[self.Yrows][f] + ragged_arange(counts)
        key = M.indices[a].astype(np.int64) * n + self.Ycols[f]
        pos = np.searchsorted(self.keys, key)
        pos[pos == self.keys.size] = 0
        keep = self.keys[pos] == key
        del key
        pos, f, a = pos[keep], f[keep], a[keep]
        order = np.argsort(pos, kind="stable")
        indptr = np.concatenate([[0], np.cumsum(np.bincount(pos, minlength=self.keys.size))])
        T2 = scipy.sparse.csr_matrix(
            (np.zeros(order.size), f[order], indptr), shape=(self.keys.size, self.Yrows.size)
        )
        return T2, a[order]

    def update(self, M_data):
        """Set the values of ``M`` (in the order of the pattern given)."""
        self.T1.data[:] = M_data[self.index1]
        self.T2.data[:] = M_data[self.index2]

    def __call__(self, x):
        """``(M' X M)|_S`` for the values ``x`` of ``X`` on ``S``."""
        return self.T2 @ (self.T1 @ x)

    def matrix(self, x):
        """The sparse matrix of the values ``x`` on ``S``."""
        return scipy.sparse.csr_matrix((x, self.S.indices, self.S.indptr), shape=self.S.shape)

    def values(self, X):
        """The values of the sparse matrix ``X`` on ``S`` (zero where ``X`` has none)."""
        X = scipy.sparse.csr_matrix(X)
        X.sum_duplicates()
        rows = np.repeat(np.arange(self.n), np.diff(X.indptr))
        key = rows * self.n + X.indices
        pos = np.searchsorted(self.keys, key)
        pos[pos == self.keys.size] = 0
        hit = self.keys[pos] == key
        out = np.zeros(self.keys.size)
        np.add.at(out, pos[hit], X.data[hit])
        return out


def solve_on_pattern(op, q, x0=None, *, tol=1e-13, maxiter=2000, deadline=None):
    """Solve ``x = op(x) + q`` (the Stein equation restricted to the pattern).

    GMRES on ``(I - op) x = q`` from ``x0`` (restarts of 30), then fixed-point steps while
    they still reduce the residual. Returns ``(x, relative residual, iterations)``; a
    residual above ``1e-6`` means no solution was found (an unstable loop, or a pattern
    that misses too much of the solution).
    """
    N = q.size
    Aop = scipy.sparse.linalg.LinearOperator((N, N), matvec=lambda v: v - op(v), dtype=float)
    qn = float(np.linalg.norm(q))
    if qn == 0:
        return np.zeros(N), 0.0, 0
    count = [0]

    def callback(_):
        count[0] += 1
        if deadline is not None and time.perf_counter() > deadline:
            raise TimeoutError

    x = np.zeros(N) if x0 is None else x0.copy()
    try:
        x, _ = scipy.sparse.linalg.gmres(
            Aop,
            q,
            x0=x,
            rtol=tol,
            atol=0.0,
            restart=30,
            maxiter=max(1, maxiter // 30),
            callback=callback,
            callback_type="pr_norm",
        )
    except TimeoutError:
        pass
    with np.errstate(all="ignore"):
        r = q - (x - op(x))
        res = float(np.linalg.norm(r)) / qn
    if not np.isfinite(res):
        return x, np.inf, count[0]
    return x, res, count[0]


def abs_congruence_bound(absM, absX, w):
    """``max_k w_k (|M|' |X| |M| w)_k``: the weighted inf-norm of ``|M|' |X| |M|`` (three
    sparse matrix-vector products, no matrix product)."""
    v = absM @ w
    v = absX @ v
    v = absM.T @ v
    return float(np.max(w * v, initial=0.0))


def loewner_bound(R, w, rounding=0.0):
    """``delta`` with ``-delta D^-1 <= R <= delta D^-1`` for ``D = diag(w**2)``:
    ``|| D^(1/2) |R| D^(1/2) ||_inf`` (``R`` symmetric), inflated for the rounding of the
    product of non-negative terms, plus ``rounding`` (a bound of the same norm of the
    rounding error of ``R`` itself)."""
    absR = abs(scipy.sparse.csr_matrix(R))
    v = w * (absR @ w)
    k = int(np.diff(absR.indptr).max(initial=0)) + 2
    return float(np.max(v, initial=0.0)) * (1.0 + gamma(k)) + rounding


def residual_rounding(absM, absX, absQ, w, k):
    """A bound of ``|| D^(1/2) |fl(R) - R| D^(1/2) ||_inf`` for ``R = X - M' X M - Q`` computed
    in floating point (``k`` the most terms of an entry of ``M' X M``)."""
    big = abs_congruence_bound(absM, absX, w)
    rest = float(np.max(w * ((absX + absQ) @ w), initial=0.0))
    return gamma(k + 3) * (big + rest)

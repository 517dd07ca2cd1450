"""The structured objective of :mod:`~fpd_control.distributed.objective` by sparse solves.

For networks of 10**3-10**5 nodes: the cost to go ``X_K`` and the state covariance ``P_x``
are computed on the pattern of node pairs within graph distance ``r`` of the loop's graph
(:mod:`fpd_control.numerics.pattern_stein`), ``r`` grown until the residual bound ``delta``
of the cost to go is below :data:`TARGET_DELTA`. What is approximated, and how well:

- the KL rate, to second order: ``D = c + 1/2 [tr(Xt W) - tr(R_X Pt)] + 1/2 sum_i
  [tr(Gamma_i^-1 G_i) - ln|G_i|]`` with an error at most ``1/2 delta_X delta_P tr(X W)``
  plus the rounding of the sums (:attr:`Evaluation.error`), rigorous;
- the covariances ``G_i = inv((H_K)_ii)`` from ``Xt``: within a factor ``1 +- delta_X`` of
  the optimal ones (their effect on ``D`` is second order, and ``D`` is evaluated at the
  ``G`` used);
- the gradient, from ``Xt`` and ``Pt``: to first order in the deltas (it only steers the
  search; each accepted step is checked by the rigorous ``D``);
- stability: proved by the Lyapunov function ``x' Xt x``: ``Xt - A_cl' Xt A_cl =
  Q + R_X >= (1 - delta_X) Q > 0`` and ``Xt > 0`` (a sparse factorisation with rounding
  bounds, :func:`fpd_control.numerics.definiteness.prove_positive_definite`) give
  ``rho(A_cl)^2 <= 1 - (1 - delta_X) lambda_min(Q) / ||Xt||_inf``.

Memory: the two operators of each equation take about 24 bytes per (pattern entry x stored
entry of a row of ``A_cl``); time: a few tens of sparse matrix-vector products per solve.
"""

import dataclasses

import numpy as np
import scipy.sparse

from ..numerics.definiteness import gamma, prove_positive_definite
from ..numerics.linalg import ragged_arange
from ..numerics.pattern_stein import (
    CongruenceOnPattern,
    distance_pattern,
    loewner_bound,
    residual_rounding,
    solve_on_pattern,
)
from ..numerics.riccati import STABILITY_MARGIN
from .objective import Evaluation, WindowPreconditioner

__all__ = ["SparseObjective", "TARGET_DELTA"]

#: The pattern grows until the cost to go's residual bound is below this.
TARGET_DELTA = 1e-5
_START_RADIUS = 8
_GROW_RADIUS = 4
_MAX_RADIUS = 80
# a restricted solve with a larger relative residual is no solution
_SOLVE_LIMIT = 1e-9
# relative rounding of the per-subsystem block terms (small SPD blocks: Cholesky, inverse)
_BLOCK_ROUNDING = 1e-14


@dataclasses.dataclass
class _Pattern:
    """A pattern and its two Stein operators (cost to go: ``M = A_cl``; state covariance:
    ``M = A_cl'``)."""

    radius: int
    X: CongruenceOnPattern
    P: CongruenceOnPattern


@dataclasses.dataclass(frozen=True)
class _State:
    """Warm starts for the next evaluation: the pattern, the solutions on it, and the
    residual bound ``delta_X`` of the cost to go."""

    pattern: _Pattern
    x: np.ndarray
    p: np.ndarray
    delta_X: float


def _closed_loop_assembly(problem):
    """The structure of ``A_cl = A - B K`` for gains on the windows: its pattern (CSR, the
    union of ``A``'s and ``B K``'s), ``A``'s values on it, and the sparse map ``theta ->``
    values of ``B K``; plus the permutation to the transpose's CSR order."""
    n = problem.n
    A = scipy.sparse.csr_matrix(problem.A)
    B = problem.B.tocsc()
    # B K: entry t of theta at (r, c) times B[p, r] goes to (p, c)
    counts = np.diff(B.indptr)[problem.gain_rows]
    t = np.repeat(np.arange(problem.gain_rows.size), counts)
    b = B.indptr[problem.gain_rows][t] + ragged_arange(counts)
    rows, cols = B.indices[b], problem.gain_cols[t]
    coo = A.tocoo()
    pattern = scipy.sparse.csr_matrix(
        (np.ones(coo.nnz + rows.size), (np.r_[coo.row, rows], np.r_[coo.col, cols])), (n, n)
    )
    pattern.sum_duplicates()
    pattern.sort_indices()
    keys = np.repeat(np.arange(n), np.diff(pattern.indptr)) * n + pattern.indices
    a_vals = np.zeros(pattern.nnz)
    a_vals[np.searchsorted(keys, coo.row.astype(np.int64) * n + coo.col)] += coo.data
    pos = np.searchsorted(keys, rows.astype(np.int64) * n + cols)
    BK = scipy.sparse.csr_matrix((B.data[b], (pos, t)), shape=(pattern.nnz, problem.gain_rows.size))
    T = scipy.sparse.csr_matrix(
        (np.arange(pattern.nnz, dtype=float), pattern.indices, pattern.indptr), (n, n)
    ).T.tocsr()
    T.sort_indices()
    perm = T.data.astype(np.int64)
    return pattern, a_vals, BK, T, perm


class SparseObjective:
    """``D``, the optimal covariances and the gradient by sparse solves (module notes)."""

    name = "sparse"

    def __init__(self, problem, target=TARGET_DELTA):
        self.problem = problem
        p = problem
        self.target = target
        self.pattern, self.a_vals, self.BK, self.patternT, self.perm = _closed_loop_assembly(p)
        Sigma = p.Sigma
        # Q >= Sigma^-1 >= D^-1: per-node weights sqrt(D) for the residual bounds
        self.wX = np.sqrt(_variance_bounds(Sigma))
        self.wP = np.sqrt(_variance_bounds_inverse(p.noise))
        self.Sigma_inv = scipy.sparse.csr_matrix(Sigma.inverse())
        self.noise = scipy.sparse.csr_matrix(p.noise.matrix())
        self.Gamma_inv = p.block_matrix(p.Gamma_inv_flat)
        self.lam_Q = 1.0 / float(np.max(_variance_bounds(Sigma)))  # <= lambda_min(Q)
        self._patterns = {}

    def with_problem(self, problem):
        """The same objective for another (e.g. discounted) problem."""
        return type(self)(problem, self.target)

    # -- the loop ------------------------------------------------------------------------

    def _loop(self, theta):
        vals = self.a_vals - self.BK @ theta
        P = self.pattern
        Acl = scipy.sparse.csr_matrix((vals, P.indices, P.indptr), shape=P.shape)
        T = self.patternT
        AclT = scipy.sparse.csr_matrix((vals[self.perm], T.indices, T.indptr), shape=T.shape)
        return Acl, AclT, vals

    def _get_pattern(self, radius, Qt):
        if radius not in self._patterns:
            S = distance_pattern(self.pattern, radius, [Qt, self._W_pattern()])
            self._patterns = {
                radius: _Pattern(
                    radius,
                    CongruenceOnPattern(S, self.pattern),
                    CongruenceOnPattern(S, self.patternT),
                )
            }
        return self._patterns[radius]

    def _W_pattern(self):
        B = self.problem.B
        return (B @ B.T + self.noise).tocsr()

    # -- evaluation ----------------------------------------------------------------------

    def evaluate(self, theta, G_flat=None, *, gradient=True, previous=None):
        """Evaluate at ``theta`` (see :class:`~fpd_control.distributed.objective.DenseObjective`);
        ``previous`` (an Evaluation) warm-starts the solves and the pattern."""
        p = self.problem
        Acl, AclT, vals = self._loop(theta)
        if not np.all(np.isfinite(vals)):
            return Evaluation(theta=theta, kl=np.inf, note="non-finite loop")
        K = p.gain(theta)
        Qt = (self.Sigma_inv + K.T @ self.Gamma_inv @ K).tocsr()  # Sigma^-1 + K' Gamma^-1 K
        state = previous.state if previous is not None and previous.state is not None else None
        radius = state.pattern.radius if state is not None else _START_RADIUS
        while True:
            pat = self._get_pattern(radius, Qt)
            pat.X.update(vals)
            x0 = state.x if state is not None and state.pattern is pat else None
            q = pat.X.values(Qt)
            x, res, _ = solve_on_pattern(pat.X, q, x0)  # X = A_cl' X A_cl + Qt on S
            if not res <= _SOLVE_LIMIT:
                return Evaluation(theta=theta, kl=np.inf, note=f"no solution (residual {res:.2g})")
            X = pat.X.matrix(x)
            RX = (X - Acl.T @ X @ Acl - Qt).tocsr()
            dX = loewner_bound(RX, self.wX) + residual_rounding(
                abs(Acl), abs(X), abs(Qt), self.wX, int(np.diff(Acl.indptr).max()) ** 2
            )
            if dX <= self.target or radius >= _MAX_RADIUS:
                break
            radius = min(radius + _GROW_RADIUS, _MAX_RADIUS)
            state = None
        if dX >= 1:
            return Evaluation(theta=theta, kl=np.inf, note=f"residual bound {dX:.2g} >= 1")
        return self._finish(
            theta, K, Acl, AclT, vals, pat, X, x, RX, dX, Qt, G_flat, gradient, state
        )

    def _finish(self, theta, K, Acl, AclT, vals, pat, X, x, RX, dX, Qt, G_flat, gradient, state):
        p = self.problem
        B = p.B
        H_flat = p.Gamma_inv_flat + p.block_values(B.T @ X @ B)  # (H_K)_ii
        inv = p.blocks.inverse_and_logdet(H_flat)
        if inv is None:
            return Evaluation(theta=theta, kl=np.inf, note="H_K not positive definite")
        if G_flat is None:
            G_flat = inv[0]
        Ginv = p.blocks.inverse_and_logdet(G_flat)
        logdet_G = Ginv[1]
        W = (B @ p.block_matrix(G_flat) @ B.T + self.noise).tocsr()  # B G B' + Sigma_n
        pat.P.update(vals[self.perm])
        p0 = state.p if state is not None and state.pattern is pat else None
        w = pat.P.values(W)
        pv, res, _ = solve_on_pattern(pat.P, w, p0)  # P = A_cl P A_cl' + W on S
        if not res <= _SOLVE_LIMIT:
            return Evaluation(theta=theta, kl=np.inf, note=f"no solution (residual {res:.2g})")
        P = pat.P.matrix(pv)
        RP = (P - Acl @ P @ Acl.T - W).tocsr()
        dP = loewner_bound(RP, self.wP) + residual_rounding(
            abs(AclT), abs(P), abs(W), self.wP, int(np.diff(AclT.indptr).max()) ** 2
        )
        # tr(X W) = tr(Xt W) - tr(R_X Pt) + e, |e| <= dX dP tr(X W)
        t1, r1 = _sum_of_products(x, pat.X.values(W))
        t2, r2 = _sum_of_products(RX.multiply(P).tocsr().data, 1.0)
        trXW = t1 - t2
        tr_terms = float(np.dot(p.Gamma_inv_flat, G_flat)) - logdet_G
        kl = p.constant + 0.5 * trXW + 0.5 * tr_terms
        e2 = min(dX * dP, 0.5)
        blocks = _BLOCK_ROUNDING * (p.m + abs(logdet_G))
        err = 0.5 * (e2 / (1 - e2) * abs(trXW) + r1 + r2 + blocks)
        grad = precondition = None
        if gradient:
            M = (self.Gamma_inv @ K - (B.T @ X) @ Acl).tocsr()  # Gamma^-1 K - B' X A_cl
            rows = M[p.gain_rows]
            cols = P[p.gain_cols]  # P symmetric: row c is column c
            grad = np.asarray(rows.multiply(cols).sum(axis=1)).ravel()
            precondition = WindowPreconditioner.build(
                p.layout, p.blocks, H_flat, p.window_values(P)
            )
        return Evaluation(
            theta=theta,
            kl=float(kl),
            error=float(err),
            G_flat=G_flat,
            gradient=grad,
            precondition=precondition,
            radius=np.nan,
            proved=False,
            note=f"delta_X {dX:.2g}, delta_P {dP:.2g}, radius {pat.radius}",
            state=_State(pat, x, pv, dX),
        )

    def certify(self, ev):
        """Prove the stability of the loop of the evaluation ``ev`` by its Lyapunov function
        ``x' Xt x`` (module notes); returns ``ev`` with ``proved`` and ``radius`` set."""
        if ev.state is None or not np.isfinite(ev.kl):
            return ev
        pat = ev.state.pattern
        X = pat.X.matrix(ev.state.x)
        dX = ev.state.delta_X
        proof = prove_positive_definite(X, 0.5 * (1 - dX) * self.lam_Q)
        if not proof.proved:
            return dataclasses.replace(ev, note=ev.note + f"; no proof: {proof.reason}")
        lam_max = float(abs(X).sum(axis=1).max())
        upper = float(np.sqrt(max(1.0 - (1.0 - dX) * self.lam_Q / lam_max, 0.0)))
        ok = upper <= 1.0 - STABILITY_MARGIN
        return dataclasses.replace(ev, proved=ok, radius=upper)


def _sum_of_products(a, b):
    """``sum(a * b)`` by numpy's pairwise summation, and a bound of its rounding error:
    ``gamma(ceil(log2 N) + 25) sum |a b|`` (the products round once, pairwise summation of
    blocks of at most 128 terms in 8 partial sums adds at most 16 + 3 roundings, and the
    recursion one per halving)."""
    prod = a * b
    N = max(int(np.size(prod)), 2)
    return float(np.sum(prod)), gamma(int(np.ceil(np.log2(N))) + 25) * float(np.sum(np.abs(prod)))


def _variance_bounds(C):
    """Per-node ``d`` with ``C <= diag(d)``-like weights: the variances of a diagonal
    covariance, else its largest eigenvalue's bound (max abs row sum) for every node."""
    if C.kind == "diag":
        return C.diagonal
    M = scipy.sparse.csr_matrix(C.matrix())
    return np.full(C.n, float(abs(M).sum(axis=1).max()))


def _variance_bounds_inverse(C):
    """Per-node ``e`` with ``C >= diag(1 / e)``: ``1 / variances`` (diagonal), else the
    bound ``||C^-1||_inf`` of ``1 / lambda_min(C)``."""
    if C.kind == "diag":
        return 1.0 / C.diagonal
    M = scipy.sparse.csr_matrix(C.inverse())
    return np.full(C.n, float(abs(M).sum(axis=1).max()))

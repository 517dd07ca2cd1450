"""Rigorous proofs that a large sparse symmetric matrix is positive definite.

A floating-point factorisation proves positive definiteness once its rounding is accounted
for. Let ``L`` (unit lower triangular) and ``U`` (upper triangular) be the computed factors of
``P (M - s I) P^T`` without pivoting (a symmetric fill-reducing permutation ``P``), and
``D = diag(U) > 0``. With ``E = L U - P (M - s I) P^T`` (the backward error of the
factorisation) and ``G = U - D L^T`` (how far the computed ``U`` is from ``D L^T``), the exact
identity

    P M P^T = L D L^T + (L G - E) + s I

holds. ``L D L^T`` is positive semidefinite (``D > 0``), so ``||L G - E||_inf < s`` proves
``M`` positive definite (a symmetric matrix's 2-norm is at most its inf-norm). Both terms are
bounded with two sparse products each: ``|E| <= gamma_w |L| |U|`` (Higham, *Accuracy and
Stability of Numerical Algorithms*, 2nd ed., Thm 9.3, for any order of the inner products;
``w`` is the largest number of terms in one of them and ``gamma_w = w u / (1 - w u)``, ``u``
the unit roundoff) and ``|L G| <= |L| |G|``, where ``G`` is computed with its own rounding
bound. The caller adds the rounding made in forming ``M`` (see :func:`prove_norm_bound`).
Underflow is assumed not to occur (the matrices here have entries of order one).
"""

import dataclasses
import time

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

__all__ = ["Proof", "gamma", "prove_positive_definite", "prove_norm_bound"]

#: Unit roundoff of IEEE double precision.
UNIT_ROUNDOFF = 2.0**-53


def gamma(k):
    """``gamma_k = k u / (1 - k u)``: the relative rounding bound of ``k`` operations.

    Examples
    --------
    >>> bool(1e-16 < gamma(1) < 1.2e-16)
    True
    """
    ku = k * UNIT_ROUNDOFF
    return ku / (1.0 - ku) if ku < 0.5 else np.inf


@dataclasses.dataclass(frozen=True)
class Proof:
    """The outcome of a proof attempt.

    Attributes
    ----------
    proved : bool
        Whether positive definiteness (or the norm bound) is proved.
    slack : float
        ``shift - bound``: how much room the rounding bound left (negative: not enough).
    seconds : float
        Time spent.
    reason : str
        Why the proof failed, if it did.
    factor_nnz : int
        Stored entries of the factor ``L`` (memory about 24 bytes per entry).
    """

    proved: bool
    slack: float = np.nan
    seconds: float = 0.0
    reason: str = ""
    factor_nnz: int = 0


def _row_bound(X, Y, one):
    """``max_i (|X| |Y| 1)_i``, inflated for the rounding of the two sparse products (sums
    of non-negative terms, each within ``gamma`` of its value)."""
    v = abs(X) @ (abs(Y) @ one)
    w = max(
        int(np.diff(X.tocsr().indptr).max(initial=0)), int(np.diff(Y.tocsr().indptr).max(initial=0))
    )
    return float(np.max(v, initial=0.0)) * (1.0 + 2.0 * gamma(w + 1))


def prove_positive_definite(M, shift, *, rounding=0.0):
    """Prove that the sparse symmetric ``M`` is positive definite, or say why not.

    Factorises ``M - shift I`` (SuperLU, a symmetric minimum-degree ordering, no pivoting)
    and checks that every pivot is positive and that the rounding of the factorisation,
    plus the caller's ``rounding``, is below ``shift`` (module notes).

    Parameters
    ----------
    M : (n, n) scipy.sparse matrix
        Symmetric up to rounding (it is symmetrised exactly first; the symmetrisation's own
        rounding is accounted for).
    shift : float
        A positive number below the smallest eigenvalue of ``M``: the room the proof leaves
        for rounding errors (e.g. a tenth of the expected smallest eigenvalue).
    rounding : float, default 0
        A bound on ``||M_computed - M_exact||_inf`` of the caller's own computation of ``M``.

    Returns
    -------
    Proof

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> T = scipy.sparse.diags([-np.ones(99), 2.01 * np.ones(100), -np.ones(99)], [-1, 0, 1])
    >>> prove_positive_definite(T, 1e-3).proved            # lambda_min = 0.01 + O(1e-3)
    True
    >>> prove_positive_definite(T - 0.02 * scipy.sparse.eye(100), 1e-3).proved
    False
    """
    start = time.perf_counter()
    M = scipy.sparse.csc_matrix(M, dtype=float)
    n = M.shape[0]
    if n == 0:
        return Proof(True, shift, 0.0)
    Ms = M - shift * scipy.sparse.identity(n, format="csc")
    Ms = ((Ms + Ms.T) * 0.5).tocsc()  # exactly symmetric: fl(a + b) = fl(b + a)
    if not np.all(np.isfinite(Ms.data)):
        return Proof(False, -np.inf, time.perf_counter() - start, "non-finite entries")
    try:
        lu = scipy.sparse.linalg.splu(
            Ms, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
    except RuntimeError as exc:  # an exactly singular pivot
        return Proof(False, -np.inf, time.perf_counter() - start, f"factorisation failed ({exc})")
    L, U = lu.L.tocsr(), lu.U.tocsr()
    d = U.diagonal()
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return Proof(
            False,
            -np.inf,
            time.perf_counter() - start,
            "the factorisation pivoted off the diagonal",
            L.nnz,
        )
    if not (np.all(np.isfinite(d)) and np.all(d > 0)):
        return Proof(
            False,
            -np.inf,
            time.perf_counter() - start,
            f"a pivot is not positive (smallest {np.min(d):.3g}): the matrix minus "
            f"the shift is not positive definite",
            L.nnz,
        )
    one = np.ones(n)
    # |E| <= gamma_w |L||U|, w the most terms of an inner product of the factorisation
    w = int(max(np.diff(L.indptr).max(), np.diff(U.tocsc().indptr).max()))
    e_bound = gamma(w) * _row_bound(L, U, one)
    # G = U - D L^T, computed with rounding at most u (|U| + |D L^T|) per entry
    DLt = scipy.sparse.diags(d) @ L.T.tocsr()
    G = (U - DLt).tocsr()
    g_bound = _row_bound(L, G, one) + 2.0 * UNIT_ROUNDOFF * _row_bound(L, abs(U) + abs(DLt), one)
    # the shift and the symmetrisation each round once per entry
    sym = 2.0 * UNIT_ROUNDOFF * float(np.max(abs(M) @ one + shift))
    bound = e_bound + g_bound + sym + rounding
    slack = shift - bound
    return Proof(
        bool(slack > 0),
        float(slack),
        time.perf_counter() - start,
        "" if slack > 0 else f"the rounding bound {bound:.3g} exceeds the shift {shift:.3g}",
        int(L.nnz),
    )


def prove_norm_bound(A, c, *, weights=None, shift=None):
    """Prove ``||W^(1/2) A W^(-1/2)||_2 <= c`` (``W = diag(weights)``, default ``I``).

    The bound holds iff ``c^2 W - A^T W A`` is positive semidefinite; the proof shows it is
    positive definite (:func:`prove_positive_definite`), with the rounding of forming it,
    ``gamma_(k+2) (c^2 W + |A|^T W |A|)`` entrywise (``k`` the most stored entries of a
    column of ``A``), added to the bound. A proved bound gives ``rho(A) <= c``: the weighted
    2-norm is a matrix norm, and ``x' W x`` is a Lyapunov function of ``x' = A x``.

    Parameters
    ----------
    A : (n, n) scipy.sparse matrix
    c : float
        The norm to prove.
    weights : (n,) ndarray, optional
        Positive weights of the norm.
    shift : float, optional
        Room left for rounding; default ``0.25 (c^2 - s^2) min(weights)`` with ``s`` the
        caller's estimate folded into ``c`` (``c^2 / 2`` times ``1e-3`` as a floor).

    Returns
    -------
    Proof

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> A = scipy.sparse.diags([0.5 * np.ones(50), 0.3 * np.ones(49)], [0, 1]).tocsr()
    >>> prove_norm_bound(A, 0.85).proved, prove_norm_bound(A, 0.75).proved   # ||A|| = 0.79
    (True, False)
    """
    A = scipy.sparse.csr_matrix(A, dtype=float)
    n = A.shape[0]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    W = scipy.sparse.diags(w)
    AtWA = (A.T @ W @ A).tocsc()
    M = (c * c) * W - AtWA
    if shift is None:
        shift = 1e-3 * c * c * float(np.min(w))
    absA = abs(A)
    k = int(np.diff(A.tocsc().indptr).max(initial=0))
    one = np.ones(n)
    rounding = gamma(k + 3) * float(np.max(c * c * w + absA.T @ (w * (absA @ one)), initial=0.0))
    return prove_positive_definite(M, shift, rounding=rounding * (1.0 + 1e-6))

"""Batched solution of many small discrete algebraic Riccati equations (DAREs) at once.

A distributed design round solves one small DARE per subsystem; subsystems with equal window
sizes stack into arrays of shape ``(N, n, n)``. :func:`solve_riccati_batched` solves such a
stack with the structure-preserving doubling algorithm (SDA), which needs only batched matrix
products and solves, so ``N = 10**5`` problems cost about as much as a few large numpy calls.
Any problem the doubling does not solve to full accuracy (no convergence, a non-stabilising or
inaccurate solution) is handed to :func:`fpd_control.design.solve_riccati`, the package's one
Riccati wrapper, so its error message names the problem exactly as a single design would.
"""

import numpy as np

from .design import check_stabilisable, solve_riccati
from .errors import FPDDimensionError

# check_stabilisable lives in fpd_control.design (solve_riccati uses it) and is re-exported.
__all__ = ["solve_riccati_batched", "check_stabilisable"]

# The doubling converges quadratically: a relative change below _SDA_TOL leaves an error
# far below rounding. A result whose DARE residual exceeds _RESIDUAL_TOL (relative to
# ||P||) is not trusted and goes to the fallback.
_SDA_TOL = 1e-12
_RESIDUAL_TOL = 1e-9


def _check_stacks(A, B, Q, R):
    A, B, Q, R = (np.asarray(X, dtype=float) for X in (A, B, Q, R))
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise FPDDimensionError(f"A must be a stack (N, n, n), got shape {A.shape}")
    N, n = A.shape[:2]
    if B.ndim != 3 or B.shape[:2] != (N, n):
        raise FPDDimensionError(f"B must be a stack ({N}, {n}, m), got shape {B.shape}")
    m = B.shape[2]
    if Q.shape != (N, n, n):
        raise FPDDimensionError(f"Q must be a stack ({N}, {n}, {n}), got shape {Q.shape}")
    if R.shape != (N, m, m):
        raise FPDDimensionError(f"R must be a stack ({N}, {m}, {m}), got shape {R.shape}")
    return A, B, Q, R


def _rel_change(new, old):
    num = np.abs(new - old).sum(axis=(1, 2))
    den = np.abs(new).sum(axis=(1, 2))
    return num / np.maximum(den, np.finfo(float).tiny)


def _doubling(A, G, H, tol, max_iter):
    """SDA iterates ``(A_k, G_k, H_k)``; returns ``H`` (-> P) and a converged mask."""
    N, n, _ = A.shape
    P = np.array(H, copy=True)
    done = np.zeros(N, dtype=bool)
    active = np.arange(N)
    Ak, Gk, Hk = A.copy(), G.copy(), H.copy()
    eye = np.eye(n)
    for _ in range(max_iter):
        if active.size == 0:
            break
        # W = I + G_k H_k;  Z = W^-1 [A_k, G_k]
        W = eye + Gk @ Hk
        with np.errstate(all="ignore"):
            try:
                Z = np.linalg.solve(W, np.concatenate([Ak, Gk], axis=2))
            except np.linalg.LinAlgError:
                # a singular W cannot occur for PSD G, H in exact arithmetic; solve one by one
                Z = np.full((active.size, n, 2 * n), np.nan)
                for k in range(active.size):
                    try:
                        Z[k] = np.linalg.solve(W[k], np.concatenate([Ak[k], Gk[k]], axis=1))
                    except np.linalg.LinAlgError:
                        pass
            ZA, ZG = Z[:, :, :n], Z[:, :, n:]
            AkT = np.swapaxes(Ak, 1, 2)
            A_new = Ak @ ZA                                  # A_{k+1} = A_k W^-1 A_k
            G_new = _symmetrize_stack(Gk + Ak @ ZG @ AkT)     # G_{k+1} = G_k + A_k W^-1 G_k A_k'
            H_new = _symmetrize_stack(Hk + AkT @ Hk @ ZA)     # H_{k+1} = H_k + A_k' H_k W^-1 A_k
            change = _rel_change(H_new, Hk)
        finite = np.isfinite(change)
        conv = finite & (change <= tol)
        P[active[conv]] = H_new[conv]
        done[active[conv]] = True
        P[active[~finite]] = np.nan
        keep = finite & ~conv
        active = active[keep]
        Ak, Gk, Hk = A_new[keep], G_new[keep], H_new[keep]
    return P, done


def _symmetrize_stack(M):
    """``(M + M^T) / 2`` for each matrix of a stack ``(N, n, n)``."""
    return (M + np.swapaxes(M, 1, 2)) / 2


def solve_riccati_batched(A, B, Q, R, *, names=None, method=None, tol=_SDA_TOL, max_iter=100):
    """Stabilising solutions of a stack of DAREs ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``.

    The batched counterpart of :func:`fpd_control.design.solve_riccati`: problem ``k`` is
    ``(A[k], B[k], Q[k], R[k])``. Arguments are assumed validated as there (``Q[k]``
    symmetric positive semi-definite, ``R[k]`` symmetric positive definite).

    Parameters
    ----------
    A : (N, n, n) array_like
    B : (N, n, m) array_like
    Q : (N, n, n) array_like
    R : (N, m, m) array_like
    names : sequence of str, optional
        How error messages name each problem (``what`` of ``solve_riccati``), e.g.
        ``"subsystem 3 in round 2"``; default ``"problem k of the stack"``.
    method : {None, 'slycot', 'scipy'}, optional
        Solver of the fallback (``control.dare``).
    tol : float
        Relative change of the doubling iterate at which a problem counts as converged.
    max_iter : int
        Maximal number of doubling steps (each squares the closed-loop contraction).

    Returns
    -------
    K : (N, m, n) ndarray
        Gains ``K[k] = (R[k] + B[k]'P[k]B[k])^-1 B[k]'P[k]A[k]``.
    P : (N, n, n) ndarray
        Stabilising Riccati solutions.
    E : (N, n) ndarray
        Eigenvalues of ``A[k] - B[k] K[k]``.

    Raises
    ------
    FPDDimensionError
        Stacks of inconsistent shapes.
    NotStabilizableError, DesignError
        Raised by :func:`fpd_control.design.solve_riccati` for the first problem that the
        doubling did not solve and the fallback could not solve either; the message names it.

    Notes
    -----
    Structure-preserving doubling (Chu, Fan and Lin 2005) with ``A_0 = A``,
    ``G_0 = B R^-1 B'``, ``H_0 = Q``:

    ``A_{k+1} = A_k (I + G_k H_k)^-1 A_k``,
    ``G_{k+1} = G_k + A_k (I + G_k H_k)^-1 G_k A_k'``,
    ``H_{k+1} = H_k + A_k' H_k (I + G_k H_k)^-1 A_k``.

    ``H_k`` converges quadratically to the stabilising solution ``P`` whenever it exists
    and no closed-loop eigenvalue lies on the unit circle. Every doubling result is checked
    (finite, DARE residual ``<= 1e-9 ||P||_1``, ``max |E| < 1``); problems failing a check
    go one by one to the PBH test (:func:`check_stabilisable`) and ``solve_riccati``
    (``control.dare``), which either solves them or raises ``NotStabilizableError`` or
    ``DesignError`` naming them. Problems that converge early leave
    the iteration, so a few slow problems do not slow the rest.

    References
    ----------
    E. K.-W. Chu, H.-Y. Fan and W.-W. Lin, "A structure-preserving doubling algorithm for
    continuous-time algebraic Riccati equations", Linear Algebra Appl. 396 (2005) 55-80
    (and the discrete-time SDA therein).

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.design import solve_riccati
    >>> from fpd_control.riccati import solve_riccati_batched
    >>> rng = np.random.default_rng(0)
    >>> A = rng.standard_normal((200, 4, 4)); B = rng.standard_normal((200, 4, 1))
    >>> Q = np.broadcast_to(np.eye(4), (200, 4, 4)); R = np.ones((200, 1, 1))
    >>> K, P, E = solve_riccati_batched(A, B, Q, R)
    >>> K7, P7, E7 = solve_riccati(A[7], B[7], np.eye(4), np.ones((1, 1)))
    >>> bool(np.allclose(P[7], P7, rtol=1e-10, atol=0) and np.all(np.abs(E) < 1))
    True
    """
    A, B, Q, R = _check_stacks(A, B, Q, R)
    N, n, m = B.shape
    K = np.zeros((N, m, n))
    P = np.zeros((N, n, n))
    E = np.zeros((N, n), dtype=complex)
    if N == 0:
        return K, P, E
    Bt = np.swapaxes(B, 1, 2)
    G0 = _symmetrize_stack(B @ np.linalg.solve(R, Bt))                  # G_0 = B R^-1 B'
    P, ok = _doubling(A, G0, _symmetrize_stack(Q.copy()), tol, max_iter)
    idx = np.flatnonzero(ok)
    if idx.size:
        Pk, Ak, Bk = P[idx], A[idx], B[idx]
        Bkt = Bt[idx]
        with np.errstate(all="ignore"):
            H = _symmetrize_stack(R[idx] + Bkt @ Pk @ Bk)
            try:
                Kk = np.linalg.solve(H, Bkt @ Pk @ Ak)                 # K = H^-1 B'PA
            except np.linalg.LinAlgError:
                Kk = np.full((idx.size, m, n), np.nan)
            AkT = np.swapaxes(Ak, 1, 2)
            res = Q[idx] + AkT @ Pk @ Ak - AkT @ Pk @ Bk @ Kk - Pk
            rel = np.abs(res).sum(axis=(1, 2)) / np.maximum(
                np.abs(Pk).sum(axis=(1, 2)), np.finfo(float).tiny)
            good = np.isfinite(rel) & (rel <= _RESIDUAL_TOL)
            Ek = np.zeros((idx.size, n), dtype=complex)
            if np.any(good):
                Ek[good] = np.linalg.eigvals(Ak[good] - Bk[good] @ Kk[good])
            good &= np.max(np.abs(Ek), axis=1) < 1
        K[idx[good]], E[idx[good]] = Kk[good], Ek[good]
        P[idx[good]] = Pk[good]
        ok[idx[~good]] = False
    for k in np.flatnonzero(~ok):
        what = names[k] if names is not None else f"problem {k} of the stack"
        check_stabilisable(A[k], B[k], what)
        K[k], P[k], E[k] = solve_riccati(A[k], B[k], Q[k], R[k], method=method, what=what)
    return K, P, E

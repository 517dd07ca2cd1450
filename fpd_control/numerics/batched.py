"""Stacked iterations of the Riccati layer: many small problems at once, by batched products.

The kernels under :func:`fpd_control.numerics.riccati.solve_riccati_batched` (which accepts
their results one by one and solves the rest with the single-problem solver):

- :func:`thin_matmul`: products of stacks, by broadcasting for one input;
- :func:`riccati_gain` and :func:`relative_residual`: the DARE's gain and relative residual of
  one problem or of each problem of a stack;
- :func:`stein_doubling`: stacked Stein equations ``X = A' X A + W`` by Smith's doubling;
- :func:`sda_doubling`: the structure-preserving doubling iteration of stacked DAREs;
- :func:`newton_kleinman_batched`: Newton-Kleinman steps on a stack from given iterates.

They return what they computed and a mask of the problems that converged; they raise nothing
of their own, decide nothing about accuracy or stability and take their arrays as given (the
public :func:`~fpd_control.numerics.riccati.riccati_residual` and
:func:`~fpd_control.numerics.riccati.solve_stein_batched` validate theirs, then call these).
Every function accepts complex (Hermitian) problems, which the spatially invariant design of
:func:`fpd_control.circulant_design` solves one per spatial frequency.
"""

import numpy as np

__all__ = [
    "REFINE_TARGET",
    "conj_transpose",
    "hermitian_part",
    "thin_matmul",
    "riccati_gain",
    "relative_residual",
    "stein_doubling",
    "sda_doubling",
    "newton_kleinman_batched",
]

#: Newton refinement aims at a relative residual far below ``RESIDUAL_TOL``
#: (:mod:`fpd_control.numerics.riccati`): an iterate at or below this satisfies the DARE.
REFINE_TARGET = 1e-13

# A Newton-Kleinman step counts as converged at a relative change below this (quadratic
# convergence: the error is then of order cond * 1e-16).
_NEWTON_ACCEPT = 1e-8


# ---------------------------------------------------------------------------------------------
# Small helpers on single matrices and stacks


def conj_transpose(M):
    """Conjugate transpose of a matrix or of each matrix of a stack (for real ``M`` a
    transposed view, not a copy: ``np.conj`` of a real array copies it, and that copy cost
    more than the small batched products it fed)."""
    T = np.swapaxes(M, -1, -2)
    return np.conj(T) if np.iscomplexobj(T) else T


def hermitian_part(M):
    """``(M + M^H) / 2``: the Hermitian (symmetric) part, of a matrix or a stack."""
    return (M + conj_transpose(M)) / 2


def _norm1(M):
    """Entrywise 1-norm ``sum |M_ij|`` of a matrix, or of each matrix of a stack."""
    return np.abs(M).sum(axis=(-2, -1))


def _sqnorm(M):
    """Squared Frobenius norm of each matrix of a stack (one pass, no temporaries)."""
    if np.iscomplexobj(M):
        return np.einsum("nij,nij->n", M.conj(), M).real
    return np.einsum("nij,nij->n", M, M)


def _Hc(M):
    """Conjugate transpose of a stack for batched products: contiguous when complex (the
    products are then faster), a view when real (as fast, and no copy)."""
    T = conj_transpose(M)
    return np.ascontiguousarray(T) if np.iscomplexobj(T) else T


def thin_matmul(X, Y):
    """``X @ Y`` of stacks; with an inner dimension of 1 (one input: ``B K``, ``R K``,
    ``K' (R K)``) by broadcasting, the same numbers without the per-matrix cost of a product."""
    return X * Y if X.shape[-1] == 1 else X @ Y


def relative_residual(A, B, Q, R, P):
    """The relative residual of :func:`~fpd_control.numerics.riccati.riccati_residual`, of
    arrays taken as given (one problem or stacks with a leading axis): ``inf`` where it is not
    finite, quietly."""
    with np.errstate(all="ignore"):
        BtP = conj_transpose(B) @ P
        BtPA, H = BtP @ A, R + BtP @ B
        if H.shape[-1] == 1:
            G = BtPA / H
        elif H.ndim == 3:
            G = _solve_stack(H, BtPA)  # NaN (residual inf) for a singular problem only
        else:
            try:
                G = np.linalg.solve(H, BtPA)
            except np.linalg.LinAlgError:
                return float("inf")
        res = Q + conj_transpose(A) @ P @ A - thin_matmul(conj_transpose(BtPA), G) - P
        rel = _norm1(res) / np.maximum(np.maximum(_norm1(P), _norm1(Q)), np.finfo(float).tiny)
    rel = np.where(np.isfinite(rel), rel, np.inf)
    return float(rel) if np.ndim(rel) == 0 else rel


def riccati_gain(A, B, R, P):
    """``K = (R + B'PB)^-1 B'PA`` (single or stacked; one input: a division). In a stack, a
    problem with a singular ``R + B'PB`` gets a NaN gain and the others their gains."""
    BtP = (_Hc(B) if np.ndim(B) == 3 else conj_transpose(B)) @ P
    H = hermitian_part(R + BtP @ B)
    if H.shape[-1] == 1:
        return (BtP @ A) / H
    return _solve_stack(H, BtP @ A) if H.ndim == 3 else np.linalg.solve(H, BtP @ A)


# ---------------------------------------------------------------------------------------------
# Stacked iterations


def _rel_change(new, old):
    """Relative change ``||new - old||_F / ||new||_F`` of each matrix of a stack."""
    return np.sqrt(_sqnorm(new - old) / np.maximum(_sqnorm(new), np.finfo(float).tiny))


def _solve_stack(W, Y):
    """``W^-1 Y`` for each problem; problems with a singular ``W`` get NaN."""
    try:
        return np.linalg.solve(W, Y)
    except np.linalg.LinAlgError:
        out = np.full(Y.shape, np.nan, dtype=np.result_type(W, Y))
        for k in range(W.shape[0]):
            try:
                out[k] = np.linalg.solve(W[k], Y[k])
            except np.linalg.LinAlgError:
                pass
        return out


def sda_doubling(A, G, H, tol, max_iter):
    """Structure-preserving doubling of stacked DAREs, from ``A_0 = A``, ``G_0 = G = B R^-1 B'``
    and ``H_0 = H = Q`` (each ``(N, n, n)``).

    Returns ``(P, converged)``: the last ``H_k`` (which tends to the stabilising solution) of
    each problem whose relative change fell to ``tol`` within ``max_iter`` doublings, and the
    mask of those problems. Problems leave the iteration as they converge, or as their
    iterates stop being finite.
    """
    N, n, _ = A.shape
    P = np.array(H, copy=True)
    done = np.zeros(N, dtype=bool)
    active = np.arange(N)
    Ak, Gk, Hk = A.copy(), G.copy(), H.copy()
    eye = np.eye(n)
    for _ in range(max_iter):
        if active.size == 0:
            break
        with np.errstate(all="ignore"):
            # W = I + G_k H_k;  Z = W^-1 [A_k, G_k]
            Z = _solve_stack(eye + Gk @ Hk, np.concatenate([Ak, Gk], axis=2))
            ZA, ZG = Z[:, :, :n], Z[:, :, n:]
            AkH = _Hc(Ak)
            A_new = Ak @ ZA  # A_{k+1} = A_k W^-1 A_k
            G_new = hermitian_part(Gk + Ak @ ZG @ AkH)  # G_{k+1} = G_k + A_k W^-1 G_k A_k'
            H_new = hermitian_part(Hk + AkH @ Hk @ ZA)  # H_{k+1} = H_k + A_k' H_k W^-1 A_k
            change = _rel_change(H_new, Hk)
        finite = np.isfinite(change)
        conv = finite & (change <= tol)
        if conv.any():
            P[active[conv]] = H_new[conv]
            done[active[conv]] = True
        keep = finite & ~conv
        active = active[keep]
        Ak, Gk, Hk = _rows((A_new, G_new, H_new), keep, keep.size)
    return P, done


def stein_doubling(A, W, *, tol=1e-14, max_iter=60):
    """Smith's doubling for the stacked Stein equations ``X = A' X A + W``, of arrays taken as
    given: ``(X, converged)`` as :func:`~fpd_control.numerics.riccati.solve_stein_batched`
    returns them (NaN for the problems that did not converge).

    A problem stops when ``||A^(2^(k+1))||_F < 1`` (so ``A`` is stable: a weight ``W`` blind
    to an unstable mode makes the terms vanish as well) and either its last term is below
    ``tol`` of the sum or ``||A^(2^(k+1))||_F^2 <= tol``: the rest of the series,
    ``A_{k+1}' X A_{k+1}``, is then below ``tol`` of the solution. Either way a converged
    problem's ``A`` is proved stable."""
    A = np.asarray(A)
    W = np.asarray(W)
    dtype = np.result_type(A, W, float)
    N = A.shape[0]
    X = np.array(W, dtype=dtype, copy=True)
    out = np.full(X.shape, np.nan, dtype=dtype)
    done = np.zeros(N, dtype=bool)
    active = np.arange(N)
    Ak = np.array(A, dtype=dtype, copy=True)
    for _ in range(max_iter):
        if active.size == 0:
            break
        with np.errstate(all="ignore"):
            term = _Hc(Ak) @ (X @ Ak)  # A_k' X_k A_k, A_k = A^(2^k)
            X = X + term  # X_{k+1} = sum_{j < 2^(k+1)} A'^j W A^j
            nX = _sqnorm(X)
            Ak = Ak @ Ak
            power = _sqnorm(Ak)
            # a small last term, or the tail A_{k+1}' X A_{k+1} <= ||A_{k+1}||^2 X below tol X
            # (the next term would pass the first test, and its contribution is below the
            # rounding); either counts only with ||A_{k+1}||_F < 1, which proves A stable (a
            # weight W blind to an unstable or unit-modulus mode makes the terms vanish too)
            small = (_sqnorm(term) <= tol * tol * nX) | (power <= tol)
            small &= power < 1.0
        finite = np.isfinite(nX)
        conv = finite & small
        if conv.any():
            out[active[conv]] = hermitian_part(X[conv])
            done[active[conv]] = True
        keep = finite & ~small
        if not keep.all():
            active, X, Ak = active[keep], X[keep], Ak[keep]
    return out, done


def newton_kleinman_batched(A, B, Q, R, P0, tol, max_steps, *, residuals=False):
    """Newton-Kleinman steps on a stack of DAREs from the iterates ``P0`` (N, n, n).

    Each step: ``K = (R + B'PB)^-1 B'PA``, ``P <- Stein(A - BK, Q + K'RK)``
    (:func:`stein_doubling`). Returns ``(P, converged)``: the solutions of the problems
    that converged within ``max_steps`` steps (NaN elsewhere) and their mask; with
    ``residuals=True`` also the :func:`relative_residual` of each solution where the steps
    computed it (NaN elsewhere), so that their acceptance need not compute it again. ``tol``
    is unused (the steps stop at a relative change of 1e-8, or earlier once the iterate's
    residual is at most :data:`REFINE_TARGET`); a problem whose Stein series diverges (its
    gain does not stabilise ``A``) leaves the iteration unsolved.
    """
    N = A.shape[0]
    P = np.array(P0, copy=True)
    out = np.full(P.shape, np.nan, dtype=P.dtype)
    done = np.zeros(N, dtype=bool)
    known = np.full(N, np.nan)
    active = np.arange(N)
    Aa, Ba, Qa, Ra = A, B, Q, R
    for _ in range(max_steps):
        if active.size == 0:
            break
        with np.errstate(all="ignore"):
            try:
                K = riccati_gain(Aa, Ba, Ra, P)  # K = (R + B'PB)^-1 B'PA
            except np.linalg.LinAlgError:
                break
            Acl = Aa - thin_matmul(Ba, K)
            # W = Q + K'RK
            W = hermitian_part(Qa + thin_matmul(_Hc(K), thin_matmul(Ra, K)))
            P_new, ok = stein_doubling(Acl, W)
            change = _rel_change(P_new, P)
        # quadratic convergence: after a change of 1e-8 the error is of order cond * 1e-16;
        # a larger change is accepted when the new iterate already satisfies the DARE
        conv = ok & (change <= _NEWTON_ACCEPT)
        check = np.flatnonzero(ok & ~conv & (change <= 1e-3))
        res = np.full(active.size, np.nan)
        if check.size:
            res[check] = relative_residual(*_rows((Aa, Ba, Qa, Ra, P_new), check, active.size))
            conv[check[res[check] <= REFINE_TARGET]] = True
        out[active[conv]] = P_new[conv]
        done[active[conv]] = True
        known[active[conv]] = res[conv]
        keep = ok & ~conv
        if keep.all():
            P = P_new
            continue
        active = active[keep]
        P, Aa, Ba, Qa, Ra = _rows((P_new, Aa, Ba, Qa, Ra), keep, keep.size)
    return (out, done, known) if residuals else (out, done)


def _rows(arrays, index, size):
    """The rows ``index`` (a mask or indices) of each of ``arrays``: the arrays themselves
    when those are all ``size`` rows (no copies)."""
    every = index.all() if index.dtype == bool else index.size == size
    return arrays if every else tuple(X[index] for X in arrays)

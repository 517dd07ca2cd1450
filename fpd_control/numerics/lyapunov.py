"""Stationary covariances ``X = Acl X Acl' + W`` of Schur-stable linear loops.

:func:`stationary_covariance`, dense: Smith's doubling in a balanced basis, stopped when every
variance has converged, with the residual of the equation checked afterwards.
"""

import warnings
from typing import NamedTuple

import numpy as np
import scipy.linalg

from ..errors import FPDValueError, FPDWarning
from .linalg import symmetrize

__all__ = [
    "RESIDUAL_LIMIT",
    "stationary_covariance",
]

# ---------------------------------------------------------------------------------------------
# Dense: Smith's doubling in a balanced basis

#: Relative residual (see :func:`stationary_covariance`) above which a dense solution is not
#: accepted as converged. A converged doubling leaves about 1e-16 on well-conditioned loops
#: and about 1e-9 at the stability margin (spectral radius ``1 - 1e-8``).
RESIDUAL_LIMIT = 1e-8
#: Doublings tried after the variances have converged while the residual is above the limit.
_EXTRA_DOUBLINGS = 3
#: Relative change of a variance below which the doubling has converged (one rounding unit).
_DOUBLING_EPS = 2.0**-53


class _Basis(NamedTuple):
    """``A = T⁻¹ Acl T`` and ``W = T⁻¹ W T⁻¹`` for ``T = diag(t)`` (``t`` powers of two)."""

    A: np.ndarray
    W: np.ndarray
    t: np.ndarray


class _Doubled(NamedTuple):
    """The doubling's ``X`` (balanced basis), its doublings and its relative residual."""

    X: np.ndarray
    doublings: int
    residual: float


def _power_of_two(v):
    return np.exp2(np.round(np.log2(v)))


def _balanced_basis(Acl, W):
    """The basis in which every noise variance is about 1: ``t_i = sqrt(W_ii)`` rounded to a
    power of two (exact scaling; ``t_i = sqrt(max W_jj)`` for a state without noise of its
    own). Falls back to one common scale when the scaled loop overflows."""
    d = np.abs(np.real(np.diagonal(W)))
    common = _power_of_two(np.sqrt(d.max()))
    t = np.where(d > 0, _power_of_two(np.sqrt(np.where(d > 0, d, 1.0))), common)
    with np.errstate(all="ignore"):
        A = Acl * (t[None, :] / t[:, None])  # T⁻¹ Acl T
        Wt = W / np.outer(t, t)
    if np.all(np.isfinite(A)) and np.all(np.isfinite(Wt)):
        return _Basis(A, Wt, t)
    t = np.full(d.shape, common)
    return _Basis(np.asarray(Acl), W / (common * common), t)


def _relative_residual(A, X, W):
    """``max_ij |R_ij| / (|X| + |A||X||A|' + |W|)_ij`` with ``R = X - A X A' - W``: the
    residual relative to the size of the equation's terms, entry by entry (0 where both are
    0); ``inf`` when the residual is not finite."""
    with np.errstate(all="ignore"):
        R = X - A @ X @ A.conj().T - W
        absA = np.abs(A)
        size = np.abs(X) + absA @ np.abs(X) @ absA.T + np.abs(W)
        if not np.all(np.isfinite(R)):
            return float("inf")
        ratio = np.where(size > 0, np.abs(R) / np.where(size > 0, size, 1.0), np.abs(R) * np.inf)
    ratio = np.nan_to_num(ratio, nan=0.0)
    return float(ratio.max()) if ratio.size else 0.0


def _doubling(A, W, max_doublings=64):
    """Smith's doubling ``X_{k+1} = X_k + A_k X_k A_k'``, ``A_{k+1} = A_k^2`` from
    ``X_0 = W``; ``X_k`` sums the first ``2^k`` terms of ``sum_j A^j W A'^j``. Stops when no
    variance changes by more than one rounding unit and the relative residual is at most
    :data:`RESIDUAL_LIMIT` (a few more doublings are tried if it is not)."""
    X, Ak = np.array(W, dtype=np.result_type(A, W, float)), A
    converged_at = None
    for k in range(max_doublings):
        term = Ak @ X @ Ak.conj().T
        X = X + term
        if not np.all(np.isfinite(X)):
            return _Doubled(X, k + 1, float("inf"))
        # a variance-relative test: invariant under the scaling of each state
        if np.all(np.abs(np.diagonal(term)) <= _DOUBLING_EPS * np.abs(np.diagonal(X))):
            residual = _relative_residual(A, X, W)
            if residual <= RESIDUAL_LIMIT:
                return _Doubled(X, k + 1, residual)
            converged_at = k if converged_at is None else converged_at
            if k >= converged_at + _EXTRA_DOUBLINGS:
                return _Doubled(X, k + 1, residual)
        Ak = Ak @ Ak
    return _Doubled(X, max_doublings, _relative_residual(A, X, W))


def _loewner_bound(A, X, W):
    """``delta = ||L⁻¹ R L⁻ᵀ||_F`` (``W = L L'``, ``R`` the residual): then
    ``-delta X_exact <= X - X_exact <= delta X_exact``; ``inf`` when ``W`` is singular."""
    try:
        L = np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        return float("inf")
    with np.errstate(all="ignore"):
        R = X - A @ X @ A.conj().T - W
        M = scipy.linalg.solve_triangular(L, R, lower=True)
        M = scipy.linalg.solve_triangular(L, M.conj().T, lower=True)
        delta = float(np.linalg.norm(M))
    return delta if np.isfinite(delta) else float("inf")


def _check_residual(basis, doubled):
    """Accept a converged doubling; otherwise warn with a rigorous relative bound below 1,
    or refuse."""
    if doubled.residual <= RESIDUAL_LIMIT:
        return
    delta = _loewner_bound(basis.A, doubled.X, basis.W)
    what = (
        f"the stationary covariance (Lyapunov equation X = Acl X Acl' + W) did not converge "
        f"to working accuracy in {doubled.doublings} doublings: its relative residual is "
        f"{doubled.residual:.2g} (above {RESIDUAL_LIMIT:g})"
    )
    if delta < 1:
        warnings.warn(
            f"{what}; X is within a factor 1 +- {delta:.2g} of the exact solution (in the "
            f"Loewner order, a bound from the residual)",
            FPDWarning,
            stacklevel=3,
        )
        return
    raise FPDValueError(
        f"{what}, and the residual bounds its error only by {delta:.2g} relative: the loop is "
        f"too close to instability or too non-normal for double precision"
    )


def stationary_covariance(Acl, W):
    """Stationary covariance ``X = Acl X Acl' + W`` of a Schur-stable loop (dense).

    Parameters
    ----------
    Acl : (n, n) array_like
        The closed loop, Schur stable.
    W : (n, n) array_like
        The noise covariance (symmetric positive semidefinite).

    Returns
    -------
    (n, n) ndarray
        ``X``, exactly symmetric; ``inf`` entries when it overflows.

    Raises
    ------
    FPDValueError
        The residual check fails and bounds the error by no less than 100 % (see Notes).

    Warns
    -----
    FPDWarning
        The residual check fails but bounds the relative error below 1; the message gives
        the bound.

    Notes
    -----
    The equation is solved in a balanced basis ``T⁻¹ X T⁻¹`` with ``T = diag(t)``,
    ``t_i ~ sqrt(W_ii)`` (powers of two, so the scaling is exact), in which every noise
    variance is about 1: noise sources 18 orders of magnitude apart cost no accuracy.
    Smith's doubling ``X_{k+1} = X_k + A_k X_k A_k'``, ``A_{k+1} = A_k^2`` from ``X_0 = W``
    (``X_k`` sums the first ``2^k`` terms of ``sum_j Acl^j W Acl'^j``: positive semidefinite
    terms, O(n^3) per doubling, about 30 doublings at the stability margin) stops when no
    variance ``X_ii`` changes by more than one rounding unit: a test on each state's own
    scale, not on the largest entry (which stopped before a slow, weakly excited state
    had converged).

    Check: the relative residual ``max_ij |R_ij| / (|X| + |Acl||X||Acl|' + |W|)_ij`` of
    ``R = X - Acl X Acl' - W`` (invariant under the scaling) must be at most
    :data:`RESIDUAL_LIMIT` (``1e-8``; about ``1e-16`` on well-conditioned loops, ``1e-9`` at
    the stability margin). If it is not after a few more doublings, the error is bounded by
    ``delta = ||L⁻¹ R L⁻ᵀ||_F`` (``W = L L'``): ``(1 - delta) X_exact <= X <= (1 + delta)
    X_exact`` in the Loewner order (up to the rounding of ``R``). ``delta < 1`` gives an
    :class:`~fpd_control.FPDWarning` with it; otherwise (or for a singular ``W``) an
    :class:`~fpd_control.FPDValueError`.

    scipy's ``solve_discrete_lyapunov`` is not used: its bilinear method (n >= 10) loses all
    accuracy on strongly non-normal loops (the chain ``0.99 I + 10 S`` of 10 nodes: a trace
    ten orders of magnitude too small) and near eigenvalues -1 (63 % off at
    ``rho = 1 - 1e-8``), silently.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.diag([0.1, 0.99999])                 # a fast node and a slow one
    >>> W = np.diag([1e18, 1.0])                    # noise 18 orders of magnitude apart
    >>> X = stationary_covariance(A, W)
    >>> bool(np.isclose(X[1, 1], 1 / (1 - 0.99999**2), rtol=1e-12))
    True
    """
    W = np.asarray(W)
    if W.size == 0 or not np.any(W):
        return np.zeros(W.shape, dtype=np.result_type(Acl, W, float))
    basis = _balanced_basis(np.asarray(Acl), W)
    with np.errstate(all="ignore"):
        doubled = _doubling(basis.A, basis.W)
    if not np.all(np.isfinite(doubled.X)):
        return np.full(W.shape, np.inf)
    _check_residual(basis, doubled)
    with np.errstate(over="ignore", invalid="ignore"):
        return symmetrize(doubled.X * np.outer(basis.t, basis.t))

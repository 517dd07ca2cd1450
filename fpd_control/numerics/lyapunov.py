"""Stationary covariances ``X = Acl X Acl' + W`` of Schur-stable linear loops.

Two solvers, each with a stated accuracy:

- :func:`stationary_covariance`, dense: Smith's doubling in a balanced basis, stopped when
  every variance has converged, with the residual of the equation checked afterwards.
- :func:`series_trace`, sparse, for networks of ``10**5``-``10**6`` nodes: ``tr(Q X)`` as the
  truncated series ``sum_j tr(Z_j' Q Z_j)``, ``Z_j = Acl^j F`` (``W = F F'``), which never
  forms an n x n array, stopped by a rigorous bound of its remainder
  (:func:`series_bound`: a norm in which a power of ``Acl`` contracts).
"""

import collections
import dataclasses
import time
import warnings
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, FPDWarning, SizeLimitError
from .validation import (
    DEFAULT_MEMORY_LIMIT,
    as_array,
    as_int,
    as_memory_limit,
    as_positive,
    as_real,
    as_sparse_matrix,
    check_memory,
)

__all__ = [
    "RESIDUAL_LIMIT",
    "SeriesBound",
    "SeriesResult",
    "TraceWeight",
    "series_bound",
    "series_trace",
    "stationary_covariance",
]

# ---------------------------------------------------------------------------------------------
# The arguments


def _dense_operand(X, name, shape):
    """``X`` as a finite real ndarray of ``shape`` (``None``: any size), without a copy when
    it already is one (the dense solve keeps its memory near one copy of its operands)."""
    if not (isinstance(X, np.ndarray) and X.dtype.kind == "f"):
        X = as_array(X, name, shape)
    elif X.ndim != len(shape) or any(
        s is not None and s != k for s, k in zip(shape, X.shape, strict=True)
    ):
        raise FPDDimensionError(f"{name} must be of shape {shape}, got {X.shape}")
    elif not np.all(np.isfinite(X)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return X


def _sparse_loop(Acl):
    """The sparse loop ``Acl`` of :func:`series_bound` and :func:`series_trace`: a square,
    finite, real CSR matrix (kept as it is when it already is one)."""
    if not (scipy.sparse.issparse(Acl) and Acl.format == "csr" and Acl.dtype.kind == "f"):
        Acl = as_sparse_matrix(Acl, "Acl")
    elif not np.all(np.isfinite(Acl.data)):
        raise FPDValueError("Acl must be finite, got NaN or Inf entries")
    if Acl.shape[0] != Acl.shape[1] or 0 in Acl.shape:
        raise FPDDimensionError(f"Acl must be a non-empty square matrix, got shape {Acl.shape}")
    return Acl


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


#: Spread of the noise scales (``max t / min t``) above which the equation is solved in the
#: balanced basis itself rather than with one common scale.
_BALANCE_SPREAD = 2.0**64


def _balanced_basis(Acl, W):
    """The basis in which every noise variance is about 1: ``t_i = sqrt(W_ii)`` rounded to a
    power of two (``t_i = sqrt(max W_jj)`` for a state without noise of its own).

    Scaling by powers of two is exact in floating point, and the doubling, its stopping test
    and the residual check are invariant under it: only the range of the numbers changes.
    So when the scales span at most :data:`_BALANCE_SPREAD`, one common scale (no copy of
    ``Acl``) gives bit for bit the balanced result; beyond, the balanced basis keeps every
    state in range. Falls back to the common scale when the scaled loop overflows."""
    d = np.abs(np.real(np.diagonal(W)))
    common = _power_of_two(np.sqrt(d.max()))
    t = np.where(d > 0, _power_of_two(np.sqrt(np.where(d > 0, d, 1.0))), common)
    if t.max() / t.min() > _BALANCE_SPREAD:
        with np.errstate(all="ignore"):
            A = Acl * t[None, :]  # T⁻¹ Acl T
            A /= t[:, None]
            Wt = W / t[:, None]  # T⁻¹ W T⁻¹
            Wt /= t[None, :]
        if np.all(np.isfinite(A)) and np.all(np.isfinite(Wt)):
            return _Basis(A, Wt, t)
    return _Basis(Acl, W / (common * common), np.full(d.shape, common))


#: Rows of the residual computed at a time (its memory: 2 n x n arrays and a few row blocks).
_RESIDUAL_ROWS = 256


def _relative_residual(A, X, W):
    """``max_ij |R_ij| / (|X| + |A||X||A|' + |W|)_ij`` with ``R = X - A X A' - W``: the
    residual relative to the size of the equation's terms, entry by entry (0 where both are
    0; ``inf`` for a residual where the equation has no terms, or one that is not finite).
    Computed in blocks of rows."""
    absA, absX = np.abs(A), np.abs(X)
    At = A.conj().T
    worst = 0.0
    with np.errstate(all="ignore"):
        for lo in range(0, X.shape[0], _RESIDUAL_ROWS):
            rows = slice(lo, lo + _RESIDUAL_ROWS)
            R = np.abs(X[rows] - (A[rows] @ X) @ At - W[rows])
            size = absX[rows] + (absA[rows] @ absX) @ absA.T + np.abs(W[rows])
            if not np.all(np.isfinite(R)) or np.any(R[size == 0] > 0):
                return float("inf")
            ratio = np.divide(R, size, out=np.zeros_like(R), where=size > 0)
            worst = max(worst, float(np.nan_to_num(ratio.max(), nan=0.0)) if ratio.size else 0)
    return worst


def _doubling(A, W, max_doublings=64):
    """Smith's doubling ``X_{k+1} = X_k + A_k X_k A_k'``, ``A_{k+1} = A_k^2`` from
    ``X_0 = W``; ``X_k`` sums the first ``2^k`` terms of ``sum_j A^j W A'^j``. Stops when no
    variance changes by more than one rounding unit and the relative residual is at most
    :data:`RESIDUAL_LIMIT` (a few more doublings are tried if it is not)."""
    X, Ak = np.array(W, dtype=np.result_type(A, W, float)), A
    converged_at = None
    for k in range(max_doublings):
        term = Ak @ X
        term = term @ Ak.conj().T
        X += term
        if not np.all(np.isfinite(X)):
            return _Doubled(X, k + 1, float("inf"))
        # a variance-relative test: invariant under the scaling of each state
        converged = np.all(np.abs(np.diagonal(term)) <= _DOUBLING_EPS * np.abs(np.diagonal(X)))
        del term
        if converged:
            Ak = None  # the residual's memory; formed again below in the rare case it fails
            residual = _relative_residual(A, X, W)
            converged_at = k if converged_at is None else converged_at
            if residual <= RESIDUAL_LIMIT or k >= converged_at + _EXTRA_DOUBLINGS:
                return _Doubled(X, k + 1, residual)
            Ak = np.linalg.matrix_power(A, 2**k)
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
        The residual check fails and bounds the error by no less than 100 % (see Notes);
        NaN, Inf or complex entries.
    FPDArgumentError, FPDDimensionError
        ``Acl`` not a square array of real numbers, ``W`` not of its shape.

    Warns
    -----
    FPDWarning
        The residual check fails but bounds the relative error below 1; the message gives
        the bound.

    Notes
    -----
    The equation is solved in a balanced basis ``T⁻¹ X T⁻¹`` with ``T = diag(t)``,
    ``t_i ~ sqrt(W_ii)`` (powers of two, so the scaling is exact), in which every noise
    variance is about 1: noise sources 18 orders of magnitude apart cost no accuracy (and
    noise 1e-300 next to 1e300 stays in range). The arithmetic below is invariant under that
    scaling, so the basis is formed explicitly only when the scales span more than 2^64;
    below, one common scale gives the same numbers bit for bit without a copy of ``Acl``.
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
    Acl = _dense_operand(Acl, "Acl", (None, None))
    if Acl.shape[0] != Acl.shape[1]:
        raise FPDDimensionError(f"Acl must be square, got shape {Acl.shape}")
    W = _dense_operand(W, "W", Acl.shape)
    if W.size == 0 or not np.any(W):
        return np.zeros(W.shape, dtype=np.result_type(Acl, W, float))
    basis = _balanced_basis(Acl, W)
    with np.errstate(all="ignore"):
        doubled = _doubling(basis.A, basis.W)
    if not np.all(np.isfinite(doubled.X)):
        return np.full(W.shape, np.inf)
    _check_residual(basis, doubled)
    X = doubled.X
    with np.errstate(over="ignore", invalid="ignore"):
        X *= basis.t[:, None]  # T X T, in place
        X *= basis.t[None, :]
        X += X.T  # exactly symmetric
        X *= 0.5
    return X


# ---------------------------------------------------------------------------------------------
# Sparse: a norm in which a power of the loop contracts


class SeriesBound(NamedTuple):
    """A contraction of the loop's powers: ``||Acl^p z||_d <= c ||z||_d`` for every ``z``.

    ``||z||_d^2 = sum_i d_i |z_i|^2`` (the Euclidean norm when ``weights`` is ``None``).

    Attributes
    ----------
    p : int
        The power.
    c : float
        The bound (a certificate when below 1).
    weights : (n,) ndarray or None
        The weights ``d``.
    gain : float
        An upper bound of ``sum_{k>=0} ||Acl^k||_d^2`` (``inf`` when none is known; then no
        entry of the series' iterates is dropped).
    note : str
        How the bound was found, or why no certificate was.
    """

    p: int
    c: float
    weights: np.ndarray | None
    gain: float
    note: str

    @property
    def certified(self):
        """True when ``c < 1``: the series of the stationary covariance has a rigorous tail."""
        return bool(self.c < 1)


def _abs_powers(Acl, fill_budget, max_power):
    """``(p, Acl^p)`` for ``p = 1, 2, 4, ...`` while the estimated fill of the next square
    (``nnz^2 / n``) and its actual fill stay within ``fill_budget``, up to ``max_power``;
    stops after a power that is 0."""
    M, p = scipy.sparse.csr_matrix(Acl), 1
    while True:
        yield p, M
        if p >= max_power or M.nnz == 0 or M.nnz**2 / max(M.shape[0], 1) > fill_budget:
            return
        with np.errstate(all="ignore"):
            M = M @ M
        p *= 2
        if M.nnz > fill_budget:
            return


def _power_norms(Acl, fill_budget=2e7, max_power=64):
    """``[(p, c_p)]`` with ``c_p = sqrt(||Acl^p||_1 ||Acl^p||_inf) >= ||Acl^p||_2`` for the
    powers of :func:`_abs_powers`."""
    out = []
    for p, M in _abs_powers(Acl, fill_budget, max_power):
        absM = abs(M)
        with np.errstate(over="ignore"):  # norms beyond 1e308: c = inf, no bound
            c = float(np.sqrt(absM.sum(axis=0).max() * absM.sum(axis=1).max())) if M.nnz else 0.0
        out.append((p, c))
    return out


def _power_norm_bound(Acl, fill_budget=2e7, max_power=64):
    """``(p, c)`` with ``||Acl^p||_2 <= c = sqrt(||Acl^p||_1 ||Acl^p||_inf)`` for the power
    ``p`` in 1, 2, 4, ... (within the fill budget) minimising ``c^(1/p)``; ``c`` may be >= 1."""
    best_p, best_c = 1, np.inf
    for p, c in _power_norms(Acl, fill_budget, max_power):
        if c ** (1.0 / p) < best_c ** (1.0 / best_p) or not np.isfinite(best_c):
            best_p, best_c = p, c
    return best_p, best_c


#: Largest spread ``ln(max d / min d)`` of the weights of a certificate (1e300): within it,
#: ``d`` and the weighted norms stay in the floating-point range.
_MAX_LOG_SPREAD = float(np.log(1e300))
#: A Collatz-Wielandt ratio is inflated by this relative amount for the rounding of ``M x``.
_CW_ROUNDING = 1e-12


def _schur_test(M, x, y):
    """``c >= ||D^½ M D^-½||_2`` for the non-negative ``M``, positive ``x``, ``y`` and
    ``D = diag(y / x)``: Schur's test with the vector ``sqrt(x y)`` gives
    ``c^2 = max_i (M x)_i / x_i * max_i (M' y)_i / y_i`` (Collatz-Wielandt ratios of ``M``
    and ``M'``), inflated by :data:`_CW_ROUNDING`; ``inf`` unless ``x``, ``y`` are positive
    and finite."""
    with np.errstate(all="ignore"):
        ok = np.all(np.isfinite(x) & (x > 0)) and np.all(np.isfinite(y) & (y > 0))
        if not ok:
            return float("inf")
        c = np.sqrt(float(np.max((M @ x) / x)) * float(np.max((M.T @ y) / y)))
    return float(c) * (1.0 + _CW_ROUNDING) if np.isfinite(c) else float("inf")


def _weights(x, y):
    """``d = y / x`` scaled to a spread centred on 1, or ``None`` when its spread
    ``max d / min d`` exceeds 1e300 (the weighted norms would leave the float range)."""
    logd = np.log(y) - np.log(x)
    if logd.max() - logd.min() > _MAX_LOG_SPREAD:
        return None
    return np.exp(logd - 0.5 * (logd.max() + logd.min()))


class _Weighted(NamedTuple):
    """A weighted Schur-test bound: ``c`` for ``|Acl^p|`` with the vectors ``x``, ``y``."""

    c: float
    x: np.ndarray
    y: np.ndarray
    d: np.ndarray


def _weighted(M, x, y):
    """:class:`_Weighted` of ``M`` at ``x``, ``y``, or ``None`` if it is no contraction."""
    c = _schur_test(M, x, y)
    d = _weights(x, y) if c < 1 else None
    return None if d is None else _Weighted(c, x, y, d)


def _perron_vector(M, steps=40):
    """A positive approximate Perron vector of the non-negative ``M`` by power steps (with a
    floor keeping it positive)."""
    v = np.ones(M.shape[0])
    for _ in range(steps):
        w = M @ v + 1e-300
        top = np.max(w)
        if not np.isfinite(top) or top <= 1e-300:
            break
        v = np.maximum(w / top, 1e-12)
    return v


#: Largest loop whose resolvent ``(sigma I - |Acl^p|)⁻¹`` is factorised for weights.
_RESOLVENT_MAX_N = 200_000
_RESOLVENT_MAX_NNZ = 5_000_000


def _resolvent_vectors(M, sigma):
    """``x = (sigma I - M)⁻¹ 1`` and ``y = (sigma I - M')⁻¹ 1`` (one sparse LU), or ``None``
    unless both are positive: they are exactly when ``sigma > rho(M)``, and then
    ``M x = sigma x - 1 < sigma x``, a Collatz-Wielandt vector however non-normal ``M``."""
    n = M.shape[0]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SuperLU on a singular or ill-posed shift
            lu = scipy.sparse.linalg.splu((sigma * scipy.sparse.identity(n) - M).tocsc())
            ones = np.ones(n)
            x, y = lu.solve(ones), lu.solve(ones, trans="T")
    except (RuntimeError, ValueError):
        return None
    good = np.all(np.isfinite(x) & (x > 0)) and np.all(np.isfinite(y) & (y > 0))
    return (x, y) if good else None


def _terms_estimate(w):
    """Terms (per power) a weighted tail bound needs: ``ln(spread(d) 1e10) / ln(1 / c^2)``."""
    return float(np.log(w.d.max() / w.d.min() * 1e10) / -np.log(np.float64(w.c) ** 2))


def _resolvent_bound(M):
    """:class:`_Weighted` from :func:`_resolvent_vectors` at the smallest shift ``sigma``
    found feasible by bisection (in ``log(1 - sigma)``) and at ``1 - (1 - sigma) / 2``,
    whichever needs fewer terms; ``None`` if no shift below ``1 - 1e-9`` is feasible."""

    def feasible(e):
        return _resolvent_vectors(M, 1.0 - 10.0**e)

    lo, hi = -9.0, np.log10(0.5)  # 1 - sigma = 10^e
    best = feasible(hi)
    if best is not None:
        lo = hi
    else:
        best = feasible(lo)
        if best is None:
            return None
        for _ in range(8):  # the feasible exponents are those below log10(1 - rho(M))
            mid = 0.5 * (lo + hi)
            found = feasible(mid)
            if found is not None:
                lo, best = mid, found
            else:
                hi = mid
    wider = feasible(lo - np.log10(2.0))
    options = [_weighted(M, *xy) for xy in (best, wider) if xy is not None]
    options = [w for w in options if w is not None]
    return min(options, key=_terms_estimate) if options else None


def _weighted_bound(M):
    """:class:`_Weighted` with ``c < 1`` for the non-negative ``M = |Acl^p|``, or ``None``:
    Perron vectors first (cheap), then the resolvent (a sparse LU, for strongly non-normal
    loops)."""
    found = _weighted(M, _perron_vector(M), _perron_vector(M.T.tocsr()))
    if found is not None:
        return found
    if M.shape[0] <= _RESOLVENT_MAX_N and M.nnz <= _RESOLVENT_MAX_NNZ:
        return _resolvent_bound(M)
    return None


def series_bound(Acl, *, fill_budget=2e7, max_power=64):
    """A norm in which a power of the sparse loop ``Acl`` contracts.

    Parameters
    ----------
    Acl : (n, n) scipy.sparse matrix
        The loop.
    fill_budget : float
        Most stored entries of a power ``Acl^p`` formed by squaring.
    max_power : int
        Largest power tried.

    Returns
    -------
    SeriesBound
        The certificate (``certified``) or, when there is none, the best unweighted bound
        and the reason in ``note``.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``Acl`` not a non-empty square sparse matrix of finite real numbers, ``fill_budget``
        not positive, ``max_power`` not a positive integer.

    Notes
    -----
    First the Euclidean norm: ``c = sqrt(||Acl^p||_1 ||Acl^p||_inf)`` for ``p = 1, 2, 4, ...``
    (sparse squaring within ``fill_budget`` stored entries, ``p <= max_power``), the ``p``
    minimising ``c^(1/p)``; with it ``gain = prod_{q < p} (1 + c_q^2) / (1 - c^2)`` (``q``
    the powers of two below ``p``). If none of those is below 1 (a non-normal loop whose
    powers grow before they decay), a diagonal weight: for ``M = |Acl^p|`` and positive
    ``x``, ``y``, Schur's test bounds ``||D^½ Acl^p D^-½||_2`` by
    ``c = sqrt(max (M x / x) max (M' y / y))`` with ``D = diag(y / x)``; ``x``, ``y`` are
    Perron vectors of ``M``, ``M'`` (power steps), else ``(sigma I - M)⁻¹ 1`` and its
    transpose (sparse LU, up to 200000 nodes), positive exactly when ``sigma > rho(M)``: a
    certificate whenever ``rho(|Acl^p|) < 1`` (and the weights span at most 1e300), which
    holds for a large enough ``p`` on every Schur-stable loop. Its ``gain`` is
    ``sum_{r<p} c1^(2r) / (1 - c^2)`` with ``c1 >= ||Acl||_d`` by the same test on ``|Acl|``.
    The bounds hold up to the rounding of the sparse products (exact for ``p = 1``).

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> n = 5                                         # the chain 0.99 I + S: ||A^p|| > 1 for
    >>> A = scipy.sparse.diags([0.99 * np.ones(n), np.ones(n - 1)], [0, -1]).tocsr()
    >>> b = series_bound(A)                           # every p <= 64, but a weighted norm
    >>> bool(b.certified and b.p == 1 and 0.99 < b.c < 1 and b.weights is not None)
    True
    """
    Acl = _sparse_loop(Acl)
    fill_budget = as_positive(fill_budget, "fill_budget")
    max_power = as_int(max_power, "max_power", minimum=1)
    norms = _power_norms(Acl, fill_budget, max_power)
    p, c = min(norms, key=lambda pc: (pc[1] ** (1.0 / pc[0]), pc[0]))
    if c < 1:
        with np.errstate(over="ignore"):
            gain = float(np.prod([1.0 + cq * cq for q, cq in norms if q < p])) / (1.0 - c * c)
        return SeriesBound(p, c, None, gain, f"||Acl^{p}||_2 <= {c:.6g}")
    for q, M in _abs_powers(Acl, fill_budget, max_power):
        w = _weighted_bound(abs(M))
        if w is not None:
            # sum_k ||Acl^k||_d^2 <= sum_{r<q} c1^(2r) / (1 - c^2), c1 >= ||Acl||_d
            c1 = _schur_test(abs(scipy.sparse.csr_matrix(Acl)), w.x, w.y)
            with np.errstate(over="ignore", invalid="ignore"):
                gain = float(sum(c1 ** (2 * r) for r in range(q))) / (1.0 - w.c * w.c)
            spread = w.d.max() / w.d.min()
            note = f"||D^1/2 Acl^{q} D^-1/2||_2 <= {w.c:.6g} (weights spanning {spread:.2g})"
            return SeriesBound(q, w.c, w.d, gain, note)
    return SeriesBound(
        p,
        c,
        None,
        float("inf"),
        f"no power Acl^p (p <= {norms[-1][0]} within the fill budget) contracts in the "
        f"Euclidean norm (best ||Acl^{p}||_2 <= {c:.3g}) or in a diagonally weighted one "
        f"(rho(|Acl^p|) >= 1, or the weights do not fit the floating-point range)",
    )


# ---------------------------------------------------------------------------------------------
# Sparse: the series of tr(Q X)


def _entry_rows(Z):
    """The row of every stored entry of the CSR matrix ``Z``."""
    return np.repeat(np.arange(Z.shape[0]), np.diff(Z.indptr))


def _weighted_square_sum(Z, w):
    """``sum_i w_i sum_k Z_ik^2`` of the CSR matrix ``Z`` (row sums of the squares, by
    ``np.add.reduceat``: no per-entry array of rows)."""
    if Z.nnz == 0:
        return 0.0
    sq = Z.data[: Z.nnz] * Z.data[: Z.nnz]
    starts = Z.indptr[:-1]
    full = Z.indptr[1:] > starts  # the non-empty rows: each sum runs to the next one's start
    return float(np.dot(w[full], np.add.reduceat(sq, starts[full])))


@dataclasses.dataclass(frozen=True)
class TraceWeight:
    """The weight ``Q = S + K' R K`` of ``tr(Q X)``, kept in its parts.

    ``K Z`` and ``R (K Z)`` are cheaper than ``(K' R K) Z``.

    Attributes
    ----------
    S : (n, n) scipy.sparse matrix
        Symmetric positive semidefinite.
    K : (m, n) scipy.sparse matrix
    R : (m, m) scipy.sparse matrix
        Symmetric positive semidefinite.
    S_diagonal : (n,) ndarray or None
        The diagonal of ``S`` when ``S`` is diagonal (a weighted sum of squares then).
    R_diagonal : (m,) ndarray or None
        The diagonal of ``R`` when ``R`` is diagonal (``tr(Z' K' R K Z)`` is then a weighted
        sum of the squares of ``K Z``, without the product ``R (K Z)``).
    """

    S: scipy.sparse.csr_matrix
    K: scipy.sparse.csr_matrix
    R: scipy.sparse.csr_matrix
    S_diagonal: np.ndarray | None = None
    R_diagonal: np.ndarray | None = None

    def sparse(self, Z):
        """``tr(Z' Q Z)`` of a sparse ``Z``.

        Parameters
        ----------
        Z : (n, r) scipy.sparse.csr_matrix
            Columns of an iterate of the series.

        Returns
        -------
        float
            The trace.
        """
        KZ = scipy.sparse.csr_matrix(self.K @ Z)
        if self.R_diagonal is not None:
            t = _weighted_square_sum(KZ, self.R_diagonal)
        else:
            t = float(KZ.multiply(self.R @ KZ).sum())
        if self.S_diagonal is not None:
            return t + _weighted_square_sum(Z, self.S_diagonal)
        return t + float(Z.multiply(self.S @ Z).sum())

    def dense(self, Z):
        """``tr(Z' Q Z)`` of a dense ``Z``.

        Parameters
        ----------
        Z : (n, r) ndarray
            Columns of an iterate of the series.

        Returns
        -------
        float
            The trace.
        """
        KZ = self.K @ Z
        if self.R_diagonal is not None:
            t = float(np.dot(self.R_diagonal, np.einsum("ij,ij->i", KZ, KZ)))
        else:
            t = float(np.sum(KZ * (self.R @ KZ)))
        if self.S_diagonal is not None:
            return t + float(np.dot(self.S_diagonal, np.einsum("ij,ij->i", Z, Z)))
        return t + float(np.sum(Z * (self.S @ Z)))

    def norm_bound(self, weights=None):
        """An upper bound of ``lambda_max(D^-½ Q D^-½)``, ``D = diag(weights)``.

        Parameters
        ----------
        weights : (n,) ndarray, optional
            Positive weights; default ``D = I``.

        Returns
        -------
        float
            The largest row sum of ``|D^-½ Q D^-½|`` (Gershgorin).
        """
        Q = abs((self.S + self.K.T @ self.R @ self.K).tocoo())
        if weights is not None:
            s = 1.0 / np.sqrt(weights)
            Q = scipy.sparse.coo_matrix((Q.data * s[Q.row] * s[Q.col], (Q.row, Q.col)), Q.shape)
        return float(Q.tocsr().sum(axis=1).max()) if Q.nnz else 0.0


class SeriesResult(NamedTuple):
    """``tr(Q X)`` by :func:`series_trace`, with a rigorous bound of its error.

    Attributes
    ----------
    value : float
        The sum of the terms computed.
    error : float
        A bound of ``|tr(Q X) - value|`` (up to the rounding of the sparse products).
    terms : int
        The most terms a block of columns needed.
    """

    value: float
    error: float
    terms: int


#: Columns of the noise factor iterated together by :func:`series_trace`.
COLUMN_BLOCK = 2**16
#: Fraction of stored entries above which a block of iterates continues as a dense array.
DENSE_FILL = 0.25
#: Share of what is left of the drops' allowance (``tol / 2`` of the sum so far) that the
#: entries dropped from one iterate may take (see :func:`series_trace`).
_DROP_SHARE = 0.1


def _smallest_entries(sq, allowed):
    """A mask of the entries of ``sq >= 0`` in its lowest binary orders of magnitude (whole
    octaves ``[2^(e-1), 2^e)``) whose sum is at most ``allowed``, or ``None`` if there is no
    such octave."""
    if not allowed > 0 or sq.size == 0:
        return None
    sq = np.ascontiguousarray(sq, dtype=np.float64)  # its bits are read as float64
    e = sq.view(np.int64) >> 52  # the biased exponent: 0 <= sq < 2^(e - 1022)
    lo = int(e.min())
    cum = np.cumsum(np.bincount(e - lo, weights=sq))
    last = int(np.searchsorted(cum, allowed, side="right")) - 1
    return e <= lo + last if last >= 0 else None


@dataclasses.dataclass
class _Drops:
    """What the entries dropped from a block's sparse iterates may change in its trace.

    Term ``k`` dropped ``d_k`` with ``a_k = sqrt(mu gain) ||d_k||_d``, when the block's sum
    was ``before_k``; ``charged`` is the sum of the bounds ``2 a_k (sqrt(mu gain)
    ||Z_k||_d + 2 sum_{l<k} a_l) + a_k^2`` taken at the drops (see :func:`series_trace`)."""

    a: list = dataclasses.field(default_factory=list)
    before: list = dataclasses.field(default_factory=list)
    a_sum: float = 0.0
    charged: float = 0.0

    def add(self, a, before, charge):
        """Record a drop of size ``a`` (the sum then being ``before``) and its charge."""
        self.a.append(a)
        self.before.append(before)
        self.a_sum += a
        self.charged += charge

    def bound(self, total, tail):
        """A bound of ``|T - T~|``, ``T~`` the trace of the iterates as dropped, whose terms sum
        to ``total`` with a remainder at most ``tail``: the smaller of the charges and
        ``2 sum_k a_k sqrt(total - before_k + tail) + (sum_k a_k)^2``."""
        if not self.a:
            return 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            future = np.sqrt(np.maximum(total - np.asarray(self.before), 0.0) + tail)
            sharp = 2.0 * float(np.dot(np.asarray(self.a), future)) + self.a_sum**2
        return float(min(self.charged, sharp))


@dataclasses.dataclass
class _Block:
    """The running state of the series of one block of columns."""

    Z: object  # the iterate Z_j: scipy.sparse CSR or ndarray
    done: int  # columns of F finished before this block
    j: int  # index of Z
    total: float = 0.0  # sum of t_i = tr(Z_i' Q Z_i), i < j
    window: collections.deque = None  # ||Z_i||_d^2 of the last p terms
    drops: _Drops = dataclasses.field(default_factory=_Drops)  # entries dropped so far
    tail: float = float("inf")  # the tail bound of the last check

    @property
    def width(self):
        return self.Z.shape[1]


class _Series:
    """``sum_j tr(Z_j' Q Z_j)``, ``Z_j = Acl^j F``, stopped by the tail bound of a
    :class:`SeriesBound` (see :func:`series_trace`)."""

    def __init__(self, Acl, weight, bound, tol, max_terms, memory_limit, time_limit, n_cols):
        self.Acl, self.weight, self.bound = Acl, weight, bound
        self.tol, self.max_terms = tol, max_terms
        self.memory_limit, self.time_limit = memory_limit, time_limit
        self.n_cols, self.start = n_cols, time.perf_counter()
        self.mu = weight.norm_bound(bound.weights)  # >= lambda_max(D^-1/2 Q D^-1/2)
        c2 = bound.c * bound.c
        self.q = np.sqrt(c2 / (1.0 - c2))  # the tail: ||.||^2 sums to <= q^2 the last window
        # ||stack of Q^1/2 Acl^i z, i >= 0|| <= sqrt(mu gain) ||z||_d: what a drop can do
        self.drop_scale = np.sqrt(self.mu * bound.gain)
        self.may_drop = bool(np.isfinite(self.drop_scale) and self.drop_scale > 0 and tol > 0)

    # -- one term ---------------------------------------------------------------------------

    def _squares(self, Z):
        """``d_i z^2`` of every stored entry ``z`` of the sparse ``Z`` (row ``i``)."""
        sq = Z.data * Z.data
        d = self.bound.weights
        return sq if d is None else sq * d[_entry_rows(Z)]

    def _sizes(self, Z, j):
        """``(tr(Z' Q Z), ||Z||_d^2)`` of the iterate ``Z = Z_j``, after the memory check."""
        d = self.bound.weights
        if isinstance(Z, np.ndarray):
            check_memory(
                32 * Z.size,
                f"network_kl_rate (dense block of {Z.shape[1]} columns)",
                self.memory_limit,
            )
            sq = np.einsum("ij,ij->i", Z, Z)
            return self.weight.dense(Z), float(sq.sum() if d is None else np.dot(d, sq))
        check_memory(
            16 * Z.nnz,
            f"network_kl_rate (term {j}: {Z.nnz} stored entries)",
            self.memory_limit,
        )
        u = float(np.dot(Z.data, Z.data)) if d is None else _weighted_square_sum(Z, d)
        return self.weight.sparse(Z), u

    def error(self, total, tail, drops):
        """A bound of ``|T - total|``, ``T`` the exact trace of the block, whose terms (as
        dropped) sum to ``total`` with a remainder at most ``tail``."""
        return tail + drops.bound(total, tail)

    def _advance(self, block):
        """``Z_{j+1} = Acl Z_j``; a sparse iterate then drops its smallest entries (in the
        certificate's norm) within the allowance of :meth:`_drop`."""
        Z = self.Acl @ block.Z
        if isinstance(Z, np.ndarray):
            return Z
        Z = scipy.sparse.csr_matrix(Z)
        if self.may_drop and Z.nnz:
            self._drop(block, Z)
        return Z

    def _drop(self, block, Z):
        """Drop the smallest entries of the new iterate ``Z`` (in place) whose charge
        ``2 a (g ||Z||_d + 2 sum a_l) + a^2`` (``a = g ||dropped||_d``, ``g = sqrt(mu
        gain)``) is within :data:`_DROP_SHARE` of what is left of ``tol / 2`` of the sum."""
        allowance = _DROP_SHARE * (0.5 * self.tol * block.total - block.drops.charged)
        if not allowance > 0:
            return
        sq = self._squares(Z)
        g = self.drop_scale
        with np.errstate(over="ignore", invalid="ignore"):
            h = g * np.sqrt(float(sq.sum())) + 2.0 * block.drops.a_sum
            a_max = allowance / (h + np.sqrt(h * h + allowance))  # 2 a h + a^2 <= allowance
        if not np.isfinite(a_max):
            return
        small = _smallest_entries(sq, (a_max / g) ** 2)
        if small is None:
            return
        a = g * np.sqrt(float(sq[small].sum()))
        Z.data[small] = 0.0
        Z.eliminate_zeros()
        if a > 0:
            block.drops.add(a, block.total, 2.0 * a * h + a * a)

    # -- the stopping rule, the time limit ----------------------------------------------------

    def _stopped(self, block, t_j, u_j, tol):
        """Add term ``j``; True once the bound on the remainder (the last ``p`` terms'
        ``||Z||_d^2`` times ``mu q^2``) and the drops' effect are within ``tol`` of the sum."""
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow ends the series
            block.total += t_j
            block.window.append(u_j)
            if len(block.window) < self.bound.p:
                return False
            block.tail = self.mu * self.q * self.q * sum(block.window)
            return self.error(block.total, block.tail, block.drops) <= tol * block.total

    def _check_time(self, block, k):
        """Refuse a series whose time, extrapolated from the columns done and the fraction of
        the current block's terms done (from the tail bound's decay by ``c^2`` every ``p``
        terms), exceeds the limit."""
        if self.time_limit is None:
            return
        elapsed = time.perf_counter() - self.start
        if elapsed < min(1.0, self.time_limit / 10):  # too early to extrapolate
            return
        fraction, c = 0.5, self.bound.c
        if len(block.window) >= self.bound.p and c > 0 and np.isfinite(block.tail):
            ratio = self.tol * block.total / block.tail
            if 0 < ratio < 1:
                fraction = k / (k + self.bound.p * np.log(ratio) / np.log(c * c))
        estimate = elapsed * self.n_cols / max(block.done + block.width * fraction, 1)
        if estimate > self.time_limit or elapsed > self.time_limit:
            raise SizeLimitError(
                f"network_kl_rate would take about {estimate:.0f} s (term {block.j}, "
                f"{block.done + block.width} of {self.n_cols} noise columns in {elapsed:.0f} "
                f"s), more than time_limit = {self.time_limit:g} s: a network this large, or "
                f"iterates Acl^j F that have filled in (small-world and scale-free graphs, "
                f"whose stationary covariance is dense); raise time_limit, or use the dense "
                f"kl_rate for n up to a few thousand"
            )

    def _not_converged(self, block):
        """The error of a series that reached ``max_terms``, with what it still needs."""
        rel = self.error(block.total, block.tail, block.drops) / max(block.total, 1e-300)
        p, c = self.bound.p, self.bound.c
        more = ""
        if np.isfinite(rel) and rel > self.tol > 0 and c > 0:
            more = f", about {p * np.log(self.tol / rel) / np.log(c * c):.0f} more terms"
        return FPDValueError(
            f"the stationary covariance series did not converge within max_terms = "
            f"{self.max_terms} terms: the bound on its remainder is still {rel:.2g} times the "
            f"sum (tol = {self.tol:g}), shrinking by {c * c:.6g} every {p} terms{more}; raise "
            f"max_terms (a slow loop), or the loop is not (robustly) stable"
        )

    # -- a block of columns -------------------------------------------------------------------

    def _split(self, block):
        """A sparse block that has filled in continues dense, in sub-blocks of columns that
        fit the memory budget (``Z``, ``Acl Z``, ``K Z`` and a product in flight: 4 arrays of
        n x width doubles); ``None`` when it fits whole (it is made dense in place)."""
        n = block.Z.shape[0]
        limit = DEFAULT_MEMORY_LIMIT if self.memory_limit is None else self.memory_limit
        sub = max(1, int(limit // (4 * 8 * n)))
        if sub >= block.width:
            block.Z = block.Z.toarray()
            return None
        Zc = block.Z.tocsc()
        # each sub-block's tail is bounded against its own terms from j on; after drops, to
        # tol / 2, which leaves the other half to the dropped entries (see _drop)
        tol = self.tol / 2 if block.drops.a else self.tol
        parts = [
            self.run_block(_Block(Zc[:, lo : lo + sub].toarray(), block.done + lo, block.j), tol)
            for lo in range(0, block.width, sub)
        ]
        total = block.total + sum(v for v, _, _ in parts)
        tail = sum(e for _, e, _ in parts)
        return total, self.error(total, tail, block.drops), max(t for _, _, t in parts)

    def run_block(self, block, tol=None):
        """``(sum, error bound, terms)`` of one block of columns from its term ``block.j``."""
        tol = self.tol if tol is None else tol
        block.window = collections.deque(maxlen=self.bound.p)
        first = block.j
        while block.j < self.max_terms:
            Z = block.Z
            if not isinstance(Z, np.ndarray) and Z.nnz > DENSE_FILL * Z.shape[0] * block.width:
                split = self._split(block)
                if split is not None:
                    return split
            t_j, u_j = self._sizes(block.Z, block.j)  # tr(Z_j' Q Z_j), ||Z_j||_d^2
            if self._stopped(block, t_j, u_j, tol) or not np.isfinite(block.total):
                err = self.error(block.total, block.tail, block.drops)
                return block.total, err, block.j + 1
            self._check_time(block, block.j - first + 1)
            block.Z = self._advance(block)  # Z_{j+1} = Acl Z_j
            block.j += 1
        raise self._not_converged(block)


def _check_series_options(weight, bound, tol, max_terms, memory_limit, time_limit):
    """Refuse the bad options of :func:`series_trace` before its first product."""
    if not isinstance(weight, TraceWeight):
        raise FPDArgumentError(f"weight must be a TraceWeight, got {type(weight).__name__}")
    if not isinstance(bound, SeriesBound):
        raise FPDArgumentError(f"bound must be a SeriesBound, got {type(bound).__name__}")
    if not bound.certified:  # c >= 1 or NaN: no tail bound, the series would run to max_terms
        raise FPDValueError(
            f"bound is no certificate (c = {bound.c:.6g}, not below 1: {bound.note}); "
            "the series of the stationary covariance has no rigorous tail"
        )
    as_real(tol, "tol", 0.0, 1.0)
    as_int(max_terms, "max_terms", minimum=1)
    as_memory_limit(memory_limit)
    if time_limit is not None:
        as_positive(time_limit, "time_limit")


def series_trace(
    Acl, F, weight, bound, *, tol=1e-10, max_terms=10000, memory_limit=None, time_limit=None
):
    """``tr(Q X)`` of the stationary covariance ``X = Acl X Acl' + F F'`` of a sparse loop.

    Parameters
    ----------
    Acl : (n, n) scipy.sparse matrix
        The loop, Schur stable.
    F : (n, r) scipy.sparse matrix
        A factor of the noise covariance ``W = F F'``.
    weight : TraceWeight
        ``Q``.
    bound : SeriesBound
        A certificate (``bound.certified``) from :func:`series_bound`.
    tol : float
        Relative accuracy.
    max_terms : int
        Most terms of the series.
    memory_limit : int, optional
        Budget in bytes for the iterates (default 4 GiB).
    time_limit : float, optional
        Seconds the series may take (checked from the first terms on, by extrapolation).

    Returns
    -------
    SeriesResult
        ``value`` and ``error`` with ``|tr(Q X) - value| <= error <= tol * value``.

    Raises
    ------
    FPDValueError
        The series does not converge within ``max_terms`` or overflows; ``tol`` outside
        [0, 1].
    FPDArgumentError, FPDDimensionError
        ``Acl`` or ``F`` not sparse matrices of finite real numbers of fitting shapes,
        ``weight`` not a :class:`TraceWeight`, ``bound`` not a :class:`SeriesBound`, bad
        ``max_terms``, ``memory_limit`` or ``time_limit``.
    SizeLimitError
        Over the memory or the time budget.

    Notes
    -----
    ``tr(Q X) = sum_j t_j``, ``t_j = tr(Z_j' Q Z_j)``, ``Z_j = Acl^j F`` (Smith's series),
    by sparse products ``Z_{j+1} = Acl Z_j``, in blocks of :data:`COLUMN_BLOCK` columns (a
    block that is a quarter full continues dense). Tail: with ``||Acl^p z||_d <= c ||z||_d``
    (the certificate) and ``mu >= lambda_max(D^-½ Q D^-½)``, ``t_j <= mu ||Z_j||_d^2`` and
    ``||Z_{j+p}||_d^2 <= c^2 ||Z_j||_d^2``, so the terms from ``J`` on sum to at most
    ``b = mu c^2 / (1 - c^2) (||Z_{J-p}||_d^2 + ... + ||Z_{J-1}||_d^2)``.

    Drops. A sparse iterate's fill grows with its term (as ``j^2`` per column on a 2-D
    graph) while its entries decay away from the column's nodes; the smallest entries (in the
    norm ``d``, whole binary orders of magnitude) are dropped, within a charge that keeps the
    result rigorous. Stack the terms: ``V = (Q^½ Z_0, Q^½ Z_1, ...)``, ``tr(Q X) = ||V||^2``.
    If ``d_k`` is dropped from ``Z_k``, the exact stack is ``V = V~ + sum_k E_k`` with ``V~``
    the stack of the iterates as dropped and ``E_k = (0, ..., 0, Q^½ d_k, Q^½ Acl d_k, ...)``
    (from term ``k`` on), ``||E_k|| <= a_k = sqrt(mu gain) ||d_k||_d`` (``gain >= sum_i
    ||Acl^i||_d^2``, from the certificate). As ``E_k`` starts at term ``k``,
    ``|<V~, E_k>| <= a_k ||V~_{>=k}||``, and ``||V~_{>=k}||^2 <= S_{>=k} + b`` (the terms
    computed from ``k`` on, and the remainder): so

    ``|tr(Q X) - S| <= b + 2 sum_k a_k sqrt(S_{>=k} + b) + (sum_k a_k)^2``

    (``S`` the sum computed). The drops are charged against the sum still to come, not the
    whole: late iterates, whose terms are small, may lose entries far larger than early ones.
    While the series runs, ``||V~_{>=k}|| <= sqrt(mu gain) ||Z_k||_d + sum_{l>k} a_l``
    bounds the same error by the charges ``2 a_k (sqrt(mu gain) ||Z_k||_d + 2 sum_{l<k}
    a_l) + a_k^2``; each iterate drops the most its charge allows within a tenth of what is
    left of ``tol / 2`` of the sum so far, so the drops cost at most ``tol / 2`` of it. A block
    stops at the first ``J`` where ``b`` plus the smaller of the two bounds of the drops is
    at most ``tol S``: rigorous up to the rounding of the sparse products.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> n = 6                                     # the chain 0.9 I + 2 S: ||A^p|| > 1 for
    >>> A = scipy.sparse.diags([0.9 * np.ones(n), 2.0 * np.ones(n - 1)], [0, -1]).tocsr()
    >>> I = scipy.sparse.identity(n, format="csr")   # every p <= 64 (Q = I, F = I)
    >>> Q = TraceWeight(I, scipy.sparse.csr_matrix((1, n)), scipy.sparse.csr_matrix((1, 1)))
    >>> res = series_trace(A, I, Q, series_bound(A), tol=1e-8)   # in a weighted norm
    >>> exact = np.trace(scipy.linalg.solve_discrete_lyapunov(A.toarray(), np.eye(n)))
    >>> bool(abs(res.value - exact) <= res.error <= 1e-8 * res.value)
    True
    """
    Acl = _sparse_loop(Acl)
    Fc = scipy.sparse.csc_matrix(as_sparse_matrix(F, "F", (Acl.shape[0], None)), copy=True)
    Fc.sum_duplicates()  # the sums of squares of stored entries are then the norms
    _check_series_options(weight, bound, tol, max_terms, memory_limit, time_limit)
    series = _Series(Acl, weight, bound, tol, max_terms, memory_limit, time_limit, Fc.shape[1])
    if not np.isfinite(series.mu):
        raise FPDValueError(
            f"the stationary covariance series has no usable bound: the weights of its "
            f"certificate ({bound.note}) make the weight Q's norm overflow"
        )
    value = error = 0.0
    terms = 0
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below
        for lo in range(0, Fc.shape[1], COLUMN_BLOCK):
            v, e, t = series.run_block(_Block(Fc[:, lo : lo + COLUMN_BLOCK].tocsr(), lo, 0))
            value, error, terms = value + v, error + e, max(terms, t)
    if not np.isfinite(value):
        raise FPDValueError(
            "the stationary covariance overflows: the closed loop is too close "
            "to instability or the noise too large"
        )
    return SeriesResult(float(value), float(error), terms)

"""The stability certificate of a closed loop of any size: spectral radius and its bounds.

A distributed design is only a success if the true global loop ``A_cl`` is Schur stable.
For a few thousand nodes its eigenvalues decide; above that, :func:`spectral_radius`
combines two sparse methods with stated accuracy and a budget:

- ``'bound'``: a rigorous upper bound. For any ``k >= 1``,
  ``rho(A) <= rho(|A^k|)^(1/k) <= (max_i (|A^k| v)_i / v_i)^(1/k)`` for every positive
  vector ``v`` (Gelfand's formula and the Collatz-Wielandt bound of the non-negative matrix
  ``|A^k|``); the powers ``A^k``, ``k = 1, 2, 4, ...``, are formed by sparse squaring while
  their fill stays within a budget, and ``v`` is refined by a few power steps on ``|A^k|``.
  The bound tends to ``rho(A)`` as ``k`` grows; it is inflated by 1e-12 relative for the
  rounding of its own sparse products.
- ``'arpack'``: the eigenvalue of largest modulus by ARPACK (implicitly restarted Arnoldi,
  :func:`scipy.sparse.linalg.eigs`), with its residual ``||A x - lambda x|| / ||x||``: the
  returned ``lambda`` is an exact eigenvalue of a matrix within that distance of ``A``
  (a backward error; an estimate of ``rho``, not a bound).

``'auto'`` uses dense eigenvalues up to 2000 nodes, else the bound (which certifies
stability when it is at most ``1 - STABILITY_MARGIN``) and ARPACK (which gives the value).
"""

import dataclasses
import time
import warnings

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ..errors import FPDArgumentError
from .riccati import STABILITY_MARGIN
from .validation import check_option

__all__ = ["spectral_radius", "StabilityCertificate", "DENSE_MAX_N"]

METHODS = ("auto", "dense", "arpack", "bound")
#: ``method='auto'`` computes dense eigenvalues up to this many states (about 4 s at 2000).
DENSE_MAX_N = 2000


@dataclasses.dataclass(frozen=True)
class StabilityCertificate:
    """What is known about the spectral radius of a closed loop, and how.

    Attributes
    ----------
    radius : float
        The spectral radius (dense), or its best estimate (ARPACK's ``|lambda|``); ``nan`` when
        no estimate was obtained within the budget.
    upper : float
        A rigorous upper bound of the spectral radius (``inf`` when none was computed).
    residual : float
        For ARPACK, ``||A x - lambda x|| / ||x||`` of the returned eigenpair; 0 for dense
        eigenvalues; ``nan`` otherwise.
    method : str
        What produced ``radius`` and ``upper``, e.g. ``'dense'`` or ``'bound(k=8)+arpack'``.
    margin : float
        The stability margin used by :attr:`stable`.
    seconds : float
        Time spent.
    note : str
        Why an estimate is missing, if it is.
    """

    radius: float
    upper: float
    residual: float
    method: str
    margin: float = STABILITY_MARGIN
    seconds: float = 0.0
    note: str = ""

    @property
    def stable(self):
        """True when the loop is certified Schur stable with the margin: the spectral radius
        (dense) or its rigorous upper bound is at most ``1 - margin``."""
        if self.method == "dense":
            return bool(self.radius <= 1.0 - self.margin)
        return bool(self.upper <= 1.0 - self.margin)

    def __str__(self):
        parts = [
            f"spectral radius {self.radius:.6g}"
            if np.isfinite(self.radius)
            else "spectral radius not estimated"
        ]
        if np.isfinite(self.upper) and self.method != "dense":
            parts.append(f"upper bound {self.upper:.6g}")
        parts.append(f"by {self.method}")
        return ", ".join(parts) + ("; " + self.note if self.note else "")


def _collatz_wielandt(M, steps=30):
    """Upper bound of ``rho(M)`` for a non-negative sparse ``M``: ``max_i (M v)_i / v_i`` at a
    positive ``v`` refined by power steps (with a floor keeping ``v`` positive)."""
    n = M.shape[0]
    v = np.ones(n)
    best = np.inf
    for _ in range(steps):
        w = M @ v
        w = np.maximum(w, 1e-300)
        with np.errstate(all="ignore"):
            best = min(best, float(np.max(w / v)))
        nw = np.max(w)
        if not np.isfinite(nw) or nw == 0:
            return 0.0 if nw == 0 else best
        v = np.maximum(w / nw, 1e-12)  # positive: the bound holds for any v > 0
    return best


#: The bound is inflated by this relative amount for the rounding of its own products.
_ROUNDING = 1e-12


def _power_bound(A, fill_budget, deadline):
    """Rigorous upper bound ``min_k (CW bound of |A^k|)^(1/k)`` over ``k = 1, 2, 4, ...``,
    inflated by :data:`_ROUNDING` for the rounding of the sparse products."""
    M = scipy.sparse.csr_matrix(A)
    best, k, best_k = np.inf, 1, 1
    while True:
        Mk = abs(M)
        b = _collatz_wielandt(Mk) ** (1.0 / k)
        if b < best:
            best, best_k = b, k
        if time.perf_counter() > deadline or k >= 64:
            break
        nnz_next = min(M.nnz * M.nnz / max(M.shape[0], 1), float(M.shape[0]) ** 2)
        if nnz_next > fill_budget:
            break
        with np.errstate(all="ignore"):
            M = M @ M
        M.eliminate_zeros()
        if M.nnz > fill_budget or not np.all(np.isfinite(M.data)):
            break
        k *= 2
    return best * (1.0 + _ROUNDING), best_k


def spectral_radius(
    A,
    *,
    method="auto",
    margin=STABILITY_MARGIN,
    tol=1e-6,
    maxiter=300,
    fill_budget=2e7,
    time_budget=60.0,
):
    """Spectral radius of a (sparse) matrix with a stability certificate.

    Parameters
    ----------
    A : (n, n) ndarray or scipy.sparse matrix
    method : {'auto', 'dense', 'arpack', 'bound'}
        See the module notes. ``'dense'`` needs O(n^2) memory and O(n^3) time.
    margin : float
        Stability margin of :attr:`StabilityCertificate.stable`.
    tol : float
        Relative tolerance of ARPACK.
    maxiter : int
        ARPACK's restart budget (each restart is at most ``ncv`` products with ``A``).
    fill_budget : float
        Largest number of stored entries of a power ``A^k`` in ``'bound'`` (memory ~ 16 bytes
        per entry).
    time_budget : float
        Seconds after which the bound stops squaring (ARPACK is limited by ``maxiter``).

    Returns
    -------
    StabilityCertificate

    Raises
    ------
    FPDArgumentError
        Unknown ``method``; ``'dense'`` for a matrix above 20000 states.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> from fpd_control.numerics.stability import spectral_radius
    >>> n = 5000                       # an upper bidiagonal loop whose spectral radius is 0.9
    >>> d = np.linspace(0.0, 0.5, n); d[17] = 0.9
    >>> A = scipy.sparse.diags([d, 0.3 * np.ones(n - 1)], [0, 1]).tocsr()
    >>> cert = spectral_radius(A)
    >>> bool(cert.stable and abs(cert.radius - 0.9) < 1e-9 and 0.9 <= cert.upper < 0.99)
    True
    """
    check_option(method, "method", METHODS)
    start = time.perf_counter()
    n = A.shape[0]
    if method == "auto":
        method = "dense" if n <= DENSE_MAX_N else "sparse"
    if method == "dense":
        if n > 10 * DENSE_MAX_N:
            raise FPDArgumentError(
                f"method='dense' needs O(n^2) memory and O(n^3) time; n = "
                f"{n} is above {10 * DENSE_MAX_N}: use 'bound' or 'arpack'"
            )
        dense = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A)
        if not np.all(np.isfinite(dense)):
            return StabilityCertificate(
                np.inf,
                np.inf,
                np.nan,
                "dense",
                margin,
                time.perf_counter() - start,
                "non-finite entries",
            )
        rho = float(np.max(np.abs(np.linalg.eigvals(dense)))) if n else 0.0
        return StabilityCertificate(rho, rho, 0.0, "dense", margin, time.perf_counter() - start)
    A = scipy.sparse.csr_matrix(A)
    if not np.all(np.isfinite(A.data)):
        return StabilityCertificate(
            np.inf,
            np.inf,
            np.nan,
            method,
            margin,
            time.perf_counter() - start,
            "non-finite entries",
        )
    upper, k, radius, residual, notes, used = np.inf, 0, np.nan, np.nan, [], []
    if method in ("sparse", "bound"):
        upper, k = _power_bound(A, fill_budget, start + time_budget)
        used.append(f"bound(k={k})")
    if method in ("sparse", "arpack"):
        radius, residual, note = _arpack(A, tol, maxiter)
        used.append("arpack")
        if note:
            notes.append(note)
    if method == "bound":
        radius = np.nan  # an upper bound, not an estimate of the value
    return StabilityCertificate(
        float(radius),
        float(upper),
        float(residual),
        "+".join(used),
        margin,
        time.perf_counter() - start,
        "; ".join(notes),
    )


def _arpack(A, tol, maxiter):
    """Largest-modulus eigenvalue by ARPACK: (|lambda|, residual, note). Two eigenvalues are
    asked for (a real pair +-r or a complex pair has two of the largest modulus); when ARPACK
    does not converge within ``maxiter``, once more at a looser tolerance (1e-3)."""
    n = A.shape[0]
    if n < 4:
        lam = np.linalg.eigvals(A.toarray())
        return float(np.max(np.abs(lam))), 0.0, ""
    v0 = np.random.default_rng(0).standard_normal(n)  # fixed start: deterministic
    note = ""
    for tol_k in (tol, max(tol, 1e-3)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                vals, vecs = scipy.sparse.linalg.eigs(
                    A, k=2, which="LM", ncv=min(n - 1, 30), tol=tol_k, maxiter=maxiter, v0=v0
                )
            if tol_k != tol:
                note = f"ARPACK converged only to a relative tolerance of {tol_k:g}"
            break
        except scipy.sparse.linalg.ArpackNoConvergence as exc:
            vals, vecs = exc.eigenvalues, exc.eigenvectors
            if len(vals):
                note = (
                    "ARPACK did not converge within its budget: the radius is the largest "
                    "converged Ritz value"
                )
                break
        except (ValueError, RuntimeError) as exc:  # ARPACK error codes
            return np.nan, np.nan, f"ARPACK failed ({exc})"
    else:
        return np.nan, np.nan, "ARPACK found no eigenvalue within its budget"
    j = int(np.argmax(np.abs(vals)))
    x = vecs[:, j]
    residual = float(np.linalg.norm(A @ x - vals[j] * x) / max(np.linalg.norm(x), 1e-300))
    return float(np.abs(vals[j])), residual, note

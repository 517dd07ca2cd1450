"""Small linear-algebra helpers every layer uses.

Symmetrising, norms, Cholesky factors that refuse what double precision cannot resolve
(one matrix or a stack), log-determinants, and read-only arrays for immutable results.
"""

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse

from ..errors import FPDValueError

__all__ = [
    "COND_LIMIT",
    "all_finite",
    "check_condition",
    "checked_cholesky",
    "freeze",
    "logdet_spd",
    "ragged_arange",
    "one_norm",
    "readonly",
    "stacked_cholesky",
    "symmetrize",
]

#: A covariance is refused as numerically singular when its condition number exceeds this,
#: ``1 / eps`` (about 4.5e15): a relative perturbation of one rounding error can then make it
#: singular, so double precision does not resolve its inverse (the precision of the pdf).
COND_LIMIT = 1.0 / np.finfo(float).eps


def one_norm(M):
    """``||M||_1`` (largest column sum of ``|M|``) of a dense or sparse matrix."""
    return float(abs(M).sum(axis=0).max())


def all_finite(M):
    return bool(np.isfinite(M.data if scipy.sparse.issparse(M) else M).all())


def symmetrize(M):
    """Return ``(M + M.T) / 2`` (without overflow for entries near the float maximum).

    ``M`` is a dense (n, n) array, a stack (..., n, n) of them (each is symmetrised) or a
    ``scipy.sparse`` matrix.
    """
    Mt = M.T if scipy.sparse.issparse(M) or np.ndim(M) < 3 else np.swapaxes(M, -1, -2)
    with np.errstate(over="ignore", invalid="ignore"):
        S = (M + Mt) / 2
    if not all_finite(S) and all_finite(M):
        S = M / 2 + Mt / 2
    return S


def checked_cholesky(arr, name):
    """Lower Cholesky factor of the symmetric ``arr`` (LAPACK potrf, upper part untouched),
    or a clear error when ``arr`` is not positive definite or is numerically singular
    (condition number above :data:`COND_LIMIT`, estimated by LAPACK pocon from the factor)."""
    c, info = scipy.linalg.lapack.dpotrf(arr, lower=1, clean=0)
    if info != 0:
        lam = np.linalg.eigvalsh(arr).min()
        raise FPDValueError(f"{name} must be positive definite, got smallest eigenvalue {lam:.3g}")
    # rcond is scale invariant: estimate it on arr / s (whose 1-norm cannot overflow)
    s = float(np.max(np.abs(np.diag(arr))))
    with np.errstate(all="ignore"):
        cs = np.tril(c) / np.sqrt(s)
        anorm = one_norm(arr / s)
        rcond, info = scipy.linalg.lapack.dpocon(cs, anorm, uplo="L")
    cond = float("inf") if info != 0 or not rcond > 0 else 1.0 / float(rcond)
    check_condition(cond, name, "matrix")
    return c


def check_condition(cond, name, what):
    """Refuse a covariance whose condition number exceeds :data:`COND_LIMIT`."""
    if not cond <= COND_LIMIT:
        raise FPDValueError(
            f"{name} is numerically singular: condition number {cond:.3g} (of the {what}) "
            f"exceeds 1/eps = {COND_LIMIT:.2g}, beyond what double precision resolves, so its "
            f"inverse is not determined; a covariance must be a proper (non-degenerate) "
            f"Gaussian spread (e.g. inv(Q) of a singular weight Q is not one)"
        )


def stacked_cholesky(S, message):
    """Lower Cholesky factors of a ``(k, s, s)`` stack of SPD blocks, in one LAPACK sweep.

    A block that is not positive definite raises ``FPDValueError(message(j, lam))`` for the
    first such block ``j``, whose smallest eigenvalue is ``lam``.
    """
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        for j in range(S.shape[0]):
            if scipy.linalg.lapack.dpotrf(S[j], lower=1)[1] != 0:
                lam = np.linalg.eigvalsh(S[j]).min()
                raise FPDValueError(message(j, lam)) from None
        raise  # pragma: no cover


def logdet_spd(M):
    """``ln |M|`` of a symmetric positive definite matrix, from its Cholesky factor."""
    return 2.0 * np.sum(np.log(np.diag(scipy.linalg.cholesky(M, lower=True))))


def readonly(x, dtype=None):
    """A read-only copy of ``x`` as an array (``None`` passes through).

    ``dtype`` defaults to ``x``'s own, at least float (integers become floats, complex stays
    complex). The result is a view of a read-only base, so its ``WRITEABLE`` flag cannot be
    set back.

    Examples
    --------
    >>> import numpy as np
    >>> a = readonly([1, 2])
    >>> (a.dtype.name, a.flags.writeable)
    ('float64', False)
    """
    if x is None:
        return None
    x = np.asarray(x)
    arr = np.array(x, dtype=np.result_type(x, float) if dtype is None else dtype)
    arr.flags.writeable = False
    return arr.view()


def freeze(*arrays):
    """Make freshly built arrays read-only in place (no copy: for large index tables)."""
    for a in arrays:
        a.flags.writeable = False


def ragged_arange(counts):
    """``concatenate([arange(c) for c in counts])``, vectorised.

    Examples
    --------
    >>> from fpd_control.numerics.linalg import ragged_arange
    >>> ragged_arange([2, 0, 3]).tolist()
    [0, 1, 0, 1, 2]
    """
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(starts, counts)

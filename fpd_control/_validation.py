"""Argument validation shared by every public function.

One helper per kind of argument, each raising an :mod:`fpd_control.errors`
exception whose message names the user's argument and what was expected, e.g.
``"Sigma must be (3, 3), got (2, 3)"``.
"""

import numbers

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse

from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = [
    "as_matrix",
    "as_sparse_matrix",
    "as_node_covariance",
    "as_vector",
    "spd_inverse",
    "parse_system",
    "check_option",
    "as_rng",
    "symmetrize",
    "check_real",
    "as_positive",
    "as_real_array",
]

# Two matrices are "symmetric" when ||M - M^T||_1 <= _SYM_RTOL * ||M||_1; inv() of a
# symmetric matrix is asymmetric at ~1e-16 relative, user typos are far larger.
_SYM_RTOL = 1e-10


def _shape_str(shape):
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"


def as_matrix(M, name, shape=None, *, symmetric=False, spd=False):
    """Return ``M`` as a finite 2-D float array, or raise a clear error.

    Parameters
    ----------
    M : array_like
        The argument. A scalar is read as a (1, 1) matrix, a length-1 vector as well.
    name : str
        The argument's name, used in messages.
    shape : tuple of (int or None), optional
        Expected shape; ``None`` entries accept any size.
    symmetric : bool
        Require symmetry up to a relative tolerance of 1e-10 and return the
        symmetrised matrix ``(M + M.T) / 2``.
    spd : bool
        Require symmetric positive definite (checked by Cholesky).
    """
    if M is None:
        raise FPDArgumentError(f"{name} must be a 2-D array, got None")
    if hasattr(M, "toarray") and callable(M.toarray):  # scipy.sparse
        M = M.toarray()
    check_real(M, name, "a 2-D array of real numbers")
    try:
        arr = np.array(M, dtype=float)
    except (TypeError, ValueError) as exc:
        if np.iscomplexobj(np.asarray(M, dtype=object)) or _has_complex(M):
            raise FPDValueError(f"{name} must be real, got complex entries") from None
        raise FPDArgumentError(
            f"{name} must be a 2-D array of real numbers, got {type(M).__name__} ({exc})"
        ) from None
    if arr.ndim == 0 or (arr.ndim == 1 and arr.size == 1):
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise FPDDimensionError(
            f"{name} must be a 2-D array, got {arr.ndim}-D of shape {arr.shape}")
    if (symmetric or spd) and arr.shape[0] != arr.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {arr.shape}")
    if shape is not None and any(
            s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        raise FPDDimensionError(f"{name} must be {_shape_str(shape)}, got {arr.shape}")
    if arr.size == 0:
        raise FPDDimensionError(f"{name} must not be empty, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    if symmetric or spd:
        arr = _symmetric(arr, name)
    if spd:
        _cholesky(arr, name)
    return arr


def as_sparse_matrix(M, name, shape=None, *, symmetric=False):
    """Return the ``scipy.sparse`` matrix ``M`` as a validated float CSR matrix.

    The sparse counterpart of :func:`as_matrix`, with the same checks and messages: real,
    ``shape``, non-empty, finite and, with ``symmetric``, symmetric up to the same relative
    tolerance (in the 1-norm). The result is canonical: a new ``csr_matrix`` of floats with
    duplicates summed, explicit zeros removed and sorted indices.

    Parameters
    ----------
    M : scipy.sparse matrix or array
        The argument.
    name : str
        The argument's name, used in messages.
    shape : tuple of (int or None), optional
        Expected shape; ``None`` entries accept any size.
    symmetric : bool
        Require symmetry and return the symmetrised matrix ``(M + M.T) / 2``.

    Returns
    -------
    scipy.sparse.csr_matrix

    Raises
    ------
    FPDArgumentError
        ``M`` cannot be read as a sparse matrix of real numbers.
    FPDDimensionError
        Wrong shape, not square (with ``symmetric``), empty.
    FPDValueError
        Complex, NaN/Inf or (with ``symmetric``) asymmetric entries.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> S = as_sparse_matrix(scipy.sparse.coo_matrix(([1, 2, 0], ([0, 0, 1], [0, 0, 1]))), "S")
    >>> bool(S.format == "csr" and S.nnz == 1 and S[0, 0] == 3.0)
    True
    """
    try:
        S = scipy.sparse.csr_matrix(M, copy=True)
    except (TypeError, ValueError) as exc:
        raise FPDArgumentError(f"{name} must be a sparse matrix of real numbers, got "
                               f"{type(M).__name__} ({exc})") from None
    if np.iscomplexobj(S.data):
        raise FPDValueError(f"{name} must be real, got complex entries")
    if S.dtype.kind not in "biuf":
        raise FPDArgumentError(f"{name} must be a sparse matrix of real numbers, got entries "
                               f"of type {S.dtype}")
    S = S.astype(float, copy=False)
    if symmetric and S.shape[0] != S.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {S.shape}")
    if shape is not None and any(
            s is not None and s != a for s, a in zip(shape, S.shape, strict=True)):
        raise FPDDimensionError(f"{name} must be {_shape_str(shape)}, got {S.shape}")
    if 0 in S.shape:
        raise FPDDimensionError(f"{name} must not be empty, got shape {S.shape}")
    S.sum_duplicates()
    if not np.isfinite(S.data).all():
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    if symmetric:
        S = scipy.sparse.csr_matrix(_symmetric(S, name))
        S.sum_duplicates()
    S.eliminate_zeros()
    S.sort_indices()
    return S


def as_node_covariance(C, name, n, *, allow_zero=False, spd=False, keep_sparse=True):
    """Validate a covariance of ``n`` nodes given in any of the network forms.

    Parameters
    ----------
    C : float, (n,) array_like, (n, n) array_like or scipy.sparse matrix
        One variance for every node, per-node variances, or a full covariance matrix (dense
        or sparse).
    name : str
        The argument's name, used in messages.
    n : int
        Number of nodes.
    allow_zero : bool
        Accept zero variances (e.g. noise switched off at some nodes); otherwise they must
        be positive.
    spd : bool
        Require a dense matrix to be positive definite (Cholesky). A sparse matrix kept
        sparse is checked symmetric only: the caller checks the blocks it uses.
    keep_sparse : bool
        Return a sparse ``C`` as sparse; otherwise a diagonal one becomes per-node variances
        and any other one a dense matrix, checked as such.

    Returns
    -------
    kind : {'diag', 'dense', 'sparse'}
    value : (n,) ndarray, (n, n) ndarray or (n, n) scipy.sparse.csr_matrix
        The variances, the symmetrised dense matrix or the canonical symmetrised CSR matrix.

    Raises
    ------
    FPDArgumentError
        ``None``, not real numbers.
    FPDDimensionError
        Not ``(n,)`` or ``(n, n)``.
    FPDValueError
        Complex or NaN/Inf entries, a negative (or, without ``allow_zero``, zero) variance,
        a matrix not symmetric or (with ``spd``) not positive definite.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> kind, d = as_node_covariance(2.0, "Sigma", 3)
    >>> kind, d.tolist()
    ('diag', [2.0, 2.0, 2.0])
    >>> kind, d = as_node_covariance(scipy.sparse.identity(3), "C", 3, keep_sparse=False)
    >>> bool(kind == "diag" and np.array_equal(d, np.ones(3)))
    True
    """
    if C is None:
        raise FPDArgumentError(f"{name} must be a scalar, a 1-D array of variances or an (n, n) "
                               "matrix, got None")
    if scipy.sparse.issparse(C):
        S = as_sparse_matrix(C, name, (n, n), symmetric=True)
        if keep_sparse:
            return "sparse", S
        coo = S.tocoo()
        C = S.diagonal() if np.array_equal(coo.row, coo.col) else S.toarray()
    check_real(C, name, "a variance, per-node variances or a matrix of real numbers")
    try:
        ndim = np.ndim(C)
    except (TypeError, ValueError):  # ragged: as_matrix reports it
        ndim = 2
    pos = "non-negative" if allow_zero else "positive"
    if isinstance(C, numbers.Number) or (ndim == 0 and not isinstance(C, str)):
        try:
            v = float(C)
        except (TypeError, ValueError):
            raise FPDArgumentError(f"{name} must be a real number or an array, got "
                                   f"{C!r}") from None
        if not (np.isfinite(v) and (v > 0 or (allow_zero and v == 0))):
            raise FPDValueError(f"{name} must be a {pos} variance, got {v}")
        return "diag", np.full(n, v)
    if ndim == 1:
        try:
            d = np.array(C, dtype=float)
        except (TypeError, ValueError):
            raise FPDArgumentError(f"{name} must be a 1-D array of real variances") from None
        if d.shape != (n,):
            raise FPDDimensionError(f"{name} must be ({n},) per-node variances or ({n}, {n}), "
                                    f"got shape {d.shape}")
        bad = ~(np.isfinite(d) & ((d > 0) | (allow_zero & (d == 0))))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FPDValueError(f"{name} (per-node variances) must be finite and {pos}, got "
                                f"{d[k]:.3g} at node {k}")
        return "diag", d
    return "dense", as_matrix(C, name, (n, n), symmetric=True, spd=spd)


def check_real(M, name, expected):
    """Reject complex, string and date entries, which ``np.array(M, dtype=float)`` would
    silently convert (dropping imaginary parts, parsing strings)."""
    try:
        kind = M.dtype.kind if isinstance(M, np.ndarray) else np.asarray(M).dtype.kind
    except Exception:  # ragged or exotic: the float conversion reports it
        return
    if kind == "c":
        raise FPDValueError(f"{name} must be real, got complex entries")
    if kind in "USMmV":
        raise FPDArgumentError(f"{name} must be {expected}, got entries of type "
                               f"{np.asarray(M).dtype}")


def as_real_array(x, name, expected):
    """``x`` as a float ndarray of any shape, or a clear error naming ``name``.

    Rejects ``None``, complex, string and date entries and ragged nesting, which
    ``np.array(x, dtype=float)`` would raise on in its own words or silently convert;
    messages read ``"{name} must be {expected} ..."``.
    """
    if x is None:
        raise FPDArgumentError(f"{name} must be {expected}, got None")
    check_real(x, name, expected)
    try:
        return np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise FPDArgumentError(f"{name} must be {expected} (not ragged), got "
                               f"{type(x).__name__}") from None


def _has_complex(M):
    try:
        return np.iscomplexobj(np.asarray(M))
    except Exception:
        return False


def _one_norm(M):
    """``||M||_1`` (largest column sum of ``|M|``) of a dense or sparse matrix."""
    return float(abs(M).sum(axis=0).max())


def _symmetric(M, name):
    """``symmetrize(M)`` of a dense or sparse ``M``, or an error when
    ``||M - M^T||_1 > _SYM_RTOL ||M||_1``."""
    diff = M - M.T
    err, scale = _one_norm(diff), _one_norm(M)
    if not (np.isfinite(err) and np.isfinite(scale)):  # entries near the float maximum
        amax = abs(M).max()
        err, scale = _one_norm(diff / amax), _one_norm(M / amax)
    if err > _SYM_RTOL * max(scale, np.finfo(float).tiny):
        raise FPDValueError(f"{name} must be symmetric, got max |{name} - {name}.T| = "
                            f"{abs(diff).max():.3g}")
    return symmetrize(M)


def _cholesky(arr, name):
    """Lower Cholesky factor of the symmetric ``arr`` (LAPACK potrf, upper part untouched),
    or a clear error when ``arr`` is not positive definite."""
    c, info = scipy.linalg.lapack.dpotrf(arr, lower=1, clean=0)
    if info != 0:
        lam = np.linalg.eigvalsh(arr).min()
        raise FPDValueError(
            f"{name} must be positive definite, got smallest eigenvalue {lam:.3g}")
    return c


def symmetrize(M):
    """Return ``(M + M.T) / 2`` (without overflow for entries near the float maximum).

    ``M`` is a dense (n, n) array, a stack (..., n, n) of them (each is symmetrised) or a
    ``scipy.sparse`` matrix.
    """
    Mt = M.T if scipy.sparse.issparse(M) or np.ndim(M) < 3 else np.swapaxes(M, -1, -2)
    S = (M + Mt) / 2
    if not _all_finite(S) and _all_finite(M):
        S = M / 2 + Mt / 2
    return S


def _all_finite(M):
    return bool(np.isfinite(M.data if scipy.sparse.issparse(M) else M).all())


def spd_inverse(M, name, n=None):
    """Validate the SPD covariance ``M`` (n, n) and return ``(M, inv(M))``.

    Both are exactly symmetric; the inverse comes from a Cholesky factorisation,
    which also proves positive definiteness.
    """
    arr = as_matrix(M, name, None if n is None else (n, n), symmetric=True)
    inv, info = scipy.linalg.lapack.dpotrs(_cholesky(arr, name), np.eye(arr.shape[0]), lower=1)
    if info != 0 or not np.isfinite(inv).all():
        raise FPDValueError(f"{name} is too close to singular: its inverse overflows")
    return arr, symmetrize(inv)


def as_vector(v, name, length, default=0.0):
    """Return ``v`` as a finite float vector of ``length`` (a scalar is broadcast)."""
    if v is None:
        return np.full(length, float(default))
    arr = as_real_array(v, name, "a vector of real numbers")
    if arr.ndim == 0:
        arr = np.full(length, float(arr))
    arr = arr.reshape(-1) if arr.ndim == 2 and 1 in arr.shape else arr
    if arr.shape != (length,):
        raise FPDDimensionError(f"{name} must be ({length},), got {np.shape(v)}")
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def as_positive(v, name):
    """``v`` as a finite positive float, or a clear error naming ``name``."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise FPDArgumentError(f"{name} must be a positive real number, got {v!r}")
    if not (np.isfinite(v) and v > 0):
        raise FPDValueError(f"{name} must be a positive finite number, got {v!r}")
    return float(v)


def check_option(value, name, choices):
    """Raise unless ``value`` is one of ``choices``; the message lists them."""
    try:
        ok = value in choices
    except TypeError:
        ok = False
    if not ok:
        listed = ", ".join(repr(c) for c in choices)
        raise FPDArgumentError(f"{name} must be one of {listed}; got {value!r}")
    return value


def as_rng(rng):
    """``None | int | numpy.random.Generator`` -> Generator (never the global RNG)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, numbers.Integral) and not isinstance(rng, bool)):
        if rng is not None and rng < 0:
            raise FPDArgumentError(f"rng must be a non-negative int seed, got {rng}")
        return np.random.default_rng(rng)
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    raise FPDArgumentError(f"rng must be None, an int or a numpy.random.Generator, got {rng!r}")


def parse_system(args, nmore, func):
    """Split ``(sys, *more)`` or ``(A, B, *more)`` as ``control.dlqr`` does.

    Returns ``A, B, dt, more`` with ``A`` (n, n) and ``B`` (n, m) validated;
    ``dt`` is the system's time step (``True`` for bare matrices).
    """
    import control

    if len(args) == 0:
        raise FPDArgumentError(f"{func}() needs a system (sys) or the matrices A and B")
    first = args[0]
    if isinstance(first, control.StateSpace):
        if control.isctime(first, strict=True):
            raise FPDArgumentError(
                "sys must be a discrete-time system (dt != 0), got a continuous-time one; "
                "discretise it first, e.g. control.c2d(sys, Ts)")
        A, B, dt, rest = first.A, first.B, first.dt, args[1:]
        names = ("sys.A", "sys.B")
    elif isinstance(first, control.LTI) or isinstance(first, control.InputOutputSystem):
        raise FPDArgumentError(
            f"sys must be a control.StateSpace, got {type(first).__name__}; "
            f"convert it with control.ss(sys)")
    else:
        if len(args) < 2:
            raise FPDArgumentError(f"{func}() needs B after A")
        A, B, dt, rest = args[0], args[1], True, args[2:]
        names = ("A", "B")
    if len(rest) != nmore:
        raise FPDArgumentError(
            f"{func}() takes (sys, {nmore} matrices) or (A, B, {nmore} matrices); "
            f"got {len(args)} positional arguments")
    A = as_matrix(A, names[0])
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"{names[0]} must be square, got {A.shape}")
    n = A.shape[0]
    try:
        Bshape = np.shape(B)
    except (TypeError, ValueError):
        Bshape = None  # as_matrix reports it
    if Bshape is not None and len(Bshape) == 1 and Bshape[0] == n and n > 1:
        raise FPDDimensionError(f"{names[1]} must be ({n}, m), got a 1-D array of shape {Bshape};"
                                f" use B.reshape(-1, 1) for one input")
    B = as_matrix(B, names[1], (n, None))
    return A, B, dt, rest

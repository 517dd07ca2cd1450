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

from ..errors import (
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    GainShapeError,
    NotSymmetricError,
    SizeLimitError,
)
from .linalg import (
    check_condition,
    checked_cholesky,
    one_norm,
    symmetrize,
)

__all__ = [
    "DEFAULT_MEMORY_LIMIT",
    "as_matrix",
    "as_square",
    "as_sparse_matrix",
    "as_node_covariance",
    "as_vector",
    "spd_inverse",
    "parse_system",
    "split_system",
    "check_option",
    "as_rng",
    "check_real",
    "as_positive",
    "as_real",
    "as_real_array",
    "as_int",
    "as_dt",
    "as_index_array",
    "as_initial_state",
    "as_integral_action",
    "as_name",
    "as_labels",
    "as_signal_indices",
    "check_keywords",
    "check_memory",
    "nbytes_of",
]

# Two matrices are "symmetric" when ||M - M^T||_1 <= _SYM_RTOL * ||M||_1; inv() of a
# symmetric matrix is asymmetric at ~1e-16 relative, user typos are far larger.
_SYM_RTOL = 1e-10


#: Memory budget, in bytes, of a request that allocates arrays whose size the caller chooses
#: (simulation length, finite horizon, lattice size): 4 GiB unless ``memory_limit=`` says
#: otherwise. A request above it is refused with the estimate in the message.
DEFAULT_MEMORY_LIMIT = 4 * 2**30


def _shape_str(shape):
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"


def as_matrix(M, name, shape=None, *, symmetric=False, spd=False, covariance=None):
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
        symmetrised matrix ``(M + M.T) / 2``. Booleans are refused (a symmetric matrix here is
        a covariance or a weight).
    spd : bool
        Require symmetric positive definite (checked by Cholesky) and a condition number of
        at most :data:`COND_LIMIT`.
    covariance : bool, optional
        Read a scalar ``s`` as ``s I`` and a 1-D array ``v`` of ``n`` variances as
        ``diag(v)`` (needs ``shape=(n, n)``). Default: with ``spd`` and such a shape.

    Raises
    ------
    FPDArgumentError
        ``None``, not an array of real numbers, booleans for a symmetric matrix.
    FPDDimensionError
        Wrong shape, not square, empty.
    FPDValueError
        Complex, NaN/Inf or masked entries; not positive definite or numerically singular
        (with ``spd``).
    NotSymmetricError
        Not symmetric (with ``symmetric`` or ``spd``).

    Examples
    --------
    >>> import numpy as np
    >>> as_matrix(2.0, "Sigma", (3, 3), spd=True).tolist() == (2 * np.eye(3)).tolist()
    True
    >>> bool(np.array_equal(as_matrix([1.0, 2.0], "Gamma", (2, 2), spd=True), np.diag([1, 2])))
    True
    """
    if M is None:
        raise FPDArgumentError(f"{name} must be a 2-D array, got None")
    if hasattr(M, "toarray") and callable(M.toarray):  # scipy.sparse
        M = M.toarray()
    check_real(M, name, "a 2-D array of real numbers")
    if symmetric or spd:
        _reject_bool(M, name)
    square = shape is not None and len(shape) == 2 and None not in shape and shape[0] == shape[1]
    if (spd if covariance is None else covariance) and square:
        M = _covariance_form(M, name, shape[0])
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
            f"{name} must be a 2-D array, got {arr.ndim}-D of shape {arr.shape}"
        )
    if (symmetric or spd) and arr.shape[0] != arr.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {arr.shape}")
    if shape is not None and any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise FPDDimensionError(f"{name} must be {_shape_str(shape)}, got {arr.shape}")
    if arr.size == 0:
        raise FPDDimensionError(f"{name} must not be empty, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    if symmetric or spd:
        arr = _symmetric(arr, name)
    if spd:
        checked_cholesky(arr, name)
    return arr


def as_square(M, name):
    """``M`` as a finite square 2-D float array (:func:`as_matrix`), or a clear error.

    Examples
    --------
    >>> as_square([[1, 2], [3, 4]], "A").shape
    (2, 2)
    """
    arr = as_matrix(M, name)
    if arr.shape[0] != arr.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {arr.shape}")
    return arr


def _dtype_kind(M):
    """numpy's dtype kind of ``M`` (``None`` for ragged or exotic input, which the float
    conversion then reports)."""
    try:
        return M.dtype.kind if isinstance(M, np.ndarray) else np.asarray(M).dtype.kind
    except Exception:  # noqa: BLE001 - any failure here is reported by the conversion
        return None


def _reject_bool(M, name):
    """Booleans are not covariances: ``True`` would silently read as 1."""
    if _dtype_kind(M) == "b":
        raise FPDArgumentError(f"{name} must be real numbers, got booleans ({M!r:.60})")


def _covariance_form(M, name, n):
    """A scalar ``s`` -> ``s I``, a 1-D array of ``n`` variances -> ``diag(v)``; other
    arguments unchanged. A 1-D array of another length is an error naming its shape."""
    try:
        ndim = np.ndim(M)
    except (TypeError, ValueError):  # ragged: as_matrix reports it
        return M
    if ndim == 0:
        try:
            s = float(M)
        except (TypeError, ValueError):
            return M  # as_matrix reports it
        return s * np.eye(n)
    if ndim == 1:
        try:
            v = np.array(M, dtype=float)
        except (TypeError, ValueError):
            return M
        if v.shape != (n,):
            raise FPDDimensionError(
                f"{name} must be a scalar, ({n},) variances or a ({n}, {n}) matrix, got "
                f"shape {v.shape}"
            )
        return np.diag(v)
    return M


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
        raise FPDArgumentError(
            f"{name} must be a sparse matrix of real numbers, got {type(M).__name__} ({exc})"
        ) from None
    if np.iscomplexobj(S.data):
        raise FPDValueError(f"{name} must be real, got complex entries")
    if S.dtype.kind not in "biuf":
        raise FPDArgumentError(
            f"{name} must be a sparse matrix of real numbers, got entries of type {S.dtype}"
        )
    S = S.astype(float, copy=False)
    if symmetric and S.shape[0] != S.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {S.shape}")
    if shape is not None and any(
        s is not None and s != a for s, a in zip(shape, S.shape, strict=True)
    ):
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
        raise FPDArgumentError(
            f"{name} must be a scalar, a 1-D array of variances or an (n, n) matrix, got None"
        )
    if scipy.sparse.issparse(C):
        S = as_sparse_matrix(C, name, (n, n), symmetric=True)
        if keep_sparse:
            return "sparse", S
        coo = S.tocoo()
        C = S.diagonal() if np.array_equal(coo.row, coo.col) else S.toarray()
    check_real(C, name, "a variance, per-node variances or a matrix of real numbers")
    _reject_bool(C, name)
    try:
        ndim = np.ndim(C)
    except (TypeError, ValueError):  # ragged: as_matrix reports it
        ndim = 2
    pos = "non-negative" if allow_zero else "positive"
    if isinstance(C, numbers.Number) or (ndim == 0 and not isinstance(C, str)):
        try:
            v = float(C)
        except (TypeError, ValueError):
            raise FPDArgumentError(f"{name} must be a real number or an array, got {C!r}") from None
        if not (np.isfinite(v) and (v > 0 or (allow_zero and v == 0))):
            raise FPDValueError(f"{name} must be a {pos} variance, got {v}")
        if v < np.finfo(float).tiny and not allow_zero:
            raise FPDValueError(
                f"{name} is too close to singular: its inverse overflows (variance {v:.3g})"
            )
        return "diag", np.full(n, v)
    if ndim == 1:
        try:
            d = np.array(C, dtype=float)
        except (TypeError, ValueError):
            raise FPDArgumentError(f"{name} must be a 1-D array of real variances") from None
        if d.shape != (n,):
            raise FPDDimensionError(
                f"{name} must be ({n},) per-node variances or ({n}, {n}), got shape {d.shape}"
            )
        bad = ~(np.isfinite(d) & ((d > 0) | (allow_zero & (d == 0))))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FPDValueError(
                f"{name} (per-node variances) must be finite and {pos}, got {d[k]:.3g} at node {k}"
            )
        if not allow_zero:
            check_condition(float(d.max() / d.min()), name, "variances")
        return "diag", d
    return "dense", as_matrix(C, name, (n, n), symmetric=True, spd=spd)


def check_real(M, name, expected):
    """Reject complex, string and date entries, which ``np.array(M, dtype=float)`` would
    silently convert (dropping imaginary parts, parsing strings), and masked arrays with
    masked entries, whose mask it would drop."""
    if np.ma.isMaskedArray(M) and np.ma.getmaskarray(M).any():
        raise FPDValueError(
            f"{name} has {int(np.ma.getmaskarray(M).sum())} masked entries, "
            f"which would be read as their hidden values; fill them "
            f"({name}.filled(value)) or pass a plain array"
        )
    kind = _dtype_kind(M)
    if kind == "c":
        raise FPDValueError(f"{name} must be real, got complex entries")
    if kind is not None and kind in "USMmV":
        raise FPDArgumentError(
            f"{name} must be {expected}, got entries of type {np.asarray(M).dtype}"
        )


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
        raise FPDArgumentError(
            f"{name} must be {expected} (not ragged), got {type(x).__name__}"
        ) from None


def _has_complex(M):
    try:
        return np.iscomplexobj(np.asarray(M))
    except Exception:
        return False


def _symmetric(M, name):
    """``symmetrize(M)`` of a dense or sparse ``M``, or an error when
    ``||M - M^T||_1 > _SYM_RTOL ||M||_1``."""
    diff = M - M.T
    err, scale = one_norm(diff), one_norm(M)
    if not (np.isfinite(err) and np.isfinite(scale)):  # entries near the float maximum
        amax = abs(M).max()
        err, scale = one_norm(diff / amax), one_norm(M / amax)
    if err > _SYM_RTOL * max(scale, np.finfo(float).tiny):
        raise NotSymmetricError(
            f"{name} must be symmetric, got max |{name} - {name}.T| = {abs(diff).max():.3g}"
        )
    return symmetrize(M)


def spd_inverse(M, name, n=None):
    """Validate the SPD covariance ``M`` (n, n) and return ``(M, inv(M))``.

    Both are exactly symmetric; the inverse comes from a Cholesky factorisation,
    which also proves positive definiteness. With ``n`` given, a scalar ``s`` means ``s I`` and
    a 1-D array ``v`` of ``n`` variances means ``diag(v)``; a condition number above
    :data:`COND_LIMIT` is refused (see :func:`as_matrix`).

    Examples
    --------
    >>> import numpy as np
    >>> S, S_inv = spd_inverse(0.5, "Sigma", 2)
    >>> bool(np.allclose(S_inv, 2 * np.eye(2), rtol=1e-15, atol=0))
    True
    """
    arr = as_matrix(
        M, name, None if n is None else (n, n), symmetric=True, covariance=n is not None
    )
    inv, info = scipy.linalg.lapack.dpotrs(
        checked_cholesky(arr, name), np.eye(arr.shape[0]), lower=1
    )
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


def as_real(v, name, lo=-np.inf, hi=np.inf, *, lo_open=False):
    """``v`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Raises
    ------
    FPDArgumentError
        Not a real number (booleans, strings, complex and NaN/Inf included).
    FPDValueError
        Outside the interval; the message gives it.

    Examples
    --------
    >>> as_real(0.5, "damping", 0.0, 1.0, lo_open=True)
    0.5
    """
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or not np.isfinite(v):
        raise FPDArgumentError(f"{name} must be a real number, got {v!r}")
    if (v <= lo if lo_open else v < lo) or v > hi:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise FPDValueError(f"{name} must be in {interval}, got {v!r}")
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
    A, B, dt, rest = split_system(args, func)
    if len(rest) != nmore:
        raise FPDArgumentError(
            f"{func}() takes (sys, {nmore} matrices) or (A, B, {nmore} matrices); "
            f"got {len(args)} positional arguments"
        )
    return A, B, dt, rest


def split_system(args, func):
    """Split ``(sys, *rest)`` or ``(A, B, *rest)`` as ``control.dlqr`` does.

    Parameters
    ----------
    args : tuple
        The positional arguments: a discrete-time ``control.StateSpace`` first, or the
        matrices ``A`` and ``B``.
    func : str
        The function's name, used in messages.

    Returns
    -------
    A : (n, n) ndarray
    B : (n, m) ndarray
    dt : float or True
        The system's time step (``True`` for bare matrices or an unspecified ``dt``).
    rest : tuple
        The remaining positional arguments, unvalidated.

    Raises
    ------
    FPDArgumentError
        No arguments, ``A`` without ``B``, a continuous-time or non-state-space system.
    FPDDimensionError, FPDValueError
        ``A`` or ``B`` of the wrong shape or with invalid values.
    """
    import control

    if len(args) == 0:
        raise FPDArgumentError(f"{func}() needs a system (sys) or the matrices A and B")
    first = args[0]
    if isinstance(first, control.StateSpace):
        if control.isctime(first, strict=True):
            raise FPDArgumentError(
                "sys must be a discrete-time system (dt != 0), got a continuous-time one; "
                "discretise it first, e.g. control.c2d(sys, Ts)"
            )
        A, B, dt, rest = first.A, first.B, first.dt, args[1:]
        names = ("sys.A", "sys.B")
    elif isinstance(first, control.LTI) or isinstance(first, control.InputOutputSystem):
        raise FPDArgumentError(
            f"sys must be a control.StateSpace, got {type(first).__name__}; "
            f"convert it with control.ss(sys)"
        )
    else:
        if len(args) < 2:
            raise FPDArgumentError(f"{func}() needs B after A")
        A, B, dt, rest = args[0], args[1], True, args[2:]
        names = ("A", "B")
    A = as_square(A, names[0])
    n = A.shape[0]
    try:
        Bshape = np.shape(B)
    except (TypeError, ValueError):
        Bshape = None  # as_matrix reports it
    if Bshape is not None and len(Bshape) == 1 and Bshape[0] == n and n > 1:
        raise FPDDimensionError(
            f"{names[1]} must be ({n}, m), got a 1-D array of shape {Bshape};"
            f" use B.reshape(-1, 1) for one input"
        )
    B = as_matrix(B, names[1], (n, None))
    dt = True if dt is None or dt is True else dt
    return A, B, dt, tuple(rest)


# ---------------------------------------------------------------------------------------------
# Integers, time steps, indices, initial states, names, labels, keywords, memory


def as_int(v, name, *, minimum=None, maximum=None, expected=None):
    """``v`` as a Python ``int`` (a Python or numpy integer; booleans and floats refused).

    Parameters
    ----------
    v : int
        The argument.
    name : str
        The argument's name, used in messages.
    minimum, maximum : int, optional
        Inclusive bounds.
    expected : str, optional
        What the argument is, for both messages (e.g. ``"a positive integer (number of
        sites)"``); default ``"an integer"`` and the bound.

    Raises
    ------
    FPDArgumentError
        Not an integer (``True``, ``2.0``, ``"3"`` included).
    FPDValueError
        Outside ``minimum .. maximum``.

    Examples
    --------
    >>> import numpy as np
    >>> as_int(np.int64(3), "steps", minimum=1)
    3
    """
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
        raise FPDArgumentError(f"{name} must be {expected or 'an integer'}, got {v!r}")
    v = int(v)
    if minimum is not None and v < minimum:
        raise FPDValueError(f"{name} must be {expected or f'>= {minimum}'}, got {v}")
    if maximum is not None and v > maximum:
        raise FPDValueError(f"{name} must be {expected or f'<= {maximum}'}, got {v}")
    return v


def as_dt(dt, name="dt", default=None):
    """A discrete-time step: a positive finite number or ``True`` (discrete, unspecified).

    ``None`` means ``default`` (and ``None`` there means ``True``). ``0``/``False``
    (continuous time), negative, NaN or non-numbers are refused.

    Examples
    --------
    >>> as_dt(None), as_dt(0.1), as_dt(None, default=2)
    (True, 0.1, 2)
    """
    dt = default if dt is None else dt
    if dt is None or dt is True:
        return True
    if (
        isinstance(dt, (bool, np.bool_))
        or not isinstance(dt, numbers.Real)
        or not np.isfinite(dt)
        or dt <= 0
    ):
        raise FPDArgumentError(
            f"{name} must be a positive sampling time or True (discrete, unspecified), got "
            f"{dt!r}; FPD controllers are discrete-time"
        )
    return dt


def as_index_array(x, name, size, *, unique=True, allow_empty=False):
    """``x`` as a 1-D ``int64`` array of indices in ``0 .. size-1``.

    Parameters
    ----------
    x : int or sequence of int
        The indices (a single integer is one index). Floats and booleans are refused.
    name : str
        The argument's name, used in messages.
    size : int
        Number of items indexed.
    unique : bool
        Refuse repeated indices.
    allow_empty : bool
        Accept an empty list.

    Raises
    ------
    FPDArgumentError
        Not integers, or not 1-D.
    FPDValueError
        Empty (unless allowed), out of range, repeated (with ``unique``).

    Examples
    --------
    >>> as_index_array([3, 0], "sites", 5).tolist()
    [3, 0]
    """
    try:
        raw = np.asarray(x)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype == object or raw.ndim > 1:
        raise FPDArgumentError(f"{name} must be a 1-D sequence of integer indices, got {x!r}")
    raw = raw.reshape(-1)
    if raw.size == 0:
        if allow_empty:
            return np.zeros(0, dtype=np.int64)
        raise FPDValueError(f"{name} must list at least one index, got none")
    if raw.dtype == bool or not np.issubdtype(raw.dtype, np.integer):
        raise FPDArgumentError(f"{name} must be integer indices, got {x!r}")
    idx = raw.astype(np.int64)
    bad = idx[(idx < 0) | (idx >= size)]
    if bad.size:
        raise FPDValueError(f"{name} must be in 0..{size - 1}, got {bad.tolist()[:10]}")
    if unique:
        uniq, counts = np.unique(idx, return_counts=True)
        if np.any(counts > 1):
            raise FPDValueError(
                f"{name} must be unique, got repeated {uniq[counts > 1].tolist()[:10]}"
            )
    return idx


def as_initial_state(x0, name, n, *, runs=None):
    """An initial state: ``(n,)`` shared by every run, or ``(n, runs)`` one column per run.

    The layout is that of a multi-trace ``control.TimeResponseData`` (``states[:, r, 0]``
    is run ``r``'s initial state). A scalar is accepted for ``n = 1``.

    Returns
    -------
    (n,) or (n, runs) ndarray

    Raises
    ------
    FPDArgumentError
        ``None``, a boolean, not real numbers.
    FPDDimensionError
        Not ``(n,)`` or ``(n, runs)``.
    FPDValueError
        NaN/Inf entries.

    Examples
    --------
    >>> as_initial_state(0.5, "x0", 1).tolist()
    [0.5]
    >>> as_initial_state([[1, 2, 3], [4, 5, 6]], "x0", 2).shape
    (2, 3)
    """
    if x0 is None or isinstance(x0, (bool, np.bool_)):
        raise FPDArgumentError(f"{name} must be an array of real numbers, got {x0!r}")
    arr = as_real_array(x0, name, "an array of real numbers")
    if arr.ndim == 0 and n == 1:
        arr = arr.reshape(1)
    if (
        arr.ndim not in (1, 2)
        or arr.shape[0] != n
        or (runs is not None and arr.ndim == 2 and arr.shape[1] != runs)
    ):
        expected = f"({n},) or ({n}, {'n_runs' if runs is None else runs})"
        raise FPDDimensionError(f"{name} must be {expected}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def as_integral_action(integral_action, *, nmeasured=None, ntotal=None):
    """dlqr's ``integral_action``: a (k, nmeasured) matrix, one row per integrated combination
    of the measured states (``None`` or an empty array: ``k = 0``; a 1-D array: ``k = 1``).

    Give ``nmeasured``, or ``ntotal`` for a gain's columns: the ``ntotal - k`` measured
    states, then the ``k`` integrators.

    Raises
    ------
    FPDArgumentError
        Not an array of real numbers.
    GainShapeError
        Not ``(k, nmeasured)`` (also a ``control.ControlArgument``, as in python-control).

    Examples
    --------
    >>> as_integral_action([1.0, 0.0, 0.0], nmeasured=3).shape
    (1, 3)
    >>> as_integral_action(None, ntotal=4).shape
    (0, 4)
    """
    if integral_action is None or np.size(integral_action) == 0:
        return np.zeros((0, ntotal if nmeasured is None else nmeasured))
    C = as_matrix(
        np.atleast_2d(integral_action) if np.ndim(integral_action) == 1 else integral_action,
        "integral_action",
    )
    expected = ntotal - C.shape[0] if nmeasured is None else nmeasured
    if C.shape[1] != expected:
        raise GainShapeError(
            f"integral_action must be (k, {expected}) (one row per "
            f"integrated combination of the {expected} measured states), got "
            f"{C.shape}"
        )
    return C


def as_name(name, what="name"):
    """A system name: ``None`` or a ``str``.

    Examples
    --------
    >>> as_name("ctrl") == "ctrl" and as_name(None) is None
    True
    """
    if name is not None and not isinstance(name, str):
        raise FPDArgumentError(f"{what} must be None or a str, got {type(name).__name__} {name!r}")
    return name


def as_labels(labels, name, count, default):
    """Signal labels as python-control reads them: ``None`` (the default format), a format
    string using ``{i}``, or a list of ``count`` strings.

    Examples
    --------
    >>> as_labels("xd[{i}]", "xd_labels", 2, "x[{i}]")
    ['xd[0]', 'xd[1]']
    """
    if labels is None:
        labels = default
    if isinstance(labels, str):
        try:
            return [labels.format(i=i) for i in range(count)]
        except (KeyError, IndexError, ValueError) as exc:
            raise FPDValueError(
                f"{name} must be a format string using {{i}} or a list of "
                f"{count} strings, got {labels!r} ({exc})"
            ) from None
    if isinstance(labels, (list, tuple)) and all(isinstance(s, str) for s in labels):
        if len(labels) != count:
            raise FPDDimensionError(f"{name} must list {count} labels, got {len(labels)}")
        return list(labels)
    raise FPDArgumentError(
        f"{name} must be a format string or a list of {count} strings, got {labels!r}"
    )


def as_signal_indices(arg, name, labels, length):
    """Signal indices as python-control's ``control_indices``/``state_indices``.

    ``None``: the first ``length`` signals; an int ``k``: the first ``k`` (or, negative, the
    last ``-k``); a slice; or a list of integer offsets and signal names from ``labels``.

    Returns
    -------
    list of int

    Raises
    ------
    FPDArgumentError
        Another kind of argument.
    FPDValueError
        An unknown signal name, an offset out of range, a repeated signal, no signal.

    Examples
    --------
    >>> as_signal_indices(["u[1]", 0], "control_indices", ["u[0]", "u[1]"], 2)
    [1, 0]
    """
    size = len(labels)
    if arg is None:
        arg = length
    if isinstance(arg, (numbers.Integral)) and not isinstance(arg, (bool, np.bool_)):
        idx = list(range(int(arg))) if arg > 0 else list(range(size))[int(arg) :]
        if arg > size:
            raise FPDValueError(f"{name} = {arg} asks for more than the {size} signals {labels}")
    elif isinstance(arg, slice):
        idx = list(range(size))[arg]
    elif isinstance(arg, (list, tuple, np.ndarray)):
        idx = []
        for item in list(arg):
            if isinstance(item, str):
                if item not in labels:
                    raise FPDValueError(f"{name}: no signal named {item!r} in {labels}")
                idx.append(labels.index(item))
            elif isinstance(item, numbers.Integral) and not isinstance(item, (bool, np.bool_)):
                if not 0 <= item < size:
                    raise FPDValueError(f"{name}: offset {item} is not in 0..{size - 1}")
                idx.append(int(item))
            else:
                raise FPDArgumentError(
                    f"{name} must list signal names or integer offsets, got {item!r}"
                )
    else:
        raise FPDArgumentError(
            f"{name} must be None, an int, a slice or a list of signal "
            f"names or offsets, got {arg!r}"
        )
    if not idx:
        raise FPDValueError(f"{name} selects no signal")
    if len(set(idx)) != len(idx):
        raise FPDValueError(f"{name} selects a signal twice: {idx}")
    return idx


def check_keywords(kwargs, func):
    """Refuse unknown keyword arguments as python-control does (its ``TypeError``, here an
    :class:`~fpd_control.FPDArgumentError`, which is one), naming them."""
    if kwargs:
        raise FPDArgumentError(
            f"{func}() got unrecognized keyword(s): {', '.join(sorted(map(str, kwargs)))}"
        )


def nbytes_of(*shapes, itemsize=8):
    """Bytes of float arrays of the given shapes (exact integer arithmetic, no overflow)."""
    total = 0
    for shape in shapes:
        count = 1
        for s in shape:
            count *= int(s)
        total += count
    return total * itemsize


def check_memory(nbytes, what, memory_limit=None):
    """Refuse a request whose memory estimate ``nbytes`` exceeds the budget.

    Parameters
    ----------
    nbytes : int
        Estimated memory of the request.
    what : str
        What is being allocated, for the message (e.g. ``"simulate(steps=1000, n_runs=10)"``).
    memory_limit : int, optional
        Budget in bytes; default :data:`DEFAULT_MEMORY_LIMIT` (4 GiB).

    Raises
    ------
    SizeLimitError
        Over budget; the message gives the estimate and the budget.
    FPDArgumentError
        ``memory_limit`` is not a positive integer.

    Examples
    --------
    >>> import fpd_control as fpd
    >>> try:
    ...     check_memory(nbytes_of((10**6, 10**6)), "a dense 10^6 x 10^6 matrix")
    ... except fpd.SizeLimitError as exc:
    ...     print(exc.nbytes, "bytes" in str(exc), isinstance(exc, MemoryError))
    8000000000000 True True
    """
    limit = (
        DEFAULT_MEMORY_LIMIT
        if memory_limit is None
        else as_int(memory_limit, "memory_limit", minimum=1)
    )
    if nbytes > limit:
        raise SizeLimitError(
            f"{what} needs about {float(nbytes):.2g} bytes ({nbytes / 2**30:.2g} GiB), more "
            f"than the memory budget of {limit / 2**30:.3g} GiB; reduce the size or raise "
            f"memory_limit (bytes)",
            nbytes=int(nbytes),
            limit=int(limit),
        )
    return int(nbytes)

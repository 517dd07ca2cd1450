"""Validation of array arguments: matrices, covariances, vectors, initial states, systems.

One helper per kind of array, each raising an :mod:`fpd_control.errors` exception whose
message names the user's argument and what was expected, e.g. ``"Sigma must be (3, 3), got
(2, 3)"``: finite real entries, the shape, symmetry up to a scaled tolerance, positive
definiteness by Cholesky. The scalar, option, index and label arguments are checked in
:mod:`fpd_control.numerics.validation`, which also re-exports every helper here.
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
)
from .linalg import (
    check_condition,
    checked_cholesky,
    one_norm,
    symmetrize,
)

__all__ = [
    "as_matrix",
    "as_square",
    "as_sparse_matrix",
    "as_node_covariance",
    "as_vector",
    "as_real_array",
    "as_initial_state",
    "as_integral_action",
    "check_real",
    "spd_inverse",
    "parse_system",
    "split_system",
]

# Two matrices are "symmetric" when ||M - M^T||_1 <= _SYM_RTOL * ||M||_1; inv() of a
# symmetric matrix is asymmetric at ~1e-16 relative, user typos are far larger.
_SYM_RTOL = 1e-10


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


def _dtype_kind(M):
    """numpy's dtype kind of ``M`` (``None`` for ragged or exotic input, which the float
    conversion then reports)."""
    try:
        return M.dtype.kind if isinstance(M, np.ndarray) else np.asarray(M).dtype.kind
    except Exception:  # noqa: BLE001 - any failure here is reported by the conversion
        return None


def _has_complex(M):
    try:
        return np.iscomplexobj(np.asarray(M))
    except Exception:
        return False


def _reject_bool(M, name):
    """Booleans are not covariances: ``True`` would silently read as 1."""
    if _dtype_kind(M) == "b":
        raise FPDArgumentError(f"{name} must be real numbers, got booleans ({M!r:.60})")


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
    square = symmetric or spd
    arr = _float_matrix(
        M, name, shape, square=square, covariance=spd if covariance is None else covariance
    )
    if square and arr.shape[0] != arr.shape[1]:
        raise FPDDimensionError(f"{name} must be square, got {arr.shape}")
    _check_shape(arr.shape, name, shape)
    if arr.size == 0:
        raise FPDDimensionError(f"{name} must not be empty, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    if square:
        arr = _symmetric(arr, name)
    if spd:
        checked_cholesky(arr, name)
    return arr


def _float_matrix(M, name, shape, *, square, covariance):
    """``M`` read as a 2-D float array, before its shape and values are checked: a sparse
    matrix densified, a scalar or a length-1 vector as (1, 1), and with ``covariance`` (and a
    square ``shape``) a scalar or 1-D variances expanded (:func:`_covariance_form`); booleans
    refused for a ``square`` (symmetric) matrix."""
    if M is None:
        raise FPDArgumentError(f"{name} must be a 2-D array, got None")
    if hasattr(M, "toarray") and callable(M.toarray):  # scipy.sparse
        M = M.toarray()
    check_real(M, name, "a 2-D array of real numbers")
    if square:
        _reject_bool(M, name)
    if covariance and _is_square_shape(shape):
        M = _covariance_form(M, name, shape[0])
    arr = _as_float(M, name)
    if arr.ndim == 0 or (arr.ndim == 1 and arr.size == 1):
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise FPDDimensionError(
            f"{name} must be a 2-D array, got {arr.ndim}-D of shape {arr.shape}"
        )
    return arr


def _is_square_shape(shape):
    """Whether the expected ``shape`` is a fixed ``(n, n)``."""
    return shape is not None and len(shape) == 2 and None not in shape and shape[0] == shape[1]


def _as_float(M, name):
    """``np.array(M, dtype=float)``, or an error naming ``name`` (complex entries hidden in
    ragged or object input included)."""
    try:
        return np.array(M, dtype=float)
    except (TypeError, ValueError) as exc:
        if np.iscomplexobj(np.asarray(M, dtype=object)) or _has_complex(M):
            raise FPDValueError(f"{name} must be real, got complex entries") from None
        raise FPDArgumentError(
            f"{name} must be a 2-D array of real numbers, got {type(M).__name__} ({exc})"
        ) from None


def _check_shape(actual, name, shape):
    """Refuse an ``actual`` shape that differs from the expected ``shape`` (``None`` entries:
    any size)."""
    if shape is not None and any(
        s is not None and s != a for s, a in zip(shape, actual, strict=True)
    ):
        raise FPDDimensionError(f"{name} must be {_shape_str(shape)}, got {actual}")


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
    _check_shape(S.shape, name, shape)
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
    if isinstance(C, numbers.Number) or (ndim == 0 and not isinstance(C, str)):
        return "diag", np.full(n, _one_variance(C, name, allow_zero))
    if ndim == 1:
        return "diag", _node_variances(C, name, n, allow_zero)
    return "dense", as_matrix(C, name, (n, n), symmetric=True, spd=spd)


def _one_variance(C, name, allow_zero):
    """The variance of every node, given as one number: positive (or zero with
    ``allow_zero``), finite, and with an inverse that does not overflow."""
    try:
        v = float(C)
    except (TypeError, ValueError):
        raise FPDArgumentError(f"{name} must be a real number or an array, got {C!r}") from None
    if not (np.isfinite(v) and (v > 0 or (allow_zero and v == 0))):
        pos = "non-negative" if allow_zero else "positive"
        raise FPDValueError(f"{name} must be a {pos} variance, got {v}")
    if v < np.finfo(float).tiny and not allow_zero:
        raise FPDValueError(
            f"{name} is too close to singular: its inverse overflows (variance {v:.3g})"
        )
    return v


def _node_variances(C, name, n, allow_zero):
    """Per-node variances ``(n,)``: finite, positive (or zero with ``allow_zero``), and, when
    all are positive, of a condition number double precision resolves."""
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
        pos = "non-negative" if allow_zero else "positive"
        raise FPDValueError(
            f"{name} (per-node variances) must be finite and {pos}, got {d[k]:.3g} at node {k}"
        )
    if not allow_zero:
        check_condition(float(d.max() / d.min()), name, "variances")
    return d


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

"""Argument validation shared by every public function.

One helper per kind of argument, each raising an :mod:`fpd_control.errors`
exception whose message names the user's argument and what was expected, e.g.
``"Sigma must be (3, 3), got (2, 3)"``.
"""

import numbers

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = [
    "as_matrix",
    "as_vector",
    "spd_inverse",
    "parse_system",
    "check_option",
    "as_rng",
    "symmetrize",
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
    _check_real(M, name, "a 2-D array of real numbers")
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


def _check_real(M, name, expected):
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


def _has_complex(M):
    try:
        return np.iscomplexobj(np.asarray(M))
    except Exception:
        return False


def _symmetric(arr, name):
    diff = arr - arr.T
    err, scale = np.abs(diff).sum(axis=0).max(), np.abs(arr).sum(axis=0).max()  # 1-norms
    if not (np.isfinite(err) and np.isfinite(scale)):  # entries near the float maximum
        amax = np.abs(arr).max()
        err, scale = np.abs(diff / amax).sum(axis=0).max(), np.abs(arr / amax).sum(axis=0).max()
    if err > _SYM_RTOL * max(scale, np.finfo(float).tiny):
        raise FPDValueError(f"{name} must be symmetric, got max |{name} - {name}.T| = "
                            f"{np.abs(diff).max():.3g}")
    return symmetrize(arr)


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
    """Return ``(M + M.T) / 2`` (without overflow for entries near the float maximum)."""
    S = (M + M.T) / 2
    if not np.isfinite(S).all() and np.isfinite(M).all():
        S = M / 2 + M.T / 2
    return S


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
    _check_real(v, name, "a vector of real numbers")
    try:
        arr = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise FPDArgumentError(f"{name} must be a vector of real numbers") from None
    if arr.ndim == 0:
        arr = np.full(length, float(arr))
    arr = arr.reshape(-1) if arr.ndim == 2 and 1 in arr.shape else arr
    if arr.shape != (length,):
        raise FPDDimensionError(f"{name} must be ({length},), got {np.shape(v)}")
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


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

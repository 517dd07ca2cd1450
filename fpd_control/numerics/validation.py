"""Argument validation shared by every public function.

One helper per kind of argument, each raising an :mod:`fpd_control.errors` exception whose
message names the user's argument and what was expected, e.g. ``"Sigma must be (3, 3), got
(2, 3)"``. This module checks scalars (integers, reals, time steps), options, random
generators, index arrays, names, signal labels, keywords and memory budgets; the array
arguments (matrices, covariances, vectors, initial states, systems) are checked in
:mod:`fpd_control.numerics.array_validation`, whose helpers are re-exported here, so that
every validator is imported from this one module.
"""

import numbers

import numpy as np

from ..errors import (
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    SizeLimitError,
)
from .array_validation import (
    as_initial_state,
    as_integral_action,
    as_matrix,
    as_node_covariance,
    as_real_array,
    as_sparse_matrix,
    as_square,
    as_vector,
    check_real,
    parse_system,
    spd_inverse,
    split_system,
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

#: Memory budget, in bytes, of a request that allocates arrays whose size the caller chooses
#: (simulation length, finite horizon, lattice size): 4 GiB unless ``memory_limit=`` says
#: otherwise. A request above it is refused with the estimate in the message.
DEFAULT_MEMORY_LIMIT = 4 * 2**30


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
        idx = [_signal_index(item, name, labels) for item in list(arg)]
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


def _signal_index(item, name, labels):
    """The offset of one entry of a signal list: a name from ``labels`` or an integer
    offset."""
    if isinstance(item, str):
        if item not in labels:
            raise FPDValueError(f"{name}: no signal named {item!r} in {labels}")
        return labels.index(item)
    if isinstance(item, numbers.Integral) and not isinstance(item, (bool, np.bool_)):
        if not 0 <= item < len(labels):
            raise FPDValueError(f"{name}: offset {item} is not in 0..{len(labels) - 1}")
        return int(item)
    raise FPDArgumentError(f"{name} must list signal names or integer offsets, got {item!r}")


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

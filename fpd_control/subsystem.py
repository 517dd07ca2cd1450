"""The local controllers of a distributed design, and the index arithmetic over them.

A :class:`Subsystem` is one local controller of :class:`fpd_control.DistributedFPD`: the nodes
it regulates (``own``), its actuators ``B``, its ideal controller covariance ``Gamma`` and,
optionally, the nodes it models as external observable variables. The helpers below build the
flat index arrays of many subsystems at once (ragged ranges, offsets, matrix entries), so that
the message passing of :mod:`fpd_control.distributed` is vectorised over all of them.
"""

import numpy as np

from ._validation import as_matrix, spd_inverse
from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = ["Subsystem"]


# ---------------------------------------------------------------------------------------------
# Subsystem


def _as_index_array(x, name):
    """1-D array of integer node indices (ints, not floats or bools)."""
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError):
        raise FPDArgumentError(f"{name} must be a sequence of integer node indices") from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.dtype == object or arr.dtype.kind not in "iu":
        if arr.size == 0 and arr.dtype.kind == "f":
            arr = arr.astype(np.int64)
        else:
            raise FPDArgumentError(
                f"{name} must be integer node indices, got dtype {arr.dtype}")
    if arr.ndim != 1:
        raise FPDDimensionError(f"{name} must be 1-D, got shape {arr.shape}")
    arr = arr.astype(np.int64)
    if np.unique(arr).size != arr.size:
        values, counts = np.unique(arr, return_counts=True)
        raise FPDValueError(f"{name} must not repeat nodes, got {values[counts > 1].tolist()} "
                            f"more than once")
    return arr


class Subsystem:
    """One local controller of a :class:`~fpd_control.DistributedFPD`: nodes, actuators, ideal.

    Parameters
    ----------
    own : sequence of int, length n_i
        Nodes the subsystem regulates (its ``x_{t;i}``); unique, non-empty. Several
        subsystems may own the same node.
    B : (n_i, m_i) array_like
        How its inputs ``u_i`` enter its own nodes (rows in the order of ``own``). A scalar is
        read as (1, 1).
    Gamma : (m_i, m_i) array_like
        Covariance of its ideal controller pdf ``N(0, Gamma)`` (SPD); a scalar for one input.
    external : sequence of int, optional
        Nodes it models as external observable variables (its ``y_{t;i}``). Default: the
        nodes within graph distance ``halo`` of ``own`` (see :class:`~fpd_control.DistributedFPD`).

    Raises
    ------
    FPDArgumentError
        Non-integer node indices.
    FPDDimensionError
        ``B`` not (n_i, m_i), ``Gamma`` not (m_i, m_i).
    FPDValueError
        Empty or repeated ``own``, repeated or owned ``external`` nodes, negative indices,
        non-finite ``B``, ``Gamma`` not symmetric positive definite.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> sub = fpd.Subsystem(own=[0, 1, 2], B=np.ones((3, 1)), Gamma=0.1)
    >>> bool(sub.B.shape == (3, 1) and sub.Gamma[0, 0] == 0.1)
    True
    """

    def __init__(self, own, B, Gamma, external=None):
        own = _as_index_array(own, "own")
        if own.size == 0:
            raise FPDValueError("own must contain at least one node, got none")
        if own.min() < 0:
            raise FPDValueError(f"own must hold non-negative node indices, got {own.min()}")
        if np.ndim(B) == 1 and np.shape(B)[0] == own.size and own.size > 1:
            raise FPDDimensionError(
                f"B must be ({own.size}, m), got a 1-D array of shape {np.shape(B)}; "
                f"use np.reshape(B, (-1, 1)) for one input")
        B = as_matrix(B, "B", (own.size, None))
        Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", B.shape[1])
        if external is not None:
            external = _as_index_array(external, "external")
            if external.size and external.min() < 0:
                raise FPDValueError(
                    f"external must hold non-negative node indices, got {external.min()}")
            both = np.intersect1d(own, external)
            if both.size:
                raise FPDValueError(
                    f"external must not contain own nodes, got {both.tolist()} in both")
            external = np.sort(external)
        for arr in (own, B, Gamma, Gamma_inv):
            arr.flags.writeable = False
        if external is not None:
            external.flags.writeable = False
        self.own, self.B, self.Gamma, self.external = own, B, Gamma, external
        self._Gamma_inv = Gamma_inv

    @property
    def ninputs(self):
        """Number of inputs ``m_i``."""
        return self.B.shape[1]

    def __repr__(self):
        ext = "halo" if self.external is None else self.external.tolist()
        return f"Subsystem(own={self.own.tolist()}, m={self.ninputs}, external={ext})"


# ---------------------------------------------------------------------------------------------
# Index arrays over many subsystems


def _ragged_arange(counts):
    """``concatenate([arange(c) for c in counts])``, vectorised."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(starts, counts)


def _offsets(sizes):
    sizes = np.asarray(sizes, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def _entries(A, rows, cols, sparse):
    """``A[rows[k], cols[k]]`` for all k, dense or csr."""
    if rows.size == 0:
        return np.zeros(0)
    if sparse:
        return np.asarray(A[rows, cols]).ravel().astype(float)
    return A[rows, cols]

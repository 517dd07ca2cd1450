"""The local controllers of a distributed design: one :class:`Subsystem`, or a table of many.

A :class:`Subsystem` is one local controller of :class:`fpd_control.DistributedFPD`: the nodes
it regulates (``own``), its actuators ``B``, its ideal controller covariance ``Gamma`` and,
optionally, the nodes it models as external observable variables. A network of 10**5-10**6
subsystems is better declared without a Python object per subsystem:
:class:`SubsystemTable` holds any number of them in flat arrays, built from a list of
:class:`Subsystem` or, vectorised, from a partition of the nodes
(:meth:`SubsystemTable.from_partition`, used by
:meth:`fpd_control.DistributedFPD.from_partition`).
"""

import dataclasses
import numbers

import numpy as np

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.linalg import (
    COND_LIMIT,
    checked_cholesky,
    freeze,
    ragged_arange,
    stacked_cholesky,
    symmetrize,
)
from ..numerics.validation import as_matrix, as_real_array, ndim_of, spd_inverse

__all__ = ["Subsystem", "SubsystemTable", "ragged_arange", "offsets"]


# ---------------------------------------------------------------------------------------------
# Index helpers


def offsets(sizes):
    """``[0, cumsum(sizes)]``: where each of consecutive pieces of these sizes starts.

    Examples
    --------
    >>> offsets([2, 0, 3]).tolist()
    [0, 2, 2, 5]
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def _as_index_array(x, name):
    """1-D array of integer node indices (ints, not floats or bools), without repeats."""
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
            raise FPDArgumentError(f"{name} must be integer node indices, got dtype {arr.dtype}")
    if arr.ndim != 1:
        raise FPDDimensionError(f"{name} must be 1-D, got shape {arr.shape}")
    arr = arr.astype(np.int64)
    if np.unique(arr).size != arr.size:
        values, counts = np.unique(arr, return_counts=True)
        raise FPDValueError(
            f"{name} must not repeat nodes, got {values[counts > 1].tolist()} more than once"
        )
    return arr


# ---------------------------------------------------------------------------------------------
# Subsystem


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

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §III-B (eqs 25-28: the subsystem's state, external variables and ideals).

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
        if ndim_of(B) == 1 and np.shape(B)[0] == own.size and own.size > 1:
            raise FPDDimensionError(
                f"B must be ({own.size}, m), got a 1-D array of shape {np.shape(B)}; "
                f"use np.reshape(B, (-1, 1)) for one input"
            )
        B = as_matrix(B, "B", (own.size, None))
        Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", B.shape[1])
        if external is not None:
            external = _as_index_array(external, "external")
            if external.size and external.min() < 0:
                raise FPDValueError(
                    f"external must hold non-negative node indices, got {external.min()}"
                )
            both = np.intersect1d(own, external)
            if both.size:
                raise FPDValueError(
                    f"external must not contain own nodes, got {both.tolist()} in both"
                )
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
# Many subsystems in flat arrays


@dataclasses.dataclass(frozen=True, eq=False)
class SubsystemTable:
    """Many subsystems in flat arrays: what :class:`~fpd_control.DistributedFPD` is built from.

    Subsystem ``i`` owns ``own_nodes[own_ptr[i]:own_ptr[i+1]]``; its ``B_i`` (n_i, m_i) is
    ``B_flat[B_ptr[i]:B_ptr[i+1]]`` in row-major order, its ``Gamma_i`` and ``inv(Gamma_i)``
    (m_i, m_i) likewise in ``Gamma_flat`` / ``Gamma_inv_flat`` from ``Gamma_ptr``. Subsystems
    with ``explicit[i]`` list their external nodes in
    ``external_nodes[external_ptr[i]:external_ptr[i+1]]`` (sorted); the others take the
    default of their distributed design (the graph neighbourhood).

    Build it with :meth:`from_subsystems` or :meth:`from_partition`; every array is read-only.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.distributed.subsystem import SubsystemTable
    >>> t = SubsystemTable.from_partition([0, 0, 1, 1, 1], B="broadcast", Gamma=0.1)
    >>> t.count, t.inputs.tolist(), t.subsystem(1).own.tolist()
    (2, [1, 1], [2, 3, 4])
    """

    own_ptr: np.ndarray
    own_nodes: np.ndarray
    inputs: np.ndarray
    B_ptr: np.ndarray
    B_flat: np.ndarray
    Gamma_ptr: np.ndarray
    Gamma_flat: np.ndarray
    Gamma_inv_flat: np.ndarray
    explicit: np.ndarray
    external_ptr: np.ndarray
    external_nodes: np.ndarray

    @property
    def count(self):
        """Number of subsystems."""
        return int(self.inputs.size)

    @property
    def n_own(self):
        """(count,) ndarray: number of own nodes of each subsystem."""
        return np.diff(self.own_ptr)

    def own(self, i):
        """Own nodes of subsystem ``i``."""
        return self.own_nodes[self.own_ptr[i] : self.own_ptr[i + 1]]

    def subsystem(self, i):
        """Subsystem ``i`` as a :class:`Subsystem` (built on request)."""
        n_i, m_i = int(self.own_ptr[i + 1] - self.own_ptr[i]), int(self.inputs[i])
        B = self.B_flat[self.B_ptr[i] : self.B_ptr[i + 1]].reshape(n_i, m_i)
        G = self.Gamma_flat[self.Gamma_ptr[i] : self.Gamma_ptr[i + 1]].reshape(m_i, m_i)
        ext = (
            self.external_nodes[self.external_ptr[i] : self.external_ptr[i + 1]]
            if self.explicit[i]
            else None
        )
        return Subsystem(self.own(i), B, G, external=ext)

    @classmethod
    def from_subsystems(cls, subsystems):
        """The table of a sequence of :class:`Subsystem` (validated when they were made)."""
        if isinstance(subsystems, Subsystem):
            subsystems = [subsystems]
        if isinstance(subsystems, SubsystemTable):
            return subsystems
        try:
            subsystems = list(subsystems)
        except Exception:  # noqa: BLE001 - any object that is not a sequence (a control system
            # raises OSError, an ndarray of objects ValueError)
            raise FPDArgumentError(
                f"subsystems must be a sequence of fpd.Subsystem, got {type(subsystems).__name__}"
            ) from None
        if not subsystems:
            raise FPDValueError("subsystems must contain at least one Subsystem, got none")
        for j, sub in enumerate(subsystems):
            if not isinstance(sub, Subsystem):
                raise FPDArgumentError(
                    f"subsystems[{j}] must be an fpd.Subsystem, got {type(sub).__name__}"
                )
        m = np.array([s.ninputs for s in subsystems], dtype=np.int64)
        n_own = np.array([s.own.size for s in subsystems], dtype=np.int64)
        explicit = np.array([s.external is not None for s in subsystems])
        ext = [s.external if s.external is not None else np.zeros(0, np.int64) for s in subsystems]
        table = cls(
            own_ptr=offsets(n_own),
            own_nodes=np.concatenate([s.own for s in subsystems]),
            inputs=m,
            B_ptr=offsets(n_own * m),
            B_flat=np.concatenate([s.B.ravel() for s in subsystems]),
            Gamma_ptr=offsets(m * m),
            Gamma_flat=np.concatenate([s.Gamma.ravel() for s in subsystems]),
            Gamma_inv_flat=np.concatenate([s._Gamma_inv.ravel() for s in subsystems]),
            explicit=explicit,
            external_ptr=offsets([e.size for e in ext]),
            external_nodes=np.concatenate(ext).astype(np.int64),
        )
        freeze(*(getattr(table, f.name) for f in dataclasses.fields(table)))
        return table

    @classmethod
    def from_partition(cls, labels, *, B="broadcast", Gamma=1.0):
        """Subsystems from a partition of the nodes, vectorised: no object per subsystem.

        Parameters
        ----------
        labels : (n,) array_like of int
            ``labels[j]`` is the subsystem (block) that owns node ``j``; blocks are numbered
            by their labels in increasing order (any non-negative integers; gaps are
            skipped); a negative label leaves the node to nobody (open loop).
        B : {'broadcast', 'node'} or array_like
            Actuators of every block: ``'broadcast'``, one input entering all its nodes
            (``B_i = [1, ..., 1]'``); ``'node'``, one input per node (``B_i = I``); an
            ``(b, m)`` array for blocks that all have ``b`` nodes; or a sequence (or
            ``(k, b, m)`` stack) of one array per block.
        Gamma : float, (m, m) array_like or (k, m, m) array_like
            Ideal controller covariance: a variance times the identity, one matrix for all
            blocks, or one per block (blocks with equal numbers of inputs for the first two).

        Returns
        -------
        SubsystemTable

        Raises
        ------
        FPDArgumentError, FPDDimensionError, FPDValueError
            Non-integer or empty labels, actuator or covariance stacks of the wrong shape,
            non-finite entries, a ``Gamma`` that is not symmetric positive definite (the
            message names the block).
        """
        lab = as_real_array(labels, "labels", "a 1-D array of integer block labels")
        if lab.ndim != 1 or lab.size == 0:
            raise FPDDimensionError(f"labels must be a non-empty 1-D array, got shape {lab.shape}")
        if (
            not np.all(np.isfinite(lab))
            or np.any(lab != np.round(lab))
            or np.asarray(labels).dtype == bool
        ):
            raise FPDArgumentError("labels must be integers (the block of each node)")
        lab = lab.astype(np.int64)
        nodes = np.flatnonzero(lab >= 0)
        if nodes.size == 0:
            raise FPDValueError(
                "labels must assign at least one node to a block, got none (all negative)"
            )
        order = nodes[np.argsort(lab[nodes], kind="stable")]
        blocks, n_own = np.unique(lab[order], return_counts=True)
        k = blocks.size
        B_flat, m = _block_actuators(B, n_own)
        G_flat, Ginv_flat = _block_covariances(Gamma, m)
        table = cls(
            own_ptr=offsets(n_own),
            own_nodes=order.astype(np.int64),
            inputs=m,
            B_ptr=offsets(n_own * m),
            B_flat=B_flat,
            Gamma_ptr=offsets(m * m),
            Gamma_flat=G_flat,
            Gamma_inv_flat=Ginv_flat,
            explicit=np.zeros(k, dtype=bool),
            external_ptr=np.zeros(k + 1, np.int64),
            external_nodes=np.zeros(0, np.int64),
        )
        freeze(*(getattr(table, f.name) for f in dataclasses.fields(table)))
        return table


def _ndim(x):
    try:
        return np.ndim(x)
    except (TypeError, ValueError):  # ragged
        return -1


def _block_actuators(B, n_own):
    """``B`` of :meth:`SubsystemTable.from_partition` -> (row-major entries, inputs)."""
    k = n_own.size
    if isinstance(B, str):
        if B == "broadcast":
            return np.ones(int(n_own.sum())), np.ones(k, dtype=np.int64)
        if B == "node":
            # I_{n_i} row-major: entry (p, q) at p n_i + q is 1 when p == q
            size = n_own * n_own
            t = ragged_arange(size)
            n_rep = np.repeat(n_own, size)
            return (t // n_rep == t % n_rep).astype(float), n_own.astype(np.int64)
        raise FPDArgumentError(f"B must be 'broadcast', 'node' or an array, got {B!r}")
    if isinstance(B, (list, tuple)) and len(B) == k and all(_ndim(Bi) == 2 for Bi in B):
        mats = [as_matrix(Bi, f"B[{i}]", (int(n_own[i]), None)) for i, Bi in enumerate(B)]
        return (
            np.concatenate([Bi.ravel() for Bi in mats]),
            np.array([Bi.shape[1] for Bi in mats], dtype=np.int64),
        )
    arr = as_real_array(B, "B", "'broadcast', 'node', a (b, m) array or one array per block")
    if arr.ndim == 3:
        if arr.shape[0] != k or np.any(n_own != arr.shape[1]):
            raise FPDDimensionError(
                f"B as a stack must be ({k}, b, m) for {k} blocks of b nodes, got shape "
                f"{arr.shape} (block sizes {np.unique(n_own).tolist()})"
            )
        if not np.all(np.isfinite(arr)):
            raise FPDValueError("B must be finite, got NaN or Inf entries")
        return arr.reshape(-1).copy(), np.full(k, arr.shape[2], dtype=np.int64)
    if arr.ndim == 1 and np.all(n_own == arr.size):
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise FPDDimensionError(
            f"B must be a (b, m) array, a (k, b, m) stack, 'broadcast' "
            f"or 'node', got shape {arr.shape}"
        )
    if np.any(n_own != arr.shape[0]):
        raise FPDDimensionError(
            f"B of shape {arr.shape} fits blocks of {arr.shape[0]} nodes, but the partition "
            f"has blocks of {np.unique(n_own).tolist()} nodes; give one B per block"
        )
    if not np.all(np.isfinite(arr)):
        raise FPDValueError("B must be finite, got NaN or Inf entries")
    return np.tile(arr.ravel(), k), np.full(k, arr.shape[1], dtype=np.int64)


def _block_covariances(Gamma, m):
    """``Gamma`` of :meth:`SubsystemTable.from_partition` -> (entries, inverse entries)."""
    k = m.size
    if isinstance(Gamma, (bool, np.bool_)):
        raise FPDArgumentError(f"Gamma must be a positive variance or SPD matrices, got {Gamma!r}")
    if isinstance(Gamma, numbers.Real):
        g = float(Gamma)
        if not (np.isfinite(g) and g > 0):
            raise FPDValueError(f"Gamma must be a positive variance, got {g}")
        # per distinct input count, the matrices as spd_inverse validates and inverts them, so
        # that a partition and the list of its Subsystem objects give identical designs
        G_flat, Ginv_flat = np.empty(int((m * m).sum())), np.empty(int((m * m).sum()))
        ptr = offsets(m * m)
        for mi in np.unique(m):
            G, Ginv = spd_inverse(g * np.eye(int(mi)), "Gamma", int(mi))
            at = np.flatnonzero(m == mi)
            idx = ptr[at][:, None] + np.arange(int(mi) ** 2)
            G_flat[idx], Ginv_flat[idx] = G.ravel(), Ginv.ravel()
        return G_flat, Ginv_flat
    arr = as_real_array(Gamma, "Gamma", "a variance or SPD matrices")
    if arr.ndim == 2:
        if np.any(m != arr.shape[0]):
            raise FPDDimensionError(
                f"Gamma of shape {arr.shape} fits blocks of {arr.shape[0]} inputs, but the "
                f"blocks have {np.unique(m).tolist()} inputs; give one Gamma per block"
            )
        G, Ginv = spd_inverse(arr, "Gamma", int(m[0]))
        return np.tile(G.ravel(), k), np.tile(Ginv.ravel(), k)
    if arr.ndim == 3:
        if arr.shape[0] != k or np.any(m != arr.shape[1]) or arr.shape[1] != arr.shape[2]:
            raise FPDDimensionError(f"Gamma as a stack must be ({k}, m, m), got shape {arr.shape}")
        return _stack_spd_inverse(arr, "Gamma")
    raise FPDDimensionError(
        f"Gamma must be a scalar, an (m, m) matrix or a (k, m, m) stack, got shape {arr.shape}"
    )


def _stack_spd_inverse(S, name):
    """Validated SPD stack (k, m, m) -> (entries, inverse entries); names the first bad one.

    Every block passes the checks of :func:`~fpd_control.numerics.validation.spd_inverse` (symmetric
    to a relative 1e-10, positive definite, condition number at most ``COND_LIMIT``, a finite
    inverse), so that a partition and the list of its Subsystem objects accept the same
    covariances; entries near the float maximum or minimum neither overflow nor pass as Inf.
    """
    if not np.all(np.isfinite(S)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    # the asymmetry relative to each block, on the block scaled by its largest entry (whose
    # sums cannot overflow)
    amax = np.maximum(np.abs(S).max(axis=(1, 2)), np.finfo(float).tiny)[:, None, None]
    Sn = S / amax
    asym = np.abs(Sn - np.swapaxes(Sn, 1, 2)).sum(axis=(1, 2))
    bad = np.flatnonzero(asym > 1e-10 * np.abs(Sn).sum(axis=(1, 2)))
    if bad.size:
        raise FPDValueError(f"{name}[{int(bad[0])}] must be symmetric")
    with np.errstate(over="ignore"):
        S = symmetrize(S)
    L = stacked_cholesky(
        S,
        lambda j, lam: f"{name}[{j}] must be positive definite, got smallest eigenvalue {lam:.3g}",
    )
    eye = np.broadcast_to(np.eye(S.shape[1]), S.shape)
    with np.errstate(over="ignore", invalid="ignore"):
        Linv = np.linalg.solve(L, eye)
        inv = symmetrize(np.swapaxes(Linv, 1, 2) @ Linv)
        # the 1-norm condition number bounds LAPACK's estimate of it (pocon, which
        # spd_inverse uses) from above; only blocks near the limit (a margin of 16 for the
        # rounding of the computed inverse) need that estimate for the same verdict
        cond = np.abs(Sn).sum(axis=1).max(axis=1) * (
            np.abs(inv).sum(axis=1).max(axis=1) * amax[:, 0, 0]
        )
    for j in np.flatnonzero(~(cond <= COND_LIMIT / 16)):
        checked_cholesky(S[j], f"{name}[{int(j)}]")  # raises the condition-number message
    bad = np.flatnonzero(~np.isfinite(inv).all(axis=(1, 2)))
    if bad.size:
        raise FPDValueError(
            f"{name}[{int(bad[0])}] is too close to singular: its inverse overflows"
        )
    return S.reshape(-1).copy(), inv.reshape(-1)

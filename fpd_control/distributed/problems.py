"""The local design problems of a distributed design (paper §III-B, eqs 25-28).

Subsystem ``i`` designs its controller on its window ``W_i = own_i ∪ ext_i``
(:class:`~fpd_control.distributed.layout.WindowLayout`) from the local problem
``(A_i, B_i, Q_i, R_i)``:

- ``A_i``, the window model (eq 26): exact own rows ``A[own_i, W_i]``, external rows that the
  messages improve round after round (they live in a flat vector of all window models);
- ``B_i``, the actuators on the own rows, zero on the external rows;
- ``Q_i = blockdiag(inv(Sigma[own_i, own_i]), w inv(Sigma[ext_i, ext_i]))`` and
  ``R_i = inv(Gamma_i)``, the local ideal (eq 27 with the weight ``w`` of the external nodes).

:class:`LocalProblems` holds what does not change between rounds: the layout, the ideals of
every stacked group and where each subsystem sits in its group. :func:`warn_dropped_couplings`
says when a window misses a coupling of ``A``.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (25)-(28).
"""

import dataclasses
import warnings

import numpy as np

from ..numerics.linalg import stacked_cholesky, symmetrize
from .layout import WindowLayout

__all__ = ["LocalProblems", "warn_dropped_couplings"]


@dataclasses.dataclass(frozen=True, eq=False)
class LocalProblems:
    """The windows and local ideals of every subsystem: the fixed part of each round.

    Attributes
    ----------
    layout : WindowLayout
        Windows, flat storage of the window models, stacked groups, message operator.
    ideals : tuple of (Q, R)
        Per group of ``layout.groups``: the stacks ``Q (N, s, s)`` (read-only) and
        ``R (N, m, m)`` of its subsystems' local ideals (eq 27).
    where : (count, 2) ndarray of int
        ``where[i] = (group, position in the group)`` of subsystem ``i``.
    Gamma_ptr : (count + 1,) ndarray of int
        Offsets of each subsystem's controller covariance (m_i, m_i) in a flat vector.
    """

    layout: WindowLayout
    ideals: tuple
    where: np.ndarray
    Gamma_ptr: np.ndarray

    @classmethod
    def build(cls, layout, table, Sigma, external_weight):
        """The local problems of ``table``'s subsystems on ``layout``.

        Parameters
        ----------
        layout : WindowLayout
        table : SubsystemTable
        Sigma : NodeCovariance
            The ideal state covariance.
        external_weight : float
            Weight ``w >= 0`` of the external nodes in each local ideal.

        Raises
        ------
        FPDValueError
            A block ``Sigma[own_i, own_i]`` or ``Sigma[ext_i, ext_i]`` is not positive
            definite (the message names the subsystem).
        """
        ideals = tuple(
            _local_ideal(layout, table, grp, Sigma, external_weight) for grp in layout.groups
        )
        where = np.empty((table.count, 2), dtype=np.int64)
        for g, grp in enumerate(layout.groups):
            where[grp.subsystems, 0] = g
            where[grp.subsystems, 1] = np.arange(grp.subsystems.size)
        return cls(layout=layout, ideals=ideals, where=where, Gamma_ptr=table.Gamma_ptr)

    def problem(self, i, models):
        """``(A_i, B_i, Q_i, R_i)`` of subsystem ``i`` (eqs 26-27), ``A_i`` taken from the flat
        vector ``models`` of all window models (views: copy them before changing them)."""
        g, k = self.where[i]
        grp = self.layout.groups[g]
        s = grp.size
        Q, R = self.ideals[g]
        return models[grp.model_index[k]].reshape(s, s), grp.B[k], Q[k], R[k]


def _local_ideal(layout, table, grp, Sigma, w):
    """``Q_i = blockdiag(inv(Sigma[own, own]), w inv(Sigma[ext, ext]))`` and
    ``R_i = inv(Gamma_i)`` for the stack of one group (eq 27 with the weight ``w``)."""
    L, t = layout, table
    J, s, no, m = grp.subsystems, grp.size, grp.n_own, grp.inputs
    nodes = L.window_nodes[L.window_ptr[J][:, None] + np.arange(s)]  # (N, s)
    Q = np.zeros((J.size, s, s))
    if Sigma.kind == "diag":
        prec = 1.0 / Sigma.diagonal[nodes]
        prec[:, no:] *= w
        Q[:, np.arange(s), np.arange(s)] = prec
    else:
        Q[:, :no, :no] = _stack_inverse(Sigma, nodes[:, :no], J, "own")
        if w > 0 and s > no:
            Q[:, no:, no:] = w * _stack_inverse(Sigma, nodes[:, no:], J, "external")
    R = t.Gamma_inv_flat[t.Gamma_ptr[J][:, None] + np.arange(m * m)].reshape(-1, m, m)
    Q.flags.writeable = False
    return Q, R


def _stack_inverse(Sigma, nodes, J, which):
    """Inverses of the blocks ``Sigma[nodes[k], nodes[k]]`` (SPD, named on failure)."""
    blocks = Sigma.blocks(nodes)
    L = stacked_cholesky(
        blocks,
        lambda k, lam: (
            f"Sigma[{which}, {which}] of subsystem {int(J[k])} must be positive definite, "
            f"got smallest eigenvalue {lam:.3g}"
        ),
    )
    eye = np.broadcast_to(np.eye(nodes.shape[1]), blocks.shape)
    Linv = np.linalg.solve(L, eye)
    return symmetrize(np.swapaxes(Linv, 1, 2) @ Linv)


def warn_dropped_couplings(layout, A, stacklevel):
    """Warn (``UserWarning``) when ``A`` couples own nodes to nodes outside their windows:
    those couplings are missing from the local models (the message names the subsystems
    and the nodes). ``stacklevel`` is the caller's own: the warning names its caller's
    caller at 2."""
    count, examples = layout.dropped_couplings(A)
    if not count:
        return
    parts = [f"subsystem {j}: own node {node} to nodes {outside}" for j, node, outside in examples]
    more = f" (and {count - len(examples)} more own nodes)" if count > len(examples) else ""
    warnings.warn(
        "A couples own nodes to nodes outside their windows, and these "
        "couplings are missing from the local models: "
        + "; ".join(parts)
        + more
        + ". Increase halo or list the nodes in "
        "Subsystem(external=...).",
        UserWarning,
        stacklevel=stacklevel + 1,
    )

"""Covariances of network nodes without dense n x n arrays.

:class:`NodeCovariance` holds a covariance of ``n`` nodes given as a variance for all nodes,
per-node variances, a dense matrix, or a ``scipy.sparse`` matrix (block diagonal up to a
permutation: its correlated groups are the connected components of its graph). It answers
what a network design needs - entries, inverse, Cholesky factor, log-determinant - in
O(n) work for diagonal covariances and in dense work per correlated group otherwise.
"""

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph

from ..errors import FPDValueError, SizeLimitError
from .linalg import COND_LIMIT, stacked_cholesky
from .validation import as_node_covariance

__all__ = ["NodeCovariance"]

#: Largest correlated group of a sparse covariance (a connected component of its graph),
#: factorised densely.
MAX_GROUP = 4000


class NodeCovariance:
    """A validated covariance of ``n`` nodes (see the module docstring).

    Parameters
    ----------
    C : float, (n,) array_like, (n, n) array_like or scipy.sparse matrix
        Variance of every node, per-node variances, or a full symmetric positive definite
        matrix (dense or sparse).
    name : str
        The argument's name, used in messages.
    n : int
        Number of nodes.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        As :func:`fpd_control.numerics.validation.as_node_covariance`; also a sparse matrix whose
        correlated group is not positive definite or numerically singular (the message names
        a node of it), or has more than :data:`MAX_GROUP` nodes.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> C = NodeCovariance(scipy.sparse.identity(4) * 2.0, "Sigma", 4)
    >>> C.kind, bool(np.isclose(C.logdet(), 4 * np.log(2.0)))
    ('diag', True)
    >>> S = scipy.sparse.block_diag([[[2.0, 1.0], [1.0, 2.0]], [[3.0]]]).tocsr()
    >>> C = NodeCovariance(S, "Sigma", 3)
    >>> bool(np.allclose(C.inverse().toarray(), np.linalg.inv(S.toarray())))
    True
    """

    def __init__(self, C, name, n):
        self.name, self.n = name, int(n)
        kind, value = as_node_covariance(C, name, n, spd=True, keep_sparse=True)
        if kind == "sparse":
            offdiag = value - scipy.sparse.diags(value.diagonal())
            offdiag.eliminate_zeros()
            if offdiag.nnz == 0:
                kind, value = "diag", value.diagonal().copy()
                bad = ~(np.isfinite(value) & (value > 0))
                if bad.any():
                    k = int(np.flatnonzero(bad)[0])
                    raise FPDValueError(
                        f"{name} must have positive variances, got {value[k]:.3g} at node {k}"
                    )
                if value.min() < np.finfo(float).tiny or value.max() / value.min() > COND_LIMIT:
                    raise FPDValueError(
                        f"{name} is numerically singular: condition number "
                        f"{value.max() / value.min():.3g} exceeds 1/eps = {COND_LIMIT:.2g}"
                    )
        self.kind, self._value = kind, value
        if kind == "sparse":
            self._groups()

    # -- structure ----------------------------------------------------------------------------

    def _groups(self):
        """Connected components of a sparse covariance, each factorised densely."""
        S = self._value
        ncomp, label = scipy.sparse.csgraph.connected_components(S, directed=False)
        order = np.argsort(label, kind="stable")
        sizes = np.bincount(label, minlength=ncomp)
        if sizes.max() > MAX_GROUP:
            big = int(np.argmax(sizes))
            raise SizeLimitError(
                f"{self.name} correlates {int(sizes.max())} nodes (e.g. node "
                f"{int(order[np.searchsorted(label[order], big)])}) in one group; at most "
                f"{MAX_GROUP} are factorised densely: use a block-diagonal covariance with "
                "smaller blocks",
                nbytes=int(sizes.max()) ** 2 * 8,
                limit=MAX_GROUP**2 * 8,
            )
        ptr = np.concatenate([[0], np.cumsum(sizes)])
        self._perm, self._ptr = order, ptr
        chol, logdet, inv_rows, inv_cols, inv_vals = [], 0.0, [], [], []
        fac_rows, fac_cols, fac_vals = [], [], []
        for size in np.unique(sizes):  # groups of equal size, batched
            comps = np.flatnonzero(sizes == size)
            idx = order[ptr[comps][:, None] + np.arange(size)]  # (g, size)
            blocks = np.asarray(
                S[idx.reshape(-1).repeat(size), np.tile(idx, size).reshape(-1)]
            ).reshape(-1, size, size)
            L = stacked_cholesky(
                blocks,
                lambda g, lam, idx=idx: (
                    f"{self.name} must be positive definite, got smallest eigenvalue {lam:.3g} "
                    f"in the block of node {int(idx[g, 0])}"
                ),
            )
            d = np.diagonal(L, axis1=1, axis2=2)
            eye = np.broadcast_to(np.eye(size), blocks.shape)
            # 1-norm condition number ||S|| ||inv(S)|| of each block, as pocon estimates it
            # for a dense covariance (the ratio of the factor's diagonal can be 1 for a
            # numerically singular block, e.g. L L' with L = I - 1e4 * (subdiagonal)); on
            # blocks scaled to a unit diagonal maximum, so that the norms cannot overflow
            # (an inverse beyond the float range gives cond = inf)
            s = np.max(np.abs(np.diagonal(blocks, axis1=1, axis2=2)), axis=1)[:, None, None]
            with np.errstate(all="ignore"):
                Linv = np.linalg.solve(L, eye)
                inv = np.swapaxes(Linv, 1, 2) @ Linv
                cond = np.abs(blocks / s).sum(axis=1).max(axis=1) * np.abs(inv * s).sum(axis=1).max(
                    axis=1
                )
            if not np.all(cond <= COND_LIMIT):
                g = int(np.argmax(np.nan_to_num(cond, nan=np.inf)))
                raise FPDValueError(
                    f"{self.name} is numerically singular: condition number about "
                    f"{cond[g]:.3g} in the block of node {int(idx[g, 0])} exceeds 1/eps"
                )
            logdet += 2.0 * np.log(d).sum()
            r = np.repeat(idx, size, axis=1).reshape(-1)
            c = np.tile(idx, (1, size)).reshape(-1)
            inv_rows.append(r), inv_cols.append(c), inv_vals.append(inv.reshape(-1))
            fac_rows.append(r), fac_cols.append(c), fac_vals.append(L.reshape(-1))
            chol.append(size)
        n = self.n
        self._logdet = float(logdet)
        self._inverse = scipy.sparse.csr_matrix(
            (np.concatenate(inv_vals), (np.concatenate(inv_rows), np.concatenate(inv_cols))),
            shape=(n, n),
        )
        self._inverse = (self._inverse + self._inverse.T) / 2
        self._factor = scipy.sparse.csr_matrix(
            (np.concatenate(fac_vals), (np.concatenate(fac_rows), np.concatenate(fac_cols))),
            shape=(n, n),
        )
        self._factor.eliminate_zeros()

    # -- what designs need --------------------------------------------------------------------

    @property
    def diagonal(self):
        """(n,) ndarray of the variances."""
        if self.kind == "diag":
            return self._value
        return np.asarray(self._value.diagonal()).copy()

    def entries(self, rows, cols):
        """``C[rows[k], cols[k]]`` for index arrays of equal shape."""
        if self.kind == "diag":
            return np.where(rows == cols, self._value[rows], 0.0)
        if self.kind == "dense":
            return self._value[rows, cols]
        return np.asarray(self._value[rows.reshape(-1), cols.reshape(-1)]).reshape(rows.shape)

    def blocks(self, nodes):
        """Stacked sub-covariances ``C[nodes[g], nodes[g]]`` for ``nodes`` of shape (G, k)."""
        G, k = nodes.shape
        rows = np.repeat(nodes, k, axis=1).reshape(G, k, k)
        cols = np.tile(nodes, (1, k)).reshape(G, k, k)
        return self.entries(rows, cols)

    def logdet(self):
        """``ln |C|``."""
        if self.kind == "diag":
            return float(np.log(self._value).sum())
        if self.kind == "dense":
            L = scipy.linalg.cholesky(self._value, lower=True)
            return float(2.0 * np.log(np.diag(L)).sum())
        return self._logdet

    def inverse(self):
        """``inv(C)`` as a sparse matrix (dense ndarray for a dense covariance)."""
        if self.kind == "diag":
            return scipy.sparse.diags(1.0 / self._value).tocsr()
        if self.kind == "dense":
            return np.linalg.inv(self._value)
        return self._inverse

    def factor(self):
        """A factor ``F`` with ``F F' = C`` (sparse lower triangular up to the grouping)."""
        if self.kind == "diag":
            return scipy.sparse.diags(np.sqrt(self._value)).tocsr()
        if self.kind == "dense":
            return np.linalg.cholesky(self._value)
        return self._factor

    def matrix(self):
        """``C`` as a sparse matrix (dense ndarray for a dense covariance)."""
        if self.kind == "diag":
            return scipy.sparse.diags(self._value).tocsr()
        return self._value

    def toarray(self):
        """``C`` as a dense (n, n) array."""
        if self.kind == "diag":
            return np.diag(self._value)
        if self.kind == "dense":
            return self._value.copy()
        return self._value.toarray()

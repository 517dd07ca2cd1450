"""Test networks beyond the ring: grids and random graphs with hubs, with logistic node dynamics.

The distributed design is meant for any sparse network. These generators make the ones the
package is tested and benchmarked on, reproducibly (every random one takes ``rng``):

- :func:`grid_graph`: a 2-D lattice with 4-neighbour coupling (periodic: a torus);
- :func:`random_geometric_graph`: nodes in the unit square joined within a radius (degrees
  vary, as in spatial infrastructure such as power grids);
- :func:`scale_free_graph`: Barabasi-Albert preferential attachment (hubs of degree
  ~ sqrt(n), as in communication and transport networks);
- :func:`coupled_map_network`: the linearised coupled logistic map on any such graph,
  ``x_j' = alpha_j ((1 - eps) x_j + eps mean_{k ~ j} x_k)`` with ``alpha_j = 2 - a_j``.

Each graph is returned as a symmetric ``scipy.sparse`` adjacency matrix (CSR, ones, no
diagonal), connected (the random ones keep their largest connected component).
"""

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial

from ..errors import FPDDimensionError, FPDValueError
from ..numerics.validation import as_int, as_real_array, as_rng

__all__ = ["grid_graph", "random_geometric_graph", "scale_free_graph", "coupled_map_network"]


def _symmetric_adjacency(rows, cols, n):
    adj = scipy.sparse.csr_matrix(
        (np.ones(2 * len(rows)), (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n)
    )
    adj.sum_duplicates()
    adj.data[:] = 1.0
    adj.setdiag(0)
    adj.eliminate_zeros()
    return adj


def _largest_component(adj):
    ncomp, label = scipy.sparse.csgraph.connected_components(adj, directed=False)
    if ncomp == 1:
        return adj
    keep = np.flatnonzero(label == np.argmax(np.bincount(label)))
    return adj[keep][:, keep].tocsr()


def grid_graph(rows, cols, *, periodic=True):
    """A 2-D lattice of ``rows x cols`` nodes, each joined to its 4 neighbours.

    Node ``(r, c)`` is ``r * cols + c``. With ``periodic`` the lattice wraps around (a torus,
    the 2-D counterpart of the ring).

    Parameters
    ----------
    rows, cols : int
        Number of rows and columns of the lattice (at least 1 each).
    periodic : bool, default True
        Join the last row to the first and the last column to the first (a torus). Without
        it the nodes on the border have fewer neighbours.

    Returns
    -------
    (rows * cols, rows * cols) scipy.sparse.csr_matrix
        The symmetric adjacency matrix (ones, no diagonal). On a torus every node has degree
        4 when both sides have at least 3 nodes (a side of 1 or 2 nodes joins fewer distinct
        neighbours).

    Raises
    ------
    FPDArgumentError
        ``rows`` or ``cols`` not an integer.
    FPDValueError
        ``rows`` or ``cols`` below 1.

    Examples
    --------
    >>> from fpd_control.lattice.networks import grid_graph
    >>> adj = grid_graph(4, 5)
    >>> adj.shape, int(adj.sum(axis=1).min()), int(adj.sum(axis=1).max())
    ((20, 20), 4, 4)
    """
    rows = as_int(rows, "rows", minimum=1)
    cols = as_int(cols, "cols", minimum=1)
    idx = np.arange(rows * cols).reshape(rows, cols)
    if periodic:
        right, down = np.roll(idx, -1, axis=1), np.roll(idx, -1, axis=0)
        r = np.r_[idx.ravel(), idx.ravel()]
        c = np.r_[right.ravel(), down.ravel()]
    else:
        r = np.r_[idx[:, :-1].ravel(), idx[:-1, :].ravel()]
        c = np.r_[idx[:, 1:].ravel(), idx[1:, :].ravel()]
    return _symmetric_adjacency(r, c, rows * cols)


def random_geometric_graph(n, degree=6.0, *, rng=None):
    """Nodes uniform in the unit square, joined when closer than the radius giving ``degree``.

    The radius is ``sqrt(degree / (pi n))`` (mean degree ``degree`` away from the border);
    the largest connected component is returned (a little fewer than ``n`` nodes).

    Parameters
    ----------
    n : int
        Number of nodes drawn (at least 2).
    degree : float, default 6.0
        The mean degree the radius is chosen for (away from the border, where nodes have
        fewer neighbours).
    rng : None, int or numpy.random.Generator, optional
        Random source of the positions (never the global RNG).

    Returns
    -------
    (k, k) scipy.sparse.csr_matrix
        The symmetric adjacency matrix (ones, no diagonal) of the largest connected
        component, ``k <= n`` nodes in the order they were drawn.

    Raises
    ------
    FPDArgumentError
        ``n`` not an integer, or ``rng`` not ``None``, an int or a Generator.
    FPDValueError
        ``n`` below 2.

    Examples
    --------
    >>> from fpd_control.lattice.networks import random_geometric_graph
    >>> adj = random_geometric_graph(2000, 8, rng=0)
    >>> bool(1900 < adj.shape[0] <= 2000 and 6 < adj.sum() / adj.shape[0] < 9)
    True
    """
    n = as_int(n, "n", minimum=2)
    gen = as_rng(rng)
    X = gen.uniform(size=(n, 2))
    radius = np.sqrt(float(degree) / (np.pi * n))
    pairs = scipy.spatial.cKDTree(X).query_pairs(radius, output_type="ndarray")
    return _largest_component(_symmetric_adjacency(pairs[:, 0], pairs[:, 1], n))


def scale_free_graph(n, m=2, *, rng=None):
    """A Barabasi-Albert graph of ``n`` nodes grown by preferential attachment.

    Each new node joins ``m`` distinct existing ones, chosen with probability proportional to
    their degree, starting from a star seed (node ``m`` joined to nodes ``0 .. m - 1``).

    Parameters
    ----------
    n : int
        Number of nodes (at least 2).
    m : int, default 2
        Edges added with each new node (``1 .. n - 1``), so that every node after the seed
        has degree at least ``m``.
    rng : None, int or numpy.random.Generator, optional
        Random source of the attachments (never the global RNG).

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix
        The symmetric adjacency matrix (ones, no diagonal); connected.

    Raises
    ------
    FPDArgumentError
        ``n`` or ``m`` not an integer, or ``rng`` not ``None``, an int or a Generator.
    FPDValueError
        ``n`` below 2, or ``m`` outside ``1 .. n - 1``.

    Examples
    --------
    >>> from fpd_control.lattice.networks import scale_free_graph
    >>> adj = scale_free_graph(5000, 2, rng=0)
    >>> deg = adj.sum(axis=1)
    >>> bool(adj.shape == (5000, 5000) and deg.min() >= 2 and deg.max() > 50)
    True
    """
    n = as_int(n, "n", minimum=2)
    m = as_int(m, "m", minimum=1, maximum=n - 1)
    gen = as_rng(rng)
    # endpoints of all edges so far: a node appears once per unit of degree
    ends = np.empty(2 * m * n, dtype=np.int64)
    rows, cols = [], []
    # seed: node m joined to nodes 0..m-1
    first = np.arange(m)
    rows.append(np.full(m, m))
    cols.append(first)
    ends[: 2 * m] = np.r_[first, np.full(m, m)]
    count = 2 * m
    for v in range(m + 1, n):
        targets = set()
        while len(targets) < m:
            targets.update(ends[gen.integers(0, count, size=m - len(targets))].tolist())
        t = np.fromiter(targets, dtype=np.int64, count=m)
        rows.append(np.full(m, v))
        cols.append(t)
        ends[count : count + 2 * m] = np.r_[t, np.full(m, v)]
        count += 2 * m
    return _symmetric_adjacency(np.concatenate(rows), np.concatenate(cols), n)


def coupled_map_network(adjacency, a, eps=0.33):
    """The linearised coupled logistic map on a graph: ``A = diag(alpha) ((1 - eps) I + eps W)``.

    ``W = D^-1 adjacency`` averages over the neighbours (``D`` the degrees), and
    ``alpha_j = 2 - a_j``: for a homogeneous ``a`` this is the Jacobian of
    ``z_j' = f((1 - eps) z_j + eps mean_{k ~ j} z_k)``, ``f(z) = a z (1 - z)``, at its
    homogeneous fixed point ``z* = 1 - 1/a`` (on the ring with ``eps = 2 eps_ring`` it is
    :func:`fpd_control.cml_jacobian`). With per-node ``a_j`` it is a linear network with
    heterogeneous node gains (an approximation of the heterogeneous lattice, whose fixed point
    is not homogeneous).

    Parameters
    ----------
    adjacency : (n, n) scipy.sparse matrix
        Symmetric adjacency of a graph without isolated nodes.
    a : float or (n,) array_like
        Logistic parameter(s); chaotic for ``3.57 < a <= 4``.
    eps : float
        Coupling strength in [0, 1].

    Returns
    -------
    A : (n, n) scipy.sparse.csr_matrix
        The network matrix of ``x' = A x + B u + w`` in deviation coordinates.

    Raises
    ------
    FPDArgumentError
        ``a`` not real numbers.
    FPDDimensionError
        ``adjacency`` not square.
    FPDValueError
        A node without neighbours, or ``eps`` outside [0, 1].

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> from fpd_control.lattice.networks import coupled_map_network, grid_graph
    >>> A = coupled_map_network(grid_graph(3, 4), 3.9, 0.4)
    >>> bool(np.allclose(A.sum(axis=1), 2 - 3.9))          # rows of a convex combination
    True
    """
    adj = scipy.sparse.csr_matrix(adjacency, dtype=float)
    n = adj.shape[0]
    if adj.shape != (n, n):
        raise FPDDimensionError(f"adjacency must be square, got {adj.shape}")
    deg = np.asarray(adj.sum(axis=1)).ravel()
    if np.any(deg <= 0):
        raise FPDValueError(f"adjacency has isolated nodes (e.g. node {int(np.argmin(deg))})")
    alpha = 2.0 - np.broadcast_to(as_real_array(a, "a", "a real number or one per node"), (n,))
    eps = float(eps)
    if not 0.0 <= eps <= 1.0:
        raise FPDValueError(f"eps must be in [0, 1], got {eps}")
    W = scipy.sparse.diags(1.0 / deg) @ adj
    return (scipy.sparse.diags(alpha) @ ((1.0 - eps) * scipy.sparse.identity(n) + eps * W)).tocsr()

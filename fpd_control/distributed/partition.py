"""Splitting a network into connected blocks: the subsystems of a distributed design.

:func:`partition` returns one label per node, for :meth:`fpd_control.DistributedFPD.from_partition`.
The default method needs nothing beyond numpy and scipy: blocks grown by breadth-first search
from seeds taken in the order of a breadth-first sweep of the graph. ``method='metis'`` uses
METIS (the field's standard graph partitioner) through the optional ``pymetis`` package
(``pip install "fpd_control[partition]"``).
"""

import collections
import warnings

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, FPDWarning
from ..numerics.validation import as_int, as_matrix, as_sparse_matrix, check_option
from .layout import graph_adjacency

__all__ = ["partition"]

METHODS = ("auto", "bfs", "metis")
#: The imbalance METIS allows by default (k-way partitioning, ``ufactor = 30``): a block of a
#: connected component of ``n_c`` nodes in ``k`` parts may have up to ``1.03 n_c / k`` nodes.
METIS_IMBALANCE = 1.03


def partition(A, n_parts=None, *, block_size=None, method="auto"):
    """Split the graph of ``A`` into connected blocks; one block label per node.

    Parameters
    ----------
    A : (n, n) array_like or scipy.sparse matrix
        The network: its off-diagonal nonzeros, read as undirected edges, are the graph.
    n_parts : int, optional
        Number of blocks wanted (``block_size = ceil(n / n_parts)``).
    block_size : int, optional
        Largest number of nodes of a block. Give exactly one of ``n_parts``, ``block_size``.
    method : {'auto', 'bfs', 'metis'}
        ``'bfs'``: blocks grown by breadth-first search (no dependency). ``'metis'``: METIS
        k-way partitioning into contiguous parts by ``pymetis`` (an optional extra), of each
        connected component of the graph on its own (see Notes; a part that is still
        disconnected is split into its connected pieces). ``'auto'``: ``'bfs'``.

    Returns
    -------
    labels : (n,) ndarray of int
        ``labels[j]`` is the block of node ``j``, numbered ``0, 1, ...`` in the order of each
        block's smallest node. Every block is connected in the graph of ``A``; with
        ``'bfs'`` it has at most ``block_size`` nodes (a few blocks are smaller where the
        growth is boxed in by blocks already made). METIS balances the parts of each
        component to about 3 % around its size over its number of parts instead.

    Raises
    ------
    FPDArgumentError
        Neither or both of ``n_parts``, ``block_size``; ``method='metis'`` without
        ``pymetis`` installed.
    FPDDimensionError
        ``A`` not square.
    FPDValueError
        METIS failed on a connected component (the message names it and METIS's reason).

    Warns
    -----
    FPDWarning
        ``method='metis'`` made a block larger than the balance METIS promises
        (:data:`METIS_IMBALANCE` times the requested size, rounded up to whole nodes), as it
        does on graphs that cannot be cut into contiguous parts that small (stars, or nearly
        as many parts as nodes); the message gives the largest block and the requested size.
        ``method='bfs'`` keeps every block within ``block_size``.

    Notes
    -----
    ``'bfs'``: the nodes are visited in breadth-first order of the whole graph (component by
    component); each node not yet in a block seeds a new block, grown breadth-first over
    nodes not yet in a block until it has ``block_size`` nodes or no free neighbour is left;
    then blocks of fewer than ``block_size / 2`` nodes are merged into their smallest
    neighbouring block where the union has at most ``block_size`` nodes. O(n + edges) work
    (Python loops over nodes and blocks: about 2 s for 10**6 nodes).

    ``'metis'``: METIS cannot partition a disconnected graph into contiguous parts (it fails,
    or returns parts far from the requested size). Each connected component of ``n_c`` nodes
    is therefore partitioned on its own, into ``ceil(n_c / block_size)`` parts or, with
    ``n_parts``, its share ``ceil(n_c n_parts / n)``: a connected graph gets exactly
    ``n_parts`` parts; a disconnected one gets at least one per component, so possibly more
    than ``n_parts``, rather than parts larger than ``n / n_parts``.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(10, a=3.9, eps=0.33, sparse=True)     # a ring of 10 nodes
    >>> labels = fpd.partition(A, block_size=3)    # node 5 is boxed in by full blocks
    >>> labels.tolist()
    [0, 0, 1, 1, 1, 2, 3, 3, 3, 0]
    >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=0.1)
    >>> dist.window(0).tolist()                    # block 0 owns nodes 0, 1, 9
    [0, 1, 9, 2, 8]
    """
    check_option(method, "method", METHODS)
    if scipy.sparse.issparse(A):
        A = as_sparse_matrix(A, "A")
    else:
        A = as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    n = A.shape[0]
    if (n_parts is None) == (block_size is None):
        raise FPDArgumentError("give exactly one of n_parts and block_size")
    if n_parts is not None:
        n_parts = as_int(
            n_parts,
            "n_parts",
            minimum=1,
            maximum=n,
            expected=f"an integer in 1..{n} (number of blocks)",
        )
        block_size = -(-n // n_parts)
    block_size = as_int(
        block_size, "block_size", minimum=1, expected="a positive integer (nodes per block)"
    )
    adj = graph_adjacency(A)
    if method == "metis":
        labels = _metis_blocks(adj, n_parts, block_size)
    else:
        labels = _bfs_blocks(adj, block_size)
    return _renumber(labels)


def _bfs_blocks(adj, size):
    n = adj.shape[0]
    indptr, indices = adj.indptr, adj.indices
    label = np.full(n, -1, dtype=np.int64)
    # seeds in breadth-first order of the whole graph, component by component
    ncomp, comp = scipy.sparse.csgraph.connected_components(adj, directed=False)
    first = np.full(ncomp, n)
    np.minimum.at(first, comp, np.arange(n))
    order = np.concatenate(
        [
            scipy.sparse.csgraph.breadth_first_order(
                adj, int(s), directed=False, return_predecessors=False
            )
            for s in np.sort(first)
        ]
    )
    label_list = label.tolist()
    ip, ind = indptr.tolist(), indices.tolist()
    block = 0
    for seed in order.tolist():
        if label_list[seed] >= 0:
            continue
        label_list[seed] = block
        count, queue = 1, collections.deque([seed])
        while queue and count < size:
            v = queue.popleft()
            for w in ind[ip[v] : ip[v + 1]]:
                if label_list[w] < 0:
                    label_list[w] = block
                    count += 1
                    queue.append(w)
                    if count == size:
                        break
        block += 1
    return _merge_fragments(adj, np.array(label_list, dtype=np.int64), size)


def _merge_fragments(adj, labels, size):
    """Merge blocks of fewer than ``size / 2`` nodes into their smallest neighbouring block
    when the union has at most ``size`` nodes (smallest fragments first)."""
    counts = np.bincount(labels).astype(np.int64)
    small = np.flatnonzero(counts < max(size / 2, 1.5))
    if small.size == 0:
        return labels
    # block adjacency: blocks joined by at least one edge
    coo = adj.tocoo()
    bl = scipy.sparse.csr_matrix(
        (np.ones(coo.row.size), (labels[coo.row], labels[coo.col])),
        shape=(counts.size, counts.size),
    )
    bl.setdiag(0)
    bl.eliminate_zeros()
    parent = np.arange(counts.size)

    def find(b):
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        return b

    for b in small[np.argsort(counts[small], kind="stable")].tolist():
        root = find(b)
        if counts[root] >= size / 2:
            continue
        nbrs = {find(c) for c in bl.indices[bl.indptr[b] : bl.indptr[b + 1]].tolist()} - {root}
        fits = [c for c in nbrs if counts[c] + counts[root] <= size]
        if fits:
            target = min(fits, key=lambda c: (counts[c], c))
            parent[root] = target
            counts[target] += counts[root]
    roots = np.array([find(b) for b in range(counts.size)])
    return roots[labels]


def _pymetis():
    try:
        import pymetis
    except ImportError:
        raise FPDArgumentError(
            "method='metis' needs the optional package pymetis: "
            'pip install "fpd_control[partition]"'
        ) from None
    return pymetis


def _metis_blocks(adj, n_parts, block_size):
    """METIS parts of each connected component (:func:`_parts_per_component` of them), split
    into connected blocks, one label per node; warns when a block exceeds the balance METIS
    promises."""
    pymetis = _pymetis()
    _, comp = scipy.sparse.csgraph.connected_components(adj, directed=False)
    sizes = np.bincount(comp)
    parts = _parts_per_component(sizes, n_parts, block_size)
    first = np.cumsum(parts) - parts  # the first label of each component
    labels = first[comp]
    nodes_by_comp = np.argsort(comp, kind="stable")
    starts = np.cumsum(sizes) - sizes
    for c in np.flatnonzero(parts > 1).tolist():
        nodes = nodes_by_comp[starts[c] : starts[c] + sizes[c]]
        labels[nodes] = first[c] + _metis_parts(pymetis, adj[nodes][:, nodes], int(parts[c]), nodes)
    labels = _split_disconnected(adj, labels)
    _check_metis_sizes(labels, comp, sizes, parts, n_parts, block_size)
    return labels


def _parts_per_component(sizes, n_parts, block_size):
    """Parts of each connected component of ``n_c`` nodes: ``ceil(n_c / block_size)``, or
    with ``n_parts`` its share ``ceil(n_c n_parts / n)`` (exactly ``n_parts`` for a connected
    graph; never parts larger than ``n / n_parts`` for the sake of the count)."""
    if n_parts is None:
        return -(-sizes // block_size)
    return -(-(sizes * n_parts) // int(sizes.sum()))


def _metis_parts(pymetis, sub, k, nodes):
    """METIS k-way partition of the connected graph ``sub`` into ``k`` contiguous parts."""
    if k >= sub.shape[0]:
        return np.arange(sub.shape[0])
    graph = pymetis.CSRAdjacency(sub.indptr, sub.indices)
    try:
        _, parts = pymetis.part_graph(k, graph, options=pymetis.Options(contig=True))
    except Exception as exc:  # noqa: BLE001 - pymetis reports METIS errors as it likes
        raise FPDValueError(
            f"METIS could not partition the connected component of {nodes.size} nodes "
            f"(nodes {nodes[:5].tolist()}{' ...' if nodes.size > 5 else ''}) into {k} parts: "
            f"{type(exc).__name__}: {exc}; method='bfs' partitions any graph"
        ) from None
    return np.asarray(parts, dtype=np.int64)


def _check_metis_sizes(labels, comp, sizes, parts, n_parts, block_size):
    """Warn when a block is larger than METIS's balance allows: ``METIS_IMBALANCE`` times its
    component's size over its number of parts, rounded up."""
    counts = np.bincount(labels)
    block_comp = np.zeros(counts.size, dtype=np.int64)
    block_comp[labels] = comp
    bound = np.ceil(METIS_IMBALANCE * sizes / parts).astype(np.int64)[block_comp]
    over = np.flatnonzero(counts > bound)
    if over.size == 0:
        return
    worst = over[np.argmax(counts[over] / bound[over])]
    c = block_comp[worst]
    asked = f"n_parts = {n_parts}" if n_parts is not None else f"block_size = {block_size}"
    warnings.warn(
        f"METIS could not meet the requested block size ({asked}): a block of "
        f"{int(counts[worst])} nodes where its connected component of {int(sizes[c])} nodes "
        f"in {int(parts[c])} parts allows at most {int(bound[worst])} "
        f"({over.size} block(s) over the bound); method='bfs' keeps every block within "
        "block_size",
        FPDWarning,
        stacklevel=4,
    )


def _split_disconnected(adj, labels):
    """Split every block into its connected pieces (edges inside blocks only)."""
    coo = adj.tocoo()
    same = labels[coo.row] == labels[coo.col]
    inner = scipy.sparse.csr_matrix(
        (np.ones(int(same.sum())), (coo.row[same], coo.col[same])), shape=adj.shape
    )
    return scipy.sparse.csgraph.connected_components(inner, directed=False)[1]


def _renumber(labels):
    """Blocks numbered 0, 1, ... in the order of their smallest node."""
    _, first = np.unique(labels, return_index=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(first.size)
    _, inverse = np.unique(labels, return_inverse=True)
    return rank[inverse]

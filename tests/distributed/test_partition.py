"""Tests of fpd_control.distributed.partition and the test networks of
fpd_control.lattice.networks."""

import importlib.util

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph

import fpd_control as fpd
from fpd_control.lattice import networks


def assert_connected_blocks(adj, labels, max_size=None):
    n = adj.shape[0]
    assert labels.shape == (n,) and labels.min() == 0
    k = labels.max() + 1
    assert np.array_equal(np.unique(labels), np.arange(k))  # consecutive labels
    coo = adj.tocoo()
    same = labels[coo.row] == labels[coo.col]
    inner = scipy.sparse.csr_matrix(
        (np.ones(int(same.sum())), (coo.row[same], coo.col[same])), shape=adj.shape
    )
    ncomp, comp = scipy.sparse.csgraph.connected_components(inner, directed=False)
    assert ncomp == k  # each block is one connected component
    sizes = np.bincount(labels)
    if max_size is not None:
        assert sizes.max() <= max_size
    _, first = np.unique(labels, return_index=True)
    assert np.all(np.diff(first) > 0)  # numbered by their smallest node
    return sizes


@pytest.mark.parametrize("graph", ["ring", "grid", "geometric", "scale-free"])
@pytest.mark.parametrize("size", [2, 5])
def test_bfs_blocks_are_connected_and_bounded(graph, size):
    adj = {
        "ring": networks.grid_graph(1, 60),
        "grid": networks.grid_graph(9, 11),
        "geometric": networks.random_geometric_graph(400, 6, rng=3),
        "scale-free": networks.scale_free_graph(400, 2, rng=3),
    }[graph]
    labels = fpd.partition(adj, block_size=size)
    sizes = assert_connected_blocks(adj, labels, size)
    assert np.array_equal(labels, fpd.partition(adj, block_size=size))  # deterministic
    if graph == "ring":
        assert np.all(sizes == size)
    elif graph != "scale-free":  # (leaves of full hubs' blocks must stay alone)
        assert np.mean(sizes) > 0.6 * size  # mostly full blocks


def test_partition_of_disconnected_graphs_and_the_numbers_of_parts():
    adj = scipy.sparse.block_diag([networks.grid_graph(3, 3), networks.grid_graph(1, 4)]).tocsr()
    labels = fpd.partition(adj, n_parts=4)  # block_size = ceil(13 / 4) = 4
    assert_connected_blocks(adj, labels, 4)
    assert fpd.partition(adj, block_size=100).max() == 1  # one block per component
    A = fpd.cml_jacobian(12, 3.9, 0.33)  # a matrix works as the graph
    assert fpd.partition(A, block_size=3).tolist() == [0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3, 0]


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(), fpd.FPDArgumentError, "exactly one of n_parts and block_size"),
        (dict(n_parts=2, block_size=3), fpd.FPDArgumentError, "exactly one"),
        (dict(block_size=0), fpd.FPDValueError, "block_size"),
        (dict(n_parts=100), fpd.FPDValueError, "n_parts"),
        (dict(block_size=2, method="spectral"), fpd.FPDArgumentError, "method must be one of"),
    ],
)
def test_partition_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.partition(networks.grid_graph(3, 3), **kwargs)
    with pytest.raises(fpd.FPDDimensionError, match="A must be square"):
        fpd.partition(np.ones((2, 3)), block_size=2)


@pytest.mark.skipif(
    importlib.util.find_spec("pymetis") is None,
    reason="the optional partition extra (pymetis) is not installed",
)
def test_metis_parts_are_balanced_and_split_into_connected_blocks():
    adj = networks.random_geometric_graph(2000, 6, rng=4)
    labels = fpd.partition(adj, n_parts=100, method="metis")
    sizes = assert_connected_blocks(adj, labels)
    assert labels.max() + 1 == 100 and sizes.max() <= 1.05 * adj.shape[0] / 100 + 1


requires_pymetis = pytest.mark.skipif(
    importlib.util.find_spec("pymetis") is None,
    reason="the optional partition extra (pymetis) is not installed",
)


def three_components():
    """A 5 x 6 grid (30 nodes), a ring of 17 and two isolated nodes: 49 nodes."""
    return scipy.sparse.block_diag(
        [networks.grid_graph(5, 6), networks.grid_graph(1, 17), scipy.sparse.csr_matrix((2, 2))]
    ).tocsr()


@requires_pymetis
def test_metis_partitions_each_connected_component_on_its_own(capfd):
    """W2, C1: on a disconnected graph METIS (contig=True) printed an error and either raised
    a raw RuntimeError or returned blocks far from the requested size (the components
    themselves). Each component is now partitioned on its own: no error, nothing printed,
    connected blocks within METIS's balance of the requested size."""
    import warnings

    adj = three_components()
    component = np.repeat([0, 1, 2, 3], [30, 17, 1, 1])
    for kwargs, parts in [
        (dict(n_parts=3), [2, 2, 1, 1]),  # ceil(n_c * 3 / 49) parts per component
        (dict(n_parts=7), [5, 3, 1, 1]),
        (dict(n_parts=12), [8, 5, 1, 1]),
        (dict(n_parts=49), [30, 17, 1, 1]),
        (dict(block_size=4), [8, 5, 1, 1]),
        (dict(block_size=9), [4, 2, 1, 1]),
    ]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            labels = fpd.partition(adj, method="metis", **kwargs)
        sizes = assert_connected_blocks(adj, labels)
        assert capfd.readouterr().err == "", kwargs  # METIS printed nothing
        for c, (n_c, k_c) in enumerate(zip([30, 17, 1, 1], parts, strict=True)):
            blocks = np.unique(labels[component == c])
            assert blocks.size == k_c, (kwargs, c)
            assert sizes[blocks].max() <= np.ceil(1.03 * n_c / k_c), (kwargs, c)


@requires_pymetis
def test_metis_says_when_it_cannot_meet_the_block_size():
    """W2: a star cannot be cut into contiguous parts of 3 nodes (every leaf needs the hub):
    METIS returns one large block, and the result now says so."""
    import warnings

    star = scipy.sparse.csr_matrix((np.ones(30), (np.zeros(30, int), np.arange(1, 31))), (31, 31))
    with pytest.warns(
        fpd.FPDWarning,
        match=r"METIS could not meet the requested block size \(n_parts = 12\): a block of "
        r"\d+ nodes where its connected component of 31 nodes in 12 parts allows at most 3",
    ):
        labels = fpd.partition(star + star.T, n_parts=12, method="metis")
    assert np.bincount(labels).max() > 3
    with warnings.catch_warnings():  # a lattice is partitioned within the balance
        warnings.simplefilter("error")
        fpd.partition(networks.grid_graph(9, 9), n_parts=9, method="metis")


@requires_pymetis
def test_a_metis_failure_is_a_project_error_naming_the_component(monkeypatch):
    """C1: pymetis reports METIS errors as a bare RuntimeError("Caught an unknown
    exception!"); it is now an FPDValueError saying which component failed."""
    import pymetis

    def failing(*args, **kwargs):
        raise RuntimeError("Caught an unknown exception!")

    monkeypatch.setattr(pymetis, "part_graph", failing)
    with pytest.raises(
        fpd.FPDValueError,
        match=r"METIS could not partition the connected component of 30 nodes \(nodes "
        r"\[0, 1, 2, 3, 4\] \.\.\.\) into 8 parts: RuntimeError: Caught an unknown "
        r"exception!; method='bfs' partitions any graph",
    ):
        fpd.partition(three_components(), block_size=4, method="metis")


def test_networks_are_what_they_say():
    g = networks.grid_graph(4, 6, periodic=False)
    assert g.shape == (24, 24) and int(g.sum()) == 2 * (4 * 5 + 3 * 6)
    t = networks.grid_graph(4, 6)
    assert np.all(np.asarray(t.sum(axis=1)).ravel() == 4) and (t != t.T).nnz == 0
    rgg1 = networks.random_geometric_graph(800, 6, rng=5)
    assert (networks.random_geometric_graph(800, 6, rng=5) != rgg1).nnz == 0  # seeded
    assert scipy.sparse.csgraph.connected_components(rgg1, directed=False)[0] == 1
    ba = networks.scale_free_graph(3000, 3, rng=6)
    deg = np.asarray(ba.sum(axis=1)).ravel()
    assert deg.min() >= 3 and deg.max() > 10 * np.median(deg)  # hubs
    assert abs(deg.mean() - 6) < 0.1
    A = networks.coupled_map_network(t, np.full(24, 3.9), 0.4)
    np.testing.assert_allclose(A.diagonal(), (2 - 3.9) * 0.6)
    ring = networks.coupled_map_network(networks.grid_graph(1, 10), 3.9, 0.66)
    np.testing.assert_allclose(ring.toarray(), fpd.cml_jacobian(10, 3.9, 0.33), atol=1e-15)
    with pytest.raises(fpd.FPDValueError, match="isolated nodes"):
        networks.coupled_map_network(scipy.sparse.csr_matrix((3, 3)), 3.9)

"""The graphs and coupled map networks of fpd_control.lattice.networks: their arguments are
checked where they are given, with messages naming them, and the network matrix is the
formula of its docstring."""

import numpy as np
import pytest
import scipy.sparse

import fpd_control as fpd
from fpd_control.lattice.networks import (
    coupled_map_network,
    grid_graph,
    random_geometric_graph,
    scale_free_graph,
)


def test_coupled_map_network_is_its_formula():
    """``A = diag(2 - a) ((1 - eps) I + eps D^-1 adjacency)`` against a dense reference, on a
    weighted graph with per-node a."""
    rng = np.random.default_rng(3)
    n = 7
    upper = np.triu(rng.uniform(0.5, 2.0, (n, n)) * (rng.uniform(size=(n, n)) < 0.6), 1)
    adj = upper + upper.T
    adj[0, 1] = adj[1, 0] = 1.0  # no isolated node
    for j in range(n):
        if adj[j].sum() == 0:
            adj[j, (j + 1) % n] = adj[(j + 1) % n, j] = 1.0
    a = rng.uniform(3.6, 4.0, n)
    eps = 0.37
    ref = np.diag(2 - a) @ ((1 - eps) * np.eye(n) + eps * adj / adj.sum(axis=1)[:, None])
    A = coupled_map_network(scipy.sparse.csr_matrix(adj), a, eps)
    assert np.allclose(A.toarray(), ref, rtol=1e-14, atol=0)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(a=None), fpd.FPDArgumentError, "a must be a real number or one per node, got None"),
        (dict(a="3.9"), fpd.FPDArgumentError, "^a must be"),
        (dict(a=3.9 + 1j), fpd.FPDError, "^a must be"),
        (dict(a=np.nan), fpd.FPDValueError, "^a must be finite"),
        (dict(a=np.full(5, 3.9)), fpd.FPDDimensionError, "^a "),
        (dict(a=True), fpd.FPDArgumentError, "^a must be"),
        (dict(eps=-0.1), fpd.FPDValueError, r"^eps must be in \[0, 1\], got -0.1$"),
        (dict(eps=1.5), fpd.FPDValueError, r"^eps must be in \[0, 1\], got 1.5$"),
        (dict(eps=np.nan), fpd.FPDArgumentError, "^eps must be a real number"),
        (dict(eps="0.3"), fpd.FPDArgumentError, "^eps must be a real number"),
        (dict(eps=None), fpd.FPDArgumentError, "^eps must be a real number"),
    ],
)
def test_coupled_map_network_refuses_bad_a_and_eps(kwargs, error, match):
    args = dict(a=3.9, eps=0.4) | kwargs
    with pytest.raises(error, match=match):
        coupled_map_network(grid_graph(3, 4), **args)


def test_coupled_map_network_refuses_bad_graphs():
    with pytest.raises(fpd.FPDValueError, match="must be finite"):
        coupled_map_network(scipy.sparse.csr_matrix(np.array([[0, np.nan], [1, 0]])), 3.9)
    with pytest.raises(fpd.FPDValueError, match=r"isolated nodes \(e.g. node 2\)"):
        coupled_map_network(
            scipy.sparse.csr_matrix(np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])), 3.9
        )
    with pytest.raises(fpd.FPDDimensionError, match="adjacency must be square"):
        coupled_map_network(scipy.sparse.csr_matrix(np.ones((2, 3))), 3.9)


@pytest.mark.parametrize(
    "degree, error, match",
    [
        (0, fpd.FPDValueError, "^degree must be a positive finite number, got 0$"),
        (-3.0, fpd.FPDValueError, "^degree must be a positive finite number, got -3.0$"),
        (np.inf, fpd.FPDError, "degree"),
        (np.nan, fpd.FPDError, "degree"),
        ("6", fpd.FPDArgumentError, "degree"),
        (True, fpd.FPDArgumentError, "degree"),
        (None, fpd.FPDArgumentError, "degree"),
    ],
)
def test_random_geometric_graph_refuses_a_bad_degree(degree, error, match):
    with pytest.raises(error, match=match):
        random_geometric_graph(50, degree, rng=0)


def test_graph_sizes_are_bounded_before_anything_is_allocated():
    """10**9 nodes would need about 80 bytes per node and edge end: refused by the memory
    budget at once, naming the call (a raw MemoryError or a long wait before)."""
    with pytest.raises(fpd.SizeLimitError, match=r"random_geometric_graph\(1000000000"):
        random_geometric_graph(10**9, 6.0, rng=0)
    with pytest.raises(fpd.SizeLimitError, match=r"grid_graph\(100000, 100000\)"):
        grid_graph(10**5, 10**5)
    with pytest.raises(fpd.SizeLimitError, match=r"scale_free_graph\(1000000000"):
        scale_free_graph(10**9, 2, rng=0)
    small = random_geometric_graph(400, 6.0, rng=0, memory_limit=10**6)
    assert small.shape[0] <= 400
    with pytest.raises(fpd.SizeLimitError):
        random_geometric_graph(400, 6.0, rng=0, memory_limit=10**4)


@pytest.mark.parametrize("eps", [-0.01, 1.01])
def test_coupled_map_lattice_coupling_in_the_unit_interval(eps):
    """The ring lattice takes eps in [0, 1] as the networks do (a negative coupling was
    accepted silently)."""
    for call in (
        lambda: fpd.cml_jacobian(5, 3.0, eps),
        lambda: fpd.coupled_map_lattice(5, 3.9, eps),
        lambda: fpd.cml_fixed_point(np.array([3.8, 3.9, 3.85]), eps=eps),
    ):
        with pytest.raises(fpd.FPDValueError, match=r"^eps must be in \[0, 1\]"):
            call()
    assert np.allclose(fpd.cml_jacobian(4, 3.0, 1.0).sum(axis=1), -1.0)

"""Tests of the structured objective by sparse Stein solves on a pattern, against the dense
objective (an independent implementation) on small networks."""

import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.distributed import sparse_objective
from fpd_control.distributed.objective import DenseObjective, StructuredProblem
from fpd_control.distributed.sparse_objective import SparseObjective
from fpd_control.lattice import coupled_map_network, grid_graph


def hetero_ring(n, seed=3):
    a = np.random.default_rng(seed).uniform(3.6, 4.0, n)
    return fpd.cml_jacobian(n, a, 0.33, sparse=True)


def pairs(A):
    n = A.shape[0]
    return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1)


@pytest.fixture(scope="module")
def ring200():
    d = pairs(hetero_ring(200)).fit()
    return d, StructuredProblem.of(d)


@pytest.fixture(scope="module")
def grid():
    A = coupled_map_network(grid_graph(8, 8, periodic=False), 3.3, 0.4)
    labels = (np.arange(64) // 8 // 2) * 4 + (np.arange(64) % 8) // 2  # 2 x 2 tiles
    d = fpd.DistributedFPD.from_partition(A, 1e-3, labels, Gamma=0.1).fit()
    return d, StructuredProblem.of(d)


@pytest.mark.parametrize("case", ["ring200", "grid"])
def test_the_sparse_objective_is_the_dense_one(case, request):
    """With a tight accuracy, D, the optimal G and the gradient agree with the dense
    objective to 1e-9 (a wrong transposition of the loop, a missing B G B' in the covariance
    or a gradient of the wrong Stein solution would not), and the error bound covers the gap."""
    d, p = request.getfixturevalue(case)
    rng = np.random.default_rng(0)
    theta = d._K_flat * (1 + 0.05 * rng.standard_normal(d._K_flat.size))
    dense = DenseObjective(p).evaluate(theta)
    default = SparseObjective(p).evaluate(theta)  # the default accuracy: within its bound
    assert abs(default.kl - dense.kl) <= default.error < 1e-9 * abs(dense.kl)
    sparse = SparseObjective(p, target=1e-10)
    ev = sparse.certify(sparse.evaluate(theta))
    assert ev.ok and dense.ok
    assert abs(ev.kl - dense.kl) <= ev.error < 1e-8 * abs(dense.kl)
    np.testing.assert_allclose(ev.G_flat, dense.G_flat, rtol=1e-9)
    np.testing.assert_allclose(
        ev.gradient, dense.gradient, rtol=1e-7, atol=1e-9 * abs(dense.gradient).max()
    )
    # a fixed G is used as given
    G = d._G_flat * rng.uniform(0.5, 2.0, d._G_flat.size)
    fixed = sparse.evaluate(theta, G_flat=G, gradient=False)
    assert abs(fixed.kl - DenseObjective(p).evaluate(theta, G_flat=G).kl) <= fixed.error
    # the proved spectral radius bound is above the true one
    assert dense.radius <= ev.radius < 1


@pytest.mark.parametrize("target", [1e-2, 1e-4, 1e-7])
@pytest.mark.parametrize("start", [2, 4, 8])
def test_the_error_bound_is_never_below_the_true_error(ring200, target, start, monkeypatch):
    """On patterns cut short (small radius, loose target) |D_sparse - D| <= error, and the
    bound is within a factor 10^4 of the error (not vacuous)."""
    d, p = ring200
    monkeypatch.setattr(sparse_objective, "_START_RADIUS", start)
    dense = DenseObjective(p).evaluate(d._K_flat)
    sparse = SparseObjective(p, target=target)
    ev = sparse.evaluate(d._K_flat, G_flat=dense.G_flat)
    gap = abs(ev.kl - dense.kl)
    assert gap <= ev.error
    assert ev.error <= 1e4 * gap + 1e-10 * abs(dense.kl)


def test_an_unstable_loop_is_not_certified(ring200):
    """The chaotic ring without control (rho > 1) and a gain scaled to instability give no
    proved loop, never a finite KL rate with proved = True."""
    d, p = ring200
    sparse = SparseObjective(p)
    for theta in (np.zeros_like(d._K_flat), 3.0 * d._K_flat):
        ev = sparse.certify(sparse.evaluate(theta))
        assert not ev.ok
        assert DenseObjective(p).evaluate(theta).ok is False


def test_sparse_refine_matches_dense_refine():
    """refine(solves='sparse') reaches the dense refinement's D to 1e-7 relative, never
    increases D, and the loop is certified."""
    dense = pairs(hetero_ring(60)).fit()
    sparse = pairs(hetero_ring(60)).fit()
    before = dense.kl_rate()
    dense.refine(solves="dense")
    sparse.refine(solves="sparse")
    assert sparse.refinement_.solves == "sparse"
    h = sparse.history_["refine_kl_rate"]
    assert np.all(np.diff(h) < 0) and sparse.refinement_.kl_after < before
    assert sparse.refinement_.kl_after == pytest.approx(dense.refinement_.kl_after, rel=1e-7)
    assert sparse.stable_ and sparse.certificate_.proved
    exact = DenseObjective(StructuredProblem.of(sparse)).evaluate(
        sparse._K_flat, G_flat=sparse._G_flat
    )
    assert abs(exact.kl - sparse.refinement_.kl_after) <= sparse.refinement_.error + 1e-12

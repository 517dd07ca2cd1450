"""Tests of the reduced local designs of windows with many external nodes
(``fit(external_rank=...)``, fpd_control.distributed.rounds.external_basis): exact when the
Krylov space of the external nodes is invariant, within 0.5 % of the full design otherwise."""

import warnings

import numpy as np
import pytest
import scipy.stats

import fpd_control as fpd
from fpd_control.distributed.rounds import _lift, _reduced_problem, external_basis
from fpd_control.lattice import networks
from fpd_control.numerics.riccati import solve_riccati


def invariant_window(n_own=3, k=4, n_rest=40, seed=0):
    """A window ``(A, B, Q, R)`` whose external nodes reach the own nodes through a
    ``k``-dimensional invariant space only, hidden by a random rotation of the external
    coordinates; and that space."""
    rng = np.random.default_rng(seed)
    n_e = k + n_rest
    W = scipy.stats.ortho_group.rvs(n_e, random_state=rng)
    A1 = 0.5 * rng.standard_normal((k, k)) / np.sqrt(k)
    A2 = 0.5 * scipy.stats.ortho_group.rvs(n_rest, random_state=rng)  # stable, unreached
    A_ee = W @ scipy.linalg.block_diag(A1, A2) @ W.T
    A = np.zeros((n_own + n_e, n_own + n_e))
    A[:n_own, :n_own] = 1.2 * np.eye(n_own) + 0.1 * rng.standard_normal((n_own, n_own))
    A[n_own:, :n_own] = W[:, :k] @ rng.standard_normal((k, n_own))
    A[:n_own, n_own:] = rng.standard_normal((n_own, k)) @ W[:, :k].T
    A[n_own:, n_own:] = A_ee
    B = np.zeros((n_own + n_e, 2))
    B[:n_own] = rng.standard_normal((n_own, 2))
    Q = np.diag(np.r_[np.full(n_own, 2.0), np.full(n_e, 0.3)])
    R = np.eye(2) * 5.0
    return A, B, Q, R, W[:, :k]


def test_external_basis_finds_the_invariant_space_and_the_reduced_design_is_exact():
    """The basis spans exactly the hidden k-dimensional space (found with fewer columns than
    allowed), and the lifted reduced gain and Riccati solution on the own nodes equal the
    full window design."""
    n_own, k = 3, 4
    A, B, Q, R, Vtrue = invariant_window(n_own, k)
    V = external_basis(A, Q, n_own, rank=20)
    assert V.shape[1] == k
    np.testing.assert_allclose(V.T @ V, np.eye(k), atol=1e-12)
    np.testing.assert_allclose(V @ V.T, Vtrue @ Vtrue.T, atol=1e-10)  # the same space
    K, P, _ = solve_riccati(A, B, Q, R)
    Ar, Br, Qr, _, V = _reduced_problem(A, B, Q, None, n_own, rank=20)
    Kr, Pr, _ = solve_riccati(Ar, Br, Qr, R)
    K_lift, P_lift = _lift(Kr, Pr, V, n_own)
    np.testing.assert_allclose(K_lift, K, rtol=0, atol=1e-9 * np.abs(K).max())
    # what the gain and the controller covariance read of P: its own rows
    np.testing.assert_allclose(P_lift[:n_own], P[:n_own], rtol=0, atol=1e-9 * np.abs(P).max())


def test_a_truncated_basis_is_orthonormal_and_starts_from_the_couplings():
    """With a rank below the invariant space the basis holds ``rank`` orthonormal columns,
    and the couplings of the own nodes (its starting block) lie in it."""
    n_own = 3
    A, _, Q, _, _ = invariant_window(n_own, k=10, seed=1)
    V = external_basis(A, Q, n_own, rank=2 * n_own)
    assert V.shape[1] == 2 * n_own
    np.testing.assert_allclose(V.T @ V, np.eye(2 * n_own), atol=1e-12)
    start = np.hstack([A[n_own:, :n_own], A[:n_own, n_own:].T])
    np.testing.assert_allclose(V @ (V.T @ start), start, atol=1e-10)


def scale_free(n=300, seed=0):
    adj = networks.scale_free_graph(n, 2, rng=seed)
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    labels = fpd.partition(adj, block_size=4)
    return fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3)


def test_reduced_hub_designs_cost_at_most_half_a_percent_of_the_objective():
    """Scale-free network, windows with more than 8 external nodes reduced: it converges,
    stays stable, and its D = kl_rate() (hence D / D_central) is within 0.5 % of the full
    design's; a rank above every window's external count is the full design exactly."""
    d = scale_free()
    n_ext = d._layout.n_external
    assert (n_ext > 8).sum() >= 10  # there is something to reduce
    full = d.fit(tol=1e-10, external_rank=None)
    D_full, K_full = full.kl_rate(), full.global_gain().toarray()
    assert full.converged_ and full.stable_
    reduced = d.fit(tol=1e-10, external_rank=8)
    assert reduced.converged_ and reduced.stable_
    assert abs(reduced.kl_rate() / D_full - 1) < 0.005
    same = d.fit(tol=1e-10, external_rank=int(n_ext.max()))
    np.testing.assert_array_equal(same.global_gain().toarray(), K_full)


@pytest.mark.slow
def test_the_default_reduces_only_windows_with_more_than_64_external_nodes():
    """A hub window of a 1000-node scale-free graph has more than 64 external nodes: the
    default fit reduces it (its gain differs from the full one, slightly), and leaves every
    other window's problem as it is; D within 0.5 % of the full design's."""
    d = scale_free(1000)
    n_ext = d._layout.n_external
    big = np.flatnonzero(n_ext > fpd.distributed.fit.DEFAULT_EXTERNAL_RANK)
    assert big.size >= 1 and fpd.distributed.fit.DEFAULT_EXTERNAL_RANK == 64
    default = d.fit()
    D_default, gains = default.kl_rate(), [default.gains_[i].copy() for i in big]
    assert default.converged_ and default.stable_
    full = d.fit(external_rank=None)
    assert full.converged_
    assert abs(D_default / full.kl_rate() - 1) < 0.005
    assert any(not np.array_equal(g, full.gains_[i]) for g, i in zip(gains, big, strict=True))


@pytest.mark.parametrize("bad", [0, -3, 2.5, "8"])
def test_a_bad_external_rank_is_refused_by_name(bad):
    d = scale_free(40)
    with pytest.raises((fpd.FPDArgumentError, fpd.FPDValueError), match="external_rank"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d.fit(external_rank=bad)

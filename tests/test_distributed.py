"""Tests of fpd_control.distributed: DistributedFPD, its message passing, safeguards and views."""

import time
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from hypothesis import given, settings
from strategies import network_problems, random_spd, random_stabilizable

import fpd_control as fpd
from fpd_control import networks
from fpd_control.riccati import STABILITY_MARGIN, solve_riccati


def ring(L, a, eps=0.33, sparse=False):
    """Linearised coupled map lattice: alpha ((1 - eps) I + eps (S + S')), alpha = 2 - a."""
    S = scipy.sparse.eye(L, k=1) + scipy.sparse.eye(L, k=1 - L)
    A = (2 - a) * ((1 - 2 * eps) * scipy.sparse.eye(L) + eps * (S + S.T))
    return A.tocsr() if sparse else A.toarray()


def blocks(L, size, Gamma=0.1):
    """Blocks of ``size`` consecutive nodes with one broadcast actuator each."""
    return [fpd.Subsystem(list(range(k, k + size)), np.ones((size, 1)), Gamma)
            for k in range(0, L, size)]


def paper_subsystems():
    """§IV-C: own {0,1,2} and {2,3,4}; window-level B_1 = [1,1,1,0,0]', B_2 = [0,0,1,1,1]'."""
    return [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
            fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1)]


def quiet_fit(d, **kw):
    """``d.fit(**kw)`` with the project's warnings silenced (for cases that expect them)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        return d.fit(**kw)


# ---------------------------------------------------------------------------------------------
# Global design as the special case of one subsystem


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("sparse", [False, True])
def test_single_subsystem_owning_every_node_is_dfpd(seed, sparse):
    rng = np.random.default_rng(seed)
    n, m = 3 + seed, 1 + seed % 2
    A, B = random_stabilizable(rng, n, m)
    Sigma, Gamma = random_spd(rng, n), random_spd(rng, m)
    A_in = scipy.sparse.csr_matrix(A) if sparse else A
    dist = fpd.DistributedFPD(A_in, Sigma, [fpd.Subsystem(range(n), B, Gamma)]).fit()
    K, S, E = fpd.dfpd(A, B, Sigma, Gamma)
    design = fpd.fpd_design(A, B, Sigma=Sigma, Gamma=Gamma)
    assert dist.converged_ and dist.stable_ and dist.n_iter_ == 1
    # equal to rounding (the design inverts Sigma by a batched Cholesky, dfpd by LAPACK's)
    np.testing.assert_allclose(dist.gains_[0], K, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(dist.controller_covs_[0], design.controller_cov, rtol=1e-11)
    np.testing.assert_array_equal(dist.windows_[0], np.arange(n))
    Kg = dist.global_gain()
    assert scipy.sparse.issparse(Kg) == sparse
    assert dist.kl_rate() == pytest.approx(design.kl_rate, rel=1e-9)
    assert dist.centralised_design().kl_rate == pytest.approx(design.kl_rate, rel=1e-12)
    assert dist.spectral_radius() == pytest.approx(np.max(np.abs(E)), rel=1e-10)


# ---------------------------------------------------------------------------------------------
# The paper's L = 5 example (§IV-C), with the paper's ideal (external weight 0)


def test_paper_example_converges_to_a_start_independent_stable_fixed_point():
    A = ring(5, 3.0)
    fits = [fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0).fit(
        init="random", rng=seed) for seed in range(3)]
    fits.append(fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0).fit())
    fits.append(quiet_fit(fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0),
                          init="open-loop"))
    ref = fits[-2]                                        # the default start: zero rows
    np.testing.assert_array_equal(ref.windows_[0], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(ref.windows_[1], [2, 3, 4, 0, 1])
    for d in fits:
        assert d.converged_ and d.stable_ and d.n_iter_ <= 10
        assert d.history_["residual"][-1] < 1e-8
        for i in range(2):       # the fixed point does not depend on the start (to ~tol)
            np.testing.assert_allclose(d.gains_[i], ref.gains_[i], rtol=0, atol=1e-7)
        assert d.spectral_radius() == pytest.approx(0.5654, abs=1e-4)
    # the fixed point, mirror symmetric (C_i = -K_i), computed by this package
    K1 = -np.array([[0.22017, 0.33473, 0.22286, 0.11080, 0.10813]])
    np.testing.assert_allclose(ref.gains_[0], K1, atol=1e-5)
    np.testing.assert_allclose(ref.gains_[1], K1[:, [2, 1, 0, 4, 3]], atol=1e-5)
    assert 0 < ref.kl_rate() / ref.centralised_design().kl_rate - 1 < 0.05


def test_paper_example_external_rows_are_the_neighbours_closed_loop_rows():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(tol=1e-12)
    W1, W2 = d.windows_
    cl1 = d.local_models_[0] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[0]   # A_1 - B_1 K_1
    cl2 = d.local_models_[1] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[1]
    perm = np.argsort(W2)[W1]        # W_1 columns -> positions in W_2
    # nodes 3, 4 are external to subsystem 1 and owned by subsystem 2 (its rows 1, 2)
    np.testing.assert_allclose(d.local_models_[0][3:], cl2[1:3][:, perm], atol=1e-10)
    np.testing.assert_allclose(d.local_models_[1][3:], cl1[0:2][:, np.argsort(W1)[W2]],
                               atol=1e-10)
    np.testing.assert_array_equal(d.local_models_[0][:3], A[np.ix_(W1[:3], W1)])


def test_overlapping_ownership_sums_both_controls_in_the_global_loop():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit()
    Acl = A.copy()
    for i, W in enumerate(d.windows_):
        Bw = np.zeros((5, 1))
        Bw[W[:3]] = 1.0
        Acl -= Bw @ d.gains_[i] @ np.eye(5)[W]           # E_i selects W_i
    sys = d.closed_loop()
    np.testing.assert_allclose(sys.A, Acl, atol=1e-14)
    np.testing.assert_allclose(sys.A, A - d.input_matrix() @ d.global_gain(), atol=1e-14)
    assert np.max(np.abs(np.linalg.eigvals(Acl))) == pytest.approx(d.spectral_radius(), 1e-12)


# ---------------------------------------------------------------------------------------------
# Rings, the cooperative ideal


@pytest.mark.parametrize(("w", "ratio_measured"), [(0.0, 1.00733), (0.5, 1.00581),
                                                   (1.0, 1.00477)])
def test_chaotic_ring_cooperative_ideals_close_the_gap_to_the_centralised_design(
        w, ratio_measured):
    A = ring(30, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(30, 2), external_weight=w).fit()
    assert d.converged_ and d.stable_ and d.n_iter_ <= 10
    ratio = d.kl_rate() / d.centralised_design().kl_rate
    assert 1 - 1e-12 <= ratio <= 1.01
    assert ratio == pytest.approx(ratio_measured, abs=2e-5)       # measured here
    Q = d.local_problem(0)[2]
    n_own = 2
    np.testing.assert_array_equal(Q[:n_own, :n_own], np.eye(2) / 1e-3)
    np.testing.assert_array_equal(Q[n_own:, n_own:], w * np.eye(2) / 1e-3)   # w inv(Sigma)
    assert not np.any(Q[:n_own, n_own:])


def test_blocks_of_three_converge_locally_but_are_reported_globally_unstable():
    """W1: the local designs converge, the true global loop is unstable (rho 1.25) while the
    centralised design with the same actuators is stable (0.78; 11 blocks: with an even number
    of blocks the ring's alternating antisymmetric mode is uncontrollable even centrally): the
    result says so (stable_ = False), with a StabilityWarning."""
    A = ring(33, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(33, 3))
    with pytest.warns(fpd.StabilityWarning, match=r"not certified Schur stable \(spectral "
                      r"radius 1\.25.*stable_ = False"):
        d.fit()
    assert d.converged_ and not d.stable_ and not d.certificate_.stable
    assert d.spectral_radius() == pytest.approx(1.2536, abs=1e-3)
    assert np.max(np.abs(d.centralised_design().E)) < 0.8
    assert d.kl_rate() == np.inf


def test_ring_with_one_actuator_per_block_of_three_converged_flag_and_history():
    d = quiet_fit(fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 3)), max_iter=3)
    assert not d.converged_ and d.n_iter_ == 3
    h = d.history_
    assert all(len(h[k]) == 3 for k in ("residual", "spectral_radius", "damping", "failed",
                                         "time"))
    assert h["spectral_radius"][-1] > 1


def test_damping_reaches_the_same_fixed_point():
    A = ring(30, 3.9)
    d1 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(tol=1e-10)
    d2 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(tol=1e-10, damping=0.6)
    assert d2.converged_ and d2.n_iter_ > d1.n_iter_
    for K1, K2 in zip(d1.gains_, d2.gains_, strict=True):
        np.testing.assert_allclose(K1, K2, atol=1e-8)


def test_random_start_draws_the_papers_random_diagonal():
    """init='random': the external rows start as a random diagonal in (-1, 1) (the paper's
    a_{1;44}, a_{1;55}), different for different seeds, zero elsewhere in those rows."""
    A = ring(5, 3.0)
    firsts = []
    for seed in (0, 1):
        d = quiet_fit(fpd.DistributedFPD(A, 1e-3, paper_subsystems()), init="random", rng=seed,
                      max_iter=1)
        ext = d.local_models_[0][3:]                    # the models of round 1
        diag = np.diag(ext[:, 3:])
        assert np.all((diag != 0) & (np.abs(diag) < 1))
        assert not np.any(ext[:, :3]) and ext[0, 4] == ext[1, 3] == 0
        firsts.append(diag)
    assert not np.array_equal(*firsts)
    zero = quiet_fit(fpd.DistributedFPD(A, 1e-3, paper_subsystems()), max_iter=1)
    assert not np.any(zero.local_models_[0][3:])        # init='zero'


# ---------------------------------------------------------------------------------------------
# Failures, safeguards, early stops


def test_open_loop_start_of_the_chaotic_ring_names_subsystem_round_and_mode():
    with pytest.raises(fpd.NotStabilizableError, match=r"subsystem 0 in round 1 .* the open-loop "
                       r"start truncates the neighbours' rows \(try init='zero'\)"):
        fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(init="open-loop")


@pytest.mark.parametrize("solver", ["dare", "batched"])
def test_unreachable_own_mode_is_diagnosed_as_such(solver):
    """A mode of the subsystem's own nodes that its actuators cannot reach: the error says so
    (and suggests actuators), for both local solvers."""
    A = np.diag([0.5, 2.0, 0.3, 0.4])
    A[0, 2] = A[2, 0] = 0.1
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.0]], 1.0), fpd.Subsystem([2, 3], np.eye(2), 1.0)]
    with pytest.raises(fpd.NotStabilizableError, match=r"subsystem 0 in round 1 is not "
                       r"stabilisable: the eigenvalue 2 .*own nodes \[1\]; its actuators B "
                       r"cannot reach it") as info:
        fpd.DistributedFPD(A, 1.0, subs).fit(solver=solver)
    assert info.value.eigenvalue == pytest.approx(2.0)


def test_later_round_failures_back_off_and_a_divergent_fit_stops_early():
    """A scale-free graph with one broadcast actuator per pair of nodes: local designs fail in
    later rounds (they keep their previous model), the damping backs off, and the fit stops
    long before max_iter with a ConvergenceWarning that says what diverged and what to try;
    the centralised design with the same actuators is stable."""
    S = networks.scale_free_graph(60, 2, rng=0)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(fpd.ConvergenceWarning) as record:
            d.fit(max_iter=100)
    message = str(next(w.message for w in record if w.category is fpd.ConvergenceWarning))
    assert "diverged" in message or "stalled" in message
    assert "moved most" in message and "Try a larger halo" in message
    h = d.history_
    assert d.n_iter_ < 40 and not d.converged_ and not d.stable_
    assert h["failed"].sum() > 0                             # designs kept their previous model
    assert h["damping"][0] == 1 and h["damping"][-1] <= 1 / 32   # backed off
    assert np.all(np.diff(h["damping"]) <= 0)
    assert np.max(np.abs(d.centralised_design().E)) < 1


def test_fixed_damping_without_safeguards_stops_at_a_later_failure():
    S = networks.scale_free_graph(60, 2, rng=0)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(fpd.ConvergenceWarning, match=r"a local design failed in round 3: the "
                          r"Riccati equation of subsystem \d+ in round 3 could not be solved"):
            quiet = d.fit(adaptive=False)
    assert quiet.n_iter_ == 2 and not quiet.converged_


def test_tiny_damping_is_refused_and_a_crawl_is_not_convergence():
    """W4: damping=1e-20 left the models unmoved and 'converged' in 3 rounds; damping below
    1e-6 is refused, and a damped crawl is reported as non-convergence."""
    A = ring(5, 3.0)
    with pytest.raises(fpd.FPDValueError, match=r"damping must be in \[1e-06, 1\]"):
        fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(damping=1e-20)
    ref = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit()
    with pytest.warns(fpd.ConvergenceWarning, match="did not converge"):
        slow = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(damping=1e-6, max_iter=20,
                                                                   adaptive=False)
    assert not slow.converged_
    assert np.max(np.abs(slow.gains_[0] - ref.gains_[0])) > 1e-4


def test_failed_refit_leaves_no_stale_results():
    """L2: a re-fit that raises kept the previous converged_ and gains_."""
    d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit()
    assert d.converged_
    with pytest.raises(fpd.NotStabilizableError):
        d.fit(init="open-loop")
    for name in ("gains_", "converged_", "stable_", "n_iter_", "history_"):
        assert not hasattr(d, name)
    with pytest.raises(fpd.FPDValueError, match=r"call fit\(\) first"):
        d.global_gain()


def test_large_networks_are_certified_by_the_bound():
    """For n > 2000 the certificate is the rigorous sparse bound (not a cached or made-up
    number): it is at least the dense spectral radius and certifies the stable ring."""
    A = fpd.cml_jacobian(2100, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2100) // 2, Gamma=0.1).fit()
    cert = d.certificate_
    assert "bound" in cert.method and d.stable_
    rho = np.max(np.abs(np.linalg.eigvals(d._closed_loop_matrix(d._K_flat).toarray())))
    assert rho <= cert.upper <= rho + 1e-3 and cert.upper <= 1 - STABILITY_MARGIN
    assert d.history_["spectral_radius"][-1] == cert.upper
    assert np.all(np.isnan(d.history_["spectral_radius"][:-1]))   # n > track_radius
    assert d.spectral_radius(method="arpack") == pytest.approx(rho, rel=1e-6)


def test_track_radius_records_every_round():
    d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(track_radius=30)
    assert np.all(np.isfinite(d.history_["spectral_radius"]))
    d0 = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(track_radius=0)
    assert np.all(np.isnan(d0.history_["spectral_radius"][:-1]))
    assert d0.history_["spectral_radius"][-1] == pytest.approx(
        d.history_["spectral_radius"][-1], rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Random networks, forms of A and Sigma


@settings(max_examples=25, deadline=None)
@given(network_problems(max_n=10, max_parts=4))
def test_random_partitions_of_stable_networks_converge_to_stable_loops(problem):
    A, Sigma, parts = problem
    subs = [fpd.Subsystem(own, B, G) for own, B, G in parts]
    with warnings.catch_warnings():
        warnings.simplefilter("error", fpd.FPDWarning)
        d = fpd.DistributedFPD(A, Sigma, subs).fit()
    assert d.converged_ and d.stable_
    ds = fpd.DistributedFPD(scipy.sparse.csr_matrix(A), Sigma, subs).fit()
    for K1, K2 in zip(d.gains_, ds.gains_, strict=True):           # dense and sparse A agree
        np.testing.assert_array_equal(K1, K2)


def test_every_form_of_sigma_gives_the_same_design():
    A = ring(30, 3.9, sparse=True)
    ref = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit()
    for Sig in (np.full(30, 1e-3), 1e-3 * scipy.sparse.identity(30, format="csr")):
        d = fpd.DistributedFPD(A, Sig, blocks(30, 2)).fit()
        for K1, K2 in zip(ref.gains_, d.gains_, strict=True):       # diagonal: exactly
            np.testing.assert_array_equal(K1, K2)
    for Sig in (1e-3 * np.eye(30), scipy.sparse.csr_matrix(1e-3 * np.eye(30) + 1e-12 *
                                                             np.diag(np.ones(29), 1)
                                                             + 1e-12 * np.diag(np.ones(29), -1))):
        d = fpd.DistributedFPD(A, Sig, blocks(30, 2)).fit()
        for K1, K2 in zip(ref.gains_, d.gains_, strict=True):       # through Cholesky
            np.testing.assert_allclose(K1, K2, rtol=1e-7)


def test_block_diagonal_sparse_sigma_is_used_blockwise():
    A = ring(12, 3.0, sparse=True)
    blocks2 = [np.array([[2.0, 0.5], [0.5, 1.0]]) * 1e-3] * 6
    Sig = scipy.sparse.block_diag(blocks2).tocsr()
    d = fpd.DistributedFPD(A, Sig, blocks(12, 2)).fit()
    Q = d.local_problem(1)[2]
    np.testing.assert_allclose(Q[:2, :2], np.linalg.inv(blocks2[0]), rtol=1e-12)
    dense = fpd.kl_rate(A.toarray(), d.input_matrix().toarray(), d.global_gain().toarray(),
                        scipy.linalg.block_diag(*d.controller_covs_), Sigma=Sig.toarray(),
                        Gamma=0.1 * np.eye(6))
    assert d.kl_rate() == pytest.approx(dense, rel=1e-9)


def test_unowned_external_nodes_keep_their_open_loop_rows():
    A = ring(8, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, [fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1)]).fit()
    W = d.windows_[0]
    np.testing.assert_array_equal(W, [0, 1, 2, 7])
    np.testing.assert_array_equal(d.local_models_[0], A[np.ix_(W, W)])
    assert d.converged_ and d.n_iter_ == 1 and d.stable_          # no messages: one round


def test_explicit_external_overrides_halo_and_dropped_couplings_warn():
    A = ring(8, 3.0)
    subs = [fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1, external=[2]),
            fpd.Subsystem([2, 3, 4, 5, 6, 7], np.ones((6, 1)), 0.1)]
    with pytest.warns(UserWarning, match=r"subsystem 0: own node 0 to nodes \[7\]"):
        d = fpd.DistributedFPD(A, 1e-3, subs)
    d.fit()
    np.testing.assert_array_equal(d.windows_[0], [0, 1, 2])
    np.testing.assert_array_equal(d.windows_[1], [2, 3, 4, 5, 6, 7, 0, 1])
    K, _, _ = solve_riccati(*d.local_problem(0))
    np.testing.assert_allclose(d.gains_[0], K, rtol=1e-10)


def test_halo_is_expanded_only_while_windows_grow():
    """C5: halo=10**5 expanded 10**5 times (10 s on 6 nodes); the expansion stops when the
    windows stop growing."""
    A = ring(6, 3.0, sparse=True)
    start = time.perf_counter()
    d = fpd.DistributedFPD(A, 1e-3, blocks(6, 2), halo=10**5)
    assert time.perf_counter() - start < 1.0
    np.testing.assert_array_equal(np.sort(d.window(0)), np.arange(6))
    d2 = fpd.DistributedFPD(ring(20, 3.0, sparse=True), 1e-3, blocks(20, 2), halo=2).fit()
    np.testing.assert_array_equal(d2.windows_[3], [6, 7, 4, 5, 8, 9])
    assert d2.converged_ and d2.stable_


# ---------------------------------------------------------------------------------------------
# from_partition: the vectorised declaration


def _list_form(labels, B, Gamma):
    out = []
    for k, b in enumerate(np.unique(labels[labels >= 0])):
        own = np.flatnonzero(labels == b)
        Bk = B[k] if isinstance(B, list) else (np.ones((own.size, 1)) if B == "broadcast"
                                               else np.eye(own.size))
        Gk = Gamma[k] if np.ndim(Gamma) == 3 else Gamma
        out.append(fpd.Subsystem(own, Bk, Gk))
    return out


@pytest.mark.parametrize("B", ["broadcast", "node"])
def test_from_partition_equals_the_list_of_subsystems(B):
    S = networks.random_geometric_graph(120, 6, rng=1)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    labels = fpd.partition(S, block_size=3)
    G = 1e-3 if B == "node" else 0.1
    one = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B=B, Gamma=G)
    two = fpd.DistributedFPD(A, 1e-3, _list_form(labels, B, G))
    for i in range(len(one.subsystems)):
        np.testing.assert_array_equal(one.window(i), two.window(i))
        for X, Y in zip(one.local_problem(i), two.local_problem(i), strict=True):
            np.testing.assert_array_equal(X, Y)
    if B == "node":                    # one actuator per node: a layout that converges
        one.fit()
        two.fit()
        assert one.converged_ and one.stable_ and one.n_iter_ == two.n_iter_
        np.testing.assert_array_equal(one.global_gain().toarray(), two.global_gain().toarray())
    sub = one.subsystems[4]
    assert isinstance(sub, fpd.Subsystem)
    np.testing.assert_array_equal(sub.own, np.flatnonzero(labels == 4))


def test_from_partition_per_block_actuators_and_covariances():
    A = ring(12, 3.0, sparse=True)
    labels = np.repeat([5, 1, 9], 4)                     # blocks ordered by label: 1, 5, 9
    B = [np.arange(1.0, 5.0)[:, None], np.ones((4, 1)), np.ones((4, 2))]
    d = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="broadcast", Gamma=0.1)
    np.testing.assert_array_equal(d.subsystems[0].own, [4, 5, 6, 7])
    stack = np.stack([np.eye(1) * g for g in (0.1, 0.2, 0.3)])
    d2 = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B=np.ones((4, 1)), Gamma=stack)
    np.testing.assert_array_equal(d2.local_problem(2)[3], [[1 / 0.3]])
    d3 = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B=B, Gamma=1.0)
    np.testing.assert_array_equal(d3.local_problem(0)[1][:4], B[0])
    assert d3.input_matrix().shape == (12, 4)
    # unowned nodes: negative labels
    d4 = fpd.DistributedFPD.from_partition(A, 1e-3, np.r_[np.zeros(4, int), -np.ones(8, int)])
    assert len(d4.subsystems) == 1 and d4.window(0).tolist() == [0, 1, 2, 3, 4, 11]


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(labels=np.arange(5)), fpd.FPDDimensionError, r"labels must be \(6,\)"),
    (dict(labels=np.full(6, 0.5)), fpd.FPDArgumentError, "labels must be integers"),
    (dict(labels=-np.ones(6, int)), fpd.FPDValueError, "at least one node"),
    (dict(labels=np.arange(6) // 2, B=np.ones((3, 1))), fpd.FPDDimensionError,
     r"fits blocks of 3 nodes, but the partition has blocks of \[2\] nodes"),
    (dict(labels=np.arange(6) // 2, B="all"), fpd.FPDArgumentError, "B must be 'broadcast'"),
    (dict(labels=np.arange(6) // 2, Gamma=-1.0), fpd.FPDValueError, "positive variance"),
    (dict(labels=np.arange(6) // 2, Gamma=np.stack([np.eye(1), -np.eye(1), np.eye(1)])),
     fpd.FPDValueError, r"Gamma\[1\] must be positive definite"),
    (dict(labels=np.arange(6) // 2, Gamma=np.eye(2)), fpd.FPDDimensionError,
     "fits blocks of 2 inputs"),
])
def test_from_partition_validation(kwargs, exc, match):
    kw = dict(B="broadcast", Gamma=1.0)
    kw.update(kwargs)
    labels = kw.pop("labels")
    with pytest.raises(exc, match=match):
        fpd.DistributedFPD.from_partition(ring(6, 3.0), 1e-3, labels, **kw)


# ---------------------------------------------------------------------------------------------
# Networks of the scale issue at small sizes: the defaults converge to certified stable loops


def _grid_blocks(side):
    idx = np.arange(side * side).reshape(side, side)
    return (((idx // side) // 2) * (side // 2) + (idx % side) // 2).ravel()


@pytest.mark.parametrize("net", ["ring", "heterogeneous ring", "grid", "geometric",
                                 "scale-free"])
def test_defaults_converge_on_the_networks_of_the_scale_benchmark(net):
    if net in ("ring", "heterogeneous ring"):
        a = 3.9 if net == "ring" else np.random.default_rng(0).uniform(3.6, 4.0, 200)
        A, labels, B, G = fpd.cml_jacobian(200, a, 0.33, sparse=True), np.arange(200) // 2, \
            "broadcast", 0.1
    elif net == "grid":
        A, labels = networks.coupled_map_network(networks.grid_graph(14, 14), 3.9, 0.4), \
            _grid_blocks(14)
        B, G = "node", 1e-3
    else:
        S = (networks.random_geometric_graph(200, 6, rng=0) if net == "geometric"
             else networks.scale_free_graph(200, 2, rng=0))
        A, labels, B, G = networks.coupled_map_network(S, 3.9, 0.4), fpd.partition(
            S, block_size=4), "node", 1e-3
    d = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B=B, Gamma=G)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fpd.FPDWarning)
        d.fit()
    central = d.centralised_design()
    assert d.converged_ and d.stable_
    assert np.max(np.abs(central.E)) < 0.7
    assert 1 - 1e-12 <= d.kl_rate() / central.kl_rate < 1.03


# ---------------------------------------------------------------------------------------------
# Global views


def test_closed_loop_state_space_conventions():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems(), dt=0.5).fit()
    sys = d.closed_loop()
    assert isinstance(sys, control.StateSpace) and sys.dt == 0.5
    assert sys.ninputs == 5 + 2 and sys.noutputs == 5 + 2
    assert sys.input_labels[0] == "w[0]" and sys.input_labels[5] == "v[0]"
    assert sys.output_labels[4] == "x[4]" and sys.output_labels[6] == "u[1]"
    np.testing.assert_array_equal(sys.noise_cov, 1e-3 * np.eye(5))
    L = np.linalg.cholesky(scipy.linalg.block_diag(*d.controller_covs_))
    np.testing.assert_allclose(sys.D[5:, 5:], L, atol=1e-15)
    np.testing.assert_allclose(sys.C[5:], -d.global_gain(), atol=1e-15)
    np.testing.assert_allclose(sys.B[:, 5:], d.input_matrix() @ L, atol=1e-15)  # noise column
    np.testing.assert_array_equal(sys.B[:, :5], np.eye(5))
    T = np.arange(40) * 0.5
    resp = control.forced_response(sys, T, np.zeros((7, T.size)), X0=0.25 * np.ones(5))
    assert np.max(np.abs(resp.outputs[:5, -1])) < 1e-8
    # the loop's own stationary covariance gives the same KL rate (independent formula)
    Px = scipy.linalg.solve_discrete_lyapunov(sys.A, sys.B @ sys.B.T - sys.B[:, :5]
                                              @ sys.B[:, :5].T + 1e-3 * np.eye(5))
    Ku, G = d.global_gain(), scipy.linalg.block_diag(*d.controller_covs_)
    D = (0.5 * (np.trace(Px) / 1e-3 - 5 + 0)
         + 0.5 * (np.trace(G) / 0.1 - 2 + 2 * np.log(0.1) - np.linalg.slogdet(G)[1]
                  + np.trace(Ku @ Px @ Ku.T) / 0.1))
    assert d.kl_rate() == pytest.approx(D, rel=1e-10)


def test_closed_loop_refuses_dense_views_beyond_the_memory_budget():
    """C4: closed_loop() allocated 3.2 GB at n = 5000 and a raw MemoryError at 1e5."""
    A = fpd.cml_jacobian(100_000, 3.0, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(100_000) // 2, Gamma=0.1)
    d._K_flat = np.zeros(d._layout.gain_ptr[-1])              # a fit's storage, without one
    d._G_flat = np.tile(np.eye(1).ravel(), 50_000)
    d.gains_ = None
    with pytest.raises(fpd.SizeLimitError, match=r"closed_loop\(\) \(dense, n = 100000.*bytes"):
        d.closed_loop()
    with pytest.raises(fpd.SizeLimitError):
        d.closed_loop(memory_limit=10**6)


def test_centralised_design_at_scale_is_exact_or_refused():
    """C6: the dense centralised design is refused above its budget with an estimate; a
    spatially invariant network gets the exact circulant design instead."""
    S = networks.random_geometric_graph(1700, 6, rng=2)
    d = fpd.DistributedFPD.from_partition(networks.coupled_map_network(S, 3.9, 0.4), 1e-3,
                                          fpd.partition(S, block_size=4), B="node", Gamma=1e-3)
    with pytest.raises(fpd.SizeLimitError, match=r"n = 16\d\d exceeds max_n = 1500 \(about "
                       r"\d+ s estimated\).*not spatially invariant"):
        d.centralised_design()
    ring_d = fpd.DistributedFPD.from_partition(fpd.cml_jacobian(400, 3.9, 0.33, sparse=True),
                                               1e-3, np.arange(400) // 2, Gamma=0.1)
    dense = ring_d.centralised_design()
    circ = ring_d.centralised_design(max_n=100)
    assert isinstance(dense, fpd.FPDDesign) and isinstance(circ, fpd.CirculantDesign)
    assert circ.kl_rate == pytest.approx(dense.kl_rate, rel=1e-10)


def test_history_and_progress(capsys):
    d = fpd.DistributedFPD(ring(30, 3.0), 1e-3, blocks(30, 2)).fit(progress=True)
    assert "DistributedFPD rounds" in capsys.readouterr().err
    h = d.history_
    assert all(len(h[k]) == d.n_iter_ for k in ("residual", "spectral_radius", "time"))
    assert h["residual"][-1] < 1e-8 <= h["residual"][-2]
    assert np.all(h["spectral_radius"] < 1) and np.all(h["failed"] == 0)


# ---------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(own=[], B=np.ones((0, 1)), Gamma=1.0), fpd.FPDValueError, "own must contain"),
    (dict(own=[0.0, 1.0], B=np.ones((2, 1)), Gamma=1.0), fpd.FPDArgumentError,
     "own must be integer"),
    (dict(own=[1, 1], B=np.ones((2, 1)), Gamma=1.0), fpd.FPDValueError, r"repeat nodes, got \[1\]"),
    (dict(own=[-1, 0], B=np.ones((2, 1)), Gamma=1.0), fpd.FPDValueError, "non-negative"),
    (dict(own=[0, 1], B=np.ones((3, 1)), Gamma=1.0), fpd.FPDDimensionError,
     r"B must be \(2, \?\), got \(3, 1\)"),
    (dict(own=[0, 1], B=np.ones(2), Gamma=1.0), fpd.FPDDimensionError, "reshape"),
    (dict(own=[0, 1], B=np.ones((2, 1)), Gamma=-1.0), fpd.FPDValueError,
     "Gamma must be positive definite"),
    (dict(own=[0, 1], B=np.ones((2, 2)), Gamma=np.eye(3)), fpd.FPDDimensionError,
     r"Gamma must be \(2, 2\)"),
    (dict(own=[0, 1], B=[[np.nan], [1]], Gamma=1.0), fpd.FPDValueError, "B must be finite"),
    (dict(own=[0, 1], B=np.ones((2, 1)), Gamma=1.0, external=[1, 2]), fpd.FPDValueError,
     r"external must not contain own nodes, got \[1\]"),
    (dict(own=[0, 1], B=np.ones((2, 1)), Gamma=1.0, external=[3, 3]), fpd.FPDValueError,
     "external must not repeat"),
])
def test_subsystem_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.Subsystem(**kwargs)


def _sub(own, **kw):
    return fpd.Subsystem(own, np.ones((len(own), 1)), 1.0, **kw)


@pytest.mark.parametrize(("args", "kwargs", "exc", "match"), [
    ((np.eye(4), 1.0, [_sub([0, 1]), _sub([2, 7])]), {}, fpd.FPDValueError,
     r"subsystems\[1\]\.own contains node 7, outside the network's nodes 0\.\.3"),
    ((np.eye(4), 1.0, [_sub([0, 1], external=[9])]), {}, fpd.FPDValueError,
     r"subsystems\[0\]\.external contains node 9"),
    ((np.ones((3, 4)), 1.0, [_sub([0])]), {}, fpd.FPDDimensionError, "A must be square"),
    ((np.diag([1.0, np.nan]), 1.0, [_sub([0])]), {}, fpd.FPDValueError, "A must be finite"),
    ((np.eye(3), np.eye(2), [_sub([0])]), {}, fpd.FPDDimensionError,
     r"Sigma must be \(3, 3\)"),
    ((np.eye(3), np.ones(2), [_sub([0])]), {}, fpd.FPDDimensionError, r"Sigma must be \(3,\)"),
    ((np.eye(3), -1.0, [_sub([0])]), {}, fpd.FPDValueError, "positive variance"),
    ((np.eye(3), [1.0, 0.0, 1.0], [_sub([0])]), {}, fpd.FPDValueError, "finite and positive"),
    ((np.eye(3), scipy.sparse.csr_matrix(np.triu(np.ones((3, 3)))), [_sub([0])]), {},
     fpd.FPDValueError, "Sigma must be symmetric"),
    # U4: a dense Sigma that is not positive definite (blocks used may be)
    ((np.eye(3), np.array([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]]),
      [_sub([0]), _sub([1]), _sub([2])]), {}, fpd.FPDValueError,
     "Sigma must be positive definite"),
    ((np.eye(3), scipy.sparse.csr_matrix(np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]])),
      [_sub([0]), _sub([1, 2])]), {}, fpd.FPDValueError,
     "Sigma must be positive definite, got smallest eigenvalue -1 in the block of node 0"),
    ((np.eye(3), 5e-324, [_sub([0])]), {}, fpd.FPDValueError, "too close to singular"),
    ((np.eye(3), 1.0, []), {}, fpd.FPDValueError, "at least one Subsystem"),
    ((np.eye(3), 1.0, [_sub([0]), "x"]), {}, fpd.FPDArgumentError,
     r"subsystems\[1\] must be an fpd.Subsystem"),
    ((np.eye(3), 1.0, 5), {}, fpd.FPDArgumentError, "subsystems must be a sequence"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(halo=-1), fpd.FPDValueError, "halo"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(halo=True), fpd.FPDArgumentError, "halo"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(external_weight=-0.5), fpd.FPDValueError,
     "external_weight"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(external_weight=True), fpd.FPDArgumentError,
     "external_weight"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(dt=0), fpd.FPDArgumentError, "dt must be"),
    ((np.eye(3), None, [_sub([0])]), {}, fpd.FPDArgumentError, "Sigma must be"),
    ((control.ss(np.eye(2), np.ones((2, 1)), np.eye(2), 0, dt=1), 1.0, [_sub([0])]), {},
     fpd.FPDArgumentError, "pass sys.A"),
])
def test_distributed_validation(args, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.DistributedFPD(*args, **kwargs)


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(init="zeros"), fpd.FPDArgumentError, "init must be one of 'zero', 'random'"),
    (dict(solver="qz"), fpd.FPDArgumentError, "solver must be one of"),
    (dict(max_iter=0), fpd.FPDValueError, "max_iter"),
    (dict(max_iter=2.0), fpd.FPDArgumentError, "max_iter"),
    (dict(tol=-1.0), fpd.FPDValueError, "tol"),
    (dict(tol=True), fpd.FPDArgumentError, "tol"),
    (dict(damping=0.0), fpd.FPDValueError, "damping"),
    (dict(damping=1.5), fpd.FPDValueError, "damping"),
    (dict(damping=True), fpd.FPDArgumentError, "damping"),
    (dict(adaptive="yes"), fpd.FPDArgumentError, "adaptive"),
    (dict(timeout=0), fpd.FPDValueError, "timeout"),
    (dict(track_radius=-1), fpd.FPDValueError, "track_radius"),
    (dict(executor=object()), fpd.FPDArgumentError, "executor must have"),
    (dict(rng="seed"), fpd.FPDArgumentError, "rng must be"),
])
def test_fit_validation(kwargs, exc, match):
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    with pytest.raises(exc, match=match):
        d.fit(**kwargs)


def test_unfitted_views_raise():
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    for view in (d.global_gain, d.closed_loop, d.spectral_radius, d.kl_rate):
        with pytest.raises(fpd.FPDValueError, match=r"call fit\(\) first"):
            view()
    assert d.input_matrix().shape == (6, 3)               # structural: available before fit
    with pytest.raises(fpd.FPDArgumentError, match="subsystem index"):
        d.local_problem(5)
    with pytest.raises(fpd.FPDDimensionError, match=r"model must be \(4, 4\)"):
        d.local_problem(0, model=np.eye(3))


# ---------------------------------------------------------------------------------------------
# Subsystem and SubsystemTable (fpd_control.subsystem): forms, stored values, messages
# (mutation-testing pass, branch mut-b)


def _table_arrays(t):
    from dataclasses import fields
    return {f.name: getattr(t, f.name) for f in fields(t)}


def _spd_stack(rng, k, m):
    X = rng.standard_normal((k, m, m))
    return X @ np.swapaxes(X, 1, 2) + m * np.eye(m)


def test_subsystem_repr_and_scalar_own():
    sub = fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0)
    assert repr(sub) == "Subsystem(own=[0, 1], m=1, external=halo)"
    sub = fpd.Subsystem([0, 1], np.ones((2, 2)), np.eye(2), external=[5, 3])
    assert repr(sub) == "Subsystem(own=[0, 1], m=2, external=[3, 5])"
    assert fpd.Subsystem(7, 1.0, 1.0).own.tolist() == [7]          # a scalar: one node


def test_from_partition_every_form_equals_the_list_of_subsystems():
    """A (k, b, m) actuator stack, one (m, m) Gamma for all blocks and a (k, m, m) Gamma stack
    give the table of the equivalent list of Subsystem objects: the same flat arrays (types
    included), Gamma blocks exactly symmetric (an asymmetry at rounding level is averaged
    out), their inverses those of numpy.linalg.inv, and nothing stored for halo externals."""
    from fpd_control.subsystem import SubsystemTable
    rng = np.random.default_rng(0)
    labels = np.array([2, 2, 0, 0, -1, 5, 5])               # blocks 0, 2, 5; node 4 unowned
    own = [[2, 3], [0, 1], [5, 6]]
    Bs = rng.standard_normal((3, 2, 2))
    G2 = np.array([[2.0, 0.5], [0.5, 1.0]])
    Gs = _spd_stack(rng, 3, 2)
    Gs_noisy = Gs.copy()
    Gs_noisy[1, 0, 1] *= 1 + 1e-13                          # relative asymmetry 1e-13: accepted
    for B, Gamma, Gamma_list in [(Bs, G2, [G2] * 3), (Bs, Gs_noisy, list(Gs)),
                                 ("node", Gs, list(Gs))]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            table = SubsystemTable.from_partition(labels, B=B, Gamma=Gamma)
        B_list = [np.eye(2)] * 3 if isinstance(B, str) else list(Bs)
        ref = SubsystemTable.from_subsystems(
            [fpd.Subsystem(o, Bi, Gi) for o, Bi, Gi in zip(own, B_list, Gamma_list)])
        got, want = _table_arrays(table), _table_arrays(ref)
        for name in got:
            assert got[name].dtype == want[name].dtype, name
            assert got[name].shape == want[name].shape, name
            np.testing.assert_allclose(got[name], want[name], rtol=1e-12, err_msg=name)
        G = table.Gamma_flat.reshape(3, 2, 2)
        Ginv = table.Gamma_inv_flat.reshape(3, 2, 2)
        np.testing.assert_array_equal(G, np.swapaxes(G, 1, 2))
        np.testing.assert_array_equal(Ginv, np.swapaxes(Ginv, 1, 2))
        np.testing.assert_allclose(Ginv, np.linalg.inv(np.stack(Gamma_list)), rtol=1e-12)
        np.testing.assert_allclose(table.subsystem(2).B, B_list[2])
    # one block: one Gamma for all blocks
    one = SubsystemTable.from_partition([0, 0], B=np.ones((2, 2)), Gamma=G2)
    np.testing.assert_allclose(one.Gamma_inv_flat, np.linalg.inv(G2).ravel(), rtol=1e-12)
    # a 1-D actuator (a list too) is one column for every block
    col = SubsystemTable.from_partition(np.arange(6) // 2, B=[1.0, 2.0])
    np.testing.assert_array_equal(col.B_flat, np.tile([1.0, 2.0], 3))
    # the defaults: one broadcast actuator per block, Gamma = 1
    default = SubsystemTable.from_partition([0, 0, 1])
    assert default.B_flat.tolist() == [1.0, 1.0, 1.0] and default.Gamma_flat.tolist() == [1, 1]
    # from_subsystems takes one Subsystem, a table, or a sequence
    sub = fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0)
    assert SubsystemTable.from_subsystems(sub).count == 1
    assert SubsystemTable.from_subsystems(one) is one


def _gamma_stack(k=3, m=1):
    return np.stack([np.eye(m)] * k)


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(B=np.ones((2, 2, 1))), fpd.FPDDimensionError,
     r"^B as a stack must be \(3, b, m\) for 3 blocks of b nodes, got shape \(2, 2, 1\) "
     r"\(block sizes \[2\]\)$"),
    (dict(B=np.ones((3, 3, 1))), fpd.FPDDimensionError, r"^B as a stack must be \(3, b, m\)"),
    (dict(B=np.full((3, 2, 1), np.nan)), fpd.FPDValueError,
     r"^B must be finite, got NaN or Inf entries$"),
    (dict(B=np.ones((3, 2, 1, 1))), fpd.FPDDimensionError,
     r"^B must be a \(b, m\) array, a \(k, b, m\) stack, 'broadcast' or 'node', got shape "
     r"\(3, 2, 1, 1\)$"),
    (dict(B=[np.ones((2, 1)), np.ones((3, 1)), np.ones((2, 1))]), fpd.FPDDimensionError,
     r"^B\[1\] must be \(2, \?\), got \(3, 1\)$"),
    (dict(B={"a": 1}), fpd.FPDArgumentError,
     r"^B must be 'broadcast', 'node', a \(b, m\) array or one array per block"),
    (dict(labels="abc"), fpd.FPDArgumentError,
     r"^labels must be a 1-D array of integer block labels, got entries of type"),
    (dict(labels=[]), fpd.FPDDimensionError,
     r"^labels must be a non-empty 1-D array, got shape \(0,\)$"),
    (dict(labels=[0.5, 1.0]), fpd.FPDArgumentError,
     r"^labels must be integers \(the block of each node\)$"),
    (dict(Gamma=True), fpd.FPDArgumentError,
     r"^Gamma must be a positive variance or SPD matrices, got True$"),
    (dict(Gamma=0.0), fpd.FPDValueError, r"^Gamma must be a positive variance, got 0.0$"),
    (dict(Gamma=5e-324), fpd.FPDValueError,
     r"^Gamma is too close to singular: its inverse overflows"),
    (dict(Gamma="big"), fpd.FPDArgumentError,
     r"^Gamma must be a variance or SPD matrices, got entries of type"),
    (dict(B="node", Gamma=np.ones((2, 3))), fpd.FPDDimensionError,
     r"^Gamma must be square, got \(2, 3\)$"),
    (dict(Gamma=np.ones((3, 2))), fpd.FPDDimensionError,
     r"^Gamma of shape \(3, 2\) fits blocks of 3 inputs, but the blocks have \[1\] inputs; "
     r"give one Gamma per block$"),
    (dict(B="node", Gamma=[[1.0, 2.0], [2.0, 1.0]]), fpd.FPDValueError,
     r"^Gamma must be positive definite"),
    (dict(Gamma=_gamma_stack(k=2)), fpd.FPDDimensionError,
     r"^Gamma as a stack must be \(3, m, m\), got shape \(2, 1, 1\)$"),
    (dict(Gamma=_gamma_stack(m=2)), fpd.FPDDimensionError,
     r"^Gamma as a stack must be \(3, m, m\), got shape \(3, 2, 2\)$"),
    (dict(B="node", Gamma=_gamma_stack(m=2)[:, :, :1]), fpd.FPDDimensionError,
     r"^Gamma as a stack must be \(3, m, m\), got shape \(3, 2, 1\)$"),
    (dict(Gamma=np.ones(3)), fpd.FPDDimensionError,
     r"^Gamma must be a scalar, an \(m, m\) matrix or a \(k, m, m\) stack, got shape \(3,\)$"),
    (dict(Gamma=np.stack([np.eye(1), np.eye(1), np.full((1, 1), np.inf)])), fpd.FPDValueError,
     r"^Gamma must be finite, got NaN or Inf entries$"),
    (dict(B="node", Gamma=np.stack([np.eye(2), [[1.0, 0.0], [1e-6, 1.0]], np.eye(2)])),
     fpd.FPDValueError, r"^Gamma\[1\] must be symmetric$"),
    (dict(B="node", Gamma=np.stack([1e6 * np.eye(2), 1e-6 * np.array([[1.0, 1e-8], [0.0, 1.0]]),
                                    np.eye(2)])),
     fpd.FPDValueError, r"^Gamma\[1\] must be symmetric$"),     # relative to each block
    (dict(B="node", Gamma=np.stack([np.eye(2), np.eye(2), [[1.0, 2.0], [2.0, 1.0]]])),
     fpd.FPDValueError, r"^Gamma\[2\] must be positive definite, got smallest eigenvalue -1$"),
])
def test_subsystem_table_validation_messages(kwargs, exc, match):
    """SubsystemTable.from_partition names the argument, the block and what is wrong."""
    from fpd_control.subsystem import SubsystemTable
    kw = dict(labels=np.arange(6) // 2, B="broadcast", Gamma=1.0)
    kw.update(kwargs)
    labels = kw.pop("labels")
    with pytest.raises(exc, match=match):
        SubsystemTable.from_partition(labels, **kw)


def test_subsystem_table_symmetry_tolerance_is_relative_to_each_block():
    """An asymmetry of 1e-12 relative to a block of scale 1e6 is rounding (accepted and
    averaged out), while the same relative asymmetry 1e-8 is refused (previous case)."""
    from fpd_control.subsystem import SubsystemTable
    big = 1e6 * np.array([[2.0, 1.0 + 1e-12], [1.0, 2.0]])
    t = SubsystemTable.from_partition(np.arange(6) // 2, B="node",
                                      Gamma=np.stack([np.eye(2), big, np.eye(2)]))
    np.testing.assert_allclose(t.Gamma_flat[4:8], ((big + big.T) / 2).ravel(), rtol=1e-15)


@pytest.mark.parametrize(("subsystems", "exc", "match"), [
    (5, fpd.FPDArgumentError, r"^subsystems must be a sequence of fpd.Subsystem, got int$"),
    ([], fpd.FPDValueError, r"^subsystems must contain at least one Subsystem, got none$"),
    ([fpd.Subsystem([0], 1.0, 1.0), "x"], fpd.FPDArgumentError,
     r"^subsystems\[1\] must be an fpd.Subsystem, got str$"),
])
def test_subsystem_table_from_subsystems_messages(subsystems, exc, match):
    from fpd_control.subsystem import SubsystemTable
    with pytest.raises(exc, match=match):
        SubsystemTable.from_subsystems(subsystems)

"""Tests of fpd_control.distributed (DistributedFPD, Subsystem) and fpd_control.riccati."""

import concurrent.futures
import time
import warnings

import control
import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from strategies import network_problems, random_spd, random_stabilizable

import fpd_control as fpd
from fpd_control import distributed
from fpd_control.riccati import solve_riccati, solve_riccati_batched


def ring(L, a, eps=0.33, sparse=False):
    """Linearised coupled map lattice: alpha ((1 - 2 eps) I + eps (S + S')), alpha = 2 - a."""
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


# ---------------------------------------------------------------------------------------------
# Global design as the special case of one subsystem


@pytest.mark.parametrize("seed", range(4))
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
    assert dist.converged_ and dist.n_iter_ == 1
    np.testing.assert_array_equal(dist.gains_[0], K)                       # exactly
    np.testing.assert_array_equal(dist.controller_covs_[0], design.controller_cov)
    np.testing.assert_array_equal(dist.windows_[0], np.arange(n))
    Kg = dist.global_gain()
    assert scipy.sparse.issparse(Kg) == sparse
    np.testing.assert_array_equal(Kg.toarray() if sparse else Kg, K)
    assert dist.kl_rate() == pytest.approx(design.kl_rate, rel=1e-10)
    assert dist.centralised_design().kl_rate == pytest.approx(design.kl_rate, rel=1e-12)
    assert dist.spectral_radius() == pytest.approx(np.max(np.abs(E)), rel=1e-10)


# ---------------------------------------------------------------------------------------------
# The paper's L = 5 example (§IV-C)


def test_paper_example_converges_to_a_seed_independent_stable_fixed_point():
    A = ring(5, 3.0)
    fits = [fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(init="random", rng=seed)
            for seed in range(5)]
    fits.append(fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit())     # open-loop start
    ref = fits[0]
    np.testing.assert_array_equal(ref.windows_[0], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(ref.windows_[1], [2, 3, 4, 0, 1])
    for d in fits:
        assert d.converged_ and d.n_iter_ <= 10
        assert d.history_["residual"][-1] < 1e-8
        # fixed point independent of the start to 1e-7 (tol 1e-8, contraction ~ 0.02/round)
        for i in range(2):
            np.testing.assert_allclose(d.gains_[i], ref.gains_[i], rtol=0, atol=1e-7)
        assert d.spectral_radius() == pytest.approx(0.5654, abs=1e-4)       # math.md: 0.565
    # the fixed point of math.md §4, mirror symmetric (C_i = -K_i)
    K1 = -np.array([[0.22017, 0.33473, 0.22286, 0.11080, 0.10813]])
    np.testing.assert_allclose(ref.gains_[0], K1, atol=1e-5)
    np.testing.assert_allclose(ref.gains_[1], K1[:, [2, 1, 0, 4, 3]], atol=1e-5)
    assert 0 < ref.kl_rate() / ref.centralised_design().kl_rate - 1 < 0.05


def test_paper_example_external_rows_are_the_neighbours_closed_loop_rows():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(init="random", rng=1, tol=1e-12)
    W1, W2 = d.windows_
    cl1 = d.local_models_[0] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[0]   # A_1 - B_1 K_1
    cl2 = d.local_models_[1] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[1]
    perm = np.argsort(W2)[W1]        # W_1 columns -> positions in W_2
    # nodes 3, 4 are external to subsystem 1 and owned by subsystem 2 (its rows 1, 2)
    np.testing.assert_allclose(d.local_models_[0][3:], cl2[1:3][:, perm], atol=1e-10)
    # nodes 0, 1 are external to subsystem 2 and owned by subsystem 1 (its rows 0, 1)
    np.testing.assert_allclose(d.local_models_[1][3:], cl1[0:2][:, np.argsort(W1)[W2]],
                               atol=1e-10)
    # own rows are the exact rows of A
    np.testing.assert_array_equal(d.local_models_[0][:3], A[np.ix_(W1[:3], W1)])


def test_overlapping_ownership_sums_both_controls_in_the_global_loop():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(init="random", rng=0)
    Acl = A.copy()
    for i, W in enumerate(d.windows_):
        Bw = np.zeros((5, 1))
        Bw[W[:3]] = 1.0
        E = np.eye(5)[W]                       # E_i selects W_i
        Acl -= Bw @ d.gains_[i] @ E
    sys = d.closed_loop()
    np.testing.assert_allclose(sys.A, Acl, atol=1e-14)
    np.testing.assert_allclose(sys.A, A - d.input_matrix() @ d.global_gain(), atol=1e-14)
    assert np.max(np.abs(np.linalg.eigvals(Acl))) == pytest.approx(d.spectral_radius(), 1e-12)


# ---------------------------------------------------------------------------------------------
# Rings (math.md §4 table)


@pytest.mark.parametrize(("a", "ratio_table"), [(3.0, 1.0004), (3.9, 1.0073)])
def test_ring_blocks_of_two_match_the_centralised_design(a, ratio_table):
    A = ring(30, a)
    d = fpd.DistributedFPD(A, 1e-3, blocks(30, 2), halo=1).fit(init="random", rng=0)
    assert d.converged_ and d.n_iter_ <= 10
    rho = d.spectral_radius()
    assert rho < 1
    ratio = d.kl_rate() / d.centralised_design().kl_rate
    assert 1 - 1e-12 <= ratio <= 1.01
    assert ratio == pytest.approx(ratio_table, abs=1e-4)       # the measured figure


def test_ring_blocks_of_three_are_never_reported_as_success():
    """One symmetric actuator per 3-node block cannot reach the antisymmetric mode (a=3.9)."""
    A = ring(30, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(30, 3))
    with pytest.warns(fpd.ConvergenceWarning, match="did not converge"):
        d.fit(init="random", rng=0, max_iter=30)
    assert not d.converged_ and d.n_iter_ <= 30
    assert d.spectral_radius() > 1
    assert d.history_["spectral_radius"][-1] > 1


def test_open_loop_start_of_the_chaotic_ring_names_subsystem_round_and_mode():
    with pytest.raises(fpd.NotStabilizableError,
                       match=r"subsystem 0 in round 1 .*-1\.0335.*external nodes \[2, 29\]"):
        fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(init="open-loop")


def test_converged_but_globally_unstable_design_warns():
    """Windows that ignore a strong coupling: every local design is stable, A_cl is not."""
    A = np.array([[0.0, 3.0], [3.0, 0.0]])
    subs = [fpd.Subsystem([0], [[1.0]], 1.0, external=[]),
            fpd.Subsystem([1], [[1.0]], 1.0, external=[])]
    with pytest.warns(UserWarning, match="own node 0 to nodes \\[1\\]"):
        d = fpd.DistributedFPD(A, 1.0, subs)
    with pytest.warns(UserWarning, match="not Schur stable \\(spectral radius 3\\)"):
        d.fit()
    assert d.converged_ and d.spectral_radius() == pytest.approx(3.0)
    assert d.kl_rate() == np.inf


def test_failure_in_a_later_round_names_that_round(monkeypatch):
    def failing(A, B, Q, R, *, method=None, what="(A, B)"):
        if what == "subsystem 1 in round 2":
            raise fpd.DesignError(f"the Riccati equation of {what} could not be solved: test")
        return solve_riccati(A, B, Q, R, method=method, what=what)

    monkeypatch.setattr(distributed, "solve_riccati", failing)
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    with pytest.warns(fpd.ConvergenceWarning, match=r"subsystem 1 in round 2 could not .*"
                      r"stopped after 1 rounds"):
        d.fit(solver="dare")
    assert not d.converged_ and d.n_iter_ == 1
    ref = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2)).fit(solver="dare", max_iter=1)
    np.testing.assert_array_equal(d.global_gain(), ref.global_gain())   # round 1's gains


@pytest.mark.parametrize("solver", ["dare", "batched"])
def test_error_translation_is_the_same_for_both_solvers(solver):
    with pytest.raises(fpd.NotStabilizableError, match="subsystem 0 in round 1") as info:
        fpd.DistributedFPD(ring(12, 3.9), 1e-3, blocks(12, 2)).fit(solver=solver)
    assert abs(info.value.eigenvalue) > 1


def test_damping_reaches_the_same_fixed_point():
    A = ring(30, 3.9)
    d1 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0, tol=1e-10)
    d2 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0, tol=1e-10,
                                                        damping=0.6)
    assert d2.converged_ and d2.n_iter_ > d1.n_iter_
    for K1, K2 in zip(d1.gains_, d2.gains_, strict=True):
        np.testing.assert_allclose(K1, K2, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# Random networks


@settings(max_examples=40, deadline=None)
@given(network_problems(max_n=10, max_parts=4))
def test_random_partitions_of_stable_networks_converge_to_stable_loops(problem):
    A, Sigma, parts = problem
    subs = [fpd.Subsystem(own, B, G) for own, B, G in parts]
    with warnings.catch_warnings():
        warnings.simplefilter("error", fpd.ConvergenceWarning)
        d = fpd.DistributedFPD(A, Sigma, subs).fit()
    assert d.converged_
    assert d.spectral_radius() < 1
    # dense and sparse A give the same result, exactly
    ds = fpd.DistributedFPD(scipy.sparse.csr_matrix(A), Sigma, subs).fit()
    for K1, K2 in zip(d.gains_, ds.gains_, strict=True):
        np.testing.assert_array_equal(K1, K2)
    np.testing.assert_array_equal(ds.global_gain().toarray(), d.global_gain())


def test_dense_and_sparse_rings_agree_exactly_and_sigma_forms_agree():
    subs = blocks(30, 2)
    fits = [fpd.DistributedFPD(ring(30, 3.9, sparse=sp), Sig, subs).fit(init="random", rng=3)
            for sp, Sig in [(False, 1e-3), (True, 1e-3), (True, np.full(30, 1e-3))]]
    for d in fits[1:]:
        assert d.n_iter_ == fits[0].n_iter_
        for K1, K2 in zip(fits[0].gains_, d.gains_, strict=True):
            np.testing.assert_array_equal(K1, K2)
    # a dense or sparse Sigma goes through the Cholesky inverse: equal to rounding
    for Sig in (1e-3 * np.eye(30), 1e-3 * scipy.sparse.eye(30, format="csr")):
        dd = fpd.DistributedFPD(ring(30, 3.9), Sig, subs).fit(init="random", rng=3)
        for K1, K2 in zip(fits[0].gains_, dd.gains_, strict=True):
            np.testing.assert_allclose(K1, K2, rtol=1e-11)
    assert scipy.sparse.issparse(fits[1].input_matrix())
    assert isinstance(fits[0].input_matrix(), np.ndarray)


def test_unowned_external_nodes_keep_their_open_loop_rows():
    A = ring(8, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, [fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1)])
    d.fit(init="random", rng=0)
    W = d.windows_[0]
    np.testing.assert_array_equal(W, [0, 1, 2, 7])
    np.testing.assert_array_equal(d.local_models_[0], A[np.ix_(W, W)])
    assert d.converged_ and d.n_iter_ == 1          # no messages: one round
    assert d.spectral_radius() < 1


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
    np.testing.assert_allclose(d.gains_[0], K, rtol=1e-12)


def test_halo_two_and_windows_of_a_sparse_lattice():
    d = fpd.DistributedFPD(ring(20, 3.0, sparse=True), 1e-3, blocks(20, 2), halo=2)
    d.fit(init="random", rng=0)
    np.testing.assert_array_equal(d.windows_[3], [6, 7, 4, 5, 8, 9])
    assert d.converged_ and d.spectral_radius() < 1


# ---------------------------------------------------------------------------------------------
# Global views


def test_closed_loop_state_space_conventions():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems(), dt=0.5).fit(init="random", rng=0)
    sys = d.closed_loop()
    assert isinstance(sys, control.StateSpace) and sys.dt == 0.5
    assert sys.ninputs == 5 + 2 and sys.noutputs == 5 + 2
    assert sys.input_labels[0] == "w[0]" and sys.input_labels[5] == "v[0]"
    assert sys.output_labels[4] == "x[4]" and sys.output_labels[6] == "u[1]"
    np.testing.assert_array_equal(sys.noise_cov, 1e-3 * np.eye(5))
    L = np.linalg.cholesky(scipy.linalg.block_diag(*d.controller_covs_))
    np.testing.assert_allclose(sys.D[5:, 5:], L, atol=1e-15)
    np.testing.assert_allclose(sys.C[5:], -d.global_gain(), atol=1e-15)
    # noise-free response from x0 = 0.25 decays to the origin
    T = np.arange(40) * 0.5
    resp = control.forced_response(sys, T, np.zeros((7, T.size)), X0=0.25 * np.ones(5))
    assert np.max(np.abs(resp.outputs[:5, -1])) < 1e-8
    # the stationary covariance of the loop reproduces kl_rate's state part (math.md §3)
    G = scipy.linalg.block_diag(*d.controller_covs_)
    Px = scipy.linalg.solve_discrete_lyapunov(sys.A, sys.B @ scipy.linalg.block_diag(
        1e-3 * np.eye(5), np.eye(2)) @ sys.B.T)
    D = fpd.kl_rate(A, d.input_matrix(), d.global_gain(), G, Sigma=1e-3 * np.eye(5),
                    Gamma=0.1 * np.eye(2))
    assert d.kl_rate() == pytest.approx(D, rel=1e-12)
    assert np.all(np.linalg.eigvalsh(Px) > 0)


def test_spectral_radius_by_arpack_matches_dense(monkeypatch):
    d = fpd.DistributedFPD(ring(40, 3.9, sparse=True), 1e-3, blocks(40, 2))
    d.fit(init="random", rng=0)
    dense = d.spectral_radius()
    monkeypatch.setattr(distributed, "DENSE_EIG_MAX_N", 10)
    assert d.spectral_radius() == pytest.approx(dense, rel=1e-3)


def test_history_and_progress(capsys):
    d = fpd.DistributedFPD(ring(30, 3.0), 1e-3, blocks(30, 2))
    d.fit(init="random", rng=0, progress=True)
    assert "DistributedFPD rounds" in capsys.readouterr().err
    h = d.history_
    assert all(len(h[k]) == d.n_iter_ for k in ("residual", "spectral_radius", "time"))
    assert h["residual"][-1] < 1e-8 <= h["residual"][-2]
    assert np.all(h["spectral_radius"] < 1)


def test_dense_limits_are_enforced(monkeypatch):
    d = fpd.DistributedFPD(ring(12, 3.0), 1e-3, blocks(12, 2)).fit(init="random", rng=0)
    monkeypatch.setattr(distributed, "DENSE_KL_MAX_N", 10)
    with pytest.raises(fpd.FPDValueError, match="DENSE_KL_MAX_N"):
        d.kl_rate()
    with pytest.raises(fpd.FPDValueError, match="DENSE_KL_MAX_N"):
        d.centralised_design()


# ---------------------------------------------------------------------------------------------
# Executors


@pytest.fixture(scope="module")
def dask_client():
    distributed_ = pytest.importorskip("dask.distributed")
    start = time.perf_counter()
    # Real worker processes: jobs and results cross process boundaries (pickled), as on a
    # multi-machine cluster.
    cluster = distributed_.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
    client = distributed_.Client(cluster)
    assert time.perf_counter() - start < 30
    yield client
    client.close()
    cluster.close()


def _assert_same_fit(d1, d2):
    assert d1.n_iter_ == d2.n_iter_
    np.testing.assert_array_equal(d1.history_["residual"], d2.history_["residual"])
    for K1, K2 in zip(d1.gains_, d2.gains_, strict=True):
        np.testing.assert_array_equal(K1, K2)
    for G1, G2 in zip(d1.controller_covs_, d2.controller_covs_, strict=True):
        np.testing.assert_array_equal(G1, G2)


@pytest.mark.parametrize("solver", ["dare", "batched"])
def test_dask_executor_equals_serial(dask_client, solver):
    A = ring(60, 3.9, sparse=True)
    serial = fpd.DistributedFPD(A, 1e-3, blocks(60, 2)).fit(init="random", rng=0,
                                                            solver=solver)
    par = fpd.DistributedFPD(A, 1e-3, blocks(60, 2)).fit(init="random", rng=0, solver=solver,
                                                         executor=dask_client)
    _assert_same_fit(serial, par)


def test_dask_executor_reports_local_failures(dask_client):
    with pytest.raises(fpd.NotStabilizableError, match="subsystem 0 in round 1"):
        fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(executor=dask_client)


class _SubmitOnly:
    """An executor offering only ``submit`` (futures with ``result()``)."""

    def __init__(self, pool):
        self.pool = pool

    def submit(self, fn, *args):
        return self.pool.submit(fn, *args)


def test_concurrent_futures_executors_equal_serial():
    A = ring(30, 3.9)
    serial = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0)
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        for ex in (pool, _SubmitOnly(pool)):
            par = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0,
                                                                 executor=ex)
            _assert_same_fit(serial, par)


# ---------------------------------------------------------------------------------------------
# Batched Riccati solver


def _random_stack(rng, N, n, m, singular_Q=False):
    A = rng.standard_normal((N, n, n))
    rho = np.abs(np.linalg.eigvals(A)).max(axis=1)
    A *= (rng.uniform(0.3, 1.4, N) / rho)[:, None, None]
    B = rng.standard_normal((N, n, m))
    X = rng.standard_normal((N, n, n))
    Q = X @ np.swapaxes(X, 1, 2) / n + 0.1 * np.eye(n)
    if singular_Q:
        Q[:, n // 2:, :] = 0.0
        Q[:, :, n // 2:] = 0.0
    Y = rng.standard_normal((N, m, m))
    R = Y @ np.swapaxes(Y, 1, 2) / m + 0.5 * np.eye(m)
    sym = lambda M: (M + np.swapaxes(M, 1, 2)) / 2                      # noqa: E731
    return A, B, sym(Q), sym(R)


@pytest.mark.parametrize(("n", "m", "singular_Q"), [(2, 1, False), (5, 2, False),
                                                    (6, 1, True), (4, 3, True)])
def test_batched_riccati_equals_solve_riccati(n, m, singular_Q):
    rng = np.random.default_rng(n * 10 + m)
    A, B, Q, R = _random_stack(rng, 120, n, m, singular_Q)
    K, P, E = solve_riccati_batched(A, B, Q, R)
    assert np.all(np.abs(E) < 1)
    for k in range(A.shape[0]):
        Kd, Pd, _ = solve_riccati(A[k], B[k], Q[k], R[k])
        assert np.linalg.norm(P[k] - Pd) <= 1e-10 * np.linalg.norm(Pd)
        assert np.linalg.norm(K[k] - Kd) <= 1e-10 * max(np.linalg.norm(Kd), 1e-300)


def test_batched_riccati_falls_back_and_names_the_failing_problem():
    rng = np.random.default_rng(5)
    A, B, Q, R = _random_stack(rng, 8, 3, 1)
    # max_iter=1: no problem converges, all go through solve_riccati (exactly its result)
    K, P, _ = solve_riccati_batched(A, B, Q, R, max_iter=1)
    Kd, Pd, _ = solve_riccati(A[3], B[3], Q[3], R[3])
    np.testing.assert_array_equal(K[3], Kd)
    # problem 6: an unstable mode that B cannot reach
    A[6] = np.diag([1.5, 0.2, 0.1])
    B[6] = np.array([[0.0], [1.0], [1.0]])
    with pytest.raises(fpd.NotStabilizableError, match="block 6 is not stabilisable.*1.5"):
        solve_riccati_batched(A, B, Q, R, names=[f"block {k}" for k in range(8)])
    with pytest.raises(fpd.FPDDimensionError, match="R must be a stack"):
        solve_riccati_batched(A, B, Q, R[:, :, :0])


def test_fit_batched_equals_dare_on_a_lattice():
    A = ring(200, 3.9, sparse=True)                   # 100 subsystems: 'auto' batches
    d_auto = fpd.DistributedFPD(A, 1e-3, blocks(200, 2)).fit(init="random", rng=0)
    d_dare = fpd.DistributedFPD(A, 1e-3, blocks(200, 2)).fit(init="random", rng=0,
                                                             solver="dare")
    assert d_auto.n_iter_ == d_dare.n_iter_ and d_auto.converged_
    for K1, K2 in zip(d_auto.gains_, d_dare.gains_, strict=True):
        np.testing.assert_allclose(K1, K2, rtol=1e-10, atol=1e-12)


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
    ((scipy.sparse.csr_matrix(np.ones((3, 4))), 1.0, [_sub([0])]), {}, fpd.FPDDimensionError,
     "A must be square"),
    ((np.diag([1.0, np.nan]), 1.0, [_sub([0])]), {}, fpd.FPDValueError, "A must be finite"),
    ((scipy.sparse.csr_matrix(np.diag([1.0, np.inf])), 1.0, [_sub([0])]), {},
     fpd.FPDValueError, "A must be finite"),
    ((np.eye(3), np.eye(2), [_sub([0])]), {}, fpd.FPDDimensionError,
     r"Sigma must be \(3, 3\)"),
    ((np.eye(3), np.ones(2), [_sub([0])]), {}, fpd.FPDDimensionError, r"Sigma must be \(3,\)"),
    ((np.eye(3), -1.0, [_sub([0])]), {}, fpd.FPDValueError, "positive variance"),
    ((np.eye(3), [1.0, 0.0, 1.0], [_sub([0])]), {}, fpd.FPDValueError, "finite and positive"),
    ((np.eye(3), scipy.sparse.csr_matrix(np.eye(2)), [_sub([0])]), {}, fpd.FPDDimensionError,
     r"Sigma must be \(3, 3\)"),
    ((np.eye(3), scipy.sparse.csr_matrix(np.triu(np.ones((3, 3)))), [_sub([0])]), {},
     fpd.FPDValueError, "Sigma must be symmetric"),
    ((np.eye(3), np.diag([1.0, -1.0, 1.0]), [_sub([0]), _sub([1, 2])]), {}, fpd.FPDValueError,
     "Sigma\\[own, own\\] of subsystem 1 must be positive definite"),
    ((np.eye(3), 1.0, []), {}, fpd.FPDValueError, "at least one Subsystem"),
    ((np.eye(3), 1.0, [_sub([0]), "x"]), {}, fpd.FPDArgumentError,
     r"subsystems\[1\] must be an fpd.Subsystem"),
    ((np.eye(3), 1.0, 5), {}, fpd.FPDArgumentError, "subsystems must be a sequence"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(halo=-1), fpd.FPDArgumentError, "halo"),
    ((np.eye(3), 1.0, [_sub([0])]), dict(dt=0), fpd.FPDArgumentError, "dt must be"),
    ((np.eye(3), None, [_sub([0])]), {}, fpd.FPDArgumentError, "Sigma must be"),
])
def test_distributed_validation(args, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.DistributedFPD(*args, **kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(init="zeros"), "init must be one of 'open-loop', 'random'"),
    (dict(solver="qz"), "solver must be one of"),
    (dict(max_iter=0), "max_iter"),
    (dict(tol=-1.0), "tol"),
    (dict(damping=0.0), "damping"),
    (dict(damping=1.5), "damping"),
    (dict(executor=object()), "executor must have"),
    (dict(rng="seed"), "rng must be"),
])
def test_fit_validation(kwargs, match):
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    with pytest.raises(fpd.FPDArgumentError, match=match):
        d.fit(**kwargs)


def test_unfitted_views_raise():
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    for view in (d.global_gain, d.closed_loop, d.spectral_radius, d.kl_rate):
        with pytest.raises(fpd.FPDValueError, match=r"call fit\(\) first"):
            view()
    assert d.input_matrix().shape == (6, 3)               # structural: available before fit
    with pytest.raises(fpd.FPDArgumentError, match="subsystem index"):
        d.local_problem(5)


def test_tiny_damping_is_not_mistaken_for_convergence():
    # with damping beta the gains move ~beta * (distance to the fixed point) per round: the
    # stopping test scales with beta, so a crawl is reported as non-convergence
    A = fpd.cml_jacobian(5, 3.0, 0.33)
    subs = [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
            fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1)]
    ref = fpd.DistributedFPD(A, 1e-3, subs).fit()
    with pytest.warns(fpd.ConvergenceWarning, match="did not converge"):
        slow = fpd.DistributedFPD(A, 1e-3, subs).fit(damping=1e-6, max_iter=20)
    assert not slow.converged_
    assert np.max(np.abs(slow.gains_[0] - ref.gains_[0])) > 1e-4


def test_large_networks_check_the_final_spectral_radius():
    import fpd_control.distributed as dmod

    A = ring(30, 3.9)
    small = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0)
    old = dmod.HISTORY_RHO_MAX_N
    try:
        dmod.HISTORY_RHO_MAX_N = 10                    # pretend the network is large
        big = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(init="random", rng=0)
        with pytest.warns(fpd.ConvergenceWarning, match=r"global spectral radius \d"):
            bad = fpd.DistributedFPD(A, 1e-3, blocks(30, 3)).fit(init="random", rng=0,
                                                                  max_iter=5)
    finally:
        dmod.HISTORY_RHO_MAX_N = old
    assert np.all(np.isnan(big.history_["spectral_radius"][:-1]))
    assert big.history_["spectral_radius"][-1] == pytest.approx(small.spectral_radius(), 1e-12)
    assert big.spectral_radius() == big.history_["spectral_radius"][-1]
    assert bad.spectral_radius() > 1

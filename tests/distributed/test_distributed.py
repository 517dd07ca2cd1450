"""Tests of fpd_control.distributed.estimator: DistributedFPD, its message passing, safeguards and
views."""

import concurrent.futures
import contextlib
import re
import sys
import threading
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
from fpd_control.lattice import networks
from fpd_control.numerics.riccati import STABILITY_MARGIN, solve_riccati


def ring(L, a, eps=0.33, sparse=False):
    """Linearised coupled map lattice: alpha ((1 - eps) I + eps (S + S')), alpha = 2 - a."""
    S = scipy.sparse.eye(L, k=1) + scipy.sparse.eye(L, k=1 - L)
    A = (2 - a) * ((1 - 2 * eps) * scipy.sparse.eye(L) + eps * (S + S.T))
    return A.tocsr() if sparse else A.toarray()


def blocks(L, size, Gamma=0.1):
    """Blocks of ``size`` consecutive nodes with one broadcast actuator each."""
    return [
        fpd.Subsystem(list(range(k, k + size)), np.ones((size, 1)), Gamma)
        for k in range(0, L, size)
    ]


def paper_subsystems():
    """§IV-C: own {0,1,2} and {2,3,4}; window-level B_1 = [1,1,1,0,0]', B_2 = [0,0,1,1,1]'."""
    return [
        fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
        fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1),
    ]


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
    fits = [
        fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0).fit(
            init="random", rng=seed
        )
        for seed in range(3)
    ]
    fits.append(fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0).fit())
    fits.append(
        quiet_fit(
            fpd.DistributedFPD(A, 1e-3, paper_subsystems(), external_weight=0), init="open-loop"
        )
    )
    ref = fits[-2]  # the default start: zero rows
    np.testing.assert_array_equal(ref.windows_[0], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(ref.windows_[1], [2, 3, 4, 0, 1])
    for d in fits:
        assert d.converged_ and d.stable_ and d.n_iter_ <= 10
        assert d.history_["residual"][-1] < 1e-8
        for i in range(2):  # the fixed point does not depend on the start (to ~tol)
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
    cl1 = d.local_models_[0] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[0]  # A_1 - B_1 K_1
    cl2 = d.local_models_[1] - np.r_[np.ones(3), 0, 0][:, None] * d.gains_[1]
    perm = np.argsort(W2)[W1]  # W_1 columns -> positions in W_2
    # nodes 3, 4 are external to subsystem 1 and owned by subsystem 2 (its rows 1, 2)
    np.testing.assert_allclose(d.local_models_[0][3:], cl2[1:3][:, perm], atol=1e-10)
    np.testing.assert_allclose(d.local_models_[1][3:], cl1[0:2][:, np.argsort(W1)[W2]], atol=1e-10)
    np.testing.assert_array_equal(d.local_models_[0][:3], A[np.ix_(W1[:3], W1)])


def test_overlapping_ownership_sums_both_controls_in_the_global_loop():
    A = ring(5, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit()
    Acl = A.copy()
    for i, W in enumerate(d.windows_):
        Bw = np.zeros((5, 1))
        Bw[W[:3]] = 1.0
        Acl -= Bw @ d.gains_[i] @ np.eye(5)[W]  # E_i selects W_i
    sys = d.closed_loop()
    np.testing.assert_allclose(sys.A, Acl, atol=1e-14)
    np.testing.assert_allclose(sys.A, A - d.input_matrix() @ d.global_gain(), atol=1e-14)
    assert np.max(np.abs(np.linalg.eigvals(Acl))) == pytest.approx(d.spectral_radius(), 1e-12)


# ---------------------------------------------------------------------------------------------
# Rings, the cooperative ideal


@pytest.mark.parametrize(("w", "ratio_measured"), [(0.0, 1.00733), (0.5, 1.00581), (1.0, 1.00477)])
def test_chaotic_ring_cooperative_ideals_close_the_gap_to_the_centralised_design(w, ratio_measured):
    A = ring(30, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(30, 2), external_weight=w).fit()
    assert d.converged_ and d.stable_ and d.n_iter_ <= 10
    ratio = d.kl_rate() / d.centralised_design().kl_rate
    assert 1 - 1e-12 <= ratio <= 1.01
    assert ratio == pytest.approx(ratio_measured, abs=2e-5)  # measured here
    Q = d.local_problem(0)[2]
    n_own = 2
    np.testing.assert_array_equal(Q[:n_own, :n_own], np.eye(2) / 1e-3)
    np.testing.assert_array_equal(Q[n_own:, n_own:], w * np.eye(2) / 1e-3)  # w inv(Sigma)
    assert not np.any(Q[:n_own, n_own:])


def test_blocks_of_three_converge_locally_but_are_reported_globally_unstable():
    """W1: the local designs converge, the true global loop is unstable (rho 1.25) while the
    centralised design with the same actuators is stable (0.78; 11 blocks: with an even number
    of blocks the ring's alternating antisymmetric mode is uncontrollable even centrally): the
    result says so (stable_ = False), with a StabilityWarning. (The message passing alone:
    the default structured fallback finds a stabilising controller, tests/test_structured.py.)"""
    A = ring(33, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(33, 3))
    with pytest.warns(
        fpd.StabilityWarning,
        match=r"not certified Schur stable \(spectral "
        r"radius 1\.25.*stable_ = False",
    ):
        d.fit(fallback=None)
    assert d.converged_ and not d.stable_ and not d.certificate_.stable
    assert d.spectral_radius() == pytest.approx(1.2536, abs=1e-3)
    assert np.max(np.abs(d.centralised_design().E)) < 0.8
    assert d.kl_rate() == np.inf


def test_ring_with_one_actuator_per_block_of_three_converged_flag_and_history():
    t0 = time.perf_counter()
    d = quiet_fit(fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 3)), max_iter=3)
    elapsed = time.perf_counter() - t0
    assert not d.converged_ and d.n_iter_ == 3
    h = d.history_
    assert all(len(h[k]) == 3 for k in ("residual", "spectral_radius", "damping", "failed", "time"))
    # the rounds' durations in seconds, also of the last round (stopped by max_iter)
    assert h["time"].dtype == float and np.all(h["time"] >= 0) and h["time"].sum() <= elapsed
    assert h["spectral_radius"][-1] > 1


def test_damping_reaches_the_same_fixed_point():
    A = ring(30, 3.9)
    d1 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(tol=1e-10)
    d2 = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit(tol=1e-10, damping=0.6)
    assert d2.converged_ and d2.n_iter_ > d1.n_iter_
    for K1, K2 in zip(d1.gains_, d2.gains_, strict=True):
        np.testing.assert_allclose(K1, K2, atol=1e-8)


def test_exact_first_messages_stop_the_fit_in_round_two():
    """Unactuated external nodes keep their open-loop rows in the closed loop, so
    init='open-loop' starts at the fixed point: round 2 repeats round 1's gains and the fit
    stops there, the first round whose gain change exists (init='zero' needs one round more).
    Both starts give the design of the untruncated open-loop windows."""
    A = ring(6, 3.0)
    B = np.array([[0.0], [1.0], [0.0]])  # each block actuates its middle node only
    subs = [fpd.Subsystem([0, 1, 2], B, 0.1), fpd.Subsystem([3, 4, 5], B, 0.1)]
    d = fpd.DistributedFPD(A, 1e-3, subs).fit(init="open-loop")
    assert d.converged_ and d.n_iter_ == 2 and d.history_["residual"][1] < 1e-12
    z = fpd.DistributedFPD(A, 1e-3, subs).fit()
    assert z.converged_ and z.n_iter_ == 3
    for i, w in enumerate(d.windows_):
        np.testing.assert_array_equal(d.local_models_[i], A[np.ix_(w, w)])
        np.testing.assert_allclose(z.gains_[i], d.gains_[i], rtol=0, atol=1e-12)


def test_external_rows_of_nodes_with_two_owners_are_the_true_closed_loop_rows():
    """Nodes 0 and 1 are owned (and actuated) by two subsystems and external to the third: at
    the fixed point its model's external rows are the global closed loop's rows (eq 35 adds
    the second owner's control term -B K, not +B K)."""
    A = ring(6, 3.0)
    subs = [
        fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1),
        fpd.Subsystem([1, 0], np.eye(2), 0.1),
        fpd.Subsystem([2, 3, 4, 5], np.ones((4, 1)), 0.1),
    ]
    d = fpd.DistributedFPD(A, 1e-3, subs).fit(tol=1e-12)
    assert d.converged_
    w = d.windows_[2]
    np.testing.assert_array_equal(w[4:], [0, 1])
    np.testing.assert_allclose(
        d.local_models_[2][4:], d.closed_loop().A[np.ix_(w[4:], w)], rtol=0, atol=1e-12
    )


def test_random_start_draws_the_papers_random_diagonal():
    """init='random': the external rows start as a random diagonal in (-1, 1) (the paper's
    a_{1;44}, a_{1;55}), different for different seeds, zero elsewhere in those rows, in every
    subsystem's model, each entry its own draw; the own rows are the open-loop ones."""
    A = ring(5, 3.0)
    firsts = []
    for seed in (0, 1):
        d = quiet_fit(
            fpd.DistributedFPD(A, 1e-3, paper_subsystems()), init="random", rng=seed, max_iter=1
        )
        diags = []
        for i, w in enumerate(d.windows_):  # the models of round 1
            ext = d.local_models_[i][3:]
            diag = np.diag(ext[:, 3:])
            assert np.all((diag != 0) & (np.abs(diag) < 1))
            assert not np.any(ext[:, :3]) and ext[0, 4] == ext[1, 3] == 0
            np.testing.assert_array_equal(d.local_models_[i][:3], A[np.ix_(w[:3], w)])
            diags.extend(diag)
        assert len(set(diags)) == 4  # four independent draws
        firsts.append(diags)
    assert not np.array_equal(*firsts)
    zero = quiet_fit(fpd.DistributedFPD(A, 1e-3, paper_subsystems()), max_iter=1)
    assert not np.any(zero.local_models_[0][3:])  # init='zero'


# ---------------------------------------------------------------------------------------------
# Failures, safeguards, early stops


def test_open_loop_start_of_the_chaotic_ring_names_subsystem_round_and_mode():
    """Without the fallback the first round's failure is raised, named; with it (the
    default) the structured fallback starts from zero gains, finds a stabilising controller
    with the windows' sparsity, and the warning still names the failure."""
    named = r"subsystem 0 in round 1 .* the open-loop start truncates the neighbours' rows"
    with pytest.raises(fpd.NotStabilizableError, match=named + r" \(try init='zero'\), or"):
        fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(init="open-loop", fallback=None)
    with pytest.warns(fpd.ConvergenceWarning, match="its first round could not be designed"):
        d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(init="open-loop")
    assert d.stable_ and d.method_used_ == "structured fallback" and d.n_iter_ == 0
    assert d.fallback_.reason.startswith("continuation from zero gains")
    assert d.spectral_radius() < 1 and np.isfinite(d.kl_rate())


@pytest.mark.parametrize("solver", ["dare", "batched"])
def test_unreachable_own_mode_is_diagnosed_as_such(solver):
    """A mode of the subsystem's own nodes that its actuators cannot reach: the error says so
    (and suggests actuators), for both local solvers."""
    A = np.diag([0.5, 2.0, 0.3, 0.4])
    A[0, 2] = A[2, 0] = 0.1
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.0]], 1.0), fpd.Subsystem([2, 3], np.eye(2), 1.0)]
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"subsystem 0 in round 1 is not "
        r"stabilisable: the eigenvalue 2 .*own nodes \[1\]; its actuators B "
        r"cannot reach it.*the structured fallback found no stabilising controller .* either",
    ) as info:
        d = fpd.DistributedFPD(A, 1.0, subs)
        d.fit(solver=solver)
    assert info.value.eigenvalue == pytest.approx(2.0)
    assert not hasattr(d, "gains_") and not hasattr(d, "fallback_")  # nothing half-fitted


def test_a_mode_one_subsystem_cannot_reach_is_stabilised_through_its_neighbour():
    """Node 0 (eigenvalue 1.5) is driven only by node 2: subsystem 0's local model cannot
    stabilise it (round 1 fails), subsystem 1 can, reading node 0 in its window. The default
    fit finds that controller (the fallback, from zero gains), proved stable."""
    A = np.diag([1.5, 0.5, 0.3, 0.4])
    A[0, 2] = 0.5
    A[2, 3] = A[3, 2] = 0.1
    subs = [fpd.Subsystem([0, 1], [[0.0], [1.0]], 1.0), fpd.Subsystem([2, 3], np.eye(2), 1.0)]
    with pytest.raises(fpd.NotStabilizableError, match="eigenvalue 1.5 .* own nodes \\[0\\]"):
        fpd.DistributedFPD(A, 1.0, subs).fit(fallback=None)
    with pytest.warns(fpd.ConvergenceWarning, match="first round could not be designed"):
        d = fpd.DistributedFPD(A, 1.0, subs).fit()
    assert d.stable_ and d.certificate_.method == "dense" and d.certificate_.radius < 0.9
    assert d.method_used_ == "structured fallback" and abs(d.gains_[1][:, 2]).max() > 0.1
    assert d.kl_rate() >= d.lower_bound()


def divergent_scale_free_design():
    """A 60-node scale-free lattice (a = 3.9) in blocks of 2 whose undamped fit meets a local
    DARE that cannot be solved in round 3."""
    S = networks.scale_free_graph(60, 2, rng=0)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    return fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)


def test_later_round_failures_back_off_and_a_divergent_fit_stops_early():
    """A scale-free graph with one broadcast actuator per pair of nodes: local designs fail in
    later rounds (they keep their previous model), the damping backs off, and the fit stops
    long before max_iter with a ConvergenceWarning that says what diverged and what to try;
    the centralised design with the same actuators is stable."""
    d = divergent_scale_free_design()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(fpd.ConvergenceWarning) as record:
            t0 = time.perf_counter()
            d.fit(max_iter=100, fallback=None)  # the message passing alone
            elapsed = time.perf_counter() - t0
    message = str(next(w.message for w in record if w.category is fpd.ConvergenceWarning))
    assert "diverged" in message or "stalled" in message
    assert "moved most" in message and "Try a larger halo" in message
    assert d.history_["time"].sum() <= elapsed  # the durations of the rounds, also the last
    h = d.history_
    assert d.n_iter_ < 40 and not d.converged_ and not d.stable_
    assert h["failed"].sum() > 0  # designs kept their previous model
    assert h["damping"][0] == 1 and h["damping"][-1] <= 1 / 32  # backed off
    assert np.all(np.diff(h["damping"]) <= 0)
    assert h["time"].dtype == float and np.all(h["time"] >= 0) and h["time"].size == d.n_iter_
    assert np.max(np.abs(d.centralised_design().E)) < 1
    # the damping halves, and the fit stops when it would fall below 1/64; the message says
    # whether the residual grew tenfold over the best one (diverged) or did not (stalled)
    assert set(np.log2(h["damping"])) <= set(range(-6, 1)) and h["damping"][-1] == 1 / 64
    best = np.min(h["residual"][1:])
    why = "diverged" if h["residual"][-1] > 10 * best else "stalled"
    # the numbers as the message formats them, escaped: "1.14e+03" has a regex "+"
    last, least = re.escape(f"{h['residual'][-1]:.3g}"), re.escape(f"{best:.3g}")
    stop = re.search(
        rf"did not converge: the message passing {why} \(max \|dK\| = "
        rf"{last}, best {least} in round (\d+)\) at damping "
        r"0\.015625; the gains of subsystems \[(\d+, ){4}\d+\] moved most",
        message,
    )
    assert stop and (why == "diverged" or d.n_iter_ - int(stop[1]) == 15)  # patience 15
    # the design kept is the best iterate: its certificate is the radius tracked in that round
    best_round = 2 + int(np.argmin(h["residual"][1:]))
    assert best_round < d.n_iter_
    assert d.certificate_.radius == pytest.approx(h["spectral_radius"][best_round - 1], rel=1e-12)


def test_fixed_damping_without_safeguards_stops_at_a_later_failure():
    d = divergent_scale_free_design()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(
            fpd.ConvergenceWarning,
            match=r"a local design failed in round 3: the "
            r"Riccati equation of subsystem \d+ in round 3 could not be solved",
        ):
            quiet = d.fit(adaptive=False, acceleration=None)
        assert quiet.n_iter_ == 2 and not quiet.converged_
        # accelerated, the same: the first failed round stops the fit, its designs not kept
        with pytest.warns(fpd.ConvergenceWarning, match=r"a local design failed in round (\d+)"):
            fast = d.fit(adaptive=False)
    assert fast.history_["residual"].size == fast.n_iter_ and not fast.converged_


def test_tiny_damping_is_refused_and_a_crawl_is_not_convergence():
    """W4: damping=1e-20 left the models unmoved and 'converged' in 3 rounds; damping below
    1e-6 is refused, and a damped crawl is reported as non-convergence."""
    A = ring(5, 3.0)
    with pytest.raises(fpd.FPDValueError, match=r"damping must be in \[1e-06, 1\]"):
        fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(damping=1e-20)
    ref = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit()
    with pytest.warns(fpd.ConvergenceWarning, match="did not converge"):
        slow = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(
            damping=1e-6, max_iter=20, adaptive=False, acceleration=None
        )
    assert not slow.converged_
    assert np.max(np.abs(slow.gains_[0] - ref.gains_[0])) > 1e-4
    # Anderson acceleration extrapolates the damped steps to the fixed point itself
    fast = fpd.DistributedFPD(A, 1e-3, paper_subsystems()).fit(
        damping=1e-6, max_iter=20, adaptive=False
    )
    assert fast.converged_ and np.max(np.abs(fast.gains_[0] - ref.gains_[0])) < 1e-9


def test_failed_refit_leaves_no_stale_results():
    """L2: a re-fit that raises kept the previous converged_ and gains_."""
    d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit()
    assert d.converged_
    with pytest.raises(fpd.NotStabilizableError):
        d.fit(init="open-loop", fallback=None)
    for name in ("gains_", "converged_", "stable_", "n_iter_", "history_"):
        assert not hasattr(d, name)
    with pytest.raises(fpd.FPDValueError, match=r"call fit\(\) first"):
        d.global_gain()


@pytest.mark.slow
def test_large_networks_are_proved_stable_within_the_time_of_the_rounds():
    """For n > 2000 the verdict is a rigorous proof (not a cached or made-up number): the
    bound is at least the dense spectral radius and certifies the stable ring; history_
    ends with it; spectral_radius() gives ARPACK's estimate."""
    A = fpd.cml_jacobian(2100, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2100) // 2, Gamma=0.1).fit()
    cert = d.certificate_
    assert "bound" in cert.method and cert.proved and d.stable_
    rho = np.max(np.abs(np.linalg.eigvals(d._closed_loop_matrix(d._K_flat).toarray())))
    assert rho <= cert.upper <= rho + 1e-3 and cert.upper <= 1 - STABILITY_MARGIN
    assert d.spectral_radius() == pytest.approx(rho, rel=1e-6)
    assert d.history_["spectral_radius"][-1] == cert.upper
    assert np.all(np.isnan(d.history_["spectral_radius"][:-1]))  # n > track_radius
    assert d.spectral_radius(method="arpack") == pytest.approx(rho, rel=1e-6)


def test_track_radius_records_every_round():
    d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(track_radius=30)
    assert np.all(np.isfinite(d.history_["spectral_radius"]))
    d0 = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 2)).fit(track_radius=0)
    assert np.all(np.isnan(d0.history_["spectral_radius"][:-1]))
    assert d0.history_["spectral_radius"][-1] == pytest.approx(
        d.history_["spectral_radius"][-1], rel=1e-12
    )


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
    for K1, K2 in zip(d.gains_, ds.gains_, strict=True):  # dense and sparse A agree
        np.testing.assert_array_equal(K1, K2)


def test_every_form_of_sigma_gives_the_same_design():
    A = ring(30, 3.9, sparse=True)
    ref = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit()
    for Sig in (np.full(30, 1e-3), 1e-3 * scipy.sparse.identity(30, format="csr")):
        d = fpd.DistributedFPD(A, Sig, blocks(30, 2)).fit()
        for K1, K2 in zip(ref.gains_, d.gains_, strict=True):  # diagonal: exactly
            np.testing.assert_array_equal(K1, K2)
    for Sig in (
        1e-3 * np.eye(30),
        scipy.sparse.csr_matrix(
            1e-3 * np.eye(30) + 1e-12 * np.diag(np.ones(29), 1) + 1e-12 * np.diag(np.ones(29), -1)
        ),
    ):
        d = fpd.DistributedFPD(A, Sig, blocks(30, 2)).fit()
        for K1, K2 in zip(ref.gains_, d.gains_, strict=True):  # through Cholesky
            np.testing.assert_allclose(K1, K2, rtol=1e-7)


def test_block_diagonal_sparse_sigma_is_used_blockwise():
    A = ring(12, 3.0, sparse=True)
    blocks2 = [np.array([[2.0, 0.5], [0.5, 1.0]]) * 1e-3] * 6
    Sig = scipy.sparse.block_diag(blocks2).tocsr()
    d = fpd.DistributedFPD(A, Sig, blocks(12, 2)).fit()
    Q = d.local_problem(1)[2]
    np.testing.assert_allclose(Q[:2, :2], np.linalg.inv(blocks2[0]), rtol=1e-12)
    dense = fpd.kl_rate(
        A.toarray(),
        d.input_matrix().toarray(),
        d.global_gain().toarray(),
        scipy.linalg.block_diag(*d.controller_covs_),
        Sigma=Sig.toarray(),
        Gamma=0.1 * np.eye(6),
    )
    assert d.kl_rate() == pytest.approx(dense, rel=1e-9)


def test_unowned_external_nodes_keep_their_open_loop_rows():
    A = ring(8, 3.0)
    d = fpd.DistributedFPD(A, 1e-3, [fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1)]).fit()
    W = d.windows_[0]
    np.testing.assert_array_equal(W, [0, 1, 2, 7])
    np.testing.assert_array_equal(d.local_models_[0], A[np.ix_(W, W)])
    assert d.converged_ and d.n_iter_ == 1 and d.stable_  # no messages: one round


def test_explicit_external_overrides_halo_and_dropped_couplings_warn():
    A = ring(8, 3.0)
    subs = [
        fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1, external=[2]),
        fpd.Subsystem([2, 3, 4, 5, 6, 7], np.ones((6, 1)), 0.1),
    ]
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
        Bk = (
            B[k]
            if isinstance(B, list)
            else (np.ones((own.size, 1)) if B == "broadcast" else np.eye(own.size))
        )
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
    if B == "node":  # one actuator per node: a layout that converges
        one.fit()
        two.fit()
        assert one.converged_ and one.stable_ and one.n_iter_ == two.n_iter_
        np.testing.assert_array_equal(one.global_gain().toarray(), two.global_gain().toarray())
    sub = one.subsystems[4]
    assert isinstance(sub, fpd.Subsystem)
    np.testing.assert_array_equal(sub.own, np.flatnonzero(labels == 4))


def test_from_partition_per_block_actuators_and_covariances():
    A = ring(12, 3.0, sparse=True)
    labels = np.repeat([5, 1, 9], 4)  # blocks ordered by label: 1, 5, 9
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


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(labels=np.arange(5)), fpd.FPDDimensionError, r"labels must be \(6,\)"),
        (dict(labels=np.full(6, 0.5)), fpd.FPDArgumentError, "labels must be integers"),
        (dict(labels=-np.ones(6, int)), fpd.FPDValueError, "at least one node"),
        (
            dict(labels=np.arange(6) // 2, B=np.ones((3, 1))),
            fpd.FPDDimensionError,
            r"fits blocks of 3 nodes, but the partition has blocks of \[2\] nodes",
        ),
        (dict(labels=np.arange(6) // 2, B="all"), fpd.FPDArgumentError, "B must be 'broadcast'"),
        (dict(labels=np.arange(6) // 2, Gamma=-1.0), fpd.FPDValueError, "positive variance"),
        (
            dict(labels=np.arange(6) // 2, Gamma=np.stack([np.eye(1), -np.eye(1), np.eye(1)])),
            fpd.FPDValueError,
            r"Gamma\[1\] must be positive definite",
        ),
        (
            dict(labels=np.arange(6) // 2, Gamma=np.eye(2)),
            fpd.FPDDimensionError,
            "fits blocks of 2 inputs",
        ),
    ],
)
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


@pytest.mark.slow
@pytest.mark.parametrize("net", ["ring", "heterogeneous ring", "grid", "geometric", "scale-free"])
def test_defaults_converge_on_the_networks_of_the_scale_benchmark(net):
    if net in ("ring", "heterogeneous ring"):
        a = 3.9 if net == "ring" else np.random.default_rng(0).uniform(3.6, 4.0, 200)
        A, labels, B, G = (
            fpd.cml_jacobian(200, a, 0.33, sparse=True),
            np.arange(200) // 2,
            "broadcast",
            0.1,
        )
    elif net == "grid":
        A, labels = (
            networks.coupled_map_network(networks.grid_graph(14, 14), 3.9, 0.4),
            _grid_blocks(14),
        )
        B, G = "node", 1e-3
    else:
        S = (
            networks.random_geometric_graph(200, 6, rng=0)
            if net == "geometric"
            else networks.scale_free_graph(200, 2, rng=0)
        )
        A, labels, B, G = (
            networks.coupled_map_network(S, 3.9, 0.4),
            fpd.partition(S, block_size=4),
            "node",
            1e-3,
        )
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
    Px = scipy.linalg.solve_discrete_lyapunov(
        sys.A, sys.B @ sys.B.T - sys.B[:, :5] @ sys.B[:, :5].T + 1e-3 * np.eye(5)
    )
    Ku, G = d.global_gain(), scipy.linalg.block_diag(*d.controller_covs_)
    D = 0.5 * (np.trace(Px) / 1e-3 - 5 + 0) + 0.5 * (
        np.trace(G) / 0.1
        - 2
        + 2 * np.log(0.1)
        - np.linalg.slogdet(G)[1]
        + np.trace(Ku @ Px @ Ku.T) / 0.1
    )
    assert d.kl_rate() == pytest.approx(D, rel=1e-10)


def test_closed_loop_refuses_dense_views_beyond_the_memory_budget():
    """C4: closed_loop() allocated 3.2 GB at n = 5000 and a raw MemoryError at 1e5."""
    A = fpd.cml_jacobian(100_000, 3.0, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(100_000) // 2, Gamma=0.1)
    d._K_flat = np.zeros(d._layout.gain_ptr[-1])  # a fit's storage, without one
    d._G_flat = np.tile(np.eye(1).ravel(), 50_000)
    d.gains_ = None
    with pytest.raises(fpd.SizeLimitError, match=r"closed_loop\(\) \(dense, n = 100000.*bytes"):
        d.closed_loop()
    with pytest.raises(fpd.SizeLimitError):
        d.closed_loop(memory_limit=10**6)


@pytest.mark.slow
def test_centralised_design_at_scale_is_exact_or_refused():
    """C6: the dense centralised design is refused above its budget with an estimate; a
    spatially invariant network gets the exact circulant design instead."""
    S = networks.random_geometric_graph(1700, 6, rng=2)
    d = fpd.DistributedFPD.from_partition(
        networks.coupled_map_network(S, 3.9, 0.4),
        1e-3,
        fpd.partition(S, block_size=4),
        B="node",
        Gamma=1e-3,
    )
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"n = 16\d\d exceeds max_n = 1500 \(about "
        r"\d+ s estimated\).*not spatially invariant",
    ):
        d.centralised_design()
    ring_d = fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(400, 3.9, 0.33, sparse=True), 1e-3, np.arange(400) // 2, Gamma=0.1
    )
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


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(own=[], B=np.ones((0, 1)), Gamma=1.0), fpd.FPDValueError, "own must contain"),
        (
            dict(own=[0.0, 1.0], B=np.ones((2, 1)), Gamma=1.0),
            fpd.FPDArgumentError,
            "own must be integer",
        ),
        (
            dict(own=[1, 1], B=np.ones((2, 1)), Gamma=1.0),
            fpd.FPDValueError,
            r"repeat nodes, got \[1\]",
        ),
        (dict(own=[-1, 0], B=np.ones((2, 1)), Gamma=1.0), fpd.FPDValueError, "non-negative"),
        (
            dict(own=[0, 1], B=np.ones((3, 1)), Gamma=1.0),
            fpd.FPDDimensionError,
            r"B must be \(2, \?\), got \(3, 1\)",
        ),
        (dict(own=[0, 1], B=np.ones(2), Gamma=1.0), fpd.FPDDimensionError, "reshape"),
        (
            dict(own=[0, 1], B=np.ones((2, 1)), Gamma=-1.0),
            fpd.FPDValueError,
            "Gamma must be positive definite",
        ),
        (
            dict(own=[0, 1], B=np.ones((2, 2)), Gamma=np.eye(3)),
            fpd.FPDDimensionError,
            r"Gamma must be \(2, 2\)",
        ),
        (dict(own=[0, 1], B=[[np.nan], [1]], Gamma=1.0), fpd.FPDValueError, "B must be finite"),
        (
            dict(own=[0, 1], B=np.ones((2, 1)), Gamma=1.0, external=[1, 2]),
            fpd.FPDValueError,
            r"external must not contain own nodes, got \[1\]",
        ),
        (
            dict(own=[0, 1], B=np.ones((2, 1)), Gamma=1.0, external=[3, 3]),
            fpd.FPDValueError,
            "external must not repeat",
        ),
    ],
)
def test_subsystem_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.Subsystem(**kwargs)


def _sub(own, **kw):
    return fpd.Subsystem(own, np.ones((len(own), 1)), 1.0, **kw)


@pytest.mark.parametrize(
    ("args", "kwargs", "exc", "match"),
    [
        (
            (np.eye(4), 1.0, [_sub([0, 1]), _sub([2, 7])]),
            {},
            fpd.FPDValueError,
            r"subsystems\[1\]\.own contains node 7, outside the network's nodes 0\.\.3",
        ),
        (
            (np.eye(4), 1.0, [_sub([0, 1], external=[9])]),
            {},
            fpd.FPDValueError,
            r"subsystems\[0\]\.external contains node 9",
        ),
        ((np.ones((3, 4)), 1.0, [_sub([0])]), {}, fpd.FPDDimensionError, "A must be square"),
        ((np.diag([1.0, np.nan]), 1.0, [_sub([0])]), {}, fpd.FPDValueError, "A must be finite"),
        ((np.eye(3), np.eye(2), [_sub([0])]), {}, fpd.FPDDimensionError, r"Sigma must be \(3, 3\)"),
        ((np.eye(3), np.ones(2), [_sub([0])]), {}, fpd.FPDDimensionError, r"Sigma must be \(3,\)"),
        ((np.eye(3), -1.0, [_sub([0])]), {}, fpd.FPDValueError, "positive variance"),
        ((np.eye(3), [1.0, 0.0, 1.0], [_sub([0])]), {}, fpd.FPDValueError, "finite and positive"),
        (
            (np.eye(3), scipy.sparse.csr_matrix(np.triu(np.ones((3, 3)))), [_sub([0])]),
            {},
            fpd.FPDValueError,
            "Sigma must be symmetric",
        ),
        # U4: a dense Sigma that is not positive definite (blocks used may be)
        (
            (
                np.eye(3),
                np.array([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]]),
                [_sub([0]), _sub([1]), _sub([2])],
            ),
            {},
            fpd.FPDValueError,
            "Sigma must be positive definite",
        ),
        (
            (
                np.eye(3),
                scipy.sparse.csr_matrix(np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]])),
                [_sub([0]), _sub([1, 2])],
            ),
            {},
            fpd.FPDValueError,
            "Sigma must be positive definite, got smallest eigenvalue -1 in the block of node 0",
        ),
        ((np.eye(3), 5e-324, [_sub([0])]), {}, fpd.FPDValueError, "too close to singular"),
        ((np.eye(3), 1.0, []), {}, fpd.FPDValueError, "at least one Subsystem"),
        (
            (np.eye(3), 1.0, [_sub([0]), "x"]),
            {},
            fpd.FPDArgumentError,
            r"subsystems\[1\] must be an fpd.Subsystem",
        ),
        ((np.eye(3), 1.0, 5), {}, fpd.FPDArgumentError, "subsystems must be a sequence"),
        ((np.eye(3), 1.0, [_sub([0])]), dict(halo=-1), fpd.FPDValueError, "halo"),
        ((np.eye(3), 1.0, [_sub([0])]), dict(halo=True), fpd.FPDArgumentError, "halo"),
        (
            (np.eye(3), 1.0, [_sub([0])]),
            dict(external_weight=-0.5),
            fpd.FPDValueError,
            "external_weight",
        ),
        (
            (np.eye(3), 1.0, [_sub([0])]),
            dict(external_weight=True),
            fpd.FPDArgumentError,
            "external_weight",
        ),
        ((np.eye(3), 1.0, [_sub([0])]), dict(dt=0), fpd.FPDArgumentError, "dt must be"),
        ((np.eye(3), None, [_sub([0])]), {}, fpd.FPDArgumentError, "Sigma must be"),
        (
            (control.ss(np.eye(2), np.ones((2, 1)), np.eye(2), 0, dt=1), 1.0, [_sub([0])]),
            {},
            fpd.FPDArgumentError,
            "pass sys.A",
        ),
    ],
)
def test_distributed_validation(args, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fpd.DistributedFPD(*args, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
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
    ],
)
def test_fit_validation(kwargs, exc, match):
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    with pytest.raises(exc, match=match):
        d.fit(**kwargs)


def test_unfitted_views_raise():
    d = fpd.DistributedFPD(ring(6, 3.0), 1e-3, blocks(6, 2))
    for view in (d.global_gain, d.closed_loop, d.spectral_radius, d.kl_rate):
        with pytest.raises(fpd.FPDValueError, match=r"call fit\(\) first"):
            view()
    assert d.input_matrix().shape == (6, 3)  # structural: available before fit
    with pytest.raises(fpd.FPDArgumentError, match="subsystem index"):
        d.local_problem(5)
    with pytest.raises(fpd.FPDDimensionError, match=r"model must be \(4, 4\)"):
        d.local_problem(0, model=np.eye(3))


# ---------------------------------------------------------------------------------------------
# Views and reports (mutation-testing additions)


def small_ring_design(n=12, **kw):
    """The chaotic ring of paper eq (39) in blocks of 2 with a broadcast actuator each."""
    return fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(n, 3.0, 0.33), 1e-3, np.arange(n) // 2, Gamma=0.1, **kw
    )


def test_repr_shows_the_structure_then_the_fit():
    d = small_ring_design(halo=2)
    assert repr(d) == "DistributedFPD(n=12, subsystems=6, halo=2)"
    d.fit()
    assert repr(d) == (
        f"DistributedFPD(n=12, subsystems=6, halo=2, n_iter_={d.n_iter_}, "
        "converged_=True, stable_=True)"
    )


def test_subsystem_index_validation_and_sequence_slices():
    d = small_ring_design()
    np.testing.assert_array_equal(d.window(5), [10, 11, 0, 9])
    for bad in (6, -1, True, 1.0):
        with pytest.raises(
            fpd.FPDArgumentError, match=rf"^i must be a subsystem index 0\.\.5, got {bad!r}$"
        ):
            d.window(bad)
    subs = d.subsystems[1:5:2]  # built on request, sliced
    assert [s.own.tolist() for s in subs] == [[2, 3], [6, 7]]


def test_sigma_matrix_refuses_a_dense_view_beyond_the_budget():
    n = 100_000
    d = fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(n, 3.0, 0.33, sparse=True), 1e-3, np.arange(n) // 2, Gamma=0.1
    )
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"^DistributedFPD\.sigma_matrix\(\) "
        r"\(n = 100000\) needs about 8e\+10 bytes",
    ):
        d.sigma_matrix()


def test_output_feedback_is_distributed_output_design_with_its_options():
    d = small_ring_design(6).fit()
    res = d.output_feedback(np.eye(6)[::2], 2e-3, compare=False, external_noise="none")
    ref = fpd.distributed_output_design(
        d, np.eye(6)[::2], 2e-3, compare=False, external_noise="none"
    )
    np.testing.assert_array_equal(res.C, np.eye(6)[::2])
    np.testing.assert_array_equal(res.RN, 2e-3 * np.eye(3))
    assert res.external_noise == "none" and res.central is None
    assert res.evaluation.kl_rate == ref.evaluation.kl_rate


def test_closed_loop_memory_budget_and_sparse_network():
    """closed_loop() needs 8 (n + m)^2 * 3 bytes (docstring): exactly that budget suffices,
    one byte less is refused; a sparse A gives the same (dense) system."""
    d = small_ring_design().fit()
    need = 8 * (12 + 6) ** 2 * 3
    sys = d.closed_loop(memory_limit=need)
    assert sys.name == "distributed_fpd_closed_loop"
    with pytest.raises(
        fpd.SizeLimitError, match=r"closed_loop\(\) \(dense, n = 12, inputs 6\)"
    ) as info:
        d.closed_loop(memory_limit=need - 1)
    assert info.value.nbytes == need
    sp = fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(12, 3.0, 0.33, sparse=True), 1e-3, np.arange(12) // 2, Gamma=0.1
    ).fit()
    sys_sp = sp.closed_loop()
    assert type(sys_sp.A) is np.ndarray
    np.testing.assert_array_equal(sys_sp.A, sys.A)
    np.testing.assert_array_equal(
        sys_sp.A, fpd.cml_jacobian(12, 3.0, 0.33) - d.input_matrix() @ d.global_gain()
    )


def test_centralised_design_paths_agree_and_bound_the_distributed_rate():
    """The dense design up to max_n, the exact circulant design above it for the homogeneous
    ring: the same optimum, with and without a plant noise covariance, for a dense or sparse A;
    D_dist / D_central >= 1."""
    d = small_ring_design().fit()
    dense = d.centralised_design()
    at_max = d.centralised_design(max_n=12)
    circ = d.centralised_design(max_n=11)
    assert isinstance(dense, fpd.FPDDesign) and isinstance(at_max, fpd.FPDDesign)
    assert isinstance(circ, fpd.CirculantDesign)
    assert isinstance(d.centralised_design(max_n=1), fpd.CirculantDesign)
    assert circ.kl_rate == pytest.approx(dense.kl_rate, rel=1e-10)
    assert d.kl_rate() / dense.kl_rate >= 1 - 1e-12
    noisy = d.centralised_design(noise_cov=2e-3)
    assert noisy.kl_rate == pytest.approx(
        d.centralised_design(noise_cov=2e-3, max_n=6).kl_rate, rel=1e-10
    )
    assert noisy.kl_rate > dense.kl_rate * 1.05  # more noise, larger rate
    # an independent reference: the dense design of the same problem by fpd_design
    ref = fpd.fpd_design(
        fpd.cml_jacobian(12, 3.0, 0.33),
        d.input_matrix(),
        Sigma=1e-3 * np.eye(12),
        Gamma=0.1 * np.eye(6),
        noise_cov=2e-3 * np.eye(12),
    )
    assert noisy.kl_rate == pytest.approx(ref.kl_rate, rel=1e-12)
    sp = fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(12, 3.0, 0.33, sparse=True), 1e-3, np.arange(12) // 2, Gamma=0.1
    )
    sp_dense = sp.centralised_design(method="scipy")
    assert sp_dense.kl_rate == pytest.approx(dense.kl_rate, rel=1e-10)


def test_circulant_path_accepts_a_dense_noise_covariance_that_is_diagonal():
    """The circulant path of centralised_design reads a dense (n, n) noise covariance that is
    diagonal as its variances (it refused it as "with off-diagonal entries"), and the rate
    is that of the dense design; a dense matrix with an off-diagonal entry is still refused."""
    d = small_ring_design().fit()
    variances = np.tile([2e-3, 5e-4], 6)
    circ = d.centralised_design(noise_cov=np.diag(variances), max_n=1)
    assert isinstance(circ, fpd.CirculantDesign)
    assert circ.kl_rate == pytest.approx(
        d.centralised_design(noise_cov=variances, max_n=1).kl_rate, rel=1e-14
    )
    ref = fpd.fpd_design(
        fpd.cml_jacobian(12, 3.0, 0.33),
        d.input_matrix(),
        Sigma=1e-3 * np.eye(12),
        Gamma=0.1 * np.eye(6),
        noise_cov=np.diag(variances),
    )
    assert circ.kl_rate == pytest.approx(ref.kl_rate, rel=1e-10)
    correlated = np.diag(variances)
    correlated[0, 1] = correlated[1, 0] = 1e-4
    with pytest.raises(fpd.FPDValueError, match="got a covariance with off-diagonal entries"):
        d.centralised_design(noise_cov=correlated, max_n=1)


def test_centralised_design_validation_and_refusal_above_max_n():
    A = fpd.cml_jacobian(1600, 3.0, 0.33, sparse=True).tolil()
    A[0, 0] += 0.01  # not spatially invariant any more
    d = fpd.DistributedFPD.from_partition(A.tocsr(), 1e-3, np.arange(1600) // 2, Gamma=0.1)
    with pytest.raises(fpd.SizeLimitError) as info:
        d.centralised_design()
    assert str(info.value) == (
        "centralised_design() is dense (O(n^3) time, O(n^2) memory): n = 1600 exceeds "
        "max_n = 1500 (about 184 s estimated), and the network is not spatially invariant "
        "(block-circulant with identical blocks), for which fpd.circulant_design is exact at "
        "any size"
    )
    assert info.value.nbytes == 10 * 8 * 1600**2 and info.value.limit == 10 * 8 * 1500**2
    small = small_ring_design()
    with pytest.raises(fpd.FPDValueError, match=r"^max_n must be >= 1, got 0$"):
        small.centralised_design(max_n=0)
    with pytest.raises(fpd.FPDArgumentError, match="method must be one of None, 'slycot'"):
        small.centralised_design(method="qz")
    with pytest.raises(fpd.FPDValueError, match=r"^noise_cov must be a positive variance"):
        small.centralised_design(noise_cov=-1.0)
    with pytest.raises(fpd.FPDDimensionError, match=r"^noise_cov must be \(12,\)"):
        small.centralised_design(noise_cov=np.ones(5))


def test_spectral_radius_methods_certificates_and_cache():
    """'auto' on a small network is the fit's dense certificate; 'bound' returns the rigorous
    upper bound and 'arpack' the estimate, each with its own certificate, both against
    numpy.linalg.eigvals of the dense global loop."""
    d = small_ring_design().fit()
    Acl = fpd.cml_jacobian(12, 3.0, 0.33) - d.input_matrix() @ d.global_gain()
    rho = np.max(np.abs(np.linalg.eigvals(Acl)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert d.spectral_radius() == pytest.approx(rho, rel=1e-12)
        assert d.spectral_radius(certificate=True) is d.certificate_
        bound = d.spectral_radius("bound", certificate=True)
        assert bound.method.startswith("bound") and np.isnan(bound.radius)
        assert d.spectral_radius("bound") == bound.upper >= rho * (1 - 1e-12)
        arpack = d.spectral_radius("arpack", certificate=True)
        assert arpack.method == "arpack" and arpack.radius == pytest.approx(rho, rel=1e-8)
        assert d.spectral_radius("arpack") == arpack.radius
        assert d.spectral_radius("dense", certificate=True).method == "dense"
        assert d.spectral_radius("bound", certificate=True) is bound  # cached
        tight = d.spectral_radius("arpack", tol=1e-12, maxiter=500, certificate=True)
        assert tight is not arpack and tight.radius == pytest.approx(rho, rel=1e-10)
    with pytest.raises(
        fpd.FPDArgumentError, match=r"^certificate must be True or False, got 'yes'$"
    ):
        d.spectral_radius(certificate="yes")


def test_spectral_radius_without_an_arpack_estimate_returns_the_bound_with_a_warning():
    """Above 2000 nodes 'auto' is the one-pass bound when it proves, and ARPACK's estimate on
    request; when ARPACK finds no eigenvalue within its budget the rigorous bound is returned
    with an FPDWarning, never a NaN."""
    A = fpd.cml_jacobian(2002, a=3.9, eps=0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2002) // 2, Gamma=0.1).fit()
    with pytest.warns(fpd.FPDWarning) as record:
        value = d.spectral_radius(maxiter=1, tol=1e-14)
    cert = d.spectral_radius(certificate=True, maxiter=1, tol=1e-14)
    assert np.isnan(cert.radius) and value == cert.upper < 1
    [w] = record
    assert str(w.message) == (
        "the spectral radius could not be estimated within the budget (ARPACK found no "
        f"eigenvalue within its budget); returning its rigorous upper bound {cert.upper:.6g} "
        "(certificate=True gives the details)"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        full = d.spectral_radius(certificate=True)  # the verdict: the one-pass bound
        assert np.isnan(full.radius) and d.spectral_radius() <= full.upper  # + ARPACK's
    # method='arpack' alone has no bound of its own: the bound is computed, never a NaN
    with pytest.warns(fpd.FPDWarning, match="returning its rigorous upper bound"):
        value = d.spectral_radius("arpack", maxiter=1, tol=1e-14)
    assert value == d.spectral_radius("bound") < 1


def test_kl_rate_noise_covariance_and_budgets():
    """kl_rate(noise_cov) against the dense Lyapunov equation of the global loop; tol,
    max_terms and memory_limit reach the series."""
    d = small_ring_design().fit()
    K, B, G = d.global_gain(), d.input_matrix(), scipy.linalg.block_diag(*d.controller_covs_)
    Acl = fpd.cml_jacobian(12, 3.0, 0.33) - B @ K
    noise = np.linspace(1e-3, 3e-3, 12)
    Px = scipy.linalg.solve_discrete_lyapunov(Acl, np.diag(noise) + B @ G @ B.T)
    D = (
        0.5 * (np.trace(Px) / 1e-3 - 12)
        + 0.5
        * (
            np.trace(G) / 0.1
            - 6
            + 6 * np.log(0.1)
            - np.linalg.slogdet(G)[1]
            + np.trace(K @ Px @ K.T) / 0.1
        )
        + 0.5 * (12 * np.log(1e-3) - np.sum(np.log(noise)))
    )
    assert d.kl_rate(noise_cov=noise) == pytest.approx(D, rel=1e-9)
    assert d.kl_rate(noise_cov=noise, tol=0.3) != d.kl_rate(noise_cov=noise)
    with pytest.raises(fpd.FPDValueError, match=r"^noise_cov must be a positive variance"):
        d.kl_rate(noise_cov=-1.0)
    with pytest.raises(fpd.FPDValueError, match="within max_terms = 2 terms"):
        d.kl_rate(max_terms=2)
    with pytest.raises(fpd.SizeLimitError, match="network_kl_rate"):
        d.kl_rate(memory_limit=100)


# ---------------------------------------------------------------------------------------------
# Executors, fast (tests/distributed/test_executors.py has the real clusters and killed workers)


def executor_design(n=12):
    """The chaotic ring of paper eq (39) in blocks of 2; with solver='dare' each round is
    ceil(n / 32) tasks of at most 16 local designs."""
    return fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(n, 3.9, 0.33), 1e-3, np.arange(n) // 2, Gamma=0.1
    )


def assert_same_fit(d1, d2):
    assert d1.n_iter_ == d2.n_iter_ and d1.converged_ and d2.converged_
    np.testing.assert_array_equal(d1.history_["residual"], d2.history_["residual"])
    np.testing.assert_array_equal(d1.global_gain(), d2.global_gain())
    for G1, G2 in zip(d1.controller_covs_, d2.controller_covs_, strict=True):
        np.testing.assert_array_equal(G1, G2)


_RELEASE = {}  # Scripted's events, by id (tasks are pickled)


def _scripted_task(how, key, fn, job):
    if how == "fail":
        raise ValueError("boom")
    if how == "block":
        _RELEASE[key].wait(2.0)
    return fn(job)


class Scripted:
    """An executor that runs each task on ``pool``; the k-th task submitted in round 1 can be
    made to fail (``'fail'``) or to block until ``release`` is set (``'block'``, at most 2 s)."""

    def __init__(self, pool, script=(), **submit_kw):
        self.pool, self.script, self.kw = pool, dict(script), submit_kw
        self.release, self.futures = threading.Event(), []
        _RELEASE[id(self)] = self.release

    def submit(self, fn, job):
        how = self.script.get(len(self.futures)) if job[2] == 1 else None
        future = self.pool.submit(_scripted_task, how, id(self), fn, job, **self.kw)
        self.futures.append(future)
        return future

    def scheduler_info(self):  # a dask client's, if the pool is one
        return self.pool.scheduler_info()


class MapTo:
    """An executor with only ``map``: returns what ``wrap`` makes of each task."""

    def __init__(self, wrap):
        self.wrap = wrap

    def map(self, fn, jobs):
        return [self.wrap(fn, job) for job in jobs]


class Deferred:
    """A future that is neither a dask nor a concurrent.futures one: its result is ready
    ``delay`` seconds after it is asked for (never, for ``delay=None``), and it checks that
    nobody waits for it longer than ``limit`` seconds. It has no ``cancel``."""

    def __init__(self, value, delay=0.05, limit=600.0, error=None):
        self.value, self.delay, self.limit, self.error = value, delay, limit, error

    def result(self, timeout=None):
        if self.error is not None:
            raise self.error
        if timeout is None or timeout > self.limit:
            raise RuntimeError(f"asked to wait {timeout} s, beyond the fit's timeout")
        if self.delay is None or timeout < self.delay:
            raise TimeoutError("not ready")
        return self.value


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("dask.distributed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        client = distributed.Client(
            processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
        )
    yield client
    client.close()


def test_executors_give_the_serial_fit_exactly(dask_client):
    """fit(executor=...) docstring: results equal the serial ones exactly, for submit-style
    executors (concurrent.futures, a dask Client), map-style ones returning results or
    futures, and futures of any other kind; with or without a timeout."""
    serial = executor_design(40).fit(solver="dare")
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        for executor, timeout in [
            (pool, 600.0),
            (pool, None),
            (dask_client, 600.0),
            (dask_client, None),
            (Scripted(dask_client, pure=False), 5.0),
            (MapTo(lambda fn, job: fn(job)), 600.0),
            (MapTo(lambda fn, job: pool.submit(fn, job)), 600.0),
            (MapTo(lambda fn, job: Deferred(fn(job))), 600.0),
            (MapTo(lambda fn, job: Deferred(fn(job), limit=5.0)), 5.0),
        ]:
            par = executor_design(40).fit(solver="dare", executor=executor, timeout=timeout)
            assert_same_fit(serial, par)


def test_an_executor_returning_other_things_is_an_executor_error():
    with pytest.raises(
        fpd.ExecutorError,
        match=r"^the executor \(MapTo\) running round 1's "
        r"local designs returned 1 results of kinds \['str'\] for 1 tasks: it "
        r"must return one \(K, G, P, failures\) tuple per task$",
    ):
        executor_design().fit(solver="dare", executor=MapTo(lambda fn, job: "x"))
    with pytest.raises(
        fpd.ExecutorError,
        match=r"returned 1 results of kinds \['tuple'\] for 1 "
        r"tasks",
    ):
        executor_design().fit(solver="dare", executor=MapTo(lambda fn, job: fn(job)[:3]))


@pytest.mark.parametrize("kind", ["threads", "dask", "deferred"])
def test_a_task_that_does_not_finish_raises_within_the_timeout(kind, dask_client):
    """Nothing is waited on beyond ``timeout``: an ExecutorError that says so, chained to the
    TimeoutError that counts the tasks not done."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        if kind == "deferred":
            executor = MapTo(lambda fn, job: Deferred(fn(job), delay=None, limit=0.3))
        else:
            executor = Scripted(
                pool if kind == "threads" else dask_client,
                {0: "block"},
                **({} if kind == "threads" else {"pure": False}),
            )
        try:
            with pytest.raises(
                fpd.ExecutorError,
                match=r"^the executor \(\w+\) running round "
                r"1's local designs did not finish within timeout = 0.3 s \(are "
                r"its workers alive\?\)$",
            ) as info:
                executor_design().fit(solver="dare", executor=executor, timeout=0.3)
            if kind == "threads":  # raised while the task still runs
                assert not executor.futures[0].done()
        finally:
            if kind != "deferred":
                executor.release.set()
    cause = info.value.__cause__
    assert isinstance(cause, TimeoutError)
    if kind != "deferred":
        assert str(cause) == "1 of 1 tasks not done"


@pytest.mark.parametrize("kind", ["threads", "dask", "deferred"])
def test_a_failing_task_raises_at_once_and_the_rest_are_cancelled(kind, dask_client):
    """The first failure stops the wait: an ExecutorError naming it, and the tasks not yet
    started are cancelled (not run after the fit has failed)."""
    if kind == "deferred":
        boom = iter([ValueError("boom")])
        executor = MapTo(lambda fn, job: Deferred(None, error=next(boom, None)))
        ctx = contextlib.nullcontext()
    else:
        ctx = (
            concurrent.futures.ThreadPoolExecutor(1)
            if kind == "threads"
            else contextlib.nullcontext()
        )
    with ctx as pool:
        if kind != "deferred":
            executor = Scripted(
                pool if kind == "threads" else dask_client,
                {0: "fail", 1: "block"} if kind == "threads" else {0: "block", 1: "fail"},
                **({} if kind == "threads" else {"pure": False}),
            )
        try:
            with pytest.raises(
                fpd.ExecutorError,
                match=r"^the executor \(\w+\) running round "
                r"1's local designs failed: ValueError: boom$",
            ):
                executor_design(66).fit(
                    solver="dare", executor=executor, timeout=600.0 if kind == "threads" else 1.0
                )
        finally:
            if kind != "deferred":
                executor.release.set()
        if kind == "threads":  # one worker: the third task never started
            assert len(executor.futures) == 3 and executor.futures[2].cancelled()


@pytest.mark.parametrize("kind", ["threads", "dask"])
def test_a_failing_task_raises_before_earlier_tasks_finish(kind, dask_client):
    """A failure is raised at once even when an earlier task is still running: not after it
    (nor as a timeout). Concurrent futures waited on the earlier tasks before the fix."""
    ctx = (
        concurrent.futures.ThreadPoolExecutor(2)
        if kind == "threads"
        else contextlib.nullcontext(dask_client)
    )
    with ctx as pool:
        executor = Scripted(
            pool, {0: "block", 1: "fail"}, **({} if kind == "threads" else {"pure": False})
        )
        try:
            with pytest.raises(fpd.ExecutorError, match=r"failed: ValueError: boom$"):
                executor_design(66).fit(solver="dare", executor=executor, timeout=1.0)
        finally:
            executor.release.set()


# ---------------------------------------------------------------------------------------------
# Failure reports and local ideals (mutation-testing additions)


def _rewrite_failures(failures):
    """A map-only executor whose round-1 results report ``failures`` (as a remote task
    reports the local designs it could not solve)."""

    def run(fn, job):
        K, G, P, _ = fn(job)
        return (K, G, P, failures) if job[2] == 1 else (K, G, P, [])

    return MapTo(run)


@pytest.mark.parametrize("cls", ["DesignError", "NotStabilizableError"])
def test_a_first_round_failure_without_a_mode_is_a_design_error_naming_the_window(cls):
    """A failed local DARE of round 1 (reported by a task, here without an eigenvalue) is
    raised as DesignError with the task's message and the local window."""
    msg = "the Riccati equation of subsystem 0 in round 1 could not be solved"
    with pytest.raises(fpd.DesignError) as info:
        executor_design().fit(
            solver="dare", executor=_rewrite_failures([(0, cls, msg, None)]), fallback=None
        )
    assert str(info.value) == msg + " (local window [0, 1, 2, 11])"


def test_an_unreachable_own_mode_suggests_actuators():
    A = np.diag([0.5, 2.0, 0.3, 0.4])
    A[0, 2] = A[2, 0] = 0.1
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.0]], 1.0), fpd.Subsystem([2, 3], np.eye(2), 1.0)]
    with pytest.raises(fpd.NotStabilizableError) as info:
        fpd.DistributedFPD(A, 1.0, subs).fit(fallback=None)  # the local diagnosis alone
    assert str(info.value).endswith(
        "; the mode lives on own nodes [1]; its actuators B cannot reach it (in the local "
        "model, where the external nodes are not yet regulated): add or move actuators"
    )
    # the nodes named are those carrying at least 10% of the mode's largest (left
    # eigenvector) component: here the unit eigenvector of the eigenvalue 2 is w
    w = np.array([0.0, 6.0, 8.0, 1.0]) / np.sqrt(101.0)  # 1/sqrt(101) >= 0.1 * 8/sqrt(101)
    one = fpd.Subsystem([0, 1, 2, 3], [[1.0], [0.0], [0.0], [0.0]], 1.0)
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"the eigenvalue 2 .* the mode lives on "
        r"own nodes \[1, 2, 3\]; its actuators",
    ):
        fpd.DistributedFPD(0.5 * np.eye(4) + 1.5 * np.outer(w, w), 1.0, one).fit(fallback=None)


@pytest.mark.parametrize("n", [12, 6])
def test_non_convergence_names_the_subsystems_whose_gains_moved_most(n):
    """The ConvergenceWarning lists the (at most five) subsystems whose gains moved most in
    the last round, largest first, and none that did not move (the isolated last one): the
    change between fit(max_iter=3) and fit(max_iter=2) of the same design."""
    rng = np.random.default_rng(1)
    A = scipy.linalg.block_diag(ring(n, 3.9) + np.diag(rng.uniform(-0.2, 0.2, n)), [[0.5]])
    subs = blocks(n, 2) + [fpd.Subsystem([n], [[1.0]], 0.1)]

    def gains(k):
        with pytest.warns(fpd.ConvergenceWarning) as record:
            d = fpd.DistributedFPD(A, 1e-3, subs).fit(max_iter=k, adaptive=False)
        return d.gains_, str(record[0].message)

    g2, _ = gains(2)
    g3, message = gains(3)
    moved = np.array([np.max(np.abs(a - b)) for a, b in zip(g3, g2, strict=True)])
    assert moved[-1] == 0 and np.all(moved[:-1] > 0)
    worst = np.argsort(-moved[:-1], kind="stable")[:5].tolist()
    assert f"; the gains of subsystems {worst} moved most in the last round;" in message


def test_local_ideal_of_a_dense_sigma_is_the_inverse_of_its_blocks():
    """Q_i = blockdiag(inv(Sigma[own, own]), w inv(Sigma[ext, ext])) for a full SPD Sigma,
    exactly symmetric (a precision matrix)."""
    rng = np.random.default_rng(3)
    M = rng.standard_normal((8, 8))
    Sigma = 1e-3 * (M @ M.T / 8 + np.eye(8))
    d = fpd.DistributedFPD(ring(8, 3.0), Sigma, blocks(8, 2), external_weight=0.25)
    for i in range(4):
        W, Q = d.window(i), d.local_problem(i)[2]
        own, ext = W[:2], W[2:]
        np.testing.assert_array_equal(Q, Q.T)
        np.testing.assert_allclose(Q[:2, :2], np.linalg.inv(Sigma[np.ix_(own, own)]), rtol=1e-10)
        np.testing.assert_allclose(
            Q[2:, 2:], 0.25 * np.linalg.inv(Sigma[np.ix_(ext, ext)]), rtol=1e-10
        )
        assert not Q[:2, 2:].any()


def test_designs_kept_after_later_failures_are_their_windows_dares():
    """Local designs that fail in a later round keep their previous model, gain and controller
    covariance: every stored gains_[i] and controller_covs_[i] is still the solution of the
    DARE of local_problem(i) (Gamma*_i = inv(R_i + B_i' P_i B_i))."""
    S = networks.scale_free_graph(30, 2, rng=6)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)
    # the best iterate kept has designs kept from before
    quiet_fit(d, max_iter=6, acceleration=None, fallback=None)
    assert d.history_["failed"].tolist() == [0, 0, 2, 2, 5, 2]
    for i in range(len(d.subsystems)):
        Ai, Bi, Qi, Ri = d.local_problem(i)
        K, P, _ = solve_riccati(Ai, Bi, Qi, Ri)
        np.testing.assert_allclose(d.gains_[i], K, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(
            d.controller_covs_[i], np.linalg.inv(Ri + Bi.T @ P @ Bi), rtol=1e-6
        )


def test_construction_messages_and_structure():
    """A single Subsystem is accepted and kept as given; a node in no window still has its
    column in the (sum m_i, n) global gain; the validation messages read in full."""
    A = scipy.linalg.block_diag(ring(6, 3.0), [[0.5]])  # node 6: isolated, owned by nobody
    sub = fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1)
    d = fpd.DistributedFPD(A, 1e-3, sub)
    assert d.subsystems == (sub,) and d.subsystems[0] is sub
    with pytest.raises(
        fpd.FPDValueError, match=r"^this DistributedFPD is not fitted yet; call fit\(\) first$"
    ):
        d.global_gain()
    quiet_fit(d)
    assert d.global_gain().shape == (1, 7) and d.closed_loop().nstates == 7
    np.testing.assert_array_equal(d.global_gain()[:, d.windows_[0]], d.gains_[0])
    assert len(d.windows_[0:1]) == 1 and len(d.gains_[1:]) == 0
    np.testing.assert_array_equal(d.windows_[0:1][0], d.windows_[0])
    for kwargs, exc, message in [
        (dict(halo=-1), fpd.FPDValueError, "halo must be a non-negative integer, got -1"),
        (dict(dt=np.inf), fpd.FPDArgumentError, "dt must be a positive number or True, got inf"),
        (dict(dt="1"), fpd.FPDArgumentError, "dt must be a positive number or True, got '1'"),
    ]:
        with pytest.raises(exc) as info:
            fpd.DistributedFPD(A, 1e-3, sub, **kwargs)
        assert str(info.value) == message
    for kwargs, message in [
        (dict(max_iter=2.0), "max_iter must be a positive integer, got 2.0"),
        (dict(timeout=0), "timeout must be in (0, 1e+12], got 0"),
    ]:
        with pytest.raises(fpd.FPDError) as info:
            d.fit(**kwargs)
        assert str(info.value) == message
    part = fpd.DistributedFPD.from_partition(ring(6, 3.0), 1e-3, np.arange(6) // 2)
    assert part.dt == 1
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"^labels must be \(6,\), one block label "
        r"per node, got shape \(1, 6\)$",
    ):
        fpd.DistributedFPD.from_partition(
            ring(6, 3.0), 1e-3, scipy.sparse.csr_matrix(np.arange(6) // 2)
        )


def test_progress_bar_reports_non_convergence(capsys):
    with pytest.warns(fpd.ConvergenceWarning):
        small_ring_design().fit(max_iter=2, progress=True)
    assert capsys.readouterr().err.rstrip().endswith("not converged: max|dK| 1.57e-04")


def test_an_unactuated_own_node_coupled_to_a_neighbour_is_diagnosed_as_an_own_mode():
    """Node 1 of subsystem 0 is unstable (a = 2), has no actuator and is coupled to node 2 of
    the neighbour. With external rows that do not depend on the own nodes (zero or random
    start) the mode is the own node's, whatever its left eigenvector on node 2: the advice is
    to add or move actuators. Only the open-loop start can make an external mode."""
    A = np.diag([0.5, 2.0, 0.3])
    A[1, 2] = 0.5
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.0]], 1.0), fpd.Subsystem([2], [[1.0]], 1.0)]
    for init in ("zero", "random"):
        with pytest.raises(
            fpd.NotStabilizableError,
            match=r"the mode lives on own nodes \[1\]; "
            r"its actuators B cannot reach it .*add or move actuators$",
        ):
            fpd.DistributedFPD(A, 1.0, subs).fit(init=init, rng=0, fallback=None)
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"own nodes \[1\] and external nodes "
        r"\[2\]: an unstable external mode .*try init='zero'",
    ):
        fpd.DistributedFPD(A, 1.0, subs).fit(init="open-loop", fallback=None)


# ---------------------------------------------------------------------------------------------
# Mutation-testing pass 2 (branch mut-dist)


def test_an_unstable_unowned_external_node_is_diagnosed_as_such():
    """Node 1 (unstable, a = 2) is owned by nobody: in the window of subsystem 0 it keeps its
    open-loop row, which depends on the own node 2 but not on the actuated node 0. With a zero
    or random start the owned external rows do not depend on the own nodes, so such a mode is
    made by the unowned nodes' rows: the error says so (not "the initialisation", and not an
    own mode: the own eigenvalues are 0.5), and giving node 1 an owner, whose actuator reaches
    it through node 3, gives a stable design."""
    A = np.diag([0.5, 2.0, 0.5, 0.4])
    A[1, 2], A[1, 3] = 0.3, 1.0
    subs = [fpd.Subsystem([0, 2], [[1.0], [0.0]], 1.0), fpd.Subsystem([3], [[1.0]], 1.0)]
    for init in ("zero", "random"):
        with pytest.raises(fpd.NotStabilizableError) as info:
            fpd.DistributedFPD(A, 1.0, subs).fit(init=init, rng=0, fallback=None)
        assert info.value.eigenvalue == pytest.approx(2.0)
        assert str(info.value).endswith(
            "; the mode lives on own nodes [2] and external nodes [1]: an unstable external "
            "mode it cannot influence, made by its model of the external rows; external nodes "
            "owned by no subsystem keep their open-loop rows, truncated to the window (give "
            "them an owner), or use a larger halo or more actuators"
        )
    owned = [subs[0], fpd.Subsystem([3, 1], [[1.0], [0.0]], 1.0)]
    d = fpd.DistributedFPD(A, 1.0, owned).fit()
    assert d.converged_ and d.stable_


def test_a_numerically_singular_sparse_sigma_is_refused_as_the_dense_one():
    """Sigma = L L' with L = I - 3e4 (subdiagonal) has an exact Cholesky factor with a unit
    diagonal but a condition number of 7e26: refused as numerically singular given dense or
    sparse. (The sparse check read the factor's diagonal only and accepted it; a window that
    lists the nodes in reverse order then failed with numpy's LinAlgError.) A well-conditioned
    sparse block passes."""
    Lf = np.eye(3) - 3e4 * np.eye(3, k=-1)
    bad = Lf @ Lf.T
    subs = [
        fpd.Subsystem([2, 1, 0], np.ones((3, 1)), 1.0),
        fpd.Subsystem([5, 4, 3], np.ones((3, 1)), 1.0),
    ]
    with pytest.raises(
        fpd.FPDValueError,
        match=r"^Sigma is numerically singular: condition "
        r"number about 7\.\d+e\+26 in the block of node 3 exceeds 1/eps$",
    ):
        fpd.DistributedFPD(
            0.5 * np.eye(6), scipy.sparse.block_diag([np.eye(3), bad]).tocsr(), subs, halo=0
        )
    with pytest.raises(
        fpd.FPDValueError,
        match=r"^Sigma is numerically singular: condition "
        r"number 7\.\d+e\+26 \(of the matrix\)",
    ):
        fpd.DistributedFPD(0.5 * np.eye(6), scipy.linalg.block_diag(np.eye(3), bad), subs, halo=0)
    good = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]])
    d = fpd.DistributedFPD(
        0.5 * np.eye(6), scipy.sparse.block_diag([np.eye(3), good]).tocsr(), subs, halo=0
    )
    np.testing.assert_allclose(d.local_problem(1)[2], np.linalg.inv(good[::-1, ::-1]), rtol=1e-12)


def test_a_sparse_sigma_block_whose_inverse_overflows_is_refused_as_the_dense_one():
    """A block of subnormal scale (6e-309 [[1, .5], [.5, 1]]) has an inverse beyond the float
    range: refused as numerically singular given dense or sparse, with no numpy warning (the
    sparse path stored Inf entries in the inverse with an overflow RuntimeWarning)."""
    S = np.eye(4)
    S[:2, :2] = 6e-309 * np.array([[1.0, 0.5], [0.5, 1.0]])
    subs = [
        fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0),
        fpd.Subsystem([2, 3], np.ones((2, 1)), 1.0),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            fpd.FPDValueError,
            match=r"^Sigma is numerically singular: condition "
            r"number about inf in the block of node 0 exceeds 1/eps$",
        ):
            fpd.DistributedFPD(0.5 * np.eye(4), scipy.sparse.csr_matrix(S), subs, halo=0)
        with pytest.raises(fpd.FPDValueError, match=r"^Sigma is numerically singular"):
            fpd.DistributedFPD(0.5 * np.eye(4), S, subs, halo=0)


def test_the_method_of_the_dense_centralised_design_reaches_fpd_design():
    """centralised_design(method=...) is fpd_design with that Riccati solver (slycot is a
    dependency): the same gain, and the design records the method."""
    d = small_ring_design()
    A, B = fpd.cml_jacobian(12, 3.0, 0.33), d.input_matrix()
    for method in ("scipy", "slycot"):
        got = d.centralised_design(method=method)
        ref = fpd.fpd_design(A, B, Sigma=1e-3 * np.eye(12), Gamma=0.1 * np.eye(6), method=method)
        assert got.method == method
        np.testing.assert_array_equal(got.K, ref.K)


def test_spectral_radius_without_an_arpack_estimate_respects_the_callers_bound_budget():
    """When ARPACK finds no eigenvalue, the value returned is the upper bound computed within
    the caller's budget (here a fill budget that stops the power bound at A_cl^1), the one
    certificate=True reports; the default budget would square up to A_cl^64 (tighter, and more
    work than the caller allowed)."""
    n = 2002
    A = scipy.sparse.diags([np.full(n, 0.5), np.full(n - 1, 0.9)], [0, 1]).tocsr()
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1).fit()
    opts = dict(maxiter=1, tol=1e-14, fill_budget=1e4)
    with pytest.warns(fpd.FPDWarning, match="returning its rigorous upper bound"):
        value = d.spectral_radius(**opts)
    cert = d.spectral_radius(certificate=True, **opts)
    assert cert.method == "bound(k=1)" and np.isnan(cert.radius) and cert.proved
    assert value == cert.upper
    assert d.spectral_radius("bound") < value < 1


def test_a_failed_refit_leaves_the_design_unfitted():
    """A re-fit that raises leaves none of the fitted attributes of the class docstring, and
    local_problem(i) is again the open-loop window model A[W_i, W_i] (not the failed fit's
    predecessor's model)."""
    A = ring(30, 3.9)
    d = fpd.DistributedFPD(A, 1e-3, blocks(30, 2)).fit()
    W = d.window(0)
    assert not np.array_equal(d.local_problem(0)[0], A[np.ix_(W, W)])  # the fitted model
    with pytest.raises(fpd.NotStabilizableError):
        d.fit(init="open-loop", fallback=None)
    for name in (
        "gains_",
        "windows_",
        "controller_covs_",
        "local_models_",
        "n_iter_",
        "converged_",
        "stable_",
        "certificate_",
        "history_",
    ):
        assert not hasattr(d, name), name
    np.testing.assert_array_equal(d.local_problem(0)[0], A[np.ix_(W, W)])


def _fit_warnings(design, **kw):
    """``design.fit(**kw)`` and its warning messages by category."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        design.fit(**kw)
    return {w.category: str(w.message) for w in record}


_TRY = (
    "Try a larger halo, more or other actuators (e.g. one per node), another init, a "
    "smaller damping or more rounds"
)


def test_the_convergence_warning_says_why_the_fit_stopped():
    """Rounds exhausted: the last residual against tol * damping (damping 0.5 here), the
    subsystems that moved most, the certificate, what to try. A local design that failed in a
    later round (reported by a task, adaptive=False): that failure instead, nothing about moved
    gains, and the round-1 design is kept."""
    d = small_ring_design()
    got = _fit_warnings(d, max_iter=3, damping=0.5, adaptive=False)
    assert set(got) == {fpd.ConvergenceWarning}
    last = d.history_["residual"][-1]
    assert last != d.history_["residual"][-2]
    assert re.fullmatch(
        re.escape(
            f"DistributedFPD did not converge: max |dK| = {last:.3g} >= tol * damping = "
            f"5e-09 after 3 rounds; the gains of subsystems "
        )
        + r"\[\d(, \d){4}\]"
        + re.escape(
            f" moved most in the last round; the design keeps the best iterate "
            f"({d.certificate_}). {_TRY}"
        ),
        got[fpd.ConvergenceWarning],
    )
    msg = "the Riccati equation of subsystem 0 in round 2 could not be solved"

    def fail_in_round_2(fn, job):
        K, G, P, _ = fn(job)
        return (K, G, P, [(0, "DesignError", msg, None)] if job[2] == 2 else [])

    d = executor_design()
    got = _fit_warnings(d, executor=MapTo(fail_in_round_2), adaptive=False)
    assert got == {
        fpd.ConvergenceWarning: (
            f"DistributedFPD did not converge: a local design failed in round 2: {msg}; the design "
            f"keeps the best iterate ({d.certificate_}). {_TRY}"
        )
    }
    one = quiet_fit(executor_design(), max_iter=1)
    assert d.n_iter_ == 1 and not d.converged_
    np.testing.assert_array_equal(d.global_gain(), one.global_gain())


def test_the_stability_warning_says_whether_the_local_designs_converged():
    """An unstable global loop after 3 rounds of a fit that did not converge, and after a
    converged fit (blocks of three on the chaotic ring: stable only in the local models)."""
    d = fpd.DistributedFPD(ring(30, 3.9), 1e-3, blocks(30, 3))
    got = _fit_warnings(d, max_iter=3, fallback=None)
    assert set(got) == {fpd.ConvergenceWarning, fpd.StabilityWarning} and not d.converged_
    unstable = (
        "the global closed loop A - sum_i B_i K_i E_i of this DistributedFPD is not "
        f"certified Schur stable ({d.certificate_}): stable_ = False"
    )
    assert got[fpd.StabilityWarning] == unstable
    d = fpd.DistributedFPD(ring(33, 3.9), 1e-3, blocks(33, 3))
    got = _fit_warnings(d, fallback=None)
    assert d.converged_ and got == {
        fpd.StabilityWarning: (
            "the global closed loop A - sum_i B_i K_i E_i of this DistributedFPD is not certified "
            f"Schur stable ({d.certificate_}): stable_ = False; the local designs converged, but "
            "they are stable only in their own models"
        )
    }


def test_the_dropped_couplings_warning_names_five_own_nodes_and_counts_the_rest():
    """halo=0 on a ring in blocks of two: each of the 24 own nodes is coupled to a node of
    the next block, outside its window. The warning names the first five (subsystem, own node,
    the nodes outside) and counts the other 19; with one such node it names just that one."""
    with pytest.warns(UserWarning) as record:
        fpd.DistributedFPD(ring(24, 3.0), 1e-3, blocks(24, 2), halo=0)
    fix = ". Increase halo or list the nodes in Subsystem(external=...)."
    head = (
        "A couples own nodes to nodes outside their windows, and these couplings are missing "
        "from the local models: "
    )
    assert [str(w.message) for w in record] == [
        head + "subsystem 0: own node 0 to nodes [23]; subsystem 0: own node 1 to nodes [2]; "
        "subsystem 1: own node 2 to nodes [1]; subsystem 1: own node 3 to nodes [4]; "
        "subsystem 2: own node 4 to nodes [3] (and 19 more own nodes)" + fix
    ]
    subs = [
        fpd.Subsystem([0, 1], np.ones((2, 1)), 0.1, external=[2]),
        fpd.Subsystem(range(2, 8), np.ones((6, 1)), 0.1),
    ]
    with pytest.warns(UserWarning) as record:
        fpd.DistributedFPD(ring(8, 3.0), 1e-3, subs)
    assert [str(w.message) for w in record] == [head + "subsystem 0: own node 0 to nodes [7]" + fix]


def test_argument_errors_read_exactly():
    """The messages a user sees for a system instead of a matrix, a sparse A with NaN, a node
    just outside the network (first in its subsystem), labels of shape (n, 1), an
    external_weight just above 1e6, fit's real-valued arguments (open or closed lower ends,
    non-finite and non-numeric values, a timeout just above 1e12), track_radius and an object
    that is no executor."""
    sub = [fpd.Subsystem([0], [[1.0]], 1.0)]
    cases = [
        (
            lambda: fpd.DistributedFPD(control.tf([1], [1, 2]), 1.0, sub),
            fpd.FPDArgumentError,
            "A must be a matrix (array or scipy.sparse), got TransferFunction; pass sys.A",
        ),
        (
            lambda: fpd.DistributedFPD(scipy.sparse.csr_matrix(np.diag([1.0, np.nan])), 1.0, sub),
            fpd.FPDValueError,
            "A must be finite, got NaN or Inf entries",
        ),
        (
            lambda: fpd.DistributedFPD(np.eye(4), 1.0, [_sub([0, 1]), _sub([4, 2])]),
            fpd.FPDValueError,
            "subsystems[1].own contains node 4, outside the network's nodes 0..3",
        ),
        (
            lambda: fpd.DistributedFPD.from_partition(np.eye(6), 1.0, np.zeros((6, 1), int)),
            fpd.FPDDimensionError,
            "labels must be (6,), one block label per node, got shape (6, 1)",
        ),
        (
            lambda: fpd.DistributedFPD(np.eye(2), 1.0, sub, external_weight=1e6 + 0.5),
            fpd.FPDValueError,
            "external_weight must be in [0, 1e+06], got 1000000.5",
        ),
    ]
    for kwargs, exc, message in [
        (dict(tol=0.0), fpd.FPDValueError, "tol must be in (0, 1e+300], got 0.0"),
        (dict(damping=2.0), fpd.FPDValueError, "damping must be in [1e-06, 1], got 2.0"),
        (dict(tol=float("nan")), fpd.FPDArgumentError, "tol must be a real number, got nan"),
        (dict(damping="0.5"), fpd.FPDArgumentError, "damping must be a real number, got '0.5'"),
        (
            dict(timeout=1e12 + 0.5),
            fpd.FPDValueError,
            "timeout must be in (0, 1e+12], got 1000000000000.5",
        ),
        (
            dict(track_radius=-1),
            fpd.FPDValueError,
            "track_radius must be a non-negative integer (largest n tracked), got -1",
        ),
        (
            dict(executor=object()),
            fpd.FPDArgumentError,
            "executor must have a submit(fn, *args) or map(fn, iterable) method, got object",
        ),
    ]:
        cases.append(
            (lambda kw=kwargs: fpd.DistributedFPD(np.eye(2), 1.0, sub).fit(**kw), exc, message)
        )
    for call, exc, message in cases:
        with pytest.raises(exc) as info:
            call()
        assert str(info.value) == message


def test_from_partition_defaults_and_an_unspecified_time_step():
    """from_partition's defaults: one broadcast input per block, Gamma = 1, halo 1; dt=True
    (a discrete time step left unspecified) is kept, down to the closed loop."""
    d = fpd.DistributedFPD.from_partition(ring(6, 3.0), 1e-3, np.arange(6) // 2, dt=True)
    _, B, _, R = d.local_problem(0)
    assert d.window(0).tolist() == [0, 1, 2, 5] and d.halo == 1
    np.testing.assert_array_equal(B, [[1.0], [1.0], [0.0], [0.0]])
    np.testing.assert_array_equal(R, [[1.0]])
    assert d.dt is True and quiet_fit(d).closed_loop().dt is True


def test_the_progress_bar_names_the_rounds_and_says_how_the_fit_ended(capsys, monkeypatch):
    """progress=False (the default) prints nothing. progress=True draws 'DistributedFPD
    rounds [bar] k/max_iter  time' on stderr: at the last round with that round's residual,
    at the end with whether the fit converged and the last residual."""
    d = small_ring_design().fit()
    assert capsys.readouterr() == ("", "")
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # frames are drawn on a terminal
    d.fit(progress=True)
    last = d.history_["residual"][-1]
    draws = capsys.readouterr().err.split("\r")
    assert d.n_iter_ == 4 and re.fullmatch(
        r"DistributedFPD rounds \[#\.{29}\] 4/100 +\d+\.\ds  converged: max\|dK\| "
        + re.escape(f"{last:.2e}")
        + "\n",
        draws[-1],
    )
    with pytest.warns(fpd.ConvergenceWarning):
        d.fit(max_iter=2, progress=True)
    second = d.history_["residual"][1]
    assert second != last
    draws = capsys.readouterr().err.split("\r")
    bar = r"DistributedFPD rounds \[#{30}\] 2/2 +\d+\.\ds  "
    assert re.fullmatch(bar + re.escape(f"max|dK| {second:.2e}"), draws[-2])
    assert re.fullmatch(bar + re.escape(f"not converged: max|dK| {second:.2e}") + "\n", draws[-1])


def test_fit_defaults_and_the_damped_stopping_rule():
    """max_iter defaults to 100 rounds; the spectral radius is tracked every round up to 200
    nodes by default; a damped fit stops at the first round whose residual is below
    tol * damping (here 5e-9), not before."""
    with pytest.warns(fpd.ConvergenceWarning, match=r"after 100 rounds"):
        crawl = fpd.DistributedFPD(ring(5, 3.0), 1e-3, paper_subsystems()).fit(
            damping=1e-6, adaptive=False, acceleration=None
        )
    assert crawl.n_iter_ == 100
    for n in (200, 201):
        d = fpd.DistributedFPD.from_partition(
            fpd.cml_jacobian(n, 3.0, 0.33, sparse=True), 1e-3, np.arange(n) // 2, Gamma=0.1
        ).fit()
        rho = d.history_["spectral_radius"]
        assert d.n_iter_ > 2 and np.all(np.isfinite(rho[:-1]) == (n <= 200))
    d = small_ring_design().fit(damping=0.5)
    h = d.history_["residual"]
    assert d.converged_ and h[-1] < 1e-8 * 0.5 <= h[-2]


class _RaisingMap:
    """An executor whose ``map`` raises ``error``."""

    def __init__(self, error):
        self.error = error

    def map(self, fn, jobs):
        raise self.error


class GetTimeout(Exception):
    """A third-party timeout that is not a TimeoutError (named like one)."""


class Expired(TimeoutError):
    """A TimeoutError not named like one."""


def test_executor_timeouts_are_recognised_by_class_or_name():
    """An executor failure is reported as a timeout when it is a TimeoutError or its class
    name says Timeout (third-party executors' own timeout classes); anything else as a failure
    with its class and message."""
    what = "the executor (_RaisingMap) running round 1's local designs"
    for error, message in [
        (
            GetTimeout("late"),
            f"{what} did not finish within timeout = 5 s (are its workers alive?)",
        ),
        (Expired("late"), f"{what} did not finish within timeout = 5 s (are its workers alive?)"),
        (RuntimeError("boom"), f"{what} failed: RuntimeError: boom"),
    ]:
        with pytest.raises(fpd.ExecutorError) as info:
            executor_design().fit(executor=_RaisingMap(error), timeout=5.0)
        assert str(info.value) == message and info.value.__cause__ is error


def test_a_later_failure_of_the_one_by_one_solver_names_the_subsystem_and_round():
    """solver='dare' (control.dare one problem at a time) reports a failed local DARE as the
    stacked solver does: the subsystem and the round, then why."""
    d = divergent_scale_free_design()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(
            fpd.ConvergenceWarning,
            match=r"did not converge: a local design "
            r"failed in round 3: the Riccati equation of subsystem \d+ in round 3 "
            r"could not be solved: slycot: ",
        ):
            d.fit(adaptive=False, solver="dare", acceleration=None)
    assert d.n_iter_ == 2 and not d.converged_


def test_a_fit_whose_residual_grows_tenfold_at_the_smallest_damping_says_it_diverged():
    """A 20-node scale-free graph in pairs: at damping 1/64 the residual jumps more than ten
    times above the best one, and the fit stops saying it diverged."""
    S = networks.scale_free_graph(20, 2, rng=2)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        with pytest.warns(fpd.ConvergenceWarning) as record:
            d.fit()
    h = d.history_
    best = np.min(h["residual"][1:])
    assert h["residual"][-1] > 10 * best and h["damping"][-1] == 1 / 64
    assert re.search(
        rf"did not converge: the message passing diverged \(max \|dK\| = "
        rf"{h['residual'][-1]:.3g}, best {best:.3g} in round \d+\) at damping "
        r"0\.015625;",
        str(record[0].message),
    )


def test_batched_tasks_carry_the_previous_riccati_solutions_as_warm_starts():
    """The stacked solver is warm-started: each round's task carries the previous round's
    Riccati solutions (None in round 1, and always None for solver='dare'); a local design
    reported failed in round 2 keeps its round-1 solution as its warm start for round 3."""
    seen = []
    msg = "the Riccati equation of subsystem 0 in round 2 could not be solved"

    def record(fn, job):
        out = fn(job)
        seen.append((job, out))
        return (*out[:3], [(0, "DesignError", msg, None)] if job[2] == 2 else [])

    quiet_fit(executor_design(), executor=MapTo(record), solver="batched", max_iter=3)
    (job1, out1), (job2, out2), (job3, _) = seen  # one task per round
    assert [job[2] for job in (job1, job2, job3)] == [1, 2, 3] and job1[7] is None
    assert {job[0] for job, _ in seen} == {"batched"}
    np.testing.assert_array_equal(job2[7], out1[2])
    kept = out2[2].copy()
    kept[0] = out1[2][0]
    np.testing.assert_array_equal(job3[7], kept)
    seen.clear()
    quiet_fit(executor_design(), executor=MapTo(record), solver="dare", max_iter=3)
    assert len(seen) == 3 and all(job[0] == "dare" and job[7] is None for job, _ in seen)


def test_non_finite_gains_from_a_task_are_an_infinite_residual_not_a_crash():
    """A task that returns NaN gains without reporting a failure (e.g. a worker's broken
    numerics): the round's residual and tracked spectral radius are inf, the subsystem is
    named first among those that moved most, and the design is not certified stable."""

    def nan_gains(fn, job):
        K, G, P, fails = fn(job)
        if job[2] == 2:
            K = K.copy()
            K[0] = np.nan  # subsystem 0's whole gain
        return K, G, P, fails

    d = executor_design()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        d.fit(executor=MapTo(nan_gains), max_iter=2, adaptive=False, fallback=None)
    h = d.history_
    assert h["residual"][-1] == np.inf and h["spectral_radius"][-1] == np.inf and not d.stable_
    message = next(str(w.message) for w in record if w.category is fpd.ConvergenceWarning)
    assert "max |dK| = inf >= " in message and "the gains of subsystems [0, " in message


# Subsystem and SubsystemTable (fpd_control.distributed.subsystem): forms, stored values, messages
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
    assert fpd.Subsystem(7, 1.0, 1.0).own.tolist() == [7]  # a scalar: one node


def test_from_partition_every_form_equals_the_list_of_subsystems():
    """A (k, b, m) actuator stack, one (m, m) Gamma for all blocks and a (k, m, m) Gamma stack
    give the table of the equivalent list of Subsystem objects: the same flat arrays (types
    included), Gamma blocks exactly symmetric (an asymmetry at rounding level is averaged
    out), their inverses those of numpy.linalg.inv, and nothing stored for halo externals."""
    from fpd_control.distributed.subsystem import SubsystemTable

    rng = np.random.default_rng(0)
    labels = np.array([2, 2, 0, 0, -1, 5, 5])  # blocks 0, 2, 5; node 4 unowned
    own = [[2, 3], [0, 1], [5, 6]]
    Bs = rng.standard_normal((3, 2, 2))
    G2 = np.array([[2.0, 0.5], [0.5, 1.0]])
    Gs = _spd_stack(rng, 3, 2)
    Gs_noisy = Gs.copy()
    Gs_noisy[1, 0, 1] *= 1 + 1e-13  # relative asymmetry 1e-13: accepted
    for B, Gamma, Gamma_list in [
        (Bs, G2, [G2] * 3),
        (Bs, Gs_noisy, list(Gs)),
        ("node", Gs, list(Gs)),
    ]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            table = SubsystemTable.from_partition(labels, B=B, Gamma=Gamma)
        B_list = [np.eye(2)] * 3 if isinstance(B, str) else list(Bs)
        ref = SubsystemTable.from_subsystems(
            [fpd.Subsystem(o, Bi, Gi) for o, Bi, Gi in zip(own, B_list, Gamma_list, strict=True)]
        )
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


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (
            dict(B=np.ones((2, 2, 1))),
            fpd.FPDDimensionError,
            r"^B as a stack must be \(3, b, m\) for 3 blocks of b nodes, got shape \(2, 2, 1\) "
            r"\(block sizes \[2\]\)$",
        ),
        (dict(B=np.ones((3, 3, 1))), fpd.FPDDimensionError, r"^B as a stack must be \(3, b, m\)"),
        (
            dict(B=np.full((3, 2, 1), np.nan)),
            fpd.FPDValueError,
            r"^B must be finite, got NaN or Inf entries$",
        ),
        (
            dict(B=np.ones((3, 2, 1, 1))),
            fpd.FPDDimensionError,
            r"^B must be a \(b, m\) array, a \(k, b, m\) stack, 'broadcast' or 'node', got shape "
            r"\(3, 2, 1, 1\)$",
        ),
        (
            dict(B=[np.ones((2, 1)), np.ones((3, 1)), np.ones((2, 1))]),
            fpd.FPDDimensionError,
            r"^B\[1\] must be \(2, \?\), got \(3, 1\)$",
        ),
        (
            dict(B={"a": 1}),
            fpd.FPDArgumentError,
            r"^B must be 'broadcast', 'node', a \(b, m\) array or one array per block",
        ),
        (
            dict(labels="abc"),
            fpd.FPDArgumentError,
            r"^labels must be a 1-D array of integer block labels, got entries of type",
        ),
        (
            dict(labels=[]),
            fpd.FPDDimensionError,
            r"^labels must be a non-empty 1-D array, got shape \(0,\)$",
        ),
        (
            dict(labels=[0.5, 1.0]),
            fpd.FPDArgumentError,
            r"^labels must be integers \(the block of each node\)$",
        ),
        (
            dict(Gamma=True),
            fpd.FPDArgumentError,
            r"^Gamma must be a positive variance or SPD matrices, got True$",
        ),
        (dict(Gamma=0.0), fpd.FPDValueError, r"^Gamma must be a positive variance, got 0.0$"),
        (
            dict(Gamma=5e-324),
            fpd.FPDValueError,
            r"^Gamma is too close to singular: its inverse overflows",
        ),
        (
            dict(Gamma="big"),
            fpd.FPDArgumentError,
            r"^Gamma must be a variance or SPD matrices, got entries of type",
        ),
        (
            dict(B="node", Gamma=np.ones((2, 3))),
            fpd.FPDDimensionError,
            r"^Gamma must be square, got \(2, 3\)$",
        ),
        (
            dict(Gamma=np.ones((3, 2))),
            fpd.FPDDimensionError,
            r"^Gamma of shape \(3, 2\) fits blocks of 3 inputs, but the blocks have \[1\] inputs; "
            r"give one Gamma per block$",
        ),
        (
            dict(B="node", Gamma=[[1.0, 2.0], [2.0, 1.0]]),
            fpd.FPDValueError,
            r"^Gamma must be positive definite",
        ),
        (
            dict(Gamma=_gamma_stack(k=2)),
            fpd.FPDDimensionError,
            r"^Gamma as a stack must be \(3, m, m\), got shape \(2, 1, 1\)$",
        ),
        (
            dict(Gamma=_gamma_stack(m=2)),
            fpd.FPDDimensionError,
            r"^Gamma as a stack must be \(3, m, m\), got shape \(3, 2, 2\)$",
        ),
        (
            dict(B="node", Gamma=_gamma_stack(m=2)[:, :, :1]),
            fpd.FPDDimensionError,
            r"^Gamma as a stack must be \(3, m, m\), got shape \(3, 2, 1\)$",
        ),
        (
            dict(Gamma=np.ones(3)),
            fpd.FPDDimensionError,
            r"^Gamma must be a scalar, an \(m, m\) matrix or a \(k, m, m\) stack, "
            r"got shape \(3,\)$",
        ),
        (
            dict(Gamma=np.stack([np.eye(1), np.eye(1), np.full((1, 1), np.inf)])),
            fpd.FPDValueError,
            r"^Gamma must be finite, got NaN or Inf entries$",
        ),
        (
            dict(B="node", Gamma=np.stack([np.eye(2), [[1.0, 0.0], [1e-6, 1.0]], np.eye(2)])),
            fpd.FPDValueError,
            r"^Gamma\[1\] must be symmetric$",
        ),
        (
            dict(
                B="node",
                Gamma=np.stack(
                    [1e6 * np.eye(2), 1e-6 * np.array([[1.0, 1e-8], [0.0, 1.0]]), np.eye(2)]
                ),
            ),
            fpd.FPDValueError,
            r"^Gamma\[1\] must be symmetric$",
        ),  # relative to each block
        (
            dict(B="node", Gamma=np.stack([np.eye(2), np.eye(2), [[1.0, 2.0], [2.0, 1.0]]])),
            fpd.FPDValueError,
            r"^Gamma\[2\] must be positive definite, got smallest eigenvalue -1$",
        ),
    ],
)
def test_subsystem_table_validation_messages(kwargs, exc, match):
    """SubsystemTable.from_partition names the argument, the block and what is wrong."""
    from fpd_control.distributed.subsystem import SubsystemTable

    kw = dict(labels=np.arange(6) // 2, B="broadcast", Gamma=1.0)
    kw.update(kwargs)
    labels = kw.pop("labels")
    with pytest.raises(exc, match=match):
        SubsystemTable.from_partition(labels, **kw)


def test_subsystem_table_symmetry_tolerance_is_relative_to_each_block():
    """An asymmetry of 1e-12 relative to a block of scale 1e6 is rounding (accepted and
    averaged out), while the same relative asymmetry 1e-8 is refused (previous case)."""
    from fpd_control.distributed.subsystem import SubsystemTable

    big = 1e6 * np.array([[2.0, 1.0 + 1e-12], [1.0, 2.0]])
    t = SubsystemTable.from_partition(
        np.arange(6) // 2, B="node", Gamma=np.stack([np.eye(2), big, np.eye(2)])
    )
    np.testing.assert_allclose(t.Gamma_flat[4:8], ((big + big.T) / 2).ravel(), rtol=1e-15)


@pytest.mark.parametrize(
    ("subsystems", "exc", "match"),
    [
        (5, fpd.FPDArgumentError, r"^subsystems must be a sequence of fpd.Subsystem, got int$"),
        ([], fpd.FPDValueError, r"^subsystems must contain at least one Subsystem, got none$"),
        (
            [fpd.Subsystem([0], 1.0, 1.0), "x"],
            fpd.FPDArgumentError,
            r"^subsystems\[1\] must be an fpd.Subsystem, got str$",
        ),
    ],
)
def test_subsystem_table_from_subsystems_messages(subsystems, exc, match):
    from fpd_control.distributed.subsystem import SubsystemTable

    with pytest.raises(exc, match=match):
        SubsystemTable.from_subsystems(subsystems)


def test_halo_zero_on_decoupled_blocks_is_the_centralised_design():
    """``halo=0`` (documented: a non-negative integer) gives windows of the own nodes only; on
    a network of uncoupled blocks that loses nothing, so the fit converges at once to the
    centralised design's gains."""
    blk = np.array([[1.2, 0.3], [0.0, 0.9]])
    A = scipy.linalg.block_diag(blk, 0.5 * blk)
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.5]], 0.3), fpd.Subsystem([2, 3], [[0.0], [1.0]], 0.3)]
    d = fpd.DistributedFPD(A, 0.1, subs, halo=0).fit(solver="dare")
    assert d.halo == 0 and [list(w) for w in d.windows_] == [[0, 1], [2, 3]]
    assert d.converged_ and d.stable_
    K = d.centralised_design().K
    np.testing.assert_allclose(d.global_gain(), K, rtol=1e-9, atol=1e-12)


def test_anderson_least_squares_is_a_qr_of_the_history():
    """The mixing coefficients solve the least-squares problem of the stacked history as
    lstsq does, also when two columns are within 1e-9 of each other (the residual is what
    counts there) and when one is in the span of the others (dropped, not a NaN)."""
    from fpd_control.distributed.fit import _least_squares

    rng = np.random.default_rng(5)
    cols = [rng.standard_normal(500) for _ in range(3)]
    f = rng.standard_normal(500)
    ref = np.linalg.lstsq(np.stack(cols, axis=1), f, rcond=None)[0]
    np.testing.assert_allclose(_least_squares(cols, f), ref, rtol=1e-12)
    close = [cols[0], cols[0] + 1e-9 * cols[1], cols[2]]
    M = np.stack(close, axis=1)
    best = np.linalg.norm(f - M @ np.linalg.lstsq(M, f, rcond=None)[0])
    assert np.linalg.norm(f - M @ _least_squares(close, f)) <= best * (1 + 1e-6)
    dependent = [cols[0], cols[1], 2 * cols[0] - cols[1]]
    gamma = _least_squares(dependent, f)
    assert np.all(np.isfinite(gamma)) and gamma[2] == 0.0


def test_anderson_least_squares_does_not_fit_the_rounding():
    """A history column that is a combination of the others up to 1e-13 of the largest
    column (as in a fit whose residuals shrink by 10^4 per round) is dropped, as lstsq's
    rank decision drops it: kept, it took coefficients of 10^4 that fitted the rounding and
    stalled the fit of a 2001-node ring (residual 0 in round 5, then halved dampings)."""
    from fpd_control.distributed.fit import _least_squares

    rng = np.random.default_rng(8)
    a, b, noise = (rng.standard_normal(4000) for _ in range(3))
    a *= 17.0 / np.linalg.norm(a)
    c = 1e-3 * a + 5e-2 * b + 1e-13 * 17.0 * noise / np.linalg.norm(noise)
    f = 0.3 * a - 0.2 * b + 1e-6 * rng.standard_normal(4000)
    gamma = _least_squares([a, b, c], f)
    ref = np.linalg.lstsq(np.stack([a, b, c], axis=1), f, rcond=None)[0]
    assert np.max(np.abs(gamma)) < 1.0 and gamma[2] == 0.0
    M = np.stack([a, b, c], axis=1)
    assert np.linalg.norm(f - M @ gamma) <= np.linalg.norm(f - M @ ref) * (1 + 1e-9)


def test_worst_subsystems_orders_by_the_largest_move_and_handles_no_moves():
    """The subsystems named by a convergence warning: by their largest gain change, largest
    first, at most ``count``, none that did not move (NaN counts as the largest move); no
    gain entries at all give an empty integer array."""
    from fpd_control.distributed.diagnosis import worst_subsystems

    A = fpd.cml_jacobian(12, 3.9, 0.33, sparse=True)
    layout = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(12) // 2, Gamma=0.1)._layout
    moved = np.zeros(int(layout.gain_ptr[-1]))
    starts = layout.gain_ptr[:-1]
    moved[starts[4]], moved[starts[1]], moved[starts[2]] = 3.0, 1.0, np.nan
    np.testing.assert_array_equal(worst_subsystems(moved, layout), [2, 4, 1])
    np.testing.assert_array_equal(worst_subsystems(moved, layout, count=2), [2, 4])
    empty = worst_subsystems(np.zeros(0), layout)
    assert empty.shape == (0,) and empty.dtype == np.int64


def test_certify_and_spectral_radius_check_their_options_by_name():
    """``certify(timeout=)`` takes a positive number; ``spectral_radius`` refuses unknown
    keywords naming itself and them."""
    A = fpd.cml_jacobian(12, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(12) // 2, Gamma=0.1).fit()
    for bad in (-1.0, 0.0):
        with pytest.raises(fpd.FPDValueError, match="^timeout must be a positive"):
            d.certify(timeout=bad)
    with pytest.raises(
        fpd.FPDArgumentError, match=r"^spectral_radius\(\) got unrecognized keyword\(s\): bogus$"
    ):
        d.spectral_radius("dense", bogus=1)
    with pytest.raises(fpd.FPDArgumentError, match="^method must be one of 'auto', 'dense'"):
        d.spectral_radius("bogus")
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"^the options of spectral_radius \(tol, maxiter, fill_budget, time_budget\) must "
        r"be numbers, got \{'tol': \[1, 2\]\}$",
    ):
        d.spectral_radius("dense", tol=[1, 2])  # a list cannot be a key of the cache


def test_a_radius_arpack_cannot_estimate_is_its_upper_bound_with_a_warning_at_the_caller():
    """ARPACK given one iteration finds no eigenvalue: ``spectral_radius`` returns the rigorous
    upper bound, never NaN, with an FPDWarning that says why (the certificate's note).
    (Not its stacklevel: mutation testing wraps the method in a frame of its own.)"""
    A = fpd.cml_jacobian(600, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(600) // 2, Gamma=0.1).fit()
    with pytest.warns(fpd.FPDWarning) as caught:
        r = d.spectral_radius("arpack", maxiter=1)
    message = str(caught[0].message)
    assert "(ARPACK found no eigenvalue within its budget)" in message
    assert f"upper bound {r:.6g}" in message
    assert r == d.spectral_radius("bound") < 1


def test_block_labels_are_one_per_node_and_a_ragged_list_is_named():
    """``from_partition``'s labels: a ragged list, a 2-D array or a wrong count are refused
    with what was expected and what was given; a plain list of labels works."""
    A = fpd.cml_jacobian(6, 3.9, 0.33, sparse=True)
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"^labels must be a 1-D array of \(6,\) integer block labels, got a ragged list$",
    ):
        fpd.DistributedFPD.from_partition(A, 1e-3, [[0, 1], [2]], Gamma=0.1)
    for bad, shape in (
        (np.array([[0, 0, 1], [1, 2, 2]]), r"\(2, 3\)"),
        (np.zeros(5, int), r"\(5,\)"),
    ):
        with pytest.raises(
            fpd.FPDDimensionError,
            match=rf"^labels must be \(6,\), one block label per node, got shape {shape}$",
        ):
            fpd.DistributedFPD.from_partition(A, 1e-3, bad, Gamma=0.1)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, [0, 0, 1, 1, 2, 2], Gamma=0.1)
    assert d._table.count == 3

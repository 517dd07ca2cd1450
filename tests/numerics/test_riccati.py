"""Tests of fpd_control.numerics.riccati: the solver layer below every design."""

import concurrent.futures
import threading
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
from strategies import random_spd, random_stabilizable

import fpd_control as fpd
from fpd_control.numerics import batched, riccati
from fpd_control.numerics.riccati import (
    RESIDUAL_TOL,
    STABILITY_MARGIN,
    check_stabilisable,
    is_schur_stable,
    riccati_residual,
    solve_riccati,
    solve_riccati_batched,
    solve_stein_batched,
)


def rotation(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def weak_actuator_plant(scale=1e-6, seed=0):
    """Controllable, with unstable modes reached only through a tiny B."""
    rng = np.random.default_rng(seed)
    T = rng.standard_normal((4, 4))
    A = T @ np.diag([4.0, 2.5, 0.5, -0.3]) @ np.linalg.inv(T)
    return A, scale * rng.standard_normal((4, 1))


# ---------------------------------------------------------------------------------------------
# Accuracy: what control.dare returns is checked and refined


@pytest.mark.parametrize("method", [None, "slycot", "scipy"])
def test_weak_actuator_solution_is_refined_to_full_accuracy(method):
    """W3: control.dare leaves a relative residual ~0.1 here (B ~ 1e-6); Newton refinement
    brings it to rounding, and the closed-form KL rate then equals the KL of the controller."""
    A, B = weak_actuator_plant()
    P_raw, _, _ = control.dare(A, B, np.eye(4), np.eye(1))
    assert riccati_residual(A, B, np.eye(4), np.eye(1), P_raw) > 1e-3  # the finding
    K, P, E = solve_riccati(A, B, np.eye(4), np.eye(1), method=method)
    assert riccati_residual(A, B, np.eye(4), np.eye(1), P) < 1e-12
    d = fpd.fpd_design(A, B, Sigma=np.eye(4), Gamma=np.eye(1), method=method)
    D = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=np.eye(4), Gamma=np.eye(1))
    assert d.kl_rate == pytest.approx(D, rel=1e-8)


def test_solver_results_are_refined_or_refused(monkeypatch):
    """W3: whatever control.dare returns is residual-checked: a slightly wrong solution is
    refined by Newton steps, one that cannot be refined is refused (never returned)."""
    A, B = np.array([[1.2, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    P, _, _ = control.dare(A, B, np.eye(2), np.eye(1))
    returned = {}
    monkeypatch.setattr(control, "dare", lambda *a, **k: (returned["P"], None, None))
    returned["P"] = P * (1 + 1e-6)  # 1e-6 off: refined
    K, P2, _ = solve_riccati(A, B, np.eye(2), np.eye(1))
    assert riccati_residual(A, B, np.eye(2), np.eye(1), P2) < 1e-13
    returned["P"] = 0 * P  # gain 0 does not stabilise: refused
    with pytest.raises(
        fpd.DesignError,
        match=r"slycot: the solution is inaccurate \(relative "
        r"residual 1 > 1e-08 after Newton refinement\); scipy: ",
    ):
        solve_riccati(A, B, np.eye(2), np.eye(1))


@pytest.mark.parametrize("method", ["slycot", "scipy"])
def test_control_dare_is_called_with_its_public_parameters_only(monkeypatch, method):
    """python-control 0.10.0 names the private label arguments of dare ``S_s``, 0.10.1 and
    later ``_Ss``: passing either made every design fail with a TypeError on the other."""
    real = control.dare

    def public_dare(A, B, Q, R, S=None, E=None, stabilizing=True, method=None):
        return real(A, B, Q, R, S, E, stabilizing=stabilizing, method=method)

    monkeypatch.setattr(control, "dare", public_dare)
    A, B = np.array([[1.2, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    K, P, _ = solve_riccati(A, B, np.eye(2), np.eye(1), method=method)
    assert riccati_residual(A, B, np.eye(2), np.eye(1), P) < 1e-13


def test_batched_residual_acceptance_refines_what_the_doubling_left_inaccurate():
    """A doubling stopped early (tol=0.1) "converges" to an inaccurate solution that two
    Newton steps do not repair for every problem: the residual acceptance must not return it
    as it is, but send it to the fallback."""
    rng = np.random.default_rng(4)
    pairs = [random_stabilizable(rng, 4, 1) for _ in range(20)]
    A, B = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    Q, R = np.stack([np.eye(4)] * 20), np.ones((20, 1, 1))
    G0 = B @ np.swapaxes(B, 1, 2)
    P_rough, done = batched.sda_doubling(A, G0, Q.copy(), 0.1, 100)
    assert done.all() and riccati_residual(A, B, Q, R, P_rough).max() > 1e-3  # precondition
    K, P, E = solve_riccati_batched(A, B, Q, R, tol=0.1)
    assert riccati_residual(A, B, Q, R, P).max() <= RESIDUAL_TOL
    assert np.max(np.abs(E)) <= 1 - STABILITY_MARGIN


def test_default_solver_falls_back_to_scipy_and_says_what_failed(monkeypatch):
    """U1: slycot refusing Sigma = diag(1e-8, 1) was reported as its raw error text; the
    default method now retries with scipy, and a double failure names both solvers."""
    A, B = np.array([[1.5, 1.0], [0.0, 0.7]]), np.array([[0.0], [1.0]])
    Q = np.diag([1e8, 1.0])
    K, P, E = solve_riccati(A, B, Q, np.eye(1))
    K_scipy, _, _ = solve_riccati(A, B, Q, np.eye(1), method="scipy")
    np.testing.assert_allclose(K, K_scipy, rtol=1e-8)
    calls = []
    real = control.dare

    def slycot_fails(A, B, Q, R, S, method=None, **kw):
        calls.append(method)
        if method == "slycot":
            raise np.linalg.LinAlgError("slycot refuses")
        return real(A, B, Q, R, S, method=method, **kw)

    monkeypatch.setattr(control, "dare", slycot_fails)
    K2, _, _ = solve_riccati(A, B, Q, np.eye(1))
    assert calls == ["slycot", "scipy"]
    np.testing.assert_allclose(K2, K, rtol=1e-8)
    calls.clear()
    with pytest.raises(fpd.DesignError, match="slycot: LinAlgError: slycot refuses"):
        solve_riccati(A, B, Q, np.eye(1), method="slycot")  # an explicit method: no retry
    assert calls == ["slycot"]


def test_slycot_warning_never_escapes():
    """C2: slycot's SlycotResultWarning reached the caller raw (two uncontrollable rotations,
    on the unit circle): now a project error from every entry point."""
    A = scipy.linalg.block_diag(0.5, rotation(0.3), rotation(1.1))
    B = np.array([[1.0], [0.0], [0.0], [0.0], [0.0]])
    sys = control.ss(A, B, np.eye(5), 0, dt=1)
    calls = [
        lambda: fpd.dfpd(sys, np.eye(5), [[1.0]]),
        lambda: fpd.fpd_design(sys, np.eye(5), [[1.0]]),
        lambda: fpd.fpd_controller(sys, np.eye(5), [[1.0]]),
        lambda: fpd.create_fpd_iosystem(sys, np.eye(5), [[1.0]]),
    ]
    for call in calls:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing may warn either
            with pytest.raises(fpd.NotStabilizableError, match="uncontrollable"):
                call()


# ---------------------------------------------------------------------------------------------
# Stability with a margin, stabilisability


@pytest.mark.parametrize("method", ["slycot", "scipy"])
def test_uncontrollable_mode_on_the_unit_circle_is_not_stabilisable(method):
    """W2: with method='scipy' a rotation block the actuator cannot reach was returned as a
    'stabilising' design (|eig(A - BK)| = 1 up to rounding, S ~ 2.6e7)."""
    A = scipy.linalg.block_diag(0.5, rotation(0.3))
    B = np.array([[1.0], [0.0], [0.0]])
    with pytest.raises(fpd.NotStabilizableError, match=r"\|lambda\| = 1 >= 1 - 1e-08") as info:
        fpd.fpd_design(A, B, np.eye(3), [[1.0]], method=method)
    assert abs(abs(info.value.eigenvalue) - 1) < 1e-12


def test_schur_stability_needs_the_margin():
    th = 0.3
    assert is_schur_stable(rotation(th)) == (False, pytest.approx(1.0, abs=1e-15))
    assert not is_schur_stable((1 - STABILITY_MARGIN / 2) * rotation(th))[0]
    assert is_schur_stable((1 - 2 * STABILITY_MARGIN) * rotation(th))[0]
    assert is_schur_stable(np.array([[np.nan]])) == (False, np.inf)
    # the KL rate uses the same test: a marginal loop has no stationary distribution
    A = scipy.linalg.block_diag(0.5, rotation(0.3))
    B = np.array([[1.0], [0.0], [0.0]])
    D = fpd.kl_rate(A, B, np.zeros((1, 3)), [[1.0]], Sigma=np.eye(3), Gamma=[[1.0]])
    assert D == np.inf


def test_badly_scaled_actuator_is_stabilisable():
    """W5: B = [1e6, 0.1]' reaches the unstable node with gain 0.1; the PBH test on the
    unbalanced pair called it uncontrollable while fpd_design solved it."""
    A, B = np.diag([0.5, 2.0]), np.array([[1e6], [0.1]])
    check_stabilisable(A, B)
    d = fpd.fpd_design(A, B, Sigma=np.eye(2), Gamma=np.eye(1))
    dist = fpd.DistributedFPD(A, 1.0, [fpd.Subsystem([0, 1], B, 1.0)]).fit(solver="dare")
    np.testing.assert_allclose(dist.gains_[0], d.K, rtol=1e-8)
    # an exactly uncontrollable mode is still found, whatever the scaling
    with pytest.raises(fpd.NotStabilizableError) as info:
        check_stabilisable(A, np.array([[1e6], [0.0]]))
    assert info.value.eigenvalue == 2.0


# ---------------------------------------------------------------------------------------------
# Stacks


def test_stein_doubling_matches_scipy_and_flags_unstable_problems():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((40, 4, 4))
    A /= np.max(np.abs(np.linalg.eigvals(A)), axis=1)[:, None, None] * 1.25  # rho = 0.8
    A[7] *= 2.0  # rho = 1.6
    W = np.stack([random_spd(rng, 4) for _ in range(40)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the diverging problem overflows quietly
        X, ok = solve_stein_batched(A, W)
        # also when a tiny W lets the terms overflow before the sum's norm does
        X_tiny, ok_tiny = solve_stein_batched(
            np.stack([1.6 * np.eye(2), 0.5 * np.eye(2)]), 1e-100 * np.stack([np.eye(2)] * 2)
        )
        # and when W does not excite the unstable mode, so that only the powers of A overflow
        X_hid, ok_hid = solve_stein_batched(np.diag([0.5, 1e10])[None], np.diag([1.0, 0.0])[None])
    assert ok.sum() == 39 and not ok[7] and np.all(np.isnan(X[7]))
    assert ok_tiny.tolist() == [False, True] and np.all(np.isnan(X_tiny[0]))
    assert not ok_hid[0] and np.all(np.isnan(X_hid))
    for k in (0, 13, 39):
        ref = scipy.linalg.solve_discrete_lyapunov(A[k].T, W[k])
        np.testing.assert_allclose(X[k], ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())


def test_warm_started_batch_matches_cold_start():
    rng = np.random.default_rng(5)
    pairs = [random_stabilizable(rng, 5, 2) for _ in range(30)]
    A = np.stack([p[0] for p in pairs])
    B = np.stack([p[1] for p in pairs])
    Q = np.stack([random_spd(rng, 5) for _ in range(30)])
    R = np.stack([random_spd(rng, 2) for _ in range(30)])
    K, P, E = solve_riccati_batched(A, B, Q, R)
    A2 = A * (1 + 1e-3)  # a nearby stack
    K_cold, P_cold, _ = solve_riccati_batched(A2, B, Q, R)
    K_warm, P_warm, _ = solve_riccati_batched(A2, B, Q, R, P0=P)
    np.testing.assert_allclose(P_warm, P_cold, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(K_warm, K_cold, rtol=1e-9, atol=1e-11)
    assert not np.array_equal(P_warm, P_cold)  # a different path (Newton)
    # a warm start that does not stabilise (P0 = 0: K = 0) falls back to doubling
    K_zero, _, _ = solve_riccati_batched(A2, B, Q, R, P0=np.zeros_like(P))
    np.testing.assert_allclose(K_zero, K_cold, rtol=1e-9, atol=1e-11)
    with pytest.raises(fpd.FPDDimensionError, match=r"P0 must be a stack \(30, 5, 5\)"):
        solve_riccati_batched(A2, B, Q, R, P0=P[:3])


def complex_stack(rng, N, n=3, m=1):
    """``N`` random complex DARE problems ``(A, B, I, 1)`` (Hermitian weights)."""
    A = 0.7 * (rng.standard_normal((N, n, n)) + 1j * rng.standard_normal((N, n, n)))
    B = rng.standard_normal((N, n, m)) + 1j * rng.standard_normal((N, n, m))
    return A, B, np.broadcast_to(np.eye(n), (N, n, n)).astype(complex), np.ones((N, m, m), complex)


def test_complex_hermitian_stack_matches_its_real_embedding():
    rng = np.random.default_rng(8)
    N, n = 6, 3
    A, B, Q, R = complex_stack(rng, N, n)
    K, P, E = solve_riccati_batched(A, B, Q, R)
    assert np.all(riccati_residual(A, B, Q, R, P) < 1e-12)
    np.testing.assert_allclose(P, np.conj(np.swapaxes(P, 1, 2)), atol=1e-12)
    for k in range(N):  # the real embedding [[Re, -Im], [Im, Re]] solves the same

        def emb(M):
            return np.block([[M.real, -M.imag], [M.imag, M.real]])

        Kr, Pr, _ = solve_riccati(emb(A[k]), emb(B[k]), emb(Q[k]), emb(R[k]))
        np.testing.assert_allclose(Pr[:n, :n] + 1j * Pr[n:, :n], P[k], rtol=1e-9, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# Threads


def test_threaded_solves_leave_the_warning_filters_unchanged():
    """L1: warnings.catch_warnings() in control.dare is not thread-safe; concurrent fits left
    filters changed process-wide."""
    A = fpd.cml_jacobian(200, a=3.9, eps=0.33, sparse=True)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, 200, 2)]
    before = list(warnings.filters)
    barrier = threading.Barrier(4)

    def solve(k):
        barrier.wait()
        rng = np.random.default_rng(k)
        for _ in range(20):
            A_, B_ = random_stabilizable(rng, 3, 1)
            solve_riccati(A_, B_, np.eye(3), np.eye(1))
        return k

    with concurrent.futures.ThreadPoolExecutor(4) as ex:
        list(ex.map(solve, range(4)))
        fpd.DistributedFPD(A, 1e-3, subs).fit(init="random", rng=0, solver="dare", executor=ex)
    assert list(warnings.filters) == before


# ---------------------------------------------------------------------------------------------
# The PBH diagnosis: which mode, decided how


def test_not_stabilisable_message_names_the_unreachable_mode():
    """A symmetric actuator on a mirror-symmetric pair cannot reach the antisymmetric mode:
    the error names that eigenvalue (real ones as a real number, complex ones in full) and,
    by default, the pair as "(A, B)"."""
    A = np.array([[-0.75, 1.25], [1.25, -0.75]])  # modes 0.5 on [1, 1], -2 on [1, -1]
    B = np.array([[1.0], [1.0]])  # symmetric: reaches only [1, 1]
    with pytest.raises(fpd.NotStabilizableError) as info:
        check_stabilisable(A, B)
    assert str(info.value) == (
        "(A, B) is not stabilisable: the eigenvalue -2 of A "
        "(|lambda| = 2 >= 1 - 1e-08) is uncontrollable from B"
    )
    assert info.value.eigenvalue == pytest.approx(-2.0, abs=1e-12)
    check_stabilisable(A, np.array([[1.0], [0.0]]))  # an asymmetric one reaches both
    # an unreachable rotation: a complex pair, printed with its imaginary part
    A = scipy.linalg.block_diag(0.5, rotation(0.3))
    with pytest.raises(
        fpd.NotStabilizableError, match=r"the eigenvalue 0\.955336[+-]0\.29552j of A"
    ) as info:
        check_stabilisable(A, np.array([[1.0], [0.0], [0.0]]), "window 7")
    assert str(info.value).startswith("window 7 is not stabilisable")
    assert (
        abs(info.value.eigenvalue - np.exp(0.3j)) < 1e-12
        or abs(info.value.eigenvalue - np.exp(-0.3j)) < 1e-12
    )


def test_the_most_unstable_unreachable_mode_is_named():
    """With several unreachable unstable modes the error names the one of largest modulus."""
    A, B = np.diag([2.0, -3.0, 0.5, 1.5]), np.array([[0.0], [0.0], [1.0], [0.0]])
    with pytest.raises(fpd.NotStabilizableError) as info:
        check_stabilisable(A, B)
    assert info.value.eigenvalue == -3.0


def in_units(A, B, time, inputs, states):
    """The pair ``(A, B)`` in other units: ``A`` times ``time`` (a faster or slower plant,
    the same modes relative to each other), inputs times ``inputs`` and the states scaled
    by the diagonal ``states``: ``(T^-1 time A T, T^-1 B inputs)``."""
    T = np.diag(states)
    return time * np.linalg.solve(T, A @ T), np.linalg.solve(T, B) * inputs


UNITS = [
    (time, inputs, (1.0, 10.0**g, 10.0 ** (2 * g)))
    for time in (1.0, 1e3, 1e6, 1e9, 1e12, 1e200)
    for inputs in (1e-6, 1.0, 1e6)
    for g in (-4, 0, 4)
]


def test_pbh_test_does_not_depend_on_the_units_of_the_pair():
    """U5: a controllable pair written in other units (a fast plant, A of 1e3 to 1e200 against
    an input of 1; inputs or states in other units) was called uncontrollable: the test is
    now on the equilibrated [A - lam I, B], whose rank no unit changes. An exactly
    uncontrollable mode is found in every unit."""
    A = np.array([[1.3, 0.4, 0.0], [0.0, 0.7, 0.2], [0.0, 0.0, 1.05]])  # a chain from node 2
    B = np.array([[0.0], [0.0], [1.0]])
    B_short = np.array([[0.0], [1.0], [0.0]])  # misses node 2 and its mode 1.05
    for time, inputs, states in UNITS:
        check_stabilisable(*in_units(A, B, time, inputs, states))
        with pytest.raises(fpd.NotStabilizableError) as info:
            check_stabilisable(*in_units(A, B_short, time, inputs, states))
        assert info.value.eigenvalue == pytest.approx(1.05 * time, rel=1e-12)


def test_a_weak_actuator_is_reached_by_every_design_path():
    """U5: an input of gain 3e-9 on the unstable node reaches it; dfpd solved the pair, but the
    distributed design's local DARE (checked before it is solved) refused it as not
    stabilisable. Every path now gives dfpd's gain."""
    A, B = np.diag([0.5, 1.5, 0.8]), np.array([[0.2], [3e-9], [1.0]])
    check_stabilisable(A, B)
    K, _, E = fpd.dfpd(A, B, 1.0, 1.0)
    assert np.max(np.abs(E)) < 1 and abs(K[0, 1]) > 1e8  # the weak input works hard
    dist = fpd.DistributedFPD(A, 1.0, [fpd.Subsystem([0, 1, 2], B, 1.0)]).fit(solver="dare")
    np.testing.assert_allclose(dist.gains_[0], K, rtol=1e-7)
    Kb, _, _ = solve_riccati_batched(A[None], B[None], np.eye(3)[None], np.eye(1)[None])
    np.testing.assert_allclose(Kb[0], K, rtol=1e-7)


@pytest.mark.parametrize("lam", [-2.0, -100.0])
def test_pbh_tolerance_is_relative_whatever_the_units(lam):
    """A mode reached only through a difference ``delta`` of two actuator entries (the
    antisymmetric mode ``lam`` of a mirror-symmetric pair): uncontrollable when ``delta`` is at
    the level of rounding (1e-11 relative), controllable at 1e-6, in every unit of the pair
    (the relative tolerance is 1e-8 on the equilibrated matrix)."""
    a, b = (0.5 + lam) / 2, (0.5 - lam) / 2  # modes 0.5 on [1, 1], lam on [1, -1]
    A = np.array([[a, b, 0.0], [b, a, 0.0], [0.0, 0.0, 0.3]])
    for delta, reached in [(1e-6, True), (1e-11, False)]:
        B = np.array([[1.0], [1.0 + delta], [0.2]])
        for time, inputs, states in UNITS[::4]:
            pair = in_units(A, B, time, inputs, states)
            assert stabilisable(*pair) is reached, (delta, inputs, states)
    assert scipy.linalg.svdvals(np.hstack([A - lam * np.eye(3), B]))[-1] < 1e-10


def stabilisable(A, B):
    try:
        check_stabilisable(A, B)
    except fpd.NotStabilizableError:
        return False
    return True


def test_pbh_test_on_complex_and_single_precision_pairs():
    """The batched solver passes complex (Hermitian) problems to the test: no part of A or B
    is dropped; single-precision inputs are judged as their double-precision values."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(fpd.NotStabilizableError) as info:  # 1.5j: no input
            check_stabilisable(np.diag([1.5j, 0.5]), np.array([[0.0], [1.0]]))
        assert info.value.eigenvalue == 1.5j
        check_stabilisable(np.diag([2.0, 0.5]), np.array([[1j], [0.0]]))  # reached by 1j
    for seed in range(40):  # mode 2 unreachable, up to the rounding of A, B to float32
        rng = np.random.default_rng(seed)
        T = rng.standard_normal((3, 3))
        A = (T @ np.diag([2.0, 0.5, -0.3]) @ np.linalg.inv(T)).astype(np.float32)
        B = T[:, 1:2].astype(np.float32)
        assert stabilisable(A, B) == stabilisable(A.astype(float), B.astype(float))


def test_pbh_test_near_overflow_does_not_warn():
    """Entries near overflow: the unreachable mode 2 is still found, and no floating-point
    warning escapes."""
    A, B = np.array([[0.5, 1e308], [0.0, 2.0]]), np.array([[1e308], [0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(fpd.NotStabilizableError) as info:
            check_stabilisable(A, B)
        check_stabilisable(A, np.array([[1e308], [1e307]]))  # reached: row norms overflow
    assert info.value.eigenvalue == 2.0


def test_single_complex_problem_is_solved_through_its_real_embedding():
    """solve_riccati accepts one complex (Hermitian) problem, as the spatially invariant design
    passes them: an accurate stabilising solution, the same as the batched solver's."""
    rng = np.random.default_rng(9)
    n, m = 3, 2
    A = 0.8 * (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n)))
    B = rng.standard_normal((n, m)) + 1j * rng.standard_normal((n, m))
    X = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    Q = X @ X.conj().T + np.eye(n)
    R = np.diag([1.0, 2.0]).astype(complex)
    K, P, E = solve_riccati(A, B, Q, R)
    assert riccati_residual(A, B, Q, R, P) < 1e-12
    np.testing.assert_allclose(P, P.conj().T, atol=1e-12)
    np.testing.assert_allclose(
        np.sort_complex(E), np.sort_complex(np.linalg.eigvals(A - B @ K)), atol=1e-12
    )
    assert np.max(np.abs(E)) < 1
    Kb, Pb, _ = solve_riccati_batched(A[None], B[None], Q[None], R[None])
    np.testing.assert_allclose(P, Pb[0], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(K, Kb[0], rtol=1e-9, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# Mutation sample 2 (mut-c): complex stacks, the empty loop, warm starts without eigenvalues


def test_is_schur_stable_of_an_empty_loop_is_stable_with_radius_zero():
    """A 0 x 0 closed loop has no eigenvalues: stable, spectral radius 0 (not an error)."""
    assert is_schur_stable(np.zeros((0, 0))) == (True, 0.0)


def test_batched_riccati_keeps_a_complex_A_with_real_B_Q_R():
    """The stack's dtype comes from all of A, B, Q, R: a complex (Hermitian) problem whose only
    complex matrix is A is solved as such, matching scipy's complex DARE."""
    rng = np.random.default_rng(31)
    N, n, m = 3, 3, 2
    A = 0.6 * (rng.standard_normal((N, n, n)) + 1j * rng.standard_normal((N, n, n)))
    B = rng.standard_normal((N, n, m))
    Q = np.broadcast_to(np.eye(n), (N, n, n))
    R = np.broadcast_to(np.eye(m), (N, m, m))
    K, P, E = solve_riccati_batched(A, B, Q, R)
    assert np.iscomplexobj(P) and np.iscomplexobj(K)
    for k in range(N):
        ref = scipy.linalg.solve_discrete_are(A[k], B[k], Q[k], R[k])
        np.testing.assert_allclose(P[k], ref, rtol=1e-9, atol=1e-10)


def test_stein_stack_with_complex_A_and_real_or_integer_W_matches_scipy():
    """X = A^H X A + W for complex A and a real (here integer-valued) W: complex Hermitian
    solutions equal to scipy's solve_discrete_lyapunov(A^H, W); W itself is not modified."""
    rng = np.random.default_rng(32)
    N, n = 4, 3
    A = 0.3 * (rng.standard_normal((N, n, n)) + 1j * rng.standard_normal((N, n, n)))
    for W in (
        np.broadcast_to(2.0 * np.eye(n), (N, n, n)),
        np.broadcast_to(np.diag([1, 2, 3]), (N, n, n)),
    ):
        W_before = np.array(W)
        X, ok = solve_stein_batched(A, W)
        assert ok.all() and np.iscomplexobj(X)
        for k in range(N):
            ref = scipy.linalg.solve_discrete_lyapunov(A[k].conj().T, W[k])
            np.testing.assert_allclose(X[k], ref, rtol=1e-12, atol=1e-13)
        np.testing.assert_array_equal(W, W_before)


def test_warm_started_batch_without_eigenvalues_solves_by_newton_and_leaves_E_nan():
    """With P0 and eigenvalues=False the Newton steps' converged solutions are returned (as
    documented, E is NaN: no problem went to the per-problem fallback) and equal scipy's."""
    rng = np.random.default_rng(33)
    N, n, m = 5, 4, 2
    A = rng.standard_normal((N, n, n))
    B = rng.standard_normal((N, n, m))
    Q = np.broadcast_to(np.eye(n), (N, n, n))
    R = np.broadcast_to(np.eye(m), (N, m, m))
    _, P, _ = solve_riccati_batched(A, B, Q, R)
    K2, P2, E2 = solve_riccati_batched(A, B, Q, R, P0=P * (1 + 1e-6), eigenvalues=False)
    assert np.all(np.isnan(E2))
    for k in range(N):
        ref = scipy.linalg.solve_discrete_are(A[k], B[k], Q[k], R[k])
        np.testing.assert_allclose(P2[k], ref, rtol=1e-9, atol=1e-10)


def test_schur_stability_margin_is_inclusive():
    """``is_schur_stable`` is documented as ``max |eig| <= 1 - margin``: a loop whose
    spectral radius is exactly ``1 - margin`` (a diagonal loop: its eigenvalues are exact)
    counts as stable, as does the identity with no margin."""
    edge = 1.0 - STABILITY_MARGIN
    assert is_schur_stable(np.diag([0.5, -edge])) == (True, edge)
    assert is_schur_stable(np.eye(2), margin=0.0) == (True, 1.0)
    assert is_schur_stable(np.diag([0.5, np.nextafter(edge, 2.0)]))[0] is False


def test_warm_started_complex_stack_matches_the_cold_start():
    """A warm start of a complex (Hermitian) stack keeps it complex: the Newton steps from
    the solutions of a nearby stack give the cold start's complex solutions, which solve the
    DARE (the spatial-frequency problems of a circulant design are solved this way)."""
    rng = np.random.default_rng(34)
    A, B, Q, R = complex_stack(rng, 4)
    _, P, _ = solve_riccati_batched(A, B, Q, R)
    A2 = A * (1 + 1e-3)
    _, P_cold, _ = solve_riccati_batched(A2, B, Q, R)
    for start in (P, P.real):  # a real P0 too
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no complex part dropped
            _, P_warm, _ = solve_riccati_batched(A2, B, Q, R, P0=start)
        assert np.iscomplexobj(P_warm) and np.abs(P_warm.imag).max() > 1e-3
        assert np.all(riccati_residual(A2, B, Q, R, P_warm) < 1e-12)
        np.testing.assert_allclose(P_warm, P_cold, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2])
def test_warm_start_with_a_singular_gain_falls_back_to_doubling_silently(m):
    """A warm start ``P0`` for which ``R + B'P0 B`` is singular has no Newton gain (one input:
    a division by zero; several: a singular solve): every problem is solved by doubling, as
    from a cold start, without a warning or an error."""
    rng = np.random.default_rng(35)
    N, n = 3, 2
    A = rng.standard_normal((N, n, n))
    B = np.broadcast_to(np.eye(n)[:, :m], (N, n, m))
    Q = np.broadcast_to(np.eye(n), (N, n, n))
    R = np.broadcast_to(np.eye(m), (N, m, m))
    P0 = -np.broadcast_to(B @ np.swapaxes(B, 1, 2), (N, n, n))  # B'P0 B = -R exactly
    K_cold, P_cold, _ = solve_riccati_batched(A, B, Q, R)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        K, P, _ = solve_riccati_batched(A, B, Q, R, P0=P0)
    np.testing.assert_allclose(P, P_cold, rtol=1e-12)
    np.testing.assert_allclose(K, K_cold, rtol=1e-12, atol=1e-14)


def test_one_warm_started_problem_is_solved_by_newton_steps():
    """The warm start is used for a stack of one problem too: its solution comes from Newton
    steps from ``P0`` (so it differs from the doubling's in the last bits) and is as
    accurate."""
    rng = np.random.default_rng(36)
    A, B = random_stabilizable(rng, 4, 1)
    A, B, Q, R = A[None], B[None], np.eye(4)[None], np.ones((1, 1, 1))
    _, P, _ = solve_riccati_batched(A, B, Q, R)
    A2 = A * (1 + 1e-3)
    _, P_cold, _ = solve_riccati_batched(A2, B, Q, R)
    _, P_warm, _ = solve_riccati_batched(A2, B, Q, R, P0=P)
    np.testing.assert_allclose(P_warm, P_cold, rtol=1e-10)
    assert riccati_residual(A2, B, Q, R, P_warm)[0] < 1e-12
    assert not np.array_equal(P_warm, P_cold)  # Newton, not the doubling


def test_newton_steps_converge_to_the_dare_solution():
    """The Newton-Kleinman steps of a warm start, ``K = (R + B'PB)^-1 B'PA``,
    ``P <- Stein(A - BK, Q + K'RK)``, converge from a nearby stabilising ``P0`` to the
    stabilising solution (scipy's), and a problem they report converged is solved: the
    batched solver's residual check would otherwise send it to the slow per-problem
    fallback."""
    rng = np.random.default_rng(37)
    N, n, m = 6, 4, 2
    pairs = [random_stabilizable(rng, n, m) for _ in range(N)]
    A, B = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    Q = np.stack([random_spd(rng, n) for _ in range(N)])
    R = np.stack([random_spd(rng, m) for _ in range(N)])
    _, P0, _ = solve_riccati_batched(A, B, Q, R)
    A2 = A * (1 + 1e-3)
    P, done = batched.newton_kleinman_batched(A2, B, Q, R, P0, 1e-12, 8)
    assert done.all()
    for k in range(N):
        ref = scipy.linalg.solve_discrete_are(A2[k], B[k], Q[k], R[k])
        np.testing.assert_allclose(P[k], ref, rtol=1e-9, atol=1e-10)


def test_a_newton_step_that_lands_on_the_solution_is_accepted_at_once():
    """A step is accepted when its iterate satisfies the DARE even if the step itself was
    large (up to 1e-3): ``P0 = P + c v v'`` with ``v`` orthogonal to ``B`` has the optimal
    gain (``B'P0 = B'P``), so one Newton step gives ``P`` after a change of ``c``; with one
    step allowed it is reported converged (the acceptance saves a step per problem)."""
    A = np.array([[[1.1, 0.4], [-0.3, 0.9]]])
    B = np.array([[[1.0], [0.0]]])  # v = e2 is orthogonal to B
    Q, R = np.eye(2)[None], np.ones((1, 1, 1))
    P_star = scipy.linalg.solve_discrete_are(A[0], B[0], Q[0], R[0])
    P0 = P_star + 1e-4 * np.abs(P_star).max() * np.diag([0.0, 1.0])
    P, done = batched.newton_kleinman_batched(A, B, Q, R, P0[None], 1e-12, 1)
    assert done.all()
    np.testing.assert_allclose(P[0], P_star, rtol=1e-12)


def test_stein_stack_stopping_rule_is_relative_to_the_solution():
    """Doubling stops when the last term is small relative to the sum, so the solution scales
    with ``W`` (a noise covariance of 1e-20 is not "converged" after one term), and ``W = 0``
    has the solution 0, converged."""
    rng = np.random.default_rng(38)
    A = 0.9 * np.stack([rotation(t) for t in rng.uniform(0, np.pi, 5)])  # rho = 0.9
    W = np.stack([random_spd(rng, 2) for _ in range(5)])
    X, ok = solve_stein_batched(A, W)
    for scale in (1e-20, 1e20):
        Xs, oks = solve_stein_batched(A, scale * W)
        assert oks.all()
        np.testing.assert_allclose(Xs, scale * X, rtol=1e-13)
    X0, ok0 = solve_stein_batched(A, np.zeros_like(W))
    assert ok0.all() and not np.any(X0)


def test_stein_stack_is_solved_in_double_precision_of_the_common_type():
    """The solution's type is the common type of ``A``, ``W`` and float64: a complex Hermitian
    ``W`` with a real ``A`` gives complex solutions, and single-precision or integer inputs are
    solved in double precision (scipy's solution of the same values, to 1e-12)."""
    rng = np.random.default_rng(39)
    N, n = 3, 3
    A = 0.3 * rng.standard_normal((N, n, n))
    Z = rng.standard_normal((N, n, n)) + 1j * rng.standard_normal((N, n, n))
    W = Z @ np.conj(np.swapaxes(Z, 1, 2)) + np.eye(n)  # complex Hermitian
    nilpotent = np.stack([np.triu(np.ones((n, n), int), 1)] * N)
    cases = [
        (A, W),
        (A.astype(np.float32), W.real.astype(np.float32)),
        (nilpotent, np.stack([np.eye(n, dtype=int)] * N)),
    ]
    for Ak, Wk in cases:
        X, ok = solve_stein_batched(Ak, Wk)
        assert ok.all() and X.dtype == np.result_type(Ak, Wk, float)
        for k in range(N):
            ref = scipy.linalg.solve_discrete_lyapunov(
                np.conj(Ak[k].astype(X.dtype)).T, Wk[k].astype(X.dtype)
            )
            np.testing.assert_allclose(X[k], ref, rtol=1e-12, atol=1e-14)


def test_stein_certificate_proves_stability_and_nothing_else():
    """Stein's test, the certificate of ``eigenvalues=False``: ``P > 0`` and
    ``P - Acl' P Acl > 0`` hold for some ``P`` exactly when ``rho(Acl) < 1``. It accepts a
    stable loop whatever the scale of ``P``, and refuses an unstable loop (``P - Acl'P Acl``
    indefinite), an anti-stable one with ``P < 0`` (``P - Acl'P Acl > 0`` alone is not
    enough) and a marginal one (``P - Acl'P Acl`` singular)."""
    I2 = np.eye(2)
    stable = 0.5 * rotation(0.3)
    cases = [  # (Acl, P, certified)
        (stable, I2, True),
        (stable, 1e-3 * I2, True),  # scale invariant
        (2.0 * I2, I2, False),  # unstable
        (2.0 * I2, -I2, False),  # P - Acl'P Acl = 3 I > 0, but P < 0
        (np.diag([1.0, 0.5]), I2, False),  # marginal: P - Acl'P Acl = diag(0, 0.75)
        # marginal to the rounding: P - Acl'P Acl is noise of order 1e-17, which a Cholesky
        # factorisation or eigvalsh may find positive definite
        *[(rotation(t), I2, False) for t in np.linspace(0.1, 3.0, 12)],
        (0.999999995 * rotation(0.3), I2, False),  # within the margin 1e-8 of the unit circle
        (0.9999999 * rotation(0.3), I2, True),
    ]
    Acl = np.stack([c[0] for c in cases])
    P = np.stack([c[1] for c in cases])
    got = riccati._stein_certified(Acl, P)
    assert got.tolist() == [c[2] for c in cases]


@pytest.mark.parametrize(
    ("shapes", "match"),
    [
        (dict(A=(2, 2)), r"^A must be a stack \(N, n, n\), got shape \(2, 2\)$"),
        (dict(A=(3, 2, 3)), r"^A must be a stack \(N, n, n\), got shape \(3, 2, 3\)$"),
        (dict(B=(3, 2)), r"^B must be a stack \(3, 2, m\), got shape \(3, 2\)$"),
        (dict(B=(4, 2, 1)), r"^B must be a stack \(3, 2, m\), got shape \(4, 2, 1\)$"),
        (dict(Q=(3, 2, 3)), r"^Q must be a stack \(3, 2, 2\), got shape \(3, 2, 3\)$"),
        (dict(R=(3, 2, 2)), r"^R must be a stack \(3, 1, 1\), got shape \(3, 2, 2\)$"),
    ],
)
def test_batched_riccati_names_the_stack_of_the_wrong_shape(shapes, match):
    """Inconsistent stacks are refused with the shape each must have, not an IndexError or
    a numpy broadcasting error from inside the solver."""
    full = dict(A=(3, 2, 2), B=(3, 2, 1), Q=(3, 2, 2), R=(3, 1, 1))
    full.update(shapes)
    args = {k: np.ones(s) for k, s in full.items()}
    with pytest.raises(fpd.FPDDimensionError, match=match):
        solve_riccati_batched(args["A"], args["B"], args["Q"], args["R"])


def test_batched_riccati_solves_in_the_common_type_of_all_four_stacks():
    """The stack is solved in the common type of A, B, Q, R and float64: a problem whose only
    complex matrix is B, Q or R is solved as complex, an integer problem in double precision;
    each matches scipy's DARE."""
    A = np.array([[1.0, 1.0], [0.0, 1.0]])  # double integrator
    B1, B2 = np.array([[0.0], [1.0]]), np.eye(2)
    Qc = np.array([[2.0, 1j], [-1j, 2.0]])  # Hermitian positive definite
    Rc = np.array([[2.0, 0.5j], [-0.5j, 1.0]])
    cases = [
        (A, np.array([[0.5j], [1.0]]), np.eye(2), np.eye(1)),
        (A, B1, Qc, np.eye(1)),
        (A, B2, np.eye(2), Rc),
        (A.astype(int), B1.astype(int), np.eye(2, dtype=int), np.ones((1, 1), int)),
    ]
    for Ak, Bk, Qk, Rk in cases:
        stacks = [np.stack([M] * 2) for M in (Ak, Bk, Qk, Rk)]
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing cast away
            K, P, E = solve_riccati_batched(*stacks)
        assert P.dtype == np.result_type(Ak, Bk, Qk, Rk, float)
        ref = scipy.linalg.solve_discrete_are(*(M.astype(P.dtype) for M in (Ak, Bk, Qk, Rk)))
        np.testing.assert_allclose(P, np.stack([ref] * 2), rtol=1e-9, atol=1e-10)


def test_non_stabilisable_problem_in_a_stack_is_reported_alone_and_quietly():
    """With errors='return', a problem of the stack that has no stabilising solution (an
    unstable mode B cannot reach) is reported as not stabilisable, with NaN results, without
    a RuntimeWarning from its diverging doubling, and the other problems are solved."""
    A = np.stack([np.diag([2.0, 0.5]), np.array([[1.2, 0.3], [0.0, 0.8]])])
    B = np.stack([np.array([[0.0], [1.0]])] * 2)
    Q, R = np.stack([np.eye(2)] * 2), np.ones((2, 1, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        K, P, E, failed = solve_riccati_batched(A, B, Q, R, errors="return")
    assert list(failed) == [0] and isinstance(failed[0], fpd.NotStabilizableError)
    assert np.all(np.isnan(P[0])) and np.all(np.isnan(K[0]))
    ref = scipy.linalg.solve_discrete_are(A[1], B[1], Q[1], R[1])
    np.testing.assert_allclose(P[1], ref, rtol=1e-10)


def test_doubling_solve_gives_nan_only_to_the_problems_with_a_singular_matrix():
    """The doubling's stacked solve ``W^-1 Y``: when some ``W`` is singular (which the
    doubling's PSD iterates avoid, but an indefinite weight would not), each problem is
    solved on its own, the singular ones get NaN and the others numpy's solution (complex
    stacks stay complex)."""
    rng = np.random.default_rng(40)
    N, n = 3, 2  # more problems than rows
    W = rng.standard_normal((N, n, n)) + 1j * rng.standard_normal((N, n, n))
    W[1] = [[1.0, 2.0], [2.0, 4.0]]  # singular
    Y = rng.standard_normal((N, n, 3)) + 1j * rng.standard_normal((N, n, 3))
    X = batched._solve_stack(W, Y)
    assert X.dtype == complex and np.all(np.isnan(X[1]))
    for k in (0, 2):
        np.testing.assert_allclose(X[k], np.linalg.solve(W[k], Y[k]), rtol=1e-14)


def test_batched_riccati_errors_argument_and_the_empty_stack():
    """``errors`` is 'raise' (three results) or 'return' (a fourth, the failures); anything
    else is refused by name. An empty stack returns empty results in the same form."""
    with pytest.raises(
        fpd.FPDValueError, match=r"^errors must be 'raise' or 'return', got 'ignore'$"
    ):
        solve_riccati_batched(
            np.ones((1, 1, 1)),
            np.ones((1, 1, 1)),
            np.ones((1, 1, 1)),
            np.ones((1, 1, 1)),
            errors="ignore",
        )
    empty = (np.zeros((0, 2, 2)), np.zeros((0, 2, 1)), np.zeros((0, 2, 2)), np.zeros((0, 1, 1)))
    K, P, E = solve_riccati_batched(*empty)
    assert K.shape == (0, 1, 2) and P.shape == (0, 2, 2) and E.shape == (0, 2)
    *_, failed = solve_riccati_batched(*empty, errors="return")
    assert failed == {}


def test_loose_doubling_tolerance_is_refined_to_full_accuracy():
    """A doubling stopped at a relative change of 1e-4 is short of full accuracy (yet within
    RESIDUAL_TOL): its results get Newton steps, so the stack is solved to rounding."""
    rng = np.random.default_rng(41)
    pairs = [random_stabilizable(rng, 4, 1) for _ in range(10)]
    A, B = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    Q, R = np.stack([np.eye(4)] * 10), np.ones((10, 1, 1))
    G0 = B @ np.swapaxes(B, 1, 2)
    P_rough, _ = batched.sda_doubling(A, G0, Q.copy(), 1e-4, 100)
    assert riccati_residual(A, B, Q, R, P_rough).max() > 1e-12  # precondition
    _, P, _ = solve_riccati_batched(A, B, Q, R, tol=1e-4)
    assert riccati_residual(A, B, Q, R, P).max() < 1e-13


def test_batched_riccati_with_input_weights_near_the_float_minimum_is_quiet():
    """An input weight ``R`` of 1e-308 (and a subnormal 1e-320) makes ``B R^-1 B'`` overflow
    in the doubling: the problems are solved (by the rescaled fallback) without a
    RuntimeWarning."""
    A = np.stack([np.array([[1.2, 0.3], [0.0, 0.8]])] * 2)
    B = np.stack([np.array([[0.0], [1.0]])] * 2)
    Q = np.stack([np.eye(2)] * 2)
    for r in (1e-308, 1e-320):
        R = np.full((2, 1, 1), r)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            K, P, E = solve_riccati_batched(A, B, Q, R)
        assert np.all(riccati_residual(A, B, Q, R, P) < 1e-12)
        assert np.all(np.abs(E) <= 1 - STABILITY_MARGIN)


def test_riccati_solution_beyond_the_float_range_is_refused():
    """``P >= Q``: with a weight of 1e308 the stabilising solution has entries beyond the
    float maximum. It is refused with a DesignError that says so, not returned as Inf with
    an overflow warning (single problem and stack)."""
    A, B = np.array([[1.2, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    Q, R = 1e308 * np.eye(2), np.eye(1)
    match = r"could not be solved: .*the solution overflows \(its entries exceed the float range\)"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(fpd.DesignError, match=match):
            solve_riccati(A, B, Q, R)
        with pytest.raises(
            fpd.DesignError,
            match=r"^the Riccati equation of problem 0 of the "
            r"stack could not be solved: .*the solution overflows",
        ):
            solve_riccati_batched(A[None], B[None], Q[None], R[None])
    K, P, _ = solve_riccati(A, B, 1e307 * np.eye(2), R)  # within range: solved
    assert np.isfinite(P).all() and P[0, 0] > 1e308


def test_a_problem_failing_the_margin_leaves_the_others_to_the_stacked_solver():
    """Only the problems that fail a check go to the per-problem fallback: a stack with one
    problem whose closed loop is stable but inside the stability margin (an unreachable mode
    at 1 - 1e-9) reports that problem, and the others get bitwise the results of the stack
    without it."""
    rng = np.random.default_rng(42)
    pairs = [random_stabilizable(rng, 2, 1) for _ in range(2)]
    bad = (np.diag([1 - 1e-9, 1.2]), np.array([[0.0], [1.0]]))
    A = np.stack([pairs[0][0], bad[0], pairs[1][0]])
    B = np.stack([pairs[0][1], bad[1], pairs[1][1]])
    Q, R = np.stack([np.eye(2)] * 3), np.ones((3, 1, 1))
    K, P, E, failed = solve_riccati_batched(A, B, Q, R, errors="return")
    assert list(failed) == [1] and isinstance(failed[1], fpd.NotStabilizableError)
    K2, P2, E2 = solve_riccati_batched(A[[0, 2]], B[[0, 2]], Q[[0, 2]], R[[0, 2]])
    np.testing.assert_array_equal(P[[0, 2]], P2)
    np.testing.assert_array_equal(K[[0, 2]], K2)


def test_cold_start_without_eigenvalues_is_certified_by_steins_test():
    """With eigenvalues=False and no warm start, the doubling's solutions are certified by
    Stein's test and returned as they are: E is NaN (none went to the per-problem fallback,
    which computes eigenvalues) and P equals the solution with eigenvalues=True, bitwise."""
    rng = np.random.default_rng(43)
    pairs = [random_stabilizable(rng, 3, 1) for _ in range(4)]
    A, B = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    Q, R = np.stack([np.eye(3)] * 4), np.ones((4, 1, 1))
    K, P, E = solve_riccati_batched(A, B, Q, R, eigenvalues=False)
    K1, P1, E1 = solve_riccati_batched(A, B, Q, R)
    assert np.all(np.isnan(E)) and np.all(np.abs(E1) < 1)
    np.testing.assert_array_equal(P, P1)
    np.testing.assert_array_equal(K, K1)


def test_batched_fallback_raises_by_default_and_uses_the_chosen_method():
    """A problem no solver solves raises (errors='raise', the default) naming it, and the
    per-problem fallback uses the ``method`` asked for: its message lists only that solver's
    failure (a nearly repeated unstable mode, 2 and 2 + 1e-6, with one actuator: the
    doubling and control.dare both fail); an unreachable unstable mode raises
    NotStabilizableError under the problem's name."""
    rng = np.random.default_rng(44)
    good = random_stabilizable(rng, 2, 1)
    A = np.stack([good[0], np.diag([2.0, 2.0 + 1e-6])])
    B = np.stack([good[1], np.array([[1.0], [1.0]])])
    Q, R = np.stack([np.eye(2)] * 2), np.ones((2, 1, 1))
    with pytest.raises(
        fpd.DesignError,
        match=r"^the Riccati equation of problem 1 of the "
        r"stack could not be solved: scipy: [^;]*$",
    ):
        solve_riccati_batched(A, B, Q, R, method="scipy")
    A[1], B[1] = np.diag([2.0, 0.5]), [[0.0], [1.0]]  # 2 unreachable
    with pytest.raises(fpd.NotStabilizableError, match=r"^window 7 is not stabilisable"):
        solve_riccati_batched(A, B, Q, R, names=["window 3", "window 7"])


def test_stein_stack_norm_is_the_frobenius_norm_of_complex_terms():
    """The stopping rule measures complex Hermitian terms by their Frobenius norm
    (``sum |x_ij|^2``): a term ``c v v^H`` with ``v = [1, i]``, whose entries' squares sum
    to zero, is not mistaken for a converged series."""
    v = np.array([[1.0], [1j]])
    W = (v @ v.conj().T)[None]
    X, ok = solve_stein_batched(0.5 * np.eye(2)[None], W)
    assert ok.all()
    np.testing.assert_allclose(X, W / (1 - 0.25), rtol=1e-14)  # sum 0.25^j W


def test_riccati_residual_is_inf_where_it_is_not_finite_without_warnings():
    """``riccati_residual`` returns inf (a float for one problem), quietly, where the
    residual is not finite: an overflowing candidate ``P`` (1e308 with ``A = 2 I``), or a
    singular ``R + B'PB`` (one problem, or that problem's entry of a stack: the others keep
    their residuals)."""
    A, B, Q, R = 2.0 * np.eye(2), np.eye(2), np.eye(2), np.eye(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert riccati_residual(A, B, Q, R, 1e308 * np.eye(2)) == np.inf
        singular = riccati_residual(A, B, Q, R, -np.eye(2))  # R + B'PB = 0
        assert type(singular) is float and singular == np.inf  # a float, as documented
        stack = riccati_residual(
            np.stack([A, A]),
            np.stack([B, B]),
            np.stack([Q, Q]),
            np.stack([R, R]),
            np.stack([np.eye(2), -np.eye(2)]),
        )
    assert stack.shape == (2,) and stack[1] == np.inf
    assert stack[0] == riccati_residual(A, B, Q, R, np.eye(2)) < np.inf
    P = scipy.linalg.solve_discrete_are(0.5 * A, B, Q, R)
    finite = riccati_residual(0.5 * A, B, Q, R, P)
    assert type(finite) is float and finite < 1e-14  # the finite case too


def test_batched_riccati_reads_a_lazy_sequence_of_names_only_where_a_message_needs_one():
    """``names`` may be any sequence (the distributed rounds pass a lazy one over 10^6
    subsystems): only the failing problem's name is read, and it is in the message."""
    import collections.abc

    class Lazy(collections.abc.Sequence):
        def __init__(self):
            self.read = []

        def __len__(self):
            return 2

        def __getitem__(self, k):
            self.read.append(k)
            return f"lazy problem {k}"

    A = np.stack([0.5 * np.eye(2), np.diag([2.0, 0.5])])
    B = np.stack([np.eye(2)[:, :1], np.array([[0.0], [1.0]])])  # problem 1: mode 2.0 unreachable
    Q, R = np.stack([np.eye(2)] * 2), np.stack([np.eye(1)] * 2)
    names = Lazy()
    _, _, _, failed = solve_riccati_batched(A, B, Q, R, names=names, errors="return")
    assert set(failed) == {1} and "lazy problem 1" in str(failed[1]) and names.read == [1]
    with pytest.raises(fpd.FPDArgumentError, match="sequence of 2 strings"):
        solve_riccati_batched(A, B, Q, R, names=iter(["a", "b"]))
    with pytest.raises(fpd.FPDDimensionError, match="must list 2 names, got 3"):
        solve_riccati_batched(A, B, Q, R, names=range(3))


def test_pbh_balancing_does_not_magnify_the_rounding_of_the_eigenvalue():
    """A window of a 6 x 6 lattice (a = 3.9, eps = 0.4) with one broadcast actuator on its
    three own nodes: nodes 0 and 1 have the same dynamics (-1.14) and the same coupling to
    node 2, so x0 - x1 at -1.14 is unreachable. The computed eigenvalue is off by 8e-16, and
    balancing [A - lam I, B] magnified the two diagonal entries of that size into a reachable
    mode (relative singular value 0.29): the pair was called stabilisable and the local
    Riccati equation then failed as 'inaccurate'. The mode is now found, in any units."""
    from fpd_control.lattice import networks

    grid = networks.coupled_map_network(networks.grid_graph(6, 6), a=3.9, eps=0.4).toarray()
    w = [15, 20, 21, 9, 14, 16, 19, 22, 26, 27]
    A = grid[np.ix_(w, w)]
    A[3:] = 0.0  # the external nodes of the local model, not yet regulated
    B = np.r_[np.ones(3), np.zeros(7)][:, None]
    for time, inputs, states in UNITS[::5]:
        Au, Bu = in_units(A, B, time, inputs, (*states, *np.ones(7)))
        with pytest.raises(fpd.NotStabilizableError) as info:
            check_stabilisable(Au, Bu)
        assert info.value.eigenvalue == pytest.approx(-1.14 * time, rel=1e-12)
    check_stabilisable(A, np.eye(10)[:, :2] + B)  # an actuator on node 0 alone reaches it


def test_riccati_residual_checks_each_argument_and_scores_nan_as_inf():
    """``riccati_residual`` names the argument of a wrong shape (one problem or a stack whose
    leading axis differs from ``A``'s), takes complex arguments, and gives ``inf`` for NaN or
    Inf entries of any argument, as documented; its value is the relative residual of the
    formula, computed here by hand for a ``P`` that is not the solution."""
    A, B = np.array([[0.5, 1.0], [0.0, 0.3]]), np.array([[0.0], [1.0]])
    Q, R = np.eye(2), 2 * np.eye(1)
    good = dict(A=A, B=B, Q=Q, R=R, P=np.eye(2))
    wrong = dict(A=np.ones((1, 2)), B=np.ones((3, 1)), Q=np.eye(3), R=np.eye(2), P=np.eye(3))
    for name, value in wrong.items():
        with pytest.raises(fpd.FPDDimensionError, match=rf"^{name} must be"):
            riccati_residual(**{**good, name: value})
    for A_bad in (np.ones(2), np.ones((1, 1, 2, 2))):  # neither one problem nor a stack
        with pytest.raises(fpd.FPDDimensionError, match="^A must be"):
            riccati_residual(**{**good, "A": A_bad})
    stacks = {k: np.stack([v, v]) for k, v in good.items()}
    for name in "BQRP":  # a stack of 3 where A is a stack of 2
        with pytest.raises(fpd.FPDDimensionError, match=rf"^{name} must be \(2, "):
            riccati_residual(**{**stacks, name: np.stack([good[name]] * 3)})
    for name, value in good.items():
        bad = np.array(value, dtype=float)
        bad[0, 0] = np.nan
        assert riccati_residual(**{**good, name: bad}) == np.inf
    P = good["P"]
    S = R + B.T @ P @ B
    F = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) - P
    expected = np.abs(F).sum() / max(np.abs(P).sum(), np.abs(Q).sum())
    assert riccati_residual(**good) == pytest.approx(expected, rel=1e-14)
    assert riccati_residual(1j * A, B, Q, R, P) == pytest.approx(expected, rel=1e-14)  # A'PA
    np.testing.assert_allclose(riccati_residual(**stacks), [expected, expected], rtol=1e-14)


def test_solve_stein_batched_checks_its_arguments_and_honours_tol_and_max_iter():
    """``solve_stein_batched`` takes stacks only and names what is wrong (``A`` not a
    stack of square matrices, ``W`` of another shape, ``tol``, ``max_iter`` below 1);
    ``max_iter`` and ``tol`` are the ones it is given: one doubling sums two terms of the
    series, a loose ``tol`` stops early."""
    A = np.array([[[0.9, 0.0], [0.0, 0.5]]])
    W = np.eye(2)[None]
    for bad, match in (
        (dict(A=A[0]), r"^A must be"),
        (dict(A=np.ones((1, 2, 3))), r"^A must be square"),
        (dict(W=np.eye(3)[None]), r"^W must be \(1, 2, 2\)"),
    ):
        with pytest.raises(fpd.FPDDimensionError, match=match):
            solve_stein_batched(**{"A": A, "W": W, **bad})
    with pytest.raises(fpd.FPDValueError, match="^tol"):
        solve_stein_batched(A, W, tol=0.0)
    with pytest.raises(fpd.FPDValueError, match="^max_iter"):
        solve_stein_batched(A, W, max_iter=0)
    X1, ok1 = solve_stein_batched(A, W, max_iter=1, tol=1.0)  # W + A'WA, then stop
    assert ok1.all()
    np.testing.assert_allclose(X1[0], np.diag([1 + 0.81, 1 + 0.25]), rtol=1e-15)
    X, ok = solve_stein_batched(A, W, max_iter=1)  # 2 terms are far from 1e-14
    assert not ok.any() and np.isnan(X).all()
    exact = np.diag([1 / (1 - 0.81), 1 / (1 - 0.25)])
    Xl, okl = solve_stein_batched(A, W, tol=1e-3)
    Xt, okt = solve_stein_batched(A, W)
    assert okl.all() and okt.all()
    np.testing.assert_allclose(Xt[0], exact, rtol=1e-13)
    assert 1e-12 < np.max(np.abs(Xl[0] - exact) / exact.max()) < 1e-3  # stopped early


def test_is_schur_stable_and_check_stabilisable_check_their_arguments():
    """Both name what is wrong (an array that is not one square matrix, a B of other
    rows) and take complex matrices; ``is_schur_stable`` scores NaN/Inf entries as
    unstable (radius inf) instead of refusing them, ``check_stabilisable`` refuses them."""
    for bad in (np.ones(3), np.ones((2, 2, 2)), np.ones((2, 3))):
        with pytest.raises(fpd.FPDDimensionError, match="^Acl must be"):
            is_schur_stable(bad)
        with pytest.raises(fpd.FPDDimensionError, match="^A must be"):
            check_stabilisable(bad, np.ones((2, 1)))
    assert is_schur_stable(np.array([[0.5, np.nan], [0.0, 0.2]])) == (False, float("inf"))
    with pytest.raises(fpd.FPDValueError, match="^A must be finite"):
        check_stabilisable(np.array([[0.5, np.nan], [0.0, 0.2]]), np.ones((2, 1)))
    stable, rho = is_schur_stable(0.9j * rotation(0.3))
    assert stable and rho == pytest.approx(0.9, rel=1e-14)
    for B in (np.ones((3, 1)), np.ones(2), np.ones((2, 1, 1))):
        with pytest.raises(fpd.FPDDimensionError, match="^B must be"):
            check_stabilisable(2.0 * np.eye(2), B)
    check_stabilisable(2j * np.eye(2), np.eye(2))  # complex and stabilisable: no error
    with pytest.raises(fpd.NotStabilizableError, match=r"eigenvalue 0\+2j of A"):
        check_stabilisable(np.diag([2j, 0.5]), np.array([[0.0], [1.0]]))


def test_is_schur_stable_margin_is_a_number_in_zero_one():
    """``margin`` in [0, 1], both ends included; outside it is refused by name."""
    A = 0.5 * np.eye(2)
    assert is_schur_stable(A, margin=0.5) == (True, 0.5)
    assert is_schur_stable(A, margin=1.0) == (False, 0.5)
    for bad in (-0.1, 1.5):
        with pytest.raises(fpd.FPDValueError, match="^margin"):
            is_schur_stable(A, margin=bad)


def test_equilibrated_balances_rows_and_columns_of_any_units_as_documented():
    """The PBH test's balancing: every nonzero row of ``|R N C|`` sums to 1 within its
    tolerance and every nonzero column to rows/columns, whatever the units of the rows and
    columns (entries over 16 decades); zero rows and columns stay zero, quietly, and a zero
    matrix is returned as it is."""
    rng = np.random.default_rng(4)
    N = rng.standard_normal((5, 7)) * np.logspace(-8, 8, 5)[:, None] * np.logspace(4, -4, 7)
    N[2, :] = 0.0
    N[:, 3] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        M = np.abs(riccati._equilibrated(N))
        assert not riccati._equilibrated(np.zeros((2, 3))).any()
    rows, cols = M.sum(axis=1), M.sum(axis=0)
    assert rows[2] == 0 and cols[3] == 0
    keep_r, keep_c = np.arange(5) != 2, np.arange(7) != 3
    np.testing.assert_allclose(rows[keep_r], 1.0, atol=0.1)
    np.testing.assert_allclose(cols[keep_c], 5 / 7, rtol=1e-12)
    # 4 nonzero rows of a generic matrix: rank 4, which the balanced matrix shows and the
    # matrix in its units hides (numpy's rank tolerance is relative to the largest entry)
    assert np.linalg.matrix_rank(M) == 4 > np.linalg.matrix_rank(N)


def test_solve_riccati_names_its_options_and_the_problem_in_its_errors():
    """``method`` and ``what`` are checked by name; ``what`` names the problem in a
    stabilisability error, real or complex (the complex problem goes through its real
    embedding); a complex problem's solution equals scipy's."""
    A = np.array([[1.1 + 0.2j, 0.3], [0.1j, 0.7]])
    B, Q, R = np.array([[1.0], [0.5j]]), np.eye(2), np.eye(1)
    with pytest.raises(fpd.FPDArgumentError, match="^method must be one of"):
        solve_riccati(A, B, Q, R, method="bogus")
    with pytest.raises(fpd.FPDArgumentError, match="^what must be"):
        solve_riccati(A, B, Q, R, what=3)
    K, P, E = solve_riccati(A, B, Q, R, method="scipy")
    np.testing.assert_allclose(
        P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-12, atol=1e-13
    )
    assert np.iscomplexobj(K) and np.max(np.abs(E)) < 1
    hidden = np.array([[0.0], [1.0]])
    for lam in (2.0, 2.0j):
        with pytest.raises(fpd.NotStabilizableError, match="^subsystem 7 is not stabilisable"):
            solve_riccati(np.diag([lam, 0.5]), hidden, Q, R, what="subsystem 7")


def test_solve_riccati_names_the_argument_of_a_wrong_shape():
    """One problem's arrays are checked by name: ``A`` one square matrix, ``B`` with its
    rows, ``Q`` and ``R`` of the sizes that ``A`` and ``B`` fix."""
    A, B, Q, R = 0.5 * np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1)
    good = dict(A=A, B=B, Q=Q, R=R)
    for name, bad, match in (
        ("A", np.ones((2, 3)), r"^A must be square"),
        ("A", np.ones(2), r"^A must be 2-D"),
        ("B", np.ones((3, 1)), r"^B must be \(2, \?\), got \(3, 1\)"),
        ("B", np.ones(2), r"^B must be 2-D"),
        ("Q", np.eye(3), r"^Q must be \(2, 2\), got \(3, 3\)"),
        ("R", np.eye(2), r"^R must be \(1, 1\), got \(2, 2\)"),
    ):
        with pytest.raises(fpd.FPDDimensionError, match=match):
            solve_riccati(**{**good, name: bad})


def test_batched_warm_start_is_checked_by_name():
    """A warm start ``P0`` with NaN entries, or not numbers, is refused naming ``P0``."""
    A, B = 0.5 * np.stack([np.eye(2)] * 2), np.ones((2, 2, 1))
    Q, R = np.stack([np.eye(2)] * 2), np.ones((2, 1, 1))
    P0 = np.stack([np.eye(2)] * 2)
    P0[1, 0, 0] = np.nan
    with pytest.raises(fpd.FPDValueError, match=r"^P0 must be finite, got NaN or Inf entries$"):
        solve_riccati_batched(A, B, Q, R, P0=P0)
    with pytest.raises(
        fpd.FPDArgumentError, match=r"^P0 must be an array of real or complex numbers"
    ):
        solve_riccati_batched(A, B, Q, R, P0="x")


def test_batched_problem_names_are_checked_by_name():
    """``names`` of a stack: one string per problem, refused by name otherwise."""
    A, B = 0.5 * np.stack([np.eye(2)] * 2), np.ones((2, 2, 1))
    Q, R = np.stack([np.eye(2)] * 2), np.ones((2, 1, 1))
    with pytest.raises(
        fpd.FPDArgumentError, match=r"^names must be a sequence of 2 strings, got int$"
    ):
        solve_riccati_batched(A, B, Q, R, names=3)
    with pytest.raises(fpd.FPDDimensionError, match=r"^names must list 2 labels, got 1$"):
        solve_riccati_batched(A, B, Q, R, names=["a"])

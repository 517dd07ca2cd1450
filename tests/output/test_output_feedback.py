"""Tests of output-feedback FPD: Kalman front end, loop assembly, KL rate, simulation."""

import dataclasses

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import logpdf0, random_spd, random_stabilizable

import fpd_control as fpd

SEEDS = st.integers(0, 2**32 - 1)


def problem(seed, n=3, m=1, p=2, radius=None, tracking=False):
    """A random stabilisable, detectable plant with SPD covariances (a dict of arguments)."""
    rng = np.random.default_rng(seed)
    A, B = random_stabilizable(rng, n, m, radius=radius)
    for _ in range(100):
        C = rng.standard_normal((p, n))
        # detectable with margin: the dual pair (A', C') is stabilisable
        if _pbh_margin(A.T, C.T) > 1e-3:
            break
    kw = dict(
        Sigma=random_spd(rng, n),
        Gamma=random_spd(rng, m),
        QN=random_spd(rng, n),
        RN=random_spd(rng, p),
    )
    if tracking:
        kw["ideal_state"], kw["ideal_input"] = rng.standard_normal(n), rng.standard_normal(m)
    return control.ss(A, B, C, 0, dt=1), kw


def _pbh_margin(A, B):
    n = A.shape[0]
    lams = [lam for lam in np.linalg.eigvals(A) if abs(lam) >= 1 - 1e-9]
    return min(
        (np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)[-1] for lam in lams),
        default=np.inf,
    )


def kl_args(d):
    return dict(Sigma=d.Sigma, Gamma=d.Gamma, QN=d.QN, RN=d.RN)


def with_design(d, **changes):
    """The output design with fields of its full-state design replaced (a test double)."""
    return dataclasses.replace(d, design=dataclasses.replace(d.design, **changes))


def spd_perturb(G, X, size):
    L = np.linalg.cholesky(G)
    return L @ scipy.linalg.expm(size * (X + X.T) / 2) @ L.T


# ---------------------------------------------------------------------------------------------
# Item 1: the Kalman front end and the design


@settings(max_examples=20)
@given(SEEDS, st.sampled_from(["slycot", "scipy"]))
def test_kalman_gains_equal_dlqe(seed, method):
    sys, kw = problem(seed, n=4, m=2, p=2)
    d = fpd.fpd_output_design(sys, method=method, **kw)
    L, P, E = control.dlqe(sys.A, np.eye(4), sys.C, kw["QN"], kw["RN"], method=method)
    scale = np.abs(P).max()
    assert np.allclose(d.predictor_gain, L, rtol=1e-8, atol=1e-10)
    assert np.allclose(d.prior_cov, P, rtol=1e-8, atol=1e-10 * scale)
    assert np.allclose(np.sort_complex(d.estimator_poles), np.sort_complex(E), atol=1e-8)
    # (K1)-(K2): L = A M, P = A P_f A' + QN, P_f = P - M C P, M = P_f C' RN^-1
    A, C, M, Pf = sys.A, sys.C, d.kalman_gain, d.posterior_cov
    assert np.allclose(L, A @ M, atol=1e-10)
    assert np.allclose(d.prior_cov, A @ Pf @ A.T + kw["QN"], atol=1e-9 * scale)
    assert np.allclose(Pf, d.prior_cov - M @ C @ d.prior_cov, atol=1e-9 * scale)
    assert np.allclose(M, Pf @ C.T @ np.linalg.inv(kw["RN"]), atol=1e-8 * np.abs(M).max())
    # the control half is the full-state design, with the plant noise QN
    K, S, _ = fpd.dfpd(sys.A, sys.B, kw["Sigma"], kw["Gamma"])
    assert np.allclose(d.K, K) and np.allclose(d.S, S)
    full = fpd.fpd_design(sys.A, sys.B, kw["Sigma"], kw["Gamma"], noise_cov=kw["QN"], method=method)
    assert d.kl_rate_full_state == full.kl_rate


def test_design_is_immutable_and_keeps_the_time_step():
    sys, kw = problem(1)
    sys = control.ss(sys.A, sys.B, sys.C, 0, dt=0.25)
    d = fpd.fpd_output_design(sys, **kw)
    assert d.dt == 0.25 and d.design.dt == 0.25
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.kl_rate = 0.0
    with pytest.raises(ValueError, match="read-only"):
        d.kalman_gain[0, 0] = 1.0
    assert "OutputFPDDesign(n=3, m=1, p=2" in repr(d)
    same = fpd.fpd_output_design(
        sys.A, sys.B, sys.C, kw["Sigma"], kw["Gamma"], QN=kw["QN"], RN=kw["RN"]
    )
    assert np.array_equal(same.kalman_gain, d.kalman_gain) and same.kl_rate == d.kl_rate
    assert same.dt is True
    # bare matrices as the plant: the loop takes the design's time step
    ctrl, clsys = fpd.create_fpd_output_iosystem((sys.A, sys.B, sys.C), d)
    assert ctrl.dt == 0.25 and clsys.dt == 0.25 and ctrl.input_labels[-2:] == ["y[1]", "v[0]"]


def test_optimal_covariance_is_the_full_state_one_not_gamma():
    sys, kw = problem(2)
    d = fpd.fpd_output_design(sys, **kw)
    G = np.linalg.inv(np.linalg.inv(kw["Gamma"]) + sys.B.T @ d.S @ sys.B)
    assert np.allclose(d.controller_cov, G)
    ctrl_gamma, _ = fpd.create_fpd_output_iosystem(sys, with_design(d, controller_cov=d.Gamma))
    ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    assert (
        fpd.output_feedback_kl_rate(sys, ctrl_gamma, **kl_args(d))
        > fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d)) + 1e-3
    )


# ---------------------------------------------------------------------------------------------
# Item 3: the KL rate, closed form (D1) == joint covariance (D2)


@settings(max_examples=30)
@given(SEEDS, st.integers(1, 5), st.integers(1, 3), st.integers(1, 3), st.booleans())
def test_closed_form_rate_equals_joint_covariance_rate(seed, n, m, p, tracking):
    sys, kw = problem(seed, n=n, m=m, p=p, tracking=tracking)
    d = fpd.fpd_output_design(sys, **kw)
    ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    ev = fpd.evaluate_output_feedback(
        sys,
        ctrl,
        **kl_args(d),
        reference=np.concatenate([np.zeros(n), d.k0]),
        ideal_state=kw.get("ideal_state"),
        ideal_input=kw.get("ideal_input"),
    )
    assert ev.stable
    assert abs(ev.kl_rate - d.kl_rate) <= 1e-9 * max(1.0, abs(d.kl_rate))
    assert d.kl_rate >= d.kl_rate_full_state - 1e-12 * abs(d.kl_rate_full_state)
    # the filter is unbiased: the stationary means are the full-state ones
    Acl = sys.A - sys.B @ d.K
    xbar = np.linalg.solve(np.eye(n) - Acl, sys.B @ d.k0)
    assert np.allclose(ev.state_mean, xbar, atol=1e-9 * max(1, np.abs(xbar).max()))
    # Z's error block is the Kalman prior covariance
    Z, I = ev.joint_cov, np.eye(n)
    E = np.hstack([I, -I])
    assert np.allclose(E @ Z @ E.T, d.prior_cov, atol=1e-9 * np.abs(Z).max())


@settings(max_examples=20)
@given(SEEDS)
def test_predictor_form_rate_is_larger_by_the_prediction_error(seed):
    sys, kw = problem(seed, n=3, m=2, p=2)
    d = fpd.fpd_output_design(sys, **kw)
    pred, _ = fpd.create_fpd_output_iosystem(
        sys, d, estimator=fpd.kalman_estimator(d, form="predictor")
    )
    H = np.linalg.inv(d.controller_cov)
    expected = d.kl_rate_full_state + 0.5 * np.trace(H @ d.K @ d.prior_cov @ d.K.T)
    D = fpd.output_feedback_kl_rate(sys, pred, **kl_args(d))
    assert abs(D - expected) <= 1e-9 * abs(expected)
    assert D >= d.kl_rate


def test_kl_rate_agrees_with_monte_carlo():
    """Log-likelihood-ratio estimate of D over simulated runs, with a power check.

    Per step, ``ln s(x'|x,u) - ln I_s(x') + ln c(u|d) - ln I_c(u)`` with ``x' - (Ax + Bu) = w``
    and ``u - mu = L_c v``: only densities of sampled values, no closed-form expectation.
    Runs are independent, so the standard error comes from the per-run time averages.
    """
    sys, kw = problem(0, n=3, m=1, p=2)  # unstable plant, D_fs < D < D_pred
    d = fpd.fpd_output_design(sys, **kw)
    n, m = 3, 1
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    runs, steps, burn = 2000, 140, 40
    res = fpd.simulate_output_feedback(clsys, np.zeros(2 * n), steps, n_runs=runs, rng=5)
    q = n + m
    x_next = res.outputs[:n, :, burn + 1 :]
    u = res.outputs[2 * n :, :, burn:-1]
    w = res.inputs[q : q + n, :, burn:-1]
    v = res.inputs[-m:, :, burn:-1]
    G = d.controller_cov
    ell = (
        logpdf0(w, d.QN)
        - logpdf0(x_next, d.Sigma)
        + logpdf0(np.linalg.cholesky(G) @ v.reshape(m, -1), G).reshape(v.shape[1:])
        - logpdf0(u, d.Gamma)
    )
    per_run = ell.mean(axis=1)
    mc, se = per_run.mean(), per_run.std(ddof=1) / np.sqrt(runs)
    assert abs(mc - d.kl_rate) <= 4 * se, (mc, se, d.kl_rate)
    # Power: the full-state rate and the predictor-form rate are rejected.
    H = np.linalg.inv(G)
    D_pred = d.kl_rate_full_state + 0.5 * np.trace(H @ d.K @ d.prior_cov @ d.K.T)
    assert abs(mc - d.kl_rate_full_state) > 10 * se
    assert abs(mc - D_pred) > 10 * se
    assert se < 0.01 * d.kl_rate


def test_limit_full_measurement_converges_at_first_order():
    """C = I, RN = eps I: D -> D_fs with D - D_fs = eps ½ tr(H K K') (1 + O(eps))."""
    rng = np.random.default_rng(4)
    n, m = 3, 2
    A, B = random_stabilizable(rng, n, m)
    Sigma, Gamma, QN = random_spd(rng, n), random_spd(rng, m), random_spd(rng, n)
    sys = control.ss(A, B, np.eye(n), 0, dt=1)
    full = fpd.fpd_design(A, B, Sigma, Gamma, noise_cov=QN)
    H = np.linalg.inv(full.controller_cov)
    c = 0.5 * np.trace(H @ full.K @ full.K.T)
    lam = np.linalg.eigvalsh(QN).min()
    epss = lam * np.logspace(-2, -6, 5)
    gaps, gaps_static = [], []
    for eps in epss:
        d = fpd.fpd_output_design(sys, Sigma, Gamma, QN, eps * np.eye(n))
        ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
        D = fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d))  # route (D2)
        assert abs(D - d.kl_rate) <= 1e-10 * abs(D)
        gaps.append(D - full.kl_rate)
        # the static controller u = -K y + L_c v on y = x + e (no states: nc = 0)
        Lc = np.linalg.cholesky(full.controller_cov)
        static = control.ss([], [], [], np.hstack([-full.K, Lc]), dt=1)
        gaps_static.append(
            fpd.output_feedback_kl_rate(sys, static, **kl_args(d))
            - fpd.kl_rate(A, B, full.K, full.controller_cov, Sigma=Sigma, Gamma=Gamma, noise_cov=QN)
        )
    gaps, gaps_static = np.array(gaps), np.array(gaps_static)
    assert np.all(gaps > 0) and np.all(gaps_static > 0)
    slopes = np.diff(np.log(gaps)) / np.diff(np.log(epss))
    assert np.allclose(slopes, 1.0, atol=0.02), slopes
    # first order with the predicted constant; the relative error is O(eps / lambda_min(QN))
    rel = np.abs(gaps / epss - c) / c
    assert np.all(rel <= 5 * epss / lam), rel
    slopes_static = np.diff(np.log(gaps_static)) / np.diff(np.log(epss))
    assert np.allclose(slopes_static, 1.0, atol=0.02), slopes_static


@settings(max_examples=25)
@given(SEEDS, SEEDS, st.sampled_from(["gain", "covariance", "filter", "all"]))
def test_perturbing_the_controller_never_lowers_the_rate(seed, pseed, what):
    sys, kw = problem(seed, n=3, m=2, p=2)
    d = fpd.fpd_output_design(sys, **kw)
    rng = np.random.default_rng(pseed)
    ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    D0 = fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d))

    def rate(h):
        if what == "gain":
            X = rng_dir["X"]
            c, _ = fpd.create_fpd_output_iosystem(sys, with_design(d, K=d.K + h * X))
        elif what == "covariance":
            G = spd_perturb(d.controller_cov, rng_dir["X"], h)
            c, _ = fpd.create_fpd_output_iosystem(sys, with_design(d, controller_cov=G))
        elif what == "filter":
            M = d.kalman_gain + h * rng_dir["X"]
            c, _ = fpd.create_fpd_output_iosystem(
                sys, dataclasses.replace(d, kalman_gain=M, predictor_gain=sys.A @ M)
            )
        else:
            c = control.ss(
                *(
                    np.asarray(Y) + h * dY
                    for Y, dY in zip((ctrl.A, ctrl.B, ctrl.C, ctrl.D), rng_dir["all"], strict=True)
                ),
                dt=1,
            )
        return fpd.output_feedback_kl_rate(sys, c, **kl_args(d))

    shapes = {
        "gain": d.K.shape,
        "covariance": d.controller_cov.shape,
        "filter": d.kalman_gain.shape,
    }
    rng_dir = {"X": rng.standard_normal(shapes.get(what, (1, 1)))}
    rng_dir["all"] = [rng.standard_normal(np.shape(Y)) for Y in (ctrl.A, ctrl.B, ctrl.C, ctrl.D)]
    tol = 1e-11 * max(1.0, abs(D0))
    for h in (1e-1, 1e-2):
        up, down = rate(h), rate(-h)
        assert up >= D0 - tol and down >= D0 - tol, (h, up - D0, down - D0)
    # a minimum, not just a lucky point: curvature positive, slope zero (odd part O(h^3))
    h = 1e-3
    up, down = rate(h), rate(-h)
    curvature = up + down - 2 * D0
    assert curvature > 0
    assert abs(up - down) <= 0.05 * curvature + tol, (up - down, curvature)


def test_unstable_and_deterministic_controllers_have_infinite_rate():
    sys, kw = problem(3, radius=1.3)
    d = fpd.fpd_output_design(sys, **kw)
    n, m, p = 3, 1, 2
    zero = control.ss([], [], [], np.zeros((m, p + m)), dt=1)
    ev = fpd.evaluate_output_feedback(sys, zero, **kl_args(d))
    assert ev.kl_rate == np.inf and not ev.stable and ev.spectral_radius > 1
    assert ev.joint_cov is None
    # python-control's LQG (dlqr + dlqe, predictor form, no randomisation): stable, KL inf
    K, _, _ = control.dlqr(sys, np.linalg.inv(kw["Sigma"]), np.linalg.inv(kw["Gamma"]))
    Lp, _, _ = control.dlqe(sys.A, np.eye(n), sys.C, kw["QN"], kw["RN"])
    lqg = control.ss(
        sys.A - sys.B @ K - Lp @ sys.C,
        np.hstack([Lp, np.zeros((n, m))]),
        -K,
        np.zeros((m, p + m)),
        dt=1,
    )
    ev = fpd.evaluate_output_feedback(sys, lqg, **kl_args(d))
    assert ev.stable and ev.kl_rate == np.inf and np.all(np.isfinite(ev.state_cov))


def test_size_guard_names_the_memory():
    sys, kw = problem(5)
    d = fpd.fpd_output_design(sys, **kw)
    ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"3 \+ 3 = 6 states, above max_order = 5.*"
        r"GiB of memory.*max_order=6",
    ):
        fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d), max_order=5)
    assert np.isfinite(fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d), max_order=6))
    with pytest.raises(fpd.FPDArgumentError, match="max_order must be a positive integer"):
        fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d), max_order=True)


# ---------------------------------------------------------------------------------------------
# Item 2: the loop as python-control systems, and its simulation


def test_closed_loop_is_the_filter_equations():
    """forced_response of clsys == the filter (K1), law (F1), predictor (K2) by hand."""
    sys, kw = problem(6, n=3, m=2, p=2, tracking=True)
    d = fpd.fpd_output_design(sys, **kw)
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    n, m, p = 3, 2, 2
    rng = np.random.default_rng(0)
    T = 25
    xd, ud = rng.standard_normal(n), rng.standard_normal(m)
    w, e, v = (rng.standard_normal((k, T + 1)) for k in (n, p, m))
    x0, xp0 = rng.standard_normal(n), rng.standard_normal(n)
    U = np.vstack([np.repeat(np.r_[xd, ud][:, None], T + 1, axis=1), w, e, v])
    resp = control.forced_response(clsys, np.arange(T + 1), U, np.r_[x0, xp0])
    A, B, C, M, K = sys.A, sys.B, sys.C, d.kalman_gain, d.K
    Lc = np.linalg.cholesky(d.controller_cov)
    x, xp = x0.copy(), xp0.copy()
    for k in range(T + 1):
        y = C @ x + e[:, k]
        xf = xp + M @ (y - C @ xp)  # (K1)
        u = ud - K @ (xf - xd) + Lc @ v[:, k]  # (F1)
        np.testing.assert_allclose(resp.outputs[:, k], np.r_[x, xf, u], atol=1e-11)
        x, xp = A @ x + B @ u + w[:, k], A @ xf + B @ u  # plant, (K2)
    assert clsys.input_labels[: n + m] == [f"xd[{i}]" for i in range(n)] + ["ud[0]", "ud[1]"]
    assert clsys.input_labels[n + m :] == (["w[0]", "w[1]", "w[2]", "e[0]", "e[1]", "v[0]", "v[1]"])
    assert clsys.state_labels == ["x[0]", "x[1]", "x[2]"] + [f"xhat_prior[{i}]" for i in range(n)]
    assert np.array_equal(clsys.noise_cov, scipy.linalg.block_diag(d.QN, d.RN, np.eye(m)))


def interconnected(sys, K, Lc, estimator):
    """The same controller and loop built by control.interconnect from three blocks: plant
    with noise inputs, estimator and the static law (F1) (the python-control route)."""
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    lab = {
        k: [f"{k}[{i}]" for i in range(c)]
        for k, c in dict(u=m, w=n, e=p, y=p, x=n, xhat=n, xd=n, ud=m, v=m).items()
    }
    D = np.zeros((p + n, m + n + p))
    D[:p, m + n :] = np.eye(p)
    plant = control.ss(
        sys.A,
        np.hstack([sys.B, np.eye(n), np.zeros((n, p))]),
        np.vstack([sys.C, np.eye(n)]),
        D,
        dt=1,
        inputs=lab["u"] + lab["w"] + lab["e"],
        outputs=lab["y"] + lab["x"],
        name="p",
    )
    est = control.ss(
        estimator.A,
        estimator.B,
        estimator.C,
        estimator.D,
        dt=1,
        inputs=lab["y"] + lab["u"],
        outputs=lab["xhat"],
        name="est",
    )
    law = control.ss(
        [],
        [],
        [],
        np.hstack([K, np.eye(m), -K, Lc]),
        dt=1,
        inputs=lab["xd"] + lab["ud"] + lab["xhat"] + lab["v"],
        outputs=lab["u"],
        name="law",
    )
    ctrl = control.interconnect(
        [est, law],
        inplist=lab["xd"] + lab["ud"] + lab["y"] + lab["v"],
        outlist=lab["u"],
        check_unused=False,
    )
    clsys = control.interconnect(
        [plant, est, law],
        inplist=lab["xd"] + lab["ud"] + lab["w"] + lab["e"] + lab["v"],
        outlist=lab["x"] + lab["xhat"] + lab["u"],
    )
    return ctrl, clsys


@pytest.mark.parametrize("form", ["filter", "predictor"])
def test_loop_matrices_equal_interconnect(form):
    sys, kw = problem(13, n=4, m=2, p=3)
    d = fpd.fpd_output_design(sys, **kw)
    est = fpd.kalman_estimator(d, form=form)
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d, estimator=est)
    ref_ctrl, ref_clsys = interconnected(sys, d.K, np.linalg.cholesky(d.controller_cov), est)
    for ours, ref in ((ctrl, ref_ctrl), (clsys, ref_clsys)):
        for X, Y in zip(
            (ours.A, ours.B, ours.C, ours.D), (ref.A, ref.B, ref.C, ref.D), strict=True
        ):
            np.testing.assert_allclose(X, Y, rtol=0, atol=1e-12)


def test_controller_closes_the_loop_by_name_with_a_default_named_plant():
    sys, kw = problem(7, n=3, m=2, p=2)
    d = fpd.fpd_output_design(sys, **kw)
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    assert ctrl.output_labels == sys.input_labels and ctrl.nstates == 3
    loop = control.interconnect(
        [sys, ctrl], inplist=ctrl.input_labels[:5] + ["v[0]", "v[1]"], outlist=sys.output_labels
    )
    assert np.allclose(np.sort_complex(loop.poles()), np.sort_complex(d.poles))
    # python-control's own constructor takes the Kalman filter as its estimator
    _, pc_loop = control.create_statefbk_iosystem(sys, d.K, estimator=fpd.kalman_estimator(d))
    assert np.allclose(np.sort_complex(pc_loop.poles()), np.sort_complex(d.poles))


def test_any_gain_covariance_and_estimator_make_a_loop():
    """output_feedback_loop: python-control's LQG (dlqr, dlqe, deterministic) as a loop."""
    sys, kw = problem(12, n=3, m=1, p=2)
    n, m = 3, 1
    K, _, _ = control.dlqr(sys, np.linalg.inv(kw["Sigma"]), np.linalg.inv(kw["Gamma"]))
    L, P, _ = control.dlqe(sys.A, np.eye(n), sys.C, kw["QN"], kw["RN"])
    predictor = control.ss(sys.A - L @ sys.C, np.hstack([L, sys.B]), np.eye(n), 0, dt=1)
    ctrl, clsys = fpd.output_feedback_loop(sys, K, np.zeros((m, m)), predictor)
    assert clsys.state_labels[n:] == ["xi[0]", "xi[1]", "xi[2]"]  # 'x[i]' taken by the plant
    poles = np.r_[np.linalg.eigvals(sys.A - sys.B @ K), np.linalg.eigvals(sys.A - L @ sys.C)]
    assert np.allclose(np.sort_complex(clsys.poles()), np.sort_complex(poles))
    ev = fpd.evaluate_output_feedback(sys, ctrl, **kw)
    assert ev.stable and ev.kl_rate == np.inf  # deterministic: infinite KL
    E = np.hstack([np.eye(n), -np.eye(n)])
    assert np.allclose(E @ ev.joint_cov @ E.T, P)  # error covariance = dlqe's P
    with pytest.raises(fpd.FPDValueError, match="controller_cov must be positive semi-definite"):
        fpd.output_feedback_loop(sys, K, -np.eye(m), predictor)


def test_estimator_forms_match_python_controls_estimator():
    """Our predictor is python-control's create_estimator_iosystem at its steady state; our
    filter is that prediction corrected by the current measurement (K1)."""
    sys, kw = problem(8, n=3, m=1, p=2)
    d = fpd.fpd_output_design(sys, **kw)
    n, m, p = 3, 1, 2
    model = control.ss(sys.A, np.hstack([sys.B, np.eye(n)]), sys.C, 0, dt=1)
    est_pc = control.create_estimator_iosystem(
        model,
        kw["QN"],
        kw["RN"],
        P0=d.prior_cov,
        control_indices=[0],
        disturbance_indices=[1, 2, 3],
    )
    rng = np.random.default_rng(1)
    T = 30
    Y, U = rng.standard_normal((p, T)), rng.standard_normal((m, T))
    xhat0 = rng.standard_normal(n)
    t = np.arange(T)
    pc = control.input_output_response(
        est_pc, t, np.vstack([Y, U]), np.r_[xhat0, d.prior_cov.ravel()]
    )
    pred = control.forced_response(
        fpd.kalman_estimator(d, form="predictor"), t, np.vstack([Y, U]), xhat0
    )
    filt = control.forced_response(fpd.kalman_estimator(d), t, np.vstack([Y, U]), xhat0)
    assert np.allclose(pred.outputs, pc.outputs[:n], atol=1e-9)
    corrected = pred.outputs + d.kalman_gain @ (Y - sys.C @ pred.outputs)
    assert np.allclose(filt.outputs, corrected, atol=1e-12)


def test_simulation_equals_forced_response_on_the_same_noise():
    sys, kw = problem(9, n=3, m=2, p=2, tracking=True)
    d = fpd.fpd_output_design(sys, **kw)
    _, clsys = fpd.create_fpd_output_iosystem(sys, d)
    rng = np.random.default_rng(2)
    x0 = rng.standard_normal((6, 5))  # one initial state (column) per run
    ref = np.r_[np.zeros(3), d.k0]
    res = fpd.simulate_output_feedback(clsys, x0, 30, reference=ref, rng=3)
    assert res.ntraces == 5 and res.outputs.shape == (8, 5, 31)
    assert res.states.shape == (6, 5, 31) and res.inputs.shape == (12, 5, 31)
    assert res.output_labels == clsys.output_labels and res.time[-1] == 30
    assert np.array_equal(res.states[:, :, 0], x0)
    for r in range(5):
        one = control.forced_response(clsys, res.time, res.inputs[:, r], x0[:, r])
        np.testing.assert_allclose(res.outputs[:, r], one.outputs, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.states[:, r], one.states, rtol=0, atol=1e-12)
    # seeded: same seed, same runs; pre-sampled noise reproduces them; the noise is the
    # covariance's (w, e, v blocks)
    again = fpd.simulate_output_feedback(clsys, x0, 30, reference=ref, rng=3)
    assert np.array_equal(again.outputs, res.outputs)
    replay = fpd.simulate_output_feedback(clsys, x0, 30, reference=ref, noise=res.inputs[5:])
    assert np.array_equal(replay.outputs, res.outputs)
    other = fpd.simulate_output_feedback(clsys, x0, 30, reference=ref, rng=4)
    assert not np.allclose(other.outputs, res.outputs)
    big = fpd.simulate_output_feedback(clsys, np.zeros(6), 2, n_runs=20000, rng=0)
    emp = np.cov(big.inputs[5:, :, 0])
    assert np.allclose(emp, clsys.noise_cov, atol=0.05 * np.abs(clsys.noise_cov).max())


# ---------------------------------------------------------------------------------------------
# Errors name the argument


def test_errors_name_the_argument():
    sys, kw = problem(10)
    d = fpd.fpd_output_design(sys, **kw)
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"\(A, C\) of the plant is not "
        r"detectable: the eigenvalue 1\.5",
    ):
        fpd.fpd_output_design(
            control.ss(np.diag([0.5, 1.5]), [[1.0], [1.0]], [[1.0, 0.0]], 0, dt=1),
            np.eye(2),
            1.0,
            np.eye(2),
            1.0,
        )
    with pytest.raises(fpd.FPDValueError, match=r"sys\.D must be zero"):
        fpd.fpd_output_design(control.ss(sys.A, sys.B, sys.C, [[1.0], [0.0]], dt=1), **kw)
    with pytest.raises(fpd.FPDArgumentError, match="discrete-time"):
        fpd.fpd_output_design(control.ss(sys.A, sys.B, sys.C, 0), **kw)
    with pytest.raises(fpd.FPDArgumentError, match="needs QN, RN"):
        fpd.fpd_output_design(sys, kw["Sigma"], kw["Gamma"])
    with pytest.raises(fpd.FPDArgumentError, match="got Sigma both positionally and by keyword"):
        fpd.fpd_output_design(
            sys, kw["Sigma"], Sigma=kw["Sigma"], Gamma=kw["Gamma"], QN=kw["QN"], RN=kw["RN"]
        )
    with pytest.raises(fpd.FPDDimensionError, match=r"RN must be \(2, 2\), got \(3, 3\)"):
        fpd.fpd_output_design(sys, **dict(kw, RN=np.eye(3)))
    with pytest.raises(fpd.FPDValueError, match="QN must be positive definite"):
        fpd.fpd_output_design(sys, **dict(kw, QN=-np.eye(3)))
    with pytest.raises(fpd.FPDDimensionError, match=r"C must be \(\?, 3\), got \(2, 2\)"):
        fpd.fpd_output_design(sys.A, sys.B, np.ones((2, 2)), **kw)
    with pytest.raises(fpd.FPDArgumentError, match="form must be one of 'filter', 'predictor'"):
        fpd.kalman_estimator(d, form="smoother")
    with pytest.raises(fpd.FPDArgumentError, match="design must be an OutputFPDDesign"):
        fpd.create_fpd_output_iosystem(sys, d.design)
    with pytest.raises(fpd.FPDValueError, match="sys is not the plant of design: its A"):
        fpd.create_fpd_output_iosystem(control.ss(2 * sys.A, sys.B, sys.C, 0, dt=1), d)
    est_pc = control.create_estimator_iosystem(sys, kw["QN"][:1, :1], kw["RN"], P0=d.prior_cov)
    with pytest.raises(fpd.FPDArgumentError, match="kalman_estimator.*form='predictor'"):
        fpd.create_fpd_output_iosystem(sys, d, estimator=est_pc)
    leaky = control.ss(np.zeros((3, 3)), np.zeros((3, 3)), np.eye(3), np.ones((3, 3)), dt=1)
    with pytest.raises(fpd.FPDValueError, match="must not depend directly on u"):
        fpd.create_fpd_output_iosystem(sys, d, estimator=leaky)
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    with pytest.raises(fpd.FPDDimensionError, match=r"controller must have inputs \[r"):
        fpd.output_feedback_kl_rate(sys, ctrl[:, :2], **kl_args(d))
    with pytest.raises(fpd.FPDArgumentError, match="controller has dt = 0.5"):
        fpd.output_feedback_kl_rate(
            control.ss(sys.A, sys.B, sys.C, 0, dt=1),
            control.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, dt=0.5),
            **kl_args(d),
        )
    with pytest.raises(fpd.FPDDimensionError, match=r"reference must be \(4,\)"):
        fpd.output_feedback_kl_rate(sys, ctrl, **kl_args(d), reference=np.zeros(3))
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"x0 must be \(6,\) or \(6, n_runs\)",
    ):
        fpd.simulate_output_feedback(clsys, np.zeros(3), 5)
    with pytest.raises(fpd.FPDValueError, match="x0 must be finite"):
        fpd.simulate_output_feedback(clsys, np.full(6, np.nan), 5)
    with pytest.raises(fpd.FPDDimensionError, match=r"reference must be \(0,\)"):
        fpd.output_feedback_kl_rate(sys, ctrl[:, 4:], **kl_args(d), reference=[1.0])
    with pytest.raises(fpd.FPDDimensionError, match=r"noise must be \(6, n_runs, 6\)"):
        fpd.simulate_output_feedback(clsys, np.zeros(6), 5, noise=np.zeros((6, 2, 5)))
    with pytest.raises(fpd.FPDDimensionError, match="noise implies 2 runs but n_runs implies 3"):
        fpd.simulate_output_feedback(clsys, np.zeros(6), 5, n_runs=3, noise=np.zeros((6, 2, 6)))
    with pytest.raises(fpd.FPDArgumentError, match="noise_cov is needed"):
        fpd.simulate_output_feedback(
            control.ss(clsys.A, clsys.B, clsys.C, clsys.D, dt=1), np.zeros(6), 5
        )
    with pytest.raises(fpd.FPDValueError, match="steps must be a positive integer, got 0"):
        fpd.simulate_output_feedback(clsys, np.zeros(6), 0)
    with pytest.raises(fpd.FPDArgumentError, match="steps must be a positive integer, got 2.0"):
        fpd.simulate_output_feedback(clsys, np.zeros(6), 2.0)
    with pytest.raises(fpd.FPDArgumentError, match="rng must be None, an int"):
        fpd.simulate_output_feedback(clsys, np.zeros(6), 5, rng="seed")


def test_the_old_module_path_gives_every_public_name():
    """fpd_control.output_feedback (the flat layout) is the output package now."""
    import importlib
    import sys as _sys

    _sys.modules.pop("fpd_control.output_feedback", None)
    with pytest.warns(DeprecationWarning, match="moved to fpd_control.output"):
        old = importlib.import_module("fpd_control.output_feedback")
    for name in fpd.output.__all__:
        assert getattr(old, name) is getattr(fpd, name, getattr(fpd.output, name))

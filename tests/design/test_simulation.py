"""Tests of fpd_control.design.simulation: the vectorised Monte-Carlo simulator.

Results are multi-trace ``control.TimeResponseData`` (one trace per run, time last); the
reference for every trajectory is ``control.forced_response`` on the same inputs.
"""

import control
import matplotlib
import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.numerics.kl import stationary_covariance

A = np.array([[1.2, 0.3, 0.0], [0.0, 0.8, 0.5], [0.1, 0.0, 1.05]])
B = np.array([[1.0, 0.0], [0.0, 0.0], [0.2, 1.0]])
SIGMA = np.diag([0.2, 0.1, 0.3])
GAMMA = np.array([[0.4, 0.1], [0.1, 0.3]])
NOISE = np.array([[0.05, 0.01, 0.0], [0.01, 0.08, 0.0], [0.0, 0.0, 0.02]])
X0 = np.array([1.0, -0.5, 0.25])
W = ["w[0]", "w[1]", "w[2]"]


@pytest.fixture(scope="module")
def loop():
    return fpd.create_fpd_iosystem(A, B, SIGMA, GAMMA, noise_cov=NOISE)


@pytest.fixture(scope="module")
def offset_loop():
    return fpd.create_fpd_iosystem(A, B, SIGMA, GAMMA, ideal_state=[0.5, 0.0, -0.2])


def _forced(res, clsys, x0, r):
    """control.forced_response of run r on the result's own time points and inputs."""
    return control.forced_response(clsys, res.time, res.inputs[:, r], X0=x0)


# --- the result is python-control's ----------------------------------------------------------


def test_result_is_a_time_response_with_one_trace_per_run(loop):
    """Issue 10 item 6: simulate returned its own SimulationResult whose .inputs were the
    controls with `steps` columns; now a TimeResponseData with python-control's meanings."""
    _, clsys = loop
    res = fpd.simulate(clsys, X0, 30, n_runs=4, rng=0)
    assert isinstance(res, control.TimeResponseData)
    assert res.ntraces == res.n_runs == 4
    assert res.states.shape == (3, 4, 31) and res.outputs.shape == (5, 4, 31)
    assert res.inputs.shape == (clsys.ninputs, 4, 31)
    assert res.input_labels == clsys.input_labels and res.output_labels == clsys.output_labels
    assert res.state_labels == clsys.state_labels
    np.testing.assert_array_equal(res.time, np.arange(31))
    assert res.outputs["u[1]"].shape == (4, 31)  # names index the signals
    np.testing.assert_array_equal(res.w, res.inputs[5:8])  # w[0..2] follow xd, ud
    np.testing.assert_array_equal(res.v, res.inputs[8:10])
    np.testing.assert_array_equal(res.inputs[:5], 0)  # xd, ud = 0 by default
    assert res.to_pandas is not None


def test_plot_works_with_many_runs(loop):
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, clsys = loop
    res = fpd.simulate(clsys, X0, 20, n_runs=40, rng=1)
    cplt = res.plot()
    assert cplt.axes.shape == (5, 1)  # one axes per output
    lines = cplt.axes[0, 0].get_lines()
    assert len(lines) == 40  # the runs overlaid
    np.testing.assert_array_equal(lines[7].get_ydata(), res.states[0, 7])
    assert cplt.axes[0, 0].get_legend() is None  # no 40-entry legend
    cplt2 = fpd.simulate(clsys, X0, 20, n_runs=2, rng=1).plot(plot_inputs=True)
    assert cplt2.axes.shape[0] == 5 + clsys.ninputs
    plt.close("all")


# --- agreement with python-control and between the two forms ---------------------------------


@pytest.mark.parametrize("which", ["loop", "offset_loop"])
def test_matches_forced_response_on_same_noise(which, request):
    """Pre-sampled noise: simulate and control.forced_response give the same trajectories."""
    _, clsys = request.getfixturevalue(which)
    steps, runs = 150, 4  # three blocks of 64 steps in the recursion
    res = fpd.simulate(clsys, X0, steps, n_runs=runs, rng=0)
    again = fpd.simulate(clsys, X0, steps, noise=(res.w, res.v))
    np.testing.assert_array_equal(again.states, res.states)
    for r in range(runs):
        fr = _forced(res, clsys, X0, r)
        # tolerance 1e-11 absolute on O(1) trajectories: both are the same recursion
        np.testing.assert_allclose(res.states[:, r], fr.states, rtol=0, atol=1e-11)
        np.testing.assert_allclose(res.outputs[:, r], fr.outputs, rtol=0, atol=1e-11)
        np.testing.assert_allclose(res.states[:, r], fr.outputs[:3], rtol=0, atol=1e-11)


@pytest.mark.parametrize("which", ["loop", "offset_loop"])
def test_closed_loop_and_plant_forms_agree(which, request):
    ctrl, clsys = request.getfixturevalue(which)
    res_a = fpd.simulate(clsys, X0, 25, n_runs=5, rng=1)
    plant = control.ss(A, B, np.eye(3), 0, dt=True)
    for system, c in [((A, B), ctrl), (plant, ctrl), ((A, B), ctrl.design)]:
        res_b = fpd.simulate(system, X0, 25, controller=c, noise=(res_a.w, res_a.v))
        np.testing.assert_allclose(res_b.states, res_a.states, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res_b.outputs, res_a.outputs, rtol=0, atol=1e-12)
        assert res_b.input_labels[:5] == W + ["v[0]", "v[1]"]


def test_general_closed_loop_with_more_noise_inputs():
    # inputs [w (2); v (3)], outputs [x (2); u (1)], like DistributedFPD.closed_loop()
    rng = np.random.default_rng(2)
    Acl = np.array([[0.5, 0.1], [-0.2, 0.3]])
    Bcl = np.hstack([np.eye(2), rng.standard_normal((2, 3))])
    Ccl = np.vstack([np.eye(2), rng.standard_normal((1, 2))])
    Dcl = np.vstack([np.zeros((2, 5)), np.hstack([np.zeros((1, 2)), rng.standard_normal((1, 3))])])
    sys = control.ss(Acl, Bcl, Ccl, Dcl, dt=0.1, inputs=["w[0]", "w[1]", "v[0]", "v[1]", "v[2]"])
    res = fpd.simulate(sys, [1.0, 2.0], 15, noise_cov=0.1 * np.eye(2), n_runs=2, rng=3)
    assert res.v.shape == (3, 2, 16) and res.outputs.shape == (3, 2, 16)
    np.testing.assert_allclose(res.time, 0.1 * np.arange(16), rtol=1e-14)
    fr = _forced(res, sys, [1.0, 2.0], 1)
    np.testing.assert_allclose(res.states[:, 1], fr.states, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.outputs[:, 1], fr.outputs, rtol=0, atol=1e-12)
    with pytest.raises(fpd.FPDArgumentError, match=r"no noise inputs \(labels 'w\[i\]'"):
        fpd.simulate(control.ss(Acl, Bcl, Ccl, Dcl, dt=0.1), [1.0, 2.0], 5, noise_cov=1.0)


def test_reference_and_disturbance_inputs_through_U():
    """xd, ud and plant disturbances are the deterministic inputs, given by U."""
    A2, B2 = np.array([[1.1, 0.2], [0.0, 0.9]]), np.array([[0.0], [1.0]])
    ctrl, clsys = fpd.create_fpd_iosystem(A2, B2, 1e-6, 0.5)
    xd, ud = np.array([1.0, -0.5]), np.array([-0.05])  # an equilibrium of the plant
    res = fpd.simulate(
        clsys,
        [0.0, 0.0],
        200,
        U=np.concatenate([xd, ud]),
        noise=(np.zeros((2, 201)), np.zeros((1, 201))),
    )
    np.testing.assert_allclose(res.states[:, 0, -1], xd, atol=1e-10)
    Ut = np.random.default_rng(4).standard_normal((3, 2, 11))  # per run and time
    res2 = fpd.simulate(clsys, [0.1, 0.2], 10, U=Ut, rng=5)
    fr = _forced(res2, clsys, [0.1, 0.2], 1)
    np.testing.assert_array_equal(res2.inputs[:3], Ut)
    np.testing.assert_allclose(res2.states[:, 1], fr.states, rtol=0, atol=1e-12)
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"U \(inputs \['xd\[0\]', 'xd\[1\]', "
        r"'ud\[0\]'\]\) must be \(3, n_runs, 11\)",
    ):
        fpd.simulate(clsys, [0.1, 0.2], 10, U=np.zeros((2, 11)))


def test_loop_with_an_estimator_simulates_plant_and_estimate():
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    plant = control.ss(A, B, C, 0, dt=True)
    Lo, _, _ = control.dlqe(A, np.eye(3), C, np.eye(3), np.eye(2))
    est = control.ss(
        A - Lo @ C,
        np.hstack([Lo, B]),
        np.eye(3),
        0,
        dt=True,
        inputs=plant.output_labels + plant.input_labels,
        outputs=[f"xhat[{i}]" for i in range(3)],
    )
    _, clsys = fpd.create_fpd_iosystem(plant, SIGMA, GAMMA, estimator=est)
    x0 = np.concatenate([X0, np.zeros(3)])  # plant, then estimate
    res = fpd.simulate(clsys, x0, 40, n_runs=3, rng=6)
    assert res.states.shape == (6, 3, 41) and res.w.shape == (3, 3, 41)
    fr = _forced(res, clsys, x0, 2)
    np.testing.assert_allclose(res.states[:, 2], fr.states, rtol=0, atol=1e-12)


def test_per_run_initial_states(loop):
    _, clsys = loop
    x0 = np.random.default_rng(4).standard_normal((3, 5))  # one column per run
    res = fpd.simulate(clsys, x0, 10, rng=5)  # n_runs taken from x0
    assert res.n_runs == 5
    np.testing.assert_array_equal(res.states[:, :, 0], x0)
    for r in range(5):
        fr = _forced(res, clsys, x0[:, r], r)
        np.testing.assert_allclose(res.states[:, r], fr.states, rtol=0, atol=1e-12)


# --- statistics ------------------------------------------------------------------------------


def test_stationary_covariance_matches_lyapunov(loop):
    # 20000 independent runs from x0 = 0; after 80 steps the transient is < rho^80 ~ 1e-20.
    # Each entry of the sample covariance lies within 5 standard errors
    # sqrt((P_ii P_jj + P_ij^2) / N) of the stationary covariance.
    ctrl, clsys = loop
    N = 20_000
    res = fpd.simulate(clsys, np.zeros(3), 80, n_runs=N, rng=6)
    Acl = A - B @ ctrl.gain
    assert np.max(np.abs(np.linalg.eigvals(Acl))) ** 80 < 1e-15
    P = stationary_covariance(Acl, B @ ctrl.cov @ B.T + NOISE)
    se = np.sqrt((np.outer(np.diag(P), np.diag(P)) + P**2) / N)
    assert np.all(np.abs(res.state_covariance(-1) - P) < 5 * se)
    # mean: within 5 standard errors sqrt(P_ii / N) of zero
    assert np.all(np.abs(res.mean_states()[:, -1]) < 5 * np.sqrt(np.diag(P) / N))


def test_mean_trajectory_follows_mean_dynamics(offset_loop):
    # E[x_k] = Acl^k x0 + sum_j Acl^j B k0; check at every step within 5 standard errors,
    # using the exact per-step covariance from the Lyapunov recursion.
    ctrl, clsys = offset_loop
    N, steps = 5000, 12
    res = fpd.simulate(clsys, X0, steps, n_runs=N, rng=7)
    Acl = A - B @ ctrl.gain
    W_ = B @ ctrl.cov @ B.T + SIGMA  # default noise_cov = Sigma
    mu, P = X0.copy(), np.zeros((3, 3))
    for k in range(steps + 1):
        se = np.sqrt(np.diag(P) / N)
        assert np.all(np.abs(res.mean_states()[:, k] - mu) <= 5 * se + 1e-12), k
        mu, P = Acl @ mu + B @ ctrl.offset, Acl @ P @ Acl.T + W_


# --- noise covariance defaults ---------------------------------------------------------------


def test_noise_cov_defaults(loop):
    ctrl, clsys = loop
    # the closed loop's attached noise_cov (NOISE, not Sigma) is the default
    r1 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8)
    r2 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8, noise_cov=NOISE)
    np.testing.assert_array_equal(r1.w, r2.w)
    r3 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8, noise_cov=SIGMA)
    assert not np.allclose(r3.w, r1.w)
    # form (b): the controller design's noise_cov (Sigma here: fpd_controller's default)
    r4 = fpd.simulate((A, B), X0, 5, controller=ctrl, n_runs=3, rng=8)
    np.testing.assert_array_equal(r4.w, r1.w)
    # w really is drawn with chol(noise_cov): standard normals (T, n, runs), scaled, then v
    rng = np.random.default_rng(8)
    z, zv = rng.standard_normal((6, 3, 3)), rng.standard_normal((6, 2, 3))
    np.testing.assert_allclose(r1.w, (np.linalg.cholesky(NOISE) @ z).transpose(1, 2, 0), rtol=1e-13)
    np.testing.assert_array_equal(r1.v, zv.transpose(1, 2, 0))
    # a diagonal noise_cov scales the same normals (the cheaper path, the same numbers)
    r7 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8, noise_cov=np.diag([0.05, 0.08, 0.02]))
    np.testing.assert_array_equal(
        r7.w, (np.sqrt([0.05, 0.08, 0.02])[:, None] * z).transpose(1, 2, 0)
    )
    # scalar and per-state variances mean s I and diag(v)
    r5 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8, noise_cov=[0.05, 0.08, 0.02])
    r6 = fpd.simulate(clsys, X0, 5, n_runs=3, rng=8, noise_cov=np.diag([0.05, 0.08, 0.02]))
    np.testing.assert_array_equal(r5.w, r6.w)


def test_missing_noise_cov_is_an_error(loop):
    _, clsys = loop
    bare = control.ss(clsys)  # a copy without the noise_cov attribute
    assert not hasattr(bare, "noise_cov")
    with pytest.raises(fpd.FPDArgumentError, match="noise_cov is needed"):
        fpd.simulate(bare, X0, 5)
    res = fpd.simulate(bare, X0, 5, noise_cov=NOISE, rng=0)
    assert res.states.shape == (3, 1, 6)


# --- seeding, progress, result object ---------------------------------------------------------


def test_seeding_reproduces(loop):
    _, clsys = loop
    a = fpd.simulate(clsys, X0, 20, n_runs=4, rng=9)
    b = fpd.simulate(clsys, X0, 20, n_runs=4, rng=9)
    c = fpd.simulate(clsys, X0, 20, n_runs=4, rng=np.random.default_rng(9))
    d = fpd.simulate(clsys, X0, 20, n_runs=4, rng=10)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.states, c.states)
    assert not np.allclose(a.states, d.states)


def test_progress_bar(loop, capsys):
    _, clsys = loop
    fpd.simulate(clsys, X0, 7, rng=0, progress=True)
    err = capsys.readouterr().err
    assert "simulate" in err and "7/7" in err
    fpd.simulate(clsys, X0, 7, rng=0)
    assert capsys.readouterr().err == ""


def test_result_helpers(loop):
    _, clsys = loop
    res = fpd.simulate(clsys, X0, 40, n_runs=50, rng=11)
    assert (res.n_runs, res.nstates, res.ninputs, res.noutputs) == (50, 3, clsys.ninputs, 5)
    assert res.mean_states().shape == (3, 41)
    np.testing.assert_allclose(res.mean_states(), res.states.mean(axis=1), rtol=1e-15)
    np.testing.assert_allclose(res.state_covariance(10), np.cov(res.states[:, :, 10]), rtol=1e-13)
    single = fpd.simulate(clsys, X0, 3, rng=0)
    assert single.states.shape == (3, 1, 4)  # traces even for one run
    with pytest.raises(fpd.FPDValueError, match="n_runs >= 2"):
        single.state_covariance()


def test_state_covariance_step(loop):
    _, clsys = loop
    res = fpd.simulate(clsys, X0, 10, n_runs=20, rng=3)
    np.testing.assert_array_equal(res.state_covariance(-11), res.state_covariance(0))
    np.testing.assert_array_equal(res.state_covariance(np.int64(-1)), res.state_covariance(10))
    for bad in (11, -12, 100):
        with pytest.raises(fpd.FPDDimensionError, match=rf"step must be in -11..10 .*got {bad}"):
            res.state_covariance(bad)
    for bad in ("a", 1.5, True, None, [1]):
        with pytest.raises(fpd.FPDArgumentError, match="step must be an integer time index"):
            res.state_covariance(bad)


def test_settling_step():
    A1, B1 = np.array([[0.5]]), np.array([[1.0]])
    _, clsys = fpd.create_fpd_iosystem(A1, B1, 1e-4, 1e-8)  # a nearly open loop
    res = fpd.simulate(clsys, [1.0], 5, noise=(np.zeros((1, 6)), np.zeros((1, 6))))
    # mean state 0.5**k times the (tiny) closed-loop shrinkage: inside 2 % from k = 6
    traj = res.states[0, 0]
    k = res.settling_step(0.1)
    assert abs(traj[k]) <= 0.1 < abs(traj[k - 1])
    assert res.settling_step(0.02) is None  # 0.5**5 = 0.03 > 0.02
    assert res.settling_step(0.02, reference=np.float64(2.0)) == 5  # band 0.04
    for bad in ("a", None, True, [0.1]):
        with pytest.raises(fpd.FPDArgumentError, match="tol must be a positive real number"):
            res.settling_step(bad)
        with pytest.raises(fpd.FPDArgumentError, match="reference must be a positive real"):
            res.settling_step(0.02, reference="a" if bad is None else bad)
    for bad in (-1, 0, 0.0, np.nan, np.inf):
        with pytest.raises(fpd.FPDValueError, match="tol must be a positive finite number"):
            res.settling_step(bad)
        with pytest.raises(fpd.FPDValueError, match="reference must be a positive finite"):
            res.settling_step(0.02, reference=bad)


# --- validation ------------------------------------------------------------------------------


def test_validation_errors(loop):
    ctrl, clsys = loop
    with pytest.raises(fpd.FPDDimensionError, match=r"x0 must be \(3,\) or \(3, n_runs\)"):
        fpd.simulate(clsys, np.zeros(2), 5)
    with pytest.raises(fpd.FPDDimensionError, match="x0 must be"):
        fpd.simulate(clsys, np.zeros((2, 2, 3)), 5)
    with pytest.raises(fpd.FPDDimensionError, match="x0 implies 4 runs but n_runs implies 3"):
        fpd.simulate(clsys, np.zeros((3, 4)), 5, n_runs=3)
    with pytest.raises(fpd.FPDValueError, match="x0 must be finite"):
        fpd.simulate(clsys, [0.0, np.inf, 0.0], 5)
    with pytest.raises(fpd.FPDArgumentError, match="x0 must be an array of real numbers"):
        fpd.simulate(clsys, ["1", "2", "3"], 5)  # strings are not parsed
    with pytest.raises(fpd.FPDArgumentError, match="x0 must be an array of real numbers"):
        fpd.simulate(clsys, None, 5)
    with pytest.raises(fpd.FPDArgumentError, match="x0 must be an array of real numbers"):
        fpd.simulate(clsys, [[1.0, 2.0, 3.0], [1.0]], 5)
    with pytest.raises(fpd.FPDValueError, match="x0 must be real"):
        fpd.simulate(clsys, [1j, 0.0, 0.0], 5)
    w, v = np.zeros((3, 2, 6)), np.zeros((2, 2, 6))
    with pytest.raises(fpd.FPDDimensionError, match=r"noise\[0\] \(w\) must be \(3, n_runs, 6\)"):
        fpd.simulate(clsys, X0, 5, noise=(np.zeros((3, 2, 5)), v))
    with pytest.raises(fpd.FPDDimensionError, match=r"noise\[1\] \(v\) must be"):
        fpd.simulate(clsys, X0, 5, noise=(w, np.zeros((3, 2, 6))))
    with pytest.raises(fpd.FPDDimensionError, match="implies 3 runs"):
        fpd.simulate(clsys, X0, 5, noise=(w, np.zeros((2, 3, 6))))
    with pytest.raises(fpd.FPDArgumentError, match="noise must be a pair"):
        fpd.simulate(clsys, X0, 5, noise=w)
    with pytest.raises(fpd.FPDValueError, match="noise.* must be finite"):
        fpd.simulate(clsys, X0, 5, noise=(w, np.full((2, 2, 6), np.nan)))
    with pytest.raises(fpd.FPDArgumentError, match=r"noise\[0\] \(w\) must be an array of real"):
        fpd.simulate(clsys, X0, 5, noise=(np.full((3, 2, 6), "0"), v))
    with pytest.raises(fpd.FPDValueError, match="noise_cov must be positive definite"):
        fpd.simulate(clsys, X0, 5, noise_cov=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(fpd.FPDValueError, match="noise_cov must be symmetric"):
        fpd.simulate(clsys, X0, 5, noise_cov=np.triu(np.ones((3, 3))))
    with pytest.raises(fpd.FPDDimensionError, match=r"noise_cov must be \(3, 3\)"):
        fpd.simulate(clsys, X0, 5, noise_cov=np.eye(2))
    with pytest.raises(fpd.FPDArgumentError, match="rng must be None, an int or"):
        fpd.simulate(clsys, X0, 5, rng="seed")
    for bad in (2.5, True, "3", None):
        with pytest.raises(fpd.FPDArgumentError, match="steps must be an integer"):
            fpd.simulate(clsys, X0, bad)
        with pytest.raises(fpd.FPDArgumentError, match="n_runs must be an integer"):
            fpd.simulate(clsys, X0, 3, n_runs=bad if bad is not None else "x")
    for bad in (0, -3):
        with pytest.raises(fpd.FPDValueError, match="steps must be >= 1"):
            fpd.simulate(clsys, X0, bad)
        with pytest.raises(fpd.FPDValueError, match="n_runs must be >= 1"):
            fpd.simulate(clsys, X0, 3, n_runs=bad)


def test_huge_requests_are_refused_against_the_memory_budget(loop):
    """U6: simulate(steps=10**12) raised numpy's raw MemoryError after trying to allocate."""
    _, clsys = loop
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"simulate\(steps=1000000000000, n_runs=1\).*"
        r"needs about .* bytes .* memory budget of 4 GiB",
    ) as info:
        fpd.simulate(clsys, X0, 10**12)
    assert isinstance(info.value, MemoryError) and info.value.limit == 4 * 2**30
    with pytest.raises(fpd.SizeLimitError, match="budget of 0.000977 GiB"):
        fpd.simulate(clsys, X0, 1000, n_runs=10, memory_limit=2**20)
    assert fpd.simulate(clsys, X0, 10, memory_limit=2**20).states.shape == (3, 1, 11)


def test_validation_errors_systems(loop):
    ctrl, clsys = loop
    finite = fpd.fpd_design(A, B, Sigma=SIGMA, Gamma=GAMMA, horizon=4)
    with pytest.raises(fpd.FPDArgumentError, match="design must be a stationary design"):
        fpd.simulate((A, B), X0, 5, controller=finite)
    with pytest.raises(fpd.FPDArgumentError, match="controller must be an FPDController"):
        fpd.simulate((A, B), X0, 5, controller=ctrl.gain)
    with pytest.raises(fpd.FPDArgumentError, match="system is an FPDController"):
        fpd.simulate(ctrl, X0, 5)
    with pytest.raises(fpd.FPDArgumentError, match="system must be a linear closed loop"):
        fpd.simulate((A, B), X0, 5)
    with pytest.raises(fpd.FPDArgumentError, match="discrete-time"):
        fpd.simulate(control.ss(A, np.eye(3), np.eye(3), 0, inputs=W), X0, 5, noise_cov=NOISE)
    with pytest.raises(fpd.FPDArgumentError, match="discrete-time"):
        fpd.simulate(control.ss(A, B, np.eye(3), 0), X0, 5, controller=ctrl)
    with pytest.raises(fpd.FPDDimensionError, match="but controller has gain"):
        fpd.simulate((A[:2, :2], B[:2]), X0[:2], 5, controller=ctrl)
    with pytest.raises(fpd.FPDArgumentError, match="system must be a control.StateSpace or"):
        fpd.simulate([A, B], X0, 5, controller=ctrl)
    with pytest.raises(fpd.FPDArgumentError, match="has dt = 0.5 but controller has dt = 2"):
        c2 = fpd.FPDController(ctrl.design, dt=2.0)
        fpd.simulate(control.ss(A, B, np.eye(3), 0, dt=0.5), X0, 5, controller=c2)
    plant = control.ss(A, B, np.eye(3), 0, dt=True)
    integ, _ = fpd.create_fpd_iosystem(plant, np.eye(4), GAMMA, integral_action=[[1, 0, 0]])
    with pytest.raises(fpd.FPDArgumentError, match="integrator states"):
        fpd.simulate(plant, X0, 5, controller=integ)


def test_benchmark_smoke(capsys):
    """benchmarks/bench_simulate.py runs and its two simulators agree (tiny size)."""
    import importlib.util
    import os

    path = os.path.join(
        os.path.dirname(__file__), os.pardir, os.pardir, "benchmarks", "bench_simulate.py"
    )
    spec = importlib.util.spec_from_file_location("bench_simulate", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    row = bench.main(["--n", "6", "--runs", "3", "--steps", "70", "--repeats", "1"])
    assert row["max |dx|"] < 1e-12 and row["runs"] == 3
    assert "peer/ours" in capsys.readouterr().out


def test_distributed_closed_loop_simulates():
    """DistributedFPD.closed_loop() labels its inputs w[i], v[j] and carries noise_cov."""
    A6 = fpd.cml_jacobian(6, 3.0, 0.33)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
    loop = fpd.DistributedFPD(A6, 1e-3, subs).fit().closed_loop()
    res = fpd.simulate(loop, np.full(6, 0.1), 70, n_runs=2, rng=3)
    assert res.w.shape == (6, 2, 71) and res.v.shape == (3, 2, 71)
    fr = _forced(res, loop, np.full(6, 0.1), 1)
    np.testing.assert_allclose(res.states[:, 1], fr.states, rtol=0, atol=1e-12)

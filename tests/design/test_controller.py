"""Tests of fpd_control.design.controller: FPDController, fpd_controller, create_fpd_iosystem."""

import copy
import re

import control
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

import fpd_control as fpd
from fpd_control.design.controller import OFFSET_INPUT

A2 = np.array([[1.1, 0.2], [0.0, 0.9]])
B2 = np.array([[0.0], [1.0]])
SIGMA2 = 0.1 * np.eye(2)
GAMMA2 = np.array([[0.5]])

# a 3-state, 2-input plant (unstable, so K matters)
A3 = np.array([[1.2, 0.3, 0.0], [0.0, 0.8, 0.5], [0.1, 0.0, 1.05]])
B3 = np.array([[1.0, 0.0], [0.0, 0.0], [0.2, 1.0]])
SIGMA3 = np.diag([0.2, 0.1, 0.3])
GAMMA3 = np.array([[0.4, 0.1], [0.1, 0.3]])


@pytest.fixture(scope="module")
def ctrl3():
    return fpd.fpd_controller(A3, B3, SIGMA3, GAMMA3)


@pytest.fixture(scope="module")
def plant3():
    return control.ss(
        A3,
        B3,
        np.eye(3),
        0,
        dt=0.5,
        inputs=["u[0]", "u[1]"],
        outputs=["x[0]", "x[1]", "x[2]"],
        name="plant",
    )


# --- structure ---------------------------------------------------------------------------------


def test_structure_and_attributes(ctrl3):
    d = fpd.fpd_design(A3, B3, Sigma=SIGMA3, Gamma=GAMMA3)
    assert isinstance(ctrl3, control.StateSpace)
    assert ctrl3.nstates == 0 and ctrl3.ninputs == 5 and ctrl3.noutputs == 2
    assert ctrl3.isdtime(strict=True) and ctrl3.dt is True
    assert ctrl3.input_labels == ["x[0]", "x[1]", "x[2]", "v[0]", "v[1]"]
    assert ctrl3.output_labels == ["u[0]", "u[1]"]
    np.testing.assert_array_equal(ctrl3.gain, d.K)
    np.testing.assert_array_equal(ctrl3.cov, d.controller_cov)
    np.testing.assert_array_equal(ctrl3.offset, np.zeros(2))
    assert ctrl3.design == d
    L = ctrl3.noise_gain
    np.testing.assert_array_equal(L, np.tril(L))  # lower triangular
    np.testing.assert_allclose(L @ L.T, ctrl3.cov, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(ctrl3.D, np.hstack([-d.K, L]))
    assert "FPDController(n=3, m=2" in repr(ctrl3)


def test_output_is_mean_plus_L_v(ctrl3):
    rng = np.random.default_rng(0)
    x, v = rng.standard_normal(3), rng.standard_normal(2)
    u = ctrl3.D @ np.concatenate([x, v])
    np.testing.assert_allclose(u, ctrl3.mean(x) + ctrl3.noise_gain @ v, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(ctrl3.mean(x), -ctrl3.gain @ x, rtol=1e-13)


def test_dt_from_plant_given_and_default(plant3):
    ctrl = fpd.fpd_controller(plant3, SIGMA3, GAMMA3)
    assert ctrl.dt == 0.5
    assert fpd.FPDController(ctrl.design, dt=2.0).dt == 2.0
    assert fpd.fpd_controller(A3, B3, SIGMA3, GAMMA3, dt=0.1).dt == 0.1
    assert fpd.FPDController(ctrl.design, name="c").name == "c"


def test_fpd_controller_forms_agree(plant3, ctrl3):
    c_sys = fpd.fpd_controller(plant3, SIGMA3, GAMMA3, method="scipy")
    np.testing.assert_allclose(c_sys.gain, ctrl3.gain, rtol=1e-8)
    K, _, _ = fpd.dfpd(A3, B3, SIGMA3, GAMMA3)
    np.testing.assert_allclose(ctrl3.gain, K, rtol=1e-12)


# --- the pdf: mean, sample, logpdf -----------------------------------------------------------


@pytest.mark.parametrize("batch", [(), (7,), (2, 4)])
def test_shapes_and_batching(ctrl3, batch):
    rng = np.random.default_rng(1)
    x = rng.standard_normal(batch + (3,))
    assert ctrl3.mean(x).shape == batch + (2,)
    assert ctrl3.draw(x, rng=2).shape == batch + (2,)
    u = rng.standard_normal(batch + (2,))
    lp = ctrl3.logpdf(u, x)
    if batch:
        assert isinstance(lp, np.ndarray) and lp.shape == batch
        # batched results equal the point-by-point ones
        flat_x, flat_u = x.reshape(-1, 3), u.reshape(-1, 2)
        np.testing.assert_allclose(
            ctrl3.mean(x).reshape(-1, 2), [ctrl3.mean(xi) for xi in flat_x], rtol=1e-13
        )
        pointwise = [ctrl3.logpdf(ui, xi) for ui, xi in zip(flat_u, flat_x, strict=True)]
        np.testing.assert_allclose(lp.reshape(-1), pointwise, rtol=1e-13)
    else:
        assert isinstance(lp, float)


def test_logpdf_broadcasts_u_against_x(ctrl3):
    x = np.array([0.3, -0.1, 0.2])
    u = np.random.default_rng(3).standard_normal((5, 2))
    lp = ctrl3.logpdf(u, x)
    assert lp.shape == (5,)
    np.testing.assert_allclose(lp, [ctrl3.logpdf(ui, x) for ui in u], rtol=1e-13)


def test_logpdf_matches_scipy(ctrl3):
    rng = np.random.default_rng(4)
    x = rng.standard_normal((50, 3))
    u = ctrl3.draw(x, rng=5)
    ref = [
        scipy.stats.multivariate_normal(ctrl3.mean(xi), ctrl3.cov).logpdf(ui)
        for ui, xi in zip(u, x, strict=True)
    ]
    np.testing.assert_allclose(ctrl3.logpdf(u, x), ref, rtol=1e-10)


def test_sample_statistics_match_design(ctrl3):
    # N = 40000 draws at one state. Mean: each coordinate within 4 standard errors
    # sqrt(G_ii / N). Covariance: each entry within 4 standard errors
    # sqrt((G_ii G_jj + G_ij^2) / N) of the sample covariance.
    N = 40_000
    x = np.array([0.5, -1.0, 2.0])
    u = ctrl3.draw(np.broadcast_to(x, (N, 3)), rng=6)
    G = ctrl3.cov
    se_mean = np.sqrt(np.diag(G) / N)
    assert np.all(np.abs(u.mean(axis=0) - ctrl3.mean(x)) < 4 * se_mean)
    se_cov = np.sqrt((np.outer(np.diag(G), np.diag(G)) + G**2) / N)
    assert np.all(np.abs(np.cov(u, rowvar=False) - G) < 4 * se_cov)


def test_sample_seeding(ctrl3):
    x = np.zeros((10, 3))
    np.testing.assert_array_equal(ctrl3.draw(x, rng=7), ctrl3.draw(x, rng=7))
    assert not np.array_equal(ctrl3.draw(x, rng=7), ctrl3.draw(x, rng=8))
    g1, g2 = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(ctrl3.draw(x, rng=g1), ctrl3.draw(x, rng=g2))


def test_scalar_state_for_one_state_plant():
    ctrl = fpd.fpd_controller(np.array([[1.2]]), np.array([[1.0]]), 1.0, 1.0)
    assert ctrl.mean(0.5).shape == (1,)
    assert isinstance(ctrl.logpdf(0.1, 0.5), float)


# --- python-control interoperability ---------------------------------------------------------


def test_forced_response_of_controller(ctrl3):
    rng = np.random.default_rng(10)
    T = np.arange(20)
    X, V = rng.standard_normal((3, 20)), rng.standard_normal((2, 20))
    resp = control.forced_response(ctrl3, T, np.vstack([X, V]))
    expected = ctrl3.mean(X.T).T + ctrl3.noise_gain @ V
    np.testing.assert_allclose(resp.outputs, expected, rtol=1e-12, atol=1e-14)


def test_feedback_gives_mean_closed_loop(ctrl3):
    # plant with outputs [x; 0]: the controller's v inputs stay open as external inputs
    plant = control.ss(A3, B3, np.vstack([np.eye(3), np.zeros((2, 3))]), 0, dt=True)
    cl = control.feedback(ctrl3, plant, sign=1)  # sign=1: -K is already inside D
    np.testing.assert_allclose(cl.A, A3 - B3 @ ctrl3.gain, rtol=1e-12, atol=1e-14)
    # the v columns of the closed loop's B are B L
    np.testing.assert_allclose(cl.B[:, 3:], B3 @ ctrl3.noise_gain, rtol=1e-12, atol=1e-14)
    assert type(cl) is control.StateSpace
    np.testing.assert_allclose(
        np.sort_complex(cl.poles()), np.sort_complex(ctrl3.design.E), rtol=1e-9, atol=1e-12
    )


def test_interconnect_equals_create_fpd_iosystem(ctrl3):
    plant = control.ss(
        A3,
        np.hstack([np.eye(3), B3]),
        np.eye(3),
        0,
        dt=True,
        inputs=["w[0]", "w[1]", "w[2]", "u[0]", "u[1]"],
        outputs=["x[0]", "x[1]", "x[2]"],
        name="plant",
    )
    ic = control.interconnect(
        [plant, ctrl3],
        inplist=["w[0]", "w[1]", "w[2]", "v[0]", "v[1]"],
        outlist=["x[0]", "x[1]", "x[2]", "u[0]", "u[1]"],
    )
    _, clsys = fpd.create_fpd_iosystem(A3, B3, SIGMA3, GAMMA3)
    noise = [clsys.input_labels.index(s) for s in ["w[0]", "w[1]", "w[2]", "v[0]", "v[1]"]]
    np.testing.assert_allclose(ic.A, clsys.A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ic.C, clsys.C, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ic.B, clsys.B[:, noise], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ic.D, clsys.D[:, noise], rtol=1e-12, atol=1e-14)


def test_copy_and_construction_from_matrices_is_refused(ctrl3):
    """Issue 10 item 5: FPDController(A, B, C, D) silently returned a plain StateSpace with
    C = Sigma, D = Gamma; now it is an error pointing to fpd_controller."""
    for c in (copy.deepcopy(ctrl3), ctrl3.copy(), fpd.FPDController(ctrl3)):
        assert isinstance(c, fpd.FPDController)
        np.testing.assert_array_equal(c.D, ctrl3.D)
        np.testing.assert_array_equal(c.gain, ctrl3.gain)
    for args in [
        (A3, B3, SIGMA3, GAMMA3),
        (ctrl3.A, ctrl3.B, ctrl3.C, ctrl3.D, True),
        (control.ss(A3, B3, np.eye(3), 0, True),),
    ]:
        with pytest.raises(
            fpd.FPDArgumentError,
            match=r"design must be an FPDDesign.*"
            r"fpd_controller\(sys, Sigma, Gamma\).*control.ss",
        ):
            fpd.FPDController(*args)
    with pytest.raises(fpd.FPDArgumentError, match="at most 3 positional"):
        fpd.FPDController(ctrl3.design, 1.0, "c", "extra")
    # block-diagram algebra returns plain systems with the right matrices
    neg = -ctrl3
    assert type(neg) is control.StateSpace
    np.testing.assert_array_equal(neg.D, -ctrl3.D)
    np.testing.assert_array_equal((2 * ctrl3).D, 2 * ctrl3.D)


def test_sample_keeps_its_python_control_meaning():
    """Issue 10 item 5: ctrl.sample(x, rng) shadowed StateSpace.sample(Ts); with n = 1,
    ctrl.sample(0.1) silently returned a random draw. Now sample is python-control's (which
    refuses a discrete system) and the draw is ctrl.draw."""
    ctrl = fpd.fpd_controller(np.array([[1.2]]), np.array([[1.0]]), 1.0, 1.0)
    with pytest.raises(ValueError) as own:  # python-control's own error, in its own words
        control.ss(1.2, 1.0, 1.0, 0.0, dt=True).sample(0.1)
    refusal = re.escape(str(own.value))
    with pytest.raises(ValueError, match=refusal):
        ctrl.sample(0.1)
    with pytest.raises(ValueError, match=refusal) as info:
        control.StateSpace.sample(ctrl, 0.1)
    assert not isinstance(info.value, fpd.FPDError)
    with pytest.raises(fpd.FPDArgumentError, match=r"draw random controls with ctrl.draw"):
        ctrl.sample(np.zeros((3, 1)), rng=0)
    assert ctrl.draw(0.1, rng=0).shape == (1,)


# --- create_fpd_iosystem ---------------------------------------------------------------------


def test_create_fpd_iosystem_closed_loop(plant3):
    ctrl, clsys = fpd.create_fpd_iosystem(plant3, SIGMA3, GAMMA3, name="ctrl")
    K, L = ctrl.gain, ctrl.noise_gain
    assert isinstance(ctrl, fpd.FPDController)
    assert ctrl.name == "ctrl" and clsys.name == "plant_ctrl"
    assert clsys.dt == 0.5 and ctrl.dt == 0.5
    xd, ud = ["xd[0]", "xd[1]", "xd[2]"], ["ud[0]", "ud[1]"]
    assert ctrl.input_labels == xd + ud + ["x[0]", "x[1]", "x[2]", "v[0]", "v[1]"]
    assert ctrl.output_labels == ["u[0]", "u[1]"]
    assert clsys.input_labels == xd + ud + ["w[0]", "w[1]", "w[2]", "v[0]", "v[1]"]
    assert clsys.output_labels == ["x[0]", "x[1]", "x[2]", "u[0]", "u[1]"]
    assert clsys.state_labels == plant3.state_labels
    np.testing.assert_allclose(clsys.A, A3 - B3 @ K, rtol=1e-14)
    # x' = (A - BK) x + BK xd + B ud + w + B L v;  u = -K x + K xd + ud + L v
    np.testing.assert_allclose(
        clsys.B, np.hstack([B3 @ K, B3, np.eye(3), B3 @ L]), rtol=1e-14, atol=1e-15
    )
    np.testing.assert_allclose(clsys.C, np.vstack([np.eye(3), -K]), rtol=1e-14)
    np.testing.assert_allclose(
        clsys.D[3:], np.hstack([K, np.eye(2), np.zeros((2, 3)), L]), rtol=1e-14
    )
    np.testing.assert_array_equal(clsys.D[:3], 0)
    np.testing.assert_array_equal(clsys.noise_cov, SIGMA3)  # default noise_cov = Sigma


def test_default_named_plant_closes_the_loop_by_name():
    """Issue 10 item 4: controller inputs were called x[i], so interconnect with a
    default-named plant (outputs y[i]) silently built an open loop."""
    plant = control.ss(A3, B3, np.eye(3), 0, dt=True)  # outputs y[i], inputs u[j]
    assert plant.output_labels == ["y[0]", "y[1]", "y[2]"]
    ctrl, _ = fpd.create_fpd_iosystem(plant, SIGMA3, GAMMA3)
    assert ctrl.input_labels[5:8] == plant.output_labels
    assert ctrl.output_labels == plant.input_labels
    ext = ctrl.input_labels[:5] + ["v[0]", "v[1]"]
    loop = control.interconnect([plant, ctrl], inplist=ext, outlist=plant.output_labels)
    want = np.sort_complex(np.linalg.eigvals(A3 - B3 @ ctrl.gain))
    np.testing.assert_allclose(np.sort_complex(loop.poles()), want, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(want)) < 1 < np.max(np.abs(np.linalg.eigvals(A3)))  # closed, stable


def test_trajectory_generation_tracks_xd_ud():
    """u = ud - K (x - xd) + L v: with the noise off and an equilibrium (xd, ud) of the plant
    the closed loop converges to xd."""
    A, B = np.array([[1.1, 0.2], [0.0, 0.9]]), np.array([[0.0], [1.0]])
    ctrl, clsys = fpd.create_fpd_iosystem(A, B, 0.1, 0.5)
    xd = np.array([1.0, -0.5])  # (I - A) xd = [0, -0.05] is in range(B)
    ud = np.linalg.lstsq(B, xd - A @ xd, rcond=None)[0]  # A xd + B ud = xd
    np.testing.assert_allclose(A @ xd + B @ ud, xd, atol=1e-12)
    T = np.arange(200)
    U = np.zeros((clsys.ninputs, T.size))
    U[:2], U[2] = xd[:, None], ud[0]
    resp = control.forced_response(clsys, T, U, X0=[0.0, 0.0])
    np.testing.assert_allclose(resp.states[:, -1], xd, atol=1e-10)
    np.testing.assert_allclose(resp.outputs[2, -1], ud[0], atol=1e-10)


def test_design_and_gain_forms_agree_with_the_one_shot_form(plant3):
    d = fpd.fpd_design(plant3, SIGMA3, GAMMA3)
    c1, l1 = fpd.create_fpd_iosystem(plant3, SIGMA3, GAMMA3)
    c2, l2 = fpd.create_fpd_iosystem(plant3, d)
    c3, l3 = fpd.create_fpd_iosystem(
        plant3, gain=d.K, controller_cov=d.controller_cov, noise_cov=SIGMA3
    )
    assert c2.design == d and c3.design is None
    for c, loop in ((c2, l2), (c3, l3)):
        np.testing.assert_array_equal(c.D, c1.D)
        for M in "ABCD":
            np.testing.assert_array_equal(getattr(loop, M), getattr(l1, M))
        assert loop.input_labels == l1.input_labels
    np.testing.assert_array_equal(l3.noise_cov, SIGMA3)
    _, l4 = fpd.create_fpd_iosystem(plant3, gain=d.K, controller_cov=d.controller_cov)
    assert l4.noise_cov is None  # no design: simulate then needs noise_cov=
    with pytest.raises(fpd.GainShapeError, match=r"gain must be \(2, 3\)") as info:
        fpd.create_fpd_iosystem(plant3, gain=d.K.T, controller_cov=d.controller_cov)
    assert isinstance(info.value, control.ControlArgument)  # python-control's class
    with pytest.raises(fpd.FPDArgumentError, match="gain and controller_cov go together"):
        fpd.create_fpd_iosystem(plant3, gain=d.K)
    other = fpd.fpd_design(2 * A3, B3, SIGMA3, GAMMA3)
    with pytest.raises(fpd.FPDDimensionError, match="is not a design of sys"):
        fpd.create_fpd_iosystem(plant3, other)


def test_plant_labels_control_indices_and_disturbance_inputs():
    # a plant with a disturbance input d between the two control inputs
    Bfull = np.hstack([B3[:, :1], np.ones((3, 1)), B3[:, 1:]])
    plant = control.ss(
        A3,
        Bfull,
        np.eye(3),
        0,
        dt=True,
        inputs=["F", "d", "tau"],
        outputs=["p", "q", "r"],
        states=["sp", "sq", "sr"],
        name="cart",
    )
    ctrl, clsys = fpd.create_fpd_iosystem(
        plant,
        SIGMA3,
        GAMMA3,
        control_indices=["F", "tau"],
        xd_labels="ref[{i}]",
        ud_labels=["F0", "tau0"],
    )
    np.testing.assert_allclose(ctrl.gain, fpd.dfpd(A3, B3, SIGMA3, GAMMA3)[0], rtol=1e-12)
    assert ctrl.output_labels == ["F", "tau"]
    assert ctrl.input_labels[:8] == ["ref[0]", "ref[1]", "ref[2]", "F0", "tau0", "p", "q", "r"]
    assert clsys.input_labels[-1] == "d" and clsys.output_labels == ["p", "q", "r", "F", "tau"]
    assert clsys.state_labels == ["sp", "sq", "sr"]
    np.testing.assert_allclose(clsys.B[:, -1], 1.0)  # d still drives the plant
    np.testing.assert_allclose(clsys.A, A3 - B3 @ ctrl.gain, rtol=1e-13)
    # state_indices picks the outputs carrying the state, in order
    perm = control.ss(A3, B3, np.eye(3)[[2, 0, 1]], 0, dt=True)  # outputs are (x2, x0, x1)
    with pytest.raises(fpd.FPDArgumentError, match="system output must include the full state"):
        fpd.create_fpd_iosystem(perm, SIGMA3, GAMMA3)
    ctrl_p, cl_p = fpd.create_fpd_iosystem(perm, SIGMA3, GAMMA3, state_indices=[1, 2, 0])
    assert ctrl_p.input_labels[5:8] == ["y[1]", "y[2]", "y[0]"]
    np.testing.assert_allclose(cl_p.A, A3 - B3 @ ctrl_p.gain, rtol=1e-13)


def test_outputs_not_the_state_need_an_estimator():
    """Issue 10 item 4: C != I was silently ignored; it is refused unless an estimator is
    given, and with one the loop has the separation-principle poles."""
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    plant = control.ss(A3, B3, C, 0, dt=True)
    with pytest.raises(
        fpd.FPDArgumentError, match="system output must include the full state.*estimator="
    ) as info:
        fpd.create_fpd_iosystem(plant, SIGMA3, GAMMA3)
    assert isinstance(info.value, control.ControlArgument)
    scaled = control.ss(A3, B3, np.diag([1.0, 2.0, 1.0]), 0, dt=True)  # 3 outputs, not x
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"the outputs \['y\[0\]', 'y\[1\]', "
        r"'y\[2\]'\] are not the states",
    ):
        fpd.create_fpd_iosystem(scaled, SIGMA3, GAMMA3)
    feedthrough = control.ss(A3, B3, np.eye(3), np.ones((3, 2)), dt=True)  # D != 0
    with pytest.raises(fpd.FPDArgumentError, match="are not the states"):
        fpd.create_fpd_iosystem(feedthrough, SIGMA3, GAMMA3)
    # a linear observer x^' = A x^ + B u + Lo (y - C x^), outputs the estimate
    Lo, _, _ = control.dlqe(A3, np.eye(3), C, np.eye(3), np.eye(2))
    est = control.ss(
        A3 - Lo @ C,
        np.hstack([Lo, B3]),
        np.eye(3),
        0,
        dt=True,
        inputs=plant.output_labels + plant.input_labels,
        outputs=[f"xhat[{i}]" for i in range(3)],
        name="est",
    )
    ctrl, clsys = fpd.create_fpd_iosystem(plant, SIGMA3, GAMMA3, estimator=est)
    assert ctrl.input_labels[5:8] == est.output_labels
    assert isinstance(clsys, control.StateSpace) and clsys.nstates == 6
    want = np.concatenate([np.linalg.eigvals(A3 - B3 @ ctrl.gain), np.linalg.eigvals(A3 - Lo @ C)])
    np.testing.assert_allclose(
        np.sort_complex(clsys.poles()), np.sort_complex(want), rtol=1e-8, atol=1e-10
    )
    with pytest.raises(fpd.FPDArgumentError, match="estimator output must include the full"):
        fpd.create_fpd_iosystem(plant, SIGMA3, GAMMA3, estimator=est[:2, :])
    # python-control's own estimator (a NonlinearIOSystem) gives an interconnected system
    kf = control.create_estimator_iosystem(plant, np.eye(2), np.eye(2))
    _, cl_kf = fpd.create_fpd_iosystem(plant, SIGMA3, GAMMA3, estimator=kf)
    assert isinstance(cl_kf, control.InterconnectedSystem) and "w[0]" in cl_kf.input_labels


def test_integral_action_controller_and_loop_equal_python_controls():
    """With integral action, the controller and the closed loop equal
    control.create_statefbk_iosystem's for the same gain, plus the FPD noise columns
    (python-control's own hand-built matrices: test_pycontrol_compat.py)."""
    rng = np.random.default_rng(11)
    A, B = 0.9 * np.linalg.qr(rng.standard_normal((4, 4)))[0], rng.standard_normal((4, 2))
    plant = control.ss(A, B, np.eye(4), 0, dt=True)
    C_int = np.eye(2, 4)
    ctrl, clsys = fpd.create_fpd_iosystem(plant, np.eye(6), np.eye(2), integral_action=C_int)
    K = ctrl.gain
    ref_ctrl, ref_cl = control.create_statefbk_iosystem(plant, K, integral_action=C_int)
    np.testing.assert_array_equal(ctrl.A, ref_ctrl.A)
    np.testing.assert_allclose(ctrl.B[:, :10], ref_ctrl.B, rtol=1e-14)
    np.testing.assert_allclose(ctrl.C, ref_ctrl.C, rtol=1e-14)
    np.testing.assert_allclose(ctrl.D[:, :10], ref_ctrl.D, rtol=1e-14)
    np.testing.assert_allclose(ctrl.D[:, 10:], ctrl.noise_gain)
    np.testing.assert_array_equal(ctrl.B[:, 10:], 0)
    assert ctrl.nstates == 2 and ctrl.state_labels == ["z[0]", "z[1]"]
    np.testing.assert_allclose(clsys.A, ref_cl.A, rtol=1e-12, atol=1e-14)
    ref_in = [clsys.input_labels.index(s) for s in ref_cl.input_labels]
    np.testing.assert_allclose(clsys.B[:, ref_in], ref_cl.B, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        np.sort_complex(clsys.poles()),
        np.sort_complex(np.linalg.eigvals(ctrl.design.A - ctrl.design.B @ K)),
        rtol=1e-9,
        atol=1e-12,
    )
    with pytest.raises(fpd.GainShapeError, match=r"integral_action must be \(k, 4\)"):
        fpd.create_fpd_iosystem(plant, np.eye(6), np.eye(2), integral_action=np.eye(2, 3))
    with pytest.raises(fpd.FPDArgumentError, match="integral_action differs from the design"):
        fpd.create_fpd_iosystem(plant, ctrl.design, integral_action=np.eye(1, 4))


def test_create_fpd_iosystem_noise_cov_option():
    Sn = 0.05 * np.eye(2)
    _, clsys = fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, noise_cov=Sn)
    np.testing.assert_array_equal(clsys.noise_cov, Sn)


def test_unsupported_options_say_so(plant3):
    for kw in (
        dict(feedfwd_pattern="refgain"),
        dict(controller_type="nonlinear"),
        dict(gainsched_indices=[0]),
        dict(params={"a": 1}),
        dict(feedfwd_gain=1),
    ):
        with pytest.raises(fpd.FPDArgumentError):
            fpd.create_fpd_iosystem(plant3, SIGMA3, GAMMA3, **kw)
    with pytest.raises(fpd.FPDArgumentError, match="gain scheduling"):
        fpd.create_fpd_iosystem(plant3, gain=([np.ones((2, 3))], [0]), controller_cov=GAMMA3)
    with pytest.warns(FutureWarning, match="ctrl_name"):
        ctrl, _ = fpd.create_fpd_iosystem(plant3, SIGMA3, GAMMA3, ctrl_name="old")
    assert ctrl.name == "old"


def test_names_and_keywords_raise_project_errors(plant3):
    """U6: name=3 and unknown keywords raised raw TypeErrors."""
    d = fpd.fpd_design(plant3, SIGMA3, GAMMA3)
    for call in (
        lambda: fpd.FPDController(d, name=3),
        lambda: fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, name=5),
        lambda: fpd.fpd_controller(A2, B2, SIGMA2, GAMMA2, name=1.5),
    ):
        with pytest.raises(fpd.FPDArgumentError, match="name must be None or a str"):
            call()
    for call in (
        lambda: fpd.fpd_controller(A2, B2, SIGMA2, GAMMA2, foo=1),
        lambda: fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, foo=1),
        lambda: fpd.dfpd(A2, B2, SIGMA2, GAMMA2, integrator=None),
    ):
        with pytest.raises(fpd.FPDArgumentError, match="unrecognized keyword.*(foo|integrator)"):
            call()


# --- the offset k0 ---------------------------------------------------------------------------


def test_offset_is_a_constant_input_never_dropped():
    ctrl, clsys = fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, ideal_state=[0.5, 0.0])
    k0 = ctrl.offset
    assert np.all(k0 != 0) and ctrl.offset_input
    assert ctrl.input_labels[-1] == OFFSET_INPUT and clsys.input_labels[-1] == OFFSET_INPUT
    np.testing.assert_array_equal(ctrl.D[:, -1], k0)
    x, v = np.array([0.2, -0.4]), np.array([0.7])
    u = ctrl.D @ np.concatenate([np.zeros(3), x, v, [1.0]])  # xd = 0, ud = 0
    np.testing.assert_allclose(u, ctrl.mean(x) + ctrl.noise_gain @ v, rtol=1e-13)
    np.testing.assert_allclose(ctrl.mean(x), -ctrl.gain @ x + k0, rtol=1e-13)
    # the closed loop's constant column is B k0
    np.testing.assert_allclose(clsys.B[:, -1], B2 @ k0, rtol=1e-14)
    np.testing.assert_allclose(clsys.D[2:, -1], k0, rtol=1e-14)
    # forced_response without the constant row is an error, not a silent omission
    with pytest.raises(ValueError):
        control.forced_response(ctrl, np.arange(3), np.zeros((5, 3)))


def test_offset_input_option():
    d0 = fpd.fpd_design(A2, B2, Sigma=SIGMA2, Gamma=GAMMA2)
    c = fpd.FPDController(d0, offset_input=True)
    assert c.input_labels[-1] == OFFSET_INPUT and c.ninputs == 4
    np.testing.assert_array_equal(c.D[:, -1], 0)
    d1 = fpd.fpd_design(A2, B2, Sigma=SIGMA2, Gamma=GAMMA2, ideal_input=[0.3])
    with pytest.raises(fpd.FPDArgumentError, match="offset_input=False is impossible"):
        fpd.FPDController(d1, offset_input=False)
    with pytest.raises(fpd.FPDArgumentError, match="offset_input must be"):
        fpd.FPDController(d0, offset_input="yes")


# --- errors ----------------------------------------------------------------------------------


def test_errors_design_argument():
    with pytest.raises(fpd.FPDArgumentError, match="design must be an FPDDesign"):
        fpd.FPDController({"K": 1})
    finite = fpd.fpd_design(A2, B2, Sigma=SIGMA2, Gamma=GAMMA2, horizon=5)
    with pytest.raises(fpd.FPDArgumentError, match="design must be a stationary design"):
        fpd.FPDController(finite)
    with pytest.raises(fpd.FPDArgumentError, match="stationary"):
        fpd.fpd_controller(A2, B2, SIGMA2, GAMMA2, horizon=3)
    d = fpd.fpd_design(A2, B2, Sigma=SIGMA2, Gamma=GAMMA2)
    for bad in (0, -1.0, "1", np.inf, False):
        with pytest.raises(fpd.FPDArgumentError, match="dt must be a positive sampling time"):
            fpd.FPDController(d, dt=bad)


def test_errors_shapes_and_values(ctrl3):
    with pytest.raises(fpd.FPDDimensionError, match=r"x must have shape \(3,\) or \(\.\.\., 3\)"):
        ctrl3.mean(np.zeros(2))
    with pytest.raises(fpd.FPDDimensionError, match="x must have shape"):
        ctrl3.draw(np.zeros((4, 2)), rng=0)
    with pytest.raises(fpd.FPDDimensionError, match="x must have shape"):
        ctrl3.mean(1.0)
    with pytest.raises(fpd.FPDDimensionError, match=r"u must have shape \(2,\)"):
        ctrl3.logpdf(np.zeros(3), np.zeros(3))
    with pytest.raises(fpd.FPDDimensionError, match="do not broadcast"):
        ctrl3.logpdf(np.zeros((4, 2)), np.zeros((3, 3)))
    with pytest.raises(fpd.FPDValueError, match="x must be finite"):
        ctrl3.mean([0.0, np.nan, 1.0])
    with pytest.raises(fpd.FPDArgumentError, match="x must be an array of real numbers"):
        ctrl3.mean(["a", "b", "c"])
    with pytest.raises(fpd.FPDArgumentError, match="rng must be None, an int or"):
        ctrl3.draw(np.zeros(3), rng="seed")
    with pytest.raises(fpd.FPDArgumentError, match="rng must be"):
        ctrl3.draw(np.zeros(3), rng=1.5)


# --- property: output = mean + L v for random designs ----------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 4), m=st.integers(1, 3))
def test_output_equals_pdf_for_random_designs(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    S = rng.standard_normal((n, n))
    G = rng.standard_normal((m, m))
    Sigma, Gamma = S @ S.T + 0.1 * np.eye(n), G @ G.T + 0.1 * np.eye(m)
    try:
        ctrl = fpd.fpd_controller(A, B, Sigma, Gamma)
    except fpd.NotStabilizableError:  # a random B may miss an unstable mode
        return
    x, v = rng.standard_normal((6, n)), rng.standard_normal((6, m))
    u = np.concatenate([x, v], axis=1) @ ctrl.D.T
    np.testing.assert_allclose(u, ctrl.mean(x) + v @ ctrl.noise_gain.T, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        ctrl.noise_gain @ ctrl.noise_gain.T,
        ctrl.cov,
        rtol=1e-9,
        atol=1e-12 * np.abs(ctrl.cov).max(),
    )

"""Tests of fpd_control.controller: FPDController, fpd_controller, create_fpd_iosystem."""

import copy

import control
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

import fpd_control as fpd
from fpd_control.controller import OFFSET_INPUT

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
    return control.ss(A3, B3, np.eye(3), 0, dt=0.5, inputs=["u[0]", "u[1]"],
                      outputs=["x[0]", "x[1]", "x[2]"], name="plant")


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
    np.testing.assert_array_equal(L, np.tril(L))             # lower triangular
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
    assert ctrl3.sample(x, rng=2).shape == batch + (2,)
    u = rng.standard_normal(batch + (2,))
    lp = ctrl3.logpdf(u, x)
    if batch:
        assert isinstance(lp, np.ndarray) and lp.shape == batch
        # batched results equal the point-by-point ones
        flat_x, flat_u = x.reshape(-1, 3), u.reshape(-1, 2)
        np.testing.assert_allclose(ctrl3.mean(x).reshape(-1, 2),
                                   [ctrl3.mean(xi) for xi in flat_x], rtol=1e-13)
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
    u = ctrl3.sample(x, rng=5)
    ref = [scipy.stats.multivariate_normal(ctrl3.mean(xi), ctrl3.cov).logpdf(ui)
           for ui, xi in zip(u, x, strict=True)]
    np.testing.assert_allclose(ctrl3.logpdf(u, x), ref, rtol=1e-10)


def test_sample_statistics_match_design(ctrl3):
    # N = 40000 draws at one state. Mean: each coordinate within 4 standard errors
    # sqrt(G_ii / N). Covariance: each entry within 4 standard errors
    # sqrt((G_ii G_jj + G_ij^2) / N) of the sample covariance.
    N = 40_000
    x = np.array([0.5, -1.0, 2.0])
    u = ctrl3.sample(np.broadcast_to(x, (N, 3)), rng=6)
    G = ctrl3.cov
    se_mean = np.sqrt(np.diag(G) / N)
    assert np.all(np.abs(u.mean(axis=0) - ctrl3.mean(x)) < 4 * se_mean)
    se_cov = np.sqrt((np.outer(np.diag(G), np.diag(G)) + G**2) / N)
    assert np.all(np.abs(np.cov(u, rowvar=False) - G) < 4 * se_cov)


def test_sample_seeding(ctrl3):
    x = np.zeros((10, 3))
    np.testing.assert_array_equal(ctrl3.sample(x, rng=7), ctrl3.sample(x, rng=7))
    assert not np.array_equal(ctrl3.sample(x, rng=7), ctrl3.sample(x, rng=8))
    g1, g2 = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(ctrl3.sample(x, rng=g1), ctrl3.sample(x, rng=g2))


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
    cl = control.feedback(ctrl3, plant, sign=1)     # sign=1: -K is already inside D
    np.testing.assert_allclose(cl.A, A3 - B3 @ ctrl3.gain, rtol=1e-12, atol=1e-14)
    # the v columns of the closed loop's B are B L
    np.testing.assert_allclose(cl.B[:, 3:], B3 @ ctrl3.noise_gain, rtol=1e-12, atol=1e-14)
    assert type(cl) is control.StateSpace
    np.testing.assert_allclose(np.sort_complex(cl.poles()), np.sort_complex(ctrl3.design.E),
                               rtol=1e-9, atol=1e-12)


def test_interconnect_equals_create_fpd_iosystem(ctrl3):
    plant = control.ss(A3, np.hstack([np.eye(3), B3]), np.eye(3), 0, dt=True,
                       inputs=["w[0]", "w[1]", "w[2]", "u[0]", "u[1]"],
                       outputs=["x[0]", "x[1]", "x[2]"], name="plant")
    ic = control.interconnect(
        [plant, ctrl3], inplist=["w[0]", "w[1]", "w[2]", "v[0]", "v[1]"],
        outlist=["x[0]", "x[1]", "x[2]", "u[0]", "u[1]"])
    _, clsys = fpd.create_fpd_iosystem(A3, B3, SIGMA3, GAMMA3)
    for M in "ABCD":
        np.testing.assert_allclose(getattr(ic, M), getattr(clsys, M), rtol=1e-12, atol=1e-14,
                                   err_msg=M)


def test_copy_and_type_reconstruction(ctrl3):
    for c in (copy.deepcopy(ctrl3), ctrl3.copy(), fpd.FPDController(ctrl3)):
        assert isinstance(c, fpd.FPDController)
        np.testing.assert_array_equal(c.D, ctrl3.D)
        np.testing.assert_array_equal(c.gain, ctrl3.gain)
    # python-control code that rebuilds a system through type(sys) gets a plain StateSpace
    plain = type(ctrl3)(ctrl3.A, ctrl3.B, ctrl3.C, ctrl3.D, ctrl3.dt)
    assert type(plain) is control.StateSpace
    np.testing.assert_array_equal(plain.D, ctrl3.D)
    assert type(fpd.FPDController(control.ss(plain))) is control.StateSpace
    # block-diagram algebra returns plain systems with the right matrices
    neg = -ctrl3
    assert type(neg) is control.StateSpace
    np.testing.assert_array_equal(neg.D, -ctrl3.D)
    np.testing.assert_array_equal((2 * ctrl3).D, 2 * ctrl3.D)


# --- create_fpd_iosystem ---------------------------------------------------------------------

def test_create_fpd_iosystem_closed_loop(plant3):
    ctrl, clsys = fpd.create_fpd_iosystem(plant3, SIGMA3, GAMMA3, name="cl")
    K, L = ctrl.gain, ctrl.noise_gain
    assert isinstance(ctrl, fpd.FPDController)
    assert clsys.name == "cl" and clsys.dt == 0.5 and ctrl.dt == 0.5
    assert clsys.input_labels == ["w[0]", "w[1]", "w[2]", "v[0]", "v[1]"]
    assert clsys.output_labels == ["x[0]", "x[1]", "x[2]", "u[0]", "u[1]"]
    np.testing.assert_allclose(clsys.A, A3 - B3 @ K, rtol=1e-14)
    np.testing.assert_allclose(clsys.B, np.hstack([np.eye(3), B3 @ L]), rtol=1e-14)
    np.testing.assert_allclose(clsys.C, np.vstack([np.eye(3), -K]), rtol=1e-14)
    np.testing.assert_allclose(clsys.D[3:, 3:], L, rtol=1e-14)
    np.testing.assert_array_equal(clsys.D[:3], 0)
    np.testing.assert_array_equal(clsys.noise_cov, SIGMA3)      # default noise_cov = Sigma


def test_create_fpd_iosystem_noise_cov_option():
    Sn = 0.05 * np.eye(2)
    _, clsys = fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, noise_cov=Sn)
    np.testing.assert_array_equal(clsys.noise_cov, Sn)


# --- the offset k0 ---------------------------------------------------------------------------

def test_offset_is_a_constant_input_never_dropped():
    ctrl, clsys = fpd.create_fpd_iosystem(A2, B2, SIGMA2, GAMMA2, ideal_state=[0.5, 0.0])
    k0 = ctrl.offset
    assert np.all(k0 != 0) and ctrl.offset_input
    assert ctrl.input_labels[-1] == OFFSET_INPUT and clsys.input_labels[-1] == OFFSET_INPUT
    np.testing.assert_array_equal(ctrl.D[:, -1], k0)
    x, v = np.array([0.2, -0.4]), np.array([0.7])
    u = ctrl.D @ np.concatenate([x, v, [1.0]])
    np.testing.assert_allclose(u, ctrl.mean(x) + ctrl.noise_gain @ v, rtol=1e-13)
    np.testing.assert_allclose(ctrl.mean(x), -ctrl.gain @ x + k0, rtol=1e-13)
    # the closed loop's constant column is B k0
    np.testing.assert_allclose(clsys.B[:, -1], B2 @ k0, rtol=1e-14)
    np.testing.assert_allclose(clsys.D[2:, -1], k0, rtol=1e-14)
    # forced_response without the constant row is an error, not a silent omission
    with pytest.raises(ValueError):
        control.forced_response(ctrl, np.arange(3), np.zeros((3, 3)))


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
        ctrl3.sample(np.zeros((4, 2)), rng=0)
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
        ctrl3.sample(np.zeros(3), rng="seed")
    with pytest.raises(fpd.FPDArgumentError, match="rng must be"):
        ctrl3.sample(np.zeros(3), rng=1.5)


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
    except fpd.NotStabilizableError:   # a random B may miss an unstable mode
        return
    x, v = rng.standard_normal((6, n)), rng.standard_normal((6, m))
    u = np.concatenate([x, v], axis=1) @ ctrl.D.T
    np.testing.assert_allclose(u, ctrl.mean(x) + v @ ctrl.noise_gain.T, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ctrl.noise_gain @ ctrl.noise_gain.T, ctrl.cov,
                               rtol=1e-9, atol=1e-12 * np.abs(ctrl.cov).max())

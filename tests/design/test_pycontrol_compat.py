"""python-control's own dlqr/dare/create_statefbk_iosystem tests, ported to FPD.

Each test below is a case of python-control 0.10.2's test suite (``control/tests/``:
``statefbk_test.py``, ``mateqn_test.py``, ``kwargs_test.py``, ``stochsys_test.py``,
``optimal_test.py``), named after it, with the call translated: ``dlqr(sys, Q, R)`` becomes
``fpd.dfpd(sys, inv(Q), inv(R))``, a cross weight ``N`` becomes
``fpd.ideal_from_lqr(Q, R, N)`` and ``ideal_gain=``, ``create_statefbk_iosystem(sys, K)``
becomes ``fpd.create_fpd_iosystem(sys, gain=K, controller_cov=...)`` (or a design). The
expectations are python-control's: the same numbers, and errors of the same
python-control class (``ControlArgument``, ``ControlDimension``, ``TypeError``,
``NotImplementedError``); the messages are ours (they name the argument and what was
passed), so ``match=`` checks our wording.

Where FPD cannot mean what python-control does, the test is a *documented difference*: its
name starts with ``test_difference_`` and its docstring gives the reason; it asserts what FPD
does instead. Random systems come from seeded generators, not python-control's ``rss``/
``drss`` (which use the global numpy RNG).
"""

import control
import numpy as np
import pytest
import scipy.linalg
from numpy.linalg import inv, solve
from numpy.testing import assert_array_almost_equal, assert_array_less
from strategies import random_schur_stable, random_stabilizable

import fpd_control as fpd

METHODS = [None, "slycot", "scipy"]


def sym_inv(M):
    X = inv(np.atleast_2d(np.asarray(M, dtype=float)))
    return (X + X.T) / 2


def rss(rng, n, p, m, dt=True, full_state=False):
    """A random stabilisable discrete system (python-control's rss/drss use the global RNG)."""
    A, B = random_stabilizable(rng, n, m)
    C = np.eye(n) if full_state else rng.standard_normal((p, n))
    return control.ss(A, B, C, 0, dt=dt)


# =============================================================================================
# statefbk_test.py


def check_DLQR(K, S, poles, Q, R):
    S_expected = Q
    K_expected = 0
    poles_expected = -np.squeeze(np.asarray(K_expected))
    np.testing.assert_array_almost_equal(S, S_expected)
    np.testing.assert_array_almost_equal(K, K_expected)
    np.testing.assert_array_almost_equal(poles, poles_expected)


@pytest.mark.parametrize("method", METHODS)
def test_DLQR_3args(method):
    dsys = control.ss(0.0, 1.0, 1.0, 0.0, 0.1)
    Q, R = (np.array([[X]]) for X in [10.0, 2.0])
    K, S, poles = fpd.dfpd(dsys, sym_inv(Q), sym_inv(R), method=method)
    check_DLQR(K, S, poles, Q, R)


def test_DLQR_4args():
    A, B, Q, R = (np.array([[X]]) for X in [0.0, 1.0, 10.0, 2.0])
    K, S, poles = fpd.dfpd(A, B, sym_inv(Q), sym_inv(R))
    check_DLQR(K, S, poles, Q, R)
    K, S, poles = fpd.dfpd(A, B, Sigma=0.1, Gamma=0.5)  # keywords, scalars
    check_DLQR(K, S, poles, Q, R)


def test_lqr_badmethod():
    A, B, Q, R = 0, 1, 10, 2
    with pytest.raises(
        control.ControlArgument,
        match="method must be one of None, 'slycot', 'scipy'; got 'nosuchmethod'",
    ):
        fpd.dfpd(A, B, 1 / Q, 1 / R, method="nosuchmethod")


@pytest.mark.skipif(
    control.slycot_check(), reason="only meaningful without slycot (as in python-control)"
)
def test_lqr_slycot_not_installed():  # pragma: no cover
    with pytest.raises(control.ControlSlycot, match="Can't find slycot"):
        fpd.dfpd(0, 1, 0.1, 0.5, method="slycot")


def test_difference_DLQR_warning():
    """FPD difference (python-control's testDLQR_warning, an xfail there): when
    [Q N; N' R] is not positive semi-definite python-control means to warn and solves anyway;
    FPD has no ideal pdf for such weights (Q - N R^-1 N' is indefinite), so
    ideal_from_lqr refuses them with an error that says why."""
    A = np.array([[-2, 3, 1], [-1, 0, 0], [0, 1, 0]])
    B = np.array([[-1, 0, 0]]).T
    Q, R, N = np.eye(3), np.eye(1), np.array([[1, 1, 2]]).T
    assert any(np.linalg.eigvals(np.block([[Q, N], [N.T, R]])) < 0)
    with pytest.raises(
        fpd.FPDValueError, match="no FPD ideal has these LQR weights.*proper ideal state pdf"
    ):
        Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R, N)
    assert A.shape == (3, 3) and B.shape == (3, 1)


def test_lqr_call_format():
    rng = np.random.default_rng(1)
    sys = control.ss(
        rng.standard_normal((2, 2)),
        rng.standard_normal((2, 2)),
        rng.standard_normal((3, 2)),
        0,
        dt=None,
    )  # rss(2, 3, 2), dt=None
    Q = np.eye(sys.nstates)
    R = np.eye(sys.ninputs)
    N = np.zeros((sys.nstates, sys.ninputs))

    # Standard calling format
    Kref, Sref, Eref = fpd.dfpd(sys.A, sys.B, inv(Q), inv(R))
    K0, S0, E0 = control.dlqr(sys.A, sys.B, Q, R)
    np.testing.assert_array_almost_equal(Kref, K0)
    np.testing.assert_array_almost_equal(Sref, S0)

    # Call with system instead of matrices
    K, S, E = fpd.dfpd(sys, inv(Q), inv(R))
    np.testing.assert_array_almost_equal(Kref, K)
    np.testing.assert_array_almost_equal(Sref, S)
    np.testing.assert_array_almost_equal(Eref, E)

    # Pass a cross-weighting matrix
    Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R, N)
    K, S, E = fpd.dfpd(sys, Sigma, Gamma, ideal_gain=F)
    np.testing.assert_array_almost_equal(Kref, K)
    np.testing.assert_array_almost_equal(Sref, S)
    np.testing.assert_array_almost_equal(Eref, E)

    # Inconsistent system dimensions
    with pytest.raises(control.ControlDimension, match=r"B must be \(2, \?\), got \(3, 2\)"):
        fpd.dfpd(sys.A, sys.C, inv(Q), inv(R))

    # Incorrect covariance matrix dimensions
    with pytest.raises(control.ControlDimension, match="Sigma must be square"):
        fpd.dfpd(sys.A, sys.B, sys.C, inv(R))

    # Too few input arguments
    with pytest.raises(control.ControlArgument, match="needs Sigma and Gamma"):
        fpd.dfpd(sys.A, sys.B)

    # First argument is the wrong type (use SISO for non-slycot tests)
    sys_tf = control.tf([1.0], [1.0, 0.5], None)
    with pytest.raises(control.ControlArgument, match="sys must be a control.StateSpace"):
        fpd.dfpd(sys_tf, inv(Q), inv(R))


def test_difference_lqr_call_format_fifth_argument():
    """FPD difference (the 5-argument dlqr(A, B, Q, R, N) of test_lqr_call_format): FPD has
    no cross weight; it is an ideal controller mean -F x (ideal_gain=, from
    ideal_from_lqr). A fifth positional argument is refused with that advice (a
    ControlArgument) rather than read as N."""
    A, B = np.eye(2), np.eye(2)
    with pytest.raises(control.ControlArgument, match="no cross weight N.*ideal_from_lqr"):
        fpd.dfpd(A, B, np.eye(2), np.eye(2), np.zeros((2, 2)))


def test_dare():
    """statefbk_test.test_dare, stabilising feedback (the anti-stabilising case: below)."""
    A = np.diag([0.5, 2])
    B = np.identity(2)
    Q = np.identity(2)
    R = np.identity(2)
    K, X, L = fpd.dfpd(A, B, inv(Q), inv(R))
    assert np.all(np.abs(L) - 1 < 0)


def test_difference_dare_antistabilizing():
    """FPD difference (statefbk_test.test_dare with stabilizing=False): the optimal FPD
    controller is the stabilising solution; an anti-stabilising one is no FPD design, so
    dfpd has no such option (an unrecognized keyword, python-control's TypeError)."""
    with pytest.raises(TypeError, match="unrecognized keyword.*stabilizing"):
        fpd.dfpd(np.diag([0.5, 2]), np.eye(2), np.eye(2), np.eye(2), stabilizing=False)


def test_lqr_discrete():
    """Calling dfpd with a continuous-time system is an error (as dlqr)."""
    rng = np.random.default_rng(2)
    csys = control.ss(
        -np.eye(2) + 0.1 * rng.standard_normal((2, 2)), rng.standard_normal((2, 1)), np.eye(2), 0
    )
    dsys = rss(rng, 2, 1, 1)
    Q, R = np.eye(2), np.eye(1)
    K_dlqr, S_dlqr, E_dlqr = control.dlqr(dsys, Q, R)
    K, S, E = fpd.dfpd(dsys, inv(Q), inv(R))
    np.testing.assert_almost_equal(K, K_dlqr)
    np.testing.assert_almost_equal(S, S_dlqr)
    np.testing.assert_almost_equal(np.sort_complex(E), np.sort_complex(E_dlqr))
    with pytest.raises(control.ControlArgument, match="sys must be a discrete-time system"):
        fpd.dfpd(csys, inv(Q), inv(R))


@pytest.mark.parametrize(
    "nstates, noutputs, ninputs, nintegrators",
    [
        (2, 0, 1, 0),
        (2, 1, 1, 0),
        (4, 0, 2, 0),
        (4, 3, 2, 0),
        (2, 0, 1, 1),
        (4, 0, 2, 2),
        (4, 3, 2, 2),
    ],
)
def test_statefbk_iosys(nstates, ninputs, noutputs, nintegrators):
    """statefbk_test.test_statefbk_iosys (linear controllers; 'nonlinear'/'iosystem' are a
    difference below): the closed loop has python-control's matrices on the xd, ud inputs,
    and the FPD noise inputs w (into the plant state) and v (through L) besides."""
    rng = np.random.default_rng(10 * nstates + noutputs + nintegrators)
    if noutputs == 0:
        sys = rss(rng, nstates, nstates, ninputs, full_state=True)
        est = None
    else:
        sys = rss(rng, nstates, noutputs, ninputs)
        L, _, _ = control.dlqe(sys.A, sys.B, sys.C, np.eye(ninputs), np.eye(noutputs))
        est = control.ss(
            sys.A - L @ sys.C,
            np.hstack([L, sys.B]),
            np.eye(nstates),
            0,
            dt=True,
            inputs=sys.output_labels + sys.input_labels,
            outputs=[f"xhat[{i}]" for i in range(nstates)],
        )
    C_int = np.eye(nintegrators, nstates) if nintegrators else None
    K = rng.standard_normal((ninputs, nstates + nintegrators))
    G = np.diag(rng.uniform(0.5, 1.5, ninputs))
    ctrl, clsys = fpd.create_fpd_iosystem(
        sys, gain=K, controller_cov=G, integral_action=C_int, estimator=est, name="linear"
    )
    ref_ctrl, ref_cl = control.create_statefbk_iosystem(
        sys,
        K,
        integral_action=np.zeros((0, nstates)) if C_int is None else C_int,
        estimator=est,
        name="linear",
    )
    assert ctrl.name == "linear"
    ref_in = [clsys.input_labels.index(s) for s in ref_cl.input_labels]
    np.testing.assert_array_almost_equal(clsys.A, ref_cl.A)
    np.testing.assert_array_almost_equal(clsys.B[:, ref_in], ref_cl.B)
    np.testing.assert_array_almost_equal(clsys.C, ref_cl.C)
    np.testing.assert_array_almost_equal(clsys.D[:, ref_in], ref_cl.D)
    # the noise inputs: w adds to the plant state, v enters through L = chol(G)
    w = [clsys.input_labels.index(f"w[{i}]") for i in range(nstates)]
    v = [clsys.input_labels.index(f"v[{j}]") for j in range(ninputs)]
    np.testing.assert_array_almost_equal(clsys.B[:nstates, w], np.eye(nstates))
    np.testing.assert_array_almost_equal(clsys.D[-ninputs:, v], np.linalg.cholesky(G))


def test_difference_statefbk_iosys_nonlinear_types():
    """FPD difference (test_statefbk_iosys with controller_type 'nonlinear'/'iosystem'):
    the FPD controller is linear; those types are refused as not implemented (a
    ControlArgument and a NotImplementedError)."""
    sys = rss(np.random.default_rng(3), 2, 2, 1, full_state=True)
    for ctype in ("nonlinear", "iosystem"):
        with pytest.raises(NotImplementedError, match=f"controller_type='{ctype}'") as info:
            fpd.create_fpd_iosystem(
                sys, gain=np.ones((1, 2)), controller_cov=1.0, controller_type=ctype
            )
        assert isinstance(info.value, control.ControlArgument)


def test_statefbk_iosys_unused():
    rng = np.random.default_rng(4)
    sys = rss(rng, 2, 1, 1)
    # Create a system with extra input
    aug = control.ss(
        sys.A,
        np.hstack([sys.B, rng.standard_normal((2, 1))]),
        sys.C,
        0,
        dt=True,
        inputs=[sys.input_labels[0], "d"],
        outputs=sys.output_labels,
    )
    est = control.create_estimator_iosystem(sys, np.eye(sys.ninputs), np.eye(sys.noutputs))
    Sigma, Gamma = np.eye(sys.nstates), np.eye(sys.ninputs)
    ctrl0, clsys0 = fpd.create_fpd_iosystem(sys, Sigma, Gamma, estimator=est)
    clsys0_lin = clsys0.linearize(0, 0)
    ctrl1, clsys1 = fpd.create_fpd_iosystem(aug, Sigma, Gamma, estimator=est, control_indices=[0])
    clsys1_lin = clsys1.linearize(0, 0)
    assert aug.input_labels[1] not in clsys0.input_labels
    assert aug.input_labels[1] in clsys1.input_labels
    np.testing.assert_allclose(clsys0_lin.A, clsys1_lin.A)

    # Switch around which input we use
    aug = control.ss(
        sys.A,
        np.hstack([rng.standard_normal((2, 1)), sys.B]),
        sys.C,
        0,
        dt=True,
        inputs=["d", sys.input_labels[0]],
        outputs=sys.output_labels,
    )
    ctrl2, clsys2 = fpd.create_fpd_iosystem(aug, Sigma, Gamma, estimator=est, control_indices=[1])
    clsys2_lin = clsys2.linearize(0, 0)
    assert aug.input_labels[0] in clsys2.input_labels
    np.testing.assert_allclose(clsys0_lin.A, clsys2_lin.A)


def test_lqr_integral_discrete():
    rng = np.random.default_rng(5)
    sys = rss(rng, 4, 4, 2, full_state=True)  # drss(4, 4, 2), C reset to I
    C_int = np.eye(2, 4)
    nintegrators = C_int.shape[0]

    # Generate a controller with integral action
    K, _, _ = fpd.dfpd(
        sys, np.eye(sys.nstates + nintegrators), np.eye(sys.ninputs), integral_action=C_int
    )
    K_ref, _, _ = control.dlqr(
        sys, np.eye(sys.nstates + nintegrators), np.eye(sys.ninputs), integral_action=C_int
    )
    np.testing.assert_array_almost_equal(K, K_ref)
    Kp, _Ki = K[:, : sys.nstates], K[:, sys.nstates :]

    # Create an I/O system for the controller (the design made with the same C_int)
    design = fpd.fpd_design(sys, np.eye(6), np.eye(2), integral_action=C_int)
    ctrl, clsys = fpd.create_fpd_iosystem(sys, design, integral_action=C_int)

    # Construct the state space matrices by hand (plus the noise column L v)
    A_ctrl = np.eye(nintegrators)
    B_ctrl = np.block([[-C_int, np.zeros((nintegrators, sys.ninputs)), C_int]])
    C_ctrl = -K[:, sys.nstates :]
    D_ctrl = np.block([[Kp, np.eye(nintegrators), -Kp]])

    assert control.isdtime(clsys)
    np.testing.assert_array_almost_equal(ctrl.A, A_ctrl)
    np.testing.assert_array_almost_equal(ctrl.B[:, :10], B_ctrl)
    np.testing.assert_array_almost_equal(ctrl.C, C_ctrl)
    np.testing.assert_array_almost_equal(ctrl.D[:, :10], D_ctrl)
    np.testing.assert_array_almost_equal(ctrl.D[:, 10:], ctrl.noise_gain)


def test_lqr_errors():
    sys = rss(np.random.default_rng(6), 4, 4, 2, full_state=True)
    with pytest.raises(control.ControlArgument, match="integral_action must be a 2-D array"):
        fpd.dfpd(sys, np.eye(sys.nstates), np.eye(sys.ninputs), integral_action="invalid argument")
    with pytest.raises(control.ControlArgument, match=r"integral_action must be \(k, 4\)"):
        C_int = np.eye(2, 3)
        fpd.dfpd(sys, np.eye(sys.nstates), np.eye(sys.ninputs), integral_action=C_int)
    with pytest.raises(TypeError, match="unrecognized keyword"):
        fpd.dfpd(sys, np.eye(sys.nstates), np.eye(sys.ninputs), integrator=None)


def test_statefbk_errors():
    rng = np.random.default_rng(7)
    sys = rss(rng, 4, 4, 2)
    K, _, _ = fpd.dfpd(sys, np.eye(sys.nstates), np.eye(sys.ninputs))

    # python-control warns "cannot verify system output"; FPD refuses (see the difference
    # test below)
    with pytest.raises(control.ControlArgument, match="system output must include the full state"):
        fpd.create_fpd_iosystem(sys, gain=K, controller_cov=np.eye(2))

    sys.C = np.eye(sys.nstates)  # reset the system output

    with pytest.raises(control.ControlArgument, match="sys must be a control.StateSpace"):
        sys_tf = control.tf([1], [1, 1], True)
        fpd.create_fpd_iosystem(sys_tf, gain=K, controller_cov=np.eye(2))

    with pytest.raises(control.ControlArgument, match="estimator output must include the full"):
        est = control.ss(np.zeros((3, 3)), np.zeros((3, 6)), np.eye(3), 0, dt=True)
        fpd.create_fpd_iosystem(sys, gain=K, controller_cov=np.eye(2), estimator=est)

    with pytest.raises(control.ControlArgument, match="system output must include the full state"):
        sys_nf = rss(rng, 4, 3, 2)
        fpd.create_fpd_iosystem(sys_nf, gain=K, controller_cov=np.eye(2))

    with pytest.raises(control.ControlArgument, match="gain must be a 2-D array"):
        fpd.create_fpd_iosystem(sys, gain="bad argument", controller_cov=np.eye(2))

    with pytest.raises(TypeError, match="unrecognized keyword"):
        fpd.create_fpd_iosystem(sys, gain=K, controller_cov=np.eye(2), typo="nonlinear")

    with pytest.raises(control.ControlArgument, match="controller_type must be one of"):
        fpd.create_fpd_iosystem(sys, gain=K, controller_cov=np.eye(2), controller_type=1)

    # Errors involving integral action
    C_int = np.eye(2, 4)
    K_int, _, _ = fpd.dfpd(
        sys, np.eye(sys.nstates + C_int.shape[0]), np.eye(sys.ninputs), integral_action=C_int
    )

    with pytest.raises(control.ControlArgument, match="integral_action must be a 2-D array"):
        fpd.create_fpd_iosystem(
            sys, gain=K_int, controller_cov=np.eye(2), integral_action="bad argument"
        )

    with pytest.raises(control.ControlArgument, match=r"gain must be \(2, 6\)"):
        fpd.create_fpd_iosystem(sys, gain=K, controller_cov=np.eye(2), integral_action=C_int)


def test_difference_statefbk_unverifiable_output():
    """FPD difference (test_statefbk_errors' first case): python-control only warns
    "cannot verify system output is system state" for C != I and builds a loop that feeds
    back the outputs as if they were the state; FPD refuses it (ControlArgument) unless an
    estimator is given, because the design assumes the state is measured. python-control's
    deprecated keyword `type` is not accepted (an unrecognized keyword)."""
    rng = np.random.default_rng(8)
    sys = rss(rng, 3, 3, 1)
    with pytest.raises(control.ControlArgument, match="estimator="):
        fpd.create_fpd_iosystem(sys, np.eye(3), 1.0)
    sys.C = np.eye(3)
    with pytest.raises(TypeError, match="unrecognized keyword.*type"):
        fpd.create_fpd_iosystem(sys, gain=np.ones((1, 3)), controller_cov=1.0, type="nonlinear")


def test_difference_gain_scheduling():
    """FPD difference (test_gainsched_unicycle, _1d, _default_indices, _errors): one FPD
    design is one linear gain; a tuple (gains, points) and the gainsched_* options are
    refused as not implemented (ControlArgument and NotImplementedError)."""
    sys = control.ss([[0.5, 0.1], [0, 0.4]], [[0], [1]], np.eye(2), 0, dt=True)
    K, _, _ = fpd.dfpd(sys, np.eye(2), np.eye(1))
    with pytest.raises(NotImplementedError, match="gain scheduling"):
        fpd.create_fpd_iosystem(sys, gain=([K, K], [0, 1]), controller_cov=1.0)
    with pytest.raises(NotImplementedError, match="gainsched_indices"):
        fpd.create_fpd_iosystem(sys, np.eye(2), 1.0, gainsched_indices=[0])


def test_difference_refgain_pattern():
    """FPD difference (test_refgain_pattern, test_create_statefbk_errors): only the
    trajectory-generation pattern (xd, ud inputs) is implemented; 'refgain',
    feedfwd_gain and unknown patterns raise NotImplementedError (python-control's class for
    an unknown pattern), which is also a ControlArgument."""
    sys = control.ss([[0.5, 0.1], [0, 0.4]], [[0], [1]], np.eye(2), 0, dt=True)
    with pytest.raises(NotImplementedError, match="refgain"):
        fpd.create_fpd_iosystem(sys, np.eye(2), 1.0, feedfwd_pattern="refgain")
    with pytest.raises(NotImplementedError, match="unknown pattern"):
        fpd.create_fpd_iosystem(sys, np.eye(2), 1.0, feedfwd_pattern="mypattern")
    with pytest.raises(control.ControlArgument, match="feedfwd_gain"):
        fpd.create_fpd_iosystem(sys, np.eye(2), 1.0, feedfwd_gain=1)


def test_difference_create_statefbk_params():
    """FPD difference (test_create_statefbk_params): the linear FPD controller has no
    parameters, so params= is refused."""
    sys = control.ss([[0.5, 0.1], [0, 0.4]], [[0], [1]], np.eye(2), 0, dt=True)
    with pytest.raises(NotImplementedError, match="params"):
        fpd.create_fpd_iosystem(sys, np.eye(2), 1.0, params={"a": 2})


# =============================================================================================
# mateqn_test.py (the dare cases)


def _dare_residual_and_stability(A, B, Q, R, X, G):
    Gref = solve(B.T @ X @ B + R, B.T @ X @ A)
    assert_array_almost_equal(Gref, G)
    assert_array_almost_equal(X, A.T @ X @ A - A.T @ X @ B @ Gref + Q)
    lam = np.linalg.eigvals(A - B @ G)
    assert_array_less(abs(lam), 1.0)


def test_dare_with_positive_definite_weights():
    """mateqn_test.test_dare with its weights made positive definite (see the difference
    below for the originals): same residual and stability checks."""
    A = np.array([[-0.6, 0], [-0.1, -0.4]])
    Q = np.array([[2, 1], [1, 1]])
    B = np.array([[2, 1], [0, 1]])
    R = np.array([[1, 0], [0, 1]])
    G, X, L = fpd.dfpd(A, B, sym_inv(Q), sym_inv(R))
    _dare_residual_and_stability(A, B, Q, R, X, G)

    A = np.array([[1, 0], [-1, 1]])
    Q = np.array([[2, 1], [1, 1]])
    B = np.array([[1], [0]])
    R = 2
    G, X, L = fpd.dfpd(A, B, sym_inv(Q), 1 / R)
    _dare_residual_and_stability(A, B, Q, np.array([[R]]), X, G)


@pytest.mark.parametrize("Q", [np.array([[2, 1], [1, 0]]), np.array([[0, 1], [1, 1]])])
def test_difference_dare_indefinite_weights(Q):
    """FPD difference (mateqn_test.test_dare, test_dare_compare): their state weights
    [[2, 1], [1, 0]] and [[0, 1], [1, 1]] are indefinite. A DARE with them can still have a
    stabilising solution, but no Gaussian ideal pdf has an indefinite precision, so FPD has
    no design for them: ideal_from_lqr says so, and inv(Q) as Sigma is refused as not
    positive definite."""
    with pytest.raises(fpd.FPDValueError, match="Q must be positive definite.*proper ideal"):
        fpd.ideal_from_lqr(Q, np.eye(2))
    with pytest.raises(fpd.FPDValueError, match="Sigma must be positive definite"):
        fpd.dfpd(np.array([[-0.6, 0], [-0.1, -0.4]]), np.eye(2), inv(Q), np.eye(2))


def test_dare_compare_methods():
    """mateqn_test.test_dare_compare with a positive definite Q: slycot and scipy agree."""
    A = np.array([[-0.6, 0], [-0.1, -0.4]])
    Q = np.array([[2, 1], [1, 1]])
    B = np.array([[2, 1], [0, 1]])
    R = np.array([[1, 0], [0, 1]])
    G_scipy, X_scipy, L_scipy = fpd.dfpd(A, B, inv(Q), inv(R), method="scipy")
    G_slycot, X_slycot, L_slycot = fpd.dfpd(A, B, inv(Q), inv(R), method="slycot")
    np.testing.assert_almost_equal(X_scipy, X_slycot)
    np.testing.assert_almost_equal(np.sort_complex(L_scipy), np.sort_complex(L_slycot))
    np.testing.assert_almost_equal(G_scipy, G_slycot)


def test_dare_descriptor_form_by_transformation():
    """mateqn_test.test_dare_g/test_dare_g2 without their cross weight (see the difference
    below): a descriptor system E x' = A x + B u with invertible E is the plant
    (E^-1 A, E^-1 B); its generalised DARE solution is X = E^-T P E^-1 with P from dfpd,
    and the gain is the same. The checks are theirs."""
    A = np.array([[-0.6, 0], [-0.1, -0.4]])
    Q = np.array([[2, 1], [1, 3]])
    B = np.array([[1, 5], [2, 4]])
    R = np.array([[1, 0], [0, 1]])
    E = np.array([[2, 1], [1, 2]])
    G, P, _ = fpd.dfpd(solve(E, A), solve(E, B), inv(Q), inv(R))
    X = solve(E.T, solve(E.T, P.T).T)  # E^-T P E^-1
    Gref = solve(B.T @ X @ B + R, B.T @ X @ A)
    assert_array_almost_equal(Gref, G)
    assert_array_almost_equal(E.T @ X @ E, A.T @ X @ A - (A.T @ X @ B) @ Gref + Q)
    lam = scipy.linalg.eigvals(A - B @ G, E)
    assert_array_less(abs(lam), 1.0)


@pytest.mark.parametrize(
    "B, R, S",
    [
        (np.array([[1, 5], [2, 4]]), np.eye(2), np.array([[1, 0], [2, 0]])),
        (np.array([[1], [2]]), np.eye(1), np.array([[1], [2]])),
    ],
)
def test_difference_dare_generalised_cross_weight(B, R, S):
    """FPD difference (mateqn_test.test_dare_g, test_dare_g2): their cross weights S make
    Q - S R^-1 S' = [[1, -1], [-1, -1]] indefinite, so no FPD ideal has these weights; and
    dfpd has no descriptor matrix E (a descriptor plant with invertible E is handled by
    transformation, test above)."""
    Q = np.array([[2, 1], [1, 3]])
    with pytest.raises(fpd.FPDValueError, match="no FPD ideal has these LQR weights"):
        fpd.ideal_from_lqr(Q, R, S)
    assert B.shape[1] == R.shape[0]


def test_raise():
    """mateqn_test.test_raise (the dare part): the same python-control classes."""
    A = np.array([[1, 0], [-1, -1]])
    Q = np.array([[2, 1], [1, 2]])
    B = np.array([[1, 0], [0, 1]])
    Afq = np.array([[1, 0, 0], [-1, -1, 0]])
    Qfq = np.array([[2, 1, 0], [1, 2, 0]])
    Qfs = np.array([[2, 1], [-1, 2]])
    Bf = np.array([[1, 0], [0, 1], [1, 1]])
    R, Rfs, Rfq = Q, Qfs, Qfq
    Sf = np.array([[0, 0, 0], [0, 0, 0]])
    with pytest.raises(control.ControlArgument, match="Gamma must be symmetric"):
        fpd.dfpd(A, B, inv(Q), Rfs)
    with pytest.raises(control.ControlDimension, match="A must be square"):
        fpd.dfpd(Afq, B, inv(Q), inv(R))
    with pytest.raises(control.ControlDimension, match="Sigma must be square"):
        fpd.dfpd(A, B, Qfq, inv(R))
    with pytest.raises(control.ControlDimension, match=r"B must be \(2, \?\), got \(3, 2\)"):
        fpd.dfpd(A, Bf, inv(Q), inv(R))
    with pytest.raises(control.ControlDimension, match="Gamma must be square"):
        fpd.dfpd(A, B, inv(Q), Rfq)
    with pytest.raises(
        control.ControlDimension,
        match=r"ideal_gain must be \(2, 2\), got "
        r"\(2, 3\)",
    ):
        fpd.dfpd(A, B, inv(Q), inv(R), ideal_gain=Sf)
    with pytest.raises(control.ControlArgument, match="Sigma must be symmetric"):
        fpd.dfpd(A, B, Qfs, inv(R))
    with pytest.raises(control.ControlArgument, match="Q must be symmetric"):
        fpd.ideal_from_lqr(Qfs, R)
    with pytest.raises(control.ControlArgument, match="R must be symmetric"):
        fpd.ideal_from_lqr(Q, Rfs)


# =============================================================================================
# kwargs_test.py (dlqr, create_statefbk_iosystem)


def test_unrecognized_kwargs_dfpd():
    sssys = control.ss([[-1, 1], [0, -1]], [[0], [1]], [[1, 0]], 0, dt=None)
    fpd.dfpd(sssys, [[1, 0], [0, 1]], [[1]])
    with pytest.raises(TypeError, match="unrecognized keyword"):
        fpd.dfpd(sssys, [[1, 0], [0, 1]], [[1]], unknown=None)
    for func in (fpd.fpd_design, fpd.fpd_controller):
        with pytest.raises(TypeError, match="unrecognized keyword"):
            func(sssys, [[1, 0], [0, 1]], [[1]], unknown=None)


# =============================================================================================
# stochsys_test.py and optimal_test.py


def test_estimator_iosys():
    """stochsys_test.test_estimator_iosys: an FPD controller on a Kalman estimator."""
    rng = np.random.default_rng(9)
    sys = control.ss(
        random_schur_stable(rng, 4, 0.9),
        rng.standard_normal((4, 2)),
        rng.standard_normal((2, 4)),
        0,
        dt=True,
    )  # drss(4, 2, 2)
    Q, R = np.eye(sys.nstates), np.eye(sys.ninputs)
    K, _, _ = control.dlqr(sys, Q, R)

    P0 = np.eye(sys.nstates)
    QN = np.eye(sys.ninputs)
    RN = np.eye(sys.noutputs)
    estim = control.create_estimator_iosystem(sys, QN, RN, P0)

    ctrl, clsys = fpd.create_fpd_iosystem(sys, inv(Q), inv(R), estimator=estim)
    np.testing.assert_almost_equal(ctrl.gain, K)

    # Extract the elements of the estimator
    est = estim.linearize(0, 0)
    Be1 = est.B[: sys.nstates, : sys.noutputs]
    Be2 = est.B[: sys.nstates, sys.noutputs :]
    A_clchk = np.block(
        [[sys.A, -sys.B @ K], [Be1 @ sys.C, est.A[: sys.nstates, : sys.nstates] - Be2 @ K]]
    )
    B_clchk = np.block([[sys.B @ K, sys.B], [Be2 @ K, Be2]])
    C_clchk = np.block([[sys.C, np.zeros((sys.noutputs, sys.nstates))], [np.zeros_like(K), -K]])
    D_clchk = np.block(
        [[np.zeros((sys.noutputs, sys.nstates + sys.ninputs))], [K, np.eye(sys.ninputs)]]
    )

    cls = clsys.linearize(0, 0)
    nstates = sys.nstates
    ref = list(range(nstates + sys.ninputs))  # the xd, ud inputs come first
    np.testing.assert_almost_equal(cls.A[: 2 * nstates, : 2 * nstates], A_clchk)
    np.testing.assert_almost_equal(cls.B[: 2 * nstates, ref], B_clchk)
    np.testing.assert_almost_equal(cls.C[:, : 2 * nstates], C_clchk)
    np.testing.assert_almost_equal(cls.D[:, ref], D_clchk)


def test_discrete_lqr():
    """optimal_test.test_discrete_lqr: a finite-horizon optimal control problem with the
    terminal cost x' S x of the (FPD = LQR) design gives the same trajectory as the gain."""
    import control.optimal as opt

    A = [[0.5403, -0.8415], [0.8415, 0.5403]]
    B = [[-0.4597], [0.8415]]
    C = [[1, 0]]
    D = [[0]]
    sys = control.ss(A, B, C, D, 1)
    Q = np.eye(2)
    R = 1
    K, S, E = fpd.dfpd(A, B, inv(Q), 1 / R)
    K0, S0, _ = control.dlqr(A, B, Q, R)
    np.testing.assert_almost_equal(K, K0)
    integral_cost = opt.quadratic_cost(sys, Q, R)
    terminal_cost = opt.quadratic_cost(sys, S, None)
    lqr_sys = control.ss(np.asarray(A) - np.asarray(B) @ K, B, C, D, 1)
    time = np.arange(0, 5, 1)
    x0 = np.array([1, 1])
    _, _, lqr_x = control.input_output_response(lqr_sys, time, 0, x0, return_x=True)
    lqr_u = np.array(-K @ lqr_x[0 : time.size])
    optctrl = opt.OptimalControlProblem(
        sys, time, integral_cost, terminal_cost=terminal_cost, initial_guess=lqr_u
    )
    res1 = optctrl.compute_trajectory(x0, return_states=True)
    np.testing.assert_almost_equal(res1.inputs, lqr_u[0])
    np.testing.assert_almost_equal(res1.states, lqr_x)

"""Every error path of the global design layer (issue 2 item 7), and fuzzing of validation.

Each error is checked for its class and for a message naming the argument; the fuzz tests
check that arbitrary bad input only ever raises :class:`fpd_control.FPDError` subclasses.
"""

import control
import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import (
    bad_matrices,
    bad_matrix_list,
    design_problems,
    random_spd,
    random_stabilizable,
)

import fpd_control as fpd
from fpd_control.numerics import validation as v

A2 = np.array([[1.2, 0.3], [0.0, 0.5]])
B2 = np.array([[1.0], [1.0]])
S2 = np.array([[1.0, 0.2], [0.2, 0.5]])
G1 = np.array([[0.5]])


def designers():
    """The three ways to make a design from (A, B, Sigma, Gamma), as (name, callable)."""
    return [
        ("dfpd", lambda A, B, S, G, **kw: fpd.dfpd(A, B, S, G, **kw)),
        (
            "dfpd-sys",
            lambda A, B, S, G, **kw: fpd.dfpd(
                control.ss(A, B, np.eye(len(A)), 0, True), S, G, **kw
            ),
        ),
        ("fpd_design", lambda A, B, S, G, **kw: fpd.fpd_design(A, B, S, G, **kw)),
    ]


ALL = pytest.mark.parametrize("name, design", designers(), ids=[d[0] for d in designers()])
MATRIX_FORMS = pytest.mark.parametrize(
    "name, design", [designers()[0], designers()[2]], ids=["dfpd", "fpd_design"]
)


# ---------------------------------------------------------------------------------------------
# The exception hierarchy


def test_exception_hierarchy():
    assert issubclass(fpd.FPDArgumentError, control.ControlArgument)
    assert issubclass(fpd.FPDArgumentError, TypeError)
    assert issubclass(fpd.FPDDimensionError, control.ControlDimension)
    assert issubclass(fpd.FPDDimensionError, ValueError)
    assert issubclass(fpd.FPDValueError, ValueError)
    assert issubclass(fpd.NotStabilizableError, fpd.FPDValueError)
    assert issubclass(fpd.DesignError, ValueError)
    for exc in (
        fpd.FPDArgumentError,
        fpd.FPDDimensionError,
        fpd.FPDValueError,
        fpd.NotStabilizableError,
        fpd.DesignError,
    ):
        assert issubclass(exc, fpd.FPDError)
    assert issubclass(fpd.ConvergenceWarning, UserWarning)
    assert not issubclass(fpd.FPDValueError, TypeError)


def test_every_riccati_failure_is_a_numpy_linalg_error(monkeypatch):
    """Parity: python-control reports a Riccati equation it cannot solve with
    ``numpy.linalg.LinAlgError``, so code written for ``control.dlqr`` catches that; every
    Riccati failure here is one too (and keeps its own classes)."""
    from fpd_control.numerics.riccati import solve_riccati, solve_riccati_batched

    A = np.diag([0.3, -1.7, 0.8])  # the mode -1.7 is out of the actuators' reach
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    Q, R = np.eye(3), np.eye(2)
    calls = {
        "dfpd": lambda: fpd.dfpd(A, B, 0.5, 2.0),
        "fpd_design": lambda: fpd.fpd_design(control.ss(A, B, np.eye(3), 0, dt=0.1), 0.5, 2.0),
        "create_fpd_iosystem": lambda: fpd.create_fpd_iosystem(
            control.ss(A, B, np.eye(3), 0, dt=1), 0.5, 2.0
        ),
        "solve_riccati": lambda: solve_riccati(A, B, Q, R),
        "solve_riccati_batched": lambda: solve_riccati_batched(
            np.stack([0.5 * A, A]), np.stack([B, B]), np.stack([Q, Q]), np.stack([R, R])
        ),
        "DistributedFPD.fit": lambda: fpd.DistributedFPD(
            A, 0.5, [fpd.Subsystem([0, 1, 2], B, 2.0)]
        ).fit(solver="dare"),
    }
    for name, call in calls.items():
        try:
            call()
        except np.linalg.LinAlgError as exc:  # what a control.dlqr user writes
            assert isinstance(exc, fpd.NotStabilizableError), name
            assert isinstance(exc, fpd.FPDValueError) and "-1.7" in str(exc), name
        else:
            raise AssertionError(f"{name} solved a pair that is not stabilisable")

    def failing(*args, **kwargs):  # a stabilisable pair on which every solver fails
        raise ArithmeticError("the QZ algorithm failed")

    monkeypatch.setattr(control, "dare", failing)
    with pytest.raises(np.linalg.LinAlgError, match="could not be solved") as info:
        fpd.dfpd(0.5 * A, B, 0.5, 2.0)
    assert isinstance(info.value, fpd.DesignError) and isinstance(info.value, ValueError)


def test_the_readme_error_table_says_what_each_error_extends():
    """The README's table of errors lists every exception of fpd_control.errors, and its
    "also a" column every base class of each (but FPDError), each truly a base."""
    import builtins
    import pathlib
    import re

    import fpd_control.errors as errors

    readme = (pathlib.Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme.split("## Errors\n", 1)[1].split("\n## ", 1)[0]
    rows = {
        m[1]: re.findall(r"`([\w.]+)`", m[2])
        for m in re.finditer(r"^\| `(\w+)` \|.*\| (.*) \|$", section, flags=re.M)
    }

    def resolve(name):
        if name.startswith("control."):
            return getattr(control, name.split(".", 1)[1])
        if name == "numpy.linalg.LinAlgError":
            return np.linalg.LinAlgError
        return getattr(errors, name, None) or getattr(builtins, name)

    exceptions = [
        getattr(errors, n)
        for n in errors.__all__
        if issubclass(getattr(errors, n), errors.FPDError)
    ]
    assert sorted(rows) == sorted(e.__name__ for e in exceptions if e is not errors.FPDError)
    for exc in exceptions:
        if exc is errors.FPDError:
            continue
        listed = [resolve(name) for name in rows[exc.__name__]]
        for base in listed:
            assert issubclass(exc, base), (exc.__name__, base.__name__)
        for base in exc.__bases__:
            assert base is errors.FPDError or base in listed, (exc.__name__, base.__name__)
    for warning in ("FPDWarning", "ConvergenceWarning", "StabilityWarning", "UserWarning"):
        assert f"`{warning}`" in section


def test_raised_errors_are_catchable_as_python_control_errors():
    with pytest.raises(control.ControlArgument):
        fpd.dfpd(A2, B2, S2, G1, method="nope")
    with pytest.raises(control.ControlDimension):
        fpd.dfpd(A2, B2, np.eye(3), G1)
    with pytest.raises(ValueError):
        fpd.dfpd(A2, B2, -S2, G1)
    with pytest.raises(TypeError):  # ControlArgument is a TypeError
        fpd.dfpd(control.ss(A2, B2, np.eye(2), 0), S2, G1)


# ---------------------------------------------------------------------------------------------
# Shapes


@ALL
@pytest.mark.parametrize(
    "slot, value, match",
    [
        ("Sigma", np.eye(3), r"Sigma must be \(2, 2\), got \(3, 3\)"),
        ("Sigma", np.ones((2, 3)), r"Sigma must be square, got \(2, 3\)"),
        ("Sigma", np.eye(2)[None], r"Sigma must be a 2-D array, got 3-D"),
        ("Sigma", np.zeros((0, 0)), r"Sigma must be \(2, 2\), got \(0, 0\)"),
        ("Gamma", np.eye(2), r"Gamma must be \(1, 1\), got \(2, 2\)"),
        (
            "Gamma",
            np.ones(3),
            r"Gamma must be a scalar, \(1,\) variances or a \(1, 1\) matrix, "
            r"got shape \(3,\)",
        ),
        (
            "Sigma",
            np.ones(3),
            r"Sigma must be a scalar, \(2,\) variances or a \(2, 2\) matrix, "
            r"got shape \(3,\)",
        ),
    ],
)
def test_covariance_shapes(name, design, slot, value, match):
    args = dict(A=A2, B=B2, S=S2, G=G1)
    args["S" if slot == "Sigma" else "G"] = value
    with pytest.raises(fpd.FPDDimensionError, match=match):
        design(args["A"], args["B"], args["S"], args["G"])


@MATRIX_FORMS
@pytest.mark.parametrize(
    "A, B, match",
    [
        (np.ones((2, 3)), B2, r"A must be square, got \(2, 3\)"),
        (np.ones((2, 2, 2)), B2, r"A must be a 2-D array, got 3-D"),
        (np.zeros((0, 0)), np.zeros((0, 1)), r"A must not be empty"),
        (A2, np.ones((3, 1)), r"B must be \(2, \?\), got \(3, 1\)"),
        (A2, np.ones(2), r"B must be \(2, m\), got a 1-D array.*reshape"),
        (A2, np.zeros((2, 0)), r"B must not be empty"),
        (None, B2, r"A must be a 2-D array, got None"),
        (A2, None, r"B must be a 2-D array, got None"),
    ],
)
def test_system_shapes(name, design, A, B, match):
    with pytest.raises(fpd.FPDError, match=match) as info:
        design(A, B, S2, G1)
    assert isinstance(info.value, (fpd.FPDDimensionError, fpd.FPDArgumentError))


def test_call_forms():
    with pytest.raises(fpd.FPDArgumentError, match=r"dfpd\(\) needs a system"):
        fpd.dfpd()
    with pytest.raises(fpd.FPDArgumentError, match=r"dfpd\(\) needs B after A"):
        fpd.dfpd(A2)
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"dfpd\(\) needs Sigma and Gamma.*missing "
        r"Gamma",
    ):
        fpd.dfpd(A2, B2, S2)
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"got 5 positional.*no cross weight N.*"
        r"ideal_from_lqr",
    ):
        fpd.dfpd(A2, B2, S2, G1, G1)
    sys = control.ss(A2, B2, np.eye(2), 0, True)
    with pytest.raises(fpd.FPDArgumentError, match=r"missing Gamma"):
        fpd.dfpd(sys, S2)
    with pytest.raises(fpd.FPDArgumentError, match=r"missing Sigma and Gamma"):
        fpd.dfpd(sys)
    with pytest.raises(fpd.FPDArgumentError, match=r"Sigma both positionally and by keyword"):
        fpd.dfpd(sys, S2, Sigma=S2)
    with pytest.raises(fpd.FPDArgumentError, match="three matrices: with a system sys, B is sys.B"):
        fpd.fpd_design(sys, B2, Sigma=S2, Gamma=G1)
    with pytest.raises(fpd.FPDArgumentError, match=r"fpd_design\(\) needs Sigma and Gamma"):
        fpd.fpd_design(A2, B2, Sigma=S2)
    with pytest.raises(fpd.FPDArgumentError, match=r"fpd_design\(\) needs Sigma and Gamma"):
        fpd.fpd_design(sys, S2)


# ---------------------------------------------------------------------------------------------
# Values: symmetry, definiteness, NaN/Inf, kinds


@ALL
@pytest.mark.parametrize(
    "slot, value, exc, match",
    [
        ("Sigma", [[1.0, 0.5], [0.0, 1.0]], fpd.FPDValueError, r"Sigma must be symmetric"),
        (
            "Sigma",
            [[1.0, 0.0], [0.0, -2.0]],
            fpd.FPDValueError,
            r"Sigma must be positive definite, got smallest eigenvalue -2",
        ),
        ("Sigma", np.zeros((2, 2)), fpd.FPDValueError, r"Sigma must be positive definite"),
        ("Sigma", [[1.0, 1.0], [1.0, 1.0]], fpd.FPDValueError, r"Sigma must be positive definite"),
        ("Sigma", [[1.0, np.nan], [np.nan, 1.0]], fpd.FPDValueError, r"Sigma must be finite"),
        ("Sigma", [[np.inf, 0.0], [0.0, 1.0]], fpd.FPDValueError, r"Sigma must be finite"),
        ("Sigma", np.eye(2) * (1 + 1j), fpd.FPDValueError, r"Sigma must be real"),
        ("Sigma", "eye", fpd.FPDArgumentError, r"Sigma must be a 2-D array of real numbers"),
        ("Sigma", [[1.0, 0.0], [0.0]], fpd.FPDArgumentError, r"Sigma must be a 2-D array of real"),
        ("Sigma", 1e-320 * np.eye(2), fpd.FPDValueError, r"Sigma is too close to singular"),
        ("Gamma", [[-0.5]], fpd.FPDValueError, r"Gamma must be positive definite"),
        ("Gamma", [[np.nan]], fpd.FPDValueError, r"Gamma must be finite"),
        ("Gamma", {"Gamma": 1}, fpd.FPDArgumentError, r"Gamma must be a 2-D array of real"),
        ("Gamma", [[1j]], fpd.FPDValueError, r"Gamma must be real"),
    ],
)
def test_covariance_values(name, design, slot, value, exc, match):
    S, G = (value, G1) if slot == "Sigma" else (S2, value)
    with pytest.raises(exc, match=match):
        design(A2, B2, S, G)


@MATRIX_FORMS
@pytest.mark.parametrize(
    "A, B, exc, match",
    [
        ([[np.nan, 0.0], [0.0, 1.0]], B2, fpd.FPDValueError, r"A must be finite"),
        (A2, [[np.inf], [0.0]], fpd.FPDValueError, r"B must be finite"),
        (A2 * 1j, B2, fpd.FPDValueError, r"A must be real"),
        (A2, [[1.0], ["x"]], fpd.FPDArgumentError, r"B must be a 2-D array of real numbers"),
        (np.array([["1", "2"], ["3", "4"]]), B2, fpd.FPDArgumentError, r"A must be .*real numbers"),
        ([[1.0, 2.0], [3.0]], B2, fpd.FPDArgumentError, r"A must be a 2-D array of real numbers"),
    ],
)
def test_system_values(name, design, A, B, exc, match):
    with pytest.raises(exc, match=match):
        design(A, B, S2, G1)


def test_continuous_time_and_non_state_space_systems():
    sys_c = control.ss(A2, B2, np.eye(2), 0)
    for call in (lambda: fpd.dfpd(sys_c, S2, G1), lambda: fpd.fpd_design(sys_c, S2, G1)):
        with pytest.raises(fpd.FPDArgumentError, match=r"sys must be a discrete-time system"):
            call()
    tf = control.tf([1.0], [1.0, 0.5], 0.1)
    for call in (lambda: fpd.dfpd(tf, [[1.0]], G1), lambda: fpd.fpd_design(tf, [[1.0]], G1)):
        with pytest.raises(
            fpd.FPDArgumentError, match=r"sys must be a control.StateSpace, got TransferFunction"
        ):
            call()
    nl = control.nlsys(lambda t, x, u, p: x, None, states=1, inputs=1, outputs=1, dt=True)
    with pytest.raises(fpd.FPDArgumentError, match=r"got NonlinearIOSystem"):
        fpd.dfpd(nl, [[1.0]], G1)


@ALL
@pytest.mark.parametrize("method", ["foo", "SLYCOT", 1, ["scipy"], "lapack"])
def test_unknown_method(name, design, method):
    with pytest.raises(
        fpd.FPDArgumentError, match=r"method must be one of None, 'slycot', 'scipy'; got"
    ):
        design(A2, B2, S2, G1, method=method)


# ---------------------------------------------------------------------------------------------
# Unstabilisable pairs


@ALL
@pytest.mark.parametrize("method", [None, "slycot", "scipy"])
@pytest.mark.parametrize(
    "A, B, eig, shown",
    [
        (np.diag([2.0, 0.5]), [[0.0], [1.0]], 2.0, "eigenvalue 2 of A"),
        (np.diag([0.5, -3.0]), [[1.0], [0.0]], -3.0, "eigenvalue -3 of A"),
        (np.diag([1.0, 0.5]), [[0.0], [1.0]], 1.0, "eigenvalue 1 of A"),  # marginal
        (np.array([[0.0, 1.2], [-1.2, 0.0]]), [[0.0], [0.0]], 1.2j, r"eigenvalue 0\+1.2j of A"),
        # A repeated unstable eigenvalue with one input: slycot returns a non-stabilising
        # "solution" whose reported closed-loop eigenvalues are stable; it must not slip through.
        (2.0 * np.eye(2), [[1.0], [0.5]], 2.0, "eigenvalue 2 of A"),
    ],
)
def test_unstabilisable_pair_names_eigenvalue(name, design, method, A, B, eig, shown):
    with pytest.raises(fpd.NotStabilizableError, match=shown) as info:
        design(A, np.asarray(B), np.eye(2), G1, method=method)
    assert "not stabilisable" in str(info.value) and "uncontrollable" in str(info.value)
    lam = info.value.eigenvalue
    assert abs(lam - eig) < 1e-9 or abs(lam - np.conj(eig)) < 1e-9


@pytest.mark.parametrize("method", [None, "scipy"])
@pytest.mark.parametrize("g", [1.0, 1e8, 1e50])
def test_unstabilisable_pair_any_weight(method, g):
    with pytest.raises(fpd.NotStabilizableError, match="eigenvalue 2 of A"):
        fpd.dfpd(2.0 * np.eye(2), [[1.0], [0.5]], np.eye(2), [[g]], method=method)


def test_design_error_is_clear(monkeypatch):
    # A stabilisable pair on which every solver fails: the message names each solver's failure.
    def failing(*args, **kwargs):
        raise np.linalg.LinAlgError("no luck")

    monkeypatch.setattr(control, "dare", failing)
    with pytest.raises(
        fpd.DesignError,
        match=r"Riccati equation of \(A, B\) could not be solved"
        r": slycot: LinAlgError: no luck; scipy: LinAlgError: no luck",
    ):
        fpd.dfpd(0.5 * np.eye(2), [[1.0], [0.5]], np.eye(2), G1)


def test_tiny_covariances_scaled_together_leave_the_gain_unchanged():
    """U1: Sigma and Gamma of 1e-300 overflowed the solvers; the gain depends on their ratio."""
    K_ref, _, _ = fpd.dfpd(0.5 * np.eye(2), [[1.0], [0.5]], np.eye(2), G1)
    for method in (None, "scipy"):
        K, S, _ = fpd.dfpd(
            0.5 * np.eye(2), [[1.0], [0.5]], 1e-300 * np.eye(2), 1e-300 * G1, method=method
        )
        np.testing.assert_allclose(K, K_ref, rtol=1e-10)


# ---------------------------------------------------------------------------------------------
# fpd_design options


@pytest.mark.parametrize(
    "kw, exc, match",
    [
        (dict(noise_cov=-np.eye(2)), fpd.FPDValueError, r"noise_cov must be positive definite"),
        (dict(noise_cov=np.eye(3)), fpd.FPDDimensionError, r"noise_cov must be \(2, 2\)"),
        (
            dict(noise_cov=[[1.0, 0.3], [0.0, 1.0]]),
            fpd.FPDValueError,
            r"noise_cov must be symmetric",
        ),
        (dict(noise_cov=[[np.nan, 0], [0, 1]]), fpd.FPDValueError, r"noise_cov must be finite"),
        (
            dict(ideal_state=[1.0, 2.0, 3.0]),
            fpd.FPDDimensionError,
            r"ideal_state must be \(2,\), got \(3,\)",
        ),
        (dict(ideal_state=[np.nan, 0.0]), fpd.FPDValueError, r"ideal_state must be finite"),
        (dict(ideal_state="up"), fpd.FPDArgumentError, r"ideal_state must be a vector of real"),
        (dict(ideal_state=[1j, 0.0]), fpd.FPDValueError, r"ideal_state must be real"),
        (dict(ideal_input=[1.0, 2.0]), fpd.FPDDimensionError, r"ideal_input must be \(1,\)"),
        (dict(ideal_input=[[1.0, 2.0]]), fpd.FPDDimensionError, r"ideal_input must be \(1,\)"),
        (dict(horizon=0), fpd.FPDArgumentError, r"horizon must be a positive integer or None"),
        (dict(horizon=-3), fpd.FPDArgumentError, r"horizon must be a positive integer"),
        (dict(horizon=2.5), fpd.FPDArgumentError, r"horizon must be a positive integer"),
        (dict(horizon=True), fpd.FPDArgumentError, r"horizon must be a positive integer"),
        (dict(horizon="10"), fpd.FPDArgumentError, r"horizon must be a positive integer"),
        (dict(method="nope"), fpd.FPDArgumentError, r"method must be one of"),
    ],
)
def test_fpd_design_option_errors(kw, exc, match):
    with pytest.raises(exc, match=match):
        fpd.fpd_design(A2, B2, S2, G1, **kw)


def test_fpd_design_accepts_good_options():
    d = fpd.fpd_design(
        A2, B2, S2, G1, horizon=np.int64(3), ideal_state=1.0, ideal_input=[0.5], noise_cov=2 * S2
    )
    assert d.horizon == 3 and type(d.horizon) is int
    assert np.array_equal(d.ideal_state, [1.0, 1.0]) and np.array_equal(d.ideal_input, [0.5])


# ---------------------------------------------------------------------------------------------
# Symmetry tolerance: inv() output is accepted


def test_inverse_asymmetric_at_roundoff_is_accepted():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = 6
        A, B = random_stabilizable(rng, n, 2)
        Sigma = np.linalg.inv(random_spd(rng, n, 1e3))
        Gamma = np.linalg.inv(random_spd(rng, 2, 1e3))
        if np.array_equal(Sigma, Sigma.T):
            continue
        assert np.abs(Sigma - Sigma.T).max() < 1e-12 * np.abs(Sigma).max()
        K, S, E = fpd.dfpd(A, B, Sigma, Gamma)
        Q = np.linalg.inv(Sigma)
        K0, _, _ = control.dlqr(A, B, (Q + Q.T) / 2, np.linalg.inv((Gamma + Gamma.T) / 2))
        assert np.allclose(K, K0, rtol=1e-8, atol=1e-10)
        d = fpd.fpd_design(A, B, Sigma, Gamma)
        assert np.array_equal(d.Sigma, d.Sigma.T)  # stored symmetrised
        assert np.abs(d.Sigma - Sigma).max() <= 1e-12 * np.abs(Sigma).max()
        break
    else:  # pragma: no cover
        pytest.fail("no asymmetric inverse drawn")


def test_symmetry_tolerance_boundary():
    base = np.array([[2.0, 0.5], [0.5, 1.0]])
    for rel, ok in [(1e-15, True), (1e-12, True), (1e-8, False), (1e-3, False)]:
        S = base.copy()
        S[0, 1] += rel * np.abs(base).sum(axis=0).max()
        if ok:
            fpd.dfpd(A2, B2, S, G1)
        else:
            with pytest.raises(fpd.FPDValueError, match="Sigma must be symmetric"):
                fpd.dfpd(A2, B2, S, G1)


# ---------------------------------------------------------------------------------------------
# Good input in other forms passes


@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")  # np.matrix
@pytest.mark.parametrize(
    "convert",
    [
        lambda M: np.asarray(M).tolist(),
        lambda M: np.asfortranarray(M),
        lambda M: scipy.sparse.csr_matrix(M),
        lambda M: np.asmatrix(M),
    ],
    ids=["list", "fortran", "sparse", "matrix"],
)
def test_good_input_forms(convert):
    K0, S0, _ = fpd.dfpd(A2, B2, S2, G1)
    K, S, _ = fpd.dfpd(convert(A2), convert(B2), convert(S2), convert(G1))
    assert np.allclose(K, K0, rtol=1e-12) and np.allclose(S, S0, rtol=1e-12)
    ro = [M.copy() for M in (A2, B2, S2, G1)]
    for M in ro:
        M.flags.writeable = False
    assert np.array_equal(fpd.dfpd(*ro)[0], K0)


def test_integer_and_bool_input():
    A, B = np.array([[2, 1], [0, 0]]), np.array([[1], [1]])
    K0, _, _ = fpd.dfpd(A.astype(float), B.astype(float), np.eye(2), [[1.0]])
    K, _, _ = fpd.dfpd(A, B, np.eye(2, dtype=int), [[1]])
    assert np.array_equal(K, K0)
    K, _, _ = fpd.dfpd(A, B.astype(bool), np.eye(2), [[1.0]])  # a 0/1 actuator pattern
    assert np.array_equal(K, K0)


@pytest.mark.parametrize(
    "slot, value",
    [
        ("Sigma", np.eye(2, dtype=bool)),
        ("Gamma", [[True]]),
        ("Gamma", True),
        ("Sigma", [True, True]),
        ("noise_cov", np.eye(2, dtype=bool)),
    ],
)
def test_booleans_are_not_covariances(slot, value):
    """L2: booleans were accepted as Sigma/Gamma (True read as 1)."""
    kw = dict(Sigma=S2, Gamma=G1)
    kw[slot] = value
    with pytest.raises(fpd.FPDArgumentError, match=f"{slot} must be real numbers, got booleans"):
        fpd.fpd_design(A2, B2, **kw)


def test_masked_arrays_are_not_silently_unmasked():
    """L2: a masked array's mask was dropped (the hidden value used)."""
    S = np.ma.masked_array(S2, mask=[[False, True], [True, False]])
    for call in (
        lambda: fpd.dfpd(A2, B2, S, G1),
        lambda: fpd.dfpd(np.ma.masked_array(A2, mask=A2 > 1), B2, S2, G1),
        lambda: fpd.kl_rate(A2, B2, [[0.5, 0.1]], G1, Sigma=S, Gamma=G1),
    ):
        with pytest.raises(fpd.FPDValueError, match=r"masked entries.*filled"):
            call()
    unmasked = np.ma.masked_array(S2, mask=False)  # nothing hidden: accepted
    assert np.array_equal(fpd.dfpd(A2, B2, unmasked, G1)[0], fpd.dfpd(A2, B2, S2, G1)[0])


def test_scalars_for_one_state():
    K, S, E = fpd.dfpd(1.2, 1.0, 1.0, 0.5)
    K0, S0, E0 = fpd.dfpd([[1.2]], [[1.0]], [[1.0]], [[0.5]])
    assert np.array_equal(K, K0) and K.shape == (1, 1)
    assert fpd.fpd_design(1.2, 1, Sigma=1, Gamma=0.5).K.shape == (1, 1)


def test_validation_helpers_directly():
    with pytest.raises(fpd.FPDArgumentError, match=r"rng must be None, an int"):
        v.as_rng("seed")
    with pytest.raises(fpd.FPDArgumentError, match=r"rng must be"):
        v.as_rng(True)
    with pytest.raises(fpd.FPDArgumentError, match=r"rng must be a non-negative int seed, got -1"):
        v.as_rng(-1)
    assert isinstance(v.as_rng(3), np.random.Generator)
    g = np.random.default_rng(1)
    assert v.as_rng(g) is g
    with pytest.raises(fpd.FPDArgumentError, match=r"mode must be one of 'a', 'b'; got \{\}"):
        v.check_option({}, "mode", ("a", "b"))
    X, Xi = v.spd_inverse(S2, "X", 2)
    assert np.array_equal(Xi, Xi.T) and np.allclose(X @ Xi, np.eye(2), atol=1e-14)
    assert np.array_equal(v.as_vector(None, "x", 3, default=2.0), [2.0, 2.0, 2.0])
    with pytest.raises(fpd.FPDDimensionError, match=r"X must be \(3, \?\)"):
        v.as_matrix(np.ones((2, 2)), "X", (3, None))


# ---------------------------------------------------------------------------------------------
# Fuzzing: arbitrary bad input only ever raises our exceptions


def _bad_vectors(length):
    return [
        np.ones(length + 1),
        np.full(length, np.nan),
        np.full(length, -np.inf),
        "x",
        np.ones(length) * 1j,
        np.ones((length, 2)),
        np.ones((length, 1, 1)),
        [[1.0], [2.0, 3.0]],
        {"a": 1},
        object(),
        np.array(["1"] * length),
        [None, "a"],
    ]


BAD_OPTIONS = {
    "horizon": [0, -1, 2.5, True, "3", [3], np.float64(3.0), 1j],
    "method": ["foo", 1, ["scipy"], "Scipy", object()],
}

SLOT_SHAPES = {  # slot -> (rows, cols, spd) in terms of (n, m); None: a vector slot
    "A": ("n", "n", False),
    "B": ("n", "m", False),
    "K": ("m", "n", False),
    "Sigma": ("n", "n", True),
    "Gamma": ("m", "m", True),
    "noise_cov": ("n", "n", True),
    "controller_cov": ("m", "m", True),
    "ideal_state": ("n", None, False),
    "ideal_input": ("m", None, False),
    "k0": ("m", None, False),
}

FUNCTION_SLOTS = {
    "dfpd": ["A", "B", "Sigma", "Gamma", "method"],
    "dfpd-sys": ["Sigma", "Gamma", "method"],
    "fpd_design": [
        "A",
        "B",
        "Sigma",
        "Gamma",
        "noise_cov",
        "ideal_state",
        "ideal_input",
        "horizon",
        "method",
    ],
    "kl_rate": [
        "A",
        "B",
        "K",
        "controller_cov",
        "Sigma",
        "Gamma",
        "noise_cov",
        "k0",
        "ideal_state",
        "ideal_input",
    ],
}


def _call(func, a):
    if func == "dfpd":
        return fpd.dfpd(a["A"], a["B"], a["Sigma"], a["Gamma"], method=a["method"])
    if func == "dfpd-sys":
        sys = control.ss(a["A"], a["B"], np.eye(a["A"].shape[0]), 0, True)
        return fpd.dfpd(sys, a["Sigma"], a["Gamma"], method=a["method"])
    if func == "fpd_design":
        return fpd.fpd_design(
            a["A"],
            a["B"],
            a["Sigma"],
            a["Gamma"],
            noise_cov=a["noise_cov"],
            ideal_state=a["ideal_state"],
            ideal_input=a["ideal_input"],
            horizon=a["horizon"],
            method=a["method"],
        )
    return fpd.kl_rate(
        a["A"],
        a["B"],
        a["K"],
        a["controller_cov"],
        Sigma=a["Sigma"],
        Gamma=a["Gamma"],
        noise_cov=a["noise_cov"],
        k0=a["k0"],
        ideal_state=a["ideal_state"],
        ideal_input=a["ideal_input"],
    )


def _good_args(prob, rng):
    A, B, Sigma, Gamma = prob
    n, m = B.shape
    d = fpd.fpd_design(A, B, Sigma, Gamma)
    return dict(
        A=A,
        B=B,
        Sigma=Sigma,
        Gamma=Gamma,
        K=d.K,
        controller_cov=d.controller_cov,
        noise_cov=random_spd(rng, n, 10.0),
        ideal_state=rng.standard_normal(n),
        ideal_input=rng.standard_normal(m),
        k0=rng.standard_normal(m),
        horizon=None,
        method=None,
    )


@st.composite
def bad_calls(draw):
    prob = draw(design_problems(max_n=3, max_m=2))
    n, m = prob[1].shape
    func = draw(st.sampled_from(sorted(FUNCTION_SLOTS)))
    slot = draw(st.sampled_from(FUNCTION_SLOTS[func]))
    if slot in BAD_OPTIONS:
        value = draw(st.sampled_from(BAD_OPTIONS[slot]))
    else:
        rows, cols, spd = SLOT_SHAPES[slot]
        size = {"n": n, "m": m}
        if cols is None:
            value = draw(st.sampled_from(_bad_vectors(size[rows])))
        else:
            value = draw(bad_matrices(size[rows], size[cols], square_spd=spd))
            if value is None and slot == "noise_cov":
                value = "none"  # None is the (valid) default there
    return prob, func, slot, value, draw(st.integers(0, 2**32 - 1))


@settings(max_examples=300, deadline=None)
@given(bad_calls())
def test_fuzz_bad_input_raises_only_fpd_errors(call):
    prob, func, slot, value, seed = call
    args = _good_args(prob, np.random.default_rng(seed))
    args[slot] = value
    try:
        _call(func, args)
    except Exception as exc:  # noqa: BLE001 - the point of the test
        assert isinstance(exc, fpd.FPDError), f"{func}({slot}={value!r}) raised {exc!r}"
        assert isinstance(exc, (control.ControlArgument, control.ControlDimension, ValueError))
        if slot not in ("method", "horizon"):
            assert slot in str(exc) or "sys" in str(exc) or slot == "B", (slot, str(exc))
    else:
        pytest.fail(f"{func}({slot}={value!r}) did not raise")


@st.composite
def extreme_calls(draw):
    """Finite but extreme magnitudes, in any matrix slot: our errors or a result, nothing else."""
    prob = draw(design_problems(max_n=3, max_m=2))
    func = draw(st.sampled_from(sorted(FUNCTION_SLOTS)))
    slots = [s for s in FUNCTION_SLOTS[func] if s in SLOT_SHAPES and SLOT_SHAPES[s][1]]
    slot = draw(st.sampled_from(slots))
    scale = draw(st.sampled_from([1e-320, 1e-300, 1e-150, 1e150, 1e300, 1.7e308]))
    return prob, func, slot, scale, draw(st.integers(0, 2**32 - 1))


@settings(max_examples=150, deadline=None)
@given(extreme_calls())
def test_fuzz_extreme_magnitudes_raise_only_fpd_errors(call):
    prob, func, slot, scale, seed = call
    args = _good_args(prob, np.random.default_rng(seed))
    with np.errstate(all="ignore"):
        args[slot] = args[slot] * scale
        try:
            _call(func, args)
        except Exception as exc:  # noqa: BLE001
            assert isinstance(exc, fpd.FPDError), f"{func}({slot} * {scale}) raised {exc!r}"


@settings(max_examples=40, deadline=None)
@given(design_problems(max_n=4, max_m=2), st.integers(0, 2**32 - 1))
def test_fuzz_good_input_passes(prob, seed):
    args = _good_args(prob, np.random.default_rng(seed))
    for func in FUNCTION_SLOTS:
        out = _call(func, args)
        assert out is not None


def _all_bad_values(slot, n, m):
    if slot in BAD_OPTIONS:
        return BAD_OPTIONS[slot]
    rows, cols, spd = SLOT_SHAPES[slot]
    size = {"n": n, "m": m}
    if cols is None:
        return _bad_vectors(size[rows])
    values = bad_matrix_list(size[rows], size[cols], square_spd=spd)
    return ["none" if (x is None and slot == "noise_cov") else x for x in values]


@pytest.mark.parametrize("n, m", [(1, 1), (3, 2)])
@pytest.mark.parametrize("func", sorted(FUNCTION_SLOTS))
def test_every_bad_value_in_every_slot(func, n, m):
    """Exhaustive companion of the fuzz test: each bad kind, each slot, our errors only."""
    rng = np.random.default_rng(n + 10 * m)
    prob = (*random_stabilizable(rng, n, m), random_spd(rng, n, 5.0), random_spd(rng, m, 5.0))
    good = _good_args(prob, rng)
    for slot in FUNCTION_SLOTS[func]:
        for value in _all_bad_values(slot, n, m):
            args = dict(good, **{slot: value})
            with pytest.raises(fpd.FPDError):
                _call(func, args)


# ---------------------------------------------------------------------------------------------
# Network-form helpers: sparse matrices and per-node covariances


def test_as_sparse_matrix_is_canonical_and_validated():
    import scipy.sparse

    from fpd_control.numerics.validation import as_sparse_matrix

    M = scipy.sparse.coo_matrix(([1.0, 2.0, 0.0], ([0, 0, 1], [1, 1, 0])), shape=(2, 2))
    out = as_sparse_matrix(M, "A")
    assert scipy.sparse.isspmatrix_csr(out) and out.has_sorted_indices
    np.testing.assert_array_equal(out.toarray(), [[0.0, 3.0], [0.0, 0.0]])
    with pytest.raises(fpd.FPDDimensionError, match=r"A must be \(3, \?\), got \(2, 2\)"):
        as_sparse_matrix(M, "A", (3, None))
    bad = scipy.sparse.csr_matrix(np.array([[np.nan, 0.0], [0.0, 1.0]]))
    with pytest.raises(fpd.FPDValueError, match="A must be finite"):
        as_sparse_matrix(bad, "A")
    asym = scipy.sparse.csr_matrix(np.array([[1.0, 1.0], [0.0, 1.0]]))
    with pytest.raises(fpd.FPDValueError, match="S must be symmetric"):
        as_sparse_matrix(asym, "S", symmetric=True)


def test_as_node_covariance_forms():
    import scipy.sparse

    from fpd_control.numerics.validation import as_node_covariance

    assert as_node_covariance(0.5, "Sigma", 3)[0] == "diag"
    kind, d = as_node_covariance([1.0, 2.0, 3.0], "Sigma", 3)
    assert kind == "diag" and d.tolist() == [1.0, 2.0, 3.0]
    kind, S = as_node_covariance(scipy.sparse.diags([1.0, 2.0, 3.0]), "Sigma", 3)
    assert kind == "sparse" and scipy.sparse.issparse(S)
    kind, d = as_node_covariance(
        scipy.sparse.diags([1.0, 0.0, 3.0]), "C", 3, allow_zero=True, keep_sparse=False
    )
    assert kind == "diag" and d.tolist() == [1.0, 0.0, 3.0]
    kind, S = as_node_covariance(np.eye(3), "Sigma", 3, spd=True)
    assert kind == "dense" and S.shape == (3, 3)
    with pytest.raises(fpd.FPDValueError, match="Sigma"):
        as_node_covariance([1.0, 0.0, 3.0], "Sigma", 3)  # zero variance not allowed
    with pytest.raises(fpd.FPDValueError, match="C"):
        as_node_covariance(-1.0, "C", 3, allow_zero=True)
    with pytest.raises(fpd.FPDDimensionError, match="Sigma"):
        as_node_covariance([1.0, 2.0], "Sigma", 3)
    with pytest.raises(fpd.FPDValueError, match="positive definite"):
        as_node_covariance(-np.eye(3), "Sigma", 3, spd=True)
    with pytest.raises(fpd.FPDArgumentError, match="Sigma"):
        as_node_covariance(None, "Sigma", 3)


# ---------------------------------------------------------------------------------------------
# Issue 10 item 2: numerically singular covariances, in every function that takes one


def _near_singular(n=3, cond=1e17, seed=0):
    """An SPD matrix that passes Cholesky but whose condition number is ``cond``."""
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, n)))
    M = (Q * np.geomspace(1.0, 1.0 / cond, n)) @ Q.T
    M = (M + M.T) / 2
    np.linalg.cholesky(M)
    return M


def test_condition_number_refusal_everywhere():
    bad3, bad2 = _near_singular(3), _near_singular(2, 1e16)
    A3, B3 = np.diag([1.2, 0.5, 0.3]), np.ones((3, 1))
    d = fpd.fpd_design(A3, B3, np.eye(3), [[1.0]])
    _, clsys = fpd.create_fpd_iosystem(A3, B3, np.eye(3), [[1.0]])
    ring = fpd.cml_jacobian(6, 3.0, 0.33)
    calls = {
        "Sigma": lambda: fpd.fpd_design(A3, B3, bad3, [[1.0]]),
        "Gamma": lambda: fpd.dfpd(A3, np.ones((3, 2)), np.eye(3), bad2),
        "noise_cov": lambda: fpd.fpd_design(A3, B3, np.eye(3), [[1.0]], noise_cov=bad3),
        "controller_cov": lambda: fpd.kl_rate(
            A3, np.ones((3, 2)), np.zeros((2, 3)), bad2, Sigma=np.eye(3), Gamma=np.eye(2)
        ),
        "Sigma ": lambda: fpd.kl_rate(A3, B3, d.K, d.controller_cov, Sigma=bad3, Gamma=1.0),
        "noise_cov ": lambda: fpd.simulate(clsys, np.zeros(3), 3, noise_cov=bad3),
        "Gamma  ": lambda: fpd.Subsystem([0, 1], np.ones((2, 2)), bad2),
        "Sigma  ": lambda: fpd.DistributedFPD(
            ring,
            np.kron(np.eye(2), bad3),
            [
                fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
                fpd.Subsystem([3, 4, 5], np.ones((3, 1)), 0.1),
            ],
        ).fit(),
        "Sigma   ": lambda: fpd.DistributedFPD(
            ring, [1.0, 1.0, 1e-17, 1.0, 1.0, 1.0], [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1)]
        ),
    }
    for name, call in calls.items():
        with pytest.raises(
            fpd.FPDValueError,
            match=rf"{name.strip()}.* is numerically singular:"
            r" condition number .* exceeds 1/eps",
        ) as info:
            call()
        assert "beyond what double precision resolves" in str(info.value)
    # well-conditioned (even badly scaled) covariances pass: diag(1e-8, 1) has cond 1e8
    fpd.dfpd(
        np.array([[1.1, 0.2], [0.0, 0.9]]),
        [[0.0], [1.0]],
        np.diag([1e-8, 1.0]),
        [[0.5]],
        method="scipy",
    )
    v.spd_inverse(_near_singular(3, 1e14), "X", 3)


# ---------------------------------------------------------------------------------------------
# Issue 10 item 7: scalar and 1-D covariances mean s I and diag(v) everywhere


def test_scalar_and_vector_covariances_mean_sI_and_diag():
    """The issue: a scalar Sigma worked in DistributedFPD and failed in dfpd with "Sigma
    must be (3, 3), got (1, 1)", a shape the user never passed."""
    A3, B3 = np.array([[1.2, 0.3, 0.0], [0.0, 0.8, 0.5], [0.1, 0.0, 1.05]]), np.ones((3, 1))
    K_full = fpd.dfpd(A3, B3, 0.2 * np.eye(3), [[0.5]])[0]
    np.testing.assert_array_equal(fpd.dfpd(A3, B3, 0.2, 0.5)[0], K_full)
    np.testing.assert_array_equal(fpd.dfpd(A3, B3, [0.2, 0.2, 0.2], [0.5])[0], K_full)
    d_full = fpd.fpd_design(
        A3, B3, np.diag([0.1, 0.2, 0.3]), [[0.5]], noise_cov=np.diag([0.3, 0.2, 0.1])
    )
    d_vec = fpd.fpd_design(A3, B3, [0.1, 0.2, 0.3], 0.5, noise_cov=[0.3, 0.2, 0.1])
    assert d_vec == d_full
    D = fpd.kl_rate(
        A3,
        B3,
        d_full.K,
        d_full.controller_cov[0, 0],
        Sigma=[0.1, 0.2, 0.3],
        Gamma=0.5,
        noise_cov=[0.3, 0.2, 0.1],
    )
    assert np.isclose(D, d_full.kl_rate, rtol=1e-12)
    sub_vec, sub_full = (
        fpd.Subsystem([0, 1], np.eye(2), [0.1, 0.2]),
        fpd.Subsystem([0, 1], np.eye(2), np.diag([0.1, 0.2])),
    )
    np.testing.assert_array_equal(sub_vec.Gamma, sub_full.Gamma)
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"Sigma must be a scalar, \(3,\) variances "
        r"or a \(3, 3\) matrix, got shape \(2,\)",
    ):
        fpd.dfpd(A3, B3, [0.1, 0.2], 0.5)
    with pytest.raises(fpd.FPDValueError, match="Sigma must be positive definite"):
        fpd.dfpd(A3, B3, [0.1, -0.2, 0.3], 0.5)


# ---------------------------------------------------------------------------------------------
# Issue 10 item 7: the shared parsers


def test_shared_parsers():
    assert v.as_int(np.int32(4), "k", minimum=1) == 4
    for bad in (True, 2.0, "3", None, np.float64(1)):
        with pytest.raises(fpd.FPDArgumentError, match="k must be an integer"):
            v.as_int(bad, "k")
    with pytest.raises(fpd.FPDValueError, match="k must be >= 1, got 0"):
        v.as_int(0, "k", minimum=1)
    with pytest.raises(fpd.FPDValueError, match="k must be <= 3, got 4"):
        v.as_int(4, "k", maximum=3)
    assert v.as_dt(None) is True and v.as_dt(0.5) == 0.5 and v.as_dt(None, default=2) == 2
    for bad in (0, -1.0, False, "1", np.nan, np.inf):
        with pytest.raises(fpd.FPDArgumentError, match="dt must be a positive sampling time"):
            v.as_dt(bad)
    np.testing.assert_array_equal(v.as_index_array(np.int64(2), "i", 3), [2])
    for bad, exc, match in [
        ([0.0, 1.0], fpd.FPDArgumentError, "integer indices"),
        ([True], fpd.FPDArgumentError, "integer indices"),
        ([[0, 1]], fpd.FPDArgumentError, "1-D sequence"),
        ([3], fpd.FPDValueError, r"must be in 0..2, got \[3\]"),
        ([-1], fpd.FPDValueError, r"must be in 0..2, got \[-1\]"),
        ([1, 1], fpd.FPDValueError, r"unique, got repeated \[1\]"),
        ([], fpd.FPDValueError, "at least one index"),
    ]:
        with pytest.raises(exc, match=match):
            v.as_index_array(bad, "i", 3)
    assert v.as_index_array([], "i", 3, allow_empty=True).size == 0
    assert v.as_initial_state([1, 2], "x0", 2).shape == (2,)
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"x0 must be \(2,\) or \(2, 5\), got shape "
        r"\(5, 2\)",
    ):
        v.as_initial_state(np.zeros((5, 2)), "x0", 2, runs=5)
    with pytest.raises(fpd.FPDArgumentError, match="x0 must be an array of real numbers"):
        v.as_initial_state(True, "x0", 1)
    assert v.as_labels(["a", "b"], "lab", 2, "x[{i}]") == ["a", "b"]
    with pytest.raises(fpd.FPDDimensionError, match="lab must list 3 labels, got 2"):
        v.as_labels(["a", "b"], "lab", 3, "x[{i}]")
    with pytest.raises(fpd.FPDArgumentError, match="lab must be a format string"):
        v.as_labels(3, "lab", 3, "x[{i}]")
    labels = ["u[0]", "d", "u[1]"]
    assert v.as_signal_indices(None, "ci", labels, 3) == [0, 1, 2]
    assert v.as_signal_indices(2, "ci", labels, 3) == [0, 1]
    assert v.as_signal_indices(-1, "ci", labels, 3) == [2]
    assert v.as_signal_indices(slice(0, 3, 2), "ci", labels, 3) == [0, 2]
    assert v.as_signal_indices(["u[1]", 0], "ci", labels, 3) == [2, 0]
    for bad, exc, match in [
        (["nope"], fpd.FPDValueError, "no signal named 'nope'"),
        ([5], fpd.FPDValueError, "offset 5 is not in 0..2"),
        ([0, "u[0]"], fpd.FPDValueError, "selects a signal twice"),
        (4, fpd.FPDValueError, "asks for more than the 3 signals"),
        ([1.5], fpd.FPDArgumentError, "signal names or integer offsets"),
        ({"a"}, fpd.FPDArgumentError, "None, an int, a slice"),
    ]:
        with pytest.raises(exc, match=match):
            v.as_signal_indices(bad, "ci", labels, 3)
    with pytest.raises(fpd.FPDArgumentError, match=r"f\(\) got unrecognized keyword\(s\): a, b"):
        v.check_keywords({"b": 1, "a": 2}, "f")
    with pytest.raises(fpd.FPDArgumentError, match="memory_limit must be an integer"):
        v.check_memory(10, "x", memory_limit=1.5)


# ---------------------------------------------------------------------------------------------
# U6: sizes whose memory would exceed the budget are refused with the estimate


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: fpd.cml_jacobian(10**10, 3.0, 0.33, sparse=True),
            r"cml_jacobian\(L=10000000000, sparse=True\) needs about 1.2e\+12 bytes",
        ),
        (lambda: fpd.cml_jacobian(10**5, 3.0, 0.33), r"cml_jacobian\(L=100000, sparse=False\)"),
        (
            lambda: fpd.coupled_map_lattice(10**10, 3.9, 0.33),
            r"coupled_map_lattice with L = "
            r"10000000000 sites",
        ),
        (
            lambda: fpd.pinning_matrix(10**9, [0, 1]),
            r"pinning_matrix\(L=1000000000, "
            r"sparse=False\)",
        ),
        (
            lambda: fpd.pinning_matrix(10**10, [0, 1], sparse=True),
            r"pinning_matrix\(L=10000000000, "
            r"sparse=True\)",
        ),
        (lambda: fpd.cml_jacobian(10**4, 3.0, 0.33, memory_limit=10**6), r"budget of 0.000931"),
    ],
)
def test_lattice_sizes_are_bounded(call, match):
    """U6: cml_jacobian(10**10, sparse=True) raised numpy's raw MemoryError."""
    with pytest.raises(fpd.SizeLimitError, match=match) as info:
        call()
    assert isinstance(info.value, MemoryError) and info.value.nbytes > info.value.limit

"""Fully probabilistic design from measured outputs: a Kalman front end for FPD.

The plant is only partly measured,

``x[k+1] = A x[k] + B u[k] + w[k]``,   ``y[k] = C x[k] + e[k]``,
``w ~ N(0, QN)``,   ``e ~ N(0, RN)``,

and the randomised controller is a pdf ``c(u[k] | d[k])`` of the data
``d[k] = (y[0..k], u[0..k-1])``: it may use the latest measurement ``y[k]``.

- :func:`fpd_output_design`: the optimal controller, ``N(-K xhat[k|k] + k0, controller_cov)``
  with the full-state FPD gain and covariance acting on the steady-state Kalman *filter*
  estimate ``xhat[k|k]``; an immutable :class:`OutputFPDDesign`.
- :func:`kalman_estimator`: that filter (or the one-step predictor python-control's
  ``create_estimator_iosystem`` uses) as a ``control.StateSpace`` with python-control's
  estimator conventions (inputs ``y`` then ``u``, outputs ``xhat``).
- :func:`create_fpd_output_iosystem`: the controller-with-estimator as one
  ``control.StateSpace`` (inputs ``xd, ud, y, v``, output ``u``) and the closed loop
  (inputs ``xd, ud, w, e, v``, outputs ``x, xhat, u``), assembled by
  :func:`output_feedback_loop` from any gain, controller covariance and linear estimator.
- :func:`evaluate_output_feedback` / :func:`output_feedback_kl_rate`: the stationary KL rate
  of *any* linear dynamic output-feedback controller, from the joint stationary covariance
  of plant and controller states.
- :func:`simulate_output_feedback`: seeded, vectorised Monte Carlo of a closed loop,
  identical to ``control.forced_response`` on the same noise, as ``control.TimeResponseData``.

Equations referred to in this module:

- (K1) filter (measurement update): ``xhat[k|k] = xhat[k|k-1] + M (y[k] - C xhat[k|k-1])``,
  ``M = P C' (C P C' + RN)^-1``, ``P = Cov(x[k] - xhat[k|k-1])`` (the a priori covariance);
- (K2) predictor (time update): ``xhat[k+1|k] = A xhat[k|k] + B u[k]``; with (K1),
  ``xhat[k+1|k] = (A - L C) xhat[k|k-1] + L y[k] + B u[k]``, ``L = A M`` (``control.dlqe``'s
  gain), and ``P = A P_f A' + QN``, ``P_f = (I - M C) P (I - M C)' + M RN M'`` (Joseph form);
- (F1) the FPD law ``u[k] = ud - K (xhat[k|k] - xd) + L_c v[k]``, ``L_c L_c' = controller_cov``
  (paper eq 21 with the optimal covariance, ``K`` from eqs 22-23);
- (D1) the output-feedback KL rate at the optimum ``D = D_fs + ½ tr(H K P_f K')``,
  ``H = inv(Gamma) + B' S B``;
- (D2) the joint stationary covariance ``Z = Acl Z Acl' + Bcl W Bcl'`` of plant and
  controller states, and the KL rate of any linear controller from it.
"""

import dataclasses
from typing import NamedTuple

import control
import numpy as np
import scipy.linalg

from .._progress import Progress
from ..design.fpd import FPDDesign, fpd_design
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, NotStabilizableError
from ..numerics.kl import gaussian_kl_constant, stationary_covariance
from ..numerics.linalg import logdet_spd, readonly, symmetrize
from ..numerics.riccati import STABILITY_MARGIN, is_schur_stable, solve_riccati
from ..numerics.validation import (
    as_matrix,
    as_real_array,
    as_rng,
    as_vector,
    check_option,
    spd_inverse,
)

__all__ = [
    "OutputFPDDesign",
    "fpd_output_design",
    "kalman_estimator",
    "kalman_gains",
    "KalmanGains",
    "create_fpd_output_iosystem",
    "output_feedback_loop",
    "OutputFeedbackEvaluation",
    "evaluate_output_feedback",
    "output_feedback_kl_rate",
    "simulate_output_feedback",
]

#: Default of ``max_order``: the largest closed loop (plant plus controller states) whose
#: dense stationary covariance :func:`evaluate_output_feedback` computes without being told to.
MAX_ORDER = 2000

ESTIMATOR_FORMS = ("filter", "predictor")

# Peak memory of the dense evaluation, in (N, N) float64 arrays: measured with tracemalloc
# at N = 500, 1000, 1500 (scipy's solve_discrete_lyapunov plus eigvals): 11.0 N^2 doubles.
_WORK_ARRAYS = 11


# ---------------------------------------------------------------------------------------------
# Argument parsing


def _labels(sys, attr, prefix, count):
    if isinstance(sys, control.StateSpace):
        labels = list(getattr(sys, attr))
        if len(labels) == count:
            return labels
    return [f"{prefix}[{i}]" for i in range(count)]


@dataclasses.dataclass(frozen=True)
class _Plant:
    """A validated measured plant: matrices, time step and signal labels."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: object
    states: list
    inputs: list
    outputs: list
    name: str


def _parse_plant(sys, name="sys"):
    """``sys`` (a discrete ``control.StateSpace`` with ``D = 0``) or ``(A, B, C)``."""
    if isinstance(sys, control.StateSpace):
        if control.isctime(sys, strict=True):
            raise FPDArgumentError(
                f"{name} must be a discrete-time system (dt != 0), got a "
                f"continuous-time one; discretise it first, e.g. "
                f"control.c2d({name}, Ts)"
            )
        A, B, C, dt = sys.A, sys.B, sys.C, sys.dt
        names = (f"{name}.A", f"{name}.B", f"{name}.C")
        if np.any(np.asarray(sys.D) != 0):
            raise FPDValueError(
                f"{name}.D must be zero, got max |{name}.D| = {np.max(np.abs(sys.D)):.3g}: a "
                f"measurement y[k] = C x[k] + D u[k] with u[k] computed from y[k] is an "
                f"algebraic loop"
            )
        sysname = sys.name
    elif isinstance(sys, (control.LTI, control.InputOutputSystem)):
        raise FPDArgumentError(
            f"{name} must be a control.StateSpace or a tuple (A, B, C), got "
            f"{type(sys).__name__}; convert it with control.ss({name})"
        )
    elif isinstance(sys, (tuple, list)) and len(sys) == 3:
        (A, B, C), dt, names, sysname = sys, True, ("A", "B", "C"), "plant"
    else:
        raise FPDArgumentError(
            f"{name} must be a control.StateSpace or a tuple (A, B, C), got {type(sys).__name__}"
        )
    A = as_matrix(A, names[0])
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"{names[0]} must be square, got {A.shape}")
    n = A.shape[0]
    B = as_matrix(B, names[1], (n, None))
    C = as_matrix(C, names[2], (None, n))
    return _Plant(
        A,
        B,
        C,
        True if dt is None else dt,
        _labels(sys, "state_labels", "x", n),
        _labels(sys, "input_labels", "u", B.shape[1]),
        _labels(sys, "output_labels", "y", C.shape[0]),
        sysname,
    )


def _check_dt(dt, other, name):
    """The common discrete time step of the plant and ``name`` (``True``: unspecified)."""
    if control.isctime(other, strict=True):
        raise FPDArgumentError(f"{name} must be discrete-time, got a continuous-time system")
    odt = other.dt
    if dt is True or dt is None:
        return odt if odt is not None else True
    if odt is True or odt is None or np.isclose(odt, dt):
        return dt
    raise FPDArgumentError(f"{name} has dt = {odt} but the plant has dt = {dt}")


def _split_args(args, func):
    """``(sys, *rest)`` or ``(A, B, C, *rest)`` -> (plant object, rest)."""
    if not args:
        raise FPDArgumentError(f"{func}() needs a system sys or the matrices A, B, C")
    if isinstance(args[0], (control.LTI, control.InputOutputSystem)):
        return args[0], args[1:]
    if len(args) < 3:
        raise FPDArgumentError(
            f"{func}() needs A, B and C (or a system sys), got {len(args)} positional arguments"
        )
    return tuple(args[:3]), args[3:]


# ---------------------------------------------------------------------------------------------
# The design


@dataclasses.dataclass(frozen=True, eq=False)
class OutputFPDDesign:
    """An immutable output-feedback FPD design, as returned by :func:`fpd_output_design`.

    The optimal randomised controller is ``u[k] ~ N(-K xhat[k|k] + k0, controller_cov)`` with
    ``xhat[k|k]`` the steady-state Kalman *filter* estimate (K1).

    Attributes
    ----------
    design : FPDDesign
        The full-state design (``K``, ``k0``, ``S``, ``M``, ``controller_cov``, and
        ``kl_rate``, the full-state rate, with ``noise_cov = QN``).
    C : (p, n) ndarray
        Output matrix.
    QN, RN : (n, n), (p, p) ndarray
        Covariances of the process noise ``w`` and the measurement noise ``e``.
    kalman_gain : (n, p) ndarray
        Filter gain ``M`` of (K1): ``xhat[k|k] = xhat[k|k-1] + M (y[k] - C xhat[k|k-1])``.
    predictor_gain : (n, p) ndarray
        ``L = A M``, the gain of the one-step predictor (K2); ``control.dlqe``'s ``L``.
    prior_cov : (n, n) ndarray
        ``P = Cov(x[k] - xhat[k|k-1])``, stationary; ``control.dlqe``'s ``P``.
    posterior_cov : (n, n) ndarray
        ``P_f = Cov(x[k] - xhat[k|k])``, stationary.
    estimator_poles : (n,) ndarray
        Eigenvalues of ``A - L C`` (``control.dlqe``'s ``E``).
    kl_rate : float
        Stationary KL rate of the output-feedback loop (D1), see :func:`fpd_output_design`.
    """

    design: FPDDesign
    C: np.ndarray
    QN: np.ndarray
    RN: np.ndarray
    kalman_gain: np.ndarray
    predictor_gain: np.ndarray
    prior_cov: np.ndarray
    posterior_cov: np.ndarray
    estimator_poles: np.ndarray
    kl_rate: float

    def __post_init__(self):
        for f in (
            "C",
            "QN",
            "RN",
            "kalman_gain",
            "predictor_gain",
            "prior_cov",
            "posterior_cov",
            "estimator_poles",
        ):
            object.__setattr__(self, f, readonly(getattr(self, f)))

    # The full-state design's fields, for python-control-like access.
    A = property(lambda self: self.design.A, doc="(n, n) ndarray: plant matrix.")
    B = property(lambda self: self.design.B, doc="(n, m) ndarray: input matrix.")
    K = property(lambda self: self.design.K, doc="(m, n) ndarray: mean gain on the estimate.")
    k0 = property(lambda self: self.design.k0, doc="(m,) ndarray: feedforward offset.")
    S = property(lambda self: self.design.S, doc="(n, n) ndarray: control Riccati solution.")
    Sigma = property(lambda self: self.design.Sigma, doc="(n, n) ndarray: ideal state cov.")
    Gamma = property(lambda self: self.design.Gamma, doc="(m, m) ndarray: ideal control cov.")
    controller_cov = property(
        lambda self: self.design.controller_cov, doc="(m, m) ndarray: ``inv(inv(Gamma) + B' S B)``."
    )
    dt = property(lambda self: self.design.dt, doc="float or True: time step.")

    @property
    def kl_rate_full_state(self):
        """float: the full-state KL rate ``D_fs`` (``design.kl_rate``, noise ``QN``)."""
        return self.design.kl_rate

    @property
    def poles(self):
        """(2n,) ndarray: closed-loop poles, ``eig(A - B K)`` then ``eig(A - L C)``."""
        return np.concatenate([self.design.E, self.estimator_poles])

    @property
    def nstates(self):
        """Number of plant states ``n``."""
        return self.design.A.shape[0]

    @property
    def ninputs(self):
        """Number of plant inputs ``m``."""
        return self.design.B.shape[1]

    @property
    def noutputs(self):
        """Number of measurements ``p``."""
        return self.C.shape[0]

    def __repr__(self):
        return (
            f"OutputFPDDesign(n={self.nstates}, m={self.ninputs}, p={self.noutputs}, "
            f"kl_rate={self.kl_rate:.6g}, kl_rate_full_state={self.kl_rate_full_state:.6g})"
        )


class KalmanGains(NamedTuple):
    """The steady-state Kalman filter of :func:`kalman_gains` (shapes for ``n`` states,
    ``p`` measurements)."""

    #: (n, p) filter gain ``M`` of (K1).
    kalman_gain: np.ndarray
    #: (n, p) predictor gain ``L = A M`` (``control.dlqe``'s ``L``).
    predictor_gain: np.ndarray
    #: (n, n) a priori error covariance ``P`` (``control.dlqe``'s ``P``).
    prior_cov: np.ndarray
    #: (n, n) a posteriori error covariance ``P_f``.
    posterior_cov: np.ndarray
    #: (n,) eigenvalues of ``A - L C`` (``control.dlqe``'s ``E``).
    poles: np.ndarray


def kalman_gains(A, C, QN, RN, *, method=None, what="the plant"):
    """Steady-state Kalman filter of ``x' = A x + w``, ``y = C x + e``, both forms.

    The dual DARE of ``control.dlqe`` (``(A', C')`` with weights ``QN``, ``RN``), solved by
    :func:`fpd_control.numerics.riccati.solve_riccati` with its scaling, refinement and acceptance
    checks; the result equals ``control.dlqe(A, I, C, QN, RN)`` plus the filter gain and the
    a posteriori covariance. Arguments are assumed validated (``QN``, ``RN`` SPD): this is
    the building block of :func:`fpd_output_design` and of local filters.

    Parameters
    ----------
    A : (n, n) ndarray
    C : (p, n) ndarray
    QN, RN : (n, n), (p, p) ndarray
        Process and measurement noise covariances.
    method : {None, 'slycot', 'scipy'}
        Riccati solver.
    what : str
        How messages name the plant, e.g. ``"subsystem 3"``.

    Returns
    -------
    KalmanGains

    Raises
    ------
    NotStabilizableError
        ``(A, C)`` is not detectable; the message names the unobservable unstable eigenvalue.
    DesignError
        The Riccati equation could not be solved for another reason.

    Examples
    --------
    >>> import numpy as np, control
    >>> from fpd_control.output.feedback import kalman_gains
    >>> A, C = np.array([[1.1, 0.2], [0.0, 0.9]]), np.array([[1.0, 0.0]])
    >>> g = kalman_gains(A, C, 0.1 * np.eye(2), np.array([[0.05]]))
    >>> L, P, E = control.dlqe(A, np.eye(2), C, 0.1 * np.eye(2), [[0.05]])
    >>> bool(np.allclose(g.predictor_gain, L) and np.allclose(A @ g.kalman_gain, L))
    True
    """
    n = A.shape[0]
    try:
        # control.dlqe's own equation: the DARE of the dual pair (A', C') with weights QN, RN
        Kd, P, E = solve_riccati(
            A.T,
            C.T,
            QN,
            RN,
            method=method,
            what=f"the Kalman filter's dual pair (A', C') of {what}",
        )
    except NotStabilizableError as exc:
        lam = exc.eigenvalue
        raise NotStabilizableError(
            f"(A, C) of {what} is not detectable: the eigenvalue {complex(lam):.6g} of A "
            f"(|lambda| = {abs(lam):.6g} >= 1 - {STABILITY_MARGIN:g}) is unobservable from C, "
            f"so no estimator can track that mode",
            eigenvalue=lam,
        ) from None
    L = Kd.T  # L = A P C' (C P C' + RN)^-1
    M = np.linalg.solve(symmetrize(C @ P @ C.T + RN), C @ P).T  # (K1) M = P C' (CPC'+RN)^-1
    IMC = np.eye(n) - M @ C
    P_f = symmetrize(IMC @ P @ IMC.T + M @ RN @ M.T)  # (K2) Joseph form, PSD
    return KalmanGains(M, L, symmetrize(P), P_f, E)


def fpd_output_design(
    *args, Sigma=None, Gamma=None, QN=None, RN=None, ideal_state=None, ideal_input=None, method=None
):
    """Fully probabilistic design of the optimal randomised controller from measured outputs.

    ``fpd_output_design(sys, Sigma, Gamma, QN, RN)`` or
    ``fpd_output_design(A, B, C, Sigma, Gamma, QN, RN)`` (the covariances may also be given
    by keyword), for ``x[k+1] = A x[k] + B u[k] + w[k]``, ``y[k] = C x[k] + e[k]``.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant with ``D = 0``; its outputs are the measurements. Alternatively
        ``A, B, C``.
    Sigma : (n, n) array_like
        Covariance of the ideal state pdf ``N(ideal_state, Sigma)`` (SPD).
    Gamma : (m, m) array_like
        Covariance of the ideal controller pdf ``N(ideal_input, Gamma)`` (SPD).
    QN : (n, n) array_like
        Covariance of the process noise ``w`` (SPD; it also sets the KL rate).
    RN : (p, p) array_like
        Covariance of the measurement noise ``e`` (SPD).
    ideal_state, ideal_input : (n,), (m,) array_like, optional
        Means of the ideal pdfs; default 0 (regulation).
    method : {None, 'slycot', 'scipy'}, optional
        Riccati solver for both DAREs, passed to :func:`control.dare`.

    Returns
    -------
    OutputFPDDesign
        ``design`` (the full-state FPD), the Kalman gains and error covariances, and
        ``kl_rate``, the stationary KL rate of the output-feedback loop.

    Raises
    ------
    FPDArgumentError
        Wrong kind of argument, continuous time, a covariance missing or given twice.
    FPDDimensionError
        Incompatible shapes.
    FPDValueError
        NaN/Inf, a covariance not SPD, ``sys.D != 0``.
    NotStabilizableError
        ``(A, B)`` not stabilisable, or ``(A, C)`` not detectable (the message says which
        eigenvalue).

    Notes
    -----
    **Which estimate.** ``u[k]`` may use ``y[k]``, so the controller acts on the *filter*
    (a posteriori) estimate ``xhat[k|k]`` of (K1), not on the one-step *prediction*
    ``xhat[k|k-1]`` that ``control.dlqe``'s gain ``L`` and
    ``control.create_estimator_iosystem`` produce. The design returns both gains
    (``kalman_gain = M``, ``predictor_gain = L = A M``); :func:`kalman_estimator` builds
    either form, and the closed loop of :func:`create_fpd_output_iosystem` uses the filter.

    **The KL divergence minimised.** The divergence of the closed-loop joint pdf of
    ``(x[1..H], y[0..H-1], u[0..H-1])`` from the ideal pdf that has the same initial pdf, the
    same sensor pdf ``N(C x, RN)`` (the sensor is not designed), the ideal state pdf
    ``N(x_r, Sigma)`` for ``x[k+1]`` and the ideal controller pdf ``N(u_r, Gamma)``. The
    sensor factors cancel, leaving paper eq (3) with the data ``d[k]`` in place of ``x[k]``:
    ``sum_k E[ln s(x[k+1] | x[k], u[k]) / I_s(x[k+1]) + ln c(u[k] | d[k]) / I_c(u[k])]``.

    **Certainty equivalence is exact.** Given ``d[k]``, ``x[k] ~ N(xhat[k|k], P_f[k])``, and
    given ``(d[k], u[k])`` the next filtered estimate is
    ``xhat[k+1|k+1] ~ N(A xhat[k|k] + B u[k], P[k+1] - P_f[k+1])`` (the innovation is
    independent of the past). The Kalman covariances depend neither on the data nor on the
    controller (``u[k]`` is known to the filter, whatever pdf it was drawn from). Suppose the
    cost-to-go from ``k+1`` is ``½ xhat'[k+1|k+1] M[k+1] xhat[k+1|k+1] - h' xhat + kappa``
    (true at the horizon). Then the paper's ``beta`` of eq (7) becomes, for regulation,

    ``beta(u, d[k]) = ½ (A xhat[k|k] + B u)' S[k] (A xhat[k|k] + B u) + c[k]``,
    ``S[k] = M[k+1] + inv(Sigma)`` (the control Riccati matrix; ``P`` is the filter's),

    where ``c[k] = ½ tr(A' inv(Sigma) A P_f[k]) + ½ tr(M[k+1] (P[k+1] - P_f[k+1]))`` plus the
    full-state constant does not depend on ``u`` or on the data. This is the full-state
    ``beta`` with ``x[k]`` replaced by ``xhat[k|k]``, so the minimiser
    ``c* ∝ I_c exp(-beta)`` (eq 7) is ``N(-K xhat[k|k] + k0, inv(inv(Gamma) + B' S[k] B))``:
    the full-state gain, and the full-state optimal covariance ``controller_cov`` (not the
    paper's ``Gamma``, and not enlarged by the estimation error, which only adds the
    constant ``c[k]``), and ``M[k]`` obeys the full-state recursion (eqs 22-23). With
    ideal means the linear term ``h`` follows the full-state recursion the same way.

    **The optimal rate (D1).** In the stationary limit the per-step optimum is
    ``D = D_fs + ½ tr(A'inv(Sigma)A P_f) + ½ tr(M (P - P_f)) - ½ tr(M QN)``; with
    ``P = A P_f A' + QN`` and ``A'SA - M = K' H K``, ``H = inv(Gamma) + B'SB``:

    ``D = D_fs + ½ tr(H K P_f K')``,

    ``D_fs`` the full-state rate with plant noise ``QN``. :func:`output_feedback_kl_rate`
    computes the same number independently, from the joint stationary covariance (D2).
    A controller acting on the prediction ``xhat[k|k-1]`` (ignoring ``y[k]``) gets
    ``D_fs + ½ tr(H K P K')``, larger by ``½ tr(H K (P - P_f) K')``.

    **Where this is approximate.** The derivation is exact for the time-varying Kalman filter
    started from a Gaussian prior of ``x[0]``. The design is stationary: its filter is exact
    from the start only if that prior has covariance ``prior_cov``; from any other prior
    (e.g. a known ``x[0]`` with the filter started at 0) the steady-state filter is
    suboptimal during the transient, its error covariance converging geometrically (as the
    squares of ``estimator_poles``). The stationary KL rate is unaffected; the finite-time
    divergence is not minimal. It is also exact only for the linear Gaussian model with
    known matrices and independent white ``w``, ``e`` (no cross-covariance).

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> sys = control.ss(A, B, [[1.0, 0.0]], 0, dt=1)          # one sensor
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> L, P, E = control.dlqe(A, np.eye(2), sys.C, 0.1 * np.eye(2), [[0.05]])
    >>> bool(np.allclose(d.predictor_gain, L) and np.allclose(d.prior_cov, P))
    True
    >>> bool(d.kl_rate > d.kl_rate_full_state)       # measuring less costs KL
    True
    >>> ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    >>> D = fpd.output_feedback_kl_rate(sys, ctrl, Sigma=d.Sigma, Gamma=d.Gamma, QN=d.QN,
    ...                                 RN=d.RN)
    >>> bool(np.isclose(D, d.kl_rate, rtol=1e-10))   # (D1) == the Lyapunov route (D2)
    True
    """
    plant_arg, rest = _split_args(args, "fpd_output_design")
    plant = _parse_plant(plant_arg)
    values = dict(Sigma=Sigma, Gamma=Gamma, QN=QN, RN=RN)
    if len(rest) > 4:
        raise FPDArgumentError(
            f"fpd_output_design() takes (sys, Sigma, Gamma, QN, RN) or "
            f"(A, B, C, Sigma, Gamma, QN, RN); got {len(args)} positional "
            f"arguments"
        )
    for key, value in zip(values, rest, strict=False):
        if values[key] is not None:
            raise FPDArgumentError(
                f"fpd_output_design() got {key} both positionally and by keyword"
            )
        values[key] = value
    missing = [k for k, v in values.items() if v is None]
    if missing:
        raise FPDArgumentError(f"fpd_output_design() needs {', '.join(missing)}")
    A, B, C = plant.A, plant.B, plant.C
    n, p = A.shape[0], C.shape[0]
    QN_ = as_matrix(values["QN"], "QN", (n, n), spd=True)
    RN_ = as_matrix(values["RN"], "RN", (p, p), spd=True)
    design = fpd_design(
        A,
        B,
        values["Sigma"],
        values["Gamma"],
        noise_cov=QN_,
        ideal_state=ideal_state,
        ideal_input=ideal_input,
        method=method,
    )
    if plant.dt is not True:  # fpd_design(A, B, ...) cannot know the step
        design = dataclasses.replace(design, dt=float(plant.dt))
    M, L, P, P_f, E = kalman_gains(A, C, QN_, RN_, method=method)
    # (D1) D = D_fs + ½ tr(H K P_f K'), H = Γ⁻¹ + B'SB (the optimal controller's precision)
    H = symmetrize(spd_inverse(design.Gamma, "Gamma")[1] + B.T @ design.S @ B)
    kl = design.kl_rate + 0.5 * float(np.sum(H * (design.K @ P_f @ design.K.T)))
    return OutputFPDDesign(
        design=design,
        C=C,
        QN=QN_,
        RN=RN_,
        kalman_gain=M,
        predictor_gain=L,
        prior_cov=P,
        posterior_cov=P_f,
        estimator_poles=E,
        kl_rate=float(kl),
    )


# ---------------------------------------------------------------------------------------------
# python-control systems


def kalman_estimator(
    design,
    *,
    form="filter",
    name=None,
    measurement_labels=None,
    control_labels=None,
    estimate_labels="xhat[{i}]",
):
    """The steady-state Kalman estimator of a design as a ``control.StateSpace``.

    python-control's estimator conventions (:func:`control.create_estimator_iosystem`):
    inputs the measurements ``y`` then the controls ``u``, outputs the estimate ``xhat``;
    so it can be passed as ``estimator=`` to :func:`control.create_statefbk_iosystem`.

    Parameters
    ----------
    design : OutputFPDDesign
        The design whose Kalman gains to use.
    form : {'filter', 'predictor'}
        ``'filter'`` (default): outputs ``xhat[k|k]`` (K1), the estimate the FPD controller
        needs; its state is the prediction ``xhat[k|k-1]`` and its output depends directly on
        ``y[k]`` (``D = [M, 0]``). ``'predictor'``: outputs ``xhat[k|k-1]`` (K2), the form of
        ``control.create_estimator_iosystem`` (at its steady state), with ``D = 0``.
    name : str, optional
        System name.
    measurement_labels, control_labels : list of str, optional
        Input labels; default ``y[i]`` and ``u[j]``.
    estimate_labels : str or list of str
        Output labels, a format string in ``i`` or a list; default ``'xhat[{i}]'``.

    Returns
    -------
    control.StateSpace
        ``xhat_prior' = (A - L C) xhat_prior + L y + B u`` with output
        ``(I - M C) xhat_prior + M y`` (filter) or ``xhat_prior`` (predictor); states
        ``xhat_prior[i]``.

    Raises
    ------
    FPDArgumentError
        ``design`` is not an :class:`OutputFPDDesign`, ``form`` unknown.
    FPDDimensionError
        Label lists of the wrong length.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> est = fpd.kalman_estimator(d)
    >>> est.input_labels, est.output_labels
    (['y[0]', 'u[0]'], ['xhat[0]', 'xhat[1]'])
    >>> ctrl, clsys = control.create_statefbk_iosystem(sys, d.K, estimator=est)
    >>> bool(np.allclose(np.sort_complex(clsys.poles()), np.sort_complex(d.poles)))
    True
    """
    if not isinstance(design, OutputFPDDesign):
        raise FPDArgumentError(
            f"design must be an OutputFPDDesign (from fpd_output_design), "
            f"got {type(design).__name__}"
        )
    check_option(form, "form", ESTIMATOR_FORMS)
    A, B, C = design.A, design.B, design.C
    (n, m), p = B.shape, C.shape[0]
    M, L = design.kalman_gain, design.predictor_gain
    y_labels = _label_list(measurement_labels, "measurement_labels", "y[{i}]", p)
    u_labels = _label_list(control_labels, "control_labels", "u[{i}]", m)
    xhat_labels = _label_list(estimate_labels, "estimate_labels", "xhat[{i}]", n)
    Ae = A - L @ C  # (K2)
    Be = np.hstack([L, B])
    if form == "filter":
        Ce, De = np.eye(n) - M @ C, np.hstack([M, np.zeros((n, m))])  # (K1)
    else:
        Ce, De = np.eye(n), np.zeros((n, p + m))
    return control.ss(
        Ae,
        Be,
        Ce,
        De,
        design.dt,
        inputs=y_labels + u_labels,
        outputs=xhat_labels,
        states=[f"xhat_prior[{i}]" for i in range(n)],
        name=name,
    )


def _psd_factor(G, name):
    """``L`` with ``L L' = G`` for a symmetric PSD ``G``: Cholesky, or ``V sqrt(lambda)`` when
    ``G`` is singular; an error naming ``name`` when ``G`` has a negative eigenvalue."""
    try:
        return np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(G)
        if lam.min() < -1e-12 * max(1.0, abs(lam).max()):
            raise FPDValueError(
                f"{name} must be positive semi-definite, got smallest eigenvalue {lam.min():.3g}"
            ) from None
        return V * np.sqrt(np.clip(lam, 0, None))


def _label_list(labels, name, default, count):
    labels = default if labels is None else labels
    if isinstance(labels, str):
        return [labels.format(i=i) for i in range(count)]
    labels = list(labels)
    if len(labels) != count or not all(isinstance(s, str) for s in labels):
        raise FPDDimensionError(
            f"{name} must be a format string or {count} strings, got {labels!r}"
        )
    return labels


def _loop_matrices(A, B, C, F, Gc, H, Dc, q):
    """Closed loop of the plant ``(A, B, C)`` and the controller ``(F, Gc, H, Dc)`` whose
    inputs are ``[r (q); y (p); v (m)]``: equation (D2).

    Returns ``Acl``, ``Bcl`` (inputs ``[r; w; e; v]``) and ``T``, ``Du`` with
    ``u = T z + Du [r; w; e; v]``, ``z = [x; xi]``.
    """
    (n, m), p, nc = B.shape, C.shape[0], F.shape[0]
    Gr, Gy, Gv = Gc[:, :q], Gc[:, q : q + p], Gc[:, q + p :]
    Dr, Dy, Dv = Dc[:, :q], Dc[:, q : q + p], Dc[:, q + p :]
    # y = C x + e,  u = H xi + D_r r + D_y y + D_v v,  x' = A x + B u + w,
    # xi' = F xi + G_r r + G_y y + G_v v
    Acl = np.block([[A + B @ Dy @ C, B @ H], [Gy @ C, F]])
    Bcl = np.block([[B @ Dr, np.eye(n), B @ Dy, B @ Dv], [Gr, np.zeros((nc, n)), Gy, Gv]])
    T = np.hstack([Dy @ C, H])
    Du = np.hstack([Dr, np.zeros((m, n)), Dy, Dv])
    return Acl, Bcl, T, Du


def output_feedback_loop(sys, K, controller_cov, estimator, *, name=None, ctrl_name=None):
    """The randomised law ``u = ud - K (xhat - xd) + L_c v`` on any estimator, with its loop.

    The one place the output-feedback loop is assembled, from the plant, a mean gain, a
    controller covariance and any linear estimator: :func:`create_fpd_output_iosystem` calls
    it with an FPD design and its Kalman filter.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C)
        The plant (discrete, ``D = 0``); its labels name the signals.
    K : (m, n) array_like
        Mean gain on the estimate.
    controller_cov : (m, m) array_like
        Covariance of ``u`` given the data, symmetric positive semi-definite (0 gives a
        deterministic controller, e.g. LQG); ``L_c`` is its Cholesky factor (or, when
        singular, its symmetric square root).
    estimator : control.StateSpace
        Inputs ``[y (p); u (m)]``, outputs ``xhat (n)`` (python-control's convention), no
        direct feedthrough from ``u``.
    name, ctrl_name : str, optional
        Names of the closed loop and of the controller.

    Returns
    -------
    ctrl, clsys : control.StateSpace
        As :func:`create_fpd_output_iosystem` (without ``clsys.noise_cov``, which needs the
        noise covariances).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Wrong kinds, shapes or values; ``controller_cov`` not PSD; an estimator with direct
        feedthrough from ``u`` (an algebraic loop).

    Notes
    -----
    The systems are written down as state-space matrices, with the closed loop of (D2) that
    :func:`evaluate_output_feedback` also uses, not built by :func:`control.interconnect`,
    which obtains a linear interconnection by linearising it numerically (one evaluation of
    the whole loop per state and input): for a 250-state plant with its Kalman filter it took
    5.4 s here against 0.05 s for the matrices. The test suite checks both constructions
    give the same systems. An estimator whose state
    labels collide with the plant's (such as the default ``x[i]``) gets states ``xi[i]``.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> lqg, _ = fpd.output_feedback_loop(sys, d.K, 0.0, fpd.kalman_estimator(d))
    >>> fpd.output_feedback_kl_rate(sys, lqg, Sigma=d.Sigma, Gamma=d.Gamma, QN=d.QN, RN=d.RN)
    inf
    """
    plant = _parse_plant(sys)
    A, B, C = plant.A, plant.B, plant.C
    (n, m), p = B.shape, C.shape[0]
    K = as_matrix(K, "K", (m, n))
    noise_gain = _psd_factor(
        as_matrix(controller_cov, "controller_cov", (m, m), symmetric=True), "controller_cov"
    )
    if not isinstance(estimator, control.StateSpace):
        raise FPDArgumentError(
            f"estimator must be a linear control.StateSpace with inputs [y ({p}); u ({m})] and "
            f"outputs xhat ({n}), got {type(estimator).__name__} (python-control's "
            f"create_estimator_iosystem is a time-varying NonlinearIOSystem: use "
            f"kalman_estimator(design, form='predictor') for its steady-state form)"
        )
    if estimator.ninputs != p + m or estimator.noutputs != n:
        raise FPDDimensionError(
            f"estimator must have {p + m} inputs [y; u] and {n} outputs "
            f"xhat, got {estimator.ninputs} inputs and "
            f"{estimator.noutputs} outputs"
        )
    dt = _check_dt(plant.dt, estimator, "estimator")
    if np.any(np.asarray(estimator.D)[:, p:] != 0):
        raise FPDValueError(
            "estimator's output must not depend directly on u (D[:, p:] != 0): "
            "u is computed from it, an algebraic loop"
        )

    Ae, Be, Ce, De = (
        np.asarray(X, float) for X in (estimator.A, estimator.B, estimator.C, estimator.D)
    )
    ne = Ae.shape[0]
    Be, Ce = Be.reshape(ne, p + m), Ce.reshape(n, ne)
    Be_y, Be_u, De_y = Be[:, :p], Be[:, p:], De[:, :p]
    # (F1) u = ud - K (xhat - xd) + L_c v with xhat = Ce xi + De_y y, the estimator driven by
    # u: one controller with inputs [xd; ud; y; v]
    F = Ae - Be_u @ K @ Ce
    Gc = np.hstack([Be_u @ K, Be_u, Be_y - Be_u @ K @ De_y, Be_u @ noise_gain])
    H = -K @ Ce
    Dc = np.hstack([K, np.eye(m), -K @ De_y, noise_gain])
    xd, ud = [f"xd[{i}]" for i in range(n)], [f"ud[{j}]" for j in range(m)]
    v = [f"v[{j}]" for j in range(m)]
    est_states = list(estimator.state_labels)
    if set(est_states) & set(plant.states) or len(set(est_states)) < len(est_states):
        est_states = [f"xi[{i}]" for i in range(ne)]  # e.g. default 'x[i]'
    ctrl = control.ss(
        F,
        Gc,
        H,
        Dc,
        dt,
        inputs=xd + ud + plant.outputs + v,
        outputs=plant.inputs,
        states=est_states,
        name=ctrl_name,
    )
    # (D2) closed loop, states [x; xi], outputs [x; xhat; u]
    Acl, Bcl, T, Du = _loop_matrices(A, B, C, F, Gc, H, Dc, n + m)
    Ccl = np.vstack([np.hstack([np.eye(n), np.zeros((n, ne))]), np.hstack([De_y @ C, Ce]), T])
    Dcl = np.vstack(
        [
            np.zeros((n, Bcl.shape[1])),
            np.hstack([np.zeros((n, 2 * n + m)), De_y, np.zeros((n, m))]),
            Du,
        ]
    )
    clsys = control.ss(
        Acl,
        Bcl,
        Ccl,
        Dcl,
        dt,
        inputs=xd + ud + [f"w[{i}]" for i in range(n)] + [f"e[{k}]" for k in range(p)] + v,
        outputs=plant.states + list(estimator.output_labels) + plant.inputs,
        states=plant.states + est_states,
        name=name,
    )
    return ctrl, clsys


def create_fpd_output_iosystem(sys, design, *, estimator=None, name=None, ctrl_name=None):
    """The output-feedback FPD controller and its closed loop with the plant.

    Mirrors :func:`control.create_statefbk_iosystem` with an estimator, with the
    trajectory-generation pattern ``u = ud - K (xhat - xd) + L_c v`` (F1).

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C)
        The plant the design was made for (its labels name the signals).
    design : OutputFPDDesign
        From :func:`fpd_output_design`.
    estimator : control.StateSpace, optional
        A linear estimator with inputs ``[y; u]`` and outputs ``xhat`` (python-control's
        convention); default ``kalman_estimator(design)``, the filter form (K1).
    name, ctrl_name : str, optional
        Names of the closed loop and of the controller.

    Returns
    -------
    ctrl : control.StateSpace
        The controller with its estimator, one system: inputs ``xd[i]``, ``ud[j]``, the
        plant's output labels (``y``), ``v[j]`` (standard-normal controller noise); outputs
        the plant's input labels (``u``); states the estimator's (``xhat_prior[i]``).
        ``control.interconnect([sys, ctrl])`` closes the loop by name.
    clsys : control.StateSpace
        The closed loop: inputs ``xd``, ``ud``, ``w[i]`` (process noise, added to the
        state), ``e[k]`` (measurement noise), ``v[j]``; outputs the state ``x``, the
        estimate ``xhat`` and ``u``; states the plant's then the estimator's.
        ``clsys.noise_cov`` is the covariance ``blockdiag(QN, RN, I)`` of ``[w; e; v]``,
        which :func:`simulate_output_feedback` uses by default.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``design`` or ``estimator``, mismatched time steps.
    FPDDimensionError
        ``sys`` or ``estimator`` of the wrong size.
    FPDValueError
        ``sys`` is not the plant of ``design``; an estimator with direct feedthrough from ``u``.

    Notes
    -----
    The FPD mean ``-K xhat + k0`` of a design with ideal means is the law with ``xd = 0``,
    ``ud = design.k0`` (zero for regulation). Later, the same loop will be
    ``create_fpd_iosystem(sys, design, estimator=...)``; this function builds it from the
    design and the estimator with :func:`output_feedback_loop`.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    >>> ctrl.input_labels
    ['xd[0]', 'xd[1]', 'ud[0]', 'y[0]', 'v[0]']
    >>> clsys.output_labels
    ['x[0]', 'x[1]', 'xhat[0]', 'xhat[1]', 'u[0]']
    >>> bool(np.allclose(np.sort_complex(clsys.poles()), np.sort_complex(d.poles)))
    True
    """
    if not isinstance(design, OutputFPDDesign):
        raise FPDArgumentError(
            f"design must be an OutputFPDDesign (from fpd_output_design), "
            f"got {type(design).__name__}"
        )
    plant = _parse_plant(sys)
    for label, X, Y in (
        ("A", plant.A, design.A),
        ("B", plant.B, design.B),
        ("C", plant.C, design.C),
    ):
        if X.shape != Y.shape or not np.allclose(X, Y, rtol=1e-12, atol=0):
            raise FPDValueError(
                f"sys is not the plant of design: its {label} differs from design.{label}"
            )
    plant_arg = sys
    if plant.dt is True and design.dt is not True:  # bare matrices: the design's step
        plant_arg = control.ss(plant.A, plant.B, plant.C, 0, design.dt)
    if estimator is None:
        estimator = kalman_estimator(design)
    ctrl, clsys = output_feedback_loop(
        plant_arg, design.K, design.controller_cov, estimator, name=name, ctrl_name=ctrl_name
    )
    clsys.noise_cov = scipy.linalg.block_diag(design.QN, design.RN, np.eye(design.ninputs))
    return ctrl, clsys


# ---------------------------------------------------------------------------------------------
# The KL rate of any linear output-feedback controller


@dataclasses.dataclass(frozen=True, eq=False)
class OutputFeedbackEvaluation:
    """Stationary statistics of a linear output-feedback loop (:func:`evaluate_output_feedback`).

    Attributes
    ----------
    kl_rate : float
        Stationary KL rate (D2); ``inf`` when the loop is not Schur stable or the
        controller covariance is singular.
    stable : bool
        ``spectral_radius <= 1 - STABILITY_MARGIN``.
    spectral_radius : float
        Of the closed-loop matrix ``Acl`` (plant and controller states).
    closed_loop_A : (n + nc, n + nc) ndarray
        ``Acl``, states ``[x; xi]``.
    joint_cov : (n + nc, n + nc) ndarray or None
        Stationary covariance ``Z`` of ``[x; xi]`` (``None`` when unstable).
    state_cov : (n, n) ndarray or None
        ``Cov(x)``, the upper-left block of ``joint_cov``.
    control_cov : (m, m) ndarray or None
        ``Cov(u)`` (mean part plus ``controller_cov``).
    controller_cov : (m, m) ndarray
        ``G = D_v D_v'``, the covariance of ``u`` given the data.
    state_mean, control_mean : (n,), (m,) ndarray or None
        Stationary means of ``x`` and ``u``.
    """

    kl_rate: float
    stable: bool
    spectral_radius: float
    closed_loop_A: np.ndarray
    joint_cov: np.ndarray | None
    state_cov: np.ndarray | None
    control_cov: np.ndarray | None
    controller_cov: np.ndarray
    state_mean: np.ndarray | None
    control_mean: np.ndarray | None


def _as_order_limit(max_order):
    if isinstance(max_order, bool) or not isinstance(max_order, (int, np.integer)) or max_order < 1:
        raise FPDArgumentError(f"max_order must be a positive integer, got {max_order!r}")
    return int(max_order)


def evaluate_output_feedback(
    sys,
    controller,
    *,
    Sigma,
    Gamma,
    QN,
    RN,
    reference=None,
    ideal_state=None,
    ideal_input=None,
    max_order=MAX_ORDER,
):
    """Stationary covariances and KL rate of a linear dynamic output-feedback controller.

    The loop is ``x' = A x + B u + w``, ``y = C x + e`` with the controller

    ``xi' = F xi + G_r r + G_y y + G_v v``,   ``u = H xi + D_r r + D_y y + D_v v``,

    ``v ~ N(0, I_m)`` its own noise and ``r`` constant references. Its pdf given the data
    ``d[k] = (y[0..k], u[0..k-1])`` is ``c(u | d) = N(H xi + D_r r + D_y y, D_v D_v')``.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C)
        The plant (discrete, ``D = 0``): ``n`` states, ``m`` inputs, ``p`` outputs.
    controller : control.StateSpace
        ``(F, [G_r, G_y, G_v], H, [D_r, D_y, D_v])``: inputs the ``q >= 0`` references, then
        the ``p`` measurements, then ``m`` noise inputs (the convention of
        :func:`create_fpd_output_iosystem`'s ``ctrl``); ``m`` outputs.
    Sigma, Gamma : (n, n), (m, m) array_like
        Covariances of the ideal state and controller pdfs (SPD).
    QN, RN : (n, n), (p, p) array_like
        Covariances of ``w`` and ``e`` (SPD).
    reference : (q,) array_like, optional
        Constant values of the reference inputs; default 0.
    ideal_state, ideal_input : (n,), (m,) array_like, optional
        Ideal means; default 0.
    max_order : int
        Largest ``n + nc`` (plant plus controller states) evaluated; default
        :data:`MAX_ORDER`. The cost is O((n + nc)^3) time and about
        ``11 (n + nc)^2`` doubles of memory.

    Returns
    -------
    OutputFeedbackEvaluation

    Raises
    ------
    FPDArgumentError
        ``controller`` not a discrete ``control.StateSpace``, time steps differ, bad
        ``max_order``.
    FPDDimensionError
        Sizes that do not fit; a loop larger than ``max_order`` (the message gives the memory).
    FPDValueError
        NaN/Inf, covariances not SPD, a loop whose covariance overflows.

    Notes
    -----
    **Which KL divergence.** The per-step limit of the divergence between the closed-loop
    joint pdf of ``(x[1..H], y[0..H-1], u[0..H-1])`` and the ideal with the same initial and
    sensor pdfs, ``I_s(x[k+1]) = N(x_r, Sigma)`` and ``I_c(u[k]) = N(u_r, Gamma)``. It is the
    stationary expectation of the one-step divergence of
    ``f(x[k+1], u[k] | x[k], d[k]) = s(x[k+1] | x[k], u[k]) c(u[k] | d[k])`` from
    ``I_s(x[k+1]) I_c(u[k])``, conditioned on the state and on the controller's data. For
    this the controller's state must be a function of the data: it sees ``v`` only through
    ``u`` (``G_v = E D_v``), which holds whenever ``D_v`` is invertible.

    **Formula (D2).** With ``z = [x; xi]``,
    ``Acl = [[A + B D_y C, B H], [G_y C, F]]``, ``Bcl = [[I, B D_y, B D_v], [0, G_y, G_v]]``
    acting on ``[w; e; v]`` of covariance ``W = blockdiag(QN, RN, I)``, the stationary
    covariance solves ``Z = Acl Z Acl' + Bcl W Bcl'``. Then ``Px = Z[:n, :n]``, the mean
    control ``mu = T z + D_r r + D_y e`` with ``T = [D_y C, H]`` has covariance
    ``Pmu = T Z T' + D_y RN D_y'``, ``G = D_v D_v'``, and

    ``D = ½[tr(inv(Sigma) QN) - n + ln|Sigma| - ln|QN|] + ½ tr(inv(Sigma) (Px - QN))
    + ½ (xbar - x_r)' inv(Sigma) (xbar - x_r)
    + ½[tr(inv(Gamma) G) - m + ln|Gamma| - ln|G| + tr(inv(Gamma) Pmu)
    + (ubar - u_r)' inv(Gamma) (ubar - u_r)]``,

    ``xbar``, ``ubar`` the stationary means. With ``C = I``, ``RN -> 0`` and the static
    controller ``u = -K y + L_c v`` it tends to :func:`fpd_control.kl_rate`. ``D = inf`` when
    ``Acl`` is not Schur stable (spectral radius above ``1 - STABILITY_MARGIN``) or ``G`` is
    singular (a deterministic controller: its pdf is not absolutely continuous with respect
    to the ideal's).

    **Cost.** Dense: one eigenvalue computation and one Lyapunov solve of order
    ``N = n + nc``, O(N^3) time (about 4 s at N = 1000 on a 2-core machine) and about
    ``11 N^2`` doubles of memory (measured).

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> ctrl, _ = fpd.create_fpd_output_iosystem(sys, d)
    >>> ev = fpd.evaluate_output_feedback(sys, ctrl, Sigma=d.Sigma, Gamma=d.Gamma, QN=d.QN,
    ...                                   RN=d.RN)
    >>> bool(ev.stable and np.isclose(ev.kl_rate, d.kl_rate, rtol=1e-10))
    True
    >>> Z = ev.joint_cov                             # [x; xhat_prior]: P = Cov(x - xhat_prior)
    >>> bool(np.allclose(Z[:2, :2] - Z[:2, 2:] - Z[2:, :2] + Z[2:, 2:], d.prior_cov))
    True
    """
    max_order = _as_order_limit(max_order)
    plant = _parse_plant(sys)
    A, B, C = plant.A, plant.B, plant.C
    (n, m), p = B.shape, C.shape[0]
    if not isinstance(controller, control.StateSpace):
        raise FPDArgumentError(
            f"controller must be a control.StateSpace with inputs [r; y "
            f"({p}); v ({m})] and {m} outputs u, got "
            f"{type(controller).__name__}"
        )
    _check_dt(plant.dt, controller, "controller")
    q = controller.ninputs - p - m
    if q < 0 or controller.noutputs != m:
        raise FPDDimensionError(
            f"controller must have inputs [r (q >= 0); y ({p}); v ({m})] and {m} outputs u, "
            f"got {controller.ninputs} inputs and {controller.noutputs} outputs"
        )
    nc = controller.nstates
    N = n + nc
    if N > max_order:
        gib = _WORK_ARRAYS * N * N * 8 / 2**30
        raise FPDDimensionError(
            f"the closed loop has n + nc = {n} + {nc} = {N} states, above max_order = "
            f"{max_order}: its dense stationary covariance needs about {gib:.3g} GiB of memory "
            f"({_WORK_ARRAYS} arrays of {N} x {N} doubles) and O(N^3) time; pass "
            f"max_order={N} to compute it anyway"
        )
    Sigma, Sigma_inv = spd_inverse(Sigma, "Sigma", n)
    Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", m)
    QN = as_matrix(QN, "QN", (n, n), spd=True)
    RN = as_matrix(RN, "RN", (p, p), spd=True)
    r = as_vector(reference, "reference", q)
    x_r = as_vector(ideal_state, "ideal_state", n)
    u_r = as_vector(ideal_input, "ideal_input", m)

    F = as_matrix(controller.A, "controller.A") if nc else np.zeros((0, 0))
    Bc = np.asarray(controller.B, float).reshape(nc, q + p + m)
    Cc = np.asarray(controller.C, float).reshape(m, nc)
    Dc = as_matrix(controller.D, "controller.D", (m, q + p + m))
    if not (np.all(np.isfinite(Bc)) and np.all(np.isfinite(Cc))):
        raise FPDValueError("controller.B and controller.C must be finite, got NaN or Inf")
    Dr, Dy, Dv = Dc[:, :q], Dc[:, q : q + p], Dc[:, q + p :]

    with np.errstate(over="ignore", invalid="ignore"):
        # (D2) z = [x; xi]:  z' = Acl z + Bcl [r; w; e; v],  u = T z + Du [r; w; e; v]
        Acl, Bcl, T, _ = _loop_matrices(A, B, C, F, Bc, Cc, Dc, q)
        Bn = Bcl[:, q:]  # the noise [w; e; v]
        W = Bn @ scipy.linalg.block_diag(QN, RN, np.eye(m)) @ Bn.T
    if not (np.all(np.isfinite(Acl)) and np.all(np.isfinite(W))):
        raise FPDValueError(
            "the closed loop overflows: the plant or controller matrices are too large"
        )
    G = symmetrize(Dv @ Dv.T)
    stable, rho = is_schur_stable(Acl)
    if not stable:
        return OutputFeedbackEvaluation(
            float("inf"), False, rho, Acl, None, None, None, G, None, None
        )
    with np.errstate(over="ignore", invalid="ignore"):
        Z = stationary_covariance(Acl, symmetrize(W))
    if not np.all(np.isfinite(Z)):
        raise FPDValueError(
            "the stationary covariance overflows: the closed loop is too "
            "close to instability or the noise too large"
        )
    P_x = Z[:n, :n]  # mu = T z + D_r r + D_y e
    P_mu = symmetrize(T @ Z @ T.T + Dy @ RN @ Dy.T)
    zbar = np.linalg.solve(np.eye(N) - Acl, Bcl[:, :q] @ r)
    xbar, ubar = zbar[:n], T @ zbar + Dr @ r
    dx, du = xbar - x_r, ubar - u_r
    try:
        logdet_G = logdet_spd(G)
    except np.linalg.LinAlgError:  # deterministic in some direction
        kl = float("inf")
    else:
        state = (
            gaussian_kl_constant(Sigma_inv, Sigma, QN)
            + 0.5 * np.sum(Sigma_inv * (P_x - QN))
            + 0.5 * dx @ Sigma_inv @ dx
        )
        ctrl = 0.5 * (
            np.sum(Gamma_inv * G)
            - m
            + logdet_spd(Gamma)
            - logdet_G
            + np.sum(Gamma_inv * P_mu)
            + du @ Gamma_inv @ du
        )
        kl = float(state + ctrl)
    return OutputFeedbackEvaluation(kl, True, rho, Acl, Z, P_x, symmetrize(P_mu + G), G, xbar, ubar)


def output_feedback_kl_rate(
    sys,
    controller,
    *,
    Sigma,
    Gamma,
    QN,
    RN,
    reference=None,
    ideal_state=None,
    ideal_input=None,
    max_order=MAX_ORDER,
):
    """Stationary KL rate of a linear output-feedback controller (``inf`` if unstable).

    ``evaluate_output_feedback(...).kl_rate``; see :func:`evaluate_output_feedback` for the
    controller's form, the divergence computed (D2) and the cost.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> kw = dict(Sigma=d.Sigma, Gamma=d.Gamma, QN=d.QN, RN=d.RN)
    >>> pred, _ = fpd.create_fpd_output_iosystem(
    ...     sys, d, estimator=fpd.kalman_estimator(d, form="predictor"))
    >>> bool(fpd.output_feedback_kl_rate(sys, pred, **kw) > d.kl_rate)   # ignores y[k]
    True
    >>> silent = control.ss([], [], [], np.zeros((1, 2)), dt=1)   # u = 0: A is unstable
    >>> fpd.output_feedback_kl_rate(sys, silent, **kw)
    inf
    """
    return evaluate_output_feedback(
        sys,
        controller,
        Sigma=Sigma,
        Gamma=Gamma,
        QN=QN,
        RN=RN,
        reference=reference,
        ideal_state=ideal_state,
        ideal_input=ideal_input,
        max_order=max_order,
    ).kl_rate


# ---------------------------------------------------------------------------------------------
# Simulation


def _positive_int(v, name):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise FPDArgumentError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def simulate_output_feedback(
    clsys,
    x0,
    steps,
    *,
    noise_cov=None,
    reference=None,
    n_runs=None,
    rng=None,
    noise=None,
    progress=False,
):
    """Seeded, vectorised Monte Carlo of a stochastic closed loop, all runs at once.

    The last ``nw`` inputs of ``clsys`` are white Gaussian noise of covariance ``noise_cov``
    (``[w; e; v]`` for :func:`create_fpd_output_iosystem`'s loop); the ``q`` inputs before
    them are references held at ``reference``. Each run is exactly
    ``control.forced_response(clsys, T, U[:, r], x0[r])`` on the same inputs.

    Parameters
    ----------
    clsys : control.StateSpace
        Discrete closed loop, e.g. the ``clsys`` of :func:`create_fpd_output_iosystem`.
    x0 : (nstates,) or (n_runs, nstates) array_like
        Initial state of the closed loop (plant states, then the estimator's: its initial
        state is the prior mean of ``x[0]``).
    steps : int
        Number of time steps; the result has ``steps + 1`` time points.
    noise_cov : (nw, nw) array_like, optional
        Covariance of the noise inputs (SPD); default ``clsys.noise_cov``.
    reference : (q,) or (q, steps + 1) array_like, optional
        Values of the reference inputs (``xd``, ``ud``), constant or per time point; default 0.
    n_runs : int, optional
        Number of runs; default 1, or that of ``noise`` or of a 2-D ``x0``.
    rng : None, int or numpy.random.Generator, optional
        Random source (``numpy.random.default_rng``; never the global RNG): one standard
        normal array ``(nw, n_runs, steps + 1)``, multiplied by the Cholesky factor of
        ``noise_cov``.
    noise : (nw, n_runs, steps + 1) array_like, optional
        Pre-sampled noise inputs (a 2-D array is one run); replaces sampling.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    control.TimeResponseData
        Multi-trace (one trace per run), python-control's layout: ``outputs``
        ``(noutputs, n_runs, steps + 1)``, ``states`` ``(nstates, n_runs, steps + 1)``,
        ``inputs`` ``(ninputs, n_runs, steps + 1)`` (references then the noise used), with
        ``clsys``'s labels. The noise of the last time point enters only the outputs there.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``clsys``, continuous time, no noise covariance, bad ``steps`` or
        ``n_runs``.
    FPDDimensionError
        Shapes of ``x0``, ``noise``, ``reference`` or ``noise_cov`` that do not fit.
    FPDValueError
        NaN/Inf, ``noise_cov`` not SPD.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], [[1.0, 0.0]], 0, dt=1)
    >>> d = fpd.fpd_output_design(sys, 0.1 * np.eye(2), [[0.5]], 0.1 * np.eye(2), [[0.05]])
    >>> ctrl, clsys = fpd.create_fpd_output_iosystem(sys, d)
    >>> x0 = [1.0, -1.0, 0.0, 0.0]                     # plant state, estimator at 0
    >>> res = fpd.simulate_output_feedback(clsys, x0, 40, n_runs=100, rng=0)
    >>> res.outputs.shape                              # x (2), xhat (2), u (1)
    (5, 100, 41)
    >>> one = control.forced_response(clsys, res.time, res.inputs[:, 7], x0)
    >>> bool(np.allclose(one.outputs, res.outputs[:, 7], rtol=0, atol=1e-12))
    True
    """
    if not isinstance(clsys, control.StateSpace):
        raise FPDArgumentError(
            f"clsys must be a closed-loop control.StateSpace, got {type(clsys).__name__}"
        )
    if control.isctime(clsys, strict=True):
        raise FPDArgumentError("clsys must be discrete-time, got a continuous-time system")
    steps = _positive_int(steps, "steps")
    if n_runs is not None:
        n_runs = _positive_int(n_runs, "n_runs")
    nz, nin = clsys.nstates, clsys.ninputs
    if noise_cov is None:
        noise_cov = getattr(clsys, "noise_cov", None)
        if noise_cov is None:
            raise FPDArgumentError(
                "noise_cov is needed: clsys carries no noise_cov attribute; "
                "pass the covariance of its noise inputs"
            )
    noise_cov = as_matrix(noise_cov, "noise_cov", spd=True)
    nw = noise_cov.shape[0]
    q = nin - nw
    if q < 0:
        raise FPDDimensionError(f"noise_cov is {noise_cov.shape} but clsys has only {nin} inputs")
    npts = steps + 1

    x0 = as_real_array(x0, "x0", "an array of real numbers")
    if x0.ndim not in (1, 2) or x0.shape[-1] != nz:
        states = ", ".join(clsys.state_labels)
        raise FPDDimensionError(
            f"x0 must be ({nz},) or (n_runs, {nz}), the closed loop's "
            f"states [{states}], got {x0.shape}"
        )
    if not np.all(np.isfinite(x0)):
        raise FPDValueError("x0 must be finite, got NaN or Inf entries")
    implied = [("n_runs", n_runs)] + ([("x0", x0.shape[0])] if x0.ndim == 2 else [])
    if noise is not None:
        noise = as_real_array(noise, "noise", "an array of real numbers")
        if noise.ndim == 2:
            noise = noise[:, np.newaxis]
        if noise.ndim != 3 or noise.shape[0] != nw or noise.shape[2] != npts:
            raise FPDDimensionError(f"noise must be ({nw}, n_runs, {npts}), got {noise.shape}")
        if not np.all(np.isfinite(noise)):
            raise FPDValueError("noise must be finite, got NaN or Inf entries")
        implied.append(("noise", noise.shape[1]))
    given = [(k, r) for k, r in implied if r is not None]
    runs = given[0][1] if given else 1
    for k, r in given:
        if r != runs:
            raise FPDDimensionError(f"{k} implies {r} runs but {given[0][0]} implies {runs}")
    if noise is None:
        z = as_rng(rng).standard_normal((nw, runs, npts))
        noise = np.einsum("ij,jrk->irk", np.linalg.cholesky(noise_cov), z)
    if reference is None:
        ref = np.zeros((q, npts))
    else:
        ref = as_real_array(reference, "reference", "an array of real numbers")
        if ref.ndim == 1 and ref.shape == (q,):
            ref = np.repeat(ref[:, None], npts, axis=1)
        if ref.shape != (q, npts) or not np.all(np.isfinite(ref)):
            raise FPDDimensionError(
                f"reference must be finite, ({q},) or ({q}, {npts}), got {np.shape(reference)}"
            )
    U = np.concatenate([np.broadcast_to(ref[:, None], (q, runs, npts)), noise], axis=0)

    A, B = np.asarray(clsys.A, float), np.asarray(clsys.B, float)
    Cs, Ds = np.asarray(clsys.C, float), np.asarray(clsys.D, float)
    Ut = U.transpose(2, 1, 0)  # (time, runs, inputs)
    X = np.empty((npts, runs, nz))
    X[0] = np.broadcast_to(x0, (runs, nz))
    drive = Ut @ B.T
    with Progress(steps, "simulate", enabled=progress) as bar:
        for k in range(steps):
            np.matmul(X[k], A.T, out=X[k + 1])  # z[k+1] = A z[k] + B u[k]
            X[k + 1] += drive[k]
            bar.update()
    Y = X @ Cs.T + Ut @ Ds.T  # y[k] = C z[k] + D u[k]
    dt = clsys.dt
    t = np.arange(npts) * (1.0 if dt is True or dt is None else float(dt))
    return control.TimeResponseData(
        t,
        Y.transpose(2, 1, 0),
        X.transpose(2, 1, 0),
        U,
        multi_trace=True,
        issiso=False,
        output_labels=list(clsys.output_labels),
        state_labels=list(clsys.state_labels),
        input_labels=list(clsys.input_labels),
        sysname=clsys.name,
        title=f"Monte Carlo of {clsys.name} ({runs} runs)",
    )

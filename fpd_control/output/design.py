"""The output-feedback FPD design: the full-state FPD law on the Kalman filter estimate.

:func:`fpd_output_design` returns an immutable :class:`OutputFPDDesign`: the optimal
controller ``N(-K xhat[k|k] + k0, controller_cov)`` with the full-state FPD gain and
covariance acting on the steady-state Kalman *filter* estimate ``xhat[k|k]`` (K1 of
:mod:`fpd_control.output.kalman`), and its stationary KL rate:

- (D1) the output-feedback KL rate at the optimum ``D = D_fs + ½ tr(H K P_f K')``,
  ``H = inv(Gamma) + B' S B``.
"""

import dataclasses

import numpy as np

from ..design.fpd import FPDDesign, fpd_design
from ..errors import FPDArgumentError
from ..numerics.linalg import readonly, symmetrize
from ..numerics.validation import (
    as_matrix,
    spd_inverse,
)
from .kalman import kalman_gains, parse_plant, split_plant_args

__all__ = ["OutputFPDDesign", "fpd_output_design"]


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
    plant_arg, rest = split_plant_args(args, "fpd_output_design")
    plant = parse_plant(plant_arg)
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

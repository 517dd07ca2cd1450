"""The stationary KL rate of any linear dynamic output-feedback controller.

:func:`evaluate_output_feedback` / :func:`output_feedback_kl_rate`: from the joint
stationary covariance of plant and controller states,

- (D2) ``Z = Acl Z Acl' + Bcl W Bcl'`` of plant and controller states, and the KL rate of
  any linear controller from it.
"""

import dataclasses

import control
import numpy as np
import scipy.linalg

from ..design.loop import check_discrete, common_dt
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.kl import gaussian_kl_constant, stationary_covariance
from ..numerics.linalg import logdet_spd, symmetrize
from ..numerics.riccati import is_schur_stable
from ..numerics.validation import (
    as_int,
    as_matrix,
    as_vector,
    spd_inverse,
)
from .kalman import parse_plant
from .loop import closed_loop_matrices

__all__ = [
    "MAX_ORDER",
    "OutputFeedbackEvaluation",
    "evaluate_output_feedback",
    "output_feedback_kl_rate",
]


#: Default of ``max_order``: the largest closed loop (plant plus controller states) whose
#: dense stationary covariance :func:`evaluate_output_feedback` computes without being told to.
MAX_ORDER = 2000


# Peak memory of the dense evaluation, in (N, N) float64 arrays: measured with tracemalloc
# at N = 500, 1000, 1500 (scipy's solve_discrete_lyapunov plus eigvals): 11.0 N^2 doubles.
_WORK_ARRAYS = 11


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
        The KL rate (D2), the stability verdict and spectral radius of ``Acl``, and the
        stationary covariances and means (``None`` when the loop is not stable).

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
    plant = parse_plant(sys)
    A, B, C = plant.A, plant.B, plant.C
    (n, m), p = B.shape, C.shape[0]
    F, Bc, Cc, Dc = _controller_matrices(controller, plant, max_order)
    q, N = Dc.shape[1] - p - m, n + F.shape[0]
    Sigma, Sigma_inv = spd_inverse(Sigma, "Sigma", n)
    Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", m)
    QN = as_matrix(QN, "QN", (n, n), spd=True)
    RN = as_matrix(RN, "RN", (p, p), spd=True)
    r = as_vector(reference, "reference", q)
    x_r = as_vector(ideal_state, "ideal_state", n)
    u_r = as_vector(ideal_input, "ideal_input", m)
    Dr, Dy, Dv = Dc[:, :q], Dc[:, q : q + p], Dc[:, q + p :]

    with np.errstate(over="ignore", invalid="ignore"):
        # (D2) z = [x; xi]:  z' = Acl z + Bcl [r; w; e; v],  u = T z + Du [r; w; e; v]
        Acl, Bcl, T, _ = closed_loop_matrices(A, B, C, F, Bc, Cc, Dc, q)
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


def _controller_matrices(controller, plant, max_order):
    """The controller's ``(F, [G_r, G_y, G_v], H, [D_r, D_y, D_v])``, checked: a discrete
    ``control.StateSpace`` on the plant's sampling time with inputs ``[r; y; v]``, ``m``
    outputs, finite matrices and a loop no larger than ``max_order``."""
    max_order = as_int(max_order, "max_order", minimum=1, expected="a positive integer")
    (n, m), p = plant.B.shape, plant.C.shape[0]
    if not isinstance(controller, control.StateSpace):
        raise FPDArgumentError(
            f"controller must be a control.StateSpace with inputs [r; y "
            f"({p}); v ({m})] and {m} outputs u, got "
            f"{type(controller).__name__}"
        )
    check_discrete(controller, "controller")
    common_dt([("sys", plant.dt), ("controller", controller.dt)])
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
    F = as_matrix(controller.A, "controller.A") if nc else np.zeros((0, 0))
    Bc = np.asarray(controller.B, float).reshape(nc, q + p + m)
    Cc = np.asarray(controller.C, float).reshape(m, nc)
    Dc = as_matrix(controller.D, "controller.D", (m, q + p + m))
    if not (np.all(np.isfinite(Bc)) and np.all(np.isfinite(Cc))):
        raise FPDValueError("controller.B and controller.C must be finite, got NaN or Inf")
    return F, Bc, Cc, Dc


def output_feedback_kl_rate(sys, controller, **options):
    """Stationary KL rate of a linear output-feedback controller (``inf`` if unstable).

    ``evaluate_output_feedback(sys, controller, **options).kl_rate``: the same keyword
    arguments (``Sigma``, ``Gamma``, ``QN``, ``RN``, ``reference``, ``ideal_state``,
    ``ideal_input``, ``max_order``); see :func:`evaluate_output_feedback` for the
    controller's form, the divergence computed (D2) and the cost.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C)
        The plant (discrete, ``D = 0``).
    controller : control.StateSpace
        The linear controller, in the form :func:`evaluate_output_feedback` takes.
    **options
        The keyword arguments of :func:`evaluate_output_feedback`: ``Sigma``, ``Gamma``,
        ``QN`` and ``RN`` (required), ``reference``, ``ideal_state``, ``ideal_input``,
        ``max_order``.

    Returns
    -------
    float
        The stationary KL rate (D2) of the loop from the ideal; ``inf`` when the loop is not
        Schur stable or the controller covariance is singular.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        As :func:`evaluate_output_feedback`.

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
    return evaluate_output_feedback(sys, controller, **options).kl_rate

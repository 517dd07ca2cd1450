"""The measured plant and its steady-state Kalman filter.

The plant ``x[k+1] = A x[k] + B u[k] + w[k]``, ``y[k] = C x[k] + e[k]``, ``w ~ N(0, QN)``,
``e ~ N(0, RN)``, parsed once (:func:`parse_plant`: a discrete ``control.StateSpace`` with
``D = 0`` or ``(A, B, C)``, with its signal labels), and :func:`kalman_gains`, the filter of
both forms:

- (K1) filter (measurement update): ``xhat[k|k] = xhat[k|k-1] + M (y[k] - C xhat[k|k-1])``,
  ``M = P C' (C P C' + RN)^-1``, ``P = Cov(x[k] - xhat[k|k-1])`` (the a priori covariance);
- (K2) predictor (time update): ``xhat[k+1|k] = A xhat[k|k] + B u[k]``; with (K1),
  ``xhat[k+1|k] = (A - L C) xhat[k|k-1] + L y[k] + B u[k]``, ``L = A M`` (``control.dlqe``'s
  gain), and ``P = A P_f A' + QN``, ``P_f = (I - M C) P (I - M C)' + M RN M'`` (Joseph form).
"""

import dataclasses
from typing import NamedTuple

import control
import numpy as np

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, NotStabilizableError
from ..numerics.linalg import symmetrize
from ..numerics.riccati import STABILITY_MARGIN, solve_riccati
from ..numerics.validation import (
    as_matrix,
)

__all__ = ["KalmanGains", "kalman_gains", "MeasuredPlant", "parse_plant", "split_plant_args"]


def _labels(sys, attr, prefix, count):
    if isinstance(sys, control.StateSpace):
        labels = list(getattr(sys, attr))
        if len(labels) == count:
            return labels
    return [f"{prefix}[{i}]" for i in range(count)]


@dataclasses.dataclass(frozen=True)
class MeasuredPlant:
    """A validated measured plant: matrices, time step and signal labels."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: object
    states: list
    inputs: list
    outputs: list
    name: str


def parse_plant(sys, name="sys"):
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
    return MeasuredPlant(
        A,
        B,
        C,
        True if dt is None else dt,
        _labels(sys, "state_labels", "x", n),
        _labels(sys, "input_labels", "u", B.shape[1]),
        _labels(sys, "output_labels", "y", C.shape[0]),
        sysname,
    )


def split_plant_args(args, func):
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


class KalmanGains(NamedTuple):
    """The steady-state Kalman filter of :func:`kalman_gains`.

    Shapes for ``n`` states and ``p`` measurements.

    Attributes
    ----------
    kalman_gain : (n, p) ndarray
        Filter gain ``M`` of (K1).
    predictor_gain : (n, p) ndarray
        Predictor gain ``L = A M`` (``control.dlqe``'s ``L``).
    prior_cov : (n, n) ndarray
        A priori error covariance ``P`` (``control.dlqe``'s ``P``).
    posterior_cov : (n, n) ndarray
        A posteriori error covariance ``P_f``.
    poles : (n,) ndarray
        Eigenvalues of ``A - L C`` (``control.dlqe``'s ``E``).
    """

    kalman_gain: np.ndarray
    predictor_gain: np.ndarray
    prior_cov: np.ndarray
    posterior_cov: np.ndarray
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
        State matrix of the plant (the network matrix, or a window model).
    C : (p, n) ndarray
        Output matrix: one row per measurement.
    QN, RN : (n, n), (p, p) ndarray
        Process and measurement noise covariances.
    method : {None, 'slycot', 'scipy'}
        Riccati solver.
    what : str
        How messages name the plant, e.g. ``"subsystem 3"``.

    Returns
    -------
    KalmanGains
        The filter and predictor gains, the a priori and a posteriori error covariances and
        the predictor's poles.

    Raises
    ------
    NotStabilizableError
        ``(A, C)`` is not detectable; the message names the unobservable unstable eigenvalue.
    DesignError
        The Riccati equation could not be solved for another reason.

    Examples
    --------
    >>> import numpy as np, control
    >>> from fpd_control.output.kalman import kalman_gains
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

"""The output-feedback controller and closed loop as python-control systems.

- :func:`kalman_estimator`: the Kalman filter (or the one-step predictor python-control's
  ``create_estimator_iosystem`` uses) as a ``control.StateSpace`` with python-control's
  estimator conventions (inputs ``y`` then ``u``, outputs ``xhat``).
- :func:`output_feedback_loop`: the randomised law on any linear estimator, as one
  controller (inputs ``xd, ud, y, v``, output ``u``) and its closed loop (inputs
  ``xd, ud, w, e, v``, outputs ``x, xhat, u``);
- :func:`create_fpd_output_iosystem`: that loop for an :class:`OutputFPDDesign` and its
  Kalman filter.

Equations: (F1) the FPD law ``u[k] = ud - K (xhat[k|k] - xd) + L_c v[k]``,
``L_c L_c' = controller_cov`` (paper eq 21 with the optimal covariance, ``K`` from eqs
22-23); (D2) the closed loop of plant and controller states, :func:`closed_loop_matrices`.
"""

from typing import NamedTuple

import control
import numpy as np
import scipy.linalg

from ..design.loop import (
    check_discrete,
    check_signal_names,
    common_dt,
    controller_name,
    loop_name,
    signal_labels,
)
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.validation import (
    as_labels,
    as_matrix,
    as_name,
    check_option,
)
from .design import OutputFPDDesign
from .kalman import parse_plant

__all__ = ["kalman_estimator", "output_feedback_loop", "create_fpd_output_iosystem"]


ESTIMATOR_FORMS = ("filter", "predictor")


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
        ``design`` is not an :class:`OutputFPDDesign`, ``form`` unknown, ``name`` not a
        string.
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
    name = as_name(name)
    A, B, C = design.A, design.B, design.C
    (n, m), p = B.shape, C.shape[0]
    M, L = design.kalman_gain, design.predictor_gain
    y_labels = as_labels(measurement_labels, "measurement_labels", p, "y[{i}]")
    u_labels = as_labels(control_labels, "control_labels", m, "u[{i}]")
    xhat_labels = as_labels(estimate_labels, "estimate_labels", n, "xhat[{i}]")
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


def closed_loop_matrices(A, B, C, F, Gc, H, Dc, q):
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
    name : str, optional
        Name of the controller (python-control's meaning); the closed loop is named
        ``sys.name + '_' + name``.
    ctrl_name : str, optional
        Deprecated alias of ``name``.

    Returns
    -------
    ctrl, clsys : control.StateSpace
        As :func:`create_fpd_output_iosystem` (without ``clsys.noise_cov``, which needs the
        noise covariances).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Wrong kinds, shapes or values; ``controller_cov`` not PSD; an estimator with direct
        feedthrough from ``u`` (an algebraic loop); a plant label that names one of the
        loop's own signals (:class:`FPDArgumentError`).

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
    ctrl_name = controller_name(name, ctrl_name, "output_feedback_loop")
    plant = parse_plant(sys)
    (n, m), p = plant.B.shape, plant.C.shape[0]
    K = as_matrix(K, "K", (m, n))
    noise_gain = _psd_factor(
        as_matrix(controller_cov, "controller_cov", (m, m), symmetric=True), "controller_cov"
    )
    dt = _check_estimator(estimator, plant)
    law = _law_matrices(estimator, K, noise_gain, p)
    labels = _loop_labels(plant, estimator)
    ctrl = control.ss(
        law.F,
        law.G,
        law.H,
        law.D,
        dt,
        inputs=labels.xd + labels.ud + plant.outputs + labels.v,
        outputs=plant.inputs,
        states=labels.estimator_states,
        name=ctrl_name,
    )
    # (D2) closed loop, states [x; xi], outputs [x; xhat; u]
    Acl, Bcl, T, Du = closed_loop_matrices(
        plant.A, plant.B, plant.C, law.F, law.G, law.H, law.D, n + m
    )
    ne = law.F.shape[0]
    Ccl = np.vstack(
        [np.hstack([np.eye(n), np.zeros((n, ne))]), np.hstack([law.De_y @ plant.C, law.Ce]), T]
    )
    Dcl = np.vstack(
        [
            np.zeros((n, Bcl.shape[1])),
            np.hstack([np.zeros((n, 2 * n + m)), law.De_y, np.zeros((n, m))]),
            Du,
        ]
    )
    clsys = control.ss(
        Acl,
        Bcl,
        Ccl,
        Dcl,
        dt,
        inputs=labels.xd + labels.ud + labels.w + labels.e + labels.v,
        outputs=plant.states + labels.xhat + plant.inputs,
        states=plant.states + labels.estimator_states,
        name=loop_name(plant.name, ctrl.name),
    )
    return ctrl, clsys


def _check_estimator(estimator, plant):
    """A linear discrete estimator with inputs ``[y; u]``, outputs ``xhat``, no direct
    feedthrough from ``u``, on the plant's sampling time (returned)."""
    (n, m), p = plant.B.shape, plant.C.shape[0]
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
    check_discrete(estimator, "estimator")
    dt = common_dt([("sys", plant.dt), ("estimator", estimator.dt)])
    if np.any(np.asarray(estimator.D)[:, p:] != 0):
        raise FPDValueError(
            "estimator's output must not depend directly on u (D[:, p:] != 0): "
            "u is computed from it, an algebraic loop"
        )
    return dt


class _Law(NamedTuple):
    """The controller ``(F, G, H, D)`` with inputs ``[xd; ud; y; v]`` of law (F1) on an
    estimator ``(Ae, [Be_y, Be_u], Ce, [De_y, 0])``."""

    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    D: np.ndarray
    Ce: np.ndarray
    De_y: np.ndarray


def _law_matrices(estimator, K, noise_gain, p):
    """(F1) ``u = ud - K (xhat - xd) + L_c v`` with ``xhat = Ce xi + De_y y``, the estimator
    driven by ``u``: one controller with inputs ``[xd; ud; y; v]``."""
    m, n = K.shape
    Ae, Be, Ce, De = (
        np.asarray(X, float) for X in (estimator.A, estimator.B, estimator.C, estimator.D)
    )
    ne = Ae.shape[0]
    Be, Ce = Be.reshape(ne, p + m), Ce.reshape(n, ne)
    Be_y, Be_u, De_y = Be[:, :p], Be[:, p:], De[:, :p]
    F = Ae - Be_u @ K @ Ce
    G = np.hstack([Be_u @ K, Be_u, Be_y - Be_u @ K @ De_y, Be_u @ noise_gain])
    D = np.hstack([K, np.eye(m), -K @ De_y, noise_gain])
    return _Law(F, G, -K @ Ce, D, Ce, De_y)


class _LoopLabels(NamedTuple):
    """The labels the output-feedback loop adds to the plant's."""

    xd: list
    ud: list
    w: list
    e: list
    v: list
    xhat: list
    estimator_states: list


def _loop_labels(plant, estimator):
    """The loop's signal labels, checked: every label names one signal."""
    (n, m), p = plant.B.shape, plant.C.shape[0]
    est_states = list(estimator.state_labels)
    if set(est_states) & set(plant.states) or len(set(est_states)) < len(est_states):
        est_states = signal_labels("xi", len(est_states))  # e.g. default 'x[i]'
    labels = _LoopLabels(
        signal_labels("xd", n),
        signal_labels("ud", m),
        signal_labels("w", n),
        signal_labels("e", p),
        signal_labels("v", m),
        list(estimator.output_labels),
        est_states,
    )
    check_signal_names(  # the signals of interconnect([sys, ctrl]) and of clsys's inputs
        [
            ("the reference inputs xd, ud", labels.xd + labels.ud),
            ("the process noise w", labels.w),
            ("the measurement noise e", labels.e),
            ("the controller noise v", labels.v),
            ("the plant's outputs (sys.output_labels)", plant.outputs),
            ("the plant's inputs (sys.input_labels)", plant.inputs),
        ],
        hint=_RENAME,
    )
    check_signal_names(  # clsys's outputs
        [
            ("the plant's states (sys.state_labels)", plant.states),
            ("the estimator's outputs (the estimate xhat)", labels.xhat),
            ("the plant's inputs (sys.input_labels)", plant.inputs),
        ],
        hint=_RENAME,
    )
    return labels


_RENAME = (
    "give the plant other labels (control.ss(..., inputs=..., outputs=..., states=...)) or "
    "the estimator other output labels (kalman_estimator(design, estimate_labels=...))"
)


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
    name : str, optional
        Name of the controller (python-control's meaning); the closed loop is named
        ``sys.name + '_' + name``.
    ctrl_name : str, optional
        Deprecated alias of ``name``.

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
        Wrong kind of ``design`` or ``estimator``, mismatched time steps (the message lists
        every system's ``dt``), a plant label that names one of the loop's own signals.
    FPDDimensionError
        ``sys`` or ``estimator`` of the wrong size.
    FPDValueError
        ``sys`` is not the plant of ``design``; an estimator with direct feedthrough from ``u``.

    Notes
    -----
    The FPD mean ``-K xhat + k0`` of a design with ideal means is the law with ``xd = 0``,
    ``ud = design.k0`` (zero for regulation). The loop is built by
    :func:`output_feedback_loop` with the labels, names and checks of every loop of the
    package (:mod:`fpd_control.design.loop`): a plant label that names one of the loop's own
    signals (``xd``, ``ud``, ``w``, ``e``, ``v``, ``xhat``) is refused, since python-control
    would connect or merge the two.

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
    plant = parse_plant(sys)
    for label, X, Y in (
        ("A", plant.A, design.A),
        ("B", plant.B, design.B),
        ("C", plant.C, design.C),
    ):
        if X.shape != Y.shape or not np.allclose(X, Y, rtol=1e-12, atol=0):
            raise FPDValueError(
                f"sys is not the plant of design: its {label} differs from design.{label}"
            )
    name = controller_name(name, ctrl_name, "create_fpd_output_iosystem")
    dt = common_dt(
        [("sys", plant.dt), ("design", design.dt)],
        hint="design from this plant (fpd_output_design(sys, ...)), or give sys the "
        f"design's sampling time dt = {design.dt!r}",
    )
    # one sampling time, the plant's labels and name (bare matrices: 'plant')
    plant_sys = control.ss(
        plant.A,
        plant.B,
        plant.C,
        0,
        dt,
        states=plant.states,
        inputs=plant.inputs,
        outputs=plant.outputs,
        name=plant.name,
    )
    if estimator is None:
        estimator = kalman_estimator(design)
    ctrl, clsys = output_feedback_loop(
        plant_sys, design.K, design.controller_cov, estimator, name=name
    )
    clsys.noise_cov = scipy.linalg.block_diag(design.QN, design.RN, np.eye(design.ninputs))
    return ctrl, clsys

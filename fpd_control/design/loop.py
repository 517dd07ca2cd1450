"""Closed loops of a plant and a randomised controller, built one way.

Every closed loop of the package is assembled by the one mechanism of this module:

- **signal labels**: the reference inputs ``xd[i]``, ``ud[j]`` (python-control's
  trajectory-generation pattern), the process noise ``w[i]`` (added to the plant state),
  the measurement noise ``e[k]``, the standard-normal controller noise ``v[j]`` and the
  constant input ``'one'`` (:data:`~fpd_control.design.controller.OFFSET_INPUT`); the plant
  keeps its own labels for its states, inputs and outputs;
- **names**: ``name`` names the controller (python-control's meaning), the closed loop is
  ``sys.name + '_' + ctrl.name`` (:func:`controller_name`, :func:`loop_name`);
- **checks**: one sampling time for every system of the loop (:func:`common_dt`), and one
  source for every named signal (:func:`check_signal_names`): python-control connects
  signals by name, so two signals with one label would close another loop than the
  designed one.

:func:`create_fpd_iosystem` builds the state-feedback loop (optionally on an estimator)
with :func:`control.interconnect`; the output-feedback loop of
:func:`fpd_control.output.loop.output_feedback_loop` uses the same labels, names and checks
and writes its matrices directly.
"""

import warnings
from typing import NamedTuple

import control
import numpy as np

from ..errors import (
    FPDArgumentError,
    FPDDimensionError,
    GainShapeError,
    UnsupportedOptionError,
)
from ..numerics.validation import (
    as_integral_action,
    as_labels,
    as_matrix,
    as_name,
    as_signal_indices,
    check_keywords,
    check_option,
    split_system,
)
from .controller import FPDController
from .fpd import FPDDesign, fpd_design

__all__ = [
    "create_fpd_iosystem",
    "check_signal_names",
    "common_dt",
    "controller_name",
    "loop_name",
    "signal_labels",
]


# ---------------------------------------------------------------------------------------------
# The shared mechanism: labels, names, checks


def signal_labels(prefix, count):
    """Labels ``prefix[0] .. prefix[count - 1]`` of a group of loop signals.

    Examples
    --------
    >>> signal_labels("w", 2)
    ['w[0]', 'w[1]']
    """
    return [f"{prefix}[{i}]" for i in range(count)]


def controller_name(name, ctrl_name, func):
    """The controller's name: ``name`` (python-control's meaning), or the deprecated
    ``ctrl_name`` (with a ``FutureWarning``) when only that is given."""
    if ctrl_name is not None:
        warnings.warn(
            f"{func}(ctrl_name=...) is deprecated: name names the controller, as in "
            "control.create_statefbk_iosystem",
            FutureWarning,
            stacklevel=3,
        )
        if name is None:
            name = ctrl_name
    return as_name(name)


def loop_name(plant_name, ctrl_name):
    """The closed loop's name, python-control's ``sys.name + '_' + ctrl.name``."""
    return f"{plant_name}_{ctrl_name}"


def check_discrete(system, what):
    """Refuse a continuous-time ``system`` (``what`` names it in the message)."""
    if control.isctime(system, strict=True):
        raise FPDArgumentError(f"{what} must be discrete-time, got a continuous-time system")


def common_dt(systems, *, hint=None):
    """The one sampling time of the systems of a loop.

    Parameters
    ----------
    systems : list of (str, float or True or None)
        Each system's name, as the message should say it, and its ``dt`` (``True`` or
        ``None``: discrete with an unspecified step, which fits any).
    hint : str, optional
        What to do about a mismatch; default: give the second system the first one's ``dt``.

    Returns
    -------
    float or True

    Raises
    ------
    FPDArgumentError
        Two different sampling times; the message lists every system's ``dt``.

    Examples
    --------
    >>> common_dt([("sys", True), ("estimator", 0.1)])
    0.1
    """
    fixed = [(what, dt) for what, dt in systems if dt is not None and dt is not True]
    if not fixed:
        return True
    first, dt0 = fixed[0]
    for what, dt in fixed[1:]:
        if not np.isclose(dt, dt0):
            listed = ", ".join(f"{w} has dt = {d!r}" for w, d in systems)
            todo = hint or f"build {what} with dt = {dt0!r}, the sampling time of {first}"
            raise FPDArgumentError(
                f"the systems of the loop must share one sampling time, but {listed}; {todo}"
            )
    return dt0


def check_signal_names(groups, *, hint):
    """Refuse a loop in which one label names two signals.

    python-control connects the systems of a loop by signal name: a plant input called
    like the controller noise ``v[0]`` is driven by it, a plant output called like a
    control ``u[0]`` closes an algebraic loop, and duplicate labels are merged. Every label
    must therefore name one signal.

    Parameters
    ----------
    groups : list of (str, list of str)
        What each group of signals is (``"the plant's inputs (sys.input_labels)"``) and its
        labels.
    hint : str
        What to rename, for the message.

    Raises
    ------
    FPDArgumentError
        Some label names two signals; the message lists each clashing label and what it
        names.

    Examples
    --------
    >>> import fpd_control as fpd
    >>> try:
    ...     check_signal_names([("the plant's inputs", ["u[0]", "v[0]"]),
    ...                         ("the controller noise", ["v[0]"])], hint="rename them")
    ... except fpd.FPDArgumentError as exc:
    ...     "'v[0]' names the plant's inputs and the controller noise" in str(exc)
    True
    """
    owner, clashes = {}, {}
    for what, labels in groups:
        for label in labels:
            if label in owner:
                clashes.setdefault(label, [owner[label]]).append(what)
            else:
                owner[label] = what
    if clashes:
        listed = "; ".join(f"{s!r} names {' and '.join(w)}" for s, w in clashes.items())
        raise FPDArgumentError(
            f"signal labels clash: {listed}. python-control connects signals by name, so "
            f"this would close another loop than the designed one; {hint}"
        )


RENAME_HINT = (
    "give the plant other labels (control.ss(..., inputs=..., outputs=..., states=...)) or "
    "the controller's signals other names (xd_labels=, ud_labels=, inputs=, outputs=)"
)


# ---------------------------------------------------------------------------------------------
# The state-feedback loop

_UNSUPPORTED = {  # create_statefbk_iosystem options with no FPD meaning here, and why
    "feedfwd_gain": "the reference-gain pattern is not implemented; use xd/ud inputs",
    "gainsched_indices": "gain scheduling is not implemented (one linear FPD design)",
    "gainsched_method": "gain scheduling is not implemented (one linear FPD design)",
    "ref_labels": "the reference-gain pattern is not implemented; use xd_labels/ud_labels",
    "params": "the FPD controller is linear and has no parameters",
}


class _ControllerSpec(NamedTuple):
    """What the controller implements: a design's law, or a given gain and covariance."""

    K: np.ndarray
    k0: np.ndarray
    cov: np.ndarray
    C_int: np.ndarray
    design: FPDDesign | None
    #: (n, n) process-noise covariance the closed loop carries as ``clsys.noise_cov``.
    noise_cov: np.ndarray | None


def create_fpd_iosystem(
    sys,
    *args,
    gain=None,
    controller_cov=None,
    estimator=None,
    integral_action=None,
    xd_labels=None,
    ud_labels=None,
    control_indices=None,
    state_indices=None,
    name=None,
    inputs=None,
    outputs=None,
    states=None,
    controller_type=None,
    feedfwd_pattern="trajgen",
    ctrl_name=None,
    **options,
):
    """Create the randomised FPD controller and its closed loop with the plant.

    Mirrors :func:`control.create_statefbk_iosystem` (trajectory-generation pattern)::

        ctrl, clsys = create_fpd_iosystem(sys, Sigma, Gamma, **design_options)
        ctrl, clsys = create_fpd_iosystem(sys, design)                # an FPDDesign
        ctrl, clsys = create_fpd_iosystem(sys, gain=K, controller_cov=G)
        ctrl, clsys = create_fpd_iosystem(A, B, Sigma, Gamma, **design_options)

    The controller is ``u = ud - K (x - xd) + k0 + L v`` with ``L L' = controller_cov``
    and ``v ~ N(0, I)``.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant ``x' = A x + B u + w``. Without an ``estimator`` its outputs at
        ``state_indices`` must be its states (``C = I``, ``D = 0`` there). Alternatively the
        matrices ``A, B`` (then the plant has outputs ``x[i]`` and inputs ``u[j]``).
    Sigma, Gamma : array_like
        The ideal covariances, designed with :func:`~fpd_control.fpd_design`.
    design : FPDDesign
        A stationary design of ``sys`` instead.
    gain : (m, n) array_like, optional
        A gain instead of a design (with ``controller_cov``): any randomised linear state
        feedback ``N(-K x, controller_cov)``.
    controller_cov : (m, m) array_like, optional
        Its covariance (required with ``gain``).
    estimator : control.InputOutputSystem, optional
        A system whose outputs (at ``state_indices``) are the state estimate the controller
        uses, e.g. :func:`control.create_estimator_iosystem`'s; its inputs connect by name to
        the plant's outputs and inputs. The closed loop then contains it. Needed when the
        plant's outputs are not its states.
    integral_action : (k, n) array_like, optional
        Integrators ``z_{t+1} = z_t + C (x_t - xd_t)``, as in
        :func:`control.create_statefbk_iosystem`; the design must have been made with the
        same ``integral_action`` (``fpd_design(..., integral_action=C)``), or a ``gain``
        must have ``n + k`` columns.
    xd_labels, ud_labels : str or list of str, optional
        Labels of the desired state and input (default ``'xd[{i}]'``, ``'ud[{i}]'``).
    control_indices : int, slice or list of int or str, optional
        The plant inputs the controller drives (default all); the others stay inputs of
        the closed loop.
    state_indices : int, slice or list of int or str, optional
        The plant (or estimator) outputs that carry the state, in order (default the first
        ``n``).
    name : str, optional
        Name of the controller (python-control's meaning); the closed loop is named
        ``sys.name + '_' + name``.
    inputs, outputs, states : list of str or str, optional
        Labels of the controller's ``[xd, ud, measured state]`` inputs (default: ``xd``,
        ``ud``, then the plant's or estimator's output labels, so ``control.interconnect``
        connects by name), outputs (default: the plant's input labels) and integrator states.
    controller_type : {None, 'linear'}, optional
        Only the linear controller exists.
    feedfwd_pattern : {'trajgen'}, optional
        Only python-control's trajectory-generation pattern.
    ctrl_name : str, optional
        Deprecated alias of ``name``.
    **options
        ``noise_cov`` (the process-noise covariance carried by ``clsys``; default the
        design's) and, with ``(Sigma, Gamma)``, the options of
        :func:`~fpd_control.fpd_design`.

    Returns
    -------
    ctrl : FPDController
        The controller, inputs ``[xd, ud, measured state, v, ('one')]``, outputs the plant's
        control inputs.
    clsys : control.StateSpace (or control.InterconnectedSystem with a nonlinear estimator)
        The closed loop, discrete with the plant's ``dt``: inputs ``xd``, ``ud``,
        ``w[0..n-1]`` (process noise, added to the plant state), ``v[0..m-1]``
        (standard-normal controller noise), ``'one'`` when ``k0 != 0`` (hold at 1), then
        the plant inputs the controller does not drive; outputs the plant's outputs then the
        controls. Its attribute ``noise_cov`` (the design's, over the plant states) is the
        covariance ``w`` should have; :func:`~fpd_control.simulate` uses it.

    Raises
    ------
    FPDArgumentError
        ``sys`` not a discrete ``control.StateSpace``; outputs not the full state without
        an estimator; an estimator with too few outputs; a finite-horizon design; unknown
        keywords; a non-string ``name`` (all ``control.ControlArgument`` s, as in
        python-control).
    UnsupportedOptionError
        A python-control option with no FPD implementation (the message says which and
        why); also a ``NotImplementedError``, as python-control raises for an unknown
        pattern.
    GainShapeError
        ``gain`` of the wrong size (a ``control.ControlArgument`` too).
    FPDDimensionError, FPDValueError, NotStabilizableError
        As :func:`~fpd_control.fpd_design`; bad labels or indices.

    Notes
    -----
    With ``u = ud - K (x - xd) + k0 + L v`` the closed loop without an estimator is

    ``x' = (A - B K) x + B K xd + B ud + w + B L v + B k0``,  ``[y; u] = [C x; u]``,

    so ``control.forced_response(clsys, T, U)`` with ``U`` holding ``xd``, ``ud``, sampled
    ``w ~ N(0, noise_cov)``, ``v ~ N(0, I)`` (and 1 for ``'one'``) is one run of the
    randomised loop. ``xd``, ``ud`` = 0 give the FPD regulator.

    Supported python-control options: ``xd_labels``, ``ud_labels``, ``control_indices``,
    ``state_indices``, ``estimator``, ``integral_action``, ``name``, ``inputs``,
    ``outputs``, ``states``, ``controller_type='linear'``, ``feedfwd_pattern='trajgen'``.
    Not supported (an error says so): ``feedfwd_gain``/``'refgain'``, gain scheduling
    (a tuple gain, ``gainsched_indices``, ``gainsched_method``), ``ref_labels``,
    ``controller_type='nonlinear'``/``'iosystem'``, ``params``.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> ctrl, clsys = fpd.create_fpd_iosystem(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> clsys.input_labels
    ['xd[0]', 'xd[1]', 'ud[0]', 'w[0]', 'w[1]', 'v[0]']
    >>> bool(np.allclose(clsys.A, A - B @ ctrl.gain) and clsys.noise_cov.shape == (2, 2))
    True
    >>> plant = control.ss(A, B, np.eye(2), 0, dt=1)         # outputs y[0], y[1]
    >>> ctrl, _ = fpd.create_fpd_iosystem(plant, 0.1, 0.5)
    >>> loop = control.interconnect([plant, ctrl], inplist=ctrl.input_labels[:3] + ["v[0]"],
    ...                             outlist=plant.output_labels)
    >>> bool(np.allclose(np.sort(loop.poles()), np.sort(np.linalg.eigvals(A - B @ ctrl.gain))))
    True
    """
    noise_cov = options.pop("noise_cov", None)
    _check_supported(options, controller_type, feedfwd_pattern)
    name = controller_name(name, ctrl_name, "create_fpd_iosystem")
    plant, args = _plant(sys, args)
    ctrl_idx = as_signal_indices(
        control_indices, "control_indices", plant.input_labels, plant.ninputs
    )
    if gain is not None or controller_cov is not None:
        spec = _spec_from_gain(
            plant.nstates, len(ctrl_idx), args, gain, controller_cov, integral_action, options
        )
        if noise_cov is not None:
            noise_cov = as_matrix(noise_cov, "noise_cov", (plant.nstates,) * 2, spd=True)
        spec = spec._replace(noise_cov=noise_cov)
    else:
        Bu = np.asarray(plant.B)[:, ctrl_idx]
        spec = _spec_from_design(plant, Bu, args, integral_action, noise_cov, options)
    source = plant if estimator is None else _estimator(estimator, plant)
    measured = _measured_labels(plant, source, estimator is not None, state_indices)
    ctrl = _controller(
        spec, plant, ctrl_idx, measured, (xd_labels, ud_labels), name, inputs, outputs, states
    )
    clsys = _closed_loop(plant, ctrl, ctrl_idx, None if estimator is None else source)
    clsys.noise_cov = spec.noise_cov
    return ctrl, clsys


def _check_supported(options, controller_type, feedfwd_pattern):
    """Refuse python-control options that have no FPD implementation, saying why."""
    for key in _UNSUPPORTED:
        if key in options and options[key] is not None:
            raise UnsupportedOptionError(
                f"create_fpd_iosystem does not support {key}: {_UNSUPPORTED[key]}"
            )
        options.pop(key, None)
    if controller_type in ("nonlinear", "iosystem"):
        raise UnsupportedOptionError(
            f"create_fpd_iosystem does not support controller_type="
            f"{controller_type!r}: the FPD controller is linear"
        )
    check_option(controller_type, "controller_type", (None, "linear"))
    if feedfwd_pattern == "refgain":
        raise UnsupportedOptionError(
            "create_fpd_iosystem does not support feedfwd_pattern="
            "'refgain'; use the xd/ud inputs of 'trajgen'"
        )
    if feedfwd_pattern != "trajgen":
        raise UnsupportedOptionError(
            f"unknown pattern {feedfwd_pattern!r}: feedfwd_pattern must be 'trajgen'"
        )


def _spec_from_gain(n0, m, args, gain, controller_cov, integral_action, options):
    """``create_fpd_iosystem(sys, gain=K, controller_cov=G)``: any randomised linear law."""
    check_keywords(options, "create_fpd_iosystem(sys, gain=K, controller_cov=G)")
    if args:
        raise FPDArgumentError(
            "create_fpd_iosystem(sys, gain=K, controller_cov=G) takes "
            f"no design arguments; got {len(args)} positional"
        )
    if gain is None or controller_cov is None:
        raise FPDArgumentError(
            "gain and controller_cov go together (the controller is N(-K x, controller_cov))"
        )
    if isinstance(gain, tuple):
        raise UnsupportedOptionError(
            "create_fpd_iosystem does not support gain scheduling (a tuple gain)"
        )
    C_int = as_integral_action(integral_action, nmeasured=n0)
    K = as_matrix(gain, "gain")
    if K.shape != (m, n0 + C_int.shape[0]):
        raise GainShapeError(
            f"gain must be ({m}, {n0 + C_int.shape[0]}) "
            f"(controlled inputs, states + integrators), got {K.shape}"
        )
    cov = as_matrix(controller_cov, "controller_cov", (m, m), spd=True)
    return _ControllerSpec(K, np.zeros(m), cov, C_int, None, None)


def _spec_from_design(plant, Bu, args, integral_action, noise_cov, options):
    """``create_fpd_iosystem(sys, design)`` or ``(sys, Sigma, Gamma, **design_options)``."""
    n0 = plant.nstates
    if len(args) == 1 and isinstance(args[0], FPDDesign):
        design = args[0]
        if options:
            check_keywords(options, "create_fpd_iosystem(sys, design)")
        if integral_action is not None and not np.array_equal(
            as_integral_action(integral_action, nmeasured=n0), design.integral_action
        ):
            raise FPDArgumentError(
                "integral_action differs from the design's; design with "
                "fpd_design(..., integral_action=...) instead"
            )
    else:
        if len(args) == 1 and isinstance(args[0], tuple):
            raise UnsupportedOptionError(
                "create_fpd_iosystem does not support gain scheduling (a tuple gain)"
            )
        design = fpd_design(
            control.ss(plant.A, Bu, np.eye(n0), 0, plant.dt),
            *args,
            integral_action=integral_action,
            noise_cov=noise_cov,
            **options,
        )
        noise_cov = None  # the design's own
    _check_design_fits(design, plant, Bu)
    if noise_cov is None:
        noise_cov = design.noise_cov[:n0, :n0]
    else:
        noise_cov = as_matrix(noise_cov, "noise_cov", (n0, n0), spd=True)
    return _ControllerSpec(
        design.K, design.k0, design.controller_cov, design.integral_action, design, noise_cov
    )


def _check_design_fits(design, plant, Bu):
    """A stationary design of the plant's ``A`` and controlled inputs ``Bu``."""
    if not isinstance(design, FPDDesign) or not design.stationary:
        raise FPDArgumentError("create_fpd_iosystem needs a stationary FPDDesign (horizon=None)")
    n0, ni = plant.nstates, design.nintegrators
    A = np.asarray(plant.A)

    def close(X, Y):
        return np.allclose(X, Y, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(Y).max(initial=0)))

    if design.B.shape != (n0 + ni, Bu.shape[1]) or not (
        close(design.A[:n0, :n0], A) and close(design.B[:n0], Bu)
    ):
        raise FPDDimensionError(
            f"design (A {design.A.shape}, B {design.B.shape}) is not a design of sys's "
            f"A ({n0}, {n0}) and controlled inputs B {Bu.shape}"
        )


def _measured_labels(plant, source, has_estimator, state_indices):
    """The labels of the signals that carry the state: plant outputs equal to its states
    (``C = I``, ``D = 0`` there), or an estimator's outputs."""
    n0 = plant.nstates
    if source.noutputs < n0:
        raise FPDArgumentError(
            f"system output must include the full state: sys has {plant.noutputs} outputs for "
            f"{n0} states; give an estimator= whose outputs are the state estimate, e.g. "
            f"control.create_estimator_iosystem(sys, QN, RN)"
        )
    st_idx = as_signal_indices(state_indices, "state_indices", source.output_labels, n0)
    if len(st_idx) != n0:
        raise FPDArgumentError(
            f"{'estimator' if has_estimator else 'system'} output must include the full "
            f"state: state_indices selects {len(st_idx)} of {n0} states"
        )
    if not has_estimator:
        C, D = np.asarray(plant.C), np.asarray(plant.D)
        if not (np.array_equal(C[st_idx], np.eye(n0)) and not np.any(D[st_idx])):
            raise FPDArgumentError(
                "system output must include the full state: the outputs "
                f"{[plant.output_labels[i] for i in st_idx]} are not the states (C = I, D = 0 "
                "there); give an estimator= whose outputs are the state estimate, e.g. "
                "control.create_estimator_iosystem(sys, QN, RN)"
            )
    return [source.output_labels[i] for i in st_idx]


def _controller(spec, plant, ctrl_idx, measured, reference_labels, name, inputs, outputs, states):
    """The :class:`FPDController` with inputs ``[xd, ud, measured state, v, ('one')]``."""
    n0, m = plant.nstates, len(ctrl_idx)
    xd = as_labels(reference_labels[0], "xd_labels", n0, "xd[{i}]")
    ud = as_labels(reference_labels[1], "ud_labels", m, "ud[{i}]")
    if inputs is None:
        inputs = xd + ud + measured
    else:
        inputs = as_labels(inputs, "inputs", 2 * n0 + m, None)
    if outputs is None:
        outputs = [plant.input_labels[i] for i in ctrl_idx]
    kw = dict(dt=plant.dt, name=name, reference=True, inputs=inputs, outputs=outputs, states=states)
    if spec.design is not None:
        return FPDController(spec.design, **kw)
    return FPDController.from_gain(
        spec.K, spec.cov, offset=spec.k0, integral_action=spec.C_int, **kw
    )


def _closed_loop(plant, ctrl, ctrl_idx, estimator):
    """``control.interconnect`` of the plant (with process-noise inputs ``w``), the
    controller and the estimator, after checking that every signal has one source."""
    n0, m = plant.nstates, len(ctrl_idx)
    w = signal_labels("w", n0)
    reference = ctrl.input_labels[: n0 + m]
    noise = ctrl.input_labels[2 * n0 + m :]  # v, then 'one' with an offset
    others = [s for i, s in enumerate(plant.input_labels) if i not in ctrl_idx]
    groups = [
        ("the reference inputs xd, ud", reference),
        ("the process noise w", w),
        ("the controller noise v", noise),
        ("the plant's inputs the controller does not drive (sys.input_labels)", others),
        ("the plant's outputs (sys.output_labels)", list(plant.output_labels)),
        ("the controls (the controller's outputs)", list(ctrl.output_labels)),
    ]
    if estimator is not None:
        groups.append(("the estimator's outputs", list(estimator.output_labels)))
    check_signal_names(groups, hint=RENAME_HINT)
    plant_w = control.ss(
        plant.A,
        np.hstack([plant.B, np.eye(n0)]),
        plant.C,
        np.hstack([plant.D, np.zeros((plant.noutputs, n0))]),
        plant.dt,
        inputs=list(plant.input_labels) + w,
        outputs=plant.output_labels,
        states=plant.state_labels,
        name=plant.name,
    )
    cl_inputs = reference + w + noise + others
    cl_outputs = list(plant.output_labels) + list(ctrl.output_labels)
    syslist = [plant_w, ctrl] + ([estimator] if estimator is not None else [])
    state_labels = [s for sysk in syslist for s in sysk.state_labels]
    return control.interconnect(
        syslist,
        inplist=cl_inputs,
        inputs=cl_inputs,
        outlist=cl_outputs,
        outputs=cl_outputs,
        add_unused=True,
        name=loop_name(plant.name, ctrl.name),
        states=state_labels if len(set(state_labels)) == len(state_labels) else None,
    )


def _plant(sys, args):
    """The plant as a discrete ``control.StateSpace`` and the remaining arguments."""
    if isinstance(sys, control.StateSpace):
        if control.isctime(sys, strict=True):
            raise FPDArgumentError(
                "sys must be a discrete-time system (dt != 0), got a "
                "continuous-time one; discretise it first, e.g. "
                "control.c2d(sys, Ts)"
            )
        return sys, args
    if isinstance(sys, control.InputOutputSystem) or isinstance(sys, control.LTI):
        raise FPDArgumentError(
            f"sys must be a control.StateSpace, got {type(sys).__name__}; "
            f"convert it with control.ss(sys)"
        )
    if not args:
        raise FPDArgumentError("create_fpd_iosystem() needs a system sys or the matrices A, B")
    A, B, dt, _ = split_system((sys, args[0]), "create_fpd_iosystem")
    n, m = B.shape
    plant = control.ss(
        A,
        B,
        np.eye(n),
        np.zeros((n, m)),
        dt,
        inputs=signal_labels("u", m),
        outputs=signal_labels("x", n),
        states=signal_labels("x", n),
        name="plant",
    )
    return plant, args[1:]


def _estimator(estimator, plant):
    """Check that ``estimator`` is a discrete I/O system compatible with ``plant``."""
    if not isinstance(estimator, control.InputOutputSystem):
        raise FPDArgumentError(
            f"estimator must be a control.StateSpace or NonlinearIOSystem, "
            f"got {type(estimator).__name__}"
        )
    if control.isctime(estimator, strict=True):
        raise FPDArgumentError("estimator must be discrete-time, like the plant")
    common_dt([("sys", plant.dt), ("estimator", estimator.dt)])
    if estimator.noutputs < plant.nstates:
        raise FPDArgumentError(
            f"estimator output must include the full state: it has "
            f"{estimator.noutputs} outputs for {plant.nstates} states"
        )
    return estimator

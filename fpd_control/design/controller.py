"""The optimal randomised FPD controller as a python-control system.

The fully probabilistic design (:func:`~fpd_control.fpd_design`) of the plant
``x' = A x + B u + w`` is the Gaussian randomised controller

``c*(u | x) = N(-K x + k0, controller_cov)``.

:class:`FPDController` writes it as a ``control.StateSpace`` whose inputs are the plant
states followed by standard-normal noise inputs ``v``:

``u = -K x + k0 + L v``,   ``v ~ N(0, I_m)``,   ``L L' = controller_cov``,

so it can be connected, interconnected and simulated with python-control like any other
system, and it also evaluates the controller pdf (:meth:`FPDController.mean`,
:meth:`FPDController.draw`, :meth:`FPDController.logpdf`).
:func:`~fpd_control.design.loop.create_fpd_iosystem` builds it with
:func:`control.create_statefbk_iosystem`'s conventions (reference inputs ``xd``, ``ud``,
signals named after the plant's, an estimator, integral action) together with the closed
loop.
"""

import control
import numpy as np
import scipy.linalg

from ..errors import (
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
)
from ..numerics.linalg import readonly
from ..numerics.validation import (
    as_dt,
    as_integral_action,
    as_labels,
    as_matrix,
    as_name,
    as_rng,
    as_vector,
)
from .fpd import FPDDesign, fpd_design

__all__ = ["FPDController", "fpd_controller", "OFFSET_INPUT"]

#: Label of the constant input (held at 1) that carries a non-zero offset ``k0``.
OFFSET_INPUT = "one"


def as_points(x, name, size):
    """Return ``x`` as a float array of shape ``(size,)`` or ``(..., size)``.

    A 0-d ``x`` is accepted when ``size == 1``. Raises :class:`FPDDimensionError` (naming
    ``name``) for a wrong last dimension and :class:`FPDValueError` for NaN/Inf.
    """
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise FPDArgumentError(
            f"{name} must be an array of real numbers of shape ({size},) or (..., {size}), "
            f"got {type(x).__name__}"
        ) from None
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise FPDDimensionError(
            f"{name} must have shape ({size},) or (..., {size}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


class FPDController(control.StateSpace):
    """The optimal randomised FPD state feedback as a ``control.StateSpace``.

    ``u = -K x + k0 + L v`` with ``v ~ N(0, I_m)`` and ``L L' = controller_cov``: a
    sample of the optimal controller pdf ``c*(u | x) = N(-K x + k0, controller_cov)``.

    Parameters
    ----------
    design : FPDDesign
        A stationary design from :func:`~fpd_control.fpd_design` (``horizon=None``).
    *args
        ``dt`` and ``name`` by position, ``FPDController(design, dt, name)`` (keywords win).
    dt : float or True, optional
        Sampling time; default ``design.dt`` (``True``, discrete with unspecified sampling time,
        when the design was made from bare matrices).
    name : str, optional
        System name (python-control's default ``sys[k]`` when omitted).
    offset_input : bool, optional
        Whether to add a last input ``'one'``, to be held at 1, whose column of ``D`` is
        ``k0``. Default: exactly when ``k0 != 0``. ``False`` with ``k0 != 0`` is an error,
        because a linear system without it cannot represent the offset.
    reference : bool, optional
        Add python-control's trajectory-generation inputs: the controller becomes
        ``u = ud - K (x - xd) + k0 + L v`` with inputs ``xd`` (desired state) and ``ud``
        (desired input) in front, as :func:`control.create_statefbk_iosystem`'s.
    inputs : list of str or str, optional
        Labels of the python-control part of the inputs: ``[xd, ud]`` (with ``reference``)
        then the measured state (default ``xd[i]``, ``ud[j]``, ``x[i]``; a format string uses
        ``{i}``). The noise inputs are always ``v[j]`` and the offset input ``'one'``.
    outputs : list of str or str, optional
        Labels of the outputs (default ``u[j]``).
    states : list of str or str, optional
        Labels of the integrator states (default ``z[k]``; only with integral action).

    Attributes
    ----------
    design : FPDDesign or None
        The design the controller implements (``None`` when built by :meth:`from_gain`).
    gain : (m, n) ndarray
        Mean gain ``K`` (``E[u | x] = -K x + k0``; the paper's ``C = -K``); with integral
        action its last ``k`` columns act on the integrator states.
    offset : (m,) ndarray
        Feedforward offset ``k0`` (zero for regulation).
    cov : (m, m) ndarray
        Controller covariance ``controller_cov = inv(inv(Gamma) + B' S B)``.
    noise_gain : (m, m) ndarray
        Lower Cholesky factor ``L`` of ``cov``.
    integral_action : (k, n - k) ndarray
        The integrated combinations of the measured state (``k = 0``: none).
    offset_input, reference : bool
        Whether the system has the constant input ``'one'``, the reference inputs ``xd``, ``ud``.
    nstates_plant : int
        Number of states ``n`` of the design (the measured plant states and the integrator
        states); ``mean``, ``draw`` and ``logpdf`` take states of this size.

    Without integral action the ``control.StateSpace`` part has no states, inputs ``x[0..n-1]`` then
    ``v[0..m-1]`` (then ``'one'`` if ``offset_input``), outputs ``u[0..m-1]`` and ``D = [-K, L]``
    (``[-K, L, k0]`` with the offset input). With integral action ``C`` (``k`` rows) it has the
    states ``z`` of the discrete integrators ``z_{t+1} = z_t + C (x_t - xd_t)`` (python-control's)
    and ``u = ud - Kp (x - xd) - Ki z + k0 + L v`` with ``K = [Kp, Ki]``.

    Raises
    ------
    FPDArgumentError
        ``design`` is not a stationary :class:`FPDDesign` (for four matrices use
        :func:`fpd_controller` or ``control.ss``), ``dt`` is not a positive sampling time or
        ``True``, ``name`` not a string, or ``offset_input=False`` with ``k0 != 0``.

    Notes
    -----
    Paper eq (21) writes the optimal controller as ``u = C x + eps`` with ``eps ~ N(0, Gamma)``; the
    exact optimum has covariance ``controller_cov`` (strictly smaller than ``Gamma``), which is what
    this class samples.

    The offset is never dropped: with ``k0 != 0`` the system carries the constant input ``'one'``,
    and ``control.forced_response`` needs that input row set to 1 (a row of the wrong length is an
    error, not a silent omission). :func:`~fpd_control.simulate` holds it at 1 itself.

    The system composes with python-control: ``control.forced_response``, ``control.interconnect``
    (signals by name: ``x[i]``, ``v[j]``, ``u[j]``) and ``control.feedback(ctrl, plant, sign=1)``
    with ``plant = ss(A, B, [I; 0], 0)``, which leaves ``v`` as the closed loop's external input and
    has dynamics ``A - B K`` (``sign=1`` because ``-K`` is already inside ``D``). Operations that
    build new systems (``feedback``, ``series``, ``ctrl * sys``, indexing) return plain
    ``control.StateSpace`` objects; ``sample`` is python-control's conversion to discrete time.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> sys = control.ss([[1.1, 0.2], [0.0, 0.9]], [[0.0], [1.0]], np.eye(2), 0, dt=1)
    >>> ctrl = fpd.fpd_controller(sys, 0.1 * np.eye(2), [[0.5]])
    >>> ctrl.input_labels
    ['x[0]', 'x[1]', 'v[0]']
    >>> x, v = np.array([1.0, -2.0]), np.array([0.3])
    >>> u = ctrl.D @ np.concatenate([x, v])          # the system's output
    >>> bool(np.allclose(u, ctrl.mean(x) + ctrl.noise_gain @ v))
    True
    """

    def __init__(
        self,
        design,
        *args,
        dt=None,
        name=None,
        offset_input=None,
        reference=False,
        inputs=None,
        outputs=None,
        states=None,
    ):
        if isinstance(design, FPDController):  # copy constructor
            if offset_input is None:
                offset_input = design.offset_input
            dt = design.dt if dt is None and not args else dt
            design = design.design
        _check_design_argument(design, args)
        if args:
            dt = args[0] if dt is None else dt
            name = args[1] if len(args) > 1 and name is None else name
        if not design.stationary:
            raise FPDArgumentError(
                f"design must be a stationary design (horizon=None); got a finite-horizon "
                f"design (horizon={design.horizon}) whose gains vary with time, which a "
                f"time-invariant FPDController cannot represent"
            )
        self._build(
            design.K,
            design.k0,
            design.controller_cov,
            design.integral_action,
            as_dt(dt, default=design.dt),
            name,
            offset_input,
            reference,
            inputs,
            outputs,
            states,
        )
        self.design = design

    @classmethod
    def from_gain(
        cls,
        gain,
        controller_cov,
        *,
        offset=None,
        integral_action=None,
        dt=True,
        name=None,
        offset_input=None,
        reference=False,
        inputs=None,
        outputs=None,
        states=None,
    ):
        """A randomised state feedback ``u = -K x + k0 + L v`` from its gain and covariance.

        For gains not from :func:`~fpd_control.fpd_design` (the message passing of
        :class:`~fpd_control.DistributedFPD`, a hand-tuned one); ``design`` is then ``None``. Bad
        arguments raise ``FPDArgumentError``, ``FPDDimensionError`` or ``FPDValueError``.

        Parameters
        ----------
        gain : (m, n) array_like
            Mean gain ``K`` (with integral action, ``n`` counts the integrator states).
        controller_cov : (m, m) array_like
            Covariance of the controls given the state (SPD).
        offset : (m,) array_like, optional
            ``k0``; default 0.
        integral_action : (k, n - k) array_like, optional
            The integrated combinations of the measured state.
        dt : float or True, default True
            Sampling time (``True``: discrete, unspecified).
        name, offset_input, reference, inputs, outputs, states : optional
            As for the constructor.

        Returns
        -------
        FPDController
            The controller ``u = -K x + k0 + L v`` (``L L' = controller_cov``), ``design=None``.

        Examples
        --------
        >>> import fpd_control as fpd
        >>> c = fpd.FPDController.from_gain([[0.5, 0.1]], [[0.2]])
        >>> c.design is None and c.input_labels == ['x[0]', 'x[1]', 'v[0]']
        True
        """
        self = cls.__new__(cls)
        K = as_matrix(gain, "gain")
        m, n = K.shape
        cov = as_matrix(controller_cov, "controller_cov", (m, m), spd=True)
        k0 = as_vector(offset, "offset", m)
        C_int = as_integral_action(integral_action, ntotal=n)
        self._build(
            K, k0, cov, C_int, as_dt(dt), name, offset_input, reference, inputs, outputs, states
        )
        self.design = None
        return self

    def _build(self, K, k0, cov, C_int, dt, name, offset_input, reference, inputs, outputs, states):
        """Assemble the state-space realisation (see the class docstring)."""
        m, n = K.shape
        ni = C_int.shape[0]
        n0 = n - ni  # measured (plant) states
        offset_input = _offset_flag(offset_input, k0)
        if not isinstance(reference, (bool, np.bool_)):
            raise FPDArgumentError(f"reference must be True or False, got {reference!r}")
        name = as_name(name)
        # L L' = controller_cov (lower Cholesky; SPD by construction or validation)
        L = np.linalg.cholesky(cov)
        Kp, Ki = K[:, :n0], K[:, n0:]
        # u = ud - Kp (x - xd) - Ki z + L v (+ k0 * 1); z' = z + C (x - xd)
        ref_cols = [Kp, np.eye(m)] if reference else []
        D = np.hstack(ref_cols + [-Kp, L] + ([k0.reshape(m, 1)] if offset_input else []))
        Bz = np.zeros((ni, D.shape[1]))
        off = n0 + m if reference else 0
        if reference:
            Bz[:, :n0] = -C_int
        Bz[:, off : off + n0] = C_int
        labels = _input_labels(inputs, n0, m, reference, offset_input)
        out_labels = as_labels(outputs, "outputs", m, "u[{i}]")
        st_labels = as_labels(states, "states", ni, "z[{i}]") if ni else None
        super().__init__(
            np.eye(ni),
            Bz,
            -Ki,
            D,
            dt,
            inputs=labels,
            outputs=out_labels,
            states=st_labels if ni else 0,
            name=name,
        )
        self.gain = readonly(K)
        self.offset = readonly(k0)
        self.cov = readonly(cov)
        self.noise_gain = readonly(L)
        self.integral_action = readonly(C_int)
        self.offset_input = bool(offset_input)
        self.reference = bool(reference)
        self.nstates_plant = n

    # -- the controller pdf -----------------------------------------------------------------

    def mean(self, x):
        """Mean control ``E[u | x] = -K x + k0``.

        Parameters
        ----------
        x : (n,) or (..., n) array_like
            State(s) of the design (plant states, then integrator states if any); leading
            axes are a batch.

        Returns
        -------
        (m,) or (..., m) ndarray
            The mean control of each state, ``x @ (-K).T + k0``.

        Raises
        ------
        FPDDimensionError
            ``x`` does not end in ``n``.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> ctrl = fpd.fpd_controller(np.array([[1.2]]), np.array([[1.0]]), 1.0, 1.0)
        >>> ctrl.mean(np.ones((4, 1))).shape
        (4, 1)
        """
        x = as_points(x, "x", self.nstates_plant)
        return x @ (-self.gain.T) + self.offset

    def draw(self, x, rng=None):
        """Draw ``u ~ N(-K x + k0, cov)`` for each state in ``x``.

        Parameters
        ----------
        x : (n,) or (..., n) array_like
            State(s); one independent draw per state.
        rng : None, int or numpy.random.Generator, optional
            Random source (``numpy.random.default_rng(rng)``; never the global RNG).

        Returns
        -------
        (m,) or (..., m) ndarray
            ``mean(x) + z @ L.T`` with ``z`` standard normal of the same shape.

        Raises
        ------
        FPDDimensionError
            ``x`` does not end in ``n``.
        FPDArgumentError
            ``rng`` is not ``None``, an int or a Generator.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> ctrl = fpd.fpd_controller(np.array([[1.2]]), np.array([[1.0]]), 1.0, 1.0)
        >>> u = ctrl.draw(np.zeros((20000, 1)), rng=0)
        >>> bool(abs(u.var() - ctrl.cov[0, 0]) < 0.05 * ctrl.cov[0, 0])
        True
        """
        rng = as_rng(rng)
        mu = self.mean(x)
        z = rng.standard_normal(mu.shape)
        return mu + z @ self.noise_gain.T

    def sample(self, Ts, *args, **kwargs):
        """Convert to discrete time: python-control's :meth:`control.StateSpace.sample`.

        Parameters
        ----------
        Ts : float
            Sampling period. An array ``Ts`` or ``rng=``, the old form of drawing random
            controls (now :meth:`draw`), raises :class:`~fpd_control.FPDArgumentError`.
        *args, **kwargs
            The other arguments of :meth:`control.StateSpace.sample`, passed on.

        Returns
        -------
        control.StateSpace
            What python-control returns (it raises ``ValueError``: the controller is discrete).
        """
        if "rng" in kwargs or np.ndim(Ts) > 0:
            raise FPDArgumentError(
                "FPDController.sample is python-control's StateSpace.sample (continuous-to-"
                "discrete conversion); draw random controls with ctrl.draw(x, rng=None)"
            )
        return super().sample(Ts, *args, **kwargs)

    def logpdf(self, u, x):
        """Log density ``ln N(u; -K x + k0, cov)`` of the controller pdf.

        Parameters
        ----------
        u : (m,) or (..., m) array_like
            Control value(s).
        x : (n,) or (..., n) array_like
            State(s); the batch axes of ``u`` and ``x`` broadcast against each other.

        Returns
        -------
        float or ndarray
            A float for unbatched arguments, else an array of the broadcast batch shape.

        Raises
        ------
        FPDDimensionError
            ``u`` does not end in ``m``, ``x`` does not end in ``n``, or their batch
            shapes do not broadcast.

        Notes
        -----
        ``ln c(u|x) = -½[m ln 2π + ln|G| + |L⁻¹(u - μ(x))|²]``, ``G = L L'``.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> ctrl = fpd.fpd_controller(np.array([[1.2]]), np.array([[1.0]]), 1.0, 1.0)
        >>> x = np.array([0.5]); mu = ctrl.mean(x)
        >>> bool(ctrl.logpdf(mu, x) > ctrl.logpdf(mu + 0.1, x))
        True
        """
        m = self.ninputs_plant
        u = as_points(u, "u", m)
        mu = self.mean(x)
        try:
            r = np.broadcast_arrays(u, mu)
        except ValueError:
            raise FPDDimensionError(
                f"the batch shapes of u {u.shape[:-1]} and x {mu.shape[:-1]} do not broadcast"
            ) from None
        resid = r[0] - r[1]
        batch = resid.shape[:-1]
        # z = L⁻¹ (u - μ), one triangular solve for the whole batch
        z = scipy.linalg.solve_triangular(
            self.noise_gain, resid.reshape(-1, m).T, lower=True, check_finite=False
        )
        logdet = 2.0 * np.sum(np.log(np.diag(self.noise_gain)))
        out = -0.5 * (m * np.log(2 * np.pi) + logdet + np.sum(z * z, axis=0))
        out = out.reshape(batch)
        return float(out) if out.ndim == 0 else out

    @property
    def ninputs_plant(self):
        """Number of plant inputs ``m`` (the controller's outputs)."""
        return self.gain.shape[0]

    def __repr__(self):
        return (
            f"FPDController(n={self.nstates_plant}, m={self.ninputs_plant}, "
            f"dt={self.dt!r}, offset_input={self.offset_input}, name={self.name!r})"
        )


def _check_design_argument(design, args):
    """``FPDController(design, dt=None, name=None)``: a design, and at most two more
    positional arguments; a hint for the matrices of a generic state-space constructor."""
    if not isinstance(design, FPDDesign):
        hint = (
            (
                " FPDController(A, B, C, D) is not a generic state-space constructor: "
                "build the controller with fpd.fpd_controller(sys, Sigma, Gamma) (or "
                "FPDController(fpd.fpd_design(...))), and a plain system with "
                "control.ss(A, B, C, D)"
            )
            if args or isinstance(design, (np.ndarray, list, control.StateSpace))
            else ""
        )
        raise FPDArgumentError(
            f"design must be an FPDDesign (from fpd_design), got {type(design).__name__}.{hint}"
        )
    if len(args) > 2:
        raise FPDArgumentError(
            f"FPDController(design, dt=None, name=None) takes at most 3 positional "
            f"arguments, got {1 + len(args)}; for a controller from matrices use "
            f"fpd.fpd_controller(sys, Sigma, Gamma)"
        )


def _offset_flag(offset_input, k0):
    """Whether the controller has the constant input ``'one'``: by default exactly when
    ``k0 != 0``; ``False`` with ``k0 != 0`` is refused (no linear system represents it)."""
    has_offset = bool(np.any(k0 != 0))
    if offset_input is None:
        return has_offset
    if not isinstance(offset_input, (bool, np.bool_)):
        raise FPDArgumentError(f"offset_input must be None, True or False, got {offset_input!r}")
    if has_offset and not offset_input:
        raise FPDArgumentError(
            "offset_input=False is impossible with a non-zero offset k0 "
            f"(max |k0| = {np.max(np.abs(k0)):.3g}): a linear system cannot represent it "
            "without the constant input"
        )
    return bool(offset_input)


def _input_labels(inputs, n0, m, reference, offset_input):
    """``[xd, ud,] x`` (or the given ``inputs``), then ``v`` and ``'one'``; all distinct."""
    if inputs is None:
        labels = (
            [f"xd[{i}]" for i in range(n0)] + [f"ud[{j}]" for j in range(m)] if reference else []
        ) + [f"x[{i}]" for i in range(n0)]
    else:
        labels = as_labels(inputs, "inputs", n0 + (n0 + m if reference else 0), None)
    labels = labels + [f"v[{j}]" for j in range(m)] + ([OFFSET_INPUT] if offset_input else [])
    if len(set(labels)) != len(labels):
        raise FPDValueError(f"the controller's input labels repeat: {labels}")
    return labels


def fpd_controller(*args, name=None, dt=None, **design_options):
    """Design the optimal randomised controller and return it as an :class:`FPDController`.

    ``fpd_controller(sys, Sigma, Gamma, **design_options)`` or
    ``fpd_controller(A, B, Sigma, Gamma, **design_options)``.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant (only ``A`` and ``B`` are used). Alternatively ``A, B``.
    Sigma : (n, n) array_like
        Covariance of the ideal state pdf (SPD).
    Gamma : (m, m) array_like
        Covariance of the ideal controller pdf (SPD).
    name : str, optional
        Name of the controller system.
    dt : float or True, optional
        Sampling time; default the plant's.
    **design_options
        ``Sigma``, ``Gamma``, ``noise_cov``, ``ideal_state``, ``ideal_input``,
        ``ideal_gain``, ``integral_action``, ``method``: passed to
        :func:`~fpd_control.fpd_design` (``horizon`` is rejected: the controller is
        time-invariant).

    Returns
    -------
    FPDController
        The optimal randomised state feedback ``u = -K x + k0 + L v`` of the stationary
        design, its ``design`` attribute the :class:`~fpd_control.FPDDesign`.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError, NotStabilizableError
        As :func:`~fpd_control.fpd_design`; ``FPDArgumentError`` for a finite horizon, an
        unknown keyword or a non-string ``name``.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> ctrl = fpd.fpd_controller(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> K, S, E = fpd.dfpd(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> bool(np.allclose(ctrl.gain, K) and ctrl.isdtime())
    True
    """
    name = as_name(name)
    return FPDController(fpd_design(*args, **design_options), dt=dt, name=name)

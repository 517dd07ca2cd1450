"""The optimal randomised FPD controller as a python-control system.

The fully probabilistic design (:func:`~fpd_control.fpd_design`) of the plant
``x' = A x + B u + w`` is the Gaussian randomised controller

``c*(u | x) = N(-K x + k0, controller_cov)``        (``shared/design/math.md`` §2).

:class:`FPDController` writes it as a static (memoryless) ``control.StateSpace``
whose inputs are the plant states followed by standard-normal noise inputs ``v``:

``u = -K x + k0 + L v``,   ``v ~ N(0, I_m)``,   ``L L' = controller_cov``,

so it can be connected, interconnected and simulated with python-control like any other
system, and it also evaluates the controller pdf (:meth:`FPDController.mean`,
:meth:`FPDController.sample`, :meth:`FPDController.logpdf`).
"""

import control
import numpy as np
import scipy.linalg

from ._validation import as_rng
from .design import FPDDesign, fpd_design
from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = ["FPDController", "fpd_controller", "create_fpd_iosystem", "OFFSET_INPUT"]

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
            f"got {type(x).__name__}") from None
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise FPDDimensionError(
            f"{name} must have shape ({size},) or (..., {size}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def _resolve_dt(dt, default):
    """Discrete time step: ``dt`` if given, else ``default``; ``None`` means ``True``."""
    dt = default if dt is None else dt
    if dt is None:
        return True
    if dt is True:
        return True
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)) \
            or not np.isfinite(dt) or dt <= 0:
        raise FPDArgumentError(
            f"dt must be a positive sampling time or True (discrete, unspecified), got {dt!r}; "
            f"the FPD controller is discrete-time")
    return dt


class FPDController(control.StateSpace):
    """The optimal randomised FPD state feedback as a static ``control.StateSpace``.

    ``u = -K x + k0 + L v`` with ``v ~ N(0, I_m)`` and ``L L' = controller_cov``: a
    sample of the optimal controller pdf ``c*(u | x) = N(-K x + k0, controller_cov)``.

    Parameters
    ----------
    design : FPDDesign
        A stationary design from :func:`~fpd_control.fpd_design` (``horizon=None``).
    dt : float or True, optional
        Sampling time; default ``design.dt`` (``True``, discrete with unspecified
        sampling time, when the design was made from bare matrices).
    name : str, optional
        System name (python-control's default ``sys[k]`` when omitted).
    offset_input : bool, optional
        Whether to add a last input ``'one'``, to be held at 1, whose column of ``D`` is
        ``k0``. Default: exactly when ``k0 != 0``. ``False`` with ``k0 != 0`` is an error,
        because a linear system without it cannot represent the offset.

    Attributes
    ----------
    design : FPDDesign
        The design the controller implements.
    gain : (m, n) ndarray
        Mean gain ``K`` (``E[u | x] = -K x + k0``; the paper's ``C = -K``).
    offset : (m,) ndarray
        Feedforward offset ``k0`` (zero for regulation).
    cov : (m, m) ndarray
        Controller covariance ``controller_cov = inv(inv(Gamma) + B' S B)``.
    noise_gain : (m, m) ndarray
        Lower Cholesky factor ``L`` of ``cov``.
    offset_input : bool
        True when the system has the constant input ``'one'``.
    nstates_plant : int
        Number of plant states ``n`` (the controller itself has no states).

    The ``control.StateSpace`` part has no states, inputs ``x[0..n-1]`` then
    ``v[0..m-1]`` (then ``'one'`` if ``offset_input``), outputs ``u[0..m-1]`` and
    ``D = [-K, L]`` (``[-K, L, k0]`` with the offset input).

    Raises
    ------
    FPDArgumentError
        ``design`` is not an :class:`FPDDesign`, is a finite-horizon design, ``dt`` is not
        a positive sampling time or ``True``, or ``offset_input=False`` with ``k0 != 0``.

    Notes
    -----
    Paper eq (21) writes the optimal controller as ``u = C x + eps`` with
    ``eps ~ N(0, Gamma)``; the exact optimum has covariance ``controller_cov`` (strictly
    smaller than ``Gamma``), which is what this class samples (``math.md`` §2).

    The offset is never dropped: with ``k0 != 0`` the system carries the constant input
    ``'one'``, and ``control.forced_response`` needs that input row set to 1 (a row of
    the wrong length is an error, not a silent omission). :func:`~fpd_control.simulate`
    holds it at 1 itself.

    The static system composes with python-control: ``control.forced_response``,
    ``control.interconnect`` (signals by name: ``x[i]``, ``v[j]``, ``u[j]``) and
    ``control.feedback(ctrl, plant, sign=1)`` with ``plant = ss(A, B, [I; 0], 0)``, which
    leaves ``v`` as the closed loop's external input and has dynamics ``A - B K``
    (``sign=1`` because ``-K`` is already inside ``D``). Operations that build new systems
    (``feedback``, ``series``, ``ctrl * sys``, indexing) return plain
    ``control.StateSpace`` objects; ``FPDController(A, B, C, D[, dt])`` and
    ``FPDController(plain_statespace)`` do the same, so python-control code that rebuilds
    a system through its type keeps working. :meth:`sample` replaces
    ``StateSpace.sample`` (continuous-to-discrete conversion), which does not apply to a
    discrete-time system (``control.sample_system`` rejects one before calling it).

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

    def __new__(cls, *args, **kwargs):
        # python-control compatibility: FPDController(A, B, C, D[, dt]) or
        # FPDController(plain StateSpace) is a generic system, not an FPD controller.
        if args and not isinstance(args[0], (FPDDesign, FPDController)) and (
                len(args) in (4, 5) or isinstance(args[0], control.StateSpace)):
            return control.StateSpace(*args, **kwargs)
        return super().__new__(cls)

    def __init__(self, design, dt=None, name=None, *, offset_input=None):
        if isinstance(design, FPDController):  # copy constructor
            if offset_input is None:
                offset_input = design.offset_input
            dt = design.dt if dt is None else dt
            design = design.design
        if not isinstance(design, FPDDesign):
            raise FPDArgumentError(
                f"design must be an FPDDesign (from fpd_design), got {type(design).__name__}")
        if not design.stationary:
            raise FPDArgumentError(
                f"design must be a stationary design (horizon=None); got a finite-horizon "
                f"design (horizon={design.horizon}) whose gains vary with time, which a "
                f"time-invariant FPDController cannot represent")
        K, k0, G = design.K, design.k0, design.controller_cov
        m, n = K.shape
        has_offset = bool(np.any(k0 != 0))
        if offset_input is None:
            offset_input = has_offset
        elif not isinstance(offset_input, (bool, np.bool_)):
            raise FPDArgumentError(f"offset_input must be None, True or False, got "
                                   f"{offset_input!r}")
        elif has_offset and not offset_input:
            raise FPDArgumentError(
                "offset_input=False is impossible with a non-zero offset k0 "
                f"(max |k0| = {np.max(np.abs(k0)):.3g}): a linear system cannot represent it "
                "without the constant input")
        dt = _resolve_dt(dt, design.dt)
        # L L' = controller_cov (lower Cholesky; controller_cov is SPD by construction)
        L = np.linalg.cholesky(G)
        # u = -K x + L v (+ k0 * 1)
        D = np.hstack([-K, L] + ([k0.reshape(m, 1)] if offset_input else []))
        inputs = [f"x[{i}]" for i in range(n)] + [f"v[{j}]" for j in range(m)]
        if offset_input:
            inputs.append(OFFSET_INPUT)
        super().__init__(np.zeros((0, 0)), np.zeros((0, D.shape[1])), np.zeros((m, 0)), D,
                         dt, inputs=inputs, outputs=[f"u[{j}]" for j in range(m)],
                         name=name)
        self.design = design
        self.gain = design.K
        self.offset = design.k0
        self.cov = design.controller_cov
        L.flags.writeable = False
        self.noise_gain = L
        self.offset_input = bool(offset_input)
        self.nstates_plant = n

    # -- the controller pdf -----------------------------------------------------------------

    def mean(self, x):
        """Mean control ``E[u | x] = -K x + k0``.

        Parameters
        ----------
        x : (n,) or (..., n) array_like
            Plant state(s); leading axes are a batch.

        Returns
        -------
        (m,) or (..., m) ndarray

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

    def sample(self, x, rng=None):
        """Draw ``u ~ N(-K x + k0, cov)`` for each state in ``x``.

        Parameters
        ----------
        x : (n,) or (..., n) array_like
            Plant state(s); one independent sample per state.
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
        >>> u = ctrl.sample(np.zeros((20000, 1)), rng=0)
        >>> bool(abs(u.var() - ctrl.cov[0, 0]) < 0.05 * ctrl.cov[0, 0])
        True
        """
        rng = as_rng(rng)
        mu = self.mean(x)
        z = rng.standard_normal(mu.shape)
        return mu + z @ self.noise_gain.T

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
                f"the batch shapes of u {u.shape[:-1]} and x {mu.shape[:-1]} do not "
                f"broadcast") from None
        resid = r[0] - r[1]
        batch = resid.shape[:-1]
        # z = L⁻¹ (u - μ), one triangular solve for the whole batch
        z = scipy.linalg.solve_triangular(self.noise_gain, resid.reshape(-1, m).T,
                                          lower=True, check_finite=False)
        logdet = 2.0 * np.sum(np.log(np.diag(self.noise_gain)))
        out = -0.5 * (m * np.log(2 * np.pi) + logdet + np.sum(z * z, axis=0))
        out = out.reshape(batch)
        return float(out) if out.ndim == 0 else out

    @property
    def ninputs_plant(self):
        """Number of plant inputs ``m`` (the controller's outputs)."""
        return self.gain.shape[0]

    def __repr__(self):
        return (f"FPDController(n={self.nstates_plant}, m={self.ninputs_plant}, "
                f"dt={self.dt!r}, offset_input={self.offset_input}, name={self.name!r})")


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
        ``noise_cov``, ``ideal_state``, ``ideal_input``, ``method``: passed to
        :func:`~fpd_control.fpd_design` (``horizon`` is rejected: the controller is
        time-invariant).

    Returns
    -------
    FPDController

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError, NotStabilizableError
        As :func:`~fpd_control.fpd_design`; ``FPDArgumentError`` for a finite horizon.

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
    return FPDController(fpd_design(*args, **design_options), dt=dt, name=name)


def create_fpd_iosystem(*args, name=None, ctrl_name=None, **design_options):
    """Create the randomised FPD controller and the closed loop it makes with the plant.

    Mirrors :func:`control.create_statefbk_iosystem`:
    ``ctrl, clsys = create_fpd_iosystem(sys, Sigma, Gamma, **design_options)`` (or with
    ``A, B`` in place of ``sys``).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant ``x' = A x + B u + w`` (only ``A``, ``B`` and the state labels
        are used: the controller feeds back the full state). Alternatively ``A, B``.
    Sigma : (n, n) array_like
        Covariance of the ideal state pdf (SPD).
    Gamma : (m, m) array_like
        Covariance of the ideal controller pdf (SPD).
    name, ctrl_name : str, optional
        Names of the closed-loop system and of the controller.
    **design_options
        Passed to :func:`~fpd_control.fpd_design` (``noise_cov``, ``ideal_state``,
        ``ideal_input``, ``method``).

    Returns
    -------
    ctrl : FPDController
        The randomised controller.
    clsys : control.StateSpace
        The closed loop, discrete with the plant's ``dt``; inputs ``w[0..n-1]`` (process
        noise, added to the state), ``v[0..m-1]`` (standard-normal controller noise) and,
        when ``k0 != 0``, ``'one'`` (hold at 1); outputs ``x[0..n-1]`` then
        ``u[0..m-1]``. Its attribute ``clsys.noise_cov`` ((n, n) ndarray, the design's
        ``noise_cov``) is the covariance ``w`` should have; :func:`~fpd_control.simulate`
        uses it by default.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError, NotStabilizableError
        As :func:`~fpd_control.fpd_design`.

    Notes
    -----
    With ``u = -K x + k0 + L v`` (math.md §2) the closed loop is

    ``x' = (A - B K) x + w + B L v + B k0``,   ``u = -K x + L v + k0``,

    so ``control.forced_response(clsys, T, U)`` with ``U = [w; v]`` sampled as
    ``w ~ N(0, noise_cov)``, ``v ~ N(0, I)`` is one run of the randomised loop.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> ctrl, clsys = fpd.create_fpd_iosystem(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> clsys.input_labels
    ['w[0]', 'w[1]', 'v[0]']
    >>> bool(np.allclose(clsys.A, A - B @ ctrl.gain) and clsys.noise_cov.shape == (2, 2))
    True
    """
    design = fpd_design(*args, **design_options)
    ctrl = FPDController(design, name=ctrl_name)
    A, B, K, k0, L = design.A, design.B, design.K, design.k0, ctrl.noise_gain
    n, m = B.shape
    plant = args[0]
    if isinstance(plant, control.StateSpace) and plant.nstates == n:
        states = list(plant.state_labels)
    else:
        states = [f"x[{i}]" for i in range(n)]
    # x' = (A - BK) x + [I, B L, (B k0)] [w; v; (1)]
    Bcl = np.hstack([np.eye(n), B @ L] + ([B @ k0.reshape(m, 1)] if ctrl.offset_input else []))
    # [x; u] = [I; -K] x + [[0, 0, (0)], [0, L, (k0)]] [w; v; (1)]
    Ccl = np.vstack([np.eye(n), -K])
    Dcl = np.zeros((n + m, Bcl.shape[1]))
    Dcl[n:, n:] = ctrl.D[:, n:]
    inputs = [f"w[{i}]" for i in range(n)] + [f"v[{j}]" for j in range(m)]
    if ctrl.offset_input:
        inputs.append(OFFSET_INPUT)
    clsys = control.StateSpace(
        A - B @ K, Bcl, Ccl, Dcl, ctrl.dt, inputs=inputs,
        outputs=[f"x[{i}]" for i in range(n)] + [f"u[{j}]" for j in range(m)],
        states=states, name=name)
    clsys.noise_cov = design.noise_cov
    return ctrl, clsys

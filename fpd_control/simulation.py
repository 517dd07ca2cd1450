"""Vectorised Monte-Carlo simulation of the stochastic closed loop.

All runs advance together: one batched matrix product per time step, no Python loop over
runs. Arrays follow python-control's time-last convention (``states[r, i, k]`` is state
``i`` of run ``r`` at step ``k``).
"""

import dataclasses
import numbers

import control
import numpy as np

from ._progress import Progress
from ._validation import as_matrix, as_positive, as_real_array, as_rng
from .controller import OFFSET_INPUT, FPDController
from .design import FPDDesign
from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = ["simulate", "SimulationResult"]


@dataclasses.dataclass(frozen=True, eq=False)
class SimulationResult:
    """Trajectories of a Monte-Carlo simulation, as returned by :func:`simulate`.

    Attributes
    ----------
    t : (steps + 1,) ndarray
        Times ``k * dt`` (``dt = 1`` when the system's sampling time is unspecified).
    states : (n_runs, n, steps + 1) ndarray
        States ``x_0 ... x_steps`` of every run.
    inputs : (n_runs, m, steps) ndarray
        Control inputs ``u_0 ... u_{steps-1}`` of every run.
    w : (n_runs, n, steps) ndarray
        Process noise used (``x_{k+1} = ... + w_k``).
    v : (n_runs, nv, steps) ndarray
        Standard-normal controller noise used.
    """

    t: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    w: np.ndarray
    v: np.ndarray

    @property
    def n_runs(self):
        """Number of runs."""
        return self.states.shape[0]

    @property
    def nstates(self):
        """Number of states ``n``."""
        return self.states.shape[1]

    @property
    def ninputs(self):
        """Number of control inputs ``m``."""
        return self.inputs.shape[1]

    @property
    def steps(self):
        """Number of time steps simulated."""
        return self.inputs.shape[2]

    def mean_states(self):
        """Mean state over the runs, (n, steps + 1)."""
        return self.states.mean(axis=0)

    def mean_inputs(self):
        """Mean control input over the runs, (m, steps)."""
        return self.inputs.mean(axis=0)

    def state_covariance(self, step=-1):
        """Sample covariance (n, n) of the state over the runs at ``step`` (needs 2 runs).

        ``step`` is an integer index into the ``steps + 1`` time points: ``0 .. steps``, or
        negative from the end down to ``-(steps + 1)``.

        Raises
        ------
        FPDArgumentError
            ``step`` not an integer.
        FPDDimensionError
            ``step`` outside ``-(steps + 1) .. steps``.
        FPDValueError
            Fewer than 2 runs.
        """
        if isinstance(step, (bool, np.bool_)) or not isinstance(step, numbers.Integral):
            raise FPDArgumentError(f"step must be an integer time index, got {step!r}")
        npoints = self.states.shape[2]
        if not -npoints <= step < npoints:
            raise FPDDimensionError(f"step must be in {-npoints}..{npoints - 1} (the result "
                                    f"has {npoints} time points), got {step}")
        if self.n_runs < 2:
            raise FPDValueError("state_covariance needs n_runs >= 2")
        X = self.states[:, :, int(step)]
        return np.atleast_2d(np.cov(X, rowvar=False))

    def settling_step(self, tol=0.02, *, reference=None):
        """First step from which the mean state stays within ``tol * reference``.

        Parameters
        ----------
        tol : float
            Relative band (default 2 %).
        reference : float, optional
            Scale of the band; default ``max |mean state at step 0|`` (1 if that is 0).

        Returns
        -------
        int or None
            The smallest ``k`` with ``max_i |mean x_i(j)| <= tol * reference`` for all
            ``j >= k``; ``None`` if the last step is still outside the band.

        Raises
        ------
        FPDArgumentError
            ``tol`` or ``reference`` not a real number.
        FPDValueError
            ``tol`` or ``reference`` not finite and positive.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> ctrl, clsys = fpd.create_fpd_iosystem(np.array([[0.9]]), np.array([[1.0]]),
        ...                                       1e-4, 1.0)
        >>> quiet = (np.zeros((1, 1, 20)), np.zeros((1, 1, 20)))   # noise off: the mean
        >>> res = fpd.simulate(clsys, [1.0], 20, noise=quiet)
        >>> k = res.settling_step(0.02)
        >>> bool(abs(res.states[0, 0, k]) <= 0.02 < abs(res.states[0, 0, k - 1]))
        True
        """
        tol = as_positive(tol, "tol")
        mean = self.mean_states()
        if reference is None:
            reference = float(np.max(np.abs(mean[:, 0]))) or 1.0
        else:
            reference = as_positive(reference, "reference")
        k = int(settled_from(np.max(np.abs(mean), axis=0) <= tol * reference))
        return None if k < 0 else k


def settled_from(inside):
    """First step from which a band condition holds to the end, for every row at once.

    Parameters
    ----------
    inside : (..., T) array_like of bool
        Whether the signal is inside its band at each step.

    Returns
    -------
    (...) ndarray of int
        The smallest ``k`` with ``inside[..., k:]`` all true; ``-1`` where the last step is
        outside the band.

    Examples
    --------
    >>> settled_from([[False, True, True], [True, True, True], [True, False, False]]).tolist()
    [1, 0, -1]
    """
    inside = np.asarray(inside, dtype=bool)
    T = inside.shape[-1]
    trailing = np.argmin(inside[..., ::-1], axis=-1)         # steps inside at the end
    trailing = np.where(inside.all(axis=-1), T, trailing)
    return np.where(inside[..., -1], T - trailing, -1)


def _noise_array(a, name, n_runs, rows, steps):
    arr = as_real_array(a, name, "an array of real numbers")
    if arr.ndim == 2:
        arr = arr[np.newaxis]
    expected = ("?" if n_runs is None else n_runs, rows, steps)
    if arr.ndim != 3 or arr.shape[1:] != (rows, steps) or (
            n_runs is not None and arr.shape[0] != n_runs):
        raise FPDDimensionError(
            f"{name} must be ({', '.join(map(str, expected))}) (n_runs, {rows}, steps), "
            f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def _closed_loop_parts(system):
    """Split a closed loop with inputs [w; v; ('one')] and outputs [x; u]."""
    n = system.nstates
    if n == 0:
        raise FPDArgumentError("system must have states (a closed loop with inputs [w; v] "
                               "and outputs [x; u]); pass the controller as controller=")
    labels = list(system.input_labels)
    has_one = bool(labels) and labels[-1] == OFFSET_INPUT
    nv = system.ninputs - n - has_one
    m = system.noutputs - n
    if nv < 0 or m < 0:
        raise FPDDimensionError(
            f"system must be a closed loop with inputs [w ({n}); v] and outputs [x ({n}); u], "
            f"got {system.ninputs} inputs and {system.noutputs} outputs for {n} states")
    C, D = np.asarray(system.C), np.asarray(system.D)
    if not (np.allclose(C[:n], np.eye(n), rtol=0, atol=1e-12)
            and np.allclose(D[:n], 0, rtol=0, atol=1e-12)):
        raise FPDArgumentError("system's first n outputs must be its states (C[:n] = I, "
                               "D[:n] = 0), as in create_fpd_iosystem's clsys")
    return n, nv, m, has_one


def _plant_matrices(system):
    if isinstance(system, control.StateSpace):
        if control.isctime(system, strict=True):
            raise FPDArgumentError("system must be discrete-time, got a continuous-time one")
        return as_matrix(system.A, "system.A"), as_matrix(system.B, "system.B"), system.dt
    if isinstance(system, tuple) and len(system) == 2:
        A = as_matrix(system[0], "A")
        if A.shape[0] != A.shape[1]:
            raise FPDDimensionError(f"A must be square, got {A.shape}")
        return A, as_matrix(system[1], "B", (A.shape[0], None)), None
    raise FPDArgumentError(
        f"system must be a control.StateSpace or a pair (A, B), got {type(system).__name__}")


def _time_step(dt):
    return 1.0 if dt is None or dt is True else float(dt)


def simulate(system, x0, steps, *, controller=None, noise_cov=None, n_runs=None, rng=None,
             noise=None, progress=False):
    """Monte-Carlo simulation of the randomised closed loop, all runs at once.

    Two forms:

    (a) ``simulate(clsys, x0, steps)``: ``clsys`` is a discrete closed loop with inputs
        ``[w (n); v (nv)]`` (and optionally a last input ``'one'``, held at 1) and outputs
        ``[x (n); u (m)]``, e.g. from :func:`~fpd_control.create_fpd_iosystem`. Then
        ``x_{k+1} = A x_k + B [w_k; v_k; (1)]`` and ``[x_k; u_k] = C x_k + D [w_k; v_k; (1)]``.
    (b) ``simulate(plant, x0, steps, controller=ctrl)``: ``plant`` is a discrete
        ``control.StateSpace`` (only ``A``, ``B`` are used) or a pair ``(A, B)``, ``ctrl``
        an :class:`~fpd_control.FPDController`; then
        ``x_{k+1} = A x_k + B u_k + w_k`` with ``u_k = -K x_k + k0 + L v_k``.

    Parameters
    ----------
    system : control.StateSpace or (A, B)
        The closed loop (form a) or the plant (form b).
    x0 : (n,) or (n_runs, n) array_like
        Initial state, shared by all runs or one per run.
    steps : int
        Number of time steps (``>= 1``).
    controller : FPDController or FPDDesign, optional
        The controller of form (b); a stationary design is wrapped in an
        :class:`~fpd_control.FPDController`.
    noise_cov : (n, n) array_like, optional
        Covariance (SPD) of the process noise ``w``. Default: ``system.noise_cov`` if the
        system carries one (as ``create_fpd_iosystem``'s does), else
        ``controller.design.noise_cov``. Ignored when ``noise`` is given.
    n_runs : int, optional
        Number of runs; default 1, or the number of runs of ``noise`` or of a 2-D ``x0``.
    rng : None, int or numpy.random.Generator, optional
        Random source; ``w`` is drawn first, then ``v``. Never the global RNG.
    noise : tuple (w, v), optional
        Pre-sampled noise, ``w`` (n_runs, n, steps) and ``v`` (n_runs, nv, steps) (2-D
        arrays are read as one run); replaces sampling, e.g. to compare with
        ``control.forced_response``.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    SimulationResult
        ``t`` (steps+1,), ``states`` (n_runs, n, steps+1), ``inputs`` (n_runs, m, steps),
        ``w``, ``v``.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``system``/``controller``/``rng``, continuous time, no noise
        covariance known, bad ``steps``/``n_runs``.
    FPDDimensionError
        Wrong shape of ``x0``, ``noise`` or of the system's signals.
    FPDValueError
        ``noise_cov`` not symmetric positive definite, NaN/Inf.

    Notes
    -----
    Form (a) is exactly ``control.forced_response(clsys, T, U, x0)`` with
    ``U = [w; v]`` on ``T = arange(steps + 1)`` (its states, and its outputs ``u`` at the
    first ``steps`` times), run for every run at once. Each step costs one
    ``(n_runs, n) @ (n, n)`` product.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> ctrl, clsys = fpd.create_fpd_iosystem(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> res = fpd.simulate(clsys, [1.0, -1.0], 50, n_runs=200, rng=1)
    >>> res.states.shape, res.inputs.shape
    ((200, 2, 51), (200, 1, 50))
    >>> same = fpd.simulate((A, B), [1.0, -1.0], 50, controller=ctrl, noise=(res.w, res.v))
    >>> bool(np.allclose(same.states, res.states, rtol=0, atol=1e-12))
    True
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise FPDArgumentError(f"steps must be a positive integer, got {steps!r}")
    steps = int(steps)
    if n_runs is not None and (isinstance(n_runs, bool) or not isinstance(
            n_runs, (int, np.integer)) or n_runs < 1):
        raise FPDArgumentError(f"n_runs must be a positive integer, got {n_runs!r}")

    if controller is None:
        if isinstance(system, FPDController):
            raise FPDArgumentError("system is an FPDController; pass the plant as system and "
                                   "the controller as controller=")
        if not isinstance(system, control.StateSpace):
            raise FPDArgumentError(
                f"system must be a closed-loop control.StateSpace (or pass controller= with a "
                f"plant), got {type(system).__name__}")
        if control.isctime(system, strict=True):
            raise FPDArgumentError("system must be discrete-time, got a continuous-time one")
        n, nv, m, has_one = _closed_loop_parts(system)
        A, Bsys = np.asarray(system.A, float), np.asarray(system.B, float)
        C, Dsys = np.asarray(system.C, float), np.asarray(system.D, float)
        dt = system.dt
        default_cov = getattr(system, "noise_cov", None)
    else:
        if isinstance(controller, FPDDesign):
            controller = FPDController(controller)   # rejects finite-horizon designs
        if not isinstance(controller, FPDController):
            raise FPDArgumentError(
                f"controller must be an FPDController or a stationary FPDDesign, got "
                f"{type(controller).__name__}")
        A, B, dt = _plant_matrices(system)
        n = A.shape[0]
        m = nv = controller.ninputs_plant
        if B.shape != (n, m) or controller.nstates_plant != n:
            raise FPDDimensionError(
                f"system has A {A.shape} and B {B.shape}, but controller has gain "
                f"{controller.gain.shape} (expected B ({n}, {controller.ninputs_plant}) and "
                f"gain (m, {n}))")
        if dt is None or dt is True:
            dt = controller.dt
        elif controller.dt is not True and not np.isclose(dt, controller.dt):
            raise FPDArgumentError(f"system has dt = {dt} but controller has dt = "
                                   f"{controller.dt}")
        default_cov = getattr(system, "noise_cov", None)
        if default_cov is None:
            default_cov = controller.design.noise_cov

    # initial state(s)
    if x0 is None or isinstance(x0, (bool, np.bool_)):
        raise FPDArgumentError(f"x0 must be an array of real numbers, got {x0!r}")
    x0 = as_real_array(x0, "x0", "an array of real numbers")
    if x0.ndim == 0 and n == 1:
        x0 = x0.reshape(1)
    if x0.ndim not in (1, 2) or x0.shape[-1] != n:
        raise FPDDimensionError(f"x0 must be ({n},) or (n_runs, {n}), got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise FPDValueError("x0 must be finite, got NaN or Inf entries")

    # number of runs, from the first source that fixes it
    implied = [("n_runs", n_runs)]
    if x0.ndim == 2:
        implied.append(("x0", x0.shape[0]))
    if noise is not None:
        if not (isinstance(noise, (tuple, list)) and len(noise) == 2):
            raise FPDArgumentError("noise must be a pair (w, v) of arrays")
        w = _noise_array(noise[0], "noise[0] (w)", None, n, steps)
        v = _noise_array(noise[1], "noise[1] (v)", None, nv, steps)
        implied += [("noise[0] (w)", w.shape[0]), ("noise[1] (v)", v.shape[0])]
    given = [(k, r) for k, r in implied if r is not None]
    runs = given[0][1] if given else 1
    for k, r in given:
        if r != runs:
            raise FPDDimensionError(
                f"{k} implies {r} runs but {given[0][0]} implies {runs}")

    if noise is None:
        if noise_cov is None:
            noise_cov = default_cov
        if noise_cov is None:
            raise FPDArgumentError(
                "noise_cov is needed: the system carries no noise_cov attribute; pass "
                "noise_cov=(n, n) covariance of the process noise w, or noise=(w, v)")
        noise_cov = as_matrix(noise_cov, "noise_cov", (n, n), spd=True)
        rng = as_rng(rng)
        # w_k = chol(noise_cov) z_k, then v_k ~ N(0, I)
        chol = np.linalg.cholesky(noise_cov)
        w = np.einsum("ij,rjk->rik", chol, rng.standard_normal((runs, n, steps)))
        v = rng.standard_normal((runs, nv, steps))
    x0 = np.broadcast_to(x0, (runs, n))

    # Drive of the state recursion and of the outputs, time-first: F[k] is (runs, n)
    if controller is None:
        ext = np.concatenate([w, v] + ([np.ones((runs, 1, steps))] if has_one else []), axis=1)
        extT = ext.transpose(2, 0, 1)                      # (steps, runs, nin)
        F = extT @ Bsys.T                                  # B [w; v; (1)]
        Acl = A
    else:
        K, k0, L = controller.gain, controller.offset, controller.noise_gain
        vT = v.transpose(2, 0, 1)                          # (steps, runs, m)
        ff = vT @ L.T + k0                                 # L v + k0
        F = w.transpose(2, 0, 1) + ff @ B.T                # w + B (L v + k0)
        Acl = A - B @ K

    X = np.empty((steps + 1, runs, n))
    X[0] = x0
    AclT = Acl.T
    with Progress(steps, "simulate", enabled=progress) as bar:
        for k in range(steps):
            # x_{k+1} = Acl x_k + F_k   (all runs at once)
            np.matmul(X[k], AclT, out=X[k + 1])
            X[k + 1] += F[k]
            bar.update()

    if controller is None:
        # u_k = C[n:] x_k + D[n:] [w_k; v_k; (1)]
        U = X[:steps] @ C[n:].T + extT @ Dsys[n:].T
    else:
        U = X[:steps] @ (-K.T) + ff                        # u_k = -K x_k + k0 + L v_k
    states = np.ascontiguousarray(X.transpose(1, 2, 0))
    inputs = np.ascontiguousarray(U.transpose(1, 2, 0))
    t = np.arange(steps + 1) * _time_step(dt)
    return SimulationResult(t=t, states=states, inputs=inputs, w=np.asarray(w), v=np.asarray(v))

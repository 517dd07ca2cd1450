"""Vectorised Monte-Carlo simulation of the stochastic closed loop: the package's one core.

All runs advance together: one batched matrix product per time step, no Python loop over
runs. The conventions every simulation of the package follows live here: ``x0`` is
``(N,)`` or ``(N, n_runs)``, one column per run (:func:`initial_states`); arrays are
time-last; the noise is drawn by one seeding rule (:func:`noise_blocks`).

The result is a multi-trace :class:`control.TimeResponseData` (one trace per run) with
python-control's time-last layout (``states[i, r, k]`` is state ``i`` of run ``r`` at time
``k``) and python-control's meaning of ``inputs``: the external inputs of the simulated
closed loop (noise included).
"""

import numbers
import re
from typing import NamedTuple

import control
import numpy as np

from .._progress import Progress
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.validation import (
    as_initial_state,
    as_int,
    as_matrix,
    as_positive,
    as_real_array,
    as_rng,
    as_square,
    check_memory,
    nbytes_of,
)
from .controller import OFFSET_INPUT, FPDController
from .fpd import FPDDesign
from .loop import signal_labels

__all__ = ["simulate", "SimulationResult"]

_W_LABEL = re.compile(r"w\[\d+\]\Z")
_V_LABEL = re.compile(r"v\[\d+\]\Z")
#: Time points per block: the input drive ``B u`` of a block is formed in one product, and
#: the noise of a block is drawn at once (:func:`noise_blocks`).
NOISE_BLOCK = 64


class SimulationResult(control.TimeResponseData):
    """Monte-Carlo trajectories: a multi-trace ``control.TimeResponseData``, one trace per run.

    Everything python-control offers works: ``.time``, ``.states`` (n, n_runs, T),
    ``.outputs`` (p, n_runs, T), ``.inputs`` (the closed loop's external inputs, noise
    included, (q, n_runs, T)), signal names as indices (``res.outputs['u[0]']``),
    ``.plot()``, ``.to_pandas()``. ``T = steps + 1`` time points ``0, dt, ..., steps * dt``.
    Made by :func:`simulate` and :func:`~fpd_control.simulate_output_feedback`; the arrays
    are kept as given, without a copy.

    Parameters
    ----------
    time : (T,) ndarray
        The time points.
    outputs : (p, n_runs, T) ndarray
        The outputs of the loop, one trace per run.
    states : (N, n_runs, T) ndarray
        The states of the loop; ``states[:, :, 0]`` is ``x0``.
    inputs : (q, n_runs, T) ndarray
        Every input of the loop: the noise that was drawn and the deterministic inputs.
    output_labels, state_labels, input_labels : list of str
        The signal names, in the order of the rows of ``outputs``, ``states``, ``inputs``.
    w_index, v_index : list of int
        The rows of ``inputs`` that are process noise (``w[i]``) and standard-normal
        controller noise (``v[j]``): what :attr:`w` and :attr:`v` return.
    sysname : str, optional
        Name of the simulated system (used in the plot title).

    Attributes
    ----------
    n_runs : int
        Number of runs (``ntraces``).
    w : (n_w, n_runs, T) ndarray
        The process noise used (the inputs labelled ``w[i]``); its last column only enters
        the outputs at the last time.
    v : (n_v, n_runs, T) ndarray
        The standard-normal controller noise used (the inputs labelled ``v[j]``).

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> _, clsys = fpd.create_fpd_iosystem(np.array([[0.9]]), np.array([[1.0]]), 0.1, 1.0)
    >>> res = fpd.simulate(clsys, [1.0], 10, n_runs=5, rng=0)
    >>> isinstance(res, control.TimeResponseData) and res.ntraces == res.n_runs == 5
    True
    >>> bool(res.states.shape == (1, 5, 11) and np.all(res.states[:, :, 0] == 1.0))
    True
    """

    def __init__(
        self,
        time,
        outputs,
        states,
        inputs,
        *,
        output_labels,
        state_labels,
        input_labels,
        w_index,
        v_index,
        sysname=None,
    ):
        ntraces = np.shape(states)[1]
        # TimeResponseData copies the arrays it is given; a large Monte Carlo would need
        # twice its memory for a moment. It is built on the first time point (which checks
        # shapes and labels) and then given the whole arrays, its documented attributes t,
        # y, x and u, without a copy.
        super().__init__(
            time[:1],
            outputs[..., :1],
            states[..., :1],
            inputs[..., :1],
            issiso=False,
            output_labels=output_labels,
            state_labels=state_labels,
            input_labels=input_labels,
            multi_trace=True,
            trace_labels=[f"run {r}" for r in range(ntraces)],
            trace_types=[None] * ntraces,
            plot_inputs=False,
            sysname=sysname,
            title=f"Monte Carlo of {sysname} ({ntraces} runs)",
        )
        self.t, self.y, self.x, self.u = time, outputs, states, inputs
        self._w_index, self._v_index = list(w_index), list(v_index)

    @property
    def n_runs(self):
        """Number of runs."""
        return self.ntraces

    @property
    def w(self):
        """Process noise used, (n_w, n_runs, T)."""
        return self.u[self._w_index]

    @property
    def v(self):
        """Standard-normal controller noise used, (n_v, n_runs, T)."""
        return self.u[self._v_index]

    def plot(self, *args, **kwargs):
        """:meth:`control.TimeResponseData.plot` with Monte-Carlo defaults.

        The runs are overlaid (``overlay_traces=True``) as thin solid lines, without a legend
        entry per run beyond ten runs; the noise inputs are not plotted
        (``plot_inputs=False``). Every keyword of :func:`control.time_response_plot`
        overrides these.

        Parameters
        ----------
        *args, **kwargs
            Passed to :meth:`control.TimeResponseData.plot` (the arguments of
            :func:`control.time_response_plot`). Positional arguments (line formats) keep
            python-control's line width and transparency instead of the thin lines.

        Returns
        -------
        control.ControlPlot
            The plot object of python-control (``.figure``, ``.axes``, ``.lines``).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> _, clsys = fpd.create_fpd_iosystem(np.array([[0.9]]), np.array([[1.0]]), 0.1, 1.0)
        >>> cplt = fpd.simulate(clsys, [1.0], 20, n_runs=30, rng=0).plot()
        >>> cplt.axes.shape                     # outputs x[0] and u[0]
        (2, 1)
        """
        kwargs.setdefault("overlay_traces", True)
        if self.ntraces > 1:
            kwargs.setdefault("trace_props", [{"linestyle": "-"}])
            if len(args) == 0:
                kwargs.setdefault("linewidth", 0.8)
                kwargs.setdefault("alpha", max(0.1, min(1.0, 3.0 / np.sqrt(self.ntraces))))
        if self.ntraces > 10:
            kwargs.setdefault("legend_loc", False)
        return super().plot(*args, **kwargs)

    def mean_states(self):
        """Mean state over the runs, (n, T).

        Returns
        -------
        (n, T) ndarray
            ``states.mean(axis=1)``: the mean of each state over the runs at each time point.
        """
        return self.x.mean(axis=1)

    def state_covariance(self, step=-1):
        """Sample covariance (n, n) of the state over the runs at ``step`` (needs 2 runs).

        Parameters
        ----------
        step : int, default -1
            An index into the ``T = steps + 1`` time points: ``0 .. steps``, or negative from
            the end down to ``-(steps + 1)`` (default the last time point).

        Returns
        -------
        (n, n) ndarray
            The unbiased sample covariance (normalised by ``n_runs - 1``) of the states of
            the runs at that time point.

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
        npoints = self.x.shape[2]
        if not -npoints <= step < npoints:
            raise FPDDimensionError(
                f"step must be in {-npoints}..{npoints - 1} (the result "
                f"has {npoints} time points), got {step}"
            )
        if self.n_runs < 2:
            raise FPDValueError("state_covariance needs n_runs >= 2")
        X = self.x[:, :, int(step)]
        return np.atleast_2d(np.cov(X, rowvar=True))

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
        >>> quiet = (np.zeros((1, 21)), np.zeros((1, 21)))   # noise off: the mean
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
    trailing = np.argmin(inside[..., ::-1], axis=-1)  # steps inside at the end
    trailing = np.where(inside.all(axis=-1), T, trailing)
    return np.where(inside[..., -1], T - trailing, -1)


def _closed_loop_from(plant, controller):
    """Form (b): the loop ``x' = (A - BK) x + w + B (L v + k0)``, ``[x; u]`` as outputs."""
    if isinstance(controller, FPDDesign):
        controller = FPDController(controller)  # rejects finite-horizon designs
    if not isinstance(controller, FPDController):
        raise FPDArgumentError(
            f"controller must be an FPDController or a stationary FPDDesign, got "
            f"{type(controller).__name__}"
        )
    if controller.nstates:
        raise FPDArgumentError(
            "controller has integrator states; simulate the closed loop "
            "of create_fpd_iosystem(sys, design) instead (form (a))"
        )
    if isinstance(plant, control.StateSpace):
        if control.isctime(plant, strict=True):
            raise FPDArgumentError("system must be discrete-time, got a continuous-time one")
        A, B, dt = as_matrix(plant.A, "system.A"), as_matrix(plant.B, "system.B"), plant.dt
    elif isinstance(plant, tuple) and len(plant) == 2:
        A = as_square(plant[0], "A")
        B, dt = as_matrix(plant[1], "B", (A.shape[0], None)), None
    else:
        raise FPDArgumentError(
            f"system must be a control.StateSpace or a pair (A, B), got {type(plant).__name__}"
        )
    n, m = A.shape[0], controller.ninputs_plant
    if B.shape != (n, m) or controller.nstates_plant != n:
        raise FPDDimensionError(
            f"system has A {A.shape} and B {B.shape}, but controller has gain "
            f"{controller.gain.shape} (expected B ({n}, {m}) and gain (m, {n}))"
        )
    if dt is None or dt is True:
        dt = controller.dt
    elif controller.dt is not True and not np.isclose(dt, controller.dt):
        raise FPDArgumentError(f"system has dt = {dt} but controller has dt = {controller.dt}")
    K, k0, L = controller.gain, controller.offset, controller.noise_gain
    one = controller.offset_input
    # x' = (A - BK) x + [I, B L, (B k0)] [w; v; (1)];  [x; u] = [I; -K] x + [0; [0, L, (k0)]]
    Bcl = np.hstack([np.eye(n), B @ L] + ([B @ k0.reshape(m, 1)] if one else []))
    Dcl = np.zeros((n + m, Bcl.shape[1]))
    Dcl[n:, n : n + m] = L
    if one:
        Dcl[n:, -1] = k0
    inputs = signal_labels("w", n) + signal_labels("v", m) + ([OFFSET_INPUT] if one else [])
    loop = control.StateSpace(
        A - B @ K,
        Bcl,
        np.vstack([np.eye(n), -K]),
        Dcl,
        dt,
        inputs=inputs,
        states=signal_labels("x", n),
        outputs=signal_labels("x", n) + signal_labels("u", m),
        name="fpd_closed_loop",
    )
    noise_cov = getattr(plant, "noise_cov", None)
    if noise_cov is None and controller.design is not None:
        noise_cov = controller.design.noise_cov
    return loop, noise_cov


def _unit_vectors(M, axis):
    """Indices ``j`` where ``M`` (taken along ``axis``) is a unit vector ``e_i``, and the
    ``i``: the columns of ``B`` that add an input to one state, the rows of ``C`` that copy
    one state to an output."""
    M = M if axis == 0 else M.T
    ones = (M == 1.0) & (np.count_nonzero(M, axis=0) == 1)
    js = np.flatnonzero(ones.any(axis=0))
    return js, np.argmax(ones[:, js], axis=0)


def _index(idx):
    """A list of indices as a slice when it is a contiguous range (numpy's fancy indexing
    on the last axis copies element by element, a slice does not), else an array."""
    idx = np.asarray(idx, dtype=int).reshape(-1)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def _recursion(loop, x0, T, runs, fill, zero_inputs, progress):
    """``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k + D u_k`` for all runs at ``T`` time points.

    Arrays are (time, signal, run): ``X`` (T, N, runs), ``Y`` (T, p, runs) and the inputs
    ``U`` (T, nin, runs), which ``fill(k0, k1, U[k0:k1])`` writes block by block; a signal
    of one time step is then a contiguous row over the runs. Blocks of ``NOISE_BLOCK`` steps
    keep the work in cache: the block's inputs, its drive ``B u``, the recursion, then its
    outputs. The usual structure of a closed loop is used, not assumed: inputs known to be
    zero (``zero_inputs``) are skipped, inputs whose columns of ``B`` are distinct unit
    vectors (process noise ``w``) are added, and outputs whose rows of ``C`` are unit vectors
    with zero rows of ``D`` (the states among ``[x; u]``) are copied.
    """
    A, B = np.asarray(loop.A, float), np.asarray(loop.B, float)
    C, D = np.asarray(loop.C, float), np.asarray(loop.D, float)
    N, nin, p = A.shape[0], B.shape[1], C.shape[0]
    live = np.setdiff1d(np.arange(nin), zero_inputs)
    add_j, add_i = _unit_vectors(B[:, live], 0)  # B[:, j] = e_i: add u_j to x_i
    _, first = np.unique(add_i, return_index=True)  # one input per state
    add_j, add_i = live[add_j[np.sort(first)]], add_i[np.sort(first)]
    mul = np.setdiff1d(live, add_j)
    copy_r, copy_i = _unit_vectors(C, 1)  # C[r] = e_i and D[r] = 0: copy x_i
    keep = ~np.any(D[copy_r], axis=1)
    copy_r, copy_i = copy_r[keep], copy_i[keep]
    rest = np.setdiff1d(np.arange(p), copy_r)
    d_cols = live[np.any(D[np.ix_(rest, live)], axis=0)] if rest.size else live[:0]
    Bm, Cr, Dr = B[:, mul], C[rest], D[np.ix_(rest, d_cols)]
    add_j, add_i, mul, copy_r, copy_i, rest_, d_cols_ = (
        _index(i) for i in (add_j, add_i, mul, copy_r, copy_i, rest, d_cols)
    )

    X, Y, U = np.empty((T, N, runs)), np.empty((T, p, runs)), np.zeros((T, nin, runs))
    X[0] = x0
    # work buffers reused by every block: fresh large temporaries cost page faults each time
    Fb, Yb, Db = (np.empty((NOISE_BLOCK, r, runs)) for r in (N, rest.size, rest.size))
    with Progress(T - 1, "simulate", enabled=progress) as bar:
        for k0 in range(0, T, NOISE_BLOCK):
            k1 = min(k0 + NOISE_BLOCK, T)
            Ub, F = U[k0:k1], Fb[: k1 - k0]
            fill(k0, k1, Ub)
            np.matmul(Bm, Ub[:, mul], out=F)  # B u_k for the block
            F[:, add_i] += Ub[:, add_j]
            for k in range(k0, min(k1, T - 1)):
                # x_{k+1} = A x_k + B u_k   (all runs at once)
                np.matmul(A, X[k], out=X[k + 1])
                X[k + 1] += F[k - k0]
                bar.update()
            # y_k = C x_k + D u_k
            Y[k0:k1, copy_r] = X[k0:k1, copy_i]
            if rest.size:
                Yr, Dr_u = Yb[: k1 - k0], Db[: k1 - k0]
                np.matmul(Cr, X[k0:k1], out=Yr)
                np.matmul(Dr, Ub[:, d_cols_], out=Dr_u)
                np.add(Yr, Dr_u, out=Y[k0:k1, rest_])
    return X, Y, U


# ---------------------------------------------------------------------------------------------
# The simulation core: one x0 orientation, one time-last layout, one seeding rule


def as_signal_array(a, name, rows, runs, T):
    """A time-last signal: (rows, runs, T), or (rows, T) for one run / shared by all runs."""
    arr = as_real_array(a, name, "an array of real numbers")
    if arr.ndim == 2 and arr.shape == (rows, T):
        arr = arr[:, np.newaxis, :]
    if (
        arr.ndim != 3
        or arr.shape[0] != rows
        or arr.shape[2] != T
        or (runs is not None and arr.shape[1] not in (runs, 1))
    ):
        shown = "n_runs" if runs is None else runs
        raise FPDDimensionError(
            f"{name} must be ({rows}, {shown}, {T}) or ({rows}, {T}) (signals, runs, steps + 1 "
            f"time points), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def initial_states(x0, name, n, *, runs=None):
    """The package's one ``x0`` convention: ``(n,)`` shared by every run, or ``(n, n_runs)``,
    one column per run, as python-control's ``X0`` and a multi-trace result's
    ``states[:, :, 0]``.

    A 2-D ``x0`` that only fits the other orientation (one row per run) is refused with a
    message saying to transpose it; a square one (``n_runs == n``) is read by columns.

    Examples
    --------
    >>> import fpd_control as fpd
    >>> initial_states([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "x0", 2).shape   # 3 runs
    (2, 3)
    >>> try:
    ...     initial_states(np.zeros((3, 2)), "x0", 2)
    ... except fpd.FPDDimensionError as exc:
    ...     "pass x0.T" in str(exc)
    True
    """
    try:
        shape = None if isinstance(x0, str) else np.shape(x0)
    except ValueError:  # ragged: as_initial_state says so
        shape = None
    if shape is not None and len(shape) == 2 and shape[0] != n and shape[1] == n:
        raise FPDDimensionError(
            f"{name} must be ({n},) or ({n}, n_runs): one column per run, as python-control's "
            f"X0 and the result's states[:, :, 0]; got {shape}, which reads as one row per "
            f"run: pass {name}.T"
        )
    return as_initial_state(x0, name, n, runs=runs)


def resolve_runs(sources):
    """The number of runs that every source implies.

    Parameters
    ----------
    sources : list of (str, int or None)
        What implies a number of runs (``"n_runs"``, ``"x0"``, ``"noise"``) and that number
        (``None``: nothing implied).

    Returns
    -------
    int
        The common number, 1 when nothing implies one.

    Raises
    ------
    FPDDimensionError
        Two sources imply different numbers; the message names both.
    """
    given = [(k, r) for k, r in sources if r is not None]
    runs = given[0][1] if given else 1
    for k, r in given:
        if r != runs:
            raise FPDDimensionError(f"{k} implies {r} runs but {given[0][0]} implies {runs}")
    return runs


class NoiseGroup(NamedTuple):
    """A group of Gaussian noise inputs of a linear loop, drawn together."""

    #: Indices of the group's inputs among the loop's.
    index: list
    #: Lower factor ``F`` (``F F'`` the covariance), ``(k,)`` standard deviations, or ``None``
    #: (standard normal).
    factor: np.ndarray | None = None
    #: Pre-sampled values ``(k, n_runs or 1, T)`` that replace the draws, or ``None``.
    given: np.ndarray | None = None


def noise_blocks(rng, sizes, runs, T, *, block=NOISE_BLOCK):
    """The package's one seeding rule: standard normals, block by block of time points.

    For each block of ``block`` consecutive time points ``k0 .. k1 - 1`` (the last one
    shorter), one array ``(k1 - k0, size, runs)`` per group, in the order of ``sizes``, drawn
    by ``rng.standard_normal``. :func:`simulate`, ``simulate_output_feedback`` and
    ``simulate_lattice`` all draw their noise this way (a seed means the same thing to
    each), and the draws of a block do not depend on how many blocks follow: with one group,
    a longer run starts with the shorter run's noise.

    Yields
    ------
    k0, k1 : int
    draws : list of (k1 - k0, size, runs) ndarray
        Views of buffers reused for the next block: use them before the next one.

    Examples
    --------
    >>> def draws(T):
    ...     blocks = noise_blocks(np.random.default_rng(0), [2], 3, T)
    ...     return np.concatenate([d[0].copy() for _, _, d in blocks])
    >>> z, zl = draws(100), draws(130)
    >>> z.shape, bool(np.array_equal(z, zl[:100]))
    ((100, 2, 3), True)
    """
    buffers = [np.empty((block, size, runs)) for size in sizes]
    for k0 in range(0, T, block):
        k1 = min(k0 + block, T)
        yield k0, k1, [rng.standard_normal(out=buf[: k1 - k0]) for buf in buffers]


def _scale_into(Ub, idx, z, factor):
    """``Ub[:, idx] = factor @ z`` over the signal axis of a (time, signal, run) block."""
    if factor is None:
        Ub[:, idx] = z
    elif isinstance(idx, slice):  # in place
        if factor.ndim == 1:
            np.multiply(z, factor[:, None], out=Ub[:, idx])
        else:
            np.matmul(factor, z, out=Ub[:, idx])
    else:
        Ub[:, idx] = z * factor[:, None] if factor.ndim == 1 else factor @ z


def _input_filler(groups, fixed, ones, runs, T, rng):
    """``fill(k0, k1, Ub)``: the loop's inputs of time points ``k0 .. k1 - 1`` into the block
    ``Ub`` (time, input, run): the noise groups (drawn by :func:`noise_blocks` or given),
    the fixed inputs and the constant ones. Called once per block, in order."""
    drawn = [g for g in groups if g.given is None and len(g.index)]
    blocks = noise_blocks(rng, [len(g.index) for g in drawn], runs, T) if drawn else None
    at = [_index(g.index) for g in groups]
    ones_at = _index(ones)

    def given(values, k0, k1):  # (signals, runs or 1, T) -> (k1 - k0, signals, runs)
        return np.broadcast_to(values[:, :, k0:k1], (len(values), runs, k1 - k0)).transpose(2, 0, 1)

    def fill(k0, k1, Ub):
        draws = iter(next(blocks)[2]) if blocks is not None else None
        for g, idx in zip(groups, at, strict=True):
            if g.given is not None:
                Ub[:, idx] = given(g.given, k0, k1)
            elif len(g.index):
                _scale_into(Ub, idx, next(draws), g.factor)
        Ub[:, ones_at] = 1.0
        if fixed is not None:
            Ub[:, _index(fixed[0])] = given(fixed[1], k0, k1)

    return fill


def simulate_loop(
    loop,
    x0,
    steps,
    runs,
    groups,
    *,
    fixed=None,
    ones=(),
    rng=None,
    memory_limit=None,
    progress=False,
    what="simulate",
):
    """The one simulation core: ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k + D u_k`` of a
    discrete linear loop for all runs at once, as a :class:`SimulationResult`.

    Parameters
    ----------
    loop : control.StateSpace
        The discrete linear loop (validated by the caller).
    x0 : (N,) or (N, runs) ndarray
        Initial state, from :func:`initial_states`.
    steps : int
        Number of steps; ``T = steps + 1`` time points ``0, dt, ..., steps * dt``.
    runs : int
        Number of runs, from :func:`resolve_runs`.
    groups : list of NoiseGroup
        The Gaussian noise inputs, drawn in this order by :func:`noise_blocks` (or given).
    fixed : (index, (q, runs or 1, T) ndarray), optional
        Deterministic inputs and their values; the other inputs are 0.
    ones : list of int
        Inputs held at 1.
    rng : numpy.random.Generator
    memory_limit : int, optional
        Budget of :func:`~fpd_control.numerics.validation.check_memory`.
    progress : bool
    what : str
        The caller, for the memory message.

    Raises
    ------
    SizeLimitError
        The result and its work arrays would exceed ``memory_limit``.
    """
    N, nin, p, T = loop.nstates, loop.ninputs, loop.noutputs, steps + 1
    check_memory(
        nbytes_of((T, runs, N + nin + p), (NOISE_BLOCK, runs, 2 * N + 2 * p + nin)),
        f"{what}(steps={steps}, n_runs={runs}) of a loop with {N} states, {nin} "
        f"inputs and {p} outputs",
        memory_limit,
    )
    used = {i for g in groups for i in g.index} | set(ones) | set(fixed[0] if fixed else [])
    zero = [i for i in range(nin) if i not in used]
    fill = _input_filler(groups, fixed, ones, runs, T, rng)
    x0 = x0[:, None] if x0.ndim == 1 else x0
    X, Y, U = _recursion(loop, x0, T, runs, fill, zero, progress)
    labels = list(loop.input_labels)
    dt = loop.dt
    return SimulationResult(  # (T, signal, run) -> python-control's (signal, run, T)
        np.arange(T) * (1.0 if dt is None or dt is True else float(dt)),
        Y.transpose(1, 2, 0),
        X.transpose(1, 2, 0),
        U.transpose(1, 2, 0),
        output_labels=list(loop.output_labels),
        state_labels=list(loop.state_labels),
        input_labels=labels,
        w_index=[i for i, s in enumerate(labels) if _W_LABEL.match(s)],
        v_index=[i for i, s in enumerate(labels) if _V_LABEL.match(s)],
        sysname=loop.name,
    )


def simulate(
    system,
    x0,
    steps,
    *,
    controller=None,
    noise_cov=None,
    n_runs=None,
    rng=None,
    noise=None,
    U=None,
    memory_limit=None,
    progress=False,
):
    """Monte-Carlo simulation of the randomised closed loop, all runs at once.

    Two forms:

    (a) ``simulate(clsys, x0, steps)``: ``clsys`` is a discrete linear closed loop, e.g.
        from :func:`~fpd_control.create_fpd_iosystem` or
        :meth:`~fpd_control.DistributedFPD.closed_loop`. Its inputs are recognised by their
        labels: ``w[i]`` process noise ``~ N(0, noise_cov)``, ``v[j]`` standard-normal
        controller noise, ``'one'`` held at 1, and any other input (``xd``, ``ud``,
        disturbances) deterministic, given by ``U`` (default 0). Then
        ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k + D u_k`` with ``u_k`` those inputs.
    (b) ``simulate(plant, x0, steps, controller=ctrl)``: ``plant`` is a discrete
        ``control.StateSpace`` (only ``A``, ``B`` are used) or a pair ``(A, B)``, ``ctrl``
        an :class:`~fpd_control.FPDController` without integrators (or a stationary
        design); then ``x_{k+1} = A x_k + B u_k + w_k`` with ``u_k = -K x_k + k0 + L v_k``:
        the closed loop with inputs ``w``, ``v`` (``'one'``) and outputs ``x``, ``u``.

    Parameters
    ----------
    system : control.StateSpace or (A, B)
        The closed loop (form a) or the plant (form b).
    x0 : (N,) or (N, n_runs) array_like
        Initial state of the closed loop, shared by all runs or one column per run: the
        package's one convention (python-control's ``X0``, and ``result.states[:, :, 0]``).
        An ``(n_runs, N)`` array (one row per run) is refused with a message to transpose
        it; a square one is read by columns.
    steps : int
        Number of time steps (``>= 1``); the result has ``T = steps + 1`` time points.
    controller : FPDController or FPDDesign, optional
        The controller of form (b).
    noise_cov : (n_w, n_w) array_like, scalar or (n_w,) variances, optional
        Covariance (SPD) of the process noise ``w``. Default: ``system.noise_cov`` if the
        system carries one (as ``create_fpd_iosystem``'s and ``DistributedFPD``'s do), else
        ``controller.design.noise_cov``. Ignored when ``noise`` is given.
    n_runs : int, optional
        Number of runs; default 1, or the number of runs of ``noise``, ``U`` or a 2-D ``x0``.
    rng : None, int or numpy.random.Generator, optional
        Random source (never the global RNG), drawn by the package's one seeding rule
        (:func:`noise_blocks`): for each block of 64 time points, standard normals
        ``(64, n_w, n_runs)`` for ``w`` (then multiplied by the Cholesky factor of
        ``noise_cov``), then ``(64, n_v, n_runs)`` for ``v``.
    noise : tuple (w, v), optional
        Pre-sampled noise, ``w`` (n_w, n_runs, T) and ``v`` (n_v, n_runs, T) (2-D arrays
        (n_w, T) are one run); replaces sampling, e.g. to compare with
        ``control.forced_response``.
    U : array_like, optional
        Values of the other inputs, in the order of ``system.input_labels``: (q,) constant,
        (q, T) shared by all runs, or (q, n_runs, T). Default 0.
    memory_limit : int, optional
        Budget in bytes for the result and its work arrays (default 4 GiB); a larger
        request is refused before anything is allocated.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    SimulationResult
        A ``control.TimeResponseData`` with one trace per run: ``time`` (T,), ``states``
        (N, n_runs, T), ``outputs`` (p, n_runs, T), ``inputs`` (all inputs of the loop,
        (q_all, n_runs, T)), and ``w``, ``v``, ``mean_states``, ``state_covariance``,
        ``settling_step``.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``system``/``controller``/``rng``, continuous time, no noise
        covariance known, no noise inputs, bad ``steps``/``n_runs``.
    FPDDimensionError
        Wrong shape of ``x0``, ``noise`` or ``U``.
    FPDValueError
        ``noise_cov`` not symmetric positive definite, NaN/Inf.
    SizeLimitError
        The arrays would exceed ``memory_limit`` (the message gives the estimate).

    Notes
    -----
    Form (a) is exactly ``control.forced_response(clsys, T, U_all, x0)`` on
    ``T = dt * arange(steps + 1)`` with ``U_all`` the result's ``inputs`` of a run, for every
    run at once: each time step costs one ``(N, N) @ (N, n_runs)`` product, and the input
    drive ``B u`` and the outputs are formed for 64 steps per product. The random draws are
    made block by block: for each block of 64 time points, ``w`` then ``v``. The same core
    (:func:`simulate_loop`: one ``x0`` orientation, time-last arrays, one seeding rule)
    runs :func:`~fpd_control.simulate_output_feedback`, and
    :func:`~fpd_control.simulate_lattice` shares its ``x0`` convention and seeding rule.

    Speed, measured by ``benchmarks/bench_simulate.py`` (1,000 runs x 1,000 steps of a
    50-state loop with 10 inputs, ``OPENBLAS_NUM_THREADS=1``, medians of 5 interleaved
    rounds on a shared 2-core machine): 4.4 s here, the sampling of the 6e7 normal draws
    included, against 9.1 s for ``control.forced_response`` looped over the runs on the same
    inputs (ratio 2.1); on pre-sampled noise 2.2 s (ratio 4.4). Memory: the result holds
    ``8 (N + q + p) T n_runs`` bytes (1.8 GB there), refused above ``memory_limit``.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> ctrl, clsys = fpd.create_fpd_iosystem(A, B, 0.1 * np.eye(2), [[0.5]])
    >>> res = fpd.simulate(clsys, [1.0, -1.0], 50, n_runs=200, rng=1)
    >>> res.states.shape, res.outputs["u[0]"].shape
    ((2, 200, 51), (200, 51))
    >>> fr = control.forced_response(clsys, res.time, res.inputs[:, 7], X0=[1.0, -1.0])
    >>> bool(np.allclose(fr.states, res.states[:, 7], rtol=0, atol=1e-12))
    True
    """
    steps = as_int(steps, "steps", minimum=1)
    if n_runs is not None:
        n_runs = as_int(n_runs, "n_runs", minimum=1)
    loop, default_cov = _loop_of(system, controller)
    sig = _input_signals(loop)
    T = steps + 1
    x0 = initial_states(x0, "x0", loop.nstates)
    sources = [("n_runs", n_runs)] + ([("x0", x0.shape[1])] if x0.ndim == 2 else [])
    w = v = U_arr = None
    if noise is not None:
        if not (isinstance(noise, (tuple, list)) and len(noise) == 2):
            raise FPDArgumentError("noise must be a pair (w, v) of arrays")
        w = as_signal_array(noise[0], "noise[0] (w)", len(sig.w), None, T)
        v = as_signal_array(noise[1], "noise[1] (v)", len(sig.v), None, T)
        sources += [("noise[0] (w)", w.shape[1]), ("noise[1] (v)", v.shape[1])]
    if U is not None:
        U_arr = as_real_array(U, "U", "an array of real numbers")
        if U_arr.ndim == 1 and U_arr.shape == (len(sig.u),):
            U_arr = np.repeat(U_arr[:, None, None], T, axis=2)
        inputs = [loop.input_labels[i] for i in sig.u][:6]
        U_arr = as_signal_array(U_arr, f"U (inputs {inputs})", len(sig.u), None, T)
        if U_arr.shape[1] > 1:
            sources.append(("U", U_arr.shape[1]))
    runs = resolve_runs(sources)
    chol = None
    if noise is None and sig.w:
        chol = _noise_factor(default_cov if noise_cov is None else noise_cov, len(sig.w))
    return simulate_loop(
        loop,
        x0,
        steps,
        runs,
        [NoiseGroup(sig.w, chol, w), NoiseGroup(sig.v, None, v)],
        fixed=None if U is None else (sig.u, U_arr),
        ones=sig.one,
        rng=as_rng(rng) if noise is None else None,
        memory_limit=memory_limit,
        progress=progress,
        what="simulate",
    )


class _InputSignals(NamedTuple):
    """The inputs of a closed loop by role, recognised by their labels."""

    w: list  # process noise 'w[i]'
    v: list  # standard-normal controller noise 'v[j]'
    one: list  # the constant input 'one'
    u: list  # any other input: deterministic


def _input_signals(loop):
    """The loop's inputs by label; a loop without noise inputs is refused."""
    labels = list(loop.input_labels)
    w = [i for i, s in enumerate(labels) if _W_LABEL.match(s)]
    v = [i for i, s in enumerate(labels) if _V_LABEL.match(s)]
    one = [i for i, s in enumerate(labels) if s == OFFSET_INPUT]
    if not (w or v):
        raise FPDArgumentError(
            f"system has no noise inputs (labels 'w[i]' for process noise, 'v[j]' for "
            f"controller noise), got inputs {labels[:8]}{'...' if len(labels) > 8 else ''}; "
            f"label them as create_fpd_iosystem does, or use control.forced_response"
        )
    special = set(w + v + one)
    return _InputSignals(w, v, one, [i for i in range(len(labels)) if i not in special])


def _loop_of(system, controller):
    """Form (a): the closed loop itself; form (b): the loop of a plant and a controller.
    Returns the loop and the noise covariance it carries (or ``None``)."""
    if controller is not None:
        return _closed_loop_from(system, controller)
    if isinstance(system, FPDController):
        raise FPDArgumentError(
            "system is an FPDController; pass the plant as system and the controller as controller="
        )
    if not isinstance(system, control.StateSpace):
        raise FPDArgumentError(
            f"system must be a linear closed loop (control.StateSpace), or a plant with "
            f"controller=, got {type(system).__name__}; a loop with a nonlinear "
            f"estimator is simulated with control.input_output_response"
        )
    if control.isctime(system, strict=True):
        raise FPDArgumentError("system must be discrete-time, got a continuous-time one")
    return system, getattr(system, "noise_cov", None)


def _noise_factor(noise_cov, nw):
    """The lower Cholesky factor of the process-noise covariance (or a clear error)."""
    if noise_cov is None:
        raise FPDArgumentError(
            "noise_cov is needed: the system carries no noise_cov attribute; pass "
            "noise_cov=(n_w, n_w) covariance of the process noise w, or noise=(w, v)"
        )
    chol = np.linalg.cholesky(as_matrix(noise_cov, "noise_cov", (nw, nw), spd=True))
    return np.diag(chol).copy() if not np.any(chol - np.diag(np.diag(chol))) else chol

"""Seeded Monte Carlo of an output-feedback closed loop.

:func:`simulate_output_feedback` runs the closed loop of
:func:`~fpd_control.output.loop.create_fpd_output_iosystem` (or any discrete linear loop
whose last inputs are Gaussian noise) on the package's one simulation core,
:func:`fpd_control.design.simulation.simulate_loop`: the same ``x0`` convention, time-last
result (a :class:`~fpd_control.SimulationResult`, a python-control ``TimeResponseData``)
and seeding rule as :func:`~fpd_control.simulate`.
"""

import control
import numpy as np

from ..design.simulation import (
    NoiseGroup,
    as_signal_array,
    initial_states,
    resolve_runs,
    simulate_loop,
)
from ..errors import FPDArgumentError, FPDDimensionError
from ..numerics.validation import as_int, as_matrix, as_real_array, as_rng

__all__ = ["simulate_output_feedback"]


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
    memory_limit=None,
    progress=False,
):
    """Seeded, vectorised Monte Carlo of a stochastic closed loop, all runs at once.

    The last ``nw`` inputs of ``clsys`` are white Gaussian noise of covariance ``noise_cov``
    (``[w; e; v]`` for :func:`create_fpd_output_iosystem`'s loop); the ``q`` inputs before
    them are references held at ``reference``. Each run is exactly
    ``control.forced_response(clsys, T, U[:, r], x0[:, r])`` on the same inputs.

    Parameters
    ----------
    clsys : control.StateSpace
        Discrete closed loop, e.g. the ``clsys`` of :func:`create_fpd_output_iosystem`.
    x0 : (nstates,) or (nstates, n_runs) array_like
        Initial state of the closed loop (plant states, then the estimator's: its initial
        state is the prior mean of ``x[0]``), shared by all runs or one column per run: the
        convention of :func:`~fpd_control.simulate` and python-control (``x0`` is the
        result's ``states[:, :, 0]``). An ``(n_runs, nstates)`` array is refused with a
        message to transpose it; a square one is read by columns.
    steps : int
        Number of time steps; the result has ``steps + 1`` time points.
    noise_cov : (nw, nw) array_like, optional
        Covariance of the noise inputs (SPD); default ``clsys.noise_cov``.
    reference : (q,), (q, steps + 1) or (q, n_runs, steps + 1) array_like, optional
        Values of the reference inputs (``xd``, ``ud``), constant, per time point, or per
        run and time point; default 0.
    n_runs : int, optional
        Number of runs; default 1, or that of ``noise``, ``reference`` or a 2-D ``x0``.
    rng : None, int or numpy.random.Generator, optional
        Random source (never the global RNG), drawn by the package's one seeding rule
        (:func:`fpd_control.design.simulation.noise_blocks`): for each block of 64 time
        points, standard normals ``(64, nw, n_runs)``, multiplied by the Cholesky factor of
        ``noise_cov``.
    noise : (nw, n_runs, steps + 1) array_like, optional
        Pre-sampled noise inputs (a 2-D array is one run); replaces sampling.
    memory_limit : int, optional
        Budget in bytes for the result and its work arrays (default 4 GiB); a larger
        request is refused before anything is allocated.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    SimulationResult
        A multi-trace ``control.TimeResponseData`` (one trace per run; ``plot()``,
        ``to_pandas()``), python-control's layout: ``outputs`` ``(noutputs, n_runs,
        steps + 1)``, ``states`` ``(nstates, n_runs, steps + 1)``, ``inputs``
        ``(ninputs, n_runs, steps + 1)`` (references then the noise used), with ``clsys``'s
        labels. The noise of the last time point enters only the outputs there.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``clsys``, continuous time, no noise covariance, ``steps`` or
        ``n_runs`` not an integer.
    FPDDimensionError
        Shapes of ``x0`` (one row per run included), ``noise``, ``reference`` or
        ``noise_cov`` that do not fit.
    FPDValueError
        NaN/Inf, ``noise_cov`` not SPD, ``steps`` or ``n_runs`` below 1.
    SizeLimitError
        The arrays would exceed ``memory_limit`` (the message gives the estimate).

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
    steps = as_int(steps, "steps", minimum=1, expected="a positive integer")
    if n_runs is not None:
        n_runs = as_int(n_runs, "n_runs", minimum=1, expected="a positive integer")
    noise_cov = _noise_cov(clsys, noise_cov)
    nw, nin, T = noise_cov.shape[0], clsys.ninputs, steps + 1
    q = nin - nw
    x0 = initial_states(x0, "x0", clsys.nstates)
    sources = [("n_runs", n_runs)] + ([("x0", x0.shape[1])] if x0.ndim == 2 else [])
    if noise is not None:
        noise = as_signal_array(noise, "noise", nw, None, T)
        sources.append(("noise", noise.shape[1]))
    ref = None
    if reference is not None:
        ref = as_real_array(reference, "reference", "an array of real numbers")
        if ref.shape == (q,):
            ref = np.repeat(ref[:, None], T, axis=1)
        ref = as_signal_array(ref, "reference", q, None, T)
        if ref.shape[1] > 1:
            sources.append(("reference", ref.shape[1]))
    runs = resolve_runs(sources)
    return simulate_loop(
        clsys,
        x0,
        steps,
        runs,
        [NoiseGroup(list(range(q, nin)), np.linalg.cholesky(noise_cov), noise)],
        fixed=None if ref is None else (list(range(q)), ref),
        rng=as_rng(rng) if noise is None else None,
        memory_limit=memory_limit,
        progress=progress,
        what="simulate_output_feedback",
    )


def _noise_cov(clsys, noise_cov):
    """The covariance of the loop's noise inputs: given, or ``clsys.noise_cov``."""
    if noise_cov is None:
        noise_cov = getattr(clsys, "noise_cov", None)
        if noise_cov is None:
            raise FPDArgumentError(
                "noise_cov is needed: clsys carries no noise_cov attribute; "
                "pass the covariance of its noise inputs"
            )
    noise_cov = as_matrix(noise_cov, "noise_cov", spd=True)
    if noise_cov.shape[0] > clsys.ninputs:
        raise FPDDimensionError(
            f"noise_cov is {noise_cov.shape} but clsys has only {clsys.ninputs} inputs"
        )
    return noise_cov

"""Seeded Monte Carlo of an output-feedback closed loop.

:func:`simulate_output_feedback` runs the closed loop of
:func:`~fpd_control.output.loop.create_fpd_output_iosystem` (or any discrete linear loop
whose last inputs are Gaussian noise) on the package's one simulation core,
:func:`fpd_control.design.simulation.simulate`'s.
"""

import control
import numpy as np

from .._progress import Progress
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.validation import (
    as_matrix,
    as_real_array,
    as_rng,
)

__all__ = ["simulate_output_feedback"]


def _positive_int(v, name):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise FPDArgumentError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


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
    progress=False,
):
    """Seeded, vectorised Monte Carlo of a stochastic closed loop, all runs at once.

    The last ``nw`` inputs of ``clsys`` are white Gaussian noise of covariance ``noise_cov``
    (``[w; e; v]`` for :func:`create_fpd_output_iosystem`'s loop); the ``q`` inputs before
    them are references held at ``reference``. Each run is exactly
    ``control.forced_response(clsys, T, U[:, r], x0[r])`` on the same inputs.

    Parameters
    ----------
    clsys : control.StateSpace
        Discrete closed loop, e.g. the ``clsys`` of :func:`create_fpd_output_iosystem`.
    x0 : (nstates,) or (n_runs, nstates) array_like
        Initial state of the closed loop (plant states, then the estimator's: its initial
        state is the prior mean of ``x[0]``).
    steps : int
        Number of time steps; the result has ``steps + 1`` time points.
    noise_cov : (nw, nw) array_like, optional
        Covariance of the noise inputs (SPD); default ``clsys.noise_cov``.
    reference : (q,) or (q, steps + 1) array_like, optional
        Values of the reference inputs (``xd``, ``ud``), constant or per time point; default 0.
    n_runs : int, optional
        Number of runs; default 1, or that of ``noise`` or of a 2-D ``x0``.
    rng : None, int or numpy.random.Generator, optional
        Random source (``numpy.random.default_rng``; never the global RNG): one standard
        normal array ``(nw, n_runs, steps + 1)``, multiplied by the Cholesky factor of
        ``noise_cov``.
    noise : (nw, n_runs, steps + 1) array_like, optional
        Pre-sampled noise inputs (a 2-D array is one run); replaces sampling.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    control.TimeResponseData
        Multi-trace (one trace per run), python-control's layout: ``outputs``
        ``(noutputs, n_runs, steps + 1)``, ``states`` ``(nstates, n_runs, steps + 1)``,
        ``inputs`` ``(ninputs, n_runs, steps + 1)`` (references then the noise used), with
        ``clsys``'s labels. The noise of the last time point enters only the outputs there.

    Raises
    ------
    FPDArgumentError
        Wrong kind of ``clsys``, continuous time, no noise covariance, bad ``steps`` or
        ``n_runs``.
    FPDDimensionError
        Shapes of ``x0``, ``noise``, ``reference`` or ``noise_cov`` that do not fit.
    FPDValueError
        NaN/Inf, ``noise_cov`` not SPD.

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
    steps = _positive_int(steps, "steps")
    if n_runs is not None:
        n_runs = _positive_int(n_runs, "n_runs")
    nz, nin = clsys.nstates, clsys.ninputs
    if noise_cov is None:
        noise_cov = getattr(clsys, "noise_cov", None)
        if noise_cov is None:
            raise FPDArgumentError(
                "noise_cov is needed: clsys carries no noise_cov attribute; "
                "pass the covariance of its noise inputs"
            )
    noise_cov = as_matrix(noise_cov, "noise_cov", spd=True)
    nw = noise_cov.shape[0]
    q = nin - nw
    if q < 0:
        raise FPDDimensionError(f"noise_cov is {noise_cov.shape} but clsys has only {nin} inputs")
    npts = steps + 1

    x0 = as_real_array(x0, "x0", "an array of real numbers")
    if x0.ndim not in (1, 2) or x0.shape[-1] != nz:
        states = ", ".join(clsys.state_labels)
        raise FPDDimensionError(
            f"x0 must be ({nz},) or (n_runs, {nz}), the closed loop's "
            f"states [{states}], got {x0.shape}"
        )
    if not np.all(np.isfinite(x0)):
        raise FPDValueError("x0 must be finite, got NaN or Inf entries")
    implied = [("n_runs", n_runs)] + ([("x0", x0.shape[0])] if x0.ndim == 2 else [])
    if noise is not None:
        noise = as_real_array(noise, "noise", "an array of real numbers")
        if noise.ndim == 2:
            noise = noise[:, np.newaxis]
        if noise.ndim != 3 or noise.shape[0] != nw or noise.shape[2] != npts:
            raise FPDDimensionError(f"noise must be ({nw}, n_runs, {npts}), got {noise.shape}")
        if not np.all(np.isfinite(noise)):
            raise FPDValueError("noise must be finite, got NaN or Inf entries")
        implied.append(("noise", noise.shape[1]))
    given = [(k, r) for k, r in implied if r is not None]
    runs = given[0][1] if given else 1
    for k, r in given:
        if r != runs:
            raise FPDDimensionError(f"{k} implies {r} runs but {given[0][0]} implies {runs}")
    if noise is None:
        z = as_rng(rng).standard_normal((nw, runs, npts))
        noise = np.einsum("ij,jrk->irk", np.linalg.cholesky(noise_cov), z)
    if reference is None:
        ref = np.zeros((q, npts))
    else:
        ref = as_real_array(reference, "reference", "an array of real numbers")
        if ref.ndim == 1 and ref.shape == (q,):
            ref = np.repeat(ref[:, None], npts, axis=1)
        if ref.shape != (q, npts) or not np.all(np.isfinite(ref)):
            raise FPDDimensionError(
                f"reference must be finite, ({q},) or ({q}, {npts}), got {np.shape(reference)}"
            )
    U = np.concatenate([np.broadcast_to(ref[:, None], (q, runs, npts)), noise], axis=0)

    A, B = np.asarray(clsys.A, float), np.asarray(clsys.B, float)
    Cs, Ds = np.asarray(clsys.C, float), np.asarray(clsys.D, float)
    Ut = U.transpose(2, 1, 0)  # (time, runs, inputs)
    X = np.empty((npts, runs, nz))
    X[0] = np.broadcast_to(x0, (runs, nz))
    drive = Ut @ B.T
    with Progress(steps, "simulate", enabled=progress) as bar:
        for k in range(steps):
            np.matmul(X[k], A.T, out=X[k + 1])  # z[k+1] = A z[k] + B u[k]
            X[k + 1] += drive[k]
            bar.update()
    Y = X @ Cs.T + Ut @ Ds.T  # y[k] = C z[k] + D u[k]
    dt = clsys.dt
    t = np.arange(npts) * (1.0 if dt is True or dt is None else float(dt))
    return control.TimeResponseData(
        t,
        Y.transpose(2, 1, 0),
        X.transpose(2, 1, 0),
        U,
        multi_trace=True,
        issiso=False,
        output_labels=list(clsys.output_labels),
        state_labels=list(clsys.state_labels),
        input_labels=list(clsys.input_labels),
        sysname=clsys.name,
        title=f"Monte Carlo of {clsys.name} ({runs} runs)",
    )

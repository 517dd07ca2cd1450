"""Figures: state and input trajectories, space-time images, message-passing convergence.

Every function draws into a new figure or into the ``ax`` it is given, returns the
:class:`matplotlib.figure.Figure`, and never calls ``plt.show()``; save it with
``fig.savefig(path)``. Matplotlib is imported on first use.
"""

import numbers

import numpy as np

from ._validation import as_real_array, check_real
from .errors import FPDArgumentError, FPDDimensionError, FPDValueError

__all__ = ["plot_trajectories", "plot_spacetime", "plot_convergence"]

_MAX_LEGEND = 10


def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def _as_times(t, name="t"):
    """Time points: a finite real (T,) array (any shape is flattened)."""
    if t is None or isinstance(t, (bool, np.bool_)):
        raise FPDArgumentError(f"{name} must be a 1-D array of real time points, got {t!r}")
    arr = as_real_array(t, name, "a 1-D array of real time points").reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise FPDValueError(f"{name} must be finite, got NaN or Inf entries")
    return arr


def _as_limit(v, name):
    """``None`` or a finite real number (a colour limit)."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise FPDArgumentError(f"{name} must be None or a real number, got {v!r}")
    if not np.isfinite(v):
        raise FPDValueError(f"{name} must be finite, got {v!r}")
    return float(v)


def _as_cmap(cmap):
    """``None``, a registered colour-map name or a ``Colormap`` -> as given, or an error."""
    import matplotlib
    from matplotlib.colors import Colormap

    if cmap is None or isinstance(cmap, Colormap):
        return cmap
    if isinstance(cmap, str) and cmap in matplotlib.colormaps:
        return cmap
    raise FPDArgumentError(f"cmap must be a matplotlib colour map or the name of a registered "
                           f"one (e.g. 'viridis', see matplotlib.colormaps), got {cmap!r}")


def _as_series(v, name, length=None):
    """(T,) or (T, k) finite-or-nan float array -> (T, k)."""
    arr = as_real_array(v, name, "an array of real numbers")
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise FPDDimensionError(f"{name} must be (T,) or (T, k), got shape {arr.shape}")
    if length is not None and arr.shape[0] not in length:
        allowed = " or ".join(str(n) for n in length)
        raise FPDDimensionError(f"{name} must have {allowed} rows (time steps), got "
                                f"{arr.shape[0]}")
    return arr


def _labels(labels, k, name, default):
    if labels is None:
        return [default.format(i) for i in range(k)]
    if isinstance(labels, (str, bytes)):
        raise FPDArgumentError(f"{name} must be a sequence of {k} str, got the single string "
                               f"{labels!r}; use [{labels!r}] for one series")
    try:
        labels = list(labels)
    except TypeError:
        raise FPDArgumentError(f"{name} must be a sequence of {k} str, got "
                               f"{type(labels).__name__}") from None
    if len(labels) != k:
        raise FPDDimensionError(f"{name} must have {k} entries, got {len(labels)}")
    return [str(s) for s in labels]


def _axes_list(ax, count):
    """``ax`` None | Axes | sequence of Axes -> (figure, list of ``count`` Axes)."""
    if ax is None:
        plt = _pyplot()
        fig, axes = plt.subplots(count, 1, sharex=True, squeeze=False,
                                 figsize=(6.4, 2.6 + 2.2 * count))
        return fig, list(axes[:, 0])
    expected = "an Axes" if count == 1 else f"{count} Axes"
    axes = list(ax) if isinstance(ax, (list, tuple, np.ndarray)) else [ax]
    try:
        axes = list(np.ravel(np.array(axes, dtype=object)))
    except ValueError:                                   # ragged nesting
        raise FPDArgumentError(f"ax must be {expected} for this plot, got {ax!r}") from None
    if len(axes) != count or not all(hasattr(a, "plot") for a in axes):
        raise FPDArgumentError(f"ax must be {expected} for this plot, got {ax!r}")
    return axes[0].figure, axes


def plot_trajectories(t, states, inputs=None, *, ax=None, title=None, state_labels=None,
                      input_labels=None, xlabel="time step t", state_ylabel="state x",
                      input_ylabel="control effort u"):
    """Plot state trajectories and, below them, control inputs against time.

    Parameters
    ----------
    t : (T,) array_like
        Time points of ``states``.
    states : (T,) or (T, n) array_like
        One trajectory per column.
    inputs : (T,) or (T - 1, m) array_like, optional
        Control inputs (a trajectory per column; one step fewer than ``states`` is allowed).
    ax : matplotlib Axes, or sequence of 2 Axes with ``inputs``, optional
        Where to draw; default a new figure with one (or two stacked) axes.
    title : str, optional
        Title of the (top) axes.
    state_labels, input_labels : sequence of str, optional
        Legend entries; default ``x1 .. xn`` and ``u1 .. um`` (legend shown for up to 10).
    xlabel, state_ylabel, input_ylabel : str
        Axis labels.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        Non-numeric data, inconsistent lengths, labels not a sequence, wrong ``ax``.
    FPDValueError
        ``t`` not finite.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.plotting import plot_trajectories
    >>> t = np.arange(10)
    >>> fig = plot_trajectories(t, 0.5 ** t[:, None] * [1, 2], 0.1 * np.ones((9, 1)))
    >>> len(fig.axes) == 2 and len(fig.axes[0].get_legend().get_texts()) == 2
    True
    """
    t = _as_times(t)
    X = _as_series(states, "states", (t.size,))
    U = None if inputs is None else _as_series(inputs, "inputs", (t.size, t.size - 1))
    fig, axes = _axes_list(ax, 1 if U is None else 2)
    series = [(axes[0], X, _labels(state_labels, X.shape[1], "state_labels", "x{}"),
               state_ylabel)]
    if U is not None:
        series.append((axes[1], U, _labels(input_labels, U.shape[1], "input_labels", "u{}"),
                       input_ylabel))
    for a, Y, labels, ylabel in series:
        tt = t[:Y.shape[0]]
        marker = "." if Y.shape[0] <= 80 else None
        for k in range(Y.shape[1]):
            a.plot(tt, Y[:, k], marker=marker, markersize=4, linewidth=1.2, label=labels[k])
        a.axhline(0.0, color="0.6", linewidth=0.6, zorder=0)
        a.set_ylabel(ylabel)
        a.grid(True, alpha=0.3)
        if Y.shape[1] <= _MAX_LEGEND:
            a.legend(loc="upper right", fontsize="small", ncol=min(Y.shape[1], 5))
    axes[-1].set_xlabel(xlabel)
    if title is not None:
        axes[0].set_title(title)
    return fig


def plot_spacetime(z, *, t=None, ax=None, title=None, t_on=None, cmap="viridis", vmin=None,
                   vmax=None, colorbar=True, label="z"):
    """Space-time image of a lattice: site on the vertical axis, time on the horizontal.

    Parameters
    ----------
    z : (T, L) array_like
        Lattice state over time (``z[t, j]``), e.g. ``LatticeSimulation.z[0]``.
    t : (T,) array_like, optional
        Time points (evenly spaced); default ``0 .. T-1``.
    ax : matplotlib Axes, optional
        Where to draw; default a new figure.
    title : str, optional
    t_on : float, optional
        Time at which control switches on: drawn as a dashed vertical line.
    cmap : str or matplotlib.colors.Colormap, optional
        Colour map: a registered name (``matplotlib.colormaps``), a ``Colormap``, or ``None``
        for matplotlib's default.
    vmin, vmax : float, optional
        Colour limits; default the data's finite range.
    colorbar : bool
        Add a colour bar labelled ``label``.
    label : str
        Name of the quantity.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        ``z`` not (T, L) numeric, ``t`` of the wrong length, ``t_on``, ``vmin`` or ``vmax``
        not a number, ``cmap`` not a colour map (or registered name), wrong ``ax``.
    FPDValueError
        ``t``, ``t_on``, ``vmin`` or ``vmax`` not finite; ``vmin > vmax`` (after the
        defaults).

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.plotting import plot_spacetime
    >>> z = np.random.default_rng(0).uniform(size=(50, 20))
    >>> fig = plot_spacetime(z, t_on=25)
    >>> len(fig.axes[0].images) == 1 and len(fig.axes) == 2     # image and colour bar
    True
    """
    Z = as_real_array(z, "z", "a (T, L) array of real numbers")
    if Z.ndim != 2 or Z.size == 0:
        raise FPDDimensionError(f"z must be a non-empty (T, L) array, got shape {Z.shape}")
    T, L = Z.shape
    t = np.arange(T, dtype=float) if t is None else _as_times(t)
    if t.size != T:
        raise FPDDimensionError(f"t must have {T} entries (rows of z), got {t.size}")
    if t_on is not None:
        if isinstance(t_on, (bool, np.bool_)) or not isinstance(t_on, numbers.Real):
            raise FPDArgumentError(f"t_on must be a number, got {t_on!r}")
        if not np.isfinite(t_on):
            raise FPDValueError(f"t_on must be finite, got {t_on!r}")
    cmap = _as_cmap(cmap)
    vmin, vmax = _as_limit(vmin, "vmin"), _as_limit(vmax, "vmax")
    dt = (t[-1] - t[0]) / (T - 1) if T > 1 else 1.0
    finite = Z[np.isfinite(Z)]
    lo = "vmin" if vmin is not None else "the data's minimum (default vmin)"
    hi = "vmax" if vmax is not None else "the data's maximum (default vmax)"
    if vmin is None:
        vmin = float(finite.min()) if finite.size else 0.0
    if vmax is None:
        vmax = float(finite.max()) if finite.size else 1.0
    if vmin > vmax:
        raise FPDValueError(f"vmin must be <= vmax: {lo} = {vmin:g} > {hi} = {vmax:g}")
    fig, (a,) = _axes_list(ax, 1)
    im = a.imshow(Z.T, origin="lower", aspect="auto", interpolation="nearest", cmap=cmap,
                  vmin=vmin, vmax=vmax,
                  extent=(t[0] - dt / 2, t[-1] + dt / 2, -0.5, L - 0.5))
    if t_on is not None:
        a.axvline(float(t_on), color="white", linestyle="--", linewidth=1.5,
                  label="control on")
        a.legend(loc="upper left", fontsize="small", framealpha=0.6)
    a.set_xlabel("time step t")
    a.set_ylabel("site j")
    if colorbar:
        fig.colorbar(im, ax=a, label=label)
    if title is not None:
        a.set_title(title)
    return fig


def _history_arrays(history):
    """DistributedFPD | dict | list of dicts | 1-D residuals -> (residual, rho or None)."""
    if hasattr(history, "history_"):
        history = history.history_
    keys_res = ("residual", "residuals", "delta_K", "dK", "max_dK")
    keys_rho = ("spectral_radius", "rho", "spectral_radii")

    def pick(d, keys):
        for k in keys:
            if k in d:
                return d[k]
        return None

    if isinstance(history, dict):
        res, rho = pick(history, keys_res), pick(history, keys_rho)
    elif isinstance(history, (list, tuple)) and history and isinstance(history[0], dict):
        for i, h in enumerate(history):
            if not isinstance(h, dict):
                raise FPDArgumentError(f"history[{i}] must be a dict of the round's values "
                                       f"like history[0], got {type(h).__name__}")
            if pick(h, keys_res) is None:
                raise FPDArgumentError(f"history[{i}] has no 'residual' (keys: "
                                       f"{sorted(map(str, h))})")
        res = [pick(h, keys_res) for h in history]
        rho = [pick(h, keys_rho) for h in history]
        rho = None if all(r is None for r in rho) else [np.nan if r is None else r for r in rho]
    elif getattr(history, "dtype", None) is not None and history.dtype.names:  # record array
        res = pick({k: history[k] for k in history.dtype.names}, keys_res)
        rho = pick({k: history[k] for k in history.dtype.names}, keys_rho)
    else:
        res, rho = history, None
    if res is None:
        raise FPDArgumentError("history must hold per-round residuals ('residual') and "
                               "optionally 'spectral_radius', e.g. DistributedFPD.history_")
    check_real(res, "history (residuals)", "numbers, one per round")
    if rho is not None:
        check_real(rho, "history (spectral radii)", "numbers, one per round")
    try:
        res = np.array(res, dtype=float).reshape(-1)
        rho = None if rho is None else np.array(rho, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise FPDArgumentError("history must hold numbers per round") from None
    if rho is not None and rho.size != res.size:
        raise FPDDimensionError(f"history has {res.size} residuals but {rho.size} spectral "
                                "radii")
    return res, rho


def plot_convergence(history, *, ax=None, title=None):
    """Message-passing convergence: residual per round (log scale) and spectral radius.

    Parameters
    ----------
    history : DistributedFPD, dict, list of dict or (R,) array_like
        A fitted ``DistributedFPD`` (its ``history_``), or per-round records with a
        ``'residual'`` (``max |Delta K|`` of the round) and optionally ``'spectral_radius'``
        (of the true global closed loop), or just the residuals.
    ax : matplotlib Axes, optional
        Where to draw the residual; the spectral radius goes on a twin axis on the right.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        ``history`` without residuals (or a list entry that is not a dict with one), not
        numbers, or of inconsistent lengths.

    Examples
    --------
    >>> from fpd_control.plotting import plot_convergence
    >>> hist = {"residual": [1.0, 0.1, 1e-3, 1e-6], "spectral_radius": [1.2, 0.7, 0.6, 0.6]}
    >>> fig = plot_convergence(hist)
    >>> fig.axes[0].get_yscale() == "log" and len(fig.axes) == 2
    True
    """
    res, rho = _history_arrays(history)
    fig, (a,) = _axes_list(ax, 1)
    rounds = np.arange(1, res.size + 1)
    positive = np.where(res > 0, res, np.nan)
    a.semilogy(rounds, positive, "o-", color="C0", label="max |ΔK| (residual)")
    a.set_xlabel("message-passing round")
    a.set_ylabel("residual max |ΔK|", color="C0")
    a.grid(True, which="both", alpha=0.3)
    handles = a.get_lines()[:1]
    if rho is not None:
        b = a.twinx()
        b.plot(rounds, rho, "s--", color="C3", label="spectral radius ρ(A_cl)")
        b.axhline(1.0, color="C3", linewidth=0.8, linestyle=":")
        b.set_ylabel("spectral radius ρ(A_cl)", color="C3")
        handles = handles + b.get_lines()[:1]
    a.legend(handles=handles, labels=[h.get_label() for h in handles], loc="upper right",
             fontsize="small")
    if res.size <= 20:
        a.set_xticks(rounds)
    if title is not None:
        a.set_title(title)
    return fig

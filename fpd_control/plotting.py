"""Figures: state and input trajectories, space-time images, message-passing convergence.

Every function draws into a new figure or into the ``ax`` it is given, returns the
:class:`matplotlib.figure.Figure`, and never calls ``plt.show()``; save it with
``fig.savefig(path)``. Matplotlib is imported on first use.

Arrays are time-last, as in python-control's ``TimeResponseData``: a trajectory of ``n``
signals over ``T`` time points is ``(n, T)``, Monte-Carlo runs are ``(n_runs, n, T)``, and a
lattice over time is ``(L, T)`` (sites down, time across, as it is drawn).
"""

import numbers

import numpy as np

from .errors import FPDArgumentError, FPDDimensionError, FPDValueError
from .numerics.validation import as_real_array, check_real

__all__ = ["plot_trajectories", "plot_spacetime", "plot_convergence"]

_MAX_LEGEND = 10
#: Colour-scale choices of :func:`plot_spacetime`.
NORMS = ("linear", "centered", "symlog")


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
    raise FPDArgumentError(
        f"cmap must be a matplotlib colour map or the name of a registered "
        f"one (e.g. 'viridis', see matplotlib.colormaps), got {cmap!r}"
    )


def _as_series(v, name, lengths=None):
    """(T,) or (k, T) real (NaN allowed) array -> (k, T); ``lengths``: allowed values of T."""
    arr = as_real_array(v, name, "an array of real numbers")
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise FPDDimensionError(f"{name} must be (T,) or (k, T) (time last), got shape {arr.shape}")
    if lengths is not None and arr.shape[1] not in lengths:
        allowed = " or ".join(str(n) for n in lengths)
        raise FPDDimensionError(
            f"{name} must have {allowed} columns (time points, time last), got shape {arr.shape}"
        )
    return arr


def _as_runs(v, name, k, T):
    """Monte-Carlo samples (n_runs, k, T) (or (n_runs, T) for k = 1) -> (n_runs, k, T)."""
    arr = as_real_array(v, name, "an (n_runs, k, T) array of real numbers")
    if arr.ndim == 2 and k == 1:
        arr = arr[:, None, :]
    if arr.ndim != 3 or arr.shape[1:] != (k, T):
        raise FPDDimensionError(
            f"{name} must be (n_runs, {k}, {T}) (runs, signals, time), got shape {arr.shape}"
        )
    if arr.shape[0] < 2:
        raise FPDValueError(f"{name} needs at least 2 runs for a band, got {arr.shape[0]}")
    return arr


def _as_band(band):
    """Two percentiles ``0 <= lo < hi <= 100``."""
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise FPDArgumentError(
            f"band must be two percentiles (lo, hi), e.g. (5, 95), got {band!r}"
        ) from None
    if not (0 <= lo < hi <= 100):
        raise FPDValueError(f"band must satisfy 0 <= lo < hi <= 100, got {band!r}")
    return lo, hi


def _labels(labels, k, name, default):
    if labels is None:
        return [default.format(i) for i in range(k)]
    if isinstance(labels, (str, bytes)):
        raise FPDArgumentError(
            f"{name} must be a sequence of {k} str, got the single string "
            f"{labels!r}; use [{labels!r}] for one series"
        )
    try:
        labels = list(labels)
    except TypeError:
        raise FPDArgumentError(
            f"{name} must be a sequence of {k} str, got {type(labels).__name__}"
        ) from None
    if len(labels) != k:
        raise FPDDimensionError(f"{name} must have {k} entries, got {len(labels)}")
    return [str(s) for s in labels]


def _axes_list(ax, count, **figure):
    """``ax`` None | Axes | sequence of Axes -> (figure, list of ``count`` Axes); ``None``: a
    new figure of ``count`` stacked axes sharing the time axis (``figure``: more keywords of
    ``plt.subplots``, e.g. ``figsize``)."""
    if ax is None:
        figure.setdefault("figsize", (6.4, 2.6 + 2.2 * count))
        fig, axes = _pyplot().subplots(count, 1, sharex=True, squeeze=False, **figure)
        return fig, list(axes[:, 0])
    expected = "an Axes" if count == 1 else f"{count} Axes"
    axes = list(ax) if isinstance(ax, (list, tuple, np.ndarray)) else [ax]
    try:
        axes = list(np.ravel(np.array(axes, dtype=object)))
    except ValueError:  # ragged nesting
        raise FPDArgumentError(f"ax must be {expected} for this plot, got {ax!r}") from None
    if len(axes) != count or not all(hasattr(a, "plot") for a in axes):
        raise FPDArgumentError(f"ax must be {expected} for this plot, got {ax!r}")
    return axes[0].figure, axes


def _legend_outside(ax):
    """The legend of ``ax`` to the right of the axes, outside the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)


def plot_trajectories(
    t,
    states,
    inputs=None,
    *,
    state_runs=None,
    input_runs=None,
    band=(5, 95),
    ax=None,
    title=None,
    state_labels=None,
    input_labels=None,
    xlabel="time step t",
    state_ylabel="state x",
    input_ylabel="control effort u",
):
    """Plot state trajectories and, below them, control inputs against time.

    Parameters
    ----------
    t : (T,) array_like
        Time points of ``states``.
    states : (T,) or (n, T) array_like
        One trajectory per row (time last, as python-control's ``TimeResponseData.states``),
        e.g. the noise-free response.
    inputs : (T,), (T - 1,), (m, T) or (m, T - 1) array_like, optional
        Control inputs, one per row (one time point fewer than ``states`` is allowed).
    state_runs : (n_runs, n, T) array_like, optional
        Monte-Carlo runs of the states: their ``band`` percentiles are shaded behind each
        trajectory, which is then drawn bold.
    input_runs : (n_runs, m, T) or (n_runs, m, T - 1) array_like, optional
        Monte-Carlo runs of the inputs, likewise (needs ``inputs``).
    band : (float, float)
        Lower and upper percentile of the shaded band (default the 5-95 % range).
    ax : matplotlib Axes, or sequence of 2 Axes with ``inputs``, optional
        Where to draw; default a new figure with one (or two stacked) axes.
    title : str, optional
        Title of the (top) axes.
    state_labels, input_labels : sequence of str, optional
        Legend entries; default ``x1 .. xn`` and ``u1 .. um``. The legend (shown for up to 10
        series) is placed outside the axes, on the right.
    xlabel, state_ylabel, input_ylabel : str
        Axis labels.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into: a new one (the states' axes, and the inputs' below them
        when ``inputs`` is given), or that of ``ax``.

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        Non-numeric data, inconsistent lengths or shapes, labels not a sequence, wrong ``ax``,
        ``input_runs`` without ``inputs``.
    FPDValueError
        ``t`` not finite; a band from fewer than 2 runs; percentiles outside ``0 .. 100``.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.plotting import plot_trajectories
    >>> t = np.arange(10)
    >>> x = np.array([1.0, 2.0])[:, None] * 0.5 ** t          # (2, 10): time last
    >>> runs = x + np.random.default_rng(0).normal(0, 0.05, (50, 2, 10))
    >>> fig = plot_trajectories(t, x, 0.1 * np.ones((1, 9)), state_runs=runs)
    >>> top = fig.axes[0]
    >>> len(top.get_legend().get_texts()) == 2 and len(top.collections) == 2   # 2 bands
    True
    """
    t = _as_times(t)
    X = _as_series(states, "states", (t.size,))
    U = None if inputs is None else _as_series(inputs, "inputs", (t.size, t.size - 1))
    if input_runs is not None and U is None:
        raise FPDArgumentError("input_runs needs inputs (the trajectory drawn over the band)")
    lo, hi = _as_band(band)
    bands = [
        None if state_runs is None else _as_runs(state_runs, "state_runs", X.shape[0], X.shape[1])
    ]
    if U is not None:
        bands.append(
            None
            if input_runs is None
            else _as_runs(input_runs, "input_runs", U.shape[0], U.shape[1])
        )
    fig, axes = _axes_list(ax, 1 if U is None else 2)
    series = [
        (
            axes[0],
            X,
            _labels(state_labels, X.shape[0], "state_labels", "x{}"),
            state_ylabel,
            bands[0],
        )
    ]
    if U is not None:
        series.append(
            (
                axes[1],
                U,
                _labels(input_labels, U.shape[0], "input_labels", "u{}"),
                input_ylabel,
                bands[1],
            )
        )
    for a, Y, labels, ylabel, runs in series:
        tt = t[: Y.shape[1]]
        marker = "." if Y.shape[1] <= 80 and runs is None else None
        if runs is not None:
            with np.errstate(invalid="ignore"):
                q_lo, q_hi = np.nanpercentile(runs, [lo, hi], axis=0)
        for k in range(Y.shape[0]):
            (line,) = a.plot(
                tt,
                Y[k],
                marker=marker,
                markersize=4,
                linewidth=2.2 if runs is not None else 1.2,
                label=labels[k],
                zorder=3,
            )
            if runs is not None:
                a.fill_between(
                    tt, q_lo[k], q_hi[k], color=line.get_color(), alpha=0.1, linewidth=0, zorder=1
                )
        a.axhline(0.0, color="0.6", linewidth=0.6, zorder=0)
        a.set_ylabel(ylabel)
        a.grid(True, alpha=0.3)
        if Y.shape[0] <= _MAX_LEGEND:
            _legend_outside(a)
    axes[-1].set_xlabel(xlabel)
    if title is not None:
        axes[0].set_title(title)
    return fig


def _as_norm(norm, vmin, vmax, linthresh, finite):
    """Colour normalisation of :func:`plot_spacetime` -> (matplotlib Normalize, diverging)."""
    from matplotlib import colors

    if isinstance(norm, colors.Normalize):
        if vmin is not None or vmax is not None or linthresh is not None:
            raise FPDArgumentError(
                "vmin, vmax and linthresh must be None when norm is a "
                "matplotlib Normalize (it carries its own limits)"
            )
        return norm, False
    if norm is None:
        norm = "linear"
    if not isinstance(norm, str) or norm not in NORMS:
        raise FPDArgumentError(
            f"norm must be one of {', '.join(map(repr, NORMS))} or a "
            f"matplotlib.colors.Normalize, got {norm!r}"
        )
    if norm != "symlog" and linthresh is not None:
        raise FPDArgumentError(f"linthresh is only used with norm='symlog', got norm={norm!r}")
    if norm == "linear":
        return _linear_norm(vmin, vmax, finite), False
    vmax = _centred_limit(norm, vmin, vmax, finite)
    if norm == "centered":
        return colors.Normalize(vmin=-vmax, vmax=vmax), True
    return _symlog_norm(vmax, linthresh), True


def _linear_norm(vmin, vmax, finite):
    """``Normalize(vmin, vmax)``, each limit defaulting to the data's finite range."""
    from matplotlib import colors

    lo = "vmin" if vmin is not None else "the data's minimum (default vmin)"
    hi = "vmax" if vmax is not None else "the data's maximum (default vmax)"
    if vmin is None:
        vmin = float(finite.min()) if finite.size else 0.0
    if vmax is None:
        vmax = float(finite.max()) if finite.size else 1.0
    if vmin > vmax:
        raise FPDValueError(f"vmin must be <= vmax: {lo} = {vmin:g} > {hi} = {vmax:g}")
    return colors.Normalize(vmin=vmin, vmax=vmax)


def _centred_limit(norm, vmin, vmax, finite):
    """The limit ``vmax`` of a diverging scale ``-vmax .. vmax`` centred at zero: given, or
    ``-vmin``, or ``max |z|`` (1 for all-zero data)."""
    if vmin is not None and vmax is not None and vmin != -vmax:
        raise FPDValueError(
            f"norm={norm!r} is centred at 0: give vmax (the scale is "
            f"-vmax .. vmax), got vmin = {vmin:g}, vmax = {vmax:g}"
        )
    if vmax is None and vmin is not None:
        vmax = -vmin
    elif vmax is None:  # max |z|, or 1 for all-zero data
        vmax = float(np.max(np.abs(finite), initial=0.0)) or 1.0
    if vmax <= 0:
        raise FPDValueError(f"vmax must be positive for norm={norm!r}, got {vmax:g}")
    return vmax


def _symlog_norm(vmax, linthresh):
    """Symmetric logarithmic scale ``-vmax .. vmax``, linear within ``+-linthresh`` (default
    ``vmax / 100``)."""
    from matplotlib import colors

    if linthresh is None:
        linthresh = vmax / 100
    linthresh = _as_limit(linthresh, "linthresh")
    if not 0 < linthresh < vmax:
        raise FPDValueError(f"linthresh must be in (0, vmax = {vmax:g}), got {linthresh:g}")
    return colors.SymLogNorm(linthresh=linthresh, linscale=0.5, vmin=-vmax, vmax=vmax, base=10)


def plot_spacetime(
    z,
    *,
    t=None,
    ax=None,
    title=None,
    t_on=None,
    cmap=None,
    norm=None,
    vmin=None,
    vmax=None,
    linthresh=None,
    colorbar=True,
    label="z",
):
    """Space-time image of a lattice: site on the vertical axis, time on the horizontal.

    Parameters
    ----------
    z : (L, T) array_like
        Lattice state over time, time last (``z[j, k]``: site ``j`` at time point ``k``),
        e.g. ``LatticeSimulation.x[0]`` (the deviation from ``z*``) or ``.z[0]``.
    t : (T,) array_like, optional
        Time points (evenly spaced); default ``0 .. T-1``.
    ax : matplotlib Axes, optional
        Where to draw; default a new figure.
    title : str, optional
        Title of the axes (raised above the "control on" label when ``t_on`` is given).
    t_on : float, optional
        Time at which control switches on: drawn as a dashed vertical line, labelled above the
        axes (outside the data).
    cmap : str or matplotlib.colors.Colormap, optional
        Colour map: a registered name (``matplotlib.colormaps``) or a ``Colormap``. Default
        ``'viridis'`` for ``norm='linear'`` and the diverging ``'RdBu_r'`` (white at zero)
        for ``'centered'`` and ``'symlog'``.
    norm : {'linear', 'centered', 'symlog'} or matplotlib.colors.Normalize, optional
        Colour scale. ``'linear'`` (default): ``vmin .. vmax``. ``'centered'``: linear from
        ``-vmax`` to ``vmax``, zero in the middle. ``'symlog'``: symmetric logarithmic about
        zero, linear within ``+-linthresh``, so that both a large deviation (chaos) and a
        small one (the controlled residual) are visible; use it for ``x = z - z*``.
    vmin, vmax : float, optional
        Colour limits; default the data's finite range (``'linear'``) or ``max |z|``
        (centred scales, which take ``vmax`` only, or ``vmin = -vmax``).
    linthresh : float, optional
        Half-width of the linear range of ``'symlog'`` (default ``vmax / 100``).
    colorbar : bool
        Add a colour bar labelled ``label``.
    label : str
        Name of the quantity.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into: a new one, or that of ``ax``, with the colour bar's axes
        added when ``colorbar`` is true.

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        ``z`` not (L, T) numeric, ``t`` of the wrong length, ``t_on``, ``vmin``, ``vmax`` or
        ``linthresh`` not a number, ``cmap`` or ``norm`` not a valid choice, limits given
        together with a ``Normalize``, wrong ``ax``.
    FPDValueError
        ``t``, ``t_on``, ``vmin`` or ``vmax`` not finite; ``vmin > vmax`` (after the
        defaults); a centred scale with ``vmin != -vmax``; ``linthresh`` not in
        ``(0, vmax)``.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.plotting import plot_spacetime
    >>> x = np.random.default_rng(0).uniform(-0.7, 0.7, size=(20, 50))    # (sites, time)
    >>> x[:, 25:] *= 0.05                                  # a small residual after t = 25
    >>> fig = plot_spacetime(x, t_on=25, norm="symlog", label="z - z*")
    >>> im = fig.axes[0].images[0]
    >>> bool(im.norm.vmin == -im.norm.vmax) and len(fig.axes) == 2   # centred; colour bar
    True
    """
    Z = as_real_array(z, "z", "an (L, T) array of real numbers")
    if Z.ndim != 2 or Z.size == 0:
        raise FPDDimensionError(
            f"z must be a non-empty (L, T) array (sites, time), got shape {Z.shape}"
        )
    L, T = Z.shape
    t = np.arange(T, dtype=float) if t is None else _as_times(t)
    if t.size != T:
        raise FPDDimensionError(f"t must have {T} entries (columns of z), got {t.size}")
    if t_on is not None:
        if isinstance(t_on, (bool, np.bool_)) or not isinstance(t_on, numbers.Real):
            raise FPDArgumentError(f"t_on must be a number, got {t_on!r}")
        if not np.isfinite(t_on):
            raise FPDValueError(f"t_on must be finite, got {t_on!r}")
    cmap = _as_cmap(cmap)
    vmin, vmax = _as_limit(vmin, "vmin"), _as_limit(vmax, "vmax")
    finite = Z[np.isfinite(Z)]
    cnorm, diverging = _as_norm(norm, vmin, vmax, linthresh, finite)
    if cmap is None:
        cmap = "RdBu_r" if diverging else "viridis"
    dt = (t[-1] - t[0]) / (T - 1) if T > 1 else 1.0
    fig, (a,) = _axes_list(ax, 1)
    im = a.imshow(
        Z,
        origin="lower",
        aspect="auto",
        interpolation="nearest",
        cmap=cmap,
        norm=cnorm,
        extent=(t[0] - dt / 2, t[-1] + dt / 2, -0.5, L - 0.5),
    )
    if t_on is not None:
        a.axvline(float(t_on), color="black", linestyle="--", linewidth=1.5, label="control on")
        a.annotate(
            "control on",
            xy=(float(t_on), 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, 2),
            textcoords="offset points",
            ha="left",
            va="bottom",
            fontsize="small",
            annotation_clip=False,
        )
    a.set_xlabel("time step t")
    a.set_ylabel("site j")
    if colorbar:
        from matplotlib.colors import SymLogNorm
        from matplotlib.ticker import FuncFormatter, NullLocator

        bar = fig.colorbar(im, ax=a, label=label)
        if isinstance(cnorm, SymLogNorm):
            # 0 and the decades outside the linear range: no crowded labels at +-linthresh
            k = np.arange(
                np.floor(np.log10(cnorm.linthresh)) + 1, np.floor(np.log10(cnorm.vmax)) + 1
            )
            pos = 10.0**k
            pos = pos[pos > cnorm.linthresh * 1.01]
            bar.set_ticks(np.concatenate([-pos[::-1], [0.0], pos]))
            bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
            bar.ax.yaxis.set_minor_locator(NullLocator())
    if title is not None:
        a.set_title(title, pad=14 if t_on is not None else 6)
    return fig


#: Keys of a history record that hold the residual, then the spectral radius, of a round.
_RESIDUAL_KEYS = ("residual", "residuals", "delta_K", "dK", "max_dK")
_RADIUS_KEYS = ("spectral_radius", "rho", "spectral_radii")


def _pick(record, keys):
    """The value of the first of ``keys`` in ``record``, or ``None``."""
    for k in keys:
        if k in record:
            return record[k]
    return None


def _history_arrays(history):
    """DistributedFPD | dict | list of dicts | 1-D residuals -> (residual, rho or None)."""
    if hasattr(history, "history_"):
        history = history.history_
    if isinstance(history, dict):
        res, rho = _pick(history, _RESIDUAL_KEYS), _pick(history, _RADIUS_KEYS)
    elif isinstance(history, (list, tuple)) and history and isinstance(history[0], dict):
        res, rho = _history_of_records(history)
    elif getattr(history, "dtype", None) is not None and history.dtype.names:  # record array
        columns = {k: history[k] for k in history.dtype.names}
        res, rho = _pick(columns, _RESIDUAL_KEYS), _pick(columns, _RADIUS_KEYS)
    else:
        res, rho = history, None
    if res is None:
        raise FPDArgumentError(
            "history must hold per-round residuals ('residual') and "
            "optionally 'spectral_radius', e.g. DistributedFPD.history_"
        )
    return _history_numbers(res, rho)


def _history_of_records(history):
    """Residuals and spectral radii (``None`` if no round has one; ``nan`` for the rounds
    without) of a list of per-round dicts."""
    for i, h in enumerate(history):
        if not isinstance(h, dict):
            raise FPDArgumentError(
                f"history[{i}] must be a dict of the round's values "
                f"like history[0], got {type(h).__name__}"
            )
        if _pick(h, _RESIDUAL_KEYS) is None:
            raise FPDArgumentError(f"history[{i}] has no 'residual' (keys: {sorted(map(str, h))})")
    res = [_pick(h, _RESIDUAL_KEYS) for h in history]
    rho = [_pick(h, _RADIUS_KEYS) for h in history]
    rho = None if all(r is None for r in rho) else [np.nan if r is None else r for r in rho]
    return res, rho


def _history_numbers(res, rho):
    """The residuals and spectral radii as float vectors of the same length."""
    check_real(res, "history (residuals)", "numbers, one per round")
    if rho is not None:
        check_real(rho, "history (spectral radii)", "numbers, one per round")
    try:
        res = np.array(res, dtype=float).reshape(-1)
        rho = None if rho is None else np.array(rho, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise FPDArgumentError("history must hold numbers per round") from None
    if rho is not None and rho.size != res.size:
        raise FPDDimensionError(f"history has {res.size} residuals but {rho.size} spectral radii")
    return res, rho


def plot_convergence(history, *, ax=None, title=None, spectral_radius=True):
    """Message-passing convergence: the residual and the spectral radius, per round.

    Two panels that share the round axis: the residual ``max |Delta K|`` on a log scale
    (top) and the spectral radius of the true global closed loop with the stability limit
    ``rho = 1`` (bottom). Rounds whose spectral radius was not computed (``nan``, e.g. when
    ``DistributedFPD`` tracks it only at the end on large networks) are left out of the
    bottom panel, and its title says in how many rounds it was computed.

    Parameters
    ----------
    history : DistributedFPD, dict, list of dict or (R,) array_like
        A fitted ``DistributedFPD`` (its ``history_``), or per-round records with a
        ``'residual'`` (``max |Delta K|`` of the round) and optionally ``'spectral_radius'``
        (``nan`` where not computed), or just the residuals.
    ax : matplotlib Axes or sequence of 2 Axes, optional
        Where to draw: one Axes for the residual alone, two (residual, spectral radius) when
        the history has spectral radii and ``spectral_radius`` is true. Default: a new figure.
    title : str, optional
        Title of the top panel.
    spectral_radius : bool
        Draw the spectral-radius panel when the history has one.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into: a new one, or that of ``ax``, with the residual panel first
        and the spectral-radius panel (if drawn) second.

    Raises
    ------
    FPDArgumentError, FPDDimensionError
        ``history`` without residuals (or a list entry that is not a dict with one), not
        numbers, or of inconsistent lengths; ``ax`` not the number of Axes needed.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.plotting import plot_convergence
    >>> hist = {"residual": [1.0, 0.1, 1e-3, 1e-6],
    ...         "spectral_radius": [np.nan, np.nan, np.nan, 0.6]}   # only the last computed
    >>> fig = plot_convergence(hist)
    >>> top, bottom = fig.axes
    >>> top.get_yscale() == "log" and len(bottom.get_lines()[0].get_xdata()) == 1
    True
    """
    if not isinstance(spectral_radius, (bool, np.bool_)):
        raise FPDArgumentError(f"spectral_radius must be True or False, got {spectral_radius!r}")
    res, rho = _history_arrays(history)
    if not spectral_radius:
        rho = None
    count = 1 if rho is None else 2
    fig, axes = _axes_list(
        ax,
        count,
        layout="constrained",
        figsize=(6.4, 3.2 if count == 1 else 5.2),
        height_ratios=None if count == 1 else [3, 2],
    )
    rounds = np.arange(1, res.size + 1)
    a = axes[0]
    positive = np.where(res > 0, res, np.nan)
    a.semilogy(rounds, positive, "o-", color="C0", markersize=4, label="residual max |ΔK|")
    a.set_ylabel("residual max |ΔK|")
    a.grid(True, which="both", alpha=0.3)
    if title is not None:
        a.set_title(title)
    if rho is not None:
        b = axes[1]
        known = np.isfinite(rho)
        b.plot(
            rounds[known], rho[known], "s-", color="C3", markersize=5, label="ρ(A_cl), global loop"
        )
        b.axhline(1.0, color="0.3", linewidth=1.0, linestyle=":", label="ρ = 1 (stability limit)")
        b.set_ylabel("spectral radius ρ")
        b.grid(True, alpha=0.3)
        top = max(1.1, float(np.max(rho[known], initial=0.0)) * 1.1)
        b.set_ylim(0.0, top)
        if known.sum() < res.size:
            b.set_title(
                f"ρ computed in {int(known.sum())} of {res.size} rounds",
                fontsize="small",
                loc="left",
            )
        _legend_outside(b)
    from matplotlib.ticker import MaxNLocator

    axes[-1].set_xlabel("message-passing round")
    for each in axes:  # rounds are whole numbers
        each.xaxis.set_major_locator(MaxNLocator(integer=True))
        if res.size <= 20:
            each.set_xticks(rounds)
    return fig

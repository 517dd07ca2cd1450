"""Fig. 1 of the ``paper`` command: states, control efforts and settling steps of the designs.

Three columns (the global pinning design, the distributed design, the global design with the
distributed design's actuators), two rows of responses (states, control efforts) and, below
them, one panel of the settling steps: the noise-free response's and the median and 5-95 %
range over the Monte-Carlo runs. Signals that coincide (by the example's mirror symmetry
``x1 = x5``, ``x2 = x4``, ``u1 = u2``) are drawn once and named together in the legend.
"""

import typing

import numpy as np

from .report import save

__all__ = []  # internal to the ``paper`` command (fpd_control.cli.paper)

#: Rows that differ by at most this fraction of the largest |value| are drawn as one line
#: (a thousandth of the axis range: far below a line's width).
SAME_LINE = 1e-3
#: Column letters of the panels: states, control efforts.
LETTERS = {"global": ("a", "b"), "distributed": ("c", "d"), "same-actuators": ("e", "f")}
#: Panel titles of the designs: (states, control efforts), and their names in panel (g).
TITLES = {
    "global": ("global FPD\npins at nodes 1 and 5", "global FPD"),
    "distributed": ("distributed FPD\n[1,1,1]' on nodes 1-3 and 3-5", "distributed FPD"),
    "same-actuators": (
        "global FPD, like for like\nthe distributed's actuators",
        "global FPD, same actuators",
    ),
}
NAMES = {"global": "pins 1, 5", "distributed": "distributed", "same-actuators": "same actuators"}


def distinct_groups(Y, rel=SAME_LINE):
    """The rows of ``Y`` (n, T) grouped by coincidence: each group lists the indices of rows
    within ``rel * max|Y|`` of its first row, groups in the order of their first row."""
    Y = np.asarray(Y, float)
    tol = rel * max(float(np.nanmax(np.abs(Y), initial=0.0)), np.finfo(float).tiny)
    groups, left = [], list(range(Y.shape[0]))
    while left:
        first = left[0]
        same = [j for j in left if np.nanmax(np.abs(Y[j] - Y[first]), initial=0.0) <= tol]
        groups.append(same)
        left = [j for j in left if j not in same]
    return groups


def settling_summary(steps):
    """Median and 5-95 % of per-run settling steps (``nan``: never settled) as
    ``(p5, median, p95)``, each an int or ``None`` (more than that share never settled)."""
    v = np.where(np.isnan(steps), np.inf, np.asarray(steps, float))
    q = np.percentile(v, [5, 50, 95], method="nearest")  # a step of a run: no interpolation
    return tuple(None if not np.isfinite(s) else int(s) for s in q)


class _Panel(typing.NamedTuple):
    """One response panel: ``row`` (0 states, 1 inputs), ``col`` (design), what it draws
    (``t``, the noise-free ``data``, the runs, the legend labels of its groups), the settling
    marks (states only) and the file name of the panel on its own."""

    row: int
    col: int
    t: np.ndarray
    data: np.ndarray
    runs: np.ndarray | None
    labels: list
    title: str
    ylabel: str
    settling: dict | None
    name: str


def _group_labels(groups, symbol):
    """Legend labels of coincident groups: ``$x_1 = x_5$``."""
    return ["$" + " = ".join(f"{symbol}_{j + 1}" for j in g) + "$" for g in groups]


def _panels(designs, sims, settling, settings, suffix):
    """The six response panels: states and control efforts of every design."""
    panels = []
    for col, d in enumerate(designs):
        sim = sims[d.key]
        finite = np.all(np.isfinite(sim.mc.x), axis=(1, 2))
        ls, lu = LETTERS[d.key]
        for row, data, runs, symbol, what, letter in (
            (0, sim.mean.x[0], sim.mc.x[finite], "x", "states", ls),
            (1, sim.mean.u[0], sim.mc.u[finite], "u", "inputs", lu),
        ):
            groups = distinct_groups(data)
            first = [g[0] for g in groups]
            panels.append(
                _Panel(
                    row,
                    col,
                    sim.mc.t[: data.shape[1]],
                    data[first],
                    runs[:, first] if runs.shape[0] >= 2 else None,
                    _group_labels(groups, symbol),
                    f"({letter}) {TITLES[d.key][row]}",
                    "state $x = z - z^*$" if row == 0 else "control effort $u$",
                    settling[d.key] if row == 0 else None,
                    f"fig1{letter}_{d.key}_{what}{suffix}.{settings.fmt}",
                )
            )
    return panels


def _draw_panel(ax, panel):
    """Bold noise-free lines over the runs' 5-95 % bands, one per coincident group; on the
    states, the settling marks."""
    from .. import plotting

    plotting.plot_trajectories(
        panel.t,
        panel.data,
        ax=ax,
        state_runs=panel.runs,
        state_labels=panel.labels,
        state_ylabel=panel.ylabel,
        title=panel.title,
    )
    ax.set_title(panel.title, fontsize="medium")
    if panel.settling is not None:
        _mark_settling(ax, panel.settling)
    ax.legend(loc="lower right", fontsize="small", framealpha=0.9)


def _mark_settling(ax, s):
    """Settling of one design: the runs' 5-95 % range (shaded) and median (dashed), and the
    noise-free step (dotted), each in the legend."""
    lo, med, hi = s["runs"]
    if lo is not None and hi is not None:
        ax.axvspan(lo, hi, color="0.55", alpha=0.2, linewidth=0, zorder=0)
    if med is not None:
        ax.axvline(med, color="0.2", linestyle="--", linewidth=1.2, label=f"settled, runs: {med}")
    if s["noise_free"] is not None:
        ax.axvline(
            s["noise_free"],
            color="0.2",
            linestyle=":",
            linewidth=1.6,
            label=f"settled, noise-free: {s['noise_free']}",
        )


def _draw_settling(ax, designs, settling, settings):
    """The settling panel: per design, the runs' median with their 5-95 % range and the
    noise-free step, on the time axis of the responses."""
    y = np.arange(len(designs))[::-1]
    for yi, d in zip(y, designs, strict=True):
        s = settling[d.key]
        lo, med, hi = s["runs"]
        if med is not None:
            err = [[med - (lo if lo is not None else med)], [(hi if hi is not None else med) - med]]
            ax.errorbar(med, yi, xerr=err, fmt="s", color="C0", capsize=4, markersize=6)
        if s["noise_free"] is not None:
            ax.plot(s["noise_free"], yi, "D", color="C3", markersize=6)
    tol = f"{settings.run_tol:.3g}"
    runs = (
        f"runs: not defined, their band |x| < {tol} is wider than x0"
        if settings.noise_buries_x0
        else f"runs: median, 5-95 % (|x| < {tol})"
    )
    ax.plot([], [], "s-", color="C0", label=runs)
    ax.plot([], [], "D", color="C3", label=f"noise-free (|x| < {settings.band_tol:g})")
    ax.set_yticks(y, [f"({', '.join(LETTERS[d.key])}) {NAMES[d.key]}" for d in designs])
    ax.set_ylim(-0.6, len(designs) - 0.4)
    ax.set_xlabel("settling step (first step after which max$_j$ |x$_j$| stays in the band)")
    ax.set_title("(g) settling steps", fontsize="medium", loc="left")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize="small", framealpha=0.9)


def paper_figure(designs, sims, settling, settings):
    """Fig. 1 and one file per response panel: the files written and the combined figure.

    ``settling`` maps a design's key to ``{"noise_free": step or None, "runs": (p5, median,
    p95)}``; ``settings`` carries ``band_tol`` (2 % of x0), ``run_tol`` (the runs' band),
    ``steps``, ``runs``, ``seed``, ``model``, ``controller_noise``, ``out``, ``fmt``, ``dpi``.
    """
    from matplotlib.figure import Figure

    suffix = "" if settings.controller_noise == "optimal" else "_paper-noise"
    panels = _panels(designs, sims, settling, settings, suffix)
    fig = Figure(figsize=(10.0, 8.6), layout="constrained")
    grid = fig.add_gridspec(3, len(designs), height_ratios=[3.2, 2.4, 1.6])
    axes = {}
    for p in panels:
        share = axes.get((p.row, 0))
        axes[p.row, p.col] = fig.add_subplot(grid[p.row, p.col], sharey=share, sharex=share)
        _draw_panel(axes[p.row, p.col], p)
        if p.col > 0:  # the row shares its y-axis: labelled once, on the left
            axes[p.row, p.col].set_ylabel("")
            axes[p.row, p.col].tick_params(labelleft=False)
    _draw_settling(fig.add_subplot(grid[2, :]), designs, settling, settings)
    noise = "Gamma" if settings.controller_noise == "paper" else "optimal"
    noise = "Gamma as" if settings.controller_noise == "paper" else "the optimal"
    fig.suptitle(
        f"The setting of the paper's Fig. 1: L = 5, a = 3, eps = 0.33, {settings.model} model, "
        f"{settings.runs} runs, seed {settings.seed}\nbold: noise-free response; bands: 5-95 % "
        f"of the runs ({noise} controller covariance)",
        fontsize="medium",
    )
    written = []
    for p in panels:
        _save_panel(p, axes[p.row, p.col].get_ylim(), settings, written)
    save(fig, settings.out, f"fig1{suffix}.{settings.fmt}", written, settings.dpi)
    return written, fig


def _save_panel(panel, ylim, settings, written):
    """One response panel on its own, with the combined figure's y-limits."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    _draw_panel(ax, panel)
    ax.set_ylim(ylim)
    save(fig, settings.out, panel.name, written, settings.dpi)

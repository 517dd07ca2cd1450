"""``paper``: the setting of the paper's Fig. 1, its figure and a table of the designs.

The 5-node lattice of Herzallah, §IV-B/C (a = 3, eps = 0.33, Sigma = 1e-3 I, x0 = 0.25 on
every node) under the global FPD pinning controller (pins at nodes 1 and 5, Gamma = 0.1 I),
under the two distributed FPD controllers (own nodes {1, 2, 3} and {3, 4, 5}, one broadcast
actuator [1, 1, 1]' each, Gamma_i = 0.1), and under the global design with the distributed
design's actuators.
"""

import dataclasses
import os
import sys
import textwrap
import time
import typing

import numpy as np

from ..errors import FPDArgumentError
from .report import FORMATS, figure, fmt_time, print_table, save

__all__ = ["PaperRun", "run_paper", "PAPER_RUNS", "MODELS", "CONTROLLER_NOISE"]

# The paper's example (§IV-B, §IV-C, Fig. 1)
PAPER_L, PAPER_A, PAPER_EPS = 5, 3.0, 0.33
PAPER_SIGMA, PAPER_GAMMA, PAPER_X0 = 1e-3, 0.1, 0.25
PAPER_PINS = (0, 4)  # the paper's nodes 1 and 5
PAPER_OWN = ((0, 1, 2), (2, 3, 4))  # nodes {1, 2, 3} and {3, 4, 5}
#: Settling band, relative to max |x0|: the classic 2 % criterion on the mean response.
SETTLING_FRACTION = 0.02
#: Lattice models and controller covariances the command offers.
MODELS = ("linear", "nonlinear")
CONTROLLER_NOISE = ("optimal", "paper")
#: Monte-Carlo runs behind the bands of Fig. 1.
PAPER_RUNS = 500


@dataclasses.dataclass(frozen=True)
class PaperRun:
    """What :func:`run_paper` wrote and printed: the figure files, the table and Fig. 1.

    Attributes
    ----------
    files : list of str
        Paths of the written figures, in the order written: the four panels
        ``fig1a_global_states``, ``fig1b_global_inputs``, ``fig1c_distributed_states``,
        ``fig1d_distributed_inputs``, then the combined ``fig1`` (with the suffix
        ``_paper-noise`` for ``controller_noise='paper'``).
    rows : list of dict
        The rows of the printed table, one per design (the global pinning design, the
        distributed design, the global design with the distributed design's actuators),
        each with ``name``, ``actuators``, ``settling`` (a step, or ``None``: never),
        ``kl_rate`` (the optimum's KL rate), ``kl_rate_gamma`` (the same mean gain with
        ``Gamma`` as the controller covariance), ``mean_abs_u``, ``rounds`` (message-passing
        rounds, ``"—"`` for a global design) and ``spectral_radius`` of the closed loop.
    figure : matplotlib.figure.Figure
        The combined Fig. 1: states (top) and control efforts (bottom) of the global (left)
        and distributed (right) designs.
    """

    files: list
    rows: list
    figure: object


@dataclasses.dataclass(frozen=True)
class _PaperDesign:
    """One design of the ``paper`` table: its ``key`` (figure letters, file names), ``name``
    and ``actuators`` as the table writes them, the controller ``ctrl`` the lattice is
    simulated with, its input matrix ``B`` and mean gain ``K``, and the numbers of its row:
    the optimum's KL rate, message-passing ``rounds`` (``"—"`` for a global design), design
    seconds and the spectral radius of the closed loop."""

    key: str
    name: str
    actuators: str
    ctrl: object
    B: np.ndarray
    K: np.ndarray
    kl_opt: float
    rounds: str
    secs: float
    rho: float

    @classmethod
    def of_global(cls, key, name, actuators, design, B, secs):
        """The row of a global design (an :class:`~fpd_control.FPDDesign`)."""
        rho = float(np.max(np.abs(design.E)))
        return cls(key, name, actuators, design, B, design.K, design.kl_rate, "—", secs, rho)


def _paper_designs(seed_init):
    """The global pinning design (pins 1, 5), the distributed design (broadcast [1,1,1]' on
    nodes 1-3 and 3-5) and the global design with the distributed design's actuators."""
    from ..design.fpd import fpd_design
    from ..distributed.estimator import DistributedFPD
    from ..distributed.subsystem import Subsystem
    from ..lattice.cml import cml_jacobian, pinning_matrix

    L = PAPER_L
    A = cml_jacobian(L, PAPER_A, PAPER_EPS)  # eq (39); its values print after eq (42)
    Sigma = PAPER_SIGMA * np.eye(L)

    t0 = time.perf_counter()
    B = pinning_matrix(L, PAPER_PINS)
    glob = fpd_design(A, B, Sigma=Sigma, Gamma=PAPER_GAMMA * np.eye(B.shape[1]))
    t_global = time.perf_counter() - t0

    t0 = time.perf_counter()
    subs = [Subsystem(own, np.ones((len(own), 1)), PAPER_GAMMA) for own in PAPER_OWN]
    # the paper's method as written: its ideal (eq 27, external weight 0), random start
    dist = DistributedFPD(A, PAPER_SIGMA, subs, external_weight=0.0).fit(
        init="random", rng=np.random.default_rng(seed_init)
    )
    t_dist = time.perf_counter() - t0
    Bd = np.asarray(dist.input_matrix(), float)

    t0 = time.perf_counter()
    same = dist.centralised_design()
    t_same = time.perf_counter() - t0

    broadcast = "broadcast [1,1,1]' on nodes 1-3 and 3-5"
    Kd = dist.global_gain()
    distributed = _PaperDesign(
        "distributed",
        "distributed FPD",
        broadcast,
        dist,
        Bd,
        Kd.toarray() if hasattr(Kd, "toarray") else np.asarray(Kd, float),
        dist.kl_rate(),
        f"{dist.n_iter_}" + ("" if dist.converged_ else " (not converged)"),
        t_dist,
        dist.spectral_radius(),
    )
    return (
        A,
        Sigma,
        [
            _PaperDesign.of_global(
                "global", "global FPD, pins 1, 5", "pins at nodes 1 and 5", glob, B, t_global
            ),
            distributed,
            _PaperDesign.of_global(
                "same-actuators", "global FPD, distributed's actuators", broadcast, same, Bd, t_same
            ),
        ],
    )


def run_paper(
    out="figures",
    seed=0,
    steps=40,
    model="linear",
    runs=500,
    controller_noise="optimal",
    fmt="png",
    dpi=300,
    stream=None,
):
    """Reproduce the setting of the paper's Fig. 1 and print a table of the designs.

    The paper's example (Herzallah, §IV-B and §IV-C): the 5-node logistic lattice at
    ``a = 3``, ``eps = 0.33``, linearised (eqs 39, 42), ``Sigma = 1e-3 I``, every node
    starting at ``x0 = 0.25``, ``Gamma = 0.1 I``. The global pinning design acts on nodes 1 and
    5; the two distributed controllers regulate nodes {1, 2, 3} and {3, 4, 5}, each with one
    broadcast actuator ``[1, 1, 1]'`` on its nodes. The paper shows their responses (its
    Fig. 1) but prints no gain, KL rate or settling time: every number in the table is this
    package's, computed from the paper's data.

    Parameters
    ----------
    out : str
        Folder for the figures (created if needed).
    seed : int
        Seed of the process and controller noise and of the distributed design's random
        initialisation of the external model rows.
    steps : int
        Simulated time steps.
    model : {'linear', 'nonlinear'}
        The linearised lattice (eq 42, as in the paper) or the nonlinear one.
    runs : int
        Monte-Carlo runs behind the 5-95 % bands (at least 2).
    controller_noise : {'optimal', 'paper'}
        Covariance of the simulated randomised controllers: the optimal
        ``inv(inv(Gamma) + B' S B)`` (default), or ``Gamma`` itself, as the paper's
        eqs (18)/(21) write the controller. The table gives the KL rate of both.
    fmt : {'png', 'pdf', 'svg'}
        File format of the figures.
    dpi : int
        Resolution of PNG files (default 300).
    stream : file, optional
        Where the table goes (default ``sys.stdout``).

    Returns
    -------
    PaperRun
        ``files`` (paths of the five written figures), ``rows`` (one dict per design:
        ``name``, ``actuators``, ``settling``, ``kl_rate``, ``kl_rate_gamma``,
        ``mean_abs_u``, ``rounds``, ``spectral_radius``) and ``figure`` (the combined
        Fig. 1).

    Raises
    ------
    FPDArgumentError
        An option outside its choices, ``runs < 2``, ``steps < 1`` or ``dpi < 1``.

    Notes
    -----
    Settling: the first step after which the noise-free response stays within
    ``max_j |x_j| < 0.02 x0`` (the 2 % criterion, 0.005 here), drawn in the figure as a grey
    band and a dotted line. Mean ``|u|``: over the Monte-Carlo runs, steps and actuators. KL
    rate: the stationary Kullback-Leibler divergence rate per step between the closed loop and
    the ideal, which FPD minimises; "KL, Gamma as cov." is the same loop with ``Gamma`` as the
    controller covariance. The optimum's rate is lower for every design. All simulations
    share the process noise (same seed).

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §IV-B, §IV-C and Fig. 1.

    Examples
    --------
    A tiny run (3 steps, 2 Monte-Carlo runs, low-resolution figures) into a temporary folder:

    >>> import io, os, tempfile
    >>> from fpd_control.cli import run_paper
    >>> with tempfile.TemporaryDirectory() as out:
    ...     run = run_paper(out=out, steps=3, runs=2, dpi=10, stream=io.StringIO())
    ...     written = sorted(os.listdir(out))
    >>> written[0], len(written), [row["name"] for row in run.rows][:2]
    ('fig1.png', 5, ['global FPD, pins 1, 5', 'distributed FPD'])
    >>> all(row["kl_rate"] < row["kl_rate_gamma"] for row in run.rows)   # the optimum's
    True
    """
    settings = _paper_settings(out, seed, steps, model, runs, controller_noise, fmt, dpi)
    stream = sys.stdout if stream is None else stream
    os.makedirs(out, exist_ok=True)
    seeds = np.random.SeedSequence(seed).spawn(2)  # [distributed init, noise]
    A, Sigma, designs = _paper_designs(seeds[0])
    sims = {d.key: _simulate_paper_design(d, A, Sigma, settings, seeds[1]) for d in designs}
    _print_paper_intro(settings, stream)
    _print_paper_table(designs, sims, settings, stream)
    written, figure = _paper_figures(designs[:2], sims, settings)
    print("wrote " + ", ".join(written), file=stream)
    rows = [
        {
            "name": d.name,
            "actuators": d.actuators,
            "settling": sims[d.key].settling,
            "kl_rate": d.kl_opt,
            "kl_rate_gamma": sims[d.key].kl_paper,
            "mean_abs_u": sims[d.key].mean_u,
            "rounds": d.rounds,
            "spectral_radius": d.rho,
        }
        for d in designs
    ]
    return PaperRun(files=written, rows=rows, figure=figure)


@dataclasses.dataclass(frozen=True)
class _PaperSettings:
    """The options of a ``paper`` run, checked, and the settling band ``band_tol``."""

    out: str
    seed: int
    steps: int
    model: str
    runs: int
    controller_noise: str
    fmt: str
    dpi: int
    band_tol: float


def _paper_settings(out, seed, steps, model, runs, controller_noise, fmt, dpi):
    """The options of :func:`run_paper`, each checked against its choices or bound."""
    for value, name, choices in (
        (model, "model", MODELS),
        (controller_noise, "controller_noise", CONTROLLER_NOISE),
        (fmt, "fmt", FORMATS),
    ):
        if value not in choices:
            raise FPDArgumentError(
                f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}"
            )
    for value, name, low in ((runs, "runs", 2), (dpi, "dpi", 1), (steps, "steps", 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise FPDArgumentError(f"{name} must be an integer >= {low}, got {value!r}")
    return _PaperSettings(
        out, seed, steps, model, runs, controller_noise, fmt, dpi, SETTLING_FRACTION * PAPER_X0
    )


@dataclasses.dataclass(frozen=True)
class _PaperSimulation:
    """One design's closed loop in the ``paper`` run: the Monte-Carlo runs ``mc`` and the
    noise-free response ``mean`` (:class:`~fpd_control.LatticeSimulation`), and the numbers of
    its row: KL rate with Gamma as the controller covariance, settling step (``None``:
    never), diverged runs, mean ``|u|`` over the finite runs."""

    mc: object
    mean: object
    kl_paper: float
    settling: int | None
    diverged: int
    mean_u: float


def _simulate_paper_design(d, A, Sigma, settings, noise_seed):
    """Simulate the lattice under design ``d``: ``settings.runs`` noisy runs (the same noise
    for every design) and the noise-free response."""
    from ..lattice import closed_loop
    from ..lattice.cml import coupled_map_lattice
    from ..numerics.kl import kl_rate

    Gamma = PAPER_GAMMA * np.eye(d.B.shape[1])
    lat = coupled_map_lattice(PAPER_L, PAPER_A, PAPER_EPS, noise_cov=PAPER_SIGMA, actuators=d.B)
    mc = closed_loop.simulate_lattice(
        lat,
        d.ctrl,
        PAPER_X0,
        settings.steps,
        model=settings.model,
        n_runs=settings.runs,
        rng=np.random.default_rng(noise_seed),
        controller_cov=Gamma if settings.controller_noise == "paper" else None,
    )
    mean = closed_loop.simulate_lattice(
        lat, d.ctrl, PAPER_X0, settings.steps, model=settings.model, noise=False
    )
    ts = mean.settling_time(settings.band_tol)[0]
    finite = np.all(np.isfinite(mc.x), axis=(1, 2))
    return _PaperSimulation(
        mc=mc,
        mean=mean,
        kl_paper=kl_rate(A, d.B, d.K, Gamma, Sigma=Sigma, Gamma=Gamma),
        settling=None if np.isnan(ts) else int(ts),
        diverged=int(np.sum(~finite)),
        mean_u=float(np.mean(np.abs(mc.u[finite]))) if finite.any() else float("nan"),
    )


def _print_paper_intro(settings, stream):
    """The paragraph above the ``paper`` table: the setting and what the numbers are."""
    print(
        textwrap.fill(
            f"The setting of the paper's Fig. 1 (§IV-B, §IV-C): L = {PAPER_L}, a = {PAPER_A:g}, "
            f"eps = {PAPER_EPS:g}, Sigma = {PAPER_SIGMA:g} I, Gamma = {PAPER_GAMMA:g} I, "
            f"x0 = {PAPER_X0:g}; {settings.steps} steps of the {settings.model} lattice model, "
            f"{settings.runs} Monte-Carlo runs (seed {settings.seed}), controller covariance: "
            + (
                "Gamma (as the paper writes it)"
                if settings.controller_noise == "paper"
                else "the optimal inv(inv(Gamma) + B'SB)"
            )
            + ". The paper prints none of these "
            "numbers: they are this package's, computed from its data.",
            width=100,
        ),
        file=stream,
    )


def _print_paper_table(designs, sims, settings, stream):
    """The table of the designs, the notes below it and a warning per design whose runs
    diverged."""
    rows = [
        [
            d.name,
            "never" if sims[d.key].settling is None else f"{sims[d.key].settling}",
            f"{d.kl_opt:.4f}",
            f"{sims[d.key].kl_paper:.4f}",
            f"{sims[d.key].mean_u:.4f}",
            d.rounds,
            fmt_time(d.secs),
            f"{d.rho:.4f}",
        ]
        for d in designs
    ]
    print_table(
        rows,
        [
            "design",
            "settling [steps]",
            "KL rate",
            "KL, Gamma as cov.",
            "mean |u|",
            "rounds",
            "design time",
            "rho(A_cl)",
        ],
        stream,
    )
    for line in (
        "actuators: "
        + "; ".join(f"{d.name}: {d.actuators}" for d in designs[:2])
        + "; the last row is the global design with the distributed design's actuators "
        "(like for like)",
        f"settling: first step after which the noise-free response stays within "
        f"max|x| < {settings.band_tol:g} (2 % of x0)",
        "KL rate: stationary KL divergence per step from the ideal, with the optimal "
        "controller covariance; KL, Gamma as cov.: the same mean gains with Gamma",
        f"mean |u|: over the {settings.runs} runs, the steps and the actuators; rounds: message "
        "passing; rho(A_cl): spectral radius of the global closed loop",
    ):
        print(textwrap.fill(line, width=100, subsequent_indent="  "), file=stream)
    for d in designs:
        if sims[d.key].diverged:
            print(
                f"warning: {sims[d.key].diverged} of {settings.runs} runs of '{d.name}' diverged "
                "(left out of the bands and of mean |u|)",
                file=stream,
            )


class _Panel(typing.NamedTuple):
    """One panel of Fig. 1: its place in the combined figure (``row`` 0 states, 1 inputs;
    ``col`` 0 global, 1 distributed), what it draws (``t``, ``data``, the other keywords of
    :func:`~fpd_control.plotting.plot_trajectories`), the settling step to mark (states
    only) and the file name of the panel on its own."""

    row: int
    col: int
    t: np.ndarray
    data: np.ndarray
    kw: dict
    settling: int | None
    name: str


def _paper_figures(designs, sims, settings):
    """Fig. 1: states (top row) and control efforts (bottom row), global left, distributed
    right, shared y-limits per row; one file per panel and the combined figure."""
    suffix = "" if settings.controller_noise == "optimal" else "_paper-noise"
    noise_text = (
        "controller covariance Gamma, as in the paper"
        if settings.controller_noise == "paper"
        else "optimal controller covariance"
    )
    caption = (
        f"bold: noise-free response; band: 5-95 % of {settings.runs} runs ({noise_text})\n"
        "by the example's mirror symmetry x5 lies on x1, x4 on x2 and u2 on u1"
    )
    big, axes = figure(2, 2, figsize=(12.5, 7.8))
    panels = []
    for col, d in enumerate(designs):
        panels += _draw_design_column(axes, col, d, sims[d.key], settings, suffix)
    for row in range(2):  # global and distributed comparable
        lo = min(axes[row, c].get_ylim()[0] for c in range(2))
        hi = max(axes[row, c].get_ylim()[1] for c in range(2))
        for c in range(2):
            axes[row, c].set_ylim(lo, hi)
    big.suptitle(
        f"States and control efforts of the non-chaotic coupled map lattice of the "
        f"paper's Fig. 1: L = {PAPER_L}, a = {PAPER_A:g}, eps = {PAPER_EPS:g} "
        f"({settings.model} model, seed {settings.seed})\n{caption}"
    )
    written = []
    for panel in panels:
        _save_panel(panel, axes[panel.row, panel.col].get_ylim(), caption, settings, written)
    save(big, settings.out, f"fig1{suffix}.{settings.fmt}", written, settings.dpi)
    return written, big


def _draw_design_column(axes, col, d, sim, settings, suffix):
    """Draw design ``d``'s states (row 0) and control efforts (row 1) into column ``col`` of
    the combined figure; the two :class:`_Panel`."""
    from .. import plotting

    ls, lu = {"global": ("a", "b"), "distributed": ("c", "d")}[d.key]
    what = "global FPD" if d.key == "global" else "distributed FPD"
    mc, mean = sim.mc, sim.mean
    finite = np.all(np.isfinite(mc.x), axis=(1, 2))
    state = dict(
        state_runs=mc.x[finite],
        state_labels=[f"$x_{j + 1}$" for j in range(PAPER_L)],
        state_ylabel="state $x = z - z^*$",
        title=f"({ls}) states, {what}\n{d.actuators}",
    )
    inputs = dict(
        state_runs=mc.u[finite],
        state_labels=[f"$u_{k + 1}$" for k in range(d.B.shape[1])],
        state_ylabel="control effort $u$",
        title=f"({lu}) control efforts, {what}\n{d.actuators}",
    )
    panels = []
    for row, t, data, kw in ((0, mc.t, mean.x[0], state), (1, mc.t[:-1], mean.u[0], inputs)):
        if np.sum(finite) < 2:
            kw.pop("state_runs")
        plotting.plot_trajectories(t, data, ax=axes[row, col], **kw)
        name = (
            f"fig1{ls if row == 0 else lu}_{d.key}_"
            f"{'states' if row == 0 else 'inputs'}{suffix}.{settings.fmt}"
        )
        panels.append(_Panel(row, col, t, data, kw, sim.settling if row == 0 else None, name))
    _mark_settling(axes[0, col], sim.settling, settings.band_tol, mc.t, mean.x[0])
    return panels


def _save_panel(panel, ylim, caption, settings, written):
    """Draw one panel of Fig. 1 on its own, with the combined figure's y-limits, and save it."""
    from .. import plotting

    fig, ax = figure(figsize=(6.6, 4.2))
    plotting.plot_trajectories(panel.t, panel.data, ax=ax[0, 0], **panel.kw)
    if panel.row == 0:
        _mark_settling(ax[0, 0], panel.settling, settings.band_tol, panel.t, panel.data)
    ax[0, 0].set_ylim(ylim)
    fig.suptitle(caption, fontsize="small")
    save(fig, settings.out, panel.name, written, settings.dpi)


def _mark_settling(ax, settling, tol, t, mean):
    """The +-tol band and the settling step of the noise-free response ``mean`` (n, T), with
    an inset that zooms into the band so that the step the table reports can be read off."""
    ax.axhspan(
        -tol,
        tol,
        color="0.5",
        alpha=0.25,
        linewidth=0,
        zorder=0,
        label=f"|x| < {tol:g} (2 % of x0)",
    )
    if settling is not None:
        ax.axvline(
            settling, color="0.2", linestyle=":", linewidth=1.4, label=f"settled at t = {settling}"
        )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    inset = ax.inset_axes([0.42, 0.6, 0.56, 0.3])
    for k in range(mean.shape[0]):
        inset.plot(t, mean[k], linewidth=1.2, color=f"C{k}")
    inset.axhspan(-tol, tol, color="0.5", alpha=0.25, linewidth=0)
    if settling is not None:
        inset.axvline(settling, color="0.2", linestyle=":", linewidth=1.4)
    inset.set_ylim(-4 * tol, 4 * tol)
    inset.set_xlim(t[0], t[-1])
    inset.tick_params(labelsize="x-small")
    inset.set_title(f"noise-free, zoomed to +-{4 * tol:g}", fontsize="x-small", pad=2)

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

import numpy as np

from ..design.simulation import settled_from
from ..errors import FPDArgumentError
from .paper_figure import paper_figure, settling_summary
from .report import FORMATS, check_dpi, fmt_time, print_table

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
#: The noisy runs' settling band, in standard deviations of the stationary noise.
RUN_SETTLING_SIGMAS = 4


@dataclasses.dataclass(frozen=True)
class PaperRun:
    """What :func:`run_paper` wrote and printed: the figure files, the table and Fig. 1.

    Attributes
    ----------
    files : list of str
        Paths of the written figures, in the order written: the six response panels
        ``fig1a_global_states``, ``fig1b_global_inputs``, ``fig1c_distributed_states``,
        ``fig1d_distributed_inputs``, ``fig1e_same-actuators_states``,
        ``fig1f_same-actuators_inputs``, then the combined ``fig1`` (with the suffix
        ``_paper-noise`` for ``controller_noise='paper'``).
    rows : list of dict
        The rows of the printed table, one per design (the global pinning design, the
        distributed design, the global design with the distributed design's actuators),
        each with ``name``, ``actuators``, ``settling`` (the noise-free response's step, or
        ``None``: never), ``settling_runs`` (the 5 %, 50 % and 95 % points of the noisy
        runs' settling steps, each a step or ``None``), ``kl_rate`` (the optimum's KL
        rate), ``kl_rate_gamma`` (the same mean gain with ``Gamma`` as the controller
        covariance), ``mean_abs_u``, ``rounds`` (message-passing
        rounds, ``"—"`` for a global design) and ``spectral_radius`` of the closed loop.
    figure : matplotlib.figure.Figure
        The combined Fig. 1: states (top row) and control efforts (middle row) of the global
        pinning, the distributed and the like-for-like design (columns), and their settling
        steps (bottom panel).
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
        Resolution of PNG files (default 300; at least 10).
    stream : file, optional
        Where the table goes (default ``sys.stdout``).

    Returns
    -------
    PaperRun
        ``files`` (paths of the seven written figures), ``rows`` (one dict per design:
        ``name``, ``actuators``, ``settling``, ``settling_runs``, ``kl_rate``, ``kl_rate_gamma``,
        ``mean_abs_u``, ``rounds``, ``spectral_radius``) and ``figure`` (the combined
        Fig. 1).

    Raises
    ------
    FPDArgumentError
        An option outside its choices, ``runs < 2``, ``steps < 1`` or ``dpi`` below
        10.

    Notes
    -----
    Settling: the first step after which the noise-free response stays within
    ``max_j |x_j| < 0.02 x0`` (the 2 % criterion, 0.005 here), drawn in the figure as a dotted
    line. A noisy run never stays within that band (the noise is wider), so the runs'
    settling steps use a band of 4 standard deviations of the stationary noise (the largest
    per-node standard deviation over the second half of the runs): their median is drawn
    dashed, their 5-95 % range shaded, and panel (g) sets all of them side by side (none
    when that band is wider than ``x0``, as with ``controller_noise='paper'``). Mean
    ``|u|``: over the Monte-Carlo runs, steps and actuators. KL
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
    ('fig1.png', 7, ['global FPD, pins 1, 5', 'distributed FPD'])
    >>> all(row["kl_rate"] < row["kl_rate_gamma"] for row in run.rows)   # the optimum's
    True
    """
    settings = _paper_settings(out, seed, steps, model, runs, controller_noise, fmt, dpi)
    stream = sys.stdout if stream is None else stream
    os.makedirs(out, exist_ok=True)
    seeds = np.random.SeedSequence(seed).spawn(2)  # [distributed init, noise]
    A, Sigma, designs = _paper_designs(seeds[0])
    sims = {d.key: _simulate_paper_design(d, A, Sigma, settings, seeds[1]) for d in designs}
    settings, settling = _run_settling(sims, settings)
    _print_paper_intro(settings, stream)
    _print_paper_table(designs, sims, settings, stream)
    _print_run_settling(designs, settling, settings, stream)
    written, figure = paper_figure(designs, sims, settling, settings)
    print("wrote " + ", ".join(written), file=stream)
    rows = [
        {
            "name": d.name,
            "actuators": d.actuators,
            "settling": sims[d.key].settling,
            "settling_runs": settling[d.key]["runs"],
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
    run_tol: float = float("nan")
    noise_std: float = float("nan")

    @property
    def noise_buries_x0(self):
        """The runs' settling band is wider than the initial deviation ``x0``."""
        return not self.run_tol < PAPER_X0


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
    for value, name, low in ((runs, "runs", 2), (steps, "steps", 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise FPDArgumentError(f"{name} must be an integer >= {low}, got {value!r}")
    check_dpi(dpi)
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


def _run_settling(sims, settings):
    """The settling band of the noisy runs and every design's settling steps.

    A noisy run never stays within the 2 % band of the noise-free response (the noise's
    standard deviation is several times wider), so the runs settle into
    ``RUN_SETTLING_SIGMAS`` standard deviations of the stationary noise: the largest
    per-node standard deviation over the second half of every design's runs. Returns the
    settings with ``run_tol`` and ``noise_std`` and, per design key,
    ``{"noise_free": step or None, "runs": (p5, median, p95), "never": count}``; the runs'
    steps are all ``None`` when that band is wider than ``x0`` (e.g. with ``Gamma`` as the
    controller covariance): the runs start inside it, the initial deviation is lost in the
    noise and there is nothing to settle."""
    tails = []
    for sim in sims.values():
        finite = np.all(np.isfinite(sim.mc.x), axis=(1, 2))
        x = sim.mc.x[finite][:, :, sim.mc.x.shape[2] // 2 :]
        if x.size:
            tails.append(np.max(np.std(x, axis=(0, 2))))
    std = float(max(tails)) if tails else float("nan")
    settings = dataclasses.replace(settings, run_tol=RUN_SETTLING_SIGMAS * std, noise_std=std)
    settling = {}
    for key, sim in sims.items():
        finite = np.all(np.isfinite(sim.mc.x), axis=(1, 2))
        inside = np.max(np.abs(sim.mc.x[finite]), axis=1) < settings.run_tol
        k = settled_from(inside).astype(float)
        k[k < 0] = np.nan
        defined = k.size and not settings.noise_buries_x0
        settling[key] = {
            "noise_free": sim.settling,
            "runs": settling_summary(k) if defined else (None, None, None),
            "never": int(np.sum(np.isnan(k))) if defined else 0,
            "within_2pct": int(np.sum(np.isfinite(sim.mc.settling_time(settings.band_tol)))),
        }
    return settings, settling


def _print_run_settling(designs, settling, settings, stream):
    """Below the table: the settling steps of the noisy runs, median and 5-95 %."""

    def step(s):
        return "never" if s is None else str(s)

    parts = []
    for d in designs:
        lo, med, hi = settling[d.key]["runs"]
        never = settling[d.key]["never"]
        parts.append(
            f"{d.name}: {step(med)} [{step(lo)}-{step(hi)}]"
            + (f" ({never} never)" if never else "")
        )
    sigmas = f"{RUN_SETTLING_SIGMAS} x the stationary noise's standard deviation"
    if settings.noise_buries_x0:
        line = (
            f"settling of the noisy runs: not defined, {sigmas} ({settings.run_tol:.3g}) is "
            f"wider than x0 = {PAPER_X0:g}: the runs start inside that band"
        )
    else:
        within = sum(s["within_2pct"] for s in settling.values())
        line = (
            f"settling of the {settings.runs} noisy runs into max|x| < {settings.run_tol:.3g} "
            f"({sigmas}, {settings.noise_std:.3g}; {within} of the runs of the designs stay "
            "within 2 % of x0), median [5-95 %]: " + "; ".join(parts)
        )
    print(textwrap.fill(line, width=100, subsequent_indent="  "), file=stream)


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

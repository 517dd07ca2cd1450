"""Command line: ``python -m fpd_control {paper,lattice}`` (also the console script
``fpd-control``).

``paper``
    The setting of the paper's Fig. 1 (Herzallah, §IV-B/C): the 5-node lattice (a = 3,
    eps = 0.33, Sigma = 1e-3 I, x0 = 0.25 on every node) under the global FPD pinning
    controller (pins at nodes 1 and 5, Gamma = 0.1 I) and under the two distributed FPD
    controllers (own nodes {1, 2, 3} and {3, 4, 5}, one broadcast actuator [1, 1, 1]' each,
    Gamma_i = 0.1). Draws the noise-free response bold over a 5-95 % Monte-Carlo band, with
    shared y-limits for the two designs, and prints a table of the designs, including the
    global design with the distributed design's actuators. ``--controller-noise paper``
    simulates with Gamma as the controller covariance, as the paper writes it; the table
    always gives the KL rate of both. Writes ``fig1a_global_states``, ``fig1b_global_inputs``,
    ``fig1c_distributed_states``, ``fig1d_distributed_inputs`` and the combined ``fig1``
    (``--format png|pdf|svg``, 300 dpi PNG by default).
``lattice``
    A large (by default chaotic, a = 3.9) ring controlled by ``DistributedFPD``: blocks of
    ``--block`` nodes with one broadcast actuator each, halo 1. The nonlinear lattice starts
    within +-0.05 of ``z*``, runs uncontrolled for a third of the steps (the instability
    grows into spatiotemporal chaos), then the saturated feedback is switched on and captures
    it. Writes a space-time picture of ``z - z*`` and the message-passing convergence, named
    after the run's parameters, and prints a summary.

Bad arguments exit with code 2 and a message on stderr, never a traceback; a distributed
design that does not stabilise the lattice exits with code 1 after its summary.
"""

import argparse
import dataclasses
import math
import os
import sys
import textwrap
import time
import typing
import warnings

import numpy as np

from .errors import FPDArgumentError, FPDError, SizeLimitError

__all__ = ["main", "build_parser", "run_paper", "run_lattice", "PaperRun", "lattice_run_name"]

PROG = "fpd-control"

# The paper's example (§IV-B, §IV-C, Fig. 1)
PAPER_L, PAPER_A, PAPER_EPS = 5, 3.0, 0.33
PAPER_SIGMA, PAPER_GAMMA, PAPER_X0 = 1e-3, 0.1, 0.25
PAPER_PINS = (0, 4)  # the paper's nodes 1 and 5
PAPER_OWN = ((0, 1, 2), (2, 3, 4))  # nodes {1, 2, 3} and {3, 4, 5}
#: Settling band, relative to max |x0|: the classic 2 % criterion on the mean response.
SETTLING_FRACTION = 0.02
#: Largest sites x time steps of one simulated trajectory (8 bytes each, several arrays).
MAX_CELLS = 10**8
#: A run counts as captured when max |z - z*| stays below this over its last 10 steps.
CAPTURE_TOL = 0.3
#: Largest number of sites drawn in the space-time picture.
SPACETIME_MAX_SITES = 1000
#: Lattice models, controller covariances and figure formats the commands offer.
MODELS = ("linear", "nonlinear")
CONTROLLER_NOISE = ("optimal", "paper")
FORMATS = ("png", "pdf", "svg")
#: Monte-Carlo runs behind the bands of Fig. 1.
PAPER_RUNS = 500


# ---------------------------------------------------------------------------------------------
# argument parsing


def _positive_int(text, minimum=1):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
    return value


def _nonneg_int(text):
    return _positive_int(text, minimum=0)


def _finite(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text):
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _nonnegative(text):
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _a_value(text):
    return _check_logistic(_finite(text))


def _a_range(text):
    parts = text.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO:HI, e.g. 3.8:3.95, got {text!r}")
    lo, hi = (_a_value(p) for p in parts)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {text!r}")
    return lo, hi


def build_parser():
    """The ``argparse`` parser of the command line."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Fully probabilistic design (FPD) of stochastic controllers: reproduce "
        "the paper's Fig. 1, or control a large chaotic coupled map lattice with "
        "distributed FPD.",
    )
    sub = parser.add_subparsers(dest="command", metavar="{paper,lattice}")
    sub.required = True
    _add_paper_parser(sub)
    _add_lattice_parser(sub)
    return parser


def _add_paper_parser(sub):
    """The options of ``paper``."""
    p = sub.add_parser(
        "paper",
        help="reproduce Fig. 1 of the paper (global vs distributed FPD, L = 5)",
        description="The setting of the paper's Fig. 1: states and control efforts of the 5-node "
        "lattice (a = 3, eps = 0.33) under the global FPD pinning controller and "
        "the two distributed FPD controllers, and a table comparing them.",
    )
    _add_out(p, "folder for the figures (default: ./figures)")
    _add_seed(p, "N", "seed of the noise and of the random initialisation (default 0)")
    p.add_argument(
        "--steps",
        type=_positive_int,
        default=40,
        metavar="T",
        help="number of time steps (default 40)",
    )
    p.add_argument(
        "--runs",
        type=lambda s: _positive_int(s, 2),
        default=PAPER_RUNS,
        metavar="R",
        help=f"Monte-Carlo runs behind the 5-95 %% bands (default {PAPER_RUNS})",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        default="linear",
        help="simulate the linearised lattice, eq (42), as the paper does "
        "(default), or the nonlinear lattice in deviation coordinates",
    )
    p.add_argument(
        "--controller-noise",
        choices=CONTROLLER_NOISE,
        default="optimal",
        help="covariance of the simulated randomised controllers: the optimal "
        "inv(inv(Gamma) + B'SB) (default), or Gamma as the paper writes it; "
        "the table gives the KL rate of both",
    )
    _add_format(p)


def _add_lattice_parser(sub):
    """The options of ``lattice``: the lattice and its design, then the run."""
    q = sub.add_parser(
        "lattice",
        help="control a large (chaotic) ring with distributed FPD",
        description="Distributed FPD of a large coupled map lattice: blocks of B nodes with one "
        "broadcast actuator each, halo 1. The nonlinear lattice starts within "
        "+-0.05 of z*, runs uncontrolled for a third of the steps, then the "
        "saturated feedback is switched on.",
    )
    q.add_argument(
        "--nodes",
        type=lambda s: _positive_int(s, 3),
        required=True,
        metavar="N",
        help="number of sites (>= 3)",
    )
    group = q.add_mutually_exclusive_group()
    group.add_argument(
        "--a",
        type=_a_value,
        default=None,
        metavar="A",
        help="logistic parameter of every site, in (0, 4] (default 3.9, chaotic)",
    )
    group.add_argument(
        "--a-range",
        type=_a_range,
        default=None,
        metavar="LO:HI",
        help="heterogeneous lattice: per-site a drawn uniformly from [LO, HI] "
        "(seeded); linearised at the lattice's own fixed point",
    )
    q.add_argument(
        "--eps", type=_finite, default=0.33, metavar="E", help="coupling strength (default 0.33)"
    )
    q.add_argument(
        "--block",
        type=_positive_int,
        default=2,
        metavar="B",
        help="nodes per subsystem, one broadcast actuator each (default 2)",
    )
    _add_lattice_run_options(q)


def _add_lattice_run_options(q):
    """The options of a ``lattice`` run: its length, seed, output, noise, ideal, actuators."""
    q.add_argument(
        "--steps",
        type=lambda s: _positive_int(s, 3),
        default=None,
        metavar="T",
        help="number of time steps; control is switched on at T // 3 (default 150, "
        f"fewer above {MAX_CELLS // 150} sites: at most {MAX_CELLS:.0e} "
        "site-steps)",
    )
    _add_seed(q, "S", "seed of a-range, initial state, noise and initialisation (default 0)")
    _add_out(
        q, "folder for the figures, whose names carry the run's parameters (default: ./figures)"
    )
    q.add_argument(
        "--noise",
        type=_positive,
        default=1e-4,
        metavar="VAR",
        help="process noise variance per site, also the ideal Sigma (default 1e-4; "
        "at 1e-3 the uncontrolled noisy logistic lattice escapes to infinity "
        "in some runs)",
    )
    q.add_argument(
        "--gamma",
        type=_positive,
        default=0.1,
        metavar="G",
        help="ideal controller variance Gamma_i of every subsystem (default 0.1)",
    )
    q.add_argument(
        "--saturation",
        type=_nonnegative,
        default=0.2,
        metavar="UMAX",
        help="actuator limit |u| <= UMAX (default 0.2; 0 = unlimited)",
    )
    q.add_argument(
        "--capture-radius",
        type=_positive,
        default=None,
        metavar="R",
        help="switch each subsystem's feedback on only while its window is within "
        "R of z* (local OGY-style capture; default: always on)",
    )
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_format(q)


def _add_out(parser, text):
    """``--out DIR``: the folder for the figures (``text``: its help)."""
    parser.add_argument("--out", default="figures", metavar="DIR", help=text)


def _add_seed(parser, metavar, text):
    """``--seed``: a non-negative integer, default 0 (``text``: its help)."""
    parser.add_argument("--seed", type=_nonneg_int, default=0, metavar=metavar, help=text)


def _add_format(parser):
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="png",
        dest="fmt",
        help="file format of the figures (default png)",
    )
    parser.add_argument(
        "--dpi",
        type=_positive_int,
        default=300,
        metavar="DPI",
        help="resolution of PNG figures (default 300)",
    )


# ---------------------------------------------------------------------------------------------
# helpers


def _figure(nrows=1, ncols=1, figsize=(6.4, 4.0), sharex=False):
    """A figure without pyplot: no GUI backend, nothing to close."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=sharex)
    return fig, axes


def _save(fig, out, name, written, dpi=300):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=dpi)
    written.append(path)


def _print_table(rows, header, stream):
    cells = [header] + rows
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    line = "  ".join("-" * w for w in widths)
    print("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)), file=stream)
    print(line, file=stream)
    for r in rows:
        print(
            "  ".join(
                c.ljust(w) if k == 0 else c.rjust(w)
                for k, (c, w) in enumerate(zip(r, widths, strict=True))
            ),
            file=stream,
        )


def _fmt_time(seconds):
    return f"{1e3 * seconds:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


# ---------------------------------------------------------------------------------------------
# paper


@dataclasses.dataclass(frozen=True)
class PaperRun:
    """What :func:`run_paper` wrote and printed: ``files``, the table ``rows`` and the
    combined ``figure``."""

    files: list
    rows: list
    figure: object


class _PaperDesign:
    """One design of the ``paper`` table: its name, actuators and the numbers in its row."""

    def __init__(self, key, name, actuators, ctrl, B, K, opt_cov, kl_opt, rounds, secs, rho):
        self.key, self.name, self.actuators = key, name, actuators
        self.ctrl, self.B, self.K, self.opt_cov = ctrl, B, K, opt_cov
        self.kl_opt, self.rounds, self.secs, self.rho = kl_opt, rounds, secs, rho


def _paper_designs(seed_init):
    """The global pinning design (pins 1, 5), the distributed design (broadcast [1,1,1]' on
    nodes 1-3 and 3-5) and the global design with the distributed design's actuators."""
    from .design.fpd import fpd_design
    from .distributed.estimator import DistributedFPD
    from .distributed.subsystem import Subsystem
    from .lattice.cml import cml_jacobian, pinning_matrix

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

    def rho(design):
        return float(np.max(np.abs(design.E)))

    broadcast = "[1,1,1]' on nodes 1-3 and 3-5"
    rounds = f"{dist.n_iter_}" + ("" if dist.converged_ else " (not converged)")
    Kd = dist.global_gain()
    Kd = Kd.toarray() if hasattr(Kd, "toarray") else np.asarray(Kd, float)
    import scipy.linalg

    return (
        A,
        Sigma,
        [
            _PaperDesign(
                "global",
                "global FPD, pins 1, 5",
                "pins at nodes 1 and 5",
                glob,
                B,
                glob.K,
                glob.controller_cov,
                glob.kl_rate,
                "—",
                t_global,
                rho(glob),
            ),
            _PaperDesign(
                "distributed",
                "distributed FPD",
                f"broadcast {broadcast}",
                dist,
                Bd,
                Kd,
                scipy.linalg.block_diag(*dist.controller_covs_),
                dist.kl_rate(),
                rounds,
                t_dist,
                dist.spectral_radius(),
            ),
            _PaperDesign(
                "same-actuators",
                "global FPD, distributed's actuators",
                f"broadcast {broadcast}",
                same,
                Bd,
                same.K,
                same.controller_cov,
                same.kl_rate,
                "—",
                t_same,
                rho(same),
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
        ``files`` (paths of the written figures), ``rows`` (one dict per design: ``name``,
        ``actuators``, ``settling``, ``kl_rate``, ``kl_rate_gamma``, ``mean_abs_u``,
        ``rounds``, ``spectral_radius``) and ``figure`` (the combined Fig. 1).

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
    from .lattice import closed_loop
    from .lattice.cml import coupled_map_lattice
    from .numerics.kl import kl_rate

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
            _fmt_time(d.secs),
            f"{d.rho:.4f}",
        ]
        for d in designs
    ]
    _print_table(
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
    big, axes = _figure(2, 2, figsize=(12.5, 7.8))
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
    _save(big, settings.out, f"fig1{suffix}.{settings.fmt}", written, settings.dpi)
    return written, big


def _draw_design_column(axes, col, d, sim, settings, suffix):
    """Draw design ``d``'s states (row 0) and control efforts (row 1) into column ``col`` of
    the combined figure; the two :class:`_Panel`."""
    from . import plotting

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
    from . import plotting

    fig, ax = _figure(figsize=(6.6, 4.2))
    plotting.plot_trajectories(panel.t, panel.data, ax=ax[0, 0], **panel.kw)
    if panel.row == 0:
        _mark_settling(ax[0, 0], panel.settling, settings.band_tol, panel.t, panel.data)
    ax[0, 0].set_ylim(ylim)
    fig.suptitle(caption, fontsize="small")
    _save(fig, settings.out, panel.name, written, settings.dpi)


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


# ---------------------------------------------------------------------------------------------
# lattice


def default_lattice_steps(nodes):
    """Default ``lattice --steps``: 150, fewer for large lattices (at most ``MAX_CELLS``
    site-steps, at least 30 steps).

    Examples
    --------
    >>> default_lattice_steps(1000), default_lattice_steps(10**6)
    (150, 99)
    """
    return int(max(30, min(150, MAX_CELLS // nodes - 1)))


def run_lattice(
    nodes,
    a=None,
    a_range=None,
    eps=0.33,
    block=2,
    steps=None,
    seed=0,
    out="figures",
    noise=1e-4,
    gamma=0.1,
    saturation=0.2,
    capture_radius=None,
    progress=True,
    stream=None,
    fmt="png",
    dpi=300,
):
    """Distributed FPD of a large coupled map lattice and its nonlinear closed loop.

    Parameters
    ----------
    nodes : int
        Number of sites ``N``.
    a : float, optional
        Logistic parameter of every site (default 3.9).
    a_range : (float, float), optional
        Draw per-site ``a`` uniformly from this interval instead (seeded).
    eps : float
        Coupling strength.
    block : int
        Nodes per subsystem; each has one broadcast actuator ``[1, ..., 1]'`` on its nodes.
    steps : int, optional
        Time steps; feedback is switched on at ``steps // 3``. Default
        :func:`default_lattice_steps` (150 up to 666,666 sites).
    seed : int
        Seed of ``a_range``, the initial state (uniform within +-0.05 of ``z*``) and the
        noise.
    out : str
        Folder for the two figures, named after the run's parameters
        (:func:`lattice_run_name`), e.g. ``lattice_N1000_a3.9_eps0.33_block2_seed0_spacetime.png``
        and ``..._convergence.png``.
    noise : float
        Process noise variance per site; also the ideal ``Sigma`` (as in the paper).
    gamma : float
        Ideal controller variance of every subsystem.
    saturation : float
        Actuator limit (0: none).
    capture_radius : float, optional
        Local OGY-style switching radius (see
        :func:`fpd_control.lattice.closed_loop.simulate_lattice`).
    progress : bool
        Progress bar of the message passing.
    stream : file, optional
        Where the summary goes (default ``sys.stdout``).
    fmt : {'png', 'pdf', 'svg'}
        File format of the figures.
    dpi : int
        Resolution of PNG files.

    Returns
    -------
    dict
        The summary figures (rounds, converged, spectral_radius, kl_rate, design_time,
        final_deviation, captured), the written ``files`` and the two matplotlib
        ``figures`` (space-time picture, convergence).

    Notes
    -----
    Why switching on with saturation: a linear feedback from the linearisation at ``z*``
    applied without limits to the chaotic lattice drives it far from ``z*``, where the
    linearisation is wrong, and the run diverges (see
    :func:`fpd_control.simulate_lattice`). Limiting ``|u|`` keeps the
    lattice in ``[0, 1]`` while the chaotic orbit is steered into the basin of the linear
    loop; at ``a = 3.9``, ``eps = 0.33``, blocks of 2, ``UMAX = 0.2`` captures typically
    within a few steps. A global capture radius (OGY) would wait for the whole lattice to come
    near ``z*`` at once, which practically never happens for many sites; the local one of
    ``capture_radius`` works per subsystem window.
    """
    stream = sys.stdout if stream is None else stream
    N = nodes
    _check_lattice_options(N, block, a, a_range, fmt)
    os.makedirs(out, exist_ok=True)
    seeds = np.random.SeedSequence(seed).spawn(4)  # [a, x0, noise, init]
    steps = default_lattice_steps(N) if steps is None else steps
    model = _lattice_model(N, a, a_range, eps, block, seeds[0])
    sizes = f"{block}" if N % block == 0 else f"{block} (the last of {N % block})"
    print(
        f"lattice: N = {N}, {model.a_text}, eps = {eps:g}, {model.n_sub} subsystems of {sizes} "
        f"node(s), one broadcast actuator each, halo 1, noise variance {noise:g}",
        file=stream,
    )
    dist, t_design = _lattice_design(model, noise, gamma, progress, stream)
    ref = _lattice_reference(dist)
    response = _lattice_response(model, dist, noise, steps, saturation, capture_radius, seeds[1:3])
    written, figures = _lattice_figures(
        model,
        response,
        dist,
        saturation,
        out,
        fmt,
        dpi,
        lattice_run_name(N, a=a, a_range=a_range, eps=eps, block=block, seed=seed),
    )
    _print_table(_lattice_rows(dist, ref, response, t_design, steps), ["quantity", "value"], stream)
    print("wrote " + ", ".join(written), file=stream)
    return {
        "rounds": dist.n_iter_,
        "converged": dist.converged_,
        "stable": dist.stable_,
        "spectral_radius": _certified_radius(dist),
        "kl_rate": ref.kl,
        "ratio": ref.ratio,
        "design_time": t_design,
        "kl_time": ref.kl_time,
        "central_time": ref.central_time,
        "final_deviation": response.final,
        "captured": response.captured,
        "files": written,
        "figures": figures,
    }


def _check_lattice_options(N, block, a, a_range, fmt):
    """The options of :func:`run_lattice` that argparse cannot check on its own."""
    if block > N:
        raise argparse.ArgumentTypeError(f"--block must be at most --nodes = {N}, got {block}")
    for value in ([] if a is None else [a]) + ([] if a_range is None else list(a_range)):
        _check_logistic(value)
    if fmt not in FORMATS:
        raise argparse.ArgumentTypeError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")


@dataclasses.dataclass(frozen=True)
class _LatticeModel:
    """The lattice of a ``lattice`` run: ``N`` sites, the logistic parameter per site
    (``a_sites``, as the summary writes it: ``a_text``), the coupling ``eps``, the sparse
    Jacobian ``A`` at the fixed point, and the ``labels`` of the ``n_sub`` subsystems of
    ``block`` consecutive sites."""

    N: int
    a_sites: object
    a_text: str
    eps: float
    A: object
    block: int
    labels: np.ndarray
    n_sub: int


def _lattice_model(N, a, a_range, eps, block, seed_a):
    """The lattice: ``a`` of every site (3.9 by default) or drawn from ``a_range``, the
    Jacobian at its fixed point, and blocks of ``block`` consecutive sites."""
    from .lattice.cml import cml_jacobian, coupled_map_lattice

    if a_range is not None:
        a_sites = np.random.default_rng(seed_a).uniform(a_range[0], a_range[1], N)
        a_text = f"a ~ U({a_range[0]:g}, {a_range[1]:g}) per site"
    else:
        a_sites = 3.9 if a is None else a
        a_text = f"a = {a_sites:g}"
    lat0 = coupled_map_lattice(N, a_sites, eps)  # the fixed point, validated
    A = cml_jacobian(N, a_sites, eps, at=lat0.fixed_point, sparse=True)
    labels = np.arange(N) // block  # blocks of `block` sites
    return _LatticeModel(N, a_sites, a_text, eps, A, block, labels, int(labels[-1]) + 1)


def _lattice_design(model, noise, gamma, progress, stream):
    """The distributed design with the defaults (warnings printed to ``stream``) and the
    seconds it took (construction, fit and certificate)."""
    from .distributed.estimator import DistributedFPD

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dist = DistributedFPD.from_partition(
            model.A, noise, model.labels, B="broadcast", Gamma=gamma
        )
        dist.fit(progress=progress)  # the defaults
    t_design = time.perf_counter() - t0
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"warning: {w.message}", file=stream)
    return dist, t_design


def _certified_radius(dist):
    """The certified spectral radius of the global loop, or its upper bound."""
    cert = dist.certificate_
    return cert.radius if np.isfinite(cert.radius) else cert.upper


class _Reference(typing.NamedTuple):
    """The distributed design's KL rate, its ratio to the exact centralised design's
    (``nan`` with the reason in ``note`` when there is none) and the seconds each took."""

    kl: float
    kl_time: float
    ratio: float
    note: str
    central_time: float


def _lattice_reference(dist):
    """The KL rate of the distributed design against the exact centralised one: the circulant
    design of a homogeneous ring at any size, else the dense one up to 1500 sites."""
    t0 = time.perf_counter()
    kl = dist.kl_rate()
    t_kl = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        try:  # the exact circulant design of a homogeneous ring, at any size (fast)
            central = dist.centralised_design(max_n=1)
        except SizeLimitError:  # otherwise dense, up to 1500 sites
            central = dist.centralised_design()
        ratio, note = kl / central.kl_rate, ""
    except FPDError as exc:
        ratio, note = float("nan"), type(exc).__name__
    return _Reference(kl, t_kl, ratio, note, time.perf_counter() - t0)


@dataclasses.dataclass(frozen=True)
class _LatticeResponse:
    """The nonlinear closed loop of a ``lattice`` run: ``x = z - z*`` (N, steps + 1), the
    switch-on step ``t_on``, the largest deviation before it (``chaos``) and at the end
    (``final``), whether it was captured, and the seconds the simulation took."""

    x: np.ndarray
    t_on: int
    chaos: float
    final: float
    captured: bool
    time: float


def _lattice_response(model, dist, noise, steps, saturation, capture_radius, seeds):
    """Simulate the nonlinear lattice from within +-0.05 of ``z*``, uncontrolled for a third
    of the steps, then under the saturated distributed feedback (``seeds``: initial state,
    noise)."""
    from .lattice import closed_loop
    from .lattice.cml import coupled_map_lattice

    N = model.N
    lat = coupled_map_lattice(
        N, model.a_sites, model.eps, noise_cov=noise, actuators=dist.input_matrix()
    )
    t_on = steps // 3
    x0 = np.random.default_rng(seeds[0]).uniform(-0.05, 0.05, N)
    t0 = time.perf_counter()
    sim = closed_loop.simulate_lattice(
        lat,
        dist,
        x0,
        steps,
        rng=np.random.default_rng(seeds[1]),
        t_on=t_on,
        saturation=saturation if saturation > 0 else None,
        capture_radius=capture_radius,
        capture="local",
    )
    t_sim = time.perf_counter() - t0
    x = sim.x[0]  # (N, steps + 1), time last
    final = float(np.max(np.abs(x[:, -1]))) if np.all(np.isfinite(x[:, -1])) else float("inf")
    captured = bool(sim.captured(tol=CAPTURE_TOL, last=min(10, steps - t_on))[0])
    chaos = float(np.nanmax(np.abs(x[:, max(t_on - 10, 0) : t_on + 1])))
    return _LatticeResponse(x, t_on, chaos, final, captured, t_sim)


def _lattice_rows(dist, ref, response, t_design, steps):
    """The rows of the ``lattice`` summary table."""
    certified = np.isfinite(dist.certificate_.radius)
    rho_what = (
        "spectral radius rho(A_cl)" if certified else "spectral radius rho(A_cl), upper bound"
    )
    t_on = response.t_on
    return [
        [
            "message-passing rounds",
            f"{dist.n_iter_}" + ("" if dist.converged_ else " (not converged)"),
        ],
        [
            rho_what,
            f"{_certified_radius(dist):.4f}" + ("" if dist.stable_ else " (NOT CERTIFIED STABLE)"),
        ],
        ["KL rate D_dist (nats/step)", f"{ref.kl:.4f}"],
        [
            "D_dist / D_central",
            f"{ref.ratio:.5f}"
            if np.isfinite(ref.ratio)
            else f"not computed ({ref.note or 'unstable'}: heterogeneous lattices above "
            f"1500 sites have no exact centralised reference)",
        ],
        ["design time (construction, fit, certificate)", _fmt_time(t_design)],
        ["KL rate time", _fmt_time(ref.kl_time)],
        ["centralised design time", _fmt_time(ref.central_time)],
        ["simulation time", _fmt_time(response.time)],
        [
            f"max |z - z*| before switch-on (t = {max(t_on - 10, 0)}..{t_on})",
            f"{response.chaos:.3f}",
        ],
        [f"final max |z - z*| (t = {steps})", f"{response.final:.4f}"],
        [
            f"captured (max |z - z*| < {CAPTURE_TOL:g} over the last 10 steps)",
            "yes" if response.captured else "no",
        ],
    ]


def lattice_run_name(nodes, *, a=None, a_range=None, eps=0.33, block=2, seed=0):
    """The stem of a ``lattice`` run's file names: its parameters, so runs do not overwrite
    each other.

    Examples
    --------
    >>> lattice_run_name(1000, a=3.9)
    'lattice_N1000_a3.9_eps0.33_block2_seed0'
    >>> lattice_run_name(20, a_range=(3.8, 3.95), seed=4)
    'lattice_N20_a3.8-3.95_eps0.33_block2_seed4'
    """
    a_tag = (
        f"a{a_range[0]:g}-{a_range[1]:g}"
        if a_range is not None
        else f"a{3.9 if a is None else a:g}"
    )
    return f"lattice_N{nodes}_{a_tag}_eps{eps:g}_block{block}_seed{seed}"


def _lattice_figures(model, response, dist, saturation, out, fmt, dpi, stem):
    """The space-time picture of ``x = z - z*`` (diverging, symmetric-log colours centred at
    0) and the message-passing convergence (residual and spectral radius in two panels)."""
    from . import plotting

    x, t_on, N = response.x, response.t_on, model.N
    written = []
    shown = min(N, SPACETIME_MAX_SITES)
    fig, ax = _figure(figsize=(10, 4.8))
    limit = f", |u| <= {saturation:g}" if saturation > 0 else ""
    with np.errstate(invalid="ignore"):
        shown_x = np.where(np.isfinite(x[:shown]), x[:shown], np.nan)
    plotting.plot_spacetime(
        shown_x,
        ax=ax[0, 0],
        t_on=t_on,
        norm="symlog",
        label="deviation $z - z^*$",
        title=(
            f"{model.a_text}, eps = {model.eps:g}, N = {N}"
            + (f" (sites 0-{shown - 1} shown)" if shown < N else "")
            + f": uncontrolled, then distributed FPD{limit} from t = {t_on}"
        ),
    )
    _save(fig, out, f"{stem}_spacetime.{fmt}", written, dpi)
    conv, ax = _figure(2, 1, figsize=(7.5, 5.6), sharex=True)
    plotting.plot_convergence(
        dist, ax=list(ax[:, 0]), title=f"message passing, N = {N}, blocks of {model.block}"
    )
    _save(conv, out, f"{stem}_convergence.{fmt}", written, dpi)
    return written, [fig, conv]


def _check_logistic(a):
    """``a`` inside the logistic map's invariant range, ``0 < a <= 4``."""
    if not 0 < a <= 4:
        raise argparse.ArgumentTypeError(
            f"a must be in (0, 4], got {a:g}: the logistic map f(z) = a z (1 - z) keeps "
            "[0, 1] invariant only for 0 <= a <= 4 (for a > 4 it sends part of [0, 1] outside "
            "and the lattice diverges), and a = 0 has no fixed point 1 - 1/a"
        )
    return a


# ---------------------------------------------------------------------------------------------
# entry point


def main(argv=None):
    """Run the command line; returns the exit code.

    0: success; 1: the output could not be written, or (``lattice``) the distributed design
    did not converge to a Schur-stable global loop (the summary is still printed); 2: bad
    arguments (a message on stderr, no traceback).

    Examples
    --------
    >>> from fpd_control.cli import main
    >>> main(["--help"]) == 0                       # doctest: +ELLIPSIS
    usage: fpd-control ...
    True
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or bad arguments (2)
        return int(exc.code or 0)
    sites = args.nodes if args.command == "lattice" else PAPER_L
    if args.command == "lattice" and args.steps is None:
        args.steps = default_lattice_steps(args.nodes)
    if sites * (args.steps + 1) > MAX_CELLS:
        print(
            f"{PROG} {args.command}: error: {sites} sites x {args.steps} steps is too large "
            f"to simulate (limit {MAX_CELLS:.0e} site-steps); choose fewer --steps"
            + (" or --nodes" if args.command == "lattice" else ""),
            file=sys.stderr,
        )
        return 2
    try:
        if args.command == "paper":
            run_paper(
                out=args.out,
                seed=args.seed,
                steps=args.steps,
                model=args.model,
                runs=args.runs,
                controller_noise=args.controller_noise,
                fmt=args.fmt,
                dpi=args.dpi,
            )
        else:
            summary = run_lattice(
                args.nodes,
                a=args.a,
                a_range=args.a_range,
                eps=args.eps,
                block=args.block,
                steps=args.steps,
                seed=args.seed,
                out=args.out,
                noise=args.noise,
                gamma=args.gamma,
                saturation=args.saturation,
                capture_radius=args.capture_radius,
                progress=not args.no_progress,
                fmt=args.fmt,
                dpi=args.dpi,
            )
            if not (summary["converged"] and summary["stable"]):
                print(
                    f"{PROG} lattice: the distributed design did not give a stable global "
                    "loop (see the summary)",
                    file=sys.stderr,
                )
                return 1
    except (FPDError, argparse.ArgumentTypeError) as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            f"{PROG} {args.command}: error: not enough memory for this problem size; "
            "choose fewer --steps or --nodes",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # e.g. `fpd-control paper | head`: the reader has gone
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return 1
    except OSError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0

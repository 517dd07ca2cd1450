"""Command line: ``python -m fpd_control {paper,lattice}`` (also the console script
``fpd-control``).

``paper``
    Reproduces the paper's Fig. 1 (§IV-B/C): the 5-node lattice (a = 3, eps = 0.33,
    Sigma = 1e-3 I, x0 = 0.25 on every node) under the global FPD pinning controller (pins at
    nodes 1 and 5, Gamma = 0.1 I) and under the two distributed FPD controllers (own nodes
    {1, 2, 3} and {3, 4, 5}, broadcast actuators, Gamma_i = 0.1). Writes
    ``fig1a_global_states.png``, ``fig1b_global_inputs.png``,
    ``fig1c_distributed_states.png``, ``fig1d_distributed_inputs.png`` and the combined
    ``fig1.png``, and prints a table comparing the two designs.
``lattice``
    A large (by default chaotic, a = 3.9) ring controlled by ``DistributedFPD``: blocks of
    ``--block`` nodes with one broadcast actuator each, halo 1. The nonlinear lattice starts
    within +-0.05 of ``z*``, runs uncontrolled for a third of the steps (the instability
    grows into spatiotemporal chaos), then the saturated feedback is switched on and captures
    it. Writes ``spacetime.png`` and ``convergence.png`` and prints a summary.

Bad arguments exit with code 2 and a message on stderr, never a traceback; a distributed
design that does not stabilise the lattice exits with code 1 after its summary.
"""

import argparse
import math
import os
import sys
import time
import warnings

import numpy as np

from .errors import ConvergenceWarning, FPDError

__all__ = ["main", "build_parser", "run_paper", "run_lattice"]

PROG = "fpd-control"

# The paper's example (§IV-B, §IV-C, Fig. 1)
PAPER_L, PAPER_A, PAPER_EPS = 5, 3.0, 0.33
PAPER_SIGMA, PAPER_GAMMA, PAPER_X0 = 1e-3, 0.1, 0.25
PAPER_PINS = (0, 4)                                 # the paper's nodes 1 and 5
PAPER_OWN = ((0, 1, 2), (2, 3, 4))                  # nodes {1, 2, 3} and {3, 4, 5}
#: Settling band, relative to max |x0|: the classic 2 % criterion on the mean response.
SETTLING_FRACTION = 0.02
#: Largest lattice whose KL rate the ``lattice`` command computes (dense O(n^3), ~4 s here).
LATTICE_KL_MAX_N = 1000
#: Largest sites x time steps of one simulated trajectory (8 bytes each, several arrays).
MAX_CELLS = 10**8
#: A run counts as captured when max |z - z*| stays below this over its last 10 steps.
CAPTURE_TOL = 0.3
#: Largest number of sites drawn in the space-time picture.
SPACETIME_MAX_SITES = 1000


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
    value = _finite(text)
    if value == 0:
        raise argparse.ArgumentTypeError("a must be non-zero (the fixed point is 1 - 1/a)")
    return value


def _a_range(text):
    parts = text.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO:HI, e.g. 3.8:3.95, got {text!r}")
    lo, hi = (_a_value(p) for p in parts)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {text!r}")
    if lo < 0 < hi:
        raise argparse.ArgumentTypeError(f"the range must not contain a = 0, got {text!r}")
    return lo, hi


def build_parser():
    """The ``argparse`` parser of the command line."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Fully probabilistic design (FPD) of stochastic controllers: reproduce "
                    "the paper's Fig. 1, or control a large chaotic coupled map lattice with "
                    "distributed FPD.")
    sub = parser.add_subparsers(dest="command", metavar="{paper,lattice}")
    sub.required = True

    p = sub.add_parser(
        "paper", help="reproduce Fig. 1 of the paper (global vs distributed FPD, L = 5)",
        description="Reproduce the paper's Fig. 1: states and control efforts of the 5-node "
                    "lattice (a = 3, eps = 0.33) under the global FPD pinning controller and "
                    "the two distributed FPD controllers, and a table comparing them.")
    p.add_argument("--out", default="figures", metavar="DIR",
                   help="folder for the PNG files (default: ./figures)")
    p.add_argument("--seed", type=_nonneg_int, default=0, metavar="N",
                   help="seed of the noise and of the random initialisation (default 0)")
    p.add_argument("--steps", type=_positive_int, default=40, metavar="T",
                   help="number of time steps (default 40)")
    p.add_argument("--model", choices=("linear", "nonlinear"), default="linear",
                   help="simulate the linearised lattice, eq (42), as the paper does "
                        "(default), or the nonlinear lattice in deviation coordinates")

    q = sub.add_parser(
        "lattice", help="control a large (chaotic) ring with distributed FPD",
        description="Distributed FPD of a large coupled map lattice: blocks of B nodes with one "
                    "broadcast actuator each, halo 1. The nonlinear lattice starts within "
                    "+-0.05 of z*, runs uncontrolled for a third of the steps, then the "
                    "saturated feedback is switched on.")
    q.add_argument("--nodes", type=lambda s: _positive_int(s, 3), required=True, metavar="N",
                   help="number of sites (>= 3)")
    group = q.add_mutually_exclusive_group()
    group.add_argument("--a", type=_a_value, default=None, metavar="A",
                       help="logistic parameter of every site (default 3.9, chaotic)")
    group.add_argument("--a-range", type=_a_range, default=None, metavar="LO:HI",
                       help="heterogeneous lattice: per-site a drawn uniformly from [LO, HI] "
                            "(seeded); linearised at the lattice's own fixed point")
    q.add_argument("--eps", type=_finite, default=0.33, metavar="E",
                   help="coupling strength (default 0.33)")
    q.add_argument("--block", type=_positive_int, default=2, metavar="B",
                   help="nodes per subsystem, one broadcast actuator each (default 2)")
    q.add_argument("--steps", type=lambda s: _positive_int(s, 3), default=150, metavar="T",
                   help="number of time steps; control is switched on at T // 3 (default 150)")
    q.add_argument("--seed", type=_nonneg_int, default=0, metavar="S",
                   help="seed of a-range, initial state, noise and initialisation (default 0)")
    q.add_argument("--out", default="figures", metavar="DIR",
                   help="folder for the PNG files (default: ./figures)")
    q.add_argument("--noise", type=_positive, default=1e-4, metavar="VAR",
                   help="process noise variance per site, also the ideal Sigma (default 1e-4; "
                        "at 1e-3 the uncontrolled noisy logistic lattice escapes to infinity "
                        "in some runs)")
    q.add_argument("--gamma", type=_positive, default=0.1, metavar="G",
                   help="ideal controller variance Gamma_i of every subsystem (default 0.1)")
    q.add_argument("--saturation", type=_nonnegative, default=0.2, metavar="UMAX",
                   help="actuator limit |u| <= UMAX (default 0.2; 0 = unlimited)")
    q.add_argument("--capture-radius", type=_positive, default=None, metavar="R",
                   help="switch each subsystem's feedback on only while its window is within "
                        "R of z* (local OGY-style capture; default: always on)")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


# ---------------------------------------------------------------------------------------------
# helpers


def _figure(nrows=1, ncols=1, figsize=(6.4, 4.0)):
    """A figure without pyplot: no GUI backend, nothing to close."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _save(fig, out, name, written):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=120)
    written.append(path)


def _print_table(rows, header, stream):
    cells = [header] + rows
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    line = "  ".join("-" * w for w in widths)
    print("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)), file=stream)
    print(line, file=stream)
    for r in rows:
        print("  ".join(c.ljust(w) if k == 0 else c.rjust(w)
                        for k, (c, w) in enumerate(zip(r, widths, strict=True))), file=stream)


def _fmt_time(seconds):
    return f"{1e3 * seconds:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


# ---------------------------------------------------------------------------------------------
# paper


def run_paper(out="figures", seed=0, steps=40, model="linear", stream=None):
    """Reproduce Fig. 1 of the paper; returns the list of written files.

    Parameters
    ----------
    out : str
        Folder for the PNG files (created if needed).
    seed : int
        Seed of the process and controller noise and of the distributed design's random
        initialisation of the external model rows.
    steps : int
        Simulated time steps.
    model : {'linear', 'nonlinear'}
        The linearised lattice (eq 42, as in the paper) or the nonlinear one.
    stream : file, optional
        Where the table goes (default ``sys.stdout``).

    Returns
    -------
    list of str
        Paths of the PNG files.

    Notes
    -----
    Settling time: the first step after which the noise-free (mean) response stays within
    ``max_j |x_j| < 0.02 max_j |x_j(0)|`` (the 2 % criterion, 0.005 here). Mean ``|u|``: the
    mean over steps and actuators of the noisy run's ``|u_t|``. KL rate: the stationary KL
    divergence rate per step of the randomised closed loop against the ideal (math.md §3).
    Both simulations share the process noise (same seed).
    """
    from . import closed_loop, plotting
    from .design import fpd_design
    from .distributed import DistributedFPD, Subsystem
    from .lattice import cml_jacobian, coupled_map_lattice, pinning_matrix

    stream = sys.stdout if stream is None else stream
    os.makedirs(out, exist_ok=True)
    L = PAPER_L
    seeds = np.random.SeedSequence(seed).spawn(2)        # [distributed init, noise]
    A = cml_jacobian(L, PAPER_A, PAPER_EPS)              # eq (42)
    Sigma = PAPER_SIGMA * np.eye(L)

    t0 = time.perf_counter()
    B = pinning_matrix(L, PAPER_PINS)
    design = fpd_design(A, B, Sigma=Sigma, Gamma=PAPER_GAMMA * np.eye(B.shape[1]))
    t_global = time.perf_counter() - t0

    t0 = time.perf_counter()
    subs = [Subsystem(own, np.ones((len(own), 1)), PAPER_GAMMA) for own in PAPER_OWN]
    dist = DistributedFPD(A, PAPER_SIGMA, subs).fit(init="random", rng=np.random.default_rng(
        seeds[0]))
    t_dist = time.perf_counter() - t0

    results = {}
    for key, ctrl, Bk in (("global", design, B), ("distributed", dist, dist.input_matrix())):
        lat = coupled_map_lattice(L, PAPER_A, PAPER_EPS, noise_cov=PAPER_SIGMA, actuators=Bk)
        run = closed_loop.simulate_lattice(lat, ctrl, PAPER_X0, steps, model=model,
                                           rng=np.random.default_rng(seeds[1]))
        mean = closed_loop.simulate_lattice(lat, ctrl, PAPER_X0, steps, model=model,
                                            noise=False)
        results[key] = (run, mean)

    rows = []
    for key, kl, rounds, secs, rho in (
            ("global FPD (pins 1, 5)", design.kl_rate, "—", t_global,
             float(np.max(np.abs(design.E)))),
            ("distributed FPD (2 controllers)", dist.kl_rate(),
             f"{dist.n_iter_}" + ("" if dist.converged_ else " (not converged)"), t_dist,
             dist.spectral_radius())):
        run, mean = results["global" if key.startswith("global") else "distributed"]
        ts = mean.settling_time(SETTLING_FRACTION * PAPER_X0)[0]
        rows.append([key, "never" if np.isnan(ts) else f"{int(ts)}", f"{kl:.4f}",
                     f"{np.mean(np.abs(run.u)):.4f}", rounds, _fmt_time(secs), f"{rho:.4f}"])

    print(f"Fig. 1 of the paper: L = {L}, a = {PAPER_A:g}, eps = {PAPER_EPS:g}, "
          f"Sigma = {PAPER_SIGMA:g} I, x0 = {PAPER_X0:g}, {steps} steps, {model} lattice "
          f"model, seed {seed}", file=stream)
    _print_table(rows, ["design", "settling [steps]", "KL rate", "mean |u|", "rounds",
                        "design time", "rho(A_cl)"], stream)
    print(f"settling: first step after which the noise-free response stays within "
          f"max|x| < {SETTLING_FRACTION * PAPER_X0:g} (2 % of x0); mean |u| over the noisy "
          f"run; KL rate per step (math.md §3)", file=stream)

    written = []
    panels = (("global", "a", "global FPD controller"),
              ("distributed", "c", "distributed FPD controllers"))
    big, axes = _figure(2, 2, figsize=(11, 7.5))
    for row, (key, letter, what) in enumerate(panels):
        run = results[key][0]
        nu = run.u.shape[2]
        slabels = [f"$x_{j + 1}$" for j in range(L)]
        ulabels = [f"$u_{k + 1}$" for k in range(nu)]
        letter_u = chr(ord(letter) + 1)
        kwargs_s = dict(state_labels=slabels, state_ylabel="state $x = z - z^*$")
        kwargs_u = dict(state_labels=ulabels, state_ylabel="control effort $u$")
        title_s = f"({letter}) states, {what}"
        title_u = f"({letter_u}) control efforts, {what}"
        for target, data, kw, title, name in (
                ("s", run.x[0], kwargs_s, title_s, f"fig1{letter}_{key}_states.png"),
                ("u", run.u[0], kwargs_u, title_u, f"fig1{letter_u}_{key}_inputs.png")):
            t = run.t if target == "s" else run.t[:-1]
            fig, ax = _figure()
            plotting.plot_trajectories(t, data, ax=ax[0, 0], title=title, **kw)
            _save(fig, out, name, written)
            plotting.plot_trajectories(t, data, ax=axes[row, 0 if target == "s" else 1],
                                       title=title, **kw)
    big.suptitle(f"States and control efforts of a non-chaotic coupled map lattice, L = {L}, "
                 f"a = {PAPER_A:g}, eps = {PAPER_EPS:g} ({model} model, seed {seed})")
    _save(big, out, "fig1.png", written)
    print("wrote " + ", ".join(written), file=stream)
    return written


# ---------------------------------------------------------------------------------------------
# lattice


def _blocks(N, size):
    return [np.arange(k, min(k + size, N)) for k in range(0, N, size)]


def run_lattice(nodes, a=None, a_range=None, eps=0.33, block=2, steps=150, seed=0,
                out="figures", noise=1e-4, gamma=0.1, saturation=0.2, capture_radius=None,
                progress=True, stream=None):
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
    steps : int
        Time steps; feedback is switched on at ``steps // 3``.
    seed : int
        Seed of ``a_range``, the initial state (uniform within +-0.05 of ``z*``), the noise
        and the random initialisation of the message passing.
    out : str
        Folder for ``spacetime.png`` and ``convergence.png``.
    noise : float
        Process noise variance per site; also the ideal ``Sigma`` (as in the paper).
    gamma : float
        Ideal controller variance of every subsystem.
    saturation : float
        Actuator limit (0: none).
    capture_radius : float, optional
        Local OGY-style switching radius (see :func:`fpd_control.closed_loop.simulate_lattice`).
    progress : bool
        Progress bar of the message passing.
    stream : file, optional
        Where the summary goes (default ``sys.stdout``).

    Returns
    -------
    dict
        The summary figures (rounds, converged, spectral_radius, kl_rate, design_time,
        final_deviation, captured, files).

    Notes
    -----
    Why switching on with saturation: a linear feedback from the linearisation at ``z*``
    applied without limits to the chaotic lattice drives it far from ``z*``, where the
    linearisation is wrong, and the run diverges (math.md §5). Limiting ``|u|`` keeps the
    lattice in ``[0, 1]`` while the chaotic orbit is steered into the basin of the linear
    loop; at ``a = 3.9``, ``eps = 0.33``, blocks of 2, ``UMAX = 0.2`` captures typically
    within a few steps. A global capture radius (OGY) would wait for the whole lattice to come
    near ``z*`` at once, which practically never happens for many sites; the local one of
    ``capture_radius`` works per subsystem window.
    """
    from . import closed_loop, plotting
    from .distributed import DistributedFPD, Subsystem
    from .lattice import cml_jacobian, coupled_map_lattice

    stream = sys.stdout if stream is None else stream
    os.makedirs(out, exist_ok=True)
    N = nodes
    if block > N:
        raise argparse.ArgumentTypeError(f"--block must be at most --nodes = {N}, got {block}")
    seeds = np.random.SeedSequence(seed).spawn(4)      # [a, x0, noise, init]
    if a_range is not None:
        a_sites = np.random.default_rng(seeds[0]).uniform(a_range[0], a_range[1], N)
        a_text = f"a ~ U({a_range[0]:g}, {a_range[1]:g}) per site"
    else:
        a_sites = 3.9 if a is None else a
        a_text = f"a = {a_sites:g}"
    lat0 = coupled_map_lattice(N, a_sites, eps)                   # the fixed point, validated
    A = cml_jacobian(N, a_sites, eps, at=lat0.fixed_point, sparse=True)
    subs = [Subsystem(own, np.ones((own.size, 1)), gamma) for own in _blocks(N, block)]

    sizes = f"{block}" if N % block == 0 else f"{block} (the last of {N % block})"
    print(f"lattice: N = {N}, {a_text}, eps = {eps:g}, {len(subs)} subsystems of {sizes} "
          f"node(s), one broadcast actuator each, halo 1, noise variance {noise:g}",
          file=stream)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dist = DistributedFPD(A, noise, subs).fit(init="random",
                                                  rng=np.random.default_rng(seeds[3]),
                                                  progress=progress)
    t_design = time.perf_counter() - t0
    for w in caught:
        if issubclass(w.category, (ConvergenceWarning, UserWarning)):
            print(f"warning: {w.message}", file=stream)
    rho = dist.spectral_radius()
    kl = dist.kl_rate() if N <= LATTICE_KL_MAX_N else float("nan")

    lat = coupled_map_lattice(N, a_sites, eps, noise_cov=noise, actuators=dist.input_matrix())
    t_on = steps // 3
    x0 = np.random.default_rng(seeds[1]).uniform(-0.05, 0.05, N)
    t0 = time.perf_counter()
    sim = closed_loop.simulate_lattice(
        lat, dist, x0, steps, rng=np.random.default_rng(seeds[2]), t_on=t_on,
        saturation=saturation if saturation > 0 else None, capture_radius=capture_radius,
        capture="local")
    t_sim = time.perf_counter() - t0
    x = sim.x[0]
    final = float(np.max(np.abs(x[-1]))) if np.all(np.isfinite(x[-1])) else float("inf")
    captured = bool(sim.captured(tol=CAPTURE_TOL, last=min(10, steps - t_on))[0])
    chaos = float(np.nanmax(np.abs(x[max(t_on - 10, 0):t_on + 1])))

    written = []
    shown = min(N, SPACETIME_MAX_SITES)
    fig, ax = _figure(figsize=(9, 4.5))
    zt = sim.z[0][:, :shown]
    plotting.plot_spacetime(
        zt, ax=ax[0, 0], t_on=t_on, label="$z$", vmin=0.0, vmax=1.0,
        title=(f"{a_text}, eps = {eps:g}, N = {N}" + (f" (sites 0-{shown - 1})" if shown < N
                                                       else "")
               + f": uncontrolled, then distributed FPD from t = {t_on}"))
    _save(fig, out, "spacetime.png", written)
    fig, ax = _figure()
    plotting.plot_convergence(dist, ax=ax[0, 0],
                              title=f"message passing, N = {N}, blocks of {block}")
    _save(fig, out, "convergence.png", written)

    rows = [
        ["message-passing rounds", f"{dist.n_iter_}" + ("" if dist.converged_
                                                         else " (not converged)")],
        ["spectral radius rho(A_cl)", f"{rho:.4f}" + ("" if rho < 1 else " (UNSTABLE)")],
        ["KL rate", f"{kl:.4f}" if np.isfinite(kl) or np.isinf(kl) else
         f"not computed (N > {LATTICE_KL_MAX_N})"],
        ["design time", _fmt_time(t_design)],
        ["simulation time", _fmt_time(t_sim)],
        [f"max |z - z*| before switch-on (t = {max(t_on - 10, 0)}..{t_on})", f"{chaos:.3f}"],
        [f"final max |z - z*| (t = {steps})", f"{final:.4f}"],
        [f"captured (max |z - z*| < {CAPTURE_TOL:g} over the last 10 steps)",
         "yes" if captured else "no"],
    ]
    _print_table(rows, ["quantity", "value"], stream)
    print("wrote " + ", ".join(written), file=stream)
    return {"rounds": dist.n_iter_, "converged": dist.converged_, "spectral_radius": rho,
            "kl_rate": kl, "design_time": t_design, "final_deviation": final,
            "captured": captured, "files": written}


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
    except SystemExit as exc:                      # argparse: --help (0) or bad arguments (2)
        return int(exc.code or 0)
    sites = args.nodes if args.command == "lattice" else PAPER_L
    if sites * (args.steps + 1) > MAX_CELLS:
        print(f"{PROG} {args.command}: error: {sites} sites x {args.steps} steps is too large "
              f"to simulate (limit {MAX_CELLS:.0e} site-steps); choose fewer --steps"
              + (" or --nodes" if args.command == "lattice" else ""), file=sys.stderr)
        return 2
    try:
        if args.command == "paper":
            run_paper(out=args.out, seed=args.seed, steps=args.steps, model=args.model)
        else:
            summary = run_lattice(args.nodes, a=args.a, a_range=args.a_range, eps=args.eps,
                        block=args.block, steps=args.steps, seed=args.seed, out=args.out,
                        noise=args.noise, gamma=args.gamma, saturation=args.saturation,
                        capture_radius=args.capture_radius, progress=not args.no_progress)
            if not (summary["converged"] and summary["spectral_radius"] < 1):
                print(f"{PROG} lattice: the distributed design did not give a stable global "
                      "loop (see the summary)", file=sys.stderr)
                return 1
    except (FPDError, argparse.ArgumentTypeError) as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"{PROG} {args.command}: error: not enough memory for this problem size; "
              "choose fewer --steps or --nodes", file=sys.stderr)
        return 2
    except BrokenPipeError:            # e.g. `fpd-control paper | head`: the reader has gone
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return 1
    except OSError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0

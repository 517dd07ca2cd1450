"""The command line's parser and entry point: arguments, dispatch to the commands, exit codes.

Bad arguments exit with code 2 and a message on stderr, never a traceback; a distributed
design that does not stabilise the lattice exits with code 1 after its summary.
"""

import argparse
import math
import os
import sys

from ..errors import FPDError
from .lattice import MAX_CELLS, check_logistic, default_lattice_steps, run_lattice
from .paper import CONTROLLER_NOISE, MODELS, PAPER_L, PAPER_RUNS, run_paper
from .report import FORMATS

__all__ = ["PROG", "build_parser", "main"]

PROG = "fpd-control"


# ---------------------------------------------------------------------------------------------
# argument types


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
    return check_logistic(_finite(text))


def _a_range(text):
    parts = text.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO:HI, e.g. 3.8:3.95, got {text!r}")
    lo, hi = (_a_value(p) for p in parts)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {text!r}")
    return lo, hi


# ---------------------------------------------------------------------------------------------
# the parser


def build_parser():
    """The ``argparse`` parser of the command line.

    Returns
    -------
    argparse.ArgumentParser
        The parser of ``fpd-control``: a required command, ``paper`` or ``lattice``, and
        its options (``fpd-control paper --help`` lists them). ``lattice --steps`` stays
        ``None`` when not given; :func:`main` then takes
        :func:`~fpd_control.cli.lattice.default_lattice_steps`.

    Examples
    --------
    >>> from fpd_control.cli import build_parser
    >>> args = build_parser().parse_args(["lattice", "--nodes", "1000", "--a-range", "3.8:3.95"])
    >>> (args.command, args.nodes, args.a_range, args.block, args.steps)
    ('lattice', 1000, (3.8, 3.95), 2, None)
    >>> build_parser().parse_args(["paper", "--seed", "3"]).runs == 500   # the default
    True
    """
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
# entry point


def main(argv=None):
    """Run the command line; returns the exit code.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program's name, e.g. ``["lattice", "--nodes", "1000"]``;
        default ``sys.argv[1:]``.

    Returns
    -------
    int
        0: success (also ``--help``); 1: the output could not be written (or the reader of
        the printed table went away), or (``lattice``) the distributed design did not
        converge to a Schur-stable global loop (the summary is still printed); 2: bad
        arguments, or a problem the library refuses or that does not fit in memory (a
        message on stderr, no traceback).

    Examples
    --------
    >>> from fpd_control.cli import main
    >>> main(["--help"]) == 0                       # doctest: +ELLIPSIS
    usage: fpd-control ...
    True
    >>> main(["lattice", "--nodes", "2"]) == 2      # at least 3 sites: a message on stderr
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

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

The parser and the exit codes are in :mod:`~fpd_control.cli.command_line`, the two commands in
:mod:`~fpd_control.cli.paper` and :mod:`~fpd_control.cli.lattice`, and the tables and figure
files both write in :mod:`~fpd_control.cli.report`.

Layer: the top of the package, below only ``fpd_control`` itself: imports every other layer
(lazily, inside the commands, so that the parser starts fast).
"""

from .command_line import PROG, build_parser, main  # noqa: F401 (PROG: importable here)
from .lattice import (  # noqa: F401 (default_lattice_steps: importable here)
    default_lattice_steps,
    lattice_run_name,
    run_lattice,
)
from .paper import PaperRun, run_paper

__all__ = ["main", "build_parser", "run_paper", "run_lattice", "PaperRun", "lattice_run_name"]

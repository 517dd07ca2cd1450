"""
Distributed FPD by message passing against the centralised design
=================================================================

A 30-node chaotic ring: the linearised coupled map lattice
``A = alpha ((1 - 2 eps) I + eps (P + P'))``, ``alpha = 2 - a`` (the paper's eq 39) at
``a = 3.9`` (chaotic regime), ``eps = 0.33``, ``L = 30``, split into 15 blocks of 2 nodes, each
with one actuator acting on both its nodes (``B_i = [1, 1]'``), ``Gamma_i = 0.1``,
``Sigma = 1e-3 I``, halo 1: each block models its two outer neighbours as external variables.
The design keeps ``DistributedFPD``'s defaults (external rows starting at zero, the
cooperative local ideal with weight 0.5); ``--weight 0`` gives the paper's local ideal
(eq 27).

The script prints the rounds, the spectral radius of the true global loop, the KL rates of the
distributed and of the centralised design with the same actuators, their ratio and both
design times, and draws the message-passing residual and spectral radius per round.

Run it standalone with ``python examples/distributed_vs_centralised.py [--out DIR]
[--a A] [--weight W]``.
"""

import argparse
import os
import time

import numpy as np

import fpd_control as fpd
from fpd_control.plotting import plot_convergence

parser = argparse.ArgumentParser(description="Distributed against centralised FPD on a ring")
parser.add_argument("--out", default="figures", help="output directory (default ./figures)")
parser.add_argument(
    "--weight",
    type=float,
    default=0.5,
    help="weight of the external nodes in the local ideals (default 0.5)",
)
parser.add_argument("--a", type=float, default=3.9, help="logistic parameter (default 3.9)")
args = parser.parse_args()

L_NODES, EPS, BLOCK = 30, 0.33, 2

# %%
# Fifteen local designs that exchange closed-loop models
# ------------------------------------------------------
# Every subsystem solves its own small Riccati equation on its window (its nodes and their
# neighbours) and sends the closed-loop rows of its nodes to the neighbours that model them,
# until the gains agree.

A = fpd.cml_jacobian(L_NODES, args.a, EPS)
subsystems = [
    fpd.Subsystem(own=range(k, k + BLOCK), B=np.ones((BLOCK, 1)), Gamma=0.1)
    for k in range(0, L_NODES, BLOCK)
]
dist = fpd.DistributedFPD(A, 1e-3, subsystems, halo=1, external_weight=args.weight)

start = time.perf_counter()
dist.fit()
t_dist = time.perf_counter() - start

# %%
# The centralised design with the same actuators
# ----------------------------------------------
# FPD minimises a KL divergence, so ``D_dist / D_central >= 1`` measures how much the
# distributed design gives up for solving only small local problems.

start = time.perf_counter()
central = dist.centralised_design()
t_central = time.perf_counter() - start

D_dist, D_central = dist.kl_rate(), central.kl_rate
rho_central = float(np.max(np.abs(central.E)))
print(
    f"ring L={L_NODES}, a={args.a}, eps={EPS}: {len(subsystems)} subsystems of "
    f"{BLOCK} nodes, one broadcast actuator each, halo 1"
)
print(
    f"message passing: {dist.n_iter_} rounds, converged = {dist.converged_}, global loop "
    f"certified stable = {dist.stable_}"
)
print(f"{'':14s}{'spectral radius':>17s}{'KL rate':>12s}{'design time':>14s}")
print(f"{'distributed':14s}{dist.spectral_radius():17.4f}{D_dist:12.4f}{t_dist:13.4f}s")
print(f"{'centralised':14s}{rho_central:17.4f}{D_central:12.4f}{t_central:13.4f}s")
print(f"D_dist / D_central = {D_dist / D_central:.5f}")

# %%
# Convergence of the message passing
# ----------------------------------
# What to look at: the residual ``max |Delta K|`` (top, log scale) falls by more than a
# decade per round, a geometric convergence, and the spectral radius of the true global
# closed loop (bottom) stays at about 0.63 from the first round on, well below the
# stability limit 1: every intermediate design already stabilises the ring.

fig = plot_convergence(dist, title=f"Message passing, {L_NODES}-node ring, a = {args.a}")
os.makedirs(args.out, exist_ok=True)
path = os.path.join(args.out, "distributed_convergence.png")
fig.savefig(path, dpi=150)
print(f"saved {path}")

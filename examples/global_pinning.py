"""
Global FPD pinning control of the paper's 5-node lattice
========================================================

The example of Herzallah's §IV-B: the logistic coupled map lattice
``z' = f((1 - 2 eps) z^j + eps (z^{j-1} + z^{j+1})) + u^j + noise``, ``f(z) = a z (1 - z)``,
at ``a = 3``, ``eps = 0.33``, ``L = 5``, linearised about its homogeneous fixed point
(``x = z - z*``, eq 39; the paper prints the resulting matrix after eq 42), with two pins at
nodes 1 and 5 (``B = [e1, e5]``), ``Sigma = 1e-3 I``, ``Gamma = 0.1 I`` and ``x0 = 0.25`` on
every node.

The script designs the global FPD controller, checks its mean gain against
``control.dlqr`` and against the paper's recursion (22)-(23) iterated by hand, then simulates
500 runs of the randomised closed loop and draws the noise-free response over the 5-95 %
band of the runs (the paper's Fig. 1(a)-(b) show the same setting).

Run it standalone with ``python examples/global_pinning.py [--out DIR] [--seed N]
[--steps N] [--runs N]``.
"""

import argparse
import os

import control
import matplotlib.pyplot as plt
import numpy as np

import fpd_control as fpd
from fpd_control.plotting import plot_trajectories

parser = argparse.ArgumentParser(description="Global FPD pinning control of the 5-node lattice")
parser.add_argument("--out", default="figures", help="output directory (default ./figures)")
parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
parser.add_argument("--steps", type=int, default=30, help="time steps (default 30)")
parser.add_argument(
    "--runs", type=int, default=500, help="Monte-Carlo runs for the band (default 500)"
)
args = parser.parse_args()

L_NODES, A_LOGISTIC, EPS, X0 = 5, 3.0, 0.33, 0.25
PINS = (0, 4)  # nodes 1 and 5 of the paper (0-based)

# %%
# The design: a drop-in for ``control.dlqr``
# ------------------------------------------
# FPD's mean gain is the LQR gain with ``Q = inv(Sigma)`` and ``R = inv(Gamma)``;
# :func:`fpd_control.dfpd` returns exactly what ``control.dlqr`` returns for them.

A = fpd.cml_jacobian(L_NODES, A_LOGISTIC, EPS)
B = fpd.pinning_matrix(L_NODES, PINS)
Sigma, Gamma = 1e-3 * np.eye(L_NODES), 0.1 * np.eye(len(PINS))

K, S, E = fpd.dfpd(A, B, Sigma, Gamma)
K_lqr, _, _ = control.dlqr(A, B, np.linalg.inv(Sigma), np.linalg.inv(Gamma))
design = fpd.fpd_design(A, B, Sigma=Sigma, Gamma=Gamma)
np.set_printoptions(precision=5, suppress=True)
print("Jacobian A (eq 39 at a = 3, eps = 0.33; the paper prints it after eq 42):")
print(A)
print("FPD mean gain C = -K (the paper's sign convention u = C x):")
print(-K)
print(f"equals control.dlqr(A, B, inv(Sigma), inv(Gamma)): {np.allclose(K, K_lqr)}")

# %%
# The paper's recursion (22)-(23), iterated by hand
# -------------------------------------------------
# The paper gives the gain as the fixed point of its eqs (22)-(23) in the cost matrix ``M``
# but prints no numbers. Iterating the recursion from ``M = 0`` gives the same gain: the
# gain above *is* the gain of eqs (22)-(23) computed for the paper's example data.

Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
M = np.zeros_like(A)
for _ in range(500):
    H = B.T @ M @ B + B.T @ Si @ B + Gi
    C = -np.linalg.solve(H, B.T @ M @ A + B.T @ Si @ A)  # eq (22)
    M_next = A.T @ Si @ A + A.T @ M @ A + (A.T @ M @ B + A.T @ Si @ B) @ C  # eq (23)
    if np.max(np.abs(M_next - M)) <= 1e-13 * np.max(np.abs(M_next)):
        break
    M = M_next
matches = np.allclose(C, -K, rtol=0, atol=1e-10)
print(f"gain of eqs (22)-(23) iterated by hand equals dfpd's: {matches}")
print(f"spectral radius of A - B K: {np.max(np.abs(design.E)):.4f}")
print(
    f"optimal controller covariance inv(inv(Gamma) + B'SB), diagonal: "
    f"{np.diag(design.controller_cov)} (Gamma = 0.1 I is the ideal's)"
)
print(
    f"stationary KL rate per step: {design.kl_rate:.4f} "
    f"(with Gamma as the controller covariance: "
    f"{fpd.kl_rate(A, B, K, Gamma, Sigma=Sigma, Gamma=Gamma):.4f})"
)
if not matches:
    raise SystemExit(1)

# %%
# The randomised closed loop
# --------------------------
# 500 seeded runs of the linearised lattice under the optimal randomised controller,
# and the noise-free response: it settles (stays within 2 % of ``x0``) at the step marked.
# What to look at: the noise-free response (bold) oscillates from one side of ``z*`` to the
# other and has settled at step 14, while the runs stay in a band of about +-0.07 around
# it, the stationary noise; the two pins act alike. By the mirror symmetry of the example
# nodes 1 and 5, nodes 2 and 4 and the two pins have the same noise-free response: each
# pair is one line ("nodes 1 = 5").

lattice = fpd.coupled_map_lattice(L_NODES, A_LOGISTIC, EPS, noise_cov=1e-3, actuators=B)
runs = fpd.simulate_lattice(
    lattice, design, X0, args.steps, model="linear", n_runs=args.runs, rng=args.seed
)
mean = fpd.simulate_lattice(lattice, design, X0, args.steps, model="linear", noise=False)
settle = int(mean.settling_time(0.02 * X0)[0])
print(f"noise-free response within 2 % of x0 from step {settle} on")
spread = runs.x[:, :, -1].std(axis=0)
print(f"state std over {args.runs} runs at step {args.steps}: {spread.round(4)}")


def coincident(rows):
    """Groups of the rows (k, T) that coincide, each drawn once: [[0, 4], [1, 3], [2]]."""
    groups = []
    for j in range(rows.shape[0]):
        twin = [g for g in groups if np.allclose(rows[g[0]], rows[j], rtol=0, atol=1e-9)]
        if twin:
            twin[0].append(j)
        else:
            groups.append([j])
    return groups


def label(groups, one, many, numbers):
    """'node 3' for a row of its own, 'nodes 1 = 5' for rows that coincide."""
    return [
        f"{many if len(g) > 1 else one} " + " = ".join(str(numbers[j]) for j in g) for g in groups
    ]


x_groups, u_groups = coincident(mean.x[0]), coincident(mean.u[0])
xs, us = [g[0] for g in x_groups], [g[0] for g in u_groups]
x_labels = label(x_groups, "node", "nodes", range(1, L_NODES + 1))
u_labels = label(u_groups, "pin at node", "pins at nodes", [j + 1 for j in PINS])
fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, layout="constrained")
plot_trajectories(
    runs.t,
    mean.x[0][xs],
    mean.u[0][us],
    state_runs=runs.x[:, xs],
    input_runs=runs.u[:, us],
    ax=axes,
    state_labels=x_labels,
    input_labels=u_labels,
    state_ylabel=r"$x_t = z_t - z^*$",
    input_ylabel=r"$u_t$",
    title="Global FPD, pins at nodes 1 and 5 (bold: noise-free; band: 5-95 %)",
)
axes[0].axvline(settle, color="0.2", linestyle=":", label=f"settled at t = {settle}")
axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0)
os.makedirs(args.out, exist_ok=True)
path = os.path.join(args.out, "global_pinning.png")
fig.savefig(path, dpi=150)
print(f"figure: {path}")

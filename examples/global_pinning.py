"""Global FPD pinning control of the paper's L = 5 coupled map lattice (Herzallah, §IV-B).

The lattice ``z' = f((1-2eps) z^j + eps (z^{j-1} + z^{j+1})) + u^j + noise`` with
``f(z) = a z (1 - z)`` is linearised about its homogeneous fixed point: ``x = z - z*``,
``A = alpha ((1-2eps) I + eps (P + P'))`` with ``P`` the cyclic shift and
``alpha = f'(z*) = 2 - a`` (eq 39). Two pins at nodes 1 and 5 (``B = [e1, e5]``),
``Sigma = 1e-3 I``, ``Gamma = 0.1 I``, ``x0 = 0.25`` on every node.

The script designs the FPD controller, checks its mean gain ``C = -K`` against the paper's,
simulates the randomised closed loop and saves the states and control efforts (the paper's
Fig. 1(a)-(b)) as a PNG.

    python examples/global_pinning.py [--out DIR] [--seed N] [--steps N] [--runs N]
"""

import argparse
import os
import sys

import numpy as np

import fpd_control as fpd

L_NODES, A_LOGISTIC, EPS = 5, 3.0, 0.33
PINS = (0, 4)                       # nodes 1 and 5 of the paper (0-based)
X0 = 0.25

#: The paper's FPD gain C = -K (math.md §5), printed to five decimals.
PAPER_GAIN = np.array([[0.39672, 0.45474, 0.15075, 0.08997, 0.35023],
                       [0.35023, 0.08997, 0.15075, 0.45474, 0.39672]])



def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="output directory (default ./figures)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--steps", type=int, default=30, help="time steps (default 30)")
    parser.add_argument("--runs", type=int, default=500,
                        help="Monte-Carlo runs for the state spread (default 500)")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    A = fpd.cml_jacobian(L_NODES, A_LOGISTIC, EPS)
    B = fpd.pinning_matrix(L_NODES, PINS)
    Sigma, Gamma = 1e-3 * np.eye(L_NODES), 0.1 * np.eye(len(PINS))

    design = fpd.fpd_design(A, B, Sigma=Sigma, Gamma=Gamma)
    ctrl, clsys = fpd.create_fpd_iosystem(A, B, Sigma, Gamma)
    gain = -design.K
    np.set_printoptions(precision=5, suppress=True)
    print("FPD gain C = -K:")
    print(gain)
    matches = np.allclose(gain, PAPER_GAIN, rtol=0, atol=5e-6)
    print(f"equals the paper's gain (to its 5 decimals): {matches}")
    print(f"spectral radius of A - B K: {np.max(np.abs(design.E)):.4f}")
    print(f"stationary KL rate per step: {design.kl_rate:.6f}")

    x0 = np.full(L_NODES, X0)
    res = fpd.simulate(clsys, x0, args.steps, n_runs=args.runs, rng=args.seed)
    # The mean state E[x_t] = (A - B K)^t x0: the same loop with the noise switched off.
    zero = (np.zeros((L_NODES, args.steps + 1)), np.zeros((len(PINS), args.steps + 1)))
    mean = fpd.simulate(clsys, x0, args.steps, noise=zero)
    settle = mean.settling_step(0.02)
    print(f"settling step of the mean state (max |E x_t| <= 2 % of x0 = {0.02 * X0:g}): "
          f"{settle}")
    spread = np.sqrt(np.diag(res.state_covariance(-1)))
    print(f"state std over {args.runs} runs at step {args.steps}: "
          f"{np.array2string(spread, precision=4)} (noise floor, Sigma = 1e-3 I)")

    path = save_figure(res, mean, args.out)
    print(f"figure: {path}")
    return 0 if matches else 1


def save_figure(res, mean, out):
    import matplotlib

    if not os.environ.get("DISPLAY") and "MPLBACKEND" not in os.environ:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    fig, (ax_x, ax_u) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for i in range(res.nstates):
        line, = ax_x.plot(res.time, res.states[i, 0], marker=".", label=f"node {i + 1}")
        ax_x.plot(mean.time, mean.states[i, 0], color=line.get_color(), ls=":", lw=1)
    ax_x.set(title="(a) states, global FPD (run 0; dotted: mean)", xlabel="time step t",
             ylabel=r"$x_t = z_t - z^*$")
    ax_x.legend(fontsize="small")
    for j, node in enumerate(PINS):
        ax_u.step(res.time, res.outputs[f"u[{j}]"][0], where="post",
                  label=f"pin at node {node + 1}")
    ax_u.set(title="(b) control efforts (run 0)", xlabel="time step t", ylabel=r"$u_t$")
    ax_u.legend(fontsize="small")
    for ax in (ax_x, ax_u):
        ax.axhline(0, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    path = os.path.join(out, "global_pinning.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())

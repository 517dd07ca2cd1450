"""
FPD from measured outputs on the paper's 5-node lattice
========================================================

Full state, Kalman filter and python-control's LQG, compared by their KL rates.
The paper's coupled map lattice (Herzallah, §IV-B) linearised at its fixed point
(``A = cml_jacobian(5, 3.0, 0.33)``, eq 39), pinned at nodes 1 and 5, with
``Sigma = 1e-3 I``, ``Gamma = 0.1 I`` and process noise ``QN = Sigma``, is now measured only
at nodes 2 and 4, ``y = C x + e`` with ``e ~ N(0, RN)``, ``RN = 1e-3 I``. Four controllers:

1. full-state FPD: ``u ~ N(-K x, Gamma*)`` (every state measured exactly);
2. output-feedback FPD: ``u ~ N(-K xhat[k|k], Gamma*)``, the Kalman *filter* estimate, which
   uses the current measurement (:func:`fpd_control.fpd_output_design`);
3. the same FPD law on the one-step *prediction* ``xhat[k|k-1]`` (python-control's
   estimator form), to show what the filter form gains;
4. python-control's LQG with the same weights, ``Q = inv(Sigma)``, ``R = inv(Gamma)``:
   ``control.dlqr`` + ``control.dlqe``, built with ``control.create_estimator_iosystem`` and
   ``control.create_statefbk_iosystem``: ``u = -K xhat[k|k-1]``, deterministic.

The script prints a table of stationary KL rates (a deterministic controller has an infinite
one: its pdf is a point mass, not absolutely continuous with respect to the ideal's), the
quadratic cost ``E[x'Qx + u'Ru]``, and the rms state and estimation error, and saves a PNG
drawn from seeded Monte-Carlo runs (``--runs``, every estimator starting at 0 while
``x0 = 0.25``): the median and 5-95 % band of the states under controllers 1, 2 and 4 (top
row), the rms estimation error of the filter and of the prediction, and the band of the
estimation error per node (bottom row). What to look at: the bands under output feedback
(b, c) are wider than under the full state (a), the price of not seeing the state; the
filter's error (e) is narrower at the sensor nodes 2 and 4 than at the unmeasured nodes 1, 3
and 5, while the prediction's (f), which has not yet seen the current measurement, is as wide
at every node, and its rms error (d) stays above the filter's. By the mirror symmetry of the
example (actuators at nodes 1 and 5, sensors at 2 and 4) nodes 1 and 5 and nodes 2 and 4
behave alike: each pair is drawn as one band of their pooled runs.
Every number printed is computed here with the paper's data; the paper has no
output-feedback results.

    python examples/output_feedback.py [--out DIR] [--seed N] [--steps N] [--runs N]
"""

import argparse
import os
from types import SimpleNamespace

import control
import matplotlib.pyplot as plt
import numpy as np

import fpd_control as fpd
from fpd_control.numerics.kl import stationary_covariance

L_NODES, A_LOGISTIC, EPS = 5, 3.0, 0.33
PINS = (0, 4)  # actuators at nodes 1 and 5 (0-based), as in the paper
SENSORS = (1, 3)  # measurements at nodes 2 and 4
UNMEASURED = (0, 2)  # nodes 1 and 3: known only through the estimator
X0 = 0.25


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description="FPD from measured outputs on the paper's 5-node lattice"
    )
    parser.add_argument("--out", default="figures", help="output directory (default ./figures)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--steps", type=int, default=40, help="time steps (default 40)")
    parser.add_argument(
        "--runs",
        type=int,
        default=500,
        help="Monte-Carlo runs behind the figure's bands (default 500)",
    )
    return parser.parse_args(argv)


def plant():
    A = fpd.cml_jacobian(L_NODES, A_LOGISTIC, EPS)
    B = fpd.pinning_matrix(L_NODES, PINS)
    C = np.eye(L_NODES)[list(SENSORS)]
    return control.ss(A, B, C, 0, dt=1, name="lattice")


def quadratic_cost(ev, Q, R):
    """Stationary E[x'Qx + u'Ru] from an evaluation (zero means: regulation)."""
    return float(np.sum(Q * ev.state_cov) + np.sum(R * ev.control_cov))


def pc_lqg_loop(sys, K, QN, RN, P):
    """python-control's LQG loop with measurement noise, from its own constructors."""
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    u = [f"u[{j}]" for j in range(m)]
    w, e = [f"w[{i}]" for i in range(n)], [f"e[{k}]" for k in range(p)]
    y, x = [f"y[{k}]" for k in range(p)], [f"x[{i}]" for i in range(n)]
    # the estimator's model: x' = A x + B u + w, y = C x (w enters the state directly)
    model = control.ss(
        sys.A, np.hstack([sys.B, np.eye(n)]), sys.C, 0, dt=1, inputs=u + w, outputs=y, name="model"
    )
    # P0 is passed explicitly: python-control 0.10.2 defaults it to control.lqe's solution,
    # the continuous-time Riccati equation, even for a discrete-time model.
    est = control.create_estimator_iosystem(
        model,
        QN,
        RN,
        P0=P,
        control_indices=list(range(m)),
        disturbance_indices=list(range(m, m + n)),
        name="est",
    )
    ctrl, _ = control.create_statefbk_iosystem(
        model, K, estimator=est, control_indices=list(range(m)), name="lqg"
    )
    xhat = list(est.output_labels)
    return control.interconnect(
        [noisy_plant(sys), est, ctrl],
        inplist=w + e,
        outlist=x + xhat + u,
        ignore_inputs=[f"xd[{i}]" for i in range(n)] + [f"ud[{j}]" for j in range(m)],
        name="pc_lqg",
    )


def main(argv=None):
    args = parse_args(argv)
    sys_ = plant()
    A, B, C = sys_.A, sys_.B, sys_.C
    n, m, p = sys_.nstates, sys_.ninputs, sys_.noutputs
    Sigma, Gamma = 1e-3 * np.eye(n), 0.1 * np.eye(m)
    QN, RN = Sigma, 1e-3 * np.eye(p)
    Q, R = np.linalg.inv(Sigma), np.linalg.inv(Gamma)
    kl = dict(Sigma=Sigma, Gamma=Gamma, QN=QN, RN=RN)

    d = fpd.fpd_output_design(sys_, Sigma, Gamma, QN, RN)
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys_, d)
    pred_ctrl, pred_clsys = fpd.create_fpd_output_iosystem(
        sys_, d, estimator=fpd.kalman_estimator(d, form="predictor")
    )
    K_lqr, _, _ = control.dlqr(sys_, Q, R)
    L_lqe, P_lqe, _ = control.dlqe(A, np.eye(n), C, QN, RN)
    print("Every number below is computed here with the paper's data (lattice, Sigma, Gamma);")
    print("the paper has no output-feedback results.")
    print(
        f"sensors at nodes {[s + 1 for s in SENSORS]}, actuators at nodes "
        f"{[s + 1 for s in PINS]}, RN = 1e-3 I"
    )
    print(
        f"LQG gain (control.dlqr) equals the FPD gain: {np.allclose(K_lqr, d.K)}; "
        f"Kalman gain equals control.dlqe's: {np.allclose(L_lqe, d.predictor_gain)}"
    )

    # python-control's LQG at its steady state: the one-step predictor with dlqe's gain and
    # the deterministic law u = -K xhat (controller covariance 0), as one linear controller
    predictor = control.ss(A - L_lqe @ C, np.hstack([L_lqe, B]), np.eye(n), 0, dt=1)
    lqg_ctrl, lqg_clsys = fpd.output_feedback_loop(sys_, K_lqr, np.zeros((m, m)), predictor)
    rows = [
        ("full-state FPD", "x (exact)", full_state_stats(d), 0.0),
        (
            "output-feedback FPD",
            "xhat[k|k]",
            fpd.evaluate_output_feedback(sys_, ctrl, **kl),
            np.trace(d.posterior_cov),
        ),
        (
            "FPD on prediction",
            "xhat[k|k-1]",
            fpd.evaluate_output_feedback(sys_, pred_ctrl, **kl),
            np.trace(d.prior_cov),
        ),
        (
            "python-control LQG",
            "xhat[k|k-1]",
            fpd.evaluate_output_feedback(sys_, lqg_ctrl, **kl),
            np.trace(P_lqe),
        ),
    ]
    print()
    print(
        f"{'controller':22s} {'acts on':12s} {'KL rate':>10s} {'E[xQx+uRu]':>11s} "
        f"{'rms x':>8s} {'rms x-xhat':>10s}"
    )
    for label, acts_on, ev, err in rows:
        print(
            f"{label:22s} {acts_on:12s} {ev.kl_rate:10.4f} {quadratic_cost(ev, Q, R):11.4f} "
            f"{np.sqrt(np.trace(ev.state_cov) / n):8.4f} {np.sqrt(err / n):10.4f}"
        )
    print(
        f"closed forms: full state {d.kl_rate_full_state:.4f}, output feedback "
        f"{d.kl_rate:.4f} = full state + ½ tr(H K P_f K') "
        f"(joint-covariance route: {rows[1][2].kl_rate:.4f})"
    )

    # One run of python-control's LQG loop and of the linear controller evaluated above, on
    # the same noise; every estimator starts at 0 (the prior mean).
    rng = np.random.default_rng(args.seed)
    T = args.steps
    w = np.linalg.cholesky(QN) @ rng.standard_normal((n, T + 1))
    e = np.linalg.cholesky(RN) @ rng.standard_normal((p, T + 1))
    v = rng.standard_normal((m, T + 1))
    x0 = np.full(n, X0)
    t = np.arange(T + 1)
    lqg = control.input_output_response(
        pc_lqg_loop(sys_, K_lqr, QN, RN, P_lqe),
        t,
        np.vstack([w, e]),
        np.r_[x0, np.zeros(n), P_lqe.ravel()],
    )
    # python-control's nonlinear LQG loop is the linear controller evaluated above
    check = fpd.simulate_output_feedback(
        lqg_clsys, np.r_[x0, np.zeros(n)], T, noise=np.vstack([w, e, v]), noise_cov=clsys.noise_cov
    )
    gap = np.max(np.abs(check.outputs[: 2 * n, 0] - lqg.outputs[: 2 * n]))
    print(
        f"python-control's LQG loop vs the steady-state controller evaluated above: "
        f"max |d(x, xhat)| = {gap:.1e}"
    )

    # Monte Carlo of every loop from the prior mean 0 while x0 = 0.25: the figure's bands
    start = np.r_[x0, np.zeros(n)]
    _, fs_clsys = fpd.create_fpd_iosystem(A, B, Sigma, Gamma)
    loops = {
        "full-state FPD": (fs_clsys, x0, None),
        "output-feedback FPD": (clsys, start, None),
        "python-control LQG": (lqg_clsys, start, clsys.noise_cov),
        "FPD on prediction": (pred_clsys, start, None),
    }
    mc = {
        label: monte_carlo(loop, init, T, args.runs, args.seed + 1, n, cov)
        for label, (loop, init, cov) in loops.items()
    }
    err = {}
    for label, key, cov in (
        ("filter xhat[k|k]", "output-feedback FPD", d.posterior_cov),
        ("prediction xhat[k|k-1]", "FPD on prediction", d.prior_cov),
    ):
        rms = np.sqrt(np.mean(mc[key]["error"] ** 2, axis=(0, 1)))
        err[label] = (rms, np.sqrt(np.trace(cov) / n))
        print(
            f"rms x - {label:22s} over {args.runs} runs at step {T}: {rms[-1]:.4f} "
            f"(stationary {err[label][1]:.4f})"
        )
    path = save_figure(t, mc, err, args.out)
    print(f"figure: {path}")
    return 0


def monte_carlo(loop, x0, T, runs, seed, n, noise_cov=None):
    """Seeded runs of a loop: states and estimation errors (n, runs, T + 1), and the
    noise-free states (n, T + 1) that decide which nodes coincide."""
    sim = fpd.simulate_output_feedback(loop, x0, T, n_runs=runs, rng=seed, noise_cov=noise_cov)
    cov = loop.noise_cov if noise_cov is None else noise_cov
    quiet = np.zeros((np.shape(cov)[0], T + 1))  # every noise input 0
    free = fpd.simulate_output_feedback(loop, x0, T, noise=quiet, noise_cov=noise_cov)
    x = sim.outputs[:n]
    estimate = sim.outputs[n : 2 * n] if sim.outputs.shape[0] >= 2 * n else None
    has_estimate = estimate is not None and loop.output_labels[n].startswith("xhat")
    return {
        "states": x,
        "error": x - estimate if has_estimate else None,
        "noise_free": free.outputs[:n, 0],
    }


def mirror_groups(x, atol=1e-9):
    """Nodes whose noise-free responses (n, T) coincide with their mirror image: [[0, 4],
    [1, 3], [2]] for the symmetric lattice; a node without its twin stands alone."""
    n, groups = x.shape[0], []
    for i in range((n + 1) // 2):
        j = n - 1 - i
        if i == j or np.allclose(x[i], x[j], rtol=0, atol=atol):
            groups.append(sorted({i, j}))
        else:
            groups += [[i], [j]]
    return groups


def bands(samples, groups, q=(5, 50, 95)):
    """Percentiles ``q`` (5 %, median, 95 %) over the pooled runs of each group of nodes:
    samples (n, runs, T) -> (len(groups), len(q), T), in the order of ``q``."""
    return np.stack(
        [np.percentile(samples[g].reshape(-1, samples.shape[-1]), q, axis=0) for g in groups]
    )


def node_label(group):
    names = ", ".join(str(i + 1) for i in group)
    sensor = " (sensors)" if all(i in SENSORS for i in group) else ""
    return f"node{'s' if len(group) > 1 else ''} {names}{sensor}"


def full_state_stats(d):
    """The full-state loop's KL rate and stationary covariances, as the table needs them."""
    Acl = d.A - d.B @ d.K
    Px = stationary_covariance(Acl, d.B @ d.controller_cov @ d.B.T + d.QN)
    return SimpleNamespace(
        kl_rate=d.kl_rate_full_state, state_cov=Px, control_cov=d.K @ Px @ d.K.T + d.controller_cov
    )


def noisy_plant(sys_):
    """The plant with inputs [u; w; e] and outputs [y = C x + e; x]."""
    n, m, p = sys_.nstates, sys_.ninputs, sys_.noutputs
    D = np.zeros((p + n, m + n + p))
    D[:p, m + n :] = np.eye(p)
    return control.ss(
        sys_.A,
        np.hstack([sys_.B, np.eye(n), np.zeros((n, p))]),
        np.vstack([sys_.C, np.eye(n)]),
        D,
        dt=1,
        inputs=[f"u[{j}]" for j in range(m)]
        + [f"w[{i}]" for i in range(n)]
        + [f"e[{k}]" for k in range(p)],
        outputs=[f"y[{k}]" for k in range(p)] + [f"x[{i}]" for i in range(n)],
        name="plant",
    )


def draw_bands(ax, t, samples, groups):
    """Median (bold line) and 5-95 % band (shaded, edged by thin lines) of each group of
    nodes; the groups drawn."""
    for k, (group, (lo, med, hi)) in enumerate(zip(groups, bands(samples, groups), strict=True)):
        ax.fill_between(t, lo, hi, color=f"C{k}", alpha=0.12, linewidth=0)
        ax.plot(t, lo, color=f"C{k}", lw=0.7)
        ax.plot(t, hi, color=f"C{k}", lw=0.7)
        ax.plot(t, med, color=f"C{k}", lw=1.8, label=node_label(group))
    return groups


def save_figure(t, mc, err, out):
    """Top: the states under three controllers; bottom: estimation errors, all over runs."""
    os.makedirs(out, exist_ok=True)
    fig = plt.figure(figsize=(10, 6.8), layout="constrained")  # pyplot: the gallery shows it
    axes = fig.subplots(2, 3, sharex=True)
    panels = (
        (axes[0, 0], "(a) full-state FPD", "full-state FPD", "states"),
        (axes[0, 1], "(b) FPD, Kalman filter", "output-feedback FPD", "states"),
        (axes[0, 2], "(c) python-control LQG", "python-control LQG", "states"),
        (axes[1, 1], "(e) error of the filter", "output-feedback FPD", "error"),
        (axes[1, 2], "(f) of the prediction", "FPD on prediction", "error"),
    )
    legends = []
    for ax, title, key, what in panels:
        groups = draw_bands(ax, t, mc[key][what], mirror_groups(mc[key]["noise_free"]))
        ax.set_title(title)
        if groups not in legends:  # a legend where the drawn groups change
            legends.append(groups)
            ax.legend(fontsize="small")
    axes[0, 0].set_ylabel(r"state $x_k = z_k - z^*$")
    axes[1, 1].set_ylabel(r"estimation error $x - \hat x$")
    ax = axes[1, 0]
    for label, (rms, stationary), color in zip(err, err.values(), ("C0", "C3"), strict=True):
        ax.plot(t, rms, color=color, label=label)
        ax.axhline(stationary, color=color, ls=":", lw=1)
    ax.set(title="(d) rms error over runs", ylabel=r"rms $x - \hat x$ (dotted: stationary)")
    ax.legend(fontsize="small")
    for row in (axes[0], axes[1, 1:]):  # comparable panels share their y-limits
        lo, hi = min(a.get_ylim()[0] for a in row), max(a.get_ylim()[1] for a in row)
        for a in row:
            a.set_ylim(lo, hi)
    for ax in axes.flat:
        ax.axhline(0, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time step k")
    runs = mc["full-state FPD"]["states"].shape[1]
    fig.suptitle(f"Median (bold) and 5-95 % band over {runs} seeded runs", fontsize="medium")
    path = os.path.join(out, "output_feedback.png")
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()

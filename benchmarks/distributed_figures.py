"""Figures of issue 3: D_dist / D_central on 30-node rings, and the fixed point this package's
message passing reaches on the paper's L=5 example (§IV-C data; the paper prints no gains).

Run: ``python benchmarks/distributed_figures.py``. Deterministic (seeded); prints a markdown
table of rounds, convergence, the global spectral radius and the KL rates, then the L=5
fixed-point gains for three seeds of the random external initialisation. All numbers are
this package's computations.
"""

import warnings

import numpy as np

import fpd_control as fpd

L, EPS, SIGMA, GAMMA = 30, 0.33, 1e-3, 0.1


def blocks(size, B=None):
    B = np.ones((size, 1)) if B is None else B
    return [fpd.Subsystem(list(range(k, k + size)), B, GAMMA) for k in range(0, L, size)]


def row(label, A, subs):
    """One table row, with the paper's ideal (external weight 0) and its random start."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        d = fpd.DistributedFPD(A, SIGMA, subs, external_weight=0.0).fit(
            init="random", rng=0, max_iter=30
        )
    if not (d.converged_ and d.stable_):
        return (
            f"| {label} | {d.n_iter_} | {d.converged_} | {d.stable_} | "
            f"{d.spectral_radius():.3g} | — | — | — |"
        )
    D, Dc = d.kl_rate(), d.centralised_design().kl_rate
    return (
        f"| {label} | {d.n_iter_} | True | True | {d.spectral_radius():.4f} | {D:.4f} | "
        f"{Dc:.4f} | {D / Dc:.5f} |"
    )


def main():
    print(
        "| 30-node ring, eps=0.33 | rounds | converged | stable | rho(A_cl) | D_dist "
        "| D_central | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for a in (3.0, 3.9):
        print(row(f"a={a}, blocks of 2, [1,1]'", fpd.cml_jacobian(L, a, EPS), blocks(2)))
    A = fpd.cml_jacobian(L, 3.9, EPS)
    print(row("a=3.9, blocks of 2, [1,0]'", A, blocks(2, np.array([[1.0], [0.0]]))))
    print(row("a=3.9, blocks of 3, [1,1,1]'", A, blocks(3)))

    A5 = fpd.cml_jacobian(5, 3.0, EPS)
    subs = [
        fpd.Subsystem([0, 1, 2], np.ones((3, 1)), GAMMA),
        fpd.Subsystem([2, 3, 4], np.ones((3, 1)), GAMMA),
    ]
    print("\nthe paper's L=5 example (own {0,1,2} and {2,3,4}), init='random' (our fixed point):")
    for seed in range(3):
        d = fpd.DistributedFPD(A5, SIGMA, subs, external_weight=0.0).fit(init="random", rng=seed)
        gains = "; ".join(
            f"C_{i + 1} on W={w.tolist()}: {np.round(-K[0], 6).tolist()}"
            for i, (w, K) in enumerate(zip(d.windows_, d.gains_, strict=True))
        )
        print(
            f"  seed {seed}: {d.n_iter_} rounds, rho {d.spectral_radius():.5f}, {gains}, "
            f"Gamma*_i = {[round(float(G[0, 0]), 7) for G in d.controller_covs_]}"
        )
    print(f"  D_dist / D_central = {d.kl_rate() / d.centralised_design().kl_rate:.5f}")


if __name__ == "__main__":
    main()

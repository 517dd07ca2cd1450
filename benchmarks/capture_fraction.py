"""How often linear FPD feedback captures the chaotic nonlinear lattice, for each capture
threshold (this package's measurement; the paper's examples stay in the non-chaotic regime
a = 3).

Run: ``python benchmarks/capture_fraction.py [--runs N] [--csv PATH]``. All cases at
a = 3.9, eps = 0.33, noise variance 1e-3, always-on feedback designed at the fixed point
``z*``, 100 steps of the nonlinear lattice, seeded (starts: seed 0, noise: seed 1):

- ``DistributedFPD``, 30-node ring, blocks of 2 with one broadcast actuator each, starts drawn
  uniformly within +-0.05 of ``z*``; and the same lattice uncontrolled;
- the global FPD pinning design of the paper's 5-node lattice (pins at nodes 1 and 5,
  ``Gamma = 0.1 I``), starts within +-0.05 of ``z*`` and uniformly in ``[0, 1]``.

A run is *captured* when ``max_j |z_j - z*|`` stays below the threshold over its last 10 of
100 steps (:meth:`fpd_control.LatticeSimulation.captured`). The thresholds: 0.3 (the default
of ``captured`` and of ``python -m fpd_control lattice``), 0.2 and 0.15; the noise band of a
captured 30-node ring is about 0.14 (median of ``max_j``) to 0.19 (worst run).
"""

import argparse
import csv

import numpy as np

import fpd_control as fpd

A_LOG, EPS, NOISE, STEPS = 3.9, 0.33, 1e-3, 100
THRESHOLDS = (0.3, 0.2, 0.15)


def ring_cases(runs, L=30):
    """The distributed design on the 30-node ring, controlled and uncontrolled."""
    A = fpd.cml_jacobian(L, A_LOG, EPS)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, L, 2)]
    dist = fpd.DistributedFPD(A, NOISE, subs).fit()
    lat = fpd.coupled_map_lattice(L, A_LOG, EPS, noise_cov=NOISE, actuators=dist.input_matrix())
    x0 = np.random.default_rng(0).uniform(-0.05, 0.05, (runs, L)).T  # one column per run
    on = fpd.simulate_lattice(lat, dist, x0, STEPS, rng=1, n_runs=runs)
    off = fpd.simulate_lattice(lat, dist, x0, STEPS, rng=1, n_runs=runs, t_on=STEPS)
    name = "DistributedFPD, 30-node ring, blocks of 2"
    return [
        (name, "within 0.05 of z*", on),
        ("uncontrolled, 30-node ring", "within 0.05 of z*", off),
    ]


def pinning_cases(runs, L=5):
    """The global pinning design of the paper's 5-node lattice from near ``z*`` and from
    anywhere in ``[0, 1]``."""
    A = fpd.cml_jacobian(L, A_LOG, EPS)
    B = fpd.pinning_matrix(L, [0, 4])
    design = fpd.fpd_design(A, B, Sigma=NOISE * np.eye(L), Gamma=0.1 * np.eye(2))
    lat = fpd.coupled_map_lattice(L, A_LOG, EPS, noise_cov=NOISE, actuators=B)
    near = np.random.default_rng(0).uniform(-0.05, 0.05, (runs, L)).T
    anywhere = (np.random.default_rng(0).uniform(0, 1, (runs, L)) - lat.fixed_point).T
    name = "global FPD, 5-node lattice, pins 1 and 5"
    return [
        (
            name,
            "within 0.05 of z*",
            fpd.simulate_lattice(lat, design, near, STEPS, rng=1, n_runs=runs),
        ),
        (
            name,
            "uniform in [0, 1]",
            fpd.simulate_lattice(lat, design, anywhere, STEPS, rng=1, n_runs=runs),
        ),
    ]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--csv", help="also write the table to this CSV file (for the docs)")
    args = parser.parse_args(argv)
    header = ["design", "start", "runs"] + [f"captured, threshold {t:g}" for t in THRESHOLDS]
    rows = []
    for name, start, sim in ring_cases(args.runs) + pinning_cases(args.runs):
        rows.append([name, start, str(args.runs)])
        rows[-1] += [f"{sim.captured(tol=t).mean():.3f}" for t in THRESHOLDS]
    widths = [max(len(r[k]) for r in [header, *rows]) for k in range(len(header))]
    for r in [header, *rows]:
        print(
            "  ".join(
                c.ljust(w) if k < 2 else c.rjust(w)
                for k, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    if args.csv:
        with open(args.csv, "w", newline="", encoding="utf-8") as fh:
            print(
                f"# ``python benchmarks/capture_fraction.py --runs {args.runs}``: the fraction of "
                "runs captured (``max_j |z_j - z*|`` below the threshold over the last 10 of "
                f"{STEPS} steps); a = {A_LOG}, eps = {EPS}, noise variance {NOISE:g}, always-on "
                "feedback, seeded.",
                file=fh,
            )
            csv.writer(fh, lineterminator="\n").writerows([header, *rows])


if __name__ == "__main__":
    main()

"""Figure of issue 4: how often DistributedFPD captures the chaotic nonlinear lattice (this
package's measurement; the paper's examples stay in the non-chaotic regime a = 3).

Run: ``python benchmarks/capture_fraction.py [--runs N]``. a = 3.9, L = 30, eps = 0.33, blocks
of 2 with one broadcast actuator each, noise variance 1e-3, always-on feedback, starts drawn
uniformly within +-0.05 of z* (seeded). A run is captured when max |z - z*| stays below the
tolerance over its last 10 of 100 steps.
"""

import argparse

import numpy as np

import fpd_control as fpd

L, A_LOG, EPS, NOISE = 30, 3.9, 0.33, 1e-3


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=500)
    runs = parser.parse_args(argv).runs
    A = fpd.cml_jacobian(L, A_LOG, EPS)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, L, 2)]
    dist = fpd.DistributedFPD(A, NOISE, subs).fit()
    lat = fpd.coupled_map_lattice(L, A_LOG, EPS, noise_cov=NOISE, actuators=dist.input_matrix())
    x0 = np.random.default_rng(0).uniform(-0.05, 0.05, (runs, L)).T  # one column per run
    sim = fpd.simulate_lattice(lat, dist, x0, 100, rng=1, n_runs=runs)
    off = fpd.simulate_lattice(lat, dist, x0, 100, rng=1, n_runs=runs, t_on=100)
    print(f"{'tolerance':>9} {'controlled':>10} {'uncontrolled':>12}   ({runs} runs)")
    for tol in (0.3, 0.2, 0.15):
        print(
            f"{tol:9.2f} {sim.captured(tol=tol).mean():10.3f} {off.captured(tol=tol).mean():12.3f}"
        )


if __name__ == "__main__":
    main()

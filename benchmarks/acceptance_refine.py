"""Acceptance checks of issue 20: the structured fallback, refine() and the lower bound.

Usage::

    python benchmarks/acceptance_refine.py            # (a) the four layouts, (b) the ring of 1000
    python benchmarks/acceptance_refine.py --layouts  # (a) only
    python benchmarks/acceptance_refine.py --ring     # (b) only

(a) With defaults (``fit()``, i.e. ``fallback='structured'``) the four layouts where the
message passing alone ends without a stable loop must end certified stable: the ring of 33
logistic maps (a = 3.9, eps = 0.33) in blocks of 3 with one broadcast actuator; an 8 x 8
periodic grid (a = 3.3) in BFS blocks of 4 from ``fpd.partition``; an 8 x 8 non-periodic grid
(a = 3.6, eps = 0.4) in 2 x 2 tiles; a ring of 40 (a = 3.6; at 3.9 a local model is not
stabilisable in round 1) with blocks of 4 nodes at stride 2 (every node owned by two
subsystems). Printed: the message passing alone
(``fit(fallback=None)``: stable?, rho), then the default fit: ``stable_``, the certificate,
rho, D / D_central, D / lower bound, seconds, ``method_used_``.

(b) The heterogeneous ring of 1000 (a uniform in [3.6, 4.0], ``default_rng(3)``, eps 0.33,
blocks of 2, halo 1): ``refine()`` must bring D / D_central to <= 1.003 and stay above
``lower_bound()``.

Runs with ``OPENBLAS_NUM_THREADS=1``; the header gives the date and the machine.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import coupled_map_network, grid_graph  # noqa: E402


def ring(L, a, eps=0.33):
    """The linearised ring: alpha ((1 - 2 eps) I + eps (S + S')), alpha = 2 - a."""
    S = scipy.sparse.eye(L, k=1) + scipy.sparse.eye(L, k=1 - L)
    return ((2 - a) * ((1 - 2 * eps) * scipy.sparse.eye(L) + eps * (S + S.T))).tocsr()


def strided(L, size, stride, Gamma=0.1):
    """Subsystems of ``size`` consecutive ring nodes starting every ``stride`` nodes."""
    return [
        fpd.Subsystem([(k + j) % L for j in range(size)], np.ones((size, 1)), Gamma)
        for k in range(0, L, stride)
    ]


def tiles(side):
    """Labels of the 2 x 2 tiles of a side x side grid."""
    r, c = np.divmod(np.arange(side * side), side)
    return (r // 2) * (side // 2) + c // 2


def layouts():
    """name -> a function making the unfitted design."""
    g8 = coupled_map_network(grid_graph(8, 8), 3.3)
    g8np = coupled_map_network(grid_graph(8, 8, periodic=False), 3.6, 0.4)
    return {
        "ring 33, a 3.9, blocks of 3": lambda: fpd.DistributedFPD(
            ring(33, 3.9), 1e-3, strided(33, 3, 3)
        ),
        "grid 8x8 periodic, a 3.3, BFS blocks of 4": lambda: fpd.DistributedFPD.from_partition(
            g8, 1e-3, fpd.partition(g8, block_size=4), Gamma=0.1
        ),
        "grid 8x8 open, a 3.6, eps 0.4, 2x2 tiles": lambda: fpd.DistributedFPD.from_partition(
            g8np, 1e-3, tiles(8), Gamma=0.1
        ),
        "ring 40, a 3.6, blocks of 4 at stride 2": lambda: fpd.DistributedFPD(
            ring(40, 3.6), 1e-3, strided(40, 4, 2)
        ),
    }


def run_layouts():
    print(
        "| layout | MP alone: stable, rho | stable_ | proved | rho | D/D_central "
        "| D/LB | time [s] | method_used_ |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    failures = []
    for name, make in layouts().items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fpd.FPDWarning)
            mp = make().fit(fallback=None)
        t0 = time.perf_counter()
        d = make().fit()
        secs = time.perf_counter() - t0
        central = d.centralised_design().kl_rate
        D = d.kl_rate() if d.stable_ else float("inf")
        lb = d.lower_bound()
        print(
            f"| {name} | {mp.stable_}, {mp.spectral_radius():.4f} | {d.stable_} "
            f"| {d.certificate_.proved} | {d.spectral_radius():.4f} | {D / central:.5f} "
            f"| {D / lb:.5f} | {secs:.2f} | {d.method_used_} |"
        )
        if not (d.stable_ and d.certificate_.proved):
            failures.append(name)
    print("no local controller found:", ", ".join(failures) if failures else "none")
    return not failures


def run_ring(n=1000, seed=3):
    a = np.random.default_rng(seed).uniform(3.6, 4.0, n)
    A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
    t0 = time.perf_counter()
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1).fit()
    t_fit = time.perf_counter() - t0
    mp, method = d.kl_rate(), d.method_used_
    t0 = time.perf_counter()
    lb = d.lower_bound()
    t_lb = time.perf_counter() - t0
    central = d.centralised_design().kl_rate
    t0 = time.perf_counter()
    d.refine()
    t_ref = time.perf_counter() - t0
    r = d.refinement_
    ratio = r.kl_after / central
    print(f"heterogeneous ring of {n} (seed {seed}), blocks of 2, halo 1:")
    print(f"  message passing  D/D_central = {mp / central:.5f}  (fit {t_fit:.1f} s, {method})")
    print(
        f"  refined          D/D_central = {ratio:.5f}  ({t_ref:.1f} s, {r.n_iter} steps, "
        f"{r.solves} solves, {r.message})"
    )
    print(f"  lower bound     LB/D_central = {lb / central:.5f}  ({t_lb:.2f} s)")
    print(
        f"  optimality gap D/LB - 1 = {d.optimality_gap_:.2e}; stable_ {d.stable_}, "
        f"proved {d.certificate_.proved}"
    )
    hist = d.history_["refine_kl_rate"]
    ok = ratio <= 1.003 and lb <= r.kl_after - r.error and np.all(hist >= lb) and d.stable_
    print("  PASS" if ok else "  FAIL")
    return ok


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", action="store_true", help="(a) only")
    parser.add_argument("--ring", action="store_true", help="(b) only")
    args = parser.parse_args()
    both = not (args.layouts or args.ring)
    print(
        f"# acceptance of issue 20, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
        f"{platform.node()} ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores), fpd_control {fpd.__version__}"
    )
    ok = True
    if both or args.layouts:
        ok &= run_layouts()
    if both or args.ring:
        ok &= run_ring()
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()

"""Benchmark: distributed FPD (message passing) vs the centralised design (control.dlqr).

Usage::

    python benchmarks/bench_distributed.py            # n = 100..800 compared, 1e4 and 1e5 alone
    python benchmarks/bench_distributed.py --quick    # smoke run: n = 100, 200 and 1e4

Network: the linearised chaotic coupled map lattice (ring) ``A = alpha ((1-2eps) I +
eps (S + S'))``, ``alpha = 2 - a``, ``a = 3.9``, ``eps = 0.33`` (built here as a sparse matrix),
split into blocks of 2 nodes with one broadcast actuator each (``B_i = [1, 1]'``),
``Gamma_i = 0.1``, ``Sigma = 1e-3 I``, halo 1, ``init='random'`` (seed 0), ``tol = 1e-8``.

- ``distributed``: ``DistributedFPD(A, Sigma, subsystems).fit(...)`` (every round: the local
  DAREs, batched when >= 50 share a window size, and the message exchange), the constructor
  (windows, index arrays) included. The per-round global spectral radius of ``history_``
  (dense, ``n <= HISTORY_RHO_MAX_N``) is switched off for the timing, but ``fit`` always
  computes the final one (dense eigenvalues up to ``DENSE_EIG_MAX_N`` = 2000 nodes, ARPACK
  above), so the distributed time includes that stability check; ``spectral_radius()``
  returns it.
- ``dlqr``: ``control.dlqr(A, B, inv(Sigma), inv(Gamma))`` with the same actuators (stacked
  ``B_i``), dense, inverses precomputed: the centralised O(n³) design.

Compared sizes run interleaved (distributed, dlqr, distributed, dlqr, ...); the table shows the
median time of each and the median of the per-repeat ratios dlqr / distributed. The large
sizes run the distributed design alone and report the rounds, the time per round and the
spectral radius of the global loop (ARPACK, timed separately).

BLAS threads are pinned to 1 (``OPENBLAS_NUM_THREADS=1`` etc.) unless already set.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control import distributed  # noqa: E402

A_LOGISTIC, EPS, BLOCK, SIGMA, GAMMA = 3.9, 0.33, 2, 1e-3, 0.1
COMPARED = (100, 200, 400, 800)
ALONE = (10_000, 100_000)


def ring_jacobian(n, a=A_LOGISTIC, eps=EPS):
    """Sparse ``alpha ((1 - 2 eps) I + eps (S + S'))`` with ``S`` the cyclic shift."""
    S = scipy.sparse.eye(n, k=1) + scipy.sparse.eye(n, k=1 - n)
    return ((2.0 - a) * ((1 - 2 * eps) * scipy.sparse.eye(n) + eps * (S + S.T))).tocsr()


def subsystems(n):
    return [fpd.Subsystem(own=[k, k + 1], B=np.ones((BLOCK, 1)), Gamma=GAMMA)
            for k in range(0, n, BLOCK)]


def time_distributed(A, subs):
    start = time.perf_counter()
    dist = fpd.DistributedFPD(A, SIGMA, subs).fit(init="random", rng=0)
    return time.perf_counter() - start, dist


def time_dlqr(A_dense, B, Q, R):
    start = time.perf_counter()
    _, _, E = control.dlqr(A_dense, B, Q, R)
    return time.perf_counter() - start, float(np.max(np.abs(E)))


def compared(sizes, repeats):
    print(f"{'n':>6} {'subsys':>6} {'rounds':>6} {'distributed [s]':>15} {'dlqr [s]':>10} "
          f"{'dlqr/distributed':>16} {'rho_dist':>8} {'rho_dlqr':>8}")
    for n in sizes:
        A, subs = ring_jacobian(n), subsystems(n)
        A_dense = A.toarray()
        B = np.zeros((n, n // BLOCK))
        B[np.arange(n), np.arange(n) // BLOCK] = 1.0          # the stacked B_i
        Q, R = np.eye(n) / SIGMA, np.eye(n // BLOCK) / GAMMA
        t_d, t_c, ratios = [], [], []
        reps = repeats if n < 800 else max(1, repeats - 1)
        for _ in range(reps):                                 # interleaved A B A B ...
            td, dist = time_distributed(A, subs)
            tc, rho_c = time_dlqr(A_dense, B, Q, R)
            t_d.append(td)
            t_c.append(tc)
            ratios.append(tc / td)
        print(f"{n:6d} {len(subs):6d} {dist.n_iter_:6d} {statistics.median(t_d):15.4f} "
              f"{statistics.median(t_c):10.4f} {statistics.median(ratios):16.1f} "
              f"{dist.spectral_radius():8.4f} {rho_c:8.4f}", flush=True)


def alone(sizes):
    print(f"\n{'n':>7} {'subsys':>6} {'rounds':>6} {'converged':>9} {'fit [s]':>8} "
          f"{'per round [s]':>13} {'rho (ARPACK, in fit)':>20}")
    for n in sizes:
        A, subs = ring_jacobian(n), subsystems(n)
        td, dist = time_distributed(A, subs)
        rho = dist.spectral_radius()
        print(f"{n:7d} {len(subs):6d} {dist.n_iter_:6d} {str(dist.converged_):>9} {td:8.2f} "
              f"{np.median(dist.history_['time']):13.3f} {rho:20.4f}",
              flush=True)


def main(argv=None):
    distributed.HISTORY_RHO_MAX_N = 0          # time the design, not the diagnostics
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small smoke run")
    parser.add_argument("--repeats", type=int, default=3, help="repeats per size (default 3)")
    args = parser.parse_args(argv)
    print(f"ring a={A_LOGISTIC}, eps={EPS}, blocks of {BLOCK} with one broadcast actuator, "
          f"Sigma={SIGMA} I, Gamma_i={GAMMA}, halo 1, init='random'")
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}\n")
    compared((100, 200) if args.quick else COMPARED, 1 if args.quick else args.repeats)
    alone((10_000,) if args.quick else ALONE)
    return 0


if __name__ == "__main__":
    sys.exit(main())

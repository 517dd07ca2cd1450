"""Benchmark: refine() with sparse solves on large heterogeneous rings and 2-D lattices.

Usage::

    python benchmarks/scale_refine.py 10000            # one network size (ring)
    python benchmarks/scale_refine.py 100000 --lattice # the periodic 2-D lattice instead

The heterogeneous ring (``a`` uniform in [3.6, 4.0], ``default_rng(3)``, eps 0.33, blocks of
2, halo 1) or the periodic ``side x side`` lattice (a = 3.3, BFS blocks of 4) is fitted with
``fit()``, then ``refine()`` (defaults: ``solves='auto'``, sparse above 400 nodes) is timed.
Printed: the fit's and refine's seconds, refine's steps and evaluations, why it stopped, the
KL rate before and after (and its error bound), the pattern radius of the last evaluation
and the peak RSS. Runs with ``OPENBLAS_NUM_THREADS=1``; the first line gives the date and the
machine.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import coupled_map_network, grid_graph  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from csv_rows import append_row  # noqa: E402

HEADER = ("network", "n", "fit [s]", "rounds", "refine [s]", "solves", "steps", "evaluations",
          "stopped", "D before", "D after", "error bound", "relative decrease",
          "stable", "peak RSS [GB]")  # fmt: skip


def network(n, lattice):
    if lattice:
        side = int(round(np.sqrt(n)))
        A = coupled_map_network(grid_graph(side, side), 3.3)
        return fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(A, block_size=4), Gamma=0.1)
    a = np.random.default_rng(3).uniform(3.6, 4.0, n)
    A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
    return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("n", type=int)
    parser.add_argument("--lattice", action="store_true")
    parser.add_argument("--max-iter", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--csv", type=pathlib.Path, help="append the row to this CSV")
    args = parser.parse_args()
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"# {stamp}, {platform.node()}, {os.cpu_count()} cores "
        f"({platform.processor() or platform.machine()}), fpd_control {fpd.__version__}"
    )
    t0 = time.perf_counter()
    d = network(args.n, args.lattice).fit(fallback=None)
    t_fit = time.perf_counter() - t0
    print(f"n = {d.n}: fit {t_fit:.1f} s, {d.n_iter_} rounds, stable_ {d.stable_}", flush=True)
    t0 = time.perf_counter()
    d.refine(max_iter=args.max_iter, timeout=args.timeout)
    t_ref = time.perf_counter() - t0
    r = d.refinement_
    drop = (r.kl_before - r.kl_after) / r.kl_before
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(
        f"refine {t_ref:.1f} s ({r.solves} solves): {r.n_iter} steps, {r.n_evaluations} "
        f"evaluations, {r.message}; D {r.kl_before:.10g} -> {r.kl_after:.10g} "
        f"(error <= {r.error:.2g}, relative decrease {drop:.3g}); "
        f"stable_ {d.stable_}; peak RSS {rss:.2f} GB"
    )
    if args.csv:
        note = "``python benchmarks/scale_refine.py N [--lattice] --csv FILE``, one row per run"
        row = ("lattice" if args.lattice else "ring", d.n, f"{t_fit:.1f}", d.n_iter_,
               f"{t_ref:.1f}", r.solves, r.n_iter, r.n_evaluations, r.message,
               f"{r.kl_before:.10g}", f"{r.kl_after:.10g}", f"{r.error:.2g}", f"{drop:.3g}",
               d.stable_, f"{rss:.2f}")  # fmt: skip
        append_row(args.csv, note, HEADER, row)


if __name__ == "__main__":
    main()

"""Benchmark: ``kl_rate()`` of a fitted 2-D grid or random geometric graph against its fit.

Usage::

    python benchmarks/bench_kl_scale.py grid 100000       # one row, in this process
    python benchmarks/bench_kl_scale.py geometric 10000

The network is the coupled map network of a periodic 2-D lattice
(:func:`fpd_control.lattice.networks.grid_graph`, side ``round(sqrt(n))``) or a random
geometric graph (mean degree 6, seed 0), ``a = 3.8``, ``eps = 0.4``, split by
``fpd.partition(adj, block_size=4)`` (BFS blocks of 4), one actuator per node,
``Sigma = 1e-3``, ``Gamma = 1e-3``, the defaults of ``fit()`` and ``kl_rate()``
(``tol = 1e-10``). Prints the build, fit and KL times (the KL rate in the same process,
right after the fit, so both see the same machine load), their ratio and the peak resident
memory of the process. BLAS threads are pinned to 1 unless already set.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import pathlib  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import networks  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from csv_rows import append_row  # noqa: E402

HEADER = ("network", "n", "build [s]", "rounds", "fit [s]", "kl_rate", "KL [s]", "KL / fit",
          "peak RSS [GB]")  # fmt: skip


def adjacency(net, n):
    """The graph of a benchmark network of about ``n`` nodes."""
    if net == "grid":
        side = int(round(n**0.5))
        return networks.grid_graph(side, side)
    return networks.random_geometric_graph(n, 6, rng=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("net", choices=("grid", "geometric"))
    parser.add_argument("n", type=int)
    parser.add_argument("--csv", type=pathlib.Path, help="append the row to this CSV")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    adj = adjacency(args.net, args.n)
    A = networks.coupled_map_network(adj, 3.8, 0.4)
    labels = fpd.partition(adj, block_size=4)
    dist = fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist.fit()
    t_fit = time.perf_counter() - t0
    t0 = time.perf_counter()
    kl = dist.kl_rate()
    t_kl = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(
        f"{args.net} n={dist.n} build {t_build:.1f} s  fit {t_fit:.1f} s "
        f"({dist.n_iter_} rounds)  kl_rate {kl:.12g} in {t_kl:.1f} s  "
        f"kl/fit {t_kl / t_fit:.2f}  peak RSS {peak:.2f} GB"
    )
    if args.csv:
        note = "``python benchmarks/bench_kl_scale.py NET N --csv FILE``, one row per run"
        row = (args.net, dist.n, f"{t_build:.1f}", dist.n_iter_, f"{t_fit:.1f}", f"{kl:.12g}",
               f"{t_kl:.1f}", f"{t_kl / t_fit:.2f}", f"{peak:.2f}")  # fmt: skip
        append_row(args.csv, note, HEADER, row)


if __name__ == "__main__":
    main()

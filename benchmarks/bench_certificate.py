"""Benchmark: the stability verdict of a distributed fit against the fit's own rounds.

Usage::

    python benchmarks/bench_certificate.py           # the table (about 10 minutes on 2 cores)
    python benchmarks/bench_certificate.py --quick   # smoke run: two small grids

Every row is a network near the edge of stability, fitted with the defaults of
``DistributedFPD.from_partition(A, 1e-3, fpd.partition(A, block_size=3), Gamma=0.1)`` (one
broadcast actuator per block of three nodes), on the coupled logistic map
``fpd.lattice.coupled_map_network(adjacency, a)``:

- ``grid``: periodic 2-D lattices of ``side x side`` nodes, ``a = 3.15`` (``rho(A_cl)`` about
  0.986: the power bound needs ``A_cl^32``, which fills in);
- ``ieee118`` and ``pegase2869``: the bus-branch graphs of pandapower's bundled IEEE 118-bus
  and PEGASE 2869-bus cases (lines and transformers as undirected edges, the largest
  connected component), ``a = 3.15``. They need the ``bench`` extra (``pandapower``); without
  it those rows say so.

Columns: ``rounds [s]`` (the message-passing rounds, ``sum(history_['time'])``),
``verdict [s]`` (``certificate_.seconds``: what the fit spent deciding ``stable_``), their
ratio (the verdict's budget is ``max(rounds, 1 s)``), how the verdict was reached
(``certificate_.verdict`` and ``.method``), ``rho`` (ARPACK's estimate) and ``upper`` (the
proved bound, if any), and ``certify [s]``: the time of the explicit rigorous certificate
``dist.certify(timeout=600)`` where the verdict is not already a proof (``=`` where it is).
``spectral_radius() [s]`` after the fit checks that the verdict is cached.

Each row runs in a fresh process (``--case``) with ``OPENBLAS_NUM_THREADS=1``; the header
gives the date and the machine. The rows also go to ``docs/_static/bench_certificate.csv``
(``--csv``): a ``#`` note with the date and the machine, the header, the rows.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import networks  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from csv_rows import write_table  # noqa: E402

A_EDGE = 3.15
CSV_PATH = (
    pathlib.Path(__file__).resolve().parents[1] / "docs" / "_static" / "bench_certificate.csv"
)
CASES = [("grid", 1024), ("grid", 10000), ("grid", 100489), ("ieee118", 0), ("pegase2869", 0)]
QUICK = [("grid", 1024), ("grid", 2916)]


def power_grid(case):
    """The bus graph of a pandapower case (largest component), as a CSR adjacency."""
    import pandapower.networks as pn  # the `bench` extra

    net = {"ieee118": pn.case118, "pegase2869": pn.case2869pegase}[case]()
    index = {bus: k for k, bus in enumerate(net.bus.index)}
    pairs = [(net.line.from_bus, net.line.to_bus), (net.trafo.hv_bus, net.trafo.lv_bus)]
    rows = np.concatenate([[index[b] for b in f] for f, _ in pairs])
    cols = np.concatenate([[index[b] for b in t] for _, t in pairs])
    n = len(index)
    adj = scipy.sparse.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(float)
    adj.setdiag(0)
    adj.eliminate_zeros()
    _, labels = scipy.sparse.csgraph.connected_components(adj, directed=False)
    keep = np.flatnonzero(labels == np.argmax(np.bincount(labels)))
    return adj[keep][:, keep].tocsr()


def network(kind, n):
    if kind == "grid":
        side = int(round(np.sqrt(n)))
        return networks.grid_graph(side, side)
    return power_grid(kind)


def run_case(kind, n):
    """One row, measured in this process (the table runs each in a fresh one)."""
    A = networks.coupled_map_network(network(kind, n), A_EDGE)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(A, block_size=3), Gamma=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        start = time.perf_counter()
        d.fit(track_radius=0)
        fit = time.perf_counter() - start
    cert = d.certificate_
    rounds = float(np.sum(d.history_["time"]))
    start = time.perf_counter()
    d.spectral_radius()
    cached = time.perf_counter() - start
    row = dict(
        kind=kind,
        n=d.n,
        rounds_n=d.n_iter_,
        fit=fit,
        rounds=rounds,
        verdict=cert.seconds,
        how=f"{cert.verdict} by {cert.method}",
        rho=cert.radius,
        upper=cert.upper,
        cached=cached,
        certify=None,
    )
    if not cert.proved and cert.stable:
        start = time.perf_counter()
        proof = d.certify(timeout=600)
        row["certify"] = time.perf_counter() - start
        row["certify_how"] = f"{proof.verdict} by {proof.method}"
        row["upper"] = proof.upper
    row["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return row


def line(r):
    if "error" in r:
        return f"{r['kind']:>10} {r['n']:>7}  {r['error']}"
    ratio = r["verdict"] / max(r["rounds"], 1.0)
    certify = "=" if r["certify"] is None else f"{r['certify']:.2f}"
    return (
        f"{r['kind']:>10} {r['n']:>7} {r['rounds_n']:>6} {r['rounds']:10.2f} "
        f"{r['verdict']:11.2f} {ratio:7.2f} {r['rho']:8.5f} {r['upper']:8.5f} "
        f"{certify:>11} {r['cached']:8.4f} {r['peak_rss_gb']:6.2f}  {r['how']}"
        + (f"; certify: {r['certify_how']}" if r.get("certify_how") else "")
    )


CSV_HEADER = (
    "network", "n", "rounds", "rounds [s]", "verdict [s]", "ratio", "rho", "upper",
    "certify [s]", "spectral_radius() [s]", "peak RSS [GB]", "how the verdict was reached",
)  # fmt: skip


def cells(r):
    """The CSV cells of a row (:data:`CSV_HEADER`)."""
    if "error" in r:
        return [r["kind"], str(r["n"])] + [""] * (len(CSV_HEADER) - 3) + [r["error"]]
    ratio = r["verdict"] / max(r["rounds"], 1.0)
    how = r["how"] + (f"; certify: {r['certify_how']}" if r.get("certify_how") else "")
    return [
        r["kind"], str(r["n"]), str(r["rounds_n"]), f"{r['rounds']:.2f}", f"{r['verdict']:.2f}",
        f"{ratio:.2f}", f"{r['rho']:.5f}", f"{r['upper']:.5f}",
        "=" if r["certify"] is None else f"{r['certify']:.2f}", f"{r['cached']:.4f}",
        f"{r['peak_rss_gb']:.2f}", how,
    ]  # fmt: skip


HEAD = (
    f"{'network':>10} {'n':>7} {'rounds':>6} {'rounds [s]':>10} {'verdict [s]':>11} "
    f"{'ratio':>7} {'rho':>8} {'upper':>8} {'certify [s]':>11} {'cached':>8} "
    f"{'RSS GB':>6}  how the verdict was reached"
)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--case", nargs=2, metavar=("KIND", "N"))
    parser.add_argument("--csv", type=pathlib.Path, default=CSV_PATH, help="CSV output")
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]))))
        return 0
    import control

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cpu = platform.processor() or platform.machine()
    machine = (
        f"{stamp}, {os.cpu_count()} cores ({cpu}), "
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}, control "
        f"{control.__version__}, numpy {np.__version__}, scipy {scipy.__version__}"
    )
    print(f"python benchmarks/bench_certificate.py   # {machine}")
    print(
        "ratio = verdict / max(rounds, 1 s): the verdict's budget; certify = the explicit "
        "rigorous certificate where the verdict is an estimate"
    )
    print(HEAD)
    print("-" * len(HEAD))
    rows = []
    for kind, n in QUICK if args.quick else CASES:
        cmd = [sys.executable, __file__, "--case", kind, str(n)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if proc.returncode:
            tail = (proc.stderr.strip().splitlines() or ["failed"])[-1]
            row = dict(kind=kind, n=n, error=tail)
        else:
            row = json.loads(proc.stdout.strip().splitlines()[-1])
        print(line(row), flush=True)
        rows.append(cells(row))
    note = (
        f"``python benchmarks/bench_certificate.py{' --quick' if args.quick else ''}``, "
        f"{machine}. ratio = verdict / max(rounds, 1 s), the verdict's budget; certify: "
        f"the explicit rigorous certificate where the verdict is an estimate (``=``: the "
        f"verdict is already a proof)."
    )
    write_table(args.csv, note, CSV_HEADER, rows)
    print(f"CSV: {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

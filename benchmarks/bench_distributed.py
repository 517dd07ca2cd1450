"""Benchmark: distributed FPD on large sparse networks, against the centralised design.

Usage::

    python benchmarks/bench_distributed.py            # the full tables (about 15-25 minutes)
    python benchmarks/bench_distributed.py --quick    # smoke run: 400 nodes, n = 100, 200

Networks (the defaults of ``DistributedFPD`` throughout: ``fit()`` with no arguments):

- ``ring``: the linearised chaotic coupled map lattice ``fpd.cml_jacobian(n, 3.9, 0.33)``,
  blocks of 2 nodes with one broadcast actuator ``[1, 1]'`` each, ``Gamma_i = 0.1``;
- ``het-ring``: the same with ``a_j ~ U[3.6, 4]`` (seed 0), linearised at its own fixed point;
- ``grid``: a periodic 2-D lattice of logistic maps (4 neighbours, ``eps = 0.4``, ``a = 3.9``),
  blocks of 2 x 2 nodes with one actuator per node, ``Gamma_i = 1e-3 I``;
- ``geometric``: a random geometric graph (mean degree 6, seed 0), ``scale-free``: a
  Barabasi-Albert graph (``m = 2``, seed 0, hubs of degree ~ sqrt(n)), both with the same node
  dynamics, split by ``fpd.partition(block_size=4)``, one actuator per node, ``Gamma = 1e-3``.
  The scale-free graph runs at 10^3 and 10^4 nodes only: a block holding a hub of degree ``d``
  has a window of about ``d`` nodes and a dense local DARE of ``O(d^3)`` per round; at 10^5
  nodes 18 windows exceed 256 nodes, the largest 2173, and a fit takes hours.

``Sigma = 1e-3`` everywhere. Every case runs in a fresh process (``--case``), which reports its
own peak resident memory. Columns: ``build`` (network, partition and
``DistributedFPD.from_partition``), ``rounds``, ``fit`` (all rounds, the final stability
certificate included), ``per round``, ``peak RSS``, ``rho`` (the spectral radius of the true
global loop: dense eigenvalues up to 2000 nodes, else the rigorous upper bound of the
certificate, marked ``<=``), ``KL`` (``dist.kl_rate()`` by the sparse series), ``KL time``,
``D_dist / D_central`` (centralised design with the same actuators: dense up to 1500 nodes,
the exact circulant design for the homogeneous ring at any size; ``-`` where neither exists)
and ``rho_central``.

A second table runs ``control.dlqr`` (the centralised design, dense, ``inv(Sigma)``,
``inv(Gamma)`` precomputed) on the ring at n = 100-800 interleaved with the distributed design
(median of the per-repeat ratios), the anchor of the scaling. A third prints
``D_dist / D_central`` against ``external_weight`` and ``halo``, and a fourth the time of
construction + fit for every accepted form of ``Sigma`` (scalar, per node, sparse diagonal,
sparse block diagonal) at 10^5 nodes.

BLAS threads are pinned to 1 (``OPENBLAS_NUM_THREADS=1`` etc.) unless already set.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control import networks  # noqa: E402

SIGMA = 1e-3
NETWORKS = ("ring", "het-ring", "grid", "geometric", "scale-free")
SIZES = {
    "ring": (10**3, 10**4, 10**5, 10**6),
    "het-ring": (10**3, 10**4, 10**5, 10**6),
    "grid": (10**3, 10**4, 10**5),
    "geometric": (10**3, 10**4, 10**5),
    "scale-free": (10**3, 10**4),
}  # 10**5: hub windows of ~2000 nodes (see below)
QUICK_SIZES = (400,)


def build(net, n, external_weight=None, halo=1):
    """``(DistributedFPD, description)`` of a benchmark network of about ``n`` nodes."""
    kw = {} if external_weight is None else {"external_weight": external_weight}
    if net in ("ring", "het-ring"):
        a = 3.9 if net == "ring" else np.random.default_rng(0).uniform(3.6, 4.0, n)
        A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
        return fpd.DistributedFPD.from_partition(
            A, SIGMA, np.arange(n) // 2, B="broadcast", Gamma=0.1, halo=halo, **kw
        )
    if net == "grid":
        side = int(round(np.sqrt(n) / 2)) * 2
        A = networks.coupled_map_network(networks.grid_graph(side, side), 3.9, 0.4)
        idx = np.arange(side * side).reshape(side, side)
        labels = (((idx // side) // 2) * (side // 2) + (idx % side) // 2).ravel()
        return fpd.DistributedFPD.from_partition(
            A, SIGMA, labels, B="node", Gamma=1e-3, halo=halo, **kw
        )
    adj = (
        networks.random_geometric_graph(n, 6, rng=0)
        if net == "geometric"
        else networks.scale_free_graph(n, 2, rng=0)
    )
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    return fpd.DistributedFPD.from_partition(
        A, SIGMA, fpd.partition(adj, block_size=4), B="node", Gamma=1e-3, halo=halo, **kw
    )


def run_case(net, n):
    """One row, measured in this process (run in a fresh one by the table)."""
    t0 = time.perf_counter()
    d = build(net, n)
    t_build = time.perf_counter() - t0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", fpd.FPDWarning)
        t0 = time.perf_counter()
        d.fit()
        t_fit = time.perf_counter() - t0
    cert = d.certificate_
    row = dict(
        net=net,
        n=d.n,
        subsystems=len(d.subsystems),
        build=t_build,
        rounds=d.n_iter_,
        fit=t_fit,
        per_round=float(np.median(d.history_["time"])),
        converged=d.converged_,
        stable=d.stable_,
        rho=cert.radius if np.isfinite(cert.radius) else cert.upper,
        rho_is_bound=not np.isfinite(cert.radius),
        warnings=sorted({w.category.__name__ for w in caught}),
    )
    t0 = time.perf_counter()
    row["kl"] = d.kl_rate()
    row["kl_time"] = time.perf_counter() - t0
    row["ratio"] = row["rho_central"] = None
    try:
        t0 = time.perf_counter()
        central = d.centralised_design()
        row["central_time"] = time.perf_counter() - t0
        row["ratio"] = row["kl"] / central.kl_rate
        E = central.E
        row["rho_central"] = float(np.max(np.abs(E)))
    except fpd.FPDError as exc:
        row["central_note"] = type(exc).__name__
    row["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return row


def table(rows):
    head = (
        f"{'network':>10} {'n':>8} {'build [s]':>9} {'rounds':>6} {'fit [s]':>8} "
        f"{'per round':>9} {'RSS [GB]':>8} {'rho':>9} {'KL':>11} {'KL [s]':>7} "
        f"{'Dd/Dc':>8} {'rho_c':>6}  notes"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['net']:>10} {r['n']:>8}  {r['error']}")
            continue
        rho = ("<=" if r["rho_is_bound"] else "  ") + f"{r['rho']:.4f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.5f}"
        rho_c = "-" if r["rho_central"] is None else f"{r['rho_central']:.3f}"
        notes = [] if r["converged"] else ["not converged"]
        notes += [] if r["stable"] else ["NOT STABLE"]
        notes += r["warnings"]
        lines.append(
            f"{r['net']:>10} {r['n']:>8} {r['build']:9.2f} {r['rounds']:>6} "
            f"{r['fit']:8.2f} {r['per_round']:9.3f} {r['peak_rss_gb']:8.2f} {rho:>9} "
            f"{r['kl']:11.5g} {r['kl_time']:7.2f} {ratio:>8} {rho_c:>6}  "
            f"{', '.join(notes)}"
        )
    return "\n".join(lines)


def scale_table(sizes_of, nets):
    rows = []
    for net in nets:
        for n in sizes_of(net):
            cmd = [sys.executable, __file__, "--case", net, "--n", str(n)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
            if proc.returncode:
                rows.append(dict(net=net, n=n, error=proc.stderr.strip().splitlines()[-1]))
            else:
                rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    return rows


def anchor(sizes, repeats):
    """control.dlqr (centralised) against the distributed design on the ring, interleaved."""
    print(
        f"\n{'n':>6} {'dist [s]':>9} {'dlqr [s]':>9} {'dlqr/dist':>10} {'rho_dist':>8} "
        f"{'rho_dlqr':>8}"
    )
    for n in sizes:
        A = fpd.cml_jacobian(n, 3.9, 0.33, sparse=True)
        A_dense = A.toarray()
        Bg = np.zeros((n, n // 2))
        Bg[np.arange(n), np.arange(n) // 2] = 1.0
        Q, R = np.eye(n) / SIGMA, np.eye(n // 2) / 0.1
        t_d, t_c, ratios = [], [], []
        for _ in range(repeats):
            start = time.perf_counter()
            d = fpd.DistributedFPD.from_partition(A, SIGMA, np.arange(n) // 2, Gamma=0.1).fit()
            t_d.append(time.perf_counter() - start)
            start = time.perf_counter()
            _, _, E = control.dlqr(A_dense, Bg, Q, R)
            t_c.append(time.perf_counter() - start)
            ratios.append(t_c[-1] / t_d[-1])
        print(
            f"{n:6d} {statistics.median(t_d):9.4f} {statistics.median(t_c):9.4f} "
            f"{statistics.median(ratios):10.1f} {d.spectral_radius():8.4f} "
            f"{np.max(np.abs(E)):8.4f}",
            flush=True,
        )


def sigma_forms_table(n, repeats):
    """Construction + fit of the heterogeneous ring with every accepted form of ``Sigma``,
    interleaved; medians and the median ratio to the scalar form."""
    import scipy.sparse

    a = np.random.default_rng(0).uniform(3.6, 4.0, n)
    A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
    block = scipy.sparse.block_diag([np.array([[1.0, 0.2], [0.2, 1.0]]) * SIGMA] * (n // 2))
    forms = {
        "scalar": SIGMA,
        "per node (n,)": np.full(n, SIGMA),
        "sparse diagonal": scipy.sparse.identity(n, format="csr") * SIGMA,
        "sparse 2x2 blocks": block.tocsr(),
    }
    times = {k: [] for k in forms}
    for _ in range(repeats):
        for name, Sig in forms.items():
            start = time.perf_counter()
            fpd.DistributedFPD.from_partition(A, Sig, np.arange(n) // 2, Gamma=0.1).fit()
            times[name].append(time.perf_counter() - start)
    print(f"\nSigma forms, heterogeneous ring n = {n}: construction + fit, median of {repeats}")
    print(f"{'Sigma':>18} {'time [s]':>9} {'/ scalar':>9}")
    for name, t in times.items():
        ratio = statistics.median(np.array(t) / np.array(times["scalar"]))
        print(f"{name:>18} {statistics.median(t):9.3f} {ratio:9.3f}", flush=True)


def weights_table(quick):
    """D_dist / D_central against external_weight and halo (the cooperative ideal)."""
    ws = (0.0, 0.25, 0.5, 1.0)
    print(f"\n{'network':>10} {'n':>5} {'halo':>4} " + " ".join(f"{'w=' + str(w):>16}" for w in ws))
    cases = [("ring", 30, h) for h in (1, 2, 3)]
    if not quick:
        cases += [("het-ring", 400, 1)]
        cases += [("grid", 400, 1), ("geometric", 500, 1), ("scale-free", 500, 1)]
    for net, n, halo in cases:
        cells = []
        for w in ws:
            d = build(net, n, external_weight=w, halo=halo)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", fpd.FPDWarning)
                d.fit()
            ratio = d.kl_rate() / d.centralised_design().kl_rate if d.stable_ else np.inf
            cells.append(f"{ratio:.5f} ({d.n_iter_:2d} it)")
        print(f"{net:>10} {d.n:>5} {halo:>4} " + " ".join(f"{c:>16}" for c in cells), flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small smoke run")
    parser.add_argument("--case", choices=NETWORKS, help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))
    parser.add_argument("--repeats", type=int, default=3, help="anchor repeats (default 3)")
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.n)))
        return 0
    print(
        f"DistributedFPD defaults (fit() without arguments), Sigma = {SIGMA}; "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, control "
        f"{control.__version__}, numpy {np.__version__}; one process per row"
    )
    print(table([]))
    scale_table(
        (lambda net: QUICK_SIZES) if args.quick else (lambda net: SIZES[net]), args.networks
    )
    anchor((100, 200) if args.quick else (100, 200, 400, 800), 1 if args.quick else args.repeats)
    sigma_forms_table(10**4 if args.quick else 10**5, 1 if args.quick else args.repeats)
    weights_table(args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())

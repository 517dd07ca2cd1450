"""Benchmark: distributed FPD on sparse networks, every time also in units of an in-run anchor.

Usage::

    python benchmarks/bench_distributed.py             # 10^3 .. 10^6 nodes (an idle machine)
    python benchmarks/bench_distributed.py --quick     # 10^3 and 10^4 nodes only
    python benchmarks/bench_distributed.py --sizes 1000 100000 --networks ring grid
    python benchmarks/bench_distributed.py --extra     # also the dlqr, Sigma-form and weight tables
    python benchmarks/bench_distributed.py --networks scale-free --timeout 420 --append

*The anchor.* Before the rows, the run times a fixed computation that depends on nothing in
this package: a stacked numpy doubling (SDA) of ``5 * 10^4`` independent, seeded 4-state,
2-input DAREs (ten doubling steps, each a stacked ``numpy.linalg.solve``; its Riccati
residual is checked), median of 3. Every time of the table is printed in seconds and as a
multiple of it (``x``), so that figures measured on different machines compare.

*Rows* (the defaults of ``DistributedFPD`` throughout: ``from_partition`` and ``fit()``
without arguments; ``Sigma = 1e-3``):

- ``ring``: the linearised chaotic coupled map lattice ``fpd.cml_jacobian(n, 3.9, 0.33)``,
  blocks of 2 nodes with one broadcast actuator ``[1, 1]'`` each, ``Gamma_i = 0.1``;
- ``het-ring``: the same with ``a_j ~ U[3.6, 4]`` (seed 0);
- ``grid``: a periodic 2-D lattice of logistic maps (4 neighbours, ``eps = 0.4``, ``a = 3.9``),
  blocks of 2 x 2 nodes with one actuator per node, ``Gamma_i = 1e-3 I``;
- ``geometric``: a random geometric graph (mean degree 6, seed 0), ``scale-free``: a
  Barabasi-Albert graph (``m = 2``, seed 0, hubs of degree ~ sqrt(n)), both with the same node
  dynamics, split by ``fpd.partition(block_size=4)``, one actuator per node, ``Gamma = 1e-3``.

Each row runs in a fresh process, which reports its own peak resident memory
(``resource.getrusage``). Columns: ``build`` (network, partition and
``DistributedFPD.from_partition``), ``rounds``, ``fit`` (all rounds and the final stability
certificate), ``KL`` (``dist.kl_rate()``), ``peak MB``, ``D/D_central`` (the centralised
design with the same actuators: dense up to ``--central-max`` nodes, default 3000, and the
exact circulant design of the homogeneous ring at any size; ``-`` elsewhere), ``stable`` and
notes. A row whose estimated memory (from its window sizes, before the design is built)
exceeds ``--memory-gb`` is skipped with the estimate printed.

Output: a Markdown table on stdout (a date and machine line first) and the same rows as CSV
(``--csv``, default ``docs/_static/bench_distributed.csv``: a ``#`` line with the date,
machine and anchor, then the header and the rows, as the docs' ``bench-table`` reads it).

BLAS threads are pinned to 1 (``OPENBLAS_NUM_THREADS=1`` etc.) unless already set.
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
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.sparse  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import networks  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from csv_rows import append_table, write_table  # noqa: E402

SIGMA = 1e-3
NETWORKS = ("ring", "het-ring", "grid", "geometric", "scale-free")
SIZES = (10**3, 10**4, 10**5, 10**6)
QUICK_SIZES = (10**3, 10**4)
CSV_PATH = (
    pathlib.Path(__file__).resolve().parents[1] / "docs" / "_static" / "bench_distributed.csv"
)
# memory model of a row (an upper estimate; the ring at 10^6 nodes measured 1.6-1.8 GB against
# 2.2 GB estimated): bytes per
# node (graph, partition, layout indices, sparse loop) plus, per entry of every dense window
# model (sum of s_i^2), the flat models, their copies (previous, best, Anderson history),
# the local ideals Q_i and the Riccati warm starts P_i.
_BYTES_PER_NODE = 1200
_BYTES_PER_WINDOW_ENTRY = 8 * 16
COLUMNS = (
    "network", "n", "build s", "build x", "rounds", "fit s", "fit x", "KL s", "KL x",
    "peak MB", "D/D_central", "stable", "notes",
)  # fmt: skip


# ---------------------------------------------------------------------------------------------
# The anchor: a fixed computation of numpy alone


def anchor_problems(count=50_000, seed=0):
    """``count`` seeded 4-state, 2-input DAREs ``(A, B, Q, R)``, stacked: ``A`` Gaussian scaled
    to spectral radius 1.2 (open-loop unstable), ``B = I[:, :2] + 0.5 N(0, 1)``, ``Q = I``,
    ``R = I``."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((count, 4, 4))
    A *= 1.2 / np.max(np.abs(np.linalg.eigvals(A)), axis=1)[:, None, None]
    B = np.eye(4)[:, :2] + 0.5 * rng.standard_normal((count, 4, 2))
    Q = np.broadcast_to(np.eye(4), (count, 4, 4)).copy()
    R = np.broadcast_to(np.eye(2), (count, 2, 2)).copy()
    return A, B, Q, R


def anchor_doubling(A, B, Q, R, steps=10):
    """The stabilising solutions ``P`` of the stacked DAREs by ``steps`` steps of the
    structure-preserving doubling algorithm: ``W = I + G H``,
    ``A <- A W^-1 A``, ``G <- G + A W^-1 G A'``, ``H <- H + A' H W^-1 A`` from
    ``G = B R^-1 B'``, ``H = Q``; ``H`` converges to ``P`` quadratically."""
    G = B @ np.linalg.solve(R, np.swapaxes(B, 1, 2))
    H, Ak, eye = Q.copy(), A.copy(), np.eye(A.shape[1])
    for _ in range(steps):
        W = eye + G @ H
        WA = np.linalg.solve(W, Ak)  # W^-1 A
        WG = np.linalg.solve(W, G)  # W^-1 G
        At = np.swapaxes(Ak, 1, 2)
        G, H, Ak = G + Ak @ WG @ At, H + At @ H @ WA, Ak @ WA
        G, H = 0.5 * (G + np.swapaxes(G, 1, 2)), 0.5 * (H + np.swapaxes(H, 1, 2))
    return H


def anchor_residual(A, B, Q, R, P):
    """Largest relative residual of ``P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q``."""
    At, Bt = np.swapaxes(A, 1, 2), np.swapaxes(B, 1, 2)
    K = np.linalg.solve(R + Bt @ P @ B, Bt @ P @ A)
    res = At @ P @ A - At @ P @ B @ K + Q - P
    return float(np.max(np.abs(res).max(axis=(1, 2)) / np.abs(P).max(axis=(1, 2))))


def anchor(repeats=3):
    """Median seconds of :func:`anchor_doubling` on :func:`anchor_problems` (the problems
    are made once, outside the timing); raises if the doubling did not solve them."""
    problems = anchor_problems()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        P = anchor_doubling(*problems)
        times.append(time.perf_counter() - t0)
    residual = anchor_residual(*problems, P)
    if not residual < 1e-8:
        raise RuntimeError(f"the anchor's doubling did not converge: residual {residual:.3g}")
    return statistics.median(times)


# ---------------------------------------------------------------------------------------------
# The rows


def network(net, n):
    """``(A, labels, B, Gamma)`` of a benchmark network of about ``n`` nodes."""
    if net in ("ring", "het-ring"):
        a = 3.9 if net == "ring" else np.random.default_rng(0).uniform(3.6, 4.0, n)
        return fpd.cml_jacobian(n, a, 0.33, sparse=True), np.arange(n) // 2, "broadcast", 0.1
    if net == "grid":
        side = int(round(np.sqrt(n) / 2)) * 2
        A = networks.coupled_map_network(networks.grid_graph(side, side), 3.9, 0.4)
        idx = np.arange(side * side).reshape(side, side)
        labels = (((idx // side) // 2) * (side // 2) + (idx % side) // 2).ravel()
        return A, labels, "node", 1e-3
    adj = (
        networks.random_geometric_graph(n, 6, rng=0)
        if net == "geometric"
        else networks.scale_free_graph(n, 2, rng=0)
    )
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    return A, fpd.partition(adj, block_size=4), "node", 1e-3


def build(net, n, external_weight=None, halo=1):
    """The :class:`fpd_control.DistributedFPD` of a benchmark network (not fitted)."""
    kw = {} if external_weight is None else {"external_weight": external_weight}
    A, labels, B, Gamma = network(net, n)
    return fpd.DistributedFPD.from_partition(A, SIGMA, labels, B=B, Gamma=Gamma, halo=halo, **kw)


def estimated_mb(A, labels):
    """Estimated peak memory (MB) of a design of ``A`` on the blocks ``labels`` (halo 1),
    from its window sizes: the model of ``_BYTES_PER_NODE`` and ``_BYTES_PER_WINDOW_ENTRY``."""
    n = A.shape[0]
    owners = scipy.sparse.csr_matrix((np.ones(n), (labels, np.arange(n))))
    adj = scipy.sparse.csr_matrix(A, copy=True)
    adj.data[:] = 1.0
    windows = owners + owners @ adj
    sizes = np.diff(windows.tocsr().indptr).astype(np.float64)
    return (_BYTES_PER_NODE * n + _BYTES_PER_WINDOW_ENTRY * float(np.sum(sizes**2))) / 1e6


def run_case(net, n, memory_mb, central_max):
    """One row, measured in this process (run in a fresh one by :func:`rows`)."""
    t0 = time.perf_counter()
    A, labels, B, Gamma = network(net, n)
    need = estimated_mb(A, labels)
    if need > memory_mb:
        return dict(net=net, n=n, skipped=f"needs about {need:.0f} MB > budget {memory_mb:.0f}")
    d = fpd.DistributedFPD.from_partition(A, SIGMA, labels, B=B, Gamma=Gamma)
    t_build = time.perf_counter() - t0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", fpd.FPDWarning)
        t0 = time.perf_counter()
        d.fit()
        t_fit = time.perf_counter() - t0
    row = dict(
        net=net,
        n=d.n,
        build=t_build,
        rounds=d.n_iter_,
        fit=t_fit,
        converged=d.converged_,
        stable=d.stable_,
        estimated_mb=need,
        warnings=sorted({w.category.__name__ for w in caught}),
    )
    t0 = time.perf_counter()
    try:
        row["kl"] = d.kl_rate()
    except fpd.SizeLimitError as exc:  # the fit's columns stay; the note says why
        row["kl"], row["kl_note"] = np.nan, f"KL refused: {str(exc).split(':')[0]}"
    row["kl_time"] = time.perf_counter() - t0
    row["ratio"] = None
    if np.isfinite(row["kl"]) and (d.n <= central_max or net == "ring"):
        try:
            row["ratio"] = row["kl"] / d.centralised_design(max_n=central_max).kl_rate
        except fpd.FPDError as exc:
            row["central_note"] = type(exc).__name__
    row["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    return row


def cells(row, unit):
    """The cells of :data:`COLUMNS` for one row; ``unit`` the anchor's seconds."""
    if "skipped" in row or "error" in row:
        return (
            [row["net"], str(row["n"])]
            + [""] * (len(COLUMNS) - 3)
            + [row.get("skipped") or row["error"]]
        )
    notes = [] if row["converged"] else ["not converged"]
    notes += row["warnings"] + ([row["central_note"]] if "central_note" in row else [])
    notes += [row["kl_note"]] if "kl_note" in row else []
    ratio = "-" if row["ratio"] is None else f"{row['ratio']:.5f}"
    return [
        row["net"], str(row["n"]),
        f"{row['build']:.2f}", f"{row['build'] / unit:.2f}",
        str(row["rounds"]),
        f"{row['fit']:.2f}", f"{row['fit'] / unit:.2f}",
        f"{row['kl_time']:.2f}", f"{row['kl_time'] / unit:.2f}",
        f"{row['peak_mb']:.0f}", ratio, "yes" if row["stable"] else "NO", "; ".join(notes),
    ]  # fmt: skip


def markdown_row(values):
    return "| " + " | ".join(values) + " |"


def rows(nets, sizes, args, unit):
    """Every (network, size) row, each in a fresh process; printed as they come."""
    out = []
    for net in nets:
        for n in sizes:
            cmd = [sys.executable, __file__, "--case", net, "--n", str(n)]
            cmd += ["--memory-gb", str(args.memory_gb), "--central-max", str(args.central_max)]
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
            except subprocess.TimeoutExpired:
                row = dict(net=net, n=n, error=f"stopped after {args.timeout:.0f} s")
            else:
                if proc.returncode:
                    last = (proc.stderr.strip().splitlines() or ["exit code"])[-1]
                    row = dict(net=net, n=n, error=last)
                else:
                    row = json.loads(proc.stdout.strip().splitlines()[-1])
            out.append(row)
            print(markdown_row(cells(row, unit)), flush=True)
    return out


def machine_line(unit):
    """The date and machine the run was measured on, and the anchor."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (
        f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
        f"{platform.node()}, {platform.machine()}, {os.cpu_count()} cores, "
        f"load {load[0]:.1f}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, control {control.__version__}; "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; "
        f"anchor (stacked doubling of 5e4 4-state DAREs, median of 3) {unit:.3f} s = 1 x"
    )


def dlqr_table(sizes, repeats):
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
    parser.add_argument("--quick", action="store_true", help="10^3 and 10^4 nodes only")
    parser.add_argument("--sizes", nargs="+", type=int, help="network sizes (default 10^3..10^6)")
    parser.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))
    parser.add_argument("--memory-gb", type=float, default=8.0, help="skip rows above (8)")
    parser.add_argument("--central-max", type=int, default=3000, help="dense reference up to")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per row")
    parser.add_argument("--csv", type=pathlib.Path, default=CSV_PATH, help="CSV output")
    parser.add_argument(
        "--append", action="store_true", help="add the rows to the CSV under their own note"
    )
    parser.add_argument("--extra", action="store_true", help="also the older tables")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of --extra tables")
    parser.add_argument("--case", choices=NETWORKS, help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.n, 1e3 * args.memory_gb, args.central_max)))
        return 0
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    unit = anchor(3)
    line = machine_line(unit)
    print(line + "\n")
    print(markdown_row(COLUMNS))
    print(markdown_row(["---"] * len(COLUMNS)), flush=True)
    measured = rows(args.networks, sizes, args, unit)
    after = anchor(3)
    print(f"\nanchor again after the rows: {after:.3f} s ({after / unit:.2f} x the first)")
    note = f"``python benchmarks/bench_distributed.py``, {line}"
    (append_table if args.append else write_table)(
        args.csv, note, COLUMNS, [cells(r, unit) for r in measured]
    )
    print(f"CSV: {args.csv}")
    if args.extra:
        dlqr_table((100, 200, 400, 800), args.repeats)
        sigma_forms_table(10**5, args.repeats)
        weights_table(False)
    return 0


if __name__ == "__main__":
    sys.exit(main())

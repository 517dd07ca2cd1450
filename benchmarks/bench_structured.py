"""Benchmark: message passing, refine(), the structured fallback, the centralised design and
the lower bound side by side.

Usage::

    python benchmarks/bench_structured.py           # 10^2 - 10^4 nodes (hours on 2 cores)
    python benchmarks/bench_structured.py --huge    # and 10^5
    python benchmarks/bench_structured.py --quick   # smoke run: 10^2 nodes, two layouts
    python benchmarks/bench_structured.py --sizes 100 1000 --timeout 900   # a budget run
    python benchmarks/bench_structured.py --sizes 100000 --kinds ring ring-h --append

Networks (coupled logistic maps, one broadcast actuator per block, ``Sigma = 1e-3``,
``Gamma = 0.1``, halo 1):

- ``ring``: the heterogeneous ring (``a`` uniform in [3.6, 4.0], ``default_rng(3)``,
  eps 0.33) in blocks of 2;
- ``ring-h``: the homogeneous ring (a = 3.9) in blocks of 2 (spatially invariant: the
  centralised design and the lower bound by the circulant path at any size);
- ``lattice``: the periodic 2-D lattice ``side x side`` (a = 3.3) in BFS blocks of 4
  (``fpd.partition``);
- ``scale-free``: a Barabasi-Albert graph (2 edges per new node, ``rng=1``, a = 3.3) in BFS
  blocks of 2;
- the four layouts of ``benchmarks/acceptance_refine.py`` (fixed sizes).

Columns: for the message passing alone (``fit(fallback=None)``), ``refine()`` (from the
message passing's design when it is proved stable) and the structured fallback (``fit()``
when the message passing is not even estimated stable; it includes its refine):
``D / D_central``, the spectral radius and seconds (and the message passing's verdict:
proved, estimated, not stable); the centralised design's ``D`` and seconds,
``LB / D_central`` and the lower bound's seconds (``-`` where the dense centralised design
is out of reach: above 1500 nodes for networks that are not spatially invariant), and the
peak RSS. Each row runs in a
fresh process with ``OPENBLAS_NUM_THREADS=1``. The Markdown table is printed; the CSV goes
to ``docs/_static/bench_structured.csv`` (``--csv`` to change). The header gives the date
and the machine.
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

import fpd_control as fpd  # noqa: E402
from fpd_control.lattice import coupled_map_network, grid_graph, scale_free_graph  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from acceptance_refine import layouts  # noqa: E402
from csv_rows import append_table, write_table  # noqa: E402

SIZES = (100, 1000, 10000)
KINDS = ("ring", "ring-h", "lattice", "scale-free")
#: Seconds of each row's refine() (checked between its steps).
REFINE_TIMEOUT = 120.0
#: The message passing's verdict in the table: refine() needs a proof, the fallback runs where
#: the loop is not even estimated stable (as in ``fit()``).
VERDICTS = {
    "proved stable": "proved",
    "estimated stable (not proved)": "estimated",
    "not stable": "not stable",
}
LAYOUTS = tuple(layouts())
QUICK = [("ring", 100), ("ring-h", 100), ("lattice", 100), ("scale-free", 100)] + [
    (name, 0) for name in LAYOUTS[:2]
]


def design(kind, n):
    """The unfitted design of a row."""
    if kind in LAYOUTS:
        return layouts()[kind]()
    if kind == "ring":
        a = np.random.default_rng(3).uniform(3.6, 4.0, n)
        A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
        return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1)
    if kind == "ring-h":
        A = fpd.cml_jacobian(n, 3.9, 0.33, sparse=True)
        return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1)
    if kind == "lattice":
        side = int(round(np.sqrt(n)))
        A = coupled_map_network(grid_graph(side, side), 3.3)
        return fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(A, block_size=4), Gamma=0.1)
    if kind == "scale-free":
        A = coupled_map_network(scale_free_graph(n, 2, rng=1), 3.3)
        return fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(A, block_size=2), Gamma=0.1)
    raise SystemExit(f"unknown network {kind!r}")


def _kl(d):
    """The design's KL rate (the refinement's rigorous value when it has one)."""
    known = getattr(d, "_kl_known", None)
    if known is not None:
        return known[0]
    try:
        return d.kl_rate()
    except fpd.FPDError:
        return float("nan")


def _timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def run_case(kind, n):
    """One row, as a dict."""
    row = dict(kind=kind)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        mp, row["mp_s"] = _timed(lambda: design(kind, n).fit(fallback=None))
    row["n"] = mp.n
    row["mp_stable"] = bool(mp.stable_)
    row["mp_verdict"] = VERDICTS[mp.certificate_.verdict]
    row["mp_rho"] = float(mp.spectral_radius())
    row["mp_D"] = _kl(mp) if mp.certificate_.stable else float("inf")
    try:
        central, row["central_s"] = _timed(lambda: mp.centralised_design())
        row["central_D"] = float(central.kl_rate)
    except fpd.FPDError as exc:
        row["central_D"], row["central_s"] = float("nan"), float("nan")
        row["central_note"] = type(exc).__name__
    try:
        row["lb"], row["lb_s"] = _timed(lambda: mp.lower_bound())
    except fpd.FPDError:
        row["lb"], row["lb_s"] = float("nan"), float("nan")
    if mp.stable_:
        _, row["refine_s"] = _timed(lambda: mp.refine(timeout=REFINE_TIMEOUT))
        row["refine_D"] = mp.refinement_.kl_after
        row["refine_rho"] = float(mp.spectral_radius())
        row["refine_solves"] = mp.refinement_.solves
    elif not mp.certificate_.stable:  # what fit() does: the fallback where not even estimated
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fpd.FPDWarning)
            fb, row["fb_s"] = _timed(lambda: design(kind, n).fit())
        row["fb_s"] -= row["mp_s"]  # the fallback's own time (its fit repeats the rounds)
        row["fb_stable"] = bool(fb.stable_)
        row["fb_D"] = _kl(fb) if fb.stable_ else float("inf")
        row["fb_rho"] = float(fb.spectral_radius())
        row["fb_method"] = fb.method_used_
    row["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return row


COLUMNS = [
    ("network", "kind", "{}"),
    ("n", "n", "{}"),
    ("MP D/Dc", "mp_D", "r"),
    ("MP rho", "mp_rho", "{:.4f}"),
    ("MP verdict", "mp_verdict", "{}"),
    ("MP [s]", "mp_s", "{:.1f}"),
    ("refined D/Dc", "refine_D", "r"),
    ("refined rho", "refine_rho", "{:.4f}"),
    ("refine [s]", "refine_s", "{:.1f}"),
    ("fallback D/Dc", "fb_D", "r"),
    ("fallback rho", "fb_rho", "{:.4f}"),
    ("fallback [s]", "fb_s", "{:.1f}"),
    ("D_central", "central_D", "{:.6g}"),
    ("central [s]", "central_s", "{:.1f}"),
    ("LB/Dc", "lb", "r"),
    ("LB [s]", "lb_s", "{:.2f}"),
    ("RSS GB", "peak_rss_gb", "{:.2f}"),
]


def cell(row, key, fmt):
    if "error" in row and key not in row:
        return "-"
    v = row.get(key)
    if v is None or (isinstance(v, float) and not np.isfinite(v) and fmt != "r"):
        return "-"
    if fmt == "r":  # relative to the centralised KL rate
        c = row.get("central_D", float("nan"))
        if v == float("inf"):
            return "unstable"
        return f"{v / c:.5f}" if np.isfinite(c) and np.isfinite(v) else f"D = {v:.6g}"
    return fmt.format(v)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--huge", action="store_true", help="add 10^5 nodes")
    parser.add_argument("--sizes", nargs="+", type=int, help="network sizes (default 10^2-10^4)")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per row (3600)")
    parser.add_argument(
        "--kinds",
        nargs="+",
        choices=(*KINDS, "layouts"),
        default=(*KINDS, "layouts"),
        help="the networks (default all; 'layouts': the four fixed-size layouts)",
    )
    parser.add_argument(
        "--append", action="store_true", help="add the rows to the CSV under their own note"
    )
    parser.add_argument("--case", nargs=2, metavar=("KIND", "N"))
    parser.add_argument("--csv", default=str(HERE.parent / "docs/_static/bench_structured.csv"))
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]))))
        return 0
    sizes = tuple(args.sizes or SIZES) + ((100000,) if args.huge else ())
    cases = (
        QUICK
        if args.quick
        else (
            [(k, n) for k in KINDS if k in args.kinds for n in sizes]
            + [(name, 0) for name in LAYOUTS if "layouts" in args.kinds]
        )
    )
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cpu = platform.processor() or platform.machine()
    print(
        f"python benchmarks/bench_structured.py {' '.join(argv or sys.argv[1:])}   "
        f"# {stamp}, {platform.node()}, {os.cpu_count()} "
        f"cores ({cpu}), OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}, "
        f"fpd_control {fpd.__version__}\n"
    )
    print("| " + " | ".join(c[0] for c in COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    rows = []
    for kind, n in cases:
        cmd = [sys.executable, __file__, "--case", kind, str(n)]
        env = dict(os.environ, PYTHONPATH=str(HERE.parent))
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, timeout=args.timeout, env=env
            )
            if proc.returncode:
                tail = (proc.stderr.strip().splitlines() or ["failed"])[-1]
                row = dict(kind=kind, n=n, error=tail)
            else:
                row = json.loads(proc.stdout.strip().splitlines()[-1])
        except subprocess.TimeoutExpired:
            row = dict(kind=kind, n=n, error=f"timeout ({args.timeout:g} s)")
        rows.append(row)
        line = "| " + " | ".join(cell(row, k, f) for _, k, f in COLUMNS) + " |"
        print(line + (f" error: {row['error']}" if "error" in row else ""), flush=True)
    command = " ".join(["python benchmarks/bench_structured.py", *(argv or sys.argv[1:])])
    note = f"``{command}``, {stamp}, {platform.node()}, {os.cpu_count()} cores ({cpu})"
    header = [c[0] for c in COLUMNS] + ["error"]
    table = [[cell(row, k, f) for _, k, f in COLUMNS] + [row.get("error", "")] for row in rows]
    (append_table if args.append else write_table)(args.csv, note, header, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())

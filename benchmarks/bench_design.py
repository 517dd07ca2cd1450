"""Benchmark: fpd.dfpd vs control.dlqr vs scipy.linalg.solve_discrete_are (+ gain).

Usage::

    python benchmarks/bench_design.py            # n = 10, 50, 100, 200, 400
    python benchmarks/bench_design.py --quick    # smoke run: n = 10, 50, few repeats

For each n a random stabilisable system (m = max(1, n // 5) inputs, fixed seed) and SPD
covariances Sigma, Gamma (condition number 10) are drawn. The three solvers run interleaved
(dfpd, dlqr, scipy, dfpd, dlqr, scipy, ...) so that machine-load drift affects them equally;
the table shows the median time of each and the median of the per-round ratios.

- ``dfpd``: ``fpd.dfpd(A, B, Sigma, Gamma)``, validation and the inverses included.
- ``dlqr``: ``control.dlqr(A, B, Q, R)`` with ``Q = inv(Sigma)``, ``R = inv(Gamma)``
  precomputed (symmetrised) outside the timing: the bare solver.
- ``dlqr+inv``: the same, with the user's ``inv`` and symmetrisation inside the timing
  (what a user must do to get dfpd's answer from dlqr).
- ``scipy``: ``scipy.linalg.solve_discrete_are(A, B, Q, R)`` and the gain
  ``K = solve(R + B'XB, B'XA)`` (precomputed Q, R).

BLAS threads are pinned to 1 (``OPENBLAS_NUM_THREADS=1`` etc.) unless already set.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

import fpd_control as fpd  # noqa: E402

SIZES = (10, 50, 100, 200, 400)
QUICK_SIZES = (10, 50)


def default_repeats(n):
    """Rounds per size: enough for a stable median, about 10-40 s per large size."""
    return {10: 200, 50: 60, 100: 30, 200: 12, 400: 5}.get(n, 5)


def _random_problem(n, seed):
    """Stabilisable (A, B) with spectral radius 1.2 (unstable), SPD Sigma, Gamma."""
    rng = np.random.default_rng(seed)
    m = max(1, n // 5)
    A = rng.standard_normal((n, n))
    A *= 1.2 / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))  # generic B: (A, B) controllable with probability 1

    def spd(k):
        Q, _ = np.linalg.qr(rng.standard_normal((k, k)))
        return (Q * np.geomspace(1.0, 10.0, k)) @ Q.T

    Sigma, Gamma = spd(n), spd(m)
    return A, B, (Sigma + Sigma.T) / 2, (Gamma + Gamma.T) / 2


def _sym_inv(M):
    X = np.linalg.inv(M)
    return (X + X.T) / 2


def run_size(n, repeats, seed=0):
    """Time the solvers on one size; returns a dict of medians and sanity figures."""
    A, B, Sigma, Gamma = _random_problem(n, seed + n)
    Q, R = _sym_inv(Sigma), _sym_inv(Gamma)

    def f_dfpd():
        return fpd.dfpd(A, B, Sigma, Gamma)[0]

    def f_dlqr():
        return control.dlqr(A, B, Q, R)[0]

    def f_dlqr_inv():
        return control.dlqr(A, B, _sym_inv(Sigma), _sym_inv(Gamma))[0]

    def f_scipy():
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
        return np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)

    funcs = {"dfpd": f_dfpd, "dlqr": f_dlqr, "dlqr+inv": f_dlqr_inv, "scipy": f_scipy}
    gains = {name: f() for name, f in funcs.items()}  # warm-up and correctness
    ref = np.linalg.norm(gains["dlqr"])
    agree = max(np.linalg.norm(K - gains["dlqr"]) / ref for K in gains.values())
    times = {name: [] for name in funcs}
    for _ in range(repeats):  # interleaved rounds
        for name, f in funcs.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    t = {name: np.array(v) for name, v in times.items()}
    return {
        "n": n,
        "m": B.shape[1],
        "repeats": repeats,
        **{f"t_{name}": float(np.median(v)) for name, v in t.items()},
        "dfpd/dlqr": float(np.median(t["dfpd"] / t["dlqr"])),
        "dfpd/dlqr+inv": float(np.median(t["dfpd"] / t["dlqr+inv"])),
        "dfpd/scipy": float(np.median(t["dfpd"] / t["scipy"])),
        "max rel. gain difference": float(agree),
    }


def format_table(rows):
    head = (
        f"{'n':>5} {'m':>4} {'reps':>5} {'dfpd [ms]':>10} {'dlqr [ms]':>10} "
        f"{'dlqr+inv':>10} {'scipy [ms]':>10} {'dfpd/dlqr':>10} {'/dlqr+inv':>10} "
        f"{'dfpd/scipy':>10} {'max dK':>8}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['n']:>5} {r['m']:>4} {r['repeats']:>5} {1e3 * r['t_dfpd']:>10.3f} "
            f"{1e3 * r['t_dlqr']:>10.3f} {1e3 * r['t_dlqr+inv']:>10.3f} "
            f"{1e3 * r['t_scipy']:>10.3f} {r['dfpd/dlqr']:>10.3f} {r['dfpd/dlqr+inv']:>10.3f} "
            f"{r['dfpd/scipy']:>10.3f} {r['max rel. gain difference']:>8.1e}"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: n = 10, 50 with 3 rounds each"
    )
    parser.add_argument("--sizes", type=int, nargs="+", help="state dimensions to run")
    parser.add_argument("--repeats", type=int, help="rounds per size (default: by size)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    rows = []
    for n in sizes:
        repeats = args.repeats or (3 if args.quick else default_repeats(n))
        rows.append(run_size(n, repeats, seed=args.seed))
    print(
        f"fpd.dfpd vs control.dlqr vs scipy DARE; OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS')}, control {control.__version__}, "
        f"numpy {np.__version__}; medians over interleaved rounds"
    )
    print(format_table(rows))
    return rows


if __name__ == "__main__":
    main()
    sys.exit(0)

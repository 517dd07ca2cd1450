"""Benchmark: fpd.simulate (vectorised Monte Carlo) vs control.forced_response over runs.

Usage::

    python benchmarks/bench_simulate.py                  # 1,000 runs x 1,000 steps, n = 50
    python benchmarks/bench_simulate.py --quick          # smoke run: 20 runs x 50 steps

A random stabilisable 50-state plant with 10 inputs (fixed seed) is closed with its FPD
controller by ``create_fpd_iosystem``. Each round times, interleaved so that machine-load drift
affects all equally:

- ``simulate``: ``fpd.simulate(clsys, x0, steps, n_runs=runs, rng=seed)``, noise sampling
  included (what a user calls);
- ``simulate(noise)``: the same on pre-sampled noise (``noise=(w, v)``);
- ``forced_response``: ``control.forced_response(clsys, T, U_r, X0=x0)`` for every run ``r``,
  on the same inputs ``U_r`` (sampling excluded, which favours the peer).

The table gives the median time of each and the median of the per-round ratios, and checks
that the trajectories agree (max |difference| of the states). BLAS threads are pinned to 1
(``OPENBLAS_NUM_THREADS=1`` etc.) unless already set.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402

import fpd_control as fpd  # noqa: E402


def closed_loop(n, seed=0):
    """The FPD closed loop of a random unstable n-state plant with n // 5 inputs."""
    rng = np.random.default_rng(seed)
    m = max(1, n // 5)
    A = rng.standard_normal((n, n))
    A *= 1.1 / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    _, clsys = fpd.create_fpd_iosystem(A, B, 0.1 * np.eye(n), np.eye(m))
    return clsys


def run(n=50, runs=1000, steps=1000, repeats=3, seed=0):
    """Time the three variants; returns a dict of medians, ratios and the agreement."""
    clsys = closed_loop(n, seed)
    x0 = np.ones(clsys.nstates)
    T = np.arange(steps + 1, dtype=float)

    def ours():
        return fpd.simulate(clsys, x0, steps, n_runs=runs, rng=seed)

    res = ours()  # warm-up, and the inputs
    noise = (res.w, res.v)
    U = res.u
    del res

    def ours_noise():
        return fpd.simulate(clsys, x0, steps, noise=noise)

    def peer():
        return [control.forced_response(clsys, T, U[:, r], X0=x0).states for r in range(runs)]

    funcs = {"simulate": ours, "simulate(noise)": ours_noise, "forced_response": peer}
    times = {k: [] for k in funcs}
    diff = 0.0
    for _ in range(repeats):  # interleaved rounds
        for name, f in funcs.items():
            t0 = time.perf_counter()
            out = f()
            times[name].append(time.perf_counter() - t0)
            if name == "simulate(noise)":
                ours_states = out.x
            elif name == "forced_response":  # (n, runs, T), as ours
                diff = max(diff, float(np.max(np.abs(np.stack(out, axis=1) - ours_states))))
            del out
    t = {k: np.array(v) for k, v in times.items()}
    return {
        "n": n,
        "runs": runs,
        "steps": steps,
        "repeats": repeats,
        **{f"t_{k}": float(np.median(v)) for k, v in t.items()},
        "ratio": float(np.median(t["forced_response"] / t["simulate"])),
        "ratio(noise)": float(np.median(t["forced_response"] / t["simulate(noise)"])),
        "max |dx|": diff,
    }


def format_row(r):
    head = (
        f"{'n':>4} {'runs':>6} {'steps':>6} {'reps':>4} {'simulate [s]':>13} "
        f"{'(noise) [s]':>12} {'forced_resp. [s]':>17} {'peer/ours':>10} "
        f"{'peer/(noise)':>13} {'max |dx|':>9}"
    )
    line = (
        f"{r['n']:>4} {r['runs']:>6} {r['steps']:>6} {r['repeats']:>4} "
        f"{r['t_simulate']:>13.3f} {r['t_simulate(noise)']:>12.3f} "
        f"{r['t_forced_response']:>17.3f} {r['ratio']:>10.1f} {r['ratio(noise)']:>13.1f} "
        f"{r['max |dx|']:>9.1e}"
    )
    return "\n".join([head, "-" * len(head), line])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50, help="states (default 50)")
    parser.add_argument("--runs", type=int, default=1000, help="Monte-Carlo runs (1000)")
    parser.add_argument("--steps", type=int, default=1000, help="time steps (1000)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds (3)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 20 runs x 50 steps")
    args = parser.parse_args(argv)
    if args.quick:
        args.runs, args.steps, args.repeats = 20, 50, 1
    row = run(args.n, args.runs, args.steps, args.repeats)
    print(
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; medians of "
        f"{row['repeats']} interleaved rounds"
    )
    print(format_row(row))
    return row


if __name__ == "__main__":
    main(sys.argv[1:])

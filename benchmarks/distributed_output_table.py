"""Distributed FPD with local measurements against the centralised designs (issue 11, item 4).

Run: ``python benchmarks/distributed_output_table.py`` (``--quick`` for small networks,
``--external-noise controller|none`` for the other noise models of the local filters).

Two chaotic networks, each at sizes where the centralised output-feedback design and the
dense certificate of the distributed loop are computable:

- the ring of paper eq (39), ``a = 3.9``, ``eps = 0.33``, blocks of 2 nodes with one broadcast
  actuator ``[1, 1]'``, ``Gamma = 0.1``;
- a 2-D torus (:func:`fpd_control.lattice.networks.grid_graph`,
  :func:`fpd_control.lattice.networks.coupled_map_network`, ``a = 3.9``, ``eps = 0.4``), blocks of
  2 x 2 nodes with one actuator per node, ``Gamma = 1e-3``;

with ``Sigma = QN = 1e-3 I`` and sensors of noise variance ``RN = 1e-3``: one per node, read
by the subsystems whose window holds it (``window``) or only by its owner (``own``), or (ring)
one per block, on its first node. For each: the message-passing rounds, then the stable
flag, spectral radius and KL rate of the full-state distributed design, of the distributed
design with local Kalman filters (certified on the true global loop; ``passes`` of its noise
fixed point), of the centralised full-state design and of the centralised output-feedback
design (same actuators, same sensors), and ``D_dist / D_central`` for both. Every number is
computed here, by this package.
"""

import argparse
import time
import warnings

import numpy as np

import fpd_control as fpd
from fpd_control.lattice import networks

SIGMA = QN = RN = 1e-3


def ring(n):
    A = fpd.cml_jacobian(n, 3.9, 0.33, sparse=True)
    return fpd.DistributedFPD.from_partition(A, SIGMA, np.arange(n) // 2, B="broadcast", Gamma=0.1)


def lattice(side):
    A = networks.coupled_map_network(networks.grid_graph(side, side), 3.9, 0.4)
    row, col = np.divmod(np.arange(side * side), side)
    return fpd.DistributedFPD.from_partition(
        A, SIGMA, (row // 2) * (side // 2) + col // 2, B="node", Gamma=1e-3
    )


def sensor_layouts(kind, n):
    """(label, C, sensors) of the sensor layouts of a network."""
    out = [("node, window", np.eye(n), "window"), ("node, own", np.eye(n), "own")]
    if kind == "ring":
        out.append(("block, window", np.eye(n)[::2], "window"))
    return out


def fmt(x, digits=4):
    return "inf" if not np.isfinite(x) else f"{x:.{digits}f}"


def rows(kind, size, external_noise):
    dist = ring(size) if kind == "ring" else lattice(size)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", fpd.FPDWarning)
        t0 = time.perf_counter()
        dist.fit()
        t_fit = time.perf_counter() - t0
    n = dist.n
    D_fs = dist.kl_rate(noise_cov=QN)
    fs = f"{dist.stable_} | {fmt(dist.spectral_radius())} | {fmt(D_fs, 2)}"
    name = f"ring {n}" if kind == "ring" else f"torus {size}x{size}"
    for label, C, sensors in sensor_layouts(kind, n):
        with warnings.catch_warnings(record=True) as more:
            warnings.simplefilter("always", fpd.FPDWarning)
            t0 = time.perf_counter()
            res = fpd.distributed_output_design(
                dist, C, RN, sensors=sensors, QN=QN, external_noise=external_noise
            )
            t_of = time.perf_counter() - t0
        central = res.central.design
        rho_c = float(np.max(np.abs(central.E)))
        rho_co = float(np.max(np.abs(res.central.poles)))
        notes = sorted({w.category.__name__ for w in caught + more})
        yield (
            (
                f"| {name} | {label} | {dist.n_iter_} | {fs} | {res.stable} | "
                f"{fmt(res.spectral_radius)} | {fmt(res.kl_rate, 2)} | {res.n_iter} | "
                f"{fmt(rho_c)} | {fmt(central.kl_rate, 2)} | {fmt(rho_co)} | "
                f"{fmt(res.central_kl_rate, 2)} | {fmt(D_fs / central.kl_rate)} | "
                f"{fmt(res.kl_ratio)} | {', '.join(notes) or '-'} |"
            ),
            (t_fit, t_of),
        )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small networks only")
    parser.add_argument(
        "--external-noise",
        default="estimation",
        choices=["estimation", "controller", "none"],
        help="noise model of the local filters (default: estimation)",
    )
    args = parser.parse_args(argv)
    cases = (
        [("ring", 12), ("lattice", 4)]
        if args.quick
        else [("ring", 100), ("ring", 300), ("lattice", 10), ("lattice", 16)]
    )
    print(
        f"Sigma = QN = {SIGMA:g} I, RN = {RN:g} I; local filters: external_noise = "
        f"'{args.external_noise}'. FS = full state, OF = output feedback (local Kalman "
        f"filters); dist = distributed, central = centralised (same actuators, sensors)."
    )
    print()
    print(
        "| network | sensors | rounds | FS dist stable | FS dist rho | FS dist D "
        "| OF dist stable | OF dist rho | OF dist D | passes | FS central rho "
        "| FS central D | OF central rho | OF central D | FS D_dist/D_central "
        "| OF D_dist/D_central | warnings |"
    )
    print("|" + "---|" * 17)
    times = []
    for kind, size in cases:
        for line, t in rows(kind, size, args.external_noise):
            print(line, flush=True)
            times.append(t)
    return times


if __name__ == "__main__":
    main()

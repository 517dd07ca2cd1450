"""Coupled map lattices, the paper's application (§IV).

The lattice, its fixed point and Jacobian (eq 39) and actuators
(:mod:`~fpd_control.lattice.cml`), coupled maps on other graphs: 2-D lattices, random
geometric and scale-free networks (:mod:`~fpd_control.lattice.networks`), and the nonlinear
lattice in closed loop with a linear FPD controller (:mod:`~fpd_control.lattice.closed_loop`).

Layer: may import every layer below it (:mod:`fpd_control.distributed`,
:mod:`fpd_control.output`, :mod:`fpd_control.design`, :mod:`fpd_control.numerics`); only the
command line and the plotting helpers sit above it.
"""

from .closed_loop import LatticeSimulation, simulate_lattice
from .cml import (
    cml_fixed_point,
    cml_jacobian,
    coupled_map_lattice,
    pinning_matrix,
)
from .networks import (
    coupled_map_network,
    grid_graph,
    random_geometric_graph,
    scale_free_graph,
)

__all__ = [
    "LatticeSimulation",
    "simulate_lattice",
    "cml_fixed_point",
    "cml_jacobian",
    "coupled_map_lattice",
    "pinning_matrix",
    "coupled_map_network",
    "grid_graph",
    "random_geometric_graph",
    "scale_free_graph",
]

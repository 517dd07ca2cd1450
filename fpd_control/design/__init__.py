"""Global fully probabilistic design (paper §III-A).

The design itself, a DARE with the ideal's weights (:mod:`~fpd_control.design.fpd`: ``dfpd``,
``fpd_design``, ``FPDDesign``; its files in :mod:`~fpd_control.design.io`), the randomised
controller as a ``control.StateSpace`` and the closed loops it makes, one builder for every
loop of the package (:mod:`~fpd_control.design.controller`, :mod:`~fpd_control.design.loop`),
and the one Monte-Carlo simulation core of randomised linear loops
(:mod:`~fpd_control.design.simulation`).

Layer: may import :mod:`fpd_control.numerics` and :mod:`fpd_control.errors`; output feedback,
distributed design and the lattices build on it.
"""

# check_stabilisable, solve_riccati, controller_covariance: importable from here, as from the
# flat layout's fpd_control.design module (not in __all__)
from ..numerics.riccati import check_stabilisable, solve_riccati  # noqa: F401
from .controller import FPDController, fpd_controller
from .fpd import (  # noqa: F401
    FPDDesign,
    controller_covariance,
    dfpd,
    fpd_design,
    ideal_from_lqr,
)
from .loop import create_fpd_iosystem
from .simulation import SimulationResult, simulate

__all__ = [
    "FPDController",
    "create_fpd_iosystem",
    "fpd_controller",
    "FPDDesign",
    "dfpd",
    "fpd_design",
    "ideal_from_lqr",
    "SimulationResult",
    "simulate",
]

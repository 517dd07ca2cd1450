"""Global fully probabilistic design (paper §III-A).

The design itself, a DARE with the ideal's weights (:mod:`~fpd_control.design.fpd`: ``dfpd``,
``fpd_design``, ``FPDDesign``; its files in :mod:`~fpd_control.design.io`), the randomised
controller as a ``control.StateSpace`` and the closed loop it makes
(:mod:`~fpd_control.design.controller`), and the Monte-Carlo simulation of randomised loops
(:mod:`~fpd_control.design.simulation`).

Layer: may import :mod:`fpd_control.numerics` and :mod:`fpd_control.errors`; output feedback,
distributed design and the lattices build on it.
"""

from .controller import FPDController, create_fpd_iosystem, fpd_controller
from .fpd import (
    FPDDesign,
    dfpd,
    fpd_design,
    ideal_from_lqr,
)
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

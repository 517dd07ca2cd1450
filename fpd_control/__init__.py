"""fpd_control: fully probabilistic design (FPD) of randomised controllers on python-control.

Global FPD (:func:`dfpd`, :func:`fpd_design`), the randomised controller as a
``control.StateSpace`` (:class:`FPDController`), the KL rate it minimises
(:func:`kl_rate`), output feedback through a Kalman filter (:func:`fpd_output_design`),
Monte-Carlo simulation (:func:`simulate`), distributed FPD by message
passing (:class:`DistributedFPD`), with local Kalman filters
(:func:`distributed_output_design`), and coupled map lattices (:func:`coupled_map_lattice`).

The conventional import is ``import fpd_control as fpd``.
"""

from .design.controller import FPDController, create_fpd_iosystem, fpd_controller
from .design.fpd import FPDDesign, dfpd, fpd_design, ideal_from_lqr
from .design.simulation import SimulationResult, simulate
from .distributed.circulant import CirculantDesign, circulant_design
from .distributed.estimator import DistributedFPD
from .distributed.output import DistributedOutputDesign, LocalFilter, distributed_output_design
from .distributed.partition import partition
from .distributed.subsystem import Subsystem
from .errors import (
    ConvergenceWarning,
    DesignError,
    ExecutorError,
    FPDArgumentError,
    FPDDimensionError,
    FPDError,
    FPDFileError,
    FPDValueError,
    FPDWarning,
    GainShapeError,
    NotStabilizableError,
    NotSymmetricError,
    SizeLimitError,
    StabilityWarning,
    UnsupportedOptionError,
)
from .lattice.closed_loop import LatticeSimulation, simulate_lattice
from .lattice.cml import cml_fixed_point, cml_jacobian, coupled_map_lattice, pinning_matrix
from .numerics.kl import kl_rate
from .output.feedback import (
    OutputFeedbackEvaluation,
    OutputFPDDesign,
    create_fpd_output_iosystem,
    evaluate_output_feedback,
    fpd_output_design,
    kalman_estimator,
    output_feedback_kl_rate,
    output_feedback_loop,
    simulate_output_feedback,
)

__version__ = "0.1.0"

__all__ = [
    # global design
    "dfpd",
    "fpd_design",
    "FPDDesign",
    "ideal_from_lqr",
    # randomised controller
    "FPDController",
    "fpd_controller",
    "create_fpd_iosystem",
    # evaluation and simulation
    "kl_rate",
    "simulate",
    "SimulationResult",
    # output feedback (Kalman front end)
    "fpd_output_design",
    "OutputFPDDesign",
    "kalman_estimator",
    "create_fpd_output_iosystem",
    "output_feedback_loop",
    "evaluate_output_feedback",
    "OutputFeedbackEvaluation",
    "output_feedback_kl_rate",
    "simulate_output_feedback",
    # distributed design
    "Subsystem",
    "DistributedFPD",
    "distributed_output_design",
    "DistributedOutputDesign",
    "LocalFilter",
    "partition",
    "circulant_design",
    "CirculantDesign",
    # coupled map lattices
    "coupled_map_lattice",
    "cml_jacobian",
    "cml_fixed_point",
    "pinning_matrix",
    "simulate_lattice",
    "LatticeSimulation",
    # errors
    "FPDError",
    "FPDArgumentError",
    "FPDDimensionError",
    "FPDValueError",
    "NotStabilizableError",
    "DesignError",
    "NotSymmetricError",
    "GainShapeError",
    "FPDFileError",
    "SizeLimitError",
    "UnsupportedOptionError",
    "ExecutorError",
    "FPDWarning",
    "ConvergenceWarning",
    "StabilityWarning",
]

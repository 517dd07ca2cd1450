"""fpd_control: fully probabilistic design (FPD) of randomised controllers on python-control.

Global FPD (:func:`dfpd`, :func:`fpd_design`), the randomised controller as a
``control.StateSpace`` (:class:`FPDController`), the KL rate it minimises
(:func:`kl_rate`), output feedback through a Kalman filter (:func:`fpd_output_design`),
Monte-Carlo simulation (:func:`simulate`), distributed FPD by message
passing (:class:`DistributedFPD`), with local Kalman filters
(:func:`distributed_output_design`), and coupled map lattices (:func:`coupled_map_lattice`).

The conventional import is ``import fpd_control as fpd``.
"""

from . import _compat
from .design import (
    FPDController,
    FPDDesign,
    SimulationResult,
    create_fpd_iosystem,
    dfpd,
    fpd_controller,
    fpd_design,
    ideal_from_lqr,
    simulate,
)
from .distributed import (
    CirculantDesign,
    DistributedFPD,
    DistributedOutputDesign,
    LocalFilter,
    Subsystem,
    circulant_design,
    distributed_output_design,
    partition,
)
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
from .lattice import (
    LatticeSimulation,
    cml_fixed_point,
    cml_jacobian,
    coupled_map_lattice,
    pinning_matrix,
    simulate_lattice,
)
from .numerics import kl_rate
from .output import (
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

_compat.install()  # the module paths of the flat layout, with a DeprecationWarning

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

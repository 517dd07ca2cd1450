"""Output feedback: FPD from noisy measurements through a Kalman front end.

One module per concept:

- :mod:`~fpd_control.output.kalman`: the measured plant and its steady-state Kalman filter
  (:func:`kalman_gains`);
- :mod:`~fpd_control.output.design`: the output-feedback design (:func:`fpd_output_design`);
- :mod:`~fpd_control.output.loop`: the estimator, controller and closed loop as
  python-control systems (:func:`kalman_estimator`, :func:`output_feedback_loop`,
  :func:`create_fpd_output_iosystem`);
- :mod:`~fpd_control.output.evaluation`: the exact stationary KL rate of any linear
  output-feedback controller (:func:`evaluate_output_feedback`);
- :mod:`~fpd_control.output.simulation`: its Monte-Carlo simulation
  (:func:`simulate_output_feedback`).

Layer: may import :mod:`fpd_control.design`, :mod:`fpd_control.numerics` and
:mod:`fpd_control.errors`.
"""

from .design import OutputFPDDesign, fpd_output_design
from .evaluation import (
    MAX_ORDER,
    OutputFeedbackEvaluation,
    evaluate_output_feedback,
    output_feedback_kl_rate,
)
from .kalman import KalmanGains, kalman_gains
from .loop import create_fpd_output_iosystem, kalman_estimator, output_feedback_loop
from .simulation import simulate_output_feedback

__all__ = [
    "KalmanGains",
    "MAX_ORDER",
    "OutputFeedbackEvaluation",
    "OutputFPDDesign",
    "create_fpd_output_iosystem",
    "evaluate_output_feedback",
    "fpd_output_design",
    "kalman_estimator",
    "kalman_gains",
    "output_feedback_kl_rate",
    "output_feedback_loop",
    "simulate_output_feedback",
]

"""Output feedback: FPD from noisy measurements through a Kalman front end.

The steady-state Kalman filter, the output-feedback design, the loop it closes with a plant,
its exact KL rate and its Monte-Carlo simulation (:mod:`~fpd_control.output.feedback`).

Layer: may import :mod:`fpd_control.design`, :mod:`fpd_control.numerics` and
:mod:`fpd_control.errors`.
"""

from .feedback import (
    KalmanGains,
    OutputFeedbackEvaluation,
    OutputFPDDesign,
    create_fpd_output_iosystem,
    evaluate_output_feedback,
    fpd_output_design,
    kalman_estimator,
    kalman_gains,
    output_feedback_kl_rate,
    output_feedback_loop,
    simulate_output_feedback,
)

__all__ = [
    "KalmanGains",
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

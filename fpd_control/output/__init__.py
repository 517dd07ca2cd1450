"""Output feedback: FPD from noisy measurements through a Kalman front end.

The steady-state Kalman filter, the output-feedback design, the loop it closes with a plant,
its exact KL rate and its Monte-Carlo simulation (:mod:`~fpd_control.output.feedback`).

Layer: may import :mod:`fpd_control.design`, :mod:`fpd_control.numerics` and
:mod:`fpd_control.errors`.
"""

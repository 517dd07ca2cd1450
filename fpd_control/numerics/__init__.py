"""The numerics every design stands on.

Riccati equations, one at a time and in stacks (:mod:`~fpd_control.numerics.riccati`, with
the stacked iterations in :mod:`~fpd_control.numerics.batched`), stationary covariances,
dense and sparse (:mod:`~fpd_control.numerics.lyapunov`), Kullback-Leibler rates
(:mod:`~fpd_control.numerics.kl`), stability certificates of large sparse loops
(:mod:`~fpd_control.numerics.stability`, with the proofs of positive definiteness in
:mod:`~fpd_control.numerics.definiteness`), node covariances that never densify a large
network (:mod:`~fpd_control.numerics.node_covariance`), small linear-algebra helpers
(:mod:`~fpd_control.numerics.linalg`) and the validation of every argument
(:mod:`~fpd_control.numerics.validation`, with the array arguments in
:mod:`~fpd_control.numerics.array_validation`).

Layer: imports only :mod:`fpd_control.errors` from the package (and numpy, scipy,
python-control, slycot); no design code. Everything else may import it.
"""

from .kl import kl_rate, network_kl_rate
from .lyapunov import (
    RESIDUAL_LIMIT,
    SeriesBound,
    SeriesResult,
    TraceWeight,
    series_bound,
    series_trace,
    stationary_covariance,
)
from .riccati import (
    RESIDUAL_TOL,
    STABILITY_MARGIN,
    check_stabilisable,
    is_schur_stable,
    riccati_residual,
    solve_riccati,
    solve_riccati_batched,
    solve_stein_batched,
)
from .stability import DENSE_MAX_N, StabilityCertificate, certify, spectral_radius

__all__ = [
    "kl_rate",
    "network_kl_rate",
    "stationary_covariance",
    "RESIDUAL_LIMIT",
    "SeriesBound",
    "SeriesResult",
    "TraceWeight",
    "series_bound",
    "series_trace",
    "RESIDUAL_TOL",
    "STABILITY_MARGIN",
    "check_stabilisable",
    "is_schur_stable",
    "riccati_residual",
    "solve_riccati",
    "solve_riccati_batched",
    "solve_stein_batched",
    "DENSE_MAX_N",
    "StabilityCertificate",
    "certify",
    "spectral_radius",
]

"""A rigorous lower bound on the KL rate of any controller with independent local noises.

For a stabilising gain ``K`` and a block-diagonal controller covariance ``G`` (one block per
subsystem: independent local randomisation), the KL rate is
(:mod:`~fpd_control.distributed.objective`)

    D(K, G) = c + 1/2 tr(X_K Sigma_n) + 1/2 sum_i [tr((H_K)_ii G_i) - ln|G_i|]
            >= c + 1/2 tr(X_K Sigma_n) + 1/2 sum_i [m_i + ln|(H_K)_ii|]      (best G_i)

with ``H_K = Gamma^-1 + B' X_K B``. Every stabilising ``K`` has ``X_K >= P`` in the positive
semidefinite order, ``P`` the stabilising solution of the centralised DARE (the ``S`` of
:func:`fpd_control.dfpd`): ``X_K`` is the cost to go of ``K`` in the LQ problem whose optimal
cost to go is ``P``. Both terms are increasing in ``X_K``, so every such controller (any
sparsity, any gain) has

    D >= LB = c + 1/2 tr(P Sigma_n) + 1/2 sum_i [m_i + ln|Gamma_i^-1 + B_i' P B_i|],

which is ``D(K_central, G*)``, the centralised gain with the best block-diagonal covariance
``G*_i = inv(Gamma_i^-1 + B_i' P B_i)``: the bound is attained when the windows cover the
network. By Fischer's inequality ``sum_i ln|H_ii| >= ln|H|``, so ``LB >= D_central``, with
equality for a single subsystem. The computed bound is lowered by
:data:`ROUNDING_ALLOWANCE` of the magnitude of its terms, what rounding may have added.
"""

import numpy as np

from ..errors import FPDValueError, SizeLimitError
from ..numerics.node_covariance import NodeCovariance
from ..numerics.validation import as_int, nbytes_of
from .objective import StructuredProblem

__all__ = ["kl_lower_bound"]

#: The bound is lowered by this relative amount of the magnitude of its terms: the rounding
#: of the centralised Riccati solution ``P`` (accepted at a relative residual of at most
#: 1e-8, typically ~1e-14) and of the sums, and the relative accuracy (``tol = 1e-10``) of the
#: KL rates compared with it, so that ``D / LB - 1`` is never negative by rounding.
ROUNDING_ALLOWANCE = 1e-9


def _dense_bound(dist, problem, max_n):
    """``(tr(P Sigma_n), flat blocks B_i' P B_i)`` from the dense centralised DARE."""
    design = dist.centralised_design(max_n=max_n)
    P = design.S
    noise = problem.noise.toarray()
    B = problem.B.toarray()
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused by the caller
        trace = float(np.sum(P * noise))
    return trace, problem.block_values(B.T @ P @ B)


def _circulant_bound(dist, problem, structure):
    """The same from the DARE of every spatial frequency (block-circulant networks)."""
    from .circulant import CirculantDesign

    b, _, B, _, _ = structure
    noise = problem.noise
    if noise.kind != "diag" or np.any(noise.diagonal.reshape(-1, b) != noise.diagonal[:b]):
        return None
    design = CirculantDesign.from_distributed(dist, structure, noise_cov=noise.diagonal)
    P = design.riccati  # P_k, (N, b, b) Hermitian
    # tr(P Sigma_n) = sum_k tr(P_k diag(noise)): the block DFT is unitary
    trace = float(np.real(np.einsum("kpp,p->", P, noise.diagonal[:b])))
    # the diagonal block of the block-circulant P is the mean of the P_k
    P00 = np.real(P.mean(axis=0))
    block = B.T @ P00 @ B
    N = P.shape[0]
    m = B.shape[1]
    return trace, np.tile(block.ravel(), N)[: N * m * m]


def kl_lower_bound(dist, *, noise_cov=None, max_n=1500):
    """The lower bound ``LB`` of the module docstring for ``dist``'s actuators and ideals.

    Parameters
    ----------
    dist : DistributedFPD
    noise_cov : optional
        Plant noise covariance (default ``Sigma``).
    max_n : int
        Largest network whose centralised DARE is solved densely; larger spatially
        invariant networks (block-circulant, identical blocks) use one small DARE per
        spatial frequency.

    Returns
    -------
    float

    Raises
    ------
    SizeLimitError
        ``n > max_n`` and the network is not spatially invariant.
    FPDValueError
        The bound overflows (e.g. a noise covariance of 1e308).
    """
    max_n = as_int(max_n, "max_n", minimum=1)
    noise = None if noise_cov is None else NodeCovariance(noise_cov, "noise_cov", dist.n)
    problem = StructuredProblem.of(dist, noise)
    parts = None
    if dist.n > max_n:
        from .circulant import circulant_structure

        structure = circulant_structure(dist)
        if structure is not None:
            parts = _circulant_bound(dist, problem, structure)
        if parts is None:
            raise SizeLimitError(
                f"lower_bound() needs the centralised Riccati solution: n = {dist.n} exceeds "
                f"max_n = {max_n} (dense, O(n^3)), and the network is not spatially "
                "invariant (block-circulant with identical blocks and per-node noise)",
                nbytes=nbytes_of((dist.n, dist.n)) * 10,
                limit=nbytes_of((max_n, max_n)) * 10,
            )
    else:
        parts = _dense_bound(dist, problem, max_n)
    trace, BPB = parts
    H = problem.Gamma_inv_flat + BPB  # Gamma_i^-1 + B_i' P B_i
    with np.errstate(all="ignore"):
        inv = problem.blocks.inverse_and_logdet(H) if np.all(np.isfinite(H)) else None
    logdet = np.nan if inv is None else inv[1]
    m = problem.m
    # LB = c + 1/2 tr(P Sigma_n) + 1/2 sum_i (m_i + ln|Gamma_i^-1 + B_i' P B_i|)
    with np.errstate(over="ignore", invalid="ignore"):
        bound = float(problem.constant + 0.5 * trace + 0.5 * (m + logdet))
        size = abs(problem.constant) + 0.5 * (abs(trace) + m + abs(logdet))
        bound -= ROUNDING_ALLOWANCE * size  # what rounding may add to a rigorous bound
    if not np.isfinite(bound):
        raise FPDValueError(
            f"lower_bound() overflows (tr(P Sigma_n) = {trace:.3g}, sum of ln|H_ii| = "
            f"{logdet:.3g}): the noise covariance or the centralised cost to go P is too "
            "large for double precision"
        )
    return bound

"""The KL-divergence rate that FPD minimises, for any linear Gaussian randomised feedback.

:func:`kl_rate` evaluates it for a dense closed loop (a dense Lyapunov equation) and, for
sparse ones, through :func:`network_kl_rate`, which never forms an n x n array: networks of
10**5-10**6 nodes. The stationary covariances themselves are solved in
:mod:`~fpd_control.numerics.lyapunov`.
"""

from typing import NamedTuple

import numpy as np
import scipy.sparse

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, SizeLimitError
from .linalg import logdet_spd
from .lyapunov import TraceWeight, series_bound, series_trace, stationary_covariance
from .node_covariance import NodeCovariance
from .riccati import is_schur_stable
from .validation import (
    as_int,
    as_matrix,
    as_positive,
    as_real,
    as_sparse_matrix,
    as_vector,
    check_memory,
    spd_inverse,
)

#: Largest loop that :func:`network_kl_rate` solves densely (:func:`kl_rate`) when its series
#: has no contraction certificate (a dense Lyapunov solve of 1000 states takes seconds).
DENSE_FALLBACK_MAX_N = 1000

__all__ = [
    "kl_rate",
    "network_kl_rate",
    "stationary_covariance",
    "gaussian_kl_constant",
]


def gaussian_kl_constant(Sigma_inv, Sigma, noise_cov):
    """``½[tr(Σ⁻¹Σn) - n + ln|Σ| - ln|Σn|]``: KL of the plant noise to the ideal spread."""
    n = Sigma.shape[0]
    return 0.5 * (np.sum(Sigma_inv * noise_cov) - n + logdet_spd(Sigma) - logdet_spd(noise_cov))


def kl_rate(
    A,
    B,
    K,
    controller_cov,
    *,
    Sigma,
    Gamma,
    noise_cov=None,
    k0=None,
    ideal_state=None,
    ideal_input=None,
):
    """Stationary KL-divergence rate of a randomised linear feedback against the FPD ideal.

    The closed loop is ``x' = A x + B u + eta``, ``u ~ N(-K x + k0, controller_cov)``,
    ``eta ~ N(0, noise_cov)``; the ideal is ``N(ideal_state, Sigma) N(ideal_input, Gamma)``.

    Parameters
    ----------
    A : (n, n) array_like or scipy.sparse matrix
        State matrix of the plant.
    B : (n, m) array_like or scipy.sparse matrix
        Input matrix of the plant.
    K : (m, n) array_like or scipy.sparse matrix
        Mean gain of the controller (``E[u | x] = -K x + k0``).
    controller_cov : (m, m) array_like
        Covariance ``G`` of the controller (SPD).
    Sigma, Gamma : (n, n), (m, m) array_like
        Covariances of the ideal state and controller pdfs (SPD).
    noise_cov : (n, n) array_like, optional
        Plant noise covariance ``Σn`` (SPD); default ``Sigma``.
    k0 : (m,) array_like, optional
        Controller offset; default 0.
    ideal_state, ideal_input : (n,), (m,) array_like, optional
        Ideal means ``x_r``, ``u_r``; default 0.

    Returns
    -------
    float
        The expected per-step KL divergence ``D`` under the stationary state distribution;
        ``inf`` when ``A - B K`` is not Schur stable with the margin of
        :data:`fpd_control.numerics.riccati.STABILITY_MARGIN` (spectral radius above ``1 - 1e-8``).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Arguments that are not arrays of finite numbers of consistent shapes, covariances that
        are not SPD; ``A - B K``, ``B G B' + Σn``, the stationary covariance or the rate itself
        overflowing double precision (a number is never returned as NaN).

    Notes
    -----
    With ``Px = (A-BK) Px (A-BK)' + B G B' + Σn`` the stationary covariance and ``μx``,
    ``μu`` the stationary means (derived on the documentation's mathematics page),

    ``D = ½[tr(Σ⁻¹Σn) - n + ln|Σ| - ln|Σn|] + ½ tr(Σ⁻¹(Px - Σn)) + ½ (μx-x_r)'Σ⁻¹(μx-x_r)
    + ½[tr(Γ⁻¹G) - m + ln|Γ| - ln|G| + tr(Γ⁻¹ K Px K') + (μu-u_r)'Γ⁻¹(μu-u_r)]``.

    For dense arguments the Lyapunov equation is solved densely
    (:func:`stationary_covariance`: Smith's doubling in a balanced basis, with its residual
    checked; an :class:`~fpd_control.FPDWarning` gives the error bound when the check fails,
    an :class:`~fpd_control.FPDValueError` refuses when that bound is 100 % or more),
    O(n³) time and O(n²) memory. If ``A``, ``B``
    or ``K`` is ``scipy.sparse``, the rate is computed by :func:`network_kl_rate` (regulation
    only: no ``k0`` or ideal means), after a sparse stability certificate
    (:func:`fpd_control.numerics.stability.spectral_radius`): ``inf`` when the loop is not
    certified, and its tolerance ``1e-10`` holds rigorously or the rate is refused.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> d = fpd.fpd_design(A, B, Sigma=0.1 * np.eye(2), Gamma=[[0.5]])
    >>> D_opt = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=d.Sigma, Gamma=d.Gamma)
    >>> D_ideal_cov = fpd.kl_rate(A, B, d.K, d.Gamma, Sigma=d.Sigma, Gamma=d.Gamma)
    >>> bool(D_opt < D_ideal_cov)       # the paper's covariance Gamma is not optimal
    True
    >>> fpd.kl_rate(A, B, 0 * d.K, d.controller_cov, Sigma=d.Sigma, Gamma=d.Gamma)
    inf
    """
    if any(scipy.sparse.issparse(X) for X in (A, B, K)):
        if any(
            x is not None and np.any(np.asarray(x) != 0) for x in (k0, ideal_state, ideal_input)
        ):
            raise FPDArgumentError(
                "kl_rate of a sparse closed loop is for regulation: k0, "
                "ideal_state and ideal_input must be None or zero"
            )
        return _sparse_kl_rate(A, B, K, controller_cov, Sigma, Gamma, noise_cov)
    A = as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    n = A.shape[0]
    B = as_matrix(B, "B", (n, None))
    m = B.shape[1]
    K = as_matrix(K, "K", (m, n))
    G = as_matrix(controller_cov, "controller_cov", (m, m), spd=True)
    Sigma, Sigma_inv = spd_inverse(Sigma, "Sigma", n)
    Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", m)
    noise_cov = Sigma if noise_cov is None else as_matrix(noise_cov, "noise_cov", (n, n), spd=True)
    k0 = as_vector(k0, "k0", m)
    x_r = as_vector(ideal_state, "ideal_state", n)
    u_r = as_vector(ideal_input, "ideal_input", m)

    with np.errstate(over="ignore", invalid="ignore"):
        Acl = A - B @ K
        W = B @ G @ B.T + noise_cov
    if not (np.all(np.isfinite(Acl)) and np.all(np.isfinite(W))):
        raise FPDValueError(
            "A - B K or B controller_cov B' + noise_cov overflows: "
            "A, B, K or controller_cov is too large"
        )
    if not is_schur_stable(Acl)[0]:  # spectral radius above 1 - STABILITY_MARGIN
        return float("inf")
    pairs = ((Sigma, Sigma_inv), (Gamma, Gamma_inv))
    return _stable_loop_rate(Acl, W, B, K, G, pairs, noise_cov, (k0, x_r, u_r))


def _stable_loop_rate(Acl, W, B, K, G, pairs, noise_cov, means):
    """The rate of :func:`kl_rate` for the Schur-stable loop ``Acl`` itself (never
    re-formed from ``A = Acl + B K``, which cancels digits when ``B K`` is large), with
    ``W = B G B' + noise_cov``, ``pairs = ((Sigma, inv(Sigma)), (Gamma, inv(Gamma)))`` and
    ``means = (k0, x_r, u_r)``."""
    n, m = B.shape
    (Sigma, Sigma_inv), (Gamma, Gamma_inv) = pairs
    k0, x_r, u_r = means
    with np.errstate(over="ignore", invalid="ignore"):
        Px = stationary_covariance(Acl, W)  # Px = Acl Px Acl' + B G B' + Σn
    if not np.all(np.isfinite(Px)):
        raise FPDValueError(
            "the stationary state covariance overflows: the closed loop "
            "A - B K is too close to instability or the noise too large"
        )
    mu_x = np.linalg.solve(np.eye(n) - Acl, B @ k0)
    mu_u = -K @ mu_x + k0
    dx, du = mu_x - x_r, mu_u - u_r
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below
        # ½[tr(Σ⁻¹Σn) - n + ln|Σ| - ln|Σn|] + ½ tr(Σ⁻¹(Px - Σn)) + ½ (μx-x_r)'Σ⁻¹(μx-x_r)
        state = (
            gaussian_kl_constant(Sigma_inv, Sigma, noise_cov)
            + 0.5 * np.sum(Sigma_inv * (Px - noise_cov))
            + 0.5 * dx @ Sigma_inv @ dx
        )
        # ½[tr(Γ⁻¹G) - m + ln|Γ| - ln|G| + tr(Γ⁻¹ K Px K') + (μu-u_r)'Γ⁻¹(μu-u_r)]
        control_part = 0.5 * (
            np.sum(Gamma_inv * G)
            - m
            + logdet_spd(Gamma)
            - logdet_spd(G)
            + np.sum(Gamma_inv * (K @ Px @ K.T))
            + du @ Gamma_inv @ du
        )
        rate = float(state + control_part)
    if not np.isfinite(rate):
        raise FPDValueError(
            "the KL rate overflows: the stationary covariance or the noise covariance is "
            "too large for double precision (rescale the problem)"
        )
    return rate


def _sparse_kl_rate(A, B, K, controller_cov, Sigma, Gamma, noise_cov):
    """The sparse route of :func:`kl_rate`: validate, certify stability, then
    :func:`network_kl_rate`."""
    A = as_sparse_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    n = A.shape[0]
    B = as_sparse_matrix(B, "B", (n, None))
    K = as_sparse_matrix(K, "K", (B.shape[1], n))
    with np.errstate(over="ignore", invalid="ignore"):
        Acl = (A - B @ K).tocsr()
    if not np.all(np.isfinite(Acl.data)):
        raise FPDValueError("A - B K overflows: A, B or K is too large")
    from .stability import spectral_radius

    if not spectral_radius(Acl).stable:
        return float("inf")
    return network_kl_rate(Acl, B, K, controller_cov, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov)


# ---------------------------------------------------------------------------------------------
# network_kl_rate, in steps


class _NetworkProblem(NamedTuple):
    """The validated arguments of :func:`network_kl_rate`."""

    Acl: scipy.sparse.csr_matrix  # (n, n)
    B: scipy.sparse.csr_matrix  # (n, m)
    K: scipy.sparse.csr_matrix  # (m, n)
    Sigma: NodeCovariance  # ideal state covariance Σ
    noise: NodeCovariance  # plant noise Σn
    Gamma: NodeCovariance  # ideal controller covariance Γ
    G: NodeCovariance  # controller covariance


def _as_node_covariance(C, name, n):
    return C if isinstance(C, NodeCovariance) else NodeCovariance(C, name, n)


def _network_problem(Acl, B, K, controller_cov, Sigma, Gamma, noise_cov):
    """Validate the loop and the covariances; errors name the argument and what was
    expected."""
    Acl = as_sparse_matrix(Acl, "Acl")
    if Acl.shape[0] != Acl.shape[1]:
        raise FPDDimensionError(f"Acl must be square (the closed loop A - B K), got {Acl.shape}")
    n = Acl.shape[0]
    B = as_sparse_matrix(B, "B", (n, None))
    m = B.shape[1]
    K = as_sparse_matrix(K, "K", (m, n))
    Sigma = _as_node_covariance(Sigma, "Sigma", n)
    for C, name, size in ((noise_cov, "noise_cov", n), (Gamma, "Gamma", m)):
        if isinstance(C, NodeCovariance) and C.n != size:
            raise FPDDimensionError(f"{name} must be a covariance of {size} nodes, got {C.n}")
    noise = Sigma if noise_cov is None else _as_node_covariance(noise_cov, "noise_cov", n)
    Gamma = _as_node_covariance(Gamma, "Gamma", m)
    G = _as_node_covariance(controller_cov, "controller_cov", m)
    return _NetworkProblem(Acl, B, K, Sigma, noise, Gamma, G)


def _kl_constant(prob):
    """``½[ln|Σ| - ln|Σn| - n + tr(Γ⁻¹G) - m + ln|Γ| - ln|G|]``: the terms of the rate that
    do not depend on the stationary covariance."""
    n, m = prob.B.shape
    tr_GammaG = float(
        scipy.sparse.csr_matrix(prob.Gamma.inverse())
        .multiply(scipy.sparse.csr_matrix(prob.G.matrix()))
        .sum()
    )
    return 0.5 * (
        prob.Sigma.logdet()
        - prob.noise.logdet()
        - n
        + tr_GammaG
        - m
        + prob.Gamma.logdet()
        - prob.G.logdet()
    )


def _trace_weight(prob):
    """``Qt = Σ⁻¹ + K'Γ⁻¹K`` in its parts: ``tr(Qt Px) = tr(Σ⁻¹Px) + tr(Γ⁻¹ K Px K')``."""
    diag = 1.0 / prob.Sigma.diagonal if prob.Sigma.kind == "diag" else None
    Gamma_diag = 1.0 / prob.Gamma.diagonal if prob.Gamma.kind == "diag" else None
    return TraceWeight(
        scipy.sparse.csr_matrix(prob.Sigma.inverse()),
        prob.K,
        scipy.sparse.csr_matrix(prob.Gamma.inverse()),
        diag,
        Gamma_diag,
    )


def _noise_factor(prob):
    """A sparse ``F`` with ``F F' = W = B G B' + Σn``, one column per node when ``W``'s
    correlated groups factorise (grouped Cholesky), else ``[B chol(G), chol(Σn)]``: one
    column per noise source, which needs no condition number of ``W`` (noise sources many
    orders of magnitude apart)."""
    n = prob.Acl.shape[0]
    W = (
        prob.B @ scipy.sparse.csr_matrix(prob.G.matrix()) @ prob.B.T
        + scipy.sparse.csr_matrix(prob.noise.matrix())
    ).tocsr()
    offdiag = W - scipy.sparse.diags(W.diagonal())
    offdiag.eliminate_zeros()
    if offdiag.nnz == 0:  # diagonal: F = sqrt(W)
        return scipy.sparse.diags(np.sqrt(W.diagonal())).tocsr()
    try:
        return scipy.sparse.csr_matrix(
            NodeCovariance(W, "B controller_cov B' + noise_cov", n).factor()
        )
    except (SizeLimitError, FPDValueError):  # groups chained by shared actuators, or W
        # too ill-conditioned to factorise as one matrix: one column per noise
        return scipy.sparse.hstack(
            [
                prob.B @ scipy.sparse.csr_matrix(prob.G.factor()),
                scipy.sparse.csr_matrix(prob.noise.factor()),
            ]
        ).tocsr()


def _check_certified(bound):
    """Refuse a series without a contraction certificate
    (:func:`~fpd_control.numerics.lyapunov.series_bound`), saying why there is none."""
    if not bound.certified:
        raise FPDValueError(
            f"network_kl_rate cannot bound the truncation of its series: {bound.note}. The "
            f"loop is not (robustly) stable, or so non-normal that its powers grow for longer "
            f"than the bound can follow; above {DENSE_FALLBACK_MAX_N} nodes it is not solved "
            f"densely (the dense kl_rate takes O(n^3) time and O(n^2) memory)"
        )


def _dense_rate(prob, Acl):
    """:func:`kl_rate` of the validated network problem with dense arrays (``Acl`` the dense
    loop): for small stable loops whose series has no certificate."""
    B, K, G, noise = prob.B.toarray(), prob.K.toarray(), prob.G.toarray(), prob.noise.toarray()
    with np.errstate(over="ignore", invalid="ignore"):
        W = B @ G @ B.T + noise
    if not np.all(np.isfinite(W)):
        raise FPDValueError("B controller_cov B' + noise_cov overflows")
    n, m = B.shape
    pairs = tuple(
        spd_inverse(C.toarray(), name, k)
        for C, name, k in ((prob.Sigma, "Sigma", n), (prob.Gamma, "Gamma", m))
    )
    return _stable_loop_rate(Acl, W, B, K, G, pairs, noise, (np.zeros(m), np.zeros(n), np.zeros(m)))


def network_kl_rate(
    Acl,
    B,
    K,
    controller_cov,
    *,
    Sigma,
    Gamma,
    noise_cov=None,
    tol=1e-10,
    max_terms=10000,
    memory_limit=None,
    time_limit=300.0,
):
    """Stationary KL rate of a sparse stable closed loop, without dense n x n arrays.

    The loop is ``x' = Acl x + B eps + eta`` with the controller ``u = -K x + eps``,
    ``eps ~ N(0, controller_cov)``, ``eta ~ N(0, noise_cov)``, against the ideal
    ``N(0, Sigma) N(0, Gamma)`` (the regulation case of :func:`kl_rate`).

    Parameters
    ----------
    Acl : (n, n) scipy.sparse matrix (or array_like)
        The closed loop ``A - B K``, Schur stable (e.g. certified by
        :func:`fpd_control.numerics.stability.spectral_radius`); real and finite.
    B : (n, m) scipy.sparse matrix (or array_like)
        How the controller noise ``eps`` enters the plant.
    K : (m, n) scipy.sparse matrix (or array_like)
        Mean gain of the controller (its cost ``tr(Γ⁻¹ K Px K')`` enters the rate).
    controller_cov : float, (m,), (m, m) array_like or scipy.sparse
        Covariance ``G`` of the controller (block diagonal, e.g. one block per local
        controller).
    Sigma : float, (n,), (n, n) array_like or scipy.sparse
        Covariance of the ideal state pdf.
    Gamma : float, (m,), (m, m) array_like or scipy.sparse
        Covariance of the ideal controller pdf.
    noise_cov : float, (n,), (n, n) array_like or scipy.sparse, optional
        Plant noise covariance ``Σn``; default ``Sigma``.
    tol : float in [0, 1]
        Relative accuracy of ``tr(Qt Px)`` (see Notes); 0 sums a finite series to its end.
    max_terms : int
        Most terms of the series.
    memory_limit : int, optional
        Budget in bytes for the iterates (default 4 GiB).
    time_limit : float or None, default 300
        Seconds the series may take. Checked from the first terms on: a series whose
        estimated time exceeds it is refused at once, with the estimate (``None``: no limit).

    Returns
    -------
    float
        ``D``, with ``|D - D_exact| <= tol/2 tr(Qt Px)`` (Notes).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        An argument of the wrong kind, shape or value (complex, NaN/Inf, empty, not square,
        ``B``, ``K`` and the covariances of sizes that do not match); the message names it.
    FPDValueError
        No power of ``Acl`` contracts in a norm the bound can find (the loop is not stable,
        or its powers grow for longer than the bound follows) and the loop is not stable or
        has more than :data:`DENSE_FALLBACK_MAX_N` nodes (smaller stable ones are then solved
        densely by :func:`kl_rate`), or the series does not reach
        ``tol`` within ``max_terms`` (the message gives the bound reached and an estimate of
        the terms still needed).
    SizeLimitError
        The iterates would exceed ``memory_limit``, or the series ``time_limit`` (the message
        gives the estimate).

    Notes
    -----
    With ``W = B G B' + Σn = F F'`` (``F`` the Cholesky factor of ``W``'s correlated groups,
    sparse, one column per node; or ``[B chol(G), chol(Σn)]`` when the groups are too large
    or ``W`` too ill-conditioned to factorise as one matrix) and ``Qt = Σ⁻¹ + K' Γ⁻¹ K``,

    ``D = ½[ln|Σ| - ln|Σn| - n + tr(Γ⁻¹G) - m + ln|Γ| - ln|G|] + ½ tr(Qt Px)``,

    the rate of :func:`kl_rate`, and ``tr(Qt Px) = sum_j t_j`` with
    ``t_j = tr(Z_j' Qt Z_j)``, ``Z_j = Acl^j F`` (Smith's series of the stationary covariance
    ``Px``), computed by sparse products ``Z_{j+1} = Acl Z_j``
    (:func:`~fpd_control.numerics.lyapunov.series_trace`).

    Guarantee. First a certificate (:func:`~fpd_control.numerics.lyapunov.series_bound`):
    a power ``p`` and a norm ``||z||_d^2 = sum_i d_i z_i^2`` with
    ``||Acl^p z||_d <= c ||z||_d``, ``c < 1``: the Euclidean norm with
    ``c = sqrt(||Acl^p||_1 ||Acl^p||_inf)`` when some ``p <= 64`` gives ``c < 1``, else a
    diagonal weight from Collatz-Wielandt vectors of ``|Acl^p|`` (Schur's test), which
    follows the transient growth of a non-normal loop (a slow chain behind a fast node)
    that no unweighted norm of a power up to 64 can. With ``mu >= lambda_max(D^-½ Qt D^-½)``
    (Gershgorin) and ``u_j = ||Z_j||_d^2``, ``t_j <= mu u_j`` and ``u_{j+p} <= c^2 u_j``, so
    the terms from ``J`` on sum to at most
    ``b_J = mu c^2 / (1 - c^2) (u_{J-p} + ... + u_{J-1})``, and the series stops at the first
    ``J`` with ``b_J <= tol * sum_{j<J} t_j``: the relative truncation error of
    ``tr(Qt Px)`` is at most ``tol``, rigorously (up to the rounding of the sparse products),
    however non-normal the loop. On 2-D graphs a column of ``Z_j`` would fill in as
    ``j^2``; instead each sparse iterate drops its smallest entries (in that norm, whole
    binary orders of magnitude), and what a dropped ``d_k`` can still change in the sum
    (it reappears as ``Acl^i d_k`` in every later term) is bounded through the
    certificate's ``gain >= sum_i ||Acl^i||_d^2``: with ``a_k = sqrt(mu gain) ||d_k||_d``,
    ``|tr(Qt Px) - S| <= b_J + 2 sum_k a_k sqrt(S_{>=k} + b_J) + (sum_k a_k)^2`` (``S`` the
    sum computed, ``S_{>=k}`` its terms from ``k`` on). The drops are charged to at most
    half of ``tol`` of the sum, the series then stops when ``b_J`` plus that bound is at most
    ``tol * S``, so the total relative error of ``tr(Qt Px)`` is still at most ``tol``
    (:func:`~fpd_control.numerics.lyapunov.series_trace`). Without a certificate the rate
    is refused at once; a loop that contracts slowly (``c^(2/p)`` close to 1) may need more
    than ``max_terms`` terms, and the refusal estimates how many.

    Cost: on a loop whose coupling is local (rings, lattices, geometric graphs) the iterates
    stay sparse (the drops keep about 200 entries per column on a fitted 2-D lattice at the
    default ``tol``) and the cost is about ``n`` times the number of terms times the entries
    kept per column: about the time of the fit at ``10**5`` nodes on a fitted 2-D lattice or
    random geometric graph. On a small-world or scale-free graph the
    iterates fill in within a few terms (the covariance is dense to the accuracy asked for);
    a block of columns that is a quarter full continues as a dense array, in sub-blocks that
    fit the memory budget, and the cost becomes ``O(n^2)`` per term: seconds to a minute at
    ``10**4`` nodes, hours at ``10**5``, which ``time_limit`` refuses up front.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(200, 3.9, 0.33, sparse=True)
    >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(200) // 2, Gamma=0.1).fit()
    >>> dense = fpd.kl_rate(A.toarray(), dist.input_matrix().toarray(),
    ...                     dist.global_gain().toarray(),
    ...                     scipy.linalg.block_diag(*dist.controller_covs_),
    ...                     Sigma=1e-3 * np.eye(200), Gamma=0.1 * np.eye(100))
    >>> bool(abs(dist.kl_rate() - dense) <= 1e-9 * dense)
    True
    """
    tol = as_real(tol, "tol", 0.0, 1.0)
    max_terms = as_int(max_terms, "max_terms", minimum=1)
    if time_limit is not None:
        time_limit = as_positive(time_limit, "time_limit")
    check_memory(0, "network_kl_rate", memory_limit)  # validates memory_limit
    prob = _network_problem(Acl, B, K, controller_cov, Sigma, Gamma, noise_cov)
    bound = series_bound(prob.Acl)  # ||Acl^p z||_d <= c ||z||_d, c < 1
    if not bound.certified and prob.Acl.shape[0] <= DENSE_FALLBACK_MAX_N:
        Acl = prob.Acl.toarray()
        if is_schur_stable(Acl)[0]:  # too non-normal for the series' bound: solve densely
            return _dense_rate(prob, Acl)
    _check_certified(bound)
    # tr(Qt Px), Px = sum_j Acl^j F F' Acl'^j (Smith's series), to the relative tol
    result = series_trace(
        prob.Acl,
        _noise_factor(prob),
        _trace_weight(prob),
        bound,
        tol=tol,
        max_terms=max_terms,
        memory_limit=memory_limit,
        time_limit=time_limit,
    )
    # series_trace refuses a series that overflows
    # D = ½[ln|Σ| - ln|Σn| - n + tr(Γ⁻¹G) - m + ln|Γ| - ln|G|] + ½ tr(Qt Px)
    return float(_kl_constant(prob) + 0.5 * result.value)

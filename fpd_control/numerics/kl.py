"""The KL-divergence rate that FPD minimises, for any linear Gaussian randomised feedback.

:func:`kl_rate` evaluates it for a dense closed loop (a dense Lyapunov equation) and, for
sparse ones, through :func:`network_kl_rate`, which never forms an n x n array: networks of
10**5-10**6 nodes. The dense stationary covariance is solved in
:mod:`~fpd_control.numerics.lyapunov`.
"""

import time

import numpy as np
import scipy.sparse

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError, SizeLimitError
from .linalg import logdet_spd
from .lyapunov import stationary_covariance
from .node_covariance import NodeCovariance
from .riccati import is_schur_stable
from .validation import (
    DEFAULT_MEMORY_LIMIT,
    as_int,
    as_matrix,
    as_positive,
    as_sparse_matrix,
    as_vector,
    check_memory,
    spd_inverse,
)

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
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) array_like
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
    certified.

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
        return network_kl_rate(
            Acl, B, K, controller_cov, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov
        )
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
    with np.errstate(over="ignore", invalid="ignore"):
        Px = stationary_covariance(Acl, W)
    if not np.all(np.isfinite(Px)):
        raise FPDValueError(
            "the stationary state covariance overflows: the closed loop "
            "A - B K is too close to instability or the noise too large"
        )
    mu_x = np.linalg.solve(np.eye(n) - Acl, B @ k0)
    mu_u = -K @ mu_x + k0
    dx, du = mu_x - x_r, mu_u - u_r
    state = (
        gaussian_kl_constant(Sigma_inv, Sigma, noise_cov)
        + 0.5 * np.sum(Sigma_inv * (Px - noise_cov))
        + 0.5 * dx @ Sigma_inv @ dx
    )
    control_part = 0.5 * (
        np.sum(Gamma_inv * G)
        - m
        + logdet_spd(Gamma)
        - logdet_spd(G)
        + np.sum(Gamma_inv * (K @ Px @ K.T))
        + du @ Gamma_inv @ du
    )
    return float(state + control_part)


#: Columns of the noise factor iterated together by :func:`network_kl_rate`.
_COLUMN_BLOCK = 2**16
#: Fraction of stored entries above which a block of iterates continues as a dense array.
_DENSE_FILL = 0.25


def _as_node_covariance(C, name, n):
    return C if isinstance(C, NodeCovariance) else NodeCovariance(C, name, n)


def _power_norm_bound(Acl, fill_budget=2e7, max_power=64):
    """``(p, c)`` with ``||Acl^p||_2 <= c = sqrt(||Acl^p||_1 ||Acl^p||_inf)`` for the power
    ``p`` in 1, 2, 4, ... (within the fill budget) minimising ``c^(1/p)``; ``c`` may be >= 1."""
    M = Acl.tocsr()
    best_p, best_c, p = 1, np.inf, 1
    while True:
        absM = abs(M)
        with np.errstate(over="ignore"):  # norms beyond 1e308: c = inf, no bound
            c = float(np.sqrt(absM.sum(axis=0).max() * absM.sum(axis=1).max())) if M.nnz else 0.0
        if c ** (1.0 / p) < best_c ** (1.0 / best_p) or not np.isfinite(best_c):
            best_p, best_c = p, c
        if p >= max_power or M.nnz**2 / max(M.shape[0], 1) > fill_budget or c == 0:
            break
        M = M @ M
        p *= 2
        if M.nnz > fill_budget:
            break
    return best_p, best_c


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
    Acl : (n, n) scipy.sparse matrix
        The closed loop ``A - B K``, assumed Schur stable (e.g. certified by
        :func:`fpd_control.numerics.stability.spectral_radius`).
    B : (n, m) scipy.sparse matrix
    K : (m, n) scipy.sparse matrix
    controller_cov, Gamma : float, (m,), (m, m) array_like or scipy.sparse
        Controller and ideal controller covariances (block diagonal, e.g. one block per
        local controller).
    Sigma, noise_cov : float, (n,), (n, n) array_like or scipy.sparse
        Ideal state covariance and plant noise covariance (default ``Sigma``).
    tol : float
        Relative accuracy of the series for the stationary covariance (see Notes).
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

    Raises
    ------
    FPDValueError
        The series does not converge within ``max_terms`` (the loop is not stable).
    SizeLimitError
        The iterates would exceed ``memory_limit``, or the series ``time_limit`` (the message
        gives the estimate).

    Notes
    -----
    With ``W = B G B' + Σn = F F'`` (``F`` the Cholesky factor of ``W``'s correlated groups,
    sparse, one column per node) and
    ``Qt = Σ⁻¹ + K' Γ⁻¹ K``,

    ``D = ½[ln|Σ| - ln|Σn| - n + tr(Γ⁻¹G) - m + ln|Γ| - ln|G|] + ½ tr(Qt Px)``,

    the rate of :func:`kl_rate`, and ``tr(Qt Px) = sum_j t_j`` with
    ``t_j = tr(Z_j' Qt Z_j)``, ``Z_j = Acl^j F`` (Smith's series of the stationary covariance
    ``Px``), computed by sparse products ``Z_{j+1} = Acl Z_j``. When a power bound
    ``c < 1`` holds (below), entries below ``1e-17`` of the largest of an iterate are dropped
    (their effect is below ``1e-15`` relative); otherwise none are, since a strongly non-normal
    loop can amplify them by orders of magnitude in later terms.
    Guarantee: with ``u_j = ||Z_j||_F^2``, ``t_j <= ||Qt||_inf u_j`` and
    ``u_{j+p} <= c^2 u_j`` for ``c = sqrt(||Acl^p||_1 ||Acl^p||_inf) >= ||Acl^p||_2``; the
    series stops once the remaining terms are bounded by
    ``||Qt||_inf c^2 / (1 - c^2) (u_{J-p} + ... + u_{J-1}) <= tol * sum_{j<J} t_j``, a
    rigorous bound on the relative truncation error. If no power ``p <= 64`` within the
    fill budget has ``c < 1`` (a strongly non-normal loop), it stops when the terms' ratio
    extrapolates the remainder below ``tol`` over three consecutive terms (an estimate).

    Cost: on a loop whose coupling is local (rings, lattices, geometric graphs) the iterates
    stay sparse and the cost is about ``n`` times the number of terms times the nodes within
    reach of a column, seconds at ``10**5`` nodes. On a small-world or scale-free graph the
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
    Acl = scipy.sparse.csr_matrix(Acl)
    n = Acl.shape[0]
    B = scipy.sparse.csr_matrix(B)
    K = scipy.sparse.csr_matrix(K)
    m = B.shape[1]
    tol = float(tol)
    max_terms = as_int(max_terms, "max_terms", minimum=1)
    if time_limit is not None:
        time_limit = as_positive(time_limit, "time_limit")
    Sigma = _as_node_covariance(Sigma, "Sigma", n)
    noise = Sigma if noise_cov is None else _as_node_covariance(noise_cov, "noise_cov", n)
    Gamma = _as_node_covariance(Gamma, "Gamma", m)
    G = _as_node_covariance(controller_cov, "controller_cov", m)
    Sigma_inv = scipy.sparse.csr_matrix(Sigma.inverse())
    Gamma_inv = scipy.sparse.csr_matrix(Gamma.inverse())
    Qt = (Sigma_inv + K.T @ Gamma_inv @ K).tocsr()  # Σ⁻¹ + K'Γ⁻¹K
    lam_Q = float(abs(Qt).sum(axis=1).max())  # >= lambda_max(Qt)
    # W = B G B' + Σn = F F': one column per node (a grouped Cholesky factor of W)
    W = (
        B @ scipy.sparse.csr_matrix(G.matrix()) @ B.T + scipy.sparse.csr_matrix(noise.matrix())
    ).tocsr()
    try:
        F = scipy.sparse.csr_matrix(
            NodeCovariance(W, "B controller_cov B' + noise_cov", n).factor()
        )
    except SizeLimitError:  # groups chained by shared actuators: one column per noise
        F = scipy.sparse.hstack(
            [B @ scipy.sparse.csr_matrix(G.factor()), scipy.sparse.csr_matrix(noise.factor())]
        ).tocsr()
    # tr(Z' Qt Z) = tr(Z' Σ⁻¹ Z) + tr((KZ)' Γ⁻¹ (KZ)); with a diagonal Σ the first term is a
    # weighted sum of squares of Z's entries
    diag_inv = 1.0 / Sigma.diagonal if Sigma.kind == "diag" else None

    def trace_Qt(Z):
        KZ = K @ Z
        t = float(KZ.multiply(Gamma_inv @ KZ).sum())
        if diag_inv is not None:
            rows = np.repeat(np.arange(n), np.diff(Z.indptr))
            return t + float(np.dot(Z.data * Z.data, diag_inv[rows]))
        return t + float(Z.multiply(Sigma_inv @ Z).sum())

    p, c = _power_norm_bound(Acl)
    rigorous = c < 1

    def trace_dense(Z):
        KZ = K @ Z
        t = float(np.sum(KZ * (Gamma_inv @ KZ)))
        if diag_inv is not None:
            return t + float(np.dot(diag_inv, np.einsum("ij,ij->i", Z, Z)))
        return t + float(np.sum(Z * (Sigma_inv @ Z)))

    start = time.perf_counter()
    n_cols = F.shape[1]

    def check_time(j, done, width, fraction):
        """Refuse a series whose time, extrapolated from the columns done and the fraction of
        the current block's terms done, exceeds the limit."""
        if time_limit is None:
            return
        elapsed = time.perf_counter() - start
        if elapsed < min(1.0, time_limit / 10):  # too early to extrapolate
            return
        estimate = elapsed * n_cols / max(done + width * fraction, 1)
        if estimate > time_limit or elapsed > time_limit:
            raise SizeLimitError(
                f"network_kl_rate would take about {estimate:.0f} s (term {j}, {done + width} "
                f"of {n_cols} noise columns in {elapsed:.0f} s), more than time_limit = "
                f"{time_limit:g} s: the iterates Acl^j F have filled in (a small-world or "
                f"scale-free graph, whose stationary covariance is dense); raise time_limit or "
                f"use the dense kl_rate for n up to a few thousand"
            )

    def series(Z, done, j0=0):
        """``sum_{j >= j0} tr(Z_j' Qt Z_j)`` for one block of columns (``Z = Z_j0``), to the
        relative ``tol``; ``done`` columns of ``F`` are finished before this block."""
        total, u_recent, t_recent = 0.0, [], []
        width = Z.shape[1]
        for j in range(j0, max_terms):
            dense = isinstance(Z, np.ndarray)
            if not dense and Z.nnz > _DENSE_FILL * Z.shape[0] * width:
                # filled in: a dense block is cheaper; split it to fit the memory budget
                # (Z, Acl Z, K Z and a product in flight: 4 arrays of n x width doubles)
                limit = DEFAULT_MEMORY_LIMIT if memory_limit is None else memory_limit
                sub = max(1, int(limit // (4 * 8 * n)))
                if sub < width:
                    Zc = Z.tocsc()
                    # each sub-block's tail is bounded against its own terms from j on, which
                    # only makes the stopping test stricter
                    return total + sum(
                        series(Zc[:, lo : lo + sub].toarray(), done + lo, j)
                        for lo in range(0, width, sub)
                    )
                Z, dense = Z.toarray(), True
            if dense:
                check_memory(
                    32 * Z.size, f"network_kl_rate (dense block of {width} columns)", memory_limit
                )
                t_j = trace_dense(Z)  # tr(Z_j' Qt Z_j)
                u_j = float(np.vdot(Z, Z))  # ||Z_j||_F^2
            else:
                check_memory(
                    16 * Z.nnz, f"network_kl_rate (term {j}: {Z.nnz} stored entries)", memory_limit
                )
                t_j = trace_Qt(Z)
                u_j = float(np.dot(Z.data, Z.data))
            total += t_j
            u_recent.append(u_j)
            t_recent.append(t_j)
            if rigorous and len(u_recent) >= p:
                tail = lam_Q * c * c / (1 - c * c) * sum(u_recent[-p:])
                if tail <= tol * total:
                    return total
            elif not rigorous and len(t_recent) >= 4:
                r = [
                    t_recent[-k] / t_recent[-k - 1] if t_recent[-k - 1] > 0 else 0.0
                    for k in (1, 2, 3)
                ]
                if all(0 <= x < 1 for x in r) and t_j * max(r) / (1 - max(r)) <= tol * total:
                    return total
            if not np.isfinite(total):
                return total
            # the terms still needed, from the tail bound's decay by c^2 every p terms
            k = j - j0 + 1
            fraction = 0.5
            if rigorous and len(u_recent) >= p and c > 0 and np.isfinite(tail):
                ratio = tol * total / tail
                if 0 < ratio < 1:
                    fraction = k / (k + p * np.log(ratio) / np.log(c * c))
            check_time(j, done, width, fraction)
            Z = Acl @ Z  # Z_{j+1} = Acl Z_j
            if not dense:
                Z = Z.tocsr()
                if rigorous and Z.nnz:
                    # drop what is below rounding; not without a power bound < 1: a strongly
                    # non-normal loop amplifies the dropped entries in later terms
                    Z.data[np.abs(Z.data) < 1e-17 * np.abs(Z.data).max()] = 0.0
                    Z.eliminate_zeros()
        raise FPDValueError(
            f"the stationary covariance series did not converge within "
            f"max_terms = {max_terms} terms: the loop is not (robustly) "
            f"stable"
        )

    # the columns are independent: blocks of them bound the memory of the iterates
    Fc = F.tocsc()
    total = 0.0
    for lo in range(0, Fc.shape[1], _COLUMN_BLOCK):
        total += series(Fc[:, lo : lo + _COLUMN_BLOCK].tocsr(), lo)
    if not np.isfinite(total):
        raise FPDValueError(
            "the stationary covariance overflows: the closed loop is too close "
            "to instability or the noise too large"
        )
    tr_GammaG = float(Gamma_inv.multiply(scipy.sparse.csr_matrix(G.matrix())).sum())
    const = Sigma.logdet() - noise.logdet() - n + tr_GammaG - m + Gamma.logdet() - G.logdet()
    return float(0.5 * const + 0.5 * total)

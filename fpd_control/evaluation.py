"""The KL-divergence rate that FPD minimises, for any linear Gaussian randomised feedback."""

import numpy as np
import scipy.linalg

from ._validation import as_matrix, as_vector, spd_inverse, symmetrize
from .errors import FPDDimensionError, FPDValueError
from .riccati import is_schur_stable

__all__ = ["kl_rate", "stationary_covariance", "gaussian_kl_constant", "logdet_spd"]


def logdet_spd(M):
    """``ln |M|`` of a symmetric positive definite matrix, from its Cholesky factor."""
    return 2.0 * np.sum(np.log(np.diag(scipy.linalg.cholesky(M, lower=True))))


def gaussian_kl_constant(Sigma_inv, Sigma, noise_cov):
    """``½[tr(Σ⁻¹Σn) - n + ln|Σ| - ln|Σn|]``: KL of the plant noise to the ideal spread."""
    n = Sigma.shape[0]
    return 0.5 * (np.sum(Sigma_inv * noise_cov) - n + logdet_spd(Sigma) - logdet_spd(noise_cov))


def stationary_covariance(Acl, W):
    """Stationary covariance ``X = Acl X Acl' + W`` of a Schur-stable loop (dense)."""
    return symmetrize(scipy.linalg.solve_discrete_lyapunov(Acl, W))


def kl_rate(A, B, K, controller_cov, *, Sigma, Gamma, noise_cov=None, k0=None,
            ideal_state=None, ideal_input=None):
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
        :data:`fpd_control.riccati.STABILITY_MARGIN` (spectral radius above ``1 - 1e-8``).

    Notes
    -----
    With ``Px = (A-BK) Px (A-BK)' + B G B' + Σn`` the stationary covariance and ``μx``,
    ``μu`` the stationary means (``shared/design/math.md`` §3),

    ``D = ½[tr(Σ⁻¹Σn) - n + ln|Σ| - ln|Σn|] + ½ tr(Σ⁻¹(Px - Σn)) + ½ (μx-x_r)'Σ⁻¹(μx-x_r)
    + ½[tr(Γ⁻¹G) - m + ln|Γ| - ln|G| + tr(Γ⁻¹ K Px K') + (μu-u_r)'Γ⁻¹(μu-u_r)]``.

    The Lyapunov equation is solved densely (``scipy.linalg.solve_discrete_lyapunov``),
    O(n³) time and O(n²) memory.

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
        raise FPDValueError("A - B K or B controller_cov B' + noise_cov overflows: "
                            "A, B, K or controller_cov is too large")
    if not is_schur_stable(Acl)[0]:         # spectral radius above 1 - STABILITY_MARGIN
        return float("inf")
    with np.errstate(over="ignore", invalid="ignore"):
        Px = stationary_covariance(Acl, W)
    if not np.all(np.isfinite(Px)):
        raise FPDValueError("the stationary state covariance overflows: the closed loop "
                            "A - B K is too close to instability or the noise too large")
    mu_x = np.linalg.solve(np.eye(n) - Acl, B @ k0)
    mu_u = -K @ mu_x + k0
    dx, du = mu_x - x_r, mu_u - u_r
    state = (gaussian_kl_constant(Sigma_inv, Sigma, noise_cov)
             + 0.5 * np.sum(Sigma_inv * (Px - noise_cov)) + 0.5 * dx @ Sigma_inv @ dx)
    control_part = 0.5 * (np.sum(Gamma_inv * G) - m + logdet_spd(Gamma) - logdet_spd(G)
                          + np.sum(Gamma_inv * (K @ Px @ K.T)) + du @ Gamma_inv @ du)
    return float(state + control_part)

"""Global fully probabilistic design (FPD) of linear Gaussian randomised controllers.

The plant is ``x' = A x + B u + eta``, ``eta ~ N(0, noise_cov)``; the ideal closed loop is
``I_s(x'|u, x) = N(ideal_state, Sigma)`` and ``I_c(u|x) = N(ideal_input, Gamma)``. FPD
chooses the randomised controller ``c(u|x)`` minimising the Kullback-Leibler divergence
between the closed-loop joint pdf and the ideal one (Herzallah, eqs 3-7). For this model the
optimum is Gaussian, ``c*(u|x) = N(-K x + k0, controller_cov)``, and its Riccati equation is
the ordinary discrete algebraic Riccati equation (DARE) with weights ``Q = inv(Sigma)``,
``R = inv(Gamma)``, solved here by :func:`control.dare` (see ``shared/design/math.md`` §1-2).
"""

import dataclasses
import zipfile

import control
import numpy as np

from ._validation import (
    as_matrix,
    as_vector,
    check_option,
    parse_system,
    spd_inverse,
    symmetrize,
)
from .errors import FPDArgumentError, FPDValueError
from .evaluation import gaussian_kl_constant, logdet_spd
from .riccati import check_stabilisable, solve_riccati  # noqa: F401 (check_stabilisable: kept importable from here)

__all__ = ["dfpd", "fpd_design", "FPDDesign", "controller_covariance"]

METHODS = (None, "slycot", "scipy")


def controller_covariance(R, B, P):
    """Covariance of the optimal randomised controller, ``inv(R + B' P B)``.

    The one place the package computes ``Gamma* = inv(inv(Gamma) + B' P B)``: for the global
    design (:func:`fpd_design`, every step of a finite horizon) and for the local designs of
    :class:`fpd_control.DistributedFPD`, one problem or a stack of them.

    Parameters
    ----------
    R : (m, m) or (N, m, m) array_like
        Precision ``inv(Gamma)`` of the ideal controller pdf (symmetric positive definite).
    B : (n, m) or (N, n, m) array_like
        Input matrix.
    P : (n, n) or (N, n, n) array_like
        Riccati solution ``S`` (symmetric positive semi-definite).

    Returns
    -------
    (m, m) or (N, m, m) ndarray
        ``Gamma*`` (each exactly symmetric).

    Notes
    -----
    The optimal controller pdf is ``c*(u | x) ∝ I_c(u) exp(-beta(u, x))`` with ``beta``
    quadratic in ``u`` (paper eqs 18-21, ``shared/design/math.md`` §2), so its precision is
    ``H = inv(Gamma) + B' P B`` and its covariance ``inv(H)``. ``H`` is symmetrised before it
    is inverted (LU, batched over the stack) and the inverse after.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> from fpd_control.design import controller_covariance
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> d = fpd.fpd_design(A, B, Sigma=0.1 * np.eye(2), Gamma=[[0.5]])
    >>> G = controller_covariance(np.linalg.inv(d.Gamma), B, d.S)
    >>> Gs = controller_covariance(np.stack([[[2.0]]] * 3), np.stack([B] * 3), np.stack([d.S] * 3))
    >>> bool(np.array_equal(G, d.controller_cov) and np.allclose(Gs, G, rtol=1e-15, atol=0))
    True
    """
    R, B, P = (np.asarray(X, dtype=float) for X in (R, B, P))
    H = symmetrize(R + np.swapaxes(B, -1, -2) @ P @ B)        # Γ*⁻¹ = Γ⁻¹ + BᵀPB
    return symmetrize(np.linalg.inv(H))


def _design_inputs(func, args):
    """Shared front end of dfpd/fpd_design: system, Sigma, Gamma validated."""
    A, B, dt, (Sigma, Gamma) = parse_system(args, 2, func)
    n, m = B.shape
    Sigma, Sigma_inv = spd_inverse(Sigma, "Sigma", n)
    Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", m)
    return A, B, dt, Sigma, Sigma_inv, Gamma, Gamma_inv


def dfpd(*args, method=None):
    """Fully probabilistic design of a discrete-time linear Gaussian regulator.

    A drop-in for :func:`control.dlqr`: ``K, S, E = dfpd(sys, Sigma, Gamma)`` or
    ``dfpd(A, B, Sigma, Gamma)``. The optimal randomised controller is
    ``u ~ N(-K x, inv(inv(Gamma) + B' S B))`` (use :func:`fpd_design` for the covariance,
    the KL rate and the rest of the design).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant ``x' = A x + B u + noise``. Alternatively pass ``A, B``.
    A : (n, n) array_like
    B : (n, m) array_like
    Sigma : (n, n) array_like
        Covariance of the ideal state pdf ``N(0, Sigma)`` (symmetric positive definite).
    Gamma : (m, m) array_like
        Covariance of the ideal controller pdf ``N(0, Gamma)`` (symmetric positive definite).
    method : {None, 'slycot', 'scipy'}, optional
        Riccati solver, passed to :func:`control.dare` (default: slycot if installed).

    Returns
    -------
    K : (m, n) ndarray
        Mean state-feedback gain, ``E[u | x] = -K x`` (the paper's ``C = -K``).
    S : (n, n) ndarray
        Riccati solution ``S = M + inv(Sigma)`` (the paper's ``M`` is ``S - inv(Sigma)``).
    E : (n,) ndarray
        Eigenvalues of the mean closed loop ``A - B K``.

    Raises
    ------
    FPDArgumentError
        Continuous-time or non-state-space ``sys``, unknown ``method``.
    FPDDimensionError
        Matrices of incompatible shapes.
    FPDValueError
        NaN/Inf entries, ``Sigma`` or ``Gamma`` not symmetric positive definite.
    NotStabilizableError
        ``(A, B)`` has an unstable eigenvalue that ``B`` cannot move.

    Notes
    -----
    The paper's stationary equations (22)-(23) in ``M`` are the DARE

    ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``,  ``Q = inv(Sigma)``,  ``R = inv(Gamma)``,

    in ``P = M + inv(Sigma)``, so ``dfpd`` returns exactly
    ``control.dlqr(A, B, inv(Sigma), inv(Gamma))`` (with the inverses symmetrised, which
    python-control's symmetry check requires).

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> Sigma, Gamma = 0.1 * np.eye(2), np.array([[0.5]])
    >>> K, S, E = fpd.dfpd(A, B, Sigma, Gamma)
    >>> K_lqr, S_lqr, E_lqr = control.dlqr(A, B, np.linalg.inv(Sigma), np.linalg.inv(Gamma))
    >>> bool(np.allclose(K, K_lqr) and np.all(np.abs(E) < 1))
    True
    """
    check_option(method, "method", METHODS)
    A, B, _, _, Sigma_inv, _, Gamma_inv = _design_inputs("dfpd", args)
    K, S, E = solve_riccati(A, B, Sigma_inv, Gamma_inv, method=method)
    return K, S, E


# ---------------------------------------------------------------------------------------------
# The full design


def _readonly(x):
    if isinstance(x, np.ndarray):
        x = x.copy()
        x.flags.writeable = False
        x = x.view()  # a view of a read-only base: its WRITEABLE flag cannot be set back
    return x


_ARRAY_FIELDS = ("A", "B", "Sigma", "Gamma", "noise_cov", "ideal_state", "ideal_input",
                 "K", "k0", "S", "M", "E", "controller_cov")
_SCALAR_FIELDS = ("kl_rate", "horizon", "method", "dt")
_FILE_TAG = "fpd_control.FPDDesign"
_FILE_VERSION = 1


@dataclasses.dataclass(frozen=True, eq=False)
class FPDDesign:
    """An immutable fully probabilistic design, as returned by :func:`fpd_design`.

    The optimal randomised controller is ``c*(u | x) = N(-K x + k0, controller_cov)``.

    Attributes
    ----------
    A, B : (n, n), (n, m) ndarray
        The plant the design was made for.
    Sigma, Gamma : (n, n), (m, m) ndarray
        Covariances of the ideal state and ideal controller pdfs.
    noise_cov : (n, n) ndarray
        Covariance of the plant noise (used only by ``kl_rate``).
    ideal_state, ideal_input : (n,), (m,) ndarray
        Means of the ideal pdfs (zero for regulation).
    K : (m, n) ndarray, or (H, m, n) for a finite horizon
        Mean gain, ``E[u | x] = -K x + k0``.
    k0 : (m,) ndarray, or (H, m)
        Feedforward offset.
    S : (n, n) ndarray, or (H, n, n)
        Riccati solution ``S = M + inv(Sigma)``.
    M : (n, n) ndarray, or (H, n, n)
        The paper's cost-to-go matrix ``M = S - inv(Sigma)`` (eq 24). For a finite horizon
        ``M[t]`` is the matrix of the cost-to-go from ``t + 1`` on, so ``M[H-1] = 0``.
    E : (n,) ndarray, or (H, n)
        Eigenvalues of ``A - B K``.
    controller_cov : (m, m) ndarray, or (H, m, m)
        Covariance of the optimal controller, ``inv(inv(Gamma) + B' S B)``.
    kl_rate : float
        Stationary KL-divergence rate per step of the optimal closed loop
        (``nan`` for a finite horizon).
    horizon : int or None
        ``None`` for the stationary (infinite-horizon) design.
    method : str or None
        Riccati solver used.
    dt : float or True
        Time step of the plant (``True``: discrete, unspecified).
    """

    A: np.ndarray
    B: np.ndarray
    Sigma: np.ndarray
    Gamma: np.ndarray
    noise_cov: np.ndarray
    ideal_state: np.ndarray
    ideal_input: np.ndarray
    K: np.ndarray
    k0: np.ndarray
    S: np.ndarray
    M: np.ndarray
    E: np.ndarray
    controller_cov: np.ndarray
    kl_rate: float
    horizon: int | None = None
    method: str | None = None
    dt: float | bool = True

    def __post_init__(self):
        for name in _ARRAY_FIELDS:
            object.__setattr__(self, name, _readonly(np.asarray(getattr(self, name))))

    @property
    def nstates(self):
        """Number of states ``n``."""
        return self.A.shape[0]

    @property
    def ninputs(self):
        """Number of inputs ``m``."""
        return self.B.shape[1]

    @property
    def stationary(self):
        """True for the infinite-horizon (time-invariant) design."""
        return self.horizon is None

    def __eq__(self, other):
        if not isinstance(other, FPDDesign):
            return NotImplemented
        return all(np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
                   for f in _ARRAY_FIELDS) and all(
            _scalar_equal(getattr(self, f), getattr(other, f)) for f in _SCALAR_FIELDS)

    __hash__ = None

    def __repr__(self):
        kind = "stationary" if self.stationary else f"horizon={self.horizon}"
        return (f"FPDDesign(n={self.nstates}, m={self.ninputs}, {kind}, "
                f"kl_rate={self.kl_rate:.6g})")

    def save(self, path):
        """Write the design to a ``.npz`` file (plain arrays, no pickle).

        Examples
        --------
        >>> import numpy as np, os, tempfile
        >>> import fpd_control as fpd
        >>> d = fpd.fpd_design(np.array([[1.2]]), np.array([[1.0]]), Sigma=1.0, Gamma=1.0)
        >>> path = os.path.join(tempfile.mkdtemp(), "design.npz")
        >>> d.save(path)
        >>> fpd.FPDDesign.load(path) == d
        True
        """
        data = {name: getattr(self, name) for name in _ARRAY_FIELDS}
        data["kl_rate"] = np.float64(self.kl_rate)
        data["horizon"] = np.int64(-1 if self.horizon is None else self.horizon)
        data["method"] = np.str_("" if self.method is None else self.method)
        data["dt"] = np.float64(np.nan if self.dt is True else self.dt)
        data["__tag__"] = np.str_(_FILE_TAG)
        data["__version__"] = np.int64(_FILE_VERSION)
        with open(path, "wb") as f:  # np.savez(path) would append ".npz" to other names
            np.savez(f, **data)

    @classmethod
    def load(cls, path):
        """Read a design written by :meth:`save`; every field equals the saved one.

        Raises
        ------
        FPDValueError
            The file is missing, truncated, or not an ``FPDDesign`` file.
        """
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
            raise FPDValueError(f"path {str(path)!r} is not a readable FPDDesign file "
                                f"({type(exc).__name__}: {exc})") from None
        if str(data.get("__tag__", "")) != _FILE_TAG:
            raise FPDValueError(f"path {str(path)!r} is not an FPDDesign file")
        missing = [k for k in _ARRAY_FIELDS + _SCALAR_FIELDS if k not in data]
        if missing:
            raise FPDValueError(f"FPDDesign file {str(path)!r} lacks fields {missing}")
        try:
            horizon = int(data["horizon"])
            method = str(data["method"])
            dt = float(data["dt"])
            kl = float(data["kl_rate"])
        except (TypeError, ValueError) as exc:
            raise FPDValueError(f"FPDDesign file {str(path)!r} has a malformed scalar field "
                                f"({type(exc).__name__}: {exc})") from None
        return cls(**{k: data[k] for k in _ARRAY_FIELDS},
                   kl_rate=kl,
                   horizon=None if horizon < 0 else horizon,
                   method=method or None,
                   dt=True if np.isnan(dt) else dt)


def _scalar_equal(a, b):
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return (a is True) == (b is True) and a == b


def fpd_design(sys_or_A, B=None, Sigma=None, Gamma=None, *, noise_cov=None, ideal_state=None,
               ideal_input=None, horizon=None, method=None):
    """Fully probabilistic design of the optimal randomised controller.

    Parameters
    ----------
    sys_or_A : control.StateSpace or (n, n) array_like
        Discrete-time plant ``x' = A x + B u + eta``, or its matrix ``A``. With a system,
        ``fpd_design(sys, Sigma, Gamma)`` also works.
    B : (n, m) array_like
        Input matrix (only with ``A``).
    Sigma : (n, n) array_like
        Covariance of the ideal state pdf ``N(ideal_state, Sigma)`` (SPD).
    Gamma : (m, m) array_like
        Covariance of the ideal controller pdf ``N(ideal_input, Gamma)`` (SPD).
    noise_cov : (n, n) array_like, optional
        Covariance of the plant noise ``eta`` (SPD); default ``Sigma``, as in the paper.
        The controller does not depend on it, the KL rate does.
    ideal_state : (n,) array_like, optional
        Mean ``x_r`` of the ideal state pdf; default 0 (regulation).
    ideal_input : (m,) array_like, optional
        Mean ``u_r`` of the ideal controller pdf; default 0.
    horizon : int, optional
        Finite horizon ``H``: a time-varying design with ``M_H = 0``. Default: stationary.
    method : {None, 'slycot', 'scipy'}, optional
        Riccati solver for the stationary design, passed to :func:`control.dare`.

    Returns
    -------
    FPDDesign
        The design; ``design.controller_cov`` is the optimal controller's covariance.

    Notes
    -----
    The optimal controller is (``shared/design/math.md`` §2)

    ``c*(u | x) = N(-K x + k0, inv(inv(Gamma) + B' S B))``.

    The paper (eqs 18, 21) writes its covariance as ``Gamma``; that is the covariance of the
    *ideal* controller pdf ``I_c``. The minimiser of the KL divergence is
    ``c* ∝ I_c exp(-beta)`` with ``beta`` quadratic in ``u``, whose covariance
    ``inv(inv(Gamma) + B' S B)`` is strictly smaller than ``Gamma``. This function follows
    the mathematics, and :func:`fpd_control.kl_rate` confirms that ``(K, controller_cov)``
    minimises the KL rate among linear Gaussian controllers while ``(K, Gamma)`` does not.

    With ``P = S`` and ``H = inv(Gamma) + B' P B``: ``K = H^-1 B' P A`` and
    ``k0 = H^-1 (inv(Gamma) u_r + B'(inv(Sigma) x_r + h))`` where ``h`` solves
    ``(I - (A - BK)') h = (A - BK)' inv(Sigma) x_r - K' inv(Gamma) u_r``. The stationary KL
    rate at the optimum is

    ``D* = ½[tr(Σ⁻¹Σn) - n + ln|Σ|/|Σn|] + ½ tr(M Σn) + ½ ln|I + Γ B'PB|
    + ½ x_r'Σ⁻¹x_r + ½ u_r'Γ⁻¹u_r - ½ k0' H k0``.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> d = fpd.fpd_design(A, B, Sigma=0.1 * np.eye(2), Gamma=[[0.5]])
    >>> bool(d.controller_cov[0, 0] < 0.5)   # the optimum is tighter than the ideal Gamma
    True
    >>> D = fpd.kl_rate(A, B, d.K, d.controller_cov, Sigma=d.Sigma, Gamma=d.Gamma)
    >>> bool(np.isclose(D, d.kl_rate))
    True
    """
    check_option(method, "method", METHODS)
    if isinstance(sys_or_A, control.LTI) or isinstance(sys_or_A, control.InputOutputSystem):
        if B is not None and Gamma is None:  # fpd_design(sys, Sigma, Gamma)
            B, Sigma, Gamma = None, B, Sigma
        if B is not None:
            raise FPDArgumentError("B must not be given with a system sys")
        args = (sys_or_A, Sigma, Gamma)
    else:
        args = (sys_or_A, B, Sigma, Gamma)
    if Sigma is None or Gamma is None:
        raise FPDArgumentError("fpd_design() needs Sigma and Gamma")
    A, B, dt, Sigma, Sigma_inv, Gamma, Gamma_inv = _design_inputs("fpd_design", args)
    n, m = B.shape
    dt = True if dt is None or dt is True else float(dt)
    if noise_cov is None:
        noise_cov = Sigma
    else:
        noise_cov = as_matrix(noise_cov, "noise_cov", (n, n), spd=True)
    x_r = as_vector(ideal_state, "ideal_state", n)
    u_r = as_vector(ideal_input, "ideal_input", m)
    common = dict(A=A, B=B, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov, ideal_state=x_r,
                  ideal_input=u_r, method=method, dt=dt)
    if horizon is not None:
        return _finite_horizon(horizon, Sigma_inv, Gamma_inv, common)

    K, P, E = solve_riccati(A, B, Sigma_inv, Gamma_inv, method=method)
    controller_cov = controller_covariance(Gamma_inv, B, P)    # Γ* = H⁻¹
    M = P - Sigma_inv
    # Offsets for non-zero ideal means (math.md §2); both vanish for regulation.
    if np.any(x_r) or np.any(u_r):
        Acl = A - B @ K
        h = np.linalg.solve(np.eye(n) - Acl.T, Acl.T @ (Sigma_inv @ x_r) - K.T @ (Gamma_inv @ u_r))
        Hk0 = Gamma_inv @ u_r + B.T @ (Sigma_inv @ x_r + h)   # H k0
        k0 = controller_cov @ Hk0
    else:
        Hk0 = k0 = np.zeros(m)
    kl = (gaussian_kl_constant(Sigma_inv, Sigma, noise_cov)
          + 0.5 * np.sum(M * noise_cov)
          + 0.5 * (logdet_spd(Gamma) - logdet_spd(controller_cov))  # ½ ln|I + Γ BᵀPB|
          + 0.5 * x_r @ Sigma_inv @ x_r + 0.5 * u_r @ Gamma_inv @ u_r - 0.5 * k0 @ Hk0)
    return FPDDesign(K=K, k0=k0, S=P, M=M, E=E, controller_cov=controller_cov,
                     kl_rate=float(kl), horizon=None, **common)


def _finite_horizon(horizon, Sigma_inv, Gamma_inv, common):
    """Backward recursion of math.md §2 for ``t = H-1, ..., 0`` with ``M_H = 0, h_H = 0``."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise FPDArgumentError(f"horizon must be a positive integer or None, got {horizon!r}")
    A, B, x_r, u_r = common["A"], common["B"], common["ideal_state"], common["ideal_input"]
    n, m = B.shape
    H_ = int(horizon)
    Ks, k0s, Ps, Ms, Es, covs = (np.empty((H_, m, n)), np.empty((H_, m)), np.empty((H_, n, n)),
                                 np.empty((H_, n, n)), np.empty((H_, n), complex),
                                 np.empty((H_, m, m)))
    M_next, h_next = np.zeros((n, n)), np.zeros(n)
    for t in range(H_ - 1, -1, -1):
        P = M_next + Sigma_inv                                 # P_t = M_{t+1} + Σ⁻¹
        cov = controller_covariance(Gamma_inv, B, P)           # H_t⁻¹, H_t = Γ⁻¹ + BᵀP_tB
        g = Sigma_inv @ x_r + h_next                           # g_t = Σ⁻¹x_r + h_{t+1}
        K = cov @ (B.T @ P @ A)                                # K_t = H_t⁻¹BᵀP_tA
        k0 = cov @ (Gamma_inv @ u_r + B.T @ g)
        Ks[t], k0s[t], Ps[t], Ms[t], covs[t] = K, k0, P, M_next, cov
        Es[t] = np.linalg.eigvals(A - B @ K)
        M_next = symmetrize(A.T @ P @ A - A.T @ P @ B @ K)      # M_t = AᵀPA - AᵀPB H⁻¹BᵀPA
        h_next = A.T @ g - K.T @ (Gamma_inv @ u_r + B.T @ g)   # h_t
    return FPDDesign(K=Ks, k0=k0s, S=Ps, M=Ms, E=Es, controller_cov=covs, kl_rate=float("nan"),
                     horizon=H_, **common)

"""Global fully probabilistic design (FPD) of linear Gaussian randomised controllers.

The plant is ``x' = A x + B u + eta``, ``eta ~ N(0, noise_cov)``; the ideal closed loop is
``I_s(x'|u, x) = N(ideal_state, Sigma)`` and ``I_c(u|x) = N(-F x + ideal_input, Gamma)``
(``F``, the ideal gain, is zero unless given: it is how dlqr's cross weight reads here). FPD
chooses the randomised controller ``c(u|x)`` minimising the Kullback-Leibler divergence
between the closed-loop joint pdf and the ideal one (Herzallah, eqs 3-7). For this model the
optimum is Gaussian, ``c*(u|x) = N(-K x + k0, controller_cov)``, and its Riccati equation is
the ordinary discrete algebraic Riccati equation (DARE) with weights ``Q = inv(Sigma)``,
``R = inv(Gamma)``, solved here by :func:`control.dare` (the paper's eqs 22-23 written in
``P = M + inv(Sigma)``; see :func:`dfpd` and :func:`fpd_design`).
"""

import collections
import dataclasses

import control
import numpy as np

from ..errors import (
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
)
from ..numerics.kl import gaussian_kl_constant
from ..numerics.linalg import logdet_spd, readonly, symmetrize
from ..numerics.riccati import (  # noqa: F401 (check_stabilisable: kept importable from here)
    RICCATI_METHODS,
    check_stabilisable,
    solve_riccati,
)
from ..numerics.validation import (
    as_integral_action,
    as_matrix,
    as_memory_limit,
    as_vector,
    check_keywords,
    check_memory,
    check_option,
    nbytes_of,
    spd_inverse,
    split_system,
)
from .io import ARRAY_FIELDS, SCALAR_FIELDS, read_design, write_design

__all__ = ["dfpd", "fpd_design", "FPDDesign", "ideal_from_lqr", "controller_covariance"]

METHODS = RICCATI_METHODS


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
    quadratic in ``u`` (paper eqs 18-21), so its precision is
    ``H = inv(Gamma) + B' P B`` and its covariance ``inv(H)``. ``H`` is symmetrised before it
    is inverted (LU, batched over the stack) and the inverse after.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> from fpd_control.design.fpd import controller_covariance
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> d = fpd.fpd_design(A, B, Sigma=0.1 * np.eye(2), Gamma=[[0.5]])
    >>> G = controller_covariance(np.linalg.inv(d.Gamma), B, d.S)
    >>> Gs = controller_covariance(np.stack([[[2.0]]] * 3), np.stack([B] * 3), np.stack([d.S] * 3))
    >>> bool(np.array_equal(G, d.controller_cov) and np.allclose(Gs, G, rtol=1e-15, atol=0))
    True
    """
    R, B, P = (np.asarray(X, dtype=float) for X in (R, B, P))
    H = symmetrize(R + np.swapaxes(B, -1, -2) @ P @ B)  # Γ*⁻¹ = Γ⁻¹ + BᵀPB
    return symmetrize(np.linalg.inv(H))


_Problem = collections.namedtuple(
    "_Problem", "A B dt Sigma Sigma_inv Gamma Gamma_inv ideal_gain integral_action"
)
_Problem.__doc__ = """A validated design problem: the plant (augmented with integrators when
``integral_action`` has rows), the ideal covariances and their inverses, the ideal gain."""


def _system_and_weights(func, args, Sigma, Gamma):
    """``(A, B, dt, Sigma, Gamma)`` from the call forms of dfpd/fpd_design.

    The positional arguments after the system (``sys``, or ``A, B``) fill ``Sigma`` then
    ``Gamma``; either may instead be given by keyword, not both ways.
    """
    A, B, dt, rest = split_system(args, func)
    slots = {"Sigma": Sigma, "Gamma": Gamma}
    if len(rest) > 2:
        raise FPDArgumentError(
            f"{func}() takes (sys, Sigma, Gamma) or (A, B, Sigma, Gamma); got {len(args)} "
            f"positional arguments. FPD has no cross weight N: a dlqr(sys, Q, R, N) design is "
            f"Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R, N) and {func}(sys, Sigma, Gamma, "
            f"ideal_gain=F)"
        )
    for name, value in zip(("Sigma", "Gamma"), rest, strict=False):
        if slots[name] is not None:
            raise FPDArgumentError(f"{func}() got {name} both positionally and by keyword")
        slots[name] = value
    missing = [k for k, v in slots.items() if v is None]
    if missing:
        raise FPDArgumentError(
            f"{func}() needs Sigma and Gamma (the ideal covariances); "
            f"missing {' and '.join(missing)}"
        )
    return A, B, dt, slots["Sigma"], slots["Gamma"]


def _design_problem(A, B, dt, Sigma, Gamma, ideal_gain=None, integral_action=None):
    """Validate the ideal of a design and augment the plant with integrators."""
    n0, m = B.shape
    C_int = as_integral_action(integral_action, nmeasured=n0)
    ni = C_int.shape[0]
    if ni:
        # augmented plant (dlqr's integral_action): z_{t+1} = z_t + C_int x_t
        A = np.block([[A, np.zeros((n0, ni))], [C_int, np.eye(ni)]])
        B = np.vstack([B, np.zeros((ni, m))])
    n = A.shape[0]
    aug = f" (the {n0} plant states and {ni} integrator states)" if ni else ""
    try:
        Sigma, Sigma_inv = spd_inverse(Sigma, "Sigma", n)
    except FPDDimensionError as exc:
        raise FPDDimensionError(f"{exc}{aug}") from None
    Gamma, Gamma_inv = spd_inverse(Gamma, "Gamma", m)
    F = np.zeros((m, n)) if ideal_gain is None else as_matrix(ideal_gain, "ideal_gain", (m, n))
    return _Problem(A, B, dt, Sigma, Sigma_inv, Gamma, Gamma_inv, F, C_int)


def ideal_from_lqr(Q, R, N=None):
    """The FPD ideal equivalent to the LQR weights ``(Q, R, N)`` of :func:`control.dlqr`.

    ``Sigma, Gamma, F = ideal_from_lqr(Q, R, N)`` makes ``dfpd(sys, Sigma, Gamma,
    ideal_gain=F)`` return what ``control.dlqr(sys, Q, R, N)`` returns (up to rounding).

    Parameters
    ----------
    Q : (n, n) array_like
        State weight (symmetric).
    R : (m, m) array_like
        Input weight (symmetric positive definite).
    N : (n, m) array_like, optional
        Cross weight of the stage cost ``x'Qx + u'Ru + 2 x'Nu``; default 0.

    Returns
    -------
    Sigma : (n, n) ndarray
        Ideal state covariance, ``inv(Q - N R^-1 N')``.
    Gamma : (m, m) ndarray
        Ideal controller covariance, ``inv(R)``.
    ideal_gain : (m, n) ndarray
        ``F = R^-1 N'``: the ideal controller pdf is ``N(-F x, Gamma)``.

    Raises
    ------
    NotSymmetricError
        ``Q`` or ``R`` not symmetric (a ``control.ControlArgument``, as in python-control).
    FPDDimensionError
        Shapes that do not match.
    FPDValueError
        ``R`` not positive definite, or ``Q - N R^-1 N'`` not positive definite or
        numerically singular: then no proper Gaussian ideal has these weights (see Notes).

    Notes
    -----
    Completing the square in ``u``,

    ``x'Qx + u'Ru + 2x'Nu = x'(Q - N R^-1 N')x + (u + F x)' R (u + F x)``, ``F = R^-1 N'``.

    Minus twice the log of the ideal pdfs ``N(x; 0, Sigma) N(u; -F x, Gamma)`` is, up to
    constants, ``x' Sigma^-1 x + (u + F x)' Gamma^-1 (u + F x)``: the same stage cost when
    ``Sigma^-1 = Q - N R^-1 N'`` and ``Gamma^-1 = R``. FPD's KL stage cost charges the state
    term on the next state, which only shifts the total by the constant ``x_0' Sigma^-1 x_0``
    and leaves the gain and the Riccati solution unchanged (see :func:`fpd_design`).

    FPD needs the ideal state pdf to be a proper Gaussian, so ``Q - N R^-1 N'`` must be
    positive definite; LQR also accepts a semi-definite one (e.g. ``Q`` of rank 2 in three
    states), for which there is no FPD equivalent: an error says so rather than inverting a
    singular matrix into a meaningless ``Sigma``.

    Examples
    --------
    >>> import numpy as np, control
    >>> import fpd_control as fpd
    >>> A = np.array([[1.1, 0.2], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> Q, R, N = np.eye(2), np.array([[2.0]]), np.array([[0.3], [0.1]])
    >>> Sigma, Gamma, F = fpd.ideal_from_lqr(Q, R, N)
    >>> K, S, E = fpd.dfpd(A, B, Sigma, Gamma, ideal_gain=F)
    >>> K0, S0, E0 = control.dlqr(A, B, Q, R, N)
    >>> bool(np.allclose(K, K0, rtol=1e-10) and np.allclose(S, S0, rtol=1e-10))
    True
    """
    Q = as_matrix(Q, "Q", symmetric=True)
    n = Q.shape[0]
    R, R_inv = spd_inverse(R, "R")
    m = R.shape[0]
    if N is None:
        Q_eff, F = Q, np.zeros((m, n))
    else:
        N = as_matrix(N, "N", (n, m))
        F = R_inv @ N.T  # F = R⁻¹ Nᵀ
        Q_eff = symmetrize(Q - N @ F)  # Q - N R⁻¹ Nᵀ
    try:
        Sigma_inv, Sigma = spd_inverse(Q_eff, "Q - N R^-1 N'" if N is not None else "Q", n)
    except FPDValueError as exc:
        raise FPDValueError(
            f"no FPD ideal has these LQR weights: {exc}. FPD needs a proper ideal state pdf "
            f"N(0, Sigma) with Sigma = inv(Q - N R^-1 N'), so Q - N R^-1 N' must be positive "
            f"definite and well conditioned (LQR also accepts semi-definite weights)"
        ) from None
    return Sigma, symmetrize(R_inv), F


def dfpd(
    *args, Sigma=None, Gamma=None, ideal_gain=None, integral_action=None, method=None, **kwargs
):
    """Fully probabilistic design of a discrete-time linear Gaussian regulator.

    A drop-in for :func:`control.dlqr`: ``K, S, E = dfpd(sys, Sigma, Gamma)`` or
    ``dfpd(A, B, Sigma, Gamma)`` (``Sigma`` and ``Gamma`` also by keyword). The optimal
    randomised controller is ``u ~ N(-K x, inv(inv(Gamma) + B' S B))`` (use
    :func:`fpd_design` for the covariance, the KL rate and the rest of the design).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time plant ``x' = A x + B u + noise``. Alternatively pass ``A, B``.
    A : (n, n) array_like
        State matrix of the plant (the call form ``dfpd(A, B, Sigma, Gamma)``, as
        :func:`control.dlqr`'s).
    B : (n, m) array_like
        Input matrix of the plant: ``u`` (m inputs) enters the states through it.
    Sigma : (n, n) array_like, scalar or (n,) variances
        Covariance of the ideal state pdf ``N(0, Sigma)`` (symmetric positive definite;
        a scalar ``s`` means ``s I``, a 1-D array ``v`` means ``diag(v)``). With
        ``integral_action`` it covers the ``n + k`` augmented states.
    Gamma : (m, m) array_like, scalar or (m,) variances
        Covariance of the ideal controller pdf ``N(-F x, Gamma)`` (as ``Sigma``).
    ideal_gain : (m, n) array_like, optional
        Gain ``F`` of the ideal controller mean ``-F x`` (default 0). This is how FPD
        expresses dlqr's cross weight ``N``: see :func:`ideal_from_lqr`.
    integral_action : (k, n) array_like, optional
        As :func:`control.dlqr`'s: the plant is augmented with integrator states
        ``z_{t+1} = z_t + C x_t`` (``C`` = ``integral_action``), which get their own ideal
        spread in ``Sigma``; ``K`` is then ``(m, n + k)``, the integral gains last.
    method : {None, 'slycot', 'scipy'}, optional
        Riccati solver, passed to :func:`control.dare` (default: slycot, then scipy).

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
        Continuous-time or non-state-space ``sys``, missing or doubly given ``Sigma`` or
        ``Gamma``, a fifth positional argument, unknown ``method`` or keyword (a
        ``control.ControlArgument`` and a ``TypeError``, as in python-control).
    FPDDimensionError
        Matrices of incompatible shapes (a ``control.ControlDimension``).
    GainShapeError
        ``integral_action`` not ``(k, n)`` (also a ``control.ControlArgument``).
    NotSymmetricError
        ``Sigma`` or ``Gamma`` not symmetric (also a ``control.ControlArgument``).
    FPDValueError
        NaN/Inf entries, ``Sigma`` or ``Gamma`` not positive definite or numerically
        singular (condition number above 1/eps).
    NotStabilizableError
        ``(A, B)`` has an unstable eigenvalue that ``B`` cannot move.

    Notes
    -----
    The paper's stationary equations (22)-(23) in ``M`` are the DARE

    ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``,  ``Q = inv(Sigma)``,  ``R = inv(Gamma)``,

    in ``P = M + inv(Sigma)``, so ``dfpd`` returns exactly
    ``control.dlqr(A, B, inv(Sigma), inv(Gamma))`` (with the inverses symmetrised, which
    python-control's symmetry check requires). With an ideal gain ``F`` it returns
    ``control.dlqr(A, B, inv(Sigma) + F' inv(Gamma) F, inv(Gamma), F' inv(Gamma))`` (see
    :func:`fpd_design` for the derivation).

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
    >>> Ki, _, _ = fpd.dfpd(A, B, Sigma=0.1, Gamma=0.5, integral_action=[[1.0, 0.0]])
    >>> Ki.shape, bool(np.allclose(Ki, control.dlqr(A, B, 10 * np.eye(3), [[2.0]],
    ...                                              integral_action=np.array([[1.0, 0]]))[0]))
    ((1, 3), True)
    """
    check_keywords(kwargs, "dfpd")
    check_option(method, "method", METHODS)
    A, B, dt, Sigma, Gamma = _system_and_weights("dfpd", args, Sigma, Gamma)
    prob = _design_problem(A, B, dt, Sigma, Gamma, ideal_gain, integral_action)
    K, S, E = _stationary_gain(prob, method)
    return K, S, E


def _stationary_gain(prob, method):
    """``(K, P, E)`` of the stationary design, ideal gain included.

    With ``u~ = u + F x`` the plant is ``x' = (A - B F) x + B u~`` and the ideal controller of
    ``u~`` is ``N(u_r, Gamma)`` (no gain), so the design of ``(A - B F, B)`` without ideal gain
    gives ``K~``, and ``K = K~ + F``; ``P`` and ``E`` are the same in both coordinates.
    """
    A_F = prob.A - prob.B @ prob.ideal_gain
    K, P, E = solve_riccati(A_F, prob.B, prob.Sigma_inv, prob.Gamma_inv, method=method)
    return K + prob.ideal_gain, P, E


# ---------------------------------------------------------------------------------------------
# The full design


@dataclasses.dataclass(frozen=True, eq=False)
class FPDDesign:
    """An immutable fully probabilistic design, as returned by :func:`fpd_design`.

    The optimal randomised controller is ``c*(u | x) = N(-K x + k0, controller_cov)``.

    Attributes
    ----------
    A, B : (n, n), (n, m) ndarray
        The plant the design was made for (augmented with the integrator states when
        ``integral_action`` has rows).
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
        Stationary KL-divergence rate per step of the optimal closed loop against the ideal
        (``nan`` for a finite horizon).
    horizon : int or None
        ``None`` for the stationary (infinite-horizon) design.
    method : str or None
        Riccati solver used.
    dt : float or True
        Time step of the plant (``True``: discrete, unspecified).
    ideal_gain : (m, n) ndarray
        Gain ``F`` of the ideal controller mean ``-F x + ideal_input`` (zero unless given).
    integral_action : (k, n - k) ndarray
        The integrated combinations of the plant states (``k = 0`` rows: none); the last
        ``k`` of the ``n`` design states are the integrators ``z_{t+1} = z_t + C x_t``.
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
    ideal_gain: np.ndarray | None = None
    integral_action: np.ndarray | None = None

    def __post_init__(self):
        n, m = np.shape(self.B)
        if self.ideal_gain is None:
            object.__setattr__(self, "ideal_gain", np.zeros((m, n)))
        if self.integral_action is None:
            object.__setattr__(self, "integral_action", np.zeros((0, n)))
        for name in ARRAY_FIELDS:
            value = np.asarray(getattr(self, name))
            object.__setattr__(self, name, readonly(value, dtype=value.dtype))

    @property
    def nstates(self):
        """Number of states ``n`` of the design (plant states plus integrator states)."""
        return self.A.shape[0]

    @property
    def ninputs(self):
        """Number of inputs ``m``."""
        return self.B.shape[1]

    @property
    def nintegrators(self):
        """Number of integrator states ``k`` (rows of ``integral_action``)."""
        return self.integral_action.shape[0]

    @property
    def stationary(self):
        """True for the infinite-horizon (time-invariant) design."""
        return self.horizon is None

    def __eq__(self, other):
        if not isinstance(other, FPDDesign):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
            for f in ARRAY_FIELDS
        ) and all(_scalar_equal(getattr(self, f), getattr(other, f)) for f in SCALAR_FIELDS)

    __hash__ = None

    def __repr__(self):
        kind = "stationary" if self.stationary else f"horizon={self.horizon}"
        return f"FPDDesign(n={self.nstates}, m={self.ninputs}, {kind}, kl_rate={self.kl_rate:.6g})"

    def save(self, path):
        """Write the design to a ``.npz`` file (plain arrays, no pickle).

        Parameters
        ----------
        path : str, os.PathLike or binary file object
            Where to write. A name need not end in ``.npz`` (it is used as given).

        Raises
        ------
        FPDArgumentError
            ``path`` is not a path or a writable binary file object.
        FPDFileError
            The file cannot be written (a directory, a missing folder, no permission); also
            an ``OSError``.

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
        write_design(self, path)

    @classmethod
    def load(cls, path):
        """Read a design written by :meth:`save`; every field equals the saved one.

        The file is read without pickle and checked before anything is built from it: the
        tag and version, the set of fields, their kinds (numbers, and a string for
        ``method``), the shapes implied by ``A`` and ``B``, finite values, and positive
        definite covariances.

        Parameters
        ----------
        path : str, os.PathLike or binary file object
            The file written by :meth:`save`: its name (used as given, no ``.npz`` is
            appended), or an object with a ``read`` method opened in binary mode.

        Returns
        -------
        FPDDesign
            The saved design. A file of format version 1 (written before ``ideal_gain`` and
            ``integral_action`` were fields) loads with a zero ideal gain and no integrators.

        Raises
        ------
        FPDArgumentError
            ``path`` is not a path or a readable binary file object (e.g. ``None``).
        FPDFileError
            The file is missing, truncated or corrupted, not an ``FPDDesign`` file, or its
            fields are inconsistent (also an ``OSError`` and an ``FPDValueError``).

        Examples
        --------
        >>> import io, numpy as np
        >>> import fpd_control as fpd
        >>> d = fpd.fpd_design(np.array([[1.2]]), np.array([[1.0]]), Sigma=1.0, Gamma=1.0)
        >>> buf = io.BytesIO(); d.save(buf); _ = buf.seek(0)
        >>> fpd.FPDDesign.load(buf) == d
        True
        """
        return cls(**read_design(path))


def _scalar_equal(a, b):
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return (a is True) == (b is True) and a == b


def fpd_design(
    sys_or_A,
    B=None,
    Sigma=None,
    Gamma=None,
    *,
    noise_cov=None,
    ideal_state=None,
    ideal_input=None,
    ideal_gain=None,
    integral_action=None,
    horizon=None,
    method=None,
    memory_limit=None,
    **kwargs,
):
    """Fully probabilistic design of the optimal randomised controller.

    Parameters
    ----------
    sys_or_A : control.StateSpace or (n, n) array_like
        Discrete-time plant ``x' = A x + B u + eta``, or its matrix ``A``. With a system,
        ``fpd_design(sys, Sigma, Gamma)``, ``fpd_design(sys, Sigma, Gamma=G)`` and
        ``fpd_design(sys, Sigma=S, Gamma=G)`` all work.
    B : (n, m) array_like
        Input matrix (only with ``A``).
    Sigma : (n, n) array_like, scalar or (n,) variances
        Covariance of the ideal state pdf ``N(ideal_state, Sigma)`` (SPD; ``s`` means
        ``s I``, a 1-D ``v`` means ``diag(v)``).
    Gamma : (m, m) array_like, scalar or (m,) variances
        Covariance of the ideal controller pdf ``N(-F x + ideal_input, Gamma)`` (as
        ``Sigma``).
    noise_cov : (n, n) array_like, scalar or (n,) variances, optional
        Covariance of the plant noise ``eta`` (SPD); default ``Sigma``, as in the paper.
        The controller does not depend on it, the KL rate does.
    ideal_state : (n,) array_like, optional
        Mean ``x_r`` of the ideal state pdf; default 0 (regulation).
    ideal_input : (m,) array_like, optional
        Mean offset ``u_r`` of the ideal controller pdf; default 0.
    ideal_gain : (m, n) array_like, optional
        Gain ``F`` of the ideal controller mean ``-F x + u_r``; default 0. dlqr's cross
        weight ``N`` is ``F = R^-1 N'`` (:func:`ideal_from_lqr`).
    integral_action : (k, n) array_like, optional
        Augment the plant with ``k`` integrator states ``z_{t+1} = z_t + C x_t`` (as
        :func:`control.dlqr`); ``Sigma``, ``noise_cov``, ``ideal_state`` and ``ideal_gain``
        then cover the ``n + k`` augmented states.
    horizon : int, optional
        Finite horizon ``H``: a time-varying design with ``M_H = 0``. Default: stationary.
    method : {None, 'slycot', 'scipy'}, optional
        Riccati solver for the stationary design, passed to :func:`control.dare`.
    memory_limit : int, optional
        Budget in bytes for the arrays of a finite-horizon design (default 4 GiB; a positive
        integer, checked for a stationary design too).
    **kwargs
        No other keyword is accepted: one raises :class:`~fpd_control.FPDArgumentError`
        naming it (a ``TypeError``, as python-control raises for an unknown keyword).

    Returns
    -------
    FPDDesign
        The design; ``design.controller_cov`` is the optimal controller's covariance.

    Raises
    ------
    FPDArgumentError
        As :func:`dfpd`; bad ``horizon`` (not a positive integer), unknown keyword.
    SizeLimitError
        A horizon whose arrays would exceed ``memory_limit``.
    FPDDimensionError, FPDValueError, NotSymmetricError, NotStabilizableError
        As :func:`dfpd`, also for ``noise_cov``, ``ideal_state``, ``ideal_input``,
        ``ideal_gain``; ``FPDValueError`` also for ideal means so large that the offset
        ``k0`` or the KL rate overflows.

    Notes
    -----
    The optimal controller is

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

    *Ideal gain.* With the ideal controller ``N(-F x + u_r, Gamma)`` write ``u~ = u + F x``:
    the plant becomes ``x' = (A - B F) x + B u~ + eta`` and the ideal of ``u~`` is
    ``N(u_r, Gamma)``, independent of ``x``. The change of variable is a bijection for each
    ``x``, so the KL divergence is unchanged, and the design of ``(A - B F, B)`` without ideal
    gain, ``N(-K~ x + k0, controller_cov)`` in ``u~``, is the optimum in ``u`` with
    ``K = K~ + F`` and the same ``S``, ``M``, ``k0``, covariance and KL rate. Its DARE in the
    original coordinates is dlqr's with cross weight: ``Q = inv(Sigma) + F' inv(Gamma) F``,
    ``R = inv(Gamma)``, ``N = F' inv(Gamma)``, since
    ``(u + F x)' R (u + F x) = x'F'RF x + u'R u + 2 x'F'R u``. The KL stage cost puts
    ``inv(Sigma)`` on the next state ``x_{t+1}`` and the ideal gain on ``x_t``; over an
    infinite horizon that is the same sum of stage costs but for the constant
    ``x_0' inv(Sigma) x_0``, so the gain is dlqr's.

    *Integral action.* As in :func:`control.dlqr`, the design state is ``[x; z]`` with
    ``z_{t+1} = z_t + C x_t``; the integrators have no noise of their own, but
    ``noise_cov`` defaults to ``Sigma`` over all ``n + k`` states as everywhere, so the KL
    rate refers to that model.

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
    >>> F = np.array([[0.5, 0.0]])           # ideal controller N(-F x, Gamma)
    >>> dF = fpd.fpd_design(A, B, Sigma=0.1, Gamma=0.5, ideal_gain=F)
    >>> D_F = fpd.kl_rate(A - B @ F, B, dF.K - F, dF.controller_cov, Sigma=0.1 * np.eye(2),
    ...                   Gamma=[[0.5]])     # the KL against N(-F x, Gamma), in u + F x
    >>> bool(np.isclose(D_F, dF.kl_rate, rtol=1e-10))
    True
    """
    check_keywords(kwargs, "fpd_design")
    check_option(method, "method", METHODS)
    as_memory_limit(memory_limit)
    positional, Sigma, Gamma = _call_form(sys_or_A, B, Sigma, Gamma)
    A, B, dt, Sigma, Gamma = _system_and_weights("fpd_design", positional, Sigma, Gamma)
    dt = True if dt is True else float(dt)
    prob = _design_problem(A, B, dt, Sigma, Gamma, ideal_gain, integral_action)
    A, B = prob.A, prob.B
    n, m = B.shape
    if noise_cov is None:
        noise_cov = prob.Sigma
    else:
        noise_cov = as_matrix(noise_cov, "noise_cov", (n, n), spd=True)
    x_r = as_vector(ideal_state, "ideal_state", n)
    u_r = as_vector(ideal_input, "ideal_input", m)
    common = dict(
        A=A,
        B=B,
        Sigma=prob.Sigma,
        Gamma=prob.Gamma,
        noise_cov=noise_cov,
        ideal_state=x_r,
        ideal_input=u_r,
        method=method,
        dt=dt,
        ideal_gain=prob.ideal_gain,
        integral_action=prob.integral_action,
    )
    if horizon is not None:
        return _finite_horizon(horizon, prob, common, memory_limit)

    K, P, E = _stationary_gain(prob, method)
    Sigma_inv, Gamma_inv = prob.Sigma_inv, prob.Gamma_inv
    controller_cov = controller_covariance(Gamma_inv, B, P)  # Γ* = H⁻¹
    M = P - Sigma_inv  # eq (24): M = P - Σ⁻¹
    k0, Hk0 = _offset(prob, K, controller_cov, x_r, u_r)
    with np.errstate(over="ignore", invalid="ignore"):
        kl = (
            gaussian_kl_constant(Sigma_inv, prob.Sigma, noise_cov)
            + 0.5 * np.sum(M * noise_cov)
            + 0.5 * (logdet_spd(prob.Gamma) - logdet_spd(controller_cov))  # ½ ln|I + Γ BᵀPB|
            + 0.5 * x_r @ Sigma_inv @ x_r
            + 0.5 * u_r @ Gamma_inv @ u_r
            - 0.5 * k0 @ Hk0
        )
    _check_offset_finite(k0, kl)
    return FPDDesign(
        K=K,
        k0=k0,
        S=P,
        M=M,
        E=E,
        controller_cov=controller_cov,
        kl_rate=float(kl),
        horizon=None,
        **common,
    )


def _call_form(sys_or_A, B, Sigma, Gamma):
    """The positional matrices of :func:`fpd_design` and its weights: with a system the
    positional matrices after it are ``Sigma`` then ``Gamma`` (``B`` is ``sys.B``), so
    ``fpd_design(sys, S, G)`` and ``fpd_design(sys, S, Gamma=G)`` arrive as ``B = S``."""
    if not isinstance(sys_or_A, (control.LTI, control.InputOutputSystem)):
        return (sys_or_A, B), Sigma, Gamma
    if B is not None:
        if Sigma is not None and Gamma is not None:
            raise FPDArgumentError(
                "fpd_design(sys, ...) got three matrices: with a system sys, B is sys.B; "
                "call fpd_design(sys, Sigma, Gamma)"
            )
        Sigma, Gamma = (B, Sigma) if Gamma is None else (B, Gamma)
    return (sys_or_A,), Sigma, Gamma


def _offset(prob, K, controller_cov, x_r, u_r):
    """The offset ``k0`` of the controller mean for non-zero ideal means, and ``H k0``
    (Notes of :func:`fpd_design`, in ``u~ = u + F x``: ``K~ = K - F``); both vanish for
    regulation."""
    A, B = prob.A, prob.B
    n, m = B.shape
    if not (np.any(x_r) or np.any(u_r)):
        return np.zeros(m), np.zeros(m)
    Sigma_inv, Gamma_inv = prob.Sigma_inv, prob.Gamma_inv
    Acl = A - B @ K  # = (A - BF) - B K~
    Kt = K - prob.ideal_gain
    h = np.linalg.solve(np.eye(n) - Acl.T, Acl.T @ (Sigma_inv @ x_r) - Kt.T @ (Gamma_inv @ u_r))
    Hk0 = Gamma_inv @ u_r + B.T @ (Sigma_inv @ x_r + h)  # H k0
    return controller_cov @ Hk0, Hk0


def _check_offset_finite(k0, kl):
    """Refuse ideal means so large that the offset ``k0`` or the KL rate overflows (their
    quadratic terms pass the float range), rather than return NaN."""
    if not (np.all(np.isfinite(k0)) and np.isfinite(kl)):
        raise FPDValueError(
            "ideal_state and ideal_input are too large: the offset k0 or the KL rate of the "
            f"design overflows (max |k0| = {np.max(np.abs(k0)):.3g}, kl_rate = {kl:.3g}); "
            "give the ideal means in smaller units"
        )


def _finite_horizon(horizon, prob, common, memory_limit):
    """The finite-horizon recursion for ``t = H-1, ..., 0`` with ``M_H = 0, h_H = 0``,
    in ``u~ = u + F x`` (plant ``A - B F``, see :func:`fpd_design`), then ``K_t = K~_t + F``."""
    if (
        horizon is None
        or isinstance(horizon, (bool, np.bool_))
        or not isinstance(horizon, (int, np.integer))
        or horizon < 1
    ):
        raise FPDArgumentError(f"horizon must be a positive integer or None, got {horizon!r}")
    H_ = int(horizon)
    A, B, x_r, u_r = common["A"], common["B"], common["ideal_state"], common["ideal_input"]
    F, Sigma_inv, Gamma_inv = prob.ideal_gain, prob.Sigma_inv, prob.Gamma_inv
    n, m = B.shape
    check_memory(
        nbytes_of((H_, m, n), (H_, m), (H_, n, n), (H_, n, n), (H_, 2 * n), (H_, m, m)),
        f"fpd_design(horizon={H_}) with n = {n}, m = {m}",
        memory_limit,
    )
    A_F = A - B @ F
    Ks, k0s, Ps, Ms, Es, covs = (
        np.empty((H_, m, n)),
        np.empty((H_, m)),
        np.empty((H_, n, n)),
        np.empty((H_, n, n)),
        np.empty((H_, n), complex),
        np.empty((H_, m, m)),
    )
    M_next, h_next = np.zeros((n, n)), np.zeros(n)
    for t in range(H_ - 1, -1, -1):
        P = M_next + Sigma_inv  # P_t = M_{t+1} + Σ⁻¹
        cov = controller_covariance(Gamma_inv, B, P)  # H_t⁻¹, H_t = Γ⁻¹ + BᵀP_tB
        g = Sigma_inv @ x_r + h_next  # g_t = Σ⁻¹x_r + h_{t+1}
        K = cov @ (B.T @ P @ A_F)  # K~_t = H_t⁻¹BᵀP_t(A - BF)
        k0 = cov @ (Gamma_inv @ u_r + B.T @ g)  # k0_t = H_t⁻¹(Γ⁻¹u_r + Bᵀg_t)
        Ks[t], k0s[t], Ps[t], Ms[t], covs[t] = K + F, k0, P, M_next, cov
        Es[t] = np.linalg.eigvals(A_F - B @ K)
        M_next = symmetrize(A_F.T @ P @ A_F - A_F.T @ P @ B @ K)  # M_t = A'PA - A'PB H⁻¹B'PA
        h_next = A_F.T @ g - K.T @ (Gamma_inv @ u_r + B.T @ g)  # h_t
    return FPDDesign(
        K=Ks,
        k0=k0s,
        S=Ps,
        M=Ms,
        E=Es,
        controller_cov=covs,
        kl_rate=float("nan"),
        horizon=H_,
        **common,
    )

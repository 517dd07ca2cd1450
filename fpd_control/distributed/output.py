"""Distributed FPD from local measurements: a Kalman filter on every window model.

A network ``x' = A x + sum_i B_i u_i + w`` is measured by sensors ``y = C x + e``,
``w ~ N(0, QN)``, ``e ~ N(0, RN)``. After the message passing of
:class:`fpd_control.DistributedFPD`, subsystem ``i`` owns a window model ``A_i`` (its own rows
exact, its external rows its neighbours' closed-loop messages), a gain ``K_i`` and an optimal
controller covariance ``Gamma*_i``. :func:`distributed_output_design` gives each subsystem the
measurements of some sensors of its window, designs one steady-state Kalman *filter* per
subsystem on its window model, and certifies the true global loop (plant, every filter and
every randomised controller) by its spectral radius and its stationary KL rate.

Equations referred to in this module (window coordinates, ``W_i`` the window, ``S_i`` the
sensor rows of subsystem ``i``):

- (L1) the local model: ``w_i' = A_i w_i + B_i u_i + eta_i``, ``eta_i ~ N(0, QN_i)``,
  ``y[S_i] = C_i w_i + e[S_i]`` with ``C_i = C[S_i, W_i]``, ``RN_i = RN[S_i, S_i]``;
- (L2) its process noise: ``QN_i = QN[W_i, W_i] + sum_{j != i} (B_j X_j B_j')[W_i, W_i]``
  (``B_j`` the global input columns of subsystem ``j``) with ``X_j = 0`` (``'none'``),
  ``Gamma*_j`` (``'controller'``) or ``Gamma*_j + K_j P_f,j K_j'`` (``'estimation'``, a fixed
  point: ``P_f,j`` is subsystem ``j``'s own a posteriori error covariance);
- (L3) the local filter, in the form of :func:`fpd_control.fpd_output_design`:
  ``xhat_i[k|k] = xhat_i[k|k-1] + M_i (y[S_i] - C_i xhat_i[k|k-1])`` and
  ``xhat_i[k+1|k] = A_i xhat_i[k|k] + B_i u_i[k]``, ``M_i`` the steady-state filter gain;
- (L4) the local law: ``u_i = -K_i xhat_i[k|k] + L_i v_i``, ``L_i L_i' = Gamma*_i``,
  ``v_i ~ N(0, I)``;
- (L5) the global controller, state ``xi = [xhat_1[k|k-1]; ...; xhat_N[k|k-1]]``:
  ``F_i = (A_i - B_i K_i)(I - M_i C_i)``, ``G_y,i = (A_i - B_i K_i) M_i`` on the columns
  ``S_i``, ``G_v,i = B_i L_i``, ``H_i = -K_i (I - M_i C_i)``, ``D_y,i = -K_i M_i`` on the
  columns ``S_i``, ``D_v,i = L_i``;
- (L6) the certificate: :func:`fpd_control.evaluate_output_feedback` of the plant
  ``(A, B, C)`` with this controller (joint stationary covariance of ``[x; xi]``).

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (25)-(35).
"""

import dataclasses
import numbers
import typing
import warnings

import control
import numpy as np
import scipy.linalg
import scipy.sparse

from ..errors import (
    ConvergenceWarning,
    DesignError,
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    NotStabilizableError,
    StabilityWarning,
)
from ..numerics.kl import stationary_covariance
from ..numerics.linalg import readonly, symmetrize
from ..numerics.riccati import STABILITY_MARGIN, is_schur_stable, solve_riccati_batched
from ..numerics.validation import as_index_array, as_int, as_matrix, check_option
from ..output import (
    MAX_ORDER,
    KalmanGains,
    OutputFeedbackEvaluation,
    OutputFPDDesign,
    evaluate_output_feedback,
    fpd_output_design,
    kalman_gains,
)
from .diagnosis import mode_nodes
from .views import GlobalViews

__all__ = ["distributed_output_design", "DistributedOutputDesign", "LocalFilter"]

#: Choices of ``external_noise``: what each local filter adds to ``QN`` on its window (L2).
EXTERNAL_NOISES = ("estimation", "controller", "none")
#: Choices of ``sensors`` by rule: the sensors whose nodes lie in the window, or in the own
#: nodes.
SENSOR_RULES = ("window", "own")


# ---------------------------------------------------------------------------------------------
# Results


@dataclasses.dataclass(frozen=True, eq=False)
class LocalFilter:
    """The steady-state Kalman filter and randomised law of one subsystem (window coordinates).

    Shapes for a window of ``s`` nodes, ``p_i`` sensors and ``m_i`` inputs.

    Attributes
    ----------
    subsystem : int
        Index of the subsystem.
    window : (s,) ndarray of int
        Its window ``W_i`` (own nodes, then external nodes), as ``DistributedFPD.windows_``.
    n_own : int
        How many of the window's nodes are its own (the first ``n_own``).
    sensors : (p_i,) ndarray of int
        Its sensors ``S_i``: rows of the global ``C`` (increasing).
    model : (s, s) ndarray
        Window model ``A_i`` (external rows: the neighbours' messages).
    B : (s, m_i) ndarray
        Window input matrix ``B_i`` (zero on the external rows).
    K : (m_i, s) ndarray
        Mean gain, from the distributed design (``DistributedFPD.gains_``).
    controller_cov : (m_i, m_i) ndarray
        ``Gamma*_i`` (``DistributedFPD.controller_covs_``).
    C : (p_i, s) ndarray
        Local output matrix ``C[S_i, W_i]``.
    QN : (s, s) ndarray
        Process noise covariance of the local model (L2).
    RN : (p_i, p_i) ndarray
        Measurement noise covariance ``RN[S_i, S_i]``.
    kalman_gain : (s, p_i) ndarray
        Filter gain ``M_i`` of (L3).
    predictor_gain : (s, p_i) ndarray
        ``A_i M_i``, the one-step predictor gain (``control.dlqe``'s ``L``).
    prior_cov, posterior_cov : (s, s) ndarray
        Stationary ``Cov(w_i - xhat_i[k|k-1])`` and ``Cov(w_i - xhat_i[k|k])`` in the local
        model (L1) (not in the true loop, see :func:`distributed_output_design`).
    poles : (s,) ndarray
        Eigenvalues of ``A_i - A_i M_i C_i``, the local estimator's.
    """

    subsystem: int
    window: np.ndarray
    n_own: int
    sensors: np.ndarray
    model: np.ndarray
    B: np.ndarray
    K: np.ndarray
    controller_cov: np.ndarray
    C: np.ndarray
    QN: np.ndarray
    RN: np.ndarray
    kalman_gain: np.ndarray
    predictor_gain: np.ndarray
    prior_cov: np.ndarray
    posterior_cov: np.ndarray
    poles: np.ndarray

    def __post_init__(self):
        for f in ("window", "sensors"):
            object.__setattr__(self, f, readonly(getattr(self, f), dtype=np.int64))
        for f in (
            "model",
            "B",
            "K",
            "controller_cov",
            "C",
            "QN",
            "RN",
            "kalman_gain",
            "predictor_gain",
            "prior_cov",
            "posterior_cov",
            "poles",
        ):
            object.__setattr__(self, f, readonly(getattr(self, f)))

    def __repr__(self):
        return (
            f"LocalFilter(subsystem={self.subsystem}, window={self.window.tolist()}, "
            f"sensors={self.sensors.tolist()})"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class DistributedOutputDesign:
    """An immutable distributed output-feedback design (:func:`distributed_output_design`).

    Attributes
    ----------
    filters : tuple of LocalFilter
        One per subsystem, in the order of ``DistributedFPD.subsystems``.
    controller : control.StateSpace
        The global controller (L5): inputs ``y[0..p-1]`` then ``v[0..m-1]`` (standard normal
        controller noise), outputs ``u[0..m-1]``, states ``xhat{i}[node]`` (subsystem ``i``'s
        a priori estimate of ``node``), ``dt`` of the distributed design. It has the form
        :func:`fpd_control.evaluate_output_feedback` takes (no reference inputs).
    evaluation : OutputFeedbackEvaluation
        The certificate (L6): spectral radius, stationary covariances and KL rate of the true
        global loop.
    A, B, C : (n, n), (n, m), (p, n) ndarray
        Plant: network matrix, global input matrix (``DistributedFPD.input_matrix()``),
        output matrix.
    Sigma, Gamma : (n, n), (m, m) ndarray
        The global ideal: ``Sigma`` and ``blockdiag(Gamma_i)``.
    QN, RN : (n, n), (p, p) ndarray
        Process and measurement noise covariances.
    external_noise : str
        The noise model (L2) of the local filters.
    n_iter : int
        Filter designs of every subsystem performed (passes of the fixed point; 1 unless
        ``external_noise='estimation'``).
    converged : bool
        Whether the fixed point (L2) met its tolerance (always True for the other models).
    residual : float
        Its last relative change ``max_j |X_j^new - X_j| / max_j |X_j^new|`` (0 for the other
        models).
    kl_rate_full_state : float
        ``DistributedFPD.kl_rate(noise_cov=QN)``: the same local controllers measuring their
        windows exactly.
    central : OutputFPDDesign or None
        The centralised output-feedback design with the same actuators and the same sensors
        (the rows of ``C`` some subsystem uses), or ``None`` when not computed.
    central_failure : str or None
        Why ``central`` is ``None`` (not requested, no sensor used, or the error it raised).
    margin : float
        The stability margin: ``stable`` means ``spectral_radius <= 1 - margin``
        (:data:`fpd_control.numerics.riccati.STABILITY_MARGIN`).
    """

    filters: tuple
    controller: control.StateSpace
    evaluation: OutputFeedbackEvaluation
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Sigma: np.ndarray
    Gamma: np.ndarray
    QN: np.ndarray
    RN: np.ndarray
    external_noise: str
    n_iter: int
    converged: bool
    residual: float
    kl_rate_full_state: float
    central: OutputFPDDesign | None
    central_failure: str | None
    margin: float = STABILITY_MARGIN

    def __post_init__(self):
        for f in ("A", "B", "C", "Sigma", "Gamma", "QN", "RN"):
            object.__setattr__(self, f, readonly(getattr(self, f)))
        object.__setattr__(self, "filters", tuple(self.filters))

    @property
    def kl_rate(self):
        """float: stationary KL rate of the true global loop (``inf`` when not stable)."""
        return self.evaluation.kl_rate

    @property
    def stable(self):
        """bool: the global loop's spectral radius is at most ``1 - margin``."""
        return self.evaluation.stable

    @property
    def spectral_radius(self):
        """float: of the global closed loop (plant and every filter state)."""
        return self.evaluation.spectral_radius

    @property
    def central_kl_rate(self):
        """float or None: ``central.kl_rate``, the centralised output-feedback optimum."""
        return None if self.central is None else self.central.kl_rate

    @property
    def kl_ratio(self):
        """float or None: ``kl_rate / central_kl_rate`` (at least 1; ``inf`` when unstable)."""
        if self.central is None:
            return None
        return self.kl_rate / self.central.kl_rate

    @property
    def sensors(self):
        """tuple of (p_i,) ndarray: the sensor rows of every subsystem."""
        return tuple(f.sensors for f in self.filters)

    @property
    def dt(self):
        """float or True: time step of the controller."""
        return self.controller.dt

    def closed_loop(self):
        """The global closed loop as a ``control.StateSpace``, for simulation.

        States ``x[0..n-1]`` then the controller's; inputs ``w[0..n-1]`` (process noise),
        ``e[0..p-1]`` (measurement noise), ``v[0..m-1]`` (controller noise); outputs ``x``
        then ``u``. ``noise_cov = blockdiag(QN, RN, I)``, so that
        :func:`fpd_control.simulate_output_feedback` samples the noise itself.

        Returns
        -------
        control.StateSpace
            The loop of the plant and the global controller, with the controller's ``dt``,
            named ``'distributed_output_fpd_closed_loop'``.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(6, a=3.9, eps=0.33)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> res = fpd.distributed_output_design(fpd.DistributedFPD(A, 1e-3, subs).fit(),
        ...                                     np.eye(6), 1e-3)
        >>> cl = res.closed_loop()
        >>> bool(np.isclose(np.abs(np.linalg.eigvals(cl.A)).max(), res.spectral_radius))
        True
        """
        A, B, C = self.A, self.B, self.C
        (n, m), p = B.shape, C.shape[0]
        ctrl = self.controller
        nc = ctrl.nstates
        F = np.asarray(ctrl.A, float).reshape(nc, nc)
        G = np.asarray(ctrl.B, float).reshape(nc, p + m)
        H = np.asarray(ctrl.C, float).reshape(m, nc)
        D = np.asarray(ctrl.D, float)
        Gy, Gv, Dy, Dv = G[:, :p], G[:, p:], D[:, :p], D[:, p:]
        # y = C x + e, u = H xi + Dy y + Dv v, x' = A x + B u + w, xi' = F xi + Gy y + Gv v
        Acl = np.block([[A + B @ Dy @ C, B @ H], [Gy @ C, F]])
        Bcl = np.block([[np.eye(n), B @ Dy, B @ Dv], [np.zeros((nc, n)), Gy, Gv]])
        Ccl = np.block([[np.eye(n), np.zeros((n, nc))], [Dy @ C, H]])
        Dcl = np.block([[np.zeros((n, n + p + m))], [np.zeros((m, n)), Dy, Dv]])
        states = [f"x[{k}]" for k in range(n)] + list(ctrl.state_labels)
        sys = control.ss(
            Acl,
            Bcl,
            Ccl,
            Dcl,
            ctrl.dt,
            inputs=[f"w[{k}]" for k in range(n)]
            + [f"e[{k}]" for k in range(p)]
            + [f"v[{j}]" for j in range(m)],
            outputs=[f"x[{k}]" for k in range(n)] + [f"u[{j}]" for j in range(m)],
            states=states,
            name="distributed_output_fpd_closed_loop",
        )
        sys.noise_cov = scipy.linalg.block_diag(self.QN, self.RN, np.eye(m))
        return sys

    def __repr__(self):
        ratio = "None" if self.kl_ratio is None else f"{self.kl_ratio:.6g}"
        return (
            f"DistributedOutputDesign(subsystems={len(self.filters)}, "
            f"stable={self.stable}, spectral_radius={self.spectral_radius:.6g}, "
            f"kl_rate={self.kl_rate:.6g}, kl_ratio={ratio})"
        )


# ---------------------------------------------------------------------------------------------
# Argument parsing


def _as_bool(v, name):
    if not isinstance(v, (bool, np.bool_)):
        raise FPDArgumentError(f"{name} must be True or False, got {v!r}")
    return bool(v)


def _as_tol(v):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise FPDArgumentError(f"tol must be a positive real number, got {v!r}")
    if not (np.isfinite(v) and v > 0):
        raise FPDValueError(f"tol must be positive and finite, got {v!r}")
    return float(v)


def _sensor_sets(sensors, nz, windows, n_owns):
    """The sensor rows ``S_i`` of every subsystem, checked to measure only window nodes.

    ``nz`` is the (p, n) boolean support of ``C``.
    """
    count = len(windows)
    p, n = nz.shape
    row_nodes = nz.sum(axis=1)
    if sensors is None or isinstance(sensors, str):
        rule = check_option("window" if sensors is None else sensors, "sensors", SENSOR_RULES)
        out = []
        for W, no in zip(windows, n_owns, strict=True):
            base = W if rule == "window" else W[:no]
            inside = nz[:, base].sum(axis=1)
            out.append(np.flatnonzero((inside == row_nodes) & (row_nodes > 0)))
        return out
    try:
        given = list(sensors)
    except TypeError:
        raise FPDArgumentError(
            f"sensors must be 'window', 'own' or a sequence of {count} "
            f"sequences of rows of C (one per subsystem), got "
            f"{type(sensors).__name__}"
        ) from None
    if len(given) != count:
        raise FPDDimensionError(
            f"sensors must list the rows of C of each of the {count} "
            f"subsystems, got {len(given)} entries"
        )
    out = []
    for i, (S, W) in enumerate(zip(given, windows, strict=True)):
        S = np.sort(as_index_array(S, f"sensors[{i}]", p, allow_empty=True))
        inside = np.zeros(n, dtype=bool)
        inside[W] = True
        outside = nz[S][:, ~inside].any(axis=1)
        if outside.any():
            k = int(S[np.argmax(outside)])
            nodes = np.flatnonzero(nz[k] & ~inside).tolist()
            raise FPDValueError(
                f"sensors[{i}] lists row {k} of C, which measures nodes {nodes} outside the "
                f"window {W.tolist()} of subsystem {i}: its filter models only its window; "
                f"add the nodes to its Subsystem(external=...) or drop the row"
            )
        out.append(S)
    return out


# ---------------------------------------------------------------------------------------------
# Local filters


def _mode_nodes(model, lam, window, n_own):
    """Where the mode of ``model`` at eigenvalue ``lam`` lives: own and external nodes."""
    own, ext = (nodes.tolist() for nodes in mode_nodes(model, lam, window, n_own))
    return f"the mode lives on own nodes {own}" + (f" and external nodes {ext}" if ext else "")


def _local_filter(i, model, Ci, QNi, RNi, window, n_own, sensors, method):
    """(L3): the steady-state Kalman filter of subsystem ``i``'s window model (L1)."""
    s = model.shape[0]
    if Ci.shape[0] == 0:  # no sensors: the filter is the model
        stable, _ = is_schur_stable(model)
        if not stable:
            vals = np.linalg.eigvals(model)
            lam = complex(vals[np.argmax(np.abs(vals))])
            raise NotStabilizableError(
                f"subsystem {i} has no sensors (its sensors are rows [] of C) and its window "
                f"model has the eigenvalue {lam:.6g} (|lambda| = {abs(lam):.6g} >= 1 - "
                f"{STABILITY_MARGIN:g}): no estimator can track that mode; "
                f"{_mode_nodes(model, lam, window, n_own)}; give it a sensor of its window",
                eigenvalue=lam,
            )
        P = symmetrize(stationary_covariance(model, QNi))
        Z = np.zeros((s, 0))
        return KalmanGains(Z, Z, P, P, np.linalg.eigvals(model))
    try:
        return kalman_gains(
            model, Ci, QNi, RNi, method=method, what=f"subsystem {i} (its window model and sensors)"
        )
    except NotStabilizableError as exc:
        lam = exc.eigenvalue
        raise NotStabilizableError(
            f"{exc}; {_mode_nodes(model, lam, window, n_own)} of the window "
            f"{window.tolist()}; its sensors are rows {sensors.tolist()} of C: give it a "
            f"sensor of its window that sees this mode",
            eigenvalue=lam,
        ) from None


def _filters(problems, P0, method):
    """(L3) for every subsystem: ``KalmanGains`` of each window model and its sensors.

    ``problems[i] = (model, C_i, QN_i, RN_i, window, n_own, sensors)``. Subsystems with the
    same window size and sensor count are solved as one stack of the dual DAREs
    ``(A_i', C_i', QN_i, RN_i)`` (:func:`fpd_control.numerics.riccati.solve_riccati_batched`, warm
    started from ``P0``, the previous pass's prior covariances); a problem the stack does not
    solve, or without sensors, goes to :func:`_local_filter`, which solves it or raises the
    named error. The filter gain and the a posteriori covariance are then those of
    :func:`fpd_control.output.kalman.kalman_gains`.
    """
    out = [None] * len(problems)
    groups = {}
    for i, (model, Ci, *_rest) in enumerate(problems):
        groups.setdefault((model.shape[0], Ci.shape[0]), []).append(i)
    for (s, p), idx in groups.items():
        if p == 0:
            for i in idx:
                out[i] = _local_filter(i, *problems[i], method)
            continue
        At = np.stack([problems[i][0].T for i in idx])
        Ct = np.stack([problems[i][1].T for i in idx])
        Q = np.stack([problems[i][2] for i in idx])
        R = np.stack([problems[i][3] for i in idx])
        warm = None if P0 is None else np.stack([P0[i] for i in idx])
        Kd, P, E, failed = solve_riccati_batched(
            At,
            Ct,
            Q,
            R,
            P0=warm,
            names=[f"subsystem {i}" for i in idx],
            method=method,
            errors="return",
        )
        for k in failed:  # solved one by one, or the named error
            g = _local_filter(idx[k], *problems[idx[k]], method)
            Kd[k], P[k], E[k] = g.predictor_gain.T, g.prior_cov, g.poles
        P = symmetrize(P)
        C = np.swapaxes(Ct, 1, 2)
        CP = C @ P
        M = np.swapaxes(np.linalg.solve(symmetrize(CP @ Ct + R), CP), 1, 2)  # M = PC'(CPC'+R)^-1
        IMC = np.eye(s) - M @ C
        P_f = symmetrize(
            IMC @ P @ np.swapaxes(IMC, 1, 2) + M @ R @ np.swapaxes(M, 1, 2)
        )  # Joseph form
        for k, i in enumerate(idx):
            out[i] = KalmanGains(M[k], Kd[k].T, P[k], P_f[k], E[k])
    return out


def _neighbour_noise(Bg, X):
    """``sum_j B_j X_j B_j'`` (n, n) sparse, ``B_j`` the global input columns of ``j``."""
    Xd = scipy.sparse.block_diag([scipy.sparse.csr_matrix(Xj) for Xj in X], format="csr")
    return (Bg @ Xd @ Bg.T).tocsr()


# ---------------------------------------------------------------------------------------------
# The design


def distributed_output_design(
    dist,
    C,
    RN,
    *,
    sensors=None,
    QN=None,
    external_noise="estimation",
    max_iter=100,
    tol=1e-10,
    method=None,
    compare=True,
    max_order=MAX_ORDER,
):
    """Distributed output-feedback FPD: local Kalman filters on the window models, certified.

    Every subsystem of a fitted :class:`~fpd_control.DistributedFPD` reads the sensors of its
    window, runs a steady-state Kalman filter on its window model (whose external rows are its
    neighbours' closed-loop messages) and applies its randomised FPD law to the filter
    estimate. The certificate is computed on the true global loop, plant and every filter.

    Parameters
    ----------
    dist : DistributedFPD
        A fitted distributed design (``dist.fit()``): its windows, window models, gains
        ``K_i`` and controller covariances ``Gamma*_i`` are used as they are.
    C : (p, n) array_like or scipy.sparse matrix
        Output matrix of the measurements ``y = C x + e``: one row per sensor.
    RN : float, (p,) or (p, p) array_like
        Covariance of the measurement noise ``e`` (SPD; a scalar means ``RN I``, a vector
        per-sensor variances).
    sensors : {'window', 'own'} or sequence of sequences of int, optional
        The rows of ``C`` each subsystem reads. ``'window'`` (default): every sensor whose
        nodes (the nonzeros of its row) lie in the subsystem's window, the information the
        full-state design already gives it (it reads its external nodes); ``'own'``: only the
        sensors on its own nodes. A sequence gives the rows of every subsystem explicitly; a
        row measuring a node outside the window is an error.
    QN : float, (n,) or (n, n) array_like, optional
        Covariance of the process noise ``w`` (SPD); default the distributed design's
        ``Sigma`` (as ``DistributedFPD.kl_rate``).
    external_noise : {'estimation', 'controller', 'none'}
        What each local filter adds to ``QN`` on its window for its neighbours' inputs (L2):
        their controller noise and estimation errors (default, a fixed point), their
        controller noise only, or nothing (messages taken as exact).
    max_iter : int, default 100
        Most passes of the fixed point of ``'estimation'``.
    tol : float, default 1e-10
        Its tolerance on the relative change of the ``X_j`` of (L2).
    method : {None, 'slycot', 'scipy'}
        Riccati solver of the local filters and of the centralised design.
    compare : bool, default True
        Also compute the centralised output-feedback design with the same actuators and
        sensors (:func:`fpd_control.fpd_output_design`, two dense DAREs of order ``n``).
    max_order : int
        Largest ``n + sum_i |W_i|`` (plant plus filter states) certified; see
        :func:`fpd_control.evaluate_output_feedback` (the certificate is dense).

    Returns
    -------
    DistributedOutputDesign
        The local filters, the global controller as a ``control.StateSpace``, the
        certificate (``stable``, ``spectral_radius``, ``kl_rate``, ``margin``) and the
        comparison (``central``, ``kl_ratio``).

    Raises
    ------
    FPDArgumentError
        ``dist`` not a :class:`~fpd_control.DistributedFPD`; unknown ``sensors`` rule or
        ``external_noise``; bad ``max_iter``, ``tol``, ``compare``, ``max_order``.
    FPDDimensionError
        ``C``, ``RN``, ``QN`` or ``sensors`` of the wrong size; a loop larger than
        ``max_order``.
    FPDValueError
        ``dist`` not fitted; NaN/Inf; covariances not SPD; a sensor row outside 0..p-1 or
        measuring a node outside its subsystem's window.
    NotStabilizableError
        A subsystem cannot estimate its window: its window model has an unstable mode that
        its sensors do not see. The message names the subsystem, the eigenvalue, the nodes
        the mode lives on and the sensors.
    DesignError
        A local filter's Riccati equation could not be solved for another reason.

    Warns
    -----
    StabilityWarning
        The global loop is not certified Schur stable (``stable = False``, ``kl_rate = inf``).
    ConvergenceWarning
        The fixed point of ``external_noise='estimation'`` did not meet its tolerance in
        ``max_iter`` passes (``converged = False``); the design uses the last pass.

    Notes
    -----
    **The local problem.** Subsystem ``i`` models its window by (L1)-(L2) and reads
    ``y[S_i]``. In this linear Gaussian model the derivation of
    :func:`fpd_control.fpd_output_design` applies unchanged: the local FPD optimum (paper
    eqs 31-32 with the local ideal of :class:`~fpd_control.DistributedFPD`) is the full-state
    local law ``N(-K_i w_i, Gamma*_i)`` with ``w_i`` replaced by the filter estimate
    ``xhat_i[k|k]`` (L3)-(L4) (certainty equivalence), the filter using ``y[S_i]`` up to time
    ``k`` and its own inputs ``u_i``. ``K_i`` and ``Gamma*_i`` do not depend on the filters,
    and the messages ``A_j - B_j K_j`` (eqs 34-35) do not either, so the message passing is
    that of the full-state design and the filters are designed after it.

    **Which KL divergence.** ``kl_rate`` is the stationary rate of
    :func:`fpd_control.evaluate_output_feedback`: the per-step divergence of the closed-loop
    joint pdf of ``(x[1..H], y[0..H-1], u[0..H-1])`` from the *global* ideal
    ``N(0, Sigma) N(0, blockdiag(Gamma_i))`` with the same sensor pdf, the controller being
    ``prod_i c_i(u_i | y[S_i][0..k], u_i[0..k-1]) = prod_i N(-K_i xhat_i[k|k], Gamma*_i)``.
    It is computed exactly from the joint stationary covariance of ``[x; xi]``, the plant and
    every filter (L6): the global output-feedback counterpart of ``DistributedFPD.kl_rate``,
    to which it tends when ``C = I``, ``sensors='window'`` and ``RN -> 0``. The centralised
    output-feedback design (one Kalman filter of the whole network on all the sensors used)
    minimises the same divergence over every controller with the same data, so
    ``kl_ratio >= 1``.

    **What is approximate.** The certificate is exact; what is approximate is the local
    model, so each filter is optimal only in its own model:

    - the external rows: the true row of an external node ``e`` owned by ``j`` is
      ``A[e, :] x + (B u)[e]``, with ``u_j = -K_j xhat_j[k|k] + eps_j``; its message
      ``(A_j - B_j K_j)[e, W_i]`` assumes ``u_j = -K_j x[W_j]`` and drops the columns outside
      ``W_i`` (as in the full-state design). The difference from the assumed row is
      ``B_j (K_j err_j + eps_j)``, ``err_j = x[W_j] - xhat_j[k|k]``. (L2) counts it as white
      noise independent of the window: ``'controller'`` counts ``eps_j`` only (exactly
      white, covariance ``Gamma*_j``); ``'estimation'`` adds ``K_j P_f,j K_j'`` with
      ``P_f,j`` subsystem ``j``'s own a posteriori covariance, where the true ``err_j`` is
      coloured and correlated with the window's state and with ``i``'s own errors (shared
      sensors and nodes); the dropped columns are not counted;
    - a node owned by several subsystems: the others' mean control is missing from its own
      row (as in the full-state design; their noise is counted by (L2));
    - the filters are stationary (as in :func:`fpd_control.fpd_output_design`).

    **The fixed point** of ``'estimation'``: start from ``X_j = Gamma*_j``, design every
    filter on (L2), set ``X_j = Gamma*_j + K_j P_f,j K_j'``, repeat. Each pass enlarges
    every ``QN_i`` (the filter Riccati solution is monotone in its noise), so the passes
    increase monotonically to the smallest fixed point when one exists; when none does, they
    grow until ``max_iter`` and ``converged = False`` is reported.

    **Sensors declared per subsystem.** A local output matrix ``C_i`` over the window
    ``W_i`` with noise ``RN_i`` is the rows ``C[S_i]`` of the global ``C`` (``C_i`` placed in
    the window's columns), ``RN = blockdiag(RN_i)`` and ``sensors[i] = S_i``, the range of
    its rows; a global ``C`` also expresses sensors shared by several subsystems and
    correlated measurement noise.

    **Failures are reported, not hidden.** A local filter that cannot exist (an unstable
    mode of the window model its sensors do not see) raises :class:`NotStabilizableError`
    naming the subsystem and the eigenvalue. Local filters that all exist may still make an
    unstable global loop (the local models are approximate): ``stable = False``,
    ``kl_rate = inf`` and a :class:`~fpd_control.StabilityWarning`, as for
    ``DistributedFPD.stable_``.

    **Cost.** One Kalman filter DARE of order ``|W_i|`` per subsystem and pass; the
    certificate is dense, of order ``n + sum_i |W_i|``: O((n + sum |W_i|)^3) time, which
    limits it to networks of a few hundred nodes (``max_order``).

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §III-B, eqs (25)-(35) (the distributed design and its messages).

    Examples
    --------
    A chaotic ring (paper eq 39 at ``a = 3.9``), two nodes per subsystem, one noisy sensor
    per node:

    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(8, a=3.9, eps=0.33)
    >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, 8, 2)]
    >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
    >>> res = fpd.distributed_output_design(dist, np.eye(8), 1e-3)
    >>> [f.sensors.tolist() for f in res.filters][:2]      # the sensors of each window
    [[0, 1, 2, 7], [1, 2, 3, 4]]
    >>> bool(res.stable and res.kl_ratio >= 1)             # centralised is the optimum
    True
    >>> ev = fpd.evaluate_output_feedback((A, dist.input_matrix(), np.eye(8)), res.controller,
    ...                                   Sigma=1e-3, Gamma=0.1, QN=1e-3, RN=1e-3)
    >>> bool(np.isclose(ev.kl_rate, res.kl_rate, rtol=1e-12))   # the certificate (L6)
    True
    >>> exact = fpd.distributed_output_design(dist, np.eye(8), 1e-10)   # RN -> 0
    >>> bool(np.isclose(exact.kl_rate, dist.kl_rate(), rtol=1e-5))      # full-state limit
    True
    """
    _check_design(dist)
    check_option(external_noise, "external_noise", EXTERNAL_NOISES)
    max_iter = as_int(max_iter, "max_iter", minimum=1, expected="a positive integer")
    tol = _as_tol(tol)
    compare = _as_bool(compare, "compare")
    max_order = as_int(max_order, "max_order", minimum=1, expected="a positive integer")
    net = _network(dist, C, RN, QN, sensors, max_order)  # (L1)
    fixed = _fixed_point(net, external_noise, max_iter, tol, method)  # (L2)-(L3)
    controller = _global_controller(fixed.filters, net.C.shape[0], dist.dt)  # (L5)
    evaluation = evaluate_output_feedback(
        (net.A, net.B, net.C),
        controller,
        Sigma=net.Sigma,
        Gamma=net.Gamma,
        QN=net.QN,
        RN=net.RN,
        max_order=max_order,
    )  # (L6)
    kl_full = dist.kl_rate(noise_cov=net.QN)
    central, why = _central_design(net, compare, method)
    result = DistributedOutputDesign(
        filters=tuple(fixed.filters),
        controller=controller,
        evaluation=evaluation,
        A=net.A,
        B=net.B,
        C=net.C,
        Sigma=net.Sigma,
        Gamma=net.Gamma,
        QN=net.QN,
        RN=net.RN,
        external_noise=external_noise,
        n_iter=fixed.n_iter,
        converged=fixed.converged,
        residual=fixed.residual,
        kl_rate_full_state=kl_full,
        central=central,
        central_failure=why,
    )
    _warn_design(result, dist, tol, stacklevel=2)
    return result


# ---------------------------------------------------------------------------------------------
# Its steps


def _check_design(dist):
    """Refuse anything but a fitted :class:`~fpd_control.DistributedFPD`."""
    # its base class, not the estimator itself: the estimator imports this module
    if not isinstance(dist, GlobalViews):
        raise FPDArgumentError(f"dist must be a fitted DistributedFPD, got {type(dist).__name__}")
    if not hasattr(dist, "gains_"):
        raise FPDValueError("dist is not fitted yet: call dist.fit() first")


@dataclasses.dataclass(frozen=True, eq=False)
class _Network:
    """The plant, the global ideal and what each subsystem has (L1), validated.

    ``A (n, n)``, ``B (n, m)`` dense and ``Bg`` sparse, ``C (p, n)``, ``RN (p, p)``,
    ``QN, Sigma (n, n)``, ``Gamma (m, m)``; per subsystem ``i``: its window, own-node count,
    window model and input matrix ``(A_i, B_i)``, sensor rows ``S_i``, gain ``K_i`` and
    controller covariance ``Gamma*_i``.
    """

    A: np.ndarray
    B: np.ndarray
    Bg: scipy.sparse.csr_matrix
    C: np.ndarray
    RN: np.ndarray
    QN: np.ndarray
    Sigma: np.ndarray
    Gamma: np.ndarray
    windows: list
    n_owns: list
    local: list
    sensors: list
    gains: list
    covs: list


def _network(dist, C, RN, QN, sensors, max_order):
    """The :class:`_Network` of ``dist`` measured by ``C`` with noises ``RN``, ``QN``."""
    n = dist.n
    count = len(dist.gains_)
    windows = [np.asarray(dist.windows_[i]) for i in range(count)]
    _check_order(n, sum(W.size for W in windows), max_order)
    C = as_matrix(C, "C", (None, n))
    p = C.shape[0]
    RN = as_matrix(RN, "RN", (p, p), spd=True)
    Sigma = dist.sigma_matrix()
    QN = Sigma.copy() if QN is None else as_matrix(QN, "QN", (n, n), spd=True)
    A = dist.A.toarray() if scipy.sparse.issparse(dist.A) else np.asarray(dist.A, float)
    Bg = scipy.sparse.csr_matrix(dist.input_matrix())
    Gamma = scipy.linalg.block_diag(*[np.atleast_2d(sub.Gamma) for sub in dist.subsystems])
    n_owns = [len(dist.subsystems[i].own) for i in range(count)]
    return _Network(
        A=A,
        B=Bg.toarray(),
        Bg=Bg,
        C=C,
        RN=RN,
        QN=QN,
        Sigma=Sigma,
        Gamma=Gamma,
        windows=windows,
        n_owns=n_owns,
        local=[dist.local_problem(i)[:2] for i in range(count)],  # (A_i, B_i)
        sensors=_sensor_sets(sensors, C != 0, windows, n_owns),
        gains=[np.asarray(dist.gains_[i]) for i in range(count)],
        covs=[np.asarray(dist.controller_covs_[i]) for i in range(count)],
    )


def _check_order(n, filter_states, max_order):
    """Refuse a global loop of more than ``max_order`` states (its certificate is dense)."""
    order = n + filter_states
    if order > max_order:
        raise FPDDimensionError(
            f"the global loop has n + sum |W_i| = {n} + {filter_states} = {order} states (plant "
            f"and filters), above max_order = {max_order}: its certificate is dense, O(N^3) "
            f"time and about {11 * order * order * 8 / 2**30:.3g} GiB of memory; pass "
            f"max_order={order} to compute it anyway"
        )


class _FixedPoint(typing.NamedTuple):
    """The local filters of the last pass of (L2)-(L3), and how the passes ended."""

    filters: list
    n_iter: int
    converged: bool
    residual: float


def _fixed_point(net, external_noise, max_iter, tol, method):
    """(L2)-(L3): the local filters; for ``'estimation'`` at the monotone fixed point of the
    neighbours' input noise ``X_j = Gamma*_j + K_j P_f,j K_j'``."""
    covs, gains = net.covs, net.gains
    X = [np.zeros_like(G) for G in covs] if external_noise == "none" else list(covs)
    passes = max_iter if external_noise == "estimation" else 1
    converged, residual, n_iter, prior = True, 0.0, 0, None
    for _ in range(passes):
        n_iter += 1
        filters = _filter_pass(net, X, prior, method)
        prior = [f.prior_cov for f in filters]
        if external_noise != "estimation":
            break
        new = [
            symmetrize(covs[j] + gains[j] @ f.posterior_cov @ gains[j].T)
            for j, f in enumerate(filters)
        ]
        scale = max(float(np.abs(Xj).max()) for Xj in new)
        residual = max(float(np.abs(a - b).max()) for a, b in zip(new, X, strict=True)) / scale
        if not np.isfinite(residual):
            converged = False
            break
        if residual <= tol:
            converged = True
            break
        converged = False
        X = new
    return _FixedPoint(filters, n_iter, converged, residual)


def _filter_pass(net, X, prior, method):
    """One pass: every subsystem's local filter (L3) on its model with the noise (L2) of the
    neighbours' inputs ``X``, warm started from the ``prior`` covariances of the last pass."""
    noise = _neighbour_noise(net.Bg, X)
    problems = []
    for i, W in enumerate(net.windows):
        Ai, Bi = net.local[i]
        S = net.sensors[i]
        # (L2) QN_i = QN[W, W] + sum_{j != i} (B_j X_j B_j')[W, W]
        QNi = symmetrize(net.QN[np.ix_(W, W)] + noise[W][:, W].toarray() - Bi @ X[i] @ Bi.T)
        problems.append((Ai, net.C[np.ix_(S, W)], QNi, net.RN[np.ix_(S, S)], W, net.n_owns[i], S))
    kalman = _filters(problems, prior, method)  # (L3)
    return [
        LocalFilter(
            subsystem=i,
            window=W,
            n_own=n_own,
            sensors=S,
            model=model,
            B=net.local[i][1],
            K=net.gains[i],
            controller_cov=net.covs[i],
            C=Ci,
            QN=QNi,
            RN=RNi,
            kalman_gain=g.kalman_gain,
            predictor_gain=g.predictor_gain,
            prior_cov=g.prior_cov,
            posterior_cov=g.posterior_cov,
            poles=g.poles,
        )
        for i, ((model, Ci, QNi, RNi, W, n_own, S), g) in enumerate(
            zip(problems, kalman, strict=True)
        )
    ]


def _central_design(net, compare, method):
    """The centralised output-feedback design on the sensors used, or why there is none."""
    if not compare:
        return None, "not requested (compare=False)"
    used = np.unique(np.concatenate(net.sensors)) if net.sensors else np.zeros(0, np.int64)
    if used.size == 0:
        return None, "no subsystem reads a sensor"
    try:
        central = fpd_output_design(
            net.A,
            net.B,
            net.C[used],
            net.Sigma,
            net.Gamma,
            net.QN,
            net.RN[np.ix_(used, used)],
            method=method,
        )
    except (NotStabilizableError, DesignError) as exc:
        return None, f"the centralised design failed: {exc}"
    return central, None


def _warn_design(result, dist, tol, stacklevel):
    """Warn of a fixed point that did not converge and of a global loop not certified stable
    (``stacklevel`` is the caller's own)."""
    if not result.converged:
        warnings.warn(
            f"the covariance fixed point of external_noise='estimation' did not converge in "
            f"{result.n_iter} passes (relative change {result.residual:.3g} > tol = {tol:g}): the "
            f"neighbours' estimation errors may grow without bound; the design uses the last "
            f"pass (converged = False). Try external_noise='controller', more sensors or "
            f"less measurement noise",
            ConvergenceWarning,
            stacklevel=stacklevel + 1,
        )
    if not result.stable:
        full = (
            "the full-state distributed loop is not stable either (dist.stable_ = False)"
            if not dist.stable_
            else "the full-state distributed loop is stable: the estimation errors destabilise "
            "it; try more sensors per window (sensors='window'), less measurement noise "
            "or external_noise='estimation'"
        )
        warnings.warn(
            f"the global output-feedback loop (plant, {len(result.filters)} local filters and "
            f"controllers) is not certified Schur stable: spectral radius "
            f"{result.spectral_radius:.6g} > 1 - {STABILITY_MARGIN:g}, so stable = False and "
            f"kl_rate = inf; {full}",
            StabilityWarning,
            stacklevel=stacklevel + 1,
        )


def _global_controller(filters, p, dt):
    """(L5): the block-diagonal controller of all local filters and laws, inputs [y; v]."""
    nc = sum(f.window.size for f in filters)
    m = sum(f.K.shape[0] for f in filters)
    F, G, H, D = (
        np.zeros((nc, nc)),
        np.zeros((nc, p + m)),
        np.zeros((m, nc)),
        np.zeros((m, p + m)),
    )
    labels = []
    r = c = 0  # offsets of the filter state and the inputs
    for f in filters:
        s, mi = f.window.size, f.K.shape[0]
        Lc = np.linalg.cholesky(f.controller_cov)
        closed = f.model - f.B @ f.K  # A_i - B_i K_i
        post = np.eye(s) - f.kalman_gain @ f.C  # xhat[k|k] = post xi + M y
        F[r : r + s, r : r + s] = closed @ post
        G[r : r + s, f.sensors] = closed @ f.kalman_gain
        G[r : r + s, p + c : p + c + mi] = f.B @ Lc
        H[c : c + mi, r : r + s] = -f.K @ post
        D[c : c + mi, f.sensors] = -f.K @ f.kalman_gain
        D[c : c + mi, p + c : p + c + mi] = Lc
        labels += [f"xhat{f.subsystem}[{node}]" for node in f.window]
        r, c = r + s, c + mi
    return control.ss(
        F,
        G,
        H,
        D,
        dt,
        inputs=[f"y[{k}]" for k in range(p)] + [f"v[{j}]" for j in range(m)],
        outputs=[f"u[{j}]" for j in range(m)],
        states=labels,
        name="distributed_output_fpd_controller",
    )

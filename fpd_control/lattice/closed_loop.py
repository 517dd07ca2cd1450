"""Coupled map lattices under linear randomised FPD feedback: nonlinear closed-loop simulation.

The lattice of :func:`fpd_control.coupled_map_lattice` is driven by a linear feedback in
deviation coordinates ``x = z - z*``, ``u = -K x + k0 + L_v v`` with ``v`` standard normal,
from a global design (:class:`~fpd_control.FPDDesign`, :class:`~fpd_control.FPDController`)
or a fitted :class:`~fpd_control.DistributedFPD` (each subsystem its own noise). Two paths
compute the same trajectories from the same pre-sampled noise: ``method='iosys'`` runs
:func:`control.input_output_response` on the interconnection of the lattice with a static
controller system, ``method='fast'`` is a vectorised numpy loop over all runs at once.

The conventions are the package's one simulation core's (:mod:`fpd_control.design.simulation`):
``x0`` is ``(L,)`` or ``(L, n_runs)``, one column per run, and is
:attr:`LatticeSimulation.states` ``[:, :, 0]``; arrays are time-last; the noise is drawn by
the one seeding rule (:func:`~fpd_control.design.simulation.noise_blocks`). The result keeps
its run-major arrays ``x[r, j, k]`` (site ``j`` of run ``r`` at step ``k``: ``x[r]`` is one
run's space-time picture), and gives python-control's ``(signal, run, time)`` layout as
:attr:`LatticeSimulation.states`.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §IV (the stochastic coupled map lattice, eqs 36-42).
"""

import dataclasses
import numbers

import control
import numpy as np
import scipy.linalg
import scipy.sparse

from ..design.fpd import FPDDesign
from ..design.simulation import initial_states, noise_blocks, settled_from
from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.validation import (
    as_int,
    as_matrix,
    as_node_covariance,
    as_positive,
    as_real_array,
    as_rng,
    as_vector,
    check_option,
)
from .cml import cml_jacobian, diffusive_coupling

__all__ = ["simulate_lattice", "LatticeSimulation"]

METHODS = ("fast", "iosys")
MODELS = ("nonlinear", "linear")
CAPTURE = ("global", "local")


@dataclasses.dataclass(frozen=True, eq=False)
class LatticeSimulation:
    """Trajectories of a controlled coupled map lattice, as returned by :func:`simulate_lattice`.

    Attributes
    ----------
    t : (T + 1,) ndarray
        Time steps ``0 .. T``.
    x : (n_runs, L, T + 1) ndarray
        States in deviation coordinates ``x = z - z*`` (time last, run-major: ``x[r, j, k]``;
        :attr:`states` is the same array in python-control's layout).
    u : (n_runs, m, T) ndarray
        Applied control inputs (after switching and saturation).
    active : (n_runs, m, T) ndarray of bool
        Whether each actuator's feedback was switched on at each step.
    fixed_point : (L,) ndarray
        The state ``z*`` the deviations refer to.
    process_noise : (n_runs, L, T) ndarray
        The noise ``kappa`` that was added in each step.
    controller_noise : (n_runs, p, T) ndarray
        The standard-normal controller noise ``v`` that was drawn.
    model, method : str
        What was simulated and how.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §IV.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> lat = fpd.coupled_map_lattice(5, 3.0, 0.33, noise_cov=1e-3, actuators=[0, 4])
    >>> d = fpd.fpd_design(fpd.cml_jacobian(5, 3.0, 0.33), lat.actuators,
    ...                    Sigma=1e-3 * np.eye(5), Gamma=0.1 * np.eye(2))
    >>> sim = fpd.simulate_lattice(lat, d, 0.25, 30, rng=0, n_runs=4)
    >>> sim.x.shape, sim.u.shape                   # (runs, sites, T + 1), (runs, inputs, T)
    ((4, 5, 31), (4, 2, 30))
    >>> sim.states.shape, bool(np.all(sim.states[:, :, 0] == 0.25))   # python-control's layout
    ((5, 4, 31), True)
    >>> bool(np.all(sim.captured()))
    True
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    active: np.ndarray
    fixed_point: np.ndarray
    process_noise: np.ndarray
    controller_noise: np.ndarray
    model: str
    method: str

    @property
    def z(self):
        """(n_runs, L, T + 1) ndarray: states in the lattice's own coordinates."""
        return self.x + self.fixed_point[:, None]

    @property
    def n_runs(self):
        """Number of simulated runs."""
        return self.x.shape[0]

    @property
    def states(self):
        """(L, n_runs, T + 1) ndarray: the deviations in python-control's layout.

        A view of ``x``, laid out as a multi-trace ``TimeResponseData.states``;
        ``states[:, :, 0]`` is ``x0``.
        """
        return np.moveaxis(self.x, 0, 1)

    def settling_time(self, tol=0.05):
        """First step after which ``max_j |x_j| < tol`` for the rest of the run.

        Parameters
        ----------
        tol : float
            Half-width of the band around ``z*`` (absolute, in the units of ``x``).

        Returns
        -------
        (n_runs,) ndarray of float
            The step, or ``nan`` for runs that are not inside the band at the last step.
        """
        tol = as_positive(tol, "tol")
        k = settled_from(np.max(np.abs(self.x), axis=1) < tol)  # nan counts as outside
        return np.where(k < 0, np.nan, k.astype(float))

    def captured(self, tol=0.3, last=10):
        """Which runs stay within ``max_j |x_j| < tol`` throughout their last ``last`` steps.

        Parameters
        ----------
        tol : float
            Half-width of the band around ``z*``.
        last : int
            Number of final time points that must all be inside the band.

        Returns
        -------
        (n_runs,) ndarray of bool
            True for the runs whose ``max_j |x_j|`` is below ``tol`` at each of their last
            ``last`` time points (all of them when the run is shorter).

        Raises
        ------
        FPDArgumentError
            ``tol`` not a real number or ``last`` not an integer.
        FPDValueError
            ``tol`` not finite and positive, or ``last`` below 1.

        Notes
        -----
        A captured run fluctuates around ``z*`` by the noise; an uncaptured one is chaotic or
        has diverged (non-finite states). The default ``tol`` lies between the noise band of a
        captured lattice (max over 30 sites about 0.06 at noise variance 1e-4 and 0.2 at 1e-3)
        and the chaotic amplitude (``max_j |x_j|`` of 0.6-0.75 for ``3.7 <= a <= 4``).
        """
        tol = as_positive(tol, "tol")
        last = _count(last, "last", minimum=1)
        tail = self.x[:, :, -min(last, self.x.shape[2]) :]
        return np.all(np.max(np.abs(tail), axis=1) < tol, axis=1)


def _count(v, name, minimum=0):
    """``as_int`` with the lattice's wording: ``"{name} must be an integer >= {minimum}"``."""
    return as_int(v, name, minimum=minimum, expected=f"an integer >= {minimum}")


def _initial_states(x0, L, n_runs):
    """``x0``: a scalar (every site), ``(L,)`` or ``(L, n_runs)`` (the package's one
    convention, :func:`~fpd_control.design.simulation.initial_states`) -> the ``(n_runs, L)``
    rows the recursion advances."""
    if x0 is None or isinstance(x0, (bool, np.bool_)):
        raise FPDArgumentError(f"x0 must be a scalar or an array of real numbers, got {x0!r}")
    if isinstance(x0, (numbers.Number, str, np.generic)):
        expected = f"a scalar, a ({L},) or a ({L}, {n_runs}) array of real numbers"
        value = as_real_array(x0, "x0", expected)
        if not np.isfinite(value):
            raise FPDValueError("x0 must be finite, got NaN or Inf entries")
        return np.full((n_runs, L), float(value))
    X0 = initial_states(x0, "x0", L, runs=n_runs)
    return np.array(np.broadcast_to(X0.T if X0.ndim == 2 else X0, (n_runs, L)))


def _chol(G, name):
    G = as_matrix(G, name, spd=True)
    return scipy.linalg.cholesky(G, lower=True)


def _feedback(controller, L):
    """Controller -> ``(K (m, L), k0 (m,), Lv (m, p), B_controller (L, m) or None)``."""
    if isinstance(getattr(controller, "design", None), FPDDesign):
        controller = controller.design  # FPDController
    if isinstance(controller, FPDDesign):
        if getattr(controller, "horizon", None) is not None:
            raise FPDArgumentError(
                "controller must be a stationary design (horizon=None); "
                f"got a finite-horizon design (horizon={controller.horizon})"
            )
        K = as_matrix(controller.K, "controller.K", (None, L))
        return (
            K,
            np.asarray(controller.k0, float),
            _chol(controller.controller_cov, "controller.controller_cov"),
            np.asarray(controller.B, float),
        )
    if hasattr(controller, "global_gain") and hasattr(controller, "controller_covs_"):
        K = controller.global_gain()
        if K.shape[1] != L:
            raise FPDDimensionError(
                f"controller (DistributedFPD) has {K.shape[1]} nodes, the lattice has L = {L}"
            )
        blocks = [
            _chol(G, f"controller.controller_covs_[{i}]")
            for i, G in enumerate(controller.controller_covs_)
        ]
        Lv = (
            scipy.sparse.block_diag(blocks, format="csr")
            if scipy.sparse.issparse(K)
            else (scipy.linalg.block_diag(*blocks))
        )
        return K, np.zeros(K.shape[0]), Lv, controller.input_matrix()
    if isinstance(controller, control.StateSpace):
        # a static randomised controller with inputs (x, v), e.g. FPDController: u = D [x; v]
        if controller.nstates != 0 or controller.ninputs < L:
            raise FPDArgumentError(
                "controller as a StateSpace must be static (no states) with inputs the "
                f"{L} lattice deviations then noise inputs, got {controller.nstates} states "
                f"and {controller.ninputs} inputs"
            )
        D = np.asarray(controller.D, float)
        k0 = np.asarray(getattr(controller, "k0", np.zeros(D.shape[0])), float).reshape(-1)
        return -D[:, :L], k0, D[:, L:], None
    if isinstance(controller, tuple) and len(controller) == 2:
        K = as_matrix(controller[0], "controller[0] (K)", (None, L))
        m = K.shape[0]
        return (
            K,
            np.zeros(m),
            _chol(
                as_matrix(controller[1], "controller[1] (controller_cov)", (m, m)),
                "controller[1] (controller_cov)",
            ),
            None,
        )
    raise FPDArgumentError(
        "controller must be an FPDDesign, an FPDController (static StateSpace), a fitted "
        f"DistributedFPD or a (K, controller_cov) pair, got {type(controller).__name__}"
    )


def _cov_factor(cov, m):
    """``controller_cov`` (scalar, (m,) or (m, m)) -> a factor ``L_v`` with ``L_v L_v' = cov``."""
    if isinstance(cov, (bool, np.bool_)):
        raise FPDArgumentError(
            f"controller_cov must be a variance, ({m},) variances or an "
            f"({m}, {m}) SPD matrix, got {cov!r}"
        )
    kind, value = as_node_covariance(cov, "controller_cov", m, spd=True, keep_sparse=False)
    if kind == "diag":
        return np.diag(np.sqrt(value))
    return scipy.linalg.cholesky(value, lower=True)


def _max_abs_diff(P, Q):
    if scipy.sparse.issparse(P) or scipy.sparse.issparse(Q):
        D = scipy.sparse.csr_matrix(P) - scipy.sparse.csr_matrix(Q)
        return float(abs(D).max()) if D.nnz else 0.0
    return float(np.max(np.abs(np.asarray(P) - np.asarray(Q)), initial=0.0))


def _noise(noise_cov, L, p, n_runs, steps, rng):
    """The process noise ``kappa`` (n_runs, steps, L) and the controller noise ``v``
    (n_runs, steps, p), drawn by the package's one seeding rule
    (:func:`~fpd_control.design.simulation.noise_blocks`): for each block of 64 steps,
    standard normals ``(64, L, n_runs)`` for ``kappa`` (times a factor of ``noise_cov``; none
    without process noise), then ``(64, p, n_runs)`` for ``v``. Zeros when ``rng`` is
    ``None`` (no noise)."""
    kappa, V = np.zeros((steps, L, n_runs)), np.zeros((steps, p, n_runs))
    if rng is not None:
        factor = None
        if noise_cov is not None:
            factor = (
                np.sqrt(noise_cov)[:, None]
                if noise_cov.ndim == 1
                else scipy.linalg.cholesky(noise_cov, lower=True)
            )
        sizes = ([L] if factor is not None else []) + [p]
        for k0, k1, draws in noise_blocks(rng, sizes, n_runs, steps):
            if factor is not None:
                z = draws[0]
                kappa[k0:k1] = z * factor if factor.shape[1] == 1 else factor @ z
            V[k0:k1] = draws[-1]
    # computed run-major: one (n_runs, L) slab per step
    return kappa.transpose(2, 0, 1), V.transpose(2, 0, 1)


class _Law:
    """The switched, saturated feedback ``u = sat(on * (-K x + k0 + Lv v))`` on (R, L) arrays;
    shared by both simulation paths so they compute the same numbers."""

    def __init__(self, K, k0, Lv, t_on, radius, capture, umax):
        self.K, self.k0, self.Lv = K, k0, Lv
        self.t_on, self.radius, self.umax = t_on, radius, umax
        self.local = capture == "local" and radius is not None
        if self.local:  # actuator k watches the support of its gain row
            self.support = (scipy.sparse.csr_matrix(K) != 0).astype(float)

    def __call__(self, t, X, V):
        R = X.shape[0]
        m = self.K.shape[0]
        U = np.asarray(self.K @ X.T).T
        U = -U + self.k0
        if self.Lv.shape[1]:
            U = U + np.asarray(self.Lv @ V.T).T
        on = np.full((R, m), t >= self.t_on)
        if self.radius is not None:
            with np.errstate(invalid="ignore"):
                outside = ~(np.abs(X) < self.radius)
            if self.local:
                on &= np.asarray(self.support @ outside.T.astype(float)).T == 0
            else:
                on &= ~np.any(outside, axis=1, keepdims=True)
        U = np.where(on, U, 0.0)
        if self.umax is not None:
            U = np.clip(U, -self.umax, self.umax)
        return U, on


def simulate_lattice(
    lattice,
    controller,
    x0,
    steps,
    *,
    rng=None,
    n_runs=1,
    saturation=None,
    capture_radius=None,
    capture="global",
    t_on=0,
    model="nonlinear",
    noise=True,
    method="fast",
    controller_cov=None,
):
    """Simulate a stochastic coupled map lattice under linear randomised FPD feedback.

    Parameters
    ----------
    lattice : control.NonlinearIOSystem
        A lattice from :func:`fpd_control.coupled_map_lattice` with ``L`` sites and the
        actuators ``B`` (L, m) the controller was designed for; its ``noise_cov`` is the
        process noise (none if ``None``).
    controller : FPDDesign, FPDController, DistributedFPD or (K, controller_cov)
        Stationary feedback ``u = -K x + k0 + L_v v`` in deviation coordinates: a global
        design (``K`` (m, L), ``L_v L_v' = controller_cov``), the static ``FPDController``
        (``u = D [x; v]``), a fitted ``DistributedFPD`` (``K = global_gain()``, ``L_v`` block
        diagonal from ``controller_covs_``: every subsystem draws its own standard-normal noise).
    x0 : float, (L,) or (L, n_runs) array_like
        Initial deviation ``x_0 = z_0 - z*``: one value for every site, one state shared by
        all runs, or one column per run (the package's one convention, as
        :func:`~fpd_control.simulate` and python-control's ``X0``: ``x0`` is the result's
        ``states[:, :, 0]``). An ``(n_runs, L)`` array is refused with a message to
        transpose it; a square one is read by columns.
    steps : int
        Number of steps ``T``.
    rng : None, int or numpy.random.Generator
        Random source, drawn by the package's one seeding rule
        (:func:`~fpd_control.design.simulation.noise_blocks`): for each block of 64 steps,
        standard normals ``(64, L, n_runs)`` for the process noise (when the lattice has
        one), then ``(64, p, n_runs)`` for the controller noise.
    n_runs : int
        Number of independent runs (the noise differs, ``x0`` may too).
    saturation : float or (m,) array_like, optional
        Clip every input to ``|u_k| <= saturation_k``.
    capture_radius : float, optional
        Switch feedback on only while the deviation is inside ``max |x_j| < capture_radius``
        (checked per run and per step; off means ``u = 0``, no controller noise).
    capture : {'global', 'local'}
        ``'global'``: all actuators on when the whole lattice is inside the radius.
        ``'local'``: actuator ``k`` on when the sites its gain row reads (``K[k] != 0``, the
        subsystem's window for a distributed design) are inside.
    t_on : int
        Feedback off before step ``t_on`` (to show the uncontrolled lattice first).
    model : {'nonlinear', 'linear'}
        The lattice map (eqs 36/38), or its linearisation ``x' = A x + B u + kappa`` at
        ``lattice.fixed_point`` (eqs 39/42, what the paper simulates).
    noise : bool
        ``False`` sets process and controller noise to zero: the mean-feedback response.
    method : {'fast', 'iosys'}
        Vectorised numpy loop over all runs, or :func:`control.input_output_response` of the
        interconnection (lattice or its linear ``StateSpace``, with a static controller
        ``NonlinearIOSystem``), one run after the other. Both give the same result.
    controller_cov : float, (m,) or (m, m) array_like, optional
        Replace the controller's own covariance by this one (a variance for every input,
        per-input variances, or an SPD matrix), keeping its mean gain. For example the ideal
        controller's ``Gamma``, which is what the paper's eq (21) uses as the covariance of the
        randomised controller, instead of the optimal ``inv(inv(Gamma) + B' S B)``.

    Returns
    -------
    LatticeSimulation
        Time-last arrays ``x`` (n_runs, L, T + 1), ``u`` (n_runs, m, T), ``active``, the
        noise, and helpers ``z``, ``settling_time(tol)``, ``captured(tol, last)``.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Invalid arguments; the controller's actuators differ from the lattice's.

    Notes
    -----
    One step, with ``on`` the switching rule and ``sat`` the clip:

    ``u_t = sat(on_t (-K x_t + k0 + L_v v_t))``,
    ``z_{t+1} = f((1 - 2 eps) z_t + eps (S + S') z_t) + B u_t + kappa_t``.

    Linear feedback from a linearisation captures the chaotic lattice only near ``z*``. At
    ``a = 3.9``, ``eps = 0.33``, pins at sites 1 and 5 of the 5-site lattice, noise variance
    ``1e-3`` and always-on feedback, 69 % of 1000 runs started within 0.05 of ``z*`` are
    captured (:meth:`LatticeSimulation.captured` after 100 steps), against 5.1 % of 1000 runs
    started uniformly in ``[0, 1]`` (measured with this function, seeds 0 and 1). Hence
    ``capture_radius`` (OGY-style switching) and ``saturation``. Non-finite states of a
    diverged run stay non-finite (no warning).

    The random draws are independent of ``controller_cov`` and of the layout of the result:
    the same ``rng`` gives the same process and controller noise ``v``.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §IV (eqs 36-42) and eqs (20)/(40) for the controlled linear lattice.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> from fpd_control.lattice.closed_loop import simulate_lattice
    >>> lat = fpd.coupled_map_lattice(5, 3.0, 0.33, noise_cov=1e-3, actuators=[0, 4])
    >>> A = fpd.cml_jacobian(5, 3.0, 0.33)
    >>> d = fpd.fpd_design(A, lat.actuators, Sigma=1e-3 * np.eye(5), Gamma=0.1 * np.eye(2))
    >>> fast = simulate_lattice(lat, d, 0.25, 30, rng=1)
    >>> slow = simulate_lattice(lat, d, 0.25, 30, rng=1, method="iosys")
    >>> bool(np.allclose(fast.x, slow.x, atol=1e-12) and fast.captured()[0])
    True

    The ideal's ``Gamma`` as the controller covariance (as the paper writes it) spreads the
    inputs more than the optimum does:

    >>> kw = dict(rng=1, n_runs=20, model="linear")
    >>> ideal = simulate_lattice(lat, d, 0.0, 200, controller_cov=0.1, **kw)
    >>> opt = simulate_lattice(lat, d, 0.0, 200, **kw)
    >>> bool(ideal.u.std() > 3 * opt.u.std())
    True
    """
    check_option(method, "method", METHODS)
    check_option(model, "model", MODELS)
    check_option(capture, "capture", CAPTURE)
    if not isinstance(noise, (bool, np.bool_)):
        raise FPDArgumentError(f"noise must be True or False, got {noise!r}")
    _check_lattice(lattice)
    L = lattice.nsites
    steps = _count(steps, "steps")
    n_runs = _count(n_runs, "n_runs", minimum=1)
    t_on = _count(t_on, "t_on")
    law = _law(lattice, controller, controller_cov, t_on, saturation, capture_radius, capture)
    zstar = np.asarray(lattice.fixed_point, float)
    X0 = _initial_states(x0, L, n_runs)
    rng = as_rng(rng)
    kappa, V = _noise(lattice.noise_cov, L, law.Lv.shape[1], n_runs, steps, rng if noise else None)
    A = (
        cml_jacobian(L, lattice.a, lattice.eps, at=zstar, sparse=True)
        if model == "linear"
        else None
    )
    run = _fast if method == "fast" else _iosys
    x, u, active = run(lattice, law, A, X0, kappa, V, zstar)
    # computed run-major (one (n_runs, L) slab per step); returned time-last, as views
    x, u, active, kappa, V = (np.moveaxis(arr, 1, 2) for arr in (x, u, active, kappa, V))
    return LatticeSimulation(
        t=np.arange(steps + 1),
        x=x,
        u=u,
        active=active,
        fixed_point=zstar,
        process_noise=kappa,
        controller_noise=V,
        model=model,
        method=method,
    )


def _check_lattice(lattice):
    """A lattice of :func:`~fpd_control.coupled_map_lattice` with a fixed point."""
    for attr in ("nsites", "actuators", "fixed_point", "eps", "a"):
        if not hasattr(lattice, attr):
            raise FPDArgumentError(
                "lattice must be a system made by coupled_map_lattice(), "
                f"got {type(lattice).__name__} without '{attr}'"
            )
    if lattice.fixed_point is None:
        raise FPDValueError(
            "lattice.fixed_point is None: this heterogeneous lattice has no "
            "fixed point to linearise about (see cml_fixed_point)"
        )


def _law(lattice, controller, controller_cov, t_on, saturation, capture_radius, capture):
    """The switched, saturated feedback of ``controller`` on the lattice's actuators."""
    B = lattice.actuators
    m = B.shape[1]
    K, k0, Lv, B_ctrl = _feedback(controller, lattice.nsites)
    if controller_cov is not None:
        Lv = _cov_factor(controller_cov, K.shape[0])
    if K.shape[0] != m:
        raise FPDDimensionError(
            f"controller has {K.shape[0]} inputs, the lattice has m = {m} actuators"
        )
    if B_ctrl is not None:
        if B_ctrl.shape != B.shape:
            raise FPDDimensionError(
                f"the controller's input matrix is {B_ctrl.shape}, the "
                f"lattice's actuators are {B.shape}"
            )
        if _max_abs_diff(B_ctrl, B) > 1e-12:
            raise FPDValueError(
                "the controller was designed for other actuators than the "
                "lattice's: build the lattice with actuators=<its B>"
            )
    k0 = as_vector(k0, "controller k0", m)
    if isinstance(saturation, (bool, np.bool_)):
        raise FPDArgumentError(
            f"saturation must be a positive number or ({m},) array, got {saturation!r}"
        )
    umax = None if saturation is None else as_vector(saturation, "saturation", m)
    if umax is not None and np.any(umax <= 0):
        raise FPDValueError("saturation must be positive")
    radius = None if capture_radius is None else as_positive(capture_radius, "capture_radius")
    return _Law(K, k0, Lv, t_on, radius, capture, umax)


def _fast(lattice, law, A, X0, kappa, V, zstar):
    n_runs, steps, L = kappa.shape
    B = lattice.actuators
    a, eps = lattice.a, lattice.eps
    m = B.shape[1]
    x = np.empty((n_runs, steps + 1, L))
    u = np.empty((n_runs, steps, m))
    active = np.empty((n_runs, steps, m), bool)
    x[:, 0] = X0
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(steps):
            X = x[:, t]
            U, on = law(t, X, V[:, t])
            u[:, t], active[:, t] = U, on
            if A is None:
                y = diffusive_coupling(X + zstar, eps)
                Z = a * y * (1.0 - y) + kappa[:, t]
                if m:
                    Z = Z + np.asarray(B @ U.T).T
                x[:, t + 1] = Z - zstar
            else:
                Xn = np.asarray(A @ X.T).T + kappa[:, t]
                if m:
                    Xn = Xn + np.asarray(B @ U.T).T
                x[:, t + 1] = Xn
    return x, u, active


def _iosys(lattice, law, A, X0, kappa, V, zstar):
    n_runs, steps, L = kappa.shape
    B = lattice.actuators
    m = B.shape[1]
    p = V.shape[2]
    zs = [f"z[{j}]" for j in range(L)]
    us = [f"u[{k}]" for k in range(m)]
    ks = [f"kappa[{j}]" for j in range(L)]
    vs = [f"v[{k}]" for k in range(p)]
    if A is None:
        plant, offset = lattice, zstar
    else:  # the linearised lattice in deviation coordinates, as a StateSpace
        Bd = B.toarray() if scipy.sparse.issparse(B) else np.asarray(B)
        plant = control.ss(
            A.toarray(),
            np.hstack([Bd, np.eye(L)]),
            np.eye(L),
            np.zeros((L, m + L)),
            dt=1,
            inputs=us + ks,
            states=zs,
            outputs=zs,
            name="linearised_lattice",
        )
        offset = np.zeros(L)

    def output(t, _, w, params):
        U, _on = law(int(round(t)), (w[:L] - offset)[None, :], w[L:][None, :])
        return U[0]

    ctrl = control.nlsys(None, output, inputs=zs + vs, outputs=us, dt=1, name="fpd_feedback")
    clsys = control.interconnect(
        [plant, ctrl], inplist=ks + vs, outlist=zs + us, inputs=ks + vs, outputs=zs + us, dt=1
    )
    T = np.arange(steps + 1)
    x = np.empty((n_runs, steps + 1, L))
    u = np.empty((n_runs, steps, m))
    for r in range(n_runs):
        W = np.zeros((L + p, steps + 1))
        W[:L, :steps], W[L:, :steps] = kappa[r].T, V[r].T
        with np.errstate(over="ignore", invalid="ignore"):
            resp = control.input_output_response(clsys, T, W, X0=X0[r] + offset)
        x[r] = resp.outputs[:L].T - offset
        u[r] = resp.outputs[L:, :steps].T
    # the switching rule is a function of the state: recompute it from the trajectory
    active = np.empty((n_runs, steps, m), bool)
    for t in range(steps):
        active[:, t] = law(t, x[:, t], V[:, t])[1]
    return x, u, active

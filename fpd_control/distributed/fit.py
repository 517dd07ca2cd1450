"""The fit loop of a distributed design: rounds of message passing and their safeguards.

:func:`message_passing` runs the rounds of :mod:`~fpd_control.distributed.rounds` (local
designs, closed-loop rows, damped messages) from the initial external rows until the local
gains agree (``max |K^(k) - K^(k-1)| < tol * damping``), with the safeguards of
``fit(adaptive=True)``:

- a local design that fails in a later round keeps its previous model and design;
- a residual ten times the best so far (divergence, ``_GROWTH``), or fifteen rounds without
  a new best (stall, ``_PATIENCE``), halves the damping and restarts from the best iterate;
- below a damping of 1/64 (``_MIN_ADAPTIVE_DAMPING``) the fit stops, as after ``max_iter``
  rounds; a fit that does not converge keeps the best iterate.

With ``fit(acceleration='anderson')`` (the default) the damped messages of eq (35) are mixed
with those of the last rounds by Anderson acceleration (:class:`Anderson`); an accelerated
step that does not shrink the fixed-point residual, a local design that fails, or a back-off
of the damping starts the mixing afresh from plain damped steps, and the safeguards above
stay as they are.

Its state is a :class:`FitState`; the options, validated, a :class:`FitOptions`.
"""

import dataclasses
import time

import numpy as np
import scipy.linalg
import scipy.sparse

from .._progress import Progress
from ..errors import FPDArgumentError
from ..numerics.validation import as_int, as_real, as_rng, check_option
from .diagnosis import raise_local_failure, worst_subsystems
from .executors import check_executor
from .rounds import SOLVERS, Iterate, keep_previous, local_designs, messages

__all__ = [
    "INITS",
    "ACCELERATIONS",
    "MIN_DAMPING",
    "DEFAULT_EXTERNAL_RANK",
    "FitOptions",
    "FitState",
    "BestIterate",
    "Anderson",
    "message_passing",
]

#: Choices of ``fit(init=...)``: the initial external rows.
INITS = ("zero", "random", "open-loop")
#: Choices of ``fit(acceleration=...)``.
ACCELERATIONS = ("anderson", None)
#: Default of ``fit(external_rank=...)``: a window with more external nodes designs on a
#: reduced model of at most this many of their directions. 64 keeps ``D`` of scale-free fits
#: within 1e-6 relative of the full design at 10^3-10^4 nodes (docs/distributed.rst, "Hubs"),
#: where 32 can stall the message passing at 10^4 nodes.
DEFAULT_EXTERNAL_RANK = 64
#: Smallest ``damping`` accepted: below it a damped update moves the models by less than
#: their rounding error, and unmoved models would look converged.
MIN_DAMPING = 1e-6
# Safeguards of the message passing (fit(adaptive=True)): a residual this many times the
# best so far means divergence, this many rounds without a new best a stall; either halves
# the damping and restarts from the best iterate, down to _MIN_ADAPTIVE_DAMPING.
_GROWTH = 10.0
_PATIENCE = 15
_MIN_ADAPTIVE_DAMPING = 1.0 / 64
_HISTORY = ("residual", "spectral_radius", "damping", "failed", "time")

# Anderson acceleration mixes the messages of this many past rounds (three do as well as
# five or eight on the benchmark networks, at 2 * 3 vectors of the external rows' size).
_ANDERSON_DEPTH = 3


@dataclasses.dataclass
class FitOptions:
    """The arguments of :meth:`fpd_control.DistributedFPD.fit`, validated when made (see its
    Raises); ``rng`` becomes a ``numpy.random.Generator``."""

    max_iter: int
    tol: float
    damping: float
    init: str
    rng: np.random.Generator
    executor: object
    progress: bool
    solver: str
    adaptive: bool
    timeout: float | None
    track_radius: int
    acceleration: str | None = "anderson"
    external_rank: int | None = DEFAULT_EXTERNAL_RANK

    def __post_init__(self):
        check_option(self.init, "init", INITS)
        check_option(self.acceleration, "acceleration", ACCELERATIONS)
        check_option(self.solver, "solver", SOLVERS)
        self.max_iter = as_int(self.max_iter, "max_iter", minimum=1, expected="a positive integer")
        self.tol = as_real(self.tol, "tol", 0.0, 1e300, lo_open=True)
        self.damping = as_real(self.damping, "damping", MIN_DAMPING, 1.0)
        if not isinstance(self.adaptive, (bool, np.bool_)):
            raise FPDArgumentError(f"adaptive must be True or False, got {self.adaptive!r}")
        if self.timeout is not None:
            self.timeout = as_real(self.timeout, "timeout", 0.0, 1e12, lo_open=True)
        self.track_radius = as_int(
            self.track_radius,
            "track_radius",
            minimum=0,
            expected="a non-negative integer (largest n tracked)",
        )
        if self.external_rank is not None:
            self.external_rank = as_int(
                self.external_rank,
                "external_rank",
                minimum=1,
                expected="a positive integer or None",
            )
        self.executor = check_executor(self.executor)
        self.rng = as_rng(self.rng)


@dataclasses.dataclass
class BestIterate:
    """The iterate of the smallest residual so far (the safeguards restart from it)."""

    residual: float
    round: int  # the round it was found in, or of the last restart (patience counts from it)
    iterate: Iterate


@dataclasses.dataclass
class FitState:
    """Where the message passing is, and, once it stopped, how it ended.

    Attributes
    ----------
    models : (M,) ndarray
        The flat window models the next round designs from.
    previous : Iterate
        The last round's designs (after the back-off of failed ones): what the fit keeps.
    damping : float
        The weight of the messages now.
    history : dict of list
        Per round (the keys of ``DistributedFPD.history_``).
    best : BestIterate or None
        The best iterate so far (``adaptive`` fits, from round 2).
    rounds : int
        Rounds performed.
    converged : bool
    stop : str or None
        Why the fit stopped early (divergence, stall, a failed local design), if it did.
    worst : ndarray of int
        The subsystems whose gains moved most in the last round, for a fit that stopped
        without converging.
    """

    models: np.ndarray
    previous: Iterate
    damping: float
    history: dict = dataclasses.field(default_factory=lambda: {k: [] for k in _HISTORY})
    best: BestIterate | None = None
    rounds: int = 0
    converged: bool = False
    stop: str | None = None
    worst: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    anderson: "Anderson | None" = None


class Anderson:
    """Anderson acceleration (type II) of the damped message map of eq (35).

    The fixed point sought is ``x = g(x)``, ``x`` the external rows of all window models (the
    entries ``layout.messages.rows``) and ``g(x) = (1 - damping) x + damping m(x)``, ``m(x)``
    the messages of the designs made from ``x``. With the residuals ``f_k = g(x_k) - x_k``
    of the last ``depth + 1`` rounds, the next iterate is

    ``x_{k+1} = g(x_k) - sum_j gamma_j (g(x_{j+1}) - g(x_j))``,
    ``gamma = argmin || f_k - sum_j gamma_j (f_{j+1} - f_j) ||_2``,

    a plain damped step when there is no history. A step after an accelerated one whose
    residual ``||f_k||`` is not smaller forgets the history (:meth:`reset`), so that the
    iteration falls back on plain damped steps and the fit's safeguards.

    Parameters
    ----------
    depth : int
        Past rounds mixed (at most).

    References
    ----------
    H. F. Walker and P. Ni, "Anderson acceleration for fixed-point iterations", SIAM J.
    Numer. Anal. 49 (2011) 1715-1735.

    Examples
    --------
    A linear contraction ``g(x) = M x + c`` of two unknowns: two accelerated steps find its
    fixed point exactly.

    >>> import numpy as np
    >>> M, c = np.array([[0.5, 0.4], [-0.3, 0.6]]), np.array([1.0, 2.0])
    >>> aa, x = Anderson(3), np.zeros(2)
    >>> for _ in range(4):
    ...     x = aa.step(x, M @ x + c)
    >>> bool(np.allclose(x, np.linalg.solve(np.eye(2) - M, c), rtol=1e-12))
    True
    """

    def __init__(self, depth):
        self.depth = depth
        self.reset()

    def reset(self):
        """Forget the history: the next step is a plain damped one."""
        self._dF, self._dG = [], []
        self._f = self._g = None
        self._residual = np.inf
        self.accelerated = False

    def step(self, x, g):
        """The next iterate from ``x`` and the damped messages ``g = g(x)`` (both (R,))."""
        f = g - x
        residual = float(np.linalg.norm(f))
        if self.accelerated and not residual < self._residual:
            self.reset()  # the accelerated step did not help: plain steps from here
        if self._f is not None:
            self._dF.append(f - self._f)
            self._dG.append(g - self._g)
            if len(self._dF) > self.depth:
                del self._dF[0], self._dG[0]
        self._f, self._g, self._residual = f, g, residual
        self.accelerated = bool(self._dF) and np.isfinite(residual)
        if not self.accelerated:
            return g
        with np.errstate(all="ignore"):
            gamma = _least_squares(self._dF, f)
            if not np.all(np.isfinite(gamma)):
                self.reset()
                return g
            x_next = g.copy()
            for c, dg in zip(gamma, self._dG, strict=True):
                x_next -= c * dg
        if not np.all(np.isfinite(x_next)):
            self.reset()
            return g
        return x_next


def _least_squares(columns, f):
    """``argmin_gamma || f - sum_j gamma_j columns[j] ||_2`` for a few long columns.

    By modified Gram-Schmidt with reorthogonalisation (the QR of the history of Walker and
    Ni), from dot products and vector updates: no (R, k) stack and no SVD (at 10**5 nodes of
    a scale-free graph, R ~ 10**7, ``lstsq`` of the stacked columns took 12 % of a fit), and
    as accurate as a QR (the normal equations lose the small directions that extrapolate
    heavily damped steps). The columns are scaled by one common factor and ``f`` by its own
    (largest entry 1), so entries near the float range neither overflow nor underflow. A
    column whose distance to the span of the previous ones is below ``1e-12`` of the
    largest column's norm is dropped (the rank decision of ``lstsq``'s default ``rcond``,
    which would otherwise fit the rounding with large coefficients); so are columns that
    are not finite. ``f`` not finite, or no column left: all coefficients 0 (a plain step).
    """
    k = len(columns)
    gamma = np.zeros(k)
    usable = [j for j, c in enumerate(columns) if np.all(np.isfinite(c))]
    scale = max((np.max(np.abs(columns[j]), initial=0.0) for j in usable), default=0.0)
    scale_f = np.max(np.abs(f), initial=0.0)
    if not (scale > 0 and np.isfinite(scale_f) and scale_f > 0):
        return gamma
    scaled = {j: columns[j] / scale for j in usable}
    largest = max(np.linalg.norm(c) for c in scaled.values())
    R = np.zeros((k, k))
    kept, basis = [], []
    for j, v in scaled.items():
        for _ in range(2):  # twice is enough (a nearly dependent column loses orthogonality)
            for i, q in zip(kept, basis, strict=True):
                c = q @ v
                R[i, j] += c
                v -= c * q
        R[j, j] = np.linalg.norm(v)
        if R[j, j] > 1e-12 * largest:  # numerically outside the span of the kept ones
            kept.append(j)
            basis.append(v / R[j, j])
    if kept:
        rhs = np.array([q @ (f / scale_f) for q in basis])
        gamma[kept] = scipy.linalg.solve_triangular(R[np.ix_(kept, kept)], rhs)
        gamma *= scale_f / scale
    return np.where(np.isfinite(gamma), gamma, 0.0)


def message_passing(problems, options, closed_loop_matrix):
    """Run the rounds until the local gains agree, or a safeguard or ``max_iter`` stops them.

    Parameters
    ----------
    problems : LocalProblems
    options : FitOptions
    closed_loop_matrix : callable
        The true global loop ``A - sum_i B_i K_i E_i`` of flat gains ``K`` (dense or sparse),
        for the spectral radius recorded per round.

    Returns
    -------
    FitState
        Its ``previous`` is the design to keep (the best iterate of a fit that did not
        converge).

    Raises
    ------
    NotStabilizableError, DesignError
        A local design of the first round could not be made (named by the message).
    ExecutorError
        The executor failed or timed out.
    """
    state = _first_state(problems.layout, options)
    if options.acceleration == "anderson":
        state.anderson = Anderson(_ANDERSON_DEPTH)
    with Progress(options.max_iter, "DistributedFPD rounds", enabled=options.progress) as bar:
        for rnd in range(1, options.max_iter + 1):
            state.rounds = rnd
            if _round(problems, options, state, bar, closed_loop_matrix):
                break
        bar.postfix = (
            "converged" if state.converged else "not converged"
        ) + f": max|dK| {state.history['residual'][-1]:.2e}"
    best = state.best
    if not state.converged and best is not None and best.residual < state.history["residual"][-1]:
        state.previous = best.iterate  # keep the best iterate
    return state


def unstarted(problems, options, error, Gamma_flat):
    """The :class:`FitState` of a message passing whose first round failed with ``error``:
    no round, zero gains, the ideal controller covariances ``Gamma_i`` (what the structured
    fallback starts from, :func:`~fpd_control.distributed.structured.structured_fallback`)."""
    state = _first_state(problems.layout, options, Gamma_flat.copy())
    state.stop = f"its first round could not be designed ({error})"
    return state


def _first_state(layout, options, G=None):
    """The state before round 1: the initial window models, zero gains, covariances ``G``."""
    models = _initial_models(layout, options.init, options.rng)
    zero = np.zeros(layout.gain_ptr[-1])
    previous = Iterate(models.copy(), zero, G, [None] * len(layout.groups))
    return FitState(models=models, previous=previous, damping=options.damping)


def _initial_models(layout, init, rng):
    """The flat window models of round 1: own rows from ``A``, external rows as ``init``."""
    rows = layout.messages.rows
    models = layout.open_loop.copy()
    if init == "zero":
        models[rows] = 0.0
    elif init == "random":  # the paper's random diagonal a_ee ~ U(-1, 1)
        s_of = np.repeat(layout.size, layout.size**2)
        t = np.arange(models.size) - np.repeat(layout.model_ptr[:-1], layout.size**2)
        diag = rows[(t % (s_of + 1) == 0)[rows]]
        models[rows] = 0.0
        models[diag] = rng.uniform(-1.0, 1.0, diag.size)
    return models


def _round(problems, options, state, bar, closed_loop_matrix):
    """One round: local designs (eqs 31-32), the residual and the safeguards, then the damped
    messages (eqs 34-35) unless the fit stops. Returns whether it stops."""
    t0 = time.perf_counter()
    rnd, L = state.rounds, problems.layout
    new, failures = local_designs(
        problems,
        state.models,
        state.previous.P,
        rnd,
        solver=options.solver,
        executor=options.executor,
        timeout=options.timeout,
        external_rank=options.external_rank,
    )  # eqs (31)-(32)
    if failures and (rnd == 1 or not options.adaptive):
        if rnd == 1:
            raise_local_failure(L, state.models, failures[0], options.init)
        state.stop = f"a local design failed in round {rnd}: {failures[0].message}"
        state.rounds = rnd - 1  # the designs of the round before are kept
        return True
    if failures:  # keep the previous model and design of these
        new = keep_previous(problems, failures, new, state.previous)
        if state.anderson is not None:
            state.anderson.reset()
    moved = np.abs(new.K - state.previous.K)
    track = L.n <= options.track_radius
    resid = _record(state, new, len(failures), track, closed_loop_matrix)
    bar.update(postfix=f"max|dK| {resid:.2e}")
    state.models = new.models
    state.previous = dataclasses.replace(new, models=new.models.copy())
    stop = _stops(problems, options, state, resid, moved, failures)
    if not stop:  # closed-loop rows (eq 34) and damped messages (eq 35)
        _next_models(L, state)
    state.history["time"].append(time.perf_counter() - t0)
    return stop


def _next_models(layout, state):
    """Move the external rows of ``state.models`` (in place) towards the closed-loop rows of
    their owners' designs ``state.previous.K``: damped (eq 35), Anderson-mixed if
    accelerated."""
    rows = layout.messages.rows
    x = state.models[rows]
    received = messages(layout, state.models, state.previous.K)  # eqs (34)-(35)
    g = (1.0 - state.damping) * x + state.damping * received  # eq (35), damped
    state.models[rows] = g if state.anderson is None else state.anderson.step(x, g)


def _record(state, new, failed, track, closed_loop_matrix):
    """Append the round to the history (the global loop's spectral radius if ``track``);
    returns its residual ``max |K^(k) - K^(k-1)|``."""
    resid = float(np.max(np.abs(new.K - state.previous.K))) if new.K.size else 0.0
    if not np.isfinite(resid):
        resid = np.inf
    h = state.history
    h["residual"].append(resid)
    h["damping"].append(state.damping)
    h["failed"].append(failed)
    h["spectral_radius"].append(_dense_radius(closed_loop_matrix(new.K)) if track else np.nan)
    return resid


def _stops(problems, options, state, resid, moved, failures):
    """Whether the fit stops after this round: converged, a safeguard's end, or ``max_iter``."""
    rnd = state.rounds
    has_messages = problems.layout.messages.rows.size > 0
    if (not has_messages) or (rnd > 1 and resid < options.tol * state.damping and not failures):
        state.converged = True
        return True
    if options.adaptive and rnd > 1 and _safeguard(problems, state, resid, moved):
        return True
    if rnd == options.max_iter:
        state.worst = worst_subsystems(moved, problems.layout)
        return True
    return False


def _safeguard(problems, state, resid, moved):
    """A new best iterate is kept; divergence or a stall halves the damping and restarts from
    the best, or stops the fit below the smallest damping. Returns whether it stops."""
    best, rnd = state.best, state.rounds
    if best is None or resid < best.residual:
        state.best = BestIterate(resid, rnd, state.previous)
        return False
    diverged = resid > _GROWTH * best.residual
    if not diverged and rnd - best.round < _PATIENCE:
        return False
    why = "diverged" if diverged else "stalled"
    if state.damping / 2 < _MIN_ADAPTIVE_DAMPING:
        state.stop = (
            f"the message passing {why} (max |dK| = {resid:.3g}, best "
            f"{best.residual:.3g} in round {best.round}) at damping {state.damping:g}"
        )
        state.worst = worst_subsystems(moved, problems.layout)
        return True
    state.damping /= 2  # back off, restart from the best
    state.models = best.iterate.models.copy()
    state.previous = dataclasses.replace(best.iterate, models=state.models.copy())
    best.round = rnd  # patience counts from here
    if state.anderson is not None:
        state.anderson.reset()
    return False


def _dense_radius(Acl):
    dense = Acl.toarray() if scipy.sparse.issparse(Acl) else Acl
    if not np.all(np.isfinite(dense)):
        return float("inf")
    return float(np.max(np.abs(np.linalg.eigvals(dense))))

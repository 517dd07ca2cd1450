"""The best controller of the message passing's own locality: refine and the fallback.

The message passing (paper §III-B) finds a fixed point of local designs, not the best
controller with the same windows. :func:`refine_design` minimises the true global KL rate
(:mod:`~fpd_control.distributed.objective`) over the gain entries inside the windows and the
local controller covariances: L-BFGS on the window entries, the covariances in closed form
(``G_i = inv((H_K)_ii)``) at every evaluation, and a backtracking line search that accepts a
step only when the new loop is proved stable and its KL rate lower by more than the solves'
error bounds. So ``D`` never increases and every accepted design is certified.

:func:`structured_fallback` looks for a stabilising structured controller where the message
passing ended without one, by continuation in a discount: for ``gamma > rho(A - B K)`` the
loop ``(A - B K) / gamma`` is stable, so the design starts from the message passing's best
gains (or zero) at such a ``gamma``, refines the discounted problem, and moves ``gamma``
down to just above the new loop's spectral radius, until ``gamma = 1``.
"""

import collections
import dataclasses
import time

import numpy as np
import scipy.sparse

from ..errors import FPDValueError, NotStabilizableError, SizeLimitError
from ..numerics.riccati import STABILITY_MARGIN, check_stabilisable
from ..numerics.validation import as_int, as_real, check_option
from .objective import DenseObjective, StructuredProblem

__all__ = [
    "SOLVES",
    "RefineOptions",
    "RefineResult",
    "FallbackResult",
    "make_objective",
    "minimise",
    "structured_fallback",
]

#: Choices of ``refine(solves=...)``.
SOLVES = ("auto", "dense", "sparse")
#: ``solves='auto'`` uses dense Stein solves up to this many nodes.
DENSE_SOLVES_MAX_N = 400
# L-BFGS: pairs kept, Armijo constant, halvings of a step before the line search gives up
_MEMORY = 10
_ARMIJO = 1e-4
_HALVINGS = 40
# the first step moves the gains by at most this fraction of their largest entry
_FIRST_STEP = 1e-2
# continuation: gamma moves to (1 + _ABOVE) times the loop's radius; progress below
# _MIN_PROGRESS (relative) in a stage stops it
_ABOVE = 0.02
_MIN_ABOVE = 3e-4
_MIN_PROGRESS = 1e-3
_STAGE_ITER = 200
_STAGE_TOL = 1e-8
_MAX_STAGES = 200
# The most floating-point operations the fallback spends on the PBH test of (A, B) before
# it starts (a few seconds).
_PBH_MAX_FLOPS = 2e10


@dataclasses.dataclass
class RefineOptions:
    """The arguments of :meth:`fpd_control.DistributedFPD.refine`, validated when made."""

    max_iter: int = 200
    tol: float = 1e-9
    timeout: float | None = 600.0
    solves: str = "auto"

    def __post_init__(self):
        self.max_iter = as_int(self.max_iter, "max_iter", minimum=1, expected="a positive integer")
        self.tol = as_real(self.tol, "tol", 0.0, 1.0)
        if self.timeout is not None:
            self.timeout = as_real(self.timeout, "timeout", 0.0, 1e12, lo_open=True)
        check_option(self.solves, "solves", SOLVES)


@dataclasses.dataclass(frozen=True)
class RefineResult:
    """What :meth:`~fpd_control.DistributedFPD.refine` did.

    Attributes
    ----------
    kl_before, kl_after : float
        The KL rate of the design before (its own gains and covariances) and after.
    error : float
        A bound on the error of ``kl_after`` from the solves (0 for dense solves).
    n_iter : int
        Accepted steps.
    n_evaluations : int
        Evaluations of the KL rate (with its gradient).
    converged : bool
        Whether the relative decrease of a step fell below ``tol`` (or no decrease was left
        within the solves' accuracy).
    message : str
        Why it stopped.
    seconds : float
    solves : str
        ``'dense'`` or ``'sparse'``.
    """

    kl_before: float
    kl_after: float
    error: float
    n_iter: int
    n_evaluations: int
    converged: bool
    message: str
    seconds: float
    solves: str

    @property
    def improvement(self):
        """``1 - kl_after / kl_before``."""
        return 1.0 - self.kl_after / self.kl_before


@dataclasses.dataclass(frozen=True)
class FallbackResult:
    """What the structured fallback of :meth:`~fpd_control.DistributedFPD.fit` did.

    Attributes
    ----------
    found : bool
        Whether a stabilising structured controller was found.
    reason : str
        Why not, if not; otherwise how (the start and the number of stages).
    stages : tuple of (float, float, float)
        ``(gamma, spectral radius of A - B K, discounted KL rate)`` after each stage.
    seconds : float
    """

    found: bool
    reason: str
    stages: tuple
    seconds: float


def make_objective(problem, solves):
    """The objective of ``problem`` with dense or sparse Stein solves (``solves``)."""
    if solves == "auto":
        solves = "dense" if problem.n <= DENSE_SOLVES_MAX_N else "sparse"
    if solves == "dense":
        return DenseObjective(problem)
    from .sparse_objective import SparseObjective

    return SparseObjective(problem)


# ---------------------------------------------------------------------------------------------
# L-BFGS with a certified line search


class _Trace(collections.namedtuple("_Trace", "kl step gradient radius time")):
    """One accepted step: KL rate, step length, max |gradient|, radius, elapsed seconds."""


@dataclasses.dataclass
class Minimum:
    """The end of :func:`minimise`: the best evaluation, its steps, why it stopped."""

    best: object
    trace: list
    n_evaluations: int
    converged: bool
    message: str


def _direction(g, pairs, precondition):
    """The L-BFGS direction ``-H g`` (two-loop recursion) from the pairs ``(s, y)``, with
    the per-window Newton scaling as the initial inverse Hessian."""
    q = g.copy()
    alphas = []
    for s, y in reversed(pairs):
        a = np.dot(s, q) / np.dot(y, s)
        alphas.append(a)
        q -= a * y
    q = precondition(q)
    for (s, y), a in zip(pairs, reversed(alphas), strict=True):
        q += s * (a - np.dot(y, q) / np.dot(y, s))
    return -q


def _first_direction(cur):
    """The per-window Newton direction; without one, steepest descent scaled to move the
    largest gain entry by ``_FIRST_STEP`` of the largest one (or by ``_FIRST_STEP``)."""
    g = cur.gradient
    if cur.precondition is not None:
        return -cur.precondition(g)
    gmax = float(np.max(np.abs(g))) if g.size else 0.0
    if gmax == 0:
        return -g
    scale = _FIRST_STEP * max(float(np.max(np.abs(cur.theta))), 1.0) / gmax
    return -g * scale


def _line_search(objective, cur, p, deadline):
    """Backtrack from the full step ``p`` until the loop is proved stable and the KL rate
    decreases (Armijo, beyond both evaluations' error bounds). Returns ``(evaluation, t,
    evaluations)``; the evaluation is ``None`` when no step was accepted."""
    dg = float(np.dot(cur.gradient, p))
    t, count = 1.0, 0
    for _ in range(_HALVINGS):
        trial = objective.evaluate(cur.theta + t * p, previous=cur)
        count += 1
        if trial.kl + trial.error + cur.error <= cur.kl + _ARMIJO * t * dg:
            trial = objective.certify(trial)  # only a candidate is worth a proof
            if trial.ok:
                return trial, t, count
        if deadline is not None and time.perf_counter() > deadline:
            break
        t *= 0.5
    return None, t, count


def minimise(objective, start, *, max_iter, tol, deadline=None):
    """L-BFGS on the gain entries from the evaluation ``start`` (proved stable).

    Each step is accepted only when the new loop is proved stable and its KL rate is lower
    by more than the error bounds of the two evaluations, so the KL rate of the accepted
    designs decreases strictly. Stops when a step's relative decrease is below ``tol``, when
    no step decreases it within the solves' accuracy, after ``max_iter`` steps or at
    ``deadline`` (a ``time.perf_counter()`` value).

    Returns
    -------
    Minimum
    """
    t0 = time.perf_counter()
    cur, pairs, trace, count = start, collections.deque(maxlen=_MEMORY), [], 0
    converged, message = False, f"max_iter = {max_iter} steps"
    for _ in range(max_iter):
        if deadline is not None and time.perf_counter() > deadline:
            message = "the timeout was reached"
            break
        p = (
            _direction(cur.gradient, list(pairs), cur.precondition)
            if pairs and cur.precondition is not None
            else _first_direction(cur)
        )
        if np.dot(p, cur.gradient) >= 0:  # not a descent direction: restart the memory
            pairs.clear()
            p = _first_direction(cur)
        new, t, k = _line_search(objective, cur, p, deadline)
        count += k
        if new is None:
            converged = True
            message = "no step decreases the KL rate beyond the accuracy of its evaluation"
            break
        s, y = new.theta - cur.theta, new.gradient - cur.gradient
        if np.dot(s, y) > 1e-12 * np.linalg.norm(s) * np.linalg.norm(y):
            pairs.append((s, y))
        decrease = (cur.kl - new.kl) / abs(cur.kl)
        cur = new
        trace.append(
            _Trace(
                cur.kl,
                t,
                float(np.max(np.abs(cur.gradient), initial=0.0)),
                cur.radius,
                time.perf_counter() - t0,
            )
        )
        if decrease < tol:
            converged, message = True, f"the relative decrease {decrease:.2g} is below tol"
            break
    return Minimum(cur, trace, count, converged, message)


# ---------------------------------------------------------------------------------------------
# The fallback: continuation in a discount


def _radius(problem, theta):
    """Spectral radius of the true loop ``A - B gamma K`` of the discounted problem's gain
    entries ``theta`` (dense eigenvalues up to 2000 nodes, else the project's estimate)."""
    from ..numerics.stability import spectral_radius

    gamma = problem.discount
    Acl = problem.A - problem.B @ problem.gain(theta)
    cert = spectral_radius(
        Acl.toarray() if scipy.sparse.issparse(Acl) and problem.n <= 2000 else Acl,
        method="dense" if problem.n <= 2000 else "auto",
    )
    r = cert.radius if np.isfinite(cert.radius) else cert.upper
    return float(r) * gamma


def _unreachable(dist):
    """Why no controller at all stabilises ``(A, B)``, or ``None`` (also when the dense PBH
    test would cost more than :data:`_PBH_MAX_FLOPS`: one SVD of ``[A - lam I, B]`` per
    unstable eigenvalue; a 1200-node chaotic ring has 600 of them, 6 minutes)."""
    if dist.n > 2000:
        return None
    A = dist.A.toarray() if scipy.sparse.issparse(dist.A) else dist.A
    B = dist._input_matrix_sparse().toarray()
    n, m = B.shape
    unstable = np.count_nonzero(np.abs(np.linalg.eigvals(A)) >= 1.0 - STABILITY_MARGIN)
    if 4.0 * unstable * n * n * (n + m) > _PBH_MAX_FLOPS:
        return None  # too costly: the continuation finds out
    try:
        check_stabilisable(A, B, "(A, B) of the network")
    except NotStabilizableError as exc:
        return f"no controller with these actuators stabilises the network: {exc}"
    return None


def _next_discount(gamma, rho, above):
    """The next stage's discount: 1 once the true loop is stable, else ``(1 + above) rho``;
    ``None`` when that is no progress."""
    if rho < 1.0 - 10 * STABILITY_MARGIN:
        return 1.0
    new = max(1.0, rho * (1.0 + above))
    return new if new <= gamma * (1.0 - _MIN_PROGRESS * above / _ABOVE) else None


def _continuation(objective, problem, theta, deadline):
    """Stages of refinement from ``theta`` down to ``gamma = 1``: ``(theta, stages, reason)``
    with ``reason`` ``None`` on success. A stage that makes no progress retries with a
    discount closer to the loop's radius (``above`` quartered, down to ``_MIN_ABOVE``)."""
    rho = _radius(problem, theta)
    gamma, above = max(1.0, rho * (1.0 + _ABOVE)), _ABOVE
    theta = theta / gamma  # the gain of the discounted problem
    stages = []
    for _ in range(_MAX_STAGES):
        stage = objective.with_problem(problem.with_discount(gamma))
        start = stage.certify(stage.evaluate(theta))
        if not start.ok:
            return theta, stages, f"the discounted loop at gamma = {gamma:.6g} is not stable"
        end = minimise(stage, start, max_iter=_STAGE_ITER, tol=_STAGE_TOL, deadline=deadline)
        theta = end.best.theta
        rho = _radius(problem.with_discount(gamma), theta)
        stages.append((gamma, rho, end.best.kl))
        if gamma == 1.0:
            return theta, stages, None
        new = _next_discount(gamma, rho, above)
        while new is None and above > _MIN_ABOVE:
            above /= 4
            new = _next_discount(gamma, rho, above)
        if new is None:
            return (
                theta,
                stages,
                (
                    f"the continuation stalled at gamma = {gamma:.6g}: the best structured loop "
                    f"of that stage has spectral radius {rho:.6g}"
                ),
            )
        theta = theta * (gamma / new)  # the same loop, scaled: radius rho / new < 1
        gamma = new
        if deadline is not None and time.perf_counter() > deadline:
            return theta, stages, f"the timeout was reached at gamma = {gamma:.6g}"
    return theta, stages, f"no convergence in {_MAX_STAGES} stages"


def structured_fallback(dist, *, solves="auto", timeout=None):
    """A stabilising controller with the windows' sparsity, by continuation.

    Starts from the message passing's best gains, then (if that fails) from zero gains.

    Parameters
    ----------
    dist : DistributedFPD
        A fitted design.
    solves : {'auto', 'dense', 'sparse'}
    timeout : float, optional
        Seconds for the whole search.

    Returns
    -------
    theta : ndarray or None
        The stabilising gain entries (``None`` when none was found).
    result : FallbackResult
    """
    t0 = time.perf_counter()
    deadline = None if timeout is None else t0 + timeout
    why = _unreachable(dist)
    if why is not None:
        return None, FallbackResult(False, why, (), time.perf_counter() - t0)
    try:
        return _search(dist, solves, t0, deadline)
    except SizeLimitError as exc:  # the sparse solves of a large 2-D network, say
        why = f"its solves do not fit the memory budget ({exc})"
        return None, FallbackResult(False, why, (), time.perf_counter() - t0)


def _search(dist, solves, t0, deadline):
    """The continuations of :func:`structured_fallback` from its starts."""
    problem = StructuredProblem.of(dist)
    objective = make_objective(problem, solves)
    reasons, all_stages = [], []
    starts = [("zero gains", np.zeros_like(dist._K_flat))]
    if np.any(dist._K_flat):  # zero when the message passing could not start
        starts.insert(0, ("the message passing's best gains", dist._K_flat.copy()))
    for name, theta in starts:
        if not np.all(np.isfinite(theta)):
            continue
        theta, stages, reason = _continuation(objective, problem, theta, deadline)
        all_stages += stages
        if reason is None:
            how = f"continuation from {name} in {len(stages)} stages"
            return theta, FallbackResult(True, how, tuple(all_stages), time.perf_counter() - t0)
        reasons.append(f"from {name}: {reason}")
        if deadline is not None and time.perf_counter() > deadline:
            break
    why = "no stabilising structured controller was found (" + "; ".join(reasons) + ")"
    return None, FallbackResult(False, why, tuple(all_stages), time.perf_counter() - t0)


def refine_start(objective, theta, G_flat):
    """The evaluations at the design's own covariances and at the optimal ones; refuses a
    loop that is not proved stable."""
    before = objective.certify(objective.evaluate(theta, G_flat=G_flat, gradient=False))
    if not before.ok:
        raise FPDValueError(
            "refine() needs a stabilising design: the global loop of the current gains is not "
            f"proved stable ({before.note or 'no proof'}); fit(fallback='structured') looks "
            "for a stabilising structured controller"
        )
    start = objective.certify(objective.evaluate(theta, previous=before))
    return before, start

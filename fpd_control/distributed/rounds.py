"""One round of the message passing, as the paper reads (§III-B, eqs 31-35).

Every round of :meth:`fpd_control.DistributedFPD.fit` (Jacobi: all subsystems at once):

1. **local designs** (eqs 31-32): every subsystem solves the DARE of its local problem
   ``(A_i, B_i, Q_i, R_i)`` (:class:`~fpd_control.distributed.problems.LocalProblems`) for
   its gain ``K_i`` and controller covariance ``Gamma*_i = inv(inv(Gamma_i) + B_i' P_i B_i)``:
   :func:`local_designs`, in tasks (:class:`DesignJob`, :func:`design_job`) that an executor
   may run (:mod:`~fpd_control.distributed.executors`);
2. **closed-loop rows** (eq 34): ``A_i - B_i K_i`` of every window, from the control terms
   ``B_i K_i`` (:func:`control_terms`);
3. **damped messages** (eq 35): each external row moves the fraction ``damping`` of the way
   to its owners' closed-loop rows (:func:`messages`; the fit damps them and may mix them
   with those of past rounds, :class:`~fpd_control.distributed.fit.Anderson`).

The state between rounds is an :class:`Iterate`: the window models the designs were made
from, the designs, and the Riccati solutions that warm-start the next round.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (31)-(35).
"""

import collections.abc
import dataclasses
import typing

import numpy as np
import scipy.linalg
import scipy.sparse

from ..design.fpd import controller_covariance
from ..errors import DesignError, NotStabilizableError
from ..numerics.riccati import check_stabilisable, solve_riccati, solve_riccati_batched
from .executors import run_tasks

__all__ = [
    "SOLVERS",
    "DesignJob",
    "DesignResult",
    "LocalFailure",
    "Iterate",
    "design_job",
    "local_designs",
    "keep_previous",
    "control_terms",
    "messages",
]

#: Choices of ``fit(solver=...)``.
SOLVERS = ("auto", "dare", "batched")
# solver='auto' stacks the local DAREs of every group whose windows have at most this many
# nodes. The stacked doubling / Newton solver is also the faster one for large windows (a
# 656-node hub window of a scale-free graph: 0.7 s cold, 0.6 s warm, against 4-11 s for
# control.dare); above this size a single problem goes to control.dare.
_BATCH_MAX_SIZE = 4096
_DARE_CHUNK = 16  # local DAREs per executor task (solver 'dare')
_BATCH_CHUNK = 8192  # most local DAREs per executor task (solver 'batched')
# memory of one batched task: about 24 (s, s) float64 work arrays per problem
_BATCH_MEMORY = 2**29
# external_basis: a new direction whose size after orthogonalisation is below this fraction
# of the block it came from is rounding (the space is invariant)
_DEFLATION = 1e-10


# ---------------------------------------------------------------------------------------------
# The state between rounds


@dataclasses.dataclass(frozen=True, eq=False)
class Iterate:
    """The message passing after a round's local designs.

    Attributes
    ----------
    models : (M,) ndarray
        The flat window models ``A_i`` the designs were made from.
    K : ndarray
        The flat gains ``K_i`` (see :class:`~fpd_control.distributed.layout.WindowLayout`).
    G : ndarray or None
        The flat controller covariances ``Gamma*_i`` (``None`` before the first round).
    P : list
        Per group, the ``(N, s, s)`` Riccati solutions (``None`` before the first round): the
        warm starts of the batched solver in the next round.
    """

    models: np.ndarray
    K: np.ndarray
    G: np.ndarray | None
    P: list


class LocalFailure(typing.NamedTuple):
    """A local design that could not be made in a round (its rows of K, G, P are NaN)."""

    subsystem: int
    error: str  # the class name of the error, e.g. 'NotStabilizableError'
    message: str
    eigenvalue: complex | None  # the offending eigenvalue, when the error names one


# ---------------------------------------------------------------------------------------------
# 1. Local designs (eqs 31-32)


class DesignJob(typing.NamedTuple):
    """One task of a round's local designs: a stack of local DAREs (eqs 31-32).

    ``A (N, s, s)``, ``B (N, s, m)``, ``Q (N, s, s)``, ``R (N, m, m)``; ``P0`` the previous
    round's solutions (warm start of ``solver='batched'``) or ``None``.
    """

    solver: str  # 'batched' or 'dare'
    subsystems: np.ndarray  # their indices
    round: int
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P0: np.ndarray | None


class _Names(collections.abc.Sequence):
    """``names[k]``: ``"subsystem j in round r"`` of the ``k``-th problem of a job, made only
    for the problems an error message names (not one string per subsystem and round)."""

    def __init__(self, subsystems, rnd):
        self._subsystems, self._round = subsystems, rnd

    def __getitem__(self, k):
        return f"subsystem {int(self._subsystems[k])} in round {self._round}"

    def __len__(self):
        return len(self._subsystems)


class DesignResult(typing.NamedTuple):
    """What a :class:`DesignJob` returns: stacks of gains ``K (N, m, s)``, controller
    covariances ``G (N, m, m)`` and Riccati solutions ``P (N, s, s)``, and the failures."""

    K: np.ndarray
    G: np.ndarray
    P: np.ndarray
    failures: list


def design_job(job):
    """Solve the local DAREs of one :class:`DesignJob` (eqs 31-32): a :class:`DesignResult`.

    Gains ``K_i``, controller covariances ``Gamma*_i = inv(R_i + B_i' P_i B_i)`` and Riccati
    solutions ``P_i``; the problems that could not be solved are listed as
    :class:`LocalFailure` (their rows of ``K``, ``G``, ``P`` are NaN). Module level, so that
    process pools and Dask can pickle it.
    """
    N, s, m = job.B.shape
    names = _Names(job.subsystems, job.round)
    if job.solver == "batched":
        K, P, _, failed = solve_riccati_batched(
            job.A, job.B, job.Q, job.R, P0=job.P0, names=names, errors="return", eigenvalues=False
        )  # eqs (31)-(32), stacked
    else:
        K, P, failed = np.empty((N, m, s)), np.empty((N, s, s)), {}
        for k in range(N):
            try:
                check_stabilisable(job.A[k], job.B[k], names[k])
                K[k], P[k], _ = solve_riccati(job.A[k], job.B[k], job.Q[k], job.R[k], what=names[k])
            except (NotStabilizableError, DesignError) as exc:
                failed[k] = exc
                K[k], P[k] = np.nan, np.nan
    with np.errstate(all="ignore"):
        G = controller_covariance(job.R, job.B, np.nan_to_num(P))  # Γ*_i = inv(Γ_i⁻¹ + B_iᵀP_iB_i)
    failures = []
    for k, exc in sorted(failed.items()):
        G[k] = np.nan
        failures.append(
            LocalFailure(
                int(job.subsystems[k]),
                type(exc).__name__,
                str(exc),
                getattr(exc, "eigenvalue", None),
            )
        )
    return DesignResult(K, G, P, failures)


# ---------------------------------------------------------------------------------------------
# Windows with many external nodes: designs on a reduced model of the external nodes


def external_basis(A, Q, n_own, rank):
    """An orthonormal basis ``V`` (n_e, r), ``r <= rank``, of the external nodes of a window
    model that the own nodes see: the block Krylov space of ``A_ee``, ``A_ee'`` and ``Q_ee``
    started from the couplings ``[A_eo, A_oe', Q_eo]`` (``o`` the first ``n_own`` window
    nodes, ``e`` the others).

    When the space is invariant (it is then found with ``r < rank``), the window's DARE splits
    into one on ``own + V`` and one on the rest that neither the inputs nor the own nodes
    reach, so the gain designed on the reduced model ``T' A T``, ``T = blockdiag(I, V)``, is
    exact; otherwise the reduced model is the Galerkin projection of the external dynamics on
    the ``r`` directions that matter most to the own nodes, and the gain an approximation.

    Examples
    --------
    A hub with 50 identical neighbours that do not see each other: they reach the hub only
    through their sum, a single direction.

    >>> import numpy as np
    >>> A = np.zeros((51, 51)); A[0, 0] = 1.2; A[0, 1:] = 0.01
    >>> A[1:, 0] = 0.3; A[np.arange(1, 51), np.arange(1, 51)] = 0.5
    >>> V = external_basis(A, np.eye(51), 1, rank=8)
    >>> bool(V.shape == (50, 1) and np.allclose(np.abs(V[:, 0]), 1 / np.sqrt(50)))
    True
    """
    no = n_own
    ops = []
    for M in (A[no:, no:], A[no:, no:].T, Q[no:, no:]):
        M = scipy.sparse.csr_matrix(M)
        size = np.max(np.abs(M.data)) if M.nnz else 0.0
        if size > 0:
            ops.append(M / size)  # even scales: each operator's directions count alike
    V = np.empty((A.shape[0] - no, rank))
    r, block = 0, np.hstack([A[no:, :no], A[:no, no:].T, Q[no:, :no]])
    while r < rank and block.shape[1]:
        first, r = r, _extend_basis(V, r, block)
        W = V[:, first:r]
        # the next block: each operator on each new direction, interleaved
        block = np.stack([M @ W for M in ops], axis=2).reshape(W.shape[0], -1)
    return V[:, :r]


def _extend_basis(V, r, block):
    """Extend the orthonormal columns ``V[:, :r]`` (in place) by the directions of
    ``block``'s columns they lack, in order, while ``V`` has room; returns the new ``r``.

    Classical Gram-Schmidt, twice; a column is dropped when what is left of it is below
    ``_DEFLATION`` of its size. In a fixed order, so that the basis moves continuously
    with the window model (no pivoting that would swap directions between rounds)."""
    for c in block.T:
        if r == V.shape[1]:
            break
        size = np.linalg.norm(c)
        for _ in range(2):
            c = c - V[:, :r] @ (V[:, :r].T @ c)
        left = np.linalg.norm(c)
        if left > _DEFLATION * size:
            V[:, r] = c / left
            r += 1
    return r


def _reduced_problem(A, B, Q, P0, n_own, rank):
    """The reduced problem ``(T' A T, T' B, T' Q T, T' P0 T)`` of one window, ``T =
    blockdiag(I, V)`` with ``V`` its :func:`external_basis`; and ``V``."""
    no = n_own
    V = external_basis(A, Q, no, rank)
    r = no + V.shape[1]

    def project(M):
        out = np.empty((r, r))
        out[:no, :no] = M[:no, :no]
        out[:no, no:] = M[:no, no:] @ V
        out[no:, :no] = V.T @ M[no:, :no]
        out[no:, no:] = V.T @ (M[no:, no:] @ V)
        return out

    Pr = None if P0 is None else project(P0)
    return project(A), B[:r], project(Q), Pr, V


def _lift(Kr, Pr, V, n_own):
    """The gain ``K_r T'`` and Riccati solution ``T P_r T'`` of a reduced design in the
    window's coordinates."""
    no = n_own
    K = np.hstack([Kr[:, :no], Kr[:, no:] @ V.T])
    PV = Pr[:, no:] @ V.T
    P = np.block([[Pr[:no, :no], PV[:no]], [PV[:no].T, V @ PV[no:]]])
    return K, P


class _Reduced(typing.NamedTuple):
    """Where the designs of a stack of reduced problems go: per problem, its group, its
    position in the group and its basis ``V``."""

    groups: list
    positions: list
    bases: list


def _reduced_jobs(problems, models, P, rnd, solver, reduced, rank):
    """The tasks of the windows to reduce, ``reduced`` a list of (group, position): their
    reduced problems (external nodes reduced to at most ``rank``), stacked by size, and a
    :class:`_Reduced` for each stack."""
    solver = "dare" if solver == "dare" else "batched"  # the reduced problems are small
    stacks = {}
    for g, k in reduced:
        grp = problems.layout.groups[g]
        s, Q, R = grp.size, problems.ideals[g][0][k], problems.ideals[g][1][k]
        A = models[grp.model_index[k]].reshape(s, s)
        P0 = None if P[g] is None else P[g][k]
        Ar, Br, Qr, Pr, V = _reduced_problem(A, grp.B[k], Q, P0, grp.n_own, rank)
        stacks.setdefault((Ar.shape[0], grp.inputs, Pr is None), []).append(
            (g, k, grp.subsystems[k], Ar, Br, Qr, R, Pr, V)
        )
    jobs, where = [], []
    for items in stacks.values():
        g, k, J, Ar, Br, Qr, R, Pr, V = zip(*items, strict=True)
        P0 = None if Pr[0] is None else np.stack(Pr)
        jobs.append(DesignJob(solver, np.array(J), rnd, *map(np.stack, (Ar, Br, Qr, R)), P0))
        where.append(_Reduced(list(g), list(k), list(V)))
    return jobs, where


def _jobs(problems, models, P, rnd, solver, external_rank=None):
    """The tasks of a round: every group's stack, in chunks of bounded size or memory, and
    where each one's results go ``(group, slice of the group)``; windows with more than
    ``external_rank`` external nodes as reduced problems (:func:`_reduced_jobs`)."""
    jobs, where, reduced = [], [], []
    for g, grp in enumerate(problems.layout.groups):
        N, s = grp.subsystems.size, grp.size
        if external_rank is not None and s - grp.n_own > external_rank:
            reduced += [(g, k) for k in range(N)]
            continue
        batched = solver == "batched" or (solver == "auto" and s <= _BATCH_MAX_SIZE)
        chunk = (
            max(1, min(_BATCH_CHUNK, _BATCH_MEMORY // (24 * 8 * s * s))) if batched else _DARE_CHUNK
        )
        Ast = models[grp.model_index].reshape(N, s, s)
        Q, R = problems.ideals[g]
        for lo in range(0, N, chunk):
            sl = slice(lo, min(lo + chunk, N))
            P0 = None if (P[g] is None or not batched) else P[g][sl]
            job = DesignJob(
                "batched" if batched else "dare",
                grp.subsystems[sl],
                rnd,
                Ast[sl],
                grp.B[sl],
                Q[sl],
                R[sl],
                P0,
            )
            jobs.append(job)
            where.append((g, sl))
    if reduced:
        more_jobs, more_where = _reduced_jobs(
            problems, models, P, rnd, solver, reduced, external_rank
        )
        jobs += more_jobs
        where += more_where
    return jobs, where


def local_designs(problems, models, P, rnd, *, solver, executor, timeout, external_rank=None):
    """Eqs (31)-(32) for every subsystem of :class:`LocalProblems` ``problems``.

    Parameters
    ----------
    models : (M,) ndarray
        The flat window models.
    P : list
        The previous round's Riccati solutions per group (or ``None`` entries).
    rnd : int
        The round, for the messages.
    solver, executor, timeout, external_rank
        As :meth:`fpd_control.DistributedFPD.fit`.

    Returns
    -------
    Iterate
        The designs made from ``models`` (failed ones NaN).
    list of LocalFailure
        The local designs that failed, by subsystem.
    """
    L, Gptr = problems.layout, problems.Gamma_ptr
    jobs, where = _jobs(problems, models, P, rnd, solver, external_rank)
    results = run_tasks(
        executor,
        design_job,
        jobs,
        timeout=timeout,
        what=f"round {rnd}'s local designs",
        returns=DesignResult,
    )
    K = np.empty(L.gain_ptr[-1])
    G = np.empty(Gptr[-1])
    P_new = [np.empty((grp.subsystems.size, grp.size, grp.size)) for grp in L.groups]
    failures = []
    for at, (Kj, Gj, Pj, fails) in zip(where, results, strict=True):
        failures += [LocalFailure(*f) for f in fails]
        if isinstance(at, _Reduced):  # back in the windows' coordinates
            for k, (g, pos, V) in enumerate(zip(*at, strict=True)):
                grp = L.groups[g]
                Kk, P_new[g][pos] = _lift(Kj[k], Pj[k], V, grp.n_own)
                K[grp.gain_index[pos]] = Kk.ravel()
                G[Gptr[grp.subsystems[pos]] + np.arange(grp.inputs**2)] = Gj[k].ravel()
            continue
        g, sl = at
        grp = L.groups[g]
        J = grp.subsystems[sl]
        K[grp.gain_index[sl]] = Kj.reshape(J.size, -1)
        G[Gptr[J][:, None] + np.arange(grp.inputs**2)] = Gj.reshape(J.size, -1)
        P_new[g][sl] = Pj
    return Iterate(models, K, G, P_new), failures


def keep_previous(problems, failures, new, previous):
    """``new`` with the failed local designs of a later round replaced by their previous
    model and design (``previous``): an :class:`Iterate`."""
    L, Gptr = problems.layout, problems.Gamma_ptr
    K, G, models, P = new.K.copy(), new.G.copy(), new.models.copy(), new.P
    for j in (f.subsystem for f in failures):
        g, k = problems.where[j]
        K[L.gain_ptr[j] : L.gain_ptr[j + 1]] = previous.K[L.gain_ptr[j] : L.gain_ptr[j + 1]]
        G[Gptr[j] : Gptr[j + 1]] = previous.G[Gptr[j] : Gptr[j + 1]]
        models[L.model_ptr[j] : L.model_ptr[j + 1]] = previous.models[
            L.model_ptr[j] : L.model_ptr[j + 1]
        ]
        P[g][k] = previous.P[g][k]
    return Iterate(models, K, G, P)


# ---------------------------------------------------------------------------------------------
# 2. Closed-loop rows (eq 34) and 3. damped messages (eq 35)


def control_terms(layout, K):
    """Flat ``B_i K_i`` of every window (the control part of eq 34)."""
    BK = np.zeros(layout.open_loop.size)
    for grp in layout.groups:
        N, s, m = grp.subsystems.size, grp.size, grp.inputs
        BK[grp.model_index] = (grp.B @ K[grp.gain_index].reshape(N, m, s)).reshape(N, -1)
    return BK


def messages(layout, models, K):
    """The messages (R,) for the receiving entries ``layout.messages.rows`` of the flat
    ``models``: the owners' closed-loop rows made with the gains ``K`` (eqs 34-35)."""
    BK = control_terms(layout, K)
    closed = models - BK  # eq (34): A_i - B_i K_i
    return layout.messages(closed, -BK)  # eq (35): the owners' rows, in the receivers' columns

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
   to its owners' closed-loop rows (:func:`messages`, :func:`damped_messages`; the fit may
   mix them with those of past rounds, :class:`~fpd_control.distributed.fit.Anderson`).

The state between rounds is an :class:`Iterate`: the window models the designs were made
from, the designs, and the Riccati solutions that warm-start the next round.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (31)-(35).
"""

import dataclasses
import typing

import numpy as np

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
    "damped_messages",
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
    subsystems: list  # their indices
    round: int
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P0: np.ndarray | None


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
    names = [f"subsystem {j} in round {job.round}" for j in job.subsystems]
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


def _jobs(problems, models, P, rnd, solver):
    """The tasks of a round: every group's stack, in chunks of bounded size or memory, and
    where each one's results go ``(group, slice of the group)``."""
    jobs, where = [], []
    for g, grp in enumerate(problems.layout.groups):
        N, s = grp.subsystems.size, grp.size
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
                grp.subsystems[sl].tolist(),
                rnd,
                Ast[sl],
                grp.B[sl],
                Q[sl],
                R[sl],
                P0,
            )
            jobs.append(job)
            where.append((g, sl))
    return jobs, where


def local_designs(problems, models, P, rnd, *, solver, executor, timeout):
    """Eqs (31)-(32) for every subsystem of :class:`LocalProblems` ``problems``.

    Parameters
    ----------
    models : (M,) ndarray
        The flat window models.
    P : list
        The previous round's Riccati solutions per group (or ``None`` entries).
    rnd : int
        The round, for the messages.
    solver, executor, timeout
        As :meth:`fpd_control.DistributedFPD.fit`.

    Returns
    -------
    Iterate
        The designs made from ``models`` (failed ones NaN).
    list of LocalFailure
        The local designs that failed, by subsystem.
    """
    L, Gptr = problems.layout, problems.Gamma_ptr
    jobs, where = _jobs(problems, models, P, rnd, solver)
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
    for (g, sl), (Kj, Gj, Pj, fails) in zip(where, results, strict=True):
        grp = L.groups[g]
        J = grp.subsystems[sl]
        K[grp.gain_index[sl]] = Kj.reshape(J.size, -1)
        G[Gptr[J][:, None] + np.arange(grp.inputs**2)] = Gj.reshape(J.size, -1)
        P_new[g][sl] = Pj
        failures += [LocalFailure(*f) for f in fails]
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


def damped_messages(layout, models, K, damping):
    """Move the external rows of the flat ``models`` (in place) towards their owners'
    closed-loop rows made with the gains ``K``: eqs (34)-(35)."""
    received = messages(layout, models, K)
    rows = layout.messages.rows
    models[rows] = (1.0 - damping) * models[rows] + damping * received  # eq (35), damped
    return models

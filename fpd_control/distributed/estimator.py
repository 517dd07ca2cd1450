"""Distributed fully probabilistic design by message passing (paper §III-B).

A network ``x' = A x + sum_i B_i u_i + eta`` is regulated by local FPD controllers. Subsystem
``i`` regulates its nodes ``own_i``, models the nodes ``ext_i`` of its neighbourhood as external
observable variables, and designs its controller on the window ``W_i = own_i ∪ ext_i``
(eqs 25-28). The external rows of its window model are unknown; they are improved from the
closed-loop "messages" of the subsystems owning those nodes (eqs 34-35) until all the local
designs agree. A round reads as the paper:

1. local designs: every subsystem solves the DARE of its window model (eqs 31-32);
2. closed-loop rows: ``A_i - B_i K_i`` (eq 34);
3. damped messages: each external row moves towards its owner's closed-loop row (eq 35).

The windows and the message exchange are index arithmetic done once
(:class:`fpd_control.distributed.layout.WindowLayout`); the local Riccati equations are solved
in stacks (:func:`fpd_control.numerics.riccati.solve_riccati_batched`, warm-started by
Newton-Kleinman steps from the previous round) or one by one
(:func:`fpd_control.numerics.riccati.solve_riccati`), optionally on an executor (e.g. a Dask
cluster).

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (25)-(35).
"""

import concurrent.futures
import numbers
import time
import warnings

import control
import numpy as np
import scipy.linalg
import scipy.sparse

from .._progress import Progress
from ..design.fpd import METHODS, controller_covariance, fpd_design
from ..errors import (
    ConvergenceWarning,
    DesignError,
    ExecutorError,
    FPDArgumentError,
    FPDDimensionError,
    FPDError,
    FPDValueError,
    FPDWarning,
    NotStabilizableError,
    SizeLimitError,
    StabilityWarning,
)
from ..numerics.kl import network_kl_rate
from ..numerics.node_covariance import NodeCovariance
from ..numerics.riccati import check_stabilisable, solve_riccati, solve_riccati_batched
from ..numerics.stability import DENSE_MAX_N
from ..numerics.stability import spectral_radius as _certificate
from ..numerics.validation import (
    as_int,
    as_matrix,
    as_real,
    as_rng,
    as_sparse_matrix,
    check_memory,
    check_option,
    nbytes_of,
)
from .layout import WindowLayout
from .output import distributed_output_design
from .subsystem import Subsystem, SubsystemTable

__all__ = ["DistributedFPD"]

INITS = ("zero", "random", "open-loop")
SOLVERS = ("auto", "dare", "batched")
#: Default weight of the external nodes in each local ideal (see ``external_weight``).
DEFAULT_EXTERNAL_WEIGHT = 0.5
# solver='auto' stacks the local DAREs of every group whose windows have at most this many
# nodes. The stacked doubling / Newton solver is also the faster one for large windows (a
# 656-node hub window of a scale-free graph: 0.7 s cold, 0.6 s warm, against 4-11 s for
# control.dare); above this size a single problem goes to control.dare.
_BATCH_MAX_SIZE = 4096
_DARE_CHUNK = 16  # local DAREs per executor task (solver 'dare')
_BATCH_CHUNK = 8192  # most local DAREs per executor task (solver 'batched')
# memory of one batched task: about 24 (s, s) float64 work arrays per problem
_BATCH_MEMORY = 2**29
# Safeguards of the message passing (fit(adaptive=True)): a residual this many times the
# best so far means divergence, this many rounds without a new best a stall; either halves
# the damping and restarts from the best iterate, down to _MIN_ADAPTIVE_DAMPING.
_GROWTH = 10.0
_PATIENCE = 15
_MIN_ADAPTIVE_DAMPING = 1.0 / 64
#: Smallest ``damping`` accepted: below it a damped update moves the models by less than
#: their rounding error, and unmoved models would look converged.
MIN_DAMPING = 1e-6
# Dense views and the dense centralised design: memory and time budgets.
_CENTRAL_MAX_N = 1500


# ---------------------------------------------------------------------------------------------
# Argument parsing


def _parse_A(A):
    """``A`` as (dense ndarray | csr) and whether it is sparse."""
    if isinstance(A, (control.LTI, control.InputOutputSystem)):
        raise FPDArgumentError(
            f"A must be a matrix (array or scipy.sparse), got {type(A).__name__}; pass sys.A"
        )
    sparse = scipy.sparse.issparse(A)
    A = as_sparse_matrix(A, "A") if sparse else as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    return A, sparse


# ---------------------------------------------------------------------------------------------
# Executor jobs (module level so that process pools and dask can pickle them)


def _design_job(job):
    """Solve the local DAREs of one job (eqs 31-32).

    ``job = (solver, subsystems, round, A, B, Q, R, P0)`` with stacks ``A (N, s, s)``,
    ``B (N, s, m)``, ``Q (N, s, s)``, ``R (N, m, m)`` and ``P0`` (the previous round's
    solutions) or ``None``. Returns ``(K, G, P, failures)``: gains, controller covariances
    ``Gamma*_i = inv(R_i + B_i' P_i B_i)``, Riccati solutions, and a list of
    ``(position in the job, error class name, message, eigenvalue)`` for the problems that
    could not be solved (their rows of ``K``, ``G``, ``P`` are NaN).
    """
    solver, subs, rnd, A, B, Q, R, P0 = job
    N, s, m = B.shape
    names = [f"subsystem {j} in round {rnd}" for j in subs]
    if solver == "batched":
        K, P, _, failed = solve_riccati_batched(
            A, B, Q, R, P0=P0, names=names, errors="return", eigenvalues=False
        )
    else:
        K, P, failed = np.empty((N, m, s)), np.empty((N, s, s)), {}
        for k in range(N):
            try:
                check_stabilisable(A[k], B[k], names[k])
                K[k], P[k], _ = solve_riccati(A[k], B[k], Q[k], R[k], what=names[k])
            except (NotStabilizableError, DesignError) as exc:
                failed[k] = exc
                K[k], P[k] = np.nan, np.nan
    with np.errstate(all="ignore"):
        G = controller_covariance(R, B, np.nan_to_num(P))  # Γ*_i = inv(Γ_i⁻¹ + B_iᵀP_iB_i)
    failures = []
    for k, exc in sorted(failed.items()):
        G[k] = np.nan
        failures.append((int(k), type(exc).__name__, str(exc), getattr(exc, "eigenvalue", None)))
    return K, G, P, failures


def _is_future(x):
    return not isinstance(x, tuple) and callable(getattr(x, "result", None))


#: A dask cluster without a single worker for this long fails the round (its tasks could
#: otherwise wait forever for workers that never come back).
NO_WORKERS_GRACE = 30.0


def _worker_count(executor):
    try:
        return len(executor.scheduler_info().get("workers", {}))
    except Exception:  # noqa: BLE001 - no scheduler information: assume workers exist
        return 1


def _wait_first_exception(futures, timeout, executor=None):
    """Wait until all futures are done, one failed, or ``timeout`` passed (then raise
    ``TimeoutError``); dask and ``concurrent.futures`` futures, else one by one. A dask
    cluster left without workers for :data:`NO_WORKERS_GRACE` seconds raises
    ``RuntimeError``."""
    first = futures[0] if futures else None
    module = type(first).__module__ if first is not None else ""
    if module.startswith("distributed"):  # dask.distributed futures
        import distributed

        deadline = None if timeout is None else time.monotonic() + timeout
        pending, no_workers_since = list(futures), None
        while pending:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise TimeoutError(f"{len(pending)} of {len(futures)} tasks not done")
            try:
                done, not_done = distributed.wait(
                    pending,
                    timeout=5.0 if left is None else min(5.0, left),
                    return_when="FIRST_COMPLETED",
                )
            except TimeoutError:
                done, not_done = set(), set(pending)
            for f in done:
                if f.status != "finished":
                    f.result()  # raises the task's error
            pending = list(not_done)
            if pending and executor is not None and _worker_count(executor) == 0:
                no_workers_since = no_workers_since or time.monotonic()
                if time.monotonic() - no_workers_since > NO_WORKERS_GRACE:
                    raise RuntimeError(
                        f"the dask cluster has had no workers for "
                        f"{NO_WORKERS_GRACE:g} s with {len(pending)} tasks "
                        "pending"
                    )
            else:
                no_workers_since = None
    elif isinstance(first, concurrent.futures.Future):
        done, pending = concurrent.futures.wait(
            futures, timeout=timeout, return_when=concurrent.futures.FIRST_EXCEPTION
        )
        for f in futures:  # a failure raises now, not after the earlier tasks
            if f in done and not f.cancelled() and f.exception() is not None:
                f.result()
        if pending:
            raise TimeoutError(f"{len(pending)} of {len(futures)} tasks not done")


def _collect(futures, timeout, executor=None):
    """Results of futures in order; the first failure, or ``timeout`` seconds, stops the wait
    (remaining futures are cancelled)."""
    deadline = None if timeout is None else time.monotonic() + timeout
    out = []
    try:
        _wait_first_exception(futures, timeout, executor)
        for f in futures:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            out.append(f.result(timeout=left))
    except BaseException:
        for f in futures:
            cancel = getattr(f, "cancel", None)
            if callable(cancel):
                try:
                    cancel()
                except Exception:  # noqa: BLE001 - best effort clean-up
                    pass
        raise
    return out


def _run_jobs(executor, jobs, timeout, rnd):
    """Map :func:`_design_job` over ``jobs``: serially, or with ``executor.submit``/``map``.

    Executor failures (a killed worker, a broken pool, a timeout, results of the wrong kind)
    become :class:`~fpd_control.ExecutorError`; nothing is waited on beyond ``timeout``.
    """
    if executor is None:
        return [_design_job(job) for job in jobs]
    what = f"the executor ({type(executor).__name__}) running round {rnd}'s local designs"
    try:
        if callable(getattr(executor, "submit", None)):
            out = _collect([executor.submit(_design_job, job) for job in jobs], timeout, executor)
        else:
            out = list(executor.map(_design_job, jobs))
            if out and _is_future(out[0]):
                out = _collect(out, timeout, executor)
    except FPDError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of someone else's executor
        name = type(exc).__name__
        if "Timeout" in name or isinstance(exc, TimeoutError):
            raise ExecutorError(
                f"{what} did not finish within timeout = {timeout:g} s (are its workers alive?)"
            ) from exc
        raise ExecutorError(f"{what} failed: {name}: {exc}") from exc
    if len(out) != len(jobs) or not all(isinstance(r, tuple) and len(r) == 4 for r in out):
        raise ExecutorError(
            f"{what} returned {len(out)} results of kinds "
            f"{sorted({type(r).__name__ for r in out})} for {len(jobs)} "
            "tasks: it must return one (K, G, P, failures) tuple per task"
        )
    return out


# ---------------------------------------------------------------------------------------------
# Sequences of per-subsystem arrays that are views of the flat storage


class _Blocks:
    """Read-only sequence of the per-subsystem arrays of a flat vector (no copies)."""

    def __init__(self, flat, ptr, shapes):
        self._flat, self._ptr, self._shapes = flat, ptr, shapes

    def __len__(self):
        return len(self._ptr) - 1

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = range(len(self))[i]
        view = self._flat[self._ptr[i] : self._ptr[i + 1]].reshape(self._shapes(i))
        view.flags.writeable = False
        return view

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def __repr__(self):
        return f"<{len(self)} arrays>"


class _SubsystemSequence:
    """The subsystems of a table, built on request (``DistributedFPD.from_partition``)."""

    def __init__(self, table):
        self._table = table

    def __len__(self):
        return self._table.count

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return self._table.subsystem(range(len(self))[i])

    def __iter__(self):
        return (self[i] for i in range(len(self)))


# ---------------------------------------------------------------------------------------------
# DistributedFPD


class DistributedFPD:
    """Distributed FPD of a network by local controllers exchanging closed-loop messages.

    Parameters
    ----------
    A : (n, n) array_like or scipy.sparse matrix
        Network matrix of ``x' = A x + sum_i B_i u_i + eta``. Its off-diagonal nonzeros,
        read as undirected edges, are the network's graph.
    Sigma : float, (n,) array_like, (n, n) array_like or scipy.sparse matrix
        Covariance of the ideal state pdf: a variance times the identity, per-node variances
        or a full SPD matrix (a sparse one block diagonal up to a permutation, with
        correlated groups of at most 4000 nodes). A 10**5-node network is never densified.
    subsystems : sequence of Subsystem
        The local controllers. Nodes owned by nobody keep their open-loop dynamics. For
        10**5-10**6 subsystems use :meth:`from_partition` instead (no object per subsystem).
    halo : int, default 1
        Default external nodes of a subsystem: the nodes within this graph distance of its own
        nodes (0: none). A ``Subsystem.external`` overrides it.
    external_weight : float, default 0.5
        Weight ``w`` of the external nodes in each local ideal (see Notes): 0 is the paper's
        ideal (eq 27); ``w > 0`` lets each controller care, with a fraction ``w`` of their
        ideal precision, about what its input does to its neighbours' nodes.
    dt : float or True, default 1
        Time step of :meth:`closed_loop`.

    Attributes
    ----------
    gains_ : sequence of (m_i, s_i) ndarray
        Local mean gains, ``u_i = -K_i x[W_i] + eps_i`` (the paper's ``C_i = -K_i``, eq 31),
        with ``s_i = len(W_i)``.
    windows_ : sequence of (s_i,) ndarray
        Windows ``W_i``: the own nodes (in the order given) then the external ones (sorted).
    controller_covs_ : sequence of (m_i, m_i) ndarray
        Local controller covariances ``Gamma*_i = inv(inv(Gamma_i) + B_i' P_i B_i)``.
    local_models_ : sequence of (s_i, s_i) ndarray
        The window models ``A_i`` the final gains were designed from.
    n_iter_ : int
        Rounds performed.
    converged_ : bool
        Whether the message passing met its tolerance (``max |ΔK| < tol * damping``).
    stable_ : bool
        Whether the true global loop ``A_cl = A - sum_i B_i K_i E_i`` is certified Schur
        stable with the margin of :data:`fpd_control.numerics.riccati.STABILITY_MARGIN`.
    certificate_ : fpd_control.numerics.stability.StabilityCertificate
        How ``stable_`` was decided: spectral radius, its rigorous upper bound, method, time.
    history_ : dict of ndarray
        Per round: ``'residual'`` (``max |K^(k) - K^(k-1)|`` over all gain entries, with
        ``K^(0) = 0``), ``'spectral_radius'`` (of the true global loop, for networks of at
        most ``fit(track_radius=...)`` nodes; otherwise NaN but for the last round, whose
        value is the certificate's), ``'damping'`` (the weight of the messages), ``'failed'``
        (local designs that failed and kept their previous model) and ``'time'`` (seconds).

    Raises
    ------
    FPDArgumentError
        ``subsystems`` not a sequence of :class:`Subsystem`, a bad ``halo``, ``dt`` or
        ``external_weight``.
    FPDDimensionError
        ``A`` not square, ``Sigma`` of the wrong shape.
    FPDValueError
        Node indices outside ``0..n-1`` (the message names the subsystem), NaN/Inf entries,
        a ``Sigma`` that is not SPD or numerically singular.

    Warns
    -----
    UserWarning
        ``A`` couples an own node of a subsystem to a node outside its window: that coupling
        is missing from the local model (the message names the subsystem and the nodes).

    Notes
    -----
    Local model of subsystem ``i`` in window coordinates (paper eq 26): the rows of ``own_i``
    are the exact ``A[own_i, W_i]``; the rows of ``ext_i`` are unknown. They start at zero
    (``init='zero'``: an external node is assumed regulated to the origin until its owner's
    first message), as the paper's random diagonal (``init='random'``: ``a_ee ~ U(-1, 1)``,
    its ``a_{1;44}``, ``a_{1;55}``), or as ``A[ext_i, W_i]`` (``init='open-loop'``, which
    truncates the neighbours' rows and fails on chaotic lattices). Input matrix ``B_i`` on the
    own rows, zero on the external rows.

    Ideal: ``Q_i = blockdiag(inv(Sigma[own_i, own_i]), w inv(Sigma[ext_i, ext_i]))``,
    ``R_i = inv(Gamma_i)``. With ``w = 0`` this is the paper's eq (27): the external part
    copies its own model, so it adds no KL (the paper's ``Sigma_i^-1`` of a singular
    ``Sigma_i``). With ``w > 0`` the local ideal of the external nodes is the model's pdf
    tilted towards the global ideal, ``I_y(y'|w) ∝ s(y'|w) N(y'; 0, Sigma_y / w)``, whose
    KL from the model is ``(w / 2) E[y' inv(Sigma_y) y']`` plus a constant: a fraction ``w``
    of what the global objective charges for those nodes. The local objective then counts the
    controller's effect on its neighbours, as the global objective does.

    Each round (Jacobi) every subsystem solves the DARE of ``(A_i, B_i, Q_i, R_i)``
    (eqs 31-32); then every own row of its closed loop ``(A_i - B_i K_i)[node, :]`` (eq 34)
    is sent to each subsystem ``j`` that models ``node`` as external, which moves its row
    towards the message in its own columns (eq 35; columns outside ``W_j`` are dropped,
    exact when the sender's window lies in ``W_j``):
    ``row <- (1 - damping) row + damping message``. Several owners of a node: the open-loop
    part is taken once and every owner's control term is added. External nodes nobody owns
    keep their open-loop rows.

    Safeguards (``fit(adaptive=True)``): a local design that fails in a later round keeps its
    previous model and gain for that round; a residual ten times the best so far, or fifteen
    rounds without a new best, halves the damping and restarts from the best iterate; below a
    damping of 1/64 the fit stops with ``converged_ = False``. A fit that does not converge
    keeps the best iterate.

    The applied control is ``u_i = -K_i x[W_i] + eps_i``, ``eps_i ~ N(0, Gamma*_i)``, so the
    true global loop is ``A_cl = A - sum_i B_i K_i E_i``. A design can be stable in every local
    model while ``A_cl`` is not: :attr:`stable_` and :meth:`spectral_radius` report ``A_cl``
    itself.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §III-B, eqs (25)-(35).

    Examples
    --------
    The paper's 5-node lattice (§IV-C): two controllers sharing node 2 (0-based).

    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(5, a=3.0, eps=0.33)     # the paper's matrix after eq (42)
    >>> subs = [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
    ...         fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1)]
    >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
    >>> bool(dist.converged_ and dist.stable_ and dist.spectral_radius() < 1)
    True
    """

    def __init__(
        self, A, Sigma, subsystems, *, halo=1, external_weight=DEFAULT_EXTERNAL_WEIGHT, dt=1
    ):
        if isinstance(subsystems, Subsystem):
            subsystems = [subsystems]
        table = SubsystemTable.from_subsystems(subsystems)
        self._subsystem_objects = tuple(subsystems)
        self._setup(A, Sigma, table, halo, external_weight, dt)

    @classmethod
    def from_partition(
        cls,
        A,
        Sigma,
        labels,
        *,
        B="broadcast",
        Gamma=1.0,
        halo=1,
        external_weight=DEFAULT_EXTERNAL_WEIGHT,
        dt=1,
    ):
        """A distributed design with one subsystem per block of a partition, vectorised.

        The same design as ``DistributedFPD(A, Sigma, [Subsystem(own_b, B_b, Gamma_b) for
        each block b])``, without a Python object per subsystem: 10**6 nodes in blocks of 2
        take about 2 s to set up.

        Parameters
        ----------
        A, Sigma, halo, external_weight, dt
            As for the constructor.
        labels : (n,) array_like of int
            ``labels[j]``: the block (subsystem) owning node ``j``, e.g. from
            :func:`fpd_control.distributed.partition`. Blocks are ordered by label; a negative label
            leaves the node to nobody.
        B : {'broadcast', 'node'} or array_like, default 'broadcast'
            Actuators: one broadcast input per block (``[1, ..., 1]'``), one input per node
            (identity), one ``(b, m)`` array for blocks that all have ``b`` nodes, or one array
            per block (a sequence or a ``(k, b, m)`` stack), rows in the order of the block's
            nodes (increasing).
        Gamma : float or array_like, default 1.0
            Ideal controller covariance: a variance times the identity, one ``(m, m)`` matrix
            for all blocks, or a ``(k, m, m)`` stack.

        Returns
        -------
        DistributedFPD

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> one = fpd.DistributedFPD(A, 1e-3, subs).fit()
        >>> two = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(6) // 2,
        ...                                          B="broadcast", Gamma=0.1).fit()
        >>> bool(np.array_equal(one.global_gain(), two.global_gain()))
        True
        """
        obj = cls.__new__(cls)
        A_parsed, _ = _parse_A(A)
        n = A_parsed.shape[0]
        lab = np.asarray(labels) if not scipy.sparse.issparse(labels) else labels
        if np.ndim(lab) != 1 or np.shape(lab)[0] != n:
            raise FPDDimensionError(
                f"labels must be ({n},), one block label per node, got shape {np.shape(lab)}"
            )
        table = SubsystemTable.from_partition(lab, B=B, Gamma=Gamma)
        obj._subsystem_objects = None
        obj._setup(A_parsed, Sigma, table, halo, external_weight, dt)
        return obj

    def _setup(self, A, Sigma, table, halo, external_weight, dt):
        self.A, self._sparse = _parse_A(A)
        n = self.n = self.A.shape[0]
        self._Sigma = NodeCovariance(Sigma, "Sigma", n)
        for name, nodes, ptr in (
            ("own", table.own_nodes, table.own_ptr),
            ("external", table.external_nodes, table.external_ptr),
        ):
            if nodes.size and nodes.max() >= n:
                j = int(np.searchsorted(ptr, int(np.argmax(nodes)), side="right") - 1)
                raise FPDValueError(
                    f"subsystems[{j}].{name} contains node {int(nodes.max())}, outside the "
                    f"network's nodes 0..{n - 1}"
                )
        self._table = table
        self.halo = as_int(halo, "halo", minimum=0, expected="a non-negative integer")
        self.external_weight = as_real(external_weight, "external_weight", 0.0, 1e6)
        if dt is True:
            self.dt = True
        else:
            ok = isinstance(dt, numbers.Real) and not isinstance(dt, (bool, np.bool_))
            if not ok or not np.isfinite(dt) or dt <= 0:
                raise FPDArgumentError(f"dt must be a positive number or True, got {dt!r}")
            self.dt = dt
        self._layout = WindowLayout.build(self.A, table, self.halo)
        self._warn_dropped_couplings()
        self._ideals = [self._local_ideal(g) for g in self._layout.groups]
        where = np.empty((table.count, 2), dtype=np.int64)
        for g, grp in enumerate(self._layout.groups):
            where[grp.subsystems, 0] = g
            where[grp.subsystems, 1] = np.arange(grp.subsystems.size)
        self._where = where

    @property
    def Sigma(self):
        """The ideal state covariance as given, validated: per-node variances (n,) for a
        scalar, 1-D or diagonal ``Sigma``, else the (n, n) dense array or sparse matrix."""
        C = self._Sigma
        return C.diagonal if C.kind == "diag" else C.matrix()

    def sigma_matrix(self):
        """The ideal state covariance as a dense (n, n) array (O(n^2) memory)."""
        check_memory(nbytes_of((self.n, self.n)), f"DistributedFPD.sigma_matrix() (n = {self.n})")
        return self._Sigma.toarray()

    @property
    def subsystems(self):
        """The local controllers, as a sequence of :class:`Subsystem` (built on request for a
        design made by :meth:`from_partition`)."""
        if self._subsystem_objects is not None:
            return self._subsystem_objects
        return _SubsystemSequence(self._table)

    # -- structure -----------------------------------------------------------------------

    def _warn_dropped_couplings(self):
        count, examples = self._layout.dropped_couplings(self.A)
        if count:
            parts = [
                f"subsystem {j}: own node {node} to nodes {outside}"
                for j, node, outside in examples
            ]
            more = f" (and {count - len(examples)} more own nodes)" if count > len(examples) else ""
            warnings.warn(
                "A couples own nodes to nodes outside their windows, and these "
                "couplings are missing from the local models: "
                + "; ".join(parts)
                + more
                + ". Increase halo or list the nodes in "
                "Subsystem(external=...).",
                UserWarning,
                stacklevel=4,
            )

    def _local_ideal(self, grp):
        """``Q_i = blockdiag(inv(Sigma[own, own]), w inv(Sigma[ext, ext]))`` and
        ``R_i = inv(Gamma_i)`` for the stack of one group (eq 27 with the weight ``w``)."""
        L, t = self._layout, self._table
        J, s, no, m = grp.subsystems, grp.size, grp.n_own, grp.inputs
        nodes = L.window_nodes[L.window_ptr[J][:, None] + np.arange(s)]  # (N, s)
        Q = np.zeros((J.size, s, s))
        w = self.external_weight
        if self._Sigma.kind == "diag":
            prec = 1.0 / self._Sigma.diagonal[nodes]
            prec[:, no:] *= w
            Q[:, np.arange(s), np.arange(s)] = prec
        else:
            Q[:, :no, :no] = self._stack_inverse(nodes[:, :no], J, "own")
            if w > 0 and s > no:
                Q[:, no:, no:] = w * self._stack_inverse(nodes[:, no:], J, "external")
        R = t.Gamma_inv_flat[t.Gamma_ptr[J][:, None] + np.arange(m * m)].reshape(-1, m, m)
        Q.flags.writeable = False
        return Q, R

    def _stack_inverse(self, nodes, J, which):
        """Inverses of the blocks ``Sigma[nodes[k], nodes[k]]`` (SPD, named on failure)."""
        blocks = self._Sigma.blocks(nodes)
        try:
            L = np.linalg.cholesky(blocks)
        except np.linalg.LinAlgError:
            for k in range(blocks.shape[0]):
                if np.any(np.linalg.eigvalsh(blocks[k]) <= 0):
                    raise FPDValueError(
                        f"Sigma[{which}, {which}] of subsystem {int(J[k])} must be positive "
                        f"definite, got smallest eigenvalue "
                        f"{np.linalg.eigvalsh(blocks[k]).min():.3g}"
                    ) from None
            raise  # pragma: no cover
        eye = np.broadcast_to(np.eye(nodes.shape[1]), blocks.shape)
        Linv = np.linalg.solve(L, eye)
        inv = np.swapaxes(Linv, 1, 2) @ Linv
        return (inv + np.swapaxes(inv, 1, 2)) / 2

    def _index(self, i):
        if (
            isinstance(i, (bool, np.bool_))
            or not isinstance(i, numbers.Integral)
            or not 0 <= i < self._table.count
        ):
            raise FPDArgumentError(
                f"i must be a subsystem index 0..{self._table.count - 1}, got {i!r}"
            )
        return int(i)

    def window(self, i):
        """Window ``W_i`` of subsystem ``i``: its own nodes (given order), then its external
        nodes (sorted). Available before :meth:`fit`."""
        return self._layout.window(self._index(i)).copy()

    def local_problem(self, i, model=None):
        """The local design problem ``(A_i, B_i, Q_i, R_i)`` of subsystem ``i``.

        Parameters
        ----------
        i : int
            Subsystem index.
        model : (s_i, s_i) array_like, optional
            Window model ``A_i``; default ``local_models_[i]`` after :meth:`fit`, the
            open-loop window model ``A[W_i, W_i]`` before.

        Returns
        -------
        A_i, B_i, Q_i, R_i : ndarray
            ``(s_i, s_i)``, ``(s_i, m_i)`` (zero external rows), the local ideal precision
            ``blockdiag(inv(Sigma[own_i, own_i]), w inv(Sigma[ext_i, ext_i]))`` and
            ``inv(Gamma_i)``: ``gains_[i]`` is the gain of this DARE (eqs 31-32).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> from fpd_control.numerics.riccati import solve_riccati
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)     # 6-site lattice, paper eq (39)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
        >>> K, P, E = solve_riccati(*dist.local_problem(1))
        >>> bool(np.allclose(K, dist.gains_[1], rtol=1e-10, atol=1e-12))
        True
        """
        i = self._index(i)
        g, k = self._where[i]
        grp = self._layout.groups[g]
        s = grp.size
        if model is None:
            flat = getattr(self, "_models", self._layout.open_loop)
            model = flat[grp.model_index[k]].reshape(s, s)
        model = as_matrix(model, "model", (s, s))
        Q, R = self._ideals[g]
        return model.copy(), grp.B[k].copy(), Q[k].copy(), R[k].copy()

    # -- fitting ----------------------------------------------------------------------------

    def fit(
        self,
        *,
        max_iter=100,
        tol=1e-8,
        damping=1.0,
        init="zero",
        rng=None,
        executor=None,
        progress=False,
        solver="auto",
        adaptive=True,
        timeout=600.0,
        track_radius=200,
    ):
        """Run the message passing until the local gains agree; returns ``self``.

        Parameters
        ----------
        max_iter : int, default 100
            Maximal number of rounds.
        tol : float, default 1e-8
            Stop when ``max |K^(k) - K^(k-1)|`` over all local gain entries is below
            ``tol * damping``: a damped round moves the external rows only the fraction
            ``damping`` of the way to the messages, so its gain change shrinks with it.
        damping : float in [1e-6, 1], default 1.0
            Weight ``beta`` of the new message: ``row <- (1 - beta) row + beta message``
            (the initial weight when ``adaptive``).
        init : {'zero', 'random', 'open-loop'}, default 'zero'
            Initial external rows (see the class Notes).
        rng : None, int or numpy.random.Generator
            Randomness of ``init='random'``.
        executor : object with ``submit(fn, *args)`` or ``map(fn, iterable)``, optional
            Runs the independent local designs of a round, e.g. a
            ``concurrent.futures.Executor`` or a ``dask.distributed.Client`` (futures are
            collected). Results equal the serial ones exactly: the work is split into the same
            tasks either way.
        progress : bool
            Show a progress bar of the rounds on stderr.
        solver : {'auto', 'dare', 'batched'}
            Local DAREs by :func:`fpd_control.numerics.riccati.solve_riccati` one at a time
            (``'dare'``), stacked by :func:`fpd_control.numerics.riccati.solve_riccati_batched`
            (``'batched'``, warm-started from the previous round, in tasks of bounded
            memory), or batched for windows of at most 4096 nodes and one by one above
            (``'auto'``).
        adaptive : bool, default True
            The safeguards of the class Notes (back-off of failed local designs, damping
            halved on divergence or stall, restart from the best iterate, early stop).
            ``False``: fixed damping; a local design failing in a later round stops the fit.
        timeout : float or None, default 600
            Seconds an ``executor`` may take for one round's local designs before
            :class:`~fpd_control.ExecutorError` is raised (``None``: no limit). A task that
            fails (e.g. a Dask ``KilledWorker`` after its retries) raises at once, and a Dask
            cluster left without workers for 30 s raises too; a single killed worker is
            survived by Dask's own retry, with results identical to the serial ones.
        track_radius : int, default 200
            Record the global loop's spectral radius in ``history_`` every round for networks
            of at most this many nodes (dense eigenvalues); 0 records only the final one.

        Returns
        -------
        DistributedFPD
            ``self``, with the fitted attributes.

        Raises
        ------
        FPDArgumentError, FPDValueError
            Unknown ``init``/``solver``, bad ``max_iter``, ``tol``, ``damping``, ``timeout``,
            ``executor``.
        NotStabilizableError
            A local model of the first round is not stabilisable; the message names the
            subsystem and the mode (e.g. a mode of its own nodes its actuators cannot reach).
        DesignError
            A local DARE of the first round could not be solved (named likewise).
        ExecutorError
            The executor failed or timed out.

        Warns
        -----
        ConvergenceWarning
            The message passing stopped before its tolerance (``converged_ = False``); the
            message says why (rounds exhausted, divergence, stall, failed local designs),
            which subsystems moved most, and what to try.
        StabilityWarning
            The global loop is not certified stable (``stable_ = False``).
        """
        check_option(init, "init", INITS)
        check_option(solver, "solver", SOLVERS)
        max_iter = as_int(max_iter, "max_iter", minimum=1, expected="a positive integer")
        tol = as_real(tol, "tol", 0.0, 1e300, lo_open=True)
        damping = as_real(damping, "damping", MIN_DAMPING, 1.0)
        if not isinstance(adaptive, (bool, np.bool_)):
            raise FPDArgumentError(f"adaptive must be True or False, got {adaptive!r}")
        if timeout is not None:
            timeout = as_real(timeout, "timeout", 0.0, 1e12, lo_open=True)
        track_radius = as_int(
            track_radius,
            "track_radius",
            minimum=0,
            expected="a non-negative integer (largest n tracked)",
        )
        if executor is not None and not (
            callable(getattr(executor, "map", None)) or callable(getattr(executor, "submit", None))
        ):
            raise FPDArgumentError(
                "executor must have a submit(fn, *args) or map(fn, "
                f"iterable) method, got {type(executor).__name__}"
            )
        gen = as_rng(rng)
        self._reset()
        L = self._layout
        rows = L.messages.rows
        models = L.open_loop.copy()
        if init == "zero":
            models[rows] = 0.0
        elif init == "random":
            s_of = np.repeat(L.size, L.size**2)
            t = np.arange(models.size) - np.repeat(L.model_ptr[:-1], L.size**2)
            diag = rows[(t % (s_of + 1) == 0)[rows]]
            models[rows] = 0.0
            models[diag] = gen.uniform(-1.0, 1.0, diag.size)
        has_messages = rows.size > 0
        beta = damping
        K_prev = np.zeros(L.gain_ptr[-1])
        G_prev, models_prev = None, models.copy()
        P = [None] * len(L.groups)  # warm starts of the batched solver
        history = {k: [] for k in ("residual", "spectral_radius", "damping", "failed", "time")}
        best = None  # (residual, round, models, K, G, P)
        converged, stop = False, None
        worst = np.zeros(0, dtype=np.int64)
        with Progress(max_iter, "DistributedFPD rounds", enabled=progress) as bar:
            for rnd in range(1, max_iter + 1):
                t0 = time.perf_counter()
                K, G, P_new, failures = self._local_designs(
                    models, P, rnd, solver, executor, timeout
                )  # eqs (31)-(32)
                if failures and (rnd == 1 or not adaptive):
                    if rnd == 1:
                        self._raise_local_failure(models, failures[0], init)
                    stop = f"a local design failed in round {rnd}: {failures[0][2]}"
                    K, G, P_new, models = K_prev, G_prev, P, models_prev
                    rnd -= 1
                    break
                if failures:  # keep the previous model and design of these
                    bad = np.array([f[0] for f in failures])
                    K, G, P_new, models = self._keep_previous(
                        bad, K, G, P_new, K_prev, G_prev, P, models, models_prev
                    )
                resid = float(np.max(np.abs(K - K_prev))) if K.size else 0.0
                if not np.isfinite(resid):
                    resid = np.inf
                history["residual"].append(resid)
                history["damping"].append(beta)
                history["failed"].append(len(failures))
                history["spectral_radius"].append(
                    _dense_radius(self._closed_loop_matrix(K)) if self.n <= track_radius else np.nan
                )
                bar.update(postfix=f"max|dK| {resid:.2e}")
                moved = np.abs(K - K_prev)
                K_prev, G_prev, P, models_prev = K, G, P_new, models.copy()
                if (not has_messages) or (rnd > 1 and resid < tol * beta and not failures):
                    converged = True
                    history["time"].append(time.perf_counter() - t0)
                    break
                if adaptive and rnd > 1:
                    if best is None or resid < best[0]:
                        best = (resid, rnd, models.copy(), K, G, P)
                    elif resid > _GROWTH * best[0] or rnd - best[1] >= _PATIENCE:
                        why = "diverged" if resid > _GROWTH * best[0] else "stalled"
                        if beta / 2 < _MIN_ADAPTIVE_DAMPING:
                            stop = (
                                f"the message passing {why} (max |dK| = {resid:.3g}, best "
                                f"{best[0]:.3g} in round {best[1]}) at damping {beta:g}"
                            )
                            worst = _worst_subsystems(moved, L)
                            history["time"].append(time.perf_counter() - t0)
                            break
                        beta /= 2  # back off, restart from the best
                        _, best_rnd, models, K, G, P = best
                        models = models.copy()
                        K_prev, G_prev, models_prev = K, G, models.copy()
                        best = (best[0], rnd, *best[2:])  # patience counts from here
                if rnd == max_iter:
                    history["time"].append(time.perf_counter() - t0)
                    worst = _worst_subsystems(moved, L)
                    break
                # closed-loop rows (eq 34) and damped messages (eq 35)
                BK = self._control_terms(K)
                closed = models - BK
                messages = L.messages(closed, -BK)
                models[rows] = (1.0 - beta) * models[rows] + beta * messages
                history["time"].append(time.perf_counter() - t0)
            bar.postfix = (
                "converged" if converged else "not converged"
            ) + f": max|dK| {history['residual'][-1]:.2e}"
        if not converged and best is not None and best[0] < history["residual"][-1]:
            _, _, models_prev, K_prev, G_prev, P = best  # keep the best iterate
        self._store(models_prev, K_prev, G_prev, rnd, converged, history)
        self._report(converged, stop, worst, rnd, tol, beta)
        return self

    def _reset(self):
        """Forget a previous fit, so that a failed re-fit leaves no stale results."""
        for name in (
            "gains_",
            "windows_",
            "controller_covs_",
            "local_models_",
            "n_iter_",
            "converged_",
            "stable_",
            "certificate_",
            "history_",
            "_models",
            "_K_flat",
            "_G_flat",
            "_certificates",
        ):
            self.__dict__.pop(name, None)

    def _jobs(self, models, P, rnd, solver):
        jobs, where = [], []
        for g, grp in enumerate(self._layout.groups):
            N, s = grp.subsystems.size, grp.size
            batched = solver == "batched" or (solver == "auto" and s <= _BATCH_MAX_SIZE)
            chunk = (
                max(1, min(_BATCH_CHUNK, _BATCH_MEMORY // (24 * 8 * s * s)))
                if batched
                else _DARE_CHUNK
            )
            Ast = models[grp.model_index].reshape(N, s, s)
            Q, R = self._ideals[g]
            for lo in range(0, N, chunk):
                sl = slice(lo, min(lo + chunk, N))
                P0 = None if (P[g] is None or not batched) else P[g][sl]
                jobs.append(
                    (
                        "batched" if batched else "dare",
                        grp.subsystems[sl].tolist(),
                        rnd,
                        Ast[sl],
                        grp.B[sl],
                        Q[sl],
                        R[sl],
                        P0,
                    )
                )
                where.append((g, sl))
        return jobs, where

    def _local_designs(self, models, P, rnd, solver, executor, timeout):
        """Eqs (31)-(32) for every subsystem: flat gains, flat controller covariances, the
        Riccati solutions per group, and the failures (subsystem, class, message, eig)."""
        L = self._layout
        jobs, where = self._jobs(models, P, rnd, solver)
        results = _run_jobs(executor, jobs, timeout, rnd)
        K = np.empty(L.gain_ptr[-1])
        G = np.empty(self._table.Gamma_ptr[-1])
        P_new = [np.empty((grp.subsystems.size, grp.size, grp.size)) for grp in L.groups]
        failures = []
        Gptr = self._table.Gamma_ptr
        for (g, sl), (Kj, Gj, Pj, fails) in zip(where, results, strict=True):
            grp = L.groups[g]
            J = grp.subsystems[sl]
            K[grp.gain_index[sl]] = Kj.reshape(J.size, -1)
            G[Gptr[J][:, None] + np.arange(grp.inputs**2)] = Gj.reshape(J.size, -1)
            P_new[g][sl] = Pj
            failures += [(int(J[k]), cls, msg, eig) for k, cls, msg, eig in fails]
        return K, G, P_new, failures

    def _keep_previous(self, bad, K, G, P_new, K_prev, G_prev, P, models, models_prev):
        """Failed local designs of a later round keep their previous model and design."""
        L, t = self._layout, self._table
        K, G, models = K.copy(), G.copy(), models.copy()
        for j in bad:
            g, k = self._where[j]
            K[L.gain_ptr[j] : L.gain_ptr[j + 1]] = K_prev[L.gain_ptr[j] : L.gain_ptr[j + 1]]
            G[t.Gamma_ptr[j] : t.Gamma_ptr[j + 1]] = G_prev[t.Gamma_ptr[j] : t.Gamma_ptr[j + 1]]
            models[L.model_ptr[j] : L.model_ptr[j + 1]] = models_prev[
                L.model_ptr[j] : L.model_ptr[j + 1]
            ]
            P_new[g][k] = P[g][k]
        return K, G, P_new, models

    def _control_terms(self, K):
        """Flat ``B_i K_i`` of every window (the control part of eq 34)."""
        L = self._layout
        BK = np.zeros(L.open_loop.size)
        for grp in L.groups:
            N, s, m = grp.subsystems.size, grp.size, grp.inputs
            BK[grp.model_index] = (grp.B @ K[grp.gain_index].reshape(N, m, s)).reshape(N, -1)
        return BK

    def _raise_local_failure(self, models, failure, init):
        """Re-raise a first-round local failure naming the subsystem and why."""
        j, cls_name, message, eig = failure
        L = self._layout
        model = L.model(models, j)
        window, n_own = L.window(j), int(L.n_own[j])
        if cls_name != "NotStabilizableError" or eig is None:
            raise DesignError(f"{message} (local window {window.tolist()})")
        lam, W = np.linalg.eig(model.T)  # left eigenvectors of the model
        w = np.abs(W[:, np.argmin(np.abs(lam - eig))])
        on = w >= 0.1 * w.max()
        own_nodes, ext_nodes = window[:n_own][on[:n_own]], window[n_own:][on[n_own:]]
        where = f"the mode lives on own nodes {own_nodes.tolist()}"
        # unless the start is open-loop, the external rows do not depend on the own nodes, so
        # the model is block upper triangular and an eigenvalue of the own block A_oo is a
        # mode of the own nodes (its left eigenvector still reaches the external nodes)
        own_eigs = np.linalg.eigvals(model[:n_own, :n_own])
        own_mode = init != "open-loop" and bool(
            np.min(np.abs(own_eigs - eig)) <= 1e-8 * max(1.0, abs(eig))
        )
        if ext_nodes.size == 0 or own_mode:
            why = (
                "; its actuators B cannot reach it (in the local model, where the external "
                "nodes are not yet regulated): add or move actuators"
            )
        else:
            # with a zero or random start the rows of owned external nodes do not depend on
            # the own nodes: the mode is made by the open-loop rows of unowned external nodes
            source = (
                "the open-loop start truncates the neighbours' rows (try init='zero')"
                if init == "open-loop"
                else "external nodes owned by no subsystem keep "
                "their open-loop rows, truncated to the window (give them an owner)"
            )
            why = (
                f" and external nodes {ext_nodes.tolist()}: an unstable external mode it "
                f"cannot influence, made by its model of the external rows; {source}, or "
                f"use a larger halo or more actuators"
            )
        raise NotStabilizableError(f"{message}; {where}{why}", eigenvalue=eig)

    def _store(self, models, K, G, rnd, converged, history):
        L, t = self._layout, self._table
        self._models, self._K_flat, self._G_flat = models, K, G
        s, m = L.size, L.inputs
        self.windows_ = _Blocks(L.window_nodes, L.window_ptr, lambda i: (int(s[i]),))
        self.local_models_ = _Blocks(models, L.model_ptr, lambda i: (int(s[i]), int(s[i])))
        self.gains_ = _Blocks(K, L.gain_ptr, lambda i: (int(m[i]), int(s[i])))
        self.controller_covs_ = _Blocks(G, t.Gamma_ptr, lambda i: (int(m[i]), int(m[i])))
        self.n_iter_ = rnd
        self.converged_ = bool(converged)
        # the certificate: dense eigenvalues up to 2000 nodes, else the rigorous bound
        # (ARPACK's estimate only when the bound does not certify stability)
        Acl = self._closed_loop_matrix(K)
        self._certificates = {}
        if self.n <= DENSE_MAX_N:
            cert = self._certificates[("dense", ())] = _certificate(Acl, method="dense")
        else:
            cert = self._certificates[("bound", ())] = _certificate(Acl, method="bound")
            if not cert.stable:
                cert = self._certificates[("auto", ())] = _certificate(Acl, method="auto")
        self.certificate_ = cert
        self.stable_ = cert.stable
        rho = history["spectral_radius"]
        if rho:  # the last round: the certificate's value
            rho[-1] = cert.radius if np.isfinite(cert.radius) else cert.upper
        self.history_ = {k: np.array(v) for k, v in history.items()}

    def _report(self, converged, stop, worst, rnd, tol, beta):
        if not converged:
            why = stop or (
                f"max |dK| = {self.history_['residual'][-1]:.3g} >= tol * damping = "
                f"{tol * beta:.3g} after {rnd} rounds"
            )
            moved = (
                f"; the gains of subsystems {worst.tolist()} moved most in the last round"
                if worst.size
                else ""
            )
            warnings.warn(
                f"DistributedFPD did not converge: {why}{moved}; the design keeps the best "
                f"iterate ({self.certificate_}). Try a larger halo, more or other actuators "
                "(e.g. one per node), another init, a smaller damping or more rounds",
                ConvergenceWarning,
                stacklevel=3,
            )
        if not self.stable_:
            warnings.warn(
                f"the global closed loop A - sum_i B_i K_i E_i of this DistributedFPD is not "
                f"certified Schur stable ({self.certificate_}): stable_ = False"
                + (
                    "; the local designs converged, but they are stable only in their own models"
                    if converged
                    else ""
                ),
                StabilityWarning,
                stacklevel=3,
            )

    # -- global views -----------------------------------------------------------------------

    def _check_fitted(self):
        if not hasattr(self, "gains_"):
            raise FPDValueError("this DistributedFPD is not fitted yet; call fit() first")

    def _global_gain(self, K_flat):
        L = self._layout
        shape = (int(L.input_ptr[-1]), self.n)
        return scipy.sparse.csr_matrix((K_flat, (L.gain_rows, L.gain_columns)), shape=shape)

    def _input_matrix_sparse(self):
        rows, cols, vals = self._layout.input_entries
        return scipy.sparse.csr_matrix(
            (vals, (rows, cols)), shape=(self.n, int(self._layout.input_ptr[-1]))
        )

    def _closed_loop_matrix(self, K_flat):
        BK = self._input_matrix_sparse() @ self._global_gain(K_flat)
        if self._sparse:
            return (self.A - BK).tocsr()
        return self.A - BK.toarray()

    def global_gain(self):
        """Global gain ``K`` (sum m_i, n): ``u = -K x`` stacks every ``u_i = -K_i x[W_i]``.

        Returns
        -------
        (sum m_i, n) ndarray, or scipy.sparse.csr_matrix when ``A`` is sparse
            ``K = [K_1 E_1; K_2 E_2; ...]`` with ``E_i`` selecting ``W_i``.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)     # 6-site lattice, paper eq (39)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
        >>> K = dist.global_gain()
        >>> bool(K.shape == (3, 6) and np.allclose(K[1, dist.windows_[1]], dist.gains_[1]))
        True
        """
        self._check_fitted()
        Kg = self._global_gain(self._K_flat)
        return Kg if self._sparse else Kg.toarray()

    def input_matrix(self):
        """Global input matrix (n, sum m_i): the ``B_i`` on their own rows, side by side.

        Returns
        -------
        (n, sum m_i) ndarray, or scipy.sparse.csr_matrix when ``A`` is sparse

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> subs = [fpd.Subsystem([0, 1], [[1.0], [2.0]], 1.0), fpd.Subsystem([2], 1.0, 1.0)]
        >>> dist = fpd.DistributedFPD(0.5 * np.eye(3), 1.0, subs)
        >>> bool(np.array_equal(dist.input_matrix(), [[1, 0], [2, 0], [0, 1]]))
        True
        """
        Bg = self._input_matrix_sparse()
        return Bg if self._sparse else Bg.toarray()

    def _controller_cov_blocks(self, G_flat):
        t = self._table
        m = t.inputs
        return [
            G_flat[t.Gamma_ptr[i] : t.Gamma_ptr[i + 1]].reshape(int(m[i]), int(m[i]))
            for i in range(t.count)
        ]

    def _block_diag(self, flat):
        """Sparse block-diagonal matrix of the per-subsystem (m_i, m_i) blocks of ``flat``."""
        t = self._table
        m = t.inputs
        sub = np.repeat(np.arange(t.count), m * m)
        tt = np.arange(flat.size) - t.Gamma_ptr[sub]
        off = self._layout.input_ptr[sub]
        rows, cols = off + tt // m[sub], off + tt % m[sub]
        M = int(self._layout.input_ptr[-1])
        return scipy.sparse.csr_matrix((flat, (rows, cols)), shape=(M, M))

    def closed_loop(self, *, memory_limit=None):
        """The randomised global closed loop as a ``control.StateSpace`` (dense).

        ``x' = A_cl x + w + B L v``, outputs ``[x; u]`` with ``u = -K x + L v``, where
        ``A_cl = A - B K``, ``K`` = :meth:`global_gain`, ``B`` = :meth:`input_matrix` and
        ``L = blockdiag(chol(Gamma*_i))``. Inputs: ``w[0..n-1]`` (additive process noise, of
        covariance ``Sigma`` in the paper's setting) then ``v[0..sum m_i - 1]`` (standard
        normal controller noise); outputs: ``x[0..n-1]`` then ``u[0..sum m_i - 1]``. The
        attribute ``noise_cov`` (= dense ``Sigma``) lets :func:`fpd_control.simulate` sample
        ``w``; :func:`control.forced_response` with sampled inputs simulates it too.

        Parameters
        ----------
        memory_limit : int, optional
            Budget in bytes for the dense matrices (default 4 GiB); the system needs about
            ``8 (n + m)^2 * 3`` bytes (``m = sum m_i``), e.g. 3.8 GB at ``n = 10**4``.

        Returns
        -------
        control.StateSpace
            With ``dt`` of the constructor.

        Raises
        ------
        SizeLimitError
            The dense system would exceed ``memory_limit``; the message gives the estimate.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)     # 6-site lattice, paper eq (39)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> sys = fpd.DistributedFPD(A, 1e-3, subs).fit().closed_loop()
        >>> (sys.ninputs, sys.noutputs, sys.input_labels[6], sys.output_labels[6])
        (9, 9, 'v[0]', 'u[0]')
        >>> bool(np.all(np.abs(np.linalg.eigvals(sys.A)) < 1))
        True
        """
        self._check_fitted()
        n, mt = self.n, int(self._layout.input_ptr[-1])
        check_memory(
            3 * nbytes_of((n + mt, n + mt)),
            f"DistributedFPD.closed_loop() (dense, n = {n}, inputs {mt})",
            memory_limit,
        )
        Bg = self._input_matrix_sparse().toarray()
        Kg = self._global_gain(self._K_flat).toarray()
        blocks = self._controller_cov_blocks(self._G_flat)
        L = scipy.linalg.block_diag(*[np.linalg.cholesky(G) for G in blocks])
        A = self.A.toarray() if self._sparse else self.A
        Acl = A - Bg @ Kg
        Bcl = np.hstack([np.eye(n), Bg @ L])
        C = np.vstack([np.eye(n), -Kg])
        D = np.block([[np.zeros((n, n)), np.zeros((n, mt))], [np.zeros((mt, n)), L]])
        sys = control.StateSpace(
            Acl,
            Bcl,
            C,
            D,
            self.dt,
            inputs=[f"w[{k}]" for k in range(n)] + [f"v[{k}]" for k in range(mt)],
            outputs=[f"x[{k}]" for k in range(n)] + [f"u[{k}]" for k in range(mt)],
            states=[f"x[{k}]" for k in range(n)],
            name="distributed_fpd_closed_loop",
        )
        sys.noise_cov = self._Sigma.toarray()
        return sys

    def spectral_radius(self, method="auto", *, certificate=False, **options):
        """Spectral radius of the true global loop ``A_cl = A - sum_i B_i K_i E_i``.

        Parameters
        ----------
        method : {'auto', 'dense', 'arpack', 'bound'}
            How (see :func:`fpd_control.numerics.stability.spectral_radius`): ``'dense'``
            eigenvalues (exact up to rounding; 'auto' up to 2000 nodes); ``'arpack'``, an estimate
            with the residual of its eigenpair; ``'bound'``, a rigorous upper bound (Gelfand and
            Collatz-Wielandt on sparse powers of ``A_cl``). ``'auto'`` above 2000 nodes: the bound
            and ARPACK, each within a budget (seconds at 10**5 nodes), never a hang.
        certificate : bool
            Return the :class:`~fpd_control.numerics.stability.StabilityCertificate` (value, bound,
            residual, method, time) instead of the number.
        **options
            ``tol``, ``maxiter``, ``fill_budget``, ``time_budget`` of
            :func:`fpd_control.numerics.stability.spectral_radius`.

        Returns
        -------
        float or StabilityCertificate
            ``max |eig(A_cl)|`` (its estimate for ``'arpack'``, the bound for ``'bound'``);
            below ``1 - 1e-8`` means the global randomised loop is Schur stable. When ARPACK
            finds no eigenvalue within its budget, the rigorous upper bound, with an
            :class:`~fpd_control.FPDWarning` (never a silent NaN).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(3000, a=3.9, eps=0.33, sparse=True)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(3000) // 2,
        ...                                           Gamma=0.1).fit()
        >>> cert = dist.spectral_radius(certificate=True)        # sparse: bound + ARPACK
        >>> bool(dist.stable_ and cert.radius <= cert.upper < 1)
        True
        """
        self._check_fitted()
        if not isinstance(certificate, (bool, np.bool_)):
            raise FPDArgumentError(f"certificate must be True or False, got {certificate!r}")
        if method == "auto" and not options and self.n <= DENSE_MAX_N:
            method = "dense"  # what 'auto' computes: the fit's certificate
        key = (method, tuple(sorted(options.items())))
        cert = self._certificates.get(key)
        if cert is None:
            cert = _certificate(self._closed_loop_matrix(self._K_flat), method=method, **options)
            self._certificates[key] = cert
        if certificate:
            return cert
        if method == "bound":
            return cert.upper
        if not np.isfinite(cert.radius):
            # ARPACK found no eigenvalue within its budget: the rigorous bound, never a NaN
            upper = cert.upper if np.isfinite(cert.upper) else self.spectral_radius("bound")
            warnings.warn(
                f"the spectral radius could not be estimated within the budget "
                f"({cert.note or cert.method}); returning its rigorous upper bound "
                f"{upper:.6g} (certificate=True gives the details)",
                FPDWarning,
                stacklevel=2,
            )
            return upper
        return cert.radius

    def kl_rate(
        self, noise_cov=None, *, tol=1e-10, max_terms=10000, memory_limit=None, time_limit=300.0
    ):
        """Stationary KL rate of the global randomised loop against the global ideal.

        The controller is ``u = -K x + eps`` with ``eps ~ N(0, blockdiag(Gamma*_i))``
        (independent local controllers); the ideal is ``N(0, Sigma) N(0, blockdiag(Gamma_i))``.
        Computed without a dense n x n array (:func:`fpd_control.numerics.kl.network_kl_rate`),
        so it works for 10**5-10**6 nodes.

        Parameters
        ----------
        noise_cov : float, (n,), (n, n) array_like or scipy.sparse, optional
            Plant noise covariance; default ``Sigma``.
        tol : float
            Relative accuracy of the stationary covariance series (see
            :func:`~fpd_control.numerics.kl.network_kl_rate` for the guarantee).
        max_terms : int
            Most terms of the series.
        memory_limit : int, optional
            Budget in bytes of the series (default 4 GiB).
        time_limit : float or None, default 300
            Seconds the series may take; a series estimated to take longer is refused at once
            with a :class:`~fpd_control.SizeLimitError` giving the estimate. Local networks
            (rings, lattices, geometric graphs) take seconds at 10**5 nodes; on small-world
            and scale-free graphs the stationary covariance is dense and the time grows as
            ``n^2`` (about a minute at 10**4 nodes).

        Returns
        -------
        float
            The KL rate (``inf`` if the global loop is not certified stable).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)     # 6-site lattice, paper eq (39)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
        >>> ratio = dist.kl_rate() / dist.centralised_design().kl_rate   # D_dist / D_central
        >>> bool(1 <= ratio < 1.01)
        True
        """
        self._check_fitted()
        if not self.stable_:
            return float("inf")
        t = self._table
        noise = self._Sigma if noise_cov is None else NodeCovariance(noise_cov, "noise_cov", self.n)
        return network_kl_rate(
            self._closed_loop_matrix(self._K_flat),
            self._input_matrix_sparse(),
            self._global_gain(self._K_flat),
            self._block_diag(self._G_flat),
            Sigma=self._Sigma,
            Gamma=self._block_diag(t.Gamma_flat),
            noise_cov=noise,
            tol=tol,
            max_terms=max_terms,
            memory_limit=memory_limit,
            time_limit=time_limit,
        )

    def centralised_design(self, *, noise_cov=None, method=None, max_n=_CENTRAL_MAX_N):
        """The centralised FPD design with the same actuators, for comparison.

        ``fpd_design(A, input_matrix(), Sigma, blockdiag(Gamma_i))``, so
        ``dist.kl_rate() / dist.centralised_design().kl_rate`` is ``D_dist / D_central``
        (at least 1: the centralised design is optimal over all linear Gaussian controllers).
        For a spatially invariant network (block-circulant ``A`` with identical blocks,
        actuators and ideals, as the homogeneous ring) the exact optimum is computed at any
        size by :func:`fpd_control.circulant_design`, one small DARE per spatial frequency.

        Parameters
        ----------
        noise_cov : optional
            Plant noise covariance for the KL rate; default ``Sigma``.
        method : {None, 'slycot', 'scipy'}
            Riccati solver of the dense design.
        max_n : int, default 1500
            Largest network designed densely (O(n^3): about 23 s at n = 800 with slycot,
            8x per doubling).

        Returns
        -------
        FPDDesign or fpd_control.CirculantDesign

        Raises
        ------
        SizeLimitError
            ``n > max_n`` and the network is not spatially invariant.
        """
        from .circulant import CirculantDesign, circulant_structure

        check_option(method, "method", METHODS)
        max_n = as_int(max_n, "max_n", minimum=1)
        if self.n > max_n:
            structure = circulant_structure(self)
            if structure is not None:
                return CirculantDesign.from_distributed(
                    self, structure, noise_cov=noise_cov, method=method
                )
            raise SizeLimitError(
                f"centralised_design() is dense (O(n^3) time, O(n^2) memory): n = {self.n} "
                f"exceeds max_n = {max_n} (about {23 * (self.n / 800) ** 3:.0f} s estimated), "
                "and the network is not spatially invariant (block-circulant with identical "
                "blocks), for which fpd.circulant_design is exact at any size",
                nbytes=nbytes_of((self.n, self.n)) * 10,
                limit=nbytes_of((max_n, max_n)) * 10,
            )
        A = self.A.toarray() if self._sparse else self.A
        Gamma = self._block_diag(self._table.Gamma_flat).toarray()
        noise = (
            None if noise_cov is None else NodeCovariance(noise_cov, "noise_cov", self.n).toarray()
        )
        return fpd_design(
            A,
            self._input_matrix_sparse().toarray(),
            Sigma=self._Sigma.toarray(),
            Gamma=Gamma,
            noise_cov=noise,
            method=method,
        )

    def output_feedback(self, C, RN, **options):
        """Output-feedback design on top of this fit: one Kalman filter per subsystem.

        ``dist.output_feedback(C, RN, ...)`` is
        :func:`fpd_control.distributed_output_design` ``(dist, C, RN, ...)``: each subsystem
        estimates its window from the sensors ``y = C x + e`` it reads, and the certificate
        is that of the true global loop with all the estimators.

        Returns
        -------
        fpd_control.DistributedOutputDesign
        """
        self._check_fitted()
        return distributed_output_design(self, C, RN, **options)

    def __repr__(self):
        fitted = (
            f", n_iter_={self.n_iter_}, converged_={self.converged_}, stable_={self.stable_}"
            if hasattr(self, "gains_")
            else ""
        )
        return (
            f"DistributedFPD(n={self.n}, subsystems={self._table.count}, halo={self.halo}{fitted})"
        )


def _dense_radius(Acl):
    dense = Acl.toarray() if scipy.sparse.issparse(Acl) else Acl
    if not np.all(np.isfinite(dense)):
        return float("inf")
    return float(np.max(np.abs(np.linalg.eigvals(dense))))


def _worst_subsystems(moved, layout, count=5):
    """The subsystems whose gains moved most (by ``max |dK|``), largest first."""
    if moved.size == 0:
        return np.zeros(0, dtype=np.int64)
    sub = np.repeat(np.arange(layout.count), np.diff(layout.gain_ptr))
    per = np.zeros(layout.count)
    np.maximum.at(per, sub, np.nan_to_num(moved, nan=np.inf))
    order = np.argsort(per)[::-1][:count]
    return order[per[order] > 0]

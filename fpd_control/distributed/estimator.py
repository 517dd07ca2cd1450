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

:class:`DistributedFPD` sets the design up and keeps the fitted attributes; each job has its
own module, to be read in this order:

- :mod:`~fpd_control.distributed.layout`: the windows and the message operator, index
  arithmetic done once (:class:`~fpd_control.distributed.layout.WindowLayout`);
- :mod:`~fpd_control.distributed.problems`: the local problems ``(A_i, B_i, Q_i, R_i)`` and
  ideals (eqs 26-27);
- :mod:`~fpd_control.distributed.rounds`: one round (eqs 31-35); the local Riccati equations
  are solved in stacks (:func:`fpd_control.numerics.riccati.solve_riccati_batched`,
  warm-started by Newton-Kleinman steps from the previous round) or one by one
  (:func:`fpd_control.numerics.riccati.solve_riccati`);
- :mod:`~fpd_control.distributed.executors`: the local designs of a round on an executor
  (e.g. a Dask cluster);
- :mod:`~fpd_control.distributed.fit`: the rounds until the gains agree, with the safeguards;
- :mod:`~fpd_control.distributed.diagnosis`: what went wrong, in the messages;
- :mod:`~fpd_control.distributed.certificate`: ``stable_`` from the true global loop;
- :mod:`~fpd_control.distributed.views`: the local and global views of the design.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §III-B, eqs (25)-(35).
"""

import numbers

import control
import numpy as np
import scipy.sparse

from ..errors import (
    DesignError,
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    NotStabilizableError,
)
from ..numerics.node_covariance import NodeCovariance
from ..numerics.validation import (
    as_bool,
    as_int,
    as_matrix,
    as_real,
    as_sparse_matrix,
    ndim_of,
)
from .certificate import CertificateMixin
from .diagnosis import warn_fit_end
from .fit import DEFAULT_EXTERNAL_RANK, FitOptions, message_passing, unstarted
from .layout import WindowLayout
from .output import distributed_output_design
from .problems import LocalProblems, warn_dropped_couplings
from .refinement import StructuredMixin, check_fallback, fallback_budget
from .subsystem import Subsystem, SubsystemTable
from .views import GlobalViews, LocalViews

__all__ = ["DistributedFPD"]

#: Default weight of the external nodes in each local ideal (see ``external_weight``).
DEFAULT_EXTERNAL_WEIGHT = 0.5
# the fitted attributes, forgotten by a new fit (a failed re-fit leaves no stale results)
_FITTED = (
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
    "method_used_",
    "refinement_",
    "fallback_",
    "lower_bound_",
    "optimality_gap_",
    "_kl_known",
)


# ---------------------------------------------------------------------------------------------
# Argument parsing


def _as_labels(labels, n):
    """The block labels of :meth:`DistributedFPD.from_partition`: one per node (1-D)."""
    if ndim_of(labels) is None:
        raise FPDArgumentError(
            f"labels must be a 1-D array of ({n},) integer block labels, got a ragged "
            f"{type(labels).__name__}"
        )
    lab = np.asarray(labels) if not scipy.sparse.issparse(labels) else labels
    if np.ndim(lab) != 1 or np.shape(lab)[0] != n:
        raise FPDDimensionError(
            f"labels must be ({n},), one block label per node, got shape {np.shape(lab)}"
        )
    return lab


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


def _check_nodes(table, n):
    """Refuse own or external nodes outside ``0..n-1`` (the message names the subsystem)."""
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


def _as_dt(dt):
    """``dt`` of the constructor: a positive number or ``True``."""
    if dt is True:
        return True
    ok = isinstance(dt, numbers.Real) and not isinstance(dt, (bool, np.bool_))
    if not ok or not np.isfinite(dt) or dt <= 0:
        raise FPDArgumentError(f"dt must be a positive number or True, got {dt!r}")
    return dt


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


# ---------------------------------------------------------------------------------------------
# DistributedFPD


class _FittedAttributes:
    """Storing and forgetting the fitted attributes of a :class:`DistributedFPD` (a mixin:
    the class provides ``_layout``, ``_table`` and ``_certify``)."""

    def _reset(self):
        """Forget a previous fit, so that a failed re-fit leaves no stale results."""
        for name in _FITTED:
            self.__dict__.pop(name, None)

    def _store(self, end):
        """Keep the design of the :class:`~fpd_control.distributed.fit.FitState` ``end`` (its
        ``previous`` iterate) as the fitted attributes, and certify it."""
        L = self._layout
        models, K, G = end.previous.models, end.previous.K, end.previous.G
        self._models = models
        s = L.size
        self.windows_ = _Blocks(L.window_nodes, L.window_ptr, lambda i: (int(s[i]),))
        self.local_models_ = _Blocks(models, L.model_ptr, lambda i: (int(s[i]), int(s[i])))
        self._keep(K, G)
        self.n_iter_ = end.rounds
        self.converged_ = bool(end.converged)
        cert = self._certify(K, rounds_seconds=float(np.sum(end.history["time"])))
        rho = end.history["spectral_radius"]
        if rho:  # the last round: the certificate's value
            rho[-1] = cert.radius if np.isfinite(cert.radius) else cert.upper
        self.history_ = {k: np.array(v) for k, v in end.history.items()}

    def _keep(self, K, G):
        """Keep flat gains and covariances as ``gains_``, ``controller_covs_`` (views)."""
        L, t = self._layout, self._table
        s, m = L.size, L.inputs
        self._K_flat, self._G_flat = K, G
        self.gains_ = _Blocks(K, L.gain_ptr, lambda i: (int(m[i]), int(s[i])))
        self.controller_covs_ = _Blocks(G, t.Gamma_ptr, lambda i: (int(m[i]), int(m[i])))
        self.__dict__.pop("_kl_known", None)  # the design changed
        self.__dict__.pop("optimality_gap_", None)


class DistributedFPD(LocalViews, GlobalViews, CertificateMixin, StructuredMixin, _FittedAttributes):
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
        Whether the true global loop ``A_cl = A - sum_i B_i K_i E_i`` is proved Schur
        stable with the margin of :data:`fpd_control.numerics.riccati.STABILITY_MARGIN`.
        ``False`` also when no proof fitted in the time of the rounds although ARPACK
        estimates the loop stable (``certificate_.verdict`` is then ``'estimated stable (not
        proved)'``; an estimate can miss a localised mode of a strongly non-normal loop):
        :meth:`certify` tries a proof with a budget of its own.
    certificate_ : fpd_control.numerics.stability.StabilityCertificate
        How ``stable_`` was decided: the radius (dense, or ARPACK's estimate with its
        residual), the proved upper bound, the method, the time (at most the time of the
        rounds, or 1 s, for the proofs).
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
        A : (n, n) array_like or scipy.sparse matrix
            Network matrix of ``x' = A x + sum_i B_i u_i + eta``, as for the constructor.
        Sigma : float, (n,) array_like, (n, n) array_like or scipy.sparse matrix
            Covariance of the ideal state pdf, as for the constructor.
        labels : (n,) array_like of int
            ``labels[j]``: the block (subsystem) owning node ``j``, e.g. from
            :func:`fpd_control.distributed.partition`. Blocks are ordered by label; a negative
            label leaves the node to nobody.
        B : {'broadcast', 'node'} or array_like, default 'broadcast'
            Actuators: one broadcast input per block (``[1, ..., 1]'``), one input per node
            (identity), one ``(b, m)`` array for blocks that all have ``b`` nodes, or one array
            per block (a sequence or a ``(k, b, m)`` stack), rows in the order of the block's
            nodes (increasing).
        Gamma : float or array_like, default 1.0
            Ideal controller covariance: a variance times the identity, one ``(m, m)`` matrix
            for all blocks, or a ``(k, m, m)`` stack.
        halo : int, default 1
            Graph distance of the external nodes of each block, as for the constructor.
        external_weight : float, default 0.5
            Weight of the external nodes in each local ideal, as for the constructor.
        dt : float or True, default 1
            Time step of :meth:`closed_loop`.

        Returns
        -------
        DistributedFPD
            The design, not yet fitted, with one subsystem per block.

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
        obj, (A_parsed, _) = cls.__new__(cls), _parse_A(A)
        lab = _as_labels(labels, A_parsed.shape[0])
        table = SubsystemTable.from_partition(lab, B=B, Gamma=Gamma)
        obj._subsystem_objects = None
        obj._setup(A_parsed, Sigma, table, halo, external_weight, dt)
        return obj

    def _setup(self, A, Sigma, table, halo, external_weight, dt):
        self.A, self._sparse = _parse_A(A)
        n = self.n = self.A.shape[0]
        self._Sigma = NodeCovariance(Sigma, "Sigma", n)
        _check_nodes(table, n)
        self._table = table
        self.halo = as_int(halo, "halo", minimum=0, expected="a non-negative integer")
        self.external_weight = as_real(external_weight, "external_weight", 0.0, 1e6)
        self.dt = _as_dt(dt)
        layout = WindowLayout.build(self.A, table, self.halo)
        warn_dropped_couplings(layout, self.A, stacklevel=3)
        self._problems = LocalProblems.build(layout, table, self._Sigma, self.external_weight)

    @property
    def _layout(self):
        """The windows and the message operator (:class:`WindowLayout`) of the local problems."""
        return self._problems.layout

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
        acceleration="anderson",
        external_rank=DEFAULT_EXTERNAL_RANK,
        fallback="structured",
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
            The safeguards: a local design that fails in a later round keeps its previous
            model and gain for that round; a residual ten times the best so far, or fifteen
            rounds without a new best, halves the damping and restarts from the best iterate;
            below a damping of 1/64 the fit stops with ``converged_ = False``. A fit that does
            not converge keeps the best iterate. ``False``: fixed damping; a local design
            failing in a later round stops the fit.
        timeout : float or None, default 600
            Seconds an ``executor`` may take for one round's local designs before
            :class:`~fpd_control.ExecutorError` is raised (``None``: no limit). A task that
            fails (e.g. a Dask ``KilledWorker`` after its retries) raises at once, and a Dask
            cluster left without workers for 30 s raises too; a single killed worker is
            survived by Dask's own retry, with results identical to the serial ones.
        track_radius : int, default 200
            Record the global loop's spectral radius in ``history_`` every round for networks
            of at most this many nodes (dense eigenvalues); 0 records only the final one.
        acceleration : {'anderson', None}, default 'anderson'
            Anderson acceleration of the damped messages over the last three rounds (same
            fixed point, fewer rounds; :mod:`fpd_control.distributed.fit`), or ``None``.
        external_rank : int or None, default 64
            A window with more external nodes (a hub's) designs on a reduced model of them:
            at most this many Krylov directions that its own nodes see (``docs/distributed.rst``,
            "Hubs"). ``None``: every window in full.
        fallback : {'structured', None}, default 'structured'
            Without a certified stable loop, look for a stabilising controller with the
            windows' sparsity (:func:`~fpd_control.distributed.structured.structured_fallback`,
            10 x the rounds' time, 3-10 min), then :meth:`refine` it; ``method_used_`` and
            ``fallback_`` say what happened (why it failed: ``stable_`` stays ``False``).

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
        options = FitOptions(
            max_iter=max_iter,
            tol=tol,
            damping=damping,
            init=init,
            rng=rng,
            executor=executor,
            progress=as_bool(progress, "progress"),
            solver=solver,
            adaptive=adaptive,
            timeout=timeout,
            track_radius=track_radius,
            acceleration=acceleration,
            external_rank=external_rank,
        )
        check_fallback(fallback)
        self._reset()
        try:
            end = message_passing(self._problems, options, self._closed_loop_matrix)
        except (NotStabilizableError, DesignError) as exc:
            if fallback != "structured":
                raise
            start = unstarted(self._problems, options, exc, self._table.Gamma_flat)
            return self._fallback_unstarted(start, exc, options.tol)  # from zero gains
        self._store(end)
        self.method_used_ = "message passing"
        # not estimated stable either: another controller (an estimate needs only a proof)
        if fallback == "structured" and not self.certificate_.stable:
            self._fallback(timeout=fallback_budget(np.sum(end.history["time"])))
        fb = getattr(self, "fallback_", None)
        warn_fit_end(end, self.certificate_, tol=options.tol, stacklevel=2, fallback=fb)
        return self

    def output_feedback(self, C, RN, **options):
        """Output-feedback design on top of this fit: one Kalman filter per subsystem.

        ``dist.output_feedback(C, RN, ...)`` is
        :func:`fpd_control.distributed_output_design` ``(dist, C, RN, ...)``: each subsystem
        estimates its window from the sensors ``y = C x + e`` it reads, and the certificate
        is that of the true global loop with all the estimators.

        Parameters
        ----------
        C : (p, n) array_like or scipy.sparse matrix
            Output matrix of the measurements ``y = C x + e``: one row per sensor.
        RN : float, (p,) or (p, p) array_like
            Covariance of the measurement noise ``e`` (SPD).
        **options
            The keywords of :func:`fpd_control.distributed_output_design` after ``RN``
            (``sensors``, ``QN``, ``external_noise``, ``compare``, ...).

        Returns
        -------
        fpd_control.DistributedOutputDesign
            The local filters, the global controller and the certificate of the global loop.

        Raises
        ------
        FPDValueError
            The design is not fitted (the other errors: as distributed_output_design).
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

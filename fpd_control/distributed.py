"""Distributed fully probabilistic design by message passing (paper §III-B, math.md §4).

A network ``x' = A x + sum_i B_i u_i + eta`` is regulated by local FPD controllers. Subsystem
``i`` regulates its nodes ``own_i``, models the nodes ``ext_i`` of its neighbourhood as external
observable variables, and designs its controller on the window ``W_i = own_i ∪ ext_i``. The
external rows of its model are unknown; they are improved from the closed-loop "messages" of
the subsystems owning those nodes until all the local designs agree.

The network's graph is the sparsity pattern of ``A`` (dense or ``scipy.sparse``). Every piece
of the message exchange is an index array built once, so a round over 10**5 nodes is a few
vectorised numpy operations plus the local Riccati equations, which are solved in stacks
(:func:`fpd_control.riccati.solve_riccati_batched`) or one by one by
:func:`fpd_control.riccati.solve_riccati`. The local controllers themselves, and the index
arithmetic over many of them, are in :mod:`fpd_control.subsystem`.
"""

import numbers
import time
import warnings

import control
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ._progress import Progress
from ._validation import (
    as_matrix,
    as_node_covariance,
    as_rng,
    as_sparse_matrix,
    check_option,
    spd_inverse,
)
from .design import FPDDesign, controller_covariance, fpd_design
from .errors import (
    ConvergenceWarning,
    DesignError,
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    NotStabilizableError,
)
from .evaluation import kl_rate as _kl_rate
from .layout import WindowLayout
from .riccati import check_stabilisable, solve_riccati, solve_riccati_batched
from .subsystem import Subsystem, SubsystemTable

__all__ = ["Subsystem", "DistributedFPD"]

INITS = ("open-loop", "random")
SOLVERS = ("auto", "dare", "batched")
#: ``solver='auto'`` stacks the local DAREs of a window size when at least this many share it.
BATCH_MIN = 50
#: Largest network whose global spectral radius is recorded in ``history_`` every round.
HISTORY_RHO_MAX_N = 200
#: Largest network whose spectral radius is computed from dense eigenvalues.
DENSE_EIG_MAX_N = 2000
#: Relative accuracy of the ARPACK spectral radius for ``n > DENSE_EIG_MAX_N``.
ARPACK_TOL = 1e-4
#: Largest network for :meth:`DistributedFPD.kl_rate` and ``centralised_design`` (dense O(n³)).
DENSE_KL_MAX_N = 3000
_DARE_CHUNK = 16        # local DAREs per executor task (solver 'dare')
_BATCH_CHUNK = 8192     # local DAREs per executor task (solver 'batched')


# ---------------------------------------------------------------------------------------------
# Argument parsing


def _parse_A(A):
    """``A`` as (dense ndarray | csr) and whether it is sparse."""
    if isinstance(A, (control.LTI, control.InputOutputSystem)):
        raise FPDArgumentError(f"A must be a matrix (array or scipy.sparse), got "
                               f"{type(A).__name__}; pass sys.A")
    sparse = scipy.sparse.issparse(A)
    A = as_sparse_matrix(A, "A") if sparse else as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    return A, sparse


# ---------------------------------------------------------------------------------------------
# Executor jobs (module level so that process pools and dask can pickle them)


def _design_job(job):
    """Solve the local DAREs of one job; return ``(K, Gstar, failure)``.

    ``job = (solver, subs, round, A, B, Q, R)`` with stacks ``A (N, s, s)``, ``B (N, s, m)``,
    ``Q (N, s, s)``, ``R (N, m, m)``. ``failure`` is ``None`` or
    ``(subsystem, error class name, message, eigenvalue)`` of the first problem that failed.
    """
    solver, subs, rnd, A, B, Q, R = job
    N, s, m = B.shape
    names = [f"subsystem {j} in round {rnd}" for j in subs]
    K = np.empty((N, m, s))
    try:
        if solver == "batched":
            K, P, _ = solve_riccati_batched(A, B, Q, R, names=names)
        else:
            P = np.empty((N, s, s))
            for k in range(N):
                check_stabilisable(A[k], B[k], names[k])
                K[k], P[k], _ = solve_riccati(A[k], B[k], Q[k], R[k], what=names[k])
        G = controller_covariance(R, B, P)                      # Γ*_i = inv(Γ_i⁻¹ + B_iᵀP_iB_i)
    except (NotStabilizableError, DesignError) as exc:
        which = next((j for j, name in zip(subs, names, strict=True) if name in str(exc)),
                     subs[0])
        return None, None, (int(which), type(exc).__name__, str(exc),
                            getattr(exc, "eigenvalue", None))
    return K, G, None


def _is_future(x):
    return not isinstance(x, tuple) and callable(getattr(x, "result", None))


def _run_jobs(executor, jobs):
    """Map :func:`_design_job` over ``jobs``: serially, or with ``executor.map``/``submit``."""
    if executor is None:
        return [_design_job(job) for job in jobs]
    if callable(getattr(executor, "map", None)):
        out = list(executor.map(_design_job, jobs))
    else:
        out = [executor.submit(_design_job, job) for job in jobs]
    if out and _is_future(out[0]):
        if callable(getattr(executor, "gather", None)):      # dask.distributed.Client
            out = executor.gather(out)
        else:
            out = [f.result() for f in out]
    return list(out)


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
        or a full SPD matrix. Subsystem ``i`` uses only its block ``Sigma[own_i, own_i]``, so
        a sparse or 1-D ``Sigma`` is never densified by the design.
    subsystems : sequence of Subsystem
        The local controllers. Nodes owned by nobody keep their open-loop dynamics.
    halo : int, default 1
        Default external nodes of a subsystem: the nodes within this graph distance of its own
        nodes (0: none). A ``Subsystem.external`` overrides it.
    dt : float or True, default 1
        Time step of :meth:`closed_loop`.

    Attributes
    ----------
    gains_ : list of (m_i, |W_i|) ndarray
        Local mean gains, ``u_i = -K_i x[W_i] + eps_i`` (the paper's ``C_i = -K_i``, eq 31).
    windows_ : list of (|W_i|,) ndarray
        Windows ``W_i``: the own nodes (in the order given) then the external ones (sorted).
    controller_covs_ : list of (m_i, m_i) ndarray
        Local controller covariances ``Gamma*_i = inv(inv(Gamma_i) + B_i' P_i B_i)``.
    local_models_ : list of (|W_i|, |W_i|) ndarray
        The window models ``A_i`` the final gains were designed from.
    n_iter_ : int
        Rounds performed.
    converged_ : bool
        Whether ``max |ΔK| < tol * damping`` was reached.
    history_ : dict of ndarray
        Per round: ``'residual'`` (``max |K^(k) - K^(k-1)|`` over all gain entries, with
        ``K^(0) = 0``), ``'spectral_radius'`` (of the true global loop; when
        ``n > HISTORY_RHO_MAX_N`` only the last round's is computed, earlier ones are ``nan``)
        and ``'time'`` (seconds).

    Raises
    ------
    FPDArgumentError
        ``subsystems`` not a sequence of :class:`Subsystem`, a bad ``halo`` or ``dt``.
    FPDDimensionError
        ``A`` not square, ``Sigma`` of the wrong shape.
    FPDValueError
        Node indices outside ``0..n-1`` (the message names the subsystem), NaN/Inf entries,
        a ``Sigma`` block that is not SPD.

    Warns
    -----
    UserWarning
        ``A`` couples an own node of a subsystem to a node outside its window: that coupling
        is missing from the local model (the message names the subsystem and the nodes).

    Notes
    -----
    Local model of subsystem ``i`` in window coordinates (paper eq 26, math.md §4): the rows of
    ``own_i`` are the exact ``A[own_i, W_i]``; the rows of ``ext_i`` are unknown and start as
    ``A[ext_i, W_i]`` (``init='open-loop'``) or, as in the paper (its ``a_{1;44}``,
    ``a_{1;55}``), as a random diagonal: ``a_ee ~ U(-1, 1)`` with the rest of the row zero
    (``init='random'``). Input matrix ``B_i`` on the own rows, zero on the external rows.
    Ideal (eq 27): ``Q_i = blockdiag(inv(Sigma[own_i, own_i]), 0)`` (the external part copies
    its own model, so it adds no KL: zero weight; this is the paper's ``Σ_i⁻¹`` of a singular
    ``Σ_i``), ``R_i = inv(Gamma_i)``.

    Each round (Jacobi) every subsystem solves the DARE of ``(A_i, B_i, Q_i, R_i)`` (eq 31-32)
    for ``K_i``; then every own row of its closed loop ``(A_i - B_i K_i)[node, :]`` (eq 34) is
    sent to each subsystem ``j`` that models ``node`` as external, which replaces its row by the
    message in its own columns (eq 35; columns outside ``W_j`` are dropped, exact when the
    sender's window lies in ``W_j``), damped: ``row <- (1 - damping) row + damping message``.
    When several subsystems own ``node``, the open-loop part of its row is taken once (from
    the first owner) and every owner's control term ``-(B_o K_o)[node, :]`` is added, so the
    received row is the true closed-loop row whenever the windows nest. External nodes that
    nobody owns keep their open-loop rows (also with ``init='random'``).

    The applied control is ``u_i = -K_i x[W_i] + eps_i``, ``eps_i ~ N(0, Gamma*_i)``, so the true
    global loop is ``A_cl = A - sum_i B_i K_i E_i``. A design can be stable in every local model
    while ``A_cl`` is not: :meth:`spectral_radius` reports ``A_cl`` itself.

    Examples
    --------
    The paper's 5-node lattice (§IV-C): two controllers sharing node 2 (0-based).

    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(5, a=3.0, eps=0.33)     # the paper's matrix after eq (42)
    >>> subs = [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
    ...         fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1)]
    >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit(init="random", rng=0)
    >>> bool(dist.converged_ and dist.spectral_radius() < 1)
    True
    """

    def __init__(self, A, Sigma, subsystems, *, halo=1, dt=1):
        self.A, self._sparse = _parse_A(A)
        n = self.A.shape[0]
        self.n = n
        self._Sigma_kind, self._Sigma = as_node_covariance(Sigma, "Sigma", n)
        if isinstance(subsystems, Subsystem):
            subsystems = [subsystems]
        table = SubsystemTable.from_subsystems(subsystems)
        for name, nodes, ptr in (("own", table.own_nodes, table.own_ptr),
                                 ("external", table.external_nodes, table.external_ptr)):
            if nodes.size and nodes.max() >= n:
                j = int(np.searchsorted(ptr, int(np.argmax(nodes)), side="right") - 1)
                raise FPDValueError(
                    f"subsystems[{j}].{name} contains node {int(nodes.max())}, outside the "
                    f"network's nodes 0..{n - 1}")
        self.subsystems = tuple(subsystems)
        self._table = table
        if isinstance(halo, bool) or not isinstance(halo, numbers.Integral) or halo < 0:
            raise FPDArgumentError(f"halo must be a non-negative integer, got {halo!r}")
        self.halo = int(halo)
        if dt is True:
            self.dt = True
        else:
            ok = isinstance(dt, numbers.Real) and not isinstance(dt, bool)
            if not ok or not np.isfinite(dt) or dt <= 0:
                raise FPDArgumentError(f"dt must be a positive number or True, got {dt!r}")
            self.dt = dt
        self._build_structure()

    # -- structure (index arrays, built once) ---------------------------------------------

    def _build_structure(self):
        L = self._layout = WindowLayout.build(self.A, self._table, self.halo)
        self._ns = L.count
        self._n_own, self._m, self._s = L.n_own, L.inputs, L.size
        self._win_ptr, self._in_off, self._off2, self._offK = (L.window_ptr, L.input_ptr,
                                                              L.model_ptr, L.gain_ptr)
        self._A0 = L.open_loop
        rows = L.messages.rows
        self._msg_rows = rows
        diag = ((np.arange(L.open_loop.size) - np.repeat(L.model_ptr[:-1], L.size ** 2))
                % (L.size + 1)[np.repeat(np.arange(L.count), L.size ** 2)] == 0)
        self._random_diag = rows[diag[rows]]
        count, examples = L.dropped_couplings(self.A)
        if count:
            parts = [f"subsystem {j}: own node {node} to nodes {outside}"
                     for j, node, outside in examples]
            more = f" (and {count - len(examples)} more own nodes)" if count > len(examples) else ""
            warnings.warn("A couples own nodes to nodes outside their windows, and these "
                          "couplings are missing from the local models: " + "; ".join(parts)
                          + more + ". Increase halo or list the nodes in "
                          "Subsystem(external=...).", UserWarning, stacklevel=3)
        Qown = self._own_precisions()
        self._groups = []
        for grp in L.groups:
            J, sg, mg, no = grp.subsystems, grp.size, grp.inputs, grp.n_own
            Qst = np.zeros((J.size, sg, sg))
            for k_, j in enumerate(J):
                Qst[k_, :no, :no] = Qown[j]
            Rst = np.stack([self.subsystems[j]._Gamma_inv for j in J])
            self._groups.append((J, sg, mg, grp.B, Qst, Rst, grp.model_index, grp.gain_index))

    def _own_precisions(self):
        """``inv(Sigma[own_i, own_i])`` per subsystem (validated SPD; names the subsystem)."""
        out = []
        for j, sub in enumerate(self.subsystems):
            if self._Sigma_kind == "diag":
                out.append(np.diag(1.0 / self._Sigma[sub.own]))
                continue
            if self._Sigma_kind == "dense":
                block = self._Sigma[np.ix_(sub.own, sub.own)]
            else:
                block = self._Sigma[sub.own][:, sub.own].toarray()
            out.append(spd_inverse(block, f"Sigma[own, own] of subsystem {j}")[1])
        return out

    def _index(self, i):
        if (isinstance(i, bool) or not isinstance(i, numbers.Integral)
                or not 0 <= i < self._ns):
            raise FPDArgumentError(f"i must be a subsystem index 0..{self._ns - 1}, got {i!r}")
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
        model : (|W_i|, |W_i|) array_like, optional
            Window model ``A_i``; default ``local_models_[i]`` after :meth:`fit`, the
            open-loop window model ``A[W_i, W_i]`` before.

        Returns
        -------
        A_i, B_i, Q_i, R_i : ndarray
            ``(|W_i|, |W_i|)``, ``(|W_i|, m_i)`` (zero external rows),
            ``blockdiag(inv(Sigma[own_i, own_i]), 0)`` and ``inv(Gamma_i)``: ``gains_[i]`` is
            the gain of this DARE (math.md §4).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> from fpd_control.riccati import solve_riccati
        >>> A = fpd.cml_jacobian(6, a=3.0, eps=0.33)     # 6-site lattice, paper eq (39)
        >>> subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in (0, 2, 4)]
        >>> dist = fpd.DistributedFPD(A, 1e-3, subs).fit()
        >>> K, P, E = solve_riccati(*dist.local_problem(1))
        >>> bool(np.allclose(K, dist.gains_[1], rtol=1e-12, atol=0))
        True
        """
        i = self._index(i)
        s = int(self._s[i])
        for J, _sg, _mg, Bst, Qst, Rst, idxA, _ in self._groups:
            k = np.flatnonzero(J == i)
            if k.size:
                k = int(k[0])
                if model is None:
                    flat = getattr(self, "_A_flat_final", self._A0)
                    model = flat[idxA[k]].reshape(s, s)
                model = as_matrix(model, "model", (s, s))
                return model.copy(), Bst[k].copy(), Qst[k].copy(), Rst[k].copy()
        raise AssertionError("unreachable: every subsystem is in a group")  # pragma: no cover

    # -- fitting ----------------------------------------------------------------------------

    def fit(self, *, max_iter=100, tol=1e-8, damping=1.0, init="open-loop", rng=None,
            executor=None, progress=False, solver="auto"):
        """Run the message passing until the local gains agree; returns ``self``.

        Parameters
        ----------
        max_iter : int, default 100
            Maximal number of rounds.
        tol : float, default 1e-8
            Stop when ``max |K^(k) - K^(k-1)|`` over all local gain entries is below
            ``tol * damping``. A damped round moves the external rows only the fraction
            ``damping`` of the way to the messages, so the gain change of a round shrinks with
            it; dividing by ``damping`` measures the step of the undamped exchange, and a tiny
            ``damping`` cannot pass for convergence.
        damping : float in (0, 1], default 1.0
            Weight ``beta`` of the new message: ``row <- (1 - beta) row + beta message``.
        init : {'open-loop', 'random'}
            Initial external rows: ``A[ext_i, W_i]`` or the paper's random diagonal
            (``U(-1, 1)`` on the diagonal, zero elsewhere; see the class Notes).
        rng : None, int or numpy.random.Generator
            Randomness of ``init='random'``.
        executor : object with ``map(fn, *iterables)`` or ``submit(fn, *args)``, optional
            Runs the independent local designs of a round, e.g. a
            ``concurrent.futures.Executor`` or a ``dask.distributed.Client`` (futures are
            gathered). Results equal the serial ones exactly: the work is split into the same
            tasks either way.
        progress : bool
            Show a progress bar of the rounds on stderr.
        solver : {'auto', 'dare', 'batched'}
            Local DAREs by :func:`fpd_control.riccati.solve_riccati` one at a time (``'dare'``),
            stacked by :func:`fpd_control.riccati.solve_riccati_batched` (``'batched'``), or
            batched for window sizes shared by at least ``BATCH_MIN`` subsystems (``'auto'``).

        Returns
        -------
        DistributedFPD
            ``self``, with the fitted attributes.

        Raises
        ------
        FPDArgumentError
            Unknown ``init``/``solver``, bad ``max_iter``, ``tol``, ``damping``, ``executor``.
        NotStabilizableError
            A local model is not stabilisable; the message names the subsystem, the round and
            the mode (e.g. an unstable external mode the subsystem cannot influence).
        DesignError
            A local DARE could not be solved for another reason (named likewise).

        Warns
        -----
        ConvergenceWarning
            ``max_iter`` rounds did not reach ``tol``; ``converged_`` is then ``False``.
        UserWarning
            The converged global loop is not Schur stable (its spectral radius is computed
            after the last round for every ``n``; per round only for
            ``n <= HISTORY_RHO_MAX_N``).
        """
        check_option(init, "init", INITS)
        check_option(solver, "solver", SOLVERS)
        if (isinstance(max_iter, bool) or not isinstance(max_iter, numbers.Integral)
                or max_iter < 1):
            raise FPDArgumentError(f"max_iter must be a positive integer, got {max_iter!r}")
        if not isinstance(tol, numbers.Real) or not np.isfinite(tol) or tol <= 0:
            raise FPDArgumentError(f"tol must be a positive number, got {tol!r}")
        if (not isinstance(damping, numbers.Real) or not np.isfinite(damping)
                or not 0 < damping <= 1):
            raise FPDArgumentError(f"damping must be in (0, 1], got {damping!r}")
        if executor is not None and not (callable(getattr(executor, "map", None))
                                         or callable(getattr(executor, "submit", None))):
            raise FPDArgumentError("executor must have a map(fn, *iterables) or submit(fn, "
                                   f"*args) method, got {type(executor).__name__}")
        gen = as_rng(rng)
        A_flat = self._A0.copy()
        if init == "random":
            A_flat[self._msg_rows] = 0.0
            A_flat[self._random_diag] = gen.uniform(-1.0, 1.0, self._random_diag.size)
        has_messages = self._msg_rows.size > 0
        K_prev = np.zeros(self._offK[-1])
        resid_hist, rho_hist, time_hist = [], [], []
        converged, failed, A_prev = False, None, A_flat
        with Progress(max_iter, "DistributedFPD rounds", enabled=progress) as bar:
            for rnd in range(1, max_iter + 1):
                t0 = time.perf_counter()
                out = self._round(A_flat, rnd, solver, executor, init)
                if isinstance(out, str):       # a later round's local design failed: stop
                    failed = out
                    A_flat = A_prev
                    break
                K_flat, G_list, Acl_flat = out
                resid = float(np.max(np.abs(K_flat - K_prev))) if K_flat.size else 0.0
                K_prev = K_flat
                rho = (self._spectral_radius(K_flat) if self.n <= HISTORY_RHO_MAX_N
                       else float("nan"))
                resid_hist.append(resid)
                rho_hist.append(rho)
                bar.update(postfix=f"max|dK| {resid:.2e}")
                done = (not has_messages) or (rnd > 1 and resid < tol * damping)
                if done or rnd == max_iter:
                    time_hist.append(time.perf_counter() - t0)
                    converged = done
                    bar.postfix = (f"converged: max|dK| {resid:.2e} < tol" if done
                                   else f"not converged: max|dK| {resid:.2e}")
                    break
                # messages (eqs 34-35), damped; the open-loop part once, control terms added
                A_prev = A_flat.copy()
                new = self._layout.messages(Acl_flat, Acl_flat - A_flat)          # eq (35)
                rows = self._msg_rows
                A_flat[rows] = (1.0 - damping) * A_flat[rows] + damping * new
                time_hist.append(time.perf_counter() - t0)
        self._store(A_flat, K_flat, G_list)
        if not np.isfinite(rho_hist[-1]):
            # large n: the radius was not tracked per round; the final one is always checked,
            # so an unstable global loop is never returned silently
            rho_hist[-1] = self._spectral_radius(K_flat)
        self._rho = rho_hist[-1]
        self.n_iter_ = rnd - 1 if failed is not None else rnd
        self.converged_ = bool(converged)
        self.history_ = {"residual": np.array(resid_hist), "spectral_radius": np.array(rho_hist),
                         "time": np.array(time_hist)}
        if failed is not None:
            warnings.warn(
                f"DistributedFPD did not converge: {failed}; stopped after {rnd - 1} rounds "
                "with the previous round's gains; try damping < 1, a larger halo, or more "
                "actuators", ConvergenceWarning, stacklevel=2)
        elif not converged:
            rho_note = (f" (global spectral radius {rho_hist[-1]:.4g})"
                        if np.isfinite(rho_hist[-1]) else "")
            warnings.warn(
                f"DistributedFPD did not converge: max |dK| = {resid_hist[-1]:.3g} >= tol = "
                f"{tol:g} after {rnd} rounds{rho_note}; try damping < 1, more rounds, a larger "
                f"halo, or more actuators", ConvergenceWarning, stacklevel=2)
        elif np.isfinite(rho_hist[-1]) and rho_hist[-1] >= 1:
            warnings.warn(
                f"DistributedFPD converged in {rnd} rounds, but the global closed loop "
                f"A - sum_i B_i K_i E_i is not Schur stable (spectral radius "
                f"{rho_hist[-1]:.4g}): the local designs are stable only in their own models",
                UserWarning, stacklevel=2)
        return self

    def _jobs(self, A_flat, rnd, solver):
        jobs, where = [], []
        for g, (J, sg, _mg, Bst, Qst, Rst, idxA, _) in enumerate(self._groups):
            batched = solver == "batched" or (solver == "auto" and J.size >= BATCH_MIN)
            chunk = _BATCH_CHUNK if batched else _DARE_CHUNK
            Ast = A_flat[idxA].reshape(J.size, sg, sg)
            for lo in range(0, J.size, chunk):
                sl = slice(lo, min(lo + chunk, J.size))
                jobs.append(("batched" if batched else "dare", J[sl].tolist(), rnd, Ast[sl],
                             Bst[sl], Qst[sl], Rst[sl]))
                where.append((g, sl))
        return jobs, where

    def _round(self, A_flat, rnd, solver, executor, init):
        """One Jacobi round: every local design from the current models."""
        jobs, where = self._jobs(A_flat, rnd, solver)
        results = _run_jobs(executor, jobs)
        K_flat = np.empty(self._offK[-1])
        Acl_flat = np.empty_like(A_flat)
        G_list = [None] * self._ns
        for (g, sl), (K, G, failure) in zip(where, results, strict=True):
            if failure is not None:
                if rnd > 1 and failure[1] == "DesignError":
                    return failure[2]
                self._raise_local_failure(A_flat, failure, rnd, init)
            J, sg, _mg, Bst, _, _, idxA, idxK = self._groups[g]
            K_flat[idxK[sl]] = K.reshape(K.shape[0], -1)
            Ast = A_flat[idxA[sl]].reshape(-1, sg, sg)
            Acl_flat[idxA[sl]] = (Ast - Bst[sl] @ K).reshape(K.shape[0], -1)   # A_i - B_i K_i
            for k, j in enumerate(J[sl]):
                G_list[j] = G[k]
        return K_flat, G_list, Acl_flat

    def _raise_local_failure(self, A_flat, failure, rnd, init):
        """Re-raise a local design failure naming the subsystem, the round and why."""
        j, cls_name, message, eig = failure
        s = int(self._s[j])
        model = A_flat[self._off2[j]:self._off2[j + 1]].reshape(s, s)
        window, n_own = self.window(j), int(self._n_own[j])
        if cls_name != "NotStabilizableError" or eig is None:
            raise DesignError(f"{message} (local window {window.tolist()})")
        lam, W = np.linalg.eig(model.T)                      # left eigenvectors of the model
        w = np.abs(W[:, np.argmin(np.abs(lam - eig))])
        on = w >= 0.1 * w.max()
        own_nodes, ext_nodes = window[:n_own][on[:n_own]], window[n_own:][on[n_own:]]
        where = f"the mode lives on own nodes {own_nodes.tolist()}"
        if ext_nodes.size == 0:
            why = "; its actuators B cannot reach it: add or move actuators"
        else:
            source = ("the open-loop start truncates the neighbours' rows (try init='random')"
                      if rnd == 1 and init == "open-loop" else
                      "they come from the initialisation" if rnd == 1 else
                      "they come from the neighbours' messages (try damping < 1)")
            why = (f" and external nodes {ext_nodes.tolist()}: an unstable external mode it "
                   f"cannot influence, made by its model of the external rows; {source}, or "
                   f"use a larger halo or more actuators")
        raise NotStabilizableError(f"{message}; {where}{why}", eigenvalue=eig)

    def _store(self, A_flat, K_flat, G_list):
        self._A_flat_final = A_flat.copy()
        self._K_flat = K_flat
        s, m = self._s, self._m
        self.windows_ = [self.window(j) for j in range(self._ns)]
        self.local_models_ = [A_flat[self._off2[j]:self._off2[j + 1]].reshape(s[j], s[j]).copy()
                              for j in range(self._ns)]
        self.gains_ = [K_flat[self._offK[j]:self._offK[j + 1]].reshape(m[j], s[j]).copy()
                       for j in range(self._ns)]
        self.controller_covs_ = G_list

    # -- global views -----------------------------------------------------------------------

    def _check_fitted(self):
        if not hasattr(self, "gains_"):
            raise FPDValueError("this DistributedFPD is not fitted yet; call fit() first")

    def _global_gain(self, K_flat):
        shape = (int(self._in_off[-1]), self.n)
        L = self._layout
        return scipy.sparse.csr_matrix((K_flat, (L.gain_rows, L.gain_columns)), shape=shape)

    def _input_matrix_sparse(self):
        rows, cols, vals = self._layout.input_entries
        return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(self.n, int(self._in_off[-1])))

    def _closed_loop_matrix(self, K_flat):
        BK = self._input_matrix_sparse() @ self._global_gain(K_flat)
        if self._sparse:
            return (self.A - BK).tocsr()
        return self.A - BK.toarray()

    def _spectral_radius(self, K_flat):
        Acl = self._closed_loop_matrix(K_flat)
        if self.n <= DENSE_EIG_MAX_N:
            dense = Acl.toarray() if scipy.sparse.issparse(Acl) else Acl
            return float(np.max(np.abs(np.linalg.eigvals(dense))))
        Acl = scipy.sparse.csr_matrix(Acl)
        v0 = np.random.default_rng(0).standard_normal(self.n)     # fixed start: deterministic
        try:
            vals = scipy.sparse.linalg.eigs(Acl, k=1, which="LM", ncv=min(self.n - 1, 20),
                                            tol=ARPACK_TOL, maxiter=max(3000, self.n), v0=v0,
                                            return_eigenvectors=False)
        except scipy.sparse.linalg.ArpackNoConvergence as exc:
            if len(exc.eigenvalues) == 0:
                raise DesignError("the spectral radius of the global closed loop could not be "
                                  "computed: ARPACK did not converge") from None
            warnings.warn("ARPACK did not converge; the spectral radius is the largest Ritz "
                          "value found, an estimate from below", UserWarning, stacklevel=3)
            vals = exc.eigenvalues
        return float(np.max(np.abs(vals)))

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

    def _sigma_dense(self):
        if self._Sigma_kind == "diag":
            return np.diag(self._Sigma)
        if self._Sigma_kind == "sparse":
            return self._Sigma.toarray()
        return self._Sigma.copy()

    def _gamma_blocks(self, covs):
        return scipy.linalg.block_diag(*covs)

    def closed_loop(self):
        """The randomised global closed loop as a ``control.StateSpace`` (dense).

        ``x' = A_cl x + w + B L v``, outputs ``[x; u]`` with ``u = -K x + L v``, where
        ``A_cl = A - B K``, ``K`` = :meth:`global_gain`, ``B`` = :meth:`input_matrix` and
        ``L = blockdiag(chol(Gamma*_i))``. Inputs: ``w[0..n-1]`` (additive process noise, of
        covariance ``Sigma`` in the paper's setting) then ``v[0..sum m_i - 1]`` (standard
        normal controller noise); outputs: ``x[0..n-1]`` then ``u[0..sum m_i - 1]``. The
        attribute ``noise_cov`` (= dense ``Sigma``) lets :func:`fpd_control.simulate` sample
        ``w``; :func:`control.forced_response` with sampled inputs simulates it too.

        Returns
        -------
        control.StateSpace
            With ``dt`` of the constructor; dense, so O(n²) memory.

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
        n, mt = self.n, int(self._in_off[-1])
        Bg = self._input_matrix_sparse().toarray()
        Kg = self._global_gain(self._K_flat).toarray()
        L = self._gamma_blocks([np.linalg.cholesky(G) for G in self.controller_covs_])
        A = self.A.toarray() if self._sparse else self.A
        Acl = A - Bg @ Kg
        Bcl = np.hstack([np.eye(n), Bg @ L])
        C = np.vstack([np.eye(n), -Kg])
        D = np.block([[np.zeros((n, n)), np.zeros((n, mt))], [np.zeros((mt, n)), L]])
        sys = control.StateSpace(
            Acl, Bcl, C, D, self.dt,
            inputs=[f"w[{k}]" for k in range(n)] + [f"v[{k}]" for k in range(mt)],
            outputs=[f"x[{k}]" for k in range(n)] + [f"u[{k}]" for k in range(mt)],
            states=[f"x[{k}]" for k in range(n)], name="distributed_fpd_closed_loop")
        sys.noise_cov = self._sigma_dense()
        return sys

    def spectral_radius(self):
        """Spectral radius of the true global loop ``A_cl = A - sum_i B_i K_i E_i``.

        Computed once, at the end of :meth:`fit`. Dense eigenvalues for
        ``n <= DENSE_EIG_MAX_N`` (2000), else ARPACK
        (``scipy.sparse.linalg.eigs``, largest magnitude, relative tolerance ``ARPACK_TOL`` =
        1e-4, fixed start vector; about 1.5 s at n = 10**5 on a ring, slower for spectra with
        many eigenvalues of nearly the largest magnitude).

        Returns
        -------
        float
            ``max |eig(A_cl)|``; below 1 means the global randomised loop is Schur stable.

        Warns
        -----
        UserWarning
            ARPACK did not converge; the value is the largest Ritz value found.
        """
        self._check_fitted()
        return self._rho          # computed at the end of fit

    def _dense_problem(self, what):
        if self.n > DENSE_KL_MAX_N:
            raise FPDValueError(f"{what} is dense (O(n^3)); n = {self.n} exceeds "
                                f"DENSE_KL_MAX_N = {DENSE_KL_MAX_N}")
        A = self.A.toarray() if self._sparse else self.A
        Gamma = self._gamma_blocks([sub.Gamma for sub in self.subsystems])
        return A, self._input_matrix_sparse().toarray(), self._sigma_dense(), Gamma

    def kl_rate(self, noise_cov=None):
        """Stationary KL rate of the global randomised loop against the global ideal.

        The controller is ``u = -K x + eps`` with ``eps ~ N(0, blockdiag(Gamma*_i))``
        (independent local controllers); the ideal is ``N(0, Sigma) N(0, blockdiag(Gamma_i))``.

        Parameters
        ----------
        noise_cov : (n, n) array_like, optional
            Plant noise covariance; default ``Sigma``.

        Returns
        -------
        float
            :func:`fpd_control.kl_rate` of the global loop (math.md §3); ``inf`` if unstable.

        Raises
        ------
        FPDValueError
            ``n > DENSE_KL_MAX_N`` (3000): the computation is dense.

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
        A, Bg, Sigma, Gamma = self._dense_problem("kl_rate")
        K = self._global_gain(self._K_flat).toarray()
        G = self._gamma_blocks(self.controller_covs_)
        return _kl_rate(A, Bg, K, G, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov)

    def centralised_design(self, *, noise_cov=None, method=None) -> FPDDesign:
        """The centralised FPD design with the same actuators, for comparison.

        ``fpd_design(A, input_matrix(), Sigma, blockdiag(Gamma_i))``, so
        ``dist.kl_rate() / dist.centralised_design().kl_rate`` is ``D_dist / D_central``
        (at least 1: the centralised design is optimal over all linear Gaussian controllers).

        Returns
        -------
        FPDDesign

        Raises
        ------
        FPDValueError
            ``n > DENSE_KL_MAX_N`` (3000).
        """
        A, Bg, Sigma, Gamma = self._dense_problem("centralised_design")
        return fpd_design(A, Bg, Sigma=Sigma, Gamma=Gamma, noise_cov=noise_cov, method=method)

    def __repr__(self):
        fitted = (f", n_iter_={self.n_iter_}, converged_={self.converged_}"
                  if hasattr(self, "gains_") else "")
        return (f"DistributedFPD(n={self.n}, subsystems={self._ns}, halo={self.halo}"
                f"{fitted})")

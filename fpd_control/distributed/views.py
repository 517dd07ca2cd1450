"""Views of a distributed design: per subsystem, and of the global network once fitted.

:class:`LocalViews` gives what a subsystem sees (its window ``W_i``, its local problem
``(A_i, B_i, Q_i, R_i)`` of eqs 26-27, the ideal ``Sigma``, the subsystems themselves);
:class:`GlobalViews` assembles the fitted local designs into global objects: the gain
``K = [K_1 E_1; K_2 E_2; ...]``, the input matrix, the randomised closed loop, its KL rate
against the global ideal, and the centralised design with the same actuators for comparison.
Both are mixins of :class:`fpd_control.DistributedFPD`; the global views are sparse where
``A`` is, and dense ones check their memory first.
"""

import numbers

import control
import numpy as np
import scipy.linalg
import scipy.sparse

from ..design.fpd import METHODS, fpd_design
from ..errors import FPDArgumentError, FPDValueError, SizeLimitError
from ..numerics.kl import network_kl_rate
from ..numerics.node_covariance import NodeCovariance
from ..numerics.validation import as_int, as_matrix, check_memory, check_option, nbytes_of

__all__ = ["LocalViews", "GlobalViews"]

# Dense views and the dense centralised design: memory and time budgets.
_CENTRAL_MAX_N = 1500


class LocalViews:
    """What each subsystem of :class:`~fpd_control.DistributedFPD` sees: available before
    :meth:`~fpd_control.DistributedFPD.fit`.

    A mixin: the class using it provides ``n``, ``_Sigma`` (a ``NodeCovariance``), ``_table``
    (a ``SubsystemTable``), ``_subsystem_objects`` (the ``Subsystem`` objects given, or
    ``None``), ``_problems`` (the ``LocalProblems``), ``_layout`` and, after a fit, the flat
    window models ``_models``.
    """

    @property
    def Sigma(self):
        """(n,) or (n, n) ndarray or scipy.sparse matrix: the ideal state covariance ``Sigma``.

        As given, validated: per-node variances (n,) for a scalar, a 1-D ``Sigma`` or a
        diagonal sparse matrix, else the (n, n) dense array (symmetrised) or sparse matrix.
        """
        C = self._Sigma
        return C.diagonal if C.kind == "diag" else C.matrix()

    def sigma_matrix(self):
        """The ideal state covariance as a dense (n, n) array (O(n^2) memory).

        Returns
        -------
        (n, n) ndarray
            ``Sigma``, the covariance of the ideal state pdf, densified.

        Raises
        ------
        SizeLimitError
            The array would exceed the default memory budget (4 GiB).
        """
        check_memory(nbytes_of((self.n, self.n)), f"DistributedFPD.sigma_matrix() (n = {self.n})")
        return self._Sigma.toarray()

    @property
    def subsystems(self):
        """sequence of Subsystem: the local controllers.

        The :class:`Subsystem` objects given to the constructor; for a design made by
        :meth:`from_partition`, a sequence that builds each one on request.
        """
        if self._subsystem_objects is not None:
            return self._subsystem_objects
        return _SubsystemSequence(self._table)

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
        """Window ``W_i`` of subsystem ``i``: its own nodes, then its external nodes.

        Available before :meth:`fit`.

        Parameters
        ----------
        i : int
            Subsystem index, ``0 .. len(subsystems) - 1``.

        Returns
        -------
        (s_i,) ndarray of int
            The own nodes in the order given, then the external nodes sorted (a copy).

        Raises
        ------
        FPDArgumentError
            ``i`` is not a subsystem index.
        """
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
        flat = getattr(self, "_models", self._layout.open_loop)
        A_i, B_i, Q_i, R_i = self._problems.problem(i, flat)  # eqs (26)-(27)
        model = as_matrix(A_i if model is None else model, "model", A_i.shape)
        return model.copy(), B_i.copy(), Q_i.copy(), R_i.copy()


class GlobalViews:
    """The global objects of a fitted :class:`~fpd_control.DistributedFPD`.

    A mixin: the class using it provides ``A`` (dense or CSR), ``_sparse``, ``n``, ``dt``,
    ``_Sigma``, ``_table``, ``_layout``, ``stable_`` and the flat gains ``_K_flat`` and
    controller covariances ``_G_flat`` of a fit.
    """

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
            ``B = [B_1 | B_2 | ...]`` of ``x' = A x + B u + eta``, ``B_i`` on the rows of the
            own nodes of subsystem ``i`` and zero elsewhere.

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
            (rings, lattices, geometric graphs) take seconds (rings) to about the time of the
            fit (fitted 2-D lattices, geometric graphs) at 10**5 nodes; on small-world
            and scale-free graphs the stationary covariance is dense and the time grows as
            ``n^2`` (about a minute at 10**4 nodes).

        Returns
        -------
        float
            The KL rate; ``inf`` if the global loop is neither proved nor estimated stable
            (``certificate_.verdict == 'not stable'``). A loop estimated stable but not proved
            is evaluated: the series' own convergence test refuses one that is not stable.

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
        if not self.certificate_.stable:  # neither proved nor estimated stable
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
            The dense design for ``n <= max_n``; above, the exact design of a spatially
            invariant network by :class:`~fpd_control.CirculantDesign`.

        Raises
        ------
        FPDArgumentError
            Unknown ``method`` or ``max_n`` not an integer.
        FPDValueError
            ``max_n`` below 1.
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

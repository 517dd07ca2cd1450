"""The true global KL rate of a structured controller, its gradient and the best covariances.

A distributed design applies ``u = -K x + eps`` with ``K`` zero outside the windows (the gain
entries of :attr:`~fpd_control.distributed.layout.WindowLayout.gain_rows` /
``gain_columns``, flattened as ``theta``) and independent local noises
``eps_i ~ N(0, G_i)``. With ``A_cl = A - B K`` Schur stable, ``X_K`` the solution of the
Stein equation and ``P_x`` the stationary state covariance,

    X_K = A_cl' X_K A_cl + Sigma^-1 + K' Gamma^-1 K                      (cost to go)
    H_K = Gamma^-1 + B' X_K B
    P_x = A_cl P_x A_cl' + B G B' + Sigma_n                               (state covariance)

the stationary KL rate (the mathematics page of the docs, with ``tr(Q P_x) = tr(X_K W)``) is

    D(K, G) = c + 1/2 tr(X_K Sigma_n) + 1/2 sum_i [tr((H_K)_ii G_i) - ln|G_i|],
    c = 1/2 [-n + ln|Sigma| - ln|Sigma_n| - m + ln|Gamma|].

For fixed ``K`` it is minimised over block-diagonal ``G`` by ``G_i = inv((H_K)_ii)``, where
``D = c + 1/2 tr(X_K Sigma_n) + 1/2 sum_i (m_i + ln|(H_K)_ii|)``; the gradient in ``K`` at
fixed ``G`` (which, by the envelope theorem, is also the gradient of the minimum over ``G``)
is

    dD/dK = (H_K K - B' X_K A) P_x = (Gamma^-1 K - B' X_K A_cl) P_x,

of which the window entries are the gradient in ``theta``. :class:`DenseObjective`
evaluates all this with dense Stein solves (n up to a few thousand);
:class:`~fpd_control.distributed.sparse_objective.SparseObjective` with sparse ones.

A discount ``gamma >= 1`` replaces ``A`` by ``A / gamma``: a gain ``K`` of the discounted
problem is the gain ``gamma K`` of the true one, with the loop ``A - B gamma K =
gamma (A / gamma - B K)``, stable in the discounted problem whenever
``rho(A - B gamma K) < gamma``, which the structured fallback's continuation uses.
"""

import dataclasses
import typing

import numpy as np
import scipy.sparse

from ..errors import FPDValueError
from ..numerics.kl import stationary_covariance
from ..numerics.linalg import symmetrize
from ..numerics.riccati import is_schur_stable

__all__ = [
    "StructuredProblem",
    "Evaluation",
    "DenseObjective",
    "BlockIndex",
    "WindowPreconditioner",
]


class BlockIndex(typing.NamedTuple):
    """Where the entries of the per-subsystem (m_i, m_i) blocks sit, flat (the order of
    ``SubsystemTable.Gamma_flat``): global row and column in the stacked input vector, and
    the groups of subsystems with equally many inputs (for stacked inverses)."""

    rows: np.ndarray
    cols: np.ndarray
    ptr: np.ndarray  # Gamma_ptr
    inputs: np.ndarray  # m_i
    groups: tuple  # (m, subsystem indices) per distinct m

    @classmethod
    def build(cls, table, input_ptr):
        """The index of ``table``'s blocks with global input offsets ``input_ptr``."""
        m = table.inputs
        sub = np.repeat(np.arange(table.count), m * m)
        t = np.arange(int(table.Gamma_ptr[-1])) - table.Gamma_ptr[sub]
        off = input_ptr[sub]
        groups = tuple((int(k), np.flatnonzero(m == k)) for k in np.unique(m))
        return cls(off + t // m[sub], off + t % m[sub], table.Gamma_ptr, m, groups)

    @classmethod
    def of_sizes(cls, sizes, ptr):
        """Blocks of the given sizes at the offsets ``ptr`` (no global positions)."""
        groups = tuple((int(k), np.flatnonzero(sizes == k)) for k in np.unique(sizes))
        return cls(None, None, ptr, sizes, groups)

    def stacks(self, flat):
        """``[(m, (count, m, m) stack, flat positions)]`` of the blocks of ``flat``."""
        out = []
        for k, subs in self.groups:
            pos = self.ptr[subs][:, None] + np.arange(k * k)[None, :]
            out.append((k, flat[pos].reshape(-1, k, k), pos))
        return out

    def inverse_and_logdet(self, flat):
        """The flat blocks' inverses and the sum of their log-determinants (SPD blocks);
        ``None`` when a block is not positive definite."""
        inv = np.empty_like(flat)
        total = 0.0
        for _, S, pos in self.stacks(flat):
            try:
                L = np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                return None
            total += 2.0 * float(np.sum(np.log(np.diagonal(L, axis1=1, axis2=2))))
            inv[pos.ravel()] = np.linalg.inv(S).ravel()
        return symmetrize_blocks(self, inv), total


def symmetrize_blocks(index, flat):
    """The flat blocks made exactly symmetric."""
    out = flat.copy()
    for _, S, pos in index.stacks(flat):
        out[pos.ravel()] = (0.5 * (S + np.swapaxes(S, 1, 2))).ravel()
    return out


class WindowPreconditioner(typing.NamedTuple):
    """The per-window Newton scaling of a gradient: ``dK_i = inv(H_ii) g_i inv(P_x[W_i, W_i])``.

    Near the optimum the Hessian of ``D`` in the gain ``K_i`` of window ``W_i`` is about
    ``H_ii ⊗ P_x[W_i, W_i]`` (the first term of the LQ Hessian), so this scaling makes the
    problem well conditioned in every window; it is L-BFGS's initial inverse Hessian.
    ``H_inv`` and ``P_inv`` are the inverses, flat (per subsystem, row-major).
    """

    H_inv: np.ndarray
    P_inv: np.ndarray
    groups: tuple  # ((m, s), subsystems, gain positions, H positions, P positions)

    @classmethod
    def build(cls, layout, blocks, H_flat, P_flat):
        """From the flat blocks ``H_flat`` (``blocks``' order) and the window blocks of
        ``P_x`` ``P_flat`` (``layout.model_ptr`` order); ``None`` if one is not SPD."""
        H = blocks.inverse_and_logdet(H_flat)
        windows = BlockIndex.of_sizes(layout.size, layout.model_ptr)
        P = windows.inverse_and_logdet(P_flat)
        if H is None or P is None:
            return None
        m, s = layout.inputs, layout.size
        groups = []
        for key in sorted(set(zip(m.tolist(), s.tolist(), strict=True))):
            subs = np.flatnonzero((m == key[0]) & (s == key[1]))
            groups.append(
                (
                    key,
                    layout.gain_ptr[subs][:, None] + np.arange(key[0] * key[1]),
                    blocks.ptr[subs][:, None] + np.arange(key[0] ** 2),
                    layout.model_ptr[subs][:, None] + np.arange(key[1] ** 2),
                )
            )
        return cls(H[0], P[0], tuple(groups))

    def __call__(self, g):
        """``inv(H_ii) g_i inv(P_x[W_i, W_i])`` for every window, flat."""
        out = np.empty_like(g)
        for (m, s), gpos, hpos, ppos in self.groups:
            G = g[gpos].reshape(-1, m, s)
            out[gpos] = (
                self.H_inv[hpos].reshape(-1, m, m) @ G @ self.P_inv[ppos].reshape(-1, s, s)
            ).reshape(gpos.shape)
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class StructuredProblem:
    """The data of the structured design of a :class:`~fpd_control.DistributedFPD`.

    Attributes
    ----------
    A : (n, n) ndarray or scipy.sparse.csr_matrix
        The network (divided by ``discount``).
    B : (n, m) scipy.sparse.csr_matrix
        The global input matrix.
    gain_rows, gain_cols : ndarray of int
        Global position of every entry of ``theta`` in ``K`` (m, n).
    blocks : BlockIndex
        The per-subsystem blocks of ``G``, ``Gamma``.
    Gamma_flat, Gamma_inv_flat : ndarray
        ``Gamma_i`` and their inverses, flat.
    Sigma, noise : NodeCovariance
        Ideal state covariance and plant noise covariance.
    layout : WindowLayout
        The windows (for the window blocks of the preconditioner).
    constant : float
        ``c = 1/2 [-n + ln|Sigma| - ln|Sigma_n| - m + ln|Gamma|]``.
    discount : float
        ``gamma >= 1``.
    """

    A: object
    B: scipy.sparse.csr_matrix
    gain_rows: np.ndarray
    gain_cols: np.ndarray
    blocks: BlockIndex
    Gamma_flat: np.ndarray
    Gamma_inv_flat: np.ndarray
    Sigma: object
    noise: object
    layout: object
    constant: float
    discount: float = 1.0

    @property
    def n(self):
        """Number of nodes."""
        return self.A.shape[0]

    @property
    def m(self):
        """Number of inputs (all subsystems)."""
        return self.B.shape[1]

    @classmethod
    def of(cls, dist, noise=None, discount=1.0):
        """The problem of the distributed design ``dist`` (with plant noise ``noise``, a
        ``NodeCovariance``, default ``Sigma``), discounted by ``discount``."""
        L, t = dist._layout, dist._table
        Sigma = dist._Sigma
        noise = Sigma if noise is None else noise
        blocks = BlockIndex.build(t, L.input_ptr)
        logdet_Gamma = -BlockIndex.inverse_and_logdet(blocks, t.Gamma_inv_flat)[1]
        m = int(L.input_ptr[-1])
        # c = 1/2 [-n + ln|Sigma| - ln|Sigma_n| - m + ln|Gamma|]
        const = 0.5 * (-dist.n + Sigma.logdet() - noise.logdet() - m + logdet_Gamma)
        A = dist.A / discount
        B = dist._input_matrix_sparse().tocsr()
        return cls(
            A=A,
            B=B,
            gain_rows=L.gain_rows,
            gain_cols=L.gain_columns,
            blocks=blocks,
            Gamma_flat=t.Gamma_flat,
            Gamma_inv_flat=t.Gamma_inv_flat,
            Sigma=Sigma,
            noise=noise,
            layout=L,
            constant=float(const),
            discount=float(discount),
        )

    def with_discount(self, discount):
        """The same problem with another discount."""
        return dataclasses.replace(
            self, A=self.A * (self.discount / discount), discount=float(discount)
        )

    def gain(self, theta):
        """The global gain ``K`` (m, n), sparse."""
        return scipy.sparse.csr_matrix(
            (theta, (self.gain_rows, self.gain_cols)), shape=(self.m, self.n)
        )

    def block_values(self, M):
        """The flat per-subsystem blocks of the (m, m) matrix ``M`` (dense or sparse)."""
        if scipy.sparse.issparse(M):
            return np.asarray(M.tocsr()[self.blocks.rows, self.blocks.cols]).ravel()
        return M[self.blocks.rows, self.blocks.cols]

    def window_values(self, M):
        """The flat window blocks ``M[W_i, W_i]`` of the (n, n) matrix ``M`` (dense or
        sparse), in the order of ``layout.model_ptr``."""
        L = self.layout
        s = L.size
        sub = np.repeat(np.arange(L.count), s * s)
        t = np.arange(int(L.model_ptr[-1])) - L.model_ptr[sub]
        rows = L.window_nodes[L.window_ptr[sub] + t // s[sub]]
        cols = L.window_nodes[L.window_ptr[sub] + t % s[sub]]
        if scipy.sparse.issparse(M):
            return np.asarray(M.tocsr()[rows, cols]).ravel()
        return M[rows, cols]

    def block_matrix(self, flat):
        """The sparse block-diagonal (m, m) matrix of flat blocks."""
        return scipy.sparse.csr_matrix(
            (flat, (self.blocks.rows, self.blocks.cols)), shape=(self.m, self.m)
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Evaluation:
    """The KL rate of one structured controller, and what its improvement needs.

    Attributes
    ----------
    theta : ndarray
        The gain entries.
    kl : float
        ``D(K, G)`` at the covariances ``G_flat`` (``inf`` for a loop not proved stable).
    error : float
        A bound on ``|kl - D|`` from the solves (0 for dense solves: exact up to rounding).
    G_flat : ndarray or None
        The controller covariances: ``inv((H_K)_ii)`` unless fixed by the caller.
    gradient : ndarray or None
        ``dD/dtheta`` at ``G_flat``.
    precondition : WindowPreconditioner or None
        The per-window Newton scaling at this point.
    radius : float
        Spectral radius of ``A_cl`` (of the discounted loop), or its proved upper bound.
    proved : bool
        Whether stability is proved.
    note : str
        Why the loop was not evaluated, if it was not.
    state : object
        Backend data reused by the next evaluation (warm starts).
    """

    theta: np.ndarray
    kl: float
    error: float = 0.0
    G_flat: np.ndarray | None = None
    gradient: np.ndarray | None = None
    precondition: object = None
    radius: float = np.nan
    proved: bool = False
    note: str = ""
    state: object = None

    @property
    def ok(self):
        """Whether the loop is proved stable and its KL rate finite."""
        return bool(self.proved and np.isfinite(self.kl))


def _unstable(theta, radius, note):
    return Evaluation(theta=theta, kl=np.inf, radius=float(radius), note=note)


class DenseObjective:
    """``D``, the optimal covariances and the gradient by dense Stein solves (O(n^3)).

    Stability by dense eigenvalues (the margin of
    :data:`~fpd_control.numerics.riccati.STABILITY_MARGIN`); ``X_K`` and ``P_x`` by
    :func:`fpd_control.numerics.kl.stationary_covariance` (Smith's doubling).
    """

    name = "dense"

    def __init__(self, problem):
        self.problem = problem
        p = problem
        self.A = p.A.toarray() if scipy.sparse.issparse(p.A) else np.asarray(p.A)
        self.B = p.B.toarray()
        self.Sigma_inv = p.Sigma.inverse()
        self.Sigma_inv = (
            self.Sigma_inv.toarray() if scipy.sparse.issparse(self.Sigma_inv) else self.Sigma_inv
        )
        self.noise = p.noise.toarray()
        self.Gamma_inv = p.block_matrix(p.Gamma_inv_flat).toarray()

    def with_problem(self, problem):
        """The same objective for another (e.g. discounted) problem."""
        return type(self)(problem)

    def certify(self, ev):
        """``ev``: dense evaluations are proved stable by their eigenvalues already."""
        return ev

    def evaluate(self, theta, G_flat=None, *, gradient=True, previous=None):
        """Evaluate at the gain entries ``theta``; ``G_flat`` fixes the covariances (default:
        the optimal ones). ``previous`` is ignored (no warm start)."""
        p = self.problem
        K = np.zeros((p.m, p.n))
        K[p.gain_rows, p.gain_cols] = theta
        Acl = self.A - self.B @ K
        stable, rho = is_schur_stable(Acl)
        if not stable:
            return _unstable(theta, rho, f"spectral radius {rho:.6g}")
        Qt = symmetrize(self.Sigma_inv + K.T @ self.Gamma_inv @ K)
        try:
            X = stationary_covariance(Acl.T, Qt)  # X = A_cl' X A_cl + Sigma^-1 + K' Gamma^-1 K
        except FPDValueError as exc:  # too close to instability for double precision
            return _unstable(theta, rho, f"the cost to go is not accurate: {exc}")
        if not np.all(np.isfinite(X)):
            return _unstable(theta, rho, "the cost to go overflows")
        H_flat = p.Gamma_inv_flat + p.block_values(self.B.T @ X @ self.B)  # (H_K)_ii
        return self._finish(theta, K, Acl, X, H_flat, G_flat, gradient, rho)

    def _finish(self, theta, K, Acl, X, H_flat, G_flat, gradient, rho):
        """``D``, ``G`` and the gradient from the cost to go ``X``."""
        p = self.problem
        if G_flat is None:
            inv = p.blocks.inverse_and_logdet(H_flat)
            if inv is None:
                return _unstable(theta, rho, "a block of H_K is not positive definite")
            G_flat, logdet_H = inv
            logdet_G = -logdet_H
        else:
            logdet_G = p.blocks.inverse_and_logdet(G_flat)[1]
        # D = c + 1/2 tr(X Sigma_n) + 1/2 sum_i [tr(H_ii G_i) - ln|G_i|]
        kl = p.constant + 0.5 * float(np.sum(X * self.noise))
        kl += 0.5 * (float(np.dot(H_flat, G_flat)) - logdet_G)
        grad = precondition = None
        if gradient:
            G = p.block_matrix(G_flat).toarray()
            W = symmetrize(self.B @ G @ self.B.T + self.noise)
            try:
                Px = stationary_covariance(Acl, W)  # P_x = A_cl P_x A_cl' + B G B' + Sigma_n
            except FPDValueError as exc:
                return _unstable(theta, rho, f"the state covariance is not accurate: {exc}")
            # dD/dK = (Gamma^-1 K - B' X A_cl) P_x, at the window entries
            M = self.Gamma_inv @ K - (self.B.T @ X) @ Acl
            grad = np.einsum("ij,ji->i", M[p.gain_rows], Px[:, p.gain_cols])
            precondition = WindowPreconditioner.build(
                p.layout, p.blocks, H_flat, p.window_values(Px)
            )
        return Evaluation(
            theta=theta,
            kl=float(kl),
            G_flat=G_flat,
            gradient=grad,
            precondition=precondition,
            radius=rho,
            proved=True,
        )

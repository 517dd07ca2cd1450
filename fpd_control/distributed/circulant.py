"""The exact centralised FPD design of a spatially invariant network, at any size.

A network of ``N`` identical blocks of ``b`` nodes on a ring (the homogeneous coupled map
lattice in blocks, for one) has a block-circulant ``A``: the coupling of block ``i`` to block
``j`` depends only on ``(j - i) mod N``. With identical actuators ``B`` (b, m) and ideals per
block, the discrete Fourier transform over the blocks decouples the centralised design into
``N`` independent ``b``-state DAREs, one per spatial frequency (Bamieh, Paganini and Dahleh
2002), solved here in one complex stack: O(N b^3) work instead of O((N b)^3).
"""

import dataclasses
import typing

import numpy as np
import scipy.sparse

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.riccati import solve_riccati_batched
from ..numerics.validation import (
    as_int,
    as_matrix,
    as_node_covariance,
    as_real_array,
    as_sparse_matrix,
    check_option,
    spd_inverse,
)

__all__ = ["circulant_design", "CirculantDesign", "circulant_structure"]


class _Couplings(typing.NamedTuple):
    """The nonzero entries ``A[row, col] = value`` of a network of ``N`` blocks of ``b``
    nodes, sorted by ``key``: the offset ``(j - i) mod N`` of the blocks they couple and their
    positions ``p``, ``q`` in the blocks. ``start`` and ``count`` say where each distinct key
    (``keys``) begins and how many blocks have it."""

    row: np.ndarray
    col: np.ndarray
    value: np.ndarray
    key: np.ndarray
    keys: np.ndarray
    start: np.ndarray
    count: np.ndarray


def _couplings(A, b):
    """The :class:`_Couplings` of ``A`` (dense or sparse, ``n`` a multiple of ``b``)."""
    N = A.shape[0] // b
    coo = scipy.sparse.coo_matrix(A)
    keep = coo.data != 0
    r, c, v = coo.row[keep], coo.col[keep], coo.data[keep]
    key = (((c // b - r // b) % N) * b + r % b) * b + c % b
    order = np.argsort(key, kind="stable")
    r, c, v, key = r[order], c[order], v[order], key[order]
    keys, start, count = np.unique(key, return_index=True, return_counts=True)
    return _Couplings(r, c, v, key, keys, start, count)


def _circulant_kernel(A, b):
    """``a (N, b, b)`` with ``A[i b + p, j b + q] = a[(j - i) mod N, p, q]``, or ``None`` if
    ``A`` is not block circulant with blocks of ``b``."""
    n = A.shape[0]
    if n % b:
        return None
    N = n // b
    cp = _couplings(A, b)
    if np.any(cp.count != N):
        return None
    first = cp.value[cp.start]
    if np.any(cp.value != np.repeat(first, cp.count)):
        return None
    kernel = np.zeros(N * b * b)
    kernel[cp.keys] = first
    return kernel.reshape(N, b, b)


def _circulant_mismatch(A, b):
    """Two entries of ``A`` that a block-circulant ``A`` would have equal, as a phrase: the
    first coupling whose value differs from that of the first block with the same offset,
    else the first coupling some block lacks."""
    N = A.shape[0] // b
    cp = _couplings(A, b)
    first = np.repeat(cp.start, cp.count)
    differs = np.flatnonzero(cp.value != cp.value[first])
    if differs.size:
        k = differs[0]
        j = first[k]
        return (
            f"A[{cp.row[j]}, {cp.col[j]}] = {cp.value[j]:.6g} but "
            f"A[{cp.row[k]}, {cp.col[k]}] = {cp.value[k]:.6g}"
        )
    k = int(np.flatnonzero(cp.count != N)[0])
    j = cp.start[k]
    blocks = cp.row[j : j + cp.count[k]] // b
    i = int(np.setdiff1d(np.arange(N), blocks)[0])  # a block without this coupling
    offset = (cp.col[j] // b - cp.row[j] // b) % N
    row, col = i * b + cp.row[j] % b, ((i + offset) % N) * b + cp.col[j] % b
    return f"A[{cp.row[j]}, {cp.col[j]}] = {cp.value[j]:.6g} but A[{row}, {col}] = 0"


def circulant_structure(dist):
    """``(block size, kernel, B, Gamma, Sigma variances per block position)`` of a
    :class:`~fpd_control.DistributedFPD` whose centralised design is spatially invariant,
    else ``None``: every node is owned once, by blocks ``[i b, ..., i b + b - 1]`` in order,
    with identical ``B_i`` and ``Gamma_i``, per-node ideal variances periodic in the block
    and a block-circulant ``A``."""
    t = dist._table
    n_own = t.n_own
    b = int(n_own[0])
    if (
        np.any(n_own != b)
        or t.own_nodes.size != dist.n
        or np.any(t.own_nodes != np.arange(dist.n))
        or dist._Sigma.kind != "diag"
    ):
        return None
    m = int(t.inputs[0])
    if np.any(t.inputs != m):
        return None
    Bb = t.B_flat.reshape(-1, b * m)
    Gb = t.Gamma_flat.reshape(-1, m * m)
    var = dist._Sigma.diagonal.reshape(-1, b)
    if np.any(Bb != Bb[0]) or np.any(Gb != Gb[0]) or np.any(var != var[0]):
        return None
    kernel = _circulant_kernel(dist.A, b)
    if kernel is None:
        return None
    return b, kernel, Bb[0].reshape(b, m), Gb[0].reshape(m, m), var[0]


@dataclasses.dataclass(frozen=True, eq=False)
class CirculantDesign:
    """The centralised FPD design of a spatially invariant network (:func:`circulant_design`).

    Attributes
    ----------
    block : int
        Nodes per block ``b``; the network has ``N`` blocks, ``n = N b`` nodes.
    kernel : (N, m, b) ndarray
        The block-circulant mean gain: ``K[i, block j] = kernel[(j - i) mod N]``, with
        ``u_i = -sum_j K[i, block j] x_j`` the input of block ``i``.
    riccati : (N, b, b) complex ndarray
        The Riccati solutions per spatial frequency ``P_k`` (Hermitian).
    E : (N b,) complex ndarray
        Closed-loop eigenvalues (those of every frequency's ``A_k - B K_k``).
    controller_cov : (m, m) ndarray
        Covariance of one block's input under the centralised optimal controller: the
        diagonal block of the (block-circulant) optimal controller covariance (see Notes).
    kl_rate : float
        Stationary KL rate of the centralised optimum (the D_central of the distributed
        design's ratio).

    Notes
    -----
    The optimal controller covariance of the centralised design is
    ``inv(I ⊗ inv(Gamma) + B_g' S B_g)``, block circulant; ``controller_cov`` is its
    diagonal block (the covariance of one block's input), for reference.
    """

    block: int
    kernel: np.ndarray
    riccati: np.ndarray
    E: np.ndarray
    controller_cov: np.ndarray
    kl_rate: float

    @property
    def nstates(self):
        """Number of nodes ``n = N b``."""
        return self.kernel.shape[0] * self.block

    @property
    def spectral_radius(self):
        """``max |E|``."""
        return float(np.max(np.abs(self.E)))

    def global_gain(self):
        """The dense (N m, N b) global gain (for small networks: O(n^2) memory).

        Returns
        -------
        (N m, N b) ndarray
            The mean gain ``K`` of the whole network, ``E[u | x] = -K x``, inputs and
            states in block order: the ``(m, b)`` block of block ``i``'s inputs and block
            ``j``'s states is ``kernel[(j - i) mod N]``. It equals the gain of
            :func:`~fpd_control.fpd_design` for the whole network with the same actuators.
        """
        N, m, b = self.kernel.shape
        idx = (np.arange(N)[None, :] - np.arange(N)[:, None]) % N
        return self.kernel[idx].transpose(0, 2, 1, 3).reshape(N * m, N * b)

    @classmethod
    def from_distributed(cls, dist, structure, *, noise_cov=None, method=None):
        """The exact centralised design of a spatially invariant distributed design problem.

        :meth:`fpd_control.DistributedFPD.centralised_design` calls it above its dense size
        limit; the result is what :func:`circulant_design` returns for the same ring.

        Parameters
        ----------
        dist : DistributedFPD
            The distributed design problem (its plant ``A``, ideal ``Sigma`` and subsystems;
            it need not be fitted).
        structure : tuple
            What :func:`circulant_structure` returns for ``dist`` (not ``None``):
            ``(b, a, B, Gamma, variances)``, the block size, the ``(N, b, b)`` kernel of the
            block-circulant ``A``, the ``(b, m)`` actuators and the ``(m, m)`` ideal
            controller covariance of every block, and the ``(b,)`` ideal state variances of
            the nodes of a block.
        noise_cov : float, (n,) array_like or diagonal scipy.sparse matrix, optional
            Plant noise variances per node, for the KL rate; they must repeat block by block.
            Default: the ideal variances ``Sigma``, as in the paper.
        method : {None, 'slycot', 'scipy'}, optional
            Solver of the fallback of the stacked DAREs (:func:`control.dare`).

        Returns
        -------
        CirculantDesign
            The centralised FPD optimum with the actuators and ideals of ``dist``: one
            ``b``-state DARE per spatial frequency.

        Raises
        ------
        FPDArgumentError, FPDDimensionError, FPDValueError
            ``noise_cov`` not real numbers, not one or ``n`` variances, not positive and
            finite, with off-diagonal entries (a dense matrix counts as such), or not
            periodic in the block.
        """
        b, kernel, B, Gamma, var = structure
        noise = None
        if noise_cov is not None:
            kind, vals = as_node_covariance(
                noise_cov, "noise_cov", dist.n, spd=True, keep_sparse=False
            )
            noise = _periodic_variances(kind, vals, b)
        return _design(kernel, B, var, Gamma, noise, method)


def _design(kernel, B, var, Gamma, noise_var, method):
    N, b, _ = kernel.shape
    m = B.shape[1]
    # Fourier transform over the blocks: A_k = sum_d a_d exp(2 pi i d k / N)
    Ahat = np.fft.ifft(kernel, axis=0) * N  # A_k = sum_d a_d exp(+2 pi i d k / N)
    Bst = np.broadcast_to(B.astype(complex), (N, b, m))
    Sigma_inv = np.diag(1.0 / var)
    Gamma_inv = spd_inverse(Gamma, "Gamma", m)[1]
    Q = np.broadcast_to(Sigma_inv.astype(complex), (N, b, b))
    R = np.broadcast_to(Gamma_inv.astype(complex), (N, m, m))
    Khat, P, E = solve_riccati_batched(
        Ahat, Bst, Q, R, method=method, names=[f"spatial frequency {k}" for k in range(N)]
    )
    # kernel of the gain: K[i, block j] = k[(j - i) mod N], k_d = (1/N) sum_k Khat_k w^{-dk}
    gain_kernel = np.fft.fft(Khat, axis=0).real / N
    # KL rate (math of fpd_design, frequency by frequency): the constant part, tr(M Sn), and
    # ln|I + Gamma B'P B| summed over the frequencies
    noise = var if noise_var is None else noise_var
    n_total = N * b
    const = 0.5 * (
        N * np.sum(noise / var) - n_total + N * np.sum(np.log(var)) - N * np.sum(np.log(noise))
    )
    M = P - Sigma_inv  # M_k = P_k - Sigma^-1
    trace = float(np.real(np.einsum("kpp,p->", M, noise)))
    H = np.eye(m) + Gamma @ (np.conj(np.swapaxes(Bst, 1, 2)) @ P @ Bst)
    logdet = float(np.sum(np.log(np.abs(np.linalg.det(H)))))
    kl = const + 0.5 * trace + 0.5 * logdet
    # one block's controller covariance: the diagonal block of the inverse of the
    # block-circulant precision, (1/N) sum_k inv(Gamma^-1 + B' P_k B)
    Hk = R + np.conj(np.swapaxes(Bst, 1, 2)) @ P @ Bst
    cov = np.real(np.linalg.inv(Hk).mean(axis=0))
    return CirculantDesign(
        block=b,
        kernel=gain_kernel,
        riccati=P,
        E=E.reshape(-1),
        controller_cov=(cov + cov.T) / 2,
        kl_rate=float(kl),
    )


def _periodic_variances(kind, vals, b):
    """The ``b`` variances of one block of a noise covariance that must repeat them block by
    block (``kind`` and ``vals`` as :func:`~fpd_control.numerics.validation.as_node_covariance`
    returns them)."""
    expected = (
        "noise_cov must be per-node variances periodic in the block (of "
        f"{b} nodes) for the spatially invariant design"
    )
    if kind != "diag":
        raise FPDValueError(f"{expected}, got a covariance with off-diagonal entries")
    off = np.flatnonzero(vals != np.tile(vals[:b], vals.size // b))
    if off.size:
        j = int(off[0])
        raise FPDValueError(
            f"{expected}, got noise_cov[{j}] = {vals[j]:.6g} but noise_cov[{j % b}] = "
            f"{vals[j % b]:.6g}"
        )
    return vals[:b]


def circulant_design(A, block, B, Sigma, Gamma, *, noise_cov=None, method=None):
    """Centralised FPD of a spatially invariant network: one small DARE per spatial frequency.

    Parameters
    ----------
    A : (n, n) array_like or scipy.sparse matrix
        Block circulant with blocks of ``block`` nodes: ``A[i b + p, j b + q]`` depends only
        on ``(j - i) mod N``, ``p``, ``q`` (``N = n / b`` blocks on a ring).
    block : int
        Nodes per block ``b``.
    B : (b, m) array_like
        Actuators of every block (its inputs enter only its own nodes).
    Sigma : float or (b,) array_like
        Ideal state variance of every node, or per position in the block.
    Gamma : float or (m, m) array_like
        Ideal controller covariance of every block.
    noise_cov : float or (b,) array_like, optional
        Plant noise variances (default ``Sigma``), for the KL rate.
    method : {None, 'slycot', 'scipy'}
        Solver of the fallback of the stacked DAREs.

    Returns
    -------
    CirculantDesign
        The centralised optimum of the whole network: the kernel of its block-circulant mean
        gain (:meth:`CirculantDesign.global_gain` gives the dense gain), the Riccati
        solution of every spatial frequency, the closed-loop eigenvalues and the KL rate,
        equal to those of :func:`~fpd_control.fpd_design` for the ``n``-state network.

    Raises
    ------
    FPDArgumentError
        ``Sigma``, ``noise_cov`` not real numbers (``None``, strings, booleans).
    FPDDimensionError
        ``A`` not square, ``n`` not a multiple of ``b``, ``B`` or ``Sigma`` of the wrong shape.
    FPDValueError
        Complex, NaN or Inf entries (in ``A``, dense or sparse, and every other argument);
        ``A`` not block circulant (the message names two entries that should be equal);
        variances not positive, covariances not SPD.
    NotStabilizableError
        A spatial frequency is not stabilisable (named in the message).

    Notes
    -----
    With the unitary block DFT ``x_hat_k = N^-1/2 sum_i exp(-2 pi i k i' / N) x_i``, the
    block-circulant ``A`` becomes block diagonal with ``A_k = sum_d a_d exp(2 pi i d k / N)``,
    while ``B``, ``Sigma`` and ``Gamma`` (identical per block) stay as they are. The DARE of
    the whole network therefore splits into the Hermitian DAREs of ``(A_k, B, inv(Sigma),
    inv(Gamma))``, and the KL rate of the optimum (:func:`fpd_control.fpd_design`) into a sum
    over frequencies, since traces and determinants are invariant under the transform.

    References
    ----------
    B. Bamieh, F. Paganini and M. A. Dahleh, "Distributed control of spatially invariant
    systems", IEEE Trans. Automat. Control 47 (2002) 1091-1107.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(40, a=3.9, eps=0.33)          # the chaotic ring: 20 blocks of 2
    >>> c = fpd.circulant_design(A, 2, np.ones((2, 1)), 1e-3, 0.1)
    >>> B = np.kron(np.eye(20), np.ones((2, 1)))
    >>> d = fpd.fpd_design(A, B, Sigma=1e-3 * np.eye(40), Gamma=0.1 * np.eye(20))
    >>> bool(np.isclose(c.kl_rate, d.kl_rate, rtol=1e-10)
    ...      and np.allclose(c.global_gain(), d.K, rtol=1e-8, atol=1e-10))
    True
    """
    check_option(method, "method", (None, "slycot", "scipy"))
    b = as_int(block, "block", minimum=1, expected="a positive integer (nodes per block)")
    A = as_sparse_matrix(A, "A") if scipy.sparse.issparse(A) else as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise FPDDimensionError(f"A must be square, got {A.shape}")
    if A.shape[0] % b:
        raise FPDDimensionError(
            f"A must have a multiple of block = {b} nodes (N blocks of {b}), got "
            f"{A.shape[0]} nodes, not a multiple of block = {b}"
        )
    B = as_matrix(B, "B", (b, None))
    m = B.shape[1]
    var = _block_variances(Sigma, "Sigma", b)
    noise = None if noise_cov is None else _block_variances(noise_cov, "noise_cov", b)
    Gamma = spd_inverse(Gamma, "Gamma", m)[0]
    kernel = _circulant_kernel(A, b)
    if kernel is None:
        raise FPDValueError(
            f"A is not block circulant with blocks of {b} nodes: the coupling "
            "of block i to block j must depend only on (j - i) mod N, got "
            f"{_circulant_mismatch(A, b)} (the same coupling of other blocks)"
        )
    return _design(kernel, B, var, Gamma, noise, method)


def _block_variances(v, name, b):
    """A variance of every node, or ``(b,)`` variances per position in the block: real,
    positive and finite."""
    expected = f"a variance or ({b},) variances per position in the block"
    arr = as_real_array(v, name, expected)
    if np.asarray(v).dtype.kind == "b":  # readable: as_real_array read it
        raise FPDArgumentError(f"{name} must be {expected}, got booleans ({v!r:.60})")
    if arr.ndim == 0:
        arr = np.full(b, float(arr))
    if arr.shape != (b,):
        raise FPDDimensionError(f"{name} must be {expected}, got shape {arr.shape}")
    bad = np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))
    if bad.size:
        k = int(bad[0])
        raise FPDValueError(
            f"{name} must be positive finite variances, got {arr[k]:.6g} at position {k} "
            "in the block"
        )
    return arr

"""Hypothesis strategies shared by the test suite.

Matrices are built from seeds (``st.integers``) fed to ``numpy.random.default_rng`` so that
shrinking stays cheap and every example is reproducible from its printed seed.
"""

import numpy as np
import scipy.linalg
from hypothesis import strategies as st

__all__ = [
    "spd_matrices",
    "schur_stable_matrices",
    "stabilizable_pairs",
    "design_problems",
    "bad_matrices",
    "bad_matrix_list",
    "random_spd",
    "logpdf0",
    "random_schur_stable",
    "random_stabilizable",
    "is_stabilizable",
]

_SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


# ---------------------------------------------------------------------------
# Plain numpy generators (also used directly by seeded loops and benchmarks)
# ---------------------------------------------------------------------------


def random_spd(rng, n, cond=10.0):
    """Random SPD (n, n) matrix with 2-norm condition number exactly ``cond``."""
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    if n == 1:
        eig = np.array([1.0])
    else:
        eig = np.geomspace(1.0, cond, n)
        rng.shuffle(eig)
    scale = np.exp(rng.uniform(-1.0, 1.0))
    M = scale * (Q * eig) @ Q.T
    return (M + M.T) / 2


def random_schur_stable(rng, n, radius=0.9):
    """Random real (n, n) matrix with spectral radius exactly ``radius`` (< 1: Schur stable)."""
    A = rng.standard_normal((n, n))
    rho = max(np.abs(np.linalg.eigvals(A)))
    return A * (radius / rho)


def is_stabilizable(A, B, tol=1e-7):
    """PBH test: rank [A - lam I, B] == n for every eigenvalue with |lam| >= 1."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-9:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= tol * max(1.0, s[0]):
                return False
    return True


def random_stabilizable(rng, n, m, radius=None):
    """Random (A, B), stabilisable by the PBH test with margin.

    ``A`` has spectral radius ``radius`` (default: random in [0.5, 1.5], so unstable modes
    are common); ``B`` is random Gaussian. Re-drawn until the PBH smallest singular value
    of ``[A - lam I, B]`` over the unstable eigenvalues exceeds 1e-3 relative.
    """
    for _ in range(100):
        r = rng.uniform(0.5, 1.5) if radius is None else radius
        A = random_schur_stable(rng, n, r)
        B = rng.standard_normal((n, m))
        if is_stabilizable(A, B, tol=1e-3):
            return A, B
    raise RuntimeError("could not draw a stabilisable pair")  # pragma: no cover


# ---------------------------------------------------------------------------
# Hypothesis strategies
# ---------------------------------------------------------------------------


@st.composite
def spd_matrices(draw, n=None, max_n=5, max_cond=1e3):
    """SPD matrices of size ``n`` (or 1..max_n) with condition number <= ``max_cond``."""
    if n is None:
        n = draw(st.integers(1, max_n))
    cond = draw(st.floats(1.0, max_cond))
    return random_spd(np.random.default_rng(draw(_SEEDS)), n, cond)


@st.composite
def schur_stable_matrices(draw, n=None, max_n=5, max_radius=0.95):
    """Schur-stable real matrices (spectral radius in [0.05, max_radius])."""
    if n is None:
        n = draw(st.integers(1, max_n))
    radius = draw(st.floats(0.05, max_radius))
    return random_schur_stable(np.random.default_rng(draw(_SEEDS)), n, radius)


@st.composite
def stabilizable_pairs(draw, max_n=5, max_m=3):
    """Stabilisable (A, B) with 1 <= n <= max_n, 1 <= m <= min(n, max_m)."""
    n = draw(st.integers(1, max_n))
    m = draw(st.integers(1, min(n, max_m)))
    return random_stabilizable(np.random.default_rng(draw(_SEEDS)), n, m)


@st.composite
def design_problems(draw, max_n=5, max_m=3, max_cond=1e2):
    """A full design problem ``(A, B, Sigma, Gamma)``."""
    A, B = draw(stabilizable_pairs(max_n=max_n, max_m=max_m))
    n, m = B.shape
    Sigma = draw(spd_matrices(n=n, max_cond=max_cond))
    Gamma = draw(spd_matrices(n=m, max_cond=max_cond))
    return A, B, Sigma, Gamma


def _bad_for(n, m):
    """The kinds of bad matrix for a slot that expects shape (n, m)."""
    nan = np.eye(n, m)
    nan[0, 0] = np.nan
    inf = np.eye(n, m)
    inf[-1, -1] = np.inf
    kinds = [
        None,
        "abc",
        np.zeros((0, 0)),
        np.zeros((0, m)),
        np.ones((n + 1, m)),
        np.ones((n, m + 1)),
        np.ones((n, m, 2)),
        [[1.0, 2.0], [3.0]],  # ragged
        np.eye(n, m) * (1 + 1j),  # complex
        [[1.0 + 0j * k for k in range(m)] for _ in range(n)] if n > 0 else [],  # complex dtype
        np.full((n, m), "1.0"),  # numeric strings (numpy would parse them)
        np.full((n, m), np.datetime64("2020-01-01")),
        nan,
        inf,
        {"a": 1},
        object(),
    ]
    return kinds


def bad_matrix_list(n=2, m=2, square_spd=False):
    """Every kind of bad matrix for a slot expecting an (n, m) matrix.

    With ``square_spd=True`` (covariance slots) non-symmetric, indefinite, singular and
    negative definite matrices are added.
    """
    kinds = _bad_for(n, m)
    if square_spd:
        nonsym = np.eye(n)
        if n > 1:
            nonsym[0, 1] = 0.5
        else:
            nonsym = np.ones((n, n + 1))
        indefinite = np.eye(n)
        indefinite[-1, -1] = -1.0
        kinds += [nonsym, indefinite, np.zeros((n, n)), -np.eye(n)]
    return [k for k in kinds if not (isinstance(k, list) and k == [])]


@st.composite
def bad_matrices(draw, n=2, m=2, square_spd=False):
    """One of :func:`bad_matrix_list` (matrices that must be rejected)."""
    return draw(st.sampled_from(bad_matrix_list(n, m, square_spd)))


# ---------------------------------------------------------------------------
# Network strategies (distributed design, tests/distributed/test_distributed.py)
# ---------------------------------------------------------------------------

__all__ += ["random_sparse_network", "random_partition", "network_problems"]


def random_sparse_network(rng, n, density=0.3, radius=0.9):
    """Random sparse (n, n) network matrix with spectral radius exactly ``radius``.

    Off-diagonal entries are nonzero with probability ``density`` (the graph), the diagonal
    is always present.
    """
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < density)
    A[np.diag_indices(n)] = rng.standard_normal(n)
    rho = max(np.abs(np.linalg.eigvals(A)).max(), 1e-12)
    return A * (radius / rho)


def random_partition(rng, n, k, max_m=2):
    """``k`` subsystems covering nodes 0..n-1: a list of ``(own, B, Gamma)``.

    Every node is owned by exactly one subsystem, every subsystem owns at least one node
    (in shuffled order), has 1..max_m inputs with Gaussian ``B`` and an SPD ``Gamma``.
    """
    labels = np.r_[np.arange(k), rng.integers(0, k, n - k)]
    rng.shuffle(labels)
    parts = []
    for g in range(k):
        own = np.flatnonzero(labels == g)
        rng.shuffle(own)
        m = int(rng.integers(1, max_m + 1))
        B = rng.standard_normal((own.size, m))
        G = rng.standard_normal((m, m))
        parts.append((own, B, G @ G.T + 0.5 * np.eye(m)))
    return parts


@st.composite
def network_problems(draw, max_n=12, max_parts=4):
    """``(A, Sigma, parts)``: a random sparse Schur-stable network (spectral radius in
    [0.3, 0.99]), per-node ideal variances and a random partition into subsystems."""
    n = draw(st.integers(3, max_n))
    k = draw(st.integers(1, min(n, max_parts)))
    density = draw(st.floats(0.1, 0.5))
    radius = draw(st.floats(0.3, 0.99))
    rng = np.random.default_rng(draw(_SEEDS))
    A = random_sparse_network(rng, n, density, radius)
    Sigma = rng.uniform(0.1, 2.0, n)
    return A, Sigma, random_partition(rng, n, k)


def logpdf0(x, cov):
    """ln N(x; 0, cov) for x of shape (dim, ...)."""
    L = np.linalg.cholesky(cov)
    z = scipy.linalg.solve_triangular(L, x.reshape(x.shape[0], -1), lower=True)
    out = -0.5 * (
        np.sum(z * z, axis=0) + 2 * np.sum(np.log(np.diag(L))) + x.shape[0] * np.log(2 * np.pi)
    )
    return out.reshape(x.shape[1:])

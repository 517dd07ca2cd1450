"""Attacks of 2026-12-22 on the numerical paths changed that day, against independent
references (scipy's Lyapunov solver and the rate formula of ``kl_rate``'s docstring)."""

import numpy as np
import scipy.linalg
import scipy.sparse
from references import kl_rate_by_scipy

from fpd_control.numerics.kl import network_kl_rate
from fpd_control.numerics.lyapunov import series_bound


def test_dense_fallback_uses_the_loop_not_a_reformed_plant():
    """Bug: network_kl_rate's dense fallback passed ``A = Acl + B K`` to kl_rate, which
    re-formed ``A - B K``: with a large gain (|K| ~ 1e10) the cancellation changed the loop
    by ~1e-6 and the rate of a non-normal rotation-shear loop by ~1e-3 (relative)."""
    rng = np.random.default_rng(3)
    n = 6
    Acl = scipy.linalg.block_diag(*[np.array([[0.5, 20.0], [-0.037, 0.5]])] * 3)
    assert not series_bound(scipy.sparse.csr_matrix(Acl)).certified  # the dense path
    B = rng.standard_normal((n, 1))
    K = 1e10 * rng.standard_normal((1, n))
    X = rng.standard_normal((n, n))
    Sigma, noise = np.eye(n) + 0.1 * X @ X.T, 1e-3 * (np.eye(n) + 0.05 * (X + X.T) ** 2)
    G, Gamma = np.array([[0.7]]), np.array([[1.3]])
    ref = kl_rate_by_scipy(Acl, B, K, G, Sigma, Gamma, noise)
    got = network_kl_rate(
        scipy.sparse.csr_matrix(Acl), B, K, G, Sigma=Sigma, Gamma=Gamma, noise_cov=noise
    )
    assert abs(got - ref) <= 1e-10 * ref

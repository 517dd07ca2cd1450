"""Independent references for the stationary covariances of the tests: exact rational
arithmetic, term-by-term sums of positive terms and scipy's Lyapunov solver (no Lyapunov solver of
the package)."""

import math
from fractions import Fraction

import numpy as np
import scipy.linalg


def exact_lyapunov(A, W):
    """``X = A X A' + W`` solved exactly in rational arithmetic.

    The float entries of ``A`` and ``W`` are exact rationals; the Kronecker form
    ``(I - A (x) A) vec X = vec W`` is solved by Gauss-Jordan elimination over
    :class:`fractions.Fraction`, so the result has no rounding at all. Returns a list of
    lists of ``Fraction`` (for ``n`` up to about 8: ``n^2`` unknowns).
    """
    n = A.shape[0]
    a = [[Fraction(float(v)) for v in row] for row in np.asarray(A)]
    N = n * n
    M = [[Fraction(0)] * (N + 1) for _ in range(N)]
    for i in range(n):
        for j in range(n):
            r = i * n + j
            for k in range(n):
                if a[i][k]:
                    for m in range(n):
                        if a[j][m]:
                            M[r][k * n + m] -= a[i][k] * a[j][m]
            M[r][r] += 1
            M[r][N] = Fraction(float(W[i][j]))
    for c in range(N):
        p = next(r for r in range(c, N) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        row = [v / M[c][c] for v in M[c]]
        M[c] = row
        for r in range(N):
            if r != c and M[r][c] != 0:
                f = M[r][c]
                M[r] = [x - f * y for x, y in zip(M[r], row, strict=True)]
    return [[M[i * n + j][N] for j in range(n)] for i in range(n)]


def exact_trace(A, W, Q):
    """``tr(Q X)`` of :func:`exact_lyapunov`, as a float rounded once."""
    X = exact_lyapunov(A, W)
    n = len(X)
    return float(sum(Fraction(float(Q[i][j])) * X[j][i] for i in range(n) for j in range(n)))


def chain_trace(d, w, noise, weights=None):
    """``tr(diag(weights) Px)`` of the chain ``x'_0 = d x_0``, ``x'_i = d x_i + w x_{i-1}``
    with per-node noise variances ``noise``: ``(A^j)_{i+k, i} = C(j, k) d^(j-k) w^k``, so
    ``Px = sum_j A^j diag(noise) A^j'`` has the diagonal
    ``sum_j sum_k (C(j, k) d^(j-k) w^k)^2 noise_{i-k}``, summed term by term (positive terms)
    until a term is below 1e-18 of the sum past the transient (whose terms peak near
    ``j = k / (1 - |d|)``)."""
    n = len(noise)
    weights = np.ones(n) if weights is None else weights
    total, j = 0.0, 0
    while True:
        t = 0.0
        for k in range(min(j, n - 1) + 1):
            coef = (math.comb(j, k) * d ** (j - k) * w**k) ** 2
            t += coef * float(np.dot(weights[k:], noise[: n - k]))
        total += t
        if j > n / (1 - abs(d)) + 10 and t < 1e-18 * total:
            return total
        j += 1


def kl_rate_by_scipy(Acl, B, K, G, Sigma, Gamma, noise):
    """The KL rate of the loop ``Acl`` (regulation case of ``kl_rate``'s formula) with the
    stationary covariance from ``scipy.linalg.solve_discrete_lyapunov``; dense arrays."""
    n, m = B.shape
    P = scipy.linalg.solve_discrete_lyapunov(Acl, B @ G @ B.T + noise)
    Si, Gi = np.linalg.inv(Sigma), np.linalg.inv(Gamma)

    def ld(X):
        return np.linalg.slogdet(X)[1]

    state = np.trace(Si @ noise) - n + ld(Sigma) - ld(noise) + np.trace(Si @ (P - noise))
    control = np.trace(Gi @ G) - m + ld(Gamma) - ld(G) + np.trace(Gi @ K @ P @ K.T)
    return 0.5 * (state + control)

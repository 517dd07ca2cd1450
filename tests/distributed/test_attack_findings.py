"""Regression tests for the numerical paths attacked against independent references: the
lower bound under huge noise, and the sparse KL series handed a bound that is no
certificate."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse

import fpd_control as fpd
from fpd_control.errors import FPDValueError
from fpd_control.numerics.lyapunov import SeriesBound, TraceWeight, series_bound, series_trace


@pytest.fixture(scope="module")
def ring12():
    A = fpd.cml_jacobian(12, 3.9, 0.33)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(12) // 2, Gamma=0.1).fit()


@pytest.mark.parametrize("noise", [1e308, np.full(12, 1e308)])
def test_lower_bound_with_an_overflowing_noise_is_refused(ring12, noise):
    """lower_bound(noise_cov=1e308) returned inf silently (tr(P Sigma_n) overflows); it is a
    project error that says so."""
    with pytest.raises(FPDValueError, match="overflows"):
        ring12.lower_bound(noise_cov=noise)


def test_lower_bound_with_a_huge_but_finite_noise_is_still_finite(ring12):
    """The overflow check refuses only what overflows: noise 1e300 gives a finite bound that
    grows with the noise."""
    assert np.isfinite(ring12.lower_bound(noise_cov=1e300))
    assert ring12.lower_bound(noise_cov=1e300) > ring12.lower_bound()


def _weight(n):
    empty = scipy.sparse.csr_matrix((1, n))
    return TraceWeight(
        scipy.sparse.identity(n, format="csr"), empty, scipy.sparse.csr_matrix((1, 1))
    )


def test_series_trace_refuses_a_bound_that_is_no_certificate():
    """series_trace with an uncertified SeriesBound (c >= 1, as series_bound returns for a
    loop it cannot certify) ran max_terms products and then reported a remainder of 'nan
    times the sum' (sqrt of a negative c^2 / (1 - c^2)); it is refused before the first
    product."""
    n = 6
    A = scipy.sparse.diags([0.5 * np.ones(n), 0.3 * np.ones(n - 1)], [0, -1]).tocsr()
    eye = scipy.sparse.identity(n, format="csr")
    fake = SeriesBound(1, 1.5, None, float("inf"), "no certificate")
    with pytest.raises(FPDValueError, match="no certificate"):
        series_trace(A, eye, _weight(n), fake, max_terms=10**6)
    nan = SeriesBound(1, float("nan"), None, float("inf"), "nan")
    with pytest.raises(FPDValueError, match="no certificate"):
        series_trace(A, eye, _weight(n), nan)
    res = series_trace(A, eye, _weight(n), series_bound(A))  # a real certificate still works
    exact = np.trace(scipy.linalg.solve_discrete_lyapunov(A.toarray(), np.eye(n)))
    assert abs(res.value - exact) <= res.error + 1e-12 * exact

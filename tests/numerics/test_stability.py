"""Tests of fpd_control.numerics.stability: the certificate of large closed loops."""

import time

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

import fpd_control as fpd
from fpd_control.numerics.stability import StabilityCertificate, spectral_radius


def closed_ring(n, a=3.9, seed=0):
    """The global closed loop of the chaotic ring under its distributed design (sparse)."""
    A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1).fit()
    return d._closed_loop_matrix(d._K_flat)


@pytest.mark.parametrize("make", ["ring", "random", "defective"])
def test_sparse_methods_agree_with_dense_eigenvalues(make):
    rng = np.random.default_rng(1)
    if make == "ring":
        A = closed_ring(400)
    elif make == "random":
        M = scipy.sparse.random(300, 300, density=0.02, random_state=2) - 0.4 * scipy.sparse.eye(
            300
        )
        A = (M / (1.3 * np.max(np.abs(np.linalg.eigvals(M.toarray()))))).tocsr()
    else:  # a non-normal Jordan-like chain: rho = 0.8 but ||A|| = 1.8
        A = scipy.sparse.diags([0.8 * np.ones(200), np.ones(199)], [0, 1]).tocsr()
    rho = np.max(np.abs(np.linalg.eigvals(A.toarray())))
    dense = spectral_radius(A, method="dense")
    bound = spectral_radius(A, method="bound")
    arp = spectral_radius(A, method="arpack")
    assert dense.radius == pytest.approx(rho, rel=1e-12) and dense.stable
    assert rho <= bound.upper  # rigorous
    assert np.isnan(bound.radius) and "bound(k=" in bound.method
    if make != "defective":
        assert bound.upper <= rho * 1.05  # and tight here
        assert arp.radius == pytest.approx(rho, rel=1e-5)
        assert arp.residual < 1e-5
    del rng


@pytest.mark.slow
def test_the_certificate_decides_stability_with_the_margin():
    A = scipy.sparse.diags(0.5 * np.ones(3000)).tocsr()
    c = spectral_radius(A)
    assert c.stable and c.upper == pytest.approx(0.5, rel=1e-11)
    rot = scipy.sparse.block_diag(
        [np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])] * 1500
    ).tocsr()
    for method in ("bound", "auto"):
        assert not spectral_radius(rot, method=method).stable  # |lambda| = 1: not certified
    assert not spectral_radius(rot.toarray(), method="dense").stable
    bad = A.copy()
    bad.data[3] = np.nan
    cert = spectral_radius(bad)
    assert not cert.stable and cert.note == "non-finite entries"
    assert isinstance(cert, StabilityCertificate) and "spectral radius" in str(c)


@pytest.mark.slow
def test_arpack_on_a_clustered_spectrum_returns_within_its_budget():
    """C1: ARPACK did not converge on rings of > 2000 nodes (pairs of eigenvalues of equal
    modulus) and raised, or ran for minutes; now it reports within its budget, and the bound
    certifies stability regardless."""
    A = closed_ring(2002, a=3.0)
    start = time.perf_counter()
    c = spectral_radius(A)
    assert time.perf_counter() - start < 30
    assert c.stable and "bound" in c.method
    rho = np.max(np.abs(np.linalg.eigvals(A.toarray())))
    assert rho <= c.upper
    if np.isfinite(c.radius):
        assert c.radius == pytest.approx(rho, rel=1e-3)
    else:
        assert "ARPACK" in c.note


def test_budgets_are_respected():
    A = closed_ring(4000)
    start = time.perf_counter()
    c = spectral_radius(A, method="bound", fill_budget=1e4)  # no squaring affordable
    assert c.method == "bound(k=1)" and time.perf_counter() - start < 5
    with pytest.raises(fpd.FPDArgumentError, match="method must be one of"):
        spectral_radius(A, method="qr")
    with pytest.raises(fpd.FPDArgumentError, match="'dense' needs O"):
        spectral_radius(scipy.sparse.identity(30000, format="csr"), method="dense")


@pytest.mark.slow
def test_the_fit_certifies_large_networks_by_the_bound_and_adds_arpack_only_when_needed():
    """Above 2000 nodes the fit's certificate is the rigorous bound alone when the bound
    certifies stability (no estimate: radius NaN; history_'s last value is the bound). When it
    does not (blocks of three on the chaotic ring, globally unstable), ARPACK's estimate is
    added, checked against scipy's eigs of A - B K, and history_ and spectral_radius() report
    it. spectral_radius() returns these certificates, not recomputed ones."""
    A = fpd.cml_jacobian(2002, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2002) // 2, Gamma=0.1).fit()
    cert = d.certificate_
    assert d.stable_ and cert.method.startswith("bound(k=") and "arpack" not in cert.method
    assert np.isnan(cert.radius) and d.history_["spectral_radius"][-1] == cert.upper < 1
    assert d.spectral_radius("bound", certificate=True) is cert
    A = fpd.cml_jacobian(2001, 3.9, 0.33, sparse=True)
    with pytest.warns(fpd.StabilityWarning):
        d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2001) // 3, Gamma=0.1).fit()
    cert = d.certificate_
    assert d.converged_ and not d.stable_ and cert.method.endswith("+arpack")
    Acl = (A - d.input_matrix() @ d.global_gain()).tocsc()
    rho = np.max(
        np.abs(scipy.sparse.linalg.eigs(Acl, k=6, which="LM", tol=1e-10, return_eigenvectors=False))
    )
    assert cert.radius == pytest.approx(rho, rel=1e-6) and rho < cert.upper
    assert d.history_["spectral_radius"][-1] == cert.radius
    assert d.spectral_radius(certificate=True) is cert and d.spectral_radius() == cert.radius

"""Tests of fpd_control.numerics.stability: the certificate of large closed loops."""

import time

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

import fpd_control as fpd
from fpd_control.errors import StabilityWarning
from fpd_control.lattice.networks import coupled_map_network, grid_graph
from fpd_control.numerics.definiteness import prove_norm_bound, prove_positive_definite
from fpd_control.numerics.riccati import STABILITY_MARGIN
from fpd_control.numerics.stability import StabilityCertificate, certify, spectral_radius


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
    else:  # the one-pass bound proved it: no estimate was needed
        assert c.method == "bound(k=1)" and c.proved


def test_arpack_in_the_verdict_stops_at_the_time_budget():
    """A verdict that ARPACK would spend tens of seconds on (rings of 10^5 nodes: 8700
    restarts, 28 s, in a fit whose rounds took 2.7 s) stops at time_budget: 50000 rotations
    by 0.999 (all eigenvalues of one modulus; |A| has radius up to 1.41: the one-pass bound
    cannot prove it) at ARPACK_MIN_SECONDS (1 s), no estimate, not proved, the note says
    why."""
    theta = np.linspace(0.1, 1.4, 50000)
    c, s, i = 0.999 * np.cos(theta), 0.999 * np.sin(theta), np.arange(0, 100000, 2)
    A = scipy.sparse.csr_matrix(
        (np.r_[c, -s, s, c], (np.r_[i, i, i + 1, i + 1], np.r_[i, i + 1, i, i + 1])),
        shape=(100000, 100000),
    )
    start = time.perf_counter()
    c = spectral_radius(A, time_budget=0.2, tol=1e-12)
    assert time.perf_counter() - start < 3.0
    assert np.isnan(c.radius) and not c.proved and not c.stable
    assert "ARPACK stopped at the time budget" in c.note
    assert spectral_radius(A[:200, :200], method="arpack").radius == pytest.approx(0.999)


def test_budgets_are_respected():
    A = closed_ring(4000)
    start = time.perf_counter()
    c = spectral_radius(A, method="bound", fill_budget=1e4)  # no squaring affordable
    assert c.method == "bound(k=1)" and time.perf_counter() - start < 5
    with pytest.raises(fpd.FPDArgumentError, match="method must be one of"):
        spectral_radius(A, method="qr")
    with pytest.raises(fpd.FPDArgumentError, match="'dense' needs O"):
        spectral_radius(scipy.sparse.identity(30000, format="csr"), method="dense")


def test_the_fit_decides_densely_up_to_its_own_limit_and_sparsely_above():
    """The fit's verdict is dense eigenvalues up to DENSE_VERDICT_MAX_N nodes, the sparse
    proofs above it (below spectral_radius's own dense limit of 2000: dense eigenvalues of
    1000-2000 nodes cost more than the rounds; on the chaotic ring the one-pass bound
    proves it); dense_max_n moves the limit of 'auto'."""
    from fpd_control.distributed.certificate import DENSE_VERDICT_MAX_N

    for n, method in ((DENSE_VERDICT_MAX_N, "dense"), (DENSE_VERDICT_MAX_N + 2, "bound(k=1)")):
        A = fpd.cml_jacobian(n, 3.9, 0.33, sparse=True)
        d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1).fit()
        assert d.certificate_.method.startswith(method) and d.certificate_.proved, n
    A = scipy.sparse.diags([np.full(40, 0.5), np.full(39, 0.3)], [0, 1]).tocsr()
    assert spectral_radius(A).method == "dense"
    assert spectral_radius(A, dense_max_n=39).method == "bound(k=1)"
    with pytest.raises(fpd.FPDValueError, match="dense_max_n"):
        spectral_radius(A, dense_max_n=-1)


@pytest.mark.slow
def test_the_fit_verdict_estimates_by_arpack_and_proves_what_fits_in_the_rounds_time():
    """Above 2000 nodes the fit's verdict is the one-pass bound when it proves stability (the
    chaotic ring in blocks of two; ARPACK's estimate only on request), else ARPACK's
    estimate plus the proofs that fit in the time of the rounds. Blocks of three leave the
    loop unstable: the estimate (checked against scipy's eigs of A - B K) is above one, no
    proof is attempted, and history_ and spectral_radius() report the estimate.
    spectral_radius() returns these certificates, not recomputed ones."""
    A = fpd.cml_jacobian(2002, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2002) // 2, Gamma=0.1).fit()
    cert = d.certificate_
    assert d.stable_ and cert.proved and cert.method == "bound(k=1)" and np.isnan(cert.radius)
    assert cert.upper < 1 and d.history_["spectral_radius"][-1] == cert.upper
    assert d.spectral_radius(certificate=True) is cert
    rho = d.spectral_radius()  # a proof without an estimate: ARPACK's on request, cached
    assert rho <= cert.upper and d.spectral_radius("arpack", certificate=True).radius == rho
    A = fpd.cml_jacobian(2001, 3.9, 0.33, sparse=True)
    with pytest.warns(fpd.StabilityWarning):
        d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(2001) // 3, Gamma=0.1)
        d.fit(fallback=None)  # the message passing's own verdict
    cert = d.certificate_
    assert d.converged_ and not d.stable_ and cert.method == "arpack" and cert.upper == np.inf
    Acl = (A - d.input_matrix() @ d.global_gain()).tocsc()
    rho = np.max(
        np.abs(scipy.sparse.linalg.eigs(Acl, k=6, which="LM", tol=1e-10, return_eigenvectors=False))
    )
    assert cert.radius == pytest.approx(rho, rel=1e-6) and cert.verdict == "not stable"
    assert d.history_["spectral_radius"][-1] == cert.radius
    assert d.spectral_radius(certificate=True) is cert and d.spectral_radius() == cert.radius


# ---------------------------------------------------------------------------------------------
# Proofs: positive definiteness by a factorisation with its rounding bounded, the norm proof


def toeplitz_tridiagonal(n, diag, off=-1.0):
    """``diag I + off (S + S')``: eigenvalues ``diag + 2 off cos(k pi / (n + 1))``."""
    return scipy.sparse.diags(
        [off * np.ones(n - 1), diag * np.ones(n), off * np.ones(n - 1)], [-1, 0, 1]
    ).tocsc()


def test_positive_definiteness_is_proved_exactly_when_the_smallest_eigenvalue_is_positive():
    n = 400
    lam_min = 2.0 - 2.0 * np.cos(np.pi / (n + 1))  # of 2 I - (S + S'), about 6e-5
    for gap, expected in ((1.0, True), (-0.5, True), (-1.5, False)):
        lam = lam_min * (1.0 + gap)  # the smallest eigenvalue of T
        T = toeplitz_tridiagonal(n, 2.0 + gap * lam_min)
        proof = prove_positive_definite(T, 0.5 * lam if lam > 0 else 1e-7)
        assert proof.proved is expected, (gap, proof)
    # one negative eigenvalue hidden in a well-conditioned matrix, permuted
    blocks = [np.array([[1.0, 2.0], [2.0, 1.0]])] + [np.eye(2) * 3] * 300
    M = scipy.sparse.block_diag(blocks).tocsr()
    perm = np.random.default_rng(3).permutation(M.shape[0])
    proof = prove_positive_definite(M[perm][:, perm], 1e-3)
    assert not proof.proved and "not positive" in proof.reason
    # the rounding bound is not vacuous: a shift below it proves nothing
    proof = prove_positive_definite(toeplitz_tridiagonal(n, 3.0), 1e-300)
    assert not proof.proved and "rounding bound" in proof.reason and proof.slack < 0


def test_the_norm_proof_brackets_the_two_norm():
    rng = np.random.default_rng(4)
    for n in (50, 300):
        A = scipy.sparse.random(n, n, density=5 / n, random_state=rng).tocsr()
        A.data -= 0.5
        sigma = np.linalg.norm(A.toarray(), 2)
        assert prove_norm_bound(A, 1.001 * sigma, shift=1e-4 * sigma**2).proved
        assert not prove_norm_bound(A, 0.999 * sigma).proved
        w = rng.uniform(0.5, 2.0, n)  # a weighted norm: W^(1/2) A W^(-1/2)
        sw = np.linalg.norm(np.sqrt(w)[:, None] * A.toarray() / np.sqrt(w)[None, :], 2)
        assert prove_norm_bound(A, 1.001 * sw, weights=w, shift=1e-4 * sw**2).proved
        assert not prove_norm_bound(A, 0.999 * sw, weights=w).proved


def random_banded_spd(n=200, seed=1):
    """``3 I - (S + S')`` plus a random symmetric perturbation: positive definite, smallest
    eigenvalue about 0.6, fill-in under a minimum-degree ordering."""
    T = toeplitz_tridiagonal(n, 3.0)
    R = scipy.sparse.random(n, n, density=0.02, random_state=seed)
    return (T + 0.3 * (R + R.T)).tocsc()


def test_the_proof_is_of_m_minus_the_shift_and_its_bound_is_sound_and_not_vacuous():
    """The proof factorises M - shift I: a shift above the smallest eigenvalue proves nothing.
    Its slack is shift - bound, and the bound (i) is at least the true error term of the
    identity P M P' = L D L' + (L G - E) + shift I, computed in extended precision from the
    same factors, and (ii) decides: 2.5 times the bound as the shift proves, 0.9 times does
    not."""
    M = random_banded_spd()
    lam = np.linalg.eigvalsh(M.toarray()).min()
    refused = prove_positive_definite(M, 1.2 * lam)
    assert not refused.proved and "not positive" in refused.reason
    shift = 0.1
    proof = prove_positive_definite(M, shift)
    bound = shift - proof.slack
    assert proof.proved and 0 < bound < 1e-11 and proof.factor_nnz >= M.shape[0]
    Ms = M - shift * scipy.sparse.identity(M.shape[0], format="csc")
    lu = scipy.sparse.linalg.splu(
        Ms, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    n, ld = M.shape[0], np.longdouble
    Pr, Pc = np.eye(n)[:, lu.perm_r], np.eye(n)[lu.perm_c, :]  # Pr Ms Pc = L U
    L, U = lu.L.toarray().astype(ld), lu.U.toarray().astype(ld)
    exact = Pr.astype(ld) @ M.toarray().astype(ld) @ Pc.astype(ld) - ld(shift) * np.eye(n)
    error = exact - L @ np.diag(np.diag(U)) @ L.T
    assert float(np.abs(error).sum(axis=1).max()) <= bound
    assert prove_positive_definite(M, 2.5 * bound).proved
    tight = prove_positive_definite(M, 0.9 * bound)
    assert not tight.proved and "exceeds the shift" in tight.reason and tight.slack < 0


def test_positive_definiteness_of_degenerate_input():
    empty = prove_positive_definite(scipy.sparse.csc_matrix((0, 0)), 0.5)
    assert empty.proved and empty.slack == 0.5 and empty.factor_nnz == 0
    M = random_banded_spd(20).tolil()
    M[3, 3] = np.nan
    proof = prove_positive_definite(M.tocsc(), 1e-3)
    assert not proof.proved and proof.slack == -np.inf and proof.reason == "non-finite entries"
    singular = scipy.sparse.csc_matrix(np.diag([1.0, 0.0, 1.0]))
    proof = prove_positive_definite(singular, 1e-3)  # a pivot of -1e-3 or an exact zero
    assert not proof.proved and proof.slack == -np.inf


def test_the_norm_proofs_default_shift_scales_with_the_smallest_weight():
    """Default shift 1e-3 c^2 min(weights): the slack is that shift minus a rounding bound
    of order 1e-15."""
    A = scipy.sparse.diags([0.5 * np.ones(50), 0.3 * np.ones(49)], [0, 1]).tocsr()
    for w, c in ((np.ones(50), 0.85), (np.linspace(0.25, 4.0, 50), 2.0)):
        proof = prove_norm_bound(A, c, weights=w)
        assert proof.proved
        assert proof.slack == pytest.approx(1e-3 * c * c * w.min(), rel=1e-9)


def grid_near_the_edge(side=54, a=3.15):
    """The distributed design of a side x side grid of logistic maps near the edge of
    stability (blocks of three, one broadcast actuator each): rho(A_cl) about 0.986."""
    adj = grid_graph(side, side)
    A = coupled_map_network(adj, a)
    return fpd.DistributedFPD.from_partition(
        A, 1e-3, fpd.partition(A, block_size=3), Gamma=0.1
    ).fit(track_radius=0)


@pytest.mark.slow
def test_a_grid_near_the_edge_is_proved_stable_by_the_norm_not_estimated():
    """On a 2-D lattice near the edge the power bound needs the 32nd power of A_cl (a dense
    fill, a minute); the verdict is ARPACK's estimate and the norm proof, which the one-pass
    bound cannot give. The proved bound lies between the dense radius and one."""
    d = grid_near_the_edge()
    cert = d.certificate_
    Acl = d._closed_loop_matrix(d._K_flat)
    dense = np.linalg.eigvals(Acl.toarray())
    rho, sigma = np.max(np.abs(dense)), np.linalg.norm(Acl.toarray(), 2)
    assert 0.98 < rho < sigma < 1
    assert cert.proved and "norm" in cert.method and d.stable_
    assert sigma <= cert.upper < 1 - STABILITY_MARGIN
    assert cert.radius == pytest.approx(rho, rel=1e-6)
    assert d.certify() is cert  # already a proof: nothing recomputed
    assert d.spectral_radius(certificate=True) is cert


@pytest.mark.slow
def test_an_estimate_is_reported_as_such_and_certify_proves_it_later(monkeypatch):
    """Without the time for a proof (no budget left after the estimate, a loop the one-pass
    bound does not certify) the verdict is the estimate, and says so: stable_ = False with a
    StabilityWarning naming certify(), no fallback (the controller is not the problem);
    certify() proves it with a budget of its own and sets stable_."""
    import fpd_control.distributed.certificate as certificate

    monkeypatch.setattr(
        certificate,
        "_certificate",
        lambda A, **kw: spectral_radius(A, **{**kw, "time_budget": 1e-9}),
    )
    with pytest.warns(StabilityWarning, match=r"estimated Schur stable.*certify\(timeout"):
        d = grid_near_the_edge(side=46)
    monkeypatch.undo()
    cert = d.certificate_
    assert not d.stable_ and not cert.proved and cert.stable and cert.upper > 1
    assert "estimated stable (not proved)" in str(cert) and cert.method.startswith("arpack")
    assert d.method_used_ == "message passing" and not hasattr(d, "fallback_")
    proved = d.certify(timeout=120)
    assert proved.proved and d.certificate_ is proved and proved.radius == cert.radius
    assert d.stable_ and d.spectral_radius() == cert.radius
    assert d.spectral_radius(certificate=True) is proved


def test_an_estimate_that_misses_a_mode_of_a_non_normal_loop_is_not_stable(monkeypatch):
    """A lower bidiagonal loop (eigenvalues its diagonal, one of them 1) with large
    off-diagonal entries: ARPACK converges to a smaller Ritz value and estimates it stable,
    so the fit's verdict is stable_ = False until a proof, which cannot come."""
    import fpd_control.distributed.certificate as certificate

    rng = np.random.default_rng(1)
    n = 120
    d = rng.uniform(-0.9, 0.9, n)
    d[60] = 1.0
    A = scipy.sparse.diags([d, rng.uniform(-3, 3, n - 1)], [0, -1]).tocsr()

    class Loop(certificate.CertificateMixin):
        _K_flat, n = None, 120

        def _closed_loop_matrix(self, K):
            return A

        def _check_fitted(self):
            pass

    monkeypatch.setattr(certificate, "DENSE_VERDICT_MAX_N", 0)
    monkeypatch.setattr(certificate, "DENSE_PROOF_MAX_N", 0)
    loop = Loop()
    cert = loop._certify(None)
    assert cert.stable and not cert.proved and cert.radius < 1  # the estimate is wrong
    assert not loop.stable_ and max(abs(np.linalg.eigvals(A.toarray()))) == 1.0
    assert not loop.certify(timeout=5).proved and not loop.stable_
    # where dense eigenvalues fit in the budget, they decide what no proof did: exactly
    monkeypatch.setattr(certificate, "DENSE_PROOF_MAX_N", 3000)
    cert = loop._certify(None)
    assert cert.method == "dense" and cert.radius == 1.0 and cert.verdict == "not stable"
    assert not loop.stable_ and loop.certificate_ is cert


def test_certify_falls_back_to_the_power_bound_where_the_norm_is_above_one():
    """Non-normal 2 x 2 Jordan blocks: rho = 0.6 but ||A||_2 about 1.3; the norm proof does
    not apply, the power bound proves it (|A^k| row sums (0.6^k + k 0.6^(k-1))); and an
    unstable loop is never proved."""
    n = 3000
    A = scipy.sparse.block_diag([np.array([[0.6, 1.0], [0.0, 0.6]])] * (n // 2)).tocsr()
    cert = certify(A, timeout=30)
    assert cert.proved and "bound(k=" in cert.method and 0.6 <= cert.upper < 0.7
    assert "the norm proof does not apply" not in cert.note  # a proof: no notes
    unstable = scipy.sparse.diags([1.01 * np.ones(n), 0.1 * np.ones(n - 1)], [0, 1]).tocsr()
    cert = certify(unstable, timeout=5)
    assert not cert.proved and not cert.stable and cert.upper >= 1.01
    assert spectral_radius(unstable).verdict == "not stable"

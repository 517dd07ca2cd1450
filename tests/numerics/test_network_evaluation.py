"""The KL rate of sparse closed loops (fpd_control.numerics.kl.network_kl_rate) and the exact
centralised design of spatially invariant networks (fpd_control.distributed.circulant)."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from references import chain_trace, exact_trace, kl_rate_by_scipy

import fpd_control as fpd
from fpd_control.lattice import networks
from fpd_control.numerics.kl import network_kl_rate
from fpd_control.numerics.lyapunov import series_bound


def dense_rate(d, noise_cov=None):
    """The KL rate of a fitted DistributedFPD by the dense Lyapunov path of fpd.kl_rate."""
    A = d.A.toarray() if scipy.sparse.issparse(d.A) else d.A
    B = d.input_matrix()
    K = d.global_gain()
    B = B.toarray() if scipy.sparse.issparse(B) else B
    K = K.toarray() if scipy.sparse.issparse(K) else K
    G = scipy.linalg.block_diag(*d.controller_covs_)
    Gamma = scipy.linalg.block_diag(*[s.Gamma for s in d.subsystems])
    return fpd.kl_rate(A, B, K, G, Sigma=d._Sigma.toarray(), Gamma=Gamma, noise_cov=noise_cov)


def _grid_labels(side):
    idx = np.arange(side * side).reshape(side, side)
    return (((idx // side) // 2) * (side // 2) + (idx % side) // 2).ravel()


@pytest.mark.slow
@pytest.mark.parametrize(
    "net", ["ring", "heterogeneous ring", "grid", "geometric", "scale-free", "overlapping"]
)
def test_sparse_kl_rate_equals_the_dense_lyapunov_value(net):
    if net in ("ring", "heterogeneous ring"):
        a = 3.9 if net == "ring" else np.random.default_rng(1).uniform(3.6, 4.0, 600)
        d = fpd.DistributedFPD.from_partition(
            fpd.cml_jacobian(600, a, 0.33, sparse=True), 1e-3, np.arange(600) // 2, Gamma=0.1
        )
    elif net == "grid":
        d = fpd.DistributedFPD.from_partition(
            networks.coupled_map_network(networks.grid_graph(20, 20), 3.9, 0.4),
            np.random.default_rng(2).uniform(5e-4, 2e-3, 400),
            _grid_labels(20),
            B="node",
            Gamma=1e-3,
        )
    elif net == "overlapping":  # blocks of 3 sharing a node, as the paper's example
        A = fpd.cml_jacobian(60, 3.5, 0.33, sparse=True)
        subs = [
            fpd.Subsystem([k % 60 for k in range(j, j + 3)], np.ones((3, 1)), 0.1)
            for j in range(0, 60, 2)
        ]
        d = fpd.DistributedFPD(A, 1e-3, subs)
    else:
        S = (
            networks.random_geometric_graph(500, 6, rng=0)
            if net == "geometric"
            else networks.scale_free_graph(500, 2, rng=0)
        )
        d = fpd.DistributedFPD.from_partition(
            networks.coupled_map_network(S, 3.9, 0.4),
            1e-3,
            fpd.partition(S, block_size=4),
            B="node",
            Gamma=1e-3,
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        d.fit()
    assert d.stable_
    ref = dense_rate(d)
    assert d.kl_rate() == pytest.approx(ref, rel=1e-8)
    # another plant noise covariance, per node
    noise = np.random.default_rng(3).uniform(5e-4, 2e-3, d.n)
    assert d.kl_rate(noise) == pytest.approx(dense_rate(d, np.diag(noise)), rel=1e-8)


def test_public_kl_rate_takes_sparse_loops_and_says_inf_when_not_certified():
    A = fpd.cml_jacobian(300, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(300) // 2, Gamma=0.1).fit()
    G = scipy.sparse.block_diag(list(d.controller_covs_)).tocsr()
    D = fpd.kl_rate(
        A, d.input_matrix(), d.global_gain(), G, Sigma=1e-3, Gamma=0.1 * scipy.sparse.identity(150)
    )
    assert D == pytest.approx(dense_rate(d), rel=1e-8)
    assert fpd.kl_rate(A, d.input_matrix(), 0 * d.global_gain(), G, Sigma=1e-3, Gamma=0.1) == np.inf
    with pytest.raises(fpd.FPDArgumentError, match="regulation"):
        fpd.kl_rate(
            A, d.input_matrix(), d.global_gain(), G, Sigma=1e-3, Gamma=0.1, ideal_state=np.ones(300)
        )


def test_series_budget_and_accuracy_options():
    A = fpd.cml_jacobian(200, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(200) // 2, Gamma=0.1).fit()
    Acl = d._closed_loop_matrix(d._K_flat)
    args = (
        Acl,
        d.input_matrix(),
        d.global_gain(),
        scipy.sparse.block_diag(list(d.controller_covs_)),
    )
    exact = network_kl_rate(*args, Sigma=1e-3, Gamma=0.1, tol=1e-14)
    rough = network_kl_rate(*args, Sigma=1e-3, Gamma=0.1, tol=1e-3)
    assert 0 < exact - rough <= 1e-3 * exact  # the bound holds: truncated below
    with pytest.raises(fpd.FPDValueError, match="did not converge within max_terms = 3"):
        network_kl_rate(*args, Sigma=1e-3, Gamma=0.1, max_terms=3)
    with pytest.raises(fpd.SizeLimitError, match="network_kl_rate"):
        network_kl_rate(*args, Sigma=1e-3, Gamma=0.1, memory_limit=1000)


# ---------------------------------------------------------------------------------------------
# The circulant (spatially invariant) centralised design


@pytest.mark.parametrize(("L", "b", "a"), [(40, 2, 3.9), (60, 3, 3.5), (48, 4, 3.0)])
def test_circulant_design_equals_the_dense_centralised_design(L, b, a):
    A = fpd.cml_jacobian(L, a, 0.33, sparse=True)
    rng = np.random.default_rng(L)
    Bb = rng.uniform(0.5, 1.5, (b, 1 + b // 3))
    var = rng.uniform(5e-4, 2e-3, b)
    Gam = np.diag(rng.uniform(0.05, 0.2, Bb.shape[1]))
    c = fpd.circulant_design(A, b, Bb, var, Gam)
    N = L // b
    dense = fpd.fpd_design(
        A.toarray(),
        np.kron(np.eye(N), Bb),
        Sigma=np.diag(np.tile(var, N)),
        Gamma=np.kron(np.eye(N), Gam),
    )
    assert c.kl_rate == pytest.approx(dense.kl_rate, rel=1e-10)
    np.testing.assert_allclose(c.global_gain(), dense.K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.sort(np.abs(c.E)), np.sort(np.abs(dense.E)), atol=1e-10)
    assert c.spectral_radius == pytest.approx(np.max(np.abs(dense.E)), rel=1e-10)
    np.testing.assert_allclose(
        c.controller_cov, dense.controller_cov[: Bb.shape[1], : Bb.shape[1]], rtol=1e-9
    )


@pytest.mark.slow
def test_distributed_ratio_at_scale_uses_the_circulant_reference():
    n = 20_000
    A = fpd.cml_jacobian(n, 3.9, 0.33, sparse=True)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1).fit()
    central = d.centralised_design()
    assert isinstance(central, fpd.CirculantDesign)
    ratio = d.kl_rate() / central.kl_rate
    small = fpd.DistributedFPD.from_partition(
        fpd.cml_jacobian(400, 3.9, 0.33, sparse=True), 1e-3, np.arange(400) // 2, Gamma=0.1
    ).fit()
    ratio_small = small.kl_rate() / small.centralised_design().kl_rate  # dense reference
    assert ratio == pytest.approx(ratio_small, rel=1e-6)  # a per-node quantity on a ring
    assert 1 < ratio < 1.01


def test_circulant_structure_is_detected_only_where_it_holds():
    from fpd_control.distributed.circulant import circulant_structure

    A = fpd.cml_jacobian(40, 3.9, 0.33, sparse=True)
    ok = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(40) // 2, Gamma=0.1)
    assert circulant_structure(ok) is not None
    het = fpd.cml_jacobian(40, np.linspace(3.6, 4.0, 40), 0.33, sparse=True)
    for d in (
        fpd.DistributedFPD.from_partition(het, 1e-3, np.arange(40) // 2, Gamma=0.1),
        fpd.DistributedFPD.from_partition(
            A, np.linspace(1e-3, 2e-3, 40), np.arange(40) // 2, Gamma=0.1
        ),
        fpd.DistributedFPD.from_partition(
            A, 1e-3, np.arange(40) // 2, B=[np.ones((2, 1))] * 19 + [2 * np.ones((2, 1))], Gamma=0.1
        ),
    ):
        assert circulant_structure(d) is None
    with pytest.raises(fpd.FPDValueError, match="not block circulant"):
        fpd.circulant_design(het, 2, np.ones((2, 1)), 1e-3, 0.1)
    with pytest.raises(fpd.FPDDimensionError, match="not a multiple of block = 3"):
        fpd.circulant_design(A, 3, np.ones((3, 1)), 1e-3, 0.1)


def circulant_call(A=None, Sigma=1e-3, noise_cov=None, Gamma=0.1):
    """circulant_design of the ring of 21 nodes in blocks of 3 (one actuator per block),
    with one argument replaced; every failure must be a project error, with no warning."""
    A = fpd.cml_jacobian(21, 3.7, 0.3, sparse=True) if A is None else A
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fpd.circulant_design(A, 3, np.ones((3, 1)), Sigma, Gamma, noise_cov=noise_cov)


def test_circulant_design_refuses_complex_input():
    """W5: a sparse complex A and complex Sigma or noise_cov lost their imaginary parts with a
    ComplexWarning (or a raw TypeError for a complex scalar), and gave the real design."""
    A = fpd.cml_jacobian(21, 3.7, 0.3, sparse=True)
    for kwargs, name in [
        (dict(A=A + 0.25j * scipy.sparse.identity(21)), "A"),
        (dict(A=A.toarray() + 0.25j * np.eye(21)), "A"),
        (dict(Sigma=1e-3 + 1e-4j), "Sigma"),
        (dict(Sigma=np.array([1e-3, 2e-3 + 1e-4j, 1e-3])), "Sigma"),
        (dict(noise_cov=np.array([1e-3 + 1e-4j, 1e-3, 1e-3])), "noise_cov"),
    ]:
        with pytest.raises(fpd.FPDValueError, match=rf"^{name} must be real, got complex"):
            circulant_call(**kwargs)


def test_circulant_design_refuses_malformed_input_with_project_errors():
    """C5: malformed inputs raised numpy's own errors (float() of a string or a complex, a
    ComplexWarning), or went on to a misleading one (a sparse NaN A reported as not block
    circulant, a sparse Inf A failing in the Riccati solver after invalid-value warnings)."""
    A = fpd.cml_jacobian(21, 3.7, 0.3, sparse=True)
    cases = [
        (dict(A=A.multiply(np.nan).tocsr()), fpd.FPDValueError, r"^A must be finite"),
        (dict(A=A.multiply(np.inf).tocsr()), fpd.FPDValueError, r"^A must be finite"),
        (dict(Sigma="abc"), fpd.FPDArgumentError, r"^Sigma must be a variance or \(3,\) "),
        (dict(Sigma=None), fpd.FPDArgumentError, r"^Sigma must be a variance .* got None"),
        (dict(Sigma=True), fpd.FPDArgumentError, r"^Sigma must be .* got booleans"),
        (dict(noise_cov=[[1e-3]] * 3), fpd.FPDDimensionError, r"^noise_cov must be .* \(3, 1\)"),
        (dict(Sigma=[1e-3, [2e-3], 1e-3]), fpd.FPDArgumentError, r"^Sigma must be .*ragged"),
    ]
    for kwargs, exc, match in cases:
        with pytest.raises(exc, match=match):
            circulant_call(**kwargs)
    assert circulant_call().kl_rate > 0  # the same call with valid arguments


def test_circulant_validators_say_what_was_expected_and_what_was_given():
    """U1: "Sigma must be positive finite variances", "A is not block circulant" and
    "noise_cov must be ... periodic" did not say which entry broke the rule."""
    A = fpd.cml_jacobian(21, 3.7, 0.3, sparse=True).tolil()
    with pytest.raises(
        fpd.FPDValueError,
        match=r"^Sigma must be positive finite variances, got -0\.002 at position 1 in the block",
    ):
        circulant_call(Sigma=[1e-3, -2e-3, 1e-3])
    changed = A.copy()
    changed[7, 8] = 0.5  # block 2 couples its own nodes 1, 2 differently
    with pytest.raises(
        fpd.FPDValueError,
        match=r"not block circulant .* must depend only on \(j - i\) mod N, got "
        r"A\[1, 2\] = -?0\.\d+ but A\[7, 8\] = 0\.5",
    ):
        circulant_call(A=changed.tocsr())
    missing = A.copy()
    missing[20, 0] = 0.0  # the ring is cut between nodes 20 and 0 in one direction
    with pytest.raises(fpd.FPDValueError, match=r"got A\[2, 3\] = -?[\d.]+ but A\[20, 0\] = 0"):
        circulant_call(A=missing.tocsr())
    with pytest.raises(fpd.FPDDimensionError, match=r"multiple of block = 3 .* got 20 nodes"):
        circulant_call(A=fpd.cml_jacobian(20, 3.7, 0.3, sparse=True))
    ring = fpd.cml_jacobian(60, 3.7, 0.3, sparse=True)
    dist = fpd.DistributedFPD.from_partition(ring, 1e-3, np.arange(60) // 3, Gamma=0.1)
    noise = np.tile([1e-3, 2e-3, 1e-3], 20)
    noise[40] = 5e-3
    with pytest.raises(
        fpd.FPDValueError,
        match=r"periodic in the block \(of 3 nodes\) .* got noise_cov\[40\] = 0\.005 but "
        r"noise_cov\[1\] = 0\.002",
    ):
        dist.centralised_design(noise_cov=noise, max_n=10)
    with pytest.raises(fpd.FPDValueError, match=r"periodic .* off-diagonal entries"):
        dist.centralised_design(
            noise_cov=1e-3 * (np.eye(60) + 0.1 * np.eye(60, k=1) + 0.1 * np.eye(60, k=-1)), max_n=10
        )


# ---------------------------------------------------------------------------------------------
# The series of network_kl_rate on small loops against the dense Lyapunov value


def _small_loop(kind):
    """``(Acl, B, G, Sigma, noise_cov)`` of a 30-node (100 for the shift) sparse loop."""
    n = 100 if kind == "nilpotent shift" else 30
    rng = np.random.default_rng(7)
    B = (scipy.sparse.random(n, 3, density=0.3, random_state=1) + scipy.sparse.eye(n, 3)).tocsr()
    G = np.diag([0.1, 0.2, 0.3])
    Sigma, noise = np.linspace(1.0, 2.0, n), rng.uniform(0.5, 2.0, n)
    if kind in ("slow", "tiny noise"):  # a contraction (p = 1) with rho = 0.98
        Acl = scipy.sparse.diags(np.linspace(0.5, 0.98, n))
        if kind == "tiny noise":  # noise far below the ideal spread
            G, noise = 1e-8 * G, 1e-8 * noise
    elif kind == "non-normal":  # ||Acl^p|| > 1 for every p <= 64
        Acl = scipy.sparse.diags([0.8 * np.ones(n), np.ones(n - 1)], [0, 1])
    elif kind == "nilpotent shift":  # Acl^n = 0, but ||Acl^64|| = 1
        Acl = scipy.sparse.diags([np.ones(n - 1)], [1])
    else:  # dead-beat: Acl = 0
        Acl = scipy.sparse.csr_matrix((n, n))
    return Acl.tocsr(), B, G, Sigma, noise


@pytest.mark.parametrize(
    "kind", ["slow", "tiny noise", "non-normal", "nilpotent shift", "dead-beat"]
)
def test_series_equals_the_dense_lyapunov_value_on_hard_small_loops(kind):
    """network_kl_rate meets its relative accuracy on loops that stress the series: a slow
    contraction (rho = 0.98, the rigorous tail bound), the same with noise 1e-8 times the
    ideal spread (the accuracy is relative), a strongly non-normal chain whose unweighted
    power bounds all exceed 1 (a weighted certificate; a transient growth of 1e20 amplifies
    what a truncation drops), a nilpotent shift (terms that become exactly 0) and a dead-beat
    loop (one term)."""
    Acl, B, G, Sigma, noise = _small_loop(kind)
    n, m = B.shape
    kw = dict(Sigma=Sigma, Gamma=0.5, noise_cov=noise)
    if kind == "dead-beat":
        kw["max_terms"] = 1  # the only nonzero term is the first
    got = network_kl_rate(Acl, B, scipy.sparse.csr_matrix((m, n)), G, **kw)
    ref = fpd.kl_rate(
        Acl.toarray(),
        B.toarray(),
        np.zeros((m, n)),
        G,
        Sigma=np.diag(Sigma),
        Gamma=0.5 * np.eye(m),
        noise_cov=np.diag(noise),
    )
    assert got == pytest.approx(ref, rel=1e-9)


def test_power_norm_bound_is_the_best_bound_over_powers_of_two():
    """_power_norm_bound returns the power p in 1, 2, 4, ..., 64 minimising c^(1/p) with
    c = sqrt(||Acl^p||_1 ||Acl^p||_inf), an upper bound of ||Acl^p||_2 (computed densely
    here): p = 1 for a contraction, a higher power for a non-normal loop that contracts only
    after a transient, and c = 0 once a power of a nilpotent loop vanishes."""
    from fpd_control.numerics.lyapunov import _power_norm_bound

    n = 12
    loops = {
        "contraction": scipy.sparse.diags(np.linspace(0.1, 0.9, n)),
        "transient": scipy.sparse.diags([0.3 * np.ones(n), 1.0 * np.ones(n - 1)], [0, 1]),
        "rectangular": scipy.sparse.random(n, n, density=0.3, random_state=0) * 0.4,
        "nilpotent": scipy.sparse.diags([np.ones(n - 1)], [1]),
    }
    for name, A in loops.items():
        p, c = _power_norm_bound(A.tocsr())
        Ad = A.toarray()
        best = (np.inf, 0)
        for k in (1, 2, 4, 8, 16, 32, 64):
            Ak = np.linalg.matrix_power(Ad, k)
            ck = np.sqrt(np.abs(Ak).sum(axis=0).max() * np.abs(Ak).sum(axis=1).max())
            if ck == 0:
                best = (0.0, k)
                break
            best = min(best, (ck ** (1 / k), k))
        assert (c ** (1 / p), p) == pytest.approx(best, rel=1e-12), name
        assert np.linalg.norm(np.linalg.matrix_power(Ad, p), 2) <= c * (1 + 1e-12)
    assert _power_norm_bound(loops["transient"].tocsr())[0] > 1
    assert _power_norm_bound(loops["nilpotent"].tocsr()) == (16, 0.0)  # A^16 = 0 (n = 12)
    assert _power_norm_bound(loops["transient"].tocsr(), fill_budget=1)[0] == 1  # no squaring


def _sparse_loop_args(n=6, m=2):
    A = scipy.sparse.csr_matrix(0.5 * np.eye(n) + 0.2 * np.eye(n, k=1))
    B = scipy.sparse.csr_matrix(np.eye(n, m) + 0.3)
    K = scipy.sparse.csr_matrix(0.1 * np.ones((m, n)))
    return A, B, K


def test_sparse_kl_rate_matches_dense_with_any_noise_and_zero_offsets():
    """fpd.kl_rate of sparse arguments equals the dense value, also with another plant noise
    covariance, and accepts offsets and ideal means that are exactly zero."""
    A, B, K = _sparse_loop_args()
    G, noise = np.diag([0.2, 0.3]), np.linspace(0.5, 1.5, 6)
    kw = dict(Sigma=np.linspace(1.0, 2.0, 6), Gamma=np.diag([0.5, 0.7]))
    dense_kw = dict(Sigma=np.diag(kw["Sigma"]), Gamma=kw["Gamma"])
    for noise_cov in (None, noise):
        got = fpd.kl_rate(
            A,
            B,
            K,
            G,
            noise_cov=noise_cov,
            k0=np.zeros(2),
            ideal_state=np.zeros(6),
            ideal_input=None,
            **kw,
        )
        ref = fpd.kl_rate(
            A.toarray(),
            B.toarray(),
            K.toarray(),
            G,
            **dense_kw,
            noise_cov=None if noise_cov is None else np.diag(noise_cov),
        )
        assert got == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize(
    ("change", "exc", "match"),
    [
        (
            dict(A=scipy.sparse.csr_matrix(np.ones((6, 5)))),
            fpd.FPDDimensionError,
            r"A must be square, got \(6, 5\)",
        ),
        (
            dict(B=scipy.sparse.csr_matrix(np.ones((5, 2)))),
            fpd.FPDDimensionError,
            r"B must be \(6, \?\), got \(5, 2\)",
        ),
        (
            dict(K=scipy.sparse.csr_matrix(np.ones((3, 6)))),
            fpd.FPDDimensionError,
            r"K must be \(2, 6\), got \(3, 6\)",
        ),
        (
            dict(k0=np.ones(2)),
            fpd.FPDArgumentError,
            r"kl_rate of a sparse closed loop is for "
            r"regulation: k0, ideal_state and ideal_input must be None or zero",
        ),
        (
            dict(K=scipy.sparse.csr_matrix(np.full((2, 6), 1.5e308))),
            fpd.FPDValueError,
            r"A - B K overflows: A, B or K is too large",
        ),
    ],
)
def test_sparse_kl_rate_validation(change, exc, match):
    """The sparse route of fpd.kl_rate validates its arguments with messages naming them."""
    A, B, K = _sparse_loop_args()
    args = dict(A=A, B=B, K=K)
    args.update({k: v for k, v in change.items() if k in args})
    with pytest.raises(exc, match=match):
        fpd.kl_rate(
            args["A"],
            args["B"],
            args["K"],
            np.eye(2),
            Sigma=1.0,
            Gamma=np.eye(2),
            k0=change.get("k0"),
        )


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (dict(Sigma=np.ones(5)), r"Sigma must be \(6,\) per-node variances or \(6, 6\)"),
        (dict(noise_cov=np.ones(4)), r"noise_cov must be \(6,\) per-node variances or \(6, 6\)"),
        (dict(controller_cov=np.ones(3)), r"controller_cov must be \(2,\) per-node variances"),
        (dict(max_terms=0), r"max_terms must be >= 1, got 0"),
    ],
)
def test_network_kl_rate_names_the_bad_argument(change, match):
    A, B, K = _sparse_loop_args()
    kw = dict(Sigma=1.0, Gamma=1.0, controller_cov=1.0)
    kw.update(change)
    G = kw.pop("controller_cov")
    with pytest.raises((fpd.FPDDimensionError, fpd.FPDValueError), match=match):
        network_kl_rate((A - B @ K).tocsr(), B, K, G, **kw)


# ---------------------------------------------------------------------------------------------
# Loops whose covariance is dense: scale-free graphs (the iterates fill in)


def _scale_free_design(n=300):
    adj = networks.scale_free_graph(n, 2, rng=0)
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(
        A, 1e-3, fpd.partition(adj, block_size=4), B="node", Gamma=1e-3
    ).fit()
    G = scipy.linalg.block_diag(*d.controller_covs_)
    dense = fpd.kl_rate(
        A.toarray(),
        d.input_matrix().toarray(),
        d.global_gain().toarray(),
        G,
        Sigma=1e-3 * np.eye(n),
        Gamma=1e-3 * np.eye(G.shape[0]),
    )
    return d, dense


def test_series_that_fills_in_continues_dense_in_blocks_within_the_memory_budget():
    """On a scale-free graph the iterates Acl^j F fill in within a few terms; the series then
    continues as dense blocks of columns, split to fit ``memory_limit``. 600 kB holds the
    sparse iterates only up to about 40 % fill (16 bytes per entry), so the result exists only
    if the quarter-full block went dense, in sub-blocks of 62 columns (4 n x 62 doubles)."""
    d, dense = _scale_free_design()
    assert d.kl_rate() == pytest.approx(dense, rel=1e-9)
    assert d.kl_rate(memory_limit=600_000) == pytest.approx(dense, rel=1e-9)
    with pytest.raises(fpd.SizeLimitError, match="network_kl_rate"):
        d.kl_rate(memory_limit=50_000)  # not even one dense column block of 4 n doubles


def test_series_over_its_time_limit_is_refused_with_the_estimate():
    d, _ = _scale_free_design()
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"network_kl_rate would take about \d+ s "
        r".*more than time_limit = 1e-05 s: a network this large, or iterates Acl\^j F that "
        r"have filled in",
    ):
        d.kl_rate(time_limit=1e-5)
    with pytest.raises(fpd.FPDValueError, match="time_limit must be a positive finite"):
        d.kl_rate(time_limit=-1.0)


def test_unknown_riccati_method_is_refused_on_the_circulant_path():
    A = fpd.cml_jacobian(40, 3.9, 0.33, sparse=True)
    with pytest.raises(fpd.FPDArgumentError, match=r"method must be one of None, 'slycot'"):
        fpd.circulant_design(A, 2, np.ones((2, 1)), 1e-3, 0.1, method="bogus")
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(40) // 2, Gamma=0.1).fit()
    with pytest.raises(fpd.FPDArgumentError, match=r"method must be one of None, 'slycot'"):
        d.centralised_design(method="bogus", max_n=10)  # the circulant path


# The stopping rules of the series, on loops built to fool them


def _chain(n, d):
    """``d I + S`` (S the shift): Schur stable for |d| < 1, power bounds > 1 up to p = 64."""
    return scipy.sparse.diags([d * np.ones(n), np.ones(n - 1)], [0, 1])


def test_late_transient_of_a_non_normal_chain_is_summed():
    """A fast contraction (0.3 I, unit noise) next to a non-normal chain with noise 1e-12
    whose terms grow by ~1e6 only after the contraction's have died out: no unweighted power
    bound is below 1 here, and the weighted certificate keeps the series summing through the
    second transient (the chain adds ~2e-5 of the rate)."""
    Acl = scipy.sparse.block_diag([0.3 * scipy.sparse.eye(5), _chain(5, 0.9)]).tocsr()
    B = scipy.sparse.csr_matrix(np.r_[np.ones(5), np.zeros(5)][:, None])
    noise = np.r_[np.ones(5), 1e-12 * np.ones(5)]
    got = network_kl_rate(
        Acl, B, scipy.sparse.csr_matrix((1, 10)), 0.1, Sigma=1.0, Gamma=0.5, noise_cov=noise
    )
    ref = fpd.kl_rate(
        Acl.toarray(),
        B.toarray(),
        np.zeros((1, 10)),
        [[0.1]],
        Sigma=np.eye(10),
        Gamma=[[0.5]],
        noise_cov=np.diag(noise),
    )
    assert got == pytest.approx(ref, rel=1e-9)


def test_weighted_nilpotent_shift_is_summed_exactly():
    """x'_{i+1} = 2 x_i on 70 nodes: nilpotent (every term from the 70th is exactly 0) and
    growing by 4 per step until then, so no power bound holds and the ratios never fall below
    1 before the terms vanish. The series is finite: tr Px = sum_j (n - j + 0.1) 4^j."""
    n = 70
    Acl = scipy.sparse.diags([2.0 * np.ones(n - 1)], [-1]).tocsr()
    B = scipy.sparse.csr_matrix(np.eye(n, 1))
    got = network_kl_rate(Acl, B, scipy.sparse.csr_matrix((1, n)), 0.1, Sigma=1.0, Gamma=0.5)
    tr_Px = sum((n - j + 0.1) * 4.0**j for j in range(n))  # Σn = I, B G B' = 0.1 e0 e0'
    const = -n + 0.1 / 0.5 - 1 + np.log(0.5) - np.log(0.1)  # ln|Σ| = ln|Σn| = 0
    assert got == pytest.approx(0.5 * const + 0.5 * tr_Px, rel=1e-12)
    # a finite series is summed to the end even with tol = 0
    exact = network_kl_rate(
        Acl, B, scipy.sparse.csr_matrix((1, n)), 0.1, Sigma=1.0, Gamma=0.5, tol=0
    )
    assert exact == pytest.approx(0.5 * const + 0.5 * tr_Px, rel=1e-12)


def test_tail_bound_counts_the_feedback_cost_and_a_finite_series_stops_at_tol_zero():
    """The rigorous tail bound is ``||Qt||_inf`` with ``Qt = Σ⁻¹ + K'Γ⁻¹K``: with
    ``K'Γ⁻¹K = Σ⁻¹`` on a slow contraction (rho = 0.98) the rate still meets ``tol``. A
    dead-beat loop (one nonzero term) is summed exactly even with ``tol = 0``."""
    n = 20
    Acl, I = 0.98 * scipy.sparse.eye(n).tocsr(), scipy.sparse.eye(n).tocsr()
    got = network_kl_rate(Acl, I, I, 1.0, Sigma=1.0, Gamma=1.0)
    ref = fpd.kl_rate(
        1.98 * np.eye(n), np.eye(n), np.eye(n), np.eye(n), Sigma=np.eye(n), Gamma=np.eye(n)
    )  # A - B K = 0.98 I
    assert got == pytest.approx(ref, rel=1e-9)
    B = scipy.sparse.csr_matrix(np.eye(n, 1))
    got = network_kl_rate(
        scipy.sparse.csr_matrix((n, n)),
        B,
        scipy.sparse.csr_matrix((1, n)),
        0.1,
        Sigma=1.0,
        Gamma=1.0,
        tol=0,
    )
    assert got == pytest.approx(0.5 * (0.1 - 1 - np.log(0.1)) + 0.5 * 0.1, rel=1e-14)


def _closed_form_rate(a, B, G, noise):
    """KL rate of ``x' = a x + B eps + eta`` (``K = 0``, ``Sigma = I``, ``Gamma = 0.5 I``):
    ``Px = W / (1 - a^2)`` with ``W = B G B' + diag(noise)``."""
    n, m = B.shape
    trW = float((B.multiply(B) @ G).sum() + noise.sum())
    const = -np.sum(np.log(noise)) - n + np.sum(G) / 0.5 - m + m * np.log(0.5) - np.sum(np.log(G))
    return 0.5 * const + 0.5 * trW / (1 - a * a)


def test_chained_noise_groups_fall_back_to_one_column_per_noise():
    """Actuators shared by neighbouring nodes chain W = B G B' + Σn into one correlated group;
    above the largest group factorised densely (4000 nodes) the noise factor is
    [B chol(G), chol(Σn)], with the same rate (here against the closed form of a diagonal
    loop). So is a W too ill-conditioned to factorise as one matrix (a controller noise 1e20
    on two nodes next to plant noise about 1, on a chain): it was refused as numerically
    singular, although only its factor is needed; the rate equals the dense one."""
    n = 4100
    B = scipy.sparse.diags([np.ones(n - 1), np.ones(n - 1)], [0, -1], shape=(n, n - 1)).tocsr()
    G, noise = np.linspace(0.1, 0.3, n - 1), np.linspace(0.5, 1.5, n)
    Acl = 0.5 * scipy.sparse.identity(n, format="csr")
    got = network_kl_rate(
        Acl, B, scipy.sparse.csr_matrix((n - 1, n)), G, Sigma=1.0, Gamma=0.5, noise_cov=noise
    )
    assert got == pytest.approx(_closed_form_rate(0.5, B, G, noise), rel=1e-9)
    m = 12
    Bm = np.eye(m, 1) + np.eye(m, 1, k=-1)  # W = B G B' + Σn couples nodes 0 and 1
    Gm = np.array([[1e20]])
    got = network_kl_rate(
        _chain(m, 0.5).tocsr(),
        scipy.sparse.csr_matrix(Bm),
        scipy.sparse.csr_matrix((1, m)),
        Gm,
        Sigma=1.0,
        Gamma=0.5,
        noise_cov=noise[:m],
    )
    dense = fpd.kl_rate(
        _chain(m, 0.5).toarray(),
        Bm,
        np.zeros((1, m)),
        Gm,
        Sigma=np.eye(m),
        Gamma=0.5 * np.eye(1),
        noise_cov=np.diag(noise[:m]),
    )
    assert got == pytest.approx(dense, rel=1e-9)


def test_rate_is_invariant_under_a_common_scale_and_the_column_blocks_add_up():
    """The KL rate is unchanged when Σ, Σn, G and Γ are all multiplied by 1e-30 (the series,
    its stopping rule and what it drops are relative); a loop with more noise columns than one
    block of the series (2**16) sums its blocks to the closed form."""
    n = 12
    Acl = _chain(n, 0.3).tocsr() * 0.5 + 0.4 * scipy.sparse.eye(n)  # rho = 0.55
    B = scipy.sparse.csr_matrix(np.eye(n, 2) + 0.1)
    K = scipy.sparse.csr_matrix(0.2 * np.ones((2, n)))
    Sigma, noise, G = np.linspace(1.0, 2.0, n), np.linspace(0.5, 1.5, n), np.diag([0.2, 0.3])
    ref = network_kl_rate(Acl, B, K, G, Sigma=Sigma, Gamma=0.5, noise_cov=noise)
    dense = fpd.kl_rate(
        Acl.toarray() + (B @ K).toarray(),
        B.toarray(),
        K.toarray(),
        G,
        Sigma=np.diag(Sigma),
        Gamma=0.5 * np.eye(2),
        noise_cov=np.diag(noise),
    )
    assert ref == pytest.approx(dense, rel=1e-9)
    c = 1e-30
    scaled = network_kl_rate(Acl, B, K, c * G, Sigma=c * Sigma, Gamma=c * 0.5, noise_cov=c * noise)
    assert scaled == pytest.approx(ref, rel=1e-12)
    big = 70_000  # two blocks of noise columns
    Bb = scipy.sparse.csr_matrix((big, 1))
    noise_b = np.linspace(0.5, 1.5, big)
    got = network_kl_rate(
        0.5 * scipy.sparse.identity(big, format="csr"),
        Bb,
        scipy.sparse.csr_matrix((1, big)),
        np.array([0.2]),
        Sigma=1.0,
        Gamma=0.5,
        noise_cov=noise_b,
    )
    assert got == pytest.approx(_closed_form_rate(0.5, Bb, np.array([0.2]), noise_b), rel=1e-9)


def test_series_that_overflows_is_an_error_in_words():
    n = 4
    Acl = 0.999 * scipy.sparse.eye(n).tocsr()
    with pytest.raises(
        fpd.FPDValueError,
        match=r"^the stationary covariance overflows: the "
        r"closed loop is too close to instability or the noise too large$",
    ):
        network_kl_rate(
            Acl,
            scipy.sparse.csr_matrix((n, 1)),
            scipy.sparse.csr_matrix((1, n)),
            1.0,
            Sigma=1.0,
            Gamma=1.0,
            noise_cov=1e306,
        )


def test_power_norm_bound_squares_large_sparse_loops_within_the_fill_budget():
    """2000 Jordan blocks [[0.5, 2], [0, 0.5]] (4000 nodes, 6000 entries): ||A|| = 2.5, but
    ||A^64|| < 1; the fill budget (nnz^2 / n = 9000 << 2e7) allows every squaring, so the
    bound found is a contraction and the series is certified (rigorous)."""
    from fpd_control.numerics.lyapunov import _power_norm_bound

    J = np.array([[0.5, 2.0], [0.0, 0.5]])
    A = scipy.sparse.block_diag([J] * 2000).tocsr()
    p, c = _power_norm_bound(A)
    Jp = np.linalg.matrix_power(J, p)
    assert p > 1 and c < 1
    assert c == pytest.approx(
        np.sqrt(np.abs(Jp).sum(axis=0).max() * np.abs(Jp).sum(axis=1).max()), rel=1e-12
    )


# ---------------------------------------------------------------------------------------------
# Mutation sample 2 (mut-c): the stopping rules of the series and the dense-block memory check


def test_rigorous_series_stops_at_the_first_term_the_documented_bound_allows():
    """Acl = a I, F = I, Qt = I (||Qt||_inf = 1): u_j = t_j = n a^(2j), and the documented
    bound ||Qt||_inf c^2/(1-c^2) u_J <= tol sum_{j<=J} t_j first holds when
    a^(2J+2) <= tol/(1+tol): the series needs exactly that many terms (max_terms one fewer is
    refused), and its value is the closed form."""
    n, a, tol = 50, 0.9, 1e-10
    Acl = a * scipy.sparse.identity(n, format="csr")
    B, K = scipy.sparse.csr_matrix((n, 1)), scipy.sparse.csr_matrix((1, n))
    terms = int(np.ceil(np.log(tol / (1 + tol)) / np.log(a * a)))  # 110
    got = network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=1.0, tol=tol, max_terms=terms)
    dense = fpd.kl_rate(
        a * np.eye(n),
        np.zeros((n, 1)),
        np.zeros((1, n)),
        np.eye(1),
        Sigma=np.eye(n),
        Gamma=np.eye(1),
    )
    assert got == pytest.approx(dense, rel=1e-9)
    with pytest.raises(fpd.FPDValueError, match=f"within max_terms = {terms - 1} terms"):
        network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=1.0, tol=tol, max_terms=terms - 1)


def test_jordan_block_without_an_unweighted_bound_is_within_tol_of_the_dense_rate():
    """A Jordan block [[0.9, 100], [0, 0.9]] has ||J^p|| > 1 for every p <= 64: the series
    is stopped by the tail bound in a weighted norm (diag(y / x), x and y Collatz-Wielandt
    vectors of |J| and |J|'), and the rate is within tol of the dense Lyapunov value."""
    J = np.array([[0.9, 100.0], [0.0, 0.9]])
    B, K = scipy.sparse.csr_matrix((2, 1)), scipy.sparse.csr_matrix((1, 2))
    dense = fpd.kl_rate(
        J, np.zeros((2, 1)), np.zeros((1, 2)), np.eye(1), Sigma=np.eye(2), Gamma=np.eye(1)
    )
    for tol in (1e-6, 1e-8):
        got = network_kl_rate(scipy.sparse.csr_matrix(J), B, K, 1.0, Sigma=1.0, Gamma=1.0, tol=tol)
        assert abs(got - dense) <= tol * dense


def test_dense_block_over_the_memory_limit_is_refused_naming_it():
    """Acl = 0.5 * ones/n fills in at the first term; with memory_limit = 24 n bytes the
    sparse first term fits (16 n) but even a one-column dense block (32 n) does not: a
    SizeLimitError naming the dense block, not a silent run past the budget."""
    n = 20
    Acl = scipy.sparse.csr_matrix(np.full((n, n), 0.5 / n))
    B, K = scipy.sparse.csr_matrix((n, 1)), scipy.sparse.csr_matrix((1, n))
    with pytest.raises(fpd.SizeLimitError, match=r"dense block of 1 columns"):
        network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=1.0, memory_limit=24 * n)
    got = network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=1.0)
    dense = fpd.kl_rate(
        Acl.toarray(),
        np.zeros((n, 1)),
        np.zeros((1, n)),
        np.eye(1),
        Sigma=np.eye(n),
        Gamma=np.eye(1),
    )
    # tol is relative to tr(Qt Px) ~ n, which the constant -n/2 nearly cancels in the rate
    assert got == pytest.approx(dense, abs=1e-9 * n)


def test_memory_split_sub_blocks_count_max_terms_from_the_first_term():
    """Acl = a ones/n fills in at term 1; memory_limit = 32 n 5 bytes splits the block into
    dense sub-blocks of 5 columns from there. Each sub-block bounds its tail against its own
    terms from term 1 on (u_j, t_j proportional to a^(2j)), which first holds at
    a^(2J) <= tol/(1+tol), J = 110: terms 0..J, so max_terms = J + 1 suffices and J is
    refused - max_terms counts the series' terms from its start, not from the split."""
    n, a, tol = 20, 0.9, 1e-10
    Acl = scipy.sparse.csr_matrix(np.full((n, n), a / n))
    B, K = scipy.sparse.csr_matrix((n, 1)), scipy.sparse.csr_matrix((1, n))
    J = int(np.ceil(np.log(tol / (1 + tol)) / np.log(a * a)))  # 110
    kw = dict(Sigma=1.0, Gamma=1.0, tol=tol, memory_limit=32 * n * 5)
    got = network_kl_rate(Acl, B, K, 1.0, max_terms=J + 1, **kw)
    dense = fpd.kl_rate(
        Acl.toarray(),
        np.zeros((n, 1)),
        np.zeros((1, n)),
        np.eye(1),
        Sigma=np.eye(n),
        Gamma=np.eye(1),
    )
    assert got == pytest.approx(dense, abs=1e-9 * n)
    with pytest.raises(fpd.FPDValueError, match=f"within max_terms = {J} terms"):
        network_kl_rate(Acl, B, K, 1.0, max_terms=J, **kw)


# ---------------------------------------------------------------------------------------------
# Mutation run 3 (evlay): the time-limit message, the stopping rules and what the series drops


def test_time_limit_refusal_of_a_memory_split_block_names_the_term_and_the_columns():
    """A dense noise covariance gives a dense noise factor, so the block is dense from the
    first term and, with memory_limit = 32 n 5 bytes, is split into sub-blocks of 5 columns.
    A time limit that cannot be met is refused there too, as a SizeLimitError whose message
    says which term and how many of the noise columns were reached (the first sub-block:
    term 0, 5 of 20), not as a TypeError of the estimate."""
    n = 20
    Acl = scipy.sparse.csr_matrix(np.full((n, n), 0.5 / n))
    B, K = scipy.sparse.csr_matrix((n, 1)), scipy.sparse.csr_matrix((1, n))
    noise = 0.5 * np.eye(n) + 0.5 * np.ones((n, n)) / n
    kw = dict(Sigma=1.0, Gamma=1.0, noise_cov=noise, memory_limit=32 * n * 5)
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"^network_kl_rate would take about \d+ s "
        r"\(term 0, 5 of 20 noise columns in \d+ s\), more than time_limit = "
        r"1e-09 s",
    ):
        network_kl_rate(Acl, B, K, 1.0, time_limit=1e-9, **kw)
    dense = fpd.kl_rate(
        Acl.toarray(),
        np.zeros((n, 1)),
        np.zeros((1, n)),
        np.eye(1),
        Sigma=np.eye(n),
        Gamma=np.eye(1),
        noise_cov=noise,
    )
    assert network_kl_rate(Acl, B, K, 1.0, **kw) == pytest.approx(dense, abs=1e-9 * n)


def _dense_terms(Acl, noise, count):
    """``t_j = tr(Acl^j Σn Acl^j')`` (Σ = I, K = 0), computed densely."""
    A, P, out = Acl.toarray(), np.eye(Acl.shape[0]), []
    for _ in range(count):
        out.append(float(np.trace(P @ np.diag(noise) @ P.T)))
        P = A @ P
    return out


def _rate_of(Acl, noise):
    """The rate with K = 0, B = 0, G = Γ = 1, Σ = I by the dense Lyapunov path."""
    n = Acl.shape[0]
    return fpd.kl_rate(
        Acl.toarray(),
        np.zeros((n, 1)),
        np.zeros((1, n)),
        np.eye(1),
        Sigma=np.eye(n),
        Gamma=np.eye(1),
        noise_cov=np.diag(noise),
    )


def test_what_the_sparse_series_drops_is_relative_and_measured_in_the_certificates_norm():
    """The entries a sparse iterate drops are charged relative to the sum and in the
    certificate's norm: a diagonal contraction with every covariance scaled by 1e-30 has
    the rate of the unscaled loop (the closed form
    ½[ln|Σ| - ln|Σn| - n] + ½ sum Σn_i / (σ_i (1 - a_i²))). Jordan blocks
    [[0.6, 1e17], [0, 0.6]] have only a weighted bound: the 0.6 in a column's second row is
    1e-17 of its first, and the next term multiplies it by 1e17, so it must be kept, as it is
    because entries are measured in the weighted norm (where the 0.6 is not small); their
    trace
    is sum (s1 + s2)/(1 - x) + s2 w² (1 + x)/(1 - x)³ (x = d², per block)."""
    sp = scipy.sparse
    a = np.linspace(0.3, 0.9, 10)
    noise, sigma = np.linspace(0.5, 1.5, 10), np.linspace(1.0, 2.0, 10)
    closed = 0.5 * (np.sum(np.log(sigma)) - np.sum(np.log(noise)) - 10) + 0.5 * np.sum(
        noise / (sigma * (1 - a * a))
    )
    c = 1e-30
    got = network_kl_rate(
        sp.diags(a).tocsr(),
        sp.csr_matrix((10, 1)),
        sp.csr_matrix((1, 10)),
        c,
        Sigma=c * sigma,
        Gamma=c,
        noise_cov=c * noise,
    )
    assert got == pytest.approx(closed, rel=1e-9)
    d, w, blocks = 0.6, 1e17, 10
    Acl = sp.block_diag([np.array([[d, w], [0.0, d]])] * blocks).tocsr()
    x = d * d
    trace = blocks * (2 / (1 - x) + w * w * (1 + x) / (1 - x) ** 3)
    n = 2 * blocks
    got = network_kl_rate(
        Acl, sp.csr_matrix((n, 1)), sp.csr_matrix((1, n)), 1.0, Sigma=1.0, Gamma=1.0
    )
    assert got == pytest.approx(0.5 * (-n) + 0.5 * trace, rel=1e-9)


def test_power_norm_bound_squares_only_within_the_fill_budget():
    """The bound squares ``Acl^p`` only while the estimated fill of the square, nnz²/n, is
    within ``fill_budget``, and keeps a square only if its actual fill is: a 6-node loop
    [[0, X], [0, 0]] (X a full 3 x 3 block, 9 entries, estimate 13.5) is not squared with
    a budget of 10, although its square is 0 (which the default budget finds, c = 0 at
    p = 2); an arrow (diagonal, first row and column: 34 entries, estimate 96) is squared
    with a budget of 100, but the square is full (144 > 100), so the bound stays at p = 1."""
    from fpd_control.numerics.lyapunov import _power_norm_bound

    M = scipy.sparse.csr_matrix(
        np.block([[np.zeros((3, 3)), 0.3 * np.ones((3, 3))], [np.zeros((3, 6))]])
    )
    assert _power_norm_bound(M, fill_budget=10) == (1, pytest.approx(0.9, rel=1e-12))
    assert _power_norm_bound(M) == (2, 0.0)
    arrow = np.eye(12)
    arrow[0, :] = arrow[:, 0] = 1.0
    arrow = scipy.sparse.csr_matrix(0.1 * arrow)
    assert _power_norm_bound(arrow, fill_budget=100) == (1, pytest.approx(1.2, rel=1e-12))
    assert _power_norm_bound(arrow)[0] > 1


def test_series_of_a_loop_whose_norms_overflow_is_an_error_without_numpy_warnings():
    """The chain 0.5 I + 1e6 S of 30 nodes: ||Acl^p||_1 ||Acl^p||_inf overflows (the power
    bound is then c = inf) and so does the covariance (~1e6^58); a weighted norm would need
    weights spanning about 1e380: no certificate; the dense solve a small loop then gets
    overflows too: the documented FPDValueError, with no numpy overflow warning on the way."""
    n = 30
    Acl = scipy.sparse.diags([0.5 * np.ones(n), 1e6 * np.ones(n - 1)], [0, 1]).tocsr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            fpd.FPDValueError,
            match=r"^the stationary state covariance overflows: the closed loop A - B K is "
            r"too close to instability",
        ):
            network_kl_rate(
                Acl,
                scipy.sparse.csr_matrix((n, 1)),
                scipy.sparse.csr_matrix((1, n)),
                1.0,
                Sigma=1.0,
                Gamma=1.0,
            )


def test_series_with_a_power_bound_emits_no_warnings_also_at_tol_zero():
    """The rigorous series (a power bound below 1) runs without numpy warnings: a diagonal
    contraction at the default tol (its value the closed form sum Σn_i / (1 - a_i²)), and
    the weighted shift x'_{i+1} = 0.5 x_i at tol = 0, which has a bound (||Acl^p|| = 0.5^p)
    and a finite series, tr Px = sum_{j<n} (n - j) 0.25^j, summed to its end."""
    sp = scipy.sparse
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a, noise = np.linspace(0.2, 0.9, 8), np.linspace(0.5, 1.5, 8)
        got = network_kl_rate(
            sp.diags(a).tocsr(),
            sp.csr_matrix((8, 1)),
            sp.csr_matrix((1, 8)),
            1.0,
            Sigma=1.0,
            Gamma=1.0,
            noise_cov=noise,
        )
        closed = 0.5 * (-np.sum(np.log(noise)) - 8) + 0.5 * np.sum(noise / (1 - a * a))
        assert got == pytest.approx(closed, rel=1e-9)
        n = 80
        shift = sp.diags([0.5 * np.ones(n - 1)], [-1]).tocsr()
        got = network_kl_rate(
            shift, sp.csr_matrix((n, 1)), sp.csr_matrix((1, n)), 1.0, Sigma=1.0, Gamma=1.0, tol=0
        )
        assert got == pytest.approx(
            0.5 * (-n) + 0.5 * sum((n - j) * 0.25**j for j in range(n)), rel=1e-13
        )


# ---------------------------------------------------------------------------------------------
# Non-normal loops: a slow chain behind a fast noisy node, where the old ratio estimate stopped
# while the chain's terms were still growing (the rate about 1000x low, silently)


def _fast_node_and_chain(k, lam, s, fast, eta):
    """A fast node (pole ``fast``, unit noise) next to the chain ``x'_1 = lam x_1``,
    ``x'_i = lam x_i + s x_{i-1}`` of ``k`` nodes with noise ``eta``: no unweighted norm of a
    power up to 64 contracts, and the chain's terms keep growing for hundreds of steps after
    the fast node's have died out."""
    n = 1 + k
    A = np.zeros((n, n))
    A[0, 0] = fast
    for i in range(k):
        A[1 + i, 1 + i] = lam
        if i:
            A[1 + i, i] = s
    return A, np.r_[1.0, np.full(k, eta)]


def test_slow_chain_behind_a_fast_noisy_node_meets_the_tolerance():
    """The chain's share of tr(Px) is 5 % (4 nodes, lam = 0.98, s = 1.5, noise 1e-11) and 3 %
    (7 nodes, lam = 0.95, s = 0.8, noise 1e-14): the old series stopped after the fast node
    and missed it (93 % and 86 % of the tolerance's reference quantity, at tol = 1e-6). Now
    the rate is within tol/2 tr(Px) of the closed-form chain trace, for tol = 1e-6 and 1e-10,
    through network_kl_rate and the sparse route of fpd.kl_rate."""
    sp = scipy.sparse
    for k, lam, s, eta in [(4, 0.98, 1.5, 1e-11), (7, 0.95, 0.8, 1e-14)]:
        A, noise = _fast_node_and_chain(k, lam, s, 0.2, eta)
        n = k + 1
        trace = 1.0 / (1 - 0.2**2) + chain_trace(lam, s, noise[1:])
        exact = 0.5 * (-np.sum(np.log(noise)) - n) + 0.5 * trace  # Σ = I, G = Γ = 1, K = 0
        args = (sp.csr_matrix(A), sp.csr_matrix((n, 1)), sp.csr_matrix((1, n)), 1.0)
        for tol in (1e-6, 1e-10):
            got = network_kl_rate(*args, Sigma=1.0, Gamma=1.0, noise_cov=noise, tol=tol)
            assert abs(got - exact) <= tol * 0.5 * trace, (k, tol, got, exact)
        got = fpd.kl_rate(*args, Sigma=1.0, Gamma=1.0, noise_cov=noise)
        assert abs(got - exact) <= 1e-10 * 0.5 * trace


def test_distributed_kl_rate_of_a_non_normal_loop_with_its_own_noise_is_exact():
    """DistributedFPD.kl_rate(noise_cov=...): one subsystem pins an unstable node (1.3, halo
    0); the rest is the uncontrolled chain 0.97 I + 1.2 S of 3 nodes with noise 1e-13. The
    rate equals the exact one (rational arithmetic on the designed loop) to 1e-10 relative;
    it was 1000x low."""
    k, lam = 3, 0.97
    A, noise = _fast_node_and_chain(k, lam, 1.2, 1.3, 1e-13)
    n = k + 1
    Gam = 50.0
    d = fpd.DistributedFPD(A, 1.0, [fpd.Subsystem([0], [[1.0]], Gam)], halo=0).fit()
    assert d.stable_
    K = scipy.sparse.csr_matrix(d.global_gain()).toarray()
    Bm = scipy.sparse.csr_matrix(d.input_matrix()).toarray()
    G = float(d.controller_covs_[0][0, 0])
    Acl = A - Bm @ K
    W = G * Bm @ Bm.T + np.diag(noise)
    Qt = np.eye(n) + K.T @ K / Gam
    trace = exact_trace(Acl, W, Qt)
    const = -np.sum(np.log(noise)) - n + G / Gam - 1 + np.log(Gam) - np.log(G)
    exact = 0.5 * const + 0.5 * trace
    assert d.kl_rate(noise_cov=noise) == pytest.approx(exact, rel=1e-10)


def test_oscillating_non_normal_chain_is_certified_by_a_weighted_power():
    """A chain of four 2 x 2 rotations 1.386 [[1, 1], [-1, -0.5]] (spectral radius 0.98, but
    |A| has 2.47: no power of |A| below 64 contracts) coupled by 3.0: neither an unweighted
    norm of A^p (p <= 64) nor any weighted norm of |A| contracts, but a weighted norm of
    |A^64| does. The rate is within tol of the exact one (rational arithmetic); the old series
    ran to max_terms and refused, and scipy's solver is 4e-4 off."""
    R = 1.386 * np.array([[1.0, 1.0], [-1.0, -0.5]])
    A = scipy.linalg.block_diag(*[R] * 4)
    for i in range(1, 4):
        A[2 * i, 2 * i - 2] = 3.0
    n = A.shape[0]
    noise = np.r_[1.0, 1.0, np.full(n - 2, 1e-10)]
    exact = 0.5 * (exact_trace(A, np.diag(noise), np.eye(n)) - n - np.sum(np.log(noise)))
    got = network_kl_rate(
        scipy.sparse.csr_matrix(A),
        scipy.sparse.csr_matrix((n, 1)),
        scipy.sparse.csr_matrix((1, n)),
        1.0,
        Sigma=1.0,
        Gamma=1.0,
        noise_cov=noise,
    )
    assert got == pytest.approx(exact, rel=1e-10)


def test_series_stops_at_the_first_term_its_documented_weighted_bound_allows():
    """Without an unweighted contraction (a non-normal chain next to the loop makes every
    ||A^p|| exceed 1) the tail is bounded in the weighted norm of the certificate:
    b_J = mu c^2/(1 - c^2) (u_{J-p} + ... + u_{J-1}), u_j = ||Z_j||_d^2, mu the Gershgorin
    bound of D^-1/2 Q D^-1/2. Replicated densely here from the certificate's weights, the
    series stops at the first J with b_J <= tol sum_{j<J} t_j: max_terms = J + 1 suffices
    and J is refused; the value is within tol of the dense rate (two loops: a geometric
    series, and a pulse through a delay line whose growing term the bound must outlast).
    These loops were summed by a ratio estimate before (a heuristic, stopping at terms 3 and
    6); the weighted bound needs more terms and is rigorous."""
    sp = scipy.sparse
    from fpd_control.numerics.lyapunov import series_bound

    chain = _chain(5, 0.85)
    loops = [
        (
            sp.block_diag([0.5 * sp.eye(4), chain]).tocsr(),
            np.r_[1e-6 * np.ones(4), 1e-20 * np.ones(5)],
            0.01,
        ),
        (
            sp.block_diag(
                [0.3 * sp.eye(1), sp.csr_matrix(np.diag([1.0, 1.0, 10.0], -1)), chain]
            ).tocsr(),
            np.r_[1.0, 1e-4, 1e-14 * np.ones(8)],
            2e-3,
        ),
    ]
    for Acl, noise, tol in loops:
        n = Acl.shape[0]
        bound = series_bound(Acl)
        assert bound.weights is not None and bound.certified
        d, p, c = bound.weights, bound.p, bound.c
        mu = float(np.max(np.sum(np.eye(n) / np.sqrt(np.outer(d, d)), axis=1)))  # Q = I
        Z, t, u = np.diag(np.sqrt(noise)), [], []
        for _ in range(5000):
            t.append(float(np.sum(Z * Z)))
            u.append(float(d @ np.sum(Z * Z, axis=1)))
            J = len(t) - 1
            if J + 1 >= p and mu * c * c / (1 - c * c) * sum(u[J + 1 - p :]) <= tol * sum(t):
                break
            Z = Acl.toarray() @ Z
        args = (Acl, sp.csr_matrix((n, 1)), sp.csr_matrix((1, n)), 1.0)
        got = network_kl_rate(
            *args, Sigma=1.0, Gamma=1.0, noise_cov=noise, tol=tol, max_terms=J + 1
        )
        assert abs(got - _rate_of(Acl, noise)) <= tol * 0.5 * sum(t)
        with pytest.raises(fpd.FPDValueError, match=f"within max_terms = {J} terms"):
            network_kl_rate(*args, Sigma=1.0, Gamma=1.0, noise_cov=noise, tol=tol, max_terms=J)
    # tol is relative to tr(Qt Px), also when that is 1e-6 of the rate (noise far below the
    # ideal spread): the error is at rounding level, not 1e-6
    Acl, noise, _ = loops[0]
    n = Acl.shape[0]
    trace = sum(_dense_terms(Acl, noise, 400))  # 5.3e-6
    got = network_kl_rate(
        Acl,
        sp.csr_matrix((n, 1)),
        sp.csr_matrix((1, n)),
        1.0,
        Sigma=1.0,
        Gamma=1.0,
        noise_cov=noise,
        tol=1e-10,
    )
    assert abs(got - _rate_of(Acl, noise)) <= 1e-10 * 0.5 * trace + 1e-12  # rounding


def test_a_loop_without_a_certificate_is_refused_at_once_with_the_reason():
    """An unstable loop (1.5 I) and a lossless ring (a cyclic permutation, spectral radius 1):
    no power contracts in any norm, so the series cannot be bounded and is refused before a
    single term (it used to run max_terms terms, or overflow, first)."""
    n = 6
    sp = scipy.sparse
    for Acl in (1.5 * sp.eye(n, format="csr"), sp.csr_matrix(np.roll(np.eye(n), 1, axis=0))):
        with pytest.raises(
            fpd.FPDValueError,
            match=r"^network_kl_rate cannot bound the truncation of its series: no power "
            r"Acl\^p .* The loop is not \(robustly\) stable",
        ):
            network_kl_rate(
                Acl, sp.csr_matrix((n, 1)), sp.csr_matrix((1, n)), 1.0, Sigma=1.0, Gamma=1.0
            )


def test_a_slow_loop_past_max_terms_says_how_many_terms_it_needs():
    """A certified but slow contraction (0.999 I) at tol = 1e-10: after 100 terms the bound
    is b = c^2/(1 - c^2) c^198 n against a sum n (1 - c^200)/(1 - c^2) (c = 0.999): 4.5 of
    it, so ln(1e-10 / 4.5) / ln(c^2) = 12260 more terms; the refusal says both."""
    n = 3
    Acl = 0.999 * scipy.sparse.eye(n, format="csr")
    with pytest.raises(
        fpd.FPDValueError,
        match=r"did not converge within max_terms = 100 terms: the bound on its remainder "
        r"is still 4.5 times the sum \(tol = 1e-10\), shrinking by 0.998001 every 1 terms, "
        r"about 12260 more terms",
    ):
        network_kl_rate(
            Acl,
            scipy.sparse.csr_matrix((n, 1)),
            scipy.sparse.csr_matrix((1, n)),
            1.0,
            Sigma=1.0,
            Gamma=1.0,
            max_terms=100,
        )


# ---------------------------------------------------------------------------------------------
# network_kl_rate: every malformed input is a project error naming the argument


@pytest.mark.parametrize(
    ("change", "exc", "match"),
    [
        (dict(Acl=0.3j), fpd.FPDValueError, r"^Acl must be real, got complex entries"),
        (dict(B=1j), fpd.FPDValueError, r"^B must be real, got complex entries"),
        (dict(K=1j), fpd.FPDValueError, r"^K must be real, got complex entries"),
        (dict(Acl=np.nan), fpd.FPDValueError, r"^Acl must be finite, got NaN or Inf"),
        (dict(K=np.inf), fpd.FPDValueError, r"^K must be finite, got NaN or Inf"),
        (
            dict(Acl="rows"),
            fpd.FPDDimensionError,
            r"^Acl must be square \(the closed loop A - B K\), got \(6, 7\)",
        ),
        (dict(Acl="empty"), fpd.FPDDimensionError, r"^Acl must not be empty, got shape \(0, 0\)"),
        (dict(B="rows"), fpd.FPDDimensionError, r"^B must be \(6, \?\), got \(7, 2\)"),
        (dict(K="rows"), fpd.FPDDimensionError, r"^K must be \(2, 6\), got \(3, 6\)"),
        (dict(tol=-1.0), fpd.FPDValueError, r"^tol must be in \[0, 1\], got -1.0"),
        (dict(tol=float("nan")), fpd.FPDArgumentError, r"^tol must be a real number, got nan"),
        (dict(tol="a"), fpd.FPDArgumentError, r"^tol must be a real number, got 'a'"),
    ],
)
def test_network_kl_rate_refuses_malformed_input_naming_the_argument(change, exc, match):
    """Complex entries were cast to real (a ComplexWarning and a wrong rate), NaN reported as
    an overflow, wrong shapes as numpy's 'inconsistent shapes' or 'matmul: dimension
    mismatch', and a bad tol as ValueError or a run to max_terms."""
    sp = scipy.sparse
    n, m = 6, 2
    args = dict(
        Acl=sp.csr_matrix(0.5 * np.eye(n) + 0.1 * np.eye(n, k=1)),
        B=sp.csr_matrix(np.eye(n)[:, :m]),
        K=sp.csr_matrix(0.1 * np.ones((m, n))),
        controller_cov=1.0,
    )
    kw = dict(Sigma=1.0, Gamma=1.0)
    for name, value in change.items():
        if name in ("Acl", "B", "K") and isinstance(value, (complex, float)):
            args[name] = args[name] + value * sp.csr_matrix(np.ones(args[name].shape))
        elif isinstance(value, str) and value == "rows":
            shape = {"Acl": (n, n + 1), "B": (n + 1, m), "K": (m + 1, n)}[name]
            args[name] = sp.csr_matrix(np.ones(shape))
        elif isinstance(value, str) and value == "empty":
            args[name] = sp.csr_matrix((0, 0))
        else:
            kw[name] = value
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(exc, match=match):
            network_kl_rate(args["Acl"], args["B"], args["K"], args["controller_cov"], **kw)


def test_a_small_loop_without_a_series_certificate_is_solved_densely(monkeypatch):
    """A stable loop whose powers neither contract in a norm the series' bound can find
    (blocks [[0.5, 20], [-0.037, 0.5]]: |lambda| = 0.995, rho(|A^p|) > 1 for p <= 64) was
    refused by network_kl_rate and by DistributedFPD.kl_rate on 64-node grids; up to
    DENSE_FALLBACK_MAX_N nodes it is solved densely, equal to the dense kl_rate; above, the
    refusal names the limit."""
    from fpd_control.numerics import kl
    from fpd_control.numerics.lyapunov import series_bound

    blk = np.array([[0.5, 20.0], [-0.037, 0.5]])
    A = scipy.sparse.block_diag([blk] * 30).tocsr()
    assert not series_bound(A).certified and np.max(np.abs(np.linalg.eigvals(blk))) < 0.996
    B = scipy.sparse.identity(60, format="csr")[:, :2]
    K = scipy.sparse.csr_matrix(([1e-4, 1e-4], ([0, 1], [0, 1])), shape=(2, 60))
    Acl, I2 = (A - B @ K).tocsr(), np.eye(2)
    got = kl.network_kl_rate(Acl, B, K, 0.5, Sigma=1.0, Gamma=2.0)
    dense = fpd.kl_rate(
        A.toarray(), B.toarray(), K.toarray(), 0.5 * np.eye(2), Sigma=np.eye(60), Gamma=2.0 * I2
    )
    assert got == pytest.approx(dense, rel=1e-12) and np.isfinite(got)
    noisy = kl.network_kl_rate(Acl, B, K, 0.5, Sigma=1.0, Gamma=2.0, noise_cov=0.3)
    assert noisy == pytest.approx(  # the plant noise reaches the dense solve, not Sigma
        fpd.kl_rate(
            A.toarray(), B.toarray(), K.toarray(), 0.5 * I2, Sigma=np.eye(60), Gamma=2.0 * I2,
            noise_cov=0.3 * np.eye(60),
        ),
        rel=1e-12,
    )  # fmt: skip
    monkeypatch.setattr(kl, "DENSE_FALLBACK_MAX_N", 59)
    with pytest.raises(fpd.FPDValueError, match="above 59 nodes it is not solved densely"):
        kl.network_kl_rate(Acl, B, K, 0.5, Sigma=1.0, Gamma=2.0)


def _shear_loop(n=6):
    """A stable loop too non-normal for the series' bound (so network_kl_rate solves it
    densely up to DENSE_FALLBACK_MAX_N nodes), with simple weights."""
    Acl = scipy.linalg.block_diag(*[np.array([[0.5, 20.0], [-0.037, 0.5]])] * (n // 2))
    assert not series_bound(scipy.sparse.csr_matrix(Acl)).certified
    return scipy.sparse.csr_matrix(Acl), np.ones((n, 1)), 0.01 * np.ones((1, n))


def _unit_weight_rate(Acl):
    """The reference rate of a loop of :func:`_shear_loop`'s B and K with Sigma = I,
    Gamma = 1, controller_cov = 0.7, noise_cov = 1e-3 I."""
    _, B, K = _shear_loop()
    return kl_rate_by_scipy(
        Acl.toarray(), B, K, 0.7 * np.eye(1), np.eye(6), np.eye(1), 1e-3 * np.eye(6)
    )


def test_network_kl_rate_dense_route_limits_options_and_overflow(monkeypatch):
    """The dense route of network_kl_rate (a stable loop the series cannot bound) is taken up
    to DENSE_FALLBACK_MAX_N nodes, that many included, and equals scipy's value; one node
    more is refused in words. memory_limit and time_limit are checked on either route
    (time_limit=None: no limit). B controller_cov B' + noise_cov overflowing is refused in
    words."""
    from fpd_control.numerics import kl

    Acl, B, K = _shear_loop()
    kw = dict(Sigma=1.0, Gamma=1.0)
    monkeypatch.setattr(kl, "DENSE_FALLBACK_MAX_N", 6)
    ref = _unit_weight_rate(Acl)
    assert network_kl_rate(Acl, B, K, 0.7, noise_cov=1e-3, **kw) == pytest.approx(ref, rel=1e-10)
    stable = scipy.sparse.csr_matrix(0.5 * np.eye(6))
    for loop in (Acl, stable):
        with pytest.raises(fpd.FPDValueError, match="^memory_limit must be"):
            network_kl_rate(loop, B, K, 0.7, memory_limit=-1, **kw)
        with pytest.raises(fpd.FPDValueError, match="^time_limit must be"):
            network_kl_rate(loop, B, K, 0.7, time_limit=-1.0, **kw)
    unlimited = network_kl_rate(stable, B, K, 0.7, noise_cov=1e-3, time_limit=None, **kw)
    assert unlimited == pytest.approx(_unit_weight_rate(stable), rel=1e-9)
    with pytest.raises(fpd.FPDValueError, match=r"^B controller_cov B' \+ noise_cov overflows$"):
        network_kl_rate(Acl, B, K, 1e308, noise_cov=1e308, **kw)
    monkeypatch.setattr(kl, "DENSE_FALLBACK_MAX_N", 5)
    with pytest.raises(fpd.FPDValueError, match="cannot bound the truncation of its series"):
        network_kl_rate(Acl, B, K, 0.7, **kw)


def test_kl_rates_that_overflow_are_refused_in_words_without_numpy_warnings(monkeypatch):
    """A noise covariance at the float maximum: network_kl_rate refuses it on both routes
    and fpd.kl_rate on the dense one (which returned NaN with numpy warnings); a loop whose
    stationary covariance overflows, and a sparse A - B K that overflows, likewise."""
    from fpd_control.numerics import kl

    monkeypatch.setattr(kl, "DENSE_FALLBACK_MAX_N", 6)
    Acl, B, K = _shear_loop()
    stable = 0.5 * np.eye(6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for loop in (Acl, scipy.sparse.csr_matrix(stable)):
            with pytest.raises(fpd.FPDValueError, match="overflows"):
                network_kl_rate(loop, B, K, 1.0, Sigma=1.0, Gamma=1.0, noise_cov=1e308)
        with pytest.raises(fpd.FPDValueError, match="^the KL rate overflows"):
            network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=1.0, noise_cov=1e308)
        dense = dict(Sigma=np.eye(6), Gamma=np.eye(1))
        with pytest.raises(fpd.FPDValueError, match="^the KL rate overflows"):
            fpd.kl_rate(stable + B @ K, B, K, np.eye(1), noise_cov=1e308 * np.eye(6), **dense)
        near = 0.999999 * np.eye(6)  # Px = 1e306 / (1 - 0.999999^2): overflows
        with pytest.raises(fpd.FPDValueError, match="^the stationary state covariance overflows"):
            fpd.kl_rate(near, B, 0 * K, np.eye(1), noise_cov=1e306 * np.eye(6), **dense)
        huge = scipy.sparse.csr_matrix(np.full((1, 6), 1.5e308))
        with pytest.raises(fpd.FPDValueError, match="^A - B K overflows"):
            fpd.kl_rate(
                scipy.sparse.csr_matrix(stable), 2 * B, huge, np.eye(1), Sigma=1.0, Gamma=np.eye(1)
            )


def test_network_kl_rate_names_covariances_of_the_wrong_size_or_kind():
    """NodeCovariance arguments of another size, and a Gamma that is not a covariance, are
    refused naming the argument."""
    from fpd_control.numerics.node_covariance import NodeCovariance

    Acl, B, K = _shear_loop()
    kw = dict(Sigma=1.0, Gamma=1.0)
    wrong = NodeCovariance(1.0, "C", 7)
    with pytest.raises(
        fpd.FPDDimensionError, match="^noise_cov must be a covariance of 6 nodes, got 7$"
    ):
        network_kl_rate(Acl, B, K, 1.0, noise_cov=wrong, **kw)
    with pytest.raises(
        fpd.FPDDimensionError, match="^Gamma must be a covariance of 1 nodes, got 7$"
    ):
        network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=wrong)
    with pytest.raises(fpd.FPDValueError, match="^Gamma"):
        network_kl_rate(Acl, B, K, 1.0, Sigma=1.0, Gamma=-1.0)

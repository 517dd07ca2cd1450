"""Tests of the structured design: the KL rate and its gradient on the windows' gains,
refine(), the lower bound, the structured fallback of fit() and summary()."""

import time
import warnings

import numpy as np
import pytest
import scipy.linalg

import fpd_control as fpd
from fpd_control.distributed.objective import DenseObjective, StructuredProblem


def hetero_ring(n, seed=3, sparse=False):
    """The heterogeneous chaotic ring: a_j uniform in [3.6, 4.0]."""
    a = np.random.default_rng(seed).uniform(3.6, 4.0, n)
    return fpd.cml_jacobian(n, a, 0.33, sparse=sparse)


def pairs(A, **kw):
    """Blocks of 2 with one broadcast actuator each (Sigma = 1e-3, Gamma = 0.1)."""
    n = A.shape[0]
    return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1, **kw)


def blocks(L, size, Gamma=0.1):
    return [
        fpd.Subsystem(list(range(k, k + size)), np.ones((size, 1)), Gamma)
        for k in range(0, L, size)
    ]


def dense_kl(d, theta, G_flat):
    """The KL rate by fpd.kl_rate (dense Lyapunov), an independent reference."""
    p = StructuredProblem.of(d)
    K = p.gain(theta).toarray()
    G = p.block_matrix(G_flat).toarray()
    A = d.A.toarray() if hasattr(d.A, "toarray") else d.A
    Gamma = p.block_matrix(p.Gamma_flat).toarray()
    return fpd.kl_rate(A, p.B.toarray(), K, G, Sigma=d.sigma_matrix(), Gamma=Gamma)


@pytest.fixture(scope="module")
def ring20():
    return pairs(hetero_ring(20)).fit()


def test_the_kl_rate_of_the_objective_is_kl_rate(ring20):
    """D(K, G) = c + tr(X Sigma_n)/2 + sum_i [tr(H_ii G_i) - ln|G_i|]/2 equals the stationary
    KL rate of math.md §3 (a wrong constant c, a transposed Stein equation or a missing
    B' X B term would not)."""
    d = ring20
    obj = DenseObjective(StructuredProblem.of(d))
    rng = np.random.default_rng(0)
    theta = d._K_flat * (1 + 0.05 * rng.standard_normal(d._K_flat.size))
    G = d._G_flat * rng.uniform(0.5, 2.0, d._G_flat.size)
    ev = obj.evaluate(theta, G_flat=G)
    assert ev.ok and ev.kl == pytest.approx(dense_kl(d, theta, G), rel=1e-11)
    best = obj.evaluate(theta)  # G_i = inv((H_K)_ii)
    assert best.kl == pytest.approx(dense_kl(d, theta, best.G_flat), rel=1e-11)
    assert best.kl < ev.kl


def test_the_optimal_covariances_minimise_the_kl_rate(ring20):
    """No perturbation of a block of G_i = inv((H_K)_ii) lowers D (a G from the ideal Gamma,
    or from the full H's inverse, would be beaten)."""
    d = ring20
    obj = DenseObjective(StructuredProblem.of(d))
    best = obj.evaluate(d._K_flat)
    for scale in (0.9, 1.1):
        for i in (0, 5):
            G = best.G_flat.copy()
            G[i] *= scale
            assert obj.evaluate(d._K_flat, G_flat=G, gradient=False).kl > best.kl


def test_the_gradient_is_the_derivative_of_the_kl_rate(ring20):
    """Central differences of D (with its optimal covariances: the envelope theorem) along
    random directions in the window entries match the gradient to 1e-6 relative (a factor 2,
    A instead of A_cl, or P_x of the wrong noise would not)."""
    d = ring20
    obj = DenseObjective(StructuredProblem.of(d))
    rng = np.random.default_rng(1)
    theta = d._K_flat * (1 + 0.1 * rng.standard_normal(d._K_flat.size))
    ev = obj.evaluate(theta)
    h = 1e-6
    for _ in range(3):
        e = rng.standard_normal(theta.size)
        fd = (obj.evaluate(theta + h * e).kl - obj.evaluate(theta - h * e).kl) / (2 * h)
        assert fd == pytest.approx(np.dot(ev.gradient, e), rel=1e-6)
    G = ev.G_flat * 1.3  # at fixed, non-optimal covariances too
    at = obj.evaluate(theta, G_flat=G)
    e = rng.standard_normal(theta.size)
    fd = (obj.evaluate(theta + h * e, G_flat=G).kl - obj.evaluate(theta - h * e, G_flat=G).kl) / (
        2 * h
    )
    assert fd == pytest.approx(np.dot(at.gradient, e), rel=1e-6)


def test_refine_lowers_the_kl_rate_monotonically_and_keeps_the_loop_stable():
    """Every accepted step lowers D, the final design's KL rate (by the package's own
    kl_rate) is the one reported, below the message passing's, and the loop is proved
    stable."""
    d = pairs(hetero_ring(40)).fit()
    before = d.kl_rate()
    d.refine()
    r = d.refinement_
    h = d.history_["refine_kl_rate"]
    assert np.all(np.diff(h) < 0) and h[0] <= r.kl_before
    assert r.kl_before == pytest.approx(before, rel=1e-11)
    assert d.kl_rate() == pytest.approx(r.kl_after, rel=1e-11) and r.kl_after < before
    assert d.stable_ and d.certificate_.proved and r.converged
    assert d.method_used_ == "message passing + refine"
    # the structured optimum is a stationary point: no gradient left in the windows
    obj = DenseObjective(StructuredProblem.of(d))
    ev = obj.evaluate(d._K_flat)
    assert np.max(np.abs(ev.gradient)) < 1e-4 * np.max(np.abs(h[0] - h[-1]) + 1)
    # the covariances are the optimal ones for the refined gains
    np.testing.assert_allclose(d._G_flat, ev.G_flat, rtol=1e-9)


def test_refine_refuses_an_unstable_design():
    d = fpd.DistributedFPD(fpd.cml_jacobian(33, 3.9, 0.33), 1e-3, blocks(33, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        d.fit(fallback=None)
    with pytest.raises(fpd.FPDValueError, match=r"refine\(\) needs a stabilising design"):
        d.refine()


def test_the_lower_bound_is_below_every_controller_tried():
    """LB <= D for random structured stabilising gains with random local covariances, for
    the message passing's design and for the refined one; LB >= D_central (Fischer)."""
    d = pairs(hetero_ring(24)).fit()
    central = d.centralised_design().kl_rate
    bound = d.lower_bound()
    assert central < bound < d.kl_rate()
    obj = DenseObjective(StructuredProblem.of(d))
    rng = np.random.default_rng(2)
    tried = 0
    for _ in range(20):
        theta = d._K_flat * (1 + 0.3 * rng.standard_normal(d._K_flat.size))
        G = d._G_flat * rng.uniform(0.2, 5.0, d._G_flat.size)
        ev = obj.evaluate(theta, G_flat=G, gradient=False)
        if ev.ok:
            tried += 1
            assert ev.kl >= bound
    assert tried >= 10
    d.refine()
    assert bound <= d.kl_rate() and d.optimality_gap_ == pytest.approx(
        d.kl_rate() / bound - 1, rel=1e-9
    )


def test_the_lower_bound_is_attained_when_the_windows_cover_the_network():
    """One subsystem owning everything: LB = D_central. Several subsystems whose windows
    are the whole network: refine reaches LB (the centralised gain with the best
    block-diagonal covariance), which is above D_central."""
    A = hetero_ring(10)
    one = fpd.DistributedFPD(A, 1e-3, [fpd.Subsystem(range(10), np.eye(10), 0.1)]).fit()
    # equal up to the bound's rounding allowance, which keeps it below: LB <= D always
    central = one.centralised_design().kl_rate
    assert central * (1 - 3e-9) < one.lower_bound() <= central
    d = pairs(A, halo=5).fit()
    assert all(len(w) == 10 for w in d.windows_)
    bound = d.lower_bound()
    d.refine(tol=1e-13)
    assert bound <= d.kl_rate() == pytest.approx(bound, rel=1e-8) and d.optimality_gap_ >= 0
    assert bound > d.centralised_design().kl_rate * (1 + 1e-6)


def test_the_circulant_lower_bound_is_the_dense_one():
    """On a homogeneous ring the bound by one DARE per spatial frequency equals the dense
    one (a wrong diagonal block of P or trace would not)."""
    d = pairs(fpd.cml_jacobian(40, 3.9, 0.33)).fit()
    dense = d.lower_bound()
    assert d.lower_bound(max_n=10) == pytest.approx(dense, rel=1e-10)
    d2 = pairs(hetero_ring(40)).fit()
    with pytest.raises(fpd.SizeLimitError, match="not spatially invariant"):
        d2.lower_bound(max_n=10)


def test_the_circulant_lower_bound_of_a_2d_lattice_in_strips_is_the_dense_one():
    """A periodic 2-D lattice owned in strips of whole rows is block circulant: the bound
    by spatial frequencies equals the dense one (and lies above D_central)."""
    from fpd_control.lattice import coupled_map_network, grid_graph

    A = coupled_map_network(grid_graph(8, 8), 3.3)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(64) // 8, B="node", Gamma=0.1)
    dense = d.lower_bound()
    assert d.lower_bound(max_n=10) == pytest.approx(dense, rel=1e-10)
    assert dense >= d.centralised_design().kl_rate * (1 - 1e-12)


def test_the_fallback_stabilises_where_the_message_passing_fails():
    """The ring of 33 in blocks of 3 with one broadcast actuator: the message passing
    converges to an unstable global loop (rho 1.25); the default fit finds a stabilising
    controller with the windows' sparsity, says so, and warns of nothing."""
    d = fpd.DistributedFPD(fpd.cml_jacobian(33, 3.9, 0.33), 1e-3, blocks(33, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d.fit()
    assert d.converged_ and d.stable_ and d.certificate_.proved
    assert d.method_used_ == "structured fallback" and d.fallback_.found
    assert d.spectral_radius() < 1 and np.isfinite(d.kl_rate())
    K = d.global_gain()
    outside = np.ones(K.shape, bool)
    for i, w in enumerate(d.windows_):
        outside[i, w] = False
    assert np.all(K[outside] == 0)  # exactly the windows' sparsity
    assert "method: structured fallback" in d.summary()


def test_the_fallback_says_why_when_no_controller_exists():
    """Ten blocks of three on a ring of 30: the alternating antisymmetric mode is unreachable
    even centrally; stable_ stays False and the warning says why."""
    d = fpd.DistributedFPD(fpd.cml_jacobian(30, 3.9, 0.33), 1e-3, blocks(30, 3))
    with pytest.warns(fpd.StabilityWarning, match="no controller with these actuators"):
        d.fit()
    assert not d.stable_ and not d.fallback_.found
    assert d.method_used_ == "message passing"
    assert "structured fallback: failed" in d.summary()


def test_the_fallback_gets_ten_times_the_rounds_within_three_to_ten_minutes(monkeypatch):
    """fit() hands the structured fallback a budget proportional to the rounds (a failed fit
    of 2001 nodes spent 10 minutes in it before): fallback_budget(time of the rounds)."""
    from fpd_control.distributed import refinement

    assert [refinement.fallback_budget(t) for t in (0.0, 6.0, 25.0, 1e5)] == [
        180.0,
        180.0,
        250.0,
        600.0,
    ]
    from fpd_control.distributed.structured import FallbackResult

    seen = []

    def spy(dist, *, timeout, **kw):
        seen.append(timeout)
        return None, FallbackResult(found=False, reason="spied", stages=(), seconds=0.0)

    monkeypatch.setattr(refinement, "structured_fallback", spy)
    d = fpd.DistributedFPD(fpd.cml_jacobian(33, 3.9, 0.33), 1e-3, blocks(33, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d.fit()
    assert seen == [refinement.fallback_budget(np.sum(d.history_["time"]))] and not d.stable_


def test_fit_refuses_an_unknown_fallback():
    d = pairs(hetero_ring(6))
    with pytest.raises(fpd.FPDArgumentError, match="fallback must be 'structured' or None"):
        d.fit(fallback="dense")


def test_summary_reports_the_design():
    d = pairs(hetero_ring(12)).fit()
    assert "(not fitted)" in pairs(hetero_ring(12)).summary()
    d.refine()
    d.lower_bound()
    text = d.summary()
    for part in (
        "n = 12 nodes, 6 subsystems",
        "proved stable",
        "refine: KL rate",
        "lower bound",
        "optimality gap",
    ):
        assert part in text


def test_a_new_fit_forgets_the_refinement():
    d = pairs(hetero_ring(12)).fit()
    d.refine()
    d.lower_bound()
    d.fit()
    for name in ("refinement_", "lower_bound_", "optimality_gap_", "_kl_known"):
        assert not hasattr(d, name)
    assert d.method_used_ == "message passing"
    assert "refine_kl_rate" not in d.history_


def test_refine_gains_keep_the_dense_and_block_views_consistent(ring20):
    d = pairs(hetero_ring(20)).fit().refine()
    K = d.global_gain()
    for i, w in enumerate(d.windows_):
        np.testing.assert_array_equal(K[i, w], d.gains_[i][0])
    G = scipy.linalg.block_diag(*d.controller_covs_)
    assert d.kl_rate() == pytest.approx(
        fpd.kl_rate(d.A, d.input_matrix(), K, G, Sigma=d.sigma_matrix(), Gamma=0.1 * np.eye(10)),
        rel=1e-10,
    )


def test_an_inaccurate_stein_solve_is_a_rejected_step_not_a_crash(ring20, monkeypatch):
    """Near instability the doubling may not reach working accuracy (FPDValueError): the
    evaluation is then not ok (the line search halves the step), never an exception."""
    from fpd_control.distributed import objective as objective_module

    obj = DenseObjective(StructuredProblem.of(ring20))
    assert obj.evaluate(ring20._K_flat).ok

    def inaccurate(*args, **kw):
        raise fpd.FPDValueError("did not converge to working accuracy")

    monkeypatch.setattr(objective_module, "stationary_covariance", inaccurate)
    ev = obj.evaluate(ring20._K_flat)
    assert not ev.ok and "not accurate" in ev.note


@pytest.mark.slow
def test_the_example_of_the_refine_section_of_the_docs_runs():
    """The code block of docs/distributed.rst's 'Refining, bounding and the structured
    fallback' runs (it is the page's running example)."""
    import pathlib

    page = (pathlib.Path(__file__).resolve().parents[2] / "docs" / "distributed.rst").read_text()
    section = page.split("Refining, bounding and the structured fallback", 1)[1]
    block = section.split(".. code-block:: python", 1)[1].split("\n- ", 1)[0]
    code = "\n".join(line[3:] for line in block.splitlines())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.FPDWarning)
        exec(compile(code, "docs/distributed.rst[refine]", "exec"), {})


def test_the_fallback_skips_a_pbh_test_that_would_cost_more_than_its_cap(monkeypatch):
    """The PBH test of (A, B) costs an SVD per unstable eigenvalue (six minutes on a
    1200-node chaotic ring, outside the fallback's budget): above its cap it is skipped and
    the continuation finds out, here that the unreachable mode at 2 stalls it."""
    import fpd_control.distributed.structured as structured

    calls = []
    monkeypatch.setattr(structured, "check_stabilisable", lambda *a: calls.append(a))
    monkeypatch.setattr(structured, "_PBH_MAX_FLOPS", 1.0)
    A = np.diag([0.5, 2.0, 0.3, 0.4])
    A[0, 2] = A[2, 0] = 0.1
    subs = [fpd.Subsystem([0, 1], [[1.0], [0.0]], 1.0), fpd.Subsystem([2, 3], np.eye(2), 1.0)]
    t0 = time.perf_counter()
    with pytest.raises(fpd.NotStabilizableError, match="structured fallback found no"):
        fpd.DistributedFPD(A, 1.0, subs).fit()
    assert not calls and time.perf_counter() - t0 < 60
    monkeypatch.undo()  # the cap of 2e10 flops: 4 nodes are tested, the mode named
    with pytest.raises(fpd.NotStabilizableError, match="no controller with these actuators"):
        fpd.DistributedFPD(A, 1.0, subs).fit()


def test_a_fallback_whose_solves_exceed_the_memory_budget_fails_with_the_reason(monkeypatch):
    """The sparse solves of the fallback on a 10**4-node lattice need 4.8 GiB: fit() must
    not raise the SizeLimitError of a search it was not asked for; it ends with stable_ =
    False and the reason in fallback_ and in the warning."""
    import fpd_control.distributed.structured as structured

    def too_big(*args, **kwargs):
        raise fpd.SizeLimitError("the Stein operator needs about 5.1e+09 bytes", 5.1e9, 4e9)

    monkeypatch.setattr(structured, "make_objective", too_big)
    d = fpd.DistributedFPD(fpd.cml_jacobian(33, 3.9, 0.33), 1e-3, blocks(33, 3))
    with pytest.warns(fpd.StabilityWarning, match="do not fit the memory budget"):
        d.fit()
    assert not d.stable_ and not d.fallback_.found and d.method_used_ == "message passing"
    assert "5.1e+09 bytes" in d.fallback_.reason

"""Tests of the accelerated message passing (fpd_control.distributed.fit: Anderson acceleration
of the damped messages of eq 35) and its fall-back on plain damped steps."""

import warnings

import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.distributed.fit import Anderson
from fpd_control.lattice import networks
from fpd_control.numerics.riccati import solve_riccati


def geometric_design(n=300, seed=0):
    """A random geometric network (mean degree 6) in blocks of 4, one actuator per node."""
    adj = networks.random_geometric_graph(n, 6, rng=seed)
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    labels = fpd.partition(adj, block_size=4)
    return fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3)


def scale_free_design(n=300, seed=0):
    """A Barabasi-Albert network (m = 2) in blocks of 4, one actuator per node: hubs."""
    adj = networks.scale_free_graph(n, 2, rng=seed)
    A = networks.coupled_map_network(adj, 3.9, 0.4)
    labels = fpd.partition(adj, block_size=4)
    return fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3)


@pytest.mark.parametrize("make", [geometric_design, scale_free_design])
def test_the_accelerated_fit_reaches_the_plain_fixed_point_in_fewer_rounds(make):
    """Same stopping rule, same fixed point: the gains agree to the tolerance's order, and
    the accelerated fit needs at least a fifth fewer rounds on these networks."""
    d = make()  # every window in full (external_rank=None): each gain a full window DARE
    plain = d.fit(acceleration=None, tol=1e-12, external_rank=None)
    K_plain, rounds_plain = plain.global_gain().toarray(), plain.n_iter_
    fast = d.fit(tol=1e-12, external_rank=None)
    assert plain.converged_ and fast.converged_
    assert fast.n_iter_ <= 0.8 * rounds_plain
    np.testing.assert_allclose(fast.global_gain().toarray(), K_plain, rtol=0, atol=1e-10)
    for i in range(len(d.subsystems)):  # and each kept gain is the DARE of its kept model
        K, _, _ = solve_riccati(*d.local_problem(i))
        np.testing.assert_allclose(d.gains_[i], K, rtol=1e-8, atol=1e-10)


def test_unknown_acceleration_is_refused_with_the_choices():
    d = geometric_design(40)
    with pytest.raises(fpd.FPDArgumentError, match=r"acceleration must be one of .*anderson"):
        d.fit(acceleration="aitken")


def test_anderson_solves_a_linear_fixed_point_and_forgets_a_step_that_did_not_help():
    """On g(x) = M x + c Anderson's steps reach the fixed point in a few steps; a residual
    that does not shrink after an accelerated step resets the history (a plain step)."""
    rng = np.random.default_rng(1)
    M = 0.3 * rng.standard_normal((6, 6)) / np.sqrt(6)
    c = rng.standard_normal(6)
    aa, x = Anderson(8), np.zeros(6)
    for _ in range(8):
        x = aa.step(x, M @ x + c)
    np.testing.assert_allclose(x, np.linalg.solve(np.eye(6) - M, c), rtol=1e-10)
    aa = Anderson(3)
    x0, x1 = np.zeros(6), np.ones(6)
    aa.step(x0, x0 + 1.0)  # residual norm sqrt(6): plain
    assert not aa.accelerated
    aa.step(x1, x1 + 0.5)  # smaller: mixed
    assert aa.accelerated
    g = x1 + 2.0
    assert np.array_equal(aa.step(x1, g), g) and not aa.accelerated  # grew: plain again


def test_a_failing_local_design_after_an_accelerated_step_restarts_the_mixing():
    """The scale-free pairs whose designs fail in later rounds: the failed designs keep their
    previous models (the fall-back), the mixing restarts, and the fit ends as the plain one
    does: stopped early, not converged, with a ConvergenceWarning."""
    S = networks.scale_free_graph(60, 2, rng=0)
    A = networks.coupled_map_network(S, 3.9, 0.4)
    d = fpd.DistributedFPD.from_partition(A, 1e-3, fpd.partition(S, block_size=2), Gamma=0.1)
    restarts = []
    reset = Anderson.reset

    def counting_reset(self):
        restarts.append(getattr(self, "accelerated", None))
        reset(self)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fpd.StabilityWarning)
        Anderson.reset = counting_reset
        try:
            with pytest.warns(fpd.ConvergenceWarning, match="diverged|stalled"):
                d.fit(max_iter=100)
        finally:
            Anderson.reset = reset
    assert d.history_["failed"].max() > 0 and not d.converged_ and d.n_iter_ < 40
    assert len(restarts) > 1  # the construction's reset, then at least one fall-back


@pytest.mark.parametrize("scale", [1e200, 1e-200])
def test_anderson_coefficients_of_columns_near_the_float_range_are_the_least_squares_ones(scale):
    """Dot products of columns of size 1e200 overflow (1e-200: underflow to zero): the
    coefficients must still be those of the least-squares problem (of a history whose
    messages are all that large or small), not of broken products; a column 1e200 times
    smaller than another is rounding beside it and dropped, as lstsq's rank decision does."""
    from fpd_control.distributed.fit import _least_squares

    rng = np.random.default_rng(0)
    c, d, f = rng.standard_normal((3, 50))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gamma = _least_squares([scale * c, scale * d], f)
        mixed = _least_squares([scale * c, d], f)
    ref = np.linalg.lstsq(np.column_stack([c, d]), f, rcond=None)[0] / scale
    np.testing.assert_allclose(gamma, ref, rtol=1e-10)
    small = 1 if scale > 1 else 0  # the column that is rounding beside the other
    assert mixed[small] == 0.0 and np.isfinite(mixed[1 - small])
    gamma = _least_squares([c, np.full(50, np.nan), 2 * c], f)  # no usable NaN column
    assert np.all(np.isfinite(gamma)) and gamma[1] == 0.0
    assert np.all(_least_squares([c, d], np.full(50, np.inf)) == 0.0)  # a plain step


def test_anderson_coefficients_of_nearly_parallel_columns_are_the_least_squares_ones():
    """Columns at an angle of 1e-7 (condition ~1e7, a heavily damped crawl): the Gram matrix
    (condition ~1e14) alone would drop the direction that separates them."""
    from fpd_control.distributed.fit import _least_squares

    rng = np.random.default_rng(2)
    c, d = rng.standard_normal((2, 200))
    columns = [c, c + 1e-7 * d]
    f = 0.3 * columns[0] - 0.7 * columns[1] + 1e-9 * rng.standard_normal(200)
    ref = np.linalg.lstsq(np.stack(columns, axis=1), f, rcond=None)[0]
    np.testing.assert_allclose(_least_squares(columns, f), ref, rtol=1e-6)
    np.testing.assert_allclose(ref, [0.3, -0.7], rtol=1e-3)

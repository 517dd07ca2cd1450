"""The sparse series of tr(Q X) at scale: the entries it drops from its iterates and the
rigorous bound of what they change (fpd_control.numerics.lyapunov.series_trace), against the
dense stationary covariance on fitted 2-D grids, geometric graphs and non-normal loops, and
against the closed form of a doubly circulant loop (a 2-D torus) at 1600-14400 nodes."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse

import fpd_control as fpd
from fpd_control.lattice import networks
from fpd_control.numerics import lyapunov
from fpd_control.numerics.kl import network_kl_rate
from fpd_control.numerics.lyapunov import TraceWeight, series_bound, series_trace

sp = scipy.sparse


def _fitted(net, n, a=3.8):
    """A fitted DistributedFPD of the benchmark kind: BFS blocks of 4, one actuator per
    node, Sigma = Gamma = 1e-3."""
    if net == "grid":
        side = int(round(np.sqrt(n)))
        adj = networks.grid_graph(side, side)
    else:
        adj = networks.random_geometric_graph(n, 6, rng=0)
    A = networks.coupled_map_network(adj, a, 0.4)
    labels = fpd.partition(adj, block_size=4)
    return fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3).fit()


def _dense_rate(d):
    """The rate of a fitted DistributedFPD by the dense Lyapunov path of fpd.kl_rate."""
    G = scipy.linalg.block_diag(*d.controller_covs_)
    Gamma = scipy.linalg.block_diag(*[s.Gamma for s in d.subsystems])
    return fpd.kl_rate(
        d.A.toarray(),
        d.input_matrix().toarray(),
        d.global_gain().toarray(),
        G,
        Sigma=d._Sigma.toarray(),
        Gamma=Gamma,
    )


class _DropSpy:
    """Counts the drops of the series (what ``_Drops.add`` records) and their sizes."""

    def __init__(self, monkeypatch):
        self.sizes = []
        original = lyapunov._Drops.add

        def add(drops, a, before, charge):
            self.sizes.append(a)
            return original(drops, a, before, charge)

        monkeypatch.setattr(lyapunov._Drops, "add", add)


@pytest.mark.parametrize(("net", "n"), [("grid", 576), ("geometric", 700)])
def test_kl_rate_of_a_fitted_2d_network_equals_the_dense_value(net, n, monkeypatch):
    """dist.kl_rate() (the sparse series, which drops entries from its iterates on these
    2-D graphs) agrees with the dense Lyapunov rate to 1e-9 (the guarantee is tol / 2 =
    5e-11 of tr(Qt Px) <= D-scale)."""
    d = _fitted(net, n)
    spy = _DropSpy(monkeypatch)
    got = d.kl_rate()
    assert spy.sizes, "the series dropped nothing: the test does not exercise the drops"
    assert got == pytest.approx(_dense_rate(d), rel=1e-9)


def _series_problem(d, exact=True):
    """``(Acl, F, weight, tr(Q X))`` of a fitted DistributedFPD's KL series (``tr(Q X)`` by
    scipy's dense Lyapunov solver, or ``None``)."""
    from fpd_control.numerics import kl

    prob = kl._network_problem(
        d._closed_loop_matrix(d._K_flat),
        d._input_matrix_sparse(),
        d._global_gain(d._K_flat),
        d._block_diag(d._G_flat),
        d._Sigma,
        d._block_diag(d._table.Gamma_flat),
        None,
    )
    F, weight = kl._noise_factor(prob), kl._trace_weight(prob)
    if not exact:
        return prob.Acl, F, weight, None
    Acl = prob.Acl.toarray()
    X = scipy.linalg.solve_discrete_lyapunov(Acl, (F @ F.T).toarray())
    Q = (weight.S + weight.K.T @ weight.R @ weight.K).toarray()
    return prob.Acl, F, weight, float(np.sum(Q * X))


@pytest.mark.parametrize("tol", [1e-3, 1e-6, 1e-10])
def test_error_bound_of_the_dropped_series_is_never_below_the_true_error(tol, monkeypatch):
    """On a fitted 24 x 24 torus the series drops entries at every tolerance (more at a
    looser one), and the error it reports bounds the true error (against the dense
    stationary covariance of scipy's Lyapunov solver) and is within tol of the sum; the
    drops move the value (it is not the exact truncated series)."""
    d = _fitted("grid", 576)
    Acl, F, weight, exact = _series_problem(d)
    bound = series_bound(Acl)
    spy = _DropSpy(monkeypatch)
    res = series_trace(Acl, F, weight, bound, tol=tol)
    assert spy.sizes
    assert abs(res.value - exact) <= res.error <= tol * res.value
    # a true error far below the bound would not test it; at loose tolerances the drops
    # take a visible share of it (the rounding floor is about 1e-13 of the value)
    if tol >= 1e-6:
        assert abs(res.value - exact) > 1e-4 * res.error


def _shift(L, dr, dc):
    """The permutation ``x_(r, c) -> x_(r + dr, c + dc)`` on an L x L torus."""
    idx = np.arange(L * L).reshape(L, L)
    cols = np.roll(np.roll(idx, -dr, axis=0), -dc, axis=1).ravel()
    return sp.csr_matrix((np.ones(L * L), (idx.ravel(), cols)), shape=(L * L, L * L))


#: Stencils ``{(dr, dc): weight}`` of the doubly circulant loop and gain of the tests.
_LOOP = {(0, 0): 0.2, (0, 1): 0.18, (0, -1): 0.06, (1, 0): 0.1, (-1, 0): 0.02, (1, 1): 0.04}
_GAIN = {(0, 0): 0.8, (0, 1): -0.3, (1, 0): 0.2}


def _circulant(L, stencil):
    return sum(w * _shift(L, dr, dc) for (dr, dc), w in stencil.items()).tocsr()


def _symbol(L, stencil):
    """The eigenvalues ``sum w exp(2 pi i (dr k1 + dc k2) / L)`` of a circulant stencil."""
    k = 2 * np.pi * np.arange(L) / L
    return sum(
        w * np.exp(1j * (dr * k[:, None] + dc * k[None, :])) for (dr, dc), w in stencil.items()
    )


@pytest.mark.parametrize("L", [40, pytest.param(120, marks=pytest.mark.slow)])
def test_kl_rate_of_a_doubly_circulant_loop_equals_its_closed_form(L):
    """A non-symmetric stencil on an L x L torus (1600 and 14400 nodes): Acl, K circulant,
    B = I, G = g I, Sigma = s I, Gamma = y I, noise s I; its iterates fill in over 2-D
    discs, so the series drops entries. In the 2-D Fourier basis ``tr(Qt Px) = sum_theta
    (g + s) (1/s + |kappa|^2 / y) / (1 - |lambda|^2)`` (lambda, kappa the symbols of Acl and
    K), and D = ½[n ln s - n ln s - n + n g / y - n + n ln y - n ln g] + ½ tr(Qt Px)."""
    n = L * L
    Acl, K = _circulant(L, _LOOP), _circulant(L, _GAIN)
    lam, kap = _symbol(L, _LOOP), _symbol(L, _GAIN)
    assert np.max(np.abs(lam)) == pytest.approx(0.6)  # at theta = 0
    g, s, y = 0.3, 2.0, 0.5
    trace = float(np.sum((g + s) * (1 / s + np.abs(kap) ** 2 / y) / (1 - np.abs(lam) ** 2)))
    closed = 0.5 * (-2 * n + n * g / y + n * np.log(y) - n * np.log(g)) + 0.5 * trace
    got = network_kl_rate(Acl, sp.identity(n, format="csr"), K, g, Sigma=s, Gamma=y)
    assert got == pytest.approx(closed, rel=1e-10)
    weight = TraceWeight(
        sp.identity(n, format="csr") / s,
        K,
        sp.identity(n, format="csr") / y,
        np.full(n, 1 / s),
        np.full(n, 1 / y),
    )
    F = np.sqrt(g + s) * sp.identity(n, format="csr")
    res = series_trace(Acl, F, weight, series_bound(Acl), tol=1e-6)
    assert abs(res.value - trace) <= res.error <= 1e-6 * res.value


def test_error_bound_of_a_non_normal_2d_loop_with_a_weighted_certificate(monkeypatch):
    """A strongly non-normal loop on a 20 x 20 open grid: 0.55 I + 0.9 E + 0.3 N (E, N the
    east and north neighbours, no wrap), whose Euclidean norm is 1.75, so the certificate
    is diagonally weighted and the drops are measured in its norm; with a general (not
    diagonal) R the bound still holds against the dense covariance at every tolerance (the
    iterates kept sparse throughout, as on a large grid: no dense continuation)."""
    monkeypatch.setattr(lyapunov, "DENSE_FILL", 2.0)
    L = 20
    idx = np.arange(L * L).reshape(L, L)
    east = sp.csr_matrix(
        (np.ones(L * (L - 1)), (idx[:, :-1].ravel(), idx[:, 1:].ravel())), shape=(L * L,) * 2
    )
    north = sp.csr_matrix(
        (np.ones(L * (L - 1)), (idx[:-1, :].ravel(), idx[1:, :].ravel())), shape=(L * L,) * 2
    )
    n = L * L
    Acl = (0.55 * sp.identity(n) + 0.9 * east + 0.3 * north).tocsr()
    bound = series_bound(Acl)
    assert bound.certified and bound.weights is not None
    rng = np.random.default_rng(3)
    K = (0.5 * sp.identity(n) + 0.2 * east.T).tocsr()
    R = sp.csr_matrix(np.diag(rng.uniform(0.5, 2.0, n)) + 0.1 * np.diag(np.ones(n - 1), 1))
    R = ((R + R.T) / 2).tocsr()
    S = sp.diags(rng.uniform(0.5, 2.0, n)).tocsr()
    weight = TraceWeight(S, K, R, S.diagonal())
    F = sp.diags(rng.uniform(0.5, 1.5, n)).tocsr()
    X = scipy.linalg.solve_discrete_lyapunov(Acl.toarray(), (F @ F.T).toarray())
    exact = float(np.sum((S + K.T @ R @ K).toarray() * X))
    for tol in (1e-3, 1e-8):
        spy = _DropSpy(monkeypatch)
        res = series_trace(Acl, F, weight, bound, tol=tol)
        assert spy.sizes
        assert abs(res.value - exact) <= res.error <= tol * res.value


def test_smallest_entries_takes_the_lowest_whole_octaves_within_the_allowance():
    """The mask covers the entries of the lowest binary orders of magnitude whose sum fits
    the allowance, whole octaves only, and as many as fit: with the octaves [1, 2), [4, 8),
    [2^-10, 2^-9) holding 1.5 + 1.0 (two entries), 5 and 2^-10 (also the zero), an allowance
    of 2.5 + 2^-10 takes the zero, 2^-10 and both entries of [1, 2), but not 5; an allowance
    just below takes only the zero and 2^-10; none below 2^-10 (but the zero's octave)."""
    from fpd_control.numerics.lyapunov import _smallest_entries

    sq = np.array([1.5, 5.0, 2.0**-10, 1.0, 0.0])
    assert _smallest_entries(sq, 2.5 + 2.0**-10).tolist() == [True, False, True, True, True]
    assert _smallest_entries(sq, 2.4).tolist() == [False, False, True, False, True]
    assert _smallest_entries(sq, 2.0**-11).tolist() == [False, False, False, False, True]
    assert _smallest_entries(sq, 0.0) is None
    assert _smallest_entries(np.array([3.0]), 1.0) is None


@pytest.mark.parametrize("tol", [1e-4, 1e-6])
def test_what_the_drops_change_in_the_computed_terms_is_within_their_bound(tol, monkeypatch):
    """On a fitted 32 x 32 torus (whose iterates never reach the dense fill) the drops alone
    move the sum of the terms computed: against the same ``J`` terms of the exact iterates
    ``Acl^j F`` (sparse products without drops), the difference is visible (well above the
    rounding) and at most the drops' bound ``2 sum_k a_k sqrt(S_{>=k}) + (sum_k a_k)^2``
    (the bound with no remainder), which a series that ignored its drops would violate."""
    d = _fitted("grid", 1024)
    Acl, F, weight, _ = _series_problem(d, exact=False)
    seen = []
    original = lyapunov._Drops.add

    def add(drops, a, before, charge):
        seen.append(drops)
        return original(drops, a, before, charge)

    monkeypatch.setattr(lyapunov._Drops, "add", add)
    res = series_trace(Acl, F, weight, series_bound(Acl), tol=tol)
    drops = seen[-1]
    assert all(x is drops for x in seen)  # one block of columns
    Q = (weight.S + weight.K.T @ weight.R @ weight.K).tocsr()
    Z, exact_terms = F.toarray(), 0.0
    for _ in range(res.terms):
        exact_terms += float(np.sum(Z * (Q @ Z)))
        Z = Acl @ Z
    moved = abs(res.value - exact_terms)
    assert 1e-12 * res.value < moved <= drops.bound(res.value, 0.0)


def test_weighted_square_sum_counts_every_row_also_around_empty_ones():
    """``sum_i w_i sum_k Z_ik^2`` by row sums of the stored squares: rows that are empty at
    the start, in the middle and at the end (a shifted iterate of a nilpotent loop) take no
    share of their neighbours' entries, against the dense sum."""
    from fpd_control.numerics.lyapunov import _weighted_square_sum

    Z = np.zeros((6, 3))
    Z[1] = [1.0, 2.0, 0.0]
    Z[2, 2] = 3.0
    Z[4, 0] = 0.5
    w = np.array([10.0, 1.0, 2.0, 100.0, 4.0, 1000.0])
    expected = 1.0 * 5.0 + 2.0 * 9.0 + 4.0 * 0.25
    assert _weighted_square_sum(sp.csr_matrix(Z), w) == pytest.approx(expected, rel=1e-15)
    assert _weighted_square_sum(sp.csr_matrix((4, 2)), np.ones(4)) == 0.0


def test_smallest_entries_of_single_precision_squares_are_read_as_doubles():
    """Squares of a single-precision iterate (``series_trace`` does not convert ``F``) give
    the same mask as their double-precision values, not one read from the wrong bits."""
    from fpd_control.numerics.lyapunov import _smallest_entries

    sq = np.array([1.5, 5.0, 2.0**-10, 1.0], dtype=np.float32)
    assert _smallest_entries(sq, 2.6).tolist() == [True, False, True, True]

"""Coupled map lattices: the model (eqs 36/38), its Jacobian (eq 39), fixed points, pinning."""

import control
import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import fpd_control as fpd
from fpd_control.lattice import cml

# The paper's printed Jacobian (eq 42): a = 3, eps = 0.33, L = 5.
PAPER_A = np.array(
    [
        [-0.34, -0.33, 0.0, 0.0, -0.33],
        [-0.33, -0.34, -0.33, 0.0, 0.0],
        [0.0, -0.33, -0.34, -0.33, 0.0],
        [0.0, 0.0, -0.33, -0.34, -0.33],
        [-0.33, 0.0, 0.0, -0.33, -0.34],
    ]
)


def lattice_map(z, a, eps, Bu=0.0, kappa=0.0):
    """Eq (38) site by site, written independently of the package (explicit j-1, j+1)."""
    L = z.size
    a = np.broadcast_to(a, (L,))
    out = np.empty(L)
    for j in range(L):
        y = (1 - 2 * eps) * z[j] + eps * (z[(j - 1) % L] + z[(j + 1) % L])
        out[j] = a[j] * y * (1 - y)
    return out + Bu + kappa


def numerical_jacobian(fun, z, h=1e-6):
    cols = [(fun(z + h * e) - fun(z - h * e)) / (2 * h) for e in np.eye(z.size)]
    return np.array(cols).T


# ---------------------------------------------------------------------------------------------
# Jacobian


def test_jacobian_is_the_papers_matrix():
    A = fpd.cml_jacobian(5, 3.0, 0.33)
    # equal to the printed two-decimal matrix up to rounding of 1 - 2 * 0.33 (one ulp)
    np.testing.assert_allclose(A, PAPER_A, rtol=0, atol=1e-15)
    assert np.array_equal(np.round(A, 2), PAPER_A)
    # docs/mathematics.rst: eigenvalues -1 (uniform mode), -0.544 (twice), 0.194 (twice)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvalsh(A)), [-1.0, -0.5439, -0.5439, 0.1939, 0.1939], atol=1e-4
    )


@settings(max_examples=40, deadline=None)
@given(L=st.integers(1, 40), a=st.floats(0.5, 4.0), eps=st.floats(0.0, 0.5))
def test_jacobian_eigenvalues(L, a, eps):
    alpha = 2.0 - a
    k = np.arange(L)
    expected = np.sort(alpha * (1 - 4 * eps * np.sin(np.pi * k / L) ** 2))
    got = np.sort(np.linalg.eigvalsh(fpd.cml_jacobian(L, a, eps)))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), L=st.integers(1, 30), hetero=st.booleans())
def test_sparse_equals_dense(seed, L, hetero):
    rng = np.random.default_rng(seed)
    a = rng.uniform(3.5, 3.6, L) if hetero else rng.uniform(0.5, 4.0)
    eps = rng.uniform(0, 0.5)
    at = rng.uniform(0, 1, L)
    for kw in ({}, {"at": at}):
        dense = fpd.cml_jacobian(L, a, eps, **kw)
        sparse = fpd.cml_jacobian(L, a, eps, sparse=True, **kw)
        assert scipy.sparse.isspmatrix_csr(sparse) or scipy.sparse.issparse(sparse)
        assert sparse.nnz <= 3 * L
        np.testing.assert_array_equal(sparse.toarray(), dense)


def test_sparse_jacobian_is_O_L():
    A = fpd.cml_jacobian(100_000, 3.9, 0.33, sparse=True)
    assert A.shape == (100_000, 100_000) and A.nnz == 300_000
    assert A.data.nbytes + A.indices.nbytes + A.indptr.nbytes < 5_000_000


@pytest.mark.parametrize("L", [1, 2, 3, 7])
def test_small_rings_sum_coinciding_neighbours(L):
    # for L <= 2 the two neighbours of a site coincide; the map and the Jacobian agree
    a, eps = 3.3, 0.2
    z = fpd.cml_fixed_point(a) * np.ones(L)
    num = numerical_jacobian(lambda v: lattice_map(v, a, eps), z)
    np.testing.assert_allclose(fpd.cml_jacobian(L, a, eps), num, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# fixed points


def test_fixed_point_scalar_and_array():
    assert fpd.cml_fixed_point(4.0) == 0.75
    assert isinstance(fpd.cml_fixed_point(3), float)
    np.testing.assert_array_equal(fpd.cml_fixed_point(np.array([2.0, 4.0])), [0.5, 0.75])


@pytest.mark.parametrize("a", [3.0, 3.9, 4.0, 2.5])
def test_homogeneous_fixed_point_is_fixed(a):
    z = np.full(6, fpd.cml_fixed_point(a))
    np.testing.assert_allclose(lattice_map(z, a, 0.33), z, rtol=0, atol=1e-15)


def test_heterogeneous_fixed_point_is_fixed():
    a = np.random.default_rng(0).uniform(3.8, 3.95, 50)
    z = fpd.cml_fixed_point(a, eps=0.33)
    np.testing.assert_allclose(lattice_map(z, a, 0.33), z, rtol=0, atol=1e-13)
    assert np.max(np.abs(z - (1 - 1 / a))) > 1e-3  # not the per-site 1 - 1/a
    # without eps the per-site values; with homogeneous a the same point either way
    np.testing.assert_array_equal(fpd.cml_fixed_point(a), 1 - 1 / a)
    np.testing.assert_array_equal(
        fpd.cml_fixed_point(np.full(4, 3.9), 0.33), np.full(4, 1 - 1 / 3.9)
    )


def test_heterogeneous_jacobian_at_the_lattice_fixed_point():
    a = np.random.default_rng(1).uniform(3.7, 3.9, 12)
    z = fpd.cml_fixed_point(a, 0.33)
    A = fpd.cml_jacobian(12, a, 0.33)
    np.testing.assert_array_equal(A, fpd.cml_jacobian(12, a, 0.33, at=z))
    num = numerical_jacobian(lambda v: lattice_map(v, a, 0.33), z)
    np.testing.assert_allclose(A, num, atol=1e-8)


def _cyclic(diag, up, low, top, bottom):
    """The sparse cyclic tridiagonal matrix of the given diagonals and corners."""
    L = diag.size
    J = scipy.sparse.diags([low, diag, up], [-1, 0, 1], shape=(L, L), format="lil")
    J[0, L - 1], J[L - 1, 0] = top, bottom
    return J.tocsr()


@pytest.mark.parametrize("L", [3, 4, 5, 17, 400])
def test_cyclic_tridiagonal_solve_matches_the_sparse_lu(L):
    rng = np.random.default_rng(L)
    for scale in (1.0, 0.3):  # diagonally dominant, and not
        J = _cyclic(
            rng.uniform(1, 2, L) * rng.choice([-1, 1], L),
            scale * rng.standard_normal(L - 1),
            scale * rng.standard_normal(L - 1),
            rng.standard_normal(),
            rng.standard_normal(),
        )
        g = rng.standard_normal(L)
        x = cml.cyclic_tridiagonal_solve(J, g)
        expected = scipy.sparse.linalg.spsolve(J.tocsc(), g)
        np.testing.assert_allclose(x, expected, rtol=1e-10, atol=1e-12)


def test_cyclic_tridiagonal_solve_with_a_singular_band():
    # the cyclic shift: its tridiagonal part is singular, the matrix a permutation
    L = 8
    J = _cyclic(np.zeros(L), np.ones(L - 1), np.zeros(L - 1), 0.0, 1.0)
    g = np.arange(1.0, L + 1)
    np.testing.assert_allclose(J @ cml.cyclic_tridiagonal_solve(J, g), g, atol=1e-14)
    # a nearly singular band: Woodbury alone would lose the digits; the result is the LU's
    J = _cyclic(np.full(L, 1e-9), np.ones(L - 1), np.full(L - 1, 1e-9), 1e-9, 1.0)
    np.testing.assert_allclose(J @ cml.cyclic_tridiagonal_solve(J, g), g, rtol=1e-12)
    # a zero row: singular
    J = _cyclic(
        np.r_[1.0, 0.0, np.ones(L - 2)], np.r_[0.5, 0.0, np.zeros(L - 3)], np.zeros(L - 1), 0.2, 0.3
    )
    assert cml.cyclic_tridiagonal_solve(J, g) is None


def test_heterogeneous_fixed_point_at_scale_is_fixed():
    a = np.random.default_rng(0).uniform(3.6, 4.0, 20_000)
    z = fpd.cml_fixed_point(a, eps=0.33)
    np.testing.assert_allclose(lattice_map(z, a, 0.33), z, rtol=0, atol=1e-13)


def test_fixed_point_failure_is_reported():
    a = np.array([0.2, 2.1, 2.5, 0.1, 2.2])  # the branch from eps = 0 folds near 0.011
    with pytest.raises(fpd.FPDValueError, match=r"no fixed point.*branch ends near eps"):
        fpd.cml_fixed_point(a, 0.4)
    with pytest.raises(fpd.FPDValueError, match="no fixed point"):
        fpd.cml_jacobian(5, a, 0.4)
    sys = fpd.coupled_map_lattice(5, a, 0.4)  # the model itself exists
    assert sys.fixed_point is None


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_continued_fixed_point_is_fixed(seed):
    rng = np.random.default_rng(seed)
    L = int(rng.integers(3, 15))
    a, eps = rng.uniform(3.0, 4.0, L), rng.uniform(0, 0.5)
    try:
        z = fpd.cml_fixed_point(a, eps)
    except fpd.FPDValueError:
        return  # a fold before eps: reported, fine
    np.testing.assert_allclose(lattice_map(z, a, eps), z, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "a, exc, match",
    [
        (0.0, fpd.FPDValueError, "non-zero"),
        (np.nan, fpd.FPDValueError, "finite"),
        (np.ones((2, 2)), fpd.FPDDimensionError, "1-D"),
        ("x", fpd.FPDArgumentError, "real"),
        (np.array([]), fpd.FPDDimensionError, "empty"),
        ([[1.0, 2.0], [3.0]], fpd.FPDArgumentError, "a must be .* got a ragged list"),
        (None, fpd.FPDArgumentError, "a must be a real number .* got None"),
    ],
)
def test_fixed_point_errors(a, exc, match):
    with pytest.raises(exc, match=match):
        fpd.cml_fixed_point(a)


# ---------------------------------------------------------------------------------------------
# the NonlinearIOSystem


def test_lattice_system_structure():
    sys = fpd.coupled_map_lattice(5, 3.9, 0.33, noise_cov=1e-3, actuators=[0, 4], name="cml")
    assert isinstance(sys, control.NonlinearIOSystem)
    assert sys.dt == 1 and sys.nstates == 5 and sys.noutputs == 5 and sys.ninputs == 7
    assert sys.input_labels == ["u[0]", "u[1]"] + [f"kappa[{j}]" for j in range(5)]
    assert sys.state_labels == [f"z[{j}]" for j in range(5)] == sys.output_labels
    assert sys.name == "cml" and sys.nsites == 5 and sys.eps == 0.33
    np.testing.assert_array_equal(sys.a, np.full(5, 3.9))
    np.testing.assert_array_equal(sys.actuators, fpd.pinning_matrix(5, [0, 4]))
    np.testing.assert_array_equal(sys.noise_cov, np.full(5, 1e-3))
    np.testing.assert_array_equal(sys.fixed_point, np.full(5, 1 - 1 / 3.9))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31), hetero=st.booleans())
def test_update_is_the_map(seed, hetero):
    rng = np.random.default_rng(seed)
    L = int(rng.integers(3, 12))
    a = rng.uniform(3.0, 4.0, L) if hetero else float(rng.uniform(3.0, 4.0))
    eps = rng.uniform(0, 0.5)
    Bmat = rng.standard_normal((L, 2))
    sys = fpd.coupled_map_lattice(L, a, eps, actuators=Bmat)
    z, u, kappa = rng.uniform(0, 1, L), rng.standard_normal(2), 0.01 * rng.standard_normal(L)
    got = sys.updfcn(0, z, np.concatenate([u, kappa]), sys.params)
    np.testing.assert_allclose(got, lattice_map(z, a, eps, Bmat @ u, kappa), rtol=0, atol=1e-14)
    # outputs are the states
    np.testing.assert_array_equal(sys.output(0, z, np.zeros(sys.ninputs)), z)


def test_update_through_input_output_response():
    sys = fpd.coupled_map_lattice(4, 3.9, 0.33, actuators=[1])
    T = np.arange(4)
    U = np.zeros((5, 4))
    U[0] = 0.1
    z0 = np.array([0.2, 0.4, 0.6, 0.8])
    resp = control.input_output_response(sys, T, U, X0=z0)
    z = z0
    for t in range(3):
        z = lattice_map(z, 3.9, 0.33, np.array([0, 0.1, 0, 0]))
        np.testing.assert_allclose(resp.outputs[:, t + 1], z, atol=1e-15)


@pytest.mark.parametrize("a", [3.0, 3.9, "hetero"])
def test_numerical_jacobian_of_the_system(a):
    L, eps = 6, 0.33
    if a == "hetero":
        a = np.linspace(3.75, 3.95, L)
    sys = fpd.coupled_map_lattice(L, a, eps, actuators=[0])
    w = np.zeros(sys.ninputs)
    num = numerical_jacobian(lambda z: sys.updfcn(0, z, w, sys.params), sys.fixed_point)
    np.testing.assert_allclose(num, fpd.cml_jacobian(L, a, eps), rtol=0, atol=1e-8)


def test_fixed_point_of_the_system_is_fixed():
    for a in (3.9, np.linspace(3.8, 3.9, 8)):
        sys = fpd.coupled_map_lattice(8, a, 0.33)
        z = sys.fixed_point
        np.testing.assert_allclose(sys.updfcn(0, z, np.zeros(8), sys.params), z, atol=1e-13)


def test_params_override():
    sys = fpd.coupled_map_lattice(3, 3.9, 0.33)
    z = np.array([0.1, 0.5, 0.9])
    got = sys.updfcn(0, z, np.zeros(3), {"a": 2.0, "eps": 0.0})
    np.testing.assert_allclose(got, 2.0 * z * (1 - z))


def test_actuators_forms():
    B = fpd.pinning_matrix(6, [1, 3])
    dense = fpd.coupled_map_lattice(6, 3.9, 0.33, actuators=B)
    sparse = fpd.coupled_map_lattice(6, 3.9, 0.33, actuators=scipy.sparse.csr_matrix(B))
    sites = fpd.coupled_map_lattice(6, 3.9, 0.33, actuators=[1, 3])
    single = fpd.coupled_map_lattice(6, 3.9, 0.33, actuators=2)
    assert scipy.sparse.issparse(sparse.actuators)
    np.testing.assert_array_equal(sites.actuators, B)
    assert single.actuators.shape == (6, 1) and single.actuators[2, 0] == 1
    none = fpd.coupled_map_lattice(6, 3.9, 0.33)
    assert none.actuators.shape == (6, 0) and none.ninputs == 6
    z, w = np.linspace(0.1, 0.9, 6), np.r_[0.3, -0.2, np.zeros(6)]
    np.testing.assert_allclose(
        dense.updfcn(0, z, w, dense.params), sparse.updfcn(0, z, w, sparse.params), atol=1e-15
    )


def test_noise_cov_forms():
    L = 4
    assert fpd.coupled_map_lattice(L, 3.9, 0.33).noise_cov is None
    np.testing.assert_array_equal(
        fpd.coupled_map_lattice(L, 3.9, 0.33, noise_cov=[1, 2, 3, 4]).noise_cov, [1, 2, 3, 4]
    )
    S = np.eye(L) + 0.1
    np.testing.assert_array_equal(fpd.coupled_map_lattice(L, 3.9, 0.33, noise_cov=S).noise_cov, S)
    diag = fpd.coupled_map_lattice(L, 3.9, 0.33, noise_cov=scipy.sparse.identity(L) * 2.0)
    np.testing.assert_array_equal(diag.noise_cov, np.full(L, 2.0))


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(L=0), fpd.FPDValueError, "positive integer"),
        (dict(L=2.5), fpd.FPDArgumentError, "positive integer"),
        (dict(L=True), fpd.FPDArgumentError, "positive integer"),
        (dict(a=[3.0, 3.9]), fpd.FPDDimensionError, r"a must be \(5,\)"),
        (dict(a=0.0), fpd.FPDValueError, "non-zero"),
        (dict(a=True), fpd.FPDArgumentError, "a must be"),
        (dict(eps=np.inf), fpd.FPDArgumentError, "eps must be a real number, got inf"),
        (dict(eps=[0.1, 0.2]), fpd.FPDArgumentError, r"eps must be a real number, got \[0.1"),
        (dict(eps="x"), fpd.FPDArgumentError, "eps must be a real"),
        (dict(noise_cov=-1.0), fpd.FPDValueError, "non-negative"),
        (dict(noise_cov=np.ones((5, 5))), fpd.FPDValueError, "positive definite"),
        (dict(noise_cov=np.eye(4)), fpd.FPDDimensionError, r"noise_cov must be \(5, 5\)"),
        (dict(noise_cov=scipy.sparse.identity(4)), fpd.FPDDimensionError, "noise_cov"),
        (dict(actuators=[0, 5]), fpd.FPDValueError, r"actuators \(pinned sites\) must be in 0..4"),
        (dict(actuators=[[0, 1], [2]]), fpd.FPDArgumentError, "actuators must be .* got a ragged"),
        (dict(actuators="ab"), fpd.FPDArgumentError, r"actuators \(pinned sites\) must be integer"),
        (dict(name=5), fpd.FPDArgumentError, "name must be None or a str, got int"),
        (dict(a=None), fpd.FPDArgumentError, "a must be a real number"),
        (dict(a=[[3.0, 3.9], [3.0]]), fpd.FPDArgumentError, "a must be .* got a ragged list"),
        (dict(a=np.full((5, 1), 3.0)), fpd.FPDDimensionError, r"a must be a scalar or 1-D \(5,\)"),
        (dict(eps="0.3"), fpd.FPDArgumentError, "eps must be a real number"),
        (dict(eps=None), fpd.FPDArgumentError, "eps must be a real number, got None"),
        (dict(actuators=np.ones((4, 1))), fpd.FPDDimensionError, r"actuators must be \(5, \?\)"),
        (
            dict(actuators=scipy.sparse.csr_matrix(np.ones((4, 1)))),
            fpd.FPDDimensionError,
            "actuators",
        ),
        (dict(actuators=np.full((5, 1), np.nan)), fpd.FPDValueError, "finite"),
    ],
)
def test_lattice_errors(kwargs, exc, match):
    args = dict(L=5, a=3.9, eps=0.33)
    args.update(kwargs)
    L, a, eps = args.pop("L"), args.pop("a"), args.pop("eps")
    with pytest.raises(exc, match=match):
        fpd.coupled_map_lattice(L, a, eps, **args)


def test_jacobian_errors():
    with pytest.raises(fpd.FPDDimensionError, match=r"at must be \(5,\)"):
        fpd.cml_jacobian(5, 3.9, 0.33, at=np.zeros(4))
    with pytest.raises(fpd.FPDArgumentError, match="positive integer"):
        fpd.cml_jacobian("5", 3.9, 0.33)
    for a in (np.full((5, 1), 3.0), np.full((1, 5), 3.0)):  # only a scalar or (L,)
        with pytest.raises(fpd.FPDDimensionError, match=r"a must be a scalar or 1-D \(5,\)"):
            fpd.cml_jacobian(5, a, 0.33)
    with pytest.raises(fpd.FPDArgumentError, match="at must be a vector of real numbers"):
        fpd.cml_jacobian(5, 3.9, 0.33, at=[[1.0], [1.0, 2.0]])
    with pytest.raises(fpd.FPDArgumentError, match="eps must be a real number"):
        fpd.cml_jacobian(5, 3.9, "0.33")


# ---------------------------------------------------------------------------------------------
# pinning


def test_pinning_matrix():
    B = fpd.pinning_matrix(5, [0, 4])
    expected = np.zeros((5, 2))
    expected[0, 0] = expected[4, 1] = 1.0
    np.testing.assert_array_equal(B, expected)
    Bs = fpd.pinning_matrix(5, np.array([4, 0]), sparse=True)
    assert scipy.sparse.issparse(Bs)
    np.testing.assert_array_equal(Bs.toarray(), expected[:, ::-1])


@pytest.mark.parametrize(
    "sites, exc, match",
    [
        ([0, 0], fpd.FPDValueError, r"unique.*\[0\]"),
        ([5], fpd.FPDValueError, r"in 0..4"),
        ([-1], fpd.FPDValueError, r"in 0..4"),
        ([], fpd.FPDValueError, "at least one"),
        ([0.5], fpd.FPDArgumentError, "integer"),
        ([True], fpd.FPDArgumentError, "integer"),
        ([[0, 1]], fpd.FPDArgumentError, "1-D"),
        (["a"], fpd.FPDArgumentError, "integer"),
    ],
)
def test_pinning_errors(sites, exc, match):
    with pytest.raises(exc, match=match):
        fpd.pinning_matrix(5, sites)

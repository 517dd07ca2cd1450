"""Stochastic coupled map lattices (paper §IV): the nonlinear model and its linearisation.

The logistic coupled map lattice with periodic boundary, pinned or broadcast actuators and
additive noise (Herzallah, eqs 36-38),

``z_{t+1}^j = f_j((1 - 2 eps) z_t^j + eps (z_t^{j-1} + z_t^{j+1})) + (B u_t)_j + kappa_{t+1}^j``,

``f_j(y) = a_j y (1 - y)``, sites ``j = 0 .. L-1`` with ``z^{j+L} = z^j``. Its homogeneous fixed
point is ``z* = 1 - 1/a`` and its Jacobian there is eq (39). The lattice is chaotic for
``3.57 < a <= 4`` (the paper's §IV-A); ``a = 3``, the paper's example, is the period-doubling
point, where the Jacobian's uniform mode has eigenvalue ``-1``. The closed-loop simulation
under FPD controllers is in :mod:`fpd_control.lattice.closed_loop`.

References
----------
R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
Systems", §IV (eqs 36-42).
"""

import warnings

import control
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..errors import FPDArgumentError, FPDDimensionError, FPDValueError
from ..numerics.validation import (
    as_bool,
    as_index_array,
    as_int,
    as_matrix,
    as_node_covariance,
    as_real,
    as_sparse_matrix,
    as_vector,
    check_memory,
    ndim_of,
)

__all__ = ["coupled_map_lattice", "cml_jacobian", "cml_fixed_point", "pinning_matrix"]


# ---------------------------------------------------------------------------------------------
# Validation helpers


def _as_size(L, name="L", *, bytes_per_site=None, what=None, memory_limit=None):
    """The number of sites, and (with ``bytes_per_site``) a refusal of lattices whose arrays
    would exceed the memory budget, before anything of size ``L`` is allocated."""
    L = as_int(L, name, minimum=1, expected="a positive integer (number of sites)")
    if bytes_per_site is not None:
        check_memory(L * bytes_per_site, f"{what} with L = {L} sites", memory_limit)
    return L


def _as_a(a, L):
    """``a`` (scalar or (L,)) -> finite, non-zero (L,) array."""
    if a is None or isinstance(a, (bool, np.bool_)):
        raise FPDArgumentError(f"a must be a real number or an array of one per site, got {a!r}")
    ndim = ndim_of(a)
    if ndim is None:
        raise FPDArgumentError(
            f"a must be a real number or a 1-D array of one per site, got "
            f"a ragged {type(a).__name__}"
        )
    if ndim > 1:
        raise FPDDimensionError(
            f"a must be a scalar or 1-D ({L},) (one value per site), got shape {np.shape(a)}"
        )
    a = as_vector(a, "a", L)
    if np.any(a == 0):
        raise FPDValueError(
            "a must be non-zero (the fixed point is 1 - 1/a), got a = 0 at "
            f"site(s) {np.flatnonzero(a == 0).tolist()[:10]}"
        )
    return a


def _site_indices(sites, L, name="sites"):
    """Validated 1-D integer array of unique sites in ``0 .. L-1``."""
    return as_index_array(sites, name, L)


def _coupling(L, eps, row_scale, sparse):
    """``diag(row_scale) @ C`` with ``C = (1 - 2 eps) I + eps (cyclic shifts)``; duplicates
    (L <= 2, where both neighbours coincide) are summed."""
    i = np.arange(L)
    rows = np.concatenate([i, i, i])
    cols = np.concatenate([i, (i - 1) % L, (i + 1) % L])
    vals = np.concatenate([row_scale * (1.0 - 2.0 * eps), row_scale * eps, row_scale * eps])
    if sparse:
        return scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(L, L)).tocsr()
    A = np.zeros((L, L))
    np.add.at(A, (rows, cols), vals)
    return A


def diffusive_coupling(z, eps):
    """``(1 - 2 eps) z + eps (z^{j-1} + z^{j+1})`` along the last axis (periodic)."""
    return (1.0 - 2.0 * eps) * z + eps * (np.roll(z, 1, axis=-1) + np.roll(z, -1, axis=-1))


# ---------------------------------------------------------------------------------------------
# Public functions


def cml_fixed_point(a, eps=None):
    """Fixed point of the logistic map, or of a heterogeneous coupled map lattice.

    Parameters
    ----------
    a : float or (L,) array_like
        Logistic parameter(s) ``a`` of ``f(z) = a z (1 - z)`` (finite, non-zero).
    eps : float, optional
        Coupling strength, in [0, 1]. Only needed when ``a`` differs between sites: then the
        coupled lattice's fixed point is not ``1 - 1/a_j`` site by site, and it is computed
        by Newton's method (see Notes).

    Returns
    -------
    zstar : float or (L,) ndarray
        ``1 - 1/a`` (a float for scalar ``a``), or the lattice's fixed point for per-site ``a``
        with ``eps`` given.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``a`` not real, not 1-D, zero, NaN/Inf; ``eps`` not a finite scalar; Newton's method
        found no fixed point near ``1 - 1/a``.

    Notes
    -----
    ``z* = f(z*)`` gives ``z* = 1 - 1/a`` (paper §IV-A). A homogeneous state is a fixed point of
    the coupled lattice, because the coupling ``(1 - 2 eps) z^j + eps (z^{j-1} + z^{j+1})``
    maps it to itself. With per-site ``a_j`` the lattice's fixed point solves
    ``f_j((C z)_j) = z_j`` with ``C`` the coupling matrix of eq (39). It is computed by
    continuation in the coupling: at coupling 0 the sites are independent and
    ``z_j = 1 - 1/a_j`` is exact; the coupling is raised to ``eps`` in steps (one step when
    the values of ``a`` are close), each solved by damped Newton (Jacobian
    ``diag(a_j (1 - 2 (C z)_j)) C - I``, sparse solves, O(L)) to a residual below ``1e-13``.
    If the branch ends (a Jacobian eigenvalue reaches 1) before ``eps``, there is no such
    fixed point and :class:`FPDValueError` is raised.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", §IV-A (the homogeneous steady state ``z* = 1 - 1/a``).

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> fpd.cml_fixed_point(4.0)
    0.75
    >>> a = np.array([3.8, 3.9, 3.85, 3.95])
    >>> z = fpd.cml_fixed_point(a, eps=0.33)
    >>> y = 0.34 * z + 0.33 * (np.roll(z, 1) + np.roll(z, -1))
    >>> bool(np.allclose(a * y * (1 - y), z, atol=1e-13, rtol=0))
    True
    """
    ndim = ndim_of(a)
    if ndim is None:
        raise FPDArgumentError(
            f"a must be a real number or a 1-D array of one per site, got "
            f"a ragged {type(a).__name__}"
        )
    scalar = ndim == 0
    if not scalar and ndim != 1:
        raise FPDDimensionError(
            f"a must be a scalar or 1-D (one value per site), got shape {np.shape(a)}"
        )
    L = 1 if scalar else len(a)
    if L == 0:
        raise FPDDimensionError("a must not be empty")
    a_vec = _as_a(a, L)
    zstar = 1.0 - 1.0 / a_vec
    if scalar:
        return float(zstar[0])
    if eps is None or np.all(a_vec == a_vec[0]):
        if eps is not None:
            as_real(eps, "eps", 0.0, 1.0)
        return zstar
    return _lattice_fixed_point(a_vec, as_real(eps, "eps", 0.0, 1.0), zstar)


def _newton(a, C, eye, z, tol, max_iter):
    """Damped Newton for ``f(C z) = z`` from ``z``; the solution or ``None``."""

    def residual(v):
        y = C @ v
        return a * y * (1.0 - y) - v, y

    g, y = residual(z)
    norm = np.linalg.norm(g)
    for _ in range(max_iter):
        if np.max(np.abs(g)) <= tol:
            return z
        J = (scipy.sparse.diags(a * (1.0 - 2.0 * y)) @ C - eye).tocsr()
        step = cyclic_tridiagonal_solve(J, g)
        if step is None:
            return None
        if not np.all(np.isfinite(step)):
            return None
        lam = 1.0  # backtracking on ||g||
        while lam >= 1.0 / 64:
            z_new = z - lam * step
            g_new, y_new = residual(z_new)
            norm_new = np.linalg.norm(g_new)
            if norm_new < (1.0 - 1e-4 * lam) * norm or np.max(np.abs(g_new)) <= tol:
                break
            lam /= 2
        else:
            return None
        z, g, y, norm = z_new, g_new, y_new, norm_new
    return z if np.max(np.abs(g)) <= tol else None


def cyclic_tridiagonal_solve(J, g):
    """``J^-1 g`` for a sparse cyclic tridiagonal ``J`` (the Newton matrices of the lattice:
    nonzeros on the three central diagonals and the corners ``(0, L-1)``, ``(L-1, 0)``);
    ``None`` when ``J`` is singular.

    The tridiagonal part ``T`` by a banded LU (``O(L)``, ~30x faster than a sparse LU at
    ``L = 10^6``), the corners by the Sherman-Morrison-Woodbury formula
    ``J^-1 = T^-1 - T^-1 U (I + W' T^-1 U)^-1 W' T^-1`` with ``U = [e_0, e_{L-1}]``; the
    sparse LU whenever ``T`` is singular or the result fails its backward-error check (the
    formula is unstable when ``T`` is nearly singular but ``J`` is not).
    """
    L = J.shape[0]
    if L >= 4:
        ab = np.zeros((3, L))
        ab[0, 1:], ab[1], ab[2, :-1] = J.diagonal(1), J.diagonal(0), J.diagonal(-1)
        top, bottom = J[0, L - 1], J[L - 1, 0]
        rhs = np.zeros((L, 3))
        rhs[:, 0], rhs[0, 1], rhs[-1, 2] = g, 1.0, 1.0
        try:
            with np.errstate(all="ignore"):
                Y = scipy.linalg.solve_banded((1, 1), ab, rhs, check_finite=False)
                # W' X = [top X[L-1], bottom X[0]]: the corners' rows of U W'
                S = np.eye(2) + np.array([top * Y[-1, 1:], bottom * Y[0, 1:]])
                x = Y[:, 0] - Y[:, 1:] @ np.linalg.solve(S, [top * Y[-1, 0], bottom * Y[0, 0]])
                scale = abs(J) @ np.abs(x) + np.abs(g)
                backward = np.max(np.abs(J @ x - g) / np.maximum(scale, np.finfo(float).tiny))
            if backward <= 1e-13:
                return x
        except (np.linalg.LinAlgError, ValueError):
            pass
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MatrixRankWarning: checked below
        try:
            x = scipy.sparse.linalg.spsolve(J.tocsc(), g)
        except (RuntimeError, ValueError):  # pragma: no cover - singular factor
            return None
    return x if np.all(np.isfinite(x)) else None


def _lattice_fixed_point(a, eps, z0, tol=1e-13, max_iter=30):
    """Fixed point of the heterogeneous lattice, continued in the coupling from the uncoupled
    lattice (coupling 0, where ``z0 = 1 - 1/a`` is exact) to ``eps``."""
    L = a.size
    eye = scipy.sparse.identity(L, format="csr")
    z, s, ds = z0.copy(), 0.0, 1.0
    while s < 1.0:
        s_next = min(1.0, s + ds)
        C = _coupling(L, s_next * eps, np.ones(L), sparse=True)
        z_next = _newton(a, C, eye, z, tol, max_iter)
        if z_next is not None:
            z, s = z_next, s_next
            ds = min(2 * ds, 1.0)
        elif ds > 1.0 / 256:
            ds /= 4
        else:
            raise FPDValueError(
                "a: no fixed point of the heterogeneous lattice could be continued from the "
                f"per-site fixed points 1 - 1/a (coupling 0) to eps = {eps}: the branch ends "
                f"near eps = {s * eps:.4g} (a Jacobian eigenvalue reaches 1); the per-site "
                "values of a differ too much for this coupling"
            )
    return z


def cml_jacobian(L, a, eps, *, at=None, sparse=False, memory_limit=None):
    """Jacobian of the coupled map lattice (eq 39), dense or ``scipy.sparse``.

    Parameters
    ----------
    L : int
        Number of sites (periodic boundary).
    a : float or (L,) array_like
        Logistic parameter, one for all sites or one per site.
    eps : float
        Coupling strength, in [0, 1].
    at : (L,) array_like, optional
        State ``z`` at which to linearise. Default: the lattice's fixed point,
        ``cml_fixed_point(a, eps)`` (``1 - 1/a`` for homogeneous ``a``).
    sparse : bool
        Return a ``scipy.sparse`` CSR matrix (3 L stored entries, O(L) memory, for large
        lattices) instead of a dense (L, L) array.
    memory_limit : int, optional
        Budget in bytes (default 4 GiB): about ``8 L^2`` bytes dense, ``120 L`` sparse
        (with the work arrays); a larger lattice is refused before anything is allocated.

    Returns
    -------
    A : (L, L) ndarray or scipy.sparse.csr_matrix
        ``A = diag(d) C`` with ``C = (1 - 2 eps) I + eps (S + S')`` (``S`` the cyclic shift)
        and ``d_j = f_j'((C z)_j) = a_j (1 - 2 (C z)_j)``.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Bad ``L``, ``a`` (not a scalar or (L,)), ``eps``, ``at`` or ``sparse`` (not ``True``
        or ``False``); no fixed point (heterogeneous ``a``).
    SizeLimitError
        The matrix would exceed ``memory_limit``.

    Notes
    -----
    With ``x = z - z*`` the lattice linearises to ``x' = A x + B u + kappa`` (eq 39). At the
    homogeneous fixed point ``(C z*)_j = z* = 1 - 1/a``, so every row is scaled by
    ``alpha = f'(z*) = 2 - a`` (computed exactly so), and at ``a = 3``, ``eps = 0.33``,
    ``L = 5`` ``A`` is the matrix the paper prints after eq (42): ``-0.34`` on the diagonal
    and ``-0.33`` on the cyclic off-diagonals. Its eigenvalues are
    ``alpha (1 - 4 eps sin^2(pi k / L))``, ``k = 0 .. L-1``.

    With per-site ``a_j`` the sites' fixed points ``1 - 1/a_j`` differ, so the homogeneous
    state is no longer a fixed point of the lattice; the default then linearises at the true
    fixed point of the heterogeneous lattice (Newton's method, see :func:`cml_fixed_point`),
    where ``d_j = a_j (1 - 2 (C z*)_j)`` is close to, but not equal to, ``2 - a_j``.
    For ``L <= 2`` both neighbours of a site coincide and their couplings add.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", eq (39) and the matrix after eq (42).

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> A = fpd.cml_jacobian(5, 3.0, 0.33)
    >>> print(np.round(A[0], 2))
    [-0.34 -0.33  0.    0.   -0.33]
    >>> As = fpd.cml_jacobian(100_000, 3.9, 0.33, sparse=True)
    >>> As.nnz == 300_000
    True
    """
    L = _as_size(L)
    sparse = as_bool(sparse, "sparse")
    check_memory(
        L * (120 + (0 if sparse else 8 * L)),  # CSR + work, or dense
        f"cml_jacobian(L={L}, sparse={sparse})",
        memory_limit,
    )
    a = _as_a(a, L)
    eps = as_real(eps, "eps", 0.0, 1.0)
    if at is None:
        if np.all(a == a[0]):
            d = 2.0 - a  # f'(1 - 1/a) = 2 - a, exactly
        else:
            y = diffusive_coupling(_lattice_fixed_point(a, eps, 1.0 - 1.0 / a), eps)
            d = a * (1.0 - 2.0 * y)
    else:
        y = diffusive_coupling(as_vector(at, "at", L), eps)
        d = a * (1.0 - 2.0 * y)  # f_j'(y_j) = a_j (1 - 2 y_j)
    return _coupling(L, eps, d, sparse)


def pinning_matrix(L, sites, *, sparse=False, memory_limit=None):
    """Input matrix of pinning control: one actuator on each listed site (eq 38).

    Parameters
    ----------
    L : int
        Number of sites.
    sites : sequence of int
        Distinct pinned sites, 0-based (the paper's nodes 1 and 5 are ``[0, 4]``).
    sparse : bool
        Return a ``scipy.sparse`` CSR matrix instead of a dense array.
    memory_limit : int, optional
        Budget in bytes (default 4 GiB): ``8 L len(sites)`` dense, ``8 L`` sparse (the CSR
        row pointers).

    Returns
    -------
    B : (L, len(sites)) ndarray or scipy.sparse.csr_matrix
        ``B[sites[k], k] = 1``, zero elsewhere (``B_jm = sum_k delta(m - k) delta(j - j_k)``
        in the notation of the paper's eq (39)).

    Raises
    ------
    FPDArgumentError
        ``L`` not an integer, ``sites`` not integers, ``sparse`` not ``True`` or ``False``.
    FPDValueError
        ``sites`` empty, out of range or repeated.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", eq (38) and the matrix ``B`` after eq (42).

    Examples
    --------
    >>> import fpd_control as fpd
    >>> B = fpd.pinning_matrix(5, [0, 4])
    >>> B.shape
    (5, 2)
    >>> bool(B[0, 0] == B[4, 1] == 1.0 and B.sum() == 2.0)
    True
    """
    L = _as_size(L)
    idx = _site_indices(sites, L)
    sparse = as_bool(sparse, "sparse")
    check_memory(
        8 * (L + 1) if sparse else 8 * L * idx.size,  # CSR row pointers | dense
        f"pinning_matrix(L={L}, sparse={sparse})",
        memory_limit,
    )
    k = np.arange(idx.size)
    if sparse:
        return scipy.sparse.csr_matrix((np.ones(idx.size), (idx, k)), shape=(L, idx.size))
    B = np.zeros((L, idx.size))
    B[idx, k] = 1.0
    return B


def _actuator_matrix(actuators, L):
    """``None`` | sites | (L, m) matrix (dense or sparse) -> (L, m) ndarray or CSR."""
    if actuators is None:
        return np.zeros((L, 0))
    if scipy.sparse.issparse(actuators):
        return as_sparse_matrix(actuators, "actuators", (L, None))
    ndim = ndim_of(actuators)
    if ndim is None:
        raise FPDArgumentError(
            "actuators must be a sequence of site indices or an (L, m) "
            f"matrix, got a ragged {type(actuators).__name__}"
        )
    if ndim <= 1:
        sites = actuators if ndim == 1 else [actuators]
        idx = _site_indices(sites, L, "actuators (pinned sites)")
        return pinning_matrix(L, idx)
    return as_matrix(actuators, "actuators", (L, None))


def _noise_cov(noise_cov, L):
    """``None`` | variance | (L,) variances | (L, L) SPD, dense or sparse -> None, (L,) or
    (L, L) ndarray; zero variances switch the noise off, a sparse diagonal gives variances."""
    if noise_cov is None:
        return None
    return as_node_covariance(
        noise_cov, "noise_cov", L, allow_zero=True, spd=True, keep_sparse=False
    )[1]


def coupled_map_lattice(L, a, eps, *, noise_cov=None, actuators=None, name=None, memory_limit=None):
    """The stochastic logistic coupled map lattice as a ``control.NonlinearIOSystem``.

    Parameters
    ----------
    L : int
        Number of sites, periodic boundary.
    a : float or (L,) array_like
        Logistic parameter ``a`` of ``f(z) = a z (1 - z)``, one for all sites or one per site.
    eps : float
        Coupling strength, in [0, 1] (a convex combination of neighbours for
        ``0 <= eps <= 1/2``).
    noise_cov : float, (L,) or (L, L) array_like, optional
        Covariance of the additive noise ``kappa``: a variance for every site, per-site
        variances, or a full SPD matrix. Not used by the system itself (the noise enters as
        the inputs ``kappa``); stored for samplers such as
        :func:`fpd_control.lattice.closed_loop.simulate_lattice`. Default: no noise.
    actuators : sequence of int or (L, m) array_like or scipy.sparse, optional
        Pinned sites (as :func:`pinning_matrix`), or an actuator matrix ``B`` such as the
        per-subsystem broadcast actuators of :meth:`DistributedFPD.input_matrix`.
        Default: no control inputs.
    name : str, optional
        System name.
    memory_limit : int, optional
        Budget in bytes (default 4 GiB) for the per-site arrays and signal labels, about
        ``250 L`` bytes: larger lattices are refused before anything is allocated.

    Returns
    -------
    sys : control.NonlinearIOSystem
        Discrete time (``dt = 1``), states and outputs ``z[0] .. z[L-1]``, inputs the controls
        ``u[0] .. u[m-1]`` then the noise ``kappa[0] .. kappa[L-1]``; ``params`` holds
        ``{'a': (L,) ndarray, 'eps': float}`` (overridable per simulation, as usual in
        python-control). Extra attributes: ``a`` (L,), ``eps``, ``nsites`` (L), ``actuators``
        ((L, m) ndarray or CSR), ``noise_cov`` (None, (L,) variances or (L, L)) and
        ``fixed_point`` ((L,), :func:`cml_fixed_point` of ``a`` and ``eps``; ``None`` when a
        heterogeneous lattice has none).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Invalid ``L``, ``a`` (not a scalar or (L,)), ``eps``, ``noise_cov``, ``actuators``
        (e.g. ragged) or ``name`` (not ``None`` or a str).

    Notes
    -----
    The update is eqs (36)/(38) in the original coordinates ``z``:

    ``z_{t+1} = f((1 - 2 eps) z_t + eps (S z_t + S' z_t)) + B u_t + kappa_t``

    with ``S`` the cyclic shift. Input ``kappa_t`` is what eq (36) calls ``kappa_{t+1}``: the
    noise added in the step from ``t`` to ``t + 1``.

    References
    ----------
    R. Herzallah, "A Fully Probabilistic Decentralised Control Design for Complex Stochastic
    Systems", eqs (36)-(38).

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> sys = fpd.coupled_map_lattice(5, 3.9, 0.33, actuators=[0, 4])
    >>> sys.ninputs, sys.nstates, sys.dt
    (7, 5, 1)
    >>> z = sys.fixed_point
    >>> bool(np.allclose(sys.updfcn(0, z, np.zeros(7), sys.params), z))
    True
    """
    if name is not None and not isinstance(name, str):
        raise FPDArgumentError(f"name must be None or a str, got {type(name).__name__}")
    L = _as_size(L, bytes_per_site=250, what="coupled_map_lattice", memory_limit=memory_limit)
    a = _as_a(a, L)
    eps = as_real(eps, "eps", 0.0, 1.0)
    B = _actuator_matrix(actuators, L)
    m = B.shape[1]
    nc = _noise_cov(noise_cov, L)
    try:
        zstar = cml_fixed_point(a, eps)
    except FPDValueError:  # heterogeneous a without a fixed point: still a valid model
        zstar = None

    def update(t, z, w, params):
        a_ = params.get("a", a)
        eps_ = params.get("eps", eps)
        y = diffusive_coupling(z, eps_)
        znext = a_ * y * (1.0 - y) + w[m:]
        if m:
            znext = znext + B @ w[:m]
        return znext

    sys = control.nlsys(
        update,
        None,
        dt=1,
        name=name,
        inputs=[f"u[{k}]" for k in range(m)] + [f"kappa[{j}]" for j in range(L)],
        states=[f"z[{j}]" for j in range(L)],
        outputs=[f"z[{j}]" for j in range(L)],
        params={"a": a, "eps": eps},
    )
    sys.a, sys.eps, sys.nsites = a, eps, L
    sys.actuators, sys.noise_cov, sys.fixed_point = B, nc, zstar
    return sys

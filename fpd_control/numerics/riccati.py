"""Riccati solvers whose solutions are accurate and stabilising, or refused with the reason.

The numerical layer below the designs, as python-control keeps ``mateqn`` below ``statefbk``:
this module imports no design code; :mod:`fpd_control.design.fpd` and
:mod:`fpd_control.distributed.estimator` import it.

- :func:`solve_riccati`: one discrete algebraic Riccati equation (DARE) by
  :func:`control.dare`, with scaling, a fallback solver, Newton refinement and a residual check,
  so that a returned solution is accurate and stabilising, or a clear error says why not.
- :func:`solve_riccati_batched`: many small DAREs at once (stacks ``(N, n, n)``), by
  structure-preserving doubling or, from a previous solution, by Newton-Kleinman steps (the
  stacked iterations of :mod:`fpd_control.numerics.batched`), each result accepted by the
  same tests, the rest solved one by one by :func:`solve_riccati`.
- :func:`solve_stein_batched`: stacked Stein equations ``X = A' X A + W`` by doubling.
- :func:`check_stabilisable`: the PBH test, in any units of the pair.
- :func:`riccati_residual`, :func:`is_schur_stable` and :data:`STABILITY_MARGIN`: the
  acceptance tests every solution passes.

Every stack function also accepts complex (Hermitian) problems, which the spatially invariant
design of :func:`fpd_control.circulant_design` solves one per spatial frequency.
"""

import collections.abc
import dataclasses
import threading
import warnings

import control
import numpy as np
import scipy.linalg

from ..errors import (
    DesignError,
    FPDArgumentError,
    FPDDimensionError,
    FPDValueError,
    NotStabilizableError,
)
from .batched import (
    REFINE_TARGET,
    conj_transpose,
    hermitian_part,
    newton_kleinman_batched,
    relative_residual,
    riccati_gain,
    sda_doubling,
    stein_doubling,
    thin_matmul,
)
from .validation import (
    as_array,
    as_bool,
    as_int,
    as_labels,
    as_name,
    as_positive,
    as_real,
    check_option,
    ndim_of,
)

__all__ = [
    "solve_riccati",
    "solve_riccati_batched",
    "solve_stein_batched",
    "check_stabilisable",
    "riccati_residual",
    "is_schur_stable",
    "STABILITY_MARGIN",
    "RESIDUAL_TOL",
    "RICCATI_METHODS",
]

#: The Riccati solvers of :func:`control.dare` (``None``: slycot, then scipy).
RICCATI_METHODS = (None, "slycot", "scipy")

try:  # slycot is a dependency; keep the error translation importable without it
    from slycot.exceptions import SlycotError, SlycotWarning
except ImportError:  # pragma: no cover
    SlycotError = SlycotWarning = None

#: A closed loop counts as Schur stable when its spectral radius is at most
#: ``1 - STABILITY_MARGIN``. A mode with ``|lambda| = 1 - delta`` has a stationary variance
#: ``1 / (1 - |lambda|^2) ~ 1 / (2 delta)`` times its noise, 5e7 at the margin: loops closer
#: to the unit circle than that are numerically marginal (rounding in the eigenvalues of a
#: defective matrix alone is of order ``sqrt(eps) ~ 1.5e-8``), and are not accepted as stable.
STABILITY_MARGIN = 1e-8

#: A Riccati solution is accepted when its relative residual (:func:`riccati_residual`) is at
#: most this.
RESIDUAL_TOL = 1e-8

# Newton refinement takes at most _REFINE_STEPS steps towards a residual of REFINE_TARGET,
# far below RESIDUAL_TOL; doubling stops at a relative change below _SDA_TOL (quadratic
# convergence: the error is then far below rounding).
_REFINE_STEPS = 8
_SDA_TOL = 1e-12

# python-control's dare() (and our own code around it) changes the process-wide warning
# filters with warnings.catch_warnings(), which is not thread-safe: two threads interleaving
# their enter/exit leave filters changed for good. Every such region of this package holds
# this lock, so a threaded executor cannot corrupt the filters.
WARNINGS_LOCK = threading.RLock()

_SOLVER_ERRORS = tuple(
    e
    for e in (
        SlycotError,
        SlycotWarning,
        ArithmeticError,
        np.linalg.LinAlgError,
        ValueError,
        control.ControlArgument,
    )
    if e is not None
)


def _fmt_eig(lam):
    lam = complex(lam)
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam:.6g}"


def is_schur_stable(Acl, margin=STABILITY_MARGIN):
    """Whether ``max |eig(Acl)| <= 1 - margin``, and the spectral radius.

    Parameters
    ----------
    Acl : (n, n) array_like
        Closed-loop matrix, e.g. ``A - B K`` (dense, real or complex).
    margin : float
        Distance from the unit circle required, in [0, 1] (default
        :data:`STABILITY_MARGIN`).

    Returns
    -------
    stable : bool
        Whether ``rho <= 1 - margin``; ``False`` when ``Acl`` has NaN or Inf entries.
    rho : float
        ``max |eig(Acl)|`` (``inf`` for non-finite entries: not stable).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``Acl`` not a square array of numbers; ``margin`` not a number in [0, 1].

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.numerics.riccati import is_schur_stable
    >>> th = 0.3
    >>> rotation = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    >>> is_schur_stable(rotation)[0], is_schur_stable(0.5 * rotation)[0]
    (False, True)
    """
    Acl = as_array(Acl, "Acl", (None, None), complex_ok=True, finite=False, square=True)
    margin = as_real(margin, "margin", 0.0, 1.0)
    if not np.all(np.isfinite(Acl)):
        return False, float("inf")
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl)))) if Acl.size else 0.0
    return rho <= 1.0 - margin, rho


def riccati_residual(A, B, Q, R, P):
    """Relative residual of the DARE ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``.

    Parameters
    ----------
    A, B, Q, R, P : array_like
        One problem ``(n, n), (n, m), (n, n), (m, m), (n, n)`` or stacks with a leading axis
        ``N``; real or complex, NaN and Inf allowed (they give ``inf``).

    Returns
    -------
    float or (N,) ndarray
        ``||Q + A'PA - A'PB (R + B'PB)^-1 B'PA - P||_1 / max(||P||_1, ||Q||_1)`` (entrywise
        1-norms); ``inf`` where it is not finite.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        Arguments that are not arrays of numbers of consistent shapes.

    Examples
    --------
    >>> import numpy as np, control
    >>> from fpd_control.numerics.riccati import riccati_residual
    >>> A, B = np.array([[1.2, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    >>> P, _, _ = control.dare(A, B, np.eye(2), np.eye(1))
    >>> bool(riccati_residual(A, B, np.eye(2), np.eye(1), P) < 1e-12)
    True
    """
    dims = 3 if ndim_of(A) == 3 else 2  # a stack, or one problem
    A = as_array(A, "A", (None,) * dims, complex_ok=True, finite=False, square=True)
    lead, n = A.shape[:-2], A.shape[-1]
    B = as_array(B, "B", lead + (n, None), complex_ok=True, finite=False)
    m = B.shape[-1]
    Q, R, P = (
        as_array(X, name, lead + shape, complex_ok=True, finite=False)
        for X, name, shape in ((Q, "Q", (n, n)), (R, "R", (m, m)), (P, "P", (n, n)))
    )
    return relative_residual(A, B, Q, R, P)


def solve_stein_batched(A, W, *, tol=1e-14, max_iter=60):
    """Solutions of the stacked Stein (discrete Lyapunov) equations ``X = A' X A + W``.

    Parameters
    ----------
    A : (N, n, n) array_like
        Schur-stable matrices (real or complex).
    W : (N, n, n) array_like
        Hermitian right-hand sides.
    tol : float
        Stop a problem when the relative size of the last doubling term is below ``tol``, or
        when ``||A^(2^k)||_F^2 <= tol`` bounds the rest of the series by ``tol`` times the
        solution (the same solution to the rounding, a doubling earlier).
    max_iter : int
        Maximal number of doublings (``k`` doublings sum ``2^k`` terms of the series).

    Returns
    -------
    X : (N, n, n) ndarray
        Hermitian solutions; NaN for problems that did not converge (``A`` not stable).
    converged : (N,) ndarray of bool
        True where the series converged to ``tol`` within ``max_iter`` doublings (``X``
        finite).

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``A`` or ``W`` not stacks of finite numbers of one shape ``(N, n, n)``; ``tol`` not
        positive, ``max_iter`` not a positive integer.

    Notes
    -----
    Smith's doubling: ``X_{k+1} = X_k + A_k' X_k A_k``, ``A_{k+1} = A_k A_k``, from
    ``X_0 = W``, ``A_0 = A``; ``X_k`` sums the first ``2^k`` terms of
    ``sum_j (A')^j W A^j``. Only batched products: no solves.

    Examples
    --------
    >>> import numpy as np, scipy.linalg
    >>> from fpd_control.numerics.riccati import solve_stein_batched
    >>> rng = np.random.default_rng(0)
    >>> A = 0.2 * rng.standard_normal((50, 3, 3)); W = np.broadcast_to(np.eye(3), (50, 3, 3))
    >>> X, ok = solve_stein_batched(A, W)
    >>> ref = scipy.linalg.solve_discrete_lyapunov(A[4].T, np.eye(3))
    >>> bool(ok.all() and np.allclose(X[4], ref, rtol=1e-12, atol=0))
    True
    """
    A = as_array(A, "A", (None, None, None), complex_ok=True, square=True)
    W = as_array(W, "W", A.shape, complex_ok=True)
    tol = as_positive(tol, "tol")
    max_iter = as_int(max_iter, "max_iter", minimum=1)
    return stein_doubling(A, W, tol=tol, max_iter=max_iter)


# ---------------------------------------------------------------------------------------------
# Stabilisability


def _uncontrollable_unstable_eigenvalue(A, B, tol=1e-8):
    """An eigenvalue ``lam`` of ``A`` with ``|lam| >= 1 - STABILITY_MARGIN`` that fails the
    PBH test ``rank [A - lam I, B] = n`` both as written and balanced
    (:func:`_equilibrated`), or ``None``."""
    n = A.shape[0]
    dtype = np.result_type(A, B, float)  # single precision is judged in double
    A, B = np.asarray(A, dtype=dtype), np.asarray(B, dtype=dtype)
    try:
        with np.errstate(all="ignore"):
            lam = np.linalg.eigvals(A)  # LAPACK balances A first
            for lam_k in sorted(lam[np.abs(lam) >= 1 - STABILITY_MARGIN], key=abs, reverse=True):
                N = np.hstack([A - lam_k * np.eye(n), B])
                if not np.all(np.isfinite(N)):  # entries near overflow: undecidable
                    return None
                # full rank as written is full rank in any units; rank-deficient as written
                # may be the units: decide on the balanced matrix
                if _rank_deficient(N, tol) and _rank_deficient(
                    _equilibrated(_exact(N, A, lam_k)), tol
                ):
                    return lam_k
    except (np.linalg.LinAlgError, ValueError):
        return None
    return None


def _exact(N, A, lam):
    """``N = [A - lam I, B]`` with the diagonal entries that are zero up to the rounding of
    the computed eigenvalue ``lam`` set to zero: balancing scales rows and columns
    independently, and would magnify such an entry (``-1.14 - (-1.1400000000000008)``) into
    one that reaches a mode no actuator reaches."""
    N = N.copy()
    d = np.arange(A.shape[0])
    noise = 16 * np.finfo(float).eps * (np.abs(np.diagonal(A)) + abs(lam))
    tiny = np.abs(N[d, d]) <= noise
    N[d[tiny], d[tiny]] = 0.0
    return N


def _rank_deficient(N, tol):
    """Whether the smallest singular value of ``N`` is at most ``tol`` times its largest."""
    sv = scipy.linalg.svdvals(N)
    return bool(sv[-1] <= tol * sv[0])


def _equilibrated(N, sweeps=100, tol=0.1):
    """``R N C`` with diagonal ``R``, ``C`` such that every nonzero column of ``|R N C|`` sums
    to ``rows / columns`` and every nonzero row to 1 within ``tol`` (Sinkhorn and Knopp's
    balancing of ``|N|``, at most ``sweeps`` alternating sweeps).

    The rank of ``N`` does not depend on any scaling of its rows (the units of the states) or
    columns (the units of the states and the inputs), and the balanced matrix hardly depends on
    them either (it is unique where ``N`` has total support), so the numerical rank of the
    result is that of the pair in any units: no entry counts as rounding because of the units
    it was written in.
    """
    N = np.asarray(N)
    K = np.abs(N)
    largest = np.max(K)
    if not largest > 0:
        return N
    K = K / largest  # entries at most 1: the sums neither overflow nor lose tiny entries
    rows, cols = K.shape
    u, v = np.ones(rows), np.ones(cols)
    for _ in range(sweeps):
        r = K @ v
        u = np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), 1.0)
        c = u @ K
        v = np.where(c > 0, (rows / cols) / np.where(c > 0, c, 1.0), 1.0)
        r = u * (K @ v)
        if np.all(np.abs(r[r > 0] - 1.0) <= tol):
            break
    return (u[:, None] * (N / largest)) * v[None, :]


def check_stabilisable(A, B, what="(A, B)"):
    """Raise :class:`~fpd_control.NotStabilizableError` if ``(A, B)`` fails the PBH test.

    An eigenvalue ``lam`` of ``A`` with ``|lam| >= 1 - STABILITY_MARGIN`` (on or outside the
    unit circle, up to the stability margin) is uncontrollable when
    ``rank [A - lam I, B] < n``, decided by the smallest singular value against a relative
    tolerance of 1e-8, as written and, when that is rank-deficient, again on the balanced
    matrix: the decision does not depend on the units of the states, the inputs or the time
    step (see Notes).

    Parameters
    ----------
    A : (n, n) array_like
        State matrix of the pair (a plant, or the local model of a subsystem's window).
    B : (n, m) array_like
        Input matrix of the pair: the actuators that must reach every unstable mode. Both
        finite, real or complex.
    what : str
        How the message names the pair, e.g. ``"subsystem 3 in round 2"``.

    Raises
    ------
    NotStabilizableError
        Naming the uncontrollable unstable eigenvalue (also its ``eigenvalue`` attribute).
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``A`` or ``B`` not arrays of finite numbers of shapes ``(n, n)`` and ``(n, m)``.

    Notes
    -----
    The rank of ``N = [A - lam I, B]`` is that of ``R N C`` for any nonsingular diagonal ``R``
    (a change of the units of the states) and ``C`` (of the states and the inputs), while its
    smallest singular value relative to the largest is not: ``B = [1e6, 0.1]'`` (states in
    different units), an input of 1 against an ``A`` of 1e8 (a slow actuator on a fast
    plant), or a chain of couplings of 1e-4 (a state in small units) all look rank-deficient
    as written. A matrix that is full rank as written (smallest singular value above 1e-8 of
    the largest) is full rank in any units; one that is not is tested again balanced by
    Sinkhorn and Knopp's iteration (rows of equal sums, columns of equal sums of ``|N|``),
    which these scalings hardly change: the test decides on the pair, not on its units
    (diagonal entries of ``A - lam I`` that are zero up to the rounding of the computed
    ``lam`` are set to zero first, as balancing would magnify them). A
    mode reached only through a cancellation, such as the antisymmetric mode of a
    mirror-symmetric window with a symmetric actuator, stays rank-deficient under any
    scaling and is still found; ``control.dare`` can return a "stabilising" gain of enormous
    norm for such a mode, which this check rejects.

    Examples
    --------
    >>> import numpy as np
    >>> import fpd_control as fpd
    >>> from fpd_control.numerics.riccati import check_stabilisable
    >>> check_stabilisable(np.diag([2.0, 0.5]), np.array([[1.0], [0.0]]))   # stabilisable
    >>> check_stabilisable(np.diag([0.5, 2.0]), np.array([[1e6], [0.1]]))   # badly scaled
    >>> check_stabilisable(1e8 * np.diag([0.5, 2.0]), np.array([[1.0], [1.0]]))   # fast plant
    >>> try:
    ...     check_stabilisable(np.diag([0.5, 2.0]), np.array([[1.0], [0.0]]))
    ... except fpd.NotStabilizableError as exc:
    ...     print(exc.eigenvalue == 2.0)
    True
    """
    A = as_array(A, "A", (None, None), complex_ok=True, square=True)
    B = as_array(B, "B", (A.shape[0], None), complex_ok=True)
    lam = _uncontrollable_unstable_eigenvalue(A, B)
    if lam is not None:
        raise NotStabilizableError(
            f"{what} is not stabilisable: the eigenvalue {_fmt_eig(lam)} of A "
            f"(|lambda| = {abs(lam):.6g} >= 1 - {STABILITY_MARGIN:g}) is uncontrollable "
            f"from B",
            eigenvalue=lam,
        )


# ---------------------------------------------------------------------------------------------
# One DARE


def _stein(Acl, W):
    """Dense ``X = Acl' X Acl + W`` (Hermitian part)."""
    return hermitian_part(scipy.linalg.solve_discrete_lyapunov(conj_transpose(Acl), W))


def _newton_refine(A, B, Q, R, P, steps=_REFINE_STEPS):
    """Newton-Kleinman steps from ``P`` while the residual falls; the best ``P`` and its
    residual. Each step: ``K = (R + B'PB)^-1 B'PA``, ``P <- Stein(A - BK, Q + K'RK)``."""
    best, best_res = P, relative_residual(A, B, Q, R, P)
    for _ in range(steps):
        if best_res <= REFINE_TARGET:
            break
        with np.errstate(all="ignore"):
            try:
                K = riccati_gain(A, B, R, best)
                Acl = A - B @ K
                if not is_schur_stable(Acl, 0.0)[0]:
                    break
                with WARNINGS_LOCK, warnings.catch_warnings():
                    warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
                    P_new = _stein(Acl, Q + conj_transpose(K) @ R @ K)
            except (np.linalg.LinAlgError, ValueError):
                break
        res = relative_residual(A, B, Q, R, P_new)
        if not res < best_res:
            break
        best, best_res = P_new, res
    return best, best_res


def _dare_attempt(A, B, Q, R, method):
    """``control.dare`` on the scaled problem, refined; ``(K, P, E)`` or a failure text."""
    n, m = B.shape
    # P(Q/s, R/s) = P(Q, R)/s with the same gain: solve at unit scale, so that weights of
    # 1e100 (covariances of 1e-100) do not overflow the solver.
    s = max(float(np.max(np.abs(Q))), float(np.max(np.abs(R))), np.finfo(float).tiny)
    Qs, Rs = Q / s, R / s
    try:
        with WARNINGS_LOCK, warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if SlycotWarning is not None:
                warnings.simplefilter("error", SlycotWarning)  # an inaccurate slycot result
            Ps, _, _ = control.dare(A, B, Qs, Rs, np.zeros((n, m)), method=method)
    except _SOLVER_ERRORS as exc:  # inputs are validated: any failure is the solver's
        text = " ".join(str(exc).split())
        return None, f"{type(exc).__name__}: {text}"
    if not np.all(np.isfinite(Ps)):
        return None, "the solution is not finite"
    Ps, res = _newton_refine(A, B, Qs, Rs, hermitian_part(Ps))
    if not res <= RESIDUAL_TOL:
        return None, (
            f"the solution is inaccurate (relative residual {res:.2g} > "
            f"{RESIDUAL_TOL:g} after Newton refinement)"
        )
    with np.errstate(all="ignore"):
        K = riccati_gain(A, B, Rs, Ps)
        E = np.linalg.eigvals(A - B @ K)
    if not np.all(np.isfinite(K)):
        return None, "the gain is not finite"
    rho = float(np.max(np.abs(E)))
    if rho > 1.0 - STABILITY_MARGIN:
        return None, (
            "the solution is not stabilising with margin "
            f"(max |eig(A - B K)| = {rho:.17g} > 1 - {STABILITY_MARGIN:g})"
        )
    with np.errstate(over="ignore"):
        P = s * Ps
    if not np.all(np.isfinite(P)):  # P >= Q: weights near the float maximum
        return None, "the solution overflows (its entries exceed the float range)"
    return (K, P, E), None


def solve_riccati(A, B, Q, R, *, method=None, what="(A, B)"):
    """Stabilising solution of the DARE ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``.

    The one single-problem Riccati solver of the package: :func:`control.dare`, with the
    safeguards listed in Notes, so that what it returns is accurate and stabilising.
    Arguments are assumed validated: ``Q`` symmetric positive semi-definite, ``R`` symmetric
    positive definite (both exactly symmetric).

    Parameters
    ----------
    A : (n, n) array_like
        State matrix of the plant (real, or complex for a Hermitian problem, which is solved
        as its real embedding of twice the size); finite, as are the others.
    B : (n, m) array_like
        Input matrix.
    Q : (n, n) array_like
        State weight, e.g. ``inv(Sigma)`` (the precision of the ideal state pdf) in a global
        FPD design.
    R : (m, m) array_like
        Input weight, e.g. ``inv(Gamma)`` (the precision of the ideal controller pdf) in a
        global FPD design.
    method : {None, 'slycot', 'scipy'}
        Passed to :func:`control.dare`. ``None`` tries slycot, then scipy.
    what : str
        How messages name the pair, e.g. ``"subsystem 3 in round 2"``.

    Returns
    -------
    K : (m, n) ndarray
        Gain, ``K = (R + B'PB)^-1 B'PA``.
    P : (n, n) ndarray
        Stabilising Riccati solution, exactly symmetric for a real problem.
    E : (n,) ndarray
        Eigenvalues of ``A - B K``, all of modulus at most ``1 - STABILITY_MARGIN``.

    Raises
    ------
    NotStabilizableError
        No solver succeeded and ``(A, B)`` fails :func:`check_stabilisable`.
    DesignError
        No solver succeeded for another reason; the message gives each solver's.
    FPDArgumentError, FPDDimensionError, FPDValueError
        Arguments that are not arrays of finite numbers of consistent shapes; an unknown
        ``method``; ``what`` not a string.

    Notes
    -----
    1. ``Q`` and ``R`` are divided by ``s = max(max|Q|, max|R|)`` (which scales ``P`` by
       ``1/s`` and leaves the gain unchanged), so that tiny or huge covariances do not
       overflow the solver.
    2. Slycot's "the computed solution may be inaccurate" warning counts as a failure, and
       with ``method=None`` a failed slycot solve is retried with scipy.
    3. Up to 8 Newton-Kleinman steps refine the solution while its residual falls
       (weak actuators, ``B ~ 1e-6``, leave ``control.dare`` with residuals of 0.1; two
       Newton steps bring them to 1e-13).
    4. The result is accepted only if its relative residual (:func:`riccati_residual`) is at
       most :data:`RESIDUAL_TOL` and ``max |eig(A - B K)| <= 1 - STABILITY_MARGIN``.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.numerics.riccati import riccati_residual, solve_riccati
    >>> A, B = np.array([[1.2, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    >>> K, P, E = solve_riccati(A, B, np.eye(2), np.eye(1))
    >>> bool(riccati_residual(A, B, np.eye(2), np.eye(1), P) < 1e-12 and max(abs(E)) < 1)
    True
    """
    check_option(method, "method", RICCATI_METHODS)
    what = as_name(what, "what")
    A, B, Q, R = _one_problem(A, B, Q, R)
    if any(np.iscomplexobj(X) for X in (A, B, Q, R)):
        # a Hermitian problem as its real embedding M -> [[Re M, -Im M], [Im M, Re M]]
        def emb(M):
            M = np.asarray(M, dtype=complex)
            return np.block([[M.real, -M.imag], [M.imag, M.real]])

        n, m = B.shape
        Kr, Pr, Er = solve_riccati(
            emb(A), emb(B), hermitian_part(emb(Q)), hermitian_part(emb(R)), method=method, what=what
        )
        E = np.linalg.eigvals(A - B @ (Kr[:m, :n] + 1j * Kr[m:, :n]))
        return Kr[:m, :n] + 1j * Kr[m:, :n], Pr[:n, :n] + 1j * Pr[n:, :n], E
    methods = (
        [method]
        if method is not None
        else (["slycot", "scipy"] if SlycotError is not None else ["scipy"])
    )
    failures = []
    for meth in methods:  # the first accurate, stabilising solution wins
        result, failure = _dare_attempt(A, B, Q, R, meth)
        if result is not None:
            return result
        failures.append(f"{meth}: {failure}")
    check_stabilisable(A, B, what)
    raise DesignError(f"the Riccati equation of {what} could not be solved: " + "; ".join(failures))


def _one_problem(A, B, Q, R):
    """``A (n, n), B (n, m), Q (n, n), R (m, m)`` as finite real or complex arrays."""
    A = as_array(A, "A", (None, None), complex_ok=True, square=True)
    n = A.shape[0]
    B = as_array(B, "B", (n, None), complex_ok=True)
    m = B.shape[1]
    return (
        A,
        B,
        as_array(Q, "Q", (n, n), complex_ok=True),
        as_array(R, "R", (m, m), complex_ok=True),
    )


# ---------------------------------------------------------------------------------------------
# Stacks of DAREs


def _check_stacks(A, B, Q, R):
    """The four stacks as finite arrays of one common type (real or complex), of consistent
    shapes."""
    A, B, Q, R = (
        as_array(X, name, complex_ok=True) for X, name in zip((A, B, Q, R), "ABQR", strict=True)
    )
    dtype = np.result_type(A, B, Q, R, float)
    A, B, Q, R = (X.astype(dtype, copy=False) for X in (A, B, Q, R))
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise FPDDimensionError(f"A must be a stack (N, n, n), got shape {A.shape}")
    N, n = A.shape[:2]
    if B.ndim != 3 or B.shape[:2] != (N, n):
        raise FPDDimensionError(f"B must be a stack ({N}, {n}, m), got shape {B.shape}")
    m = B.shape[2]
    if Q.shape != (N, n, n):
        raise FPDDimensionError(f"Q must be a stack ({N}, {n}, {n}), got shape {Q.shape}")
    if R.shape != (N, m, m):
        raise FPDDimensionError(f"R must be a stack ({N}, {m}, {m}), got shape {R.shape}")
    return A, B, Q, R


def _problem_names(names, count):
    """``names`` of :func:`solve_riccati_batched`: a sequence of ``count`` names, read only
    for the problems a message names (a lazy sequence stays lazy, e.g. the distributed
    design's ``"subsystem j in round r"`` of 10^6 subsystems)."""
    if isinstance(names, (list, tuple)):
        return as_labels(names, "names", count, None)
    if isinstance(names, str) or not isinstance(names, collections.abc.Sequence):
        raise FPDArgumentError(
            f"names must be a sequence of {count} strings, got {type(names).__name__}"
        )
    if len(names) != count:
        raise FPDDimensionError(f"names must list {count} names, got {len(names)}")
    return names


def solve_riccati_batched(
    A,
    B,
    Q,
    R,
    *,
    P0=None,
    names=None,
    method=None,
    tol=_SDA_TOL,
    max_iter=100,
    errors="raise",
    eigenvalues=True,
):
    """Stabilising solutions of a stack of DAREs ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``.

    The batched counterpart of :func:`solve_riccati`: problem ``k`` is
    ``(A[k], B[k], Q[k], R[k])``. Arguments are assumed validated as there (``Q[k]``
    Hermitian positive semi-definite, ``R[k]`` Hermitian positive definite).

    Parameters
    ----------
    A : (N, n, n) array_like
        State matrices, one per problem (real, or complex for Hermitian problems, as the
        spatial frequencies of :func:`fpd_control.circulant_design`).
    B : (N, n, m) array_like
        Input matrices.
    Q : (N, n, n) array_like
        State weights, e.g. the ideal state precisions of the local designs of a round of
        :class:`fpd_control.DistributedFPD`.
    R : (N, m, m) array_like
        Input weights, e.g. the ideal controller precisions ``inv(Gamma_i)`` of those local
        designs.
    P0 : (N, n, n) array_like, optional
        Warm start, e.g. the solutions of a nearby stack (the previous round of a distributed
        design): problems whose gain from ``P0`` stabilises ``A[k]`` are solved by
        Newton-Kleinman steps from it, the others (and those it does not solve) by doubling.
    names : sequence of str, optional
        How error messages name each problem (``what`` of :func:`solve_riccati`), e.g.
        ``"subsystem 3 in round 2"``; default ``"problem k of the stack"``.
    method : {None, 'slycot', 'scipy'}, optional
        Solver of the fallback (``control.dare``).
    tol : float
        Relative change of the doubling iterate at which a problem counts as converged (the
        Newton steps of a warm start stop at a relative change of 1e-8, or earlier once the
        iterate's residual is at most 1e-13; ``tol`` does not change them).
    max_iter : int
        Maximal number of doubling steps (each squares the closed-loop contraction).
    errors : {'raise', 'return'}
        What a problem that no solver solves does: raise (the default), or leave its
        ``K``, ``P``, ``E`` as NaN and report it in a fourth return value.
    eigenvalues : bool
        Compute ``E`` and check ``max |E| <= 1 - STABILITY_MARGIN``. With ``False``, ``E`` is
        NaN and stability is certified instead by Stein's test (``P`` and
        ``(1 - STABILITY_MARGIN)^2 P - Acl' P Acl`` positive definite), which proves
        ``max |E| < 1 - STABILITY_MARGIN``, or, for problems
        solved by Newton steps, by the convergence of the last step's Stein series.

    Returns
    -------
    K : (N, m, n) ndarray
        Gains ``K[k] = (R[k] + B[k]'P[k]B[k])^-1 B[k]'P[k]A[k]``.
    P : (N, n, n) ndarray
        Stabilising Riccati solutions.
    E : (N, n) ndarray
        Eigenvalues of ``A[k] - B[k] K[k]``.
    failed : dict of int to FPDError
        Only with ``errors='return'``: the problems that could not be solved, and why.

    Raises
    ------
    FPDDimensionError
        Stacks of inconsistent shapes.
    FPDArgumentError, FPDValueError
        Stacks that are not arrays of finite numbers; ``tol`` not positive, ``max_iter`` not
        a positive integer, ``eigenvalues`` not ``True`` or ``False``, ``names`` not ``N``
        strings, an unknown ``method`` or ``errors``.
    NotStabilizableError, DesignError
        Raised by :func:`solve_riccati` for the first problem that the stacked solvers did not
        solve and the fallback could not solve either; the message names it.

    Notes
    -----
    Structure-preserving doubling (Chu, Fan and Lin 2005) with ``A_0 = A``,
    ``G_0 = B R^-1 B'``, ``H_0 = Q``:

    ``A_{k+1} = A_k (I + G_k H_k)^-1 A_k``,
    ``G_{k+1} = G_k + A_k (I + G_k H_k)^-1 G_k A_k'``,
    ``H_{k+1} = H_k + A_k' H_k (I + G_k H_k)^-1 A_k``.

    ``H_k`` converges quadratically to the stabilising solution ``P`` whenever it exists
    and no closed-loop eigenvalue lies on the unit circle. With ``P0``, Newton-Kleinman steps
    ``K = (R + B'PB)^-1 B'PA``, ``P <- Stein(A - BK, Q + K'RK)``
    (:func:`solve_stein_batched`) converge quadratically from any stabilising gain, monotonically
    from above. Every stacked result is accepted only if it is finite, its residual
    (:func:`riccati_residual`) is at most :data:`RESIDUAL_TOL` and
    ``max |eig(A - B K)| <= 1 - STABILITY_MARGIN``; problems failing a check go one by one
    to :func:`check_stabilisable` and :func:`solve_riccati`, which either solves them or
    raises naming them. Problems that converge early leave the iteration, so a few slow
    problems do not slow the rest.

    References
    ----------
    E. K.-W. Chu, H.-Y. Fan and W.-W. Lin, "A structure-preserving doubling algorithm for
    continuous-time algebraic Riccati equations", Linear Algebra Appl. 396 (2005) 55-80
    (and the discrete-time SDA therein). D. L. Kleinman, "Stabilizing a discrete, constant,
    linear system with application to iterative methods for solving the Riccati equation",
    IEEE Trans. Automat. Control 19 (1974) 252-254.

    Examples
    --------
    >>> import numpy as np
    >>> from fpd_control.numerics.riccati import (riccati_residual, solve_riccati,
    ...                                           solve_riccati_batched)
    >>> rng = np.random.default_rng(0)
    >>> A = rng.standard_normal((200, 4, 4)); B = rng.standard_normal((200, 4, 1))
    >>> Q = np.broadcast_to(np.eye(4), (200, 4, 4)); R = np.ones((200, 1, 1))
    >>> K, P, E = solve_riccati_batched(A, B, Q, R)
    >>> K7, P7, E7 = solve_riccati(A[7], B[7], np.eye(4), np.ones((1, 1)))
    >>> bool(np.allclose(P[7], P7, rtol=1e-10, atol=0) and np.all(np.abs(E) < 1))
    True
    >>> K2, P2, E2 = solve_riccati_batched(A, B, Q, R, P0=P)       # warm start: Newton
    >>> bool(np.all(riccati_residual(A, B, Q, R, P2) <= 1e-8) and np.allclose(P2, P, rtol=1e-8))
    True
    """
    if not (isinstance(errors, str) and errors in ("raise", "return")):
        raise FPDValueError(f"errors must be 'raise' or 'return', got {errors!r}")
    check_option(method, "method", RICCATI_METHODS)
    A, B, Q, R = _check_stacks(A, B, Q, R)
    tol = as_positive(tol, "tol")
    max_iter = as_int(max_iter, "max_iter", minimum=1)
    eigenvalues = as_bool(eigenvalues, "eigenvalues")
    if names is not None:
        names = _problem_names(names, A.shape[0])
    stack = _StackSolution.empty(A, B)
    failed = {}
    if A.shape[0]:
        if P0 is not None:
            _warm_start(stack, A, B, Q, R, P0, tol)
        _doubling_start(stack, A, B, Q, R, tol, max_iter)
        _polish(stack, A, B, Q, R, tol)
        _accept(stack, A, B, Q, R, eigenvalues)
        failed = _solve_one_by_one(stack, A, B, Q, R, names, method, errors)
    K, P, E = stack.K, stack.P, stack.E
    return (K, P, E, failed) if errors == "return" else (K, P, E)


@dataclasses.dataclass
class _StackSolution:
    """The solutions of a stack of ``N`` DAREs as the steps of :func:`solve_riccati_batched`
    fill them in: ``K`` (N, m, n), ``P`` (N, n, n), ``E`` (N, n), and the masks ``solved``
    (the current ``P`` is a converged iterate, or accepted) and ``newton`` (solved by the
    Newton-Kleinman steps of a warm start, whose last Stein series converged: ``A - BK`` is
    stable); ``residual`` (N,) the relative residual of ``P`` where the Newton steps computed
    it, NaN elsewhere."""

    K: np.ndarray
    P: np.ndarray
    E: np.ndarray
    solved: np.ndarray
    newton: np.ndarray
    residual: np.ndarray

    @classmethod
    def empty(cls, A, B):
        N, n, m = B.shape
        return cls(
            K=np.zeros((N, m, n), dtype=A.dtype),
            P=np.zeros((N, n, n), dtype=A.dtype),
            E=np.zeros((N, n), dtype=complex),
            solved=np.zeros(N, dtype=bool),
            newton=np.zeros(N, dtype=bool),
            residual=np.full(N, np.nan),
        )


def _warm_start(stack, A, B, Q, R, P0, tol):
    """Newton-Kleinman steps from the warm start ``P0`` for every problem."""
    N, n, _ = A.shape
    P0 = as_array(P0, "P0", complex_ok=True)
    if P0.shape != (N, n, n):
        raise FPDDimensionError(f"P0 must be a stack ({N}, {n}, {n}), got shape {P0.shape}")
    P0 = P0.astype(A.dtype, copy=False)
    stack.P, stack.solved, stack.residual = newton_kleinman_batched(
        A, B, Q, R, hermitian_part(P0), tol, _REFINE_STEPS, residuals=True
    )
    stack.newton = stack.solved.copy()  # the last Stein series converged: A - BK is stable


def _doubling_start(stack, A, B, Q, R, tol, max_iter):
    """Structure-preserving doubling for the problems not yet solved."""
    cold = np.flatnonzero(~stack.solved)
    if cold.size == 0:
        return
    with np.errstate(all="ignore"):  # weights near the float range: the fallback
        Bc = B[cold]
        G0 = hermitian_part(Bc @ np.linalg.solve(R[cold], conj_transpose(Bc)))  # G_0 = B R^-1 B'
        H0 = hermitian_part(Q[cold])
    stack.P[cold], stack.solved[cold] = sda_doubling(A[cold], G0, H0, tol, max_iter)


def _polish(stack, A, B, Q, R, tol):
    """Doubling results short of full accuracy get two Newton steps from where they are."""
    idx = np.flatnonzero(stack.solved)
    sda = idx[~stack.newton[idx]]
    if sda.size == 0:
        return
    rough = sda[relative_residual(A[sda], B[sda], Q[sda], R[sda], stack.P[sda]) > REFINE_TARGET]
    if rough.size:
        Pr, okr = newton_kleinman_batched(
            A[rough], B[rough], Q[rough], R[rough], stack.P[rough], tol, 2
        )
        stack.P[rough[okr]] = Pr[okr]


def _accept(stack, A, B, Q, R, eigenvalues):
    """Keep the stacked solutions that pass the tests of :func:`solve_riccati` (finite gain,
    relative residual at most RESIDUAL_TOL, stable closed loop); the others count as
    unsolved."""
    idx = np.flatnonzero(stack.solved)
    if idx.size == 0:
        return
    N, n, m = B.shape
    with np.errstate(all="ignore"):
        # the solved problems' rows (no copies when every problem was solved)
        Pk, Ak, Bk, Qk, Rk = (X[idx] if idx.size < N else X for X in (stack.P, A, B, Q, R))
        try:
            Kk = riccati_gain(Ak, Bk, Rk, Pk)  # K = (R + B'PB)^-1 B'PA
        except np.linalg.LinAlgError:
            Kk = np.full((idx.size, m, n), np.nan, dtype=A.dtype)
        rel = stack.residual[idx]  # known for the Newton steps' residual checks
        unknown = np.flatnonzero(np.isnan(rel))
        if unknown.size:
            rows = (X[unknown] if unknown.size < idx.size else X for X in (Ak, Bk, Qk, Rk, Pk))
            rel[unknown] = relative_residual(*rows)
        good = np.isfinite(rel) & (rel <= RESIDUAL_TOL) & np.all(np.isfinite(Kk), axis=(1, 2))
        Ek = np.full((idx.size, n), np.nan, dtype=complex)
        if np.any(good):
            Acl = Ak[good] - thin_matmul(Bk[good], Kk[good])
            stable, E_good = _stable_loops(Acl, Pk[good], stack.newton[idx[good]], eigenvalues)
            if E_good is not None:
                Ek[good] = E_good
            good[np.flatnonzero(good)[~stable]] = False
    stack.K[idx[good]], stack.E[idx[good]] = Kk[good], Ek[good]
    if Pk is not stack.P:
        stack.P[idx[good]] = Pk[good]
    stack.solved[idx[~good]] = False


def _stable_loops(Acl, P, newton, eigenvalues):
    """``(stable mask, eigenvalues or None)`` of the closed loops ``Acl`` (N, n, n): by their
    eigenvalues with the margin, or (``eigenvalues=False``) by the converged Stein series of
    a warm start (``newton``) or else Stein's test on ``P``."""
    if eigenvalues:
        E = np.linalg.eigvals(Acl)
        return np.max(np.abs(E), axis=1) <= 1.0 - STABILITY_MARGIN, E
    stable = newton.copy()
    check = ~stable
    if check.any():
        stable[check] = _stein_certified(Acl[check], P[check])
    return stable, None


def _solve_one_by_one(stack, A, B, Q, R, names, method, errors):
    """The problems the stacked iterations did not solve, by :func:`check_stabilisable` and
    :func:`solve_riccati`; with ``errors='return'`` their failures (results NaN), by index."""
    failed = {}
    for k in np.flatnonzero(~stack.solved):
        what = names[k] if names is not None else f"problem {k} of the stack"
        try:
            check_stabilisable(A[k], B[k], what)
            stack.K[k], stack.P[k], stack.E[k] = solve_riccati(
                A[k], B[k], Q[k], R[k], method=method, what=what
            )
        except (NotStabilizableError, DesignError) as exc:
            if errors == "raise":
                raise
            failed[int(k)] = exc
            stack.K[k], stack.P[k], stack.E[k] = np.nan, np.nan, np.nan
    return failed


def _stein_certified(Acl, P):
    """Stein's test per problem, with the stability margin: ``P > 0`` and
    ``P - Acl' P Acl - delta P > 0``, ``delta = 1 - (1 - STABILITY_MARGIN)^2``, so that
    ``Acl' P Acl < (1 - STABILITY_MARGIN)^2 P`` and ``rho(Acl) < 1 - STABILITY_MARGIN``. Without
    ``delta`` a marginal loop passes by the rounding: for a rotation and ``P = I``,
    ``P - Acl' P Acl`` is rounding noise of order 1e-17, positive definite about one time
    in four."""
    delta = 1.0 - (1.0 - STABILITY_MARGIN) ** 2
    with np.errstate(all="ignore"):
        W = hermitian_part((1.0 - delta) * P - conj_transpose(Acl) @ P @ Acl)
        return _positive_definite(hermitian_part(P)) & _positive_definite(W)


def _positive_definite(M):
    """Per matrix of the Hermitian stack ``M``: is it positive definite? A Cholesky
    factorisation of the whole stack when it succeeds with finite factors (5x cheaper than
    the eigenvalues), else the smallest eigenvalue of each."""
    try:
        if np.all(np.isfinite(np.linalg.cholesky(M))):
            return np.ones(M.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    return np.linalg.eigvalsh(M)[:, 0] > 0

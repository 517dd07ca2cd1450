"""The stability certificate of a closed loop of any size: what is proved, what is estimated.

A distributed design is only a success if the true global loop ``A_cl`` is Schur stable.
For a few thousand nodes its eigenvalues decide. Above that, :func:`spectral_radius` keeps
two things apart:

- an **estimate** of the spectral radius: the eigenvalue of largest modulus by ARPACK
  (implicitly restarted Arnoldi, :func:`scipy.sparse.linalg.eigs`) with its residual
  ``||A x - lambda x|| / ||x||`` (``lambda`` is an exact eigenvalue of a matrix within that
  distance of ``A``: a backward error, not a bound);
- a **proof**: a rigorous upper bound ``upper`` of the spectral radius, by one of
  - ``'norm'``: ``rho(A) <= ||A||_2 <= c``, with ``||A||_2 <= c`` proved by showing
    ``c^2 I - A' A`` positive definite through a sparse factorisation whose rounding is
    bounded (:func:`fpd_control.numerics.definiteness.prove_norm_bound`): ``x' x`` is a
    Lyapunov function of the loop. It proves stability whenever the loop contracts the
    Euclidean norm, as the near-normal loops of FPD designs on lattices and networks do
    (their ``||A_cl||_2`` is within a few per cent of ``rho``); it costs one sparse
    factorisation with the pattern of ``A' A`` (about 0.3 s at 10**4 nodes of a 2-D grid,
    8 s at 10**5, well under a second on rings);
  - ``'bound'``: for any ``k >= 1``, ``rho(A) <= rho(|A^k|)^(1/k) <= (max_i (|A^k| v)_i /
    v_i)^(1/k)`` for every positive ``v`` (Gelfand's formula and the Collatz-Wielandt bound);
    the powers ``A^k``, ``k = 1, 2, 4, ...``, are formed by sparse squaring while their fill
    stays within a budget. It tends to ``rho`` as ``k`` grows, but on 2-D lattices near the
    edge of stability the powers fill in (a minute at 3000 nodes for ``k = 32``). It is
    inflated by 1e-12 relative for the rounding of its own products.

``'auto'`` (above 2000 nodes) first tries the bound with ``k = 1`` (one pass over ``A``):
when it proves stability that is the verdict, without an estimate. Otherwise it estimates by
ARPACK, stopped at ``time_budget`` (at least one second), then tries the proofs that fit in
what is left: the norm proof when the estimated ``||A||_2`` is below one and its
factorisation is predicted to fit, the bound's squarings with the time left.
:func:`certify` tries the proofs only, with a budget of its own.
:attr:`StabilityCertificate.proved` says whether stability is proved,
:attr:`StabilityCertificate.stable` whether it is proved or estimated: an estimate counts
only with its residual, ``radius + residual <= 1 - margin``.
"""

import dataclasses
import time
import warnings

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

from ..errors import FPDArgumentError, FPDDimensionError
from .definiteness import prove_norm_bound
from .riccati import STABILITY_MARGIN
from .validation import as_array, as_int, as_positive, as_real, as_sparse_matrix, check_option

__all__ = ["spectral_radius", "certify", "StabilityCertificate", "DENSE_MAX_N"]

METHODS = ("auto", "dense", "arpack", "bound", "norm")
#: ``method='auto'`` computes dense eigenvalues up to this many states (about 4 s at 2000).
DENSE_MAX_N = 2000
#: Seconds ARPACK may always take for an estimate, however small ``time_budget`` is.
ARPACK_MIN_SECONDS = 1.0
#: Default seconds that ``method='auto'`` may spend on proofs after its estimate.
DEFAULT_TIME_BUDGET = 10.0
# The norm proof runs without a prediction of its cost up to this many states; above, the
# factorisation of a breadth-first ball of 1/16 of the nodes is timed and extrapolated.
_PROBE_ABOVE = 20000
_PROBE_FRACTION = 16
#: The bound is inflated by this relative amount for the rounding of its own products.
_ROUNDING = 1e-12


@dataclasses.dataclass(frozen=True)
class StabilityCertificate:
    """What is known about the spectral radius of a closed loop, and how.

    Attributes
    ----------
    radius : float
        The spectral radius (dense), or its best estimate (ARPACK's ``|lambda|``); ``nan`` when
        no estimate was made or obtained within the budget.
    upper : float
        A rigorous upper bound of the spectral radius (``inf`` when none was proved).
    residual : float
        For ARPACK, ``||A x - lambda x|| / ||x||`` of the returned eigenpair; 0 for dense
        eigenvalues; ``nan`` otherwise.
    method : str
        What produced ``radius`` and ``upper``, e.g. ``'dense'``, ``'arpack+norm'`` or
        ``'arpack+bound(k=8)'``.
    margin : float
        The stability margin used by :attr:`stable` and :attr:`proved`.
    seconds : float
        Time spent.
    note : str
        Why an estimate or a proof is missing, if one is.
    """

    radius: float
    upper: float
    residual: float
    method: str
    margin: float = STABILITY_MARGIN
    seconds: float = 0.0
    note: str = ""

    @property
    def proved(self):
        """bool: whether Schur stability with the margin is proved.

        Proved by dense eigenvalues (exact up to rounding) or by a rigorous upper bound at
        most ``1 - margin``.
        """
        if self.method == "dense":
            return bool(self.radius <= 1.0 - self.margin)
        return bool(self.upper <= 1.0 - self.margin)

    @property
    def stable(self):
        """bool: whether stability is proved or, without a proof, estimated.

        Estimated means ``radius + residual <= 1 - margin`` for a finite estimate (never when
        the estimate is at least one).
        """
        if self.proved:
            return True
        if self.method == "dense" or not np.isfinite(self.radius):
            return False
        return bool(self.radius + self.residual <= 1.0 - self.margin)

    @property
    def verdict(self):
        """``'proved stable'``, ``'estimated stable (not proved)'`` or ``'not stable'``."""
        if self.proved:
            return "proved stable"
        return "estimated stable (not proved)" if self.stable else "not stable"

    def __str__(self):
        parts = [
            f"spectral radius {self.radius:.6g}"
            if np.isfinite(self.radius)
            else "spectral radius not estimated"
        ]
        if np.isfinite(self.upper) and self.method != "dense":
            parts.append(f"upper bound {self.upper:.6g}")
        parts.append(f"by {self.method}")
        text = ", ".join(parts) + f": {self.verdict}"
        return text + ("; " + self.note if self.note else "")


# ---------------------------------------------------------------------------------------------
# Proofs


def _collatz_wielandt(M, steps=30):
    """Upper bound of ``rho(M)`` for a non-negative sparse ``M``: ``max_i (M v)_i / v_i`` at a
    positive ``v`` refined by power steps (with a floor keeping ``v`` positive)."""
    n = M.shape[0]
    v = np.ones(n)
    best = np.inf
    for _ in range(steps):
        w = M @ v
        w = np.maximum(w, 1e-300)
        with np.errstate(all="ignore"):
            best = min(best, float(np.max(w / v)))
        nw = np.max(w)
        if not np.isfinite(nw) or nw == 0:
            return 0.0 if nw == 0 else best
        v = np.maximum(w / nw, 1e-12)  # positive: the bound holds for any v > 0
    return best


def _power_bound(A, fill_budget, deadline, max_power=64):
    """Rigorous upper bound ``min_k (CW bound of |A^k|)^(1/k)`` over ``k = 1, 2, 4, ...``,
    inflated by :data:`_ROUNDING` for the rounding of the sparse products."""
    M = scipy.sparse.csr_matrix(A)
    best, k, best_k = np.inf, 1, 1
    while True:
        b = _collatz_wielandt(abs(M)) ** (1.0 / k)
        if b < best:
            best, best_k = b, k
        if time.perf_counter() > deadline or k >= max_power:
            break
        nnz_next = min(M.nnz * M.nnz / max(M.shape[0], 1), float(M.shape[0]) ** 2)
        if nnz_next > fill_budget:
            break
        with np.errstate(all="ignore"):
            M = M @ M
        M.eliminate_zeros()
        if M.nnz > fill_budget or not np.all(np.isfinite(M.data)):
            break
        k *= 2
    return best * (1.0 + _ROUNDING), best_k


def _norm_estimate(A):
    """``||A||_2`` estimated by Lanczos on ``A' A``: at a tolerance of 1e-8, else 1e-3, else
    from 50 power steps (a lower estimate: the norm proof checks whatever it is given)."""
    n = A.shape[0]
    if n < 4:
        return float(np.linalg.norm(A.toarray(), 2))
    At = A.T.tocsr()
    op = scipy.sparse.linalg.LinearOperator((n, n), matvec=lambda x: At @ (A @ x), dtype=float)
    v0 = np.random.default_rng(1).standard_normal(n)  # fixed start: deterministic
    for tol, maxiter in ((1e-8, 200), (1e-3, 100)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                lam = scipy.sparse.linalg.eigsh(
                    op,
                    k=1,
                    which="LA",
                    ncv=min(n - 1, 20),
                    tol=tol,
                    maxiter=maxiter,
                    v0=v0,
                    return_eigenvectors=False,
                )
            return float(np.sqrt(max(float(lam[0]), 0.0)))
        except scipy.sparse.linalg.ArpackNoConvergence as exc:
            if len(exc.eigenvalues):
                return float(np.sqrt(max(float(np.max(exc.eigenvalues)), 0.0)))
        except (ValueError, RuntimeError):
            break
    v, sigma = v0 / np.linalg.norm(v0), np.nan
    for _ in range(50):
        w = op @ v
        nw = np.linalg.norm(w)
        if not (np.isfinite(nw) and nw > 0):
            return 0.0 if nw == 0 else np.nan
        sigma, v = np.sqrt(nw), w / nw
    return float(sigma)


def _ball(A, size):
    """The first ``size`` nodes of a breadth-first sweep of ``A``'s graph from node 0 (more
    components are swept in turn)."""
    order = []
    seen = np.zeros(A.shape[0], dtype=bool)
    G = (abs(A) + abs(A.T)).tocsr()
    start = 0
    while len(order) < size and start < A.shape[0]:
        nodes = scipy.sparse.csgraph.breadth_first_order(G, start, return_predecessors=False)
        nodes = nodes[~seen[nodes]]
        seen[nodes] = True
        order.extend(nodes[: size - len(order)].tolist())
        rest = np.flatnonzero(~seen)
        start = int(rest[0]) if rest.size else A.shape[0]
    return np.sort(np.asarray(order, dtype=np.int64))


def _predict_norm_proof(A, c):
    """Seconds the norm proof of ``A`` is predicted to take: measured on a breadth-first ball
    of ``1/16`` of the nodes and extrapolated as ``n^1.5`` (the growth of a nested-dissection
    factorisation on 2-D graphs; lattices in one dimension grow slower)."""
    n = A.shape[0]
    if n <= _PROBE_ABOVE:
        return 0.0, 0.0
    nodes = _ball(A, n // _PROBE_FRACTION)
    start = time.perf_counter()
    prove_norm_bound(A[nodes][:, nodes], c)
    probe = time.perf_counter() - start
    return probe * (n / nodes.size) ** 1.5, probe


def _norm_proof(A, margin, deadline, estimate=None):
    """Try to prove ``rho(A) <= ||A||_2 <= c < 1 - margin``; return ``(c or inf, note)``."""
    sigma = _norm_estimate(A) if estimate is None else estimate
    top = 1.0 - margin
    if not sigma < top:
        return np.inf, (
            f"the norm proof does not apply: ||A_cl||_2 is about {sigma:.4g}"
            if np.isfinite(sigma)
            else "the norm of A_cl could not be estimated"
        )
    c = min(top, sigma * (1.0 + 1e-3) + 1e-12)
    predicted, probe = _predict_norm_proof(A, c)
    left = deadline - time.perf_counter() - probe
    if predicted > left:
        return np.inf, (
            f"the norm proof was predicted to take {predicted:.3g} s, more than the "
            f"{max(left, 0.0):.3g} s left of the budget (certify() runs it)"
        )
    for _ in range(2):  # the estimate may be low: once more halfway to 1 - margin
        shift = 0.25 * (c * c - sigma * sigma)
        proof = prove_norm_bound(A, c, shift=shift)
        if proof.proved:
            return c, ""
        if time.perf_counter() > deadline or c >= top:
            break
        c = min(top, 0.5 * (c + top))
    return np.inf, f"the norm proof failed ({proof.reason})"


def _prove(A, margin, deadline, fill_budget, estimate=None):
    """The proofs of ``'auto'``, cheapest first, until one certifies stability or the time is
    up: ``(upper, methods used, notes)``."""
    top = 1.0 - margin
    upper, k = _power_bound(A, fill_budget, -np.inf, max_power=1)  # one pass over A
    used, notes = [f"bound(k={k})"], []
    if upper > top and time.perf_counter() < deadline:
        c, note = _norm_proof(A, margin, deadline, estimate)
        used.append("norm")
        if c < upper:
            upper = c
        if note:
            notes.append(note)
    if upper > top and time.perf_counter() < deadline:
        b, k = _power_bound(A, fill_budget, deadline)
        used.append(f"bound(k={k})")
        upper = min(upper, b)
    return upper, used, notes


# ---------------------------------------------------------------------------------------------
# Public functions


def _dense_certificate(A, margin, start):
    n = A.shape[0]
    if n > 10 * DENSE_MAX_N:
        raise FPDArgumentError(
            f"method='dense' needs O(n^2) memory and O(n^3) time; n = {n} is above "
            f"{10 * DENSE_MAX_N}: use 'auto', 'norm', 'bound' or 'arpack'"
        )
    dense = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A)
    if not np.all(np.isfinite(dense)):
        return StabilityCertificate(
            np.inf,
            np.inf,
            np.nan,
            "dense",
            margin,
            time.perf_counter() - start,
            "non-finite entries",
        )
    rho = float(np.max(np.abs(np.linalg.eigvals(dense)))) if n else 0.0
    return StabilityCertificate(rho, rho, 0.0, "dense", margin, time.perf_counter() - start)


def _as_loop(A, margin):
    """The closed loop ``A`` (a square real array or sparse matrix, NaN and Inf kept: they give
    a "non-finite entries" certificate) and the margin in [0, 1), or a project error."""
    if scipy.sparse.issparse(A):
        A = as_sparse_matrix(A, "A", finite=False)
    else:
        A = as_array(A, "A", (None, None), finite=False, expected="a square real matrix")
    if A.shape[0] != A.shape[1] or 0 in A.shape:
        raise FPDDimensionError(f"A must be a non-empty square matrix, got shape {A.shape}")
    return A, as_real(margin, "margin", 0.0, 1.0)


def spectral_radius(
    A,
    *,
    method="auto",
    margin=STABILITY_MARGIN,
    tol=1e-6,
    maxiter=300,
    fill_budget=2e7,
    time_budget=DEFAULT_TIME_BUDGET,
    dense_max_n=DENSE_MAX_N,
):
    """Spectral radius of a (sparse) matrix with a stability certificate.

    Parameters
    ----------
    A : (n, n) ndarray or scipy.sparse matrix
        The closed loop.
    method : {'auto', 'dense', 'arpack', 'bound', 'norm'}
        See the module notes: ``'dense'`` eigenvalues (O(n^2) memory, O(n^3) time;
        ``'auto'`` up to ``dense_max_n`` states); ``'arpack'`` an estimate with its
        residual; ``'bound'`` and ``'norm'`` rigorous upper bounds; ``'auto'`` above
        ``dense_max_n`` states the estimate and the proofs that fit in ``time_budget``.
    margin : float
        Stability margin of :attr:`StabilityCertificate.stable`.
    tol : float
        Relative tolerance of ARPACK.
    maxiter : int
        ARPACK's restart budget (each restart is at most ``ncv`` products with ``A``).
    fill_budget : float
        Largest number of stored entries of a power ``A^k`` in ``'bound'`` (memory ~ 16 bytes
        per entry).
    time_budget : float, default 10
        Seconds that ``'auto'`` may take above ``dense_max_n`` states: first one pass of the
        power bound over ``A`` (``O(nnz)``; when it proves stability, the verdict is that
        bound, with no estimate of the radius), then ARPACK, stopped at the budget (at
        least :data:`ARPACK_MIN_SECONDS`), then the proofs with what is left of it (the
        bound stops squaring, the norm proof is not started when its factorisation is
        predicted to take longer). ``'arpack'`` stops at the same time (and ``maxiter``).
    dense_max_n : int, default 2000
        Largest matrix that ``'auto'`` decides by dense eigenvalues (a few seconds at 2000
        states).

    Returns
    -------
    StabilityCertificate
        The spectral radius or its estimate, a rigorous upper bound when one was proved, the
        method and the time spent; ``stable`` and ``proved`` give the verdict.

    Raises
    ------
    FPDArgumentError
        Unknown ``method``; ``'dense'`` for a matrix above 20000 states; ``A`` not a matrix
        of real numbers, options not numbers.
    FPDDimensionError
        ``A`` not square or empty.
    FPDValueError
        ``margin`` outside [0, 1], ``tol``, ``fill_budget`` or ``time_budget`` not positive,
        ``maxiter`` below 1.

    See Also
    --------
    certify : The proofs alone, with a budget of their own.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> from fpd_control.numerics.stability import spectral_radius
    >>> n = 5000                       # an upper bidiagonal loop whose spectral radius is 0.9
    >>> d = np.linspace(0.0, 0.5, n); d[17] = 0.9
    >>> A = scipy.sparse.diags([d, 0.3 * np.ones(n - 1)], [0, 1]).tocsr()
    >>> cert = spectral_radius(A)      # one pass of the bound proves it: no estimate needed
    >>> cert.method, bool(cert.proved and 0.9 <= cert.upper < 0.99)
    ('bound(k=1)', True)
    >>> bool(abs(spectral_radius(A, method="arpack").radius - 0.9) < 1e-9)
    True
    """
    check_option(method, "method", METHODS)
    A, margin = _as_loop(A, margin)
    time_budget = as_positive(time_budget, "time_budget")
    dense_max_n = as_int(dense_max_n, "dense_max_n", minimum=0)
    tol = as_positive(tol, "tol")
    maxiter = as_int(maxiter, "maxiter", minimum=1)
    fill_budget = as_positive(fill_budget, "fill_budget")
    start = time.perf_counter()
    n = A.shape[0]
    if method == "auto":
        method = "dense" if n <= dense_max_n else "sparse"
    if method == "dense":
        return _dense_certificate(A, margin, start)
    A = scipy.sparse.csr_matrix(A)
    if not np.all(np.isfinite(A.data)):
        return StabilityCertificate(
            np.inf,
            np.inf,
            np.nan,
            method,
            margin,
            time.perf_counter() - start,
            "non-finite entries",
        )
    upper, radius, residual, notes, used = np.inf, np.nan, np.nan, [], []
    deadline = start + time_budget
    if method == "sparse":  # one pass over A first: when it proves, no estimate is needed
        one_pass, k = _power_bound(A, fill_budget, -np.inf, max_power=1)
        if one_pass <= 1.0 - margin:
            return StabilityCertificate(
                np.nan, float(one_pass), np.nan, f"bound(k={k})", margin,
                time.perf_counter() - start, "",
            )  # fmt: skip
    if method in ("sparse", "arpack"):
        # an estimate gets at least ARPACK_MIN_SECONDS, whatever the proofs' budget
        radius, residual, note = _arpack(
            A, tol, maxiter, start + max(time_budget, ARPACK_MIN_SECONDS)
        )
        used.append("arpack")
        notes += [note] if note else []
    if method == "sparse" and not (np.isfinite(radius) and radius >= 1.0 - margin):
        upper, more, proof_notes = _prove(A, margin, deadline, fill_budget)
        used += more
        notes += proof_notes if upper > 1.0 - margin else []
    elif method == "bound":
        upper, k = _power_bound(A, fill_budget, deadline)
        used.append(f"bound(k={k})")
    elif method == "norm":
        upper, note = _norm_proof(A, margin, np.inf)
        used.append("norm")
        notes += [note] if note else []
    return StabilityCertificate(
        float(radius),
        float(upper),
        float(residual),
        "+".join(used),
        margin,
        time.perf_counter() - start,
        "; ".join(notes),
    )


def certify(A, *, timeout=60.0, margin=STABILITY_MARGIN, fill_budget=2e8, estimate=None):
    """Prove the Schur stability of a (sparse) closed loop, or say why it was not proved.

    The proofs of :func:`spectral_radius`, without its time limits: the norm proof
    (``rho(A) <= ||A||_2 <= c``, one sparse factorisation with the pattern of ``A' A``:
    about 0.3 s at 10**4 nodes of a 2-D lattice, 8 s at 10**5, under a second for 10**6
    nodes of a ring; memory about 24 bytes per entry of the factor, 0.5 GB at 10**5 nodes of
    a lattice), then the power bound with the time left (sparse powers ``A^k`` up to
    ``fill_budget`` stored entries, about 16 bytes each: its cost grows with the fill of the
    powers, a minute at 3000 nodes of a 2-D lattice near the edge of stability). Up to 2000
    states, dense eigenvalues.

    Parameters
    ----------
    A : (n, n) ndarray or scipy.sparse matrix
        The closed loop.
    timeout : float, default 60
        Seconds the proofs may take: the norm proof is not started when its factorisation is
        predicted (from a ball of 1/16 of the nodes, extrapolated) to take longer, and the
        power bound stops squaring when the time is up.
    margin : float
        Stability margin.
    fill_budget : float
        Most stored entries of a power ``A^k``.
    estimate : StabilityCertificate, optional
        An earlier certificate of ``A`` whose radius estimate to keep in the result.

    Returns
    -------
    StabilityCertificate
        With :attr:`~StabilityCertificate.proved` true when a proof succeeded.

    Raises
    ------
    FPDArgumentError, FPDDimensionError, FPDValueError
        ``A`` not a non-empty square matrix of real numbers; ``timeout`` or ``fill_budget``
        not positive, ``margin`` outside [0, 1]; ``estimate`` not a
        :class:`StabilityCertificate`.

    Examples
    --------
    >>> import numpy as np, scipy.sparse
    >>> from fpd_control.numerics.stability import certify
    >>> n = 30000                       # a lattice loop: rho = ||A||_2 = 0.99
    >>> A = scipy.sparse.diags([0.33, 0.33, 0.33], [-1, 0, 1], shape=(n, n)).tocsr()
    >>> cert = certify(A)
    >>> bool(cert.proved and 0.99 <= cert.upper < 0.9912)
    True
    """
    A, margin = _as_loop(A, margin)
    timeout = as_positive(timeout, "timeout")
    fill_budget = as_positive(fill_budget, "fill_budget")
    if estimate is not None and not isinstance(estimate, StabilityCertificate):
        raise FPDArgumentError(
            f"estimate must be None or a StabilityCertificate, got {type(estimate).__name__}"
        )
    start = time.perf_counter()
    if A.shape[0] <= DENSE_MAX_N:
        return _dense_certificate(A, margin, start)
    A = scipy.sparse.csr_matrix(A)
    radius, residual = (
        (np.nan, np.nan) if estimate is None else (estimate.radius, estimate.residual)
    )
    if not np.all(np.isfinite(A.data)):
        return StabilityCertificate(
            radius,
            np.inf,
            residual,
            "certify",
            margin,
            time.perf_counter() - start,
            "non-finite entries",
        )
    upper, used, notes = _prove(A, margin, start + timeout, fill_budget)
    if upper <= 1.0 - margin:
        notes = []
    elif not notes:
        notes = ["no proof succeeded within the budget"]
    method = "+".join((["arpack"] if estimate is not None and np.isfinite(radius) else []) + used)
    return StabilityCertificate(
        float(radius),
        float(upper),
        float(residual),
        method,
        margin,
        time.perf_counter() - start,
        "; ".join(notes),
    )


class _OutOfTime(Exception):
    """Raised by :func:`_arpack`'s operator once its deadline has passed."""


def _timed_operator(A, deadline):
    """``A`` as a LinearOperator that raises :class:`_OutOfTime` after ``deadline``."""

    def matvec(x):
        if time.perf_counter() > deadline:
            raise _OutOfTime
        return A @ x

    return scipy.sparse.linalg.LinearOperator(A.shape, matvec=matvec, dtype=A.dtype)


def _arpack(A, tol, maxiter, deadline=None):
    """Largest-modulus eigenvalue by ARPACK: (|lambda|, residual, note). Two eigenvalues are
    asked for (a real pair +-r or a complex pair has two of the largest modulus); when ARPACK
    does not converge within ``maxiter``, once more at a looser tolerance (1e-3). With a
    ``deadline`` (``time.perf_counter()``), ARPACK stops there (no estimate)."""
    n = A.shape[0]
    if n < 4:
        lam = np.linalg.eigvals(A.toarray())
        return float(np.max(np.abs(lam))), 0.0, ""
    v0 = np.random.default_rng(0).standard_normal(n)  # fixed start: deterministic
    op = A if deadline is None else _timed_operator(A, deadline)
    note = ""
    for tol_k in (tol, max(tol, 1e-3)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                vals, vecs = scipy.sparse.linalg.eigs(
                    op, k=2, which="LM", ncv=min(n - 1, 30), tol=tol_k, maxiter=maxiter, v0=v0
                )
            if tol_k != tol:
                note = f"ARPACK converged only to a relative tolerance of {tol_k:g}"
            break
        except scipy.sparse.linalg.ArpackNoConvergence as exc:
            vals, vecs = exc.eigenvalues, exc.eigenvectors
            if len(vals):
                note = (
                    "ARPACK did not converge within its budget: the radius is the largest "
                    "converged Ritz value"
                )
                break
        except (ValueError, RuntimeError) as exc:  # ARPACK error codes
            return np.nan, np.nan, f"ARPACK failed ({exc})"
        except _OutOfTime:
            return np.nan, np.nan, "ARPACK stopped at the time budget without an estimate"
    else:
        return np.nan, np.nan, "ARPACK found no eigenvalue within its budget"
    j = int(np.argmax(np.abs(vals)))
    x = vecs[:, j]
    residual = float(np.linalg.norm(A @ x - vals[j] * x) / max(np.linalg.norm(x), 1e-300))
    return float(np.abs(vals[j])), residual, note

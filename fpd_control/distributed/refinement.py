"""The structured design of a fitted distributed design: refine, the fallback, the bound.

:class:`StructuredMixin` gives :class:`~fpd_control.DistributedFPD` its
:meth:`~StructuredMixin.refine` (the best gains and local covariances of the windows'
sparsity, :mod:`~fpd_control.distributed.structured`), :meth:`~StructuredMixin.lower_bound`
(:mod:`~fpd_control.distributed.bound`) and :meth:`~StructuredMixin.summary`, and the
fallback that :meth:`~fpd_control.DistributedFPD.fit` calls when the message passing ends
without a certified stable loop.
"""

import time

import numpy as np

from ..errors import FPDArgumentError
from .bound import kl_lower_bound
from .diagnosis import warn_fit_end
from .objective import StructuredProblem
from .structured import (
    RefineOptions,
    RefineResult,
    make_objective,
    minimise,
    refine_start,
    structured_fallback,
)

__all__ = [
    "StructuredMixin",
    "FALLBACKS",
    "FALLBACK_TIMEOUT",
    "METHODS_USED",
    "check_fallback",
    "fallback_budget",
]

#: Choices of ``fit(fallback=...)``.
FALLBACKS = ("structured", None)
#: Seconds the structured fallback of ``fit`` may take at most, and at least (its budget is
#: ten times the message-passing rounds' time in between: :func:`fallback_budget`).
FALLBACK_TIMEOUT = 600.0
FALLBACK_MIN_TIMEOUT = 180.0


def fallback_budget(rounds_seconds):
    """Seconds the structured fallback may take after rounds of ``rounds_seconds``: ten times
    the rounds, at least :data:`FALLBACK_MIN_TIMEOUT`, at most :data:`FALLBACK_TIMEOUT`.

    Examples
    --------
    >>> fallback_budget(0.5), fallback_budget(20.0), fallback_budget(1e4)
    (180.0, 200.0, 600.0)
    """
    return float(min(FALLBACK_TIMEOUT, max(FALLBACK_MIN_TIMEOUT, 10.0 * rounds_seconds)))


#: Values of ``method_used_``.
METHODS_USED = ("message passing", "message passing + refine", "structured fallback")


def _history(minimum, start):
    """The ``history_`` entries of a refinement: KL rate, step, max |gradient|, time."""
    rows = [(start.kl, 0.0, float(np.max(np.abs(start.gradient), initial=0.0)), 0.0)]
    rows += [(t.kl, t.step, t.gradient, t.time) for t in minimum.trace]
    kl, step, grad, secs = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    return {"refine_kl_rate": kl, "refine_step": step, "refine_gradient": grad, "refine_time": secs}


class StructuredMixin:
    """:meth:`refine`, :meth:`lower_bound`, :meth:`summary` of a distributed design.

    A mixin: the class using it provides ``n``, ``_layout``, ``_table``, ``_Sigma``,
    ``_check_fitted()``, ``_certify(K, rounds_seconds)``, ``_keep(K, G)`` (store flat gains
    and covariances as the fitted attributes) and ``kl_rate()``.
    """

    def refine(self, *, max_iter=200, tol=1e-9, timeout=600.0, solves="auto"):
        """Minimise the true global KL rate over gains with the windows' sparsity; returns ``self``.

        From the fitted gains (which must give a stable global loop), L-BFGS on the gain
        entries inside the windows, with the local controller covariances optimal in closed
        form at every step (``G_i = inv(Gamma_i^-1 + B_i' X_K B_i)``, ``X_K`` the cost to go
        of the loop). A step is accepted only when the new global loop is proved stable and
        its KL rate is lower by more than the error bounds of the evaluations: the KL rate
        never increases and every accepted design is certified.

        Parameters
        ----------
        max_iter : int, default 200
            Most L-BFGS steps.
        tol : float, default 1e-9
            Stop when a step lowers the KL rate by less than this fraction.
        timeout : float or None, default 600
            Seconds; the best design so far is kept when they are up.
        solves : {'auto', 'dense', 'sparse'}
            Stein equations of the cost to go and the state covariance solved densely
            (O(n^3) per evaluation, exact up to rounding) or on a sparsity pattern with a
            rigorous error bound
            (:class:`~fpd_control.distributed.sparse_objective.SparseObjective`); ``'auto'``:
            dense up to 400 nodes. Budget per evaluation (one cost to go, one state
            covariance): dense, O(n^3) time and a few (n, n) arrays (8 n^2 bytes each);
            sparse, a few tens of sparse matrix-vector products on the pattern ``S`` of node
            pairs within graph distance ``r`` of the loop (``r`` grown from 8 until the
            residual bound is below 1e-5: 8-12 on rings, so ``|S|`` is about 25 n) and about
            50 bytes per entry of ``S`` times the entries of a row of ``A - B K``, linear in
            ``n`` on local networks. A refine takes a few evaluations per step (measured on a
            loaded 2-core machine: 0.3 s per evaluation at 1000 nodes, linear in ``n``);
            ``timeout`` caps it.

        Returns
        -------
        DistributedFPD
            ``self``: ``gains_``, ``controller_covs_``, ``certificate_``, ``stable_`` and
            ``history_`` (keys ``'refine_kl_rate'``, ``'refine_step'``,
            ``'refine_gradient'``, ``'refine_time'``: per accepted step, the first entry the
            start with optimal covariances) updated, ``refinement_`` (a
            :class:`~fpd_control.distributed.structured.RefineResult`: KL rate before and
            after, steps, why it stopped) and ``method_used_``.

        Raises
        ------
        FPDValueError
            The current global loop is not proved stable (``fit(fallback='structured')``
            looks for a stabilising controller).

        Notes
        -----
        The KL rate of gain ``K`` and block-diagonal covariance ``G`` is
        ``D = c + 1/2 tr(X_K Sigma_n) + 1/2 sum_i [tr((H_K)_ii G_i) - ln|G_i|]`` with
        ``X_K = A_cl' X_K A_cl + Sigma^-1 + K' Gamma^-1 K`` and ``H_K = Gamma^-1 + B' X_K B``;
        its gradient in ``K`` is ``(Gamma^-1 K - B' X_K A_cl) P_x`` (``P_x`` the stationary
        state covariance), of which the window entries are used
        (:mod:`~fpd_control.distributed.objective`). The message passing's fixed point is not
        a stationary point of ``D`` on the windows' gains; refinement typically lowers
        ``D / D_central`` by a few tenths of a per cent.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(20, a=3.9, eps=0.33)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(20) // 2,
        ...                                           Gamma=0.1).fit()
        >>> before = dist.kl_rate()
        >>> after = dist.refine().kl_rate()
        >>> bool(dist.stable_ and after < before and dist.lower_bound() <= after)
        True
        """
        self._check_fitted()
        options = RefineOptions(max_iter=max_iter, tol=tol, timeout=timeout, solves=solves)
        result = self._refine(options)
        self.refinement_ = result
        if self.method_used_ == "message passing":
            self.method_used_ = "message passing + refine"
        return self

    def _refine(self, options, *, track_before=True):
        """Refine the current design (see :meth:`refine`); returns the RefineResult."""
        t0 = time.perf_counter()
        deadline = None if options.timeout is None else t0 + options.timeout
        objective = make_objective(StructuredProblem.of(self), options.solves)
        before, start = refine_start(objective, self._K_flat.copy(), self._G_flat.copy())
        if not start.ok or start.kl > before.kl:
            start = objective.certify(objective.evaluate(before.theta, G_flat=before.G_flat))
        end = minimise(
            objective, start, max_iter=options.max_iter, tol=options.tol, deadline=deadline
        )
        best = end.best
        self._keep(best.theta.copy(), best.G_flat.copy())
        self._certify(self._K_flat, rounds_seconds=time.perf_counter() - t0)
        self.history_.update(_history(end, start))
        self._kl_known = (best.kl, best.error)
        if hasattr(self, "lower_bound_"):
            self.optimality_gap_ = float(best.kl / self.lower_bound_ - 1.0)
        return RefineResult(
            kl_before=before.kl,
            kl_after=best.kl,
            error=best.error,
            n_iter=len(end.trace),
            n_evaluations=end.n_evaluations + 2,
            converged=end.converged,
            message=end.message,
            seconds=time.perf_counter() - t0,
            solves=objective.name,
        )

    def _fallback(self, *, timeout):
        """After a fit without a certified stable loop: the structured fallback, then
        :meth:`refine`; sets ``method_used_``, ``fallback_`` and, on success, the design."""
        theta, result = structured_fallback(self, timeout=timeout)
        self.fallback_ = result
        if theta is None:
            return
        G = make_objective(StructuredProblem.of(self), "auto").evaluate(theta, gradient=False)
        self._keep(theta, G.G_flat)
        self._certify(self._K_flat, rounds_seconds=result.seconds)
        self.method_used_ = "structured fallback"
        remaining = None if timeout is None else max(timeout - result.seconds, 1.0)
        self.refinement_ = self._refine(RefineOptions(timeout=remaining))

    def _fallback_unstarted(self, end, error, tol):
        """After a first round that failed with ``error``: the structured fallback from the
        zero gains of the :class:`~fpd_control.distributed.fit.FitState` ``end``. Returns
        ``self``, or raises ``error``'s class with the fallback's reason (nothing fitted)."""
        self._store(end)
        self._fallback(timeout=fallback_budget(0.0))
        if not self.stable_:
            why = self.fallback_.reason
            self._reset()
            extra = {"eigenvalue": error.eigenvalue} if hasattr(error, "eigenvalue") else {}
            raise type(error)(
                f"{error}; the structured fallback found no stabilising controller with the "
                f"windows' sparsity either ({why})",
                **extra,
            ) from error
        warn_fit_end(end, self.certificate_, tol=tol, stacklevel=3, fallback=self.fallback_)
        return self

    def lower_bound(self, *, noise_cov=None, max_n=1500):
        """A rigorous lower bound on the KL rate of any controller with independent local noises.

        Every linear Gaussian controller ``u = -K x + eps`` with a stabilising ``K`` (any
        sparsity) and independent local noises ``eps_i ~ N(0, G_i)`` has a KL rate at least
        ``LB = c + 1/2 tr(P Sigma_n) + 1/2 sum_i [m_i + ln|Gamma_i^-1 + B_i' P B_i|]``,
        ``P`` the centralised Riccati solution (:mod:`~fpd_control.distributed.bound`):
        the centralised gain with the best block-diagonal covariance. ``LB >= D_central``
        (Fischer's inequality), with equality for a single subsystem. Without
        ``noise_cov``, sets ``lower_bound_`` and, once fitted,
        ``optimality_gap_ = D / LB - 1``.

        Parameters
        ----------
        noise_cov : optional
            Plant noise covariance; default ``Sigma``.
        max_n : int, default 1500
            Largest network whose centralised DARE is solved densely (O(n^3)); above, a
            spatially invariant network (block circulant with identical blocks) uses one
            small DARE per spatial frequency, at any size.

        Returns
        -------
        float
            The bound ``LB`` (nats per step).

        Raises
        ------
        SizeLimitError
            ``n > max_n`` and the network is not spatially invariant.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(12, a=3.9, eps=0.33)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(12) // 2,
        ...                                           Gamma=0.1).fit()
        >>> central = dist.centralised_design().kl_rate
        >>> bool(central <= dist.lower_bound() <= dist.kl_rate())
        True
        """
        bound = kl_lower_bound(self, noise_cov=noise_cov, max_n=max_n)
        if noise_cov is not None:  # the attributes are of the design's own noise
            return bound
        self.lower_bound_ = bound
        if hasattr(self, "gains_"):
            known = getattr(self, "_kl_known", None)
            D = known[0] if known is not None else self.kl_rate()
            self.optimality_gap_ = float(D / bound - 1.0) if np.isfinite(D) else np.inf
        return bound

    def summary(self):
        """A short text report of the design: size, rounds, verdict, KL rate, bound, method.

        Returns
        -------
        str
            Lines: size, rounds, the global loop's verdict, the method used, the fallback
            and refinement if any, the KL rate, the lower bound and the optimality gap.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(12, a=3.9, eps=0.33)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(12) // 2,
        ...                                           Gamma=0.1).fit()
        >>> text = dist.summary()
        >>> "proved stable" in text and "method: message passing" in text
        True
        """
        lines = [f"DistributedFPD: n = {self.n} nodes, {self._table.count} subsystems"]
        if not hasattr(self, "gains_"):
            return lines[0] + " (not fitted)"
        lines.append(
            f"message passing: {self.n_iter_} rounds, "
            f"{'converged' if self.converged_ else 'not converged'}"
        )
        cert = self.certificate_
        lines.append(f"global loop: {cert.verdict} ({cert})")
        lines.append(f"method: {self.method_used_}")
        fb = getattr(self, "fallback_", None)
        if fb is not None:
            lines.append(f"structured fallback: {'found' if fb.found else 'failed'}: {fb.reason}")
        ref = getattr(self, "refinement_", None)
        if ref is not None:
            lines.append(
                f"refine: KL rate {ref.kl_before:.10g} -> {ref.kl_after:.10g} in "
                f"{ref.n_iter} steps ({ref.solves} solves, {ref.seconds:.3g} s; {ref.message})"
            )
        known = getattr(self, "_kl_known", None)
        if known is not None:
            lines.append(f"KL rate: {known[0]:.10g} (error bound {known[1]:.2g})")
        elif self.certificate_.stable and self.n <= 20000:
            lines.append(f"KL rate: {self.kl_rate():.10g}")
        if hasattr(self, "lower_bound_"):
            gap = getattr(self, "optimality_gap_", np.nan)
            lines.append(f"lower bound: {self.lower_bound_:.10g} (optimality gap {gap:.3%})")
        return "\n".join(lines)


def check_fallback(fallback):
    """Validate ``fit(fallback=...)``."""
    if fallback not in FALLBACKS:
        raise FPDArgumentError(f"fallback must be 'structured' or None, got {fallback!r}")
    return fallback

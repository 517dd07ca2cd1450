"""The stability verdict of a fitted distributed design (paper §III-B).

A design can be stable in every local model while the true global loop
``A_cl = A - sum_i B_i K_i E_i`` is not; :class:`CertificateMixin` decides ``stable_`` from
``A_cl`` itself, once per fit, at a cost bounded by the fit's own message-passing rounds
(``stable_`` is ``True`` only when stability is proved):
dense eigenvalues up to 500 nodes; above, ARPACK's estimate of the radius (with its
residual) and the rigorous proofs of :func:`fpd_control.numerics.stability.spectral_radius`
that fit in ``max(seconds of the rounds, 1 s)``, and, where none proved it, dense
eigenvalues up to 3000 nodes when their predicted time fits in that budget (the proofs then
get the rest).
``certificate_`` says how the verdict was reached
(:attr:`~fpd_control.numerics.stability.StabilityCertificate.proved`); a proof that
did not fit is :meth:`~CertificateMixin.certify`'s, with a budget of its own. Every
certificate computed is cached, so :meth:`~CertificateMixin.spectral_radius` after ``fit``
costs nothing.
"""

import warnings

import numpy as np

from ..errors import FPDArgumentError, FPDWarning
from ..numerics.stability import METHODS
from ..numerics.stability import certify as _prove
from ..numerics.stability import spectral_radius as _certificate
from ..numerics.validation import as_bool, as_positive, check_keywords, check_option

__all__ = ["CertificateMixin"]

#: Smallest budget, in seconds, of the fit's verdict (the rounds of a small network take less).
MIN_VERDICT_SECONDS = 1.0
#: The fit decides ``stable_`` by dense eigenvalues up to this many nodes (a few hundredths of a
#: second); above, by ARPACK and the proofs within the budget (dense eigenvalues of 2000
#: nodes take seconds, more than the rounds of a ring of that size).
DENSE_VERDICT_MAX_N = 500
#: Without a proof, the fit's verdict falls back on dense eigenvalues (exact) up to this many
#: nodes when their predicted time, :func:`_dense_seconds`, fits in the budget (the proofs
#: then get the rest).
DENSE_PROOF_MAX_N = 3000
#: The options of :meth:`CertificateMixin.spectral_radius`, passed to
#: :func:`fpd_control.numerics.stability.spectral_radius`.
SPECTRAL_OPTIONS = ("tol", "maxiter", "fill_budget", "time_budget")


def _dense_seconds(n):
    """Predicted seconds of dense eigenvalues of ``n`` nodes on one core (0.58 s at 1000,
    2.9 s at 2000 measured; ``n^3`` with a margin)."""
    return 0.8 * (n / 1000.0) ** 3


def _cache_key(method, options):
    """The key of a certificate in the cache: the method and the options (known names; values
    that can be keys, i.e. numbers, which :func:`~fpd_control.numerics.stability.spectral_radius`
    then validates)."""
    check_keywords(
        {k: v for k, v in options.items() if k not in SPECTRAL_OPTIONS}, "spectral_radius"
    )
    key = (method, tuple(sorted(options.items())))
    try:
        hash(key)
    except TypeError:
        raise FPDArgumentError(
            f"the options of spectral_radius ({', '.join(SPECTRAL_OPTIONS)}) must be numbers, "
            f"got {options!r}"
        ) from None
    return key


class CertificateMixin:
    """The certificate of :class:`~fpd_control.DistributedFPD`: ``stable_``,
    ``certificate_``, :meth:`spectral_radius` and :meth:`certify`.

    A mixin: the class using it provides ``n``, ``_check_fitted()``, ``_closed_loop_matrix(K)``
    and the flat gains ``_K_flat`` of a fit; it keeps the certificates computed in
    ``_certificates`` (a dict by ``(method, options)``).
    """

    def _certify(self, K, rounds_seconds=0.0):
        """The verdict on the global loop of the flat gains ``K``, within
        ``max(rounds_seconds, 1 s)``: sets ``_certificates``, ``certificate_`` and ``stable_``;
        returns the certificate."""
        Acl = self._closed_loop_matrix(K)
        budget = max(float(rounds_seconds), MIN_VERDICT_SECONDS)
        # dense eigenvalues decide what no proof did, where they fit: keep their time
        dense = _dense_seconds(self.n)
        dense_ok = DENSE_VERDICT_MAX_N < self.n <= DENSE_PROOF_MAX_N and dense < budget
        proofs = budget - dense if dense_ok else budget
        cert = _certificate(Acl, method="auto", time_budget=proofs, dense_max_n=DENSE_VERDICT_MAX_N)
        if dense_ok and not cert.proved:
            cert = _certificate(Acl, method="dense")
        self._certificates = {("auto", ()): cert}
        first = cert.method.split("+")[0]
        if first in ("dense", "arpack"):  # also what those methods alone would give
            self._certificates[(first, ())] = cert
        self.certificate_ = cert
        # an estimate is not a proof: on a strongly non-normal loop ARPACK can miss a
        # localised mode at radius one, so only a proof makes the loop stable
        self.stable_ = cert.proved
        return cert

    def certify(self, timeout=60.0):
        """Prove the Schur stability of the true global loop, or say why it was not proved.

        The fit's verdict (``certificate_``) may be an estimate (ARPACK's radius with its
        residual) when no proof fitted in the time of the message-passing rounds. This runs
        the proofs of :func:`fpd_control.numerics.stability.certify` with a budget of their
        own: the norm proof (one sparse factorisation with the pattern of ``A_cl' A_cl``,
        about 0.3 s at 10**4 nodes of a 2-D lattice and 8 s at 10**5; under a second for
        10**6 nodes of a ring), then the power bound with the time left. A proof replaces
        ``certificate_`` (keeping its estimate of the radius); without one the fitted
        attributes are unchanged.

        Parameters
        ----------
        timeout : float, default 60
            Seconds the proofs may take (a factorisation predicted to take longer is not
            started).

        Returns
        -------
        fpd_control.numerics.stability.StabilityCertificate
            ``certificate_`` itself when it is already a proof.

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(3000, a=3.9, eps=0.33, sparse=True)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(3000) // 2,
        ...                                           Gamma=0.1).fit()
        >>> cert = dist.certify()
        >>> bool(cert.proved and cert.upper < 1 and dist.certificate_ is cert)
        True
        """
        self._check_fitted()
        timeout = as_positive(timeout, "timeout")
        if self.certificate_.proved:
            return self.certificate_
        cert = _prove(
            self._closed_loop_matrix(self._K_flat), timeout=timeout, estimate=self.certificate_
        )
        if cert.proved:
            self._certificates[("auto", ())] = self.certificate_ = cert
            self.stable_ = True
        return cert

    def spectral_radius(self, method="auto", *, certificate=False, **options):
        """Spectral radius of the true global loop ``A_cl = A - sum_i B_i K_i E_i``.

        Parameters
        ----------
        method : {'auto', 'dense', 'arpack', 'bound', 'norm'}
            ``'auto'``: the fit's verdict, cached (dense eigenvalues up to 500 nodes; above,
            the one-pass bound, or ARPACK's estimate and the proofs that fitted in the time of
            the rounds; a verdict proved without an estimate gets ARPACK's when the number is
            asked for). Others,
            computed once and cached (see :func:`fpd_control.numerics.stability.spectral_radius`):
            ``'dense'`` eigenvalues; ``'arpack'``, an estimate with the residual of its
            eigenpair; ``'bound'``, a rigorous upper bound (Gelfand and Collatz-Wielandt on
            sparse powers of ``A_cl``); ``'norm'``, the rigorous bound ``||A_cl||_2`` proved by
            a sparse factorisation.
        certificate : bool
            Return the :class:`~fpd_control.numerics.stability.StabilityCertificate` (value, bound,
            residual, method, time) instead of the number.
        **options
            ``tol``, ``maxiter``, ``fill_budget``, ``time_budget`` of
            :func:`fpd_control.numerics.stability.spectral_radius`.

        Returns
        -------
        float or StabilityCertificate
            ``max |eig(A_cl)|`` (its estimate for ``'arpack'``, the bound for ``'bound'``);
            below ``1 - 1e-8`` means the global randomised loop is Schur stable. When ARPACK
            finds no eigenvalue within its budget, the rigorous upper bound, with an
            :class:`~fpd_control.FPDWarning` (never a silent NaN).

        Examples
        --------
        >>> import numpy as np
        >>> import fpd_control as fpd
        >>> A = fpd.cml_jacobian(3000, a=3.9, eps=0.33, sparse=True)
        >>> dist = fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(3000) // 2,
        ...                                           Gamma=0.1).fit()
        >>> cert = dist.spectral_radius(certificate=True)   # the verdict: a one-pass bound
        >>> cert.method, cert.proved
        ('bound(k=1)', True)
        >>> rho = dist.spectral_radius()                    # ARPACK's estimate, on request
        >>> bool(dist.stable_ and rho <= cert.upper < 1)
        True
        """
        self._check_fitted()
        certificate = as_bool(certificate, "certificate")
        check_option(method, "method", METHODS)
        key = _cache_key(method, options)
        cert = self._certificates.get(key)
        if cert is None:
            cert = _certificate(self._closed_loop_matrix(self._K_flat), method=method, **options)
            self._certificates[key] = cert
        if certificate:
            return cert
        if method == "bound":
            return cert.upper
        why = cert.note or cert.method
        if not np.isfinite(cert.radius) and method == "auto":  # a proof without an estimate
            estimate = self.spectral_radius("arpack", certificate=True, **options)
            if np.isfinite(estimate.radius):
                return estimate.radius
            why = estimate.note or estimate.method
        if not np.isfinite(cert.radius):
            # ARPACK found no eigenvalue within its budget: the rigorous bound, never a NaN
            upper = cert.upper if np.isfinite(cert.upper) else self.spectral_radius("bound")
            warnings.warn(
                f"the spectral radius could not be estimated within the budget "
                f"({why}); returning its rigorous upper bound "
                f"{upper:.6g} (certificate=True gives the details)",
                FPDWarning,
                stacklevel=2,
            )
            return upper
        return cert.radius

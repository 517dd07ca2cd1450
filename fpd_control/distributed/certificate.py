"""The stability certificate of a fitted distributed design (paper §III-B).

A design can be stable in every local model while the true global loop
``A_cl = A - sum_i B_i K_i E_i`` is not; :class:`CertificateMixin` decides ``stable_`` from
``A_cl`` itself (:func:`fpd_control.numerics.stability.spectral_radius`: dense eigenvalues up to
2000 nodes, a rigorous upper bound, ARPACK), once per fit, and caches every certificate it
computes so that :meth:`~CertificateMixin.spectral_radius` does not pay for one twice.
"""

import warnings

import numpy as np

from ..errors import FPDArgumentError, FPDWarning
from ..numerics.stability import DENSE_MAX_N
from ..numerics.stability import spectral_radius as _certificate

__all__ = ["CertificateMixin"]


class CertificateMixin:
    """The certificate of :class:`~fpd_control.DistributedFPD`: ``stable_``,
    ``certificate_`` and :meth:`spectral_radius`.

    A mixin: the class using it provides ``n``, ``_check_fitted()``, ``_closed_loop_matrix(K)``
    and the flat gains ``_K_flat`` of a fit; it keeps the certificates computed in
    ``_certificates`` (a dict by ``(method, options)``).
    """

    def _certify(self, K):
        """Certify the global loop of the flat gains ``K``: sets ``_certificates``,
        ``certificate_`` and ``stable_``; returns the certificate."""
        # the certificate: dense eigenvalues up to 2000 nodes, else the rigorous bound
        # (ARPACK's estimate only when the bound does not certify stability)
        Acl = self._closed_loop_matrix(K)
        self._certificates = {}
        if self.n <= DENSE_MAX_N:
            cert = self._certificates[("dense", ())] = _certificate(Acl, method="dense")
        else:
            cert = self._certificates[("bound", ())] = _certificate(Acl, method="bound")
            if not cert.stable:
                cert = self._certificates[("auto", ())] = _certificate(Acl, method="auto")
        self.certificate_ = cert
        self.stable_ = cert.stable
        return cert

    def spectral_radius(self, method="auto", *, certificate=False, **options):
        """Spectral radius of the true global loop ``A_cl = A - sum_i B_i K_i E_i``.

        Parameters
        ----------
        method : {'auto', 'dense', 'arpack', 'bound'}
            How (see :func:`fpd_control.numerics.stability.spectral_radius`): ``'dense'``
            eigenvalues (exact up to rounding; 'auto' up to 2000 nodes); ``'arpack'``, an estimate
            with the residual of its eigenpair; ``'bound'``, a rigorous upper bound (Gelfand and
            Collatz-Wielandt on sparse powers of ``A_cl``). ``'auto'`` above 2000 nodes: the bound
            and ARPACK, each within a budget (seconds at 10**5 nodes), never a hang.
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
        >>> cert = dist.spectral_radius(certificate=True)        # sparse: bound + ARPACK
        >>> bool(dist.stable_ and cert.radius <= cert.upper < 1)
        True
        """
        self._check_fitted()
        if not isinstance(certificate, (bool, np.bool_)):
            raise FPDArgumentError(f"certificate must be True or False, got {certificate!r}")
        if method == "auto" and not options and self.n <= DENSE_MAX_N:
            method = "dense"  # what 'auto' computes: the fit's certificate
        key = (method, tuple(sorted(options.items())))
        cert = self._certificates.get(key)
        if cert is None:
            cert = _certificate(self._closed_loop_matrix(self._K_flat), method=method, **options)
            self._certificates[key] = cert
        if certificate:
            return cert
        if method == "bound":
            return cert.upper
        if not np.isfinite(cert.radius):
            # ARPACK found no eigenvalue within its budget: the rigorous bound, never a NaN
            upper = cert.upper if np.isfinite(cert.upper) else self.spectral_radius("bound")
            warnings.warn(
                f"the spectral radius could not be estimated within the budget "
                f"({cert.note or cert.method}); returning its rigorous upper bound "
                f"{upper:.6g} (certificate=True gives the details)",
                FPDWarning,
                stacklevel=2,
            )
            return upper
        return cert.radius

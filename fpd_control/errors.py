"""Exceptions and warnings raised by :mod:`fpd_control`.

Every exception derives from :class:`FPDError` and from the python-control
(or builtin) exception a python-control user already catches:

- ``FPDArgumentError`` (also ``control.ControlArgument``, a ``TypeError``): an argument of
  the wrong kind: continuous-time system, transfer function, unknown option.
- ``FPDDimensionError`` (also ``control.ControlDimension``, a ``ValueError``): wrong shape.
- ``FPDValueError`` (also ``ValueError``): NaN/Inf, non-symmetric or non-positive-definite
  matrices, unreadable files.
- ``NotStabilizableError`` (an ``FPDValueError`` and a ``numpy.linalg.LinAlgError``): ``(A, B)``
  has an uncontrollable unstable eigenvalue; the message names it.
- ``DesignError`` (a ``numpy.linalg.LinAlgError``, hence a ``ValueError``): the Riccati solver
  failed for another reason.

Every failure of a Riccati equation is a ``numpy.linalg.LinAlgError``, as the failures of
``control.dare``/``control.dlqr`` with ``method='scipy'`` are, so that code written for
python-control that catches ``LinAlgError`` catches them too. Where python-control reports a
mistake with a class other than the one above, the error is an instance of both, so that code
written for python-control catches it:

- ``NotSymmetricError`` (an ``FPDValueError`` and an ``FPDArgumentError``): a matrix that must
  be symmetric is not (python-control's ``dare`` raises ``ControlArgument`` for this).
- ``GainShapeError`` (an ``FPDDimensionError`` and an ``FPDArgumentError``): a gain or an
  ``integral_action`` matrix of the wrong size (python-control raises ``ControlArgument``).
- ``FPDFileError`` (an ``FPDValueError`` and an ``OSError``): a design file that cannot be
  written or read.
- ``SizeLimitError`` (an ``FPDValueError`` and a ``MemoryError``): a request whose memory would
  exceed the stated budget; the message gives the estimate and the budget.
- ``UnsupportedOptionError`` (an ``FPDArgumentError`` and a ``NotImplementedError``): a
  python-control option with no FPD implementation (python-control raises
  ``NotImplementedError`` for patterns it does not know).

:class:`ConvergenceWarning` is issued when the distributed message passing stops
before its tolerance is met.
"""

from control import ControlArgument, ControlDimension
from numpy.linalg import LinAlgError

__all__ = [
    "FPDError",
    "FPDArgumentError",
    "FPDDimensionError",
    "FPDValueError",
    "NotStabilizableError",
    "DesignError",
    "NotSymmetricError",
    "GainShapeError",
    "FPDFileError",
    "SizeLimitError",
    "UnsupportedOptionError",
    "ExecutorError",
    "FPDWarning",
    "ConvergenceWarning",
    "StabilityWarning",
]


class FPDError(Exception):
    """Base class of every exception raised by :mod:`fpd_control`."""


class FPDArgumentError(FPDError, ControlArgument):
    """An argument of the wrong kind: wrong type, continuous time, unknown option."""


class FPDDimensionError(FPDError, ControlDimension):
    """An argument of the wrong shape."""


class FPDValueError(FPDError, ValueError):
    """An argument with invalid values: NaN/Inf, not symmetric, not positive definite."""


class NotStabilizableError(FPDValueError, LinAlgError):
    """``(A, B)`` is not stabilisable, so no design can stabilise the loop.

    Also a ``numpy.linalg.LinAlgError``, as python-control's ``dare``/``dlqr`` report a
    Riccati equation without a stabilising solution.

    Attributes
    ----------
    eigenvalue : complex
        An eigenvalue of ``A`` outside the open unit disc that ``B`` cannot move.
    """

    def __init__(self, message, eigenvalue=None):
        super().__init__(message)
        self.eigenvalue = eigenvalue


class DesignError(FPDError, LinAlgError):
    """The Riccati equation of a design could not be solved.

    A ``numpy.linalg.LinAlgError`` (a ``ValueError``), as python-control's ``dare``/``dlqr``
    report a failed solve.
    """


class NotSymmetricError(FPDValueError, FPDArgumentError):
    """A matrix that must be symmetric is not.

    A ``ValueError`` (as every invalid value here) and a ``control.ControlArgument`` (as
    python-control's ``dare``/``dlqr`` report a non-symmetric weight).
    """


class GainShapeError(FPDDimensionError, FPDArgumentError):
    """A gain or ``integral_action`` matrix of the wrong size.

    A ``control.ControlDimension`` (as every wrong shape here) and a
    ``control.ControlArgument`` (as python-control's ``dlqr`` and
    ``create_statefbk_iosystem`` report these sizes).
    """


class FPDFileError(FPDValueError, OSError):
    """A design file cannot be written, or is not a readable, consistent design file."""


class SizeLimitError(FPDValueError, MemoryError):
    """The memory a request needs exceeds its stated budget (``memory_limit``).

    Attributes
    ----------
    nbytes : int
        The estimated memory, in bytes.
    limit : int
        The budget, in bytes.
    """

    def __init__(self, message, nbytes=None, limit=None):
        super().__init__(message)
        self.nbytes = nbytes
        self.limit = limit


class UnsupportedOptionError(FPDArgumentError, NotImplementedError):
    """A python-control option that has no FPD implementation here; the message says why."""


class ExecutorError(FPDError, RuntimeError):
    """The executor running the local designs of a distributed design round failed.

    It raised (a killed worker, a broken pool, a Dask cluster left without workers), did not
    finish within ``timeout`` seconds, or returned something other than one result per
    local design. Errors of this package raised by a local design itself (an
    :class:`FPDError`) are not wrapped. Also a ``RuntimeError``.
    """


class FPDWarning(UserWarning):
    """Base class of the warnings issued by :mod:`fpd_control`."""


class ConvergenceWarning(FPDWarning):
    """An iterative design stopped before meeting its tolerance."""


class StabilityWarning(FPDWarning):
    """The true global closed loop of a distributed design is not certified Schur stable.

    Issued by :meth:`DistributedFPD.fit <fpd_control.DistributedFPD.fit>` (the loop
    ``A - sum_i B_i K_i E_i``; then ``stable_ = False``) and by
    :func:`~fpd_control.distributed_output_design` (the loop with the local filters; then
    ``stable = False`` and ``kl_rate = inf``). Certified stable means a spectral radius of
    at most ``1 - STABILITY_MARGIN``: from dense eigenvalues, or, for the fit of a network
    too large for them, proved by a bound or estimated
    (:class:`~fpd_control.numerics.StabilityCertificate`).
    """

"""Exceptions and warnings raised by :mod:`fpd_control`.

Every exception derives from :class:`FPDError` and from the python-control
(or builtin) exception a python-control user already catches:

- ``FPDArgumentError`` (also ``control.ControlArgument``, a ``TypeError``): an argument of
  the wrong kind: continuous-time system, transfer function, unknown option.
- ``FPDDimensionError`` (also ``control.ControlDimension``, a ``ValueError``): wrong shape.
- ``FPDValueError`` (also ``ValueError``): NaN/Inf, non-symmetric or non-positive-definite
  matrices, unreadable files.
- ``NotStabilizableError`` (an ``FPDValueError``): ``(A, B)`` has an uncontrollable unstable
  eigenvalue; the message names it.
- ``DesignError`` (also ``ValueError``): the Riccati solver failed for another reason.

:class:`ConvergenceWarning` is issued when the distributed message passing stops
before its tolerance is met.
"""

from control import ControlArgument, ControlDimension

__all__ = [
    "FPDError",
    "FPDArgumentError",
    "FPDDimensionError",
    "FPDValueError",
    "NotStabilizableError",
    "DesignError",
    "ConvergenceWarning",
]


class FPDError(Exception):
    """Base class of every exception raised by :mod:`fpd_control`."""


class FPDArgumentError(FPDError, ControlArgument):
    """An argument of the wrong kind: wrong type, continuous time, unknown option."""


class FPDDimensionError(FPDError, ControlDimension):
    """An argument of the wrong shape."""


class FPDValueError(FPDError, ValueError):
    """An argument with invalid values: NaN/Inf, not symmetric, not positive definite."""


class NotStabilizableError(FPDValueError):
    """``(A, B)`` is not stabilisable, so no design can stabilise the loop.

    Attributes
    ----------
    eigenvalue : complex
        An eigenvalue of ``A`` outside the open unit disc that ``B`` cannot move.
    """

    def __init__(self, message, eigenvalue=None):
        super().__init__(message)
        self.eigenvalue = eigenvalue


class DesignError(FPDError, ValueError):
    """The Riccati equation of a design could not be solved."""


class ConvergenceWarning(UserWarning):
    """An iterative design stopped before meeting its tolerance."""

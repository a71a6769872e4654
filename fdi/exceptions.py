"""Exceptions raised by fdi.

Every error subclasses a built-in (``ValueError`` or ``RuntimeError``) so callers
that do not know fdi can still catch it, and every message names the thing that
is wrong, the value it had and what was expected.
"""

__all__ = ["FDIError", "DimensionError", "DesignError", "IsolabilityError",
           "ScenarioError"]


class FDIError(Exception):
    """Base class of every fdi error."""


class DimensionError(FDIError, ValueError):
    """A matrix or vector has the wrong shape."""


class DesignError(FDIError, ValueError):
    """A residual-generator design is impossible or numerically unsound.

    Attributes
    ----------
    fault : int or None
        1-based number of the fault whose generator failed, if any.
    condition : str
        Short name of the condition that failed (``"rank"``, ``"isolability"``,
        ``"observability"``, ``"placement"``, ...).
    """

    def __init__(self, message, fault=None, condition=""):
        super().__init__(message)
        self.fault = fault
        self.condition = condition


class IsolabilityError(DesignError):
    """A fault cannot be isolated from the others (S* meets Im L_i, or the
    signatures are dependent)."""


class ScenarioError(FDIError, ValueError):
    """A simulation scenario or option is invalid."""

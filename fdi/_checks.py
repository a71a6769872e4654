"""Shape and value checks shared by the whole package (one helper, one message style)."""

import numpy as np

from .exceptions import DimensionError, ScenarioError

__all__ = []


def _floats(name, value, what):
    """``value`` as a float array, or a :class:`DimensionError` in the field's own words (not numpy's)."""
    if isinstance(value, (str, bytes)):
        raise DimensionError(f"{name} must be {what}; got the text {value!r}")
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        reason = "rows of different lengths" if "inhomogeneous" in str(exc) or "sequence" in str(exc) else \
            "entries that are not numbers"
        raise DimensionError(f"{name} must be {what}; got {reason}: {_short(value)}") from None


def _short(value, most=80):
    text = repr(value)
    return text if len(text) <= most else text[:most - 3] + "..."


def as_matrix(name, value, rows=None, cols=None):
    """Return ``value`` as a finite 2-D float array, checking its shape.

    The message names the matrix and the expected size, e.g.
    ``"B has the wrong number of rows; expected 6 instead of 5"``.
    """
    arr = _floats(name, value, "a matrix of numbers")
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1) if cols in (None, 1) else arr.reshape(1, -1)
    if arr.ndim != 2:
        raise DimensionError(f"{name} must be a matrix; got an array with {arr.ndim} dimensions")
    if rows is not None and arr.shape[0] != rows:
        raise DimensionError(f"{name} has the wrong number of rows; expected {rows} instead of {arr.shape[0]}")
    if cols is not None and arr.shape[1] != cols:
        raise DimensionError(f"{name} has the wrong number of columns; expected {cols} instead of {arr.shape[1]}")
    if not np.all(np.isfinite(arr)):
        raise DimensionError(f"{name} has non-finite entries (NaN or Inf); expected finite numbers")
    return arr


def as_vector(name, value, size=None):
    """Return ``value`` as a finite 1-D float array of length ``size``."""
    arr = _floats(name, value, "a vector of numbers").reshape(-1)
    if size is not None and arr.size != size:
        raise DimensionError(f"{name} has the wrong length; expected {size} instead of {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise DimensionError(f"{name} has non-finite entries (NaN or Inf): {arr.tolist()}")
    return arr


def finite_scalar(name, value, *, low=None, high=None, low_open=False, high_open=False,
                  error=ScenarioError):
    """Return ``value`` as a float inside the given interval, or raise ``error``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number; got {value!r}") from None
    if not np.isfinite(x):
        raise error(f"{name} must be a finite number; got {x}")
    lo_bad = low is not None and (x <= low if low_open else x < low)
    hi_bad = high is not None and (x >= high if high_open else x > high)
    if lo_bad or hi_bad:
        lo = "" if low is None else ("(" if low_open else "[") + f"{low}"
        hi = "" if high is None else f"{high}" + (")" if high_open else "]")
        if low is None:
            want = f"at most {high}" if not high_open else f"below {high}"
        elif high is None:
            want = f"at least {low}" if not low_open else f"greater than {low}"
        else:
            want = f"in {lo}, {hi}"
        raise error(f"{name} must be {want}; got {x}")
    return x

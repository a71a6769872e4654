"""Shape and value checks shared by the whole package (one helper, one message style), and the memory a run
may take (:func:`memory_limit`, :func:`check_fits`)."""

import os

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


# ---------------------------------------------------------------------------------------------------------------
# sizes: what a run may allocate

#: Environment variable that sets the memory one run may take (bytes, or a number with K, M, G, T: ``8G``).
MEMORY_ENV = "FDI_MEMORY_LIMIT"
#: The share of the machine's memory one run may take when :data:`MEMORY_ENV` is not set.
MEMORY_SHARE = 0.5
#: The limit where the machine's memory cannot be read (bytes).
FALLBACK_MEMORY = 8 * 2 ** 30
_UNITS = {"": 1, "K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}


def fmt_bytes(n):
    """``n`` bytes in words: ``"1.5 GiB"``, ``"45.5 TiB"``, ``"312 B"``."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            break
        n /= 1024
    if unit == "B":
        return f"{n:.0f} B"
    return f"{n:.1f} {unit}" if abs(n) < 1e4 else f"{n:.3g} {unit}"


def _machine_memory():
    """Physical memory of this machine, or of the control group this process runs in if that is smaller."""
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        pass
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(f).read().strip()
        except OSError:
            continue
        if text.isdigit():
            sizes.append(int(text))
    sizes = [s for s in sizes if s > 0]
    return min(sizes) if sizes else None


def memory_limit():
    """``(bytes, where the limit comes from)``: the memory one run may take.

    ``FDI_MEMORY_LIMIT`` if set (bytes, or ``8G``, ``512M``), else half the
    machine's physical memory (``os.sysconf("SC_PHYS_PAGES")``, or the control
    group's limit if smaller), else 8 GiB.
    """
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        unit = text[-1].upper() if text[-1].upper() in _UNITS and not text[-1].isdigit() else ""
        number = text[:-1] if unit else text
        try:
            value = float(number) * _UNITS[unit]
        except ValueError:
            value = float("nan")
        if not np.isfinite(value) or value <= 0:
            raise ScenarioError(f"{MEMORY_ENV}={text!r}: expected a positive number of bytes, e.g. 4e9 or 4G")
        return int(value), f"{MEMORY_ENV}"
    machine = _machine_memory()
    if machine is None:
        return FALLBACK_MEMORY, f"the default where the machine's memory is unknown; {MEMORY_ENV} sets another"
    return int(machine * MEMORY_SHARE), f"half this machine's {fmt_bytes(machine)}; {MEMORY_ENV} sets another"


def check_fits(need, what, detail="", fix="", error=ScenarioError):
    """Refuse, before allocating, ``need`` bytes above :func:`memory_limit`, in one line (an ``error``).

    ``what`` names the thing (``"the run"``), ``detail`` says where the bytes
    go, ``fix`` what to change.
    """
    limit, source = memory_limit()
    if need > limit:
        raise error(f"{what} needs {fmt_bytes(need)} of memory{' (' + detail + ')' if detail else ''}; "
                            f"the limit is {fmt_bytes(limit)} ({source})" + (f": {fix}" if fix else ""))
    return need

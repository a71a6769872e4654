"""The master's run options (step order, loop, time-out), light to import: the command line reads them without FMPy."""

import math
import os

from .master_result import CosimError

__all__ = ["ORDERS", "LOOPS", "DEFAULT_TIMEOUT", "check_timeout", "default_timeout"]

#: The step orders of ``CoSimulation.run(order=...)`` besides a list of components.
ORDERS = ("gauss-seidel", "jacobi")
#: Where the macro steps run (``CoSimulation.run(loop=...)``).
LOOPS = ("auto", "compiled", "python")
#: Seconds one FMU call may take before the run is stopped (isolated runs).
DEFAULT_TIMEOUT = 60.0


def check_timeout(timeout, what="timeout"):
    """Seconds, or None for no limit (``0`` or infinity)."""
    try:
        t = float(timeout)
    except (TypeError, ValueError):
        raise CosimError(f"{what} must be a number of seconds (0: no limit); got {timeout!r}") from None
    if math.isnan(t) or t < 0:
        raise CosimError(f"{what} must be a number of seconds >= 0 (0: no limit); got {timeout!r}")
    return None if t == 0 or math.isinf(t) else t


def default_timeout():
    """The time-out of an FMU call when none is given: ``FDI_FMU_TIMEOUT`` (seconds, 0: no limit) if set,
    else :data:`DEFAULT_TIMEOUT`.  The variable reaches worker processes too (``fdi demo``, campaigns)."""
    env = os.environ.get("FDI_FMU_TIMEOUT", "").strip()
    if not env:
        return DEFAULT_TIMEOUT
    return check_timeout(env, "FDI_FMU_TIMEOUT")

"""FMU log capture that is safe with FMPy's logger proxy.

FMPy formats the variadic FMI log message in C (``fmpy.logging.addLoggerProxy``)
and keeps *one global pointer* to the last Python logger registered with it.  A
logger per instance therefore sends every FMU's messages to whichever instance
registered last, and once that logger is garbage-collected the next FMU that
logs calls freed memory.  Here there is one process-lifetime logger that
dispatches on the callbacks' ``componentEnvironment`` to a per-instance sink.
"""

import ctypes
import itertools

from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.logging import addLoggerProxy

__all__ = ["logging_callbacks", "release_callbacks", "STATUS_NAMES"]

STATUS_NAMES = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")

#: componentEnvironment -> list receiving ``(status, text)``, or None (print as FMPy does)
_LOG_SINKS = {}
_SINK_IDS = itertools.count(1)
_LOGGER = []


def _dispatch(env, name, status, category, message):
    text = message.decode("utf-8", "replace") if message else ""
    sink = _LOG_SINKS.get(env or 0)
    if sink is None:
        label = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else status
        print(f"[{label}] {text}")
    else:
        sink.append((int(status), text))


def logging_callbacks(log=None):
    """FMI 2.0 callbacks for ``FMU2Slave.instantiate(callbacks=...)`` whose messages go to ``log``.

    Parameters
    ----------
    log : list, optional
        Receives ``(status, text)`` tuples; None prints them.

    Returns
    -------
    fmpy.fmi2.fmi2CallbackFunctions
        Keep it alive as long as the instance; call :func:`release_callbacks` after freeing it.
    """
    if not _LOGGER:
        _LOGGER.append(fmi2CallbackLoggerTYPE(_dispatch))
    sink = next(_SINK_IDS)
    _LOG_SINKS[sink] = log
    cb = fmi2CallbackFunctions()
    cb.logger = _LOGGER[0]
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    cb.componentEnvironment = sink
    addLoggerProxy(ctypes.byref(cb))  # the proxy's global logger is now ours, which never goes away
    return cb


def release_callbacks(cb):
    """Forget the sink of callbacks from :func:`logging_callbacks` (after the instance is freed)."""
    _LOG_SINKS.pop(cb.componentEnvironment or 0, None)

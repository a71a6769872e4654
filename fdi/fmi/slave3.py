"""The FMI 2.0 slaves of ``fmu_src/`` as FMI 3.0 co-simulation slaves of pythonfmu3 (FMI plumbing only).

``fdi build --fmi 3`` builds every FMU of ``fmu_src/`` from the same script as its FMI 2.0
version: the script runs unchanged (``resources/slave2/<Name>.py``, with pythonfmu 0.7's pure
Python classes bundled), and :func:`fmi3_class` makes the class pythonfmu3 instantiates: an
``Fmi3Slave`` that creates the FMI 2.0 slave and registers its variables under the same names,
value references, causalities, variabilities and descriptions (Real -> Float64, Integer ->
Int32, Boolean, String), and forwards every callback to it.  So each FMU's variables and
behaviour are defined once.

What pythonfmu3 0.3.4's binary does, read in its C++ wrapper and measured here
(``tests/test_fmi3_build.py``), and what is done about it:

* every instantiation inserts the FMU's ``resources`` folder at ``sys.path[0]`` and never
  releases that string: :func:`fdi.fmi.bundle.fmi3_entry` takes it out again and releases it;
* it imports the script once per process, so a second copy of an FMU (another build or
  extraction) would run the first copy's class: the script's class looks at the ``resources``
  it is given and instantiates that FMU's own (:func:`fdi.fmi.bundle.fmi3_entry`);
* every message in its log queue leaks four references (the attributes it reads and never
  releases): nothing goes through that queue; messages reach the host's callback directly
  (:class:`fdi.fmi.bundle.FmiLogger3`), errors whether or not logging is on, the others only
  with it, as for FMI 2.0;
* ``fmi3EnterInitializationMode`` passes neither start nor stop time to Python (no
  ``setup_experiment``): fdi's binary (``fdi/fmi/fmi3shim.c``) sets them first on
  :data:`EXPERIMENT_VR` and the slave's ``setup_experiment(start, stop, None)`` runs at
  initialisation; without that binary, 0 and no stop time, and the start time from the first
  ``fmi3DoStep`` (FMI 3.0's start time) if that is not 0;
* an exception in a callback releases the instance, its class and its log queue once, and
  ``fmi3FreeInstance`` releases them again: each is given one reference before the exception
  leaves (the host gets ``fmi3Fatal`` and survives);
* ``fmi3SetFMUState`` never releases what ``_set_fmu_state`` returns: it returns None with that
  reference given back; ``fmi3GetFMUState`` replaces a state the host passes to be reused by a
  new one and never releases the old one: fdi's binary releases it;
* array setters call ``np.reshape(newshape=)``, which numpy 2.4 removed: every variable here
  has its own setter (none is an array), and the builder mends the bundled copy;
* the binary is not linked to libpython: fdi's binary loads one in a process that has none
  (docs/fmus.md, FMI 3.0).
"""

import ctypes
import math
import sys
import weakref

from pythonfmu import Boolean, Integer, Real, String
from pythonfmu.enums import Fmi2Status
from pythonfmu3 import Boolean as Boolean3
from pythonfmu3 import Float64, Fmi3Slave, Int32
from pythonfmu3 import String as String3
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Status, Fmi3Variability

from .bundle import KNOWN_LOGGER_LAYOUT3, FmiLogger3, _BadState, _shared, read_manifest
from .slave import _WeakCall, get_state, log, set_state, state_from_bytes, state_to_bytes

__all__ = ["fmi3_class", "TYPES", "TIME_DESCRIPTION", "EXPERIMENT_VR"]

#: The FMI 3.0 independent variable ``time`` every FMU has (the last value reference).
TIME_DESCRIPTION = "simulation time: the communication point the FMU has reached [s]"

#: The value references on which fdi/fmi/fmi3shim.c sets the start and the stop time (NaN: none) before
#: fmi3EnterInitializationMode; no variable has them (pythonfmu3 numbers its variables from 0).
EXPERIMENT_VR = 2147483000

#: pythonfmu 0.7 variable class -> pythonfmu3's
TYPES = {Real: Float64, Integer: Int32, Boolean: Boolean3, String: String3}

#: pythonfmu3's callbacks that run the FMI 2.0 slave's (which logs its own errors)
_FORWARDED = ("enter_initialization_mode", "exit_initialization_mode", "do_step", "terminate")
#: pythonfmu3's callbacks on the variables (errors logged here)
_ACCESS = ("get_float64", "get_int32", "get_boolean", "get_string",
           "set_float64", "set_int32", "set_boolean", "set_string")

_shared().state_io3 = getattr(_shared(), "state_io3", None) or (state_to_bytes, state_from_bytes)


def _logger(kwargs):
    """The host's logger (None outside an FMU, or for a binary of unknown layout)."""
    resources = kwargs.get("resources")
    try:
        layout = read_manifest(resources).get("logger") if resources else None
        return FmiLogger3(kwargs.get("logger"), layout) if layout == KNOWN_LOGGER_LAYOUT3 else None
    except (OSError, ValueError, KeyError):
        return None


def _no_compensation(slave):
    return None


def _variable(v):
    """The pythonfmu3 variable of pythonfmu 0.7's ``v`` (same name, causality, variability, description)."""
    kw = {"causality": Fmi3Causality[v.causality.name] if v.causality is not None else None,
          "variability": Fmi3Variability[v.variability.name] if v.variability is not None else None,
          "description": v.description, "getter": v.getter, "setter": v.setter}
    if getattr(v, "initial", None) is not None:
        kw["initial"] = Fmi3Initial[v.initial.name]
    return TYPES[type(v)](v.name, **kw)


def _init(self, entry=None, **kwargs):
    Fmi3Slave.__init__(self, **kwargs)
    self._fmi3_entry = entry        # the class pythonfmu3 holds (it releases it once per failed callback)
    self._fmi3_logger = _logger(kwargs)
    self._fmi3_started = False
    self._fmi3_experiment = None    # (start, stop) from fdi/fmi/fmi3shim.c
    self._fmi3_time = 0.0
    inner = type(self)._fmi2_class(**{k: kwargs[k] for k in ("instance_name", "resources", "visible") if k in kwargs})
    inner.__dict__["_fmi_logger"] = self._fmi3_logger
    inner.__dict__["_fmi_on_fatal"] = _no_compensation
    self._fmi2 = inner
    for key in ("author", "description", "default_experiment", "version", "license", "copyright"):
        if getattr(inner, key, None) is not None:
            setattr(self, key, getattr(inner, key))
    for vr in sorted(inner.vars):
        self.register_variable(_variable(inner.vars[vr]))
        if self.vars[vr] is None or self.vars[vr].name != inner.vars[vr].name:
            raise RuntimeError(f"{self.modelName}: value reference {vr} differs between FMI 2.0 and FMI 3.0")
    # FMI 3.0 wants exactly one independent variable: time, after the others (their value references stay)
    self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                   variability=Fmi3Variability.continuous, description=TIME_DESCRIPTION,
                                   getter=_WeakCall(self._time), setter=None))  # no cycle: freed at once
    self.initial_dependencies = getattr(inner, "initial_dependencies", {})
    self._flush()


def _time(self):
    return self._fmi3_time


def _flush(self):
    """Deliver the FMI 2.0 slave's queued messages to the host (never through pythonfmu3's leaking queue)."""
    queue = self._fmi2.log_queue
    if not queue:
        return
    direct = self._fmi3_logger
    for m in list(queue):
        status = int(m.status)
        if direct is None:
            self.log(m.msg.replace("%%", "%"), Fmi3Status(status), debug=m.debug)
        elif status >= 3 or direct.debug_logging:
            try:
                direct(status, m.category or f"logStatus{Fmi3Status(status).name.capitalize()}", m.msg)
            except (OSError, ValueError):
                pass
    queue.clear()


def _compensate(self):
    # pythonfmu3 0.3.4 releases the instance, the class it called and the log queue once when a callback raises,
    # and once more at fmi3FreeInstance: one reference each, so that the host survives the error.
    for obj in (self, self._fmi3_entry, self.log_queue):
        if obj is not None:
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def _guarded(name, fn, logs):
    def guarded(self, *args):
        try:
            return fn(self, *args)
        except Exception as exc:
            if logs:
                _log_error(self._fmi2, f"{name} failed: {exc}")
            self._compensate()
            raise
        finally:
            self._flush()
    guarded.__name__ = name
    return guarded


def _log_error(inner, text):
    log(inner, f"{inner.modelName} '{inner.instance_name}': {text}", Fmi2Status.error)


def _set_float64(self, vrs, values):
    if len(vrs) == 2 and vrs[0] == EXPERIMENT_VR and vrs[1] == EXPERIMENT_VR + 1:
        self._fmi3_experiment = (values[0], None if math.isnan(values[1]) else values[1])
        return None
    return Fmi3Slave.set_float64(self, vrs, values)


def _enter_initialization_mode(self):
    # pythonfmu3 passes no start or stop time; fdi/fmi/fmi3shim.c sets them first.  Without it: 0 and none, and the
    # start time from the first step
    start, stop = self._fmi3_experiment or (0.0, None)
    self._fmi3_time = start
    self._fmi2.setup_experiment(start, stop, None)
    return self._fmi2.enter_initialization_mode()


def _do_step(self, current_time, step_size):
    if not self._fmi3_started:
        self._fmi3_started = True
        if self._fmi3_experiment is None and current_time != 0.0:  # FMI 3.0: the first point is the start time
            self._fmi2.setup_experiment(current_time, None, None)
    ok = self._fmi2.do_step(current_time, step_size)
    if ok:
        self._fmi3_time = current_time + step_size
    return ok


def _get_fmu_state(self):
    return {"fmi2": get_state(self._fmi2), "started": self._fmi3_started, "time": self._fmi3_time}


def _set_fmu_state(self, state):
    if isinstance(state, _BadState):
        raise ValueError(state.reason)
    if not isinstance(state, dict) or "fmi2" not in state:
        raise ValueError(f"this FMU state is not one of {self.modelName}; got a {type(state).__name__}")
    set_state(self._fmi2, state["fmi2"])
    self._fmi3_started, self._fmi3_time = state["started"], state["time"]
    if sys.version_info < (3, 12):  # pythonfmu3 never releases the result: give back the reference it takes
        ctypes.pythonapi.Py_DecRef(ctypes.py_object(None))
    return None


def _forward(name):
    def call(self, *args):
        return getattr(self._fmi2, name)(*args)
    return call


_CLASSES = weakref.WeakKeyDictionary()


def fmi3_class(cls2):
    """The pythonfmu3 ``Fmi3Slave`` class that runs the pythonfmu 0.7 slave class ``cls2`` (one per class)."""
    cls = _CLASSES.get(cls2)
    if cls is not None:
        return cls
    ns = {"__init__": _init, "__doc__": cls2.__doc__, "__module__": cls2.__module__, "_fmi2_class": cls2,
          "_flush": _flush, "_compensate": _compensate, "_time": _time}
    own = {"enter_initialization_mode": _enter_initialization_mode, "do_step": _do_step,
           "exit_initialization_mode": _forward("exit_initialization_mode"), "terminate": _forward("terminate")}
    for name in _FORWARDED:
        ns[name] = _guarded(name, own[name], logs=False)
    for name in _ACCESS:
        ns[name] = _guarded(name, _set_float64 if name == "set_float64" else getattr(Fmi3Slave, name), logs=True)
    ns["_get_fmu_state"] = _guarded("fmi3GetFMUState", _get_fmu_state, logs=True)
    ns["_set_fmu_state"] = _guarded("fmi3SetFMUState", _set_fmu_state, logs=True)
    cls = type(cls2.__name__, (Fmi3Slave,), ns)
    _CLASSES[cls2] = cls
    return cls

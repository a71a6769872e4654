"""Helpers for the pythonfmu slaves in ``fmu_src/`` (FMI plumbing only, no diagnosis math).

The FMUs in ``fmu_src/<Name>/<Name>.py`` are thin adapters over :mod:`fdi`.  pythonfmu 0.7
finds the slave class of an FMU with the regular expression ``class Name(Fmi2Slave):`` on
the script's source, so the slaves cannot share a base class; they call the functions
here instead and are decorated with :func:`fmi_boundary`.

Errors at the FMI boundary (measured with pythonfmu 0.7.0 under FMPy 0.3.32):

* ``do_step`` returning ``False`` gives ``fmi2Discard``; the instance stays usable.  A
  :class:`StepError` raised inside ``do_step`` (a non-finite input, a state that blows
  up, ...) is logged with status error and turned into that return value.
* Any other exception escaping a callback gives ``fmi2Fatal``, with the messages
  queued by ``self.log`` delivered to the host's logger.  pythonfmu's wrapper then
  drops one reference to the slave, its class and its log queue and drops them once
  more when the instance is freed; without compensation that frees live objects and
  crashes the host a few calls later (segmentation fault).  :func:`fmi_boundary`
  compensates by adding exactly one reference to each before re-raising, so the host
  survives and the instance is still freed normally.  pythonfmu 0.7's ``fmi2DoStep``
  has no way to return ``fmi2Error`` (a Python exception is ``fmi2Fatal``, ``False`` is
  ``fmi2Discard`` with a request to terminate, which FMPy takes as the end of the run),
  so a communication step the FMU cannot take (not a whole multiple of the sample time
  ``h``, not positive) is a :class:`StepSizeError`: logged, then ``fmi2Fatal``.
* Messages with status error (or worse) reach the host's logger whether or not the
  instance was created with logging on (FMI 2.0 allows them always): when pythonfmu
  would not forward them, :func:`log` calls the host's logger itself
  (:class:`fdi.fmi.bundle.FmiLogger`).

Sampled data (:func:`sample_times`): every FMU has a sample time ``h``; ``do_step(t, n h)``
takes ``n`` samples ``t, t + h, ..., t + (n - 1) h`` with the inputs held at their values
at ``t``, and its outputs are those of the last sample (for the plant, the state at
``t + n h``): what the FMU would output at the end of the step had the master stepped it
``n`` times at ``h`` with the same inputs.

FMU state (:func:`fmi_boundary` adds pythonfmu's ``_get_fmu_state`` hooks): the whole
internal state of the slave, not only its variables: every attribute that is not FMI
plumbing or a function (filters, moving-average buffers, latches, the noise generator,
the plant's state, the controller, the reference), deep-copied; a variable's array is
restored in place, so the variables keep reading it.  Serialised with :mod:`pickle`
behind a header naming the FMU, and read back only by an unpickler that accepts numpy,
scipy's interpolants and the FMU's own ``fdi`` classes.
"""

import copy
import ctypes
import functools
import io
import json
import math
import pickle
import re
import types
import weakref
from pathlib import Path

import numpy as np
from pythonfmu import (
    Boolean,
    DefaultExperiment,
    Fmi2Causality,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.enums import Fmi2Status

from .._checks import finite_scalar
from ..exceptions import FDIError, ScenarioError
from ..trajectory import make_trajectory
from .bundle import FmiLogger, read_manifest

__all__ = ["StepError", "StepSizeError", "fmi_boundary", "log", "reals", "boolean", "integer", "string",
           "finite_inputs", "unit_of", "check_step", "sample_times", "sample_time", "sample_time_parameter",
           "log_warnings",
           "torque_descriptions", "trajectory_parameter", "parse_trajectory_parameter", "ReferenceSampler",
           "get_state", "set_state", "state_to_bytes", "state_from_bytes", "FMU_STATE_MAGIC", "SAMPLE_TIME",
           "DEFAULT_EXPERIMENT", "UNITS", "STATE_DESCRIPTIONS", "ROBOT_PARAMETERS", "ROBOT_PARAM_NAMES",
           "SIZE_REALS", "SIZE_BOOLEANS", "SUPERVISOR_FAULT_BOOLEANS", "SUPERVISOR_FAULT_REALS", "ON_FAULT_PARAMETER",
           "SUPERVISOR_ACTION_INTEGERS"]

#: Units that may appear in a description ``"text [unit]"``, with their SI base-unit exponents.
#: ``"-"`` marks a variable without a single physical unit (Booleans, integers, mixed residuals).
UNITS = {
    "m": {"m": 1}, "rad": {"rad": 1}, "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2}, "s": {"s": 1}, "1/s": {"s": -1}, "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2}, "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "1": {},
}

#: Descriptions of the six states (plant outputs, diagnoser inputs, noise ports), in
#: the order of :data:`fdi.model.STATE_NAMES`.
STATE_DESCRIPTIONS = {
    "X": "position of the centre Q along the global X axis [m]",
    "Y": "position of the centre Q along the global Y axis [m]",
    "phi": "heading [rad]",
    "VX": "velocity of Q along X [m/s]",
    "VY": "velocity of Q along Y [m/s]",
    "Vphi": "angular velocity [rad/s]",
}

#: The Table I parameters of :class:`fdi.model.RobotParams` with their descriptions.
ROBOT_PARAMETERS = {
    "Rw": "wheel radius [m]",
    "M": "robot mass [kg]",
    "R": "distance from the centre Q to each wheel [m]",
    "Io": "moment of inertia of one wheel about its axle [kg.m2]",
    "IQ": "moment of inertia of the robot about Q [kg.m2]",
    "beta": "viscous wheel friction [N.m.s/rad]",
    "K": "driving torque gain [1]",
}
ROBOT_PARAM_NAMES = tuple(ROBOT_PARAMETERS)

# After the flag (fdi.severity, fdi.accommodation): the variables the Diagnoser FMUs (pythonfmu and native) and the
# Supervisor FMUs (pythonfmu and native) add for it, each a (name, description) in value-reference order, written
# once here so that the twins cannot drift apart.

#: The Diagnoser's fault sizes (outputs, Real, discrete): fdi.severity.OnlineSeverity's estimate of each wheel.
SIZE_REALS = (
    [(f"rho{i}", f"estimated lost fraction of wheel {i}'s torque (fdi.severity: at 10 points over the 1 s after "
      "its latch; 0 until sized) [-]") for i in (1, 2, 3)]
    + [(f"rho{i}_low", f"lower end of the 95 % interval of rho{i} (0 until sized) [-]") for i in (1, 2, 3)]
    + [(f"rho{i}_high", f"upper end of the 95 % interval of rho{i} (1 until sized) [-]") for i in (1, 2, 3)])
#: The Diagnoser's Booleans for them (outputs, discrete).
SIZE_BOOLEANS = [(f"sized{i}", f"wheel {i}'s fault is sized: rho{i} and its interval hold an estimate, the wheel "
                  "carried enough torque for it (interval within +-0.15) [-]") for i in (1, 2, 3)]
#: The Supervisor's inputs from the Diagnoser (Boolean, then Real).
SUPERVISOR_FAULT_BOOLEANS = (
    [(f"fault{i}", f"wheel {i}'s fault isolated (the Diagnoser's fault{i}), read at the switch [-]") for i in (1, 2, 3)]
    + [(f"sized{i}", f"wheel {i}'s fault sized (the Diagnoser's sized{i}), read at the switch [-]") for i in (1, 2, 3)])
SUPERVISOR_FAULT_REALS = [(f"rho{i}", f"wheel {i}'s lost torque fraction (the Diagnoser's rho{i}), read at the "
                           "switch [-]") for i in (1, 2, 3)]
#: The Supervisor's parameter (String, fixed; start "stop").
ON_FAULT_PARAMETER = ("on_fault", "what the robot does stop_delay after the first fault_detected: stop; compensate "
                      "(a partial fault's command divided by 1 - rho); limp (the flagged wheel released, the two "
                      "others track X, Y); compensate and limp need a trajectory [-]")
#: The Supervisor's outputs (Integer, discrete).
SUPERVISOR_ACTION_INTEGERS = [
    ("action", "what the switch decided: -1 before it, 0 stop, 1 compensate, 2 limp [-]"),
    ("reason", "why it stopped instead of carrying on (fdi.accommodation.REASONS): 0 it did not, 1 a fault too large "
               "to compensate, 2 two or more wheels flagged, 3 a wheel flagged after the switch, 4 a flagged wheel "
               "not sized [-]")]

#: The default experiment of every fdi FMU: 1 s at the paper's 1 ms step.
DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

_UNIT_RE = re.compile(r"\[([^\[\]]+)\]\s*$")


class StepError(FDIError, RuntimeError):
    """A communication step that cannot be taken with these inputs (reported as ``fmi2Discard``)."""


class StepSizeError(FDIError, RuntimeError):
    """A communication step size the FMU cannot take (reported with status error, then ``fmi2Fatal``)."""


def unit_of(description):
    """The unit at the end of a description ``"text [unit]"`` (None for ``[-]``).

    Raises
    ------
    ValueError
        No ``[unit]`` at the end, or a unit not in :data:`UNITS`.
    """
    m = _UNIT_RE.search(description or "")
    if not m:
        raise ValueError(f"variable description {description!r} does not end with its unit in brackets, "
                         "e.g. 'heading [rad]' ('[-]' if it has none)")
    unit = m.group(1).strip()
    if unit == "-":
        return None
    if unit not in UNITS:
        raise ValueError(f"unit {unit!r} in description {description!r} is not one of {sorted(UNITS)}")
    return unit


def log(slave, message, status=Fmi2Status.ok):
    """Send ``message`` to the host's logger, written so that it arrives as it reads.

    An FMI 2.0 logger takes the message as a ``printf`` format (FMPy's logger proxy
    and libcosim format it in C): a ``%`` in the text, as in "80 % usable", would be a
    conversion that reads an argument that is not there.  Every ``%`` is doubled.
    Messages are queued for pythonfmu, which forwards them only with debug logging on;
    an error (or worse) without it goes to the host's logger directly.
    """
    text = str(message).replace("%", "%%")
    direct = slave.__dict__.get("_fmi_logger")
    if status in (Fmi2Status.error, Fmi2Status.fatal) and direct is not None:
        try:
            if not direct.debug_logging:
                direct(int(status), f"logStatus{status.name.capitalize()}", text)
                return
        except (OSError, ValueError):
            pass
    slave.log(text, status)


def _survive_fatal(slave):
    # One reference each for the slave, its class and its log queue: pythonfmu 0.7
    # releases them once when a callback raises and once more in fmi2FreeInstance.
    for obj in (slave, type(slave), slave.log_queue):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


_CALLBACKS = ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
              "terminate", "get_real", "get_integer", "get_boolean", "get_string",
              "set_real", "set_integer", "set_boolean", "set_string")


def _guard(name, method):
    @functools.wraps(method)
    def guarded(self, *args):
        try:
            if name == "do_step" and not self.__dict__.get("_initialized"):
                raise StepError("do_step before initialisation; expected fmi2EnterInitializationMode and a "
                                "successful fmi2ExitInitializationMode first")
            result = method(self, *args)
            if name == "exit_initialization_mode":
                self._initialized = True
            return result
        except Exception as exc:
            if isinstance(exc, StepError) and name == "do_step":
                log(self, f"{self.modelName} '{self.instance_name}': {exc}", Fmi2Status.error)
                return False
            log(self, f"{self.modelName} '{self.instance_name}': {name} failed: {exc}", Fmi2Status.error)
            self.__dict__.get("_fmi_on_fatal", _survive_fatal)(self)  # fdi.fmi.slave3 compensates for its binary
            raise
    return guarded


def _direct_logger(kwargs):
    """The host's logger behind pythonfmu's (None outside an FMU, or for a pythonfmu binary of unknown layout)."""
    resources = kwargs.get("resources")
    if not kwargs.get("logger") or not resources:
        return None
    try:
        layout = read_manifest(resources).get("logger")
        return FmiLogger(kwargs["logger"], kwargs.get("instance_name", ""), layout)
    except (OSError, ValueError, KeyError):
        return None


def _init(init):
    @functools.wraps(init)
    def __init__(self, **kwargs):
        self.__dict__["_fmi_logger"] = _direct_logger(kwargs)
        init(self, **kwargs)
    return __init__


def fmi_boundary(cls):
    """Class decorator: make every FMI callback of a pythonfmu slave fail safely, and its state gettable.

    :class:`StepError` in ``do_step`` -> error message in the log, ``fmi2Discard``;
    any other exception (a :class:`StepSizeError`, say) -> error message in the log,
    ``fmi2Fatal``, host unharmed.  ``do_step`` before a successful
    ``exit_initialization_mode`` is a :class:`StepError`.  Error messages reach the host
    with logging on or off.  ``fmi2GetFMUstate``, ``fmi2SetFMUstate`` and their
    serialisation save and restore the slave's whole internal state (:func:`get_state`).
    """
    for name in _CALLBACKS:
        setattr(cls, name, _guard(name, getattr(cls, name)))
    cls.__init__ = _init(cls.__init__)
    cls._get_fmu_state = _guard("get_fmu_state", get_state)
    cls._set_fmu_state = _guard("set_fmu_state", set_state)
    cls._fmu_state_to_bytes = staticmethod(state_to_bytes)
    cls._fmu_state_from_bytes = staticmethod(state_from_bytes)
    return cls


# ---------------------------------------------------------------------------------------------------------
# FMU state

#: Attributes of a slave that are FMI plumbing, never state (pythonfmu's and ours).
_PLUMBING = frozenset({"vars", "log_queue", "instance_name", "resources", "visible", "guid", "author", "license",
                       "version", "copyright", "modelName", "description", "default_experiment", "_fmi_logger",
                       "_fmi_arrays", "initial_dependencies", "_fmi_on_fatal"})

#: First bytes of a serialised state.
FMU_STATE_MAGIC = b"fdi-fmu-state 1\n"


def _structural(value):
    return isinstance(value, (types.FunctionType, types.MethodType, types.BuiltinFunctionType, functools.partial,
                              type, types.ModuleType, weakref.ProxyTypes, weakref.ref, _WeakCall))


def _state_tree(obj, arrays, skip):
    """``{name: value}`` of ``obj``'s state: registered arrays by index, in-place containers by their own tree."""
    out = {}
    for k, v in obj.__dict__.items():
        if k in skip or _structural(v) or v is arrays.get("slave"):
            continue
        if isinstance(v, np.ndarray) and id(v) in arrays:
            out[k] = ("array", arrays[id(v)])
        elif getattr(v, "fmi_state_in_place", False):
            out[k] = ("tree", _state_tree(v, arrays, ()))
        else:
            out[k] = ("value", v)
    return out


def get_state(slave):
    """The slave's whole internal state, as a new object independent of the slave (``_get_fmu_state``)."""
    live = slave.__dict__.get("_fmi_arrays", [])
    arrays = {id(a): i for i, a in enumerate(live)}
    arrays["slave"] = slave
    tree = _state_tree(slave, arrays, _PLUMBING)
    values = [a.copy() for a in live]
    return {"fmu": _identity(slave), "arrays": values, "tree": copy.deepcopy(tree, {id(slave): slave})}


def _restore(obj, tree, live, memo):
    for k, (kind, v) in tree.items():
        if kind == "array":
            obj.__dict__[k] = live[v]
        elif kind == "tree":
            _restore(obj.__dict__[k], v, live, memo)
        else:
            obj.__dict__[k] = copy.deepcopy(v, memo)


def set_state(slave, state):
    """Restore a state of :func:`get_state` (``_set_fmu_state``); the state stays usable for another restore."""
    if not isinstance(state, dict) or state.get("fmu") != _identity(slave):
        raise ValueError(f"this FMU state is not one of {slave.modelName} ({_identity(slave)}); got one of "
                         f"{state.get('fmu') if isinstance(state, dict) else type(state).__name__}")
    live = slave.__dict__.get("_fmi_arrays", [])
    if len(live) != len(state["arrays"]):
        raise ValueError(f"this FMU state has {len(state['arrays'])} variable arrays; {slave.modelName} has {len(live)}")
    for a, v in zip(live, state["arrays"]):
        a[...] = v
    _restore(slave, state["tree"], live, {id(slave): slave})
    return None


def _identity(slave):
    """What a state must come from: the FMU's content digest inside an FMU, else the class."""
    digest = type(slave).__dict__.get("_fmi_digest")
    if digest is None:
        resources = slave.resources
        try:
            digest = read_manifest(resources)["fmu"] if resources else None
        except (OSError, ValueError, KeyError):
            digest = None
        digest = f"{slave.modelName}:{digest or type(slave).__qualname__}"
        type.__setattr__(type(slave), "_fmi_digest", digest)
    return digest


def state_to_bytes(state):
    """The bytes of ``fmi2SerializeFMUstate``: a header and the pickled state."""
    return FMU_STATE_MAGIC + pickle.dumps(state, protocol=4)


#: The name of an FMU's bundled fdi (fdi.fmi.bundle.private_name), whose classes a state of that FMU holds.
_BUNDLED = re.compile(r"_fdi_[0-9a-f]{16}")


class _StateUnpickler(pickle.Unpickler):
    """Reads what :func:`state_to_bytes` writes and nothing that could run code: numpy arrays and generators,
    scipy's interpolants, the FMU's own fdi classes and plain containers."""

    _BUILTINS = frozenset({"set", "frozenset", "complex", "slice", "range", "bytearray", "object"})

    def find_class(self, module, name):
        top = module.split(".")[0]
        fdi_pkg = __name__.split(".")[0]
        ok = (top == "numpy" or module.startswith("scipy.interpolate") or top == fdi_pkg or _BUNDLED.fullmatch(top)
              or (module == "builtins" and name in self._BUILTINS) or (module, name) == ("copyreg", "_reconstructor")
              or (module == "collections" and name in ("OrderedDict", "deque")))
        if not ok:
            raise pickle.UnpicklingError(f"an FMU state may not hold {module}.{name}")
        return super().find_class(module, name)


def state_from_bytes(data):
    """The state of ``fmi2DeSerializeFMUstate`` (checked by :func:`set_state` when it is restored)."""
    data = bytes(data)
    if not data.startswith(FMU_STATE_MAGIC):
        raise ValueError("these bytes are not a serialised fdi FMU state (no header)")
    return _StateUnpickler(io.BytesIO(data[len(FMU_STATE_MAGIC):])).load()


def _frozen(slave, name, variability, value):
    """Log and return True if ``name`` may not be set now (a fixed parameter after initialisation)."""
    if variability == Fmi2Variability.fixed and slave.__dict__.get("_initialized"):
        log(slave, f"{slave.modelName} '{slave.instance_name}': {name} is a fixed parameter and cannot change "
            f"after initialisation (value {value!r} ignored; reset or re-instantiate to change it)", Fmi2Status.error)
        return True
    return False


class _WeakCall:
    """A callable holding its function weakly when it is a method of the slave: the slave's variables must not
    keep the slave alive, so that it is freed the moment pythonfmu releases it (no reference cycle to wait for the
    garbage collector: a host that instantiates in a loop keeps a flat memory)."""

    __slots__ = ("fn",)

    def __init__(self, fn):
        self.fn = weakref.WeakMethod(fn) if isinstance(fn, types.MethodType) else (lambda: fn)

    def __call__(self, *args):
        fn = self.fn()
        return None if fn is None else fn(*args)


def _setter(slave, name, variability, arr, i, on_set):
    if variability != Fmi2Variability.fixed and on_set is None:
        return functools.partial(arr.__setitem__, i)  # inputs: the host sets them every step
    ref, call = weakref.ref(slave), (_WeakCall(on_set) if on_set is not None else None)

    def set_(value):
        s = ref()
        if s is None or _frozen(s, name, variability, value):
            return
        arr[i] = value
        if call is not None:
            call()
    return set_


def _refuse(slave, name):
    ref = weakref.ref(slave)

    def set_(value):
        s = ref()
        if s is not None:
            log(s, f"{s.modelName} '{s.instance_name}': {name} is an output and cannot be set "
                f"(value {value!r} ignored)", Fmi2Status.error)
    return set_


def reals(slave, names, descriptions, causality, start=None, variability=None, on_set=None):
    """Register Real variables backed by one float array and return the array.

    Parameters
    ----------
    slave : pythonfmu.Fmi2Slave
    names : sequence of str
        Variable names (no dots).
    descriptions : sequence of str or dict
        One description per name, each ending with its unit, e.g. ``"heading [rad]"``.
    causality : pythonfmu.Fmi2Causality
    start : sequence of float, optional
        Start values (zeros by default); also the values before the first step.
    variability : pythonfmu.Fmi2Variability, optional
        ``fixed`` or ``tunable`` for parameters; ``discrete`` for the outputs of a
        sampled-data block (FMI 2.0: they change only at communication points);
        continuous (the default) otherwise.
    on_set : callable, optional
        Called without arguments after the host sets one of the variables.
    """
    if isinstance(descriptions, dict):
        descriptions = [descriptions[n] for n in names]
    arr = np.zeros(len(names)) if start is None else np.array(start, dtype=float)
    if arr.shape != (len(names),) or len(descriptions) != len(names):
        raise ValueError(f"{len(names)} names need as many start values and descriptions; "
                         f"got {arr.shape} and {len(descriptions)}")
    settable = causality in (Fmi2Causality.input, Fmi2Causality.parameter)
    for i, (name, desc) in enumerate(zip(names, descriptions)):
        unit_of(desc)
        setter = _setter(slave, name, variability, arr, i, on_set) if settable else _refuse(slave, name)
        slave.register_variable(Real(name, causality=causality, variability=variability, description=desc,
                                     getter=functools.partial(arr.item, i), setter=setter))
    slave.__dict__.setdefault("_fmi_arrays", []).append(arr)  # restored in place by set_state
    return arr


def _attribute(slave, kind, convert, name, description, causality, start, variability):
    unit_of(description)
    setattr(slave, name, convert(start))
    ref = weakref.ref(slave)

    def set_(value):
        s = ref()
        if s is not None and not _frozen(s, name, variability, value):
            setattr(s, name, convert(value))
    setter = set_ if causality != Fmi2Causality.output else _refuse(slave, name)
    slave.register_variable(kind(name, causality=causality, variability=variability, description=description,
                                 getter=lambda: getattr(ref(), name), setter=setter))


def boolean(slave, name, description, causality, start=False, variability=Fmi2Variability.discrete):
    """Register a Boolean attribute ``slave.<name>`` (discrete, as FMPy requires)."""
    _attribute(slave, Boolean, bool, name, description, causality, start, variability)


def integer(slave, name, description, causality, start=0, variability=Fmi2Variability.fixed):
    """Register an Integer attribute ``slave.<name>``."""
    _attribute(slave, Integer, int, name, description, causality, start, variability)


def string(slave, name, description, causality, start="", variability=Fmi2Variability.fixed):
    """Register a String attribute ``slave.<name>`` (a parameter: fixed or tunable)."""
    _attribute(slave, String, str, name, description, causality, start, variability)


def torque_descriptions(what):
    """``["torque <what> wheel 1 [N.m]", ...]`` for the three wheels."""
    return [f"torque {what} wheel {i} [N.m]" for i in (1, 2, 3)]


def finite_inputs(names, values, t, what="input"):
    """Raise :class:`StepError` naming the first non-finite value of ``values``."""
    values = values.tolist() if isinstance(values, np.ndarray) else list(values)
    if math.isfinite(sum(values)):  # fast path: a NaN or an Inf makes the sum non-finite
        return
    for name, v in zip(names, values):
        if not math.isfinite(v):
            raise StepError(f"{what} {name} = {v} at t = {t:.9g} s is not finite; expected a finite number "
                            "(the step was not taken and the outputs keep their previous values)")


def check_step(t, dt, h):
    """The number of samples ``n`` in ``do_step(t, dt)``: ``dt = n h`` within 1e-9 relative.

    Raises
    ------
    StepSizeError
        ``dt`` is not positive and finite, or not a whole multiple of ``h``.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise StepSizeError(f"communication step size {dt!r} s at t = {t:.9g} s; expected a positive whole "
                            f"multiple of the sample time h = {h!r} s")
    n = round(dt / h)
    if n < 1 or abs(dt - n * h) > 1e-9 * max(dt, h):
        raise StepSizeError(f"communication step size {dt!r} s at t = {t:.9g} s is not a whole multiple of the "
                            f"sample time h = {h!r} s; step with h (or n h: n samples with the inputs held), or "
                            "set the parameter h to the master's step")
    return n


def sample_times(t, dt, h):
    """The sample times of ``do_step(t, dt)``: ``[t, t + h, ..., t + (n - 1) h]`` with ``n = dt / h``
    (:func:`check_step`); ``(k + j) h`` when ``t = k h`` exactly, as a master stepping ``t_k = k h`` counts."""
    n = check_step(t, dt, h)
    k = round(t / h)
    if k * h == t:
        return [(k + j) * h for j in range(n)]
    return [t + j * h for j in range(n)]


def sample_time(value):
    """The sample-time parameter ``h``, checked at initialisation (positive and finite)."""
    return finite_scalar("h (sample time)", value, low=0.0, low_open=True)


#: Description of the sample-time parameter ``h`` of the FMUs other than the Diagnoser.
SAMPLE_TIME = ("sample time: every communication step must be a whole multiple n h of it (n samples, inputs held) "
               "[s]")


def sample_time_parameter(slave, description=SAMPLE_TIME, start=1e-3):
    """Register the fixed parameter ``h`` (register it last: the other value references stay as they were)."""
    return reals(slave, ("h",), [description], Fmi2Causality.parameter, start=(start,),
                 variability=Fmi2Variability.fixed)


def log_warnings(slave, records):
    """Forward ``warnings.catch_warnings(record=True)`` records to the FMU log (status warning)."""
    for w in records:
        log(slave, f"{slave.modelName} '{slave.instance_name}': {w.message}", Fmi2Status.warning)


# ---------------------------------------------------------------------------------------------------------
# the trajectory parameter of the Supervisor FMU

def trajectory_parameter(traj):
    """The text of the Supervisor FMU's String parameter ``trajectory`` for ``traj`` (``""`` for None).

    The JSON of ``traj.as_dict()``, self-contained: a :class:`fdi.trajectory.Waypoints`
    or :class:`fdi.trajectory.Recorded` read from a CSV file carries its points
    (``points``, or ``t, X, Y, phi``) instead of the file's ``path``, so the FMU
    needs no file.  Numbers are written with 17 significant digits (JSON's
    ``repr``), so :func:`parse_trajectory_parameter` rebuilds the same trajectory
    bit for bit.

    Examples
    --------
    >>> from fdi.trajectory import Circle
    >>> trajectory_parameter(Circle(0.2, 0.05))
    '{"name": "circle", "radius": 0.2, "speed": 0.05, "heading": "tangent", "spin": 0.0, "direction": 0.0, \
"clockwise": false, "origin": [0.0, 0.0]}'
    """
    if traj is None:
        return ""
    d = traj.as_dict()
    if d.get("path") is not None:
        d.pop("path")
        if traj.name == "waypoints":
            d = {"name": d.pop("name"), "points": traj.points.tolist(), **d}
        elif traj.name == "recorded":
            d = {"name": d.pop("name"), "t": traj.t.tolist(), "X": traj.X.tolist(), "Y": traj.Y.tolist(),
                 "phi": traj.phi.tolist(), **d}
    return json.dumps(d, allow_nan=False)


_TRAJECTORY_EXAMPLE = '{"name": "circle", "radius": 0.2, "speed": 0.05}'


def parse_trajectory_parameter(text, resources=None):
    """The trajectory of the Supervisor FMU's ``trajectory`` parameter, or None for ``""`` (constant torques).

    Parameters
    ----------
    text : str
        JSON of a trajectory's ``as_dict()`` (:func:`trajectory_parameter`), or empty.
    resources : str or Path, optional
        The FMU's resources folder: a relative ``path`` (a CSV file of waypoints or of
        a recording) is looked for there first, then in the working directory.

    Raises
    ------
    ScenarioError
        One line naming the problem: not JSON, not an object with a ``name``, an
        unknown trajectory, an unknown, missing or invalid parameter, a file that
        cannot be read.
    """
    s = (text or "").strip()
    if not s:
        return None
    short = s if len(s) <= 60 else s[:57] + "..."
    try:
        data = json.loads(s)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"trajectory = {short!r} is not valid JSON ({exc}); expected the JSON object of a "
                            f"trajectory's as_dict(), e.g. {_TRAJECTORY_EXAMPLE}, or \"\" for constant torques") \
            from None
    if not isinstance(data, dict) or not isinstance(data.get("name"), str):
        raise ScenarioError(f"trajectory = {short!r} is not a JSON object with a \"name\"; expected the JSON "
                            f"object of a trajectory's as_dict(), e.g. {_TRAJECTORY_EXAMPLE}")
    path = data.get("path")
    if isinstance(path, str) and resources is not None and not Path(path).is_absolute() \
            and (Path(resources) / path).is_file():
        data["path"] = str(Path(resources) / path)
    params = {k: v for k, v in data.items() if k != "name"}
    return make_trajectory(data["name"], **params)


class ReferenceSampler:
    """The reference of a trajectory at communication points, with the arithmetic of ``fdi simulate``.

    ``at(t, h)`` returns ``(pos, vel, acc)`` at ``t``.  When ``t = k h`` exactly (a
    master stepping ``t_k = t0 + k h`` from ``t0 = 0``) the samples come from
    ``traj.sample(np.arange(k0, k0 + chunk) * h)``, computed one chunk at a time:
    element for element what :func:`fdi.trajectory.sample_reference` gives the
    engine (``traj.sample(np.arange(N) * h)``), so the controller sees the same
    numbers.  Any other time is sampled on its own.
    """

    def __init__(self, traj, chunk=1000):
        self.traj = traj
        self.chunk = int(chunk)
        self.k0 = None
        self.h = None
        self.block = None

    def at(self, t, h):
        """Reference pose, velocity and acceleration (three arrays of 3) at time ``t`` [s] from the start."""
        k = int(round(t / h)) if h > 0 else -1
        if k < 0 or k * h != t:
            pos, vel, acc = self.traj.sample([t])
            return pos[0], vel[0], acc[0]
        if self.h != h or self.k0 is None or not self.k0 <= k < self.k0 + self.chunk:
            self.k0, self.h = k, h
            self.block = self.traj.sample(np.arange(k, k + self.chunk) * h)
        j = k - self.k0
        return self.block[0][j], self.block[1][j], self.block[2][j]

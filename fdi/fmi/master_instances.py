"""The master's live FMU instances, in whichever process runs the FMUs (:mod:`fdi.fmi.master`).

One interface over FMPy's ``FMU2Slave`` and ``FMU3Slave``: :func:`instance` loads and instantiates a
component's FMU (FMI 3.0: co-simulation without event mode and without early return), and the instance
gives the master the FMI functions of its library by value type (:meth:`_Instance.function`), the
arguments of its ``doStep``, and what a ``doStep`` status means (:meth:`_Instance.stepped`: an FMU
that ends the simulation, a failure, an early return the master declined).
"""

import ctypes
import os
from collections import deque
from pathlib import Path

import fmpy.fmi2 as _fmi2
import fmpy.fmi3 as _fmi3
from fmpy import platform as _PLATFORM
from fmpy import platform_tuple as _PLATFORM3
from fmpy import sharedLibraryExtension as _LIBEXT
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from .log import logging_callbacks, release_callbacks
from .master_result import _FATAL, _LOG_KEEP, _STATUS, CosimError, _code, _Failed, _one_line

__all__ = ["instance"]

#: FMI 3 FMUs whose Python code raised (pythonfmu): never freed, so their log callbacks must outlive them
_UNFREED = []


def _pythonfmu_finalize(dll):
    """Reset a pythonfmu library's static interpreter state while its destructors can still run in order.

    pythonfmu 0.7's wrapper keeps a static ``std::shared_ptr<PyState>`` whose destructor is registered
    with ``__cxa_atexit`` and also clears it from an ``__attribute__((destructor))``.  At process exit
    the first runs from the exit handlers and the second later from ``_dl_fini``: it assigns to the
    already destroyed pointer and decrements a count in freed heap memory (glibc: "corrupted
    double-linked list" at exit).  Clearing it here, through the library's exported
    ``finalizePythonInterpreter``, leaves both exit-time passes nothing to do; the next instance just
    makes a new one.  A no-op for other FMUs."""
    fn = getattr(dll, "finalizePythonInterpreter", None) if dll is not None else None
    if fn is not None:
        fn.restype = None
        fn.argtypes = []
        fn()


def _is_pythonfmu(dll):
    try:
        getattr(dll, "finalizePythonInterpreter")
    except AttributeError:
        return False
    return True


class _Instance:
    """A live FMU instance with its log: what the FMI 2 and FMI 3 wrappers share."""

    version = None
    #: value reference arguments: (c, vr, n, values) in FMI 2, (c, vr, n, values, n) in FMI 3
    _SIZES = False

    def __init__(self, unit, start_time, stop_time, logging_on=False, progress=None, index=0):
        self.unit = unit
        self.name = unit.name
        self.file = Path(unit.path).name
        # (status, text), filled by the FMU through the callbacks; bounded, so that an FMU that logs without end
        # cannot fill the memory
        self._messages = deque(maxlen=_LOG_KEEP)
        self.failed = False  # a call returned ERROR or FATAL
        self.dead = False  # a pythonfmu call raised: the wrapper already released the instance's Python objects
        self.initialized = False
        self.instantiated = False
        self.step_time = 0.0
        self.index = index
        self.start_time, self.stop_time = start_time, stop_time
        self.ended_at = None  # the time an FMU that ended the simulation reached
        self._prog = progress if progress is not None else memoryview(bytearray(16)).cast("q")
        self.fmu = None
        self.pythonfmu = False
        self._keep = None
        self._prog[0] = _code(-1, index, "loading the binary")
        cwd = os.getcwd()
        try:
            self.fmu = self._load(unit)
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for missing or broken libraries
            platform = _PLATFORM if self.version == "2.0" else _PLATFORM3
            lib = f"binaries/{platform}/{unit.model_identifier}{_LIBEXT}"
            why = str(exc).replace(str(Path(unit.unzipdir)) + os.sep, "")
            why = why.replace(f"Failed to load shared library {lib}. ", "").replace(f"{lib}: ", "")
            raise CosimError(f"component {self.name!r} ({self.file}): cannot load its binary {lib}: {_one_line(why)}",
                             self.name) from None
        finally:
            if os.getcwd() != cwd:  # FMPy changes into the library's folder and does not come back on failure
                os.chdir(cwd)
        self.pythonfmu = _is_pythonfmu(self.fmu.dll)
        self._instantiate(logging_on)
        self.instantiated = True

    def fmi_name(self, name):
        """``fmi2<name>`` or ``fmi3<name>``: the FMI function of this instance's version."""
        return f"fmi{self.version[0]}{name}"

    @property
    def log(self):
        """The FMU's messages, ``"[STATUS] text"``, the last few hundred."""
        return [f"[{_STATUS[st] if 0 <= st < len(_STATUS) else st}] {text}" for st, text in self._messages]

    def status_failed(self, status):
        """Record that a call returned ``status`` (ERROR or worse)."""
        self.failed = True
        if status == _FATAL and self.pythonfmu:
            # pythonfmu 0.7 turns a Python exception in any callback into FATAL after releasing the slave's
            # class, instance and log queue (handle_py_exception -> cleanPyObject); fmi2FreeInstance would
            # release them a second time (~PySlaveInstance -> cleanPyObject) and crash the interpreter at its
            # next garbage collection.  So this instance is never called again, not even freed.
            self.dead = True

    def call(self, what, fn, t, k=-1):
        self._prog[0] = _code(k, self.index, what)
        try:
            return fn()
        except FMICallException as exc:
            self.status_failed(exc.status)
            label = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else exc.status
            raise self.error(f"{exc.function} failed with status {label}", t) from None
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exception("Failed to instantiate model")
            self.failed = True
            raise self.error(f"{what} failed: {exc}", t) from None

    def interrupted(self):
        """Whether the last failure is a Ctrl-C that a pythonfmu FMU turned into FATAL (in-process runs)."""
        return self.dead and any("KeyboardInterrupt" in text for _, text in list(self._messages)[-3:])

    def error(self, problem, t):
        log = "\n    ".join(self.log[-20:]) or "(the FMU logged nothing)"
        return CosimError(f"component {self.name!r} ({self.file}): {problem} at t = {t:.6g} s; "
                          f"FMU log:\n    {log}", self.name, self.log)

    def end(self, st):
        """The FMU asked to end the simulation (its doStep returned ``st``): True, unless its last log message is
        an ERROR or FATAL one -- then its request is the failure it logged (pythonfmu answers fmi2Terminated
        true after every step its ``do_step`` refused, the project's FMUs refuse a step that way, with an error
        message) and this raises :class:`~fdi.fmi.master_result._Failed`."""
        if self._messages and self._messages[-1][0] >= 3:
            name = self.fmi_name("DoStep")
            raise _Failed(self, name, st, None if st > 1 else
                          f"{name} ended the simulation (terminateSimulation) after the FMU logged an error")
        return True

    def set_parameters(self, typed, t0):
        """Set ``(FMI type, value reference, value)`` triples (from :meth:`fdi.fmi.master_units._Unit.typed`)."""
        for fmi, vr, value in typed:
            setter = getattr(self.fmu, "set" + fmi)
            self.call(self.fmi_name("Set" + fmi), lambda: setter([vr], [value]), t0)

    def enter_initialization(self):
        self.call(self.fmi_name("EnterInitializationMode"), self._enter, self.start_time)
        self.initialized = True

    def exit_initialization(self):
        self.call(self.fmi_name("ExitInitializationMode"), self.fmu.exitInitializationMode, self.start_time)

    def function(self, direction, fmi):
        """``(ctypes function, its name, pointer type of its values)`` of ``fmi<v><direction><fmi>``
        (``direction``: ``"Get"`` or ``"Set"``), the function FMPy prepared with its argtypes."""
        name = self.fmi_name(direction + fmi)
        mod = _fmi2 if self.version == "2.0" else _fmi3
        return getattr(self.fmu.dll, name), name, ctypes.POINTER(getattr(mod, self.fmi_name(fmi)))

    def value_args(self, c, vr, n, ptr):
        """The arguments of a get or set call on ``n`` scalars."""
        return (c, vr, n, ptr, n) if self._SIZES else (c, vr, n, ptr)

    def free(self, k=-1):
        """Terminate (if initialised and healthy) and free the instance; never raises.

        The shared library stays loaded (FMPy's ``freeInstance`` would also unload it): pythonfmu
        libraries cannot be unloaded anyway (their GNU unique symbols make them ``NODELETE``), and
        loading the same library again later just finds it loaded.  A pythonfmu library's static state
        is reset here (:func:`_pythonfmu_finalize`), and an instance whose Python code raised is left
        alone (:meth:`status_failed`).
        """
        if self.instantiated:
            c = ctypes.c_void_p(self.fmu.component)
            if self.initialized and not self.failed:
                self._prog[0] = _code(k, self.index, self.fmi_name("Terminate"))
                try:
                    st = getattr(self.fmu.dll, self.fmi_name("Terminate"))(c)
                except Exception:  # noqa: BLE001 - cleanup must go on
                    st = 3
                if st > 1:
                    self.status_failed(st)
                    self._messages.append((3, f"{self.fmi_name('Terminate')} failed with status "
                                              f"{_STATUS[st] if 0 <= st < len(_STATUS) else st} (the results stand)"))
            if not self.dead:
                self._prog[0] = _code(k, self.index, self.fmi_name("FreeInstance"))
                try:
                    getattr(self.fmu.dll, self.fmi_name("FreeInstance"))(c)
                except Exception:  # noqa: BLE001
                    pass
            else:
                _UNFREED.append(self.fmu)
            self.instantiated = False
        if self.fmu is not None and self.pythonfmu:
            try:
                _pythonfmu_finalize(self.fmu.dll)
            except Exception:  # noqa: BLE001
                pass
        if self._keep is not None:
            release_callbacks(self._keep)


class _Instance2(_Instance):
    """An FMI 2.0 co-simulation instance (FMPy's ``FMU2Slave``)."""

    version = "2.0"

    def _load(self, unit):
        return FMU2Slave(guid=unit.guid, unzipDirectory=unit.unzipdir, modelIdentifier=unit.model_identifier,
                         instanceName=unit.name)

    def _instantiate(self, logging_on):
        # FMPy's logger proxy forwards every FMU's messages to one global logger: a process-lifetime one
        # that dispatches on the callbacks' componentEnvironment (fdi.fmi.log.logging_callbacks), so each
        # instance's messages reach its own log and no freed logger is ever called
        cb = self._keep = logging_callbacks(self._messages)
        self.call("fmi2Instantiate", lambda: self.fmu.instantiate(callbacks=cb, loggingOn=logging_on),
                  self.start_time)
        self.instantiated = True
        self.call("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=self.start_time,
                                                                           stopTime=self.stop_time), self.start_time)

    def _enter(self):
        self.fmu.enterInitializationMode()

    def step_args(self):
        """``(arguments after (c, t, h) of doStep, None)``: FMI 2 has no output flags."""
        return (_fmi2.fmi2True,), None

    def stepped(self, st, t, h, k):
        """After ``fmi2DoStep(t, h)`` returned ``st`` > OK/WARNING in macro step ``k``: True if the FMU ended the
        simulation (``fmi2Discard`` and ``fmi2GetBooleanStatus(fmi2Terminated)``; :attr:`ended_at` its last
        successful time; see :meth:`end`); else raises :class:`~fdi.fmi.master_result._Failed`."""
        c = ctypes.c_void_p(self.fmu.component)
        if st == _fmi2.fmi2Discard:
            done = _fmi2.fmi2Boolean(0)
            self._prog[0] = _code(k, self.index, "fmi2GetBooleanStatus")
            if self.fmu.dll.fmi2GetBooleanStatus(c, _fmi2.fmi2Terminated, ctypes.byref(done)) <= 1 and done.value:
                when = _fmi2.fmi2Real(t + h)
                self._prog[0] = _code(k, self.index, "fmi2GetRealStatus")
                if self.fmu.dll.fmi2GetRealStatus(c, _fmi2.fmi2LastSuccessfulTime, ctypes.byref(when)) > 1:
                    when.value = t + h
                self.ended_at = when.value
                return self.end(st)
        raise _Failed(self, "fmi2DoStep", st)


class _Instance3(_Instance):
    """An FMI 3.0 co-simulation instance (FMPy's ``FMU3Slave``), without event mode and early return."""

    version = "3.0"
    _SIZES = True

    def _load(self, unit):
        return FMU3Slave(guid=unit.guid, unzipDirectory=unit.unzipdir, modelIdentifier=unit.model_identifier,
                         instanceName=unit.name)

    def _instantiate(self, logging_on):
        messages = self._messages

        def log(env, status, category, message):  # FMI 3 messages are not variadic: no proxy, one per instance
            messages.append((int(status), message.decode("utf-8", "replace") if message else ""))

        self.call("fmi3InstantiateCoSimulation",
                  lambda: self.fmu.instantiate(loggingOn=logging_on, eventModeUsed=False, earlyReturnAllowed=False,
                                               logMessage=log), self.start_time)
        self._flags = (_fmi3.fmi3Boolean(), _fmi3.fmi3Boolean(), _fmi3.fmi3Boolean(), _fmi3.fmi3Float64())

    def _enter(self):
        self.fmu.enterInitializationMode(startTime=self.start_time, stopTime=self.stop_time)

    def step_args(self):
        """``(arguments after (c, t, h) of fmi3DoStep, (terminateSimulation, earlyReturn))``: the flags to
        look at after each step (the outputs are the same objects every step)."""
        ev, term, early, last = self._flags
        return ((True, ctypes.byref(ev), ctypes.byref(term), ctypes.byref(early), ctypes.byref(last)),
                (term, early))

    def stepped(self, st, t, h, k):
        """After ``fmi3DoStep(t, h)`` returned ``st`` or set ``terminateSimulation`` or ``earlyReturn``: True if
        the FMU ended the simulation (:attr:`ended_at` its last successful time); else raises
        :class:`~fdi.fmi.master_result._Failed` (also for an early return, which the master declined)."""
        _, term, early, last = self._flags
        if st <= _fmi3.fmi3Discard and term.value:
            self.ended_at = last.value
            return self.end(st)
        if st > _fmi3.fmi3Warning:
            raise _Failed(self, "fmi3DoStep", st)
        if early.value:
            raise _Failed(self, "fmi3DoStep", st, early_return(last.value))
        return False


def early_return(last):
    """The problem of an FMI 3 FMU that returned early from ``fmi3DoStep`` at ``last`` seconds."""
    return (f"fmi3DoStep returned early (earlyReturn, last successful time {last:.6g} s) though it was instantiated "
            "with earlyReturnAllowed = false")


def instance(unit, start_time, stop_time, logging_on=False, progress=None, index=0):
    """A live instance of ``unit`` (a :class:`~fdi.fmi.master_units._UnitSpec`) of its FMI version, instantiated
    (FMI 2: and its experiment set up)."""
    cls = _Instance3 if unit.fmi_version == "3.0" else _Instance2
    return cls(unit, start_time, stop_time, logging_on, progress, index)

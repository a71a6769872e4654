"""A fixed-step FMI 2.0 co-simulation master for SSP systems, built on FMPy's ``FMU2Slave``.

The master knows FMI and SSP, and nothing about fault diagnosis:

* it reads the system with :func:`fdi.fmi.ssp.read_ssd` (an ``.ssd``, its folder or
  a ``.ssp`` archive), checks and extracts every FMU once, looks value references up
  by name, and checks every connector, connection and bound parameter value against
  the FMUs' model descriptions (existence, type, causality) before anything runs;
* :meth:`CoSimulation.run` instantiates each FMU, sets the parameters (the SSD's
  bindings, then the caller's overrides), initialises, and steps every FMU at a
  fixed communication step ``h``; time is ``t_k = t0 + k h``, never accumulated;
* it records chosen output variables into a NumPy structured array (``time``
  first) and terminates and frees every instance in ``finally``, even on error.

Isolation (default)
-------------------
The FMUs run in an *FMU host process* (:mod:`fdi.fmi.host`), one per thread of the
caller, started at the first run and reused: an FMU that crashes (a segfault, heap
corruption, ``os._exit``), hangs (a call that does not return within ``timeout``
seconds is stopped by killing the host's process group) or is interrupted (Ctrl-C
reaches only the caller: the host is in a session of its own and is killed) takes
only the host down; the caller gets a :class:`CosimError` naming the component, the
FMI call, the macro step and the time, or its ``KeyboardInterrupt``, and the next
run starts a new host.  ``isolate=False`` runs the FMUs in the caller's process
(no time-out then).  docs/cosim.md, "Robustness", explains the pythonfmu defects
this works around.

Step orders
-----------
``"gauss-seidel"`` (default)
    FMUs are stepped one after the other along a sequence; after each
    ``do_step`` its outputs are passed on at once, so later FMUs in the
    sequence see values of the same macro step.  The default sequence is the
    order of the components in the SSD.  With the step convention "memoryless
    blocks compute their outputs at ``t`` inside ``do_step(t, h)``; a stateful
    block outputs its state at ``t + h``", listing the components along the
    signal flow and the stateful one last makes every block see the values of
    the same sample (the robot system of :mod:`fdi.fmi.ssp` does this:
    SensorNoise -> Diagnoser -> Supervisor -> FaultInjection -> RobotPlant).
``"jacobi"``
    every FMU steps from the outputs of the previous macro step (all inputs set,
    then all ``do_step``, then all outputs read).  Order-independent and
    parallelisable, it is what ``fmpy.ssp.simulate_ssp`` and libcosim do; each
    link of a chain of memoryless blocks adds one communication step of delay.
a list of component names
    Gauss-Seidel along that sequence.

Recording: row 0 holds the outputs after initialisation (time ``t0``), row
``k + 1`` the outputs after macro step ``k`` (time ``t_{k+1}``), as FMI defines
an output after ``do_step(t_k, h)``.  Under the project's convention a
memoryless FMU's output in row ``k + 1`` is the value it computed from its
inputs at ``t_k`` (:func:`fdi.studies.cosim.cosim_scenario` realigns the traces to
samples for the robot).  Every Real output the master reads is checked to be
finite after each FMU's step, before it is passed on: the first non-finite one
stops the run with the component, variable and time that produced it.

Examples
--------
>>> with CoSimulation("ssp/", fmus="fmus/") as cs:                      # doctest: +SKIP
...     res = cs.run(3.0, parameters={"FaultInjection.fault_time1": 2.0})
>>> res.data["Diagnoser.fault1"][-1]                                       # doctest: +SKIP
True
"""

import atexit
import ctypes
import math
import mmap
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time as _time
import warnings
import zipfile
import zlib
from collections import deque
from dataclasses import dataclass, field
from math import isclose
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
from fmpy import platform as _PLATFORM
from fmpy import read_model_description
from fmpy import sharedLibraryExtension as _LIBEXT
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Integer, fmi2Real, fmi2True, fmi2ValueReference

from ..exceptions import FDIError
from . import steploop
from .log import logging_callbacks, release_callbacks
from .ssp import SystemStructure, read_ssd

__all__ = ["CosimError", "CoSimulation", "CosimResult", "ORDERS", "LOOPS", "DEFAULT_TIMEOUT", "default_timeout",
           "fmu_archive_problems", "shutdown_hosts"]

ORDERS = ("gauss-seidel", "jacobi")
#: Where the macro steps run (``CoSimulation.run(loop=...)``).
LOOPS = ("auto", "compiled", "python")
#: Seconds one FMU call may take before the run is stopped (isolated runs).
DEFAULT_TIMEOUT = 60.0
_TYPES = {"Real": "r", "Integer": "i", "Enumeration": "i", "Boolean": "b"}
_STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_FATAL = 4
_LOG_KEEP = 200
_INT32 = (-2 ** 31, 2 ** 31 - 1)

#: FMU calls by number, for the progress word a host shares with the caller
_CALLS = ("(no FMU call)", "loading the binary", "fmi2Instantiate", "fmi2SetupExperiment", "fmi2SetReal",
          "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2EnterInitializationMode",
          "fmi2ExitInitializationMode", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2DoStep",
          "fmi2Terminate", "fmi2FreeInstance")
_CALL_ID = {n: i for i, n in enumerate(_CALLS)}


def _code(k, ci, call):
    """The progress word: macro step ``k`` (-1: set-up and initialisation), component index, call."""
    return ((k + 2) << 24) | (ci << 8) | _CALL_ID[call]


def _decode(code):
    return (code >> 24) - 2, (code >> 8) & 0xFFFF, code & 0xFF


class CosimError(FDIError, RuntimeError):
    """A co-simulation cannot be set up or an FMU call failed.

    Attributes
    ----------
    component : str or None
        The component concerned.
    log : list of str
        The FMU's log messages (for a failing call).
    logs : dict
        Every component's log messages, for a run that failed (``{}`` otherwise).
    """

    def __init__(self, message, component=None, log=()):
        super().__init__(message)
        self.component = component
        self.log = list(log)
        self.logs = {}

    def state(self):
        """What it takes to raise it again in another process."""
        return {"message": str(self), "component": self.component, "log": self.log, "logs": self.logs}

    @classmethod
    def from_state(cls, st):
        exc = cls(st["message"], st.get("component"), st.get("log", ()))
        exc.logs = dict(st.get("logs") or {})
        return exc


@dataclass
class CosimResult:
    """The record of one co-simulation run.

    Attributes
    ----------
    data : numpy.ndarray
        Structured array, ``time`` first, then one field per recorded variable
        (``"Component.variable"``); ``N + 1`` rows, ``t0 .. t0 + N h``.
    order : str or list
    step : float
    wall_time : float
        Seconds spent in the stepping loop (instantiation and initialisation excluded).
    step_times : dict
        Seconds spent inside each component's ``fmi2DoStep`` in the loop (the compiled loop
        times one macro step in :data:`fdi.fmi.steploop.TIME_EVERY` and scales the sums).
    init_time : float
        Seconds to instantiate, parameterise and initialise the FMUs.
    logs : dict
        Each component's FMU log messages.
    loop : str
        ``"compiled"``: the macro steps ran in the compiled loop (:mod:`fdi.fmi.steploop`); ``"python"``: in
        the master's Python loop (no C compiler, or ``FDI_STEP_LOOP=python``).  Both make the same calls.
    """

    data: np.ndarray
    order: object
    step: float
    wall_time: float
    step_times: dict
    init_time: float = 0.0
    logs: dict = field(default_factory=dict)
    loop: str = "python"

    @property
    def steps(self):
        return len(self.data) - 1

    @property
    def overhead(self):
        """Wall time of the loop divided by the summed ``do_step`` time of the FMUs."""
        s = sum(self.step_times.values())
        return self.wall_time / s if s > 0 else float("nan")

    def __getitem__(self, name):
        return self.data[name]


# ---------------------------------------------------------------------------------------------------------
# FMU files

_DRIVE = re.compile(r"^[A-Za-z]:")


def fmu_archive_problems(path):
    """What is wrong with an FMU file as a ZIP archive, one line each (``[]``: nothing).

    Checks that it is a readable ZIP archive whose members all inflate and pass their CRC
    check, that every member path is relative, uses forward slashes and stays inside the
    archive (no ``..``), that nothing is encrypted, and that there is a
    ``modelDescription.xml``.  FMPy's own extraction refuses some of these with a bare
    ``Exception("Illegal path ...")`` after creating its temporary folder, and lets others
    through (``..``) to ``zipfile``, which rewrites them.
    """
    p = Path(path)
    if p.is_dir():
        return ["it is a folder; expected an FMU file (a ZIP archive)"]
    try:
        if not zipfile.is_zipfile(p):
            return ["it is not an FMU: it is not a ZIP archive"]
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
            out = []
            for info in infos:
                n = info.filename
                if n.startswith("/") or _DRIVE.match(n):
                    out.append(f"member {n!r} has an absolute path; the members of an FMU must be relative")
                elif "\\" in n:
                    out.append(f"member {n!r} has a backslash; FMU member paths use forward slashes")
                elif ".." in n.split("/"):
                    out.append(f"member {n!r} leaves the archive's folder ('..'); the members of an FMU must "
                               "stay inside it")
                elif info.flag_bits & 0x1:
                    out.append(f"member {n!r} is encrypted")
            if out:
                return out
            if "modelDescription.xml" not in {i.filename for i in infos}:
                return ["it has no modelDescription.xml at its top level; it is not an FMU"]
            for info in infos:
                try:
                    with zf.open(info) as f:
                        while f.read(1 << 20):
                            pass
                except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError) as exc:
                    return [f"member {info.filename!r} is corrupt: {_one_line(exc)}"]
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError, EOFError, ValueError,
            zlib.error, OSError) as exc:
        return [f"it is not a readable ZIP archive: {_one_line(exc)}"]
    return []


def _one_line(text):
    return " ".join(str(text).split())


def _extract(path, where):
    """Extract an (already checked) FMU into a fresh temporary folder; nothing is left behind on failure."""
    tmp = Path(tempfile.mkdtemp(prefix="fdi-fmu-"))
    try:
        with zipfile.ZipFile(path) as zf:
            need = sum(i.file_size for i in zf.infolist())
            free = shutil.disk_usage(tmp).free
            if need > free:
                raise CosimError(f"{where}: it unpacks to {need / 1e6:.0f} MB but only {free / 1e6:.0f} MB are "
                                 f"free in {tmp.parent}")
            zf.extractall(tmp)
    except CosimError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise CosimError(f"{where}: cannot be extracted into {tmp.parent}: "
                         f"{getattr(exc, 'strerror', None) or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return str(tmp)


@dataclass(frozen=True)
class _UnitSpec:
    """What it takes to load one component's FMU in any process: its extracted folder and identity."""

    name: str
    path: str
    unzipdir: str
    guid: str
    model_identifier: str

    @property
    def file(self):
        return Path(self.path).name


class _Unit:
    """One component's FMU: checked and extracted once, its variables by name (through the mapping)."""

    def __init__(self, name, path, mapping=None):
        self.name = name
        self.path = Path(path)
        self.unzipdir = None
        if not self.path.exists():
            raise CosimError(f"component {name!r}: FMU file {self.path} does not exist; expected a built FMU "
                             f"(run `fdi build` or give its folder with --fmus)", name)
        problems = fmu_archive_problems(self.path)
        if problems:
            raise CosimError(f"component {name!r}: FMU file {self.path}: {problems[0]}", name)
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for broken archives
            raise CosimError(f"component {name!r}: cannot read the model description of {self.path}: "
                             f"{_one_line(exc)}", name) from None
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise CosimError(f"component {name!r}: {self.path.name} is FMI {md.fmiVersion} "
                             f"{'without' if md.coSimulation is None else 'with'} co-simulation; expected an FMI 2.0 "
                             "co-simulation FMU", name)
        binary = f"binaries/{_PLATFORM}/{md.coSimulation.modelIdentifier}{_LIBEXT}"
        with zipfile.ZipFile(self.path) as zf:
            names = zf.namelist()
        if binary not in names:
            have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
            raise CosimError(f"component {name!r}: FMU file {self.path} has no binary for this platform ({binary}); "
                             f"it has binaries for {', '.join(have) or 'no platform'}", name)
        self.md = md
        self.mapping = dict(mapping or {})
        self.vars = {v.name: v for v in md.modelVariables}
        self.unzipdir = _extract(self.path, f"component {name!r}: FMU file {self.path}")
        self.spec = _UnitSpec(name, str(self.path), self.unzipdir, md.guid, md.coSimulation.modelIdentifier)

    def fmu_name(self, name):
        return self.mapping.get(name, name)

    def has(self, name):
        return self.fmu_name(name) in self.vars

    def var(self, name, what="variable"):
        n = self.fmu_name(name)
        v = self.vars.get(n)
        if v is None:
            shown = f"{name!r}" + (f" (mapped to {n!r})" if n != name else "")
            ins = [x.name for x in self.md.modelVariables if x.causality == "input"]
            outs = [x.name for x in self.md.modelVariables if x.causality == "output"]
            raise CosimError(f"component {self.name!r} ({self.path.name}): {what} {shown} does not exist in the FMU; "
                             f"its inputs are {', '.join(ins) or '(none)'} and its outputs "
                             f"{', '.join(outs) or '(none)'}", self.name)
        return v

    def typed(self, name, value, given=None, where=None):
        """``(kind, value reference, value)`` to set parameter ``name`` to ``value``, checked against the FMU's
        variable (``given``: the type a parameter file declares); raises CosimError naming what is wrong."""
        head = f"{where}: " if where else ""
        try:
            v = self.var(name, "parameter")
        except CosimError as exc:
            raise CosimError(head + str(exc), self.name) from None
        if v.variability == "constant" or v.causality not in ("parameter", "input"):
            raise CosimError(f"{head}component {self.name!r}: {v.name!r} has causality {v.causality!r} and "
                             f"variability {v.variability!r}; only parameters and inputs can be set", self.name)
        accepts = {"Real": ("Real", "Integer"), "Integer": ("Integer",), "Enumeration": ("Integer",),
                   "Boolean": ("Boolean",), "String": ("String",)}.get(v.type, ())
        what = "" if given is None else f"{given} "
        bad = CosimError(f"{head}component {self.name!r}: parameter {name!r} is a {v.type}; got {what}{value!r}",
                         self.name)
        if given is not None and given not in accepts:
            raise bad
        vr = v.valueReference
        flag = isinstance(value, (bool, np.bool_))
        try:
            if v.type == "Real":
                if flag or isinstance(value, (str, bytes)):
                    raise TypeError
                val = float(value)
                if not math.isfinite(val):
                    raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a Real; got "
                                     f"{what}{value!r}, expected a finite number", self.name)
                return "r", vr, val
            if v.type in ("Integer", "Enumeration"):
                if flag or isinstance(value, (str, bytes)) or int(value) != value:
                    raise TypeError
                val = int(value)
                if not _INT32[0] <= val <= _INT32[1]:
                    raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a 32-bit Integer; got "
                                     f"{value!r}, outside [{_INT32[0]}, {_INT32[1]}]", self.name)
                return "i", vr, val
            if v.type == "Boolean":
                if not flag and (isinstance(value, (str, bytes, float)) or value not in (0, 1)):
                    raise TypeError
                return "b", vr, bool(value)
            if v.type == "String":
                val = value if isinstance(value, str) else str(value)
                if "\x00" in val:
                    raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a String with a NUL "
                                     "character, which FMI strings cannot hold", self.name)
                val.encode("utf-8")
                return "s", vr, val
        except (TypeError, ValueError, OverflowError):
            raise bad from None
        raise bad

    def close(self):
        if self.unzipdir is not None:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None


#: FMI 2.0 causalities an SSD connector kind stands for.
_KIND_CAUSALITY = {"input": ("input",), "output": ("output",), "parameter": ("parameter",),
                   "calculatedParameter": ("calculatedParameter",), "inout": ("input", "output")}


def _kind_ok(kind, causality):
    return causality in _KIND_CAUSALITY[kind]


# ---------------------------------------------------------------------------------------------------------
# instances (in whichever process runs the FMUs)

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
    """A live FMU2Slave with its log and the per-step transfer plan."""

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
        self._prog = progress if progress is not None else memoryview(bytearray(16)).cast("q")
        self.fmu = None
        self.pythonfmu = False
        # FMPy's logger proxy forwards every FMU's messages to one global logger: a process-lifetime one
        # that dispatches on the callbacks' componentEnvironment (fdi.fmi.log.logging_callbacks), so each
        # instance's messages reach its own log and no freed logger is ever called
        cb = logging_callbacks(self._messages)
        self._keep = cb
        self._prog[0] = _code(-1, index, "loading the binary")
        cwd = os.getcwd()
        try:
            self.fmu = FMU2Slave(guid=unit.guid, unzipDirectory=unit.unzipdir,
                                 modelIdentifier=unit.model_identifier, instanceName=unit.name)
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for missing or broken libraries
            release_callbacks(cb)
            lib = f"binaries/{_PLATFORM}/{unit.model_identifier}{_LIBEXT}"
            why = str(exc).replace(str(Path(unit.unzipdir)) + os.sep, "")
            why = why.replace(f"Failed to load shared library {lib}. ", "").replace(f"{lib}: ", "")
            raise CosimError(f"component {self.name!r} ({self.file}): cannot load its binary {lib}: {_one_line(why)}",
                             self.name) from None
        finally:
            if os.getcwd() != cwd:  # FMPy changes into the library's folder and does not come back on failure
                os.chdir(cwd)
        self.pythonfmu = _is_pythonfmu(self.fmu.dll)
        self.call("fmi2Instantiate", lambda: self.fmu.instantiate(callbacks=cb, loggingOn=logging_on), start_time)
        self.instantiated = True
        self.call("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time),
                  start_time)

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

    def free(self, k=-1):
        """Terminate (if initialised and healthy) and free the instance; never raises.

        The shared library stays loaded (FMPy's ``freeInstance`` would also unload it): pythonfmu
        libraries cannot be unloaded anyway (their GNU unique symbols make them ``NODELETE``), and
        loading the same library again later just finds it loaded.  A pythonfmu library's static state
        is reset here (:func:`_pythonfmu_finalize`), and an instance whose Python code raised is left
        alone (:meth:`status_failed`).
        """
        if self.instantiated:
            if self.initialized and not self.failed:
                self._prog[0] = _code(k, self.index, "fmi2Terminate")
                try:
                    st = self.fmu.dll.fmi2Terminate(ctypes.c_void_p(self.fmu.component))
                except Exception:  # noqa: BLE001 - cleanup must go on
                    st = 3
                if st > 1:
                    self.status_failed(st)
                    self._messages.append((3, f"fmi2Terminate failed with status "
                                              f"{_STATUS[st] if 0 <= st < len(_STATUS) else st} (the results stand)"))
            if not self.dead:
                self._prog[0] = _code(k, self.index, "fmi2FreeInstance")
                try:
                    self.fmu.fmi2FreeInstance(self.fmu.component)
                except Exception:  # noqa: BLE001
                    pass
            self.instantiated = False
        if self.fmu is not None and self.pythonfmu:
            try:
                _pythonfmu_finalize(self.fmu.dll)
            except Exception:  # noqa: BLE001
                pass
        release_callbacks(self._keep)


class _Failed(Exception):
    """An FMI call in the loop returned error or fatal."""

    def __init__(self, inst, function, status=3):
        super().__init__(function)
        self.inst, self.function = inst, function
        self.status = status
        self.label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)


class _NonFinite(Exception):
    """A Real output the master read is NaN or infinite."""

    def __init__(self, inst, comp):
        super().__init__(comp)
        self.inst, self.comp = inst, comp


def _apply_parameters(inst, typed, t0):
    fmu = inst.fmu
    for kind, vr, value in typed:
        if kind == "r":
            inst.call("fmi2SetReal", lambda: fmu.setReal([vr], [value]), t0)
        elif kind == "i":
            inst.call("fmi2SetInteger", lambda: fmu.setInteger([vr], [value]), t0)
        elif kind == "b":
            inst.call("fmi2SetBoolean", lambda: fmu.setBoolean([vr], [value]), t0)
        else:
            inst.call("fmi2SetString", lambda: fmu.setString([vr], [value]), t0)


def _execute(job, progress=None, sigint=True):
    """Run one job built by :meth:`CoSimulation.run` in this process: instantiate, parameterise, initialise,
    step, and terminate and free every instance.  Returns the raw record; raises CosimError, or
    KeyboardInterrupt for a Ctrl-C that a pythonfmu FMU swallowed (``sigint``: watch for them; a host,
    which never gets one, passes False, so that an FMU's own ``raise KeyboardInterrupt`` is its failure)."""
    prog = progress if progress is not None else memoryview(bytearray(16)).cast("q")
    got = _watch_sigint() if sigint else None
    t0, h, N = job["t0"], job["h"], job["N"]
    seq = [u.name for u in job["units"]]
    insts = {}
    t_start = _time.perf_counter()
    try:
        for ci, u in enumerate(job["units"]):
            insts[u.name] = _Instance(u, t0, t0 + N * h, job["logging_on"], prog, ci)
            _apply_parameters(insts[u.name], job["params"][u.name], t0)
        for name in seq:
            inst = insts[name]
            inst.call("fmi2EnterInitializationMode", inst.fmu.enterInitializationMode, t0)
            inst.initialized = True
        data, wall, loop = CoSimulation._loop(None, insts, job["plan"], seq, t0, h, N, job["jacobi"], prog=prog,
                                              check_finite=job["check_finite"], loop=job.get("loop", "auto"))
        init_time = _time.perf_counter() - t_start - wall
    except CosimError as exc:  # every component's log, not only the failing one's
        if got is not None and got.hit and any(i.interrupted() for i in insts.values()):
            raise KeyboardInterrupt from None
        exc.logs = {n: list(i.log) for n, i in insts.items()}
        raise
    finally:
        for inst in insts.values():
            inst.free(N)
        prog[0] = 0
        if got is not None:
            got.restore()
    return {"data": data, "wall": wall, "init_time": init_time, "step_times": {n: insts[n].step_time for n in seq},
            "logs": {n: list(insts[n].log) for n in seq}, "loop": loop}


class _SigintWatch:
    """Notes whether a SIGINT arrived while FMUs ran in this process, passing it on to the handler before."""

    def __init__(self):
        self.hit = False
        self.prev = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, self)

    def __call__(self, signum, frame):
        self.hit = True
        if callable(self.prev):
            self.prev(signum, frame)
        elif self.prev == signal.SIG_DFL:
            signal.default_int_handler(signum, frame)

    def restore(self):
        if signal.getsignal(signal.SIGINT) is self:
            signal.signal(signal.SIGINT, self.prev)


def _watch_sigint():
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        return _SigintWatch()
    except (ValueError, TypeError, OSError):
        return None


# ---------------------------------------------------------------------------------------------------------
# FMU host processes (fdi.fmi.host), one per thread of the caller

_START_TIMEOUT = 120.0
_PROGRESS_BYTES = 64
_HOSTS = {}
_HOSTS_LOCK = threading.Lock()


class _Host:
    """The caller's side of one FMU host process."""

    def __init__(self):
        self.owner = os.getpid()
        self.proc = None
        ours, theirs = socket.socketpair()
        self._progfile = tempfile.TemporaryFile()  # unlinked at once: nothing stays in the temporary folder
        self._progfile.truncate(_PROGRESS_BYTES)
        self._mm = mmap.mmap(self._progfile.fileno(), _PROGRESS_BYTES)
        self.progress = memoryview(self._mm).cast("q")
        # the host imports this very fdi package: its folder first on sys.path, in place of the working directory
        # that -c would put there (and whose ./fdi, if any, would win over this one)
        code = (f"import sys; sys.path[0] = {str(Path(__file__).resolve().parents[2])!r}; "
                "from fdi.fmi.host import main; main()")
        pfd = self._progfile.fileno()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", code, str(theirs.fileno()), str(pfd), str(os.getpid())],
                pass_fds=(theirs.fileno(), pfd), stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            ours.close()
            raise CosimError(f"cannot start the FMU host process ({sys.executable} -m fdi.fmi.host): "
                             f"{exc.strerror or exc}") from None
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        try:
            msg = self._wait(_START_TIMEOUT, None)
        except BaseException:
            self.kill()
            raise
        if msg is None or msg[0] != "ready":
            self.kill()
            raise CosimError(f"the FMU host process did not start: {msg[1] if msg else 'no answer'}")

    def alive(self):
        return self.proc is not None and self.proc.poll() is None and self.owner == os.getpid()

    def _wait(self, limit, timeout, names=None, t0=0.0, h=1.0):
        """The host's next message; None if it died.  ``limit``: seconds for the whole wait (start-up);
        ``timeout``: seconds one FMU call (an unchanged progress word) may take."""
        begin = last_change = _time.monotonic()
        last = None
        while True:
            try:
                if self.conn.poll(0.1):
                    return self.conn.recv()
            except (EOFError, OSError):
                return None
            now = _time.monotonic()
            if self.proc.poll() is not None:
                try:
                    if self.conn.poll(0):
                        return self.conn.recv()
                except (EOFError, OSError):
                    pass
                return None
            code = self.progress[0]
            if code != last:
                last, last_change = code, now
            elif timeout is not None and now - last_change > timeout:
                self.kill()
                raise self.describe(code, names, t0, h, f"did not return within {timeout:g} s", timeout=True)
            if limit is not None and now - begin > limit:
                self.kill()
                raise CosimError(f"the FMU host process did not answer within {limit:g} s")

    def describe(self, code, names, t0, h, what, timeout=False):
        k, ci, call = _decode(code) if code else (-1, 0, 0)
        if not code or names is None or ci >= len(names):
            return CosimError(f"the FMU host process {what} outside any FMU call")
        comp, file = names[ci]
        when = (f"at set-up (t = {t0:.6g} s)" if k < 0 else
                f"after the run (t = {t0 + k * h:.6g} s)" if k >= names.steps else
                f"in macro step {k} (t = {t0 + k * h:.6g} s)")
        if timeout:
            return CosimError(f"component {comp!r} ({file}): {_CALLS[call]} {what} {when}; the FMU host process was "
                              "stopped (raise the limit with timeout= or --timeout)", comp)
        return CosimError(f"component {comp!r} ({file}): the FMU host process {what} during {_CALLS[call]} {when}; "
                          "the FMU's log is lost with it", comp)

    def run(self, job, timeout, names):
        if not self.alive():
            raise CosimError("the FMU host process is gone")
        self.progress[0] = 0
        try:
            try:
                self.conn.send(("run", job))
            except (OSError, EOFError):
                msg = None
            else:
                msg = self._wait(None, timeout, names, job["t0"], job["h"])
        except KeyboardInterrupt:
            self.kill()  # the host runs in a session of its own: a Ctrl-C stops it from here
            raise
        if msg is None:
            code = self.progress[0]
            try:
                rc = self.proc.wait(5)
            except subprocess.TimeoutExpired:
                rc = None
            self.kill()
            rc = self.proc.returncode if rc is None else rc
            how = (f"was killed by {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals()
                   else f"exited with status {rc}")
            raise self.describe(code, names, job["t0"], job["h"], how)
        kind, payload = msg
        if kind == "ok":
            return payload
        if kind == "interrupted":
            raise KeyboardInterrupt
        raise CosimError.from_state(payload)

    def kill(self):
        """Stop the host and everything it started (its process group)."""
        if self.proc is not None and self.owner == os.getpid():
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError, OSError):
                pass
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                pass
        self._close()

    def shutdown(self):
        """Ask the host to quit (it frees nothing more: every run freed its instances), then stop its group."""
        if self.alive():
            try:
                self.conn.send(("quit",))
                self.proc.wait(5)
            except (OSError, EOFError, subprocess.TimeoutExpired):
                pass
        self.kill()

    def _close(self):
        for f in (self.conn.close if hasattr(self, "conn") else None, self._progfile.close):
            if f is not None:
                try:
                    f()
                except (OSError, BufferError):
                    pass


class _Names(list):
    """``(component, FMU file)`` by component index, and the number of macro steps."""

    def __init__(self, items, steps):
        super().__init__(items)
        self.steps = steps


def _host():
    key = (os.getpid(), threading.get_ident())
    with _HOSTS_LOCK:
        host = _HOSTS.get(key)
        if host is not None and not host.alive():
            host.kill()
            host = None
        if host is None:
            host = _HOSTS[key] = _Host()
        return host


def shutdown_hosts():
    """Stop this process's FMU host processes (done at exit; the next run starts a new one)."""
    with _HOSTS_LOCK:
        hosts = [h for (pid, _), h in _HOSTS.items() if pid == os.getpid()]
        for key in [k for k in _HOSTS if k[0] == os.getpid()]:
            del _HOSTS[key]
    for h in hosts:
        h.shutdown()


atexit.register(shutdown_hosts)
# the finiteness check is a dot product with zeros (NaN * 0 and inf * 0 are NaN): its one warning, on the value
# that stops the run, is not news
warnings.filterwarnings("ignore", message="invalid value encountered in dot", category=RuntimeWarning,
                        module=r"fdi\.fmi\.master")


# ---------------------------------------------------------------------------------------------------------
# the master

class CoSimulation:
    """A co-simulation of an SSP system of FMI 2.0 co-simulation FMUs.

    Parameters
    ----------
    system : str, Path or SystemStructure
        An ``.ssd`` file, a folder with ``SystemStructure.ssd``, or a ``.ssp`` archive.
    fmus : str or Path, optional
        Folder to take every component's FMU from (by the file name of its SSD
        ``source``) instead of the location the SSD gives.
    replace : dict, optional
        ``{component: path}``: run these components from other FMU files (e.g. a
        plant from elsewhere).
    mapping : dict, optional
        ``{component: {contract name: FMU variable name}}`` for FMUs whose
        variables are named differently; every other name maps to itself.
    sequence : sequence of str, optional
        Default Gauss-Seidel sequence (default: the SSD's component order).
    isolate : bool
        Run the FMUs in an FMU host process (default; see the module docstring), or
        in this process (``False``: no time-out, and a crashing FMU takes this
        process down).
    timeout : float, optional
        Seconds one FMU call may take in an isolated run before the run is stopped
        with a CosimError; ``0`` or ``math.inf``: no limit; default :func:`default_timeout`
        (:data:`DEFAULT_TIMEOUT`, or the environment variable ``FDI_FMU_TIMEOUT``).

    Raises
    ------
    CosimError, fdi.fmi.ssp.SSPError
        A missing or malformed FMU file, a connector or connection to a variable that
        does not exist, a type or causality mismatch, a bound parameter value that does
        not fit its variable.
    """

    def __init__(self, system, fmus=None, replace=None, mapping=None, sequence=None, isolate=True, timeout=None):
        self._tmp = None
        self.units = {}
        self.isolate = bool(isolate)
        self.timeout = default_timeout() if timeout is None else _check_timeout(timeout)
        try:
            self._setup(system, fmus, replace or {}, mapping or {}, sequence)
        except BaseException:
            self.close()
            raise

    def _setup(self, system, fmus, replace, mapping, sequence):
        s = system if isinstance(system, SystemStructure) else read_ssd(system)
        self.system = s
        unknown = [c for c in list(replace) + list(mapping) if c not in s.components]
        if unknown:
            raise CosimError(f"replace/mapping name component {unknown[0]!r}, which is not in system {s.system!r}; "
                             f"expected one of {', '.join(s.components)}", unknown[0])
        if s.archive is not None and not (fmus and all(c in replace for c in s.components)):
            self._tmp = Path(tempfile.mkdtemp(prefix="fdi-ssp-"))
            try:
                with zipfile.ZipFile(s.archive) as zf:
                    zf.extractall(self._tmp)
            except (OSError, zipfile.BadZipFile, EOFError) as exc:
                raise CosimError(f"{Path(s.archive).name}: cannot be extracted into {self._tmp.parent}: "
                                 f"{getattr(exc, 'strerror', None) or exc}") from None
        for name, comp in s.components.items():
            if name in replace:
                path = Path(replace[name])
            elif fmus is not None:
                path = Path(fmus) / Path(comp.source).name
            elif s.archive is not None:
                path = self._tmp / comp.source
            else:
                path = Path(s.source_path(name))
            self.units[name] = _Unit(name, path, mapping.get(name))
        for name, comp in s.components.items():
            u = self.units[name]
            for con in comp.connectors:
                v = u.var(con.name, "SSD connector")
                if not _kind_ok(con.kind, v.causality):
                    raise CosimError(f"component {name!r} ({u.path.name}): SSD connector {con.name!r} is of kind "
                                     f"{con.kind!r} but FMU variable {v.name!r} has causality {v.causality!r}; "
                                     "they must match", name)
                if con.type is not None and _TYPES.get(con.type, con.type) != _TYPES.get(v.type, v.type):
                    raise CosimError(f"component {name!r} ({u.path.name}): SSD connector {con.name!r} is a "
                                     f"{con.type} but FMU variable {v.name!r} is a {v.type}; types must match", name)
            # every bound value is checked now, also those a run's parameters will override
            where_ssd = Path(s.location).name if s.location is not None else f"system {s.system!r}"
            for source, ps in comp.bindings:
                where = f"{where_ssd} -> {source}" if source else f"{where_ssd} (inline parameter binding)"
                for pname, (ptype, value) in ps.values.items():
                    u.typed(pname, value, ptype, where)
        for c in s.connections:
            a = self.units[c.start_element].var(c.start_connector, f"connection {c}: start variable")
            b = self.units[c.end_element].var(c.end_connector, f"connection {c}: end variable")
            if a.causality != "output":
                raise CosimError(f"connection {c}: {c.start_element}.{c.start_connector} has causality "
                                 f"{a.causality!r}; a connection must start at an output", c.start_element)
            if b.causality != "input":
                raise CosimError(f"connection {c}: {c.end_element}.{c.end_connector} has causality "
                                 f"{b.causality!r}; a connection must end at an input", c.end_element)
            if a.type not in _TYPES or b.type not in _TYPES:
                raise CosimError(f"connection {c}: {a.type} to {b.type} is not supported; expected Real, Integer "
                                 "or Boolean", c.start_element)
            if _TYPES[a.type] != _TYPES[b.type]:
                raise CosimError(f"connection {c}: type mismatch, {c.start_element}.{c.start_connector} is a {a.type} "
                                 f"but {c.end_element}.{c.end_connector} is a {b.type}", c.end_element)
        if sequence is None:
            sequence = tuple(s.components)
        self.sequence = self._check_sequence(sequence)

    # -------------------------------------------------------------------------------------------------
    def _check_sequence(self, seq):
        seq = tuple(seq)
        if sorted(seq) != sorted(self.system.components):
            raise CosimError(f"step sequence {list(seq)} must name every component exactly once: "
                             f"{', '.join(self.system.components)}")
        return seq

    def has_variable(self, component, name):
        """Whether ``component``'s FMU has variable ``name`` (a contract name, through the mapping)."""
        return self.units[component].has(name)

    def outputs(self):
        """Names ``"Component.variable"`` of every output connector in the SSD, in document order."""
        return [f"{c.name}.{con.name}" for c in self.system.components.values() for con in c.connectors
                if con.kind == "output"]

    def parameters(self):
        """The SSD's bound parameter values: ``{"Component.name": value}``."""
        return {f"{c.name}.{n}": v for c in self.system.components.values() for n, (_, v) in c.parameters.items()}

    def close(self):
        """Remove the extracted FMUs (and the extracted archive)."""
        for u in self.units.values():
            u.close()
        self.units = {}
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # -------------------------------------------------------------------------------------------------
    def _split(self, name, what):
        comp, _, var = str(name).partition(".")
        if comp not in self.units or not var:
            raise CosimError(f"{what} {name!r} must be 'Component.variable' with a component of "
                             f"{', '.join(self.units)}")
        return comp, var

    def run(self, duration=None, step=None, parameters=None, record=None, order="gauss-seidel", start_time=None,
            logging_on=True, timeout=None, check_finite=True, loop="auto"):
        """Run the system once.

        Parameters
        ----------
        duration : float, optional
            Seconds to simulate (default: the SSD's ``stopTime - startTime``).
        step : float, optional
            Communication step (default: the SSD's fixed step, else 1 ms).
        parameters : dict, optional
            ``{"Component.name": value}``, applied after the SSD's bindings.
        record : sequence of str, optional
            Output variables ``"Component.variable"`` to record (default: every
            output connector of the SSD).
        order : {"gauss-seidel", "jacobi"} or sequence of component names
        start_time : float, optional
            Default: the SSD's ``startTime``.
        logging_on : bool
            Passed to ``fmi2Instantiate`` (pythonfmu FMUs log their errors only when it is on).
        timeout : float, optional
            Seconds one FMU call may take (isolated runs; 0: no limit; default: the co-simulation's).
        check_finite : bool
            Stop at the first NaN or infinite Real output, naming its component (default).
        loop : {"auto", "compiled", "python"}
            Where the macro steps run: ``"compiled"`` in C (:mod:`fdi.fmi.steploop`, built
            with the C compiler on first use; an error if it cannot be), ``"python"`` in the
            master's Python loop, ``"auto"`` (default) compiled when it can be.  The same
            FMI calls in the same order either way: the records are identical.

        Returns
        -------
        CosimResult

        Raises
        ------
        CosimError
            For bad arguments and for any FMU call that fails (with the FMU's log), a call
            that does not return within ``timeout``, an FMU host that dies, a non-finite output.
        KeyboardInterrupt
            Ctrl-C: every instance is stopped (the host killed), nothing is left running.
        """
        if not self.units:
            raise CosimError("this co-simulation is closed")
        s = self.system
        timeout = self.timeout if timeout is None else _check_timeout(timeout)
        t0 = float(s.start_time if start_time is None else start_time)
        h = float(step if step is not None else (s.step_size or 1e-3))
        if duration is None:
            if s.stop_time is None:
                raise CosimError("no duration given and the SSD has no DefaultExperiment stopTime")
            duration = s.stop_time - t0
        duration = float(duration)
        if not math.isfinite(t0):
            raise CosimError(f"start time must be finite; got {t0}")
        if not (np.isfinite(h) and h > 0) or not (np.isfinite(duration) and duration > 0):
            raise CosimError(f"duration and step must be positive and finite; got duration {duration}, step {h}")
        N = int(round(duration / h))
        if N < 1 or not isclose(N * h, duration, rel_tol=1e-9, abs_tol=1e-12):
            raise CosimError(f"duration {duration} s is not a whole number of steps of {h} s")
        if N >= 2 ** 38:
            raise CosimError(f"duration {duration} s in steps of {h} s is {N} macro steps; too many to run")
        if isinstance(order, str):
            if order not in ORDERS:
                raise CosimError(f"order must be one of {', '.join(ORDERS)} or a list of components; got {order!r}")
            jacobi = order == "jacobi"
            seq = self.sequence
        else:
            jacobi = False
            seq = self._check_sequence(order)
        params = {c: {} for c in self.units}
        for c in s.components.values():
            params[c.name].update({n: v for n, (_, v) in c.parameters.items()})
        for name, value in (parameters or {}).items():
            comp, var = self._split(name, "parameter")
            params[comp][var] = value
        typed = {c: [self.units[c].typed(n, v) for n, v in ps.items()] for c, ps in params.items()}
        record = self.outputs() if record is None else list(record)
        dup = sorted({n for n in record if record.count(n) > 1})
        if dup:
            raise CosimError(f"recorded variable {dup[0]!r} is listed twice; record each variable once")
        plan = self._plan(seq, record)
        need = (N + 1) * (8 * len(plan["rec_cols"]["r"]) + 4 * len(plan["rec_cols"]["i"]) + 8)
        avail = _available_memory()
        if avail is not None and need > avail:
            raise CosimError(f"recording {N + 1} rows of {len(record)} variables needs {need / 1e9:.1f} GB; only "
                             f"{avail / 1e9:.1f} GB of memory are free (shorten the run or record fewer variables)")
        if loop not in LOOPS:
            raise CosimError(f"loop must be one of {', '.join(LOOPS)}; got {loop!r}")
        job = {"units": [self.units[n].spec for n in seq], "params": typed, "plan": plan, "t0": t0, "h": h, "N": N,
               "jacobi": jacobi, "logging_on": bool(logging_on), "check_finite": bool(check_finite), "loop": loop}
        if self.isolate:
            names = _Names([(n, self.units[n].path.name) for n in seq], N)
            raw = _host().run(job, timeout, names)
        else:
            raw = _execute(job)
        data = raw["data"]
        dtype = [("time", "f8")] + [(n, plan["rec_dtype"][n]) for n in record]
        out = np.empty(N + 1, dtype=dtype)
        out["time"] = t0 + np.arange(N + 1) * h
        for n in record:
            kind, col = plan["rec_col"][n]
            out[n] = data[kind][:, col]
        return CosimResult(out, order, h, raw["wall"], raw["step_times"], raw["init_time"], raw["logs"],
                           raw.get("loop", "python"))

    def _plan(self, seq, record):
        """Buffers and value-reference arrays for the loop: one real and one integer signal buffer
        holding every output read each step; inputs are gathered from them by index."""
        s = self.system
        pos = {"r": {}, "i": {}}  # (component, contract name) -> index in the signal buffer
        outs = {n: {"r": [], "i": [], "b": []} for n in seq}
        need = {}
        for c in s.connections:
            need.setdefault(c.start_element, []).append(c.start_connector)
        rec_names = []
        for n in record:
            comp, var = self._split(n, "recorded variable")
            v = self.units[comp].var(var, "recorded variable")
            if v.causality not in ("output", "local") or v.type not in _TYPES:
                raise CosimError(f"recorded variable {n!r} is a {v.causality} {v.type}; expected an output (or "
                                 "local) Real, Integer or Boolean")
            need.setdefault(comp, []).append(var)
            rec_names.append((n, comp, var, v))
        first = {}
        for comp in seq:
            u = self.units[comp]
            for var in dict.fromkeys(need.get(comp, [])):
                v = u.var(var)
                outs[comp]["b" if v.type == "Boolean" else ("r" if v.type == "Real" else "i")].append(
                    (var, v.valueReference))
            for getkind in ("r", "i", "b"):  # consecutive slots per get call: one fmi2Get* fills them
                kind = "r" if getkind == "r" else "i"
                first[(comp, getkind)] = len(pos[kind])
                for var, _ in outs[comp][getkind]:
                    pos[kind][(comp, var)] = len(pos[kind])
        nr, ni = max(1, len(pos["r"])), max(1, len(pos["i"]))
        SR = np.zeros(nr)
        SI = np.zeros(ni, dtype=np.int32)
        units = {}
        for comp in seq:
            u = self.units[comp]
            ins = {"r": [], "i": [], "b": []}
            for c in s.connections:
                if c.end_element != comp:
                    continue
                v = u.var(c.end_connector)
                src_kind = "r" if v.type == "Real" else "i"
                ins["b" if v.type == "Boolean" else src_kind].append(
                    (v.valueReference, pos[src_kind][(c.start_element, c.start_connector)]))
            units[comp] = {"outs": outs[comp], "ins": ins}
        rec_col = {}
        rec_dtype = {}
        cols = {"r": [], "i": []}
        for n, comp, var, v in rec_names:
            kind = "r" if v.type == "Real" else "i"
            rec_col[n] = (kind, len(cols[kind]))
            cols[kind].append(pos[kind][(comp, var)])
            rec_dtype[n] = "f8" if v.type == "Real" else ("?" if v.type == "Boolean" else "i4")
        return {"SR": SR, "SI": SI, "units": units, "first": first, "rec_cols": {k: np.array(v, dtype=np.intp) for k, v in cols.items()},
                "rec_col": rec_col, "rec_dtype": rec_dtype}

    def _loop(self, insts, plan, seq, t0, h, N, jacobi, prog=None, check_finite=True, loop="auto"):
        """The stepping loop.  Calls the FMI functions of each FMU's library directly (the
        ctypes functions FMPy's ``FMU2Slave`` prepared, with their argtypes) on value-reference
        arrays and buffers built once, and checks each status itself: no per-step Python objects.

        Before each FMU call it writes the call's progress word into ``prog`` (what a host's
        caller watches for its time-out), and after each FMU's outputs are read it checks the
        Real ones to be finite with one dot product on their slots of the signal buffer
        (``NaN * 0`` and ``inf * 0`` are NaN), before any other FMU sees them."""
        SR, SI = plan["SR"], plan["SI"]
        P_real = ctypes.POINTER(fmi2Real)
        P_int = ctypes.POINTER(fmi2Integer)
        steps = []
        pv = prog if prog is not None else memoryview(bytearray(16)).cast("q")

        def vr_array(vrs):
            return (fmi2ValueReference * len(vrs))(*vrs)

        for ci, comp in enumerate(seq):
            inst = insts[comp]
            p = plan["units"][comp]
            dll, c = inst.fmu.dll, ctypes.c_void_p(inst.fmu.component)
            sets, gets = [], []
            for kind, fname, P in (("r", "fmi2SetReal", P_real), ("i", "fmi2SetInteger", P_int),
                                   ("b", "fmi2SetBoolean", P_int)):
                items = p["ins"][kind]
                if not items:
                    continue
                S = SR if kind == "r" else SI
                src = np.array([i for _, i in items], dtype=np.intp)
                if np.all(np.diff(src) == 1):  # contiguous in the signal buffer: pass a pointer into it
                    lo = int(src[0])
                    buf, src = S[lo:lo + len(items)], None
                    ptr = ctypes.cast(S.ctypes.data + lo * S.itemsize, P)
                else:
                    buf = np.zeros(len(items), dtype=S.dtype)
                    ptr = buf.ctypes.data_as(P)
                # [last bytes sent]: an input is set again only when its value changed (FMI inputs keep
                # their values), which saves most calls into FMUs whose inputs are constant for long spans
                sets.append([getattr(dll, fname), fname, c, vr_array([vr for vr, _ in items]), len(items), buf,
                             ptr, S, src, None, (ci << 8) | _CALL_ID[fname],
                             np.array([i for _, i in items], dtype=np.int64)])
            for kind, fname, P, S in (("r", "fmi2GetReal", P_real, SR), ("i", "fmi2GetInteger", P_int, SI),
                                      ("b", "fmi2GetBoolean", P_int, SI)):
                items = p["outs"][kind]
                if items:
                    first = plan["first"][(comp, kind)]
                    ptr = ctypes.cast(S.ctypes.data + first * S.itemsize, P)
                    gets.append((getattr(dll, fname), fname, c, vr_array([vr for _, vr in items]), len(items), ptr,
                                 (ci << 8) | _CALL_ID[fname], first, kind == "r"))
            n_r = len(p["outs"]["r"])
            fin = None
            if check_finite and n_r:
                lo = plan["first"][(comp, "r")]
                fin = (SR[lo:lo + n_r].dot, np.zeros(n_r), lo, n_r)
            steps.append((inst, dll.fmi2DoStep, c, sets, gets, (ci << 8) | _CALL_ID["fmi2DoStep"], fin))
        rc_r, rc_i = plan["rec_cols"]["r"], plan["rec_cols"]["i"]
        REC_R = np.zeros((N + 1, len(rc_r)))
        REC_I = np.zeros((N + 1, len(rc_i)), dtype=np.int32)
        perf = _time.perf_counter
        take = np.take
        true = fmi2True
        k, tnow, cur = -1, t0, None
        kb = 1 << 24  # progress word of macro step k: (k + 2) << 24
        at = [-1]  # the macro step the compiled loop stopped in

        def get_all(inst, gets, kb):
            for fn, fname, c, vr, n, ptr, cc, _, _ in gets:
                pv[0] = kb | cc
                st = fn(c, vr, n, ptr)
                if st > 1:
                    raise _Failed(inst, fname, st)

        def set_all(inst, sets, kb):
            for entry in sets:
                fn, fname, c, vr, n, buf, ptr, S, src, last, cc, _ = entry
                if src is not None:
                    take(S, src, out=buf)
                now = buf.tobytes()
                if now == last:
                    continue
                pv[0] = kb | cc
                st = fn(c, vr, n, ptr)
                if st > 1:
                    raise _Failed(inst, fname, st)
                entry[9] = now

        try:
            # Initialisation: read what every FMU outputs in initialisation mode, then, along the sequence
            # starting with its last FMU (the one closing the loop), give each its inputs from the outputs
            # known so far, exit initialisation mode and read its outputs: every input starts consistent.
            for cur, _, _, _, gets, _, _ in steps:
                get_all(cur, gets, kb)
            for cur, _, _, sets, gets, _, fin in steps[-1:] + steps[:-1]:
                set_all(cur, sets, kb)
                cur.call("fmi2ExitInitializationMode", cur.fmu.exitInitializationMode, t0)
                get_all(cur, gets, kb)
                if fin is not None and fin[0](fin[1]) != 0.0:
                    raise _NonFinite(cur, cur.name)
            if len(rc_r):
                take(SR, rc_r, out=REC_R[0])
            if len(rc_i):
                take(SI, rc_i, out=REC_I[0])
            compiled = steploop.load() if N and loop != "python" else None  # built once, before the clock starts
            if compiled is not None and not _c_functions(steps):  # e.g. a profiler's Python wrappers: theirs
                compiled = None
                steploop.reason = "an FMI function of the loop is not a C function (wrapped in Python)"
            if loop == "compiled" and compiled is None:
                raise CosimError(f"the compiled stepping loop cannot be used: {steploop.reason}")
            w0 = perf()
            if compiled is not None:  # the same calls in C (fdi/fmi/steploop.c); k: the macro step reached
                k = _compiled_steps(compiled, steps, SR, SI, t0, h, N, jacobi, rc_r, REC_R, rc_i, REC_I, pv, at)
            for k in range(N if compiled is None else 0):
                tnow = t0 + k * h
                kb = (k + 2) << 24
                if jacobi:
                    for cur, _, _, sets, _, _, _ in steps:
                        set_all(cur, sets, kb)
                    for cur, do_step, c, _, _, cc, _ in steps:
                        pv[0] = kb | cc
                        a = perf()
                        st = do_step(c, tnow, h, true)
                        cur.step_time += perf() - a
                        if st > 1:
                            raise _Failed(cur, "fmi2DoStep", st)
                    for cur, _, _, _, gets, _, _ in steps:
                        get_all(cur, gets, kb)
                    for cur, _, _, _, _, _, fin in steps:
                        if fin is not None and fin[0](fin[1]) != 0.0:
                            raise _NonFinite(cur, cur.name)
                else:
                    for cur, do_step, c, sets, gets, cc, fin in steps:
                        set_all(cur, sets, kb)
                        pv[0] = kb | cc
                        a = perf()
                        st = do_step(c, tnow, h, true)
                        cur.step_time += perf() - a
                        if st > 1:
                            raise _Failed(cur, "fmi2DoStep", st)
                        get_all(cur, gets, kb)
                        if fin is not None and fin[0](fin[1]) != 0.0:
                            raise _NonFinite(cur, cur.name)
                if len(rc_r):
                    take(SR, rc_r, out=REC_R[k + 1])
                if len(rc_i):
                    take(SI, rc_i, out=REC_I[k + 1])
            wall = perf() - w0
        except _Failed as exc:
            if at[0] >= 0:
                k, tnow = at[0], t0 + at[0] * h
            exc.inst.status_failed(exc.status)
            where = "in initialisation" if k < 0 else f"in macro step {k}"
            raise exc.inst.error(f"{exc.function} failed with status {exc.label} {where}", tnow) from None
        except _NonFinite as exc:
            if at[0] >= 0:
                k, tnow = at[0], t0 + at[0] * h
            outs = plan["units"][exc.comp]["outs"]["r"]
            lo = plan["first"][(exc.comp, "r")]
            vals = SR[lo:lo + len(outs)]
            bad = [(var, float(x)) for (var, _), x in zip(outs, vals) if not math.isfinite(x)]
            names = ", ".join(f"{var} = {x}" for var, x in bad)
            if k < 0:
                when = f"after initialisation (t = {t0:.6g} s)"
            else:
                when = f"at t = {tnow + h:.6g} s, after fmi2DoStep in macro step {k} (t = {tnow:.6g} s)"
            raise CosimError(f"component {exc.comp!r} ({exc.inst.file}): output {names} {when}; the first "
                             "non-finite output stops the run before another FMU reads it"
                             + _largest_input(plan, exc.comp, SR), exc.comp, exc.inst.log) from None
        return {"r": REC_R, "i": REC_I}, wall, ("compiled" if compiled is not None else "python")


#: Macro steps per call of the compiled loop: between calls Python handles signals (one Ctrl-C stops the run).
_CHUNK = 4096
#: True: the compiled loop calls functions that do nothing instead of the FMUs' (its own cost alone; the FMUs stay
#: initialised and the record is meaningless) -- for benchmarks/bench_native_system.py only.
_STUB_FMI = False
_CALL_NAME = {v: k for k, v in _CALL_ID.items()}


def _c_functions(steps):
    """Whether every FMI function the loop calls is a ctypes function pointer (what the compiled loop can call)."""
    fns = [f for _, do_step, _, sets, gets, _, _ in steps for f in [do_step] + [e[0] for e in sets] + [g[0] for g in gets]]
    return all(isinstance(f, ctypes._CFuncPtr) for f in fns)


def _compiled_steps(fn, steps, SR, SI, t0, h, N, jacobi, rc_r, REC_R, rc_i, REC_I, pv, at):
    """Run macro steps 0 .. N-1 in the compiled loop (``fn`` from :func:`fdi.fmi.steploop.load`) on the calls
    the Python loop would make (``steps`` of :meth:`CoSimulation._loop`); returns N, or raises _Failed or
    _NonFinite as the Python loop does, with ``at[0]`` the macro step it stopped in."""
    calls, units, keep = [], [], []
    for cur, do_step, c, sets, gets, cc, fin in steps:
        u = steploop.FdiUnit(component=c.value, do_step=ctypes.cast(do_step, ctypes.c_void_p).value, step_code=cc,
                             set0=len(calls), nset=len(sets))
        for entry in sets:
            fn_, _, _, vr, n, buf, _, S, _, last, code, slots = entry
            mine, prev = np.zeros(n, dtype=S.dtype), np.zeros(n, dtype=S.dtype)
            if last is not None:
                prev[:] = np.frombuffer(last, dtype=buf.dtype)
            keep += [vr, slots, mine, prev]
            calls.append(steploop.FdiCall(fn=ctypes.cast(fn_, ctypes.c_void_p).value, vr=ctypes.addressof(vr), n=n,
                                          is_real=int(S.dtype == np.float64), src=slots.ctypes.data, first=0,
                                          code=code, buf=mine.ctypes.data, last=prev.ctypes.data,
                                          have_last=int(last is not None)))
        u.get0, u.nget = len(calls), len(gets)
        for fn_, _, _, vr, n, _, code, first, is_real in gets:
            keep.append(vr)
            calls.append(steploop.FdiCall(fn=ctypes.cast(fn_, ctypes.c_void_p).value, vr=ctypes.addressof(vr), n=n,
                                          is_real=int(is_real), src=None, first=first, code=code))
        if fin is not None:
            u.fin_first, u.fin_n = fin[2], fin[3]
        units.append(u)
    U = (steploop.FdiUnit * len(units))(*units)
    C = (steploop.FdiCall * max(1, len(calls)))(*calls)
    if _STUB_FMI:
        steploop.use_stubs(U, len(units), C)
    fail = np.zeros(4, dtype=np.int64)
    rr, ri = np.ascontiguousarray(rc_r, dtype=np.int64), np.ascontiguousarray(rc_i, dtype=np.int64)
    word = ctypes.c_int64.from_buffer(pv)
    k = 0
    try:
        while k < N:
            end = min(N, k + _CHUNK)
            got = fn(U, len(units), C, SR.ctypes.data, SI.ctypes.data, t0, h, k, end, int(jacobi), rr.ctypes.data,
                     len(rr), REC_R.ctypes.data, ri.ctypes.data, len(ri), REC_I.ctypes.data, ctypes.addressof(word),
                     fail.ctypes.data)
            if got < end:
                at[0] = int(got)
                cur = steps[int(fail[0])][0]
                if fail[1] == steploop.NONFINITE:
                    raise _NonFinite(cur, cur.name)
                raise _Failed(cur, _CALL_NAME[int(fail[3]) & 0xFF], int(fail[2]))
            k = end
    finally:
        done = at[0] + 1 if at[0] >= 0 else k  # macro steps entered; the timed ones: k % TIME_EVERY == 0
        scale = done / max(1, -(-done // steploop.TIME_EVERY))
        for (cur, *_), u in zip(steps, U):
            cur.step_time += u.step_time * scale
        del word  # releases the progress word's buffer (an mmap cannot close while it is exported)
    return N


def _largest_input(plan, comp, SR):
    """``"; its Real inputs were finite, the largest SensorNoise.X = 1e+200"``: where a non-finite output of
    ``comp`` came from when its inputs were all finite (an overflow on a huge state, say)."""
    src = {}
    for c, p in plan["units"].items():
        lo = plan["first"][(c, "r")]
        for j, (var, _) in enumerate(p["outs"]["r"]):
            src[lo + j] = f"{c}.{var}"
    ins = [i for _, i in plan["units"][comp]["ins"]["r"]]
    if not ins or not all(math.isfinite(SR[i]) for i in ins):
        return ""
    i = max(ins, key=lambda i: abs(SR[i]))
    return f"; its Real inputs were finite, the largest {src.get(i, '?')} = {SR[i]:.6g}"


def _check_timeout(timeout, what="timeout"):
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
    return _check_timeout(env, "FDI_FMU_TIMEOUT")


def _available_memory():
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None

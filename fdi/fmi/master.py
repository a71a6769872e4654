"""A fixed-step FMI 2.0 co-simulation master for SSP systems, built on FMPy's ``FMU2Slave``.

The master knows FMI and SSP, and nothing about fault diagnosis:

* it reads the system with :func:`fdi.fmi.ssp.read_ssd` (an ``.ssd``, its folder or
  a ``.ssp`` archive), extracts every FMU once, looks value references up by
  name, and checks every connector and connection against the FMUs' model
  descriptions (existence, type, causality) before anything runs;
* :meth:`CoSimulation.run` instantiates each FMU, sets the parameters (the SSD's
  bindings, then the caller's overrides), initialises, and steps every FMU at a
  fixed communication step ``h``; time is ``t_k = t0 + k h``, never accumulated;
* it records chosen output variables into a NumPy structured array (``time``
  first) and terminates and frees every instance in ``finally``, even on error.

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
samples for the robot).

Examples
--------
>>> with CoSimulation("ssp/", fmus="fmus/") as cs:                      # doctest: +SKIP
...     res = cs.run(3.0, parameters={"FaultInjection.fault_time1": 2.0})
>>> res.data["Diagnoser.fault1"][-1]                                       # doctest: +SKIP
True
"""

import ctypes
import shutil
import tempfile
import time as _time
import zipfile
from dataclasses import dataclass, field
from math import isclose
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Integer, fmi2Real, fmi2True, fmi2ValueReference

from ..exceptions import FDIError
from .log import logging_callbacks, release_callbacks
from .ssp import SystemStructure, read_ssd

__all__ = ["CosimError", "CoSimulation", "CosimResult", "ORDERS"]

ORDERS = ("gauss-seidel", "jacobi")
_TYPES = {"Real": "r", "Integer": "i", "Enumeration": "i", "Boolean": "b"}
_STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_LOG_KEEP = 200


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
        Seconds spent inside each component's ``fmi2DoStep`` in the loop.
    init_time : float
        Seconds to instantiate, parameterise and initialise the FMUs.
    logs : dict
        Each component's FMU log messages.
    """

    data: np.ndarray
    order: object
    step: float
    wall_time: float
    step_times: dict
    init_time: float = 0.0
    logs: dict = field(default_factory=dict)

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


class _Unit:
    """One component's FMU: extracted once, its variables by name (through the mapping)."""

    def __init__(self, name, path, mapping=None):
        self.name = name
        self.path = Path(path)
        if not self.path.is_file():
            raise CosimError(f"component {name!r}: FMU file {self.path} does not exist; expected a built FMU "
                             f"(run `fdi build` or give its folder with --fmus)", name)
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for broken archives
            raise CosimError(f"component {name!r}: cannot read the model description of {self.path}: {exc}",
                             name) from None
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise CosimError(f"component {name!r}: {self.path.name} is FMI {md.fmiVersion} "
                             f"{'without' if md.coSimulation is None else 'with'} co-simulation; expected an FMI 2.0 "
                             "co-simulation FMU", name)
        self.md = md
        self.mapping = dict(mapping or {})
        self.vars = {v.name: v for v in md.modelVariables}
        self.unzipdir = extract(str(self.path))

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

    def close(self):
        shutil.rmtree(self.unzipdir, ignore_errors=True)


#: FMI 2.0 causalities an SSD connector kind stands for.
_KIND_CAUSALITY = {"input": ("input",), "output": ("output",), "parameter": ("parameter",),
                   "calculatedParameter": ("calculatedParameter",), "inout": ("input", "output")}


def _kind_ok(kind, causality):
    return causality in _KIND_CAUSALITY[kind]


class _Instance:
    """A live FMU2Slave with its log and the per-step transfer plan."""

    def __init__(self, unit, start_time, stop_time, logging_on=False):

        self.unit = unit
        self.name = unit.name
        self._messages = []  # (status, text), filled by the FMU through the callbacks
        self.failed = False
        self.initialized = False
        self.step_time = 0.0
        # FMPy's logger proxy forwards every FMU's messages to one global logger: a process-lifetime one
        # that dispatches on the callbacks' componentEnvironment (fdi.fmi.log.logging_callbacks), so each
        # instance's messages reach its own log and no freed logger is ever called
        cb = logging_callbacks(self._messages)
        self._keep = cb
        md = unit.md
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unit.unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=unit.name)
        self.loaded = True
        self.call("fmi2Instantiate", lambda: self.fmu.instantiate(callbacks=cb, loggingOn=logging_on), start_time)
        self.instantiated = True
        self.call("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time),
                  start_time)

    @property
    def log(self):
        """The FMU's messages, ``"[STATUS] text"``, the last few hundred."""
        return [f"[{_STATUS[st] if 0 <= st < len(_STATUS) else st}] {text}" for st, text in self._messages[-_LOG_KEEP:]]

    def call(self, what, fn, t):
        try:
            return fn()
        except FMICallException as exc:
            self.failed = True
            raise self.error(f"{exc.function} failed with status {_STATUS[exc.status] if exc.status < 6 else exc.status}",
                             t) from None
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exception("Failed to instantiate model")
            self.failed = True
            raise self.error(f"{what} failed: {exc}", t) from None

    def error(self, problem, t):
        log = "\n    ".join(self.log[-20:]) or "(the FMU logged nothing)"
        return CosimError(f"component {self.name!r} ({self.unit.path.name}): {problem} at t = {t:.6g} s; "
                          f"FMU log:\n    {log}", self.name, self.log)

    def free(self):
        """Terminate (if initialised and healthy) and free the instance; never raises.

        The shared library stays loaded (FMPy's ``freeInstance`` would also unload it): a pythonfmu
        library unloaded while the interpreter still holds an object it created (an exception
        traceback that references the slave, say) crashes the interpreter at the next garbage
        collection.  Loading the same library again later just finds it loaded.
        """
        if getattr(self, "instantiated", False):
            if self.initialized and not self.failed:
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001 - cleanup must go on
                    pass
            try:
                self.fmu.fmi2FreeInstance(self.fmu.component)
            except Exception:  # noqa: BLE001
                pass
            self.instantiated = False
            release_callbacks(self._keep)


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

    Raises
    ------
    CosimError, fdi.fmi.ssp.SSPError
        A missing FMU file, a connector or connection to a variable that does not
        exist, a type or causality mismatch.
    """

    def __init__(self, system, fmus=None, replace=None, mapping=None, sequence=None):
        self._tmp = None
        self.units = {}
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
            with zipfile.ZipFile(s.archive) as zf:
                zf.extractall(self._tmp)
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

    def _set_parameters(self, inst, values, t0):
        u = inst.unit
        for name, value in values.items():
            v = u.var(name, "parameter")
            if v.variability == "constant" or v.causality not in ("parameter", "input"):
                raise CosimError(f"component {u.name!r}: {v.name!r} has causality {v.causality!r} and variability "
                                 f"{v.variability!r}; only parameters and inputs can be set", u.name)
            vr = [v.valueReference]
            try:
                if v.type == "Real":
                    if isinstance(value, bool):
                        raise TypeError
                    val = float(value)
                    if not np.isfinite(val):
                        raise TypeError
                    inst.call("fmi2SetReal", lambda: inst.fmu.setReal(vr, [val]), t0)
                elif v.type in ("Integer", "Enumeration"):
                    if isinstance(value, bool) or int(value) != value:
                        raise TypeError
                    inst.call("fmi2SetInteger", lambda: inst.fmu.setInteger(vr, [int(value)]), t0)
                elif v.type == "Boolean":
                    if not isinstance(value, (bool, np.bool_)) and value not in (0, 1):
                        raise TypeError
                    inst.call("fmi2SetBoolean", lambda: inst.fmu.setBoolean(vr, [bool(value)]), t0)
                elif v.type == "String":
                    inst.call("fmi2SetString", lambda: inst.fmu.setString(vr, [str(value)]), t0)
                else:
                    raise TypeError
            except (TypeError, ValueError):
                raise CosimError(f"component {u.name!r}: parameter {name!r} is a {v.type}; got {value!r}",
                                 u.name) from None

    def run(self, duration=None, step=None, parameters=None, record=None, order="gauss-seidel", start_time=None,
            logging_on=True):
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

        Returns
        -------
        CosimResult

        Raises
        ------
        CosimError
            For bad arguments and for any FMU call that fails (with the FMU's log).
        """
        s = self.system
        t0 = float(s.start_time if start_time is None else start_time)
        h = float(step if step is not None else (s.step_size or 1e-3))
        if duration is None:
            if s.stop_time is None:
                raise CosimError("no duration given and the SSD has no DefaultExperiment stopTime")
            duration = s.stop_time - t0
        duration = float(duration)
        if not (np.isfinite(h) and h > 0) or not (np.isfinite(duration) and duration > 0):
            raise CosimError(f"duration and step must be positive and finite; got duration {duration}, step {h}")
        N = int(round(duration / h))
        if N < 1 or not isclose(N * h, duration, rel_tol=1e-9, abs_tol=1e-12):
            raise CosimError(f"duration {duration} s is not a whole number of steps of {h} s")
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
        record = self.outputs() if record is None else list(record)
        plan = self._plan(seq, record)
        insts = {}
        t_start = _time.perf_counter()
        try:
            for name in seq:
                insts[name] = _Instance(self.units[name], t0, t0 + N * h, logging_on)
                self._set_parameters(insts[name], params[name], t0)
            for name in seq:
                inst = insts[name]
                inst.call("fmi2EnterInitializationMode", inst.fmu.enterInitializationMode, t0)
                inst.initialized = True
            data, wall = self._loop(insts, plan, seq, t0, h, N, jacobi)
            init_time = _time.perf_counter() - t_start - wall
        except CosimError as exc:  # every component's log, not only the failing one's
            exc.logs = {n: list(i.log) for n, i in insts.items()}
            raise
        finally:
            for inst in insts.values():
                inst.free()
        dtype = [("time", "f8")] + [(n, plan["rec_dtype"][n]) for n in record]
        out = np.empty(N + 1, dtype=dtype)
        out["time"] = t0 + np.arange(N + 1) * h
        for n in record:
            kind, col = plan["rec_col"][n]
            out[n] = data[kind][:, col]
        return CosimResult(out, order, h, wall, {n: insts[n].step_time for n in seq}, init_time,
                           {n: list(insts[n].log) for n in seq})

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

    def _loop(self, insts, plan, seq, t0, h, N, jacobi):
        """The stepping loop.  Calls the FMI functions of each FMU's library directly (the
        ctypes functions FMPy's ``FMU2Slave`` prepared, with their argtypes) on value-reference
        arrays and buffers built once, and checks each status itself: no per-step Python objects."""
        SR, SI = plan["SR"], plan["SI"]
        P_real = ctypes.POINTER(fmi2Real)
        P_int = ctypes.POINTER(fmi2Integer)
        steps = []

        def vr_array(vrs):
            return (fmi2ValueReference * len(vrs))(*vrs)

        for comp in seq:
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
                             ptr, S, src, None])
            for kind, fname, P, S in (("r", "fmi2GetReal", P_real, SR), ("i", "fmi2GetInteger", P_int, SI),
                                      ("b", "fmi2GetBoolean", P_int, SI)):
                items = p["outs"][kind]
                if items:
                    first = plan["first"][(comp, kind)]
                    ptr = ctypes.cast(S.ctypes.data + first * S.itemsize, P)
                    gets.append((getattr(dll, fname), fname, c, vr_array([vr for _, vr in items]), len(items), ptr))
            steps.append((inst, dll.fmi2DoStep, c, sets, gets))
        rc_r, rc_i = plan["rec_cols"]["r"], plan["rec_cols"]["i"]
        REC_R = np.zeros((N + 1, len(rc_r)))
        REC_I = np.zeros((N + 1, len(rc_i)), dtype=np.int32)
        perf = _time.perf_counter
        take = np.take
        true = fmi2True
        k, tnow, cur = 0, t0, None

        def get_all(inst, gets):
            for fn, fname, c, vr, n, ptr in gets:
                if fn(c, vr, n, ptr) > 1:
                    raise _Failed(inst, fname)

        def set_all(inst, sets):
            for entry in sets:
                fn, fname, c, vr, n, buf, ptr, S, src, last = entry
                if src is not None:
                    take(S, src, out=buf)
                now = buf.tobytes()
                if now == last:
                    continue
                if fn(c, vr, n, ptr) > 1:
                    raise _Failed(inst, fname)
                entry[9] = now

        try:
            # Initialisation: read what every FMU outputs in initialisation mode, then, along the sequence
            # starting with its last FMU (the one closing the loop), give each its inputs from the outputs
            # known so far, exit initialisation mode and read its outputs: every input starts consistent.
            for cur, _, _, _, gets in steps:
                get_all(cur, gets)
            for cur, _, _, sets, gets in steps[-1:] + steps[:-1]:
                set_all(cur, sets)
                cur.call("fmi2ExitInitializationMode", cur.fmu.exitInitializationMode, t0)
                get_all(cur, gets)
            if len(rc_r):
                take(SR, rc_r, out=REC_R[0])
            if len(rc_i):
                take(SI, rc_i, out=REC_I[0])
            w0 = perf()
            for k in range(N):
                tnow = t0 + k * h
                if jacobi:
                    for cur, _, _, sets, _ in steps:
                        set_all(cur, sets)
                    for cur, do_step, c, _, _ in steps:
                        a = perf()
                        st = do_step(c, tnow, h, true)
                        cur.step_time += perf() - a
                        if st > 1:
                            raise _Failed(cur, "fmi2DoStep", st)
                    for cur, _, _, _, gets in steps:
                        get_all(cur, gets)
                else:
                    for cur, do_step, c, sets, gets in steps:
                        set_all(cur, sets)
                        a = perf()
                        st = do_step(c, tnow, h, true)
                        cur.step_time += perf() - a
                        if st > 1:
                            raise _Failed(cur, "fmi2DoStep", st)
                        get_all(cur, gets)
                if len(rc_r):
                    take(SR, rc_r, out=REC_R[k + 1])
                if len(rc_i):
                    take(SI, rc_i, out=REC_I[k + 1])
            wall = perf() - w0
        except _Failed as exc:
            exc.inst.failed = True
            raise exc.inst.error(f"{exc.function} failed with status {exc.label} in macro step {k}", tnow) from None
        return {"r": REC_R, "i": REC_I}, wall


class _Failed(Exception):
    """An FMI call in the loop returned error or fatal."""

    def __init__(self, inst, function, status=3):
        super().__init__(function)
        self.inst, self.function = inst, function
        self.label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)



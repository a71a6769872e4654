"""A fixed-step FMI 2.0 and 3.0 co-simulation master for SSP systems, built on FMPy's ``FMU2Slave`` and ``FMU3Slave``.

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

FMI versions
------------
FMI 2.0 and FMI 3.0 co-simulation FMUs, mixed freely in one system (:mod:`fdi.fmi.master_instances`):
FMI 3.0 ones are instantiated without event mode and without early return (``eventModeUsed`` and
``earlyReturnAllowed`` false; one that still returns early is an error naming it).  Connections carry
Real/Float64 and Float32, every integer type (into a type that holds all of its values: Int32 into Int64,
not back), and Booleans across versions (:mod:`fdi.fmi.master_units`); scalar variables only.

Termination
-----------
An FMU that ends the simulation -- FMI 2: ``fmi2DoStep`` returns ``fmi2Discard`` and
``fmi2GetBooleanStatus(fmi2Terminated)`` is true; FMI 3: ``fmi3DoStep`` sets ``terminateSimulation`` --
ends the run after the macro step it ended in: the other FMUs complete that step, its row is the last,
and :attr:`CosimResult.terminated_by` and :attr:`CosimResult.stop_time` say who and when (its last
successful time).  A Discard without termination stays an error.

Modules
-------
:mod:`fdi.fmi.master_result` (errors, the result), :mod:`fdi.fmi.master_units` (FMU files, variables
and their types), :mod:`fdi.fmi.master_instances` (live FMI 2 and FMI 3 instances),
:mod:`fdi.fmi.master_hosts` (the caller's side of the host processes), :mod:`fdi.fmi.master_loop` (the
Python and the compiled loop); this module the system, its checks and the plan of a run.

Recording: row 0 holds the outputs after initialisation (time ``t0``), row
``k + 1`` the outputs after macro step ``k`` (time ``t_{k+1}``), as FMI defines
an output after ``do_step(t_k, h)``.  Under the project's convention a
memoryless FMU's output in row ``k + 1`` is the value it computed from its
inputs at ``t_k`` (:func:`fdi.studies.cosim.cosim_scenario` realigns the traces to
samples for the robot).  Every Real (FMI 3: Float64) output the master reads is checked to be
finite after each FMU's step, before it is passed on: the first non-finite one
stops the run with the component, variable and time that produced it.

Examples
--------
>>> with CoSimulation("ssp/", fmus="fmus/") as cs:                      # doctest: +SKIP
...     res = cs.run(3.0, parameters={"FaultInjection.fault_time1": 2.0})
>>> res.data["Diagnoser.fault1"][-1]                                       # doctest: +SKIP
True
"""


import math
import os
import shutil
import tempfile
import zipfile
from math import isclose
from pathlib import Path

import numpy as np

# the private names tests and benchmarks reach through this module, re-exported (patch them where they live)
from .master_hosts import _HOSTS, _host, _Names, shutdown_hosts  # noqa: F401
from .master_instances import _Instance, _pythonfmu_finalize  # noqa: F401
from .master_loop import _STUB_FMI, _execute  # noqa: F401
from .master_options import DEFAULT_TIMEOUT, LOOPS, ORDERS, check_timeout, default_timeout
from .master_result import _LOG_KEEP, CosimError, CosimResult, _decode  # noqa: F401
from .master_units import SSP_CLASS, _kind_ok, _Unit, can_connect, fmu_archive_problems
from .ssp import SystemStructure, read_ssd

__all__ = ["CosimError", "CoSimulation", "CosimResult", "ORDERS", "LOOPS", "DEFAULT_TIMEOUT", "default_timeout",
           "fmu_archive_problems", "shutdown_hosts"]



class CoSimulation:
    """A co-simulation of an SSP system of FMI 2.0 and 3.0 co-simulation FMUs.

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
        self.timeout = default_timeout() if timeout is None else check_timeout(timeout)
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
                vt = u.vtype(v)
                if con.type is not None and SSP_CLASS.get(con.type, con.type) != (vt.ssp if vt else v.type):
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
            ta, tb = self.units[c.start_element].vtype(a), self.units[c.end_element].vtype(b)
            if ta is None or tb is None or ta.store is None or tb.store is None:
                raise CosimError(f"connection {c}: {a.type} to {b.type} is not supported; expected Real, Integer "
                                 "or Boolean (FMI 3: Float64, Float32, Int8 .. UInt64, Boolean)", c.start_element)
            why = can_connect(ta, tb)
            if why == "type mismatch":
                raise CosimError(f"connection {c}: type mismatch, {c.start_element}.{c.start_connector} is a {a.type} "
                                 f"but {c.end_element}.{c.end_connector} is a {b.type}", c.end_element)
            if why:
                raise CosimError(f"connection {c}: {c.start_element}.{c.start_connector} is a {a.type} ({ta.bits}-bit) "
                                 f"but {c.end_element}.{c.end_connector} is a {b.type} ({tb.bits}-bit), which cannot "
                                 "hold all of its values; expected an input at least as wide", c.end_element)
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
            Passed to ``fmi2Instantiate`` / ``fmi3InstantiateCoSimulation`` (pythonfmu FMUs log their errors
            only when it is on).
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
        timeout = self.timeout if timeout is None else check_timeout(timeout)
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
        need = (N + 1) * (8 + sum(plan["S"][k].itemsize * len(c) for k, c in plan["rec_cols"].items()))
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
        ended = raw.get("ended")
        rows = N + 1 if ended is None else len(next(iter(data.values())))
        dtype = [("time", "f8")] + [(n, plan["rec_dtype"][n]) for n in record]
        out = np.empty(rows, dtype=dtype)
        out["time"] = t0 + np.arange(rows) * h
        for n in record:
            kind, col = plan["rec_col"][n]
            out[n] = data[kind][:, col]
        return CosimResult(out, order, h, raw["wall"], raw["step_times"], raw["init_time"], raw["logs"],
                           raw.get("loop", "python"), terminated_by=None if ended is None else ended[0],
                           stop_time=t0 + N * h if ended is None else ended[1])

    def _plan(self, seq, record):
        """Buffers and value-reference arrays for the loop: one signal buffer per value type (NumPy's, e.g.
        ``f8`` for Real and Float64, ``i4`` for FMI 2 Integer and Boolean, ``?`` for FMI 3 Boolean) holding every
        output read each step, one get call per FMU and FMI type filling consecutive slots; inputs are gathered
        from the buffers by slot, one set call per FMU, FMI type and source buffer."""
        s = self.system
        pos = {}  # value type -> {(component, contract name): slot in its signal buffer}
        need = {}
        for c in s.connections:
            need.setdefault(c.start_element, []).append(c.start_connector)
        rec_names = []
        for n in record:
            comp, var = self._split(n, "recorded variable")
            u = self.units[comp]
            v = u.var(var, "recorded variable")
            vt = u.vtype(v)
            if v.causality not in ("output", "local") or vt is None or vt.store is None:
                raise CosimError(f"recorded variable {n!r} is a {v.causality} {v.type}; expected an output (or "
                                 "local) Real, Integer or Boolean (FMI 3: Float64, Float32, Int8 .. UInt64, Boolean)")
            need.setdefault(comp, []).append(var)
            rec_names.append((n, comp, var, vt))
        units = {}
        for comp in seq:
            u = self.units[comp]
            outs = {}  # FMI type -> [(contract name, value reference)]
            for var in dict.fromkeys(need.get(comp, [])):
                v = u.var(var)
                outs.setdefault(u.vtype(v).fmi, []).append((var, v.valueReference))
            gets = []
            for fmi, items in outs.items():  # consecutive slots per get call: one fmi<v>Get<type> fills them
                kind = u.vtype(u.var(items[0][0])).store
                slots = pos.setdefault(kind, {})
                gets.append((fmi, kind, len(slots), items))
                for var, _ in items:
                    slots[(comp, var)] = len(slots)
            real = [g for g in gets if g[1] == "f8"]
            units[comp] = {"gets": gets, "fin": (real[0][2], len(real[0][3])) if real else (0, 0),
                           "fin_vars": [var for var, _ in real[0][3]] if real else []}
        S = {kind: np.zeros(max(1, len(slots)), dtype=kind) for kind, slots in pos.items()}
        S.setdefault("f8", np.zeros(1))
        for comp in seq:
            u = self.units[comp]
            ins = {}  # (FMI type, its value type, the source's value type) -> [(value reference, source slot)]
            real_ins = []
            for c in s.connections:
                if c.end_element != comp:
                    continue
                v = u.var(c.end_connector)
                vt = u.vtype(v)
                a = self.units[c.start_element]
                src_kind = a.vtype(a.var(c.start_connector)).store
                slot = pos[src_kind][(c.start_element, c.start_connector)]
                ins.setdefault((vt.fmi, vt.store, src_kind), []).append((v.valueReference, slot))
                if src_kind == "f8":
                    real_ins.append(slot)
            units[comp]["sets"] = [(fmi, kind, src, items) for (fmi, kind, src), items in ins.items()]
            units[comp]["real_ins"] = real_ins
        rec_col = {}
        rec_dtype = {}
        cols = {kind: [] for kind in S}
        for n, comp, var, vt in rec_names:
            rec_col[n] = (vt.store, len(cols[vt.store]))
            cols[vt.store].append(pos[vt.store][(comp, var)])
            rec_dtype[n] = vt.record
        return {"S": S, "units": units, "rec_cols": {k: np.array(v, dtype=np.intp) for k, v in cols.items()},
                "rec_col": rec_col, "rec_dtype": rec_dtype}


def _available_memory():
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None

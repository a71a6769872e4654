"""The robot's scenarios by co-simulation: the bridge from :class:`fdi.simulation.Scenario` to the FMUs.

:func:`scenario_parameters` turns a scenario into the FMUs' parameters,
:func:`cosim_scenario` runs it through the generic master
(:class:`fdi.fmi.master.CoSimulation`) on the SSP system of :mod:`fdi.fmi.ssp`
and realigns the record into a :class:`fdi.simulation.SimulationResult` with
the same columns and summary as ``fdi simulate``; :func:`write_cosim_run`
writes its files.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..accommodation import COMPENSABLE
from ..design import default_poles
from ..evaluation import fault_step
from ..fmi.build import ensure_fmus
from ..fmi.codegen import spec_from_scenario
from ..fmi.master import CosimError, CosimResult, CoSimulation
from ..fmi.native import native_fmu_for
from ..fmi.native_system import native_replacements
from ..fmi.slave import trajectory_parameter
from ..fmi.ssp import COMPONENTS, SSP_DIR, ParameterSet, robot_system, scenario_file_name
from ..model import STATE_NAMES, linearize
from ..simulation import SimulationResult, accommodation_summary, run_summary, severity_of, tracking_from_traces
from ..trajectory import required_torques, sample_reference
from .plotting import plot_path
from .report import write_run

__all__ = ["CosimScenarioResult", "cosim_scenario", "scenario_parameters", "controller_params", "initial_command",
           "native_diagnoser",
           "default_system", "scenario_system", "ensure_system_fmus", "write_cosim_run"]

_STATES = STATE_NAMES
_TAUS = ("tau1", "tau2", "tau3")
_ROBOT_PARAMS = ("Rw", "M", "R", "Io", "IQ", "beta", "K")


def scenario_parameters(scenario):
    """FMU parameters ``{"Component.name": value}`` that run ``scenario`` (the scenario options of docs/theory.md §6).

    Faults go to FaultInjection (``fault_time1..3``, ``severity1..3``), seed,
    variance and the sensor faults (``<state>_fault``, ``_fault_time``, ``_fault_size``) to SensorNoise, the scheme (``decoupled``), design point, robot
    parameters, poles, window, threshold, ``h`` and initial estimate to the
    Diagnoser, the initial state (the trajectory's start when there is one) and
    robot parameters to RobotPlant, and to the Supervisor the operating-point
    torques, the stop, and for a moving robot the trajectory (its JSON,
    :func:`fdi.fmi.slave.trajectory_parameter`), ``stop_mode``, ``tau_max``, ``wn``,
    ``zeta`` and the model the controller inverts.

    Raises
    ------
    CosimError
        For a scenario the FMUs cannot express (``C`` other than every state, poles
        that are not four real numbers).
    """
    sc = scenario
    if sc.sensor_isolation:
        raise CosimError("the Diagnoser FMU runs the wheel bank; the structured bank of sensor isolation runs in "
                         "fdi simulate (drop --sensor-isolation to co-simulate)")
    if sc.C is not None:
        raise CosimError("the Diagnoser FMU measures all six states; a scenario with its own C "
                         f"({len(sc.C)} outputs) cannot be co-simulated")
    p = {}
    by = {f.actuator: f for f in sc.faults}
    for i in (1, 2, 3):
        f = by.get(i)
        p[f"FaultInjection.fault_time{i}"] = float(f.time) if f else 1e9
        p[f"FaultInjection.severity{i}"] = float(f.severity) if f else 0.0
    p["SensorNoise.variance"] = float(sc.noise_variance)
    p["SensorNoise.seed"] = int(sc.seed)
    for f in sc.sensor_faults:  # only with sensor faults: a system without them needs no fault parameters
        p.update({f"SensorNoise.{f.channel}_fault": f.code, f"SensorNoise.{f.channel}_fault_time": f.time,
                  f"SensorNoise.{f.channel}_fault_size": f.size})
    pt = sc.point
    p.update({"Diagnoser.op_phi": pt.phi, "Diagnoser.op_VX": pt.vx, "Diagnoser.op_VY": pt.vy})
    p["Diagnoser.op_equilibrium"] = pt.tau is None
    if pt.tau is not None:
        p.update({f"Diagnoser.op_tau{i + 1}": float(v) for i, v in enumerate(pt.tau)})
    dp = sc.diagnoser_params
    p.update({f"Diagnoser.{n}": float(getattr(dp, n)) for n in _ROBOT_PARAMS})
    poles = sc.poles if sc.poles is not None else tuple(default_poles(linearize(pt, dp), 4))
    if len(poles) != 4 or any(isinstance(v, complex) and v.imag != 0 for v in poles):
        raise CosimError(f"the Diagnoser FMU takes four real poles (pole1..pole4); got {list(poles)}")
    p.update({f"Diagnoser.pole{i + 1}": float(np.real(v)) for i, v in enumerate(poles)})
    p.update({"Diagnoser.window": sc.window, "Diagnoser.threshold": sc.threshold, "Diagnoser.h": sc.h})
    x0 = sc.initial_state()
    for n, v in zip(_STATES, x0):
        p[f"Diagnoser.{n}0"] = float(v)
        p[f"RobotPlant.{n}0"] = float(v)
    p.update({f"RobotPlant.{n}": float(getattr(sc.plant_params, n)) for n in _ROBOT_PARAMS})
    p.update({f"Supervisor.tau{i + 1}_ref": float(v) for i, v in enumerate(sc.torques())})
    p["Supervisor.stop"] = bool(sc.stop)
    p["Supervisor.stop_delay"] = float(sc.stop_delay)
    p["Diagnoser.decoupled"] = sc.scheme == "decoupled"
    p["Supervisor.trajectory"] = trajectory_parameter(sc.trajectory)
    p["Supervisor.stop_mode"] = str(sc.stop_mode)
    p.update({"Supervisor.tau_max": float(sc.tau_max), "Supervisor.wn": float(sc.control_wn),
              "Supervisor.zeta": float(sc.control_zeta)})
    cp = controller_params(sc)
    p.update({f"Supervisor.{n}": float(getattr(cp, n)) for n in _ROBOT_PARAMS})
    if sc.on_fault != "stop":  # only then: a Supervisor without on_fault still runs every other scenario
        p["Supervisor.on_fault"] = sc.on_fault
    return p


def initial_command(scenario):
    """The Supervisor's command before the first step: the operating-point torques, or with a trajectory the
    reference's feedforward torques at ``t = 0`` (scaled to ``tau_max``), as the Supervisor FMU outputs them."""
    if scenario.trajectory is None:
        return np.asarray(scenario.torques(), dtype=float)
    u0 = required_torques(scenario.trajectory, [0.0], controller_params(scenario))[0]
    return u0 * min(1.0, scenario.tau_max / max(float(np.abs(u0).max()), 1e-300))


def controller_params(scenario):
    """The robot parameters the tracking controller of ``scenario`` inverts: the diagnoser's model, as in
    ``fdi simulate`` (:func:`fdi.simulation.simulate`)."""
    return scenario.diagnoser_params


def scenario_system(scenario, name="scenario"):
    """The robot's SSP system with every parameter of ``scenario`` bound to its component.

    One ``.ssv`` per component (``resources/<name>_<Component>.ssv``; FaultInjection's
    is ``resources/<name>.ssv``), holding :func:`scenario_parameters` (a trajectory
    as its JSON String) and the start values of the connected inputs (the initial
    state ``x0`` on the measurement inputs, the command at ``t = 0`` on the torque
    inputs: what :class:`CoSimulation` propagates from the outputs before the first
    step, for masters that do not, such as libcosim), and the ``DefaultExperiment``
    at the scenario's duration and step.  Packed with :func:`fdi.fmi.ssp.pack_ssp`,
    it runs the scenario in any master that applies SSD parameter bindings
    (libcosim, :class:`CoSimulation` without parameters).

    Examples
    --------
    >>> from fdi.fmi.ssp import pack_ssp                                   # doctest: +SKIP
    >>> pack_ssp("figure8.ssp", "fmus/", system=scenario_system(sc, "figure8"))   # doctest: +SKIP
    """
    by = {}
    for key, value in scenario_parameters(scenario).items():
        comp, var = key.split(".", 1)
        by.setdefault(comp, {})[var] = value
    x0 = [float(v) for v in scenario.initial_state()]
    u0 = [float(v) for v in initial_command(scenario)]
    for comp, names, values in (("SensorNoise", [n + "_true" for n in _STATES], x0), ("Diagnoser", _STATES, x0),
                                ("Supervisor", _STATES, x0), ("Diagnoser", _TAUS, u0),
                                ("FaultInjection", [n + "_cmd" for n in _TAUS], u0), ("RobotPlant", _TAUS, u0)):
        by[comp].update(zip(names, values))
    stem = scenario_file_name(name)
    fi = ParameterSet.from_values(name, by.pop("FaultInjection"))
    system = robot_system(name, parameter_sets=[(name, fi)], stop_time=scenario.duration, step_size=scenario.h)
    for comp, values in by.items():
        rel = f"resources/{stem}_{comp}.ssv"
        ps = ParameterSet.from_values(f"{name}: {comp}", values)
        system.ssv_files[rel] = ps
        system.components[comp].bindings.append((rel, ps))
    return system


#: What is recorded when the FMUs have it (the Diagnoser's fault sizes, the Supervisor's switch): FMUs from elsewhere
#: need not.
AFTER_FLAG_RECORD = ([f"Diagnoser.{n}{i}" for n in ("rho", "sized") for i in (1, 2, 3)]
                     + [f"Diagnoser.rho{i}_{e}" for e in ("low", "high") for i in (1, 2, 3)]
                     + ["Supervisor.action", "Supervisor.reason"])


def _record_names(cosim=None):
    names = ([f"RobotPlant.{n}" for n in _STATES] + [f"SensorNoise.{n}" for n in _STATES]
             + [f"Supervisor.tau{i}" for i in (1, 2, 3)] + [f"FaultInjection.tau{i}" for i in (1, 2, 3)]
             + [f"Diagnoser.r{i}" for i in (1, 2, 3)] + [f"Diagnoser.fault{i}" for i in (1, 2, 3)]
             + ["Supervisor.stopped"])
    if cosim is not None:
        names += [n for n in AFTER_FLAG_RECORD if cosim.has_variable(*n.split("."))]
    return names


def default_system():
    """The robot's SSP system: the committed ``ssp/`` folder if present, else one generated in memory."""
    return SSP_DIR if (SSP_DIR / "SystemStructure.ssd").is_file() else robot_system()


def cosim_scenario(scenario, fmu_dir=None, plant=None, ssp=None, order="gauss-seidel", mapping=None, cosim=None,
                   diagnoser="python", parameters=None, system="python", timeout=None, loop="auto", fmi=2):
    """Co-simulate one :class:`fdi.simulation.Scenario` with the FMUs.

    Parameters
    ----------
    scenario : fdi.simulation.Scenario
    fmu_dir : str or Path, optional
        Folder with the five FMUs (default: those of ``ssp`` when it is a ``.ssp`` archive, else ``fmus/``).
    plant : str or Path, optional
        Another plant FMU to run as RobotPlant.
    ssp : str or Path, optional
        The system: ``.ssd``, its folder or ``.ssp`` (default: the repository's ``ssp/``).
    order : str or sequence
        Step order, see :meth:`CoSimulation.run`.
    mapping : dict, optional
        ``{contract name: FMU name}`` for the swapped plant.
    cosim : CoSimulation, optional
        Reuse an open co-simulation (FMUs extracted once) instead of building one.
    diagnoser : {"python", "native"}
        Run the pythonfmu Diagnoser or the native one (:func:`native_diagnoser`) as ``Diagnoser``.
    parameters : dict, optional
        Further ``{"Component.name": value}`` set after the scenario's (e.g. a swapped
        plant's own parameters).
    timeout : float, optional
        Seconds one FMU call may take (:class:`fdi.fmi.master.CoSimulation`; 0: no limit;
        default: that of ``cosim``, else ``default_timeout()``).
    loop : {"auto", "compiled", "python"}
        Where the master runs the macro steps (:meth:`fdi.fmi.master.CoSimulation.run`).
    system : {"python", "native"}
        ``"native"``: the Python-free system, every component a native C FMU
        (:func:`fdi.fmi.native_system.native_replacements`: the four of ``fmu_dir``, built
        there if missing, and the native diagnoser of the scenario's design); ``plant``
        still replaces RobotPlant.
    fmi : {2, 3}
        The FMI version of the native FMUs that ``diagnoser="native"`` or ``system="native"`` finds or
        builds in ``fmu_dir`` (the other FMUs are whatever ``fmu_dir`` or ``ssp`` holds).

    Returns
    -------
    CosimScenarioResult
        A :class:`fdi.simulation.SimulationResult` (same traces, columns and
        summary as ``fdi simulate``), with the raw :class:`CosimResult` as ``cosim``.

    Notes
    -----
    Rows are realigned to samples ``k = 0 .. N-1``: the plant's state ``x_k`` is its
    output before macro step ``k``, every other signal the output of the FMU's
    ``do_step(t_k, h)`` (see the module docstring).  Latch times are the first
    samples at which the recorded flags are true.
    """
    own = cosim is None
    if diagnoser not in ("python", "native"):
        raise CosimError(f"diagnoser must be 'python' or 'native'; got {diagnoser!r}")
    if not own and diagnoser != "python":
        raise CosimError("diagnoser= applies when cosim_scenario opens the co-simulation; for an open one, "
                         "give CoSimulation replace={'Diagnoser': native_diagnoser(scenario)}")
    if system not in ("python", "native") or (not own and system != "python"):
        raise CosimError(f"system must be 'python' or 'native' (and applies when cosim_scenario opens the "
                         f"co-simulation; for an open one give CoSimulation replace=native_replacements(scenario)); "
                         f"got {system!r}")
    all_native = system == "native"
    if own:
        system = ssp if ssp is not None else default_system()
        is_archive = ssp is not None and Path(ssp).suffix.lower() == ".ssp"
        fmus = fmu_dir if fmu_dir is not None else (None if is_archive else Path("fmus"))
        replace = {"RobotPlant": plant} if plant is not None else {}
        if diagnoser == "native":
            replace["Diagnoser"] = native_diagnoser(scenario, fmus, fmi)
        if all_native:
            replace = {**native_replacements(scenario, fmus if fmus is not None else "fmus", fmi), **replace}
        cosim = CoSimulation(system, fmus=fmus, replace=replace or None,
                             mapping={"RobotPlant": mapping} if mapping else None, timeout=timeout)
    try:
        params = scenario_parameters(scenario)
        for n in _ROBOT_PARAMS:  # a plant from elsewhere need not expose the Table I parameters
            if not cosim.has_variable("RobotPlant", n):
                default = getattr(type(scenario.plant_params)(), n)
                if getattr(scenario.plant_params, n) != default:
                    raise CosimError(f"the RobotPlant FMU has no parameter {n!r}, so the scenario's plant "
                                     f"parameter {n} = {getattr(scenario.plant_params, n)} cannot be set", "RobotPlant")
                params.pop(f"RobotPlant.{n}")
        for c in ("RobotPlant", "SensorNoise", "Supervisor", "FaultInjection"):  # sample time h: the scenario's step
            if cosim.has_variable(c, "h"):
                params[f"{c}.h"] = float(scenario.h)
        params.update(parameters or {})
        if scenario.on_fault != "stop" and not cosim.has_variable("Supervisor", "on_fault"):
            raise CosimError(f"on_fault {scenario.on_fault!r} needs a Supervisor FMU with the parameter 'on_fault' "
                             "(and the Diagnoser's fault sizes rho1..3); this one has none", "Supervisor")
        res = cosim.run(scenario.duration, scenario.h, parameters=params, record=_record_names(cosim), order=order,
                        timeout=timeout, loop=loop)
    finally:
        if own:
            cosim.close()
    return _scenario_result(scenario, res)


def native_diagnoser(scenario, fmu_dir=None, fmi=2):
    """The native (C) diagnoser FMU (FMI ``fmi``) for ``scenario``'s design, in ``fmu_dir`` (default ``fmus/``).

    The design parameters of that FMU are fixed when it is generated (not the threshold and the initial
    estimate, which it takes as parameters), so each design has its own:
    ``DiagnoserNative.fmu`` (what ``fdi build`` makes, the default design) or a
    ``DiagnoserNative-<id>.fmu`` built earlier for the same design is reused, else one is built there.
    """
    folder = Path(fmu_dir if fmu_dir is not None else "fmus")
    folder.mkdir(parents=True, exist_ok=True)
    # threshold (tunable) and initial estimate X0..Vphi0 are parameters of the FMU: they need no FMU of their own
    design_only = scenario.with_(threshold=type(scenario)().threshold, x0=None)
    return native_fmu_for(spec_from_scenario(design_only), folder, fmi)


@dataclass
class CosimScenarioResult(SimulationResult):
    """A :class:`fdi.simulation.SimulationResult` from co-simulation; ``cosim`` is the raw record."""

    cosim: CosimResult = None


def _scenario_result(scenario, res):
    d = res.data
    N = len(d) - 1
    h = scenario.h
    col = lambda names, rows: np.column_stack([d[n][rows] for n in names]).astype(float)  # noqa: E731
    now, after = slice(0, N), slice(1, N + 1)
    x = col([f"RobotPlant.{n}" for n in _STATES], now)
    y = col([f"SensorNoise.{n}" for n in _STATES], after)
    u = col([f"Supervisor.tau{i}" for i in (1, 2, 3)], after)
    ua = col([f"FaultInjection.tau{i}" for i in (1, 2, 3)], after)
    rn = col([f"Diagnoser.r{i}" for i in (1, 2, 3)], after)
    flags = np.column_stack([d[f"Diagnoser.fault{i}"][after] for i in (1, 2, 3)]).astype(bool)
    latch = [int(np.argmax(flags[:, i])) if flags[:, i].any() else None for i in range(3)]
    stopped = np.asarray(d["Supervisor.stopped"][after], dtype=bool)
    stop_step = int(np.argmax(stopped)) if stopped.any() else None
    kf = min((fault_step(f.time, h) for f in scenario.faults), default=N)
    ref = None if scenario.trajectory is None else sample_reference(scenario.trajectory, N, h)[0]
    summary = run_summary(scenario, {
        "latch": latch, "stop_step": stop_step, "peak_pre": rn[:kf].max(axis=0) if kf > 0 else np.zeros(3),
        "peak_post": rn[kf:].max(axis=0) if kf < N else np.zeros(3),
        "accommodation": accommodation_summary(scenario, _recorded_accommodation(d, after, flags)),
        "tracking": None if ref is None else tracking_from_traces(scenario, x, ref, stop_step)})
    summary["severity"] = severity_of(scenario, y, u, latch)
    t = np.arange(N) * h + (d["time"][0])
    return CosimScenarioResult(scenario, t, x, y, u, ua, rn, flags, latch, stop_step, summary, None, ref, cosim=res)


def _recorded_accommodation(d, rows, flags):
    """The engine's ``accom`` (action, reason, wheel, rho1..3, switch sample) from the recorded Supervisor.action,
    Supervisor.reason and the Diagnoser's sizes at the switch (None when they were not recorded)."""
    if "Supervisor.action" not in d.dtype.names:
        return None
    action = np.asarray(d["Supervisor.action"][rows], dtype=int)
    accom = np.full(7, np.nan)
    accom[:3] = -1, 0, -1
    if not (action >= 0).any():
        return accom
    ks = int(np.argmax(action >= 0))
    reason = int(d["Supervisor.reason"][rows][-1])
    flagged = flags[ks]
    sized = [bool(d[f"Diagnoser.sized{i}"][rows][ks]) if f"Diagnoser.sized{i}" in d.dtype.names else False
             for i in (1, 2, 3)]
    rho = [float(d[f"Diagnoser.rho{i}"][rows][ks]) if flagged[i - 1] and sized[i - 1] else np.nan for i in (1, 2, 3)]
    wheel = -1
    if reason == 3:   # the wheel flagged after the switch
        late = [i for i in range(3) if flags[:, i].any() and not flagged[i]]
        wheel = late[0] if late else -1
    elif reason in (1, 4):   # decide_action's wheel: the first flagged one not sized (NaN) or too large
        wheel = next((i for i in range(3) if flagged[i] and not rho[i] < COMPENSABLE), -1)
    accom[:3] = int(action[-1]), reason, wheel
    accom[3:6] = rho
    accom[6] = ks
    return accom


def ensure_system_fmus(fmu_dir, fmi=2):
    """Build the robot system's FMUs (FMI ``fmi``: 2 or 3) into ``fmu_dir`` where missing or stale
    (:func:`fdi.fmi.build.ensure_fmus`)."""
    ensure_fmus(fmu_dir, names=list(COMPONENTS), fmi=fmi)


def write_cosim_run(res, outdir, title=None, extra=None, plot=True):
    """Write summary.json, run.csv and (if ``plot``) residuals.png of a :class:`CosimScenarioResult`, and
    ``path.png`` when the robot follows a trajectory (the files and columns of ``fdi simulate``)."""
    names, data = res.columns()
    c = res.cosim
    summary = dict(res.summary, scenario=res.scenario.as_dict(), engine="cosim",
                   order=c.order if isinstance(c.order, str) else list(c.order),
                   cosim={"macro_steps": c.steps, "step": c.step, "wall_time": c.wall_time,
                          "init_time": c.init_time, "do_step_time": c.step_times, "overhead": c.overhead})
    summary.update(extra or {})
    outdir = write_run(outdir, summary, names, data, res.t, res.rnorm, res.scenario.threshold, title=title,
                       stop_time=res.summary.get("stop_time"), plot=plot)
    if plot and res.scenario.trajectory is not None:
        lt = [summary["latch_times"][str(i + 1)] for i in range(res.rnorm.shape[1])]
        plot_path(res.t, res.x, res.ref, res.rnorm, res.scenario.threshold, Path(outdir) / "path.png",
                  fault_time=summary.get("fault_time"), latch_times=lt, stop_time=summary.get("stop_time"),
                  title=title)
    return outdir

"""A robot that moves, on the FMU side: the tracking controller in the Supervisor FMU, the decoupled scheme in the
Diagnoser FMU and in the native C FMU, and the co-simulated closed loop against ``fdi simulate``.

Everything real: the FMUs are built by pythonfmu (conftest ``fmu_dir``) and run by FMPy (our master or
``FMU2Slave`` directly), the native one is compiled with FMPy's CMake tooling, the SSP files are checked against
FMPy's SSP 1.0 schemas.
"""

import json
import shutil
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from test_fmus import Unit  # tests/test_fmus.py: one FMU instance under FMPy with its log

from fdi.evaluation import TrackingSupervisor
from fdi.fmi.codegen import load_design, spec_from_options, spec_from_scenario
from fdi.fmi.master import CosimError, CoSimulation
from fdi.fmi.native import build_native_fmu
from fdi.fmi.replay import replay_fmu
from fdi.fmi.slave import ReferenceSampler, parse_trajectory_parameter, trajectory_parameter
from fdi.fmi.ssp import pack_ssp, read_ssd
from fdi.model import INPUT_NAMES, STATE_NAMES
from fdi.simulation import Scenario, simulate
from fdi.studies.cosim import cosim_scenario, initial_command, scenario_parameters, scenario_system
from fdi.trajectory import (
    Circle,
    FigureEight,
    Recorded,
    TrackingController,
    Waypoints,
    sample_reference,
)

H = 1e-3
#: The moving scenarios co-simulated here: (name, scenario).  A figure-eight with the body-frame (decoupled)
#: diagnoser, a fault and the hold stop; a circle with two faults and the zero-torque stop; the fixed scheme
#: (designed at the start) on a slow circle, whose residuals drift as the robot turns.
SCENARIOS = {
    "figure8 decoupled, fault 2, hold": Scenario.from_options(
        faults="2", fault_time=1.5, duration=3.0, trajectory=FigureEight(0.25, 0.05)),
    "circle decoupled, faults 1+3, zero-torque": Scenario.from_options(
        faults="1,3", fault_time=1.0, duration=2.0, seed=4, stop_mode="zero-torque",
        trajectory=Circle(0.3, 0.04, direction=0.5, clockwise=True)),
    "circle fixed, fault-free": Scenario.from_options(
        duration=2.0, seed=2, scheme="fixed", trajectory=Circle(0.2, 0.03)),
}


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {n: Path(fmu_dir) / f"{n}.fmu" for n in ("RobotPlant", "Diagnoser", "Supervisor", "SensorNoise",
                                                     "FaultInjection")}


@pytest.fixture(scope="module")
def robot(fmu_dir):
    """The repository's ssp/ with the session's FMUs, opened once."""
    with CoSimulation(Path(__file__).parents[1] / "ssp", fmus=fmu_dir) as cs:
        yield cs


@pytest.fixture(scope="module")
def figure8():
    """``fdi simulate`` of the figure-eight scenario: both engines."""
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"]
    return sc, simulate(sc), simulate(sc, engine="reference")


def first_true(F):
    return [int(np.argmax(F[:, i])) if F[:, i].any() else None for i in range(F.shape[1])]


# ------------------------------------------------------------------------------------- the closed loop

@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_gauss_seidel_cosimulation_reproduces_fdi_simulate(robot, name):
    """The five FMUs stepped Gauss-Seidel (SensorNoise -> Diagnoser -> Supervisor -> FaultInjection -> RobotPlant)
    give the engines' run sample for sample: the same latches and stop, the same states, measurements and torques,
    the same residuals."""
    sc = SCENARIOS[name]
    co = cosim_scenario(sc, cosim=robot)
    fast, ref = simulate(sc), simulate(sc, engine="reference")
    assert co.latch_steps == fast.latch_steps == ref.latch_steps
    assert co.stop_step == fast.stop_step == ref.stop_step
    for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "isolated", "false_alarms", "wrong_flags",
                "stopped", "stop_time", "scheme", "stop_mode", "trajectory"):
        assert co.summary[key] == fast.summary[key], key
    # the reference engine runs the very objects the FMUs wrap: equal bit for bit (measured: no difference at all)
    for a, b in ((co.x, ref.x), (co.y, ref.y), (co.u_cmd, ref.u_cmd), (co.u_applied, ref.u_applied)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(co.rnorm, ref.rnorm, rtol=1e-12, atol=1e-18)
    # the compiled engine: the same to its rounding (measured: states equal, residuals 1.4e-16 apart)
    np.testing.assert_allclose(co.x, fast.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(co.u_cmd, fast.u_cmd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(co.rnorm, fast.rnorm, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(co.ref, fast.ref)


def test_the_moving_runs_do_what_they_should(robot):
    """The figure-eight isolates fault 2 alone within tens of milliseconds and then holds the pose; the fixed
    scheme on a circle drifts (the reason for the decoupled one)."""
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"]
    co = cosim_scenario(sc, cosim=robot)
    assert co.summary["isolated"] and co.summary["wrong_flags"] == {} and not co.summary["false_alarms"]
    assert 0.005 <= co.summary["isolation_delay"] <= 0.05
    k = co.stop_step
    hold = co.y[k, :3]
    assert np.abs(co.x[-1, :2] - hold[:2]).max() < 0.01          # back near the pose measured at the stop
    assert np.abs(co.u_cmd[k:]).max() <= sc.tau_max + 1e-12
    before = slice(500, int(round(sc.faults[0].time / sc.h)))
    assert np.abs(co.x[before, :2] - co.ref[before, :2]).max() < 1e-3     # tracking: under a millimetre
    fixed = cosim_scenario(SCENARIOS["circle fixed, fault-free"], cosim=robot)
    decoupled = cosim_scenario(SCENARIOS["circle fixed, fault-free"].with_(scheme="decoupled"), cosim=robot)
    assert max(decoupled.summary["peak_pre_fault"]) < 0.5 * sc.threshold
    assert max(fixed.summary["peak_pre_fault"]) > 2 * max(decoupled.summary["peak_pre_fault"])


def test_jacobi_order_on_a_moving_robot(robot):
    """Jacobi (what libcosim and FMPy do): every link lags a step, the controller included; the same flags, a few
    steps later, no false alarm."""
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"]
    ja, gs = cosim_scenario(sc, cosim=robot, order="jacobi"), cosim_scenario(sc, cosim=robot)
    assert ja.summary["isolated"] and not ja.summary["false_alarms"] and ja.summary["wrong_flags"] == {}
    assert 0 <= ja.latch_steps[1] - gs.latch_steps[1] <= 3
    assert max(ja.summary["peak_pre_fault"]) < 0.5 * sc.threshold


def test_fdi_cosim_runs_a_trajectory_scenario(fmu_dir, tmp_path, capsys):
    from fdi.cli import main
    out = tmp_path / "co"
    rc = main(["cosim", "--trajectory", "figure8", "--size", "0.25", "--speed", "0.05", "--faults", "2",
               "--fault-time", "1.5", "--duration", "2", "--fmus", str(fmu_dir), "--out", str(out)])
    assert rc == 0
    assert "path.png" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["engine"] == "cosim" and s["scheme"] == "decoupled" and s["stop_mode"] == "hold"
    assert s["trajectory"]["name"] == "figure8" and s["latch_times"]["2"] is not None
    assert (out / "path.png").stat().st_size > 0 and (out / "residuals.png").stat().st_size > 0
    sc = Scenario.from_options(faults="2", fault_time=1.5, duration=2.0, trajectory=FigureEight(0.25, 0.05))
    assert s["latch_times"] == simulate(sc).summary["latch_times"]


def test_scenario_parameters_of_a_moving_robot():
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"]
    p = scenario_parameters(sc)
    assert p["Diagnoser.decoupled"] is True and p["Supervisor.stop_mode"] == "hold"
    assert parse_trajectory_parameter(p["Supervisor.trajectory"]) == sc.trajectory
    assert (p["Supervisor.tau_max"], p["Supervisor.wn"], p["Supervisor.zeta"]) == (0.5, 4.0, 1.0)
    assert [p[f"RobotPlant.{n}0"] for n in STATE_NAMES] == sc.trajectory.initial_state().tolist()
    assert [p[f"Diagnoser.{n}0"] for n in STATE_NAMES] == sc.trajectory.initial_state().tolist()
    paper = scenario_parameters(Scenario())
    assert paper["Diagnoser.decoupled"] is False and paper["Supervisor.trajectory"] == ""
    assert paper["Supervisor.stop_mode"] == "zero-torque"


# ------------------------------------------------------------------------ the Supervisor FMU on its own

def _run_supervisor(unit, y, detected, t0=0.0):
    U, stopped = np.zeros((len(y), 3)), np.zeros(len(y), dtype=bool)
    for k in range(len(y)):
        unit.set_reals(STATE_NAMES, y[k])
        unit.set(fault_detected=bool(detected[k]))
        unit.fmu.doStep(t0 + k * H, H)
        U[k] = unit.reals(INPUT_NAMES)
        stopped[k] = unit.booleans(("stopped",))[0]
    return U, stopped


def _supervisor_params(sc):
    return {k.split(".", 1)[1]: v for k, v in scenario_parameters(sc).items() if k.startswith("Supervisor.")}


def _init_supervisor(unit, params, stop_time=None):
    unit.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
    unit.fmu.enterInitializationMode()
    for name, value in params.items():
        if unit.type[name] == "String":
            unit.fmu.setString([unit.vr[name]], [value])
        else:
            unit.set(**{name: value})
    unit.fmu.exitInitializationMode()
    unit.initialized = True


@pytest.mark.parametrize("stop_mode", ["hold", "zero-torque"])
def test_supervisor_fmu_gives_the_tracking_controllers_torques(fmus, figure8, stop_mode):
    """Recorded measurements and flags of an engine run into the Supervisor FMU alone: the torques of
    TrackingController (and TrackingSupervisor), bit for bit, the stop at the same sample."""
    sc, res, _ = figure8
    sc = sc.with_(stop_mode=stop_mode)
    res = simulate(sc)
    detected = res.flags.any(axis=1)
    with Unit(fmus["Supervisor"], "sup") as unit:
        _init_supervisor(unit, _supervisor_params(sc), stop_time=sc.duration)
        np.testing.assert_array_equal(unit.reals(INPUT_NAMES), initial_command(sc))   # before the first step
        U, stopped = _run_supervisor(unit, res.y, detected)
    np.testing.assert_array_equal(U, res.u_cmd)                      # what fdi simulate commanded
    assert int(np.argmax(stopped)) == res.stop_step and stopped[res.stop_step:].all()
    # and by hand: TrackingController on the same inputs, stopped at the same sample
    ctl = TrackingController(sc.diagnoser_params, sc.control_wn, sc.control_zeta, sc.tau_max)
    P, V, A = sample_reference(sc.trajectory, len(res.t), H)
    for k in range(len(res.t)):
        if k == res.stop_step:
            ctl.stop(res.y[k], stop_mode)
        np.testing.assert_array_equal(U[k], ctl.command(res.y[k], P[k], V[k], A[k]))
    sup = TrackingSupervisor(TrackingController(sc.diagnoser_params), (P, V, A), H, True, 0.2, stop_mode)
    np.testing.assert_array_equal(U, [sup.command(k, bool(detected[k]), res.y[k]) for k in range(len(res.t))])
    if stop_mode == "zero-torque":
        assert not U[res.stop_step:].any()


def _recordings(tmp_path):
    wp = tmp_path / "waypoints.csv"
    wp.write_text("X,Y\n0,0\n0.2,0\n0.2,0.15\n-0.05,-0.05\n")
    rec = tmp_path / "recorded.csv"
    t = np.linspace(0.0, 12.0, 25)
    rows = np.column_stack([t, 0.1 * np.sin(0.3 * t), 0.08 * (1 - np.cos(0.3 * t)), 0.1 * t])
    rec.write_text("t,X,Y,phi\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return {"waypoints": Waypoints.from_csv(wp, speed=0.04, heading="tangent"), "recorded": Recorded.from_csv(rec)}


@pytest.mark.parametrize("kind", ["waypoints", "recorded"])
def test_paths_from_files_travel_inline_in_the_json(fmus, tmp_path, kind):
    """A path read from a CSV file goes into the FMU as its points (no file needed there): the FMU follows the
    same reference as the controller in-process, bit for bit; a JSON with an absolute "path" works too."""
    traj = _recordings(tmp_path)[kind]
    text = trajectory_parameter(traj)
    assert '"path"' not in text
    t = [0.0, 1.0, 2.5]
    assert parse_trajectory_parameter(text).sample(t)[1].tolist() == traj.sample(t)[1].tolist()
    rng = np.random.default_rng(0)
    n = 800
    P, V, A = sample_reference(traj, n, H)
    y = np.column_stack([P, V]) + rng.normal(0.0, 1e-3, (n, 6))
    ctl = TrackingController()
    expected = np.array([ctl.command(y[k], P[k], V[k], A[k]) for k in range(n)])
    as_file = json.dumps({"name": kind, "path": traj.path, **({"speed": 0.04, "heading": "tangent"}
                                                               if kind == "waypoints" else {})})
    for param in (text, as_file):
        with Unit(fmus["Supervisor"], "sup") as unit:
            _init_supervisor(unit, {"trajectory": param}, stop_time=1.0)
            U, _ = _run_supervisor(unit, y, np.zeros(n, dtype=bool))
        np.testing.assert_array_equal(U, expected)


def test_a_relative_path_is_looked_for_in_the_fmus_resources(fmus, tmp_path):
    """"path": "route.csv" finds a CSV dropped into the FMU's resources/ folder."""
    import zipfile
    traj = _recordings(tmp_path)["waypoints"]
    fmu = tmp_path / "Supervisor.fmu"
    shutil.copy(fmus["Supervisor"], fmu)
    with zipfile.ZipFile(fmu, "a") as z:
        z.write(traj.path, "resources/route.csv")
    n = 300
    P, V, A = sample_reference(traj, n, H)
    y = np.column_stack([P, V])
    ctl = TrackingController()
    with Unit(fmu, "sup") as unit:
        _init_supervisor(unit, {"trajectory": '{"name": "waypoints", "path": "route.csv", "speed": 0.04, '
                                              '"heading": "tangent"}'}, stop_time=1.0)
        U, _ = _run_supervisor(unit, y, np.zeros(n, dtype=bool))
    np.testing.assert_array_equal(U, [ctl.command(y[k], P[k], V[k], A[k]) for k in range(n)])


def test_reference_sampler_is_sample_reference():
    traj = FigureEight(0.25, 0.05)
    P, V, A = sample_reference(traj, 2500, H)
    s = ReferenceSampler(traj, chunk=700)
    for k in list(range(0, 2500, 7)) + [2499, 3, 1400]:
        p, v, a = s.at(k * H, H)
        assert p.tolist() == P[k].tolist() and v.tolist() == V[k].tolist() and a.tolist() == A[k].tolist()
    p, v, a = s.at(0.0105, H)             # off the grid: sampled on its own
    assert p.tolist() == traj.sample([0.0105])[0][0].tolist()


@pytest.mark.parametrize("params,reason", [
    ({"trajectory": '{"name": "figure8", "size": 0.25,'}, "is not valid JSON (Expecting property name"),
    ({"trajectory": '["figure8"]'}, 'is not a JSON object with a "name"'),
    ({"trajectory": '{"name": "squiggle", "speed": 0.1}'}, "unknown trajectory 'squiggle'; expected one of line, "
                                                          "circle, figure8, spin, waypoints, recorded"),
    ({"trajectory": '{"name": "circle", "radius": 0.3}'}, "trajectory circle needs the parameter speed"),
    ({"trajectory": '{"name": "circle", "radius": -0.3, "speed": 0.05}'}, "circle radius must be greater than 0.0"),
    ({"trajectory": '{"name": "figure8", "size": 0.25, "speed": 0.3}'},
     "trajectory figure8 (size 0.25 m, speed 0.3 m/s) needs"),
    ({"trajectory": '{"name": "waypoints", "path": "no-such-file.csv", "speed": 0.05}'}, "cannot be read"),
    ({"trajectory": '{"name": "circle", "radius": 0.3, "speed": 0.05}', "stop_mode": "brake"},
     "stop_mode = 'brake'; expected one of hold, zero-torque"),
    ({"stop_mode": "hold"}, "stop_mode = 'hold' needs the tracking controller, i.e. a trajectory"),
    ({"trajectory": '{"name": "circle", "radius": 0.3, "speed": 0.05}', "tau_max": 0.0},
     "tracking tau_max must be greater than 0.0; got 0.0"),
])
def test_a_malformed_trajectory_is_an_fmu_error_with_the_reason(fmus, params, reason):
    """Refused at initialisation (fmi2ExitInitializationMode fails) with the reason in the log; the host lives on
    and the next instance works."""
    with Unit(fmus["Supervisor"], "bad") as unit:
        with pytest.raises(FMICallException):
            _init_supervisor(unit, params, stop_time=60.0)
        unit.initialized = False
        text = unit.log_text()
        assert "Supervisor 'bad': exit_initialization_mode failed: " in text
        assert reason in text, text
        assert "%%" not in text                     # every % doubled for the host's printf, which undoes it
        if "speed 0.3 m/s) needs" in reason:
            assert "(80 % usable for tracking)" in text
    with Unit(fmus["Supervisor"], "good") as unit:
        _init_supervisor(unit, {"trajectory": '{"name": "circle", "radius": 0.3, "speed": 0.05}'}, stop_time=1.0)
        unit.fmu.doStep(0.0, H)
        assert np.all(np.isfinite(unit.reals(INPUT_NAMES)))


def test_without_a_stop_time_an_infeasible_lap_is_a_warning(fmus):
    """A master that gives no stop time: the feasibility check covers one lap and only warns."""
    with Unit(fmus["Supervisor"], "lap") as unit:
        _init_supervisor(unit, {"trajectory": '{"name": "figure8", "size": 0.25, "speed": 0.05}'}, stop_time=None)
        assert any(status == 1 and "no stop time" in m and "44.4 s" in m for status, m in unit.messages), \
            unit.messages
        unit.fmu.doStep(0.0, H)


def test_a_bad_trajectory_through_the_master_names_the_component_and_the_reason(robot):
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"]
    with pytest.raises(CosimError, match="Supervisor") as err:
        cosim_scenario(sc, cosim=robot, parameters={"Supervisor.trajectory": '{"name": "spiral"}'})
    assert "unknown trajectory 'spiral'" in str(err.value)


def test_moving_fmus_validate(fmus):
    for name in ("Supervisor", "Diagnoser"):
        assert validate_fmu(str(fmus[name])) == []
    md = fmpy.read_model_description(str(fmus["Supervisor"]), validate=True)
    by = {v.name: v for v in md.modelVariables}
    assert by["trajectory"].type == "String" and by["trajectory"].start == ""
    assert by["stop_mode"].type == "String" and by["X"].causality == "input"
    md = fmpy.read_model_description(str(fmus["Diagnoser"]), validate=True)
    d = {v.name: v for v in md.modelVariables}["decoupled"]
    assert (d.type, d.causality, d.variability, d.start) == ("Boolean", "parameter", "fixed", "false")


# ---------------------------------------------------------------- the Diagnoser FMUs on a decoupled run

@pytest.fixture(scope="module")
def native_decoupled(tmp_path_factory, figure8):
    if shutil.which("cmake") is None or (shutil.which("cc") or shutil.which("gcc")) is None:
        pytest.skip("needs cmake and a C compiler")
    sc = figure8[0]
    return build_native_fmu(spec_from_scenario(sc), tmp_path_factory.mktemp("native") / "DiagnoserNative.fmu")


def _start_values(sc):
    return {k.split(".", 1)[1]: v for k, v in scenario_parameters(sc).items()
            if k.startswith("Diagnoser.") and not k.startswith("Diagnoser.op_")}


def test_native_fmu_matches_the_pythonfmu_diagnoser_on_a_decoupled_run(fmus, figure8, native_decoupled):
    """Both Diagnoser FMUs, decoupled, on the recorded figure-eight run: the same flags at the same samples, the
    residuals to 1e-12 relative (with a floor of 1e-12 of the threshold where the residual is near zero)."""
    sc, res, _ = figure8
    assert validate_fmu(str(native_decoupled)) == []
    start = _start_values(sc)
    native = replay_fmu(native_decoupled, res.y, res.u_cmd, sc.h, start_values=start, instance_name="native")
    python = replay_fmu(fmus["Diagnoser"], res.y, res.u_cmd, sc.h, start_values=start, instance_name="python")
    tol = dict(rtol=1e-12, atol=1e-12 * sc.threshold)
    np.testing.assert_allclose(native["rnorm"], python["rnorm"], **tol)
    np.testing.assert_allclose(native["rnorm"], res.rnorm, **tol)
    assert (native["flags"] == python["flags"]).all() and (native["detected"] == python["detected"]).all()
    assert first_true(native["flags"]) == res.latch_steps == [None, res.latch_steps[1], None]
    # and the in-process reference of the spec: fdi.decoupling.MovingOnlineDiagnoser
    d = spec_from_scenario(sc).diagnoser()
    R = np.array([d.step(res.y[k], res.u_cmd[k])[0] for k in range(len(res.t))])
    np.testing.assert_allclose(native["rnorm"], R, **tol)


def test_native_decoupled_fmu_in_the_cosimulation(fmus, figure8, native_decoupled, tmp_path):
    """The native decoupled FMU as the system's Diagnoser: the engine's latches and residuals."""
    sc, res, _ = figure8
    folder = tmp_path / "fmus"
    folder.mkdir()
    for p in fmus.values():
        shutil.copy(p, folder / p.name)
    shutil.copy(native_decoupled, folder / native_decoupled.name)   # found by its GUID, not rebuilt
    co = cosim_scenario(sc, fmu_dir=folder, diagnoser="native")
    assert co.latch_steps == res.latch_steps and co.stop_step == res.stop_step
    np.testing.assert_allclose(co.rnorm, res.rnorm, rtol=1e-12, atol=1e-12 * sc.threshold)
    np.testing.assert_array_equal(co.u_cmd, simulate(sc, engine="reference").u_cmd)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*(p.name for p in fmus.values()),
                                                               native_decoupled.name])


def test_native_decoupled_spec_refuses_a_design_point_and_reads_the_moving_export(tmp_path):
    from fdi.decoupling import design_moving_bank
    from fdi.exceptions import DesignError
    with pytest.raises(DesignError, match="has no design point; phi = 0.3 applies to the fixed scheme only"):
        spec_from_options(phi=0.3, scheme="decoupled")
    path = tmp_path / "moving.json"
    path.write_text(json.dumps(design_moving_bank().as_dict()))
    spec = load_design(path, h=1e-3)
    ref = spec_from_options(scheme="decoupled")
    assert spec.kind == "body-frame" and spec.scheme == "decoupled" and spec.signals.tolist() == [2, 3, 4, 5, 0, 1]
    for a, b in zip(spec.generators, ref.generators):
        np.testing.assert_array_equal(a.Ad, b.Ad)
        np.testing.assert_array_equal(a.Bd, b.Bd)


def test_fdi_codegen_scheme_decoupled(tmp_path, capsys):
    from fdi.cli import main
    assert main(["codegen", "--scheme", "decoupled", "--out", str(tmp_path / "gen")]) == 0
    text = (tmp_path / "gen" / "fdi_diag.c").read_text()
    assert "cos(phi)" in text and "A4M1" in text
    assert "Scheme: decoupled (body-frame bank" in (tmp_path / "gen" / "fdi_diag.h").read_text()
    assert main(["codegen", "--scheme", "decoupled", "--vx", "0.03", "--out", str(tmp_path / "x")]) == 2
    assert "--vx set the design point of the fixed scheme" in capsys.readouterr().err
    fixed = tmp_path / "fixed.json"
    assert main(["design", "--scheme", "fixed", "--json", str(fixed), "--step", "0.001"]) == 0
    assert main(["codegen", "--design", str(fixed), "--scheme", "decoupled", "--out", str(tmp_path / "y")]) == 2
    assert "contradicts --design" in capsys.readouterr().err


# ------------------------------------------------------------------------------ SSP, other masters

def test_a_scenario_system_validates_and_runs_from_its_bindings(fmus, tmp_path):
    """The scenario's parameters bound to every component (.ssv files): schema-valid, and our master run from the
    bindings alone is the scenario."""
    sc = SCENARIOS["figure8 decoupled, fault 2, hold"].with_(duration=1.6)
    arch = pack_ssp(tmp_path / "figure8.ssp", Path(fmus["Supervisor"]).parent,
                    system=scenario_system(sc, "figure8 fault 2"))
    s = read_ssd(arch, validate=True)            # the SSD and every .ssv against FMPy's SSP 1.0 schemas
    assert s.components["Supervisor"].parameters["trajectory"] == ("String", trajectory_parameter(sc.trajectory))
    assert s.components["Diagnoser"].parameters["decoupled"] == ("Boolean", True)
    assert s.stop_time == 1.6 and s.step_size == sc.h
    with CoSimulation(arch) as cs:
        run = cs.run(record=["Diagnoser.r2", "Diagnoser.fault2", "Supervisor.tau1"])
    res = simulate(sc)
    np.testing.assert_allclose(run["Diagnoser.r2"][1:], res.rnorm[:, 1], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(run["Supervisor.tau1"][1:], simulate(sc, engine="reference").u_cmd[:, 0])
    assert first_true(np.asarray(run["Diagnoser.fault2"][1:])[:, None]) == [res.latch_steps[1]]


def test_libcosim_runs_a_trajectory_scenario(fmus, tmp_path):
    """libcosim (a C++ master) on a circle that starts at the paper's initial state: the flags of our Jacobi
    master, the residuals within 2e-3 of the threshold (measured 6e-4: libcosim 0.0.6 starts every input at the
    FMU's start value, so the plant's first step gets the paper's torques instead of the circle's)."""
    pytest.importorskip("libcosimpy")
    from _libcosim import run_libcosim
    sc = Scenario.from_options(faults="1,3", fault_time=1.0, duration=1.5, trajectory=Circle(0.3, 0.02, heading=0.0))
    arch = pack_ssp(tmp_path / "circle.ssp", Path(fmus["Supervisor"]).parent, system=scenario_system(sc, "circle"))
    with CoSimulation(arch) as cs:
        ja = cs.run(order="jacobi")
    names = ["r1", "r2", "r3"]
    series, flags, slaves = run_libcosim(arch, 1.5, "Diagnoser", names, ("fault1", "fault2", "fault3"))
    assert slaves == 5 and flags == {"fault1": True, "fault2": False, "fault3": True}
    lib = np.column_stack([series[n][1] for n in names])
    ours = np.column_stack([ja[f"Diagnoser.r{i}"][:1500] for i in (1, 2, 3)])
    np.testing.assert_allclose(lib, ours, rtol=0, atol=2e-3 * sc.threshold)
    lat = lambda r: [int(np.argmax(x > sc.threshold)) if np.any(x > sc.threshold) else None for x in r.T]  # noqa: E731
    assert lat(lib) == lat(ours)

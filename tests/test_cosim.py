"""The co-simulation master: step orders, errors, and agreement with fdi simulate, FMPy and libcosim.

Two tiers, as PythonFMU does it: a toy loop of two small FMUs built here with pythonfmu (the
generic master: orders, time grid, parameters, every error path), and the project's five FMUs
(fixture ``fmu_dir``) against ``fdi simulate`` and the two external masters.  Co-simulated runs
are short (faults at 1-2 s) except the one end-to-end ``fdi demo`` test.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _libcosim import run_libcosim  # tests/_libcosim.py

from fdi.cli import main
from fdi.evaluation import Fault
from fdi.fmi.master import CosimError, CoSimulation
from fdi.fmi.ssp import (
    Component,
    Connection,
    Connector,
    ParameterSet,
    SystemStructure,
    fault_parameter_set,
    fmpy_parameter_set,
    pack_ssp,
    read_ssd,
    robot_system,
)
from fdi.simulation import Scenario, paper_scenarios, parse_faults, simulate
from fdi.studies.cosim import cosim_scenario
from fdi.studies.report import verdict

# --------------------------------------------------------------------------------------------------------
# the toy loop: Int (x' = u, explicit Euler, output at t + h) and G (u = -k x at t, memoryless)

INTEGRATOR = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class {name}(Fmi2Slave):
    """x' = u by explicit Euler; the output is x at the end of the step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.{u} = 0.0
        self.{y} = 0.0
        self.{x0} = 1.0
        self.fail_at = 1e9
        self.register_variable(Real("{u}", causality=Fmi2Causality.input))
        self.register_variable(Real("{y}", causality=Fmi2Causality.output))
        self.register_variable(Real("{x0}", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.{y} = self.{x0}

    def do_step(self, t, dt):
        if t >= self.fail_at - 1e-12:  # log and refuse (pythonfmu 0.7 mishandles references when a callback raises)
            self.log(f"integrator asked to fail at t={{t}}", Fmi2Status.error)
            return False
        self.{y} = self.{y} + dt * self.{u}
        return True
'''

GAIN = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Boolean


class Gain(Fmi2Slave):
    """u = -k x computed at t inside do_step; low = x < 0.5."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.u = 0.0
        self.k = 2.0
        self.low = False
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("u", causality=Fmi2Causality.output))
        self.register_variable(Boolean("low", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def do_step(self, t, dt):
        self.u = -self.k * self.x
        self.low = self.x < 0.5
        return True
'''


@pytest.fixture(scope="session")
def toy_fmus(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder
    d = tmp_path_factory.mktemp("toy")
    sources = {"Integrator": INTEGRATOR.format(name="Integrator", u="u", y="y", x0="x0"),
               "Renamed": INTEGRATOR.format(name="Renamed", u="inp", y="out", x0="start"),
               "Gain": GAIN}
    for name, text in sources.items():
        script = d / f"{name}.py"
        script.write_text(text)
        FmuBuilder.build_FMU(script, dest=d)
        assert (d / f"{name}.fmu").is_file()
    return d


def toy_system(fmus, int_connectors=None, g_connectors=None, connections=None, int_source=None, bindings=()):
    comps = {
        "G": Component("G", str(fmus / "Gain.fmu"), g_connectors or [
            Connector("x", "input", "Real"), Connector("u", "output", "Real"), Connector("low", "output", "Boolean")]),
        "Int": Component("Int", int_source or str(fmus / "Integrator.fmu"), int_connectors or [
            Connector("u", "input", "Real"), Connector("y", "output", "Real")], list(bindings)),
    }
    conns = connections or [Connection("Int", "y", "G", "x"), Connection("G", "u", "Int", "u")]
    return SystemStructure("toy", "loop", comps, conns, 0.0, 1.0, 0.01)


def test_gauss_seidel_and_jacobi_follow_their_recurrences(toy_fmus):
    h, k, N = 0.01, 2.0, 100
    with CoSimulation(toy_system(toy_fmus), sequence=["G", "Int"]) as cs:
        gs = cs.run(N * h, h)
        ja = cs.run(N * h, h, order="jacobi")
    # Gauss-Seidel G -> Int: u_k = -k y_k, y_{k+1} = y_k + h u_k = (1 - k h) y_k (the classical Euler loop)
    y = gs["Int.y"]
    np.testing.assert_allclose(y, (1 - k * h) ** np.arange(N + 1), rtol=1e-13)
    np.testing.assert_allclose(gs["G.u"][1:], -k * y[:-1], rtol=1e-13)
    # Jacobi: both step from the previous outputs, u_0 = G's output after initialisation (0)
    yj, uj = np.empty(N + 1), np.empty(N + 1)
    yj[0], uj[0] = 1.0, 0.0
    for i in range(N):
        yj[i + 1], uj[i + 1] = yj[i] + h * uj[i], -k * yj[i]
    np.testing.assert_allclose(ja["Int.y"], yj, rtol=1e-13)
    np.testing.assert_allclose(ja["G.u"], uj, rtol=1e-13)
    assert ja["G.low"].dtype == bool and ja["G.low"][-1] and not ja["G.low"][1]
    assert gs.data.dtype.names == ("time", "G.u", "G.low", "Int.y")


def test_time_grid_is_t0_plus_k_h(toy_fmus):
    with CoSimulation(toy_system(toy_fmus)) as cs:
        res = cs.run(0.7, 0.001, start_time=0.3, record=["Int.y"])
    N = 700
    assert res.steps == N and res.data.dtype.names == ("time", "Int.y")
    assert np.array_equal(res["time"], 0.3 + np.arange(N + 1) * 0.001)  # computed, not accumulated
    with pytest.raises(CosimError, match=r"duration 0.7005 s is not a whole number of steps of 0.001 s"):
        CoSimulation(toy_system(toy_fmus)).run(0.7005, 0.001)


def test_parameters_bindings_then_overrides(toy_fmus):
    binding = [(None, ParameterSet.from_values("start", {"x0": 2.0}))]
    with CoSimulation(toy_system(toy_fmus, bindings=binding), sequence=["G", "Int"]) as cs:
        assert cs.parameters() == {"Int.x0": 2.0}
        assert cs.run(0.1, 0.01)["Int.y"][0] == 2.0
        res = cs.run(0.1, 0.01, parameters={"Int.x0": 3.0, "G.k": 0.0})
        assert np.all(res["Int.y"] == 3.0)
        with pytest.raises(CosimError, match=r"component 'Int' \(Integrator.fmu\): parameter 'nope' does not exist "
                                             r"in the FMU; its inputs are u and its outputs y"):
            cs.run(0.1, 0.01, parameters={"Int.nope": 1.0})
        with pytest.raises(CosimError, match=r"component 'G': parameter 'k' is a Real; got 'fast'"):
            cs.run(0.1, 0.01, parameters={"G.k": "fast"})
        with pytest.raises(CosimError, match=r"component 'G': 'u' has causality 'output' .* only parameters and "
                                             r"inputs can be set"):
            cs.run(0.1, 0.01, parameters={"G.u": 1.0})
        with pytest.raises(CosimError, match=r"parameter 'k' must be 'Component.variable'"):
            cs.run(0.1, 0.01, parameters={"k": 1.0})
        with pytest.raises(CosimError, match=r"recorded variable 'Int.u' is a input Real; expected an output"):
            cs.run(0.1, 0.01, record=["Int.u"])
        with pytest.raises(CosimError, match=r"order must be one of gauss-seidel, jacobi"):
            cs.run(0.1, 0.01, order="random")


def test_missing_fmu_file_is_named(toy_fmus):
    with pytest.raises(CosimError, match=r"component 'Int': FMU file .*Nope.fmu does not exist"):
        CoSimulation(toy_system(toy_fmus, int_source=str(toy_fmus / "Nope.fmu")))
    with pytest.raises(CosimError, match=r"component 'Int': FMU file .*Nope.fmu does not exist"):
        CoSimulation(toy_system(toy_fmus), replace={"Int": toy_fmus / "Nope.fmu"})
    with pytest.raises(CosimError, match=r"replace/mapping name component 'Plant', which is not in system 'loop'"):
        CoSimulation(toy_system(toy_fmus), replace={"Plant": toy_fmus / "Gain.fmu"})


def test_connector_to_a_variable_that_does_not_exist(toy_fmus):
    cons = [Connector("x", "input", "Real"), Connector("uu", "output", "Real")]
    conns = [Connection("Int", "y", "G", "x"), Connection("G", "uu", "Int", "u")]
    with pytest.raises(CosimError, match=r"component 'G' \(Gain.fmu\): SSD connector 'uu' does not exist in the FMU; "
                                         r"its inputs are x and its outputs u, low"):
        CoSimulation(toy_system(toy_fmus, g_connectors=cons, connections=conns))


def test_type_and_causality_mismatches(toy_fmus):
    # connector types left out of the SSD, so only the FMUs can tell
    g = [Connector("x", "input"), Connector("u", "output"), Connector("low", "output")]
    i = [Connector("u", "input"), Connector("y", "output")]
    conns = [Connection("Int", "y", "G", "x"), Connection("G", "low", "Int", "u")]
    with pytest.raises(CosimError, match=r"connection G.low -> Int.u: type mismatch, G.low is a Boolean but Int.u "
                                         r"is a Real"):
        CoSimulation(toy_system(toy_fmus, int_connectors=i, g_connectors=g, connections=conns))
    with pytest.raises(CosimError, match=r"SSD connector 'low' is a Real but FMU variable 'low' is a Boolean"):
        CoSimulation(toy_system(toy_fmus, g_connectors=[Connector("low", "output", "Real")],
                                connections=[Connection("Int", "y", "G", "x")]))
    with pytest.raises(CosimError, match=r"SSD connector 'y' is of kind 'input' but FMU variable 'y' has causality "
                                         r"'output'"):
        CoSimulation(toy_system(toy_fmus, int_connectors=[Connector("y", "input", "Real")],
                                connections=[Connection("G", "u", "Int", "u")]))
    # no connectors at all in the SSD: the master checks the connection against the FMUs
    with pytest.raises(CosimError, match=r"connection G.u -> Int.y: Int.y has causality 'output'; a connection must "
                                         r"end at an input"):
        CoSimulation(toy_system(toy_fmus, int_connectors=[], g_connectors=[],
                                connections=[Connection("G", "u", "Int", "y")]))


def test_failing_fmu_call_carries_the_log_and_frees_everything(toy_fmus):
    # Int is instantiated first: its messages must reach its own log, not the last instance's
    with CoSimulation(toy_system(toy_fmus), sequence=["Int", "G"]) as cs:
        with pytest.raises(CosimError) as err:
            cs.run(1.0, 0.01, parameters={"Int.fail_at": 0.5})
        msg = str(err.value)
        assert "component 'Int' (Integrator.fmu): fmi2DoStep failed with status DISCARD" in msg
        assert "in macro step 50 at t = 0.5 s" in msg
        assert "integrator asked to fail at t=0.5" in msg  # from the FMU's own log
        assert err.value.component == "Int" and any("asked to fail" in m for m in err.value.log)
        # every instance was terminated and freed: the same FMUs run again, from scratch
        res = cs.run(1.0, 0.01, order=["G", "Int"])
        np.testing.assert_allclose(res["Int.y"], 0.98 ** np.arange(101), rtol=1e-13)
        assert res.logs == {"G": [], "Int": []}


def test_swapped_fmu_with_a_name_mapping(toy_fmus):
    with CoSimulation(toy_system(toy_fmus), sequence=["G", "Int"]) as cs:
        ref = cs.run(0.5, 0.01, parameters={"Int.x0": 1.5})
    mapping = {"Int": {"u": "inp", "y": "out", "x0": "start"}}
    with CoSimulation(toy_system(toy_fmus), replace={"Int": toy_fmus / "Renamed.fmu"}, mapping=mapping,
                      sequence=["G", "Int"]) as cs:
        res = cs.run(0.5, 0.01, parameters={"Int.x0": 1.5})
    assert np.array_equal(res.data, ref.data)  # recorded under the contract names
    with pytest.raises(CosimError, match=r"SSD connector 'u' \(mapped to 'input'\) does not exist in the FMU; its "
                                         r"inputs are inp"):
        CoSimulation(toy_system(toy_fmus), replace={"Int": toy_fmus / "Renamed.fmu"},
                     mapping={"Int": {"u": "input"}})


# --------------------------------------------------------------------------------------------------------
# the project's FMUs

FAULT_TIME = 2.0
SHORT = dict(duration=3.0)


def _latch_steps(rnorm, threshold):
    return [int(np.argmax(r > threshold)) if np.any(r > threshold) else None for r in np.asarray(rnorm).T]


@pytest.fixture(scope="module")
def robot(fmu_dir):
    """One open co-simulation of the repository's ssp/ with the session's FMUs (extracted once)."""
    with CoSimulation("ssp" if Path("ssp").is_dir() else Path(__file__).parents[1] / "ssp", fmus=fmu_dir) as cs:
        yield cs


def test_gauss_seidel_reproduces_fdi_simulate(robot):
    sc = Scenario(faults=parse_faults("1,3", FAULT_TIME), **SHORT)
    co, ref = cosim_scenario(sc, cosim=robot), simulate(sc)
    assert co.latch_steps == ref.latch_steps  # the same flags at the same samples: exact
    assert co.stop_step == ref.stop_step and co.summary["stopped"]
    for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags"):
        assert co.summary[key] == ref.summary[key], key
    # same plant, same noise stream, same torques: the traces agree to rounding
    np.testing.assert_allclose(co.x, ref.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(co.y, ref.y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(co.u_cmd, ref.u_cmd)
    np.testing.assert_array_equal(co.u_applied, ref.u_applied)
    # The Diagnoser, stepped before the Supervisor, reads the command of the previous macro step and completes
    # that sample with it before evaluating the new measurement: the filters see each measurement with its own
    # command, so the residuals agree through the stop as well (to the compiled engine's rounding)
    np.testing.assert_allclose(co.rnorm, ref.rnorm, rtol=0, atol=1e-12)


def test_paper_scenarios_by_cosimulation(robot):
    """docs/theory.md §5's results (short runs: faults at 2 s): every scenario isolated, only the faulty
    flags, within tens of milliseconds, and exactly at the simulation engine's samples."""
    for name, sc in paper_scenarios(fault_time=FAULT_TIME, **SHORT):
        co = cosim_scenario(sc, cosim=robot)
        ok, why = verdict(co.summary)
        assert ok, f"{name}: {why}"
        assert co.latch_steps == simulate(sc).latch_steps, name
        if sc.faults:
            assert co.summary["isolated"] and co.summary["wrong_flags"] == {}
            assert 0.015 <= co.summary["isolation_delay"] <= 0.035, (name, co.summary["isolation_delay"])
        else:
            assert co.summary["latch_times"] == {"1": None, "2": None, "3": None}
            assert max(co.summary["peak_pre_fault"]) < 0.5 * sc.threshold


def test_jacobi_lags_by_two_communication_steps(robot):
    """Jacobi: the fault reaches the plant one step later (FaultInjection -> RobotPlant) and the plant's
    answer reaches the diagnoser one step later (SensorNoise -> Diagnoser): about two steps in all."""
    sc = Scenario(faults=parse_faults("1,3", FAULT_TIME), **SHORT)
    ja, gs = cosim_scenario(sc, cosim=robot, order="jacobi"), cosim_scenario(sc, cosim=robot)
    assert ja.summary["faulty"] == [1, 3] and ja.summary["isolated"] and not ja.summary["false_alarms"]
    for i in (0, 2):
        # not a pure delay (the loop reacts inside the window), so +-1 step around 2 is allowed
        assert 1 <= ja.latch_steps[i] - gs.latch_steps[i] <= 3
    assert ja.latch_steps[1] is None


@pytest.fixture(scope="module")
def short_ssp(fmu_dir, tmp_path_factory):
    """A packed .ssp whose SSD binds faults 1+3 at 1 s (run for 1.5 s by the external masters)."""
    ps = fault_parameter_set("fault 1+3 at 1 s", [Fault(1, 1.0), Fault(3, 1.0)])
    system = robot_system("fault 1+3 at 1 s", parameter_sets=[("fault 1+3 at 1 s", ps)], stop_time=1.5)
    return pack_ssp(tmp_path_factory.mktemp("ssp") / "short.ssp", fmu_dir, system=system)


@pytest.fixture(scope="module")
def ours_on_short(short_ssp):
    with CoSimulation(short_ssp) as cs:  # FMUs from the archive itself
        return {o: cs.run(order=o) for o in ("jacobi", "gauss-seidel")}


def test_fmpy_simulate_ssp_agrees_within_the_jacobi_lag(short_ssp, ours_on_short):
    from fmpy.ssp.simulation import simulate_ssp
    s = read_ssd(short_ssp)
    # FMPy applies no SSD parameter binding: it takes the bound values as a parameter set
    fm = simulate_ssp(str(short_ssp), stop_time=1.5, step_size=1e-3, parameter_set=fmpy_parameter_set(s))
    ja, gs = ours_on_short["jacobi"], ours_on_short["gauss-seidel"]
    # FMPy's row n holds the outputs after step n (labelled with its start time): our row n + 1.  It
    # time-steps with t += h, so it may take one extra step; compare the common rows.
    n = min(len(fm), len(ja.data) - 1)
    assert n >= 1500
    thr = 8e-4
    for i in (1, 2, 3):
        a, b = fm[f"Diagnoser.r{i}"][:n], ja[f"Diagnoser.r{i}"][1:n + 1]
        # FMPy starts every connector at 0 instead of the FMUs' initial outputs: the plant runs two steps
        # without torque and the diagnoser sees y = 0, a start-up transient that the filters (poles <= -78/s)
        # and the 0.1 s moving average forget; after 0.5 s the runs agree to 1e-9 (measured 5e-13)
        np.testing.assert_allclose(a[500:], b[500:], rtol=0, atol=1e-9)
    lat_fm = _latch_steps(np.column_stack([fm[f"Diagnoser.r{i}"][:n] for i in (1, 2, 3)]), thr)
    lat_ja = _latch_steps(np.column_stack([ja[f"Diagnoser.r{i}"][1:n + 1] for i in (1, 2, 3)]), thr)
    lat_gs = _latch_steps(np.column_stack([gs[f"Diagnoser.r{i}"][1:n + 1] for i in (1, 2, 3)]), thr)
    assert lat_fm == lat_ja and lat_fm[1] is None
    assert all(1 <= lat_fm[i] - lat_gs[i] <= 3 for i in (0, 2))
    assert fm["Diagnoser.fault1"][n - 1] and fm["Diagnoser.fault3"][n - 1] and not fm["Diagnoser.fault2"][n - 1]


def test_libcosim_agrees_with_our_jacobi(short_ssp, ours_on_short):
    names = [f"r{i}" for i in (1, 2, 3)]
    series, flags, slaves = run_libcosim(short_ssp, 1.5, "Diagnoser", names, ("fault1", "fault2", "fault3"))
    assert slaves == 5
    ja, gs = ours_on_short["jacobi"], ours_on_short["gauss-seidel"]
    lib = []
    for i, name in zip((1, 2, 3), names, strict=True):
        steps, r = series[name]
        assert steps[:3] == [0, 1, 2] and len(r) == 1500
        lib.append(r)
        # libcosim's sample n (time n h) is the output after n steps, our row n.  Both are Jacobi masters
        # that start from consistent initial outputs, so the runs agree to rounding over the whole run.
        np.testing.assert_allclose(r, ja[f"Diagnoser.r{i}"][:1500], rtol=0, atol=1e-12)
    lat_lib = _latch_steps(np.column_stack(lib), 8e-4)
    lat_gs = _latch_steps(np.column_stack([gs[f"Diagnoser.r{i}"][:1500] for i in (1, 2, 3)]), 8e-4)
    assert lat_lib[1] is None and all(1 <= lat_lib[i] - lat_gs[i] <= 3 for i in (0, 2))
    assert flags == {"fault1": True, "fault2": False, "fault3": True}


def test_same_fmus_loaded_twice_and_run_twice_give_identical_results(robot, fmu_dir, tmp_path):
    sc = Scenario(faults=parse_faults("2", 1.0), duration=1.2, seed=3)
    plant = tmp_path / "elsewhere" / "Plant.fmu"  # the same plant under another file name: a swapped plant
    plant.parent.mkdir()
    shutil.copy(Path(fmu_dir) / "RobotPlant.fmu", plant)
    with CoSimulation(robot.system, fmus=fmu_dir, replace={"RobotPlant": plant}) as other:
        a = cosim_scenario(sc, cosim=robot)
        b = cosim_scenario(sc, cosim=other)  # both loaded in this process at once
        c = cosim_scenario(sc, cosim=robot)  # the first again: re-instantiated
    for r in (b, c):
        assert np.array_equal(r.cosim.data, a.cosim.data)
    assert a.latch_steps[1] is not None


def test_scenario_the_fmus_cannot_express(robot):
    with pytest.raises(CosimError, match=r"four real poles \(pole1..pole4\); got \[-100, -120\]"):
        cosim_scenario(Scenario(poles=(-100, -120), duration=0.1), cosim=robot)
    with pytest.raises(CosimError, match=r"measures all six states; a scenario with its own C \(3 outputs\)"):
        cosim_scenario(Scenario(C=np.eye(6)[:3], duration=0.1), cosim=robot)


def test_fdi_cosim_writes_what_fdi_simulate_writes(fmu_dir, tmp_path, capsys):
    args = ["--faults", "3", "--fault-time", "1", "--duration", "1.3", "--seed", "2"]
    assert main(["simulate", *args, "--out", str(tmp_path / "sim")]) == 0
    assert main(["cosim", *args, "--fmus", str(fmu_dir), "--out", str(tmp_path / "co")]) == 0
    out = capsys.readouterr().out
    assert "macro steps" in out and "overhead" in out
    import json
    s_sim = json.loads((tmp_path / "sim" / "summary.json").read_text())
    s_co = json.loads((tmp_path / "co" / "summary.json").read_text())
    for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags", "stopped"):
        assert s_co[key] == s_sim[key], key
    assert s_co["engine"] == "cosim" and s_co["order"] == "gauss-seidel"
    head = lambda p: p.read_text().splitlines()[0]  # noqa: E731
    assert head(tmp_path / "co" / "run.csv") == head(tmp_path / "sim" / "run.csv")
    assert (tmp_path / "co" / "residuals.png").stat().st_size > 1000


def test_fdi_cosim_errors_exit_2(fmu_dir, tmp_path, capsys):
    assert main(["cosim", "--duration", "0.1", "--fmus", str(fmu_dir), "--plant", str(tmp_path / "No.fmu"),
                 "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fdi: error: component 'RobotPlant': FMU file") and "No.fmu does not exist" in err


@pytest.mark.slow
def test_fdi_demo_end_to_end(fmu_dir, tmp_path):
    """The main job, shortened (faults at 2 s, 3 s runs), in a subprocess as scripts/main.sh runs it."""
    out = tmp_path / "paper"
    proc = subprocess.run([sys.executable, "-m", "fdi", "demo", "--out", str(out), "--fmus", str(fmu_dir),
                           "--duration", "3", "--fault-time", "2"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "all scenarios pass; agrees with fdi simulate" in proc.stdout
    md = (out / "report.md").read_text()
    assert md.count("| PASS |") == 7 and "Agreement with `fdi simulate`" in md
    html = (out / "report.html").read_text()
    assert html.count("<img ") == 7 and "<table>" in html
    for folder in ("fault-free", "fault_1", "fault_2-3"):
        for f in ("summary.json", "run.csv", "residuals.png"):
            assert (out / folder / f).is_file()
    assert read_ssd(out / "fdi-robot.ssp", validate=True).components.keys() == robot_system().components.keys()


@pytest.mark.slow
def test_paper_timing_end_to_end(robot):
    """One scenario at the paper's timing (concurrent failures of 1 and 3 at 25 s): 25 s without a false
    alarm and with the fault-free peak well below the threshold, then isolation within tens of ms,
    sample for sample as fdi simulate."""
    sc = Scenario(faults=parse_faults("1,3", 25.0), duration=26.0)
    co = cosim_scenario(sc, cosim=robot)
    assert verdict(co.summary)[0] and co.summary["false_alarms"] == []
    assert max(co.summary["peak_pre_fault"]) < 3e-4  # docs/theory.md §5: about 2.5e-4 over 60 s
    assert 0.015 <= co.summary["isolation_delay"] <= 0.035
    assert co.latch_steps == simulate(sc).latch_steps


def test_fdi_demo_with_the_native_diagnoser(fmu_dir, tmp_path):
    """The main job with the native C diagnoser packed as the system's Diagnoser (short runs, in-process)."""
    from fdi.studies.demo import run_demo
    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    out = tmp_path / "paper"
    assert run_demo(out, fmu_dir=fmus, duration=1.5, fault_time=1.0, jobs=1, diagnoser="native") == 0
    s = read_ssd(out / "fdi-robot.ssp", validate=True)
    assert s.components["Diagnoser"].source == "resources/DiagnoserNative.fmu"
    assert "native C FMU" in (out / "report.md").read_text()


def test_isolated_and_in_process_runs_agree(toy_fmus):
    """The FMU host process (default) changes where the FMUs run, not what they compute."""
    with CoSimulation(toy_system(toy_fmus), sequence=["G", "Int"]) as a, \
            CoSimulation(toy_system(toy_fmus), sequence=["G", "Int"], isolate=False) as b:
        for order in ("gauss-seidel", "jacobi"):
            ra, rb = a.run(0.5, 0.01, order=order), b.run(0.5, 0.01, order=order)
            assert np.array_equal(ra.data, rb.data) and ra.logs == rb.logs
        with pytest.raises(CosimError, match=r"fmi2DoStep failed with status DISCARD in macro step 20") as ea:
            a.run(0.5, 0.01, parameters={"Int.fail_at": 0.2})
        with pytest.raises(CosimError) as eb:
            b.run(0.5, 0.01, parameters={"Int.fail_at": 0.2})
        assert str(ea.value) == str(eb.value) and ea.value.logs == eb.value.logs and ea.value.component == "Int"

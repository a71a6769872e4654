"""The pythonfmu FMUs of fmu_src/: really built (conftest ``fmu_dir``), really run by FMPy."""

import csv
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from _env import clean_env  # tests/_env.py
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from fdi.design import design_bank
from fdi.evaluation import OnlineDiagnoser
from fdi.fmi.build import discover
from fdi.fmi.log import logging_callbacks, release_callbacks
from fdi.fmi.replay import diagnoser_inputs
from fdi.fmi.slave import unit_of
from fdi.model import (
    INPUT_NAMES,
    PAPER_TORQUES,
    STATE_NAMES,
    OperatingPoint,
    Robot,
    RobotParams,
    linearize,
)
from fdi.simulation import Scenario, parse_faults, simulate

TABLE = {  # the shared interface table of HELPERS.md: inputs, outputs, parameters
    "RobotPlant": (INPUT_NAMES, STATE_NAMES,
                   ("X0", "Y0", "phi0", "VX0", "VY0", "Vphi0", "Rw", "M", "R", "Io", "IQ", "beta", "K", "h")),
    "Diagnoser": (STATE_NAMES + INPUT_NAMES, ("r1", "r2", "r3", "fault1", "fault2", "fault3", "fault_detected")
                  + tuple(f"{n}{i}{e}" for n, e in (("rho", ""), ("rho", "_low"), ("rho", "_high"), ("sized", ""))
                          for i in (1, 2, 3)),
                  ("op_phi", "op_VX", "op_VY", "op_tau1", "op_tau2", "op_tau3", "op_equilibrium", "Rw", "M", "R",
                   "Io", "IQ", "beta", "K", "pole1", "pole2", "pole3", "pole4", "window", "threshold", "h",
                   "X0", "Y0", "phi0", "VX0", "VY0", "Vphi0", "decoupled")),
    "FaultInjection": (("tau1_cmd", "tau2_cmd", "tau3_cmd"), INPUT_NAMES,
                       ("fault_time1", "fault_time2", "fault_time3", "severity1", "severity2", "severity3", "h")),
    "SensorNoise": (tuple(n + "_true" for n in STATE_NAMES), STATE_NAMES,
                    ("variance", "seed", "h") + tuple(n + "_fault" for n in STATE_NAMES)
                    + tuple(n + "_fault_time" for n in STATE_NAMES) + tuple(n + "_fault_size" for n in STATE_NAMES)),
    "Supervisor": (("fault_detected",) + STATE_NAMES + tuple(f"{n}{i}" for n in ("fault", "sized", "rho")
                                                             for i in (1, 2, 3)), INPUT_NAMES + ("action", "reason"),
                   ("tau1_ref", "tau2_ref", "tau3_ref", "stop", "stop_delay", "trajectory", "stop_mode", "tau_max",
                    "wn", "zeta", "Rw", "M", "R", "Io", "IQ", "beta", "K", "h", "on_fault")),
}
H = 1e-3


class Unit:
    """One FMU instance driven through FMPy's FMU2Slave, with its log messages captured."""

    def __init__(self, path, name="instance", unzipdir=None):
        self.md = read_model_description(str(path))
        self.dir = unzipdir or extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}
        self.messages = []
        self.callbacks = logging_callbacks(self.messages)   # safe with FMPy's global logger proxy
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.initialized = False

    def log_text(self):
        return "\n".join(m for _, m in self.messages)

    def set(self, **values):
        for name, v in values.items():
            if self.type[name] == "Boolean":
                self.fmu.setBoolean([self.vr[name]], [bool(v)])
            elif self.type[name] == "Integer":
                self.fmu.setInteger([self.vr[name]], [int(v)])
            else:
                self.fmu.setReal([self.vr[name]], [float(v)])

    def set_reals(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], [float(v) for v in values])

    def reals(self, names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def booleans(self, names):
        return np.array(self.fmu.getBoolean([self.vr[n] for n in names]), dtype=bool)

    def init(self, **params):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(**params)
        self.fmu.exitInitializationMode()
        self.initialized = True

    def free(self):
        """Terminate (if initialised) and free the instance."""
        try:
            if self.initialized:
                self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            release_callbacks(self.callbacks)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.free()


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {name: fmu_dir / f"{name}.fmu" for name in discover()}


def test_every_fmu_of_the_table_is_discovered_and_built(fmus):
    assert set(TABLE) <= set(fmus)
    for path in fmus.values():
        assert path.is_file()


@pytest.mark.parametrize("name", sorted(TABLE))
def test_fmu_validates_and_follows_the_interface_table(fmus, name):
    assert validate_fmu(str(fmus[name])) == []
    md = read_model_description(str(fmus[name]), validate=True)
    by = {v.name: v for v in md.modelVariables}
    inputs, outputs, params = TABLE[name]
    assert [v.name for v in md.modelVariables if v.causality == "input"] == list(inputs)
    assert set(outputs) <= {v.name for v in md.modelVariables if v.causality == "output"}
    assert [v.name for v in md.modelVariables if v.causality == "parameter"] == list(params)
    for v in md.modelVariables:
        assert "." not in v.name
        unit = unit_of(v.description)  # every description ends with its unit
        if v.type == "Real":
            assert v.unit == unit
        else:
            assert unit is None
        if v.type in ("Boolean", "String"):
            assert v.variability in ("discrete", "fixed", "tunable")
        if v.causality in ("input", "parameter"):
            assert v.start is not None
        else:
            assert v.start is None and v.initial in (None, "calculated")
        if v.causality == "parameter":
            assert v.variability in ("fixed", "tunable")
        if v.causality == "output":  # the plant's state is continuous; the other blocks are sampled
            assert v.variability == ("continuous" if name == "RobotPlant" else "discrete")
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in md.modelVariables
                                                              if v.causality == "output"}
    with zipfile.ZipFile(fmus[name]) as z:
        doc = z.read("documentation/index.html").decode()
        files = z.namelist()
    assert "resources/fdi/model.py" in files and "resources/fdi/evaluation.py" in files
    assert "Step convention" in doc and "What it needs at run time" in doc and 'id="requirements"' in doc
    flat = " ".join(doc.split())
    assert "CPython 3.10 or newer" in flat and "pythonfmu 0.7.0 (<code>resources/pythonfmu</code>" in flat
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False  # a constant multiple of h
    for n in by:
        assert f"<td>{n}</td>" in doc


def _read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip('"') for h in rows[0]]
    data = {h: [] for h in header}
    for row in rows[1:]:
        for h, v in zip(header, row):
            data[h].append({"True": 1.0, "False": 0.0}.get(v, None) if v in ("True", "False") else float(v))
    return {h: np.array(v) for h, v in data.items()}


CLI_INPUTS = {  # constant input rows for `fmpy simulate --input-file`
    "RobotPlant": dict(zip(INPUT_NAMES, PAPER_TORQUES)),
    "Diagnoser": dict(zip(STATE_NAMES + INPUT_NAMES, (0, 0, 0, 0.02, 0, 0) + PAPER_TORQUES)),
    "FaultInjection": dict(zip(("tau1_cmd", "tau2_cmd", "tau3_cmd"), PAPER_TORQUES)),
    "SensorNoise": dict(zip([n + "_true" for n in STATE_NAMES], (1, 2, 0.5, 0.02, 0, 0))),
    "Supervisor": {"fault_detected": 0},
}


@pytest.mark.parametrize("name", sorted(TABLE))
def test_fmu_runs_alone_under_the_fmpy_command_line(fmus, name, tmp_path):
    if name not in fmus:
        pytest.skip(f"{name} not built")
    inputs = CLI_INPUTS[name]
    with open(tmp_path / "in.csv", "w") as f:
        f.write(",".join(["time"] + list(inputs)) + "\n")
        for t in (0.0, 1.0):
            f.write(",".join([repr(t)] + [repr(float(v)) for v in inputs.values()]) + "\n")
    out = tmp_path / "out.csv"
    # a fresh interpreter without this checkout on its path: the FMU runs its bundled fdi
    proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmus[name]), "--input-file",
                           str(tmp_path / "in.csv"), "--stop-time", "0.02", "--output-interval", repr(H),
                           "--output-file", str(out)], check=False, capture_output=True, text=True,
                          timeout=120, cwd=tmp_path, env=clean_env(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = _read_csv(out)
    assert len(res["time"]) == 21
    for o in TABLE[name][1]:
        assert np.all(np.isfinite(res[o]))
    if name == "RobotPlant":  # the recorded state at t_k is x_k of the reference RK4 loop
        robot, x = Robot(), OperatingPoint.paper().state()
        for k in range(21):
            got = np.array([res[n][k] for n in STATE_NAMES])
            np.testing.assert_allclose(got, x, rtol=0, atol=1e-15)
            x = robot.rk4_step(x, np.array(PAPER_TORQUES), H)


def _held_reference(name, inputs, n_rows, n):
    """What the FMU must output at rows 1..n_rows of an FMPy run stepping n h with constant ``inputs`` (the engine's
    objects stepped n samples per row)."""
    from fdi.evaluation import SensorNoise
    if name == "RobotPlant":
        robot, x, out = Robot(), OperatingPoint.paper().state(), []
        for _ in range(n_rows):
            for _ in range(n):
                x = robot.rk4_step(x, np.array(PAPER_TORQUES), H)
            out.append(x)
        return dict(zip(STATE_NAMES, np.array(out).T))
    if name == "Diagnoser":
        sc = Scenario()
        d = OnlineDiagnoser(design_bank(linearize(sc.point, sc.diagnoser_params)).discretize(H), sc.window,
                            sc.threshold, sc.initial_state())
        y, u = np.array([inputs[k] for k in STATE_NAMES]), np.array([inputs[k] for k in INPUT_NAMES])
        out, started = [], False
        for _ in range(n_rows):
            for _ in range(n):
                if started:
                    d.advance(y, u)
                rnorm, _ = d.evaluate(y)
                started = True
            out.append(rnorm)
        return dict(zip(("r1", "r2", "r3"), np.array(out).T))
    if name == "SensorNoise":
        x = np.array([inputs[n_ + "_true"] for n_ in STATE_NAMES])
        v = SensorNoise(1e-6, 0).block(n_rows * n)[n - 1::n]
        return dict(zip(STATE_NAMES, (x + v).T))
    if name == "FaultInjection":
        return {k: np.full(n_rows, inputs[k + "_cmd"]) for k in INPUT_NAMES}
    return {k: np.full(n_rows, v) for k, v in zip(INPUT_NAMES, PAPER_TORQUES)}  # Supervisor, no fault


@pytest.mark.parametrize("name", sorted(TABLE))
def test_fmpy_simulate_with_only_an_input_file_and_a_stop_time_gives_the_right_answer(fmus, name, tmp_path):
    """FMPy steps at the DefaultExperiment's 1 ms doubled until at most 1000 steps: 8 ms for 5 s, i.e. n = 8
    samples per step with the inputs held; every row is what the engine's objects give."""
    inputs = CLI_INPUTS[name]
    with open(tmp_path / "in.csv", "w") as f:
        f.write(",".join(["time"] + list(inputs)) + "\n")
        for t in (0.0, 5.0):
            f.write(",".join([repr(t)] + [repr(float(v)) for v in inputs.values()]) + "\n")
    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmus[name]), "--input-file",
                           str(tmp_path / "in.csv"), "--stop-time", "5", "--output-file", str(out)], check=False,
                          capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=clean_env(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "[ERROR]" not in proc.stdout
    res = _read_csv(out)
    np.testing.assert_allclose(res["time"], np.arange(626) * 0.008, rtol=0, atol=1e-12)
    expected = _held_reference(name, inputs, 625, 8)
    for k, v in expected.items():
        np.testing.assert_allclose(res[k][1:], v, rtol=1e-12, atol=1e-15, err_msg=k)


def test_fmpy_simulate_at_a_step_that_is_no_multiple_of_h_fails_with_the_reason(fmus, tmp_path):
    """Without --debug-logging: the reason is in the output, the exit status is not 0."""
    proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmus["Diagnoser"]), "--stop-time", "0.1",
                           "--output-interval", "0.0015", "--output-file", str(tmp_path / "out.csv")], check=False,
                          capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=clean_env(tmp_path))
    assert proc.returncode != 0
    assert ("[ERROR] Diagnoser 'Diagnoser': do_step failed: communication step size 0.0015 s at t = 0 s is not a "
            "whole multiple of the sample time h = 0.001 s") in proc.stdout, proc.stdout + proc.stderr
    assert "Segmentation" not in proc.stderr


def test_impossible_design_under_the_fmpy_command_line_names_the_reason(fmus, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmus["Diagnoser"]), "--start-values",
                           "h", "0", "--stop-time", "0.01", "--debug-logging", "--output-file",
                           str(tmp_path / "out.csv")], check=False, capture_output=True, text=True, timeout=120,
                          cwd=tmp_path,
                          env=clean_env(tmp_path))
    assert proc.returncode != 0
    assert ("Diagnoser 'Diagnoser': exit_initialization_mode failed: h (sample time) must be greater than 0.0; "
            "got 0.0") in proc.stdout
    assert "Segmentation" not in proc.stderr and proc.returncode > 0  # an orderly failure, not a crash


def test_plant_reproduces_rk4_step(fmus):
    with Unit(fmus["RobotPlant"], "plant") as plant:
        x0 = np.array([0.1, -0.2, 0.3, 0.02, -0.01, 0.05])
        plant.init(**dict(zip(("X0", "Y0", "phi0", "VX0", "VY0", "Vphi0"), x0)))
        robot, x = Robot(), x0.copy()
        np.testing.assert_array_equal(plant.reals(STATE_NAMES), x0)  # outputs before the first step: x0
        for k in range(300):
            u = np.array(PAPER_TORQUES) * (1 + 0.5 * np.sin(0.02 * k)) + 0.01 * np.cos([0.1 * k, 0.2 * k, 0.3 * k])
            plant.set_reals(INPUT_NAMES, u)
            plant.fmu.doStep(k * H, H)
            x = robot.rk4_step(x, u, H)
            np.testing.assert_allclose(plant.reals(STATE_NAMES), x, rtol=1e-12, atol=1e-15)


def test_plant_parameters_are_tunable(fmus):
    with Unit(fmus["RobotPlant"], "plant") as plant:
        plant.init()
        x = plant.reals(STATE_NAMES)
        plant.set_reals(INPUT_NAMES, PAPER_TORQUES)
        plant.set(M=6.0)
        plant.fmu.doStep(0.0, H)
        ref = Robot(RobotParams(M=6.0)).rk4_step(x, np.array(PAPER_TORQUES), H)
        np.testing.assert_allclose(plant.reals(STATE_NAMES), ref, rtol=1e-12, atol=1e-15)


@pytest.fixture(scope="module")
def recorded():
    """A recorded `fdi simulate` run: fault on actuator 1 at 0.3 s, stop 0.2 s after the first flag."""
    return simulate(Scenario(faults=parse_faults("1", time=0.3), duration=0.7))


def _reference_diagnoser(res, **kw):
    sc = res.scenario
    disc = design_bank(linearize(sc.point, sc.diagnoser_params)).discretize(sc.h)
    return OnlineDiagnoser(disc, sc.window, sc.threshold, sc.initial_state(), **kw)


def _run_diagnoser(unit, res):
    """The recorded run through a diagnoser FMU: y_k with u_{k-1}, as in the closed loop (fdi.fmi.replay)."""
    R, F = np.zeros((len(res.t), 3)), np.zeros((len(res.t), 4), dtype=bool)
    inputs = diagnoser_inputs(res.y, res.u_cmd)
    for k in range(len(res.t)):
        unit.set_reals(STATE_NAMES + INPUT_NAMES, inputs[k])
        unit.fmu.doStep(k * H, H)
        R[k] = unit.reals(("r1", "r2", "r3"))
        F[k] = unit.booleans(("fault1", "fault2", "fault3", "fault_detected"))
    return R, F


def test_diagnoser_reproduces_online_diagnoser(fmus, recorded):
    res = recorded
    ref = _reference_diagnoser(res)
    Rref, Fref = np.zeros((len(res.t), 3)), np.zeros((len(res.t), 3), dtype=bool)
    for k in range(len(res.t)):
        Rref[k], Fref[k] = ref.step(res.y[k], res.u_cmd[k])
    with Unit(fmus["Diagnoser"], "diag") as unit:
        unit.init()
        np.testing.assert_array_equal(unit.reals(("r1", "r2", "r3")), 0.0)
        R, F = _run_diagnoser(unit, res)
    assert Fref[:, 0].any() and not Fref[:, 1:].any()  # the scenario isolates fault 1 and nothing else
    np.testing.assert_allclose(R, Rref, rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(F[:, :3], Fref)
    np.testing.assert_array_equal(F[:, 3], Fref.any(axis=1))
    # and the compiled engine's record agrees (its arithmetic order differs slightly)
    np.testing.assert_allclose(R, res.rnorm, rtol=1e-9, atol=1e-15)


def test_diagnoser_equilibrium_design_point(fmus, recorded):
    """op_equilibrium designs at the equilibrium torques of (op_phi, op_VX, op_VY)."""
    res = recorded.scenario.with_(point=OperatingPoint(0.5, 0.0, 0.02), faults=(), duration=0.05)
    res = simulate(res)
    ref = _reference_diagnoser(res)
    with Unit(fmus["Diagnoser"], "diag") as unit:
        unit.init(op_phi=0.5, op_VX=0.0, op_VY=0.02, op_equilibrium=True, phi0=0.5, VX0=0.0, VY0=0.02)
        R, _ = _run_diagnoser(unit, res)
    Rref = np.array([ref.step(res.y[k], res.u_cmd[k])[0] for k in range(len(res.t))])
    np.testing.assert_allclose(R, Rref, rtol=1e-12, atol=1e-18)


def test_same_fmu_twice_in_one_process_reset_and_reinstantiate(fmus, recorded):
    res = recorded
    a, b = Unit(fmus["Diagnoser"], "a"), Unit(fmus["Diagnoser"], "b")
    try:
        a.init()
        b.init()
        Ra, Fa = np.zeros((len(res.t), 3)), np.zeros((len(res.t), 4), dtype=bool)
        Rb, Fb = Ra.copy(), Fa.copy()
        inputs = diagnoser_inputs(res.y, res.u_cmd)
        for k in range(len(res.t)):  # interleaved: the two instances share nothing
            for u, R, F in ((a, Ra, Fa), (b, Rb, Fb)):
                u.set_reals(STATE_NAMES + INPUT_NAMES, inputs[k])
                u.fmu.doStep(k * H, H)
                R[k], F[k] = u.reals(("r1", "r2", "r3")), u.booleans(("fault1", "fault2", "fault3",
                                                                       "fault_detected"))
        np.testing.assert_array_equal(Ra, Rb)
        np.testing.assert_array_equal(Fa, Fb)
        a.fmu.reset()
        a.init()
        R2, F2 = _run_diagnoser(a, res)
        np.testing.assert_array_equal(R2, Ra)
        np.testing.assert_array_equal(F2, Fa)
    finally:
        a.free()
        b.free()
    with Unit(fmus["Diagnoser"], "c") as c:
        c.init()
        R3, F3 = _run_diagnoser(c, res)
    np.testing.assert_array_equal(R3, Ra)
    np.testing.assert_array_equal(F3, Fa)


@pytest.mark.parametrize("name,variable", [("Diagnoser", "VX"), ("Diagnoser", "tau2"), ("RobotPlant", "tau3")])
def test_non_finite_input_is_an_error_status_with_a_log_message(fmus, name, variable):
    with Unit(fmus[name], "u") as unit:
        unit.init()
        unit.fmu.doStep(0.0, H)
        outputs = [v.name for v in unit.md.modelVariables if v.causality == "output" and v.type == "Real"]
        before = unit.reals(outputs)
        unit.set(**{variable: float("nan")})
        with pytest.raises(FMICallException, match="discard"):
            unit.fmu.doStep(H, H)
        assert f"input {variable} = nan at t = 0.001 s is not finite" in unit.log_text()
        assert any(status == 3 for status, _ in unit.messages)  # logged with status error
        np.testing.assert_array_equal(unit.reals(outputs), before)  # no garbage
        unit.set(**{variable: float("inf")})
        with pytest.raises(FMICallException):
            unit.fmu.doStep(H, H)
        assert f"input {variable} = inf" in unit.log_text()


def test_fixed_parameters_cannot_change_after_initialisation(fmus):
    with Unit(fmus["Diagnoser"], "d") as unit:
        unit.init()
        unit.set(h=2 * H, op_equilibrium=True)
        log = unit.log_text()
        assert "h is a fixed parameter and cannot change after initialisation (value 0.002 ignored" in log
        assert "op_equilibrium is a fixed parameter" in log
        assert unit.reals(("h",))[0] == H and not unit.booleans(("op_equilibrium",))[0]
        unit.fmu.doStep(0.0, H)  # still designed and discretised at h
        unit.fmu.reset()
        unit.fmu.setupExperiment(startTime=0.0)
        unit.fmu.enterInitializationMode()
        unit.set(h=2 * H)  # after a reset the parameter can be set again
        unit.fmu.exitInitializationMode()
        unit.fmu.doStep(0.0, 2 * H)
        assert unit.reals(("h",))[0] == 2 * H


def test_diagnoser_takes_whole_multiples_of_h_and_refuses_other_steps(fmus, recorded):
    """do_step(t, n h) = n samples with the inputs held; any other step is refused with the reason."""
    assert read_model_description(str(fmus["Diagnoser"])).coSimulation.canHandleVariableCommunicationStepSize is False
    res = recorded
    inputs = diagnoser_inputs(res.y, res.u_cmd)
    ref = _reference_diagnoser(res)
    n, y_prev = 4, None
    with Unit(fmus["Diagnoser"], "d") as unit:
        unit.init()
        for k in range(0, len(res.t) - n, n):
            unit.set_reals(STATE_NAMES + INPUT_NAMES, inputs[k])
            unit.fmu.doStep(k * H, n * H)
            y, u = inputs[k][:6], inputs[k][6:]
            for _ in range(n):  # the engine's objects, the inputs of sample k held over the n samples
                if y_prev is not None:
                    ref.advance(y_prev, u)
                rnorm, flags = ref.evaluate(y)
                y_prev = y
            np.testing.assert_allclose(unit.reals(("r1", "r2", "r3")), rnorm, rtol=1e-12, atol=1e-18)
            np.testing.assert_array_equal(unit.booleans(("fault1", "fault2", "fault3")), flags)
        with pytest.raises(FMICallException, match="fatal"):
            unit.fmu.doStep(len(res.t) * H, 1.5 * H)
        assert ("communication step size 0.0015 s at t = 0.7 s is not a whole multiple of the sample time "
                "h = 0.001 s") in unit.log_text()
        assert any(status == 3 for status, _ in unit.messages)


@pytest.mark.parametrize("params,reason", [
    ({"h": 0.0}, "h (sample time) must be greater than 0.0; got 0.0"),
    ({"h": -1e-3}, "h (sample time) must be greater than 0.0"),
    ({"pole2": float("nan")}, "poles must be finite"),
    ({"M": -1.0}, "robot parameter M must be positive; got -1.0"),
    ({"window": 0.0}, "window must be greater than 0.0"),
    ({"threshold": -1.0}, "threshold must be greater than 0.0"),
])
def test_impossible_design_fails_initialisation_with_the_reason_in_the_log(fmus, params, reason):
    with Unit(fmus["Diagnoser"], "bad") as unit:
        unit.fmu.setupExperiment(startTime=0.0)
        unit.fmu.enterInitializationMode()
        unit.set(**params)
        with pytest.raises(FMICallException):
            unit.fmu.exitInitializationMode()
        assert "exit_initialization_mode failed" in unit.log_text()
        assert reason in unit.log_text()


def test_host_survives_repeated_failures(fmus, recorded):
    """pythonfmu 0.7 mishandles references after a failing callback; the slaves compensate."""
    import gc
    for i in range(10):
        unit = Unit(fmus["Diagnoser"], f"bad{i}")
        unit.fmu.setupExperiment(startTime=0.0)
        unit.fmu.enterInitializationMode()
        unit.set(h=0.0)
        with pytest.raises(FMICallException):
            unit.fmu.exitInitializationMode()
        if i % 2:  # a reset after the failure gives a fresh, working instance
            unit.fmu.reset()
            gc.collect()
            unit.init()
            unit.fmu.doStep(0.0, H)
            unit.fmu.terminate()
        unit.fmu.freeInstance()
        gc.collect()
    with Unit(fmus["Diagnoser"], "good") as unit:
        unit.init()
        R, _ = _run_diagnoser(unit, recorded)
        assert np.all(np.isfinite(R))
    gc.collect()
    # the compensation is exact: every slave is gone once its instance is freed (no leak)
    assert not [o for o in gc.get_objects() if type(o).__name__ == "Diagnoser"]


def test_fault_injection_follows_fault_injector(fmus):
    from fdi.evaluation import Fault, FaultInjector
    faults = (Fault(1, 0.01, 1.0), Fault(3, 0.0135, 0.4))  # several at once, one between two samples
    ref = FaultInjector(faults, H)
    with Unit(fmus["FaultInjection"], "fi") as unit:
        unit.init(fault_time1=0.01, severity1=1.0, fault_time3=0.0135, severity3=0.4)
        for k in range(30):
            u = np.array(PAPER_TORQUES) * (1 + 0.1 * k)
            unit.set_reals(("tau1_cmd", "tau2_cmd", "tau3_cmd"), u)
            unit.fmu.doStep(k * H, H)
            np.testing.assert_array_equal(unit.reals(INPUT_NAMES), ref.apply(k, u))


@pytest.mark.parametrize("name,params,reason", [
    ("FaultInjection", {"severity2": 1.5}, "severity of actuator 2 must be in [0.0, 1.0]; got 1.5"),
    ("FaultInjection", {"fault_time1": float("nan")}, "fault time of actuator 1 must be a finite number"),
    ("SensorNoise", {"seed": -3}, "seed must be a non-negative integer; got -3"),
    ("SensorNoise", {"variance": -1.0}, "noise variance must be at least 0.0; got -1.0"),
    ("Supervisor", {"stop_delay": -0.1}, "stop_delay must be at least 0.0; got -0.1"),
    ("RobotPlant", {"IQ": 0.0}, "robot parameter IQ must be positive; got 0.0"),
    ("RobotPlant", {"phi0": float("inf")}, "parameter phi0 = inf"),
])
def test_invalid_parameters_fail_initialisation_with_the_reason_in_the_log(fmus, name, params, reason):
    with Unit(fmus[name], "bad") as unit:
        unit.fmu.setupExperiment(startTime=0.0)
        unit.fmu.enterInitializationMode()
        unit.set(**params)
        with pytest.raises(FMICallException):
            unit.fmu.exitInitializationMode()
        assert f"{name} 'bad': exit_initialization_mode failed" in unit.log_text()
        assert reason in unit.log_text()


def test_sensor_noise_draws_the_engine_stream(fmus):
    from fdi.evaluation import SensorNoise
    with Unit(fmus["SensorNoise"], "noise") as unit:
        x = np.array([1.0, 2.0, 0.5, 0.02, 0.0, 0.0])
        unit.init(seed=7, variance=4e-6, **{n + "_true": v for n, v in zip(STATE_NAMES, x)})
        np.testing.assert_array_equal(unit.reals(STATE_NAMES), x)  # before the first step: no noise
        got = []
        for k in range(50):
            unit.fmu.doStep(k * H, H)
            got.append(unit.reals(STATE_NAMES) - x)
        block = SensorNoise(4e-6, 7).block(50)  # what fdi simulate draws up front
        np.testing.assert_allclose(np.array(got), block, rtol=0, atol=1e-15)
        unit.fmu.reset()
        unit.init(seed=7, variance=4e-6)
        unit.set_reals([n + "_true" for n in STATE_NAMES], x)
        unit.fmu.doStep(0.0, H)
        np.testing.assert_array_equal(unit.reals(STATE_NAMES) - x, got[0])  # reset restarts the stream


@pytest.mark.parametrize("stop", [True, False])
def test_supervisor_follows_the_engine_supervisor(fmus, stop):
    from fdi.evaluation import Supervisor
    ref = Supervisor(PAPER_TORQUES, H, stop=stop, delay=0.005)
    with Unit(fmus["Supervisor"], "sup") as unit:
        unit.init(stop=stop, stop_delay=0.005)
        np.testing.assert_array_equal(unit.reals(INPUT_NAMES), PAPER_TORQUES)
        for k in range(20):
            flag = 7 <= k <= 9 or k >= 15  # the input may drop again: the stop is latched
            unit.set(fault_detected=flag)
            unit.fmu.doStep(k * H, H)
            expected = ref.command(k, flag)
            np.testing.assert_array_equal(unit.reals(INPUT_NAMES), expected)
            assert unit.booleans(("stopped",))[0] == (stop and k >= 12)


def test_all_five_fmus_in_one_process_reproduce_fdi_simulate(fmus, recorded):
    """Gauss-Seidel along the signal flow (the HELPERS.md step convention), as the master does.

    pythonfmu issue #228: several different pythonfmu FMUs in one process.
    """
    res = recorded
    sc = res.scenario
    u = {n: Unit(fmus[n], n.lower()) for n in TABLE}
    plant, noise, diag, sup, inj = (u[n] for n in ("RobotPlant", "SensorNoise", "Diagnoser", "Supervisor",
                                                   "FaultInjection"))
    try:
        plant.init()
        noise.init(seed=sc.seed, variance=sc.noise_variance)
        diag.init()
        sup.init()
        f = sc.faults[0]
        inj.init(**{f"fault_time{f.actuator}": f.time, f"severity{f.actuator}": f.severity})
        N = len(res.t)
        X, Y, R, UC, UA = (np.zeros((N, k)) for k in (6, 6, 3, 3, 3))
        flags = np.zeros((N, 3), dtype=bool)
        u_prev = sup.reals(INPUT_NAMES)
        for k in range(N):
            t = k * H
            X[k] = plant.reals(STATE_NAMES)
            noise.set_reals([n + "_true" for n in STATE_NAMES], X[k])
            noise.fmu.doStep(t, H)
            Y[k] = noise.reals(STATE_NAMES)
            diag.set_reals(STATE_NAMES + INPUT_NAMES, np.concatenate([Y[k], u_prev]))
            diag.fmu.doStep(t, H)
            R[k], flags[k] = diag.reals(("r1", "r2", "r3")), diag.booleans(("fault1", "fault2", "fault3"))
            sup.set(fault_detected=flags[k].any())
            sup.fmu.doStep(t, H)
            UC[k] = u_prev = sup.reals(INPUT_NAMES)
            inj.set_reals(("tau1_cmd", "tau2_cmd", "tau3_cmd"), UC[k])
            inj.fmu.doStep(t, H)
            UA[k] = inj.reals(INPUT_NAMES)
            plant.set_reals(INPUT_NAMES, UA[k])
            plant.fmu.doStep(t, H)
    finally:
        for unit in u.values():
            unit.free()
    latch = [int(np.argmax(flags[:, i])) if flags[:, i].any() else None for i in range(3)]
    assert latch == res.latch_steps
    assert res.latch_steps[0] is not None and res.stop_step is not None
    np.testing.assert_array_equal(UC, res.u_cmd)
    np.testing.assert_array_equal(UA, res.u_applied)
    # same RK4 code and noise stream; the compiled engine's arithmetic differs in the last bits
    np.testing.assert_allclose(X, res.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Y, res.y, rtol=1e-12, atol=1e-15)
    # the diagnoser reads u of step k-1 and completes sample k-1 with it before evaluating y_k: the filters see
    # each measurement with its own command, through the stop too
    np.testing.assert_allclose(R, res.rnorm, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("name", sorted(TABLE))
def test_do_step_before_initialisation_is_an_error_not_a_crash(fmus, name):
    with Unit(fmus[name], "early") as unit:
        with pytest.raises(FMICallException, match="discard"):
            unit.fmu.doStep(0.0, H)
        assert "do_step before initialisation" in unit.log_text()
        unit.init()
        unit.fmu.doStep(0.0, H)

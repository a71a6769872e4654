"""Plant-swap validation (fdi.studies.plantswap, fdi validate) on FMUs really built and co-simulated.

The campaigns here are short (fault at 1 s, 2.2 s runs, which still covers the 1 s wrong-flag
horizon of the verdict) and mostly without the partial failures, to keep the suite quick.
"""

import json
import re

import numpy as np
import pytest
from _plantfmu import build_plant_fmu, contract_variables

from fdi.cli import main
from fdi.fmi.contract import PlantContractError
from fdi.model import OperatingPoint
from fdi.plants import HiFi, HiFiPlant, LinearPlant
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.plantswap import (
    PlantSwapError,
    parse_plant_parameters,
    standard_campaign,
    validate_plant,
)

T_FAULT, DURATION = 1.0, 2.2
SHORT = ["--fault-time", str(T_FAULT), "--duration", str(DURATION)]
BASE = Scenario(duration=DURATION)
HIFI_DEFAULTS = HiFi(M_factor=1.2, IQ_factor=1.1, beta_factor=1.05, actuator_lag=0.003, coulomb=0.001)


def report(out):
    return json.loads((out / "report.json").read_text())


def by_name(rep):
    return {s["name"]: s for s in rep["scenarios"]}


@pytest.fixture(scope="module")
def hifi_report(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("hifi")
    rep = validate_plant(fmu_dir / "RobotPlantHiFi.fmu", out, base=BASE, fault_time=T_FAULT, severities=(),
                         fmu_dir=fmu_dir)
    return rep, out


def test_campaign_is_the_standard_one():
    names = [n for n, _ in standard_campaign(severities=(0.5, 0.25), seeds=(0, 1))]
    assert len(names) == 2 * 13
    assert names[:7] == ["fault-free seed=0", "fault 1 seed=0", "fault 2 seed=0", "fault 3 seed=0",
                         "fault 1+2 seed=0", "fault 1+3 seed=0", "fault 2+3 seed=0"]
    sc = dict(standard_campaign())["partial 2 rho=0.25"]
    assert [(f.actuator, f.time, f.severity) for f in sc.faults] == [(2, 2.0, 0.25)] and sc.duration == 4.0


@pytest.mark.parametrize("name", ["RobotPlantLinear", "RobotPlantHiFi"])
def test_shipped_plants_are_valid_fmus_that_fit_the_contract(fmu_dir, name):
    from fmpy.validation import validate_fmu

    from fdi.fmi.contract import check_plant
    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []
    rep = check_plant(fmu_dir / f"{name}.fmu")
    assert rep.ok and rep.warnings == []
    assert set(rep.mapping) == {"tau1", "tau2", "tau3", "X", "Y", "phi", "VX", "VY", "Vphi", "X0", "Y0", "phi0",
                                "VX0", "VY0", "Vphi0", "Rw", "M", "R", "Io", "IQ", "beta", "K"}


def test_fdi_validate_without_plant_passes(fmu_dir, tmp_path, capsys):
    """The reference RobotPlant validates: exit 0, every scenario passes, both reports written."""
    out = tmp_path / "ref"
    rc = main(["validate", "--fmus", str(fmu_dir), "--out", str(out), "--severities", "0.5"] + SHORT)
    assert rc == 0, capsys.readouterr().out
    rep = report(out)
    assert rep["verdict"] == "PASS" and rep["complete"] and rep["passed"] == rep["planned"] == 10
    assert rep["plant"]["reference"] and rep["contract"]["ok"] and rep["contract"]["problems"] == []
    s = by_name(rep)
    assert s["fault-free"]["latch_times"] == {"1": None, "2": None, "3": None}
    assert s["fault-free"]["fault_free_margin"] < 0.5
    # docs/theory.md §5: complete failures isolated 17-28 ms after the fault (actuator 3 fastest)
    for name in ("fault 1", "fault 2", "fault 3"):
        assert 0.017 <= s[name]["isolation_delay"] <= 0.032
    assert s["fault 3"]["isolation_delay"] < s["fault 1"]["isolation_delay"]
    md = (out / "report.md").read_text()
    assert "**Verdict: PASS** (10 of 10 scenarios pass)" in md and "residuals_overview.png" in md
    assert (out / "residuals_overview.png").stat().st_size > 0
    assert (out / "scenarios" / "fault_1+2".replace("+", "_") / "summary.json").is_file()


def test_report_agrees_with_fdi_cosim(fmu_dir, hifi_report, tmp_path):
    """Each scenario of the report is the run `fdi cosim --plant` gives on its own."""
    rep, _ = hifi_report
    s = by_name(rep.as_dict())
    plant = str(fmu_dir / "RobotPlantHiFi.fmu")
    for name, faults in (("fault 1", "1"), ("fault 2+3", "2,3")):
        out = tmp_path / name.replace(" ", "_")
        assert main(["cosim", "--fmus", str(fmu_dir), "--plant", plant, "--faults", faults, "--out", str(out)]
                    + SHORT) == 0
        direct = json.loads((out / "summary.json").read_text())
        for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags",
                    "stopped", "peak_pre_fault", "peak_post_fault"):
            assert s[name][key] == direct[key], key


def test_hifi_plant_fmu_is_the_hifi_model(hifi_report):
    """The FMU campaign agrees with the reference engine on fdi.plants.HiFiPlant (FMU defaults): same latch
    times, same fault-free residual peak (the engines differ only in the filters' input at the stop instant)."""
    rep, _ = hifi_report
    s = by_name(rep.as_dict())
    assert rep.verdict == "PASS" and rep.ok, [(e["name"], e["reason"]) for e in rep.scenarios if not e["pass"]]
    for name, faults in (("fault-free", ""), ("fault 3", "3"), ("fault 1+2", "1,2")):
        sc = BASE.with_(faults=parse_faults(faults, T_FAULT))
        eng = simulate(sc, engine="reference", plant=HiFiPlant(hifi=HIFI_DEFAULTS))
        assert s[name]["latch_times"] == eng.summary["latch_times"]
        np.testing.assert_allclose(s[name]["peak_pre_fault"], eng.summary["peak_pre_fault"], rtol=1e-9)
    # the mismatch is visible: more fault-free residual than on the nominal plant, still below the threshold
    nominal = simulate(BASE).summary["peak_pre_fault"]
    assert max(s["fault-free"]["peak_pre_fault"]) > 1.2 * max(nominal)


def test_hifi_plant_that_false_alarms_fails_with_the_reason(fmu_dir, tmp_path, capsys):
    """30 % more viscous friction than designed for: the fault-free run false-alarms; exit 1, reason given."""
    out = tmp_path / "beta"
    rc = main(["validate", "--plant", str(fmu_dir / "RobotPlantHiFi.fmu"), "--fmus", str(fmu_dir), "--out", str(out),
               "--plant-param", "beta_factor=1.3", "--only", "fault-free,fault 2"] + SHORT)
    assert rc == 1
    rep = report(out)
    assert rep["verdict"] == "FAIL" and rep["plant"]["parameters"] == {"beta_factor": 1.3}
    ff = by_name(rep)["fault-free"]
    assert not ff["pass"] and ff["reason"].startswith("false alarm on [") and ff["false_alarms"]
    assert ff["fault_free_margin"] > 1
    assert (out / ff["dir"] / "residuals.png").is_file()      # failed scenarios get their own plot
    assert "FAIL: false alarm on" in (out / "report.md").read_text()


def test_linear_plant_decoupling_is_exact(fmu_dir, tmp_path):
    """On the linearised plant the generators are exact: without the stop, every healthy residual stays at
    the fault-free noise level for the whole run after the fault (while on the nonlinear plant they drift)."""
    rep = validate_plant("RobotPlantLinear", tmp_path / "lin", base=BASE.with_(stop=False), fault_time=T_FAULT,
                         severities=(0.5,), fmu_dir=fmu_dir)
    assert rep.ok
    s = by_name(rep.as_dict())
    noise = max(s["fault-free"]["peak_pre_fault"])
    eng = simulate(BASE.with_(stop=False, faults=parse_faults("1", T_FAULT)), engine="reference", plant=LinearPlant())
    assert s["fault 1"]["latch_times"] == eng.summary["latch_times"]
    np.testing.assert_allclose(s["fault 1"]["peak_post_fault"], eng.summary["peak_post_fault"], rtol=1e-9)
    for e in rep.scenarios:
        healthy = [i for i in (1, 2, 3) if i not in e["faulty"]]
        for i in healthy:
            # 1.5: the moving average of white noise over other 1.2 s stretches; measured <= 1.1
            assert e["peak_post_fault"][i - 1] < 1.5 * noise, (e["name"], i)
            assert e["latch_times"][str(i)] is None
    # the contrast, on the engine (cheap for a long run): without the stop, 4 s after a failure of actuator 3
    # the nonlinear robot has left the operating point and the healthy residuals cross the threshold
    long = Scenario(duration=7.0, stop=False, faults=parse_faults("3", 1.0))
    nl = simulate(long)
    lin = simulate(long, engine="reference", plant=LinearPlant())
    assert set(nl.summary["wrong_flags"]) == {"1", "2"}
    assert lin.summary["wrong_flags"] == {} and max(lin.summary["peak_post_fault"][:2]) < 1.5 * noise


def test_missing_output_is_rejected_before_anything_runs(tmp_path, fmu_dir, capsys):
    fmu = build_plant_fmu(tmp_path, "PsNoVphi", contract_variables(drop=("Vphi",)))
    out = tmp_path / "r"
    rc = main(["validate", "--plant", str(fmu), "--fmus", str(fmu_dir), "--out", str(out)] + SHORT)
    assert rc == 2
    assert "output Vphi [rad/s] (true state Vphi) is missing" in capsys.readouterr().err
    rep = report(out)
    assert rep["verdict"] == "REJECTED" and rep["scenarios"] == [] and rep["run"] == 0
    assert rep["contract"]["problems"] == ["output Vphi [rad/s] (true state Vphi) is missing"]
    assert "does **not** fit the contract" in (out / "report.md").read_text()


def test_output_declared_as_parameter_is_rejected(tmp_path, fmu_dir):
    fmu = build_plant_fmu(tmp_path, "PsXParam", contract_variables(
        change={"X": ("X", "parameter", "fixed", "true X [m]", "Real")}))
    with pytest.raises(PlantContractError, match=r"output X has causality 'parameter'; expected 'output'") as err:
        validate_plant(fmu, tmp_path / "r", base=BASE, fault_time=T_FAULT, fmu_dir=fmu_dir)
    assert err.value.problems == ["output X has causality 'parameter'; expected 'output'"]
    assert report(tmp_path / "r")["contract"]["problems"] == err.value.problems


PLANT_START = """
def exit_initialization_mode(self):
    from fdi.plants import NominalPlant
    self.plant = NominalPlant()
    self.s = self.plant.initial([self.{X}0, self.Y0, self.{phi}0, self.VX0, self.VY0, self.Vphi0])
    self.{X}, self.Y, self.{phi}, self.VX, self.VY, self.Vphi = list(self.s)
"""
NAN_PLANT_STEP = """
import math
u = [self.tau1, self.tau2, self.tau3]
self.s = self.plant.step(self.s, u, dt)
x = list(self.s)
if 0.0 in u:            # a wheel that gets no torque (a complete failure, or the stop): NaN from now on
    self.broken = True
if self.broken:
    self.log(f"PsNanPlant: torque {u} at t = {t:.3f} s; outputs NaN", Fmi2Status.warning)
    x = [math.nan] * 6
self.X, self.Y, self.phi, self.VX, self.VY, self.Vphi = x
"""


def test_plant_that_outputs_nan_mid_run_is_reported_and_nothing_is_lost(tmp_path, fmu_dir, capsys):
    """A plant that turns to NaN when a wheel gets no torque: the fault-free run passes and stays in the
    report; every run that reaches the NaN is an error with the exact reason and the FMU logs."""
    fmu = build_plant_fmu(tmp_path, "PsNanPlant", contract_variables(), step=NAN_PLANT_STEP, init="self.broken = False",
                          methods=PLANT_START.format(X="X", phi="phi"), bundle_fdi=True)
    out = tmp_path / "nan"
    rc = main(["validate", "--plant", str(fmu), "--fmus", str(fmu_dir), "--out", str(out), "--severities", "none",
               "--only", "fault-free,fault 1,fault 2+3"] + SHORT)
    assert rc == 1
    rep = report(out)
    assert rep["verdict"] == "FAIL" and rep["complete"] and rep["errors"] == ["fault 1", "fault 2+3"]
    s = by_name(rep)
    assert s["fault-free"]["status"] == "pass" and (out / s["fault-free"]["dir"] / "summary.json").is_file()
    e = s["fault 1"]
    assert e["status"] == "error" and not e["pass"]
    # the complete failure zeroes tau1 at t = 1.0 s: the plant's output after that step is NaN, which the master
    # catches on the plant itself, before SensorNoise reads it
    assert e["reason"].startswith("co-simulation failed: component 'RobotPlant' (PsNanPlant.fmu): output X = nan, ")
    assert "at t = 1.001 s, after fmi2DoStep in macro step 1000 (t = 1 s)" in e["reason"]
    assert e["component"] == "RobotPlant" and "SensorNoise" not in e["reason"]
    logs = e["fmu_log"] + [line for log in e["fmu_logs"].values() for line in log]
    assert any("PsNanPlant: torque [-0.0, -0.05, 0.1] at t = 1.000 s; outputs NaN" in line for line in e["fmu_log"])
    assert not any("is not finite" in line for line in logs)
    md = (out / "report.md").read_text()
    assert "## Scenarios that failed to run" in md and "PsNanPlant: torque" in md and "FMU log of" in md


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the Diagnoser FMU sees the huge (finite) state first
def test_plant_that_fails_its_step_puts_its_log_in_the_report(tmp_path, fmu_dir):
    """An unstable setting (RK4 with h / T = 100) makes the hi-fi plant's state blow up once the torques change
    at the fault.  While it is still finite, the Diagnoser's residuals overflow first: the master stops there,
    names the Diagnoser's outputs and the huge (finite) input they came from; were the plant first, it would
    refuse the step (fmi2Discard) with the reason in its log, which the report carries."""
    rep = validate_plant("RobotPlantHiFi", tmp_path / "stiff", base=BASE, fault_time=T_FAULT, severities=(),
                         plant_parameters={"actuator_lag": 1e-5}, fmu_dir=fmu_dir, only=["fault 1"])
    assert rep.verdict == "FAIL" and not rep.ok
    e = rep.scenarios[0]
    assert e["status"] == "error"
    if e["component"] == "Diagnoser":
        assert re.search(r"output r1 = inf.* its Real inputs were finite, the largest SensorNoise\.\w+ = "
                         r"-?\d\.\d+e\+\d+", e["reason"]), e["reason"]
    else:
        assert e["component"] == "RobotPlant"
        assert "the state became non-finite over the step" in " ".join(e["fmu_log"])


def test_unknown_plant_parameter_is_an_error(tmp_path, fmu_dir):
    with pytest.raises(PlantSwapError, match=r"plant parameter 'friction' does not exist in RobotPlant.fmu; its "
                                             r"parameters are .*beta"):
        validate_plant(None, tmp_path / "p", base=BASE, fault_time=T_FAULT, fmu_dir=fmu_dir,
                       plant_parameters={"friction": 0.1})
    assert parse_plant_parameters("a=1,b=2.5,c=true") == {"a": 1, "b": 2.5, "c": True}
    with pytest.raises(PlantSwapError, match="not of the form NAME=VALUE"):
        parse_plant_parameters("a")


RENAMED_STEP = """
self.s = self.plant.step(self.s, [self.torque_1, self.torque_2, self.torque_3], dt)
self.pos_x, self.Y, self.heading, self.VX, self.VY, self.Vphi = list(self.s)
"""
RENAME = {"tau1": "torque_1", "tau2": "torque_2", "tau3": "torque_3", "X": "pos_x", "phi": "heading",
          "X0": "pos_x0", "phi0": "heading0"}


def test_renamed_plant_runs_through_a_mapping(tmp_path, fmu_dir):
    """A plant named differently fits with --map (or an .ssm) and gives the reference plant's results."""
    variables = contract_variables(rename=RENAME, drop=("M",))
    fmu = build_plant_fmu(tmp_path, "PsRenamed", variables, step=RENAMED_STEP,
                          methods=PLANT_START.format(X="pos_x", phi="heading"), bundle_fdi=True)
    out = tmp_path / "renamed"
    with pytest.raises(PlantContractError, match="input tau1 .* is missing"):
        validate_plant(fmu, out, base=BASE, fault_time=T_FAULT, fmu_dir=fmu_dir)
    ssm = tmp_path / "plant.ssm"
    ssm.write_text('<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping" '
                   'version="1.0">' + "".join(f'<ssm:MappingEntry source="{k}" target="{v}"/>'
                                              for k, v in RENAME.items()) + "</ssm:ParameterMapping>")
    rc = main(["validate", "--plant", str(fmu), "--ssm", str(ssm), "--fmus", str(fmu_dir), "--out", str(out),
               "--only", "fault-free,fault 1+3"] + SHORT)
    assert rc == 0
    got = by_name(report(out))
    ref = simulate(BASE.with_(faults=parse_faults("1,3", T_FAULT)))
    assert got["fault 1+3"]["latch_times"] == ref.summary["latch_times"]
    assert report(out)["plant"]["mapping"] == RENAME


def test_validate_at_another_operating_point(fmu_dir, tmp_path):
    """--phi/--vx/--vy: the design point, initial state and torques move together (equilibrium torques)."""
    point = OperatingPoint(0.5, 0.0, 0.02)
    rep = validate_plant(None, tmp_path / "pt", point=point, base=BASE, fault_time=T_FAULT, severities=(),
                         fmu_dir=fmu_dir, only=["fault-free", "fault 2"])
    assert rep.ok
    assert rep.settings["point"]["phi"] == 0.5
    np.testing.assert_allclose(rep.settings["torques"], [0.0515874, -0.0991224, 0.0475350], atol=1e-7)


def test_pythonfmu_plant_named_like_a_component_is_rejected(tmp_path, fmu_dir):
    """pythonfmu imports a slave module by its name: a plant called SensorNoise would run the system's."""
    fmu = build_plant_fmu(tmp_path, "SensorNoise", contract_variables())
    with pytest.raises(PlantContractError, match="the plant is a pythonfmu FMU named 'SensorNoise', like the "
                                                 "system's SensorNoise component"):
        validate_plant(fmu, tmp_path / "r", base=BASE, fault_time=T_FAULT, fmu_dir=fmu_dir)


def test_hifi_fmu_reproduces_a_row_of_the_mismatch_study(fmu_dir, tmp_path):
    """The study runs on the engines; through the hi-fi FMU the same mismatch (Coulomb 12 mN.m, the rest
    nominal) gives the same fault-free margin and the same verdict.  Without the stop: after a (false)
    flag the engines differ at the stop instant (the filters' command of step k or k-1), and the margin is
    the peak over the whole run."""
    from fdi.studies.mismatch import mismatch_point
    base = BASE.with_(stop=False)
    scen = [(n, sc) for n, sc in standard_campaign(base, T_FAULT, severities=()) if n == "fault-free"]
    row = mismatch_point("coulomb", 0.012, scen)
    settings = {"M_factor": 1.0, "IQ_factor": 1.0, "beta_factor": 1.0, "actuator_lag": 0.0, "coulomb": 0.012}
    rep = validate_plant("RobotPlantHiFi", tmp_path / "c", base=base, fault_time=T_FAULT, severities=(),
                         plant_parameters=settings, fmu_dir=fmu_dir, only=["fault-free"])
    e = rep.scenarios[0]
    assert row.margin > 1 and row.passed == 0
    assert e["fault_free_margin"] == pytest.approx(row.margin, rel=1e-9)
    assert not e["pass"] and e["reason"] == row.failures[0][1]


def test_interrupted_validation_keeps_what_it_did(fmu_dir, tmp_path):
    """The reports are rewritten after every scenario: a validation stopped after the first keeps it."""
    class Stop(Exception):
        pass

    def progress(i, n, entry):
        if i == 1:
            raise Stop

    out = tmp_path / "cut"
    with pytest.raises(Stop):
        validate_plant(None, out, base=BASE, fault_time=T_FAULT, severities=(), fmu_dir=fmu_dir,
                       only=["fault-free", "fault 1"], progress=progress)
    rep = report(out)
    assert rep["verdict"] == "INCOMPLETE" and rep["run"] == 1 and not rep["complete"]
    assert rep["scenarios"][0]["name"] == "fault-free" and rep["scenarios"][0]["pass"]
    md = (out / "report.md").read_text()
    assert "**Verdict: INCOMPLETE**" in md and "## Not run (yet)\n\nfault 1" in md
    assert (out / "residuals_overview.png").is_file()

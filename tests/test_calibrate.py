"""fdi calibrate (fdi.studies.calibrate): a plant FMU or a log in, an identified design and a threshold out."""

import json

import numpy as np
import pytest

from fdi.cli import main
from fdi.evaluation import SensorNoise
from fdi.fmi.codegen import load_design
from fdi.identification import COEFFICIENTS, design_excitation, equivalent_params, identify
from fdi.model import RobotParams
from fdi.plants import HiFi, NominalPlant
from fdi.simulation import Scenario, simulate
from fdi.studies import calibrate as cal_mod
from fdi.studies.calibrate import (
    CalibrationError,
    CalibrationFaultError,
    calibrate_fmu,
    design_and_threshold,
    far_threshold,
    parse_far,
    validate_calibrated,
    write_calibration,
)
from fdi.studies.plantswap import standard_campaign
from fdi.studies.report import verdict, write_csv

H = 1e-3


def record(params, u, applied=None, x0=(0.0, 0.0, 0.0, 0.02, 0.0, 0.0), seed=0, variance=1e-6):
    plant = NominalPlant(params)
    ua = u if applied is None else applied
    s = np.array(x0, float)
    X = np.zeros((u.shape[0], 6))
    for k in range(u.shape[0]):
        X[k] = s
        s = plant.step(s, ua[k], H)
    return X + SensorNoise(variance, seed, 6).block(u.shape[0])


def write_log(path, y, u):
    t = np.arange(y.shape[0]) * H
    names = ["time"] + [f"y_{i}" for i in range(1, 7)] + ["tau1_cmd", "tau2_cmd", "tau3_cmd"]
    write_csv(path, names, np.column_stack([t, y, u]))
    return path


@pytest.fixture(scope="module")
def excitation():
    return design_excitation("multisine", 30.0, H, 0.5, seed=1)


def test_far_targets_are_parsed():
    assert parse_far("0.1/h") == parse_far("0.1") == parse_far(0.1) == pytest.approx(0.1)
    assert parse_far("2.4/day") == pytest.approx(0.1)
    for bad in ("-1", "often", "0/h"):
        with pytest.raises(CalibrationError, match="--far"):
            parse_far(bad)


def test_threshold_from_a_false_alarm_target():
    """On Table I's robot: the threshold for 0.1/h lies above every simulated block maximum, below the paper's
    8e-4; a stricter target gives a higher threshold; the exact Poisson method asks for the hours it needs."""
    fr = far_threshold(RobotParams(), target=0.1, hours=0.2)
    assert fr["blocks"] == 72 and fr["exceedances"] == 0
    assert fr["peak"] < fr["threshold"] < 8e-4
    assert fr["garwood"]["upper"] == pytest.approx(2.9957 / fr["hours"], rel=1e-3)
    strict = far_threshold(RobotParams(), target=0.01, maxima=cal_mod.block_maxima(RobotParams(), cal_mod.OperatingPoint
                                                                                    .paper(), 0.1, 1e-6, 0.2))
    assert strict["threshold"] > fr["threshold"]
    with pytest.raises(CalibrationError, match="needs at least 30 fault-free hours"):
        far_threshold(RobotParams(), target=0.1, hours=1.0, method="poisson")


def test_calibrating_the_hifi_fmu(fmu_dir, tmp_path):
    """fdi drives RobotPlantHiFi (20 % heavier, 10 % more body inertia, 5 % more friction, 3 ms lag, 1 mN.m
    Coulomb) with its excitation: the coefficients come back within the uncertainty reported, and the
    threshold for 0.1/h stays under the measured fault-free residuals' level at the operating point."""
    fmu = fmu_dir / "RobotPlantHiFi.fmu"
    design, thr, window, cal = design_and_threshold(fmu, duration=40.0, far="0.1/h", far_hours=0.2, hold=10.0)
    truth = HiFi(M_factor=1.2, IQ_factor=1.1, beta_factor=1.05).robot_params().coefficients()
    idn = cal.identification
    for n in ("a1", "a2", "b1", "b2"):
        assert abs(idn.values[n] - getattr(truth, n)) < 3.5 * idn.se[n], n
    assert idn.values["T"] == pytest.approx(0.003, abs=3.5 * idn.se["T"] + 2e-4)
    for i in (1, 2, 3):
        assert idn.values[f"c{i}"] == pytest.approx(0.001, abs=3.5 * idn.se[f"c{i}"] + 5e-5)
    assert 2e-4 < thr < 8e-4 and window == 0.1
    assert cal.holdout["flags"] == [] and cal.holdout["margin"] < 1.0
    assert cal.delays["1"]["isolated"] == 1.0
    assert cal.delays["1"]["detection_median"] < cal.paper_delays["1"]["detection_median"]
    out = write_calibration(cal, tmp_path / "cal")
    data = json.loads((out / "calibration.json").read_text())
    for n in COEFFICIENTS:
        assert set(data[n]) >= {"value", "se", "ci", "determined"}
    assert data["threshold"] == pytest.approx(thr)
    spec = load_design(out / "design.json", h=H)
    assert spec.ng == 3 and design["threshold"] == pytest.approx(thr)
    assert (out / "fit.png").stat().st_size > 1000 and "Fit on the held-out" in (out / "report.md").read_text()


@pytest.mark.parametrize("change", [{"beta": 0.7}, {"beta": 1.3}, {"M": 1.3}, {"K": 1.3}])
def test_the_calibrated_diagnoser_passes_where_the_nominal_one_fails(excitation, change):
    true = RobotParams().scaled(**change)
    idn = identify(record(true, excitation, seed=3), excitation, H)
    ident = equivalent_params(idn.coefficients())
    camp = standard_campaign()
    nominal = [verdict(simulate(sc.with_(plant_params=true, design_params=RobotParams())).summary)[0]
               for _, sc in camp]
    calibrated = [verdict(simulate(sc.with_(plant_params=true, design_params=ident)).summary)[0] for _, sc in camp]
    assert all(calibrated), change
    if "beta" in change:
        assert not all(nominal)


def test_calibrate_command_on_a_log(excitation, tmp_path, capsys):
    log = write_log(tmp_path / "log.csv", record(RobotParams(), excitation), excitation)
    out = tmp_path / "out"
    assert main(["calibrate", str(log), "--out", str(out), "--far", "0.1/h", "--far-hours", "0.1"]) == 0
    text = capsys.readouterr().out
    assert "a1" in text and "threshold" in text and "not determined" in text
    for f in ("calibration.json", "design.json", "report.md", "fit.png"):
        assert (out / f).is_file(), f
    assert main(["diagnose", str(log), "--design", str(out / "design.json"), "--out", str(tmp_path / "d")]) == 0


def test_a_fault_in_the_calibration_log_is_refused_and_nothing_is_written(excitation, tmp_path, capsys):
    applied = excitation.copy()
    applied[18000:, 0] = 0.0                                 # wheel 1 fails at 18 s
    log = write_log(tmp_path / "faulty.csv", record(RobotParams(), excitation, applied), excitation)
    out = tmp_path / "out"
    assert main(["calibrate", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not fault-free" in err[0] and "wheel 1" in err[0] and "18.0" in err[0]
    assert not out.exists()
    with pytest.raises(CalibrationFaultError):
        cal_mod.calibrate_record(record(RobotParams(), excitation, applied), excitation, H, delays=False)


def test_bad_requests_exit_2_with_one_line(excitation, tmp_path, capsys):
    log = write_log(tmp_path / "log.csv", record(RobotParams(), excitation[:3000]), excitation[:3000])
    for args, msg in ((["calibrate"], "give a fault-free log"),
                      (["calibrate", str(log), "--window", "auto"], "--window auto needs"),
                      (["calibrate", str(log), "--far", "lots"], "--far"),
                      (["calibrate", str(tmp_path / "nope.csv")], "no such file")):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


def test_a_failed_write_leaves_no_half_design(excitation, tmp_path, monkeypatch):
    y = record(RobotParams(), excitation)
    cal = cal_mod.calibrate_record(y, excitation, H, delays=False)

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(cal_mod, "design_export", boom)
    with pytest.raises(OSError):
        write_calibration(cal, tmp_path / "cal")
    assert not (tmp_path / "cal" / "design.json").exists()
    assert [p for p in tmp_path.iterdir()] == []


def test_calibrating_an_fmu_without_the_contract_is_refused(fmu_dir):
    with pytest.raises(Exception, match="plant contract"):
        calibrate_fmu(fmu_dir / "SensorNoise.fmu", duration=5.0)


def test_validate_calibrate_recovers_a_plant_the_nominal_diagnoser_fails(fmu_dir, tmp_path):
    # the reference plant FMU with its viscous friction 30 % high: the nominal diagnoser false-alarms (docs/plantswap.md);
    # calibrated on that plant's fault-free runs and re-designed, it passes the same scenarios
    out = validate_calibrated(None, tmp_path / "v", base=Scenario(duration=4.0), fmu_dir=fmu_dir, severities=(),
                              plant_parameters={"beta": RobotParams().beta * 1.3},
                              calibrate={"duration": 20.0, "hold": 5.0})
    assert not out["nominal"].ok and out["calibrated"] is not None and out["calibrated"].ok and out["ok"]
    a2 = out["calibration"].identification.values["a2"]
    assert a2 == pytest.approx(RobotParams(beta=RobotParams().beta * 1.3).coefficients().a2, rel=0.02)
    report = (tmp_path / "v" / "report.md").read_text()
    assert "| fault-free | FAIL" in report and "nominal" in report and "calibrated: **PASS**" in report
    summary = json.loads((tmp_path / "v" / "report.json").read_text())
    assert summary["ok"] and summary["nominal"]["verdict"] != summary["calibrated"]["verdict"]
    assert (tmp_path / "v" / "calibration" / "design.json").is_file()


def test_simulate_takes_a_calibration(tmp_path, capsys):
    # what --calibration reads from calibration.json: the equivalent Table I parameters, the threshold, the window
    params = RobotParams(beta=RobotParams().beta * 1.3)
    f = tmp_path / "calibration.json"
    f.write_text(json.dumps({"equivalent_params": params.as_dict(), "threshold": 3.5e-4, "window": 0.2}))
    base = ["simulate", "--calibration", str(f), "--duration", "1", "--faults", "none"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    sc = json.loads((tmp_path / "a" / "summary.json").read_text())["scenario"]
    assert sc["design_params"]["beta"] == pytest.approx(params.beta, rel=1e-15)
    assert sc["plant_params"]["beta"] == RobotParams().beta
    assert (sc["threshold"], sc["window"]) == (3.5e-4, 0.2)
    assert main(base + ["--threshold", "9e-4", "--out", str(tmp_path / "b")]) == 0   # given options win
    sc = json.loads((tmp_path / "b" / "summary.json").read_text())["scenario"]
    assert (sc["threshold"], sc["window"]) == (9e-4, 0.2)
    f.write_text(json.dumps({"threshold": 3.5e-4}))
    capsys.readouterr()
    assert main(base) == 2
    assert "no 'equivalent_params'" in capsys.readouterr().err

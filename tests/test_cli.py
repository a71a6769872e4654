"""The command line: design export, simulate outputs, paper table, error messages."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fdi.cli import main


def test_design_prints_and_exports(tmp_path, capsys):
    out = tmp_path / "design.json"
    assert main(["design", "--json", str(out), "--step", "0.001"]) == 0
    text = capsys.readouterr().out
    assert "Residual generator 1" in text and "isolable" in text and "F =" in text
    d = json.loads(out.read_text())
    assert np.array(d["A"]).shape == (6, 6) and np.array(d["c"]).shape == (6,)
    g = d["generators"][1]
    assert g["actuator"] == 2
    for key in ("F", "E", "G", "M", "H", "P", "poles"):
        assert key in g
    assert np.array(d["discrete"][0]["Bd"]).shape == (4, 10)


def test_design_partial_measurement_and_unisolable(capsys):
    assert main(["design", "--measure", "X,Y,phi"]) == 0
    assert main(["design", "--measure", "X,Y"]) == 2
    err = capsys.readouterr().err
    assert err.strip().startswith("fdi: error: no residual-generator bank exists: fault 1: S* ∩ Im L_1 != 0")
    assert main(["design", "--measure", "X,Q"]) == 2
    assert "unknown state 'Q'" in capsys.readouterr().err


def test_simulate_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--faults", "1,3", "--fault-time", "1.5", "--duration", "2.5", "--seed", "2",
                 "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags", "stopped"):
        assert key in s
    assert s["faulty"] == [1, 3] and s["fault_time"] == 1.5 and s["isolation_delay"] is not None
    header = (out / "run.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["time", "X", "Y", "phi", "VX", "VY", "Vphi"] and "r1" in header and "fault3" in header
    assert (out / "residuals.png").stat().st_size > 10_000


@pytest.mark.parametrize("args,msg", [
    (["--faults", "4"], "fault actuator must be 1, 2 or 3; got 4"),
    (["--faults", "1", "--severity", "0"], r"--severity must be in (0, 1]; got 0.0"),
    (["--window", "-0.5"], "--window must be positive; got -0.5"),
    (["--faults", "2", "--fault-time", "50"], "--fault-time 50.0 s is beyond --duration 35.0 s"),
    (["--poles=-1,-2"], "fault 1: 2 poles given, expected 4"),
])
def test_simulate_bad_arguments(args, msg, capsys):
    assert main(["simulate", "--duration", "35", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]


def test_nan_argument_is_refused():
    p = subprocess.run([sys.executable, "-m", "fdi", "simulate", "--threshold", "nan"], capture_output=True, text=True)
    assert p.returncode == 2
    assert "--threshold must be a finite number; got 'nan'" in p.stderr


def test_paper_command_short(tmp_path, capsys):
    assert main(["paper", "--duration", "3", "--fault-time", "2", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "| fault 1+3 | 1,3 |" in text and "all scenarios pass" in text
    assert (tmp_path / "report.md").exists() and (tmp_path / "fault_2-3" / "summary.json").exists()
    s = json.loads((tmp_path / "fault_2-3" / "summary.json").read_text())
    assert s["faulty"] == [2, 3] and s["isolated"]

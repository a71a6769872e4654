"""The command line: design export, simulate outputs, paper table, error messages."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fdi.cli import main
from fdi.fmi.codegen import load_design


@pytest.mark.parametrize("args, scheme, cols", [([], "decoupled", 15), (["--scheme", "fixed"], "fixed", 10),
                                                (["--phi", "0.5"], "fixed", 10)],
                         ids=["default: decoupled", "fixed on request", "a design point: fixed"])
def test_design_prints_and_exports(tmp_path, capsys, args, scheme, cols):
    """The export carries its scheme; the decoupled (body-frame) bank where phi, VX, VY, Vphi are measured and no
    design point is given; its discretisation multiplies [z; u; n] (6 + 3 + 6), the fixed one's [y; u; 1]."""
    out = tmp_path / "design.json"
    assert main(["design", *args, "--json", str(out), "--step", "0.001"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"scheme: {scheme} (")
    assert "Residual generator 1" in text and "isolable" in text and "F =" in text
    d = json.loads(out.read_text())
    assert d["scheme"] == scheme and (d.get("kind") == "body-frame") == (scheme == "decoupled")
    assert np.array(d["A"]).shape == (6, 6) and np.array(d["c"]).shape == (6,)
    g = d["generators"][1]
    assert g["actuator"] == 2
    for key in ("F", "E", "G", "M", "H", "P", "poles"):
        assert key in g
    assert np.array(d["discrete"][0]["Bd"]).shape == (4, cols)
    spec = load_design(out)                       # what fdi diagnose and fdi codegen read
    assert spec.scheme == scheme and spec.h == 1e-3


def test_design_scheme_refusals(capsys):
    assert main(["design", "--scheme", "decoupled", "--measure", "X,Y,phi"]) == 2
    assert "--scheme decoupled needs phi, VX, VY and Vphi measured; --measure leaves out VX, VY, Vphi" in \
        capsys.readouterr().err
    assert main(["design", "--scheme", "decoupled", "--phi", "1"]) == 2
    assert "--phi set the design point of the fixed scheme" in capsys.readouterr().err
    assert main(["design", "--measure", "X,Y,phi"]) == 0  # the fixed scheme, which needs no velocities
    assert "scheme: fixed (VX, VY, Vphi not measured" in capsys.readouterr().out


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
    (["--faults", "4"], "--faults: 4 is not an actuator; expected actuators among 1, 2, 3 (or none for fault-free)"),
    (["--faults", "0"], "--faults: 0 is not an actuator"),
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


def test_simulate_moving_robot_writes_the_path_plot(tmp_path, capsys):
    out = tmp_path / "fig8"
    assert main(["simulate", "--trajectory", "figure8", "--size", "0.5", "--speed", "0.05", "--faults", "1",
                 "--fault-time", "2", "--duration", "3", "--out", str(out)]) == 0
    assert "path.png" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["isolated"] and s["scheme"] == "decoupled" and s["stop_mode"] == "hold"
    assert s["trajectory"] == {"name": "figure8", "size": 0.5, "speed": 0.05, "heading": "tangent", "spin": 0.0,
                               "axis": 0.0, "origin": [0.0, 0.0]}
    assert s["scenario"]["trajectory"] == s["trajectory"] and s["scenario"]["tau_max"] == 0.5
    assert (out / "path.png").stat().st_size > 20_000 and (out / "residuals.png").exists()
    # without a trajectory no path plot
    assert main(["simulate", "--duration", "1", "--out", str(tmp_path / "still")]) == 0
    assert not (tmp_path / "still" / "path.png").exists()


def test_trajectory_options_reach_the_scenario(tmp_path, capsys):
    csv = tmp_path / "w.csv"
    csv.write_text("X,Y\n0,0\n0.2,0\n0.2,0.1\n")
    out = tmp_path / "wp"
    assert main(["simulate", "--trajectory", "waypoints", "--path", str(csv), "--speed", "0.04", "--rate", "0.2",
                 "--heading", "tangent", "--scheme", "fixed", "--stop-mode", "zero-torque", "--tau-max", "0.4",
                 "--duration", "2", "--out", str(out)]) == 0
    sc = json.loads((out / "summary.json").read_text())["scenario"]
    assert sc["trajectory"] == {"name": "waypoints", "path": str(csv), "speed": 0.04, "heading": "tangent",
                                "turn_rate": 0.2, "ramp": 1.0}
    assert (sc["scheme"], sc["stop_mode"], sc["tau_max"]) == ("fixed", "zero-torque", 0.4)


@pytest.mark.parametrize("args,msg", [
    (["--trajectory", "zigzag"], "--trajectory 'zigzag' is unknown; expected one of line, circle, figure8, spin, "
                                 "waypoints, recorded"),
    (["--trajectory", "waypoints", "--path", "{nan}"], "line 3 column X is nan; expected a finite number"),
    (["--trajectory", "waypoints", "--path", "{one}"], "has 1 point; expected at least two"),
    (["--trajectory", "line", "--speed", "0.5"], "needs 2.48 N·m on wheel 3 at t = 0 s; the torque limit is 0.5 N·m "
                                                 "(80 % usable for tracking): lower the speed"),
    (["--trajectory", "spin", "--rate", "2"], "lower the rate"),
    (["--trajectory", "circle", "--size", "1"], "--size does not apply to --trajectory circle; expected its options"),
    (["--speed", "0.05"], "--speed is a trajectory option; expected --trajectory NAME with it"),
    (["--trajectory", "waypoints"], "--trajectory waypoints needs --path FILE"),
    (["--trajectory", "line", "--heading", "north"], "--heading must be a number [rad] or 'tangent'; got 'north'"),
    (["--stop-mode", "hold"], "--stop-mode hold needs --trajectory"),
    (["--measure", "X,Y,phi", "--scheme", "decoupled"], "needs phi, VX, VY, Vphi measured, but VX, VY, Vphi are not"),
    (["--trajectory", "circle", "--measure", "phi,VX,VY,Vphi"], "the tracking controller needs every state measured"),
])
def test_simulate_refuses_bad_trajectories_in_one_line(args, msg, tmp_path, capsys):
    (tmp_path / "nan.csv").write_text("X,Y\n0,0\nnan,1\n")
    (tmp_path / "one.csv").write_text("X,Y\n0,0\n")
    args = [a.format(nan=tmp_path / "nan.csv", one=tmp_path / "one.csv") for a in args]
    assert main(["simulate", *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fdi: error: ") and msg in err[0], err
    assert not (tmp_path / "x").exists()                 # refused before anything ran


def test_unknown_trajectory_through_the_command_line():
    p = subprocess.run([sys.executable, "-m", "fdi", "simulate", "--trajectory", "zigzag"], capture_output=True,
                       text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1
    assert "--trajectory 'zigzag' is unknown" in p.stderr


# ---------------------------------------------------------------------------------------------------------
# Ctrl-C while the command is still loading its modules

def _interrupted(cmd, delay):
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        proc.wait(timeout=delay)          # finished before the moment: nothing to interrupt
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, err


def test_ctrl_c_while_the_fdi_command_starts_is_one_line_and_status_130():
    """SIGINT at 20 moments of the start-up (numpy and the command modules take 0.3-2 s to load): every run
    ends with one line and status 130, or had finished (0); never a traceback.  Some must hit the imports.  A SIGINT
    that lands in Python's own shutdown (or in code CPython ran through PyRun_*) makes CPython end the process by
    SIGINT itself, status -2, which a shell reports as 130 too."""
    fdi = Path(sys.executable).with_name("fdi")
    cmds = [[str(fdi), "design"], [sys.executable, "-m", "fdi", "design"]]
    seen = []
    for k in range(20):
        cmd = cmds[k % 2]
        status, err = _interrupted(cmd, 0.15 + 0.1 * k)  # from 0.15 s: Python itself has started
        assert "Traceback" not in err, (cmd, err)
        assert status in (0, 130, -2), (cmd, status, err)
        if status != 0:
            assert len(err.strip().splitlines()) <= 1, err
        seen.append(err.strip())
    assert any(s == "fdi: interrupted while starting; nothing was run" for s in seen), seen


def test_ctrl_c_while_a_program_imports_fdi_is_its_own_keyboard_interrupt():
    """A user's program keeps its KeyboardInterrupt: fdi does not exit the process for it."""
    status, err = _interrupted([sys.executable, "-c", "import fdi; import time; time.sleep(60)"], 0.3)
    assert "KeyboardInterrupt" in err and "interrupted while starting" not in err
    assert status != 130


def test_an_import_error_a_ctrl_c_caused_is_an_interrupt():
    from fdi._startup import caused_by_interrupt
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("initialization failed")
    except ImportError as exc:
        assert caused_by_interrupt(exc)
    assert not caused_by_interrupt(ImportError("No module named x")) and caused_by_interrupt(KeyboardInterrupt())


def test_is_fdi_command():
    from fdi._startup import is_fdi_command
    assert is_fdi_command(["/x/.venv/bin/fdi", "simulate"], ["/x/python", "/x/.venv/bin/fdi", "simulate"])
    assert is_fdi_command(["-m"], ["python", "-I", "-m", "fdi", "design"])
    assert not is_fdi_command(["script.py"], ["python", "script.py"])
    assert not is_fdi_command(["-c"], ["python", "-c", "import fdi"])
    assert not is_fdi_command(["-m"], ["python", "-m", "fdi.studies.demo"])

"""What bad input gets: one line naming the thing, the value and what was expected, and exit status 2."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import fdi
import fdi.simulation
import fdi.trajectory
from fdi.cli import main

REPO = Path(__file__).resolve().parents[1]


def run_cli(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_unstable_poles_are_refused_on_the_command_line(capsys):
    code, err = run_cli(capsys, "design", "--poles=1,2,3,4")
    assert code == 2 and len(err) == 1
    assert "poles [1.0, 2.0, 3.0, 4.0] are not in the open left half-plane" in err[0]


def test_json_under_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "afile").write_text("")
    code, err = run_cli(capsys, "design", "--json", str(tmp_path / "afile" / "d.json"))
    assert code == 2 and err == [f"fdi: error: --json {tmp_path / 'afile' / 'd.json'}: {tmp_path / 'afile'} is a "
                                 "file; expected a folder"]


@pytest.mark.parametrize("value,reason", [([[0.0] * 3] * 5 + [[0.0, 0.0]], "rows of different lengths"),
                                          ("B", "the text 'B'"), ([["a"] * 3] * 6, "entries that are not numbers")])
def test_matrices_are_checked_in_the_fields_own_words(value, reason):
    with pytest.raises(fdi.DimensionError, match=f"B must be a matrix of numbers; got {reason}"):
        fdi.LinearModel(A=np.zeros((6, 6)), B=value, C=np.eye(6), c=np.zeros(6))


def _todo_string_initial_state_is_named():
    with pytest.raises(fdi.ScenarioError, match="x0 must be 6 finite numbers|x0 must be a vector of numbers"):
        fdi.Scenario(x0="0,0,0,0,0,0")


# ---------------------------------------------------------------------------------------------------------------
# Hostile input and faults: no crash, no traceback, nothing lost, nothing left running.

def one_error_line(capsys, *argv):
    """Run ``fdi argv`` in this process; the exit status and stderr, which must be one ``fdi: error:`` line."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse refusing an argument
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fdi: error: "), err
    return code, err[0]


# sizes without bounds: refused before anything is allocated, with the bytes needed and the limit

@pytest.mark.parametrize("argv", [
    ["simulate", "--duration", "1e9"],
    ["simulate", "--duration", "1e9", "--engine", "reference"],
    ["simulate", "--window", "1e6", "--duration", "2e6"],
    ["simulate", "--step", "1e-9", "--duration", "2"],
    ["cosim", "--duration", "1e9"],
    ["paper", "--duration", "1e9"],
    ["validate", "--duration", "1e9"],
    ["validate", "--duration", "1e9", "--sweep"],
    ["demo", "--duration", "1e9"],
])
def test_runs_that_cannot_fit_in_memory_are_refused_first(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    t = time.perf_counter()
    code, err = one_error_line(capsys, *argv, "--out", str(tmp_path / "out"))
    assert code == 2 and time.perf_counter() - t < 5
    assert re.search(r"needs [\d.]+ [KMGTP]iB of memory \(.*steps x \d+ B for duration .*\); the limit is "
                     r"[\d.]+ [KMGTP]iB", err), err
    assert not (tmp_path / "out").exists() and not (tmp_path / "fmus").exists()  # refused before the folders


def test_the_memory_limit_is_half_the_machine_or_the_environment(capsys, tmp_path, monkeypatch):
    from fdi._checks import memory_limit
    monkeypatch.delenv("FDI_MEMORY_LIMIT", raising=False)
    limit, source = memory_limit()
    pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert 0 < limit <= pages / 2 and "half this machine's" in source
    monkeypatch.setenv("FDI_MEMORY_LIMIT", "1M")
    assert memory_limit() == (2 ** 20, "FDI_MEMORY_LIMIT")
    code, err = one_error_line(capsys, "simulate", "--duration", "5", "--out", str(tmp_path))
    assert code == 2 and "needs 2.5 MiB of memory" in err and "the limit is 1.0 MiB (FDI_MEMORY_LIMIT)" in err
    monkeypatch.setenv("FDI_MEMORY_LIMIT", "lots")
    code, err = one_error_line(capsys, "simulate", "--duration", "5", "--out", str(tmp_path))
    assert err == "fdi: error: FDI_MEMORY_LIMIT='lots': expected a positive number of bytes, e.g. 4e9 or 4G"


def test_the_scenario_checks_its_size_in_the_library_too():
    sc = fdi.Scenario(duration=1e9)
    with pytest.raises(fdi.ScenarioError, match=r"the run needs 475.7 TiB of memory"):
        fdi.simulate(sc)
    sc.check_size(record=False)  # without traces the noise is streamed: any duration fits (it takes its time)
    f = fdi.Scenario().footprint(record=False)
    assert f["per_step"] == 0 and f["total"] == f["buffers"] == 3 * 100 * 6 * 8   # nothing per sample
    assert fdi.Scenario(trajectory=fdi.trajectory.Circle(0.3, 0.04)).footprint(record=False)[
        "per_step"] == 144                                                  # a trajectory's reference samples
    assert fdi.Scenario().footprint(record=True)["per_step"] > 400


def test_the_cosim_record_size_follows_what_is_recorded():
    from fdi.simulation import COSIM_RECORD_SIGNALS
    from fdi.studies.cosim import _record_names
    assert COSIM_RECORD_SIGNALS == len(_record_names())


def test_a_run_csv_larger_than_the_free_disk_is_refused_first(capsys, tmp_path, monkeypatch):
    import fdi.cli._options as options
    import fdi.cli.simulate as command
    monkeypatch.setattr(options.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10 ** 6, 10 ** 6, 1000))
    monkeypatch.setattr(command, "simulate", lambda *a, **k: pytest.fail("ran before the disk was checked"))
    code, err = one_error_line(capsys, "simulate", "--duration", "2", "--out", str(tmp_path))
    assert code == 2 and re.search(r"run.csv needs about 976.6 KiB on disk, and .* has 1000 B free", err), err


# inputs accepted that are wrong: refused, naming the option, before anything runs

@pytest.mark.parametrize("args,msg", [
    (["--step", "0.5", "--window", "0.1", "--duration", "2"], "--window 0.1 s is shorter than --step 0.5 s"),
    (["--window", "100", "--duration", "2"], "--window 100.0 s is longer than --duration 2.0 s: the moving average"),
    (["--duration", "0.0001"], "--step 0.001 s is longer than --duration 0.0001 s"),
    (["--duration", "-5"], "--duration must be positive; got -5.0"),
    (["--threshold", "0"], "--threshold must be positive; got 0.0"),
    (["--threshold", "-1e-3"], "--threshold must be positive; got -0.001"),
    (["--noise-variance", "-1"], "--noise-variance must be non-negative; got -1.0"),
    (["--seed", "-1"], "--seed must be a non-negative integer; got '-1'"),
    (["--seed", "1.5"], "--seed must be a non-negative integer; got '1.5'"),
    (["--faults", "0"], "--faults: 0 is not an actuator"),
    (["--faults", "1", "--severity", "0"], "--severity must be in (0, 1]; got 0.0"),
    (["--faults", "1", "--fault-time", "40"], "--fault-time 40.0 s is beyond --duration 35.0 s"),
    (["--trajectory", "line", "--tau-max", "0"], "--tau-max must be positive; got 0.0"),
    (["--window", "abc"], "--window must be a number; got 'abc'"),
    # found beyond the list
    (["--faults", "1", "--fault-time", "34.9995"], "--fault-time 34.9995 s is after the run's last sample (34.999 s"),
    (["--duration", "1e308", "--step", "1e-308"], "duration 1e+308 s at step h 1e-308 s is inf steps, more than a "
                                                  "run can count"),
    (["--step", "1e-300"], "is 3.5e+301 steps, more than a run can count (1e+18)"),
    (["--threshold", "-1e-3"], "--threshold must be positive; got -0.001"),     # a value, not an unknown option
    (["--poles", "-1,-2,-3,nan"], "--poles: 'nan' is not finite"),
])
def test_simulate_refuses_wrong_settings(args, msg, capsys, tmp_path, monkeypatch):
    import fdi.cli.simulate as command
    monkeypatch.setattr(command, "simulate", lambda *a, **k: pytest.fail("ran with a wrong setting"))
    code, err = one_error_line(capsys, "simulate", *args, "--out", str(tmp_path))
    assert code == 2 and msg in err


@pytest.mark.parametrize("argv,msg", [
    (["paper", "--window", "0.0001"], "--window 0.0001 s is shorter than --step 0.001 s"),
    (["paper", "--seed", "-3"], "--seed must be a non-negative integer"),
    (["demo", "--duration", "nan"], "--duration must be a finite number; got 'nan'"),
    (["demo", "--duration", "3", "--fault-time", "5"], "--fault-time 5.0 s is beyond --duration 3.0 s"),
    (["demo", "--jobs", "0"], "argument --jobs: expected a positive integer; got '0'"),
    (["validate", "--seeds", "0,0"], "--seeds lists a seed twice"),
    (["validate", "--seeds", "-1"], "--seeds must be non-negative integers"),
    (["validate", "--severities", "0"], "--severities: 0 is not in (0, 1)"),
    (["validate", "--window", "10"], "--window 10.0 s is longer than --duration 4.0 s"),
    (["validate", "--sweep", "--workers", "0"], "argument --workers: expected a positive integer"),
    (["design", "--step", "0.001"], "--step exports the discretisation into the --json file"),
    (["campaign", "c.toml", "--workers", "100000"], "--workers 100000: more than 8 processes per core"),
    (["campaign", "c.toml", "--max-runs", "0"], "argument --max-runs: expected a positive integer"),
    (["paper", "--duration", "3", "--fault-time", "2.9996"], "--fault-time 2.9996 s is after the run's last sample"),
    (["validate", "--severities", "0.5,0.5"], "--severities lists a value twice"),
    (["validate", "--only", ","], "--only ',': names no scenario; expected some of fault-free, fault 1"),
    (["validate", "--only", "fault 4"], "--only 'fault 4': 'fault 4' is not a scenario; expected some of"),
    (["demo", "--duration", "1e308", "--step", "1e-308"], "unrecognized arguments: --step 1e-308"),
])
def test_other_commands_refuse_wrong_settings(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = one_error_line(capsys, *argv)
    assert code == 2 and msg in err and not (tmp_path / "out").exists() and not (tmp_path / "fmus").exists()


def test_scenarios_refuse_a_window_shorter_than_a_step_and_a_run_shorter_than_one():
    with pytest.raises(fdi.ScenarioError, match=r"window 0.0001 s is shorter than the step h 0.001 s"):
        fdi.Scenario(window=1e-4)
    with pytest.raises(fdi.ScenarioError, match=r"step h 0.001 s is longer than the duration 0.0005 s"):
        fdi.Scenario(duration=5e-4)


# tracebacks instead of one line: an --out that cannot be written is refused before the run

def _unwritable(tmp_path):
    (tmp_path / "afile").write_text("")
    return [(str(tmp_path / "afile"), "it is a file; expected a folder"),
            (str(tmp_path / "afile" / "sub"), f"{tmp_path / 'afile'} is a file; expected a folder"),
            ("/proc/fdi-test/out", "cannot write into /proc/fdi-test/out")]


@pytest.mark.parametrize("argv,target", [
    (["simulate", "--duration", "2"], "fdi.cli.simulate.simulate"),
    (["paper", "--duration", "3", "--fault-time", "2"], "fdi.cli.paper.simulate"),
    (["cosim", "--duration", "2"], "fdi.cli.cosim.cosim_scenario"),
    (["demo", "--duration", "3", "--fault-time", "2"], "fdi.cli.demo.run_demo"),
    (["validate"], "fdi.cli.validate.validate_plant"),
    (["campaign", "CAMPAIGN"], "fdi.cli.campaign.run_campaign"),
])
def test_an_out_that_cannot_be_written_is_refused_before_the_run(argv, target, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(target, lambda *a, **k: pytest.fail("ran before --out was checked"))
    (tmp_path / "c.toml").write_text("[base]\nduration = 2.0\nfault_time = 1.0\n")
    argv = [str(tmp_path / "c.toml") if a == "CAMPAIGN" else a for a in argv]
    for out, reason in _unwritable(tmp_path):
        code, err = one_error_line(capsys, *argv, "--out", out, "--fmus", str(tmp_path / "fmus")) \
            if argv[0] in ("cosim", "demo", "validate") else one_error_line(capsys, *argv, "--out", out)
        assert code == 2 and err == f"fdi: error: --out {out}: {reason}" + (
            " (new or existing)" if reason.startswith("it is") else "" if "/proc" not in out else
            " (No such file or directory)")


def test_json_that_cannot_be_written_is_refused_before_the_design(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr("fdi.cli.design.design_bank", lambda *a, **k: pytest.fail("designed before --json was "
                                                                                  "checked"))
    code, err = one_error_line(capsys, "design", "--json", str(tmp_path))
    assert code == 2 and err == f"fdi: error: --json {tmp_path}: it is a folder; expected a file name"
    code, err = one_error_line(capsys, "design", "--json", "/proc/fdi-test/d.json")
    assert code == 2 and "cannot write into /proc/fdi-test" in err


@pytest.mark.parametrize("argv", [["simulate", "--duration"], ["simulate", "--seed", "x"], ["paper", "--what"],
                                  ["campaign"], ["cosim", "--order", "x"], ["validate", "--plots", "some"],
                                  ["demo", "--diagnoser", "c++"], ["design", "--phi", "inf"]])
def test_argument_errors_are_one_line_too(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and err[0].startswith(f"fdi: error: {argv[0]}: "), err
    assert err[0].endswith(f"(fdi {argv[0]} --help lists the options)")


# data handling: files are written whole or not at all

def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    from fdi.studies.report import atomic_write, write_json
    target = tmp_path / "summary.json"
    write_json(target, {"runs": 1})
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(target) as fh:
            fh.write('{"runs": ')
            raise KeyboardInterrupt
    assert json.loads(target.read_text()) == {"runs": 1} and [p.name for p in tmp_path.iterdir()] == [target.name]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def test_json_is_strict_and_nan_is_null(tmp_path):
    from fdi.studies.report import write_json
    write_json(tmp_path / "s.json", {"peak": float("nan"), "rows": np.array([1.0, np.inf])})
    text = (tmp_path / "s.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON {c}")) == {"peak": None,
                                                                                       "rows": [1.0, None]}


_WRITER = """
import sys
from fdi.studies.report import write_json
big = {"rows": [{"i": i, "values": list(range(40))} for i in range(20000)]}
n = 0
while True:
    n += 1
    write_json(sys.argv[1], dict(big, n=n))
    print(n, flush=True)
"""


def test_kill_9_during_writes_never_leaves_half_a_file(tmp_path):
    target = tmp_path / "report.json"
    for delay in (0.9, 1.3, 1.7):
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(REPO)))
        p.stdout.readline()          # one write done
        time.sleep(delay - 0.8)
        p.kill()
        p.wait()
        p.stdout.close()
        d = json.loads(target.read_text())
        assert len(d["rows"]) == 20000 and d["n"] >= 1
    assert [f.name for f in tmp_path.iterdir() if f.name != "report.json"] in ([], [f".{target.name}.tmp"]) or all(
        f.name.startswith(".report.json.") for f in tmp_path.iterdir() if f.name != "report.json")


# one Ctrl-C stops the whole command, with what was done kept

def test_one_ctrl_c_stops_validate_with_the_report_kept(fmu_dir, tmp_path):
    out = tmp_path / "v"
    p = subprocess.Popen([sys.executable, "-m", "fdi", "validate", "--fmus", str(fmu_dir), "--out", str(out),
                          "--duration", "10", "--fault-time", "6"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    first = p.stdout.readline()
    assert first.startswith("[ 1/13] fault-free"), first
    time.sleep(1.0)   # inside the second scenario: in the FMUs' Python code, most of the time
    p.send_signal(signal.SIGINT)
    t = time.perf_counter()
    rest, err = p.communicate(timeout=60)
    assert p.returncode == 130 and time.perf_counter() - t < 15
    assert err.strip().splitlines() == ["fdi: validate interrupted; what was written so far is kept"], err
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] and rep["verdict"] == "INCOMPLETE" and 1 <= rep["run"] < 13
    assert all(s["status"] == "pass" for s in rep["scenarios"])   # the interrupted scenario is no error entry
    assert "interrupted (Ctrl-C)" in (out / "report.md").read_text()


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("argv,expected", [(["nonsense"], "invalid choice: 'nonsense'"),
                                           ([], "the following arguments are required: command")])
def test_a_bad_command_is_one_line(capsys, argv, expected):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and expected in err[0] and err[0].startswith("fdi: error: ")


def test_codegen_refuses_a_window_the_c_ring_buffer_cannot_hold(capsys, tmp_path):
    code, err = run_cli(capsys, "codegen", "--window", "1e9", "--out", str(tmp_path / "c"))
    assert code == 2 and len(err) == 1
    assert "is 1,000,000,000,000 samples" in err[0] and "expected at most 1,000,000 samples" in err[0]
    assert not (tmp_path / "c" / "fdi_diag.c").exists()


def test_a_device_or_folder_given_as_a_file_is_named_for_what_it_is(tmp_path):
    from fdi.fmi.contract import check_plant as check_plant_fmu
    from fdi.studies.campaign import CampaignError, load_campaign
    with pytest.raises(CampaignError, match=r"'/dev/null' is not a regular file; expected a TOML file"):
        load_campaign("/dev/null")
    with pytest.raises(CampaignError, match=r"is a folder; expected a TOML file"):
        load_campaign(tmp_path)
    assert check_plant_fmu(tmp_path).problems == [f"{tmp_path} is a folder; expected a plant FMU file"]
    assert check_plant_fmu("/dev/null").problems == ["/dev/null is not a regular file; expected a plant FMU file"]
    assert check_plant_fmu(tmp_path / "no.fmu").problems == [f"{tmp_path / 'no.fmu'} does not exist; expected a "
                                                             "plant FMU file"]

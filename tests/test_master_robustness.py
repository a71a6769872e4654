"""Hostile FMUs, files and calls against the co-simulation master (fdi.fmi.master) and the commands on it.

What is held here: a run that succeeds exits 0 every time (pythonfmu's exit-time use-after-free is
defused); an FMU that raises, crashes, exits, hangs, sleeps or floods its log is reported in one
error naming the component, the FMI call, the macro step and the time, and never takes the caller
down; one Ctrl-C stops a command at once with what was done kept, and leaves no process running;
the first non-finite output is blamed on the FMU that produced it; every bound parameter value is
checked against its FMU variable when the system is read; a malformed FMU file is one line naming
the file and the member, and leaves no temporary folder behind.

The hostile plants fit the plant contract (``tests/_plantfmu.py``) and misbehave on demand: the
``Hostile`` plant through its ``mode`` parameter, the ``Hostile*`` variants by default (for the
command line, which cannot set plant parameters).
"""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from _plantfmu import build_plant_fmu, contract_variables

import fdi.fmi.master as M
from fdi.fmi.master import CosimError, CoSimulation, fmu_archive_problems
from fdi.fmi.ssp import ParameterSet, pack_ssp, read_ssd, robot_system
from fdi.simulation import Scenario
from fdi.studies.cosim import cosim_scenario, default_system
from fdi.studies.plantswap import validate_plant

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}

#: what the Hostile plant does from t >= at, by its mode parameter
MODES = {"ok": 0, "raise": 1, "hang": 2, "sleep": 3, "nan": 4, "segv": 5, "exit": 6, "sysexit": 7, "kbint": 8,
         "flood": 9, "recursion": 10, "spawn_hang": 11, "inf_init": 12, "raise_init": 13, "raise_term": 14}

STEP = """
import ctypes, os, time
m = self.mode
if m == 12 or m == 13 or m == 14 or t < self.at - 1e-12:
    return True
if m == 1:
    raise RuntimeError('plant blew up at t=%g' % t)
if m == 2:
    while True:
        pass
if m == 3:
    time.sleep(3600)
if m == 4:
    self.VX = float('nan')
if m == 5:
    ctypes.string_at(0)
if m == 6:
    os._exit(7)
if m == 7:
    raise SystemExit(3)
if m == 8:
    raise KeyboardInterrupt
if m == 9:
    for i in range(2000):
        self.log('flood %d' % i, Fmi2Status.warning)
if m == 10:
    def f(n):
        return f(n + 1)
    f(0)
if m == 11:
    if not getattr(self, '_child', None):
        import subprocess
        self._child = subprocess.Popen(['sleep', '300'])
        with open(os.environ.get('FDI_TEST_CHILD_PID', '/dev/null'), 'w') as fh:
            fh.write(str(self._child.pid))
    while True:
        time.sleep(0.01)
"""

METHODS = """
def exit_initialization_mode(self):
    if self.mode == 12:
        self.X = float('inf')
    if self.mode == 13:
        raise ValueError('no initial state for you')

def terminate(self):
    if self.mode == 14:
        raise RuntimeError('terminate refused')
"""


def _variables(extra=()):
    return contract_variables() + [("mode", "parameter", "tunable", "misbehaviour", "Integer"),
                                   ("at", "parameter", "tunable", "time it starts [s]", "Real")] + list(extra)


def _build(folder, name, mode=0, init=""):
    return build_plant_fmu(folder, name, _variables(), step=STEP, methods=METHODS,
                           init=f"self.mode = {mode}\nself.at = 0.05\n{init}")


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    """``Hostile`` (mode 0, set per run) and the command-line variants with their mode by default."""
    d = tmp_path_factory.mktemp("hostile")
    out = {"Hostile": _build(d, "Hostile")}
    for name, mode in (("HostileRaise", "raise"), ("HostileHang", "hang"), ("HostileNan", "nan")):
        out[name] = _build(d, name, MODES[mode])
    # pythonfmu's builder instantiates the class once (as "dummyInstance") to write the model description
    out["HostileSlowInit"] = _build(d, "HostileSlowInit",
                                    init="import time\nif self.instance_name != 'dummyInstance':\n    time.sleep(3600)")
    return out


@pytest.fixture(scope="module")
def packed(fmu_dir, tmp_path_factory):
    """The robot's system packed with the session's FMUs: ``fdi cosim --ssp`` takes them from it (no rebuild of
    FMUs whose sources changed since, which ``--fmus`` would do)."""
    return pack_ssp(tmp_path_factory.mktemp("packed") / "robot.ssp", fmu_dir)


@pytest.fixture(scope="module")
def hostile(plants, fmu_dir):
    with CoSimulation(default_system(), fmus=fmu_dir, replace={"RobotPlant": plants["Hostile"]}) as cs:
        yield cs


def _run(cs, mode, duration=0.2, **kw):
    return cosim_scenario(Scenario(duration=duration), cosim=cs, parameters={"RobotPlant.mode": MODES[mode]}, **kw)


def _cli(*argv, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "fdi", *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout, env=ENV, **kw)


def _hosts_of(pid):
    """Live FMU host processes started by process ``pid`` (their command line carries it)."""
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            argv = (p / "cmdline").read_bytes().split(b"\0")
            state = (p / "stat").read_text().split(") ")[-1].split()[0]
        except OSError:
            continue
        if any(b"fdi.fmi.host" in a for a in argv) and argv[-2:-1] == [str(pid).encode()] and state != "Z":
            found.append(int(p.name))
    return found


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].split()[0] != "Z"
    except OSError:
        return False


# --------------------------------------------------------------------------------------------------------
# exit status: a run that succeeded exits 0, every time

SHORT_RUN = """
import sys
from fdi.fmi.master import CoSimulation
with CoSimulation({ssp!r}, fmus={fmus!r}, isolate={isolate}) as cs:
    for _ in range({runs}):
        cs.run(0.05, 1e-3)
print("done", flush=True)
"""


def _loop(command, runs, workers=2):
    """Run ``command(i)`` for i < runs, two at a time (the machine's two cores); (status, output tail) each."""
    def one(i):
        p = subprocess.run(command(i), capture_output=True, text=True, timeout=300, env=ENV)
        return p.returncode, p.stdout[-300:] + p.stderr[-600:]
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, range(runs)))


@pytest.mark.slow
def test_in_process_runs_exit_0_every_time(fmu_dir):
    """Without isolation: the five pythonfmu FMUs loaded into this very process, 30 processes.  pythonfmu's
    static PyState was released twice at exit (exit handlers, then _dl_fini) and the second release decremented
    a count in freed heap memory: about 1 exit in 28 aborted with 'corrupted double-linked list'."""
    code = SHORT_RUN.format(ssp=str(REPO / "ssp"), fmus=str(fmu_dir), isolate=False, runs=2)
    results = _loop(lambda i: [sys.executable, "-c", code], 30)
    bad = [r for r in results if r[0] != 0 or "done" not in r[1]]
    assert not bad, bad[:3]


@pytest.mark.slow
def test_fdi_cosim_exits_0_every_time(packed, tmp_path):
    # --no-plot: what is tested is the exit of a process that ran the FMUs (matplotlib would double its time)
    results = _loop(lambda i: [sys.executable, "-m", "fdi", "cosim", "--ssp", str(packed), "--duration", "0.2",
                               "--no-plot", "--out", str(tmp_path / f"co{i}")], 30)
    bad = [r for r in results if r[0] != 0 or "written to" not in r[1]]
    assert not bad, bad[:3]


@pytest.mark.slow
def test_raising_plant_is_reported_and_exits_2_every_time(plants, packed, tmp_path):
    results = _loop(lambda i: [sys.executable, "-m", "fdi", "cosim", "--ssp", str(packed), "--plant",
                               str(plants["HostileRaise"]), "--duration", "0.2", "--out", str(tmp_path / f"co{i}")], 10)
    for rc, text in results:
        assert rc == 2, text
        assert "fdi: error: component 'RobotPlant' (HostileRaise.fmu): fmi2DoStep failed with status FATAL in " \
               "macro step 50 at t = 0.05 s" in text and "plant blew up" in text and "Traceback" not in text


def test_raising_plant_in_process_frees_what_it_can_and_exits_0(plants, fmu_dir):
    """The raising instance is left alone (pythonfmu already released its Python objects), the others are
    freed; three failing runs, a garbage collection and the exit: no segmentation fault, 5 processes."""
    code = f"""
import gc
from fdi.fmi.master import CoSimulation, CosimError
from fdi.simulation import Scenario
from fdi.studies.cosim import cosim_scenario
with CoSimulation({str(REPO / "ssp")!r}, fmus={str(fmu_dir)!r},
                  replace={{"RobotPlant": {str(plants["HostileRaise"])!r}}}, isolate=False) as cs:
    for _ in range(3):
        try:
            cosim_scenario(Scenario(duration=0.2), cosim=cs)
        except CosimError as exc:
            assert "plant blew up" in str(exc)
    gc.collect()
print("done", flush=True)
"""
    for rc, text in _loop(lambda i: [sys.executable, "-c", code], 5):
        assert rc == 0 and "done" in text, text


def test_a_freed_pythonfmu_library_is_finalised(fmu_dir):
    """Every freed pythonfmu instance has its library's static state reset (the exit-time fix).  In a process
    of its own: pythonfmu FMUs are never instantiated in the test process."""
    code = f"""
import fdi.fmi.master as M
import fdi.fmi.master_instances as I
calls = []
orig = I._pythonfmu_finalize
I._pythonfmu_finalize = lambda dll: (calls.append(dll), orig(dll))
with M.CoSimulation({str(REPO / "ssp")!r}, fmus={str(fmu_dir)!r}, isolate=False) as cs:
    cs.run(0.01, 1e-3)
    cs.run(0.01, 1e-3)
print("finalised", len(calls), flush=True)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=ENV)
    assert p.returncode == 0 and "finalised 10" in p.stdout, p.stdout + p.stderr


# --------------------------------------------------------------------------------------------------------
# FMUs that raise, crash, exit: one error naming the component, the call, the step and the time

@pytest.mark.parametrize("mode,expected", [
    ("raise", r"component 'RobotPlant' \(Hostile.fmu\): fmi2DoStep failed with status FATAL in macro step 50 at "
              r"t = 0.05 s; FMU log:\n.*RuntimeError\('plant blew up at t=0.05'\)"),
    ("sysexit", r"fmi2DoStep failed with status FATAL in macro step 50 .*SystemExit\(3\)"),
    ("kbint", r"fmi2DoStep failed with status FATAL in macro step 50 .*KeyboardInterrupt"),
    ("recursion", r"fmi2DoStep failed with status FATAL in macro step 50 .*maximum recursion depth exceeded"),
    ("segv", r"component 'RobotPlant' \(Hostile.fmu\): the FMU host process was killed by SIGSEGV during "
             r"fmi2DoStep in macro step 50 \(t = 0.05 s\)"),
    ("exit", r"component 'RobotPlant' \(Hostile.fmu\): the FMU host process exited with status 7 during fmi2DoStep "
             r"in macro step 50 \(t = 0.05 s\)"),
    ("raise_init", r"fmi2ExitInitializationMode failed with status FATAL at t = 0 s; FMU log:\n.*no initial state"),
])
def test_a_misbehaving_plant_is_named_and_the_next_run_works(hostile, mode, expected):
    with pytest.raises(CosimError, match="(?s)" + expected) as err:
        _run(hostile, mode)
    assert err.value.component == "RobotPlant"
    ok = _run(hostile, "ok")  # same co-simulation, a new instance (and a new host after a crash)
    assert ok.cosim.steps == 200


def test_a_plant_that_fails_to_terminate_keeps_its_results(hostile):
    res = _run(hostile, "raise_term")
    assert res.cosim.steps == 200
    assert any("fmi2Terminate failed with status FATAL (the results stand)" in m
               for m in res.cosim.logs["RobotPlant"])


def test_a_log_flood_is_bounded(hostile):
    res = _run(hostile, "flood", duration=0.1)  # 2000 warnings a step from t = 0.05 s: 100 000 messages
    log = res.cosim.logs["RobotPlant"]
    assert len(log) == M._LOG_KEEP and log[-1] == "[WARNING] flood 1999"


def test_a_host_killed_from_outside_is_reported(hostile):
    import threading
    key = (os.getpid(), threading.get_ident())

    def killer():  # kill the host once RobotPlant (component 4) is in its sleep, from macro step 50 on
        for _ in range(1200):
            host = M._HOSTS.get(key)
            if host is not None and host.alive():
                k, ci, _ = M._decode(host.progress[0])
                if k >= 50 and ci == 4:
                    os.kill(host.proc.pid, signal.SIGKILL)
                    return
            time.sleep(0.05)

    t = threading.Thread(target=killer)
    t.start()
    with pytest.raises(CosimError, match=r"component 'RobotPlant' \(Hostile.fmu\): the FMU host process was killed "
                                         r"by SIGKILL during fmi2DoStep in macro step 50 \(t = 0.05 s\)"):
        _run(hostile, "sleep", duration=0.2)
    t.join()
    assert _run(hostile, "ok").cosim.steps == 200


# --------------------------------------------------------------------------------------------------------
# hangs: a call that does not return is stopped after the time-out

@pytest.mark.parametrize("mode", ["hang", "sleep"])
def test_a_hanging_call_times_out(hostile, mode):
    t = time.monotonic()
    with pytest.raises(CosimError, match=r"component 'RobotPlant' \(Hostile.fmu\): fmi2DoStep did not return within "
                                         r"2 s in macro step 50 \(t = 0.05 s\); the FMU host process was stopped"):
        _run(hostile, mode, timeout=2)
    assert time.monotonic() - t < 30
    assert _hosts_of(os.getpid()) == []  # stopped, and no new one until the next run
    assert _run(hostile, "ok").cosim.steps == 200


def test_a_hanging_instantiate_times_out(plants, fmu_dir):
    with CoSimulation(default_system(), fmus=fmu_dir, replace={"RobotPlant": plants["HostileSlowInit"]},
                      timeout=3) as cs:
        with pytest.raises(CosimError, match=r"component 'RobotPlant' \(HostileSlowInit.fmu\): fmi2Instantiate did "
                                             r"not return within 3 s at set-up \(t = 0 s\)"):
            cosim_scenario(Scenario(duration=0.1), cosim=cs)


def test_what_an_fmu_started_is_stopped_with_it(hostile, tmp_path, monkeypatch):
    pidfile = tmp_path / "child.pid"
    monkeypatch.setenv("FDI_TEST_CHILD_PID", str(pidfile))
    M.shutdown_hosts()  # a new host, which sees the variable
    with pytest.raises(CosimError, match="did not return within 3 s"):
        _run(hostile, "spawn_hang", timeout=3)
    child = int(pidfile.read_text())
    for _ in range(50):
        if not _alive(child):
            break
        time.sleep(0.1)
    assert not _alive(child), "the FMU's own child process outlived the host"


def test_timeout_values(toy, tmp_path):
    for bad in (-1, "soon", float("nan")):
        with pytest.raises(CosimError, match="timeout must be a number of seconds"):
            CoSimulation(toy, timeout=bad)
    assert CoSimulation(toy, timeout=0).timeout is None and CoSimulation(toy, timeout=math.inf).timeout is None
    os.environ["FDI_FMU_TIMEOUT"] = "7.5"
    try:
        assert CoSimulation(toy).timeout == 7.5
        os.environ["FDI_FMU_TIMEOUT"] = "never"
        with pytest.raises(CosimError, match="FDI_FMU_TIMEOUT must be a number of seconds"):
            CoSimulation(toy)
    finally:
        del os.environ["FDI_FMU_TIMEOUT"]
    assert _cli("cosim", "--timeout", "-3").returncode == 2


# --------------------------------------------------------------------------------------------------------
# Ctrl-C: one stops the command, what was done stays, nothing is left running

def _interrupt(argv, ready, timeout=180):
    p = subprocess.Popen([sys.executable, "-m", "fdi", *map(str, argv)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=ENV,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.monotonic()
    while not ready(p.pid) and time.monotonic() - t0 < timeout:
        assert p.poll() is None, p.communicate()
        time.sleep(0.2)
    time.sleep(1.0)
    hosts = _hosts_of(p.pid)
    sent = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    return p.returncode, out, err, time.monotonic() - sent, hosts


def test_one_ctrl_c_stops_fdi_validate_on_a_hanging_plant(plants, fmu_dir, tmp_path):
    out = tmp_path / "val"

    def hanging(pid):  # the first scenario is in its hang (the host has been stepping for a while)
        return (out / "report.json").is_file() and bool(_hosts_of(pid))

    rc, stdout, stderr, took, hosts = _interrupt(
        ["validate", "--plant", plants["HostileHang"], "--fmus", fmu_dir, "--out", out, "--fault-time", "1",
         "--duration", "2", "--severities", "none", "--only", "fault-free,fault 1"], hanging)
    assert rc == 130, stdout + stderr
    assert took < 15 and "Traceback" not in stderr
    assert "interrupted" in stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] and rep["run"] == 0 and (out / "report.md").is_file()
    assert hosts and not any(_alive(h) for h in hosts)


def test_one_ctrl_c_stops_fdi_cosim_on_a_hanging_plant(plants, packed, tmp_path):
    rc, stdout, stderr, took, hosts = _interrupt(
        ["cosim", "--plant", plants["HostileHang"], "--ssp", packed, "--duration", "1", "--out", tmp_path / "co"],
        lambda pid: bool(_hosts_of(pid)))
    assert rc == 130 and took < 15 and "Traceback" not in stderr, stderr
    assert hosts and not any(_alive(h) for h in hosts)


def test_a_killed_caller_takes_its_host_with_it(plants, fmu_dir):
    code = f"""
from fdi.fmi.master import CoSimulation
from fdi.simulation import Scenario
from fdi.studies.cosim import cosim_scenario
cs = CoSimulation({str(REPO / "ssp")!r}, fmus={str(fmu_dir)!r},
                  replace={{"RobotPlant": {str(plants["HostileHang"])!r}}})
cosim_scenario(Scenario(duration=1.0), cosim=cs)
"""
    p = subprocess.Popen([sys.executable, "-c", code], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while not _hosts_of(p.pid) and time.monotonic() - t0 < 120:
        time.sleep(0.2)
    hosts = _hosts_of(p.pid)
    assert hosts
    p.kill()
    p.wait()
    for _ in range(50):
        if not any(_alive(h) for h in hosts):
            break
        time.sleep(0.1)
    assert not any(_alive(h) for h in hosts)


# --------------------------------------------------------------------------------------------------------
# non-finite outputs are blamed on the FMU that produced them

def test_nan_output_is_blamed_on_the_plant(hostile):
    for order in ("gauss-seidel", "jacobi"):
        with pytest.raises(CosimError, match=r"component 'RobotPlant' \(Hostile.fmu\): output VX = nan at t = "
                                             r"0.051 s, after fmi2DoStep in macro step 50 \(t = 0.05 s\)"):
            _run(hostile, "nan", order=order)


def test_infinite_initial_output_is_named(hostile):
    with pytest.raises(CosimError, match=r"component 'RobotPlant' \(Hostile.fmu\): output X = inf after "
                                         r"initialisation \(t = 0 s\)"):
        _run(hostile, "inf_init")


def test_fdi_cosim_blames_the_plant_for_its_nan(plants, packed, tmp_path):
    p = _cli("cosim", "--plant", plants["HostileNan"], "--ssp", packed, "--duration", "0.2", "--out", tmp_path)
    assert p.returncode == 2
    assert p.stderr.startswith("fdi: error: component 'RobotPlant' (HostileNan.fmu): output VX = nan at t = 0.051 s")
    assert "SensorNoise" not in p.stderr and "Traceback" not in p.stderr


# --------------------------------------------------------------------------------------------------------
# parameter values: every one in the SSD/SSV checked when the system is read, every override when it runs

@pytest.mark.parametrize("typed,expected", [
    (("Boolean", True), "is a Real; got Boolean True"),
    (("Real", float("nan")), "is a Real; got Real nan, expected a finite number"),
    (("String", "soon"), "is a Real; got String 'soon'"),
])
def test_a_bad_ssv_value_is_refused_even_when_overridden(fmu_dir, tmp_path, typed, expected):
    system = robot_system("fault 1")
    (rel, ps), = system.components["FaultInjection"].bindings
    ps.values["fault_time1"] = typed
    with pytest.raises(CosimError, match=rf"{rel}: component 'FaultInjection': parameter 'fault_time1' {expected}"):
        CoSimulation(system, fmus=fmu_dir)
    # from the file, on the command line, where the scenario options override fault_time1: exit 2, one line
    p = _cli("cosim", "--ssp", pack_ssp(tmp_path / "bad.ssp", fmu_dir, system=system), "--faults", "1",
             "--fault-time", "0.1",
             "--duration", "0.2", "--out", tmp_path / "co")
    assert p.returncode == 2, p.stdout + p.stderr
    assert f"bad.ssp -> {rel}: component 'FaultInjection': parameter 'fault_time1' {expected}" \
        in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_a_binding_to_a_variable_the_fmu_lacks(fmu_dir):
    s = read_ssd(REPO / "ssp")
    s.components["SensorNoise"].bindings.append(("resources/extra.ssv", ParameterSet.from_values("x", {"gain": 2.0})))
    with pytest.raises(CosimError, match=r"SystemStructure.ssd -> resources/extra.ssv: .*parameter 'gain' does not "
                                         r"exist in the FMU"):
        CoSimulation(s, fmus=fmu_dir)


def test_hostile_parameter_overrides(toy):
    with CoSimulation(toy, sequence=["G", "Int"]) as cs:
        for name, value, expected in [
                ("G.k", 10 ** 400, r"parameter 'k' is a Real; got 1000"),   # OverflowError before
                ("G.k", "1.5", r"parameter 'k' is a Real; got '1.5'"),
                ("G.k", np.bool_(True), r"parameter 'k' is a Real; got (np\.)?True"),
                ("G.k", float("inf"), r"got inf, expected a finite number"),
                ("Int.x0", [1.0], r"parameter 'x0' is a Real; got \[1.0\]")]:
            with pytest.raises(CosimError, match=expected):
                cs.run(0.1, 0.01, parameters={name: value})
        with pytest.raises(CosimError, match="recorded variable 'Int.y' is listed twice"):
            cs.run(0.1, 0.01, record=["Int.y", "Int.y"])
        with pytest.raises(CosimError, match="start time must be finite"):
            cs.run(0.1, 0.01, start_time=float("nan"))
        with pytest.raises(CosimError, match="too many to run"):
            cs.run(1e10, 1e-9)
        assert cs.run(0.1, 0.01).steps == 10


# --------------------------------------------------------------------------------------------------------
# malformed FMU files: one line naming the file and the member, no temporary folder left

def _rezip(src, dst, rename=None, drop=(), add=(), corrupt=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            data = zin.read(item.filename)
            if corrupt and item.filename == corrupt:
                data = b"\x7fELF but not really" * 10
            name = (rename or {}).get(item.filename, item.filename)
            zout.writestr(name, data)
        for name, data in add:
            zout.writestr(name, data)
    return dst


def _flip_crc(src, dst, member):
    shutil.copy(src, dst)
    with zipfile.ZipFile(dst) as zf:
        info = zf.getinfo(member)
    raw = bytearray(dst.read_bytes())
    pos = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    raw[pos + 10] ^= 0xFF  # inside the member's data: the CRC no longer matches (or it does not inflate)
    dst.write_bytes(bytes(raw))
    return dst


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def test_malformed_fmu_files_are_one_line_and_leave_nothing(plants, fmu_dir, packed, tmp_path, private_tmp):
    good = plants["Hostile"]
    so = "binaries/linux64/Hostile.so"
    cases = {
        "absolute.fmu": (lambda p: _rezip(good, p, add=[("/etc/evil.txt", b"x")]),
                         "member '/etc/evil.txt' has an absolute path"),
        "dotdot.fmu": (lambda p: _rezip(good, p, add=[("resources/../../evil.txt", b"x")]),
                       "member 'resources/../../evil.txt' leaves the archive's folder"),
        "backslash.fmu": (lambda p: _rezip(good, p, add=[("resources\\evil.txt", b"x")]),
                          "member 'resources\\\\evil.txt' has a backslash"),
        "nomd.fmu": (lambda p: _rezip(good, p, drop=("modelDescription.xml",)), "has no modelDescription.xml"),
        "truncated.fmu": (lambda p: p.write_bytes(good.read_bytes()[: good.stat().st_size // 2]),
                          "is not an FMU: it is not a ZIP archive"),
        "crc.fmu": (lambda p: _flip_crc(good, p, "resources/Hostile.py"), "resources/Hostile.py"),
        "nobinary.fmu": (lambda p: _rezip(good, p, drop=(so,)), f"has no binary for this platform ({so})"),
        "folder.fmu": (lambda p: p.mkdir(), "is a folder; expected an FMU file"),
    }
    for name, (make, expected) in cases.items():
        path = tmp_path / name
        make(path)
        if sys.platform != "linux" and "binary" in name:
            continue
        with pytest.raises(CosimError) as err:
            CoSimulation(default_system(), fmus=fmu_dir, replace={"RobotPlant": path})
        msg = str(err.value)
        assert expected in msg and name in msg and "\n" not in msg, (name, msg)
        assert list(private_tmp.iterdir()) == [], name
        p = _cli("cosim", "--plant", path, "--ssp", packed, "--duration", "0.1", "--out", tmp_path / "co")
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and expected in p.stderr, (name, p.stderr)


def test_a_broken_binary_is_named_and_the_cwd_kept(plants, fmu_dir, tmp_path):
    """In this process (RobotPlant first in the sequence: nothing else is loaded before it fails)."""
    bad = _rezip(plants["Hostile"], tmp_path / "BadBinary.fmu", corrupt="binaries/linux64/Hostile.so")
    cwd = os.getcwd()
    seq = ["RobotPlant", "SensorNoise", "Diagnoser", "Supervisor", "FaultInjection"]
    with CoSimulation(default_system(), fmus=fmu_dir, replace={"RobotPlant": bad}, isolate=False, sequence=seq) as cs:
        with pytest.raises(CosimError, match=r"component 'RobotPlant' \(BadBinary.fmu\): cannot load its binary "
                                             r"binaries/linux64/Hostile.so: .*(invalid ELF header|file too short|"
                                             r"wrong ELF class)"):
            cosim_scenario(Scenario(duration=0.1), cosim=cs)
    assert os.getcwd() == cwd  # FMPy changes into the library's folder and stays there when loading fails
    with CoSimulation(default_system(), fmus=fmu_dir, replace={"RobotPlant": bad}) as cs:  # isolated: the same
        with pytest.raises(CosimError, match=r"cannot load its binary binaries/linux64/Hostile.so"):
            cosim_scenario(Scenario(duration=0.1), cosim=cs)


def test_fmu_archive_problems_and_the_contract(plants, tmp_path):
    bad = _rezip(plants["Hostile"], tmp_path / "Abs.fmu", add=[("/abs/x", b"x")])
    assert fmu_archive_problems(plants["Hostile"]) == []
    assert fmu_archive_problems(bad) == ["member '/abs/x' has an absolute path; the members of an FMU must be "
                                         "relative"]
    from fdi.fmi.contract import check_plant
    assert check_plant(bad).problems == ["Abs.fmu: member '/abs/x' has an absolute path; the members of an FMU "
                                         "must be relative"]


def test_fdi_validate_times_out_a_hanging_plant_and_goes_on(plants, fmu_dir, tmp_path):
    rep = validate_plant(plants["HostileHang"], tmp_path / "val", base=Scenario(duration=2.0), fault_time=1.0,
                         severities=(), fmu_dir=fmu_dir, only=["fault-free", "fault 1"], timeout=2)
    assert not rep.ok and len(rep.scenarios) == 2
    for e in rep.scenarios:
        assert e["status"] == "error" and "fmi2DoStep did not return within 2 s in macro step 50" in e["reason"]
    saved = json.loads((tmp_path / "val" / "report.json").read_text())
    assert saved["errors"] == ["fault-free", "fault 1"] and saved["complete"]


# --------------------------------------------------------------------------------------------------------
# a small system of its own for the argument checks

@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder
    from test_cosim import GAIN, INTEGRATOR, toy_system
    d = tmp_path_factory.mktemp("toyR")
    for name, text in {"IntegratorR": INTEGRATOR.format(name="IntegratorR", u="u", y="y", x0="x0"),
                       "GainR": GAIN.replace("class Gain(", "class GainR(")}.items():
        script = d / f"{name}.py"
        script.write_text(text)
        FmuBuilder.build_FMU(script, dest=d)
    shutil.copy(d / "IntegratorR.fmu", d / "Integrator.fmu")
    shutil.copy(d / "GainR.fmu", d / "Gain.fmu")
    return toy_system(d)


def test_integer_and_string_overrides_that_c_cannot_hold(hostile):
    sc = Scenario(duration=0.1)
    with pytest.raises(CosimError, match=r"component 'RobotPlant': parameter 'mode' is a 32-bit Integer; got "
                                         r"1099511627776, outside \[-2147483648, 2147483647\]"):
        cosim_scenario(sc, cosim=hostile, parameters={"RobotPlant.mode": 2 ** 40})  # ctypes would wrap it to 0
    with pytest.raises(CosimError, match=r"parameter 'trajectory' is a String with a NUL character"):
        cosim_scenario(sc, cosim=hostile, parameters={"Supervisor.trajectory": "{}\x00"})
    assert cosim_scenario(sc, cosim=hostile).cosim.steps == 100


@pytest.mark.parametrize("mode", ["raise", "nan", "kbint"])
@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_the_compiled_loop_reports_failures_as_the_python_loop(hostile, mode, order):
    """The same failure, the same words: the component, the call, the macro step and the time (both loops)."""
    msgs = {}
    for loop in ("compiled", "python"):
        with pytest.raises(CosimError) as err:
            hostile.run(0.2, 1e-3, parameters={"RobotPlant.mode": MODES[mode]}, order=order, loop=loop)
        msgs[loop] = (str(err.value).split("; FMU log:")[0], err.value.component)
    assert msgs["compiled"] == msgs["python"]
    assert "macro step 50" in msgs["compiled"][0] and msgs["compiled"][1] == "RobotPlant"

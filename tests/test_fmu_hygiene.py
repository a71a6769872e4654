"""FMUs any FMI tool can import and trust: really built by pythonfmu (conftest ``fmu_dir``), really run.

Many FMUs in one process (any mix, any order, two builds of one FMU alive at once, the host's own fdi
untouched), memory and temporary folders over 1000 instantiations, the FMU state restored and replayed bit
for bit, reproducible builds, the run-time requirements of the documentation (each FMU run in a venv holding
only those), missing modules reported at instantiation without debug logging, the packed systems.
"""

import html
import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _env import clean_env  # tests/_env.py
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.ssp.simulation import simulate_ssp
from fmpy.validation import validate_fmu

import fdi
from fdi.fmi import cthost
from fdi.fmi.build import NATIVE_NAME, SYSTEM_SSP, build_fmus, declared_ranges, find_fmu_src
from fdi.fmi.log import logging_callbacks, release_callbacks
from fdi.fmi.master import CoSimulation
from fdi.fmi.ssp import fmpy_parameter_set, read_ssd
from fdi.model import INPUT_NAMES, PAPER_TORQUES, STATE_NAMES
from fdi.simulation import Scenario, parse_faults, simulate

PYTHONFMU = ("Diagnoser", "FaultInjection", "RobotPlant", "RobotPlantHiFi", "RobotPlantLinear", "SensorNoise",
             "Supervisor")
H = 1e-3


def _run_python(code, tmp_path, python=sys.executable, timeout=900, env=None):
    e = clean_env(tmp_path, **{"TMPDIR": str(tmp_path), **(env or {})})
    return subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=e)


class Instance:
    """One instance through FMPy's FMU2Slave, inputs from a table, outputs recorded."""

    def __init__(self, path, name, unzipdir=None, logging_on=True, **start):
        self.md = read_model_description(str(path))
        self.dir = unzipdir or extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}
        self.ins = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.messages = []
        self.callbacks = logging_callbacks(self.messages)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging_on)
        self.fmu.setupExperiment(startTime=0.0, stopTime=1.0)
        self.fmu.enterInitializationMode()
        self.set(**start)
        self.fmu.exitInitializationMode()

    def set(self, **values):
        for name, v in values.items():
            t = self.type[name]
            if t == "Real":
                self.fmu.setReal([self.vr[name]], [float(v)])
            elif t == "Boolean":
                self.fmu.setBoolean([self.vr[name]], [bool(v)])
            elif t == "Integer":
                self.fmu.setInteger([self.vr[name]], [int(v)])
            else:
                self.fmu.setString([self.vr[name]], [str(v)])

    def outputs(self):
        out = []
        for n in self.outs:
            f = {"Real": self.fmu.getReal, "Boolean": self.fmu.getBoolean, "Integer": self.fmu.getInteger}[self.type[n]]
            out.append(float(f([self.vr[n]])[0]))
        return out

    def run(self, inputs, k0, k1):
        rows = []
        for k in range(k0, k1):
            self.set(**dict(zip(self.ins, inputs[k])))
            self.fmu.doStep(k * H, H)
            rows.append(self.outputs())
        return np.array(rows)

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        release_callbacks(self.callbacks)


# ---------------------------------------------------------------------------------------------------------
# item 1: many FMUs in one process

def test_any_mix_of_fmus_in_one_process_in_any_order(fmu_dir, tmp_path):
    """The issue's command and more: every FMU after every other, each extracted and deleted by simulate_fmu."""
    order = ["Diagnoser", "RobotPlant", "SensorNoise", "Diagnoser", "Supervisor", "RobotPlantHiFi", "FaultInjection",
             "RobotPlantLinear", "RobotPlant", "Diagnoser", NATIVE_NAME, "Supervisor", "SensorNoise"]
    code = f"""
import sys, fmpy
n0 = len(sys.path)
for name in {order!r}:
    r = fmpy.simulate_fmu({str(fmu_dir)!r} + '/' + name + '.fmu', stop_time=0.05)
    assert len(r) == 51, (name, len(r))
assert len(sys.path) == n0, sys.path          # every FMU took its folder out of sys.path again
assert 'fdi' not in sys.modules                 # the process never imported fdi: the FMUs ran their own
print('ok', sorted(m for m in sys.modules if m.startswith('_fdi_') and m.count('.') == 0))
"""
    proc = _run_python(code, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("ok")
    assert len(re.findall(r"'_fdi_[0-9a-f]{16}'", proc.stdout)) == 1  # one copy of fdi, shared by every FMU
    assert [p for p in tmp_path.iterdir() if p.is_dir() and p.name.startswith("tmp")] == []  # no folder left


def _variant(tmp_path, threshold):
    """The Diagnoser built from a copy of fmu_src whose default threshold differs (another content, another GUID)."""
    src = tmp_path / "fmu_src"
    shutil.copytree(find_fmu_src(), src, ignore=shutil.ignore_patterns("__pycache__"))
    script = src / "Diagnoser" / "Diagnoser.py"
    text = script.read_text()
    assert "start=(0.1, 8e-4, 1e-3)" in text
    script.write_text(text.replace("start=(0.1, 8e-4, 1e-3)", f"start=(0.1, {threshold!r}, 1e-3)"))
    return build_fmus(tmp_path / "variant", names=["Diagnoser"], src=src, ssp=False)["Diagnoser"]


def test_two_builds_of_one_fmu_alive_at_once_each_run_their_own_code(fmu_dir, tmp_path):
    """Same model name, different content, instances interleaved; the test process's own fdi is left alone."""
    mine = sys.modules["fdi"]
    other = _variant(tmp_path, 5e-4)
    assert read_model_description(str(other)).guid != read_model_description(str(fmu_dir / "Diagnoser.fmu")).guid
    res = simulate(Scenario(faults=parse_faults("1", time=0.1), duration=0.4))
    inputs = np.hstack([res.y, np.vstack([res.u_cmd[:1], res.u_cmd[:-1]])])
    a = Instance(fmu_dir / "Diagnoser.fmu", "a")
    b = Instance(other, "b")
    c = Instance(fmu_dir / "Diagnoser.fmu", "c")
    try:
        got = {u: [] for u in "abc"}
        for k in range(len(res.t)):
            for key, unit in zip("abc", (a, b, c)):
                got[key].append(unit.run(inputs, k, k + 1)[0])
        thr = [u.fmu.getReal([u.vr["threshold"]])[0] for u in (a, b, c)]
    finally:
        for u in (a, b, c):
            u.free()
    assert thr == [8e-4, 5e-4, 8e-4]  # each instance has its own build's class
    A, B, C = (np.array(got[k]) for k in "abc")
    np.testing.assert_array_equal(A, C)
    np.testing.assert_array_equal(A[:, :3], B[:, :3])  # the same residuals ...
    flags_a, flags_b = A[:, 3:6].astype(bool), B[:, 3:6].astype(bool)
    assert np.argmax(flags_b[:, 0]) < np.argmax(flags_a[:, 0])  # ... the lower threshold latches first
    assert sys.modules["fdi"] is mine and not any(k.startswith("fdi.") and getattr(v, "__name__", "") != k
                                                  for k, v in sys.modules.items())


def test_five_fmus_alive_in_two_co_simulations_at_once(fmu_dir):
    """Two masters over two extractions of the same FMUs, stepped in turn: no clash."""
    sc = dict(duration=0.3, step=H, parameters={"FaultInjection.fault_time1": 0.1, "FaultInjection.severity1": 1.0},
              record=["Diagnoser.r1", "Diagnoser.fault1", "RobotPlant.X"])
    with CoSimulation(fmu_dir / SYSTEM_SSP["python"]) as one, CoSimulation(fmu_dir / SYSTEM_SSP["python"]) as two:
        r1 = one.run(sc["duration"], sc["step"], parameters=sc["parameters"], record=sc["record"])
        r2 = two.run(sc["duration"], sc["step"], parameters=sc["parameters"], record=sc["record"])
        r3 = one.run(sc["duration"], sc["step"], parameters=sc["parameters"], record=sc["record"])
    for name in sc["record"]:
        np.testing.assert_array_equal(r1.data[name], r2.data[name])
        np.testing.assert_array_equal(r1.data[name], r3.data[name])
    assert r1.data["Diagnoser.fault1"][-1]


# ---------------------------------------------------------------------------------------------------------
# item 1: memory over 1000 instantiations

def test_memory_is_flat_over_1000_instantiations_and_no_folder_is_left(fmu_dir, tmp_path):
    """pythonfmu 0.7.0 re-runs the slave script at every instantiation; before the repair the Diagnoser grew
    ~33 kB per cycle (the binary kept every re-created class alive), then 0.8 kB (the strings it made of the one class
    left for it to scan), and sys.path grew by one entry.  The slave
    holds no reference cycle either, so it is freed at fmi2FreeInstance, not at the next garbage collection.
    (fmi2FreeInstance itself: FMPy's FMU2Slave.freeInstance also unloads the library.)"""
    code = f"""
import gc, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
def rss():
    return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS')).split()[1])
path = {str(fmu_dir / 'Diagnoser.fmu')!r}
md = read_model_description(path)
d = extract(path, unzipdir=os.path.join(os.environ['TMPDIR'], 'fmu'))
f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier='Diagnoser', instanceName='x')
def cycle():
    f.instantiate(loggingOn=False)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    for k in range(3):
        f.doStep(k * 1e-3, 1e-3)
    f.terminate()
    f.fmi2FreeInstance(f.component)
for _ in range(300):
    cycle()
gc.collect()
r0, n0 = rss(), len(sys.path)
ref0 = sys.getrefcount(sys.modules['Diagnoser'].__dict__)
for _ in range(1000):
    cycle()
gc.collect()
print(rss() - r0, len(sys.path) - n0, sys.getrefcount(sys.modules['Diagnoser'].__dict__) - ref0)
"""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = _run_python(code, tmp_path, timeout=1800, env={"TMPDIR": str(tmp)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    grown_kb, path_grown, refs = map(int, proc.stdout.split())
    print(f"RSS grew {grown_kb} kB over 1000 instantiations ({grown_kb / 1000:.2f} kB each)")
    assert path_grown == 0 and refs == 0
    # 0.8 MB when the binary had one class to scan.  Now nothing grows with the cycles (tracemalloc), and RSS moves
    # as for the same design and steps without any FMU: +120 kB over the same 1000 cycles (the allocator settling)
    assert grown_kb <= 400, grown_kb
    assert sorted(p.name for p in tmp.iterdir()) == ["fmu"]  # no temporary folder left behind


# ---------------------------------------------------------------------------------------------------------
# item 2: FMU state

STATE_CASES = {
    "Diagnoser": {}, "Diagnoser-decoupled": {"decoupled": True}, "SensorNoise": {"seed": 3},
    "RobotPlant": {}, "RobotPlantHiFi": {}, "RobotPlantLinear": {"zoh": False}, "FaultInjection":
    {"fault_time1": 0.15, "severity1": 0.5}, "Supervisor": {"stop_delay": 0.05},
    "Supervisor-trajectory": {"trajectory": '{"name": "circle", "radius": 0.2, "speed": 0.02}'},
    NATIVE_NAME: {},
}


def _case_inputs(unit, n, rng):
    """Inputs that change every step around each input's start value (Booleans switching on halfway)."""
    rows = []
    for k in range(n):
        row = []
        for name in unit.ins:
            if unit.type[name] == "Boolean":
                row.append(k >= n // 2)
            else:
                v = next(x for x in unit.md.modelVariables if x.name == name).start
                row.append(float(v or 0.0) + 1e-3 * rng.standard_normal())
        rows.append(row)
    return rows


@pytest.mark.parametrize("case", sorted(STATE_CASES))
def test_state_restored_and_replayed_bit_for_bit(fmu_dir, case):
    """getFMUstate at k, run on, setFMUstate, replay: the same outputs bit for bit; and in a fresh instance from
    the serialised bytes.  A fresh instance run from k differs (the state is not only the variables)."""
    name = case.split("-")[0]
    path = fmu_dir / f"{name}.fmu"
    md = read_model_description(str(path))
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    unzipdir = extract(str(path))
    a = Instance(path, "a", unzipdir, **STATE_CASES[case])
    b = Instance(path, "b", unzipdir, **STATE_CASES[case])
    try:
        inputs = _case_inputs(a, 300, np.random.default_rng(7))
        a.run(inputs, 0, 120)
        state = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(state)
        first = a.run(inputs, 120, 300)
        a.fmu.setFMUstate(state)
        again = a.run(inputs, 120, 300)
        a.fmu.setFMUstate(state)  # a state can be restored more than once
        third = a.run(inputs, 120, 300)
        a.fmu.freeFMUstate(state)
        fresh = b.run(inputs, 120, 300)  # without the state: another run
        restored = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(restored)
        b.fmu.freeFMUstate(restored)
        from_bytes = b.run(inputs, 120, 300)
    finally:
        a.free()
        b.free()
    assert np.array_equal(first, again) and np.array_equal(first, third) and np.array_equal(first, from_bytes)
    if name not in ("Supervisor", "FaultInjection"):  # memoryless blocks: nothing the variables do not hold
        assert not np.array_equal(first, fresh)


def test_a_state_of_another_fmu_is_refused(fmu_dir):
    a = Instance(fmu_dir / "SensorNoise.fmu", "a")
    b = Instance(fmu_dir / "FaultInjection.fmu", "b")
    try:
        blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
        state = b.fmu.deSerializeFMUstate(blob)
        with pytest.raises(FMICallException):
            b.fmu.setFMUstate(state)
        assert "this FMU state is not one of FaultInjection" in " ".join(m for _, m in b.messages)
    finally:
        a.free()
        b.free()


def test_closed_loop_restored_from_saved_states_replays_bit_for_bit(fmu_dir):
    """The five FMUs of the robot (Gauss-Seidel, fault at 0.2 s), every state saved at 0.15 s and restored."""
    names = ("RobotPlant", "SensorNoise", "Diagnoser", "Supervisor", "FaultInjection")
    u = {n: Instance(fmu_dir / f"{n}.fmu", n.lower()) for n in names}
    u["FaultInjection"].set(fault_time1=0.2, severity1=1.0)
    plant, noise, diag, sup, inj = (u[n] for n in names)

    def loop(k0, k1, u_prev):
        rows = []
        for k in range(k0, k1):
            t = k * H
            x = plant.fmu.getReal([plant.vr[n] for n in STATE_NAMES])
            noise.fmu.setReal([noise.vr[n + "_true"] for n in STATE_NAMES], x)
            noise.fmu.doStep(t, H)
            y = noise.fmu.getReal([noise.vr[n] for n in STATE_NAMES])
            diag.fmu.setReal([diag.vr[n] for n in STATE_NAMES + INPUT_NAMES], y + u_prev)
            diag.fmu.doStep(t, H)
            r = diag.fmu.getReal([diag.vr[n] for n in ("r1", "r2", "r3")])
            sup.fmu.setBoolean([sup.vr["fault_detected"]], diag.fmu.getBoolean([diag.vr["fault_detected"]]))
            sup.fmu.doStep(t, H)
            u_prev = sup.fmu.getReal([sup.vr[n] for n in INPUT_NAMES])
            inj.fmu.setReal([inj.vr[n + "_cmd"] for n in INPUT_NAMES], u_prev)
            inj.fmu.doStep(t, H)
            plant.fmu.setReal([plant.vr[n] for n in INPUT_NAMES], inj.fmu.getReal([inj.vr[n] for n in INPUT_NAMES]))
            plant.fmu.doStep(t, H)
            rows.append(x + y + r + u_prev)
        return np.array(rows), u_prev

    try:
        _, u_prev = loop(0, 150, list(PAPER_TORQUES))
        states = {n: v.fmu.getFMUstate() for n, v in u.items()}
        first, _ = loop(150, 500, u_prev)
        for n, v in u.items():
            v.fmu.setFMUstate(states[n])
            v.fmu.freeFMUstate(states[n])
        again, _ = loop(150, 500, u_prev)
        flag = diag.fmu.getBoolean([diag.vr["fault1"]])[0]
    finally:
        for v in u.values():
            v.free()
    assert flag and np.array_equal(first, again)


# ---------------------------------------------------------------------------------------------------------
# item 3: reproducible builds

def test_builds_are_byte_for_byte_reproducible(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("FDI_BUILD_CACHE", "0")   # the native binaries compiled again, not taken from those kept
    again = build_fmus(tmp_path / "again")
    assert set(again) >= set(PYTHONFMU) | {NATIVE_NAME} | {Path(a).stem for a in SYSTEM_SSP.values()}
    for name, path in again.items():
        assert path.read_bytes() == (fmu_dir / path.name).read_bytes(), name
    for name in PYTHONFMU:
        md = read_model_description(str(fmu_dir / f"{name}.fmu"))
        assert md.generationDateAndTime is None and re.fullmatch(r"\{[0-9a-f-]{36}\}", md.guid)
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
            infos = z.infolist()
            manifest = json.loads(z.read("resources/fdi_fmu.json"))
        assert [i.filename for i in infos] == sorted(i.filename for i in infos)
        assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
        assert md.guid == "{" + str(__import__("uuid").uuid5(__import__("uuid").NAMESPACE_URL,
                                                             "fdi-pythonfmu-fmu:" + manifest["fmu"])) + "}"


def test_the_guid_follows_the_content(fmu_dir, tmp_path):
    other = _variant(tmp_path, 7e-4)
    assert read_model_description(str(other)).guid != read_model_description(str(fmu_dir / "Diagnoser.fmu")).guid
    with zipfile.ZipFile(other) as z1, zipfile.ZipFile(fmu_dir / "Diagnoser.fmu") as z2:
        assert z1.read("resources/fdi/model.py") == z2.read("resources/fdi/model.py")
        assert json.loads(z1.read("resources/fdi_fmu.json"))["fdi"] == json.loads(z2.read("resources/fdi_fmu.json"))["fdi"]


def test_source_date_epoch_sets_the_time_stamps(tmp_path, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    path = build_fmus(tmp_path, names=["FaultInjection"], ssp=False)["FaultInjection"]
    assert read_model_description(str(path)).generationDateAndTime == "2023-11-14T22:13:20Z"
    with zipfile.ZipFile(path) as z:
        assert {i.date_time for i in z.infolist()} == {(2023, 11, 14, 22, 13, 20)}


# ---------------------------------------------------------------------------------------------------------
# items 4 and 5: what the FMUs need at run time

def _documented(fmu):
    with zipfile.ZipFile(fmu) as z:
        doc = z.read("documentation/index.html").decode()
        reqs = z.read("resources/requirements.txt").decode().split()
    items = re.search(r'<ul id="requirements">(.*?)</ul>', doc, re.S).group(1)
    listed = [html.unescape(x) for x in re.findall(r"<code>(.*?)</code>", items)]
    assert listed == reqs  # the documentation and requirements.txt say the same
    return listed


def _lowest(reqs):
    """The requirement lines with each lower bound as an exact version (``numpy>=1.24`` -> ``numpy==1.24``)."""
    out = []
    for r in reqs:
        m = re.match(r"([A-Za-z0-9._-]+).*?>=\s*([0-9][0-9.]*)", r)
        out.append(f"{m.group(1)}=={m.group(2)}" if m else r)
    return out


def _cthost(python, unzipdir, command, *args):
    """``fdi/fmi/cthost.py COMMAND UNZIPDIR ARGS`` run by ``python`` as a script, neither its folder nor the working
    directory on sys.path (a bare venv has no fdi to import)."""
    code = "import runpy, sys; sys.path.pop(0); sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
    return subprocess.run([str(python), "-c", code, cthost.__file__, command, str(unzipdir), *args],
                          capture_output=True, text=True, timeout=900, cwd=Path(unzipdir).parent,
                          env=clean_env(Path(unzipdir).parent))


def _rows(proc):
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert lines and lines[-1].get("status") == "ok", proc.stdout + proc.stderr
    return lines[:-1]


#: what each pythonfmu FMU's code uses, and so all it may ask for: numpy everywhere, scipy where the code needs it
#: (pole placement and the ZOH in the Diagnoser, the ZOH of the linearised plant, the cubic spline of a recorded
#: path in the Supervisor); never Numba, python-control or a plotting stack
NEEDS = {"Diagnoser": {"numpy", "scipy"}, "RobotPlantLinear": {"numpy", "scipy"}, "Supervisor": {"numpy", "scipy"},
         "FaultInjection": {"numpy"}, "RobotPlant": {"numpy"}, "RobotPlantHiFi": {"numpy"}, "SensorNoise": {"numpy"}}


def test_documentation_states_python_pythonfmu_and_what_each_fmu_loads(fmu_dir):
    declared = declared_ranges()
    listed = {n: _documented(fmu_dir / f"{n}.fmu") for n in PYTHONFMU}
    for n, reqs in listed.items():
        names = {re.match(r"[A-Za-z0-9._-]+", p).group() for p in reqs}
        assert names == NEEDS[n], (n, reqs)
        for r in reqs:  # ranges, as fdi declares them (tested lower bounds), never the build machine's pins
            name = re.match(r"[A-Za-z0-9._-]+", r).group()
            assert "==" not in r and r == name + declared[name], (n, r, declared)
    with zipfile.ZipFile(fmu_dir / f"{NATIVE_NAME}.fmu") as z:
        doc = " ".join(z.read("documentation/index.html").decode().split())
    assert "<td>threshold</td><td>parameter</td><td>tunable</td>" in doc  # the variable table
    assert "Nothing but the C library and the math library" in doc and "<code>libm.so.6</code>" in doc


@pytest.mark.parametrize("bound", ["newest", "lowest"])
def test_each_fmu_runs_in_a_venv_holding_only_what_its_documentation_lists(fmu_dir, venvs, tmp_path, bound):
    """pip install --no-deps of the documented requirements, nothing else (not even pip): the newest versions
    they allow, and each lower bound exactly (numpy 1.24, scipy 1.10: the ranges are tested, not guessed).  The
    FMU, run by a host in the standard library alone (fdi.fmi.cthost), gives what it gives in the development
    venv: bit for bit with the newest, to 1e-9 relative (another BLAS and libm build) with the lowest."""
    runs_in_documented_venvs(fmu_dir, venvs, tmp_path, bound)


def runs_in_documented_venvs(folder, venvs, tmp_path, bound):
    """The check of the test above on every pythonfmu FMU of ``folder`` (FMI 2.0 or 3.0: the host opens either)."""
    for name in PYTHONFMU:
        reqs = _documented(folder / f"{name}.fmu")
        want = reqs if bound == "newest" else _lowest(reqs)
        python = venvs(want)
        listing = subprocess.run([str(python), "-c", "import importlib.metadata as m; print(sorted("
                                  "f\"{d.metadata['Name']}=={d.version}\" for d in m.distributions()))"],
                                 capture_output=True, text=True, check=True, cwd=tmp_path, env=clean_env(tmp_path)).stdout
        held = sorted(eval(listing), key=str.lower)
        assert [h.split("==")[0] for h in held] == sorted(NEEDS[name], key=str.lower)  # exactly what is listed
        if bound == "lowest":  # exactly the lower bounds (numpy 1.24 is numpy 1.24.0)
            def release(pin):
                name, version = pin.split("==")
                nums = [int(x) for x in version.split(".")]
                return name, tuple(nums + [0] * (3 - len(nums)))
            assert sorted(map(release, held)) == sorted(map(release, want)), held
        unzipdir = extract(str(folder / f"{name}.fmu"), unzipdir=str(tmp_path / name))
        here = _rows(_cthost(sys.executable, unzipdir, "run", "--stop", "0.05"))
        there = _rows(_cthost(python, unzipdir, "run", "--stop", "0.05"))
        assert len(there) == 51, name
        if bound == "newest":
            assert there == here, name
        else:
            assert [r.keys() for r in there] == [r.keys() for r in here]
            for a, b in zip(there, here):
                for k in a:
                    np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-15, err_msg=f"{name} {k}")


def test_an_installed_version_below_the_range_is_named_at_instantiation(fmu_dir, venvs, tmp_path):
    """numpy 1.23 where the FMU asks for numpy>=1.24: fmi2Instantiate fails with the range, the version found and
    the command that installs what it needs."""
    python = venvs(["numpy==1.23.5"])
    unzipdir = extract(str(fmu_dir / "RobotPlant.fmu"), unzipdir=str(tmp_path / "RobotPlant"))
    proc = _cthost(python, unzipdir, "run", "--stop", "0.01")
    assert proc.returncode == 1 and "fmi2Instantiate returned NULL" in proc.stderr + proc.stdout, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("[ERROR]")]
    assert len(errors) == 1, proc.stderr
    assert "numpy>=1.24 (module numpy; 1.23.5 is installed)" in errors[0], errors[0]
    assert "pip install 'numpy>=1.24'" in errors[0], errors[0]


def test_missing_modules_are_all_reported_at_instantiation_without_debug_logging(fmu_dir, venvs, tmp_path):
    """A Python with none of the packages: fmi2Instantiate returns NULL (the host carries on), and the one error
    message names every missing distribution and how to install them, with logging off."""
    bare = venvs([])
    for name in ("Diagnoser", "RobotPlant"):
        unzipdir = extract(str(fmu_dir / f"{name}.fmu"), unzipdir=str(tmp_path / name))
        proc = _cthost(bare, unzipdir, "run", "--stop", "0.01")
        assert proc.returncode == 1 and "fmi2Instantiate returned NULL" in proc.stderr + proc.stdout, proc.stderr
        errors = [line for line in proc.stderr.splitlines() if line.startswith("[ERROR]")]
        assert len(errors) == 1, proc.stderr
        for pin in _documented(fmu_dir / f"{name}.fmu"):
            assert pin in errors[0], (pin, errors[0])
        assert "pip install -r resources/requirements.txt" in errors[0] and "Segmentation" not in proc.stderr


def test_missing_modules_under_the_fmpy_command_line(fmu_dir, venvs, tmp_path):
    """FMPy and numpy but not scipy: fmpy simulate says what is missing, without --debug-logging."""
    python = venvs(["fmpy==0.3.32", "numpy==2.4.6", "attrs", "lark", "lxml", "msgpack", "jinja2", "markupsafe"])
    proc = subprocess.run([str(python), "-m", "fmpy.cli", "simulate", str(fmu_dir / "Diagnoser.fmu"), "--stop-time",
                           "0.01"], capture_output=True, text=True, timeout=600, cwd=tmp_path,
                          env=clean_env(tmp_path))
    assert proc.returncode != 0 and "Failed to instantiate model" in proc.stderr
    line = next(x for x in proc.stdout.splitlines() if x.startswith("[ERROR]"))
    assert "scipy>=1.10 (module scipy)" in line and "pip install 'scipy>=1.10'" in line, line
    assert "numpy" not in line.split("Install them with")[0]  # what is there is not reported
    assert "Segmentation" not in proc.stderr


# ---------------------------------------------------------------------------------------------------------
# item 7: the packed systems

@pytest.mark.parametrize("diagnoser", sorted(SYSTEM_SSP))
def test_the_build_packs_the_systems_and_they_run_from_the_archive_alone(fmu_dir, diagnoser):
    archive = fmu_dir / SYSTEM_SSP[diagnoser]
    if diagnoser == "native" and not (fmu_dir / f"{NATIVE_NAME}.fmu").exists():
        pytest.skip("DiagnoserNative was not built")
    system = read_ssd(archive, validate=True)
    with zipfile.ZipFile(archive) as z:
        members = z.namelist()
    for c in system.components.values():
        assert c.source in members
    with CoSimulation(archive) as cs:
        res = cs.run(0.3, H, parameters={"FaultInjection.fault_time2": 0.1, "FaultInjection.severity2": 1.0},
                     record=["Diagnoser.fault2"])
    assert res.data["Diagnoser.fault2"][-1]


def test_fmpy_simulate_ssp_with_its_own_defaults_runs_the_packed_system(fmu_dir):
    """simulate_ssp ignores the SSD's DefaultExperiment (it steps 10 ms): now a whole multiple of every FMU's h."""
    archive = str(fmu_dir / SYSTEM_SSP["python"])
    res = simulate_ssp(archive, stop_time=0.2, parameter_set=fmpy_parameter_set(read_ssd(archive)))
    assert len(res) >= 20 and np.isfinite(res["RobotPlant.X"]).all()


def test_every_fmu_still_validates(fmu_dir):
    for name in PYTHONFMU + (NATIVE_NAME,):
        assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == [], name


def test_nothing_of_fdi_leaks_into_a_host_that_has_its_own(fmu_dir):
    """The test process imported fdi from the checkout; running FMUs leaves every fdi module its own."""
    before = {k: v for k, v in sys.modules.items() if k == "fdi" or k.startswith("fdi.")}
    u = Instance(fmu_dir / "RobotPlantLinear.fmu", "x")
    u.run([list(PAPER_TORQUES)] * 5, 0, 5)
    u.free()
    after = {k: v for k, v in sys.modules.items() if k == "fdi" or k.startswith("fdi.")}
    assert after == before and fdi.__file__.startswith(str(Path(find_fmu_src()).parent))
    assert all(getattr(v, "__name__", k) == k for k, v in after.items())
    assert not [p for p in sys.path if Path(p, "slavemodule.txt").exists()]


def test_a_scenario_at_another_step_sets_every_fmus_sample_time(fmu_dir):
    """fdi cosim --step 0.002: every FMU's h is the step, so the co-simulation is fdi simulate at 2 ms."""
    from fdi.studies.cosim import cosim_scenario
    sc = Scenario(faults=parse_faults("1", time=0.2), duration=0.5, h=2e-3)
    res, ref = cosim_scenario(sc, fmu_dir=fmu_dir), simulate(sc)
    assert res.latch_steps == ref.latch_steps and ref.latch_steps[0] is not None
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.rnorm, ref.rnorm, rtol=1e-9, atol=1e-15)


def test_the_diagnoser_ships_the_pole_placements_of_its_default_designs(fmu_dir, tmp_path):
    """Default parameters, either scheme: the bank designed and discretised with resources/placements.json, without
    importing scipy at all, giving the outputs of a Diagnoser that places its poles and discretises itself (the
    file removed) bit for bit; other poles are placed as usual (scipy.signal imported)."""
    code = """
import json, shutil, sys
from fmpy import extract
from fdi.fmi.cthost import run
import io
d = extract(sys.argv[1], unzipdir=sys.argv[2])
if sys.argv[3] == "without":
    import os
    os.remove(os.path.join(d, "resources", "placements.json"))
values = json.loads(sys.argv[4])
out = io.StringIO()
assert run(d, 0.02, values=list(values.items()), out=out) == 0
print(json.dumps({"signal": "scipy.signal" in sys.modules, "scipy": "scipy" in sys.modules,
                  "rows": out.getvalue().splitlines()[-2]}))
"""
    results = {}
    for case, values in (("fixed", {}), ("decoupled", {"decoupled": True}), ("poles", {"pole1": -90.0})):
        for how in ("with", "without"):
            proc = subprocess.run([sys.executable, "-c", code, str(fmu_dir / "Diagnoser.fmu"),
                                   str(tmp_path / f"{case}-{how}"), how, json.dumps(values)],
                                  capture_output=True, text=True, timeout=600)
            assert proc.returncode == 0, proc.stderr
            results[case, how] = json.loads(proc.stdout.strip().splitlines()[-1])
    for case in ("fixed", "decoupled"):
        assert not results[case, "with"]["scipy"] and results[case, "without"]["signal"], case
        assert results[case, "with"]["rows"] == results[case, "without"]["rows"], case
    assert results["poles", "with"]["signal"] and results["poles", "with"]["rows"] == results["poles", "without"]["rows"]

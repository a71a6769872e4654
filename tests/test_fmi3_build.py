"""``fdi build --fmi 3``: the pythonfmu FMUs as FMI 3.0 co-simulation FMUs built by pythonfmu3 from the same scripts,
checked with FMPy (validation, its command line, in-process runs), our master (the FMI 2.0 and 3.0 systems side by
side), fmu-manipulation-toolbox's checker, and against what pythonfmu3 0.3.4's binary gets wrong (docs/fmus.md,
"FMI 3.0")."""

import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from _venvs import cached_venv, fmutool_checks  # tests/_venvs.py
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from test_fmu_hygiene import runs_in_documented_venvs  # the FMI 2.0 check, on these FMUs

from fdi.fmi.build import SYSTEM_SSP, BuildError, build_fmus, discover
from fdi.fmi.master import CoSimulation
from fdi.fmi.ssp import read_ssd
from fdi.simulation import paper_scenarios
from fdi.studies.cosim import cosim_scenario

H = 1e-3
NAMES = sorted(discover())


@pytest.fixture(scope="module")
def fmus3(tmp_path_factory):
    """Every FMU of fmu_src/ built once as FMI 3.0 with DiagnoserNative, and RobotSystem.ssp /
    RobotSystemNative.ssp of them."""
    out = tmp_path_factory.mktemp("fmus3")
    built = build_fmus(out, fmi=3)
    assert sorted(built) == sorted(NAMES + ["DiagnoserNative", "RobotSystem", "RobotSystemNative"])
    return out


def _python(code, cwd, timeout=600, env=None):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env={**os.environ, **(env or {})})


class Instance:
    """One FMPy FMU3Slave instance of an extracted FMI 3.0 FMU, stepped at h from 0."""

    def __init__(self, unzipdir, name, instance="x", logging_on=False, log=None, fmu=None):
        self.md = read_model_description(os.path.join(unzipdir, "modelDescription.xml"))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.fmu = fmu or FMU3Slave(guid=self.md.guid, unzipDirectory=unzipdir, modelIdentifier=name,
                                    instanceName=instance)
        callback = None if log is None else (lambda env, status, cat, msg: log.append((status, msg.decode())))
        self.fmu.instantiate(loggingOn=logging_on, logMessage=callback)

    def init(self, values=None):
        self.fmu.enterInitializationMode(startTime=0.0)
        for name, value in (values or {}).items():
            getattr(self.fmu, f"set{self.types[name]}")([self.vr[name]], [value])
        self.fmu.exitInitializationMode()

    def read(self):
        return [getattr(self.fmu, f"get{self.types[n]}")([self.vr[n]])[0] for n in self.outputs]

    def steps(self, k0, k1):
        out = []
        for k in range(k0, k1):
            self.fmu.doStep(k * H, H)
            out.append(self.read())
        return np.array(out, dtype=float)

    def free(self):
        self.fmu.terminate()
        self.fmu.fmi3FreeInstance(self.fmu.component)


def test_fmpy_validates_every_fmi3_fmu_and_the_model_description_is_complete(fmus3):
    for name in NAMES:
        path = fmus3 / f"{name}.fmu"
        assert validate_fmu(str(path)) == [], name
        md = read_model_description(str(path))
        assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == name
        assert not md.coSimulation.canHandleVariableCommunicationStepSize  # pythonfmu3 writes another option's value
        assert md.guid.startswith("{") and md.generationDateAndTime is None
        independent = [v for v in md.modelVariables if v.causality == "independent"]
        assert [(v.name, v.unit) for v in independent] == [("time", "s")]
        assert all(v.unit for v in md.modelVariables if v.type == "Float64" and "[-]" not in (v.description or ""))
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            xml = z.read("modelDescription.xml")
            assert {f"resources/{name}_fmi3.py", f"resources/slave2/{name}.py", "resources/pythonfmu/fmi2slave.py",
                    "resources/fdi/fmi/slave3.py", f"binaries/x86_64-linux/{name}.so"} <= names
            script = z.read(f"resources/slave2/{name}.py")
            bundled = z.read("resources/pythonfmu3/fmi3slave.py")
            manifest = json.loads(z.read("resources/fdi_fmu.json"))
        assert script == discover()[name].read_bytes()  # the FMI 2.0 script itself: one definition per FMU
        assert b"newshape=" not in bundled and b"np.reshape(v, getattr(" in bundled  # numpy 2.4 removed it
        assert b'canGetAndSetFMUState="true"' in xml and b'canSerializeFMUState="true"' in xml
        assert manifest["fmi"] == 3 and manifest["logger"] == "pythonfmu3-0.3.4-x86_64-linux"
        assert [r["distribution"] for r in manifest["requires"]][:1] == ["numpy"]


def test_fmi2_and_fmi3_variables_are_the_same(fmus3, fmu_dir):
    """Same names, value references, causalities, variabilities, units and start values (Real -> Float64,
    Integer -> Int32), plus FMI 3.0's independent time last."""
    kinds = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    for name in NAMES:
        two = read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables
        three = read_model_description(str(fmus3 / f"{name}.fmu")).modelVariables
        assert three[-1].name == "time" and len(three) == len(two) + 1
        for a, b in zip(two, three):
            assert (a.name, a.valueReference, a.causality, a.variability, a.unit, a.start) == \
                (b.name, b.valueReference, b.causality, b.variability, b.unit, b.start), (name, a.name)
            assert kinds[a.type] == b.type


def test_fmpy_command_line_simulates_each_fmi3_fmu(fmus3, tmp_path):
    for name in NAMES:
        out = tmp_path / f"{name}.csv"
        proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmus3 / f"{name}.fmu"),
                               "--stop-time", "0.05", "--output-interval", "0.001", "--output-file", str(out)],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert proc.returncode == 0, (name, proc.stdout + proc.stderr)
        rows = out.read_text().splitlines()
        assert len(rows) == 52 and rows[0].startswith('"time"'), (name, rows[:2])


def _paper(duration=0.6, fault_time=0.3):
    return paper_scenarios(duration=duration, fault_time=fault_time, seed=0)


def test_fmi2_and_fmi3_systems_give_the_same_latches_and_residuals(fmus3, fmu_dir):
    """The paper's seven scenarios (short: faults at 0.3 s, 0.6 s runs) through our master, the five FMI 3.0 FMUs
    against the five FMI 2.0 ones: the same latch steps, residuals equal to 1e-12 (measured: identical)."""
    for label, sc in _paper():
        r3 = cosim_scenario(sc, fmu_dir=fmus3)
        r2 = cosim_scenario(sc, fmu_dir=fmu_dir)
        assert r3.summary["latch_times"] == r2.summary["latch_times"], label
        assert r3.summary["stop_time"] == r2.summary["stop_time"], label
        np.testing.assert_allclose(r3.rnorm, r2.rnorm, rtol=0, atol=1e-12, err_msg=label)
        np.testing.assert_array_equal(r3.x, r2.x)


def test_fdi_cosim_fmi3_against_fdi_cosim(fmus3, fmu_dir, tmp_path):
    """The command line: ``fdi cosim --fmi 3`` and ``fdi cosim`` on fault 1+3 write the same latches and residuals."""
    runs = {}
    for fmi, folder in ((2, fmu_dir), (3, fmus3)):
        out = tmp_path / f"fmi{fmi}"
        cmd = [sys.executable, "-m", "fdi", "cosim", "--faults", "1,3", "--fault-time", "0.3", "--duration", "0.6",
               "--fmus", str(folder), "--out", str(out), "--no-plot"] + (["--fmi", "3"] if fmi == 3 else [])
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        summary = json.loads((out / "summary.json").read_text())
        data = np.genfromtxt(out / "run.csv", delimiter=",", names=True)
        runs[fmi] = (summary, data)
    (s2, d2), (s3, d3) = runs[2], runs[3]
    assert s3["fmi"] == 3 and s2["fmi"] == 2
    assert s3["latch_times"] == s2["latch_times"] and s3["latch_times"]["1"] and s3["latch_times"]["3"]
    for col in d2.dtype.names:
        np.testing.assert_allclose(d3[col], d2[col], rtol=0, atol=1e-12, err_msg=col)


def test_cli_refuses_what_has_no_fmi3_version_in_one_line(tmp_path):
    for args, needle in ((["build", "--fmi", "4"], "--fmi: '4'; expected 2 (FMI 2.0, the default) or 3"),
                         (["codegen", "--fmi", "3"], "--fmi 3 is the FMI version of the native FMU; give it with "
                                                     "--fmu")):
        proc = subprocess.run([sys.executable, "-m", "fdi", *args, "--out", str(tmp_path / "x")], capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, \
            (args, proc.stderr)
    with pytest.raises(BuildError, match="fmi = 4; expected 2 or 3"):
        build_fmus(tmp_path / "y", fmi=4)


STATE_CASES = {"Diagnoser": {}, "Diagnoser-decoupled": {"decoupled": True}, "SensorNoise": {"seed": 3},
               "RobotPlant": {}, "RobotPlantHiFi": {}, "RobotPlantLinear": {}, "FaultInjection":
               {"fault_time1": 0.15, "severity1": 0.5}, "Supervisor": {"stop_delay": 0.05},
               "Supervisor-trajectory": {"trajectory": '{"name": "circle", "radius": 0.2, "speed": 0.02}'}}


@pytest.mark.parametrize("case", sorted(STATE_CASES))
def test_fmu_state_get_set_and_serialise_round_trip(fmus3, tmp_path, case):
    """Saved at step 120, run to 200, restored and replayed: the same outputs bit for bit, twice; a fresh instance
    given the serialised bytes too; a state it cannot read is refused with the reason, and the host survives."""
    name = case.split("-")[0]
    d = extract(str(fmus3 / f"{name}.fmu"), unzipdir=str(tmp_path / "u"))
    a = Instance(d, name, "a")
    b = Instance(d, name, "b")
    log = []
    c = Instance(d, name, "c", log=log)
    try:
        a.init(STATE_CASES[case])
        a.steps(0, 120)
        state = a.fmu.getFMUState()
        first = a.steps(120, 200)
        for _ in range(2):
            a.fmu.setFMUState(state)
            np.testing.assert_array_equal(a.steps(120, 200), first)
        data = a.fmu.serializeFMUState(state)
        a.fmu.freeFMUState(state)
        b.init(STATE_CASES[case])
        b.fmu.setFMUState(b.fmu.deserializeFMUState(data))
        np.testing.assert_array_equal(b.steps(120, 200), first)
        c.init(STATE_CASES[case])
        bad = c.fmu.deserializeFMUState(bytes(data[:40]))
        with pytest.raises(Exception, match="fatal|error"):
            c.fmu.setFMUState(bad)
        assert any("fmi3SetFMUState failed" in m and "fdi-fmu-state" not in m for _, m in log), log
    finally:
        for u in (a, b, c):
            u.free()


def test_many_instances_of_both_versions_in_one_process(fmus3, fmu_dir, tmp_path):
    """In one process: the FMI 2.0 and the FMI 3.0 Diagnoser alive at once (their scripts no longer share a module
    name), two extractions of the FMI 3.0 one and the other FMI 3.0 FMUs, interleaved; sys.path as it was; every
    run gives what a lone instance gives."""
    code = f"""
import json, os, sys
import numpy as np
sys.path.insert(0, {str(os.path.dirname(__file__))!r})
from fmpy import extract
from fmpy.fmi2 import FMU2Slave
from fmpy import read_model_description
from test_fmi3_build import Instance
path0 = list(sys.path)
names = {NAMES!r}
units = []
for name in names + ["Diagnoser"]:
    d = extract(os.path.join({str(fmus3)!r}, name + ".fmu"), unzipdir=os.path.join({str(tmp_path)!r}, "x%d" % len(units)))
    units.append(Instance(d, name, "u%d" % len(units)))
md = read_model_description(os.path.join({str(fmu_dir)!r}, "Diagnoser.fmu"))
d2 = extract(os.path.join({str(fmu_dir)!r}, "Diagnoser.fmu"), unzipdir=os.path.join({str(tmp_path)!r}, "two"))
two = FMU2Slave(guid=md.guid, unzipDirectory=d2, modelIdentifier="Diagnoser", instanceName="two")
two.instantiate()
two.setupExperiment(startTime=0.0)
two.enterInitializationMode()
two.exitInitializationMode()
for u in units:
    u.init()
rows = {{i: [] for i in range(len(units))}}
r2 = []
vr = {{v.name: v.valueReference for v in md.modelVariables}}
for k in range(50):
    for i, u in enumerate(units):
        rows[i].append(u.steps(k, k + 1)[0].tolist())
    two.doStep(k * 1e-3, 1e-3)
    r2.append(two.getReal([vr["r1"], vr["r2"], vr["r3"]]))
for u in units:
    u.free()
two.terminate()
two.freeInstance()
d_i = names.index("Diagnoser")
print(json.dumps({{"same": rows[d_i] == rows[len(units) - 1], "path": sys.path == path0,
                  "r3": [r[:3] for r in rows[d_i]], "r2": r2}}))
"""
    proc = _python(code, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["same"] and out["path"]
    np.testing.assert_array_equal(out["r3"], out["r2"])  # FMI 3.0 Diagnoser = FMI 2.0 Diagnoser, side by side


def test_memory_and_references_are_flat_over_many_instantiations(fmus3, tmp_path):
    """FaultInjection instantiated (logging on and off in turn), initialised, stepped, made to log an error (a fixed
    parameter set after initialisation), its state saved and restored, and freed 600 times after 200 to warm up:
    sys.path, the
    references to None, to the logged message's category and RSS stay flat (pythonfmu3 0.3.4 alone: one sys.path
    entry and four references per message, and one reference per fmi3SetFMUState)."""
    code = f"""
import gc, os, sys
sys.path.insert(0, {str(os.path.dirname(__file__))!r})
from fmpy import extract
from test_fmi3_build import Instance
def rss():
    return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS')).split()[1])
d = extract({str(fmus3 / 'FaultInjection.fmu')!r}, unzipdir=os.path.join(os.environ['TMPDIR'], 'fmu'))
log = []
first = Instance(d, 'FaultInjection', 'x')   # one FMU3Slave (the library loaded once), instantiated again and again
first.free()
def cycle(k):
    u = Instance(d, 'FaultInjection', 'x', logging_on=bool(k % 2), log=log, fmu=first.fmu)
    u.init()
    u.steps(0, 3)
    u.fmu.setFloat64([u.vr['h']], [2e-3])        # fixed after initialisation: an error message
    s = u.fmu.getFMUState()
    u.fmu.setFMUState(s)
    u.fmu.freeFMUState(s)
    u.free()
for k in range(200):
    cycle(k)
gc.collect()
r0, n0, none0 = rss(), len(sys.path), sys.getrefcount(None)
cat0 = sys.getrefcount('logStatusError')
for k in range(600):
    cycle(k)
gc.collect()
print(rss() - r0, len(sys.path) - n0, sys.getrefcount(None) - none0, sys.getrefcount('logStatusError') - cat0,
      len(log))
"""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = _python(code, tmp_path, env={"TMPDIR": str(tmp)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    grown_kb, path_grown, none_refs, cat_refs, messages = map(int, proc.stdout.split())
    print(f"RSS grew {grown_kb} kB over 600 instantiations; {messages} messages logged")
    assert path_grown == 0 and cat_refs == 0 and abs(none_refs) < 50, (path_grown, cat_refs, none_refs)
    assert messages == 800  # one error per cycle, with logging off too
    assert grown_kb <= 400, grown_kb
    assert sorted(p.name for p in tmp.iterdir()) == ["fmu"]


def test_errors_reach_the_host_with_logging_off(fmus3, tmp_path):
    d = extract(str(fmus3 / "SensorNoise.fmu"), unzipdir=str(tmp_path / "u"))
    log = []
    u = Instance(d, "SensorNoise", "n", log=log)
    try:
        u.fmu.enterInitializationMode(startTime=0.0)
        u.fmu.setInt32([u.vr["seed"]], [-1])
        with pytest.raises(Exception, match="fatal"):
            u.fmu.exitInitializationMode()
    finally:
        u.fmu.fmi3FreeInstance(u.fmu.component)
    errors = [m for s, m in log if s == 3]
    assert any("seed must be a non-negative integer; got -1" in m for m in errors), log


def test_a_run_that_starts_later_takes_its_start_time_from_the_first_step(fmus3, tmp_path):
    """pythonfmu3 passes no start time to Python: the FMUs take it from the first fmi3DoStep (FMI 3.0's start time).
    The Supervisor follows its trajectory from the start of the run: started at 1 s it commands what it commands
    started at 0 (to rounding of t - startTime)."""
    d = extract(str(fmus3 / "Supervisor.fmu"), unzipdir=str(tmp_path / "u"))
    traj = '{"name": "circle", "radius": 0.2, "speed": 0.02}'
    runs = []
    for t0 in (0.0, 1.0):
        u = Instance(d, "Supervisor", f"s{t0}")
        try:
            u.fmu.enterInitializationMode(startTime=t0)
            u.fmu.setString([u.vr["trajectory"]], [traj])
            u.fmu.exitInitializationMode()
            taus = []
            for k in range(100):
                u.fmu.doStep(t0 + k * H, H)
                taus.append(u.fmu.getFloat64([u.vr[n] for n in ("tau1", "tau2", "tau3")]))
            runs.append(np.array(taus))
        finally:
            u.free()
    np.testing.assert_allclose(runs[1], runs[0], rtol=0, atol=1e-12)
    assert np.ptp(runs[0][:, 0]) > 0


def test_builds_are_reproducible_byte_for_byte(fmus3, tmp_path):
    again = build_fmus(tmp_path, ["FaultInjection", "Supervisor"], fmi=3)
    for name, path in again.items():
        assert path.read_bytes() == (fmus3 / f"{name}.fmu").read_bytes(), name


def fmutool_check3(*paths):
    """fmu-manipulation-toolbox's checker (its cached venv) on the FMI 3.0 FMUs ``paths``: asserts each is compliant
    and returns what it printed for each."""
    try:
        found = fmutool_checks(paths)
    except RuntimeError as exc:
        pytest.fail(str(exc))
    for path, (status, out) in found.items():
        assert status == 0, (path, out)
        assert "This FMU seems to be compliant with FMI-3.0" in out and "No semantic error" in out, (path, out)
    return [out for _, out in found.values()]


@pytest.mark.parametrize("bound", ["newest", "lowest"])
def test_each_fmi3_fmu_runs_in_a_venv_holding_only_what_its_documentation_lists(fmus3, venvs, tmp_path, bound):
    """As the FMI 2.0 FMUs do (tests/test_fmu_hygiene.py): the documented requirements alone, at the newest versions
    they allow and at each lower bound exactly, run by the standard-library host: what the development venv gives,
    bit for bit (newest) or to 1e-9 relative (lowest)."""
    runs_in_documented_venvs(fmus3, venvs, tmp_path, bound)


def test_fmu_manipulation_toolbox_finds_every_fmi3_fmu_compliant(fmus3):
    fmutool_check3(*(fmus3 / f"{name}.fmu" for name in NAMES))


C_HOST = r"""
#include <dlfcn.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
typedef void (*log_t)(void *, int, const char *, const char *);
static void logger(void *env, int status, const char *cat, const char *msg) { fprintf(stderr, "[%d] %s\n", status, msg); }
int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen failed: %s\n", dlerror()); return 2; }
    void *(*inst)(const char *, const char *, const char *, bool, bool, bool, bool, const unsigned *, size_t, void *,
                  log_t, void *) = dlsym(lib, "fmi3InstantiateCoSimulation");
    int (*enter)(void *, bool, double, double, bool, double) = dlsym(lib, "fmi3EnterInitializationMode");
    int (*exit_)(void *) = dlsym(lib, "fmi3ExitInitializationMode");
    int (*step)(void *, double, double, bool, bool *, bool *, bool *, double *) = dlsym(lib, "fmi3DoStep");
    int (*getf)(void *, const unsigned *, size_t, double *, size_t) = dlsym(lib, "fmi3GetFloat64");
    int (*term)(void *) = dlsym(lib, "fmi3Terminate");
    void (*freei)(void *) = dlsym(lib, "fmi3FreeInstance");
    void *c = inst("c", argv[2], argv[3], false, false, false, false, NULL, 0, NULL, logger, NULL);
    if (!c) { printf("instantiate failed\n"); return 3; }
    if (enter(c, false, 0.0, 0.0, true, 0.01) || exit_(c)) { printf("initialisation failed\n"); return 4; }
    bool a, b, e;
    double last, x;
    for (int k = 0; k < 10; k++)
        if (step(c, k * 1e-3, 1e-3, true, &a, &b, &e, &last)) { printf("step failed\n"); return 5; }
    unsigned vr = 3;  /* RobotPlant's X */
    getf(c, &vr, 1, &x, 1);
    printf("X %.17g\n", x);
    term(c);
    freei(c);
    return 0;
}
"""


def test_a_c_host_runs_an_fmu_without_preloading_libpython(fmus3, tmp_path):
    """A C program (not linked to libpython, no LD_PRELOAD, only PYTHONPATH for numpy) runs RobotPlant and exits
    cleanly: the FMU's binary (fdi/fmi/fmi3shim.c) loads the libpython it names; pythonfmu3's library alone cannot
    even be loaded there."""
    import shutil
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / "host.c").write_text(C_HOST)
    subprocess.run([cc, "-o", str(tmp_path / "host"), str(tmp_path / "host.c"), "-ldl"], check=True, timeout=120)
    d = extract(str(fmus3 / "RobotPlant.fmu"), unzipdir=str(tmp_path / "u"))
    token = read_model_description(os.path.join(d, "modelDescription.xml")).guid
    site = os.path.dirname(os.path.dirname(np.__file__))
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": site}
    runs = {}
    for which in ("RobotPlant.so", "pythonfmu3/RobotPlant.so"):
        runs[which] = subprocess.run([str(tmp_path / "host"), os.path.join(d, "binaries", "x86_64-linux", which), token,
                                      os.path.join(d, "resources") + os.sep], capture_output=True, text=True,
                                     timeout=300, env=env)
    ok, alone = runs["RobotPlant.so"], runs["pythonfmu3/RobotPlant.so"]
    assert ok.returncode == 0, ok.stdout + ok.stderr  # no abort at exit either
    u = Instance(d, "RobotPlant", "p")
    try:
        u.init()
        expected = u.steps(0, 10)[-1][u.outputs.index("X")]
    finally:
        u.free()
    assert ok.stdout.split() == ["X", repr(float(expected))]
    assert alone.returncode == 2 and "undefined symbol: _Py" in alone.stdout, alone.stdout + alone.stderr


def test_the_stop_time_reaches_the_fmu(fmus3, tmp_path):
    """fmi3EnterInitializationMode's stop time gets to the Supervisor (fdi/fmi/fmi3shim.c): a figure-eight whose
    torques exceed 80 % of tau_max within the run is refused at initialisation; without a stop time it is checked
    over one lap and only warned about (as for an FMI 2.0 master without one)."""
    d = extract(str(fmus3 / "Supervisor.fmu"), unzipdir=str(tmp_path / "u"))
    traj = '{"name": "figure8", "size": 0.25, "speed": 0.05}'
    for stop in (30.0, None):
        log = []
        u = Instance(d, "Supervisor", "s", logging_on=True, log=log)
        try:
            u.fmu.enterInitializationMode(startTime=0.0, stopTime=stop)
            u.fmu.setString([u.vr["trajectory"]], [traj])
            if stop is None:
                u.fmu.exitInitializationMode()
            else:
                with pytest.raises(Exception, match="fatal"):
                    u.fmu.exitInitializationMode()
        finally:
            u.fmu.fmi3FreeInstance(u.fmu.component)
        text = " ".join(m for _, m in log)
        assert ("the master gave no stop time" in text) == (stop is None), log
        assert any(s == 3 for s, _ in log) == (stop is not None), log


def test_a_state_passed_to_be_reused_is_released(fmus3, tmp_path):
    """fmi3GetFMUState into one state 300 times (a host that reuses it; FMPy never does): memory stays flat (the
    Diagnoser's state is ~15 kB serialised; pythonfmu3's library alone kept every one)."""
    code = f"""
import ctypes, gc, os, sys
sys.path.insert(0, {str(os.path.dirname(__file__))!r})
from fmpy import extract
from fmpy.fmi3 import fmi3FMUState
from test_fmi3_build import Instance
def rss():
    return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS')).split()[1])
d = extract({str(fmus3 / 'Diagnoser.fmu')!r}, unzipdir=os.path.join({str(tmp_path)!r}, 'u'))
u = Instance(d, 'Diagnoser', 'x')
u.init()
u.steps(0, 20)
state = fmi3FMUState()
for _ in range(50):
    u.fmu.fmi3GetFMUState(u.fmu.component, ctypes.byref(state))
gc.collect()
r0 = rss()
for _ in range(300):
    u.fmu.fmi3GetFMUState(u.fmu.component, ctypes.byref(state))
gc.collect()
u.fmu.setFMUState(state)
u.steps(20, 25)
u.fmu.freeFMUState(state)
u.free()
print(rss() - r0)
"""
    proc = _python(code, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    grown_kb = int(proc.stdout.split()[-1])
    print(f"RSS grew {grown_kb} kB over 300 reuses of one state")
    assert grown_kb < 1000, grown_kb


FAULT_1 = {"FaultInjection.fault_time1": 0.1, "FaultInjection.severity1": 1.0}
FLAGS = ["Diagnoser.fault1", "Diagnoser.fault2", "Diagnoser.fault3"]


def _latches(archive, order):
    with CoSimulation(archive) as cs:
        res = cs.run(0.3, H, parameters=FAULT_1, record=FLAGS, order=order)
    return [next((k for k, v in enumerate(res.data[f]) if v), None) for f in FLAGS]


def test_the_packed_fmi3_system_validates_and_runs_from_the_archive_alone(fmus3, fmu_dir):
    """RobotSystem.ssp of the FMI 3.0 FMUs (SSP 1.0: Real connectors on Float64 variables) validates against FMPy's
    SSP 1.0 schemas and runs in our master from the archive alone, with the FMI 2.0 archive's latches (fault 1 at
    0.1 s: row 132 Gauss-Seidel, 133 Jacobi)."""
    archive = fmus3 / SYSTEM_SSP["python"]
    system = read_ssd(archive, validate=True)
    assert sorted(system.components) == ["Diagnoser", "FaultInjection", "RobotPlant", "SensorNoise", "Supervisor"]
    for order in ("gauss-seidel", "jacobi"):
        assert _latches(archive, order) == _latches(fmu_dir / SYSTEM_SSP["python"], order), order
    assert _latches(archive, "jacobi") == [133, None, None]


def test_ecos_runs_the_packed_fmi3_system_as_our_jacobi_master(fmus3, tmp_path):
    """ECOS 0.7.2 (ecospy; FMI 3.0 through fmi4c) runs the FMI 3.0 archive with fault 1 at 0.1 s: our Jacobi latch
    step and no other flag (it also prints 'Function "fmi3GetVersion" is not provided by this FMU.' per FMU, as for
    pythonfmu3's library alone)."""
    assert ecos_latches(fmus3 / SYSTEM_SSP["python"], tmp_path) == {1: 133}


def ecos_latches(archive, tmp_path):
    """ECOS (ecospy, its cached venv) running ``archive`` 0.3 s with fault 1 at 0.1 s: ``{flag: first step}``."""
    from test_external_tools import ECOS_RUN, TOOLS
    try:
        venv = cached_venv(TOOLS["ecos"], pip=True)
    except RuntimeError as exc:
        pytest.fail(str(exc))
    site = next((venv / "lib").glob("python3*/site-packages"))
    script = tmp_path / "ecos_run.py"
    script.write_text(ECOS_RUN.format(h=H))
    env = {"PYTHONPATH": str(site), "LD_LIBRARY_PATH": str(venv / "lib"), "PATH": "/usr/bin:/bin",
           "HOME": str(tmp_path)}
    proc = subprocess.run([sys.executable, str(script), str(archive)], capture_output=True, text=True, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = next(x for x in proc.stdout.splitlines() if x.startswith("{"))  # ECOS prints its own lines beside it
    return {int(k): v for k, v in json.loads(line).items()}


def test_reset_starts_the_instance_again(fmus3, tmp_path):
    """fmi3Reset (pythonfmu3 creates the slave again through the class it holds): the same run again."""
    d = extract(str(fmus3 / "SensorNoise.fmu"), unzipdir=str(tmp_path / "u"))
    u = Instance(d, "SensorNoise", "r")
    try:
        runs = []
        for _ in range(2):
            u.init({"seed": 5})
            runs.append(u.steps(0, 30))
            u.fmu.terminate()
            u.fmu.reset()
    finally:
        u.fmu.fmi3FreeInstance(u.fmu.component)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.ptp(runs[0]) > 0


def test_fdi_demo_fmi3_packs_and_runs_the_paper_scenarios(fmus3, tmp_path):
    """``fdi demo --fmi 3`` (short: faults at 0.2 s, 0.4 s runs): every scenario passes and agrees with fdi simulate."""
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "fdi", "demo", "--fmi", "3", "--fmus", str(fmus3), "--duration", "0.4",
                           "--fault-time", "0.2", "--jobs", "1", "--out", str(out)], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "agrees with fdi simulate" in proc.stdout
    report = (out / "report.md").read_text()
    assert "Five FMI 3.0 co-simulation FMUs" in report and "FMU3Slave" in report
    with zipfile.ZipFile(out / "fdi-robot.ssp") as z:
        with z.open("resources/Diagnoser.fmu") as f, zipfile.ZipFile(f) as fmu:
            assert b'fmiVersion="3.0"' in fmu.read("modelDescription.xml")


def test_the_bundled_pythonfmu3_sets_arrays_on_this_numpy(fmus3, tmp_path):
    """pythonfmu3 0.3.4's array setter calls np.reshape(v, newshape=...), a TypeError on numpy 2.4 (the installed
    copy still does); the copy bundled in the FMUs is mended. (No fdi variable is an array: the FMUs never call it.)"""
    with zipfile.ZipFile(fmus3 / "FaultInjection.fmu") as z:
        z.extractall(tmp_path / "u", [n for n in z.namelist() if n.startswith("resources/pythonfmu3/")])
    code = """
import sys
import numpy as np
from pythonfmu3 import Dimension, Fmi3Slave, Float64, Fmi3Causality

class A(Fmi3Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.n = 3
        self.a = np.zeros((3,))
        self.register_variable(Float64("a", causality=Fmi3Causality.parameter, dimensions=[Dimension(start="3")]))

s = A(instance_name="a")
try:
    s.set_float64([0], [1.0, 2.0, 3.0])
    print("ok", s.a.tolist(), np.__version__)
except TypeError as exc:
    print("TypeError", exc)
"""
    results = {}
    for where, path in (("bundled", str(tmp_path / "u" / "resources")), ("installed", "")):
        proc = _python(f"import sys; sys.path.insert(0, {path!r}) if {path!r} else None\n" + code, tmp_path)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        results[where] = proc.stdout.strip()
    assert results["bundled"].startswith("ok [1.0, 2.0, 3.0]"), results
    if tuple(int(x) for x in np.__version__.split(".")[:2]) >= (2, 4):
        assert results["installed"].startswith("TypeError") and "newshape" in results["installed"], results

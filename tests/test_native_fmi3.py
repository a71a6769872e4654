"""The native (C) FMUs as FMI 3.0: DiagnoserNative and the Python-free system on the FMI 3.0 API of the one FMI layer
(fmu_src/native_fmi), checked with FMPy (validation, its command line, in-process runs), fmu-manipulation-toolbox's
checker, ECOS, our master (the same latch steps as the FMI 2.0 FMUs), and for state, NaN inputs, reproducibility and
many instances in one process.  Each system is built once per module."""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from test_fmi3_build import ecos_latches, fmutool_check3  # the outside tools' helpers (cached venvs)

from fdi.cli import main
from fdi.fmi.codegen import spec_from_options
from fdi.fmi.master import CoSimulation
from fdi.fmi.native import build_native_fmu
from fdi.fmi.native_system import NATIVE_SSP, SYSTEM_FMUS, build_component, build_native_system, native_replacements
from fdi.fmi.ssp import read_ssd
from fdi.simulation import Scenario, paper_scenarios, parse_faults, simulate
from fdi.studies.cosim import cosim_scenario, default_system

H = 1e-3
MODELS = sorted(SYSTEM_FMUS.values())

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or (shutil.which("gcc") or shutil.which("cc")) is None,
                                reason="needs a C compiler and cmake")


@pytest.fixture(scope="module")
def systems(tmp_path_factory):
    """`build_native_system` as FMI 3.0 and as FMI 2.0: {2: folder, 3: folder}."""
    out = {}
    for fmi in (2, 3):
        out[fmi] = tmp_path_factory.mktemp(f"native{fmi}")
        built = build_native_system(out[fmi], fmi=fmi)
        assert {p.name for p in built.values()} == set(MODELS) | {NATIVE_SSP}
    return out


class Unit:
    """One FMU instance of either version through FMPy, with its log, stepped at h from 0."""

    def __init__(self, path, name="u", unzipdir=None):
        self.md = read_model_description(str(path))
        self.fmi = 3 if self.md.fmiVersion == "3.0" else 2
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = []
        d = unzipdir or extract(str(path))
        cls = FMU3Slave if self.fmi == 3 else FMU2Slave
        self.fmu = cls(guid=self.md.guid, unzipDirectory=d, modelIdentifier=self.md.coSimulation.modelIdentifier,
                       instanceName=name)
        if self.fmi == 3:
            self.fmu.instantiate(logMessage=lambda env, st, cat, msg: self.log.append((st, msg.decode())))
        else:
            from fdi.fmi.log import logging_callbacks
            self.callbacks = logging_callbacks(self.log)
            self.fmu.instantiate(callbacks=self.callbacks)

    def start(self, **values):
        if self.fmi == 3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        self.set(**values)
        self.fmu.exitInitializationMode()

    def set(self, **values):
        real = "setFloat64" if self.fmi == 3 else "setReal"
        for k, v in values.items():
            kind = "setBoolean" if isinstance(v, bool) else "setString" if isinstance(v, str) else \
                ("setInt32" if self.fmi == 3 else "setInteger") if isinstance(v, int) else real
            getattr(self.fmu, kind)([self.vr[k]], [v])

    def real(self, *names):
        return list((self.fmu.getFloat64 if self.fmi == 3 else self.fmu.getReal)([self.vr[n] for n in names]))

    def step(self, k):
        self.fmu.doStep(k * H, H)

    def free(self):
        (self.fmu.fmi3FreeInstance if self.fmi == 3 else self.fmu.fmi2FreeInstance)(self.fmu.component)


# --------------------------------------------------------------------------- the FMUs

@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validates_and_the_variables_are_those_of_fmi2(systems, model):
    """validate_fmu clean; FMI 3.0 co-simulation without event mode or early return, state get/set/serialise; the
    FMI 2.0 FMU's variables (names, value references, causalities, variabilities, units, starts; Real as Float64,
    Integer as Int32) and the independent time after them; the binary and the build description in place."""
    path3, path2 = systems[3] / model, systems[2] / model
    assert validate_fmu(str(path3)) == []
    md3, md2 = read_model_description(str(path3)), read_model_description(str(path2))
    name = md3.coSimulation.modelIdentifier
    assert md3.fmiVersion == "3.0" and md3.guid.startswith("{") and md3.guid != md2.guid
    with zipfile.ZipFile(path3) as z:
        xml = z.read("modelDescription.xml").decode()
    for flag in ('canGetAndSetFMUState="true"', 'canSerializeFMUState="true"', 'hasEventMode="false"',
                 'mightReturnEarlyFromDoStep="false"', 'providesIntermediateUpdate="false"'):
        assert flag in xml, flag
    kinds = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    three = md3.modelVariables
    assert three[-1].name == "time" and three[-1].causality == "independent" and len(three) == len(md2.modelVariables) + 1
    for a, b in zip(md2.modelVariables, three):
        assert (a.name, a.valueReference, a.causality, a.unit, a.start, a.description) == \
            (b.name, b.valueReference, b.causality, b.unit, b.start, b.description), (model, a.name)
        assert kinds[a.type] == b.type and (a.variability == b.variability or a.type != "Real"), a.name
    assert [u.variable.name for u in md3.outputs] == [u.variable.name for u in md2.outputs]
    with zipfile.ZipFile(path3) as z:
        names = set(z.namelist())
        build = z.read("sources/buildDescription.xml").decode()
    assert {f"binaries/x86_64-linux/{name}.so", "sources/fmi3Functions.c", "sources/fdi_fmu_core.h",
            "sources/fdi_component.h", "modelDescription.xml", "documentation/index.html"} <= names
    assert "sources/fmi2Functions.c" not in names and 'SourceFileSet language="C99"' in build
    listed = md3.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert "fmi3Functions.c" in listed and sorted(listed) == sorted(n[8:] for n in names if n.startswith("sources/")
                                                                        and n.endswith(".c"))


def test_fmpy_command_line_simulates_each_fmu(systems, tmp_path):
    for model in MODELS:
        out = tmp_path / f"{model}.csv"
        proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(systems[3] / model), "--stop-time",
                               "0.05", "--output-interval", "0.001", "--output-file", str(out)], capture_output=True,
                              text=True, timeout=300, cwd=tmp_path)
        assert proc.returncode == 0, (model, proc.stdout + proc.stderr)
        rows = out.read_text().splitlines()
        assert len(rows) == 52 and rows[0].startswith('"time"'), (model, rows[:2])


def test_fmu_manipulation_toolbox_finds_each_compliant(systems):
    fmutool_check3(*(systems[3] / model for model in MODELS))


# --------------------------------------------------------------------------- the same runs as FMI 2.0

def test_paper_scenarios_give_the_fmi2_latch_steps(systems):
    """The paper's seven scenarios (faults at 0.3 s, 0.6 s runs) on the native system, FMI 3.0 against FMI 2.0 (one
    co-simulation each, reused): the same flags at every step (latches those of fdi simulate), states and residuals
    bit for bit."""
    scenarios = paper_scenarios(duration=0.6, fault_time=0.3, seed=0)
    sc0 = scenarios[0][1]
    with CoSimulation(default_system(), replace=native_replacements(sc0, systems[2], 2)) as c2, \
            CoSimulation(default_system(), replace=native_replacements(sc0, systems[3], 3)) as c3:
        for label, sc in scenarios:
            a, b = cosim_scenario(sc, cosim=c3), cosim_scenario(sc, cosim=c2)
            assert (a.flags == b.flags).all() and a.latch_steps == b.latch_steps == simulate(sc).latch_steps, label
            assert a.stop_step == b.stop_step, label
            assert np.array_equal(a.x, b.x) and np.array_equal(a.rnorm, b.rnorm), label
            if label != "fault-free":
                assert any(s is not None for s in a.latch_steps), label


def test_the_native_diagnoser_steps_as_its_fmi2_build(systems):
    """DiagnoserNative FMI 3.0 and FMI 2.0 side by side on the inputs of a recorded two-fault run (faults 1 and 3 at
    0.5 s): the same residual norms and flags at every sample, bit for bit."""
    rec = simulate(Scenario(faults=parse_faults("1,3", 0.5), duration=0.8))
    units = [Unit(systems[fmi] / "DiagnoserNative.fmu", f"d{fmi}") for fmi in (2, 3)]
    ins = ("X", "Y", "phi", "VX", "VY", "Vphi", "tau1", "tau2", "tau3")
    rows = {2: [], 3: []}
    try:
        for u in units:
            u.start()
        for k in range(len(rec.t)):
            z = list(rec.y[k]) + list(rec.u_cmd[k - 1] if k else rec.u_cmd[0])
            for u in units:
                u.set(**dict(zip(ins, map(float, z))))
                u.step(k)
                rows[u.fmi].append(u.real("r1", "r2", "r3") + list(u.fmu.getBoolean(
                    [u.vr[f"fault{i}"] for i in (1, 2, 3)])))
    finally:
        for u in units:
            u.free()
    r2, r3 = np.array(rows[2], dtype=float), np.array(rows[3], dtype=float)
    assert np.array_equal(r2, r3)
    first = [int(np.argmax(r3[:, 3 + i])) if r3[:, 3 + i].any() else None for i in range(3)]
    assert first[0] is not None and first[2] is not None and first[1] is None


def test_the_packed_fmi3_archive_validates_and_runs_alone_and_in_ecos(systems, tmp_path):
    """fdi-robot-native.ssp of the FMI 3.0 FMUs (SSP 1.0, Real connectors on Float64) validates against FMPy's
    schemas and runs from the archive alone in our master (Jacobi) and in ECOS: fault 1 at 0.1 s, the latch step of
    the FMI 2.0 archive, no other flag."""
    from fmpy.ssp.ssd import read_ssd as fmpy_read_ssd
    archive = systems[3] / NATIVE_SSP
    read_ssd(archive, validate=True)
    fmpy_read_ssd(str(archive), validate=True)
    with zipfile.ZipFile(archive) as z, z.open("resources/RobotPlantNative.fmu") as f, zipfile.ZipFile(f) as fmu:
        assert b'fmiVersion="3.0"' in fmu.read("modelDescription.xml")
    runs = {}
    for fmi in (2, 3):
        with CoSimulation(systems[fmi] / NATIVE_SSP) as cs:
            res = cs.run(0.3, H, parameters={"FaultInjection.fault_time1": 0.1, "FaultInjection.severity1": 1.0},
                         record=[f"Diagnoser.fault{i}" for i in (1, 2, 3)], order="jacobi")
        runs[fmi] = [next((k for k, v in enumerate(res.data[f"Diagnoser.fault{i}"]) if v), None) for i in (1, 2, 3)]
    assert runs[3] == runs[2] == [133, None, None]
    assert ecos_latches(archive, tmp_path) == {1: 133}


def test_fdi_cosim_fmi3_system_native_and_codegen(systems, tmp_path, capsys):
    """`fdi cosim --fmi 3 --system native` gives fdi simulate's summary; `fdi codegen --fmu --fmi 3` an FMI 3.0
    DiagnoserNative that validates."""
    args = ["--faults", "2", "--fault-time", "0.3", "--duration", "0.5"]
    assert main(["simulate", *args, "--out", str(tmp_path / "sim")]) == 0
    assert main(["cosim", *args, "--fmi", "3", "--system", "native", "--fmus", str(systems[3]), "--no-plot",
                 "--out", str(tmp_path / "c")]) == 0
    assert main(["codegen", "--fmu", "--fmi", "3", "--no-compile", "--out", str(tmp_path / "gen")]) == 0
    capsys.readouterr()
    s = {k: json.loads((tmp_path / k / "summary.json").read_text()) for k in ("sim", "c")}
    assert s["c"]["fmi"] == 3 and s["c"]["system"] == "native"
    for key in ("faulty", "latch_times", "isolation_delay", "false_alarms", "stopped", "stop_time"):
        assert s["c"][key] == s["sim"][key], key
    gen = tmp_path / "gen" / "DiagnoserNative.fmu"
    assert read_model_description(str(gen)).fmiVersion == "3.0" and validate_fmu(str(gen)) == []


# --------------------------------------------------------------------------- behaviour

@pytest.mark.parametrize("model, values", [("DiagnoserNative.fmu", {}), ("SensorNoiseNative.fmu", {"seed": 4}),
                                           ("SupervisorNative.fmu", {"trajectory": '{"name": "circle", "radius": '
                                                                     '0.2, "speed": 0.02}'})])
def test_state_get_set_and_serialise_round_trip(systems, model, values):
    """Saved at step 50, run to 150, restored and replayed (twice), and in a fresh instance from the serialised
    bytes: the same outputs bit for bit; bytes of another size are refused with the reason."""
    d = extract(str(systems[3] / model))
    a, b = Unit(systems[3] / model, "a", d), Unit(systems[3] / model, "b", d)
    outs = [v.name for v in a.md.modelVariables if v.causality == "output" and v.type == "Float64"]

    def run(u, k0):
        rows = []
        for k in range(k0, k0 + 100):
            if model == "DiagnoserNative.fmu":
                u.set(VX=0.02 + 1e-4 * np.sin(k))
            u.step(k)
            rows.append(u.real(*outs))
        return rows
    try:
        a.start(**values)
        b.start(**values)
        run(a, 0)
        state = a.fmu.getFMUState()
        first = run(a, 50)
        for _ in range(2):
            a.fmu.setFMUState(state)
            assert run(a, 50) == first
        blob = a.fmu.serializeFMUState(state)
        a.fmu.freeFMUState(state)
        b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
        assert run(b, 50) == first
        with pytest.raises(FMICallException):
            b.fmu.deserializeFMUState(bytes(blob[:64]))
        assert "not a state of this FMU" in " ".join(m for _, m in b.log)
    finally:
        a.free()
        b.free()


@pytest.mark.parametrize("model, name", [("DiagnoserNative.fmu", "VX"), ("RobotPlantNative.fmu", "tau2"),
                                         ("FaultInjectionNative.fmu", "tau1_cmd")])
def test_a_nan_input_is_discard_with_the_variable_named_and_the_outputs_kept(systems, model, name):
    u = Unit(systems[3] / model)
    outs = [v.name for v in u.md.modelVariables if v.causality == "output" and v.type == "Float64"]
    try:
        u.start()
        for k in range(5):
            u.step(k)
        before = u.real(*outs)
        u.set(**{name: float("nan")})
        with pytest.raises(FMICallException) as exc:
            u.step(5)
        assert exc.value.status == 2  # fmi3Discard
        assert u.real(*outs) == before
        assert any(st == 2 and f"input {name} = nan at t = 0.005 s is not finite" in m for st, m in u.log), u.log
        u.set(**{name: 0.02 if name == "VX" else 0.0})
        u.step(5)  # the instance stays usable
    finally:
        u.free()


def test_event_mode_is_declined_at_instantiation(systems):
    md = read_model_description(str(systems[3] / "FaultInjectionNative.fmu"))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(systems[3] / "FaultInjectionNative.fmu")),
                    modelIdentifier="FaultInjectionNative", instanceName="e")
    log = []
    with pytest.raises(Exception):
        fmu.instantiate(eventModeUsed=True, logMessage=lambda env, st, cat, msg: log.append(msg.decode()))
    assert any("has no event mode (hasEventMode is false)" in m for m in log), log


def test_builds_are_reproducible_byte_for_byte(systems, tmp_path, monkeypatch):
    monkeypatch.setenv("FDI_BUILD_CACHE", "0")   # compiled again, not taken from the binaries kept
    again = [build_native_fmu(spec_from_options(), tmp_path / "DiagnoserNative.fmu", fmi=3),
             build_component("FaultInjection", tmp_path, fmi=3)]
    for path in again:
        assert path.read_bytes() == (systems[3] / path.name).read_bytes(), path.name


def test_many_instances_of_both_versions_in_one_process(systems):
    """Ten FMI 3.0 and ten FMI 2.0 DiagnoserNative instances alive at once, stepped interleaved with their own
    inputs: each gives what a lone instance gives."""
    units = [Unit(systems[fmi] / "DiagnoserNative.fmu", f"u{fmi}-{i}") for i in range(10) for fmi in (2, 3)]

    def drive(u, i, k):
        u.set(VX=0.02 + 1e-3 * i * np.cos(0.1 * k), tau1=-0.05 + 1e-3 * i)
        u.step(k)
        return u.real("r1", "r2", "r3")
    try:
        for u in units:
            u.start()
        rows = {id(u): [] for u in units}
        for k in range(60):
            for n, u in enumerate(units):
                rows[id(u)].append(drive(u, n // 2, k))
        lone = Unit(systems[3] / "DiagnoserNative.fmu", "lone")
        lone.start()
        ref = [drive(lone, 9, k) for k in range(60)]
        lone.free()
    finally:
        for u in units:
            u.free()
    assert rows[id(units[-1])] == rows[id(units[-2])] == ref  # the tenth of each version
    assert rows[id(units[0])] != ref


def test_memory_is_flat_over_many_instantiations_of_either_version(systems, tmp_path):
    """Every native FMU of both versions instantiated, initialised, stepped, its state saved, restored and freed,
    and freed, 400 times after 100 to warm up, in one process (each library loaded once): RSS stays flat (a
    DiagnoserNative instance holds 1.3 MB of sizing buffers; one leaked per cycle would be 500 MB)."""
    code = f"""
import os, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from fmpy import extract
from test_native_fmi3 import Unit
def rss():
    return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS')).split()[1])
dirs = {{}}
for fmi, folder in ((2, {str(systems[2])!r}), (3, {str(systems[3])!r})):
    for model in {MODELS!r}:
        dirs[fmi, model] = extract(os.path.join(folder, model), unzipdir=os.path.join({str(tmp_path)!r}, str(fmi), model))
first = {{key: Unit(os.path.join({str(systems[2])!r} if key[0] == 2 else {str(systems[3])!r}, key[1]), "x", d)
         for key, d in dirs.items()}}
def cycle():
    for key, u in first.items():
        u.fmu.instantiate()
        u.start()
        for k in range(3):
            u.step(k)
        s = u.fmu.getFMUstate() if u.fmi == 2 else u.fmu.getFMUState()
        (u.fmu.setFMUstate if u.fmi == 2 else u.fmu.setFMUState)(s)
        (u.fmu.freeFMUstate if u.fmi == 2 else u.fmu.freeFMUState)(s)
        u.free()
for u in first.values():
    u.free()
for _ in range(100):
    cycle()
r0 = rss()
for _ in range(400):
    cycle()
print(rss() - r0)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    grown = int(proc.stdout.split()[-1])
    print(f"RSS grew {grown} kB over 400 cycles of {2 * len(MODELS)} FMUs")
    assert grown <= 512, grown

"""The native diagnoser: generated C library, native FMU, and their agreement with OnlineDiagnoser.

Real parts only: the library is compiled with gcc, the FMU with FMPy's CMake tooling, and run by FMPy
(and by a C host program without Python).  Residual norms are compared at 1e-12 relative: both sides
use the same discretised matrices in double precision and the same order of operations; what is left
is the summation order inside numpy's matrix-vector products (measured: ~1e-13).
"""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from _libcosim import run_libcosim  # tests/_libcosim.py
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fdi.cli import main
from fdi.exceptions import DesignError, DimensionError, IsolabilityError
from fdi.fmi.codegen import (
    NATIVE_MODEL_NAME,
    generate_library,
    load_design,
    spec_from_options,
    spec_from_scenario,
    write_library,
)
from fdi.fmi.native import build_native_fmu, native_fmu_for, native_guid
from fdi.fmi.replay import diagnoser_inputs, replay_fmu
from fdi.fmi.slave import SIZE_BOOLEANS, SIZE_REALS
from fdi.simulation import Scenario, parse_faults, simulate

HERE = Path(__file__).resolve().parent
GCC = shutil.which("gcc") or shutil.which("cc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-ffp-contract=off"]
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"

#: Relative agreement of residual norms between the C code and numpy (see the module docstring).
RTOL = 1e-12
#: Absolute floor for the first samples, where ||rbar|| is ~1e-20 (far below the 8e-4 threshold).
ATOL = 1e-18

needs_cc = pytest.mark.skipif(GCC is None or shutil.which("cmake") is None, reason="needs a C compiler and cmake")

INTERFACE = {  # the Diagnoser row of the shared FMU interface table
    "input": {"X", "Y", "phi", "VX", "VY", "Vphi", "tau1", "tau2", "tau3"},
    "output": {"r1", "r2", "r3", "fault1", "fault2", "fault3", "fault_detected"}
    | {n for n, _ in SIZE_REALS + SIZE_BOOLEANS},  # the fault sizes (fdi.fmi.slave)
    "parameter": {"op_phi", "op_VX", "op_VY", "op_tau1", "op_tau2", "op_tau3", "op_equilibrium", "Rw", "M", "R",
                  "Io", "IQ", "beta", "K", "pole1", "pole2", "pole3", "pole4", "window", "threshold", "h",
                  "X0", "Y0", "phi0", "VX0", "VY0", "Vphi0", "decoupled"},
}


@pytest.fixture(scope="session")
def spec():
    return spec_from_options()


@pytest.fixture(scope="session")
def recorded():
    """A recorded closed-loop run with concurrent faults 1 and 3 at 0.5 s (isolated, then stopped)."""
    res = simulate(Scenario(faults=parse_faults("1,3", 0.5), duration=1.2))
    assert res.summary["isolated"] and not res.summary["false_alarms"]
    return res


@pytest.fixture(scope="session")
def reference(spec, recorded):
    d = spec.diagnoser()
    out = [d.step(recorded.y[k], recorded.u_cmd[k]) for k in range(len(recorded.t))]
    R = np.array([o[0] for o in out])
    F = np.array([o[1] for o in out])
    assert F[-1, 0] and F[-1, 2] and not F[:, 1].any()  # faults 1 and 3 isolated, 2 never flagged
    return R, F


@pytest.fixture(scope="session")
def native_fmu(fmu_dir):
    """DiagnoserNative.fmu as ``fdi build`` makes it (conftest ``fmu_dir``: every FMU built once)."""
    path = fmu_dir / f"{NATIVE_MODEL_NAME}.fmu"
    if not path.exists():
        pytest.skip("DiagnoserNative was not built (needs a C compiler and cmake)")
    return path


def first_true(F):
    return [int(np.argmax(F[:, i])) if F[:, i].any() else None for i in range(F.shape[1])]


def compile_c(out, sources, includes, libs=("-lm",)):
    cmd = [GCC, *CFLAGS, *[f"-I{d}" for d in includes], *map(str, sources), "-o", str(out), *libs]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0 and not res.stderr, res.stderr
    return out


# --------------------------------------------------------------------------- the C library

@needs_cc
@pytest.mark.parametrize("measure", [None, "X,Y,phi"])
def test_library_compiles_warning_free_without_heap(tmp_path, measure):
    from fdi.cli._options import measure_matrix
    s = spec_from_options(C=measure_matrix(measure))
    h, c = write_library(s, tmp_path, prefix="robot_fdi")
    assert h.name == "robot_fdi.h" and c.name == "robot_fdi.c"
    obj = tmp_path / "robot_fdi.o"
    res = subprocess.run([GCC, *CFLAGS, "-c", str(c), "-o", str(obj)], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()
    assert [u for u in undefined if u != "U"] == ["sqrt"]  # no malloc, no libm but sqrt
    text = h.read_text()
    for fact in ("h = 0.001 s", "window 0.1 s = 100 samples", "threshold 0.0008",
                 "Operating point: phi = 0.0 rad, VX = 0.02", "poles (-78.6655030149159, -154.12233883109832"):
        assert fact in text


def test_constants_are_printed_with_17_digits(spec):
    src = generate_library(spec)["fdi_diag.c"]
    ad = spec.generators[0].Ad[0, 0]
    assert format(ad, ".17g") in src and float(format(ad, ".17g")) == ad


@needs_cc
def test_c_program_reproduces_the_online_diagnoser(tmp_path, spec, recorded, reference):
    write_library(spec, tmp_path)
    exe = compile_c(tmp_path / "replay", [HERE / "native" / "replay.c", tmp_path / "fdi_diag.c"], [tmp_path])
    csv = tmp_path / "inputs.csv"
    np.savetxt(csv, np.column_stack([recorded.y, recorded.u_cmd]), delimiter=",", fmt="%.17g")
    res = subprocess.run([str(exe), str(csv)], capture_output=True, text=True, check=True)
    out = np.loadtxt(res.stdout.splitlines())
    R, F = reference
    assert out.shape == (len(recorded.t), 6)
    np.testing.assert_allclose(out[:, :3], R, rtol=RTOL, atol=ATOL)
    assert first_true(out[:, 3:] > 0) == first_true(F)
    assert (out[:, 3:].astype(bool) == F).all()


@needs_cc
def test_c_program_refuses_non_finite_input(tmp_path, spec):
    write_library(spec, tmp_path)
    exe = compile_c(tmp_path / "replay", [HERE / "native" / "replay.c", tmp_path / "fdi_diag.c"], [tmp_path])
    csv = tmp_path / "bad.csv"
    csv.write_text("0,0,0,0.02,0,0,-0.05,-0.05,0.1\n0,0,0,0.02,0,0,inf,-0.05,0.1\n")
    res = subprocess.run([str(exe), str(csv)], capture_output=True, text=True)
    assert res.returncode == 2 and "input tau1 is not finite" in res.stderr
    assert len(res.stdout.splitlines()) == 1


# --------------------------------------------------------------------------- the native FMU

def test_native_fmu_validates_and_ships_sources(native_fmu):
    assert validate_fmu(str(native_fmu)) == []
    with zipfile.ZipFile(native_fmu) as z:
        names = set(z.namelist())
    assert {"modelDescription.xml", "sources/fdi_diag.c", "sources/fdi_diag.h", "sources/fmi2Functions.c",
            "sources/fdi_diag_fmu.h", f"binaries/{fmpy.platform}/{NATIVE_MODEL_NAME}{fmpy.sharedLibraryExtension}"} \
        <= names
    md = fmpy.read_model_description(str(native_fmu))
    assert md.modelName == NATIVE_MODEL_NAME
    assert [f for f in md.buildConfigurations[0].sourceFileSets[0].sourceFiles] == ["fdi_diag.c", "fmi2Functions.c"]
    by = {}
    for v in md.modelVariables:
        by.setdefault(v.causality, set()).add(v.name)
    assert by == INTERFACE
    fixed = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert all(v.variability == "fixed" for n, v in fixed.items() if n != "threshold")
    assert fixed["threshold"].variability == "tunable"
    assert float(fixed["pole1"].start) == pytest.approx(-78.6655, abs=1e-4) and float(fixed["h"].start) == 1e-3
    assert len(md.outputs) == len(INTERFACE["output"]) == len(md.initialUnknowns)


def test_native_fmu_has_the_pythonfmu_diagnosers_variables(native_fmu, fmu_dir):
    """Same names, types, causalities, units and start values as the pythonfmu Diagnoser (defaults of both)."""
    def table(path):
        md = fmpy.read_model_description(str(path))
        return {v.name: (v.type, v.causality, v.unit, v.variability, None if v.start is None else
                         float(v.start == "true") if v.type == "Boolean" else float(v.start))
                for v in md.modelVariables}
    native, python = table(native_fmu), table(fmu_dir / "Diagnoser.fmu")
    assert set(native) == set(python)
    for name, (typ, causality, unit, variability, start) in python.items():
        assert native[name][:3] == (typ, causality, unit), name
        if name != "threshold":  # tunable in the native FMU (fixed in the pythonfmu one)
            assert native[name][3] == variability, name
        if start is not None:
            assert native[name][4] == pytest.approx(start, rel=1e-15, abs=0), name


def test_native_binary_has_no_python(native_fmu, tmp_path):
    with zipfile.ZipFile(native_fmu) as z:
        z.extractall(tmp_path)
    so = tmp_path / "binaries" / fmpy.platform / f"{NATIVE_MODEL_NAME}{fmpy.sharedLibraryExtension}"
    syms = subprocess.run(["nm", "-D", str(so)], capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in syms.splitlines() if line.strip()]
    assert "fmi2DoStep" in names and "fmi2Instantiate" in names
    assert not [n for n in names if n.startswith(("Py", "_Py"))]
    dyn = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    needed = [ln for ln in dyn.splitlines() if "NEEDED" in ln]
    assert needed and not [ln for ln in needed if "python" in ln.lower()]


@needs_cc
def test_native_fmu_runs_in_a_c_host_without_python(native_fmu, tmp_path):
    """A C program dlopens the FMU binary and steps it: no Python in the process at all."""
    with zipfile.ZipFile(native_fmu) as z:
        z.extractall(tmp_path / "fmu")
    md = fmpy.read_model_description(str(native_fmu))
    so = tmp_path / "fmu" / "binaries" / fmpy.platform / f"{NATIVE_MODEL_NAME}{fmpy.sharedLibraryExtension}"
    exe = compile_c(tmp_path / "host", [HERE / "native" / "host.c"], [FMI_HEADERS], libs=("-ldl",))
    res = subprocess.run([str(exe), str(so), md.guid, "300"], capture_output=True, text=True, env={})
    assert res.returncode == 0, res.stdout + res.stderr
    r = [float(v) for v in res.stdout.split()]
    # a constant input off the operating point: every residual grows and latches
    d = spec_from_options().diagnoser()
    y = np.array([0.0, 0.0, 0.0, 0.03, 0.0, 0.0])
    for _ in range(300):
        ref, flags = d.step(y, [-0.05, -0.05, 0.1])
    np.testing.assert_allclose(r[:3], ref, rtol=RTOL)
    assert r[3:] == [float(f) for f in flags]


@needs_cc
def test_source_only_fmu_compiles_with_fmpy_compile(spec, recorded, reference, tmp_path):
    """sources/ is enough to build the binary elsewhere: `fmpy compile` (all warnings, warnings as errors)."""
    from fdi.fmi.native import build_native_fmu
    fmu = build_native_fmu(spec, tmp_path / "src.fmu", compile=False)
    with zipfile.ZipFile(fmu) as z:
        assert not [n for n in z.namelist() if n.startswith("binaries/")]
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", "--all-warnings", "--warning-as-error", str(fmu)],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert validate_fmu(str(fmu)) == []
    n = 600
    out = replay_fmu(fmu, recorded.y[:n], recorded.u_cmd[:n], 1e-3)
    np.testing.assert_allclose(out["rnorm"], reference[0][:n], rtol=RTOL, atol=ATOL)


def test_fmpy_simulate_command_line(native_fmu, tmp_path):
    out = tmp_path / "out.csv"
    res = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(native_fmu), "--stop-time", "0.2",
                          "--output-file", str(out)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert len(data) == 201 and set(data.dtype.names) >= {"time", "r1", "r2", "r3"}
    assert np.all(np.isfinite(data["r1"]))


def test_native_fmu_matches_online_diagnoser(native_fmu, recorded, reference):
    out = replay_fmu(native_fmu, recorded.y, recorded.u_cmd, recorded.scenario.h)
    R, F = reference
    np.testing.assert_allclose(out["rnorm"], R, rtol=RTOL, atol=ATOL)
    assert first_true(out["flags"]) == first_true(F)
    assert (out["flags"] == F).all() and (out["detected"] == F.any(axis=1)).all()


def test_native_and_pythonfmu_diagnosers_agree_side_by_side(native_fmu, fmu_dir, recorded, reference):
    """Same recorded inputs (faults 1 and 3) into both FMUs: same flags at the same steps, residuals to 1e-12."""
    native = replay_fmu(native_fmu, recorded.y, recorded.u_cmd, recorded.scenario.h, instance_name="native")
    python = replay_fmu(fmu_dir / "Diagnoser.fmu", recorded.y, recorded.u_cmd, recorded.scenario.h,
                        instance_name="python")
    np.testing.assert_allclose(native["rnorm"], python["rnorm"], rtol=RTOL, atol=ATOL)
    assert (native["flags"] == python["flags"]).all() and (native["detected"] == python["detected"]).all()
    assert first_true(native["flags"]) == first_true(reference[1])


def test_initial_state_and_tunable_threshold(native_fmu, spec, recorded):
    x0 = [0.01, -0.02, 0.05, 0.02, 0.001, 0.0]
    n = 400
    out = replay_fmu(native_fmu, recorded.y[:n], recorded.u_cmd[:n], 1e-3,
                     start_values={**{f"{s}0": v for s, v in zip(("X", "Y", "phi", "VX", "VY", "Vphi"), x0)},
                                   "threshold": 2e-4})
    from fdi.evaluation import OnlineDiagnoser
    d = OnlineDiagnoser(spec.generators, spec.window, 2e-4, x0)
    R = np.array([d.step(recorded.y[k], recorded.u_cmd[k])[0] for k in range(n)])
    np.testing.assert_allclose(out["rnorm"], R, rtol=RTOL, atol=ATOL)
    assert out["flags"].any() and first_true(out["flags"]) == [k for k in d.latch_steps]


@pytest.mark.parametrize("column, value, name", [(3, np.nan, "VX = nan"), (7, np.inf, "tau2 = inf"),
                                                 (0, -np.inf, "X = -inf")])
def test_non_finite_input_is_an_error_with_a_log(native_fmu, recorded, column, value, name):
    z = np.column_stack([recorded.y[:50], recorded.u_cmd[:50]])
    z[20, column] = value
    log = []
    with pytest.raises(FMICallException, match="fmi2SetReal failed with status 3"):
        replay_fmu(native_fmu, z[:, :6], z[:, 6:], 1e-3, log=log)
    assert any(st == 3 and f"input {name} is not finite" in msg for st, msg in log), log


class Live:
    """One live native FMU instance stepped sample by sample on the recorded inputs (FMPy, own logger)."""

    def __init__(self, fmu, recorded):
        from fmpy.fmi2 import FMU2Slave

        from fdi.fmi.log import logging_callbacks
        md = fmpy.read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.ins = [self.vr[n] for n in ("X", "Y", "phi", "VX", "VY", "Vphi", "tau1", "tau2", "tau3")]
        self.outs = [self.vr[n] for n in ("r1", "r2", "r3")]
        self.flags = [self.vr[n] for n in ("fault1", "fault2", "fault3")]
        self.recorded, self.log, self.k = recorded, [], 0
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(fmu)),
                               modelIdentifier=NATIVE_MODEL_NAME, instanceName="live")
        self.callbacks = logging_callbacks(self.log)
        self.slave.instantiate(callbacks=self.callbacks)

    def start(self):
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.k = 0

    def run(self, n):
        z = diagnoser_inputs(self.recorded.y, self.recorded.u_cmd)   # y_k with u_{k-1}, as in the loop
        for k in range(self.k, self.k + n):
            self.slave.setReal(self.ins, z[k].tolist())
            self.slave.doStep(k * 1e-3, 1e-3)
        self.k += n
        return self.slave.getReal(self.outs), self.slave.getBoolean(self.flags)


@pytest.fixture
def live(native_fmu, recorded):
    unit = Live(native_fmu, recorded)
    yield unit
    unit.slave.freeInstance()


def test_error_state_until_reset(live, spec, recorded):
    """After a refused NaN every doStep is an error; fmi2Reset restores a working, freshly started instance."""
    live.start()
    first, _ = live.run(30)
    with pytest.raises(FMICallException):
        live.slave.setReal([live.vr["VY"]], [float("nan")])
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        live.slave.doStep(0.03, 1e-3)
    assert "input VY = nan is not finite" in live.log[0][1] and "not allowed in the current state" in live.log[1][1]
    live.slave.reset()
    live.start()
    assert live.run(30)[0] == first  # bit for bit: the same start, the same inputs
    d = spec.diagnoser()
    for k in range(30):
        ref = d.step(recorded.y[k], recorded.u_cmd[k])[0]
    np.testing.assert_allclose(first, ref, rtol=RTOL)
    live.slave.terminate()


def test_threshold_is_tunable_during_the_run(live):
    live.start()
    r, flags = live.run(200)
    assert flags == [False] * 3 and max(r) > 1e-5
    live.slave.setReal([live.vr["threshold"]], [1e-5])   # below the fault-free residuals
    assert live.slave.getReal([live.vr["threshold"]]) == [1e-5]
    assert live.run(1)[1] == [True] * 3
    with pytest.raises(FMICallException):
        live.slave.setReal([live.vr["window"]], [0.1])      # fixed: not during the run
    assert "parameter window is fixed" in live.log[-1][1]
    with pytest.raises(FMICallException):
        live.slave.setReal([live.vr["threshold"]], [-1.0])
    assert "threshold = -1 must be positive" in live.log[-1][1]


def test_design_parameters_are_fixed(native_fmu, recorded):
    log = []
    with pytest.raises(FMICallException):
        replay_fmu(native_fmu, recorded.y[:5], recorded.u_cmd[:5], 1e-3, start_values={"op_VX": 0.03}, log=log)
    assert any("op_VX = 0.03 differs from the design value 0.02" in m for _, m in log), log
    log.clear()
    with pytest.raises(FMICallException):
        replay_fmu(native_fmu, recorded.y[:5], recorded.u_cmd[:5], 1e-3, start_values={"op_equilibrium": True},
                   log=log)
    assert any("op_equilibrium = true differs" in m for _, m in log), log
    ok = replay_fmu(native_fmu, recorded.y[:5], recorded.u_cmd[:5], 1e-3, start_values={"op_VX": 0.02, "h": 1e-3})
    assert ok["rnorm"].shape == (5, 3)


def test_whole_multiples_of_h_are_sub_stepped_and_other_steps_refused(native_fmu, spec, recorded):
    """doStep(t, n h): n samples with the inputs held, the outputs of the last; any other step: fmi2Error."""
    y, u = recorded.y[:200:4], recorded.u_cmd[:200:4]
    got = replay_fmu(native_fmu, y, u, 4e-3)
    d, y_prev, R = spec.diagnoser(), None, []
    for k in range(len(y)):
        u_in = u[k - 1] if k else u[0]  # replay_fmu feeds y_k with u_(k-1), as in the closed loop
        for _ in range(4):
            if y_prev is not None:
                d.advance(y_prev, u_in)
            R.append(d.evaluate(y[k])[0])
            y_prev = y[k]
    np.testing.assert_allclose(got["rnorm"], np.array(R)[3::4], rtol=RTOL)
    log = []
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        replay_fmu(native_fmu, recorded.y[:5], recorded.u_cmd[:5], 1.5e-3, log=log)
    assert any("communication step size 0.0015 s at t = 0 s is not a whole multiple of the sample time h = 0.001 s"
               in m for _, m in log), log


def test_a_scenario_and_the_design_options_give_the_same_fmu(native_fmu, tmp_path):
    for kw in ({}, dict(phi=0.5, vx=0.0, vy=0.02)):
        assert native_guid(spec_from_scenario(Scenario.from_options(**kw))) == native_guid(spec_from_options(**kw))
    assert native_guid(spec_from_options()) != native_guid(spec_from_options(window=0.2))
    shutil.copy(native_fmu, tmp_path / native_fmu.name)
    assert native_fmu_for(spec_from_scenario(Scenario()), tmp_path) == tmp_path / native_fmu.name  # reused


# --------------------------------------------------------------------------- fdi codegen

def test_codegen_from_design_file_equals_design_options(tmp_path, capsys):
    design = tmp_path / "design.json"
    assert main(["design", "--json", str(design), "--step", "0.001"]) == 0
    assert main(["codegen", "--design", str(design), "--out", str(tmp_path / "file")]) == 0
    assert main(["codegen", "--out", str(tmp_path / "opts")]) == 0
    capsys.readouterr()
    a = (tmp_path / "file" / "fdi_diag.c").read_text()
    b = (tmp_path / "opts" / "fdi_diag.c").read_text()
    assert a == b  # the same matrices to the last digit
    ha = (tmp_path / "file" / "fdi_diag.h").read_text().splitlines()
    hb = (tmp_path / "opts" / "fdi_diag.h").read_text().splitlines()
    assert [x for x, y in zip(ha, hb) if x != y] == [" * Design: design file design.json."]
    # without the discrete section the file's continuous generators are discretised: same code
    d = json.loads(design.read_text())
    del d["discrete"]
    (tmp_path / "cont.json").write_text(json.dumps(d))
    s = load_design(tmp_path / "cont.json", h=1e-3)
    assert generate_library(s)["fdi_diag.c"] == b


def _export(tmp_path):
    path = tmp_path / "design.json"
    assert main(["design", "--scheme", "fixed", "--json", str(path), "--step", "0.001"]) == 0
    return json.loads(path.read_text())


@pytest.mark.parametrize("case, error, message", [
    ("nan", DesignError, r"generator 2: Ad\[1, 2\] = nan is not finite"),
    ("inf_B", DesignError, "B has non-finite entries"),
    ("coupled", IsolabilityError, "unisolable design: generator 1 responds to fault 2"),
    ("shape", DimensionError, r"generator 3: Bd has shape \(4, 9\); expected \(4, 10\)"),
    ("unstable", DesignError, "generator 1: the discrete filter is unstable"),
    ("nested", DesignError, "nested too deeply to be a design"),
    ("generator_text", DesignError, r"generators\[1\] is str 'abc'; expected an object"),
    ("discrete_number", DesignError, r"discrete\[0\] is int 5; expected an object"),
    ("discrete_object", DesignError, "'discrete' is dict .*; expected a list of objects"),
    ("ragged_B", DimensionError, "B must be a matrix of numbers; got rows of different lengths"),
    ("text_x0", DimensionError, "x0 must be a vector of numbers; got the text 'zero'"),
    ("text_h", DesignError, r"discrete\[0\] h must be a number; got 'fast'"),
    ("text_M", DimensionError, "generator 1 M must be a matrix of numbers; got entries that are not numbers"),
    ("text_actuator", DesignError, r"generators\[0\]: actuator 'one' is not a wheel number"),
    ("no_Ad", DesignError, "generator 1 discrete: no 'Ad'"),
    ("bad_poles", DesignError, r"generator poles \[\[1\]\] are not numbers"),
])
def test_codegen_refuses_bad_design_files(tmp_path, capsys, case, error, message):
    """Each case: the error's own type and words from load_design; from fdi codegen one line naming the file
    and the field, status 2, nothing written."""
    d = _export(tmp_path)
    if case == "nan":
        d["discrete"][1]["Ad"][1][2] = float("nan")
    elif case == "inf_B":
        d["B"][3][0] = float("inf")
    elif case == "coupled":
        P1, P2 = np.array(d["discrete"][0]["P"]), np.array(d["discrete"][1]["P"])
        d["generators"][0]["P"] = (P1 + 0.1 * P2).tolist()
    elif case == "shape":
        d["discrete"][2]["Bd"] = [row[:9] for row in d["discrete"][2]["Bd"]]
    elif case == "unstable":
        d["discrete"][0]["Ad"] = (1.01 * np.eye(4)).tolist()
    elif case == "generator_text":
        d["generators"][1] = "abc"
    elif case == "discrete_number":
        d["discrete"][0] = 5
    elif case == "discrete_object":
        d["discrete"] = {"a": 1}
    elif case == "ragged_B":
        d["B"] = [[1, 2, 3], [1, 2]]
    elif case == "text_x0":
        d["x0"] = "zero"
    elif case == "text_h":
        d["discrete"][0]["h"] = "fast"
    elif case == "text_M":
        d["generators"][0]["M"] = [[1, "a"]]
    elif case == "text_actuator":
        d["generators"][0]["actuator"] = "one"
    elif case == "no_Ad":
        del d["discrete"][0]["Ad"]
    elif case == "bad_poles":
        d["generators"][0]["poles"] = [[1]]
    bad = tmp_path / f"{case}.json"
    # json writes NaN / Infinity literals, which it reads back
    bad.write_text("[" * 100_000 + "]" * 100_000 if case == "nested" else json.dumps(d))
    with pytest.raises(error, match=message):
        load_design(bad)
    out = tmp_path / "out"
    assert main(["codegen", "--design", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fdi: error: design file {bad}") and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_codegen_refuses_unisolable_measurements(tmp_path, capsys):
    assert main(["codegen", "--measure", "X,Y", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no residual-generator bank exists" in err and "S* ∩ Im L_1 != 0" in err
    assert not (tmp_path / "o").exists()


def test_codegen_fmu_needs_the_diagnoser_interface(tmp_path, capsys):
    assert main(["codegen", "--measure", "X,Y,phi", "--fmu", "--no-compile", "--out", str(tmp_path)]) == 2
    assert "the native FMU has the Diagnoser interface" in capsys.readouterr().err
    assert (tmp_path / "fdi_diag.c").exists()  # the library that could be generated was kept


# --------------------------------------------------------------------------- co-simulation with either diagnoser

def test_fdi_cosim_with_the_native_diagnoser(native_fmu, fmu_dir, tmp_path, capsys):
    """fdi cosim --diagnoser native: the same summary as fdi simulate and as the pythonfmu diagnoser."""
    args = ["--faults", "1,3", "--fault-time", "1", "--duration", "1.3"]
    assert main(["simulate", *args, "--out", str(tmp_path / "sim")]) == 0
    assert main(["cosim", *args, "--fmus", str(fmu_dir), "--out", str(tmp_path / "py")]) == 0
    before = set(fmu_dir.glob(f"{NATIVE_MODEL_NAME}-*.fmu"))   # the folder is the run's: other tests add theirs
    assert main(["cosim", *args, "--fmus", str(fmu_dir), "--diagnoser", "native", "--out", str(tmp_path / "c")]) == 0
    capsys.readouterr()
    s = {k: json.loads((tmp_path / k / "summary.json").read_text()) for k in ("sim", "py", "c")}
    assert s["c"]["diagnoser"] == "native" and s["py"]["diagnoser"] == "python"
    assert s["sim"]["isolated"] and s["sim"]["faulty"] == [1, 3]
    for key in ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags", "stopped"):
        assert s["c"][key] == s["py"][key] == s["sim"][key], key
    runs = {k: np.genfromtxt(tmp_path / k / "run.csv", delimiter=",", names=True) for k in ("py", "c")}
    for r in ("r1", "r2", "r3"):  # run.csv keeps 12 significant digits: 1e-11 is its resolution, not ours
        np.testing.assert_allclose(runs["c"][r], runs["py"][r], rtol=1e-11, atol=ATOL)
    assert set(fmu_dir.glob(f"{NATIVE_MODEL_NAME}-*.fmu")) == before  # the default design's FMU was reused


def test_cosim_builds_a_native_diagnoser_for_another_design(fmu_dir, tmp_path):
    from fdi.fmi.ssp import COMPONENTS
    from fdi.studies.cosim import cosim_scenario
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for n in COMPONENTS:
        shutil.copy(fmu_dir / f"{n}.fmu", fmus)
    sc = Scenario.from_options(faults="2", fault_time=0.5, duration=0.8, window=0.05, threshold=6e-4)
    co = cosim_scenario(sc, fmu_dir=fmus, diagnoser="native")
    built = list(fmus.glob(f"{NATIVE_MODEL_NAME}-*.fmu"))
    assert len(built) == 1
    # another threshold and initial estimate are parameters of that FMU: it is reused, not rebuilt
    again = cosim_scenario(sc.with_(threshold=7e-4, x0=(0.001, 0, 0, 0.02, 0, 0)), fmu_dir=fmus, diagnoser="native")
    assert list(fmus.glob(f"{NATIVE_MODEL_NAME}-*.fmu")) == built
    assert again.latch_steps == simulate(sc.with_(threshold=7e-4, x0=(0.001, 0, 0, 0.02, 0, 0))).latch_steps
    md = fmpy.read_model_description(str(built[0]))
    assert {v.name: v.start for v in md.modelVariables}["window"] == "0.050000000000000003"
    ref = simulate(sc)
    assert co.latch_steps == ref.latch_steps and co.summary["isolated"]


def test_ssp_variant_with_the_native_diagnoser(native_fmu, fmu_dir, tmp_path):
    """robot_system(diagnoser="native") packs DiagnoserNative.fmu as the Diagnoser component; the archive
    validates against FMPy's SSP schemas and runs like the pythonfmu variant."""
    from fmpy.ssp.ssd import read_ssd as fmpy_read_ssd

    from fdi.evaluation import Fault
    from fdi.fmi.master import CoSimulation
    from fdi.fmi.ssp import fault_parameter_set, pack_ssp, robot_system
    ps = fault_parameter_set("fault 1+3 at 1 s", [Fault(1, 1.0), Fault(3, 1.0)])
    runs = {}
    for variant in ("python", "native"):
        system = robot_system("fault 1+3 at 1 s", parameter_sets=[("fault 1+3 at 1 s", ps)], stop_time=1.3,
                              diagnoser=variant)
        ssp = pack_ssp(tmp_path / f"{variant}.ssp", fmu_dir, system=system)
        fmpy_read_ssd(str(ssp), validate=True)
        with zipfile.ZipFile(ssp) as z:
            assert (f"resources/{NATIVE_MODEL_NAME}.fmu" in z.namelist()) == (variant == "native")
        with CoSimulation(ssp) as cs:
            runs[variant] = cs.run(order="gauss-seidel").data
            if variant == "native":
                jacobi = cs.run(order="jacobi").data
    for i in (1, 2, 3):
        np.testing.assert_array_equal(runs["native"][f"Diagnoser.fault{i}"], runs["python"][f"Diagnoser.fault{i}"])
        np.testing.assert_allclose(runs["native"][f"Diagnoser.r{i}"], runs["python"][f"Diagnoser.r{i}"],
                                   rtol=RTOL, atol=ATOL)
    assert runs["native"]["Diagnoser.fault1"][-1] and runs["native"]["Diagnoser.fault3"][-1]
    # another importer: libcosim (a C++ master, Jacobi) runs the native archive like our Jacobi master
    series, _, _ = run_libcosim(tmp_path / "native.ssp", 1.3, "Diagnoser", [f"r{i}" for i in (1, 2, 3)])
    for i in (1, 2, 3):
        r = series[f"r{i}"][1]
        assert len(r) == 1300
        np.testing.assert_allclose(r, jacobi[f"Diagnoser.r{i}"][:1300], rtol=RTOL, atol=ATOL)


def test_compiled_binaries_are_kept_by_what_the_compile_reads(tmp_path, monkeypatch):
    """A second build of the same design takes the binary kept from the first (the same bytes as compiling again,
    FDI_BUILD_CACHE=0); another design is another key, and so compiled."""
    from fdi.fmi.native_fmi import build_key
    monkeypatch.setenv("FDI_CACHE_DIR", str(tmp_path / "cache"))
    first = build_native_fmu(spec_from_options(), tmp_path / "a" / "D.fmu")
    kept = list((tmp_path / "cache" / "native").iterdir())
    assert len(kept) == 1 and (kept[0] / "complete").is_file()
    again = build_native_fmu(spec_from_options(), tmp_path / "b" / "D.fmu")
    monkeypatch.setenv("FDI_BUILD_CACHE", "0")
    fresh = build_native_fmu(spec_from_options(), tmp_path / "c" / "D.fmu")
    assert first.read_bytes() == again.read_bytes() == fresh.read_bytes()
    monkeypatch.delenv("FDI_BUILD_CACHE")
    build_native_fmu(spec_from_options(threshold=9e-4, window=0.2), tmp_path / "d" / "D.fmu")
    assert len(list((tmp_path / "cache" / "native").iterdir())) == 2
    for d in ("a", "d"):
        (tmp_path / d / "x").mkdir()
        with zipfile.ZipFile(tmp_path / d / "D.fmu") as z:
            z.extractall(tmp_path / d / "x")
    assert build_key(tmp_path / "a" / "x") != build_key(tmp_path / "d" / "x")

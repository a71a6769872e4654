"""The Python-free system: the four native components (fdi.fmi.native_system) with DiagnoserNative.

Real parts only: the FMUs are built with `fdi build --native` (FMPy's CMake tooling), run by fdi.fmi.master, by
libcosim, by FMPy's simulate_ssp and by a C master without Python (tests/native_system/host.c), and compared with
the pythonfmu system and `fdi simulate` on the same scenarios.
"""

import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from _libcosim import run_libcosim  # tests/_libcosim.py
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fdi.cli import main
from fdi.evaluation import Fault
from fdi.evaluation import SensorNoise as Noise
from fdi.exceptions import ScenarioError
from fdi.fmi.master import CosimError, CoSimulation
from fdi.fmi.native_system import (
    NATIVE_COMPONENTS,
    NATIVE_SSP,
    SYSTEM_FMUS,
    NativeSystemError,
    check_scenario,
    component_sources,
    native_replacements,
    native_robot_system,
    numpy_normals,
)
from fdi.fmi.slave import parse_trajectory_parameter, trajectory_parameter
from fdi.fmi.ssp import fault_parameter_set, fmpy_parameter_set, pack_ssp, read_ssd
from fdi.simulation import Scenario, paper_scenarios, simulate
from fdi.studies.cosim import cosim_scenario, default_system
from fdi.trajectory import Circle, FigureEight, Line, Spin, Waypoints

HERE = Path(__file__).resolve().parent
GCC = shutil.which("gcc") or shutil.which("cc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-ffp-contract=off"]
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
#: states, measurements and commands of the two systems: relative to each column's largest value
RTOL = 1e-12

pytestmark = pytest.mark.skipif(GCC is None or shutil.which("cmake") is None, reason="needs a C compiler and cmake")


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory):
    """`fdi build --native --out DIR`: the five native FMUs and fdi-robot-native.ssp."""
    out = tmp_path_factory.mktemp("native")
    assert main(["build", "--native", "--out", str(out)]) == 0
    return out


def rel(a, b):
    """Largest difference of a and b, relative to the largest magnitude of each column of b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float((np.abs(a - b) / np.maximum(np.abs(b).max(axis=0), 1e-300)).max())


def unit_of(native_dir, component):
    return native_dir / SYSTEM_FMUS[component]


# --------------------------------------------------------------------------- the FMUs

def test_fdi_build_native_writes_the_system(native_dir):
    names = {p.name for p in native_dir.iterdir()}
    assert set(SYSTEM_FMUS.values()) | {NATIVE_SSP} <= names
    s = read_ssd(native_dir / NATIVE_SSP, validate=True)
    assert {c: Path(x.source).name for c, x in s.components.items()} == SYSTEM_FMUS
    with zipfile.ZipFile(native_dir / NATIVE_SSP) as z:
        assert {f"resources/{f}" for f in SYSTEM_FMUS.values()} <= set(z.namelist())
    from fmpy.ssp.ssd import read_ssd as fmpy_read_ssd
    fmpy_read_ssd(str(native_dir / NATIVE_SSP), validate=True)


@pytest.mark.parametrize("component", list(NATIVE_COMPONENTS))
def test_fmu_validates_and_has_the_pythonfmu_variables(native_dir, fmu_dir, component):
    """Same names, value references, types, causalities, variabilities, units, start values, descriptions and
    initial dependencies as the pythonfmu FMU it replaces."""
    path = unit_of(native_dir, component)
    assert validate_fmu(str(path)) == []
    native, python = (fmpy.read_model_description(str(p)) for p in (path, fmu_dir / f"{component}.fmu"))
    assert native.modelName == NATIVE_COMPONENTS[component]

    def table(md):
        return [(v.name, v.valueReference, v.type, v.causality, v.variability, v.unit, v.description,
                 None if v.start is None else (float(v.start) if v.type == "Real" else str(v.start).lower()))
                for v in md.modelVariables]

    assert table(native) == table(python)

    def deps(md):
        return {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.initialUnknowns}

    assert deps(native) == deps(python)
    assert [u.variable.name for u in native.outputs] == [u.variable.name for u in python.outputs]


@pytest.mark.parametrize("component", list(NATIVE_COMPONENTS))
def test_binary_needs_only_libc_and_libm_and_never_allocates(native_dir, component, tmp_path):
    with zipfile.ZipFile(unit_of(native_dir, component)) as z:
        z.extractall(tmp_path)
    model = NATIVE_COMPONENTS[component]
    so = tmp_path / "binaries" / fmpy.platform / f"{model}{fmpy.sharedLibraryExtension}"
    dyn = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    needed = {ln.split("[")[1].split("]")[0] for ln in dyn.splitlines() if "(NEEDED)" in ln}
    assert needed and needed <= {"libc.so.6", "libm.so.6"}, needed
    syms = subprocess.run(["nm", "-D", str(so)], capture_output=True, text=True, check=True).stdout.split("\n")
    undefined = {ln.split()[-1].split("@")[0] for ln in syms if ln.strip().startswith("U ")}
    assert not [s for s in undefined if s.startswith(("Py", "_Py"))]
    assert not undefined & {"malloc", "calloc", "realloc", "free"}  # memory only from the host's callbacks
    exported = {ln.split()[-1] for ln in syms if " T " in ln}
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2SetString", "fmi2GetReal"} <= exported


@pytest.mark.parametrize("component", list(NATIVE_COMPONENTS))
def test_sources_compile_as_strict_c99(component, tmp_path):
    files = component_sources(component)
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    src = tmp_path / "sources"
    for c in sorted(src.glob("*.c")):
        res = subprocess.run([GCC, *CFLAGS, "-O2", f"-I{FMI_HEADERS}", f"-I{src}", "-c", str(c), "-o",
                              str(c.with_suffix(".o"))], capture_output=True, text=True)
        assert res.returncode == 0 and res.stderr == "", res.stderr
    undefined = set(subprocess.run(["nm", "-u", *map(str, src.glob("*.o"))], capture_output=True, text=True,
                                   check=True).stdout.split())
    assert not undefined & {"malloc", "calloc", "realloc", "free"}
    listed = fmpy.read_model_description(str(tmp_path)).buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert sorted(listed) == sorted(c.name for c in src.glob("*.c"))


# --------------------------------------------------------------------------- the noise stream

_FILL = r"""
#include "fdi_sys.h"
void fill(unsigned seed, double *out, long n)
{
    fdi_pcg64 g;
    long i;
    fdi_pcg64_seed(&g, seed);
    for (i = 0; i < n; ++i) {
        out[i] = fdi_standard_normal(&g);
    }
}
"""


def test_noise_stream_is_numpys_bit_for_bit(tmp_path):
    """fdi_rng.c against numpy.random.default_rng(seed).normal: 10^6 draws per seed (tail and wedge included)."""
    import ctypes
    files = component_sources("SensorNoise")
    for name in ("fdi_rng.c", "fdi_model.c", "fdi_sys.h", "fdi_ziggurat.h"):
        (tmp_path / name).write_text(files[f"sources/{name}"])
    (tmp_path / "fill.c").write_text(_FILL)
    lib = tmp_path / "librng.so"
    res = subprocess.run([GCC, *CFLAGS, "-O2", "-shared", "-fPIC", f"-I{tmp_path}", str(tmp_path / "fill.c"),
                          str(tmp_path / "fdi_rng.c"), str(tmp_path / "fdi_model.c"), "-o", str(lib), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    fill = ctypes.CDLL(str(lib)).fill
    fill.argtypes = [ctypes.c_uint, np.ctypeslib.ndpointer(np.float64), ctypes.c_long]
    n = 1_000_000
    for seed in (0, 1, 12345, 2 ** 31 - 1):
        out = np.empty(n)
        fill(seed, out, n)
        ref = np.random.default_rng(seed).normal(0.0, 1.0, n)
        assert np.array_equal(out, ref), (seed, int(np.argmax(out != ref)))
    assert np.array_equal(numpy_normals(5, 3000), np.random.default_rng(5).normal(0.0, 1.0, 3000))


class Live:
    """One native FMU instance through FMPy, with its log."""

    def __init__(self, path, name="live"):
        from fmpy.fmi2 import FMU2Slave

        from fdi.fmi.log import logging_callbacks
        md = fmpy.read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.log = []
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.callbacks = logging_callbacks(self.log)
        self.slave.instantiate(callbacks=self.callbacks)

    def set(self, **values):
        for k, v in values.items():
            vr = [self.vr[k]]
            if isinstance(v, bool):
                self.slave.setBoolean(vr, [v])
            elif isinstance(v, int):
                self.slave.setInteger(vr, [v])
            elif isinstance(v, str):
                self.slave.setString(vr, [v])
            else:
                self.slave.setReal(vr, [float(v)])

    def start(self, stop_time=1.0, **values):
        self.slave.setupExperiment(startTime=0.0, stopTime=stop_time)
        self.set(**values)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def real(self, *names):
        return self.slave.getReal([self.vr[n] for n in names])

    def messages(self):
        return " | ".join(m for _, m in self.log)


@pytest.fixture
def live(native_dir):
    made = []

    def make(component, name="live"):
        made.append(Live(unit_of(native_dir, component), name))
        return made[-1]
    yield make
    for unit in made:
        unit.slave.freeInstance()


def test_sensor_noise_fmu_draws_the_stream_of_fdi_simulate(live):
    states = ("X", "Y", "phi", "VX", "VY", "Vphi")
    unit = live("SensorNoise")
    unit.start(variance=1e-6, seed=3)
    x = np.random.default_rng(9).uniform(-1, 1, (2000, 6))
    noise = Noise(1e-6, 3, 6)
    for k in range(2000):
        unit.slave.setReal([unit.vr[f"{s}_true"] for s in states], x[k].tolist())
        unit.slave.doStep(k * 1e-3, 1e-3)
        assert unit.real(*states) == (x[k] + noise.sample()).tolist()
    unit.slave.reset()  # restarts the stream
    unit.start(variance=1e-6, seed=3)
    unit.slave.setReal([unit.vr[f"{s}_true"] for s in states], [0.0] * 6)
    unit.slave.doStep(0.0, 1e-3)
    assert unit.real(*states) == Noise(1e-6, 3, 6).sample().tolist()


# --------------------------------------------------------------------------- the two systems

@pytest.fixture(scope="module")
def systems(native_dir, fmu_dir):
    """The robot system run by fdi.fmi.master with the pythonfmu FMUs and with the native ones (the default design's
    DiagnoserNative); one CoSimulation each, reused."""
    sc = Scenario()
    with CoSimulation(default_system(), fmus=fmu_dir) as py, \
            CoSimulation(default_system(), fmus=fmu_dir, replace=native_replacements(sc, native_dir)) as c:
        yield py, c


def short_paper(name):
    return dict(paper_scenarios(fault_time=1.0, duration=1.3))[name]


@pytest.mark.parametrize("name", [n for n, _ in paper_scenarios()])
def test_paper_scenarios_agree_with_the_pythonfmu_system(systems, name):
    """The paper's seven scenarios (faults at 1 s, 1.3 s): the same flags at every step, the latch times of fdi
    simulate, and states, measurements and torques equal to the bit (to 1e-12 is what is promised)."""
    py, c = systems
    sc = short_paper(name)
    a, b = cosim_scenario(sc, cosim=c), cosim_scenario(sc, cosim=py)
    assert (a.flags == b.flags).all() and a.latch_steps == b.latch_steps == simulate(sc).latch_steps
    assert a.stop_step == b.stop_step
    for x, y in ((a.x, b.x), (a.y, b.y), (a.u_cmd, b.u_cmd), (a.u_applied, b.u_applied)):
        assert rel(x, y) <= RTOL
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)  # measured: bit for bit
    np.testing.assert_allclose(a.rnorm, b.rnorm, rtol=1e-12, atol=1e-18)
    assert a.summary["isolated"] == (name != "fault-free") and not a.summary["false_alarms"]


def test_trajectory_scenario_agrees_with_the_pythonfmu_system(native_dir, fmu_dir):
    """A figure eight with wheel 2 failing (decoupled diagnoser, hold stop): same flags at every step, states to 1e-12.
    Not to the bit: numpy's vectorised arctan2 (the reference heading) is not libm's on every machine."""
    sc = Scenario.from_options(trajectory=FigureEight(0.25, 0.05), faults="2", fault_time=1.0, duration=1.5)
    with CoSimulation(default_system(), fmus=fmu_dir, replace=native_replacements(sc, native_dir)) as c:
        a = cosim_scenario(sc, cosim=c)
    b = cosim_scenario(sc, fmu_dir=fmu_dir)
    assert (a.flags == b.flags).all() and a.latch_steps == b.latch_steps == simulate(sc).latch_steps
    assert a.latch_steps[1] is not None and a.latch_steps[0] is None and a.latch_steps[2] is None
    assert a.stop_step == b.stop_step and a.summary["stop_mode"] == "hold"
    for x, y in ((a.x, b.x), (a.y, b.y), (a.u_cmd, b.u_cmd)):
        assert rel(x, y) <= RTOL


@pytest.mark.parametrize("traj, stop_mode", [
    (Circle(0.3, 0.04, clockwise=True), "zero-torque"),
    (Line(0.03, direction=0.7, heading=0.2, spin=0.1, origin=(0.1, -0.2)), "hold"),
    (Spin(0.3, heading=0.4), "hold"),
    (FigureEight(0.3, 0.04, heading=0.5, axis=0.3), "hold"),
])
def test_every_analytic_trajectory_agrees_with_fdi_simulate(native_dir, traj, stop_mode):
    sc = Scenario.from_options(trajectory=traj, faults="1,3", fault_time=0.6, duration=1.0, stop_mode=stop_mode)
    with CoSimulation(default_system(), replace=native_replacements(sc, native_dir)) as c:
        a = cosim_scenario(sc, cosim=c)
    s = simulate(sc)
    assert a.latch_steps == s.latch_steps and a.stop_step == s.stop_step and a.stop_step is not None
    for x, y in ((a.x, s.x), (a.y, s.y), (a.u_cmd, s.u_cmd)):
        assert rel(x, y) <= RTOL


def test_cosim_scenario_system_native_and_the_cli(native_dir, tmp_path, capsys):
    """fdi cosim --system native: the summary of fdi simulate; cosim_scenario(system="native") the same run."""
    args = ["--faults", "2", "--fault-time", "0.5", "--duration", "0.8"]
    assert main(["simulate", *args, "--out", str(tmp_path / "sim")]) == 0
    assert main(["cosim", *args, "--system", "native", "--fmus", str(native_dir), "--out", str(tmp_path / "c")]) == 0
    capsys.readouterr()
    import json
    s = {k: json.loads((tmp_path / k / "summary.json").read_text()) for k in ("sim", "c")}
    assert s["c"]["system"] == "native" and s["c"]["diagnoser"] == "native"
    for key in ("faulty", "latch_times", "isolation_delay", "false_alarms", "wrong_flags", "stopped", "stop_time"):
        assert s["c"][key] == s["sim"][key], key
    sc = Scenario.from_options(faults="2", fault_time=0.5, duration=0.8)
    res = cosim_scenario(sc, fmu_dir=native_dir, system="native")
    assert res.latch_steps == simulate(sc).latch_steps
    assert set(res.cosim.step_times) == set(SYSTEM_FMUS)


# --------------------------------------------------------------------------- other masters

@pytest.fixture(scope="module")
def short_native_ssp(native_dir, tmp_path_factory):
    ps = fault_parameter_set("fault 1+3 at 1 s", [Fault(1, 1.0), Fault(3, 1.0)])
    system = native_robot_system("fault 1+3 at 1 s", parameter_sets=[("fault 1+3 at 1 s", ps)], stop_time=1.3)
    return pack_ssp(tmp_path_factory.mktemp("ssp") / "native.ssp", native_dir, system=system)


def test_native_ssp_in_libcosim_and_fmpy(short_native_ssp):
    with CoSimulation(short_native_ssp) as cs:  # the FMUs packed in the archive
        ja = cs.run(order="jacobi").data
        gs = cs.run(order="gauss-seidel").data
    assert gs["Diagnoser.fault1"][-1] and gs["Diagnoser.fault3"][-1] and not gs["Diagnoser.fault2"][-1]
    series, flags, slaves = run_libcosim(short_native_ssp, 1.3, "Diagnoser", [f"r{i}" for i in (1, 2, 3)],
                                         ("fault1", "fault2", "fault3"))
    assert slaves == 5 and flags == {"fault1": True, "fault2": False, "fault3": True}
    for i in (1, 2, 3):
        r = series[f"r{i}"][1]
        assert len(r) == 1300
        np.testing.assert_allclose(r, ja[f"Diagnoser.r{i}"][:1300], rtol=1e-12, atol=1e-18)
    from fmpy.ssp.simulation import simulate_ssp
    fm = simulate_ssp(str(short_native_ssp), stop_time=1.3, step_size=1e-3,
                      parameter_set=fmpy_parameter_set(read_ssd(short_native_ssp)))
    n = min(len(fm), len(ja) - 1)
    for i in (1, 2, 3):  # FMPy starts every connector at 0: a start-up transient, forgotten after 0.5 s
        np.testing.assert_allclose(fm[f"Diagnoser.r{i}"][500:n], ja[f"Diagnoser.r{i}"][501:n + 1], rtol=0, atol=1e-9)
    assert fm["Diagnoser.fault1"][n - 1] and fm["Diagnoser.fault3"][n - 1] and not fm["Diagnoser.fault2"][n - 1]


def _host_config(ssp, unzip, path, n, record):
    """The C master's configuration for the packed system: components in the SSD's order, the bound parameters,
    the connections, the recorded outputs."""
    s = read_ssd(ssp)
    with zipfile.ZipFile(ssp) as z:
        z.extractall(unzip)
    index, mds, lines = {}, {}, []
    for i, (name, comp) in enumerate(s.components.items()):
        fmu = unzip / comp.source
        md = fmpy.read_model_description(str(fmu))
        d = unzip / f"x_{name}"
        with zipfile.ZipFile(fmu) as z:
            z.extractall(d)
        so = d / "binaries" / fmpy.platform / f"{md.coSimulation.modelIdentifier}{fmpy.sharedLibraryExtension}"
        lines.append(f"fmu {name} {so} {md.guid} {(d / 'resources').as_uri()}")
        index[name], mds[name] = i, {v.name: v for v in md.modelVariables}
        for pname, (typ, value) in comp.parameters.items():
            v = mds[name][pname]
            kind = {"Real": "real", "Integer": "int", "Boolean": "bool", "String": "str"}[typ]
            text = repr(float(value)) if typ == "Real" else (str(int(value)) if typ != "String" else value)
            lines.append(f"{kind} {i} {v.valueReference} {text}")
    for c in s.connections:
        v = mds[c.start_element][c.start_connector]
        lines.append(f"conn {'b' if v.type == 'Boolean' else 'r'} {index[c.start_element]} {v.valueReference} "
                     f"{index[c.end_element]} {mds[c.end_element][c.end_connector].valueReference}")
    for comp, var in record:
        v = mds[comp][var]
        lines.append(f"rec {'b' if v.type == 'Boolean' else 'r'} {index[comp]} {v.valueReference}")
    lines.append(f"run 0.001 {n}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_c_master_runs_the_system_without_python(short_native_ssp, tmp_path):
    """A Gauss-Seidel master in C (no Python in the process, empty environment) runs the packed system: the
    record of fdi.fmi.master to the bit."""
    exe = tmp_path / "host"
    res = subprocess.run([GCC, *CFLAGS, f"-I{FMI_HEADERS}", str(HERE / "native_system" / "host.c"), "-o", str(exe),
                          "-ldl"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    record = [("RobotPlant", s) for s in ("X", "Y", "phi", "VX", "VY", "Vphi")] + \
        [("Diagnoser", f"r{i}") for i in (1, 2, 3)] + [("Diagnoser", f"fault{i}") for i in (1, 2, 3)]
    cfg = _host_config(short_native_ssp, tmp_path / "ssp", tmp_path / "host.cfg", 1300, record)
    run = subprocess.run([str(exe), str(cfg)], capture_output=True, text=True, env={})
    assert run.returncode == 0, run.stderr[-3000:]
    out = np.loadtxt(run.stdout.splitlines())
    assert out.shape == (1301, 12)
    with CoSimulation(short_native_ssp) as cs:
        ours = cs.run(order="gauss-seidel", record=[f"{c}.{v}" for c, v in record]).data
    for j, (comp, var) in enumerate(record):
        assert np.array_equal(out[:, j], ours[f"{comp}.{var}"].astype(float)), (comp, var)
    assert out[-1, 9] == 1 and out[-1, 10] == 0 and out[-1, 11] == 1


# --------------------------------------------------------------------------- refusals and errors

def test_waypoints_and_recorded_paths_are_refused(native_dir, live, tmp_path, capsys):
    wp = Waypoints([[0, 0], [0.1, 0]], 0.02)
    sc = Scenario.from_options(trajectory=wp, duration=1.0)
    with pytest.raises(NativeSystemError, match="waypoints is not supported by the native system"):
        check_scenario(sc)
    unit = live("Supervisor")
    with pytest.raises(FMICallException):
        unit.start(trajectory=trajectory_parameter(wp))
    assert "trajectory waypoints is not supported by the native Supervisor" in unit.messages()
    rc = main(["cosim", "--system", "native", "--trajectory", "waypoints", "--path", str(_route(tmp_path)),
               "--speed", "0.02", "--duration", "0.5", "--fmus", str(native_dir), "--out", str(tmp_path / "o")])
    assert rc == 2 and "not supported by the native system" in capsys.readouterr().err


def _route(tmp_path):
    p = tmp_path / "route.csv"
    p.write_text("X,Y\n0,0\n0.1,0\n")
    return p


@pytest.mark.parametrize("text", [
    '{"name": "circle", "radius": -1, "speed": 0.05}',
    '{"name": "blob"}',
    '{"name": "line"}',
    '{"name": "spin", "rate": 0.3, "wobble": 1}',
    '{"name": "figure8", "size": 0.3, "speed": 0.04, "heading": "sideways"}',
    '{"name": "circle", "radius": 0.2, "speed": 0.05, "clockwise": "maybe"}',
    '{"name": "Figure-Eight", "size": 0.3, "speed": -0.04}',
    '{"name": "spin", "rate": NaN}',
    '{"name": "spin", "rate": 0.2, "heading": "tangent"}',
    '[1, 2]',
])
def test_bad_trajectories_are_refused_with_the_pythonfmu_message(live, text):
    with pytest.raises(ScenarioError) as exc:
        parse_trajectory_parameter(text)
    unit = live("Supervisor")
    with pytest.raises(FMICallException):
        unit.start(trajectory=text)
    assert f"exit_initialization_mode failed: {exc.value}" in unit.messages()


def test_stop_mode_and_controller_parameters_are_checked(live):
    unit = live("Supervisor", "a")
    with pytest.raises(FMICallException):
        unit.start(stop_mode="hover")
    assert "stop_mode = 'hover'; expected one of hold, zero-torque (or empty for the default)" in unit.messages()
    unit = live("Supervisor", "b")
    with pytest.raises(FMICallException):
        unit.start(stop_mode="hold")
    assert "stop_mode = 'hold' needs the tracking controller" in unit.messages()
    unit = live("Supervisor", "c")
    with pytest.raises(FMICallException):
        unit.start(trajectory=trajectory_parameter(Circle(0.2, 0.02)), wn=0.0)
    assert "tracking wn must be greater than 0.0; got 0.0" in unit.messages()


def test_infeasible_trajectory_refused_or_warned_as_the_pythonfmu_supervisor(live):
    traj = FigureEight(0.25, 0.05)
    with pytest.raises(ScenarioError) as exc:
        Scenario.from_options(trajectory=traj, duration=35.0)
    unit = live("Supervisor", "stop time given")
    with pytest.raises(FMICallException):
        unit.start(stop_time=35.0, trajectory=trajectory_parameter(traj))
    assert str(exc.value) in unit.messages()
    unit = live("Supervisor", "no stop time")
    unit.slave.setupExperiment(startTime=0.0)  # no stop time: checked over one lap, a warning
    unit.set(trajectory=trajectory_parameter(traj))
    unit.slave.enterInitializationMode()
    unit.slave.exitInitializationMode()
    assert [st for st, _ in unit.log] == [1] and "the master gave no stop time" in unit.messages()


def test_step_errors_are_discards_and_parameters_are_checked(live):
    plant = live("RobotPlant", "plant")
    plant.start()
    x0 = plant.real("X", "Y", "phi", "VX", "VY", "Vphi")
    plant.set(tau1=float("nan"))
    with pytest.raises(FMICallException) as exc:
        plant.slave.doStep(0.0, 1e-3)
    assert exc.value.status == 2 and "input tau1 = nan at t = 0 s is not finite" in plant.messages()
    assert plant.real("X", "Y", "phi", "VX", "VY", "Vphi") == x0  # outputs unchanged, instance usable
    plant.set(tau1=-0.05, M=-1.0)
    with pytest.raises(FMICallException):
        plant.slave.doStep(0.0, 1e-3)
    assert "robot parameters changed to invalid values: robot parameter M must be positive; got -1.0" in \
        plant.messages()
    plant.set(M=9.0)  # tunable: the next step integrates the heavier robot
    plant.slave.doStep(0.0, 1e-3)
    from fdi.model import PAPER_TORQUES, RobotParams
    from fdi.plants import NominalPlant
    ref = NominalPlant(RobotParams(M=9.0)).step(np.array(x0), np.array([-0.05, 0.0, 0.0]), 1e-3)
    assert plant.real("X", "Y", "phi", "VX", "VY", "Vphi") == ref.tolist()
    with pytest.raises(FMICallException):
        plant.set(X0=1.0)  # fixed
    with pytest.raises(FMICallException):
        plant.set(X=1.0)  # an output
    assert "X0 is a fixed parameter" in plant.messages() and "X is an output and cannot be set" in plant.messages()
    fi = live("FaultInjection", "fi")
    with pytest.raises(FMICallException):
        fi.start(severity1=2.0)
    assert "severity of actuator 1 must be in [0.0, 1.0]; got 2.0" in fi.messages()
    noise = live("SensorNoise", "noise")
    with pytest.raises(FMICallException):
        noise.start(seed=-1)
    assert "seed must be a non-negative integer; got -1" in noise.messages()
    assert PAPER_TORQUES


def test_fault_injection_times_and_multiples_of_the_sample_time(live):
    fi = live("FaultInjection", "fi")
    fi.start(fault_time1=0.002, severity1=0.25)
    fi.set(tau1_cmd=0.1, tau2_cmd=0.2, tau3_cmd=-0.3)
    out = []
    for k in range(4):
        fi.slave.doStep(k * 1e-3, 1e-3)
        out.append(fi.real("tau1", "tau2", "tau3"))
    assert out[:2] == [[0.1, 0.2, -0.3]] * 2 and out[2:] == [[0.75 * 0.1, 0.2, -0.3]] * 2
    if "h" in fi.vr:  # a communication step of n h: the last sample's output; another step is an error
        fi2 = live("FaultInjection", "fi2")
        fi2.start(fault_time1=0.002, severity1=0.25)
        fi2.set(tau1_cmd=0.1, tau2_cmd=0.2, tau3_cmd=-0.3)
        fi2.slave.doStep(0.0, 3e-3)
        assert fi2.real("tau1") == [0.75 * 0.1]
        with pytest.raises(FMICallException):
            fi2.slave.doStep(3e-3, 1.5e-3)
        assert "is not a whole multiple of the sample time" in fi2.messages()


def test_native_system_refuses_nothing_it_can_run(native_dir):
    with pytest.raises(CosimError, match="system must be 'python' or 'native'"):
        cosim_scenario(Scenario(duration=0.1), system="C")
    check_scenario(Scenario.from_options(trajectory=Spin(0.2), duration=1.0))


@pytest.mark.parametrize("component", ["SensorNoise", "Supervisor", "RobotPlant"])
def test_fmu_state_saves_restores_and_serialises(live, component):
    """fmi2GetFMUstate / fmi2SetFMUstate and their serialisation: a restored instance repeats its steps bit for bit
    (the noise stream, the controller's latch and stop, the plant's state)."""
    unit = live(component)
    start = {"SensorNoise": {"seed": 4}, "RobotPlant": {},
             "Supervisor": {"trajectory": trajectory_parameter(Circle(0.2, 0.02))}}[component]
    unit.start(**start)
    outs = {"SensorNoise": ("X", "VX", "Vphi"), "RobotPlant": ("X", "VX", "Vphi"),
            "Supervisor": ("tau1", "tau2", "tau3")}[component]

    def run(k0, n):
        rows = []
        for k in range(k0, k0 + n):
            if component == "Supervisor":
                unit.slave.setBoolean([unit.vr["fault_detected"]], [k >= k0 + 5])
            elif component == "RobotPlant":
                unit.slave.setReal([unit.vr["tau1"]], [0.01 * np.sin(k)])
            unit.slave.doStep(k * 1e-3, 1e-3)
            rows.append(unit.real(*outs))
        return rows
    run(0, 50)
    state = unit.slave.getFMUstate()
    first = run(50, 300)
    unit.slave.setFMUstate(state)
    assert run(50, 300) == first
    blob = unit.slave.serializeFMUstate(state)
    unit.slave.freeFMUstate(state)
    unit.slave.setFMUstate(unit.slave.deSerializeFMUstate(blob))
    assert run(50, 300) == first
    with pytest.raises(FMICallException):
        unit.slave.setFMUstate(unit.slave.deSerializeFMUstate(bytes(len(blob))))
    assert "not a state of this FMU" in unit.messages()


def test_a_scenario_bound_native_system_runs_from_its_archive_alone(native_dir, tmp_path):
    """to_native(scenario_system(...)): every parameter (the trajectory as a String) bound in the .ssp; our master runs
    it with no parameter given and gives cosim_scenario's run."""
    from fdi.fmi.native_system import to_native
    from fdi.studies.cosim import scenario_system
    sc = Scenario.from_options(trajectory=Circle(0.3, 0.03), faults="3", fault_time=0.5, duration=0.8)
    fmus = native_replacements(sc, native_dir)  # the decoupled design has a native diagnoser of its own
    assert fmus["Diagnoser"].name.startswith("DiagnoserNative-")
    system = to_native(scenario_system(sc, "circle fault 3"), fmus["Diagnoser"])
    ssp = pack_ssp(tmp_path / "circle.ssp", native_dir, system=system)
    with CoSimulation(ssp) as cs:
        data = cs.run(record=["Diagnoser.fault3", "RobotPlant.X"]).data
    ref = cosim_scenario(sc, fmu_dir=native_dir, system="native")
    assert int(np.argmax(data["Diagnoser.fault3"])) - 1 == ref.latch_steps[2]
    assert np.array_equal(data["RobotPlant.X"][:-1], ref.x[:, 0])


def test_a_host_in_a_decimal_comma_locale_gets_the_same_run(native_dir, tmp_path):
    """A host that switched to de_DE (decimal comma): the FMUs still read the trajectory's JSON numbers as JSON
    (strtod follows the locale; the C code swaps the point for the locale's), so the run is the same to the bit."""
    if shutil.which("localedef") is None or not Path("/usr/share/i18n/locales/de_DE").exists():
        pytest.skip("needs localedef and the de_DE locale source to make a decimal-comma locale")
    loc = tmp_path / "locales"
    loc.mkdir()
    made = subprocess.run(["localedef", "-i", "de_DE", "-f", "UTF-8", str(loc / "de_DE.UTF-8")],
                          capture_output=True, text=True)
    if not (loc / "de_DE.UTF-8").exists():
        pytest.skip(f"localedef failed: {made.stderr[-300:]}")
    from fdi.fmi.native_system import to_native
    from fdi.studies.cosim import scenario_system
    sc = Scenario.from_options(trajectory=Circle(0.25, 0.025, heading=0.0), faults="1", fault_time=0.3, duration=0.5)
    fmus = native_replacements(sc, native_dir)
    ssp = pack_ssp(tmp_path / "circle.ssp", native_dir,
                   system=to_native(scenario_system(sc, "circle"), fmus["Diagnoser"]))
    exe = tmp_path / "host"
    res = subprocess.run([GCC, *CFLAGS, f"-I{FMI_HEADERS}", str(HERE / "native_system" / "host.c"), "-o", str(exe),
                          "-ldl"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    record = [("Supervisor", f"tau{i}") for i in (1, 2, 3)] + [("RobotPlant", "X"), ("Diagnoser", "r1")]
    cfg = _host_config(ssp, tmp_path / "x", tmp_path / "host.cfg", 500, record)
    runs = {}
    for name, env in (("C", {}), ("de", {"FDI_HOST_LOCALE": "de_DE.UTF-8", "LOCPATH": str(loc)})):
        run = subprocess.run([str(exe), str(cfg)], capture_output=True, text=True, env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        runs[name] = np.loadtxt(run.stdout.replace(",", ".").splitlines())
    assert np.array_equal(runs["de"], runs["C"])
    assert abs(runs["C"][1, 3] - 0.025 * 1e-3) < 1e-6 and runs["C"][-1, 4] > 0  # it moved along the circle

"""After the flag in the native FMUs: SupervisorNative's on_fault (fdi.accommodation's decide_action,
compensate_command, limp_command in C, fmu_src/native_system/fdi_accom.c) and DiagnoserNative's fault sizes
(fdi.severity.OnlineSeverity in the generated C library).  The FMUs are built once per module, FMI 2.0 and 3.0."""

import ctypes
import shutil
import subprocess

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from test_native_fmi3 import Unit  # one FMU instance of either version through FMPy

from fdi.accommodation import COMPENSABLE, ON_FAULT, compensate_command, decide_action, limp_command
from fdi.evaluation import Fault
from fdi.fmi.codegen import spec_from_scenario, write_library
from fdi.fmi.native import build_native_fmu
from fdi.fmi.native_system import SOURCE_DIR, build_component
from fdi.fmi.replay import diagnoser_inputs
from fdi.fmi.slave import SIZE_BOOLEANS, SIZE_REALS, ReferenceSampler, trajectory_parameter
from fdi.model import INPUT_NAMES, STATE_NAMES, RobotParams
from fdi.severity import OnlineSeverity
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.trajectory import FigureEight, TrackingController

H = 1e-3
GCC = shutil.which("gcc") or shutil.which("cc")
pytestmark = pytest.mark.skipif(GCC is None or shutil.which("cmake") is None, reason="needs a C compiler and cmake")
TRAJ = FigureEight(size=0.25, speed=0.03)


@pytest.fixture(scope="module")
def supervisors(tmp_path_factory):
    """SupervisorNative as FMI 2.0 and 3.0: {2: path, 3: path}."""
    return {fmi: build_component("Supervisor", tmp_path_factory.mktemp(f"sup{fmi}"), fmi=fmi) for fmi in (2, 3)}


@pytest.fixture(scope="module")
def record():
    """A measured state to prescribe: a figure eight, wheel 2 failing at 0.3 s (1 s)."""
    return simulate(Scenario(trajectory=TRAJ, faults=(Fault(2, 0.3, 0.5),), duration=1.0, stop=False)).y


# --------------------------------------------------------------------------- the kernels, C against Python

class Coef(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("a1", "a2", "a4", "b1", "b2")]


@pytest.fixture(scope="module")
def accom_lib(tmp_path_factory):
    """fdi_accom.c and fdi_model.c as a shared library (the FMU's flags: C99, no contraction)."""
    so = tmp_path_factory.mktemp("accom") / "libaccom.so"
    subprocess.run([GCC, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-ffp-contract=off", "-O2",
                    "-shared", "-fPIC", str(SOURCE_DIR / "fdi_accom.c"), str(SOURCE_DIR / "fdi_model.c"), "-o",
                    str(so), "-lm"], check=True)
    return ctypes.CDLL(str(so))


def test_the_c_kernels_are_the_python_ones(accom_lib):
    """decide_action, compensate_command and limp_command on random inputs: the same numbers (to 1e-12, measured
    bit for bit), the same decisions; FDI_COMPENSABLE is fdi.accommodation.COMPENSABLE."""
    assert f"#define FDI_COMPENSABLE {COMPENSABLE!r}" in (SOURCE_DIR / "fdi_sys.h").read_text()
    d3, d6, i3 = ctypes.c_double * 3, ctypes.c_double * 6, ctypes.c_int * 3
    rng = np.random.default_rng(5)
    ctl = TrackingController(RobotParams(), wn=4.0, zeta=1.0, tau_max=0.5)
    coef = Coef(*ctl.coef)  # a1, a2, a4, b1, b2 as fdi_coef
    worst = 0.0
    for n in range(400):
        flagged = rng.random(3) < 0.4
        rho = np.where(rng.random(3) < 0.15, np.nan, rng.uniform(-0.1, 1.1, 3))
        reason, wheel = ctypes.c_int(), ctypes.c_int()
        for code in range(len(ON_FAULT)):
            act = accom_lib.fdi_decide_action(code, i3(*flagged.tolist()), d3(*rho), ctypes.c_double(COMPENSABLE),
                                              ctypes.byref(reason), ctypes.byref(wheel))
            assert (act, reason.value, wheel.value) == tuple(decide_action(code, flagged, rho, COMPENSABLE))
        u = rng.uniform(-0.6, 0.6, 3)
        want = u.copy()
        compensate_command(flagged, rho, 0.5, want)
        got = d3(*u)
        accom_lib.fdi_compensate_command(i3(*flagged.tolist()), d3(*rho), ctypes.c_double(0.5), got)
        np.testing.assert_array_equal(np.isnan(want), np.isnan(list(got)))
        worst = max(worst, float(np.nanmax(np.abs(np.array(list(got)) - want), initial=0.0)))
        y = np.concatenate([rng.uniform(-0.3, 0.3, 2), rng.uniform(-4, 4, 1), rng.uniform(-0.05, 0.05, 3)])
        ref = rng.uniform(-0.3, 0.3, 6)
        dead = int(rng.integers(-1, 3))
        want = rng.uniform(-0.5, 0.5, 3)
        got = d3(*want)
        limp_command(ctl.coef, y, *ref, ctl.kp, ctl.kd, 0.5 if n % 2 else 5.0, dead, want)
        accom_lib.fdi_limp_command(ctypes.byref(coef), d6(*y), *[ctypes.c_double(v) for v in ref], d3(*ctl.kp),
                                   d3(*ctl.kd), ctypes.c_double(0.5 if n % 2 else 5.0), dead, got)
        worst = max(worst, float(np.max(np.abs(np.array(list(got)) - want))))
    assert worst <= 1e-12, worst


# --------------------------------------------------------------------------- SupervisorNative with on_fault

def _get(u, kind, *names):
    fn = {("Integer", 2): "getInteger", ("Integer", 3): "getInt32", ("Boolean", 2): "getBoolean",
          ("Boolean", 3): "getBoolean"}[kind, u.fmi]
    return list(getattr(u.fmu, fn)([u.vr[n] for n in names]))


def drive(path, y, on_fault, flags, rho, sized, k_flag, late=None, n=None):
    """Step SupervisorNative on the measured ``y`` with fault_detected and the ``flags`` (wheels, 1-based) rising at
    sample ``k_flag`` (``late``: (wheel, sample) flagged later), ``rho`` and ``sized`` held; per sample the
    commands, action, reason and stopped."""
    u = Unit(path)
    u.start(trajectory=trajectory_parameter(TRAJ), on_fault=on_fault)
    u.set(**{f"rho{i + 1}": float(rho[i]) for i in range(3)}, **{f"sized{i + 1}": bool(sized[i]) for i in range(3)})
    out = []
    for k in range(n or y.shape[0]):
        on = k >= k_flag
        u.set(**dict(zip(("X", "Y", "phi", "VX", "VY", "Vphi"), map(float, y[k]))), fault_detected=on,
              **{f"fault{w}": on and w in flags or (late is not None and w == late[0] and k >= late[1])
                 for w in (1, 2, 3)})
        u.step(k)
        out.append(u.real("tau1", "tau2", "tau3") + _get(u, "Integer", "action", "reason")
                   + _get(u, "Boolean", "stopped"))
    u.free()
    return np.array(out, dtype=float)


def reference(y, on_fault, flags, rho, sized, k_flag, delay=0.2, n=None):
    """fdi.accommodation's semantics on the same inputs: the tracking command from y_k, the switch at k_flag +
    stop_delay, then compensate_command or limp_command (the flagged wheel not sized counts as NaN)."""
    ctl = TrackingController(RobotParams(), wn=4.0, zeta=1.0, tau_max=0.5)
    ref = ReferenceSampler(TRAJ)
    flagged = np.array([w in flags for w in (1, 2, 3)])
    sizes = np.where(flagged & np.asarray(sized), np.asarray(rho, dtype=float), np.nan)
    action, reason, _ = decide_action(ON_FAULT.index(on_fault), flagged, sizes, COMPENSABLE)
    k_switch = k_flag + round(delay / H)
    out = []
    for k in range(n or y.shape[0]):
        pos, vel, acc = ref.at(k * H, H)
        if k == k_switch and action == 0:
            ctl.stop(y[k], "hold")
        u = ctl.command(y[k], pos, vel, acc)
        if k >= k_switch and action == 1:
            compensate_command(flagged, sizes, ctl.tau_max, u)
        elif k >= k_switch and action == 2:
            limp_command(ctl.coef, np.ascontiguousarray(y[k]), pos[0], pos[1], vel[0], vel[1], acc[0], acc[1],
                         ctl.kp, ctl.kd, ctl.tau_max, int(np.flatnonzero(flagged)[-1]), u)
        out.append(list(u) + ([action, reason] if k >= k_switch else [-1, 0]) + [float(k >= k_switch and action == 0)])
    return np.array(out, dtype=float), k_switch


@pytest.mark.parametrize("fmi", (2, 3))
@pytest.mark.parametrize("on_fault, flags, rho, sized, action, reason", [
    ("compensate", (2,), (0.0, 0.5, 0.0), (False, True, False), 1, 0),
    ("compensate", (1, 3), (0.3, 0.0, 0.45), (True, False, True), 1, 0),
    ("compensate", (2,), (0.0, 0.95, 0.0), (False, True, False), 0, 1),
    ("compensate", (2,), (0.0, 0.5, 0.0), (False, False, False), 0, 4),
    ("limp", (3,), (0.0, 0.0, 1.0), (False, False, True), 2, 0),
    ("limp", (1, 2), (0.5, 0.5, 0.0), (True, True, False), 0, 2),
    ("stop", (2,), (0.0, 0.5, 0.0), (False, True, False), 0, 0),
])
def test_the_switch_decides_and_commands_as_fdi_accommodation(supervisors, record, fmi, on_fault, flags, rho, sized,
                                                              action, reason):
    """The prescribed flags at 0.3 s: action -1 and the tracking command until the switch at 0.5 s, then the action
    and reason of decide_action; compensate's command is the controller's divided by 1 - rho within the limit,
    limp's has the dead wheel zero, a stop holds (the stop of on_fault = stop, bit for bit)."""
    got = drive(supervisors[fmi], record, on_fault, flags, rho, sized, 300, n=700)
    want, ks = reference(record, on_fault, flags, rho, sized, 300, n=700)
    assert want[ks, 3:5].tolist() == [action, reason]
    np.testing.assert_array_equal(got[:, 3:], want[:, 3:])
    assert np.max(np.abs(got[:, :3] - want[:, :3])) <= 1e-12
    if action == 2:
        assert np.all(got[ks:, flags[0] - 1] == 0.0) and np.all(np.abs(got[ks:, :3]) <= 0.5)
    if action == 1 and not np.any(np.abs(want[ks:, :3]) >= 0.5 - 1e-12):
        plain, _ = reference(record, "stop", (), rho, sized, 10 ** 6, n=700)
        w = flags[0] - 1
        np.testing.assert_allclose(got[ks:, w], plain[ks:, w] / (1.0 - rho[w]), rtol=1e-12)
    if on_fault == "stop":
        plain = drive(supervisors[fmi], record, "stop", flags, (0.0,) * 3, (False,) * 3, 300, n=700)
        np.testing.assert_array_equal(got[:, :3], plain[:, :3])


@pytest.mark.parametrize("fmi", (2, 3))
def test_a_wheel_flagged_after_the_switch_stops_the_robot(supervisors, record, fmi):
    got = drive(supervisors[fmi], record, "compensate", (2,), (0.0, 0.5, 0.0), (False, True, False), 300,
                late=(1, 600), n=700)
    assert got[599, 3:].tolist() == [1, 0, 0] and got[600, 3:].tolist() == [0, 3, 1]
    assert np.all(got[600:, 5] == 1)


def test_on_fault_refusals(supervisors, record):
    """A value that is not stop, compensate or limp; compensate and limp without a trajectory."""
    for value, text in [("halt", "on_fault = 'halt'; expected one of stop, compensate, limp"),
                        ("compensate", "on_fault = 'compensate' carries the robot on along its path after the flag: "
                         "it needs a trajectory"),
                        (" limp ", "on_fault = 'limp' carries the robot on along its path after the flag")]:
        u = Unit(supervisors[2])
        with pytest.raises(Exception):
            u.start(on_fault=value, **({"trajectory": trajectory_parameter(TRAJ)} if value == "halt" else {}))
        assert any(text in m for _, m in u.log), (value, u.log)


@pytest.mark.parametrize("fmi", (2, 3))
def test_supervisor_validates(supervisors, fmi):
    assert validate_fmu(str(supervisors[fmi])) == []


# --------------------------------------------------------------------------- DiagnoserNative's fault sizes

#: Runs to size: both schemes, single and concurrent faults, partial and complete; a fault early enough that the
#: noise level comes from the fit's remainder (fewer than MIN_PRE samples before the onset).
SIZE_RUNS = {
    "fixed-13-partial": Scenario(faults=parse_faults("1,3", 1.2, severity=0.5), duration=2.3, seed=3),
    "fixed-2-complete-early": Scenario(faults=parse_faults("2", 0.2, severity=1.0), duration=1.3, seed=1),
    "decoupled-2-partial": Scenario(faults=parse_faults("2", 1.2, severity=0.5), duration=2.3, seed=3,
                                    trajectory=TRAJ),
    "decoupled-12-complete": Scenario(faults=parse_faults("1,2", 1.5, severity=1.0), duration=2.6, seed=4,
                                      trajectory=TRAJ),
}
SIZE_NAMES = [n for n, _ in SIZE_REALS]
SIZED_NAMES = [n for n, _ in SIZE_BOOLEANS]


@pytest.fixture(scope="module")
def sized_runs():
    """Each run's record and, sample by sample, what OnlineSeverity beside an OnlineDiagnoser (MovingOnlineDiagnoser)
    fed the same samples gives: the changed wheels, and the outputs rho1..3, rho1..3_low, rho1..3_high, sized1..3
    (0, 0, 1, false without an estimate)."""
    out = {}
    for name, sc in SIZE_RUNS.items():
        res = simulate(sc)
        spec = spec_from_scenario(sc)
        diag = spec.diagnoser()
        online = OnlineSeverity(diag)
        changed, rows = [], []
        shown = np.array([0.0] * 6 + [1.0] * 3 + [0.0] * 3)
        for k in range(res.y.shape[0]):
            if k:
                diag.advance(res.y[k - 1], res.u_cmd[k - 1])
            diag.evaluate(res.y[k])
            ch = online.record(res.u_cmd[k - 1] if k else np.zeros(3))
            for w in ch:
                e = online.estimates[w]
                known = bool(np.isfinite([e.estimate, e.low, e.high]).all())
                shown[[w - 1, w + 2, w + 5, w + 8]] = (e.estimate, e.low, e.high, e.excited) if known else (0, 0, 1, 0)
            changed.append(ch)
            rows.append(shown.copy())
        assert sum(map(len, changed)) == 10 * len(sc.faults)
        out[name] = (sc, spec, res, changed, np.array(rows), dict(online.estimates))
    return out


DRIVER = r"""
#include <stddef.h>

#include "fdi_diag.h"
/* a record through the library: per sample and wheel (changed, estimate, low, high, excited, onset, window end) */
void run(long N, const double *y, const double *u, double *out)
{
    static fdi_diag_state s;
    static fdi_diag_sizer z;
    long k;
    int i;
    fdi_diag_init(&s, NULL);
    fdi_diag_size_init(&z);
    for (k = 0; k < N; ++k) {
        int ch;
        if (k) {
            fdi_diag_advance(&s, y + (k - 1) * FDI_DIAG_NY, u + (k - 1) * FDI_DIAG_NU);
        }
        fdi_diag_evaluate(&s, y + k * FDI_DIAG_NY, NULL, NULL);
        ch = fdi_diag_size_record(&z, &s, k ? u + (k - 1) * FDI_DIAG_NU : NULL);
        for (i = 0; i < FDI_DIAG_NS; ++i) {
            double *o = out + (k * FDI_DIAG_NS + i) * 7;
            o[0] = (ch >> i) & 1;
            o[1] = z.est[i].estimate;
            o[2] = z.est[i].low;
            o[3] = z.est[i].high;
            o[4] = z.est[i].excited;
            o[5] = (double)z.est[i].onset;
            o[6] = (double)z.est[i].window_end;
        }
    }
}
"""


@pytest.mark.parametrize("name", list(SIZE_RUNS))
def test_the_c_library_sizes_as_online_severity(sized_runs, name, tmp_path):
    """fdi_diag_size_record beside fdi_diag_evaluate: at every window end the wheel, estimate, interval, excited,
    onset and window of OnlineSeverity, to 1e-9 (measured 4e-15), nothing at any other sample."""
    sc, spec, res, changed, _, _ = sized_runs[name]
    write_library(spec, tmp_path)
    (tmp_path / "driver.c").write_text(DRIVER)
    so = tmp_path / "lib.so"
    subprocess.run([GCC, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-ffp-contract=off", "-O2", "-shared",
                    "-fPIC", str(tmp_path / "fdi_diag.c"), str(tmp_path / "driver.c"), "-o", str(so), "-lm"],
                   check=True)
    N = res.y.shape[0]
    y, u, out = np.ascontiguousarray(res.y), np.ascontiguousarray(res.u_cmd), np.zeros((N, 3, 7))
    P = ctypes.POINTER(ctypes.c_double)
    ctypes.CDLL(str(so)).run(ctypes.c_long(N), y.ctypes.data_as(P), u.ctypes.data_as(P), out.ctypes.data_as(P))
    diag = spec.diagnoser()
    online = OnlineSeverity(diag)
    for k in range(N):
        if k:
            diag.advance(y[k - 1], u[k - 1])
        diag.evaluate(y[k])
        ch = online.record(u[k - 1] if k else np.zeros(3))
        assert [i + 1 for i in range(3) if out[k, i, 0]] == ch, k
        for w in ch:
            e, o = online.estimates[w], out[k, w - 1]
            np.testing.assert_allclose(o[1:4], [e.estimate, e.low, e.high], rtol=0, atol=1e-9)
            assert bool(o[4]) == e.excited
            assert o[5] * sc.h == pytest.approx(e.onset, abs=1e-9) and o[6] * sc.h == pytest.approx(e.window[1],
                                                                                                   abs=1e-9)


@pytest.fixture(scope="module")
def diagnosers(sized_runs, tmp_path_factory):
    """DiagnoserNative of the first (fixed) run's design as FMI 2.0 and 3.0, and of the decoupled runs' as FMI 2.0."""
    d = tmp_path_factory.mktemp("diag")
    fixed, dec = sized_runs["fixed-13-partial"][1], sized_runs["decoupled-2-partial"][1]
    return {("fixed", 2): build_native_fmu(fixed, d / "fixed2.fmu"), ("fixed", 3): build_native_fmu(
        fixed, d / "fixed3.fmu", fmi=3), ("decoupled", 2): build_native_fmu(dec, d / "dec2.fmu")}


def replay_sizes(path, res, k_state=None):
    """The FMU stepped on the record (inputs y_k, u_{k-1}); per sample the 12 size outputs.  ``k_state``: the state
    saved there, the rest run, restored and run again (the second run returned)."""
    unit = Unit(path)
    unit.start()
    ins = diagnoser_inputs(res.y, res.u_cmd)
    boolean = unit.fmu.getBoolean
    rows, state = [], None
    k = 0
    while k < ins.shape[0]:
        if k == k_state and state is None:
            state = unit.fmu.getFMUState() if unit.fmi == 3 else unit.fmu.getFMUstate()
            blob = (unit.fmu.serializeFMUState if unit.fmi == 3 else unit.fmu.serializeFMUstate)(state)
        unit.set(**dict(zip(STATE_NAMES + INPUT_NAMES, map(float, ins[k]))))
        unit.step(k)
        rows.append(unit.real(*SIZE_NAMES) + [float(v) for v in boolean([unit.vr[n] for n in SIZED_NAMES])])
        k += 1
        if k == ins.shape[0] and state is not None and k_state is not None:
            first, rows, k, k_state = rows, rows[:k_state], k_state, None
            restored = (unit.fmu.deserializeFMUState if unit.fmi == 3 else unit.fmu.deSerializeFMUstate)(blob)
            (unit.fmu.setFMUState if unit.fmi == 3 else unit.fmu.setFMUstate)(restored)
    unit.free()
    return np.array(rows) if state is None else (np.array(first), np.array(rows))


@pytest.mark.parametrize("key, name", [(("fixed", 2), "fixed-13-partial"), (("fixed", 3), "fixed-13-partial"),
                                       (("decoupled", 2), "decoupled-2-partial"),
                                       (("decoupled", 2), "decoupled-12-complete")])
def test_the_fmu_outputs_the_sizes_of_online_severity(diagnosers, sized_runs, key, name):
    """rho_i, rho_i_low, rho_i_high, sized_i at every sample: OnlineSeverity's latest estimate (0, 0, 1, false before
    it), to 1e-9."""
    _, _, res, _, want, estimates = sized_runs[name]
    got = replay_sizes(diagnosers[key], res)
    assert np.max(np.abs(got - want)) <= 1e-9
    assert all(e.excited for e in estimates.values()) and got[-1, 9:].sum() == len(estimates)


def test_the_sizer_is_in_the_fmu_state(diagnosers, sized_runs):
    """Saved between two window ends of both wheels, serialised, restored: the rest of the run bit for bit."""
    _, _, res, changed, _, _ = sized_runs["fixed-13-partial"]
    k = [j for j, c in enumerate(changed) if c][12]   # after the first few estimates of both wheels
    for fmi in (2, 3):
        first, second = replay_sizes(diagnosers["fixed", fmi], res, k_state=k)
        np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("key", [("fixed", 2), ("fixed", 3), ("decoupled", 2)])
def test_diagnoser_validates(diagnosers, key):
    assert validate_fmu(str(diagnosers[key])) == []


def test_fmi3_builds_are_compliant(supervisors, diagnosers):
    """fmu-manipulation-toolbox's checker finds both FMI 3.0 FMUs compliant."""
    from test_fmi3_build import fmutool_check3  # the outside tool's helper (its cached venv)
    for path in (supervisors[3], diagnosers["fixed", 3]):
        fmutool_check3(path)

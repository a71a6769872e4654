"""The Python-free system against the pythonfmu one: macro steps per second and the master's overhead, one run each.

One scenario (default: the paper's faults 1+3 at 25 s, 35 s at 1 ms, Gauss-Seidel) co-simulated by fdi.fmi.master
with the five pythonfmu FMUs and with the five native ones (RobotPlantNative, FaultInjectionNative,
SensorNoiseNative, SupervisorNative, DiagnoserNative), in the same process one after the other.  Printed for both:

    macro steps per second                                              (goal: native >= 5 x pythonfmu)
    overhead = wall time of the stepping loop / sum of the FMUs' fmi2DoStep times    (goal <= 1.3)
    fmi2DoStep per FMU and per step

and that the two runs agree (flags at every step, states).  Then the overhead counting every FMU call (sets,
gets, steps) as time inside the FMUs: the compiled loop once more with functions that do nothing in place of the
FMUs' gives the loop's own time per step.  When the master can run the FMUs in its own process
as well as in its FMU host process (``CoSimulation(isolate=...)``), both are measured, and each with the compiled
stepping loop (fdi/fmi/steploop.c) and the master's Python loop (``run(loop=...)``).  With a C compiler, the
native system is also run by the C master of tests/native_system/host.c (no Python at all), for the cost of the
Python master itself.

    PYTHONPATH=. python benchmarks/bench_native_system.py [--fmus DIR] [--duration 35] [--moving]
"""

import argparse
import inspect
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np

from fdi.fmi.master import CoSimulation
from fdi.fmi.native_system import native_replacements, native_robot_system
from fdi.fmi.ssp import fault_parameter_set, pack_ssp
from fdi.simulation import Scenario, parse_faults
from fdi.studies.cosim import cosim_scenario, default_system, ensure_system_fmus
from fdi.trajectory import FigureEight

ROOT = Path(__file__).resolve().parents[1]


def _run(sc, fmus, replace=None, loop="auto", **kw):
    with CoSimulation(default_system(), fmus=fmus, replace=replace, **kw) as cs:
        return cosim_scenario(sc, cosim=cs, loop=loop)


def _show(label, res):
    c = res.cosim
    print(f"  {label:34s} {c.steps / c.wall_time:8.0f} macro steps/s  ({1e6 * c.wall_time / c.steps:6.1f} us per "
          f"step)   overhead {c.overhead:5.2f}")
    print("  " + " " * 34 + "   fmi2DoStep per step: " +
          ", ".join(f"{n} {1e6 * t / c.steps:.1f} us" for n, t in c.step_times.items()))


def _c_master(sc, fmus, n):
    """Steps per second of the C master (tests/native_system/host.c) on the packed native system, or None."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None or sc.trajectory is not None or len(sc.faults) == 0:
        return None
    sys.path.insert(0, str(ROOT / "tests"))
    from test_native_system import _host_config  # the C master's configuration, written by its test
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ps = fault_parameter_set("bench", sc.faults)
        ssp = pack_ssp(tmp / "bench.ssp", fmus, system=native_robot_system("bench", [("bench", ps)],
                                                                           stop_time=sc.duration))
        exe = tmp / "host"
        subprocess.run([gcc, "-O2", "-std=c99", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                        str(ROOT / "tests" / "native_system" / "host.c"), "-o", str(exe), "-ldl"], check=True)
        cfg = _host_config(ssp, tmp / "x", tmp / "host.cfg", n, [("Diagnoser", "fault1")])
        t0 = time.perf_counter()
        out = subprocess.run([str(exe), str(cfg)], capture_output=True, text=True, check=True, env={})
        wall = time.perf_counter() - t0
        assert len(out.stdout.splitlines()) == n + 1
    return n / wall


def _own_cost(sc, fmus, native):
    """The master's overhead as wall time over the time inside the FMUs' calls (every call: sets, gets and steps):
    the same compiled loop on the same plan, once with the FMUs and once with functions that do nothing in their
    place (``fdi.fmi.master_loop._STUB_FMI``), in the caller's process; inside = wall - wall with stubs."""
    import fdi.fmi.master_loop as M
    print("fdi.fmi.master (in the caller's process), compiled loop, every FMU call counted as inside the FMUs:")
    for label, replace in (("pythonfmu system", None), ("native system", native)):
        real = _run(sc, fmus, replace, loop="compiled", isolate=False).cosim
        M._STUB_FMI = True
        try:
            with CoSimulation(default_system(), fmus=fmus, replace=replace, isolate=False) as cs:
                own = cs.run(sc.duration, sc.h, record=[], loop="compiled")
        finally:
            M._STUB_FMI = False
        per, mine = real.wall_time / real.steps, own.wall_time / own.steps
        print(f"  {label:34s} {1e6 * per:8.2f} us per macro step, of which the loop's own {1e6 * mine:6.3f} us "
              f"(with stubs for the FMUs' functions): overhead = wall / inside the FMU calls = "
              f"{per / (per - mine):.3f} (goal <= 1.3)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fmus", default="fmus", help="FMU folder (both systems are built there if missing)")
    p.add_argument("--duration", type=float, default=35.0)
    p.add_argument("--moving", action="store_true", help="a figure-eight (size 0.5 m, 0.05 m/s) with the tracking "
                                                         "controller and the decoupled diagnoser")
    a = p.parse_args(argv)
    faults = parse_faults("1,3", min(25.0, a.duration - 1.0))
    sc = Scenario(faults=faults, duration=a.duration, trajectory=FigureEight(0.5, 0.05)) if a.moving else \
        Scenario(faults=faults, duration=a.duration)
    t0 = time.perf_counter()
    ensure_system_fmus(a.fmus)
    native = native_replacements(sc, a.fmus)
    print(f"FMUs ready in {a.fmus}/ ({time.perf_counter() - t0:.1f} s)")
    what = f"{sc.trajectory.describe()}, {sc.scheme} diagnoser, " if a.moving else ""
    print(f"scenario: {what}faults 1+3 at {faults[0].time:g} s, {a.duration:g} s at 1 ms, Gauss-Seidel")
    modes = [("", {})]
    if "isolate" in inspect.signature(CoSimulation).parameters:
        modes = [(" (FMU host process)", {"isolate": True}), (" (in the caller's process)", {"isolate": False})]
    loops = ["compiled", "python"] if "loop" in inspect.signature(CoSimulation.run).parameters else ["auto"]
    modes = [(f"{label}, {loop} loop", dict(kw, loop=loop)) for label, kw in modes for loop in loops]
    ratio = {}
    for label, kw in modes:
        py = _run(sc, a.fmus, **kw)
        c = _run(sc, a.fmus, native, **kw)
        print(f"fdi.fmi.master{label}:")
        _show("pythonfmu system", py)
        _show("native system", c)
        same = bool((c.flags == py.flags).all()) and c.latch_steps == py.latch_steps
        scale = np.maximum(np.abs(py.x).max(axis=0), 1e-300)
        r = float((np.abs(c.x - py.x) / scale).max())
        speed = (c.cosim.steps / c.cosim.wall_time) / (py.cosim.steps / py.cosim.wall_time)
        ratio[label] = speed
        print(f"  native / pythonfmu: {speed:.1f} x the macro steps per second (goal >= 5); same flags at every "
              f"step: {same}; states {'bit for bit' if r == 0 else f'to {r:.1e} relative'}; overhead "
              f"{c.cosim.overhead:.2f} and {py.cosim.overhead:.2f} (goal <= 1.3)")
    if "loop" in inspect.signature(CoSimulation.run).parameters:
        _own_cost(sc, a.fmus, native)
    n = int(round(a.duration / 1e-3))
    rate = _c_master(sc, a.fmus, n)
    if rate is not None:
        print(f"C master (tests/native_system/host.c, no Python), native system: {rate:.0f} macro steps/s "
              f"({1e6 / rate:.1f} us per step, process start and initialisation included)")


if __name__ == "__main__":
    main()

"""Benchmark: per-step cost of the native diagnoser against the pythonfmu one.

Measured in one run on the same recorded inputs (a closed-loop scenario with a
fault, from ``fdi.simulate``):

* the native FMU ``DiagnoserNative`` through FMPy (set 9 inputs, ``doStep``, get
  3 residuals and 4 flags: :func:`fdi.fmi.replay.replay_fmu`);
* the pythonfmu ``Diagnoser`` FMU through FMPy, with the very same loop (skipped,
  with a message, if ``fdi.fmi.build`` is not available);
* the bare generated C step function (``fdi_diag_step``), in a small C timing
  harness compiled here with ``-O2`` (``benchmarks/bench_step.c``), alone and with the fault sizes
  (``fdi_diag_size_record`` after every step): the average per step, the ratio to the bare step and the
  slowest single step (one with an estimate at a window end).

The FMUs are stepped alternately, best of ``--repeat`` passes each, so machine
load hits both alike.  Targets: native FMU at least 5x cheaper per step through
FMPy than the pythonfmu one; bare step under 1 microsecond.

    python benchmarks/bench_native.py [--duration 5] [--repeat 3] [--scheme fixed|decoupled]

``--scheme decoupled`` benchmarks the body-frame bank instead (both FMUs with ``decoupled = true``), on a
recorded figure-eight run (size 0.5 m, peak speed 0.05 m/s, tracking controller).
"""

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from fdi.fmi.codegen import spec_from_options, write_library
from fdi.fmi.native import build_native_fmu
from fdi.fmi.replay import replay_fmu
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.trajectory import FigureEight

HERE = Path(__file__).resolve().parent


def pythonfmu_diagnoser(out):
    """Build the pythonfmu Diagnoser with fdi.fmi.build, or None when that module is not there."""
    try:
        from fdi.fmi.build import build_fmus
    except ImportError:
        return None
    return build_fmus(out, ["Diagnoser"])["Diagnoser"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="recorded scenario length [s] (5)")
    ap.add_argument("--repeat", type=int, default=3, help="passes per FMU, best taken (3)")
    ap.add_argument("--c-repeat", type=int, default=20, help="passes of the bare C loop, best taken (20)")
    ap.add_argument("--scheme", choices=("fixed", "decoupled"), default="fixed",
                    help="fixed (the paper's bank, default) or decoupled (body frame, on a figure-eight run)")
    a = ap.parse_args(argv)
    faults = parse_faults("2", a.duration / 2)
    moving = a.scheme == "decoupled"
    sc = Scenario.from_options(faults="2", fault_time=a.duration / 2, duration=a.duration,
                               trajectory=FigureEight(0.5, 0.05)) if moving else \
        Scenario(faults=faults, duration=a.duration)
    res = simulate(sc)
    y, u, n = res.y, res.u_cmd, sc.steps
    spec = spec_from_options(h=sc.h, window=sc.window, threshold=sc.threshold, scheme=a.scheme)
    start = {f"{s}0": float(v) for s, v in zip(("X", "Y", "phi", "VX", "VY", "Vphi"), sc.initial_state())}
    start_py = dict(start, decoupled=moving)
    with tempfile.TemporaryDirectory(prefix="fdi-bench-native-") as tmp:
        tmp = Path(tmp)
        fmus = {"native FMU (C)": build_native_fmu(spec, tmp / "native")}
        py = pythonfmu_diagnoser(tmp / "py")
        if py is not None:
            fmus["pythonfmu FMU"] = py
        best = {k: float("inf") for k in fmus}
        outs = {}
        for _ in range(a.repeat):
            for name, fmu in fmus.items():
                o = replay_fmu(fmu, y, u, sc.h, start_values=start_py if name == "pythonfmu FMU" else start)
                best[name] = min(best[name], o["seconds"] / n)
                outs[name] = o
        # bare C step function
        write_library(spec, tmp / "lib")
        cc = shutil.which("gcc") or shutil.which("cc")
        exe = tmp / "bench_step"
        subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", f"-I{tmp / 'lib'}", str(HERE / "bench_step.c"),
                        str(tmp / "lib" / "fdi_diag.c"), "-o", str(exe), "-lm"], check=True)
        csv = tmp / "inputs.csv"
        np.savetxt(csv, np.column_stack([y, u]), delimiter=",", fmt="%.17g")
        rows, ns, _, ns_sized, slowest, estimates = subprocess.run(
            [str(exe), str(csv), str(a.c_repeat)], capture_output=True, text=True, check=True).stdout.split()
        assert int(rows) == n
    ns = float(ns)
    what = f"{sc.trajectory.describe()}, decoupled scheme, " if moving else ""
    print(f"recorded scenario: {what}{sc.duration:g} s at h = {sc.h * 1e3:g} ms = {n} steps, fault 2 at "
          f"{sc.duration / 2:g} s")
    for name, t in best.items():
        print(f"{name:18s}: {t * 1e6:8.2f} us/step through FMPy (set inputs, doStep, get outputs; best of "
              f"{a.repeat})")
    print(f"{'bare C step':18s}: {ns / 1e3:8.4f} us/step (fdi_diag_step, gcc -O2, best of {a.c_repeat})")
    ns_sized = float(ns_sized)
    print(f"{'with fault sizes':18s}: {ns_sized / 1e3:8.4f} us/step (+ fdi_diag_size_record, best of {a.c_repeat}; "
          f"{ns_sized / ns:.2f}x the bare step); {estimates} estimates, the slowest step {float(slowest) / 1e3:.0f} "
          "us (one with an estimate)")
    nat = best["native FMU (C)"]
    if "pythonfmu FMU" in best:
        ratio = best["pythonfmu FMU"] / nat
        a_, b_ = outs["native FMU (C)"], outs["pythonfmu FMU"]
        rel = np.max(np.abs(a_["rnorm"] - b_["rnorm"]) / np.maximum(np.abs(b_["rnorm"]), 1e-300))
        same = bool((a_["flags"] == b_["flags"]).all())
        print(f"pythonfmu / native through FMPy: {ratio:.1f}x  (target >= 5x: {'met' if ratio >= 5 else 'NOT met'})")
        print(f"agreement: residuals max relative difference {rel:.2e}, flags identical at every step: {same}")
    else:
        print("pythonfmu Diagnoser not benchmarked: fdi.fmi.build (the pythonfmu FMU builder) is not available")
    print(f"native FMU / bare C step: {nat * 1e9 / ns:.0f}x (what is left is FMPy's call overhead); bare step "
          f"target < 1 us: {'met' if ns < 1e3 else 'NOT met'}")


if __name__ == "__main__":
    main()

"""Benchmark: calibration from 60 s of fault-free data at 1 ms, against one ``fdi simulate`` of 60 s.

Times, in the same invocation, each the best of ``--repeat`` runs timed in turns:

* ``simulate``: one 60 s fault-free run of the compiled engine with full traces (what ``fdi simulate`` runs);
* ``identify``: :func:`fdi.identification.identify` on the 60 s record (60,000 samples: least squares, two
  instrumental-variable refinements, Newey-West intervals);
* ``calibrate``: :func:`fdi.studies.calibrate.calibrate_record` without a false-alarm target or delays:
  identification, the fault-free check, the held-out fit (a second identification on the first 70 % and the
  simulated velocities of the rest), the equivalent parameters and the design (goal: under a second);
* ``threshold``: the threshold for 0.1 false alarms per hour from ``--far-hours`` of simulated fault-free
  operation (reported apart: it runs the engine for that many hours).

The record is the nominal robot driven by the multisine excitation with the paper's noise (made once, not timed).
Compilation is excluded (one warm-up run first; Numba caches to disk).

    python benchmarks/bench_calibrate.py [--repeat 5] [--far-hours 1]
"""

import argparse
import time

import numpy as np

from fdi.evaluation import SensorNoise
from fdi.identification import design_excitation, identify
from fdi.model import RobotParams
from fdi.plants import NominalPlant
from fdi.simulation import Scenario, simulate
from fdi.studies.calibrate import calibrate_record, far_threshold

H = 1e-3


def record(duration=60.0):
    u = design_excitation("multisine", duration, H, 0.5, seed=0)
    plant = NominalPlant()
    s = np.array([0.0, 0.0, 0.0, 0.02, 0.0, 0.0])
    x = np.zeros((u.shape[0], 6))
    for k in range(u.shape[0]):
        x[k] = s
        s = plant.step(s, u[k], H)
    return x + SensorNoise(1e-6, 0, 6).block(u.shape[0]), u


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--far-hours", type=float, default=1.0)
    a = ap.parse_args(argv)
    y, u = record()
    sc = Scenario(duration=60.0)
    simulate(sc)                                        # warm: kernel, design
    calibrate_record(y, u, H, delays=False)             # warm: the fit's compiled simulator
    fns = {"simulate": lambda: simulate(sc), "identify": lambda: identify(y, u, H),
           "calibrate": lambda: calibrate_record(y, u, H, delays=False)}
    best = {k: float("inf") for k in fns}
    for _ in range(a.repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    t0 = time.perf_counter()
    fr = far_threshold(RobotParams(), target=0.1, hours=a.far_hours)
    t_far = time.perf_counter() - t0
    print(f"record: {y.shape[0]} samples ({y.shape[0] * H:g} s at {H:g} s)")
    print(f"simulate (60 s, full traces):  {1e3 * best['simulate']:8.1f} ms")
    for k in ("identify", "calibrate"):
        print(f"{k:30s} {1e3 * best[k]:8.1f} ms  = {best[k] / best['simulate']:5.1f} x simulate")
    goal = "met" if best["calibrate"] < 1.0 else "NOT met"
    print(f"goal (calibration under a second): {goal}")
    print(f"threshold for 0.1/h from {a.far_hours:g} h simulated: {t_far:.1f} s "
          f"(threshold {fr['threshold']:.3g}, {fr['blocks']} blocks)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

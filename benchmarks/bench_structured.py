"""Benchmark: cost per step of the structured bank (sensor isolation) against the wheel bank alone.

The same 30 s figure eight (decoupled scheme, tracking controller, a VX bias from 20 s), timed in the same
invocation, alternately, so that a busy machine slows both alike:

* the compiled engine without traces (``run_kernel(record=False)``, as campaigns run it): the wheel bank's three
  generators against the structured bank's ten (goal: at most 2x);
* the online objects the FMUs wrap (``engine="reference"``, one Python step at a time): the same two banks.

Compilation and the designs are excluded (one warm-up run of each first).  Each time is the best of ``--repeat``.

    python benchmarks/bench_structured.py [--repeat 7]
"""

import argparse
import time

from fdi.simulation import Scenario, run_kernel, simulate
from fdi.trajectory import FigureEight


def alternate(fns, repeat):
    """Best time of each function, timed in turns (a, b, a, b, ...)."""
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--reference-seconds", type=float, default=3.0, help="length of the reference-engine runs [s]")
    a = ap.parse_args(argv)
    wheel = Scenario(trajectory=FigureEight(0.3, 0.04), duration=30.0, sensor_faults="VX:bias:20:0.005")
    structured = wheel.with_(sensor_isolation=True)
    for sc in (wheel, structured):
        run_kernel(sc, record=False)
    n = wheel.steps
    tw, ts = alternate([lambda: run_kernel(wheel, record=False), lambda: run_kernel(structured, record=False)],
                       a.repeat)
    print(f"compiled engine, {n} steps: wheel bank {tw / n * 1e6:.2f} us/step, structured bank "
          f"{ts / n * 1e6:.2f} us/step: ratio {ts / tw:.2f} (goal <= 2)")
    short = dict(duration=a.reference_seconds, sensor_faults="VX:bias:1:0.005")
    rw, rs = wheel.with_(**short), structured.with_(**short)
    for sc in (rw, rs):
        simulate(sc.with_(duration=0.01, sensor_faults=()), engine="reference")
    m = rw.steps
    pw, ps = alternate([lambda: simulate(rw, engine="reference"), lambda: simulate(rs, engine="reference")],
                       max(1, a.repeat // 3))
    print(f"online objects (what the FMUs step), {m} steps: wheel bank {pw / m * 1e6:.1f} us/step, structured bank "
          f"{ps / m * 1e6:.1f} us/step: ratio {ps / pw:.2f}")


if __name__ == "__main__":
    main()

"""Benchmark: what sizing the fault and carrying on cost, against today's run, in one invocation.

The same 30 s figure eight (body-frame bank, tracking controller, a 50 % fault of wheel 2 at 10 s), timed
alternately so that a busy machine slows all alike:

* the compiled engine without traces (``run_kernel(record=False)``, as campaigns run it) with ``on_fault="stop"``
  (today's supervisor, which the flag stops) and ``on_fault="compensate"`` (the residual and command history kept
  at every sample, the fault sized online at the switch, the path driven to its end): cost per step;
* :func:`fdi.severity.estimate_severity` on the recorded run (what ``fdi simulate`` and ``fdi diagnose`` add after
  the run) against the compiled run that recorded it.

Compilation and designs are excluded (one warm-up run of each first).  Each time is the best of ``--repeat``.

    python benchmarks/bench_severity.py [--repeat 7]
"""

import argparse

from bench_structured import alternate  # benchmarks/: timed in turns, best of each

from fdi.simulation import Scenario, parse_faults, run_kernel, severity_of, simulate
from fdi.trajectory import FigureEight


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args(argv)
    base = Scenario(faults=parse_faults("2", 10.0, severity=0.5), duration=30.0, trajectory=FigureEight(0.3, 0.03),
                    scheme="decoupled")
    comp = base.with_(on_fault="compensate")
    res = simulate(base)
    for sc in (base, comp):
        run_kernel(sc, record=False)
    stop_t, comp_t, rec_t, sev_t = alternate([
        lambda: run_kernel(base, record=False), lambda: run_kernel(comp, record=False),
        lambda: run_kernel(base, record=True),
        lambda: severity_of(base, res.y, res.u_cmd, res.latch_steps)], a.repeat)
    n = base.steps
    print(f"compiled engine, {n} steps: on_fault=stop {stop_t / n * 1e9:.0f} ns/step, compensate "
          f"{comp_t / n * 1e9:.0f} ns/step ({comp_t / stop_t:.2f}x)")
    print(f"severity estimate after the run: {sev_t * 1e3:.1f} ms ({sev_t / n * 1e9:.0f} ns per recorded step), "
          f"{sev_t / rec_t:.2f}x the recorded run itself ({rec_t * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()

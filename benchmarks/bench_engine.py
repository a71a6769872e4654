"""Benchmark: one 35 s scenario (35,000 steps at 1 ms) of the simulation engine, standing still and moving.

Times, in the same invocation:

* the compiled engine (``engine="fast"``) and the plain-Python reference loop
  (``engine="reference"``, the same step semantics through the online objects)
  on the paper's scenario (fixed scheme, constant torques), and their ratio;
* the compiled engine's cost per step on a 35 s figure eight (decoupled scheme,
  tracking controller, hold stop) against the paper's scenario, and their ratio
  (goal: at most 2x), for a whole run with full traces (``simulate``) and
  without traces as campaigns run it (``run_kernel(record=False)``), and how
  much of the moving run is the reference sampled up front
  (:func:`fdi.trajectory.sample_reference`).

Compilation is excluded (one warm-up run first; Numba caches it on disk anyway).
Each time is the best of ``--repeat`` runs, and the two scenarios are timed
alternately so that a busy machine slows both alike.

    python benchmarks/bench_engine.py [--repeat 7]
"""

import argparse
import time

from fdi.simulation import Scenario, parse_faults, run_kernel, simulate
from fdi.trajectory import FigureEight, sample_reference


def best_of(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def alternate(fns, repeat):
    """Best time of each function, timed in turns (a, b, a, b, ...)."""
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            best[i] = min(best[i], best_of(fn, 1))
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--reference-repeat", type=int, default=1)
    a = ap.parse_args(argv)
    paper = Scenario(faults=parse_faults("1", 25.0), duration=35.0)
    eight = Scenario(trajectory=FigureEight(0.5, 0.05), faults=parse_faults("1", 25.0), duration=35.0)
    for sc in (paper, eight):                               # compile / load the cached kernel, design the banks
        simulate(sc.with_(duration=0.01, faults=()))
        run_kernel(sc, record=False)
    n = paper.steps

    t_fast = best_of(lambda: simulate(paper), a.repeat)
    t_ref = best_of(lambda: simulate(paper, engine="reference"), a.reference_repeat)
    print(f"scenario: {paper.duration:.0f} s at h = {paper.h * 1e3:.0f} ms = {n} steps, fault 1 at 25 s")
    print(f"fast engine     : {t_fast:8.4f} s  {n / t_fast:12,.0f} steps/s  (best of {a.repeat})")
    print(f"reference loop  : {t_ref:8.4f} s  {n / t_ref:12,.0f} steps/s  (best of {a.reference_repeat})")
    print(f"speed-up fast / reference: {t_ref / t_fast:.1f}x  (target: 35 s scenario in <= 0.25 s: "
          f"{'met' if t_fast <= 0.25 else 'NOT met'})")

    print(f"\nmoving robot: {eight.trajectory.describe()}, {eight.scheme} scheme, tracking, {eight.stop_mode} stop, "
          f"{eight.duration:.0f} s")
    rows = [("simulate (full traces)", lambda sc: simulate(sc)),
            ("run_kernel (campaign)", lambda sc: run_kernel(sc, record=False))]
    ratios = []
    for name, fn in rows:
        tp, te = alternate([lambda: fn(paper), lambda: fn(eight)], a.repeat)
        ratios.append(te / tp)
        print(f"{name:24s}: paper {1e9 * tp / n:6.0f} ns/step, figure eight {1e9 * te / n:6.0f} ns/step: "
              f"{te / tp:.2f}x")
    t_sample = best_of(lambda: sample_reference(eight.trajectory, eight.steps, eight.h), a.repeat)
    print(f"{'of which the reference':24s}: {1e9 * t_sample / n:6.0f} ns/step (sampled up front)")
    worst = max(ratios)
    print(f"moving / standing still: {worst:.2f}x at most (goal <= 2x: {'met' if worst <= 2.0 else 'NOT met'})")


if __name__ == "__main__":
    main()

"""Benchmark: one 35 s scenario (35,000 steps at 1 ms) of the simulation engine.

Times the compiled engine (``engine="fast"``) and the plain-Python reference loop
(``engine="reference"``, the same step semantics through the online objects) in the
same invocation, and prints steps per second and their ratio.  Compilation is
excluded (one warm-up run first; Numba caches it on disk anyway).

    python benchmarks/bench_engine.py [--repeat 5]
"""

import argparse
import time

from fdi.simulation import Scenario, parse_faults, simulate


def best_of(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--reference-repeat", type=int, default=1)
    a = ap.parse_args(argv)
    sc = Scenario(faults=parse_faults("1", 25.0), duration=35.0)
    simulate(Scenario(duration=0.01))                       # compile / load the cached kernel
    t_fast = best_of(lambda: simulate(sc), a.repeat)
    t_ref = best_of(lambda: simulate(sc, engine="reference"), a.reference_repeat)
    n = sc.steps
    print(f"scenario: {sc.duration:.0f} s at h = {sc.h * 1e3:.0f} ms = {n} steps, fault 1 at 25 s")
    print(f"fast engine     : {t_fast:8.4f} s  {n / t_fast:12,.0f} steps/s  (best of {a.repeat})")
    print(f"reference loop  : {t_ref:8.4f} s  {n / t_ref:12,.0f} steps/s  (best of {a.reference_repeat})")
    print(f"speed-up fast / reference: {t_ref / t_fast:.1f}x  (target: 35 s scenario in <= 0.25 s: "
          f"{'met' if t_fast <= 0.25 else 'NOT met'})")


if __name__ == "__main__":
    main()

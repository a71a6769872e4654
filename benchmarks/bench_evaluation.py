"""Benchmark: the compiled engine's cost per step with the window-limited GLR rule against the moving average.

Times, in the same invocation, a 35 s run (35,000 steps at 1 ms) of the compiled engine without traces (as
campaigns run it, ``run_kernel(record=False)``) and with them (``simulate``), fault-free so that neither rule stops
the robot (the same steps for both), on the paper's scenario (fixed scheme) and on a figure eight (decoupled
scheme, tracking controller), with ``evaluation="ma"`` (window 0.1 s) and ``evaluation="glr"`` (``--glr-window``
seconds of onsets, 0.1 s by default); prints the cost per step of each and the ratio glr / ma.

Compilation and the GLR's weights are outside the times (a warm-up run first); each time is the best of
``--repeat`` runs, the two rules timed alternately so that a busy machine slows both alike.

    python benchmarks/bench_evaluation.py [--repeat 7] [--glr-window 0.1]
"""

import argparse

from bench_structured import alternate  # the benchmarks' folder is on the path of a script run from it

from fdi.simulation import Scenario, run_kernel, simulate
from fdi.trajectory import FigureEight


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--glr-window", type=float, default=0.1)
    a = ap.parse_args(argv)
    cases = {"paper point (fixed)": Scenario(duration=35.0),
             "figure eight (decoupled)": Scenario(trajectory=FigureEight(0.5, 0.05), duration=35.0)}
    print(f"compiled engine, 35,000 steps, fault-free; GLR over {a.glr_window:g} s of onsets; best of {a.repeat}")
    print(f"{'scenario':26s} {'run':10s} {'ma us/step':>11s} {'glr us/step':>12s} {'glr / ma':>9s}")
    for name, ma in cases.items():
        glr = ma.with_(evaluation="glr", glr_window=a.glr_window)
        for sc in (ma, glr):                       # compile / load the cached kernel, design the banks
            run_kernel(sc.with_(duration=0.2), record=False)
        n = ma.steps
        for label, fn in (("no traces", lambda sc: run_kernel(sc, record=False)), ("traces", simulate)):
            t_ma, t_glr = alternate([lambda: fn(ma), lambda: fn(glr)], a.repeat)
            print(f"{name:26s} {label:10s} {1e6 * t_ma / n:11.3f} {1e6 * t_glr / n:12.3f} {t_glr / t_ma:8.2f}x")


if __name__ == "__main__":
    main()

"""Campaign throughput: runs per minute of the campaign path against ``simulate`` in a loop, and 1 vs 2 workers.

Everything is measured in this one invocation, on the same runs (35 s at 1 ms, the paper's point, every
fault set, complete failures at 25 s, the robot stopped after isolation), so the ratios are meaningful on a
loaded machine too.  Run from the repository root::

    python benchmarks/bench_campaign.py            # 1,000 runs per campaign (target: <= 60 s on 2 cores)
    python benchmarks/bench_campaign.py --runs 210 # quicker

Prints runs per minute of

* the single-run engine looped: :func:`fdi.simulation.simulate` (full traces, as ``fdi simulate`` uses it)
  called in a Python loop, one process;
* the campaign path (:func:`fdi.studies.campaign.run_campaign`, rows streamed to disk) on 1 and on 2 local
  worker processes, and its summary (statistics and plots) apart;

with the ratio campaign / looped engine and the 2-worker speed-up (target >= 1.7x on 2 cores), next to the
machine's own limit: how much faster two independent processes run the bare kernel than one (on this VM
each of two busy vCPUs runs the kernel about 20 % slower than one alone, so about 1.65x is the most any
2-process scheme can reach here).
"""

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fdi.simulation import run_kernel, simulate
from fdi.studies.campaign import parse_campaign, run_campaign, scenario_from_params
from fdi.studies.campaign_stats import write_summary

SETS = ["none", "1", "2", "3", "1,2", "1,3", "2,3"]


def campaign_text(runs):
    seeds = max(1, -(-runs // len(SETS)))
    return (f"name = 'bench'\nseeds = {seeds}\n[base]\nduration = 35.0\nfault_time = 25.0\n"
            f"[grid]\nfaults = {SETS!r}\n")


def _cpu():
    """CPU seconds of this process and its reaped children (the pool's workers, once shut down)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def _kernel_loop(params, count):
    """Wall seconds of ``count`` bare kernel runs in this process (after one to load it)."""
    sc = scenario_from_params(params)
    run_kernel(sc, record=False)
    t0 = time.perf_counter()
    for s in range(count):
        run_kernel(sc.with_(seed=s), record=False)
    return time.perf_counter() - t0


def _ceiling(params, count=150):
    """How much faster 2 independent processes run the bare kernel than 1 (the machine's own limit)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
        one = pool.submit(_kernel_loop, params, count).result()
        two = max(f.result() for f in [pool.submit(_kernel_loop, params, count) for _ in range(2)])
    return 2 * one / two


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per campaign (default 1000)")
    ap.add_argument("--loop-runs", type=int, default=70, help="runs of the simulate() loop (default 70)")
    ap.add_argument("--repeat", type=int, default=1, help="alternate 1 and 2 workers this often, keep the best")
    a = ap.parse_args(argv)
    campaign = parse_campaign(campaign_text(a.runs))
    n = len(campaign)
    run_kernel(scenario_from_params(campaign.runs[0].params), record=False)  # compile / load the kernel

    t0 = time.perf_counter()
    for r in campaign.runs[:a.loop_runs]:
        simulate(scenario_from_params(r.params))
    loop = a.loop_runs / (time.perf_counter() - t0) * 60

    rates, res = {1: 0.0, 2: 0.0}, {}
    for rep in range(a.repeat):  # 1 and 2 workers alternate; the best of each counts
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as d:
                t0, c0 = time.perf_counter(), _cpu()
                res[workers] = run_campaign(campaign, d, workers=workers, progress=False, summarize=False)
                dt, cpu = time.perf_counter() - t0, _cpu() - c0
                rates[workers] = max(rates[workers], n / dt * 60)
                print(f"campaign, {workers} worker{'s' if workers > 1 else ' '}: {n} runs in {dt:6.1f} s  "
                      f"= {n / dt * 60:8.0f} runs/min  (CPU {cpu:5.1f} s: {cpu / dt:.2f} cores busy; "
                      f"{1e3 * cpu / n:.1f} ms CPU per run)")
                if workers == 2 and rep == 0:
                    t0 = time.perf_counter()
                    write_summary(campaign, res[2]["rows"], d)
                    print(f"summary (statistics and plots) of {n} runs: {time.perf_counter() - t0:.1f} s")
    strip = lambda rows: [{k: v for k, v in r.items() if k != "elapsed"} for r in rows]
    same = strip(res[1]["rows"]) == strip(res[2]["rows"])
    print(f"simulate() looped, 1 process: {a.loop_runs} runs          = {loop:8.0f} runs/min")
    if a.repeat > 1:
        print(f"best of {a.repeat}: 1 worker {rates[1]:.0f} runs/min, 2 workers {rates[2]:.0f} runs/min")
    print(f"ratio campaign (2 workers) / simulate() loop: {rates[2] / loop:.1f}x; "
          f"(1 worker) / loop: {rates[1] / loop:.1f}x")
    print(f"speed-up 2 workers / 1 worker: {rates[2] / rates[1]:.2f}x (target >= 1.7x); "
          f"identical rows: {'yes' if same else 'NO'}")
    ceiling = _ceiling(campaign.runs[0].params)
    print(f"machine limit: 2 independent processes run the bare kernel {ceiling:.2f}x as fast as 1 "
          f"(the campaign reaches {rates[2] / rates[1] / ceiling:.0%} of it)")
    print(f"1,000 runs of 35 s on 2 workers would take {1000 / rates[2] * 60:.1f} s (target <= 60 s)")
    load = os.getloadavg()[0]
    if load > 2.5:
        print(f"note: load average {load:.1f} on {os.cpu_count()} cores: other processes shared the CPU, so the "
              "wall-clock ratios understate the speed-up (see 'cores busy')")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

"""``fdi demo``: the main job.  Build the FMUs, pack the SSP archive, co-simulate the paper's seven
scenarios with :mod:`fdi.fmi.master`, compare each with ``fdi simulate``, and write one report folder::

    out/paper/
        report.md, report.html      the table, the comparison, the timings, the plots
        results.json                every summary and comparison
        fdi-robot.ssp               the self-contained system that was run
        <scenario>/                 summary.json, run.csv, residuals.png (as ``fdi simulate`` writes them)
"""

import html
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..fmi.master import CosimError, CoSimulation
from ..fmi.native_system import NATIVE_SSP, native_replacements, native_robot_system
from ..fmi.ssp import DIAGNOSER_FMUS, pack_ssp, robot_system, scenario_file_name
from ..simulation import paper_scenarios, simulate
from .campaign import interrupt_guard, stop_pool, worker_init
from .cosim import cosim_scenario, ensure_system_fmus, native_diagnoser, write_cosim_run
from .report import scenario_table, verdict, write_json, write_text

__all__ = ["run_demo", "compare_runs"]


def compare_runs(cosim_res, sim_res):
    """How a co-simulated scenario compares with the simulation engine's run of the same scenario.

    Returns
    -------
    dict
        ``same_flags`` (the same flags latched), ``latch_diff_steps`` (per flag,
        co-simulation minus simulation, in samples; None if either never latched),
        ``max_abs_rnorm_diff`` and ``max_abs_x_diff`` (over the whole run).
    """
    a, b = cosim_res, sim_res
    la, lb = a.latch_steps, b.latch_steps
    diff = [None if x is None or y is None else int(x - y) for x, y in zip(la, lb)]
    return {"same_flags": [x is not None for x in la] == [y is not None for y in lb],
            "latch_diff_steps": diff,
            "max_abs_rnorm_diff": float(np.max(np.abs(a.rnorm - b.rnorm))),
            "max_abs_x_diff": float(np.max(np.abs(a.x - b.x)))}


def _md_to_html_table(md):
    lines = [ln.strip().strip("|").split("|") for ln in md.strip().splitlines()]
    head, body = lines[0], lines[2:]
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(c.strip())}</th>" for c in head) + "</tr>"]
    for r in body:
        out.append("<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>")
    return "\n".join(out + ["</table>"])


def _run_chunk(ssp, tasks, order):
    """Co-simulate scenarios from the packed system (FMUs extracted once), run ``fdi simulate`` on
    each, write each scenario's folder; returns ``[(name, summary, comparison, timing)]``."""
    out = []
    with CoSimulation(ssp) as cs:
        for name, sc, folder in tasks:
            res = cosim_scenario(sc, cosim=cs, order=order)
            cmp = compare_runs(res, simulate(sc))
            write_cosim_run(res, folder, title=f"{name} (co-simulation)", extra={"compare_simulate": cmp})
            c = res.cosim
            out.append((name, res.summary, cmp, {"wall_time": c.wall_time, "steps_per_s": c.steps / c.wall_time,
                                                 "overhead": c.overhead}))
    return out


def run_demo(out="out/paper", fmu_dir="fmus", duration=35.0, fault_time=25.0, seed=0, order="gauss-seidel",
             jobs=None, diagnoser="python", system="python", fmi=2):
    """Run the main job; returns the exit code (0: every scenario passes and agrees with ``fdi simulate``).

    Parameters
    ----------
    out : str or Path
        Report folder.
    fmu_dir : str or Path
        Where the FMUs are built (only what is stale is rebuilt).
    duration, fault_time : float
        Run length and fault time of the seven scenarios [s].
    seed : int
        Noise seed.
    order : str or sequence
        Step order of the master.
    jobs : int, optional
        Worker processes (default: one per core for runs of 10 s or more, else 1); 1 runs
        everything in this process.
    diagnoser : {"python", "native"}
        The pythonfmu Diagnoser FMU, or the native C one generated for the paper's design
        (:func:`fdi.studies.cosim.native_diagnoser`), packed as the system's ``Diagnoser``.
    system : {"python", "native"}
        ``"native"``: the Python-free system instead, all five components native C FMUs
        (:func:`fdi.fmi.native_system.native_robot_system`, built into ``fmu_dir`` where missing),
        packed as ``fdi-robot-native.ssp``.
    fmi : {2, 3}
        3: the FMUs as FMI 3.0 (the pythonfmu ones with pythonfmu3, :func:`fdi.fmi.build.build_fmus` ``fmi=3``;
        the native ones on the FMI 3.0 API of :mod:`fdi.fmi.native_fmi`), packed and run as for FMI 2.0.
    """
    t_all = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    if system == "native":
        native_replacements(paper_scenarios(duration=duration, fault_time=fault_time, seed=seed)[0][1], fmu_dir, fmi)
    else:
        ensure_system_fmus(fmu_dir, fmi=fmi)
    t_build = time.perf_counter() - t
    if system == "native":
        ssp = pack_ssp(out / NATIVE_SSP, fmu_dir, system=native_robot_system())
    elif system != "python":
        raise CosimError(f"system must be 'python' or 'native'; got {system!r}")
    elif diagnoser == "native":
        with tempfile.TemporaryDirectory() as stage:  # the five FMUs with the native diagnoser under its SSP name
            for f in Path(fmu_dir).glob("*.fmu"):
                shutil.copy(f, stage)
            design = paper_scenarios(duration=duration, fault_time=fault_time, seed=seed)[0][1]
            shutil.copy(native_diagnoser(design, fmu_dir, fmi), Path(stage) / DIAGNOSER_FMUS["native"])
            ssp = pack_ssp(out / "fdi-robot.ssp", stage, system=robot_system(diagnoser="native"))
    elif diagnoser == "python":
        ssp = pack_ssp(out / "fdi-robot.ssp", fmu_dir)
    else:
        raise CosimError(f"diagnoser must be 'python' or 'native'; got {diagnoser!r}")
    print(f"FMUs ready in {fmu_dir}/ ({t_build:.1f} s); system packed as {ssp}")
    scenarios = paper_scenarios(duration=duration, fault_time=fault_time, seed=seed)
    if jobs is None:  # worker start-up (a fresh interpreter and FMU instances) pays off for long runs only
        jobs = (os.cpu_count() or 1) if duration >= 10 else 1
    jobs = max(1, min(int(jobs), len(scenarios)))
    tasks = [(name, sc, out / scenario_file_name(name)) for name, sc in scenarios]
    if jobs == 1:
        with interrupt_guard():   # one Ctrl-C stops the run, even where an FMU catches it
            results = _run_chunk(ssp, tasks, order)
    else:  # one worker process per core, each with its own FMU instances (a fresh interpreter: spawn)
        chunks = [tasks[i::jobs] for i in range(jobs)]
        pool = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=worker_init,
                                   initargs=(os.getpid(),))   # workers die with this process, leave Ctrl-C to it
        try:
            parts = list(pool.map(_run_chunk, [ssp] * jobs, chunks, [order] * jobs))
        except BaseException:
            stop_pool(pool)
            raise
        pool.shutdown(wait=True)
        done = {r[0]: r for part in parts for r in part}
        results = [done[name] for name, _ in scenarios]
    rows, comps, timing = [], {}, {}
    for name, summary, cmp, tm in results:
        rows.append((name, summary))
        comps[name] = cmp
        timing[name] = tm
        ok = "PASS" if verdict(summary)[0] else "FAIL"
        print(f"  {name:11s} {ok}  latches {summary['latch_times']}  ({tm['steps_per_s']:.0f} macro steps/s)")
    table = scenario_table(rows)
    cmp_head = "| scenario | same flags as fdi simulate | latch difference (steps) | max abs residual difference |"
    cmp_lines = [cmp_head, "|---|---|---|---|"]
    for name, c in comps.items():
        d = ", ".join(f"{i + 1}: {v:+d}" for i, v in enumerate(c["latch_diff_steps"]) if v is not None) or "-"
        cmp_lines.append(f"| {name} | {'yes' if c['same_flags'] else 'NO'} | {d} | {c['max_abs_rnorm_diff']:.2e} |")
    cmp_table = "\n".join(cmp_lines)
    total = time.perf_counter() - t_all
    order_s = order if isinstance(order, str) else "gauss-seidel along " + " -> ".join(order)
    steps_s = np.mean([v["steps_per_s"] for v in timing.values()])
    agree = all(c["same_flags"] and all(v in (None, 0) for v in c["latch_diff_steps"]) for c in comps.values()) \
        if order == "gauss-seidel" else all(c["same_flags"] for c in comps.values())
    passed = all(verdict(s)[0] for _, s in rows)
    tool = "pythonfmu3" if fmi == 3 else "pythonfmu"
    which = ("native C FMUs, no Python at run time" if system == "native" else f"built with {tool}" if
             diagnoser == "python" else f"built with {tool}, the Diagnoser a native C FMU generated for the paper's "
             "design")
    intro = (f"Five FMI {fmi}.0 co-simulation FMUs (RobotPlant, SensorNoise, Diagnoser, Supervisor, FaultInjection, "
             f"{which}) wired by the SSP system `{ssp.name}`, run by the fdi master "
             f"(`fdi.fmi.master`, FMPy `FMU{fmi}Slave`), {order_s} order, communication step 1 ms, {duration:g} s per "
             f"scenario, faults (complete actuator failures) at {fault_time:g} s, noise variance 1e-6, seed {seed}.")
    md = ["# The paper's scenarios by co-simulation", "", intro, "", "## Isolation results", "", table, "",
          f"Every scenario {'passes' if passed else 'does NOT pass'}: faulty flags latched after the fault, no false "
          "alarm, no wrong flag within 1 s.", "",
          "## Agreement with `fdi simulate` (same scenario, same seed)", "", cmp_table, "",
          ("The Gauss-Seidel order reproduces the simulation engine's latch times exactly; residuals differ only "
           "by floating-point rounding, through the stop too (the FMU diagnoser completes each sample with the "
           "command computed from it)." if order == "gauss-seidel" else
           "A Jacobi step order delays each link of the loop by one communication step, so latch times trail "
           "the simulation engine's by a few steps."), "",
          "## Timing", "", f"Whole job (build check, packing, seven co-simulations, seven reference simulations, "
          f"files): {total:.1f} s; co-simulation speed {steps_s:.0f} macro steps/s on average.", "",
          "## Residuals", ""]
    for name, _ in rows:
        md += [f"### {name}", "", f"![{name}]({scenario_file_name(name)}/residuals.png)", ""]
    write_text(out / "report.md", "\n".join(md) + "\n")
    body = ["<h1>The paper's scenarios by co-simulation</h1>", f"<p>{html.escape(intro)}</p>",
            "<h2>Isolation results</h2>", _md_to_html_table(table),
            "<h2>Agreement with <code>fdi simulate</code></h2>", _md_to_html_table(cmp_table),
            "<h2>Timing</h2>", f"<p>Whole job: {total:.1f} s; {steps_s:.0f} macro steps/s on average.</p>",
            "<h2>Residuals</h2>"]
    for name, _ in rows:
        body += [f"<h3>{html.escape(name)}</h3>", f'<img src="{scenario_file_name(name)}/residuals.png" '
                 f'alt="{html.escape(name)}" style="max-width:100%">']
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #aaa;padding:3px 8px;font-size:90%}")
    write_text(out / "report.html", "<!doctype html>\n<html><head><meta charset='utf-8'><title>fdi demo</title>"
               f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    write_json(out / "results.json", {"scenarios": {n: s for n, s in rows}, "compare_simulate": comps,
                                      "timing": timing, "total_time": total})
    print(table)
    print(f"\n{'all scenarios pass' if passed else 'SOME SCENARIOS FAIL'}; "
          f"{'agrees' if agree else 'does NOT agree'} with fdi simulate; {total:.1f} s; report in {out}/report.md")
    return 0 if passed and agree else 1

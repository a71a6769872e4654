"""``fdi demo``: the main job: build the FMUs, pack the .ssp, co-simulate the paper's scenarios, report."""

import os

from .._checks import check_fits, fmt_bytes
from ..simulation import paper_scenarios
from ..studies.demo import run_demo
from ._options import (
    add_fmi_option,
    check_disk,
    check_fault_time,
    check_run_options,
    csv_bytes,
    finite,
    fmu_folder,
    one_line_errors,
    order_arg,
    positive_int,
    prepare_out,
    seed_arg,
)

__all__ = ["register"]


def run(a):
    """Check every option, the memory and the folders before the FMUs are built, then run the main job."""
    check_run_options(a)
    check_fault_time(a)
    scenarios = paper_scenarios(duration=a.duration, fault_time=a.fault_time, seed=a.seed)
    at_once = min(a.jobs or os.cpu_count() or 1, len(scenarios))
    sc = scenarios[0][1]  # a worker keeps one scenario's co-simulation record and its fdi simulate run at a time
    sc.check_size(True, "cosim", what="each scenario's co-simulation")
    each = sc.footprint(True, "cosim")["total"] + sc.footprint(True)["total"]
    check_fits(at_once * each, f"{at_once} scenarios at a time", f"{fmt_bytes(each)} each for the co-simulation "
               "and the fdi simulate run it is compared with", fix="shorten --duration or use fewer --jobs")
    a.fmus = fmu_folder(a, a.fmus)
    out = prepare_out(a.out)
    prepare_out(a.fmus, "--fmus")
    check_disk(out, len(scenarios) * csv_bytes(sc), "the seven run.csv files")
    return run_demo(out, fmu_dir=a.fmus, duration=a.duration, fault_time=a.fault_time, seed=a.seed, order=a.order,
                    jobs=a.jobs, diagnoser=a.diagnoser, system=a.system, fmi=a.fmi)


def register(sub):
    d = sub.add_parser("demo", help="the main job: build the FMUs, pack the .ssp, co-simulate the paper's "
                                           "seven scenarios and write a report")
    d.add_argument("--out", default="out/paper", help="report folder (out/paper)")
    d.add_argument("--fmus", default=None, help="FMU folder (fmus/, with --fmi 3 fmus3/; built if needed)")
    d.add_argument("--duration", type=finite("--duration"), default=35.0, help="run length [s] (35)")
    d.add_argument("--fault-time", type=finite("--fault-time"), default=25.0, help="fault time [s] (25)")
    d.add_argument("--seed", type=seed_arg, default=0, help="noise seed (0)")
    d.add_argument("--order", type=order_arg, default="gauss-seidel", help="step order (gauss-seidel)")
    d.add_argument("--diagnoser", choices=("python", "native"), default="python",
                   help="the pythonfmu Diagnoser (default) or the native C one generated for the paper's design")
    d.add_argument("--system", choices=("python", "native"), default="python",
                   help="python: the pythonfmu FMUs (default); native: the Python-free system, all five components "
                        "native C FMUs (docs/native_system.md)")
    d.add_argument("--jobs", type=positive_int, default=None,
                   help="worker processes (default: one per core for runs of 10 s or more)")
    add_fmi_option(d, "to co-simulate")
    d.set_defaults(func=run)
    return one_line_errors(d)

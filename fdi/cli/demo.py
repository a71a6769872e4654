"""``fdi demo``: the main job: build the FMUs, pack the .ssp, co-simulate the paper's scenarios, report."""

from ..studies.demo import run_demo
from ._options import order_arg

__all__ = ["register"]


def run(a):
    return run_demo(a.out, fmu_dir=a.fmus, duration=a.duration, fault_time=a.fault_time, seed=a.seed, order=a.order,
                    jobs=a.jobs, diagnoser=a.diagnoser)


def register(sub):
    d = sub.add_parser("demo", help="the main job: build the FMUs, pack the .ssp, co-simulate the paper's "
                                           "seven scenarios and write a report")
    d.add_argument("--out", default="out/paper", help="report folder (out/paper)")
    d.add_argument("--fmus", default="fmus", help="FMU folder (fmus/, built if needed)")
    d.add_argument("--duration", type=float, default=35.0, help="run length [s] (35)")
    d.add_argument("--fault-time", type=float, default=25.0, help="fault time [s] (25)")
    d.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    d.add_argument("--order", type=order_arg, default="gauss-seidel", help="step order (gauss-seidel)")
    d.add_argument("--diagnoser", choices=("python", "native"), default="python",
                   help="the pythonfmu Diagnoser (default) or the native C one generated for the paper's design")
    d.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core for runs of 10 s or more)")
    d.set_defaults(func=run)
    return d

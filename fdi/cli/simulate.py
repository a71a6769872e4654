"""``fdi simulate``: one scenario on the nonlinear plant with the simulation engine."""

import json

from ..simulation import simulate
from ..studies.report import SUMMARY_KEYS, write_simulation
from ._options import (
    add_evaluation_options,
    add_scenario_options,
    check_disk,
    csv_bytes,
    one_line_errors,
    prepare_out,
    scenario_files,
    scenario_from_args,
)

__all__ = ["register"]


def _title(a, sc):
    faults = f"faults {a.faults or 'none'}"
    if sc.trajectory is None:
        return faults
    return f"{sc.trajectory.describe()}, {sc.scheme} diagnoser, {faults}"


def run(a):
    sc = scenario_from_args(a)
    sc.check_size(True, a.engine)
    out = prepare_out(a.out or "out/simulate")
    check_disk(out, csv_bytes(sc), "run.csv")
    res = simulate(sc, engine=a.engine)
    write_simulation(res, out, title=_title(a, sc), plot=not a.no_plot)
    print(json.dumps({k: res.summary[k] for k in SUMMARY_KEYS + ("sensor_faults", "unexplained") if k in res.summary},
                     indent=1))
    print(f"written to {out}/ ({scenario_files(sc, a)})")
    return 0


def register(sub):
    s = sub.add_parser("simulate", help="run one scenario on the nonlinear plant")
    add_scenario_options(s)
    add_evaluation_options(s)
    s.add_argument("--measure", help="measured states, e.g. phi,VX,VY,Vphi (default: all six; a trajectory needs "
                                     "all six, the decoupled scheme at least phi, VX, VY, Vphi)")
    s.add_argument("--engine", choices=("fast", "reference"), default="fast")
    s.set_defaults(func=run)
    return one_line_errors(s)

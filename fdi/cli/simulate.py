"""``fdi simulate``: one scenario on the nonlinear plant with the simulation engine."""

import json
from pathlib import Path

from ..simulation import simulate
from ..studies.report import SUMMARY_KEYS, write_simulation
from ._options import add_scenario_options, scenario_from_args

__all__ = ["register"]


def run(a):
    sc = scenario_from_args(a)
    res = simulate(sc, engine=a.engine)
    out = Path(a.out or "out/simulate")
    write_simulation(res, out, title=f"faults {a.faults or 'none'}")
    print(json.dumps({k: res.summary[k] for k in SUMMARY_KEYS}, indent=1))
    print(f"written to {out}/ (summary.json, run.csv, residuals.png)")
    return 0


def register(sub):
    s = sub.add_parser("simulate", help="run one scenario on the nonlinear plant")
    add_scenario_options(s)
    s.add_argument("--engine", choices=("fast", "reference"), default="fast")
    s.set_defaults(func=run)
    return s

"""``fdi paper``: the paper's seven scenarios with the simulation engine."""

from ..simulation import paper_scenarios, simulate
from ..studies.report import scenario_table, verdict, write_json, write_simulation, write_text
from ._options import (
    check_disk,
    check_fault_time,
    check_run_options,
    csv_bytes,
    finite,
    one_line_errors,
    prepare_out,
    seed_arg,
)

__all__ = ["register"]


def run(a):
    check_run_options(a)
    check_fault_time(a)
    kw = dict(duration=a.duration, seed=a.seed, window=a.window, threshold=a.threshold, stop=not a.no_stop,
              fault_time=a.fault_time)
    scenarios = paper_scenarios(**kw)
    scenarios[0][1].check_size(True, what="each of the seven runs")   # one at a time: one run's traces at most
    out = prepare_out(a.out or "out/paper-sim")
    check_disk(out, len(scenarios) * csv_bytes(scenarios[0][1]), "the seven run.csv files")
    rows = []
    for name, sc in scenarios:
        res = simulate(sc)
        write_simulation(res, out / name.replace(" ", "_").replace("+", "-"), title=name)
        rows.append((name, res.summary))
    table = scenario_table(rows)
    print(table)
    write_text(out / "report.md", "# The paper's scenarios (fdi simulate engine)\n\n" + table + "\n")
    write_json(out / "results.json", {name: s for name, s in rows})
    ok = all(verdict(s)[0] for _, s in rows)
    print(f"\n{'all scenarios pass' if ok else 'SOME SCENARIOS FAIL'}; written to {out}/")
    return 0 if ok else 1


def register(sub):
    pp = sub.add_parser("paper", help="the paper's seven scenarios with the simulation engine")
    pp.add_argument("--duration", type=finite("--duration"), default=35.0)
    pp.add_argument("--fault-time", type=finite("--fault-time"), default=25.0)
    pp.add_argument("--seed", type=seed_arg, default=0)
    pp.add_argument("--window", type=finite("--window"), default=0.1)
    pp.add_argument("--threshold", type=finite("--threshold"), default=8e-4)
    pp.add_argument("--no-stop", action="store_true")
    pp.add_argument("--out")
    pp.set_defaults(func=run)
    return one_line_errors(pp)

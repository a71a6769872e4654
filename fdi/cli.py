"""The ``fdi`` command line.

Built-in commands: ``design``, ``simulate``, ``paper``.  Further commands live
in their own modules (listed in ``COMMAND_MODULES``), each exposing
``register(subparsers)`` that adds its parser and sets ``func`` on it; a module
that does not exist yet is skipped.

Every error from bad input exits with status 2 and one line ``fdi: error: ...``.
"""

import argparse
import importlib
import json
import sys
from pathlib import Path

import numpy as np

from .exceptions import FDIError

__all__ = ["main", "add_scenario_options", "add_diagnoser_options", "scenario_from_args", "parse_float_list", "measure_matrix"]

COMMAND_MODULES = ("fdi.cosim", "fdi.build", "fdi.plantswap", "fdi.campaign", "fdi.codegen")


class CLIError(FDIError, ValueError):
    """A bad command-line argument."""


def _finite(name):
    def conv(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number; got {s!r}") from None
        if not np.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number; got {s!r}")
        return v
    return conv


def parse_float_list(name, s):
    """``"-100,-120,-154"`` -> list of floats (complex allowed as ``-3+4j``)."""
    out = []
    for part in str(s).replace(" ", "").split(","):
        if not part:
            continue
        try:
            v = complex(part) if "j" in part else float(part)
        except ValueError:
            raise CLIError(f"{name}: {part!r} is not a number; expected a comma-separated list") from None
        if not np.isfinite(v):
            raise CLIError(f"{name}: {part!r} is not finite")
        out.append(v)
    if not out:
        raise CLIError(f"{name}: expected at least one number")
    return out


def add_point_options(p):
    g = p.add_argument_group("operating point (default: the paper's, torques (-0.05, -0.05, 0.1))")
    g.add_argument("--phi", type=_finite("--phi"), help="heading [rad]")
    g.add_argument("--vx", type=_finite("--vx"), help="velocity along X [m/s]")
    g.add_argument("--vy", type=_finite("--vy"), help="velocity along Y [m/s]")
    p.add_argument("--poles", help="poles of every generator, comma-separated (default: 2 a2, -2 b2, -100, -120)")


def add_scenario_options(p, duration=35.0):
    """The scenario options of SPEC section 6, shared by ``simulate`` and ``cosim``."""
    add_point_options(p)
    p.add_argument("--faults", default="", help="faulty actuators, e.g. 1 or 1,3 (default: none, fault-free)")
    p.add_argument("--fault-time", type=_finite("--fault-time"), default=25.0, help="fault time [s] (25)")
    p.add_argument("--severity", type=_finite("--severity"), default=1.0,
                   help="loss of effectiveness rho in (0, 1] (1: complete failure)")
    p.add_argument("--duration", type=_finite("--duration"), default=duration, help=f"run length [s] ({duration})")
    p.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    add_diagnoser_options(p)
    p.add_argument("--out", default=None, help="output folder")


def add_diagnoser_options(p):
    """``--window --threshold --noise-variance --step --no-stop`` (part of :func:`add_scenario_options`)."""
    p.add_argument("--window", type=_finite("--window"), default=0.1, help="moving-average window [s] (0.1)")
    p.add_argument("--threshold", type=_finite("--threshold"), default=8e-4, help="threshold on ||r_i|| (8e-4)")
    p.add_argument("--noise-variance", type=_finite("--noise-variance"), default=1e-6,
                   help="variance of the noise on each output (1e-6)")
    p.add_argument("--step", type=_finite("--step"), default=1e-3, help="sample/communication step [s] (0.001)")
    p.add_argument("--no-stop", action="store_true", help="do not stop the robot after isolation")


def scenario_from_args(a):
    """A :class:`fdi.simulation.Scenario` from parsed scenario options."""
    from .simulation import Scenario
    if a.window is not None and a.window <= 0:
        raise CLIError(f"--window must be positive; got {a.window}")
    if not 0 < a.severity <= 1:
        raise CLIError(f"--severity must be in (0, 1]; got {a.severity}")
    if a.fault_time < 0:
        raise CLIError(f"--fault-time must be non-negative; got {a.fault_time}")
    if a.faults and a.faults.strip().lower() not in ("", "none") and a.fault_time >= a.duration:
        raise CLIError(f"--fault-time {a.fault_time} s is beyond --duration {a.duration} s")
    poles = None if a.poles is None else tuple(parse_float_list("--poles", a.poles))
    return Scenario.from_options(faults=a.faults, fault_time=a.fault_time, severity=a.severity,
                                 duration=a.duration, seed=a.seed, phi=a.phi, vx=a.vx, vy=a.vy,
                                 window=a.window, threshold=a.threshold, stop=not a.no_stop, poles=poles,
                                 noise_variance=a.noise_variance, h=a.step)


def measure_matrix(measure):
    """``C`` for ``--measure X,Y,phi`` (rows of the identity); None (every state) when not given."""
    if not measure:
        return None
    from .model import STATE_NAMES
    names = [s.strip() for s in measure.split(",") if s.strip()]
    bad = [n for n in names if n not in STATE_NAMES]
    if bad:
        raise CLIError(f"--measure: unknown state {bad[0]!r}; expected names from {', '.join(STATE_NAMES)}")
    return np.eye(6)[[STATE_NAMES.index(n) for n in names]]


def _cmd_design(a):
    from .design import design_bank
    from .model import OperatingPoint, linearize
    from .report import write_json
    point = (OperatingPoint.paper() if a.phi is None and a.vx is None and a.vy is None else
             OperatingPoint(a.phi or 0.0, 0.02 if a.vx is None else a.vx, a.vy or 0.0))
    C = measure_matrix(a.measure)
    poles = None if a.poles is None else parse_float_list("--poles", a.poles)
    d = design_bank(linearize(point, C=C), poles=poles)
    print(d)
    if a.json:
        out = d.as_dict()
        if a.step:
            out["discrete"] = [{"actuator": g.fault, "h": g.h, "Ad": g.Ad.tolist(), "Bd": g.Bd.tolist(),
                                "M": g.M.tolist(), "H": g.H.tolist(), "P": g.P.tolist(),
                                "input_order": "y (p), u (3), 1"} for g in d.discretize(a.step)]
        write_json(a.json, out)
        print(f"\ndesign written to {a.json}")
    return 0


def write_simulation(res, outdir, title=None):
    """Write summary.json, run.csv and residuals.png of a :class:`SimulationResult`."""
    from .report import write_run
    names, data = res.columns()
    summary = dict(res.summary, scenario=res.scenario.as_dict(), engine="simulate")
    return write_run(outdir, summary, names, data, res.t, res.rnorm, res.scenario.threshold, title=title,
                     stop_time=res.summary.get("stop_time"))


def _cmd_simulate(a):
    from .simulation import simulate
    sc = scenario_from_args(a)
    res = simulate(sc, engine=a.engine)
    out = Path(a.out or "out/simulate")
    write_simulation(res, out, title=f"faults {a.faults or 'none'}")
    print(json.dumps({k: res.summary[k] for k in ("faulty", "fault_time", "latch_times", "isolation_delay",
                                                   "false_alarms", "wrong_flags", "stopped")}, indent=1))
    print(f"written to {out}/ (summary.json, run.csv, residuals.png)")
    return 0


def _cmd_paper(a):
    from .report import scenario_table, verdict, write_json
    from .simulation import paper_scenarios, simulate
    out = Path(a.out or "out/paper-sim")
    rows = []
    if a.fault_time >= a.duration:
        raise CLIError(f"--fault-time {a.fault_time} s is beyond --duration {a.duration} s")
    kw = dict(duration=a.duration, seed=a.seed, window=a.window, threshold=a.threshold, stop=not a.no_stop,
              fault_time=a.fault_time)
    for name, sc in paper_scenarios(**kw):
        res = simulate(sc)
        write_simulation(res, out / name.replace(" ", "_").replace("+", "-"), title=name)
        rows.append((name, res.summary))
    table = scenario_table(rows)
    print(table)
    (out / "report.md").write_text("# The paper's scenarios (fdi simulate engine)\n\n" + table + "\n")
    write_json(out / "results.json", {name: s for name, s in rows})
    ok = all(verdict(s)[0] for _, s in rows)
    print(f"\n{'all scenarios pass' if ok else 'SOME SCENARIOS FAIL'}; written to {out}/")
    return 0 if ok else 1


def build_parser():
    p = argparse.ArgumentParser(prog="fdi", description="Fault detection and isolation for a three-wheel "
                                "omnidirectional robot (Massoumnia residual generators).")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="linearize, check isolability, design the generators")
    add_point_options(d)
    d.add_argument("--measure", help="measured states, e.g. X,Y,phi (default: all six)")
    d.add_argument("--json", help="write the design export to this file")
    d.add_argument("--step", type=_finite("--step"), help="also export the ZOH discretisation at this step [s]")
    d.set_defaults(func=_cmd_design)
    s = sub.add_parser("simulate", help="run one scenario on the nonlinear plant")
    add_scenario_options(s)
    s.add_argument("--engine", choices=("fast", "reference"), default="fast")
    s.set_defaults(func=_cmd_simulate)
    pp = sub.add_parser("paper", help="the paper's seven scenarios with the simulation engine")
    pp.add_argument("--duration", type=_finite("--duration"), default=35.0)
    pp.add_argument("--fault-time", type=_finite("--fault-time"), default=25.0)
    pp.add_argument("--seed", type=int, default=0)
    pp.add_argument("--window", type=_finite("--window"), default=0.1)
    pp.add_argument("--threshold", type=_finite("--threshold"), default=8e-4)
    pp.add_argument("--no-stop", action="store_true")
    pp.add_argument("--out")
    pp.set_defaults(func=_cmd_paper)
    for mod in COMMAND_MODULES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name == mod:
                continue
            raise
        if hasattr(m, "register"):
            m.register(sub)
    return p


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FDIError, ValueError, FileNotFoundError) as exc:
        print(f"fdi: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

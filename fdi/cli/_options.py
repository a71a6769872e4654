"""Options and argument parsers shared by the ``fdi`` commands.

Every error from bad input is a :class:`CLIError` (or another :class:`fdi.FDIError`):
:func:`fdi.cli.main` turns it into one line ``fdi: error: ...`` and exit status 2.
"""

import argparse
from dataclasses import fields

import numpy as np

from ..exceptions import FDIError
from ..fmi.master import ORDERS
from ..model import STATE_NAMES, OperatingPoint
from ..simulation import SCHEMES, Scenario
from ..trajectory import STOP_MODES, TRAJECTORIES, make_trajectory

__all__ = ["CLIError", "finite", "positive_int", "parse_float_list", "add_point_options", "add_scenario_options",
           "add_diagnoser_options", "add_trajectory_options", "scenario_from_args", "trajectory_from_args",
           "measure_matrix", "order_arg", "point_from_args", "poles_from_args", "TRAJECTORY_OPTIONS",
           "TRAJECTORY_DEFAULTS"]

#: Trajectory options and, per trajectory kind, the parameter each sets (docs/moving.md).
TRAJECTORY_OPTIONS = {
    "speed": {"line": "speed", "circle": "speed", "figure8": "speed", "waypoints": "speed"},
    "radius": {"circle": "radius"},
    "size": {"figure8": "size"},
    "rate": {"spin": "rate", "waypoints": "turn_rate"},
    "direction": {"line": "direction", "circle": "direction", "figure8": "axis"},
    "heading": {"line": "heading", "circle": "heading", "figure8": "heading", "spin": "heading",
                "waypoints": "heading"},
    "spin": {"line": "spin", "circle": "spin", "figure8": "spin"},
    "clockwise": {"circle": "clockwise"},
    "path": {"waypoints": "path", "recorded": "path"},
}
#: Parameters a trajectory kind gets when its option is not given.
TRAJECTORY_DEFAULTS = {"line": {"speed": 0.05}, "circle": {"radius": 0.3, "speed": 0.05},
                       "figure8": {"size": 0.5, "speed": 0.05}, "spin": {"rate": 0.3}, "waypoints": {"speed": 0.05}}


class CLIError(FDIError, ValueError):
    """A bad command-line argument."""


def finite(name):
    """An argparse type: a finite float, the error naming the option ``name``."""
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
    g.add_argument("--phi", type=finite("--phi"), help="heading [rad]")
    g.add_argument("--vx", type=finite("--vx"), help="velocity along X [m/s]")
    g.add_argument("--vy", type=finite("--vy"), help="velocity along Y [m/s]")
    p.add_argument("--poles", help="poles of every generator, comma-separated (default: 2 a2, -2 b2, -100, -120)")


def add_scenario_options(p, duration=35.0):
    """The scenario options (docs/theory.md §6), shared by ``simulate`` and ``cosim``."""
    add_point_options(p)
    p.add_argument("--faults", default="", help="faulty actuators, e.g. 1 or 1,3 (default: none, fault-free)")
    p.add_argument("--fault-time", type=finite("--fault-time"), default=25.0, help="fault time [s] (25)")
    p.add_argument("--severity", type=finite("--severity"), default=1.0,
                   help="loss of effectiveness rho in (0, 1] (1: complete failure)")
    p.add_argument("--duration", type=finite("--duration"), default=duration, help=f"run length [s] ({duration})")
    p.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    add_diagnoser_options(p)
    add_trajectory_options(p)
    p.add_argument("--out", default=None, help="output folder")


def add_trajectory_options(p):
    """The moving robot's options (part of :func:`add_scenario_options`): trajectory, scheme, stop mode, limit."""
    g = p.add_argument_group("moving robot (docs/moving.md): a reference trajectory followed by the tracking "
                             "controller")
    g.add_argument("--trajectory", help=f"reference path: {', '.join(TRAJECTORIES)} (default: none, constant "
                                        "operating-point torques)")
    g.add_argument("--speed", type=finite("--speed"), help="path speed [m/s] (line, circle, waypoints; figure8: "
                                                           "peak speed); default 0.05")
    g.add_argument("--radius", type=finite("--radius"), help="circle radius [m] (0.3)")
    g.add_argument("--size", type=finite("--size"), help="figure8 half-length [m] (0.5)")
    g.add_argument("--rate", type=finite("--rate"), help="spin: heading rate [rad/s] (0.3); waypoints: peak turn "
                                                         "rate (0.3)")
    g.add_argument("--direction", type=finite("--direction"),
                   help="direction of travel [rad] (line, circle; figure8: its axis)")
    g.add_argument("--heading", help="heading [rad], or 'tangent' to face the direction of travel")
    g.add_argument("--spin", type=finite("--spin"), help="heading rate added to line, circle, figure8 [rad/s]")
    g.add_argument("--clockwise", action="store_true", help="circle: turn clockwise")
    g.add_argument("--path", help="CSV file: waypoints (X, Y[, phi]) or a recording (t, X, Y, phi)")
    g.add_argument("--scheme", choices=SCHEMES, help="diagnoser: decoupled (body frame; default with a "
                                                     "trajectory) or fixed (designed at the operating point)")
    g.add_argument("--stop-mode", choices=STOP_MODES, help="after isolation: hold (rest under control; default "
                                                           "with a trajectory) or zero-torque")
    g.add_argument("--tau-max", type=finite("--tau-max"), default=0.5, help="torque limit per wheel [N m] (0.5)")


def trajectory_from_args(a):
    """The trajectory of ``--trajectory`` and its options (None without ``--trajectory``).

    Raises
    ------
    CLIError
        An option that the trajectory kind does not take, or a trajectory option without ``--trajectory``.
    ScenarioError
        From :func:`fdi.trajectory.make_trajectory`: unknown name, missing or invalid parameter, bad file.
    """
    given = {o: getattr(a, o, None) for o in TRAJECTORY_OPTIONS}
    given = {o: v for o, v in given.items() if v is not None and v is not False}
    name = getattr(a, "trajectory", None)
    if name is None or str(name).strip().lower() == "none":
        if given:
            opts = ", ".join(f"--{o}" for o in given)
            raise CLIError(f"{opts} {'is a' if len(given) == 1 else 'are'} trajectory option"
                           f"{'' if len(given) == 1 else 's'}; expected --trajectory NAME with "
                           f"{'it' if len(given) == 1 else 'them'}")
        return None
    key = str(name).strip().lower().replace("-", "").replace("_", "")
    key = {"figureeight": "figure8", "eight": "figure8"}.get(key, key)
    if key not in TRAJECTORIES:
        raise CLIError(f"--trajectory {name!r} is unknown; expected one of {', '.join(TRAJECTORIES)}")
    params = dict(TRAJECTORY_DEFAULTS.get(key, {}))
    for opt, value in given.items():
        target = TRAJECTORY_OPTIONS[opt].get(key)
        if target is None:
            takes = [f"--{o}" for o, kinds in TRAJECTORY_OPTIONS.items() if key in kinds]
            raise CLIError(f"--{opt} does not apply to --trajectory {key}; expected its options: {', '.join(takes)}")
        if opt == "heading":
            value = _heading_arg(value)
        params[target] = value
    if key in ("waypoints", "recorded") and "path" not in params:
        raise CLIError(f"--trajectory {key} needs --path FILE (a CSV of "
                       f"{'X, Y[, phi] points' if key == 'waypoints' else 't, X, Y, phi samples'})")
    known = {f.name for f in fields(TRAJECTORIES[key]) if f.init}
    return make_trajectory(key, **{k: v for k, v in params.items() if k in known})


def _heading_arg(s):
    if str(s).strip().lower() == "tangent":
        return "tangent"
    try:
        v = float(s)
    except ValueError:
        raise CLIError(f"--heading must be a number [rad] or 'tangent'; got {s!r}") from None
    if not np.isfinite(v):
        raise CLIError(f"--heading must be a finite number or 'tangent'; got {s!r}")
    return v


def add_diagnoser_options(p):
    """``--window --threshold --noise-variance --step --no-stop`` (part of :func:`add_scenario_options`)."""
    p.add_argument("--window", type=finite("--window"), default=0.1, help="moving-average window [s] (0.1)")
    p.add_argument("--threshold", type=finite("--threshold"), default=8e-4, help="threshold on ||r_i|| (8e-4)")
    p.add_argument("--noise-variance", type=finite("--noise-variance"), default=1e-6,
                   help="variance of the noise on each output (1e-6)")
    p.add_argument("--step", type=finite("--step"), default=1e-3, help="sample/communication step [s] (0.001)")
    p.add_argument("--no-stop", action="store_true", help="do not stop the robot after isolation")


def scenario_from_args(a):
    """A :class:`fdi.simulation.Scenario` from parsed scenario options.

    Every refusal (a bad option, an unknown trajectory, a waypoint file with a
    NaN or one point, a speed the torque limit cannot deliver, a measurement
    the scheme cannot work with) comes here, before anything runs, as one
    :class:`fdi.FDIError` line.
    """
    if a.window is not None and a.window <= 0:
        raise CLIError(f"--window must be positive; got {a.window}")
    if not 0 < a.severity <= 1:
        raise CLIError(f"--severity must be in (0, 1]; got {a.severity}")
    if a.fault_time < 0:
        raise CLIError(f"--fault-time must be non-negative; got {a.fault_time}")
    if a.faults and a.faults.strip().lower() not in ("", "none") and a.fault_time >= a.duration:
        raise CLIError(f"--fault-time {a.fault_time} s is beyond --duration {a.duration} s")
    poles = poles_from_args(a)
    traj = trajectory_from_args(a)
    if traj is None and getattr(a, "stop_mode", None) == "hold":
        raise CLIError("--stop-mode hold needs --trajectory (the tracking controller holds the pose); without "
                       "one the stop is zero-torque")
    measure = getattr(a, "measure", None)
    return Scenario.from_options(faults=a.faults, fault_time=a.fault_time, severity=a.severity,
                                 duration=a.duration, seed=a.seed, phi=a.phi, vx=a.vx, vy=a.vy,
                                 window=a.window, threshold=a.threshold, stop=not a.no_stop, poles=poles,
                                 noise_variance=a.noise_variance, h=a.step, trajectory=traj,
                                 scheme=getattr(a, "scheme", None), stop_mode=getattr(a, "stop_mode", None),
                                 tau_max=getattr(a, "tau_max", 0.5),
                                 C=None if measure is None else measure_matrix(measure))


def measure_matrix(measure):
    """``C`` for ``--measure X,Y,phi`` (rows of the identity); None (every state) when not given."""
    if not measure:
        return None
    names = [s.strip() for s in measure.split(",") if s.strip()]
    bad = [n for n in names if n not in STATE_NAMES]
    if bad:
        raise CLIError(f"--measure: unknown state {bad[0]!r}; expected names from {', '.join(STATE_NAMES)}")
    return np.eye(6)[[STATE_NAMES.index(n) for n in names]]




def poles_from_args(a):
    """``--poles`` as a tuple (None when not given)."""
    return None if a.poles is None else tuple(parse_float_list("--poles", a.poles))


def point_from_args(a):
    """The operating point of ``--phi --vx --vy`` (the paper's when none is given)."""
    if a.phi is None and a.vx is None and a.vy is None:
        return OperatingPoint.paper()
    return OperatingPoint(a.phi or 0.0, 0.02 if a.vx is None else a.vx, a.vy or 0.0)


def positive_int(s):
    """An argparse type: an integer of at least 1."""
    try:
        v = int(s)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {s!r}")
    return v


def order_arg(s):
    """``--order``: ``gauss-seidel``, ``jacobi`` or a comma-separated component sequence."""
    if s in ORDERS:
        return s
    parts = [p.strip() for p in s.split(",") if p.strip()]
    if len(parts) < 2:
        raise argparse.ArgumentTypeError(f"--order must be {' or '.join(ORDERS)} or a comma-separated component "
                                         f"sequence; got {s!r}")
    return parts

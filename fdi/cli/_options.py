"""Options and argument parsers shared by the ``fdi`` commands.

Every error from bad input is a :class:`CLIError` (or another :class:`fdi.FDIError`):
:func:`fdi.cli.main` turns it into one line ``fdi: error: ...`` and exit status 2.
"""

import argparse

import numpy as np

from ..exceptions import FDIError
from ..fmi.master import ORDERS
from ..model import STATE_NAMES, OperatingPoint
from ..simulation import Scenario

__all__ = ["CLIError", "finite", "positive_int", "parse_float_list", "add_point_options", "add_scenario_options",
           "add_diagnoser_options", "scenario_from_args", "measure_matrix", "order_arg", "point_from_args",
           "poles_from_args"]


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
    p.add_argument("--out", default=None, help="output folder")


def add_diagnoser_options(p):
    """``--window --threshold --noise-variance --step --no-stop`` (part of :func:`add_scenario_options`)."""
    p.add_argument("--window", type=finite("--window"), default=0.1, help="moving-average window [s] (0.1)")
    p.add_argument("--threshold", type=finite("--threshold"), default=8e-4, help="threshold on ||r_i|| (8e-4)")
    p.add_argument("--noise-variance", type=finite("--noise-variance"), default=1e-6,
                   help="variance of the noise on each output (1e-6)")
    p.add_argument("--step", type=finite("--step"), default=1e-3, help="sample/communication step [s] (0.001)")
    p.add_argument("--no-stop", action="store_true", help="do not stop the robot after isolation")


def scenario_from_args(a):
    """A :class:`fdi.simulation.Scenario` from parsed scenario options."""
    if a.window is not None and a.window <= 0:
        raise CLIError(f"--window must be positive; got {a.window}")
    if not 0 < a.severity <= 1:
        raise CLIError(f"--severity must be in (0, 1]; got {a.severity}")
    if a.fault_time < 0:
        raise CLIError(f"--fault-time must be non-negative; got {a.fault_time}")
    if a.faults and a.faults.strip().lower() not in ("", "none") and a.fault_time >= a.duration:
        raise CLIError(f"--fault-time {a.fault_time} s is beyond --duration {a.duration} s")
    poles = poles_from_args(a)
    return Scenario.from_options(faults=a.faults, fault_time=a.fault_time, severity=a.severity,
                                 duration=a.duration, seed=a.seed, phi=a.phi, vx=a.vx, vy=a.vy,
                                 window=a.window, threshold=a.threshold, stop=not a.no_stop, poles=poles,
                                 noise_variance=a.noise_variance, h=a.step)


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

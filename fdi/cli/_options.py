"""Options and argument parsers shared by the ``fdi`` commands.

Every error from bad input is a :class:`CLIError` (or another :class:`fdi.FDIError`):
:func:`fdi.cli.main` turns it into one line ``fdi: error: ...`` and exit status 2.
"""

import argparse
import json
import re
import shutil
import tempfile
from dataclasses import fields
from pathlib import Path

import numpy as np

from .._checks import fmt_bytes
from ..accommodation import ON_FAULT
from ..evaluation import EVALUATIONS, fault_step
from ..exceptions import FDIError
from ..fmi.master_options import ORDERS, default_timeout
from ..model import STATE_NAMES, OperatingPoint, RobotParams
from ..sensors import parse_sensor_faults
from ..simulation import GLR_THRESHOLD, SCHEMES, Scenario
from ..trajectory import STOP_MODES, TRAJECTORIES, make_trajectory

__all__ = ["CLIError", "finite", "positive_int", "parse_float_list", "add_point_options", "add_scenario_options",
           "add_diagnoser_options", "add_evaluation_options", "add_trajectory_options", "scenario_from_args", "trajectory_from_args",
           "measure_matrix", "order_arg", "point_from_args", "poles_from_args", "TRAJECTORY_OPTIONS",
           "TRAJECTORY_DEFAULTS", "one_line_errors", "check_run_options", "prepare_out", "prepare_out_file",
           "check_disk", "csv_bytes", "seed_arg", "check_fault_time", "calibration_from_args"]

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
    p.add_argument("--sensor-faults", default="", metavar="CHANNEL:KIND:TIME[:SIZE],...",
                   help="sensor faults on measured channels (X, Y, phi, VX, VY, Vphi), KIND bias (SIZE the offset), "
                        "drift (SIZE per second), stuck (no SIZE) or noise (SIZE the factor on the noise's standard "
                        "deviation), e.g. VX:bias:10:0.005,phi:stuck:12 (default: none)")
    p.add_argument("--duration", type=finite("--duration"), default=duration, help=f"run length [s] ({duration})")
    p.add_argument("--seed", type=seed_arg, default=0, help="noise seed (0)")
    add_diagnoser_options(p)
    add_trajectory_options(p)
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--no-plot", action="store_true", help="write summary.json and run.csv only (no residuals.png, "
                   "path.png: a second or two of matplotlib saved per run, for batch runs)")


def scenario_files(sc, a):
    """The files a scenario run of ``fdi simulate`` or ``fdi cosim`` writes, for its last line."""
    if getattr(a, "no_plot", False):
        return "summary.json, run.csv"
    return "summary.json, run.csv, residuals.png" + (", path.png" if sc.trajectory is not None else "")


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
    g.add_argument("--on-fault", choices=ON_FAULT, default="stop",
                   help="at the stop moment: stop (default), compensate (size each flagged wheel's fault and divide "
                        "its command by 1 - rho; the path goes on) or limp (release the flagged wheel; the two others "
                        "track X, Y); where it cannot carry on, a controlled stop with the reason (fdi simulate)")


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


class _Given(argparse.Action):
    """Store the value and remember that the option was given (``namespace.given``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        given = set(getattr(namespace, "given", set()))
        given.add(self.dest)
        namespace.given = given


def add_diagnoser_options(p):
    """``--window --threshold --noise-variance --step --no-stop --calibration`` (part of :func:`add_scenario_options`)."""
    p.add_argument("--window", type=finite("--window"), default=0.1, action=_Given,
                   help="moving-average window [s] (0.1; with --calibration: the calibrated one)")
    p.add_argument("--threshold", type=finite("--threshold"), default=8e-4, action=_Given,
                   help="threshold on ||r_i|| (8e-4; with --calibration: the calibrated one)")
    p.add_argument("--calibration", default=None,
                   help="calibration.json of fdi calibrate: the diagnoser is designed on the identified model (its "
                        "equivalent Table I parameters) with the calibrated threshold and window, unless "
                        "--threshold/--window are given")
    p.add_argument("--noise-variance", type=finite("--noise-variance"), default=1e-6,
                   help="variance of the noise on each output (1e-6)")
    p.add_argument("--step", type=finite("--step"), default=1e-3, help="sample/communication step [s] (0.001)")
    p.add_argument("--no-stop", action="store_true", help="do not stop the robot after isolation")
    p.add_argument("--sensor-isolation", action="store_true",
                   help="run the structured bank that tells wheel faults from sensor faults (fdi.structured; needs "
                        "phi, VX, VY, Vphi measured): summary.json gets sensor_faults, and a sensor fault is never "
                        "reported as a wheel")


def add_evaluation_options(p):
    """``--evaluation ma|glr --glr-window --glr-threshold``: the detection rule on the residuals (``fdi simulate``)."""
    p.add_argument("--evaluation", choices=EVALUATIONS, default="ma",
                   help="detection rule: ma (moving average over --window, threshold --threshold; the default) or glr "
                        "(window-limited GLR for a change in the residual's mean; docs/theory.md §3.12)")
    p.add_argument("--glr-window", type=finite("--glr-window"), default=0.1,
                   help="GLR: seconds of candidate onsets (0.1)")
    p.add_argument("--glr-threshold", type=finite("--glr-threshold"), default=GLR_THRESHOLD,
                   help=f"GLR: threshold on the statistic ({GLR_THRESHOLD:g})")


#: What argparse should take as a (negative) value, not an option: ``-1e-3``, ``-0.5``, ``-100,-120,nan``,
#: ``-3+4j``: anything that starts with a minus and a digit (no option of ``fdi`` does).
NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def one_line_errors(parser):
    """Make ``parser`` report a bad argument as one line ``fdi: error: ...`` and status 2.

    argparse would print the whole usage block first; the line names the
    command, the argument and what is wrong, and points to ``--help``.  Values
    such as ``-1e-3`` or ``-100,-120`` are taken as values (argparse alone
    takes them for unknown options and says "expected one argument").
    """
    name = parser.prog.split()[-1]
    parser._negative_number_matcher = NEGATIVE_VALUE

    def error(message):
        parser.exit(2, f"fdi: error: {name}: {message} (fdi {name} --help lists the options)\n")

    known = parser.parse_known_args

    def parse_known_args(args=None, namespace=None):  # extras: refused here, not by the top-level parser
        ns, extras = known(args, namespace)
        if extras:
            error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras

    parser.error = error
    parser.parse_known_args = parse_known_args
    return parser


def seed_arg(s):
    """An argparse type: a noise seed, a non-negative integer."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer; got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer; got {s!r}")
    return v


def check_run_options(a, default_step=1e-3):
    """Refuse, naming the option, a run length, step, window, threshold or noise that cannot make a run.

    Checks whichever of ``--duration --step --window --threshold --noise-variance
    --seed --tau-max --fault-time`` the command has, each against the others:
    ``0 < --step <= --duration``, ``--step <= --window <= --duration`` (a
    window longer than the run never fills: its mean is the run's sum divided
    by samples that never come), ``--threshold > 0``, ``--noise-variance >= 0``,
    ``--seed >= 0``, ``--tau-max > 0``, ``0 <= --fault-time < --duration``.
    """
    get = lambda name, default=None: getattr(a, name, default)  # noqa: E731
    duration, step, window = get("duration"), get("step", default_step), get("window")
    if duration is not None and duration <= 0:
        raise CLIError(f"--duration must be positive; got {duration}")
    if step is not None and step <= 0:
        raise CLIError(f"--step must be positive; got {step}")
    if duration is not None and step is not None and step > duration:
        raise CLIError(f"--step {step} s is longer than --duration {duration} s; expected a run of at least one step")
    if window is not None:
        if window <= 0:
            raise CLIError(f"--window must be positive; got {window}")
        if step is not None and window < step * (1 - 1e-9):
            raise CLIError(f"--window {window} s is shorter than --step {step} s; expected a moving average over "
                           "at least one sample")
        if duration is not None and window > duration:
            raise CLIError(f"--window {window} s is longer than --duration {duration} s: the moving average would "
                           "never fill; expected a window within the run")
    threshold = get("threshold")
    if threshold is not None and threshold <= 0:
        raise CLIError(f"--threshold must be positive; got {threshold}")
    glr_threshold, glr_window = get("glr_threshold"), get("glr_window")
    if glr_threshold is not None and glr_threshold <= 0:
        raise CLIError(f"--glr-threshold must be positive; got {glr_threshold}")
    if get("evaluation") == "glr" and glr_window is not None and (glr_window <= 0 or (step is not None and glr_window < step * (1 - 1e-9))
                                   or (duration is not None and glr_window > duration)):
        raise CLIError(f"--glr-window must be from --step to --duration [s]; got {glr_window}")
    if get("evaluation") == "glr" and get("noise_variance") == 0:
        raise CLIError("--evaluation glr weighs the residual by its noise covariance; expected a positive "
                       "--noise-variance, got 0")
    noise = get("noise_variance")
    if noise is not None and noise < 0:
        raise CLIError(f"--noise-variance must be non-negative; got {noise}")
    seed = get("seed")
    if seed is not None and seed < 0:
        raise CLIError(f"--seed must be a non-negative integer; got {seed}")
    tau = get("tau_max")
    if tau is not None and tau <= 0:
        raise CLIError(f"--tau-max must be positive; got {tau}")
    fault_time = get("fault_time")
    if fault_time is not None and fault_time < 0:
        raise CLIError(f"--fault-time must be non-negative; got {fault_time}")


def check_fault_time(a, default_step=1e-3):
    """Refuse a ``--fault-time`` at or after ``--duration``, or after the run's last sample (the fault would never
    act, and every faulty run would be reported as a missed detection)."""
    step = getattr(a, "step", None) or default_step
    if a.fault_time >= a.duration:
        raise CLIError(f"--fault-time {a.fault_time} s is beyond --duration {a.duration} s")
    steps = int(round(a.duration / step))
    if fault_step(a.fault_time, step) >= steps:
        raise CLIError(f"--fault-time {a.fault_time} s is after the run's last sample ({(steps - 1) * step:g} s at "
                       f"--step {step:g} s): the fault would never act; expected an earlier --fault-time")


def _folder_problem(folder):
    """Create ``folder`` and write a probe file into it; what stops that, in words, or None."""
    parent = folder
    while not parent.exists() and not parent.is_symlink() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        return f"{parent} is a file; expected a folder"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fdi-probe-"):
            pass
    except OSError as exc:
        return f"cannot write into {folder} ({exc.strerror or exc})"
    return None


def prepare_out(path, option="--out"):
    """Make sure the output folder ``path`` can be written, before anything runs; returns it as a Path.

    Refuses, in one line naming the option: a path that is a file, a path under
    a file, a folder that cannot be created or written (tried with a probe
    file, so it holds for root, read-only mounts and full disks alike).
    Creates the folder.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CLIError(f"{option} {path}: it is a file; expected a folder (new or existing)")
    problem = _folder_problem(p)
    if problem:
        raise CLIError(f"{option} {path}: {problem}")
    return p


def prepare_out_file(path, option):
    """Make sure the file ``path`` can be written (its folder created), before anything runs; returns a Path."""
    p = Path(path)
    if p.is_dir():
        raise CLIError(f"{option} {path}: it is a folder; expected a file name")
    problem = _folder_problem(p.parent)
    if problem:
        raise CLIError(f"{option} {path}: {problem}")
    return p


#: Bytes of one value in ``run.csv`` (12 significant digits, sign, exponent, comma), to plan its size.
CSV_VALUE_BYTES = 20


def csv_bytes(scenario):
    """About how many bytes the ``run.csv`` of ``scenario`` takes (time, states, outputs, torques, residuals, flags)."""
    p = 6 if scenario.C is None else len(scenario.C)
    return scenario.steps * (19 + p) * CSV_VALUE_BYTES


def check_disk(folder, need, what):
    """Refuse, before the run, writing ``need`` bytes into ``folder`` where the disk has less free."""
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if need > free:
        raise CLIError(f"{what} needs about {fmt_bytes(need)} on disk, and {folder} has {fmt_bytes(free)} free; "
                       "shorten the duration or lengthen the step")


def calibration_from_args(a):
    """What ``--calibration FILE`` changes in a scenario: ``design_params`` and, unless given, ``threshold`` and
    ``window`` (``{}`` without the option); sets ``a.threshold``/``a.window`` accordingly."""
    path = getattr(a, "calibration", None)
    if not path:
        return {}
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CLIError(f"--calibration {path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise CLIError(f"--calibration {path}: not a readable JSON file ({exc})") from None
    eq = data.get("equivalent_params") if isinstance(data, dict) else None
    names = {f.name for f in fields(RobotParams)}
    if not isinstance(eq, dict) or set(eq) != names:
        raise CLIError(f"--calibration {path}: no 'equivalent_params' with {', '.join(sorted(names))}; expected the "
                       "calibration.json that fdi calibrate --out writes")
    try:
        params = RobotParams(**{k: float(v) for k, v in eq.items()})
    except (TypeError, ValueError, FDIError) as exc:
        raise CLIError(f"--calibration {path}: equivalent_params are not valid robot parameters ({exc})") from None
    given = getattr(a, "given", set())
    for key in ("threshold", "window"):
        if key not in given and isinstance(data.get(key), (int, float)) and not isinstance(data.get(key), bool):
            setattr(a, key, float(data[key]))
    return {"design_params": params}


def scenario_from_args(a):
    """A :class:`fdi.simulation.Scenario` from parsed scenario options.

    Every refusal (a bad option, an unknown trajectory, a waypoint file with a
    NaN or one point, a speed the torque limit cannot deliver, a measurement
    the scheme cannot work with) comes here, before anything runs, as one
    :class:`fdi.FDIError` line.
    """
    calibrated = calibration_from_args(a)
    check_run_options(a)
    if not 0 < a.severity <= 1:
        raise CLIError(f"--severity must be in (0, 1]; got {a.severity}")
    if a.fault_time < 0:
        raise CLIError(f"--fault-time must be non-negative; got {a.fault_time}")
    if a.faults and a.faults.strip().lower() not in ("", "none"):
        check_fault_time(a)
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
                                 tau_max=getattr(a, "tau_max", 0.5), on_fault=getattr(a, "on_fault", "stop"),
                                 sensor_faults=_sensor_faults(a),
                                 sensor_isolation=getattr(a, "sensor_isolation", False),
                                 evaluation=getattr(a, "evaluation", "ma"), glr_window=getattr(a, "glr_window", 0.1),
                                 glr_threshold=getattr(a, "glr_threshold", None),
                                 C=None if measure is None else measure_matrix(measure), **calibrated)


def _sensor_faults(a):
    """``--sensor-faults``, each onset checked against ``--duration`` as ``--fault-time`` is."""
    faults = parse_sensor_faults(getattr(a, "sensor_faults", None))
    for f in faults:
        if f.time >= a.duration:
            raise CLIError(f"--sensor-faults: the onset of {f} ({f.time:g} s) is beyond --duration {a.duration} s")
    return faults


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


#: the states the decoupled (body-frame) scheme needs measured
DECOUPLED_NEEDS = ("phi", "VX", "VY", "Vphi")


def add_scheme_option(p, default_text="decoupled where phi, VX, VY and Vphi are measured and no design point is "
                                      "given, else fixed"):
    p.add_argument("--scheme", choices=SCHEMES, default=None,
                   help=f"diagnoser scheme: decoupled (body frame, holds at every heading and speed) or fixed "
                        f"(designed at one operating point); default: {default_text}")


def scheme_from_args(a, C=None):
    """``(scheme, why)`` for a design command: ``--scheme`` when given (refused with a design point for the
    decoupled scheme); else ``fixed`` where ``--phi/--vx/--vy`` give a design point or phi, VX, VY, Vphi are
    not all measured, ``decoupled`` otherwise."""
    given = [f"--{n}" for n in ("phi", "vx", "vy") if getattr(a, n, None) is not None]
    measured = list(STATE_NAMES) if C is None else \
        [STATE_NAMES[int(np.argmax(row))] for row in np.asarray(C, float)]
    missing = [n for n in DECOUPLED_NEEDS if n not in measured]
    scheme = getattr(a, "scheme", None)
    if scheme == "decoupled":
        if given:
            raise CLIError(f"{', '.join(given)} set the design point of the fixed scheme; --scheme decoupled "
                           "(the body-frame bank) holds at every heading and speed and has none")
        if missing:
            raise CLIError(f"--scheme decoupled needs phi, VX, VY and Vphi measured; --measure leaves out "
                           f"{', '.join(missing)} (expected them measured, or --scheme fixed)")
        return "decoupled", "--scheme decoupled"
    if scheme == "fixed":
        return "fixed", "--scheme fixed"
    if given:
        return "fixed", f"{', '.join(given)} give{'s' if len(given) == 1 else ''} a design point"
    if missing:
        return "fixed", f"{', '.join(missing)} not measured (the decoupled scheme needs phi, VX, VY, Vphi)"
    return "decoupled", "phi, VX, VY and Vphi are measured"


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


def fmi_arg(s):
    """``--fmi``: the FMI version of the FMUs, 2 (the default) or 3."""
    if s.strip() not in ("2", "3"):
        raise argparse.ArgumentTypeError(f"{s!r}; expected 2 (FMI 2.0, the default) or 3 (FMI 3.0)")
    return int(s)


def add_fmi_option(p, what):
    """``--fmi 2|3`` on ``p``; ``what``: what it chooses, for the help."""
    p.add_argument("--fmi", type=fmi_arg, default=2,
                   help=f"FMI version of the FMUs {what}: 2 (default; folder fmus/) or 3 (FMI 3.0: the pythonfmu FMUs "
                        "with pythonfmu3, the native ones on their FMI 3.0 API, from the same sources; folder "
                        "fmus3/); docs/fmus.md, docs/native.md")


def fmu_folder(a, fmus=None):
    """The FMU folder of a command with ``--fmus`` and ``--fmi``: the one given, else ``fmus/`` or ``fmus3/``."""
    from ..fmi.build import FMI_VERSIONS  # lazy: the builder imports pythonfmu and pythonfmu3
    return fmus if fmus is not None else FMI_VERSIONS[a.fmi]


def order_arg(s):
    """``--order``: ``gauss-seidel``, ``jacobi`` or a comma-separated component sequence."""
    if s in ORDERS:
        return s
    parts = [p.strip() for p in s.split(",") if p.strip()]
    if len(parts) < 2:
        raise argparse.ArgumentTypeError(f"--order must be {' or '.join(ORDERS)} or a comma-separated component "
                                         f"sequence; got {s!r}")
    return parts


def timeout_arg(s):
    """``--timeout``: seconds one FMU call may take, ``0`` for no limit."""
    try:
        v = float(s)
    except ValueError:
        v = -1.0
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"--timeout must be a number of seconds >= 0 (0: no limit); got {s!r}")
    return v


def add_timeout_option(p):
    """``--timeout SECONDS`` for the commands that co-simulate."""
    d = default_timeout()
    p.add_argument("--timeout", type=timeout_arg, default=None,
                   help="seconds one FMU call may take before the run is stopped and the FMU named (default "
                        f"{'no limit' if d is None else f'{d:g}'}, or FDI_FMU_TIMEOUT; 0: no limit)")

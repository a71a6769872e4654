"""``fdi diagnose LOG``: the diagnoser run offline on a robot log (CSV or ROS 2 bag)."""

import json
from pathlib import Path

from ..fmi.codegen import design_meta
from ..simulation import parse_faults
from ..studies.logs import diagnose_log, read_log, write_diagnosis
from ..studies.report import SUMMARY_KEYS
from ._options import CLIError, add_scheme_option, finite

__all__ = ["register", "add_log_options", "log_from_args"]


def add_log_options(p):
    """How a log is read (shared with ``fdi calibrate``)."""
    g = p.add_argument_group("reading the log (docs/calibration.md)")
    g.add_argument("--columns", help="CSV: FIELD=COLUMN,... for a log with its own names (fields: time, X, Y, phi, "
                   "VX, VY, Vphi, tau1, tau2, tau3; default: fdi simulate's run.csv, y_1..y_6 and tau1_cmd..)")
    g.add_argument("--odom-topic", default="/odom", help="bag: nav_msgs/msg/Odometry topic (/odom)")
    g.add_argument("--cmd-topic", default="/wheel_commands",
                   help="bag: wheel torques, sensor_msgs/msg/JointState effort or std_msgs/msg/Float64MultiArray "
                   "(/wheel_commands)")
    g.add_argument("--joints", help="bag: JointState names of wheels 1, 2, 3, comma-separated (default: the first "
                   "three efforts)")
    g.add_argument("--twist-frame", choices=("child", "parent"), default="child",
                   help="bag: frame of the odometry twist (child: the body frame, the message's convention)")
    g.add_argument("--log-step", type=finite("--log-step"), default=None,
                   help="step the log is resampled to [s] (default: fdi calibrate: the log's own period; fdi diagnose: "
                        "the design file's step, else a CSV's own uniform step, else 0.001)")
    g.add_argument("--max-gap", type=finite("--max-gap"), default=5.0,
                   help="longest gap allowed, in sample periods (5)")


def log_from_args(a, default_step=None):
    """The :class:`fdi.studies.logs.RobotLog` of the options of :func:`add_log_options` (``default_step`` without
    ``--log-step``: see :func:`fdi.studies.logs.read_log`)."""
    if a.max_gap <= 1:
        raise CLIError(f"--max-gap must exceed 1 sample period; got {a.max_gap}")
    if a.log_step is not None and a.log_step <= 0:
        raise CLIError(f"--log-step must be positive; got {a.log_step}")
    joints = [j.strip() for j in a.joints.split(",")] if a.joints else None
    if joints is not None and len(joints) != 3:
        raise CLIError(f"--joints: {len(joints)} names given; expected the joints of wheels 1, 2, 3")
    return read_log(a.log, step=a.log_step if a.log_step is not None else default_step, columns=a.columns, odom_topic=a.odom_topic, cmd_topic=a.cmd_topic,
                    joints=joints, twist_frame=a.twist_frame, max_gap=a.max_gap)


def run(a):
    if a.window is not None and a.window <= 0:
        raise CLIError(f"--window must be positive; got {a.window}")
    if a.threshold is not None and a.threshold <= 0:
        raise CLIError(f"--threshold must be positive; got {a.threshold}")
    log = log_from_args(a, design_meta(a.design).get("step") if a.design else None)
    faults = parse_faults(a.faults, a.fault_time) if a.faults else ()
    d = diagnose_log(log, a.design, window=a.window, threshold=a.threshold, faults=faults, scheme=a.scheme,
                     sensor_isolation=a.sensor_isolation)
    out = Path(a.out or "out/diagnose")
    write_diagnosis(d, out, plot=not a.no_plot, bag=not a.no_bag)
    print(json.dumps({k: d.summary[k] for k in SUMMARY_KEYS if k in d.summary} | {"flagged": d.summary["flagged"]},
                     indent=1))
    print(f"{log.n} samples at {log.h:g} s ({log.method}); written to {out}/ (summary.json, run.csv"
          f"{'' if a.no_plot else ', residuals.png'}{'' if a.no_bag else ', diagnosis.mcap'})")
    return 0


def register(sub):
    p = sub.add_parser("diagnose", help="run the diagnoser offline on a robot log (CSV or ROS 2 bag)")
    p.add_argument("log", help="the log: a CSV file (fdi simulate's run.csv columns by default), a ROS 2 bag (its "
                   "folder, or one .mcap or .db3 file) or a ROS 1 .bag")
    p.add_argument("--design", help="design export of either scheme (fdi design --json, or fdi calibrate's "
                   "design.json); default: the default design of --scheme")
    add_scheme_option(p, "the design file's; without --design, decoupled (the body-frame bank, which holds while "
                         "the robot moves)")
    p.add_argument("--window", type=finite("--window"), default=None,
                   help="moving-average window [s] (default: the design file's, else 0.1)")
    p.add_argument("--threshold", type=finite("--threshold"), default=None,
                   help="threshold on ||r_i|| (default: the design file's, else 8e-4)")
    p.add_argument("--faults", default="", help="known faulty actuators, for the summary's bookkeeping (default: "
                   "none known: every flag is reported)")
    p.add_argument("--fault-time", type=finite("--fault-time"), default=0.0, help="time of the known faults [s]")
    p.add_argument("--sensor-isolation", action="store_true",
                   help="run the structured bank on the design's model (fdi.structured): a failing sensor is named in "
                        "summary.json's sensor_faults and never reported as a wheel")
    p.add_argument("--no-plot", action="store_true", help="skip residuals.png")
    p.add_argument("--no-bag", action="store_true", help="skip diagnosis.mcap (the statuses and residuals as fdi ros "
                   "publishes them, for Foxglove or ros2 bag)")
    p.add_argument("--out", default=None, help="output folder (out/diagnose)")
    add_log_options(p)
    p.set_defaults(func=run)
    return p

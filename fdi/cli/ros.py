"""``fdi ros``: the diagnoser live on a robot's ROS 2 topics, statuses on ``/diagnostics`` (docs/ros.md)."""

import argparse
import os
import sys
from dataclasses import fields
from pathlib import Path

from .._startup import is_fdi_command
from ..studies.live import LiveConfig, import_rclpy, make_spec, ros_environment, run_node
from ._options import CLIError, finite, one_line_errors

__all__ = ["register", "config_from_args", "read_params_file"]

def read_params_file(path, node_name="fdi"):
    """The parameters of a ROS 2 parameters YAML: ``{node: {ros__parameters: {...}}}`` (node ``fdi``, ``/fdi`` or
    ``/**``), or a plain mapping of :class:`fdi.studies.live.LiveConfig` names."""
    from ruamel.yaml import YAML, YAMLError  # lazy: a dependency of rosbags, only for a parameters file

    path = Path(path)
    where = f"--params-file {path}"
    try:
        data = YAML(typ="safe").load(path.read_text())
    except FileNotFoundError:
        raise CLIError(f"{where}: no such file") from None
    except (OSError, YAMLError, ValueError) as exc:
        raise CLIError(f"{where}: cannot be read as YAML ({' '.join(str(exc).split())[:200]})") from None
    if not isinstance(data, dict):
        raise CLIError(f"{where}: holds {type(data).__name__}; expected a mapping ({node_name}: ros__parameters: ...)")
    params = {}
    nested = [k for k, v in data.items() if isinstance(v, dict) and "ros__parameters" in v]
    if nested:
        for key in ("/**", "**", node_name, "/" + node_name):
            if key in data and isinstance(data[key], dict):
                p = data[key].get("ros__parameters")
                if not isinstance(p, dict):
                    raise CLIError(f"{where}: {key}: ros__parameters is not a mapping")
                params.update(p)
        if not params and not any(k in data for k in ("/**", "**", node_name, "/" + node_name)):
            raise CLIError(f"{where}: parameters for {', '.join(map(str, nested))}; expected them for the node "
                           f"{node_name} (or /**)")
    else:
        params = dict(data)
    names = {f.name for f in fields(LiveConfig)}
    for k in params:
        if k not in names and k != "use_sim_time":
            raise CLIError(f"{where}: unknown parameter {k!r}; expected some of {', '.join(sorted(names))}")
    params.pop("use_sim_time", None)
    return params


def config_from_args(a):
    """The :class:`LiveConfig` of the options: its defaults, then the parameters file, then the options given."""
    values = {}
    if a.params_file:
        values.update(read_params_file(a.params_file, a.node_name or "fdi"))
    for f in fields(LiveConfig):
        v = getattr(a, f.name, None)
        if v is not None:
            values[f.name] = v
    if values.get("joints") is not None and "cmd_type" not in values:
        values["cmd_type"] = "JointState"         # --joints names JointState efforts
    if isinstance(values.get("joints"), str):
        values["joints"] = [j.strip() for j in values["joints"].split(",") if j.strip()]
    try:
        return LiveConfig(**values).check()
    except TypeError as exc:
        raise CLIError(f"--params-file: {exc}") from None


def _reexec_with(env):
    """Start this ``fdi ros`` again with ``env`` (the dynamic loader reads LD_LIBRARY_PATH only at start)."""
    env["FDI_ROS_REEXEC"] = "1"
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, list(sys.orig_argv), env)


def run(a):
    config = config_from_args(a)
    env = ros_environment()
    if env is not None and is_fdi_command() and os.environ.get("FDI_ROS_REEXEC") != "1":
        _reexec_with(env)              # the PyPI ROS 2 wheels' libraries: found only through LD_LIBRARY_PATH
    spec = make_spec(config)
    rclpy = import_rclpy()
    rclpy.init(args=["fdi"] + (["--ros-args"] + a.ros_args if a.ros_args else []))
    try:
        live = run_node(config, spec)
    finally:
        rclpy.try_shutdown()
    flagged = [f"{i + 1} at {t:.3f} s" for i, t in enumerate(live.latch_times) if t is not None]
    ms = sorted(live.handled_ms)
    timing = f"; odometry handled in {ms[len(ms) // 2]:.2f} ms median, {ms[int(0.99 * (len(ms) - 1))]:.2f} ms p99" \
        if ms else ""
    print(f"fdi: ros stopped after {live.odom_messages} odometry and {live.cmd_messages} command messages "
          f"({live.samples} samples, {live.dropped} dropped); wheels flagged: {', '.join(flagged) or 'none'}{timing}",
          file=sys.stderr)
    return 130 if live.interrupted else 0


def register(sub):
    p = sub.add_parser("ros", help="run the diagnoser live as a ROS 2 node (statuses on /diagnostics)",
                       description="Subscribe to nav_msgs/Odometry and the wheel torques, diagnose at the design "
                       "step by the messages' stamps, publish diagnostic_msgs/DiagnosticArray (docs/ros.md). "
                       "Options override --params-file, which overrides the defaults.")
    p.add_argument("--params-file", help="ROS 2 parameters YAML (fdi: ros__parameters: {odom_topic: /odom, ...}; "
                   "the names of these options with underscores)")
    g = p.add_argument_group("the design (as fdi diagnose)")
    g.add_argument("--design", help="design export of either scheme (fdi design --json, or fdi calibrate's "
                   "design.json); default: the default design of --scheme")
    g.add_argument("--scheme", choices=("decoupled", "fixed"), default=None,
                   help="the design file's; without --design, decoupled (the body-frame bank, which holds while the "
                        "robot moves) unless fixed is asked for")
    g.add_argument("--sensor-isolation", action="store_true", default=None,
                   help="run the structured bank: a status per measured sensor (fdi: sensor VX), ERROR when that "
                        "sensor fails, and a failing sensor never reported as a wheel (docs/sensors.md)")
    g.add_argument("--window", type=finite("--window"), help="moving-average window [s] (default: the design "
                   "file's, else 0.1)")
    g.add_argument("--threshold", type=finite("--threshold"), help="threshold on ||r_i|| (default: the design "
                   "file's, else 8e-4)")
    g.add_argument("--log-step", type=finite("--log-step"), help="diagnoser step h [s]; odometry is interpolated "
                   "to it (default: the design file's step, the rate fdi calibrate set its threshold for; else 0.001)")
    g.add_argument("--max-gap", type=finite("--max-gap"), help="longest odometry gap, in sample periods, before the "
                   "filters restart (5)")
    g = p.add_argument_group("topics")
    g.add_argument("--odom-topic", help="nav_msgs/msg/Odometry topic (/odom)")
    g.add_argument("--cmd-topic", help="wheel torques: std_msgs/msg/Float64MultiArray (ros2_control's effort "
                   "controllers) or sensor_msgs/msg/JointState effort (/wheel_commands)")
    g.add_argument("--cmd-type", choices=("Float64MultiArray", "JointState"),
                   help="message type on --cmd-topic (Float64MultiArray; JointState when --joints is given)")
    g.add_argument("--joints", help="JointState names of wheels 1, 2, 3, comma-separated (default: the first three "
                   "efforts)")
    g.add_argument("--twist-frame", choices=("child", "parent"),
                   help="frame of the odometry twist (child: the body frame, the message's convention)")
    g.add_argument("--diagnostics-topic", help="DiagnosticArray topic (/diagnostics)")
    g.add_argument("--residual-topic", help="residual norms, std_msgs/msg/Float64MultiArray (/fdi/residuals)")
    g.add_argument("--stop-topic", help="publish a zero geometry_msgs/msg/TwistStamped here when a fault latches "
                   "(e.g. /cmd_vel; default: none)")
    g = p.add_argument_group("statuses")
    g.add_argument("--hardware-id", help="hardware_id of the statuses (omnirobot)")
    g.add_argument("--stale-timeout", type=finite("--stale-timeout"), help="seconds without odometry before the "
                   "statuses are STALE (1)")
    g.add_argument("--publish-period", type=finite("--publish-period"), help="seconds between two DiagnosticArrays, "
                   "besides one at once on every change (1)")
    g.add_argument("--warn-hold", type=finite("--warn-hold"), help="seconds a WARN for a bad message stays (1)")
    g.add_argument("--node-name", help="node name (fdi)")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None,
                   help="everything after it goes to ROS (remappings, -p use_sim_time:=true, --log-level ...)")
    p.set_defaults(func=run)
    return one_line_errors(p)

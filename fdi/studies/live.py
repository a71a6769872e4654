"""The diagnoser live on a robot's ROS 2 topics (``fdi ros``, docs/ros.md).

:class:`LiveDiagnoser` is the node's logic without ROS: it takes odometry and
wheel commands as they arrive (each with its header stamp), puts them on the
diagnoser's grid and says what ``/diagnostics`` shows.  :func:`run_node` wraps
it in an ``rclpy`` node (imported only there: rclpy is optional).

Timing
------
Everything is timed by the messages' header stamps, so a replayed bag gives
what the robot gave.  The grid ``t_k = t_0 + k h`` starts at the first
odometry stamp at or after the first command's stamp (the filters start from
that odometry sample: the node can start mid-stream); each odometry message
advances the diagnoser through every ``t_k`` up to its stamp, the states
linearly interpolated between the last two odometry samples and the commands
held (the last command stamped at or before ``t_k``; a command without a
header, as ``std_msgs/msg/Float64MultiArray``, is stamped at its arrival in
the odometry's time), exactly as
:func:`fdi.studies.logs.read_bag` resamples a recorded bag.  Odometry at 50 to
100 Hz with a 1 ms design step is thus interpolated rather than the design
re-made at the odometry step: the design (and its calibrated threshold) stays
the one exported, and the node's residuals are those of ``fdi diagnose`` on
the recorded bag (``--log-step`` puts the grid at another step, e.g. the
odometry period, for a design made there).

Bad input
---------
A message with a NaN or Inf, an odometry stamp not after the previous one
(out of order or repeated), a command of the wrong length, a JointState
without the configured joints: the message is dropped, and the statuses are
WARN with the reason for ``warn_hold`` seconds.  A gap in the odometry longer
than ``max_gap`` sample periods restarts the filters from the sample after it
(WARN); latched flags are kept through all of that.  No odometry for
``stale_timeout`` seconds (of the node's clock): STALE.  No command for as
long: WARN (the last command is held).  Odometry stamps that go back by more
than ``max(1 s, stale_timeout)`` (a bag played again, a simulation reset)
restart the grid there (WARN); a command stamped that far from the odometry's
time is in another clock and is taken at its arrival (WARN).  Any other
message the node cannot use is dropped with a WARN: nothing stops the node.
"""

import importlib.util
import math
import os
import sys
import sysconfig
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..decoupling import MovingOnlineDiagnoser
from ..evaluation import OnlineDiagnoser, fault_step
from ..exceptions import FDIError
from ..fmi.codegen import design_meta, design_spec
from ..model import OperatingPoint, RobotParams
from ..structured import DEFAULT_SENSOR_POLE, ELEVATED, SENSOR_CONFIRM, decide, design_structured_bank

__all__ = ["LiveError", "LiveConfig", "LiveDiagnoser", "WheelStatus", "wheel_statuses", "sensor_statuses",
           "structured_design", "structured_diagnoser", "rearm", "WARMUP", "start_state", "start_samples", "odometry_state",
           "command_values", "stamp_seconds", "make_spec", "ros_environment", "import_rclpy", "run_node",
           "OK", "WARN", "ERROR", "STALE", "LEVEL_NAMES", "RCLPY_MISSING"]

#: diagnostic_msgs/msg/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

#: The one line ``fdi ros`` prints when rclpy cannot be imported.
RCLPY_MISSING = ("fdi ros needs rclpy (ROS 2): pip install 'fdi[ros]' (the ros-kilted wheels from PyPI), or source "
                 "a ROS 2 installation (source /opt/ros/<distro>/setup.bash) and run fdi from there")


class LiveError(FDIError, ValueError):
    """A bad setting of the live node (one line naming it, its value and what was expected)."""


@dataclass
class LiveConfig:
    """Settings of ``fdi ros`` (the names of its command-line options and of its parameters file).

    Attributes
    ----------
    design : str or None
        Design export of either scheme (``fdi design --json``, ``fdi calibrate``'s design.json); None: the default
        design of ``scheme``.
    scheme : str or None
        ``decoupled`` (the body-frame bank, which holds while the robot moves; the default without a design) or
        ``fixed``; with a design, checked against the file's.
    sensor_isolation : bool
        Run the structured bank (:mod:`fdi.structured`) on the design's model: one more status per measured
        channel (``fdi: sensor VX``), ERROR when that sensor is declared faulty; a failing sensor is never reported
        as a wheel.  The filters start from a line fitted over the first window of samples after each (re)start,
        as ``fdi diagnose --sensor-isolation`` starts them, so the statuses lag by one window there, and the sensor
        generators' latches of the first :data:`WARMUP` seconds are let go (:func:`rearm`).
    window, threshold : float or None
        Moving-average window [s] and threshold; None: the design file's, else 0.1 s and 8e-4.
    log_step : float or None
        The diagnoser's step h [s]; None: the design file's discretisation step (``fdi calibrate`` sets the threshold
        for it: the log's own rate), else 1 ms.
    odom_topic, cmd_topic : str
        ``nav_msgs/msg/Odometry`` and the wheel torques (``std_msgs/msg/Float64MultiArray`` or
        ``sensor_msgs/msg/JointState``).
    cmd_type : str
        ``Float64MultiArray`` or ``JointState``.
    joints : list of str or None
        JointState names of wheels 1, 2, 3 (default: the first three efforts).
    twist_frame : str
        ``child`` (the message's convention: the body frame) or ``parent``.
    hardware_id : str
        ``hardware_id`` of the statuses.
    diagnostics_topic, residual_topic : str
        Where the DiagnosticArray and the residual norms go.
    stop_topic : str or None
        Where a zero ``geometry_msgs/msg/TwistStamped`` goes when a fault latches (None: nowhere).
    stale_timeout : float
        Seconds without odometry before the statuses are STALE.
    max_gap : float
        Longest odometry gap, in sample periods, before the filters restart.
    publish_period : float
        Seconds between two DiagnosticArrays (besides one at once on every change).
    warn_hold : float
        Seconds a WARN for a bad message stays.
    node_name : str
    """

    design: str = None
    scheme: str = None
    sensor_isolation: bool = False
    window: float = None
    threshold: float = None
    log_step: float = None
    odom_topic: str = "/odom"
    cmd_topic: str = "/wheel_commands"
    cmd_type: str = "Float64MultiArray"
    joints: list = None
    twist_frame: str = "child"
    hardware_id: str = "omnirobot"
    diagnostics_topic: str = "/diagnostics"
    residual_topic: str = "/fdi/residuals"
    stop_topic: str = None
    stale_timeout: float = 1.0
    max_gap: float = 5.0
    publish_period: float = 1.0
    warn_hold: float = 1.0
    node_name: str = "fdi"

    def check(self):
        """Refuse a bad setting with one :class:`LiveError`; returns ``self``."""
        for name in ("log_step", "stale_timeout", "publish_period", "warn_hold"):
            v = getattr(self, name)
            if v is None and name == "log_step":
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise LiveError(f"{name} must be a positive number of seconds; got {v!r}")
        for name in ("window", "threshold"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0):
                raise LiveError(f"{name} must be a positive number; got {v!r}")
        if not isinstance(self.max_gap, (int, float)) or not math.isfinite(self.max_gap) or self.max_gap <= 1:
            raise LiveError(f"max_gap must exceed 1 sample period; got {self.max_gap!r}")
        if self.scheme not in (None, "decoupled", "fixed"):
            raise LiveError(f"scheme must be decoupled or fixed; got {self.scheme!r}")
        if not isinstance(self.sensor_isolation, bool):
            raise LiveError(f"sensor_isolation must be true or false; got {self.sensor_isolation!r}")
        if self.twist_frame not in ("child", "parent"):
            raise LiveError(f"twist_frame must be child or parent; got {self.twist_frame!r}")
        if self.cmd_type not in ("Float64MultiArray", "JointState"):
            raise LiveError(f"cmd_type must be Float64MultiArray or JointState; got {self.cmd_type!r}")
        if self.joints is not None:
            if isinstance(self.joints, str):
                self.joints = [j.strip() for j in self.joints.split(",") if j.strip()]
            if len(self.joints) != 3 or not all(isinstance(j, str) and j for j in self.joints):
                raise LiveError(f"joints: {self.joints!r}; expected the JointState names of wheels 1, 2, 3")
        for name in ("odom_topic", "cmd_topic", "diagnostics_topic", "residual_topic", "stop_topic"):
            v = getattr(self, name)
            if v is None and name == "stop_topic":
                continue
            if not isinstance(v, str) or not v or any(c.isspace() for c in v):
                raise LiveError(f"{name} must be a topic name such as /odom; got {v!r}")
        if self.design is not None and not Path(self.design).is_file():
            raise LiveError(f"design {self.design}: no such file; expected a design export (fdi design --json)")
        return self


def make_spec(config):
    """The :class:`fdi.fmi.codegen.NativeSpec` of ``config`` (the route of ``fdi diagnose``,
    :func:`fdi.studies.logs.design_spec`) at its step: ``log_step``, else the design file's, else 1 ms."""
    step = config.log_step
    if step is None:
        step = (design_meta(config.design).get("step") if config.design is not None else None) or 1e-3
    return design_spec(config.design, step, config.window, config.threshold, config.scheme, error=LiveError)[0]


# ----------------------------------------------------------------------------- messages (rclpy or rosbags alike)

def stamp_seconds(msg):
    """The header stamp of ``msg`` [s], or None when it has none or it is zero."""
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is not None and (st.sec or st.nanosec):
        return st.sec + 1e-9 * st.nanosec
    return None


def odometry_state(msg):
    """``(x, y, yaw, vx, vy, wz)`` of a ``nav_msgs/msg/Odometry``: the pose and the twist as given (frame unchanged)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return (float(p.x), float(p.y), yaw, float(tw.linear.x), float(tw.linear.y), float(tw.angular.z))


def command_values(msg, joints=None):
    """The three wheel torques of a ``Float64MultiArray`` (``data``) or ``JointState`` (``effort``).

    Returns
    -------
    ndarray (3,) or str
        The torques, or the reason the message cannot be used.
    """
    if hasattr(msg, "effort"):
        eff = list(msg.effort)
        if joints:
            names = list(msg.name)
            missing = [j for j in joints if j not in names]
            if missing:
                return f"a JointState without the joint{'s' if len(missing) > 1 else ''} {', '.join(missing)} " \
                       f"(it names {', '.join(names) or 'none'})"
            idx = [names.index(j) for j in joints]
            if max(idx) >= len(eff):
                return f"a JointState with {len(eff)} efforts for {len(names)} names"
            eff = [eff[i] for i in idx]
        values = eff
    else:
        values = list(msg.data)
    if len(values) != 3:
        return f"a command with {len(values)} values; expected 3 wheel torques"
    u = np.asarray(values, float)
    if not np.all(np.isfinite(u)):
        return f"a command {u.tolist()} with non-finite values"
    return u


# ----------------------------------------------------------------------------- statuses

@dataclass
class WheelStatus:
    """One ``diagnostic_msgs/msg/DiagnosticStatus``: level, name, message, hardware_id and key-values."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: list = field(default_factory=list)

    def key(self):
        """What a change is: the level and the message, not the residual's value, nor the reason of a WARN (a
        stream of bad messages changes the reason with every message: it is published at the period)."""
        return (self.level, "" if self.level == WARN else self.message)


def wheel_statuses(rnorm, latch_times, threshold, hardware_id="", level=None, message=None, sample_time=None):
    """One :class:`WheelStatus` per wheel: ERROR when its flag has latched, else ``level`` (OK by default).

    Parameters
    ----------
    rnorm : sequence of float
        Residual norms ``||rbar_i||``.
    latch_times : sequence of float or None
        When each wheel's flag latched [s], None if it has not.
    threshold : float
    hardware_id : str
    level, message : int and str, optional
        The level and message of an unflagged wheel (OK, "no fault" by default); a flagged wheel's message gets
        ``message`` appended.
    sample_time : float, optional
        Stamp of the diagnosed sample the residuals belong to.
    """
    out = []
    for i, (r, lt) in enumerate(zip(rnorm, latch_times)):
        values = [("residual", f"{float(r):.6g}"), ("threshold", f"{float(threshold):.6g}"),
                  ("latch_time", "none" if lt is None else f"{lt:.6f}")]
        if sample_time is not None:
            values.append(("sample_time", f"{sample_time:.6f}"))
        out.append(_status(f"fdi: wheel {i + 1}", lt, "fault latched", values, hardware_id, level, message))
    return out


def _status(name, t, what, values, hardware_id, level, message):
    """ERROR with ``what at t`` (and the current problem appended) once ``t`` is set, else ``level`` (OK, "no
    fault" by default) with ``message``."""
    if t is not None:
        msg = f"{what} at {t:.3f} s"
        if message and level not in (None, OK):
            msg += f"; {message}"
        return WheelStatus(ERROR, name, msg, hardware_id, values)
    return WheelStatus(OK if level is None else level, name,
                       "no fault" if level in (None, OK) and not message else message, hardware_id, values)


def sensor_statuses(channels, declared, hardware_id="", level=None, message=None, sample_time=None):
    """One :class:`WheelStatus` per measured channel of the structured bank (``fdi: sensor VX``): ERROR once that
    sensor is declared faulty (``declared``: channel -> time), else ``level`` (OK by default), as
    :func:`wheel_statuses` does for the wheels."""
    out = []
    for c in channels:
        t = declared.get(c)
        values = [("declared_time", "none" if t is None else f"{t:.6f}")]
        if sample_time is not None:
            values.append(("sample_time", f"{sample_time:.6f}"))
        out.append(_status(f"fdi: sensor {c}", t, "sensor fault declared", values, hardware_id, level, message))
    return out


def structured_design(spec, h):
    """The structured bank (:mod:`fdi.structured`) on a design's model, scheme, point and wheel poles (the route of
    ``fdi diagnose --sensor-isolation`` and ``fdi ros --sensor-isolation``)."""
    params = RobotParams(**spec.params) if spec.params else RobotParams()
    if len({tuple(np.round(np.asarray(p, dtype=complex), 12)) for p in spec.poles}) > 1:
        raise LiveError(f"sensor isolation: the design {spec.source} has generators with different poles; the "
                        "structured bank takes one pole list for its wheel generators")
    point = None
    if spec.scheme == "fixed" and spec.point is not None:
        pt = spec.point
        point = OperatingPoint(pt["phi"], pt["vx"], pt["vy"], tau=None if pt.get("tau") is None else tuple(pt["tau"]))
    poles = np.asarray(spec.poles[0]) if spec.poles else None
    default = design_structured_bank(params, None, scheme=spec.scheme, point=point, h=h, window=spec.window)
    if poles is None or np.allclose(np.sort_complex(poles), np.sort_complex(default.generators[0].poles),
                                    rtol=1e-12, atol=0.0):
        return default   # the wheel generators' default poles (the others are the bank's own)
    return design_structured_bank(params, None, scheme=spec.scheme, point=point, poles=poles, h=h,
                                  window=spec.window)


#: After the structured bank's filters start from a log or the live stream (not from a known state, as in a
#: simulation), its kinematic and yaw observers carry the start's error for a few of their time constants
#: (``1 / DEFAULT_SENSOR_POLE`` = 0.5 s): their latches before this many seconds are let go (:func:`rearm`).
WARMUP = 3.0 / DEFAULT_SENSOR_POLE


def start_samples(window, h):
    """How many samples the structured bank's start state is fitted over: a window's, at least 10."""
    return max(10, round(window / h))


def start_state(t, Y):
    """The state at ``t[0]`` from a straight line through each channel of the samples ``Y`` (rows) at times ``t``:
    one sample's noise, which the slow kinematic and yaw observers of the structured bank would carry for seconds
    as an offset, averaged down (by ``2 / sqrt(n)`` for ``n`` samples); the first sample itself below 3."""
    Y = np.asarray(Y, dtype=float)
    if Y.shape[0] < 3:
        return Y[0].copy()
    t = np.asarray(t, dtype=float) - float(t[0])
    return np.linalg.lstsq(np.column_stack([np.ones(t.size), t]), Y, rcond=None)[0][0]


def rearm(diag, h):
    """At the structured bank's ``WARMUP``-th second after its filters started (``diag.k``), let go of the latches
    and elevations of the sensor generators (all but ``W1..W3``), so that a residual still high then latches again
    and one that was high only while its observer converged does not count."""
    if diag.k != round(WARMUP / h):
        return
    for i in range(3, len(diag.generators)):
        diag.flags[i] = False
        diag.latch_steps[i] = None
        diag.elevated_steps[i] = None


def structured_diagnoser(design, spec, h):
    """The structured bank's online diagnoser at ``h`` from the spec's x0, window and threshold."""
    cls = MovingOnlineDiagnoser if spec.scheme == "decoupled" else OnlineDiagnoser
    return cls(design.discretize(h), spec.window, spec.threshold, spec.x0, elevated=ELEVATED * spec.threshold)


# ----------------------------------------------------------------------------- the node's logic

class LiveDiagnoser:
    """The diagnoser fed message by message (see the module docstring).

    Parameters
    ----------
    spec : fdi.fmi.codegen.NativeSpec
        The design at the step ``spec.generators[0].h``.
    config : LiveConfig

    Attributes
    ----------
    rnorm : ndarray (3,)
        Residual norms at the last diagnosed sample.
    latch_times : list
        When each wheel's flag latched [s] (message time), None if not.
    t_last : float or None
        Stamp of the last diagnosed sample.
    samples, odom_messages, cmd_messages, dropped : int
    """

    def __init__(self, spec, config):
        self.config = config
        h = float(spec.generators[0].h)
        self.structured = structured_design(spec, h) if config.sensor_isolation else None
        self.diag = spec.diagnoser() if self.structured is None else structured_diagnoser(self.structured, spec, h)
        self.h = float(self.diag.h)
        self.threshold = float(self.diag.threshold)
        self.rnorm = np.zeros(len(self.diag.generators))
        self.latch_times = [None] * 3
        self.sensor_times = {}               # channel -> when its sensor was declared faulty (structured bank)
        self.channels = list(self.structured.measured) if self.structured is not None else []
        self._warm = None                    # structured bank: the samples of the first window, before the filters start
        self._confirm = fault_step(SENSOR_CONFIRM, h)
        self.new_latches = []
        self.t_last = None
        self.samples = self.odom_messages = self.cmd_messages = self.dropped = self.restarts = 0
        self._cmds = deque()                 # (stamp, u), stamps increasing
        self._odom = None                    # last accepted odometry: (stamp, y in the global frame)
        self._prev = None                    # the one before it, once the grid runs
        self._phi = None                     # last unwrapped heading
        self._t0 = None                      # start of the current grid
        self._k = 0                          # next grid index
        self._periods = deque(maxlen=50)
        self._odom_seen = self._cmd_seen = None   # node-clock time of the last odometry / command
        self._warning = None                 # (node-clock time, reason)
        self.warnings = []                   # every reason, in order (the node logs them)
        #: A stamp this far [s] behind the last odometry is a jump of time (restart), not a message out of order;
        #: a command stamp this far from the odometry's time is in another clock (taken at its arrival).
        self.jump = max(1.0, float(config.stale_timeout))

    # -- input
    def _warn(self, now, reason):
        self._warning = (now, reason)
        self.warnings.append(reason)
        self.dropped += 1
        return reason

    def on_command(self, stamp, u, now):
        """A wheel command at ``stamp`` (``u`` from :func:`command_values`); returns a warning or None.

        A command without a stamp (``stamp`` None: ``Float64MultiArray`` has no header) is stamped at its arrival
        in the odometry's time: the last odometry stamp plus the node-clock time since that odometry arrived (the
        command the motors were given from then on); before any odometry, it holds from the start.
        """
        note = None
        if stamp is not None and self._odom is not None:
            est = self._odom[0] + max(now - self._odom_seen, 0.0)
            if abs(stamp - est) > self.jump:       # stamped in another clock than the odometry: arrival time
                note = (f"{self.config.cmd_topic}: stamp {stamp:.6f} s is {stamp - est:+.3f} s from the odometry's "
                        "time; taken at its arrival")
                stamp = None
        if stamp is None:
            if self._odom is None:
                stamp = -math.inf
            else:
                stamp = self._odom[0] + max(now - self._odom_seen, 0.0)
                if self._cmds:
                    stamp = max(stamp, self._cmds[-1][0])
        self._cmd_seen = now
        if isinstance(u, str):
            return self._warn(now, f"{self.config.cmd_topic}: {u} at {stamp:.6f} s; dropped")
        if self._cmds and stamp < self._cmds[-1][0]:
            return self._warn(now, f"{self.config.cmd_topic}: stamp {stamp:.6f} s before the previous "
                              f"{self._cmds[-1][0]:.6f} s (out of order); dropped")
        if self._cmds and stamp == self._cmds[-1][0]:
            self._cmds[-1] = (stamp, u)       # a repeated stamp: the newer command replaces the older
        else:
            self._cmds.append((stamp, u))
        self.cmd_messages += 1
        if self._t0 is None:
            if self._odom is not None and self._odom[0] >= stamp:
                self._start(*self._odom)
        elif self._prev is not None:
            self._advance()
        if note is not None:
            self._warn(now, note)
            self.dropped -= 1                  # used, not dropped
        return note

    def on_odometry(self, stamp, state, now):
        """An odometry sample at ``stamp`` (``state`` from :func:`odometry_state`); diagnoses every grid time up to
        it.  Returns a warning or None."""
        self._odom_seen = now
        x = np.asarray(state, float)
        if not np.all(np.isfinite(x)):
            bad = [n for n, v in zip(("x", "y", "yaw", "vx", "vy", "wz"), x) if not math.isfinite(v)]
            return self._warn(now, f"{self.config.odom_topic}: {', '.join(bad)} not finite at {stamp:.6f} s; dropped")
        jumped = None
        if self._odom is not None and stamp <= self._odom[0]:
            if self._odom[0] - stamp <= self.jump:
                what = "repeated" if stamp == self._odom[0] else "out of order"
                return self._warn(now, f"{self.config.odom_topic}: stamp {stamp:.6f} s not after the previous "
                                  f"{self._odom[0]:.6f} s ({what}); dropped")
            # time went back by more than a jump (a bag played again, a simulation reset): start again from here,
            # the last command held from the start, the latched flags kept
            jumped = self._odom[0]
            self._odom = self._phi = self._prev = self._t0 = None
            self._periods.clear()
            if self._cmds:
                self._cmds = deque([(-math.inf, self._cmds[-1][1])])
        yaw = x[2]
        phi = yaw if self._phi is None else yaw + 2 * math.pi * round((self._phi - yaw) / (2 * math.pi))
        y = x.copy()
        y[2] = phi
        if self.config.twist_frame == "child":
            c, s = math.cos(phi), math.sin(phi)
            y[3], y[4] = c * x[3] - s * x[4], s * x[3] + c * x[4]
        prev = self._odom
        self._phi, self._odom = phi, (stamp, y)
        self.odom_messages += 1
        if self._t0 is None:
            if self._cmds and stamp >= self._cmds[0][0]:
                self._start(stamp, y)
            if jumped is not None:
                self.restarts += 1
                self._warn(now, f"{self.config.odom_topic}: time went back from {jumped:.6f} s to {stamp:.6f} s; "
                           "filters restarted")
                self.dropped -= 1              # restarted, not dropped
                return self.warnings[-1]
            return None
        dt = stamp - prev[0]
        period = float(np.median(self._periods)) if len(self._periods) >= 3 else None
        self._periods.append(dt)
        if period is not None and dt > self.config.max_gap * max(period, self.h):
            self._start(stamp, y)
            self.restarts += 1
            return self._warn(now, f"{self.config.odom_topic}: a gap of {dt:.3f} s before {stamp:.6f} s (more than "
                              f"{self.config.max_gap:g} x the period {period:.4g} s); filters restarted")
        self._prev = prev
        self._advance()
        return None

    # -- the grid
    def _command_at(self, t):
        """Zero-order hold: the last command stamped at or before ``t`` (the first one before them all)."""
        eps = 1e-9 * self.h
        while len(self._cmds) > 1 and self._cmds[1][0] <= t + eps:
            self._cmds.popleft()
        return self._cmds[0][1]

    def _sample(self, t, y):
        u = self._command_at(t)
        self.t_last = t
        self.samples += 1
        if self._warm is not None:   # the structured bank's first window: kept until the filters can start
            self._warm.append((t, np.array(y, dtype=float), np.array(u, dtype=float)))
            if len(self._warm) >= self._n_warm:
                self._flush()
            return
        self._step(t, y, u)

    def _step(self, t, y, u):
        if self.structured is not None:
            rearm(self.diag, self.h)
        k = self.diag.k
        rn, fl = self.diag.evaluate(y)
        self.diag.advance(y, u)
        self.rnorm = rn
        if self.structured is None:
            for i in range(3):
                if fl[i] and self.latch_times[i] is None:
                    self.latch_times[i] = t
                    self.new_latches.append(i + 1)
        elif k >= round(WARMUP / self.h) and any(s is not None for s in self.diag.elevated_steps):
            self._declare(k)   # nothing is declared while the latches of the warm-up may still be let go

    def _declare(self, now):
        """The structured verdict on the latches so far of this run of the filters, at its sample ``now``: what it
        declares by then is declared (a verdict step still ahead, such as X's wait for a V generator, is not yet),
        and stays declared."""
        v = decide(self.diag.latch_steps, self.structured.names, self._confirm, self.diag.elevated_steps)
        for i, k in v["wheels"].items():
            if k <= now and self.latch_times[i - 1] is None:
                self.latch_times[i - 1] = self._t0 + k * self.h
                self.new_latches.append(i)
        for c, k in v["sensors"].items():
            if k <= now:
                self.sensor_times.setdefault(c, self._t0 + k * self.h)

    def _flush(self):
        """Start the structured bank from the state fitted over the first window, then run the window through it."""
        buf, self._warm = self._warm, None
        self._reset_filters(start_state([b[0] for b in buf], [b[1] for b in buf]))
        for tk, yk, uk in buf:
            self._step(tk, yk, uk)

    def _reset_filters(self, y):
        flags, latch = self.diag.flags.copy(), list(self.diag.latch_steps)
        self.diag.reset(y)
        if self.structured is None:   # the wheel flags are the filters' own: kept through a restart
            self.diag.flags[:] = flags
            self.diag.latch_steps = latch

    def _start(self, stamp, y):
        """(Re)start the grid and the filters at this odometry sample; latched flags are kept."""
        self._t0, self._k, self._prev = stamp, 0, None
        if self.structured is not None:   # declared wheels and sensors are kept; the verdict starts again
            self._warm = []
            self._n_warm = start_samples(self.diag.window, self.h)
        else:
            self._reset_filters(y)
        self._sample(stamp, y)
        self._k = 1

    def _advance(self):
        """Diagnose every grid time between the last two odometry samples that the commands allow: up to the
        last odometry stamp when a command stamped at or after it is known, else short of it (the command of that
        instant may still be on its way: it is diagnosed when that command or the next odometry arrives)."""
        (ta, ya), (tb, yb) = self._prev, self._odom
        eps = 1e-9 * self.h
        limit = tb + eps if self._cmds[-1][0] >= tb - eps else tb - eps
        span = tb - ta
        while True:
            t = self._t0 + self._k * self.h
            if t > limit:
                break
            w = min(max((t - ta) / span, 0.0), 1.0)
            self._sample(t, ya + w * (yb - ya))
            self._k += 1

    # -- what /diagnostics shows
    @property
    def started(self):
        return self._t0 is not None

    def take_new_latches(self):
        """Wheels whose flag latched since the last call."""
        out, self.new_latches = self.new_latches, []
        return out

    def statuses(self, now):
        """The :class:`WheelStatus` of each wheel at node-clock time ``now``."""
        c = self.config
        level, message = None, None
        if self._odom_seen is None:
            level, message = STALE, f"waiting for {c.odom_topic}"
        elif now - self._odom_seen > c.stale_timeout:
            level, message = STALE, f"no odometry on {c.odom_topic} for more than {c.stale_timeout:g} s"
        elif not self._cmds:
            level, message = STALE, f"waiting for {c.cmd_topic}"
        elif not self.started:
            level, message = STALE, f"waiting for {c.odom_topic} after the first command"
        elif self._warning is not None and now - self._warning[0] <= c.warn_hold:
            level, message = WARN, self._warning[1]
        elif self._cmd_seen is not None and now - self._cmd_seen > c.stale_timeout:
            level, message = WARN, f"no command on {c.cmd_topic} for more than {c.stale_timeout:g} s; holding the last"
        out = wheel_statuses(self.rnorm[:3], self.latch_times, self.threshold, c.hardware_id, level, message,
                             self.t_last)
        return out + sensor_statuses(self.channels, self.sensor_times, c.hardware_id, level, message, self.t_last)


# ----------------------------------------------------------------------------- rclpy

def ros_environment(environ=None):
    """The environment the PyPI ROS 2 wheels need, or None when ``environ`` already has it.

    The ``ros-<distro>-*`` wheels put their shared libraries in ``<venv>/lib``
    and ``site-packages/ros_*.libs``, which the dynamic loader finds only
    through ``LD_LIBRARY_PATH`` (read once, when a process starts: so a process
    that lacks it has to be started again with it).  A sourced ROS 2
    installation sets it itself (nothing to add).
    """
    environ = dict(os.environ if environ is None else environ)
    dirs = []
    for key in ("purelib", "platlib"):
        sp = Path(sysconfig.get_paths()[key])
        dirs += [str(p) for p in sorted(sp.glob("ros_*.libs")) if p.is_dir()]
    lib = Path(sys.prefix) / "lib"
    if dirs and lib.is_dir():
        dirs.insert(0, str(lib))
    have = [p for p in environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    need = [d for d in dict.fromkeys(dirs) if d not in have]
    if not need:
        return None
    environ["LD_LIBRARY_PATH"] = os.pathsep.join(need + have)
    return environ


def import_rclpy():
    """``rclpy`` and the message modules the node uses, or a :class:`LiveError` with :data:`RCLPY_MISSING`."""
    try:
        import rclpy  # lazy: optional dependency (the ros extra, or a sourced ROS 2)
        from diagnostic_msgs.msg import DiagnosticArray  # noqa: F401  # lazy: as above
        from geometry_msgs.msg import TwistStamped  # noqa: F401  # lazy: as above
        from nav_msgs.msg import Odometry  # noqa: F401  # lazy: as above
        from sensor_msgs.msg import JointState  # noqa: F401  # lazy: as above
        from std_msgs.msg import Float64MultiArray  # noqa: F401  # lazy: as above
    except ImportError as exc:
        first = " ".join(str(exc).split())[:160]
        if importlib.util.find_spec("rclpy") is not None:
            env = ros_environment()
            fix = (f"export LD_LIBRARY_PATH={env['LD_LIBRARY_PATH']} (the fdi command sets it itself)" if env else
                   "source the ROS 2 installation it belongs to")
            raise LiveError(f"rclpy is installed but does not load ({first}); {fix}") from None
        raise LiveError(f"{RCLPY_MISSING} ({first})") from None
    return rclpy


def run_node(config, spec=None, stop=None):
    """Run the ``fdi ros`` node until Ctrl-C, a shutdown (SIGTERM) or ``stop()`` returning True.

    Returns the :class:`LiveDiagnoser` (its ``interrupted`` attribute says whether a Ctrl-C ended it).

    Parameters
    ----------
    config : LiveConfig
    spec : NativeSpec, optional
        Default: :func:`make_spec` of ``config``.
    stop : callable, optional
        Checked at every timer tick.

    Notes
    -----
    rclpy must be initialised (``rclpy.init``) by the caller, who also shuts it down.
    """
    rclpy = import_rclpy()
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # lazy: optional dependency
    from geometry_msgs.msg import TwistStamped  # lazy: as above
    from nav_msgs.msg import Odometry  # lazy: as above
    from rclpy.qos import QoSProfile, ReliabilityPolicy  # lazy: as above
    from sensor_msgs.msg import JointState  # lazy: as above
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # lazy: as above

    config.check()
    spec = make_spec(config) if spec is None else spec
    live = LiveDiagnoser(spec, config)
    node = rclpy.create_node(config.node_name)
    log = node.get_logger()
    clock = node.get_clock()

    def now():
        return clock.now().nanoseconds * 1e-9

    sensor = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)  # matches reliable and best-effort
    diag_pub = node.create_publisher(DiagnosticArray, config.diagnostics_topic, 10)
    res_pub = node.create_publisher(Float64MultiArray, config.residual_topic, 10)
    stop_pub = node.create_publisher(TwistStamped, config.stop_topic, 10) if config.stop_topic else None
    last = {"keys": None, "published": -math.inf, "warned": 0}

    def publish(statuses, t):
        arr = DiagnosticArray()
        arr.header.stamp = clock.now().to_msg()
        for s in statuses:
            st = DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message, hardware_id=s.hardware_id)
            st.values = [KeyValue(key=k, value=v) for k, v in s.values]
            arr.status.append(st)
        diag_pub.publish(arr)
        last["keys"], last["published"] = [s.key() for s in statuses], t

    def update(force=False):
        t = now()
        statuses = live.statuses(t)
        keys = [s.key() for s in statuses]
        if force or keys != last["keys"] or t - last["published"] >= config.publish_period:
            publish(statuses, t)

    def report_warnings():
        for w in live.warnings[last["warned"]:]:
            log.warning(w)
        last["warned"] = len(live.warnings)

    def latched():
        for wheel in live.take_new_latches():
            log.error(f"fault on wheel {wheel} latched at {live.latch_times[wheel - 1]:.3f} s "
                      f"(residual {live.rnorm[wheel - 1]:.3g} > {live.threshold:g})")
            if stop_pub is not None:
                msg = TwistStamped()
                msg.header.stamp = clock.now().to_msg()
                msg.header.frame_id = "base_link"
                stop_pub.publish(msg)

    handled = live.handled_ms = deque(maxlen=100_000)   # the node's time per odometry message [ms]

    def guarded(what, fn, msg):
        try:
            fn(msg)
        except Exception as exc:  # no input may stop the node: one log line and a WARN, the flags kept
            live._warn(now(), f"{what}: a message could not be used ({type(exc).__name__}: "
                       f"{' '.join(str(exc).split())[:200]}); dropped")
        report_warnings()

    def odom_in(msg):
        st = stamp_seconds(msg)
        live.on_odometry(now() if st is None else st, odometry_state(msg), now())

    def on_odom(msg):
        c0 = time.perf_counter()
        guarded(config.odom_topic, odom_in, msg)
        if live.started:
            out = Float64MultiArray()
            out.layout.dim = [MultiArrayDimension(label="wheel", size=3, stride=3)]
            out.data = [float(v) for v in live.rnorm]
            res_pub.publish(out)
        latched()
        update()
        handled.append((time.perf_counter() - c0) * 1e3)

    def on_cmd(msg):
        guarded(config.cmd_topic, lambda m: live.on_command(stamp_seconds(m), command_values(m, config.joints),
                                                            now()), msg)
        update()

    ctype = JointState if config.cmd_type == "JointState" else Float64MultiArray
    node.create_subscription(Odometry, config.odom_topic, on_odom, sensor)
    node.create_subscription(ctype, config.cmd_topic, on_cmd, sensor)

    def tick():
        update()
        if stop is not None and stop():
            raise KeyboardInterrupt

    node.create_timer(min(0.1, config.stale_timeout / 4, config.publish_period), tick)
    log.info(f"diagnosing {config.odom_topic} (nav_msgs/Odometry, twist in the {config.twist_frame} frame) and "
             f"{config.cmd_topic} ({ctype.__name__}) at h = {live.h:g} s, threshold {live.threshold:g}; statuses on "
             f"{config.diagnostics_topic}, residuals on {config.residual_topic}"
             + (f", a zero twist on {config.stop_topic} at a fault" if config.stop_topic else ""))
    update(force=True)
    from rclpy.executors import ExternalShutdownException  # lazy: optional dependency

    live.interrupted = False
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        live.interrupted = True
    except ExternalShutdownException:   # rclpy's own SIGINT/SIGTERM handler shut the context down
        live.interrupted = True
    finally:
        node.destroy_node()
    return live

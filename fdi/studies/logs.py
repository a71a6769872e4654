"""Robot logs: CSV and ROS 2 bags read into one record at the diagnoser's step, and the diagnoser run on them.

Formats
-------
CSV
    A header row, then one row per sample.  By default the columns of ``fdi
    simulate``'s ``run.csv`` (docs/theory.md §6.5): ``time``, the measured
    states ``y_1 .. y_6`` (``X, Y, phi, VX, VY, Vphi``) and the commanded
    torques ``tau1_cmd .. tau3_cmd`` (what a robot's log has); a log with other
    column names is read with a mapping, ``time=t,X=x,Y=y,phi=yaw,VX=vx,VY=vy,
    Vphi=wz,tau1=m1,tau2=m2,tau3=m3`` (``--columns``; unmapped names keep their
    defaults).  If the CSV also has ``fdi simulate``'s true states ``X .. Vphi``
    and applied torques ``tau1 .. tau3`` they are kept (for the record only).
ROS bag (read with the ``rosbags`` package)
    as ``ros2 bag record`` writes it: the bag folder (``metadata.yaml`` with
    sqlite3 ``.db3`` or MCAP storage; a folder whose recording was cut short,
    without ``metadata.yaml``, is read from its one ``.mcap`` or ``.db3``), a
    single ``.mcap`` or ``.db3`` file, or a ROS 1 ``.bag`` (or a folder of
    split ROS 1 ``.bag`` files).  A bag without message definitions (sqlite3
    bags up to Humble) is read with the Humble types.  Odometry as
    ``nav_msgs/msg/Odometry`` on ``odom_topic`` (``/odom``): the pose position
    ``x, y``, the yaw of the orientation quaternion (``atan2(2 (w z + x y),
    1 - 2 (y^2 + z^2))``, unwrapped), and the twist.  By the message's
    convention the twist is in the child (body) frame, so it is rotated to the
    global frame: ``VX = cos(yaw) vx - sin(yaw) vy``, ``VY =
    sin(yaw) vx + cos(yaw) vy``, ``Vphi = angular.z`` (``twist_frame="parent"``
    for a robot that publishes it in the odometry frame).  Wheel commands as
    ``sensor_msgs/msg/JointState`` (``effort``, in the order of ``joints`` when
    given, else the first three) or ``std_msgs/msg/Float64MultiArray`` (``data``)
    on ``cmd_topic`` (``/wheel_commands``).  Times are the messages' header
    stamps (the bag's receive time when a message has none or it is zero).

Resampling
----------
The record is put on the diagnoser's grid ``t_k = t_0 + k h`` (``step``,
default 1 ms) from the first time both states and commands are known to the
last state: states by linear interpolation, commands by zero-order hold (the
last command at or before ``t_k``: what the motors were applying).  A CSV
already on that grid is taken as it is (no interpolation: a ``run.csv``
round-trips exactly).

Refused, with one line naming the file, the row or time and what was expected
(:class:`LogError`), before anything is written: a missing column or topic
(the line lists the bag's topics and their types), a bag that cannot be read
(corrupt, truncated, not a bag), a topic of the wrong type or without
messages, a message that cannot be decoded, non-numeric or NaN/Inf values, times that do not increase, and a gap longer
than ``max_gap`` (5) times the log's own median sample period (or, when the log
is on the step, than ``max_gap`` steps).
"""

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..evaluation import fault_step, summarize
from ..exceptions import FDIError
from ..fmi.codegen import design_spec
from ..model import STATE_NAMES
from ..severity import estimate_severity
from ..simulation import sensor_summary
from ..structured import SENSOR_CONFIRM, decide
from .live import rearm, start_samples, start_state, structured_design, structured_diagnoser, wheel_statuses
from .plotting import plot_residuals, pyplot
from .report import json_default, write_csv

__all__ = ["LogError", "RobotLog", "read_log", "read_csv_log", "read_bag", "write_bag", "parse_columns",
           "resample", "Diagnosis", "diagnose_log", "write_diagnosis", "write_diagnosis_bag", "LOG_FIELDS",
           "DEFAULT_COLUMNS", "BAG_SUFFIXES"]

#: The fields a log provides: time, the six measured states and the three commanded torques.
LOG_FIELDS = ("time",) + STATE_NAMES + ("tau1", "tau2", "tau3")
#: Default CSV column of each field (``fdi simulate``'s run.csv).
DEFAULT_COLUMNS = {"time": "time", **{n: f"y_{i + 1}" for i, n in enumerate(STATE_NAMES)},
                   "tau1": "tau1_cmd", "tau2": "tau2_cmd", "tau3": "tau3_cmd"}


#: File suffixes read as bags (a folder is a bag too).
BAG_SUFFIXES = (".mcap", ".db3", ".bag")


class LogError(FDIError, ValueError):
    """A log that cannot be read or used; the message names the file, where, and what was expected."""


@dataclass
class RobotLog:
    """A log on a uniform grid.

    Attributes
    ----------
    t : ndarray (N,)
        ``t_0 + k h`` [s].
    y : ndarray (N, 6)
        Measured states ``X, Y, phi, VX, VY, Vphi``.
    u : ndarray (N, 3)
        Commanded torques, ``u_k`` held over ``[t_k, t_k+1)``.
    h : float
    source : str
    method : str
        How it was put on the grid.
    x_true, u_applied : ndarray or None
        True states and applied torques when the log has them (``fdi simulate``'s run.csv).
    meta : dict
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    h: float
    source: str
    method: str
    x_true: np.ndarray = None
    u_applied: np.ndarray = None
    meta: dict = field(default_factory=dict)

    @property
    def n(self):
        return self.t.size

    @property
    def duration(self):
        return float(self.t[-1] - self.t[0])

    def describe(self):
        return {"source": self.source, "samples": int(self.n), "step": self.h, "t0": float(self.t[0]),
                "duration": self.duration, "method": self.method, **self.meta}


def parse_columns(spec):
    """``"X=x,Y=y,tau1=m1"`` -> ``{"X": "x", ...}``; the keys must be fields of :data:`LOG_FIELDS`."""
    if spec is None or (isinstance(spec, dict) and not spec):
        return {}
    if isinstance(spec, dict):
        items = list(spec.items())
    else:
        items = []
        for part in str(spec).split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise LogError(f"--columns: {part!r} is not FIELD=COLUMN; expected e.g. X=x,VX=vx,tau1=m1")
            k, v = (s.strip() for s in part.split("=", 1))
            items.append((k, v))
    out = {}
    for k, v in items:
        if k not in LOG_FIELDS:
            raise LogError(f"--columns: unknown field {k!r}; expected one of {', '.join(LOG_FIELDS)}")
        if not v:
            raise LogError(f"--columns: field {k} has an empty column name")
        out[k] = v
    return out


def _check_times(where, t, max_gap, step=None):
    """Strictly increasing times without gaps; returns the median period."""
    if t.size < 2:
        raise LogError(f"{where}: {t.size} sample(s); expected a record of at least 2")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        raise LogError(f"{where}: time does not increase at sample {k + 1} ({t[k]:.6g} s -> {t[k + 1]:.6g} s); "
                       "expected strictly increasing times")
    period = float(np.median(dt))
    ref = step if step is not None and abs(period - step) <= 1e-6 * step else period
    gaps = np.flatnonzero(dt > max_gap * ref)
    if gaps.size:
        k = int(gaps[0])
        raise LogError(f"{where}: a gap of {dt[k]:.6g} s from {t[k]:.6g} s to {t[k + 1]:.6g} s, longer than "
                       f"{max_gap:g} x the sample period {ref:.6g} s; expected no gap (split the log there)")
    return period


def _check_finite(where, names, data, t):
    bad = ~np.isfinite(data)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise LogError(f"{where}: {names[j]} is {data[k, j]} at sample {k} (t = {t[k]:.6g} s); expected finite "
                       f"numbers ({int(bad.any(axis=1).sum())} bad rows)")


def resample(t_s, y, t_c, u, step, where="log"):
    """States (linear interpolation) and commands (zero-order hold) on ``t_0 + k step``.

    ``t_0`` is the first time at which both are known; the grid ends at the last state sample.
    """
    t0 = max(float(t_s[0]), float(t_c[0]))
    t1 = float(t_s[-1])
    N = int(math.floor((t1 - t0) / step + 1e-9)) + 1
    if N < 2:
        raise LogError(f"{where}: states and commands overlap for {max(t1 - t0, 0):.6g} s only; expected a common "
                       "stretch of at least two steps")
    t = t0 + np.arange(N) * step
    yy = np.column_stack([np.interp(t, t_s, y[:, j]) for j in range(y.shape[1])])
    idx = np.searchsorted(t_c, t + 1e-9 * step, side="right") - 1
    return t, yy, u[np.clip(idx, 0, None)]


def read_csv_log(path, step=None, columns=None, max_gap=5.0):
    """Read a CSV log (see the module docstring).

    Parameters
    ----------
    path : str or Path
    step : float, optional
        Diagnoser step [s]; default: the log's own period if uniform, else 1 ms.
    columns : dict or str, optional
        ``{field: column}`` overrides of :data:`DEFAULT_COLUMNS`.
    max_gap : float
        Longest gap, in sample periods.

    Returns
    -------
    RobotLog
    """
    path = Path(path)
    where = f"log {path.name}"
    mapping = dict(DEFAULT_COLUMNS, **parse_columns(columns))
    with open(path, newline="") as fh:
        header = fh.readline()
    names = [c.strip() for c in header.strip().split(",")]
    if not header.strip() or len(names) < 2:
        raise LogError(f"{where}: no header row; expected the column names ({', '.join(mapping.values())})")
    missing = [f"{c} ({f})" for f, c in mapping.items() if c not in names]
    if missing:
        raise LogError(f"{where}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}; it has "
                       f"{', '.join(names[:20])}{' ...' if len(names) > 20 else ''} (map yours with --columns "
                       "X=x,VX=vx,tau1=m1,...)")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise LogError(f"{where}: a value is not a number ({exc}); expected numeric columns") from None
    if data.shape[1] != len(names):
        raise LogError(f"{where}: rows have {data.shape[1]} values for {len(names)} columns")
    col = {n: j for j, n in enumerate(names)}
    t = data[:, col[mapping["time"]]]
    use = [mapping[f] for f in LOG_FIELDS]
    block = data[:, [col[c] for c in use]]
    _check_finite(where, [f"column {c} ({f})" for f, c in zip(LOG_FIELDS, use)], block, np.nan_to_num(t))
    period = _check_times(where, t, max_gap, step)
    y = block[:, 1:7]
    u = block[:, 7:10]
    truth = [n for n in STATE_NAMES if n in col and n not in use]
    applied = [n for n in ("tau1", "tau2", "tau3") if n in col and n not in use]
    x_true = data[:, [col[n] for n in STATE_NAMES]] if len(truth) == 6 else None
    u_app = data[:, [col[n] for n in ("tau1", "tau2", "tau3")]] if len(applied) == 3 else None
    uniform = np.allclose(np.diff(t), period, rtol=1e-6, atol=0)
    h = float(step) if step is not None else (float(f"{period:.9g}") if uniform else 1e-3)
    on_grid = np.allclose(np.diff(t), h, rtol=1e-6, atol=0)
    if on_grid:
        tt = t[0] + np.arange(t.size) * h
        method = "as logged (already on the step)"
    else:
        y0 = y
        tt, y, u = resample(t, y0, t, u, h, where)
        if x_true is not None:
            x_true = np.column_stack([np.interp(tt, t, x_true[:, j]) for j in range(6)])
        if u_app is not None:
            u_app = resample(t, y0, t, u_app, h, where)[2]
        method = f"resampled from a {period:.6g} s period: states linearly interpolated, commands held"
    return RobotLog(tt, y, u, h, str(path), method, x_true, u_app,
                    {"format": "csv", "columns": {f: mapping[f] for f in LOG_FIELDS}})


def _yaw(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(msg, fallback_ns):
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is not None and (st.sec or st.nanosec):
        return st.sec + 1e-9 * st.nanosec
    return 1e-9 * fallback_ns


def _bag_files(path):
    """What to open for ``path``: ``([paths], is_ros2)``, or a :class:`LogError` naming what the folder lacks."""
    where = f"bag {path.name}"
    if not path.is_dir():
        if path.suffix not in BAG_SUFFIXES:
            raise LogError(f"{where}: unknown bag format {path.suffix!r}; expected a rosbag2 folder, a .mcap, "
                           "a .db3 or a ROS 1 .bag")
        return [path], path.suffix != ".bag"
    if (path / "metadata.yaml").is_file():
        return [path], True
    found = {suf: sorted(path.glob("*" + suf)) for suf in BAG_SUFFIXES}
    if found[".bag"] and not (found[".mcap"] or found[".db3"]):
        return found[".bag"], False
    files = found[".mcap"] + found[".db3"]
    if len(files) == 1:
        return files, True
    if not files:
        raise LogError(f"{where}: a folder without metadata.yaml, .mcap, .db3 or .bag files; expected a bag "
                       "folder as ros2 bag record writes it")
    raise LogError(f"{where}: no metadata.yaml and {len(files)} storage files ({', '.join(f.name for f in files)}); "
                   "expected the folder's metadata.yaml, or one file given by name")


def _open_bag(path, where):
    """An open ``rosbags`` :class:`~rosbags.highlevel.AnyReader` of ``path``, every failure one :class:`LogError`."""
    from rosbags.highlevel import AnyReader  # lazy: optional dependency, only for bags
    from rosbags.rosbag2 import Reader as Reader2  # lazy: as above
    from rosbags.typesys import Stores, get_typestore  # lazy: as above

    files, ros2 = _bag_files(path)
    try:
        reader = AnyReader(files, default_typestore=get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC))
        if ros2 and not reader.is2:  # a rosbag2 folder named like a ROS 1 file (run.bag/): AnyReader goes by suffix
            reader.is2, reader.readers = True, [Reader2(files[0])]
        reader.open()
    except Exception as exc:  # rosbags raises many kinds (reader, YAML, sqlite, MCAP, type errors): each one line
        msg = " ".join(str(exc).split()) or type(exc).__name__
        kind = "ROS 2 bag (rosbag2 folder, .mcap or .db3)" if ros2 else "ROS 1 bag"
        raise LogError(f"{where}: cannot be read as a {kind} ({msg})") from None
    return reader


def _topic_list(conns):
    types = {}
    for c in conns:
        types.setdefault(c.topic, set()).add(c.msgtype)
    return ", ".join(f"{t} ({', '.join(sorted(types[t]))})" for t in sorted(types)) or "no topics"


def read_bag(path, step=1e-3, odom_topic="/odom", cmd_topic="/wheel_commands", joints=None, twist_frame="child",
             max_gap=5.0):
    """Read a ROS bag (see the module docstring) into a :class:`RobotLog` at ``step``.

    Parameters
    ----------
    path : str or Path
        A rosbag2 folder, a ``.mcap`` or ``.db3`` file, or a ROS 1 ``.bag``.
    step : float or "own"
        Diagnoser step [s] (1 ms, the default design's); ``"own"``: the odometry's own (median) period, so each
        sample is a measured one (what ``fdi calibrate`` uses: a finer step interpolates between measurements,
        which hides their noise; docs/calibration.md, "Logs at their own rate").
    odom_topic, cmd_topic : str
        ``nav_msgs/msg/Odometry`` and wheel-command topics.
    joints : sequence of str, optional
        JointState names of wheels 1, 2, 3 (default: the first three efforts).
    twist_frame : {"child", "parent"}
        Frame of the odometry twist.
    max_gap : float
        Longest gap, in sample periods.

    Returns
    -------
    RobotLog

    Raises
    ------
    LogError
        Every failure, in one line naming the bag and what was expected.
    """
    path = Path(path)
    where = f"bag {path.name}"
    if twist_frame not in ("child", "parent"):
        raise LogError(f"twist frame must be 'child' or 'parent'; got {twist_frame!r}")
    if not path.exists():
        raise LogError(f"{where}: no such file or folder ({path})")
    reader = _open_bag(path, where)
    try:
        conns = {}
        for c in reader.connections:
            conns.setdefault(c.topic, []).append(c)
        wanted = ((odom_topic, "odometry", ("nav_msgs/msg/Odometry",)),
                  (cmd_topic, "wheel commands", ("sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray")))
        for topic, what, types in wanted:
            if topic not in conns:
                raise LogError(f"{where}: no topic {topic} for the {what} ({' or '.join(types)}); it has "
                               f"{_topic_list(reader.connections)} (choose with --odom-topic/--cmd-topic)")
            for c in conns[topic]:
                if c.msgtype not in types:
                    raise LogError(f"{where}: topic {topic} carries {c.msgtype}; expected {' or '.join(types)}")
        ocs, ccs = conns[odom_topic], conns[cmd_topic]
        cc = ccs[0]
        ts, rows, tc, cmds = [], [], [], []
        messages = reader.messages(connections=ocs + ccs)
        while True:
            try:
                conn, stamp, raw = next(messages)
                msg = reader.deserialize(raw, conn.msgtype)
            except StopIteration:
                break
            except Exception as exc:  # a truncated or corrupt chunk, a message that does not decode: one line
                msg = " ".join(str(exc).split()) or type(exc).__name__
                n = len(ts) + len(tc)
                raise LogError(f"{where}: cannot read message {n + 1} ({msg}); expected a complete bag "
                               f"({n} messages read before it)") from None
            if conn.topic == odom_topic:
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                tw = msg.twist.twist
                ts.append(_stamp(msg, stamp))
                rows.append([p.x, p.y, _yaw(q), tw.linear.x, tw.linear.y, tw.angular.z])
            else:
                if conn.msgtype == "sensor_msgs/msg/JointState":
                    eff = np.asarray(msg.effort, float)
                    if joints:
                        try:
                            eff = eff[[list(msg.name).index(j) for j in joints]]
                        except ValueError:
                            raise LogError(f"{where}: a JointState on {cmd_topic} lacks one of the joints "
                                           f"{', '.join(joints)}; it names {', '.join(msg.name)}") from None
                else:
                    eff = np.asarray(msg.data, float)
                if eff.size < 3:
                    raise LogError(f"{where}: a command on {cmd_topic} at {_stamp(msg, stamp):.6g} s has {eff.size} "
                                   "values; expected 3 wheel torques")
                tc.append(_stamp(msg, stamp))
                cmds.append(eff[:3])
    finally:
        reader.close()
    for topic, arr in ((odom_topic, ts), (cmd_topic, tc)):
        if len(arr) < 2:
            raise LogError(f"{where}: topic {topic} has {len(arr)} message(s); expected a record")
    ts, tc = np.asarray(ts), np.asarray(tc)
    so, sc = np.argsort(ts, kind="stable"), np.argsort(tc, kind="stable")
    ts, st = ts[so], np.asarray(rows, float)[so]
    tc, cm = tc[sc], np.asarray(cmds, float)[sc]
    _check_finite(f"{where} {odom_topic}", list(STATE_NAMES), st, ts)
    _check_finite(f"{where} {cmd_topic}", ["tau1", "tau2", "tau3"], cm, tc)
    period = _check_times(f"{where} {odom_topic}", ts, max_gap)
    _check_times(f"{where} {cmd_topic}", tc, max_gap)
    step = float(f"{period:.6g}") if step == "own" else float(step)
    st[:, 2] = np.unwrap(st[:, 2])
    if twist_frame == "child":
        c, s = np.cos(st[:, 2]), np.sin(st[:, 2])
        vx, vy = st[:, 3].copy(), st[:, 4].copy()
        st[:, 3], st[:, 4] = c * vx - s * vy, s * vx + c * vy
    t, y, u = resample(ts, st, tc, cm, step, where)
    frame = ("twist rotated from the child (body) frame to the global frame" if twist_frame == "child"
             else "twist taken as given in the odometry frame")
    return RobotLog(t, y, u, float(step), str(path),
                    f"resampled to {step:g} s ({'the odometry period' if abs(step - period) <= 1e-6 * period else 'given'}"
                    "): states linearly interpolated, commands held (zero-order hold); " + frame, None, None,
                    {"format": "rosbag2" if reader.is2 else "rosbag1", "odom_topic": odom_topic, "cmd_topic": cmd_topic,
                     "cmd_type": cc.msgtype, "twist_frame": twist_frame, "odom_messages": int(ts.size),
                     "cmd_messages": int(tc.size)})


def read_log(path, step=None, columns=None, odom_topic="/odom", cmd_topic="/wheel_commands", joints=None,
             twist_frame="child", max_gap=5.0):
    """A CSV (``.csv``) or a ROS bag (rosbag2 folder, ``.mcap``, ``.db3``, ROS 1 ``.bag``) as a :class:`RobotLog`.

    ``step``: the diagnoser's step; None: a CSV's own uniform step (else 1 ms), 1 ms for a bag; ``"own"``: the
    log's own sample period (a CSV's median one, a bag's odometry's)."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"log {path}: no such file or folder")
    if path.is_dir() or path.suffix in BAG_SUFFIXES:
        return read_bag(path, 1e-3 if step is None else step, odom_topic, cmd_topic, joints, twist_frame, max_gap)
    if path.suffix.lower() in (".csv", ".txt"):
        return read_csv_log(path, None if step == "own" else step, columns, max_gap)
    raise LogError(f"log {path.name}: unknown format {path.suffix!r}; expected a .csv file or a ROS bag "
                   "(rosbag2 folder, .mcap, .db3 or ROS 1 .bag)")


def _ros_time(t):
    sec = int(math.floor(t))
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return sec, ns


def write_bag(path, t, y, u, odom_topic="/odom", cmd_topic="/wheel_commands", cmd_type="JointState", storage="mcap",
              twist_frame="child", joints=("wheel1", "wheel2", "wheel3"), t_cmd=None):
    """Write states and commands as a ROS 2 bag (the inverse of :func:`read_bag`), e.g. to export a run.

    ``storage``: ``"mcap"`` or ``"sqlite3"`` (a rosbag2 folder), or ``"ros1"`` (a
    ROS 1 ``.bag`` file).  Odometry (one message per row of ``y`` at ``t``) carries the pose and the
    twist (in the child frame unless ``twist_frame="parent"``); commands (one
    per row of ``u``, at ``t_cmd``, default ``t``) are ``JointState`` efforts or
    ``Float64MultiArray`` data (``cmd_type="Float64MultiArray"``).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer  # lazy: optional dependency, only for bags
    from rosbags.typesys import Stores, get_typestore  # lazy: as above

    if storage not in ("mcap", "sqlite3", "ros1"):
        raise LogError(f"write_bag: storage {storage!r}; expected mcap, sqlite3 or ros1")
    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pose, PoseC = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
    Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Twist, TwistC, V3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"], T[
        "geometry_msgs/msg/Vector3"]
    Odom = T["nav_msgs/msg/Odometry"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    ctype = "sensor_msgs/msg/JointState" if cmd_type == "JointState" else "std_msgs/msg/Float64MultiArray"
    t, y, u = np.asarray(t, float), np.asarray(y, float), np.asarray(u, float)
    tc = t if t_cmd is None else np.asarray(t_cmd, float)
    if tc.size != u.shape[0]:
        raise LogError(f"write_bag: {u.shape[0]} commands for {tc.size} command times")
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1  # lazy: optional dependency, only for bags
        writer, serialize = Writer1(Path(path)), ts.serialize_ros1
    else:
        writer, serialize = Writer(Path(path), version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer as w:
        co = w.add_connection(odom_topic, Odom.__msgtype__, typestore=ts)
        cc = w.add_connection(cmd_topic, ctype, typestore=ts)
        for k in range(t.size):
            sec, ns = _ros_time(t[k])
            hdr = Header(stamp=Time(sec=sec, nanosec=ns), frame_id="odom", **({"seq": k} if ros1 else {}))
            X, Y, phi, VX, VY, Vp = y[k]
            if twist_frame == "child":
                c, s = math.cos(phi), math.sin(phi)
                vx, vy = c * VX + s * VY, -s * VX + c * VY
            else:
                vx, vy = VX, VY
            msg = Odom(header=hdr, child_frame_id="base_link",
                       pose=PoseC(pose=Pose(position=Point(x=X, y=Y, z=0.0),
                                            orientation=Quat(x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2))),
                                  covariance=np.zeros(36)),
                       twist=TwistC(twist=Twist(linear=V3(x=vx, y=vy, z=0.0), angular=V3(x=0.0, y=0.0, z=Vp)),
                                    covariance=np.zeros(36)))
            w.write(co, sec * 1_000_000_000 + ns, serialize(msg, Odom.__msgtype__))
        for k in range(tc.size):
            sec, ns = _ros_time(tc[k])
            if ctype == "sensor_msgs/msg/JointState":
                hdr = Header(stamp=Time(sec=sec, nanosec=ns), frame_id="", **({"seq": k} if ros1 else {}))
                cm = T[ctype](header=hdr, name=list(joints),
                              position=np.zeros(3), velocity=np.zeros(3), effort=np.asarray(u[k], float))
            else:
                cm = T[ctype](layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                              data=np.asarray(u[k], float))
            w.write(cc, sec * 1_000_000_000 + ns, serialize(cm, ctype))
    return Path(path)


# ----------------------------------------------------------------------------- the diagnoser on a log

@dataclass
class Diagnosis:
    """The diagnoser run offline on a log: ``rnorm`` (N, 3), ``flags`` (N, 3), ``latch_steps`` and the summary."""

    log: RobotLog
    rnorm: np.ndarray
    flags: np.ndarray
    latch_steps: list
    summary: dict
    threshold: float
    window: float
    design_source: str

    def columns(self):
        """The columns of ``fdi simulate``'s run.csv; true states and applied torques NaN when the log has none."""
        lg = self.log
        N = lg.n
        x = lg.x_true if lg.x_true is not None else np.full((N, 6), np.nan)
        ua = lg.u_applied if lg.u_applied is not None else np.full((N, 3), np.nan)
        names = (["time"] + list(STATE_NAMES) + [f"y_{i + 1}" for i in range(6)]
                 + ["tau1_cmd", "tau2_cmd", "tau3_cmd", "tau1", "tau2", "tau3", "r1", "r2", "r3",
                    "fault1", "fault2", "fault3"])
        data = np.column_stack([lg.t, x, lg.y, lg.u, ua, self.rnorm, self.flags.astype(float)])
        return names, data


def diagnose_log(log, design=None, window=None, threshold=None, faults=None, x0=None, scheme=None,
                 sensor_isolation=False):
    """Run the diagnoser offline on a log, sample by sample (the spec's online diagnoser: the body-frame
    :class:`fdi.decoupling.MovingOnlineDiagnoser` for a decoupled design, :class:`fdi.evaluation.OnlineDiagnoser`
    for a fixed one).

    Parameters
    ----------
    log : RobotLog
    design : str or Path, optional
        A design export of either scheme (``fdi design --json`` or ``fdi calibrate``'s ``design.json``, read with
        :func:`fdi.fmi.codegen.load_design` at the log's step: its continuous generators are discretised there).
        Default: the default design of ``scheme``.
    window, threshold : float, optional
        Default: the design file's (``fdi calibrate`` writes them), else 0.1 s and 8e-4.
    faults : sequence of Fault, optional
        Known faults (for the summary's bookkeeping); default: none known, so every flag counts as an alarm.
    x0 : array_like, optional
        Initial estimate (default: the log's first measured state: a log starts mid-motion, and the filters start
        there).
    scheme : {"decoupled", "fixed"}, optional
        Without ``design``: the default body-frame bank (``"decoupled"``, the default: it holds while the robot
        moves) or the bank fixed at the paper's point.  With ``design``: checked against the file's scheme.
    sensor_isolation : bool
        Run the structured bank of :mod:`fdi.structured` on the design's model instead of the wheel bank alone: a
        failing sensor is named (``sensor_faults``) and never reported as a wheel; ``flagged`` and ``latch_times``
        are then the wheels declared.
    """
    spec, source = design_spec(design, log.h, window, threshold, scheme, error=LogError)
    window, threshold = spec.window, spec.threshold
    spec.x0 = np.array(log.y[0] if x0 is None else x0, dtype=float)
    structured = structured_design(spec, log.h) if sensor_isolation else None
    if structured is not None and x0 is None:
        n = min(log.n, start_samples(window, log.h))
        spec.x0 = start_state(log.t[:n], log.y[:n])
    diag = spec.diagnoser() if structured is None else structured_diagnoser(structured, spec, log.h)
    N = log.n
    RN = np.zeros((N, len(diag.generators)))
    for k in range(N):
        if structured is not None:
            rearm(diag, log.h)
        RN[k] = diag.evaluate(log.y[k])[0]
        diag.advance(log.y[k], log.u[k])
    t0 = float(log.t[0])
    verdict = None
    if structured is None:
        latch = list(diag.latch_steps)
    else:
        verdict = decide(diag.latch_steps, structured.names, fault_step(SENSOR_CONFIRM, log.h), diag.elevated_steps)
        latch = [verdict["wheels"].get(i) for i in (1, 2, 3)]
    FL = np.zeros((N, 3), dtype=bool)
    for i, k in enumerate(latch):
        if k is not None:
            FL[k:, i] = True
    faults = tuple(faults or ())
    s = summarize([None if k is None else t0 + k * log.h for k in latch], faults, False, wrong_flag_horizon=1.0)
    kf = None if not faults else int(np.searchsorted(log.t, min(f.time for f in faults) - 1e-9 * log.h))
    s["peak_pre_fault"] = RN[:kf, :3].max(axis=0).tolist() if kf is None or kf > 0 else [0.0] * 3
    s["peak_post_fault"] = RN[kf:, :3].max(axis=0).tolist() if kf is not None else [0.0] * 3
    s["stop_time"] = None
    s["flagged"] = [i + 1 for i in range(3) if latch[i] is not None]
    s["severity"] = {str(w): e.as_dict() for w, e in
                     estimate_severity(diag, log.y, log.u, latch, log.h, t0=t0).items()}
    if verdict is not None:
        s.update(sensor_summary(verdict, structured.names, diag.latch_steps, RN.max(axis=0, initial=0.0), log.h, t0))
    s["log"] = log.describe()
    s["design"] = {"source": source, "scheme": spec.scheme, "window": window, "threshold": threshold, "h": log.h,
                   "sensor_isolation": verdict is not None}
    s["scheme"] = spec.scheme
    s["engine"] = "diagnose"
    return Diagnosis(log, RN[:, :3].copy(), FL, latch, s, threshold, window, source)


def _atomic(path, write):
    """Write ``path`` through a temporary file in the same folder, then rename it into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_diagnosis_bag(diag, path, hardware_id="omnirobot", status_period=1.0, residual_period=0.01,
                        diagnostics_topic="/diagnostics", residual_topic="/fdi/residuals"):
    """The diagnosis as ``fdi ros`` would have published it, as one MCAP file (Foxglove, ``ros2 bag``, rosbags).

    ``diagnostic_msgs/msg/DiagnosticArray`` on ``diagnostics_topic``: one
    status per wheel (``fdi: wheel N``, OK or ERROR, key-values ``residual``,
    ``threshold``, ``latch_time``, ``sample_time``; see
    :func:`fdi.studies.live.wheel_statuses`), every ``status_period`` seconds
    of log time and at once when a flag latches; ``std_msgs/msg/Float64MultiArray``
    of the three residual norms on ``residual_topic`` every ``residual_period``
    seconds.  Message times are the log's.  Written whole (temp folder, then the
    ``.mcap`` renamed into place).

    Parameters
    ----------
    diag : Diagnosis
    path : str or Path
        The ``.mcap`` file to write.
    hardware_id : str
    status_period, residual_period : float
        Seconds of log time between two DiagnosticArrays / residual messages.
    diagnostics_topic, residual_topic : str

    Returns
    -------
    Path
    """
    from rosbags.rosbag2 import StoragePlugin, Writer  # lazy: optional dependency, only for bags
    from rosbags.typesys import Stores, get_typestore  # lazy: as above

    path = Path(path)
    if path.suffix != ".mcap":
        raise LogError(f"diagnosis bag {path.name}: expected a .mcap file name")
    for name, v in (("status_period", status_period), ("residual_period", residual_period)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise LogError(f"diagnosis bag: {name} must be a positive number of seconds; got {v!r}")
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Array, Status, KV = (T["diagnostic_msgs/msg/DiagnosticArray"], T["diagnostic_msgs/msg/DiagnosticStatus"],
                         T["diagnostic_msgs/msg/KeyValue"])
    F64, Layout, Dim = (T["std_msgs/msg/Float64MultiArray"], T["std_msgs/msg/MultiArrayLayout"],
                        T["std_msgs/msg/MultiArrayDimension"])
    lg = diag.log
    t, h = lg.t, lg.h
    lt = [None if k is None else float(t[0] + k * h) for k in diag.latch_steps]
    events = []                                   # (time, order, connection index, message)
    last, latched = -math.inf, [False] * 3
    for k in range(lg.n):
        now = [lt[i] is not None and k >= diag.latch_steps[i] for i in range(3)]
        if now != latched or t[k] - last >= status_period - 1e-9 * h:
            sts = wheel_statuses(diag.rnorm[k], [lt[i] if now[i] else None for i in range(3)], diag.threshold,
                                 hardware_id, sample_time=float(t[k]))
            sec, ns = _ros_time(float(t[k]))
            msg = Array(header=Header(stamp=Time(sec=sec, nanosec=ns), frame_id=""),
                        status=[Status(level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
                                       values=[KV(key=a, value=b) for a, b in s.values]) for s in sts])
            events.append((sec * 1_000_000_000 + ns, 0, 0, ts.serialize_cdr(msg, Array.__msgtype__)))
            last, latched = float(t[k]), now
    every = max(1, int(round(residual_period / h)))
    layout = Layout(dim=[Dim(label="wheel", size=3, stride=3)], data_offset=0)
    for k in range(0, lg.n, every):
        sec, ns = _ros_time(float(t[k]))
        msg = F64(layout=layout, data=np.asarray(diag.rnorm[k], float))
        events.append((sec * 1_000_000_000 + ns, 1, 1, ts.serialize_cdr(msg, F64.__msgtype__)))
    events.sort(key=lambda e: (e[0], e[1]))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="." + path.stem + ".", dir=path.parent))
    try:
        folder = tmp / path.stem
        with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = [w.add_connection(diagnostics_topic, Array.__msgtype__, typestore=ts),
                     w.add_connection(residual_topic, F64.__msgtype__, typestore=ts)]
            for stamp, _, c, raw in events:
                w.write(conns[c], stamp, raw)
        os.replace(folder / (path.stem + ".mcap"), path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def write_diagnosis(diag, outdir, plot=True, bag=False):
    """``summary.json``, ``run.csv`` and ``residuals.png`` of a diagnosis, each written whole (temp file + rename);
    with ``bag``, also ``diagnosis.mcap`` (:func:`write_diagnosis_bag`)."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    names, data = diag.columns()
    _atomic(outdir / "run.csv", lambda p: write_csv(p, names, data))
    if bag:
        write_diagnosis_bag(diag, outdir / "diagnosis.mcap")
    if plot:
        lt = [diag.summary["latch_times"][str(i + 1)] for i in range(3)]

        def png(p):
            fig = plot_residuals(diag.log.t, diag.rnorm, diag.threshold, None, fault_time=diag.summary["fault_time"],
                                 latch_times=lt, title=f"diagnoser on {Path(diag.log.source).name}")
            fig.savefig(p, dpi=110, format="png")
            pyplot().close(fig)
        _atomic(outdir / "residuals.png", png)
    _atomic(outdir / "summary.json",
            lambda p: Path(p).write_text(json.dumps(diag.summary, indent=2, default=json_default) + "\n"))
    return outdir

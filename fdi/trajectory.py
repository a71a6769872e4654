"""Reference trajectories, inverse dynamics, feasibility and a tracking controller.

A trajectory gives the reference pose ``(X, Y, phi)`` and its first and second
time derivatives, analytically, for any ``t >= 0``::

    pos, vel, acc = Circle(radius=0.2, speed=0.05).sample(t)     # each (N, 3)

Every trajectory starts at ``t = 0`` and the robot starts on it:
``initial_state()`` is ``[pos(0), vel(0)]``.  The heading ``phi`` is never
wrapped: a robot that turns twice has ``phi = 4 pi``.

Kinds (registry :data:`TRAJECTORIES`, factory :func:`make_trajectory`):

=============  =====================================================================
``line``       :class:`Line`: constant velocity in any direction; the paper's
               run is ``Line(speed=0.0201715)``.
``circle``     :class:`Circle`: constant path speed on a circle.
``figure8``    :class:`FigureEight`: lemniscate of Gerono.
``spin``       :class:`Spin`: rotation in place.
``waypoints``  :class:`Waypoints`: straight segments, smooth stop at every point.
``recorded``   :class:`Recorded`: cubic spline through recorded ``t, X, Y, phi``.
=============  =====================================================================

The model (:mod:`fdi.model`) is affine in the torques: the velocity rows read
``vdot = f0(x) + Bv(phi) u`` with the drift ``f0 = (a2 VX - a4 VY Vphi,
a4 VX Vphi + a2 VY, -b2 Vphi)`` and ``Bv`` invertible at every heading, so a
reference is followed exactly by ``u = Bv(phi)^-1 (acc - f0(pos, vel))``
(:func:`required_torques`), and :func:`check_feasible` refuses a reference
whose torques exceed the usable part of the limit before anything is run.
:class:`TrackingController` follows a reference with the same map: the drift
cancelled at the *reference* velocity (feedforward) and a PD correction of the
measured pose error, mapped to torques by ``Bv(phi)^-1`` at the measured heading
(gains per axis: :func:`tracking_gains`); its arithmetic is the compiled
:func:`track_command`, which the Numba engine can call from inside its loop.

Torque budget with viscous friction only (Table I): holding a speed ``v`` needs
``4.96 v`` N m on the most loaded wheel when travelling along the body x axis
(``4.29 v`` at best, 30 degrees off it), spinning at ``r`` rad/s needs
``0.818 r`` N m on every wheel.  With 0.5 N m per wheel and 80 % of it
reserved for the reference that is about 0.08 m/s and 0.49 rad/s.
"""

import csv
from dataclasses import MISSING, dataclass, field, fields, replace
from math import cos, pi, sin, sqrt
from typing import ClassVar

import numpy as np

from ._checks import finite_scalar
from ._jit import kernel
from .exceptions import ScenarioError
from .model import RobotParams

__all__ = ["Line", "Circle", "FigureEight", "Spin", "Waypoints", "Recorded", "TRAJECTORIES",
           "make_trajectory", "required_torques", "check_feasible", "max_speed", "sample_reference",
           "TrackingController", "STOP_MODES", "stop_reference", "track_command", "hold_command",
           "inverse_torques", "wrap_angle", "tracking_gains"]

SQRT3 = sqrt(3.0)
TWO_PI = 2.0 * pi

#: Stop modes after isolation: drive to rest with the tracking law, or cut the torques.
STOP_MODES = ("hold", "zero-torque")


# ----------------------------------------------------------------------------- helpers

def _wrap(a):
    """Angles wrapped to ``(-pi, pi]`` (array version of :func:`wrap_angle`)."""
    return pi - np.mod(pi - a, TWO_PI)


def _times(t):
    arr = np.atleast_1d(np.asarray(t, dtype=float))
    if arr.ndim != 1:
        raise ScenarioError(f"sample times must be a 1-D array; got an array with {arr.ndim} dimensions")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError("sample times have non-finite entries (NaN or Inf); expected finite numbers")
    return arr


def _heading(kind, value, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, str) and value.strip().lower() == "tangent":
        return "tangent"
    try:
        return finite_scalar(f"{kind} heading", value)
    except ScenarioError:
        raise ScenarioError(f"{kind} heading must be a number [rad] or 'tangent'; got {value!r}") from None


def _origin(kind, value):
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.array([])
    if arr.size != 2 or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{kind} origin must be two finite numbers (X, Y) [m]; got {value!r}")
    return (float(arr[0]), float(arr[1]))


def _bool(name, value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("true", "false", "yes", "no", "1", "0"):
        return value.strip().lower() in ("true", "yes", "1")
    raise ScenarioError(f"{name} must be true or false; got {value!r}")


def _g(x):
    """A number for messages: 3 significant digits."""
    return f"{x:.3g}"


def _assemble(n, X, Y, phi, VX, VY, Vphi, AX, AY, Aphi):
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    acc = np.empty((n, 3))
    pos[:, 0], pos[:, 1], pos[:, 2] = X, Y, phi
    vel[:, 0], vel[:, 1], vel[:, 2] = VX, VY, Vphi
    acc[:, 0], acc[:, 1], acc[:, 2] = AX, AY, Aphi
    return pos, vel, acc


class _Trajectory:
    """Common interface of the trajectories (not public: use the subclasses)."""

    name: ClassVar[str] = ""
    speed_field: ClassVar[str] = "speed"

    def sample(self, t):
        """Reference pose and its derivatives at the times ``t``.

        Parameters
        ----------
        t : array_like
            Sample times [s], 1-D (a scalar is taken as one sample).

        Returns
        -------
        pos, vel, acc : ndarray
            ``(N, 3)`` arrays of ``(X, Y, phi)`` [m, m, rad], their first
            [m/s, rad/s] and second [m/s^2, rad/s^2] time derivatives.
        """
        return self._sample(_times(t))

    def initial_state(self):
        """The state ``[X, Y, phi, VX, VY, Vphi]`` of the reference at ``t = 0``."""
        pos, vel, _ = self._sample(np.zeros(1))
        return np.concatenate([pos[0], vel[0]])

    def as_dict(self):
        """Name and parameters, JSON-friendly; ``make_trajectory(**d)`` rebuilds it."""
        out = {"name": self.name}
        for f in fields(self):
            if not f.init:
                continue
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def describe(self):
        """One-line description for messages, e.g. ``"circle (radius 0.2 m, speed 0.05 m/s)"``."""
        return self.name


def _fixed_or_tangent(heading, spin, tangent, tangent_rate, tangent_acc, t):
    """Heading, its rate and acceleration: fixed or tangent, plus a spin rate."""
    if heading == "tangent":
        return tangent + spin * t, tangent_rate + spin, tangent_acc + 0.0 * t
    return heading + spin * t, spin + 0.0 * t, 0.0 * t


# ----------------------------------------------------------------------------- kinds

@dataclass(frozen=True)
class Line(_Trajectory):
    """Straight line at constant velocity.

    Parameters
    ----------
    speed : float
        Path speed [m/s], at least 0.
    direction : float
        Angle of travel in the global frame [rad] (0: along +X).
    heading : float or "tangent"
        Fixed heading ``phi(0)`` [rad], or ``"tangent"`` (face the direction of travel).
    spin : float
        Added heading rate [rad/s]: ``phi = heading + spin t``.
    origin : (float, float)
        Starting point ``(X, Y)`` [m].

    Examples
    --------
    The paper's constant-velocity run (torques ``(-0.05, -0.05, 0.1)``):

    >>> Line(speed=0.0201715).initial_state()
    array([0.       , 0.       , 0.       , 0.0201715, 0.       , 0.       ])
    """

    name: ClassVar[str] = "line"

    speed: float
    direction: float = 0.0
    heading: object = 0.0
    spin: float = 0.0
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "speed", finite_scalar("line speed", self.speed, low=0.0))
        object.__setattr__(self, "direction", finite_scalar("line direction", self.direction))
        object.__setattr__(self, "heading", _heading("line", self.heading))
        object.__setattr__(self, "spin", finite_scalar("line spin", self.spin))
        object.__setattr__(self, "origin", _origin("line", self.origin))

    def _sample(self, t):
        c, s = cos(self.direction), sin(self.direction)
        z = 0.0 * t
        phi, dphi, ddphi = _fixed_or_tangent(self.heading, self.spin, self.direction + z, z, z, t)
        return _assemble(t.size, self.origin[0] + self.speed * c * t, self.origin[1] + self.speed * s * t, phi,
                         self.speed * c + z, self.speed * s + z, dphi, z, z, ddphi)

    def describe(self):
        return f"line (speed {_g(self.speed)} m/s, direction {_g(self.direction)} rad)"


@dataclass(frozen=True)
class Circle(_Trajectory):
    """Circle at constant path speed, starting at ``origin``.

    Parameters
    ----------
    radius : float
        Radius [m], positive.
    speed : float
        Path speed [m/s], at least 0 (angular rate ``speed / radius``).
    heading : float or "tangent"
        ``"tangent"`` (default): face the direction of travel; a number: fixed heading [rad].
    spin : float
        Added heading rate [rad/s].
    direction : float
        Direction of travel at ``t = 0`` [rad].
    clockwise : bool
        Turn clockwise (right) instead of counter-clockwise (left).
    origin : (float, float)
        Starting point ``(X, Y)`` [m]; the centre is ``radius`` to its left (right if clockwise).
    """

    name: ClassVar[str] = "circle"

    radius: float
    speed: float
    heading: object = "tangent"
    spin: float = 0.0
    direction: float = 0.0
    clockwise: bool = False
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "radius", finite_scalar("circle radius", self.radius, low=0.0, low_open=True))
        object.__setattr__(self, "speed", finite_scalar("circle speed", self.speed, low=0.0))
        object.__setattr__(self, "heading", _heading("circle", self.heading))
        object.__setattr__(self, "spin", finite_scalar("circle spin", self.spin))
        object.__setattr__(self, "direction", finite_scalar("circle direction", self.direction))
        object.__setattr__(self, "clockwise", _bool("circle clockwise", self.clockwise))
        object.__setattr__(self, "origin", _origin("circle", self.origin))

    @property
    def period(self):
        """Time of one lap [s] (inf at zero speed)."""
        return TWO_PI * self.radius / self.speed if self.speed > 0 else np.inf

    def _sample(self, t):
        sg = -1.0 if self.clockwise else 1.0
        r, w = self.radius, sg * self.speed / self.radius
        th0 = self.direction - sg * 0.5 * pi           # angle from the centre to the robot
        cx = self.origin[0] - r * cos(th0)
        cy = self.origin[1] - r * sin(th0)
        th = th0 + w * t
        c, s = np.cos(th), np.sin(th)
        z = 0.0 * t
        phi, dphi, ddphi = _fixed_or_tangent(self.heading, self.spin, self.direction + w * t, w + z, z, t)
        return _assemble(t.size, cx + r * c, cy + r * s, phi, -r * w * s, r * w * c, dphi,
                         -r * w * w * c, -r * w * w * s, ddphi)

    def describe(self):
        return f"circle (radius {_g(self.radius)} m, speed {_g(self.speed)} m/s)"


@dataclass(frozen=True)
class FigureEight(_Trajectory):
    """Figure eight: the lemniscate of Gerono.

    In its own frame (axis along local x, crossing point at ``origin``)::

        x = size sin(theta),   y = (size / 2) sin(2 theta),   theta = w t

    so it spans ``[-size, size]`` along the axis and ``[-size/2, size/2]``
    across it.  The path speed ``size w sqrt(cos^2 theta + cos^2 2 theta)``
    varies between ``0.468`` and ``1`` times its peak, reached at the crossing
    point; ``speed`` is that **peak** path speed (``w = speed / (size sqrt 2)``),
    so the torque demand scales with it.  The robot starts at the crossing
    point moving at 45 degrees to the axis; one lap takes ``2 pi / w``.

    Parameters
    ----------
    size : float
        Half-length of the figure along its axis [m], positive.
    speed : float
        Peak path speed [m/s], at least 0.
    heading : float or "tangent"
        ``"tangent"`` (default): face the direction of travel (the heading
        swings over 270 degrees each lobe and comes back: no net turn per lap);
        a number: fixed heading [rad].
    spin : float
        Added heading rate [rad/s].
    axis : float
        Angle of the figure's axis in the global frame [rad].
    origin : (float, float)
        Crossing point ``(X, Y)`` [m], also the starting point.
    """

    name: ClassVar[str] = "figure8"

    size: float
    speed: float
    heading: object = "tangent"
    spin: float = 0.0
    axis: float = 0.0
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "size", finite_scalar("figure8 size", self.size, low=0.0, low_open=True))
        object.__setattr__(self, "speed", finite_scalar("figure8 speed", self.speed, low=0.0))
        object.__setattr__(self, "heading", _heading("figure8", self.heading))
        object.__setattr__(self, "spin", finite_scalar("figure8 spin", self.spin))
        object.__setattr__(self, "axis", finite_scalar("figure8 axis", self.axis))
        object.__setattr__(self, "origin", _origin("figure8", self.origin))

    @property
    def rate(self):
        """Parameter rate ``w = speed / (size sqrt 2)`` [rad/s]."""
        return self.speed / (self.size * sqrt(2.0))

    @property
    def period(self):
        """Time of one lap [s] (inf at zero speed)."""
        return TWO_PI / self.rate if self.speed > 0 else np.inf

    def _sample(self, t):
        a, w = self.size, self.rate
        th = w * t
        s1, c1 = np.sin(th), np.cos(th)
        s2, c2 = np.sin(2.0 * th), np.cos(2.0 * th)
        # local path and theta-derivatives
        x, y = a * s1, 0.5 * a * s2
        x1, y1 = a * c1, a * c2
        x2, y2 = -a * s1, -2.0 * a * s2
        x3, y3 = -a * c1, -4.0 * a * c2
        # tangent angle: stays in [-5 pi / 4, pi / 4], so centring the branch on -pi/2 is continuous
        psi = -0.5 * pi + _wrap(np.arctan2(y1, x1) + 0.5 * pi)
        num = x1 * y2 - y1 * x2
        den = x1 * x1 + y1 * y1
        dnum = x1 * y3 - y1 * x3
        dden = 2.0 * (x1 * x2 + y1 * y2)
        psi1 = num / den
        psi2 = (dnum * den - num * dden) / (den * den)
        phi, dphi, ddphi = _fixed_or_tangent(self.heading, self.spin, self.axis + psi, psi1 * w, psi2 * w * w, t)
        ca, sa = cos(self.axis), sin(self.axis)
        rot = lambda u, v: (ca * u - sa * v, sa * u + ca * v)  # noqa: E731
        X, Y = rot(x, y)
        VX, VY = rot(x1 * w, y1 * w)
        AX, AY = rot(x2 * w * w, y2 * w * w)
        return _assemble(t.size, self.origin[0] + X, self.origin[1] + Y, phi, VX, VY, dphi, AX, AY, ddphi)

    def describe(self):
        return f"figure8 (size {_g(self.size)} m, speed {_g(self.speed)} m/s)"


@dataclass(frozen=True)
class Spin(_Trajectory):
    """Rotation in place: ``phi = heading + rate t``.

    Parameters
    ----------
    rate : float
        Heading rate [rad/s] (negative: clockwise).
    heading : float
        Heading at ``t = 0`` [rad].
    origin : (float, float)
        Position ``(X, Y)`` [m].
    """

    name: ClassVar[str] = "spin"
    speed_field: ClassVar[str] = "rate"

    rate: float
    heading: float = 0.0
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "rate", finite_scalar("spin rate", self.rate))
        object.__setattr__(self, "heading", finite_scalar("spin heading", self.heading))
        object.__setattr__(self, "origin", _origin("spin", self.origin))

    def _sample(self, t):
        z = 0.0 * t
        return _assemble(t.size, self.origin[0] + z, self.origin[1] + z, self.heading + self.rate * t,
                         z, z, self.rate + z, z, z, z)

    def describe(self):
        return f"spin (rate {_g(self.rate)} rad/s)"


# ----------------------------------------------------------------------------- waypoints

def _ramp(x, Tr, c):
    """Raised-cosine speed ramp from 0 to ``c`` over ``Tr``: progress, rate, acceleration."""
    w = pi / Tr
    return c * (0.5 * x - np.sin(w * x) / (2.0 * w)), 0.5 * c * (1.0 - np.cos(w * x)), 0.5 * c * w * np.sin(w * x)


def _profile(tau, T, Tr, c):
    """Normalized progress ``s`` from 0 to 1 over ``T``: ramp up, cruise at rate ``c``, ramp down."""
    s, sd, sdd = c * (tau - 0.5 * Tr), c + 0.0 * tau, 0.0 * tau
    up = tau < Tr
    down = tau > T - Tr
    if np.any(up):
        s[up], sd[up], sdd[up] = _ramp(tau[up], Tr[up], c[up])
    if np.any(down):
        r0, r1, r2 = _ramp(T[down] - tau[down], Tr[down], c[down])
        s[down], sd[down], sdd[down] = 1.0 - r0, r1, -r2
    return s, sd, sdd


def _read_csv(path, columns, optional, what):
    """Columns of a CSV file with a header, as float arrays, and the file line of each row."""
    try:
        with open(path, newline="") as fh:
            rows = [(i + 1, r) for i, r in enumerate(csv.reader(fh)) if any(c.strip() for c in r)]
    except OSError as e:
        raise ScenarioError(f"{what} file {str(path)!r} cannot be read ({e.strerror}); expected a CSV file") from None
    want = ", ".join(columns + optional)
    if not rows:
        raise ScenarioError(f"{what} file {str(path)!r} is empty; expected a header with {want}")
    header = [c.strip() for c in rows[0][1]]
    lower = [c.lower() for c in header]
    index = {}
    for name in columns + optional:
        if name in header:
            index[name] = header.index(name)
        elif name.lower() in lower:
            index[name] = lower.index(name.lower())
        elif name in columns:
            raise ScenarioError(f"{what} file {str(path)!r} has no column {name!r}; "
                                f"expected a header with {want} (got {', '.join(header)})")
    out = {name: np.empty(len(rows) - 1) for name in index}
    lines = np.array([r[0] for r in rows[1:]], dtype=int)
    for k, (line, row) in enumerate(rows[1:]):
        for name, j in index.items():
            cell = row[j].strip() if j < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                raise ScenarioError(f"{what} file {str(path)!r} line {line} column {name} is {cell!r}; "
                                    "expected a number") from None
            if not np.isfinite(v):
                raise ScenarioError(f"{what} file {str(path)!r} line {line} column {name} is {cell}; "
                                    "expected a finite number")
            out[name][k] = v
    return out, lines


@dataclass(frozen=True, eq=False)
class Waypoints(_Trajectory):
    """Straight segments through waypoints, coming to rest at every point.

    Each segment moves along the straight line between two points with a
    smooth speed profile: a raised-cosine ramp from rest to the cruise rate
    over ``ramp`` seconds, cruise, and the mirror ramp back to rest, so
    velocity and acceleration are continuous (jerk is not).  A segment is
    timed so that neither its path speed exceeds ``speed`` nor its heading
    rate ``turn_rate``; a segment too short to reach cruise uses two half
    ramps.  After the last point the reference rests there.

    Parameters
    ----------
    points : array_like
        ``(n, 2)`` points ``(X, Y)`` [m] or ``(n, 3)`` poses ``(X, Y, phi)``
        [m, m, rad], ``n >= 2``, finite, no two consecutive ones equal.
        With poses the heading moves from one ``phi`` to the next over each
        segment, using the values as given (no wrapping: from 3.1 to -3.1 is a
        turn of -6.2 rad); equal ``(X, Y)`` with different ``phi`` is a turn in
        place.  The first point is the start: put it at the robot's position.
    speed : float
        Cruise path speed [m/s], positive.
    heading : float, "tangent" or None
        Only for ``(n, 2)`` points.  A number: fixed heading [rad];
        ``"tangent"``: face each segment's direction, turning in place (the
        short way) at every interior point; None (default): the poses' ``phi``,
        or 0 for ``(n, 2)`` points.
    turn_rate : float
        Peak heading rate [rad/s], positive.
    ramp : float
        Duration of each speed ramp [s], positive.
    path : str, optional
        The CSV file the points came from (see :meth:`from_csv`); reported only.
    """

    name: ClassVar[str] = "waypoints"

    points: object
    speed: float
    heading: object = None
    turn_rate: float = 0.3
    ramp: float = 1.0
    path: object = None
    _seg: tuple = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self):
        try:
            P = np.array(self.points, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(f"waypoints must be numbers (X, Y) or (X, Y, phi); got {self.points!r}") from None
        if P.ndim != 2 or P.shape[1] not in (2, 3):
            raise ScenarioError(f"waypoints must be an (n, 2) or (n, 3) array of (X, Y[, phi]); "
                                f"got shape {P.shape}")
        if P.shape[0] < 2:
            raise ScenarioError(f"waypoints need at least two points; got {P.shape[0]}")
        for i, p in enumerate(P):
            if not np.all(np.isfinite(p)):
                raise ScenarioError(f"waypoint {i + 1} is {p.tolist()}; expected finite numbers")
        for i in range(1, P.shape[0]):
            if np.array_equal(P[i], P[i - 1]):
                raise ScenarioError(f"waypoints {i} and {i + 1} are the same point {P[i].tolist()}; "
                                    "expected distinct consecutive points")
        P.setflags(write=False)
        object.__setattr__(self, "points", P)
        object.__setattr__(self, "speed", finite_scalar("waypoints speed", self.speed, low=0.0, low_open=True))
        object.__setattr__(self, "heading", _heading("waypoints", self.heading, allow_none=True))
        object.__setattr__(self, "turn_rate", finite_scalar("waypoints turn_rate", self.turn_rate,
                                                            low=0.0, low_open=True))
        object.__setattr__(self, "ramp", finite_scalar("waypoints ramp", self.ramp, low=0.0, low_open=True))
        if P.shape[1] == 3 and self.heading is not None:
            raise ScenarioError(f"waypoints have a phi column and heading={self.heading!r} as well; "
                                "expected one of the two")
        object.__setattr__(self, "_seg", self._segments(P))

    def _segments(self, P):
        """Poses at the segment ends: start pose (m, 3), change (m, 3)."""
        if P.shape[1] == 3:
            poses = P
        elif self.heading == "tangent":
            d = np.diff(P, axis=0)
            psi = np.arctan2(d[:, 1], d[:, 0])
            poses = []
            phi = psi[0]
            for i in range(len(d)):
                if i > 0:
                    turn = float(_wrap(psi[i] - psi[i - 1]))
                    if abs(turn) > 1e-12:                       # turn in place at point i
                        poses.append([P[i, 0], P[i, 1], phi])
                        phi += turn
                poses.append([P[i, 0], P[i, 1], phi])
            poses.append([P[-1, 0], P[-1, 1], phi])
            poses = np.array(poses)
        else:
            h = 0.0 if self.heading is None else self.heading
            poses = np.column_stack([P, np.full(len(P), h)])
        start, delta = poses[:-1], np.diff(poses, axis=0)
        L = np.hypot(delta[:, 0], delta[:, 1])
        Q = np.maximum(L / self.speed, np.abs(delta[:, 2]) / self.turn_rate)   # time at cruise-equivalent
        Tr = np.minimum(self.ramp, Q)
        T = Q + Tr
        c = 1.0 / (T - Tr)
        T0 = np.concatenate([[0.0], np.cumsum(T)])
        return start, delta, T0, T, Tr, c

    @classmethod
    def from_csv(cls, path, speed, **options):
        """Waypoints from a CSV file with a header ``X, Y`` and optionally ``phi``.

        Other columns are ignored; every problem is refused with the file line.
        """
        cols, lines = _read_csv(path, ["X", "Y"], ["phi"], "waypoints")
        names = ["X", "Y"] + (["phi"] if "phi" in cols else [])
        P = np.column_stack([cols[n] for n in names]) if lines.size else np.zeros((0, len(names)))
        if P.shape[0] < 2:
            raise ScenarioError(f"waypoints file {str(path)!r} has {P.shape[0]} point{'' if P.shape[0] == 1 else 's'}; "
                                "expected at least two")
        for i in range(1, P.shape[0]):
            if np.array_equal(P[i], P[i - 1]):
                raise ScenarioError(f"waypoints file {str(path)!r} line {lines[i]} repeats the point of line "
                                    f"{lines[i - 1]} {P[i].tolist()}; expected distinct consecutive points")
        return cls(P, speed, path=str(path), **options)

    @property
    def duration(self):
        """Time to reach the last point [s]."""
        return float(self._seg[2][-1])

    def _sample(self, t):
        start, delta, T0, T, Tr, c = self._seg
        m = len(T)
        i = np.clip(np.searchsorted(T0, t, side="right") - 1, 0, m - 1)
        tau = np.clip(t - T0[i], 0.0, T[i])
        s, sd, sdd = _profile(tau, T[i], Tr[i], c[i])
        pos = start[i] + s[:, None] * delta[i]
        vel = sd[:, None] * delta[i]
        acc = sdd[:, None] * delta[i]
        outside = (t < 0.0) | (t > T0[-1])
        vel[outside] = 0.0
        acc[outside] = 0.0
        return pos, vel, acc

    def as_dict(self):
        out = {"name": self.name}
        if self.path is not None:
            out["path"] = self.path
        else:
            out["points"] = self.points.tolist()
        out.update(speed=self.speed, heading=self.heading, turn_rate=self.turn_rate, ramp=self.ramp)
        return out

    def describe(self):
        return f"waypoints ({len(self.points)} points, speed {_g(self.speed)} m/s)"


# ----------------------------------------------------------------------------- recorded

_BC = ("not-a-knot", "clamped", "natural")


@dataclass(frozen=True, eq=False)
class Recorded(_Trajectory):
    """A recorded pose history, interpolated by a cubic spline.

    Time is shifted so that the first sample is ``t = 0``.  Velocity and
    acceleration are the spline's derivatives (continuous).  Beyond the last
    sample the reference goes on at the final velocity (constant-velocity
    extrapolation, zero acceleration), so velocity stays continuous; with
    ``bc="clamped"`` the spline starts and ends at rest and the reference then
    rests at the last pose.

    Parameters
    ----------
    t : array_like
        Sample times [s], strictly increasing, at least two.
    X, Y, phi : array_like
        Pose at each time [m, m, rad], finite; ``phi`` is used as given (unwrap it first).
    bc : {"not-a-knot", "clamped", "natural"}
        End conditions of the spline (:class:`scipy.interpolate.CubicSpline`).
    path : str, optional
        The CSV file the samples came from (see :meth:`from_csv`).
    """

    name: ClassVar[str] = "recorded"
    speed_field: ClassVar[str] = ""

    t: object
    X: object
    Y: object
    phi: object
    bc: str = "not-a-knot"
    path: object = None
    _spline: object = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self):
        cols = {}
        for name in ("t", "X", "Y", "phi"):
            try:
                a = np.array(getattr(self, name), dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise ScenarioError(f"recorded trajectory column {name} must be numbers; "
                                    f"got {getattr(self, name)!r}") from None
            cols[name] = a
        n = cols["t"].size
        for name, a in cols.items():
            if a.size != n:
                raise ScenarioError(f"recorded trajectory column {name} has {a.size} rows; expected {n} like t")
        if n < 2:
            raise ScenarioError(f"recorded trajectory has {n} rows; expected at least two")
        _check_recorded(cols, lambda k: f"recorded trajectory row {k + 1}")
        if self.bc not in _BC:
            raise ScenarioError(f"recorded trajectory bc must be one of {', '.join(_BC)}; got {self.bc!r}")
        for name, a in cols.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        tt = cols["t"] - cols["t"][0]
        data = np.column_stack([cols["X"], cols["Y"], cols["phi"]])
        from scipy.interpolate import CubicSpline  # lazy: scipy only for spline paths, not the Supervisor's others

        object.__setattr__(self, "_spline", CubicSpline(tt, data, axis=0, bc_type=self.bc))

    @classmethod
    def from_csv(cls, path, bc="not-a-knot"):
        """A recording from a CSV file with a header ``t, X, Y, phi`` (other columns ignored).

        Every problem is refused with one line naming the file line and column.
        """
        cols, lines = _read_csv(path, ["t", "X", "Y", "phi"], [], "recorded trajectory")
        if lines.size < 2:
            raise ScenarioError(f"recorded trajectory file {str(path)!r} has {lines.size} data rows; "
                                "expected at least two")
        _check_recorded(cols, lambda k: f"recorded trajectory file {str(path)!r} line {lines[k]}")
        return cls(cols["t"], cols["X"], cols["Y"], cols["phi"], bc=bc, path=str(path))

    @property
    def duration(self):
        """Time span of the recording [s]."""
        return float(self.t[-1] - self.t[0])

    def _sample(self, t):
        sp, T = self._spline, self.duration
        tc = np.clip(t, 0.0, T)
        pos, vel, acc = sp(tc), sp(tc, 1), sp(tc, 2)
        out = (t < 0.0) | (t > T)
        if np.any(out):
            pos[out] += vel[out] * (t - tc)[out, None]
            acc[out] = 0.0
        return pos, vel, acc

    def as_dict(self):
        out = {"name": self.name}
        if self.path is not None:
            out["path"] = self.path
        else:
            out.update(t=self.t.tolist(), X=self.X.tolist(), Y=self.Y.tolist(), phi=self.phi.tolist())
        out["bc"] = self.bc
        return out

    def describe(self):
        return f"recorded ({self.t.size} samples over {_g(self.duration)} s)"


def _check_recorded(cols, where):
    for name in ("t", "X", "Y", "phi"):
        a = cols[name]
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            k = bad[0]
            raise ScenarioError(f"{where(k)} column {name} is {a[k]}; expected a finite number")
    t = cols["t"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = bad[0] + 1
        raise ScenarioError(f"{where(k)}: t = {t[k]:g} is not after the previous time {t[k - 1]:g}; "
                            "expected strictly increasing time")


# ----------------------------------------------------------------------------- registry

#: Trajectory kinds by name.
TRAJECTORIES = {cls.name: cls for cls in (Line, Circle, FigureEight, Spin, Waypoints, Recorded)}


def make_trajectory(name, **params):
    """Build a trajectory by name, e.g. ``make_trajectory("circle", radius=0.2, speed=0.05)``.

    ``"waypoints"`` and ``"recorded"`` also take ``path=`` (a CSV file of
    ``X, Y[, phi]`` points, or of ``t, X, Y, phi`` samples) instead of the data.
    Unknown names, unknown or missing parameters and invalid values are
    refused with one line (:class:`~fdi.exceptions.ScenarioError`).

    Examples
    --------
    >>> make_trajectory("spin", rate=0.3).describe()
    'spin (rate 0.3 rad/s)'
    """
    key = str(name).strip().lower().replace("-", "").replace("_", "")
    key = {"figureeight": "figure8", "eight": "figure8"}.get(key, key)
    if key not in TRAJECTORIES:
        raise ScenarioError(f"unknown trajectory {name!r}; expected one of {', '.join(TRAJECTORIES)}")
    cls = TRAJECTORIES[key]
    known = [f.name for f in fields(cls) if f.init]
    required = [f.name for f in fields(cls)
                if f.init and f.default is MISSING and f.default_factory is MISSING]
    data = {"waypoints": ("points",), "recorded": ("t", "X", "Y", "phi")}.get(key, ())
    for p in params:
        if p not in known:
            raise ScenarioError(f"trajectory {key} has no parameter {p!r}; expected some of {', '.join(known)}")
    path = params.get("path")
    if data and path is not None:
        given = [p for p in data if p in params]
        if given:
            raise ScenarioError(f"trajectory {key} got both path={path!r} and {given[0]}=; expected one of the two")
        opts = {k: v for k, v in params.items() if k != "path"}
        if key == "waypoints":
            if "speed" not in opts:
                raise ScenarioError("trajectory waypoints needs the parameter speed")
            return Waypoints.from_csv(path, **opts)
        return Recorded.from_csv(path, **opts)
    for p in required:
        if p not in params:
            extra = " (or path=)" if p in data else ""
            raise ScenarioError(f"trajectory {key} needs the parameter {p}{extra}")
    return cls(**params)


# ----------------------------------------------------------------------------- inverse dynamics

def _inverse_np(coef, phi, vx, vy, vp, ax, ay, ap):
    """Torques giving accelerations ``(ax, ay, ap)`` at ``(phi, v)`` (arrays, closed form)."""
    a1, a2, a4, b1, b2 = coef
    rx = ax - (a2 * vx - a4 * vy * vp)
    ry = ay - (a4 * vx * vp + a2 * vy)
    rp = ap + b2 * vp
    c, s = np.cos(phi), np.sin(phi)
    U1 = -(c * rx + s * ry) / a1
    U2 = (c * ry - s * rx) / (SQRT3 * a1)
    U3 = rp / b1
    m = (2.0 * U3 + U1) / 6.0
    return np.column_stack([m + 0.5 * U2, m - 0.5 * U2, (U3 - U1) / 3.0])


def _coef(params):
    return (params or RobotParams()).coefficients().as_array()


def required_torques(traj, t, params=None):
    """Torques that make the nonlinear model follow ``traj`` exactly.

    At each sample, solves ``Bv(phi) u = acc - f0(pos, vel)``, the velocity
    rows of the model (``Bv`` is invertible at every heading), in closed form.

    Parameters
    ----------
    traj : trajectory
        Any of :data:`TRAJECTORIES`.
    t : array_like
        Sample times [s].
    params : RobotParams, optional
        Robot parameters; Table I by default.

    Returns
    -------
    ndarray
        ``(N, 3)`` wheel torques [N m].

    Examples
    --------
    >>> np.round(required_torques(Line(0.0201715), [0.0]), 6)
    array([[-0.05, -0.05,  0.1 ]])
    """
    pos, vel, acc = traj.sample(t)
    return _inverse_np(_coef(params), pos[:, 2], vel[:, 0], vel[:, 1], vel[:, 2], acc[:, 0], acc[:, 1], acc[:, 2])


def _demand(traj, duration, h, params):
    duration = finite_scalar("feasibility duration", duration, low=0.0, low_open=True)
    h = finite_scalar("feasibility step h", h, low=0.0, low_open=True)
    t = np.arange(0.0, duration + 0.5 * h, h)
    t = np.append(t[t < duration], duration)
    tau = np.abs(required_torques(traj, t, params))
    k, j = np.unravel_index(np.argmax(tau), tau.shape)
    return float(tau[k, j]), int(j), float(t[k])


def check_feasible(traj, duration, tau_max=0.5, params=None, margin=0.8, h=0.01):
    """Refuse a trajectory whose torques exceed the usable part of the limit.

    The feedforward torques (:func:`required_torques`) over ``[0, duration]``,
    sampled every ``h``, must stay within ``margin * tau_max`` on every wheel;
    the rest of the limit is left to the feedback that corrects tracking errors.

    Parameters
    ----------
    traj : trajectory
        The reference.
    duration : float
        Run length [s].
    tau_max : float
        Torque limit per wheel [N m].
    params : RobotParams, optional
        Robot parameters; Table I by default.
    margin : float
        Usable fraction of the limit for the reference, in (0, 1].
    h : float
        Sampling step of the check [s].

    Returns
    -------
    dict
        ``peak`` [N m], ``wheel`` (1-based), ``t`` [s] of the peak, and the ``usable`` torque.

    Raises
    ------
    ScenarioError
        One line naming the trajectory, the torque, the wheel, the time and the limit.
    """
    tau_max = finite_scalar("torque limit tau_max", tau_max, low=0.0, low_open=True)
    margin = finite_scalar("feasibility margin", margin, low=0.0, high=1.0, low_open=True)
    peak, j, tk = _demand(traj, duration, h, params)
    usable = margin * tau_max
    if peak > usable:
        what = {"spin": "rate", "recorded": "pace of the recording"}.get(traj.name, "speed")
        raise ScenarioError(f"trajectory {traj.describe()} needs {_g(peak)} N·m on wheel {j + 1} at t = {_g(tk)} s; "
                            f"the torque limit is {tau_max:g} N·m ({margin * 100:g} % usable for tracking): "
                            f"lower the {what}")
    return {"peak": peak, "wheel": j + 1, "t": tk, "usable": usable}


def max_speed(traj, duration, tau_max=0.5, params=None, margin=0.8, h=0.01, rtol=1e-6):
    """Largest speed (rate for :class:`Spin`) at which ``traj`` passes :func:`check_feasible`.

    Bisection on the trajectory's ``speed`` (``rate``) with every other
    parameter kept; assumes the torque demand grows with speed, as it does for
    every kind here (friction is linear in speed, centripetal terms quadratic).

    Examples
    --------
    >>> round(max_speed(Line(0.01), 10.0), 4)        # along the body x axis
    0.0807
    """
    fname = traj.speed_field
    if not fname:
        raise ScenarioError(f"trajectory {traj.name} has no speed to scale; expected line, circle, figure8, "
                            "spin or waypoints")
    tau_max = finite_scalar("torque limit tau_max", tau_max, low=0.0, low_open=True)
    margin = finite_scalar("feasibility margin", margin, low=0.0, high=1.0, low_open=True)
    usable = margin * tau_max
    sign = -1.0 if getattr(traj, fname) < 0 else 1.0

    def ok(v):
        return _demand(replace(traj, **{fname: sign * v}), duration, h, params)[0] <= usable

    lo, hi = 0.0, max(abs(getattr(traj, fname)), 1e-3)
    while ok(hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return np.inf
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def sample_reference(traj, N, h):
    """Reference at ``t = k h``, ``k = 0 .. N-1``, as three C-contiguous ``(N, 3)`` arrays.

    What the compiled engine reads inside its loop: ``pos[k], vel[k], acc[k]``.
    """
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ScenarioError(f"reference length N must be a positive integer; got {N!r}")
    h = finite_scalar("reference step h", h, low=0.0, low_open=True)
    pos, vel, acc = traj.sample(np.arange(int(N)) * h)
    return np.ascontiguousarray(pos), np.ascontiguousarray(vel), np.ascontiguousarray(acc)


# ----------------------------------------------------------------------------- compiled control law

@kernel
def wrap_angle(a):
    """Angle wrapped to ``(-pi, pi]``."""
    return np.pi - (np.pi - a) % (2.0 * np.pi)


@kernel
def inverse_torques(coef, phi, vx, vy, vp, ax, ay, ap, out):
    """Write into ``out`` the torques giving accelerations ``(ax, ay, ap)`` at heading ``phi``, velocity ``v``.

    ``coef = [a1, a2, a4, b1, b2]`` (:meth:`fdi.model.Coefficients.as_array`).
    """
    a1, a2, a4, b1, b2 = coef[0], coef[1], coef[2], coef[3], coef[4]
    rx = ax - (a2 * vx - a4 * vy * vp)
    ry = ay - (a4 * vx * vp + a2 * vy)
    rp = ap + b2 * vp
    c = np.cos(phi)
    s = np.sin(phi)
    U1 = -(c * rx + s * ry) / a1
    U2 = (c * ry - s * rx) / (SQRT3 * a1)
    U3 = rp / b1
    m = (2.0 * U3 + U1) / 6.0
    out[0] = m + 0.5 * U2
    out[1] = m - 0.5 * U2
    out[2] = (U3 - U1) / 3.0


@kernel
def _track(coef, y, px, py, pp, vx, vy, vp, ax, ay, ap, kp, kd, tau_max, out):
    # the drift f0 is cancelled at the reference velocity (vx, vy, vp), not at the measured one y[3:]:
    # the plant's friction then damps the error, and a failed wheel's command keeps its feedforward value
    adx = ax + kd[0] * (vx - y[3]) + kp[0] * (px - y[0])
    ady = ay + kd[1] * (vy - y[4]) + kp[1] * (py - y[1])
    adp = ap + kd[2] * (vp - y[5]) + kp[2] * wrap_angle(pp - y[2])
    inverse_torques(coef, y[2], vx, vy, vp, adx, ady, adp, out)
    peak = max(abs(out[0]), abs(out[1]), abs(out[2]))
    if peak > tau_max:
        g = tau_max / peak
        for j in range(3):
            out[j] *= g
        return g
    return 1.0


@kernel
def track_command(coef, y, pos_ref, vel_ref, acc_ref, kp, kd, tau_max, out):
    """Tracking torques for the measurement ``y`` and the reference sample; written into ``out``.

    ``a_d = acc_ref + kd (vel_ref - v) + kp (pos_ref - pos)`` (heading error
    wrapped to ``(-pi, pi]``), ``u = Bv(phi)^-1 (a_d - f0(vel_ref))`` with
    ``Bv`` at the measured heading and the drift ``f0`` at the reference
    velocity, then the whole vector is scaled down if a wheel exceeds
    ``tau_max``.

    Parameters
    ----------
    coef : ndarray
        ``[a1, a2, a4, b1, b2]``.
    y : ndarray
        Measured state (6,).
    pos_ref, vel_ref, acc_ref : ndarray
        Reference pose, velocity and acceleration (3,) at this step.
    kp, kd : ndarray
        Position and velocity gains per axis (3,) [1/s^2, 1/s] (:func:`tracking_gains`).
    tau_max : float
        Torque limit per wheel [N m].
    out : ndarray
        Torques (3,), written.

    Returns
    -------
    float
        Saturation scale: 1 if within the limit, else the factor applied (< 1).
    """
    return _track(coef, y, pos_ref[0], pos_ref[1], pos_ref[2], vel_ref[0], vel_ref[1], vel_ref[2],
                  acc_ref[0], acc_ref[1], acc_ref[2], kp, kd, tau_max, out)


@kernel
def hold_command(coef, y, hold_pos, kp, kd, tau_max, out):
    """:func:`track_command` toward rest at ``hold_pos`` (zero reference velocity and acceleration).

    The reference velocity is zero, so no drift is cancelled: ``u = Bv(phi)^-1 (kp e - kd v)``.
    """
    return _track(coef, y, hold_pos[0], hold_pos[1], hold_pos[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                  kp, kd, tau_max, out)


def tracking_gains(coef, wn=4.0, zeta=1.0):
    """Position and velocity gains ``kp, kd`` (3,) per axis ``(X, Y, phi)`` of the tracking law.

    With the drift cancelled at the reference velocity (:func:`track_command`),
    the error ``e = ref_pos - pos`` obeys, per axis and without saturation,

        e'' + (kd + f) e' + kp e = 0,      f = -a2 (X, Y),  f = b2 (phi),

    because the plant's viscous friction ``f`` acts on the velocity error.
    ``(wn, zeta)`` ask for the error dynamics ``s^2 + 2 zeta wn s + wn^2``:

    * where ``2 zeta wn >= f`` they are met exactly: ``kp = wn^2``,
      ``kd = 2 zeta wn - f``;
    * where the friction alone damps more (``2 zeta wn < f``; with Table I and
      the defaults on every axis) the friction is kept as the damping,
      ``kd = 0``, and ``kp = p (f - p)`` puts the slower error pole at ``p``,
      the decay rate of the requested dynamics (``wn (zeta - sqrt(zeta^2 - 1))``,
      or ``zeta wn`` below critical damping); the other pole is ``f - p``.

    ``kd`` is never negative: a negative ``kd`` is positive feedback of the
    measured velocity, which is what cancelling the friction at the measured
    velocity amounts to, and it takes the command off a wheel that stops
    delivering torque (see :class:`TrackingController`).

    Parameters
    ----------
    coef : array_like
        ``[a1, a2, a4, b1, b2]`` of the model.
    wn, zeta : float
        Requested natural frequency [rad/s] and damping ratio, positive.

    Returns
    -------
    kp, kd : ndarray
        (3,) each [1/s^2, 1/s].

    Examples
    --------
    >>> kp, kd = tracking_gains(RobotParams().coefficients().as_array())
    >>> np.round(kp, 1), kd
    (array([141.3, 141.3, 292.2]), array([0., 0., 0.]))
    """
    wn = finite_scalar("tracking wn", wn, low=0.0, low_open=True)
    zeta = finite_scalar("tracking zeta", zeta, low=0.0, low_open=True)
    coef = np.asarray(coef, dtype=float)
    c = 2.0 * zeta * wn
    p = wn * (zeta - sqrt(zeta * zeta - 1.0)) if zeta >= 1.0 else zeta * wn
    kp, kd = np.empty(3), np.empty(3)
    for j, f in enumerate((-coef[1], -coef[1], coef[4])):
        f = max(float(f), 0.0)
        if c >= f:
            kp[j], kd[j] = wn * wn, c - f
        else:
            kp[j], kd[j] = p * (f - p), 0.0
    return kp, kd


def stop_reference(y):
    """The hold reference after a stop: rest at the pose measured when the stop began.

    Returns ``(pos, vel, acc)``, each (3,): ``pos = y[:3]``, ``vel = acc = 0``.
    """
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.size != 6:
        raise ScenarioError(f"stop_reference needs the measured state (6 values); got {y.size}")
    return y[:3].copy(), np.zeros(3), np.zeros(3)


class TrackingController:
    """Trajectory tracking: the model inverted at the reference, a PD correction, the torque map at the measured phi.

    With ``e = ref_pos - pos`` (heading error wrapped to ``(-pi, pi]``)::

        a_d = ref_acc + Kd (ref_vel - v) + Kp e
        u   = Bv(phi)^-1 (a_d - f0(ref_vel))

    ``Bv`` is inverted at the **measured** heading and the drift ``f0`` (viscous
    friction, gyroscopic terms) is cancelled at the **reference** velocity: a
    feedforward, not a feedback.  The plant's own friction then acts on the
    velocity error, so as long as the model is right and no wheel saturates the
    error obeys, on each of X, Y and phi,

        e'' + (Kd + f) e' + Kp e = 0,      f = |a2| = 39.3 1/s (X, Y),  f = b2 = 77.1 1/s (phi)

    (plus the gyroscopic ``a4`` terms of the error, ``a4 = 0.048``).  The gains
    per axis come from ``(wn, zeta)`` (:func:`tracking_gains`).  With the
    defaults ``wn = 4 rad/s``, ``zeta = 1`` the friction damps more than asked,
    so no velocity feedback is added: ``Kd = 0``, ``Kp = 4 (f - 4) = 141.3``
    (X, Y) and ``292.2 1/s^2`` (phi), error poles at 4 and 35.3 (X, Y), 4 and
    73.1 rad/s (phi), damping ratios 1.65 and 2.25: no overshoot, errors within
    2 % after 1.0 s (the critically damped ``wn = 4`` of the law before took
    1.46 s).

    Why the drift is not cancelled at the measured velocity (the law before,
    ``u = Bv^-1 (a_d - f0(y))`` with ``Kp = 16``, ``Kd = 8``): that makes the
    command depend on the measured velocity as ``+(f - Kd) v``, a positive
    feedback.  When a wheel fails, the robot slows along the direction that
    wheel drove, and within ``1 / f = 25 ms`` this feedback takes the failed
    wheel's command down to ``Kd / f = 20 %`` of its value, so its fault
    signature ``-rho u_i`` all but vanishes (with two failed wheels the less
    loaded one was often never isolated).  Here the command depends on the
    measured velocity only through ``-Kd v``: a failed wheel's command keeps
    its feedforward value, ``(1 + Kd / f)`` times it after 25 ms, and then
    grows as ``Kp e`` while the robot falls behind.  ``Kd`` is therefore
    never negative.  A positive ``Kd`` (``2 zeta wn > f``) raises the failed
    wheel's command further, but for the same 1 s settling it needs a larger
    ``Kp = 4 (f + Kd - 4)`` and adds the velocity noise: ``Kd = 0`` gives the
    least torque noise for the settling time.

    Noise: measurement noise enters the command only through ``Kp`` on the pose
    (and ``Kd`` on the velocity, zero here), and ``Bv^-1`` spreads it evenly:
    ``(sigma / 3) sqrt((Kp^2 + Kd^2)_X / a1^2 + (Kp^2 + Kd^2)_phi / b1^2)``
    on every wheel.  Measured with noise of variance 1e-6 on every state
    (``sigma = 1e-3``, h = 1 ms) on a circle, a figure eight and a spin: the
    torque noise is 1.8e-2 N m rms on each wheel (3.6 % of the 0.5 N m limit;
    2.8e-2 with ``Kd = 20`` on X, Y; 4.6e-3 with the law before, whose pose
    gain was 16), and the tracking error is 0.037 mm rms (0.12 mm peak) per
    position axis and 0.042 mrad rms (0.11 mrad peak) in heading (0.066 mm,
    0.19 mm, 0.12-0.15 mrad and 0.25-0.35 mrad before): the velocity noise no
    longer enters the command through the friction term.  Without noise the
    only error is the zero-order hold of the torque over a step, a bias of
    about ``(h / 2) b2 |phi''_ref| / Kp`` (6e-6 rad on a figure eight).

    Saturation scales the whole torque vector by ``tau_max / max|u_i|``
    instead of clipping wheels one by one: the three torques together set the
    body force and moment, and clipping one wheel turns a translation command
    into an unwanted rotation (and vice versa); scaling keeps the direction of
    the commanded acceleration and only slows it.  The arithmetic is the
    compiled :func:`track_command` (and :func:`hold_command` after a stop), so
    this class and the Numba engine give identical torques.

    Parameters
    ----------
    params : RobotParams, optional
        Model used for the inversion; Table I by default.
    wn : float
        Requested natural frequency of the error dynamics [rad/s] (see :func:`tracking_gains`).
    zeta : float
        Requested damping ratio.
    tau_max : float
        Torque limit per wheel [N m].

    Attributes
    ----------
    kp, kd : ndarray
        Gains per axis ``(X, Y, phi)`` (3,) [1/s^2, 1/s].

    Notes
    -----
    Stop after isolation (:meth:`stop`): ``"hold"`` switches the reference to
    rest at the pose measured when the stop began (:func:`stop_reference`);
    ``"zero-torque"`` commands zero torques and lets friction stop the robot.
    With a failed actuator the two remaining wheels cannot hold all three
    degrees of freedom (the input map loses rank), so the hold is best effort:
    the controller still computes the full 3-DOF command, the failed wheel does
    not deliver its share, and viscous friction brings the uncontrolled
    direction to rest.  Simulated from a circle at 0.04 m/s with noise of
    variance 1e-6, any one wheel failed, the robot comes to rest within about
    1 mm and 3 mrad of the hold pose (0.03 mm and 0.04 mrad with all wheels).
    """

    def __init__(self, params=None, wn=4.0, zeta=1.0, tau_max=0.5):
        self.params = params or RobotParams()
        self.wn = finite_scalar("tracking wn", wn, low=0.0, low_open=True)
        self.zeta = finite_scalar("tracking zeta", zeta, low=0.0, low_open=True)
        self.tau_max = finite_scalar("tracking tau_max", tau_max, low=0.0, low_open=True)
        self.coef = self.params.coefficients().as_array()
        self.kp, self.kd = tracking_gains(self.coef, self.wn, self.zeta)
        self.mode = None
        self.hold_pos = None
        self.scale = 1.0

    def command(self, y, ref_pos, ref_vel, ref_acc):
        """Torques (3,) for the measurement ``y`` (6,) and the reference sample (3 arrays of 3).

        After :meth:`stop` the reference arguments are ignored.  ``self.scale``
        is left at the saturation factor (1: not saturated).
        """
        y = np.ascontiguousarray(y, dtype=float)
        out = np.zeros(3)
        if self.mode == "zero-torque":
            self.scale = 1.0
        elif self.mode == "hold":
            self.scale = hold_command(self.coef, y, self.hold_pos, self.kp, self.kd, self.tau_max, out)
        else:
            self.scale = track_command(self.coef, y, np.ascontiguousarray(ref_pos, dtype=float),
                                       np.ascontiguousarray(ref_vel, dtype=float),
                                       np.ascontiguousarray(ref_acc, dtype=float),
                                       self.kp, self.kd, self.tau_max, out)
        return out

    def stop(self, y, mode="hold"):
        """Stop tracking: ``"hold"`` (rest at the pose in ``y``) or ``"zero-torque"``."""
        if mode not in STOP_MODES:
            raise ScenarioError(f"stop mode must be one of {', '.join(STOP_MODES)}; got {mode!r}")
        self.mode = mode
        self.hold_pos = stop_reference(y)[0] if mode == "hold" else None

    def resume(self):
        """Return to tracking the reference."""
        self.mode = None
        self.hold_pos = None

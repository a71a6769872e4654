"""Plants other than the nominal robot, for plant-swap validation (no FMI here).

Every plant follows one small protocol, so that the reference engine
(:func:`fdi.simulation.simulate` with ``plant=``) and the plant FMUs in
``fmu_src/`` step them alike:

``initial(x0, u0)``
    the plant's internal state at ``t = 0`` for the robot state ``x0`` and the
    first applied torques ``u0``;
``step(s, u, h)``
    the internal state one step ``h`` later, ``u`` held constant;
``output(s)``
    the robot state ``[X, Y, phi, VX, VY, Vphi]`` (what a plant FMU outputs).

Three plants:

:class:`NominalPlant`
    the nonlinear robot of docs/theory.md §1 (:class:`fdi.model.Robot`, RK4);
:class:`LinearPlant`
    its linearisation ``xdot = A x + B u + c`` at a design point (docs/theory.md
    §2), integrated exactly (zero-order hold) or with the same RK4;
:class:`HiFiPlant`
    the robot with first-order actuator (motor current) dynamics, smoothed
    Coulomb friction on the wheels and parameters off nominal (:class:`HiFi`).

Wheel kinematics (docs/theory.md §1)
---------------------------------
Wheel ``i`` sits at angle ``theta_i`` (30, 150, 270 degrees) in the body frame,
at distance ``R`` from ``Q``, and drives along the counter-clockwise tangent
``t_i = (-sin theta_i, cos theta_i)`` (body frame).  Without slip its contact
point moves along ``t_i`` at ``Rw w_i``; the contact point's velocity is
``v_body + Vphi e_z x r_i``, whose tangential component is
``t_i . Rot(-phi) V + R Vphi``.  Hence (:func:`wheel_jacobian`)::

    w_i = ( -sin(theta_i + phi) VX + cos(theta_i + phi) VY + R Vphi ) / Rw

The same vectors map wheel forces to the body wrench (``F = sum f_i Rot(phi)
t_i``, torque ``R sum f_i``), i.e. ``Rw J(phi)^T`` is the force map: that is
the transpose relation (virtual power) the tests check against the input
matrix ``B`` of :func:`fdi.model.linearize`.

Coulomb friction enters the wheel equation ``Io wdot_i + beta w_i = K tau_i -
Rw f_i`` as an extra torque ``-Fc tanh(w_i / w_s)``; since ``tau_i`` enters the
robot model only through ``K tau_i``, the robot with Coulomb friction is the
nominal model driven by ``tau_i - (Fc / K) tanh(w_i / w_s)``.
"""

from dataclasses import dataclass, fields, replace
from math import cos, radians, sin, tanh

import numpy as np

from ._checks import as_vector, finite_scalar
from .exceptions import ScenarioError
from .model import OperatingPoint, Robot, RobotParams, linearize

__all__ = ["WHEEL_ANGLES", "wheel_jacobian", "wheel_speeds", "NominalPlant", "LinearPlant", "HiFi", "HiFiPlant",
           "make_plant"]

#: Wheel angles in the body frame [rad] (30, 150, 270 degrees).
WHEEL_ANGLES = tuple(radians(a) for a in (30.0, 150.0, 270.0))
_WHEEL_SC = tuple((sin(a), cos(a)) for a in WHEEL_ANGLES)


def wheel_jacobian(phi, params=None):
    """Map ``J(phi)`` from the global velocities ``(VX, VY, Vphi)`` to the wheel speeds ``w`` [rad/s].

    Parameters
    ----------
    phi : float
        Heading [rad].
    params : RobotParams, optional
        Uses ``R`` and ``Rw``; Table I by default.

    Returns
    -------
    ndarray, shape (3, 3)
        Row ``i``: ``(-sin(theta_i + phi), cos(theta_i + phi), R) / Rw``.

    Examples
    --------
    >>> J = wheel_jacobian(0.0)
    >>> np.round(J @ [0.02, 0.0, 0.0], 6)      # straight along +X at 0.02 m/s
    array([-0.25, -0.25,  0.5 ])
    """
    p = params or RobotParams()
    th = np.asarray(WHEEL_ANGLES) + float(phi)
    return np.column_stack([-np.sin(th), np.cos(th), np.full(3, p.R)]) / p.Rw


def wheel_speeds(x, params=None):
    """Wheel angular speeds [rad/s] in state ``x = [X, Y, phi, VX, VY, Vphi]``."""
    return wheel_jacobian(x[2], params) @ np.asarray(x[3:6], dtype=float)


def _rk4(f, s, u, h):
    k1 = f(s, u)
    k2 = f(s + 0.5 * h * k1, u)
    k3 = f(s + 0.5 * h * k2, u)
    k4 = f(s + h * k3, u)
    return s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class NominalPlant:
    """The nonlinear robot of docs/theory.md §1 behind the plant protocol (RK4, as every engine).

    Parameters
    ----------
    params : RobotParams, optional
        Table I by default.
    """

    def __init__(self, params=None):
        self.params = params or RobotParams()
        self.robot = Robot(self.params)

    def initial(self, x0, u0=None):
        return as_vector("x0", x0, 6).copy()

    def step(self, s, u, h):
        return self.robot.rk4_step(s, np.asarray(u, dtype=float), h)

    def output(self, s):
        return s

    def describe(self):
        return {"plant": "nominal", "params": self.params.as_dict()}


class LinearPlant:
    """The robot linearised at a design point: ``xdot = A x + B u + c`` (absolute signals).

    Parameters
    ----------
    point : OperatingPoint, optional
        Design point (the paper's by default).
    params : RobotParams, optional
        Parameters the model is linearised with (Table I by default).
    method : {"zoh", "rk4"}
        ``"zoh"``: exact for torques held over the step (matrix exponential of
        ``[[A, B, c], [0, 0, 0]]``); ``"rk4"``: the classical RK4 step every
        other plant uses.

    Examples
    --------
    >>> plant = LinearPlant()
    >>> s = plant.initial([0, 0, 0, 0.02, 0, 0])
    >>> x = plant.output(plant.step(s, [-0.05, -0.05, 0.1], 1e-3))
    """

    def __init__(self, point=None, params=None, method="zoh"):
        if method not in ("zoh", "rk4"):
            raise ScenarioError(f"linear plant method must be 'zoh' or 'rk4'; got {method!r}")
        self.model = linearize(point or OperatingPoint.paper(), params or RobotParams())
        self.method = method
        self._zoh = {}

    def f(self, x, u):
        m = self.model
        return m.A @ x + m.B @ u + m.c

    def discrete(self, h):
        """``(Ad, Bd)`` with ``x[k+1] = Ad x[k] + Bd [u[k]; 1]`` (exact zero-order hold), cached per ``h``."""
        if h not in self._zoh:
            from .design import zoh  # lazy: scipy (expm) only for the linearised plant; the others need numpy alone

            m = self.model
            self._zoh[h] = zoh(m.A, np.column_stack([m.B, m.c]), h)
        return self._zoh[h]

    def initial(self, x0, u0=None):
        return as_vector("x0", x0, 6).copy()

    def step(self, s, u, h):
        u = np.asarray(u, dtype=float)
        if self.method == "rk4":
            return _rk4(self.f, s, u, h)
        Ad, Bd = self.discrete(h)
        return Ad @ s + Bd[:, :3] @ u + Bd[:, 3]

    def output(self, s):
        return s

    def describe(self):
        m = self.model
        return {"plant": "linear", "method": self.method, "point": m.point.as_dict(), "tau": m.u0.tolist(),
                "params": m.params.as_dict()}


@dataclass(frozen=True)
class HiFi:
    """What the higher-fidelity plant adds to the nominal robot (every field settable; the defaults are nominal).

    Parameters
    ----------
    M_factor, Io_factor, IQ_factor, beta_factor : float
        Factors on the robot mass ``M``, the wheel inertia ``Io``, the body
        inertia ``IQ`` and the viscous wheel friction ``beta`` [-].
    actuator_lag : float
        Time constant ``T`` of the first-order motor-current dynamics
        ``T dtau_a/dt = tau - tau_a`` [s]; 0: torques act at once.
    coulomb : float
        Coulomb friction torque ``Fc`` on each wheel [N m]; 0: none.
    coulomb_speed : float
        Wheel speed ``w_s`` of the ``tanh(w / w_s)`` smoothing [rad/s].
    substeps : int
        RK4 sub-steps per step (for stiff settings: small ``actuator_lag`` or ``coulomb_speed``).
    """

    M_factor: float = 1.0
    Io_factor: float = 1.0
    IQ_factor: float = 1.0
    beta_factor: float = 1.0
    actuator_lag: float = 0.0
    coulomb: float = 0.0
    coulomb_speed: float = 0.05
    substeps: int = 1

    def __post_init__(self):
        for f in fields(self):
            if f.name == "substeps":
                continue
            low_open = f.name in ("M_factor", "IQ_factor", "coulomb_speed")  # must stay positive
            v = finite_scalar(f"hi-fi plant parameter {f.name}", getattr(self, f.name), low=0.0, low_open=low_open)
            object.__setattr__(self, f.name, v)
        if isinstance(self.substeps, bool) or int(self.substeps) != self.substeps or self.substeps < 1:
            raise ScenarioError(f"hi-fi plant parameter substeps must be a positive integer; got {self.substeps!r}")
        object.__setattr__(self, "substeps", int(self.substeps))

    @property
    def nominal(self):
        """True if the plant reduces to the nominal robot (no lag, no Coulomb friction, factors 1)."""
        return self == HiFi(substeps=self.substeps)

    def robot_params(self, base=None):
        """``base`` (Table I by default) with the factors applied."""
        return (base or RobotParams()).scaled(M=self.M_factor, Io=self.Io_factor, IQ=self.IQ_factor,
                                              beta=self.beta_factor)

    def as_dict(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def with_(self, **kw):
        return replace(self, **kw)


class HiFiPlant:
    """The robot with actuator dynamics, Coulomb wheel friction and off-nominal parameters.

    Internal state ``s = [X, Y, phi, VX, VY, Vphi, tau_a1, tau_a2, tau_a3]``::

        xdot     = f(x, tau_a - (Fc / K) tanh(w(x) / w_s))        (f: docs/theory.md §1, scaled parameters)
        tau_adot = (tau - tau_a) / T                                (tau_a = tau when T = 0)

    with ``w(x)`` the wheel speeds of :func:`wheel_speeds`.  The motor currents
    start in steady state with the first applied torques (``tau_a(0) = u0``).

    Parameters
    ----------
    params : RobotParams, optional
        Nominal parameters (Table I by default); ``hifi``'s factors scale them.
    hifi : HiFi, optional
        Lag, Coulomb friction, factors (nominal by default).

    Examples
    --------
    >>> plant = HiFiPlant(hifi=HiFi(actuator_lag=0.005, coulomb=0.002, M_factor=1.2))
    >>> s = plant.initial([0, 0, 0, 0.02, 0, 0], [-0.05, -0.05, 0.1])
    >>> x = plant.output(plant.step(s, [-0.05, -0.05, 0.1], 1e-3))
    """

    def __init__(self, params=None, hifi=None):
        self.base = params or RobotParams()
        self.hifi = hifi or HiFi()
        self.params = self.hifi.robot_params(self.base)
        self.robot = Robot(self.params)

    def friction_torques(self, x):
        """Coulomb friction torque on each wheel [N m]: ``Fc tanh(w_i / w_s)``."""
        hf = self.hifi
        if hf.coulomb == 0.0:
            return np.zeros(3)
        # wheel_speeds(x) written out with sin(theta_i + phi) = s_i cos(phi) + c_i sin(phi) (a hot path)
        c, sn = cos(x[2]), sin(x[2])
        p = self.params
        vx, vy, wz = x[3] / p.Rw, x[4] / p.Rw, p.R * x[5] / p.Rw
        w = [-(si * c + ci * sn) * vx + (ci * c - si * sn) * vy + wz for si, ci in _WHEEL_SC]
        return np.array([hf.coulomb * tanh(wi / hf.coulomb_speed) for wi in w])

    def f(self, s, u):
        """Time derivative of the internal state for applied torques ``u``."""
        hf = self.hifi
        x = s[:6]
        lag = hf.actuator_lag > 0.0
        tau_a = s[6:] if lag else u
        tau_eff = tau_a - self.friction_torques(x) / self.params.K if hf.coulomb > 0.0 else tau_a
        out = np.empty(9)
        out[:6] = self.robot.f(x, tau_eff)
        out[6:] = (u - s[6:]) / hf.actuator_lag if lag else 0.0
        return out

    def initial(self, x0, u0=None):
        u0 = np.zeros(3) if u0 is None else as_vector("u0", u0, 3)
        return np.concatenate([as_vector("x0", x0, 6), u0])

    def step(self, s, u, h):
        u = np.asarray(u, dtype=float)
        n = self.hifi.substeps
        for _ in range(n):
            s = _rk4(self.f, s, u, h / n)
        if self.hifi.actuator_lag == 0.0:
            s[6:] = u
        return s

    def output(self, s):
        return s[:6]

    def describe(self):
        return {"plant": "hifi", "hifi": self.hifi.as_dict(), "params": self.params.as_dict()}


def make_plant(kind="nominal", params=None, point=None, hifi=None, method="zoh"):
    """A plant by name: ``"nominal"``, ``"linear"`` (at ``point``) or ``"hifi"`` (with ``hifi``)."""
    if kind == "nominal":
        return NominalPlant(params)
    if kind == "linear":
        return LinearPlant(point, params, method)
    if kind == "hifi":
        return HiFiPlant(params, hifi)
    raise ScenarioError(f"plant kind must be 'nominal', 'linear' or 'hifi'; got {kind!r}")

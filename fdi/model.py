"""The three-wheel omnidirectional robot: nonlinear model, equilibria, linearization.

State ``x = [X, Y, phi, VX, VY, Vphi]`` in the global frame, input
``u = [tau1, tau2, tau3]`` (wheel torques, N m).  Wheels sit at 30, 150 and 270
degrees in the body frame, at distance ``R`` from the centre ``Q``.  With the
transformed inputs ``U1 = tau1 + tau2 - 2 tau3``, ``U2 = tau1 - tau2``,
``U3 = tau1 + tau2 + tau3``::

    Xdot = VX,  Ydot = VY,  phidot = Vphi
    VXdot   = a2 VX - a4 VY Vphi - a1 cos(phi) U1 - sqrt(3) a1 sin(phi) U2
    VYdot   = a4 VX Vphi + a2 VY - a1 sin(phi) U1 + sqrt(3) a1 cos(phi) U2
    Vphidot = -b2 Vphi + b1 U3

with ``D = 3 Io + 2 M Rw^2``, ``a1 = K Rw / D``, ``a2 = -3 beta / D``,
``a4 = 3 Io / D``, ``b1 = R K Rw / (IQ Rw^2 + 3 Io R^2)`` and
``b2 = 3 beta R^2 / (IQ Rw^2 + 3 Io R^2)`` (docs/theory.md §1).
"""

from dataclasses import dataclass, field, fields, replace
from math import cos, sin, sqrt

import numpy as np

from ._checks import as_matrix, as_vector, finite_scalar
from .exceptions import DimensionError, ScenarioError

__all__ = ["RobotParams", "Coefficients", "OperatingPoint", "LinearModel", "Robot",
           "STATE_NAMES", "INPUT_NAMES", "T_U", "torques_to_U", "U_to_torques",
           "equilibrium_torques", "linearize", "PAPER_TORQUES"]

STATE_NAMES = ("X", "Y", "phi", "VX", "VY", "Vphi")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("tau1", "tau2", "tau3")
SQRT3 = sqrt(3.0)

#: Map from wheel torques to transformed inputs: ``U = T_U @ tau``.
T_U = np.array([[1.0, 1.0, -2.0],
                [1.0, -1.0, 0.0],
                [1.0, 1.0, 1.0]])
_T_U_INV = np.linalg.inv(T_U)

#: The paper's operating-point torques (N m).
PAPER_TORQUES = (-0.05, -0.05, 0.1)


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the robot (Table I of the paper).

    Parameters
    ----------
    Rw : float
        Wheel radius [m].
    M : float
        Robot mass [kg].
    R : float
        Distance from the centre Q to each wheel [m].
    Io : float
        Moment of inertia of one wheel [kg m^2].
    IQ : float
        Moment of inertia of the robot about Q [kg m^2].
    beta : float
        Viscous wheel friction [N m s/rad].
    K : float
        Driving torque gain [-].
    """

    Rw: float = 0.04
    M: float = 4.5
    R: float = 0.165
    Io: float = 2.416e-4
    IQ: float = 0.119025
    beta: float = 0.1983
    K: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            v = finite_scalar(f"robot parameter {f.name}", getattr(self, f.name), error=ScenarioError)
            if f.name in ("Rw", "M", "R", "IQ", "K") and v <= 0:
                raise ScenarioError(f"robot parameter {f.name} must be positive; got {v}")
            if f.name in ("Io", "beta") and v < 0:
                raise ScenarioError(f"robot parameter {f.name} must be non-negative; got {v}")
            object.__setattr__(self, f.name, v)

    def coefficients(self):
        """Return the model coefficients ``a1, a2, a4, b1, b2``."""
        D = 3.0 * self.Io + 2.0 * self.M * self.Rw ** 2
        J = self.IQ * self.Rw ** 2 + 3.0 * self.Io * self.R ** 2
        return Coefficients(a1=self.K * self.Rw / D, a2=-3.0 * self.beta / D, a4=3.0 * self.Io / D,
                            b1=self.R * self.K * self.Rw / J, b2=3.0 * self.beta * self.R ** 2 / J)

    def as_dict(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def scaled(self, **factors):
        """Return a copy with parameters multiplied by the given factors, e.g. ``M=1.2``."""
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


@dataclass(frozen=True)
class Coefficients:
    """Coefficients of the nonlinear model (docs/theory.md §1)."""

    a1: float
    a2: float
    a4: float
    b1: float
    b2: float

    def as_array(self):
        return np.array([self.a1, self.a2, self.a4, self.b1, self.b2])


def torques_to_U(tau):
    """Return the transformed inputs ``U = (U1, U2, U3)`` for wheel torques ``tau``."""
    return T_U @ as_vector("tau", tau, 3)


def U_to_torques(U):
    """Return the wheel torques for transformed inputs ``U`` (inverse of :func:`torques_to_U`)."""
    return _T_U_INV @ as_vector("U", U, 3)


def equilibrium_torques(phi, vx, vy, params=None):
    """Torques that hold the robot at heading ``phi`` and constant velocity ``(vx, vy)``.

    With ``Vphi = 0`` the equilibrium needs ``U3 = 0`` and
    ``a2 V + a1 Rot(phi) (-U1, sqrt(3) U2) = 0``.

    Examples
    --------
    >>> np.round(equilibrium_torques(0.5, 0.0, 0.02), 7)
    array([ 0.0515874, -0.0991224,  0.047535 ])
    """
    k = (params or RobotParams()).coefficients()
    c, s = cos(phi), sin(phi)
    # Rot(-phi) V, scaled: (-U1, sqrt3 U2) = -(a2/a1) Rot(-phi) V
    w1 = -(k.a2 / k.a1) * (c * vx + s * vy)
    w2 = -(k.a2 / k.a1) * (-s * vx + c * vy)
    return U_to_torques([-w1, w2 / SQRT3, 0.0])


@dataclass(frozen=True)
class OperatingPoint:
    """An operating point: heading, velocity and the torques applied there.

    ``tau=None`` takes the equilibrium torques of :func:`equilibrium_torques`.
    :meth:`paper` gives the paper's point (``VX = 0.02`` with the rounded torques
    ``(-0.05, -0.05, 0.1)``, whose exact equilibrium is ``VX = 0.0201715``).
    """

    phi: float = 0.0
    vx: float = 0.02
    vy: float = 0.0
    tau: tuple = None

    def __post_init__(self):
        for name in ("phi", "vx", "vy"):
            object.__setattr__(self, name, finite_scalar(name, getattr(self, name)))
        if self.tau is not None:
            object.__setattr__(self, "tau", tuple(as_vector("tau", self.tau, 3).tolist()))

    @classmethod
    def paper(cls):
        return cls(0.0, 0.02, 0.0, PAPER_TORQUES)

    def torques(self, params=None):
        """Torques at this point: ``tau`` if given, else the equilibrium torques."""
        if self.tau is not None:
            return np.array(self.tau)
        return equilibrium_torques(self.phi, self.vx, self.vy, params)

    def state(self, X=0.0, Y=0.0):
        """The state ``[X, Y, phi, VX, VY, 0]`` at this point."""
        return np.array([X, Y, self.phi, self.vx, self.vy, 0.0])

    def as_dict(self):
        return {"phi": self.phi, "vx": self.vx, "vy": self.vy,
                "tau": None if self.tau is None else list(self.tau)}


class Robot:
    """The nonlinear robot model.

    Parameters
    ----------
    params : RobotParams, optional
        Physical parameters; Table I by default.

    Examples
    --------
    >>> robot = Robot()
    >>> x = robot.rk4_step(np.array([0, 0, 0, 0.02, 0, 0.]), np.array(PAPER_TORQUES), 1e-3)
    """

    n, m = 6, 3

    def __init__(self, params=None):
        self.params = params or RobotParams()
        self.coef = self.params.coefficients()

    def f(self, x, u):
        """Time derivative ``xdot = f(x, u)`` (absolute signals)."""
        a1, a2, a4, b1, b2 = self.coef.a1, self.coef.a2, self.coef.a4, self.coef.b1, self.coef.b2
        phi, vx, vy, vp = x[2], x[3], x[4], x[5]
        U1 = u[0] + u[1] - 2.0 * u[2]
        U2 = u[0] - u[1]
        U3 = u[0] + u[1] + u[2]
        c, s = np.cos(phi), np.sin(phi)
        return np.array([
            vx, vy, vp,
            a2 * vx - a4 * vy * vp - a1 * c * U1 - SQRT3 * a1 * s * U2,
            a4 * vx * vp + a2 * vy - a1 * s * U1 + SQRT3 * a1 * c * U2,
            -b2 * vp + b1 * U3,
        ])

    def rk4_step(self, x, u, h):
        """One classical Runge-Kutta step of length ``h`` with ``u`` held constant."""
        k1 = self.f(x, u)
        k2 = self.f(x + 0.5 * h * k1, u)
        k3 = self.f(x + 0.5 * h * k2, u)
        k4 = self.f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def jacobians(self, x, u):
        """Analytic Jacobians ``(A, B)`` of ``f`` at ``(x, u)`` (docs/theory.md §2)."""
        a1, a2, a4, b1, b2 = self.coef.a1, self.coef.a2, self.coef.a4, self.coef.b1, self.coef.b2
        phi, vx, vy, vp = x[2], x[3], x[4], x[5]
        U1, U2, _ = T_U @ np.asarray(u, dtype=float)
        c, s = cos(phi), sin(phi)
        alpha = a1 * s * U1 - SQRT3 * a1 * c * U2
        gamma = -a1 * c * U1 - SQRT3 * a1 * s * U2
        A = np.zeros((6, 6))
        A[0, 3] = A[1, 4] = A[2, 5] = 1.0
        A[3, 2:6] = [alpha, a2, -a4 * vp, -a4 * vy]
        A[4, 2:6] = [gamma, a4 * vp, a2, a4 * vx]
        A[5, 5] = -b2
        l1, l2 = c + SQRT3 * s, c - SQRT3 * s
        l3, l4 = s - SQRT3 * c, s + SQRT3 * c
        B = np.zeros((6, 3))
        B[3] = [-a1 * l1, -a1 * l2, 2.0 * a1 * c]
        B[4] = [-a1 * l3, -a1 * l4, 2.0 * a1 * s]
        B[5] = [b1, b1, b1]
        return A, B


@dataclass(frozen=True)
class LinearModel:
    """Affine linear model ``xdot = A x + B u + c``, ``y = C x``.

    The signals are absolute (not deviations from the operating point), so the
    affine term ``c = f(x*, u*) - A x* - B u*`` is kept.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    c: np.ndarray
    x0: np.ndarray = None
    u0: np.ndarray = None
    point: OperatingPoint = None
    params: RobotParams = field(default=None)

    def __post_init__(self):
        A = as_matrix("A", self.A)
        n = A.shape[0]
        if A.shape[1] != n:
            raise DimensionError(f"A must be square; got {A.shape[0]} x {A.shape[1]}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("A", A)
        set_("B", as_matrix("B", self.B, rows=n))
        set_("C", as_matrix("C", self.C, cols=n))
        set_("c", as_vector("c", self.c, n))

    @property
    def n(self):
        return self.A.shape[0]

    @property
    def m(self):
        return self.B.shape[1]

    @property
    def p(self):
        return self.C.shape[0]


def linearize(point=None, params=None, C=None):
    """Linearize the robot at an operating point.

    Parameters
    ----------
    point : OperatingPoint, optional
        Heading, velocity and torques; the paper's point by default.
    params : RobotParams, optional
        Robot parameters; Table I by default.
    C : array_like, optional
        Output matrix (p x 6); every state is measured (``C = I6``) by default.

    Returns
    -------
    LinearModel
        ``A, B`` from the analytic Jacobians, ``C`` and the affine term ``c``.

    Examples
    --------
    >>> lm = linearize(OperatingPoint(0.5, 0.0, 0.02))
    >>> np.round(lm.c, 6)
    array([0.      , 0.      , 0.      , 0.393328, 0.      , 0.      ])
    """
    point = point or OperatingPoint.paper()
    params = params or RobotParams()
    robot = Robot(params)
    x0 = point.state()
    u0 = point.torques(params)
    A, B = robot.jacobians(x0, u0)
    c = robot.f(x0, u0) - A @ x0 - B @ u0
    C = np.eye(6) if C is None else as_matrix("C", C, cols=6)
    return LinearModel(A=A, B=B, C=C, c=c, x0=x0, u0=u0, point=point, params=params)

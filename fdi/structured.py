"""A structured bank that tells wheel faults from sensor faults.

The wheel bank (:func:`fdi.design.design_bank`, :func:`fdi.decoupling.design_moving_bank`)
isolates the three actuators, but every measured channel feeds it, so a biased,
drifting or frozen sensor makes it flag wheels.  With six outputs and nine
faults (three wheels, six sensors) no bank can give every fault a residual of
its own; a *structured* bank instead makes every residual blind to a chosen set
of faults, so that each fault lights a distinct set of residuals (Gertler's
structured residuals).  Here, every residual is a Massoumnia generator
``wdot = F w - E y + G u (+ P n)``, ``r = M w - H y`` of the robot model (the
equations ``F P = P A + E C``, ``M P = H C``, ``G = P B`` hold and are tested),
in the coordinates of the wheel bank's scheme (``y``; or ``z`` and the known input ``n``
of :mod:`fdi.decoupling`):

``W1, W2, W3`` (wheel generators)
    the wheel bank itself, on every measured output: each blind to the other
    two wheels; their latches and the stop they trigger are the wheel bank's;
``V1, V2, V3`` (when ``X`` or ``Y`` is measured)
    the wheel bank designed on ``phi, VX, VY, Vphi`` only: also blind to the
    position sensors ``X`` and ``Y``, they tell a position fault from a velocity one;
``KX, KY, Kphi`` (kinematic generators)
    ``Xdot = VX``, ``Ydot = VY``, ``phidot = Vphi`` as first-order observers,
    ``w = p_hat``, ``wdot = v + l (p - w)``, ``r = p - w``: the kinematics carry
    no torque, so these are blind to every wheel fault, exactly, at every
    heading and speed (``P L_i = 0``); each sees its two sensors;
``Yaw`` (the yaw generator)
    ``Vphidot = -b2 Vphi + b1 (tau1 + tau2 + tau3)`` as an observer: it sees
    every wheel and the ``Vphi`` sensor, and is blind to ``X, Y, phi, VX, VY``.

Structure (which residual a fault lights, from the generators: :meth:`StructuredDesign.structure`)::

              w1  w2  w3   X   Y  phi  VX  VY  Vphi
    W1         1   .   .   1   1   1    1   1   1
    W2         .   1   .   1   1   1    1   1   1
    W3         .   .   1   1   1   1    1   1   1
    V1         1   .   .   .   .   1    1   1   1
    V2         .   1   .   .   .   1    1   1   1
    V3         .   .   1   .   .   1    1   1   1
    KX         .   .   .   1   .   .    1   .   .
    KY         .   .   .   .   1   .    .   1   .
    Kphi       .   .   .   .   .   1    .   .   1
    Yaw        1   1   1   .   .   .    .   .   1

Every column differs, and no sensor column equals a wheel column or a union of
wheel columns (those never light a ``K``).  Without ``X`` (or ``Y``) measured
``KX`` (``KY``) does not exist; :meth:`StructuredDesign.unseparable` names the
pairs whose columns then coincide.

Decision (:func:`decide`, from the latch times alone, so that every engine, FMU and
log reaches the same verdict):

* a sensor fault is detected at the first latch of a ``K``; ``Kphi`` names
  ``Vphi`` if ``Yaw`` has latched by then, else ``phi``; ``KX`` names ``VX`` once a
  ``V`` generator has latched (at once if one has), else ``X`` after
  :data:`SENSOR_CONFIRM` seconds without one (``KY`` likewise ``VY`` or ``Y``): a
  drifting velocity can reach ``KX`` before it lights the wheel generators;
* wheel ``i`` is declared when both ``W_i`` and ``Yaw`` have latched (at the later
  of the two), no ``K`` has latched at or before that sample, and not all three
  wheel generators are *elevated* (above :data:`ELEVATED` times the threshold):
  one or two wheel faults leave a wheel generator at its noise (each is blind to
  the other wheels), a ``Vphi`` fault lights all three; after a sensor fault is
  detected no wheel is declared.

A sensor fault on ``X, Y, phi, VX`` or ``VY`` never lights ``Yaw``, so it can never
be declared a wheel; a wheel fault never lights a ``K``, so it can never be
declared a sensor.  A ``Vphi`` fault lights ``Yaw`` and all three wheel
generators, and is held back by the elevation rule until ``Kphi`` names it
(the campaigns measure the rest).
"""

from dataclasses import dataclass, field

import numpy as np

from .decoupling import SIGNAL_ORDER, BodyFrameGenerator, _signals, design_moving_bank, measured_names, signal_map
from .design import DiscreteGenerator, ResidualGenerator, design_bank, zoh
from .evaluation import window_samples
from .exceptions import DesignError
from .model import STATE_NAMES, T_U, RobotParams, linearize

__all__ = ["FAULT_NAMES", "StructuredDesign", "design_structured_bank", "decide",
           "DEFAULT_SENSOR_POLE", "SENSOR_GAIN", "SENSOR_CONFIRM", "ELEVATED"]

#: The faults of the structure matrix's columns.
FAULT_NAMES = ("w1", "w2", "w3") + STATE_NAMES
#: Observer gain ``l`` [1/s] of the kinematic and yaw generators (their pole is ``-l``, ``-(b2 + l)`` for Yaw).
DEFAULT_SENSOR_POLE = 2.0
#: Seconds a position channel (X, Y) waits after its kinematic generator latched for a wheel generator to latch,
#: which names the velocity (VX, VY) instead: a drifting velocity can reach KX before the wheel generators.
SENSOR_CONFIRM = 1.0
#: Fraction of the threshold above which a residual counts as elevated (its first crossing is recorded beside its
#: latch): a wheel is not declared while all three wheel generators are elevated, which one or two wheel faults
#: never make them (each is blind to the other wheels), and a rate sensor's fault does.
ELEVATED = 0.5
#: Noise level of each sensor residual's moving average, as a multiple of the wheel generators' mean level (the
#: residuals are scaled to it): the kinematic and yaw relations hold exactly, with no model error to leave room for,
#: so they are made this much more sensitive than the wheel generators under the one threshold.
SENSOR_GAIN = 2.5
#: Relations of the kinematic generators: (name, position state, velocity state).
_KINEMATIC = (("KX", "X", "VX"), ("KY", "Y", "VY"), ("Kphi", "phi", "Vphi"))
#: Relative size below which a transfer counts as zero in the structure.
_RTOL = 1e-9
#: A generic measured state (heading, velocities, rate all non-zero) at which sensor-fault signatures are taken.
_GENERIC = dict(zip(STATE_NAMES, (0.3, -0.2, 0.7, 0.03, -0.02, 0.1)))


def _kinematic(name, pos, vel, measured, l, decoupled):
    """The observer ``w = pos_hat``, ``wdot = vel + l (pos - w)``, ``r = pos - w`` as a generator (p columns)."""
    p = len(measured)
    E = np.zeros((1, p))
    H = np.zeros((1, p))
    P = np.zeros((1, 6))
    E[0, measured.index(pos)] = -l
    E[0, measured.index(vel)] = -1.0     # decoupled: vb_x (vb_y) here, and n0 (n1) through P: together VX (VY)
    H[0, measured.index(pos)] = -1.0
    P[0, STATE_NAMES.index(pos)] = 1.0
    return ResidualGenerator(name, np.array([[-l]]), E, np.zeros((1, 3)), np.array([[-1.0]]), H, P, np.zeros(1),
                             np.zeros((6, 1)), np.array([-l]), np.zeros((6, 0)),
                             info={"relation": f"d{pos}/dt = {vel}", "decoupled": decoupled})


def _yaw(measured, params, l):
    """The observer of ``Vphidot = -b2 Vphi + b1 U3``: ``wdot = -(b2 + l) w + l Vphi + b1 U3 u``, ``r = Vphi - w``."""
    k = params.coefficients()
    p = len(measured)
    E = np.zeros((1, p))
    H = np.zeros((1, p))
    E[0, measured.index("Vphi")] = -l
    H[0, measured.index("Vphi")] = -1.0
    P = np.zeros((1, 6))
    P[0, 5] = 1.0
    return ResidualGenerator("Yaw", np.array([[-(k.b2 + l)]]), E, (k.b1 * T_U[2]).reshape(1, 3), np.array([[-1.0]]),
                             H, P, np.zeros(1), np.zeros((6, 1)), np.array([-(k.b2 + l)]), np.zeros((6, 0)),
                             info={"relation": "dVphi/dt = -b2 Vphi + b1 (tau1 + tau2 + tau3)"})


def _rename(g, name, E=None, H=None, outputs=""):
    return ResidualGenerator(name, g.F, g.E if E is None else E, g.G, g.M, g.H if H is None else H, g.P, g.Pc, g.D,
                             g.poles, g.S, info=dict(g.info, actuator=g.fault, outputs=outputs))


def _embed(g, cols, p):
    """A wheel generator designed on phi, VX, VY, Vphi, with zero columns for the other outputs (p in all)."""
    E = np.zeros((g.E.shape[0], p))
    H = np.zeros((g.H.shape[0], p))
    E[:, cols] = g.E
    H[:, cols] = g.H
    return _rename(g, f"V{g.fault}", E, H, "phi, VX, VY, Vphi")


@dataclass
class StructuredDesign:
    """The structured bank: wheel generators ``W1..W3``, then the sensor generators that exist.

    Attributes
    ----------
    generators : list of ResidualGenerator
        ``fault`` is the residual's name (``"W1"``, ..., ``"KX"``, ``"Yaw"``).
    names : tuple of str
        The residuals' names, in order.
    measured : tuple of str
        Measured states in the order of ``y``.
    scheme : {"decoupled", "fixed"}
    wheel_design : DiagnoserDesign or MovingDesign
        The wheel bank on ``phi, VX, VY, Vphi`` it takes ``W1..W3`` from.
    scale : ndarray
        Factor each residual was multiplied by (1 for the wheel generators), so that every sensor residual's moving
        average has :data:`SENSOR_GAIN` times the wheel generators' mean noise level and one threshold serves them
        all (:meth:`noise_levels`).
    """

    generators: list
    names: tuple
    measured: tuple
    scheme: str
    wheel_design: object
    params: RobotParams
    scale: np.ndarray = field(default=None)

    @property
    def signals(self):
        """The signal map of the whole measurement (:func:`fdi.decoupling.signal_map`)."""
        return signal_map(self.measured)

    def body(self, y):
        """``(z, n)`` of measurements ``y`` (rows): the body-frame map of the whole measurement."""
        return _signals(y, self.signals, self.coef[2] - 1.0)

    @property
    def coef(self):
        return self.params.coefficients().as_array()

    # ---------------------------------------------------------------------------------------------- structure

    def _model(self):
        """``(A, B)`` the generators satisfy: the body-frame model, or the fixed scheme's linearisation."""
        m = self.wheel_design.model
        return m.A, m.B

    def _sensor_signatures(self):
        """Per sensor channel: (``delta`` of what ``H``/``E`` multiply, ``delta`` of the known input ``n``) for a unit
        fault at the generic state, linearised (central differences of the measurement map)."""
        y0 = np.array([_GENERIC[n] for n in self.measured])
        out = {}
        for j, name in enumerate(self.measured):
            d = np.zeros_like(y0)
            d[j] = 1e-6
            if self.scheme == "decoupled":
                (zp, np_), (zm, nm) = self.body(y0 + d), self.body(y0 - d)
                out[name] = ((zp - zm) / 2e-6, (np_ - nm) / 2e-6)
            else:
                out[name] = (d / 1e-6, np.zeros(6))
        return out

    def structure_matrix(self):
        """``S[r, f]``: size of residual ``r``'s response to fault ``f`` (columns :data:`FAULT_NAMES`; NaN for a
        channel not measured): the largest of ``|H delta|`` and ``|M F^k b|`` (``k < order``) with ``b`` the fault's
        input to the filter, ``P L_i`` for wheel ``i`` and ``-E delta + P delta_n`` for a sensor."""
        A, B = self._model()
        sig = self._sensor_signatures()
        S = np.full((len(self.generators), len(FAULT_NAMES)), np.nan)
        for r, g in enumerate(self.generators):
            powers = [np.linalg.matrix_power(g.F, k) for k in range(g.order)]

            def size(b, direct):
                return max([float(np.abs(direct).max(initial=0.0))] +
                           [float(np.abs(g.M @ Fk @ b).max(initial=0.0)) for Fk in powers])
            for i in range(3):
                S[r, i] = size(g.P @ B[:, i], np.zeros(1))
            for name, (dz, dn) in sig.items():
                S[r, 3 + STATE_NAMES.index(name)] = size(-g.E @ dz + g.P @ dn, g.H @ dz)
        return S

    def structure(self):
        """Boolean structure: residual ``r`` responds to fault ``f`` (False for a channel not measured)."""
        S = self.structure_matrix()
        scale = np.nanmax(S, axis=1, keepdims=True)
        with np.errstate(invalid="ignore"):
            return np.nan_to_num(S) > _RTOL * np.maximum(scale, 1e-300)

    def unseparable(self):
        """Pairs of faults (names of :data:`FAULT_NAMES`, measured channels only) whose structure columns coincide,
        and faults no residual responds to: ``(pairs, undetectable)``."""
        S = self.structure()
        faults = [f for j, f in enumerate(FAULT_NAMES) if j < 3 or f in self.measured]
        cols = {f: tuple(S[:, FAULT_NAMES.index(f)]) for f in faults}
        pairs = [(a, b) for i, a in enumerate(faults) for b in faults[i + 1:] if cols[a] == cols[b] and any(cols[a])]
        return pairs, [f for f in faults if not any(cols[f])]

    def format_structure(self):
        """The structure as text (rows: residuals, columns: faults; ``-`` for a channel not measured)."""
        S = self.structure()
        head = "        " + " ".join(f"{f:>4}" for f in FAULT_NAMES)
        lines = [head]
        for r, name in enumerate(self.names):
            cells = []
            for j, f in enumerate(FAULT_NAMES):
                cells.append("   -" if j >= 3 and f not in self.measured else ("   1" if S[r, j] else "   ."))
            lines.append(f"{name:<8}" + " ".join(cells))
        pairs, blind = self.unseparable()
        if pairs:
            lines.append("cannot be told apart: " + ", ".join(f"{a} and {b}" for a, b in pairs))
        else:
            lines.append("every single fault lights a distinct set of residuals")
        if blind:
            lines.append("no residual responds to: " + ", ".join(blind))
        kin = [r for r, n in enumerate(self.names) if n.startswith("K")]
        unnamed = [f for f in self.measured if f not in blind and not S[kin, FAULT_NAMES.index(f)].any()]
        if unnamed:
            lines.append("no kinematic residual sees " + ", ".join(unnamed) + ": detected (reported as unexplained), "
                         "never declared a sensor nor a wheel")
        return "\n".join(lines)

    # --------------------------------------------------------------------------------------- discretisation

    @property
    def stops(self):
        """Which residuals stop the robot when they latch: all but ``Yaw`` (it sees every wheel first, and a stop on
        it alone would leave the wheel generators no torque to isolate with)."""
        return np.array([n[0] in "WK" for n in self.names])

    def _velocity_columns(self, vel, width):
        """Coefficients on the filter input (``[y; u; 1]`` or ``[z; u; n]``) that give the velocity ``vel``."""
        p = len(self.measured)
        c = np.zeros(width)
        c[self.measured.index(vel)] = 1.0
        if self.scheme == "decoupled" and vel in ("VX", "VY"):   # VX = vb_x + n_1, VY = vb_y + n_2
            c[p + 3 + ("VX", "VY").index(vel)] = 1.0
        return c

    def _discrete_kinematic(self, g, name, h, width):
        """``dpos/dt = vel`` by the trapezoidal rule, one sample late: ``w_k = [pos_{k-1}, pos_hat_{k-1},
        vel_{k-1}]``, ``pos_hat_k = pos_hat_{k-1} + h/2 (vel_{k-1} + vel_k) + g (pos_{k-1} - pos_hat_{k-1})``,
        ``r_k = s (pos_{k-1} - pos_hat_{k-1})``, ``g = 1 - exp(-l h)``.  The zero-order hold of the continuous
        observer would hold the velocity over the step, an error of the acceleration times h/2 per step (0.01 rad
        while a spin starts at the torque limit); the trapezoid is exact for a velocity linear over the step,
        which it is to within the plant's damping over 1 ms.  No torque enters: it stays blind to the wheels."""
        pos, vel = {"KX": ("X", "VX"), "KY": ("Y", "VY"), "Kphi": ("phi", "Vphi")}[name]
        l = -float(g.F[0, 0])
        gain = 1.0 - np.exp(-l * h)
        Ad = np.array([[0.0, 0.0, 0.0], [gain, 1.0 - gain, h / 2], [0.0, 0.0, 0.0]])
        Bd = np.zeros((3, width))
        Bd[0, self.measured.index(pos)] = 1.0
        v = self._velocity_columns(vel, width)
        Bd[1] = (h / 2) * v
        Bd[2] = v
        s = -float(g.M[0, 0])            # the scale of the residual (the continuous generator's M = -s)
        M = np.array([[s, -s, 0.0]])
        P = np.zeros((3, 6))
        P[0, STATE_NAMES.index(pos)] = P[1, STATE_NAMES.index(pos)] = 1.0
        return Ad, Bd, M, np.zeros((1, len(self.measured))), P

    def _discrete_yaw(self, g, h, width):
        """The yaw observer on the exact discrete yaw dynamics (the torque is held over the step, the yaw rate
        obeys ``Vphi_{k+1} = a Vphi_k + b U3_k`` exactly): ``w_{k+1} = a w_k + b U3_k + L (Vphi_k - w_k)`` with
        ``a - L = exp(-(b2 + l) h)``, the continuous observer's pole; the error is ``e_{k+1} = (a - L) e_k``."""
        k = self.params.coefficients()
        a = np.exp(-k.b2 * h)
        b = k.b1 * (1.0 - a) / k.b2
        L = a - np.exp(float(g.F[0, 0]) * h)
        p = len(self.measured)
        Bd = np.zeros((1, width))
        Bd[0, self.measured.index("Vphi")] = L
        Bd[0, p:p + 3] = b * T_U[2]
        return np.array([[a - L]]), Bd, g.M.copy(), g.H.copy(), g.P.copy()

    def discretize(self, h):
        """Every generator at ``h``: ``BodyFrameGenerator`` (decoupled; ``Bd`` on ``[z; u; n]``) or
        ``DiscreteGenerator`` (fixed; ``Bd`` on ``[y; u; 1]``), in the order of :attr:`names`.  The wheel
        generators are the exact ZOH of their continuous filters; the kinematic ones use the trapezoidal rule
        (:meth:`_discrete_kinematic`), the yaw one the exact discrete yaw dynamics (:meth:`_discrete_yaw`)."""
        out = []
        p = len(self.measured)
        width = p + 3 + (6 if self.scheme == "decoupled" else 1)
        for name, g in zip(self.names, self.generators):
            if name.startswith("K"):
                Ad, Bd, M, H, P = self._discrete_kinematic(g, name, h, width)
            elif name == "Yaw":
                Ad, Bd, M, H, P = self._discrete_yaw(g, h, width)
            elif self.scheme == "decoupled":
                Ad, Bd = zoh(g.F, np.hstack([-g.E, g.G, g.P]), h)
                M, H, P = g.M.copy(), g.H.copy(), g.P.copy()
            else:
                Ad, Bd = zoh(g.F, np.hstack([-g.E, g.G, g.Pc.reshape(-1, 1)]), h)
                M, H, P = g.M.copy(), g.H.copy(), g.P.copy()
            if self.scheme == "decoupled":
                out.append(BodyFrameGenerator(name, h, Ad, Bd, M, H, P, self.signals.copy(), self.coef.copy()))
            else:
                out.append(DiscreteGenerator(name, float(h), Ad, Bd, M, H, P))
        return out

    def noise_levels(self, h, window, variance=1e-6):
        """RMS of each moving-averaged residual's norm under white measurement noise of ``variance`` on every
        output (the stationary covariance of the discrete filter, exact for the linear part)."""
        from scipy.linalg import solve_discrete_lyapunov  # lazy: scipy only where a bank is designed
        nw = window_samples(window, h)
        p = len(self.measured)
        sig = self._sensor_signatures()                       # what a unit change of each reading does to z and n
        Jz = np.column_stack([sig[n][0] for n in self.measured])
        Jn = np.column_stack([sig[n][1] for n in self.measured])
        out = []
        for dg in self.discretize(h):
            Bv = dg.Bd[:, :p] @ Jz + (dg.Bd[:, p + 3:] @ Jn if self.scheme == "decoupled" else 0.0)
            Hv = dg.H @ Jz
            Sv = variance * np.eye(p)
            Sw = solve_discrete_lyapunov(dg.Ad, Bv @ Sv @ Bv.T)
            R0 = dg.M @ Sw @ dg.M.T + Hv @ Sv @ Hv.T
            total = nw * np.trace(R0)
            Ak = np.eye(dg.order)
            for tau in range(1, nw):
                Rt = dg.M @ (Ak @ dg.Ad @ Sw @ dg.M.T - Ak @ Bv @ Sv @ Hv.T)
                total += 2 * (nw - tau) * np.trace(Rt)
                Ak = Ak @ dg.Ad
            out.append(np.sqrt(max(total, 0.0)) / nw)
        return np.array(out)

    def __str__(self):
        extra = [n for n in self.names[3:]]
        return (f"Structured bank ({self.scheme}): the wheel bank W1..W3, and {', '.join(extra)}\n"
                f"measured: {', '.join(self.measured)}\n" + self.format_structure())


def design_structured_bank(params=None, C=None, scheme="decoupled", point=None, poles=None, sensor_pole=None,
                           h=1e-3, window=0.1, atol=None):
    """Design the structured bank (module docstring).

    Parameters
    ----------
    params : RobotParams, optional
        Design parameters (Table I by default).
    C : array_like, optional
        Rows of the identity selecting the measured states; every state by default.  ``phi, VX, VY, Vphi``
        must be measured; ``X`` and ``Y`` give ``KX`` and ``KY``.
    scheme : {"decoupled", "fixed"}
        The wheel bank's scheme; ``"fixed"`` designs it at ``point``.
    point : OperatingPoint, optional
        Design point of the fixed scheme.
    poles : array_like, optional
        Poles of the wheel generators (their default otherwise).
    sensor_pole : float, optional
        Observer gain ``l`` of the kinematic and yaw generators [1/s] (:data:`DEFAULT_SENSOR_POLE`).
    h, window : float
        Sample time and moving-average window the residuals are scaled for (:attr:`StructuredDesign.scale`).

    Raises
    ------
    DesignError
        ``phi``, ``VX``, ``VY`` or ``Vphi`` not measured, or ``sensor_pole`` not positive.
    """
    params = params or RobotParams()
    C = np.eye(6) if C is None else np.asarray(C, dtype=float)
    measured = measured_names(C)
    missing = [s for s in SIGNAL_ORDER[:4] if s not in measured]
    if missing:
        raise DesignError(f"the structured bank needs phi, VX, VY and Vphi measured; {', '.join(missing)} "
                          f"{'is' if len(missing) == 1 else 'are'} not", None, "measurement")
    l = DEFAULT_SENSOR_POLE if sensor_pole is None else float(sensor_pole)
    if not np.isfinite(l) or l <= 0:
        raise DesignError(f"sensor_pole must be a positive number (the observers' gain l, 1/s); got {sensor_pole}",
                          None, "poles")
    cols = [measured.index(n) for n in ("phi", "VX", "VY", "Vphi")]
    Cv = np.eye(6)[[STATE_NAMES.index(n) for n in ("phi", "VX", "VY", "Vphi")]]
    if scheme not in ("decoupled", "fixed"):
        raise DesignError(f"scheme must be 'decoupled' or 'fixed'; got {scheme!r}", None, "scheme")
    if scheme == "fixed" and point is None:
        raise DesignError("the fixed scheme needs a design point", None, "point")

    def bank(Cm):
        if scheme == "decoupled":
            return design_moving_bank(params, Cm, poles=poles, atol=atol)
        return design_bank(linearize(point, params, Cm), poles=poles, atol=atol)
    wheel = bank(C)      # today's wheel bank, on every measured output: its latches are the wheels' as without
    gens = [_rename(g, f"W{g.fault}", outputs=", ".join(measured)) for g in wheel.generators]
    if len(measured) > 4:  # X or Y measured: the wheel bank without them, blind to the position sensors
        gens += [_embed(g, cols, len(measured)) for g in bank(Cv).generators]
    for name, pos, vel in _KINEMATIC:
        if pos in measured:
            gens.append(_kinematic(name, pos, vel, measured, l, scheme == "decoupled"))
    gens.append(_yaw(measured, params, l))
    d = StructuredDesign(gens, tuple(g.fault for g in gens), measured, scheme, wheel, params)
    levels = d.noise_levels(h, window)
    target = SENSOR_GAIN * float(levels[:3].mean())
    sensor = np.array([n.startswith("K") or n == "Yaw" for n in d.names])
    d.scale = np.where(sensor, target / levels, 1.0)
    for g, s, is_sensor in zip(gens, d.scale, sensor):
        if is_sensor:
            g.M = g.M * s
            g.H = g.H * s
    return d


def decide(latch, names, confirm=1000, elevated=None):
    """The verdict of a structured bank from its residuals' latch steps (module docstring).

    Parameters
    ----------
    latch : sequence of int or None
        Latch step of each residual (None: never), in the order of ``names``.
    names : sequence of str
        The residuals' names (:attr:`StructuredDesign.names`).
    confirm : int
        Samples a position channel waits, after its ``K`` latched, for a wheel generator that would name the
        velocity instead (:data:`SENSOR_CONFIRM` seconds at the sample time).
    elevated : sequence of int or None, optional
        First step each residual exceeded :data:`ELEVATED` times the threshold (None: never); without it no wheel
        declaration is held back.

    Returns
    -------
    dict
        ``wheels``: ``{actuator: step}`` of the wheels declared; ``sensors``: ``{channel: step}`` (the step the
        channel is known); ``sensor_detected``: the first ``K`` latch (the class is known), or None;
        ``unexplained``: the first latch that no verdict accounts for (a wheel generator without ``Yaw``, or
        ``Yaw`` alone), or None.
    """
    at = {n: (None if k is None or k < 0 else int(k)) for n, k in zip(names, latch)}
    never = float("inf")

    def t(n):
        v = at.get(n)
        return never if v is None else v
    v = "V" if "V1" in at else "W"     # the wheel generators blind to X and Y, when X or Y is measured
    first_wheel_gen = min(t(f"{v}1"), t(f"{v}2"), t(f"{v}3"))
    sensors = {}
    detected = never
    for name, pos, vel in _KINEMATIC:
        k = t(name)
        if k == never:
            continue
        detected = min(detected, k)
        if name == "Kphi":      # Yaw is blind to phi, and quick on a Vphi fault
            ch, at_k = (vel, k) if t("Yaw") <= k else (pos, k)
        elif first_wheel_gen <= k + confirm:   # the velocity's fault lights V1..V3, the position's not
            ch, at_k = vel, max(k, first_wheel_gen)
        else:
            ch, at_k = pos, k + confirm
        sensors[ch] = int(at_k)
    up = {n: (None if k is None or k < 0 else int(k)) for n, k in zip(names, elevated or [None] * len(at))}
    all_up = max((never if up.get(f"W{i}") is None else up[f"W{i}"]) for i in (1, 2, 3)) if elevated else never
    wheels = {}
    for i in (1, 2, 3):
        k = max(t(f"W{i}"), t("Yaw"))
        if k < never and k < detected and k < all_up:
            wheels[i] = int(k)
    latched = [k for k in at.values() if k is not None]
    unexplained = min(latched) if latched and not sensors and not wheels else None
    return {"wheels": wheels, "sensors": sensors, "sensor_detected": None if detected == never else int(detected),
            "unexplained": unexplained}

"""A diagnoser that holds at every heading and speed: exact decoupling of the measured nonlinearity.

A bank designed at one operating point (:func:`fdi.design.design`) false-alarms
once the robot turns: the fault signatures ``L_i = B_i(phi)`` rotate with the
heading and the velocity products change.  Here the nonlinearity is moved into
signals the diagnoser measures, so that one linear design holds everywhere.

Body-frame coordinates
----------------------
With the body velocities ``vb = Rot(-phi) [VX, VY]`` (``Rot(a)`` the rotation by
``a``, ``J = [[0, -1], [1, 0]]``, ``d/dt Rot(-phi) = -Vphi J Rot(-phi)``) the
model of :mod:`fdi.model` becomes::

    vbdot = a2 vb + (a4 - 1) Vphi J vb + a1 [-U1, sqrt(3) U2]

so in ``z = T(x) = [X, Y, phi, vb_x, vb_y, Vphi]``::

    zdot = A_z z + B_z u + n(x),
    n(x) = [VX - vb_x, VY - vb_y, 0, -(a4 - 1) Vphi vb_y, (a4 - 1) Vphi vb_x, 0]

where ``A_z`` and ``B_z`` are the linearisation at ``phi = 0`` and zero
velocity (integrators ``X <- vb_x``, ``Y <- vb_y``, ``phi <- Vphi``; ``a2`` on
``vb``; ``-b2`` on ``Vphi``) and ``B_z`` is constant: the actuator signature
``dT/dx B_i(x)`` is the column ``i`` of ``B(phi = 0)`` at every state, because
``Rot(-phi)`` undoes the rotation of the wheel forces.  ``n`` is a known signal:
it is computed from the measurement.

The generators
--------------
:func:`fdi.design.design_bank` designs today's generators on the linear,
time-invariant model ``(A_z, B_z, C)`` (``C`` selects measured states, so the
measured part of ``z`` is ``C z``).  Each runs on the transformed measurement
with ``n`` as a known input, in the conventions of :mod:`fdi.design` (the
affine term ``P c`` replaced by ``P n``)::

    wdot = F w - E (C z) + G u + P n(y),     r = M w - H (C z),     w(0) = P T(x0)

With ``F P = P A_z + E C`` and ``M P = H C`` the error ``e = w - P z`` obeys
``edot = F e - P B_z,i m_i``, ``r = M e``: exactly, for the nonlinear plant, at
any heading and speed, up to sensor noise and the sampling of ``y``.

The transform and ``n`` need ``phi``, ``VX``, ``VY`` and ``Vphi``; ``X`` and
``Y`` need not be measured (they are unobservable then, ``S*`` contains them and
``P`` ignores them).  A measurement without one of the four is refused with a
:class:`fdi.exceptions.DesignError` (condition ``"measurement"``) that points to
the fixed-point diagnoser (``scheme="fixed"`` of :class:`fdi.simulation.Scenario`).

Signal maps
-----------
The measured output ``y`` holds the measured states in the order of the rows of
``C``.  A *signal map* ``idx`` gives the positions in ``y`` of
``phi, VX, VY, Vphi, X, Y`` (:data:`SIGNAL_ORDER`), ``-1`` for a state that is
not measured.  ``z`` has the layout of ``y`` with ``VX, VY`` replaced by
``vb_x, vb_y``; ``n`` always has six entries (the full state).
:func:`to_body` and :func:`known_input` are the vectorised NumPy maps;
:func:`body_signals` is the compiled one-sample version for the engine's inner
loop, and :func:`body_signals_rows` runs it over many samples.
"""

from dataclasses import dataclass, field
from math import cos, sin

import numpy as np

from ._checks import as_matrix, as_vector, finite_scalar
from ._jit import kernel
from .design import DiagnoserDesign, DiscreteGenerator, design_bank, discrete_export, format_design, zoh
from .evaluation import OnlineDiagnoser
from .exceptions import DesignError, DimensionError, ScenarioError
from .model import SQRT3, STATE_NAMES, T_U, Coefficients, LinearModel, RobotParams

__all__ = ["SIGNAL_ORDER", "BodyFrameGenerator", "MovingDesign", "MovingOnlineDiagnoser", "body_frame_model",
           "body_signals", "body_signals_rows", "body_state", "design_moving_bank", "known_input", "measured_names",
           "signal_map", "to_body"]

#: Order of the entries of a signal map: positions in ``y`` of these states (-1: not measured).
SIGNAL_ORDER = ("phi", "VX", "VY", "Vphi", "X", "Y")
#: States the transform and the known input cannot do without.
REQUIRED = ("phi", "VX", "VY", "Vphi")


# ----------------------------------------------------------------------------------------------- the model

def body_frame_model(params=None, C=None):
    """The linear, time-invariant body-frame model ``zdot = A_z z + B_z u``, ``y_z = C z``.

    Parameters
    ----------
    params : RobotParams, optional
        Robot parameters; Table I by default.
    C : array_like, optional
        Output matrix (p x 6); every state by default.  For the body-frame
        diagnoser it must select measured states (see :func:`signal_map`); this
        function does not check that.

    Returns
    -------
    LinearModel
        ``A_z``, ``B_z`` (the linearisation at ``phi = 0``, zero velocity, zero
        torques), ``C``, ``c = 0``.  ``x0``, ``u0`` and ``point`` are None: the
        model is not a linearisation about a point but holds, with the known
        input ``n`` of :func:`known_input`, at every state.

    Examples
    --------
    >>> m = body_frame_model()
    >>> np.round(m.B[3:], 4)
    array([[-2.6447, -2.6447,  5.2893],
           [ 4.5807, -4.5807,  0.    ],
           [31.4027, 31.4027, 31.4027]])
    """
    params = params or RobotParams()
    k = params.coefficients()
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = A[4, 4] = k.a2
    A[5, 5] = -k.b2
    B = np.zeros((6, 3))
    B[3] = -k.a1 * T_U[0]                     # a1 (-U1)
    B[4] = (SQRT3 * k.a1) * T_U[1]            # a1 sqrt(3) U2
    B[5] = k.b1 * T_U[2]                      # b1 U3
    C = np.eye(6) if C is None else as_matrix("C", C, cols=6)
    return LinearModel(A=A, B=B, C=C, c=np.zeros(6), params=params)


# -------------------------------------------------------------------------------------------- signal maps

def measured_names(C):
    """Names of the states a selection matrix ``C`` measures, in the order of its rows.

    Raises
    ------
    DesignError
        A row of ``C`` is not a row of the identity, or a state is measured twice
        (condition ``"measurement"``): the body-frame transform works on measured
        states, not on combinations of them.
    """
    C = as_matrix("C", C, cols=6)
    names = []
    for r, row in enumerate(C):
        nz = np.flatnonzero(row)
        if nz.size != 1 or row[nz[0]] != 1.0:
            raise DesignError(f"C row {r + 1} is {row.tolist()}, not a row of the identity; the body-frame "
                              "diagnoser needs y to measure states one by one (use the fixed-point diagnoser, "
                              "scheme=\"fixed\", for other outputs)", None, "measurement")
        name = STATE_NAMES[nz[0]]
        if name in names:
            raise DesignError(f"C measures {name} twice (rows {names.index(name) + 1} and {r + 1}); expected each "
                              "state at most once", None, "measurement")
        names.append(name)
    return tuple(names)


def signal_map(measured):
    """The signal map of a measurement: positions in ``y`` of ``phi, VX, VY, Vphi, X, Y``.

    Parameters
    ----------
    measured : array_like or sequence of str
        The output matrix ``C`` (rows of the identity), or the names of the
        measured states in the order of ``y`` (from :data:`fdi.model.STATE_NAMES`).

    Returns
    -------
    ndarray of int64, shape (6,)
        In the order of :data:`SIGNAL_ORDER`; ``-1`` for a state not measured.

    Raises
    ------
    DesignError
        ``phi``, ``VX``, ``VY`` or ``Vphi`` is not measured (condition ``"measurement"``).

    Examples
    --------
    >>> signal_map(["phi", "VX", "VY", "Vphi"]).tolist()
    [0, 1, 2, 3, -1, -1]
    """
    kind = np.asarray(measured).dtype.kind
    if kind in "biuf":
        names = measured_names(measured)
    else:
        names = (measured,) if isinstance(measured, str) else tuple(measured)
        bad = [s for s in names if s not in STATE_NAMES]
        if bad:
            raise DimensionError(f"measured states {bad} are not state names; expected names from {STATE_NAMES}")
        if len(set(names)) != len(names):
            raise DesignError(f"measured states {list(names)} name a state twice", None, "measurement")
    missing = [s for s in REQUIRED if s not in names]
    if missing:
        raise DesignError(
            f"the body-frame (moving) diagnoser needs {', '.join(REQUIRED)} measured, but {', '.join(missing)} "
            f"{'is' if len(missing) == 1 else 'are'} not: the heading-dependent terms Rot(-phi) [VX, VY] and the "
            "velocity products Vphi vb must be known signals; use the fixed-point diagnoser (scheme=\"fixed\")",
            None, "measurement")
    return np.array([names.index(s) if s in names else -1 for s in SIGNAL_ORDER], dtype=np.int64)


def _as_map(measured):
    """A signal map from ``C``, state names, or a signal map (int array of :data:`SIGNAL_ORDER`)."""
    if isinstance(measured, np.ndarray) and measured.ndim == 1 and measured.dtype.kind == "i":
        idx = measured.astype(np.int64)
        used = idx[idx >= 0]
        if idx.size != len(SIGNAL_ORDER) or np.any(idx[:4] < 0) or np.any(idx < -1) \
                or np.unique(used).size != used.size:
            raise DimensionError(f"signal map {idx.tolist()} is not valid; expected the distinct positions in y of "
                                 f"{', '.join(SIGNAL_ORDER)} (-1 for X or Y when not measured)")
        return idx
    return signal_map(measured)


def _a4m1(coef):
    """``a4 - 1`` from Coefficients, RobotParams or the array ``(a1, a2, a4, b1, b2)``."""
    if isinstance(coef, RobotParams):
        coef = coef.coefficients()
    if isinstance(coef, Coefficients):
        coef = coef.as_array()
    coef = as_vector("coef", coef, 5)
    return coef[2] - 1.0


def _signals(y, idx, k):
    """``(z, n)`` for rows of ``y`` (last axis: the outputs); ``k = a4 - 1``.  The arithmetic of
    :func:`body_signals`, operation for operation."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 0 or y.shape[-1] <= int(idx[:4].max()):
        raise DimensionError(f"y has {y.shape[-1] if y.ndim else 0} outputs per sample; the signal map "
                             f"{idx.tolist()} needs at least {int(idx[:4].max()) + 1}")
    phi, vx, vy, vp = y[..., idx[0]], y[..., idx[1]], y[..., idx[2]], y[..., idx[3]]
    c, s = np.cos(phi), np.sin(phi)
    bx = c * vx + s * vy
    by = c * vy - s * vx
    z = y.copy()
    z[..., idx[1]] = bx
    z[..., idx[2]] = by
    n = np.zeros(y.shape[:-1] + (6,))
    n[..., 0] = vx - bx
    n[..., 1] = vy - by
    n[..., 3] = -(k * (vp * by))
    n[..., 4] = k * (vp * bx)
    return z, n


def to_body(y, measured):
    """Body-frame measurement ``C z``: ``y`` with ``VX, VY`` replaced by ``vb = Rot(-phi) [VX, VY]``.

    Parameters
    ----------
    y : array_like, shape (..., p)
        Measured outputs, one sample per row.
    measured : array_like or sequence of str
        ``C``, the measured state names, or a signal map (:func:`signal_map`).

    Returns
    -------
    ndarray, shape (..., p)

    Examples
    --------
    >>> to_body([0.0, 0.0, np.pi / 2, 0.0, 0.1, 0.5], STATE_NAMES).round(6).tolist()   # heading 90 deg, VY = 0.1
    [0.0, 0.0, 1.570796, 0.1, 0.0, 0.5]
    """
    idx = _as_map(measured)
    return _signals(y, idx, 0.0)[0]


def known_input(y, measured, coef):
    """The known input ``n = [VX - vb_x, VY - vb_y, 0, -(a4-1) Vphi vb_y, (a4-1) Vphi vb_x, 0]``.

    Parameters
    ----------
    y : array_like, shape (..., p)
        Measured outputs, one sample per row.
    measured : array_like or sequence of str
        ``C``, the measured state names, or a signal map.
    coef : Coefficients, RobotParams or array_like
        Model coefficients (``(a1, a2, a4, b1, b2)`` as an array).

    Returns
    -------
    ndarray, shape (..., 6)
    """
    idx = _as_map(measured)
    return _signals(y, idx, _a4m1(coef))[1]


def body_state(x):
    """The transform ``z = T(x) = [X, Y, phi, Rot(-phi) [VX, VY], Vphi]`` of full states (rows of ``x``)."""
    return _signals(x, signal_map(STATE_NAMES), 0.0)[0]


@kernel
def body_signals(y, idx, coef, z_out, n_out):
    """Compiled one-sample map: fill ``z_out`` (p) and ``n_out`` (6) from ``y`` (p).

    ``idx`` is a signal map (int64, :data:`SIGNAL_ORDER`), ``coef`` the array
    ``(a1, a2, a4, b1, b2)``.  Same arithmetic as :func:`to_body` and
    :func:`known_input`, so the results are equal bit for bit.
    """
    k = coef[2] - 1.0
    phi = y[idx[0]]
    vx = y[idx[1]]
    vy = y[idx[2]]
    vp = y[idx[3]]
    c = np.cos(phi)
    s = np.sin(phi)
    bx = c * vx + s * vy
    by = c * vy - s * vx
    for a in range(y.shape[0]):
        z_out[a] = y[a]
    z_out[idx[1]] = bx
    z_out[idx[2]] = by
    n_out[0] = vx - bx
    n_out[1] = vy - by
    n_out[2] = 0.0
    n_out[3] = -(k * (vp * by))
    n_out[4] = k * (vp * bx)
    n_out[5] = 0.0


@kernel
def body_signals_rows(Y, idx, coef, Z, N):
    """:func:`body_signals` over the rows of ``Y`` (N x p), filling ``Z`` (N x p) and ``N`` (N x 6)."""
    for j in range(Y.shape[0]):
        body_signals(Y[j], idx, coef, Z[j], N[j])


# ---------------------------------------------------------------------------------------- design and ZOH

@dataclass
class BodyFrameGenerator(DiscreteGenerator):
    """Exact ZOH discretisation of a body-frame generator at sample time ``h``.

    ``w[k+1] = Ad w[k] + Bd [z[k]; u[k]; n[k]]`` (``p + 3 + 6`` columns: the exact
    ZOH of ``[F | -E, G, P]``), ``r[k] = M w[k] - H z[k]``, with ``z = C T(x)``
    and ``n`` from ``y`` through the signal map ``signals``; ``coef`` is
    ``(a1, a2, a4, b1, b2)``.  The filter starts at ``P T(x0)``.
    """

    signals: np.ndarray = None
    coef: np.ndarray = None


@dataclass
class MovingDesign:
    """A body-frame bank: the Massoumnia design on ``(A_z, B_z, C)`` and the signal map.

    Attributes
    ----------
    design : DiagnoserDesign
        The bank designed by :func:`fdi.design.design_bank` on :func:`body_frame_model`.
    signals : ndarray of int64
        Signal map of the measurement (:func:`signal_map`).
    coef : ndarray
        ``(a1, a2, a4, b1, b2)`` of the design parameters.
    """

    design: DiagnoserDesign
    signals: np.ndarray
    coef: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.coef is None:
            self.coef = self.design.model.params.coefficients().as_array()

    @property
    def model(self):
        return self.design.model

    @property
    def generators(self):
        return self.design.generators

    @property
    def analysis(self):
        return self.design.analysis

    @property
    def structure_matrix(self):
        return self.design.structure_matrix

    @property
    def structure(self):
        return self.design.structure

    @property
    def measured(self):
        """Names of the measured states, in the order of ``y``."""
        return measured_names(self.model.C)

    def body(self, y):
        """``(z, n)`` for measurements ``y`` (rows)."""
        return _signals(y, self.signals, self.coef[2] - 1.0)

    def initial_states(self, x0):
        """The filter states ``w_i(0) = P_i T(x0)``."""
        z0 = body_state(as_vector("x0", x0, 6))
        return [g.P @ z0 for g in self.generators]

    def discretize(self, h):
        """Exact ZOH discretisation of every generator: a list of :class:`BodyFrameGenerator`."""
        h = finite_scalar("sample time h", h, low=0.0, low_open=True, error=DimensionError)
        out = []
        for g in self.generators:
            Ad, Bd = zoh(g.F, np.hstack([-g.E, g.G, g.P]), h)
            out.append(BodyFrameGenerator(g.fault, h, Ad, Bd, g.M.copy(), g.H.copy(), g.P.copy(),
                                          self.signals.copy(), self.coef.copy()))
        return out

    def as_dict(self):
        """The design export (:meth:`fdi.design.DiagnoserDesign.as_dict`) with ``kind = "body-frame"``,
        the signal map and the filter's equations."""
        out = {"kind": "body-frame"}
        out.update(self.design.as_dict())
        out.update({
            "measured": list(self.measured),
            "signal_map": {name: int(i) for name, i in zip(SIGNAL_ORDER, self.signals)},
            "transform": "z = [X, Y, phi, vb_x, vb_y, Vphi], vb = Rot(-phi) [VX, VY]; the measured z has the layout "
                         "of y with VX, VY replaced by vb_x, vb_y",
            "known_input": "n = [VX - vb_x, VY - vb_y, 0, -(a4 - 1) Vphi vb_y, (a4 - 1) Vphi vb_x, 0]",
            "a4_minus_1": float(self.coef[2] - 1.0),
            "filter": "wdot = F w - E z + G u + P n, r = M w - H z, w(0) = P T(x0)",
            "discrete_input": "Bd multiplies [z (p); u (3); n (6)]",
        })
        return out

    def export(self, h=None):
        """The design file (``fdi design --json``): :meth:`as_dict` with ``"scheme": "decoupled"`` and, for a
        sample time ``h``, the exact ZOH of every generator (``discrete``: ``Ad``, ``Bd`` on ``[z; u; n]``)."""
        out = {"scheme": "decoupled", **self.as_dict()}
        if h is not None:
            out["discrete"] = discrete_export(self.discretize(h), "z (p), u (3), n (6)")
        return out

    def __str__(self):
        return ("Body-frame design (holds at every heading and speed; z = T(x), known input n(y))\n"
                f"measured: {', '.join(self.measured)}\n" + format_design(self.design))


def design_moving_bank(params=None, C=None, poles=None, atol=None):
    """Design the body-frame bank for the three actuators.

    Parameters
    ----------
    params : RobotParams, optional
        Design parameters; Table I by default.
    C : array_like, optional
        Output matrix: rows of the identity selecting measured states, which
        must include ``phi``, ``VX``, ``VY`` and ``Vphi``; every state by default.
    poles : array_like or list of array_like, optional
        As in :func:`fdi.design.design_bank`; :func:`fdi.design.default_poles` by default.
    atol : float, optional
        Rank tolerance for the subspace computations.

    Returns
    -------
    MovingDesign

    Raises
    ------
    DesignError
        A required state is not measured, or ``C`` is not a selection (condition ``"measurement"``).
    IsolabilityError
        As :func:`fdi.design.design_bank`.

    Examples
    --------
    >>> md = design_moving_bank()
    >>> [g.order for g in md.generators]
    [4, 4, 4]
    """
    params = params or RobotParams()
    C = np.eye(6) if C is None else as_matrix("C", C, cols=6)
    idx = signal_map(C)
    model = body_frame_model(params, C)
    return MovingDesign(design_bank(model, poles=poles, atol=atol), idx)


# ------------------------------------------------------------------------------------- online diagnoser

class MovingOnlineDiagnoser(OnlineDiagnoser):
    """:class:`fdi.evaluation.OnlineDiagnoser` for body-frame generators.

    Same interface and step semantics (``evaluate(y)``, ``advance(y, u)``,
    ``step``, ``reset(x0)``, latched flags, moving average); ``y`` is the
    measured output in the original coordinates.  Only the three hooks of the
    base class change: the residual is ``r = M w - H z`` (:meth:`_output`), the
    filters advance with ``[z; u; n]`` (:meth:`_filter_input`) and start at
    ``P T(x0)`` (:meth:`_initial`).

    Parameters
    ----------
    generators : list of BodyFrameGenerator
        From :meth:`MovingDesign.discretize`, all at the same sample time.
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||``.
    x0 : array_like, optional
        Initial state (6); the filters start at ``w_i = P_i T(x0)`` (zero if not given).
    elevated, evaluation, glr_window, noise_variance
        As for :class:`fdi.evaluation.OnlineDiagnoser`.
    """

    def __init__(self, generators, window=0.1, threshold=8e-4, x0=None, elevated=None, **evaluation):
        generators = list(generators)
        if not generators or any(getattr(g, "signals", None) is None for g in generators):
            raise ScenarioError("MovingOnlineDiagnoser needs body-frame generators (MovingDesign.discretize); "
                                "for fixed-point generators use fdi.evaluation.OnlineDiagnoser")
        self.signals = generators[0].signals
        self.coef = generators[0].coef
        self._k = float(self.coef[2] - 1.0)
        super().__init__(generators, window, threshold, x0, elevated, **evaluation)

    @classmethod
    def from_design(cls, design, h, window=0.1, threshold=8e-4, x0=None):
        """Discretise a :class:`MovingDesign` at ``h`` and wrap it."""
        return cls(design.discretize(h), window, threshold, x0)

    def body(self, y):
        """``(z, n)`` of one sample ``y``: the arithmetic of :func:`to_body` and :func:`known_input` on
        Python floats (a few microseconds instead of the vectorised maps' overhead)."""
        y = np.asarray(y, dtype=float)
        if y.ndim != 1 or not np.all(np.isfinite(y)):
            raise ScenarioError(f"measured output y at sample {self.k} is not a finite vector: {y.tolist()}")
        i = self.signals
        phi, vx, vy, vp = float(y[i[0]]), float(y[i[1]]), float(y[i[2]]), float(y[i[3]])
        c, s = cos(phi), sin(phi)
        bx = c * vx + s * vy
        by = c * vy - s * vx
        z = y.copy()
        z[i[1]] = bx
        z[i[2]] = by
        k = self._k
        return z, np.array([vx - bx, vy - by, 0.0, -(k * (vp * by)), k * (vp * bx), 0.0])

    def _output(self, y):
        """``z``: the measurement with ``VX, VY`` replaced by the body velocities."""
        return self.body(y)[0]

    def _filter_input(self, y, u):
        """``[z; u; n]``."""
        z, n = self.body(y)
        return np.concatenate([z, u, n])

    def _initial(self, x0):
        """``T(x0)``, the body-frame state."""
        return body_state(x0)

    def filter_rows(self, Y, U):
        """``(Z, V)`` of every row: the body-frame measurement and ``[z; u; n]`` (:func:`to_body`,
        :func:`known_input`)."""
        Y = np.asarray(Y, dtype=float)
        Z = to_body(Y, self.signals)
        return Z, np.hstack([Z, np.asarray(U, dtype=float), known_input(Y, self.signals, self.coef)])

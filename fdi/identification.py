"""Identification of the robot model from fault-free data (measured states and commanded torques).

The model
---------
The velocity equations of docs/theory.md §1 written wheel by wheel.  Column
``i`` of ``B`` (the fault signature ``L_i``) is ``(2 a1 t_i(phi), b1)`` with
``t_i(phi) = (-sin(phi + theta_i), cos(phi + theta_i))`` the wheel's driving
direction in the global frame, so::

    d(VX, VY)/dt = a2 (VX, VY) + a4 Vphi (-VY, VX) + 2 a1 sum_i t_i(phi) w_i
    dVphi/dt     = -b2 Vphi + b1 sum_i w_i
    w_i          = k_i (tau_i - T dtau_i/dt) - e_i omega_i - c_i tanh(omega_i / omega_s)

with ``omega_i = (t_i . V + R Vphi) / Rw`` the wheel speed (:func:`fdi.plants.wheel_jacobian`).
With ``k_i = 1``, ``e_i = c_i = T = 0`` this is exactly the model of §1 (the
tests check it).  The extra terms are what a real robot adds, each through its
own wheel's signature: a per-wheel torque gain ``k_i`` (``k1 + k2 + k3 = 3``,
the mean gain is in ``a1`` and ``b1``), a per-wheel deviation ``e_i`` of the
viscous friction (``e1 + e2 + e3 = 0``, the mean friction is in ``a2`` and
``b2``) [N m s/rad], a per-wheel Coulomb torque ``c_i`` [N m] (smoothed with
``tanh(omega / omega_s)``, ``omega_s`` = 0.05 rad/s by default) and one
actuator lag ``T`` [s] (first order, ``tau_a ~ tau - T dtau/dt``).

The estimator (integral form)
-----------------------------
Differentiating noisy velocities amplifies the noise, so the equations are
integrated instead: over consecutive, non-overlapping windows ``[t_j, t_j +
T_w]`` of ``n`` samples (``T_w`` = 50 ms by default), the velocity increment is
regressed on the integrals of the regressors::

    V(t_j + T_w) - V(t_j) = Phi_j theta(psi) + e_j

States are integrated with the trapezoidal rule, commanded torques are held
over each step (zero-order hold, as every engine and FMU applies them), and the
lag term integrates exactly to the boundary term ``-T [t_i(phi) tau_i]``.
The model is linear in the products ``theta`` (``a1 k_i``, ``b1 c_i``, ...) and
bilinear in ``psi``; the weighted least-squares problem over ``psi`` is solved
by Gauss-Newton on the sufficient statistics ``Phi' W Phi``, ``Phi' W Y``
(channel weights ``W`` from the measured noise, refined once from the
residuals).

*Why it is unbiased.* The noise of ``V(t_j + T_w) - V(t_j)`` comes from the
two end samples only; the trapezoidal integral weighs those two samples by
``h/2`` each with the same sign, so the regressor ``integral V`` and the
increment have uncorrelated noise; the regressors' own noise is averaged over
``n`` samples (errors in variables of relative size ``h T_w sigma^2 /
var(integral V)``, about 1e-5 at the paper's noise) and products of different
channels (``VY Vphi``) have independent noise.  ``tests/test_identification.py``
checks the estimates over many noise seeds.

*Standard errors.* The window errors are serially correlated (consecutive
increments share an end sample) and the model is not exact on a real robot, so
the covariance is the sandwich ``H^-1 Omega H^-1`` with ``Omega`` the
Newey-West (Bartlett) estimate of the long-run covariance of the window scores
``Phi_j' W e_j``.  Intervals are ``estimate +- z SE`` (normal quantile).

What the data determine
-----------------------
The covariance is looked at in scaled coordinates (each parameter divided by a
typical size: Table I's coefficients, 1 for a gain, 0.2 N m s/rad for a
friction, 0.01 N m for a Coulomb torque, 10 ms for the lag).  An eigen-direction
whose standard error exceeds :data:`UNDETERMINED` (0.25) of that size, or that
is numerically rank deficient, is *not determined by the data*: it is fixed at
the prior (Table I, gains 1, no friction deviation, no Coulomb, no lag), named
in ``undetermined`` (e.g. ``a4`` when the robot never turns while it
translates), and the fit is repeated on the rest.  No noise is returned as an
estimate.

Fault-free check
----------------
:func:`check_fault_free` fits, on consecutive segments, a multiplier of each
wheel's identified torque contribution; a fault-free log gives 1 everywhere.  A
wheel whose multiplier departs from 1 by more than a tolerance (10 %) and many
standard errors, or a segment whose residuals are several times the others',
means the data are not fault-free: the change time is then located by a
change-point scan and reported with the wheel.
"""

from dataclasses import dataclass, field
from math import cos, sin, sqrt

import numpy as np
from scipy.signal import lfilter
from scipy.stats import norm

from ._checks import as_matrix, finite_scalar
from ._jit import njit_cached
from .exceptions import FDIError
from .model import T_U, Coefficients, LinearModel, OperatingPoint, Robot, RobotParams

__all__ = ["IdentificationError", "CalibrationFaultError", "PARAMETERS", "COEFFICIENTS", "UNITS", "UNDETERMINED",
           "Regression", "Identification", "Finding", "noise_levels", "regression", "identify", "check_fault_free",
           "design_excitation", "EXCITATIONS", "equivalent_params", "linearize_coefficients", "physical_parameters",
           "simulate_velocities", "fit_quality", "lagged_torques", "set_lag_columns", "MEANING", "THETA"]

#: The structured parameters, in order.
PARAMETERS = ("a1", "a2", "a4", "b1", "b2", "k1", "k2", "k3", "e1", "e2", "e3", "c1", "c2", "c3", "T")
#: The five coefficients of docs/theory.md §1.
COEFFICIENTS = ("a1", "a2", "a4", "b1", "b2")
UNITS = {"a1": "1/(kg.m)", "a2": "1/s", "a4": "-", "b1": "1/(kg.m2)", "b2": "1/s", "k1": "-", "k2": "-", "k3": "-",
         "e1": "N.m.s/rad", "e2": "N.m.s/rad", "e3": "N.m.s/rad", "c1": "N.m", "c2": "N.m", "c3": "N.m", "T": "s"}
MEANING = {"a1": "input coefficient (translation)", "a2": "translational friction", "a4": "gyroscopic coupling",
           "b1": "input coefficient (rotation)", "b2": "rotational friction",
           **{f"k{i}": f"torque gain of wheel {i} (mean 1)" for i in (1, 2, 3)},
           **{f"e{i}": f"viscous friction of wheel {i} minus the mean" for i in (1, 2, 3)},
           **{f"c{i}": f"Coulomb torque of wheel {i}" for i in (1, 2, 3)},
           "T": "actuator lag (first order)"}
#: Relative standard error (in units of a parameter's typical size) above which a direction is not determined.
UNDETERMINED = 0.25
_SCALE_EXTRA = {"k": 1.0, "e": 0.2, "c": 0.01, "T": 0.01}
#: The linear parameters ``theta``: products of the structured ones.
THETA = (("a2", "a4", "b2") + tuple(f"A{t}{i}" for t in "twcl" for i in (1, 2, 3))
         + tuple(f"B{t}{i}" for t in "twcl" for i in (1, 2, 3)))
_WHEEL_ANGLES = np.radians([30.0, 150.0, 270.0])
#: The excitation kinds of :func:`design_excitation`.
EXCITATIONS = ("multisine", "prbs", "steps")


class IdentificationError(FDIError, ValueError):
    """The data cannot be used to identify the model (too short, wrong shape, not excited)."""


class CalibrationFaultError(FDIError, ValueError):
    """The calibration data are not fault-free; ``findings`` say where (time span and wheel)."""

    def __init__(self, message, findings=()):
        super().__init__(message)
        self.findings = list(findings)


# ----------------------------------------------------------------------------- data and regressors

def _check_data(y, u, h):
    h = finite_scalar("step h", h, low=0.0, low_open=True, error=IdentificationError)
    y = as_matrix("measured states y", y, cols=6)
    u = as_matrix("commanded torques u", u, rows=y.shape[0], cols=3)
    return y, u, h


def noise_levels(y):
    """Noise standard deviation of each channel of ``y`` (N, p) from the second differences.

    ``sigma = 1.4826 MAD(d2 y) / sqrt(6)``: for a signal smooth at the sample
    rate, the second difference is the noise's (variance ``6 sigma^2``); the
    median makes the few kinks (torque steps) harmless.
    """
    y = np.asarray(y, dtype=float)
    if y.shape[0] < 5:
        raise IdentificationError(f"noise estimate needs at least 5 samples; got {y.shape[0]}")
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return 1.4826 * mad / sqrt(6.0)


@dataclass
class Regression:
    """The integral-form regression of one record.

    Attributes
    ----------
    Phi : ndarray, shape (nw, 3, 27)
        Regressors of each window and velocity channel (VX, VY, Vphi) for the linear parameters :data:`THETA`.
    Y : ndarray, shape (nw, 3)
        Velocity increments over each window.
    start : ndarray of int, shape (nw,)
        First sample of each window.
    n : int
        Samples per window.
    h : float
    sigma : ndarray, shape (6,)
        Noise standard deviation of each measured state (:func:`noise_levels`).
    """

    Phi: np.ndarray
    Y: np.ndarray
    start: np.ndarray
    n: int
    h: float
    sigma: np.ndarray

    @property
    def nw(self):
        return self.Y.shape[0]

    def subset(self, mask):
        return Regression(self.Phi[mask], self.Y[mask], self.start[mask], self.n, self.h, self.sigma)


def _wheel_terms(y, params, coulomb_speed):
    """Per-sample driving directions ``t_i`` (N, 3, 2), wheel speeds (N, 3) and ``tanh(omega / omega_s)``."""
    phi, V, vp = y[:, 2], y[:, 3:5], y[:, 5]
    ang = phi[:, None] + _WHEEL_ANGLES[None, :]
    t = np.stack([-np.sin(ang), np.cos(ang)], axis=2)
    omega = (np.einsum("nij,nj->ni", t, V) + params.R * vp[:, None]) / params.Rw
    return t, omega, np.tanh(omega / coulomb_speed)


def lagged_torques(u, h, T):
    """The torques through the first-order lag ``T dtau_a/dt = tau - tau_a`` at every sample ``t_k``.

    Exact for torques held over each step, starting in steady state
    (``tau_a(0) = u_0``); with ``T = 0`` it is the torque held just before
    ``t_k`` (``u_{k-1}``).
    """
    u = np.asarray(u, float)
    out = np.empty_like(u)
    out[0] = u[0]
    if T <= 0:
        out[1:] = u[:-1]
        return out
    a = np.exp(-h / T)
    # tau_a[k+1] = a tau_a[k] + (1 - a) u[k]
    out[1:] = lfilter([1.0 - a], [1.0, -a], u[:-1], axis=0, zi=(a * u[0])[None, :])[0]
    return out


def set_lag_columns(Phi, y, u, h, lag, start, end):
    """Fill the lag columns over each window, in place.

    For the lag ``T dtau_a/dt = tau - tau_a`` the applied torque integrates
    exactly to ``integral tau_a = integral tau - T [tau_a]``, and with the
    heading turning, ``integral t(phi) tau_a = integral t(phi) tau - T [t(phi)
    tau_a] + T integral n(phi) Vphi tau_a`` (``n = dt/dphi``).  The columns are
    the factors of ``T``, with ``tau_a`` the lagged torques at the current
    estimate of ``T`` (:func:`lagged_torques`).
    """
    u_a = lagged_torques(u, h, lag)                       # tau_a(t_k); u_{k-1} without lag
    nw, n = start.size, int(end[0] - start[0])
    M = nw * n
    ang = y[:, 2][:, None] + _WHEEL_ANGLES[None, :]
    tx, ty = -np.sin(ang), np.cos(ang)                    # t_i; n_i = dt_i/dphi = (-ty, tx)
    vp = y[:, 5]

    def trap(f):
        return h * (f[:M].reshape(nw, n).sum(axis=1) - 0.5 * f[start] + 0.5 * f[end])

    for i in range(3):
        for c, (g, nn) in enumerate(((tx[:, i], -ty[:, i]), (ty[:, i], tx[:, i]))):
            bnd = 2.0 * g * u_a[:, i]
            Phi[:, c, THETA.index(f"Al{i + 1}")] = -(bnd[end] - bnd[start]) + trap(2.0 * nn * vp * u_a[:, i])
        Phi[:, 2, THETA.index(f"Bl{i + 1}")] = -(u_a[end, i] - u_a[start, i])
    return Phi


def regression(y, u, h, window=0.05, params=None, coulomb_speed=0.05, lag=0.0, sigma=None):
    """Build the integral-form regression (see the module docstring).

    Parameters
    ----------
    y : array_like, shape (N, 6)
        Measured states ``X, Y, phi, VX, VY, Vphi`` at ``t_k = k h``.
    u : array_like, shape (N, 3)
        Commanded torques, ``u_k`` held over ``[t_k, t_k+1)``.
    h : float
        Sample step [s].
    window : float
        Window length ``T_w`` [s] (at least 4 samples).
    params : RobotParams, optional
        Geometry ``R``, ``Rw`` for the wheel speeds (Table I by default).
    coulomb_speed : float
        ``omega_s`` of the Coulomb smoothing [rad/s].
    lag : float
        Current estimate of the lag ``T`` [s]: the boundary torques of the lag
        term are the lagged ones (:func:`lagged_torques`), which makes the term
        exact at that ``T``.

    Returns
    -------
    Regression
    """
    y, u, h = _check_data(y, u, h)
    params = params or RobotParams()
    n = int(round(finite_scalar("identification window", window, low=0.0, low_open=True,
                                error=IdentificationError) / h))
    if n < 4:
        raise IdentificationError(f"identification window {window} s is {n} samples at h = {h} s; expected at least "
                                  "4 samples")
    N = y.shape[0]
    nw = (N - 1) // n
    if nw < 20:
        raise IdentificationError(f"the record has {N} samples ({(N - 1) * h:.3g} s), {nw} windows of {n} samples; "
                                  "expected at least 20 windows")
    t, omega, s = _wheel_terms(y, params, coulomb_speed)
    VX, VY, vp = y[:, 3], y[:, 4], y[:, 5]
    start = np.arange(nw) * n
    end = start + n
    M = nw * n
    Phi = np.zeros((nw, 3, len(THETA)))
    col = {name: j for j, name in enumerate(THETA)}

    def wsum(f):                                          # sum of f_k over k = start .. end - 1
        return f[:M].reshape(nw, n).sum(axis=1)

    def trap(c, name, f, sign=1.0):                       # trapezoid over the window
        Phi[:, c, col[name]] = sign * h * (wsum(f) - 0.5 * f[start] + 0.5 * f[end])

    def zoh(c, name, g, v):                               # g(x) times the torque held over each step
        Phi[:, c, col[name]] = 0.5 * h * (wsum(g[:-1] * v[:-1]) + wsum(g[1:] * v[:-1]))

    trap(0, "a2", VX)
    trap(1, "a2", VY)
    trap(0, "a4", VY * vp, -1.0)
    trap(1, "a4", VX * vp)
    trap(2, "b2", vp, -1.0)
    for i in range(3):
        for c in (0, 1):
            g = 2.0 * t[:, i, c]
            zoh(c, f"At{i + 1}", g, u[:, i])
            trap(c, f"Aw{i + 1}", g * omega[:, i], -1.0)
            trap(c, f"Ac{i + 1}", g * s[:, i], -1.0)
        Phi[:, 2, col[f"Bt{i + 1}"]] = h * wsum(u[:, i])
        trap(2, f"Bw{i + 1}", omega[:, i], -1.0)
        trap(2, f"Bc{i + 1}", s[:, i], -1.0)
    set_lag_columns(Phi, y, u, h, lag, start, end)
    Y = y[end, 3:6] - y[start, 3:6]
    return Regression(Phi, Y, start, n, h, noise_levels(y) if sigma is None else np.asarray(sigma, float))


# ----------------------------------------------------------------------------- the structured model

def _theta(psi):
    """``theta(psi)`` and its Jacobian (27 x 15)."""
    a1, a2, a4, b1, b2 = psi[:5]
    k, e, c, T = psi[5:8], psi[8:11], psi[11:14], psi[14]
    th = np.concatenate([[a2, a4, b2], a1 * k, a1 * e, a1 * c, a1 * k * T, b1 * k, b1 * e, b1 * c, b1 * k * T])
    J = np.zeros((len(THETA), len(PARAMETERS)))
    J[0, 1] = J[1, 2] = J[2, 4] = 1.0
    for blk, (lead, vec, vi, lag) in enumerate([(0, k, 5, False), (0, e, 8, False), (0, c, 11, False),
                                                (0, k, 5, True), (3, k, 5, False), (3, e, 8, False),
                                                (3, c, 11, False), (3, k, 5, True)]):
        rows = 3 + 3 * blk + np.arange(3)
        f = T if lag else 1.0
        lead_v = psi[lead]
        J[rows, lead] = vec * f
        J[rows, vi + np.arange(3)] = lead_v * f
        if lag:
            J[rows, 14] = lead_v * vec
    return th, J


def _scales(prior):
    k = prior.coefficients()
    base = [abs(k.a1), abs(k.a2), abs(k.a4), abs(k.b1), abs(k.b2)]
    return np.array(base + [_SCALE_EXTRA["k"]] * 3 + [_SCALE_EXTRA["e"]] * 3 + [_SCALE_EXTRA["c"]] * 3
                    + [_SCALE_EXTRA["T"]])


def _prior_vector(prior):
    k = prior.coefficients()
    return np.array([k.a1, k.a2, k.a4, k.b1, k.b2, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0], dtype=float)


def _orth(A, rtol=1e-12):
    """Orthonormal basis of the column space of ``A``."""
    if A.size == 0:
        return A.reshape(A.shape[0], 0)
    U, s, _ = np.linalg.svd(A, full_matrices=False)
    return U[:, s > rtol * max(1.0, s.max() if s.size else 1.0)]


def _free_basis(terms, removed):
    """Orthonormal basis (scaled coordinates) of the free directions: the model's terms, the two
    sum constraints (sum k = 3, sum e = 0), minus the removed (undetermined) directions."""
    use = np.ones(len(PARAMETERS), dtype=bool)
    for name, idx in (("gains", [5, 6, 7]), ("friction", [8, 9, 10]), ("coulomb", [11, 12, 13]), ("lag", [14])):
        if name not in terms:
            use[idx] = False
    Z = np.eye(len(PARAMETERS))[:, use]
    cons = []
    if "gains" in terms:
        cons.append(np.r_[np.zeros(5), 1, 1, 1, np.zeros(7)])
    if "friction" in terms:
        cons.append(np.r_[np.zeros(8), 1, 1, 1, np.zeros(4)])
    cons += [r[0] for r in removed]
    if not cons:
        return Z
    Cz = np.array(cons) @ Z                               # every constraint at once (they need not be orthogonal)
    _, sv, vt = np.linalg.svd(Cz)
    rank = int(np.sum(sv > 1e-10 * max(1.0, sv.max())))
    return Z @ vt[rank:].T


def _hac(scores, lag=None):
    """Newey-West (Bartlett) long-run covariance of the rows of ``scores`` (nw, p)."""
    nw = scores.shape[0]
    L = int(np.ceil(4.0 * (nw / 100.0) ** (2.0 / 9.0))) if lag is None else int(lag)
    L = max(1, min(L, nw - 1))
    Om = scores.T @ scores
    for l in range(1, L + 1):
        G = scores[l:].T @ scores[:-l]
        Om += (1.0 - l / (L + 1.0)) * (G + G.T)
    return Om


def _describe(v, names=PARAMETERS, most=3):
    """A direction in scaled coordinates as text: its largest components (``a4``, ``0.71 k1 - 0.71 k2``)."""
    v = np.asarray(v, float)
    v = v / np.max(np.abs(v)) if np.max(np.abs(v)) > 0 else v
    order = np.argsort(-np.abs(v))
    big = [j for j in order[:most] if abs(v[j]) >= 0.2]
    if len(big) == 1:
        return names[big[0]]
    sign = 1.0 if v[big[0]] > 0 else -1.0
    parts = []
    for j in big:
        c = sign * v[j]
        parts.append(("- " if c < 0 else ("+ " if parts else "")) + (f"{abs(c):.2g} " if abs(abs(c) - 1) > 1e-9
                                                                    else "") + names[j])
    return " ".join(parts)


@dataclass
class Identification:
    """The identified model.

    Attributes
    ----------
    values, se : dict
        Estimate and standard error of every parameter of :data:`PARAMETERS`
        (a parameter fixed at the prior has ``se`` 0 and ``determined`` False).
    ci : dict
        ``[low, high]`` at ``confidence``.
    determined : dict of bool
    undetermined : list of str
        The combinations the data do not determine, each fixed at the prior.
    terms : tuple
        The extra terms fitted (``gains``, ``friction``, ``coulomb``, ``lag``).
    cov : ndarray (15, 15)
        Covariance of the estimates (sandwich, Newey-West).
    confidence : float
    windows : int
        Windows used; ``window`` [s] their length.
    rms : ndarray (3,)
        RMS of the residual velocity increments of VX, VY, Vphi.
    sigma : ndarray (6,)
        Measured noise level of each state.
    cond : float
        Condition number of the scaled information matrix over the free directions.
    prior : RobotParams
    """

    values: dict
    se: dict
    ci: dict
    determined: dict
    undetermined: list
    terms: tuple
    cov: np.ndarray
    confidence: float
    windows: int
    window: float
    rms: np.ndarray
    sigma: np.ndarray
    cond: float
    prior: RobotParams
    h: float = None
    coulomb_speed: float = 0.05
    geometry: RobotParams = None
    iterations: int = 0
    notes: list = field(default_factory=list)

    @property
    def psi(self):
        return np.array([self.values[p] for p in PARAMETERS])

    def coefficients(self):
        """``(a1, a2, a4, b1, b2)`` as :class:`fdi.model.Coefficients`."""
        return Coefficients(*(float(self.values[c]) for c in COEFFICIENTS))

    def gains(self):
        return np.array([self.values[f"k{i}"] for i in (1, 2, 3)])

    def table(self, names=None):
        """Rows ``(name, value, se, low, high, unit, determined)`` for printing."""
        names = names or PARAMETERS
        return [(n, self.values[n], self.se[n], self.ci[n][0], self.ci[n][1], UNITS[n], self.determined[n])
                for n in names]

    def as_dict(self):
        out = {n: {"value": float(self.values[n]), "se": float(self.se[n]), "ci": [float(v) for v in self.ci[n]],
                   "unit": UNITS[n], "determined": bool(self.determined[n]), "meaning": MEANING[n]}
               for n in PARAMETERS}
        return {"parameters": out, "confidence": self.confidence, "undetermined": list(self.undetermined),
                "terms": list(self.terms), "windows": self.windows, "window": self.window,
                "residual_rms": self.rms.tolist(), "noise_sigma": self.sigma.tolist(), "condition": self.cond,
                "coulomb_speed": self.coulomb_speed, "iterations": self.iterations, "notes": list(self.notes),
                "covariance": {"names": list(PARAMETERS), "matrix": self.cov.tolist()}}

    def __str__(self):
        lines = [f"{'':4s}{'estimate':>14s} {'std. error':>11s}   {int(round(100 * self.confidence))} % interval"]
        for n, v, s, lo, hi, unit, det in self.table():
            if det:
                lines.append(f"{n:4s}{v:14.6g} {s:11.2g}   [{lo:.6g}, {hi:.6g}] {unit}")
            else:
                lines.append(f"{n:4s}{v:14.6g} {'-':>11s}   not determined: fixed at the prior {unit}")
        if self.undetermined:
            lines.append("not determined by these data: " + "; ".join(self.undetermined))
        return "\n".join(lines)


def identify(y, u, h, window=0.05, terms=("gains", "friction", "coulomb", "lag"), prior=None, params=None,
             coulomb_speed=0.05, confidence=0.95, mask=None, iv_iterations=2):
    """Identify the model of the module docstring from a fault-free record.

    Parameters
    ----------
    y : array_like, shape (N, 6)
        Measured states at ``t_k = k h``.
    u : array_like, shape (N, 3)
        Commanded torques (zero-order hold).
    h : float
        Step [s].
    window : float
        Window of the integral form [s] (50 ms).
    terms : sequence of str
        Extra terms besides the five coefficients: any of ``gains``, ``friction``,
        ``coulomb``, ``lag`` (all by default; ``()`` fits the five coefficients only).
    prior : RobotParams, optional
        What an undetermined parameter is fixed at (Table I by default).
    params : RobotParams, optional
        Geometry ``R``, ``Rw`` for the wheel speeds (Table I by default).
    coulomb_speed : float
        ``omega_s`` [rad/s].
    confidence : float
        Of the intervals (0.95).
    mask : array_like of bool, optional
        Windows to use (all by default), e.g. the first 70 % for a held-out check.
    iv_iterations : int
        Instrumental-variable refinements after the least-squares fit (2; 0: least squares only).

    Returns
    -------
    Identification

    Raises
    ------
    IdentificationError
        Bad shapes, a record too short, or nothing excited at all.
    """
    bad = [t for t in terms if t not in ("gains", "friction", "coulomb", "lag")]
    if bad:
        raise IdentificationError(f"unknown identification term {bad[0]!r}; expected gains, friction, coulomb or lag")
    confidence = finite_scalar("confidence", confidence, low=0.0, high=1.0, low_open=True, high_open=True,
                               error=IdentificationError)
    prior = prior or RobotParams()
    y, u, h = _check_data(y, u, h)
    params = params or RobotParams()
    reg = regression(y, u, h, window, params, coulomb_speed)
    sel = np.ones(reg.nw, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if sel.shape != (reg.nw,):
        raise IdentificationError(f"window mask has shape {sel.shape}; expected ({reg.nw},) (one per window)")
    D = _scales(prior)
    psi_p = _prior_vector(prior)
    Y = reg.Y[sel]
    # channel weights: increment noise 2 sigma^2 of VX, VY, Vphi (floor: a tiny fraction of the signal)
    floor = 1e-12 * np.maximum(np.mean(Y ** 2, axis=0), 1e-30)
    w = 1.0 / np.maximum(2.0 * reg.sigma[3:6] ** 2, floor)
    removed = []
    # stage 1: weighted least squares (twice: weights from the residuals)
    Phi = reg.Phi[sel]
    psi = None
    for _ in range(2):
        psi, removed, w, fit = _stage(Phi, Phi, reg.Y[sel], w, psi, psi_p, D, terms, removed, h, floor)
    # stage 2: instrumental variables, the instruments built from the model's own simulated velocities
    for _ in range(iv_iterations):
        lag = max(0.0, float(psi[14])) if "lag" in terms else 0.0
        sim = _simulate(psi, y, u, h, params, coulomb_speed)
        yi = y.copy()
        yi[:, 3:6] = sim
        set_lag_columns(reg.Phi, y, u, h, lag, reg.start, reg.start + reg.n)
        regi = regression(yi, u, h, window, params, coulomb_speed, lag=lag, sigma=reg.sigma)
        psi, removed, w, fit = _stage(reg.Phi[sel], regi.Phi[sel], reg.Y[sel], w, psi, psi_p, D, terms, removed, h,
                                      floor)
    cov_s, cond, var_r, iters = fit
    Z = _free_basis(terms, removed)
    if Z.shape[1] == 0:
        raise IdentificationError("the record does not excite the robot: no parameter is determined by the data "
                                  "(apply torques that move and turn it)")
    cov = D[:, None] * cov_s * D[None, :]
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # a parameter is not determined when an undetermined direction (unit length, scaled) has a part along it
    determined = {p: not any(p in r[1] for r in removed) for p in PARAMETERS}
    excluded = {"gains": ("k1", "k2", "k3"), "friction": ("e1", "e2", "e3"), "coulomb": ("c1", "c2", "c3"),
                "lag": ("T",)}
    und = []
    for r in removed:
        if r[2] not in und:
            und.append(r[2])
    for t, names in excluded.items():
        if t not in terms:
            for n in names:
                determined[n] = False
    z = norm.ppf(0.5 + confidence / 2.0)
    values = {p: float(psi[j]) for j, p in enumerate(PARAMETERS)}
    ses = {p: float(se[j]) if determined[p] else 0.0 for j, p in enumerate(PARAMETERS)}
    ci = {p: [values[p] - z * ses[p], values[p] + z * ses[p]] for p in PARAMETERS}
    notes = []
    for n in ("a1", "b1"):
        if determined[n] and values[n] <= 0:
            notes.append(f"{n} = {values[n]:.4g} is not positive: the torques do not move the robot as the model says")
    return Identification(values, ses, ci, determined, und, tuple(terms), cov, confidence, int(sel.sum()),
                          reg.n * reg.h, np.sqrt(var_r), reg.sigma, cond, prior, reg.h, coulomb_speed, params,
                          iters, notes)


_A4 = PARAMETERS.index("a4")


def _constraint(v):
    """An undetermined direction (scaled coordinates) as ``(constraint vector, parameters it leaves undetermined,
    description)``.  The gyroscopic coefficient alone is fixed at Table I's ratio ``a4 / a1 = 3 Io / (K Rw)`` rather
    than at its value, so that a heavier robot (both scale with 1 / D) is not biased by it."""
    v = np.asarray(v, float) / np.linalg.norm(v)
    if abs(v[_A4]) > 0.9:
        c = np.zeros(len(PARAMETERS))
        c[_A4], c[0] = 1.0, -1.0                           # equal relative change of a4 and a1
        return c / sqrt(2.0), ("a4",), "a4 (fixed at Table I's ratio a4/a1 = 3 Io/(K Rw))"
    names = tuple(PARAMETERS[j] for j in range(v.size) if abs(v[j]) > 0.1)
    return v, names, _describe(v)


def _stage(Phi, Phi_z, Y, w, psi, psi_p, D, terms, removed, h, floor):
    """One weighted fit: least squares (``Phi_z is Phi``) or instrumental variables (``Phi_z``: the instruments'
    regressors), with the removal of undetermined directions; returns ``psi, removed, weights, (cov_s, cond,
    residual variance, iterations)``."""
    removed = list(removed)
    Ys = _quadrature_scaled(Y, psi_p if psi is None else psi, h)
    Gz = np.einsum("jci,c,jck->ik", Phi_z, w, Phi)
    if psi is None:                                       # start: the five coefficients, k = 1, nothing else
        psi = _linear_start(Gz, np.einsum("jci,c,jc->i", Phi_z, w, Ys), psi_p, D)
    for _ in range(8):
        Z = _free_basis(terms, removed)
        psi = psi_p + D * (Z @ (Z.T @ ((psi - psi_p) / D)))
        if Z.shape[1] == 0:
            cov_s, cond = np.zeros((len(PARAMETERS), len(PARAMETERS))), 1.0
            res = _quadrature_scaled(Y, psi, h) - np.einsum("jci,i->jc", Phi, _theta(psi)[0])
            var_r = np.mean(res ** 2, axis=0)
            return psi, removed, 1.0 / np.maximum(var_r, floor), (cov_s, cond, var_r, 0)
        iters = 0
        for iters in range(1, 61):
            Ys = _quadrature_scaled(Y, psi, h)
            th, J = _theta(psi)
            Js = J @ (D[:, None] * Z)
            A = Js.T @ Gz @ Js
            g = Js.T @ (np.einsum("jci,c,jc->i", Phi_z, w, Ys) - Gz @ th)
            try:
                step = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                step = np.linalg.lstsq(A, g, rcond=None)[0]
            psi = psi + D * (Z @ step)
            if np.max(np.abs(step)) < 1e-12:
                break
        Ys = _quadrature_scaled(Y, psi, h)
        cov_s, A, cond = _covariance(Phi, Phi_z, Ys, w, psi, Z, D)
        # what the data determine is judged at a robot of the prior's structure (gains 1, no extra term): at the
        # estimate, a bilinear model can look determined through noise (b1 times gains that differ only by noise)
        cov_d, A, cond = _covariance(Phi, Phi_z, Ys, w, psi, Z, D, psi_jac=psi_p)
        vals, vecs = np.linalg.eigh(cov_d)
        bad = [vecs[:, j] for j in range(vals.size) if vals[j] > UNDETERMINED ** 2]
        if not np.isfinite(cond) or cond > 1e12:
            ev, evec = np.linalg.eigh(0.5 * (A + A.T))
            bad += [Z @ evec[:, j] for j in range(ev.size) if ev[j] <= 1e-12 * max(abs(ev).max(), 1e-300)]
        if not bad:
            break
        removed += [_constraint(v) for v in bad]
    res = Ys - np.einsum("jci,i->jc", Phi, _theta(psi)[0])
    var_r = np.mean(res ** 2, axis=0)
    return psi, removed, 1.0 / np.maximum(var_r, floor), (cov_s, cond, var_r, iters)


def _quadrature_scaled(Y, psi, h):
    """The increments scaled by ``1 + h^2 lambda^2 / 12`` (``lambda = a2, a2, -b2``): the trapezoid's O(h^2) error.

    Within a step the torque is constant, so ``V'' = lambda V'`` to leading order
    and the trapezoid overestimates ``integral V`` by ``h^2 lambda Delta V / 12``
    over a window; moving that to the left-hand side scales the increment.
    """
    lam = np.array([psi[1], psi[1], -psi[4]])
    return Y * (1.0 + (h * lam) ** 2 / 12.0)[None, :]


def _linear_start(G, b, psi_p, D):
    """The five coefficients by linear least squares with k = 1 and no extra term (prior where singular)."""
    # theta = T5 @ (a1, a2, a4, b1, b2): a1 multiplies every At, b1 every Bt
    T5 = np.zeros((len(THETA), 5))
    T5[0, 1] = T5[1, 2] = T5[2, 4] = 1.0
    T5[3:6, 0] = 1.0
    T5[15:18, 3] = 1.0
    Gs = (T5 * D[:5]).T @ G @ (T5 * D[:5])
    bs = (T5 * D[:5]).T @ b
    x = np.linalg.lstsq(Gs, bs, rcond=1e-10)[0]
    ev, vec = np.linalg.eigh(Gs)
    psi = psi_p.copy()
    est = D[:5] * x
    for j in range(5):
        # keep the prior for coordinates in the (near-)null space
        weak = sum(vec[j, m] ** 2 for m in range(5) if ev[m] <= 1e-10 * max(ev.max(), 1e-300))
        if weak < 0.5 and np.isfinite(est[j]):
            psi[j] = est[j]
    if psi[0] <= 0:
        psi[0] = psi_p[0]
    if psi[3] <= 0:
        psi[3] = psi_p[3]
    return psi


def _covariance(Phi, Phi_z, Y, w, psi, Z, D, psi_jac=None):
    """Scaled sandwich covariance (15 x 15) ``A^-1 Omega A^-T``, the free-direction matrix ``A`` and its condition.

    ``psi_jac``: where the model's Jacobian is taken (default ``psi``); the residuals are always ``psi``'s.
    """
    th, J = _theta(psi)
    if psi_jac is not None:
        J = _theta(psi_jac)[1]
    Js = J @ (D[:, None] * Z)
    A = Js.T @ np.einsum("jci,c,jck->ik", Phi_z, w, Phi) @ Js
    if A.size == 0:
        return np.zeros((len(PARAMETERS), len(PARAMETERS))), A, 1.0
    res = Y - np.einsum("jci,i->jc", Phi, th)
    scores = np.einsum("jci,c,jc->ji", Phi_z, w, res) @ Js   # (nw, free)
    Om = _hac(scores)
    nw, p = Y.shape[0], Z.shape[1]
    Om *= nw / max(nw - p, 1)
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float(sv.max() / sv.min()) if sv.min() > 0 else np.inf
    try:
        Ai = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        Ai = np.linalg.pinv(A)
    C = Ai @ Om @ Ai.T
    return Z @ C @ Z.T, A, cond


# ----------------------------------------------------------------------------- fault-free check

@dataclass
class Finding:
    """A sign that the calibration data are not fault-free."""

    kind: str            # "gain" or "misfit"
    wheel: int           # 1..3, or None for a misfit
    t_start: float
    t_end: float
    value: float         # gain multiplier (after / before), or residual ratio
    se: float
    message: str

    def as_dict(self):
        return dict(self.__dict__)


def _wheel_contributions(reg, psi):
    """Predicted contribution of each wheel's torque (with its lag term) to every window: (nw, 3, 3)."""
    th, _ = _theta(psi)
    out = np.zeros((reg.nw, 3, 3))
    for i in range(3):
        idx = [THETA.index(f"{blk}{i + 1}") for blk in ("At", "Al", "Bt", "Bl")]
        out[:, :, i] = reg.Phi[:, :, idx] @ th[idx]
    return out


def check_fault_free(reg, ident, segments=None, tolerance=0.1, z=5.0, misfit_ratio=4.0):
    """Look for a fault in the calibration record (see the module docstring).

    Parameters
    ----------
    reg : Regression
        The record's regression.
    ident : Identification
        The fit to the whole record.
    segments : int, optional
        Number of consecutive segments (default: one per 10 s, between 3 and 12).
    tolerance : float
        Smallest gain change reported as a fault (0.1: 10 %).
    z : float
        Standard errors a change must also exceed.
    misfit_ratio : float
        A segment whose residual RMS exceeds this many times the median of the
        segments' is a misfit.

    Returns
    -------
    list of Finding
        Empty for fault-free data.
    """
    h, n = reg.h, reg.n
    dur = reg.nw * n * h
    S = segments or int(min(12, max(3, round(dur / 10.0))))
    S = max(2, min(S, reg.nw // 10))
    psi = ident.psi
    th, _ = _theta(psi)
    res = reg.Y - np.einsum("jci,i->jc", reg.Phi, th)
    w = 1.0 / np.maximum(ident.rms ** 2, 1e-300)
    q = _wheel_contributions(reg, psi)
    edges = np.linspace(0, reg.nw, S + 1).astype(int)
    t0 = reg.start * h
    findings = []
    mult = np.ones((S, 3))
    mse = np.zeros((S, 3))
    seg_rms = np.zeros(S)
    for s in range(S):
        sl = slice(edges[s], edges[s + 1])
        r, Q = res[sl], q[sl]
        seg_rms[s] = np.sqrt(np.mean((r ** 2) * w[None, :]))
        A = np.einsum("jci,c,jck->ik", Q, w, Q)
        bb = np.einsum("jci,c,jc->i", Q, w, r)
        try:
            d = np.linalg.solve(A, bb)
            sc = np.einsum("jci,c,jc->ji", Q, w, r - np.einsum("jci,i->jc", Q, d))
            Ai = np.linalg.inv(A)
            C = Ai @ _hac(sc) @ Ai
        except np.linalg.LinAlgError:
            continue
        mult[s] = 1.0 + d
        mse[s] = np.sqrt(np.maximum(np.diag(C), 0.0))
    for i in range(3):
        dev = np.abs(mult[:, i] - 1.0)
        hit = (dev > tolerance) & (dev > z * np.maximum(mse[:, i], 1e-300))
        if hit.any():
            findings.append(_locate_gain_change(reg, res, q, w, i, t0, edges, hit))
    med = np.median(seg_rms)
    for s in range(S):
        if med > 0 and seg_rms[s] > misfit_ratio * med and not any(f.kind == "gain" for f in findings):
            ta, tb = t0[edges[s]], t0[edges[s + 1] - 1] + n * h
            findings.append(Finding("misfit", None, float(ta), float(tb), float(seg_rms[s] / med), 0.0,
                                    f"the model does not fit {ta:.2f}-{tb:.2f} s (residuals {seg_rms[s] / med:.1f}x "
                                    "the rest's): a fault or an effect the model does not have"))
    return findings


def _locate_gain_change(reg, res, q, w, i, t0, edges, hit):
    """Change-point scan for wheel ``i``'s torque multiplier: one step at window ``c``."""
    Qi = q[:, :, i]
    # r ~ d_before * Qi (windows < c) + d_after * Qi (windows >= c)
    qq = np.sum(Qi * Qi * w[None, :], axis=1)
    qr = np.sum(Qi * res * w[None, :], axis=1)
    cq = np.concatenate([[0.0], np.cumsum(qq)])
    cr = np.concatenate([[0.0], np.cumsum(qr)])
    nw = reg.nw
    best, bc = -np.inf, None
    for c in range(5, nw - 5):
        b1, b2 = cq[c], cq[nw] - cq[c]
        if b1 <= 0 or b2 <= 0:
            continue
        gain = cr[c] ** 2 / b1 + (cr[nw] - cr[c]) ** 2 / b2
        if gain > best:
            best, bc = gain, c
    if bc is None:
        bc = edges[int(np.argmax(hit))]
    m_before = 1.0 + cr[bc] / cq[bc]
    m_after = 1.0 + (cr[nw] - cr[bc]) / (cq[nw] - cq[bc])
    ratio = m_after / m_before if m_before != 0 else np.inf
    se = float(np.sqrt(1.0 / max(cq[nw] - cq[bc], 1e-300)) / max(abs(m_before), 1e-12))
    t_c = float(t0[bc])
    t_end = float(t0[-1] + reg.n * reg.h)
    if ratio < 1:
        what = f"delivers {100 * ratio:.0f} % of the torque it delivered before"
    else:
        what = f"delivers {100 * ratio:.0f} % of the torque it delivers after (a fault before {t_c:.2f} s)"
    span = (float(t0[0]), t_c) if ratio > 1 else (t_c, t_end)
    msg = (f"wheel {i + 1} {what}: from {span[0]:.2f} s to {span[1]:.2f} s its gain is "
           f"{min(ratio, 1 / ratio):.2f} of the rest of the record's")
    return Finding("gain", i + 1, span[0], span[1], float(min(ratio, 1.0 / ratio)), se, msg)


# ----------------------------------------------------------------------------- excitation

def design_excitation(kind="multisine", duration=60.0, h=1e-3, tau_max=0.5, seed=0, band=(0.1, 4.0),
                      dwell=0.15):
    """Torques that excite every parameter, within ``|tau_i| <= tau_max``.

    Parameters
    ----------
    kind : {"multisine", "prbs", "steps"}
        ``multisine``: per wheel a sum of sines on its own frequencies (the
        grid ``k / 20 s`` in ``band``, shared out round-robin, so the three
        wheels are uncorrelated), random phases, scaled to ``0.95 tau_max``:
        smooth (friendly to an actuator lag) and rich; ``prbs``: per wheel an
        independent random binary signal ``+-tau_max`` whose level is held a
        random multiple of ``dwell``; ``steps``: each wheel alone, each pair and
        all three, both signs, 1 s each, repeated.
    duration : float
        [s].
    h : float
        Step [s].
    tau_max : float
        Torque limit per wheel [N m].
    seed : int
    band : (float, float)
        Multisine frequencies [Hz].
    dwell : float
        PRBS shortest hold [s].

    Returns
    -------
    ndarray, shape (N, 3)
        ``N = round(duration / h)`` samples.
    """
    if kind not in EXCITATIONS:
        raise IdentificationError(f"excitation must be one of {', '.join(EXCITATIONS)}; got {kind!r}")
    tau_max = finite_scalar("torque limit", tau_max, low=0.0, low_open=True, error=IdentificationError)
    duration = finite_scalar("excitation duration", duration, low=0.0, low_open=True, error=IdentificationError)
    N = int(round(duration / h))
    t = np.arange(N) * h
    rng = np.random.default_rng(seed)
    if kind == "multisine":
        f0 = 0.05
        freqs = np.arange(max(1, int(np.ceil(band[0] / f0))), int(band[1] / f0) + 1) * f0
        u = np.zeros((N, 3))
        for i in range(3):
            fi = freqs[i::3]
            ph = rng.uniform(0, 2 * np.pi, fi.size)
            amp = 1.0 / np.sqrt(1.0 + (fi / 1.0) ** 2)       # more power at low frequency: larger velocities
            u[:, i] = np.sin(2 * np.pi * fi[None, :] * t[:, None] + ph[None, :]) @ amp
            u[:, i] *= 0.95 * tau_max / np.max(np.abs(u[:, i]))
        return u
    if kind == "prbs":
        u = np.zeros((N, 3))
        m = max(1, int(round(dwell / h)))
        for i in range(3):
            k, level = 0, rng.choice([-1.0, 1.0])
            while k < N:
                hold = m * int(rng.integers(1, 5))
                u[k:k + hold, i] = level
                level = -level
                k += hold
        return tau_max * u
    pats = []
    for sign in (1.0, -1.0):
        for p in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1], [1, -1, 0],
                  [0, 1, -1], [-1, 0, 1]):
            pats.append(sign * np.array(p, float))
    per = max(1, int(round(1.0 / h)))
    u = np.zeros((N, 3))
    for j in range(int(np.ceil(N / per))):
        u[j * per:(j + 1) * per] = 0.95 * tau_max * pats[j % len(pats)]
    return u


# ----------------------------------------------------------------------------- from coefficients to models

def equivalent_params(coef, geometry=None):
    """RobotParams that give exactly the coefficients ``coef`` (``a1, a2, a4, b1, b2``).

    The five coefficients depend on ``(M, Io, IQ, beta, K)`` only up to a common
    scale and obey ``b2 / b1 = -R a2 / a1`` (docs/theory.md §1.2), so identified
    coefficients, which need not obey it, are matched with ``K = 1``, the
    geometry's ``Rw`` and the effective wheel distance ``R = -b2 a1 / (b1 a2)``
    (equal to the geometry's ``R`` when the robot has Table I's structure).  Every
    consumer of the fixed scheme (the nonlinear model, :func:`fdi.model.linearize`,
    the equilibrium torques, the simulation engines) depends on the parameters
    only through the coefficients, so the result stands in for the identified
    model exactly.

    Raises
    ------
    IdentificationError
        Coefficients no physical robot has (``a1, b1, b2 > 0``, ``a2 < 0``,
        ``0 <= a4 < 1``, a positive body inertia).
    """
    a1, a2, a4, b1, b2 = (float(v) for v in (coef.as_array() if hasattr(coef, "as_array") else coef))
    g = geometry or RobotParams()
    if not (a1 > 0 and b1 > 0 and b2 > 0 and a2 < 0 and 0 <= a4 < 1):
        raise IdentificationError(f"coefficients a1 = {a1:.4g}, a2 = {a2:.4g}, a4 = {a4:.4g}, b1 = {b1:.4g}, "
                                  f"b2 = {b2:.4g} are not those of a robot; expected a1, b1, b2 > 0, a2 < 0, "
                                  "0 <= a4 < 1")
    Rw = g.Rw
    R = -b2 * a1 / (b1 * a2)
    Dm = Rw / a1
    Io = a4 * Dm / 3.0
    M = (Dm - 3.0 * Io) / (2.0 * Rw ** 2)
    beta = -a2 * Dm / 3.0
    J = R * Rw / b1
    IQ = (J - 3.0 * Io * R ** 2) / Rw ** 2
    if IQ <= 0:
        raise IdentificationError(f"coefficients give a body inertia IQ = {IQ:.4g} <= 0 (a4 = {a4:.4g} too large "
                                  f"for b1 = {b1:.4g}); expected a positive inertia")
    return RobotParams(Rw=Rw, M=M, R=R, Io=Io, IQ=IQ, beta=beta, K=1.0)


def linearize_coefficients(coef, point=None, C=None, gains=None):
    """Linearize the model with coefficients ``coef`` at ``point`` (the paper's by default).

    The same :class:`fdi.model.LinearModel` as :func:`fdi.model.linearize` gives
    for parameters with these coefficients (the tests hold them equal), with
    optional per-wheel torque gains (``B diag(gains)``).  ``params`` of the
    result is :func:`equivalent_params` (None if the coefficients have no
    physical equivalent).
    """
    point = point or OperatingPoint.paper()
    try:
        eq = equivalent_params(coef)
    except IdentificationError:
        eq = None
    robot = Robot(eq or RobotParams())
    arr = coef.as_array() if hasattr(coef, "as_array") else np.asarray(coef, float)
    robot.coef = Coefficients(*map(float, arr))
    x0 = point.state()
    if point.tau is not None:
        u0 = np.array(point.tau)
    else:
        k = robot.coef
        c, s = cos(point.phi), sin(point.phi)
        w1 = -(k.a2 / k.a1) * (c * point.vx + s * point.vy)
        w2 = -(k.a2 / k.a1) * (-s * point.vx + c * point.vy)
        u0 = np.linalg.solve(T_U, [-w1, w2 / sqrt(3.0), 0.0])
    A, B = robot.jacobians(x0, u0)
    gk = np.ones(3) if gains is None else np.asarray(gains, float).reshape(3)
    B = B * gk[None, :]
    c_aff = robot.f(x0, u0 * gk) - A @ x0 - B @ u0
    C = np.eye(6) if C is None else as_matrix("C", C, cols=6)
    return LinearModel(A=A, B=B, C=C, c=c_aff, x0=x0, u0=u0, point=point, params=eq)


def physical_parameters(ident, geometry=None, fix="K", value=None):
    """Table I's parameters from the identified coefficients, with standard errors (delta method).

    The coefficients fix ``(M, Io, IQ, beta, K)`` only up to a common scale, so
    one is taken as known: ``fix="K"`` (the torque gain, 1 by default) or
    ``fix="M"`` (the mass, e.g. weighed).  The geometry ``R``, ``Rw`` is Table
    I's (or ``geometry``).  When ``a4`` is not determined it is fixed at Table
    I's ratio ``a4 / a1``, which is the assumption that ``Io`` is Table I's: ``M``
    and ``IQ`` are then reported under it.  ``beta`` follows from ``a2`` (translation) and again
    from ``b2`` (rotation): both are given, and their agreement is a check of
    the model's structure.  A parameter that depends on an undetermined
    coefficient is reported as not determined.

    Returns
    -------
    dict
        ``{name: {"value", "se", "ci", "unit", "determined"}}`` for ``M, Io, IQ,
        beta (from a2), beta_rot (from b2), K`` and ``R_eff`` (the effective wheel
        distance ``-b2 a1 / (b1 a2)``), plus ``assumed``.
    """
    g = geometry or RobotParams()
    Rw, R = g.Rw, g.R
    known = g.K if value is None and fix == "K" else (g.M if value is None else float(value))
    if fix not in ("K", "M"):
        raise IdentificationError(f"fix must be 'K' or 'M'; got {fix!r}")

    def phys(c):
        a1, a2, a4, b1, b2 = c
        if fix == "K":
            K = known
            Dm = K * Rw / a1
        else:
            Dm = 2 * known * Rw ** 2 / (1 - a4)
            K = a1 * Dm / Rw
        Io = a4 * Dm / 3
        M = (Dm - 3 * Io) / (2 * Rw ** 2)
        beta = -a2 * Dm / 3
        J = R * K * Rw / b1
        IQ = (J - 3 * Io * R ** 2) / Rw ** 2
        beta_rot = b2 * J / (3 * R ** 2)
        R_eff = -b2 * a1 / (b1 * a2)
        return np.array([M, Io, IQ, beta, beta_rot, K, R_eff])

    names = ("M", "Io", "IQ", "beta", "beta_rot", "K", "R_eff")
    units = ("kg", "kg.m2", "kg.m2", "N.m.s/rad", "N.m.s/rad", "-", "m")
    deps = {"M": ("a1", "a4"), "Io": ("a1", "a4"), "IQ": ("a1", "a4", "b1"), "beta": ("a1", "a2"),
            "beta_rot": ("b1", "b2"), "K": ("a1", "a4"), "R_eff": ("a1", "a2", "b1", "b2")}
    if fix == "K":
        deps.update(M=("a1", "a4"), Io=("a1", "a4"), IQ=("a1", "a4", "b1"), beta=("a1", "a2"), beta_rot=("b1", "b2"),
                    K=())
    else:
        deps.update(M=(), Io=("a4",), IQ=("a1", "a4", "b1"), beta=("a2", "a4"), beta_rot=("a1", "a4", "b1", "b2"),
                    K=("a1", "a4"))
    c = np.array([ident.values[n] for n in COEFFICIENTS])
    idx = [PARAMETERS.index(n) for n in COEFFICIENTS]
    C = ident.cov[np.ix_(idx, idx)]
    p0 = phys(c)
    Jm = np.zeros((len(names), 5))
    for j in range(5):
        d = 1e-6 * max(abs(c[j]), 1e-12)
        cp, cm = c.copy(), c.copy()
        cp[j] += d
        cm[j] -= d
        Jm[:, j] = (phys(cp) - phys(cm)) / (2 * d)
    se = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", Jm, C, Jm), 0.0))
    z = norm.ppf(0.5 + ident.confidence / 2)
    # a4 fixed at Table I's ratio a4 / a1 = 3 Io / (K Rw) is the assumption "Io is Table I's": then M and IQ follow
    ratio = not ident.determined["a4"] and any("ratio" in u for u in ident.undetermined)
    out = {}
    for j, n in enumerate(names):
        need = [d for d in deps[n] if not (ratio and d == "a4" and n != "Io")]
        det = all(ident.determined[d] for d in need)
        out[n] = {"value": float(p0[j]), "se": float(se[j]), "ci": [float(p0[j] - z * se[j]), float(p0[j] + z * se[j])],
                  "unit": units[j], "determined": bool(det)}
    out["assumed"] = {"fixed": fix, "value": known, "Rw": Rw, "R": R,
                      "Io": "Table I's (a4 not determined)" if ratio else "identified"}
    return out


# ----------------------------------------------------------------------------- the fit

def _simulate_py(phi, u, V0, h, par, Rw, R, ws):  # pragma: no cover - compiled by numba
    N = phi.shape[0]
    out = np.zeros((N, 3))
    a1, a2, a4, b1, b2 = par[0], par[1], par[2], par[3], par[4]
    T = par[14]
    th = np.array([0.5235987755982988, 2.6179938779914944, 4.71238898038469])
    x = np.zeros(3)
    x[0], x[1], x[2] = V0[0], V0[1], V0[2]
    out[0, 0], out[0, 1], out[0, 2] = x[0], x[1], x[2]
    ta = np.zeros(3)                                      # lag state, exact between samples
    for i in range(3):
        ta[i] = u[0, i]
    tq = np.zeros((3, 3))                                 # applied torque at t_k, t_k + h/2, t_k + h
    ks = np.zeros((4, 3))
    xs = np.zeros(3)
    e_half = np.exp(-0.5 * h / T) if T > 0 else 0.0
    e_full = e_half * e_half
    for k in range(N - 1):
        for i in range(3):
            tau = u[k, i]
            tq[0, i] = ta[i]
            tq[1, i] = tau + (ta[i] - tau) * e_half
            tq[2, i] = tau + (ta[i] - tau) * e_full
            ta[i] = tq[2, i]
        for stage in range(4):
            if stage == 0:
                p, j = phi[k], 0
                for m in range(3):
                    xs[m] = x[m]
            elif stage == 1:
                p, j = 0.5 * (phi[k] + phi[k + 1]), 1
                for m in range(3):
                    xs[m] = x[m] + 0.5 * h * ks[0, m]
            elif stage == 2:
                p, j = 0.5 * (phi[k] + phi[k + 1]), 1
                for m in range(3):
                    xs[m] = x[m] + 0.5 * h * ks[1, m]
            else:
                p, j = phi[k + 1], 2
                for m in range(3):
                    xs[m] = x[m] + h * ks[2, m]
            vx, vy, vp = xs[0], xs[1], xs[2]
            fx = a2 * vx - a4 * vy * vp
            fy = a2 * vy + a4 * vx * vp
            fp = -b2 * vp
            for i in range(3):
                ang = p + th[i]
                tx, ty = -np.sin(ang), np.cos(ang)
                om = (tx * vx + ty * vy + R * vp) / Rw
                wi = par[5 + i] * tq[j, i] - par[8 + i] * om - par[11 + i] * np.tanh(om / ws)
                fx += 2.0 * a1 * tx * wi
                fy += 2.0 * a1 * ty * wi
                fp += b1 * wi
            ks[stage, 0], ks[stage, 1], ks[stage, 2] = fx, fy, fp
        for m in range(3):
            x[m] += h / 6.0 * (ks[0, m] + 2.0 * ks[1, m] + 2.0 * ks[2, m] + ks[3, m])
        out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = x[0], x[1], x[2]
    return out


_SIM = []


def simulate_velocities(ident, y, u, h):
    """The identified model's velocities ``(VX, VY, Vphi)`` driven by the commanded torques ``u``.

    The heading is the measured one (an input), the velocities start at the
    first measured ones and are integrated with RK4 (the torques held over each
    step, the lag state starting at the first torques).
    """
    return _simulate(ident.psi, y, u, h, ident.geometry, ident.coulomb_speed)


def _simulate(psi, y, u, h, geometry=None, coulomb_speed=0.05):
    if not _SIM:
        _SIM.append(njit_cached(_simulate_py))
    y = np.asarray(y, float)
    g = geometry or RobotParams()
    return _SIM[0](np.ascontiguousarray(y[:, 2]), np.ascontiguousarray(u, dtype=float),
                   np.ascontiguousarray(y[0, 3:6]), float(h), np.asarray(psi, float), g.Rw, g.R, float(coulomb_speed))


def fit_quality(ident, y, u, h):
    """Normalised simulation error of the identified model on a record.

    Returns
    -------
    dict
        ``nrmse`` per channel (``rms(v - v_model) / std(v)``), ``fit_percent``
        (``100 (1 - nrmse)``), ``noise_floor`` (the NRMSE the measurement noise
        alone gives: ``sigma / std(v)``), and ``simulated`` (N, 3).
    """
    y = np.asarray(y, float)
    sim = simulate_velocities(ident, y, u, h)
    v = y[:, 3:6]
    sd = np.maximum(np.std(v, axis=0), 1e-300)
    nrmse = np.sqrt(np.mean((v - sim) ** 2, axis=0)) / sd
    floor = noise_levels(y)[3:6] / sd
    return {"channels": ["VX", "VY", "Vphi"], "nrmse": nrmse.tolist(), "fit_percent": (100 * (1 - nrmse)).tolist(),
            "noise_floor": floor.tolist(), "simulated": sim}

"""Fit the diagnoser to a robot: identification from fault-free data, the threshold from a false-alarm target.

``fdi calibrate`` (docs/calibration.md) in four steps:

1. **Data.**  A fault-free log (:mod:`fdi.studies.logs`), or a plant FMU that
   fdi drives itself (:func:`record_fmu`, FMPy's ``FMU2Slave`` stepped at the
   diagnoser's step) with an excitation it designs
   (:func:`fdi.identification.design_excitation`: multisine, PRBS or steps
   within the torque limit), the sensor noise of the system added (variance
   1e-6, the ``SensorNoise`` stream).
2. **Identification** (:func:`fdi.identification.identify`): the five
   coefficients with per-wheel gains, friction deviations, Coulomb torques and
   the actuator lag, each with its standard error and interval, what the data
   do not determine named; the fit on the held-out last 30 %.  A record that
   is not fault-free (:func:`fdi.identification.check_fault_free`) is refused,
   naming the wheel and the time span, and nothing is written.
3. **Design** on the model linearized with the identified coefficients
   (:func:`fdi.identification.linearize_coefficients`), exported like ``fdi
   design --json --step h``; the engines run it through the equivalent
   :class:`fdi.model.RobotParams` (:func:`fdi.identification.equivalent_params`),
   which give the same linear model exactly.
4. **Threshold** from a false-alarm target (:func:`far_threshold`): fault-free
   operation at the operating point is simulated on the identified model with
   the measured noise, in blocks; the block maxima of ``max_i ||rbar_i||`` are
   fitted with a Gumbel law, and the threshold is the upper confidence bound
   of the level a block exceeds with probability ``FAR x block / 1 h``.  The
   exact Poisson (Garwood) bound on the simulated hours is reported beside it
   (``method="poisson"`` uses it alone, which needs ``3 / FAR`` hours).  Then
   the detection and isolation delays at that threshold for complete and 50 %
   faults, simulated on the identified model (:func:`detection_delays`), next
   to the paper's 8e-4.
"""

import atexit
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference
from scipy.optimize import minimize
from scipy.stats import norm

from ..decoupling import MovingDesign, design_moving_bank
from ..design import design_bank
from ..evaluation import Fault, SensorNoise
from ..exceptions import FDIError, ScenarioError
from ..fmi.contract import check_plant
from ..fmi.log import logging_callbacks
from ..identification import (
    COEFFICIENTS,
    CalibrationFaultError,
    check_fault_free,
    design_excitation,
    equivalent_params,
    fit_quality,
    identify,
    linearize_coefficients,
    physical_parameters,
    regression,
)
from ..model import STATE_NAMES, OperatingPoint, RobotParams
from ..plants import wheel_jacobian
from ..simulation import Scenario, run_kernel, simulate
from ..trajectory import Recorded, check_feasible
from .campaign_stats import poisson_rate
from .logs import RobotLog, diagnose_log
from .plantswap import _resolve_plant, validate_plant
from .plotting import pyplot
from .report import json_default

__all__ = ["CalibrationError", "CalibrationFaultError", "Calibration", "parse_far", "record_fmu", "far_threshold",
           "effective_plant", "block_maxima",
           "detection_delays", "calibrate_record", "calibrate_log", "calibrate_fmu", "design_and_threshold", "logged_path",
           "write_calibration", "design_export", "validate_calibrated", "WINDOWS", "PAPER_THRESHOLD"]

#: The windows ``--window auto`` chooses from [s].
WINDOWS = (0.05, 0.1, 0.2, 0.5)
#: The paper's threshold, the reference every calibration is compared with.
PAPER_THRESHOLD = 8e-4


class CalibrationError(FDIError, ValueError):
    """A calibration request that cannot be carried out (bad target, unusable plant, too little data)."""


def parse_far(spec):
    """A false-alarm target per hour from ``"0.1/h"``, ``"0.1"``, ``"2/day"`` or a number."""
    if isinstance(spec, (int, float)):
        v, unit = float(spec), 1.0
    else:
        s = str(spec).strip().lower().replace(" ", "")
        unit = 1.0
        for suffix, per in (("/hour", 1.0), ("perhour", 1.0), ("/h", 1.0), ("/day", 1 / 24.0), ("/d", 1 / 24.0),
                            ("/min", 60.0)):
            if s.endswith(suffix):
                s, unit = s[: -len(suffix)], per
                break
        try:
            v = float(s)
        except ValueError:
            raise CalibrationError(f"--far: {spec!r} is not a rate; expected false alarms per hour such as 0.1/h "
                                   "or 0.1") from None
    rate = v * unit
    if not (math.isfinite(rate) and rate > 0):
        raise CalibrationError(f"--far: {spec!r} must be a positive rate per hour; got {rate}")
    return rate


# ----------------------------------------------------------------------------- driving a plant FMU

_TMP = []


def _cleanup():
    for d in _TMP:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_cleanup)


def record_fmu(fmu, u, h, x0=None, mapping=None, parameters=None, log=None):
    """Drive a plant FMU with the torques ``u`` and record its states.

    The FMU is checked against the plant contract first
    (:func:`fdi.fmi.contract.check_plant`), then stepped with FMPy's
    ``FMU2Slave``: sample ``k`` sets ``tau = u_k`` and calls ``doStep(k h, h)``;
    the outputs before the first step are the initial state, so row ``k`` is
    the state at ``t_k`` and ``u_k`` is held over ``[t_k, t_k+1)`` (the
    convention of every engine).

    Parameters
    ----------
    fmu : path-like
    u : array_like (N, 3)
    h : float
        Communication step [s].
    x0 : array_like, optional
        Initial state (``X0 .. Vphi0``); the FMU's default otherwise.
    mapping : dict, optional
        ``{contract name: FMU name}``.
    parameters : dict, optional
        The FMU's own parameters (``{name: value}``), e.g. ``beta_factor``.
    log : list, optional
        Receives ``(status, message)`` of what the FMU logs.

    Returns
    -------
    ndarray (N, 6)
        The states ``X .. Vphi`` at ``t_0 .. t_N-1``.
    """
    rep = check_plant(fmu, mapping)
    rep.raise_for_problems()
    name = {k: (rep.mapping or {}).get(k, k) for k in list(STATE_NAMES) + ["tau1", "tau2", "tau3"] +
            [f"{s}0" for s in STATE_NAMES]}
    md = read_model_description(str(fmu))
    vr = {v.name: v for v in md.modelVariables}
    for p in (parameters or {}):
        if p not in vr or vr[p].causality != "parameter":
            raise CalibrationError(f"plant FMU {Path(fmu).name}: no parameter {p!r}; expected one of "
                                   f"{', '.join(v.name for v in md.modelVariables if v.causality == 'parameter')}")
    u = np.asarray(u, float)
    messages = [] if log is None else log
    callbacks = logging_callbacks(messages)
    tmp = tempfile.mkdtemp(prefix="fdi-calibrate-")
    _TMP.append(tmp)                                      # removed at exit: the library stays loaded (pythonfmu)
    unzip = extract(str(fmu), unzipdir=tmp)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="calibration_plant")
    slave.instantiate(callbacks=callbacks)
    try:
        slave.setupExperiment(startTime=0.0)
        starts = dict(parameters or {})
        if x0 is not None:
            starts.update({name[f"{s}0"]: float(v) for s, v in zip(STATE_NAMES, x0)})
        for p, v in starts.items():
            var = vr[p]
            if var.type == "Integer":
                slave.setInteger([var.valueReference], [int(v)])
            elif var.type == "Boolean":
                slave.setBoolean([var.valueReference], [bool(v)])
            else:
                slave.setReal([var.valueReference], [float(v)])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        vin = (fmi2ValueReference * 3)(*[vr[name[f"tau{i}"]].valueReference for i in (1, 2, 3)])
        vout = (fmi2ValueReference * 6)(*[vr[name[s]].valueReference for s in STATE_NAMES])
        zin, out = (fmi2Real * 3)(), (fmi2Real * 6)()
        c = slave.component
        set_real, do_step, get_real = slave.fmi2SetReal, slave.fmi2DoStep, slave.fmi2GetReal
        N = u.shape[0]
        Y = np.zeros((N, 6))
        get_real(c, vout, 6, out)
        Y[0] = out[:]
        for k in range(N - 1):
            zin[:] = u[k].tolist()
            set_real(c, vin, 3, zin)
            do_step(c, k * h, h, 1)
            get_real(c, vout, 6, out)
            Y[k + 1] = out[:]
        slave.terminate()
    except Exception as exc:
        text = "; ".join(m for _, m in messages[-5:]) if messages else "the FMU logged nothing"
        raise CalibrationError(f"plant FMU {Path(fmu).name} failed while recording the calibration run ({exc}); "
                               f"FMU log: {text}") from None
    finally:
        try:
            slave.fmi2FreeInstance(slave.component)      # not freeInstance: that would unload the library
        except Exception:  # noqa: BLE001 - cleanup must go on
            pass
    if not np.all(np.isfinite(Y)):
        k = int(np.argwhere(~np.isfinite(Y))[0, 0])
        raise CalibrationError(f"plant FMU {Path(fmu).name} output a non-finite state at t = {k * h:.6g} s; "
                               "expected finite outputs (lower --tau-max?)")
    return Y


# ----------------------------------------------------------------------------- threshold from a false-alarm rate

def _gumbel_fit(m):
    """Gumbel MLE ``(mu, beta)`` of block maxima with the inverse observed information (covariance)."""
    m = np.asarray(m, float)

    def nll(p):
        mu, lb = p
        b = math.exp(lb)
        z = (m - mu) / b
        return float(np.sum(z + np.exp(-z)) + m.size * lb)

    s0 = max(float(np.std(m)) * math.sqrt(6) / math.pi, 1e-300)
    p0 = np.array([float(np.mean(m)) - 0.5772 * s0, math.log(s0)])
    res = minimize(nll, p0, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-12, "maxiter": 4000})
    p = res.x
    # observed information by central differences
    Hm = np.zeros((2, 2))
    d = np.array([1e-4 * math.exp(p[1]), 1e-4])
    for i in range(2):
        for j in range(2):
            e_i, e_j = np.eye(2)[i] * d[i], np.eye(2)[j] * d[j]
            Hm[i, j] = (nll(p + e_i + e_j) - nll(p + e_i - e_j) - nll(p - e_i + e_j) + nll(p - e_i - e_j)) / (
                4 * d[i] * d[j])
    try:
        cov = np.linalg.inv(Hm)
    except np.linalg.LinAlgError:
        raise CalibrationError(f"the fault-free maxima ({m.size} blocks, spread {float(np.ptp(m)):.3g}) do not "
                               "determine a Gumbel law; simulate more hours (--far-hours) or check the noise "
                               "estimate") from None
    return p[0], p[1], cov


def effective_plant(ident, params, point):
    """The identified robot at the operating point as the engine can run it.

    The design model has one gain and no Coulomb friction; at the operating
    point (constant torques, wheel speeds away from zero) the identified
    per-wheel gains, friction deviations and Coulomb torques make wheel ``i``
    deliver ``w_i = k_i tau_i - e_i omega_i - c_i tanh(omega_i / omega_s)``
    instead of ``tau_i``.  The engine's plant reproduces that with the input
    coefficients ``a1, b1`` scaled by ``s = max_i w_i / tau_i`` and constant
    partial "faults" from ``t = 0`` of severity ``1 - (w_i / tau_i) / s``.

    Returns
    -------
    plant : RobotParams
    offsets : tuple of Fault
    ratio : ndarray (3,)
        ``w_i / tau_i``.
    """
    tau = point.torques(params)
    x = point.state()
    geo = ident.geometry or RobotParams()
    om = wheel_jacobian(x[2], geo) @ x[3:6]
    v = ident.values
    w = np.array([v[f"k{i + 1}"] * tau[i] - v[f"e{i + 1}"] * om[i]
                  - v[f"c{i + 1}"] * math.tanh(om[i] / ident.coulomb_speed) for i in range(3)])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.abs(tau) > 1e-12, w / np.where(tau == 0, 1, tau), 1.0)
    s = float(max(ratio.max(), 1e-6))
    c = ident.coefficients().as_array().copy()
    c[0] *= s
    c[3] *= s
    plant = equivalent_params(c, geo)
    offsets = tuple(Fault(i + 1, 0.0, float(1 - ratio[i] / s)) for i in range(3) if 1 - ratio[i] / s > 1e-12)
    return plant, offsets, ratio


def block_maxima(params, point, window, noise_variance, hours, block=10.0, h=1e-3, seed0=1000, poles=None,
                 plant=None, offsets=(), scheme="fixed", trajectory=None):
    """Fault-free maxima of ``max_i ||rbar_i||`` over consecutive ``block``-second runs.

    The diagnoser is designed on ``params``; the plant is ``plant`` (default
    ``params``) with the constant per-wheel ``offsets`` of :func:`effective_plant`.
    Each block is its own run (its own seed), without the stop, from the
    operating point's state: ``round(hours * 3600 / block)`` runs on the
    compiled engine, at the step ``h`` the diagnoser will run at, with the
    diagnoser of ``scheme`` (the body-frame bank's residuals do not depend on
    the motion in continuous time; at a log's coarser step the known input
    held over a step does, so a moving robot's log passes its own path as
    ``trajectory``: every block then follows it, from its start).
    """
    n = max(1, int(round(hours * 3600.0 / block)))
    out = np.zeros(n)
    base = Scenario(point=point, duration=block, h=h, noise_variance=noise_variance, window=window,
                    threshold=1e9, stop=False, plant_params=plant or params, design_params=params, poles=poles,
                    faults=tuple(offsets), scheme=scheme, trajectory=trajectory)
    for j in range(n):
        r = run_kernel(base.with_(seed=seed0 + j), record=False)
        out[j] = float(max(np.max(r["peak_pre"]), np.max(r["peak_post"])))
    return out


def far_threshold(params, point=None, target=0.1, window=0.1, noise_variance=1e-6, confidence=0.95, hours=1.0,
                  block=10.0, method="evt", h=1e-3, poles=None, maxima=None, plant=None, offsets=(), scheme="fixed",
                  trajectory=None):
    """The threshold that keeps the false-alarm rate under ``target`` per hour, with confidence ``confidence``.

    Parameters
    ----------
    params : RobotParams
        The identified model (plant and design).
    point : OperatingPoint, optional
        Where the diagnoser runs (the paper's by default).
    target : float
        False alarms per hour.
    window : float
        Moving-average window [s].
    noise_variance : float
        Measurement noise on each output.
    confidence : float
        Of the bound.
    hours : float
        Fault-free hours simulated.
    block : float
        Block (run) length [s].
    method : {"evt", "poisson"}
        ``evt``: Gumbel fit of the block maxima, threshold = upper confidence
        bound of the level exceeded with probability ``p = target x block /
        3600`` per block (delta method on the fit's observed information);
        ``poisson``: the lowest threshold whose exact Poisson (Garwood) upper
        bound on the simulated hours is under the target (needs at least
        ``-ln(1 - confidence) / target`` hours).
    maxima : array_like, optional
        Block maxima already simulated.
    plant, offsets :
        The simulated plant, when it is not ``params`` (:func:`effective_plant`).

    Returns
    -------
    dict
        ``threshold``, ``method``, ``target_per_hour``, ``confidence``, ``hours``, ``blocks``, ``block``,
        ``gumbel`` (``mu``, ``beta``), ``level`` (the point estimate), ``exceedances`` at the threshold,
        ``garwood`` (:func:`fdi.studies.campaign_stats.poisson_rate` of the simulated hours at the threshold),
        ``peak`` (largest block maximum).
    """
    point = point or OperatingPoint.paper()
    if method not in ("evt", "poisson"):
        raise CalibrationError(f"threshold method must be 'evt' or 'poisson'; got {method!r}")
    if method == "poisson":
        need = -math.log(1 - confidence) / target
        if hours < need:
            raise CalibrationError(f"the exact Poisson bound needs at least {need:.3g} fault-free hours for "
                                   f"{target:g}/h at {confidence:.0%} (--far-hours); got {hours:g} (or use the "
                                   "extreme-value fit, --far-method evt)")
    m = block_maxima(params, point, window, noise_variance, hours, block, h, poles=poles, plant=plant,
                     offsets=offsets, scheme=scheme, trajectory=trajectory) if maxima is None else np.asarray(maxima, float)
    T = m.size * block / 3600.0
    mu, lb, cov = _gumbel_fit(m)
    beta = math.exp(lb)
    p = target * block / 3600.0
    yp = -math.log(-math.log1p(-p))
    level = mu + beta * yp
    grad = np.array([1.0, beta * yp])                       # d level / d (mu, log beta)
    se = math.sqrt(max(float(grad @ cov @ grad), 0.0))
    z = norm.ppf(confidence)
    if method == "evt":
        thr = level + z * se
    else:
        srt = np.sort(m)[::-1]
        k = 0
        while k + 1 < srt.size and poisson_rate(k + 1, T, confidence)["upper"] <= target:
            k += 1
        thr = float(srt[k]) * (1 + 1e-9)
    exc = int(np.sum(m > thr))
    return {"threshold": float(thr), "method": method, "target_per_hour": float(target), "confidence": confidence,
            "hours": T, "blocks": int(m.size), "block": block, "window": window,
            "gumbel": {"mu": mu, "beta": beta, "cov": cov.tolist()}, "level": float(level), "level_se": se,
            "exceedances": exc, "garwood": poisson_rate(exc, T, confidence), "peak": float(m.max()),
            "noise_variance": noise_variance}


def detection_delays(params, threshold, window=0.1, point=None, noise_variance=1e-6, seeds=(0, 1, 2),
                     severities=(1.0, 0.5), fault_time=2.0, duration=3.5, poles=None, scheme="fixed", h=1e-3):
    """Detection and isolation delays of single faults on the model ``params`` at ``threshold``, with the
    diagnoser of ``scheme`` at the step ``h``.

    Returns
    -------
    dict
        Per severity (``"1"``, ``"0.5"``): ``detection`` and ``isolation`` (median, max, over every wheel and
        seed, seconds), ``isolated`` (fraction), ``wrong`` (runs with a wrong flag within 1 s) and
        ``false_alarms``.
    """
    point = point or OperatingPoint.paper()
    out = {}
    for rho in severities:
        det, iso, ok, wrong, fa, n = [], [], 0, 0, 0, 0
        for i in (1, 2, 3):
            for s in seeds:
                sc = Scenario(point=point, faults=(Fault(i, fault_time, rho),), duration=duration,
                              noise_variance=noise_variance, seed=s, window=window, threshold=threshold,
                              plant_params=params, design_params=params, poles=poles, scheme=scheme, h=h)
                sm = simulate(sc).summary
                n += 1
                fa += bool(sm["false_alarms"])
                wrong += bool(sm.get("wrong_flags_within"))
                if sm["detection_delay"] is not None:
                    det.append(sm["detection_delay"])
                if sm["isolated"]:
                    ok += 1
                    iso.append(sm["isolation_delay"])
        out[f"{rho:g}"] = {"runs": n, "detection_median": float(np.median(det)) if det else None,
                           "detection_max": float(np.max(det)) if det else None,
                           "isolation_median": float(np.median(iso)) if iso else None,
                           "isolation_max": float(np.max(iso)) if iso else None,
                           "isolated": ok / n, "wrong": wrong, "false_alarms": fa}
    return out


# ----------------------------------------------------------------------------- the calibration

@dataclass
class Calibration:
    """The outcome of one calibration (see the module docstring); :meth:`as_dict` is ``calibration.json``."""

    identification: object
    fit: dict
    physical: dict
    params: RobotParams
    design: object
    h: float
    point: OperatingPoint
    threshold: float
    window: float
    far: dict = None
    delays: dict = None
    paper_delays: dict = None
    windows: list = field(default_factory=list)
    source: dict = field(default_factory=dict)
    noise_variance: float = 1e-6
    seconds: dict = field(default_factory=dict)
    holdout: dict = None
    excitation: dict = None
    data: dict = None

    @property
    def scheme(self):
        """``"decoupled"`` (the body-frame bank) or ``"fixed"``: the scheme of :attr:`design`."""
        return "decoupled" if isinstance(self.design, MovingDesign) else "fixed"

    def as_dict(self):
        idn = self.identification
        d = idn.as_dict()
        est = {n: {"value": v["value"], "se": v["se"], "ci": v["ci"], "unit": v["unit"], "determined": v["determined"]}
               for n, v in d["parameters"].items()}
        out = dict(est)
        out.update({
            "source": self.source, "step": self.h,
            "estimator": {"method": "integral form over windows, least squares then instrumental variables "
                                    "(instruments from the model's simulated velocities), Newey-West intervals",
                          "window": d["window"], "windows": d["windows"], "confidence": d["confidence"],
                          "undetermined": d["undetermined"], "terms": d["terms"], "condition": d["condition"],
                          "noise_sigma": d["noise_sigma"], "residual_rms": d["residual_rms"]},
            "covariance": d["covariance"],
            "physical": self.physical,
            "equivalent_params": self.params.as_dict(),
            "fit": {k: v for k, v in self.fit.items() if k not in ("simulated", "measured")},
            "operating_point": self.point.as_dict(), "scheme": self.scheme,
            "threshold": self.threshold, "window": self.window, "noise_variance": self.noise_variance,
            "far": self.far, "window_choice": self.windows,
            "delays": self.delays, "paper_threshold": PAPER_THRESHOLD, "paper_delays": self.paper_delays,
            "hold_check": self.holdout, "excitation": self.excitation, "seconds": self.seconds})
        return out


def design_export(design, h, threshold=None, window=None, extra=None):
    """The design export of ``fdi design --json FILE --step h`` (docs/theory.md §6.4) of either scheme
    (:class:`fdi.design.DiagnoserDesign` or :class:`fdi.decoupling.MovingDesign`), plus ``threshold``,
    ``window`` (read back by ``fdi diagnose``) and ``extra``."""
    out = design.export(h)
    if threshold is not None:
        out["threshold"] = float(threshold)
    if window is not None:
        out["window"] = float(window)
    if extra:
        out.update(extra)
    return out


def calibrate_record(y, u, h, point=None, far=None, window=0.1, threshold=PAPER_THRESHOLD, confidence=0.95,
                     far_hours=1.0, far_method="evt", holdout=0.3, delays=True, source=None, poles=None,
                     identify_kw=None, hold=None, scheme="decoupled", path=None):
    """Calibrate from a fault-free record (measured states ``y``, commanded torques ``u`` at step ``h``).

    The record may come from a robot at rest, at an operating point, under excitation or following any path:
    the identification fits the nonlinear model along whatever the record holds.

    Parameters
    ----------
    point : OperatingPoint, optional
        Where the fixed-scheme diagnoser is designed, and the threshold and delays simulated (the paper's point
        by default).
    scheme : {"decoupled", "fixed"}
        The diagnoser designed on the identified model: the body-frame bank (default; it holds at every heading
        and speed) or the bank fixed at ``point``.  Threshold and delays are those of that diagnoser at ``h``.
    path : Trajectory, optional
        The path the record follows (:func:`logged_path`): the fault-free runs that set the threshold follow it
        too (blocks as long as the path), so the threshold covers what the motion adds at this step.
    far : float or str, optional
        False-alarm target per hour (``"0.1/h"``); without it the threshold is ``threshold``.
    window : float or "auto"
        Moving-average window [s], or chosen from :data:`WINDOWS` (needs ``far``).
    holdout : float
        Share of the record at its end kept out of the fit to measure it (0.3).
    hold : (y, u), optional
        A fault-free record at the operating point (constant torques): the diagnoser's residuals on it are
        compared with the simulated block maxima.

    Raises
    ------
    CalibrationFaultError
        The record is not fault-free (wheel and time span in the message); nothing is designed.
    """
    t_start = time.perf_counter()
    point = point or OperatingPoint.paper()
    kw = dict(identify_kw or {})
    y = np.asarray(y, float)
    u = np.asarray(u, float)
    ident = identify(y, u, h, **kw)
    reg = regression(y, u, h, kw.get("window", 0.05), lag=max(0.0, ident.values["T"]))
    found = check_fault_free(reg, ident)
    if found:
        raise CalibrationFaultError("the calibration data are not fault-free: " + "; ".join(f.message for f in found)
                                    + "; no design written (calibrate on fault-free data)", found)
    t_ident = time.perf_counter()
    # held-out fit: identify on the first part, simulate the rest
    n_fit = int(round((1 - holdout) * y.shape[0]))
    hold_ident = identify(y, u, h, mask=reg.start + reg.n <= n_fit, **kw) if holdout > 0 else ident
    fit = fit_quality(hold_ident, y[n_fit:], u[n_fit:], h) if holdout > 0 else fit_quality(ident, y, u, h)
    fit["t0"] = n_fit * h
    fit["measured"] = y[n_fit:, 3:6] if holdout > 0 else y[:, 3:6]
    coef = ident.coefficients()
    params = equivalent_params(coef, ident.geometry)
    if scheme not in ("decoupled", "fixed"):
        raise CalibrationError(f"scheme must be decoupled or fixed; got {scheme!r}")
    design = design_moving_bank(params, poles=poles) if scheme == "decoupled" else \
        design_bank(linearize_coefficients(coef, point), poles=poles)
    noise_var = float(np.max(ident.sigma) ** 2)
    if not noise_var > 1e-20:
        raise CalibrationError(f"the record shows no measurement noise (variance {noise_var:.3g} at the step {h:g} s): "
                               "a log interpolated to a finer step than it was recorded at hides its noise, and the "
                               "threshold would be set for a noise-free robot; calibrate at the log's own step "
                               "(--log-step, the default for bags)")
    t_design = time.perf_counter()
    far_res, windows = None, []
    if far is not None:
        target = parse_far(far)
        cands = WINDOWS if window == "auto" else (float(window),)
        plant, offsets, ratio = effective_plant(ident, params, point)
        block = 10.0 if path is None else float(path.duration)
        for w in cands:
            fr = far_threshold(params, point, target, w, noise_var, confidence, far_hours, method=far_method, h=h,
                               poles=poles, plant=plant, offsets=offsets, scheme=scheme, trajectory=path,
                               block=block)
            fr["path"] = None if path is None else path.describe()
            fr["wheel_torque_ratio"] = ratio.tolist()
            entry = {"window": w, "threshold": fr["threshold"], "far": fr}
            if delays or window == "auto":
                entry["delays"] = detection_delays(params, fr["threshold"], w, point, noise_var, poles=poles,
                                                   scheme=scheme, h=h)
            windows.append(entry)
        if window == "auto":
            def score(e):
                d = e["delays"]["0.5"]
                return (d["isolated"] < 1.0, d["isolation_max"] if d["isolation_max"] is not None else 1e9)
            best = min(windows, key=score)
        else:
            best = windows[0]
        threshold, window, far_res = best["threshold"], best["window"], best["far"]
        dl = best.get("delays")
    else:
        if window == "auto":
            raise CalibrationError("--window auto needs a false-alarm target (--far)")
        window = float(window)
        dl = detection_delays(params, threshold, window, point, noise_var, poles=poles, scheme=scheme,
                              h=h) if delays else None
    paper = detection_delays(params, PAPER_THRESHOLD, 0.1, point, noise_var, poles=poles, scheme=scheme,
                             h=h) if delays else None
    hold_check = None
    if hold is not None:
        hold_check = _hold_check(hold, h, design, window, threshold, far_res, point)
    t_end = time.perf_counter()
    return Calibration(ident, fit, physical_parameters(ident), params, design, h, point, float(threshold),
                       float(window), far_res, dl, paper, windows, source or {}, noise_var,
                       {"identification": t_ident - t_start, "design": t_design - t_ident,
                        "threshold_and_delays": t_end - t_design, "total": t_end - t_start}, hold_check)


def _hold_check(hold, h, design, window, threshold, far_res, point):
    """The calibrated diagnoser on a measured fault-free stretch at the operating point."""
    yh, uh = (np.asarray(a, float) for a in hold)
    fd, path = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    try:
        Path(path).write_text(json.dumps(design_export(design, h), default=json_default))
        lg = RobotLog(np.arange(yh.shape[0]) * h, yh, uh, h, "hold at the operating point", "as recorded")
        d = diagnose_log(lg, path, window=window, threshold=threshold, x0=point.state())
    finally:
        os.unlink(path)
    skip = int(round(0.5 / h))
    peak = float(d.rnorm[skip:].max())
    out = {"seconds": yh.shape[0] * h, "peak": peak, "margin": peak / threshold, "flags": d.summary["flagged"]}
    if far_res is not None:
        g = far_res["gumbel"]
        blocks = max(1.0, (yh.shape[0] * h - 0.5) / far_res["block"])
        # probability that the simulated model's maximum over this many blocks is below the measured peak
        out["simulated_quantile"] = float(math.exp(-blocks * math.exp(-(peak - g["mu"]) / g["beta"])))
    return out


def logged_path(log, knot=0.5, moving=0.005):
    """The path a log follows, as a :class:`fdi.trajectory.Recorded` cubic spline through its measured poses every
    ``knot`` seconds (smooth: the noise is not followed), or None when the robot hardly moves (below ``moving``
    m/s and rad/s everywhere)."""
    if float(np.max(np.abs(log.y[:, 3:6]))) < moving:
        return None
    every = max(1, int(round(knot / log.h)))
    k = np.unique(np.r_[np.arange(0, log.n, every), log.n - 1])
    return Recorded(log.t[k] - log.t[0], log.y[k, 0], log.y[k, 1], log.y[k, 2])


def calibrate_log(log, **kw):
    """:func:`calibrate_record` on a :class:`fdi.studies.logs.RobotLog`; a robot that moves has its fault-free
    threshold runs follow the log's own path (:func:`logged_path`)."""
    src = {"kind": "log", **log.describe()}
    if "path" not in kw and kw.get("scheme", "decoupled") == "decoupled":
        path = logged_path(log)
        if path is not None:
            try:  # a path the tracking controller can follow within the torque limit; excitation data is not one
                check_feasible(path, path.duration)
            except ScenarioError:
                path = None
        kw["path"] = path
    return calibrate_record(log.y, log.u, log.h, source=src, **kw)


def calibrate_fmu(fmu, duration=60.0, h=1e-3, tau_max=0.5, excitation="multisine", seed=0, noise_variance=1e-6,
                  point=None, mapping=None, parameters=None, hold=20.0, **kw):
    """Calibrate from a plant FMU: design the excitation, drive the FMU, add the sensor noise, calibrate.

    The excitation starts from the operating point's state; ``hold`` seconds at
    the operating point's torques are recorded too (a second run from the
    point's state) to check the threshold on the plant itself.  Other keywords
    go to :func:`calibrate_record` (``far``, ``window``, ...).
    """
    point = point or OperatingPoint.paper()
    u = design_excitation(excitation, duration, h, tau_max, seed)
    x0 = point.state()
    t0 = time.perf_counter()
    x = record_fmu(fmu, u, h, x0, mapping, parameters)
    y = x + SensorNoise(noise_variance, seed, 6).block(x.shape[0])
    hold_rec = None
    if hold:
        nh = int(round(hold / h))
        uh = np.tile(point.torques(), (nh, 1))
        xh = record_fmu(fmu, uh, h, x0, mapping, parameters)
        hold_rec = (xh + SensorNoise(noise_variance, seed + 1, 6).block(nh), uh)
    t_rec = time.perf_counter() - t0
    src = {"kind": "fmu", "fmu": str(fmu), "mapping": mapping, "parameters": parameters,
           "noise_variance_added": noise_variance, "noise_seed": seed}
    cal = calibrate_record(y, u, h, point=point, source=src, hold=hold_rec, **kw)
    cal.excitation = {"kind": excitation, "duration": duration, "tau_max": tau_max, "seed": seed}
    cal.seconds["recording"] = t_rec
    cal.data = {"y": y, "u": u}
    return cal


def design_and_threshold(fmu, **kw):
    """Calibrate from a plant FMU (:func:`calibrate_fmu`) and return ``(design export dict, threshold, window,
    Calibration)``: what ``fdi validate`` needs to validate the calibrated diagnoser."""
    cal = calibrate_fmu(fmu, **kw)
    return design_export(cal.design, cal.h, cal.threshold, cal.window), cal.threshold, cal.window, cal


# ----------------------------------------------------------------------------- writing

def _fmt(v, se=None, digits=6):
    if v is None:
        return "-"
    return f"{v:.{digits}g}" if se is None else f"{v:.{digits}g} ± {se:.2g}"


def _ms(v):
    return "-" if v is None else f"{1e3 * v:.0f}"


def plot_fit(fit, h, path):
    """Measured against simulated velocities on the held-out data."""
    plt = pyplot()
    sim = fit["simulated"]
    meas = fit["measured"]
    t = fit["t0"] + np.arange(sim.shape[0]) * h
    sel = t <= t[0] + min(6.0, t[-1] - t[0])
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for j, (ax, name, unit) in enumerate(zip(axes, ("VX", "VY", "Vphi"), ("m/s", "m/s", "rad/s"))):
        ax.plot(t[sel], meas[sel, j], lw=0.6, color="0.55", label="measured")
        ax.plot(t[sel], sim[sel, j], lw=1.0, color="C0", label="identified model")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
        ax.set_title(f"{name}: NRMSE {fit['nrmse'][j]:.3f} (noise floor {fit['noise_floor'][j]:.3f})", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s] (held-out data)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def _report(cal):
    idn = cal.identification
    lines = ["# Calibration", ""]
    src = cal.source
    lines.append(f"Data: {src.get('kind', 'record')} {src.get('fmu') or src.get('source') or ''}, step {cal.h:g} s, "
                 f"{idn.windows} windows of {1e3 * idn.window:.0f} ms.")
    lines += ["", "## Identified model", "",
              "Integral form (velocity increments over each window against the integrals of the regressors), "
              "least squares then instrumental variables, Newey-West standard errors "
              f"({int(round(100 * idn.confidence))} % intervals).", "",
              "| parameter | estimate ± SE | interval | unit |", "|---|---|---|---|"]
    for n, v, s, lo, hi, unit, det in idn.table():
        if det:
            lines.append(f"| {n} | {_fmt(v, s)} | [{lo:.6g}, {hi:.6g}] | {unit} |")
        else:
            lines.append(f"| {n} | {_fmt(v)} | not determined: fixed at the prior | {unit} |")
    if idn.undetermined:
        lines += ["", "Not determined by these data: " + "; ".join(idn.undetermined) + "."]
    ph = cal.physical
    lines += ["", "Table I's parameters (assuming " + f"{ph['assumed']['fixed']} = {ph['assumed']['value']:g}, "
              f"R = {ph['assumed']['R']:g} m, Rw = {ph['assumed']['Rw']:g} m, Io {ph['assumed']['Io']}):", "",
              "| parameter | value ± SE | unit |", "|---|---|---|"]
    for n in ("M", "Io", "IQ", "beta", "beta_rot", "K", "R_eff"):
        p = ph[n]
        lines.append(f"| {n} | {_fmt(p['value'], p['se']) if p['determined'] else 'not determined'} | {p['unit']} |")
    f = cal.fit
    lines += ["", f"## Fit on the held-out data (from {f['t0']:.1f} s)", "",
              "| channel | NRMSE | noise floor |", "|---|---|---|"]
    for ch, e, fl in zip(f["channels"], f["nrmse"], f["noise_floor"]):
        lines.append(f"| {ch} | {e:.4f} | {fl:.4f} |")
    lines += ["", "![fit](fit.png)", "", "## Threshold and delays", ""]
    if cal.far:
        fr = cal.far
        lines.append(f"Threshold {cal.threshold:.4g} at window {cal.window:g} s: the {fr['confidence']:.0%} upper "
                     f"bound ({fr['method']}) for at most {fr['target_per_hour']:g} false alarms per hour, from "
                     f"{fr['hours']:.2g} h of simulated fault-free operation in {fr['blocks']} blocks of "
                     f"{fr['block']:g} s (Gumbel fit of the block maxima: mu {fr['gumbel']['mu']:.3g}, beta "
                     f"{fr['gumbel']['beta']:.3g}; exact Poisson bound of those hours at this threshold: "
                     f"{fr['exceedances']} exceedances, rate < {fr['garwood']['upper']:.3g}/h).")
    else:
        lines.append(f"Threshold {cal.threshold:.4g} (given), window {cal.window:g} s.")
    if cal.windows and len(cal.windows) > 1:
        lines += ["", "| window (s) | threshold | median detection, complete / 50 % (ms) |", "|---|---|---|"]
        for e in cal.windows:
            d = e["delays"]
            lines.append(f"| {e['window']:g} | {e['threshold']:.3g} | {_ms(d['1']['detection_median'])} / "
                         f"{_ms(d['0.5']['detection_median'])} |")
    if cal.delays:
        lines += ["", "| threshold | fault | median detection (ms) | median isolation (ms) | max isolation (ms) | "
                  "isolated |", "|---|---|---|---|---|---|"]
        for label, thr, dd in ((f"calibrated {cal.threshold:.3g}", cal.threshold, cal.delays),
                               (f"paper {PAPER_THRESHOLD:g} (window 0.1 s)", PAPER_THRESHOLD, cal.paper_delays)):
            for rho, d in (dd or {}).items():
                kind = "complete" if rho == "1" else f"rho {rho}"
                lines.append(f"| {label} | {kind} | {_ms(d['detection_median'])} | {_ms(d['isolation_median'])} | "
                             f"{_ms(d['isolation_max'])} | {d['isolated']:.0%} |")
    if cal.holdout:
        hc = cal.holdout
        lines += ["", f"On {hc['seconds']:g} s measured at the operating point the calibrated diagnoser peaks at "
                  f"{hc['peak']:.3g} ({hc['margin']:.2f} of the threshold; flags: {hc['flags'] or 'none'})."]
    lines += ["", "Design: `design.json` (the export of `fdi design --json --step h`, with `threshold` and `window`), "
              "designed on the model linearized with the identified coefficients.", ""]
    return "\n".join(lines)


def write_calibration(cal, outdir):
    """Write ``calibration.json``, ``design.json``, ``report.md`` and ``fit.png`` into ``outdir``.

    Everything is written into a temporary folder beside ``outdir`` first and
    moved into place file by file only when all of it exists, so a failure
    leaves no half design.
    """
    outdir = Path(outdir)
    outdir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        fit = cal.fit
        if "measured" in fit:
            plot_fit(fit, cal.h, tmp / "fit.png")
        (tmp / "calibration.json").write_text(json.dumps(cal.as_dict(), indent=2, default=json_default) + "\n")
        extra = {"calibration": {k: cal.identification.values[k] for k in COEFFICIENTS}}
        (tmp / "design.json").write_text(json.dumps(design_export(cal.design, cal.h, cal.threshold, cal.window,
                                                                  extra), indent=2, default=json_default) + "\n")
        (tmp / "report.md").write_text(_report(cal) + ("" if "measured" in fit else "\n(no fit plot)\n"))
        outdir.mkdir(parents=True, exist_ok=True)
        for f in ("fit.png", "calibration.json", "report.md", "design.json"):   # the design last
            if (tmp / f).exists():
                os.replace(tmp / f, outdir / f)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return outdir


# ----------------------------------------------------------------------------- validate, calibrate, validate again

def validate_calibrated(plant_fmu=None, out_dir="out/validate", base=None, fmu_dir="fmus", always=False,
                        calibrate=None, **validate_kw):
    """Plant-swap validation with recalibration: validate the nominal diagnoser on ``plant_fmu``; if it fails
    (or ``always``), calibrate on that plant's fault-free runs, re-design, and validate again.

    The calibrated diagnoser is the design on :func:`fdi.identification.equivalent_params` of the identified
    coefficients (which reproduce them exactly, so the pythonfmu Diagnoser FMU, which takes the Table I
    parameters, designs the very same generators) with the calibrated threshold and window.

    Parameters
    ----------
    plant_fmu, out_dir, base, fmu_dir, **validate_kw
        As :func:`fdi.studies.plantswap.validate_plant`; the nominal report goes to ``out_dir/nominal``,
        the calibration to ``out_dir/calibration``, the calibrated report to ``out_dir/calibrated``.
    always : bool
        Calibrate and validate again even when the nominal diagnoser passes.
    calibrate : dict, optional
        Keywords of :func:`calibrate_fmu` (``duration``, ``far``, ``window``, ``excitation``, ...).

    Returns
    -------
    dict
        ``{"nominal": ValidationReport, "calibration": Calibration or None, "calibrated": ValidationReport or
        None, "ok": bool}``; ``ok`` is the calibrated report's verdict when there is one, else the nominal's.
        ``out_dir/report.md`` and ``out_dir/report.json`` put both side by side.
    """
    out_dir = Path(out_dir)
    base = base or Scenario(duration=4.0)
    nominal = validate_plant(plant_fmu, out_dir / "nominal", base=base, fmu_dir=fmu_dir, **validate_kw)
    out = {"nominal": nominal, "calibration": None, "calibrated": None, "ok": nominal.ok}
    if nominal.contract.get("ok", False) and (always or not nominal.ok):
        path, _, _ = _resolve_plant(plant_fmu, fmu_dir, validate_kw.get("build", "missing"))
        kw = dict(calibrate or {})
        kw.setdefault("h", base.h)
        kw.setdefault("noise_variance", base.noise_variance)
        kw.setdefault("window", base.window)
        kw.setdefault("threshold", base.threshold)
        kw.setdefault("delays", False)
        kw.setdefault("scheme", base.scheme)  # the validation campaign's diagnoser
        cal = calibrate_fmu(path, point=base.point, mapping=validate_kw.get("mapping"),
                            parameters=validate_kw.get("plant_parameters") or None, **kw)
        write_calibration(cal, out_dir / "calibration")
        tuned = base.with_(design_params=cal.params, threshold=cal.threshold, window=cal.window)
        calibrated = validate_plant(plant_fmu, out_dir / "calibrated", base=tuned, fmu_dir=fmu_dir, **validate_kw)
        out.update(calibration=cal, calibrated=calibrated, ok=calibrated.ok)
    _write_side_by_side(out, out_dir)
    return out


def _write_side_by_side(out, out_dir):
    nominal, calibrated, cal = out["nominal"], out["calibrated"], out["calibration"]
    rows = {s["name"]: [s] for s in nominal.scenarios}
    for s in (calibrated.scenarios if calibrated else []):
        rows.setdefault(s["name"], [None]).append(s)

    def cell(s):
        if s is None:
            return "-"
        margin = s.get("fault_free_margin")
        return ("PASS" if s["pass"] else "FAIL: " + (s.get("reason") or s["status"])) + \
            (f" (margin {margin:.2f})" if isinstance(margin, (int, float)) else "")

    lines = ["# Plant-swap validation: nominal and calibrated diagnoser", "",
             "plant: `" + str(nominal.plant.get("fmu", nominal.plant) if isinstance(nominal.plant, dict) else nominal.plant)
             + "`" + (f", parameters {nominal.plant['parameters']}" if isinstance(nominal.plant, dict)
                      and nominal.plant.get("parameters") else ""), "",
             f"- nominal: **{nominal.verdict}**, {nominal.passed} of {len(nominal.planned)} scenarios pass "
             "([report](nominal/report.md))"]
    if calibrated is not None:
        lines.append(f"- calibrated: **{calibrated.verdict}**, {calibrated.passed} of {len(calibrated.planned)} "
                     f"scenarios pass ([report](calibrated/report.md), [calibration](calibration/report.md)); "
                     f"threshold {cal.threshold:.3g}, window {cal.window:g} s, coefficients "
                     + ", ".join(f"{k} = {cal.identification.values[k]:.6g}" for k in COEFFICIENTS))
    else:
        lines.append("- calibrated: not run (the nominal diagnoser passes, or the plant does not fit the contract)")
    lines += ["", "| scenario | nominal | calibrated |", "|---|---|---|"]
    for name, pair in rows.items():
        lines.append(f"| {name} | {cell(pair[0])} | {cell(pair[1]) if len(pair) > 1 else '-'} |")
    tmp = out_dir / ".report.md.part"
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, out_dir / "report.md")
    summary = {"ok": out["ok"], "nominal": nominal.as_dict(),
               "calibrated": None if calibrated is None else calibrated.as_dict(),
               "calibration": None if cal is None else {k: cal.identification.values[k] for k in COEFFICIENTS}
               | {"threshold": cal.threshold, "window": cal.window}}
    tmp = out_dir / ".report.json.part"
    tmp.write_text(json.dumps(summary, indent=2, default=json_default) + "\n")
    os.replace(tmp, out_dir / "report.json")

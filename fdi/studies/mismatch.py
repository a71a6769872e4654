"""How much plant mismatch the diagnoser designed on the nominal model tolerates.

For each kind of mismatch (one at a time, the rest nominal) and each of its
sizes, the standard campaign of :func:`fdi.studies.plantswap.standard_campaign` runs on
the mismatched plant three times:

``nominal``
    the diagnoser designed on Table I at the threshold given (8e-4): its
    fault-free *margin* ``max_i peak ||rbar_i|| / threshold`` (above 1: false
    alarm; measured without the stop, so that a false flag's stop transient
    does not count) and how many scenarios pass (:func:`fdi.studies.report.verdict`);
``redesigned``
    the diagnoser designed on the swapped plant's parameters (only for the
    parameter factors; actuator lag and Coulomb friction are not in the
    design model);
``recalibrated``
    the nominal design with the threshold raised to ``1.5 x`` the fault-free
    peak on the swapped plant when that exceeds the given threshold (the
    calibration rule of :func:`fdi.evaluation.calibrate_threshold`).

Parameter factors run on the fast engine (``Scenario(plant_params=...,
design_params=...)``), actuator lag and Coulomb friction on the reference
engine with :class:`fdi.plants.HiFiPlant`.  No FMI here.
"""

import os
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from math import ceil

import numpy as np

from ..evaluation import calibrate_threshold
from ..exceptions import ScenarioError
from ..model import RobotParams
from ..plants import HiFi, HiFiPlant
from ..simulation import simulate
from .campaign import stop_pool, worker_init
from .plotting import pyplot
from .report import verdict

__all__ = ["AXES", "DEFAULT_VALUES", "MismatchRow", "hifi_for", "run_on_plant", "mismatch_point", "mismatch_study",
           "mismatch_table", "mismatch_limits", "limits_table", "plot_mismatch"]

#: The mismatch kinds with their unit and whether re-designing on the plant's parameters applies.
AXES = {"M_factor": ("mass factor", "-", True), "IQ_factor": ("body inertia factor", "-", True),
        "Io_factor": ("wheel inertia factor", "-", True), "beta_factor": ("viscous friction factor", "-", True),
        "actuator_lag": ("actuator time constant", "s", False), "coulomb": ("Coulomb torque", "N.m", False)}

#: The sizes swept by default.
DEFAULT_VALUES = {"M_factor": (0.5, 0.67, 0.8, 1.2, 1.5, 2.0), "IQ_factor": (0.5, 0.8, 1.2, 1.5, 2.0),
                  "Io_factor": (0.5, 2.0), "beta_factor": (0.8, 0.9, 0.95, 1.05, 1.1, 1.2, 1.5),
                  "actuator_lag": (0.002, 0.005, 0.01, 0.015, 0.02),
                  "coulomb": (0.001, 0.002, 0.004, 0.008, 0.016)}


def hifi_for(axis, value, h=1e-3):
    """The :class:`fdi.plants.HiFi` with one mismatch ``axis = value`` (RK4 sub-steps so that ``h / T <= 0.5``)."""
    if axis not in AXES:
        raise ScenarioError(f"mismatch axis must be one of {', '.join(AXES)}; got {axis!r}")
    kw = {axis: value}
    if axis == "actuator_lag" and value > 0:
        kw["substeps"] = max(1, ceil(2.0 * h / value - 1e-9))
    return HiFi(**kw)


def run_on_plant(scenario, hifi, design_params=None):
    """Run one scenario on the hi-fi plant ``hifi``; the diagnoser designed on ``design_params`` (Table I).

    Only parameter factors: the fast engine.  Lag or Coulomb friction: the
    reference engine with :class:`fdi.plants.HiFiPlant`.  Returns the
    :class:`fdi.simulation.SimulationResult`.
    """
    design_params = design_params or RobotParams()
    plant_params = hifi.robot_params()
    sc = scenario.with_(plant_params=plant_params, design_params=design_params)
    if hifi.actuator_lag == 0 and hifi.coulomb == 0:
        return simulate(sc)
    return simulate(sc, engine="reference", plant=HiFiPlant(hifi=hifi))


def _campaign_results(scenarios, hifi, design_params, threshold=None):
    out = []
    for name, sc in scenarios:
        if threshold is not None:
            sc = sc.with_(threshold=threshold)
        out.append((name, run_on_plant(sc, hifi, design_params)))
    return out


@dataclass
class MismatchRow:
    """The outcome at one mismatch size (see the module docstring for the three variants)."""

    axis: str
    value: float
    threshold: float
    margin: float
    passed: int
    total: int
    failures: list = field(default_factory=list)
    max_isolation_delay: float = None
    redesigned_margin: float = None
    redesigned_passed: int = None
    redesigned_failures: list = field(default_factory=list)
    recalibrated_threshold: float = None
    recalibrated_passed: int = None
    recalibrated_failures: list = field(default_factory=list)

    def as_dict(self):
        return dict(self.__dict__)


def _score(results, threshold):
    verdicts = [(name, verdict(r.summary)) for name, r in results]
    fails = [[name, why] for name, (ok, why) in verdicts if not ok]
    delays = [r.summary["isolation_delay"] for _, r in results if r.summary["isolation_delay"] is not None]
    return len(results) - len(fails), fails, (max(delays) if delays else None)


def _fault_free_peak(scenarios, hifi, design_params):
    """Fault-free ``||rbar_i||`` traces without the stop (a false flag would stop the robot, and the
    transient after the stop is not the mismatch's), stacked over the fault-free scenarios."""
    runs = _campaign_results([(n, sc.with_(stop=False)) for n, sc in scenarios if not sc.faults], hifi,
                             design_params)
    return np.vstack([r.rnorm for _, r in runs])


def mismatch_point(axis, value, scenarios):
    """Run the three variants at one mismatch size; returns a :class:`MismatchRow`.

    The margin is the peak of the fault-free ``||rbar_i||`` without the stop, over the threshold;
    pass/fail is the campaign's, with the stop.

    Parameters
    ----------
    axis : str
        One of :data:`AXES`.
    value : float
        Its size (a factor, a time constant [s] or a Coulomb torque [N.m]).
    scenarios : list of (name, Scenario)
        The campaign (at least one fault-free scenario), all at one threshold.
    """
    if not any(not sc.faults for _, sc in scenarios):
        raise ScenarioError("the mismatch campaign needs a fault-free scenario to measure the margin")
    threshold = scenarios[0][1].threshold
    hifi = hifi_for(axis, value, scenarios[0][1].h)
    nominal = RobotParams()
    ff = _fault_free_peak(scenarios, hifi, nominal)
    passed, fails, delay = _score(_campaign_results(scenarios, hifi, nominal), threshold)
    row = MismatchRow(axis, float(value), threshold, float(ff.max()) / threshold, passed, len(scenarios), fails,
                      delay)
    if AXES[axis][2]:
        row.redesigned_margin = float(_fault_free_peak(scenarios, hifi, hifi.robot_params()).max()) / threshold
        row.redesigned_passed, row.redesigned_failures = _score(
            _campaign_results(scenarios, hifi, hifi.robot_params()), threshold)[:2]
    recal = max(threshold, calibrate_threshold(ff, margin=1.5)["threshold_peak"])
    row.recalibrated_threshold = recal
    if recal == threshold:
        row.recalibrated_passed, row.recalibrated_failures = passed, fails
    else:
        row.recalibrated_passed, row.recalibrated_failures = _score(
            _campaign_results(scenarios, hifi, nominal, threshold=recal), recal)[:2]
    return row


def _point_job(args):
    return mismatch_point(*args)


def mismatch_study(scenarios, values=None, workers=1):
    """:func:`mismatch_point` over every axis and size in ``values`` (default :data:`DEFAULT_VALUES`).

    Parameters
    ----------
    scenarios : list of (name, Scenario)
    values : dict, optional
        ``{axis: sizes}``.
    workers : int
        Processes to run the points on (1: in this process).

    Returns
    -------
    list of MismatchRow
        In the order of ``values``; a nominal row (every axis at its nominal
        value) first.
    """
    values = DEFAULT_VALUES if values is None else values
    for axis in values:
        if axis not in AXES:
            raise ScenarioError(f"mismatch axis must be one of {', '.join(AXES)}; got {axis!r}")
    jobs = [("M_factor", 1.0, scenarios)] + [(a, v, scenarios) for a, vs in values.items() for v in vs]
    if workers > 1:  # the workers die with this process; a Ctrl-C stops them at once (fdi.studies.campaign)
        pool = ProcessPoolExecutor(workers, initializer=worker_init, initargs=(os.getpid(),))
        try:
            rows = list(pool.map(_point_job, jobs))
        except BaseException:
            stop_pool(pool)
            raise
        pool.shutdown(wait=True)
        return rows
    return [_point_job(j) for j in jobs]


def _fmt_pass(passed, total, fails):
    if passed is None:
        return "n/a"
    s = f"{passed}/{total}"
    if fails:
        s += " (" + "; ".join(f"{n}: {w}" for n, w in fails[:2]) + ("; ..." if len(fails) > 2 else "") + ")"
    return re.sub(r"(\d+\.\d{3})\d+", r"\1", s)


def mismatch_table(rows):
    """A markdown table of :func:`mismatch_study` rows."""
    head = ["mismatch", "size", "margin (nominal design)", "pass (nominal design)", "max isolation delay (ms)",
            "margin (re-designed)", "pass (re-designed)", "recalibrated threshold", "pass (recalibrated)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for i, r in enumerate(rows):
        name = "none (nominal plant)" if i == 0 and r.axis == "M_factor" and r.value == 1.0 else AXES[r.axis][0]
        unit = AXES[r.axis][1]
        size = "-" if name.startswith("none") else f"{r.value:g}" + ("" if unit == "-" else f" {unit}")
        lines.append("| " + " | ".join([
            name, size, f"{r.margin:.2f}", _fmt_pass(r.passed, r.total, r.failures),
            "-" if r.max_isolation_delay is None else f"{1e3 * r.max_isolation_delay:.0f}",
            "n/a" if r.redesigned_margin is None else f"{r.redesigned_margin:.2f}",
            _fmt_pass(r.redesigned_passed, r.total, r.redesigned_failures),
            f"{r.recalibrated_threshold:.2e}", _fmt_pass(r.recalibrated_passed, r.total, r.recalibrated_failures)])
            + " |")
    return "\n".join(lines)


def mismatch_limits(rows):
    """Where the nominal design starts to fail, per axis and direction, from :func:`mismatch_study` rows.

    Walking away from the nominal value (factor 1, lag 0, Coulomb 0; its row is ``rows[0]``) in each
    direction: ``false_alarm`` is the size at which the margin crosses 1 (linear interpolation
    between the two measured sizes around the crossing; None if it stays below 1 over the sweep)
    and ``first_failure`` the first measured size at which a scenario fails (None if none does).

    Returns
    -------
    dict
        ``{axis: {"below": {...}, "above": {...}}}`` (``below`` only for the factors).
    """
    out = {}
    nominal = rows[0]
    for axis in dict.fromkeys(r.axis for r in rows[1:]):
        ref = 1.0 if AXES[axis][2] else 0.0
        pts = sorted([(r.value, r) for r in rows[1:] if r.axis == axis], key=lambda p: p[0])
        res = {}
        for side, sel in (("below", lambda v: v < ref), ("above", lambda v: v > ref)):
            side_pts = [(v, r) for v, r in pts if sel(v)]
            if not side_pts:
                continue
            side_pts.sort(key=lambda p: abs(p[0] - ref))
            prev_v, prev_m = ref, nominal.margin
            crossing = first_fail = None
            for v, r in side_pts:
                if crossing is None and r.margin > 1.0 >= prev_m:
                    crossing = prev_v + (1.0 - prev_m) * (v - prev_v) / (r.margin - prev_m)
                if first_fail is None and r.passed < r.total:
                    first_fail = v
                prev_v, prev_m = v, r.margin
            res[side] = {"false_alarm": crossing, "first_failure": first_fail}
        out[axis] = res
    return out


def limits_table(limits):
    """A markdown table of :func:`mismatch_limits`."""
    def fmt(v, unit):
        return "none in the sweep" if v is None else f"{v:.3g}" + ("" if unit == "-" else f" {unit}")
    lines = ["| mismatch | direction | margin reaches 1 at | first failing size |", "|---|---|---|---|"]
    for axis, sides in limits.items():
        name, unit, _ = AXES[axis]
        for side, d in sides.items():
            lines.append(f"| {name} | {side} nominal | {fmt(d['false_alarm'], unit)} | "
                         f"{fmt(d['first_failure'], unit)} |")
    return "\n".join(lines)


def plot_mismatch(rows, path=None):
    """Margin (nominal and re-designed) and pass rate against the mismatch size, one panel per axis."""
    plt = pyplot()
    axes_names = list(dict.fromkeys(r.axis for r in rows[1:])) or ["M_factor"]
    ncol = min(3, len(axes_names))
    nrow = (len(axes_names) + ncol - 1) // ncol
    fig, axs = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    for k, (ax, name) in enumerate(zip(axs.ravel(), axes_names)):
        factor = AXES[name][2]
        rs = sorted([r for r in rows[1:] if r.axis == name] + ([rows[0]] if factor else []), key=lambda r: r.value)
        x = [r.value for r in rs]
        ax.plot(x, [r.margin for r in rs], "o-", label="margin, nominal design")
        if factor:
            ax.plot(x, [r.redesigned_margin for r in rs], "s--", label="margin, re-designed")
        ax.axhline(1.0, color="C3", ls=":", lw=1, label="threshold")
        ax2 = ax.twinx()
        ax2.plot(x, [r.passed / r.total for r in rs], "^-", color="0.5", ms=4, lw=0.8, label="pass rate")
        ax2.set_ylim(0, 1.05)
        if k % ncol == ncol - 1:
            ax2.set_ylabel("pass rate (nominal design)", color="0.4")
        ax.set_xlabel(f"{AXES[name][0]}" + ("" if AXES[name][1] == "-" else f" [{AXES[name][1]}]"))
        if k % ncol == 0:
            ax.set_ylabel("peak fault-free ||r|| / threshold")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    for ax in axs.ravel()[len(axes_names):]:
        ax.axis("off")
    axs[0][0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig

"""Detection statistics of a campaign's rows: rates, delays, false alarms, the threshold trade-off, plots.

Definitions (every rate is over the runs that finished without an error):

* Outcome of a run with faults, one of four: ``false_alarm`` (a flag latched
  before the fault), ``missed`` (no flag latched after it), ``isolated`` (every
  faulty flag latched after the fault and no healthy flag within
  ``wrong_flag_horizon`` seconds of it) and ``wrong`` (detected, but not
  isolated so).  The isolation rate is ``isolated / runs``.
* Delays: detection delay (first flag after the fault) over detected runs,
  isolation delay (until every faulty flag latched) over isolated runs; median,
  95th percentile (linear interpolation between order statistics) and max.
* False-alarm rate per hour of fault-free operation: ``k / T`` with ``k`` the
  runs with a false alarm and ``T`` the fault-free time at risk, summed over
  every run (fault-free runs and the part of faulty runs before the fault), each
  run contributing up to its first false alarm (flags latch, so a run shows at
  most one).  Confidence bounds are the exact Poisson (Garwood) ones:
  ``[chi2(a/2; 2k) / 2T, chi2(1 - a/2; 2k + 2) / 2T]`` two-sided at 95 %, and
  the one-sided 95 % upper bound ``chi2(0.95; 2k + 2) / 2T`` (``3.0 / T`` for
  ``k = 0``).
* Threshold trade-off: the kernel records, per generator, the first sample at
  which ``||rbar_i||`` exceeded each threshold of a grid, so latches, false
  alarms and delays follow for every threshold from one set of runs.  That is
  exact for runs that were not stopped (``stop = false``, or no flag): their
  trajectory does not depend on the threshold.  A stopped run's trajectory is
  the one of its own threshold; for another threshold it is exact when that
  threshold's first crossing is the same sample as the run's first latch (same
  stop), and an approximation otherwise.  Every trade-off point reports the
  fraction of runs it is exact for; run trade-off campaigns with
  ``stop = false``.  Runs of the GLR rule (``evaluation = "glr"``) record the
  grid scaled by ``glr_threshold / threshold``, on their own statistic.
* Sensor faults (runs with ``sensor_faults``, :mod:`fdi.sensors`) are tallied
  apart, by class (``"VX:bias"``; with wheel faults too, ``"1+VX:bias"``): what
  the diagnoser said after the onset, ``wheel`` (a wheel flag latched: a sensor
  fault blamed on a wheel) or ``none``, a flag before the onset counting as a
  false alarm; the delay from the onset to the first wheel flag.  Their time
  before the onset is fault-free time at risk; they are left out of the fault
  sets, the severity table, the trade-off and the isolation map.
"""

import json
import math
from pathlib import Path

import numpy as np

from ..evaluation import fault_step
from .plotting import pyplot
from .report import atomic_write, write_json, write_text

__all__ = [
    "DIAGNOSER_SETTINGS",
    "rule_grid",
    "distribution",
    "fault_set_label",
    "poisson_rate",
    "sensor_label",
    "confusion",
    "true_class",
    "verdict_class",
    "summarize_rows",
    "tradeoff",
    "write_summary",
]

#: The definitions above, written into every summary.
DEFINITIONS = __doc__.split("Definitions", 1)[1].strip() if __doc__ else ""
#: Settings that make a diagnoser configuration; statistics are grouped by those that vary.  ``scheme`` is
#: the one the run used (its row's ``scheme``: the default depends on whether the robot moves).
DIAGNOSER_SETTINGS = ("window", "threshold", "poles", "stop", "stop_delay", "scheme", "sensor_isolation")
#: Settings of the detection rule, in a group's settings only for the GLR (rows of the moving average keep theirs).
RULE_SETTINGS = ("evaluation", "glr_window", "glr_threshold")
#: Settings the isolation-rate map may run over, in order of preference.
MAP_CANDIDATES = ("severity", "fault_time", "phi", "vx", "vy", "noise_variance", "plant_scale")
NEVER = np.iinfo(np.int64).max


def poisson_rate(events, hours, confidence=0.95):
    """Rate of a Poisson process from ``events`` in ``hours``, with exact (Garwood) bounds.

    Returns
    -------
    dict
        ``events``, ``hours``, ``rate_per_hour`` (None if ``hours`` is 0),
        ``ci`` (two-sided Garwood interval at ``confidence``), ``upper``
        (one-sided upper bound at ``confidence``) and ``confidence``.

    Examples
    --------
    >>> round(poisson_rate(0, 1.0)["upper"], 4)  # the "rule of three": -ln(0.05)
    2.9957
    """
    k = int(events)
    a = 1.0 - confidence
    out = {"events": k, "hours": float(hours), "confidence": confidence, "method": "exact Poisson (Garwood)"}
    if hours <= 0:
        return dict(out, rate_per_hour=None, ci=[None, None], upper=None)
    from scipy.stats import chi2  # lazy: scipy.stats costs ~1 s to import, and most commands count no alarms

    lo = 0.0 if k == 0 else chi2.ppf(a / 2, 2 * k) / 2
    hi = chi2.ppf(1 - a / 2, 2 * k + 2) / 2
    up = chi2.ppf(confidence, 2 * k + 2) / 2
    return dict(out, rate_per_hour=k / hours, ci=[lo / hours, hi / hours], upper=up / hours)


def distribution(values):
    """``n``, ``median``, ``p95``, ``max`` and ``mean`` of a list of numbers (None when empty)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"n": 0, "median": None, "p95": None, "max": None, "mean": None}
    return {"n": int(v.size), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "mean": float(v.mean())}


def fault_set_label(faulty):
    """``[]`` -> ``"none"``, ``[1, 3]`` -> ``"1+3"``."""
    return "+".join(map(str, faulty)) or "none"


def _outcome(row, horizon):
    if row["false_alarms"]:
        return "false_alarm"
    if not row["faulty"]:
        return "ok"
    if row["detection_delay"] is None:
        return "missed"
    t_f = row["fault_time"]
    wrong = any(t - t_f <= horizon for t in row["wrong_flags"].values())
    return "isolated" if row["isolated"] and not wrong else "wrong"


def sensor_label(row):
    """A row's sensor-fault class: ``""`` (none), ``"VX:bias"``, ``"phi:stuck,VX:bias"``."""
    return ",".join(row["params"].get("sensor_faults") or ())


def _onset(row):
    """The first fault of a row: the wheel fault or the sensor fault, whichever comes first (None: fault-free)."""
    times = [row["fault_time"]] if row["fault_time"] is not None else []
    if sensor_label(row):
        times.append(row["params"]["sensor_fault_time"])
    return min(times) if times else None


def _fault_free_exposure(row):
    """Seconds of fault-free operation at risk in a run, and whether it ended in a false alarm."""
    onset = _onset(row)
    end = onset if onset is not None else row["params"]["duration"]
    fa = [t for t in (row["latch_times"][str(i)] for i in (1, 2, 3)) if t is not None and t < end]
    return (min(fa), True) if fa else (end, False)


def verdict_class(row):
    """What the diagnoser said of a run, after its first fault: ``"wheel"`` (a wheel declared), ``"sensor"`` (a
    sensor declared, structured bank only), ``"unexplained"`` (a residual latched that no verdict accounts for),
    ``"none"``; ``"false_alarm"`` when something latched before the first fault."""
    onset = _onset(row)
    onset = row["params"]["duration"] if onset is None else onset
    wheels = [t for t in row["latch_times"].values() if t is not None]
    sensors = list((row.get("sensor_faults") or {}).values())
    if any(t < onset for t in wheels + sensors) or (row.get("unexplained") is not None and row["unexplained"] < onset):
        return "false_alarm"
    if wheels:
        return "wheel"
    if sensors:
        return "sensor"
    return "unexplained" if row.get("unexplained") is not None else "none"


def true_class(row):
    """The fault class of a run: ``"none"``, ``"wheel"`` (single), ``"wheels"`` (concurrent), ``"sensor:<kind>"``."""
    if sensor_label(row):
        kinds = sorted({s.split(":")[1] for s in row["params"]["sensor_faults"]})
        return "sensor:" + "+".join(kinds) + ("+wheel" if row["faulty"] else "")
    return "none" if not row["faulty"] else ("wheel" if len(row["faulty"]) == 1 else "wheels")


VERDICTS = ("none", "wheel", "sensor", "unexplained", "false_alarm")


def confusion(rows):
    """``{fault class: {verdict: runs}}`` (:func:`true_class`, :func:`verdict_class`)."""
    out = {}
    for r in rows:
        out.setdefault(true_class(r), dict.fromkeys(VERDICTS, 0))[verdict_class(r)] += 1
    return dict(sorted(out.items()))


def _sensor_stats(rows):
    """What the diagnoser said on runs of one sensor-fault class (module docstring)."""
    out = {"runs": len(rows), **dict.fromkeys(VERDICTS, 0), "right_channel": 0}
    wheel_delays, sensor_delays = [], []
    for r in rows:
        v = verdict_class(r)
        out[v] += 1
        onset = _onset(r)
        if v == "wheel":
            wheel_delays.append(min(t for t in r["latch_times"].values() if t is not None) - onset)
        if v == "sensor":
            sensor_delays.append(min(r["sensor_faults"].values()) - onset)
            truth = {s.split(":")[0] for s in r["params"]["sensor_faults"]}
            out["right_channel"] += set(r["sensor_faults"]) <= truth
    out["false_alarm_before_onset"] = out.pop("false_alarm")
    out["wheel_flag_delay"] = distribution(wheel_delays)
    out["sensor_delay"] = distribution(sensor_delays)
    return out


def _fault_set_stats(rows, horizon):
    outcomes = [_outcome(r, horizon) for r in rows]
    n = len(rows)
    if not rows[0]["faulty"]:
        k = sum(o == "false_alarm" for o in outcomes)
        return {"runs": n, "false_alarm_runs": k, "false_alarm_fraction": k / n}
    count = {o: sum(x == o for x in outcomes) for o in ("isolated", "missed", "wrong", "false_alarm")}
    return {"runs": n, "isolated": count["isolated"], "isolation_rate": count["isolated"] / n,
            "missed_detections": count["missed"], "wrong_isolations": count["wrong"],
            "false_alarms_before_fault": count["false_alarm"],
            "detection_delay": distribution(r["detection_delay"] for r, o in zip(rows, outcomes)
                                            if o in ("isolated", "wrong")),
            "isolation_delay": distribution(r["isolation_delay"] for r, o in zip(rows, outcomes) if o == "isolated")}


def tradeoff(rows, thresholds, horizon=1.0):
    """False-alarm rate, delays and isolation rate for every threshold of the grid, from recorded crossings.

    Parameters
    ----------
    rows : list of dict
        Rows without error, each with ``cross`` (3 x G first crossings, -1 never).
    thresholds : sequence of float
        The grid (G values) the crossings were recorded for.
    horizon : float
        Wrong-flag horizon [s].

    Returns
    -------
    list of dict, one per threshold
        ``threshold``, ``false_alarm`` (:func:`poisson_rate`), ``false_alarm_runs``,
        ``detection_delay`` and ``isolation_delay`` (:func:`distribution`),
        ``isolation_rate`` and ``missed_rate`` over the runs with faults (None
        without any) and ``exact_fraction`` (see the module docstring).
    """
    if not rows:
        return []
    G = len(thresholds)
    cross = np.array([r["cross"] for r in rows], dtype=np.int64).reshape(len(rows), 3, G)
    C = np.where(cross < 0, NEVER, cross)
    h = np.array([r["params"]["h"] for r in rows])
    N = np.array([round(r["params"]["duration"] / r["params"]["h"]) for r in rows])
    kf = np.array([N[j] if r["fault_time"] is None else fault_step(r["fault_time"], h[j])
                   for j, r in enumerate(rows)])[:, None]
    faulty = np.array([[i + 1 in r["faulty"] for i in range(3)] for r in rows])
    stopped = np.array([r["stop_time"] is not None for r in rows])
    first_latch = np.array([min((round(t / r["params"]["h"]) for t in r["latch_times"].values() if t is not None),
                                default=NEVER) for r in rows])
    first = C.min(axis=1)                                   # (R, G) first crossing of any generator
    fa = first < kf
    hours = (np.minimum(first, kf) * h[:, None]).sum(axis=0) / 3600.0
    has_fault = faulty.any(axis=1)[:, None]
    detected = has_fault & ~fa & (first < NEVER)
    Cf = np.where(faulty[:, :, None], C, -1).max(axis=1)    # last faulty crossing (NEVER if one never crossed)
    all_faulty = has_fault & ~fa & (Cf < NEVER)
    healthy = np.where(faulty[:, :, None], NEVER, C)
    wrong = ((healthy >= kf[:, :, None]) & (healthy < NEVER)
             & ((healthy - kf[:, :, None]) * h[:, None, None] <= horizon + 1e-12)).any(axis=1)
    isolated = all_faulty & ~wrong
    exact = (~stopped[:, None]) | (first == first_latch[:, None])
    nf = int(has_fault.sum())
    out = []
    for g, thr in enumerate(thresholds):
        d = detected[:, g]
        iso = isolated[:, g]
        out.append({
            "threshold": float(thr),
            "false_alarm": poisson_rate(int(fa[:, g].sum()), float(hours[g])),
            "false_alarm_runs": int(fa[:, g].sum()),
            "detection_delay": distribution(((first[d, g] - kf[d, 0]) * h[d]).tolist()),
            "isolation_delay": distribution(((Cf[iso, g] - kf[iso, 0]) * h[iso]).tolist()),
            "isolation_rate": iso.sum() / nf if nf else None,
            "missed_rate": (has_fault[:, 0] & ~fa[:, g] & ~d).sum() / nf if nf else None,
            "exact_fraction": float(exact[:, g].mean()),
        })
    return out


def _settings(row):
    """The diagnoser configuration of a row (``scheme`` as run; rows written before it existed: ``fixed``)."""
    s = {k: row["params"].get(k) for k in DIAGNOSER_SETTINGS if k not in ("scheme", "sensor_isolation")}
    s["sensor_isolation"] = bool(row["params"].get("sensor_isolation", False))
    s["scheme"] = row.get("scheme", "fixed")
    if row["params"].get("evaluation", "ma") != "ma":
        s.update({k: row["params"][k] for k in RULE_SETTINGS})
    return s


def _label(settings, varying):
    parts = [f"{k}={settings.get(k, 'ma' if k == 'evaluation' else None)}" for k in DIAGNOSER_SETTINGS + RULE_SETTINGS
             if k in varying]
    return ", ".join(parts) or "all runs"


def rule_grid(thresholds, settings):
    """The trade-off grid on the statistic of a run's rule: ``thresholds`` (on the moving average's norm) as they
    are, or for the GLR scaled by ``glr_threshold / threshold``, so that the run's own threshold stays on it."""
    if settings.get("evaluation", "ma") != "glr":
        return list(thresholds)
    return [float(t) / settings["threshold"] * settings["glr_threshold"] for t in thresholds]


def _own_threshold(settings):
    """The threshold a group's runs latched at, on the statistic of their rule."""
    return settings["glr_threshold"] if settings.get("evaluation", "ma") == "glr" else settings["threshold"]


def _severity_stats(rows, horizon):
    """Faulty runs by severity and by single / concurrent faults: the statistics of :func:`_fault_set_stats`."""
    faulty = [r for r in rows if r["faulty"]]
    out = []
    for sev in sorted({r["params"]["severity"] for r in faulty}):
        for kind, pick in (("single", lambda r: len(r["faulty"]) == 1), ("concurrent", lambda r: len(r["faulty"]) > 1),
                           ("all", lambda r: True)):
            sub = [r for r in faulty if r["params"]["severity"] == sev and pick(r)]
            if sub:
                out.append(dict(severity=sev, faults=kind, **_fault_set_stats(sub, horizon)))
    return out


def _fault_class(row):
    """``single`` or ``concurrent``, ``complete`` or ``partial``: the class of a faulty run."""
    return (("single " if len(row["faulty"]) == 1 else "concurrent ")
            + ("complete" if row["params"]["severity"] >= 1.0 else "partial"))


def _carrying_on(rows):
    """Faulty runs on a path, by ``on_fault`` and fault class (single / concurrent, complete / partial): paths
    completed, the final and the largest position error after the fault, what the supervisor did, and the error of
    the size it used (``|rho - severity|``, accommodating modes)."""
    out = {}
    for r in rows:
        if not r["faulty"] or r.get("tracking") is None:
            continue
        out.setdefault((r["params"].get("on_fault", "stop"), _fault_class(r)), []).append(r)
    table = {}
    for (mode, cls), sub in sorted(out.items()):
        actions = {}
        rho_err = []
        for r in sub:
            a = r.get("accommodation") or {}
            if mode == "stop":
                act = "stop" if r.get("stopped") else "none"
            else:
                act = a.get("action") or "none"   # none: no flag, no switch
            actions[act] = actions.get(act, 0) + 1
            rho_err += [abs(v - r["params"]["severity"]) for v in (a.get("rho") or {}).values()]
        table[f"{mode} / {cls}"] = {
            "on_fault": mode, "fault_class": cls, "runs": len(sub),
            "completed": sum(bool(r["tracking"]["completed"]) for r in sub), "actions": actions,
            "final_error": distribution(r["tracking"]["final_error"] for r in sub),
            "max_error_after_fault": distribution(r["tracking"]["max_error_after_fault"] for r in sub),
            "size_error": distribution(rho_err)}
    return table


def _sizing(rows):
    """Runs with ``size_faults``, by fault class: each flagged faulty wheel's size estimate (``severity``) against
    the injected one: the error, how often the interval covers it, and how many said too little torque."""
    out = {}
    for r in rows:
        sev = r.get("severity")
        if not r["faulty"] or not r["params"].get("size_faults") or sev is None:
            continue
        rho = r["params"]["severity"]
        d = out.setdefault(_fault_class(r), {"wheels": 0, "covered": 0, "not_excited": 0, "errors": []})
        for w in map(str, r["faulty"]):
            e = sev.get(w)
            if e is None:
                continue
            d["wheels"] += 1
            d["covered"] += bool(e["low"] <= rho <= e["high"])
            d["not_excited"] += not e["excited"]
            d["errors"].append(abs(e["estimate"] - rho))
    return {k: {"wheels": v["wheels"], "covered": v["covered"], "not_excited": v["not_excited"],
                "error": distribution(v["errors"])} for k, v in sorted(out.items())}


def _map_axes(campaign, rows):
    if campaign.map_axes:
        return list(campaign.map_axes)
    faulty = [r for r in rows if r["faulty"]]
    return [k for k in MAP_CANDIDATES if len({json.dumps(r["params"][k]) for r in faulty}) > 1][:2]


MAP_BINS = 8


def _map_keys(faulty, axis):
    """A cell key per run along ``axis``: the value, or for more than MAP_BINS numbers (random draws) its bin."""
    vals = [r["params"][axis] for r in faulty]
    if isinstance(vals[0], dict) and len({json.dumps(v, sort_keys=True) for v in vals}) > MAP_BINS:
        names = sorted({k for v in vals for k in v})
        if len(names) == 1:  # one scaled parameter: its factor is the number
            vals = [v.get(names[0], 1.0) for v in vals]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
    if not numeric or len(set(vals)) <= MAP_BINS:
        return [json.dumps(v, sort_keys=True) for v in vals]
    edges = np.linspace(min(vals), max(vals), MAP_BINS + 1)
    idx = np.clip(np.searchsorted(edges, vals, side="right") - 1, 0, MAP_BINS - 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return [json.dumps(float(f"{centres[i]:.4g}")) for i in idx]


def _isolation_map(rows, axes, horizon):
    faulty = [r for r in rows if r["faulty"]]
    if not axes or not faulty:
        return None
    keys = {a: dict(zip((id(r) for r in faulty), _map_keys(faulty, a))) for a in axes}
    key = lambda r, a: keys[a][id(r)]
    def order(s):  # numbers by value, then anything else (tables, lists) by its text
        v = json.loads(s)
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        return (not number, v if number else 0, s)
    values = [sorted({key(r, a) for r in faulty}, key=order) for a in axes]
    shape = [len(v) for v in values]
    runs = np.zeros(shape, dtype=int)
    iso = np.zeros(shape, dtype=int)
    for r in faulty:
        idx = tuple(v.index(key(r, a)) for v, a in zip(values, axes))
        runs[idx] += 1
        iso[idx] += _outcome(r, horizon) == "isolated"
    rate = np.where(runs > 0, iso / np.maximum(runs, 1), np.nan)
    return {"axes": axes, "values": [[json.loads(s) for s in v] for v in values], "runs": runs.tolist(),
            "isolated": iso.tolist(), "rate": [[None if math.isnan(x) else float(x) for x in row]
                                               for row in np.atleast_2d(rate)]}


def summarize_rows(campaign, rows):
    """The campaign summary (a JSON-ready dict) from its rows; see the module docstring for the definitions."""
    ok = [r for r in rows if r["status"] == "ok"]
    errors = [r for r in rows if r["status"] != "ok"]
    groups = {}
    for r in ok:
        s = _settings(r)
        groups.setdefault(json.dumps(s, sort_keys=True), (s, []))[1].append(r)
    varying = list(campaign.varying)
    if len({g[0]["scheme"] for g in groups.values()}) > 1 and "scheme" not in varying:
        varying.append("scheme")
    out_groups = []
    for s, every in groups.values():
        grows = [r for r in every if not sensor_label(r)]
        by_sensor = {}
        for r in every:
            if sensor_label(r):
                by_sensor.setdefault("+".join(filter(None, (fault_set_label(r["faulty"]) if r["faulty"] else "",
                                                            sensor_label(r)))), []).append(r)
        sets = {}
        for r in grows:
            sets.setdefault(fault_set_label(r["faulty"]), []).append(r)
        order = sorted(sets, key=lambda k: (k != "none", len(k), k))
        exposure = [_fault_free_exposure(r) for r in every]
        axes = _map_axes(campaign, grows)
        out_groups.append({
            "label": _label(s, varying), "settings": s, "runs": len(every),
            "fault_sets": {k: _fault_set_stats(sets[k], campaign.wrong_flag_horizon) for k in order},
            "sensor_faults": {k: _sensor_stats(v) for k, v in sorted(by_sensor.items())},
            "confusion": confusion(every),
            "by_severity": _severity_stats(grows, campaign.wrong_flag_horizon),
            "carrying_on": _carrying_on(grows),
            "sizing": _sizing(grows),
            "false_alarm": poisson_rate(sum(e[1] for e in exposure), sum(e[0] for e in exposure) / 3600.0),
            "tradeoff": tradeoff(grows, rule_grid(campaign.thresholds, s), campaign.wrong_flag_horizon),
            "isolation_map": _isolation_map(grows, axes, campaign.wrong_flag_horizon),
        })
    return {"name": campaign.name, "engine": campaign.engine, "runs": len(rows), "ok": len(ok),
            "errors": len(errors), "error_examples": [{"id": r["id"], "index": r["index"], "error": r["error"]}
                                                      for r in errors[:10]],
            "varying": campaign.varying, "wrong_flag_horizon": campaign.wrong_flag_horizon,
            "thresholds": campaign.thresholds, "groups": out_groups,
            "definitions": DEFINITIONS}


# ---------------------------------------------------------------------------------------------------------------
# plots and the markdown report


def _ms(v):
    return "-" if v is None else f"{1e3 * v:.1f}"


def _mpm(d):
    """``median / p95 / max`` of a :func:`distribution`, in ms."""
    return f"{_ms(d['median'])} / {_ms(d['p95'])} / {_ms(d['max'])}"


def _rate(v):
    return "-" if v is None else f"{v:.3g}"


def _save(plt, fig, path):
    fig.tight_layout()
    try:
        with atomic_write(path, "wb") as fh:   # a kill leaves the old plot or the new one, not half a file
            fig.savefig(fh, format=Path(path).suffix.lstrip(".") or "png", dpi=110)
    finally:
        plt.close(fig)


def plot_delays(delays, label, path):
    """Histogram of the isolation delays of each fault set (``delays``: fault set -> list of seconds)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    every = [1e3 * x for d in delays.values() for x in d]
    bins = np.histogram_bin_edges(every, bins=min(50, max(5, len(every) // 5)))  # one set of bins for all
    for name, d in delays.items():
        ax.hist([1e3 * x for x in d], bins=bins, histtype="step", lw=1.2, label=f"fault {name}")
    ax.set_xlabel("isolation delay [ms]")
    ax.set_ylabel("runs")
    ax.set_title(f"isolation delay ({label})", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(plt, fig, path)


def plot_tradeoff(group, path):
    """False-alarm rate and delays against the threshold, and the rate-against-delay curve."""
    plt = pyplot()
    t = group["tradeoff"]
    thr = np.array([p["threshold"] for p in t])
    rate = np.array([p["false_alarm"]["rate_per_hour"] or 0.0 for p in t])
    hi = np.array([p["false_alarm"]["ci"][1] or np.nan for p in t])
    lo = np.array([p["false_alarm"]["ci"][0] or 0.0 for p in t])
    med = np.array([np.nan if p["detection_delay"]["median"] is None else 1e3 * p["detection_delay"]["median"]
                    for p in t])
    p95 = np.array([np.nan if p["detection_delay"]["p95"] is None else 1e3 * p["detection_delay"]["p95"] for p in t])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    pos = rate > 0
    ax.fill_between(thr, np.where(pos, lo, np.nan), np.where(pos, hi, np.nan), color="C0", alpha=0.2,
                    label="95 % Garwood interval")
    ax.plot(thr[pos], rate[pos], "o-", ms=3, color="C0", label="false alarms / h")
    upper = np.array([p["false_alarm"]["upper"] or np.nan for p in t])
    ax.plot(thr[~pos], upper[~pos], "v", ms=4, color="C0", label="95 % upper bound (no alarm)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("threshold")
    ax.set_ylabel("false alarms per hour")
    ax = axes[1]
    ax.plot(thr, med, "o-", ms=3, label="median")
    ax.plot(thr, p95, "s--", ms=3, label="95th percentile")
    ax.set_xscale("log")
    ax.set_xlabel("threshold")
    ax.set_ylabel("detection delay [ms]")
    ax2 = ax.twinx()
    iso = [np.nan if p["isolation_rate"] is None else p["isolation_rate"] for p in t]
    ax2.plot(thr, iso, color="C3", lw=1, label="isolation rate")
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("isolation rate", color="C3")
    ax = axes[2]
    ax.plot(med, upper, "o-", ms=3, label="95 % upper bound")
    ax.plot(med[pos], rate[pos], "x", color="C1", label="estimate")
    ax.set_yscale("log")
    ax.set_xlabel("median detection delay [ms]")
    ax.set_ylabel("false alarms per hour")
    for a in axes[:2]:
        a.axvline(_own_threshold(group["settings"]), color="0.5", ls=":", lw=1)
    for a in axes:
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7, loc="best")
    fig.suptitle(f"threshold trade-off ({group['label']})", fontsize=10)
    _save(plt, fig, path)


def plot_isolation_map(group, path):
    """Isolation rate over one or two settings (e.g. severity x fault time)."""
    plt = pyplot()
    m = group["isolation_map"]
    rate = np.array([[np.nan if x is None else x for x in row] for row in m["rate"]], dtype=float)
    labels = [[json.dumps(v) if isinstance(v, (dict, list)) else f"{v:g}" if isinstance(v, float) else str(v)
               for v in vals] for vals in m["values"]]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    if len(m["axes"]) == 1:
        ax.plot(range(len(labels[0])), rate[0] if rate.shape[0] == 1 else rate[:, 0], "o-")
        ax.set_xticks(range(len(labels[0])), labels[0], rotation=30, fontsize=8)
        ax.set_xlabel(m["axes"][0])
        ax.set_ylabel("isolation rate")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    else:
        im = ax.imshow(rate.T, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(labels[0])), labels[0], rotation=30, fontsize=8)
        ax.set_yticks(range(len(labels[1])), labels[1], fontsize=8)
        ax.set_xlabel(m["axes"][0])
        ax.set_ylabel(m["axes"][1])
        for i in range(rate.shape[0]):
            for j in range(rate.shape[1]):
                if not np.isnan(rate[i, j]):
                    ax.text(i, j, f"{rate[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="w" if rate[i, j] < 0.6 else "k")
        fig.colorbar(im, ax=ax, label="isolation rate")
    ax.set_title(f"isolation rate over the faulty runs ({group['label']})", fontsize=10)
    _save(plt, fig, path)


def _markdown(summary, plots):
    s = summary
    lines = [f"# Campaign `{s['name']}`", "",
             (f"{s['runs']} runs ({s['engine']} engine): {s['ok']} finished, {s['errors']} failed. "
              f"Varying: {', '.join(s['varying']) or 'nothing'}."), ""]
    if s["errors"]:
        lines += ["Failed runs (first ones):", ""] + [f"- run {e['index']} (`{e['id']}`): {e['error']}"
                                                     for e in s["error_examples"]] + [""]
    for g, files in zip(s["groups"], plots):
        lines += [f"## {g['label']} ({g['runs']} runs)", "",
                  ("| fault set | runs | isolated | isolation rate | missed | wrong isolation | false alarm before "
                   "fault | detection delay median / p95 / max (ms) | isolation delay median / p95 / max (ms) |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, st in g["fault_sets"].items():
            if name == "none":
                lines.append(f"| none | {st['runs']} | - | - | - | - | {st['false_alarm_runs']} runs "
                             f"({100 * st['false_alarm_fraction']:.1f} %) | - | - |")
                continue
            dd, idl = st["detection_delay"], st["isolation_delay"]
            lines.append(f"| {name} | {st['runs']} | {st['isolated']} | {100 * st['isolation_rate']:.1f} % | "
                         f"{st['missed_detections']} | {st['wrong_isolations']} | {st['false_alarms_before_fault']} | "
                         f"{_mpm(dd)} | {_mpm(idl)} |")
        if g.get("sensor_faults"):
            lines += ["", ("Sensor faults: what was declared after the onset (`wheel`: a sensor fault blamed on a "
                           "wheel):"), "",
                      ("| sensor fault | runs | sensor (right channel) | wheel | unexplained | none | false alarm "
                       "before onset | sensor declared after onset median / p95 / max (ms) | first wheel flag after "
                       "onset median / p95 / max (ms) |"), "|---|---|---|---|---|---|---|---|---|"]
            for name, st in g["sensor_faults"].items():
                dd, sd = st["wheel_flag_delay"], st["sensor_delay"]
                lines.append(f"| {name} | {st['runs']} | {st['sensor']} ({st['right_channel']}) | {st['wheel']} | "
                             f"{st['unexplained']} | {st['none']} | {st['false_alarm_before_onset']} | "
                             f"{_mpm(sd)} | {_mpm(dd)} |")
        if g.get("confusion"):
            lines += ["", "Verdict by fault class (runs):", "",
                      "| fault class | " + " | ".join(VERDICTS) + " |", "|---" * (len(VERDICTS) + 1) + "|"]
            for name, c in g["confusion"].items():
                lines.append(f"| {name} | " + " | ".join(str(c[v]) for v in VERDICTS) + " |")
        if len(g["by_severity"]) > 1:
            lines += ["", "By severity, single and concurrent faults:", "",
                      ("| severity | faults | runs | isolation rate | missed | wrong isolation | detection delay median / "
                       "p95 / max (ms) | isolation delay median / p95 / max (ms) |"), "|---|---|---|---|---|---|---|---|"]
            for st in g["by_severity"]:
                dd, idl = st["detection_delay"], st["isolation_delay"]
                lines.append(f"| {st['severity']:g} | {st['faults']} | {st['runs']} | "
                             f"{100 * st['isolation_rate']:.1f} % | {st['missed_detections']} | "
                             f"{st['wrong_isolations']} | {_mpm(dd)} | "
                             f"{_mpm(idl)} |")
        if g.get("sizing"):
            lines += ["", "Fault sizes after the flag (`size_faults`; each flagged faulty wheel, docs/theory.md §3.11):",
                      "", "| fault class | wheels sized | interval covers rho | too little torque | error median / p95 / max |",
                      "|---|---|---|---|---|"]
            for name, st in g["sizing"].items():
                e = st["error"]
                err = "-" if not e["n"] else f"{e['median']:.4f} / {e['p95']:.4f} / {e['max']:.4f}"
                lines.append(f"| {name} | {st['wheels']} | {st['covered']} | {st['not_excited']} | {err} |")
        if any(st["on_fault"] != "stop" for st in g.get("carrying_on", {}).values()):
            lines += ["", "After the flag, on a path (`--on-fault`; errors to the reference position):", "",
                      ("| on_fault / fault class | runs | completed | actions | final error median / p95 / max (mm) | "
                       "largest error after the fault median / p95 / max (mm) | size error median / p95 / max |"),
                      "|---|---|---|---|---|---|---|"]
            for name, st in g["carrying_on"].items():
                acts = ", ".join(f"{k} {v}" for k, v in sorted(st["actions"].items()))
                se = st["size_error"]
                size = "-" if not se["n"] else f"{se['median']:.3f} / {se['p95']:.3f} / {se['max']:.3f}"
                lines.append(f"| {name} | {st['runs']} | {st['completed']} | {acts} | {_mpm(st['final_error'])} | "
                             f"{_mpm(st['max_error_after_fault'])} | {size} |")
        fa = g["false_alarm"]
        lines += ["", (f"False alarms: {fa['events']} in {fa['hours']:.3g} h of fault-free operation: "
                       f"{_rate(fa['rate_per_hour'])} per hour, 95 % interval [{_rate(fa['ci'][0])}, "
                       f"{_rate(fa['ci'][1])}], one-sided 95 % upper bound {_rate(fa['upper'])} per hour "
                       f"({fa['method']})."), ""]
        t = g["tradeoff"]
        if t:
            step = max(1, len(t) // 12)
            lines += [("Threshold trade-off (from the recorded crossings; `exact` is the fraction of runs the "
                       "point is exact for):"), "",
                      ("| threshold | false alarms / h | 95 % upper | detection delay median / p95 (ms) | "
                       "isolation rate | missed | exact |"), "|---|---|---|---|---|---|---|"]
            own = _own_threshold(g["settings"])
            for p in [p for i, p in enumerate(t) if i % step == 0 or p["threshold"] == own]:
                dd = p["detection_delay"]
                iso = "-" if p["isolation_rate"] is None else f"{100 * p['isolation_rate']:.1f} %"
                mis = "-" if p["missed_rate"] is None else f"{100 * p['missed_rate']:.1f} %"
                mark = " (runs)" if p["threshold"] == own else ""
                lines.append(f"| {p['threshold']:.3g}{mark} | {_rate(p['false_alarm']['rate_per_hour'])} | "
                             f"{_rate(p['false_alarm']['upper'])} | {_ms(dd['median'])} / {_ms(dd['p95'])} | {iso} | "
                             f"{mis} | {p['exact_fraction']:.2f} |")
            lines.append("")
        lines += [f"![{k}]({v})" for k, v in files.items()] + [""]
    lines += ["## Definitions", "", s["definitions"], ""]
    return "\n".join(lines)


def write_summary(campaign, rows, out):
    """Write ``summary.json``, ``summary.md`` and the plots of a campaign into ``out``; returns the summary."""
    out = Path(out)
    summary = summarize_rows(campaign, rows)
    ok = [r for r in rows if r["status"] == "ok"]
    plots = []
    for n, g in enumerate(summary["groups"]):
        sfx = "" if len(summary["groups"]) == 1 else f"_{n + 1}"
        files = {}
        grows = [r for r in ok if _settings(r) == g["settings"] and not sensor_label(r)]
        delays = {}
        for r in grows:
            if _outcome(r, campaign.wrong_flag_horizon) == "isolated":
                delays.setdefault(fault_set_label(r["faulty"]), []).append(r["isolation_delay"])
        if delays:
            files["isolation delays"] = f"delay_histogram{sfx}.png"
            plot_delays(dict(sorted(delays.items(), key=lambda kv: (len(kv[0]), kv[0]))), g["label"],
                        out / files["isolation delays"])
        if g["tradeoff"]:
            files["threshold trade-off"] = f"tradeoff{sfx}.png"
            plot_tradeoff(g, out / files["threshold trade-off"])
        if g["isolation_map"]:
            files["isolation-rate map"] = f"isolation_map{sfx}.png"
            plot_isolation_map(g, out / files["isolation-rate map"])
        plots.append(files)
        g["plots"] = files
    write_json(out / "summary.json", summary)
    write_text(out / "summary.md", _markdown(summary, plots))
    return summary

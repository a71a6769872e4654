"""The detection rules compared at the same false-alarm rate, with the information bound on the delay.

Two rules latch on the residuals (docs/theory.md §3.12): the moving average (``evaluation="ma"``) and the
window-limited GLR (``"glr"``).  This study runs both on the same runs of a campaign file's random trajectories
(``examples/evaluation.toml``), in three steps:

1. **Calibration.**  The file's fault-free runs (drawn with ``random.seed + 1000``: other paths than the faulty
   ones), each with both rules and no stop; the largest statistic of each run (over the bank's three wheel
   generators) says whether it would have raised a false alarm at any threshold.  Each rule's threshold is set
   midway between the ``k``-th and ``k + 1``-th largest of them, so that both rules have exactly ``k`` runs with a
   false alarm on the same runs: the same false-alarm rate ``k / T`` (``T`` the fault-free time), and the same
   ``ARL0 = T / k`` (in samples) in the bound.
2. **The faulty runs.**  Every faulty run of the file, with each rule at its calibrated threshold and no stop:
   the robot's path, the noise and the residuals do not depend on the rule (paired design: both rules see the
   same residual stream), only the statistic does.  For every faulty wheel: the delay from the fault's first
   sample ``k0`` to the first sample after it at which its generator's statistic exceeds the rule's threshold.
3. **The bound.**  Lorden: any rule with that ``ARL0`` has a delay of at least ``ln(ARL0) / I`` samples, ``I``
   the Kullback-Leibler information per sample (for a constant change ``theta`` in the mean of white Gaussian
   noise of covariance ``Sigma``, ``I = theta' Sigma^-1 theta / 2``).  Here the change is known exactly and is not
   constant: the fault's residual signature under the true ``rho`` is ``theta_k = rho phi_i[k; kf]`` (§3.11: the
   generator's response to the wheel's commanded torque from the fault's first sample ``kf``, zero at ``kf``), and
   the noise is colored (autocovariances :func:`fdi.severity.autocovariances`).  The bound is then the fewest
   samples ``n`` after ``kf`` by which the information of the first ``n`` samples of the signature, ``theta_n'
   T_n^-1 theta_n / 2`` with ``T_n`` the stacked noise covariance (block Toeplitz), reaches ``ln(ARL0)`` (Lai
   1998's form of Lorden's bound for a time-varying change): the latch offset below which no rule of that
   false-alarm rate gets on average, even knowing the fault.  Each rule's delay (its latch offset from ``kf``) is
   given as a ratio to it.

Rows go to ``rows.jsonl`` in the output folder, the calibration and the tables to ``summary.json`` and
``summary.md``.

    python -m fdi.studies.rules examples/evaluation.toml --draws 40 --calibration-draws 300 --out out/rules
"""

import argparse
import json
import math
import re
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from ..evaluation import fault_step
from ..severity import autocovariances
from ..simulation import bank_arrays, run_kernel, simulate
from .campaign import parse_campaign, scenario_from_params
from .report import write_json, write_text

__all__ = ["calibrate", "bound_of", "compare_run", "run_study", "tables", "main"]

RULES = ("ma", "glr")
#: Classes of the faulty wheel's mean |commanded torque| over the window after the onset [N m].
TORQUE_CLASSES = (0.0, 0.02, 0.05, 0.1, 0.2, math.inf)
#: Most samples after the onset the bound looks at (its information is computed on a (n m)^2 matrix).
BOUND_MOST = 256
#: A healthy generator above its threshold within this long after the onset is a wrong flag [s].
WRONG_HORIZON = 1.0


def _expand(text, draws, seed_offset=0):
    """The runs of a campaign file's text with ``random.samples = draws`` (and ``random.seed`` shifted)."""
    text = re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {int(draws)}", text)
    if seed_offset:
        text = re.sub(r"(?m)^seed\s*=\s*(\d+)", lambda m: f"seed = {int(m.group(1)) + seed_offset}", text)
    return parse_campaign(text, max_runs=10 ** 7).runs


def _rule(sc, rule, threshold=None):
    kw = {"evaluation": rule, "stop": False}
    if threshold is not None:
        kw["glr_threshold" if rule == "glr" else "threshold"] = threshold
    return sc.with_(**kw)


def _peaks(params):
    """The largest statistic of a fault-free run over its wheel generators, for each rule."""
    sc = scenario_from_params(params)
    return {rule: float(np.max(run_kernel(_rule(sc, rule), record=False)["peak_pre"][:3])) for rule in RULES}


def calibrate(peaks, alarms, seconds, h):
    """Thresholds with exactly ``alarms`` runs above them for each rule (``peaks``: one dict per fault-free run),
    the false-alarm rate per hour and ``ARL0`` in samples."""
    if not 0 < alarms < len(peaks):
        raise ValueError(f"alarms = {alarms}: expected 1 .. {len(peaks) - 1} (fault-free runs: {len(peaks)})")
    out = {"runs": len(peaks), "hours": seconds / 3600.0, "alarms": alarms,
           "false_alarms_per_hour": alarms / (seconds / 3600.0), "arl0_samples": seconds / h / alarms}
    for rule in RULES:
        p = np.sort([r[rule] for r in peaks])[::-1]
        out[rule] = {"threshold": float(0.5 * (p[alarms - 1] + p[alarms])), "peak_max": float(p[0]),
                     "peak_median": float(np.median(p))}
    return out


def _information(R, theta, n):
    """``theta_n' T_n^-1 theta_n / 2``: the Kullback-Leibler information in the first ``n`` samples of the signature
    ``theta`` (N, m) against noise of autocovariances ``R`` (N, m, m), ``T_n`` the block-Toeplitz covariance of the
    stacked samples."""
    m = R.shape[1]
    lag = np.arange(n)[:, None] - np.arange(n)[None, :]
    T = np.where((lag >= 0)[:, :, None, None], R[np.abs(lag)], R[np.abs(lag)].transpose(0, 1, 3, 2))
    T = T.transpose(0, 2, 1, 3).reshape(n * m, n * m)
    x = theta[:n].ravel()
    return 0.5 * float(x @ cho_solve(cho_factor(T), x))


def bound_of(sc, wheel, kf, u, arl0, most=BOUND_MOST):
    """``(bound, censored, info, torque)`` of faulty ``wheel`` (0-based) from its fault's first sample ``kf``: the
    fewest samples after ``kf`` by which the information of the exact signature reaches ``ln(arl0)`` (the
    Lorden-Lai bound on the latch offset, :data:`BOUND_MOST` at most: ``censored`` then), the mean information per
    sample up to it, and the wheel's mean |commanded torque| ``u`` over the GLR window after ``kf``."""
    _, disc, _ = bank_arrays(sc)
    g = disc[wheel]
    p = g.H.shape[1]
    rho = next(f.severity for f in sc.faults if f.actuator == wheel + 1)
    b = g.Bd[:, p + wheel]
    seg = u[kf:kf + most]
    theta = np.zeros((seg.size, g.M.shape[0]))
    e = np.zeros(g.order)
    for j, uk in enumerate(seg):                 # rho phi[k; kf]: zero at kf, the filter's response after it
        theta[j] = rho * (g.M @ e)
        e = g.Ad @ e + b * uk
    R = sc.noise_variance * autocovariances(g, seg.size)
    target = math.log(arl0)
    L = max(1, round(sc.glr_window / sc.h))
    torque = float(np.mean(np.abs(seg[:L])))
    if _information(R, theta, seg.size) < target:
        return seg.size - 1, True, _information(R, theta, seg.size) / seg.size, torque
    lo, hi = 1, seg.size                          # information(lo) < target <= information(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _information(R, theta, mid) >= target:
            hi = mid
        else:
            lo = mid
    return hi - 1, False, _information(R, theta, hi) / hi, torque


def compare_run(params, thresholds, arl0):
    """Both rules on one faulty run: one row per faulty wheel (delays [samples], bound, information, torque), plus
    the run's false alarms before the onset and wrong flags within :data:`WRONG_HORIZON` after it, per rule."""
    sc = scenario_from_params(params)
    k0 = min(fault_step(f.time, sc.h) for f in sc.faults)
    faulty = [f.actuator - 1 for f in sc.faults]
    rn, u = {}, None
    for rule in RULES:
        res = simulate(_rule(sc, rule, thresholds[rule]))
        rn[rule] = res.rnorm[:, :3]
        u = res.u_cmd
    wheels = []
    for i in faulty:
        kf = fault_step(next(f.time for f in sc.faults if f.actuator == i + 1), sc.h)
        bound, censored, info, torque = bound_of(sc, i, kf, u[:, i], arl0)
        row = {"wheel": i + 1, "bound": bound, "censored": censored, "info": info, "torque": torque}
        for rule in RULES:
            above = np.flatnonzero(rn[rule][kf:, i] > thresholds[rule])
            row[rule] = int(above[0]) if above.size else None
        wheels.append(row)
    end = min(rn["ma"].shape[0], k0 + round(WRONG_HORIZON / sc.h))
    healthy = [i for i in range(3) if i not in faulty]
    extra = {f"{rule}_{what}": bool(np.any(rn[rule][sl][:, cols] > thresholds[rule]))
             for rule in RULES for what, sl, cols in (("false_alarm", slice(0, k0), slice(0, 3)),
                                                       ("wrong_flag", slice(k0, end), healthy))}
    return {"id": params.get("id"), "faults": list(params["faults"]), "severity": params["severity"],
            "fault_time": params["fault_time"], "trajectory": params["trajectory"]["name"], "wheels": wheels,
            "pre_fault_seconds": k0 * sc.h, "draw": json.dumps([params["fault_time"], params["trajectory"],
                                                                params["trajectory_params"]], sort_keys=True),
            **extra}


def _pool_map(fn, items, workers):
    if workers <= 1:
        return [fn(*it) for it in items]
    with ProcessPoolExecutor(workers) as ex:
        return list(ex.map(fn, *zip(*items), chunksize=4))


def run_study(text, draws, calibration_draws, alarms, workers=1, log=print):
    """The whole study on a campaign file's ``text``; returns ``(calibration, rows)``."""
    cal_runs = [r for r in _expand(text, calibration_draws, 1000) if not r.params["faults"]]
    runs = [r for r in _expand(text, draws) if r.params["faults"]]
    log(f"calibration: {len(cal_runs)} fault-free runs; comparison: {len(runs)} faulty runs")
    peaks = _pool_map(_peaks, [(r.params,) for r in cal_runs], workers)
    seconds = sum(r.params["duration"] for r in cal_runs)
    cal = calibrate(peaks, alarms, seconds, cal_runs[0].params["h"])
    log(json.dumps(cal))
    thresholds = {rule: cal[rule]["threshold"] for rule in RULES}
    rows = _pool_map(compare_run, [(dict(r.params, id=r.id), thresholds, cal["arl0_samples"]) for r in runs],
                     workers)
    return cal, rows


def _torque_class(t):
    for lo, hi in zip(TORQUE_CLASSES, TORQUE_CLASSES[1:]):
        if lo <= t < hi:
            return f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">= {lo:g}"
    return "?"


def _fault_class(row):
    return f"{'single' if len(row['faults']) == 1 else 'concurrent'} {'complete' if row['severity'] == 1 else '50 %'}"


def _stats(wheels, h):
    out = {"wheels": len(wheels)}
    ratios = {}
    for rule in RULES:
        d = np.array([w[rule] for w in wheels if w[rule] is not None], dtype=float)
        out[f"{rule}_detected"] = int(d.size)
        out[f"{rule}_delay_median_ms"] = float(np.median(d) * h * 1e3) if d.size else None
        out[f"{rule}_delay_p95_ms"] = float(np.percentile(d, 95) * h * 1e3) if d.size else None
        r = np.array([w[rule] / w["bound"] for w in wheels if w[rule] is not None and w["bound"] > 0])
        ratios[rule] = r
        out[f"{rule}_ratio_median"] = float(np.median(r)) if r.size else None
    out["bound_censored"] = sum(w["censored"] for w in wheels)
    b = np.array([w["bound"] for w in wheels])
    out["bound_median_ms"] = float(np.median(b) * h * 1e3) if b.size else None
    both = [w for w in wheels if w["ma"] is not None and w["glr"] is not None]
    out["glr_faster"] = sum(w["glr"] < w["ma"] for w in both)
    out["ma_faster"] = sum(w["ma"] < w["glr"] for w in both)
    out["paired"] = len(both)
    return out


def tables(cal, rows, h):
    """Summary by fault class and by the faulty wheel's torque class, and the false-alarm check on the faulty runs'
    time before the onset."""
    wheels = [dict(w, fault_class=_fault_class(r), torque_class=_torque_class(w["torque"])) for r in rows
              for w in r["wheels"]]
    by_fault = {k: _stats([w for w in wheels if w["fault_class"] == k], h)
                for k in sorted({w["fault_class"] for w in wheels})}
    order = [_torque_class(t) for t in TORQUE_CLASSES[:-1]]
    by_torque = {k: _stats([w for w in wheels if w["torque_class"] == k], h)
                 for k in order if any(w["torque_class"] == k for w in wheels)}
    draws = list({r["draw"]: r for r in rows}.values())   # the fault sets of a draw share the time before the onset
    check = {"draws": len(draws), "hours_before_onset": sum(r["pre_fault_seconds"] for r in draws) / 3600.0}
    for rule in RULES:
        check[f"{rule}_false_alarms"] = sum(r[f"{rule}_false_alarm"] for r in draws)
        check[f"{rule}_wrong_flags"] = sum(r[f"{rule}_wrong_flag"] for r in rows)
    return {"calibration": cal, "by_fault_class": by_fault, "by_torque_class": by_torque, "all": _stats(wheels, h),
            "check": check}


def _md(summary):
    def num(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)
    cal = summary["calibration"]
    lines = [f"Calibration: {cal['runs']} fault-free runs, {cal['hours']:.2f} h, {cal['alarms']} runs with a false "
             f"alarm for each rule ({cal['false_alarms_per_hour']:.2f}/h, ARL0 {cal['arl0_samples']:.3g} samples); "
             f"thresholds: MA {cal['ma']['threshold']:.4g}, GLR {cal['glr']['threshold']:.4g}.", "",
             "| class | wheels | detected MA / GLR | delay median MA / GLR (ms) | p95 MA / GLR (ms) | bound median "
             "(ms) | ratio to bound median MA / GLR | GLR faster / MA faster |",
             "|---|---|---|---|---|---|---|---|"]
    for title, group in (("fault class", summary["by_fault_class"]), ("torque (N m)", summary["by_torque_class"]),
                         ("all", {"all": summary["all"]})):
        for k, s in group.items():
            lines.append(f"| {k if title != 'torque (N m)' else 'torque ' + k} | {s['wheels']} | {s['ma_detected']} / "
                         f"{s['glr_detected']} | {num(s['ma_delay_median_ms'])} / {num(s['glr_delay_median_ms'])} | "
                         f"{num(s['ma_delay_p95_ms'])} / {num(s['glr_delay_p95_ms'])} | "
                         f"{num(s['bound_median_ms'], '{:.2f}')} | {num(s['ma_ratio_median'])} / "
                         f"{num(s['glr_ratio_median'])} | {s['glr_faster']} / {s['ma_faster']} |")
    c = summary["check"]
    lines += ["", f"Faulty runs before the onset ({c['draws']} draws, {c['hours_before_onset']:.2f} h): false alarms "
              f"MA {c['ma_false_alarms']}"
              f", GLR {c['glr_false_alarms']}; wrong flags within {WRONG_HORIZON:g} s of the onset: MA "
              f"{c['ma_wrong_flags']}, GLR {c['glr_wrong_flags']}."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fdi.studies.rules", description=__doc__.splitlines()[0])
    ap.add_argument("file", help="campaign file (examples/evaluation.toml)")
    ap.add_argument("--draws", type=int, default=40, help="random draws of the faulty runs (each: every fault set)")
    ap.add_argument("--calibration-draws", type=int, default=300, help="fault-free runs of the calibration")
    ap.add_argument("--alarms", type=int, default=10, help="runs with a false alarm at the calibrated thresholds")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default="out/rules")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cal, rows = run_study(Path(a.file).read_text(), a.draws, a.calibration_draws, a.alarms, a.workers)
    write_text(out / "rows.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    h = scenario_from_params(_expand(Path(a.file).read_text(), 1)[0].params).h
    summary = tables(cal, rows, h)
    write_json(out / "summary.json", summary)
    write_text(out / "summary.md", _md(summary))
    print(_md(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())

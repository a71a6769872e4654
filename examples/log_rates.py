"""Logs at their own rate: the diagnoser run at the odometry's step, or on the log resampled to 1 ms?

The same runs at three rates.  Each run is simulated at 1 kHz (nonlinear robot, tracking controller, sensor
noise, the paper's variance 1e-6 per sample) and written as a robot would log it at ``rate`` Hz: every
``1000 / rate``-th sample of the measured states and of the commands.  Each log is then diagnosed two ways,
both with the decoupled (body-frame) bank, the moving average over 0.1 s and one threshold per rate and way:

* ``native``: the filters discretised at the log's own step (exact ZOH there), one sample per log row;
* ``resampled``: the log put on a 1 ms grid (states interpolated linearly, commands held), the 1 ms filters.

The threshold of each (rate, way) is the one the fault-free runs need: ``margin`` times the largest fault-free
peak of ``max_i ||rbar_i||`` over the fault-free runs (so both ways are compared at the same false-alarm
margin), and the false alarms are then counted on fresh fault-free runs (other seeds and paths).

    PYTHONPATH=. python examples/log_rates.py [--runs 6] [--duration 20]

Prints, per rate and way: the threshold, false alarms in the held-out fault-free runs, and the isolation delays
of complete single failures (median and max) and whether each was isolated with no wrong flag.
"""

import argparse

import numpy as np

from fdi.evaluation import Fault
from fdi.simulation import Scenario, simulate
from fdi.studies.logs import RobotLog, diagnose_log, resample
from fdi.trajectory import Circle, FigureEight

RATES = (1000, 100, 50)


def paths(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        if k % 2:
            out.append(FigureEight(float(rng.uniform(0.25, 0.4)), float(rng.uniform(0.03, 0.045)),
                                   axis=float(rng.uniform(-np.pi, np.pi))))
        else:
            out.append(Circle(float(rng.uniform(0.2, 0.4)), float(rng.uniform(0.03, 0.05)),
                              direction=float(rng.uniform(-np.pi, np.pi))))
    return out


def logs_of(res, rate):
    """``{"native": RobotLog at the rate's step, "resampled": the same on 1 ms}`` of one 1 kHz run."""
    every = int(round(1000 / rate))
    t = res.t[::every]
    y, u = res.y[::every], res.u_cmd[::every]
    h = every * 1e-3
    native = RobotLog(t, y, u, h, f"{rate} Hz", "as logged")
    tt, yy, uu = resample(t, y, t, u, 1e-3)
    return {"native": native, "resampled": RobotLog(tt, yy, uu, 1e-3, f"{rate} Hz on 1 ms", "resampled")}


def peak(d, t_end=None):
    return float(d.rnorm.max()) if t_end is None else float(d.rnorm[d.log.t < t_end].max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=6, help="paths per group (tuning, held-out, faulty)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--margin", type=float, default=1.25)
    a = ap.parse_args(argv)
    T = a.duration
    tf = 0.6 * T
    groups = {"tune": paths(a.runs, 1), "check": paths(a.runs, 2), "faulty": paths(a.runs, 3)}
    sims = {}
    for g, ps in groups.items():
        for k, p in enumerate(ps):
            faults = () if g != "faulty" else (Fault(k % 3 + 1, tf, 1.0),)
            sc = Scenario(trajectory=p, duration=T, seed=100 * len(sims) + k, faults=faults, stop=False,
                          threshold=1e9)
            sims[g, k] = simulate(sc)
    print(f"{a.runs} paths per group, {T:g} s each; complete failures at {tf:g} s; threshold = {a.margin:g} x the "
          "largest fault-free peak of the tuning runs")
    print(f"{'rate':>6} {'way':>10} {'threshold':>10} {'false alarms':>13} {'isolated':>9} "
          f"{'delay median':>13} {'delay max':>10}")
    for rate in RATES:
        for way in ("native", "resampled"):
            if rate == 1000 and way == "resampled":
                continue
            tune = [diagnose_log(logs_of(sims["tune", k], rate)[way], threshold=1e9) for k in range(a.runs)]
            thr = a.margin * max(peak(d) for d in tune)
            fa = 0
            for k in range(a.runs):
                d = diagnose_log(logs_of(sims["check", k], rate)[way], threshold=thr)
                fa += bool(d.summary["flagged"])
            iso, delays = 0, []
            for k in range(a.runs):
                i = k % 3 + 1
                d = diagnose_log(logs_of(sims["faulty", k], rate)[way], threshold=thr,
                                 faults=(Fault(i, tf, 1.0),))
                s = d.summary
                if s["isolated"] and not s["wrong_flags"]:
                    iso += 1
                    delays.append(s["isolation_delay"])
            med = f"{1e3 * np.median(delays):.0f} ms" if delays else "-"
            mx = f"{1e3 * np.max(delays):.0f} ms" if delays else "-"
            print(f"{rate:>6} {way:>10} {thr:>10.3g} {fa:>6} / {a.runs:<5} {iso:>3} / {a.runs:<3} {med:>13} {mx:>10}")


if __name__ == "__main__":
    main()

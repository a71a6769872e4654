"""Benchmark: the ``fdi ros`` node on a 100 Hz odometry stream (docs/ros.md).

* ``processing``: the node's work per odometry message without ROS (:class:`fdi.studies.live.LiveDiagnoser`:
  the command, the odometry with the diagnoser run through the grid times up to its stamp, the statuses), on
  ``--duration`` seconds of a simulated run at 100 Hz, at the design step h = 1 ms (10 diagnoser samples a
  message, the odometry interpolated) and at h = 10 ms (one);
* ``lag`` (with rclpy): ``fdi ros`` as a subprocess on a real ROS 2 graph (loopback discovery, a domain of its
  own), a robot process (tests/_ros_robot.py) publishing the run in real time with wall-clock header stamps; the
  lag from an odometry message's stamp to the residual message it produced arriving at a listener (the residuals
  matched to the odometry messages from the end of the stream), and from the stamp of the sample at which the
  fault latched to the ERROR status arriving (published at once on the change).

    python benchmarks/bench_ros_node.py [--duration 20] [--no-graph]
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.live import ERROR, LiveConfig, LiveDiagnoser, make_spec, ros_environment

ROOT = Path(__file__).resolve().parents[1]


def run100(duration, fault_time):
    res = simulate(Scenario(faults=parse_faults("2", fault_time), duration=duration, seed=4))
    k = np.arange(0, res.t.size, 10)
    return res.t[k], res.y[k], res.u_cmd[k]


def processing(t, y, u, step):
    cfg = LiveConfig(log_step=step).check()
    live = LiveDiagnoser(make_spec(cfg), cfg)
    ns = np.empty(t.size)
    for k in range(t.size):
        X, Y, phi, VX, VY, W = y[k]
        c, s = np.cos(phi), np.sin(phi)
        state = (X, Y, phi, c * VX + s * VY, -s * VX + c * VY, W)
        t0 = time.perf_counter_ns()
        live.on_command(None, u[k], t[k])
        live.on_odometry(t[k], state, t[k])
        live.statuses(t[k])
        ns[k] = time.perf_counter_ns() - t0
    return ns[10:] * 1e-6, live


def graph(t, y, u, fault_time):
    env = ros_environment() or dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(150 + os.getpid() % 50), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    with tempfile.TemporaryDirectory() as tmp:
        env["ROS_LOG_DIR"] = tmp
        data, out = Path(tmp) / "run.npz", Path(tmp) / "heard.json"
        np.savez(data, t=t, y=y, u=u)
        node = subprocess.Popen([sys.executable, "-m", "fdi", "ros"], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            subprocess.run([sys.executable, str(ROOT / "tests" / "_ros_robot.py"), "--data", str(data), "--out",
                            str(out), "--wall-stamps", "--echo", "--silence", "1.0"], env=env, check=True, timeout=600)
        finally:
            node.send_signal(signal.SIGINT)
            err = node.communicate(timeout=30)[1]
        heard = json.loads(out.read_text())
    sent = np.array(heard["sent"])            # [stamp, wall] of each odometry message
    recv = np.array([r[0] for r in heard["residuals"]])
    n = min(sent.shape[0], recv.size)
    lag = (recv[-n:] - sent[-n:, 0]) * 1e3
    first_error = None
    for arr in heard["diagnostics"]:
        for s in arr["status"]:
            if s["level"] == ERROR:
                lt = float(s["values"]["latch_time"])
                trigger = sent[sent[:, 0] >= lt - 1e-9, 0].min()   # the first odometry at or after the latch
                first_error = ((arr["wall"] - lt) * 1e3, (arr["wall"] - trigger) * 1e3)
                break
        if first_error is not None:
            break
    echo = np.array(heard["echo"])
    transport = (echo[:, 1] - echo[:, 0]) * 1e3
    return lag, sent.shape[0] - recv.size, first_error, err.strip().splitlines()[-1:], transport


def pct(a):
    return f"median {np.median(a):.3f} ms, p99 {np.percentile(a, 99):.3f} ms, max {np.max(a):.3f} ms"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--no-graph", action="store_true", help="skip the ROS 2 graph (no rclpy)")
    a = ap.parse_args()
    fault = 0.6 * a.duration
    t, y, u = run100(a.duration, fault)
    print(f"{t.size} odometry messages at 100 Hz ({a.duration:g} s, wheel 2 fails at {fault:g} s)")
    for step in (1e-3, 1e-2):
        ms, live = processing(t, y, u, step)
        print(f"processing per odometry message, h = {step:g} s ({int(round(0.01 / step))} samples each): {pct(ms)}"
              f"; latched {live.latch_times}")
    if a.no_graph:
        return
    lag, missing, err_lag, last, transport = graph(t, y, u, fault)
    print(f"transport alone, odometry stamp -> the same message received by the listener: {pct(transport)}")
    print(f"lag odometry stamp -> residual received ({lag.size} messages, {missing} unmatched): {pct(lag)}")
    if err_lag is None:
        print("no ERROR status heard")
    else:
        print(f"lag to the ERROR status received: {err_lag[0]:.3f} ms from the latch sample's time, "
              f"{err_lag[1]:.3f} ms from the stamp of the odometry message that brought it")
    print("node:", *last)


if __name__ == "__main__":
    main()

"""The comparison of the detection rules (fdi.studies.rules): calibration at the same false-alarm count, the
information bound, one paired run."""

import math

import numpy as np
import pytest

from fdi.evaluation import Fault
from fdi.simulation import Scenario
from fdi.studies.campaign import SETTINGS
from fdi.studies.rules import _information, bound_of, calibrate, compare_run, tables


def test_calibration_puts_the_same_runs_above_both_thresholds():
    rng = np.random.default_rng(3)
    peaks = [{"ma": float(a), "glr": float(b)} for a, b in zip(rng.uniform(1, 2, 50), rng.uniform(20, 90, 50))]
    cal = calibrate(peaks, 4, 50 * 60.0, 1e-3)
    for rule in ("ma", "glr"):
        assert sum(p[rule] > cal[rule]["threshold"] for p in peaks) == 4
    assert cal["false_alarms_per_hour"] == pytest.approx(4 / (50 / 60)) and cal["arl0_samples"] == 750_000
    with pytest.raises(ValueError, match="alarms = 50: expected 1 .. 49"):
        calibrate(peaks, 50, 3000.0, 1e-3)


def test_information_of_a_stacked_signature():
    """White noise: n theta' S^-1 theta / 2 for a constant theta; colored: the explicit block-Toeplitz solve."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    S = A @ A.T + np.eye(3)
    R = np.zeros((6, 3, 3))
    R[0] = S
    theta = np.tile(rng.normal(size=3), (6, 1))
    assert _information(R, theta, 5) == pytest.approx(2.5 * theta[0] @ np.linalg.solve(S, theta[0]), rel=1e-12)
    R[1] = 0.3 * S
    R[2] = 0.1 * A
    th = rng.normal(size=(6, 3))
    T = np.block([[R[a - b] if a >= b else R[b - a].T for b in range(4)] for a in range(4)])
    x = th[:4].ravel()
    assert _information(R, th, 4) == pytest.approx(0.5 * x @ np.linalg.solve(T, x), rel=1e-10)


def test_bound_grows_with_the_false_alarm_target_and_shrinks_with_the_fault():
    sc = Scenario(faults=(Fault(1, 1.0, 0.5),), duration=2.0)
    u = np.full(sc.steps, -0.05)
    b1, c1, i1, t1 = bound_of(sc, 0, 1000, u, 1e4)
    b2, _, _, _ = bound_of(sc, 0, 1000, u, 1e8)
    b3, _, _, _ = bound_of(sc.with_(faults=(Fault(1, 1.0, 1.0),)), 0, 1000, u, 1e4)
    assert not c1 and t1 == pytest.approx(0.05) and i1 > 0
    assert 1 <= b3 <= b1 <= b2 and b1 < b2
    assert math.isfinite(b1)


def test_one_paired_run_and_its_tables():
    params = {"faults": [2], "severity": 1.0, "fault_time": 1.5, "trajectory": {"name": "circle", "heading":
              "tangent", "radius": 0.3, "speed": 0.05}, "trajectory_params": {}, "duration": 2.5}
    full = {k: v[1] for k, v in SETTINGS.items()} | params | {"seed": 4, "stop": False, "scheme": "decoupled"}
    row = compare_run(full, {"ma": 3e-4, "glr": 80.0}, 1e6)
    (w,) = row["wheels"]
    assert w["wheel"] == 2 and w["ma"] is not None and w["glr"] is not None and w["bound"] >= 1
    assert not row["ma_false_alarm"] and not row["glr_false_alarm"]
    t = tables({"calibration": None}, [row], 1e-3)
    assert t["all"]["wheels"] == 1 and t["by_fault_class"]["single complete"]["paired"] == 1
    assert t["check"]["draws"] == 1

"""Closed-loop simulation: engines agree, the paper's experiment, evaluation and bookkeeping."""

import numpy as np
import pytest
import scipy.linalg as la

import fdi
from fdi.evaluation import (
    Fault,
    MovingAverage,
    OnlineDiagnoser,
    SensorNoise,
    calibrate_threshold,
    summarize,
)
from fdi.simulation import Scenario, paper_scenarios, parse_faults, run_kernel, simulate


def test_fast_engine_equals_reference_loop():
    sc = Scenario(faults=(Fault(1, 1.0, 0.6), Fault(3, 1.5)), duration=2.5, seed=3, stop_delay=0.05)
    a, b = simulate(sc), simulate(sc, engine="reference")
    # same arithmetic in the same order except numpy's dot products: round-off only
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.rnorm, b.rnorm, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    assert a.latch_steps == b.latch_steps and a.stop_step == b.stop_step
    peaks = ("peak_pre_fault", "peak_post_fault")
    rest = [{k: v for k, v in r.summary.items() if k not in peaks} for r in (a, b)]
    assert rest[0] == rest[1]
    for k in peaks:
        np.testing.assert_allclose(a.summary[k], b.summary[k], rtol=1e-12)


def test_deterministic_for_a_seed_and_different_across_seeds():
    sc = Scenario(duration=1.0, seed=7)
    a, b = simulate(sc), simulate(sc)
    np.testing.assert_array_equal(a.rnorm, b.rnorm)
    c = simulate(sc.with_(seed=8))
    assert not np.array_equal(a.rnorm, c.rnorm)


def test_noise_stream_is_the_same_per_sample_and_in_blocks():
    a = SensorNoise(1e-6, 11).block(100)
    n = SensorNoise(1e-6, 11)
    b = np.array([n.sample() for _ in range(100)])
    np.testing.assert_array_equal(a, b)
    assert abs(a.std() - 1e-3) < 2e-4


def test_moving_average_definition():
    ma = MovingAverage(1, 3)
    xs = [1.0, 2.0, 3.0, 4.0, 5.0]
    out = [ma.update(np.array([x]))[0] for x in xs]
    np.testing.assert_allclose(out, [1 / 3, 1.0, 2.0, 3.0, 4.0])


@pytest.fixture(scope="module")
def paper_runs():
    runs = {}
    for name, sc in paper_scenarios():
        runs[name] = simulate(sc.with_(duration=60.0) if not sc.faults else sc)
    return runs


def test_paper_fault_free_has_no_alarm_in_60_s(paper_runs):
    res = paper_runs["fault-free"]
    assert res.summary["false_alarms"] == []
    peak = max(res.summary["peak_pre_fault"])
    # docs/theory.md §5: fault-free peak about 2.5e-4, well under the 8e-4 threshold
    assert 1e-4 < peak < 4e-4


@pytest.mark.parametrize("name", ["fault 1", "fault 2", "fault 3", "fault 1+2", "fault 1+3", "fault 2+3"])
def test_paper_faults_are_isolated(paper_runs, name):
    s = paper_runs[name].summary
    assert s["isolated"], s
    assert s["false_alarms"] == []
    assert s["wrong_flags_within"] == {}
    # docs/theory.md §5 reports 17-28 ms with its D1; the delay depends on the (non-unique) output injection
    assert 0.010 <= s["isolation_delay"] <= 0.040
    assert s["stopped"]
    assert set(int(k) for k, v in s["latch_times"].items() if v is not None) == set(s["faulty"])


def test_actuator_3_is_fastest(paper_runs):
    d = {a: paper_runs[f"fault {a}"].summary["isolation_delay"] for a in (1, 2, 3)}
    assert d[3] < d[1] and d[3] < d[2]


def test_without_stop_healthy_residuals_drift_over_later():
    s = simulate(Scenario(faults=parse_faults("3"), stop=False)).summary
    assert s["isolated"]
    late = {k: v for k, v in s["wrong_flags"].items()}
    assert late, "without the stop the robot leaves the operating point and healthy residuals drift"
    assert min(late.values()) - s["fault_time"] > 1.0


def test_partial_fault_is_isolated_later_than_complete():
    full = simulate(Scenario(faults=(Fault(2, 5.0, 1.0),), duration=7.0)).summary
    part = simulate(Scenario(faults=(Fault(2, 5.0, 0.5),), duration=7.0)).summary
    assert part["isolated"] and full["isolated"]
    assert part["isolation_delay"] > full["isolation_delay"]


def test_supervisor_stops_after_delay():
    res = simulate(Scenario(faults=parse_faults("1", 2.0), duration=3.0, stop_delay=0.2))
    k_flag = min(k for k in res.latch_steps if k is not None)
    assert res.stop_step == k_flag + 200
    assert np.all(res.u_cmd[res.stop_step:] == 0) and np.all(res.u_cmd[:res.stop_step] != 0)


def test_off_point_design_needs_affine_term():
    point = fdi.OperatingPoint(0.5, 0.0, 0.02)
    s = simulate(Scenario(point=point, duration=5.0)).summary
    assert s["false_alarms"] == []
    lm = fdi.linearize(point)
    assert abs(lm.c[3]) > 0.3   # without P c the filters would see a constant bias at once


def _linear_plant_run(faults, T=3.0, h=1e-3, noise=0.0, seed=0):
    """Exact ZOH simulation of the *linear* plant with the online diagnoser (an independent loop)."""
    d = fdi.design()
    lm = d.model
    disc = d.discretize(h)
    n = 6
    Z = np.zeros((n + 4, n + 4))
    Z[:n, :n], Z[:n, n:n + 3], Z[:n, n + 3] = lm.A, lm.B, lm.c
    Phi = la.expm(Z * h)
    Ad, Bd = Phi[:n, :n], Phi[:n, n:]
    x = lm.x0.copy()
    diag = OnlineDiagnoser(disc, 0.1, 8e-4, x)
    rng = SensorNoise(noise, seed)
    R = []
    for k in range(int(T / h)):
        y = x + rng.sample()
        u = lm.u0.copy()
        ua = u.copy()
        for f in faults:
            if k * h >= f.time:
                ua[f.actuator - 1] *= 1 - f.severity
        rn, _ = diag.step(y, u)
        R.append(rn)
        x = Ad @ x + Bd @ np.concatenate([ua, [1.0]])
    return np.array(R)


def _joint_linear_run(faulty, T=2.0, h=1e-3, t_fault=0.5):
    """Linear plant and continuous-time generators integrated *jointly* and exactly.

    State ``[x; w_1; w_2; w_3]`` with piecewise-constant commanded and applied torques:
    no sampling of y, so the decoupling of the design shows up exactly (round-off).
    """
    d = fdi.design()
    lm = d.model
    n = 6
    gens = d.generators
    N = n + sum(g.order for g in gens)
    Acl = np.zeros((N, N))
    Bcl = np.zeros((N, 7))                   # inputs: applied u (3), commanded u (3), 1
    Acl[:n, :n] = lm.A
    Bcl[:n, :3] = lm.B
    Bcl[:n, 6] = lm.c
    o = n
    for g in gens:
        q = g.order
        Acl[o:o + q, o:o + q] = g.F
        Acl[o:o + q, :n] = -g.E @ lm.C
        Bcl[o:o + q, 3:6] = g.G
        Bcl[o:o + q, 6] = g.Pc
        o += q
    Z = np.zeros((N + 7, N + 7))
    Z[:N, :N], Z[:N, N:] = Acl, Bcl
    Phi = la.expm(Z * h)
    Ad, Bd = Phi[:N, :N], Phi[:N, N:]
    z = np.concatenate([lm.x0] + [g.P @ lm.x0 for g in gens])
    R = []
    for k in range(int(round(T / h))):
        u = lm.u0.copy()
        ua = u.copy()
        if k * h >= t_fault:
            for a in faulty:
                ua[a - 1] = 0.0
        x, o, r = z[:n], n, []
        for g in gens:
            r.append(np.linalg.norm(g.M @ z[o:o + g.order] - g.H @ lm.C @ x))
            o += g.order
        R.append(r)
        z = Ad @ z + Bd @ np.concatenate([ua, u, [1.0]])
    return np.array(R)


@pytest.mark.parametrize("faulty", [(1,), (2,), (3,), (1, 2), (2, 3), (1, 3)])
def test_linear_plant_decoupling_is_exact(faulty):
    R = _joint_linear_run(faulty)
    for i in range(3):
        if i + 1 in faulty:
            assert R[-1, i] > 1e-3
        else:
            assert R[:, i].max() < 1e-12   # round-off: the healthy residual does not see the fault at all


def test_sampled_filters_on_linear_plant():
    """With y sampled and held (ZOH), the filters see the plant only at the samples: the healthy
    residual moves by O(h), far below the noise level, and halves with h."""
    base = {h: _linear_plant_run([], h=h) for h in (1e-3, 5e-4)}
    coupling = {}
    for h in (1e-3, 5e-4):
        R = _linear_plant_run([Fault(1, 1.0), Fault(2, 1.0)], h=h)
        coupling[h] = np.abs(R[:, 2] - base[h][:, 2]).max() / R[-1, 0]
        assert R[:, 2].max() < 8e-4 / 20 < R[-1, 0]
    assert coupling[1e-3] < 1e-2
    assert 1.7 < coupling[1e-3] / coupling[5e-4] < 2.3


def test_linear_plant_healthy_residual_stays_at_noise_level():
    ff = _linear_plant_run([], noise=1e-6)
    R = _linear_plant_run([Fault(1, 1.0), Fault(2, 1.0)], noise=1e-6)
    assert R[:, 2].max() < 1.1 * ff[:, 2].max()
    assert R[:, 2].max() < 8e-4 < R[-1, 0]


def test_calibration_from_fault_free_run():
    res = simulate(Scenario(duration=20.0, seed=4))
    cal = calibrate_threshold(res.rnorm, k_rms=4.0, margin=1.5, skip=0.1, h=1e-3)
    peak = max(res.summary["peak_pre_fault"])
    assert cal["threshold_peak"] == pytest.approx(1.5 * peak, rel=1e-9)
    assert cal["threshold_rms"] < cal["threshold_peak"]
    assert cal["threshold"] < 8e-4
    with pytest.raises(fdi.ScenarioError, match="finite"):
        calibrate_threshold(np.array([[np.nan, 1, 1]]))


def test_summary_bookkeeping():
    faults = (Fault(1, 10.0), Fault(2, 10.0))
    s = summarize([10.02, None, 5.0], faults, stopped=True)
    assert s["false_alarms"] == [3] and s["missed"] == [2] and not s["isolated"]
    assert s["isolation_delay"] is None and s["detection_delay"] == pytest.approx(0.02)
    s = summarize([10.02, 10.03, 10.5], faults, stopped=True, wrong_flag_horizon=1.0)
    assert s["isolated"] and s["isolation_delay"] == pytest.approx(0.03)
    assert s["wrong_flags"] == {"3": 10.5} and s["wrong_flags_within"] == {"3": 10.5}
    s = summarize([None, 3.0, None], (), stopped=False)
    assert s["false_alarms"] == [2] and s["fault_time"] is None


def test_threshold_grid_crossings_match_latches():
    sc = Scenario(faults=parse_faults("2", 2.0), duration=3.0, stop=False)
    grid = np.array([1e-4, 3e-4, 8e-4, 2e-3])
    out = run_kernel(sc, record=True, grid=grid)
    for g, thr in enumerate(grid):
        for i in range(3):
            above = np.nonzero(out["rnorm"][:, i] > thr)[0]
            assert out["cross"][i, g] == (above[0] if above.size else -1)
    assert out["cross"][1, 2] == out["latch"][1]


@pytest.mark.parametrize("kw,msg", [
    (dict(faults=(Fault(1, 40.0),)), "fault time of actuator 1 is 40.0 s, beyond the duration 35.0 s"),
    (dict(window=-0.1), "window must be greater than 0"),
    (dict(threshold=float("nan")), "threshold must be a finite number"),
    (dict(seed=-1), "seed must be a non-negative integer"),
    (dict(duration=0.0), "duration must be greater than 0"),
])
def test_scenario_errors(kw, msg):
    with pytest.raises(fdi.ScenarioError, match=msg):
        Scenario(**kw)


@pytest.mark.parametrize("args,msg", [
    (dict(actuator=4), "fault actuator must be 1, 2 or 3; got 4"),
    (dict(actuator=1, severity=1.5), r"severity of actuator 1 must be in \(0.0, 1.0\]; got 1.5"),
    (dict(actuator=2, severity=0.0), r"severity of actuator 2 must be in \(0.0, 1.0\]; got 0.0"),
    (dict(actuator=1, time=-1.0), "fault time of actuator 1 must be at least 0.0"),
])
def test_fault_errors(args, msg):
    with pytest.raises(fdi.ScenarioError, match=msg):
        Fault(**args)


def test_parse_faults_errors():
    assert parse_faults("none") == () and [f.actuator for f in parse_faults("1,3")] == [1, 3]
    with pytest.raises(fdi.ScenarioError, match="'x' is not an actuator number"):
        parse_faults("1,x")
    with pytest.raises(fdi.ScenarioError, match="lists an actuator twice"):
        parse_faults("2,2")


def test_nan_measurement_in_online_diagnoser():
    d = fdi.design().discretize(1e-3)
    diag = OnlineDiagnoser(d, 0.1, 8e-4, np.zeros(6))
    diag.step(np.zeros(6), np.zeros(3))
    with pytest.raises(fdi.ScenarioError, match=r"measured output y at sample 1 is not finite: \[nan"):
        diag.step(np.array([np.nan, 0, 0, 0, 0, 0]), np.zeros(3))
    assert diag.k == 1   # nothing advanced; what was computed is kept


def test_footprint_bounds_what_a_run_allocates():
    """What Scenario.footprint promises, measured: without traces a run allocates nothing per sample (the noise
    is drawn in the loop: 10 times the duration, the same memory); with them, no more than the footprint says."""
    import tracemalloc
    sc = Scenario(faults=parse_faults("1", 50.0), duration=100.0)
    run_kernel(sc.with_(duration=1.0, faults=()), record=False)      # warm: the compiled kernel and the design
    simulate(sc.with_(duration=1.0, faults=()))
    tracemalloc.start()
    try:
        run_kernel(sc.with_(duration=10.0, faults=parse_faults("1", 5.0)), record=False)
        short = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        run_kernel(sc, record=False)
        quiet = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        res = simulate(sc)
        res.columns()
        loud = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    lean, full = sc.footprint(record=False), sc.footprint(record=True)
    assert lean["per_step"] == 0 and quiet <= lean["total"] + 2e6 and quiet <= short + 0.2e6   # 4.8 MB before
    assert loud <= full["total"] and loud > 5e6 + quiet                              # the traces: ~30 MB


def test_window_and_step_contradictions():
    with pytest.raises(fdi.ScenarioError, match=r"window 0.0005 s is shorter than the step h 0.001 s"):
        Scenario(window=5e-4)
    with pytest.raises(fdi.ScenarioError, match=r"step h 0.5 s is longer than the duration 0.2 s"):
        Scenario(duration=0.2, h=0.5, window=0.5)
    assert Scenario(window=1e-3).footprint()["buffers"] == 3 * 1 * 6 * 8

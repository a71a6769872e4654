"""Fault size after the flag (fdi.severity): estimate, interval, onset, excitation, and the paths that carry it."""

import json

import numpy as np
import pytest

from fdi.decoupling import MovingOnlineDiagnoser
from fdi.evaluation import OnlineDiagnoser
from fdi.exceptions import ScenarioError
from fdi.severity import estimate_severity
from fdi.simulation import Scenario, bank_arrays, parse_faults, simulate
from fdi.trajectory import FigureEight


def _diagnoser(sc):
    _, disc, arr = bank_arrays(sc)
    cls = MovingOnlineDiagnoser if arr["mode"] == "decoupled" else OnlineDiagnoser
    return cls(disc, sc.window, sc.threshold, sc.initial_state())


def test_the_interval_covers_the_true_size_at_its_level_over_seeds():
    """40 seeds of a 50 % fault of wheel 2 on a figure eight (the body-frame bank), onsets spread over a sample
    period: the 95 % interval covers rho in at least 36 (39 measured), and the errors scaled by the stated
    half-width / 1.96 have a spread near 1 (0.82 measured: the model floor widens the noise's interval)."""
    covered, z = 0, []
    for seed in range(40):
        sc = Scenario(faults=parse_faults("2", 5.0 + 0.0137 * seed, severity=0.5), duration=7.0, seed=100 + seed,
                      scheme="decoupled", trajectory=FigureEight(0.3, 0.04))
        e = simulate(sc).summary["severity"]["2"]
        covered += e["low"] <= 0.5 <= e["high"]
        z.append((e["estimate"] - 0.5) / ((e["high"] - e["low"]) / 2 / 1.96))
        assert e["excited"] and abs(e["onset"] - sc.faults[0].time) < 0.01
    assert covered >= 36, covered
    assert 0.7 < np.std(z) < 1.3, np.std(z)


@pytest.mark.parametrize("scheme,trajectory", [("fixed", None), ("decoupled", FigureEight(0.3, 0.04))])
@pytest.mark.parametrize("wheels,rho", [("1", 1.0), ("2", 0.3), ("3", 0.6), ("1,3", 0.5), ("2,3", 1.0), ("1,2", 0.4)])
def test_every_flagged_wheel_is_sized(scheme, trajectory, wheels, rho):
    """Single and concurrent faults, complete and partial, on every wheel, both schemes: each flagged wheel gets
    its size within 0.03 and an interval no wider than +-0.05 (the paper's point, and a figure eight for the body-frame
    bank); wheels not flagged get none."""
    sc = Scenario(faults=parse_faults(wheels, 3.0, severity=rho), duration=4.5, seed=7, scheme=scheme,
                  trajectory=trajectory)
    res = simulate(sc)
    sev = res.summary["severity"]
    flagged = {str(i + 1) for i, k in enumerate(res.latch_steps) if k is not None}
    assert set(sev) == flagged and flagged >= set(wheels.split(","))
    for w in wheels.split(","):
        e = sev[w]
        assert abs(e["estimate"] - rho) < 0.03, (w, e)
        assert e["high"] - e["low"] < 0.1 and e["low"] <= e["estimate"] <= e["high"], e
        assert e["excited"] and e["level"] == 0.95 and e["window"][0] == e["onset"]


def test_without_noise_the_estimate_is_the_true_size():
    """No noise: the body-frame bank on a figure eight sizes a 70 % fault within 0.3 % (what is left is the
    sampled known input); the interval is then the model floor alone, +-0.5 % of the estimate, and covers it."""
    from fdi.severity import MODEL_FLOOR
    sc = Scenario(faults=parse_faults("3", 2.0, severity=0.7), duration=3.0, noise_variance=0.0, scheme="decoupled",
                  trajectory=FigureEight(0.3, 0.04))
    e = simulate(sc).summary["severity"]["3"]
    assert abs(e["estimate"] - 0.7) < 0.003 and e["low"] <= 0.7 <= e["high"]
    assert e["high"] - e["low"] == pytest.approx(2 * MODEL_FLOOR * e["estimate"], rel=0.05)


def test_a_wheel_that_carried_too_little_torque_is_said_so():
    sc = Scenario(faults=parse_faults("2", 3.0, severity=0.5), duration=3.5, seed=2)
    res = simulate(sc)
    diag = _diagnoser(sc)
    short = estimate_severity(diag, res.y, res.u_cmd, res.latch_steps, sc.h, search=0.002, horizon=0.002)
    e = short[2]
    assert not e.excited and "wheel 2 carried too little torque" in e.reason and e.high - e.low > 0.3
    assert "reason" in e.as_dict() and "reason" not in res.summary["severity"]["2"]
    quiet = res.u_cmd.copy()
    quiet[:, 1] = 0.0
    none = estimate_severity(diag, res.y, quiet, res.latch_steps, sc.h)[2]
    assert not none.excited and "carried no torque" in none.reason and np.isnan(none.estimate)


def test_bad_records_are_refused_with_the_reason():
    sc = Scenario(faults=parse_faults("2", 0.3), duration=0.6)
    res = simulate(sc)
    diag = _diagnoser(sc)
    with pytest.raises(ScenarioError, match=r"severity: y must be \(N, p\) and u \(N, 3\) with the same N; got "
                                            r"\(600, 6\) and \(599, 3\)"):
        estimate_severity(diag, res.y, res.u_cmd[1:], res.latch_steps, sc.h)
    with pytest.raises(ScenarioError, match=r"severity: level must be in \(0, 1\); got 1.5"):
        estimate_severity(diag, res.y, res.u_cmd, res.latch_steps, sc.h, level=1.5)


def test_fdi_diagnose_sizes_the_fault_as_fdi_simulate_does(tmp_path):
    """The chain a user runs: `fdi simulate` writes run.csv, `fdi diagnose` reads it back: the same severity."""
    from fdi.cli import main
    sim, diag = tmp_path / "sim", tmp_path / "diag"
    assert main(["simulate", "--faults", "2", "--severity", "0.6", "--fault-time", "3", "--duration", "4",
                 "--trajectory", "figure8", "--no-plot", "--out", str(sim)]) == 0
    assert main(["diagnose", str(sim / "run.csv"), "--no-plot", "--out", str(diag)]) == 0
    a = json.loads((sim / "summary.json").read_text())["severity"]
    b = json.loads((diag / "summary.json").read_text())["severity"]
    assert set(a) == set(b) == {"2"}
    for key in ("estimate", "low", "high", "onset"):
        assert b["2"][key] == pytest.approx(a["2"][key], abs=1e-6), key  # run.csv keeps 12 digits
    assert abs(a["2"]["estimate"] - 0.6) < 0.02


def test_the_estimate_over_time_uses_only_the_data_so_far_and_ends_at_the_summary(tmp_path):
    """Each point of severity_over_time is estimate_severity on the record cut at its window's end; the last is
    the summary's; fdi simulate draws them in severity.png (and the switch of --on-fault in path.png)."""
    from fdi.cli import main
    from fdi.severity import severity_over_time
    sc = Scenario(faults=parse_faults("1", 3.0, severity=0.4), duration=4.5, seed=5, trajectory=FigureEight(0.3, 0.04),
                  on_fault="compensate")
    res = simulate(sc)
    diag = _diagnoser(sc)
    series = severity_over_time(diag, res.y, res.u_cmd, res.latch_steps, sc.h, points=6)[1]
    assert len(series) == 6 and [e.window[1] for e in series] == sorted(e.window[1] for e in series)
    for e in series[::2]:
        kb = round(e.window[1] / sc.h) + 1
        cut = estimate_severity(diag, res.y[:kb], res.u_cmd[:kb], res.latch_steps, sc.h)[1]
        assert cut.estimate == pytest.approx(e.estimate, abs=1e-12) and cut.low == pytest.approx(e.low, abs=1e-12)
    assert series[-1].as_dict() == res.summary["severity"]["1"]
    assert main(["simulate", "--trajectory", "figure8", "--faults", "1", "--severity", "0.4", "--fault-time", "3",
                 "--duration", "4.5", "--on-fault", "compensate", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "severity.png").stat().st_size > 10_000 and (tmp_path / "path.png").exists()


@pytest.mark.parametrize("scheme,trajectory,wheels,rho,t_fault",
                         [("fixed", None, "2", 0.4, 5.0), ("decoupled", FigureEight(0.3, 0.04), "1,3", 0.6, 7.5),
                          ("decoupled", FigureEight(0.3, 0.04), "3", 1.0, 1.2)])
def test_online_estimates_are_the_recorded_runs_estimates(scheme, trajectory, wheels, rho, t_fault):
    """OnlineSeverity run beside a diagnoser fed the record sample by sample (as an FMU is) gives, at each window
    end, what severity_over_time gives from the whole record, to 1e-9 (1e-15 measured), a fault 1.2 s after the start
    too (the record's replay starts its filters from the measured state, the running diagnoser from x0)."""
    from fdi.severity import OnlineSeverity, severity_over_time
    sc = Scenario(faults=parse_faults(wheels, t_fault, severity=rho), duration=t_fault + 1.5, seed=3, scheme=scheme,
                  trajectory=trajectory)
    res = simulate(sc)
    ref = severity_over_time(_diagnoser(sc), res.y, res.u_cmd, res.latch_steps, sc.h, points=10)
    diag = _diagnoser(sc)
    online = OnlineSeverity(diag)
    seen = {w: [] for w in ref}
    for k in range(res.y.shape[0]):
        if k:
            diag.advance(res.y[k - 1], res.u_cmd[k - 1])
        diag.evaluate(res.y[k])
        for w in online.record(res.u_cmd[k - 1] if k else np.zeros(3)):
            seen[w].append(online.estimates[w])
    assert diag.latch_steps == list(res.latch_steps)
    for w, ests in ref.items():
        assert len(seen[w]) == len(ests) == 10
        for a, b in zip(seen[w], ests):
            assert a.window == pytest.approx(b.window, abs=1e-12) and a.onset == pytest.approx(b.onset, abs=1e-12)
            assert a.excited == b.excited
            for f in ("estimate", "low", "high"):
                assert getattr(a, f) == pytest.approx(getattr(b, f), abs=1e-9), (w, f)

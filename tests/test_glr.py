"""The window-limited GLR rule (``evaluation="glr"``, docs/theory.md §3.12): its definition, both engines, the
refusals, the command line and the campaign setting."""

import json

import numpy as np
import pytest
from scipy.signal import dlsim

from fdi.cli import main
from fdi.evaluation import Fault, WindowGLR, glr_weights
from fdi.exceptions import ScenarioError
from fdi.severity import residual_covariance, window_covariance
from fdi.simulation import Scenario, bank_arrays, simulate
from fdi.studies.campaign import parse_campaign, scenario_from_params
from fdi.studies.campaign_stats import rule_grid

CIRCLE = {"name": "circle", "radius": 0.3, "speed": 0.05}


def test_statistic_is_the_largest_weighed_window_sum():
    """g_k = max over n = 1..L of s_n' V_n^-1 s_n, s_n the sum of the last n residuals (zero before the first)."""
    rng = np.random.default_rng(4)
    m, L = 4, 7
    V = np.empty((L, m, m))
    for n in range(L):
        A = rng.normal(size=(m, m))
        V[n] = A @ A.T + m * np.eye(m)
    glr = WindowGLR(np.linalg.inv(np.linalg.cholesky(V)))
    R = rng.normal(size=(20, m))
    Rz = np.vstack([np.zeros((L, m)), R])
    for k in range(R.shape[0]):
        got = glr.update(R[k])
        sums = np.cumsum(Rz[k + 1:k + L + 1][::-1], axis=0)         # s_1, ..., s_L
        want = max(sums[n] @ np.linalg.solve(V[n], sums[n]) for n in range(L))
        assert got == pytest.approx(want, rel=1e-12)


def test_window_covariance_is_the_noise_response_of_the_generator():
    """V_n = Var(sum of the last n residuals) of the generator driven by white output noise: against 400,000 samples
    of its own noise response (to 5 % of the largest entry, n = 1 and 40); U_n V_n U_n' = I / s^2."""
    _, disc, _ = bank_arrays(Scenario())
    g = disc[0]
    V = window_covariance(g, 40)
    np.testing.assert_allclose(V[0], residual_covariance(g), rtol=1e-14)
    U = glr_weights(disc, 4e-6, 40)[0]
    for n in (0, 39):
        np.testing.assert_allclose(U[n] @ (4e-6 * V[n]) @ U[n].T, np.eye(4), atol=1e-9)
    p = g.H.shape[1]
    noise = np.random.default_rng(1).normal(size=(400_000, p))
    _, R, _ = dlsim((g.Ad, g.Bd[:, :p], g.M, -g.H, 1.0), noise)   # e+ = Ad e + Bz v, r = M e - H v
    R = R[200:]
    for n in (1, 40):
        S = np.cumsum(R, axis=0)
        sums = S[n:] - S[:-n]
        emp = sums.T @ sums / sums.shape[0]
        assert np.abs(emp - V[n - 1]).max() < 0.05 * np.abs(V[n - 1]).max(), n


@pytest.mark.parametrize("kw", [
    dict(faults=(Fault(1, 1.0, 0.6), Fault(3, 1.2)), stop_delay=0.05),
    dict(trajectory=CIRCLE, faults=(Fault(2, 0.8, 0.5),)),
    dict(trajectory=CIRCLE, scheme="fixed", faults=(Fault(3, 0.8),), glr_window=0.05),
], ids=["fixed, paper point, concurrent", "decoupled, circle, 50 %", "fixed, circle, short window"])
def test_compiled_engine_equals_reference(kw):
    """The same latch steps, stop and summary; the statistic to 1e-12 relative (the kernel is the same code)."""
    sc = Scenario(duration=1.6, seed=5, evaluation="glr", glr_threshold=40.0, **kw)
    a, b = simulate(sc), simulate(sc, engine="reference")
    assert a.latch_steps == b.latch_steps and a.stop_step == b.stop_step
    assert any(k is not None for k in a.latch_steps)
    np.testing.assert_allclose(a.rnorm, b.rnorm, rtol=1e-12, atol=0)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    assert a.summary["latch_times"] == b.summary["latch_times"]


def test_moving_average_stays_the_default_and_unchanged():
    sc = Scenario(faults=(Fault(2, 0.6),), duration=1.2, seed=2)
    assert sc.evaluation == "ma" and sc.detection_threshold == sc.threshold
    a, b = simulate(sc), simulate(sc.with_(glr_window=0.3, glr_threshold=10.0))   # GLR settings unused by the MA
    np.testing.assert_array_equal(a.rnorm, b.rnorm)
    assert a.latch_steps == b.latch_steps
    g = simulate(sc.with_(evaluation="glr"))
    assert g.scenario.detection_threshold == g.scenario.glr_threshold
    assert not np.array_equal(a.rnorm, g.rnorm)


@pytest.mark.parametrize("kw, msg", [
    (dict(evaluation="cusum"), "evaluation must be one of ma, glr; got 'cusum'"),
    (dict(evaluation="glr", glr_threshold=-1.0), "glr_threshold"),
    (dict(evaluation="glr", glr_window=0.0), "glr_window"),
    (dict(evaluation="glr", glr_window=1e-4), "glr_window 0.0001 s is outside [step h 0.001 s"),
    (dict(evaluation="glr", noise_variance=0.0), "needs a positive noise variance; got 0"),
    (dict(evaluation="glr", sensor_isolation=True), "evaluation 'glr' with sensor isolation is not supported yet"),
])
def test_bad_settings_are_refused_in_one_line(kw, msg):
    with pytest.raises(ScenarioError) as err:
        Scenario(duration=2.0, **kw)
    assert msg in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("args, msg", [
    (["--evaluation", "glr", "--glr-threshold", "0"], "--glr-threshold must be positive; got 0.0"),
    (["--evaluation", "glr", "--glr-window", "50"], "--glr-window must be from --step to --duration [s]; got 50.0"),
    (["--evaluation", "glr", "--noise-variance", "0"], "expected a positive --noise-variance, got 0"),
])
def test_simulate_refuses_bad_rule_options(args, msg, capsys):
    assert main(["simulate", "--duration", "35", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]


def test_simulate_refuses_an_unknown_rule(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--evaluation", "cusum"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "argument --evaluation: invalid choice: 'cusum'" in err[0]


def test_simulate_runs_the_glr(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--faults", "1", "--fault-time", "1.0", "--duration", "1.5", "--evaluation", "glr",
                 "--glr-threshold", "50", "--no-plot", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"]["evaluation"] == "glr" and s["scenario"]["glr_threshold"] == 50.0
    assert s["isolated"] and 0.0 < s["isolation_delay"] < 0.05


def test_campaign_setting_and_its_grid():
    """``evaluation`` is a campaign setting; left at its default it leaves the run ids as they were; a GLR run's
    trade-off grid is the campaign's scaled to its threshold."""
    text = "[base]\nduration = 2.0\nfault_time = 1.0\n[grid]\nfaults = ['none', '1']\n"
    plain = parse_campaign(text)
    same = parse_campaign(text + "evaluation = ['ma']\n")
    assert [r.id for r in plain.runs] == [r.id for r in same.runs]
    camp = parse_campaign(text.replace("[base]\n", "[base]\nevaluation = 'glr'\nglr_threshold = 45.0\n"))
    assert not {r.id for r in camp.runs} & {r.id for r in plain.runs}
    sc = scenario_from_params(camp.runs[1].params)
    assert sc.evaluation == "glr" and sc.glr_threshold == 45.0
    grid = rule_grid(camp.thresholds, camp.runs[1].params)
    assert 45.0 in grid and len(grid) == len(camp.thresholds)
    assert rule_grid(camp.thresholds, plain.runs[1].params) == camp.thresholds
    with pytest.raises(Exception, match=r"glr_window = 5.0 \(base.glr_window\) is outside"):
        parse_campaign(text.replace("[base]\n", "[base]\nevaluation = 'glr'\nglr_window = 5.0\n"))

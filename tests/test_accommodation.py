"""After the flag, the robot carrying on (fdi.accommodation): compensate, limp, the controlled stop and its reason."""

import numpy as np
import pytest

from fdi.accommodation import COMPENSABLE, limp_command
from fdi.exceptions import ScenarioError
from fdi.model import RobotParams
from fdi.simulation import TRACK_TOL, Scenario, parse_faults, simulate
from fdi.trajectory import Circle, FigureEight, Line, Recorded

T = np.linspace(0.0, 24.0, 49)
PATHS = {"line": Line(0.02), "circle": Circle(0.3, 0.03), "figure8": FigureEight(0.3, 0.03),
         "recorded": Recorded(T, 0.3 * np.sin(0.2 * T), 0.01 * T, 0.2 * np.sin(0.1 * T))}


def _run(path, wheel, rho, mode, **kw):
    sc = Scenario(faults=parse_faults(str(wheel), 6.0, severity=rho), duration=20.0, seed=wheel,
                  trajectory=PATHS[path], on_fault=mode, **kw)
    return simulate(sc).summary


@pytest.mark.parametrize("path", sorted(PATHS))
@pytest.mark.parametrize("wheel", [1, 2, 3])
def test_compensate_finishes_the_path_with_a_partial_fault_and_stops_with_the_reason_on_a_complete_one(path, wheel):
    s = _run(path, wheel, 0.5, "compensate")
    a, tr = s["accommodation"], s["tracking"]
    assert a["action"] == "compensate" and a["reason"] == "" and set(a["rho"]) == {str(wheel)}
    assert abs(a["rho"][str(wheel)] - 0.5) < 0.05, a
    assert tr["completed"] and tr["final_error"] < 0.02 and not s["stopped"], tr
    stopped = _run(path, wheel, 0.5, "stop")["tracking"]
    assert not stopped["completed"] and stopped["final_error"] > 5 * tr["final_error"]
    s = _run(path, wheel, 1.0, "compensate")
    a = s["accommodation"]
    assert a["action"] == "stop" and s["stopped"] and not s["tracking"]["completed"]
    assert a["rho"][str(wheel)] >= COMPENSABLE
    assert a["reason"].startswith(f"wheel {wheel} lost ") and "--on-fault limp releases it" in a["reason"]


@pytest.mark.parametrize("path", sorted(PATHS))
@pytest.mark.parametrize("wheel", [1, 2, 3])
@pytest.mark.parametrize("rho", [0.5, 1.0])
def test_limp_finishes_the_path_on_two_wheels(path, wheel, rho):
    s = _run(path, wheel, rho, "limp")
    a, tr = s["accommodation"], s["tracking"]
    assert a["action"] == "limp" and a["reason"] == "" and a["switch_time"] == pytest.approx(
        s["latch_times"][str(wheel)] + 0.2, abs=1.5e-3)
    assert tr["completed"] and tr["final_error"] < 0.01 and not s["stopped"], tr
    assert tr["max_error_after_fault"] < 0.05, tr


def test_limp_with_two_wheels_flagged_and_a_wheel_flagged_after_the_switch_stop_with_the_reason():
    sc = Scenario(faults=parse_faults("1,3", 6.0, severity=1.0), duration=10.0, trajectory=PATHS["figure8"],
                  on_fault="limp")
    s = simulate(sc).summary
    assert s["accommodation"]["action"] == "stop" and s["stopped"]
    assert s["accommodation"]["reason"] == "2 wheels flagged: the remaining wheel cannot steer the robot"
    from fdi.evaluation import Fault
    sc = Scenario(faults=(Fault(2, 6.0, 0.5), Fault(1, 12.0, 1.0)), duration=16.0, trajectory=PATHS["figure8"],
                  on_fault="compensate")
    s = simulate(sc).summary
    a = s["accommodation"]
    assert s["stopped"] and a["reason"] == "wheel 1 was flagged after the accommodation"
    assert s["stop_time"] == pytest.approx(s["latch_times"]["1"], abs=1e-9)


@pytest.mark.parametrize("mode,wheels,rho", [("compensate", "2", 0.5), ("limp", "1", 1.0), ("limp", "1,3", 0.5),
                                              ("compensate", "3", 1.0)])
def test_both_engines_carry_on_alike(mode, wheels, rho):
    sc = Scenario(faults=parse_faults(wheels, 2.0, severity=rho), duration=4.0, trajectory=FigureEight(0.3, 0.04),
                  on_fault=mode, seed=3)
    a, b = simulate(sc), simulate(sc, engine="reference")
    assert a.latch_steps == b.latch_steps and a.stop_step == b.stop_step
    x, y = a.summary["accommodation"], b.summary["accommodation"]
    assert (x["action"], x["reason"], x["switch_time"]) == (y["action"], y["reason"], y["switch_time"])
    assert set(x["rho"]) == set(y["rho"]) and all(abs(x["rho"][w] - y["rho"][w]) < 1e-12 for w in x["rho"])
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dead", [0, 1, 2])
def test_the_limp_command_gives_the_requested_plane_acceleration_with_the_wheel_released(dead):
    """Independent check on the equations of motion: the torques of limp_command, through the model's own
    accelerations, give the (X, Y) acceleration the PD law asks for at random states; the released wheel gets 0."""
    coef = RobotParams().coefficients().as_array()
    a1, a2, a4 = coef[:3]
    rng = np.random.default_rng(dead)
    kp, kd = np.array([16.0, 16.0, 16.0]), np.array([3.0, 3.0, 3.0])
    for _ in range(50):
        y = rng.normal(0, 0.3, 6)
        ref = rng.normal(0, 0.3, 6)
        u = np.zeros(3)
        limp_command(coef, y, ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], kp, kd, 1e9, dead, u)
        assert u[dead] == 0.0
        phi, vx, vy, vp = y[2], y[3], y[4], y[5]
        U1, U2 = u[0] + u[1] - 2 * u[2], u[0] - u[1]
        ax = a2 * vx - a4 * vy * vp - a1 * np.cos(phi) * U1 - np.sqrt(3) * a1 * np.sin(phi) * U2
        ay = a4 * vx * vp + a2 * vy - a1 * np.sin(phi) * U1 + np.sqrt(3) * a1 * np.cos(phi) * U2
        # what was asked: ref acc + PD, with the drift cancelled at the reference velocity
        want_x = ref[4] + kd[0] * (ref[2] - vx) + kp[0] * (ref[0] - y[0])
        want_y = ref[5] + kd[1] * (ref[3] - vy) + kp[1] * (ref[1] - y[1])
        drift_x = (a2 * ref[2] - a4 * ref[3] * vp) - (a2 * vx - a4 * vy * vp)
        drift_y = (a4 * ref[2] * vp + a2 * ref[3]) - (a4 * vx * vp + a2 * vy)
        assert ax == pytest.approx(want_x - drift_x, abs=1e-9) and ay == pytest.approx(want_y - drift_y, abs=1e-9)
    u = np.zeros(3)
    limp_command(coef, np.zeros(6), 10.0, 10.0, 0.0, 0.0, 0.0, 0.0, kp, kd, 0.2, dead, u)
    assert max(abs(u)) == pytest.approx(0.2) and u[dead] == 0.0  # within the limit, direction kept


def test_what_cannot_carry_on_is_refused_in_one_line():
    with pytest.raises(ScenarioError, match=r"on_fault must be one of stop, compensate, limp; got 'wait'"):
        Scenario(trajectory=Line(0.02), on_fault="wait")
    with pytest.raises(ScenarioError, match=r"on_fault 'limp' carries a robot on .* it needs a trajectory$"):
        Scenario(on_fault="limp")
    with pytest.raises(ScenarioError, match=r"needs a trajectory and the stop \(not --no-stop\)"):
        Scenario(trajectory=Line(0.02), on_fault="compensate", stop=False)


def test_tracking_summary_is_the_distance_to_the_reference():
    s = _run("line", 2, 0.5, "compensate")
    assert s["tracking"]["final_error"] <= TRACK_TOL
    fault_free = simulate(Scenario(duration=5.0, trajectory=Line(0.02), on_fault="limp")).summary
    assert fault_free["tracking"]["max_error_after_fault"] is None and fault_free["tracking"]["completed"]
    assert fault_free["accommodation"] == {"mode": "limp", "switch_time": None, "action": None, "rho": {},
                                           "reason": ""}


def test_the_online_size_is_the_posthoc_glr_on_the_same_window():
    """size_fault (loops, both engines) and fdi.severity's vectorised GLR are two writings of one estimator: on
    the same residuals, torques and onsets they give the same size."""
    from fdi.accommodation import size_fault
    from fdi.severity import _residuals, _size
    from fdi.simulation import _wheel_diagnoser
    sc = Scenario(faults=parse_faults("2", 2.0, severity=0.6), duration=3.0, trajectory=FigureEight(0.3, 0.04), seed=2)
    res = simulate(sc)
    diag = _wheel_diagnoser(sc)
    g = diag.generators[1]
    Z, V = diag.filter_rows(res.y, res.u_cmd)
    kl = res.latch_steps[1]
    ka, kb = kl - 500, kl + 200
    r = _residuals(g, Z, V, g.P @ diag._initial(diag.x0), kb)
    k0, rho, *_ = _size(g, 1, r, res.u_cmd[:, 1], ka, kl, kb)
    online = size_fault(g.Ad, g.Bd[:, g.H.shape[1] + 1], g.M, r[ka:kb], res.u_cmd[ka:kb, 1], kl - ka + 1)
    assert abs(online - 0.6) < 0.02 and online == pytest.approx(rho, rel=1e-9)

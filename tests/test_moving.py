"""A robot that moves: the engines with the decoupled scheme, the tracking controller and the stop.

Checked here: the compiled and the reference engines agree (figure-eight with the decoupled scheme, circle with
the fixed one, the paper's scenario); on a path where the model is linear (heading 0, no rotation) the decoupled
diagnoser gives today's residuals; no flag in 60 s with noise along every kind of trajectory; every single and
concurrent complete failure isolated during a straight run, a turn in place and a turn while moving, with no wrong
flag within 1 s; a wheel carrying no torque is not seen, a lightly loaded one is, and two loaded wheels failing
together are both isolated (the tracking law keeps their commands up); the stop modes; partial measurements
(decoupled works with phi, VX, VY, Vphi; the tracking controller needs all six states, and X, Y, phi alone is
refused); and the fixed scheme's false alarms on the same paths (the comparison)."""

import numpy as np
import pytest

from fdi.decoupling import body_state
from fdi.evaluation import Fault, TrackingSupervisor
from fdi.exceptions import DesignError, ScenarioError
from fdi.model import SQRT3, STATE_NAMES, OperatingPoint, RobotParams, U_to_torques
from fdi.simulation import Scenario, bank_arrays, paper_scenarios, parse_faults, run_kernel, simulate
from fdi.trajectory import (
    Circle,
    FigureEight,
    Line,
    Recorded,
    Spin,
    TrackingController,
    Waypoints,
    required_torques,
    sample_reference,
)

THRESHOLD = 8e-4
FAULT_SETS = ["1", "2", "3", "1,2", "1,3", "2,3"]
#: a square of straight runs with turns in place at the corners (tangent heading)
SQUARE = Waypoints([[0.0, 0.0], [0.6, 0.0], [0.6, 0.5], [0.0, 0.5]], 0.06, heading="tangent")
EIGHT = FigureEight(0.5, 0.06)


def _C(names):
    return np.eye(6)[[STATE_NAMES.index(s) for s in names]]


# ------------------------------------------------------------------------------------------ the two engines

def _assert_engines_equal(sc):
    a, b = simulate(sc), simulate(sc, engine="reference")
    assert a.latch_steps == b.latch_steps and a.stop_step == b.stop_step
    for name in ("x", "u_cmd", "u_applied", "rnorm"):
        fa, fb = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(fa, fb, rtol=1e-12, atol=1e-12 * np.abs(fb).max(), err_msg=name)
    skip = ("peak_pre_fault", "peak_post_fault")
    assert {k: v for k, v in a.summary.items() if k not in skip} == {k: v for k, v in b.summary.items() if k not in skip}
    for k in skip:
        np.testing.assert_allclose(a.summary[k], b.summary[k], rtol=1e-12)
    return a, b


def test_engines_agree_on_a_figure_eight_with_the_decoupled_scheme():
    sc = Scenario(trajectory=EIGHT, faults=(Fault(1, 3.0), Fault(3, 3.0, 0.5)), duration=4.5, seed=3)
    assert (sc.scheme, sc.stop_mode) == ("decoupled", "hold")
    a, b = _assert_engines_equal(sc)
    assert a.summary["isolated"] and a.stop_step is not None
    pos = sample_reference(EIGHT, sc.steps, sc.h)[0]
    np.testing.assert_array_equal(a.ref, pos)
    np.testing.assert_array_equal(b.ref, pos)
    # the hold: from the stop on, toward the pose measured at the stop sample
    k = a.stop_step
    ctl = TrackingController()
    ctl.stop(a.y[k])
    np.testing.assert_array_equal(ctl.command(a.y[k], None, None, None), a.u_cmd[k])


def test_engines_agree_on_a_circle_with_the_fixed_scheme_and_zero_torque_stop():
    sc = Scenario(trajectory=Circle(0.3, 0.04), scheme="fixed", stop_mode="zero-torque", faults=parse_faults("3", 2.0),
                  duration=3.0, seed=1)
    a, _ = _assert_engines_equal(sc)
    assert a.stop_step is not None and np.all(a.u_cmd[a.stop_step:] == 0.0) and np.all(a.u_cmd[:a.stop_step] != 0.0)


def test_engines_agree_on_the_paper_scenario():
    name, sc = paper_scenarios()[1]
    assert name == "fault 1" and sc.trajectory is None and sc.scheme == "fixed" and sc.stop_mode == "zero-torque"
    a, _ = _assert_engines_equal(sc.with_(duration=25.5))
    assert a.latch_steps == [25031, None, None] and a.ref is None          # docs/theory.md §5
    assert a.summary["trajectory"] is None and a.summary["scheme"] == "fixed"


def test_bank_arrays_of_each_scheme():
    fixed = bank_arrays(Scenario())
    moving = bank_arrays(Scenario(trajectory=EIGHT))
    assert fixed[2]["Bd"].shape == (3, 4, 6 + 4) and moving[2]["Bd"].shape == (3, 4, 6 + 9)
    assert (fixed[2]["mode"], moving[2]["mode"]) == ("fixed", "decoupled")
    assert fixed[2]["signals"].tolist() == [-1] * 6 and moving[2]["signals"].tolist() == [2, 3, 4, 5, 0, 1]
    assert moving[0].as_dict()["kind"] == "body-frame"
    x0 = EIGHT.initial_state()
    w0 = np.einsum("iqn,n->iq", moving[2]["P"], body_state(x0))
    for w, v in zip(w0, moving[0].initial_states(x0)):
        np.testing.assert_allclose(w, v, rtol=0, atol=1e-15)


def test_tracking_supervisor_refuses_bad_input():
    ref = sample_reference(EIGHT, 10, 1e-3)
    with pytest.raises(ScenarioError, match="stop mode must be one of hold, zero-torque; got 'brake'"):
        TrackingSupervisor(TrackingController(), ref, 1e-3, stop_mode="brake")
    sup = TrackingSupervisor(TrackingController(), ref, 1e-3)
    with pytest.raises(ScenarioError, match=r"sample 10 is outside the reference \(samples 0 .. 9\)"):
        sup.command(10, False, EIGHT.initial_state())


# --------------------------------------------------------------------- the decoupled scheme is today's, linearly

def test_decoupled_scheme_is_todays_bank_where_the_model_is_linear():
    """Heading 0 and no rotation: z = y, n = 0 and the body-frame bank is the bank designed at rest, so the
    two schemes give the same residuals (noise-free, bit for bit) until a failure makes the robot rotate."""
    line = Line(0.05, direction=0.7, heading=0.0)
    kw = dict(trajectory=line, point=OperatingPoint(0.0, 0.0, 0.0), duration=9.0, noise_variance=0.0,
              faults=parse_faults("1", 8.0))
    fixed, moving = simulate(Scenario(scheme="fixed", **kw)), simulate(Scenario(scheme="decoupled", **kw))
    kf = 8000
    assert np.abs(fixed.x[:kf, 2]).max() < 1e-15 and np.abs(fixed.x[:kf, 5]).max() < 1e-15
    np.testing.assert_allclose(moving.rnorm[:kf], fixed.rnorm[:kf], rtol=0, atol=1e-12 * fixed.rnorm[:kf].max())
    assert fixed.rnorm[:kf].max() < 0.05 * THRESHOLD                   # sampling error only
    assert fixed.summary["isolated"] and moving.summary["isolated"]
    assert abs(fixed.latch_steps[0] - moving.latch_steps[0]) <= 2


# --------------------------------------------------------------------------- fault-free along every trajectory

def _recorded_csv(path):
    t = np.linspace(0.0, 60.0, 61)
    path.write_text("t,X,Y,phi\n" + "".join(f"{a:.6f},{0.4 * np.sin(a / 10):.6f},{0.3 * np.sin(a / 15):.6f},"
                                            f"{0.05 * a:.6f}\n" for a in t))
    return Recorded.from_csv(path)


TRAJECTORY_KINDS = {
    "line heading 0": Line(0.06, direction=0.0, heading=0.0),
    "line heading 2 sideways": Line(0.05, direction=-1.0, heading=2.0),
    "line heading -2.5 tangent": Line(0.05, direction=-2.5, heading="tangent"),
    "line tangent + spin": Line(0.04, direction=1.0, heading="tangent", spin=0.1),
    "circle": Circle(0.3, 0.05),
    "circle clockwise fixed heading": Circle(0.4, 0.05, heading=1.0, clockwise=True),
    "figure8": FigureEight(0.5, 0.06),
    "spin": Spin(0.45),
    "spin clockwise": Spin(-0.3, heading=2.0),
    "waypoints": SQUARE,
    "recorded csv": None,
}


@pytest.mark.parametrize("kind", list(TRAJECTORY_KINDS))
def test_no_flag_in_60_s_along_every_trajectory(kind, tmp_path):
    traj = TRAJECTORY_KINDS[kind] or _recorded_csv(tmp_path / "rec.csv")
    res = simulate(Scenario(trajectory=traj, duration=60.0, seed=7))
    assert res.summary["false_alarms"] == [] and res.stop_step is None
    assert max(res.summary["peak_pre_fault"]) < 0.6 * THRESHOLD
    assert np.abs(res.x[:, :2] - res.ref[:, :2]).max() < 2e-3                 # it does follow the path


# ---------------------------------------------------------------------- failures on straight runs and in turns

def _straight_and_turn_times():
    t = np.arange(0.0, SQUARE.duration, 0.01)
    _, vel, _ = SQUARE.sample(t)
    cruise = np.hypot(vel[:, 0], vel[:, 1]) > 0.999 * SQUARE.speed
    turn = np.abs(vel[:, 2]) > 0.999 * SQUARE.turn_rate
    first_turn = t[turn][0]
    straight = t[cruise & (t < first_turn)]                 # the first straight run, along +X
    return float(straight[len(straight) // 2]), float(first_turn + 0.5)


STRAIGHT, TURN = _straight_and_turn_times()
#: on the figure eight, a moment of turning while moving where every wheel carries at least 0.15 N m
EIGHT_TURN = 47.58


@pytest.mark.parametrize("faults", FAULT_SETS)
@pytest.mark.parametrize("where", ["straight", "turn in place", "turn while moving"])
def test_complete_failures_isolated_on_straight_runs_and_in_turns(where, faults):
    traj, t_f = {"straight": (SQUARE, STRAIGHT), "turn in place": (SQUARE, TURN),
                 "turn while moving": (EIGHT, EIGHT_TURN)}[where]
    _, vel, _ = traj.sample([t_f])
    if where == "straight":
        assert abs(vel[0, 2]) < 1e-12 and np.hypot(vel[0, 0], vel[0, 1]) > 0.05
    else:
        assert abs(vel[0, 2]) > 0.25
    assert np.abs(required_torques(traj, [t_f])).min() > 0.1
    s = simulate(Scenario(trajectory=traj, faults=parse_faults(faults, t_f), duration=t_f + 1.5, seed=4)).summary
    assert s["isolated"] and s["false_alarms"] == [] and s["wrong_flags_within"] == {}, s
    assert s["isolation_delay"] < 0.06 and s["stopped"]


def test_a_wheel_without_torque_cannot_be_seen():
    """The limit of any diagnoser that compares commanded and delivered torque: on a straight run at 0.05 m/s along
    30 degrees at heading 0, wheel 1 carries no torque at all (it rolls along), so its failure changes nothing and is
    never detected; wheel 3 carries 0.21 N m and is isolated at once."""
    line = Line(0.05, direction=np.pi / 6, heading=0.0)
    tau = required_torques(line, [10.0])[0]
    assert abs(tau[0]) < 1e-12 and tau[2] > 0.2
    miss = simulate(Scenario(trajectory=line, faults=parse_faults("1", 10.0), duration=20.0, seed=5)).summary
    hit = simulate(Scenario(trajectory=line, faults=parse_faults("3", 10.0), duration=11.5, seed=5)).summary
    assert miss["missed"] == [1] and miss["false_alarms"] == []
    assert hit["isolated"] and hit["isolation_delay"] < 0.02


def test_a_lightly_loaded_wheel_is_seen():
    """On a circle at 0.05 m/s facing the direction of travel, wheels 1 and 2 carry 0.012 N m each (translation and
    rotation cancel on them).  The tracking law keeps a failed wheel's command at its feedforward value, and as the
    robot falls behind the correction adds to it, so wheel 1's failure is isolated within 0.1 s (measured 71-96 ms
    over seeds 0-4).  With the drift cancelled at the measured velocity (the law before) its command fell to a fifth
    of that within 25 ms and the failure was missed."""
    c = Circle(0.3, 0.05)
    tau = required_torques(c, [10.0])[0]
    assert abs(tau[0]) < 0.02 and abs(tau[1]) < 0.02 and tau[2] > 0.35
    for seed in (5, 6):
        s = simulate(Scenario(trajectory=c, faults=parse_faults("1", 10.0), duration=11.5, seed=seed)).summary
        assert s["isolated"] and s["wrong_flags_within"] == {} and s["isolation_delay"] < 0.15, s


def test_two_loaded_wheels_failing_together_are_both_isolated():
    """The campaign's half-isolated concurrent failures (docs/moving.md §4), made deterministic: a straight run at
    0.05 m/s along 45 degrees at heading 0 loads wheels 1 and 3 with 0.064 and 0.175 N m, and both fail at 10 s.
    With the drift cancelled at the measured velocity the feedback took both commands down (to 0.004 and 0.033 N m
    within 30 ms) and only flag 3 latched, on every seed.  Cancelled at the reference velocity, the commands of the
    failed wheels stay at their feedforward values and then grow as the robot falls behind: both flags latch,
    within 26 ms."""
    line = Line(0.05, direction=np.pi / 4, heading=0.0)
    tau = required_torques(line, [10.0])[0]
    np.testing.assert_allclose(tau, [0.0642, -0.2394, 0.1753], atol=1e-4)
    k_f = 10000
    for seed in range(3):
        res = simulate(Scenario(trajectory=line, faults=parse_faults("1,3", 10.0), duration=11.5, seed=seed))
        s = res.summary
        assert s["isolated"] and s["wrong_flags_within"] == {} and s["false_alarms"] == [], s
        assert s["latch_times"]["2"] is None and s["isolation_delay"] < 0.04 and s["stopped"]
        # the failed wheels' commands, averaged over 10 ms (the torque noise is 0.018 N m rms), do not drop
        u = res.u_cmd[k_f:k_f + 100].reshape(10, 10, 3).mean(axis=1)
        assert np.all(u[:, 0] > 0.9 * tau[0]) and np.all(u[:, 2] > 0.9 * tau[2])


# ------------------------------------------------------------------------------------------------------ stops

def test_hold_brings_the_robot_to_rest_near_the_stop_pose():
    sc = Scenario(trajectory=EIGHT, faults=parse_faults("2", 10.0), duration=16.0, seed=2)
    res = simulate(sc)
    k = res.stop_step
    assert res.summary["isolated"] and k is not None
    # at rest, shaken by the torque noise: 0.9e-3 m/s, rad/s rms measured over seeds 2-5 (0.4-0.6e-3 with the drift
    # cancelled at the measured velocity and kp = 16; the pose noise now enters through kp = 141, 292), so 2e-3
    assert np.sqrt(np.mean(res.x[-1000:, 3:] ** 2)) < 2e-3
    assert np.hypot(*(res.x[-1, :2] - res.y[k, :2])) < 5e-3                           # near the hold pose
    zero = simulate(sc.with_(stop_mode="zero-torque"))
    assert zero.stop_step == k and np.all(zero.u_cmd[k:] == 0.0)
    assert np.abs(zero.x[-1, 3:]).max() < 1e-6                                        # friction stops it too


# ---------------------------------------------------------------------------------------- partial measurement

#: steady torques for a spin at 0.3 rad/s while moving at 0.05 m/s along the body x axis (docs/moving.md)
def _spinning_point(spin=0.3, vb=0.05):
    k = RobotParams().coefficients()
    a1w = -(k.a2 * np.array([vb, 0.0]) + (k.a4 - 1.0) * spin * np.array([0.0, vb]))
    tau = U_to_torques([-a1w[0] / k.a1, a1w[1] / (SQRT3 * k.a1), k.b2 * spin / k.b1])
    return OperatingPoint(0.0, vb, 0.0, tau=tuple(tau)), (0.0, 0.0, 0.0, vb, 0.0, spin)


def test_decoupled_scheme_with_phi_and_velocities_only():
    """C = (phi, VX, VY, Vphi): no position measured.  The decoupled scheme works (generators of order 2), with
    the operating-point torques: the tracking controller needs the position, so a trajectory is refused."""
    C = _C(("phi", "VX", "VY", "Vphi"))
    point, x0 = _spinning_point()
    sc = Scenario(point=point, x0=x0, C=C, scheme="decoupled", duration=60.0, seed=3)
    assert [g.order for g in bank_arrays(sc)[1]] == [2, 2, 2]
    res = simulate(sc)
    assert np.ptp(res.x[:, 2]) > 4 * np.pi and res.summary["false_alarms"] == []       # two turns and more
    assert max(res.summary["peak_pre_fault"]) < 0.6 * THRESHOLD
    for faults in FAULT_SETS:
        s = simulate(sc.with_(faults=parse_faults(faults, 21.7), duration=23.0)).summary
        assert s["isolated"] and s["wrong_flags_within"] == {} and s["isolation_delay"] < 0.06, (faults, s)
    a, b = simulate(sc.with_(duration=2.0)), simulate(sc.with_(duration=2.0), engine="reference")
    assert a.latch_steps == b.latch_steps
    np.testing.assert_allclose(a.rnorm, b.rnorm, rtol=1e-10, atol=1e-11 * b.rnorm.max())     # round-off
    # the fixed scheme on the same spinning robot false-alarms at once
    assert simulate(sc.with_(scheme="fixed", duration=5.0)).summary["false_alarms"]
    with pytest.raises(ScenarioError, match=r"^the tracking controller needs every state measured in order "
                       r"\(X, Y, phi, VX, VY, Vphi: C = I\); C measures phi, VX, VY, Vphi: drop the trajectory"):
        Scenario(trajectory=EIGHT, C=C)


def test_position_and_heading_only_is_refused_by_the_decoupled_scheme():
    C = _C(("X", "Y", "phi"))
    with pytest.raises(DesignError, match=r"needs phi, VX, VY, Vphi measured, but VX, VY, Vphi are not: the "
                       r"heading-dependent terms .* must be known signals; use the fixed-point diagnoser") as ei:
        Scenario(C=C, scheme="decoupled")
    assert ei.value.condition == "measurement" and "\n" not in str(ei.value)
    assert Scenario(C=C).scheme == "fixed"                         # the fixed-point design of today still runs
    assert run_kernel(Scenario(C=C, duration=1.0), record=False)["latch"] == [None, None, None]


# ---------------------------------------------------------------------------------------------- the comparison

@pytest.mark.parametrize("kind", ["circle", "figure8", "waypoints", "line tangent + spin"])
def test_fixed_scheme_false_alarms_once_the_robot_turns(kind):
    """Designed at the trajectory's start (heading and velocity), the fixed bank holds while the robot goes
    straight and false-alarms once it turns; the decoupled bank on the same run (same noise) does not."""
    traj = TRAJECTORY_KINDS[kind]
    fixed = simulate(Scenario(trajectory=traj, scheme="fixed", duration=60.0, seed=7)).summary
    moving = simulate(Scenario(trajectory=traj, duration=60.0, seed=7)).summary
    assert fixed["false_alarms"] and not moving["false_alarms"]
    if kind == "waypoints":                               # the first straight run: no alarm; the first turn: alarm
        first = min(v for v in fixed["latch_times"].values() if v is not None)
        assert first > TURN - 0.5                                # after the first straight run


def test_fixed_scheme_holds_on_a_straight_line():
    s = simulate(Scenario(trajectory=Line(0.05, direction=2.0, heading=-1.0), scheme="fixed", duration=60.0,
                          seed=7)).summary
    assert s["false_alarms"] == [] and max(s["peak_pre_fault"]) < 0.6 * THRESHOLD

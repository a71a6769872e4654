"""Reference trajectories, inverse dynamics, feasibility and the tracking controller."""

import json

import numpy as np
import pytest
from numba import njit

from fdi._jit import compiled
from fdi.exceptions import ScenarioError
from fdi.model import PAPER_TORQUES, Robot, RobotParams
from fdi.trajectory import (
    TRAJECTORIES,
    Circle,
    FigureEight,
    Line,
    Recorded,
    Spin,
    TrackingController,
    Waypoints,
    check_feasible,
    hold_command,
    make_trajectory,
    max_speed,
    required_torques,
    sample_reference,
    stop_reference,
    track_command,
    tracking_gains,
    wrap_angle,
)

PAPER_SPEED = 0.0201715
H = 1e-3

KINDS = {
    "paper line": Line(PAPER_SPEED),
    "line tangent+spin": Line(0.05, direction=1.0, heading="tangent", spin=0.1, origin=(0.5, -0.2)),
    "circle": Circle(0.25, 0.04),
    "circle cw fixed+spin": Circle(0.3, 0.04, heading=0.5, spin=0.2, direction=2.0, clockwise=True),
    "figure8": FigureEight(0.25, 0.03),
    "figure8 fixed, rotated": FigureEight(0.3, 0.05, heading=1.0, axis=0.7),
    "spin": Spin(-0.3, heading=1.0),
    "waypoints tangent": Waypoints([[0, 0], [0.3, 0], [0.3, 0.2], [-0.1, -0.1]], 0.05, heading="tangent"),
    "waypoints poses": Waypoints([[0, 0, 0], [0.3, 0, 1.0], [0.3, 0, -2.0], [0, 0.1, 4.0]], 0.05),
    "recorded": Recorded(np.linspace(1.0, 11.0, 21), 0.3 * np.sin(np.linspace(0, 3, 21)),
                         0.2 * np.cos(np.linspace(0, 3, 21)), np.linspace(0, 8, 21)),
}


def closed_loop(traj, duration, sigma=1e-3, seed=1, wn=4.0, stop_at=None, mode="hold", gain=(1, 1, 1)):
    """Controller on the nonlinear RK4 plant, noise on every state, ZOH torques."""
    robot, ctl = Robot(), TrackingController(wn=wn)
    N = int(round(duration / H))
    P, V, A = sample_reference(traj, N, H)
    noise = np.random.default_rng(seed).normal(0.0, sigma, (N, 6))
    x = traj.initial_state()
    X, U = np.zeros((N, 6)), np.zeros((N, 3))
    g = np.asarray(gain, dtype=float)
    for k in range(N):
        y = x + noise[k]
        if stop_at is not None and k == stop_at:
            ctl.stop(y, mode)
        u = ctl.command(y, P[k], V[k], A[k])
        X[k], U[k] = x, u
        x = robot.rk4_step(x, u if stop_at is None or k < stop_at else u * g, H)
    return P, X, U, ctl


# ----------------------------------------------------------------------------- references

@pytest.mark.parametrize("key", list(KINDS))
def test_derivatives_match_finite_differences(key):
    traj = KINDS[key]
    t = np.linspace(0.01, 60.0, 6001)
    d = 1e-5
    pos, vel, acc = traj.sample(t)
    pp, vp, _ = traj.sample(t + d)
    pm, vm, _ = traj.sample(t - d)
    assert pos.shape == vel.shape == acc.shape == (t.size, 3)
    # central differences: truncation ~d^2, rounding ~1e-16/d; waypoint ramps have a jerk step (error ~d)
    assert np.abs((pp - pm) / (2 * d) - vel).max() < 1e-8
    assert np.abs((vp - vm) / (2 * d) - acc).max() < 1e-5
    # continuous heading: no wrap jumps between samples 10 ms apart
    assert np.abs(np.diff(pos[:, 2])).max() < 0.01


def test_velocity_continuous_and_heading_unwrapped():
    # figure-eight with tangent heading: 270 degrees each way per lobe, no net turn per lap
    f8 = FigureEight(0.25, 0.03)
    t = np.linspace(0.0, 3 * f8.period, 30001)
    phi = f8.sample(t)[0][:, 2]
    assert phi.max() == pytest.approx(np.pi / 4, abs=1e-6)
    assert phi.min() == pytest.approx(-5 * np.pi / 4, abs=1e-3)
    assert abs(phi[-1] - phi[0]) < 1e-9
    # a spin keeps counting
    assert Spin(0.5).sample([20.0])[0][0, 2] == pytest.approx(10.0, abs=1e-12)
    # the circle's tangent heading grows with the lap count
    c = Circle(0.2, 0.04)
    assert c.sample([2 * c.period])[0][0, 2] == pytest.approx(4 * np.pi, abs=1e-12)
    # waypoints: rest at every point, at the end, and before the start
    wp = KINDS["waypoints tangent"]
    _, vel, acc = wp.sample(np.r_[wp._seg[2], wp.duration + 5.0, -1.0])
    assert np.abs(vel).max() < 1e-12 and np.abs(acc).max() < 1e-12
    pos = wp.sample([wp.duration + 5.0])[0][0]
    np.testing.assert_allclose(pos[:2], [-0.1, -0.1], atol=1e-12)
    # the tangent heading turns the short way at each corner: 0, +90 degrees, then +126.9 (not -233.1)
    assert pos[2] == pytest.approx(np.arctan2(-0.3, -0.4) + 2 * np.pi, abs=1e-12)


def test_waypoint_speed_and_turn_limits():
    wp = Waypoints([[0, 0, 0], [0.3, 0, 1.0], [0.3, 0, -2.0]], 0.05, turn_rate=0.3, ramp=1.0)
    t = np.linspace(0, wp.duration, 20001)
    pos, vel, _ = wp.sample(t)
    assert np.hypot(vel[:, 0], vel[:, 1]).max() == pytest.approx(0.05, rel=1e-6)
    assert np.abs(vel[:, 2]).max() == pytest.approx(0.3, rel=1e-6)
    # passes through every pose, at the segment starts
    np.testing.assert_allclose(wp.sample(wp._seg[2])[0], wp.points, atol=1e-12)


def test_recorded_interpolates_and_extrapolates(tmp_path):
    rec = KINDS["recorded"]
    pos, _, _ = rec.sample(rec.t - rec.t[0])
    np.testing.assert_allclose(pos, np.column_stack([rec.X, rec.Y, rec.phi]), atol=1e-12)
    # beyond the end: constant velocity, continuous
    T = rec.duration
    p0, v0, _ = rec.sample([T])
    p1, v1, a1 = rec.sample([T + 2.0])
    np.testing.assert_allclose(v1, v0, atol=1e-15)
    np.testing.assert_allclose(p1, p0 + 2.0 * v0, atol=1e-12)
    assert np.all(a1 == 0.0)
    # clamped: starts and ends at rest
    cl = Recorded(rec.t, rec.X, rec.Y, rec.phi, bc="clamped")
    assert np.abs(cl.initial_state()[3:]).max() < 1e-14
    # CSV round trip (header case-insensitive, extra columns ignored)
    f = tmp_path / "rec.csv"
    rows = ["time_note,T,x,Y,phi"] + [f"a,{a},{b},{c},{d}" for a, b, c, d in zip(rec.t, rec.X, rec.Y, rec.phi)]
    f.write_text("\n".join(rows) + "\n")
    back = Recorded.from_csv(f)
    np.testing.assert_allclose(back.sample([3.3])[1], rec.sample([3.3])[1], rtol=1e-12)
    assert back.as_dict() == {"name": "recorded", "path": str(f), "bc": "not-a-knot"}


def test_initial_state_and_paper_line():
    for key, traj in KINDS.items():
        pos, vel, _ = traj.sample([0.0])
        np.testing.assert_array_equal(traj.initial_state(), np.r_[pos[0], vel[0]], err_msg=key)
    x0 = Line(speed=PAPER_SPEED, direction=0, heading=0).initial_state()
    np.testing.assert_array_equal(x0, [0, 0, 0, PAPER_SPEED, 0, 0])
    # the straight run: constant paper torques, and the open-loop plant stays on the line
    t = np.arange(0, 10001) * H
    tau = required_torques(Line(PAPER_SPEED), t)
    np.testing.assert_allclose(tau, np.tile(PAPER_TORQUES, (t.size, 1)), atol=3e-7)
    robot, x = Robot(), x0.copy()
    for _ in range(10000):
        x = robot.rk4_step(x, np.array(PAPER_TORQUES), H)
    np.testing.assert_allclose(x, [10 * PAPER_SPEED, 0, 0, PAPER_SPEED, 0, 0], atol=1e-5)


def test_registry_and_as_dict_round_trip():
    assert set(TRAJECTORIES) == {"line", "circle", "figure8", "spin", "waypoints", "recorded"}
    t = np.array([0.0, 1.7, 13.0])
    for key, traj in KINDS.items():
        d = json.loads(json.dumps(traj.as_dict()))
        back = make_trajectory(**d)
        assert type(back) is type(traj), key
        for a, b in zip(back.sample(t), traj.sample(t)):
            np.testing.assert_array_equal(a, b, err_msg=key)
    assert make_trajectory("figure-eight", size=0.2, speed=0.03).name == "figure8"


def test_make_trajectory_from_files(tmp_path):
    f = tmp_path / "pts.csv"
    f.write_text("X,Y,phi\n0,0,0\n0.2,0,0.5\n0.2,0.2,0.5\n")
    wp = make_trajectory("waypoints", path=str(f), speed=0.04)
    np.testing.assert_array_equal(wp.points, [[0, 0, 0], [0.2, 0, 0.5], [0.2, 0.2, 0.5]])
    assert wp.as_dict()["path"] == str(f)
    g = tmp_path / "rec.csv"
    g.write_text("t,X,Y,phi\n0,0,0,0\n1,0.01,0,0.1\n2,0.02,0.001,0.2\n")
    rec = make_trajectory("recorded", path=str(g))
    assert rec.duration == 2.0


# ----------------------------------------------------------------------------- inverse dynamics

@pytest.mark.parametrize("key", list(KINDS))
def test_required_torques_solve_the_model(key):
    traj, robot = KINDS[key], Robot()
    t = np.linspace(0, 30, 301)
    pos, vel, acc = traj.sample(t)
    tau = required_torques(traj, t)
    for k in range(t.size):
        np.testing.assert_allclose(robot.f(np.r_[pos[k], vel[k]], tau[k])[3:], acc[k], rtol=0, atol=1e-12)
    # other parameters: the heavier robot needs more torque to accelerate
    heavy = required_torques(traj, t, RobotParams().scaled(M=2.0))
    assert heavy.shape == tau.shape


@pytest.mark.parametrize("traj", [KINDS["circle"], KINDS["circle cw fixed+spin"], KINDS["figure8"],
                                  KINDS["figure8 fixed, rotated"]], ids=["circle", "circle2", "f8", "f82"])
def test_open_loop_required_torques_follow_reference(traj):
    """RK4 at h = 1 ms with the torques at mid-step (ZOH), no noise, no feedback: 10 s."""
    robot = Robot()
    N = 10000
    tau = required_torques(traj, (np.arange(N) + 0.5) * H)
    x = traj.initial_state()
    err = 0.0
    for k in range(N):
        x = robot.rk4_step(x, tau[k], H)
        if k % 100 == 99:
            pos, vel, _ = traj.sample([(k + 1) * H])
            err = max(err, np.abs(x[:3] - pos[0]).max(), np.abs(x[3:] - vel[0]).max())
    assert err < 1e-6          # measured 1e-13 .. 3e-7 (torques at step start: 1e-4)


# ----------------------------------------------------------------------------- feasibility

def test_feasibility_limits():
    # along the body x axis wheel 3 carries -(a2 / 3 a1) v: 80 % of 0.5 N m allows 0.0807 m/s
    k = RobotParams().coefficients()
    vmax = 0.4 * 3 * k.a1 / -k.a2
    assert vmax == pytest.approx(0.080686, abs=1e-6)
    assert max_speed(Line(0.01), 10.0) == pytest.approx(vmax, rel=1e-5)
    check_feasible(Line(0.99 * vmax), 10.0)
    with pytest.raises(ScenarioError, match=r"line .*needs 0\.4\d* N·m on wheel 3 at t = 0 s; "
                                            r"the torque limit is 0\.5 N·m \(80 % usable"):
        check_feasible(Line(1.01 * vmax), 10.0)
    # spin: every wheel carries (b2 / 3 b1) rate
    rmax = 0.4 * 3 * k.b1 / k.b2
    check_feasible(Spin(0.99 * rmax), 10.0)
    with pytest.raises(ScenarioError, match=r"spin .* on wheel \d .*lower the rate"):
        check_feasible(Spin(1.01 * rmax), 10.0)
    # the closed-loop test cases pass; an absurd circle is refused before any run
    info = check_feasible(KINDS["circle"], 60.0)
    assert info["peak"] < 0.4 and info["wheel"] in (1, 2, 3)
    check_feasible(KINDS["figure8"], 60.0)
    check_feasible(KINDS["spin"], 60.0)
    with pytest.raises(ScenarioError, match=r"^trajectory circle \(radius 0\.2 m, speed 0\.3 m/s\) needs "
                                            r"[\d.]+ N·m on wheel \d at t = [\d.]+ s; the torque limit is "
                                            r"0\.5 N·m \(80 % usable for tracking\): lower the speed$"):
        check_feasible(Circle(0.2, 0.3), 10.0)
    # a tighter margin refuses what the default passes
    with pytest.raises(ScenarioError, match="50 % usable"):
        check_feasible(KINDS["circle"], 10.0, margin=0.5)
    # max_speed is the edge of check_feasible
    f8 = FigureEight(0.25, 0.01)
    v = max_speed(f8, 60.0)
    check_feasible(FigureEight(0.25, 0.999 * v), 60.0)
    with pytest.raises(ScenarioError, match="figure8"):
        check_feasible(FigureEight(0.25, 1.01 * v), 60.0)


# ----------------------------------------------------------------------------- controller

_TRACK = compiled(track_command)

@pytest.mark.parametrize("wn", [4.0, 30.0], ids=["default gains (kd = 0)", "wn 30 (kd > 0 on X, Y)"])
def test_class_and_numba_agree_bit_for_bit(wn):
    """The controller class (plain Python, as the Supervisor FMU runs it) and the kernel compiled inside a Numba
    loop (as the compiled engine runs it) give the same torques bit for bit."""
    rng = np.random.default_rng(3)
    ctl = TrackingController(wn=wn, tau_max=0.5)
    assert (ctl.kd > 0).any() == (wn > 20)
    coef = RobotParams().coefficients().as_array()
    robot = Robot()

    @njit
    def engine(coef, Y, P, V, A, kp, kd, tau_max, out):       # the compiled engine's use
        u = np.zeros(3)
        for k in range(Y.shape[0]):
            _TRACK(coef, Y[k], P[k], V[k], A[k], kp, kd, tau_max, u)
            for j in range(3):
                out[k, j] = u[j]

    n = 200
    Y = rng.normal(0, [0.3, 0.3, 3, 0.05, 0.05, 0.3], (n, 6))
    P, V, A = (rng.normal(0, s, (n, 3)) for s in (0.3, 0.05, 0.05))
    # pose errors from 1 mm (within the limit) to 1 m (saturated): the gains are 16 to 1400 1/s^2
    Y[:, :3] = P + rng.normal(0, [0.3, 0.3, 3], (n, 3)) * 10.0 ** rng.uniform(-3.5, 0, (n, 1))
    Y[0, 2], P[0, 2] = np.pi - 0.01, -np.pi + 0.01          # heading error across the wrap
    out = np.zeros((n, 3))
    engine(coef, Y, P, V, A, ctl.kp, ctl.kd, 0.5, out)
    saturated = 0
    for k in range(n):
        u = ctl.command(Y[k], P[k], V[k], A[k])
        np.testing.assert_array_equal(u, out[k])
        saturated += ctl.scale < 1
        # independent check: solve Bv(phi) u = a_d - f0(vel_ref) with the model's own B at the measured heading
        # and its drift at the reference velocity, then scale
        e = P[k] - Y[k, :3]
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        a_d = A[k] + ctl.kd * (V[k] - Y[k, 3:]) + ctl.kp * e
        _, B = robot.jacobians(Y[k], np.zeros(3))
        ref = np.linalg.solve(B[3:], a_d - robot.f(np.r_[Y[k, :3], V[k]], np.zeros(3))[3:])
        ref *= min(1.0, 0.5 / np.abs(ref).max())
        np.testing.assert_allclose(u, ref, rtol=1e-10, atol=1e-13)
        assert np.abs(u).max() <= 0.5 + 1e-15
    assert 0.1 * n < saturated < 0.9 * n
    # the wrapped heading error is small, not 2 pi - 0.02
    assert abs(out[0] - ctl.command(Y[0], P[0], V[0], A[0])).max() == 0.0
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * np.pi, abs=1e-15)


def test_tracking_gains_place_the_error_poles():
    """The error obeys e'' + (kd + f) e' + kp e = 0 per axis, f the plant's friction (|a2| on X, Y; b2 on phi)."""
    k = RobotParams().coefficients()
    coef = k.as_array()
    fr = np.array([-k.a2, -k.a2, k.b2])
    # defaults: no velocity feedback, the friction damps, the slower pole at 4 rad/s (errors settle in about 1 s)
    kp, kd = tracking_gains(coef)
    assert np.all(kd == 0.0)
    for j in range(3):
        np.testing.assert_allclose(np.sort(np.roots([1.0, kd[j] + fr[j], kp[j]])), [-(fr[j] - 4.0), -4.0],
                                   rtol=1e-12)
    np.testing.assert_array_equal(TrackingController().kp, kp)
    # more damping than the friction gives: the requested dynamics exactly, with kd > 0 on that axis only
    kp, kd = tracking_gains(coef, wn=30.0, zeta=1.0)
    np.testing.assert_allclose(kp[:2], 900.0)
    np.testing.assert_allclose(kd[:2], 60.0 - fr[:2])
    assert kd[2] == 0.0 and np.sort(np.roots([1.0, fr[2], kp[2]]))[1] == pytest.approx(-30.0)
    # overdamped and underdamped requests: the slower decay rate is kept
    for zeta, rate in ((3.0, 4.0 * (3.0 - np.sqrt(8.0))), (0.7, 2.8)):
        kp, kd = tracking_gains(coef, 4.0, zeta)
        assert np.all(kd == 0.0)
        assert max(np.roots([1.0, fr[0], kp[0]]).real) == pytest.approx(-rate, rel=1e-9)
    # a model without friction: the classical computed-torque gains
    kp, kd = tracking_gains(np.array([k.a1, 0.0, k.a4, k.b1, 0.0]))
    np.testing.assert_array_equal(kp, [16.0, 16.0, 16.0])
    np.testing.assert_array_equal(kd, [8.0, 8.0, 8.0])
    with pytest.raises(ScenarioError, match="tracking zeta must be greater than 0.0; got -1.0"):
        tracking_gains(coef, 4.0, -1.0)


@pytest.mark.parametrize("key", ["figure8", "circle", "spin"])
def test_closed_loop_tracking_with_noise(key):
    traj = KINDS[key]
    P, X, U, ctl = closed_loop(traj, 10.0, sigma=1e-3, seed=7)
    _, X0, U0, _ = closed_loop(traj, 10.0, sigma=0.0)
    after = slice(2000, None)                                  # after a 2 s transient
    err = np.abs(X[after, :3] - P[after])
    # bounds halved from 1e-3 with the drift cancelled at the reference velocity: the velocity noise no longer
    # enters the command, and the pose noise is filtered by error dynamics that settle at 4 rad/s
    assert err[:, :2].max() < 5e-4                             # position [m], measured 0.12 mm (0.19 mm before)
    assert err[:, 2].max() < 5e-4                              # heading [rad], measured 0.11 mrad (0.35 mrad before)
    assert np.abs(U).max() <= 0.5
    # torque noise: rms of the difference to the noise-free run, measured 1.8e-2 N m on every wheel (3.6 % of
    # the limit; 4.6e-3 before).  It is the pose noise through kp, (sigma / 3) sqrt((kp_t / a1)^2 + (kp_phi / b1)^2)
    # with kd = 0: the gains are larger than before (141, 292 instead of 16) because the friction is no longer
    # cancelled by feedback and settling in about 1 s against it takes a stiffer spring.  Within 5 % of that.
    k = RobotParams().coefficients()
    assert np.all(ctl.kd == 0.0)
    expected = 1e-3 / 3.0 * np.hypot(ctl.kp[0] / k.a1, ctl.kp[2] / k.b1)
    noise_rms = np.sqrt(np.mean((U - U0) ** 2, axis=0))
    np.testing.assert_allclose(noise_rms, expected, rtol=0.05)
    assert np.all(noise_rms < 0.025)
    # noise-free: only the ZOH bias is left, about (h / 2) b2 |phi''_ref| / kp_phi (6e-6 rad on the figure eight;
    # 1.2e-4 with kp_phi = 16 before, whence the old bound 3e-4)
    assert np.abs(X0[:, :3] - P).max() < 3e-5


def test_feedback_corrects_an_initial_error():
    """Errors settle in about 1 s without overshoot: per axis e(t) = e0 (p2 exp(-4 t) - 4 exp(-p2 t)) / (p2 - 4),
    the error poles 4 and p2 = f - 4 rad/s (f the friction: |a2| = 39.3 on X, Y, b2 = 77.1 on phi)."""
    traj = KINDS["circle"]
    robot, ctl = Robot(), TrackingController()
    N = 5000
    P, V, A = sample_reference(traj, N, H)
    x = traj.initial_state() + np.array([0.01, -0.01, 0.05, 0, 0, 0])
    e = np.zeros((N, 3))
    for k in range(N):
        e[k] = P[k] - x[:3]
        x = robot.rk4_step(x, ctl.command(x, P[k], V[k], A[k]), H)
        assert ctl.scale == 1.0
    k = RobotParams().coefficients()
    t = np.arange(N) * H
    for j, f in enumerate((-k.a2, -k.a2, k.b2)):
        p2 = f - 4.0
        model = e[0, j] * (p2 * np.exp(-4.0 * t) - 4.0 * np.exp(-p2 * t)) / (p2 - 4.0)
        np.testing.assert_allclose(e[:, j], model, rtol=0, atol=2e-3 * abs(e[0, j]))      # RK4, ZOH, a4 terms
    r = e / e[0]
    assert np.all(r > 0.0)                                                             # no overshoot
    assert np.all(r[1000] < 0.025) and np.all(r[500] > 0.1)                           # 2 % settling time 1 s
    pos, _, _ = traj.sample([N * H])
    assert np.abs(x[:3] - pos[0]).max() < 1e-6


def test_stop_modes():
    traj = KINDS["circle"]
    P, X, U, ctl = closed_loop(traj, 8.0, sigma=0.0, stop_at=3000, mode="hold")
    hold = X[3000, :3]
    np.testing.assert_array_equal(ctl.hold_pos, hold)
    np.testing.assert_allclose(X[-1, :3], hold, atol=1e-6)      # back to the pose at the stop
    assert np.abs(X[-1, 3:]).max() < 1e-5
    assert np.abs(U[3000:]).max() <= 0.5
    # hold_command is the hold of the class; stop_reference is that reference
    pos, vel, acc = stop_reference(X[3000])
    np.testing.assert_array_equal(pos, hold)
    assert not vel.any() and not acc.any()
    out = np.zeros(3)
    hold_command(ctl.coef, X[-1], hold, ctl.kp, ctl.kd, 0.5, out)
    np.testing.assert_array_equal(out, U[-1])
    np.testing.assert_array_equal(out, TrackingController().command(X[-1], pos, vel, acc))
    # zero torque after the stop, friction brings it to rest
    _, X, U, _ = closed_loop(traj, 8.0, sigma=0.0, stop_at=3000, mode="zero-torque")
    assert not U[3000:].any() and np.abs(X[-1, 3:]).max() < 1e-6
    # failed wheel 2 during the hold: best effort, the robot still stops within millimetres
    _, X, _, _ = closed_loop(traj, 8.0, sigma=1e-3, stop_at=3000, gain=(1, 0, 1))
    assert np.abs(X[-1, :2] - X[3000, :2]).max() < 0.01 and abs(X[-1, 2] - X[3000, 2]) < 0.05
    assert np.abs(X[-1, 3:]).max() < 0.005
    with pytest.raises(ScenarioError, match="stop mode must be one of hold, zero-torque; got 'brake'"):
        ctl.stop(X[-1], "brake")
    ctl.resume()
    assert ctl.mode is None


def test_sample_reference():
    traj = KINDS["figure8"]
    pos, vel, acc = sample_reference(traj, 101, 0.01)
    ref = traj.sample(np.arange(101) * 0.01)
    for a, b in zip((pos, vel, acc), ref):
        np.testing.assert_array_equal(a, b)
        assert a.flags.c_contiguous and a.shape == (101, 3)
    with pytest.raises(ScenarioError, match="N must be a positive integer; got 0"):
        sample_reference(traj, 0, 0.01)


# ----------------------------------------------------------------------------- bad input

def test_bad_names_and_parameters():
    with pytest.raises(ScenarioError, match=r"unknown trajectory 'square'; expected one of line, circle, "
                                            r"figure8, spin, waypoints, recorded"):
        make_trajectory("square")
    with pytest.raises(ScenarioError, match=r"trajectory circle has no parameter 'radiu'; expected some of "
                                            r"radius, speed"):
        make_trajectory("circle", radiu=0.2, speed=0.03)
    with pytest.raises(ScenarioError, match="trajectory circle needs the parameter radius"):
        make_trajectory("circle", speed=0.03)
    with pytest.raises(ScenarioError, match=r"circle radius must be greater than 0.0; got -0.2"):
        make_trajectory("circle", radius=-0.2, speed=0.03)
    with pytest.raises(ScenarioError, match=r"figure8 heading must be a number \[rad\] or 'tangent'; got 'tangnt'"):
        make_trajectory("figure8", size=0.2, speed=0.03, heading="tangnt")
    with pytest.raises(ScenarioError, match="line speed must be at least 0.0; got -1.0"):
        Line(-1.0)
    with pytest.raises(ScenarioError, match=r"spin rate must be a finite number; got nan"):
        Spin(float("nan"))
    with pytest.raises(ScenarioError, match="line origin must be two finite numbers"):
        Line(0.01, origin=(0, 0, 0))


def test_bad_waypoints(tmp_path):
    with pytest.raises(ScenarioError, match="waypoints need at least two points; got 1"):
        Waypoints([[0.0, 0.0]], 0.05)
    with pytest.raises(ScenarioError, match=r"waypoint 2 is \[0.1, nan\]; expected finite numbers"):
        Waypoints([[0, 0], [0.1, np.nan], [0.2, 0]], 0.05)
    with pytest.raises(ScenarioError, match=r"waypoint 3 is \[inf, 0.0\]"):
        make_trajectory("waypoints", points=[[0, 0], [0.1, 0], [np.inf, 0]], speed=0.05)
    with pytest.raises(ScenarioError, match=r"waypoints 2 and 3 are the same point \[0.1, 0.0\]"):
        Waypoints([[0, 0], [0.1, 0], [0.1, 0]], 0.05)
    with pytest.raises(ScenarioError, match=r"\(n, 2\) or \(n, 3\) array"):
        Waypoints([[0, 0, 0, 0], [1, 1, 1, 1]], 0.05)
    with pytest.raises(ScenarioError, match="phi column and heading='tangent'"):
        Waypoints([[0, 0, 0], [1, 1, 1]], 0.05, heading="tangent")
    with pytest.raises(ScenarioError, match="waypoints speed must be greater than 0.0; got 0.0"):
        Waypoints([[0, 0], [1, 1]], 0.0)
    f = tmp_path / "w.csv"
    f.write_text("X,Y\n0,0\n0.1,0\n0.1,0\n")
    with pytest.raises(ScenarioError, match=r"w\.csv' line 4 repeats the point of line 3"):
        Waypoints.from_csv(f, 0.05)
    f.write_text("X,Y\n0,0\n0.1,abc\n")
    with pytest.raises(ScenarioError, match=r"line 3 column Y is 'abc'; expected a number"):
        make_trajectory("waypoints", path=str(f), speed=0.05)
    f.write_text("A,Y\n0,0\n0.1,0\n")
    with pytest.raises(ScenarioError, match=r"has no column 'X'; expected a header with X, Y, phi"):
        Waypoints.from_csv(f, 0.05)
    with pytest.raises(ScenarioError, match="cannot be read"):
        Waypoints.from_csv(tmp_path / "missing.csv", 0.05)
    with pytest.raises(ScenarioError, match="both path="):
        make_trajectory("waypoints", path=str(f), points=[[0, 0], [1, 0]], speed=0.05)


def test_bad_recordings(tmp_path):
    f = tmp_path / "r.csv"
    f.write_text("t,X,Y,phi\n0,0,0,0\n0.1,0,0,0\n0.1,0,0,0\n0.3,0,0,0\n")
    with pytest.raises(ScenarioError, match=r"r\.csv' line 4: t = 0\.1 is not after the previous time 0\.1; "
                                            r"expected strictly increasing time"):
        Recorded.from_csv(f)
    f.write_text("t,X,Y,phi\n0,0,0,0\n0.2,0,0,0\n0.1,0,0,0\n")
    with pytest.raises(ScenarioError, match=r"line 4: t = 0\.1 is not after the previous time 0\.2"):
        make_trajectory("recorded", path=str(f))
    f.write_text("t,X,Y,phi\n0,0,0,0\n0.1,0,nan,0\n")
    with pytest.raises(ScenarioError, match=r"line 3 column Y is nan; expected a finite number"):
        Recorded.from_csv(f)
    f.write_text("t,X,Y\n0,0,0\n0.1,0,0\n")
    with pytest.raises(ScenarioError, match=r"has no column 'phi'; expected a header with t, X, Y, phi"):
        Recorded.from_csv(f)
    f.write_text("t,X,Y,phi\n0,0,0,0\n")
    with pytest.raises(ScenarioError, match="has 1 data rows; expected at least two"):
        Recorded.from_csv(f)
    with pytest.raises(ScenarioError, match=r"recorded trajectory row 2: t = 0 is not after the previous time 1"):
        Recorded([1.0, 0.0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(ScenarioError, match=r"recorded trajectory row 1 column phi is inf"):
        Recorded([0.0, 1.0], [0, 0], [0, 0], [np.inf, 0])
    with pytest.raises(ScenarioError, match="column X has 3 rows; expected 2 like t"):
        Recorded([0.0, 1.0], [0, 0, 0], [0, 0], [0, 0])
    with pytest.raises(ScenarioError, match="bc must be one of not-a-knot, clamped, natural; got 'periodic'"):
        Recorded([0.0, 1.0], [0, 0], [0, 0], [0, 0], bc="periodic")
    with pytest.raises(ScenarioError, match="recorded has no speed to scale"):
        max_speed(Recorded([0.0, 1.0], [0, 0], [0, 0], [0, 0]), 1.0)

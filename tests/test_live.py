"""The live node's logic (fdi.studies.live.LiveDiagnoser) without ROS: a recorded bag fed message by message gives
``fdi diagnose``'s residuals and latch times; bad messages are WARN, a silent odometry STALE, latched flags kept."""

import math

import numpy as np
import pytest

from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.live import (
    ERROR,
    OK,
    STALE,
    WARN,
    LiveConfig,
    LiveDiagnoser,
    command_values,
    make_spec,
    odometry_state,
    stamp_seconds,
)
from fdi.studies.logs import diagnose_log, read_bag, write_bag


@pytest.fixture(scope="module")
def faulty_bag(tmp_path_factory):
    """Wheel 2 fails at 1.5 s of a 3 s run; odometry (twist in the body frame) and Float64MultiArray at 100 Hz."""
    res = simulate(Scenario(faults=parse_faults("2", 1.5), duration=3.0, seed=4))
    k = np.arange(0, res.t.size, 10)
    bag = write_bag(tmp_path_factory.mktemp("live") / "run", res.t[k], res.y[k], res.u_cmd[k],
                    cmd_type="Float64MultiArray")
    return bag


def _messages(bag):
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        for conn, stamp, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            st = stamp_seconds(msg)       # a zero header stamp (t = 0 s here): the bag's time, as read_bag takes it
            yield conn.topic, msg, stamp * 1e-9 if st is None else st


def _live(**kw):
    cfg = LiveConfig(**kw).check()
    return LiveDiagnoser(make_spec(cfg), cfg)


def test_a_bag_fed_message_by_message_gives_the_offline_diagnosis(faulty_bag):
    off = diagnose_log(read_bag(faulty_bag))
    live = _live()
    seen = []
    for n, (topic, msg, stamp) in enumerate(_messages(faulty_bag)):
        now = 100.0 + 0.005 * n      # the node's clock: arrival, unrelated to the stamps
        if topic == "/odom":
            assert live.on_odometry(stamp, odometry_state(msg), now) is None
            if live.started:
                seen.append((live.samples - 1, live.rnorm.copy()))
        else:
            assert live.on_command(stamp, command_values(msg), now) is None
    assert live.samples == off.log.n
    k = np.array([s[0] for s in seen])
    assert np.allclose(np.array([s[1] for s in seen]), off.rnorm[k], rtol=1e-9, atol=1e-15)
    assert live.latch_times == [None if s is None else off.log.t[0] + s * off.log.h for s in off.latch_steps]
    assert live.latch_times[1] is not None and 1.5 < live.latch_times[1] < 1.7
    st = live.statuses(now)
    assert [s.name for s in st] == ["fdi: wheel 1", "fdi: wheel 2", "fdi: wheel 3"]
    assert [s.level for s in st] == [OK, ERROR, OK]
    assert dict(st[1].values)["latch_time"] == f"{live.latch_times[1]:.6f}"
    assert live.statuses(now + 1.5)[0].level == STALE and live.statuses(now + 1.5)[1].level == ERROR


def _state(t, vx=0.02):
    return (vx * t, 0.0, 0.0, vx, 0.0, 0.0)


def _feed(live, t0, t1, dt=0.01, now0=0.0, u=(-0.05, -0.05, 0.1)):
    for t in np.arange(t0, t1, dt):
        live.on_command(t, np.asarray(u, float), now0 + t)
        live.on_odometry(t, _state(t), now0 + t)


def test_waiting_then_running_starts_mid_stream_at_the_first_odometry_after_a_command():
    live = _live()
    assert [s.level for s in live.statuses(0.0)] == [STALE] * 3
    assert live.statuses(0.0)[0].message == "waiting for /odom"
    live.on_odometry(10.0, _state(10.0), 0.0)                 # mid-stream, no command yet
    assert live.statuses(0.0)[0].message == "waiting for /wheel_commands" and not live.started
    live.on_command(10.004, np.array([-0.05, -0.05, 0.1]), 0.004)
    assert not live.started                                    # the odometry at 10.0 is before the command
    live.on_odometry(10.01, _state(10.01), 0.01)
    assert live.started and live.t_last == 10.01 and live.samples == 1
    live.on_odometry(10.02, _state(10.02), 0.02)
    assert live.samples == 10 and live.t_last == pytest.approx(10.019)   # 10.02's command may be on its way
    live.on_command(10.02, np.array([-0.05, -0.05, 0.1]), 0.021)
    assert live.samples == 11 and live.t_last == pytest.approx(10.02)
    assert [s.level for s in live.statuses(0.02)] == [OK] * 3


@pytest.mark.parametrize("bad,reason", [
    (lambda lv: lv.on_odometry(1.005, (math.nan, 0, 0, 0, 0, 0), 1.005), "/odom: x not finite at 1.005000 s"),
    (lambda lv: lv.on_odometry(0.5, _state(0.5), 1.005), "/odom: stamp 0.500000 s not after the previous"),
    (lambda lv: lv.on_odometry(0.99, _state(0.99), 1.005), "(repeated); dropped"),
    (lambda lv: lv.on_command(1.0, command_values(type("M", (), {"data": [1.0, 2.0]})()), 1.005),
     "/wheel_commands: a command with 2 values; expected 3 wheel torques"),
    (lambda lv: lv.on_command(0.2, np.zeros(3), 1.005), "/wheel_commands: stamp 0.200000 s before the previous"),
])
def test_a_bad_message_is_dropped_with_a_warn_and_the_diagnosis_goes_on(bad, reason):
    live = _live(warn_hold=0.2)
    _feed(live, 0.0, 1.0)
    n = live.samples
    w = bad(live)
    assert w is not None and reason in w
    st = live.statuses(1.01)
    assert [s.level for s in st] == [WARN] * 3 and reason in st[0].message
    assert live.samples == n
    _feed(live, 1.0, 1.5)
    assert live.samples == n + 500
    assert [s.level for s in live.statuses(1.5)] == [OK] * 3


def test_a_joint_state_without_the_joints_is_named():
    msg = type("JS", (), {"name": ["a", "b", "c"], "effort": [1.0, 2.0, 3.0]})()
    assert command_values(msg, ["a", "c", "b"]).tolist() == [1.0, 3.0, 2.0]
    assert command_values(msg, ["a", "x", "b"]) == "a JointState without the joint x (it names a, b, c)"
    assert command_values(msg).tolist() == [1.0, 2.0, 3.0]


def test_a_gap_restarts_the_filters_and_keeps_the_latched_flags():
    live = _live(threshold=1e-9)                   # everything latches
    _feed(live, 0.0, 0.5)
    lt = list(live.latch_times)
    assert all(v is not None for v in lt)
    _feed(live, 2.0, 2.2, now0=0.0)
    assert live.restarts == 1 and live.latch_times == lt
    assert any("a gap of 1.510 s" in w for w in live.warnings)
    assert [s.level for s in live.statuses(2.2)] == [ERROR] * 3
    assert "fault latched at" in live.statuses(2.2)[0].message


def test_silent_odometry_is_stale_and_silent_commands_a_warn():
    live = _live(stale_timeout=0.5)
    _feed(live, 0.0, 0.3)
    assert [s.level for s in live.statuses(0.3)] == [OK] * 3
    assert [s.level for s in live.statuses(0.9)] == [STALE] * 3
    assert live.statuses(0.9)[0].message == "no odometry on /odom for more than 0.5 s"
    for t in np.arange(0.3, 1.0, 0.01):               # odometry goes on, the commands have stopped
        live.on_odometry(t, _state(t), t)
    st = live.statuses(0.99)
    assert st[0].level == WARN and "no command on /wheel_commands" in st[0].message


def test_bad_settings_are_one_line():
    from fdi.studies.live import LiveError
    for kw, msg in [({"log_step": 0}, "log_step must be a positive number of seconds; got 0"),
                    ({"twist_frame": "body"}, "twist_frame must be child or parent; got 'body'"),
                    ({"joints": "a,b"}, "joints: ['a', 'b']; expected the JointState names of wheels 1, 2, 3"),
                    ({"max_gap": 1}, "max_gap must exceed 1 sample period; got 1"),
                    ({"stop_topic": ""}, "stop_topic must be a topic name such as /odom; got ''"),
                    ({"design": "nope.json"}, "design nope.json: no such file")]:
        with pytest.raises(LiveError, match=msg.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
            LiveConfig(**kw).check()


def test_parameters_come_from_the_defaults_then_the_params_file_then_the_options(tmp_path):
    from fdi.cli import build_parser
    from fdi.cli._options import CLIError
    from fdi.cli.ros import config_from_args
    params = tmp_path / "fdi.yaml"
    params.write_text("fdi:\n  ros__parameters:\n    odom_topic: /robot/odom\n    joints: [w1, w2, w3]\n"
                      "    stale_timeout: 2.0\n    hardware_id: from-file\n")
    a = build_parser().parse_args(["ros", "--params-file", str(params), "--hardware-id", "from-cli"])
    c = config_from_args(a)
    assert (c.odom_topic, c.joints, c.cmd_type, c.stale_timeout, c.hardware_id, c.cmd_topic) == \
        ("/robot/odom", ["w1", "w2", "w3"], "JointState", 2.0, "from-cli", "/wheel_commands")
    params.write_text("/**:\n  ros__parameters:\n    odom_topics: /x\n")
    with pytest.raises(CLIError, match=r"--params-file .*fdi.yaml: unknown parameter 'odom_topics'; expected some of"):
        config_from_args(build_parser().parse_args(["ros", "--params-file", str(params)]))
    params.write_text("fdi: [unclosed\n")
    with pytest.raises(CLIError, match=r"cannot be read as YAML"):
        config_from_args(build_parser().parse_args(["ros", "--params-file", str(params)]))
    params.write_text("fdi:\n  ros__parameters:\n    stale_timeout: soon\n")
    with pytest.raises(Exception, match=r"stale_timeout must be a positive number of seconds; got 'soon'"):
        config_from_args(build_parser().parse_args(["ros", "--params-file", str(params)]))


@pytest.mark.parametrize("argv,message", [
    (["--stale-timeout", "0"], "stale_timeout must be a positive number of seconds; got 0.0"),
    (["--joints", "a,b"], "joints: ['a', 'b']; expected the JointState names of wheels 1, 2, 3"),
    (["--design", "missing.json"], "design missing.json: no such file"),
    (["--params-file", "missing.yaml"], "--params-file missing.yaml: no such file"),
    (["--odom-topic", "my odom"], "odom_topic must be a topic name such as /odom; got 'my odom'"),
    (["--twist-frame", "body"], "ros: argument --twist-frame: invalid choice: 'body'"),
])
def test_bad_options_of_fdi_ros_are_one_line_before_ros_starts(argv, message, capsys):
    from fdi.cli import main
    try:
        code = main(["ros", *argv])
    except SystemExit as exc:                       # argparse's own refusals
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("fdi: error: ") and message in err[0], err


def test_ros_args_go_to_ros():
    from fdi.cli import build_parser
    a = build_parser().parse_args(["ros", "--hardware-id", "x", "--ros-args", "-r", "__ns:=/r1", "-p",
                                   "use_sim_time:=true"])
    assert a.hardware_id == "x" and a.ros_args == ["-r", "__ns:=/r1", "-p", "use_sim_time:=true"]


def test_time_going_back_restarts_and_commands_in_another_clock_are_taken_at_arrival():
    live = _live(threshold=1e-9)
    _feed(live, 100.0, 100.3, now0=-100.0)
    lt = list(live.latch_times)
    w = live.on_odometry(5.0, _state(5.0), 0.31)                        # a bag played again from its start
    assert w == "/odom: time went back from 100.290000 s to 5.000000 s; filters restarted"
    assert live.restarts == 1 and live.latch_times == lt and live.t_last == 5.0
    live.on_odometry(5.01, _state(5.01), 0.32)
    assert live.t_last == pytest.approx(5.009)
    w = live.on_command(1.7e9, np.array([0.0, 0.0, 0.0]), 0.321)         # wall-clock stamps against bag time
    assert w.startswith("/wheel_commands: stamp 1700000000.000000 s is +") and "taken at its arrival" in w
    live.on_odometry(5.02, _state(5.02), 0.33)
    assert live.t_last == pytest.approx(5.019) and live.dropped == 0     # its stamp: 5.011 s, the arrival


def test_the_body_frame_design_runs_live_as_offline(faulty_bag, tmp_path):
    """A body-frame (decoupled) design export: the node runs ``spec.diagnoser()`` (MovingOnlineDiagnoser) and gets,
    message by message, what that diagnoser gives on the resampled bag."""
    import json

    from fdi.decoupling import MovingOnlineDiagnoser, design_moving_bank
    design = tmp_path / "moving.json"
    design.write_text(json.dumps(design_moving_bank().as_dict()))
    live = _live(design=str(design))
    assert isinstance(live.diag, MovingOnlineDiagnoser)
    for n, (topic, msg, stamp) in enumerate(_messages(faulty_bag)):
        if topic == "/odom":
            live.on_odometry(stamp, odometry_state(msg), 0.005 * n)
        else:
            live.on_command(stamp, command_values(msg), 0.005 * n)
    log = read_bag(faulty_bag)
    ref = make_spec(LiveConfig(design=str(design))).diagnoser()
    ref.reset(log.y[0])
    for k in range(log.n):
        rn, _ = ref.evaluate(log.y[k])
        ref.advance(log.y[k], log.u[k])
    assert np.allclose(live.rnorm, rn, rtol=1e-9, atol=1e-15)
    assert live.latch_times == [None if s is None else log.t[0] + s * log.h for s in ref.latch_steps]
    assert live.latch_times[0] is None and live.latch_times[2] is None and 1.5 < live.latch_times[1] < 1.7


@pytest.mark.parametrize("case", ["VX bias", "wheel 2"])
def test_with_sensor_isolation_a_failing_sensor_has_its_own_status_and_no_wheel_is_blamed(case, tmp_path):
    """A figure eight in a bag at the design's 1 ms (the sensor residuals need it: at 100 Hz the sampled commands
    leave them above the threshold, docs/sensors.md), fed message by message to the node's logic with
    sensor_isolation: a VX bias sets 'fdi: sensor VX' to ERROR and no wheel; a wheel fault sets its wheel and no
    sensor; both as `fdi diagnose --sensor-isolation` says on the same bag (the same declared times)."""
    from fdi.trajectory import FigureEight
    kw = dict(sensor_faults="VX:bias:2:0.005") if case == "VX bias" else dict(faults=parse_faults("2", 2.0))
    res = simulate(Scenario(duration=3.5, seed=6, trajectory=FigureEight(0.3, 0.04), **kw))
    bag = write_bag(tmp_path / "run", res.t, res.y, res.u_cmd, cmd_type="Float64MultiArray")
    off = diagnose_log(read_bag(bag), sensor_isolation=True)
    live = _live(sensor_isolation=True)
    for n, (topic, msg, stamp) in enumerate(_messages(bag)):
        now = 100.0 + 0.005 * n
        if topic == "/odom":
            assert live.on_odometry(stamp, odometry_state(msg), now) is None
        else:
            assert live.on_command(stamp, command_values(msg), now) is None
    st = {s.name: s for s in live.statuses(now)}
    assert sorted(st) == sorted([f"fdi: wheel {i}" for i in (1, 2, 3)] + [f"fdi: sensor {c}" for c in
                                                                        ("X", "Y", "phi", "VX", "VY", "Vphi")])
    errors = sorted(n for n, s in st.items() if s.level == ERROR)
    assert errors == (["fdi: sensor VX"] if case == "VX bias" else ["fdi: wheel 2"]), errors
    assert live.sensor_times == pytest.approx(off.summary["sensor_faults"], abs=1e-9)
    want = [off.summary["latch_times"][str(i)] for i in (1, 2, 3)]
    assert all((a is None and b is None) or abs(a - b) < 1e-9 for a, b in zip(live.latch_times, want))


def test_sensor_isolation_comes_from_the_option_or_the_params_file(tmp_path):
    from fdi.cli import build_parser
    from fdi.cli.ros import config_from_args
    assert config_from_args(build_parser().parse_args(["ros", "--sensor-isolation"])).sensor_isolation is True
    assert config_from_args(build_parser().parse_args(["ros"])).sensor_isolation is False
    params = tmp_path / "fdi.yaml"
    params.write_text("fdi:\n  ros__parameters:\n    sensor_isolation: true\n")
    assert config_from_args(build_parser().parse_args(["ros", "--params-file", str(params)])).sensor_isolation
    params.write_text("fdi:\n  ros__parameters:\n    sensor_isolation: sometimes\n")
    with pytest.raises(Exception, match=r"sensor_isolation must be true or false; got 'sometimes'"):
        config_from_args(build_parser().parse_args(["ros", "--params-file", str(params)]))

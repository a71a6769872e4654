"""Robot logs (fdi.studies.logs): CSV and ROS 2 bags in, the diagnoser run offline, bad logs refused."""

import json

import numpy as np
import pytest

from fdi.cli import main
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.logs import LogError, diagnose_log, read_bag, read_log, write_bag, write_diagnosis
from fdi.studies.report import write_simulation


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    """``fdi simulate``'s files for a complete failure of wheel 2 at 3 s (5 s run)."""
    sc = Scenario(faults=parse_faults("2", 3.0), duration=5.0, seed=4)
    res = simulate(sc)
    out = tmp_path_factory.mktemp("sim")
    write_simulation(res, out)
    return res, out


def test_run_csv_round_trips_and_the_offline_diagnoser_reproduces_simulate(faulty_run):
    res, out = faulty_run
    log = read_log(out / "run.csv")
    assert log.h == pytest.approx(1e-3) and log.n == res.t.size
    assert "as logged" in log.method
    assert np.allclose(log.y, res.y, rtol=1e-11, atol=1e-13)
    assert np.allclose(log.u, res.u_cmd, atol=1e-12)
    d = diagnose_log(log, x0=res.scenario.initial_state(), faults=res.scenario.faults, scheme=res.scenario.scheme)
    assert np.allclose(d.rnorm, res.rnorm, rtol=1e-8, atol=1e-12)
    assert d.latch_steps == res.latch_steps
    assert d.summary["latch_times"] == res.summary["latch_times"]
    assert d.summary["isolated"] and d.summary["faulty"] == [2]


def test_diagnose_command_writes_the_files_of_simulate(faulty_run, tmp_path):
    res, out = faulty_run
    dest = tmp_path / "diag"
    assert main(["diagnose", str(out / "run.csv"), "--out", str(dest)]) == 0
    for f in ("summary.json", "run.csv", "residuals.png"):
        assert (dest / f).is_file()
    s = json.loads((dest / "summary.json").read_text())
    assert s["flagged"] == [2] and s["engine"] == "diagnose"
    assert s["latch_times"]["2"] == pytest.approx(res.summary["latch_times"]["2"], abs=2e-3)
    header = (dest / "run.csv").read_text().splitlines()[0].split(",")
    assert header == res.columns()[0]
    # the design file route, with the export's own threshold and window
    design = tmp_path / "design.json"
    assert main(["design", "--json", str(design), "--step", "0.001"]) == 0
    assert main(["diagnose", str(out / "run.csv"), "--design", str(design), "--out", str(tmp_path / "d2")]) == 0
    s2 = json.loads((tmp_path / "d2" / "summary.json").read_text())
    assert s2["latch_times"] == s["latch_times"]


def test_a_bag_written_with_rosbags_reads_back(faulty_run, tmp_path):
    """A real rosbag2 (MCAP) from the simulated run: odometry with the twist in the body frame and JointState
    efforts; read back, rotated to the global frame and resampled, it gives the run's record."""
    res, _ = faulty_run
    from rosbags.rosbag2 import Reader  # the bag is a real one: rosbags' own reader opens it
    bag = write_bag(tmp_path / "run_bag", res.t, res.y, res.u_cmd)
    with Reader(bag) as r:
        assert {c.topic for c in r.connections} == {"/odom", "/wheel_commands"}
        assert r.message_count == 2 * res.t.size
    log = read_bag(bag, step=1e-3)
    assert log.meta["twist_frame"] == "child" and "rotated" in log.method
    assert np.allclose(log.y, res.y, atol=1e-9)
    assert np.allclose(log.u, res.u_cmd, atol=1e-12)
    d = diagnose_log(log, x0=res.scenario.initial_state(), scheme=res.scenario.scheme)
    assert d.latch_steps == res.latch_steps


def test_a_bag_at_odometry_rate_is_resampled(tmp_path):
    """50 Hz odometry and 100 Hz Float64MultiArray commands, resampled to 1 ms: states interpolated linearly,
    commands held; the heading is unwrapped across +-pi."""
    t = np.arange(0, 4.0, 0.02)
    phi = 2.5 + 1.0 * t                                     # turns past pi
    y = np.column_stack([0.1 * t, 0.05 * t, phi, np.full_like(t, 0.1), np.full_like(t, 0.05), np.ones_like(t)])
    y[:, 2] = np.angle(np.exp(1j * phi))                    # as a quaternion gives it: wrapped
    tc = np.arange(0, 4.0, 0.01)
    u = np.column_stack([np.sin(tc), np.cos(tc), tc])
    bag = write_bag(tmp_path / "b", t, y, u, cmd_topic="/cmd", cmd_type="Float64MultiArray", t_cmd=tc)
    log = read_log(bag, step=1e-3, cmd_topic="/cmd")
    assert log.h == 1e-3 and log.t[0] == 0.0 and log.n == 3981
    k = 1234                                               # t = 1.234 s
    assert log.y[k, 2] == pytest.approx(2.5 + 1.234, abs=1e-9)             # unwrapped heading
    assert log.y[k, 0] == pytest.approx(0.1234, abs=1e-9)                   # linear interpolation
    assert np.allclose(log.u[k], u[123])                                     # held from t = 1.23 s
    assert log.y[k, 3:5] == pytest.approx([0.1, 0.05], abs=1e-9)            # global frame, as written


def _csv(path, rows, header="time,y_1,y_2,y_3,y_4,y_5,y_6,tau1_cmd,tau2_cmd,tau3_cmd"):
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def _rows(n=50, h=1e-3):
    return [[k * h, 0, 0, 0, 0.02, 0, 0, -0.05, -0.05, 0.1] for k in range(n)]


@pytest.mark.parametrize("edit,message", [
    (lambda r: r[10].__setitem__(4, "nan"), r"column y_4 \(VX\) is nan at sample 10"),
    (lambda r: r[20].__setitem__(0, 0.0185), "time does not increase at sample 20"),
    (lambda r: [row.__setitem__(0, row[0] + (0.02 if i >= 30 else 0)) for i, row in enumerate(r)],
     "a gap of 0.021 s"),
    (lambda r: r[5].__setitem__(8, "abc"), "not a number"),
])
def test_bad_csv_logs_are_refused_with_one_line_and_nothing_written(tmp_path, capsys, edit, message):
    rows = _rows()
    edit(rows)
    path = _csv(tmp_path / "bad.csv", rows)
    with pytest.raises(LogError, match=message):
        read_log(path)
    out = tmp_path / "out"
    assert main(["diagnose", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fdi: error: log bad.csv")
    assert not out.exists()


def test_missing_columns_are_named_and_a_mapping_reads_them(tmp_path):
    path = _csv(tmp_path / "mine.csv", [[k * 1e-3, 0, 0, 0, 0.02, 0, 0, -0.05, -0.05, 0.1] for k in range(40)],
                header="t,x,y,yaw,vx,vy,wz,m1,m2,m3")
    with pytest.raises(LogError, match=r"missing columns time \(time\), y_1 \(X\)"):
        read_log(path)
    log = read_log(path, columns="time=t,X=x,Y=y,phi=yaw,VX=vx,VY=vy,Vphi=wz,tau1=m1,tau2=m2,tau3=m3")
    assert log.n == 40 and np.allclose(log.u[0], [-0.05, -0.05, 0.1])
    with pytest.raises(LogError, match="unknown field 'speed'"):
        read_log(path, columns="speed=vx")


def test_missing_topics_are_named(faulty_run, tmp_path):
    res, _ = faulty_run
    bag = write_bag(tmp_path / "bag", res.t[:200], res.y[:200], res.u_cmd[:200], cmd_topic="/motors")
    with pytest.raises(LogError, match=r"no topic /wheel_commands .*it has /motors \(sensor_msgs/msg/JointState\), "
                       r"/odom \(nav_msgs/msg/Odometry\)"):
        read_bag(bag)
    assert read_bag(bag, cmd_topic="/motors").n == 200


def test_nonuniform_csv_is_resampled_to_the_step(tmp_path):
    t = np.cumsum(np.r_[0.0, np.full(99, 0.002)])
    rows = [[tk, tk, 0, 0, 0.02, 0, 0, float(k // 10), 0, 0] for k, tk in enumerate(t)]
    log = read_log(_csv(tmp_path / "slow.csv", rows), step=1e-3)
    assert log.h == 1e-3 and log.n == 199 and "resampled" in log.method
    assert log.y[3, 0] == pytest.approx(0.003)
    assert log.u[39, 0] == 1.0 and log.u[40, 0] == 2.0
    d = diagnose_log(log)
    write_diagnosis(d, tmp_path / "o")
    assert (tmp_path / "o" / "run.csv").is_file()


def _path(kind):
    from fdi.trajectory import Circle, FigureEight, Line, Recorded, Spin, Waypoints
    t = np.linspace(0.0, 8.0, 81)
    return {"line": Line(0.04, direction=0.7, spin=0.2), "circle": Circle(0.3, 0.045), "figure8": FigureEight(0.3, 0.045),
            "spin": Spin(0.4), "waypoints": Waypoints([(0, 0), (0.2, 0), (0.2, 0.2), (0, 0.2)], 0.04),
            "recorded": Recorded(t, 0.1 * np.sin(0.5 * t), 0.05 * t, 0.3 * np.sin(0.3 * t))}[kind]


@pytest.mark.parametrize("kind, faults", [("figure8", ""), ("figure8", "2"), ("figure8", "1,3"), ("line", ""),
                                          ("circle", ""), ("spin", ""), ("waypoints", ""), ("recorded", ""),
                                          ("circle", "3")])
def test_a_moving_robots_log_is_diagnosed_as_the_engine_diagnoses_it(tmp_path, kind, faults):
    """Every kind of path (the robot turning and moving), fdi simulate's run.csv given to fdi diagnose with its
    defaults: the body-frame diagnoser from the log's first sample latches at the engine's steps (no flag
    fault-free), and its residuals are the engine's."""
    sc = Scenario(trajectory=_path(kind), duration=8.0, seed=5, stop=False,
                  faults=parse_faults(faults, 5.0) if faults else ())
    res = simulate(sc)
    assert res.scenario.scheme == "decoupled"
    write_simulation(res, tmp_path / "sim")
    assert main(["diagnose", str(tmp_path / "sim" / "run.csv"), "--no-plot", "--no-bag",
                 "--out", str(tmp_path / "d")]) == 0
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert s["scheme"] == "decoupled"
    assert s["latch_times"] == res.summary["latch_times"]
    assert s["flagged"] == [int(f) for f in faults.split(",") if f]
    d = diagnose_log(read_log(tmp_path / "sim" / "run.csv"), x0=res.scenario.initial_state())
    np.testing.assert_allclose(d.rnorm, res.rnorm, rtol=1e-8, atol=1e-12)

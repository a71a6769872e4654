"""Bags as ROS writes them (fdi.studies.logs.read_bag): rosbag2 folders in both storage formats, single .mcap and .db3
files, ROS 1 bags; each diagnosed with the same result, every broken bag refused in one line."""

import json
import shutil

import numpy as np
import pytest

from fdi.cli import main
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.logs import LogError, read_log, write_bag


@pytest.fixture(scope="module")
def run100(tmp_path_factory):
    """A complete failure of wheel 2 at 1.5 s (3 s run), odometry and Float64MultiArray commands at 100 Hz."""
    res = simulate(Scenario(faults=parse_faults("2", 1.5), duration=3.0, seed=4))
    k = np.arange(0, res.t.size, 10)
    return res.t[k], res.y[k], res.u_cmd[k], tmp_path_factory.mktemp("bags")


def _bag(kind, run):
    """The bag of ``run`` in the form ``kind``; returns the path given to the reader."""
    t, y, u, root = run
    dest = root / kind
    if dest.exists():
        return dest
    if kind == "mcap folder":
        return write_bag(dest, t, y, u, cmd_type="Float64MultiArray")
    if kind == "sqlite3 folder":
        return write_bag(dest, t, y, u, storage="sqlite3")
    if kind == "single .mcap":
        return _bag("mcap folder", run) / "mcap folder.mcap"
    if kind == "single .db3":
        return _bag("sqlite3 folder", run) / "sqlite3 folder.db3"
    if kind == "ROS 1 .bag":
        return write_bag(root / "run.bag", t, y, u, storage="ros1", cmd_type="Float64MultiArray")
    if kind == "rosbag2 folder named run.bag":
        dest = root / "named" / "run.bag"
        shutil.copytree(_bag("mcap folder", run), dest)
        return dest
    if kind == "folder without metadata":        # a recording cut short: the storage file only
        dest.mkdir()
        shutil.copy(_bag("mcap folder", run) / "mcap folder.mcap", dest / "rosbag2_0.mcap")
        return dest
    if kind == "split ROS 1 bags":                  # rosbag record --split: one folder of .bag files
        dest.mkdir()
        n = t.size // 2
        write_bag(dest / "run_0.bag", t[:n], y[:n], u[:n], storage="ros1", cmd_type="Float64MultiArray")
        write_bag(dest / "run_1.bag", t[n:], y[n:], u[n:], storage="ros1", cmd_type="Float64MultiArray")
        return dest
    if kind == "sqlite3 without definitions":      # as Humble and earlier record: no message definitions stored
        import sqlite3
        write_bag(dest, t, y, u, storage="sqlite3")
        with sqlite3.connect(dest / f"{kind}.db3") as db:
            db.execute("delete from message_definitions")
        return dest
    raise AssertionError(kind)


KINDS = ["mcap folder", "sqlite3 folder", "single .mcap", "single .db3", "ROS 1 .bag", "rosbag2 folder named run.bag",
         "folder without metadata", "split ROS 1 bags", "sqlite3 without definitions"]


@pytest.fixture(scope="module")
def reference(run100):
    """``fdi diagnose`` on the MCAP folder."""
    out = run100[3] / "ref"
    assert main(["diagnose", str(_bag("mcap folder", run100)), "--no-plot", "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text()), read_log(_bag("mcap folder", run100))


@pytest.mark.parametrize("kind", KINDS)
def test_every_form_of_bag_gives_the_same_diagnosis(run100, reference, kind, tmp_path):
    ref_summary, ref_log = reference
    bag = _bag(kind, run100)
    log = read_log(bag)
    assert log.meta["format"] == ("rosbag1" if "ROS 1" in kind else "rosbag2")
    assert log.n == ref_log.n and np.array_equal(log.y, ref_log.y) and np.array_equal(log.u, ref_log.u)
    assert main(["diagnose", str(bag), "--no-plot", "--out", str(tmp_path / "d")]) == 0
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert s["flagged"] == [2] == ref_summary["flagged"]
    assert s["latch_times"] == ref_summary["latch_times"]
    assert 1.5 < s["latch_times"]["2"] < 1.7


def _broken(kind, run, root):
    t, y, u, _ = run
    good = _bag("mcap folder", run)
    if kind == "truncated .mcap":
        p = root / "cut.mcap"
        p.write_bytes((good / "mcap folder.mcap").read_bytes()[:4000])
    elif kind == "not a database":
        p = root / "junk.db3"
        p.write_bytes(b"not a bag " * 50)
    elif kind == "not a ROS 1 bag":
        p = root / "junk.bag"
        p.write_bytes(b"not a bag " * 50)
    elif kind == "bad metadata":
        p = root / "meta"
        shutil.copytree(good, p)
        (p / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    elif kind == "empty folder":
        p = root / "empty"
        p.mkdir()
    elif kind == "wrong type":
        p = write_bag(root / "wrong", t, y, u, odom_topic="/pose", cmd_topic="/odom")
    elif kind == "empty topic":
        p = write_bag(root / "none", t[:0], y[:0], u, t_cmd=t)
    else:
        raise AssertionError(kind)
    return p


@pytest.mark.parametrize("kind,message", [
    ("truncated .mcap", r"bag cut.mcap: cannot be read as a ROS 2 bag"),
    ("not a database", r"bag junk.db3: cannot be read as a ROS 2 bag .*not a database"),
    ("not a ROS 1 bag", r"bag junk.bag: cannot be read as a ROS 1 bag"),
    ("bad metadata", r"bag meta: cannot be read as a ROS 2 bag .*YAML"),
    ("empty folder", r"bag empty: a folder without metadata.yaml, .mcap, .db3 or .bag files"),
    ("wrong type", r"bag wrong: topic /odom carries sensor_msgs/msg/JointState; expected nav_msgs/msg/Odometry"),
    ("empty topic", r"bag none: topic /odom has 0 message\(s\)"),
])
def test_a_broken_bag_is_one_line_and_nothing_is_written(run100, tmp_path, capsys, kind, message):
    bag = _broken(kind, run100, tmp_path)
    with pytest.raises(LogError, match=message):
        read_log(bag)
    out = tmp_path / "out"
    assert main(["diagnose", str(bag), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"fdi: error: bag {bag.name}"), err
    assert not out.exists()


def test_a_missing_topic_lists_the_topics_and_their_types(run100, tmp_path, capsys):
    t, y, u, _ = run100
    bag = write_bag(tmp_path / "b", t, y, u, cmd_topic="/effort_controller/commands", cmd_type="Float64MultiArray")
    assert main(["diagnose", str(bag), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fdi: error: bag b: no topic /wheel_commands for the wheel commands (sensor_msgs/msg/JointState or "
                   "std_msgs/msg/Float64MultiArray); it has /effort_controller/commands "
                   "(std_msgs/msg/Float64MultiArray), /odom (nav_msgs/msg/Odometry) (choose with "
                   "--odom-topic/--cmd-topic)"]
    assert main(["diagnose", str(bag), "--cmd-topic", "/effort_controller/commands", "--no-plot",
                 "--out", str(tmp_path / "o")]) == 0


def test_the_diagnosis_as_an_mcap_bag_the_node_would_have_published(run100, tmp_path):
    """``write_diagnosis(..., bag=True)``: diagnosis.mcap with /diagnostics (a DiagnosticArray a second and at the
    latch) and /fdi/residuals (the norms every 10 ms), readable by rosbags as a single MCAP file."""
    from rosbags.highlevel import AnyReader

    from fdi.studies.logs import diagnose_log, write_diagnosis
    log = read_log(_bag("mcap folder", run100))
    d = diagnose_log(log)
    write_diagnosis(d, tmp_path, plot=False, bag=True)
    path = tmp_path / "diagnosis.mcap"
    assert path.is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["diagnosis.mcap", "run.csv",
                                                                              "summary.json"]
    arrays, residuals = [], []
    with AnyReader([path]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == {"/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                         "/fdi/residuals": "std_msgs/msg/Float64MultiArray"}
        for c, stamp, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            (arrays if c.topic == "/diagnostics" else residuals).append((stamp * 1e-9, m))
    lt2 = log.t[0] + d.latch_steps[1] * log.h
    assert np.allclose([t for t, _ in arrays], [0.0, 1.0, lt2, lt2 + 1.0])      # 1 Hz, and at once at the latch
    for t, m in arrays:
        assert [s.name for s in m.status] == ["fdi: wheel 1", "fdi: wheel 2", "fdi: wheel 3"]
        levels = [int(s.level) for s in m.status]
        assert levels == ([0, 2, 0] if t >= lt2 - 1e-9 else [0, 0, 0])
        kv = {k.key: k.value for k in m.status[1].values}
        assert kv["latch_time"] == ("none" if t < lt2 - 1e-9 else f"{lt2:.6f}") and kv["threshold"] == "0.0008"
    assert len(residuals) == len(range(0, log.n, 10))
    assert np.allclose([m.data for _, m in residuals], d.rnorm[::10])


def test_on_your_robot_calibrate_from_a_bag_then_diagnose_bags_of_a_robot_that_moves(tmp_path, capsys):
    """The README's chain on bags as ROS writes them: a fault-free bag (folder, MCAP) of a robot whose controller and
    odometry run at 100 Hz driving a figure eight; fdi calibrate from it (the decoupled scheme by default, at the
    bag's own rate);
    fdi diagnose with that design.json on other bags: no flag fault-free while turning, and wheel 3 alone when it
    fails.  The fixed design at the paper's point false-alarms on the same fault-free bag."""
    from fdi.trajectory import Circle, FigureEight

    def bag(name, traj, faults, seed):
        res = simulate(Scenario(trajectory=traj, duration=24.0, seed=seed, stop=False, h=0.01,
                                faults=parse_faults(faults, 16.0) if faults else ()))
        return write_bag(tmp_path / name, res.t, res.y, res.u_cmd, storage="mcap")

    calib = bag("calib_bag", FigureEight(0.3, 0.04), "", 11)
    quiet = bag("quiet_bag", Circle(0.3, 0.04, direction=1.0), "", 12)
    broken = bag("wheel3_bag", FigureEight(0.3, 0.04, axis=-0.5), "3", 13)
    assert main(["calibrate", str(calib), "--far", "0.1/h", "--far-hours", "0.3", "--no-delays",
                 "--out", str(tmp_path / "cal")]) == 0
    design = json.loads((tmp_path / "cal" / "design.json").read_text())
    assert design["scheme"] == "decoupled" and design["discrete"][0]["h"] == pytest.approx(0.01)  # the bag's own rate
    for name, path, want in (("quiet", quiet, []), ("broken", broken, [3])):
        assert main(["diagnose", str(path), "--design", str(tmp_path / "cal" / "design.json"), "--no-plot",
                     "--out", str(tmp_path / name)]) == 0
        s = json.loads((tmp_path / name / "summary.json").read_text())
        assert s["flagged"] == want and s["scheme"] == "decoupled", (name, s["latch_times"])
        if want:
            assert 16.0 < s["latch_times"]["3"] < 16.2, s["latch_times"]
    assert main(["diagnose", str(quiet), "--scheme", "fixed", "--no-plot", "--out", str(tmp_path / "fixed")]) == 0
    assert json.loads((tmp_path / "fixed" / "summary.json").read_text())["flagged"]
    capsys.readouterr()

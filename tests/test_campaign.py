"""Campaigns: rows equal single runs, resume, Dask = local = 1 worker = 2 workers, statistics, errors."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import poisson

from fdi.cli import main
from fdi.simulation import Scenario, run_kernel, simulate
from fdi.studies.campaign import (
    CampaignError,
    first_crossings,
    load_campaign,
    parse_campaign,
    read_rows,
    run_campaign,
    scenario_from_params,
)
from fdi.studies.campaign_stats import poisson_rate
from fdi.trajectory import max_speed

REPO = Path(__file__).resolve().parents[1]

SMALL = """
name = "small"
seeds = [3, 7]

[base]
duration = 4.0
fault_time = 2.5

[grid]
faults = ["none", "1", "2,3"]
severity = [0.6, 1.0]

[tradeoff]
thresholds = [2e-4, 5e-4, 8e-4, 1.6e-3, 5e-3]
"""


def _strip(rows):
    """Rows without the wall-clock field, in run order."""
    return sorted(({k: v for k, v in r.items() if k != "elapsed"} for r in rows), key=lambda r: r["index"])


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def small_one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    res = run_campaign(parse_campaign(SMALL), out, workers=1, progress=False)
    return out, res


def test_rows_equal_single_runs(small_one_worker, tmp_path):
    _, res = small_one_worker
    rows = res["rows"]
    # fault-free runs do not depend on the severity: one per seed
    assert len(rows) == 2 * (1 + 2 * 2) and all(r["status"] == "ok" for r in rows)
    keys = ("faulty", "fault_time", "latch_times", "detection_delay", "isolation_delay", "isolated", "missed",
            "false_alarms", "wrong_flags", "stopped", "stop_time", "peak_pre_fault", "peak_post_fault")
    for row in rows:
        p = row["params"]
        faults = ",".join(map(str, p["faults"])) or "none"
        sc = Scenario.from_options(faults=faults, fault_time=2.5, severity=p["severity"], duration=4.0,
                                   seed=p["seed"])
        s = simulate(sc).summary
        assert {k: row[k] for k in keys} == {k: s[k] for k in keys}
        # the crossing of the grid point equal to the run's threshold is its latch
        for i in range(3):
            lt = row["latch_times"][str(i + 1)]
            assert row["cross"][i][2] == (-1 if lt is None else round(lt / 1e-3))
    # and one through the command line, `fdi simulate`, as a user would
    row = next(r for r in rows if r["params"]["faults"] == [2, 3] and r["params"]["severity"] == 0.6)
    sim_out = tmp_path / "sim"
    assert main(["simulate", "--faults", "2,3", "--fault-time", "2.5", "--severity", "0.6", "--duration", "4",
                 "--seed", str(row["params"]["seed"]), "--out", str(sim_out)]) == 0
    s = json.loads((sim_out / "summary.json").read_text())
    assert {k: row[k] for k in keys} == {k: s[k] for k in keys}


def test_kernel_crossings_match_trace():
    grid = np.geomspace(1e-4, 2e-3, 15)
    sc = Scenario.from_options(faults="1", fault_time=1.5, duration=2.5, seed=4, stop=False)
    out = run_kernel(sc, record=True, grid=grid)
    assert np.array_equal(out["cross"], first_crossings(out["rnorm"], grid))


def test_summary_files_and_stats(small_one_worker):
    out, res = small_one_worker
    for f in ("rows.jsonl", "campaign.toml", "summary.json", "summary.md", "tradeoff.png", "delay_histogram.png",
              "isolation_map.png"):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == 10 and s["errors"] == 0
    (g,) = s["groups"]
    assert list(g["fault_sets"]) == ["none", "1", "2+3"]
    for name in ("1", "2+3"):
        st = g["fault_sets"][name]
        assert st["runs"] == 4
        assert st["isolated"] + st["missed_detections"] + st["wrong_isolations"] + st["false_alarms_before_fault"] == 4
        rows = [r for r in res["rows"] if "+".join(map(str, r["faulty"])) == name and r["isolated"]]
        d = [r["isolation_delay"] for r in rows if not r["false_alarms"]]
        if st["isolated"] == len(d):
            assert st["isolation_delay"]["max"] == pytest.approx(max(d))
            assert st["isolation_delay"]["median"] == pytest.approx(float(np.median(d)))
    # isolation-rate map over the one setting that varies among faulty runs
    assert g["isolation_map"]["axes"] == ["severity"]
    # fault-free exposure: 4 s per fault-free run and 2.5 s before each fault, when no false alarm
    fa = g["false_alarm"]
    if fa["events"] == 0:
        assert fa["hours"] == pytest.approx((2 * 4.0 + 8 * 2.5) / 3600)
    # the trade-off at the run's own threshold (8e-4, stop=true) agrees with the rows and is exact
    t = g["tradeoff"][2]
    assert t["threshold"] == 8e-4 and t["exact_fraction"] == 1.0
    assert t["false_alarm_runs"] == sum(bool(r["false_alarms"]) for r in res["rows"])


def test_resume_after_partial_run(small_one_worker, tmp_path):
    _, full = small_one_worker
    c = parse_campaign(SMALL)
    part = run_campaign(c, tmp_path, workers=1, progress=False, limit=5)
    assert part["ran"] == 5 and part["missing"] == 5 and part["summary"] is None
    with open(tmp_path / "rows.jsonl", "a") as fh:  # a line torn by the interruption
        fh.write('{"id": "abc", "ind')
    with pytest.raises(CampaignError, match="--resume"):
        run_campaign(c, tmp_path, workers=1, progress=False)
    res = run_campaign(c, tmp_path, workers=2, progress=False, resume=True)
    assert res["ran"] == 5 and res["missing"] == 0
    lines = (tmp_path / "rows.jsonl").read_text().splitlines()
    ids = [json.loads(x)["id"] for x in lines]
    assert len(ids) == len(set(ids)) == 10
    assert _strip(res["rows"]) == _strip(full["rows"])
    again = run_campaign(c, tmp_path, workers=1, progress=False, resume=True)
    assert again["ran"] == 0 and len((tmp_path / "rows.jsonl").read_text().splitlines()) == 10


def test_resume_after_kill(tmp_path):
    """Kill a running `fdi campaign` process group, then resume: every run exactly once."""
    text = "name = 'killed'\nseeds = 240\n[base]\nduration = 8.0\nfault_time = 5.0\n[grid]\nfaults = ['none', '1']\n"
    f = _write(tmp_path, text)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fdi", "campaign", str(f), "--out", str(out), "--workers", "1"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rows_file = out / "rows.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if rows_file.exists() and rows_file.stat().st_size > 0:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept, _ = read_rows(rows_file)
    assert 0 < len(kept) < 480, "the kill should land while the campaign runs"
    res = run_campaign(load_campaign(f), out, workers=2, progress=False, resume=True)
    assert res["missing"] == 0 and res["ran"] == 480 - len(kept)
    ids = [json.loads(x)["id"] for x in rows_file.read_text().splitlines()]
    assert len(ids) == len(set(ids)) == 480
    assert all(r["status"] == "ok" for r in res["rows"])


def test_two_workers_equal_one(small_one_worker, tmp_path):
    _, one = small_one_worker
    two = run_campaign(parse_campaign(SMALL), tmp_path, workers=2, progress=False)
    assert _strip(two["rows"]) == _strip(one["rows"])
    s1 = json.loads((small_one_worker[0] / "summary.json").read_text())
    s2 = json.loads((tmp_path / "summary.json").read_text())
    assert s1 == s2


def test_dask_local_cluster_equals_local(small_one_worker, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, one = small_one_worker
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        res = run_campaign(parse_campaign(SMALL), tmp_path, scheduler=cl.scheduler_address, progress=False)
        assert _strip(res["rows"]) == _strip(one["rows"])
        # and through the command line
        f = _write(tmp_path, SMALL)
        assert main(["campaign", str(f), "--out", str(tmp_path / "cli"), "--scheduler", cl.scheduler_address]) == 0
    rows, _ = read_rows(tmp_path / "cli" / "rows.jsonl")
    assert _strip(rows.values()) == _strip(one["rows"])


def test_false_alarm_statistics_known_cases(tmp_path):
    text = """
name = "fa"
seeds = 6
[base]
duration = 3.0
stop = false
[grid]
threshold = [1e-7, 10.0]
[tradeoff]
thresholds = [1e-7, 1e-3, 10.0]
"""
    res = run_campaign(parse_campaign(text), tmp_path, workers=1, progress=False)
    groups = {g["settings"]["threshold"]: g for g in res["summary"]["groups"]}
    low, high = groups[1e-7], groups[10.0]
    # every fault-free run alarms at once with a threshold far below the noise
    assert low["fault_sets"]["none"] == {"runs": 6, "false_alarm_runs": 6, "false_alarm_fraction": 1.0}
    assert low["false_alarm"]["events"] == 6
    first = [min(t for t in r["latch_times"].values() if t is not None) for r in res["rows"]
             if r["params"]["threshold"] == 1e-7]
    assert low["false_alarm"]["hours"] == pytest.approx(sum(first) / 3600)
    # none does with a threshold far above it: rate 0, the bound from 18 s of exposure
    T = 6 * 3.0 / 3600
    assert high["fault_sets"]["none"]["false_alarm_runs"] == 0
    fa = high["false_alarm"]
    assert fa["events"] == 0 and fa["rate_per_hour"] == 0 and fa["hours"] == pytest.approx(T)
    assert fa["upper"] == pytest.approx(-math.log(0.05) / T)
    assert fa["ci"] == pytest.approx([0.0, -math.log(0.025) / T])
    # the trade-off from the crossings says the same, whatever threshold the runs had
    for g in (low, high):
        assert g["tradeoff"][0]["false_alarm_runs"] == 6 and g["tradeoff"][-1]["false_alarm_runs"] == 0
        assert g["tradeoff"][-1]["false_alarm"]["hours"] == pytest.approx(T)


@pytest.mark.parametrize("k", [0, 1, 4, 30])
def test_garwood_bounds_are_exact(k):
    """The Garwood bounds are the rates at which observing k (or fewer / more) events has probability a/2."""
    T = 2.5
    r = poisson_rate(k, T)
    lo, hi = r["ci"]
    assert poisson.cdf(k, hi * T) == pytest.approx(0.025, rel=1e-9)
    assert poisson.cdf(k, r["upper"] * T) == pytest.approx(0.05, rel=1e-9)
    if k:
        assert poisson.sf(k - 1, lo * T) == pytest.approx(0.025, rel=1e-9)
    else:
        assert lo == 0.0
    assert r["rate_per_hour"] == k / T


def test_failing_run_is_recorded(tmp_path):
    text = """
name = "fails"
seeds = 2
[base]
duration = 2.0
fault_time = 1.0
faults = "1"
[grid]
poles = ["default", [-100.0, -120.0, -130.0]]
"""
    res = run_campaign(parse_campaign(text), tmp_path, workers=2, progress=False)
    bad = [r for r in res["rows"] if r["status"] == "error"]
    good = [r for r in res["rows"] if r["status"] == "ok"]
    assert len(bad) == 2 and len(good) == 2 and res["failed"] == 2
    assert all(r["params"]["poles"] == [-100.0, -120.0, -130.0] for r in bad)
    assert all(r["error"].startswith("DesignError") and "3 poles given, expected 4" in r["error"] for r in bad)
    s = res["summary"]
    assert s["errors"] == 2 and s["ok"] == 2 and len(s["error_examples"]) == 2
    assert s["groups"][0]["fault_sets"]["1"]["runs"] == 2
    assert "3 poles given" in (tmp_path / "summary.md").read_text()


@pytest.mark.parametrize("text, match", [
    ("sedes = 3", r"unknown key 'sedes'"),
    ("duration = 3.0", r"unknown key 'duration'.*\[base\]"),
    ("engine = 'gpu'", r"engine = 'gpu': expected one of 'fast', 'cosim'"),
    ("seeds = 0", r"seeds = 0: expected a positive count"),
    ("seeds = [1, 1]", r"seeds = \[1, 1\]: a seed is listed twice"),
    ("[grid]\nseverity = [0.5, 1.5]", r"grid.severity\[1\] = 1.5: expected a number <= 1.0"),
    ("[grid]\nseverity = 0.5", r"grid.severity = 0.5: expected a non-empty list"),
    ("[grid]\nfaults = ['1', '4']", r"grid.faults\[1\] = '4': expected distinct actuator numbers"),
    ("[base]\nwindow = -0.1", r"base.window = -0.1: expected a number > 0.0"),
    ("[base]\nthreshhold = 1e-3", r"base: unknown setting 'threshhold'"),
    ("[base]\nplant_scale = {mass = 1.1}", r"base.plant_scale.mass: unknown robot parameter"),
    ("[base]\nstop = 'yes'", r"base.stop = 'yes': expected true or false"),
    ("[random]\nsamples = 3\nseverity = {uniform = [0.0, 1.0]}", r"random.severity.uniform\[0\] = 0.0"),
    ("[random]\nsamples = 3\nphi = {gauss = [0, 1]}", r"random.phi = \{'gauss': \[0, 1\]\}: expected one of"),
    ("[grid]\nphi = [0.0]\n[random]\nsamples = 2\nphi = {uniform = [0, 1]}", r"random.phi: 'phi' is also in \[grid\]"),
    ("[tradeoff]\nthresholds = [1e-3, 1e-4]", r"tradeoff.thresholds = .*: expected strictly increasing"),
    ("[map]\naxes = ['colour']", r"map.axes = \['colour'\]"),
    ("[grid]\nseverity = [1.0, 1.0]", r"grid.severity = \[1.0, 1.0\]: a value is listed twice"),
    ("seeds = ", r"not valid TOML"),
    ("[random]\nphi = {uniform = [0, 1]}", r"random.samples is missing"),
    # settings that contradict each other, refused at load time naming each and where it comes from
    ("[base]\nfaults = '1'\nfault_time = 40.0", r"run 0: fault_time = 40.0 \(base.fault_time\) is not before "
     r"duration = 35.0 \(the default\): the fault would never happen"),
    ("[base]\nfaults = '1'\n[grid]\nfault_time = [10.0, 40.0]", r"run 1: fault_time = 40.0 \(grid.fault_time\)"),
    ("[base]\nduration = 5.0\nfaults = '1'\n[random]\nsamples = 8\nfault_time = {uniform = [1.0, 9.0]}",
     r"fault_time = [\d.]+ \(random.fault_time\) is not before duration = 5.0 \(base.duration\)"),
    ("[base]\nh = 0.5\nwindow = 0.1", r"run 0: window = 0.1 \(base.window\) is shorter than h = 0.5 \(base.h\)"),
    ("[base]\nwindow = 100.0", r"window = 100.0 \(base.window\) is longer than duration = 35.0 \(the default\)"),
    ("[base]\nduration = 0.0005", r"h = 0.001 \(the default\) is longer than duration = 0.0005 \(base.duration\)"),
    # sizes: counted before anything is expanded or allocated
    ("seeds = 1000000000000", r"expands to 1,000,000,000,000 runs \(1000000000000 seeds\), above the bound of "
     r"100,000 runs \(MAX_RUNS\); .* --max-runs 1000000000000"),
    ("seeds = 100\n[grid]\nseverity = [0.2, 0.4, 0.6, 0.8, 1.0]\nfault_time = [1.0, 2.0, 3.0, 4.0]\n"
     "threshold = [1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3]\nwindow = [0.05, 0.1, 0.2, 0.4]\n"
     "[random]\nsamples = 10\nphi = {uniform = [0, 1]}",
     r"expands to 400,000 runs \(5 severity x 4 fault_time x 5 threshold x 4 window x 10 random draws x 100 "
     r"seeds\)"),
    ("[tradeoff]\nthresholds = {geomspace = [1e-4, 1e-2, 1000000000]}", r"expected an integer count from 2 to 1000"),
    ("[base]\nfaults = '1'\nfault_time = 34.9995", r"run 0: fault_time = 34.9995 \(base.fault_time\) is after "
     r"the last sample of the run \(34.999 s at h = 0.001 \(the default\)\): the fault would never act"),
    ("[base]\nduration = 1e308\nh = 1e-308\nwindow = 1e-3", r"duration = 1e\+308 \(base.duration\) at h = 1e-308 "
     r"\(base.h\) is inf steps, more than a run can count"),
    ("[base]\nduration = 1e9\ntrajectory = {name = 'spin', rate = 0.5}", r"run 0 of the campaign needs 131.0 TiB of memory \(1,000,000,000,"
     r"000 steps .*the trajectory's reference sampled up front and the moving averages' buffers, no traces\); "
     r"the limit is"),
    ("[base]\nduration = 1e9\nwindow = 1e8", r"run 0 of the campaign needs 13.1 TiB of memory .*window 1e\+08 s; the "
     r"moving averages' buffers, no traces\); the limit is .*: shorten its duration or window, or lengthen its step"),
])
def test_bad_campaign_files(text, match, tmp_path, capsys):
    with pytest.raises(CampaignError, match=match):
        parse_campaign(text)
    f = _write(tmp_path, text)
    assert main(["campaign", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fdi: error: ")


def test_cli_refuses_to_overwrite(small_one_worker, capsys):
    out, _ = small_one_worker
    f = out / "campaign.toml"
    assert main(["campaign", str(f), "--out", str(out), "--workers", "1"]) == 2
    assert "already holds 10 rows; pass --resume" in capsys.readouterr().err
    assert main(["campaign", str(f), "--out", str(out), "--resume"]) == 0


def test_random_sampling_and_mismatch_are_reproducible():
    text = """
seeds = 2
[base]
duration = 2.0
[random]
samples = 4
seed = 11
fault_time = {uniform = [0.5, 1.5]}
faults = {choice = ["1", "3"]}
plant_scale = {M = {uniform = [0.9, 1.1]}}
"""
    a, b = parse_campaign(text), parse_campaign(text)
    assert [r.id for r in a.runs] == [r.id for r in b.runs] and len(a) == 8
    assert a.varying == ["faults", "fault_time", "plant_scale", "seed"]
    for r in a.runs:
        assert 0.5 <= r.params["fault_time"] < 1.5 and 0.9 <= r.params["plant_scale"]["M"] < 1.1
        assert r.params["design_scale"] == {}
    c = parse_campaign(text.replace("seed = 11", "seed = 12"))
    assert not {r.id for r in a.runs} & {r.id for r in c.runs}


def test_example_campaign_loads():
    c = load_campaign(REPO / "examples" / "campaign.toml")
    assert len(c) == (1 + 6 * 2 * 2) * 10 and c.engine == "fast"


def test_cosim_engine_equals_fast_engine(fmu_dir, tmp_path):
    """The cosim engine (the five FMUs, and a swapped plant FMU) gives the fast engine's latches."""
    pytest.importorskip("fdi.fmi.master")
    import shutil
    shutil.copy(fmu_dir / "RobotPlant.fmu", tmp_path / "OtherPlant.fmu")
    text = f"""
seeds = [5]
[base]
duration = 1.2
fault_time = 1.0
[grid]
faults = ["none", "3", "1,2"]
[cosim]
fmu_dir = "{fmu_dir}"
"""
    fast = run_campaign(parse_campaign(text), tmp_path / "fast", workers=1, progress=False)
    keys = ("faulty", "latch_times", "detection_delay", "isolation_delay", "false_alarms", "wrong_flags")
    for plant in ("", f'plant = "{tmp_path / "OtherPlant.fmu"}"\n'):
        co = run_campaign(parse_campaign("engine = 'cosim'\n" + text + plant), tmp_path / f"co{len(plant)}",
                          workers=2, progress=False)
        assert all(r["status"] == "ok" for r in co["rows"]), [r.get("error") for r in co["rows"]]
        for a, b in zip(fast["rows"], co["rows"]):
            assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
            # same arithmetic in another order (FMU by FMU): equal to rounding
            assert b["peak_pre_fault"] == pytest.approx(a["peak_pre_fault"], rel=1e-9)
        assert any(r["latch_times"]["3"] is not None for r in co["rows"])


def test_cosim_engine_records_missing_fmus(tmp_path):
    pytest.importorskip("fdi.fmi.master")
    text = f"engine = 'cosim'\nseeds = 2\n[base]\nduration = 0.5\n[cosim]\nfmu_dir = '{tmp_path / 'nowhere'}'\n"
    res = run_campaign(parse_campaign(text), tmp_path / "o", workers=1, progress=False)
    assert res["failed"] == 2 and all(r["status"] == "error" for r in res["rows"])
    assert all("nowhere" in r["error"] for r in res["rows"])


def test_spawned_workers_give_the_same_rows(small_one_worker, tmp_path):
    """From a process with threads the pool spawns fresh workers instead of forking: same rows."""
    import threading
    _, one = small_one_worker
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        res = run_campaign(parse_campaign(SMALL), tmp_path, workers=2, progress=False, summarize=False)
    finally:
        stop.set()
        t.join()
    assert _strip(res["rows"]) == _strip(one["rows"])


TRAJ = """
name = "moving"
seeds = [4]

[base]
duration = 8.0

[grid]
scheme = ["decoupled", "fixed"]
faults = ["none", "2", "1,3"]

[random]
samples = 2
seed = 3
trajectory = {choice = [{name = "circle", heading = "tangent"}, {name = "figure8", heading = "tangent"}, "spin"]}
trajectory_params = {radius = {uniform = [0.2, 0.5]}, size = {uniform = [0.2, 0.5]}, heading = {uniform = [-3.1416, 3.1416]}, speed_fraction = {uniform = [0.5, 1.0]}}
fault_time = {uniform = [5.0, 7.0]}
severity = {choice = [0.5, 1.0]}
"""


def test_trajectory_campaign(tmp_path):
    c = parse_campaign(TRAJ)
    assert len(c) == 2 * 3 * 2 and {"trajectory", "trajectory_params", "scheme"} <= set(c.varying)
    res = run_campaign(c, tmp_path, workers=1, progress=False)
    assert res["failed"] == 0, [r.get("error") for r in res["rows"]]
    for row in res["rows"]:
        p = row["params"]
        sc = scenario_from_params(p)
        # the speed (the spin's rate) is the drawn fraction of what the torque limit allows, within it
        field = type(sc.trajectory).speed_field
        top = max_speed(sc.trajectory, p["duration"], p["tau_max"])
        assert getattr(sc.trajectory, field) == pytest.approx(p["trajectory_params"]["speed_fraction"] * top, rel=1e-5)
        assert row["scheme"] == p["scheme"] and row["stop_mode"] == "hold"
        assert row["trajectory"] == sc.trajectory.as_dict()
        # a row is the single run of its scenario
        s = simulate(sc).summary
        assert {k: row[k] for k in ("latch_times", "isolated", "stop_time")} == {k: s[k] for k in
                                                                              ("latch_times", "isolated", "stop_time")}
    groups = {g["settings"]["scheme"]: g for g in res["summary"]["groups"]}
    dec, fix = groups["decoupled"], groups["fixed"]
    assert dec["false_alarm"]["events"] == 0 and dec["fault_sets"]["2"]["isolation_rate"] == 1.0
    assert fix["false_alarm"]["events"] > 0                   # the fixed design false-alarms once the robot turns
    assert {st["faults"] for st in dec["by_severity"]} >= {"single", "concurrent"}
    md = (tmp_path / "summary.md").read_text()
    assert "## scheme=decoupled" in md and "## scheme=fixed" in md and "By severity" in md


@pytest.mark.parametrize("text, match", [
    ("[base]\ntrajectory = 'zigzag'", r"base.trajectory = 'zigzag': expected a trajectory among line, circle"),
    ("[base]\ntrajectory = {radius = 0.3}", r"base.trajectory = .*expected \"none\", a trajectory name"),
    ("[base]\ntrajectory_params = {radious = 0.3}", r"unknown trajectory parameter 'radious'"),
    ("[base]\ntrajectory = 'circle'\ntrajectory_params = {speed = 0.04}", r"run 0 .*circle needs the parameter radius"),
    ("[base]\ntrajectory = 'circle'\ntrajectory_params = {radius = 0.3, speed_fraction = 1.5}",
     r"base.trajectory_params.speed_fraction = 1.5: expected a number <= 1.0"),
    ("[base]\nscheme = 'moving'", r"base.scheme = 'moving': expected one of 'decoupled', 'fixed'"),
    ("[base]\nstop_mode = 'hold'", r"run 0: stop_mode = 'hold' needs a trajectory"),
    ("[base]\ntrajectory = {name = 'waypoints', path = 'nowhere.csv', speed = 0.05}", r"run 0 .*cannot be read"),
])
def test_bad_trajectory_settings(text, match):
    with pytest.raises(CampaignError, match=match):
        parse_campaign(text)


def test_trajectory_example_loads():
    c = load_campaign(REPO / "examples" / "trajectories.toml")
    ff = [r for r in c.runs if not r.params["faults"]]
    schemes = {r.params["scheme"] for r in c.runs}
    assert schemes == {"decoupled", "fixed"}
    for s in schemes:
        hours = sum(r.params["duration"] for r in ff if r.params["scheme"] == s) / 3600
        assert hours >= 10.0
    faulty = [r for r in c.runs if r.params["faults"]]
    assert {r.params["severity"] for r in faulty} == {0.5, 1.0}
    assert {len(r.params["faults"]) for r in faulty} == {1, 2}


# ---------------------------------------------------------------------------------------------------------------
# hostile input and faults: counted before expanded, nothing lost on resume, nothing left running


def test_max_runs_raises_the_bound(tmp_path, capsys):
    with pytest.raises(CampaignError, match=r"expands to 6 runs \(3 faults x 2 seeds\), above the bound of 5 runs; "
                                            r".* --max-runs 6"):
        parse_campaign(SMALL.replace("severity = [0.6, 1.0]", ""), max_runs=5)
    assert len(parse_campaign(SMALL, max_runs=12)) == 10   # fault-free runs with two severities count once
    f = _write(tmp_path, "seeds = 200001\n[base]\nduration = 1.0\nfault_time = 0.5\n")
    t = time.perf_counter()
    assert main(["campaign", str(f), "--out", str(tmp_path / "o")]) == 2
    assert time.perf_counter() - t < 2 and "expands to 200,001 runs" in capsys.readouterr().err
    assert len(load_campaign(f, max_runs=200001)) == 200001


def test_run_ids_from_the_seed_template_are_the_ids_of_the_settings():
    """The expansion encodes a combination's settings once and puts each seed in (fdi.studies.campaign._id_template):
    every id equals the SHA-1 of the run's whole settings, as rows written before were identified."""
    from fdi.studies.campaign import _run_id
    camp = parse_campaign(SMALL + "\n[random]\nsamples = 3\nseed = 4\nwindow = {uniform = [0.05, 0.2]}\n")
    extra = {"engine": camp.engine, "thresholds": camp.thresholds, "cosim": {}}
    assert len({r.id for r in camp.runs}) == len(camp.runs) > 10
    assert all(r.id == _run_id(r.params, extra) for r in camp.runs)


def test_resume_keeps_the_rows_after_a_bad_line(small_one_worker, tmp_path, capsys):
    src, full = small_one_worker
    lines = (src / "rows.jsonl").read_text().splitlines(keepends=True)
    assert len(lines) == 10
    lines[3] = lines[3][:60] + "\n"                                       # line 4: not JSON
    lines[6] = "[1, 2]\n"                                                 # line 7: JSON, not a row
    lines[7] = json.dumps({"id": lines[7][7:23], "index": 7, "params": {}, "status": "ok"}) + "\n"  # no results
    out = tmp_path / "o"
    out.mkdir()
    (out / "rows.jsonl").write_text("".join(lines) + '{"id": "torn')       # line 11: torn by a kill
    before = (out / "rows.jsonl").read_bytes()
    f = _write(tmp_path, SMALL)
    assert main(["campaign", str(f), "--out", str(out), "--workers", "1"]) == 2     # nothing touched without --resume
    assert "already holds 7 rows and 4 lines that are not rows; pass --resume" in capsys.readouterr().err
    assert (out / "rows.jsonl").read_bytes() == before
    kept, bad = read_rows(out / "rows.jsonl")
    assert len(kept) == 7 and [b["line"] for b in bad] == [4, 7, 8, 11]
    assert main(["campaign", str(f), "--out", str(out), "--workers", "1", "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"4 lines that are not a row set aside into {out / 'rows.jsonl.bad'}: line 4 (not JSON" in err
    assert "7 rows kept, the runs without one run again" in err and "Traceback" not in err
    aside = [json.loads(x) for x in (out / "rows.jsonl.bad").read_text().splitlines()]
    assert [a["line"] for a in aside] == [4, 7, 8, 11] and aside[0]["text"] == lines[3].rstrip("\n")
    assert aside[1]["reason"].startswith("a JSON list, not a row") and "torn last line" in aside[3]["reason"]
    assert "a JSON object without 'faulty'" in aside[2]["reason"]
    rows, bad = read_rows(out / "rows.jsonl")
    assert not bad and _strip(rows.values()) == _strip(full["rows"])       # every run once, the three re-run
    assert json.loads((out / "summary.json").read_text()) == json.loads((src / "summary.json").read_text())


def _children(pid):
    out = []
    for d in os.listdir("/proc"):
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except (OSError, ValueError):
            continue
        if d.isdigit() and int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(d))
    return out


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _start_campaign(tmp_path, workers=2):
    text = "name = 'long'\nseeds = 3000\n[base]\nduration = 8.0\nfault_time = 5.0\n[grid]\nfaults = ['none', '1']\n"
    f = _write(tmp_path, text)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fdi", "campaign", str(f), "--out", str(out), "--workers",
                             str(workers)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    rows = out / "rows.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (rows.exists() and rows.stat().st_size):
        time.sleep(0.05)
    kids = _children(proc.pid)
    assert proc.poll() is None and len(kids) == workers, "the workers should be running"
    return proc, kids, rows


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_a_campaign_takes_its_workers_with_it(tmp_path):
    proc, kids, _ = _start_campaign(tmp_path)
    try:
        os.kill(proc.pid, signal.SIGKILL)           # the parent only: nobody signals the workers
        proc.wait()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.05)
        assert not [k for k in kids if _alive(k)], "workers outlived their parent"
    finally:
        for k in kids:
            try:
                os.kill(k, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_one_ctrl_c_stops_a_campaign_with_its_rows_kept(tmp_path):
    proc, kids, rows = _start_campaign(tmp_path)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)              # what the terminal does: the whole process group
    t = time.monotonic()
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and time.monotonic() - t < 10
    assert "Traceback" not in err
    kept, bad = read_rows(rows)
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert last == f"fdi: campaign interrupted: {len(kept)} rows kept in {rows}; finish with --resume"
    assert 0 < len(kept) < 6000 and not bad
    assert not [k for k in kids if _alive(k)]


def test_a_file_of_nothing_but_bad_lines_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "rows.jsonl").write_bytes(b'{"id": "a", "status": "ok", "index": 0, "params": {}, "faulty": [],'
                                     b' "latch_times": {"1": "x"}}\n\xff\xfe not text\n')
    before = (out / "rows.jsonl").read_bytes()
    f = _write(tmp_path, SMALL)
    assert main(["campaign", str(f), "--out", str(out)]) == 2
    assert "already holds 0 rows and 2 lines that are not rows; pass --resume" in capsys.readouterr().err
    assert (out / "rows.jsonl").read_bytes() == before            # once truncated to nothing
    assert main(["campaign", str(f), "--out", str(out), "--resume", "--workers", "1"]) == 0
    aside = [json.loads(x) for x in (out / "rows.jsonl.bad").read_text().splitlines()]
    assert aside[1]["text"] == "\\xff\\xfe not text" and aside[1]["reason"] == "not JSON (not UTF-8)"
    assert len(read_rows(out / "rows.jsonl")[0]) == 10


def test_rows_that_do_not_fit_the_campaign_are_set_aside(small_one_worker, tmp_path, capsys):
    src, full = small_one_worker
    lines = (src / "rows.jsonl").read_text().splitlines(keepends=True)
    ok = [i for i, x in enumerate(lines) if json.loads(x)["status"] == "ok"]
    row = json.loads(lines[ok[0]])
    row["cross"] = [[1], [2], [3]]                   # 5 thresholds in this campaign
    lines[ok[0]] = json.dumps(row) + "\n"
    out = tmp_path / "o"
    out.mkdir()
    (out / "rows.jsonl").write_text("".join(lines))
    assert main(["campaign", str(_write(tmp_path, SMALL)), "--out", str(out), "--resume", "--workers", "1"]) == 0
    assert f"line {ok[0] + 1} (a row whose 'cross' is not 3 lists of 5 sample numbers" in capsys.readouterr().err
    assert _strip(read_rows(out / "rows.jsonl")[0].values()) == _strip(full["rows"])


def test_one_campaign_at_a_time_in_a_folder(tmp_path):
    from fdi.studies.campaign import LOCK, _lock_folder
    c = parse_campaign(SMALL)
    with _lock_folder(tmp_path):
        with pytest.raises(CampaignError, match=rf"{tmp_path} is in use by another fdi campaign \(pid {os.getpid()}\)"):
            run_campaign(c, tmp_path, workers=1, progress=False)
    assert not (tmp_path / "rows.jsonl").exists() and (tmp_path / LOCK).exists()
    assert run_campaign(c, tmp_path, workers=1, progress=False)["missing"] == 0   # released


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_worker_killed_ends_the_campaign_in_one_line(tmp_path):
    proc, kids, rows = _start_campaign(tmp_path)
    os.kill(kids[0], signal.SIGKILL)                 # the OOM killer, say
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "Traceback" not in err
    assert err.replace("\r", "\n").strip().splitlines()[-1].startswith(
        "fdi: error: a worker process died while running (")
    assert "the rows written so far are kept: finish with --resume" in err
    time.sleep(0.5)
    assert not [k for k in kids if _alive(k)] and not read_rows(rows)[1]


def _die():
    os._exit(3)


def test_stop_pool_leaves_no_manager_thread_for_the_exit_to_race():
    """After a worker died, stop_pool waits for the executor's manager thread: Python 3.11's exit hook would else
    write to the wake-up pipe that thread is closing ("OSError: Bad file descriptor", a traceback after our one
    line; 1 exit in 36 on a busy machine)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from fdi.studies.campaign import stop_pool
    pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork"))
    manager = None
    with pytest.raises(BrokenProcessPool):
        fut = pool.submit(_die)
        manager = pool._executor_manager_thread
        fut.result(timeout=60)
    stop_pool(pool)
    assert manager is not None and not manager.is_alive()


SIZED = """
name = "sized"
seeds = [1, 2]
[base]
duration = 5.0
fault_time = 3.0
scheme = "decoupled"
[base.trajectory]
name = "figure8"
size = 0.3
speed = 0.04
[grid]
faults = ["none", "2", "1,3"]
severity = [0.5]
size_faults = [false, true]
"""


def test_size_faults_sizes_every_flagged_wheel_and_the_summary_tabulates_the_errors(tmp_path):
    """With size_faults the faulty runs are run with traces and their rows get fdi simulate's severity; the rows
    of the same runs without it are the same otherwise, and keep the ids they had before the setting existed."""
    c = parse_campaign(SIZED)
    res = run_campaign(c, tmp_path, workers=1, progress=False)
    assert res["failed"] == 0, [r.get("error") for r in res["rows"]]
    by = {(r["params"]["size_faults"], tuple(r["faulty"]), r["params"]["seed"]): r for r in res["rows"]}
    for (sized, faulty, seed), r in by.items():
        if not sized:
            assert "severity" not in r
            continue
        twin = by[(False, faulty, seed)]
        assert {k: r[k] for k in ("latch_times", "isolated", "stop_time", "cross")} == \
            {k: twin[k] for k in ("latch_times", "isolated", "stop_time", "cross")}
        if faulty:
            assert set(r["severity"]) == {str(w) for w in faulty}
            assert all(abs(e["estimate"] - 0.5) < 0.03 for e in r["severity"].values())
    unsized = parse_campaign(SIZED.replace("size_faults = [false, true]", ""))
    assert {r.id for r in unsized.runs} == {r["id"] for r in res["rows"] if not r["params"]["size_faults"]}
    group = next(g for g in res["summary"]["groups"] if g["sizing"])
    assert group["sizing"]["single partial"]["wheels"] == 2 and group["sizing"]["concurrent partial"]["wheels"] == 4
    assert "Fault sizes after the flag" in (tmp_path / "summary.md").read_text()

"""Sensor faults (fdi.sensors): the fault models on every path a measurement takes.

The defining property of each kind is checked on the measurement itself (a noise-free run, or the noise sample it
multiplies); the engines, the SensorNoise FMU and its native twin are held to the same values; the tracking
controller is shown to act on the faulty value; bad input is one line.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from fdi.exceptions import ScenarioError
from fdi.model import STATE_NAMES
from fdi.sensors import SensorFault, SensorFaults, parse_sensor_faults
from fdi.simulation import Scenario, simulate
from fdi.studies.campaign import parse_campaign
from fdi.studies.campaign_stats import summarize_rows
from fdi.trajectory import Circle

H = 1e-3


def _pair(sensor_faults, **kw):
    """(clean, faulty) runs of one scenario, the robot not stopped."""
    kw = {"duration": 1.0, "stop": False, **kw}
    return simulate(Scenario(**kw)), simulate(Scenario(sensor_faults=sensor_faults, **kw))


@pytest.mark.parametrize("channel", STATE_NAMES)
def test_bias_and_drift_add_their_definition_from_the_onset_sample(channel):
    """Without noise, and at constant torques (the paper's point: no controller reads y), the faulty measurement is
    the clean one plus the offset, or plus rate x (t_k - t_f), from the first sample at or after the onset."""
    a = STATE_NAMES.index(channel)
    clean, bias = _pair(f"{channel}:bias:0.3004:0.01", noise_variance=0.0)
    _, drift = _pair(f"{channel}:drift:0.3004:0.02", noise_variance=0.0)
    k0 = 301                                  # first k with k h >= 0.3004
    d_bias = bias.y - clean.y
    d_drift = drift.y - clean.y
    others = [b for b in range(6) if b != a]
    assert np.all(d_bias[:, others] == 0) and np.all(d_drift[:, others] == 0)
    assert np.all(d_bias[:k0, a] == 0) and np.allclose(d_bias[k0:, a], 0.01, rtol=0, atol=1e-15)
    t = np.arange(clean.y.shape[0]) * H
    assert np.all(d_drift[:k0, a] == 0)
    np.testing.assert_allclose(d_drift[k0:, a], 0.02 * (t[k0:] - 0.3004), rtol=0, atol=1e-15)
    assert np.array_equal(clean.x, bias.x)    # the plant does not see a measurement


def test_stuck_repeats_the_last_healthy_reading_and_noise_multiplies_the_noise():
    clean, stuck = _pair("VY:stuck:0.5")
    a = STATE_NAMES.index("VY")
    assert np.array_equal(stuck.y[:500, a], clean.y[:500, a])
    assert np.all(stuck.y[500:, a] == clean.y[499, a])                # frozen at sample 499, noise included
    _, loud = _pair("Vphi:noise:0.5:4")
    b = STATE_NAMES.index("Vphi")
    v = clean.y[:, b] - clean.x[:, b]                                # the noise sample of each step
    np.testing.assert_allclose(loud.y[500:, b] - loud.x[500:, b], 4.0 * v[500:], rtol=0, atol=1e-15)
    assert np.array_equal(loud.y[:500], clean.y[:500])
    # a stuck sensor at t = 0 repeats sample 0
    _, s0 = _pair("X:stuck:0")
    assert np.all(s0.y[:, 0] == s0.y[0, 0])


def test_the_two_engines_agree_with_sensor_faults_on_a_moving_robot():
    traj = Circle(0.2, 0.03)
    for spec in ("VX:bias:0.4:0.005", "phi:stuck:0.4", "Vphi:drift:0.2:0.05", "Y:noise:0.3:6"):
        sc = Scenario(trajectory=traj, duration=1.0, sensor_faults=spec, stop=False)
        fast, ref = simulate(sc), simulate(sc, engine="reference")
        assert fast.latch_steps == ref.latch_steps, spec
        np.testing.assert_allclose(fast.rnorm, ref.rnorm, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.y, ref.y, rtol=0, atol=1e-12)


def test_the_tracking_controller_acts_on_the_faulty_measurement():
    """A bias b on the measured X: the controller brings the *measured* X to the reference, so the true X settles at
    reference - b (checked after the controller's transient, to 10 % of b)."""
    traj = Circle(0.2, 0.03)
    b = 0.01
    clean, faulty = _pair(f"X:bias:1.0:{b}", trajectory=traj, duration=4.0, noise_variance=0.0)
    dx = faulty.x[-500:, 0] - clean.x[-500:, 0]
    np.testing.assert_allclose(dx, -b, rtol=0, atol=0.1 * b)
    assert np.array_equal(faulty.x[:1000], clean.x[:1000])


def test_sensor_fault_object_matches_the_definition_sample_by_sample():
    sf = SensorFaults(parse_sensor_faults("X:bias:0.002:1,Y:drift:0:2,phi:stuck:0.0015,VX:noise:0:3"),
                      STATE_NAMES, H, noise_variance=1e-6)
    y = np.arange(6.0)
    v = np.full(6, 0.5)
    rows = [sf.apply(k, y + k, v) for k in range(4)]
    assert [r[0] for r in rows] == [0.0, 1.0, 3.0, 4.0]               # +1 from k = 2
    np.testing.assert_allclose([r[1] for r in rows], [1 + k + 2 * k * H for k in range(4)], rtol=0, atol=1e-15)
    assert [r[2] for r in rows] == [2.0, 3.0, 3.0, 3.0]               # stuck from k = 2 at the reading of k = 1
    assert [r[3] for r in rows] == [3 + k + 1.0 for k in range(4)]    # + (3 - 1) * 0.5


@pytest.mark.parametrize("spec, words", [
    ("Q:bias:1:1", "channel 'Q' is not a state"),
    ("VX:wobble:1:1", "kind 'wobble' on VX is not known"),
    ("VX:stuck:1:0.1", "takes no size"),
    ("VX:noise:1:0.5", "at least 1"),
    ("VX:bias:1:0", "no fault"),
    ("VX:bias:-1:1", "onset time"),
    ("VX:bias:1:nan", "size of the sensor fault"),
    ("VX:bias:1:1,VX:drift:2:1", "more than once"),
    ("VX:bias", "is not CHANNEL:KIND:TIME[:SIZE]"),
    ("VX:bias:soon:1", "time 'soon' is not a number"),
])
def test_bad_sensor_faults_are_one_line(spec, words):
    with pytest.raises(ScenarioError) as err:
        parse_sensor_faults(spec)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_channel_not_measured_cannot_be_given_a_sensor_fault():
    C = np.eye(6)[2:]                                                 # phi, VX, VY, Vphi
    with pytest.raises(ScenarioError, match=r"sensor fault on X, which is not measured \(the measurement is phi, VX, "
                                            r"VY, Vphi\)"):
        Scenario(C=C, sensor_faults="X:bias:1:0.1", duration=2.0)
    Scenario(C=C, sensor_faults="VX:bias:1:0.1", duration=2.0)        # a measured one is fine
    with pytest.raises(ScenarioError, match="multiplies the measurement noise, but the noise variance is 0"):
        Scenario(sensor_faults="VX:noise:1:3", noise_variance=0.0, duration=2.0)
    with pytest.raises(ScenarioError, match="after the last sample"):
        Scenario(sensor_faults="VX:bias:2:0.1", duration=2.0)


def test_cli_sensor_faults(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "fdi", "simulate", "--duration", "2", "--no-plot", "--sensor-faults",
                        "VX:bias:1:0.05", "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["injected_sensor_faults"] == [{"channel": "VX", "kind": "bias", "time": 1.0, "size": 0.05}]
    for args, words in ((["--measure", "phi,VX,VY,Vphi", "--sensor-faults", "X:bias:1:0.1"], "which is not measured"),
                        (["--sensor-faults", "VX:bias:5:0.1"], "beyond --duration"),
                        (["--sensor-faults", "VX:stuck:1:3"], "takes no size")):
        bad = tmp_path / "bad"
        p = subprocess.run([sys.executable, "-m", "fdi", "simulate", "--duration", "2", *args, "--out", str(bad)],
                           capture_output=True, text=True)
        assert p.returncode == 2 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not bad.exists()


CAMPAIGN = """
name = "sensors"
seeds = 2
[base]
duration = 1.5
sensor_fault_time = 1.0
trajectory = {name = "circle", radius = 0.2, speed = 0.03}
[grid]
sensor_faults = [[], ["VX:bias"], ["VY:drift", "phi:stuck"]]
sensor_fault_size = [0.01, 0.02]
"""


def test_campaign_sensor_settings_expand_and_are_tallied_apart():
    from fdi.studies.campaign import _run_chunk
    camp = parse_campaign(CAMPAIGN)
    # fault-free runs do not multiply over the onset and size: 2 seeds + 2 classes x 2 sizes x 2 seeds
    assert len(camp.runs) == 2 + 8
    rows = _run_chunk([r for r in camp.runs], "fast", camp.thresholds, {})
    summary = summarize_rows(camp, rows)
    (group,) = summary["groups"]
    assert set(group["sensor_faults"]) == {"VX:bias", "VY:drift,phi:stuck"}
    assert group["fault_sets"]["none"]["runs"] == 2
    for st in group["sensor_faults"].values():
        assert st["runs"] == 4 and st["wheel"] + st["none"] + st["false_alarm_before_onset"] == 4
    # today's bank blames a wheel for a 1 cm/s VX bias: the table says so
    assert group["sensor_faults"]["VX:bias"]["wheel"] == 4
    # the fault-free time at risk counts each sensor run up to its onset
    assert group["false_alarm"]["hours"] == pytest.approx((2 * 1.5 + 8 * 1.0) / 3600, rel=1e-9)
    with pytest.raises(Exception, match="is not CHANNEL:KIND"):
        parse_campaign(CAMPAIGN.replace('["VX:bias"]', '["VX:bias:1"]'))


def test_fmus_and_native_twin_apply_the_same_sensor_faults(fmu_dir):
    """The SensorNoise FMU and SensorNoiseNative in the co-simulated loop give fdi simulate's residuals and latches."""
    from fdi.studies.cosim import cosim_scenario
    for spec in ("VX:bias:0.5:0.005", "phi:stuck:0.5005", "Vphi:drift:0.3:0.05", "VY:noise:0.5:5"):
        sc = Scenario(trajectory=Circle(0.2, 0.03), duration=1.0, sensor_faults=spec, stop=False)
        ref = simulate(sc)
        for system in ("python", "native"):
            res = cosim_scenario(sc, fmu_dir=fmu_dir, system=system)
            assert res.latch_steps == ref.latch_steps, (spec, system)
            np.testing.assert_allclose(res.rnorm, ref.rnorm, rtol=0, atol=1e-12, err_msg=f"{spec} {system}")


def test_sensor_fault_dataclass_round_trips():
    f = SensorFault("phi", "drift", 3.0, -0.01)
    assert parse_sensor_faults([f.as_dict()]) == (f,) == parse_sensor_faults(str(f))
    assert f.unit == "rad/s" and f.code == 2

"""`fdi diagnose --sensor-isolation`: a failing sensor in a log is named and never reported as a wheel, as
`fdi simulate --sensor-isolation` decides on the same run."""

import json

import pytest

from fdi.cli import main

CASES = {  # fdi simulate options -> what the structured bank must say
    "VX bias": (["--sensor-faults", "VX:bias:3:0.005"], {"sensors": {"VX"}, "wheels": []}),
    "phi drift": (["--sensor-faults", "phi:drift:3:0.01"], {"sensors": {"phi"}, "wheels": []}),
    "Vphi bias": (["--sensor-faults", "Vphi:bias:3:0.02"], {"sensors": {"Vphi"}, "wheels": []}),
    "X stuck": (["--sensor-faults", "X:stuck:3"], {"sensors": {"X"}, "wheels": []}),
    "wheel 2": (["--faults", "2", "--fault-time", "3"], {"sensors": set(), "wheels": [2]}),
    "wheels 1+3 at 50 %": (["--faults", "1,3", "--fault-time", "3", "--severity", "0.5"],
                           {"sensors": set(), "wheels": [1, 3]}),
    "fault-free": ([], {"sensors": set(), "wheels": []}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_log_gets_the_verdict_the_simulation_got(case, tmp_path):
    opts, want = CASES[case]
    sim, diag, plain = tmp_path / "sim", tmp_path / "diag", tmp_path / "plain"
    assert main(["simulate", "--trajectory", "figure8", "--duration", "5", "--seed", "3", "--sensor-isolation",
                 "--no-plot", "--out", str(sim), *opts]) == 0
    assert main(["diagnose", str(sim / "run.csv"), "--sensor-isolation", "--no-plot", "--no-bag", "--out",
                 str(diag)]) == 0
    a = json.loads((sim / "summary.json").read_text())
    b = json.loads((diag / "summary.json").read_text())
    assert set(b["sensor_faults"]) == want["sensors"] and b["flagged"] == want["wheels"], b
    assert b["sensor_faults"] == pytest.approx(a["sensor_faults"], abs=1e-9)
    assert b["latch_times"] == a["latch_times"] and set(b["severity"]) == {str(w) for w in want["wheels"]}
    assert b["design"]["sensor_isolation"] and set(b["residual_latch_times"]) == set(a["residual_latch_times"])
    if case in ("VX bias", "Vphi bias"):   # the wheel bank alone blames wheels for these
        assert main(["diagnose", str(sim / "run.csv"), "--no-plot", "--no-bag", "--out", str(plain)]) == 0
        assert json.loads((plain / "summary.json").read_text())["flagged"], case

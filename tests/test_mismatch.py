"""The mismatch study (fdi.studies.mismatch): margins and pass counts against plant mismatch, on the engines."""

import json

import pytest

from fdi.cli import main
from fdi.exceptions import ScenarioError
from fdi.model import RobotParams
from fdi.plants import HiFi
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.mismatch import (
    hifi_for,
    mismatch_point,
    mismatch_study,
    mismatch_table,
    run_on_plant,
)
from fdi.studies.plantswap import standard_campaign

BASE = Scenario(duration=2.2)


def campaign(names=("fault-free", "fault 1", "fault 2+3")):
    return [(n, sc) for n, sc in standard_campaign(BASE, 1.0, severities=()) if n in names]


def test_nominal_point_is_the_plain_engine_run():
    """No mismatch: the study's runs are the engine's runs (same margin, every scenario passes)."""
    row = mismatch_point("M_factor", 1.0, campaign())
    ff = simulate(BASE)
    assert row.margin == pytest.approx(max(ff.summary["peak_pre_fault"]) / BASE.threshold, rel=1e-12)
    assert row.passed == row.total == 3 and row.failures == []
    assert row.redesigned_margin == pytest.approx(row.margin, rel=1e-12)
    assert row.recalibrated_threshold == BASE.threshold


def test_friction_mismatch_false_alarms_and_redesign_recovers():
    """20 % more viscous friction moves the equilibrium the affine model predicts: the nominal design
    false-alarms; designed on the plant's parameters it is back at the noise level."""
    row = mismatch_point("beta_factor", 1.2, campaign())
    assert row.margin > 1 and row.passed == 0
    assert row.failures[0] == ["fault-free", row.failures[0][1]] and "false alarm" in row.failures[0][1]
    assert row.redesigned_margin < 0.5 and row.redesigned_passed == row.total
    # the recalibrated threshold clears the false alarm and still isolates the complete failures
    assert row.recalibrated_threshold > BASE.threshold and row.recalibrated_passed == row.total


def test_run_on_plant_picks_the_engine():
    sc = BASE.with_(faults=parse_faults("2", 1.0))
    fast = run_on_plant(sc, HiFi(M_factor=1.3))
    same = simulate(sc.with_(plant_params=RobotParams().scaled(M=1.3), design_params=RobotParams()))
    assert fast.latch_steps == same.latch_steps
    lagged = run_on_plant(sc, hifi_for("actuator_lag", 0.005))
    assert lagged.summary["isolated"]
    assert hifi_for("actuator_lag", 0.0005).substeps == 4      # h / T = 2 -> 4 sub-steps of h/T = 0.5
    with pytest.raises(ScenarioError, match="mismatch axis must be one of"):
        hifi_for("gravity", 2.0)


def test_study_table_and_cli(tmp_path):
    rows = mismatch_study(campaign(("fault-free", "fault 1")), {"beta_factor": (0.9, 1.05)})
    assert [r.axis for r in rows] == ["M_factor", "beta_factor", "beta_factor"]
    table = mismatch_table(rows)
    assert table.splitlines()[2].startswith("| none (nominal plant) | - |")
    assert "| viscous friction factor | 0.9 |" in table
    out = tmp_path / "sweep"
    assert main(["validate", "--sweep", "--axes", "IQ_factor", "--workers", "1", "--severities", "none",
                 "--fault-time", "1", "--duration", "2.2", "--out", str(out)]) == 0
    data = json.loads((out / "mismatch.json").read_text())
    assert len(data["rows"]) == 1 + 5 and (out / "mismatch.png").stat().st_size > 0
    assert all(r["passed"] == r["total"] == 7 for r in data["rows"])    # body inertia: harmless
    assert data["limits"]["IQ_factor"]["above"] == {"false_alarm": None, "first_failure": None}
    assert "## Where the nominal design starts to fail" in (out / "mismatch.md").read_text()


def test_limits_interpolate_the_margin_crossing_and_name_the_first_failure():
    from fdi.studies.mismatch import MismatchRow, limits_table, mismatch_limits
    nominal = MismatchRow("M_factor", 1.0, 8e-4, 0.25, 13, 13)
    rows = [nominal,
            MismatchRow("beta_factor", 0.9, 8e-4, 1.25, 0, 13), MismatchRow("beta_factor", 0.95, 8e-4, 0.75, 13, 13),
            MismatchRow("beta_factor", 1.1, 8e-4, 0.95, 12, 13),
            MismatchRow("coulomb", 0.002, 8e-4, 0.5, 13, 13), MismatchRow("coulomb", 0.004, 8e-4, 1.5, 0, 13)]
    lim = mismatch_limits(rows)
    assert lim["beta_factor"]["below"] == {"false_alarm": pytest.approx(0.925), "first_failure": 0.9}
    assert lim["beta_factor"]["above"] == {"false_alarm": None, "first_failure": 1.1}
    assert lim["coulomb"] == {"above": {"false_alarm": pytest.approx(0.003), "first_failure": 0.004}}
    assert "| Coulomb torque | above nominal | 0.003 N.m | 0.004 N.m |" in limits_table(lim)

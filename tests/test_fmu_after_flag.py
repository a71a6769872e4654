"""After the flag in the FMUs: the Diagnoser FMU's fault sizes and the Supervisor FMU's on_fault, co-simulated
against fdi simulate (the FMUs really built by pythonfmu, really run by FMPy under fdi's master)."""

from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from test_fmus import Unit  # tests/test_fmus.py: one FMU instance under FMPy with its log

from fdi.evaluation import Fault
from fdi.fmi.master import CosimError, CoSimulation
from fdi.simulation import Scenario, parse_faults, simulate
from fdi.studies.cosim import cosim_scenario
from fdi.trajectory import FigureEight

EIGHT = FigureEight(0.3, 0.04)


@pytest.fixture(scope="module")
def robot(fmu_dir):
    with CoSimulation(Path(__file__).parents[1] / "ssp", fmus=fmu_dir) as cs:
        yield cs


def _scenario(faults, on_fault, duration=5.5):
    return Scenario(faults=faults, duration=duration, seed=4, scheme="decoupled", trajectory=EIGHT,
                    on_fault=on_fault)


def test_the_diagnoser_fmu_sizes_each_flagged_wheel_as_the_summary_does(robot):
    """Wheels 1 and 3 at 40 %: the Diagnoser FMU's rho_i, rho_i_low, rho_i_high at the end are fdi.severity's
    estimate from the co-simulated record (the summary's `severity`) to 1e-9; until the latch they hold 0, 0, 1
    with sized false (the first window ends at the latch); wheel 2, never flagged, keeps them."""
    sc = _scenario(parse_faults("1,3", 2.5, severity=0.4), "stop")
    co = cosim_scenario(sc, cosim=robot)
    d = co.cosim.data
    sev = co.summary["severity"]
    assert set(sev) == {"1", "3"}
    for i in (1, 3):
        e = sev[str(i)]
        got = [float(d[f"Diagnoser.rho{i}{s}"][-1]) for s in ("", "_low", "_high")]
        assert got == pytest.approx([e["estimate"], e["low"], e["high"]], abs=1e-9)
        assert abs(e["estimate"] - 0.4) < 0.03 and bool(d[f"Diagnoser.sized{i}"][-1]) == e["excited"] is True
        k = co.latch_steps[i - 1]   # the data row of the sample before the latch (row k + 1 is sample k)
        assert [float(d[f"Diagnoser.rho{i}{s}"][k]) for s in ("", "_low", "_high")] == [0.0, 0.0, 1.0]
        assert not d[f"Diagnoser.sized{i}"][k] and float(d[f"Diagnoser.rho{i}_high"][k + 1]) < 1.0
    assert not d["Diagnoser.sized2"].any() and (d["Diagnoser.rho2_high"] == 1.0).all()
    assert (np.asarray(d["Supervisor.action"][co.stop_step + 1:]) == 0).all()   # stop: the switch is the stop


@pytest.mark.parametrize("on_fault,faults", [("compensate", parse_faults("2", 3.0, severity=0.5)),
                                             ("limp", parse_faults("3", 3.0)),
                                             ("compensate", (Fault(1, 3.0, 0.5), Fault(3, 3.6, 0.5)))])
def test_on_fault_in_cosimulation_does_what_fdi_simulate_does(robot, on_fault, faults):
    """compensate a partial fault, limp on a dead wheel, and a second wheel flagged after the switch (a controlled
    stop, reason 3): the same latches, switch time, action and reason as fdi simulate; the size the Supervisor used
    within 0.01 of the engine's (the Diagnoser's estimate 0.1 s after the latch against the engine's at the
    switch); the same tracking result (limp does not use the size: to 1e-9)."""
    sc = _scenario(faults, on_fault)
    co, ref = cosim_scenario(sc, cosim=robot), simulate(sc)
    assert co.latch_steps == ref.latch_steps
    a, b = co.summary["accommodation"], ref.summary["accommodation"]
    assert (a["switch_time"], a["action"], a["reason"]) == (b["switch_time"], b["action"], b["reason"])
    assert set(a["rho"]) == set(b["rho"]) and all(abs(a["rho"][w] - b["rho"][w]) < 0.01 for w in a["rho"])
    ta, tb = co.summary["tracking"], ref.summary["tracking"]
    assert ta["completed"] == tb["completed"]
    tol = 1e-9 if on_fault == "limp" else 1e-3
    assert ta["final_error"] == pytest.approx(tb["final_error"], abs=tol)
    assert ta["max_error_after_fault"] == pytest.approx(tb["max_error_after_fault"], abs=tol)
    if len(faults) == 2:
        assert b["action"] == "stop" and "wheel 3 was flagged after the accommodation" in b["reason"]
    else:
        assert tb["completed"] and co.stop_step is None


def test_the_supervisor_fmu_refuses_what_it_cannot_do_in_one_line(fmu_dir):
    """An unknown on_fault, and compensate or limp without a trajectory: initialisation fails with the reason."""
    for value, trajectory, needle in (("swerve", "", "on_fault = 'swerve'; expected one of stop, compensate, limp"),
                                      ("limp", "", "on_fault = 'limp' carries the robot on along its path after "
                                                   "the flag: it needs a trajectory")):
        u = Unit(Path(fmu_dir) / "Supervisor.fmu")
        try:
            u.fmu.setupExperiment(startTime=0.0)
            u.fmu.enterInitializationMode()
            u.fmu.setString([u.vr["on_fault"], u.vr["trajectory"]], [value, trajectory])
            with pytest.raises(FMICallException):
                u.fmu.exitInitializationMode()
            assert needle in u.log_text(), u.log_text()
        finally:
            u.fmu.freeInstance()


def test_cosim_with_a_supervisor_without_on_fault_is_one_line(robot, monkeypatch):
    """A Supervisor FMU without the parameter on_fault (one from elsewhere) refuses --on-fault, naming it."""
    unit = robot.units["Supervisor"]
    has = unit.has
    monkeypatch.setattr(unit, "has", lambda name: name != "on_fault" and has(name))
    sc = _scenario(parse_faults("2", 1.0, severity=0.5), "compensate", duration=1.2)
    with pytest.raises(CosimError, match=r"on_fault 'compensate' needs a Supervisor FMU with the parameter "
                                         r"'on_fault'"):
        cosim_scenario(sc, cosim=robot)


def test_fdi_cosim_on_fault_writes_what_fdi_simulate_writes(fmu_dir, tmp_path):
    """The command line: `fdi cosim --on-fault limp` on a line with wheel 2 dead: summary.json has the
    accommodation and the tracking, as `fdi simulate` writes them for the same options."""
    import json

    from fdi.cli import main
    opts = ["--trajectory", "line", "--faults", "2", "--fault-time", "1", "--duration", "2.5", "--on-fault", "limp",
            "--no-plot"]
    assert main(["cosim", *opts, "--fmus", str(fmu_dir), "--out", str(tmp_path / "co")]) == 0
    assert main(["simulate", *opts, "--out", str(tmp_path / "sim")]) == 0
    co, sim = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("co", "sim"))
    assert co["latch_times"] == sim["latch_times"] and co["accommodation"]["action"] == "limp"
    assert {k: v for k, v in co["accommodation"].items() if k != "rho"} == \
        {k: v for k, v in sim["accommodation"].items() if k != "rho"}
    assert co["tracking"] == pytest.approx(sim["tracking"], abs=1e-9)

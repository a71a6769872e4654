"""The compiled stepping loop (fdi/fmi/steploop.c) against the master's Python loop: the same calls, so the same
records bit for bit, in both orders, across its chunks, in the caller's process and in the FMU host process.
(Its failures are compared in tests/test_master_robustness.py.)"""

import numpy as np
import pytest

import fdi.fmi.master_loop as ML
from fdi.fmi import steploop
from fdi.fmi.master import CosimError, CoSimulation
from fdi.studies.cosim import default_system

H = 1e-3
FAULT = {"FaultInjection.fault_time1": 0.5, "FaultInjection.severity1": 1.0, "FaultInjection.fault_time3": 0.5,
         "FaultInjection.severity3": 0.5}


@pytest.fixture(scope="module")
def cosims(fmu_dir):
    with CoSimulation(default_system(), fmus=fmu_dir, isolate=False) as local, \
            CoSimulation(default_system(), fmus=fmu_dir) as hosted:
        yield {"caller": local, "host": hosted}


def test_the_loop_compiles_here():
    assert steploop.load() is not None, steploop.reason


@pytest.mark.parametrize("where", ["caller", "host"])
@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_compiled_and_python_loops_record_the_same_bits(cosims, where, order):
    cs = cosims[where]
    runs = {loop: cs.run(1.5, H, parameters=FAULT, order=order, loop=loop) for loop in ("compiled", "python")}
    assert runs["compiled"].loop == "compiled" and runs["python"].loop == "python"
    a, b = runs["compiled"].data, runs["python"].data
    assert a.dtype == b.dtype and len(a) == 1501
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert a["Diagnoser.fault1"][-1] and not a["Diagnoser.fault2"].any()
    assert set(runs["compiled"].step_times) == set(runs["python"].step_times)
    assert all(t > 0 for t in runs["compiled"].step_times.values())


def test_across_chunks_and_an_odd_step_count(cosims, monkeypatch):
    """Steps split into calls of the compiled loop (here 7 at a time, 100 steps: 15 calls)."""
    monkeypatch.setattr(ML, "_CHUNK", 7)
    cs = cosims["caller"]
    a = cs.run(0.1, H, parameters=FAULT, loop="compiled").data
    b = cs.run(0.1, H, parameters=FAULT, loop="python").data
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_python_loop_by_environment_and_a_clear_error_when_compiled_is_asked(cosims, monkeypatch):
    monkeypatch.setenv("FDI_STEP_LOOP", "python")
    cs = cosims["caller"]
    assert cs.run(0.01, H).loop == "python"
    with pytest.raises(CosimError, match=r"the compiled stepping loop cannot be used: FDI_STEP_LOOP=python"):
        cs.run(0.01, H, loop="compiled")
    with pytest.raises(CosimError, match=r"loop must be one of auto, compiled, python; got 'c'"):
        cs.run(0.01, H, loop="c")


def test_without_a_compiler_the_python_loop_runs(monkeypatch, tmp_path):
    monkeypatch.setattr(steploop, "_lib", None)
    monkeypatch.setattr(steploop, "_compiler", lambda: None)
    assert steploop.load() is None and steploop.reason.startswith("no C compiler")


def test_stubs_replace_every_fmi_function(cosims, monkeypatch):
    """What the benchmark's own-cost run does: with every FMI function a stub, no FMU is stepped or read (the record
    stays at its initial values), and the real functions are back for the next run."""
    cs = cosims["caller"]
    monkeypatch.setattr(ML, "_STUB_FMI", True)
    stub = cs.run(0.05, H, record=["RobotPlant.X", "Diagnoser.r1", "SensorNoise.X"], loop="compiled")
    monkeypatch.setattr(ML, "_STUB_FMI", False)
    real = cs.run(0.05, H, record=["RobotPlant.X", "Diagnoser.r1", "SensorNoise.X"], loop="compiled")
    for name in ("RobotPlant.X", "Diagnoser.r1", "SensorNoise.X"):
        assert (stub.data[name] == stub.data[name][0]).all(), name
        assert not (real.data[name] == real.data[name][0]).all(), name

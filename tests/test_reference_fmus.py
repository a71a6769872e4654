"""The master on the Modelica Reference FMUs, FMI 2.0 and 3.0, against FMPy's own ``simulate_fmu``.

The FMUs come from tests/_reference_fmus.py: a cached build, or one made from the source tree that
``FDI_REFERENCE_FMUS_SRC`` names; without either every test here skips, saying so.
"""

import numpy as np
import pytest
from _reference_fmus import reference_fmus
from fmpy import read_model_description, simulate_fmu
from fmpy.simulation import auto_interval

from fdi.fmi.master import CosimError, CoSimulation
from fdi.fmi.ssp import Component, Connection, Connector, SystemStructure

ROOT, WHY = reference_fmus()
pytestmark = pytest.mark.skipif(ROOT is None, reason=str(WHY))

#: The Reference FMUs with co-simulation and scalar outputs, by FMI version.  Not here: Clocks (scheduled execution
#: only) and StateSpace (an array output; both refused, below), and Roberts (FMI 3 only: a stiff system to 1e8 s on
#: its fixed solver step, which does not finish its first communication step within a minute).
CO_SIMULATION = {"2.0": ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol"),
                 "3.0": ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol")}
#: Values of FMPy and of the master agree to this (both make the same FMI calls: they are equal in practice)
RTOL, ATOL = 1e-12, 1e-12
CONFIGS = [(loop, isolate) for loop in ("compiled", "python") for isolate in (True, False)]


def fmu(version, model):
    return ROOT / version / f"{model}.fmu"


def experiment(path):
    """``(start, stop, step)`` of the FMU's DefaultExperiment (the step FMPy would take when it gives none)."""
    de = read_model_description(str(path)).defaultExperiment
    start, stop = float(de.startTime or 0.0), float(de.stopTime)
    return start, stop, float(de.stepSize) if de.stepSize else auto_interval(stop - start)


def system(components, connections=(), step=None, stop=None):
    """A SystemStructure of ``{name: FMU path}`` with typed connectors for the connections."""
    comps = {name: Component(name, f"{name}.fmu") for name in components}
    for a, b in connections:
        ea, ca = a.split(".")
        eb, cb = b.split(".")
        comps[ea].connectors.append(Connector(ca, "output"))
        comps[eb].connectors.append(Connector(cb, "input"))
    return SystemStructure("test", "test", comps, [Connection(*a.split("."), *b.split(".")) for a, b in connections],
                           stop_time=stop, step_size=step)


def run_alone(path, loop="compiled", isolate=True, record=None, duration=None):
    start, stop, h = experiment(path)
    if duration is not None:
        stop, h = start + duration[0], duration[1]
    md = read_model_description(str(path))
    with CoSimulation(system({"M": path}), replace={"M": path}, isolate=isolate) as cs:
        names = record or [v.name for v in md.modelVariables if v.causality == "output" and not v.dimensions
                           and v.type not in ("String", "Binary")]
        return cs.run(stop - start, h, start_time=start, record=[f"M.{n}" for n in names], loop=loop), names


@pytest.mark.parametrize("version,model", [(v, m) for v, ms in CO_SIMULATION.items() for m in ms])
def test_every_reference_fmu_gives_fmpys_results(version, model):
    """Each co-simulation Reference FMU run alone over its DefaultExperiment: the rows and values of FMPy's
    ``simulate_fmu`` at the same output interval (Stair ends early in both)."""
    path = fmu(version, model)
    start, stop, h = experiment(path)
    res, names = run_alone(path)
    ref = simulate_fmu(str(path), start_time=start, stop_time=stop, output_interval=h)
    assert len(res.data) == len(ref), (len(res.data), len(ref))
    np.testing.assert_allclose(res.data["time"], ref["time"], rtol=RTOL, atol=ATOL)
    assert names and set(names) <= set(ref.dtype.names)
    for n in names:
        got, want = res.data[f"M.{n}"], ref[n]
        if np.issubdtype(want.dtype, np.floating):
            np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL, err_msg=n)
        else:
            assert (got == want).all(), n
    assert res.terminated_by == ("M" if model == "Stair" else None)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("loop,isolate", CONFIGS)
def test_stair_ends_the_run_where_fmpy_ends(version, loop, isolate):
    """Stair ends its simulation at 9 s of 10 (FMI 2: fmi2DoStep returns fmi2Discard with fmi2Terminated; FMI 3:
    terminateSimulation): the run ends normally there, in every loop and process, with a component stepping
    beside it; the result names Stair and the time."""
    stair = fmu(version, "Stair")
    start, stop, h = experiment(stair)
    ref = simulate_fmu(str(stair), output_interval=h)
    other = fmu("3.0" if version == "2.0" else "2.0", "Dahlquist")
    s = system({"Dahlquist": other, "Stair": stair})
    with CoSimulation(s, replace={"Dahlquist": other, "Stair": stair}, isolate=isolate) as cs:
        res = cs.run(stop - start, h, record=["Stair.counter", "Dahlquist.x"], loop=loop)
        full = cs.run(ref["time"][-1] - 2 * h, h, record=["Stair.counter"], loop=loop)
    assert res.terminated_by == "Stair" and res.stop_time == pytest.approx(ref["time"][-1], abs=1e-12)
    assert len(res.data) == len(ref) < round((stop - start) / h) + 1
    assert (res.data["Stair.counter"] == ref["counter"]).all()
    assert res.loop == loop
    # Dahlquist completed the macro step Stair ended in: its column is that of a run of it alone to 9 s
    alone, _ = run_alone(other, loop, isolate, record=["x"], duration=(ref["time"][-1] - start, h))
    assert (res.data["Dahlquist.x"] == alone.data["M.x"]).all()
    # a run that stops before the end is not ended by anyone
    assert full.terminated_by is None and full.stop_time == pytest.approx(ref["time"][-1] - 2 * h, abs=1e-12)


CHAIN = ["Dahlquist.x", "Feedthrough.Float64_continuous_output"]


@pytest.mark.parametrize("versions", [("2.0", "2.0"), ("3.0", "3.0"), ("2.0", "3.0"), ("3.0", "2.0")])
def test_a_chain_dahlquist_feedthrough_passes_values_exactly(versions):
    """Dahlquist -> Feedthrough (Float64): Gauss-Seidel along the chain gives Feedthrough's output the very bits of
    Dahlquist's state in the same row; Jacobi one row later."""
    d, f = fmu(versions[0], "Dahlquist"), fmu(versions[1], "Feedthrough")
    start, stop, h = experiment(d)
    s = system({"Dahlquist": d, "Feedthrough": f}, [("Dahlquist.x", "Feedthrough.Float64_continuous_input")])
    with CoSimulation(s, replace={"Dahlquist": d, "Feedthrough": f}) as cs:
        gs = cs.run(stop - start, h, record=CHAIN)
        ja = cs.run(stop - start, h, record=CHAIN, order="jacobi")
    x, y = gs.data[CHAIN[0]], gs.data[CHAIN[1]]
    assert len(x) == round((stop - start) / h) + 1 and np.ptp(x) > 0.5
    assert (x == y).all()
    assert (ja.data[CHAIN[1]][1:] == ja.data[CHAIN[0]][:-1]).all()
    assert (ja.data[CHAIN[0]] == x).all()


MIXED = {"D2": ("2.0", "Dahlquist"), "F3": ("3.0", "Feedthrough"), "F2": ("2.0", "Feedthrough"),
         "G3": ("3.0", "Feedthrough")}
#: FMI 2 Real -> FMI 3 Float64 -> FMI 2 Real -> FMI 3 Float32; FMI 2 Integer -> FMI 3 Int32 and Int64 (widening);
#: FMI 2 Boolean -> FMI 3 Boolean -> FMI 2 Boolean; FMI 2 Enumeration -> FMI 3 Int64
MIXED_LINKS = [("D2.x", "F3.Float64_continuous_input"), ("F3.Float64_continuous_output", "F2.Float64_continuous_input"),
               ("F2.Float64_continuous_output", "G3.Float32_continuous_input"),
               ("F2.Int32_output", "F3.Int32_input"), ("F2.Int32_output", "G3.Int64_input"),
               ("F2.Boolean_output", "F3.Boolean_input"), ("F3.Boolean_output", "G3.Boolean_input"),
               ("F2.Enumeration_output", "G3.Enumeration_input")]
MIXED_RECORD = ["D2.x", "F3.Float64_continuous_output", "F2.Float64_continuous_output", "G3.Float32_continuous_output",
                "F2.Int32_output", "F3.Int32_output", "G3.Int64_output", "F2.Boolean_output", "F3.Boolean_output",
                "G3.Boolean_output", "G3.Enumeration_output"]


def run_mixed(loop, isolate, order="gauss-seidel"):
    paths = {n: fmu(*vm) for n, vm in MIXED.items()}
    s = system(paths, MIXED_LINKS)
    with CoSimulation(s, replace=paths, isolate=isolate) as cs:
        return cs.run(2.0, 0.1, parameters={"F2.Int32_input": -7, "F2.Boolean_input": True,
                                            "F2.Enumeration_input": 2}, record=MIXED_RECORD, loop=loop, order=order)


def test_a_mixed_fmi2_fmi3_system_runs_the_same_in_every_loop_and_process():
    """Two FMI 2.0 and two FMI 3.0 FMUs wired across versions and types: the values arrive converted as FMI
    defines them (Float64 to Float32 rounds, Int32 to Int64 widens, Booleans cross), and the compiled and the
    Python loop, isolated and in-process, record the same bits; Jacobi too."""
    runs = {cfg: run_mixed(*cfg) for cfg in CONFIGS}
    ref = runs[CONFIGS[0]]
    for cfg, res in runs.items():
        assert res.loop == cfg[0]
        for n in MIXED_RECORD:
            assert (res.data[n] == ref.data[n]).all(), (cfg, n)
    d = ref.data
    assert np.ptp(d["D2.x"]) > 0.5
    assert (d["F3.Float64_continuous_output"] == d["D2.x"]).all()
    assert (d["F2.Float64_continuous_output"] == d["D2.x"]).all()
    # row 0: G3, the last of the sequence, leaves initialisation first, from F2's and F3's outputs before these had
    # their inputs (the inputs F2 has as parameters it passes on at once)
    assert d["G3.Float32_continuous_output"][0] == 0.0 and not d["G3.Boolean_output"][0]
    assert (d["G3.Float32_continuous_output"][1:] == d["D2.x"][1:].astype(np.float32)).all()
    assert d["G3.Float32_continuous_output"].dtype == np.float32
    assert (d["F2.Int32_output"] == -7).all() and (d["F3.Int32_output"] == -7).all()
    assert (d["G3.Int64_output"] == -7).all() and d["G3.Int64_output"].dtype == np.int64
    assert d["F2.Boolean_output"].all() and d["F3.Boolean_output"].all() and d["G3.Boolean_output"][1:].all()
    assert (d["G3.Enumeration_output"] == 2).all()
    for loop in ("compiled", "python"):
        ja = run_mixed(loop, False, "jacobi").data
        assert (ja["F3.Float64_continuous_output"][1:] == ja["D2.x"][:-1]).all(), loop
        assert (ja["F2.Float64_continuous_output"][2:] == ja["D2.x"][:-2]).all(), loop


def test_connections_that_lose_values_are_refused_before_anything_runs():
    """An FMI 3 Int64 output into an FMI 2 Integer (32-bit) input, a Float64 into an integer, Strings: one-line
    errors naming the connection and the types."""
    f3, f2 = fmu("3.0", "Feedthrough"), fmu("2.0", "Feedthrough")
    paths = {"A": f3, "B": f2}
    for link, pattern in (
            (("A.Int64_output", "B.Int32_input"),
             r"connection A.Int64_output -> B.Int32_input: A.Int64_output is a Int64 \(64-bit\) but B.Int32_input is "
             r"a Integer \(32-bit\), which cannot hold all of its values; expected an input at least as wide"),
            (("A.Float64_continuous_output", "B.Int32_input"), r"type mismatch, A.Float64_continuous_output is a "
                                                               r"Float64 but B.Int32_input is a Integer"),
            (("A.String_output", "B.String_input"), r"String to String is not supported")):
        with pytest.raises(CosimError, match=pattern):
            CoSimulation(system(paths, [link]), replace=paths)


def test_what_the_master_does_not_run_is_named():
    """Clocks (FMI 3 scheduled execution, no co-simulation) and StateSpace's array output: one line each."""
    clocks = fmu("3.0", "Clocks")
    with pytest.raises(CosimError, match=r"component 'M': Clocks.fmu is FMI 3.0 without co-simulation; expected an "
                                         r"FMI 2.0 or 3.0 co-simulation FMU"):
        CoSimulation(system({"M": clocks}), replace={"M": clocks})
    ss = fmu("3.0", "StateSpace")
    with CoSimulation(system({"M": ss}), replace={"M": ss}) as cs:
        with pytest.raises(CosimError, match=r"component 'M' \(StateSpace.fmu\): recorded variable 'y' is an array "
                                             r"\(Float64 with 1 dimension\(s\)\); the master moves scalar variables"):
            cs.run(1.0, 0.1, record=["M.y"])


def test_fmi3_parameters_are_set_and_checked_by_their_type():
    """Parameters of an FMI 3 FMU through run(parameters=...): each type's setter, range checks by the FMI type."""
    f3 = fmu("3.0", "Feedthrough")
    with CoSimulation(system({"M": f3}), replace={"M": f3}) as cs:
        res = cs.run(0.2, 0.1, parameters={"M.Float64_fixed_parameter": 2.5, "M.Int8_input": -100,
                                           "M.UInt64_input": 2 ** 64 - 1, "M.Boolean_input": True,
                                           "M.String_input": "hi"},
                     record=["M.Int8_output", "M.UInt64_output", "M.Boolean_output"])
        assert (res.data["M.Int8_output"] == -100).all() and res.data["M.Int8_output"].dtype == np.int8
        assert (res.data["M.UInt64_output"] == 2 ** 64 - 1).all() and res.data["M.Boolean_output"].all()
        with pytest.raises(CosimError, match=r"parameter 'Int8_input' is a Int8 \(8-bit\); got 200, outside "
                                             r"\[-128, 127\]"):
            cs.run(0.2, 0.1, parameters={"M.Int8_input": 200})
        with pytest.raises(CosimError, match=r"parameter 'Float64_fixed_parameter' is a Float64; got 'x'"):
            cs.run(0.2, 0.1, parameters={"M.Float64_fixed_parameter": "x"})

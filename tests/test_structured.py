"""The structured bank (fdi.structured): wheel faults told from sensor faults.

Defining properties of every generator (the Massoumnia equations), the structure matrix against an independent
derivation (which relation uses which signal) and against the simulated responses, the verdict on latch patterns,
and each fault class isolated on the nonlinear robot with noise.
"""

import numpy as np
import pytest

from fdi.evaluation import Fault
from fdi.exceptions import DesignError, ScenarioError
from fdi.model import STATE_NAMES, OperatingPoint
from fdi.simulation import Scenario, simulate
from fdi.structured import FAULT_NAMES, decide, design_structured_bank
from fdi.trajectory import Circle, FigureEight

#: Which residual sees which fault, from the relations each one uses (module docstring of fdi.structured): the wheel
#: generators W use every output, V use phi, VX, VY, Vphi, and each sees its own wheel; K_p sees p and its rate; Yaw
#: sees the wheels and Vphi.
EXPECTED = {
    **{f"W{i}": {f"w{i}", "X", "Y", "phi", "VX", "VY", "Vphi"} for i in (1, 2, 3)},
    **{f"V{i}": {f"w{i}", "phi", "VX", "VY", "Vphi"} for i in (1, 2, 3)},
    "KX": {"X", "VX"}, "KY": {"Y", "VY"}, "Kphi": {"phi", "Vphi"}, "Yaw": {"w1", "w2", "w3", "Vphi"},
}


@pytest.mark.parametrize("scheme, C", [("decoupled", None), ("decoupled", np.eye(6)[2:]), ("fixed", None),
                                       ("decoupled", np.eye(6)[[0, 2, 3, 4, 5]])])
def test_every_generator_solves_the_massoumnia_equations(scheme, C):
    d = design_structured_bank(C=C, scheme=scheme, point=OperatingPoint.paper())
    A, B = d._model()
    Cm = np.eye(6) if C is None else C
    for g in d.generators:
        scale = max(1.0, np.abs(g.F).max(), np.abs(A).max())
        np.testing.assert_allclose(g.F @ g.P, g.P @ A + g.E @ Cm, rtol=0, atol=1e-9 * scale, err_msg=g.fault)
        np.testing.assert_allclose(g.M @ g.P, g.H @ Cm, rtol=0, atol=1e-12, err_msg=g.fault)
        np.testing.assert_allclose(g.G, g.P @ B, rtol=0, atol=1e-12, err_msg=g.fault)
        assert np.all(np.linalg.eigvals(g.F).real < 0), g.fault


def test_structure_is_the_relations_and_every_fault_is_told_apart():
    d = design_structured_bank()
    S = d.structure()
    for r, name in enumerate(d.names):
        assert {f for j, f in enumerate(FAULT_NAMES) if S[r, j]} == EXPECTED[name], name
    assert d.unseparable() == ([], [])
    # no sensor column is a wheel column or a union of wheel columns: sensor faults light a residual wheels never do
    wheel_rows = np.any(S[:, :3], axis=1)
    for j in range(3, 9):
        assert np.any(S[:, j] & ~wheel_rows), FAULT_NAMES[j]
    text = d.format_structure()
    assert "every single fault lights a distinct set of residuals" in text


def test_without_x_and_y_the_analysis_names_what_cannot_be_told_apart():
    d = design_structured_bank(C=np.eye(6)[2:])
    assert d.names == ("W1", "W2", "W3", "Kphi", "Yaw")
    assert design_structured_bank().names == ("W1", "W2", "W3", "V1", "V2", "V3", "KX", "KY", "Kphi", "Yaw")
    pairs, blind = d.unseparable()
    assert pairs == [("VX", "VY")] and blind == []
    assert "cannot be told apart: VX and VY" in d.format_structure()
    with pytest.raises(DesignError, match="needs phi, VX, VY and Vphi measured; Vphi is not"):
        design_structured_bank(C=np.eye(6)[:5])
    with pytest.raises(ScenarioError, match="sensor isolation needs phi, VX, VY and Vphi measured"):
        Scenario(C=np.eye(6)[:5], sensor_isolation=True, scheme="fixed")


def test_every_sensor_residual_has_the_same_noise_level_relative_to_the_wheel_generators():
    from fdi.structured import SENSOR_GAIN
    d = design_structured_bank()
    lv = d.noise_levels(1e-3, 0.1)
    np.testing.assert_allclose(lv[6:], SENSOR_GAIN * lv[:3].mean(), rtol=1e-9)
    # the wheel bank's own generators are today's, unscaled
    from fdi.decoupling import design_moving_bank
    for g, w in zip(d.generators[:3], design_moving_bank().generators):
        assert np.array_equal(g.M, w.M) and np.array_equal(g.H, w.H) and np.array_equal(g.F, w.F)


CIRCLE = Circle(0.2, 0.03)


def _response(**kw):
    """Peak change of every residual a fault makes, noise-free, robot moving and not stopped."""
    base = dict(trajectory=CIRCLE, duration=2.0, noise_variance=0.0, stop=False, sensor_isolation=True)
    clean = simulate(Scenario(**base))
    faulty = simulate(Scenario(**base, **kw))
    return np.abs(faulty.rnorm - clean.rnorm)[1000:].max(axis=0)


@pytest.mark.parametrize("fault", FAULT_NAMES)
def test_the_structure_matrix_is_what_the_simulated_residuals_do(fault):
    """Each fault on the nonlinear robot (from 1 s, noise-free): the residuals the structure says respond move by
    more than 1e-5, the others by less than 10 % of the smallest of those and 10 % of the threshold (what is left is
    the sampling of y along the path the fault changed, the controller reacting to it: the relations hold for the
    continuous signals; measured at most 6.4e-5, against 8.6e-4 and more for the residuals that see the fault)."""
    if fault.startswith("w"):
        dr = _response(faults=(Fault(int(fault[1]), 1.0, 0.5),))
    else:
        size = {"X": 0.01, "Y": 0.01, "phi": 0.02, "VX": 0.005, "VY": 0.005, "Vphi": 0.01}[fault]
        dr = _response(sensor_faults=f"{fault}:bias:1.0:{size}")
    names = design_structured_bank().names
    expect = np.array([fault in EXPECTED[n] for n in names])
    assert np.all(dr[expect] > 1e-5), dict(zip(names, dr))
    assert np.all(dr[~expect] < min(0.1 * dr[expect].min(), 0.1 * 8e-4)), dict(zip(names, dr))


def test_decide_on_latch_patterns():
    names = ("W1", "W2", "W3", "KX", "KY", "Kphi", "Yaw")   # without V1..V3 (X, Y not both unmeasured here: a
    n = None                                               # pattern test), KX's channel rule reads W1..W3
    # a wheel: its generator and Yaw
    assert decide([10, n, n, n, n, n, 5], names)["wheels"] == {1: 10}
    # two wheels, Yaw first
    assert decide([10, n, 12, n, n, n, 4], names)["wheels"] == {1: 10, 3: 12}
    # a wheel generator without Yaw: unexplained, no wheel
    v = decide([10, 11, n, n, n, n, n], names)
    assert v["wheels"] == {} and v["unexplained"] == 10
    # KX after a wheel generator names VX at once; alone it names X after the confirmation
    assert decide([7, n, n, 9, n, n, n], names, confirm=100)["sensors"] == {"VX": 9}
    assert decide([n, n, n, 9, n, n, n], names, confirm=100)["sensors"] == {"X": 109}
    assert decide([150, n, n, 9, n, n, n], names, confirm=200)["sensors"] == {"VX": 150}
    assert decide([150, n, n, 9, n, n, n], names, confirm=100)["sensors"] == {"X": 109}
    # Kphi names Vphi when Yaw latched first, phi otherwise
    assert decide([n, n, n, n, n, 30, 3], names)["sensors"] == {"Vphi": 30}
    assert decide([5, 5, 5, n, n, 6, n], names)["sensors"] == {"phi": 6}
    # a K before the wheel's latch: no wheel is declared
    v = decide([20, n, n, n, n, 15, 10], names)
    assert v["wheels"] == {} and v["sensor_detected"] == 15
    # all three wheel generators elevated: a rate sensor, not a wheel
    up = [8, 9, 9, n, n, 40, 2]
    assert decide([10, 12, 11, n, n, 40, 3], names, elevated=up)["wheels"] == {}
    assert decide([10, n, n, n, n, n, 3], names, elevated=[8, n, 9, n, n, n, 2])["wheels"] == {1: 10}
    # with V1..V3: a position fault lights W (which reads X) but not V, so KX names X
    full = ("W1", "W2", "W3", "V1", "V2", "V3", "KX", "KY", "Kphi", "Yaw")
    assert decide([5, 6, 5, n, n, n, 9, n, n, n], full, confirm=100)["sensors"] == {"X": 109}
    assert decide([5, 6, 5, 7, n, n, 9, n, n, n], full, confirm=100)["sensors"] == {"VX": 9}


def test_engines_agree_with_sensor_isolation():
    sc = Scenario(trajectory=CIRCLE, duration=1.5, sensor_faults="Vphi:bias:0.8:0.03", sensor_isolation=True,
                  stop=False)
    a, b = simulate(sc), simulate(sc, engine="reference")
    peaks = ("peak_pre_fault", "peak_post_fault", "residual_peaks")
    assert {k: v for k, v in a.summary.items() if k not in peaks} == {k: v for k, v in b.summary.items()
                                                                      if k not in peaks}
    assert a.summary["sensor_faults"] == {"Vphi": pytest.approx(a.summary["sensor_detected"])}
    np.testing.assert_allclose(a.rnorm, b.rnorm, rtol=0, atol=1e-12)
    assert a.rnorm.shape[1] == 10 and a.residual_names[3:] == ["r_V1", "r_V2", "r_V3", "r_KX", "r_KY", "r_Kphi",
                                                               "r_Yaw"]
    names, data = a.columns()
    assert names[-6:] == [f"sensor_{c}" for c in STATE_NAMES] and data.shape[1] == len(names)


WHEEL_CASES = [((Fault(1, 6.0),), {1}), ((Fault(2, 6.0, 0.5),), {2}), ((Fault(3, 6.0, 0.6),), {3}),
               ((Fault(1, 6.0), Fault(2, 6.0)), {1, 2}), ((Fault(2, 6.0), Fault(3, 6.0)), {2, 3})]
SENSOR_CASES = ["X:bias:6:0.01", "Y:drift:6:0.005", "phi:bias:6:0.02", "VX:bias:6:0.005", "VY:drift:6:0.003",
                "Vphi:bias:6:0.01", "phi:stuck:6", "VX:stuck:6", "Vphi:stuck:6", "X:stuck:6", "Vphi:drift:6:0.01"]


@pytest.mark.parametrize("seed", [0, 1])
def test_each_fault_class_is_isolated_on_the_nonlinear_robot_with_noise(seed):
    traj = FigureEight(0.3, 0.04)
    for faults, wheels in WHEEL_CASES:
        s = simulate(Scenario(trajectory=traj, duration=8.0, faults=faults, seed=seed, sensor_isolation=True)).summary
        assert {int(k) for k, v in s["latch_times"].items() if v is not None} == wheels, (faults, s)
        assert s["sensor_faults"] == {} and s["isolated"], (faults, s)
    for spec in SENSOR_CASES:
        s = simulate(Scenario(trajectory=traj, duration=8.0, sensor_faults=spec, seed=seed,
                              sensor_isolation=True)).summary
        assert all(v is None for v in s["latch_times"].values()), (spec, s)
        assert list(s["sensor_faults"]) == [spec.split(":")[0]], (spec, s)

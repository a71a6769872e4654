"""Defining properties of the plants in fdi.plants (math only, no FMI)."""

import numpy as np
import pytest

from fdi.exceptions import ScenarioError
from fdi.model import PAPER_TORQUES, OperatingPoint, Robot, RobotParams, linearize
from fdi.plants import (
    HiFi,
    HiFiPlant,
    LinearPlant,
    NominalPlant,
    make_plant,
    wheel_jacobian,
    wheel_speeds,
)

X0 = np.array([0.0, 0.0, 0.0, 0.02, 0.0, 0.0])
TAU = np.array(PAPER_TORQUES)


def run(plant, u_of_k, n, h=1e-3, x0=X0):
    s = plant.initial(x0, u_of_k(0))
    out = [plant.output(s).copy()]
    for k in range(n):
        s = plant.step(s, u_of_k(k), h)
        out.append(plant.output(s).copy())
    return np.array(out)


def varying_u(k):
    """A torque sequence that excites every mode (rotation, both translations)."""
    return TAU + 0.05 * np.array([np.sin(0.01 * k), np.cos(0.013 * k), np.sin(0.007 * k + 1.0)])


# --- wheel kinematics -----------------------------------------------------------------------------------------

def test_wheel_speeds_of_pure_rotation_and_translation():
    p = RobotParams()
    # spinning on the spot at 1 rad/s: every contact point moves at R along its tangent
    assert np.allclose(wheel_speeds([0, 0, 0.7, 0, 0, 1.0]), p.R / p.Rw, rtol=1e-15)
    # along +X at heading 0: wheel 3 (270 deg, tangent +X) at full speed, wheels 1 and 2 at -1/2
    assert np.allclose(wheel_speeds([0, 0, 0, 0.02, 0, 0]), np.array([-0.5, -0.5, 1.0]) * 0.02 / p.Rw, atol=1e-15)
    # along +Y at heading 0: wheels 1 and 2 at +-sqrt(3)/2, wheel 3 still
    assert np.allclose(wheel_speeds([0, 0, 0, 0, 0.02, 0]), np.array([1, -1, 0]) * np.sqrt(3) / 2 * 0.02 / p.Rw,
                       atol=1e-15)


@pytest.mark.parametrize("phi", [0.0, 0.5, -2.0, 3.0])
def test_wheel_map_is_the_transpose_of_the_models_force_map(phi):
    """Virtual power: Rw J(phi)^T maps wheel forces to (Fx, Fy, torque); the model's input matrix B
    (docs/theory.md §2) must be that map scaled by 2 a1 (forces) and b1 / R (torque)."""
    p = RobotParams()
    k = p.coefficients()
    G = p.Rw * wheel_jacobian(phi, p).T
    B = linearize(OperatingPoint(phi, 0.0, 0.02)).B
    assert np.allclose(B[3:5], 2 * k.a1 * G[0:2], rtol=1e-13, atol=1e-15)
    assert np.allclose(B[5], k.b1 / p.R * G[2], rtol=1e-13)


def test_coulomb_in_its_linear_regime_is_extra_viscous_friction():
    """Fc tanh(w / ws) ~ (Fc / ws) w for |w| << ws: the hi-fi plant must then be the nominal robot with
    beta + Fc / ws.  This checks the wheel-speed map against the model's own derivation of beta."""
    ws, extra = 1e5, 0.05       # |w| < 5 rad/s here: tanh(x) = x (1 - x^2/3 ...), relative error < 1e-9
    hi = HiFiPlant(hifi=HiFi(coulomb=extra * ws, coulomb_speed=ws))
    ref = Robot(RobotParams(beta=RobotParams().beta + extra))
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 2), rng.uniform(-np.pi, np.pi, 1), rng.normal(0, 0.05, 3)])
        u = rng.normal(0, 0.1, 3)
        fd = hi.f(np.concatenate([x, u]), u)[:6]
        assert np.allclose(fd, ref.f(x, u), rtol=1e-8, atol=1e-9)


# --- hi-fi plant ------------------------------------------------------------------------------------------------

def test_hifi_with_nominal_settings_is_the_nominal_robot():
    """Zero lag, zero Coulomb, factors 1: the same arithmetic as Robot.rk4_step (tolerance: rounding only)."""
    hi = run(HiFiPlant(), varying_u, 2000)
    nom = run(NominalPlant(), varying_u, 2000)
    assert HiFi().nominal
    assert np.allclose(hi, nom, rtol=0, atol=1e-14)


def test_hifi_factors_give_the_scaled_robot():
    hf = HiFi(M_factor=1.3, Io_factor=0.8, IQ_factor=1.2, beta_factor=0.7)
    assert hf.robot_params() == RobotParams().scaled(M=1.3, Io=0.8, IQ=1.2, beta=0.7)
    hi = run(HiFiPlant(hifi=hf), varying_u, 500)
    nom = run(NominalPlant(hf.robot_params()), varying_u, 500)
    assert np.allclose(hi, nom, rtol=0, atol=1e-14)
    assert not hf.nominal


def test_actuator_lag_is_first_order():
    """From rest (tau_a(0) = 0) a constant command gives tau_a(t) = u (1 - exp(-t/T))."""
    T, h = 0.004, 1e-3
    plant = HiFiPlant(hifi=HiFi(actuator_lag=T, substeps=4))
    s = plant.initial(X0, np.zeros(3))
    for k in range(1, 21):
        s = plant.step(s, TAU, h)
        # RK4 with h/T = 1/16 per sub-step: relative error (h/T)^5/120 = 8e-9 per sub-step
        assert np.allclose(s[6:], TAU * (1 - np.exp(-k * h / T)), rtol=1e-6, atol=0)


def test_actuator_lag_converges_to_the_nominal_robot():
    """The lagged torque differs from the command by O(T), so the trajectories do too: halving T halves the
    error (ratio 2 within 10 %), and the motor currents start in steady state (tau_a(0) = u0)."""
    nom = run(NominalPlant(), varying_u, 1000)
    err = []
    for T in (0.004, 0.002, 0.001):
        hi = run(HiFiPlant(hifi=HiFi(actuator_lag=T, substeps=4)), varying_u, 1000)
        err.append(np.abs(hi - nom).max())
    assert err[0] > 0
    assert 1.8 < err[0] / err[1] < 2.2 and 1.8 < err[1] / err[2] < 2.2


def test_coulomb_friction_opposes_motion():
    """Coulomb friction takes energy out: with no torque the robot coasts to a lower speed than without it."""
    zero = lambda k: np.zeros(3)  # noqa: E731
    free = run(NominalPlant(), zero, 100)
    fric = run(HiFiPlant(hifi=HiFi(coulomb=0.005)), zero, 100)
    assert np.linalg.norm(fric[-1, 3:]) < np.linalg.norm(free[-1, 3:])
    plant = HiFiPlant(hifi=HiFi(coulomb=0.005))
    assert np.all(np.sign(plant.friction_torques(X0)) == np.sign(wheel_speeds(X0)))


@pytest.mark.parametrize("field,value,match", [("actuator_lag", -1e-3, "actuator_lag must be at least 0"),
                                               ("M_factor", 0.0, "M_factor must be greater than 0"),
                                               ("coulomb", float("nan"), "coulomb must be a finite number"),
                                               ("substeps", 0, "substeps must be a positive integer")])
def test_hifi_rejects_bad_parameters(field, value, match):
    with pytest.raises(ScenarioError, match=match):
        HiFi(**{field: value})


# --- linear plant -----------------------------------------------------------------------------------------------

def test_linear_plant_matches_the_robot_to_first_order():
    """f_lin - f = O(|dx|^2 + |du|^2) near the point: exact at the point, the error falls 4x when the
    perturbation halves (ratio 4 within 5 %)."""
    for point in (OperatingPoint.paper(), OperatingPoint(0.5, 0.0, 0.02)):
        lin, robot = LinearPlant(point), Robot()
        x0, u0 = lin.model.x0, lin.model.u0
        assert np.allclose(lin.f(x0, u0), robot.f(x0, u0), rtol=0, atol=1e-15)
        d = np.random.default_rng(3).normal(0, 1, 9) * np.r_[0.1, 0.1, 0.05, 0.01, 0.01, 0.05, 0.01, 0.01, 0.01]
        err = [np.abs(lin.f(x0 + e * d[:6], u0 + e * d[6:]) - robot.f(x0 + e * d[:6], u0 + e * d[6:])).max()
               for e in (1.0, 0.5, 0.25)]
        assert 3.8 < err[0] / err[1] < 4.2 and 3.8 < err[1] / err[2] < 4.2


def test_linear_plant_zoh_is_exact():
    """Exact ZOH: two steps of h are one step of 2h (to rounding), and RK4 agrees to O(h^4)."""
    lin = LinearPlant(OperatingPoint(0.5, 0.0, 0.02))
    u = lin.model.u0 + 0.03
    x = lin.model.x0
    two = lin.step(lin.step(x, u, 1e-3), u, 1e-3)
    assert np.allclose(two, lin.step(x, u, 2e-3), rtol=1e-14, atol=1e-16)
    rk = make_plant("linear", point=OperatingPoint(0.5, 0.0, 0.02), method="rk4")
    a, b = run(lin, varying_u, 1000, x0=x), run(rk, varying_u, 1000, x0=x)
    # RK4 against the exact flow: relative error (h b2)^5 / 120 = 2e-8 a step on the fastest mode (measured 5e-9)
    assert np.abs(a - b).max() < 2e-8


def test_linear_plant_tracks_the_robot_near_the_point():
    """Fault-free at the paper's point the robot settles from VX = 0.02 to 0.0201715 m/s: a deviation of
    2e-4 m/s, so the linearisation error (second order) stays below 1e-7 over 2 s."""
    lin = run(LinearPlant(), lambda k: TAU, 2000)
    nom = run(NominalPlant(), lambda k: TAU, 2000)
    assert abs(nom[-1, 3] - 0.0201715) < 1e-7
    assert np.abs(lin - nom).max() < 1e-7


def test_make_plant_rejects_unknown_kind():
    with pytest.raises(ScenarioError, match="plant kind must be"):
        make_plant("spring")


def test_friction_uses_the_documented_wheel_map():
    """The hot-path friction (scalar formula) is Fc tanh(wheel_speeds(x) / ws) with the documented map."""
    plant = HiFiPlant(hifi=HiFi(coulomb=0.003, coulomb_speed=0.2, M_factor=1.3))
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 2), rng.uniform(-4, 4, 1), rng.normal(0, 0.1, 3)])
        want = 0.003 * np.tanh(wheel_speeds(x, plant.params) / 0.2)
        assert np.allclose(plant.friction_torques(x), want, rtol=1e-13, atol=1e-18)

"""The robot model: coefficients, torque map, equilibria, linearization (docs/theory.md §§1-2)."""

import numpy as np
import pytest

import fdi
from fdi.model import PAPER_TORQUES, T_U, Robot, RobotParams


def test_coefficients_match_theory():
    k = RobotParams().coefficients()
    np.testing.assert_allclose(k.as_array(), [2.64466307, -39.33275151, 0.04792129483, 31.4027494, 77.06116942],
                               rtol=1e-9)


def test_torque_map_roundtrip():
    tau = np.array([0.3, -0.2, 0.7])
    U = fdi.torques_to_U(tau)
    np.testing.assert_allclose(U, [0.3 - 0.2 - 1.4, 0.5, 0.8])
    np.testing.assert_allclose(fdi.U_to_torques(U), tau, atol=1e-15)
    np.testing.assert_allclose(fdi.torques_to_U(PAPER_TORQUES), [-0.3, 0.0, 0.0], atol=1e-15)


def test_paper_equilibrium_velocity():
    k = RobotParams().coefficients()
    U1 = fdi.torques_to_U(PAPER_TORQUES)[0]
    assert k.a1 * U1 / k.a2 == pytest.approx(0.0201715, abs=5e-8)
    tau = fdi.equilibrium_torques(0.0, k.a1 * U1 / k.a2, 0.0)
    np.testing.assert_allclose(tau, PAPER_TORQUES, atol=1e-12)


@pytest.mark.parametrize("phi,vx,vy", [(0.5, 0.0, 0.02), (0.0, 0.02, 0.0), (-1.2, 0.03, -0.01), (2.5, -0.01, 0.04)])
def test_equilibrium_is_equilibrium(phi, vx, vy):
    robot = Robot()
    tau = fdi.equilibrium_torques(phi, vx, vy)
    xdot = robot.f(np.array([0.1, -0.2, phi, vx, vy, 0.0]), tau)
    np.testing.assert_allclose(xdot[3:], 0.0, atol=1e-14)
    np.testing.assert_allclose(xdot[:3], [vx, vy, 0.0], atol=1e-15)


def test_equilibrium_example_from_theory():
    np.testing.assert_allclose(fdi.equilibrium_torques(0.5, 0.0, 0.02), [0.0515874, -0.0991224, 0.0475350], atol=5e-8)


def test_linearization_at_paper_point():
    k = RobotParams().coefficients()
    lm = fdi.linearize()
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1
    U1 = -0.3
    A[3, 2:] = [0.0, k.a2, 0.0, 0.0]
    A[4, 2:] = [-k.a1 * U1, 0.0, k.a2, k.a4 * 0.02]
    A[5, 5] = -k.b2
    B = np.zeros((6, 3))
    B[3] = [-k.a1, -k.a1, 2 * k.a1]
    B[4] = [np.sqrt(3) * k.a1, -np.sqrt(3) * k.a1, 0.0]
    B[5] = [k.b1] * 3
    np.testing.assert_allclose(lm.A, A, atol=1e-12)
    np.testing.assert_allclose(lm.B, B, atol=1e-12)
    np.testing.assert_allclose(lm.C, np.eye(6))
    np.testing.assert_allclose(lm.c, 0.0, atol=1e-14)


def test_affine_term_nonzero_off_the_paper_point():
    lm = fdi.linearize(fdi.OperatingPoint(0.5, 0.0, 0.02))
    np.testing.assert_allclose(lm.c, [0, 0, 0, 0.393328, 0, 0], atol=5e-7)


def _fd_jacobians(robot, x, u, eps=1e-6):
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        A[:, j] = (robot.f(x + d, u) - robot.f(x - d, u)) / (2 * eps)
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        B[:, j] = (robot.f(x, u + d) - robot.f(x, u - d)) / (2 * eps)
    return A, B


def test_jacobians_match_finite_differences_at_random_points():
    rng = np.random.default_rng(1)
    robot = Robot(RobotParams(M=5.2, beta=0.3))
    for _ in range(20):
        x = rng.normal(size=6) * [1, 1, 2, 0.1, 0.1, 0.5]
        u = rng.normal(size=3) * 0.2
        A, B = robot.jacobians(x, u)
        Afd, Bfd = _fd_jacobians(robot, x, u)
        # central differences: error O(eps^2 * f''') ~ 1e-10 here
        np.testing.assert_allclose(A, Afd, atol=1e-8)
        np.testing.assert_allclose(B, Bfd, atol=1e-8)


def test_linear_model_is_first_order_accurate():
    point = fdi.OperatingPoint(0.7, 0.01, -0.02)
    lm = fdi.linearize(point)
    robot = Robot()
    rng = np.random.default_rng(2)
    for _ in range(5):
        dx = rng.normal(size=6) * 1e-4
        du = rng.normal(size=3) * 1e-4
        x, u = lm.x0 + dx, lm.u0 + du
        err = robot.f(x, u) - (lm.A @ x + lm.B @ u + lm.c)
        assert np.linalg.norm(err) < 1e-6  # second-order remainder, |d|^2 ~ 1e-8 times curvature


def test_rk4_converges_with_fourth_order():
    robot = Robot()
    x0 = np.array([0, 0, 0.3, 0.02, -0.01, 0.5])
    u = np.array([0.1, -0.2, 0.05])

    def run(h, T=0.2):
        x = x0.copy()
        for _ in range(int(round(T / h))):
            x = robot.rk4_step(x, u, h)
        return x

    ref = run(1e-5)
    e1, e2 = np.linalg.norm(run(4e-3) - ref), np.linalg.norm(run(2e-3) - ref)
    assert 12 < e1 / e2 < 20  # 2^4 = 16


def test_bad_parameters_are_refused():
    with pytest.raises(fdi.ScenarioError, match="robot parameter M must be positive; got -1"):
        RobotParams(M=-1)
    with pytest.raises(fdi.ScenarioError, match="robot parameter beta must be a finite number"):
        RobotParams(beta=float("nan"))
    with pytest.raises(fdi.DimensionError, match="C has the wrong number of columns; expected 6 instead of 5"):
        fdi.linearize(C=np.eye(5))
    assert T_U.shape == (3, 3)

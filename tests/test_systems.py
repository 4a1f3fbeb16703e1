"""Systems of class (15): construction, the robot's Euler model (eq. 48), the reference, linearisation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.model.systems import DiscreteSystem, RobotPlant, linearize, robot_system, sine_reference

DT = 0.005


def paper_robot() -> tl.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return tl.Robot.paper()


DIST = tl.Disturbance(viscous=0.7, coulomb=0.4, coulomb_velocity=0.05, bias=0.3, amplitude=0.5, frequency=0.2)


def test_robot_model_is_eq_48_written_out() -> None:
    robot = paper_robot()
    alpha = math.radians(30.0)
    sysm = robot_system(robot, alpha=alpha, dt=DT, disturbance=DIST)
    rng = np.random.default_rng(3)
    X = rng.uniform(-0.3, 0.3, size=(5, 2))
    u = rng.uniform(-20, 20, size=(5, 1))
    k = 17
    t = k * DT
    inertia = 14.0 * 0.9**2 / 3.0
    g_torque = -14.0 * 9.81 * 0.45 * math.sin(alpha) * np.sin(X[:, 0])
    td = 0.7 * X[:, 1] + 0.4 * np.tanh(X[:, 1] / 0.05) + 0.3 + 0.5 * math.sin(2 * math.pi * 0.2 * t)
    expected = np.stack([X[:, 0] + DT * X[:, 1], X[:, 1] + DT * (u[:, 0] - g_torque - td) / inertia], axis=-1)
    np.testing.assert_allclose(sysm.step(k, X, u), expected, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(sysm.input_matrix(X[0], k), [[0.0], [DT / inertia]], rtol=1e-14)
    assert (sysm.p, sysm.r, sysm.m) == (2, 1, 2)


def test_robot_jacobian_matches_finite_differences() -> None:
    sysm = robot_system(paper_robot(), disturbance=DIST)
    X = np.array([[0.2, 0.03], [-0.1, -0.4], [0.0, 0.0]])
    J = sysm.df(X, 5)
    h = 1e-6
    for j in range(2):
        dX = np.zeros(2)
        dX[j] = h
        fd = (sysm.f(X + dX, 5) - sysm.f(X - dX, 5)) / (2 * h)
        np.testing.assert_allclose(J[..., :, j], fd, rtol=1e-6, atol=1e-9)


def test_euler_robot_plant_equals_the_model_and_rk4_is_close() -> None:
    robot = paper_robot()
    alpha = math.radians(30.0)
    sysm = robot_system(robot, alpha=alpha, dt=DT, disturbance=DIST)
    leg = tl.LegPlant(robot, alpha=alpha, disturbance=DIST)
    X = np.array([0.1, -0.2])
    u = np.array([3.0])
    np.testing.assert_allclose(RobotPlant(leg, DT, method="euler").step(4, X, u), sysm.step(4, X, u), rtol=1e-15)
    rk4 = RobotPlant(leg, DT, method="rk4", substeps=4).step(4, X, u)
    # Euler's local error is O(dt^2): close but not equal.
    assert 0 < np.max(np.abs(rk4 - sysm.step(4, X, u))) < 1e-4


def test_batched_step_equals_single() -> None:
    sysm = robot_system(paper_robot(), disturbance=DIST)
    X = np.random.default_rng(0).normal(size=(3, 4, 2)) * 0.2
    u = np.random.default_rng(1).normal(size=(3, 4, 1))
    batched = sysm.step(9, X, u)
    for i in range(3):
        for j in range(4):
            np.testing.assert_array_equal(batched[i, j], sysm.step(9, X[i, j], u[i, j]))


def test_sine_reference_has_the_exact_derivative() -> None:
    ref = sine_reference(amplitude=math.radians(15.0), period=10.0, dt=DT, n_steps=2000)
    assert ref.y_d.shape == (2001, 2)
    np.testing.assert_allclose(ref.t, DT * np.arange(2001))
    central = (ref.y_d[2:, 0] - ref.y_d[:-2, 0]) / (2 * DT)
    # Central differences are O(dt^2): A w^3 dt^2 / 6 ~ 3e-7.
    np.testing.assert_allclose(central, ref.y_d[1:-1, 1], atol=5e-7)
    np.testing.assert_allclose(np.max(ref.y_d[:, 0]), math.radians(15.0), rtol=1e-6)


def test_linearize_linear_system_and_model_inverse() -> None:
    A = np.array([[1.0, 0.01], [-0.02, 0.98]])
    B = np.array([[0.0005], [0.01]])
    C = np.array([[1.0, 0.0]])
    sysm = DiscreteSystem.linear(A, B, C)
    y = np.sin(np.linspace(0, 3, 51))[:, None]
    ref = tl.Reference.from_array(y, 0.01)
    lin = linearize(sysm, ref, X_d=np.column_stack([y[:, 0], np.zeros(51)]))
    np.testing.assert_array_equal(lin.A, np.broadcast_to(A, (50, 2, 2)))
    np.testing.assert_array_equal(lin.B, np.broadcast_to(B, (50, 2, 1)))
    # u_d inverts the model one step ahead: C (A X_d + B u_d) = y_d(k+1) (C B is invertible here).
    pred = (lin.X_d[:-1] @ A.T + lin.u_d @ B.T) @ C.T
    np.testing.assert_allclose(pred, y[1:], atol=1e-12)


def test_finite_difference_linearisation_of_a_nonlinear_system() -> None:
    def f(X: np.ndarray, k: int) -> np.ndarray:
        X = np.asarray(X)
        return np.stack([X[..., 0] + 0.01 * X[..., 1], X[..., 1] - 0.01 * np.sin(X[..., 0])], axis=-1)

    def B(X: np.ndarray, k: int) -> np.ndarray:
        X = np.asarray(X)
        out = np.zeros((*X.shape[:-1], 2, 1))
        out[..., 1, 0] = 0.01 * (1.0 + 0.5 * np.cos(X[..., 0]))
        return out

    sysm = DiscreteSystem(f=f, B=B, C=np.eye(2))
    ref = sine_reference(amplitude=0.4, period=1.0, dt=0.01, n_steps=30)
    X_d = ref.y_d
    u_d = np.full((30, 1), 2.0)
    lin = linearize(sysm, ref, u_d=u_d)
    x = X_d[:-1, 0]
    expected = np.zeros((30, 2, 2))
    expected[:, 0, 0] = 1.0
    expected[:, 0, 1] = 0.01
    expected[:, 1, 0] = -0.01 * np.cos(x) - 0.01 * 0.5 * np.sin(x) * 2.0
    expected[:, 1, 1] = 1.0
    np.testing.assert_allclose(lin.A, expected, atol=1e-9)


def test_validation_names_the_field() -> None:
    with pytest.raises(tl.ValidationError, match=r"system\.C"):
        DiscreteSystem(f=lambda X, k: X, B=np.zeros((2, 1)), C=np.zeros(3))
    with pytest.raises(tl.ValidationError, match=r"system\.B"):
        DiscreteSystem(f=lambda X, k: X, B=np.zeros((3, 1)), C=np.eye(2))
    with pytest.raises(tl.ValidationError, match=r"system\.f"):
        DiscreteSystem(f=lambda X, k: np.zeros(3), B=np.zeros((2, 1)), C=np.eye(2))
    with pytest.raises(tl.ValidationError, match=r"reference\.t"):
        tl.Reference(t=np.zeros(3), y_d=np.zeros((4, 2)), dt=0.1)
    with pytest.raises(tl.ValidationError, match="period"):
        sine_reference(period=0.0)
    leg = tl.LegPlant(paper_robot())
    with pytest.raises(tl.ValidationError, match=r"robot_plant\.method"):
        RobotPlant(leg, method="midpoint")  # type: ignore[arg-type]


def test_linearize_refuses_an_input_matrix_that_changes_shape_along_the_reference() -> None:
    def B(X, k):  # (2, 1) at rest, as DiscreteSystem checks, (2, 2) away from it
        X = np.asarray(X)
        cols = 1 if np.all(X == 0.0) else 2
        return np.ones((*X.shape[:-1], 2, cols))

    sysm = DiscreteSystem(f=lambda X, k: np.asarray(X, dtype=float), B=B, C=np.eye(2))
    ref = tl.Reference.from_array(np.ones((5, 2)), 0.01)
    with pytest.raises(tl.ValidationError, match=r"system\.B"):
        linearize(sysm, ref)
    assert linearize(sysm, tl.Reference.from_array(np.zeros((5, 2)), 0.01)).B.shape == (4, 2, 1)

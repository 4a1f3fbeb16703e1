"""The continuous model, the paper's Euler model and the accurate integrator."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import tractionlab as tl
from tractionlab import Disturbance, LegPlant, Robot, ValidationError
from tractionlab.model.dynamics import Integrator


@pytest.fixture(scope="module")
def plant() -> LegPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return LegPlant(Robot.paper(), alpha=math.radians(30.0))


def reference_solution(plant: LegPlant, x0, u: float, t_end: float) -> np.ndarray:
    """An independent integrator (scipy's DOP853 at tight tolerance)."""
    sol = solve_ivp(lambda t, x: plant.derivative(t, x, u), (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[:, -1]


def test_derivative_is_eq47(plant):
    x = np.array([0.1, -0.3])
    r = plant.robot
    expected = (0.7 - r.gravity_torque(0.1, plant.alpha)) / r.inertia
    np.testing.assert_allclose(plant.derivative(0.0, x, 0.7), [-0.3, expected], rtol=1e-14)


def test_euler_step_is_eq48(plant):
    x, u, dt = np.array([0.05, 0.2]), 1.5, 0.005
    r = plant.robot
    gdd = (u + r.leg.mass * r.gravity * r.leg.com_distance * math.sin(plant.alpha) * math.sin(0.05)) / r.inertia
    np.testing.assert_allclose(plant.euler_step(0.0, x, u, dt), [0.05 + dt * 0.2, 0.2 + dt * gdd], rtol=1e-15)


def test_upright_is_unstable_when_tilted(plant):
    traj = plant.simulate([1e-4, 0.0], np.zeros(400), 0.005)
    assert traj.x[-1, 0] > 10 * 1e-4  # falls away from gamma = 0
    flat = LegPlant(plant.robot, alpha=0.0)
    np.testing.assert_allclose(flat.simulate([1e-4, 0.0], np.zeros(400), 0.005).x[-1], [1e-4, 0.0], atol=1e-15)


@pytest.mark.parametrize("alpha", [0.0, 0.5, math.radians(50.0)])
def test_energy_conserved_unforced_undamped(plant, alpha):
    p = LegPlant(plant.robot, alpha=alpha)
    x0 = np.array([0.2, 0.5])
    sol = solve_ivp(
        lambda t, x: p.derivative(t, x, 0.0), (0.0, 5.0), x0, method="DOP853", rtol=1e-12, atol=1e-13,
        dense_output=True,
    )  # fmt: skip
    energies = p.energy(sol.sol(np.linspace(0, 5, 200)).T)
    assert np.ptp(energies) < 1e-9 * max(1.0, abs(energies[0]))
    # The RK4 plant conserves it to its truncation error too.
    traj = p.simulate(x0, np.zeros(1000), 0.005, method="rk4", substeps=1)
    assert np.ptp(p.energy(traj.x)) < 1e-8 * abs(energies[0])


def test_energy_balance_with_friction_and_input(plant):
    """dE/dt = u gamma_dot - T_d gamma_dot: integrate the power and compare."""
    d = Disturbance(viscous=0.8, coulomb=0.4)
    p = LegPlant(plant.robot, alpha=plant.alpha, disturbance=d)
    u = 0.6

    def rhs(t, z):
        x = z[:2]
        power = (u - d.torque(t, x[1])) * x[1]
        return np.concatenate([p.derivative(t, x, u), [power]])

    sol = solve_ivp(rhs, (0.0, 3.0), [0.1, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-13)
    e0 = p.energy(np.array([0.1, 0.0]))
    e1 = p.energy(sol.y[:2, -1])
    assert e1 - e0 == pytest.approx(sol.y[2, -1], abs=1e-9)


def _order(plant: LegPlant, method: str) -> float:
    x0 = np.array([0.15, -0.4])
    t_end, u = 1.0, 0.9
    exact = reference_solution(plant, x0, u, t_end)
    errs, dts = [], [0.02, 0.01, 0.005, 0.0025]
    for dt in dts:
        n = round(t_end / dt)
        traj = plant.simulate(x0, np.full(n, u), dt, method=method, substeps=1)
        errs.append(np.linalg.norm(traj.x[-1] - exact))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    return float(slope)


def test_rk4_converges_at_fourth_order(plant):
    p = LegPlant(plant.robot, alpha=plant.alpha, disturbance=Disturbance(viscous=0.5, amplitude=0.3, frequency=0.5))
    assert _order(p, "rk4") == pytest.approx(4.0, abs=0.2)


def test_euler_converges_at_first_order(plant):
    assert _order(plant, "euler") == pytest.approx(1.0, abs=0.1)


def test_substeps_equal_smaller_steps(plant):
    u = np.linspace(-1, 1, 50)
    coarse = plant.simulate([0.1, 0.0], u, 0.01, substeps=4)
    fine = plant.simulate([0.1, 0.0], np.repeat(u, 4), 0.0025, substeps=1)
    np.testing.assert_allclose(coarse.x[-1], fine.x[-1], rtol=1e-13, atol=1e-15)


def test_simulate_batched_equals_single(plant):
    rng = np.random.default_rng(7)
    x0 = rng.uniform(-0.2, 0.2, size=(3, 2))
    u = rng.uniform(-2, 2, size=(3, 100))
    batch = plant.simulate(x0, u, 0.005)
    assert batch.x.shape == (3, 101, 2)
    for j in range(3):
        np.testing.assert_array_equal(plant.simulate(x0[j], u[j], 0.005).x, batch.x[j])


def test_disturbance_torque_and_validation():
    d = Disturbance(viscous=2.0, coulomb=0.5, coulomb_velocity=0.01, bias=0.1, amplitude=0.3, frequency=1.0)
    assert float(d.torque(0.25, 1.0)) == pytest.approx(2.0 + 0.5 * math.tanh(100.0) + 0.1 + 0.3)
    assert float(d.torque(0.0, -1.0)) == pytest.approx(-2.0 - 0.5 * math.tanh(100.0) + 0.1)
    for kwargs, field in [
        ({"viscous": -1.0}, "disturbance.viscous"),
        ({"coulomb_velocity": 0.0}, "disturbance.coulomb_velocity"),
        ({"frequency": float("nan")}, "disturbance.frequency"),
    ]:
        with pytest.raises(ValidationError) as info:
            Disturbance(**kwargs)
        assert info.value.field == field


def test_plant_validation(plant):
    with pytest.raises(ValidationError, match=r"plant\.alpha"):
        LegPlant(plant.robot, alpha=math.radians(60.0))
    with pytest.raises(ValidationError, match="x0"):
        plant.simulate([0.1], np.zeros(3), 0.005)
    with pytest.raises(ValidationError, match="dt"):
        plant.simulate([0.1, 0.0], np.zeros(3), 0.0)
    with pytest.raises(ValidationError, match="method"):
        plant.step(0.0, [0.0, 0.0], 0.0, 0.005, method="heun")


def test_integrator_is_an_enum_and_the_strings_still_name_it(plant):
    x0, u, dt = np.array([0.1, -0.2]), 3.0, 0.005
    assert [m.value for m in Integrator] == ["euler", "rk4"]
    for method in Integrator:
        by_name = plant.step(0.0, x0, u, dt, method=method.value)
        np.testing.assert_array_equal(plant.step(0.0, x0, u, dt, method=method), by_name)
    np.testing.assert_array_equal(plant.step(0.0, x0, u, dt, method="euler"), plant.euler_step(0.0, x0, u, dt))
    np.testing.assert_array_equal(
        plant.step(0.0, x0, u, dt, method="rk4", substeps=3), plant.rk4_step(0.0, x0, u, dt, 3)
    )
    with pytest.raises(ValidationError, match='"euler" or "rk4"'):
        plant.simulate(x0, np.zeros(3), dt, method="heun")  # refused before any step
    with pytest.raises(ValidationError, match=r"robot_plant\.method"):
        tl.RobotPlant(plant, method=4)  # type: ignore[arg-type]
    assert tl.RobotPlant(plant, method="euler").method is Integrator.EULER

"""Tension distribution (model.tensions, Robot.tensions) against independent computations.

The checks: the 2 x 2 linear system ``[-J^T; c^T] tau = [u; F]`` solved directly, the force on
the brace built from the cable directions, an LP (scipy.optimize.linprog) for the traction
range, batched == single, and a hypothesis property over poses and demands.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from tractionlab import InfeasibleError, Robot, ValidationError, deg
from tractionlab.model.tensions import Binding, TensionPriority, tension_distribution

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ROBOT = Robot.paper()


def _direct(robot: Robot, u: float, f: float, gamma: float) -> np.ndarray:
    """Solve the torque and traction equations for both tensions (no limits)."""
    jac = robot.jacobian(gamma)
    b = robot.brace_position(gamma)
    s = robot.cable_directions(gamma)
    e = b / np.linalg.norm(b)
    coef = -(s @ e)
    return np.linalg.solve(np.array([-jac, coef]), np.array([u, f]))


def test_torque_and_traction_from_the_force_on_the_brace():
    """u = -J^T tau and F agree with the moment and axial part of the cable forces."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        gamma = rng.uniform(*ROBOT.gamma_limits)
        alpha = rng.uniform(*ROBOT.alpha_limits)
        tau = rng.uniform(0.0, 800.0, 2)
        s = ROBOT.cable_directions(gamma, alpha)  # world frame
        force = -(tau[:, None] * s).sum(axis=0)
        b_world = ROBOT.leg_axis(gamma, alpha) * ROBOT.leg.length
        # Moment about the rotated z axis of the holder.
        z_axis = np.array([0.0, -np.sin(alpha), np.cos(alpha)])
        moment = np.cross(b_world, force) @ z_axis
        assert ROBOT.generalized_torque(tau, gamma) == pytest.approx(moment, rel=1e-12, abs=1e-9)
        assert ROBOT.traction_force(tau, gamma) == pytest.approx(force @ ROBOT.leg_axis(gamma, alpha), rel=1e-12)


def test_jacobian_is_the_derivative_of_the_cable_lengths():
    gamma = np.linspace(*ROBOT.gamma_limits, 9)
    h = 1e-6
    fd = (ROBOT.cable_lengths(gamma + h) - ROBOT.cable_lengths(gamma - h)) / (2 * h)
    np.testing.assert_allclose(ROBOT.jacobian(gamma), fd, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize(("u", "f", "gamma_deg"), [(5.0, 200.0, 6.0), (-20.0, 350.0, -14.0), (0.0, 100.0, 0.0)])
def test_feasible_demand_is_met_exactly(u, f, gamma_deg):
    gamma = deg(gamma_deg)
    d = ROBOT.tensions(u, f, gamma)
    assert bool(d.feasible) and bool(d.torque_feasible)
    np.testing.assert_allclose(d.tensions, _direct(ROBOT, u, f, gamma), rtol=1e-10)
    assert ROBOT.generalized_torque(d.tensions, gamma) == pytest.approx(u, abs=1e-9)
    assert ROBOT.traction_force(d.tensions, gamma) == pytest.approx(f, rel=1e-12)
    assert float(d.torque) == pytest.approx(u, abs=1e-9)
    assert float(d.traction) == pytest.approx(f, rel=1e-12)
    assert str(d.binding) == ""
    assert float(d.margin) == pytest.approx(
        min(np.min(d.tensions - ROBOT.tension_min), np.min(ROBOT.tension_max - d.tensions))
    )
    assert float(d.margin) > 0.0


def test_traction_range_matches_a_linear_program():
    rng = np.random.default_rng(2)
    for _ in range(10):
        gamma = rng.uniform(*ROBOT.gamma_limits)
        u = rng.uniform(-100.0, 100.0)
        jac = ROBOT.jacobian(gamma)
        coef = ROBOT.traction_force(np.eye(2), gamma)
        bounds = [(ROBOT.tension_min, ROBOT.tension_max)] * 2
        lo = linprog(coef, A_eq=[-jac], b_eq=[u], bounds=bounds)
        hi = linprog(-coef, A_eq=[-jac], b_eq=[u], bounds=bounds)
        assert lo.success and hi.success
        d = ROBOT.tensions(u, 300.0, gamma)
        np.testing.assert_allclose(d.traction_range, [lo.fun, -hi.fun], rtol=1e-7)


def test_traction_too_high_is_capped_at_the_binding_maximum():
    gamma = deg(8.0)
    d = ROBOT.tensions(10.0, 5000.0, gamma)
    assert not bool(d.feasible) and bool(d.torque_feasible)
    assert float(d.torque) == pytest.approx(10.0, abs=1e-9)  # motion first
    assert float(d.traction) == pytest.approx(d.traction_range[1], rel=1e-12)
    cable = Binding(str(d.binding)).cable
    assert str(d.binding).endswith("max")
    assert d.tensions[cable] == pytest.approx(ROBOT.tension_max)
    assert float(d.margin) == pytest.approx(0.0, abs=1e-9)


def test_traction_too_low_is_raised_to_the_binding_minimum():
    d = ROBOT.tensions(-30.0, 0.0, deg(-5.0))
    assert not bool(d.feasible) and bool(d.torque_feasible)
    assert float(d.torque) == pytest.approx(-30.0, abs=1e-9)
    assert float(d.traction) == pytest.approx(d.traction_range[0], rel=1e-12)
    assert str(d.binding).endswith("min")
    cable = Binding(str(d.binding)).cable
    assert d.tensions[cable] == pytest.approx(ROBOT.tension_min)


@pytest.mark.parametrize("u", [2000.0, -2000.0])
def test_torque_out_of_reach_saturates_towards_its_sign(u):
    gamma = deg(3.0)
    d = ROBOT.tensions(u, 200.0, gamma)
    assert not bool(d.torque_feasible) and not bool(d.feasible)
    assert np.all(np.isnan(d.traction_range))
    # The largest torque of the demanded sign over the box of tensions is at a vertex.
    vertices = np.array(
        [[a, b] for a in (ROBOT.tension_min, ROBOT.tension_max) for b in (ROBOT.tension_min, ROBOT.tension_max)]
    )
    best = np.max(np.sign(u) * ROBOT.generalized_torque(vertices, gamma))
    assert np.sign(u) * float(d.torque) == pytest.approx(best)
    assert str(d.binding).endswith("max")
    cable = Binding(str(d.binding)).cable
    assert d.tensions[cable] == pytest.approx(ROBOT.tension_max)


def test_refuse_raises_with_the_binding_limit():
    with pytest.raises(InfeasibleError, match=r"cable [12] max"):
        ROBOT.tensions(0.0, 5000.0, 0.0, priority="refuse")
    d = ROBOT.tensions(0.0, 200.0, 0.0, priority="refuse")
    assert bool(d.feasible)
    with pytest.raises(ValidationError, match="priority"):
        ROBOT.tensions(0.0, 200.0, 0.0, priority="traction")


def test_negative_tensions_refused():
    with pytest.raises(ValidationError, match="tensions"):
        ROBOT.traction_force([-1.0, 5.0], 0.0)


def test_vectorised_over_a_trajectory_equals_single_calls():
    rng = np.random.default_rng(3)
    n = 40
    gamma = rng.uniform(*ROBOT.gamma_limits, n)
    u = rng.uniform(-400.0, 400.0, n)
    f = rng.uniform(-100.0, 1500.0, n)
    batch = ROBOT.tensions(u.reshape(4, 10), f.reshape(4, 10), gamma.reshape(4, 10), deg(30.0))
    assert batch.tensions.shape == (4, 10, 2)
    assert batch.traction_range.shape == (4, 10, 2)
    assert batch.feasible.shape == (4, 10)
    flat = batch.tensions.reshape(n, 2)
    for k in range(n):
        one = ROBOT.tensions(u[k], f[k], gamma[k])
        np.testing.assert_allclose(flat[k], one.tensions, rtol=1e-13)
        assert bool(batch.feasible.ravel()[k]) == bool(one.feasible)
        assert batch.binding.ravel()[k] == str(one.binding)
        assert batch.margin.ravel()[k] == pytest.approx(float(one.margin), abs=1e-9)
    # The mix really has feasible and infeasible demands.
    assert 0 < np.count_nonzero(batch.feasible) < n


@settings(max_examples=200, deadline=None)
@given(
    gamma=st.floats(-0.26, 0.26),
    u=st.floats(-600.0, 600.0),
    f=st.floats(-500.0, 2500.0),
)
def test_property_limits_and_exactness(gamma, u, f):
    """Never outside the limits; exact where the direct solution is inside them; flagged otherwise."""
    d = ROBOT.tensions(u, f, gamma)
    tol = 1e-9
    assert np.all(d.tensions >= ROBOT.tension_min - tol)
    assert np.all(d.tensions <= ROBOT.tension_max + tol)
    assert float(d.margin) >= -tol
    direct = _direct(ROBOT, u, f, gamma)
    inside = np.all(direct >= ROBOT.tension_min + 1e-6) and np.all(direct <= ROBOT.tension_max - 1e-6)
    outside = np.any(direct < ROBOT.tension_min - 1e-6) or np.any(direct > ROBOT.tension_max + 1e-6)
    if inside:
        assert bool(d.feasible)
        np.testing.assert_allclose(d.tensions, direct, rtol=1e-9, atol=1e-9)
    if outside:
        assert not bool(d.feasible)
        who = str(d.binding)
        cable = Binding(who).cable
        limit = ROBOT.tension_max if who.endswith("max") else ROBOT.tension_min
        assert d.tensions[cable] == pytest.approx(limit, abs=1e-7)
        if bool(d.torque_feasible):
            assert float(d.torque) == pytest.approx(u, abs=1e-7)
            lo, hi = d.traction_range
            assert float(d.traction) == pytest.approx(np.clip(f, lo, hi), rel=1e-9, abs=1e-7)


def test_narrow_interval_when_the_limits_are_tight():
    """A robot whose limits leave a small traction range: the closed form still lands inside."""
    robot = ROBOT.replace(tension_min=100.0, tension_max=120.0)
    d = robot.tensions(0.0, np.linspace(0.0, 300.0, 31), 0.0)
    assert np.all((d.tensions >= 100.0 - 1e-9) & (d.tensions <= 120.0 + 1e-9))
    lo, hi = d.traction_range[0]
    assert lo == pytest.approx(robot.traction_force([100.0, 100.0], 0.0))
    assert hi == pytest.approx(robot.traction_force([120.0, 120.0], 0.0))
    want = np.linspace(0.0, 300.0, 31)
    assert np.array_equal(d.feasible, (want >= lo - 1e-9) & (want <= hi + 1e-9))


@pytest.mark.parametrize("u", [0.0, 5.0, -5.0, -3000.0])
def test_out_of_reach_torque_goes_to_the_nearest_reachable_torque(u):
    """Cables on one side of the hip: the saturated torque is the nearest end of the torque interval.

    (Regression: a small out-of-reach demand of one sign used to give the largest torque of that sign.)
    """
    robot = ROBOT.replace(anchor_1=(0.3, 1.3, 0.0), anchor_2=(0.6, 1.3, 0.0))
    assert np.all(robot.jacobian(0.0) > 0.0)  # both cables on one side
    vertices = np.array(
        [[a, b] for a in (robot.tension_min, robot.tension_max) for b in (robot.tension_min, robot.tension_max)]
    )
    reach = robot.generalized_torque(vertices, 0.0)
    lo, hi = reach.min(), reach.max()
    assert not lo <= u <= hi
    d = robot.tensions(u, 100.0, 0.0)
    assert not bool(d.torque_feasible)
    assert float(d.torque) == pytest.approx(np.clip(u, lo, hi))
    who = str(d.binding)
    cable = Binding(who).cable
    assert d.tensions[cable] == pytest.approx(robot.tension_max if who.endswith("max") else robot.tension_min)


def test_binding_is_an_enum_held_in_a_string_array():
    """Feasible demands bind nothing (""), the README's example among them; a batch is no object array."""
    d = ROBOT.tensions(torque=5.0, traction=200.0, gamma=deg(6.0))  # the README's example
    assert bool(d.feasible) and str(d.binding) == "" and Binding(str(d.binding)) is Binding.NONE
    assert d.binding.shape == () and d.binding.dtype.kind == "U"
    u = np.array([0.0, 0.0, 0.0, 10.0])
    f = np.array([200.0, 5000.0, 0.0, 5000.0])
    batch = ROBOT.tensions(u, f, np.array([0.0, 0.0, 0.0, deg(8.0)]))
    assert batch.binding.dtype.kind == "U"  # fixed-width strings, not objects
    assert list(batch.feasible) == [True, False, False, False]
    np.testing.assert_array_equal(batch.binding == Binding.NONE, batch.feasible)
    for value in batch.binding:
        b = Binding(str(value))  # every value decodes to a member
        assert b.value == value
    # At gamma = 0 the robot is symmetric: too much traction binds a maximum, too little a minimum.
    assert Binding(str(batch.binding[1])).at_max and not Binding(str(batch.binding[2])).at_max
    hit = Binding(str(batch.binding[3]))
    assert hit.at_max and batch.tensions[3, hit.cable] == pytest.approx(ROBOT.tension_max)


def test_binding_members_name_their_cable_and_limit():
    assert [b.value for b in Binding] == ["", "cable 1 min", "cable 1 max", "cable 2 min", "cable 2 max"]
    assert Binding.NONE.cable is None and not Binding.NONE.at_max
    assert (Binding.CABLE_1_MIN.cable, Binding.CABLE_1_MIN.at_max) == (0, False)
    assert (Binding.CABLE_2_MAX.cable, Binding.CABLE_2_MAX.at_max) == (1, True)
    assert Binding.CABLE_2_MAX == "cable 2 max"  # a StrEnum: the old strings still compare equal


def test_distribution_function_is_the_robot_method_and_priority_parses():
    rng = np.random.default_rng(5)
    u, f, g = rng.uniform(-600, 600, 30), rng.uniform(-50, 1500, 30), rng.uniform(-0.25, 0.25, 30)
    a, b = ROBOT.tensions(u, f, g), tension_distribution(ROBOT, u, f, g, priority=TensionPriority.MOTION)
    assert not np.all(a.torque_feasible) and not np.all(a.feasible)  # some NaN ranges, some bindings
    for name in (
        "tensions",
        "torque",
        "traction",
        "feasible",
        "torque_feasible",
        "traction_range",
        "binding",
        "margin",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), strict=True)  # NaN == NaN here
    with pytest.raises(InfeasibleError, match="binding limit cable"):
        tension_distribution(ROBOT, 0.0, 5000.0, 0.0, priority=TensionPriority.REFUSE)
    with pytest.raises(ValidationError, match='"motion" or "refuse"'):
        tension_distribution(ROBOT, 0.0, 200.0, 0.0, priority=["motion"])

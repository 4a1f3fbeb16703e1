"""The scalar paths of the runtime's compute give the array paths' numbers to the bit.

A control period of the device's runtime runs the supervisor and the tension distribution on one
sample of plain floats; for speed they take scalar paths there (issue 13: the compute of a period
well under 1 ms): the supervisor's kinematics at the measured pose on Python floats
(:meth:`Robot.pose`), the distribution of one demand on Python floats
(``model.tensions._one_demand``) and a finite float accepted at once by
``core.validation.finite_array``. Each must give exactly what the robot's methods and the array
path give (every bit: ``-0.0`` and ``0.0`` differ here), on random poses and demands, on the edges
(0, signed zeros, the range of motion, infeasible demands) and on robots other than the paper's.
The supervisor's own outputs are pinned by ``tests/test_safety*.py``, ``tests/test_loop_fixtures.py``
(byte for byte) and ``tests/test_golden.py``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tractionlab.core import validation as v
from tractionlab.core.validation import InfeasibleError, ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.robot import Leg, Robot
from tractionlab.model.tensions import TensionPriority, tension_distribution

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    PAPER = Robot.paper()
    #: Anchors of unequal height and distance, a brace short of the ankle, cables allowed slack.
    OTHER = Robot(
        anchor_1=(-0.45, 1.1, 0.0), anchor_2=(0.8, 1.45, 0.0), leg=Leg.slender_rod(16.0, 0.95),
        brace=(0.0, 0.85, 0.0), tension_min=0.0, tension_max=800.0,
    )  # fmt: skip
ROBOTS = (PAPER, OTHER)
EDGES = (0.0, -0.0, 1e-300, -1e-12, 0.2617993877991494, -0.2617993877991494, 0.5, -1.2, 1.5)


def _bits(x: object) -> bytes:
    """The bytes of a float or an array of them (dtype and shape included)."""
    a = np.asarray(x)
    return str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()


def _gammas(seed: int, n: int = 2000) -> list[float]:
    rng = np.random.default_rng(seed)
    return [*EDGES, *(float(g) for g in rng.uniform(-0.6, 0.6, n))]


@pytest.mark.parametrize("robot", ROBOTS, ids=("paper", "other"))
def test_kinematics_at_a_pose_are_the_robots_to_the_bit(robot):
    rng = np.random.default_rng(3)
    for gamma in _gammas(1):
        pose = robot.pose(gamma)
        assert _bits(pose.lengths) == _bits(robot.cable_lengths(gamma))
        assert _bits(pose.jacobian) == _bits(robot.jacobian(gamma))
        assert _bits(pose.coefficients) == _bits(robot.traction_coefficients(gamma))
        tau = rng.uniform(robot.tension_min, robot.tension_max, 2)
        for t1, t2 in ((float(tau[0]), float(tau[1])), (robot.tension_min, robot.tension_min), (0.0, 0.0)):
            assert _bits(pose.traction(t1, t2)) == _bits(robot.traction_force(np.array([t1, t2]), gamma))
            assert _bits(pose.torque(t1, t2)) == _bits(robot.generalized_torque(np.array([t1, t2]), gamma))


@settings(max_examples=300, deadline=None)
@given(st.floats(-1.5, 1.5, allow_nan=False), st.sampled_from(ROBOTS))
def test_kinematics_property(gamma, robot):
    pose = robot.pose(gamma)
    assert _bits(pose.lengths) == _bits(robot.cable_lengths(gamma))
    assert _bits(pose.jacobian) == _bits(robot.jacobian(gamma))
    assert _bits(pose.coefficients) == _bits(robot.traction_coefficients(gamma))


ALPHAS = (0.0, -0.0, 1e-9, 0.3, 0.8726646259971648, 1.2)


@pytest.mark.parametrize("robot", ROBOTS, ids=("paper", "other"))
def test_the_leg_axis_and_axial_load_of_a_pose_are_the_robots_to_the_bit(robot):
    rng = np.random.default_rng(5)
    for gamma in _gammas(4, 500):
        pose = robot.pose(gamma)
        assert _bits(pose.axis) == _bits(robot.leg_axis(gamma)[:2])  # the holder frame's (alpha = 0)
        for alpha in (*ALPHAS, float(rng.uniform(0.0, 0.9))):
            assert _bits(pose.axis_z(alpha)) == _bits(robot.leg_axis(gamma, alpha)[2])
            for rate in (0.0, -0.0, float(rng.normal()), 3.0):
                one = leg_axial_load(robot, gamma, alpha, rate)  # floats: the scalar path
                ref = leg_axial_load(robot, np.asarray(gamma), np.asarray(alpha), np.asarray(rate))
                assert _bits(one) == _bits(ref) and type(one) is type(ref) is np.float64, (gamma, alpha, rate)


def test_the_axial_load_refuses_non_finite_floats_as_before():
    for args in ((math.nan, 0.3, 0.0), (0.1, math.inf, 0.0), (0.1, 0.3, -math.inf)):
        with pytest.raises(ValidationError):
            leg_axial_load(PAPER, *args)


def _fields(d) -> list[bytes]:
    return [_bits(getattr(d, name)) for name in d.__dataclass_fields__] + [
        repr(type(getattr(d, name))).encode() for name in d.__dataclass_fields__
    ]


def _array_path(robot, u, f, g, **kw):
    """The distribution of the same demand as 0-d arrays (the array path)."""
    return tension_distribution(robot, np.asarray(u), np.asarray(f), np.asarray(g), **kw)


@pytest.mark.parametrize("robot", ROBOTS, ids=("paper", "other"))
def test_one_demand_of_floats_is_the_array_path_to_the_bit(robot):
    rng = np.random.default_rng(7)
    scalar_path = 0
    for i, gamma in enumerate(_gammas(2, 3000)):
        u = float(rng.normal() * 10 ** rng.uniform(-3, 2.7)) if i % 5 else (0.0, -0.0)[i % 2]
        f = float(rng.uniform(-200.0, 2500.0)) if i % 7 else (0.0, -0.0, 1e-10)[i % 3]
        one, ref = tension_distribution(robot, u, f, gamma), _array_path(robot, u, f, gamma)
        assert _fields(one) == _fields(ref), (u, f, gamma)
        scalar_path += bool(ref.torque_feasible)
    assert scalar_path > 1000  # most demands are feasible in torque: the scalar path was taken


def test_the_scalar_path_is_taken_and_refuses_as_the_array_path():
    """Floats and NumPy floats take it (types kept: the torque a NumPy float, the binding a 0-d
    string array); ``refuse`` raises the same error; an infeasible torque falls back."""
    for args in ((3.0, 300.0, 0.1), (np.float64(3.0), np.float64(300.0), np.float64(0.1))):
        d = tension_distribution(PAPER, *args)
        assert type(d.torque) is np.float64 and type(d.feasible) is np.bool_ and d.binding.shape == ()
        assert _fields(d) == _fields(_array_path(PAPER, *args))
    for u, f in ((0.0, 5000.0), (400.0, 200.0)):  # traction, then torque out of reach
        with pytest.raises(InfeasibleError) as one:
            tension_distribution(PAPER, u, f, 0.1, priority=TensionPriority.REFUSE)
        with pytest.raises(InfeasibleError) as ref:
            _array_path(PAPER, u, f, 0.1, priority=TensionPriority.REFUSE)
        assert str(one.value) == str(ref.value)
        assert _fields(tension_distribution(PAPER, u, f, 0.1)) == _fields(_array_path(PAPER, u, f, 0.1))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan")])
def test_non_finite_floats_are_refused_as_before(bad):
    for args in ((bad, 100.0, 0.0), (1.0, bad, 0.0), (1.0, 100.0, bad)):
        with pytest.raises(ValidationError, match="finite numbers"):
            tension_distribution(PAPER, *args)
    with pytest.raises(ValidationError, match="gamma: expected finite numbers"):
        v.finite_array("gamma", bad)


@pytest.mark.parametrize("value", [0.25, -0.0, np.float64(1e300), np.array(2.0), np.array([1.0, 2.0]), 3, [1, 2]])
def test_finite_array_gives_the_same_array(value):
    out = v.finite_array("x", value)
    ref = np.asarray(value, dtype=float)
    assert isinstance(out, np.ndarray) and _bits(out) == _bits(ref)
    if isinstance(value, np.ndarray):
        assert out is value  # a float array passes through, as before

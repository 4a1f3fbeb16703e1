"""Properties of the scalar force path that the bit-for-bit comparisons leave open.

``tests/test_device_compute.py`` compares the scalar paths (:meth:`Robot.pose`, one demand's
tension distribution, the axial load of one sample) with the array paths bit for bit. These tests
check what such a comparison cannot: the fields the array path has no counterpart of, the physics
both paths share (finite differences, closed forms, the limits) and the branches no random demand
reaches. They were written against the survivors of a mutation run (``make mutation``, the
``[tool.mutmut]`` table of ``pyproject.toml``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.robot import Leg, Robot

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    PAPER = Robot.paper()
    #: Anchors of unequal height and distance, a brace short of the ankle, cables allowed slack.
    OTHER = Robot(
        anchor_1=(-0.45, 1.1, 0.0), anchor_2=(0.8, 1.45, 0.0), leg=Leg.slender_rod(16.0, 0.95),
        brace=(0.0, 0.85, 0.0), tension_min=0.0, tension_max=800.0,
    )  # fmt: skip
ROBOTS = (PAPER, OTHER)
IDS = ("paper", "other")


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_a_pose_records_its_side_bending(robot):
    for gamma in (0.0, -0.0, 0.1, -0.25, 1e-300, np.float64(0.2)):
        pose = robot.pose(gamma)
        assert type(pose.gamma) is float and math.copysign(1.0, pose.gamma) == math.copysign(1.0, gamma)
        assert pose.gamma == gamma


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_the_pose_jacobian_is_the_derivative_of_its_cable_lengths(robot):
    h = 1e-6
    for gamma in np.linspace(-0.5, 0.5, 41):
        jac = robot.pose(float(gamma)).jacobian
        up, down = robot.pose(float(gamma) + h).lengths, robot.pose(float(gamma) - h).lengths
        for i in (0, 1):
            assert jac[i] == pytest.approx((up[i] - down[i]) / (2 * h), rel=1e-7, abs=1e-9)


# ---------------------------------------------------------------- the leg's axial load


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_the_axial_load_is_its_closed_form_and_static_by_default(robot):
    """``m g sin(alpha) cos(gamma) - m d gamma_dot^2`` (brace on the leg's y axis); no rate given
    is a leg at rest."""
    m, d, g0 = robot.leg.mass, robot.leg.com_distance, robot.gravity
    for gamma in (0.0, 0.2, -0.26, 0.5):
        for alpha in (0.0, 0.3, 0.87):
            static = m * g0 * math.sin(alpha) * math.cos(gamma)
            assert float(leg_axial_load(robot, gamma, alpha)) == pytest.approx(static, rel=1e-12, abs=1e-12)
            for rate in (-2.0, 0.7):
                want = static - m * d * rate * rate
                assert float(leg_axial_load(robot, gamma, alpha, rate)) == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_the_axial_load_of_mixed_floats_and_arrays_is_each_samples():
    """An array among floats is a batch: its shape, each element the load of that sample alone."""
    gammas, alphas, rates = np.array([-0.2, 0.0, 0.25]), np.array([0.1, 0.5, 0.8]), np.array([-1.0, 0.0, 2.0])
    for args in (
        (gammas, 0.3, 0.5), (0.1, alphas, 0.5), (0.1, 0.3, rates), (gammas, alphas, 0.5), (0.1, alphas, rates),
    ):  # fmt: skip
        out = leg_axial_load(PAPER, *args)
        assert out.shape == (3,)
        for k in range(3):
            one = [float(a[k]) if isinstance(a, np.ndarray) else a for a in args]
            assert out[k] == leg_axial_load(PAPER, *one)


@pytest.mark.parametrize("field", ["gamma", "alpha", "gamma_dot"])
def test_a_non_finite_axial_load_input_is_refused_by_name(field):
    for bad in (math.nan, np.array([0.1, math.inf])):
        args = {"gamma": 0.1, "alpha": 0.3, "gamma_dot": 0.0, field: bad}
        with pytest.raises(ValidationError) as err:
            leg_axial_load(PAPER, **args)
        assert err.value.field == field

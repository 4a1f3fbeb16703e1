"""Properties of the scalar force path that the bit-for-bit comparisons leave open.

``tests/test_device_compute.py`` compares the scalar paths (:meth:`Robot.pose`, one demand's
tension distribution, the axial load of one sample) with the array paths bit for bit. These tests
check what such a comparison cannot: the fields the array path has no counterpart of, the physics
both paths share (finite differences, closed forms, the limits) and the branches no random demand
reaches. They were written against the survivors of a mutation run (``make mutation``, the
``[tool.mutmut]`` table of ``pyproject.toml``).
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest

from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.robot import Leg, Robot
from tractionlab.model.tensions import Binding, TensionDistribution, _one_demand, tension_distribution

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


# ---------------------------------------------------------------- one demand's tension distribution


def _bits(x: object) -> bytes:
    """The bytes of a float or an array of them (dtype and shape included)."""
    a = np.asarray(x)
    return str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()


def _fields(d: TensionDistribution) -> list[bytes]:
    """Every field's bits and type: two distributions with the same list are the same to the bit."""
    return [_bits(getattr(d, name)) + repr(type(getattr(d, name))).encode() for name in d.__dataclass_fields__]


def _both_paths(robot: Robot, u: float, f: float, g: float) -> TensionDistribution:
    """The distribution of one demand of floats (the scalar path), checked against the array path's
    bits and against the limits; an InfeasibleError-free ``motion`` result."""
    with np.errstate(all="ignore"):  # a singular Jacobian divides by zero on the array path
        one = tension_distribution(robot, u, f, g)
        ref = tension_distribution(robot, np.asarray(u), np.asarray(f), np.asarray(g))
    assert _fields(one) == _fields(ref), (u, f, g)
    assert np.all(one.tensions >= robot.tension_min) and np.all(one.tensions <= robot.tension_max)
    return one


def _demands(seed: int, n: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    return [
        (
            float(rng.normal() * 10 ** rng.uniform(-2, 2.5)),
            float(rng.uniform(-100.0, 2500.0)),
            float(rng.uniform(-0.5, 0.5)),
        )
        for _ in range(n)
    ]


def test_a_robot_with_its_anchors_swapped_gives_the_tensions_swapped():
    """Naming the cables the other way round changes nothing physical: the same tensions in the
    other order, the same torque and traction (and the null space's orientation is flipped, a
    branch the paper's robot never takes)."""
    for robot in ROBOTS:
        swapped = robot.replace(anchor_1=robot.anchor_2, anchor_2=robot.anchor_1)
        for u, f, g in _demands(11, 400):
            d, s = _both_paths(robot, u, f, g), _both_paths(swapped, u, f, g)
            assert s.tensions[::-1] == pytest.approx(d.tensions, rel=1e-9, abs=1e-9)
            assert float(s.torque) == pytest.approx(float(d.torque), rel=1e-9, abs=1e-9)
            assert float(s.traction) == pytest.approx(float(d.traction), rel=1e-9, abs=1e-9)
            assert bool(s.feasible) == bool(d.feasible) and bool(s.torque_feasible) == bool(d.torque_feasible)
            if d.feasible:
                assert float(d.torque) == pytest.approx(u, rel=1e-9, abs=1e-9)
                assert float(d.traction) == pytest.approx(f, rel=1e-9, abs=1e-9)


def test_cables_on_one_line_through_the_brace_cannot_pull_along_the_leg():
    """Anchors level with the brace, one each side: at gamma = 0 the cables are perpendicular to
    the leg (traction 0 whatever the tensions, the flat case); the torque is still exact."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        level = Robot(anchor_1=(-0.6, 0.9, 0.0), anchor_2=(0.6, 0.9, 0.0), leg=Leg.slender_rod(14.0, 0.9))
    assert level.pose(0.0).coefficients == (-0.0, -0.0)
    for u in (0.0, -0.0, 3.0, -40.0, 1e-7):
        for f in (0.0, -0.0, 1e-10, 1e-9, -1e-9, 5e-9, 100.0, -100.0):  # met within 1e-9 N, inclusive
            d = _both_paths(level, u, f, 0.0)
            assert float(d.traction) == 0.0 and float(d.torque) == pytest.approx(u, abs=1e-9)
            assert bool(d.feasible) == (abs(f) <= 1e-9)
            assert list(d.traction_range) == [0.0, 0.0]


def test_cables_on_one_slanted_line_make_the_traction_of_their_torque():
    """Anchors on one line through the brace, slanted to the leg: at gamma = 0 the internal force
    does not change the traction (flat), so only the traction the torque itself makes is met."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        slanted = Robot(anchor_1=(-0.6, 0.6, 0.0), anchor_2=(0.6, 1.2, 0.0), leg=Leg.slender_rod(14.0, 0.9))
    for u in (20.0, -35.0, 80.0):
        made = float(tension_distribution(slanted, u, 0.0, 0.0).traction)
        assert abs(made) > 1.0  # the torque's own traction
        for f in (made, made + 5e-10, -made, made + 1.0, 0.0):
            d = _both_paths(slanted, u, f, 0.0)
            assert bool(d.feasible) == (abs(f - made) <= 1e-9), (u, f)
            assert float(d.torque) == pytest.approx(u, rel=1e-12)
            assert float(d.traction) == pytest.approx(made, rel=1e-9)


def test_a_singular_jacobian_gives_the_array_paths_answer():
    """Both anchors on the leg's axis: at gamma = 0 neither cable has a moment arm (J = 0); one
    demand of floats gives what the array path gives, inside the limits."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        radial = Robot(anchor_1=(0.0, 1.3, 0.0), anchor_2=(0.0, 1.6, 0.0), leg=Leg.slender_rod(14.0, 0.9))
    assert radial.pose(0.0).jacobian == (-0.0, -0.0)
    for u, f in ((0.0, 100.0), (1.0, 100.0), (-2.0, 0.0)):
        _both_paths(radial, u, f, 0.0)


def test_one_demand_answers_every_demand_but_a_singular_or_torque_infeasible_one():
    """``_one_demand``'s contract (the fast path of a control period, issue 13): it leaves to the
    array path only a singular Jacobian and a torque out of reach, and answers everything else."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        radial = Robot(anchor_1=(0.0, 1.3, 0.0), anchor_2=(0.0, 1.6, 0.0), leg=Leg.slender_rod(14.0, 0.9))
    assert _one_demand(radial, 0.0, 100.0, 0.0) is None
    answered = 0
    for robot in ROBOTS:
        for u, f, g in _demands(13, 600):
            one = _one_demand(robot, u, f, g)
            ref = tension_distribution(robot, np.asarray(u), np.asarray(f), np.asarray(g))
            assert (one is not None) == bool(ref.torque_feasible), (u, f, g)
            answered += one is not None
    assert answered > 600  # most of the demands are feasible in torque


def _robot(anchor_1: tuple[float, float, float], anchor_2: tuple[float, float, float]) -> Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper's light leg
        return Robot(anchor_1=anchor_1, anchor_2=anchor_2, leg=Leg.slender_rod(14.0, 0.9))


def _corner_torques(robot: Robot, gamma: float) -> list[tuple[float, tuple[float, float]]]:
    """The torque of each corner of the box of tensions, with the corner."""
    pose = robot.pose(gamma)
    lim = (robot.tension_min, robot.tension_max)
    return sorted((pose.torque(a, b), (a, b)) for a in lim for b in lim)


def test_one_cable_on_the_legs_axis_sets_its_tension_by_the_torque_alone():
    """Anchor 2 on the leg's axis: at gamma = 0 cable 2 has no moment arm, so cable 1 alone makes
    the torque (``tau_1 = -u / J_1``) and only cable 2 is free; a torque cable 1 cannot make is
    out of reach."""
    half = _robot((-0.6, 1.3, 0.0), (0.0, 1.6, 0.0))
    j1 = half.pose(0.0).jacobian[0]
    assert half.pose(0.0).jacobian[1] == 0.0 and j1 < 0.0
    for u in (8.0, 10.0, 50.0, 300.0, 748.0, -10.0, 0.0, 1000.0):
        reachable = half.tension_min <= -u / j1 <= half.tension_max
        for f in (-50.0, 0.0, 300.0, 900.0, 5000.0):
            d = _both_paths(half, u, f, 0.0)
            assert bool(d.torque_feasible) == reachable and (_one_demand(half, u, f, 0.0) is not None) == reachable
            if reachable:
                assert float(d.tensions[0]) == pytest.approx(-u / j1, rel=1e-12)
                assert float(d.torque) == pytest.approx(u, rel=1e-12)
                lo, hi = d.traction_range
                assert float(d.traction) == pytest.approx(min(max(f, lo), hi), rel=1e-12)


def test_an_unmet_traction_is_capped_at_the_nearest_end_and_names_the_limit():
    """Cables on opposite sides and on one side of the leg (where the internal force raises one
    tension and lowers the other): a traction beyond the range is capped at its nearer end, the
    torque kept, and the binding limit is a limit a tension sits on."""
    for robot in (PAPER, OTHER, _robot((-0.6, 1.3, 0.0), (-0.3, 1.6, 0.0)), _robot((0.3, 1.6, 0.0), (0.6, 1.3, 0.0))):
        for gamma in (-0.2, 0.0, 0.15):
            corners = _corner_torques(robot, gamma)
            for w, where in itertools.product((0.05, 0.5, 0.95), (-1e4, 1e5, -1e-3, 1e-3)):
                u = w * corners[0][0] + (1.0 - w) * corners[-1][0]  # inside the reachable torques
                lo, hi = tension_distribution(robot, u, 0.0, gamma).traction_range
                f = where if abs(where) > 1.0 else float(lo + where if where < 0 else hi + where)  # just outside
                d = _both_paths(robot, u, f, gamma)
                assert bool(d.torque_feasible) and not bool(d.feasible)
                assert float(d.torque) == pytest.approx(u, rel=1e-9, abs=1e-9)
                end = d.traction_range[0] if where < 0 else d.traction_range[1]
                assert float(d.traction) == pytest.approx(float(end), rel=1e-9, abs=1e-9)
                b = Binding(str(d.binding))
                limit = robot.tension_max if b.at_max else robot.tension_min
                assert b is not Binding.NONE and float(d.tensions[b.cable]) == pytest.approx(limit, abs=1e-9)


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_the_extreme_torques_are_reached_at_the_corners(robot):
    """The largest and the smallest torque the limits allow are made by one corner of the box of
    tensions each (cables on opposite sides): asked for, they are feasible, and that corner."""
    for gamma in np.linspace(-0.25, 0.25, 11):
        corners = _corner_torques(robot, float(gamma))
        for u, corner in (corners[0], corners[-1]):
            d = _both_paths(robot, u, 0.0, float(gamma))
            assert bool(d.torque_feasible) and _one_demand(robot, u, 0.0, float(gamma)) is not None
            assert d.tensions == pytest.approx(corner, rel=1e-9, abs=1e-9)
            assert float(d.torque) == pytest.approx(u, rel=1e-12)


def test_the_largest_torque_of_cables_on_one_side_is_reached():
    """A demand of exactly the largest torque (a corner of the box) gets it: judged out of reach only by
    rounding, it went to the nearest torque's wrong end (the smallest) before the fix."""
    side = _robot((-0.6, 1.3, 0.0), (-0.3, 1.6, 0.0))
    for gamma in np.linspace(-0.25, 0.25, 51):
        u, corner = _corner_torques(side, float(gamma))[-1]
        d = tension_distribution(side, u, 500.0, float(gamma))
        assert d.tensions == pytest.approx(corner, rel=1e-9) and float(d.torque) == pytest.approx(u, rel=1e-9)


def test_a_demand_of_floats_and_arrays_is_each_demands():
    """An array among floats is a batch: its shape, each element the distribution of that demand
    alone (the tensions of a batch are those of its demands one by one)."""
    torques, tractions, gammas = (
        np.array([-5.0, 3e3, 40.0]),  # a torque out of reach among reachable ones
        np.array([100.0, 400.0, 5e3]),
        np.array([-0.2, 0.0, 0.2]),
    )
    for args in ((torques, 300.0, 0.1), (3.0, tractions, 0.1), (3.0, 300.0, gammas), (3.0, 300.0, 0.1, np.zeros(3))):
        d = tension_distribution(PAPER, *args)
        assert d.tensions.shape == (3, 2)
        for k in range(3):
            one = tension_distribution(PAPER, *(float(a[k]) if isinstance(a, np.ndarray) else a for a in args))
            assert d.tensions[k] == pytest.approx(one.tensions, rel=1e-12)
            assert d.torque[k] == pytest.approx(float(one.torque), rel=1e-12)
            assert d.traction[k] == pytest.approx(float(one.traction), rel=1e-12)
            assert bool(d.feasible[k]) == bool(one.feasible) and str(d.binding[k]) == str(one.binding)


def test_refuse_returns_a_batch_it_can_meet():
    d = tension_distribution(PAPER, np.array([3.0, -5.0]), np.array([300.0, 200.0]), 0.1, priority="refuse")
    assert bool(np.all(d.feasible)) and d.tensions.shape == (2, 2)


@pytest.mark.parametrize("field", ["torque", "traction", "gamma", "alpha"])
def test_a_non_finite_demand_is_refused_by_name(field):
    for bad in (math.nan, np.array([0.1, math.inf])):
        args = {"torque": 3.0, "traction": 300.0, "gamma": 0.1, "alpha": 0.0, field: bad}
        with pytest.raises(ValidationError) as err:
            tension_distribution(PAPER, **args)
        assert err.value.field == field

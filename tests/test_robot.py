"""The robot model: kinematics, Jacobian, dynamics terms, validation and files."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

import tractionlab as tl
from tractionlab import KinematicsError, Leg, Robot, ValidationError
from tractionlab.model.device import DEVICE_EXTENSION, DEVICE_SIDE_BENDING, DEVICE_TENSION_MAX, DEVICE_TENSION_MIN
from tractionlab.model.kinematics import ForwardKinematics, forward_kinematics, side_bending


@pytest.fixture(scope="module")
def robot() -> Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return Robot.paper()


LIMIT = math.radians(15.0)


# ---------------------------------------------------------------- the paper's robot
def test_paper_robot_values(robot):
    assert robot.inertia == pytest.approx(14.0 * 0.9**2 / 3.0)
    assert robot.inertia == pytest.approx(3.78)
    assert robot.leg.com_distance == pytest.approx(0.45)
    np.testing.assert_array_equal(robot.A1, [-0.6, 1.3, 0.0])
    np.testing.assert_array_equal(robot.A2, [0.6, 1.3, 0.0])
    np.testing.assert_array_equal(robot.B0, [0.0, 0.9, 0.0])
    assert robot.gamma_limits == pytest.approx((-LIMIT, LIMIT))
    assert robot.alpha_limits == pytest.approx((0.0, math.radians(50.0)))
    # The defaults are the device's bounds, from model.device (one place).
    assert robot.gamma_limits == (-DEVICE_SIDE_BENDING, DEVICE_SIDE_BENDING)
    assert robot.alpha_limits == (0.0, DEVICE_EXTENSION)
    assert (robot.tension_min, robot.tension_max) == (DEVICE_TENSION_MIN, DEVICE_TENSION_MAX)


def test_paper_leg_warns_as_too_light():
    with pytest.warns(tl.AnthropometryWarning, match="leg.mass = 14 kg"):
        Robot.paper()


def test_anchor_arrays_are_read_only(robot):
    with pytest.raises(ValueError, match="read-only"):
        robot.anchors[0, 0] = 1.0


# ---------------------------------------------------------------- inverse kinematics
def test_cable_lengths_hand_computed(robot):
    # gamma = 0: brace (0, 0.9); cables to (-+0.6, 1.3): sqrt(0.6^2 + 0.4^2).
    np.testing.assert_allclose(robot.cable_lengths(0.0), [math.sqrt(0.52)] * 2, rtol=1e-15)
    # gamma = 90 deg: brace (-0.9, 0): |(-0.3, -1.3)| and |(-1.5, -1.3)|.
    np.testing.assert_allclose(robot.cable_lengths(math.pi / 2), [math.sqrt(1.78), math.sqrt(3.94)], rtol=1e-14)
    # gamma = 30 deg: brace (-0.45, 0.9 cos 30).
    b = np.array([-0.9 * 0.5, 0.9 * math.sqrt(3) / 2])
    expected = [math.hypot(*(b - [-0.6, 1.3])), math.hypot(*(b - [0.6, 1.3]))]
    np.testing.assert_allclose(robot.cable_lengths(math.radians(30.0)), expected, rtol=1e-14)


def test_lengths_do_not_depend_on_alpha(robot):
    g = np.linspace(-LIMIT, LIMIT, 9)
    np.testing.assert_array_equal(robot.cable_lengths(g, 0.0), robot.cable_lengths(g, math.radians(40.0)))


def test_cable_directions_hand_computed(robot):
    s = robot.cable_directions(0.0, 0.0)
    np.testing.assert_allclose(s[0], np.array([0.6, -0.4, 0.0]) / math.sqrt(0.52), rtol=1e-14)
    np.testing.assert_allclose(s[1], np.array([-0.6, -0.4, 0.0]) / math.sqrt(0.52), rtol=1e-14)
    # alpha = 90 deg turns holder y into world z.
    s90 = robot.cable_directions(0.0, math.pi / 2)
    np.testing.assert_allclose(s90[0], np.array([0.6, 0.0, -0.4]) / math.sqrt(0.52), atol=1e-15)


def test_cable_directions_match_eq4_with_rotation_matrices(robot):
    """Eq. (4) written out with the paper's rotation matrices, independently of the code."""

    def rot_x(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def rot_z(g):
        return np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])

    for gamma, alpha in [(0.1, 0.3), (-0.2, 0.8), (0.26, 0.0)]:
        r_b = rot_x(alpha) @ rot_z(gamma)
        r_a = rot_x(alpha)
        for i, a0 in enumerate([robot.A1, robot.A2]):
            d = r_b @ robot.B0 - r_a @ a0
            np.testing.assert_allclose(robot.cable_lengths(gamma, alpha)[i], np.linalg.norm(d), rtol=1e-14)
            np.testing.assert_allclose(robot.cable_directions(gamma, alpha)[i], d / np.linalg.norm(d), atol=1e-15)


def test_shapes_and_batched_equals_single(robot):
    rng = np.random.default_rng(1)
    g = rng.uniform(-LIMIT, LIMIT, size=(4, 5))
    a = rng.uniform(0.0, 0.8, size=(4, 5))
    assert robot.cable_lengths(g).shape == (4, 5, 2)
    assert robot.cable_directions(g, a).shape == (4, 5, 2, 3)
    assert robot.jacobian(g).shape == (4, 5, 2)
    assert robot.gravity_torque(g, a).shape == (4, 5)
    lengths = robot.cable_lengths(g)
    for idx in np.ndindex(4, 5):
        np.testing.assert_array_equal(robot.cable_lengths(g[idx]), lengths[idx])
        np.testing.assert_array_equal(robot.cable_directions(g[idx], a[idx]), robot.cable_directions(g, a)[idx])
        np.testing.assert_array_equal(robot.jacobian(g[idx]), robot.jacobian(g)[idx])
        assert robot.side_bending(lengths[idx]) == pytest.approx(robot.side_bending(lengths)[idx], abs=1e-13)


# ---------------------------------------------------------------- forward kinematics
@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-LIMIT, max_value=LIMIT, allow_nan=False))
def test_forward_inverts_inverse(gamma):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        robot = Robot.paper()
    lengths = robot.cable_lengths(gamma)
    assert float(robot.side_bending(lengths)) == pytest.approx(gamma, abs=1e-12)
    for cable in (0, 1):
        assert float(robot.side_bending(lengths[cable], cable=cable)) == pytest.approx(gamma, abs=1e-9)
    fk = robot.forward_kinematics(lengths)
    assert float(fk.max_residual) < 1e-12


def test_forward_kinematics_whole_range_vectorised(robot):
    g = np.linspace(-LIMIT, LIMIT, 2001)
    np.testing.assert_allclose(robot.side_bending(robot.cable_lengths(g)), g, atol=1e-12)


def test_kinematics_functions_are_the_robot_methods(robot):
    rng = np.random.default_rng(4)
    lengths = robot.cable_lengths(rng.uniform(-LIMIT, LIMIT, 50)) + rng.normal(0.0, 1e-3, (50, 2))
    fk, method = forward_kinematics(robot, lengths), robot.forward_kinematics(lengths)
    for name in ("gamma", "gamma_per_cable", "residual", "max_residual"):
        np.testing.assert_array_equal(getattr(fk, name), getattr(method, name))
    assert tl.ForwardKinematics is ForwardKinematics
    np.testing.assert_array_equal(side_bending(robot, lengths[:, 1], 1), robot.side_bending(lengths[:, 1], cable=1))


def test_traction_coefficients_are_the_traction_per_newton(robot):
    g = np.linspace(-LIMIT, LIMIT, 7)
    coef = robot.traction_coefficients(g)
    assert coef.shape == (7, 2)
    for i in (0, 1):
        tau = np.zeros((7, 2))
        tau[:, i] = 250.0
        np.testing.assert_allclose(robot.traction_force(tau, g), 250.0 * coef[:, i], rtol=1e-14)


def test_residual_reveals_a_stretched_cable(robot):
    lengths = robot.cable_lengths(0.1)
    lengths[0] += 0.004  # 4 mm stretch or slack on cable 1
    fk = robot.forward_kinematics(lengths)
    # One degree of freedom, two lengths: the residuals can not both vanish.
    assert float(fk.max_residual) > 1e-3
    # Gauss-Newton's fixed point: the residual is orthogonal to J (least squares).
    assert float(np.dot(fk.residual, robot.jacobian(fk.gamma))) == pytest.approx(0.0, abs=1e-12)


def test_impossible_lengths_raise(robot):
    with pytest.raises(KinematicsError, match="no pose"):
        robot.side_bending([0.1, 0.1])
    with pytest.raises(KinematicsError, match="no pose"):
        robot.side_bending(5.0, cable=0)
    # A length that only a pose outside the range of motion gives (gamma = 30 deg).
    with pytest.raises(KinematicsError):
        robot.side_bending(robot.cable_lengths(math.radians(30.0))[0], cable=0)


def test_single_cable_ambiguous_roots_raise(robot):
    centred = robot.replace(anchor_1=(0.0, 1.3, 0.0))
    with pytest.raises(KinematicsError, match="both roots"):
        centred.side_bending(centred.cable_lengths(0.1)[0], cable=0)


def test_side_bending_cable_must_be_0_or_1(robot):
    with pytest.raises(ValidationError, match="cable"):
        robot.side_bending(0.7, cable=2)


# ---------------------------------------------------------------- Jacobian
def test_jacobian_matches_finite_differences(robot):
    g = np.linspace(-LIMIT, LIMIT, 41)
    h = 1e-6
    fd = (robot.cable_lengths(g + h) - robot.cable_lengths(g - h)) / (2 * h)
    np.testing.assert_allclose(robot.jacobian(g), fd, rtol=1e-8, atol=1e-10)


def test_jacobian_is_eq10_cross_product(robot):
    g = 0.17
    b = robot.brace_position(g)
    s = robot.cable_directions(g)
    for i in (0, 1):
        assert robot.jacobian(g)[i] == pytest.approx(np.cross(b, s[i])[2], rel=1e-14)


def test_singularity_report_paper(robot):
    rep = robot.singularity_report()
    assert not rep.singular
    assert np.all(rep.rank == 1)
    assert np.all(rep.opposite_sides)
    grid = np.abs(robot.jacobian(rep.gamma))
    assert rep.min_moment_arm == pytest.approx(grid.min())
    # The far cable loses moment arm at the end of the range: cable 2 at -15 deg (and 1 at +15).
    assert abs(rep.gamma_at_min) == pytest.approx(LIMIT)
    np.testing.assert_allclose(rep.singular_values, np.linalg.norm(robot.jacobian(rep.gamma), axis=-1))


def test_singularity_report_finds_a_cable_through_the_hip(robot):
    # Anchor on the leg's line at gamma = 10 deg, beyond the brace: that cable's line passes
    # through the hip there, its moment arm is zero.
    g10 = math.radians(10.0)
    anchor = (-1.4 * math.sin(g10), 1.4 * math.cos(g10), 0.0)
    r = robot.replace(anchor_1=anchor)
    rep = r.singularity_report(n=3001)
    assert rep.min_moment_arm < 1e-3
    assert rep.cable_at_min == 0
    assert rep.gamma_at_min == pytest.approx(g10, abs=math.radians(0.02))


# ---------------------------------------------------------------- dynamics terms
def test_gravity_torque_is_derivative_of_potential(robot):
    g = np.linspace(-LIMIT, LIMIT, 31)
    for alpha in (0.0, 0.3, math.radians(50.0)):
        h = 1e-6
        fd = (robot.potential_energy(g + h, alpha) - robot.potential_energy(g - h, alpha)) / (2 * h)
        np.testing.assert_allclose(robot.gravity_torque(g, alpha), fd, rtol=1e-7, atol=1e-9)


def test_gravity_torque_eq14(robot):
    # -m g (L_L / 2) sin(alpha) sin(gamma) with the paper's numbers.
    assert float(robot.gravity_torque(LIMIT, math.radians(30))) == pytest.approx(
        -14 * 9.81 * 0.45 * 0.5 * math.sin(LIMIT), rel=1e-14
    )
    np.testing.assert_array_equal(robot.gravity_torque(np.array([0.1, -0.2]), 0.0), [0.0, 0.0])


def test_generalized_torque_is_moment_of_cable_forces(robot):
    rng = np.random.default_rng(3)
    for _ in range(10):
        g = rng.uniform(-LIMIT, LIMIT)
        tau = rng.uniform(0, 300, size=2)
        b = robot.brace_position(g)
        s = robot.cable_directions(g)
        moment = sum(np.cross(b, -tau[i] * s[i])[2] for i in (0, 1))
        assert float(robot.generalized_torque(tau, g)) == pytest.approx(moment, rel=1e-12, abs=1e-12)
        # Virtual power: u gamma_dot = -sum tau_i dL_i/dt.
        h = 1e-6
        dl = (robot.cable_lengths(g + h) - robot.cable_lengths(g - h)) / (2 * h)
        assert float(robot.generalized_torque(tau, g)) == pytest.approx(-np.dot(tau, dl), rel=1e-6)


def test_traction_force_is_projection_on_leg_axis(robot):
    g, tau = 0.2, np.array([120.0, 80.0])
    e = robot.brace_position(g) / 0.9
    s = robot.cable_directions(g)
    expected = -(tau[0] * s[0] + tau[1] * s[1]) @ e
    assert float(robot.traction_force(tau, g)) == pytest.approx(expected, rel=1e-14)
    assert float(robot.traction_force(tau, g)) > 0.0  # anchors beyond the feet pull the leg away


def test_negative_tension_refused(robot):
    with pytest.raises(ValidationError, match="cables only pull"):
        robot.generalized_torque([-1.0, 10.0], 0.0)
    with pytest.raises(ValidationError, match="tensions"):
        robot.traction_force([np.nan, 10.0], 0.0)


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: Leg(mass=-1.0, length=0.9, inertia=1.0, com_distance=0.45), "leg.mass"),
        (lambda: Leg(mass=0.0, length=0.9, inertia=1.0, com_distance=0.45), "leg.mass"),
        (lambda: Leg(mass=30.0, length=0.0, inertia=1.0, com_distance=0.45), "leg.length"),
        (lambda: Leg(mass=float("nan"), length=0.9, inertia=1.0, com_distance=0.45), "leg.mass"),
        (lambda: Leg(mass=30.0, length=0.9, inertia=5.0, com_distance=1.2), "leg.com_distance"),
        (lambda: Leg(mass=30.0, length=0.9, inertia=0.1, com_distance=0.45), "leg.inertia"),
        (lambda: Leg.slender_rod(30.0, float("inf")), "leg.length"),
        (lambda: Robot.paper(anchor_1=(0.0, 0.0, 0.0)), "robot.anchor_1"),
        (lambda: Robot.paper(anchor_2=(0.0, 0.9, 0.0)), "robot.anchor_2"),  # on the brace
        (lambda: Robot.paper(anchor_2=(0.9 * math.sin(0.1), 0.9 * math.cos(0.1), 0.0)), "robot.anchor_2"),
        (lambda: Robot.paper(anchor_1=(-0.6, 1.3, 0.2)), "robot.anchor_1"),
        (lambda: Robot.paper(anchor_1=(0.6, 1.3, 0.0)), "robot.anchor_2"),  # both anchors in one place
        (lambda: Robot.paper(anchor_1=(-0.6, 1.3)), "robot.anchor_1"),
        (lambda: Robot.paper(anchor_1=(-0.6, float("nan"), 0.0)), "robot.anchor_1[1]"),
        (lambda: Robot.paper(gamma_limits=(0.2, -0.2)), "robot.gamma_limits"),
        (lambda: Robot.paper(alpha_limits=(0.5, 0.1)), "robot.alpha_limits"),
        (lambda: Robot.paper(alpha_limits=(-0.1, 0.5)), "robot.alpha_limits"),
        (lambda: Robot.paper(tension_min=-1.0), "robot.tension_min"),
        (lambda: Robot.paper(tension_min=500.0, tension_max=100.0), "robot.tension_max"),
        (lambda: Robot.paper(gravity=0.0), "robot.gravity"),
        (lambda: Robot.paper(brace=(0.0, 0.0, 0.0)), "robot.brace"),
        (lambda: Robot.paper(leg="heavy"), "robot.leg"),
    ],
)
def test_bad_values_name_the_field(make, field):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        with pytest.raises(ValidationError) as info:
            make()
    assert info.value.field == field
    assert "expected" in str(info.value) and field in str(info.value)


def test_nan_angles_refused(robot):
    with pytest.raises(ValidationError, match="gamma"):
        robot.cable_lengths(float("nan"))
    with pytest.raises(ValidationError, match="alpha"):
        robot.gravity_torque(0.1, float("inf"))


# ---------------------------------------------------------------- files
def test_toml_round_trip(tmp_path, robot):
    path = robot.save(tmp_path / "robot.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        loaded = Robot.load(path)
    assert loaded == robot
    patient_robot = tl.Patient(80.0, 1.80, "female").robot()
    assert Robot.load(patient_robot.save(tmp_path / "p.toml")) == patient_robot


def test_save_is_atomic(tmp_path, robot, monkeypatch):
    path = robot.save(tmp_path / "robot.toml")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(tomli_w, "dump", boom)
    with pytest.raises(OSError, match="disk full"):
        robot.replace(tension_max=900.0).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["robot.toml"]


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[robot]\nanchor_1 = [-0.6, 1.3, 0.0]\nanchor_2 = [0.6, 1.3, 0.0]\n[robot.leg]\nmass = -3\nlength = 0.9\n",
         "robot.leg.mass"),
        ("[robot]\nanchor_1 = [-0.6, 1.3, 0.0]\nanchor_2 = [0.6, 1.3, 0.0]\ncolour = 'red'\n"
         "[robot.leg]\nmass = 30\nlength = 0.9\n", "robot.colour"),
        ("[robot]\nanchor_1 = [-0.6, 1.3, 0.0]\n[robot.leg]\nmass = 30\nlength = 0.9\n", "robot.anchor_2"),
        ("[robot]\nanchor_1 = 'left'\nanchor_2 = [0.6, 1.3, 0.0]\n[robot.leg]\nmass = 30\nlength = 0.9\n",
         "robot.anchor_1"),
        ("[robot]\nanchor_1 = [-0.6, 1.3, 0.0]\nanchor_2 = [0.6, 1.3, 0.0]\ngamma_limits_deg = [20, -20]\n"
         "[robot.leg]\nmass = 30\nlength = 0.9\n", "robot.gamma_limits_deg"),
        ("[robot]\nanchor_1 = [-0.6, 1.3, 0.0]\nanchor_2 = [0.6, 1.3, 0.0]\n", "robot.leg"),
        ("[motor]\nx = 1\n", "robot"),
        ("[robot\nbroken", "file"),
    ],
)  # fmt: skip
def test_bad_files_name_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValidationError) as info:
        Robot.load(path)
    assert info.value.field == field


def test_missing_file(tmp_path):
    with pytest.raises(ValidationError, match="an existing TOML file"):
        Robot.load(tmp_path / "nope.toml")


def test_saved_files_get_ordinary_permissions(tmp_path, robot):
    import os
    import stat

    mask = os.umask(0)
    os.umask(mask)
    path = robot.save(tmp_path / "robot.toml")
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_default_brace_follows_a_replaced_leg(robot):
    longer = robot.replace(leg=Leg.slender_rod(30.0, 1.0))
    np.testing.assert_array_equal(longer.B0, [0.0, 1.0, 0.0])
    assert longer.brace is None and "brace" not in {k for k, x in longer.to_dict().items() if x is not None}
    fixed = robot.replace(brace=(0.0, 0.85, 0.0)).replace(leg=Leg.slender_rod(30.0, 1.0))
    np.testing.assert_array_equal(fixed.B0, [0.0, 0.85, 0.0])  # a brace given explicitly stays


def test_brace_off_the_leg_axis_refused(robot):
    with pytest.raises(ValidationError, match="leg's axis") as info:
        robot.replace(brace=(0.2, 0.88, 0.0))
    assert info.value.field == "robot.brace"


def test_singularity_report_needs_points(robot):
    with pytest.raises(ValidationError) as info:
        robot.singularity_report(n=0)
    assert info.value.field == "n"


def test_anthropometry_check_is_a_pure_function():
    assert tl.Patient(75.0, 1.75, "male").leg.anthropometry_warning() is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        light = Leg.slender_rod(14.0, 0.9)
    assert "leg.mass = 14 kg" in light.anthropometry_warning()

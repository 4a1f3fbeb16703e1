"""Patient-specific legs from the de Leva (1996) tables."""

from __future__ import annotations

import warnings

import pytest

from tractionlab import Patient, ValidationError
from tractionlab.model.patient import SEGMENTS, Sex


def test_reference_male_by_hand():
    """A male of the table's own stature: lengths are the table's, values worked by hand."""
    p = Patient(body_mass=75.0, height=1.741, sex="male")
    # Thigh 0.4222 m, shank 0.4340 m: hip to ankle 0.8562 m.
    assert p.leg_length == pytest.approx(0.8562, rel=1e-12)
    leg = p.leg
    assert leg.mass == pytest.approx(2 * 75.0 * (0.1416 + 0.0433 + 0.0137), rel=1e-12)  # 29.79 kg
    thigh = 0.1416 * 75 * ((0.4095 * 0.4222) ** 2 + (0.329 * 0.4222) ** 2)
    shank = 0.0433 * 75 * ((0.4222 + 0.4459 * 0.4340) ** 2 + (0.255 * 0.4340) ** 2)
    foot = 0.0137 * 75 * (0.8562**2 + (0.124 * 0.2581) ** 2)  # longitudinal radius: the supine foot
    assert leg.inertia == pytest.approx(2 * (thigh + shank + foot), rel=1e-12)
    com = (0.1416 * 0.4095 * 0.4222 + 0.0433 * (0.4222 + 0.4459 * 0.4340) + 0.0137 * 0.8562) / 0.1986
    assert leg.com_distance == pytest.approx(com, rel=1e-12)


def test_scales_with_stature_and_mass():
    a = Patient(50.0, 1.70, "female")
    b = Patient(100.0, 1.70, "female")
    c = Patient(50.0, 1.87, "female")
    assert b.leg.mass == pytest.approx(2 * a.leg.mass)
    assert b.leg.inertia == pytest.approx(2 * a.leg.inertia)
    assert c.leg_length == pytest.approx(a.leg_length * 1.1)
    assert c.leg.inertia == pytest.approx(a.leg.inertia * 1.1**2)
    assert a.leg_length == pytest.approx((0.3685 + 0.4323) * 1.70 / 1.735)


def test_mass_fractions_sum_as_published():
    assert sum(SEGMENTS["male"][s].mass_fraction for s in ("thigh", "shank", "foot")) == pytest.approx(0.1986)
    assert sum(SEGMENTS["female"][s].mass_fraction for s in ("thigh", "shank", "foot")) == pytest.approx(0.2088)


def test_patient_leg_does_not_warn_and_robot_fits_the_patient():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = Patient(82.0, 1.80, "male", age=54)
        robot = p.robot()
    assert robot.leg == p.leg
    assert robot.B0[1] == pytest.approx(p.leg_length)
    # The paper's anchors, as far beyond this patient's feet as they are beyond the paper's 0.9 m leg.
    assert robot.anchor_1 == pytest.approx((-0.6, p.leg_length + 0.4, 0.0))
    assert robot.anchor_2 == pytest.approx((0.6, p.leg_length + 0.4, 0.0))


@pytest.mark.parametrize(("height", "sex"), [(1.2, "female"), (1.75, "male"), (2.2, "male"), (2.5, "female")])
def test_patient_robot_pulls_the_leg_away_at_every_height(height, sex):
    """Both cables keep a traction component and a moment arm over the range, short or tall."""
    import numpy as np

    robot = Patient(30.0 * height**2, height, sex).robot()
    gamma = np.linspace(*robot.gamma_limits, 61)
    per_newton = robot.traction_force(np.eye(2)[:, None, :].repeat(61, axis=1), gamma)  # (2 cables, 61)
    assert np.all(per_newton > 0.15)  # the paper robot: 0.22 to 0.55 N of traction per N of tension
    assert robot.singularity_report().min_moment_arm > 0.2


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"body_mass": -70, "height": 1.7, "sex": "male"}, "patient.body_mass"),
        ({"body_mass": 7000, "height": 1.7, "sex": "male"}, "patient.body_mass"),
        ({"body_mass": 70, "height": 17.0, "sex": "male"}, "patient.height"),
        ({"body_mass": 70, "height": 1.7, "sex": "other"}, "patient.sex"),
        ({"body_mass": 70, "height": 1.7, "sex": "male", "age": -3}, "patient.age"),
        ({"body_mass": float("nan"), "height": 1.7, "sex": "male"}, "patient.body_mass"),
    ],
)
def test_bad_patient_names_the_field(kwargs, field):
    with pytest.raises(ValidationError) as info:
        Patient(**kwargs)
    assert info.value.field == field


def test_sex_is_an_enum_that_the_strings_still_name():
    p = Patient(body_mass=70.0, height=1.7, sex="female")
    assert p.sex is Sex.FEMALE and p.sex == "female"
    assert Patient(body_mass=70.0, height=1.7, sex=Sex.FEMALE).leg == p.leg
    assert set(SEGMENTS) == {s.value for s in Sex}
    with pytest.raises(ValidationError, match=r"patient\.sex"):
        Patient(body_mass=70.0, height=1.7, sex=["male"])  # type: ignore[arg-type]

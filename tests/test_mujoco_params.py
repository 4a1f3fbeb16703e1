"""The MuJoCo plant's [plant] table, its scalar kinematics and its MJCF text (none of which needs MuJoCo)."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.model.mujoco import (
    LegModel,
    PlantParameters,
    RateEstimate,
    WinchParameters,
    build_mjcf,
    leg_segments,
    plant_parameters_from_dict,
)
from tractionlab.model.mujoco._scalar import PlanarGeometry

with warnings.catch_warnings():
    warnings.simplefilter("ignore", tl.AnthropometryWarning)
    ROBOT = tl.Robot.paper()


def test_importing_the_package_does_not_import_mujoco() -> None:
    code = (
        "import sys, tractionlab, tractionlab.model.mujoco, tractionlab.sim.mujoco_blocks, "
        "tractionlab.paper.robustness, tractionlab.clinic.session, tractionlab.app.cli; "
        "tractionlab.app.cli.build_parser(); assert 'mujoco' not in sys.modules, 'imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------------------- [plant]
def test_defaults_and_ideal() -> None:
    p = PlantParameters()
    assert p.leg.model == LegModel.SEGMENTS and p.spine.enabled and not p.winch.ideal
    assert p.winch.tension_limit == pytest.approx(10 * 3.0 / 0.03)
    ideal = PlantParameters.ideal()
    assert ideal.winch.ideal and ideal.winch.torque_limit == math.inf
    assert ideal.leg.model == "rigid" and not ideal.spine.enabled
    assert ideal.encoder.counts_per_rev == 0 and ideal.rate.estimate == RateEstimate.IDEAL
    assert ideal.load_cell.noise == 0.0 and ideal.delay.command == ideal.delay.measurement == 0


def test_round_trip_through_toml_data() -> None:
    p = PlantParameters().replace(timestep=0.0005)
    data = p.to_dict()
    assert plant_parameters_from_dict(data) == p
    text = "\n".join(
        [
            "[plant]",
            "timestep = 0.0025",
            'integrator = "implicitfast"',
            "[plant.winch]",
            "torque_limit = inf",
            "gear_ratio = 20.0",
            "[plant.delay]",
            "command = 3",
        ]
    )
    q = plant_parameters_from_dict(tomllib.loads(text)["plant"])
    assert q.timestep == 0.0025 and q.integrator == "implicitfast"
    assert q.winch.torque_limit == math.inf and q.winch.gear_ratio == 20.0 and q.delay.command == 3
    assert q.delay.measurement == 1  # the default where the key is absent


@pytest.mark.parametrize(
    ("data", "field", "expected"),
    [
        ({"timestep": 0.0}, "plant.timestep", "> 0"),
        ({"timestep": 0.05}, "plant.timestep", "(0, 0.01]"),
        ({"integrator": "euler"}, "plant.integrator", '"rk4", "implicitfast"'),
        ({"winch": {"drum_radius": -1.0}}, "plant.winch.drum_radius", "> 0"),
        ({"winch": {"gear_ratio": 0.5}}, "plant.winch.gear_ratio", ">= 1"),
        ({"winch": {"torque_limit": "big"}}, "plant.winch.torque_limit", "finite real number"),
        ({"winch": {"drum_inertia": 0.0, "motor_inertia": 0.0}}, "plant.winch.viscous_friction", "without inertia"),
        ({"cable": {"axial_stiffness": 0}}, "plant.cable.axial_stiffness", "> 0"),
        ({"cable": {"damping_time": -1e-4}}, "plant.cable.damping_time", ">= 0"),
        ({"encoder": {"counts_per_rev": 10.5}}, "plant.encoder.counts_per_rev", "whole number"),
        ({"encoder": {"stretch_compensation": 1}}, "plant.encoder.stretch_compensation", "true or false"),
        ({"rate": {"estimate": "kalman"}}, "plant.rate.estimate", '"ideal", "difference"'),
        ({"load_cell": {"noise": math.nan}}, "plant.load_cell.noise", "finite real number"),
        ({"delay": {"measurement": -1}}, "plant.delay.measurement", ">= 0"),
        ({"delay": {"command": 101}}, "plant.delay.command", "0 to 100"),
        ({"leg": {"model": "rod"}}, "plant.leg.model", '"rigid", "segments"'),
        ({"leg": {"sex": "x"}}, "plant.leg.sex", '"male" or "female"'),
        ({"leg": {"knee_stiffness": 0.0}}, "plant.leg.knee_stiffness", "> 0"),
        ({"spine": {"enabled": "yes"}}, "plant.spine.enabled", "true or false"),
        ({"spine": []}, "plant.spine", "a TOML table"),
    ],
)
def test_bad_fields_are_named(data: dict, field: str, expected: str) -> None:
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict(data)
    assert err.value.field == field
    assert expected in err.value.expected


def test_unknown_keys_are_refused_with_the_known_ones() -> None:
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict({"winch": {"drum_raduis": 0.03}})
    assert err.value.field == "plant.winch.drum_raduis"
    assert "drum_radius" in err.value.expected and "torque_limit" in err.value.expected
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict({"motor": {}})
    assert err.value.field == "plant.motor" and "winch" in err.value.expected
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict("not a table")
    assert err.value.field == "plant"


def test_fields_are_named_under_another_table() -> None:
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict({"winch": {"drum_radius": 0.0}}, where="scenario.plant")
    assert err.value.field == "scenario.plant.winch.drum_radius"
    with pytest.raises(tl.ValidationError) as err:
        plant_parameters_from_dict({"delay": {"oops": 1}}, where="scenario.plant")
    assert err.value.field == "scenario.plant.delay.oops"


def test_friction_needs_a_winch_with_inertia() -> None:
    WinchParameters(drum_inertia=0.0, motor_inertia=0.0, viscous_friction=0.0, coulomb_friction=0.0)
    with pytest.raises(tl.ValidationError, match="coulomb_friction"):
        WinchParameters(drum_inertia=0.0, motor_inertia=0.0, viscous_friction=0.0)


# ---------------------------------------------------------------------------------------- scalar kinematics
def test_scalar_kinematics_equal_the_robots() -> None:
    geo = PlanarGeometry(ROBOT)
    for g in np.linspace(-0.26, 0.26, 13):
        assert geo.lengths(g) == pytest.approx(tuple(ROBOT.cable_lengths(g)), abs=1e-14)
        assert geo.jacobian(g) == pytest.approx(tuple(ROBOT.jacobian(g)), abs=1e-14)
        assert geo.traction((100.0, 50.0), g) == pytest.approx(float(ROBOT.traction_force([100.0, 50.0], g)), abs=1e-11)
        fk = float(ROBOT.forward_kinematics(ROBOT.cable_lengths(g)).gamma)
        assert geo.side_bending(geo.lengths(g), g + 0.02, 3) == pytest.approx(fk, abs=1e-13)


def test_scalar_tensions_equal_the_robots_motion_first() -> None:
    geo = PlanarGeometry(ROBOT)
    rng = np.random.default_rng(3)
    u = rng.uniform(-400.0, 400.0, 300)  # some beyond what the limits allow
    f = rng.uniform(-100.0, 2500.0, 300)
    g = rng.uniform(-0.26, 0.26, 300)
    expected = ROBOT.tensions(u, f, g).tensions
    got = np.array([geo.tensions(a, b, c) for a, b, c in zip(u, f, g, strict=True)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------- MJCF text
def test_segments_of_a_patient_are_the_patients_leg() -> None:
    patient = tl.Patient(body_mass=78.0, height=1.76, sex="male")
    seg = leg_segments(patient.robot(), patient)
    leg = patient.leg
    assert seg.mass == pytest.approx(leg.mass, rel=1e-12)
    assert seg.length == pytest.approx(leg.length, rel=1e-12)
    assert seg.inertia == pytest.approx(leg.inertia, rel=1e-12)


def test_segments_without_a_patient_keep_the_robots_leg_mass_and_length() -> None:
    seg = leg_segments(ROBOT)
    assert seg.mass == pytest.approx(14.0) and seg.length == pytest.approx(0.9)
    assert seg.thigh.mass > seg.shank.mass > seg.foot.mass
    assert seg.inertia < ROBOT.inertia  # a thigh-heavy leg, not a uniform rod


def test_mjcf_text_is_xml_with_the_named_parts() -> None:
    for params in (PlantParameters(), PlantParameters.ideal()):
        root = ET.fromstring(build_mjcf(ROBOT, math.radians(30), params).xml)
        joints = {j.get("name") for j in root.iter("joint")}
        tendons = {t.get("name") for t in root.iter("spatial")}
        assert "hip" in joints and tendons == {"cable_1", "cable_2"}
        assert ("drum_1" in joints) == (not params.winch.ideal)
        assert ("spine" in joints) == params.spine.enabled
        assert ("knee_varus" in joints) == (params.leg.model == "segments")
        for t in root.iter("spatial"):  # no MuJoCo tendon damping: it would act on a slack cable
            assert t.get("damping") is None
    with pytest.raises(tl.ValidationError, match="robot"):
        build_mjcf("robot", 0.5, PlantParameters())  # type: ignore[arg-type]


def test_cli_plant_export(tmp_path, capsys) -> None:
    from tractionlab.app.cli import main

    out = tmp_path / "plant.xml"
    config = tmp_path / "plant.toml"
    config.write_text('[plant.leg]\nmodel = "rigid"\n[patient]\nbody_mass = 80.0\nheight = 1.8\nsex = "female"\n')
    assert main(["plant", "export", "--out", str(out), "--config", str(config), "--alpha-deg", "20"]) == 0
    root = ET.fromstring(out.read_text())
    assert root.tag == "mujoco" and "knee_varus" not in {j.get("name") for j in root.iter("joint")}
    assert main(["plant", "export"]) == 0
    assert capsys.readouterr().out.count("<mujoco") == 1
    config.write_text("[plant.winch]\ndrum_radius = -1.0\n")
    assert main(["plant", "export", "--config", str(config)]) == 2
    assert "plant.winch.drum_radius" in capsys.readouterr().err


def test_scalar_tensions_at_the_largest_torque_of_cables_on_one_side() -> None:
    """Exactly the largest torque (a corner of the tension box) gives that corner, as the robot's own
    distribution does: judged out of reach by rounding it used to get the smallest torque instead."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        side = tl.Robot(anchor_1=(-0.6, 1.3, 0.0), anchor_2=(-0.3, 1.6, 0.0), leg=tl.Leg.slender_rod(14.0, 0.9))
    geo = PlanarGeometry(side)
    tmin, tmax = side.tension_min, side.tension_max
    for g in np.linspace(-0.25, 0.25, 51):
        j1, j2 = (float(j) for j in side.jacobian(g))
        corner = (tmax if -j1 > 0.0 else tmin, tmax if -j2 > 0.0 else tmin)
        u = -(corner[0] * j1 + corner[1] * j2)
        assert geo.tensions(u, 500.0, float(g)) == pytest.approx(corner, rel=1e-9)
        np.testing.assert_allclose(side.tensions(u, 500.0, float(g)).tensions, corner, rtol=1e-9)

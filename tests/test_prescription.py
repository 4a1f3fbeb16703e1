"""Prescription files: parsing, strict validation, motions, and malformed input from hypothesis."""

from __future__ import annotations

import contextlib
import copy
import io
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tractionlab.app import cli
from tractionlab.clinic.prescription import (
    CsvTrajectory,
    MinimumJerk,
    Pendulum,
    load_prescription,
    parse_prescription,
)
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import DEVICE_EXTENSION, DEVICE_SIDE_BENDING, DEVICE_TRACTION_MAX
from tractionlab.model.patient import Patient

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "prescription.toml"

VALID = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "female", "age": 60},
    "limits": {
        "side_bending_deg": 10.0,
        "extension_deg": 30.0,
        "velocity_deg_s": 20.0,
        "acceleration_deg_s2": 60.0,
        "tracking_error_deg": 3.0,
    },
    "motion": {"alpha_deg": 20.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 4.0},
    "traction": {
        "mode": "constant",
        "set_force_percent_bw": 20.0,
        "max_percent_bw": 25.0,
        "ramp_up": 1.0,
        "hold": 2.0,
        "ramp_down": 1.0,
    },
    "session": {"trials": 2, "trial_duration_s": 4.0},
}


def valid() -> dict:
    return copy.deepcopy(VALID)


def test_example_file_parses_with_its_values():
    p = load_prescription(EXAMPLE)
    leg = Patient(body_mass=78.0, height=1.76, sex="male").leg
    assert p.robot.leg == leg
    assert p.limits.side_bending == pytest.approx(deg(12.0))
    assert p.alpha == pytest.approx(deg(20.0))
    # 25 % and 40 % of 78 kg body weight, computed here independently.
    assert p.traction.profile.hold_force == pytest.approx(0.25 * 78.0 * 9.81)
    assert p.traction.maximum == pytest.approx(0.40 * 78.0 * 9.81)
    assert p.session.n_steps == 4000
    assert p.gains.L == (100.0, 70.0) and p.gains.L2 == (300.0, 120.0)


def test_defaults_are_the_papers_gains():
    p = parse_prescription(valid())
    assert (p.gains.L, p.gains.lam, p.gains.L2, p.gains.L3, p.gains.rate) == (
        (100.0, 70.0),
        0.4,
        (300.0, 120.0),
        (60.0, 24.0),
        0.5,
    )
    assert p.session.dt == 0.005


def test_one_gain_class_and_one_name_for_the_ramp_rate():
    from dataclasses import replace

    from tractionlab.control.ilc import CILCGains
    from tractionlab.paper.scenario import Scenario

    p = parse_prescription(valid())
    assert type(p.gains) is CILCGains and type(Scenario.paper().cilc) is CILCGains
    d = valid()
    d["gains"] = {"decay": 2.0}  # a file saved before the rename keeps its meaning
    assert parse_prescription(d).gains.rate == 2.0
    d["gains"] = {"decay": 2.0, "rate": 0.5}
    with pytest.raises(ValidationError) as info:
        parse_prescription(d)
    assert info.value.field == "gains.decay" and "old name of rate" in str(info.value)
    # The clinic's ranges hold for a prescription built through the API too.
    with pytest.raises(ValidationError) as info:
        replace(p, gains=CILCGains(lam=20.0))
    assert info.value.field == "gains.lam"


def test_force_in_newtons_equals_percent_of_body_weight():
    a = valid()
    b = valid()
    b["traction"] = {k: x for k, x in b["traction"].items() if "percent" not in k}
    b["traction"]["set_force"] = 0.20 * 70.0 * 9.81
    b["traction"]["max_n"] = 0.25 * 70.0 * 9.81
    pa, pb = parse_prescription(a), parse_prescription(b)
    assert pa.traction.profile.set_force == pytest.approx(pb.traction.profile.set_force)
    assert pa.traction.maximum == pytest.approx(pb.traction.maximum)


def test_explicit_leg_model():
    d = valid()
    d["patient"] = {"leg": {"mass": 28.0, "length": 0.85, "inertia": 4.9, "com_distance": 0.33}, "body_mass": 75.0}
    p = parse_prescription(d)
    assert p.robot.leg.inertia == 4.9 and p.robot.B0[1] == 0.85
    assert p.body_mass == 75.0


def _set(d: dict, path: str, value) -> dict:
    *tables, key = path.split(".")
    node = d
    for t in tables:
        node = node.setdefault(t, {})
    if value is _DELETE:
        del node[key]
    else:
        node[key] = value
    return d


_DELETE = object()

BAD_FIELDS = [
    ("patient.body_mass", -70.0, "patient.body_mass"),
    ("patient.body_mass", "heavy", "patient.body_mass"),
    ("patient.sex", "x", "patient.sex"),
    ("patient.height", _DELETE, "patient.height"),
    ("patient.shoe_size", 42, "patient.shoe_size"),
    ("limits.side_bending_deg", 20.0, "limits.side_bending_deg"),
    ("limits.side_bending_deg", 0.0, "limits.side_bending_deg"),
    ("limits.extension_deg", 55.0, "limits.extension_deg"),
    ("limits.velocity_deg_s", math.inf, "limits.velocity_deg_s"),
    ("limits.tracking_error_deg", True, "limits.tracking_error_deg"),
    ("motion.alpha_deg", 40.0, "motion.alpha_deg"),  # above this patient's extension limit (30)
    ("motion.type", "spiral", "motion.type"),
    ("motion.period_s", 0.0, "motion.period_s"),
    ("motion.amplitude_deg", math.nan, "motion.amplitude_deg"),
    ("traction.max_percent_bw", 10.0, "traction.max_n"),  # below the profile's peak (20 %)
    ("traction.max_percent_bw", 200.0, "traction.max_percent_bw"),
    ("traction.mode", ["constant"], "traction.mode"),
    ("traction.set_force_percent_bw", -5.0, "traction.set_force_percent_bw"),
    ("traction.rate_n_s", 0.0, "traction.rate_n_s"),
    ("session.trials", 0, "session.trials"),
    ("session.trials", 2.5, "session.trials"),
    ("session.trial_duration_s", 2.0, "session.trial_duration_s"),  # shorter than the traction profile
    ("session.dt_s", 1.0, "session.dt_s"),
    ("gains.L", [100.0], "gains.L"),
    ("gains.lam", -1.0, "gains.lam"),
    ("gains.rate", 0.0, "gains.rate"),
    ("gains.decay", -1.0, "gains.decay"),
    ("safety.stop_ramp_s", -1.0, "safety.stop_ramp_s"),
    ("safety.tension_max_n", 5000.0, "safety.tension_max_n"),
    # Thresholds may only be tightened from the device's defaults (stale 20 ms, jump 2 deg, 5 mm).
    ("safety.stale_s", 0.021, "safety.stale_s"),
    ("safety.stale_s", 9.0, "safety.stale_s"),
    ("safety.jump_deg", 2.5, "safety.jump_deg"),
    ("safety.jump_deg", 29.0, "safety.jump_deg"),
    ("safety.length_tolerance_mm", 5.5, "safety.length_tolerance_mm"),
    ("safety.length_tolerance_mm", 100.0, "safety.length_tolerance_mm"),
    ("safety.tension_min_n", 0.0, "safety.tension_min_n"),  # a cable must never go slack
    ("safety.tension_min_n", 2000.0, "safety.tension_min_n"),  # above the device's tension_max
    ("safety.tension_max_n", 5.0, "safety.tension_max_n"),  # below the device's tension_min
    ("traction.body_mass", 300.0, "traction.body_mass"),  # the patient's body mass is the one
    ("simulation.seed", -1, "simulation.seed"),
    ("device.anchor_1", [0.0, 0.0, 0.0], "device.anchor_1"),  # at the hip
    ("extras.x", 1, "extras"),
]


@pytest.mark.parametrize(("path", "value", "field"), BAD_FIELDS, ids=[f"{p}={v!r}" for p, v, _ in BAD_FIELDS])
def test_each_bad_field_names_field_value_and_expectation(path, value, field):
    d = _set(valid(), path, value)
    with pytest.raises(ValidationError) as info:
        parse_prescription(d)
    err = info.value
    assert err.field == field
    msg = str(err)
    assert msg.startswith(f"{field}: expected ") and ", got " in msg
    assert "\n" not in msg


def test_safety_thresholds_may_be_tightened():
    d = valid()
    d["safety"] = {"stale_s": 0.01, "jump_deg": 1.0, "length_tolerance_mm": 2.0, "tension_min_n": 5.0}
    p = parse_prescription(d)
    assert p.safety.stale == 0.01 and p.safety.jump == pytest.approx(deg(1.0))
    assert p.safety.length_tolerance == pytest.approx(2e-3) and p.robot.tension_min == 5.0


def test_percent_forces_use_the_patients_body_mass():
    d = valid()
    p = parse_prescription(d)
    assert p.traction.profile.peak == pytest.approx(0.20 * 70.0 * 9.81)


def test_force_percent_needs_a_body_mass():
    d = valid()
    d["patient"] = {"leg": {"mass": 28.0, "length": 0.85}}
    with pytest.raises(ValidationError) as info:
        parse_prescription(d)
    assert info.value.field == "traction.max_percent_bw" and "body_mass" in str(info.value)


def test_accepted_limits_never_exceed_the_device_bounds():
    d = valid()
    d["limits"]["side_bending_deg"] = 15.0
    d["limits"]["extension_deg"] = 50.0
    p = parse_prescription(d)
    assert p.limits.side_bending == pytest.approx(DEVICE_SIDE_BENDING)
    assert p.limits.extension == pytest.approx(DEVICE_EXTENSION)
    d["limits"]["side_bending_deg"] = 15.0 + 1e-6
    with pytest.raises(ValidationError):
        parse_prescription(d)


# ---------------------------------------------------------------------------- motions
def _fd(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize(
    "motion",
    [
        Pendulum(amplitude=deg(10.0), period=4.0, fade_in=3.0),
        Pendulum(amplitude=deg(15.0), period=10.0),
        MinimumJerk(times=(0.0, 1.5, 4.0), angles=(0.0, deg(8.0), deg(-5.0))),
    ],
)
def test_motion_derivatives_match_finite_differences(motion):
    t = np.linspace(0.013, 5.9, 173)
    ref = motion.reference(t)
    np.testing.assert_allclose(ref.gamma_dot, _fd(lambda s: motion.reference(s).gamma, t), atol=1e-6)
    np.testing.assert_allclose(ref.gamma_ddot, _fd(lambda s: motion.reference(s).gamma_dot, t), atol=1e-5)


def test_minimum_jerk_passes_waypoints_at_rest_and_holds_the_last():
    mj = MinimumJerk(times=(0.0, 2.0, 3.0), angles=(0.0, deg(10.0), deg(4.0)))
    ref = mj.reference(np.array([0.0, 2.0, 3.0, 5.0]))
    np.testing.assert_allclose(ref.gamma, [0.0, deg(10.0), deg(4.0), deg(4.0)], atol=1e-12)
    np.testing.assert_allclose(ref.gamma_dot, 0.0, atol=1e-12)
    # Peak velocity of a rest-to-rest minimum-jerk move is 1.875 * distance / duration.
    mid = mj.reference(np.array([1.0])).gamma_dot[0]
    assert mid == pytest.approx(1.875 * deg(10.0) / 2.0)


def test_pendulum_fade_in_starts_at_rest():
    ref = Pendulum(amplitude=deg(10.0), period=4.0, fade_in=2.0).reference(np.array([0.0]))
    assert ref.gamma[0] == 0.0 and ref.gamma_dot[0] == 0.0


def test_csv_trajectory_reads_and_interpolates(tmp_path):
    t = np.linspace(0.0, 4.0, 81)
    g = 6.0 * np.sin(2 * np.pi * t / 4.0)
    f = tmp_path / "traj.csv"
    f.write_text("t_s,gamma_deg\n" + "\n".join(f"{a:.6f},{b:.9f}" for a, b in zip(t, g, strict=True)) + "\n")
    d = valid()
    d["motion"] = {"alpha_deg": 20.0, "type": "csv", "file": "traj.csv"}
    p = parse_prescription(d, base_dir=tmp_path)
    ref = p.motion.reference(np.array([0.5, 1.0, 2.5]))
    np.testing.assert_allclose(to_deg(ref.gamma), 6.0 * np.sin(2 * np.pi * np.array([0.5, 1.0, 2.5]) / 4.0), atol=1e-3)
    np.testing.assert_allclose(ref.gamma_dot[1], 0.0, atol=1e-3)  # the sine's peak


@pytest.mark.parametrize(
    "content",
    [
        "",
        "t_s,gamma_deg\n",
        "0,1\n1,2\n",
        "0,0\n1,1\n1,2\n2,3\n",
        "0,0\n1,x\n2,1\n3,1\n",
        "0,0,0\n",
        "1,0\n2,0\n3,0\n4,0\n",
    ],
)
def test_bad_csv_is_refused_with_the_field(tmp_path, content):
    (tmp_path / "traj.csv").write_text(content)
    d = valid()
    d["motion"] = {"alpha_deg": 20.0, "type": "csv", "file": "traj.csv"}
    with pytest.raises(ValidationError) as info:
        parse_prescription(d, base_dir=tmp_path)
    assert info.value.field == "motion.file"


def test_missing_csv_is_refused(tmp_path):
    d = valid()
    d["motion"] = {"alpha_deg": 20.0, "type": "csv", "file": "nope.csv"}
    with pytest.raises(ValidationError, match=r"motion\.file"):
        parse_prescription(d, base_dir=tmp_path)


# ---------------------------------------------------------------------------- hypothesis
toml_scalar = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.text(max_size=12),
    st.booleans(),
    st.sampled_from(["male", "female", "pendulum", "min_jerk", "csv", "constant", "intermittent", "harmonic"]),
)
toml_value = st.one_of(
    toml_scalar,
    st.lists(toml_scalar, max_size=4),
    st.lists(st.lists(st.floats(-100, 100), min_size=2, max_size=2), max_size=5),
    st.dictionaries(st.text(min_size=1, max_size=8), toml_scalar, max_size=3),
)
KEYS = [(t, k) for t, table in VALID.items() for k in table] + [
    ("motion", "waypoints"),
    ("motion", "fade_in_s"),
    ("traction", "hold_force"),
    ("traction", "rest_force"),
    ("traction", "hold_time"),
    ("traction", "frequency"),
    ("traction", "steps"),
    ("traction", "rate_n_s"),
    ("gains", "L"),
    ("gains", "rate"),
    ("gains", "decay"),
    ("safety", "jump_deg"),
    ("safety", "tension_min_n"),
    ("simulation", "gamma_noise_deg"),
    ("device", "anchor_2"),
    ("patient", "leg"),
]
#: Values each key may validly take with the rest of VALID (so that a mutated prescription is
#: accepted often enough for the accepted branch of the properties to be exercised).
VALID_VALUES = {
    ("patient", "body_mass"): st.floats(40.0, 150.0),
    ("patient", "height"): st.floats(1.4, 2.0),
    ("patient", "sex"): st.sampled_from(["male", "female"]),
    ("patient", "age"): st.floats(0.0, 120.0),
    ("limits", "side_bending_deg"): st.floats(0.1, 15.0),
    ("limits", "extension_deg"): st.floats(20.0, 50.0),
    ("limits", "velocity_deg_s"): st.floats(1.0, 45.0),
    ("limits", "acceleration_deg_s2"): st.floats(1.0, 180.0),
    ("limits", "tracking_error_deg"): st.floats(0.1, 10.0),
    ("motion", "alpha_deg"): st.floats(0.0, 20.0),
    ("motion", "amplitude_deg"): st.floats(0.1, 90.0),
    ("motion", "period_s"): st.floats(0.1, 3600.0),
    ("motion", "fade_in_s"): st.floats(0.0, 3600.0),
    ("traction", "set_force_percent_bw"): st.floats(0.0, 25.0),
    ("traction", "max_percent_bw"): st.floats(20.0, 100.0),
    ("traction", "ramp_up"): st.floats(0.0, 1.0),
    ("traction", "ramp_down"): st.floats(0.0, 1.0),
    ("traction", "rate_n_s"): st.floats(1.0, 1e5),
    ("session", "trials"): st.integers(1, 100),
    ("session", "trial_duration_s"): st.floats(4.0, 20.0),
    ("session", "dt_s"): st.floats(1e-4, 0.05),
    ("gains", "L"): st.lists(st.floats(0.0, 1e5), min_size=2, max_size=2),
    ("gains", "lam"): st.floats(0.0, 10.0),
    ("gains", "rate"): st.floats(0.01, 1e3),
    ("gains", "decay"): st.floats(0.01, 1e3),
    ("safety", "jump_deg"): st.floats(0.01, 2.0),
    ("safety", "tension_min_n"): st.floats(0.1, 500.0),
    ("simulation", "gamma_noise_deg"): st.floats(0.0, 2.0),
    ("device", "anchor_2"): st.sampled_from([[0.6, 1.3, 0.0], [0.7, 1.4, 0.0]]),
}
#: One change of VALID: a valid value for a key, or anything at all (a deletion included).
mutation = st.one_of(
    st.sampled_from(sorted(VALID_VALUES)).flatmap(lambda key: st.tuples(st.just(key), VALID_VALUES[key])),
    st.tuples(st.sampled_from(KEYS), st.one_of(st.just(_DELETE), toml_value)),
)


def _mutated(mutations) -> dict:
    d = valid()
    for (table, key), value in mutations:
        node = d.setdefault(table, {})
        if not isinstance(node, dict):
            continue
        if value is _DELETE:
            node.pop(key, None)
        else:
            node[key] = value
    return d


def _accepted_is_sane(p) -> None:
    assert 0.0 < p.limits.side_bending <= DEVICE_SIDE_BENDING * (1 + 1e-12)
    assert 0.0 <= p.alpha <= p.limits.extension <= DEVICE_EXTENSION * (1 + 1e-12)
    assert p.traction.profile.peak <= p.traction.maximum * (1 + 1e-12) <= DEVICE_TRACTION_MAX * (1 + 1e-9)
    assert 1 <= p.session.trials and p.session.n_steps >= 10
    assert 0.0 < p.gains.rate <= 1e3 and 0.0 <= p.gains.lam <= 10.0


def test_parser_accepts_or_refuses_clearly():
    outcomes: list[bool] = []

    @settings(max_examples=300, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
    @given(st.lists(mutation, min_size=1, max_size=3))
    def check(mutations):
        d = _mutated(mutations)
        try:
            p = parse_prescription(d)
        except ValidationError as err:
            assert str(err) and "\n" not in str(err)
            assert err.field
            outcomes.append(False)
        else:
            _accepted_is_sane(p)
            outcomes.append(True)

    check()
    accepted = sum(outcomes) / len(outcomes)
    assert 0.2 < accepted < 0.9, accepted  # both branches are exercised


def test_cli_check_exits_0_1_or_2_with_one_line():
    statuses: list[int] = []

    @settings(max_examples=40, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
    @given(st.lists(mutation, min_size=0, max_size=2))
    def check(mutations):
        d = _mutated(mutations)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "p.toml"
            path.write_bytes(tomli_w.dumps(d).encode())
            err, out = io.StringIO(), io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                status = cli.main(["check", str(path)])
        assert status in (0, 1, 2)
        if status == 2:
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("tractionlab check: error: ")
        else:
            assert "verdict:" in out.getvalue()
        statuses.append(status)

    check()
    assert sum(s != 2 for s in statuses) >= len(statuses) // 5, statuses  # plans get checked, not only refused


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200))
def test_cli_check_on_arbitrary_bytes(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.toml"
        path.write_bytes(data)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = cli.main(["check", str(path)])
    assert status == 2
    assert len(err.getvalue().strip().splitlines()) == 1


@settings(max_examples=80, deadline=None)
@given(st.text(max_size=300))
def test_csv_trajectory_of_any_text(text):
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "traj.csv"
        f.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            traj = CsvTrajectory.read(f)
        except ValidationError as err:
            assert err.field == "motion.file"
        else:
            assert traj.times[0] == 0.0 and np.all(np.diff(traj.times) > 0)
            assert np.all(np.isfinite(traj.reference(np.linspace(0, 2, 5)).gamma))

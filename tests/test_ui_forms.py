"""The prescription form: every key of the format has an input, the parser's error lands on the
input it names, and a prescription goes through the form and back unchanged."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from test_ui_common import SHORT_TEXT
from tractionlab.clinic.prescription import load_prescription, parse_prescription
from tractionlab.clinic.records import PatientInfo
from tractionlab.model.robot import STANDARD_GRAVITY
from tractionlab.ui import forms

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "prescription.toml"


def _values() -> dict:
    return forms.default_values(PatientInfo("P-1", sex="female", body_mass=64.0, height=1.68))


def _same(a, b) -> None:
    """Two prescriptions with the same plan: reference, traction, limits, gains, robot, session."""
    ra, rb = a.reference(), b.reference()
    np.testing.assert_array_equal(ra.gamma, rb.gamma)
    np.testing.assert_array_equal(a.traction_profile(), b.traction_profile())
    assert a.safety_limits() == b.safety_limits() and a.gains == b.gains and a.session == b.session
    assert a.robot == b.robot and a.alpha == b.alpha and a.simulation == b.simulation


def test_a_new_prescription_of_the_form_is_valid():
    result = forms.validate(_values())
    assert result.ok and result.prescription is not None
    assert result.prescription.body_mass == 64.0


@pytest.mark.parametrize("path", [EXAMPLE, None])
def test_a_prescription_through_the_form_and_back_is_the_same_plan(path):
    text = EXAMPLE.read_text() if path else SHORT_TEXT
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        original = parse_prescription(tomllib.loads(text))
        values, left = forms.from_document(tomllib.loads(text))
        assert left == []
        again = forms.validate(values)
        assert again.ok, again.error
        _same(original, again.prescription)
        stored = parse_prescription(tomllib.loads(forms.to_text(again.document, header="a comment")))
    _same(original, stored)


def test_mixed_force_units_are_shown_in_newtons():
    doc = tomllib.loads(SHORT_TEXT)
    doc["traction"].pop("max_n")
    doc["traction"]["max_percent_bw"] = 40.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        values, _ = forms.from_document(doc)
        assert values["traction.force_unit"] == "N"
        assert values["traction.max"] == pytest.approx(0.4 * 78.0 * STANDARD_GRAVITY, rel=1e-12)
        assert forms.validate(values).prescription.traction.maximum == parse_prescription(doc).traction.maximum


#: A bad value of each kind of field, and the input that must show the parser's error.
BAD = [
    ("limits.side_bending_deg", 20.0, "limits.side_bending_deg", "the device's outer bound"),
    ("limits.extension_deg", 60.0, "limits.extension_deg", "the device's outer bound"),
    ("patient.body_mass", 500.0, "patient.body_mass", "[20, 300] kg"),
    ("patient.sex", None, "patient.sex", "a value"),
    ("motion.alpha_deg", 30.0, "motion.alpha_deg", "limits.extension_deg"),
    ("traction.hold_force", 200.0, "traction.hold_force", "[0, 900] N"),  # 200 % of 64 kg: 1256 N
    ("traction.max", 150.0, "traction.max", "%"),
    ("session.trials", 2.5, "session.trials", "a whole number"),
    ("session.dt_s", 0.5, "session.dt_s", ""),
    ("gains.L", "1, 2, 3", "gains.L", "2 numbers"),
    ("gains.lam", 20.0, "gains.lam", ""),
    ("safety.stale_s", 0.5, "safety.stale_s", ""),
    ("simulation.gamma_noise_deg", 3.0, "simulation.gamma_noise_deg", ""),
    ("simulation.disturbance.viscous", 5000.0, "simulation.disturbance.viscous", ""),
    ("device.anchor_1", "0, 1", "device.anchor_1", "3 numbers"),
    ("motion.type", "min_jerk", "motion.waypoints", ""),  # then a bad waypoint list
]


@pytest.mark.parametrize(("name", "value", "shown", "says"), BAD)
def test_the_parsers_error_lands_on_the_input_it_names(name, value, shown, says):
    values = _values()
    values[name] = value
    if name == "motion.type":
        values["motion.waypoints"] = "0, 0; 0, 5"  # two waypoints at the same time
    result = forms.validate(values)
    assert not result.ok and result.field == shown, (result.error, result.field)
    assert says in str(result.error)


def test_every_input_is_written_under_its_key():
    values = _values()
    values.update({"safety.tension_min_n": 20.0, "safety.tension_max_n": 900.0, "device.anchor_1": "-0.5, 1.2, 0",
                   "device.anchor_2": "0.5, 1.2, 0", "simulation.disturbance.bias": 0.1})  # fmt: skip
    doc = forms.to_document(values)
    written = {f"{t}.{k}" for t, table in doc.items() for k in table if not isinstance(table[k], dict)}
    written |= {f"simulation.disturbance.{k}" for k in doc["simulation"]["disturbance"]}
    shown = {f.name for f in forms.FIELDS if forms.visible(f, values) and values.get(f.name) is not None}
    shown -= {"traction.force_unit"}
    renamed = {"traction.hold_force": "traction.hold_force_percent_bw", "traction.rest_force":
               "traction.rest_force_percent_bw", "traction.max": "traction.max_percent_bw"}  # fmt: skip
    assert written == {renamed.get(n, n) for n in shown}
    assert forms.validate(values).ok


def test_the_form_covers_every_key_of_the_example():
    doc = tomllib.loads(EXAMPLE.read_text())
    _, left = forms.from_document(doc)
    assert left == []
    assert load_prescription(EXAMPLE) is not None

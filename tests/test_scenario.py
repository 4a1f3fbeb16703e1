"""Scenario files: the paper's defaults, round trips and one clear error per bad field."""

from __future__ import annotations

import math
import tomllib

import pytest

from tractionlab import ValidationError
from tractionlab.control.ilc import CILC
from tractionlab.paper.scenario import Scenario, default_scenario_text


def test_paper_scenario_values():
    s = Scenario.paper()
    assert s.n_steps == 6000
    assert s.dt == 0.005 and s.duration == 30.0 and s.trials == 10
    assert s.alpha == pytest.approx(math.radians(30.0))
    assert s.amplitude == pytest.approx(math.radians(15.0))
    assert s.cilc.L == (100.0, 70.0) and s.cilc.lam == 0.4 and s.cilc.rate == 0.5
    assert s.cilc.L2 == (300.0, 120.0) and s.cilc.L3 == (60.0, 24.0)
    assert s.learning_gains == ((50.0, 25.0), (100.0, 70.0), (200.0, 140.0))
    assert s.robot.inertia == pytest.approx(3.78)
    assert any("leg.mass = 14 kg" in w for w in s.warnings)


def test_every_choice_is_documented_in_the_file():
    text = default_scenario_text()
    for key in ("anchor_1", "alpha_deg", "period", "viscous", "initial_error_deg", "noise_deg", "kp", "plant"):
        assert key in text
    assert text.count("CHOICE") >= 8


def test_round_trip(tmp_path):
    s = Scenario.paper().replace(trials=3, seed=9)
    assert Scenario.load(s.save(tmp_path / "s.toml")) == s


def test_the_gains_ramp_at_the_files_rate(tmp_path):
    text = _edit(default_scenario_text(), "rate = 0.5 ", "rate = 2.0 ")
    path = tmp_path / "fast_ramp.toml"
    path.write_text(text)
    s = Scenario.load(path)
    L, lam = CILC.from_gains(s.cilc, s.dt).gains(4, 2, 1)
    assert L[0, 0, 0] == 0.0 and lam[0, 0, 0] == 0.0
    assert L[3, 0, 0] == pytest.approx(100.0 * (1 - math.exp(-2.0 * 3 * 0.005)))
    assert lam[3, 0, 0] == pytest.approx(0.4 * (1 - math.exp(-2.0 * 3 * 0.005)))


def test_the_old_name_of_the_ramp_rate_is_read_with_its_meaning(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text(_edit(default_scenario_text(), "rate = 0.5 ", "rise = 2.0 "))
    assert Scenario.load(path).cilc.rate == 2.0
    both = _edit(default_scenario_text(), "rate = 0.5 ", "rate = 0.5\nrise = 2.0 ")
    path.write_text(both)
    with pytest.raises(ValidationError) as info:
        Scenario.load(path)
    assert info.value.field == "cilc.rise" and "old name of rate" in str(info.value)
    # A saved scenario writes the new name only.
    saved = Scenario.paper().save(tmp_path / "saved.toml").read_text()
    assert "rate = 0.5" in saved and "rise" not in saved


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("dt = 0.005", "dt = -0.005", "simulation.dt"),
        ("dt = 0.005", 'dt = "fast"', "simulation.dt"),
        ("duration = 30.0", "duration = 30.0021", "simulation.duration"),
        ("trials = 10", "trials = 0", "simulation.trials"),
        ("trials = 10", "trials = 2.5", "simulation.trials"),
        ("alpha_deg = 30.0", "alpha_deg = 70.0", "simulation.alpha_deg"),
        ('plant = "rk4"', 'plant = "magic"', "simulation.plant"),
        ("amplitude_deg = 15.0", "amplitude_deg = 25.0", "reference.amplitude_deg"),
        ("period = 10.0 ", "period = 0.0 ", "reference.period"),
        ("viscous = 0.5", "viscous = -0.5", "disturbance.viscous"),
        ("noise_deg = 0.02", "noise_deg = -1", "uncertainty.noise_deg"),
        ("L = [100.0, 70.0]", "L = [100.0]", "cilc.L"),
        ("lam = 0.4", "lam = nan", "cilc.lam"),
        ("kp = 360.0", "kp = -1.0", "pid.kp"),
        ("seed = 2024", "seed = -4", "seed"),
        ("mass = 14.0", "mass = 0.0", "robot.leg.mass"),
        ("anchor_1 = [-0.6, 1.3, 0.0]", "anchor_1 = [0.0, 0.0, 0.0]", "robot.anchor_1"),
        ("[pid]", "[pid]\ncolour = 3", "pid.colour"),
        ("[simulation]", "[simulations]\n[simulation]", "simulations"),
        ("learning_gains = [[50.0, 25.0], [100.0, 70.0], [200.0, 140.0]]", "learning_gains = []",
         "studies.learning_gains"),
    ],
)  # fmt: skip
def test_bad_field_is_named(tmp_path, old, new, field):
    path = tmp_path / "bad.toml"
    path.write_text(_edit(default_scenario_text(), old, new))
    with pytest.raises(ValidationError) as info:
        Scenario.load(path)
    assert info.value.field == field, str(info.value)


def test_missing_tables_and_files(tmp_path):
    data = tomllib.loads(default_scenario_text())
    del data["simulation"]
    with pytest.raises(ValidationError, match="simulation"):
        Scenario.from_dict(data)
    with pytest.raises(ValidationError, match="an existing TOML file"):
        Scenario.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe not toml")
    with pytest.raises(ValidationError, match="file"):
        Scenario.load(bad)


def test_class_defaults_are_the_files():
    import warnings

    from tractionlab import AnthropometryWarning, Robot

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        assert Scenario(robot=Robot.paper()) == Scenario.paper()


def test_a_partial_table_keeps_the_other_defaults(tmp_path):
    text = default_scenario_text()
    start = text.index("[uncertainty]")
    end = text.index("[cilc]")
    path = tmp_path / "partial.toml"
    path.write_text(text[:start] + "[uncertainty]\nnoise_deg = 0.1\n\n" + text[end:])
    s, paper = Scenario.load(path), Scenario.paper()
    assert s.noise[0] == pytest.approx(math.radians(0.1))
    assert s.noise[1] == paper.noise[1] and s.initial_error == paper.initial_error


def test_warnings_follow_the_robot():
    from tractionlab import Patient

    assert Scenario.paper().warnings and "leg.mass = 14 kg" in Scenario.paper().warnings[0]
    assert Scenario.paper().replace(robot=Patient(80.0, 1.8, "male").robot()).warnings == ()

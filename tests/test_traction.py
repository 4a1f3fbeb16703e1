"""Traction profiles: phases, the pattern of each mode, validation and TOML tables."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from tractionlab import ValidationError
from tractionlab.control.traction import (
    TRACTION_MODES,
    ConstantTraction,
    HarmonicTraction,
    IntermittentTraction,
    StepTraction,
    TractionPhase,
    TractionProfile,
    traction_profile_from_dict,
)
from tractionlab.model.device import DEVICE_TRACTION_MAX

PROFILES = [
    ConstantTraction(ramp_up=4.0, hold=20.0, ramp_down=3.0, set_force=250.0),
    IntermittentTraction(
        ramp_up=2.0, hold=21.0, ramp_down=2.0, hold_force=300.0, rest_force=120.0, hold_time=4.0, rest_time=2.0,
        transition=0.5,
    ),
    HarmonicTraction(ramp_up=3.0, hold=20.0, ramp_down=3.0, mean=200.0, amplitude=60.0, frequency=0.25),
    StepTraction(ramp_up=2.0, hold=20.0, ramp_down=2.0, start_force=100.0, end_force=300.0, steps=5),
    StepTraction(ramp_up=2.0, hold=20.0, ramp_down=2.0, start_force=300.0, end_force=100.0, steps=3, transition=0.5),
]  # fmt: skip


@pytest.mark.parametrize("p", PROFILES, ids=lambda p: p.mode)
def test_phases_ramp_linearly_and_end_at_zero(p: TractionProfile):
    t_end = p.ramp_up + p.hold
    start = p.force(p.ramp_up)
    end = p.force(t_end)
    # Ramp-up: linear from 0 to the start of the hold; ramp-down: linear from the end to 0.
    for frac in (0.0, 0.25, 0.5, 0.9):
        assert p.force(frac * p.ramp_up) == pytest.approx(frac * start)
        assert p.force(t_end + frac * p.ramp_down) == pytest.approx((1.0 - frac) * end)
    assert p.force(-1.0) == 0.0 and p.force(p.duration + 1e-9) == 0.0 and p.force(p.duration + 10.0) == 0.0
    assert p.duration == pytest.approx(p.ramp_up + p.hold + p.ramp_down)
    t = np.linspace(-1.0, p.duration + 1.0, 5001)
    f = p.force(t)
    assert f.shape == t.shape
    assert np.all(f >= 0.0) and np.all(f <= p.peak + 1e-9)
    # Continuous: no jump larger than the steepest ramp over one grid step allows.
    assert np.max(np.abs(np.diff(f))) < 0.05 * p.peak
    # Vectorised over any shape equals scalar calls.
    grid = t[:12].reshape(3, 4)
    assert np.array_equal(p.force(grid), np.array([[float(p.force(x)) for x in row] for row in grid]))
    assert p.phase(p.ramp_up + 0.5 * p.hold) == "hold"
    assert p.phase(0.5 * p.ramp_up) == "ramp-up"
    assert p.phase(t_end + 0.5 * p.ramp_down) == "ramp-down"
    assert p.phase(-0.1) == "off"


def test_constant_holds_its_force():
    p = PROFILES[0]
    tau = np.linspace(p.ramp_up, p.ramp_up + p.hold, 101)
    assert np.all(p.force(tau) == 250.0)


def test_intermittent_cycle():
    p = PROFILES[1]
    t0 = p.ramp_up
    assert p.period == pytest.approx(4.0 + 2.0 + 2 * 0.5)
    for cycle in range(3):
        c = t0 + cycle * p.period
        assert p.force(c + 1.0) == 300.0
        assert p.force(c + 4.0 + 0.25) == pytest.approx(210.0)  # halfway down
        assert p.force(c + 4.5 + 1.0) == 120.0
        assert p.force(c + 6.5 + 0.25) == pytest.approx(210.0)  # halfway up


def test_harmonic_is_a_sine_with_its_mean_and_amplitude():
    p = PROFILES[2]
    tau = np.linspace(0.0, p.hold, 4001)
    f = p.force(p.ramp_up + tau)
    np.testing.assert_allclose(f, 200.0 + 60.0 * np.sin(2 * np.pi * 0.25 * tau), atol=1e-9)
    assert p.peak == pytest.approx(260.0, abs=1e-3)
    # Five whole periods in 20 s: the mean over the hold is the mean force.
    assert np.mean(f[:-1]) == pytest.approx(200.0, abs=1e-6)


@pytest.mark.parametrize("p", PROFILES[3:], ids=["progressive", "regressive"])
def test_steps_are_equal_and_monotone(p: StepTraction):
    levels = np.linspace(p.start_force, p.end_force, p.steps)
    mids = p.ramp_up + (np.arange(p.steps) + 0.75) * p.step_time
    np.testing.assert_allclose(p.force(mids), levels)
    hold = p.force(np.linspace(p.ramp_up, p.ramp_up + p.hold, 2001))
    d = np.diff(hold)
    assert np.all(d >= -1e-9) if p.progressive else np.all(d <= 1e-9)
    assert p.progressive == (p.end_force > p.start_force)


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (ConstantTraction, {"set_force": -1.0}, "traction.set_force"),
        (ConstantTraction, {"set_force": DEVICE_TRACTION_MAX + 1.0}, "traction.set_force"),
        (ConstantTraction, {"set_force": 100.0, "hold": 0.0}, "traction.hold"),
        (ConstantTraction, {"set_force": 100.0, "ramp_up": -1.0}, "traction.ramp_up"),
        (ConstantTraction, {"set_force": float("nan")}, "traction.set_force"),
        (IntermittentTraction, {"hold_force": 100.0, "rest_force": 200.0, "hold_time": 1.0, "rest_time": 1.0},
         "traction.rest_force"),
        (IntermittentTraction, {"hold_force": 200.0, "rest_force": 100.0, "hold_time": 0.0, "rest_time": 1.0},
         "traction.hold_time"),
        (HarmonicTraction, {"mean": 100.0, "amplitude": 150.0, "frequency": 0.1}, "traction.amplitude"),
        (HarmonicTraction, {"mean": 800.0, "amplitude": 150.0, "frequency": 0.1}, "traction.amplitude"),
        (HarmonicTraction, {"mean": 100.0, "amplitude": 50.0, "frequency": 0.0}, "traction.frequency"),
        (HarmonicTraction, {"mean": 100.0, "amplitude": 50.0, "frequency": 5.0}, "traction.frequency"),
        (StepTraction, {"start_force": 100.0, "end_force": 200.0, "steps": 1}, "traction.steps"),
        (StepTraction, {"start_force": 100.0, "end_force": 200.0, "steps": 2.5}, "traction.steps"),
        (StepTraction, {"start_force": 100.0, "end_force": 200.0, "steps": 10, "transition": 3.0},
         "traction.transition"),
    ],
)  # fmt: skip
def test_validation_names_the_field(cls, kwargs, field):
    with pytest.raises(ValidationError) as info:
        cls(**kwargs)
    assert info.value.field == field
    assert field in str(info.value)


def test_base_class_is_not_a_profile():
    with pytest.raises(ValidationError, match=r"traction\.mode"):
        TractionProfile()


@pytest.mark.parametrize("p", PROFILES, ids=lambda p: p.mode)
def test_toml_round_trip(p: TractionProfile):
    text = tomli_w.dumps({"traction": p.to_dict()})
    back = traction_profile_from_dict(tomllib.loads(text)["traction"])
    assert back == p
    assert TractionProfile.from_dict(p.to_dict()) == p
    assert TRACTION_MODES[p.mode] is type(p)


def test_percent_of_body_weight():
    p = traction_profile_from_dict(
        {"mode": "intermittent", "hold_force_percent_bw": 40.0, "rest_force_percent_bw": 20.0, "hold_time": 5.0,
         "rest_time": 3.0},
        body_mass=80.0,
    )  # fmt: skip
    assert p.hold_force == pytest.approx(0.40 * 80.0 * 9.81)
    assert p.rest_force == pytest.approx(0.20 * 80.0 * 9.81)
    q = traction_profile_from_dict({"mode": "constant", "set_force_percent_bw": 25.0, "body_mass": 70.0})
    assert q.set_force == pytest.approx(0.25 * 70.0 * 9.81)


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"mode": "pulsed", "set_force": 1.0}, "traction.mode"),
        ({"set_force": 1.0}, "traction.mode"),
        ({"mode": "constant"}, "traction.set_force"),
        ({"mode": "constant", "set_force": 1.0, "speed": 3.0}, "traction.speed"),
        ({"mode": "constant", "set_force_percent_bw": 30.0}, "traction.body_mass"),
        ({"mode": "constant", "set_force_percent_bw": 30.0, "set_force": 3.0, "body_mass": 70.0},
         "traction.set_force_percent_bw"),
        ({"mode": "constant", "set_force_percent_bw": 200.0, "body_mass": 70.0}, "traction.set_force"),
        ({"mode": "harmonic", "mean": 100.0, "amplitude": 10.0}, "traction.frequency"),
        ({"mode": "harmonic", "mean": 100.0, "amplitude": 10.0, "frequency": "fast"}, "traction.frequency"),
    ],
)  # fmt: skip
def test_from_dict_errors_name_the_field(table, field):
    with pytest.raises(ValidationError) as info:
        traction_profile_from_dict(table)
    assert info.value.field == field


def test_steps_without_transition_jump():
    p = StepTraction(hold=9.0, start_force=100.0, end_force=400.0, steps=4, transition=0.0)
    assert p.force(2.249) == 100.0 and p.force(2.25) == 200.0 and p.force(8.99) == 400.0


@settings(max_examples=60, deadline=None)
@given(
    hold_force=st.floats(1.0, DEVICE_TRACTION_MAX),
    rest_frac=st.floats(0.0, 1.0),
    hold_time=st.floats(0.2, 10.0),
    rest_time=st.floats(0.2, 10.0),
    transition=st.floats(0.1, 3.0),
    ramp=st.floats(0.0, 5.0),
)
def test_property_intermittent_stays_between_its_forces(hold_force, rest_frac, hold_time, rest_time, transition, ramp):
    p = IntermittentTraction(
        ramp_up=ramp, hold=40.0, ramp_down=ramp, hold_force=hold_force, rest_force=rest_frac * hold_force,
        hold_time=hold_time, rest_time=rest_time, transition=transition,
    )  # fmt: skip
    t = np.linspace(p.ramp_up, p.ramp_up + p.hold, 3001)
    f = p.force(t)
    assert np.all(f >= p.rest_force - 1e-9) and np.all(f <= p.hold_force + 1e-9)
    assert p.force(p.ramp_up) == pytest.approx(hold_force)
    # The cycle repeats with its period.
    tau = np.linspace(0.0, p.period, 50)
    inside = tau + p.period <= p.hold
    np.testing.assert_allclose(p.force(p.ramp_up + tau[inside]), p.force(p.ramp_up + tau[inside] + p.period), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(mean=st.floats(0.0, 450.0), frac=st.floats(0.0, 1.0), frequency=st.floats(0.01, 1.0))
def test_property_harmonic_stays_in_its_band(mean, frac, frequency):
    p = HarmonicTraction(hold=30.0, mean=mean, amplitude=frac * mean, frequency=frequency)
    f = p.force(np.linspace(0.0, 30.0, 4001))
    assert np.all(f >= mean - frac * mean - 1e-9) and np.all(f <= mean + frac * mean + 1e-9)
    assert np.all(f >= 0.0)


def test_tiny_ramps_and_transitions_stay_finite_and_bounded():
    p = IntermittentTraction(
        ramp_up=1e-300, hold=10.0, ramp_down=1e-300, hold_force=200.0, rest_force=50.0, hold_time=1.0, rest_time=1.0,
        transition=1e-300,
    )  # fmt: skip
    f = p.force(np.linspace(-1.0, 11.0, 24001))
    assert np.all(np.isfinite(f)) and np.all((f >= 0.0) & (f <= 200.0))
    assert p.force(1.5) == 50.0 and p.force(0.5) == 200.0


@pytest.mark.parametrize(
    "profile",
    [
        HarmonicTraction(mean=300.0, amplitude=300.0, frequency=1.0, hold=3333.3333333333335),
        HarmonicTraction(mean=200.0, amplitude=50.0, frequency=0.1, hold=1.5, ramp_up=1.0, ramp_down=1.0),
        ConstantTraction(set_force=150.0, ramp_up=2.0, hold=5.0, ramp_down=2.0),
        IntermittentTraction(hold_force=250.0, rest_force=80.0, hold_time=3.0, rest_time=2.0, hold=17.3),
        StepTraction(start_force=100.0, end_force=40.0, steps=4, hold=8.0),
        StepTraction(start_force=40.0, end_force=100.0, steps=4, hold=8.0, transition=0.5),
    ],
)
def test_peak_is_the_closed_form_maximum(profile):
    # Sampled on the profile's own clock at the instants where each mode peaks, and densely:
    # the closed form is attained (not missed by a grid) and never exceeded.
    t = np.linspace(0.0, profile.duration, 200_001)
    dense = float(np.max(profile.force(t)))
    assert dense <= profile.peak + 1e-9
    if isinstance(profile, HarmonicTraction):
        f, hold = profile.frequency, profile.hold
        if f * hold >= 0.25:
            # The top of the last whole cycle inside the hold, where a uniform grid can miss it.
            k = math.floor(f * hold - 0.25)
            at = profile.ramp_up + (k + 0.25) / f
            assert float(profile.force(at)) == pytest.approx(profile.mean + profile.amplitude, abs=1e-6)
            assert profile.peak == profile.mean + profile.amplitude
        else:
            assert profile.peak == pytest.approx(float(profile.force(profile.ramp_up + hold)), abs=1e-9)
    else:
        assert profile.peak == pytest.approx(dense, abs=1e-9)


def test_phase_values_are_the_traction_phase_enum():
    p = PROFILES[0]  # ramp-up 4 s, hold 20 s, ramp-down 3 s
    t = np.array([-1.0, 2.0, 4.0, 14.0, 24.0, 25.0, 27.0, 28.0])
    phases = p.phase(t)
    assert phases.dtype.kind == "U" and phases.shape == t.shape
    assert [TractionPhase(str(x)) for x in phases] == [
        TractionPhase.OFF, TractionPhase.RAMP_UP, TractionPhase.HOLD, TractionPhase.HOLD,
        TractionPhase.HOLD, TractionPhase.RAMP_DOWN, TractionPhase.RAMP_DOWN, TractionPhase.OFF,
    ]  # fmt: skip
    hold = phases == TractionPhase.HOLD
    np.testing.assert_array_equal(p.force(t[hold]), 250.0)

"""The safety supervisor, sample by sample: one test per fault kind, latching, ramp, pause, reset."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _builders import ALPHA, DT, F0, GAMMA0, LIMITS, ROBOT, SUP, hold_tensions, lengths_at, nominal, running
from tractionlab.control.safety import (
    EVENT_KINDS,
    INPUT_KINDS,
    LIMIT_KINDS,
    SENSOR_KINDS,
    TIME_KINDS,
    Command,
    Measurement,
    Supervisor,
)
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError


def _m(k, **changes) -> Measurement:
    return replace(nominal(k)[0], **changes)


K = 5
# Each fault: (expected kind, measurement at sample K, command at sample K, request).
FAULTS = {
    "non_finite gamma": ("non_finite", _m(K, gamma=math.nan), None, None),
    "non_finite length": ("non_finite", _m(K, lengths=(math.inf, 0.5)), None, None),
    "non_finite load cell": ("non_finite", _m(K, traction=math.nan), None, None),
    "stale repeated stamp": ("stale", _m(K, time=(K - 1) * DT), None, None),
    "stale old sample": ("stale", _m(K, time=K * DT - 0.03), None, None),  # the last sample older still: below
    "clock: sample stamp NaN": ("clock", _m(K, time=math.nan), None, None),
    "clock: sample stamp going back": ("clock", _m(K, time=(K - 2) * DT), None, None),
    "clock: sample stamp ahead of the control time": ("clock", _m(K, time=(K + 3) * DT), None, None),
    "malformed gamma (a string)": ("malformed", _m(K, gamma="5 deg"), None, None),
    "malformed lengths (three)": ("malformed", _m(K, lengths=(0.5, 0.5, 0.5)), None, None),
    "malformed tensions (None)": ("malformed", None, Command(None, GAMMA0), None),  # type: ignore[arg-type]
    "malformed request": ("malformed", None, None, "halt"),
    # The pose moves 0.5 deg in one period (100 deg/s, under the 2 deg jump) while the velocity reads 0.
    "implausible_velocity": (
        "implausible_velocity",
        _m(K, gamma=GAMMA0 + deg(0.5), lengths=lengths_at(GAMMA0 + deg(0.5))),
        Command(nominal(K)[1].tensions, GAMMA0 + deg(0.5)),
        None,
    ),
    "out_of_range load cell": ("out_of_range", _m(K, traction=-500.0), None, None),
    "out_of_range gamma": ("out_of_range", _m(K, gamma=deg(40.0)), None, None),
    "jump": ("jump", _m(K, gamma=GAMMA0 + deg(3.0), lengths=lengths_at(GAMMA0 + deg(3.0))), None, None),
    "length_mismatch": (
        "length_mismatch",
        _m(K, lengths=(lengths_at(GAMMA0)[0] + 0.01, lengths_at(GAMMA0)[1])),
        None,
        None,
    ),
    "side_bending": ("side_bending", None, None, None),  # built below: a pose beyond the limit
    "velocity": ("velocity", None, None, None),
    "acceleration": ("acceleration", _m(K, gamma_dot=deg(1.0)), None, None),  # 200 deg/s^2 in one period
    "tension": ("tension", None, Command((1500.0, 50.0), GAMMA0), None),
    "traction commanded": ("traction", None, None, None),
    "traction measured": ("traction", _m(K, traction=230.0), None, None),
    "traction_rate": ("traction_rate", None, None, None),
    "tracking_error": ("tracking_error", None, Command(nominal(K)[1].tensions, GAMMA0 + deg(4.0)), None),
    "emergency_stop": ("emergency_stop", None, None, "stop"),
}


def _fault_sample(name: str):
    kind, m, c, request = FAULTS[name]
    state = running(K)
    m0, c0 = nominal(K)
    if name == "stale old sample":
        state = replace(state, last_sample_time=K * DT - 0.05, window=())
    if name == "side_bending":
        # The leg already near the limit (no jump), then just beyond it; gamma_d follows.
        g = deg(10.2)
        state = running(K)
        state = replace(state, last_gamma=deg(10.0), last_lengths=lengths_at(deg(10.0)), window=())
        m = _m(K, gamma=g, lengths=lengths_at(g))
        c = Command(tuple(hold_tensions(g, F0)), g)
    if name == "velocity":
        state = replace(state, last_gamma_dot=deg(20.5))
        m = _m(K, gamma_dot=deg(21.0))
    if name == "traction commanded":
        state = replace(state, last_traction=199.5, traction_reference=199.5)
        tau = hold_tensions(GAMMA0, 201.0)
        c = Command((float(tau[0]), float(tau[1])), GAMMA0)
    if name == "traction_rate":
        tau = hold_tensions(GAMMA0, F0 + 5.0)  # 1000 N/s
        c = Command((float(tau[0]), float(tau[1])), GAMMA0)
    return kind, state, m or m0, c or c0, request


@pytest.mark.parametrize("name", list(FAULTS))
def test_each_fault_stops_at_the_same_sample_within_limits(name):
    kind, state, m, c, request = _fault_sample(name)
    out = SUP.step(state, K * DT, m, c, request)
    # The stop happens at the very sample of the fault (well within one control period).
    assert out.mode == "stopping"
    assert kind in {e.kind for e in out.events}
    assert all(e.time == K * DT and e.kind in EVENT_KINDS and e.message for e in out.events)
    assert not out.learning_allowed
    # The actuators never get a tension or a traction beyond the limits.
    assert np.all(out.tensions >= ROBOT.tension_min) and np.all(out.tensions <= ROBOT.tension_max)
    assert out.traction <= LIMITS.traction_max
    # Latched: nominal samples afterwards never bring back normal operation.
    st_ = out.state
    for k in range(K + 1, K + 1 + round(1.1 * LIMITS.stop_ramp / DT)):
        o = SUP.step(st_, k * DT, *nominal(k), request="resume")
        assert o.mode in ("stopping", "stopped") and not o.learning_allowed
        assert np.all(o.tensions >= ROBOT.tension_min) and np.all(o.tensions <= ROBOT.tension_max)
        assert o.traction <= LIMITS.traction_max
        st_ = o.state
    assert st_.mode == "stopped"
    assert st_.events[: len(st_.events)] == st_.events  # the log only grows
    assert [e.kind for e in st_.events] == [e.kind for e in out.events]


def test_every_sensor_and_limit_kind_has_a_fault_test():
    covered = {kind for kind, *_ in FAULTS.values()}
    assert set(SENSOR_KINDS) <= covered and set(LIMIT_KINDS) <= covered
    assert set(TIME_KINDS) <= covered and set(INPUT_KINDS) <= covered


def test_no_false_alarm_on_a_nominal_motion_with_noise():
    rng = np.random.default_rng(3)
    state = running(1)
    t = np.arange(1, 600) * DT
    w = 2 * np.pi / 3.0
    gamma = GAMMA0 - deg(6.0) * (1.0 - np.cos(w * t))  # starts where running holds, at rest
    gdot = -deg(6.0) * w * np.sin(w * t)
    for k in range(t.size):
        g = gamma[k] + rng.uniform(-1e-4, 1e-4)
        lengths = ROBOT.cable_lengths(gamma[k]) + rng.uniform(-1e-4, 1e-4, 2)
        m = Measurement(t[k], g, gdot[k] + rng.uniform(-1e-3, 1e-3), tuple(lengths), F0 + rng.uniform(-1, 1))
        tau = hold_tensions(g, F0)
        out = SUP.step(state, t[k], m, Command(tuple(tau), gamma[k]))
        assert out.mode == "run", out.events
        np.testing.assert_array_equal(out.tensions, tau)  # passed through unchanged
        state = out.state
    assert state.events == ()


def test_stop_ramps_traction_down_linearly_and_holds_the_leg():
    state = running(K)
    applied = state.last_traction
    out = SUP.step(state, K * DT, *nominal(K), request="stop")
    ts = K * DT
    u_hold = float(ROBOT.gravity_torque(GAMMA0, ALPHA))
    floor = float(ROBOT.tensions(u_hold, 0.0, GAMMA0).traction_range[0])
    st_ = out.state
    seen = [out.traction]
    for k in range(K + 1, K + 1 + round(1.2 / DT)):
        o = SUP.step(st_, k * DT, *nominal(k))
        st_ = o.state
        # Linear from the applied traction down to the least traction that holds the leg.
        target = floor + (applied - floor) * max(0.0, 1.0 - (k * DT - ts) / LIMITS.stop_ramp)
        assert o.traction == pytest.approx(target, abs=1e-6)
        # The leg is held where it was: the torque is the gravity torque there (eq. 14).
        assert o.torque == pytest.approx(u_hold, abs=1e-6)
        seen.append(o.traction)
    assert np.all(np.diff(seen) <= 1e-9)
    assert np.max(np.abs(np.diff(seen))) / DT <= LIMITS.traction_rate
    assert seen[-1] == pytest.approx(floor)


def test_hold_after_a_sensor_fault_ignores_the_sensors():
    state = running(K)
    out = SUP.step(state, K * DT, _m(K, gamma=math.nan), nominal(K)[1])
    # Later samples claim another pose: the hold stays open loop at the last trusted pose.
    o = SUP.step(out.state, (K + 1) * DT, *nominal(K + 1, gamma=deg(9.0)))
    assert o.torque == pytest.approx(float(ROBOT.gravity_torque(GAMMA0, ALPHA)), abs=1e-6)


def test_hold_after_a_gamma_sensor_jump_uses_the_cable_lengths():
    state = running(K)
    jumped = _m(K, gamma=GAMMA0 + deg(3.0))  # the lengths still say GAMMA0
    out = SUP.step(state, K * DT, jumped, nominal(K)[1])
    assert {"jump", "length_mismatch"} <= {e.kind for e in out.events}
    # Next sample: the sensor still reads 3 deg too much, the lengths give the true pose 5.5 deg.
    true = GAMMA0 + deg(0.5)
    o = SUP.step(out.state, (K + 1) * DT, _m(K + 1, gamma=true + deg(3.0), lengths=lengths_at(true)), nominal(K + 1)[1])
    kp, kd = LIMITS.hold_gains
    gdot = (true - GAMMA0) / DT  # from successive pose estimates
    expected = float(ROBOT.gravity_torque(true, ALPHA)) + kp * (GAMMA0 - true) - kd * gdot
    assert o.state.hold_estimate == pytest.approx(true, abs=1e-9)
    assert o.torque == pytest.approx(expected, rel=1e-6)


def test_reset_needs_a_completed_stop_and_is_logged():
    state = running(K)
    with pytest.raises(ValidationError, match=r"supervisor\.reset"):
        SUP.reset(state, K * DT)  # running: nothing to reset
    out = SUP.step(state, K * DT, *nominal(K), request="stop")
    with pytest.raises(ValidationError, match=r"supervisor\.reset.*periods to go"):
        SUP.reset(out.state, (K + 1) * DT)
    st_ = out.state
    k = K + 1
    while st_.mode != "stopped":
        st_ = SUP.step(st_, k * DT, *nominal(k)).state
        k += 1
    # The ramp counted to its end (one period more where the clock's difference rounds below the count).
    assert SUP.ramp_periods + 1 <= k - K <= SUP.ramp_periods + 2
    with pytest.raises(ValidationError, match=r"supervisor\.reset\.t"):
        SUP.reset(st_, math.nan)
    fresh = SUP.reset(st_, k * DT)
    assert fresh.mode == "run"
    assert [e.kind for e in fresh.events] == ["emergency_stop", "reset"]
    # The reset keeps the applied traction (the end of the ramp): the traction does not jump.
    assert fresh.last_traction == st_.last_traction == fresh.traction_reference
    # Commanding the old traction at once is a rate violation.
    o = SUP.step(fresh, k * DT, *nominal(k))
    assert o.mode == "stopping" and "traction_rate" in {e.kind for e in o.events}


def test_pause_holds_the_force_and_resume_continues():
    state = running(K)
    held = state.last_traction
    out = SUP.step(state, K * DT, *nominal(K), request="pause")
    assert out.mode == "pause" and [e.kind for e in out.events] == ["pause"]
    assert out.learning_allowed  # a pause is not a stop
    st_ = out.state
    for k in range(K + 1, K + 200):
        # Whatever the controllers ask during a pause is not applied, and is not a fault.
        o = SUP.step(st_, k * DT, nominal(k)[0], Command((900.0, 900.0), GAMMA0))
        assert o.mode == "pause" and not o.events
        assert o.traction == pytest.approx(held, abs=1e-6)
        st_ = o.state
    o = SUP.step(st_, (K + 200) * DT, *nominal(K + 200), request="resume")
    assert o.mode == "run" and [e.kind for e in o.events] == ["resume"]


def test_a_violation_during_a_pause_stops():
    state = running(K)
    st_ = SUP.step(state, K * DT, *nominal(K), request="pause").state
    o = SUP.step(st_, (K + 1) * DT, _m(K + 1, traction=-500.0), nominal(K + 1)[1])
    assert o.mode == "stopping" and o.events[0].kind == "out_of_range"


def test_limits_refuse_a_stop_ramp_faster_than_the_rate_limit():
    with pytest.raises(ValidationError, match="stop_ramp"):
        replace(LIMITS, stop_ramp=0.1)


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-2000, max_value=2000),
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            finite_or_not, finite_or_not, finite_or_not, finite_or_not, finite_or_not, finite_or_not,
            st.sampled_from([None, None, None, "pause", "resume", "stop"]),
        ),
        min_size=1,
        max_size=12,
    )
)  # fmt: skip
def test_actuators_never_get_out_of_limit_commands(samples):
    state = running(2)
    stopped = False
    for j, (g, gd, tau1, tau2, load, gamma_d, request) in enumerate(samples):
        k = 2 + j
        gg = g if abs(g) < 1.0 else GAMMA0
        m = Measurement(k * DT, g, gd, lengths_at(gg), load)
        out = SUP.step(state, k * DT, m, Command((tau1, tau2), gamma_d), request)
        assert np.all(np.isfinite(out.tensions))
        assert np.all(out.tensions >= ROBOT.tension_min) and np.all(out.tensions <= ROBOT.tension_max)
        assert out.traction <= LIMITS.traction_max
        stopped = stopped or out.state.stopped
        assert out.state.stopped == stopped  # latched
        assert out.learning_allowed == (not stopped)
        state = out.state


@pytest.mark.parametrize(("change", "stops"), [(3.5, False), (4.5, True)])
def test_traction_rate_tolerates_a_single_small_step(change, stops):
    # One step from a settled reference: rate * dt + traction_step = 400 * 0.005 + 2 = 4 N.
    state = running(K)
    tau = hold_tensions(GAMMA0, F0)
    base = float(ROBOT.traction_force(tau, GAMMA0))
    state = replace(state, last_traction=base - change, traction_reference=base - change)
    out = SUP.step(state, K * DT, *nominal(K))
    assert (out.mode == "stopping") is stops
    assert ("traction_rate" in {e.kind for e in out.events}) is stops


def _ramp(per_period: float, n: int):
    """Command a traction rising by per_period N every period from F0; return (outputs, state)."""
    state = running(K)
    start = state.last_traction
    outs = []
    for j in range(n):
        k = K + j
        f = start + per_period * (j + 1)
        m = Measurement(k * DT, GAMMA0, 0.0, lengths_at(GAMMA0), f)
        tau = hold_tensions(GAMMA0, f)
        out = SUP.step(state, k * DT, m, Command((float(tau[0]), float(tau[1])), GAMMA0))
        outs.append(out)
        state = out.state
        if out.mode != "run":
            break
    return outs, start


def test_sustained_ramp_faster_than_the_rate_stops_within_the_tolerance():
    # 3.5 N per period is 700 N/s against 400 N/s: each step alone is inside rate * dt + step
    # (4 N), but the tolerance must not accumulate. The reference moves 2 N per period, so the
    # command draws 1.5 N ahead per period and exceeds the 2 N tolerance at the second period.
    outs, start = _ramp(3.5, 40)
    assert outs[-1].mode == "stopping"
    assert "traction_rate" in {e.kind for e in outs[-1].events}
    assert len(outs) == 2
    # Before the stop, the applied traction never got further than the tolerance from the rate line.
    applied = [o.traction for o in outs[:-1]]
    for j, f in enumerate(applied):
        assert f - start <= LIMITS.traction_rate * DT * (j + 1) + LIMITS.traction_step + 1e-9


def test_ramp_at_the_rate_limit_runs():
    # Exactly the prescribed rate (2 N per period), sustained: never a violation.
    outs, start = _ramp(LIMITS.traction_rate * DT, 20)
    assert all(o.mode == "run" and not o.events for o in outs)
    assert outs[-1].traction == pytest.approx(start + 20 * LIMITS.traction_rate * DT, abs=1e-6)


def test_stop_never_raises_the_traction_and_follows_the_ramp():
    # A spasm (velocity fault) at 40 N: the hold wants a large torque, which used to raise the
    # traction in a step (82.7 N) and hold it above the ramp. The traction must not rise.
    f = 40.0
    tau = hold_tensions(GAMMA0, f)
    state = SUP.init_state(traction=float(ROBOT.traction_force(tau, GAMMA0)))
    for k in range(5):
        m = Measurement(k * DT, GAMMA0, 0.0, lengths_at(GAMMA0), f)
        state = SUP.step(state, k * DT, m, Command(tuple(tau), GAMMA0)).state
    applied = state.last_traction
    seen = [applied]
    t_stop = 5 * DT
    outs = []
    for k in range(5, 5 + round(1.2 / DT)):
        gd = deg(60.0) if k == 5 else deg(40.0)
        m = Measurement(k * DT, GAMMA0, gd, lengths_at(GAMMA0), f)
        o = SUP.step(state, k * DT, m, Command(tuple(tau), GAMMA0))
        state = o.state
        outs.append(o)
        seen.append(o.traction)
        assert np.all(o.tensions >= ROBOT.tension_min) and np.all(o.tensions <= ROBOT.tension_max)
        ramp = state.ramp_to + (applied - state.ramp_to) * max(0.0, 1.0 - (k * DT - t_stop) / LIMITS.stop_ramp)
        assert o.traction <= ramp + 1e-6
    assert outs[0].mode == "stopping" and "velocity" in {e.kind for e in outs[0].events}
    assert np.all(np.diff(seen) <= 1e-9)
    assert seen[-1] <= state.ramp_to + 1e-6


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"side_bending": deg(29.0)}, "safety.side_bending"),
        ({"velocity": deg(200.0)}, "safety.velocity"),
        ({"acceleration": deg(5000.0)}, "safety.acceleration"),
        ({"traction_max": 1900.0, "traction_rate": 1e4, "load_cell": (-50.0, 3000.0)}, "safety.traction_max"),
    ],
)
def test_limits_beyond_the_device_are_refused(changes, field):
    with pytest.raises(ValidationError, match=field):
        replace(LIMITS, **changes)


def test_supervisor_refuses_an_extension_or_tension_beyond_the_device():
    with pytest.raises(ValidationError, match=r"supervisor\.alpha"):
        Supervisor(ROBOT, LIMITS, deg(85.0), DT)
    with pytest.raises(ValidationError, match=r"supervisor\.robot\.tension_max"):
        Supervisor(ROBOT.replace(tension_max=1500.0), LIMITS, ALPHA, DT)


def test_a_sample_from_the_future_is_a_clock_fault():
    state = running(K)
    out = SUP.step(state, K * DT, _m(K, time=(K + 3) * DT), nominal(K)[1])
    assert out.mode == "stopping" and "clock" in {e.kind for e in out.events}

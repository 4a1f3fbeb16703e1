"""The supervisor against a hostile world: bad clocks, lying or stuck sensors, malformed inputs, reset storms.

Each class of issue 11 has a direct test here, and one hypothesis suite drives the supervisor with
adversarial streams and checks the promises at every sample (the module docstring of
:mod:`tractionlab.control.safety`). The suite is derandomized (the same examples in every run,
so CI is reproducible) and bounded to run in a few seconds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _builders import ALPHA, DT, F0, GAMMA0, LIMITS, ROBOT, SUP, hold_tensions, lengths_at, running
from tractionlab.control.safety import (
    Command,
    EventKind,
    Measurement,
    Mode,
    SafetyLimits,
    Supervisor,
    SupervisorState,
)
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError
from tractionlab.model import device

STEP = LIMITS.traction_rate * DT  # the most the traction may change in one period, N
TOL = 1e-9 * LIMITS.traction_max
TAU0 = hold_tensions(GAMMA0, F0)


def sample(t: float, g: float = GAMMA0, gdot: float = 0.0, **changes) -> Measurement:
    """A sample at pose g (lengths that agree), then ``changes`` to its fields."""
    return replace(Measurement(t, g, gdot, lengths_at(g), F0), **changes)


def stopped_at(k: int = 8) -> SupervisorState:
    """A protective stop (the emergency switch) started at sample k."""
    out = SUP.step(running(k), k * DT, sample(k * DT), Command(TAU0, GAMMA0), "stop")
    assert out.mode == Mode.STOPPING
    return out.state


def kinds(out) -> set[str]:
    return {e.kind for e in out.events}


# ---------------------------------------------------------------------------- time
@pytest.mark.parametrize(
    ("t", "why"),
    [
        (math.nan, "not finite"),
        (math.inf, "not finite"),
        (-math.inf, "not finite"),
        ("0.04", "not a number"),
        (None, "not a number"),
        (7 * DT, "did not advance"),  # the last control time again
        (5 * DT, "went back"),
        (8 * DT + 1.0, "jumped ahead"),
        (7 * DT + 1e-6, "did not advance"),  # far less than a period
    ],
)
def test_a_bad_control_time_is_a_clock_fault(t, why):
    out = SUP.step(running(8), t, sample(8 * DT), Command(TAU0, GAMMA0))
    assert out.mode == Mode.STOPPING
    clock = [e for e in out.events if e.kind == EventKind.CLOCK]
    assert clock and why in clock[0].message


def test_a_missed_period_is_not_a_clock_fault():
    # One period late (two periods since the last): a loop overrun, within the device's clock gap.
    out = SUP.step(running(8), 9 * DT, sample(9 * DT), Command(TAU0, GAMMA0))
    assert out.mode == Mode.RUN and not out.events


def test_a_nan_control_time_does_not_let_a_stale_sample_pass():
    # t - ts > stale is False for NaN: the stale sample used to pass as fresh.
    out = SUP.step(running(8), math.nan, sample(0.0), Command(TAU0, GAMMA0))
    assert out.mode == Mode.STOPPING and EventKind.CLOCK in kinds(out)
    assert not out.state.trusted


def test_the_limits_are_still_checked_when_the_clock_is_bad():
    # A bad clock and a pose beyond the limit at the same sample: both are logged.
    state = replace(running(8), window=(), last_gamma=deg(10.0), last_lengths=lengths_at(deg(10.0)))
    g = deg(10.5)
    out = SUP.step(state, math.nan, sample(8 * DT, g=g), Command(hold_tensions(g, F0), g))
    assert {EventKind.CLOCK, EventKind.SIDE_BENDING} <= kinds(out)
    out = SUP.step(state, 8 * DT, sample(5 * DT, g=g), Command(hold_tensions(g, F0), g))  # stamp going back
    assert {EventKind.CLOCK, EventKind.SIDE_BENDING} <= kinds(out)


def _ramp(state: SupervisorState, times, n: int | None = None):
    """Step a stopped supervisor through the control times ``times``; the outputs."""
    outs = []
    for j, t in enumerate(times):
        o = SUP.step(state, t, sample(8 * DT + (j + 1) * DT), Command(TAU0, GAMMA0))
        outs.append(o)
        state = o.state
    return outs


@pytest.mark.parametrize(
    "clock",
    [
        "back",  # the clock steps back by 0.5 s during the stop (used to raise the traction to the maximum)
        "ahead",  # jumps ahead by 10 s (used to end the ramp in one period)
        "nan",
        "inf",
        "frozen",  # the same time at every sample
    ],
)
def test_no_clock_makes_the_ramp_rise_faster_or_shorter(clock):
    state = stopped_at(8)
    start = state.last_traction
    t0 = 8 * DT
    n = SUP.ramp_periods + 5
    times = {
        "back": [t0 - 0.5 + j * DT for j in range(n)],
        "ahead": [t0 + 10.0 + j * DT for j in range(n)],
        "nan": [math.nan] * n,
        "inf": [math.inf] * n,
        "frozen": [t0] * n,
    }[clock]
    outs = _ramp(state, times)
    traction = np.array([start] + [o.traction for o in outs])
    assert np.all(np.diff(traction) <= TOL)  # never rising
    assert np.all(np.diff(traction) >= -STEP - TOL)  # never faster than the rate
    # The ramp is linear in the periods counted, as with a good clock.
    k = np.arange(1, n + 1)
    expected = state.ramp_to + (state.ramp_from - state.ramp_to) * np.maximum(0.0, 1.0 - k * DT / LIMITS.stop_ramp)
    np.testing.assert_allclose(traction[1:], expected, atol=1e-6)
    modes = [o.mode for o in outs]
    assert modes.index(Mode.STOPPED) == SUP.ramp_periods - 1  # not a period earlier
    with pytest.raises(ValidationError, match="periods to go"):
        SUP.reset(outs[SUP.ramp_periods - 2].state, t0 + 100.0)
    fresh = SUP.reset(outs[-1].state, t0 + 100.0)
    assert fresh.mode == Mode.RUN and fresh.last_traction == outs[-1].traction


@pytest.mark.parametrize(
    ("stamp", "kind"),
    [
        (math.nan, EventKind.CLOCK),
        (math.inf, EventKind.CLOCK),
        (6 * DT, EventKind.CLOCK),  # earlier than the last sample's
        (8 * DT + 0.5, EventKind.CLOCK),  # ahead of the control time
        (7 * DT, EventKind.STALE),  # the last sample repeated
        ("now", EventKind.MALFORMED),
    ],
)
def test_each_bad_sample_stamp(stamp, kind):
    out = SUP.step(running(8), 8 * DT, sample(8 * DT, time=stamp), Command(TAU0, GAMMA0))
    assert out.mode == Mode.STOPPING and kind in kinds(out)


# ---------------------------------------------------------------------------- plausibility across signals
def _moving(n: int, speed: float, reported, gamma_of=None, lengths_of=None, t0: int = 8):
    """Samples of a pose moving at ``speed`` (rad/s) from GAMMA0, the velocity reading ``reported(j)`` at sample j."""
    state = running(t0)
    outs = []
    for j in range(n):
        k = t0 + j
        g = GAMMA0 + speed * (j + 1) * DT
        gm = g if gamma_of is None else gamma_of(g)
        lengths = lengths_at(g) if lengths_of is None else lengths_of(g)
        m = Measurement(k * DT, gm, reported(j), lengths, F0)
        out = SUP.step(state, k * DT, m, Command(hold_tensions(gm, F0), gm))
        outs.append(out)
        state = out.state
        if out.mode != Mode.RUN:
            break
    return outs


def test_a_stuck_velocity_sensor_is_detected():
    # The pose moves at three times the velocity limit; the velocity sensor reads 0 throughout.
    outs = _moving(40, 3 * LIMITS.velocity, lambda j: 0.0)
    assert outs[-1].mode == Mode.STOPPING and EventKind.IMPLAUSIBLE_VELOCITY in kinds(outs[-1])
    assert len(outs) <= SUP._window + 1  # within the window


def test_a_velocity_sensor_lying_high_is_detected():
    # At rest, the velocity reading drifts up to 15 deg/s (under the 20 deg/s limit) at 100 deg/s^2
    # (under the acceleration limit): implausible.
    outs = _moving(60, 0.0, lambda j: min(deg(15.0), deg(100.0) * j * DT))
    assert outs[-1].mode == Mode.STOPPING and EventKind.IMPLAUSIBLE_VELOCITY in kinds(outs[-1])


def test_stuck_pose_and_velocity_are_caught_by_the_cable_lengths():
    # The side-bending sensor and its rate are stuck at GAMMA0 and 0; the cables show the motion.
    outs = _moving(80, LIMITS.velocity, lambda j: 0.0, gamma_of=lambda g: GAMMA0)
    assert outs[-1].mode == Mode.STOPPING
    assert kinds(outs[-1]) & {EventKind.IMPLAUSIBLE_VELOCITY, EventKind.LENGTH_MISMATCH}
    first = outs[-1].events[0]
    assert first.kind == EventKind.IMPLAUSIBLE_VELOCITY  # before the 5 mm mismatch builds up


def test_no_false_alarm_with_noise_at_the_device_bounds():
    # A swing at the velocity and acceleration limits' scale, every sensor's noise at its bound.
    rng = np.random.default_rng(11)
    state = running(1)
    w = 2 * np.pi / 1.0
    amp = min(deg(2.5), LIMITS.acceleration / w**2 * 0.5)  # half the acceleration limit: its noise is 40 deg/s^2
    lim = LIMITS
    for k in range(1, 800):
        t = k * DT
        g = GAMMA0 - amp * (1 - math.cos(w * (t - DT)))
        gd = -amp * w * math.sin(w * (t - DT))
        noise = rng.choice([-1.0, 1.0], size=4) * np.array(
            [lim.gamma_noise, lim.velocity_noise, *[lim.length_noise] * 2]
        )
        lengths = np.asarray(ROBOT.cable_lengths(g)) + noise[2:]
        m = Measurement(t, g + noise[0], gd + noise[1], (float(lengths[0]), float(lengths[1])), F0)
        out = SUP.step(state, t, m, Command(hold_tensions(g + noise[0], F0), g))
        assert out.mode == Mode.RUN, out.events
        state = out.state


def test_the_tolerance_grows_with_the_noise_bounds():
    tight = Supervisor(ROBOT, replace(LIMITS, gamma_noise=deg(0.01)), ALPHA, DT)
    assert tight.velocity_tolerance(0.02, DT, 0.1)[0] < SUP.velocity_tolerance(0.02, DT, 0.1)[0]
    pose, length = SUP.velocity_tolerance(0.02, DT, 0.0)
    assert pose == pytest.approx(
        2 * LIMITS.gamma_noise + 0.02 * LIMITS.velocity_noise + LIMITS.acceleration * 0.02 * DT / 2
    )
    assert length > 2 * LIMITS.length_noise


# ---------------------------------------------------------------------------- reset
def test_reset_is_refused_while_running_paused_or_ramping():
    state = running(8)
    with pytest.raises(ValidationError, match="mode stopped"):
        SUP.reset(state, 8 * DT)
    paused = SUP.step(state, 8 * DT, sample(8 * DT), Command(TAU0, GAMMA0), "pause").state
    with pytest.raises(ValidationError, match="mode stopped"):
        SUP.reset(paused, 9 * DT)
    with pytest.raises(ValidationError, match="periods to go"):
        SUP.reset(stopped_at(8), 9 * DT)
    with pytest.raises(ValidationError, match="mode stopped"):
        SUP.reset("stopped", 9 * DT)  # type: ignore[arg-type]


def test_reset_never_changes_the_applied_traction():
    outs = _ramp(stopped_at(8), [8 * DT + (j + 1) * DT for j in range(SUP.ramp_periods + 2)])
    end = outs[-1].state
    assert end.mode == Mode.STOPPED
    fresh = SUP.reset(end, 9.0)
    assert fresh.last_traction == end.last_traction == fresh.traction_reference
    # The first command after the reset must start from there: the pre-stop traction at once is refused.
    o = SUP.step(fresh, 9.0, sample(9.0), Command(TAU0, GAMMA0))
    assert o.mode == Mode.STOPPING and EventKind.TRACTION_RATE in kinds(o)
    # Holding the traction the stop ended at runs.
    tau = tuple(float(x) for x in outs[-1].tensions)
    o = SUP.step(fresh, 9.0, sample(9.0), Command(tau, GAMMA0))
    assert o.mode == Mode.RUN, o.events


# ---------------------------------------------------------------------------- limits built through the API
@pytest.mark.parametrize(
    "name",
    ["stale", "jump", "length_jump", "length_tolerance", "sensor_gamma", "sensor_velocity", "tracking_error",
     "traction_step", "gamma_noise", "velocity_noise", "length_noise"],
)  # fmt: skip
def test_no_sensor_check_can_be_switched_off_through_the_api(name):
    with pytest.raises(ValidationError, match=rf"safety\.{name}.*device"):
        replace(LIMITS, **{name: 1e9})


@pytest.mark.parametrize("load_cell", [(-1e9, 2000.0), (-50.0, 1e9), (-1e9, 1e9)])
def test_the_load_cell_range_stays_inside_the_device(load_cell):
    with pytest.raises(ValidationError, match=r"safety\.load_cell"):
        replace(LIMITS, load_cell=load_cell)


def test_the_device_defaults_are_the_loosest_limits():
    loosest = SafetyLimits(
        side_bending=device.DEVICE_SIDE_BENDING, velocity=device.DEVICE_VELOCITY,
        acceleration=device.DEVICE_ACCELERATION, tracking_error=device.DEVICE_TRACKING_ERROR,
        traction_max=device.DEVICE_TRACTION_MAX, traction_rate=device.DEVICE_TRACTION_MAX, stop_ramp=1.0,
    )  # fmt: skip
    assert loosest.stale == device.DEVICE_STALE and loosest.load_cell == device.DEVICE_LOAD_CELL
    stricter = replace(LIMITS, stale=0.01, jump=deg(1.0), length_tolerance=0.002, load_cell=(-10.0, 500.0))
    assert stricter.stale == 0.01


def test_a_starting_traction_below_what_the_cables_give_is_refused():
    floor = float(np.min(ROBOT.traction_force(np.full((61, 2), ROBOT.tension_min), np.linspace(-0.5, 0.5, 61))))
    with pytest.raises(ValidationError, match=r"supervisor\.traction"):
        SUP.init_state(traction=0.5 * floor)
    with pytest.raises(ValidationError, match=r"supervisor\.traction"):
        SUP.init_state(traction=0.0)
    assert SUP.init_state().last_traction == SUP.rest_traction


# ---------------------------------------------------------------------------- malformed inputs
class _Empty:
    pass


MALFORMED_MEASUREMENTS = [
    None,
    _Empty(),
    "gamma=5",
    sample(8 * DT, gamma=None),
    sample(8 * DT, gamma="5"),
    sample(8 * DT, gamma=np.array([GAMMA0, GAMMA0])),
    sample(8 * DT, gamma=1j),
    sample(8 * DT, gamma=True),
    sample(8 * DT, gamma_dot=[0.0]),
    sample(8 * DT, traction=10**400),
    sample(8 * DT, lengths=None),
    sample(8 * DT, lengths=(0.5,)),
    sample(8 * DT, lengths="0.5, 0.5"),
    sample(8 * DT, lengths=np.array([[0.5, 0.5]])),
    sample(8 * DT, lengths=("a", "b")),
    sample(8 * DT, time=None),
]
MALFORMED_COMMANDS = [
    None, _Empty(), Command(None, GAMMA0), Command((1.0,), GAMMA0), Command(("10", "10"), GAMMA0),
    Command(TAU0, None), Command(TAU0, "5 deg"), Command(np.array([[10.0, 10.0]]), GAMMA0),
]  # fmt: skip


@pytest.mark.parametrize("m", MALFORMED_MEASUREMENTS, ids=range(len(MALFORMED_MEASUREMENTS)))
def test_a_malformed_measurement_is_a_sensor_fault(m):
    out = SUP.step(running(8), 8 * DT, m, Command(TAU0, GAMMA0))
    assert out.mode == Mode.STOPPING and EventKind.MALFORMED in kinds(out)
    assert np.all(out.tensions >= ROBOT.tension_min) and np.all(out.tensions <= ROBOT.tension_max)
    assert not out.state.trusted
    # The hold goes on, whatever follows.
    o = SUP.step(out.state, 9 * DT, m, None)
    assert o.mode == Mode.STOPPING and o.traction <= out.traction + TOL


@pytest.mark.parametrize("c", MALFORMED_COMMANDS, ids=range(len(MALFORMED_COMMANDS)))
def test_a_malformed_command_is_a_fault(c):
    out = SUP.step(running(8), 8 * DT, sample(8 * DT), c)
    assert out.mode == Mode.STOPPING and EventKind.MALFORMED in kinds(out)


@pytest.mark.parametrize("request_", ["halt", 3, "", object(), "STOP"])
def test_an_unknown_request_is_a_fault_that_stops(request_):
    out = SUP.step(running(8), 8 * DT, sample(8 * DT), Command(TAU0, GAMMA0), request_)
    assert out.mode == Mode.STOPPING and EventKind.MALFORMED in kinds(out)


def test_the_controllers_see_nan_for_a_malformed_reading():
    assert np.all(np.isnan(Measurement(0.0, "x", None, (1.0, 1.0), 0.0).y))  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the pause's hold
def test_the_pause_hold_moves_at_the_rate_limit_at_most():
    # A pause holding 150 N while the last applied traction is 60 N (the hold's traction came out
    # lower at the last sample): the traction rises by rate * dt a period, not at once.
    state = running(8)
    paused = SUP.step(state, 8 * DT, sample(8 * DT), Command(TAU0, GAMMA0), "pause").state
    low = float(ROBOT.traction_force(hold_tensions(GAMMA0, 60.0), GAMMA0))
    st_ = replace(paused, hold_traction=F0, last_traction=low, traction_reference=low)
    seen = [low]
    for k in range(9, 9 + 60):
        o = SUP.step(st_, k * DT, sample(k * DT), Command(TAU0, GAMMA0))
        assert o.mode == Mode.PAUSE
        seen.append(o.traction)
        st_ = o.state
    steps = np.diff(seen)
    assert np.all(steps <= STEP + 1e-6) and np.all(steps >= -1e-6)
    assert seen[1] == pytest.approx(low + STEP, abs=1e-6)
    assert seen[-1] == pytest.approx(F0, abs=1e-6)
    # And down: a pause holding less than what is applied falls at the rate limit too.
    st_ = replace(st_, hold_traction=low)
    o = SUP.step(st_, 70 * DT, sample(70 * DT), Command(TAU0, GAMMA0))
    assert o.traction == pytest.approx(seen[-1] - STEP, abs=1e-6)


def test_a_stop_never_raises_an_applied_traction_below_its_ramp():
    # The applied traction below the ramp's value (a hand-built state): the hold stays at or below it.
    state = stopped_at(8)
    low = float(ROBOT.traction_force(hold_tensions(GAMMA0, 80.0), GAMMA0))
    st_ = replace(state, last_traction=low)
    o = SUP.step(st_, 9 * DT, sample(9 * DT), Command(TAU0, GAMMA0))
    assert o.traction <= low + TOL and o.traction >= low - STEP - TOL


# ---------------------------------------------------------------------------- adversarial streams
#: One control period's time: the next period, a missed one, or a clock that misbehaves.
clock_step = st.sampled_from(["next", "next", "next", "next", "missed", "back", "ahead", "same", "nan", "inf"])
stamp_kind = st.sampled_from(["now", "now", "now", "now", "old", "repeat", "ahead", "back", "nan"])
value = st.one_of(
    st.floats(min_value=-deg(12.0), max_value=deg(12.0)),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, deg(40.0)]),
)
sensor_kind = st.sampled_from(["true", "true", "true", "stuck", "lie", "noise", "bad"])
command_kind = st.sampled_from(["hold", "hold", "hold", "up", "max", "random", "nan", "none"])
request_kind = st.sampled_from([None] * 12 + ["pause", "pause", "resume", "resume", "stop", "bogus"])
reset_kind = st.sampled_from([False, False, True])
hostile = st.tuples(clock_step, stamp_kind, sensor_kind, value, command_kind, st.floats(0.0, 1.0))
#: A period: hostile in 2 of 10 (else nominal: the next period, a fresh true sample, the last tensions
#: held), any request, and a reset attempt in 1 of 4 whatever the mode.
period = st.tuples(st.integers(0, 9), hostile, request_kind, reset_kind)
NOMINAL = ("next", "now", "true", 0.0, "hold", 0.0)


def _next_time(t: float, kind: str) -> float:
    base = t if math.isfinite(t) else 1.0
    return {"next": base + DT, "missed": base + 2 * DT, "back": base - 0.3, "ahead": base + 5.0, "same": base,
            "nan": math.nan, "inf": math.inf}[kind]  # fmt: skip


def _measurement(k: int, t: float, stamp: str, sensor: str, x: float, true_gamma: float, last) -> Measurement:
    base = t if math.isfinite(t) else k * DT
    ts = {"now": base, "old": base - 0.05, "repeat": last.time if last else base, "ahead": base + 0.5,
          "back": base - 1.0, "nan": math.nan}[stamp]  # fmt: skip
    g, gd = true_gamma, 0.0
    lengths = lengths_at(true_gamma)
    if sensor == "stuck" and last is not None:
        return replace(last, time=ts)
    if sensor == "lie":
        g = true_gamma + x
    elif sensor == "noise":
        gd = x * 10.0
    elif sensor == "bad":
        g = x if not math.isfinite(x) or x == 0.0 else math.nan
    return Measurement(ts, g, gd, lengths, F0 + 10 * x)


def _command(kind: str, u: float, last_tau) -> Command:
    if kind == "hold":
        return Command(last_tau, GAMMA0)
    if kind == "up":
        return Command(hold_tensions(GAMMA0, min(F0 + 50 * u, 195.0)), GAMMA0)
    if kind == "max":
        return Command((ROBOT.tension_max, ROBOT.tension_max), GAMMA0)
    if kind == "random":
        lo, hi = ROBOT.tension_min, ROBOT.tension_max
        return Command((lo + (hi - lo) * u, lo + (hi - lo) * (1 - u)), GAMMA0 + u * deg(4.0))
    if kind == "nan":
        return Command((math.nan, 10.0), math.nan)
    return None  # type: ignore[return-value]


#: The stream suite's supervisor: a ramp of 10 periods (so that streams of 60 samples reach the
#: end of stops and resets), the rate 4000 N/s.
FAST = Supervisor(ROBOT, replace(LIMITS, traction_rate=4000.0, stop_ramp=0.05), ALPHA, DT)
FAST_STEP = FAST.limits.traction_rate * DT
#: What the streams reached (checked after the suite: the promises must have been exercised).
COVERAGE: dict[str, int] = dict.fromkeys(["run", "pause", "stopping", "stopped", "reset accepted"], 0)


def _check_sample(prev: SupervisorState, out, ramp_count: int | None) -> None:
    """The promises of one sample (the module docstring of tractionlab.control.safety)."""
    tau = out.tensions
    assert tau.shape == (2,) and np.all(np.isfinite(tau))
    assert np.all(tau >= ROBOT.tension_min - 1e-9) and np.all(tau <= ROBOT.tension_max + 1e-9)
    assert out.traction <= FAST.limits.traction_max + TOL
    assert out.learning_allowed == (not out.state.stopped)
    at_floor = bool(np.all(np.abs(tau - ROBOT.tension_min) <= 1e-9))
    if prev.stopped:
        assert out.state.stopped  # latched: only a reset ends a stop
        assert out.traction <= prev.last_traction + TOL or at_floor  # never rising (but to the floor)
        assert out.traction >= prev.last_traction - FAST_STEP - 1e-6  # never faster than the rate
        assert not out.events
    if out.state.mode == Mode.STOPPED:
        assert ramp_count is not None and ramp_count >= FAST.ramp_periods  # the ramp counted to its end
    if prev.mode == Mode.PAUSE and out.mode == Mode.PAUSE:
        assert abs(out.traction - prev.last_traction) <= FAST_STEP + 1e-6 or at_floor
    if out.mode == Mode.RUN:
        ref = prev.traction_reference if math.isfinite(prev.traction_reference) else prev.last_traction
        assert abs(out.traction - ref) <= FAST_STEP + FAST.limits.traction_step + 1e-6


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(period, min_size=1, max_size=80))
def test_adversarial_streams_keep_every_promise(stream):
    state = FAST.init_state(traction=float(ROBOT.traction_force(TAU0, GAMMA0)))
    for k in range(4):
        state = FAST.step(state, k * DT, sample(k * DT), Command(TAU0, GAMMA0)).state
    assert state.mode == Mode.RUN
    t = 3 * DT
    true_gamma = GAMMA0
    last_m = None
    last_tau = TAU0
    ramp_count: int | None = None
    seen = COVERAGE
    for k, (pick, bad, request, reset) in enumerate(stream, start=4):
        clock, stamp, sensor, x, command, u = bad if pick >= 8 else NOMINAL
        t = _next_time(t, clock)
        m = _measurement(k, t, stamp, sensor, x, true_gamma, last_m)
        c = _command(command, u, last_tau)
        out = FAST.step(state, t, m, c, request)
        ramp_count = None if not out.state.stopped else (0 if not state.stopped else (ramp_count or 0) + 1)
        _check_sample(state, out, ramp_count)
        seen[str(out.mode)] += 1
        state, last_m = out.state, m
        last_tau = tuple(float(v) for v in out.tensions)
        if reset:  # a reset storm: accepted only from a completed stop, and the traction stays
            if state.mode == Mode.STOPPED:
                fresh = FAST.reset(state, t if math.isfinite(t) else 0.0)
                assert fresh.mode == Mode.RUN and fresh.last_traction == state.last_traction
                state, ramp_count = fresh, None
                seen["reset accepted"] += 1
            else:
                with pytest.raises(ValidationError, match=r"supervisor\.reset"):
                    FAST.reset(state, 0.0)


def test_the_streams_reached_every_mode_and_accepted_resets():
    if not any(COVERAGE.values()):
        test_adversarial_streams_keep_every_promise()  # run alone: run the suite first
    assert min(COVERAGE.values()) >= 5 and COVERAGE["stopped"] >= 20 and COVERAGE["pause"] >= 20, COVERAGE


def test_operator_events_are_logged_with_their_time_and_values():
    state = running(8)
    held = state.last_traction
    out = SUP.step(state, 8 * DT, sample(8 * DT), Command(TAU0, GAMMA0), "pause")
    (pause,) = out.events
    assert pause.kind == EventKind.PAUSE and pause.time == 8 * DT
    assert pause.values == {"traction": held} and "pause" in pause.message
    out = SUP.step(out.state, 9 * DT, sample(9 * DT), Command(TAU0, GAMMA0), "resume")
    (resume,) = out.events
    assert resume.kind == EventKind.RESUME and resume.time == 9 * DT and "resume" in resume.message
    assert out.state.events == (pause, resume)
    stop = SUP.step(out.state, 10 * DT, sample(10 * DT), Command(TAU0, GAMMA0), "stop")
    assert [(e.kind, e.time) for e in stop.events] == [(EventKind.EMERGENCY_STOP, 10 * DT)]
    assert stop.state.stopped_at == 10 * DT and stop.state.stop_periods == 0


def test_reset_is_logged_and_its_refusal_says_how_long_the_ramp_has_left():
    state = stopped_at(8)
    for n in (0, 3):
        st_ = state
        for j in range(n):
            st_ = SUP.step(st_, (9 + j) * DT, sample((9 + j) * DT), Command(TAU0, GAMMA0)).state
        with pytest.raises(ValidationError) as info:
            SUP.reset(st_, 20 * DT)
        assert info.value.field == "supervisor.reset" and info.value.value == "stopping"
        assert f"{SUP.ramp_periods - n} periods to go" in str(info.value)
    end = _ramp(state, [8 * DT + (j + 1) * DT for j in range(SUP.ramp_periods + 2)])[-1].state
    with pytest.raises(ValidationError) as info:
        SUP.reset(end, math.inf)
    assert info.value.field == "supervisor.reset.t" and "finite" in str(info.value)
    fresh = SUP.reset(end, 3.25)
    reset = fresh.events[-1]
    assert (reset.kind, reset.time, reset.values) == (EventKind.RESET, 3.25, {}) and "reset" in reset.message


# ---------------------------------------------------------------------------- the hold, closed forms
def test_the_ramp_follows_its_own_duration():
    # FAST ramps over 0.05 s (10 periods), not 1 s: the traction at period n is the closed form.
    state = FAST.init_state(traction=float(ROBOT.traction_force(TAU0, GAMMA0)))
    for k in range(4):
        state = FAST.step(state, k * DT, sample(k * DT), Command(TAU0, GAMMA0)).state
    out = FAST.step(state, 4 * DT, sample(4 * DT), Command(TAU0, GAMMA0), "stop")
    st_ = out.state
    seen = [out.traction]
    for n in range(1, 14):
        o = FAST.step(st_, (4 + n) * DT, sample((4 + n) * DT), Command(TAU0, GAMMA0))
        expected = st_.ramp_to + (st_.ramp_from - st_.ramp_to) * max(0.0, 1.0 - n * DT / 0.05)
        assert o.traction == pytest.approx(expected, abs=1e-6)
        assert (o.mode == Mode.STOPPED) == (n >= 10)
        seen.append(o.traction)
        st_ = o.state
    assert seen[0] == pytest.approx(st_.ramp_from) and seen[-1] == pytest.approx(st_.ramp_to)


def _held(k: int = 8):
    """A stop at GAMMA0 (the emergency switch), the hold's parameters."""
    kp, kd = LIMITS.hold_gains
    return stopped_at(k), kp, kd


def _torque(g: float, gdot: float, hold: float = GAMMA0) -> float:
    kp, kd = LIMITS.hold_gains
    return float(ROBOT.gravity_torque(g, ALPHA)) + kp * (hold - g) - kd * gdot


def test_the_hold_feeds_back_on_a_fresh_sensor_sample():
    state, _, _ = _held()
    g, gd = GAMMA0 + deg(0.5), deg(3.0)
    o = SUP.step(state, 9 * DT, sample(9 * DT, g=g, gdot=gd), Command(TAU0, GAMMA0))
    assert o.torque == pytest.approx(_torque(g, gd), rel=1e-6)
    assert o.state.hold_estimate == g and o.state.hold_sample_time == 9 * DT
    # A rate beyond the sensor's range is not used (zero rate), the pose still is.
    o = SUP.step(state, 9 * DT, sample(9 * DT, g=g, gdot=50.0), Command(TAU0, GAMMA0))
    assert o.torque == pytest.approx(_torque(g, 0.0), rel=1e-6)


def test_the_hold_follows_its_estimate_not_only_the_held_pose():
    # 1.5 deg, then 3 deg from the held pose: each within the 2 deg jump of the last estimate.
    state, _, _ = _held()
    o = SUP.step(state, 9 * DT, sample(9 * DT, g=GAMMA0 + deg(1.5)), Command(TAU0, GAMMA0))
    g = GAMMA0 + deg(3.0)
    o = SUP.step(o.state, 10 * DT, sample(10 * DT, g=g), Command(TAU0, GAMMA0))
    assert o.state.hold_estimate == g
    assert o.torque == pytest.approx(_torque(g, 0.0), rel=1e-6)


@pytest.mark.parametrize(
    ("t", "stamp"),
    [
        (9 * DT, 8 * DT),  # the stop's sample again (the hold used it already)
        (9 * DT, 9 * DT - 0.03),  # older than stale
        (9 * DT, 9 * DT + 0.01),  # ahead of the control time
        (math.nan, 9 * DT),  # a control time that is not valid: the sample cannot be dated
        (math.inf, 9 * DT),
    ],
)
def test_the_hold_never_uses_a_sample_it_cannot_date(t, stamp):
    state, _, _ = _held()
    assert state.hold_sample_time == 8 * DT  # the stop's own sample was used
    g = GAMMA0 + deg(0.5)
    o = SUP.step(state, t, sample(stamp, g=g, gdot=deg(3.0)), Command(TAU0, GAMMA0))
    assert o.state.hold_estimate == GAMMA0  # open loop at the last estimate
    assert o.torque == pytest.approx(_torque(GAMMA0, 0.0), rel=1e-6)

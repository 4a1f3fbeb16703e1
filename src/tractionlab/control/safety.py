"""The safety supervisor: the last stage of the force path, between the controllers and the actuators.

Every cable tension that reaches the actuators passes through :meth:`Supervisor.step`, a pure
function of an explicit :class:`SupervisorState`::

    state = supervisor.init_state()
    for k in range(n_steps):
        out = supervisor.step(state, t_k, measurement_k, command_k)   # command: tensions + gamma_d
        state = out.state
        ...apply out.tensions to the actuators...

At every control period it checks

* the sensors (:data:`SENSOR_KINDS`): non-finite values, stale samples (a time stamp that does
  not advance, or is older than ``stale``), readings outside the sensors' range, implausible
  jumps between two samples, and cable lengths that disagree with the measured pose
  (``|L_i - L_i(gamma)| > length_tolerance``, eq. 3);
* the limits (:data:`LIMIT_KINDS`): the side bending ``gamma``, its rate and acceleration, the
  commanded cable tensions, the traction force (commanded and measured) and the rate of the
  commanded traction, and the tracking error ``gamma_d - gamma``.

The traction is the **cable traction at the brace** (the pull of the cables along the leg, what
the load cell measures). The traction on the spine is less by the leg's own axial load
(:func:`tractionlab.sim.traction.leg_axial_load`), so ``traction_max`` on the cable traction also bounds
the spine's traction (to within the leg's small centripetal term) without relying on a model of
the leg. The rate limit is checked against a **rate-limited reference** ``F_ref`` that moves by at
most ``traction_rate * dt`` per period towards the commanded traction: a command more than
``traction_step`` away from it is a violation. The tolerance therefore does not accumulate: over
any interval ``T`` the commanded traction changes by at most ``traction_rate * T + 2 traction_step``.

The limits are validated against the device's outer bounds (:data:`tractionlab.model.device.DEVICE_SIDE_BENDING`
and the others; the robot's ``tension_max`` at most the device's): a supervisor cannot be set up
looser than the device.

Any violation starts a **protective stop** at the same sample: it is latched, the traction is
ramped linearly from its last applied value down over ``stop_ramp`` seconds to the least traction
that holds the leg at the stop's pose (never above that
ramp and never rising from one sample to the next: the hold's torque is limited to what the
ramp's traction allows, the traction limits come first), the leg is held
where it was (a PD hold with gravity compensation, eq. 11 with ``u = G``, fed back on the
side-bending sensor, or on the pose the cable lengths give when that sensor is implausible, or
open loop at the last pose when no sensor is fresh), and learning is frozen
(``out.learning_allowed`` is False from then on). Only :meth:`Supervisor.reset`, after the ramp
has ended, returns to normal operation. A **pause** (an operator request) instead holds the
force and the leg, keeps checking, and ends with a ``"resume"`` request. Every event is logged
with its time, kind and values.

Whatever the controllers command, the tensions the supervisor gives the actuators are always
inside ``[tension_min, tension_max]`` and their traction never exceeds ``traction_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import KinematicsError, ValidationError
from tractionlab.model.device import (
    DEVICE_ACCELERATION,
    DEVICE_EXTENSION,
    DEVICE_SIDE_BENDING,
    DEVICE_TENSION_MAX,
    DEVICE_TRACTION_MAX,
    DEVICE_VELOCITY,
)
from tractionlab.model.robot import Robot

__all__ = [
    "EVENT_KINDS",
    "LIMIT_KINDS",
    "OPERATOR_KINDS",
    "SENSOR_KINDS",
    "Command",
    "EventKind",
    "Measurement",
    "Mode",
    "Request",
    "SafetyEvent",
    "SafetyLimits",
    "Supervisor",
    "SupervisorBlock",
    "SupervisorOutput",
    "SupervisorState",
]


class EventKind(StrEnum):
    """The kinds of event in the supervisor's log (they compare equal to their old string values)."""

    SIDE_BENDING = "side_bending"
    VELOCITY = "velocity"
    ACCELERATION = "acceleration"
    TENSION = "tension"
    TRACTION = "traction"
    TRACTION_RATE = "traction_rate"
    TRACKING_ERROR = "tracking_error"
    NON_FINITE = "non_finite"
    STALE = "stale"
    OUT_OF_RANGE = "out_of_range"
    JUMP = "jump"
    LENGTH_MISMATCH = "length_mismatch"
    EMERGENCY_STOP = "emergency_stop"
    PAUSE = "pause"
    RESUME = "resume"
    RESET = "reset"


_K = EventKind
#: Limit violations.
LIMIT_KINDS = (_K.SIDE_BENDING, _K.VELOCITY, _K.ACCELERATION, _K.TENSION, _K.TRACTION, _K.TRACTION_RATE,
               _K.TRACKING_ERROR)  # fmt: skip
#: Sensor faults.
SENSOR_KINDS = (_K.NON_FINITE, _K.STALE, _K.OUT_OF_RANGE, _K.JUMP, _K.LENGTH_MISMATCH)
#: Operator actions (logged too).
OPERATOR_KINDS = (_K.EMERGENCY_STOP, _K.PAUSE, _K.RESUME, _K.RESET)
#: Every kind of event in the log.
EVENT_KINDS = LIMIT_KINDS + SENSOR_KINDS + OPERATOR_KINDS


class Mode(StrEnum):
    """The supervisor's mode (the outcome of every sample)."""

    RUN = "run"
    PAUSE = "pause"
    STOPPING = "stopping"  # a protective stop: the traction ramps down
    STOPPED = "stopped"  # the ramp has ended; only a reset returns to RUN


class Request(StrEnum):
    """An operator's or patient's request at one sample (``STOP``: the emergency switch)."""

    PAUSE = "pause"
    RESUME = "resume"
    STOP = "stop"


def _request(request: Any) -> Request | None:
    """The request as a :class:`Request` (None for none); anything else is a ValidationError."""
    if request is None:
        return None
    try:
        return Request(request)
    except (ValueError, TypeError):
        raise ValidationError("request", request, 'None, "pause", "resume" or "stop"') from None


#: A problem found at one sample: its kind, the values that triggered it, a message for a person.
Problem = tuple[EventKind, dict[str, float], str]


@dataclass(frozen=True)
class SafetyLimits:
    """Every limit and threshold of the supervisor (SI units, radians).

    Parameters
    ----------
    side_bending : float
        Largest ``|gamma|``, rad, in (0, DEVICE_SIDE_BENDING].
    velocity : float
        Largest ``|gamma_dot|``, rad/s, in (0, DEVICE_VELOCITY].
    acceleration : float
        Largest ``|gamma_ddot|``, rad/s^2, in (0, DEVICE_ACCELERATION], estimated as the difference of two successive
        trusted velocity samples over ``dt`` (so velocity noise ``n`` shows as up to
        ``2 n / dt``).
    tracking_error : float
        Largest ``|gamma_d - gamma|``, rad (> 0).
    traction_max : float
        Largest cable traction at the brace, N, in (0, DEVICE_TRACTION_MAX]: commanded (from the
        tensions) and measured (load cell).
    traction_rate : float
        Largest rate of change of the commanded traction, N/s (> 0): the commanded traction
        must stay within ``traction_step`` of a reference that follows it at this rate at most.
    traction_step : float
        The largest distance between the commanded traction and its rate-limited reference,
        N (>= 0, default 2 N); not cumulative (a sustained ramp faster than ``traction_rate``
        is a violation once it has drawn ``traction_step`` ahead of the reference). The least
        traction that gives a torque changes with the torque, so near the traction floor the
        traction moves by fractions of a newton from one sample to the next; such steps do
        not load the spine and must not stop a session.
    stop_ramp : float
        Duration of the protective stop's traction ramp-down, s (> 0), at least
        ``traction_max / traction_rate`` so that the ramp itself respects the rate limit.
    stale : float
        Largest age ``t - measurement.time`` of a sample, s (> 0).
    jump : float
        Largest plausible change of the measured ``gamma`` between two samples, rad (> 0).
    length_jump : float
        Largest plausible change of a measured cable length between two samples, m (> 0).
    length_tolerance : float
        Largest ``|L_i - L_i(gamma)|`` between a measured length and the measured pose, m (> 0).
    sensor_gamma : float
        Range of the side-bending sensor, ``|gamma| <=`` this, rad (> side_bending).
    sensor_velocity : float
        Range of the velocity signal, rad/s (> velocity).
    load_cell : tuple of 2 floats
        Range of the load cell, N (low < 0 < high): a reading outside it is a sensor fault.
    hold_gains : tuple of 2 floats
        ``(Kp, Kd)`` of the hold during a pause or a stop, N m/rad and N m s/rad (>= 0).
    """

    side_bending: float
    velocity: float
    acceleration: float
    tracking_error: float
    traction_max: float
    traction_rate: float
    traction_step: float = 2.0
    stop_ramp: float = 2.0
    stale: float = 0.02
    jump: float = deg(2.0)
    length_jump: float = 0.02
    length_tolerance: float = 0.005
    sensor_gamma: float = deg(30.0)
    sensor_velocity: float = 10.0
    load_cell: tuple[float, float] = (-50.0, 2000.0)
    hold_gains: tuple[float, float] = (300.0, 120.0)

    def __post_init__(self) -> None:
        for name in (
            "side_bending", "velocity", "acceleration", "tracking_error", "traction_max", "traction_rate",
            "stop_ramp", "stale", "jump", "length_jump", "length_tolerance", "sensor_gamma", "sensor_velocity",
        ):  # fmt: skip
            object.__setattr__(self, name, v.positive(f"safety.{name}", getattr(self, name)))
        for name, bound, scale, unit in (
            ("side_bending", DEVICE_SIDE_BENDING, to_deg(1.0), "deg"),
            ("velocity", DEVICE_VELOCITY, to_deg(1.0), "deg/s"),
            ("acceleration", DEVICE_ACCELERATION, to_deg(1.0), "deg/s^2"),
            ("traction_max", DEVICE_TRACTION_MAX, 1.0, "N"),
        ):
            value = getattr(self, name)
            if value > bound * (1 + 1e-12):
                raise ValidationError(
                    f"safety.{name}", value, f"at most the device's {bound * scale:.4g} {unit} ({bound:.6g} in SI)"
                )
        if self.sensor_gamma <= self.side_bending:
            raise ValidationError("safety.sensor_gamma", self.sensor_gamma, f"> side_bending = {self.side_bending} rad")
        if self.sensor_velocity <= self.velocity:
            raise ValidationError("safety.sensor_velocity", self.sensor_velocity, f"> velocity = {self.velocity} rad/s")
        object.__setattr__(self, "traction_step", v.nonnegative("safety.traction_step", self.traction_step))
        lc = v.vector("safety.load_cell", self.load_cell, 2)
        if not (lc[0] < 0.0 < lc[1] and lc[1] > self.traction_max):
            raise ValidationError("safety.load_cell", lc, "a range (low < 0 < high, high > traction_max)")
        object.__setattr__(self, "load_cell", lc)
        hg = v.vector("safety.hold_gains", self.hold_gains, 2)
        if min(hg) < 0.0:
            raise ValidationError("safety.hold_gains", hg, "gains (Kp, Kd) >= 0")
        object.__setattr__(self, "hold_gains", hg)
        needed = self.traction_max / self.traction_rate
        if self.stop_ramp < needed * (1 - 1e-12):
            raise ValidationError(
                "safety.stop_ramp_s",
                self.stop_ramp,
                f">= traction_max / traction_rate = {needed:.4g} s (the ramp-down must respect the rate limit)",
            )


@dataclass(frozen=True)
class Measurement:
    """One sensor sample as it arrives: not validated, since faulty values must reach the checks.

    Attributes
    ----------
    time : float
        The sample's time stamp, s.
    gamma, gamma_dot : float
        Measured side bending (rad) and its rate (rad/s).
    lengths : tuple of 2 floats
        Measured cable lengths ``L_1, L_2``, m (winch encoders).
    traction : float
        Load-cell traction force, N.
    """

    time: float
    gamma: float
    gamma_dot: float
    lengths: tuple[float, float]
    traction: float

    @property
    def y(self) -> np.ndarray:
        """The motion outputs ``(gamma, gamma_dot)`` a motion controller sees, ``(2,)``."""
        return np.array([self.gamma, self.gamma_dot], dtype=float)


@dataclass(frozen=True)
class Command:
    """What the controllers and the tension distribution ask for at one sample.

    Attributes
    ----------
    tensions : tuple of 2 floats
        Commanded cable tensions, N.
    gamma_d : float
        The prescribed side bending at this sample, rad (for the tracking-error check).
    """

    tensions: tuple[float, float]
    gamma_d: float


@dataclass(frozen=True)
class SafetyEvent:
    """One entry of the event log.

    Attributes
    ----------
    time : float
        Control time of the sample, s.
    kind : EventKind
        One of :data:`EVENT_KINDS` (a string enum).
    values : dict
        The values that triggered it (name -> float), SI units.
    message : str
        One line for a person.
    """

    time: float
    kind: EventKind
    values: dict[str, float] = field(default_factory=dict)
    message: str = ""


@dataclass(frozen=True)
class SupervisorState:
    """The supervisor's explicit state (what it remembers between samples).

    Attributes
    ----------
    mode : Mode
        ``run``, ``pause``, ``stopping`` or ``stopped``.
    stopped_at : float
        Time the protective stop started, s (NaN if none).
    ramp_from : float
        Traction the stop ramps down from, N.
    ramp_to : float
        Traction the stop ramps down to, N: the least traction that holds the leg at the stop's
        pose with the gravity torque (at most ``ramp_from``).
    hold_gamma : float
        Side bending held during a pause or stop, rad.
    hold_traction : float
        Traction held during a pause, N.
    hold_estimate : float
        The pose estimate of the hold, rad (NaN outside a hold).
    hold_sample_time : float
        Time stamp of the last sample the hold used, s.
    last_sample_time : float
        Time stamp of the last sample, s (-inf before the first).
    last_gamma : float
        Last trusted side bending, rad (NaN before the first).
    last_gamma_dot : float
        Last trusted side-bending rate, rad/s (NaN before the first).
    last_lengths : tuple of 2 floats
        Last trusted cable lengths, m.
    last_traction : float
        Traction of the tensions applied at the last sample, N (see :meth:`Supervisor.init_state`).
    traction_reference : float
        The rate-limited reference of the commanded traction, N (it moves by at most
        ``traction_rate * dt`` per period); NaN means ``last_traction`` (a state built by hand).
    trusted : bool
        False once a sensor fault was seen (the hold then runs open loop).
    events : tuple of SafetyEvent
        The log, oldest first.
    """

    mode: Mode = Mode.RUN
    stopped_at: float = math.nan
    ramp_from: float = 0.0
    ramp_to: float = 0.0
    hold_gamma: float = math.nan
    hold_traction: float = 0.0
    hold_estimate: float = math.nan
    hold_sample_time: float = -math.inf
    last_sample_time: float = -math.inf
    last_gamma: float = math.nan
    last_gamma_dot: float = math.nan
    last_lengths: tuple[float, float] = (math.nan, math.nan)
    last_traction: float = 0.0
    traction_reference: float = math.nan
    trusted: bool = True
    events: tuple[SafetyEvent, ...] = ()

    @property
    def stopped(self) -> bool:
        """True during and after a protective stop (until :meth:`Supervisor.reset`)."""
        return self.mode in (Mode.STOPPING, Mode.STOPPED)


@dataclass(frozen=True)
class SupervisorOutput:
    """The result of one :meth:`Supervisor.step`.

    Attributes
    ----------
    tensions : numpy.ndarray
        The tensions given to the actuators, N, ``(2,)``, inside the tension limits.
    traction : float
        Their traction force at the pose used, N (never above ``traction_max``).
    torque : float
        Their generalised torque ``u = -J^T tau``, N m.
    mode : Mode
        The mode after this sample.
    events : tuple of SafetyEvent
        Events logged at this sample.
    learning_allowed : bool
        False during and after a protective stop: the trial must not update the feedforward.
    state : SupervisorState
        The state to pass to the next step.
    """

    tensions: np.ndarray
    traction: float
    torque: float
    mode: Mode
    events: tuple[SafetyEvent, ...]
    learning_allowed: bool
    state: SupervisorState


def _finite(x: Any) -> bool:
    """True when ``x`` is a number or an array of numbers, all finite."""
    if isinstance(x, float | int) and not isinstance(x, bool):
        return math.isfinite(x)
    try:
        return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))
    except (TypeError, ValueError):
        return False


def _sensor_values(m: Measurement) -> tuple[np.ndarray, list[str]]:
    """The measured cable lengths ``(2,)`` and the names of the non-finite readings."""
    fields_ = {"time": m.time, "gamma": m.gamma, "gamma_dot": m.gamma_dot, "traction": m.traction}
    bad = [name for name, x in fields_.items() if not _finite(x)]
    try:
        lengths = np.asarray(m.lengths, dtype=float).reshape(2)
    except (TypeError, ValueError):
        lengths = np.full(2, np.nan)
    if not _finite(lengths):
        bad.append("lengths")
    return lengths, bad


@dataclass(frozen=True)
class Supervisor:
    """The safety supervisor of one session (parameters only; the state is explicit).

    Parameters
    ----------
    robot : Robot
        Device and leg: tension limits, kinematics (eq. 3, 10), gravity (eq. 14), inertia (eq. 12).
    limits : SafetyLimits
    alpha : float
        The session's extension, rad.
    dt : float
        Control period, s (> 0); rates are differences over one period.
    """

    robot: Robot
    limits: SafetyLimits
    alpha: float
    dt: float
    _length_range: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.robot, Robot):
            raise ValidationError("supervisor.robot", self.robot, "a tractionlab.Robot")
        if not isinstance(self.limits, SafetyLimits):
            raise ValidationError("supervisor.limits", self.limits, "a tractionlab.SafetyLimits")
        alpha = v.real("supervisor.alpha", self.alpha)
        if not 0.0 <= alpha <= DEVICE_EXTENSION * (1 + 1e-12):
            raise ValidationError(
                "supervisor.alpha", alpha, f"an extension in [0, {DEVICE_EXTENSION:.6g}] rad (the device's 50 deg)"
            )
        object.__setattr__(self, "alpha", alpha)
        device_tension_max = DEVICE_TENSION_MAX
        if self.robot.tension_max > device_tension_max * (1 + 1e-12):
            raise ValidationError(
                "supervisor.robot.tension_max",
                self.robot.tension_max,
                f"at most the device's {device_tension_max:g} N",
            )
        object.__setattr__(self, "dt", v.positive("supervisor.dt", self.dt))
        grid = np.linspace(-self.limits.sensor_gamma, self.limits.sensor_gamma, 401)
        lengths = self.robot.cable_lengths(grid)
        tol = self.limits.length_tolerance
        object.__setattr__(self, "_length_range", (float(lengths.min()) - tol, float(lengths.max()) + tol))
        floor = float(np.max(self.robot.traction_force(np.full((grid.size, 2), self.robot.tension_min), grid)))
        if floor >= self.limits.traction_max:
            raise ValidationError(
                "safety.traction_max",
                self.limits.traction_max,
                f"> {floor:.4g} N, the traction of both cables at tension_min (the stop's floor)",
            )

    # ------------------------------------------------------------------ the interface
    @property
    def rest_traction(self) -> float:
        """Traction of both cables at ``tension_min`` with the leg at gamma = 0, N (the device at rest)."""
        return float(self.robot.traction_force(np.full(2, self.robot.tension_min), 0.0))

    def init_state(self, traction: float | None = None) -> SupervisorState:
        """The state at power-up: running, the device at rest (both cables at ``tension_min``).

        Parameters
        ----------
        traction : float, optional
            The cable traction the device already applies (e.g. holding the leg's own load at
            the start pose before a trial), N, in ``[rest_traction, traction_max]``; default the
            rest traction.
        """
        if traction is None:
            traction = self.rest_traction
        f = v.real("supervisor.traction", traction)
        if not 0.0 <= f <= self.limits.traction_max:
            raise ValidationError("supervisor.traction", f, f"a traction in [0, {self.limits.traction_max:g}] N")
        return SupervisorState(last_traction=f, traction_reference=f)

    def reset(self, state: SupervisorState, t: float) -> SupervisorState:
        """Clear a protective stop after its ramp has ended (an explicit operator action).

        The event log is kept and the reset logged. Raises :class:`ValidationError` while the
        ramp-down is still running (mode ``"stopping"``).
        """
        if state.mode == Mode.STOPPING:
            raise ValidationError(
                "supervisor.reset",
                state.mode,
                f"a completed stop (the ramp-down ends at t = {state.stopped_at + self.limits.stop_ramp:.4g} s)",
            )
        event = SafetyEvent(float(t), EventKind.RESET, {}, "operator reset; normal operation may restart")
        rest = self.rest_traction
        return SupervisorState(events=(*state.events, event), last_traction=rest, traction_reference=rest)

    def step(
        self,
        state: SupervisorState,
        t: float,
        measurement: Measurement,
        command: Command,
        request: Request | str | None = None,
    ) -> SupervisorOutput:
        """Check one sample and give the actuators their tensions (see the module docstring).

        Parameters
        ----------
        state : SupervisorState
        t : float
            Control time, s.
        measurement : Measurement
            The sensor sample that arrived for this period.
        command : Command
            The controllers' tensions and the prescribed ``gamma_d``.
        request : {None, "pause", "resume", "stop"}
            Operator or patient request (:class:`Request`; ``"stop"``: the emergency switch).
        """
        request = _request(request)
        t = float(t)
        if state.stopped:
            return self._hold(state, t, measurement, (), stopping=True)
        problems, trusted = self._check_sensors(state, t, measurement)
        if trusted:
            problems += self._check_pose(state, measurement, command)
        paused = (state.mode == Mode.PAUSE and request != Request.RESUME) or request == Request.PAUSE
        if not paused:
            problems += self._check_command(state, measurement, command, trusted)
        if request == Request.STOP:
            problems.append((EventKind.EMERGENCY_STOP, {}, "stop requested (emergency switch)"))
        new_last = self._remember(state, measurement, trusted)
        if problems:
            return self._stop(state, new_last, t, measurement, problems, trusted)
        if paused:
            return self._pause(state, new_last, t, measurement)
        return self._run(state, new_last, t, measurement, command)

    def _stop(
        self, state: SupervisorState, new_last: SupervisorState, t: float, m: Measurement, problems: list[Problem],
        trusted: bool,
    ) -> SupervisorOutput:  # fmt: skip
        """Start a protective stop at this sample: log the problems, latch, hold where the leg was."""
        events = tuple(SafetyEvent(t, kind, values, msg) for kind, values, msg in problems)
        hold = m.gamma if trusted else (state.last_gamma if state.trusted else state.hold_gamma)
        if not math.isfinite(hold):
            hold = 0.0 if not math.isfinite(state.hold_gamma) else state.hold_gamma
        ramp_from = min(state.last_traction, self.limits.traction_max)
        if abs(hold) < math.pi / 2:
            g_hold = float(self.robot.gravity_torque(hold, self.alpha))
            ramp_to = float(self.robot.tensions(g_hold, 0.0, hold).traction_range[0])
        else:
            ramp_to = 0.0
        stop = replace(
            new_last,
            mode=Mode.STOPPING,
            stopped_at=t,
            ramp_from=ramp_from,
            ramp_to=min(ramp_from, ramp_to) if math.isfinite(ramp_to) else 0.0,
            hold_gamma=float(hold),
            trusted=trusted and state.trusted,
            events=(*state.events, *events),
        )
        return self._hold(stop, t, m, events, stopping=True)

    def _pause(self, state: SupervisorState, new_last: SupervisorState, t: float, m: Measurement) -> SupervisorOutput:
        """Hold the force and the leg (a pause starts at the first paused sample, logged)."""
        events: tuple[SafetyEvent, ...] = ()
        if state.mode != Mode.PAUSE:
            events = (SafetyEvent(t, EventKind.PAUSE, {"traction": state.last_traction}, "pause: force and leg held"),)
            new_last = replace(
                new_last,
                mode=Mode.PAUSE,
                hold_gamma=float(m.gamma),
                hold_traction=min(state.last_traction, self.limits.traction_max),
            )
        new_last = replace(new_last, events=(*state.events, *events))
        return self._hold(new_last, t, m, events, stopping=False)

    def _run(
        self, state: SupervisorState, new_last: SupervisorState, t: float, m: Measurement, command: Command
    ) -> SupervisorOutput:
        """Normal operation: the commanded tensions pass (a resume after a pause is logged)."""
        events: tuple[SafetyEvent, ...] = ()
        if state.mode == Mode.PAUSE:  # resumed
            events = (SafetyEvent(t, EventKind.RESUME, {}, "resume after a pause"),)
        tau = np.asarray(command.tensions, dtype=float)
        traction = float(self.robot.traction_force(tau, m.gamma))
        torque = float(self.robot.generalized_torque(tau, m.gamma))
        out_state = replace(
            new_last,
            mode=Mode.RUN,
            last_traction=traction,
            traction_reference=self._next_reference(state, traction),
            events=(*state.events, *events),
        )
        return SupervisorOutput(tau.copy(), traction, torque, Mode.RUN, events, True, out_state)

    # ------------------------------------------------------------------ checks
    def _check_sensors(self, state: SupervisorState, t: float, m: Measurement) -> tuple[list[Problem], bool]:
        """The sensor checks of one sample, and whether the sample can be trusted (no problem at all).

        A non-finite value ends the checks (nothing else can be judged); otherwise the time
        stamp, the sensors' ranges, the jumps since the last trusted sample, and (when every
        reading is in range) the cable lengths against the pose.
        """
        lengths, bad = _sensor_values(m)
        if bad:
            return [
                (EventKind.NON_FINITE, {name: math.nan for name in bad}, "non-finite sensor value: " + ", ".join(bad))
            ], False
        ts, gamma, load = float(m.time), float(m.gamma), float(m.traction)
        out = [
            p for p in (self._stale(state, t, ts), self._out_of_range(gamma, float(m.gamma_dot), lengths, load)) if p
        ]
        in_range = not any(kind == EventKind.OUT_OF_RANGE for kind, _, _ in out)
        if state.trusted and math.isfinite(state.last_gamma):
            out += self._jumps(state, gamma, lengths)
        if in_range:
            out += self._length_mismatch(gamma, lengths)
        return out, not out

    def _stale(self, state: SupervisorState, t: float, ts: float) -> Problem | None:
        """A time stamp that does not advance, is older than ``stale`` or lies in the future."""
        if ts <= state.last_sample_time or t - ts > self.limits.stale or ts > t:
            why = "in the future" if ts > t else "stale"
            return (
                EventKind.STALE,
                {"sample_time": ts, "last_sample_time": state.last_sample_time, "age": t - ts},
                f"{why} sample: time stamp {ts:.4f} s at t = {t:.4f} s",
            )
        return None

    def _out_of_range(self, gamma: float, gdot: float, lengths: np.ndarray, load: float) -> Problem | None:
        """Readings outside the sensors' ranges (side bending, its rate, cable lengths, load cell)."""
        lim = self.limits
        lo, hi = self._length_range
        ranges = []
        if abs(gamma) > lim.sensor_gamma:
            ranges.append(("gamma", gamma))
        if abs(gdot) > lim.sensor_velocity:
            ranges.append(("gamma_dot", gdot))
        for i in (0, 1):
            if not lo <= lengths[i] <= hi:
                ranges.append((f"length_{i + 1}", float(lengths[i])))
        if not lim.load_cell[0] <= load <= lim.load_cell[1]:
            ranges.append(("traction", load))
        if not ranges:
            return None
        return EventKind.OUT_OF_RANGE, dict(ranges), "sensor reading out of range: " + ", ".join(n for n, _ in ranges)

    def _jumps(self, state: SupervisorState, gamma: float, lengths: np.ndarray) -> list[Problem]:
        """Implausible changes of the side bending or of a cable length since the last trusted sample."""
        lim = self.limits
        jumps = {}
        if abs(gamma - state.last_gamma) > lim.jump:
            jumps["gamma_change"] = gamma - state.last_gamma
        dl = lengths - np.asarray(state.last_lengths)
        for i in (0, 1):
            if abs(dl[i]) > lim.length_jump:
                jumps[f"length_{i + 1}_change"] = float(dl[i])
        return [(EventKind.JUMP, jumps, "implausible jump: " + ", ".join(jumps))] if jumps else []

    def _length_mismatch(self, gamma: float, lengths: np.ndarray) -> list[Problem]:
        """Cable lengths that disagree with the measured pose (eq. 3) by more than ``length_tolerance``."""
        residual = lengths - self.robot.cable_lengths(gamma)
        worst = float(np.max(np.abs(residual)))
        if worst <= self.limits.length_tolerance:
            return []
        return [
            (
                EventKind.LENGTH_MISMATCH,
                {"residual_1": float(residual[0]), "residual_2": float(residual[1])},
                f"cable lengths disagree with the pose by {worst * 1e3:.3g} mm",
            )
        ]

    def _check_pose(self, state: SupervisorState, m: Measurement, c: Command) -> list[Problem]:
        """The limits on the measured pose: acceleration, side bending, velocity, measured traction, tracking error."""
        lim = self.limits
        out: list[Problem] = []
        gamma, gdot = float(m.gamma), float(m.gamma_dot)
        if state.trusted and math.isfinite(state.last_gamma_dot):
            accel = (gdot - state.last_gamma_dot) / self.dt
            if abs(accel) > lim.acceleration:
                out.append(
                    (
                        EventKind.ACCELERATION,
                        {"acceleration": accel, "limit": lim.acceleration},
                        f"side-bending acceleration {to_deg(accel):.4g} deg/s^2 "
                        f"beyond {to_deg(lim.acceleration):.4g} deg/s^2",
                    )
                )
        if abs(gamma) > lim.side_bending:
            out.append(
                (
                    EventKind.SIDE_BENDING,
                    {"gamma": gamma, "limit": lim.side_bending},
                    f"side bending {to_deg(gamma):.3g} deg beyond +-{to_deg(lim.side_bending):.3g} deg",
                )
            )
        if abs(gdot) > lim.velocity:
            out.append(
                (
                    EventKind.VELOCITY,
                    {"gamma_dot": gdot, "limit": lim.velocity},
                    f"side-bending rate {to_deg(gdot):.3g} deg/s beyond {to_deg(lim.velocity):.3g} deg/s",
                )
            )
        if float(m.traction) > lim.traction_max:
            out.append(
                (
                    EventKind.TRACTION,
                    {"measured": float(m.traction), "limit": lim.traction_max},
                    f"measured traction {float(m.traction):.4g} N above {lim.traction_max:.4g} N",
                )
            )
        e = float(c.gamma_d) - gamma if _finite(c.gamma_d) else math.inf
        if not abs(e) <= lim.tracking_error:
            out.append(
                (
                    EventKind.TRACKING_ERROR,
                    {"error": e, "limit": lim.tracking_error},
                    f"tracking error {to_deg(e):.3g} deg beyond {to_deg(lim.tracking_error):.3g} deg",
                )
            )
        return out

    def _check_command(self, state: SupervisorState, m: Measurement, c: Command, trusted: bool) -> list[Problem]:
        """The limits on the commanded tensions: their range, their traction and its rate."""
        lim, robot = self.limits, self.robot
        out: list[Problem] = []
        try:
            tau = np.asarray(c.tensions, dtype=float).reshape(2)
        except (TypeError, ValueError):
            tau = np.full(2, np.nan)
        eps = 1e-9 * robot.tension_max
        if not _finite(tau) or np.any(tau < robot.tension_min - eps) or np.any(tau > robot.tension_max + eps):
            out.append((
                EventKind.TENSION,
                {"tension_1": float(tau[0]), "tension_2": float(tau[1]), "min": robot.tension_min,
                 "max": robot.tension_max},
                f"commanded tensions {tau[0]:.4g}, {tau[1]:.4g} N outside "
                f"[{robot.tension_min:g}, {robot.tension_max:g}] N",
            ))  # fmt: skip
            return out
        gamma = float(m.gamma) if trusted else (state.last_gamma if math.isfinite(state.last_gamma) else 0.0)
        traction = float(robot.traction_force(tau, gamma))
        if traction > lim.traction_max * (1 + 1e-9):
            out.append(
                (
                    EventKind.TRACTION,
                    {"commanded": traction, "limit": lim.traction_max},
                    f"commanded traction {traction:.4g} N above {lim.traction_max:.4g} N",
                )
            )
        reference = self._next_reference(state, traction)
        ahead = traction - reference
        if abs(ahead) > lim.traction_step + 1e-9 * max(1.0, lim.traction_max):
            change = traction - state.last_traction
            rate = change / self.dt
            out.append(
                (
                    EventKind.TRACTION_RATE,
                    {"rate": rate, "change": change, "reference": reference, "ahead": ahead,
                     "limit": lim.traction_rate, "step": lim.traction_step},
                    f"traction {traction:.4g} N is {ahead:+.4g} N from its rate-limited reference {reference:.4g} N "
                    f"(limit {lim.traction_rate:.4g} N/s, tolerance {lim.traction_step:g} N)",
                )
            )  # fmt: skip
        return out

    def _next_reference(self, state: SupervisorState, traction: float) -> float:
        """The rate-limited reference after this sample: it moves towards ``traction`` by at most ``rate * dt``."""
        ref = state.traction_reference if math.isfinite(state.traction_reference) else state.last_traction
        step = self.limits.traction_rate * self.dt
        return ref + min(max(traction - ref, -step), step)

    def _remember(self, state: SupervisorState, m: Measurement, trusted: bool) -> SupervisorState:
        """The state with this sample remembered (only its time stamp if it is not trusted)."""
        ts = float(m.time) if _finite(m.time) else state.last_sample_time
        if not trusted:
            return replace(state, last_sample_time=max(ts, state.last_sample_time), trusted=False)
        lengths = tuple(float(x) for x in np.asarray(m.lengths, dtype=float).reshape(2))
        return replace(
            state,
            last_sample_time=ts,
            last_gamma=float(m.gamma),
            last_gamma_dot=float(m.gamma_dot),
            last_lengths=lengths,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ holding
    def _hold_pose(self, state: SupervisorState, m: Measurement) -> tuple[float, float, SupervisorState]:
        """The pose a hold feeds back on: ``(gamma, gamma_dot, state)``.

        The side-bending sensor if its sample is fresh, finite, in range and within ``jump`` of
        the last estimate; else the pose the two cable lengths give (forward kinematics, eq. 5-6)
        if they agree with each other and with the last estimate; else nothing new: the last
        estimate with zero velocity (open loop).
        """
        lim = self.limits
        est = state.hold_estimate if math.isfinite(state.hold_estimate) else state.hold_gamma
        gamma: float | None = None
        gdot = 0.0
        if _finite(m.time) and float(m.time) > state.hold_sample_time:
            if _finite(m.gamma) and abs(float(m.gamma)) <= lim.sensor_gamma and abs(float(m.gamma) - est) <= lim.jump:
                gamma = float(m.gamma)
                if _finite(m.gamma_dot) and abs(float(m.gamma_dot)) <= lim.sensor_velocity:
                    gdot = float(m.gamma_dot)
            elif _finite(m.lengths):
                try:
                    fk = self.robot.forward_kinematics(np.asarray(m.lengths, dtype=float).reshape(2))
                except (KinematicsError, ValidationError, ValueError):
                    fk = None
                if fk is not None and float(fk.max_residual) <= lim.length_tolerance:
                    if abs(float(fk.gamma) - est) <= lim.jump:
                        gamma = float(fk.gamma)
                        gdot = (gamma - est) / self.dt
        if gamma is None:
            return est, 0.0, replace(state, hold_estimate=est)
        return gamma, gdot, replace(state, hold_estimate=gamma, hold_sample_time=float(m.time))

    def _hold(
        self, state: SupervisorState, t: float, m: Measurement, events: tuple[SafetyEvent, ...], *, stopping: bool
    ) -> SupervisorOutput:
        """Tensions that hold the leg at ``state.hold_gamma`` with the traction of the stop or pause.

        ``u = G(gamma) + Kp (hold_gamma - gamma) - Kd gamma_dot`` at the pose of
        :meth:`_hold_pose`. The traction is capped at ``min(target, last_traction + rate * dt)``
        (``target``: the stop's ramp or the pause's held force; never below the traction of both
        cables at ``tension_min``), and the torque is limited to the interval that capped
        traction allows; if the result still broke a limit, both cables go to ``tension_min``
        (the traction limits have priority over holding).
        """
        lim, robot = self.limits, self.robot
        if stopping:
            frac = max(0.0, 1.0 - (t - state.stopped_at) / lim.stop_ramp)
            target = state.ramp_to + (state.ramp_from - state.ramp_to) * frac
            if frac == 0.0 and state.mode == Mode.STOPPING:
                state = replace(state, mode=Mode.STOPPED)
        else:
            target = state.hold_traction
        gamma, gdot, state = self._hold_pose(state, m)
        kp, kd = lim.hold_gains
        u = float(robot.gravity_torque(gamma, self.alpha)) + kp * (state.hold_gamma - gamma) - kd * gdot
        floor_tau = np.full(2, robot.tension_min)
        floor = float(robot.traction_force(floor_tau, gamma))
        cap = max(min(target, state.last_traction + lim.traction_rate * self.dt, lim.traction_max), floor)
        lo, hi = self._torque_interval(gamma, cap)
        u_c = min(max(u, lo), hi) if math.isfinite(u) else float(robot.generalized_torque(floor_tau, gamma))
        dist = robot.tensions(u_c, cap, gamma)
        tau = np.clip(dist.tensions, robot.tension_min, robot.tension_max)
        traction = float(robot.traction_force(tau, gamma))
        if not _finite(tau) or traction > cap + 1e-9 * max(1.0, cap):
            tau = floor_tau  # the floor: validated to be below traction_max
            traction = floor
        torque = float(robot.generalized_torque(tau, gamma))
        state = replace(state, last_traction=traction, traction_reference=traction)
        return SupervisorOutput(tau, traction, torque, state.mode, events, not state.stopped, state)

    def _torque_interval(self, gamma: float, cap: float) -> tuple[float, float]:
        """The generalised torques the tensions in ``[tension_min, tension_max]^2`` give with traction <= ``cap``.

        Traction and torque are linear in the tensions at a fixed pose, so the set of tensions is
        the box cut by a half-plane and the torques are an interval spanned by its vertices.
        """
        robot = self.robot
        a = np.asarray(robot.traction_force(np.eye(2), gamma), dtype=float)
        b = np.asarray(robot.generalized_torque(np.eye(2), gamma), dtype=float)
        lo_t, hi_t = robot.tension_min, robot.tension_max
        tol = 1e-9 * max(1.0, abs(cap))
        vertices = [np.array(c) for c in ((lo_t, lo_t), (lo_t, hi_t), (hi_t, lo_t), (hi_t, hi_t)) if a @ c <= cap + tol]
        for i in (0, 1):
            j = 1 - i
            if abs(a[j]) > 1e-12:
                for edge in (lo_t, hi_t):
                    other = (cap - a[i] * edge) / a[j]
                    if lo_t - tol <= other <= hi_t + tol:
                        c = np.empty(2)
                        c[i], c[j] = edge, min(max(other, lo_t), hi_t)
                        vertices.append(c)
        if not vertices:
            u0 = float(b @ np.full(2, lo_t))
            return u0, u0
        torques = [float(b @ c) for c in vertices]
        return min(torques), max(torques)


@dataclass(frozen=True)
class SupervisorBlock:
    """A :class:`Supervisor` as the supervisor stage of :class:`tractionlab.sim.engine.Engine`.

    ``step(state, tick, measurement, command)`` is :meth:`Supervisor.step` at the clock time
    ``tick.now`` with ``command.command`` (a :class:`Command`); its output is the
    :class:`SupervisorOutput` (the tensions the actuators get: ``output.tensions``) and its state
    the :class:`SupervisorState`. The controllers are enabled while no protective stop runs.

    Parameters
    ----------
    supervisor : Supervisor
    """

    supervisor: Supervisor

    def __post_init__(self) -> None:
        if not isinstance(self.supervisor, Supervisor):
            raise ValidationError("supervisor", self.supervisor, "a tractionlab.Supervisor")

    def init_state(self, traction: float | None = None) -> SupervisorState:
        """:meth:`Supervisor.init_state`."""
        return self.supervisor.init_state(traction)

    def enabled(self, state: SupervisorState) -> bool:
        """False during and after a protective stop."""
        return not state.stopped

    def step(
        self, state: SupervisorState, tick: Tick, measurement: Measurement, command: Any
    ) -> tuple[SupervisorOutput, SupervisorState]:
        """Check the sample and give the actuators their tensions."""
        out = self.supervisor.step(state, tick.now, measurement, command.command)
        return out, out.state

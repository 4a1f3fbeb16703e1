"""The safety supervisor: the last stage of the force path, between the controllers and the actuators.

Every cable tension that reaches the actuators passes through :meth:`Supervisor.step`, a pure
function of an explicit :class:`SupervisorState`::

    state = supervisor.init_state()
    for k in range(n_steps):
        out = supervisor.step(state, t_k, measurement_k, command_k)   # command: tensions + gamma_d
        state = out.state
        ...apply out.tensions to the actuators...

``step`` never raises: whatever it is given (a malformed measurement or command, an unknown
request, any time value), the tensions it returns are inside ``[tension_min, tension_max]`` and
their traction is at most ``traction_max``. At every control period it checks

* the inputs (:data:`INPUT_KINDS`): a field of the measurement or the command that is missing,
  not a real number (a string, None, a bool, an array where a number belongs) or not a pair
  where a pair belongs, and an unknown request, are a ``malformed`` fault;
* the clock (:data:`TIME_KINDS`): a control time ``t`` that is not finite, does not advance by
  at least half a period since the last valid one, or jumps ahead by more than one period plus
  :data:`~tractionlab.model.device.DEVICE_CLOCK_GAP`; and a sample time stamp that is not finite,
  earlier than the last sample's, or later than ``t`` (the sensor's clock runs ahead) -- each a
  ``clock`` fault. A bad time is never a reason to skip a check: every other check runs on the
  sample, and a sample whose age cannot be judged (a bad ``t``) is not trusted;
* the sensors (:data:`SENSOR_KINDS`): non-finite values, stale samples (a time stamp equal to the
  last one, or older than ``stale``), readings outside the sensors' range, implausible jumps
  between two samples, cable lengths that disagree with the measured pose
  (``|L_i - L_i(gamma)| > length_tolerance``, eq. 3), and a velocity reading that disagrees with
  the change of the measured pose or of the cable lengths over the last
  :data:`~tractionlab.model.device.DEVICE_PLAUSIBILITY_WINDOW` (``implausible_velocity``, the
  tolerance in :meth:`Supervisor.velocity_tolerance`);
* the limits (:data:`LIMIT_KINDS`): the side bending ``gamma``, its rate and acceleration, the
  commanded cable tensions, the traction force (commanded and measured) and the rate of the
  commanded traction, and the tracking error ``gamma_d - gamma``;
* the device (:data:`DEVICE_KINDS`): a ``"fault"`` request, which the runtime that drives the
  motors makes when the drives or the bus report a fault (an EMCY, a drive that left OPERATION
  ENABLED, a stale PDO, a missed SYNC or heartbeat, a bus error), is a ``device_fault``.

The traction is the **cable traction at the brace** (the pull of the cables along the leg, what
the load cell measures). The traction on the spine is less by the leg's own axial load
(:func:`tractionlab.model.dynamics.leg_axial_load`), so ``traction_max`` on the cable traction also
bounds the spine's traction (to within the leg's small centripetal term) without relying on a model
of the leg. The rate limit is checked against a **rate-limited reference** ``F_ref`` that moves by
at most ``traction_rate * dt`` per period towards the commanded traction: a command more than
``traction_step`` away from it is a violation. The tolerance therefore does not accumulate: over
any ``n`` periods the commanded traction changes by at most ``traction_rate * n dt + 2 traction_step``.

The limits are validated against the device's bounds (:mod:`tractionlab.model.device`): a
:class:`SafetyLimits` can only be tighter than the device, whether it comes from a prescription
or is built through the API.

Any violation starts a **protective stop** at the same sample: it is latched, the traction is
ramped linearly from its last applied value down over ``stop_ramp`` seconds to the least traction
that holds the leg at the stop's pose, the leg is held where it was (a PD hold with gravity
compensation, eq. 11 with ``u = G``, fed back on the side-bending sensor, or on the pose the
cable lengths give when that sensor is implausible, or open loop at the last pose when no
sensor is fresh), and learning is frozen (``out.learning_allowed`` is False from then on).
The ramp advances by the **periods counted** (``dt`` each), never by the clock: no time value
makes it faster, shorter or rising. During the stop the traction never rises from one sample to
the next (except up to the floor of both cables at ``tension_min`` at the held pose, which no
tension can go below) and never falls by more than ``traction_rate * dt`` a period. Only
:meth:`Supervisor.reset`, once the ramp has ended (mode ``stopped``), returns to normal
operation; it leaves the applied traction as it is. A **pause** (an operator request) instead
holds the force (the traction moves towards the held value by at most ``traction_rate * dt`` a
period) and the leg, keeps checking, and ends with a ``"resume"`` request. Every event is logged
with its time, kind and values.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from numbers import Real
from typing import Any, NamedTuple

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.units import to_deg
from tractionlab.core.validation import KinematicsError, ValidationError
from tractionlab.model.device import (
    DEVICE_ACCELERATION,
    DEVICE_CLOCK_GAP,
    DEVICE_EXTENSION,
    DEVICE_GAMMA_NOISE,
    DEVICE_JUMP,
    DEVICE_LENGTH_JUMP,
    DEVICE_LENGTH_NOISE,
    DEVICE_LENGTH_TOLERANCE,
    DEVICE_LOAD_CELL,
    DEVICE_PLAUSIBILITY_WINDOW,
    DEVICE_SENSOR_GAMMA,
    DEVICE_SENSOR_VELOCITY,
    DEVICE_SIDE_BENDING,
    DEVICE_STALE,
    DEVICE_TENSION_MAX,
    DEVICE_TRACKING_ERROR,
    DEVICE_TRACTION_MAX,
    DEVICE_TRACTION_STEP,
    DEVICE_VELOCITY,
    DEVICE_VELOCITY_NOISE,
)
from tractionlab.model.robot import Pose, Robot

__all__ = [
    "DEVICE_KINDS",
    "EVENT_KINDS",
    "INPUT_KINDS",
    "LIMIT_KINDS",
    "OPERATOR_KINDS",
    "SENSOR_KINDS",
    "TIME_KINDS",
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
    IMPLAUSIBLE_VELOCITY = "implausible_velocity"
    CLOCK = "clock"
    MALFORMED = "malformed"
    DEVICE_FAULT = "device_fault"
    EMERGENCY_STOP = "emergency_stop"
    PAUSE = "pause"
    RESUME = "resume"
    RESET = "reset"


_K = EventKind
#: Limit violations.
LIMIT_KINDS = (_K.SIDE_BENDING, _K.VELOCITY, _K.ACCELERATION, _K.TENSION, _K.TRACTION, _K.TRACTION_RATE,
               _K.TRACKING_ERROR)  # fmt: skip
#: Sensor faults.
SENSOR_KINDS = (_K.NON_FINITE, _K.STALE, _K.OUT_OF_RANGE, _K.JUMP, _K.LENGTH_MISMATCH, _K.IMPLAUSIBLE_VELOCITY)
#: A bad control time or sample time stamp.
TIME_KINDS = (_K.CLOCK,)
#: A malformed measurement, command or request.
INPUT_KINDS = (_K.MALFORMED,)
#: A fault the drives or the bus reported (a ``"fault"`` request of the runtime).
DEVICE_KINDS = (_K.DEVICE_FAULT,)
#: Operator actions (logged too).
OPERATOR_KINDS = (_K.EMERGENCY_STOP, _K.PAUSE, _K.RESUME, _K.RESET)
#: Every kind of event in the log.
EVENT_KINDS = LIMIT_KINDS + SENSOR_KINDS + TIME_KINDS + INPUT_KINDS + DEVICE_KINDS + OPERATOR_KINDS


class Mode(StrEnum):
    """The supervisor's mode (the outcome of every sample)."""

    RUN = "run"
    PAUSE = "pause"
    STOPPING = "stopping"  # a protective stop: the traction ramps down
    STOPPED = "stopped"  # the ramp has ended; only a reset returns to RUN


class Request(StrEnum):
    """A request at one sample: the operator's or patient's (``STOP``: the emergency switch), or the
    runtime's when the device reports a fault (``FAULT``: a protective stop, logged as a
    ``device_fault``)."""

    PAUSE = "pause"
    RESUME = "resume"
    STOP = "stop"
    FAULT = "fault"


#: A problem found at one sample: its kind, the values that triggered it, a message for a person.
Problem = tuple[EventKind, dict[str, float], str]

#: Each sensor threshold of SafetyLimits, its device bound, the factor to the unit shown and the unit.
_DEVICE_THRESHOLDS: tuple[tuple[str, float, float, str], ...] = (
    ("side_bending", DEVICE_SIDE_BENDING, to_deg(1.0), "deg"),
    ("velocity", DEVICE_VELOCITY, to_deg(1.0), "deg/s"),
    ("acceleration", DEVICE_ACCELERATION, to_deg(1.0), "deg/s^2"),
    ("tracking_error", DEVICE_TRACKING_ERROR, to_deg(1.0), "deg"),
    ("traction_max", DEVICE_TRACTION_MAX, 1.0, "N"),
    ("traction_step", DEVICE_TRACTION_STEP, 1.0, "N"),
    ("stale", DEVICE_STALE, 1.0, "s"),
    ("jump", DEVICE_JUMP, to_deg(1.0), "deg"),
    ("length_jump", DEVICE_LENGTH_JUMP, 1e3, "mm"),
    ("length_tolerance", DEVICE_LENGTH_TOLERANCE, 1e3, "mm"),
    ("sensor_gamma", DEVICE_SENSOR_GAMMA, to_deg(1.0), "deg"),
    ("sensor_velocity", DEVICE_SENSOR_VELOCITY, 1.0, "rad/s"),
    ("gamma_noise", DEVICE_GAMMA_NOISE, to_deg(1.0), "deg"),
    ("velocity_noise", DEVICE_VELOCITY_NOISE, to_deg(1.0), "deg/s"),
    ("length_noise", DEVICE_LENGTH_NOISE, 1e3, "mm"),
)


@dataclass(frozen=True)
class SafetyLimits:
    """Every limit and threshold of the supervisor (SI units, radians).

    Each limit and sensor threshold is at most the device's (:mod:`tractionlab.model.device`),
    whoever builds it: a supervisor can be made stricter than the device, never looser.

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
        Largest ``|gamma_d - gamma|``, rad, in (0, DEVICE_TRACKING_ERROR].
    traction_max : float
        Largest cable traction at the brace, N, in (0, DEVICE_TRACTION_MAX]: commanded (from the
        tensions) and measured (load cell).
    traction_rate : float
        Largest rate of change of the commanded traction, N/s (> 0): the commanded traction
        must stay within ``traction_step`` of a reference that follows it at this rate at most.
    traction_step : float
        The largest distance between the commanded traction and its rate-limited reference,
        N, in [0, DEVICE_TRACTION_STEP] (default 2 N); not cumulative (a sustained ramp faster
        than ``traction_rate`` is a violation once it has drawn ``traction_step`` ahead of the
        reference). The least traction that gives a torque changes with the torque, so near the
        traction floor the traction moves by fractions of a newton from one sample to the next;
        such steps do not load the spine and must not stop a session.
    stop_ramp : float
        Duration of the protective stop's traction ramp-down, s (> 0), at least
        ``traction_max / traction_rate`` so that the ramp itself respects the rate limit.
    stale : float
        Largest age ``t - measurement.time`` of a sample, s, in (0, DEVICE_STALE].
    jump : float
        Largest plausible change of the measured ``gamma`` between two samples, rad, in (0, DEVICE_JUMP].
    length_jump : float
        Largest plausible change of a measured cable length between two samples, m, in (0, DEVICE_LENGTH_JUMP].
    length_tolerance : float
        Largest ``|L_i - L_i(gamma)|`` between a measured length and the measured pose, m, in
        (0, DEVICE_LENGTH_TOLERANCE].
    sensor_gamma : float
        Range of the side-bending sensor, ``|gamma| <=`` this, rad, in (side_bending, DEVICE_SENSOR_GAMMA].
    sensor_velocity : float
        Range of the velocity signal, rad/s, in (velocity, DEVICE_SENSOR_VELOCITY].
    load_cell : tuple of 2 floats
        Range of the load cell, N: ``DEVICE_LOAD_CELL[0] <= low < 0 < high <= DEVICE_LOAD_CELL[1]``,
        ``high > traction_max``; a reading outside it is a sensor fault.
    hold_gains : tuple of 2 floats
        ``(Kp, Kd)`` of the hold during a pause or a stop, N m/rad and N m s/rad (>= 0).
    gamma_noise, velocity_noise, length_noise : float
        Bounds of the noise of the side-bending sensor (rad), of its rate signal (rad/s) and of
        a cable-length encoder (m), each in (0, its DEVICE_* value]: the tolerance of the
        velocity plausibility check is built from them (:meth:`Supervisor.velocity_tolerance`).
    """

    side_bending: float
    velocity: float
    acceleration: float
    tracking_error: float
    traction_max: float
    traction_rate: float
    traction_step: float = DEVICE_TRACTION_STEP
    stop_ramp: float = 2.0
    stale: float = DEVICE_STALE
    jump: float = DEVICE_JUMP
    length_jump: float = DEVICE_LENGTH_JUMP
    length_tolerance: float = DEVICE_LENGTH_TOLERANCE
    sensor_gamma: float = DEVICE_SENSOR_GAMMA
    sensor_velocity: float = DEVICE_SENSOR_VELOCITY
    load_cell: tuple[float, float] = DEVICE_LOAD_CELL
    hold_gains: tuple[float, float] = (300.0, 120.0)
    gamma_noise: float = DEVICE_GAMMA_NOISE
    velocity_noise: float = DEVICE_VELOCITY_NOISE
    length_noise: float = DEVICE_LENGTH_NOISE

    def __post_init__(self) -> None:
        for name in (
            "side_bending", "velocity", "acceleration", "tracking_error", "traction_max", "traction_rate",
            "stop_ramp", "stale", "jump", "length_jump", "length_tolerance", "sensor_gamma", "sensor_velocity",
            "gamma_noise", "velocity_noise", "length_noise",
        ):  # fmt: skip
            object.__setattr__(self, name, v.positive(f"safety.{name}", getattr(self, name)))
        object.__setattr__(self, "traction_step", v.nonnegative("safety.traction_step", self.traction_step))
        for name, bound, scale, unit in _DEVICE_THRESHOLDS:
            value = getattr(self, name)
            if value > bound * (1 + 1e-12):
                raise ValidationError(
                    f"safety.{name}", value, f"at most the device's {bound * scale:.4g} {unit} ({bound:.6g} in SI)"
                )
        if self.sensor_gamma <= self.side_bending:
            raise ValidationError("safety.sensor_gamma", self.sensor_gamma, f"> side_bending = {self.side_bending} rad")
        if self.sensor_velocity <= self.velocity:
            raise ValidationError("safety.sensor_velocity", self.sensor_velocity, f"> velocity = {self.velocity} rad/s")
        self._check_pairs()
        needed = self.traction_max / self.traction_rate
        if self.stop_ramp < needed * (1 - 1e-12):
            raise ValidationError(
                "safety.stop_ramp_s",
                self.stop_ramp,
                f">= traction_max / traction_rate = {needed:.4g} s (the ramp-down must respect the rate limit)",
            )

    def _check_pairs(self) -> None:
        """The load cell's range (inside the device's) and the hold gains."""
        lc = v.vector("safety.load_cell", self.load_cell, 2)
        lo, hi = DEVICE_LOAD_CELL
        if not (lo <= lc[0] < 0.0 < lc[1] <= hi and lc[1] > self.traction_max):
            raise ValidationError(
                "safety.load_cell", lc, f"a range low < 0 < high inside the device's [{lo:g}, {hi:g}] N, high > "
                f"traction_max = {self.traction_max:g} N",
            )  # fmt: skip
        object.__setattr__(self, "load_cell", lc)
        hg = v.vector("safety.hold_gains", self.hold_gains, 2)
        if min(hg) < 0.0:
            raise ValidationError("safety.hold_gains", hg, "gains (Kp, Kd) >= 0")
        object.__setattr__(self, "hold_gains", hg)


def _real(x: Any) -> float | None:
    """``x`` as a float if it is one real number (NaN and inf included), else None (a malformed value).

    Accepted: Python and NumPy reals and 0-d real arrays; refused: bools, None, strings,
    complex numbers, arrays with elements, integers too large for a float.
    """
    if type(x) is float:
        return x
    if isinstance(x, bool | np.bool_) or x is None:
        return None
    if isinstance(x, np.ndarray):
        if x.shape != () or x.dtype.kind not in "fiu":
            return None
        x = x[()]
    if isinstance(x, Real):
        try:
            return float(x)
        except (OverflowError, TypeError, ValueError):
            return None
    return None


def _pair(x: Any) -> np.ndarray | None:
    """``x`` as a float array ``(2,)`` if it is a pair of real numbers, else None."""
    if isinstance(x, np.ndarray):
        if x.shape != (2,) or x.dtype.kind not in "fiu":
            return None
        return x.astype(float)
    if isinstance(x, tuple | list) and len(x) == 2:
        a, b = _real(x[0]), _real(x[1])
        if a is not None and b is not None:
            return np.array([a, b])
    return None


@dataclass(frozen=True)
class Measurement:
    """One sensor sample as it arrives: not validated, since faulty values must reach the checks.

    A field that is not a real number (or, for ``lengths``, a pair of them) is a ``malformed``
    sensor fault at the supervisor, never an exception.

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
        """The motion outputs ``(gamma, gamma_dot)`` a motion controller sees, ``(2,)`` (NaN where malformed)."""
        g, gd = _real(self.gamma), _real(self.gamma_dot)
        return np.array([math.nan if g is None else g, math.nan if gd is None else gd])


@dataclass(frozen=True)
class Command:
    """What the controllers and the tension distribution ask for at one sample.

    Not validated: a malformed field is a ``malformed`` fault at the supervisor.

    Attributes
    ----------
    tensions : tuple of 2 floats
        Commanded cable tensions, N.
    gamma_d : float
        The prescribed side bending at this sample, rad (for the tracking-error check).
    """

    tensions: tuple[float, float]
    gamma_d: float


class _Sample(NamedTuple):
    """A measurement read field by field: floats (NaN where malformed) and the malformed fields' names."""

    time: float
    gamma: float
    gamma_dot: float
    lengths: np.ndarray
    traction: float
    malformed: tuple[str, ...]


_NAN2 = np.full(2, math.nan)
_NAN2.flags.writeable = False


def _read_measurement(m: Any) -> _Sample:
    """The sample's fields as floats; a missing or malformed field is NaN and named."""
    bad: list[str] = []
    values = []
    for name in ("time", "gamma", "gamma_dot", "traction"):
        x = _real(getattr(m, name, None))
        if x is None:
            bad.append(name)
            x = math.nan
        values.append(x)
    lengths = _pair(getattr(m, "lengths", None))
    if lengths is None:
        bad.append("lengths")
        lengths = _NAN2
    return _Sample(values[0], values[1], values[2], lengths, values[3], tuple(bad))


def _read_command(c: Any) -> tuple[np.ndarray, float, tuple[str, ...]]:
    """The command's tensions ``(2,)`` and ``gamma_d`` as floats (NaN where malformed), and the malformed names."""
    bad: list[str] = []
    tau = _pair(getattr(c, "tensions", None))
    if tau is None:
        bad.append("tensions")
        tau = _NAN2.copy()
    gamma_d = _real(getattr(c, "gamma_d", None))
    if gamma_d is None:
        bad.append("gamma_d")
        gamma_d = math.nan
    return tau, gamma_d, tuple(bad)


def _read_request(request: Any) -> tuple[Request | None, bool]:
    """The request as a :class:`Request` (None for none), and whether it was unknown (then a stop)."""
    if request is None:
        return None, False
    try:
        return Request(request), False
    except (ValueError, TypeError):
        return Request.STOP, True


@dataclass(frozen=True)
class SafetyEvent:
    """One entry of the event log.

    Attributes
    ----------
    time : float
        Control time of the sample, s (as given: NaN when it was not a number).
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


#: One trusted sample of the plausibility window: time stamp, gamma, gamma_dot, L_1, L_2, and the
#: rates dL_i/dt = J_i(gamma) gamma_dot the velocity reading gives.
_Trusted = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class SupervisorState:
    """The supervisor's explicit state (what it remembers between samples).

    Attributes
    ----------
    mode : Mode
        ``run``, ``pause``, ``stopping`` or ``stopped``.
    stopped_at : float
        Control time the protective stop started, s (NaN if none, or if that time was not valid).
    stop_periods : int
        Periods since the protective stop started (0 at its first sample): the ramp's clock.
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
    last_time : float
        The last valid control time, s (-inf before the first and after a reset).
    last_sample_time : float
        Time stamp of the last sample, s (-inf before the first).
    last_gamma : float
        Last trusted side bending, rad (NaN before the first).
    last_gamma_dot : float
        Last trusted side-bending rate, rad/s (NaN before the first).
    last_lengths : tuple of 2 floats
        Last trusted cable lengths, m.
    window : tuple
        The last trusted samples of the velocity plausibility check (oldest first), each
        ``(time stamp, gamma, gamma_dot, L_1, L_2, dL_1/dt, dL_2/dt)``.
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
    stop_periods: int = 0
    ramp_from: float = 0.0
    ramp_to: float = 0.0
    hold_gamma: float = math.nan
    hold_traction: float = 0.0
    hold_estimate: float = math.nan
    hold_sample_time: float = -math.inf
    last_time: float = -math.inf
    last_sample_time: float = -math.inf
    last_gamma: float = math.nan
    last_gamma_dot: float = math.nan
    last_lengths: tuple[float, float] = (math.nan, math.nan)
    window: tuple[_Trusted, ...] = ()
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


class _Clock(NamedTuple):
    """The control time of one sample as judged: its value (NaN if none), whether it is valid, the problem."""

    t: float
    valid: bool
    problem: Problem | None


def _finite(x: Any) -> bool:
    """True when ``x`` is a number or an array of numbers, all finite."""
    if isinstance(x, float | int) and not isinstance(x, bool):
        return math.isfinite(x)
    try:
        return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))
    except (TypeError, ValueError):
        return False


#: Sensor problems that still let the pose limits be judged on the sample (a bad time stamp, a velocity
#: that disagrees with the pose): the limits are checked on it too, so that the log names them.
_JUDGED_DESPITE = (EventKind.CLOCK, EventKind.IMPLAUSIBLE_VELOCITY)


def _judged(s: _Sample) -> bool:
    """True when the sample's values are all well-formed and finite (the pose limits can be judged)."""
    values = (s.gamma, s.gamma_dot, s.traction, s.lengths[0], s.lengths[1])
    return all(name == "time" for name in s.malformed) and all(math.isfinite(x) for x in values)


def _show(x: Any) -> str:
    """A short text of any value, for a message (never raises)."""
    try:
        text = repr(x)
    except Exception:  # a value whose repr fails must still be logged
        text = f"<{type(x).__name__}>"
    return text if len(text) <= 40 else text[:37] + "..."


#: The unit tensions of each cable (the traction and the torque of each cable per newton).
_EYE = np.eye(2)
_EYE.flags.writeable = False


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
        Control period, s (> 0); rates are differences over one period, and :meth:`step` must
        be called once a period (the stop's ramp counts the calls).
    """

    robot: Robot
    limits: SafetyLimits
    alpha: float
    dt: float
    _length_range: tuple[float, float] = field(init=False, repr=False, compare=False)
    _floor_range: tuple[float, float] = field(init=False, repr=False, compare=False)
    _jacobian_bounds: tuple[float, float] = field(init=False, repr=False, compare=False)
    _window: int = field(init=False, repr=False, compare=False)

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
        if self.robot.tension_max > DEVICE_TENSION_MAX * (1 + 1e-12):
            raise ValidationError(
                "supervisor.robot.tension_max", self.robot.tension_max, f"at most the device's {DEVICE_TENSION_MAX:g} N"
            )
        object.__setattr__(self, "dt", v.positive("supervisor.dt", self.dt))
        self._set_ranges()

    def _set_ranges(self) -> None:
        """The cable lengths' range, the traction floor's range, the Jacobian's bounds over the sensor's range."""
        grid = np.linspace(-self.limits.sensor_gamma, self.limits.sensor_gamma, 401)
        lengths = self.robot.cable_lengths(grid)
        tol = self.limits.length_tolerance
        object.__setattr__(self, "_length_range", (float(lengths.min()) - tol, float(lengths.max()) + tol))
        floors = self.robot.traction_force(np.full((grid.size, 2), self.robot.tension_min), grid)
        object.__setattr__(self, "_floor_range", (float(np.min(floors)), float(np.max(floors))))
        if self._floor_range[1] >= self.limits.traction_max:
            raise ValidationError(
                "safety.traction_max",
                self.limits.traction_max,
                f"> {self._floor_range[1]:.4g} N, the traction of both cables at tension_min (the stop's floor)",
            )
        jac = self.robot.jacobian(grid)
        curvature = np.abs(np.diff(jac, axis=0)) / (grid[1] - grid[0])
        object.__setattr__(self, "_jacobian_bounds", (float(np.max(np.abs(jac))), float(np.max(curvature)) * 1.1))
        object.__setattr__(self, "_window", max(1, min(100, round(DEVICE_PLAUSIBILITY_WINDOW / self.dt))))

    # ------------------------------------------------------------------ the interface
    @property
    def rest_traction(self) -> float:
        """Traction of both cables at ``tension_min`` with the leg at gamma = 0, N (the device at rest)."""
        return float(self.robot.traction_force(np.full(2, self.robot.tension_min), 0.0))

    @property
    def ramp_periods(self) -> int:
        """Periods a protective stop's ramp-down lasts at least (counted after its first sample).

        One more where a clock that agrees with the count gives an elapsed time a rounding below it.
        """
        return math.ceil(self.limits.stop_ramp / self.dt - 1e-9)

    def velocity_tolerance(self, window: float, period: float, speed: float) -> tuple[float, float]:
        """Tolerances of the velocity plausibility check over a window: ``(pose, cable length)``, rad and m.

        Over trusted samples spanning ``H = window`` s (longest interval ``h = period``), the
        change of the measured pose must equal the trapezoidal integral of the velocity readings,
        and the change of each measured cable length that of ``J_i(gamma) gamma_dot`` (eq. 10),
        to within what the sensors' noise bounds (``gamma_noise`` ``n_g``, ``velocity_noise``
        ``n_v``, ``length_noise`` ``n_L``) and the trapezoid's error allow (twice the error bound
        ``B H h / 4`` of an integrand whose rate is at most ``B``)::

            pose:   2 n_g + H n_v + A H h / 2                                  (A: acceleration limit)
            length: 2 n_L + H (J' n_v + J'' n_g V) + (J'' V^2 + J' A) H h / 2  (V = speed + n_v)

        with ``J'``, ``J''`` the largest ``|J_i|`` and ``|dJ_i/dgamma|`` over the sensor's range and
        ``speed`` the largest velocity reading in the window. With the device's bounds and a 5 ms
        period, a pose moving about 10 deg/s faster or slower than the velocity reading says is
        flagged within the 20 ms window.
        """
        lim = self.limits
        jp, jpp = self._jacobian_bounds
        a = lim.acceleration
        speed_bound = speed + lim.velocity_noise
        pose = 2.0 * lim.gamma_noise + window * lim.velocity_noise + a * window * period / 2.0
        length = (
            2.0 * lim.length_noise
            + window * (jp * lim.velocity_noise + jpp * lim.gamma_noise * speed_bound)
            + (jpp * speed_bound**2 + jp * a) * window * period / 2.0
        )
        return pose, length

    def init_state(self, traction: float | None = None) -> SupervisorState:
        """The state at power-up: running, the device at rest (both cables at ``tension_min``).

        Parameters
        ----------
        traction : float, optional
            The cable traction the device already applies (e.g. holding the leg's own load at
            the start pose before a trial), N, in ``[floor, traction_max]`` with ``floor`` the
            least traction the cables can give anywhere in the sensor's range (both at
            ``tension_min``); default the rest traction.
        """
        if traction is None:
            traction = self.rest_traction
        f = v.real("supervisor.traction", traction)
        low = self._floor_range[0]
        if not low * (1 - 1e-9) <= f <= self.limits.traction_max:
            raise ValidationError(
                "supervisor.traction", f, f"a traction in [{low:.4g}, {self.limits.traction_max:g}] N (the least the "
                "cables can give, both at tension_min, up to traction_max)",
            )  # fmt: skip
        return SupervisorState(last_traction=f, traction_reference=f)

    def reset(self, state: SupervisorState, t: float) -> SupervisorState:
        """Clear a protective stop after its ramp has ended (an explicit operator action).

        Accepted only in mode ``stopped`` (the ramp counted to its end); raises
        :class:`ValidationError` while running, paused or during the ramp-down, and for a
        control time ``t`` that is not a finite number. The applied traction is kept (the next
        commands must start from it, at the rate limit), the event log is kept and the reset
        logged; the sensor and clock memory start afresh, as at power-up.
        """
        if not isinstance(state, SupervisorState) or state.mode != Mode.STOPPED:
            mode = getattr(state, "mode", state)
            left = ""
            if mode == Mode.STOPPING:
                left = f"; the ramp-down has {self.ramp_periods - state.stop_periods} periods to go"
            shown = str(mode) if isinstance(mode, Mode) else _show(mode)
            raise ValidationError("supervisor.reset", shown, f"a completed protective stop (mode stopped){left}")
        x = _real(t)
        if x is None or not math.isfinite(x):
            raise ValidationError("supervisor.reset.t", _show(t), "a finite control time, s")
        event = SafetyEvent(x, EventKind.RESET, {}, "operator reset; normal operation may restart")
        f = state.last_traction
        return SupervisorState(events=(*state.events, event), last_traction=f, traction_reference=f)

    def step(
        self,
        state: SupervisorState,
        t: float,
        measurement: Measurement,
        command: Command,
        request: Request | str | None = None,
    ) -> SupervisorOutput:
        """Check one sample and give the actuators their tensions (see the module docstring); never raises.

        Parameters
        ----------
        state : SupervisorState
        t : float
            Control time, s.
        measurement : Measurement
            The sensor sample that arrived for this period.
        command : Command
            The controllers' tensions and the prescribed ``gamma_d``.
        request : {None, "pause", "resume", "stop", "fault"}
            Operator or patient request (:class:`Request`; ``"stop"``: the emergency switch), or
            ``"fault"``: the device reported a fault. Anything else is a ``malformed`` fault, and stops.
        """
        s = _read_measurement(measurement)
        tau, gamma_d, bad_command = _read_command(command)
        req, unknown = _read_request(request)
        clock = self._clock(state, t)
        if state.stopped:
            return self._hold(self._count(state, clock), clock, s, (), stopping=True)
        pose = self.robot.pose(s.gamma) if math.isfinite(s.gamma) else None  # at the measured pose
        problems = [clock.problem] if clock.problem else []
        problems += self._malformed(s, bad_command, request if unknown else None)
        sensed, trusted = self._check_sensors(state, clock, s, pose)
        problems += sensed
        if all(kind in _JUDGED_DESPITE for kind, _, _ in sensed) and _judged(s):
            problems += self._check_pose(state, s, gamma_d)  # whatever the clocks say
        paused = (state.mode == Mode.PAUSE and req != Request.RESUME) or req == Request.PAUSE
        if not paused:
            problems += self._check_command(state, s, tau, trusted, pose)
        if req == Request.STOP and not unknown:
            problems.append((EventKind.EMERGENCY_STOP, {}, "stop requested (emergency switch)"))
        if req == Request.FAULT:
            problems.append((EventKind.DEVICE_FAULT, {}, "the device reported a fault (the runtime's events name it)"))
        remembered = self._remember(state, clock, s, trusted, pose)
        if problems:
            return self._stop(state, replace(state, **remembered), clock, s, problems, trusted)
        if paused:
            return self._pause(state, replace(state, **remembered), clock, s)
        assert pose is not None  # a sample without problems is trusted: finite
        return self._run(state, remembered, clock, tau, pose)

    # ------------------------------------------------------------------ the clock
    def _clock(self, state: SupervisorState, t: Any) -> _Clock:
        """The control time judged against the last valid one (a ``clock`` problem if it is not valid)."""
        x = _real(t)
        if x is None:
            return _Clock(math.nan, False, (EventKind.CLOCK, {}, f"control time {_show(t)} is not a number"))
        if not math.isfinite(x):
            return _Clock(x, False, (EventKind.CLOCK, {"t": x}, f"control time {x} is not finite"))
        last = state.last_time
        if math.isfinite(last):
            gap = x - last
            if gap < 0.5 * self.dt:
                why = "went back" if gap < 0.0 else "did not advance by half a period"
                return _Clock(x, False, (EventKind.CLOCK, {"t": x, "last_t": last, "gap": gap},
                                         f"control time {why}: {last:.6f} s -> {x:.6f} s"))  # fmt: skip
            if gap > self.dt + DEVICE_CLOCK_GAP:
                return _Clock(
                    x,
                    False,
                    (
                        EventKind.CLOCK,
                        {"t": x, "last_t": last, "gap": gap},
                        f"control time jumped ahead by {gap:.4g} s (one period is {self.dt:g} s)",
                    ),
                )
        return _Clock(x, True, None)

    def _count(self, state: SupervisorState, clock: _Clock) -> SupervisorState:
        """One more period of a stop (the ramp's clock), and the control time if it is valid."""
        last_time = clock.t if clock.valid else state.last_time
        return replace(state, stop_periods=state.stop_periods + 1, last_time=last_time)

    def _malformed(self, s: _Sample, bad_command: tuple[str, ...], request: Any) -> list[Problem]:
        """Missing or malformed fields of the measurement and the command, and an unknown request."""
        names = [f"measurement.{n}" for n in s.malformed] + [f"command.{n}" for n in bad_command]
        out: list[Problem] = []
        if names:
            out.append((EventKind.MALFORMED, {n: math.nan for n in names}, "malformed input: " + ", ".join(names)))
        if request is not None:
            out.append((EventKind.MALFORMED, {}, f"unknown request {_show(request)}: treated as a stop"))
        return out

    # ------------------------------------------------------------------ outcomes
    def _stop(
        self, state: SupervisorState, new_last: SupervisorState, clock: _Clock, s: _Sample, problems: list[Problem],
        trusted: bool,
    ) -> SupervisorOutput:  # fmt: skip
        """Start a protective stop at this sample: log the problems, latch, hold where the leg was."""
        events = tuple(SafetyEvent(clock.t, kind, values, msg) for kind, values, msg in problems)
        hold = s.gamma if trusted else (state.last_gamma if state.trusted else state.hold_gamma)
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
            stopped_at=clock.t if clock.valid else math.nan,
            stop_periods=0,
            ramp_from=ramp_from,
            ramp_to=min(ramp_from, ramp_to) if math.isfinite(ramp_to) else 0.0,
            hold_gamma=float(hold),
            trusted=trusted and state.trusted,
            events=(*state.events, *events),
        )
        return self._hold(stop, clock, s, events, stopping=True)

    def _pause(self, state: SupervisorState, new_last: SupervisorState, clock: _Clock, s: _Sample) -> SupervisorOutput:
        """Hold the force and the leg (a pause starts at the first paused sample, logged)."""
        events: tuple[SafetyEvent, ...] = ()
        if state.mode != Mode.PAUSE:
            events = (
                SafetyEvent(clock.t, EventKind.PAUSE, {"traction": state.last_traction}, "pause: force and leg held"),
            )
            new_last = replace(
                new_last,
                mode=Mode.PAUSE,
                hold_gamma=s.gamma,
                hold_traction=min(state.last_traction, self.limits.traction_max),
            )
        new_last = replace(new_last, events=(*state.events, *events))
        return self._hold(new_last, clock, s, events, stopping=False)

    def _run(
        self, state: SupervisorState, remembered: dict[str, Any], clock: _Clock, tau: np.ndarray, pose: Pose
    ) -> SupervisorOutput:
        """Normal operation: the commanded tensions pass (a resume after a pause is logged); ``remembered``:
        the sample's changes of the state (:meth:`_remember`), ``pose``: the measured pose's kinematics."""
        events: tuple[SafetyEvent, ...] = ()
        if state.mode == Mode.PAUSE:  # resumed
            events = (SafetyEvent(clock.t, EventKind.RESUME, {}, "resume after a pause"),)
        tau_1, tau_2 = float(tau[0]), float(tau[1])
        traction, torque = pose.traction(tau_1, tau_2), pose.torque(tau_1, tau_2)
        out_state = replace(
            state,
            **remembered,
            mode=Mode.RUN,
            last_traction=traction,
            traction_reference=self._next_reference(state, traction),
            events=(*state.events, *events),
        )
        return SupervisorOutput(tau.copy(), traction, torque, Mode.RUN, events, True, out_state)

    # ------------------------------------------------------------------ checks
    def _check_sensors(
        self, state: SupervisorState, clock: _Clock, s: _Sample, pose: Pose | None
    ) -> tuple[list[Problem], bool]:
        """The sensor checks of one sample, and whether the sample can be trusted.

        The time stamp first; then a non-finite or malformed value ends the checks (nothing else
        can be judged); otherwise the sensors' ranges, the jumps since the last trusted sample,
        and (when every reading is in range) the cable lengths against the pose and, if all
        that passed, the velocity against the change of both. A sample is trusted when it
        passed every check and the control time is valid (else its age cannot be judged).
        ``pose``: the kinematics at the measured side bending (None where it is not finite).
        """
        out = [p for p in (self._stamp(state, clock, s),) if p]
        values = {"gamma": s.gamma, "gamma_dot": s.gamma_dot, "traction": s.traction}
        bad = [name for name, x in values.items() if name not in s.malformed and not math.isfinite(x)]
        if "lengths" not in s.malformed and not (math.isfinite(s.lengths[0]) and math.isfinite(s.lengths[1])):
            bad.append("lengths")
        if bad:
            out.append(
                (EventKind.NON_FINITE, {name: math.nan for name in bad}, "non-finite sensor value: " + ", ".join(bad))
            )
        if bad or any(name != "time" for name in s.malformed):
            return out, False
        rng = self._out_of_range(s.gamma, s.gamma_dot, s.lengths, s.traction)
        if rng:
            out.append(rng)
        if state.trusted and math.isfinite(state.last_gamma):
            out += self._jumps(state, s.gamma, s.lengths)
        if rng is None:
            assert pose is not None  # the side bending is finite here
            out += self._length_mismatch(s.lengths, pose)
            if state.trusted and not out:  # a jump or a mismatch is the same discontinuity: reported once
                out += self._implausible_velocity(state, s, pose)
        return out, not out and clock.valid and not s.malformed

    def _stamp(self, state: SupervisorState, clock: _Clock, s: _Sample) -> Problem | None:
        """A sample time stamp that is not finite, goes back or runs ahead (``clock``), or is old (``stale``)."""
        if "time" in s.malformed:
            return None  # reported as malformed
        ts, last, t = s.time, state.last_sample_time, clock.t
        if not math.isfinite(ts):
            return EventKind.CLOCK, {"sample_time": ts}, f"sample time stamp {ts} is not finite"
        if ts < last:
            return (EventKind.CLOCK, {"sample_time": ts, "last_sample_time": last},
                    f"sample time stamp went back by {last - ts:.4g} s ({last:.6f} s -> {ts:.6f} s)")  # fmt: skip
        if clock.valid and ts > t:
            return (EventKind.CLOCK, {"sample_time": ts, "t": t},
                    f"sample time stamp {ts:.6f} s is ahead of the control time {t:.6f} s")  # fmt: skip
        if ts == last or (clock.valid and t - ts > self.limits.stale):
            return (
                EventKind.STALE,
                {"sample_time": ts, "last_sample_time": last, "age": t - ts},
                f"stale sample: time stamp {ts:.4f} s at t = {t:.4f} s",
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
        for i in (0, 1):
            change = float(lengths[i]) - state.last_lengths[i]
            if abs(change) > lim.length_jump:
                jumps[f"length_{i + 1}_change"] = change
        return [(EventKind.JUMP, jumps, "implausible jump: " + ", ".join(jumps))] if jumps else []

    def _length_mismatch(self, lengths: np.ndarray, pose: Pose) -> list[Problem]:
        """Cable lengths that disagree with the measured pose (eq. 3) by more than ``length_tolerance``."""
        residual = (float(lengths[0]) - pose.lengths[0], float(lengths[1]) - pose.lengths[1])
        worst = max(abs(residual[0]), abs(residual[1]))
        if worst <= self.limits.length_tolerance:
            return []
        return [
            (
                EventKind.LENGTH_MISMATCH,
                {"residual_1": residual[0], "residual_2": residual[1]},
                f"cable lengths disagree with the pose by {worst * 1e3:.3g} mm",
            )
        ]

    @staticmethod
    def _trusted_entry(s: _Sample, pose: Pose) -> _Trusted:
        """The plausibility window's entry of a trusted sample (``pose``: the kinematics at its side bending)."""
        jac, gd, lengths = pose.jacobian, s.gamma_dot, s.lengths
        return (s.time, s.gamma, gd, float(lengths[0]), float(lengths[1]), jac[0] * gd, jac[1] * gd)

    def _implausible_velocity(self, state: SupervisorState, s: _Sample, measured: Pose) -> list[Problem]:
        """The velocity reading against the change of the pose and of the cable lengths (:meth:`velocity_tolerance`);
        ``measured``: the kinematics at the sample's side bending."""
        window = state.window[-self._window :]
        if not window or not s.time > window[-1][0]:
            return []
        rows = (*window, self._trusted_entry(s, measured))
        pose = l1 = l2 = longest = speed = 0.0
        for a, b in itertools.pairwise(rows):
            h = b[0] - a[0]
            longest = max(longest, h)
            pose += 0.5 * h * (a[2] + b[2])
            l1 += 0.5 * h * (a[5] + b[5])
            l2 += 0.5 * h * (a[6] + b[6])
            speed = max(speed, abs(a[2]), abs(b[2]))
        first, last = rows[0], rows[-1]
        span = last[0] - first[0]
        r_pose = (last[1] - first[1]) - pose
        r_len = max((last[3] - first[3]) - l1, (last[4] - first[4]) - l2, key=abs)
        tol_pose, tol_len = self.velocity_tolerance(span, longest, speed)
        if abs(r_pose) <= tol_pose and abs(r_len) <= tol_len:
            return []
        return [(
            EventKind.IMPLAUSIBLE_VELOCITY,
            {"gamma_dot": s.gamma_dot, "pose_residual": r_pose, "pose_tolerance": tol_pose,
             "length_residual": r_len, "length_tolerance": tol_len, "window": span},
            f"velocity reading {to_deg(s.gamma_dot):.4g} deg/s disagrees with the pose's change over "
            f"{span * 1e3:.3g} ms by {to_deg(r_pose):.3g} deg (tolerance {to_deg(tol_pose):.3g} deg) or the "
            f"cables' by {r_len * 1e3:.3g} mm (tolerance {tol_len * 1e3:.3g} mm)",
        )]  # fmt: skip

    def _check_pose(self, state: SupervisorState, s: _Sample, gamma_d: float) -> list[Problem]:
        """The limits on the measured pose: acceleration, side bending, velocity, measured traction, tracking error."""
        lim = self.limits
        out: list[Problem] = []
        gamma, gdot = s.gamma, s.gamma_dot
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
        if s.traction > lim.traction_max:
            out.append(
                (
                    EventKind.TRACTION,
                    {"measured": s.traction, "limit": lim.traction_max},
                    f"measured traction {s.traction:.4g} N above {lim.traction_max:.4g} N",
                )
            )
        e = gamma_d - gamma if math.isfinite(gamma_d) else math.inf
        if not abs(e) <= lim.tracking_error:
            out.append(
                (
                    EventKind.TRACKING_ERROR,
                    {"error": e, "limit": lim.tracking_error},
                    f"tracking error {to_deg(e):.3g} deg beyond {to_deg(lim.tracking_error):.3g} deg",
                )
            )
        return out

    def _check_command(
        self, state: SupervisorState, s: _Sample, tau: np.ndarray, trusted: bool, pose: Pose | None
    ) -> list[Problem]:
        """The limits on the commanded tensions: their range, their traction and its rate (``pose``: the
        kinematics at the measured side bending, None where it is not finite)."""
        lim, robot = self.limits, self.robot
        out: list[Problem] = []
        eps = 1e-9 * robot.tension_max
        tau_1, tau_2 = float(tau[0]), float(tau[1])
        low, high = robot.tension_min - eps, robot.tension_max + eps
        if not (math.isfinite(tau_1) and math.isfinite(tau_2) and low <= tau_1 <= high and low <= tau_2 <= high):
            out.append((
                EventKind.TENSION,
                {"tension_1": float(tau[0]), "tension_2": float(tau[1]), "min": robot.tension_min,
                 "max": robot.tension_max},
                f"commanded tensions {tau[0]:.4g}, {tau[1]:.4g} N outside "
                f"[{robot.tension_min:g}, {robot.tension_max:g}] N",
            ))  # fmt: skip
            return out
        if trusted and pose is not None:
            traction = pose.traction(tau_1, tau_2)
        else:  # at the last trusted pose
            gamma = state.last_gamma if math.isfinite(state.last_gamma) else 0.0
            traction = self.robot.pose(gamma).traction(tau_1, tau_2)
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

    def _remember(
        self, state: SupervisorState, clock: _Clock, s: _Sample, trusted: bool, pose: Pose | None
    ) -> dict[str, Any]:
        """The changes of the state that remember this sample (only its time stamp if it is not trusted)
        and the control time (one ``replace`` with the outcome's own changes makes the next state)."""
        last_time = clock.t if clock.valid else state.last_time
        if not trusted or pose is None:
            ts = s.time if math.isfinite(s.time) else state.last_sample_time
            return {"last_time": last_time, "last_sample_time": max(ts, state.last_sample_time), "trusted": False,
                    "window": ()}  # fmt: skip
        return {
            "last_time": last_time,
            "last_sample_time": s.time,
            "last_gamma": s.gamma,
            "last_gamma_dot": s.gamma_dot,
            "last_lengths": (float(s.lengths[0]), float(s.lengths[1])),
            "window": (*state.window[-self._window :], self._trusted_entry(s, pose)),
        }

    # ------------------------------------------------------------------ holding
    def _hold_pose(self, state: SupervisorState, clock: _Clock, s: _Sample) -> tuple[float, float, dict[str, Any]]:
        """The pose a hold feeds back on: ``(gamma, gamma_dot, changes of the state)``.

        A sample is fresh when its time stamp is finite, newer than the last one the hold used,
        not ahead of a valid control time and at most ``stale`` old (never with a bad control
        time). From a fresh sample: the side-bending sensor if it is finite, in range and within
        ``jump`` of the last estimate; else the pose the two cable lengths give (forward
        kinematics, eq. 5-6) if they agree with each other and with the last estimate; else
        nothing new: the last estimate with zero velocity (open loop).
        """
        lim = self.limits
        est = state.hold_estimate if math.isfinite(state.hold_estimate) else state.hold_gamma
        gamma: float | None = None
        gdot = 0.0
        ts = s.time
        fresh = clock.valid and math.isfinite(ts) and state.hold_sample_time < ts <= clock.t
        if fresh and clock.t - ts <= lim.stale:
            if math.isfinite(s.gamma) and abs(s.gamma) <= lim.sensor_gamma and abs(s.gamma - est) <= lim.jump:
                gamma = s.gamma
                if math.isfinite(s.gamma_dot) and abs(s.gamma_dot) <= lim.sensor_velocity:
                    gdot = s.gamma_dot
            elif _finite(s.lengths):
                try:
                    fk = self.robot.forward_kinematics(s.lengths)
                except (KinematicsError, ValidationError, ValueError):
                    fk = None
                if fk is not None and float(fk.max_residual) <= lim.length_tolerance:
                    if abs(float(fk.gamma) - est) <= lim.jump:
                        gamma = float(fk.gamma)
                        gdot = (gamma - est) / self.dt
        if gamma is None:
            return est, 0.0, {"hold_estimate": est}
        return gamma, gdot, {"hold_estimate": gamma, "hold_sample_time": ts}

    def _ramp_target(self, state: SupervisorState, clock: _Clock) -> tuple[float, bool]:
        """The stop ramp's traction after ``state.stop_periods`` periods, and whether the ramp has ended.

        The ramp advances by the periods counted, ``dt`` each. Where a valid clock agrees with
        the count (to 1 ns), its difference is used instead, so that a simulated session keeps
        its numbers to the last bit; no clock value can make the ramp faster or end it early.
        """
        lim = self.limits
        elapsed = state.stop_periods * self.dt
        if clock.valid and math.isfinite(state.stopped_at):
            measured = clock.t - state.stopped_at
            if abs(measured - elapsed) <= 1e-9:
                elapsed = measured
        frac = max(0.0, 1.0 - elapsed / lim.stop_ramp)
        return state.ramp_to + (state.ramp_from - state.ramp_to) * frac, frac == 0.0

    def _hold(
        self, state: SupervisorState, clock: _Clock, s: _Sample, events: tuple[SafetyEvent, ...], *, stopping: bool
    ) -> SupervisorOutput:
        """Tensions that hold the leg at ``state.hold_gamma`` with the traction of the stop or pause.

        ``u = G(gamma) + Kp (hold_gamma - gamma) - Kd gamma_dot`` at the pose of
        :meth:`_hold_pose`. The traction is capped: during a stop at the ramp's value and at the
        last applied traction (never rising), and at least the last less ``rate * dt`` (never
        falling faster than the rate); during a pause it moves towards the held traction by at
        most ``rate * dt``; never above ``traction_max`` nor below the traction of both cables at
        ``tension_min``. The torque is limited to the interval that capped traction allows; if
        the result still exceeded the cap, the tensions move back towards both cables at
        ``tension_min`` until their traction is the cap (the traction limits have priority over
        holding); non-finite tensions are replaced by that floor.
        """
        lim, robot = self.limits, self.robot
        last, step = state.last_traction, lim.traction_rate * self.dt
        if stopping:
            target, ended = self._ramp_target(state, clock)
            if ended and state.mode == Mode.STOPPING:
                state = replace(state, mode=Mode.STOPPED)
            cap = max(min(target, last), last - step)
        else:
            cap = min(max(state.hold_traction, last - step), last + step)
        gamma, gdot, held = self._hold_pose(state, clock, s)
        kp, kd = lim.hold_gains
        u = float(robot.gravity_torque(gamma, self.alpha)) + kp * (state.hold_gamma - gamma) - kd * gdot
        pose, t_min = self.robot.pose(gamma), robot.tension_min
        floor_tau = np.full(2, t_min)
        floor = pose.traction(t_min, t_min)
        cap = max(min(cap, lim.traction_max), floor)
        lo, hi = self._torque_interval(pose, cap)
        u_c = min(max(u, lo), hi) if math.isfinite(u) else pose.torque(t_min, t_min)
        dist = robot.tensions(u_c, cap, gamma)
        tau = np.clip(dist.tensions, t_min, robot.tension_max)
        traction = pose.traction(float(tau[0]), float(tau[1]))
        if not _finite(tau) or not math.isfinite(traction):
            tau, traction = floor_tau, floor  # the floor: validated to be below traction_max
        elif traction > cap + 1e-9 * max(1.0, cap):
            # Back along the segment to the floor (inside the box; traction is linear in the tensions).
            tau = floor_tau + (cap - floor) / (traction - floor) * (tau - floor_tau)
            traction = pose.traction(float(tau[0]), float(tau[1]))
        torque = pose.torque(float(tau[0]), float(tau[1]))
        state = replace(state, **held, last_traction=traction, traction_reference=traction)
        return SupervisorOutput(tau, traction, torque, state.mode, events, not state.stopped, state)

    def _torque_interval(self, pose: Pose, cap: float) -> tuple[float, float]:
        """The generalised torques the tensions in ``[tension_min, tension_max]^2`` give with traction <= ``cap``
        at the pose whose kinematics are ``pose``.

        Traction and torque are linear in the tensions at a fixed pose, so the set of tensions is
        the box cut by a half-plane and the torques are an interval spanned by its vertices.
        """
        robot = self.robot
        a = np.sum(_EYE * np.array(pose.coefficients), axis=-1)  # each cable's traction per newton
        b = -np.sum(_EYE * np.array(pose.jacobian), axis=-1)  # and its torque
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
    request : callable, optional
        ``request(tick) -> Request or None``: the operator's request at each sample (a live
        session's pause, resume or stop), asked once per sample before its checks; none by default.
    """

    supervisor: Supervisor
    request: Callable[[Tick], Request | None] | None = None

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
        """Check the sample (with the operator's request, if any) and give the actuators their tensions."""
        request = None if self.request is None else self.request(tick)
        out = self.supervisor.step(state, tick.now, measurement, command.command, request)
        return out, out.state

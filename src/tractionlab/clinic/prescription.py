"""A therapy prescription: what a therapist sets for one patient's session (paper section II).

A prescription is a TOML file. Angles are in degrees in the file (names end in ``_deg``) and in
radians inside; every other quantity is SI. Parsing is strict: an unknown table or key, a
missing required key, a value of the wrong type or outside its range raises one
:class:`~tractionlab.ValidationError` naming the field (``traction.force_n``), the value and
what was expected.

Tables (``examples/prescription.toml`` shows all of them)::

    [patient]     body_mass, height, sex, age            (de Leva legs, tractionlab.Patient)
                  or [patient.leg] mass, length[, inertia, com_distance][, body_mass, age]
    [limits]      side_bending_deg, extension_deg, velocity_deg_s, acceleration_deg_s2,
                  tracking_error_deg                     (patient-specific, inside the device's)
    [motion]      alpha_deg and type = "pendulum" | "min_jerk" | "csv"
    [traction]    a tractionlab.control.traction profile table (mode = "constant" | "intermittent" |
                  "harmonic" | "steps" and its fields, forces in N or <field>_percent_bw),
                  plus max_n or max_percent_bw and rate_n_s
    [session]     trials, trial_duration_s, dt_s
    [gains]       L, lam, L2, L3, rate                   (CILC eq. 17 and 50, tractionlab.CILCGains;
                                                          paper defaults; "decay", the old name of rate, is read)
    [safety]      stop_ramp_s, stale_s, jump_deg, length_tolerance_mm, tension_min_n, tension_max_n
    [simulation]  seed, gamma_noise_deg, initial_error_deg, [simulation.disturbance]
    [device]      anchor_1, anchor_2                     (default: the anchors of NOTES.md)
    [plant]       the MuJoCo plant to simulate the session on (tractionlab.model.mujoco's [plant]
                  table, read by plant_parameters_from_dict; needs the mujoco extra); absent: the
                  rigid leg integrated by RK4

The device's outer bounds (paper section II.A) are side bending at most 15 deg and extension
at most 50 deg; a patient's limits must lie inside them. Files are read by the strict reader of
:mod:`tractionlab.core.toml` (the one of scenario files too).
"""

from __future__ import annotations

import csv
import enum
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.control.ilc import CILCGains
from tractionlab.control.safety import SafetyLimits, Supervisor
from tractionlab.control.traction import TRACTION_MODES, TractionProfile, traction_profile_from_dict
from tractionlab.core import toml
from tractionlab.core import validation as v
from tractionlab.core.files import read_input, read_toml
from tractionlab.core.toml import Table
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import (
    DEVICE_ACCELERATION,
    DEVICE_EXTENSION,
    DEVICE_JUMP,
    DEVICE_LENGTH_TOLERANCE,
    DEVICE_SIDE_BENDING,
    DEVICE_STALE,
    DEVICE_TENSION_MAX,
    DEVICE_TENSION_MIN,
    DEVICE_TRACTION_MAX,
    DEVICE_VELOCITY,
)
from tractionlab.model.dynamics import Disturbance
from tractionlab.model.mujoco.params import PlantParameters, plant_parameters_from_dict
from tractionlab.model.patient import Patient, Sex
from tractionlab.model.robot import PAPER_ANCHOR_1, PAPER_ANCHOR_2, STANDARD_GRAVITY, Leg, Robot

__all__ = [
    "SAFETY_DEFAULTS",
    "CsvTrajectory",
    "MinimumJerk",
    "MotionType",
    "PatientLimits",
    "Pendulum",
    "Prescription",
    "SafetySettings",
    "SampledTrajectory",
    "SessionPlan",
    "SimulationSettings",
    "TractionPrescription",
    "load_prescription",
    "parse_prescription",
]

#: The device's sensor thresholds (SI, from :mod:`tractionlab.model.device`): a prescription may
#: only make them stricter (SafetySettings).
SAFETY_DEFAULTS = {"stale": DEVICE_STALE, "jump": DEVICE_JUMP, "length_tolerance": DEVICE_LENGTH_TOLERANCE}
#: Largest number of samples in one trial (memory and time bound of a simulated session).
MAX_STEPS_PER_TRIAL = 200_000

#: Keys of prescription files that were renamed (old -> new), per table; the old ones are still read.
RENAMED_KEYS: dict[str, dict[str, str]] = {"gains": {"decay": "rate"}}


class MotionType(enum.StrEnum):
    """The kinds of ``[motion]``: a faded-in sine, minimum-jerk waypoints, or a CSV trajectory."""

    PENDULUM = "pendulum"
    MIN_JERK = "min_jerk"
    CSV = "csv"


def _scaled(name: str, value: Any, scale: float, low: float, high: float, unit: str, low_open: bool = True) -> float:
    """Check ``value * scale`` (the file's unit) against ``[low, high]`` and return ``value`` (SI)."""
    x = v.real(name, value)
    toml.number(low, high, unit, low_open=low_open)(name, x * scale)
    return x


_coordinate = toml.vector(3, -10.0, 10.0, "m")


def _point(name: str, value: Any) -> tuple[float, float, float]:
    x = _coordinate(name, value)
    return (x[0], x[1], x[2])


#: The clinic's ranges of the CILC gains (a study may explore others; a prescription may not).
GAIN_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "L": toml.pair(0.0, 1e5),
    "lam": toml.number(0.0, 10.0),
    "L2": toml.pair(0.0, 1e5),
    "L3": toml.pair(0.0, 1e5),
    "rate": toml.number(0.0, 1e3, "1/s", low_open=True),
}


# ---------------------------------------------------------------------------- parts
@dataclass(frozen=True)
class PatientLimits:
    """Patient-specific limits, inside the device's outer bounds.

    Parameters
    ----------
    side_bending : float
        Largest ``|gamma|``, rad, in (0, 15 deg].
    extension : float
        Largest ``alpha``, rad, in [0, 50 deg].
    velocity : float
        Largest ``|gamma_dot|``, rad/s, in (0, 45 deg/s].
    acceleration : float
        Largest ``|gamma_ddot|``, rad/s^2, in (0, 180 deg/s^2].
    tracking_error : float
        Largest ``|gamma_d - gamma|``, rad, in (0, 10 deg].
    """

    side_bending: float
    extension: float
    velocity: float
    acceleration: float
    tracking_error: float

    def __post_init__(self) -> None:
        bounds = {
            "side_bending": (DEVICE_SIDE_BENDING, "deg", True),
            "extension": (DEVICE_EXTENSION, "deg", False),
            "velocity": (DEVICE_VELOCITY, "deg/s", True),
            "acceleration": (DEVICE_ACCELERATION, "deg/s^2", True),
            "tracking_error": (deg(10.0), "deg", True),
        }
        for name, (high, unit, open_low) in bounds.items():
            key = f"limits.{name}_{unit.replace('/', '_').replace('^', '')}"
            x = v.real(key, getattr(self, name))
            if not ((0.0 < x) if open_low else (0.0 <= x)) or x > high * (1 + 1e-12):
                raise ValidationError(
                    key,
                    to_deg(x),
                    f"a limit in {'(' if open_low else '['}0, {to_deg(high):g}] {unit} (the device's outer bound)",
                )
            object.__setattr__(self, name, x)


@dataclass(frozen=True)
class SampledTrajectory:
    """A desired side-bending trajectory sampled on a time grid.

    Attributes
    ----------
    t : numpy.ndarray
        Times, s, ``(n,)``.
    gamma, gamma_dot, gamma_ddot : numpy.ndarray
        ``gamma_d`` (rad), its velocity (rad/s) and acceleration (rad/s^2), ``(n,)`` each.
    """

    t: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    gamma_ddot: np.ndarray


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk step ``10 s^3 - 15 s^4 + 6 s^5`` on [0, 1] and its first two derivatives in s."""
    s = np.clip(s, 0.0, 1.0)
    return (
        s**3 * (10.0 - 15.0 * s + 6.0 * s * s),
        30.0 * s * s * (1.0 - s) ** 2,
        60.0 * s * (1.0 - s) * (1.0 - 2.0 * s),
    )


@dataclass(frozen=True)
class Pendulum:
    """``gamma_d(t) = e(t) amplitude sin(2 pi t / period)``, with a smooth fade-in ``e``.

    The paper's study uses ``15 deg sin(2 pi t / 10 s)`` (NOTES.md). ``e`` is a minimum-jerk
    step from 0 to 1 over ``fade_in`` seconds, so that the leg starts at rest; ``fade_in = 0``
    gives the paper's pure sine (which starts with a velocity).

    Parameters
    ----------
    amplitude : float
        rad, > 0.
    period : float
        s, > 0.
    fade_in : float
        s, >= 0.
    """

    amplitude: float
    period: float
    fade_in: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", v.positive("motion.amplitude", self.amplitude))
        object.__setattr__(self, "period", v.positive("motion.period", self.period))
        object.__setattr__(self, "fade_in", v.nonnegative("motion.fade_in", self.fade_in))

    def reference(self, t: Any) -> SampledTrajectory:
        """Sample the trajectory at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        w = 2.0 * math.pi / self.period
        a = self.amplitude
        if self.fade_in > 0.0:
            e, de, dde = _smoothstep(t / self.fade_in)
            de, dde = de / self.fade_in, dde / self.fade_in**2
        else:
            e, de, dde = np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
        s, c = np.sin(w * t), np.cos(w * t)
        return SampledTrajectory(
            t=t,
            gamma=a * e * s,
            gamma_dot=a * (de * s + e * w * c),
            gamma_ddot=a * (dde * s + 2.0 * de * w * c - e * w * w * s),
        )


@dataclass(frozen=True)
class MinimumJerk:
    """Rest-to-rest minimum-jerk segments through waypoints; the last pose is held.

    Parameters
    ----------
    times : tuple of float
        Waypoint times, s, strictly increasing, the first 0.
    angles : tuple of float
        Side bending at each waypoint, rad.
    """

    times: tuple[float, ...]
    angles: tuple[float, ...]

    def __post_init__(self) -> None:
        t = tuple(v.nonnegative(f"motion.waypoints[{i}][0]", x) for i, x in enumerate(self.times))
        g = tuple(v.real(f"motion.waypoints[{i}][1]", x) for i, x in enumerate(self.angles))
        if len(t) < 2 or len(t) != len(g):
            raise ValidationError("motion.waypoints", len(t), "at least 2 waypoints [t_s, gamma_deg]")
        if t[0] != 0.0:
            raise ValidationError("motion.waypoints[0][0]", t[0], "0 s (the first waypoint starts the trial)")
        for i in range(1, len(t)):
            if not t[i] - t[i - 1] >= 1e-2:
                raise ValidationError(f"motion.waypoints[{i}][0]", t[i], f"a time >= {t[i - 1] + 1e-2:g} s")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "angles", g)

    def reference(self, t: Any) -> SampledTrajectory:
        """Sample the trajectory at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        times = np.asarray(self.times)
        angles = np.asarray(self.angles)
        j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        t0, t1 = times[j], times[j + 1]
        g0, g1 = angles[j], angles[j + 1]
        d = t1 - t0
        s, ds, dds = _smoothstep((t - t0) / d)
        return SampledTrajectory(
            t=t, gamma=g0 + (g1 - g0) * s, gamma_dot=(g1 - g0) * ds / d, gamma_ddot=(g1 - g0) * dds / d**2
        )


@dataclass(frozen=True)
class CsvTrajectory:
    """A trajectory read from a CSV file with columns ``t_s, gamma_deg`` (a header line allowed).

    Interpolated by a cubic spline (scipy, not-a-knot), which also gives the velocity and
    acceleration; held at the last sample after the end.

    Parameters
    ----------
    times : numpy.ndarray
        s, strictly increasing from 0.
    angles : numpy.ndarray
        rad.
    source : str
        The file it came from.
    """

    times: np.ndarray
    angles: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        t = v.finite_array("motion.file", self.times)
        g = v.finite_array("motion.file", self.angles)
        if t.ndim != 1 or t.shape != g.shape or t.size < 4:
            raise ValidationError("motion.file", self.source, "a CSV file of at least 4 rows t_s, gamma_deg")
        if t[0] != 0.0:
            raise ValidationError("motion.file", self.source, f"a first time of 0 s (it is {t[0]:g} s)")
        if not np.all(np.diff(t) >= 1e-4):
            k = int(np.argmin(np.diff(t))) + 1
            raise ValidationError("motion.file", self.source, f"strictly increasing times (row {k + 1}: {t[k]:g} s)")
        t.flags.writeable = False
        g.flags.writeable = False
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "angles", g)

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> CsvTrajectory:
        """Read ``t_s, gamma_deg`` rows; refuses a missing, binary, special or malformed file."""
        p = Path(path)
        try:
            text = read_input(p, field="motion.file", what="CSV file").decode("utf-8")
        except UnicodeDecodeError:
            raise ValidationError("motion.file", str(p), "a readable UTF-8 CSV file (UnicodeDecodeError)") from None
        try:
            rows = _csv_rows(str(p), csv.reader(io.StringIO(text, newline="")))
        except csv.Error as err:
            raise ValidationError("motion.file", str(p), f"a readable UTF-8 CSV file ({type(err).__name__})") from None
        if not rows:
            raise ValidationError("motion.file", str(p), "a CSV file of at least 4 rows t_s, gamma_deg")
        arr = np.asarray(rows, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValidationError("motion.file", str(p), "finite numbers (no NaN or infinity)")
        if np.any(np.abs(arr[:, 1]) > 90.0):
            raise ValidationError("motion.file", str(p), "angles in [-90, 90] deg")
        return cls(times=arr[:, 0], angles=deg(arr[:, 1]), source=str(p))

    def reference(self, t: Any) -> SampledTrajectory:
        """Sample the trajectory at times ``t`` (s)."""
        from scipy.interpolate import CubicSpline

        t = np.asarray(t, dtype=float)
        spline = CubicSpline(self.times, self.angles)
        tc = np.clip(t, self.times[0], self.times[-1])
        inside = (t <= self.times[-1]).astype(float)
        return SampledTrajectory(
            t=t, gamma=spline(tc), gamma_dot=spline(tc, 1) * inside, gamma_ddot=spline(tc, 2) * inside
        )


def _csv_rows(source: str, reader: Any) -> list[tuple[float, float]]:
    """The ``(t_s, gamma_deg)`` rows of a CSV reader (blank lines skipped, one header line allowed)."""
    rows: list[tuple[float, float]] = []
    for n, row in enumerate(reader, start=1):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 2:
            raise ValidationError("motion.file", source, f"2 columns t_s, gamma_deg (row {n}: {row!r:.60})")
        try:
            rows.append((float(row[0]), float(row[1])))
        except ValueError:
            if n == 1 and not rows:
                continue  # a header line
            raise ValidationError("motion.file", source, f"numbers in row {n} (got {row!r:.60})") from None
        if len(rows) > MAX_STEPS_PER_TRIAL:
            raise ValidationError("motion.file", source, f"at most {MAX_STEPS_PER_TRIAL} rows")
    return rows


Motion = Pendulum | MinimumJerk | CsvTrajectory


@dataclass(frozen=True)
class TractionPrescription:
    """The traction of each trial: a :mod:`tractionlab.control.traction` profile, a maximum and a rate limit.

    The profile's clock restarts at the start of every trial; it must end within the trial
    (``profile.duration <= session.trial_duration``), so that every trial ends with the force off.

    Parameters
    ----------
    profile : tractionlab.control.traction.TractionProfile
        Constant, intermittent, harmonic or step traction with its ramp-up, hold and ramp-down.
    maximum : float
        The most this patient may get, N, in (0, 90 kgf]; at least the profile's peak. It is
        the supervisor's traction limit.
    rate_max : float
        The supervisor's limit on the rate of change of the traction, N/s (> 0).
    """

    profile: TractionProfile
    maximum: float
    rate_max: float = 200.0

    def __post_init__(self) -> None:
        if not isinstance(self.profile, TractionProfile):
            raise ValidationError("traction", self.profile, "a tractionlab traction profile")
        mx = v.positive("traction.max_n", self.maximum)
        if mx > DEVICE_TRACTION_MAX * (1 + 1e-12):
            raise ValidationError("traction.max_n", mx, f"at most the device's {DEVICE_TRACTION_MAX:.1f} N (90 kgf)")
        peak = self.profile.peak
        if peak > mx * (1 + 1e-12):
            raise ValidationError(
                "traction.max_n", mx, f"at least the profile's peak force {peak:.4g} N (or lower the profile's forces)"
            )
        object.__setattr__(self, "maximum", mx)
        object.__setattr__(
            self, "rate_max", toml.number(0.0, 1e5, "N/s", low_open=True)("traction.rate_n_s", self.rate_max)
        )

    def force_at(self, t: Any) -> np.ndarray:
        """The traction demand ``F(t)``, N, ``t`` from the start of the trial (s)."""
        return self.profile.force(t)


@dataclass(frozen=True)
class SessionPlan:
    """Trials of the session.

    Parameters
    ----------
    trials : int
        Number of trials, in [1, 100].
    trial_duration : float
        s, > 0.
    dt : float
        Control period, s, in [0.1 ms, 50 ms]; the paper: 5 ms.
    """

    trials: int
    trial_duration: float
    dt: float = 0.005

    def __post_init__(self) -> None:
        toml.whole(1, 100)("session.trials", self.trials)
        toml.number(0.0, 3600.0, "s", low_open=True)("session.trial_duration_s", self.trial_duration)
        toml.number(1e-4, 0.05, "s")("session.dt_s", self.dt)
        n = self.trial_duration / self.dt
        if n < 10 or n > MAX_STEPS_PER_TRIAL:
            raise ValidationError(
                "session.trial_duration_s",
                self.trial_duration,
                f"between 10 and {MAX_STEPS_PER_TRIAL} control periods of dt_s = {self.dt:g} s (it is {n:.4g})",
            )

    @property
    def n_steps(self) -> int:
        """Samples per trial, ``N = round(trial_duration / dt)``."""
        return round(self.trial_duration / self.dt)


@dataclass(frozen=True)
class SafetySettings:
    """Settings of the safety supervisor that a prescription may change.

    A prescription may make a sensor threshold stricter than the device's default, never looser:
    ``stale``, ``jump`` and ``length_tolerance`` are at most their defaults (:data:`SAFETY_DEFAULTS`).

    Parameters
    ----------
    stop_ramp : float
        Time over which a protective stop ramps the traction down, s, in (0, 30].
    stale : float
        Largest age of a sensor sample, s, in (0, 0.02] (a sample whose time does not advance
        is stale at once).
    jump : float
        Largest plausible change of the measured side bending in one period, rad, in (0, 2 deg].
    length_tolerance : float
        Largest disagreement of a measured cable length with the measured pose, m, in (0, 5 mm].
    tension_min, tension_max : float or None
        Cable tension limits, N; None keeps the device's. ``tension_min > 0`` (a cable must
        never go slack) and below ``tension_max``; ``tension_max`` at most the device's.
    """

    stop_ramp: float = 2.0
    stale: float = DEVICE_STALE
    jump: float = DEVICE_JUMP
    length_tolerance: float = DEVICE_LENGTH_TOLERANCE
    tension_min: float | None = None
    tension_max: float | None = None

    def __post_init__(self) -> None:
        _scaled("safety.stop_ramp_s", self.stop_ramp, 1.0, 0.0, 30.0, "s")
        # Only tightening: the device's defaults are the loosest a prescription may set.
        _scaled("safety.stale_s", self.stale, 1.0, 0.0, SAFETY_DEFAULTS["stale"], "s")
        _scaled("safety.jump_deg", self.jump, to_deg(1.0), 0.0, to_deg(SAFETY_DEFAULTS["jump"]), "deg")
        _scaled(
            "safety.length_tolerance_mm", self.length_tolerance, 1e3, 0.0, 1e3 * SAFETY_DEFAULTS["length_tolerance"],
            "mm",
        )  # fmt: skip
        device_max = DEVICE_TENSION_MAX
        if self.tension_max is not None:
            tmax = toml.number(0.0, device_max, "N", low_open=True)("safety.tension_max_n", self.tension_max)
            low = DEVICE_TENSION_MIN if self.tension_min is None else self.tension_min
            if tmax <= low:
                raise ValidationError("safety.tension_max_n", tmax, f"> tension_min = {low:g} N")
        if self.tension_min is not None:
            high = device_max if self.tension_max is None else self.tension_max
            tmin = toml.number(0.0, 5000.0, "N", low_open=True)("safety.tension_min_n", self.tension_min)
            if tmin >= high:
                raise ValidationError("safety.tension_min_n", tmin, f"< tension_max = {high:g} N")


@dataclass(frozen=True)
class SimulationSettings:
    """How the session is simulated (the plant and its sensors); see NOTES.md.

    Parameters
    ----------
    seed : int
        Seed of every random generator of the session.
    gamma_noise : float
        Bound of the uniform output noise on the measured side bending, rad.
    initial_error : float
        Bound of the uniform initial-condition error in side bending, rad.
    disturbance : Disturbance
        ``T_d`` of eq. (11), identical in every trial.
    """

    seed: int = 0
    gamma_noise: float = deg(0.02)
    initial_error: float = deg(0.2)
    disturbance: Disturbance = field(default_factory=lambda: Disturbance(viscous=0.5, coulomb=0.3))

    def __post_init__(self) -> None:
        toml.whole(0, toml.INT64_MAX)("simulation.seed", self.seed)
        _scaled("simulation.gamma_noise_deg", self.gamma_noise, to_deg(1.0), 0.0, 2.0, "deg", low_open=False)
        _scaled("simulation.initial_error_deg", self.initial_error, to_deg(1.0), 0.0, 5.0, "deg", low_open=False)
        if not isinstance(self.disturbance, Disturbance):
            raise ValidationError("simulation.disturbance", self.disturbance, "a tractionlab.Disturbance")


@dataclass(frozen=True)
class Prescription:
    """A whole prescription: patient, robot, limits, motion, traction, session, gains, safety.

    Build it with :func:`load_prescription` (a file) or :func:`parse_prescription` (a dict).

    Attributes
    ----------
    robot : Robot
        The device with this patient's leg (anchors and tension limits of the device).
    body_mass : float or None
        kg; needed for forces in percent of body weight.
    age : float or None
        Years (informational).
    limits : PatientLimits
    alpha : float
        The extension (frame tilt) of the session, rad, inside ``limits.extension``.
    motion : Pendulum, MinimumJerk or CsvTrajectory
    traction : TractionPrescription
    session : SessionPlan
    gains : CILCGains
        The CILC's gains, inside the clinic's ranges (:data:`GAIN_CHECKS`).
    safety : SafetySettings
    simulation : SimulationSettings
    source : str
        Where it was read from.
    plant_parameters : PlantParameters or None
        The ``[plant]`` table: the session is simulated on the MuJoCo plant with these parameters
        (:class:`tractionlab.model.mujoco.MujocoPlant`); None (no table): on the rigid leg (RK4).
        Its time step must divide the sample time ``session.dt_s``.
    """

    robot: Robot
    body_mass: float | None
    age: float | None
    limits: PatientLimits
    alpha: float
    motion: Motion
    traction: TractionPrescription
    session: SessionPlan
    gains: CILCGains = field(default_factory=CILCGains)
    safety: SafetySettings = field(default_factory=SafetySettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    source: str = ""
    plant_parameters: PlantParameters | None = None

    def __post_init__(self) -> None:
        duration = self.traction.profile.duration
        if duration > self.session.trial_duration * (1 + 1e-12):
            raise ValidationError(
                "session.trial_duration_s",
                self.session.trial_duration,
                f"at least the traction profile's ramp_up + hold + ramp_down = {duration:g} s",
            )
        if not 0.0 <= self.alpha <= self.limits.extension * (1 + 1e-12):
            raise ValidationError(
                "motion.alpha_deg",
                to_deg(self.alpha),
                f"an extension in [0, {to_deg(self.limits.extension):g}] deg (limits.extension_deg)",
            )
        if not isinstance(self.gains, CILCGains):
            raise ValidationError("gains", self.gains, "a tractionlab.CILCGains")
        for name, check in GAIN_CHECKS.items():
            check(f"gains.{name}", getattr(self.gains, name))
        _check_plant(self.plant_parameters, self.session.dt)

    def reference(self) -> SampledTrajectory:
        """The desired trajectory on the control grid ``k dt``, ``k = 0..N``."""
        t = self.session.dt * np.arange(self.session.n_steps + 1)
        return self.motion.reference(t)

    def traction_profile(self) -> np.ndarray:
        """The traction demand on the control grid, N, ``(N + 1,)``."""
        t = self.session.dt * np.arange(self.session.n_steps + 1)
        return self.traction.force_at(t)

    def safety_limits(self) -> SafetyLimits:
        """The limits this prescription sets (patient limits, traction maximum and rate, safety table).

        The hold gains stay the defaults, whatever feedback gains the prescription's CILC uses
        (a prescription without feedback must not leave a stop without a hold).
        """
        lim, s = self.limits, self.safety
        return SafetyLimits(
            side_bending=lim.side_bending,
            velocity=lim.velocity,
            acceleration=lim.acceleration,
            tracking_error=lim.tracking_error,
            traction_max=self.traction.maximum,
            traction_rate=self.traction.rate_max,
            stop_ramp=s.stop_ramp,
            stale=s.stale,
            jump=s.jump,
            length_tolerance=s.length_tolerance,
        )

    def supervisor(self) -> Supervisor:
        """The safety supervisor this prescription sets up (its limits validated together)."""
        return Supervisor(robot=self.robot, limits=self.safety_limits(), alpha=self.alpha, dt=self.session.dt)


def _check_plant(plant: Any, dt: float) -> None:
    """The ``[plant]`` parameters (or None), their time step a whole fraction of the sample time."""
    if plant is None:
        return
    if not isinstance(plant, PlantParameters):
        raise ValidationError("plant", plant, "a tractionlab.model.mujoco.PlantParameters or None")
    n = round(dt / plant.timestep)
    if n < 1 or abs(n * plant.timestep - dt) > 1e-9 * dt:
        raise ValidationError("plant.timestep", plant.timestep, f"a whole fraction of session.dt_s = {dt:g} s")


# ---------------------------------------------------------------------------- parsing
def _parse_explicit_leg(tab: Table, leg_tab: Table) -> tuple[Leg, float | None, float | None]:
    mass = leg_tab.get("mass", toml.number(1.0, 200.0, "kg"))
    length = leg_tab.get("length", toml.number(0.3, 1.5, "m"))
    rod = Leg.slender_rod(mass, length)
    inertia = leg_tab.get("inertia", v.positive, rod.inertia)
    com = leg_tab.get("com_distance", v.positive, rod.com_distance)
    leg_tab.done()
    leg = _with_prefix("patient.leg", lambda: Leg(mass=mass, length=length, inertia=inertia, com_distance=com))
    body_mass = tab.get("body_mass", toml.number(20.0, 300.0, "kg"), None)
    age = tab.get("age", toml.number(0.0, 120.0, "years"), None)
    for key in ("height", "sex"):
        if key in tab.data:
            raise ValidationError(f"patient.{key}", tab.data[key], "no value: an explicit [patient.leg] is given")
    return leg, body_mass, age


def _parse_patient(tab: Table) -> tuple[Leg, float | None, float | None]:
    leg_tab = tab.table("leg")
    if leg_tab is not None:
        leg, body_mass, age = _parse_explicit_leg(tab, leg_tab)
        tab.done()
        return leg, body_mass, age
    body_mass = tab.get("body_mass", v.real)
    height = tab.get("height", v.real)
    sex = tab.get("sex", toml.choice(Sex))
    age = tab.get("age", v.real, None)
    tab.done()
    patient = Patient(body_mass=body_mass, height=height, sex=sex, age=age)
    return patient.leg, patient.body_mass, patient.age


def _with_prefix(prefix: str, build: Callable[[], Any]) -> Any:
    try:
        return build()
    except ValidationError as err:
        name = err.field.split(".", 1)[-1]
        raise ValidationError(f"{prefix}.{name}", err.value, err.expected) from None


def _parse_limits(lim: Table) -> PatientLimits:
    limits = PatientLimits(
        side_bending=lim.angle("side_bending_deg", v.real),
        extension=lim.angle("extension_deg", v.real),
        velocity=lim.angle("velocity_deg_s", v.real, to_deg(DEVICE_VELOCITY) / 2),
        acceleration=lim.angle("acceleration_deg_s2", v.real, to_deg(DEVICE_ACCELERATION) / 2),
        tracking_error=lim.angle("tracking_error_deg", v.real, 3.0),
    )
    lim.done()
    return limits


def _force(tab: Table, stem: str, body_weight: float | None, default: float | None = None) -> float | None:
    """``stem_n`` or ``stem_percent_bw`` (exactly one), in N."""
    has_n, has_pct = tab.has(f"{stem}_n"), tab.has(f"{stem}_percent_bw")
    if has_n and has_pct:
        raise ValidationError(tab.name(f"{stem}_n"), tab.data[f"{stem}_n"], f"either {stem}_n or {stem}_percent_bw")
    if has_n:
        return tab.get(f"{stem}_n", toml.number(0.0, 1e4, "N"))
    if has_pct:
        pct = tab.get(f"{stem}_percent_bw", toml.number(0.0, 100.0, "%"))
        if body_weight is None:
            raise ValidationError(
                tab.name(f"{stem}_percent_bw"), pct, f"{stem}_n, or a patient.body_mass for a percent of body weight"
            )
        return pct / 100.0 * body_weight
    if default is None:
        raise ValidationError(tab.name(f"{stem}_n"), None, f"a value ({stem}_n or {stem}_percent_bw is required)")
    return default


def _read_pendulum(tab: Table, base_dir: Path) -> Motion:
    amplitude = tab.angle("amplitude_deg", toml.number(0.0, 90.0, "deg", low_open=True))
    period = tab.get("period_s", toml.number(0.1, 3600.0, "s"))
    fade = tab.get("fade_in_s", toml.number(0.0, 3600.0, "s"), period)
    return Pendulum(amplitude=amplitude, period=period, fade_in=fade)


def _read_min_jerk(tab: Table, base_dir: Path) -> Motion:
    pts = tab.get("waypoints", toml.pairs(-1e5, 1e5, min_len=2, what="[t_s, gamma_deg]"))
    for i, (_, g) in enumerate(pts):
        if abs(g) > 90.0:
            raise ValidationError(f"motion.waypoints[{i}][1]", g, "an angle in [-90, 90] deg")
    return MinimumJerk(times=tuple(p[0] for p in pts), angles=tuple(deg(p[1]) for p in pts))


def _read_csv_motion(tab: Table, base_dir: Path) -> Motion:
    p = Path(tab.get("file", toml.text(what="a non-empty file name")))
    return CsvTrajectory.read(p if p.is_absolute() else base_dir / p)


#: How each kind of motion is read.
_MOTION_READERS: dict[MotionType, Callable[[Table, Path], Motion]] = {
    MotionType.PENDULUM: _read_pendulum,
    MotionType.MIN_JERK: _read_min_jerk,
    MotionType.CSV: _read_csv_motion,
}


def _parse_motion(tab: Table, base_dir: Path) -> tuple[Motion, float]:
    alpha = tab.angle("alpha_deg", toml.number(0.0, 90.0, "deg"))
    kind = tab.get("type", toml.choice(MotionType))
    motion = _MOTION_READERS[kind](tab, base_dir)
    tab.done()
    return motion, alpha


def _parse_traction(tab: Table, body_mass: float | None) -> TractionPrescription:
    if "body_mass" in tab.data:
        raise ValidationError(
            "traction.body_mass",
            tab.data["body_mass"],
            "no value: the patient's body mass (patient.body_mass) is the one",
        )
    data = dict(tab.data)
    body_weight = None if body_mass is None else body_mass * STANDARD_GRAVITY
    maximum = _force(tab, "max", body_weight)
    rate = tab.get("rate_n_s", v.real, 200.0)
    for key in ("max_n", "max_percent_bw", "rate_n_s"):
        data.pop(key, None)
    mode = data.get("mode")
    if not isinstance(mode, str):
        raise ValidationError("traction.mode", mode, f"one of {sorted(TRACTION_MODES)}")
    profile = traction_profile_from_dict(data, body_mass=body_mass, where="traction")
    assert maximum is not None  # _force without a default returns a force or raises
    return TractionPrescription(profile=profile, maximum=maximum, rate_max=rate)


def _parse_session(ses: Table) -> SessionPlan:
    session = SessionPlan(
        trials=ses.get("trials", v.integer),
        trial_duration=ses.get("trial_duration_s", v.real),
        dt=ses.get("dt_s", v.real, 0.005),
    )
    ses.done()
    return session


def _parse_gains(gt: Table) -> CILCGains:
    base = CILCGains()
    return CILCGains(**{name: gt.get(name, check, getattr(base, name)) for name, check in GAIN_CHECKS.items()})


def _parse_safety(st: Table) -> SafetySettings:
    base = SafetySettings()
    return SafetySettings(
        stop_ramp=st.get("stop_ramp_s", v.real, base.stop_ramp),
        stale=st.get("stale_s", v.real, base.stale),
        jump=st.angle("jump_deg", v.real, to_deg(base.jump)),
        length_tolerance=1e-3 * st.get("length_tolerance_mm", v.real, 1e3 * base.length_tolerance),
        tension_min=st.get("tension_min_n", v.real, None),
        tension_max=st.get("tension_max_n", v.real, None),
    )


def _parse_simulation(sm: Table) -> SimulationSettings:
    base = SimulationSettings()
    dist = base.disturbance
    dt_tab = sm.table("disturbance")
    if dt_tab is not None:
        kw = {k: dt_tab.get(k, toml.number(-1e3, 1e3)) for k in _DISTURBANCE_KEYS if dt_tab.has(k)}
        dt_tab.done()
        dist = _with_prefix("simulation.disturbance", lambda: Disturbance(**kw))
    return SimulationSettings(
        seed=sm.get("seed", v.integer, base.seed),
        gamma_noise=sm.angle("gamma_noise_deg", v.nonnegative, to_deg(base.gamma_noise)),
        initial_error=sm.angle("initial_error_deg", v.nonnegative, to_deg(base.initial_error)),
        disturbance=dist,
    )


def _parse_device(dev: Table) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    return dev.get("anchor_1", _point, PAPER_ANCHOR_1), dev.get("anchor_2", _point, PAPER_ANCHOR_2)


def _optional(top: Table, key: str, parse: Callable[[Table], Any], default: Any) -> Any:
    """``parse`` of the optional table ``key`` (strictly: its unknown keys refused), or ``default``."""
    tab = top.table(key, renamed=RENAMED_KEYS.get(key))
    if tab is None:
        return default
    out = parse(tab)
    tab.done()
    return out


def _device_robot(leg: Leg, anchors: tuple[Any, Any], safety: SafetySettings) -> Robot:
    """The device with this patient's leg, its brace at the ankle, and the prescription's tension limits."""
    robot_kw: dict[str, Any] = {"leg": leg, "brace": (0.0, leg.length, 0.0)}
    if safety.tension_min is not None:
        robot_kw["tension_min"] = safety.tension_min
    if safety.tension_max is not None:
        robot_kw["tension_max"] = safety.tension_max
    robot = _with_prefix("device", lambda: Robot(anchor_1=anchors[0], anchor_2=anchors[1], **robot_kw))
    if robot.tension_max > DEVICE_TENSION_MAX * (1 + 1e-12):
        raise ValidationError(
            "safety.tension_max_n", robot.tension_max, f"at most the device's {DEVICE_TENSION_MAX:g} N"
        )
    return robot


def parse_prescription(data: Any, *, base_dir: str | os.PathLike[str] = ".", source: str = "") -> Prescription:
    """Build a :class:`Prescription` from parsed TOML data (see the module docstring).

    Parameters
    ----------
    data : dict
        The TOML document.
    base_dir : path
        Folder against which a relative CSV trajectory file is resolved.
    source : str
        Where the data came from (recorded in the prescription).

    Raises
    ------
    ValidationError
        On the first bad field, naming it, its value and what was expected.
    """
    if not isinstance(data, dict):
        raise ValidationError("prescription", data, "a TOML document of tables")
    toml.check_integers(data)
    top = Table(data)
    leg, body_mass, age = _parse_patient(top.required_table("patient"))
    limits = _parse_limits(top.required_table("limits"))
    motion, alpha = _parse_motion(top.required_table("motion"), Path(base_dir))
    traction = _parse_traction(top.required_table("traction"), body_mass)
    session = _parse_session(top.required_table("session"))
    gains = _optional(top, "gains", _parse_gains, CILCGains())
    safety = _optional(top, "safety", _parse_safety, SafetySettings())
    simulation = _optional(top, "simulation", _parse_simulation, SimulationSettings())
    anchors = _optional(top, "device", _parse_device, (PAPER_ANCHOR_1, PAPER_ANCHOR_2))
    plant = plant_parameters_from_dict(top.raw("plant"), where="plant") if top.has("plant") else None
    top.done()
    return Prescription(
        robot=_device_robot(leg, anchors, safety), body_mass=body_mass, age=age, limits=limits, alpha=alpha,
        motion=motion, traction=traction, session=session, gains=gains, safety=safety, simulation=simulation,
        source=source, plant_parameters=plant,
    )  # fmt: skip


_DISTURBANCE_KEYS = ["viscous", "coulomb", "coulomb_velocity", "bias", "amplitude", "frequency", "phase"]


def load_prescription(path: str | os.PathLike[str]) -> Prescription:
    """Read and validate a prescription TOML file (a relative CSV path is next to it).

    The file must be a regular, readable UTF-8 TOML file (:func:`tractionlab.core.files.read_toml`).
    """
    data = read_toml(path)  # before Path(path): Path("") would be the current folder
    p = Path(path)
    return parse_prescription(data, base_dir=p.parent, source=str(p))

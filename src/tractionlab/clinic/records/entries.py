"""What the record store holds, as frozen dataclasses (no database code here).

Units are SI inside (radians, seconds, newtons, kilograms, metres); times of day are aware
UTC datetimes.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np

from tractionlab.control.ilc import LearningMemory
from tractionlab.control.safety import SafetyEvent
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError

__all__ = [
    "TRACE_NAMES",
    "EventInfo",
    "FeedforwardInfo",
    "IntegrityReport",
    "PatientInfo",
    "PrescriptionInfo",
    "SessionInfo",
    "SessionOutcome",
    "Sex",
    "StartingPoint",
    "TrialData",
    "TrialInfo",
    "TrialOutcome",
]

#: The per-sample arrays stored for each trial (the arrays of a TrialRecord, same names).
TRACE_NAMES = ("t", "x", "y", "gamma_d", "u", "u_b", "tensions_command", "tensions", "traction_demand", "traction",
               "traction_supervisor", "mode")  # fmt: skip
#: A patient id is a pseudonym the clinic chooses: letters, digits, '-' and '.', 1 to 64 of them
#: (FHIR's id type, so that it can be exported as is). Never a name.
PATIENT_ID = re.compile(r"[A-Za-z0-9.\-]{1,64}")
_NOTES_MAX = 4000


class Sex(enum.StrEnum):
    """A patient's sex as FHIR's AdministrativeGender codes it."""

    FEMALE = "female"
    MALE = "male"
    OTHER = "other"
    UNKNOWN = "unknown"


class SessionOutcome(enum.StrEnum):
    """How a session ended (``running`` until it is closed: a crashed session stays so)."""

    RUNNING = "running"
    COMPLETED = "completed"
    STOPPED = "stopped"
    INTERRUPTED = "interrupted"


class TrialOutcome(enum.StrEnum):
    """How a trial ended: it learned, it ran to its end without learning, or a protective stop ended it."""

    LEARNED = "learned"
    NO_LEARNING = "no_learning"
    STOPPED = "stopped"


def parse_enum(kind: type[enum.StrEnum], name: str, value: Any) -> Any:
    """``kind(value)``, or a ValidationError naming ``name`` and listing the known values."""
    try:
        return kind(value)
    except ValueError:
        raise ValidationError(name, value, f"one of {[m.value for m in kind]}") from None


def patient_id(name: str, value: Any) -> str:
    """A valid patient id (see :data:`PATIENT_ID`)."""
    if not isinstance(value, str) or not PATIENT_ID.fullmatch(value):
        raise ValidationError(name, value, "a pseudonymous id of 1-64 letters, digits, '-' or '.' (never a name)")
    return value


def _optional_range(name: str, value: Any, low: float, high: float, unit: str) -> float | None:
    if value is None:
        return None
    x = v.real(name, value)
    if not low <= x <= high:
        raise ValidationError(name, value, f"a number in [{low:g}, {high:g}] {unit} (or nothing)")
    return x


@dataclass(frozen=True)
class PatientInfo:
    """A patient as the store knows them: a pseudonym and what the model needs, no name.

    Attributes
    ----------
    id : str
        The clinic's pseudonymous id (:data:`PATIENT_ID`).
    sex : Sex
    body_mass : float or None
        kg, in [20, 300].
    height : float or None
        m, in [0.5, 2.5].
    notes : str
        Free text (at most 4000 characters); keep identifying details out.
    created_at : datetime or None
        When the store added the patient (None before).
    """

    id: str
    sex: Sex = Sex.UNKNOWN
    body_mass: float | None = None
    height: float | None = None
    notes: str = ""
    created_at: datetime | None = None

    def __post_init__(self) -> None:
        patient_id("patient.id", self.id)
        object.__setattr__(self, "sex", parse_enum(Sex, "patient.sex", self.sex))
        object.__setattr__(self, "body_mass", _optional_range("patient.body_mass", self.body_mass, 20.0, 300.0, "kg"))
        object.__setattr__(self, "height", _optional_range("patient.height", self.height, 0.5, 2.5, "m"))
        if not isinstance(self.notes, str) or len(self.notes) > _NOTES_MAX:
            raise ValidationError("patient.notes", self.notes, f"a text of at most {_NOTES_MAX} characters")


@dataclass(frozen=True)
class PrescriptionInfo:
    """A prescription as stored: its full TOML text, once per patient.

    Attributes
    ----------
    id : int
    patient_id : str
    version : int
        1 for the patient's first prescription, then 2, 3, ... (a text seen before keeps its version).
    sha256 : str
        Of the UTF-8 text.
    toml : str
    source : str
        The file it was read from.
    created_by : str
        Who recorded it (the operating-system user unless told).
    created_at : datetime
    """

    id: int
    patient_id: str
    version: int
    sha256: str
    toml: str
    source: str
    created_by: str
    created_at: datetime


@dataclass(frozen=True)
class _TrialMetrics:
    """The metrics of one trial, the fields :class:`TrialData` (what a trial writes) and
    :class:`TrialInfo` (what the store gives back) share, in this order (see :class:`TrialData`).
    """

    index: int
    start_time: float
    n_samples: int
    rms_error: float
    max_error: float
    mse_gamma: float | None
    mse_gamma_dot: float | None
    max_tensions: tuple[float, float]
    max_traction: float
    outcome: TrialOutcome
    stop_time: float | None


@dataclass(frozen=True)
class TrialData(_TrialMetrics):
    """What one trial writes to the store (one transaction: all of it or nothing).

    Attributes
    ----------
    index : int
        0-based trial number in its session; trials are written in order, without gaps.
    start_time : float
        Session time at the trial's start, s.
    n_samples : int
        Control periods run.
    rms_error, max_error : float
        RMS and largest ``|gamma_d - gamma|`` (true), rad, up to a stop.
    mse_gamma, mse_gamma_dot : float or None
        Mean squared error of each output over the horizon, rad^2 and (rad/s)^2 (None if stopped).
    max_tensions : tuple of 2 floats
        Largest applied tension of each cable, N.
    max_traction : float
        Largest traction at the brace, N.
    outcome : TrialOutcome
    stop_time : float or None
        Time of the protective stop from the trial's start, s (exactly when ``outcome`` is stopped).
    events : tuple of SafetyEvent
    traces : mapping of str to numpy.ndarray
        One array for each name of :data:`TRACE_NAMES`.
    memory : LearningMemory or None
        The learning memory after the trial: given exactly when the trial learned (a stopped
        trial, or one the supervisor did not let learn, teaches nothing).
    """

    events: tuple[SafetyEvent, ...] = ()
    traces: Mapping[str, np.ndarray] = field(default_factory=dict)
    memory: LearningMemory | None = None

    def __post_init__(self) -> None:
        v.integer("trial.index", self.index, minimum=0)
        v.integer("trial.n_samples", self.n_samples, minimum=0)
        outcome = parse_enum(TrialOutcome, "trial.outcome", self.outcome)
        object.__setattr__(self, "outcome", outcome)
        stopped = outcome is TrialOutcome.STOPPED
        if (self.stop_time is not None) != stopped:
            raise ValidationError("trial.stop_time", self.stop_time, "a time exactly when the trial stopped")
        if (self.memory is not None) != (outcome is TrialOutcome.LEARNED):
            raise ValidationError(
                "trial.memory",
                self.memory,
                "a learning memory exactly when the trial learned (a stopped trial never teaches)",
            )
        if self.memory is not None and not isinstance(self.memory, LearningMemory):
            raise ValidationError("trial.memory", self.memory, "a tractionlab LearningMemory")
        for name in ("mse_gamma", "mse_gamma_dot"):
            value = getattr(self, name)
            if stopped and value is not None:
                raise ValidationError(f"trial.{name}", value, "nothing for a stopped trial (its horizon was not run)")
            if not stopped and (value is None or not math.isfinite(value) or value < 0):
                raise ValidationError(f"trial.{name}", value, "a finite number >= 0")
        missing = [name for name in TRACE_NAMES if name not in self.traces]
        if missing or set(self.traces) - set(TRACE_NAMES):
            raise ValidationError("trial.traces", sorted(self.traces), f"exactly the arrays {list(TRACE_NAMES)}")
        if len(self.max_tensions) != 2:
            raise ValidationError("trial.max_tensions", self.max_tensions, "2 numbers (one per cable)")


@dataclass(frozen=True)
class EventInfo:
    """A stored safety event: time (s of session time), kind, message, values (SI)."""

    seq: int
    time: float
    kind: str
    message: str
    values: dict[str, float]


@dataclass(frozen=True, kw_only=True)
class TrialInfo(_TrialMetrics):
    """A stored trial: its metrics (those of :class:`TrialData`, same names and meaning) and where it is.

    The store builds it; the metrics' fields come first, the four below are keyword-only.

    Attributes
    ----------
    id : int
        The trial's id in the store.
    session_id : int
        The id of its session.
    events : tuple of EventInfo
        Its safety events, in order.
    feedforward_version : int or None
        The version of the feedforward it produced (None if it did not learn).
    """

    id: int
    session_id: int
    events: tuple[EventInfo, ...]
    feedforward_version: int | None


@dataclass(frozen=True)
class SessionInfo:
    """A stored session with its trials, in order.

    ``start_feedforward_id`` is the stored feedforward its learning started from (None: fresh,
    or not known), ``start_note`` says so in words.

    ``ended_at`` is None and ``outcome`` ``running`` for a session still running or one whose
    process died; its committed trials are complete all the same.
    """

    id: int
    patient_id: str
    prescription_id: int
    prescription_version: int
    exercise_key: str | None
    device: str
    software_version: str
    trials_planned: int
    start_note: str
    start_feedforward_id: int | None
    started_at: datetime
    ended_at: datetime | None
    outcome: SessionOutcome
    trials: tuple[TrialInfo, ...]


@dataclass(frozen=True)
class FeedforwardInfo:
    """A stored feedforward: which patient, exercise, version, and the trial it comes from."""

    id: int
    patient_id: str
    exercise_key: str
    version: int
    trial_id: int
    session_id: int
    trial_index: int
    created_at: datetime


@dataclass(frozen=True)
class StartingPoint:
    """Where a session of a patient starts learning, and why.

    Attributes
    ----------
    memory : LearningMemory or None
        The learning memory to start from (None: a fresh one, ``u_f = 0``).
    feedforward : FeedforwardInfo or None
        The stored feedforward it is (None for a fresh start).
    reason : str
        One line for the operator.
    """

    memory: LearningMemory | None
    feedforward: FeedforwardInfo | None
    reason: str

    @property
    def fresh(self) -> bool:
        """True when the session starts from zero."""
        return self.memory is None


@dataclass(frozen=True)
class IntegrityReport:
    """The result of :meth:`Store.integrity`: ``problems`` is empty when everything holds."""

    problems: tuple[str, ...]
    trials: int
    feedforwards: int

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

"""From a simulated (or real) session to the store: one transaction per trial.

:class:`SessionRecorder` is what a running session calls after each trial
(``on_trial(trial_record, memory_after)``); :func:`record_session` stores a finished
:class:`~tractionlab.clinic.session.SessionRecord` the same way, trial by trial. Both compute a
trial's metrics with :func:`trial_data`, and both store a feedforward only from a trial that
learned: a stopped trial, or one the supervisor did not let learn, leaves the patient's latest
feedforward as it was.

A session that starts from the store::

    store = Store.open(db)
    start = store.starting_point(patient, exercise_of(prescription))   # the last feedforward, or why not
    recorder = SessionRecorder.begin(store, patient, prescription, start=start)
    record = run_session(prescription, memory=start.memory, on_trial=recorder.on_trial)
    recorder.finish(record)
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from tractionlab.clinic.prescription import Prescription, parse_prescription
from tractionlab.clinic.records.entries import TRACE_NAMES, SessionOutcome, StartingPoint, TrialData, TrialOutcome
from tractionlab.clinic.records.exercise import Exercise, exercise_of
from tractionlab.clinic.records.store import Store
from tractionlab.clinic.session import SessionRecord, TrialRecord
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError
from tractionlab.core.version import __version__

__all__ = ["SIMULATED_DEVICE", "SessionRecorder", "prescription_text", "record_session", "trial_data"]

#: The device of a simulated session (the plant of tractionlab.clinic.session).
SIMULATED_DEVICE = "simulation: LegPlant (RK4), ideal actuators, simulated sensors"


def trial_data(
    prescription: Prescription, trial: TrialRecord, memory: LearningMemory, *, start_time: float
) -> TrialData:
    """The metrics, events, traces and (if it learned) memory of one trial, ready for the store.

    Errors are of the true side bending ``gamma_d - gamma``; RMS and maximum run up to a stop
    (then the leg is held), the MSE of each output over the whole horizon ``k = 0..N``
    (undefined for a stopped trial).

    Parameters
    ----------
    prescription : Prescription
        The prescription that runs.
    trial : TrialRecord
        The trial as :func:`run_session` recorded it.
    memory : LearningMemory
        The learning memory after the trial (kept only if the trial learned).
    start_time : float
        Session time at the trial's start, s.

    Returns
    -------
    TrialData
        What the store writes for the trial.
    """
    if not isinstance(trial, TrialRecord):
        raise ValidationError("trial", trial, "a tractionlab TrialRecord")
    n = prescription.session.n_steps
    stopped = trial.stop_index is not None
    end = n + 1 if trial.stop_index is None else trial.stop_index + 1
    e = trial.gamma_d[:end] - trial.x[:end, 0]
    mse_gamma = mse_gamma_dot = None
    if not stopped:
        ref = prescription.reference()
        if trial.x.shape[0] < n + 1:
            raise ValidationError("trial.x", trial.x.shape, f"the {n + 1} samples of a trial that ran its horizon")
        mse_gamma = float(np.mean((ref.gamma - trial.x[: n + 1, 0]) ** 2))
        mse_gamma_dot = float(np.mean((ref.gamma_dot - trial.x[: n + 1, 1]) ** 2))
    if stopped:
        outcome = TrialOutcome.STOPPED
    else:
        outcome = TrialOutcome.LEARNED if trial.learned else TrialOutcome.NO_LEARNING
    tensions = np.asarray(trial.tensions, dtype=float).reshape(-1, 2)
    return TrialData(
        index=trial.index,
        start_time=float(start_time),
        n_samples=int(np.asarray(trial.u).shape[0]),
        rms_error=float(math.sqrt(np.mean(e**2))),
        max_error=float(np.max(np.abs(e))),
        mse_gamma=mse_gamma,
        mse_gamma_dot=mse_gamma_dot,
        max_tensions=(float(np.max(tensions[:, 0], initial=0.0)), float(np.max(tensions[:, 1], initial=0.0))),
        max_traction=float(np.max(trial.traction, initial=0.0)),
        outcome=outcome,
        stop_time=float(trial.t[trial.stop_index]) if trial.stop_index is not None else None,
        events=tuple(trial.events),
        traces={name: np.asarray(getattr(trial, name)) for name in TRACE_NAMES},
        memory=memory if outcome is TrialOutcome.LEARNED else None,
    )


def prescription_text(prescription: Prescription, text: str | None = None) -> str:
    """The TOML text to record for ``prescription``: ``text``, or its source file's.

    The text is parsed again and must give the same :class:`Exercise`, so that the record never
    keeps another plan than the one that ran.

    Parameters
    ----------
    prescription : Prescription
        The prescription that runs.
    text : str, optional
        Its TOML text (default: read from ``prescription.source``).

    Returns
    -------
    str
        The text, checked to describe the same exercise.
    """
    if text is None:
        source = Path(prescription.source) if prescription.source else None
        if source is None or not source.is_file():
            raise ValidationError(
                "prescription_text", prescription.source or None, "the prescription's TOML text (it has no source file)"
            )
        text = source.read_text(encoding="utf-8")
    if not isinstance(text, str):
        raise ValidationError("prescription_text", text, "the prescription's TOML text")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValidationError("prescription_text", prescription.source, f"valid TOML ({err})") from None
    base = Path(prescription.source).parent if prescription.source else Path(".")
    again = parse_prescription(data, base_dir=base, source=prescription.source)
    diff = exercise_of(prescription).differences(exercise_of(again))
    if diff:
        raise ValidationError("prescription_text", prescription.source, "the text of the plan that runs; it differs in "
                              + "; ".join(diff))  # fmt: skip
    return text


class SessionRecorder:
    """Write one session to the store as it runs (open it with :meth:`begin`).

    Parameters
    ----------
    store : Store
        The open store the session is written to.
    session_id : int
        The running session's id (:meth:`Store.begin_session`).
    prescription : Prescription
        The prescription that runs.
    exercise : Exercise
        Its fingerprint (:func:`exercise_of`).

    Attributes
    ----------
    store : Store
        The store.
    session_id : int
        The session's id.
    exercise : Exercise
        The exercise of the session.
    recorded : int
        Trials written so far.
    """

    def __init__(self, store: Store, session_id: int, prescription: Prescription, exercise: Exercise) -> None:
        self.store = store
        self.session_id = session_id
        self.prescription = prescription
        self.exercise = exercise
        self.recorded = 0
        self._t0 = 0.0
        self._closed = False

    @classmethod
    def begin(
        cls,
        store: Store,
        patient_id: str,
        prescription: Prescription,
        *,
        start: StartingPoint | None = None,
        text: str | None = None,
        device: str = SIMULATED_DEVICE,
        trials: int | None = None,
        recorded_by: str = "",
    ) -> SessionRecorder:
        """Record the prescription (once per text) and open a running session of ``patient_id``.

        Parameters
        ----------
        store : Store
            An open record store.
        patient_id : str
            The patient's pseudonymous id.
        prescription : Prescription
            The prescription that runs.
        start : StartingPoint, optional
            Where the session's learning starts (the note kept with it).
        text : str, optional
            The prescription's TOML text (default: its source file's).
        device : str
            The device it runs on (``"simulation"`` by default).
        trials : int, optional
            Trials planned (default the prescription's).
        recorded_by : str
            Who records it (default the operating-system user).

        Returns
        -------
        SessionRecorder
            The recorder of the running session.
        """
        if not isinstance(store, Store):
            raise ValidationError("store", store, "a tractionlab records Store")
        toml = prescription_text(prescription, text)
        info = store.add_prescription(patient_id, toml, source=prescription.source, created_by=recorded_by)
        exercise = exercise_of(prescription)
        start = StartingPoint(None, None, "not given") if start is None else start
        session_id = store.begin_session(
            patient_id, info.id, exercise, device=device, software_version=f"tractionlab {__version__}",
            trials_planned=prescription.session.trials if trials is None else int(trials), start=start,
        )  # fmt: skip
        return cls(store, session_id, prescription, exercise)

    def on_trial(self, trial: TrialRecord, memory: LearningMemory) -> int:
        """Store one trial (call it after each trial with the memory after it); returns the trial's id.

        Parameters
        ----------
        trial : TrialRecord
            The next trial of the session.
        memory : LearningMemory
            The learning memory after it.

        Returns
        -------
        int
            The stored trial's id.
        """
        if self._closed:
            raise ValidationError("session", self.session_id, "a session still open (it was finished)")
        if trial.index != self.recorded:
            raise ValidationError("trial.index", trial.index, f"the next trial of the session, {self.recorded}")
        data = trial_data(self.prescription, trial, memory, start_time=self._t0)
        trial_id = self.store.record_trial(self.session_id, data)
        self.recorded += 1
        self._t0 += len(trial.t) * self.prescription.session.dt  # as run_session counts session time
        return trial_id

    def finish(self, record: SessionRecord | None = None) -> SessionOutcome:
        """Close the session: stopped if a protective stop ended a trial, completed otherwise.

        Parameters
        ----------
        record : SessionRecord, optional
            The session's record (its trials must be those recorded).

        Returns
        -------
        SessionOutcome
            ``stopped`` or ``completed``.
        """
        if record is not None and len(record.trials) != self.recorded:
            raise ValidationError("record", len(record.trials), f"the {self.recorded} trials recorded")
        stopped = record.stopped if record is not None else False
        return self.close(SessionOutcome.STOPPED if stopped else SessionOutcome.COMPLETED)

    def close(self, outcome: SessionOutcome) -> SessionOutcome:
        """Close the session with ``outcome`` (e.g. ``interrupted`` when the run raised).

        Parameters
        ----------
        outcome : SessionOutcome
            How the session ended.

        Returns
        -------
        SessionOutcome
            ``outcome``.
        """
        self.store.end_session(self.session_id, outcome)
        self._closed = True
        return SessionOutcome(outcome)


def record_session(
    store: Store,
    patient_id: str,
    prescription: Prescription,
    record: SessionRecord,
    *,
    start: StartingPoint | None = None,
    text: str | None = None,
    device: str = SIMULATED_DEVICE,
) -> int:
    """Store a finished session trial by trial (one transaction each); returns the session's id.

    ``start`` says where its learning started (the note kept with the session); without it the
    note tells a fresh memory from one handed to :func:`run_session` by other means.

    Parameters
    ----------
    store : Store
        An open record store.
    patient_id : str
        The patient's pseudonymous id.
    prescription : Prescription
        The prescription that runs.
    record : SessionRecord
        The finished session.
    start : StartingPoint, optional
        Where its learning started.
    text : str, optional
        The prescription's TOML text (default: its source file's).
    device : str
        The device it ran on.

    Returns
    -------
    int
        The session's id.
    """
    if not isinstance(record, SessionRecord):
        raise ValidationError("record", record, "a tractionlab SessionRecord")
    if start is None:
        first = record.memories[0]
        fresh = first.trial == 0 and not np.any(first.u_f)
        note = "fresh start" if fresh else f"from a learning memory of {first.trial} trials not from this store"
        start = StartingPoint(None, None, note)
    recorder = SessionRecorder.begin(
        store, patient_id, prescription, start=start, text=text, device=device, trials=record.trials_requested or None
    )
    for i, trial in enumerate(record.trials):
        recorder.on_trial(trial, record.memories[i + 1])
    recorder.finish(record)
    return recorder.session_id

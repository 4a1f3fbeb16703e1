"""Patients and their session records in a database, and learning that carries over.

The record store keeps, for each patient (a pseudonymous id chosen by the clinic), the
prescriptions they were given, their sessions and trials with per-trial metrics, safety
events and per-sample traces, and the feedforward the CILC learned, versioned per exercise.
A new session of the same patient and exercise starts from the last learned feedforward.

This package needs the ``clinic`` extra (``pip install tractionlab[clinic]``: SQLAlchemy,
Alembic, platformdirs, psycopg, fhir.resources, pandas, pyarrow); ``import tractionlab`` does not
import it.

Main entry points: :meth:`Store.open`, :func:`exercise_of`, :meth:`Store.starting_point`,
:class:`SessionRecorder` / :func:`record_session`, :meth:`Store.history`,
:func:`export_fhir`, :func:`export_tables`.
"""

from tractionlab.clinic.records.entries import (
    TRACE_NAMES,
    EventInfo,
    FeedforwardInfo,
    IntegrityReport,
    PatientInfo,
    PrescriptionInfo,
    SessionInfo,
    SessionOutcome,
    Sex,
    StartingPoint,
    TrialData,
    TrialInfo,
    TrialOutcome,
)
from tractionlab.clinic.records.exercise import Exercise, exercise_of
from tractionlab.clinic.records.export import EXPORT_FORMATS, ExportFormat, export_fhir, export_tables, fhir_bundle
from tractionlab.clinic.records.history import History, plot_history
from tractionlab.clinic.records.location import DB_ENV, Location, resolve_location
from tractionlab.clinic.records.recorder import SIMULATED_DEVICE, SessionRecorder, record_session, trial_data
from tractionlab.clinic.records.store import Store

__all__ = [
    "DB_ENV",
    "EXPORT_FORMATS",
    "SIMULATED_DEVICE",
    "TRACE_NAMES",
    "EventInfo",
    "Exercise",
    "ExportFormat",
    "FeedforwardInfo",
    "History",
    "IntegrityReport",
    "Location",
    "PatientInfo",
    "PrescriptionInfo",
    "SessionInfo",
    "SessionOutcome",
    "SessionRecorder",
    "Sex",
    "StartingPoint",
    "Store",
    "TrialData",
    "TrialInfo",
    "TrialOutcome",
    "exercise_of",
    "export_fhir",
    "export_tables",
    "fhir_bundle",
    "plot_history",
    "record_session",
    "resolve_location",
    "trial_data",
]

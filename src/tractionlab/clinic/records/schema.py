"""The record store's tables (SQLAlchemy Core): the schema of the newest migration.

The migrations in ``migrations/versions`` build this schema step by step; a test compares the
database they produce with these tables, on SQLite and on PostgreSQL. Units are SI (radians,
seconds, newtons, kilograms, metres); times of day are UTC.

One patient has prescriptions (each TOML text once, versioned per patient) and sessions; a
session has trials, numbered from 0 without gaps; a trial has its safety events, its traces
(one compressed array per name) and, when it learned, the feedforward it produced. A
feedforward can only point at a trial whose outcome is ``learned``: the pair
``(trial_id, trial_outcome)`` is a foreign key into ``trials`` and ``trial_outcome`` is checked
to be ``learned``, so not even a hand-written SQL statement can store a feedforward from a
stopped trial.
"""

from __future__ import annotations

import enum

import sqlalchemy as sa

from tractionlab.clinic.records.entries import SessionOutcome, Sex, TrialOutcome

__all__ = [
    "METADATA",
    "VERSION_TABLE",
    "exercises",
    "feedforwards",
    "patients",
    "prescriptions",
    "safety_events",
    "sessions",
    "traces",
    "trials",
]

#: Alembic's table of the schema revision (named for tractionlab: a clinic's shared server may
#: hold other applications' tables).
VERSION_TABLE = "tractionlab_alembic_version"

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_N_name)s",
    "pk": "pk_%(table_name)s",
}
METADATA = sa.MetaData(naming_convention=NAMING)


def _values(kind: type[enum.StrEnum]) -> str:
    return ", ".join(f"'{m.value}'" for m in kind)


_ID = 64  # length of a patient id, an exercise key, a SHA-256 in hex
_TIME = sa.DateTime(timezone=True)

patients = sa.Table(
    "patients",
    METADATA,
    sa.Column("id", sa.String(_ID), primary_key=True),
    sa.Column("sex", sa.String(16), nullable=False),
    sa.Column("body_mass", sa.Float, nullable=True),  # kg
    sa.Column("height", sa.Float, nullable=True),  # m
    sa.Column("notes", sa.Text, nullable=False),
    sa.Column("created_at", _TIME, nullable=False),
    sa.CheckConstraint(f"sex IN ({_values(Sex)})", name="sex"),
)

prescriptions = sa.Table(
    "prescriptions",
    METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("patient_id", sa.String(_ID), sa.ForeignKey("patients.id"), nullable=False),
    sa.Column("version", sa.Integer, nullable=False),  # 1, 2, ... per patient
    sa.Column("sha256", sa.String(_ID), nullable=False),
    sa.Column("toml", sa.Text, nullable=False),
    sa.Column("source", sa.Text, nullable=False),
    sa.Column("created_by", sa.String(128), nullable=False),
    sa.Column("created_at", _TIME, nullable=False),
    sa.UniqueConstraint("patient_id", "sha256"),
    sa.UniqueConstraint("patient_id", "version"),
)

exercises = sa.Table(
    "exercises",
    METADATA,
    sa.Column("key", sa.String(_ID), primary_key=True),
    # NULL for exercises first seen by schema revision 0001 (which kept the key alone)
    sa.Column("dt", sa.Float, nullable=True),
    sa.Column("n_steps", sa.Integer, nullable=True),
    sa.Column("reference_sha256", sa.String(_ID), nullable=True),
    sa.Column("geometry_sha256", sa.String(_ID), nullable=True),
    sa.Column("geometry", sa.Text, nullable=True),  # JSON
)

sessions = sa.Table(
    "sessions",
    METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("patient_id", sa.String(_ID), sa.ForeignKey("patients.id"), nullable=False),
    sa.Column("prescription_id", sa.Integer, sa.ForeignKey("prescriptions.id"), nullable=False),
    sa.Column("exercise_key", sa.String(_ID), sa.ForeignKey("exercises.key"), nullable=True),
    sa.Column("device", sa.Text, nullable=False),
    sa.Column("software_version", sa.String(64), nullable=False),
    sa.Column("trials_planned", sa.Integer, nullable=False),
    sa.Column("start_note", sa.Text, nullable=False),
    # the stored feedforward the session's learning started from (NULL: a fresh start)
    sa.Column("start_feedforward_id", sa.Integer, sa.ForeignKey("feedforwards.id", use_alter=True), nullable=True),
    sa.Column("started_at", _TIME, nullable=False),
    sa.Column("ended_at", _TIME, nullable=True),
    sa.Column("outcome", sa.String(16), nullable=False),
    sa.CheckConstraint(f"outcome IN ({_values(SessionOutcome)})", name="outcome"),
    sa.Index(None, "patient_id", "exercise_key"),
)

trials = sa.Table(
    "trials",
    METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("session_id", sa.Integer, sa.ForeignKey("sessions.id"), nullable=False),
    sa.Column("trial_index", sa.Integer, nullable=False),  # 0-based, no gaps within a session
    sa.Column("start_time", sa.Float, nullable=False),  # s of session time
    sa.Column("n_samples", sa.Integer, nullable=False),
    sa.Column("rms_error", sa.Float, nullable=False),  # rad, up to a stop
    sa.Column("max_error", sa.Float, nullable=False),  # rad, up to a stop
    sa.Column("mse_gamma", sa.Float, nullable=True),  # rad^2 over the horizon; NULL if stopped
    sa.Column("mse_gamma_dot", sa.Float, nullable=True),  # (rad/s)^2; NULL if stopped
    sa.Column("max_tension_1", sa.Float, nullable=False),  # N
    sa.Column("max_tension_2", sa.Float, nullable=False),  # N
    sa.Column("max_traction", sa.Float, nullable=False),  # N, at the brace
    sa.Column("outcome", sa.String(16), nullable=False),
    sa.Column("stop_time", sa.Float, nullable=True),  # s from the trial's start
    sa.Column("n_events", sa.Integer, nullable=False),
    sa.Column("n_traces", sa.Integer, nullable=False),
    sa.CheckConstraint(f"outcome IN ({_values(TrialOutcome)})", name="outcome"),
    sa.CheckConstraint("(outcome = 'stopped') = (stop_time IS NOT NULL)", name="stop_time"),
    sa.UniqueConstraint("session_id", "trial_index"),
    sa.UniqueConstraint("id", "outcome"),  # target of feedforwards' (trial_id, trial_outcome)
)

safety_events = sa.Table(
    "safety_events",
    METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("trial_id", sa.Integer, sa.ForeignKey("trials.id"), nullable=False),
    sa.Column("seq", sa.Integer, nullable=False),  # order within the trial
    sa.Column("time", sa.Float, nullable=False),  # s of session time
    sa.Column("kind", sa.String(32), nullable=False),
    sa.Column("message", sa.Text, nullable=False),
    sa.Column("event_values", sa.Text, nullable=False),  # JSON: name -> number (SI)
    sa.UniqueConstraint("trial_id", "seq"),
)

traces = sa.Table(
    "traces",
    METADATA,
    sa.Column("trial_id", sa.Integer, sa.ForeignKey("trials.id"), primary_key=True),
    sa.Column("name", sa.String(32), primary_key=True),
    sa.Column("data", sa.LargeBinary, nullable=False),  # zlib of numpy's .npy bytes
)

feedforwards = sa.Table(
    "feedforwards",
    METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("patient_id", sa.String(_ID), sa.ForeignKey("patients.id"), nullable=False),
    sa.Column("exercise_key", sa.String(_ID), sa.ForeignKey("exercises.key"), nullable=False),
    sa.Column("version", sa.Integer, nullable=False),  # 1, 2, ... per patient and exercise
    sa.Column("trial_id", sa.Integer, nullable=False, unique=True),
    sa.Column("trial_outcome", sa.String(16), nullable=False),
    sa.Column("memory", sa.LargeBinary, nullable=False),  # the LearningMemory after the trial (npz)
    sa.Column("created_at", _TIME, nullable=False),
    sa.CheckConstraint("trial_outcome = 'learned'", name="learned"),
    sa.ForeignKeyConstraint(["trial_id", "trial_outcome"], ["trials.id", "trials.outcome"]),
    sa.UniqueConstraint("patient_id", "exercise_key", "version"),
)

"""Schema revision 0001: patients, prescriptions, sessions, trials, events, traces, feedforwards.

Revision ID: 0001
Revises: (none)
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

_TIME = sa.DateTime(timezone=True)


def upgrade() -> None:
    _patients()
    _prescriptions()
    _sessions()
    _trials()
    _safety_events()
    _traces()
    _feedforwards()


def _patients() -> None:
    op.create_table(
        "patients",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("sex", sa.String(16), nullable=False),
        sa.Column("body_mass", sa.Float, nullable=True),
        sa.Column("height", sa.Float, nullable=True),
        sa.Column("notes", sa.Text, nullable=False),
        sa.Column("created_at", _TIME, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_patients"),
        sa.CheckConstraint("sex IN ('female', 'male', 'other', 'unknown')", name="ck_patients_sex"),
    )


def _prescriptions() -> None:
    op.create_table(
        "prescriptions",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("patient_id", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("toml", sa.Text, nullable=False),
        sa.Column("source", sa.Text, nullable=False),
        sa.Column("created_by", sa.String(128), nullable=False),
        sa.Column("created_at", _TIME, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_prescriptions"),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name="fk_prescriptions_patient_id"),
        sa.UniqueConstraint("patient_id", "sha256", name="uq_prescriptions_patient_id_sha256"),
        sa.UniqueConstraint("patient_id", "version", name="uq_prescriptions_patient_id_version"),
    )


def _sessions() -> None:
    op.create_table(
        "sessions",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("patient_id", sa.String(64), nullable=False),
        sa.Column("prescription_id", sa.Integer, nullable=False),
        sa.Column("device", sa.Text, nullable=False),
        sa.Column("software_version", sa.String(64), nullable=False),
        sa.Column("trials_planned", sa.Integer, nullable=False),
        sa.Column("start_note", sa.Text, nullable=False),
        sa.Column("started_at", _TIME, nullable=False),
        sa.Column("ended_at", _TIME, nullable=True),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_sessions"),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name="fk_sessions_patient_id"),
        sa.ForeignKeyConstraint(["prescription_id"], ["prescriptions.id"], name="fk_sessions_prescription_id"),
        sa.CheckConstraint("outcome IN ('running', 'completed', 'stopped', 'interrupted')", name="ck_sessions_outcome"),
    )


def _trials() -> None:
    op.create_table(
        "trials",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("session_id", sa.Integer, nullable=False),
        sa.Column("trial_index", sa.Integer, nullable=False),
        sa.Column("start_time", sa.Float, nullable=False),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("rms_error", sa.Float, nullable=False),
        sa.Column("max_error", sa.Float, nullable=False),
        sa.Column("mse_gamma", sa.Float, nullable=True),
        sa.Column("mse_gamma_dot", sa.Float, nullable=True),
        sa.Column("max_tension_1", sa.Float, nullable=False),
        sa.Column("max_tension_2", sa.Float, nullable=False),
        sa.Column("max_traction", sa.Float, nullable=False),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.Column("stop_time", sa.Float, nullable=True),
        sa.Column("n_events", sa.Integer, nullable=False),
        sa.Column("n_traces", sa.Integer, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_trials"),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], name="fk_trials_session_id"),
        sa.CheckConstraint("outcome IN ('learned', 'no_learning', 'stopped')", name="ck_trials_outcome"),
        sa.CheckConstraint("(outcome = 'stopped') = (stop_time IS NOT NULL)", name="ck_trials_stop_time"),
        sa.UniqueConstraint("session_id", "trial_index", name="uq_trials_session_id_trial_index"),
        sa.UniqueConstraint("id", "outcome", name="uq_trials_id_outcome"),
    )


def _safety_events() -> None:
    op.create_table(
        "safety_events",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("trial_id", sa.Integer, nullable=False),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("time", sa.Float, nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("event_values", sa.Text, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_safety_events"),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name="fk_safety_events_trial_id"),
        sa.UniqueConstraint("trial_id", "seq", name="uq_safety_events_trial_id_seq"),
    )


def _traces() -> None:
    op.create_table(
        "traces",
        sa.Column("trial_id", sa.Integer, nullable=False),
        sa.Column("name", sa.String(32), nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.PrimaryKeyConstraint("trial_id", "name", name="pk_traces"),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name="fk_traces_trial_id"),
    )


def _feedforwards() -> None:
    op.create_table(
        "feedforwards",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("patient_id", sa.String(64), nullable=False),
        sa.Column("exercise_key", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("trial_id", sa.Integer, nullable=False),
        sa.Column("trial_outcome", sa.String(16), nullable=False),
        sa.Column("memory", sa.LargeBinary, nullable=False),
        sa.Column("created_at", _TIME, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_feedforwards"),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name="fk_feedforwards_patient_id"),
        sa.ForeignKeyConstraint(
            ["trial_id", "trial_outcome"],
            ["trials.id", "trials.outcome"],
            name="fk_feedforwards_trial_id_trial_outcome",
        ),
        sa.CheckConstraint("trial_outcome = 'learned'", name="ck_feedforwards_learned"),
        sa.UniqueConstraint("trial_id", name="uq_feedforwards_trial_id"),
        sa.UniqueConstraint(
            "patient_id", "exercise_key", "version", name="uq_feedforwards_patient_id_exercise_key_version"
        ),
    )


def downgrade() -> None:
    raise NotImplementedError("a record store is never downgraded: restore the copy made before the upgrade")

"""Schema revision 0002: exercises with their components, and where a session's learning started.

Revision 0001 kept only an exercise's key (a hash) with each feedforward. This revision adds
the table ``exercises`` (sample time, number of steps, the hashes of the reference and of the
robot geometry, and the geometry itself) and the column ``sessions.exercise_key``, both
pointing there, so that the store can tell why a patient's last feedforward does not fit a
new session ("sample time 0.01 s there, 0.005 s here"). It also adds
``sessions.start_feedforward_id``: the stored feedforward a session started from (revision
0001 kept that only in the words of ``start_note``).

Data migration: every key found in ``feedforwards`` becomes an exercise whose components are
unknown (NULL); a session gets the key of the feedforwards its trials produced (a session of
revision 0001 that learned nothing keeps NULL: its exercise was not recorded).

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "exercises",
        sa.Column("key", sa.String(64), nullable=False),
        sa.Column("dt", sa.Float, nullable=True),
        sa.Column("n_steps", sa.Integer, nullable=True),
        sa.Column("reference_sha256", sa.String(64), nullable=True),
        sa.Column("geometry_sha256", sa.String(64), nullable=True),
        sa.Column("geometry", sa.Text, nullable=True),
        sa.PrimaryKeyConstraint("key", name="pk_exercises"),
    )
    op.execute("INSERT INTO exercises (key) SELECT DISTINCT exercise_key FROM feedforwards")
    sqlite = op.get_bind().dialect.name == "sqlite"
    if sqlite:
        # SQLite adds a column with its reference in place; recreating the table would drop
        # the parent of trials (batch mode), which the foreign keys forbid.
        op.execute("ALTER TABLE sessions ADD COLUMN exercise_key VARCHAR(64) REFERENCES exercises (key)")
        op.execute("ALTER TABLE sessions ADD COLUMN start_feedforward_id INTEGER REFERENCES feedforwards (id)")
    else:
        op.add_column("sessions", sa.Column("exercise_key", sa.String(64), nullable=True))
        op.create_foreign_key("fk_sessions_exercise_key", "sessions", "exercises", ["exercise_key"], ["key"])
        op.add_column("sessions", sa.Column("start_feedforward_id", sa.Integer, nullable=True))
        op.create_foreign_key(
            "fk_sessions_start_feedforward_id", "sessions", "feedforwards", ["start_feedforward_id"], ["id"]
        )
    op.execute(
        "UPDATE sessions SET exercise_key = (SELECT MIN(f.exercise_key) FROM feedforwards f "
        "JOIN trials t ON t.id = f.trial_id WHERE t.session_id = sessions.id)"
    )
    op.create_index("ix_sessions_patient_id_exercise_key", "sessions", ["patient_id", "exercise_key"])
    # feedforwards has no children: SQLite may recreate it (batch mode) to add the reference,
    # from the table as revision 0001 made it (reflection would lose its CHECK constraint).
    with op.batch_alter_table("feedforwards", recreate="auto", copy_from=_feedforwards_0001()) as batch:
        batch.create_foreign_key("fk_feedforwards_exercise_key", "exercises", ["exercise_key"], ["key"])


def downgrade() -> None:
    raise NotImplementedError("a record store is never downgraded: restore the copy made before the upgrade")


def _feedforwards_0001() -> sa.Table:
    """The table ``feedforwards`` exactly as revision 0001 created it."""
    meta = sa.MetaData()
    for name, key in (("patients", "id"), ("trials", "id")):
        sa.Table(name, meta, sa.Column(key, sa.Integer, primary_key=True), sa.Column("outcome", sa.String(16)))
    return sa.Table(
        "feedforwards",
        meta,
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("patient_id", sa.String(64), nullable=False),
        sa.Column("exercise_key", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("trial_id", sa.Integer, nullable=False),
        sa.Column("trial_outcome", sa.String(16), nullable=False),
        sa.Column("memory", sa.LargeBinary, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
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

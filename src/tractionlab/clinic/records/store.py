"""The record store: patients, prescriptions, sessions, trials and learned feedforwards.

:meth:`Store.open` resolves the database (see :mod:`tractionlab.clinic.records.location`),
opens it and brings its schema to the newest revision with the Alembic migrations shipped in
this package, in one transaction. A database whose revision this version does not know (a
newer tractionlab wrote it) is refused, not touched.

Every public method is one transaction. :meth:`Store.record_trial` writes a trial, its safety
events, its traces and the feedforward it produced together: a process killed at any moment
leaves the trials committed before complete and nothing of the one in progress.

SQLite is opened in WAL mode with ``synchronous=FULL`` (a committed trial survives a power
cut too), foreign keys enforced, and ``BEGIN IMMEDIATE`` transactions (a writer waits up to
``busy_timeout`` for another instead of failing half-way). On PostgreSQL a trial locks its
patient's row, so two devices never hand out the same feedforward version, and the migration
holds an advisory lock.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from tractionlab.clinic.records import schema as db
from tractionlab.clinic.records.codec import array_from_bytes, array_to_bytes, memory_from_bytes, memory_to_bytes
from tractionlab.clinic.records.entries import (
    TRACE_NAMES,
    EventInfo,
    FeedforwardInfo,
    IntegrityReport,
    PatientInfo,
    PrescriptionInfo,
    SessionInfo,
    SessionOutcome,
    StartingPoint,
    TrialData,
    TrialInfo,
    TrialOutcome,
    parse_enum,
    patient_id,
)
from tractionlab.clinic.records.exercise import Exercise
from tractionlab.clinic.records.location import Location, prepare_sqlite_file, resolve_location
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError

if TYPE_CHECKING:
    from tractionlab.clinic.records.history import History

__all__ = ["MIGRATIONS", "Store", "make_engine", "migrate"]

#: The folder of the Alembic migrations (package data).
MIGRATIONS = Path(__file__).resolve().parent / "migrations"
_PG_MIGRATION_LOCK = 0x7472_6C62  # advisory lock id of the migration ("trlb")


def _now() -> datetime:
    return datetime.now(UTC)


def _utc(value: datetime) -> datetime:
    """SQLite hands back naive datetimes: they were written in UTC."""
    return value if value.tzinfo is not None else value.replace(tzinfo=UTC)


def _utc_or_none(value: datetime | None) -> datetime | None:
    return None if value is None else _utc(value)


#: A row as SQLAlchemy hands it back (``.mappings()``).
Row = Mapping[Any, Any]


def _optional(value: float | None) -> float | None:
    return None if value is None else float(value)


class Store:
    """An open record store (use :meth:`open`; close it with :meth:`close` or a ``with`` block).

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        The migrated database's engine (:func:`make_engine`, :func:`migrate`).
    location : Location
        Where it is (:func:`resolve_location`).
    warnings : tuple of str
        Things the operator should know.

    Attributes
    ----------
    location : Location
        Where it is (``location.shown`` is safe to print).
    warnings : tuple of str
        Things the operator should know (e.g. a SQLite file other users can read).
    """

    def __init__(self, engine: Engine, location: Location, warnings: tuple[str, ...] = ()) -> None:
        self.engine = engine
        self.location = location
        self.warnings = warnings

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, db_name: str | os.PathLike[str] | None = None, *, env: Mapping[str, str] | None = None) -> Store:
        """Open the database ``db_name``, ``TRACTIONLAB_DB`` or the default names (created and migrated as needed).

        Parameters
        ----------
        db_name : str or os.PathLike, optional
            A SQLite file or a database URL (default ``TRACTIONLAB_DB``, then the default file).
        env : mapping, optional
            The environment to read ``TRACTIONLAB_DB`` and the default folders from (default ``os.environ``).

        Returns
        -------
        Store
            The open store, migrated to the newest schema.
        """
        location = resolve_location(db_name, env=env)
        warnings = prepare_sqlite_file(location.path) if location.path is not None else ()
        engine = make_engine(location)
        try:
            migrate(engine, shown=location.shown)
        except sa.exc.DBAPIError as err:  # cannot connect, not a database, no permission, ...
            engine.dispose()
            reason = str(err.orig).strip().splitlines()[0] if err.orig is not None else type(err).__name__
            raise ValidationError("db", location.shown, f"a database that can be opened ({reason})") from None
        except BaseException:
            engine.dispose()
            raise
        return cls(engine, location, warnings)

    def revision(self) -> str | None:
        """The database's schema revision (``"0002"`` today).

        Returns
        -------
        str or None
            The revision (None for an empty database).
        """
        from alembic.runtime.migration import MigrationContext

        with self.engine.connect() as conn:
            return MigrationContext.configure(conn, opts={"version_table": db.VERSION_TABLE}).get_current_revision()

    def close(self) -> None:
        """Release the connections."""
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ patients and prescriptions
    def add_patient(self, patient: PatientInfo) -> PatientInfo:
        """Add a patient; an id already in the store is refused.

        Parameters
        ----------
        patient : PatientInfo
            The patient (its ``created_at`` is ignored).

        Returns
        -------
        PatientInfo
            The patient as stored, with ``created_at``.
        """
        if not isinstance(patient, PatientInfo):
            raise ValidationError("patient", patient, "a PatientInfo")
        added = replace(patient, created_at=_now())
        row = {
            "id": added.id, "sex": added.sex.value, "body_mass": added.body_mass, "height": added.height,
            "notes": added.notes, "created_at": added.created_at,
        }  # fmt: skip
        with self.engine.begin() as conn:
            if conn.execute(sa.select(db.patients.c.id).where(db.patients.c.id == patient.id)).first():
                raise ValidationError("patient.id", patient.id, "an id not yet in the store (it is taken)")
            conn.execute(db.patients.insert().values(**row))
        return added

    def patient(self, pid: str) -> PatientInfo:
        """The patient ``pid`` (ValidationError if unknown).

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.

        Returns
        -------
        PatientInfo
            The patient.
        """
        with self.engine.connect() as conn:
            return _patient(conn, pid)

    def patients(self) -> tuple[PatientInfo, ...]:
        """Every patient, by id.

        Returns
        -------
        tuple of PatientInfo
            Every patient in the store, sorted by id.
        """
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(db.patients).order_by(db.patients.c.id)).mappings().all()
        return tuple(_patient_from(r) for r in rows)

    def update_patient(self, patient: PatientInfo) -> PatientInfo:
        """Change a patient's sex, body mass, height and notes; the id and ``created_at`` stay.

        The store keeps no history of a patient's details (only the current ones): what a
        session ran with is in its prescription, which is never changed.

        Parameters
        ----------
        patient : PatientInfo
            The patient's new details (validated when built); ``patient.id`` must be in the
            store (its ``created_at`` is ignored).

        Returns
        -------
        PatientInfo
            The patient as stored now, with the ``created_at`` of when they were added.
        """
        if not isinstance(patient, PatientInfo):
            raise ValidationError("patient", patient, "a PatientInfo")
        values = {"sex": patient.sex.value, "body_mass": patient.body_mass, "height": patient.height,
                  "notes": patient.notes}  # fmt: skip
        query = sa.select(db.patients.c.created_at).where(db.patients.c.id == patient.id)
        with self.engine.begin() as conn:
            created_at = conn.execute(query.with_for_update()).scalar()
            if created_at is None:
                wanted = "the id of a patient in the store (tractionlab patients add)"
                raise ValidationError("patient.id", patient.id, wanted)
            conn.execute(db.patients.update().where(db.patients.c.id == patient.id).values(**values))
        return replace(patient, created_at=_utc(created_at))

    def prescriptions(self, pid: str) -> tuple[PrescriptionInfo, ...]:
        """The patient's prescriptions, newest version first (none: an empty tuple).

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id (ValidationError if unknown).

        Returns
        -------
        tuple of PrescriptionInfo
            Each prescription recorded for the patient with its TOML text, newest version first.
        """
        p = db.prescriptions
        with self.engine.connect() as conn:
            _patient(conn, pid)
            rows = conn.execute(sa.select(p).where(p.c.patient_id == pid).order_by(p.c.version.desc()))
            found = rows.mappings().all()
        return tuple(_prescription_from(r) for r in found)

    def add_prescription(self, pid: str, text: str, *, source: str = "", created_by: str = "") -> PrescriptionInfo:
        """Record a prescription's TOML text for a patient (a text recorded before is returned as it was).

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.
        text : str
            The prescription's TOML text.
        source : str
            The file it was read from.
        created_by : str
            Who records it (default the operating-system user).

        Returns
        -------
        PrescriptionInfo
            The stored prescription (its version per patient).
        """
        if not isinstance(text, str) or not text.strip():
            raise ValidationError("prescription_text", text, "the prescription's TOML text")
        import hashlib

        digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
        p = db.prescriptions
        with self.engine.begin() as conn:
            _patient(conn, pid, lock=True)
            found: Row | None = (
                conn.execute(sa.select(p).where(p.c.patient_id == pid, p.c.sha256 == digest)).mappings().first()
            )
            if found is None:
                last = conn.execute(sa.select(sa.func.max(p.c.version)).where(p.c.patient_id == pid)).scalar()
                row = {
                    "patient_id": pid, "version": (last or 0) + 1, "sha256": digest, "toml": text,
                    "source": str(source), "created_by": created_by or _user(), "created_at": _now(),
                }  # fmt: skip
                new_id = conn.execute(p.insert().values(**row).returning(p.c.id)).scalar_one()
                found = {"id": new_id, **row}
        return _prescription_from(found)

    # ------------------------------------------------------------------ sessions and trials
    def begin_session(
        self,
        pid: str,
        prescription_id: int,
        exercise: Exercise,
        *,
        device: str,
        software_version: str,
        trials_planned: int,
        start: StartingPoint,
    ) -> int:
        """Open a session (outcome ``running``) that starts learning from ``start``; returns its id.

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.
        prescription_id : int
            The id of a prescription recorded for this patient.
        exercise : Exercise
            The exercise of the prescription (:func:`exercise_of`).
        device : str
            The device (``"simulation"``, a rig's name).
        software_version : str
            The tractionlab version.
        trials_planned : int
            Trials the session plans.
        start : StartingPoint
            Where learning starts (:meth:`starting_point`).

        Returns
        -------
        int
            The session's id.
        """
        if not isinstance(exercise, Exercise):
            raise ValidationError("exercise", exercise, "a tractionlab Exercise")
        with self.engine.begin() as conn:
            _patient(conn, pid, lock=True)
            owner = conn.execute(
                sa.select(db.prescriptions.c.patient_id).where(db.prescriptions.c.id == prescription_id)
            ).scalar()
            if owner != pid:
                raise ValidationError("prescription_id", prescription_id, f"a prescription recorded for patient {pid}")
            ff = start.feedforward
            if ff is not None and (ff.patient_id != pid or ff.exercise_key != exercise.key):
                raise ValidationError("start", ff.id, f"a feedforward of patient {pid} for this exercise")
            _put_exercise(conn, exercise)
            return conn.execute(
                db.sessions.insert()
                .values(
                    patient_id=pid, prescription_id=prescription_id, exercise_key=exercise.key, device=device,
                    software_version=software_version, trials_planned=int(trials_planned), start_note=start.reason,
                    start_feedforward_id=None if ff is None else ff.id, started_at=_now(), ended_at=None,
                    outcome=SessionOutcome.RUNNING.value,
                )
                .returning(db.sessions.c.id)
            ).scalar_one()  # fmt: skip

    def record_trial(self, session_id: int, trial: TrialData) -> int:
        """Write one trial with its events, traces and feedforward, in one transaction; returns its id.

        Parameters
        ----------
        session_id : int
            A running session.
        trial : TrialData
            The next trial of that session (its ``index`` the number already recorded).

        Returns
        -------
        int
            The trial's id.
        """
        if not isinstance(trial, TrialData):
            raise ValidationError("trial", trial, "a TrialData")
        with self.engine.begin() as conn:
            ses = _open_session(conn, session_id)
            _patient(conn, ses["patient_id"], lock=True)
            done = conn.execute(
                sa.select(sa.func.count()).select_from(db.trials).where(db.trials.c.session_id == session_id)
            ).scalar_one()
            if trial.index != done:
                raise ValidationError("trial.index", trial.index, f"the next trial of session {session_id}, {done}")
            trial_id = conn.execute(
                db.trials.insert().values(**_trial_row(session_id, trial)).returning(db.trials.c.id)
            )
            trial_id = trial_id.scalar_one()
            if trial.events:
                conn.execute(
                    db.safety_events.insert(), [_event_row(trial_id, i, ev) for i, ev in enumerate(trial.events)]
                )
            conn.execute(
                db.traces.insert(),
                [{"trial_id": trial_id, "name": name, "data": array_to_bytes(np.asarray(trial.traces[name]))}
                 for name in TRACE_NAMES],
            )  # fmt: skip
            if trial.memory is not None:
                _put_feedforward(conn, ses, trial_id, trial.memory)
        return int(trial_id)

    def end_session(self, session_id: int, outcome: SessionOutcome | str) -> None:
        """Close a running session with its outcome.

        Parameters
        ----------
        session_id : int
            A running session.
        outcome : SessionOutcome or str
            How it ended (not ``running``).
        """
        ending: SessionOutcome = parse_enum(SessionOutcome, "outcome", outcome)
        if ending is SessionOutcome.RUNNING:
            raise ValidationError("outcome", ending.value, "how the session ended (not running)")
        with self.engine.begin() as conn:
            _open_session(conn, session_id)
            conn.execute(
                db.sessions.update().where(db.sessions.c.id == session_id).values(ended_at=_now(), outcome=ending.value)
            )

    # ------------------------------------------------------------------ learning across sessions
    def starting_point(self, pid: str, exercise: Exercise) -> StartingPoint:
        """The patient's last learned feedforward for this exercise, or a fresh start and why.

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.
        exercise : Exercise
            The exercise about to be run.

        Returns
        -------
        StartingPoint
            The memory to start from (None: fresh) and the reason in words.
        """
        if not isinstance(exercise, Exercise):
            raise ValidationError("exercise", exercise, "a tractionlab Exercise")
        with self.engine.connect() as conn:
            _patient(conn, pid)
            same = _latest_feedforward(conn, pid, exercise.key)
            if same is not None:
                return _start_from(*same, exercise)
            other = _latest_feedforward(conn, pid, None)
            if other is None:
                return StartingPoint(None, None, f"fresh start: no learned feedforward recorded for patient {pid}")
            info = other[0]
            stored = _exercise(conn, info.exercise_key)
        why = (
            "its exercise was recorded before schema revision 0002, without its components"
            if stored is None
            else "it differs in " + "; ".join(exercise.differences(stored))
        )
        return StartingPoint(
            None,
            None,
            f"fresh start: patient {pid}'s last feedforward (v{info.version}, session {info.session_id}) was "
            f"learned for another exercise: {why}",
        )

    def feedforward(self, feedforward_id: int) -> LearningMemory:
        """The learning memory stored as feedforward ``feedforward_id``.

        Parameters
        ----------
        feedforward_id : int
            A stored feedforward's id.

        Returns
        -------
        LearningMemory
            The memory.
        """
        with self.engine.connect() as conn:
            blob = conn.execute(sa.select(db.feedforwards.c.memory).where(db.feedforwards.c.id == feedforward_id))
            data = blob.scalar()
        if data is None:
            raise ValidationError("feedforward_id", feedforward_id, "the id of a stored feedforward")
        return memory_from_bytes(data)

    def feedforward_of_trial(self, trial_id: int) -> LearningMemory:
        """The learning memory a learned trial produced.

        Parameters
        ----------
        trial_id : int
            A stored trial that learned.

        Returns
        -------
        LearningMemory
            The memory after that trial.
        """
        with self.engine.connect() as conn:
            data = conn.execute(sa.select(db.feedforwards.c.memory).where(db.feedforwards.c.trial_id == trial_id))
            blob = data.scalar()
        if blob is None:
            raise ValidationError("trial_id", trial_id, "the id of a stored trial that learned")
        return memory_from_bytes(blob)

    # ------------------------------------------------------------------ reading
    def sessions(self, pid: str) -> tuple[SessionInfo, ...]:
        """The patient's sessions, oldest first, each with its trials and their events.

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.

        Returns
        -------
        tuple of SessionInfo
            The sessions, oldest first.
        """
        with self.engine.connect() as conn:
            return _sessions(conn, pid)

    def history(self, pid: str) -> History:
        """The patient and their sessions (a table and a figure of their progress).

        Parameters
        ----------
        pid : str
            The patient's pseudonymous id.

        Returns
        -------
        History
            The patient and their sessions.
        """
        from tractionlab.clinic.records.history import History

        with self.engine.connect() as conn:
            return History(patient=_patient(conn, pid), sessions=_sessions(conn, pid))

    def prescription(self, prescription_id: int) -> PrescriptionInfo:
        """A stored prescription.

        Parameters
        ----------
        prescription_id : int
            A stored prescription's id.

        Returns
        -------
        PrescriptionInfo
            The prescription with its TOML text.
        """
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(db.prescriptions).where(db.prescriptions.c.id == prescription_id))
            found = row.mappings().first()
        if found is None:
            raise ValidationError("prescription_id", prescription_id, "the id of a stored prescription")
        return _prescription_from(found)

    def traces(self, trial_id: int) -> dict[str, np.ndarray]:
        """The per-sample arrays of a stored trial (the names of :data:`TRACE_NAMES`).

        Parameters
        ----------
        trial_id : int
            A stored trial's id.

        Returns
        -------
        dict of str to numpy.ndarray
            The arrays by name, SI units (the shapes of the trial record).
        """
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(db.traces.c.name, db.traces.c.data).where(db.traces.c.trial_id == trial_id))
            found = {name: array_from_bytes(data) for name, data in rows}
        if not found:
            raise ValidationError("trial_id", trial_id, "the id of a stored trial")
        return found

    def integrity(self, *, deep: bool = False) -> IntegrityReport:
        """Check the store: the database's own checks (SQLite) and that every committed trial is complete.

        With ``deep`` every trace and feedforward is also decoded.

        Parameters
        ----------
        deep : bool
            Also decode every trace and feedforward.

        Returns
        -------
        IntegrityReport
            The problems found (none: ``ok``) and the counts of trials and feedforwards.
        """
        from tractionlab.clinic.records.checks import integrity_problems

        with self.engine.connect() as conn:
            problems, n_trials, n_ff = integrity_problems(conn, deep=deep)
        return IntegrityReport(problems=tuple(problems), trials=n_trials, feedforwards=n_ff)


# ---------------------------------------------------------------------------- engine and migrations
def make_engine(location: Location) -> Engine:
    """The engine of a resolved database (SQLite: WAL, FULL sync, foreign keys, BEGIN IMMEDIATE).

    Parameters
    ----------
    location : Location
        From :func:`resolve_location`.

    Returns
    -------
    sqlalchemy.engine.Engine
        The engine (SQLite with its pragmas, PostgreSQL with pre-ping).
    """
    if location.backend == "sqlite":
        engine = sa.create_engine(location.url, hide_parameters=True)
        _sqlite_events(engine)
        return engine
    return sa.create_engine(location.url, hide_parameters=True, pool_pre_ping=True)


def migrate(engine: Engine, *, target: str = "head", scripts: Path = MIGRATIONS, shown: str = "") -> str | None:
    """Bring the database to revision ``target`` in one transaction; returns the revision it was at.

    A revision the scripts do not know (a newer tractionlab wrote the database) is refused.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        The database.
    target : str
        The revision to reach (``"head"``: the newest).
    scripts : pathlib.Path
        The Alembic scripts folder.
    shown : str
        The database as named in messages (no password).

    Returns
    -------
    str or None
        The revision the database was at (None for an empty one).
    """
    from alembic import command
    from alembic.config import Config
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    cfg = Config()
    cfg.set_main_option("script_location", str(scripts))
    script = ScriptDirectory.from_config(cfg)
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
        current = MigrationContext.configure(conn, opts={"version_table": db.VERSION_TABLE}).get_current_revision()
        known = {rev.revision for rev in script.walk_revisions()}
        if current is not None and current not in known:
            raise ValidationError(
                "db", shown or engine.url.render_as_string(hide_password=True),
                f"a record store of a schema revision in {sorted(known)} (it is {current!r}: a newer tractionlab "
                "wrote it; open it with that version)",
            )  # fmt: skip
        wanted = script.get_current_head() if target == "head" else target
        if current != wanted:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, target)
    return current


# ---------------------------------------------------------------------------- helpers (one connection)
def _sqlite_events(engine: Engine) -> None:
    """Pragmas on every connection, and transactions SQLAlchemy begins itself (BEGIN IMMEDIATE)."""

    @sa.event.listens_for(engine, "connect")
    def _connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # the driver opens no transaction of its own
        cur = dbapi_connection.cursor()
        mode = cur.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise ValidationError("db", engine.url.database, f"a file SQLite can use in WAL mode (it says {mode!r})")
        for pragma in ("foreign_keys=ON", "synchronous=FULL", "busy_timeout=30000"):
            cur.execute(f"PRAGMA {pragma}")
        cur.close()

    @sa.event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE")


def _user() -> str:
    import getpass

    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no name for this uid (a container)
        return "unknown"


def _patient_from(row: Row) -> PatientInfo:
    return PatientInfo(
        id=row["id"], sex=row["sex"], body_mass=row["body_mass"], height=row["height"], notes=row["notes"],
        created_at=_utc_or_none(row["created_at"]),
    )  # fmt: skip


def _patient(conn: Connection, pid: str, *, lock: bool = False) -> PatientInfo:
    patient_id("patient_id", pid)
    query = sa.select(db.patients).where(db.patients.c.id == pid)
    row = conn.execute(query.with_for_update() if lock else query).mappings().first()
    if row is None:
        raise ValidationError("patient_id", pid, "the id of a patient in the store (tractionlab patients add)")
    return _patient_from(row)


def _prescription_from(row: Row) -> PrescriptionInfo:
    return PrescriptionInfo(
        id=int(row["id"]), patient_id=row["patient_id"], version=int(row["version"]), sha256=row["sha256"],
        toml=row["toml"], source=row["source"], created_by=row["created_by"], created_at=_utc(row["created_at"]),
    )  # fmt: skip


def _put_exercise(conn: Connection, exercise: Exercise) -> None:
    e = db.exercises
    found = conn.execute(sa.select(e.c.dt).where(e.c.key == exercise.key)).first()
    values = {
        "dt": exercise.dt, "n_steps": exercise.n_steps, "reference_sha256": exercise.reference_sha256,
        "geometry_sha256": exercise.geometry_sha256, "geometry": json.dumps(exercise.geometry, sort_keys=True),
    }  # fmt: skip
    if found is None:
        conn.execute(e.insert().values(key=exercise.key, **values))
    elif found[0] is None:  # first seen by revision 0001: its components are known now
        conn.execute(e.update().where(e.c.key == exercise.key).values(**values))


def _exercise(conn: Connection, key: str) -> Exercise | None:
    row = conn.execute(sa.select(db.exercises).where(db.exercises.c.key == key)).mappings().first()
    if row is None or row["dt"] is None:
        return None
    return Exercise(
        key=row["key"], dt=row["dt"], n_steps=row["n_steps"], reference_sha256=row["reference_sha256"],
        geometry_sha256=row["geometry_sha256"], geometry=json.loads(row["geometry"]),
    )  # fmt: skip


def _open_session(conn: Connection, session_id: int) -> Row:
    row = conn.execute(sa.select(db.sessions).where(db.sessions.c.id == session_id)).mappings().first()
    if row is None:
        raise ValidationError("session_id", session_id, "the id of a session in the store")
    if row["outcome"] != SessionOutcome.RUNNING:
        raise ValidationError("session_id", session_id, f"a running session (it ended: {row['outcome']})")
    return row


def _trial_row(session_id: int, t: TrialData) -> dict[str, Any]:
    return {
        "session_id": session_id, "trial_index": t.index, "start_time": float(t.start_time),
        "n_samples": t.n_samples, "rms_error": float(t.rms_error), "max_error": float(t.max_error),
        "mse_gamma": _optional(t.mse_gamma), "mse_gamma_dot": _optional(t.mse_gamma_dot),
        "max_tension_1": float(t.max_tensions[0]), "max_tension_2": float(t.max_tensions[1]),
        "max_traction": float(t.max_traction), "outcome": t.outcome.value, "stop_time": _optional(t.stop_time),
        "n_events": len(t.events), "n_traces": len(TRACE_NAMES),
    }  # fmt: skip


def _event_row(trial_id: int, seq: int, event: Any) -> dict[str, Any]:
    values = {k: (float(x) if np.isfinite(x) else str(float(x))) for k, x in event.values.items()}
    return {
        "trial_id": trial_id, "seq": seq, "time": float(event.time), "kind": str(event.kind),
        "message": str(event.message), "event_values": json.dumps(values, sort_keys=True),
    }  # fmt: skip


def _put_feedforward(conn: Connection, ses: Row, trial_id: int, memory: LearningMemory) -> None:
    f = db.feedforwards
    query = sa.select(db.exercises.c.n_steps).where(db.exercises.c.key == ses["exercise_key"])
    n_steps = conn.execute(query).scalar()
    if n_steps is not None and memory.u_f.shape != (n_steps, 1):
        raise ValidationError("trial.memory", memory.u_f.shape, f"a memory of shape ({n_steps}, 1) (the exercise's)")
    last = conn.execute(
        sa.select(sa.func.max(f.c.version)).where(
            f.c.patient_id == ses["patient_id"], f.c.exercise_key == ses["exercise_key"]
        )
    ).scalar()
    conn.execute(
        f.insert().values(
            patient_id=ses["patient_id"], exercise_key=ses["exercise_key"], version=(last or 0) + 1, trial_id=trial_id,
            trial_outcome=TrialOutcome.LEARNED.value, memory=memory_to_bytes(memory), created_at=_now(),
        )
    )  # fmt: skip


def _latest_feedforward(conn: Connection, pid: str, key: str | None) -> tuple[FeedforwardInfo, bytes] | None:
    """The patient's newest feedforward (of exercise ``key``, or of any), from a learned trial only."""
    f, t = db.feedforwards, db.trials
    query = (
        sa.select(f, t.c.session_id, t.c.trial_index)
        .join(t, (t.c.id == f.c.trial_id) & (t.c.outcome == TrialOutcome.LEARNED.value))
        .where(f.c.patient_id == pid)
    )
    query = query.where(f.c.exercise_key == key).order_by(f.c.version.desc()) if key else query.order_by(f.c.id.desc())
    row = conn.execute(query.limit(1)).mappings().first()
    if row is None:
        return None
    info = FeedforwardInfo(
        id=row["id"], patient_id=row["patient_id"], exercise_key=row["exercise_key"], version=row["version"],
        trial_id=row["trial_id"], session_id=row["session_id"], trial_index=row["trial_index"],
        created_at=_utc(row["created_at"]),
    )  # fmt: skip
    return info, row["memory"]


def _start_from(info: FeedforwardInfo, blob: bytes, exercise: Exercise) -> StartingPoint:
    memory = memory_from_bytes(blob)
    if memory.u_f.shape != (exercise.n_steps, 1):
        why = f"the stored feedforward v{info.version} has shape {memory.u_f.shape}, not ({exercise.n_steps}, 1)"
        return StartingPoint(None, None, f"fresh start: {why}")
    return StartingPoint(
        memory,
        info,
        f"starting from feedforward v{info.version} of this exercise (session {info.session_id}, trial "
        f"{info.trial_index + 1}, {info.created_at:%Y-%m-%d %H:%M} UTC)",
    )


def _trials_of(conn: Connection, session_ids: list[int]) -> dict[int, tuple[TrialInfo, ...]]:
    if not session_ids:
        return {}
    t, e, f = db.trials, db.safety_events, db.feedforwards
    rows = conn.execute(
        sa.select(t, f.c.version.label("ff_version"))
        .outerjoin(f, f.c.trial_id == t.c.id)
        .where(t.c.session_id.in_(session_ids))
        .order_by(t.c.session_id, t.c.trial_index)
    ).mappings().all()  # fmt: skip
    events: dict[int, list[EventInfo]] = {}
    ids = [r["id"] for r in rows]
    if ids:
        for ev in conn.execute(sa.select(e).where(e.c.trial_id.in_(ids)).order_by(e.c.trial_id, e.c.seq)).mappings():
            values = {k: float(x) for k, x in json.loads(ev["event_values"]).items()}
            events.setdefault(ev["trial_id"], []).append(
                EventInfo(seq=ev["seq"], time=ev["time"], kind=ev["kind"], message=ev["message"], values=values)
            )
    out: dict[int, list[TrialInfo]] = {}
    for r in rows:
        out.setdefault(r["session_id"], []).append(
            TrialInfo(
                id=r["id"], session_id=r["session_id"], index=r["trial_index"], start_time=r["start_time"],
                n_samples=r["n_samples"], rms_error=r["rms_error"], max_error=r["max_error"],
                mse_gamma=r["mse_gamma"], mse_gamma_dot=r["mse_gamma_dot"],
                max_tensions=(r["max_tension_1"], r["max_tension_2"]), max_traction=r["max_traction"],
                outcome=TrialOutcome(r["outcome"]), stop_time=r["stop_time"], events=tuple(events.get(r["id"], ())),
                feedforward_version=r["ff_version"],
            )
        )  # fmt: skip
    return {k: tuple(v) for k, v in out.items()}


def _sessions(conn: Connection, pid: str) -> tuple[SessionInfo, ...]:
    _patient(conn, pid)
    s, p = db.sessions, db.prescriptions
    rows = conn.execute(
        sa.select(s, p.c.version.label("prescription_version"))
        .join(p, p.c.id == s.c.prescription_id)
        .where(s.c.patient_id == pid)
        .order_by(s.c.started_at, s.c.id)
    ).mappings().all()  # fmt: skip
    trials = _trials_of(conn, [r["id"] for r in rows])
    return tuple(_session_from(r, trials.get(r["id"], ())) for r in rows)


def _session_from(row: Row, trials: tuple[TrialInfo, ...]) -> SessionInfo:
    return SessionInfo(
        id=row["id"], patient_id=row["patient_id"], prescription_id=row["prescription_id"],
        prescription_version=row["prescription_version"], exercise_key=row["exercise_key"], device=row["device"],
        software_version=row["software_version"], trials_planned=row["trials_planned"],
        start_note=row["start_note"], start_feedforward_id=row["start_feedforward_id"],
        started_at=_utc(row["started_at"]), ended_at=_utc_or_none(row["ended_at"]),
        outcome=SessionOutcome(row["outcome"]), trials=trials,
    )  # fmt: skip

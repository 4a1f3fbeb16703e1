"""The store's Alembic migrations on SQLite and PostgreSQL: from nothing, from the first schema, refusals, atomicity."""

from __future__ import annotations

import shutil
from datetime import UTC, datetime

import numpy as np
import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from records_common import BACKENDS, database, plan
from tractionlab.clinic.records import TRACE_NAMES, Store, exercise_of, resolve_location
from tractionlab.clinic.records import schema as db
from tractionlab.clinic.records.codec import array_to_bytes, memory_to_bytes
from tractionlab.clinic.records.store import MIGRATIONS, make_engine, migrate
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError

P, TEXT = plan()
OTHER, _ = plan(session__dt_s=0.01)
NOW = datetime(2024, 5, 1, 9, 30, tzinfo=UTC)
LONG = ("t", "x", "y", "gamma_d")  # the traces with a sample more than the periods run


@pytest.fixture(params=BACKENDS)
def url(request, tmp_path):
    return database(request.param, tmp_path, request)


def _revision(engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn, opts={"version_table": db.VERSION_TABLE}).get_current_revision()


def test_an_empty_database_migrates_to_the_schema_the_store_uses(url):
    with Store.open(url) as store:
        assert store.revision() == "0002"
        with store.engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"version_table": db.VERSION_TABLE})
            assert compare_metadata(ctx, db.METADATA) == []
            names = set(sa.inspect(conn).get_table_names())
        assert names == set(db.METADATA.tables) | {db.VERSION_TABLE}
    with Store.open(url) as again:  # opening a current database changes nothing
        assert again.revision() == "0002"


def _first_version_records(engine, memory: LearningMemory) -> dict[str, int]:
    """A patient with one session of two trials (one learned, one stopped), written as revision 0001 wrote them."""
    key = exercise_of(P).key
    meta = sa.MetaData()
    meta.reflect(engine)
    t = meta.tables
    with engine.begin() as conn:
        conn.execute(t["patients"].insert().values(id="OLD-1", sex="female", body_mass=61.0, height=1.64, notes="",
                                                   created_at=NOW))  # fmt: skip
        pid = conn.execute(t["prescriptions"].insert().values(
            patient_id="OLD-1", version=1, sha256="0" * 64, toml=TEXT, source="p.toml", created_by="x", created_at=NOW,
        ).returning(t["prescriptions"].c.id)).scalar_one()  # fmt: skip
        sid = conn.execute(t["sessions"].insert().values(
            patient_id="OLD-1", prescription_id=pid, device="sim", software_version="tractionlab 0.1.0",
            trials_planned=2, start_note="fresh start", started_at=NOW, ended_at=NOW, outcome="stopped",
        ).returning(t["sessions"].c.id)).scalar_one()  # fmt: skip
        ids = []
        for index, outcome in enumerate(("learned", "stopped")):
            ids.append(conn.execute(t["trials"].insert().values(
                session_id=sid, trial_index=index, start_time=3.005 * index, n_samples=600, rms_error=0.01,
                max_error=0.02, mse_gamma=1e-4 if outcome == "learned" else None,
                mse_gamma_dot=1e-3 if outcome == "learned" else None, max_tension_1=100.0, max_tension_2=90.0,
                max_traction=160.0, outcome=outcome, stop_time=1.5 if outcome == "stopped" else None,
                n_events=1 if outcome == "stopped" else 0, n_traces=len(TRACE_NAMES),
            ).returning(t["trials"].c.id)).scalar_one())  # fmt: skip
            rows = [{"trial_id": ids[-1], "name": name, "data": array_to_bytes(np.zeros(601 if name in LONG else 600))}
                    for name in TRACE_NAMES]  # fmt: skip
            conn.execute(t["traces"].insert(), rows)
        event = {"trial_id": ids[1], "seq": 0, "time": 4.5, "kind": "tension", "message": "over", "event_values": "{}"}
        conn.execute(t["safety_events"].insert().values(**event))
        conn.execute(t["feedforwards"].insert().values(
            patient_id="OLD-1", exercise_key=key, version=1, trial_id=ids[0], trial_outcome="learned",
            memory=memory_to_bytes(memory), created_at=NOW,
        ))  # fmt: skip
    return {"session": sid, "learned": ids[0], "stopped": ids[1]}


def test_a_first_version_database_upgrades_with_its_records(url):
    engine = make_engine(resolve_location(url))
    assert migrate(engine, target="0001") is None and _revision(engine) == "0001"
    memory = LearningMemory(u_f=np.linspace(0.0, 1.0, 600).reshape(600, 1), e_prev=np.zeros((601, 2)),
                            u_b_prev=np.zeros((600, 1)), trial=1)  # fmt: skip
    ids = _first_version_records(engine, memory)
    engine.dispose()
    with Store.open(url) as store:
        assert store.revision() == "0002"
        (ses,) = store.sessions("OLD-1")
        assert ses.exercise_key == exercise_of(P).key and ses.start_feedforward_id is None  # backfilled
        assert [t.outcome.value for t in ses.trials] == ["learned", "stopped"] and ses.trials[1].events[
            0
        ].kind == "tension"
        assert [t.feedforward_version for t in ses.trials] == [1, None]
        start = store.starting_point("OLD-1", exercise_of(P))
        assert np.array_equal(start.memory.u_f, memory.u_f) and start.feedforward.trial_id == ids["learned"]
        other = store.starting_point("OLD-1", exercise_of(OTHER))
        assert other.fresh and "recorded before schema revision 0002" in other.reason
        assert store.integrity(deep=True).ok
        with store.engine.begin() as conn:
            assert conn.execute(sa.select(db.exercises.c.dt)).scalars().all() == [None]
        # the constraints of 0001 survived the upgrade (SQLite rebuilt feedforwards), and the new one holds
        bad = {"patient_id": "OLD-1", "version": 2, "memory": b"x", "created_at": NOW}
        for values in ({"exercise_key": exercise_of(P).key, "trial_id": ids["stopped"], "trial_outcome": "stopped"},
                       {"exercise_key": "f" * 64, "trial_id": ids["learned"], "trial_outcome": "learned"}):  # fmt: skip
            with pytest.raises(sa.exc.IntegrityError), store.engine.begin() as conn:
                conn.execute(db.feedforwards.insert().values(**bad, **values))
        from tractionlab.clinic.records import SessionRecorder

        SessionRecorder.begin(store, "OLD-1", P, text=TEXT).finish()  # the exercise's components become known
        with store.engine.connect() as conn:
            assert conn.execute(sa.select(db.exercises.c.dt)).scalars().all() == [P.session.dt]
        assert "differs in sample time" in store.starting_point("OLD-1", exercise_of(OTHER)).reason


def test_a_database_of_a_newer_version_is_refused_untouched(url):
    Store.open(url).close()
    engine = make_engine(resolve_location(url))
    with engine.begin() as conn:
        conn.execute(sa.text(f"UPDATE {db.VERSION_TABLE} SET version_num = '0099'"))
    engine.dispose()
    with pytest.raises(ValidationError, match="it is '0099': a newer tractionlab wrote it"):
        Store.open(url)
    engine = make_engine(resolve_location(url))
    assert _revision(engine) == "0099"
    engine.dispose()


def test_a_failing_migration_leaves_the_database_as_it_was(url, tmp_path):
    # a later revision that creates a table, then fails: the whole upgrade is one transaction
    scripts = tmp_path / "migrations"
    shutil.copytree(MIGRATIONS, scripts, ignore=shutil.ignore_patterns("__pycache__"))
    (scripts / "versions" / "r0003_broken.py").write_text(
        'import sqlalchemy as sa\nfrom alembic import op\n\nrevision = "0003"\ndown_revision = "0002"\n'
        "branch_labels = None\ndepends_on = None\n\n\ndef upgrade():\n"
        '    op.create_table("half_done", sa.Column("id", sa.Integer, primary_key=True))\n'
        '    op.add_column("patients", sa.Column("extra", sa.Integer))\n'
        '    raise RuntimeError("migration failed half-way")\n'
    )
    Store.open(url).close()
    engine = make_engine(resolve_location(url))
    with pytest.raises(RuntimeError, match="half-way"):
        migrate(engine, scripts=scripts)
    assert _revision(engine) == "0002"
    with engine.connect() as conn:
        insp = sa.inspect(conn)
        assert "half_done" not in insp.get_table_names()
        assert "extra" not in {c["name"] for c in insp.get_columns("patients")}
    engine.dispose()

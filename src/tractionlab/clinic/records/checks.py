"""The store's integrity check: the database's own checks and the completeness of every trial.

A trial is complete when all its safety events (``trials.n_events`` of them) and all its
traces (``trials.n_traces``) are there, when it has a feedforward exactly if it learned, and
when the trials of its session are numbered 0, 1, ... without a gap. The feedforward versions
of a patient's exercise run 1, 2, ... without a gap. On SQLite, ``PRAGMA integrity_check`` and
``PRAGMA foreign_key_check`` must find nothing. With ``deep``, every stored array is decoded
and its length checked against the trial's number of samples.
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from tractionlab.clinic.records import schema as db
from tractionlab.clinic.records.entries import TrialOutcome

__all__ = ["integrity_problems"]


def _sqlite_problems(conn: Connection) -> list[str]:
    rows = [r[0] for r in conn.exec_driver_sql("PRAGMA integrity_check").fetchall()]
    problems = [] if rows == ["ok"] else [f"integrity_check: {r}" for r in rows]
    for table, rowid, parent, _fk in conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall():
        problems.append(f"foreign key: {table} row {rowid} points at a missing {parent}")
    return problems


def _count_mismatches(conn: Connection, child: sa.Table, column: str, what: str) -> list[str]:
    t = db.trials
    n = sa.func.count(child.c.trial_id)
    rows = conn.execute(
        sa.select(t.c.id, t.c[column], n).outerjoin(child, child.c.trial_id == t.c.id).group_by(t.c.id, t.c[column])
        .having(n != t.c[column])
    ).all()  # fmt: skip
    return [f"trial {tid}: {found} {what} stored, {expected} expected" for tid, expected, found in rows]


def _learning_problems(conn: Connection) -> list[str]:
    t, f = db.trials, db.feedforwards
    rows = conn.execute(
        sa.select(t.c.id, t.c.outcome, f.c.id).outerjoin(f, f.c.trial_id == t.c.id)
        .where((t.c.outcome == TrialOutcome.LEARNED.value) != f.c.id.is_not(None))
    ).all()  # fmt: skip
    problems = [f"trial {tid} ({outcome}) {'has' if ff else 'lacks'} a feedforward" for tid, outcome, ff in rows]
    n, top = sa.func.count(f.c.id), sa.func.max(f.c.version)
    gaps = conn.execute(
        sa.select(f.c.patient_id, f.c.exercise_key, n, top).group_by(f.c.patient_id, f.c.exercise_key).having(n != top)
    ).all()
    problems += [f"patient {p}: feedforward versions of {k[:12]} have gaps ({c} of {m})" for p, k, c, m in gaps]
    return problems


def _gap_problems(conn: Connection) -> list[str]:
    t = db.trials
    n, top = sa.func.count(t.c.id), sa.func.max(t.c.trial_index)
    rows = conn.execute(sa.select(t.c.session_id, n, top).group_by(t.c.session_id).having(n != top + 1)).all()
    return [f"session {s}: {c} trials numbered up to {m}" for s, c, m in rows]


def _deep_problems(conn: Connection) -> list[str]:
    from tractionlab.clinic.records.codec import array_from_bytes, memory_from_bytes

    problems: list[str] = []
    samples: dict[int, int] = {
        int(i): int(n) for i, n in conn.execute(sa.select(db.trials.c.id, db.trials.c.n_samples))
    }
    for tid, name, data in conn.execute(sa.select(db.traces.c.trial_id, db.traces.c.name, db.traces.c.data)):
        try:
            arr = array_from_bytes(data)
        except Exception as err:  # any undecodable blob is a finding, not a crash
            problems.append(f"trial {tid}: trace {name} cannot be read ({type(err).__name__})")
            continue
        expected = samples[tid] + (1 if name in ("t", "x", "y", "gamma_d") else 0)
        if arr.shape[0] != expected:
            problems.append(f"trial {tid}: trace {name} has {arr.shape[0]} samples, {expected} expected")
    for fid, data in conn.execute(sa.select(db.feedforwards.c.id, db.feedforwards.c.memory)):
        try:
            memory_from_bytes(data)
        except Exception as err:
            problems.append(f"feedforward {fid} cannot be read ({type(err).__name__})")
    return problems


def integrity_problems(conn: Connection, *, deep: bool = False) -> tuple[list[str], int, int]:
    """Every problem found (empty when all holds), the number of trials and of feedforwards.

    Parameters
    ----------
    conn : sqlalchemy.engine.Connection
        A connection to the store's database.
    deep : bool
        Also decode every trace and feedforward.

    Returns
    -------
    problems : list of str
        One line per problem.
    trials : int
        Trials in the store.
    feedforwards : int
        Feedforwards in the store.
    """
    problems = _sqlite_problems(conn) if conn.dialect.name == "sqlite" else []
    problems += _count_mismatches(conn, db.safety_events, "n_events", "events")
    problems += _count_mismatches(conn, db.traces, "n_traces", "traces")
    problems += _learning_problems(conn) + _gap_problems(conn)
    if deep:
        problems += _deep_problems(conn)
    n_trials = conn.execute(sa.select(sa.func.count()).select_from(db.trials)).scalar_one()
    n_ff = conn.execute(sa.select(sa.func.count()).select_from(db.feedforwards)).scalar_one()
    return problems, int(n_trials), int(n_ff)

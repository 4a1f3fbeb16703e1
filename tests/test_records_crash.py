"""Crash safety: a session writing to the store is killed (SIGKILL) at random moments, many times.

Each kill may lose the trial in progress, nothing else: after every kill the database passes
its own checks (SQLite's ``integrity_check`` and ``foreign_key_check``, read with Python's
sqlite3 module, not with the store's code), every committed trial is complete (events,
traces, feedforward; decoded), and the trials in the store are the ones the child reported
committed, or one more (killed between the commit and its report). The next run starts from
the feedforward the last committed trial left.

The child records each trial as the live callback will: ``SessionRecorder.on_trial`` after
every trial (today it runs ``run_session`` one trial at a time, carrying the memory, because
``run_session`` cannot yet call back per trial). To land kills inside a trial's transaction
often, half the kills wait for the child's "begin" line, and the child compresses each trace
4 ms slower (its transaction lasts some 50 ms instead of a few).
"""

from __future__ import annotations

import os
import queue
import random
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from records_common import database
from tractionlab.clinic.records import SessionOutcome, Store

TESTS = Path(__file__).resolve().parent
CHILD = """
import sys, time
from dataclasses import replace
sys.path.insert(0, {tests!r})
from records_common import plan
import tractionlab.clinic.records.store as store_module
from tractionlab.clinic.records import PatientInfo, SessionRecorder, Store, exercise_of
from tractionlab.clinic.session import run_session

compress = store_module.array_to_bytes
def slow(array):
    time.sleep(0.004)
    return compress(array)
store_module.array_to_bytes = slow

p, text = plan(session__trials=40)
store = Store.open(sys.argv[1])
if "K-1" not in [x.id for x in store.patients()]:
    store.add_patient(PatientInfo("K-1"))
start = store.starting_point("K-1", exercise_of(p))
recorder = SessionRecorder.begin(store, "K-1", p, start=start, text=text)
print("ready", recorder.session_id, start.feedforward.version if start.feedforward else 0, flush=True)
memory = start.memory
for i in range(p.session.trials):
    run = run_session(p, trials=1, memory=memory)
    print("begin", i, flush=True)
    recorder.on_trial(replace(run.trials[0], index=i), run.memory)
    print("committed", i, flush=True)
    memory = run.memory
recorder.finish()
print("finished", flush=True)
"""


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line.split())
    out.put(None)


def _next(lines: queue.Queue, word: str, seen: list[list[str]], timeout: float) -> list[str]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=max(0.0, end - time.monotonic()))
        except queue.Empty:
            break
        if line is None:
            raise AssertionError(f"the child ended before '{word}': {seen}")
        seen.append(line)
        if line[0] == word:
            return line
    raise AssertionError(f"no '{word}' from the child within {timeout} s: {seen}")


def _sqlite_checks(path: Path) -> None:
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
    conn.close()


def _kill_once(script: Path, db: str, rng: random.Random, targeted: bool, log: Path) -> tuple[int, int, list]:
    """Start the child, kill it; returns its session id, the trials it reported committed, its lines."""
    with log.open("a") as err:
        proc = subprocess.Popen([sys.executable, str(script), db], stdout=subprocess.PIPE, stderr=err, text=True)
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True)
    reader.start()
    seen: list[list[str]] = []
    try:
        ready = _next(lines, "ready", seen, timeout=120)
        if targeted:
            _next(lines, "begin", seen, timeout=120)
            time.sleep(rng.uniform(0.0, 0.05))
        else:
            time.sleep(rng.uniform(0.0, 2.0))
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        reader.join(timeout=30)
    while (line := lines.get()) is not None:
        seen.append(line)
    committed = sum(1 for line in seen if line[0] == "committed")
    return int(ready[1]), committed, seen


@pytest.mark.parametrize(("backend", "kills"), [("sqlite", 20), ("postgresql", 6)])
def test_kill_9_at_random_moments_loses_at_most_the_trial_in_progress(backend, kills, tmp_path, request):
    db = database(backend, tmp_path, request)
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(tests=str(TESTS)))
    rng = random.Random(2024)
    inside, learned = 0, 0
    for k in range(kills):
        session_id, committed, seen = _kill_once(script, db, rng, targeted=k % 2 == 1, log=tmp_path / "child.err")
        assert seen[0][0] == "ready" and int(seen[0][2]) == learned  # it starts from the last committed feedforward
        inside += seen[-1][0] == "begin"  # killed while writing a trial (or just after its commit)
        if backend == "sqlite":
            _sqlite_checks(Path(db))
        with Store.open(db) as store:
            report = store.integrity(deep=True)
            assert report.ok, report.problems
            (ses,) = [s for s in store.sessions("K-1") if s.id == session_id]
            assert committed <= len(ses.trials) <= committed + 1, (committed, len(ses.trials), seen[-3:])
            assert ses.outcome is SessionOutcome.RUNNING and ses.ended_at is None
            assert all(t.mse_gamma is not None and t.feedforward_version is not None for t in ses.trials)
            learned += len(ses.trials)
            assert report.feedforwards == learned
    assert inside >= kills // 4, f"only {inside} of {kills} kills landed during a trial's write"

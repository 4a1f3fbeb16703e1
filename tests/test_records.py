"""The record store on SQLite and on a real PostgreSQL server: patients, sessions, trials, learning across sessions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import sqlalchemy as sa

from records_common import BACKENDS, database, plan
from tractionlab.clinic.records import (
    TRACE_NAMES,
    PatientInfo,
    SessionOutcome,
    SessionRecorder,
    Sex,
    Store,
    TrialData,
    TrialOutcome,
    exercise_of,
    record_session,
    trial_data,
)
from tractionlab.clinic.records import schema as db
from tractionlab.clinic.session import Fault, run_session
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError

P, TEXT = plan()
MEMORY_FIELDS = ("u_f", "e_prev", "u_b_prev", "best_u_f", "best_score", "last_score", "growth", "stopped")


@pytest.fixture(scope="module")
def clean():
    return run_session(P)


@pytest.fixture(scope="module")
def with_stop():
    # trial 0 learns; in trial 1 the tension distribution goes wrong: a protective stop ends the session
    return run_session(P, faults=(Fault("tension", trial=1, time=0.5),))


@pytest.fixture(params=BACKENDS)
def store(request, tmp_path):
    s = Store.open(database(request.param, tmp_path, request))
    s.add_patient(PatientInfo("P-001", sex="male", body_mass=70.0, height=1.70, notes="knee surgery 2019"))
    yield s
    s.close()


def assert_same_memory(a: LearningMemory, b: LearningMemory) -> None:
    assert a.trial == b.trial
    for name in MEMORY_FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


# ---------------------------------------------------------------------------- patients and prescriptions
def test_patients_are_added_listed_and_shown(store):
    store.add_patient(PatientInfo("A-2", sex="female"))
    assert [p.id for p in store.patients()] == ["A-2", "P-001"]
    p = store.patient("P-001")
    assert (p.sex, p.body_mass, p.height, p.notes) == (Sex.MALE, 70.0, 1.70, "knee surgery 2019")
    assert p.created_at is not None and p.created_at.utcoffset().total_seconds() == 0
    with pytest.raises(ValidationError, match=r"patient\.id: expected an id not yet in the store"):
        store.add_patient(PatientInfo("P-001"))
    with pytest.raises(ValidationError, match="patient_id: expected the id of a patient in the store"):
        store.patient("nobody")


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"id": "Jane Doe"}, "patient.id"),  # a space: not a pseudonym of the allowed alphabet
        ({"id": "x" * 65}, "patient.id"),
        ({"sex": "M"}, "patient.sex"),
        ({"body_mass": 5.0}, "patient.body_mass"),
        ({"height": 3.0}, "patient.height"),
        ({"notes": "n" * 4001}, "patient.notes"),
    ],
)
def test_patient_fields_are_validated(changes, field):
    kwargs = {"id": "P-1"} | changes
    with pytest.raises(ValidationError) as err:
        PatientInfo(**kwargs)
    assert err.value.field == field


def test_a_prescription_is_kept_once_per_text_and_versioned(store):
    first = store.add_prescription("P-001", TEXT, source="a.toml", created_by="therapist")
    again = store.add_prescription("P-001", TEXT, source="elsewhere.toml")
    other = store.add_prescription("P-001", TEXT + "\n# changed\n")
    assert (first.id, first.version) == (again.id, 1) and other.version == 2
    assert store.prescription(first.id).toml == TEXT and first.created_by == "therapist"
    assert len(first.sha256) == 64 and first.sha256 != other.sha256


def test_a_patients_details_are_changed_and_nothing_else(store):
    before = store.patient("P-001")
    store.add_patient(PatientInfo("A-2", sex="female", body_mass=58.0))
    wanted = PatientInfo("P-001", sex="other", body_mass=None, height=1.72, notes="", created_at=None)
    stored = store.update_patient(wanted)
    assert stored == replace(wanted, created_at=before.created_at)
    url = store.location.url.render_as_string(hide_password=False)
    with Store.open(url) as again:  # committed: read by another engine
        assert again.patient("P-001") == stored
        assert again.patient("A-2") == replace(PatientInfo("A-2", sex="female", body_mass=58.0),
                                               created_at=again.patient("A-2").created_at)  # fmt: skip
    assert [p.id for p in store.patients()] == ["A-2", "P-001"]


def test_an_unknown_patient_or_a_wrong_argument_is_refused_and_nothing_is_added(store):
    with pytest.raises(ValidationError) as err:
        store.update_patient(PatientInfo("P-404", sex="male"))
    assert err.value.field == "patient.id" and "the id of a patient in the store" in str(err.value)
    with pytest.raises(ValidationError) as err:
        store.update_patient({"id": "P-001", "sex": "female"})
    assert err.value.field == "patient"
    assert [p.id for p in store.patients()] == ["P-001"] and store.patient("P-001").sex == Sex.MALE


def test_a_patients_prescriptions_come_newest_first_and_only_theirs(store):
    assert store.prescriptions("P-001") == ()
    store.add_patient(PatientInfo("A-2"))
    first = store.add_prescription("P-001", TEXT, source="a.toml")
    theirs = store.add_prescription("A-2", TEXT)
    second = store.add_prescription("P-001", TEXT + "\n# changed\n")
    assert store.prescriptions("P-001") == (second, first)
    assert [p.version for p in store.prescriptions("P-001")] == [2, 1]
    assert store.prescriptions("A-2") == (theirs,)
    assert store.prescriptions("P-001")[1].toml == TEXT
    for pid, says in (("P-404", "the id of a patient in the store"), ("Jane Doe", "a pseudonymous id")):
        with pytest.raises(ValidationError) as err:
            store.prescriptions(pid)
        assert err.value.field == "patient_id" and says in str(err.value)


# ---------------------------------------------------------------------------- a session round trip
def test_a_session_round_trips_metrics_traces_and_memories(store, clean):
    sid = record_session(store, "P-001", P, clean, text=TEXT)
    (ses,) = store.sessions("P-001")
    assert (ses.id, ses.outcome, ses.trials_planned, len(ses.trials)) == (sid, SessionOutcome.COMPLETED, 2, 2)
    assert ses.ended_at is not None and ses.ended_at >= ses.started_at and ses.start_note == "fresh start"
    ref = P.reference()
    n = P.session.n_steps
    for tr, stored, start in zip(clean.trials, ses.trials, clean.trial_starts, strict=True):
        e = tr.gamma_d - tr.x[:, 0]
        assert stored.outcome is TrialOutcome.LEARNED and stored.start_time == start
        assert stored.mse_gamma == pytest.approx(tr.mse, rel=1e-14)
        assert stored.mse_gamma_dot == pytest.approx(np.mean((ref.gamma_dot - tr.x[: n + 1, 1]) ** 2), rel=1e-14)
        assert stored.rms_error == pytest.approx(math.sqrt(np.mean(e**2)), rel=1e-14)
        assert stored.max_error == np.max(np.abs(e)) and stored.max_traction == np.max(tr.traction)
        assert stored.max_tensions == tuple(np.max(tr.tensions, axis=0))
        traces = store.traces(stored.id)
        assert set(traces) == set(TRACE_NAMES)
        for name in TRACE_NAMES:
            original = np.asarray(getattr(tr, name))
            assert traces[name].dtype == original.dtype and traces[name].shape == original.shape, name
            assert np.array_equal(traces[name], original, equal_nan=original.dtype.kind == "f"), name
        assert_same_memory(store.feedforward_of_trial(stored.id), clean.memories[tr.index + 1])
    assert [t.feedforward_version for t in ses.trials] == [1, 2]
    report = store.integrity(deep=True)
    assert report.ok, report.problems
    assert (report.trials, report.feedforwards) == (2, 2)


def test_events_of_a_stopped_trial_are_stored_and_the_session_is_stopped(store, with_stop):
    assert with_stop.trials[1].stopped and with_stop.trials[1].events  # the fault did stop it
    record_session(store, "P-001", P, with_stop, text=TEXT)
    (ses,) = store.sessions("P-001")
    assert ses.outcome is SessionOutcome.STOPPED
    stopped = ses.trials[1]
    tr = with_stop.trials[1]
    assert stopped.outcome is TrialOutcome.STOPPED and stopped.mse_gamma is None and stopped.mse_gamma_dot is None
    assert stopped.stop_time == tr.t[tr.stop_index]
    assert [(ev.time, ev.kind, ev.message) for ev in stopped.events] == [
        (ev.time, ev.kind, ev.message) for ev in tr.events
    ]
    for got, want in zip(stopped.events, tr.events, strict=True):
        assert got.values.keys() == want.values.keys()
        assert all(np.isclose(got.values[k], want.values[k], rtol=0, atol=0, equal_nan=True) for k in want.values)
    assert store.integrity(deep=True).ok


# ---------------------------------------------------------------------------- learning across sessions
def test_the_next_session_starts_from_the_last_feedforward_of_the_same_exercise(store, clean):
    exercise = exercise_of(P)
    fresh = store.starting_point("P-001", exercise)
    assert fresh.fresh and "no learned feedforward" in fresh.reason
    record_session(store, "P-001", P, clean, start=fresh, text=TEXT)
    start = store.starting_point("P-001", exercise)
    assert not start.fresh and start.feedforward.version == 2 and start.feedforward.trial_index == 1
    assert "feedforward v2 of this exercise" in start.reason
    assert_same_memory(start.memory, clean.memory)
    # the traction profile is not part of the exercise: a changed force still starts from it
    other_force, text = plan(traction__set_force=100.0)
    assert exercise_of(other_force).key == exercise.key
    recorder = SessionRecorder.begin(store, "P-001", other_force, start=start, text=text)
    recorder.finish()
    ses = store.sessions("P-001")[-1]
    assert ses.start_feedforward_id == start.feedforward.id and ses.prescription_version == 2


@pytest.mark.parametrize(
    ("changes", "says", "not_says"),
    [
        ({"session__dt_s": 0.01}, "sample time (0.005 s there, 0.01 s here)", "robot geometry"),
        ({"motion__amplitude_deg": 6.0}, "reference trajectory (same length)", "sample time"),
        ({"motion__alpha_deg": 12.0}, "robot geometry (alpha)", "reference trajectory"),
    ],
)
def test_another_exercise_starts_fresh_and_says_why(store, clean, changes, says, not_says):
    record_session(store, "P-001", P, clean, text=TEXT)
    other, _ = plan(**changes)
    start = store.starting_point("P-001", exercise_of(other))
    assert start.fresh and start.memory is None
    assert "learned for another exercise" in start.reason and says in start.reason and not_says not in start.reason


def test_a_stopped_trial_never_becomes_the_latest_feedforward(store, with_stop):
    sid = record_session(store, "P-001", P, with_stop, text=TEXT)
    start = store.starting_point("P-001", exercise_of(P))
    assert start.feedforward.version == 1 and start.feedforward.trial_index == 0
    assert_same_memory(start.memory, with_stop.memories[1])
    # a recorder handed a stopped trial with a memory that differs stores no feedforward from it
    recorder = SessionRecorder.begin(store, "P-001", P, start=start, text=TEXT)
    changed = replace(with_stop.memories[2], u_f=with_stop.memories[2].u_f + 1.0)
    recorder.on_trial(replace(with_stop.trials[1], index=0), changed)
    assert store.starting_point("P-001", exercise_of(P)).feedforward.version == 1
    with pytest.raises(ValidationError, match=r"trial\.memory"):
        replace(trial_data(P, with_stop.trials[1], changed, start_time=0.0), memory=changed)
    # and the database itself refuses one, whatever the SQL
    stopped_id = store.sessions("P-001")[0].trials[1].id
    when = store.patient("P-001").created_at
    assert stopped_id is not None and sid == 1
    for outcome in ("stopped", "learned"):
        with pytest.raises(sa.exc.IntegrityError), store.engine.begin() as conn:
            conn.execute(db.feedforwards.insert().values(
                patient_id="P-001", exercise_key=exercise_of(P).key, version=9, trial_id=stopped_id,
                trial_outcome=outcome, memory=b"x", created_at=when,
            ))  # fmt: skip
    assert store.integrity().ok


def test_trials_are_written_in_order_and_never_after_the_end(store, clean):
    recorder = SessionRecorder.begin(store, "P-001", P, text=TEXT)
    data = trial_data(P, clean.trials[1], clean.memories[2], start_time=3.0)
    with pytest.raises(ValidationError, match=r"trial\.index: expected the next trial of session 1, 0"):
        store.record_trial(recorder.session_id, data)
    with pytest.raises(ValidationError, match=r"trial\.index"):
        recorder.on_trial(clean.trials[1], clean.memories[2])
    recorder.on_trial(clean.trials[0], clean.memories[1])
    recorder.finish()
    with pytest.raises(ValidationError, match="a running session"):
        store.record_trial(recorder.session_id, replace(data, index=1))
    assert store.integrity().ok


def test_trial_data_requires_a_memory_exactly_when_the_trial_learned(clean):
    data = trial_data(P, clean.trials[0], clean.memories[1], start_time=0.0)
    assert data.outcome is TrialOutcome.LEARNED and data.memory is clean.memories[1]
    with pytest.raises(ValidationError, match=r"trial\.memory"):
        TrialData(**{**data.__dict__, "memory": None})
    with pytest.raises(ValidationError, match=r"trial\.traces"):
        TrialData(**{**data.__dict__, "traces": {}})
    no_learning = replace(clean.trials[0], learned=False)
    assert trial_data(P, no_learning, clean.memories[1], start_time=0.0).memory is None


def test_integrity_finds_an_incomplete_trial(store, with_stop):
    record_session(store, "P-001", P, with_stop, text=TEXT)
    assert store.integrity(deep=True).ok
    stopped = store.sessions("P-001")[0].trials[1]
    with store.engine.begin() as conn:
        conn.execute(db.traces.delete().where(db.traces.c.trial_id == stopped.id, db.traces.c.name == "u"))
        conn.execute(
            db.safety_events.delete().where(db.safety_events.c.trial_id == stopped.id, db.safety_events.c.seq == 0)
        )
    problems = store.integrity().problems
    assert f"trial {stopped.id}: {len(TRACE_NAMES) - 1} traces stored, {len(TRACE_NAMES)} expected" in problems
    assert f"trial {stopped.id}: {len(stopped.events) - 1} events stored, {len(stopped.events)} expected" in problems


def test_the_recorded_text_must_be_the_plan_that_runs(store):
    _, other_text = plan(motion__amplitude_deg=6.0)
    with pytest.raises(ValidationError, match="prescription_text: expected the text of the plan that runs"):
        SessionRecorder.begin(store, "P-001", P, text=other_text)
    with pytest.raises(ValidationError, match="it has no source file"):
        SessionRecorder.begin(store, "P-001", P)
    assert store.sessions("P-001") == ()

"""The record store's commands end to end: patients, history (table and figure), export; errors in one line."""

from __future__ import annotations

import pytest

from records_common import plan
from tractionlab.app import cli
from tractionlab.app.records_cli import open_patient_session
from tractionlab.clinic.records import SessionOutcome, Store
from tractionlab.clinic.session import run_session

P, TEXT = plan(session__trials=1)


def run(capsys, *args):
    status = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def db(tmp_path):
    return tmp_path / "records.sqlite"


def test_patients_add_list_show(capsys, db):
    assert run(capsys, "patients", "add", "P-3", "--sex", "female", "--body-mass", 58, "--height", 1.6,
               "--notes", "prefers mornings", "--db", db)[0] == 0  # fmt: skip
    status, out, _ = run(capsys, "patients", "list", "--db", db)
    assert status == 0 and "1 patients" in out and "P-3" in out and "female" in out and "58" in out
    status, out, _ = run(capsys, "patients", "show", "P-3", "--db", db)
    assert status == 0 and "prefers mornings" in out and "0 sessions" in out


def test_patients_edit_changes_only_the_details_given(capsys, db):
    assert run(capsys, "patients", "add", "P-3", "--sex", "female", "--body-mass", 58, "--height", 1.6,
               "--notes", "prefers mornings", "--db", db)[0] == 0  # fmt: skip
    status, out, _ = run(capsys, "patients", "edit", "P-3", "--body-mass", 61.5, "--notes", "", "--db", db)
    assert status == 0 and "changed body_mass, notes of patient P-3" in out
    with Store.open(db) as store:
        p = store.patient("P-3")
    assert (p.sex.value, p.body_mass, p.height, p.notes) == ("female", 61.5, 1.6, "")
    status, _, err = run(capsys, "patients", "edit", "P-3", "--sex", "male", "--height", 3.0, "--db", db)
    assert status == 2 and "patient.height: expected a number in [0.5, 2.5] m" in err
    with Store.open(db) as store:
        assert store.patient("P-3") == p  # nothing written: the sex did not change either


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["patients", "add", "Jane Doe"], "patient.id: expected a pseudonymous id"),
        (
            ["patients", "add", "P-3", "--sex", "m"],
            "patient.sex: expected one of ['female', 'male', 'other', 'unknown']",
        ),
        (["patients", "show", "P-404"], "patient_id: expected the id of a patient in the store"),
        (["patients", "edit", "P-404", "--sex", "male"], "patient_id: expected the id of a patient in the store"),
        (["patients", "edit", "P-404"], "patients edit: expected at least one of --sex, --body-mass"),
        (["history", "P-404"], "patient_id: expected the id of a patient in the store"),
        (["export", "P-404", "--format", "csv"], "patient_id: expected the id of a patient in the store"),
    ],
)
def test_bad_input_is_one_line_and_status_2(capsys, db, args, message):
    status, _, err = run(capsys, *args, "--db", db)
    assert status == 2 and message in err and len(err.strip().splitlines()) == 1


def test_a_password_in_db_is_refused(capsys):
    status, _, err = run(capsys, "patients", "list", "--db", "postgresql://t:hunter2@db.clinic/records")
    assert status == 2 and "hunter2" not in err and "PGPASSWORD" in err


def test_a_recorded_run_then_history_and_exports(capsys, db, tmp_path):
    assert run(capsys, "patients", "add", "P-5", "--sex", "male", "--db", db)[0] == 0
    for session in range(2):  # what `tractionlab run --patient P-5` does, today with the memory handed over
        # (the prescription of this test has no file: its text is handed over)
        store, start, recorder = open_patient_session(str(db), "P-5", P, text=TEXT)
        assert start.fresh == (session == 0)
        record = run_session(P, memory=start.memory)
        for trial, memory in zip(record.trials, record.memories[1:], strict=True):
            recorder.on_trial(trial, memory)
        assert recorder.finish(record) is SessionOutcome.COMPLETED
        store.close()
    status, out, _ = run(capsys, "history", "P-5", "--db", db, "--out", tmp_path / "fig")
    assert status == 0 and "2 sessions, 2 trials" in out and "feedforward v1" in out
    png = tmp_path / "fig" / "P-5_history.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    for fmt, name in (("fhir", "P-5.fhir.json"), ("csv", "P-5_trials.csv"), ("parquet", "P-5_traces.parquet")):
        status, out, _ = run(capsys, "export", "P-5", "--format", fmt, "--db", db, "--out", tmp_path / "x")
        assert status == 0 and (tmp_path / "x" / name).stat().st_size > 0, fmt


def test_open_patient_session_reads_the_prescription_file(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(TEXT)
    from tractionlab.clinic.prescription import load_prescription
    from tractionlab.clinic.records import PatientInfo

    prescription = load_prescription(path)
    with Store.open(tmp_path / "r.sqlite") as store:
        store.add_patient(PatientInfo("P-6"))
    store, start, recorder = open_patient_session(str(tmp_path / "r.sqlite"), "P-6", prescription, trials=1)
    try:
        assert start.fresh and recorder.recorded == 0
        (ses,) = store.sessions("P-6")
        assert ses.trials_planned == 1 and ses.outcome is SessionOutcome.RUNNING
        assert store.prescription(ses.prescription_id).source == str(path)
        recorder.close(SessionOutcome.INTERRUPTED)
        assert store.sessions("P-6")[0].outcome is SessionOutcome.INTERRUPTED
    finally:
        store.close()


def test_run_gets_patient_and_db_options():
    import argparse

    from tractionlab.app.records_cli import add_patient_options

    parser = argparse.ArgumentParser()
    add_patient_options(parser)
    args = parser.parse_args(["--patient", "P-1", "--db", "x.sqlite"])
    assert (args.patient, args.db) == ("P-1", "x.sqlite")
    assert parser.parse_args([]).patient is None


def test_tractionlab_run_patient_carries_the_learning_over(capsys, db, tmp_path):
    """`tractionlab run --patient`: every trial stored as it ends; the next session starts where this one ended."""
    _, text = plan(session__trials=3)
    path = tmp_path / "plan.toml"
    path.write_text(text)
    assert run(capsys, "patients", "add", "P-7", "--sex", "male", "--db", db)[0] == 0
    rms = []
    for session in range(2):
        status, out, _ = run(capsys, "run", path, "--patient", "P-7", "--db", db, "--out", tmp_path / f"s{session}")
        assert status == 0, out
        rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit() and "learned" in line]
        rms.append([float(row[1]) for row in rows])  # RMS error [deg] of each trial, in order
    with Store.open(db) as store:
        sessions = store.sessions("P-7")
        assert [s.outcome for s in sessions] == [SessionOutcome.COMPLETED, SessionOutcome.COMPLETED]
        assert [len(s.trials) for s in sessions] == [3, 3]
        assert sessions[0].start_feedforward_id is None and sessions[1].start_feedforward_id is not None
    assert len(rms[0]) == len(rms[1]) == 3
    # the second session's first trial is close to the first session's last, far from a fresh start
    assert rms[1][0] < 0.5 * rms[0][0]
    assert rms[1][0] < 2.0 * rms[0][-1]

"""The record store's commands: ``tractionlab patients``, ``history`` and ``export``.

:func:`add_commands` adds them to the ``tractionlab`` parser; :func:`add_patient_options` gives
``tractionlab run`` its ``--patient`` and ``--db``, and :func:`open_patient_session` is what such
a run calls before its first trial. Nothing here imports the record store (SQLAlchemy and the
rest of the ``clinic`` extra) until a command runs.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tractionlab.core.validation import ValidationError

if TYPE_CHECKING:
    from tractionlab.clinic.prescription import Prescription
    from tractionlab.clinic.records import SessionRecorder, StartingPoint, Store
    from tractionlab.clinic.session import SessionRecord, TrialRecord
    from tractionlab.control.ilc import LearningMemory

__all__ = ["add_commands", "add_patient_options", "open_patient_session"]

_DB_HELP = (
    "the record store: a SQLite file or a postgresql:// URL without a password (default: $TRACTIONLAB_DB, "
    "else records.sqlite in the user's data folder)"
)


def _records() -> Any:
    """The records package, or a clear error when the clinic extra is not installed."""
    try:
        import tractionlab.clinic.records as records
    except ImportError as err:
        raise ValidationError(
            "clinic extra", getattr(err, "name", None) or str(err),
            "the record store's packages: pip install 'tractionlab[clinic]'",
        ) from None  # fmt: skip
    return records


def _open(args: argparse.Namespace) -> Store:
    store = _records().Store.open(args.db)
    for note in store.warnings:
        print(f"warning: {note}", file=sys.stderr)
    return store


def _cmd_patients_add(args: argparse.Namespace) -> int:
    records = _records()
    patient = records.PatientInfo(
        id=args.id, sex=args.sex, body_mass=args.body_mass, height=args.height, notes=args.notes
    )  # validated before the store is opened
    with _open(args) as store:
        added = store.add_patient(patient)
        print(f"added patient {added.id} to {store.location.shown}")
    return 0


def _cmd_patients_edit(args: argparse.Namespace) -> int:
    given = {k: getattr(args, k) for k in ("sex", "body_mass", "height", "notes") if getattr(args, k) is not None}
    if not given:
        raise ValidationError("patients edit", args.id, "at least one of --sex, --body-mass, --height, --notes")
    with _open(args) as store:
        old = store.patient(args.id)
        changed = replace(old, **given)  # validated (PatientInfo) before anything is written
        store.update_patient(changed)
        print(f"changed {', '.join(sorted(given))} of patient {old.id} in {store.location.shown}")
    return 0


def _cmd_patients_list(args: argparse.Namespace) -> int:
    with _open(args) as store:
        patients = store.patients()
        print(f"{len(patients)} patients in {store.location.shown}")
        if patients:
            print(f"  {'id':<20} {'sex':<8} {'body mass [kg]':>14} {'height [m]':>10}  added")
        for p in patients:
            mass = "-" if p.body_mass is None else f"{p.body_mass:g}"
            height = "-" if p.height is None else f"{p.height:g}"
            added = f"{p.created_at:%Y-%m-%d}" if p.created_at else "-"
            print(f"  {p.id:<20} {p.sex.value:<8} {mass:>14} {height:>10}  {added}")
    return 0


def _cmd_patients_show(args: argparse.Namespace) -> int:
    with _open(args) as store:
        history = store.history(args.id)
    p = history.patient
    print(f"patient {p.id}: sex {p.sex.value}, body mass {p.body_mass if p.body_mass is not None else '-'} kg, "
          f"height {p.height if p.height is not None else '-'} m, added {p.created_at:%Y-%m-%d %H:%M} UTC")  # fmt: skip
    if p.notes:
        print(f"notes: {p.notes}")
    print(f"{len(history.sessions)} sessions")
    for s in history.sessions:
        learned = sum(t.feedforward_version is not None for t in s.trials)
        print(f"  session {s.id}: {s.started_at:%Y-%m-%d %H:%M} UTC, {len(s.trials)}/{s.trials_planned} trials "
              f"({learned} learned), {s.outcome.value}; {s.start_note}")  # fmt: skip
    return 0


def _cmd_history(args: argparse.Namespace) -> int:
    with _open(args) as store:
        history = store.history(args.id)
    print(history.table())
    if not history.trials:
        print("no trials recorded yet: no figure")
        return 0
    paths = history.plot(Path(args.out) / f"{args.id}_history")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    with _open(args) as store:
        from tractionlab.clinic.records.export import export

        paths = export(store, args.id, Path(args.out), args.format)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def add_commands(subparsers: Any) -> None:
    """Add ``patients``, ``history`` and ``export`` to the ``tractionlab`` parser's subcommands."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", default=None, metavar="FILE_OR_URL", help=_DB_HELP)
    patients = subparsers.add_parser(
        "patients", help="add, edit, list or show the patients of the record store",
        description="Patients are known by a pseudonymous id the clinic chooses (letters, digits, '-', '.'; "
        "never a name), with their sex, body mass and height.",
    )  # fmt: skip
    actions = patients.add_subparsers(dest="patients_command", required=True, metavar="ACTION")
    add = actions.add_parser("add", parents=[common], help="add a patient")
    add.add_argument("id", help="the patient's pseudonymous id")
    add.add_argument("--sex", default="unknown", help="female, male, other or unknown (default)")
    add.add_argument("--body-mass", type=float, default=None, metavar="KG", help="body mass, kg")
    add.add_argument("--height", type=float, default=None, metavar="M", help="height, m")
    add.add_argument("--notes", default="", help="free text (keep identifying details out)")
    add.set_defaults(run=_cmd_patients_add)
    edit = actions.add_parser("edit", parents=[common], help="change a patient's sex, body mass, height or notes")
    edit.add_argument("id", help="the patient's id")
    edit.add_argument("--sex", default=None, help="female, male, other or unknown")
    edit.add_argument("--body-mass", type=float, default=None, metavar="KG", help="body mass, kg")
    edit.add_argument("--height", type=float, default=None, metavar="M", help="height, m")
    edit.add_argument("--notes", default=None, help="free text, replacing the notes (keep identifying details out)")
    edit.set_defaults(run=_cmd_patients_edit)
    listing = actions.add_parser("list", parents=[common], help="list the patients")
    listing.set_defaults(run=_cmd_patients_list)
    show = actions.add_parser("show", parents=[common], help="one patient and their sessions")
    show.add_argument("id", help="the patient's id")
    show.set_defaults(run=_cmd_patients_show)
    history = subparsers.add_parser(
        "history", parents=[common], help="a patient's progress: a table and a figure (MSE per trial across sessions)",
        description="Prints every session and trial of the patient (MSE, RMS and largest error, traction, outcome, "
        "events) and writes <out>/<ID>_history.png and .svg.",
    )  # fmt: skip
    history.add_argument("id", help="the patient's id")
    history.add_argument("--out", default="results/history", help="folder of the figure (default: results/history)")
    history.set_defaults(run=_cmd_history)
    export = subparsers.add_parser(
        "export", parents=[common], help="export a patient's records: FHIR R5 JSON, CSV or Parquet",
        description="fhir: one Bundle (Patient, a Procedure per session, Observations per trial metric, SampledData "
        "traces) in <out>/<ID>.fhir.json; csv / parquet: one file per table (patient, sessions, trials, events, "
        "traces, feedforwards).",
    )  # fmt: skip
    export.add_argument("id", help="the patient's id")
    export.add_argument("--format", default="fhir", help="fhir (default), csv or parquet")
    export.add_argument("--out", default="results/export", help="output folder (default: results/export)")
    export.set_defaults(run=_cmd_export)


def add_patient_options(run_parser: argparse.ArgumentParser) -> None:
    """Give ``tractionlab run`` the options ``--patient ID`` and ``--db``."""
    run_parser.add_argument(
        "--patient", default=None, metavar="ID",
        help="record the session for this patient (one transaction per trial) and start from their last learned "
        "feedforward for the same exercise",
    )  # fmt: skip
    run_parser.add_argument("--db", default=None, metavar="FILE_OR_URL", help=_DB_HELP)


def open_patient_session(
    db: str | None, patient_id: str, prescription: Prescription, *, trials: int | None = None, text: str | None = None
) -> tuple[Store, StartingPoint, SessionRecorder]:
    """Open the store, find where the patient's learning starts, and open a recorded session.

    Returns the store (close it after the run), the starting point (its ``memory`` goes to
    ``run_session``, its ``reason`` to the operator) and the recorder (its ``on_trial`` is called
    after each trial; ``finish`` at the end, ``close(SessionOutcome.INTERRUPTED)`` if the run raises).
    ``text`` is the prescription's TOML (default: its source file's).
    """
    records = _records()
    store = records.Store.open(db)
    try:
        start = store.starting_point(patient_id, records.exercise_of(prescription))
        recorder = records.SessionRecorder.begin(store, patient_id, prescription, start=start, trials=trials, text=text)
    except BaseException:
        store.close()
        raise
    return store, start, recorder


def run_recorded_session(
    db: str | None, patient_id: str, prescription: Prescription, *, trials: int | None = None
) -> SessionRecord:
    """``run_session`` for a patient of the record store: each trial stored as it ends.

    The session starts from the patient's last learned feedforward for the same exercise when it
    is compatible (the reason is printed either way); a run that raises closes the stored session
    as interrupted, and the trials stored before it stay.
    """
    from tractionlab.clinic.session import run_session

    records = _records()
    store, start, recorder = open_patient_session(db, patient_id, prescription, trials=trials)
    try:
        print(start.reason)

        def store_trial(trial: TrialRecord, memory: LearningMemory) -> None:
            recorder.on_trial(trial, memory)

        try:
            record = run_session(prescription, trials=trials, memory=start.memory, on_trial=store_trial)
        except BaseException:
            recorder.close(records.SessionOutcome.INTERRUPTED)
            raise
        recorder.finish(record)
    finally:
        store.close()
    return record

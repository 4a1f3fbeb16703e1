"""What the screen asks of the record store beyond :class:`~tractionlab.clinic.records.Store`'s
methods: a patient's details changed, and a patient's prescriptions (newest version first).

Both are one transaction on the store's own tables (:mod:`tractionlab.clinic.records.schema`);
they belong in :class:`~tractionlab.clinic.records.Store` (``update_patient``, ``prescriptions``)
and move there when the store's owner takes them.
"""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from tractionlab.clinic.records import PatientInfo, PrescriptionInfo, Store
from tractionlab.clinic.records import schema as db
from tractionlab.core.validation import ValidationError

__all__ = ["prescriptions", "update_patient"]


def update_patient(store: Store, patient: PatientInfo) -> PatientInfo:
    """Change a patient's sex, body mass, height and notes (the id and the date added stay).

    Parameters
    ----------
    store : Store
    patient : PatientInfo
        The patient's new details (validated when built); ``patient.id`` must be in the store.

    Returns
    -------
    PatientInfo
        The patient as stored now.
    """
    if not isinstance(patient, PatientInfo):
        raise ValidationError("patient", patient, "a PatientInfo")
    values = {"sex": patient.sex.value, "body_mass": patient.body_mass, "height": patient.height,
              "notes": patient.notes}  # fmt: skip
    with store.engine.begin() as conn:
        done = conn.execute(db.patients.update().where(db.patients.c.id == patient.id).values(**values))
        if done.rowcount != 1:
            raise ValidationError("patient.id", patient.id, "the id of a patient in the store")
    return store.patient(patient.id)


def _utc(value: datetime) -> datetime:
    return value if value.tzinfo is not None else value.replace(tzinfo=UTC)


def prescriptions(store: Store, patient_id: str) -> tuple[PrescriptionInfo, ...]:
    """The patient's prescriptions, newest version first (ValidationError for an unknown patient).

    Parameters
    ----------
    store : Store
    patient_id : str

    Returns
    -------
    tuple of PrescriptionInfo
    """
    store.patient(patient_id)  # an unknown or malformed id is refused here
    p = db.prescriptions
    with store.engine.connect() as conn:
        rows = conn.execute(sa.select(p).where(p.c.patient_id == patient_id).order_by(p.c.version.desc()))
        found = rows.mappings().all()
    return tuple(
        PrescriptionInfo(
            id=int(r["id"]), patient_id=r["patient_id"], version=int(r["version"]), sha256=r["sha256"],
            toml=r["toml"], source=r["source"], created_by=r["created_by"], created_at=_utc(r["created_at"]),
        )
        for r in found
    )  # fmt: skip

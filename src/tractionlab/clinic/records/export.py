"""A patient's records out of the store: FHIR R5 (``fhir.resources``), CSV and Parquet (pandas).

FHIR: one ``Bundle`` of type ``collection`` holding

- the ``Patient`` (id and identifier: the pseudonym; gender), and an ``Observation`` each for
  the body mass (LOINC 29463-7) and height (LOINC 8302-2) when known; the free-text notes stay
  in the store (they are not meant to leave it);
- a ``Procedure`` per session (status completed / stopped / in-progress, its period, the
  prescription's version and hash, the device, the software, where learning started);
- an ``Observation`` per trial and metric (``urn:tractionlab:metric`` codes: ``rms-error``,
  ``max-error``, ``mse-gamma``, ``mse-gamma-dot``, ``max-tension-1``, ``max-tension-2``,
  ``max-traction``, ``outcome``), ``partOf`` its Procedure, in UCUM units (rad, rad2, rad2/s2,
  N); the MSE of a stopped trial is absent (``dataAbsentReason`` not-performed);
- an ``Observation`` per trial with the traces as ``SampledData`` components (one per channel,
  interval ``dt`` in s, 9 significant digits, ``E`` for a sample that was not a number).

References are ``urn:uuid:`` full URLs (UUID 5 of the resource's id), so that a bundle of the
same records is the same bundle. :func:`read_fhir` parses one back (validating it again).

Tables (CSV or Parquet, one file each): ``patient``, ``sessions``, ``trials``, ``events``,
``traces`` (one row per trial and sample, a column per channel) and ``feedforwards`` (one row
per stored feedforward and sample: ``u_f``).
"""

from __future__ import annotations

import enum
import json
import math
import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.clinic.records.entries import SessionInfo, SessionOutcome, TrialInfo
from tractionlab.clinic.records.history import History
from tractionlab.clinic.records.store import Store
from tractionlab.core.files import atomic_open, write_text_atomic
from tractionlab.core.validation import ValidationError

__all__ = ["EXPORT_FORMATS", "FHIR_METRICS", "ExportFormat", "FhirRecords", "export", "export_fhir", "export_tables",
           "fhir_bundle", "read_fhir"]  # fmt: skip


class ExportFormat(enum.StrEnum):
    """The formats of ``tractionlab export``."""

    FHIR = "fhir"
    CSV = "csv"
    PARQUET = "parquet"


#: The names of the export formats (``tractionlab export --format``).
EXPORT_FORMATS = tuple(f.value for f in ExportFormat)
_UCUM = "http://unitsofmeasure.org"
_METRIC = "urn:tractionlab:metric"
_TRACE = "urn:tractionlab:trace"
_NS = uuid.UUID("6f1d7c2e-2b8a-5e4f-9a51-7472616374a0")  # namespace of this package's resource UUIDs
#: Per-trial metrics: code -> (TrialInfo attribute or max_tensions index, UCUM unit, display).
FHIR_METRICS: dict[str, tuple[str, str, str]] = {
    "rms-error": ("rms_error", "rad", "RMS side-bending tracking error (true, up to a stop)"),
    "max-error": ("max_error", "rad", "largest side-bending tracking error"),
    "mse-gamma": ("mse_gamma", "rad2", "mean squared error of gamma over the horizon"),
    "mse-gamma-dot": ("mse_gamma_dot", "rad2/s2", "mean squared error of gamma_dot over the horizon"),
    "max-tension-1": ("max_tensions.0", "N", "largest tension of cable 1"),
    "max-tension-2": ("max_tensions.1", "N", "largest tension of cable 2"),
    "max-traction": ("max_traction", "N", "largest traction at the brace"),
}
#: Trace channels: code -> (trace name, column or None, UCUM unit).
_CHANNELS: dict[str, tuple[str, int | None, str]] = {
    "gamma": ("x", 0, "rad"), "gamma-dot": ("x", 1, "rad/s"), "gamma-measured": ("y", 0, "rad"),
    "gamma-dot-measured": ("y", 1, "rad/s"), "gamma-desired": ("gamma_d", None, "rad"), "torque": ("u", None, "N.m"),
    "torque-feedback": ("u_b", None, "N.m"), "tensions": ("tensions", None, "N"),
    "tensions-command": ("tensions_command", None, "N"), "traction-demand": ("traction_demand", None, "N"),
    "traction": ("traction", None, "N"), "traction-supervisor": ("traction_supervisor", None, "N"),
}  # fmt: skip
_PROCEDURE_STATUS = {
    SessionOutcome.COMPLETED: "completed", SessionOutcome.STOPPED: "stopped",
    SessionOutcome.INTERRUPTED: "stopped", SessionOutcome.RUNNING: "in-progress",
}  # fmt: skip


def _urn(kind: str, ident: str) -> str:
    return f"urn:uuid:{uuid.uuid5(_NS, f'{kind}/{ident}')}"


def _ref(kind: str, ident: str) -> dict[str, str]:
    return {"reference": _urn(kind, ident), "type": kind}


def _iso(t: datetime) -> str:
    return t.isoformat(timespec="milliseconds")


def _quantity(value: float, unit: str) -> dict[str, Any]:
    return {"value": float(value), "unit": unit, "system": _UCUM, "code": unit}


def _metric_value(trial: TrialInfo, attribute: str) -> float | None:
    if attribute.startswith("max_tensions."):
        return trial.max_tensions[int(attribute.rsplit(".", 1)[1])]
    value = getattr(trial, attribute)
    return None if value is None else float(value)


def _patient_resources(history: History) -> list[dict[str, Any]]:
    p = history.patient
    out: list[dict[str, Any]] = [{
        "resourceType": "Patient", "id": p.id,
        "identifier": [{"system": "urn:tractionlab:patient-id", "value": p.id}], "gender": p.sex.value,
    }]  # fmt: skip
    for code, display, value, unit in (("29463-7", "Body weight", p.body_mass, "kg"),
                                       ("8302-2", "Body height", p.height, "m")):  # fmt: skip
        if value is not None:
            out.append({
                "resourceType": "Observation", "id": f"{p.id}-{code}", "status": "final",
                "category": [{"coding": [{"system": "http://terminology.hl7.org/CodeSystem/observation-category",
                                          "code": "vital-signs"}]}],
                "code": {"coding": [{"system": "http://loinc.org", "code": code, "display": display}]},
                "subject": _ref("Patient", p.id), "effectiveDateTime": _iso(p.created_at) if p.created_at else None,
                "valueQuantity": _quantity(value, unit),
            })  # fmt: skip
    return out


def _procedure(pid: str, s: SessionInfo, sha: str) -> dict[str, Any]:
    period = {"start": _iso(s.started_at)} | ({"end": _iso(s.ended_at)} if s.ended_at else {})
    return {
        "resourceType": "Procedure", "id": f"session-{s.id}",
        "identifier": [{"system": "urn:tractionlab:session", "value": str(s.id)}],
        "status": _PROCEDURE_STATUS[s.outcome],
        "code": {"coding": [{"system": "urn:tractionlab:procedure", "code": "traction-session",
                             "display": "cable-driven traction with side-bending exercise under CILC"}]},
        "subject": _ref("Patient", pid), "occurrencePeriod": period,
        "outcome": {"text": s.outcome.value},
        "note": [{"text": f"prescription v{s.prescription_version} (sha256 {sha}); {len(s.trials)} of "
                          f"{s.trials_planned} trials; device: {s.device}; {s.software_version}; {s.start_note}"}],
    }  # fmt: skip


def _trial_observations(pid: str, s: SessionInfo, t: TrialInfo) -> list[dict[str, Any]]:
    base = {
        "resourceType": "Observation", "status": "final", "subject": _ref("Patient", pid),
        "partOf": [_ref("Procedure", f"session-{s.id}")],
        "identifier": [{"system": "urn:tractionlab:trial", "value": f"{s.id}.{t.index}"}],
        "effectiveDateTime": _iso(s.started_at + timedelta(seconds=t.start_time)),
    }  # fmt: skip
    out = []
    for code, (attribute, unit, display) in FHIR_METRICS.items():
        obs = base | {"id": f"trial-{t.id}-{code}",
                      "code": {"coding": [{"system": _METRIC, "code": code, "display": display}]}}  # fmt: skip
        value = _metric_value(t, attribute)
        if value is None:
            obs["dataAbsentReason"] = {"coding": [{"system": "http://terminology.hl7.org/CodeSystem/data-absent-reason",
                                                   "code": "not-performed"}]}  # fmt: skip
        else:
            obs["valueQuantity"] = _quantity(value, unit)
        out.append(obs)
    out.append(base | {
        "id": f"trial-{t.id}-outcome", "code": {"coding": [{"system": _METRIC, "code": "outcome"}]},
        "valueCodeableConcept": {"coding": [{"system": "urn:tractionlab:trial-outcome", "code": t.outcome.value}]},
    })  # fmt: skip
    return out


def _sampled(values: np.ndarray, unit: str, dt: float) -> dict[str, Any]:
    flat = np.asarray(values, dtype=float)
    dims = 1 if flat.ndim == 1 else int(flat.shape[1])
    data = " ".join(format(x, ".9g") if math.isfinite(x) else "E" for x in flat.ravel())
    return {"origin": _quantity(0.0, unit), "interval": dt, "intervalUnit": "s", "dimensions": dims, "data": data}


def _trace_observation(pid: str, s: SessionInfo, t: TrialInfo, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    dt = float(arrays["t"][1] - arrays["t"][0]) if len(arrays["t"]) > 1 else 0.0
    dt = float(np.round(dt, 12))
    components = []
    for code, (name, column, unit) in _CHANNELS.items():
        values = arrays[name] if column is None else arrays[name][:, column]
        components.append({"code": {"coding": [{"system": _TRACE, "code": code}]},
                           "valueSampledData": _sampled(values, unit, dt)})  # fmt: skip
    return {
        "resourceType": "Observation", "id": f"trial-{t.id}-traces", "status": "final",
        "code": {"coding": [{"system": _METRIC, "code": "traces", "display": "per-sample traces of the trial"}]},
        "subject": _ref("Patient", pid), "partOf": [_ref("Procedure", f"session-{s.id}")],
        "identifier": [{"system": "urn:tractionlab:trial", "value": f"{s.id}.{t.index}"}],
        "component": components,
    }  # fmt: skip


def fhir_bundle(store: Store, pid: str, *, traces: bool = True) -> Any:
    """The patient's records as a validated ``fhir.resources`` R5 ``Bundle`` (see the module docstring).

    Parameters
    ----------
    store : Store
        An open record store.
    pid : str
        The patient's pseudonymous id.
    traces : bool
        Include the per-sample traces of every trial.

    Returns
    -------
    fhir.resources.bundle.Bundle
        The validated bundle.
    """
    from fhir.resources.bundle import Bundle

    history = store.history(pid)
    resources = _patient_resources(history)
    for s in history.sessions:
        resources.append(_procedure(pid, s, store.prescription(s.prescription_id).sha256))
        for t in s.trials:
            resources += _trial_observations(pid, s, t)
            if traces:
                resources.append(_trace_observation(pid, s, t, store.traces(t.id)))
    entries = [{"fullUrl": _urn(r["resourceType"], r["id"]), "resource": {k: x for k, x in r.items() if x is not None}}
               for r in resources]  # fmt: skip
    return Bundle.model_validate({"resourceType": "Bundle", "type": "collection", "entry": entries})


def _private(out: str | Path) -> Path:
    """The export folder, created owner-only if new (exports are health records)."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    return folder


def export_fhir(store: Store, pid: str, out: str | Path, *, traces: bool = True) -> list[Path]:
    """Write ``<out>/<pid>.fhir.json`` (a Bundle, readable by its owner only); returns the files written.

    Parameters
    ----------
    store : Store
        An open record store.
    pid : str
        The patient's pseudonymous id.
    out : str or pathlib.Path
        The export folder (created owner-only if new).
    traces : bool
        Include the per-sample traces.

    Returns
    -------
    list of pathlib.Path
        The bundle's file.
    """
    bundle = fhir_bundle(store, pid, traces=traces)
    path = write_text_atomic(_private(out) / f"{pid}.fhir.json", bundle.model_dump_json(indent=1))
    path.chmod(0o600)
    return [path]


@dataclass(frozen=True)
class FhirRecords:
    """What :func:`read_fhir` finds in a bundle.

    Attributes
    ----------
    patient : Any
        The ``fhir.resources`` Patient.
    procedures : dict
        Session id -> Procedure.
    metrics : dict
        ``(session id, trial index, metric code)`` -> value (None when absent).
    traces : dict
        ``(session id, trial index, channel code)`` -> array (``(n,)`` or ``(n, dimensions)``).
    """

    patient: Any
    procedures: dict[int, Any]
    metrics: dict[tuple[int, int, str], float | str | None]
    traces: dict[tuple[int, int, str], np.ndarray]


def _sampled_array(sd: Any) -> np.ndarray:
    values = np.array([math.nan if x in ("E", "L", "U") else float(x) for x in str(sd.data).split()], dtype=float)
    dims = int(sd.dimensions)
    return values if dims == 1 else values.reshape(-1, dims)


def read_fhir(path: str | Path) -> FhirRecords:
    """Read (and validate again) a bundle written by :func:`export_fhir`.

    Parameters
    ----------
    path : str or pathlib.Path
        A bundle of :func:`export_fhir`.

    Returns
    -------
    FhirRecords
        The patient, procedures, metrics and traces found.
    """
    from fhir.resources.bundle import Bundle

    bundle = Bundle.model_validate_json(Path(path).read_text(encoding="utf-8"))
    patient, procedures, metrics, traces = None, {}, {}, {}
    for entry in bundle.entry or []:
        res: Any = entry.resource
        kind = res.get_resource_type()
        if kind == "Patient":
            patient = res
        elif kind == "Procedure":
            procedures[int(res.identifier[0].value)] = res
        elif kind == "Observation" and res.identifier and res.identifier[0].system == "urn:tractionlab:trial":
            session, index = (int(x) for x in res.identifier[0].value.split("."))
            code = res.code.coding[0].code
            if code == "traces":
                for comp in res.component:
                    traces[(session, index, comp.code.coding[0].code)] = _sampled_array(comp.valueSampledData)
            elif code == "outcome":
                metrics[(session, index, code)] = res.valueCodeableConcept.coding[0].code
            else:
                metrics[(session, index, code)] = None if res.valueQuantity is None else float(res.valueQuantity.value)
    if patient is None:
        raise ValidationError("file", str(path), "a tractionlab FHIR bundle with a Patient")
    return FhirRecords(patient=patient, procedures=procedures, metrics=metrics, traces=traces)


# ---------------------------------------------------------------------------- tables
def _frames(store: Store, pid: str) -> dict[str, Any]:
    import pandas as pd  # type: ignore[import-untyped]

    history = store.history(pid)
    p = history.patient
    patient = {"id": p.id, "sex": p.sex.value, "body_mass_kg": p.body_mass, "height_m": p.height, "notes": p.notes,
               "created_at": p.created_at}  # fmt: skip
    frames = {"patient": pd.DataFrame([patient])}
    frames["sessions"] = pd.DataFrame([{
        "session_id": s.id, "prescription_id": s.prescription_id, "prescription_version": s.prescription_version,
        "exercise_key": s.exercise_key, "device": s.device, "software_version": s.software_version,
        "trials_planned": s.trials_planned, "trials_run": len(s.trials), "start_note": s.start_note,
        "start_feedforward_id": s.start_feedforward_id, "started_at": s.started_at, "ended_at": s.ended_at,
        "outcome": s.outcome.value} for s in history.sessions],
        columns=["session_id", "prescription_id", "prescription_version", "exercise_key", "device",
                 "software_version", "trials_planned", "trials_run", "start_note", "start_feedforward_id",
                 "started_at", "ended_at", "outcome"])  # fmt: skip
    frames["trials"] = pd.DataFrame([_trial_row(t) for t in history.trials], columns=_TRIAL_COLUMNS)
    frames["events"] = pd.DataFrame(
        [{"trial_id": t.id, "seq": ev.seq, "time_s": ev.time, "kind": ev.kind, "message": ev.message,
          "values": json.dumps(ev.values, sort_keys=True)} for t in history.trials for ev in t.events],
        columns=["trial_id", "seq", "time_s", "kind", "message", "values"])  # fmt: skip
    frames["traces"] = _trace_frame(store, history)
    frames["feedforwards"] = _feedforward_frame(store, history)
    return frames


_TRIAL_COLUMNS = ["trial_id", "session_id", "trial_index", "start_time_s", "n_samples", "rms_error_rad",
                  "max_error_rad", "mse_gamma_rad2", "mse_gamma_dot_rad2_s2", "max_tension_1_n", "max_tension_2_n",
                  "max_traction_n", "outcome", "stop_time_s", "n_events", "feedforward_version"]  # fmt: skip


def _trial_row(t: TrialInfo) -> dict[str, Any]:
    return {
        "trial_id": t.id, "session_id": t.session_id, "trial_index": t.index, "start_time_s": t.start_time,
        "n_samples": t.n_samples, "rms_error_rad": t.rms_error, "max_error_rad": t.max_error,
        "mse_gamma_rad2": t.mse_gamma, "mse_gamma_dot_rad2_s2": t.mse_gamma_dot, "max_tension_1_n": t.max_tensions[0],
        "max_tension_2_n": t.max_tensions[1], "max_traction_n": t.max_traction, "outcome": t.outcome.value,
        "stop_time_s": t.stop_time, "n_events": len(t.events), "feedforward_version": t.feedforward_version,
    }  # fmt: skip


def _trace_frame(store: Store, history: History) -> Any:
    import pandas as pd

    parts = []
    for t in history.trials:
        a = store.traces(t.id)
        n = len(a["t"])

        def col(x: np.ndarray, n: int = n) -> np.ndarray:
            out = np.full(n, np.nan)
            out[: len(x)] = x
            return out

        parts.append(pd.DataFrame({
            "trial_id": t.id, "sample": np.arange(n), "t_s": a["t"], "gamma_rad": col(a["x"][:, 0]),
            "gamma_dot_rad_s": col(a["x"][:, 1]), "gamma_measured_rad": col(a["y"][:, 0]),
            "gamma_dot_measured_rad_s": col(a["y"][:, 1]), "gamma_desired_rad": col(a["gamma_d"]),
            "torque_nm": col(a["u"]), "torque_feedback_nm": col(a["u_b"]),
            "tension_1_n": col(a["tensions"][:, 0]), "tension_2_n": col(a["tensions"][:, 1]),
            "tension_command_1_n": col(a["tensions_command"][:, 0]),
            "tension_command_2_n": col(a["tensions_command"][:, 1]),
            "traction_demand_n": col(a["traction_demand"]), "traction_n": col(a["traction"]),
            "traction_supervisor_n": col(a["traction_supervisor"]),
            "mode": pd.array(list(a["mode"]) + [None] * (n - len(a["mode"])), dtype="string"),
        }))  # fmt: skip
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame({"trial_id": [], "sample": []})


def _feedforward_frame(store: Store, history: History) -> Any:
    import pandas as pd

    parts = []
    for t in history.trials:
        if t.feedforward_version is None:
            continue
        memory = store.feedforward_of_trial(t.id)
        u_f = memory.u_f[:, 0]
        parts.append(pd.DataFrame({"trial_id": t.id, "version": t.feedforward_version, "sample": np.arange(len(u_f)),
                                   "u_f_nm": u_f}))  # fmt: skip
    cols = ["trial_id", "version", "sample", "u_f_nm"]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=cols)


def export_tables(store: Store, pid: str, out: str | Path, fmt: ExportFormat | str = ExportFormat.CSV) -> list[Path]:
    """Write the patient's tables as ``<out>/<pid>_<table>.csv`` or ``.parquet`` (owner-only); returns the files.

    Parameters
    ----------
    store : Store
        An open record store.
    pid : str
        The patient's pseudonymous id.
    out : str or pathlib.Path
        The export folder (created owner-only if new).
    fmt : ExportFormat or str
        ``csv`` or ``parquet``.

    Returns
    -------
    list of pathlib.Path
        One file per table.
    """
    fmt = ExportFormat(fmt) if fmt in EXPORT_FORMATS else fmt
    if fmt not in (ExportFormat.CSV, ExportFormat.PARQUET):
        raise ValidationError("--format", fmt, "csv or parquet for tables")
    paths = []
    folder = _private(out)
    for name, frame in _frames(store, pid).items():
        path = folder / f"{pid}_{name}.{fmt}"
        if fmt is ExportFormat.CSV:
            with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
                frame.to_csv(fh, index=False)
        else:
            with atomic_open(path, "wb") as fh:
                frame.to_parquet(fh, index=False)
        path.chmod(0o600)
        paths.append(path)
    return paths


def export(store: Store, pid: str, out: str | Path, fmt: ExportFormat | str) -> list[Path]:
    """Export in one of :data:`EXPORT_FORMATS` (an explicit mapping: an unknown name lists the known ones).

    Parameters
    ----------
    store : Store
        An open record store.
    pid : str
        The patient's pseudonymous id.
    out : str or pathlib.Path
        The export folder (created owner-only if new).
    fmt : ExportFormat or str
        One of :data:`EXPORT_FORMATS`.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValidationError("--format", fmt, f"one of {list(EXPORT_FORMATS)}")
    writers = {
        ExportFormat.FHIR: lambda: export_fhir(store, pid, out),
        ExportFormat.CSV: lambda: export_tables(store, pid, out, ExportFormat.CSV),
        ExportFormat.PARQUET: lambda: export_tables(store, pid, out, ExportFormat.PARQUET),
    }
    return writers[ExportFormat(fmt)]()

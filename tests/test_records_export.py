"""Exports: a FHIR R5 bundle that validates with fhir.resources and reads back; CSV and Parquet through pandas."""

from __future__ import annotations

import json
import stat

import numpy as np
import pandas as pd
import pydantic
import pytest

from records_common import plan
from tractionlab.clinic.records import PatientInfo, Store, TrialOutcome, record_session
from tractionlab.clinic.records.export import FHIR_METRICS, export, export_fhir, export_tables, fhir_bundle, read_fhir
from tractionlab.clinic.session import Fault, run_session
from tractionlab.core.validation import ValidationError

P, TEXT = plan()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = Store.open(tmp_path_factory.mktemp("export") / "records.sqlite")
    s.add_patient(PatientInfo("P-42", sex="female", body_mass=64.0, height=1.68, notes="private note"))
    record_session(s, "P-42", P, run_session(P), text=TEXT)
    record_session(s, "P-42", P, run_session(P, faults=(Fault("tension", trial=1, time=0.5),)), text=TEXT)
    yield s
    s.close()


def test_the_fhir_bundle_validates_and_reads_back(store, tmp_path):
    (path,) = export_fhir(store, "P-42", tmp_path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert "private note" not in path.read_text()  # the notes stay in the store
    back = read_fhir(path)
    history = store.history("P-42")
    assert back.patient.id == "P-42" and back.patient.gender == "female"
    assert sorted(back.procedures) == [s.id for s in history.sessions]
    assert [back.procedures[s.id].status for s in history.sessions] == ["completed", "stopped"]
    n_checked = 0
    for s in history.sessions:
        for t in s.trials:
            assert back.metrics[(s.id, t.index, "outcome")] == t.outcome.value
            for code, (attribute, _unit, _display) in FHIR_METRICS.items():
                want = (
                    t.max_tensions[int(attribute[-1])]
                    if attribute.startswith("max_tensions")
                    else getattr(t, attribute)
                )
                got = back.metrics[(s.id, t.index, code)]
                assert (got is None) if want is None else got == pytest.approx(want, rel=1e-15), code
                n_checked += 1
            traces = store.traces(t.id)
            np.testing.assert_allclose(back.traces[(s.id, t.index, "gamma")], traces["x"][:, 0], rtol=1e-8, atol=1e-15)
            np.testing.assert_allclose(back.traces[(s.id, t.index, "tensions")], traces["tensions"], rtol=1e-8)
            measured = back.traces[(s.id, t.index, "gamma-measured")]
            assert np.array_equal(np.isnan(measured), np.isnan(traces["y"][:, 0]))  # 'E' where no number was read
    assert n_checked == len(history.trials) * len(FHIR_METRICS)
    stopped = history.sessions[1].trials[1]
    assert stopped.outcome is TrialOutcome.STOPPED and back.metrics[(history.sessions[1].id, 1, "mse-gamma")] is None


@pytest.mark.parametrize(
    ("kind", "spoil"),
    [
        ("Procedure", lambda r: r.pop("subject")),  # required
        ("Procedure", lambda r: r["occurrencePeriod"].update(start="after lunch")),  # not a dateTime
        ("Observation", lambda r: r.update(valueString="x")),  # two value[x] at once
        ("Patient", lambda r: r.update(name_given="Jane")),  # no such element
    ],
)
def test_fhir_validation_is_real(store, kind, spoil):
    # fhir.resources checks structure, types, cardinality and choice types (not value-set bindings:
    # the codes the export writes come from fixed tables)
    from fhir.resources.bundle import Bundle

    data = json.loads(fhir_bundle(store, "P-42", traces=False).model_dump_json())
    Bundle.model_validate(data)
    resources = [e["resource"] for e in data["entry"] if e["resource"]["resourceType"] == kind]
    spoil(next(r for r in resources if kind != "Observation" or "valueQuantity" in r))
    with pytest.raises(pydantic.ValidationError):
        Bundle.model_validate(data)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_tables_read_back_through_pandas(store, tmp_path, fmt):
    paths = export(store, "P-42", tmp_path, fmt)
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in paths)
    read = {p.stem.split("_", 1)[1]: (pd.read_csv(p) if fmt == "csv" else pd.read_parquet(p)) for p in paths}
    assert set(read) == {"patient", "sessions", "trials", "events", "traces", "feedforwards"}
    history = store.history("P-42")
    trials = read["trials"]
    assert list(trials["trial_id"]) == [t.id for t in history.trials]
    np.testing.assert_array_equal(trials["rms_error_rad"], [t.rms_error for t in history.trials])
    assert list(trials["outcome"]) == [t.outcome.value for t in history.trials]
    assert trials["mse_gamma_rad2"].isna().tolist() == [t.mse_gamma is None for t in history.trials]
    assert len(read["events"]) == sum(len(t.events) for t in history.trials) > 0
    traces = read["traces"]
    assert len(traces) == sum(t.n_samples + 1 for t in history.trials)
    first = history.trials[0]
    rows = traces[traces["trial_id"] == first.id]
    stored = store.traces(first.id)
    np.testing.assert_array_equal(rows["gamma_rad"], stored["x"][:, 0])
    np.testing.assert_array_equal(rows["tension_2_n"].to_numpy()[:-1], stored["tensions"][:, 1])
    assert np.isnan(rows["tension_2_n"].to_numpy()[-1])  # n + 1 samples of state, n of commands
    assert list(rows["mode"].iloc[:-1]) == list(stored["mode"])
    ff = read["feedforwards"]
    u_f = ff[(ff["trial_id"] == first.id)]["u_f_nm"].to_numpy()
    np.testing.assert_array_equal(u_f, store.feedforward_of_trial(first.id).u_f[:, 0])
    assert read["patient"]["notes"].iloc[0] == "private note" and read["patient"]["sex"].iloc[0] == "female"


def test_an_unknown_format_lists_the_known_ones(store, tmp_path):
    with pytest.raises(ValidationError, match=r"--format: expected one of \['fhir', 'csv', 'parquet'\], got 'xml'"):
        export(store, "P-42", tmp_path, "xml")
    with pytest.raises(ValidationError, match="csv or parquet"):
        export_tables(store, "P-42", tmp_path, "fhir")

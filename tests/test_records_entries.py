"""The record store's entries: a trial as written (TrialData) and as stored (TrialInfo) share one set of metrics."""

from __future__ import annotations

import dataclasses

import pytest

from tractionlab.clinic.records.entries import TrialData, TrialInfo, TrialOutcome

METRICS = ("index", "start_time", "n_samples", "rms_error", "max_error", "mse_gamma", "mse_gamma_dot",
           "max_tensions", "max_traction", "outcome", "stop_time")  # fmt: skip


def test_the_written_and_the_stored_trial_have_the_same_metrics() -> None:
    written = {f.name: f.type for f in dataclasses.fields(TrialData)}
    stored = {f.name: f.type for f in dataclasses.fields(TrialInfo)}
    assert tuple(written)[: len(METRICS)] == tuple(stored)[: len(METRICS)] == METRICS
    assert all(written[name] == stored[name] for name in METRICS)
    assert set(stored) - set(METRICS) == {"id", "session_id", "events", "feedforward_version"}


def test_a_stored_trial_is_built_by_keyword() -> None:
    values = dict(index=0, start_time=0.0, n_samples=600, rms_error=0.01, max_error=0.02, mse_gamma=1e-4,
                  mse_gamma_dot=2e-4, max_tensions=(80.0, 90.0), max_traction=160.0, outcome=TrialOutcome.LEARNED,
                  stop_time=None)  # fmt: skip
    info = TrialInfo(**values, id=7, session_id=3, events=(), feedforward_version=1)
    assert (info.id, info.session_id, info.index, info.max_tensions) == (7, 3, 0, (80.0, 90.0))
    with pytest.raises(TypeError):  # the former order (id, session_id, index, ...) fails loudly
        TrialInfo(7, 3, *values.values(), (), 1)

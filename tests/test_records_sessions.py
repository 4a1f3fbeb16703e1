"""Learning carries over: with the paper's prescription, a second session starts where the first left off.

The sessions are the current ``run_session``'s, and the memory the second starts from is the one
the store hands back (:meth:`Store.starting_point`), not the first session's object.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tractionlab.clinic.prescription import load_prescription
from tractionlab.clinic.records import PatientInfo, Store, exercise_of, record_session
from tractionlab.clinic.session import run_session

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "prescription.toml"


@pytest.fixture(scope="module")
def paper():
    return load_prescription(EXAMPLE)


def test_a_second_session_starts_where_the_first_left_off(paper, tmp_path):
    store = Store.open(tmp_path / "records.sqlite")
    store.add_patient(PatientInfo("P-7", sex="male", body_mass=78.0, height=1.76))
    exercise = exercise_of(paper)
    first_start = store.starting_point("P-7", exercise)
    assert first_start.fresh
    first = run_session(paper, trials=2, memory=first_start.memory)
    record_session(store, "P-7", paper, first, start=first_start)  # the text is examples/prescription.toml's
    start = store.starting_point("P-7", exercise)
    assert start.feedforward.version == 2 and start.memory.trial == 2
    assert np.array_equal(start.memory.u_f, first.memory.u_f)
    second = run_session(paper, trials=1, memory=start.memory)
    record_session(store, "P-7", paper, second, start=start)
    history = store.history("P-7")
    fresh, last, resumed = history.mse()
    assert [s.start_feedforward_id for s in history.sessions] == [None, start.feedforward.id]
    # the first trial of session 2 is where session 1 stopped (or better: it learns from that trial's
    # errors), far from a fresh start's error, which is session 1's first trial (same seed and noise)
    assert resumed <= 1.5 * last
    assert resumed < fresh / 20
    assert abs(math.log(resumed / last)) < abs(math.log(resumed / fresh))
    assert store.prescription(history.sessions[0].prescription_id).toml == EXAMPLE.read_text()
    store.close()

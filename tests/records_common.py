"""What the record store's tests share: a short prescription (and its TOML text) and a store on either backend."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from tractionlab.clinic.prescription import Prescription, parse_prescription

#: A short session (3 s trials at 5 ms, ~1 s of simulation each): the one of tests/test_session.py.
BASE: dict[str, Any] = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "male"},
    "limits": {"side_bending_deg": 9.0, "extension_deg": 20.0, "velocity_deg_s": 25.0, "acceleration_deg_s2": 180.0,
               "tracking_error_deg": 3.0},
    "motion": {"alpha_deg": 10.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 3.0, "fade_in_s": 1.5},
    "traction": {"mode": "constant", "set_force": 120.0, "max_n": 200.0, "ramp_up": 0.5, "hold": 2.0,
                 "ramp_down": 0.5, "rate_n_s": 300.0},
    "session": {"trials": 2, "trial_duration_s": 3.0},
    "safety": {"stop_ramp_s": 1.0},
}  # fmt: skip
BACKENDS = ("sqlite", "postgresql")


def plan(**changes: Any) -> tuple[Prescription, str]:
    """The prescription of ``BASE`` with ``table__key=value`` changes, and its TOML text."""
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        table, key = path.split("__")
        d[table][key] = value
    return parse_prescription(d), tomli_w.dumps(d)


def database(backend: str, tmp_path: Path, request: pytest.FixtureRequest) -> str:
    """A new, empty database of ``backend``: a SQLite file or a database on the test PostgreSQL server."""
    if backend == "sqlite":
        return str(tmp_path / "records.sqlite")
    return request.getfixturevalue("pg_url")

"""What the screen's tests share (no tests here): a short prescription, a store with a patient, a
screen process for the browser tests."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import tomllib
import warnings
from pathlib import Path
from typing import Any

import tomli_w

from tractionlab.clinic.prescription import Prescription, parse_prescription

#: Two trials of 2 s at 10 ms (200 samples: the check's convergence analysis stays quick), a
#: constant 60 N traction, motion slow enough for the patient's limits: the check passes.
SHORT: dict[str, Any] = {
    "patient": {"body_mass": 78.0, "height": 1.76, "sex": "male", "age": 52},
    "limits": {"side_bending_deg": 12.0, "extension_deg": 25.0, "velocity_deg_s": 20.0, "acceleration_deg_s2": 60.0,
               "tracking_error_deg": 3.0},
    "motion": {"alpha_deg": 20.0, "type": "pendulum", "amplitude_deg": 3.0, "period_s": 2.5, "fade_in_s": 1.0},
    "traction": {"mode": "constant", "set_force": 60.0, "max_n": 300.0, "ramp_up": 0.6, "hold": 0.8,
                 "ramp_down": 0.6, "rate_n_s": 200.0},
    "session": {"trials": 2, "trial_duration_s": 2.0, "dt_s": 0.01},
    "simulation": {"seed": 1, "gamma_noise_deg": 0.0, "initial_error_deg": 0.2},
}  # fmt: skip
SHORT_TEXT = tomli_w.dumps(SHORT)


def short(**changes: Any) -> tuple[Prescription, str]:
    """The short prescription with ``table__key=value`` changes, and its text."""
    doc = tomllib.loads(SHORT_TEXT)
    for path, value in changes.items():
        table, key = path.split("__")
        doc[table][key] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_prescription(doc), tomli_w.dumps(doc)


def store_with_patient(db: str, pid: str = "P-001", text: str | None = SHORT_TEXT) -> int:
    """A store with one patient (and a prescription, whose version is returned; 0 for none)."""
    from tractionlab.clinic.records import PatientInfo, Store

    with Store.open(db) as store:
        store.add_patient(PatientInfo(pid, sex="male", body_mass=78.0, height=1.76))
        return 0 if text is None else store.add_prescription(pid, text).version


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_screen(tmp: Path, *args: str, port: int | None = None) -> tuple[subprocess.Popen, str]:
    """``tractionlab ui`` in a process of its own (its output in ``tmp/ui.log``); returns it and its address."""
    port = port or free_port()
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}  # NiceGUI runs differently in pytest
    env["MPLBACKEND"] = "Agg"
    log = (tmp / f"ui-{port}.log").open("w")
    cmd = [sys.executable, "-m", "tractionlab.app.cli", "ui", "--port", str(port), *args]
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=tmp)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"tractionlab ui ended: {(tmp / f'ui-{port}.log').read_text()}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, f"http://127.0.0.1:{port}"
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("tractionlab ui did not listen within 60 s")


def stop_screen(proc: subprocess.Popen) -> None:
    """End a screen started by :func:`start_screen` (SIGTERM, then SIGKILL)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)

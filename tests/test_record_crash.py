"""A session record is complete and consistent, or visibly incomplete, whatever the moment of a crash.

:meth:`SessionRecord.write` writes into a fresh sibling folder and renames it into place; an
existing record is refused without ``overwrite`` (``tractionlab run --force``). The crash test
kills a writing subprocess (SIGKILL: nothing runs after it) at moments spread over the whole
write, a bounded number of times, and checks what is left after each kill.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from tractionlab.app import cli
from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import PLOT_FILES, RECORD_FILES, SessionRecord, check_record_folder, run_session
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError

SHORT = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "male"},
    "limits": {"side_bending_deg": 9.0, "extension_deg": 20.0, "velocity_deg_s": 25.0, "acceleration_deg_s2": 180.0,
               "tracking_error_deg": 3.0},
    "motion": {"alpha_deg": 10.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 3.0, "fade_in_s": 1.5},
    "traction": {"mode": "constant", "set_force": 120.0, "max_n": 200.0, "ramp_up": 0.5, "hold": 0.4,
                 "ramp_down": 0.5, "rate_n_s": 300.0},
    "session": {"trials": 2, "trial_duration_s": 1.4},
    "safety": {"stop_ramp_s": 1.0},
}  # fmt: skip


@pytest.fixture(scope="module")
def records() -> tuple[SessionRecord, SessionRecord]:
    """An old record (one trial) and a new one (two trials): a mix of the two is visible."""
    p = parse_prescription(copy.deepcopy(SHORT))
    return run_session(p, trials=1), run_session(p, trials=2)


def _digest(folder: Path) -> dict[str, str]:
    return {n: hashlib.sha256((folder / n).read_bytes()).hexdigest() for n in RECORD_FILES if (folder / n).exists()}


def _complete(folder: Path) -> int:
    """Check that ``folder`` holds one consistent record; its number of trials."""
    assert sorted(p.name for p in folder.iterdir() if p.name in RECORD_FILES) == sorted(RECORD_FILES)
    summary = tomllib.loads((folder / "summary.toml").read_text())
    with np.load(folder / "trials.npz") as data:
        trials = {name.split("_", 1)[0] for name in data.files}
    assert len(trials) == summary["trials_run"] == len(summary["trial"])
    memory = LearningMemory.load(folder / "memory.npz")
    assert memory.trial == summary["trials_run"]  # the memory of the same write (no stop: one update a trial)
    lines = (folder / "events.csv").read_text().splitlines()
    assert lines[0] == "time_s,kind,message,values"
    return int(summary["trials_run"])


# ---------------------------------------------------------------------------- refusing and replacing
def test_an_existing_record_is_refused_without_overwrite(tmp_path, records):
    old, new = records
    out = tmp_path / "rec"
    old.write(out)
    before = _digest(out)
    with pytest.raises(ValidationError, match=r"out.*holds one; --force replaces it"):
        new.write(out)
    assert _digest(out) == before
    paths = new.write(out, overwrite=True)
    assert sorted(p.name for p in paths) == sorted(RECORD_FILES)
    assert _complete(out) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing left aside


def test_a_folder_with_other_files_is_never_replaced(tmp_path, records):
    out = tmp_path / "results"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValidationError, match=r"notes\.txt"):
        records[0].write(out, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    records[0].write(out)  # an empty folder is fine
    assert _complete(out) == 1
    with pytest.raises(ValidationError, match="it is a file"):
        check_record_folder(out / "summary.toml")


def test_a_runtime_adds_its_own_files_to_the_record_atomically(tmp_path, records):
    """``extra`` TOML files (the drives' ``device.toml``) are written inside the same atomic folder,
    before ``summary.toml``, and belong to the record: a rewrite replaces them, other files are still
    refused, and a bad name is refused before anything is written."""
    old, new = records
    out = tmp_path / "rec"
    paths = old.write(out, extra={"device.toml": {"timing": {"cycles": 3}}})
    assert paths[0].name == "device.toml" and paths[-1].name == "summary.toml"
    assert tomllib.loads((out / "device.toml").read_text())["timing"]["cycles"] == 3
    with pytest.raises(ValidationError, match=r"device\.toml"):  # not a record's file unless named
        new.write(out, overwrite=True)
    check_record_folder(out, overwrite=True, also=("device.toml",))
    new.write(out, overwrite=True, extra={"device.toml": {"timing": {"cycles": 4}}})
    assert tomllib.loads((out / "device.toml").read_text())["timing"]["cycles"] == 4 and _complete(out) == 2
    for bad in ("events.csv", "sub/device.toml", "device.json"):
        with pytest.raises(ValidationError, match=r"extra"):
            new.write(tmp_path / "other", extra={bad: {}})
    assert not (tmp_path / "other").exists()


def test_a_failed_write_leaves_nothing_half_written(tmp_path, records, monkeypatch):
    from tractionlab.clinic import session as session_module

    out = tmp_path / "rec"
    records[0].write(out)
    before = _digest(out)

    def broken(path, arrays):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(session_module, "write_npz_atomic", broken)
    with pytest.raises(ValidationError, match="No space left"):
        records[1].write(out, overwrite=True)
    assert _digest(out) == before  # the old record, untouched
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _cli(args):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(args)
    return status, out.getvalue(), err.getvalue()


def test_cli_run_refuses_an_existing_record_before_simulating(tmp_path, records, monkeypatch):
    out = tmp_path / "rec"
    records[0].write(out)
    before = _digest(out)
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(SHORT))
    from tractionlab.clinic import session as session_module

    def never(*args, **kwargs):
        raise AssertionError("simulated although the folder was refused")

    monkeypatch.setattr(session_module, "run_session", never)
    status, _, err = _cli(["run", str(path), "--out", str(out)])
    assert status == 2 and err.strip().splitlines() == [
        f"tractionlab run: error: --out: expected a folder without a record (it holds one; --force replaces it), "
        f"got '{out}'"
    ]
    assert _digest(out) == before


def test_cli_run_force_replaces_the_record(tmp_path, records):
    out = tmp_path / "rec"
    records[1].write(out)
    (out / "session.png").write_bytes(b"old plot")
    path = tmp_path / "p.toml"
    d = copy.deepcopy(SHORT)
    d["session"]["trials"] = 1
    path.write_text(tomli_w.dumps(d))
    status, _, err = _cli(["run", str(path), "--out", str(out), "--force"])
    assert status == 0, err
    assert _complete(out) == 1
    assert (out / "session.png").read_bytes() != b"old plot" and all((out / n).exists() for n in PLOT_FILES)


# ---------------------------------------------------------------------------- killed mid-write
#: The writer: unpickles a record, slows every rename by a few ms (so that the kills spread over
#: every step of the write), says "ready", writes, says how long the write took.
WRITER = textwrap.dedent(
    """
    import os, pickle, sys, time
    from pathlib import Path
    record = pickle.loads(Path(sys.argv[2]).read_bytes())
    rename, replace = os.rename, os.replace
    def slow(f):
        def g(*a, **k):
            time.sleep(0.01)
            f(*a, **k)
            time.sleep(0.01)
        return g
    os.rename, os.replace = slow(rename), slow(replace)
    print("ready", flush=True)
    t = time.perf_counter()
    record.write(sys.argv[1], overwrite=True)
    print(f"done {time.perf_counter() - t}", flush=True)
    """
)
KILLS = 10


def _writer(out: Path, pkl: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out), str(pkl)], stdout=subprocess.PIPE, text=True,
                            env=env)  # fmt: skip
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def _leftovers(out: Path) -> dict[str, list[Path]]:
    siblings = [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    return {kind: [p for p in siblings if f".{kind}-" in p.name] for kind in ("partial", "replaced")}


def test_a_kill_at_any_moment_leaves_a_complete_record_or_a_visibly_incomplete_one(tmp_path, records):
    old, new = records
    pkl = tmp_path / "new.pkl"
    pkl.write_bytes(pickle.dumps(new))
    out = tmp_path / "rec"
    old.write(out)
    proc = _writer(out, pkl)  # one whole write: how long it takes
    line = proc.stdout.readline() if proc.stdout else ""
    assert proc.wait(timeout=60) == 0 and line.startswith("done")
    span = float(line.split()[1])
    assert _complete(out) == 2
    outcomes = []
    for i in range(KILLS):
        old.write(out, overwrite=True)
        proc = _writer(out, pkl)
        time.sleep(span * 1.2 * i / (KILLS - 1))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        left = _leftovers(out)
        if out.exists():
            # Whole: the old record or the new one, never a mix (their trial counts differ).
            outcomes.append({1: "old", 2: "new"}[_complete(out)])
        else:
            # Between the two renames: both complete records are in the hidden siblings.
            outcomes.append("aside")
            assert len(left["replaced"]) == 1 and _complete(left["replaced"][0]) == 1
            assert len(left["partial"]) == 1 and _complete(left["partial"][0]) == 2
        for p in left["partial"]:  # an interrupted write: never named like a record
            assert not (p / "summary.toml").exists() or _complete(p) == 2
        for p in left["partial"] + left["replaced"]:
            for f in p.iterdir():
                f.unlink()
            p.rmdir()
        if not out.exists():
            old.write(out)
    assert "old" in outcomes and "new" in outcomes, outcomes  # the kills spanned the write

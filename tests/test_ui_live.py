"""A live session's loop, without a browser: the hooks change no number, the operator's requests
reach the supervisor at the next sample, the screen's buffer carries the loop's samples, and a
loop whose screen stops beating stops itself through the supervisor.

The sessions here run the short prescription of ``test_ui_common`` (2 trials of 2 s) on the
simulated plant in a thread (paced faster than real time where only the numbers matter) and, once,
on the simulated drives in a process of their own (python-can's virtual bus, lock-step).
"""

from __future__ import annotations

import math
import time
import uuid

import numpy as np
import pytest

from test_ui_common import SHORT_TEXT, short, store_with_patient
from tractionlab.clinic.records import SessionOutcome, Store
from tractionlab.clinic.session import LiveHooks, run_session
from tractionlab.control.safety import EventKind, Mode, Request
from tractionlab.core.validation import ValidationError
from tractionlab.ui.live import COLUMNS, LiveSession, LiveSpec, MessageKind, Plant, RequestBox, SampleRing, WallClock


def _wait(live: LiveSession, until, timeout: float = 60.0) -> None:
    """Poll (and beat) until ``until(live)`` or the session ends."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and live.running and not until(live):
        live.beat()
        live.poll()
        time.sleep(0.02)


def _finish(live: LiveSession, timeout: float = 60.0) -> None:
    _wait(live, lambda s: False, timeout)
    assert not live.running, "the session did not end in time"
    assert live.join(10)


def test_hooks_change_no_number_and_see_every_sample():
    p, _ = short()
    seen: list[tuple[int, int]] = []
    hooks = LiveHooks(
        on_sample=lambda trial, tick, decision, period, after: seen.append((trial, tick.k)),
        request=lambda tick: None,
        clock=lambda dt, start: WallClock(dt, start, speed=100.0),
    )
    plain, live = run_session(p), run_session(p, live=hooks)
    for a, b in zip(plain.trials, live.trials, strict=True):
        for name in ("x", "y", "u", "tensions", "traction", "mode"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(plain.memory.u_f, live.memory.u_f)
    # one call per sample, the e(N) sample included: k = 0..N in each trial
    n = p.session.n_steps
    assert seen == [(i, k) for i in range(p.session.trials) for k in range(n + 1)]


def test_a_stop_posted_in_a_sample_acts_at_the_next_one():
    p, _ = short()
    box = RequestBox(heartbeat_timeout=60.0)
    posted: list[float] = []

    def on_sample(trial, tick, decision, period, after):
        box.beat()
        if trial == 0 and tick.k == 50:
            posted.append(box.post(Request.STOP))

    record = run_session(p, live=LiveHooks(on_sample=on_sample, request=box))
    stops = [e for e in record.events if e.kind == EventKind.EMERGENCY_STOP]
    assert posted == [pytest.approx(50 * p.session.dt)]  # the sample it was posted in
    assert len(stops) == 1 and stops[0].time == pytest.approx(51 * p.session.dt, abs=1e-12)
    assert record.trials[0].stop_index == 51 and len(record.trials) == 1  # the session ends there


def test_a_pause_holds_into_the_next_trial_until_resumed_and_a_paused_trial_never_learns():
    p, _ = short(limits__tracking_error_deg=10.0)  # the held leg may lag the plan without a stop
    box = RequestBox(heartbeat_timeout=60.0)

    def on_sample(trial, tick, decision, period, after):
        box.beat()
        if (trial, tick.k) == (0, 20):
            box.post(Request.PAUSE)
        if (trial, tick.k) == (1, 0):
            box.post(Request.RESUME)  # where the profile is still at the hold's traction (no jump to refuse)

    record = run_session(p, live=LiveHooks(on_sample=on_sample, request=box))
    first, second = record.trials
    assert not first.stopped and not second.stopped
    assert set(first.mode[21:]) == {"pause"} and set(first.mode[:21]) == {"run"}
    assert second.mode[0] == "pause" and set(second.mode[1:]) == {"run"}  # paused from its first sample
    assert [(e.kind, round(e.time, 6)) for e in record.events] == [
        ("pause", 0.21),
        ("pause", round(record.trial_starts[1], 6)),
        ("resume", round(record.trial_starts[1] + 0.01, 6)),
    ]
    assert not first.learned and not second.learned  # a held leg teaches nothing
    np.testing.assert_array_equal(record.memory.u_f, record.memories[0].u_f)


def test_request_box_hands_a_request_over_once_a_pause_until_a_resume_and_refuses_others():
    box = RequestBox(heartbeat_timeout=60.0)
    assert box(_tick(0)) is None
    assert box.post("stop") == 0.0
    assert box(_tick(1)) is Request.STOP and box(_tick(2)) is None
    assert box.post("pause") == pytest.approx(0.02)
    assert [box(_tick(k)) for k in (3, 4, 5)] == [Request.PAUSE] * 3  # held until a resume
    box.post("resume")
    assert [box(_tick(k)) for k in (6, 7)] == [Request.RESUME, None]
    with pytest.raises(ValidationError, match="request"):
        box.post("fault")  # the device's request, never the operator's


def _tick(k: int, dt: float = 0.01):
    from tractionlab.core.blocks import Tick

    return Tick(k, k * dt, k * dt)


def test_sample_ring_keeps_the_newest_rows():
    ring = SampleRing(capacity=8)
    for i in range(20):
        ring.write(tuple(float(i) for _ in COLUMNS))
    rows, n = ring.read(0)
    assert n == 20 and rows[:, 0].tolist() == list(range(13, 20))  # the reader skips to the newest 7
    rows, n = ring.read(18)
    assert rows[:, 0].tolist() == [18.0, 19.0]
    assert ring.read(20)[0].shape == (0, len(COLUMNS))


@pytest.fixture
def db(tmp_path):
    path = str(tmp_path / "records.sqlite")
    store_with_patient(path)
    return path


def test_a_live_session_records_its_trials_and_its_buffer_carries_the_loop(db):
    live = LiveSession(LiveSpec(db=db, patient="P-001", toml=SHORT_TEXT, version=1, speed=4.0, rate=25.0))
    _finish(live)
    assert live.outcome.kind is MessageKind.FINISHED and live.outcome.text == "completed"
    with Store.open(db) as store:
        (session,) = store.sessions("P-001")
        assert session.outcome is SessionOutcome.COMPLETED and len(session.trials) == 2
        traces = [store.traces(t.id) for t in session.trials]
    # the rows are the loop's samples every 4th (25 Hz of 100 Hz), with the stored traces' values
    dt = live.prescription.session.dt
    for i, tr in enumerate(traces):
        rows = live.rows[live.column("trial") == i]
        k = np.rint((rows[:, 0] - rows[0, 0]) / dt).astype(int)
        assert k[0] == 0 and np.all(np.diff(k)[:-1] == 4)
        np.testing.assert_allclose(rows[:, COLUMNS.index("gamma_d")], tr["gamma_d"][k], rtol=0, atol=1e-15)
        np.testing.assert_allclose(rows[:-1, COLUMNS.index("tension_1")], tr["tensions"][k[:-1], 0], atol=1e-12)
    trial_ends = [m for m in live.messages if m.kind is MessageKind.TRIAL]
    assert [m.trial for m in trial_ends] == [0, 1] and all(m.values["stopped"] == 0.0 for m in trial_ends)


def test_pause_then_stop_through_the_supervisor(db):
    live = LiveSession(LiveSpec(db=db, patient="P-001", toml=SHORT_TEXT, version=1))
    _wait(live, lambda s: s.rows.shape[0] > 10)
    paused_after = live.post(Request.PAUSE)
    _wait(live, lambda s: s.rows.shape[0] and s.column("mode")[-1] == tuple(Mode).index(Mode.PAUSE))
    stopped_after = live.post(Request.STOP)
    _finish(live)
    events = [m for m in live.messages if m.kind is MessageKind.EVENT]
    kinds = [m.name for m in events]
    assert kinds[:2] == ["pause", "emergency_stop"], kinds
    dt = live.prescription.session.dt
    # each acted at the first sample after the one it was posted in (one period)
    assert events[0].time == pytest.approx(paused_after + dt, abs=1e-9)
    assert events[1].time == pytest.approx(stopped_after + dt, abs=1e-9)
    assert live.outcome.text == "stopped"


def test_a_screen_that_stops_beating_stops_the_session(db):
    live = LiveSession(LiveSpec(db=db, patient="P-001", toml=SHORT_TEXT, version=1, heartbeat_timeout=0.3))
    started = time.monotonic()
    while live.running and time.monotonic() - started < 60:  # polled, but never a heartbeat
        live.poll()
        time.sleep(0.05)
    stops = [m for m in live.messages if m.kind is MessageKind.EVENT and m.name == "emergency_stop"]
    assert len(stops) == 1 and stops[0].time == pytest.approx(live.channel.requests.lost_at, abs=1e-12)
    assert math.isfinite(live.channel.requests.lost_at)
    with Store.open(db) as store:
        assert store.sessions("P-001")[0].outcome is SessionOutcome.STOPPED


def test_a_refused_plan_moves_nothing_and_opens_no_session(tmp_path):
    db = str(tmp_path / "records.sqlite")
    _, bad = short(traction__ramp_up=0.1, traction__hold=1.3)  # 600 N/s: beyond the rate limit
    store_with_patient(db, text=bad)
    live = LiveSession(LiveSpec(db=db, patient="P-001", toml=bad, version=1, speed=4.0))
    _finish(live)
    assert live.outcome.text.startswith("refused: the plan fails its check (traction rate")
    assert live.rows.shape[0] == 0
    with Store.open(db) as store:
        assert store.sessions("P-001") == ()


def test_a_session_on_the_simulated_drives_runs_in_its_own_process(db):
    pytest.importorskip("canopen")
    spec = LiveSpec(db=db, patient="P-001", toml=SHORT_TEXT, version=1, plant=Plant.DRIVES,
                    bus=f"virtual:ui-{uuid.uuid4().hex[:8]}", lock_step=True)  # fmt: skip
    live = LiveSession(spec)
    assert live.worker.pid is not None  # a process, not a thread
    _wait(live, lambda s: s.rows.shape[0] and s.column("trial")[-1] >= 1, timeout=120)
    with Store.open(db) as store:  # the first trial is in the store while the session runs (on_trial)
        (running,) = store.sessions("P-001")
    assert running.outcome is SessionOutcome.RUNNING and [t.outcome.value for t in running.trials] == ["learned"]
    stopped_after = live.post(Request.STOP)
    _finish(live, timeout=120)
    stops = [m for m in live.messages if m.kind is MessageKind.EVENT and m.name == "emergency_stop"]
    assert len(stops) == 1 and stops[0].time == pytest.approx(stopped_after + live.prescription.session.dt, abs=1e-9)
    with Store.open(db) as store:
        (session,) = store.sessions("P-001")
    assert session.device.startswith("drives on virtual:") and session.outcome is SessionOutcome.STOPPED
    assert [t.outcome.value for t in session.trials] == ["learned", "stopped"]

"""The real-time runtime over the virtual bus, against the simulated device.

* With lock-step simulated drives, exact PDOs (REAL64 torques, no quantisation) and the
  simulation's own draws, a session through the runtime gives the same measurements, inputs,
  tensions, supervisor modes and learned feedforward as ``tractionlab run`` (run_session) on the
  same prescription. Tolerance: 1e-12 rad, 1e-9 N m, 1e-9 N. The runtime runs the same blocks
  (the CILC's step compiled, the same arithmetic) and the rig the simulator's own plant and
  sensors, so the only difference is that a tension crosses the bus as a motor torque
  ``tension * r / gear`` and back (one rounding each way, 1e-13 N measured); the measured
  differences are 1e-16 rad and 1e-14 N m. The equivalence runs in lock-step without deadlines
  (``RuntimeSettings(deadlines=False)``): the machine is shared, and a late cycle there would be
  a (correct) fault, not a different number.
* Each fault kind of the device is a protective stop at the first sample where it is seen, within
  one period of its injection (the heartbeat: within one period of its timeout), with the
  commanded traction never raised from the stop on; Ctrl-C is a controlled stop.
"""

from __future__ import annotations

import math
import signal
import time
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("canopen")

from tractionlab.app.cli import main
from tractionlab.clinic.prescription import load_prescription
from tractionlab.clinic.session import run_session
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.files import read_toml
from tractionlab.core.validation import ValidationError
from tractionlab.device.config import default_drives
from tractionlab.device.master import BusSpec, DeviceError, DriveMaster
from tractionlab.device.runtime import DeviceFaultKind, RuntimeSettings, plan_session, run_device_session
from tractionlab.device.simdrive import DriveFault, SimulatedRig

SHORT = Path(__file__).parent / "data" / "device_short.toml"
LOCK_STEP = RuntimeSettings(deadlines=False)


@pytest.fixture(scope="module")
def prescription():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_prescription(SHORT)


@pytest.fixture(scope="module")
def plans(prescription):
    """The session plan (checked once: the check is the slow part) by number of trials."""
    return {n: plan_session(prescription, trials=n) for n in (1, 3)}


def _session(
    plan, *, exact=True, settings=LOCK_STEP, on_cycle=None, before=None, after=None, out=None, on_trial=None, **rig
):
    """A device session on a fresh virtual channel; returns (session, rig, (k, true state) per period)."""
    p = plan.prescription
    bus = BusSpec.parse(f"virtual:rt-{uuid.uuid4().hex[:8]}")
    rig_options = {"sync_loss_cycles": 400} if not settings.deadlines else {}
    rig_options.update(rig)
    device = SimulatedRig.for_prescription(p, default_drives(), exact=exact, **rig_options)
    rig_net, net = bus.network(), bus.network()
    device.start(rig_net)
    truth: list[tuple[int, np.ndarray]] = []
    device.on_step = lambda r: truth.append((r.k, r.x.copy()))
    master = DriveMaster(net, p.robot, default_drives(), period=p.session.dt)
    try:
        master.connect()
        if before is not None:
            before(device, master)
        session = run_device_session(plan, master, settings=settings, simulated=True, out=out,
                                     on_cycle=None if on_cycle is None else on_cycle(device, master),
                                     threads=device.threads(), on_trial=on_trial)  # fmt: skip
        if after is not None:
            after(device)
    finally:
        master.take_over()
        try:
            master.disable()
        except Exception:
            pass
        master.close()
        device.stop()
        net.disconnect()
        rig_net.disconnect()
    return session, device, truth


def test_same_trajectories_and_feedforward_as_tractionlab_run(plans, tmp_path):
    p = plans[3].prescription
    reference = run_session(p, trials=3)
    seen = []
    session, _, truth = _session(plans[3], out=tmp_path, on_trial=lambda trial, memory: seen.append((trial, memory)))
    record = session.record
    assert [t for t, _ in seen] == list(record.trials)  # each trial as it ended, with the memory after it
    assert [m for _, m in seen] == list(record.memories[1:])
    assert not record.stopped and len(record.trials) == 3 and session.events == ()
    placements = [i for i, (k, _) in enumerate(truth) if k == 0]  # each trial's first sample
    for a, b, start in zip(reference.trials, record.trials, placements[-3:], strict=True):
        assert b.learned == a.learned is True
        np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-12)  # measured gamma, gamma_dot (rad, rad/s)
        true = np.asarray([x for _, x in truth[start : start + len(a.x)]])
        np.testing.assert_allclose(true, a.x, rtol=0, atol=1e-12)  # the rig's true leg is the simulated one
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u_b, a.u_b, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.tensions_command, a.tensions_command, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.tensions, a.tensions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.traction_supervisor, a.traction_supervisor, rtol=0, atol=1e-9)
        assert list(b.mode) == list(a.mode)
    for ma, mb in zip(reference.memories, record.memories, strict=True):
        np.testing.assert_allclose(mb.u_f, ma.u_f, rtol=0, atol=1e-9)
    saved = LearningMemory.load(tmp_path / "memory.npz")  # saved atomically after every trial that learned
    np.testing.assert_array_equal(saved.u_f, record.memory.u_f)
    assert session.times.count == sum(len(tr.u) for tr in record.trials)


def _inject(node, fault, at):
    def hook(device, master):
        def on_cycle(trial, k):
            if k == at:
                device.inject(node, fault)

        return on_cycle

    return hook


def _sleep(seconds, at):
    def hook(device, master):
        def on_cycle(trial, k):
            if k == at:
                time.sleep(seconds)

        return on_cycle

    return hook


def _shut_the_bus(at):
    def hook(device, master):
        def on_cycle(trial, k):
            if k == at:
                master.network.bus.shutdown()

        return on_cycle

    return hook


def _ctrl_c(at):
    def hook(device, master):
        def on_cycle(trial, k):
            if k == at:
                signal.raise_signal(signal.SIGINT)  # the real handler: a controlled stop, no exception

        return on_cycle

    return hook


AT = 20
DEADLINES = RuntimeSettings(answer_wait=1.0)
FAULTS = [
    ("following_error", _inject(1, DriveFault.FOLLOWING_ERROR, AT), LOCK_STEP, DeviceFaultKind.EMCY, 1),
    ("over_current", _inject(2, DriveFault.OVER_CURRENT, AT), LOCK_STEP, DeviceFaultKind.EMCY, 1),
    ("leaves_operation_enabled", _inject(1, DriveFault.DISABLE, AT), LOCK_STEP, DeviceFaultKind.DRIVE_STATE, 1),
    ("stale_pdo", _inject(2, DriveFault.SILENT, AT), LOCK_STEP, DeviceFaultKind.STALE_PDO, 1),
    ("heartbeat", _inject(1, DriveFault.NO_HEARTBEAT, AT), LOCK_STEP, DeviceFaultKind.HEARTBEAT, None),
    ("bus_error", _shut_the_bus(AT), LOCK_STEP, DeviceFaultKind.BUS_ERROR, 0),
    ("ctrl_c", _ctrl_c(AT), LOCK_STEP, DeviceFaultKind.OPERATOR_STOP, 0),
    ("deadline_misses", _sleep(0.0125, 5), DEADLINES, DeviceFaultKind.DEADLINE_MISSES, 1),
    ("missed_sync", _sleep(0.0075, 5), RuntimeSettings(answer_wait=1.0, max_deadline_misses=50),
     DeviceFaultKind.MISSED_SYNC, 1),
]  # fmt: skip


@pytest.mark.parametrize(("name", "hook", "settings", "kind", "within"), FAULTS, ids=[f[0] for f in FAULTS])
def test_each_device_fault_is_a_protective_stop_within_one_period(plans, name, hook, settings, kind, within):
    p = plans[1].prescription
    session, _, _ = _session(plans[1], exact=False, settings=settings, on_cycle=hook)
    trial = session.record.trials[0]
    first = next(e for e in session.events if e.kind == kind)
    injected = 5 if name in ("deadline_misses", "missed_sync") else AT
    assert trial.stopped and trial.stop_index == min(e.k for e in session.events)  # at the first sample seen
    assert trial.stop_index <= first.k
    if within is not None:
        assert first.k - injected <= within  # within one period of the injection (0: at that sample)
    else:  # the heartbeat: the stop within one period of its 0.3 s timeout
        dt = p.session.dt
        assert first.k * dt - injected * dt <= 0.3 + 2 * 0.1 + dt  # timeout + the producer's period (x2 jitter)
    assert not trial.learned
    # the supervisor's log names it: a fault of the device, or the operator's stop for Ctrl-C
    logged = "emergency_stop" if kind is DeviceFaultKind.OPERATOR_STOP else "device_fault"
    at_stop = {e.kind for e in trial.events if e.time == trial.events[0].time}  # the stop's sample
    assert logged in at_stop, trial.events
    traction = trial.traction_supervisor[trial.stop_index :]
    assert np.all(np.diff(traction) <= 1e-9), "the traction rose during the stop"
    rob = p.robot
    assert np.all(trial.tensions >= rob.tension_min - 1e-9) and np.all(trial.tensions <= rob.tension_max + 1e-9)
    if kind is DeviceFaultKind.BUS_ERROR:
        assert len(trial.u) == trial.stop_index  # nothing sent after the bus went: the drives stop themselves
    else:
        stop_ramp = p.supervisor().limits.stop_ramp
        assert trial.mode[-1] == "stopped" or len(trial.u) - trial.stop_index >= math.floor(stop_ramp / p.session.dt)


def test_when_the_bus_is_gone_the_drives_quick_stop_by_themselves(plans):
    """The runtime can send nothing more: each drive's SYNC watchdog runs its own quick stop
    (0x6007 = 3: transition 11, the torque ramping down at 0x6087, then 12)."""
    seen = {}

    def after(device):
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not all(12 in d.transitions for d in device.drives.values()):
            time.sleep(0.01)
        seen.update({node: list(d.transitions) for node, d in device.drives.items()})

    session, _, _ = _session(plans[1], exact=False, on_cycle=_shut_the_bus(AT), after=after, sync_loss_cycles=40)
    assert any(e.kind is DeviceFaultKind.BUS_ERROR for e in session.events)
    for transitions in seen.values():
        assert transitions[-2:] == [11, 12], transitions


def test_a_drive_that_never_enables_refuses_the_session(plans):
    with pytest.raises(DeviceError, match=r"node 2: .*READY TO SWITCH ON"):
        _session(plans[1], before=lambda device, master: device.inject(2, DriveFault.NO_ENABLE))


def test_no_deadlines_only_on_a_simulated_device(plans):
    with pytest.raises(ValidationError, match=r"runtime\.deadlines"):
        run_device_session(plans[1], None, settings=LOCK_STEP, simulated=False)  # type: ignore[arg-type]


def test_record_with_timing_written_summary_last(plans, tmp_path):
    session, _, _ = _session(plans[1])
    paths = session.write(tmp_path / "rec")
    names = [path.name for path in paths]
    assert names[0] == "device.toml" and names[-1] == "summary.toml"
    device = read_toml(tmp_path / "rec" / "device.toml")
    timing = device["timing"]
    assert timing["cycles"] == len(session.record.trials[0].u) > 0
    for name in ("latency", "compute", "io", "wait", "cycle", "busy"):
        summary = timing[name]
        assert 0 <= summary["p50_us"] <= summary["p99_us"] <= summary["p999_us"] <= summary["max_us"]
        assert sum(summary["histogram"]) == timing["cycles"]
    assert timing["wait"]["max_us"] <= timing["io"]["max_us"]  # the wait for the answers is part of the I/O
    assert "real time:" in device["realtime"]


def test_cli_device_run(tmp_path, capsys):
    status = main(
        ["device", "run", str(SHORT), "--trials", "1", "--out", str(tmp_path), "--max-deadline-misses", "100"]
    )
    out = capsys.readouterr().out
    assert (tmp_path / "summary.toml").is_file() and (tmp_path / "device.toml").is_file()
    assert "feasible" in out and "wake-up latency" in out
    assert status in (0, 1)  # 1 only if the shared machine made a cycle late: then an event is listed
    if status == 1:
        assert read_toml(tmp_path / "device.toml")["event"]
    before = (tmp_path / "summary.toml").read_bytes()  # the record is not replaced without --force
    assert main(["device", "run", str(SHORT), "--trials", "1", "--out", str(tmp_path)]) == 2
    assert "--out" in capsys.readouterr().err and (tmp_path / "summary.toml").read_bytes() == before
    assert main(["device", "run", str(SHORT), "--plant", "rigid", "--out", str(tmp_path / "new")]) == 2
    assert "--plant" in capsys.readouterr().err
    for spin in ("-0.001", "0.0025"):  # negative; half the 5 ms period: refused before the bus opens
        assert main(["device", "run", str(SHORT), "--spin", spin, "--out", str(tmp_path / "spin")]) == 2
        err = capsys.readouterr().err
        assert "--spin" in err or "runtime.spin" in err, err
    assert not (tmp_path / "spin").exists()


def test_the_cli_default_spin_is_the_runtimes():
    from tractionlab.app.device_cli import RUNTIME_SPIN

    assert RUNTIME_SPIN == RuntimeSettings().spin


def test_a_spin_of_half_the_period_or_more_is_refused_before_the_drives_are_enabled(plans):
    dt = plans[1].prescription.session.dt
    for spin in (0.5 * dt, dt):
        with pytest.raises(ValidationError, match=r"runtime\.spin"):
            run_device_session(plans[1], None, settings=RuntimeSettings(spin=spin, deadlines=False), simulated=True)  # type: ignore[arg-type]

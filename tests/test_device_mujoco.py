"""The MuJoCo plant behind the simulated drives (``device run --plant mujoco``), on the virtual bus.

* With lock-step simulated drives, exact PDOs (REAL64 torques, no quantisation) and the ideal
  MuJoCo plant of a ``[plant]`` table, a session through the runtime gives the same measurements,
  inputs, tensions, supervisor modes and learned feedforward as ``tractionlab run`` on the same
  prescription: 1e-12 rad, 1e-9 N m, 1e-9 N, the tolerance of the paper's plant
  (``test_device_runtime.py``) and for the same reason. Both step the same ``MujocoCablePlant``
  one period per sample under the same set points, except that a tension crosses the bus as a
  motor torque ``tension * r / gear`` and back (one rounding each way, 1e-13 N), which also moves
  the plant's equilibrium at each trial's placement by as little; MuJoCo itself is deterministic.
  Measured: 2e-16 rad, 3e-14 N m, 1e-13 N.
* On the realistic plant (the ``[plant]`` defaults) a fault injected on a drive is a protective
  stop, the supervisor's promises hold (every tension within the robot's bounds, the traction never
  raised from the stop on) and the drives' encoders report the plant's cables.
* Without the ``mujoco`` package, ``--plant mujoco`` (or a ``[plant]`` table) is one line naming
  the extra.
"""

from __future__ import annotations

import sys
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("canopen")
pytest.importorskip("mujoco")

from tractionlab.app.cli import main
from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import run_session
from tractionlab.core.files import read_toml
from tractionlab.core.validation import ValidationError
from tractionlab.device.config import default_drives
from tractionlab.device.master import BusSpec, DriveMaster
from tractionlab.device.runtime import DeviceFaultKind, RuntimeSettings, plan_session, run_device_session
from tractionlab.device.simdrive import DriveFault, RigPlant, SimulatedRig
from tractionlab.model.mujoco.params import PlantParameters

SHORT = Path(__file__).parent / "data" / "device_short.toml"
LOCK_STEP = RuntimeSettings(deadlines=False)


def _prescription(plant: PlantParameters | None, trials: int) -> object:
    data = read_toml(SHORT)
    data["session"]["trials"] = trials
    if plant is not None:
        data["plant"] = plant.to_dict()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_prescription(data, base_dir=SHORT.parent, source=str(SHORT))


def _session(plan, *, exact, on_cycle=None, **rig_options):
    """A device session on a fresh virtual channel; returns (session, rig, true (k, x) per period)."""
    p = plan.prescription
    bus = BusSpec.parse(f"virtual:mj-{uuid.uuid4().hex[:8]}")
    rig = SimulatedRig.for_prescription(p, default_drives(), exact=exact, sync_loss_cycles=400, **rig_options)
    rig_net, net = bus.network(), bus.network()
    rig.start(rig_net)
    truth: list[tuple[int, np.ndarray]] = []
    rig.on_step = lambda r: truth.append((r.k, r.x.copy()))
    master = DriveMaster(net, p.robot, default_drives(), period=p.session.dt)
    try:
        master.connect()
        session = run_device_session(plan, master, settings=LOCK_STEP, simulated=True, threads=rig.threads(),
                                     on_cycle=None if on_cycle is None else on_cycle(rig))  # fmt: skip
    finally:
        master.take_over()
        try:
            master.disable()
        except Exception:
            pass
        master.close()
        rig.stop()
        net.disconnect()
        rig_net.disconnect()
    return session, rig, truth


def test_same_session_as_tractionlab_run_on_the_ideal_mujoco_plant():
    p = _prescription(PlantParameters.ideal(), trials=2)
    plan = plan_session(p)
    reference = run_session(p)
    session, rig, truth = _session(plan, exact=True)
    assert rig.plant_kind is RigPlant.MUJOCO  # the prescription's [plant] table chose it
    record = session.record
    assert not record.stopped and len(record.trials) == 2 and session.events == ()
    starts = [i for i, (k, _) in enumerate(truth) if k == 0][-2:]
    for a, b, start in zip(reference.trials, record.trials, starts, strict=True):
        assert b.learned == a.learned is True
        np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-12)
        true = np.asarray([x for _, x in truth[start : start + len(a.x)]])
        np.testing.assert_allclose(true, a.x, rtol=0, atol=1e-12)  # the rig's brace is the simulated one
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.tensions, a.tensions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.traction_supervisor, a.traction_supervisor, rtol=0, atol=1e-9)
        assert list(b.mode) == list(a.mode)
        assert np.ptp(a.x[:, 0]) > 0.05  # the leg swung: the agreement is of a moving leg
    for ma, mb in zip(reference.memories, record.memories, strict=True):
        np.testing.assert_allclose(mb.u_f, ma.u_f, rtol=0, atol=1e-9)
    assert rig.sync_timing().count == rig.syncs  # every SYNC answered was timed


def test_a_drive_fault_on_the_realistic_mujoco_plant_is_a_protective_stop():
    p = _prescription(PlantParameters(), trials=1)
    plan = plan_session(p)
    at = 60

    def inject(rig):
        def on_cycle(trial, k):
            if k == at:
                rig.inject(1, DriveFault.FOLLOWING_ERROR)

        return on_cycle

    session, _, truth = _session(plan, exact=False, on_cycle=inject)
    trial = session.record.trials[0]
    first = next(e for e in session.events if e.kind == DeviceFaultKind.EMCY)
    assert trial.stopped and trial.stop_index == min(e.k for e in session.events) and first.k - at <= 1
    assert not trial.learned
    traction = trial.traction_supervisor[trial.stop_index :]
    assert np.all(np.diff(traction) <= 1e-9), "the traction rose during the stop"
    rob = p.robot
    assert np.all(trial.tensions >= rob.tension_min - 1e-9) and np.all(trial.tensions <= rob.tension_max + 1e-9)
    # the encoders read the MuJoCo plant's cables: the measured side bending follows its brace
    x = np.asarray([x for k, x in truth[-len(trial.y) :]])
    assert np.all(np.isfinite(x)) and np.max(np.abs(trial.y[: trial.stop_index, 0] - x[: trial.stop_index, 0])) < 1e-3


def test_device_run_with_plant_mujoco(tmp_path, capsys):
    """``--plant mujoco`` on a prescription without a [plant] table: the MuJoCo plant with the table's defaults."""
    status = main(["device", "run", str(SHORT), "--bus", f"virtual:cli-{uuid.uuid4().hex[:8]}", "--plant", "mujoco",
                   "--trials", "1", "--out", str(tmp_path), "--max-deadline-misses", "100"])  # fmt: skip
    out = capsys.readouterr().out
    assert "(mujoco plant)" in out and "tractionlab run simulates this prescription on the paper plant" in out
    assert "device time per SYNC" in out and (tmp_path / "summary.toml").is_file()
    events = read_toml(tmp_path / "device.toml").get("event", [])
    late = {DeviceFaultKind.STALE_PDO, DeviceFaultKind.MISSED_SYNC, DeviceFaultKind.DEADLINE_MISSES}
    # deadlines on: a shared machine may make an answer late, and then the run ends in that fault's stop
    assert (status == 0 and not events) or (status == 1 and {e["kind"] for e in events} <= late), events


def test_without_mujoco_the_plant_is_one_line_naming_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    for argv in (["device", "run", str(SHORT), "--plant", "mujoco", "--out", str(tmp_path / "rec")],
                 ["device", "sim", "--plant", "mujoco", "--seconds", "0.1"]):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "tractionlab[mujoco]" in err and "--plant" in err, err
    with pytest.raises(ValidationError) as raised:  # a [plant] table needs it too
        SimulatedRig.for_prescription(_prescription(PlantParameters.ideal(), trials=1), default_drives())
    assert "tractionlab[mujoco]" in str(raised.value)
